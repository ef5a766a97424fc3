/*
 * report.h — the calibration record a person reads: one SVG page per calibration
 * (handeye-report.svg beside handeye.json, and `endocal report`).
 *
 * The page shows, from a finished calib_run (calib.h):
 *   - the header: software version, time (UTC), source, method and selection, frames,
 *     motions, and the acceptance verdict (the text given, or "verdict: not evaluated");
 *   - X = T_marker_from_camera (quaternion w x y z, translation mm) with its predicted
 *     error (CGA frame refinement: rot_std, trans_std) and the residual RMS;
 *   - the rotation axes of the candidate motions (unit axis of A, flipped to z >= 0:
 *     struct ec_motion) on the upper hemisphere, orthographic view from +z, rings at
 *     30 and 60 degrees from the pole (at most REPORT_MAX_DOTS candidates, evenly
 *     thinned, the page says so); every selected motion marked;
 *   - per-frame residuals of frame i against the common grid pose G (the refinement's G
 *     when it has one, else the mean of G_i = H_i X E_i): rotation angle (deg) and
 *     translation distance (mm) of G^-1 G_i; the frames the solver left out as outliers
 *     marked. The solver counts them (the gate's frames_dropped, the refinement's
 *     refine_nframes - inlier_frames) but does not name them, so the page marks that
 *     many frames with the largest normalized residual d_i under the refinement's noise
 *     model (per-axis eye variances plus the hand rotation variance, the lever term
 *     left out): the solver's rule (d_i > trim_k) with its own count;
 *   - the G spread (RMS and max over all frames).
 * Text is XML-escaped; numbers are finite or printed as "n/a". No allocation: the page
 * is formatted into the caller's buffer.
 */
#ifndef ENDOCAL_REPORT_H
#define ENDOCAL_REPORT_H

#include <stddef.h>
#include <stdint.h>

#include "endocal/calib.h"
#include "endocal/motion.h"

#define REPORT_FILE "handeye-report.svg"
#define REPORT_MAX_BYTES (1u << 20)   /* a 4096-frame, 4096-motion page fits */
#define REPORT_MAX_DOTS 3000           /* candidate axes drawn (every k-th beyond that) */

struct report_info {
	const char *software;   /* e.g. "endocal 0.1.0" */
	const char *time_utc;   /* e.g. "2026-12-21T21:40:00Z" */
	const char *source;     /* what was calibrated: a file name, "endocald collection" */
	const char *verdict;    /* the acceptance verdict; NULL: "verdict: not evaluated" */
};

/* Formats the page for the session s calibrated into r, with the motions of w (the
 * calib_work of that run: w->motion[0..r->motions_candidate) the candidates, the
 * selected ones as calib_run left them). Writes at most cap bytes into buf (NUL
 * terminated) and the length without the NUL into *len. Returns EC_OK, EC_EARG (NULL),
 * EC_ECAPACITY (cap too small; buf then holds a truncated page, not to be saved). */
int report_svg_format(const struct ec_session *s, const struct calib_report *r, const struct calib_work *w,
		      const struct report_info *info, char *buf, size_t cap, size_t *len);

/* utime (wall clock, microseconds since the epoch) as "YYYY-MM-DDTHH:MM:SSZ" into buf
 * (cap >= 21); returns buf ("time unknown" when it does not convert). */
char *report_time_utc(int64_t utime, char *buf, size_t cap);

/* Formats the page into buf (REPORT_MAX_BYTES) and writes it as dir/REPORT_FILE with
 * calstore_write_atomic. Returns EC_OK, or the code of the step that failed with its
 * reason in err->msg (EC_ECAPACITY: the page did not fit). */
struct calstore_error;
int report_svg_save(const char *dir, const struct ec_session *s, const struct calib_report *r,
		    const struct calib_work *w, const struct report_info *info, char *buf,
		    struct calstore_error *err);

#endif
