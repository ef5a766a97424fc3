/*
 * endocal collect start|stop|clear — controls the daemon's collection of pose pairs.
 *   start  begin (or resume) adding synchronized pairs to the collection
 *   stop   stop adding; the pairs are kept for `endocal request calibrate`
 *   clear  empty the collection (and the raw streams kept for latency estimation)
 * Options: --json --timeout S --lcm-url URL. Prints the daemon's answer; exit 0 when
 * it accepted, 1 when it refused or did not answer, 2 on a usage error.
 *   start --progress [--duration S]  then shows ENDOCAL_PROGRESS live (progress_view.c)
 *           until the collection stops (by `collect stop`, collect.auto_stop or a full
 *           collection), S seconds, or Ctrl-C (which leaves the collection running)
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "endocal/ec.h"

#include "cli.h"
#include "client.h"

static volatile sig_atomic_t view_stop;
static int view_tty, view_json, view_seen;

static void on_sig(int s)
{
	(void)s;
	view_stop = 1;
}

static void on_progress(void *ctx, int status, const void *msg)
{
	(void)ctx;
	const struct bus_progress *m = msg;
	if (status != EC_OK)
		return;
	view_seen = 1;
	progress_view_print(m, view_tty, view_json, stdout);
}

static void on_status(void *ctx, int status, const void *msg)
{
	(void)ctx;
	const struct bus_status *s = msg;
	/* the collection ended (stopped, auto-stopped, full); a calibration may run */
	if (status == EC_OK && view_seen && s->calib_state != BUS_CAL_COLLECTING && s->calib_state != BUS_CAL_RUNNING) {
		view_stop = 1;
		if (!view_json) {
			if (view_tty)
				putchar('\n');
			printf("%s\n", s->calib_message);
		}
	}
}

/* collect start --progress: the live view until the collection stops */
static int show_progress(struct client *c, double duration)
{
	view_tty = isatty(fileno(stdout));
	view_json = c->json;
	if (bus_subscribe(&c->bus, BUS_CH_PROGRESS, BUS_T_PROGRESS, on_progress, NULL) != EC_OK ||
	    bus_subscribe(&c->bus, BUS_CH_STATUS, BUS_T_STATUS, on_status, NULL) != EC_OK) {
		fprintf(stderr, "endocal collect: cannot subscribe to %s\n", BUS_CH_PROGRESS);
		return 1;
	}
	signal(SIGINT, on_sig);
	signal(SIGTERM, on_sig);
	struct timespec t0, t;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	while (!view_stop) {
		bus_handle_wait(&c->bus, 100);
		clock_gettime(CLOCK_MONOTONIC, &t);
		if (duration > 0 && (double)(t.tv_sec - t0.tv_sec) + (double)(t.tv_nsec - t0.tv_nsec) * 1e-9 >= duration)
			break;
	}
	if (view_tty && !view_json)
		putchar('\n');
	return 0;
}

static int cmd_collect(int argc, char **argv)
{
	static struct client c;
	if (client_args(&c, "collect", &argc, argv, 3.0))
		return 2;
	int verb = 0, progress = 0;
	double duration = 0;
	for (int i = 2; i < argc; i++) {
		char *e = NULL;
		if (!strcmp(argv[i], "--progress"))
			progress = 1;
		else if (!strcmp(argv[i], "--duration") && i + 1 < argc) {
			duration = strtod(argv[++i], &e);
			if (*e || !(duration > 0)) {
				fprintf(stderr, "endocal collect: --duration '%s': seconds > 0\n", argv[i]);
				return 2;
			}
		} else {
			argc = -1;   /* usage */
			break;
		}
	}
	if (argc >= 2 && !strcmp(argv[1], "start"))
		verb = BUS_CMD_START_COLLECT;
	else if (progress || duration > 0)
		verb = 0;
	else if (argc == 2 && !strcmp(argv[1], "stop"))
		verb = BUS_CMD_STOP_COLLECT;
	else if (argc == 2 && !strcmp(argv[1], "clear"))
		verb = BUS_CMD_CLEAR;
	if (!verb) {
		fprintf(stderr, "usage: endocal collect start [--progress [--duration S]]|stop|clear [--json] [--timeout S]"
				" [--lcm-url URL]\n");
		return argc == 2 && !strcmp(argv[1], "--help") ? 0 : 2;
	}
	if (client_open(&c, "collect", 0))
		return 1;
	struct bus_command m;
	memset(&m, 0, sizeof m);
	m.verb = verb;
	int rc = client_request(&c, "collect", &m);
	if (rc == 0 && !(progress && c.json))
		rc = client_print_result(&c, "collect", &c.result, stdout);
	if (rc == 0 && progress && c.result.status == EC_OK)
		rc = show_progress(&c, duration);
	client_close(&c);
	return rc;
}
ENDOCAL_COMMAND(collect, cmd_collect, "start|stop|clear the daemon's collection of pose pairs (LCM)");
