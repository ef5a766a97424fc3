/*
 * client.c — shared part of the `endocal` LCM subcommands (client.h).
 */
#include "client.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/json.h"

int client_args(struct client *c, const char *cmd, int *argc, char **argv, double default_timeout_s)
{
	memset(c, 0, sizeof *c);
	c->url = getenv("ENDOCAL_LCM_URL");
	if (!c->url || !*c->url)
		c->url = BUS_DEFAULT_URL;
	c->timeout_s = default_timeout_s;
	int out = 1;
	for (int i = 1; i < *argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--lcm-url") && i + 1 < *argc) {
			c->url = argv[++i];
		} else if (!strncmp(a, "--lcm-url=", 10)) {
			c->url = a + 10;
		} else if (!strcmp(a, "--timeout") && i + 1 < *argc) {
			char *e;
			c->timeout_s = strtod(argv[++i], &e);
			if (*e || !(c->timeout_s > 0) || !isfinite(c->timeout_s)) {
				fprintf(stderr, "endocal %s: --timeout '%s': a positive number of seconds\n", cmd, argv[i]);
				return 2;
			}
		} else if (!strcmp(a, "--json")) {
			c->json = 1;
		} else {
			argv[out++] = argv[i];
		}
	}
	*argc = out;
	return 0;
}

static void on_result(void *ctx, int status, const void *msg)
{
	struct client *c = ctx;
	const struct bus_result *r = msg;
	if (status != EC_OK || c->got || r->request_id != c->request_id || c->request_id == 0)
		return;
	c->result = *r;
	c->got = 1;
}

static void on_status(void *ctx, int status, const void *msg)
{
	struct client *c = ctx;
	if (status != EC_OK)
		return;
	c->status = *(const struct bus_status *)msg;
	c->got_status = 1;
}

int client_open(struct client *c, const char *cmd, int want_status)
{
	if (bus_open(&c->bus, c->url) != EC_OK) {
		fprintf(stderr, "endocal %s: cannot open LCM at '%s' (udpm needs a multicast route)\n", cmd, c->url);
		return 1;
	}
	if (bus_subscribe(&c->bus, BUS_CH_RESULT, BUS_T_RESULT, on_result, c) != EC_OK ||
	    (want_status && bus_subscribe(&c->bus, BUS_CH_STATUS, BUS_T_STATUS, on_status, c) != EC_OK)) {
		fprintf(stderr, "endocal %s: cannot subscribe on '%s'\n", cmd, c->url);
		return 1;
	}
	/* udpm starts receiving with the first fileno call: before anything is sent */
	if (bus_fd(&c->bus) < 0) {
		fprintf(stderr, "endocal %s: LCM at '%s' has no file descriptor\n", cmd, c->url);
		return 1;
	}
	return 0;
}

static double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

int client_request(struct client *c, const char *cmd, struct bus_command *m)
{
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	/* unique enough among the cart's clients: pid and sub-second time */
	c->request_id = ((int64_t)getpid() << 32) ^ ((int64_t)ts.tv_sec << 20) ^ (ts.tv_nsec / 1000);
	if (c->request_id <= 0)
		c->request_id = -c->request_id + 1;
	c->got = 0;
	m->utime = bus_utime_now();
	m->request_id = c->request_id;
	if (bus_publish_command(&c->bus, BUS_CH_COMMAND, m) != EC_OK) {
		fprintf(stderr, "endocal %s: cannot publish on '%s'\n", cmd, c->url);
		return 1;
	}
	double end = now_s() + c->timeout_s;
	while (!c->got) {
		double left = end - now_s();
		if (left <= 0) {
			fprintf(stderr, "endocal %s: no answer from endocald within %.1f s on '%s' (is it running?)\n", cmd,
				c->timeout_s, c->url);
			return 1;
		}
		int ms = (int)(left * 1000) + 1;
		if (bus_handle_wait(&c->bus, ms > 200 ? 200 : ms) == EC_ESYS) {
			fprintf(stderr, "endocal %s: LCM failed\n", cmd);
			return 1;
		}
	}
	return 0;
}

static const char *verb_word(int v)
{
	static const char *const w[] = {"none", "collect-start", "collect-stop", "calibrate", "cancel",
					"clear", "result", "latency"};
	return v >= 0 && v <= 7 ? w[v] : "unknown";
}

int client_print_result(const struct client *c, const char *cmd, const struct bus_result *r, FILE *f)
{
	(void)cmd;
	double M[16];
	ec_pose_to_mat4(r->X, M);
	if (c->json) {
		struct json_writer w;
		json_init_file(&w, f);
		json_begin_object(&w);
		json_kv_int(&w, "request_id", r->request_id);
		json_kv_string(&w, "verb", verb_word(r->verb));
		json_kv_int(&w, "status", r->status);
		json_kv_string(&w, "status_name", r->status_name);
		json_kv_string(&w, "message", r->message);
		json_kv_bool(&w, "has_x", r->has_x);
		if (r->has_x) {
			double q[4] = {r->X.q.w, r->X.q.x, r->X.q.y, r->X.q.z}, t[3] = {r->X.t.x, r->X.t.y, r->X.t.z};
			json_kv_mat4(&w, "X_marker_from_camera", M);
			json_key(&w, "q_wxyz");
			json_number_array(&w, q, 4);
			json_key(&w, "t_mm");
			json_number_array(&w, t, 3);
			json_kv_int(&w, "calib_utime", r->calib_utime);
			json_kv_string(&w, "method", r->method);
			json_kv_string(&w, "tool_id", r->tool_id);
			json_kv_string(&w, "camera_id", r->camera_id);
			json_kv_int(&w, "motions_total", r->motions_total);
			json_kv_int(&w, "motions_used", r->motions_used);
			json_kv_number(&w, "rot_rms_deg", r->rot_rms_deg);
			json_kv_number(&w, "trans_rms_mm", r->trans_rms_mm);
			json_kv_number(&w, "calib_ms", r->calib_ms);
			json_key(&w, "metrics");
			json_begin_object(&w);
			for (int i = 0; i < r->n_metrics; i++)
				json_kv_number(&w, r->metric_name[i], r->metric_value[i]);
			json_end_object(&w);
		}
		json_kv_int(&w, "pairs", r->pairs_used);
		json_kv_int(&w, "latency_ns", r->latency_ns);
		json_end_object(&w);
		json_finish(&w);
	} else {
		fprintf(f, "%s: %s (%s)\n", verb_word(r->verb), r->message, r->status_name);
		if (r->has_x) {
			fprintf(f, "X = T_marker_from_camera (mm), %s, tool %s, camera %s:\n", r->method, r->tool_id,
				r->camera_id);
			for (int i = 0; i < 4; i++)
				fprintf(f, "  [% .9f % .9f % .9f % 12.6f]\n", M[4 * i], M[4 * i + 1], M[4 * i + 2], M[4 * i + 3]);
			fprintf(f, "  q_wxyz = [%.12f %.12f %.12f %.12f]  t_mm = [%.6f %.6f %.6f]\n", r->X.q.w, r->X.q.x,
				r->X.q.y, r->X.q.z, r->X.t.x, r->X.t.y, r->X.t.z);
			fprintf(f, "pairs %d, motions %d of %d, residual rms %.4f deg / %.4f mm, %.0f ms\n", r->pairs_used,
				r->motions_used, r->motions_total, r->rot_rms_deg, r->trans_rms_mm, r->calib_ms);
			for (int i = 0; i < r->n_metrics; i++)
				fprintf(f, "  %-20s %.6g\n", r->metric_name[i], r->metric_value[i]);
		}
		if (r->verb == BUS_CMD_ESTIMATE_LATENCY)
			fprintf(f, "latency %.3f ms\n", (double)r->latency_ns * 1e-6);
	}
	return r->status == EC_OK ? 0 : 1;
}

static const char *dev_word(int s)
{
	static const char *const w[] = {"down", "starting", "up", "LOST"};
	return s >= 0 && s <= 3 ? w[s] : "?";
}

static const char *cal_word(int s)
{
	static const char *const w[] = {"idle", "collecting", "running", "done", "failed"};
	return s >= 0 && s <= 4 ? w[s] : "?";
}

void client_print_status(const struct client *c, const struct bus_status *s, const struct bus_tracker_health *h,
			 FILE *f)
{
	if (c->json) {
		struct json_writer w;
		json_init_file(&w, f);
		json_begin_object(&w);
		json_kv_string(&w, "version", s->version);
		json_kv_string(&w, "tracker", dev_word(s->tracker_state));
		json_kv_string(&w, "tracker_message", s->tracker_message);
		json_kv_string(&w, "camera", dev_word(s->camera_state));
		json_kv_string(&w, "camera_message", s->camera_message);
		json_kv_string(&w, "calibration", cal_word(s->calib_state));
		json_kv_string(&w, "calibration_message", s->calib_message);
		json_kv_number(&w, "tracker_hz", s->tracker_hz);
		json_kv_number(&w, "camera_hz", s->camera_hz);
		json_kv_number(&w, "pair_hz", s->pair_hz);
		json_kv_int(&w, "tracker_frames", s->tracker_frames);
		json_kv_int(&w, "camera_frames", s->camera_frames);
		json_kv_int(&w, "pairs", s->pairs);
		json_kv_int(&w, "drops_no_tracker", s->drops_no_tracker);
		json_kv_int(&w, "drops_too_fast", s->drops_too_fast);
		json_kv_int(&w, "drops_no_grid", s->drops_no_grid);
		json_kv_int(&w, "bus_decode_errors", s->bus_decode_errors);
		json_kv_int(&w, "commands", s->commands);
		json_kv_int(&w, "pairs_collected", s->pairs_collected);
		json_kv_int(&w, "pairs_capacity", s->pairs_capacity);
		json_kv_int(&w, "latency_ns", s->latency_ns);
		json_kv_bool(&w, "has_result", s->has_result);
		if (h) {
			json_key(&w, "tracker_health");
			client_health_json(&w, h);
		}
		json_end_object(&w);
		json_finish(&w);
		return;
	}
	fprintf(f, "endocald %s\n", s->version);
	fprintf(f, "tracker      %-8s %5.1f Hz  %s\n", dev_word(s->tracker_state), s->tracker_hz, s->tracker_message);
	fprintf(f, "camera       %-8s %5.1f Hz  %s\n", dev_word(s->camera_state), s->camera_hz, s->camera_message);
	fprintf(f, "pairs        %5.1f Hz, %lld in all; dropped: %lld no tracker, %lld too fast, %lld no grid\n",
		s->pair_hz, (long long)s->pairs, (long long)s->drops_no_tracker, (long long)s->drops_too_fast,
		(long long)s->drops_no_grid);
	fprintf(f, "collection   %d of %d pairs, latency %.3f ms\n", s->pairs_collected, s->pairs_capacity,
		(double)s->latency_ns * 1e-6);
	fprintf(f, "calibration  %s: %s%s\n", cal_word(s->calib_state), s->calib_message,
		s->has_result ? "" : " (none loaded)");
	fprintf(f, "bus          %lld commands answered, %lld malformed messages\n", (long long)s->commands,
		(long long)s->bus_decode_errors);
	if (h)
		client_health_text(f, h);
}

void client_close(struct client *c) { bus_close(&c->bus); }
