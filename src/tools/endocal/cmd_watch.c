/*
 * endocal watch — prints the daemon's live messages, one CSV line each, until
 * interrupted or --count N lines or --duration S:
 *   endocal watch [--channel tracker|camera|pair|status|result|all] [--count N] [--duration S]
 *                 [--stamp]
 * Lines (poses: quaternion w x y z, translation mm; t in s of CLOCK_MONOTONIC):
 *   tracker,t,frame,tool,state,qw,qx,qy,qz,x,y,z,rms_mm        (one per tool)
 *   camera,t,sequence,found,qw,qx,qy,qz,x,y,z,reproj_px
 *   pair,t,sequence,collected,Hqw,Hqx,Hqy,Hqz,Hx,Hy,Hz,Eqw,Eqx,Eqy,Eqz,Ex,Ey,Ez
 *   status,tracker_state,camera_state,tracker_hz,camera_hz,pair_hz,pairs_collected
 *   result,request_id,status,message
 *   progress,pairs,motions,rot_err_deg,trans_err_mm,coverage,ready,"advice"   (with all)
 * --channel progress shows ENDOCAL_PROGRESS for people instead (progress_view.c): one
 * redrawing line on a terminal, plain lines otherwise, JSON lines with --json.
 * --stamp appends the CLOCK_MONOTONIC time (s) at which the line's message was received,
 * so that the delay from a frame's time to its delivery can be measured on the host.
 * Options: --lcm-url URL. Exit 0 (1 when the bus cannot be opened, 2 usage).
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "cli.h"
#include "client.h"
#include "endocal/ec.h"

static volatile sig_atomic_t watch_stop;
static long watch_lines, watch_max;
static int watch_stamp;
static int watch_view, watch_json;   /* --channel progress: the people's view */

/* ",t_recv" when --stamp, then the end of the line */
static void eol(void)
{
	if (watch_stamp) {
		struct timespec ts;
		clock_gettime(CLOCK_MONOTONIC, &ts);
		printf(",%.6f", (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9);
	}
	putchar('\n');
}

static void on_sig(int s)
{
	(void)s;
	watch_stop = 1;
}

static void line_done(void)
{
	watch_lines++;
	if (watch_max > 0 && watch_lines >= watch_max)
		watch_stop = 1;
	fflush(stdout);
}

static void pose_csv(const struct ec_pose *p)
{
	printf(",%.9f,%.9f,%.9f,%.9f,%.4f,%.4f,%.4f", p->q.w, p->q.x, p->q.y, p->q.z, p->t.x, p->t.y, p->t.z);
}

static void on_msg(void *ctx, int status, const void *msg)
{
	enum bus_type type = (enum bus_type)(long)ctx;
	if (status != EC_OK || watch_stop)
		return;
	const union bus_any *m = msg;
	switch (type) {
	case BUS_T_TRACKER:
		for (int i = 0; i < m->tracker.n_tools && !watch_stop; i++) {
			const struct bus_tool *t = &m->tracker.tools[i];
			printf("tracker,%.6f,%u,%s,%d", (double)m->tracker.t_mono_ns * 1e-9, m->tracker.frame_number,
			       t->tool_id, t->state);
			pose_csv(&t->T_tracker_from_tool);
			printf(",%.4f", t->rms_mm);
			eol();
			line_done();
		}
		break;
	case BUS_T_CAMERA:
		printf("camera,%.6f,%lld,%d", (double)m->camera.t_mono_ns * 1e-9, (long long)m->camera.sequence,
		       m->camera.found);
		pose_csv(&m->camera.T_camera_from_grid);
		printf(",%.4f", m->camera.reproj_rms_px);
		eol();
		line_done();
		break;
	case BUS_T_PAIR:
		printf("pair,%.6f,%lld,%d", (double)m->pair.t_mono_ns * 1e-9, (long long)m->pair.sequence,
		       m->pair.collected);
		pose_csv(&m->pair.H);
		pose_csv(&m->pair.E);
		eol();
		line_done();
		break;
	case BUS_T_STATUS:
		printf("status,%d,%d,%.1f,%.1f,%.1f,%d", m->status.tracker_state, m->status.camera_state,
		       m->status.tracker_hz, m->status.camera_hz, m->status.pair_hz, m->status.pairs_collected);
		eol();
		line_done();
		break;
	case BUS_T_RESULT:
		printf("result,%lld,%d,\"%s\"", (long long)m->result.request_id, m->result.status, m->result.message);
		eol();
		line_done();
		break;
	case BUS_T_PROGRESS:
		if (watch_view) {
			progress_view_print(&m->progress, isatty(fileno(stdout)), watch_json, stdout);
		} else {
			printf("progress,%d,%d,%.6g,%.6g,%.4f,%d,\"%s\"", m->progress.pairs, m->progress.motions,
			       m->progress.predicted_rot_err_deg, m->progress.predicted_trans_err_mm, m->progress.coverage,
			       m->progress.ready, m->progress.advice);
			eol();
		}
		line_done();
		break;
	default:
		break;
	}
}

static int cmd_watch(int argc, char **argv)
{
	static struct client c;
	if (client_args(&c, "watch", &argc, argv, 1.0))
		return 2;
	const char *channel = "all";
	double duration = 0;
	for (int i = 1; i < argc; i++) {
		char *e = NULL;
		if (!strcmp(argv[i], "--channel") && i + 1 < argc)
			channel = argv[++i];
		else if (!strcmp(argv[i], "--count") && i + 1 < argc) {
			watch_max = strtol(argv[++i], &e, 10);
			if (*e || watch_max <= 0) {
				fprintf(stderr, "endocal watch: --count '%s': a positive integer\n", argv[i]);
				return 2;
			}
		} else if (!strcmp(argv[i], "--stamp")) {
			watch_stamp = 1;
		} else if (!strcmp(argv[i], "--duration") && i + 1 < argc) {
			duration = strtod(argv[++i], &e);
			if (*e || !(duration > 0)) {
				fprintf(stderr, "endocal watch: --duration '%s': seconds > 0\n", argv[i]);
				return 2;
			}
		} else {
			fprintf(stderr, "usage: endocal watch [--channel tracker|camera|pair|status|result|progress|all] [--count N]"
					" [--duration S] [--stamp] [--lcm-url URL]\n");
			return !strcmp(argv[i], "--help") ? 0 : 2;
		}
	}
	static const struct {
		const char *name, *ch;
		enum bus_type type;
	} chans[] = {{"tracker", BUS_CH_TRACKER, BUS_T_TRACKER}, {"camera", BUS_CH_CAMERA, BUS_T_CAMERA},
		     {"pair", BUS_CH_PAIR, BUS_T_PAIR},          {"status", BUS_CH_STATUS, BUS_T_STATUS},
		     {"result", BUS_CH_RESULT, BUS_T_RESULT},    {"progress", BUS_CH_PROGRESS, BUS_T_PROGRESS}};
	watch_view = !strcmp(channel, "progress");
	watch_json = c.json;
	if (bus_open(&c.bus, c.url) != EC_OK) {
		fprintf(stderr, "endocal watch: cannot open LCM at '%s'\n", c.url);
		return 1;
	}
	int any = 0;
	for (size_t i = 0; i < sizeof chans / sizeof chans[0]; i++)
		if (!strcmp(channel, "all") || !strcmp(channel, chans[i].name)) {
			bus_subscribe(&c.bus, chans[i].ch, chans[i].type, on_msg, (void *)(long)chans[i].type);
			any = 1;
		}
	if (!any) {
		fprintf(stderr, "endocal watch: --channel '%s': tracker, camera, pair, status, result, progress or all\n", channel);
		bus_close(&c.bus);
		return 2;
	}
	signal(SIGINT, on_sig);
	signal(SIGTERM, on_sig);
	struct timespec t0, t;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	while (!watch_stop) {
		bus_handle_wait(&c.bus, 100);
		clock_gettime(CLOCK_MONOTONIC, &t);
		if (duration > 0 && (double)(t.tv_sec - t0.tv_sec) + (double)(t.tv_nsec - t0.tv_nsec) * 1e-9 >= duration)
			break;
	}
	if (watch_view && isatty(fileno(stdout)))
		putchar('\n');   /* leave the redrawn line */
	bus_close(&c.bus);
	return 0;
}
ENDOCAL_COMMAND(watch, cmd_watch, "live poses, pairs, status and results from the daemon (LCM), as CSV");
