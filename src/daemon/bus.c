/*
 * bus.c — the LCM bus of endocal (bus.h); the only file that includes <lcm/lcm.h>.
 *
 * Out: each message struct of bus.h is mapped onto the lcm-gen struct (pointers
 * into the caller's fixed fields, a stack array for variable-length members) and
 * encoded with the generated <type>_encode into struct bus.tx, then lcm_publish'ed.
 *
 * In: lcm_subscribe delivers raw bytes to on_raw(), which decodes them with the
 * reader below. The LCM wire format (LCM type specification): an 8-byte big-endian
 * fingerprint of the top-level type, then the fields in declaration order, all
 * integers and IEEE floats big-endian, booleans as one byte, strings as an int32
 * length that counts the terminating NUL followed by that many bytes, arrays as
 * their elements one after another with the length taken from an earlier field;
 * nested structs carry no fingerprint of their own. The generated decoders are not
 * used because they malloc per string and array and do not check a string length
 * before using it (a negative one makes them memcpy through a NULL pointer).
 * Invariant of the reader: it never reads outside [data, data + size), never writes
 * outside the destination struct, and on the first fault sets an error that sticks.
 */
#include "endocal/bus.h"
#include "endocal/ec.h"

#include <lcm/lcm.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "endocal/endocal_camera_pose.h"
#include "endocal/endocal_check.h"
#include "endocal/endocal_command.h"
#include "endocal/endocal_pose_pair.h"
#include "endocal/endocal_progress.h"
#include "endocal/endocal_result.h"
#include "endocal/endocal_status.h"
#include "endocal/endocal_tracker_frame.h"
#include "endocal/endocal_tracker_health.h"

/* our enums are the LCM constants, so the wire values cannot drift apart */
_Static_assert(BUS_TOOL_VALID == ENDOCAL_TOOL_POSE_VALID && BUS_TOOL_MISSING == ENDOCAL_TOOL_POSE_MISSING &&
		       BUS_TOOL_DISABLED == ENDOCAL_TOOL_POSE_DISABLED,
	       "tool states");
_Static_assert(BUS_DEV_DOWN == ENDOCAL_STATUS_DEV_DOWN && BUS_DEV_STARTING == ENDOCAL_STATUS_DEV_STARTING &&
		       BUS_DEV_UP == ENDOCAL_STATUS_DEV_UP && BUS_DEV_LOST == ENDOCAL_STATUS_DEV_LOST,
	       "device states");
_Static_assert(BUS_CAL_IDLE == ENDOCAL_STATUS_CAL_IDLE && BUS_CAL_COLLECTING == ENDOCAL_STATUS_CAL_COLLECTING &&
		       BUS_CAL_RUNNING == ENDOCAL_STATUS_CAL_RUNNING && BUS_CAL_DONE == ENDOCAL_STATUS_CAL_DONE &&
		       BUS_CAL_FAILED == ENDOCAL_STATUS_CAL_FAILED,
	       "calibration states");
_Static_assert(BUS_CMD_START_COLLECT == ENDOCAL_COMMAND_START_COLLECT &&
		       BUS_CMD_STOP_COLLECT == ENDOCAL_COMMAND_STOP_COLLECT &&
		       BUS_CMD_CALIBRATE == ENDOCAL_COMMAND_CALIBRATE && BUS_CMD_CANCEL == ENDOCAL_COMMAND_CANCEL &&
		       BUS_CMD_CLEAR == ENDOCAL_COMMAND_CLEAR && BUS_CMD_GET_RESULT == ENDOCAL_COMMAND_GET_RESULT &&
		       BUS_CMD_ESTIMATE_LATENCY == ENDOCAL_COMMAND_ESTIMATE_LATENCY &&
		       BUS_CMD_RECHECK == ENDOCAL_COMMAND_RECHECK && BUS_FLAG_FORCE == ENDOCAL_COMMAND_FORCE &&
		       BUS_FLAG_ESTIMATE_OFFSET == ENDOCAL_COMMAND_ESTIMATE_OFFSET,
	       "verbs");
_Static_assert(BUS_CHECK_HOLDS == ENDOCAL_CHECK_HOLDS && BUS_CHECK_ABOVE == ENDOCAL_CHECK_ABOVE &&
		       BUS_CHECK_BROKEN == ENDOCAL_CHECK_BROKEN && BUS_CHECK_RECHECKING == ENDOCAL_CHECK_RECHECKING,
	       "check states");

/* ---- small helpers ---- */

void bus_strcpy(char *dst, int cap, const char *src)
{
	if (!dst || cap <= 0)
		return;
	if (!src)
		src = "";
	size_t n = strnlen(src, (size_t)cap - 1);
	memcpy(dst, src, n);
	dst[n] = '\0';
}

int64_t bus_utime_now(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

int64_t bus_mono_ns_now(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* 1 when s has a NUL within its cap bytes: the generated encoder calls strlen on it */
static int terminated(const char *s, int cap) { return memchr(s, '\0', (size_t)cap) != NULL; }

static endocal_pose pose_out(struct ec_pose p)
{
	endocal_pose r = {{p.q.w, p.q.x, p.q.y, p.q.z}, {p.t.x, p.t.y, p.t.z}};
	return r;
}

/* ---- encoding (generated encoders over our fixed fields) ---- */

#define STR(field) ((char *)(field))

static int enc_tracker(const struct bus_tracker_frame *m, void *buf, int cap)
{
	if (m->n_tools < 0 || m->n_tools > BUS_MAX_TOOLS)
		return EC_EARG;
	endocal_tool_pose tools[BUS_MAX_TOOLS];
	for (int i = 0; i < m->n_tools; i++) {
		const struct bus_tool *t = &m->tools[i];
		if (!terminated(t->tool_id, BUS_ID_LEN))
			return EC_EARG;
		tools[i].tool_id = STR(t->tool_id);
		tools[i].handle = (int16_t)t->handle;
		tools[i].state = (int8_t)t->state;
		tools[i].T_tracker_from_tool = pose_out(t->T_tracker_from_tool);
		tools[i].rms_mm = t->rms_mm;
		tools[i].port_status = (int32_t)t->port_status;
		tools[i].frame_number = (int32_t)t->frame_number;
	}
	endocal_tracker_frame e = {m->utime, m->t_mono_ns, (int32_t)m->frame_number, (int32_t)m->system_status,
				   (int16_t)m->n_tools, tools};
	if (endocal_tracker_frame_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_tracker_frame_encode(buf, 0, cap, &e);
}

static int enc_camera(const struct bus_camera_pose *m, void *buf, int cap)
{
	if (!terminated(m->camera_id, BUS_ID_LEN))
		return EC_EARG;
	endocal_camera_pose e = {m->utime, m->t_mono_ns, m->sequence, STR(m->camera_id), (int8_t)(m->found != 0),
				 pose_out(m->T_camera_from_grid), m->reproj_rms_px, m->n_corners};
	if (endocal_camera_pose_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_camera_pose_encode(buf, 0, cap, &e);
}

static int enc_pair(const struct bus_pose_pair *m, void *buf, int cap)
{
	endocal_pose_pair e = {m->utime, m->t_mono_ns, m->sequence, m->latency_ns, pose_out(m->H), pose_out(m->E),
			       m->collected};
	if (endocal_pose_pair_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_pose_pair_encode(buf, 0, cap, &e);
}

static int enc_status(const struct bus_status *m, void *buf, int cap)
{
	if (!terminated(m->version, BUS_ID_LEN) || !terminated(m->tracker_message, BUS_TEXT_LEN) ||
	    !terminated(m->camera_message, BUS_TEXT_LEN) || !terminated(m->calib_message, BUS_TEXT_LEN))
		return EC_EARG;
	endocal_status e = {
		.utime = m->utime,
		.t_mono_ns = m->t_mono_ns,
		.version = STR(m->version),
		.tracker_state = (int8_t)m->tracker_state,
		.tracker_message = STR(m->tracker_message),
		.camera_state = (int8_t)m->camera_state,
		.camera_message = STR(m->camera_message),
		.calib_state = (int8_t)m->calib_state,
		.calib_message = STR(m->calib_message),
		.tracker_hz = m->tracker_hz,
		.camera_hz = m->camera_hz,
		.pair_hz = m->pair_hz,
		.tracker_frames = m->tracker_frames,
		.camera_frames = m->camera_frames,
		.pairs = m->pairs,
		.drops_no_tracker = m->drops_no_tracker,
		.drops_too_fast = m->drops_too_fast,
		.drops_no_grid = m->drops_no_grid,
		.bus_decode_errors = m->bus_decode_errors,
		.commands = m->commands,
		.pairs_collected = m->pairs_collected,
		.pairs_capacity = m->pairs_capacity,
		.latency_ns = m->latency_ns,
		.has_result = (int8_t)(m->has_result != 0),
	};
	if (endocal_status_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_status_encode(buf, 0, cap, &e);
}

static int enc_command(const struct bus_command *m, void *buf, int cap)
{
	if (!terminated(m->selection, BUS_ID_LEN))
		return EC_EARG;
	endocal_command e = {m->utime,      m->request_id,      (int8_t)m->verb, STR(m->selection),
			     m->n_motions, m->theta_t_deg, (int8_t)(m->apply_latency != 0), m->flags};
	if (endocal_command_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_command_encode(buf, 0, cap, &e);
}

static int enc_result(const struct bus_result *m, void *buf, int cap)
{
	if (m->n_metrics < 0 || m->n_metrics > BUS_MAX_METRICS)
		return EC_EARG;
	if (!terminated(m->status_name, BUS_ID_LEN) || !terminated(m->message, BUS_TEXT_LEN) ||
	    !terminated(m->method, BUS_ID_LEN) || !terminated(m->tool_id, BUS_ID_LEN) ||
	    !terminated(m->camera_id, BUS_ID_LEN))
		return EC_EARG;
	char *names[BUS_MAX_METRICS];
	double values[BUS_MAX_METRICS];
	for (int i = 0; i < m->n_metrics; i++) {
		if (!terminated(m->metric_name[i], BUS_ID_LEN))
			return EC_EARG;
		names[i] = STR(m->metric_name[i]);
		values[i] = m->metric_value[i];
	}
	endocal_result e = {
		.utime = m->utime,
		.request_id = m->request_id,
		.verb = (int8_t)m->verb,
		.status = m->status,
		.status_name = STR(m->status_name),
		.message = STR(m->message),
		.has_x = (int8_t)(m->has_x != 0),
		.X = pose_out(m->X),
		.calib_utime = m->calib_utime,
		.method = STR(m->method),
		.tool_id = STR(m->tool_id),
		.camera_id = STR(m->camera_id),
		.pairs_used = m->pairs_used,
		.motions_total = m->motions_total,
		.motions_used = m->motions_used,
		.rot_rms_deg = m->rot_rms_deg,
		.trans_rms_mm = m->trans_rms_mm,
		.calib_ms = m->calib_ms,
		.latency_ns = m->latency_ns,
		.n_metrics = (int16_t)m->n_metrics,
		.metric_name = names,
		.metric_value = values,
	};
	if (endocal_result_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_result_encode(buf, 0, cap, &e);
}

static int enc_check(const struct bus_check *m, void *buf, int cap)
{
	if (!terminated(m->message, BUS_TEXT_LEN))
		return EC_EARG;
	endocal_check e = {m->utime,       m->t_mono_ns,         m->sequence,      m->overlay_err_mm,
			   m->reproj_err_px, m->rot_err_deg,     (int8_t)(m->holds != 0), (int8_t)m->state,
			   STR(m->message)};
	if (endocal_check_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_check_encode(buf, 0, cap, &e);
}

static int enc_health(const struct bus_tracker_health *m, void *buf, int cap)
{
	if (m->n_tools < 0 || m->n_tools > BUS_MAX_TOOLS || m->n_bits < 0 || m->n_bits > BUS_SYS_BITS)
		return EC_EARG;
	if (!terminated(m->state, sizeof m->state) || !terminated(m->transport, sizeof m->transport) ||
	    !terminated(m->port, sizeof m->port) || !terminated(m->firmware, sizeof m->firmware) ||
	    !terminated(m->mode, sizeof m->mode))
		return EC_EARG;
	endocal_tool_health tools[BUS_MAX_TOOLS];
	for (int i = 0; i < m->n_tools; i++) {
		const struct bus_tool_health *t = &m->tools[i];
		if (!terminated(t->tool_id, sizeof t->tool_id) || !terminated(t->port, sizeof t->port) ||
		    !terminated(t->serial, sizeof t->serial))
			return EC_EARG;
		tools[i] = (endocal_tool_health){
			.tool_id = STR(t->tool_id),
			.handle = (int16_t)t->handle,
			.wired = (int8_t)(t->wired != 0),
			.port = STR(t->port),
			.serial = STR(t->serial),
			.state = (int8_t)t->state,
			.port_status = (int32_t)t->port_status,
			.valid = t->valid,
			.missing = t->missing,
			.out_of_volume = t->out_of_volume,
			.partially_in_volume = t->partially_in_volume,
		};
	}
	int64_t bits[BUS_SYS_BITS];
	memcpy(bits, m->sys_frames, sizeof bits);
	endocal_tracker_health e = {
		.utime = m->utime,
		.t_mono_ns = m->t_mono_ns,
		.state = STR(m->state),
		.transport = STR(m->transport),
		.port = STR(m->port),
		.firmware = STR(m->firmware),
		.mode = STR(m->mode),
		.baud = m->baud,
		.system_status = (int32_t)m->system_status,
		.frames = m->frames,
		.n_bits = (int16_t)m->n_bits,
		.sys_frames = bits,
		.frames_lost = m->frames_lost,
		.frames_lost_stalled = m->frames_lost_stalled,
		.frames_lost_down = m->frames_lost_down,
		.crc_errors = m->crc_errors,
		.timeouts = m->timeouts,
		.reconnects = m->reconnects,
		.setups = m->setups,
		.n_tools = (int16_t)m->n_tools,
		.tools = tools,
	};
	if (endocal_tracker_health_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_tracker_health_encode(buf, 0, cap, &e);
}

static int enc_progress(const struct bus_progress *m, void *buf, int cap)
{
	if (!terminated(m->advice, BUS_TEXT_LEN))
		return EC_EARG;
	endocal_progress e = {
		.utime = m->utime,
		.request_id = m->request_id,
		.pairs = m->pairs,
		.motions = m->motions,
		.predicted_rot_err_deg = m->predicted_rot_err_deg,
		.predicted_trans_err_mm = m->predicted_trans_err_mm,
		.g_spread_mm = m->g_spread_mm,
		.has_x = (int8_t)(m->has_x != 0),
		.X = pose_out(m->X),
		.accept_rot_deg = m->accept_rot_deg,
		.accept_trans_mm = m->accept_trans_mm,
		.accept_g_spread_mm = m->accept_g_spread_mm,
		.coverage = m->coverage,
		.weakest_axis = {m->weakest_axis[0], m->weakest_axis[1], m->weakest_axis[2]},
		.covered_cells = m->covered_cells,
		.advice = STR(m->advice),
		.ready = (int8_t)(m->ready != 0),
		.estimate_ms = m->estimate_ms,
	};
	if (endocal_progress_encoded_size(&e) > cap)
		return EC_ECAPACITY;
	return endocal_progress_encode(buf, 0, cap, &e);
}

int bus_encode(enum bus_type type, const void *m, void *buf, int cap)
{
	if (!m || !buf || cap <= 0)
		return EC_EARG;
	int n;
	switch (type) {
	case BUS_T_TRACKER: n = enc_tracker(m, buf, cap); break;
	case BUS_T_CAMERA: n = enc_camera(m, buf, cap); break;
	case BUS_T_PAIR: n = enc_pair(m, buf, cap); break;
	case BUS_T_STATUS: n = enc_status(m, buf, cap); break;
	case BUS_T_COMMAND: n = enc_command(m, buf, cap); break;
	case BUS_T_RESULT: n = enc_result(m, buf, cap); break;
	case BUS_T_CHECK: n = enc_check(m, buf, cap); break;
	case BUS_T_HEALTH: n = enc_health(m, buf, cap); break;
	case BUS_T_PROGRESS: n = enc_progress(m, buf, cap); break;
	default: return EC_EARG;
	}
	/* the generated encoder returns -1 only when out of room, checked above */
	return n < 0 && n != EC_EARG && n != EC_ECAPACITY ? EC_ECAPACITY : n;
}

/* ---- decoding: a bounds-checked reader of the wire format ---- */

struct rd {
	const uint8_t *p;
	uint32_t n, off;
	int err;   /* first fault: EC_EPROTO or EC_ECAPACITY; sticks */
	const char *why;   /* that fault in words (static text) */
	uint32_t at;       /* byte offset where it was found */
};

/* records the first fault only: the later ones follow from it */
static void fault(struct rd *r, int err, const char *why)
{
	if (r->err)
		return;
	r->err = err;
	r->why = why;
	r->at = r->off;
}

static const uint8_t *take(struct rd *r, uint32_t len)
{
	if (r->err)
		return NULL;
	if (len > r->n - r->off) {
		fault(r, EC_EPROTO, "message too short (truncated)");
		return NULL;
	}
	const uint8_t *q = r->p + r->off;
	r->off += len;
	return q;
}

static uint64_t be(struct rd *r, uint32_t len)
{
	const uint8_t *q = take(r, len);
	uint64_t v = 0;
	if (q)
		for (uint32_t i = 0; i < len; i++)
			v = (v << 8) | q[i];
	return v;
}

static int8_t rd_i8(struct rd *r) { return (int8_t)(uint8_t)be(r, 1); }
static int16_t rd_i16(struct rd *r) { return (int16_t)(uint16_t)be(r, 2); }
static int32_t rd_i32(struct rd *r) { return (int32_t)(uint32_t)be(r, 4); }
static int64_t rd_i64(struct rd *r) { return (int64_t)be(r, 8); }
static double rd_f64(struct rd *r)
{
	uint64_t u = be(r, 8);
	double d;
	memcpy(&d, &u, sizeof d);
	return d;
}
static float rd_f32(struct rd *r)
{
	uint32_t u = (uint32_t)be(r, 4);
	float f;
	memcpy(&f, &u, sizeof f);
	return f;
}

/* int32 length including the NUL, then the bytes; the last one must be the NUL */
static void rd_str(struct rd *r, char *dst, int cap)
{
	uint32_t at = r->off;   /* faults below are reported at the length field */
	int32_t len = rd_i32(r);
	if (r->err)
		return;
	if (len < 1 || (uint32_t)len > r->n - r->off) {
		fault(r, EC_EPROTO, "a string's length field is out of range");
		r->at = at;
		return;
	}
	const uint8_t *q = r->p + r->off;
	if (q[len - 1] != 0) {
		fault(r, EC_EPROTO, "a string does not end with its NUL");
		r->at = at;
		return;
	}
	if (len > cap) {
		fault(r, EC_ECAPACITY, "a string is longer than endocal's field holds");
		r->at = at;
		return;
	}
	memcpy(dst, q, (size_t)len);
	r->off += (uint32_t)len;
}

static struct ec_pose rd_pose(struct rd *r)
{
	struct ec_pose p;
	p.q.w = rd_f64(r);
	p.q.x = rd_f64(r);
	p.q.y = rd_f64(r);
	p.q.z = rd_f64(r);
	p.t.x = rd_f64(r);
	p.t.y = rd_f64(r);
	p.t.z = rd_f64(r);
	return p;
}

static void rd_hash(struct rd *r, int64_t want)
{
	uint32_t at = r->off;
	if (rd_i64(r) != want && !r->err) {
		fault(r, EC_EPROTO, "wrong type fingerprint (another LCM type)");
		r->at = at;
	}
}

/* a count field of an array: negative is a framing fault, too many a capacity one */
static int rd_count16(struct rd *r, int max)
{
	int n = rd_i16(r);
	if (r->err)
		return 0;
	if (n < 0) {
		fault(r, EC_EPROTO, "an array's count field is negative");
		return 0;
	}
	if (n > max) {
		fault(r, EC_ECAPACITY, "an array holds more elements than endocal's capacity");
		return 0;
	}
	return n;
}

static void dec_tracker(struct rd *r, struct bus_tracker_frame *m)
{
	rd_hash(r, __endocal_tracker_frame_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	m->frame_number = (uint32_t)rd_i32(r);
	m->system_status = (uint32_t)rd_i32(r);
	int n = rd_count16(r, BUS_MAX_TOOLS);
	for (int i = 0; i < n && !r->err; i++) {
		struct bus_tool *t = &m->tools[i];
		rd_str(r, t->tool_id, BUS_ID_LEN);
		t->handle = rd_i16(r);
		t->state = rd_i8(r);
		t->T_tracker_from_tool = rd_pose(r);
		t->rms_mm = rd_f64(r);
		t->port_status = (uint32_t)rd_i32(r);
		t->frame_number = (uint32_t)rd_i32(r);
		if (!r->err)
			m->n_tools = i + 1;
	}
}

static void dec_camera(struct rd *r, struct bus_camera_pose *m)
{
	rd_hash(r, __endocal_camera_pose_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	m->sequence = rd_i64(r);
	rd_str(r, m->camera_id, BUS_ID_LEN);
	m->found = rd_i8(r) != 0;
	m->T_camera_from_grid = rd_pose(r);
	m->reproj_rms_px = rd_f64(r);
	m->n_corners = rd_i32(r);
}

static void dec_pair(struct rd *r, struct bus_pose_pair *m)
{
	rd_hash(r, __endocal_pose_pair_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	m->sequence = rd_i64(r);
	m->latency_ns = rd_i64(r);
	m->H = rd_pose(r);
	m->E = rd_pose(r);
	m->collected = rd_i32(r);
}

static void dec_status(struct rd *r, struct bus_status *m)
{
	rd_hash(r, __endocal_status_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	rd_str(r, m->version, BUS_ID_LEN);
	m->tracker_state = rd_i8(r);
	rd_str(r, m->tracker_message, BUS_TEXT_LEN);
	m->camera_state = rd_i8(r);
	rd_str(r, m->camera_message, BUS_TEXT_LEN);
	m->calib_state = rd_i8(r);
	rd_str(r, m->calib_message, BUS_TEXT_LEN);
	m->tracker_hz = rd_f32(r);
	m->camera_hz = rd_f32(r);
	m->pair_hz = rd_f32(r);
	m->tracker_frames = rd_i64(r);
	m->camera_frames = rd_i64(r);
	m->pairs = rd_i64(r);
	m->drops_no_tracker = rd_i64(r);
	m->drops_too_fast = rd_i64(r);
	m->drops_no_grid = rd_i64(r);
	m->bus_decode_errors = rd_i64(r);
	m->commands = rd_i64(r);
	m->pairs_collected = rd_i32(r);
	m->pairs_capacity = rd_i32(r);
	m->latency_ns = rd_i64(r);
	m->has_result = rd_i8(r) != 0;
}

static void dec_command(struct rd *r, struct bus_command *m)
{
	rd_hash(r, __endocal_command_get_hash());
	m->utime = rd_i64(r);
	m->request_id = rd_i64(r);
	m->verb = rd_i8(r);
	rd_str(r, m->selection, BUS_ID_LEN);
	m->n_motions = rd_i32(r);
	m->theta_t_deg = rd_f64(r);
	m->apply_latency = rd_i8(r) != 0;
	m->flags = rd_i32(r);
}

static void dec_result(struct rd *r, struct bus_result *m)
{
	rd_hash(r, __endocal_result_get_hash());
	m->utime = rd_i64(r);
	m->request_id = rd_i64(r);
	m->verb = rd_i8(r);
	m->status = rd_i32(r);
	rd_str(r, m->status_name, BUS_ID_LEN);
	rd_str(r, m->message, BUS_TEXT_LEN);
	m->has_x = rd_i8(r) != 0;
	m->X = rd_pose(r);
	m->calib_utime = rd_i64(r);
	rd_str(r, m->method, BUS_ID_LEN);
	rd_str(r, m->tool_id, BUS_ID_LEN);
	rd_str(r, m->camera_id, BUS_ID_LEN);
	m->pairs_used = rd_i32(r);
	m->motions_total = rd_i32(r);
	m->motions_used = rd_i32(r);
	m->rot_rms_deg = rd_f64(r);
	m->trans_rms_mm = rd_f64(r);
	m->calib_ms = rd_f64(r);
	m->latency_ns = rd_i64(r);
	int n = rd_count16(r, BUS_MAX_METRICS);
	for (int i = 0; i < n; i++)
		rd_str(r, m->metric_name[i], BUS_ID_LEN);
	for (int i = 0; i < n; i++)
		m->metric_value[i] = rd_f64(r);
	if (!r->err)
		m->n_metrics = n;
}

static void dec_check(struct rd *r, struct bus_check *m)
{
	rd_hash(r, __endocal_check_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	m->sequence = rd_i64(r);
	m->overlay_err_mm = rd_f64(r);
	m->reproj_err_px = rd_f64(r);
	m->rot_err_deg = rd_f64(r);
	m->holds = rd_i8(r) != 0;
	m->state = rd_i8(r);
	rd_str(r, m->message, BUS_TEXT_LEN);
}

static void dec_health(struct rd *r, struct bus_tracker_health *m)
{
	rd_hash(r, __endocal_tracker_health_get_hash());
	m->utime = rd_i64(r);
	m->t_mono_ns = rd_i64(r);
	rd_str(r, m->state, sizeof m->state);
	rd_str(r, m->transport, sizeof m->transport);
	rd_str(r, m->port, sizeof m->port);
	rd_str(r, m->firmware, sizeof m->firmware);
	rd_str(r, m->mode, sizeof m->mode);
	m->baud = rd_i32(r);
	m->system_status = (uint32_t)rd_i32(r);
	m->frames = rd_i64(r);
	int nb = rd_count16(r, BUS_SYS_BITS);
	for (int i = 0; i < nb; i++)
		m->sys_frames[i] = rd_i64(r);
	if (!r->err)
		m->n_bits = nb;
	m->frames_lost = rd_i64(r);
	m->frames_lost_stalled = rd_i64(r);
	m->frames_lost_down = rd_i64(r);
	m->crc_errors = rd_i64(r);
	m->timeouts = rd_i64(r);
	m->reconnects = rd_i64(r);
	m->setups = rd_i64(r);
	int n = rd_count16(r, BUS_MAX_TOOLS);
	for (int i = 0; i < n && !r->err; i++) {
		struct bus_tool_health *t = &m->tools[i];
		rd_str(r, t->tool_id, sizeof t->tool_id);
		t->handle = rd_i16(r);
		t->wired = rd_i8(r) != 0;
		rd_str(r, t->port, sizeof t->port);
		rd_str(r, t->serial, sizeof t->serial);
		t->state = rd_i8(r);
		t->port_status = (uint32_t)rd_i32(r);
		t->valid = rd_i64(r);
		t->missing = rd_i64(r);
		t->out_of_volume = rd_i64(r);
		t->partially_in_volume = rd_i64(r);
		if (!r->err)
			m->n_tools = i + 1;
	}
}

static void dec_progress(struct rd *r, struct bus_progress *m)
{
	rd_hash(r, __endocal_progress_get_hash());
	m->utime = rd_i64(r);
	m->request_id = rd_i64(r);
	m->pairs = rd_i32(r);
	m->motions = rd_i32(r);
	m->predicted_rot_err_deg = rd_f64(r);
	m->predicted_trans_err_mm = rd_f64(r);
	m->g_spread_mm = rd_f64(r);
	m->has_x = rd_i8(r) != 0;
	m->X = rd_pose(r);
	m->accept_rot_deg = rd_f64(r);
	m->accept_trans_mm = rd_f64(r);
	m->accept_g_spread_mm = rd_f64(r);
	m->coverage = rd_f64(r);
	for (int k = 0; k < 3; k++)
		m->weakest_axis[k] = rd_f64(r);
	m->covered_cells = rd_i32(r);
	rd_str(r, m->advice, BUS_TEXT_LEN);
	m->ready = rd_i8(r) != 0;
	m->estimate_ms = rd_f64(r);
}

/* Decodes into out (zeroed first); on a fault out keeps the fields read before it.
 * A field read after the fault reads as 0 (be() returns 0), so it stays zero. */
static int decode_partial(enum bus_type type, const void *data, uint32_t size, union bus_any *out,
			  char *why, size_t why_cap)
{
	memset(out, 0, sizeof *out);
	struct rd r = {data, size, 0, 0, NULL, 0};
	switch (type) {
	case BUS_T_TRACKER: dec_tracker(&r, &out->tracker); break;
	case BUS_T_CAMERA: dec_camera(&r, &out->camera); break;
	case BUS_T_PAIR: dec_pair(&r, &out->pair); break;
	case BUS_T_STATUS: dec_status(&r, &out->status); break;
	case BUS_T_COMMAND: dec_command(&r, &out->command); break;
	case BUS_T_RESULT: dec_result(&r, &out->result); break;
	case BUS_T_CHECK: dec_check(&r, &out->check); break;
	case BUS_T_HEALTH: dec_health(&r, &out->health); break;
	case BUS_T_PROGRESS: dec_progress(&r, &out->progress); break;
	default: return EC_EARG;
	}
	if (!r.err && r.off != r.n) {
		r.at = r.off;   /* trailing bytes: not the message we think it is */
		fault(&r, EC_EPROTO, "bytes left over after the last field");
	}
	if (r.err && why)
		snprintf(why, why_cap, "%s (at byte %u of %u)", r.why, (unsigned)r.at, (unsigned)size);
	return r.err;
}

static size_t type_size(enum bus_type type)
{
	switch (type) {
	case BUS_T_TRACKER: return sizeof(struct bus_tracker_frame);
	case BUS_T_CAMERA: return sizeof(struct bus_camera_pose);
	case BUS_T_PAIR: return sizeof(struct bus_pose_pair);
	case BUS_T_STATUS: return sizeof(struct bus_status);
	case BUS_T_COMMAND: return sizeof(struct bus_command);
	case BUS_T_RESULT: return sizeof(struct bus_result);
	case BUS_T_CHECK: return sizeof(struct bus_check);
	case BUS_T_HEALTH: return sizeof(struct bus_tracker_health);
	case BUS_T_PROGRESS: return sizeof(struct bus_progress);
	}
	return 0;
}

int bus_decode(enum bus_type type, const void *data, uint32_t size, void *out)
{
	return bus_decode_why(type, data, size, out, NULL, 0);
}

int bus_decode_why(enum bus_type type, const void *data, uint32_t size, void *out, char *why, size_t cap)
{
	if ((!data && size) || !out || !type_size(type))
		return EC_EARG;
	union bus_any tmp;
	int rc = decode_partial(type, data ? data : "", size, &tmp, why, cap);
	if (rc == EC_OK)
		memcpy(out, &tmp, type_size(type));
	return rc;
}

/* ---- the LCM side ---- */

static void on_raw(const lcm_recv_buf_t *rbuf, const char *channel, void *user)
{
	(void)channel;
	struct bus_sub *s = user;
	struct bus *b = s->bus;
	b->received++;
	union bus_any *m = &b->rx;
	int rc = decode_partial(s->type, rbuf->data ? rbuf->data : "", rbuf->data ? rbuf->data_size : 0, m,
				b->decode_error, sizeof b->decode_error);
	if (rc != EC_OK)
		b->decode_errors++;
	s->fn(s->ctx, rc, m);
}

int bus_open(struct bus *b, const char *url)
{
	if (!b)
		return EC_EARG;
	lcm_t *l = lcm_create(url ? url : BUS_DEFAULT_URL);
	if (!l)
		return EC_ESYS;
	memset(b, 0, offsetof(struct bus, rx));
	b->lcm = l;
	return EC_OK;
}

void bus_close(struct bus *b)
{
	if (!b || !b->lcm)
		return;
	for (int i = 0; i < b->n_subs; i++)
		if (b->subs[i].lcm_sub)
			lcm_unsubscribe(b->lcm, b->subs[i].lcm_sub);
	lcm_destroy(b->lcm);
	b->lcm = NULL;
	b->n_subs = 0;
}

int bus_fd(const struct bus *b)
{
	if (!b || !b->lcm)
		return -1;
	return lcm_get_fileno(b->lcm);
}

int bus_handle_wait(struct bus *b, int timeout_ms)
{
	if (!b || !b->lcm || timeout_ms < 0)
		return EC_EARG;
	int rc = lcm_handle_timeout(b->lcm, timeout_ms);
	if (rc > 0)
		return EC_OK;
	return rc == 0 ? EC_EAGAIN : EC_ESYS;
}

int bus_handle(struct bus *b) { return bus_handle_wait(b, 0); }

int bus_subscribe(struct bus *b, const char *channel, enum bus_type type, bus_handler fn, void *ctx)
{
	if (!b || !b->lcm || !channel || !fn || !type_size(type))
		return EC_EARG;
	if (b->n_subs >= BUS_MAX_SUBS)
		return EC_ECAPACITY;
	struct bus_sub *s = &b->subs[b->n_subs];
	s->bus = b;
	s->type = type;
	s->fn = fn;
	s->ctx = ctx;
	s->lcm_sub = lcm_subscribe(b->lcm, channel, on_raw, s);
	if (!s->lcm_sub)
		return EC_ESYS;
	/* LCM drops messages beyond 30 waiting per subscription: a burst of commands
	 * would lose some unanswered */
	lcm_subscription_set_queue_capacity(s->lcm_sub, BUS_QUEUE);
	b->n_subs++;
	return EC_OK;
}

static int publish(struct bus *b, const char *channel, enum bus_type type, const void *m)
{
	if (!b || !b->lcm || !channel || !m)
		return EC_EARG;
	int n = bus_encode(type, m, b->tx, (int)sizeof b->tx);
	if (n < 0)
		return n;
	if (lcm_publish(b->lcm, channel, b->tx, (unsigned)n) != 0)
		return EC_ESYS;
	b->published++;
	return EC_OK;
}

int bus_publish_tracker(struct bus *b, const char *channel, const struct bus_tracker_frame *m)
{
	return publish(b, channel, BUS_T_TRACKER, m);
}
int bus_publish_camera(struct bus *b, const char *channel, const struct bus_camera_pose *m)
{
	return publish(b, channel, BUS_T_CAMERA, m);
}
int bus_publish_pair(struct bus *b, const char *channel, const struct bus_pose_pair *m)
{
	return publish(b, channel, BUS_T_PAIR, m);
}
int bus_publish_status(struct bus *b, const char *channel, const struct bus_status *m)
{
	return publish(b, channel, BUS_T_STATUS, m);
}
int bus_publish_command(struct bus *b, const char *channel, const struct bus_command *m)
{
	return publish(b, channel, BUS_T_COMMAND, m);
}
int bus_publish_result(struct bus *b, const char *channel, const struct bus_result *m)
{
	return publish(b, channel, BUS_T_RESULT, m);
}

int bus_publish_check(struct bus *b, const char *channel, const struct bus_check *m)
{
	return publish(b, channel, BUS_T_CHECK, m);
}

int bus_publish_health(struct bus *b, const char *channel, const struct bus_tracker_health *m)
{
	return publish(b, channel, BUS_T_HEALTH, m);
}

int bus_publish_progress(struct bus *b, const char *channel, const struct bus_progress *m)
{
	return publish(b, channel, BUS_T_PROGRESS, m);
}

int bus_publish_raw(struct bus *b, const char *channel, const void *data, uint32_t n)
{
	if (!b || !b->lcm || !channel || (!data && n))
		return EC_EARG;
	if (n > BUS_MSG_MAX)
		return EC_ECAPACITY;
	if (lcm_publish(b->lcm, channel, data ? data : "", n) != 0)
		return EC_ESYS;
	b->published++;
	return EC_OK;
}
