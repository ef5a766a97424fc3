/*
 * config.c — endocald.conf and command-line overrides (config.h).
 *
 * One table describes every key: its type, where it lives in struct config, its range,
 * whether it is live (SIGHUP) and its help line. Parsing, formatting, the restart check
 * and the help text all walk the same table, so a key cannot be parsed but not printed.
 * Every value is parsed into a copy of struct config that replaces the caller's only
 * when the whole operation succeeded.
 */
#include "endocal/config.h"
#include "endocal/accept.h"
#include "endocal/bus.h"
#include "endocal/ec.h"
#include "endocal/ndi_proto.h"
#include "endocal/vq.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

enum ktype {
	K_STR,      /* char[size] */
	K_INT,      /* int, [lo, hi] */
	K_LONG,     /* long, [lo, hi] */
	K_U32,      /* uint32_t, [lo, hi] */
	K_I64,      /* int64_t, [lo, hi] */
	K_U64,      /* uint64_t, any */
	K_DBL,      /* double, [lo, hi] */
	K_CHOICE,   /* int: index into choices */
	K_FOURCC,   /* uint32_t: auto or four characters */
	K_BOARD,    /* board_cols, board_rows from "CxR" */
	K_TOOL,     /* appends to tool_rom; "" clears */
	K_BAUD,     /* long: a rate the Polaris' COMM command has a code for */
	K_FAULT,    /* double[2]: "D@T", an amount D within [lo, hi] at T >= 0 seconds; "off" = 0@0 */
};

struct key {
	const char *name;
	enum ktype type;
	size_t off, size;
	double lo, hi;
	const char *const *choices;
	int live;
	const char *help;
};

static const char *const camera_sources[] = {"v4l2", "synthetic", "replay", NULL};
static const char *const tracker_modes[] = {"auto", "bx", "tx", NULL};
static const char *const transports[] = {"serialport", "tty", "tcp", NULL};
static const char *const selections[] = {"vq", "temporal", "all", NULL};
static const char *const off_on[] = {"off", "on", NULL};
static const char *const synth_motions[] = {"hand", "roll", NULL};   /* enum synth_motion */

#define F(field) offsetof(struct config, field), sizeof(((struct config *)0)->field)

static const struct key keys[] = {
	{"serial.port", K_STR, F(serial_port), 0, 0, NULL, 0, "serial device of the Polaris; with serial.transport = tcp HOST[:PORT] (port 8765 by default)"},
	{"serial.baud", K_BAUD, F(serial_baud), 0, 0, NULL, 0, "rate after COMM: 9600 ... 1228739"},
	{"serial.transport", K_STR, F(serial_transport), 0, 0, transports, 0,
	 "serialport (libserialport), tty (termios: pseudo-terminals, the emulator) or tcp (Polaris Vega/Lyra over Ethernet)"},
	{"serial.break_pidfile", K_STR, F(serial_break_pidfile), 0, 0, NULL, 0,
	 "tty transport only: pid file of the emulator, signalled SIGUSR1 as the serial break (read again at each break)"},
	{"tracker.mode", K_CHOICE, F(tracker_mode), 0, 0, tracker_modes, 0, "auto, bx or tx replies"},
	{"tool", K_TOOL, F(tool_rom), 0, 0, NULL, 0, "tool ROM file (repeat per tool, in order; empty clears)"},
	{"tracker.marker_tool", K_U32, F(marker_tool), 0, CONFIG_MAX_TOOLS - 1, NULL, 0,
	 "index of the endoscope's marker tree among the tools"},
	{"tracker.rt_priority", K_INT, F(rt_priority), 0, 99, NULL, 0,
	 "SCHED_FIFO priority of the tracker thread, 0 = normal scheduling"},
	{"camera.source", K_CHOICE, F(camera_source), 0, 0, camera_sources, 0, "v4l2, synthetic or replay"},
	{"camera.device", K_STR, F(camera_device), 0, 0, NULL, 0, "V4L2 capture device"},
	{"camera.width", K_U32, F(camera_width), 0, 16384, NULL, 0, "pixels, 0 = the driver's"},
	{"camera.height", K_U32, F(camera_height), 0, 16384, NULL, 0, "pixels, 0 = the driver's"},
	{"camera.fps", K_U32, F(camera_fps), 0, 1000, NULL, 0, "frames per second, 0 = the driver's"},
	{"camera.format", K_FOURCC, F(camera_fourcc), 0, 0, NULL, 0, "auto, GREY, YUYV or MJPG"},
	{"camera.id", K_STR, F(camera_id), 0, 0, NULL, 0, "camera name written with the result"},
	{"camera.replay_dir", K_STR, F(replay_dir), 0, 0, NULL, 0, "directory of recorded frames (replay)"},
	{"camera.replay_stamps", K_STR, F(replay_stamps), 0, 0, NULL, 0,
	 "time-stamp list of the replay (empty: DIR/stamps.txt)"},
	{"camera.intrinsics", K_STR, F(intrinsics), 0, 0, NULL, 0, "OpenCV YAML/XML camera model"},
	{"board.size", K_BOARD, F(board_cols), 0, 0, NULL, 0, "inner corners CxR, C + R odd"},
	{"board.square_mm", K_DBL, F(board_square_mm), 0.01, 1000, NULL, 0, "side of one square, mm"},
	{"vision.max_rms_px", K_DBL, F(vision_max_rms_px), 0.01, 100, NULL, 0,
	 "grid poses with a larger reprojection RMS are refused"},
	{"synth.seed", K_U64, F(synth_seed), 0, 0, NULL, 0, "synthetic session seed (shared with polaris-sim)"},
	{"synth.fps", K_DBL, F(synth_fps), 1, 240, NULL, 0, "synthetic camera frame rate"},
	{"synth.session_frames", K_U32, F(synth_session_frames), 2, 1000000, NULL, 0,
	 "frames of the endocal synth session that polaris-sim plays"},
	{"synth.session_rate_hz", K_DBL, F(synth_session_rate_hz), 0.1, 1000, NULL, 0, "rate of that session"},
	{"synth.noise", K_DBL, F(synth_noise), 0, 50, NULL, 0, "grey-level noise of the rendered images"},
	{"synth.motion", K_CHOICE, F(synth_motion), 0, 0, synth_motions, 0,
	 "hand (the default hand-held session) or roll (every rotation about the shaft)"},
	{"synth.epoch_ns", K_I64, F(synth_epoch_ns), 0, 9.2e18, NULL, 0,
	 "CLOCK_MONOTONIC ns of session time 0 (0: first frame of each tracker session)"},
	{"synth.stall_at_s", K_DBL, F(synth_stall_at_s), 0, 86400, NULL, 0,
	 "fault injection: the synthetic camera stalls at this session time (0: never)"},
	{"synth.stall_s", K_DBL, F(synth_stall_s), 0, 3600, NULL, 0, "fault injection: for this long"},
	{"camera.synthetic_head_turn_deg", K_FAULT, F(synth_head_turn), -180, 180, NULL, 0,
	 "fault injection: D@T, the synthetic camera's head turns D deg about the optical axis T s after start"},
	{"camera.synthetic_eye_stream", K_STR, F(synth_eye_stream), 0, 0, NULL, 0,
	 "a recorded eye stream (stamped CSV t,x,y,z,qw,qx,qy,qz of T_camera_from_grid in mm, t in s of session "
	 "time, as endocal calibrate --eye reads) the synthetic camera renders instead of its session; the grid is "
	 "out of view before, after and across gaps over 50 ms"},
	{"camera.synthetic_grid_move_mm", K_FAULT, F(synth_grid_move), -1000, 1000, NULL, 0,
	 "fault injection: D@T, the synthetic grid slides D mm along its x axis T s after start"},
	{"check.max_overlay_mm", K_DBL, F(check_max_overlay_mm), 0.01, 1000, NULL, 1,
	 "live check: overlay error (RMS over the grid corners) above this ..."},
	{"check.max_rot_deg", K_DBL, F(check_max_rot_deg), 0.01, 180, NULL, 1,
	 "live check: ... or rotation error above this ..."},
	{"check.window_s", K_DBL, F(check_window_s), 0.01, 3600, NULL, 1,
	 "live check: ... for this long: the calibration no longer holds"},
	{"check.recheck_s", K_DBL, F(check_recheck_s), 0.1, 60, NULL, 1, "recheck: least time gathering pairs"},
	{"check.recheck_max_s", K_DBL, F(check_recheck_max_s), 0.1, 600, NULL, 1,
	 "recheck: longest, waiting for the scope to turn enough"},
	{"check.recheck_min_rot_deg", K_DBL, F(check_recheck_min_rot_deg), 0, 180, NULL, 1,
	 "recheck: rotation of the scope needed to tell a moved grid from a changed X"},
	{"lcm.url", K_STR, F(lcm_url), 0, 0, NULL, 0, "LCM provider URL"},
	{"state_dir", K_STR, F(state_dir), 0, 0, NULL, 0, "where handeye.json is kept"},
	{"sync.latency_ms", K_DBL, F(latency_ms), -1000, 1000, NULL, 1,
	 "camera time stamp minus tracker time stamp of the same instant"},
	{"sync.max_gap_ms", K_DBL, F(sync_max_gap_ms), 1, 1000, NULL, 1,
	 "tracker frames around an image farther apart than this: pair dropped"},
	{"sync.max_step_deg", K_DBL, F(sync_max_step_deg), 0.01, 180, NULL, 1,
	 "rotation between those frames above this: too fast, pair dropped"},
	{"sync.max_step_mm", K_DBL, F(sync_max_step_mm), 0.01, 1000, NULL, 1,
	 "translation between those frames above this: too fast, pair dropped"},
	{"collect.min_interval_ms", K_DBL, F(collect_min_interval_ms), 0, 60000, NULL, 1,
	 "least time between two collected pairs"},
	{"collect.progress_hz", K_DBL, F(collect_progress_hz), 0, 10, NULL, 1,
	 "ENDOCAL_PROGRESS estimates per second while collecting, 0 = off"},
	{"collect.auto_stop", K_CHOICE, F(collect_auto_stop), 0, 0, off_on, 1,
	 "on: the collection stops once the progress has been ready for 2 s"},
	{"collect.max_pairs", K_U32, F(collect_max_pairs), 3, EC_MAX_FRAMES, NULL, 0,
	 "pairs the collection holds at most (a calibration takes up to 4096)"},
	{"calib.selection", K_STR, F(calib_selection), 0, 0, selections, 1, "vq, temporal or all"},
	/* the daemon refuses a calibrate beyond the VQ's codebook capacity: refuse it here, at
	 * start-up, rather than on every request that takes the default */
	{"calib.n_motions", K_U32, F(calib_n_motions), 2, VQ_MAX_CODEBOOK, NULL, 1, "motions selected by VQ"},
	{"calib.theta_t_deg", K_DBL, F(calib_theta_t_deg), 0, 89, NULL, 1, "pre-selection angle threshold"},
	{"calib.accept_rot_deg", K_DBL, F(calib_accept_rot_deg), 0.001, 180, NULL, 1,
	 "acceptance limit: predicted rotation error of X, deg"},
	{"calib.accept_trans_mm", K_DBL, F(calib_accept_trans_mm), 0.001, 1000, NULL, 1,
	 "acceptance limit: predicted translation error of X, mm"},
	{"calib.accept_g_spread_mm", K_DBL, F(calib_accept_g_spread_mm), 0.001, 1000, NULL, 1,
	 "acceptance limit: RMS spread of G_i = H_i X E_i, mm"},
	{"startup.degraded_timeout_s", K_DBL, F(degraded_timeout_s), 0, 3600, NULL, 0,
	 "READY=1 after this even if tracker or camera are not up"},
};
#define N_KEYS ((int)(sizeof keys / sizeof keys[0]))

static void set_err(struct config_error *err, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void set_err(struct config_error *err, const char *fmt, ...)
{
	if (!err)
		return;
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(err->msg, sizeof err->msg, fmt, ap);
	va_end(ap);
}

void config_defaults(struct config *c)
{
	if (!c)
		return;
	memset(c, 0, sizeof *c);
	bus_strcpy(c->serial_port, CONFIG_PATH_MAX, "/dev/ttyUSB0");
	c->serial_baud = 115200;
	bus_strcpy(c->serial_transport, sizeof c->serial_transport, "serialport");
	c->tracker_mode = CONFIG_TRACK_AUTO;
	c->camera_source = CONFIG_CAMERA_V4L2;
	bus_strcpy(c->camera_device, CONFIG_PATH_MAX, "/dev/video0");
	bus_strcpy(c->camera_id, CONFIG_ID_LEN, "endoscope");
	c->board_cols = 9;
	c->board_rows = 6;
	c->board_square_mm = 5.0;
	c->vision_max_rms_px = 1.0;
	c->synth_seed = 1;
	c->synth_fps = 15;
	c->synth_session_frames = 1024;
	c->synth_session_rate_hz = 30;
	c->synth_noise = 2.0;
	bus_strcpy(c->lcm_url, CONFIG_PATH_MAX, BUS_DEFAULT_URL);
	bus_strcpy(c->state_dir, CONFIG_PATH_MAX, "/var/lib/endocal");
	c->latency_ms = 0;
	c->sync_max_gap_ms = 50;
	c->sync_max_step_deg = 5;
	c->sync_max_step_mm = 15;
	c->collect_min_interval_ms = 0;
	c->collect_progress_hz = 1;
	c->collect_auto_stop = 0;
	c->collect_max_pairs = EC_MAX_FRAMES;
	bus_strcpy(c->calib_selection, sizeof c->calib_selection, "vq");
	c->calib_n_motions = 500;
	c->calib_theta_t_deg = 15;
	c->calib_accept_rot_deg = ACCEPT_DEFAULT_ROT_DEG;
	c->calib_accept_trans_mm = ACCEPT_DEFAULT_TRANS_MM;
	c->calib_accept_g_spread_mm = ACCEPT_DEFAULT_G_SPREAD_MM;
	c->degraded_timeout_s = 20;
	c->check_max_overlay_mm = 2.0;
	c->check_max_rot_deg = 3.0;
	c->check_window_s = 1.0;
	c->check_recheck_s = 1.0;
	c->check_recheck_max_s = 5.0;
	c->check_recheck_min_rot_deg = 15.0;
}

static const struct key *find_key(const char *name)
{
	for (int i = 0; i < N_KEYS; i++)
		if (!strcmp(keys[i].name, name))
			return &keys[i];
	return NULL;
}

static int parse_double(const char *v, double *out)
{
	char *end;
	errno = 0;
	double d = strtod(v, &end);
	if (end == v || *end || errno == ERANGE || !isfinite(d))
		return -1;
	*out = d;
	return 0;
}

static int parse_ll(const char *v, long long *out)
{
	char *end;
	errno = 0;
	long long x = strtoll(v, &end, 10);
	if (end == v || *end || errno == ERANGE)
		return -1;
	*out = x;
	return 0;
}

static int choice_index(const char *const *choices, const char *v)
{
	for (int i = 0; choices[i]; i++)
		if (!strcmp(choices[i], v))
			return i;
	return -1;
}

static void list_choices(const char *const *choices, char *buf, size_t cap)
{
	buf[0] = 0;
	for (int i = 0; choices[i]; i++) {
		size_t n = strlen(buf);
		snprintf(buf + n, cap - n, "%s%s", i ? ", " : "", choices[i]);
	}
}

/* Applies one value to c (already a scratch copy). */
static int apply(struct config *c, const struct key *k, const char *v, const char *origin, struct config_error *err)
{
	char *field = (char *)c + k->off;
	long long ll;
	double d;
	char what[160];
	switch (k->type) {
	case K_STR:
		if (strlen(v) >= k->size) {
			set_err(err, "%s: key '%s': value longer than %zu bytes", origin, k->name, k->size - 1);
			return EC_EPARSE;
		}
		if (k->choices && choice_index(k->choices, v) < 0) {
			list_choices(k->choices, what, sizeof what);
			set_err(err, "%s: key '%s': '%s' is not one of: %s", origin, k->name, v, what);
			return EC_EPARSE;
		}
		memcpy(field, v, strlen(v) + 1);
		return EC_OK;
	case K_CHOICE: {
		int i = choice_index(k->choices, v);
		if (i < 0) {
			list_choices(k->choices, what, sizeof what);
			set_err(err, "%s: key '%s': '%s' is not one of: %s", origin, k->name, v, what);
			return EC_EPARSE;
		}
		*(int *)field = i;
		return EC_OK;
	}
	case K_INT:
	case K_LONG:
	case K_U32:
	case K_I64:
		if (parse_ll(v, &ll) || (double)ll < k->lo || (double)ll > k->hi) {
			set_err(err, "%s: key '%s': '%s' is not an integer in [%.0f, %.0f]", origin, k->name, v, k->lo,
				k->hi);
			return EC_EPARSE;
		}
		if (k->type == K_INT)
			*(int *)field = (int)ll;
		else if (k->type == K_LONG)
			*(long *)field = (long)ll;
		else if (k->type == K_U32)
			*(uint32_t *)field = (uint32_t)ll;
		else
			*(int64_t *)field = (int64_t)ll;
		return EC_OK;
	case K_U64: {
		char *end;
		errno = 0;
		unsigned long long u = strtoull(v, &end, 0);
		if (end == v || *end || errno == ERANGE || v[0] == '-') {
			set_err(err, "%s: key '%s': '%s' is not an unsigned integer", origin, k->name, v);
			return EC_EPARSE;
		}
		*(uint64_t *)field = (uint64_t)u;
		return EC_OK;
	}
	case K_DBL:
		if (parse_double(v, &d) || d < k->lo || d > k->hi) {
			set_err(err, "%s: key '%s': '%s' is not a number in [%g, %g]", origin, k->name, v, k->lo, k->hi);
			return EC_EPARSE;
		}
		*(double *)field = d;
		return EC_OK;
	case K_FOURCC:
		if (!strcmp(v, "auto")) {
			*(uint32_t *)field = 0;
			return EC_OK;
		}
		if (strcmp(v, "GREY") && strcmp(v, "YUYV") && strcmp(v, "MJPG")) {
			set_err(err, "%s: key '%s': '%s' is not one of: auto, GREY, YUYV, MJPG", origin, k->name, v);
			return EC_EPARSE;
		}
		*(uint32_t *)field = (uint32_t)(uint8_t)v[0] | (uint32_t)(uint8_t)v[1] << 8 |
				     (uint32_t)(uint8_t)v[2] << 16 | (uint32_t)(uint8_t)v[3] << 24;
		return EC_OK;
	case K_BOARD: {
		unsigned cols, rows;
		char tail;
		if (sscanf(v, "%ux%u%c", &cols, &rows, &tail) != 2 || cols < 2 || rows < 2 || cols > 1024 ||
		    rows > 1024) {
			set_err(err, "%s: key '%s': '%s' is not CxR inner corners (e.g. 9x6)", origin, k->name, v);
			return EC_EPARSE;
		}
		c->board_cols = cols;
		c->board_rows = rows;
		return EC_OK;
	}
	case K_TOOL:
		if (!v[0]) {
			c->n_tools = 0;
			return EC_OK;
		}
		if (c->n_tools >= CONFIG_MAX_TOOLS) {
			set_err(err, "%s: key '%s': more than %d tools", origin, k->name, CONFIG_MAX_TOOLS);
			return EC_ECAPACITY;
		}
		if (strlen(v) >= CONFIG_PATH_MAX) {
			set_err(err, "%s: key '%s': path longer than %d bytes", origin, k->name, CONFIG_PATH_MAX - 1);
			return EC_EPARSE;
		}
		bus_strcpy(c->tool_rom[c->n_tools++], CONFIG_PATH_MAX, v);
		return EC_OK;
	case K_FAULT: {
		double *f = (double *)field;
		if (!strcmp(v, "off")) {
			f[0] = f[1] = 0;
			return EC_OK;
		}
		char amount[64];
		const char *at = strchr(v, '@');
		size_t n = at ? (size_t)(at - v) : 0;
		if (!at || n == 0 || n >= sizeof amount || parse_double(at + 1, &d) || d < 0 || d > 86400) {
			set_err(err, "%s: key '%s': '%s' is not D@T (an amount, '@', seconds after start, e.g. 5@20) or off",
				origin, k->name, v);
			return EC_EPARSE;
		}
		memcpy(amount, v, n);
		amount[n] = 0;
		double a;
		if (parse_double(amount, &a) || a < k->lo || a > k->hi) {
			set_err(err, "%s: key '%s': amount '%s' is not a number in [%g, %g]", origin, k->name, amount, k->lo,
				k->hi);
			return EC_EPARSE;
		}
		f[0] = a;
		f[1] = d;
		return EC_OK;
	}
	case K_BAUD:
		if (parse_ll(v, &ll) || ll <= 0 || ll > 10000000 || ndi_proto_comm_code((long)ll) < 0) {
			set_err(err, "%s: key '%s': '%s' is not a rate of the Polaris (9600, 14400, 19200, 38400, "
				     "57600, 115200, 230400, 921600, 1228739)",
				origin, k->name, v);
			return EC_EPARSE;
		}
		*(long *)field = (long)ll;
		return EC_OK;
	}
	return EC_EARG;
}

int config_set(struct config *c, const char *key, const char *value, const char *origin, struct config_error *err)
{
	if (!c || !key || !value)
		return EC_EARG;
	if (!origin)
		origin = "command line";
	const struct key *k = find_key(key);
	if (!k) {
		set_err(err, "%s: key '%s': unknown key", origin, key);
		return EC_ENOTFOUND;
	}
	static _Thread_local struct config tmp;   /* 6 KiB: keep it off small stacks */
	tmp = *c;
	int rc = apply(&tmp, k, value, origin, err);
	if (rc == EC_OK)
		*c = tmp;
	return rc;
}

static char *trim(char *s)
{
	while (*s == ' ' || *s == '\t')
		s++;
	char *e = s + strlen(s);
	while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\r' || e[-1] == '\n'))
		*--e = 0;
	return s;
}

int config_set_arg(struct config *c, const char *arg, struct config_error *err)
{
	if (!c || !arg)
		return EC_EARG;
	char buf[CONFIG_MAX_LINE];
	if (strlen(arg) >= sizeof buf) {
		set_err(err, "command line: '%.40s...': longer than %d bytes", arg, CONFIG_MAX_LINE - 1);
		return EC_EPARSE;
	}
	memcpy(buf, arg, strlen(arg) + 1);
	char *eq = strchr(buf, '=');
	if (!eq) {
		set_err(err, "command line: '%s': expected key=value", arg);
		return EC_EPARSE;
	}
	*eq = 0;
	return config_set(c, trim(buf), trim(eq + 1), "command line", err);
}

/* Splits one line into key and value. Returns 0 (blank/comment: *key NULL), 1 (key and
 * value set), -1 (no '='), -2 (unterminated quote or text after the closing quote). */
static int split_line(char *line, char **key, char **value)
{
	*key = *value = NULL;
	char *s = trim(line);
	if (!*s || *s == '#')
		return 0;
	char *eq = strchr(s, '=');
	if (!eq)
		return -1;
	*eq = 0;
	*key = trim(s);
	char *v = eq + 1;
	while (*v == ' ' || *v == '\t')
		v++;
	if (*v == '"') {
		char *close = strchr(v + 1, '"');
		if (!close)
			return -2;
		*close = 0;
		char *rest = trim(close + 1);
		if (*rest && *rest != '#')
			return -2;
		*value = v + 1;
		return 1;
	}
	/* " #" starts a comment */
	for (char *p = v; *p; p++)
		if (*p == '#' && (p == v || p[-1] == ' ' || p[-1] == '\t')) {
			*p = 0;
			break;
		}
	*value = trim(v);
	return 1;
}

int config_load_text(struct config *c, const char *text, size_t len, const char *name, struct config_error *err)
{
	if (!c || (!text && len))
		return EC_EARG;
	if (!name)
		name = "<text>";
	static _Thread_local struct config work;
	work = *c;
	unsigned char seen[N_KEYS];
	memset(seen, 0, sizeof seen);
	size_t at = 0;
	unsigned lineno = 0;
	char line[CONFIG_MAX_LINE + 1];
	char origin[CONFIG_PATH_MAX + 32];
	while (at < len) {
		lineno++;
		const char *nl = memchr(text + at, '\n', len - at);
		size_t n = nl ? (size_t)(nl - (text + at)) : len - at;
		if (n > CONFIG_MAX_LINE) {
			set_err(err, "%s:%u: line longer than %d bytes", name, lineno, CONFIG_MAX_LINE);
			return EC_EPARSE;
		}
		memcpy(line, text + at, n);
		line[n] = 0;
		at += n + (nl ? 1 : 0);
		if (memchr(line, '\0', n)) {
			set_err(err, "%s:%u: NUL byte in the line", name, lineno);
			return EC_EPARSE;
		}
		char *key, *value;
		int r = split_line(line, &key, &value);
		if (r == 0)
			continue;
		if (r == -1) {
			set_err(err, "%s:%u: expected 'key = value'", name, lineno);
			return EC_EPARSE;
		}
		snprintf(origin, sizeof origin, "%s:%u", name, lineno);
		if (r == -2) {
			set_err(err, "%s: key '%s': unterminated quote or text after it", origin, key);
			return EC_EPARSE;
		}
		const struct key *k = find_key(key);
		if (!k) {
			set_err(err, "%s: key '%s': unknown key", origin, key);
			return EC_EPARSE;
		}
		int ki = (int)(k - keys);
		if (seen[ki] && k->type != K_TOOL) {
			set_err(err, "%s: key '%s': given twice in this file", origin, key);
			return EC_EPARSE;
		}
		/* the file's first `tool` replaces the tools set so far (defaults) */
		if (k->type == K_TOOL && !seen[ki])
			work.n_tools = 0;
		seen[ki] = 1;
		int rc = apply(&work, k, value, origin, err);
		if (rc != EC_OK)
			return rc;
	}
	*c = work;
	return EC_OK;
}

int config_load_file(struct config *c, const char *path, struct config_error *err)
{
	if (!c || !path)
		return EC_EARG;
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	if (fd < 0) {
		int e = errno;
		set_err(err, "%s: %s", path, strerror(e));
		return e == ENOENT ? EC_ENOTFOUND : EC_ESYS;
	}
	static _Thread_local char text[65536];
	size_t len = 0;
	for (;;) {
		ssize_t k = read(fd, text + len, sizeof text - len);
		if (k < 0 && errno == EINTR)
			continue;
		if (k < 0) {
			int e = errno;
			close(fd);
			set_err(err, "%s: %s", path, strerror(e));
			return EC_ESYS;
		}
		if (k == 0)
			break;
		len += (size_t)k;
		if (len == sizeof text) {
			close(fd);
			set_err(err, "%s: larger than %zu bytes", path, sizeof text - 1);
			return EC_ECAPACITY;
		}
	}
	close(fd);
	return config_load_text(c, text, len, path, err);
}

int config_check(const struct config *c, struct config_error *err)
{
	if (!c)
		return EC_EARG;
	if (!c->serial_port[0]) {
		set_err(err, "configuration: key 'serial.port': empty");
		return EC_EPARSE;
	}
	if (c->n_tools == 0) {
		set_err(err, "configuration: key 'tool': no tool ROM file given (the endoscope's marker tree)");
		return EC_EPARSE;
	}
	if (c->marker_tool >= c->n_tools) {
		set_err(err, "configuration: key 'tracker.marker_tool': %u, but only %u tool(s) given", c->marker_tool,
			c->n_tools);
		return EC_EPARSE;
	}
	if ((c->board_cols + c->board_rows) % 2 == 0) {
		set_err(err, "configuration: key 'board.size': %ux%u: C + R must be odd (a symmetric board has two "
			     "poses)",
			c->board_cols, c->board_rows);
		return EC_EPARSE;
	}
	if (c->camera_source == CONFIG_CAMERA_V4L2 && !c->camera_device[0]) {
		set_err(err, "configuration: key 'camera.device': empty, but camera.source is v4l2");
		return EC_EPARSE;
	}
	if (c->camera_source == CONFIG_CAMERA_REPLAY && !c->replay_dir[0]) {
		set_err(err, "configuration: key 'camera.replay_dir': empty, but camera.source is replay");
		return EC_EPARSE;
	}
	if (c->camera_source != CONFIG_CAMERA_SYNTHETIC && !c->intrinsics[0]) {
		set_err(err, "configuration: key 'camera.intrinsics': empty (only the synthetic camera has built-in "
			     "intrinsics)");
		return EC_EPARSE;
	}
	if (c->camera_source != CONFIG_CAMERA_SYNTHETIC && c->synth_eye_stream[0]) {
		set_err(err, "configuration: key 'camera.synthetic_eye_stream': the synthetic camera's, but camera.source "
			     "is %s",
			config_camera_source_name(c->camera_source));
		return EC_EPARSE;
	}
	if (c->camera_source != CONFIG_CAMERA_SYNTHETIC && (c->synth_head_turn[0] != 0 || c->synth_grid_move[0] != 0)) {
		set_err(err, "configuration: key '%s': a fault of the synthetic camera, but camera.source is %s",
			c->synth_head_turn[0] != 0 ? "camera.synthetic_head_turn_deg" : "camera.synthetic_grid_move_mm",
			config_camera_source_name(c->camera_source));
		return EC_EPARSE;
	}
	if (c->check_recheck_max_s < c->check_recheck_s) {
		set_err(err, "configuration: key 'check.recheck_max_s': %g s, shorter than check.recheck_s (%g s)",
			c->check_recheck_max_s, c->check_recheck_s);
		return EC_EPARSE;
	}
	if (!c->lcm_url[0]) {
		set_err(err, "configuration: key 'lcm.url': empty");
		return EC_EPARSE;
	}
	if (!c->state_dir[0]) {
		set_err(err, "configuration: key 'state_dir': empty");
		return EC_EPARSE;
	}
	return EC_OK;
}

const char *config_restart_key(const struct config *a, const struct config *b)
{
	if (!a || !b)
		return NULL;
	for (int i = 0; i < N_KEYS; i++) {
		const struct key *k = &keys[i];
		if (k->live)
			continue;
		if (k->type == K_TOOL) {
			if (a->n_tools != b->n_tools || memcmp(a->tool_rom, b->tool_rom, sizeof a->tool_rom))
				return k->name;
			continue;
		}
		size_t size = k->type == K_BOARD ? 2 * sizeof(uint32_t) : k->size;
		if (k->type == K_STR) {
			if (strcmp((const char *)a + k->off, (const char *)b + k->off))
				return k->name;
		} else if (memcmp((const char *)a + k->off, (const char *)b + k->off, size)) {
			return k->name;
		}
	}
	return NULL;
}

static int value_text(const struct config *c, const struct key *k, char *buf, size_t cap)
{
	const char *field = (const char *)c + k->off;
	switch (k->type) {
	case K_STR: return snprintf(buf, cap, "\"%s\"", field);
	case K_CHOICE: return snprintf(buf, cap, "%s", k->choices[*(const int *)field]);
	case K_INT: return snprintf(buf, cap, "%d", *(const int *)field);
	case K_LONG:
	case K_BAUD: return snprintf(buf, cap, "%ld", *(const long *)field);
	case K_U32: return snprintf(buf, cap, "%u", *(const uint32_t *)field);
	case K_I64: return snprintf(buf, cap, "%lld", (long long)*(const int64_t *)field);
	case K_U64: return snprintf(buf, cap, "%llu", (unsigned long long)*(const uint64_t *)field);
	case K_DBL: return snprintf(buf, cap, "%.17g", *(const double *)field);
	case K_FOURCC: {
		uint32_t f = *(const uint32_t *)field;
		if (!f)
			return snprintf(buf, cap, "auto");
		return snprintf(buf, cap, "%c%c%c%c", (char)(f & 0xff), (char)(f >> 8 & 0xff), (char)(f >> 16 & 0xff),
				(char)(f >> 24));
	}
	case K_BOARD: return snprintf(buf, cap, "%ux%u", c->board_cols, c->board_rows);
	case K_TOOL: return snprintf(buf, cap, "(list)");
	case K_FAULT: {
		const double *f = (const double *)field;
		if (f[0] == 0)
			return snprintf(buf, cap, "off");
		return snprintf(buf, cap, "%.17g@%.17g", f[0], f[1]);
	}
	}
	return snprintf(buf, cap, "?");
}

int config_format(const struct config *c, char *buf, size_t cap)
{
	if (!c || !buf || cap == 0)
		return EC_EARG;
	size_t len = 0;
	char v[CONFIG_PATH_MAX + 8];
	buf[0] = 0;
	for (int i = 0; i < N_KEYS; i++) {
		const struct key *k = &keys[i];
		int n;
		if (k->type == K_TOOL) {
			if (c->n_tools == 0) {
				n = snprintf(buf + len, cap - len, "tool = \"\"\n");
				if (n < 0 || (size_t)n >= cap - len)
					goto full;
				len += (size_t)n;
			}
			for (uint32_t t = 0; t < c->n_tools; t++) {
				n = snprintf(buf + len, cap - len, "tool = \"%s\"\n", c->tool_rom[t]);
				if (n < 0 || (size_t)n >= cap - len)
					goto full;
				len += (size_t)n;
			}
			continue;
		}
		value_text(c, k, v, sizeof v);
		n = snprintf(buf + len, cap - len, "%s = %s\n", k->name, v);
		if (n < 0 || (size_t)n >= cap - len)
			goto full;
		len += (size_t)n;
	}
	return (int)len;
full:
	buf[len] = 0;
	return EC_ECAPACITY;
}

int config_key_count(void) { return N_KEYS; }

int config_key_info(int i, const char **name, const char **help, int *live)
{
	if (i < 0 || i >= N_KEYS)
		return EC_EARG;
	if (name)
		*name = keys[i].name;
	if (help)
		*help = keys[i].help;
	if (live)
		*live = keys[i].live;
	return EC_OK;
}

const char *config_camera_source_name(int source)
{
	if (source < 0 || source > CONFIG_CAMERA_REPLAY)
		return "?";
	return camera_sources[source];
}
