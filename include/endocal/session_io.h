/*
 * session_io.h — pose-pair sessions on disk: the session CSV of `endocal calibrate` and
 * `endocal synth`, and loaders for public recordings (tests/data, ../shared/data).
 *
 * Session CSV (one header line, then one row per synchronized pair):
 *   t,hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz
 *   t      seconds (file time: any origin; rows must have non-decreasing t)
 *   h...   H = T_tracker_from_marker: translation mm, unit quaternion w, x, y, z
 *   e...   E = T_camera_from_grid:    translation mm, unit quaternion w, x, y, z
 * Accepted: LF or CRLF line ends, blank lines at the end (and only there), spaces or tabs
 * around a field, a missing final newline, quaternions whose norm is within
 * SESSION_QUAT_NORM_TOL of 1 (normalized on reading). Rejected with EC_EPARSE and the
 * place in struct session_error: a header other than the one above, a field that is not
 * a number, NaN or infinite, a missing or extra field, a quaternion further from unit
 * norm, a time smaller than the previous row's, no data row at all, a line longer than
 * SESSION_MAX_LINE. More than EC_MAX_FRAMES rows: EC_ECAPACITY (line of the first row too
 * many). t_ns of a pair = llround(t * 1e9); |t| must be below SESSION_MAX_T_S.
 *
 * Every reader leaves *out untouched unless it returns EC_OK (it parses into heap
 * scratch first; this is src/io, not the allocation-free core). Writers write numbers
 * with %.17g, so a written file reads back bit for bit.
 */
#ifndef ENDOCAL_SESSION_IO_H
#define ENDOCAL_SESSION_IO_H

#include <stdint.h>
#include <stdio.h>
#include <stddef.h>

#include "endocal/motion.h"

#define SESSION_CSV_HEADER "t,hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz"
#define SESSION_QUAT_NORM_TOL 1e-3   /* | |q| - 1 | allowed before normalizing */
#define SESSION_MAX_LINE 4096        /* bytes per line, line end included */
#define SESSION_MAX_T_S 1e9          /* |t| limit, keeps t_ns inside int64 */

/* Where and why a read failed. All strings are NUL-terminated (possibly truncated). */
struct session_error {
	char file[256];   /* path as given (or the name passed to the *_parse functions) */
	uint32_t line;    /* 1-based line number; 0 when the error is not about a line */
	char field[32];   /* column name ("hqw"), "" when not about one field */
	char msg[192];    /* what was wrong, e.g. "not a number: 'abc'" */
};

/* "file:line: field 'hqw': msg" (the parts that are set) into buf; returns buf.
 * cap >= 1; output truncated to cap - 1 characters. */
char *session_error_format(const struct session_error *err, char *buf, size_t cap);

/* Parses a session CSV held in memory (text[0..len), need not be NUL-terminated); name
 * is used for err->file. Returns EC_OK, EC_EPARSE, EC_ECAPACITY, or EC_EARG (NULL text,
 * out or err) / EC_ESYS (scratch allocation failed). err is filled on every failure
 * (for EC_EARG as far as possible) and cleared on success. */
int session_csv_parse(const char *text, size_t len, const char *name, struct ec_session *out,
		      struct session_error *err);

/* Reads the file at path line by line: as session_csv_parse, plus EC_ENOTFOUND (no such
 * file) and EC_ESYS (cannot open or read: strerror(errno) in err->msg). */
int session_csv_read(const char *path, struct ec_session *out, struct session_error *err);

/* Writes the header and s->n rows to f (t = t_ns / 1e9 with %.17g; exact for
 * |t_ns| < 2^53). Returns EC_OK, EC_EARG (NULL, s->n > EC_MAX_FRAMES, a non-finite
 * pose) or EC_ESYS (a write failed). */
int session_csv_fwrite(FILE *f, const struct ec_session *s);

/* Writes to path atomically (path.tmp, fsync, rename). Same codes as session_csv_fwrite,
 * with err filled (file, msg). */
int session_csv_write(const char *path, const struct ec_session *s, struct session_error *err);

/*
 * SciKit-Surgery "viking" recordings (tests/data/sksurgery-viking-18_36_09, see
 * tests/data/README.md): per frame i = 0..n-1 the 4x4 text matrices (whitespace
 * separated, CRLF or LF)
 *   calib.device_tracking.i.txt      T_tracker_from_scopemarker
 *   calib.calib_obj_tracking.i.txt   T_tracker_from_platemarker
 *   calib.left.extrinsics.i.txt      T_camera_from_grid (E_i)
 * The plate moved, so the hand pose is the scope marker seen from the plate marker:
 *   H_i = inv(T_tracker_from_platemarker_i) * T_tracker_from_scopemarker_i,
 * and G = T_platemarker_from_grid is the constant. t_ns = i * 1e9 (no time stamps).
 * Returns EC_OK, EC_EARG (NULL, n_frames 0 or > EC_MAX_FRAMES), EC_ENOTFOUND (a file is
 * missing: err->file names it), EC_EPARSE (not 16 numbers, a non-number, trailing text,
 * or not a rigid transform within 1e-6: err names file, line and field "m<row><col>"),
 * EC_ESYS. *out untouched on failure.
 */
int session_viking_load(const char *dir, uint32_t n_frames, struct ec_session *out,
			struct session_error *err);

/*
 * ETH Zurich ASL hand_eye_calibration CSV (tests/data/ethz-prime-sense-1, see
 * tests/data/README.md): one pose per line, "t, x, y, z, qx, qy, qz, qw" — seconds,
 * METRES, Hamilton quaternion with w LAST; no header. The streams are not synchronized
 * (the Vicon file holds T_tracker_from_marker at 100 Hz, the camera file
 * T_grid_from_camera, the INVERSE of E, at ~30 Hz), so this reads one stream as stamped
 * poses, converted to mm and w-first; pairing and time offset are the caller's.
 * Times must be non-decreasing. Returns EC_OK with *n poses; EC_EPARSE (field named "t",
 * "x".."qw"; same number rules as the session CSV); EC_ECAPACITY (more than cap lines);
 * EC_ENOTFOUND, EC_ESYS, EC_EARG. out[] and *n untouched on failure.
 */
struct session_stamped_pose {
	double t_s;             /* file time, seconds */
	struct ec_pose T;       /* as stored in the file, translation in mm */
};
int session_eth_read(const char *path, struct session_stamped_pose *out, size_t cap, size_t *n,
		     struct session_error *err);

/* One pose stream in either format: SESSION_STREAM_ETHZ as session_eth_read, or
 * SESSION_STREAM_ENDOCAL, the project's stamped CSV: the header line
 * SESSION_STREAM_HEADER, then "t,x,y,z,qw,qx,qy,qz" per line (seconds, mm, w FIRST),
 * fields named as in the header in errors. Both: |t| < SESSION_STREAM_MAX_T_S, times
 * non-decreasing (equal times are the caller's to judge). line_of (NULL, or cap
 * entries) receives the 1-based line of each pose. Same return codes as
 * session_eth_read (EC_EPARSE also for a wrong header; EC_EARG for an unknown format). */
#define SESSION_STREAM_HEADER "t,x,y,z,qw,qx,qy,qz"
#define SESSION_STREAM_MAX_T_S 9e9   /* |t| limit of a stream: t_ns stays inside int64 (wall-clock stamps fit) */
enum session_stream_format { SESSION_STREAM_ENDOCAL, SESSION_STREAM_ETHZ };
int session_stream_read(const char *path, enum session_stream_format fmt, struct session_stamped_pose *out,
			uint32_t *line_of, size_t cap, size_t *n, struct session_error *err);
/* Writes poses p[0 .. n-1] as a SESSION_STREAM_ENDOCAL file, atomically (path.tmp,
 * fsync, rename), numbers with %.17g. Returns EC_OK, EC_EARG (NULL, a non-finite pose,
 * time going back), EC_ENOTFOUND / EC_ESYS (with err filled). */
int session_stream_write(const char *path, const struct session_stamped_pose *p, size_t n,
			 struct session_error *err);

/* The ground truth of `--truth FILE`: a JSON object whose key X_marker_from_camera is a
 * 4x4 row-major matrix in mm (nested [[...],...] or flat 16 numbers), as `endocal synth`
 * writes it. Returns EC_OK; EC_ENOTFOUND (no file, or no such key: err->field names it);
 * EC_EPARSE (bad JSON, wrong shape, or not a rigid transform within 1e-6: err->line is
 * the JSON line, err->field the key, err->msg says what and at which column); EC_ESYS;
 * EC_ECAPACITY (file larger than 1 MiB); EC_EARG. *X untouched on failure. */
int session_truth_read(const char *path, struct ec_pose *X_marker_from_camera, struct session_error *err);

/* One 4x4 text matrix file as above, as a rigid pose (e.g. calib.left.handeye.txt, which
 * holds T_camera_from_scopemarker: the reference X is its inverse). Same codes. */
int session_read_mat4_txt(const char *path, struct ec_pose *out, struct session_error *err);

/* The pairs of the daemon's collection from an LCM event log (as `lcm-logger` writes
 * it), read through liblcm's event-log API: every event on `channel` (NULL:
 * "ENDOCAL_PAIR") is decoded as endocal.pose_pair (bus_decode); the pairs with a
 * collection index (collected >= 0) are the collection, in index order, with
 * t_ns = t_mono_ns - latency_ns and H, E bit for bit as published, so the daemon's
 * calibration is re-run exactly. A pair with index 0 after others starts a new
 * collection (the daemon's was cleared): the last one in the log is returned. Not
 * recorded: a collection re-paired after `request latency --apply` (the daemon does not
 * republish it). Other channels are skipped; *stats (may be NULL) counts them.
 * Returns EC_OK; EC_ENOTFOUND (no collected pair on the channel: err->msg says how many
 * events and pairs were seen); EC_EPARSE (a message that does not decode: err->line is
 * the event number, err->msg the decoder's reason; or a collection index out of order,
 * i.e. a pair the log is missing); EC_ECAPACITY (more than EC_MAX_FRAMES); EC_ESYS (cannot
 * open: errno kept); EC_EARG. *out untouched on failure. */
struct session_lcmlog_stats {
	uint64_t events;        /* events in the log */
	uint64_t on_channel;    /* of those, on the channel */
	uint64_t not_collected; /* pairs on the channel without a collection index */
	uint64_t collections;   /* collections seen (index 0 starts one) */
};
int session_lcmlog_read(const char *path, const char *channel, struct ec_session *out,
			struct session_lcmlog_stats *stats, struct session_error *err);

#endif
