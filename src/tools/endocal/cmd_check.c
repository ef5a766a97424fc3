/*
 * endocal check — the live check of the calibration in force (ENDOCAL_CHECK), as the
 * technician watches it: on a terminal one line redrawn in place, otherwise (a pipe, a
 * log) one plain line per message:
 *   HOLDS       overlay 0.42 mm  rotation 0.31 deg  reprojection 1.8 px
 *   ABOVE       overlay 2.61 mm  ...   (above a limit, not yet for check.window_s)
 *   BROKEN      overlay 6.30 mm  ...   calibration no longer holds (overlay 6.3 mm): recalibrate, ...
 *   RECHECKING  ...                    rechecking: 12 pairs so far; move the scope over the grid
 *   endocal check [--count N] [--duration S] [--json] [--lcm-url URL]
 * --json: one JSON object per message instead (every field of endocal.check; reproj_err_px
 * null when NaN), for scripts.
 * Runs until interrupted, N messages or S seconds. Says so on stderr when no message came
 * in the first 3 s (no calibration with a grid pose loaded, or no grid in view). Exit 0;
 * 1 when the bus cannot be opened or nothing came at all; 2 usage.
 */
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "cli.h"
#include "client.h"
#include "endocal/ec.h"

static volatile sig_atomic_t check_stop;
static long check_lines, check_max;
static int check_tty, check_json;

static void on_sig(int s)
{
	(void)s;
	check_stop = 1;
}

static const char *state_word(int st)
{
	switch (st) {
	case BUS_CHECK_HOLDS: return "HOLDS";
	case BUS_CHECK_ABOVE: return "ABOVE";
	case BUS_CHECK_BROKEN: return "BROKEN";
	case BUS_CHECK_RECHECKING: return "RECHECKING";
	}
	return "?";
}

static void on_check(void *ctx, int status, const void *msg)
{
	(void)ctx;
	if (status != EC_OK || check_stop)
		return;
	const struct bus_check *m = msg;
	if (check_json) {
		char px[32];
		if (isnan(m->reproj_err_px))
			snprintf(px, sizeof px, "null");
		else
			snprintf(px, sizeof px, "%.4f", m->reproj_err_px);
		char esc[2 * BUS_TEXT_LEN];
		size_t k = 0;
		for (const char *q = m->message; *q && k + 2 < sizeof esc; q++) {
			if (*q == '"' || *q == '\\')
				esc[k++] = '\\';
			esc[k++] = (unsigned char)*q < 0x20 ? ' ' : *q;
		}
		esc[k] = 0;
		printf("{\"utime\": %lld, \"t_mono_ns\": %lld, \"sequence\": %lld, \"overlay_err_mm\": %.4f, "
		       "\"reproj_err_px\": %s, \"rot_err_deg\": %.4f, \"holds\": %s, \"state\": \"%s\", \"message\": \"%s\"}\n",
		       (long long)m->utime, (long long)m->t_mono_ns, (long long)m->sequence, m->overlay_err_mm, px,
		       m->rot_err_deg, m->holds ? "true" : "false", state_word(m->state), esc);
		fflush(stdout);
		if (++check_lines >= check_max && check_max > 0)
			check_stop = 1;
		return;
	}
	char px[32];
	if (isnan(m->reproj_err_px))
		snprintf(px, sizeof px, "-");
	else
		snprintf(px, sizeof px, "%.1f px", m->reproj_err_px);
	char line[512];
	snprintf(line, sizeof line, "%-10s  overlay %5.2f mm  rotation %5.2f deg  reprojection %s%s%s", state_word(m->state),
		 m->overlay_err_mm, m->rot_err_deg, px, m->message[0] ? "  " : "", m->message);
	if (check_tty) {
		/* one line, redrawn: cut to the terminal's usual width so it never wraps */
		printf("\r\033[K%.150s", line);
	} else {
		printf("%s\n", line);
	}
	fflush(stdout);
	check_lines++;
	if (check_max > 0 && check_lines >= check_max)
		check_stop = 1;
}

static int cmd_check(int argc, char **argv)
{
	static struct client c;
	if (client_args(&c, "check", &argc, argv, 1.0))
		return 2;
	check_json = c.json;
	double duration = 0;
	for (int i = 1; i < argc; i++) {
		unsigned long long n;
		if (!strcmp(argv[i], "--count") && i + 1 < argc) {
			if (cli_u64("check", "--count", argv[++i], 100000000, &n))
				return 2;
			if (n == 0)
				return cli_bad_value("check", "--count", argv[i], "a positive integer");
			check_max = (long)n;
		} else if (!strcmp(argv[i], "--duration") && i + 1 < argc) {
			if (cli_double("check", "--duration", argv[++i], 1e-3, 1e7, &duration))
				return 2;
		} else {
			fprintf(!strcmp(argv[i], "--help") ? stdout : stderr,
				"usage: endocal check [--count N] [--duration S] [--lcm-url URL]\n");
			return !strcmp(argv[i], "--help") ? 0 : 2;
		}
	}
	if (bus_open(&c.bus, c.url) != EC_OK || bus_subscribe(&c.bus, BUS_CH_CHECK, BUS_T_CHECK, on_check, NULL) != EC_OK) {
		fprintf(stderr, "endocal check: cannot open LCM at '%s' (udpm needs a multicast route)\n", c.url);
		return 1;
	}
	check_tty = isatty(STDOUT_FILENO) && !check_json;
	signal(SIGINT, on_sig);
	signal(SIGTERM, on_sig);
	struct timespec t0, t;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	int warned = 0;
	while (!check_stop) {
		bus_handle_wait(&c.bus, 100);
		clock_gettime(CLOCK_MONOTONIC, &t);
		double el = (double)(t.tv_sec - t0.tv_sec) + (double)(t.tv_nsec - t0.tv_nsec) * 1e-9;
		if (!warned && check_lines == 0 && el >= 3) {
			fprintf(stderr, "endocal check: no %s message in 3 s on '%s': is a calibration loaded (endocal "
					"status) and the grid in view?\n",
				BUS_CH_CHECK, c.url);
			warned = 1;
		}
		if (duration > 0 && el >= duration)
			break;
	}
	if (check_tty && check_lines > 0)
		putchar('\n');
	bus_close(&c.bus);
	return check_lines > 0 ? 0 : 1;
}
ENDOCAL_COMMAND(check, cmd_check, "the live check of the calibration in force (ENDOCAL_CHECK): does X still hold?");
