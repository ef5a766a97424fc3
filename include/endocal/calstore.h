/*
 * calstore.h — the saved calibration: X = T_marker_from_camera with its metadata, as
 * JSON in the state directory (/var/lib/endocal/handeye.json under systemd), where the
 * other processes of the cart read it.
 *
 * Save protocol (crash and power-cut safe on a POSIX file system that orders rename
 * after the data it was fsync'ed with, as ext4/xfs/btrfs do):
 *   1. the JSON is formatted completely in memory (nothing is written if that fails);
 *   2. written to DIR/.handeye.json.tmp, fsync'ed, closed;
 *   3. when DIR/handeye.json exists it is hard-linked as DIR/.handeye.json.bak.tmp and
 *      renamed over DIR/handeye.json.bak (the previous result is kept, atomically);
 *   4. DIR/.handeye.json.tmp is renamed over DIR/handeye.json (atomic replace);
 *   5. DIR itself is fsync'ed so that the renames are durable.
 * At any instant handeye.json is either absent (never saved), the complete old file or
 * the complete new one; handeye.json.bak likewise is an older complete file. A crash
 * leaves at most stale .tmp files, which the next save overwrites; a save that fails
 * removes its temporary. One saver at a time
 * per directory (the daemon); readers need no locking.
 *
 * File format (keys of the top-level object; "format": "endocal-handeye-1"):
 *   q_wxyz, t_mm          X as unit quaternion (w >= 0) and translation, mm: loaded
 *                         bit-exactly (written with 17 significant digits)
 *   X_marker_from_camera  the same X as a 4x4 row-major matrix, mm, for other readers;
 *                         checked against q/t on load (1e-9), a guard against edits
 *   utime                 wall clock of the calibration, microseconds since the epoch
 *   time                  the same in ISO 8601 UTC, for people
 *   method, tool_id, camera_id, software_version (ENDOCAL_VERSION at save time)
 *   pairs_used, motions_total, motions_used, latency_ns
 *   quality.{rot_rms_deg, trans_rms_mm, g_rot_rms_deg, g_trans_rms_mm,
 *            rel_trans_pct, rel_quat_norm, cond, calib_ms}
 *   grid_q_wxyz, grid_t_mm  G = T_tracker_from_grid estimated with X (the live check's
 *                         reference, check.h), written like q_wxyz/t_mm; optional: files
 *                         saved before it existed load with have_G = 0 (both keys or
 *                         neither; a G that is not a unit quaternion is refused)
 *   acceptance.{verdict, reasons}  optional (older files have none): verdict "accepted",
 *                         or "forced" when it was below the acceptance limits (accept.h)
 *                         and saved on request (`endocal request calibrate --force`),
 *                         with the reasons it was below them
 *
 * Not thread-hostile: no global state. Library code: nothing printed, errors come back
 * in struct calstore_error with the file and, for content errors, line/column/key.
 */
#ifndef ENDOCAL_CALSTORE_H
#define ENDOCAL_CALSTORE_H

#include <stddef.h>
#include <stdint.h>

#include "endocal/rigid.h"

#define CALSTORE_FILE "handeye.json"
#define CALSTORE_BACKUP "handeye.json.bak"
#define CALSTORE_FORMAT "endocal-handeye-1"
#define CALSTORE_MAX_BYTES 8192   /* largest file written or accepted */
#define CALSTORE_ID_LEN 64        /* method, tool_id, camera_id, software_version */
#define CALSTORE_REASON_LEN 240   /* acceptance.reasons */

struct calstore_quality {
	double rot_rms_deg, trans_rms_mm;     /* residuals of A X = X B at X (solver inliers) */
	double g_rot_rms_deg, g_trans_rms_mm; /* spread of G_i = H_i X E_i (metrics.h) */
	double rel_trans_pct, rel_quat_norm;  /* relative-motion error (metrics.h) */
	double cond;                          /* condition of the linear system */
	double calib_ms;                      /* selection + solve + metrics, wall time */
};

struct calstore_record {
	struct ec_pose X;              /* T_marker_from_camera, unit q, mm */
	int64_t utime;                 /* wall clock of the calibration, us since the epoch */
	char method[CALSTORE_ID_LEN];
	char tool_id[CALSTORE_ID_LEN];
	char camera_id[CALSTORE_ID_LEN];
	char software_version[CALSTORE_ID_LEN]; /* ignored by save (ENDOCAL_VERSION is written) */
	uint32_t pairs_used, motions_total, motions_used;
	int64_t latency_ns;            /* camera-to-tracker latency the pairs were made with */
	struct calstore_quality quality;
	int have_G;                    /* 1: G below is saved (files before it: 0) */
	struct ec_pose G;              /* T_tracker_from_grid, unit q, mm */
	int accept_known;              /* 1: the file has an acceptance verdict (written by save) */
	int forced;                    /* 1: saved below the acceptance limits, on request */
	char forced_reasons[CALSTORE_REASON_LEN]; /* why it was below them ("" unless forced) */
};

struct calstore_error {
	char msg[512];   /* "PATH: what" (content errors: "PATH: line L, column C: key 'k': what") */
};

/* Which file calstore_load reads. */
enum calstore_which { CALSTORE_CURRENT = 0, CALSTORE_PREVIOUS = 1 };

/* Formats rec as the file's JSON text into buf (NUL-terminated; *len bytes without the
 * NUL). Returns EC_OK; EC_EARG (NULL, a string field not NUL-terminated within
 * CALSTORE_ID_LEN); EC_ENUMERIC (X not a finite unit-quaternion pose, a quality figure
 * not finite); EC_ECAPACITY (buf too small). *len untouched on failure. */
int calstore_format(const struct calstore_record *rec, char *buf, size_t cap, size_t *len);

/* Parses and validates a file's text. Returns EC_OK; EC_EPARSE (syntax, wrong
 * "format", a field of the wrong type, a count that is not a non-negative integer, a
 * matrix that is not a rotation, q/t disagreeing with the matrix); EC_ENOTFOUND (a
 * required key is missing: named in err); EC_ECAPACITY (a string longer than its
 * field); EC_EARG (NULL). name is used in err->msg ("<text>" when NULL). *out untouched
 * on failure; err filled on failure, cleared on success (err may be NULL). */
int calstore_parse(const char *text, size_t len, const char *name, struct calstore_record *out,
		   struct calstore_error *err);

/* Saves rec into directory dir by the protocol above. Returns EC_OK; EC_EARG (NULL,
 * rec invalid as for calstore_format); EC_ENUMERIC; EC_ESYS (open, write, fsync, link
 * or rename failed: errno kept, err says which file and why). On failure handeye.json
 * is the old file (or absent as before) and the temporary is removed, with one
 * exception: when only the final fsync of the directory failed, the new file is
 * already in place (readers see it) but its rename may not survive a power cut. */
int calstore_save(const char *dir, const struct calstore_record *rec, struct calstore_error *err);

/* Writes text[0..len) as dir/name by the same protocol without the backup: a temporary
 * ".name.tmp" written, fsync'ed, renamed over name, the directory fsync'ed (used for
 * handeye-report.svg beside handeye.json). name: no '/', under CALSTORE_ID_LEN bytes.
 * Returns EC_OK; EC_EARG; EC_ESYS (errno kept, err says which file and why); on failure
 * dir/name is the old file (or absent) and the temporary is removed, except as for
 * calstore_save when only the directory fsync failed. */
int calstore_write_atomic(const char *dir, const char *name, const char *text, size_t len,
			  struct calstore_error *err);

/* Loads DIR/handeye.json (or the previous result, handeye.json.bak). Returns EC_OK;
 * EC_ENOTFOUND (no such file: nothing saved yet); EC_ESYS (unreadable); EC_ECAPACITY
 * (larger than CALSTORE_MAX_BYTES); the codes of calstore_parse. *out untouched on
 * failure. */
int calstore_load(const char *dir, enum calstore_which which, struct calstore_record *out,
		  struct calstore_error *err);

#endif
