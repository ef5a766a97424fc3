/*
 * handeye_internal.h — what the parts of the hand-eye solver share (private to
 * src/core, not a public API): handeye.c (the linear method, the residuals of a motion,
 * the options and handeye_solve), handeye_motions.c (the refinement over the motions)
 * and handeye_frames.c (the refinement of X and G over the frames). See handeye.h for
 * the equations.
 */
#ifndef ENDOCAL_HANDEYE_INTERNAL_H
#define ENDOCAL_HANDEYE_INTERNAL_H

#include <math.h>
#include <stdatomic.h>
#include <stdint.h>

#include "endocal/handeye.h"
#include "endocal/motion.h"
#include "endocal/timeoffset.h"
#include "cancel_internal.h"

/* the cancel test of the passes over the motions, every HANDEYE_CANCEL_STRIDE motions */
#define CANCEL_AT(k, cancel) ((k) % HANDEYE_CANCEL_STRIDE == 0 && cancel_requested(cancel))

/* floors that keep the weights finite on noise-free data */
#define SIGMA_ROT_FLOOR 1e-12
#define SIGMA_T_FLOOR 1e-9

struct scales {
	double rot, t;
};

static inline double dot4(const double *a, const double *b)
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
}

static inline struct ec_quat pos_w(struct ec_quat q)
{
	if (q.w < 0)
		q.w = -q.w, q.x = -q.x, q.y = -q.y, q.z = -q.z;
	return q;
}

/* In place: the lower triangle and diagonal of the symmetric np x np matrix in L
 * (row-major; the strict upper triangle is neither read nor written) become its
 * Cholesky factor. 0 when not positive definite (or not finite). */
static inline int chol_inplace(double *L, int np)
{
	for (int j = 0; j < np; j++) {
		double d = L[(np + 1) * j];
		for (int k = 0; k < j; k++)
			d -= L[np * j + k] * L[np * j + k];
		if (!(d > 0) || !isfinite(d))
			return 0;
		d = sqrt(d);
		L[(np + 1) * j] = d;
		for (int i = j + 1; i < np; i++) {
			double v = L[np * i + j];
			for (int k = 0; k < j; k++)
				v -= L[np * i + k] * L[np * j + k];
			L[np * i + j] = v / d;
		}
	}
	return 1;
}

/* Solves (H + lambda diag(H)) x = -g by Cholesky for an np x np system (np <= 13);
 * 0 when not positive definite. */
static inline int solve_n(const double *H, const double *g, double lambda, double *x, int np)
{
	double L[169];
	for (int i = 0; i < np * np; i++)
		L[i] = H[i];
	for (int i = 0; i < np; i++)
		L[(np + 1) * i] += lambda * H[(np + 1) * i];
	if (!chol_inplace(L, np))
		return 0;
	double y[13];
	for (int i = 0; i < np; i++) {
		double v = -g[i];
		for (int k = 0; k < i; k++)
			v -= L[np * i + k] * y[k];
		y[i] = v / L[(np + 1) * i];
	}
	for (int i = np - 1; i >= 0; i--) {
		double v = y[i];
		for (int k = i + 1; k < np; k++)
			v -= L[np * k + i] * x[k];
		x[i] = v / L[(np + 1) * i];
	}
	for (int i = 0; i < np; i++)
		if (!isfinite(x[i]))
			return 0;
	return 1;
}

/* Residuals of motion (A, B) at X and (when J != NULL) their 6x6 Jacobian, rows e_rot
 * then e_t, columns delta (left rotation increment of R_X) then dt (handeye.c). */
void he_residual_jac(struct ec_pose A, struct ec_pose B, struct ec_pose X, double e[6], double J[36]);

/* RMS of |e_rot| and |e_t| over the motions m[0, stride, ...] of weight 1 in the bitset
 * wb (all when wb is NULL). Returns EC_OK, or EC_ESTATE when cancelled (*rr, *rt
 * untouched then). (handeye_motions.c) */
int he_rms(const struct ec_session *s, const struct ec_motion *m, uint32_t n, uint32_t stride, struct ec_pose X,
	   const uint64_t *wb, const atomic_int *cancel, double *rr, double *rt);

struct refine_out {
	struct ec_pose X;
	struct scales sc;
	uint32_t inliers, iterations, used;
	double rot_rms, t_rms;
};

/* The robust refinement of X over the motions from X (handeye_motions.c). Returns
 * EC_OK, EC_ENUMERIC, EC_ESTATE (cancelled). */
int he_refine_motions(const struct ec_session *s, const struct ec_motion *m, uint32_t n, struct ec_pose X,
		      const struct handeye_options *o, struct refine_out *out);

/* Noise model of a frame residual (variances; see handeye.h). */
struct fnoise {
	double r[3];   /* rotation, per camera axis, rad^2 */
	double t[3];   /* translation, per camera axis, mm^2 */
	double b;      /* hand rotation per component, rad^2, through the lever arm */
	/* offset mode (0 otherwise): the hand's interpolated noise varies by frame */
	double hr, ht; /* hand rotation (rad^2) and translation (mm^2) variance per component */
	double kbar;   /* mean interpolation factor the fit above stands for */
};

struct frefine_out {
	struct ec_pose X, G;
	struct fnoise nz;
	uint32_t frames, inlier_frames, iterations;
	double cost_start, cost_end;
	int kept_start;
	double rot_std_rad, trans_std_mm;   /* predicted standard errors of X */
	double tau_ns, tau_sd_ns;           /* offset mode: the offset and its standard error */
	uint8_t inlier[EC_MAX_FRAMES];   /* by frame index: 1 for an inlier frame */
};

struct sync_sample;

/* The offset mode of the frame refinement (timeoffset.h): frame i's hand pose is the
 * hand stream interpolated at t_i - tau, tau a 13th parameter (in ms inside the LM). */
struct he_offset {
	const struct sync_sample *hand;
	uint32_t n_hand;
	int64_t max_gap_ns;
	struct ec_session *s;     /* the pairs: t_ns and E given, H rewritten at each tau */
	double (*vel)[6];         /* hand velocity at each pair (rad/s, mm/s) */
	double *kappa;            /* hand noise variance factor at each pair: (1-u)^2 + u^2 */
	double *dkappa;           /* its derivative along the offset, per ms */
	struct timeoffset_smooth_seg (*seg)[2];   /* each pair's last two smoothed hand segments, the
						     latest first (a = UINT32_MAX: none); a step back and
						     forth across a sample (a kink) smooths nothing again */
	double hr, ht;            /* the hand stream's noise variances (rad^2, mm^2 per component) */
	double tau0_ns, range_ns; /* start, and the largest move from it */
	double tau_ns;            /* the offset s holds the hand poses for */
};

/* The hand stream's own noise variances per component, rotation (rad^2) and translation
 * (mm^2), from the second differences of consecutive samples (timeoffset.c); scratch
 * holds 3 TIMEOFFSET_NOISE_SAMPLES doubles. */
void timeoffset_hand_noise(const struct sync_sample *h, uint32_t n, double *scratch, double *vr, double *vt);

/* The refinement of X and G over the frames with used[i] = 1 (by frame index, s->n
 * entries), from X0 (handeye_frames.c); with oc (else NULL) the offset too, over oc->s
 * (s is then ignored). Returns EC_OK, EC_ENUMERIC, EC_ESTATE, and EC_ENOTFOUND (offset
 * mode: a frame's hand pose cannot be interpolated at the start). */
int he_refine_frames(const struct ec_session *s, const uint8_t *used, struct ec_pose X0,
		     const struct handeye_options *o, struct he_offset *oc, struct frefine_out *out);

#endif
