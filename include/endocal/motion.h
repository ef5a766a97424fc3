/*
 * motion.h — synchronized pose pairs and the relative motions built from them.
 *
 * Frames (DESIGN.md): H_i = T_tracker_from_marker, E_i = T_camera_from_grid, the
 * unknown X = T_marker_from_camera, and G = H_i X E_i constant. A motion of the pair
 * (i, j), i < j, is A = H_j^-1 H_i (marker frame) and B = E_j E_i^-1 (camera frame),
 * so that A X = X B.
 *
 * Storage: a session holds at most EC_MAX_FRAMES pairs (4096: two minutes at 30 fps,
 * 500 KiB), so at most EC_MAX_MOTIONS motions (8,386,560). They are never all stored:
 * the calibration generates them from the frames in each pass (ec_scan_* below), and
 * stores only a sample and the selected ones. A stored motion is its frame indices
 * plus the rotation axis and angle of A (20 bytes; what selection needs); the poses A
 * and B are recomputed from the session when the solver needs them. Arrays of stored
 * motions given to one call hold at most EC_MOTION_BUF (the all-motions selection of a
 * 1024-frame session: 10 MiB).
 */
#ifndef ENDOCAL_MOTION_H
#define ENDOCAL_MOTION_H

#include <stdint.h>

#include "endocal/rigid.h"

#define EC_MAX_FRAMES 4096
#define EC_MAX_MOTIONS ((EC_MAX_FRAMES * (EC_MAX_FRAMES - 1)) / 2)
#define EC_MOTION_BUF 524288   /* most stored motions one call takes (>= 1024 * 1023 / 2) */

/* One synchronized sample: both poses at the same instant. */
struct ec_pair {
	int64_t t_ns;   /* time of the sample, ns (CLOCK_MONOTONIC in the daemon; file time offline) */
	struct ec_pose H;   /* T_tracker_from_marker */
	struct ec_pose E;   /* T_camera_from_grid */
};

struct ec_session {
	uint32_t n;   /* pairs in use, <= EC_MAX_FRAMES */
	struct ec_pair pair[EC_MAX_FRAMES];
};

/* A relative motion (i, j), i < j, with the screw axis of A for selection. */
struct ec_motion {
	uint16_t i, j;
	float axis[3];   /* unit rotation axis of A, flipped so that axis[2] >= 0 */
	float angle_rad; /* rotation angle of A, [0, pi] */
};


/* ---- functions (src/core/motion.c): pure, no I/O, no allocation ------------------ */

/* Index of the first pair of s whose H or E is non-finite or whose quaternion is not
 * unit within 1e-6, or -1 when all pairs are valid (so a caller can name the sample;
 * the builders below only say EC_ENUMERIC). s->n > EC_MAX_FRAMES also gives 0. */
int ec_session_first_invalid(const struct ec_session *s);

/* The poses of motion m: A = H_j^-1 H_i (T_marker_j_from_marker_i) and
 * B = E_j E_i^-1 (T_camera_j_from_camera_i), so that A X = X B.
 * Returns EC_OK, or EC_EARG (NULL, i or j >= s->n, i == j); outputs untouched then. */
int ec_motion_poses(const struct ec_session *s, const struct ec_motion *m, struct ec_pose *A,
		    struct ec_pose *B);

/* Why ec_motion_build dropped pairs (i, j). */
struct ec_motion_build_report {
	uint32_t pairs;            /* n (n - 1) / 2 candidates */
	uint32_t kept;             /* motions written */
	uint32_t small_angle;      /* angle of A < theta_t (or > 360 deg - theta_t) */
	uint32_t near_half_turn;   /* angle of A within theta_t of 180 deg */
};

/* All motions (i, j), i < j, of the session, in order i then j, that pass the angle
 * pre-selection of the VQ paper: drop when the rotation angle of A is below theta_t_rad
 * or within theta_t_rad of pi (angles are taken in [0, pi], so "above 2 pi - theta_t"
 * is the first case). Each kept motion gets the unit axis of A flipped to axis[2] >= 0
 * and its angle. theta_t_rad must be in [0, pi/2).
 * cap is the capacity of out and must be >= n (n - 1) / 2 (EC_MAX_MOTIONS always is).
 * Returns EC_OK with *n_out and *rep (rep may be NULL) filled, or
 *   EC_EARG       NULL s/out/n_out, theta_t_rad out of range or not finite
 *   EC_ECAPACITY  s->n > EC_MAX_FRAMES, or cap < n (n - 1) / 2
 *   EC_ENUMERIC   a pose of the session is invalid (see ec_session_first_invalid)
 * and leaves out, *n_out and *rep untouched on failure. Cost: one quaternion product
 * per pair (about 1 ms for 270 frames). */
int ec_motion_build(const struct ec_session *s, double theta_t_rad, struct ec_motion *out,
		    uint32_t cap, uint32_t *n_out, struct ec_motion_build_report *rep);

/* Screw congruence gate (DESIGN.md): A and B of a true motion are conjugate
 * (A = X B X^-1), so their rotation angles and their slides d along the screw axis are
 * equal. After aligning motor signs (scalar parts >= 0), a motion is kept when
 *   |(angle_A - angle_B) - median| <= angle_tol   and   |(d_A - d_B) - median| <= d_tol.
 * A tolerance <= 0 in the options is derived from the data: k_sigma times the robust
 * scale 1.4826 * MAD of that residual (medians over an evenly strided sample of at
 * most EC_GATE_SAMPLES motions), but never below its floor.
 * Consensus by frame: a gross eye-pose outlier spoils every motion of its frame, so when
 * frame_reject_frac > 0, a frame whose motions fail the two tests more often than
 * that fraction (with at least frame_min_motions motions) is dropped with all its
 * motions, whatever their own residuals. */
#define EC_GATE_SAMPLES 4096

struct ec_gate_options {
	double angle_tol_rad;       /* <= 0: derived from the data (default 0) */
	double d_tol_mm;            /* <= 0: derived from the data (default 0) */
	double k_sigma;             /* multiple of the robust scale (default 4) */
	double angle_floor_rad;     /* lower bound of a derived angle tolerance (default 0.05 deg) */
	double d_floor_mm;          /* lower bound of a derived d tolerance (default 0.05 mm) */
	double frame_reject_frac;   /* drop frames failing more than this (default 0.5; <= 0 off) */
	uint32_t frame_min_motions; /* frames with fewer motions are never dropped whole (default 4) */
};

struct ec_gate_report {
	uint32_t in;               /* motions given */
	uint32_t kept;             /* motions kept (the new *n) */
	uint32_t angle;            /* dropped: angle test failed (whether or not d failed too) */
	uint32_t d;                /* dropped: only the d test failed */
	uint32_t frame;            /* dropped: both tests passed but a frame of it was dropped */
	uint32_t frames_dropped;   /* frames dropped by the consensus */
	double angle_median_rad, angle_scale_rad, angle_tol_rad;   /* center, 1.4826 MAD, used tol */
	double d_median_mm, d_scale_mm, d_tol_mm;
};

/* Default options as documented in struct ec_gate_options. */
void ec_gate_options_default(struct ec_gate_options *o);

/* Applies the gate to m[0 .. *n - 1] in place: the kept motions are moved to the front
 * in their original order and *n becomes their count. opt NULL means defaults; rep may
 * be NULL. Returns EC_OK, or
 *   EC_EARG      NULL s/m/n, a motion index >= s->n, negative or non-finite options
 *   EC_ENUMERIC  a pose involved is non-finite
 * and leaves m, *n and *rep untouched on failure. One pass of closed-form screw
 * residuals over the motions (about 2 ms for 33,000 motions); ~75 KiB of stack. */
int ec_motion_gate(const struct ec_session *s, struct ec_motion *m, uint32_t *n,
		   const struct ec_gate_options *opt, struct ec_gate_report *rep);

/* ---- motions generated on the fly (src/core/motion_scan.c) ------------------------ */

/*
 * The pre-selection and the gate of every motion (i, j), i < j, computed from the frames
 * when needed instead of from a stored array: what the calibration does for sessions of
 * any length in flat memory (calib.h). ec_scan_init prepares the frames (by coordinate,
 * for the row loop) and the gate from samples:
 *   tolerances  the robust scales of ec_motion_gate over an evenly strided sample of at
 *               most EC_GATE_SAMPLES pairs (those that pass the pre-selection), so for
 *               sessions of at most 4096 pairs (91 frames) exactly ec_motion_gate's;
 *   consensus   per frame, its motions with at most EC_GATE_FRAME_SAMPLES partners
 *               evenly spread over the other frames (all partners up to 65 frames):
 *               the frame is dropped when more than frame_reject_frac of those that
 *               pass the pre-selection fail a screw test (ec_motion_gate's rule on all
 *               its motions; a gross outlier fails nearly all, a good frame few).
 * The angle test is made without an arc tangent: the half-angle difference
 * atan2(y, x) (x >= 0 here) lies in [lo, hi] iff x tan(lo) <= y <= x tan(hi).
 * Classes of a motion, in the order they are tested: */
#define EC_GATE_FRAME_SAMPLES 64

enum ec_scan_class {
	EC_SCAN_KEPT = 0,          /* a candidate: passed everything */
	EC_SCAN_SMALL_ANGLE,       /* angle of A below theta_t */
	EC_SCAN_NEAR_HALF_TURN,    /* within theta_t of 180 degrees */
	EC_SCAN_ANGLE,             /* gate: the angle test failed */
	EC_SCAN_D,                 /* gate: only the slide test failed */
	EC_SCAN_FRAME,             /* gate: both passed, a frame of it was dropped */
	EC_SCAN_N_CLASSES
};

struct ec_scan {
	uint32_t n;                /* frames */
	int gate;                  /* 1: the gate applies */
	double c_small, c_half;    /* |w| bounds of the pre-selection (as ec_motion_build) */
	double a_center, a_tol;    /* angle residual: center and tolerance, rad */
	double t_lo, t_hi;         /* tan of the half-angle bounds; */
	int lo_any, hi_any;        /* 1: that bound is beyond +-90 degrees (always met) */
	double d_center, d_tol;    /* slide residual, mm */
	uint8_t drop[EC_MAX_FRAMES];   /* frames dropped by the consensus */
	/* the frames by coordinate: H rotation, H translation, E rotation, E translation */
	double hw[EC_MAX_FRAMES], hx[EC_MAX_FRAMES], hy[EC_MAX_FRAMES], hz[EC_MAX_FRAMES];
	double htx[EC_MAX_FRAMES], hty[EC_MAX_FRAMES], htz[EC_MAX_FRAMES];
	double ew[EC_MAX_FRAMES], ex[EC_MAX_FRAMES], ey[EC_MAX_FRAMES], ez[EC_MAX_FRAMES];
	double etx[EC_MAX_FRAMES], ety[EC_MAX_FRAMES], etz[EC_MAX_FRAMES];
	/* the same in float for the classification of the passes (8 motions per AVX2
	 * register where the CPU has it, else 4 per SSE register), and the drop flags as
	 * lane masks */
	float f[14][EC_MAX_FRAMES];
	int32_t dropm[EC_MAX_FRAMES];
	float fc_small, fc_half, ft_lo, ft_hi, fd_center, fd_tol;
};

/* Prepares sc for session s: pre-selection theta_t_rad as ec_motion_build, and the gate
 * with options gate (NULL: no gate; the defaults are ec_gate_options_default's). rep
 * (may be NULL) gets the medians, scales, tolerances and frames_dropped; its counts are
 * left 0 (the pass over the motions makes them, ec_scan_row). Returns EC_OK, or
 *   EC_EARG       NULL sc/s, theta_t_rad not in [0, pi/2), invalid gate options
 *   EC_ECAPACITY  s->n > EC_MAX_FRAMES
 *   EC_ENUMERIC   a pose invalid (ec_session_first_invalid), or fewer than 2 frames
 * Cost: at most EC_GATE_SAMPLES + EC_GATE_FRAME_SAMPLES n motions (~6 ms for 4096 frames). */
int ec_scan_init(struct ec_scan *sc, const struct ec_session *s, double theta_t_rad,
		 const struct ec_gate_options *gate, struct ec_gate_report *rep);

/* The class of motion (i, j) (i != j, both < sc->n; the motion is (min, max)); when kept
 * and m is not NULL, *m is the motion as ec_motion_build makes it (axis, angle).
 * Computed in float, operation by operation as the vector loop of ec_scan_row, so both
 * always agree (the tolerances' and the consensus' samples use double). */
enum ec_scan_class ec_scan_pair(const struct ec_scan *sc, uint32_t i, uint32_t j, struct ec_motion *m);

/* The motions (i, j) for j in [j0, j1) (i < j0 <= j1 <= sc->n): the kept ones, in order of
 * j, into out (their angle_rad left 0 unless want_angle: it costs an arc tangent), and
 * their count returned; count[c] += the motions of class c. Same classes as
 * ec_scan_pair. */
uint32_t ec_scan_row(const struct ec_scan *sc, uint32_t i, uint32_t j0, uint32_t j1, int want_angle,
		     struct ec_motion *out, uint32_t count[EC_SCAN_N_CLASSES]);

#endif
