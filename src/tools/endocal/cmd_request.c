/*
 * endocal request VERB — the daemon's calibration commands over LCM (the offline
 * `endocal calibrate FILE` is another command):
 *   request calibrate [--select vq|temporal|all] [--motions N] [--theta-t DEG]
 *           [--estimate-offset] [--force]
 *           run the calibration on the collected pairs; waits for it (default 120 s);
 *           --estimate-offset: from the raw logs, the time offset estimated with X;
 *           a result below the acceptance limits is refused (EC_EQUALITY, exit 3) and
 *           not saved, unless --force: then it is saved and marked as forced
 *           (--select as in the offline endocal calibrate; --selection is an alias)
 *   request result    the current calibration (loaded at start-up or computed)
 *   request cancel    discard the running calibration or latency estimation
 *   request latency [--apply]
 *           estimate the camera-to-tracker latency from the collection; --apply uses
 *           it from now on and re-pairs the collection
 *   request recheck
 *           re-anchor the grid pose of the live check from the next second of pairs
 *           (X untouched), telling a moved grid from a changed X; waits for the verdict
 *           (default 20 s). Move the scope over the grid meanwhile
 * Common options: --json --timeout S --lcm-url URL. Exit 0 when the daemon answered
 * with success, 1 on failure (its message on stdout, or why no answer on stderr), 2 on
 * a usage error, 3 when the calibration is below the acceptance limits.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "client.h"
#include "endocal/ec.h"

static void usage(FILE *f)
{
	fprintf(f, "usage: endocal request calibrate [--select vq|temporal|all] [--motions N] [--theta-t DEG]\n"
		   "                                 [--estimate-offset] [--force]\n"
		   "           --force: save even below the acceptance limits (recorded as forced)\n"
		   "           (--selection: the same as --select)\n"
		   "       endocal request result|cancel\n"
		   "       endocal request latency [--apply]\n"
		   "       endocal request recheck\n"
		   "  common: [--json] [--timeout S] [--lcm-url URL]\n");
}

/* endocal request and endocal result share this */
int endocal_request_main(int argc, char **argv, const char *cmd, int verb);
int endocal_request_main(int argc, char **argv, const char *cmd, int verb)
{
	static struct client c;
	if (client_args(&c, cmd, &argc, argv,
			verb == BUS_CMD_CALIBRATE || verb == BUS_CMD_ESTIMATE_LATENCY ? 120 : verb == BUS_CMD_RECHECK ? 20 : 3))
		return 2;
	struct bus_command m;
	memset(&m, 0, sizeof m);
	m.verb = verb;
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		char *e = NULL;
		if (verb == BUS_CMD_CALIBRATE && (!strcmp(a, "--select") || !strcmp(a, "--selection")) && i + 1 < argc) {
			const char *v = argv[++i];
			if (strcmp(v, "vq") && strcmp(v, "temporal") && strcmp(v, "all")) {
				fprintf(stderr, "endocal %s: %s '%s': vq, temporal or all\n", cmd, a, v);
				return 2;
			}
			bus_strcpy(m.selection, BUS_ID_LEN, v);
		} else if (verb == BUS_CMD_CALIBRATE && !strcmp(a, "--motions") && i + 1 < argc) {
			long n = strtol(argv[++i], &e, 10);
			if (*e || n < 2 || n > 100000) {
				fprintf(stderr, "endocal %s: --motions '%s': an integer >= 2\n", cmd, argv[i]);
				return 2;
			}
			m.n_motions = (int32_t)n;
		} else if (verb == BUS_CMD_CALIBRATE && !strcmp(a, "--theta-t") && i + 1 < argc) {
			m.theta_t_deg = strtod(argv[++i], &e);
			if (*e || !(m.theta_t_deg > 0) || m.theta_t_deg >= 90) {
				fprintf(stderr, "endocal %s: --theta-t '%s': degrees in (0, 90)\n", cmd, argv[i]);
				return 2;
			}
		} else if (verb == BUS_CMD_CALIBRATE && !strcmp(a, "--estimate-offset")) {
			m.flags |= BUS_FLAG_ESTIMATE_OFFSET;
		} else if (verb == BUS_CMD_CALIBRATE && !strcmp(a, "--force")) {
			m.flags |= BUS_FLAG_FORCE;
		} else if (verb == BUS_CMD_ESTIMATE_LATENCY && !strcmp(a, "--apply")) {
			m.apply_latency = 1;
		} else {
			fprintf(stderr, "endocal %s: unknown argument '%s'\n", cmd, a);
			usage(stderr);
			return 2;
		}
	}
	if (client_open(&c, cmd, 0))
		return 1;
	int rc = client_request(&c, cmd, &m);
	if (rc == 0) {
		rc = client_print_result(&c, cmd, &c.result, stdout);
		if (c.result.status == EC_EQUALITY)
			rc = 3;
	}
	client_close(&c);
	return rc;
}

static int cmd_request(int argc, char **argv)
{
	if (argc < 2 || !strcmp(argv[1], "--help") || !strcmp(argv[1], "-h")) {
		usage(argc < 2 ? stderr : stdout);
		return argc < 2 ? 2 : 0;
	}
	static const struct {
		const char *name;
		int verb;
	} verbs[] = {{"calibrate", BUS_CMD_CALIBRATE},
		     {"result", BUS_CMD_GET_RESULT},
		     {"cancel", BUS_CMD_CANCEL},
		     {"latency", BUS_CMD_ESTIMATE_LATENCY},
		     {"recheck", BUS_CMD_RECHECK}};
	for (size_t i = 0; i < sizeof verbs / sizeof verbs[0]; i++)
		if (!strcmp(argv[1], verbs[i].name))
			return endocal_request_main(argc - 1, argv + 1, "request", verbs[i].verb);
	fprintf(stderr, "endocal request: unknown verb '%s'\n", argv[1]);
	usage(stderr);
	return 2;
}
ENDOCAL_COMMAND(request, cmd_request, "calibrate|result|cancel|latency|recheck: the daemon's calibration over LCM");
