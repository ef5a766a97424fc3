/*
 * handeye.h — the hand-eye solver: X = T_marker_from_camera from relative motions
 * A X = X B (A = H_j^-1 H_i, B = E_j E_i^-1; DESIGN.md, motion.h).
 *
 * Linear step (Rivera-Rovelo, Herold-Garcia, Bayro-Corrochano; the motor form of
 * Daniilidis' dual-quaternion method): for every motion, with motor signs aligned
 * (scalar parts >= 0) and the bivector parts of A and B taken as lines a + e_inf a',
 * b + e_inf b' (cga_motor_line), the unknown motor of X, written as the 8-vector
 * (R, R') in dual-quaternion order (w, x, y, z, w', x', y', z'; see cga.h), satisfies
 *   D (R, R') = 0,   D = [ a - b    [a + b]x   0        0       ]   (6 x 8)
 *                        [ a' - b'  [a' + b']x a - b    [a + b]x ]
 * ([v]x the cross-product matrix). The blocks are not stacked: each of their rows is
 * folded into an 8x8 upper triangle by Givens rotations (an incremental QR, better
 * conditioned than the normal matrix and of constant size whatever the number of
 * motions). The right singular vectors v7 = (u1, v1), v8 = (u2, v2) of the two
 * smallest singular values span the solutions; (R, R') = alpha v7 + beta v8 with
 * R R~ = 1 and R~ R' + R'~ R = 0, i.e.
 *   alpha^2 u1.u1 + 2 alpha beta u1.u2 + beta^2 u2.u2 = 1
 *   alpha^2 u1.v1 + alpha beta (u1.v2 + u2.v1) + beta^2 u2.v2 = 0.
 * The second is a quadratic in mu = alpha / beta; of its two real roots the one that
 * maximizes mu^2 u1.u1 + 2 mu u1.u2 + u2.u2 is kept (paper step 5; the other root is
 * the spurious (0, R) direction), then beta from the first equation and alpha = mu beta.
 * (It is solved as the two zero directions of the 2x2 quadratic form, which needs no
 * division by a small leading coefficient; a definite form is the "negative
 * discriminant" case.)
 *
 * Lengths: the rotation rows are unitless and the moment rows are in mm, so the
 * least-squares balance depends on the unit; lengths are multiplied by length_scale
 * before the blocks are built and X's translation divided by it after.
 *
 * Refinement (optional, default on), over the frames (refine_frames = 1, default).
 * The linear X is the start. Unknowns: X and G = T_tracker_from_grid, 12 parameters,
 * each frame i used once (motions share frames, so their residuals are correlated and
 * weighting them as independent is wrong; frames are independent). Model and residual
 * of frame i, in the camera frame (where the eye noise lives):
 *   predicted E^_i = X^-1 H_i^-1 G          (T_camera_from_grid)
 *   e_rot,i = 2 vec(q_Ei q^_Ei*)            (rad; sign taken with scalar >= 0)
 *   e_t,i   = t_Ei - t^_Ei                   (mm)
 * Noise model (variances, estimated from the data, never given): eye rotation and
 * translation independent per camera axis (PnP is worst in depth), hand noise
 * isotropic; a hand rotation u (tracker frame, variance b per component) turns the
 * predicted grid about the marker origin, which moves t^_E by u x l with the lever arm
 * l_i = R_X^T t_Pi (P_i = H_i^-1 G: the grid origin seen from the marker origin,
 * camera axes, mm). So the 6x6 covariance of (e_rot, e_t) is
 *   S_i = [ diag(r)       b [l_i]x                                ]
 *         [ b [l_i]x^T    diag(t) + b (|l_i|^2 I - l_i l_i^T)     ]
 * with r (rad^2, eye + hand rotation), t (mm^2, eye + hand translation) per axis.
 * Minimized: sum over the inlier frames of d_i^2 = e_i^T S_i^-1 e_i (whitened by the
 * Cholesky factor of S_i; unitless, chi^2 with 6 degrees of freedom per frame when the
 * model holds): close to maximum likelihood for X and G. Levenberg-Marquardt over
 * increments (camera-frame rotation vector on the right of R_X, t_X in mm, tracker-frame
 * rotation vector on the left of R_G, t_G in mm), stopped when the cost falls, or is
 * predicted to fall, by less than 1e-10 of itself.
 * Rounds: G starts as the consensus of G_i = H_i X E_i (the frame agreeing with most
 * others within 3 degrees, then the sign-aligned quaternion mean and the per-axis
 * median translation of those). Round 0 uses robust per-axis scales (1.4826 median
 * |e_k|, no lever term) over all frames; later rounds re-estimate r, t and b from the
 * moments of the inliers' residuals (b from E[e_t . (l x e_rot)] = -2 b |l|^2, kept in
 * [0, 0.9 min r] and below 90% of each translation axis; without lever_arm, or with
 * fewer than 30 inlier frames, b = 0). Each round (robust = 1) trims the frames with
 * d_i > trim_k (a misdetected board spoils one frame, not a motion) and refits, until
 * the inliers stay the same or robust_rounds is reached. Check: the final (X, G) and the
 * linear X with its best G (G refitted with X fixed) are compared by the robust cost
 * sum_i min(d_i^2, trim_k^2) under the final noise model; if the refined one is not
 * lower, X is the linear one (refine_kept_start = 1). Cost: a few LM iterations of one
 * pass over the frames each: about 1 ms for 270 frames.
 * The same refinement with the camera-to-tracker time offset as a 13th parameter (hand
 * poses interpolated from the raw stream at t - offset) is timeoffset_refine
 * (timeoffset.h).
 *
 * Refinement over the motions (refine_frames = 0; the earlier method, for comparison):
 * Levenberg-Marquardt over the 6 parameters of X (a rotation vector applied on the left
 * of R_X, and t_X), minimizing over the motions
 *   sum_k  w_k ( |e_rot,k|^2 / sigma_rot^2 + |e_t,k|^2 / sigma_t^2 )
 * with the residuals of handeye_residual (marker frame of frame j):
 *   e_rot = 2 vec(q_A* (q_X q_B q_X*))     (rad, ~ the rotation angle of the misfit)
 *   e_t   = (R_A - I) t_X + t_A - R_X t_B   (mm)
 * sigma_rot and sigma_t are robust noise scales estimated from the residuals (median of
 * the norms / 1.5382, the median of the norm of a unit 3-D normal vector), unless given.
 * Robust step: in each of robust_rounds rounds, the scales are re-estimated at the
 * current X and motions whose normalized residual
 *   sqrt(|e_rot|^2 / sigma_rot^2 + |e_t|^2 / sigma_t^2) exceeds trim_k get weight 0.
 *
 * Everything is fixed-size and allocation-free: the poses of the motions are recomputed
 * from the session when needed (ec_motion_poses), medians are taken over an evenly
 * strided sample of at most HANDEYE_SCALE_SAMPLES motions, and the refinement keeps
 * one weight bit per motion: handeye_solve needs about 160 KiB of stack (the frame
 * refinement about 70 KiB: residual scratch and flags for EC_MAX_FRAMES frames).
 * Not thread-hostile: no global state; concurrent calls on distinct outputs are fine.
 */
#ifndef ENDOCAL_HANDEYE_H
#define ENDOCAL_HANDEYE_H

#include <stdatomic.h>
#include <stdint.h>

#include "endocal/cga.h"
#include "endocal/linalg.h"
#include "endocal/motion.h"

#define HANDEYE_SCALE_SAMPLES 4096
/* The passes over the motions test the cancel flag every this many motions. */
#define HANDEYE_CANCEL_STRIDE 4096
/* Motions whose rotation angle is below this carry no axis (pure translations). */
#define HANDEYE_MIN_ANGLE_RAD 1e-6

/* The 6x8 block D of one motion (see above) for unit motors A and B; the signs are
 * aligned inside (A and B taken with s >= 0). Lengths are used as given (no scaling). */
void handeye_block(struct cga_motor A, struct cga_motor B, struct ec_mat68 *D);

/* Incremental accumulation of the blocks: storage does not grow with the motions. */
struct handeye_accum {
	struct ec_mat8 r;       /* upper triangle R with R^T R = sum D^T D */
	double scatter[6];      /* sum of a a^T over the motions: xx, xy, xz, yy, yz, zz */
	double length_scale;    /* factor applied to the translations of A and B */
	uint32_t motions;       /* blocks added */
	uint32_t rotational;    /* of which with angle >= HANDEYE_MIN_ANGLE_RAD */
};

/* Empty accumulator. length_scale must be finite and > 0 (1 keeps mm). */
void handeye_accum_init(struct handeye_accum *acc, double length_scale);

/* Folds the block of motion (A, B) into acc (translations multiplied by acc's scale).
 * Returns EC_OK, EC_EARG (NULL) or EC_ENUMERIC (a non-finite component, or |q| not
 * within 1e-6 of 1); acc is unchanged on failure. */
int handeye_accum_add(struct handeye_accum *acc, struct cga_motor A, struct cga_motor B);

/* The linear solution of the paper. */
struct handeye_linear {
	struct cga_motor M_X;   /* unit motor of X = T_marker_from_camera, s >= 0, mm */
	struct ec_pose X;       /* the same as a pose */
	double sv[8];           /* singular values of the stacked system, descending
				   (sv[6], sv[7]: the two smallest, those of v7 and v8) */
	double cond;            /* sv[0] / sv[5]: condition of the system on the
				   complement of its 2-D null space (large = ill-posed) */
	double axis_spread_rad; /* spread of the motion axes: atan(sqrt(l2 / l1)) of the
				   eigenvalues l1 >= l2 of the axis scatter matrix */
	double mu, alpha, beta; /* as in the header comment (scaled units; mu = 0 when beta = 0) */
};

/* Solves the accumulated system. min_axis_spread_rad (>= 0; 0.01 is the default of
 * struct handeye_options) is the least axis spread accepted.
 * Returns EC_OK, EC_EARG (NULL, bad min_axis_spread_rad), or EC_ENUMERIC when:
 * fewer than 2 rotational motions, axes spread less than min_axis_spread_rad (all
 * parallel), rank < 6 (sv[5] <= 1e-12 sv[0]), the quadratic has no real root, or any
 * value is non-finite; *out untouched on failure. */
int handeye_accum_solve(const struct handeye_accum *acc, double min_axis_spread_rad,
			struct handeye_linear *out);

/* Residual of one motion at X (see header comment): e_rot (rad), e_t (mm), both in the
 * marker frame. A, B, X are poses as from ec_motion_poses. */
void handeye_residual(struct ec_pose A, struct ec_pose B, struct ec_pose X, double e_rot[3],
		      double e_t[3]);

struct handeye_options {
	double length_scale;        /* > 0: factor applied to lengths before the blocks;
				       0 (default): automatic, 0.1 / RMS of the translations
				       of the motions' A and B (~1/1000 for hand-held
				       motions; lets the rotation rows lead, see handeye.c) */
	double min_axis_spread_rad; /* default 0.01 rad (0.57 deg) */
	int refine;                 /* 1 (default): Levenberg-Marquardt after the linear step */
	int robust;                 /* 1 (default): trim frames (or motions) with large
				       residuals */
	uint32_t max_iter;          /* LM iterations per round (default 50; 0: no step, the
				       frame refinement then keeps the linear X) */
	uint32_t robust_rounds;     /* rounds of re-estimating scales and trimming (default 3;
				       the frame refinement adds its robust round 0) */
	double trim_k;              /* normalized residual beyond which a frame (or motion) is
				       trimmed (default 4.5; for 6-D normal noise,
				       P(> 4.5) ~ 0.25%) */
	double rot_sigma_rad;       /* motion refinement only: > 0: fixed rotation noise scale;
				       0 (default): estimated */
	double trans_sigma_mm;      /* motion refinement only: > 0: fixed translation noise
				       scale; 0 (default): estimated */
	uint32_t refine_max_motions;/* the refinement uses at most this many motions, evenly
				       strided from m (default 8192; 0: all). The linear step
				       always uses all. */
	int refine_frames;          /* 1 (default): refine X and G over the frames of the
				       motions; 0: over the motions */
	int lever_arm;              /* 1 (default): frame refinement models the hand rotation
				       noise through the lever arm; 0: per-axis scales only */
	const atomic_int *cancel;   /* NULL (default): never; else the solve gives up with
				       EC_ESTATE once *cancel != 0, read at the start, every
				       HANDEYE_CANCEL_STRIDE motions of each pass over the
				       motions, and before each round of the refinement */
};

/* Default options as documented in struct handeye_options. */
void handeye_options_default(struct handeye_options *o);

struct handeye_result {
	struct ec_pose X;            /* T_marker_from_camera: the refined one when refined == 1,
					else the linear one */
	struct cga_motor M_X;        /* X as a unit motor (s >= 0) */
	double X_mat4[16];           /* X as a row-major 4x4, mm */
	struct handeye_linear linear;/* the paper's linear solution with its singular values */
	double length_scale;         /* the factor used for the linear step */
	uint32_t motions;            /* motions given */
	int refined;                 /* 1 when X comes from the refinement */
	uint32_t refine_motions;     /* motions the refinement used (0 when not refined; all
					given for the frame refinement) */
	uint32_t inliers;            /* of those, with weight 1 at the end (all if not robust;
					frame refinement: whose two frames are inliers);
					n when not refined */
	uint32_t iterations;         /* LM iterations, all rounds */
	double rot_sigma_rad;        /* noise scales used to weight the refinement (frame
					refinement: RMS over the axes of sqrt(r), sqrt(t)) */
	double trans_sigma_mm;
	double rot_rms_rad;          /* RMS of the motion residuals |e_rot| and |e_t|
					(handeye_residual) over the inlier motions at X */
	double trans_rms_mm;
	double rot_rms_linear_rad;   /* the same over all motions at the linear X */
	double trans_rms_linear_mm;
	int have_G;                  /* 1 when G comes from the frame refinement */
	struct ec_pose G;            /* T_tracker_from_grid estimated with X */
	uint32_t refine_nframes;     /* frames the frame refinement used */
	uint32_t inlier_frames;      /* of those, inliers at the end */
	int refine_kept_start;       /* 1 when the refinement ended worse than it began and
					X is the linear one */
	double refine_cost_start;    /* robust cost at the linear X (with its best G) and at */
	double refine_cost_end;      /* the refined (X, G), same noise model */
	double eye_rot_sigma_rad[3]; /* frame noise model, sqrt of r: rotation per camera axis
					(eye and hand together) */
	double eye_trans_sigma_mm[3];/* sqrt of t: translation per camera axis (eye and hand
					translation together) */
	double hand_rot_sigma_rad;   /* sqrt of b: hand rotation through the lever arm */
	double rot_std_rad;          /* predicted error of X from the frame refinement: sqrt of
					the trace of the rotation block of the inverse
					Gauss-Newton matrix (the Cramer-Rao bound when the noise
					model holds), rad; what to expect of |rotation error| */
	double trans_std_mm;         /* the same for the translation of X, mm */
};

/* Full solve on the motions m[0 .. n-1] of session s: accumulation, linear solution,
 * then (opt->refine) the robust weighted refinement, over the frames of the motions
 * (refine_frames) or over the motions. opt NULL means defaults.
 * Returns EC_OK, or
 *   EC_EARG      NULL s/m/out, a motion index >= s->n or i == j, invalid options
 *   EC_ECAPACITY n > EC_MOTION_BUF
 *   EC_ENUMERIC  any degenerate case of handeye_accum_solve, a non-finite pose, or a
 *                refinement left with fewer than 2 inlier motions (3 inlier frames for
 *                the frame refinement) or a non-finite X or G
 *   EC_ESTATE    cancelled through opt->cancel (NULL pointers and options are checked
 *                first)
 * and leaves *out untouched on failure. */
int handeye_solve(const struct ec_session *s, const struct ec_motion *m, uint32_t n,
		  const struct handeye_options *opt, struct handeye_result *out);

/* handeye_solve with the frames of the frame refinement given: frames[0 .. n_frames-1]
 * (indices into s; duplicates allowed) instead of the frames of the motions, e.g. every
 * frame that the gate kept while the linear step gets only the selected motions.
 * frames NULL means the frames of the motions (handeye_solve). Returns as
 * handeye_solve, and EC_EARG for a frame index >= s->n. */
int handeye_solve_frames(const struct ec_session *s, const struct ec_motion *m, uint32_t n, const uint32_t *frames,
			 uint32_t n_frames, const struct handeye_options *opt, struct handeye_result *out);

#endif
