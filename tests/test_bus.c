/*
 * test_bus.c — the LCM bus over memq:// (in-process): every message type round-trips
 * field by field; malformed input (truncated at every offset, flipped bits, random
 * bytes, hostile length fields, wrong fingerprints, trailing bytes) is counted and
 * reported, never crashes, and leaves bus_decode's output untouched; every return
 * code of bus.h is exercised.
 */
#include "ec_test.h"

#include <string.h>

/* the bus itself, to reach on_raw() and decode_partial() */
#include "../src/daemon/bus.c"

#define N_RANDOM 3000
#define GUARD 0xA5

static struct ec_pose pose_n(double k)
{
	struct ec_pose p = {ec_quat_normalize((struct ec_quat){1, 0.1 * k, -0.2, 0.3}), {k, -2 * k, 3.5 * k}};
	return p;
}

static void assert_pose_equal(struct ec_pose a, struct ec_pose b)
{
	/* doubles travel bit-exactly */
	assert_memory_equal(&a, &b, sizeof a);
}

static void fill_tracker(struct bus_tracker_frame *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 1700000000123456;
	m->t_mono_ns = 987654321012;
	m->frame_number = 0xfffffff0u;   /* beyond int32: must survive as uint32 */
	m->system_status = 0x80;
	m->n_tools = 3;
	for (int i = 0; i < 3; i++) {
		struct bus_tool *t = &m->tools[i];
		snprintf(t->tool_id, sizeof t->tool_id, "tool-%d", i);
		t->handle = 10 + i;
		t->state = i == 1 ? BUS_TOOL_MISSING : BUS_TOOL_VALID;
		t->T_tracker_from_tool = pose_n(i + 1);
		t->rms_mm = 0.125 * i;
		t->port_status = 0x31;
		t->frame_number = 1000u + (unsigned)i;
	}
}

static void fill_result(struct bus_result *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 42;
	m->request_id = -7;
	m->verb = BUS_CMD_CALIBRATE;
	m->status = EC_ENUMERIC;
	bus_strcpy(m->status_name, BUS_ID_LEN, ec_name(EC_ENUMERIC));
	bus_strcpy(m->message, BUS_TEXT_LEN, "degenerate motions");
	m->has_x = 1;
	m->X = pose_n(0.5);
	m->calib_utime = 41;
	bus_strcpy(m->method, BUS_ID_LEN, "cga+vq");
	bus_strcpy(m->tool_id, BUS_ID_LEN, "scope");
	bus_strcpy(m->camera_id, BUS_ID_LEN, "cam0");
	m->pairs_used = 300;
	m->motions_total = 44850;
	m->motions_used = 500;
	m->rot_rms_deg = 0.0123;
	m->trans_rms_mm = 0.456;
	m->calib_ms = 81.5;
	m->latency_ns = -3000000;
	m->n_metrics = BUS_MAX_METRICS;
	for (int i = 0; i < BUS_MAX_METRICS; i++) {
		snprintf(m->metric_name[i], BUS_ID_LEN, "metric_%d", i);
		m->metric_value[i] = i * 1.5 - 3;
	}
}

static void fill_status(struct bus_status *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 1;
	m->t_mono_ns = 2;
	bus_strcpy(m->version, BUS_ID_LEN, "0.1.0");
	m->tracker_state = BUS_DEV_LOST;
	bus_strcpy(m->tracker_message, BUS_TEXT_LEN, "no reply from /dev/ttyUSB0");
	m->camera_state = BUS_DEV_UP;
	m->calib_state = BUS_CAL_COLLECTING;
	bus_strcpy(m->calib_message, BUS_TEXT_LEN, "collecting");
	m->tracker_hz = 60.0f;
	m->camera_hz = 29.97f;
	m->pair_hz = 29.5f;
	m->tracker_frames = 3;
	m->camera_frames = 4;
	m->pairs = 5;
	m->drops_no_tracker = 6;
	m->drops_too_fast = 7;
	m->drops_no_grid = 8;
	m->bus_decode_errors = 9;
	m->commands = 10;
	m->pairs_collected = 11;
	m->pairs_capacity = 1024;
	m->latency_ns = 12;
	m->has_result = 1;
}

static void fill_command(struct bus_command *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 5;
	m->request_id = 0x123456789abcLL;
	m->verb = BUS_CMD_CALIBRATE;
	bus_strcpy(m->selection, BUS_ID_LEN, "vq");
	m->n_motions = 500;
	m->theta_t_deg = 15;
	m->apply_latency = 1;
	m->flags = BUS_FLAG_FORCE | BUS_FLAG_ESTIMATE_OFFSET;
}

/* ---- receiver ---- */

struct rx {
	int calls, last_status;
	union bus_any last;
};

static void on_msg(void *ctx, int status, const void *msg)
{
	struct rx *r = ctx;
	r->calls++;
	r->last_status = status;
	memcpy(&r->last, msg, sizeof r->last);
}

static void drain(struct bus *b)
{
	int n = 0;
	while (bus_handle(b) == EC_OK)
		n++;
	assert_true(n >= 0);
}

static void test_roundtrip_all_types(void **state)
{
	(void)state;
	static struct bus b;
	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	assert_true(bus_fd(&b) >= 0);
	static struct rx r[6];
	memset(r, 0, sizeof r);
	assert_int_equal(bus_subscribe(&b, BUS_CH_TRACKER, BUS_T_TRACKER, on_msg, &r[0]), EC_OK);
	assert_int_equal(bus_subscribe(&b, BUS_CH_CAMERA, BUS_T_CAMERA, on_msg, &r[1]), EC_OK);
	assert_int_equal(bus_subscribe(&b, BUS_CH_PAIR, BUS_T_PAIR, on_msg, &r[2]), EC_OK);
	assert_int_equal(bus_subscribe(&b, BUS_CH_STATUS, BUS_T_STATUS, on_msg, &r[3]), EC_OK);
	assert_int_equal(bus_subscribe(&b, BUS_CH_COMMAND, BUS_T_COMMAND, on_msg, &r[4]), EC_OK);
	assert_int_equal(bus_subscribe(&b, BUS_CH_RESULT, BUS_T_RESULT, on_msg, &r[5]), EC_OK);
	assert_int_equal(bus_handle(&b), EC_EAGAIN);

	static struct bus_tracker_frame tf;
	fill_tracker(&tf);
	struct bus_camera_pose cp = {11, 22, 33, "cam0", 1, pose_n(2), 0.31, 54};
	struct bus_pose_pair pp = {1, 2, 3, -4000, pose_n(3), pose_n(4), 17};
	static struct bus_status st;
	fill_status(&st);
	struct bus_command cmd;
	fill_command(&cmd);
	static struct bus_result res;
	fill_result(&res);

	assert_int_equal(bus_publish_tracker(&b, BUS_CH_TRACKER, &tf), EC_OK);
	assert_int_equal(bus_publish_camera(&b, BUS_CH_CAMERA, &cp), EC_OK);
	assert_int_equal(bus_publish_pair(&b, BUS_CH_PAIR, &pp), EC_OK);
	assert_int_equal(bus_publish_status(&b, BUS_CH_STATUS, &st), EC_OK);
	assert_int_equal(bus_publish_command(&b, BUS_CH_COMMAND, &cmd), EC_OK);
	assert_int_equal(bus_publish_result(&b, BUS_CH_RESULT, &res), EC_OK);
	drain(&b);
	for (int i = 0; i < 6; i++) {
		assert_int_equal(r[i].calls, 1);
		assert_int_equal(r[i].last_status, EC_OK);
	}
	assert_int_equal(b.decode_errors, 0);
	assert_int_equal(b.published, 6);
	assert_int_equal(b.received, 6);

	const struct bus_tracker_frame *t = &r[0].last.tracker;
	assert_int_equal(t->utime, tf.utime);
	assert_int_equal(t->t_mono_ns, tf.t_mono_ns);
	assert_int_equal(t->frame_number, tf.frame_number);
	assert_int_equal(t->system_status, tf.system_status);
	assert_int_equal(t->n_tools, 3);
	for (int i = 0; i < 3; i++) {
		assert_string_equal(t->tools[i].tool_id, tf.tools[i].tool_id);
		assert_int_equal(t->tools[i].handle, tf.tools[i].handle);
		assert_int_equal(t->tools[i].state, tf.tools[i].state);
		assert_pose_equal(t->tools[i].T_tracker_from_tool, tf.tools[i].T_tracker_from_tool);
		assert_true(t->tools[i].rms_mm == tf.tools[i].rms_mm);
		assert_int_equal(t->tools[i].port_status, tf.tools[i].port_status);
		assert_int_equal(t->tools[i].frame_number, tf.tools[i].frame_number);
	}
	const struct bus_camera_pose *c = &r[1].last.camera;
	assert_int_equal(c->utime, 11);
	assert_int_equal(c->t_mono_ns, 22);
	assert_int_equal(c->sequence, 33);
	assert_string_equal(c->camera_id, "cam0");
	assert_int_equal(c->found, 1);
	assert_pose_equal(c->T_camera_from_grid, cp.T_camera_from_grid);
	assert_true(c->reproj_rms_px == 0.31);
	assert_int_equal(c->n_corners, 54);
	const struct bus_pose_pair *p = &r[2].last.pair;
	assert_int_equal(p->latency_ns, -4000);
	assert_int_equal(p->sequence, 3);
	assert_pose_equal(p->H, pp.H);
	assert_pose_equal(p->E, pp.E);
	assert_int_equal(p->collected, 17);
	/* status, command and result hold no padding-dependent content after the zeroing
	 * of fill_*, so a byte comparison checks every field at once */
	assert_memory_equal(&r[3].last.status, &st, sizeof st);
	assert_memory_equal(&r[4].last.command, &cmd, sizeof cmd);
	assert_memory_equal(&r[5].last.result, &res, sizeof res);
	bus_close(&b);
	bus_close(&b);   /* twice is safe */
	assert_true(bus_fd(&b) < 0);
}

/* ---- malformed input ---- */

static int encode(enum bus_type type, const void *m, uint8_t *buf, int cap)
{
	int n = bus_encode(type, m, buf, cap);
	assert_true(n > 0);
	return n;
}

static void fill_progress(struct bus_progress *m)
{
	memset(m, 0, sizeof *m);   /* padding too, for the byte comparison */
	m->utime = 1700000000123456;
	m->request_id = 77;
	m->pairs = 412;
	m->motions = 3055;
	m->predicted_rot_err_deg = 0.125;
	m->predicted_trans_err_mm = 0.75;
	m->g_spread_mm = 1.5;
	m->has_x = 1;
	m->X = pose_n(5);
	m->accept_rot_deg = 0.5;
	m->accept_trans_mm = 1.5;
	m->accept_g_spread_mm = 5;
	m->coverage = 11.0 / 19;
	m->weakest_axis[0] = 0.6, m->weakest_axis[1] = -0.8, m->weakest_axis[2] = 0;
	m->covered_cells = (1 << 18) | 5;
	bus_strcpy(m->advice, BUS_TEXT_LEN, "tilt the scope up and down (about its x axis)");
	m->ready = 1;
	m->estimate_ms = 153.25;
}

/* ENDOCAL_PROGRESS: every field through memq and back; NaN (no estimate) survives;
 * a cut anywhere is a protocol error with the output untouched; an advice without
 * its NUL is refused on the way out */
static void test_progress_roundtrip(void **state)
{
	(void)state;
	static struct bus b;
	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	static struct rx r;
	memset(&r, 0, sizeof r);
	assert_int_equal(bus_subscribe(&b, BUS_CH_PROGRESS, BUS_T_PROGRESS, on_msg, &r), EC_OK);
	static struct bus_progress m, out;
	fill_progress(&m);
	assert_int_equal(bus_publish_progress(&b, BUS_CH_PROGRESS, &m), EC_OK);
	drain(&b);
	assert_int_equal(r.calls, 1);
	assert_int_equal(r.last_status, EC_OK);
	assert_memory_equal(&r.last.progress, &m, sizeof m);
	bus_close(&b);

	static uint8_t buf[BUS_MSG_MAX];
	m.predicted_rot_err_deg = NAN;
	m.ready = 0;
	int n = encode(BUS_T_PROGRESS, &m, buf, sizeof buf);
	assert_int_equal(bus_decode(BUS_T_PROGRESS, buf, (uint32_t)n, &out), EC_OK);
	assert_true(isnan(out.predicted_rot_err_deg));
	assert_int_equal(out.ready, 0);
	assert_string_equal(out.advice, m.advice);
	for (int len = 0; len < n; len++) {
		memset(&out, GUARD, sizeof out);
		assert_int_equal(bus_decode(BUS_T_PROGRESS, buf, (uint32_t)len, &out), EC_EPROTO);
		for (size_t k = 0; k < sizeof out; k++)
			assert_int_equal(((uint8_t *)&out)[k], GUARD);
	}
	/* decoded as another type: wrong fingerprint */
	static struct bus_result res;
	assert_int_equal(bus_decode(BUS_T_RESULT, buf, (uint32_t)n, &res), EC_EPROTO);
	memset(m.advice, 'a', sizeof m.advice);
	assert_int_equal(bus_encode(BUS_T_PROGRESS, &m, buf, sizeof buf), EC_EARG);
}


/* ---- ENDOCAL_CHECK ---- */

static void fill_check(struct bus_check *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 1700000000654321;
	m->t_mono_ns = 123456789012345;
	m->sequence = 4242;
	m->overlay_err_mm = 6.25;
	m->reproj_err_px = NAN;   /* no corners: NaN travels as it is */
	m->rot_err_deg = 5.125;
	m->holds = 0;
	m->state = BUS_CHECK_BROKEN;
	snprintf(m->message, sizeof m->message, "calibration no longer holds (overlay %.1f mm): recalibrate", 6.3);
}

static void test_check_roundtrip_and_faults(void **state)
{
	(void)state;
	static struct bus_check m, out;
	fill_check(&m);
	/* over the bus, to a subscriber */
	struct bus b;
	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	static struct rx r;
	memset(&r, 0, sizeof r);
	assert_int_equal(bus_subscribe(&b, BUS_CH_CHECK, BUS_T_CHECK, on_msg, &r), EC_OK);
	assert_int_equal(bus_publish_check(&b, BUS_CH_CHECK, &m), EC_OK);
	assert_int_equal(bus_handle(&b), EC_OK);
	assert_int_equal(r.calls, 1);
	assert_int_equal(r.last_status, EC_OK);
	assert_memory_equal(&r.last.check, &m, sizeof m);
	/* the generated decoder reads what we wrote (the wire format is LCM's) */
	static uint8_t buf[BUS_MSG_MAX];
	int n = encode(BUS_T_CHECK, &m, buf, sizeof buf);
	endocal_check g;
	assert_int_equal(endocal_check_decode(buf, 0, n, &g), n);
	assert_int_equal(g.sequence, 4242);
	assert_true(isnan(g.reproj_err_px));
	assert_double_equal(g.overlay_err_mm, 6.25, 0);
	assert_int_equal(g.state, ENDOCAL_CHECK_BROKEN);
	assert_string_equal(g.message, m.message);
	endocal_check_decode_cleanup(&g);
	/* cut anywhere: a protocol error, output untouched */
	for (int len = 0; len < n; len++) {
		memset(&out, GUARD, sizeof out);
		assert_int_equal(bus_decode(BUS_T_CHECK, buf, (uint32_t)len, &out), EC_EPROTO);
		assert_int_equal(((uint8_t *)&out)[0], GUARD);
	}
	/* not a check: another type's fingerprint */
	static struct bus_result res;
	fill_result(&res);
	int nr = encode(BUS_T_RESULT, &res, buf, sizeof buf);
	assert_int_equal(bus_decode(BUS_T_CHECK, buf, (uint32_t)nr, &out), EC_EPROTO);
	/* an unterminated message is refused before encoding */
	memset(m.message, 'x', sizeof m.message);
	assert_int_equal(bus_publish_check(&b, BUS_CH_CHECK, &m), EC_EARG);
	bus_close(&b);
}

static void fill_health(struct bus_tracker_health *m)
{
	memset(m, 0, sizeof *m);
	m->utime = 1700000000000001;
	m->t_mono_ns = 123456789;
	bus_strcpy(m->state, sizeof m->state, "TRACKING");
	bus_strcpy(m->transport, sizeof m->transport, "tcp");
	bus_strcpy(m->port, sizeof m->port, "192.168.1.20:8765");
	bus_strcpy(m->firmware, sizeof m->firmware, "024.001");
	bus_strcpy(m->mode, sizeof m->mode, "BX");
	m->baud = 0;
	m->system_status = 0x0300;  /* diagnostic pending, temperature out of range */
	m->frames = 3600;
	m->n_bits = BUS_SYS_BITS;
	for (int b = 0; b < BUS_SYS_BITS; b++)
		m->sys_frames[b] = b * 7;
	m->frames_lost = 1;
	m->frames_lost_stalled = 1;
	m->frames_lost_down = 22;
	m->crc_errors = 3;
	m->timeouts = 4;
	m->reconnects = 5;
	m->setups = 6;
	m->n_tools = 2;
	for (int i = 0; i < 2; i++) {
		struct bus_tool_health *x = &m->tools[i];
		snprintf(x->tool_id, sizeof x->tool_id, i ? "wired-01" : "scope");
		x->handle = i + 1;
		x->wired = i;
		bus_strcpy(x->port, sizeof x->port, i ? "01" : "");
		bus_strcpy(x->serial, sizeof x->serial, i ? "3A1F0001" : "");
		x->state = i ? BUS_TOOL_MISSING : BUS_TOOL_VALID;
		x->port_status = i ? 0x71 : 0x31;
		x->valid = 3000 - i;
		x->missing = 600 + i;
		x->out_of_volume = 59 * i;
		x->partially_in_volume = 2 * i;
	}
}

/* ENDOCAL_TRACKER_HEALTH: round trip, every truncation refused with the output
 * untouched, a tool count over the capacity refused at encoding. */
static void test_health_roundtrip(void **state)
{
	(void)state;
	static struct bus b;
	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	static struct rx r;
	memset(&r, 0, sizeof r);
	assert_int_equal(bus_subscribe(&b, BUS_CH_TRACKER_HEALTH, BUS_T_HEALTH, on_msg, &r), EC_OK);
	static struct bus_tracker_health h, out;
	fill_health(&h);
	assert_int_equal(bus_publish_health(&b, BUS_CH_TRACKER_HEALTH, &h), EC_OK);
	drain(&b);
	assert_int_equal(r.calls, 1);
	assert_int_equal(r.last_status, EC_OK);
	assert_memory_equal(&r.last.health, &h, sizeof h);
	bus_close(&b);

	static uint8_t buf[BUS_MSG_MAX];
	int n = encode(BUS_T_HEALTH, &h, buf, sizeof buf);
	for (int len = 0; len < n; len++) {
		memset(&out, GUARD, sizeof out);
		assert_int_equal(bus_decode(BUS_T_HEALTH, buf, (uint32_t)len, &out), EC_EPROTO);
		for (size_t k = 0; k < sizeof out; k++)
			assert_int_equal(((uint8_t *)&out)[k], GUARD);
	}
	assert_int_equal(bus_decode(BUS_T_HEALTH, buf, (uint32_t)n, &out), EC_OK);
	assert_memory_equal(&out, &h, sizeof h);
	/* a status message is not a health message (fingerprint) */
	static struct bus_status st;
	fill_status(&st);
	n = encode(BUS_T_STATUS, &st, buf, sizeof buf);
	assert_int_equal(bus_decode(BUS_T_HEALTH, buf, (uint32_t)n, &out), EC_EPROTO);
	h.n_tools = BUS_MAX_TOOLS + 1;
	assert_int_equal(bus_encode(BUS_T_HEALTH, &h, buf, sizeof buf), EC_EARG);
	h.n_tools = 1;
	h.n_bits = BUS_SYS_BITS + 1;
	assert_int_equal(bus_encode(BUS_T_HEALTH, &h, buf, sizeof buf), EC_EARG);
	h.n_bits = 0;
	memset(h.tools[0].serial, 'x', sizeof h.tools[0].serial); /* not terminated */
	assert_int_equal(bus_encode(BUS_T_HEALTH, &h, buf, sizeof buf), EC_EARG);
}

static void test_truncation_at_every_offset(void **state)
{
	(void)state;
	static uint8_t buf[BUS_MSG_MAX];
	static struct bus_result res;
	fill_result(&res);
	int n = encode(BUS_T_RESULT, &res, buf, sizeof buf);
	static struct bus_result out;
	for (int len = 0; len < n; len++) {
		memset(&out, GUARD, sizeof out);
		assert_int_equal(bus_decode(BUS_T_RESULT, buf, (uint32_t)len, &out), EC_EPROTO);
		for (size_t k = 0; k < sizeof out; k++)
			assert_int_equal(((uint8_t *)&out)[k], GUARD);   /* untouched */
	}
	assert_int_equal(bus_decode(BUS_T_RESULT, buf, (uint32_t)n, &out), EC_OK);
	assert_memory_equal(&out, &res, sizeof res);

	static struct bus_tracker_frame tf, tout;
	fill_tracker(&tf);
	n = encode(BUS_T_TRACKER, &tf, buf, sizeof buf);
	for (int len = 0; len < n; len++)
		assert_int_equal(bus_decode(BUS_T_TRACKER, buf, (uint32_t)len, &tout), EC_EPROTO);
	/* one byte too many */
	buf[n] = 0;
	assert_int_equal(bus_decode(BUS_T_TRACKER, buf, (uint32_t)n + 1, &tout), EC_EPROTO);
}

static void test_wrong_fingerprint(void **state)
{
	(void)state;
	uint8_t buf[4096];
	struct bus_command cmd;
	fill_command(&cmd);
	int n = encode(BUS_T_COMMAND, &cmd, buf, sizeof buf);
	static union bus_any out;
	assert_int_equal(bus_decode(BUS_T_COMMAND, buf, (uint32_t)n, &out), EC_OK);
	assert_int_equal(bus_decode(BUS_T_RESULT, buf, (uint32_t)n, &out), EC_EPROTO);
	assert_int_equal(bus_decode(BUS_T_STATUS, buf, (uint32_t)n, &out), EC_EPROTO);
	buf[3] ^= 0x10;
	assert_int_equal(bus_decode(BUS_T_COMMAND, buf, (uint32_t)n, &out), EC_EPROTO);
}

/* big-endian writer for hand-made hostile messages */
static int put(uint8_t *b, int at, uint64_t v, int len)
{
	for (int i = len - 1; i >= 0; i--, v >>= 8)
		b[at + i] = (uint8_t)v;
	return at + len;
}

static void test_hostile_length_fields(void **state)
{
	(void)state;
	uint8_t buf[4096];
	struct bus_command cmd;
	fill_command(&cmd);
	int n = encode(BUS_T_COMMAND, &cmd, buf, sizeof buf);
	/* layout: hash 8, utime 8, request_id 8, verb 1, then the selection's length */
	const int len_at = 25;
	static struct bus_command out;
	int32_t bad[] = {-1, INT32_MIN, 0, 0x7fffffff, 1000};
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		uint8_t m[4096];
		memcpy(m, buf, (size_t)n);
		put(m, len_at, (uint32_t)bad[i], 4);
		memset(&out, GUARD, sizeof out);
		assert_int_equal(bus_decode(BUS_T_COMMAND, m, (uint32_t)n, &out), EC_EPROTO);
		assert_int_equal(((uint8_t *)&out)[0], GUARD);
	}
	/* a string without its NUL */
	uint8_t m[4096];
	memcpy(m, buf, (size_t)n);
	m[len_at + 4 + 2] = 'x';   /* "vq\0" -> "vqx" */
	assert_int_equal(bus_decode(BUS_T_COMMAND, m, (uint32_t)n, &out), EC_EPROTO);

	/* a well-formed string longer than the field: capacity, not protocol */
	int at = 0;
	at = put(m, at, 0, 8);   /* hash: patched below from a valid encoding */
	memcpy(m, buf, 8);
	at = put(m, at, 5, 8);
	at = put(m, at, 77, 8);
	at = put(m, at, BUS_CMD_CALIBRATE, 1);
	at = put(m, at, BUS_ID_LEN + 1, 4);
	memset(m + at, 'a', BUS_ID_LEN);
	m[at + BUS_ID_LEN] = 0;
	at += BUS_ID_LEN + 1;
	at = put(m, at, 500, 4);
	at = put(m, at, 0, 8);
	at = put(m, at, 0, 1);
	at = put(m, at, 0, 4);
	assert_int_equal(bus_decode(BUS_T_COMMAND, m, (uint32_t)at, &out), EC_ECAPACITY);
	/* shorten it by one: fits exactly */
	at = 25;
	at = put(m, at, BUS_ID_LEN, 4);
	memset(m + at, 'a', BUS_ID_LEN - 1);
	m[at + BUS_ID_LEN - 1] = 0;
	at += BUS_ID_LEN;
	at = put(m, at, 500, 4);
	at = put(m, at, 0, 8);
	at = put(m, at, 0, 1);
	at = put(m, at, 0, 4);
	assert_int_equal(bus_decode(BUS_T_COMMAND, m, (uint32_t)at, &out), EC_OK);
	assert_int_equal(strlen(out.selection), BUS_ID_LEN - 1);
	assert_int_equal(out.request_id, 77);

	/* array counts: negative is protocol, too many is capacity */
	static struct bus_tracker_frame tf, tout;
	fill_tracker(&tf);
	n = encode(BUS_T_TRACKER, &tf, buf, sizeof buf);
	const int count_at = 8 + 8 + 8 + 4 + 4;
	memcpy(m, buf, (size_t)n);
	put(m, count_at, (uint16_t)-2, 2);
	assert_int_equal(bus_decode(BUS_T_TRACKER, m, (uint32_t)n, &tout), EC_EPROTO);
	put(m, count_at, BUS_MAX_TOOLS + 1, 2);
	assert_int_equal(bus_decode(BUS_T_TRACKER, m, (uint32_t)n, &tout), EC_ECAPACITY);
}

static unsigned lcg(unsigned *s)
{
	*s = *s * 1103515245u + 12345u;
	return *s >> 8;
}

/* Flipped bits and random bytes: whatever comes out, the reader stays inside its
 * buffers (ASan watches) and returns one of its documented codes. */
static void test_random_and_flipped(void **state)
{
	(void)state;
	static uint8_t good[BUS_MSG_MAX], m[BUS_MSG_MAX];
	static struct bus_result res;
	fill_result(&res);
	int n = encode(BUS_T_RESULT, &res, good, sizeof good);
	unsigned s = 12345;
	static union bus_any out;
	int ok = 0, bad = 0;
	for (int i = 0; i < N_RANDOM; i++) {
		memcpy(m, good, (size_t)n);
		int flips = 1 + (int)(lcg(&s) % 4);
		for (int k = 0; k < flips; k++)
			m[8 + lcg(&s) % (unsigned)(n - 8)] ^= (uint8_t)(1u << (lcg(&s) % 8));
		int rc = bus_decode(BUS_T_RESULT, m, (uint32_t)n, &out);
		assert_true(rc == EC_OK || rc == EC_EPROTO || rc == EC_ECAPACITY);
		rc == EC_OK ? ok++ : bad++;
		/* pure noise of random length, on every type */
		uint32_t len = lcg(&s) % 300;
		for (uint32_t k = 0; k < len; k++)
			m[k] = (uint8_t)lcg(&s);
		rc = bus_decode((enum bus_type)(1 + lcg(&s) % 6), m, len, &out);
		assert_true(rc == EC_EPROTO || rc == EC_ECAPACITY);
	}
	/* flips in doubles decode fine, flips in lengths do not: both must occur */
	assert_true(ok > 0);
	assert_true(bad > 0);
}

/* A malformed command still reaches the handler, with the request id when the head
 * of the message is intact, and is counted. */
static void test_malformed_command_reaches_handler(void **state)
{
	(void)state;
	static struct bus b;
	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	static struct rx r;
	memset(&r, 0, sizeof r);
	assert_int_equal(bus_subscribe(&b, BUS_CH_COMMAND, BUS_T_COMMAND, on_msg, &r), EC_OK);
	/* raw bytes: delivered as they are, refused when too large */
	uint8_t junk[5] = {1, 2, 3, 4, 5};
	static uint8_t big[BUS_MSG_MAX + 1];
	assert_int_equal(bus_publish_raw(&b, BUS_CH_COMMAND, junk, sizeof junk), EC_OK);
	drain(&b);
	assert_int_equal(r.calls, 1);
	assert_int_equal(r.last_status, EC_EPROTO);
	assert_int_equal(bus_publish_raw(&b, BUS_CH_COMMAND, big, sizeof big), EC_ECAPACITY);
	assert_int_equal(bus_publish_raw(&b, NULL, junk, 1), EC_EARG);
	memset(&r, 0, sizeof r);
	b.decode_errors = 0;
	/* a status published on the command channel: wrong fingerprint */
	static struct bus_status st;
	fill_status(&st);
	assert_int_equal(bus_publish_status(&b, BUS_CH_COMMAND, &st), EC_OK);
	drain(&b);
	assert_int_equal(r.calls, 1);
	assert_int_equal(r.last_status, EC_EPROTO);
	assert_int_equal(r.last.command.request_id, 0);
	assert_int_equal(b.decode_errors, 1);
	/* the reason is in LCM's terms, not the serial protocol's ("framing or CRC") */
	assert_non_null(strstr(b.decode_error, "wrong type fingerprint"));
	assert_non_null(strstr(b.decode_error, "at byte 0 of"));

	/* a command whose selection length is hostile, delivered the way LCM does: the
	 * handler still hears of it, with the request id */
	struct bus_command cmd;
	fill_command(&cmd);
	uint8_t buf[4096];
	int n = encode(BUS_T_COMMAND, &cmd, buf, sizeof buf);
	put(buf, 25, (uint32_t)-5, 4);
	lcm_recv_buf_t rb = {.data = buf, .data_size = (uint32_t)n};
	on_raw(&rb, BUS_CH_COMMAND, &b.subs[0]);
	assert_int_equal(r.calls, 2);
	assert_int_equal(r.last_status, EC_EPROTO);
	assert_int_equal(r.last.command.request_id, cmd.request_id);
	assert_int_equal(b.decode_errors, 2);
	assert_non_null(strstr(b.decode_error, "a string's length field is out of range (at byte 25 of"));
	/* an empty message */
	lcm_recv_buf_t empty = {.data = NULL, .data_size = 0};
	on_raw(&empty, BUS_CH_COMMAND, &b.subs[0]);
	assert_int_equal(r.calls, 3);
	assert_int_equal(r.last_status, EC_EPROTO);
	assert_int_equal(b.decode_errors, 3);
	assert_string_equal(b.decode_error, "message too short (truncated) (at byte 0 of 0)");
	/* one byte too many */
	n = encode(BUS_T_COMMAND, &cmd, buf, sizeof buf);
	buf[n] = 0;
	lcm_recv_buf_t longer = {.data = buf, .data_size = (uint32_t)n + 1};
	on_raw(&longer, BUS_CH_COMMAND, &b.subs[0]);
	assert_int_equal(r.last_status, EC_EPROTO);
	char want[112];
	snprintf(want, sizeof want, "bytes left over after the last field (at byte %d of %d)", n, n + 1);
	assert_string_equal(b.decode_error, want);
	bus_close(&b);
}

static void test_partial_decode_keeps_request_id(void **state)
{
	(void)state;
	struct bus_command cmd;
	fill_command(&cmd);
	uint8_t buf[4096];
	int n = encode(BUS_T_COMMAND, &cmd, buf, sizeof buf);
	static union bus_any out;
	/* cut inside apply_latency (the flags after it are gone too) */
	assert_int_equal(decode_partial(BUS_T_COMMAND, buf, (uint32_t)n - 5, &out, NULL, 0), EC_EPROTO);
	assert_int_equal(out.command.request_id, cmd.request_id);
	assert_int_equal(out.command.verb, BUS_CMD_CALIBRATE);
	assert_int_equal(out.command.apply_latency, 0);   /* after the fault: zero */
	assert_int_equal(out.command.flags, 0);
	/* cut inside the flags */
	assert_int_equal(decode_partial(BUS_T_COMMAND, buf, (uint32_t)n - 3, &out, NULL, 0), EC_EPROTO);
	assert_int_equal(out.command.apply_latency, 1);
	assert_int_equal(out.command.flags, 0);
}

static void test_argument_errors(void **state)
{
	(void)state;
	static struct bus b;
	memset(&b, 0, sizeof b);
	struct bus_command cmd;
	fill_command(&cmd);
	static struct rx r;
	assert_int_equal(bus_open(NULL, "memq://"), EC_EARG);
	b.decode_errors = 99;
	assert_int_equal(bus_open(&b, "nosuchprovider://"), EC_ESYS);
	assert_int_equal(b.decode_errors, 99);   /* untouched on failure */
	b.decode_errors = 0;
	/* not open */
	assert_int_equal(bus_handle(&b), EC_EARG);
	assert_int_equal(bus_publish_command(&b, BUS_CH_COMMAND, &cmd), EC_EARG);
	assert_int_equal(bus_subscribe(&b, BUS_CH_COMMAND, BUS_T_COMMAND, on_msg, &r), EC_EARG);
	assert_true(bus_fd(&b) < 0);
	assert_true(bus_fd(NULL) < 0);

	assert_int_equal(bus_open(&b, "memq://"), EC_OK);
	assert_int_equal(bus_handle_wait(&b, -1), EC_EARG);
	assert_int_equal(bus_handle_wait(&b, 10), EC_EAGAIN);
	assert_int_equal(bus_publish_command(&b, NULL, &cmd), EC_EARG);
	assert_int_equal(bus_publish_command(&b, BUS_CH_COMMAND, NULL), EC_EARG);
	assert_int_equal(bus_subscribe(&b, BUS_CH_COMMAND, (enum bus_type)99, on_msg, &r), EC_EARG);
	assert_int_equal(bus_subscribe(&b, BUS_CH_COMMAND, BUS_T_COMMAND, NULL, &r), EC_EARG);
	/* a string filling its field without a NUL */
	memset(cmd.selection, 'x', sizeof cmd.selection);
	assert_int_equal(bus_publish_command(&b, BUS_CH_COMMAND, &cmd), EC_EARG);
	static struct bus_tracker_frame tf;
	fill_tracker(&tf);
	tf.n_tools = BUS_MAX_TOOLS + 1;
	assert_int_equal(bus_publish_tracker(&b, BUS_CH_TRACKER, &tf), EC_EARG);
	tf.n_tools = -1;
	assert_int_equal(bus_publish_tracker(&b, BUS_CH_TRACKER, &tf), EC_EARG);
	static struct bus_result res;
	fill_result(&res);
	res.n_metrics = BUS_MAX_METRICS + 1;
	assert_int_equal(bus_publish_result(&b, BUS_CH_RESULT, &res), EC_EARG);
	/* encode into a buffer too small */
	fill_result(&res);
	uint8_t small[64];
	assert_int_equal(bus_encode(BUS_T_RESULT, &res, small, sizeof small), EC_ECAPACITY);
	assert_int_equal(bus_encode((enum bus_type)0, &res, small, sizeof small), EC_EARG);
	assert_int_equal(bus_decode((enum bus_type)0, small, 4, &res), EC_EARG);
	assert_int_equal(bus_decode(BUS_T_RESULT, NULL, 4, &res), EC_EARG);
	/* subscription capacity */
	for (int i = 0; i < BUS_MAX_SUBS; i++)
		assert_int_equal(bus_subscribe(&b, "X", BUS_T_PAIR, on_msg, &r), EC_OK);
	assert_int_equal(bus_subscribe(&b, "X", BUS_T_PAIR, on_msg, &r), EC_ECAPACITY);
	bus_close(&b);
}

static void test_strcpy_truncates(void **state)
{
	(void)state;
	char f[8];
	memset(f, 'z', sizeof f);
	bus_strcpy(f, sizeof f, "0123456789");
	assert_string_equal(f, "0123456");
	bus_strcpy(f, sizeof f, NULL);
	assert_string_equal(f, "");
	assert_true(bus_utime_now() > 1500000000000000LL);
	assert_true(bus_mono_ns_now() > 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_roundtrip_all_types),
		cmocka_unit_test(test_truncation_at_every_offset),
		cmocka_unit_test(test_check_roundtrip_and_faults),
		cmocka_unit_test(test_wrong_fingerprint),
		cmocka_unit_test(test_hostile_length_fields),
		cmocka_unit_test(test_random_and_flipped),
		cmocka_unit_test(test_malformed_command_reaches_handler),
		cmocka_unit_test(test_partial_decode_keeps_request_id),
		cmocka_unit_test(test_argument_errors),
		cmocka_unit_test(test_strcpy_truncates),
		cmocka_unit_test(test_health_roundtrip),
		cmocka_unit_test(test_progress_roundtrip),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
