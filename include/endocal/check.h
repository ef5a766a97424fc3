/*
 * check.h — the live check of the calibration in force: does the saved X still hold?
 *
 * With a calibration loaded (X = T_marker_from_camera and G = T_tracker_from_grid, both
 * saved in handeye.json), every synchronized pair (H_i = T_tracker_from_marker,
 * E_i = T_camera_from_grid) gives a second pose of the grid in the tracker frame,
 * G_i = H_i X E_i. While nothing changed, G_i = G up to noise. Per pair (check_pair):
 *   overlay_err_mm  RMS over the grid's C x R inner corners p_k of |G p_k - G_i p_k|
 *   rot_err_deg     rotation angle of G^-1 G_i
 *   reproj_err_px   RMS over the corners of |pi(K, X^-1 H_i^-1 G p_k) - c_k|: the saved
 *                   grid seen through this hand pose, X and the intrinsics K, against the
 *                   corners c_k detected in this image (NaN when no corners are given)
 * holds turns false once an error stays above its limit for window_s (the pair times of
 * the first and the latest pair above the limit that far apart, with no pair below in
 * between): overlay_err_mm > max_overlay_mm, or rot_err_deg > max_rot_deg (the grid of
 * the cart is small: a 5 degree turn of the camera head about the optical axis moves
 * the corners of a 9x6 board of 5 mm squares by only 1.2-1.7 mm, while the view turns by
 * 5 degrees). It stays false (latched) until a new calibration is set or a recheck
 * re-anchors G: an X that went wrong does not become right by itself, and an error that
 * comes and goes is still a fault someone must look at.
 *
 * Recheck (check_recheck_start): the pairs of the next recheck_s seconds (longer, up to
 * recheck_max_s, until the hand has turned by recheck_min_rot_deg: the largest rotation
 * between the first pair's H and a later one) are tested against two explanations:
 *   A  the grid moved, X holds:  one new G_A (the mean of the G_i) for every pair;
 *   B  X changed, the grid holds: one new X_B (the mean of X_i = H_i^-1 G E_i^-1).
 * Each explanation's residual is, per pair, the overlay over the corners between the
 * saved or new G and the pair's prediction, with the rotation part weighted by the
 * grid's distance from the camera (r_i = sqrt(overlay_i^2 + (L_i * rot_i)^2), L_i = |t of
 * E_i|, rot_i in radians): the error at the distance the camera works at. A moved grid
 * makes every pair agree on G_A (residual A at the noise) while the X_i scatter with the
 * hand's rotation (residual B large); a changed X does the opposite. Only hand poses
 * that vary in rotation separate the two: with a still hand both fit. Verdicts:
 *   GRID_MOVED / GRID_SAME  residual A <= recheck_max_spread_mm and B >= ratio * A:
 *                           G := G_A, holds true again (X untouched); SAME when G_A is
 *                           within the limits of the saved G
 *   X_BROKEN                A > recheck_max_spread_mm, or A >= ratio * B: G kept, holds false
 *   UNDECIDED               neither: G kept, holds unchanged ("move the scope more")
 *   TOO_STILL               the hand did not turn recheck_min_rot_deg within recheck_max_s
 *   TOO_FEW                 fewer than CHECK_RECHECK_MIN_PAIRS pairs within recheck_max_s
 *
 * Units: mm, degrees, pixels; times are CLOCK_MONOTONIC ns (the pairs' image times).
 * Memory: struct check is fixed-size (the recheck keeps up to CHECK_RECHECK_MAX pairs);
 * nothing here allocates, prints or blocks (src/core): the daemon's loop calls it per pair.
 */
#ifndef ENDOCAL_CHECK_H
#define ENDOCAL_CHECK_H

#include <stdint.h>

#include "endocal/rigid.h"
#include "endocal/vision.h"

#define CHECK_RECHECK_MAX 512       /* pairs a recheck keeps (5 s at 100 Hz) */
#define CHECK_RECHECK_MIN_PAIRS 5
#define CHECK_TEXT_LEN 256

struct check_config {
	double max_overlay_mm;         /* 2: overlay above this ... */
	double max_rot_deg;            /* 3: ... or rotation above this ... */
	double window_s;               /* 1: ... for this long: holds false */
	double recheck_s;              /* 1: least duration of a recheck */
	double recheck_max_s;          /* 5: longest (waiting for the hand to turn) */
	double recheck_min_rot_deg;    /* 15: hand rotation a recheck needs */
	double recheck_max_spread_mm;  /* 2: residual A under which the pairs agree on G_A */
	double recheck_ratio;          /* 1.5: how much better one explanation must fit */
};

/* The defaults above. */
void check_config_default(struct check_config *c);

/* Returns EC_OK, or EC_EARG naming nothing (NULL, a value not finite or <= 0, recheck_max_s
 * < recheck_s, ratio < 1). */
int check_config_valid(const struct check_config *c);

enum check_state {
	CHECK_NO_CALIBRATION = 0,
	CHECK_HOLDS = 1,       /* within the limits */
	CHECK_ABOVE = 2,       /* above a limit, not yet for window_s */
	CHECK_BROKEN = 3,      /* holds false */
	CHECK_RECHECKING = 4,  /* a recheck is gathering pairs */
};

enum check_verdict {
	CHECK_V_NONE = 0,
	CHECK_V_GRID_MOVED,
	CHECK_V_GRID_SAME,
	CHECK_V_X_BROKEN,
	CHECK_V_UNDECIDED,
	CHECK_V_TOO_STILL,
	CHECK_V_TOO_FEW,
};
/* "none", "grid moved", "grid in place", "X no longer holds", "undecided", "hand too still",
 * "too few pairs" */
const char *check_verdict_name(enum check_verdict v);

struct check_recheck_report {
	enum check_verdict verdict;
	uint32_t pairs;
	double duration_s;
	double hand_rot_deg;          /* largest rotation of H from the first pair's */
	double residual_a_mm;         /* explanation A: grid moved (RMS over pairs of r_i) */
	double residual_b_mm;         /* explanation B: X changed */
	struct ec_pose G_new;         /* G_A */
	double moved_mm;              /* overlay between the saved G and G_A */
	double moved_deg;             /* their rotation angle */
	char message[CHECK_TEXT_LEN]; /* one sentence for the technician */
};

struct check_sample {
	double overlay_err_mm, rot_err_deg;
	double reproj_err_px;          /* NaN: no corners given (or a corner behind the camera) */
	int holds;                     /* after this pair */
	enum check_state state;
	int turned_false;              /* 1 on the pair that made holds false */
	int recheck_done;              /* 1 on the pair that ended a recheck: see check.report */
};

struct check {
	struct check_config cfg;
	struct vision_board board;
	struct vision_intrinsics K;
	uint32_t n_corners;
	struct ec_vec3 corner[VISION_MAX_CORNERS];   /* grid frame, mm */
	int have_calib;
	struct ec_pose X, G;
	int holds;
	int64_t above_since_ns;        /* INT64_MIN: the last pair was within the limits */
	double worst_overlay_mm, worst_rot_deg;   /* over the current stretch above the limits */
	char message[CHECK_TEXT_LEN];  /* why holds is false ("" while it holds) */
	/* recheck */
	int rechecking;
	int64_t recheck_t0_ns;         /* INT64_MIN until its first pair */
	uint32_t rc_n;
	struct ec_pose rc_H[CHECK_RECHECK_MAX], rc_E[CHECK_RECHECK_MAX];
	struct check_recheck_report report;   /* of the last recheck */
};

/* Board (its inner corners) and intrinsics (for reproj_err_px) of the camera checked;
 * no calibration yet. Returns EC_OK, EC_EARG (NULL, board breaking vision_board_check's
 * rules, cfg invalid). */
int check_init(struct check *c, const struct check_config *cfg, const struct vision_board *board,
	       const struct vision_intrinsics *K);

/* Live limits (a reload). Returns EC_OK or EC_EARG (cfg invalid: the old one stays). */
int check_set_config(struct check *c, const struct check_config *cfg);

/* The calibration in force: X and the G saved with it. holds becomes true, any recheck
 * is abandoned. Returns EC_OK, EC_EARG (NULL), EC_ENUMERIC (a pose not finite). */
int check_set_calibration(struct check *c, struct ec_pose X, struct ec_pose G);

/* No calibration in force: check_pair answers EC_ESTATE. */
void check_clear_calibration(struct check *c);

/* One pair at image time t_ns. corner_px: the C*R corners detected in its image (vision.h
 * order), or NULL (reproj_err_px NaN). Returns EC_OK (*out filled), EC_ESTATE (no
 * calibration: *out untouched), EC_EARG (NULL c/out), EC_ENUMERIC (H or E not finite:
 * nothing changed). */
int check_pair(struct check *c, int64_t t_ns, struct ec_pose H, struct ec_pose E, const float (*corner_px)[2],
	       struct check_sample *out);

/* Starts a recheck on the pairs that follow. Returns EC_OK, EC_ESTATE (no calibration, or
 * one is already running). */
int check_recheck_start(struct check *c);

/* The error between two grid poses over the check's corners: RMS distance (mm). */
double check_overlay_mm(const struct check *c, struct ec_pose A, struct ec_pose B);

/* The verdict of the pairs kept (used by check_pair at the end of a recheck; exposed for
 * tests): fills *r from c->rc_H/rc_E[0..rc_n) against c->X and c->G; changes nothing. */
void check_recheck_judge(const struct check *c, double duration_s, struct check_recheck_report *r);

#endif
