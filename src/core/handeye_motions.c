/*
 * handeye_motions.c — the robust, noise-weighted Levenberg-Marquardt refinement of X
 * over the motions (handeye_options.refine_frames = 0; the earlier method, kept for
 * comparison). See handeye.h for what is minimized.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "handeye_internal.h"
#include "robust_internal.h"

/* Robust noise scales at X from a strided sample of the motions. */
static struct scales estimate_scales(const struct ec_session *s, const struct ec_motion *m,
				     uint32_t n, struct ec_pose X, const struct handeye_options *o)
{
	double sr[HANDEYE_SCALE_SAMPLES], st[HANDEYE_SCALE_SAMPLES];
	uint32_t stride = n / HANDEYE_SCALE_SAMPLES + 1, ns = 0;
	for (uint32_t k = 0; k < n && ns < HANDEYE_SCALE_SAMPLES; k += stride) {
		struct ec_pose A, B;
		double e[6];
		ec_motion_poses(s, &m[k], &A, &B);
		he_residual_jac(A, B, X, e, NULL);
		sr[ns] = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
		st[ns] = sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]);
		ns++;
	}
	struct scales sc;
	sc.rot = o->rot_sigma_rad > 0 ? o->rot_sigma_rad
				      : fmax(median_inplace(sr, ns) / CHI3_MEDIAN, SIGMA_ROT_FLOOR);
	sc.t = o->trans_sigma_mm > 0 ? o->trans_sigma_mm : fmax(median_inplace(st, ns) / CHI3_MEDIAN, SIGMA_T_FLOOR);
	return sc;
}

static double norm_resid2(const double e[6], struct scales sc)
{
	return (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) / (sc.rot * sc.rot) +
	       (e[3] * e[3] + e[4] * e[4] + e[5] * e[5]) / (sc.t * sc.t);
}

/* Weights of a round in a bitset (1: used, 0: trimmed), judged at the round's
 * starting X0; returns the count of ones. trim2 <= 0 keeps everything. */
static uint32_t set_weights(const struct ec_session *s, const struct ec_motion *m, uint32_t n,
			    uint32_t stride, struct ec_pose X0, struct scales sc, double trim2, uint64_t *wb)
{
	uint32_t cnt = 0;
	for (uint32_t w = 0; w < (n + 63) / 64; w++)
		wb[w] = 0;
	for (uint32_t k = 0; k < n; k += stride) {
		int keep = 1;
		if (trim2 > 0) {
			struct ec_pose A, B;
			double e[6];
			ec_motion_poses(s, &m[k], &A, &B);
			he_residual_jac(A, B, X0, e, NULL);
			keep = norm_resid2(e, sc) <= trim2;
		}
		if (keep) {
			wb[k / 64] |= 1ull << (k % 64);
			cnt++;
		}
	}
	return cnt;
}

static int weight_of(const uint64_t *wb, uint32_t k) { return (int)((wb[k / 64] >> (k % 64)) & 1u); }

/* Weighted cost at X, and optionally the normal equations H = J^T W J, g = J^T W e. */
static double cost_normal(const struct ec_session *s, const struct ec_motion *m, uint32_t n,
			  uint32_t stride, struct ec_pose X, const uint64_t *wb, struct scales sc,
			  double H[36], double g[6])
{
	double F = 0;
	if (H) {
		memset(H, 0, 36 * sizeof(double));
		memset(g, 0, 6 * sizeof(double));
	}
	double wr = 1.0 / (sc.rot * sc.rot), wt = 1.0 / (sc.t * sc.t);
	for (uint32_t k = 0; k < n; k += stride) {
		if (!weight_of(wb, k))
			continue;
		struct ec_pose A, B;
		ec_motion_poses(s, &m[k], &A, &B);
		double e[6], J[36];
		he_residual_jac(A, B, X, e, H ? J : NULL);
		F += norm_resid2(e, sc);
		if (!H)
			continue;
		for (int r = 0; r < 6; r++) {
			double w = r < 3 ? wr : wt;
			const double *Jr = &J[6 * r];
			for (int a = 0; a < 6; a++) {
				if (Jr[a] == 0)
					continue;
				double wa = w * Jr[a];
				g[a] += wa * e[r];
				for (int b = a; b < 6; b++)
					H[6 * a + b] += wa * Jr[b];
			}
		}
	}
	if (H)
		for (int a = 0; a < 6; a++)
			for (int b = 0; b < a; b++)
				H[6 * a + b] = H[6 * b + a];
	return F;
}

static int solve6(const double H[36], const double g[6], double lambda, double x[6])
{
	return solve_n(H, g, lambda, x, 6);
}

static struct ec_pose apply_step(struct ec_pose X, const double d[6])
{
	struct ec_pose r;
	r.q = pos_w(ec_quat_normalize(ec_quat_mul(ec_quat_from_rotvec(ec_v3(d[0], d[1], d[2])), X.q)));
	r.t = ec_v3_add(X.t, ec_v3(d[3], d[4], d[5]));
	return r;
}

/* RMS of |e_rot| and |e_t| over the motions of weight 1 (all when wb is NULL).
 * Returns EC_OK, or EC_ESTATE when cancelled (*rr, *rt untouched then). */
int he_rms(const struct ec_session *s, const struct ec_motion *m, uint32_t n, uint32_t stride,
       struct ec_pose X, const uint64_t *wb, const atomic_int *cancel, double *rr, double *rt)
{
	double sr = 0, st = 0;
	uint32_t c = 0;
	for (uint32_t k = 0; k < n; k += stride) {
		if (CANCEL_AT(k, cancel))
			return EC_ESTATE;
		if (wb && !weight_of(wb, k))
			continue;
		struct ec_pose A, B;
		ec_motion_poses(s, &m[k], &A, &B);
		double e[6];
		he_residual_jac(A, B, X, e, NULL);
		sr += e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
		st += e[3] * e[3] + e[4] * e[4] + e[5] * e[5];
		c++;
	}
	*rr = c ? sqrt(sr / c) : 0;
	*rt = c ? sqrt(st / c) : 0;
	return EC_OK;
}

int he_refine_motions(const struct ec_session *s, const struct ec_motion *m, uint32_t n, struct ec_pose X,
		  const struct handeye_options *o, struct refine_out *out)
{
	/* one bit per motion: 64 KiB of stack at EC_MOTION_BUF */
	uint64_t wb[(EC_MOTION_BUF + 63) / 64];
	uint32_t rounds = o->robust ? (o->robust_rounds ? o->robust_rounds : 1) : 1;
	uint32_t iters = 0, inl = n;
	struct scales sc = {1, 1};
	double trim2 = o->robust ? o->trim_k * o->trim_k : 0;
	/* at most refine_max_motions motions, evenly strided (the motions of one session
	 * are highly redundant: they share frames) */
	uint32_t cap = o->refine_max_motions, stride = cap && n > cap ? (n + cap - 1) / cap : 1;
	uint64_t prev_sum = 0;
	for (uint32_t round = 0; round < rounds; round++) {
		if (cancel_requested(o->cancel))
			return EC_ESTATE;
		sc = estimate_scales(s, m, n, X, o);
		uint32_t prev_inl = inl;
		inl = set_weights(s, m, n, stride, X, sc, trim2, wb);
		if (inl < 2)
			return EC_ENUMERIC;
		/* the same inlier set as the last round (count and checksum): converged */
		uint64_t sum = 0;
		for (uint32_t w = 0; w < (n + 63) / 64; w++)
			sum = sum * 0x9e3779b97f4a7c15ull + wb[w];
		if (round > 0 && inl == prev_inl && sum == prev_sum)
			break;
		prev_sum = sum;
		double H[36], g[6];
		double F = cost_normal(s, m, n, stride, X, wb, sc, H, g);
		double lambda = 1e-6;
		for (uint32_t it = 0; it < o->max_iter; it++) {
			double d[6] = {0, 0, 0, 0, 0, 0};
			int improved = 0;
			/* raise the damping until a step lowers the cost (or give up) */
			while (lambda < 1e12) {
				if (solve6(H, g, lambda, d)) {
					struct ec_pose Xn = apply_step(X, d);
					double Fn = cost_normal(s, m, n, stride, Xn, wb, sc, NULL, NULL);
					if (Fn <= F) {
						X = Xn;
						double Fold = F;
						F = cost_normal(s, m, n, stride, X, wb, sc, H, g);
						lambda = fmax(lambda * 0.1, 1e-12);
						improved = 1;
						if (Fold - F <= 1e-14 * Fold)
							improved = 2;
						break;
					}
				}
				lambda *= 10;
			}
			iters++;
			if (!improved || improved == 2)
				break;
			double step = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) +
				      sqrt(d[3] * d[3] + d[4] * d[4] + d[5] * d[5]) * 1e-3;
			if (step < 1e-13)
				break;
		}
		if (!ec_pose_is_finite(X))
			return EC_ENUMERIC;
	}
	out->X = X;
	out->sc = sc;
	out->iterations = iters;
	/* the final weights are those of the last round */
	out->inliers = inl;
	he_rms(s, m, n, stride, X, wb, NULL, &out->rot_rms, &out->t_rms);
	out->used = (n + stride - 1) / stride;
	return EC_OK;
}
