/*
 * accept.h — the acceptance gate: is a calibration good enough to be the one the cart
 * uses? One verdict for the daemon's worker (before it saves) and for `endocal
 * calibrate` offline (exit status 3), so the two never disagree.
 *
 * A calibration (struct calib_report, calib.h) is accepted when all of:
 *   predicted rotation error of X     he.rot_std_rad (deg)   <= limits.rot_deg
 *   predicted translation error of X  he.trans_std_mm        <= limits.trans_mm
 *   spread of G_i = H_i X E_i         spread.trans_rms_mm    <= limits.g_spread_mm
 *   inlier frames of the refinement   he.inlier_frames       >= ACCEPT_MIN_FRAMES
 * The last is not a limit of the configuration but a condition of the prediction: the
 * predicted error rests on the noise the refinement estimates from its own residuals,
 * and on few frames that estimate is far too small (synthetic sessions at 15 Hz,
 * seeds 1-6: at 3 pairs predicted 1.2 mm for a true error of 11 mm; at 10 pairs
 * predicted 4-26 mm for true 2-19 mm; at 30 pairs true up to 2x the prediction offline
 * and 4x in the daemon (predicted 0.18 deg, true 0.75 deg: it_daemon_progress); at 45
 * up to 1.3x; at 60 the prediction was at or above the true error on every seed). The
 * refinement fits its full noise model from 30 inlier frames (handeye.h); 60 is where
 * its prediction was measured to hold.
 * The predicted errors are those of the CGA frame refinement (handeye.h: the
 * Cramer-Rao bound of its noise model, what `calibrate` prints as "predicted error of
 * X"); the G spread is metrics.h's (what `calibrate --json` calls
 * G_spread_trans_rms_mm). A figure that was not computed fails its test: without the
 * frame refinement (another method, --no-refine) the verdict is ACCEPT_UNJUDGED, and
 * without the quality measures the G spread counts as failed. Limits and figures
 * compare with <=, so a figure exactly at its limit passes.
 *
 * Pure, allocation-free, reentrant; no I/O.
 */
#ifndef ENDOCAL_ACCEPT_H
#define ENDOCAL_ACCEPT_H

#include "endocal/calib.h"
#include "endocal/guide.h"

#define ACCEPT_DEFAULT_ROT_DEG 0.5
#define ACCEPT_DEFAULT_TRANS_MM 1.5
#define ACCEPT_DEFAULT_G_SPREAD_MM 5.0
#define ACCEPT_MIN_FRAMES 60
#define ACCEPT_TEXT_LEN 240
#define ACCEPT_MSG_LEN (ACCEPT_TEXT_LEN + 160)   /* the message holds the reasons and more */

struct accept_limits {
	double rot_deg;       /* > 0, finite */
	double trans_mm;      /* > 0, finite */
	double g_spread_mm;   /* > 0, finite */
};

/* The defaults above (calib.accept_rot_deg, calib.accept_trans_mm, calib.accept_g_spread_mm). */
void accept_limits_default(struct accept_limits *l);
/* EC_OK, or EC_EARG when a limit is not finite and > 0 (or l NULL). */
int accept_limits_check(const struct accept_limits *l);

enum accept_kind { ACCEPT_OK = 0, ACCEPT_BELOW = 1, ACCEPT_UNJUDGED = 2 };
/* bits of accept_verdict.failed */
enum accept_fail { ACCEPT_FAIL_ROT = 1, ACCEPT_FAIL_TRANS = 2, ACCEPT_FAIL_G_SPREAD = 4, ACCEPT_FAIL_FRAMES = 8 };

struct accept_verdict {
	enum accept_kind kind;
	unsigned failed;              /* enum accept_fail bits (ACCEPT_BELOW) */
	double rot_deg, trans_mm;     /* the figures judged; NaN when not computed */
	double g_spread_mm;
	struct accept_limits limits;
	char reasons[ACCEPT_TEXT_LEN];/* the failed tests, "; "-separated, e.g.
					 "predicted 2.1 mm > 1.5 mm; G spread 6.3 mm > 5 mm";
					 "" when accepted */
	char message[ACCEPT_MSG_LEN]; /* one sentence for people: "accepted: predicted 0.04 deg,
					 0.21 mm, G spread 0.8 mm (limits 0.5 deg, 1.5 mm, 5 mm)"
					 or "below the acceptance limits: <reasons>; collect more
					 motions: <the missing rotation>" */
};

/* "accepted", "below limits", "not judged". Never NULL. */
const char *accept_kind_name(enum accept_kind k);

/* Judges report r against limits l (NULL: defaults). axes (NULL: none) names the
 * missing rotation in the message (guide.h, the weakest camera axis).
 * Returns EC_OK (the verdict is in *out, whatever it is), or EC_EARG (NULL r or out,
 * invalid limits; *out untouched). */
int accept_judge(const struct calib_report *r, const struct accept_limits *l, const struct guide_axes *axes,
		 struct accept_verdict *out);

/* accept_judge with the axes of session s computed here (guide_axes with theta_t_rad;
 * when that fails the message names no rotation). The one call the daemon and the
 * CLI make. Returns as accept_judge, and EC_EARG for a NULL s. */
int accept_judge_session(const struct ec_session *s, double theta_t_rad, const struct calib_report *r,
			 const struct accept_limits *l, struct accept_verdict *out);

#endif
