/*
 * handeye_frames.c — the refinement of X and G together over the frames, every frame
 * once, with camera-frame residuals whitened by a noise model fitted to the data
 * (per-axis eye noise, hand rotation through the lever arm); see handeye.h for what is
 * minimized.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "handeye_internal.h"
#include "robust_internal.h"
#include "endocal/timeoffset.h"

/* ---- the frame refinement: X and G jointly, every frame once ---------------------- */

/* Rotation-matrix helpers (row-major 3x3). */
static void m3_mul(const double *a, const double *b, double *c)
{
	for (int r = 0; r < 3; r++)
		for (int k = 0; k < 3; k++)
			c[3 * r + k] = a[3 * r] * b[k] + a[3 * r + 1] * b[3 + k] + a[3 * r + 2] * b[6 + k];
}

/* The current estimate with what every frame residual needs from it. */
struct fpoint {
	struct ec_pose X, G;
	struct ec_quat qxc;   /* q_X* */
	struct ec_vec3 txc;   /* R_X^T t_X */
	double RXt[9];        /* R_X^T */
};

static struct fpoint fpoint_make(struct ec_pose X, struct ec_pose G)
{
	struct fpoint p;
	p.X = X;
	p.G = G;
	p.qxc = ec_quat_conj(X.q);
	p.txc = ec_quat_rotate(p.qxc, X.t);
	ec_quat_to_mat3(p.qxc, p.RXt);
	return p;
}

/* Residual of frame (H, E) at (X, G) (see handeye.h): e[0..2] rotation (rad, camera
 * frame), e[3..5] translation (mm, camera frame), and the lever arm l = R_X^T t_P (mm,
 * camera frame; the grid origin seen from the marker origin, P = H^-1 G). When
 * J != NULL, its 6x12 Jacobian, columns (dX rotation, dX translation, dG rotation,
 * dG translation) as applied by apply_step12. */
static void frame_residual(struct ec_pose H, struct ec_pose E, const struct fpoint *x, double e[6], double lever[3],
			   double *J)
{
	struct ec_quat qhc = ec_quat_conj(H.q);
	struct ec_quat qpm = ec_quat_mul(qhc, x->G.q);                       /* q_P */
	struct ec_vec3 tpm = ec_quat_rotate(qhc, ec_v3_sub(x->G.t, H.t));    /* t_P */
	struct ec_quat qp = ec_quat_mul(x->qxc, qpm);                        /* predicted q_E */
	struct ec_vec3 l = ec_quat_rotate(x->qxc, tpm);
	struct ec_vec3 tp = ec_v3_sub(l, x->txc);                            /* predicted t_E */
	struct ec_quat qc = ec_quat_mul(E.q, ec_quat_conj(qp));              /* R_E R_pred^T */
	double sg = qc.w >= 0 ? 1.0 : -1.0;
	double w = sg * qc.w, vx = sg * qc.x, vy = sg * qc.y, vz = sg * qc.z;
	e[0] = 2 * vx, e[1] = 2 * vy, e[2] = 2 * vz;
	e[3] = E.t.x - tp.x, e[4] = E.t.y - tp.y, e[5] = E.t.z - tp.z;
	if (lever)
		lever[0] = l.x, lever[1] = l.y, lever[2] = l.z;
	if (!J)
		return;
	/* K = d e_rot / d(right increment of q_pred*) = w I + [v]x */
	double K[9] = {w, -vz, vy, vz, w, -vx, -vy, vx, w};
	double Rct[9], KR[9];
	ec_quat_to_mat3(ec_quat_mul(x->qxc, qhc), Rct);   /* (R_H R_X)^T: tracker -> camera */
	m3_mul(K, Rct, KR);
	double Tx[9] = {0, -tp.z, tp.y, tp.z, 0, -tp.x, -tp.y, tp.x, 0};
	for (int r = 0; r < 3; r++) {
		double *Jr = &J[12 * r], *Jt = &J[12 * (3 + r)];
		for (int k = 0; k < 3; k++) {
			Jr[k] = K[3 * r + k];
			Jr[3 + k] = 0;
			Jr[6 + k] = -KR[3 * r + k];
			Jr[9 + k] = 0;
			Jt[k] = -Tx[3 * r + k];
			Jt[3 + k] = x->RXt[3 * r + k];
			Jt[6 + k] = 0;
			Jt[9 + k] = -Rct[3 * r + k];
		}
	}
}

/* X <- (q_X dq_x, t_X + dt_x) (rotation increment in the camera frame),
 * G <- (dq_g q_G, t_G + dt_g) (increments in the tracker frame). */
static void apply_step12(struct ec_pose *X, struct ec_pose *G, const double d[12])
{
	X->q = pos_w(ec_quat_normalize(ec_quat_mul(X->q, ec_quat_from_rotvec(ec_v3(d[0], d[1], d[2])))));
	X->t = ec_v3_add(X->t, ec_v3(d[3], d[4], d[5]));
	G->q = pos_w(ec_quat_normalize(ec_quat_mul(ec_quat_from_rotvec(ec_v3(d[6], d[7], d[8])), G->q)));
	G->t = ec_v3_add(G->t, ec_v3(d[9], d[10], d[11]));
}


/* Lower Cholesky factor of the 6x6 covariance of a frame with lever l; 0 if not PD. */
static int frame_chol_k(const struct fnoise *nz, const double l[3], double dk, double L[36]);
__attribute__((unused)) static int frame_chol(const struct fnoise *nz, const double l[3], double L[36])
{
	return frame_chol_k(nz, l, 0, L);
}

/* As frame_chol for a frame whose hand pose is interpolated with the noise factor
 * kappa = kbar + dk (offset mode): its hand noise (nz->hr rotation, nz->ht translation,
 * and the lever term) scaled by kappa / kbar instead of the average. */
static int frame_chol_k(const struct fnoise *nz, const double l[3], double dk, double L[36])
{
	double *S = L;   /* the covariance, factored in place */
	memset(S, 0, 36 * sizeof(double));
	double b = nz->kbar > 0 ? nz->b * (1 + dk / nz->kbar) : nz->b;
	/* [l]x */
	double Lx[9] = {0, -l[2], l[1], l[2], 0, -l[0], -l[1], l[0], 0};
	double l2 = l[0] * l[0] + l[1] * l[1] + l[2] * l[2];
	for (int r = 0; r < 3; r++) {
		S[7 * r] = fmax(nz->r[r] + dk * nz->hr, 0.1 * nz->r[r]);
		S[7 * (3 + r)] = fmax(nz->t[r] + dk * nz->ht, 0.1 * nz->t[r]);
		for (int k = 0; k < 3; k++) {
			/* Cov(e_rot, e_t) = b [l]x, Cov(e_t) += b (|l|^2 I - l l^T) */
			S[6 * r + 3 + k] = b * Lx[3 * r + k];
			S[6 * (3 + k) + r] = b * Lx[3 * r + k];
			S[6 * (3 + r) + 3 + k] += b * ((r == k) * l2 - l[r] * l[k]);
		}
	}
	if (!chol_inplace(L, 6))
		return 0;
	for (int j = 1; j < 6; j++)
		for (int i = 0; i < j; i++)
			L[6 * i + j] = 0;
	return 1;
}

/* In place: x <- L^-1 x for ncol columns of stride ncol (x is 6 x ncol). */
static void forward_sub(const double L[36], double *x, int ncol)
{
	for (int r = 0; r < 6; r++)
		for (int c = 0; c < ncol; c++) {
			double v = x[ncol * r + c];
			for (int k = 0; k < r; k++)
				v -= L[6 * r + k] * x[ncol * k + c];
			x[ncol * r + c] = v / L[7 * r];
		}
}

struct fset {
	const struct ec_session *s;
	uint32_t nf;
	uint16_t idx[EC_MAX_FRAMES];     /* frames used */
	uint8_t inl[EC_MAX_FRAMES];      /* 1: inlier (by position in idx) */
	struct he_offset *oc;            /* NULL, or the time offset is a 13th parameter */
};

/* fix flags of frame_normal and frame_lm */
#define FIX_X 1     /* the X columns are frozen */
#define FIX_TAU 2   /* the offset column is frozen */

/* Number of parameters: X, G and (offset mode) the offset in ms. */
static int fs_np(const struct fset *fs) { return fs->oc ? 13 : 12; }

/* Offset mode: frame k's interpolation noise factor less the average the noise model
 * was fitted at; 0 otherwise. */
static double fs_dk(const struct fset *fs, uint32_t k, const struct fnoise *nz)
{
	return fs->oc && nz->kbar > 0 ? fs->oc->kappa[fs->idx[k]] - nz->kbar : 0;
}

/* Offset mode: the hand poses of every frame of fs interpolated at t_i - tau_ns into
 * oc->s (== fs->s), with their velocities. 0 (and oc->s partly rewritten: call again
 * with the previous tau) when tau is outside oc's range or a frame cannot be
 * interpolated. */
static int oc_set_tau(const struct fset *fs, double tau_ns)
{
	struct he_offset *oc = fs->oc;
	if (!(fabs(tau_ns - oc->tau0_ns) <= oc->range_ns))
		return 0;
	int64_t tau = (int64_t)llround(tau_ns);
	for (uint32_t k = 0; k < fs->nf; k++) {
		struct ec_pair *p = &oc->s->pair[fs->idx[k]];
		int64_t t = p->t_ns - tau;
		double dk_dt;
		struct timeoffset_smooth_seg *sg = oc->seg[fs->idx[k]];
		if (!timeoffset_smooth_covers(&sg[0], t)) {
			struct timeoffset_smooth_seg older = sg[1];
			sg[1] = sg[0];
			if (timeoffset_smooth_covers(&older, t))
				sg[0] = older;
			else if (timeoffset_smooth_segment(oc->hand, oc->n_hand, oc->max_gap_ns, t, &sg[0]) != EC_OK) {
				sg[0].a = UINT32_MAX;
				return 0;
			}
		}
		timeoffset_smooth_eval(sg, t, &p->H, oc->vel[fs->idx[k]], &oc->kappa[fs->idx[k]], &dk_dt);
		/* d kappa / d offset per ms: t = t_i - offset */
		oc->dkappa[fs->idx[k]] = -dk_dt * 1e6;
	}
	oc->tau_ns = tau_ns;
	return 1;
}

/* Whitened squared residual of frame k; -1 when the covariance is not PD. */
static double frame_d2(const struct fset *fs, uint32_t k, const struct fpoint *x, const struct fnoise *nz)
{
	const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
	double e[6], l[3], L[36];
	frame_residual(p->H, p->E, x, e, l, NULL);
	if (!frame_chol_k(nz, l, fs_dk(fs, k, nz), L))
		return -1;
	forward_sub(L, e, 1);
	double d2 = 0;
	for (int r = 0; r < 6; r++)
		d2 += e[r] * e[r];
	return d2;
}

/* Offset mode: half the derivative of d2 = e^T S^-1 e along the offset through the
 * frame's covariance S (kappa moves with the offset; see frame_chol_k), which the
 * Gauss-Newton gradient J~^T e~ leaves out: -1/2 dkappa z^T S_h z with z = S^-1 e and S_h
 * = dS / dkappa. Without it the steps stop where the cost with the covariances frozen is
 * flat, the biased point the kappa model is there to avoid. ew = L^-1 e (whitened). */
static double kappa_gradient(const struct fset *fs, uint32_t k, const struct fnoise *nz, const double L[36],
			     const double ew[6], const double l[3])
{
	if (!(nz->kbar > 0))
		return 0;
	double z[6];
	for (int r = 5; r >= 0; r--) {   /* z = L^-T ew */
		double v = ew[r];
		for (int c = r + 1; c < 6; c++)
			v -= L[6 * c + r] * z[c];
		z[r] = v / L[7 * r];
	}
	double bb = nz->b / nz->kbar, l2 = l[0] * l[0] + l[1] * l[1] + l[2] * l[2];
	struct ec_vec3 zr = ec_v3(z[0], z[1], z[2]), zt = ec_v3(z[3], z[4], z[5]), lv = ec_v3(l[0], l[1], l[2]);
	/* z^T S_h z: hr |zr|^2 + ht |zt|^2 + bb (2 zr . (l x zt) + |l|^2 |zt|^2 - (l . zt)^2) */
	double lz = ec_v3_dot(lv, zt);
	double q = nz->hr * ec_v3_dot(zr, zr) + nz->ht * ec_v3_dot(zt, zt) +
		   bb * (2 * ec_v3_dot(zr, ec_v3_cross(lv, zt)) + l2 * ec_v3_dot(zt, zt) - lz * lz);
	return -0.5 * fs->oc->dkappa[fs->idx[k]] * q;
}

/* Cost sum of d2 over inliers and optionally H = J~^T J~, g = J~^T e~ (whitened).
 * fix (FIX_X, FIX_TAU): those columns are frozen (identity rows, zero gradient).
 * Offset mode: 13 parameters (the last the offset in ms), H np x np. Returns -1 on a
 * non-PD covariance. */
static double frame_normal(const struct fset *fs, const struct fpoint *x, const struct fnoise *nz, double *H,
			   double *g, int fix)
{
	double F = 0;
	const int np = fs_np(fs);
	if (H) {
		memset(H, 0, (size_t)(np * np) * sizeof(double));
		memset(g, 0, (size_t)np * sizeof(double));
	}
	for (uint32_t k = 0; k < fs->nf; k++) {
		if (!fs->inl[k])
			continue;
		const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
		double e[6], l[3], L[36], J12[72], J[78];
		frame_residual(p->H, p->E, x, e, l, H ? J12 : NULL);
		if (!frame_chol_k(nz, l, fs_dk(fs, k, nz), L))
			return -1;
		forward_sub(L, e, 1);
		for (int r = 0; r < 6; r++)
			F += e[r] * e[r];
		if (!H)
			continue;
		for (int r = 0; r < 6; r++)
			memcpy(&J[np * r], &J12[12 * r], 12 * sizeof(double));
		if (np == 13) {
			/* d/d offset (per ms): the hand at t - offset moves by -(w, v) d offset,
			 * which acts on the residual as the G increment (w, w x (t_G - t_H) + v) */
			const double *vel = fs->oc->vel[fs->idx[k]];
			struct ec_vec3 w = ec_v3(vel[0] * 1e-3, vel[1] * 1e-3, vel[2] * 1e-3);
			struct ec_vec3 u = ec_v3_add(ec_v3_cross(w, ec_v3_sub(x->G.t, p->H.t)),
						     ec_v3(vel[3] * 1e-3, vel[4] * 1e-3, vel[5] * 1e-3));
			for (int r = 0; r < 6; r++) {
				const double *Jr = &J12[12 * r];
				J[np * r + 12] = Jr[6] * w.x + Jr[7] * w.y + Jr[8] * w.z + Jr[9] * u.x + Jr[10] * u.y +
						 Jr[11] * u.z;
			}
		}
		forward_sub(L, J, np);
		double g_kappa = np == 13 ? kappa_gradient(fs, k, nz, L, e, l) : 0;
		/* one store per entry of the upper triangle (the 6-row sum in registers) */
		for (int a = 0; a < np; a++) {
			double j0 = J[a], j1 = J[np + a], j2 = J[2 * np + a], j3 = J[3 * np + a], j4 = J[4 * np + a],
			       j5 = J[5 * np + a];
			g[a] += j0 * e[0] + j1 * e[1] + j2 * e[2] + j3 * e[3] + j4 * e[4] + j5 * e[5] + (a == 12 ? g_kappa : 0);
			for (int c = a; c < np; c++)
				H[np * a + c] += j0 * J[c] + j1 * J[np + c] + j2 * J[2 * np + c] + j3 * J[3 * np + c] +
						 j4 * J[4 * np + c] + j5 * J[5 * np + c];
		}
	}
	if (H) {
		for (int a = 0; a < np; a++)
			for (int c = 0; c < a; c++)
				H[np * a + c] = H[np * c + a];
		for (int a = 0; a < np; a++) {
			if (!((fix & FIX_X) && a < 6) && !((fix & FIX_TAU) && a == 12))
				continue;
			for (int c = 0; c < np; c++)
				H[np * a + c] = H[np * c + a] = 0;
			H[(np + 1) * a] = 1;
			g[a] = 0;
		}
	}
	return F;
}

/* Levenberg-Marquardt on the inlier frames, one Jacobian pass per trial step (the
 * normal equations at an accepted point serve the next step). Stops when the cost
 * falls, or the quadratic model predicts it to fall, by less than FRAME_LM_RTOL of
 * itself, or when the step is below 1e-10 rad and 1e-7 mm. Returns the iterations
 * made. */
#define FRAME_LM_RTOL 1e-10
#define FRAME_LM_RTOL_OFFSET 1e-8

/* A step below 1e-9 rad, 1e-6 mm and 1e-6 ms in every component. */
static int step_negligible(const double d[13])
{
	for (int k = 0; k < 13; k++)
		if (fabs(d[k]) > (k == 12 ? 1e-6 : k % 6 < 3 ? 1e-9 : 1e-6))
			return 0;
	return 1;
}
static uint32_t frame_lm(const struct fset *fs, struct ec_pose *X, struct ec_pose *G, const struct fnoise *nz,
			 uint32_t max_iter, int fix)
{
	double H[169], g[13], Hn[169], gn[13];
	const int np = fs_np(fs);
	const double rtol = np == 13 ? FRAME_LM_RTOL_OFFSET : FRAME_LM_RTOL;
	struct fpoint x = fpoint_make(*X, *G);
	double F = frame_normal(fs, &x, nz, H, g, fix);
	if (F < 0)
		return 0;
	double lambda = 1e-8;
	uint32_t it;
	for (it = 0; it < max_iter; it++) {
		double d[13] = {0};
		int improved = 0;
		while (lambda < 1e12) {
			if (solve_n(H, g, lambda, d, np)) {
				/* the decrease the quadratic model predicts, -(g.d + d.H.d / 2):
				 * when even that is negligible, the minimum is reached (trying
				 * the step would only meet rounding noise and raise lambda) */
				double pred = 0;
				for (int a = 0; a < np; a++) {
					double hd = 0;
					for (int c = 0; c < np; c++)
						hd += H[np * a + c] * d[c];
					pred -= d[a] * (g[a] + 0.5 * hd);
				}
				if (!(pred > rtol * F) || (np == 13 && lambda > 1 && step_negligible(d))) {
					/* offset mode: at a kink of the cost (every frame on a tracker
					 * sample: locked clocks) the model keeps predicting a decrease
					 * the steps never get; once lambda has shrunk them to nothing,
					 * stop instead of trying up to lambda 1e12 */
					improved = 2;
					break;
				}
				struct ec_pose Xn = *X, Gn = *G;
				apply_step12(&Xn, &Gn, d);
				struct fpoint xn = fpoint_make(Xn, Gn);
				double tau_prev = fs->oc ? fs->oc->tau_ns : 0;
				int moved = np == 13 && d[12] != 0;
				double Fn = -1;
				/* offset mode: the cost alone first (a trial at a kink is
				 * often refused), the normal equations once accepted */
				if (!moved || oc_set_tau(fs, tau_prev + d[12] * 1e6))
					Fn = frame_normal(fs, &xn, nz, np == 13 ? NULL : Hn, gn, fix);
				if (np == 13 && Fn >= 0 && Fn <= F)
					Fn = frame_normal(fs, &xn, nz, Hn, gn, fix);
				if (moved && !(Fn >= 0 && Fn <= F))
					oc_set_tau(fs, tau_prev);   /* back to the accepted offset */
				if (Fn >= 0 && Fn <= F) {
					*X = Xn;
					*G = Gn;
					memcpy(H, Hn, sizeof H);
					memcpy(g, gn, sizeof g);
					improved = F - Fn <= rtol * F ? 2 : 1;
					F = Fn;
					lambda = fmax(lambda * 0.1, 1e-12);
					break;
				}
			}
			lambda *= 10;
		}
		if (improved != 1)
			break;
		double sr = 0, st = 0;
		for (int k = 0; k < 12; k++) {
			if (k % 6 < 3)
				sr = fmax(sr, fabs(d[k]));
			else
				st = fmax(st, fabs(d[k]));
		}
		if (sr < 1e-10 && st < 1e-7 && fabs(d[12]) < 1e-7)
			break;
	}
	return it + 1;
}

/* G from X: the frame whose G_i = H_i X E_i agrees with most others (within
 * G_INIT_TOL_RAD) among an evenly strided sample, then the sign-aligned mean of the
 * quaternions and the median of the translations of the frames that agree. scratch
 * holds 6 EC_MAX_FRAMES doubles. */
#define G_INIT_CANDIDATES 16
#define G_INIT_TOL_RAD (3.0 * M_PI / 180.0)
static struct ec_pose init_g(const struct fset *fs, struct ec_pose X, double *scratch)
{
	double *q = scratch, *t = scratch + 4 * EC_MAX_FRAMES;   /* 4 + 1 per frame */
	for (uint32_t k = 0; k < fs->nf; k++) {
		const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
		struct ec_quat g = ec_quat_mul(p->H.q, ec_quat_mul(X.q, p->E.q));
		q[4 * k] = g.w, q[4 * k + 1] = g.x, q[4 * k + 2] = g.y, q[4 * k + 3] = g.z;
	}
	uint32_t stride = fs->nf / G_INIT_CANDIDATES + 1, best = 0, best_cnt = 0;
	double c_tol = cos(0.5 * G_INIT_TOL_RAD);
	for (uint32_t c = 0; c < fs->nf; c += stride) {
		uint32_t cnt = 0;
		for (uint32_t k = 0; k < fs->nf; k++)
			cnt += fabs(dot4(&q[4 * k], &q[4 * c])) >= c_tol;
		if (cnt > best_cnt)
			best_cnt = cnt, best = c;
	}
	const double *qr = &q[4 * best];
	struct ec_quat qs = {0, 0, 0, 0};
	for (uint32_t k = 0; k < fs->nf; k++) {
		double d = dot4(&q[4 * k], qr);
		if (fabs(d) < c_tol)
			continue;
		double sg = d >= 0 ? 1.0 : -1.0;
		qs.w += sg * q[4 * k], qs.x += sg * q[4 * k + 1], qs.y += sg * q[4 * k + 2], qs.z += sg * q[4 * k + 3];
	}
	double tm[3];
	for (int axis = 0; axis < 3; axis++) {
		uint32_t m = 0;
		for (uint32_t k = 0; k < fs->nf; k++) {
			if (fabs(dot4(&q[4 * k], qr)) < c_tol)
				continue;
			const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
			struct ec_vec3 g = ec_pose_apply(p->H, ec_pose_apply(X, p->E.t));   /* t of H X E */
			t[m++] = axis == 0 ? g.x : axis == 1 ? g.y : g.z;
		}
		tm[axis] = median_inplace(t, m);
	}
	struct ec_pose G = {pos_w(ec_quat_normalize(qs)), {tm[0], tm[1], tm[2]}};
	return G;
}

/* Noise of the frame residuals at x. robust: per-axis 1.4826 median |e_k| over all
 * frames, no lever term (the first round, before any trimming). Otherwise moments over
 * the inliers: rotation variances per axis; the hand rotation variance b from
 * E[e_t . (l x e_rot)] = -2 b |l|^2; translation variances per axis after removing
 * b (|l|^2 - l_k^2). scratch holds 6 EC_MAX_FRAMES doubles. */
#define NOISE_LEVER_MIN_FRAMES 30   /* fewer inliers: no lever term (too few to fit it) */
static void frame_noise_fit(const struct fset *fs, const struct fpoint *x, int robust, int lever, double *scratch,
			    struct fnoise *nz);

/* frame_noise_fit, and in offset mode the hand's share that varies with the
 * interpolation: the hand stream's own noise (oc->hr, oc->ht) and the mean factor of the
 * inliers, so that a frame's covariance follows its kappa (see frame_chol_k). */
static void frame_noise(const struct fset *fs, const struct fpoint *x, int robust, int lever, double *scratch,
			struct fnoise *nz)
{
	frame_noise_fit(fs, x, robust, lever, scratch, nz);
	if (!fs->oc)
		return;
	double ks = 0;
	uint32_t c = 0;
	for (uint32_t k = 0; k < fs->nf; k++)
		if (robust || fs->inl[k])
			ks += fs->oc->kappa[fs->idx[k]], c++;
	nz->kbar = c ? ks / c : 0;
	nz->hr = fs->oc->hr;
	nz->ht = fs->oc->ht;
}

static void frame_noise_fit(const struct fset *fs, const struct fpoint *x, int robust, int lever, double *scratch,
			    struct fnoise *nz)
{
	memset(nz, 0, sizeof *nz);
	if (robust) {
		for (uint32_t k = 0; k < fs->nf; k++) {
			const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
			double e[6];
			frame_residual(p->H, p->E, x, e, NULL, NULL);
			for (int c = 0; c < 6; c++)
				scratch[c * EC_MAX_FRAMES + k] = fabs(e[c]);
		}
		for (int c = 0; c < 6; c++) {
			double sd = MAD_TO_SIGMA * median_inplace(&scratch[c * EC_MAX_FRAMES], fs->nf);
			sd = fmax(sd, c < 3 ? SIGMA_ROT_FLOOR : SIGMA_T_FLOOR);
			if (c < 3)
				nz->r[c] = sd * sd;
			else
				nz->t[c - 3] = sd * sd;
		}
		return;
	}
	double sr[3] = {0}, st[3] = {0}, zl = 0, ll = 0, m3[3] = {0};
	uint32_t cnt = 0;
	for (uint32_t k = 0; k < fs->nf; k++) {
		if (!fs->inl[k])
			continue;
		const struct ec_pair *p = &fs->s->pair[fs->idx[k]];
		double e[6], l[3];
		frame_residual(p->H, p->E, x, e, l, NULL);
		double l2 = l[0] * l[0] + l[1] * l[1] + l[2] * l[2];
		/* z = e_t . (l x e_rot), expected -2 b |l|^2 */
		double cx = l[1] * e[2] - l[2] * e[1], cy = l[2] * e[0] - l[0] * e[2], cz = l[0] * e[1] - l[1] * e[0];
		zl += (e[3] * cx + e[4] * cy + e[5] * cz) * (-2 * l2);
		ll += 4 * l2 * l2;
		for (int c = 0; c < 3; c++) {
			sr[c] += e[c] * e[c];
			st[c] += e[3 + c] * e[3 + c];
			m3[c] += l2 - l[c] * l[c];
		}
		cnt++;
	}
	if (!cnt)
		cnt = 1;
	for (int c = 0; c < 3; c++)
		nz->r[c] = fmax(sr[c] / cnt, SIGMA_ROT_FLOOR * SIGMA_ROT_FLOOR);
	double b = lever && cnt >= NOISE_LEVER_MIN_FRAMES && ll > 0 ? zl / ll : 0;
	/* the hand's share of the rotation noise is at most 90% of it, and the lever term
	 * may explain at most 90% of any translation axis, so both stay positive definite */
	double rmin = fmin(nz->r[0], fmin(nz->r[1], nz->r[2]));
	b = fmin(fmax(b, 0), 0.9 * rmin);
	for (int c = 0; c < 3; c++)
		if (m3[c] > 0)
			b = fmin(b, 0.9 * st[c] / m3[c]);
	for (int c = 0; c < 3; c++)
		nz->t[c] = fmax((st[c] - b * m3[c]) / cnt, SIGMA_T_FLOOR * SIGMA_T_FLOOR);
	nz->b = b;
}

/* Inliers by whitened residual at x: d2 <= trim2 (trim2 <= 0 keeps all).
 * Returns the count, or -1 on a non-PD covariance. */
static int frame_trim(struct fset *fs, const struct fpoint *x, const struct fnoise *nz, double trim2)
{
	int cnt = 0;
	for (uint32_t k = 0; k < fs->nf; k++) {
		double d2 = frame_d2(fs, k, x, nz);
		if (d2 < 0)
			return -1;
		fs->inl[k] = trim2 <= 0 || d2 <= trim2;
		cnt += fs->inl[k];
	}
	return cnt;
}

/* The robust cost both ends are compared by: sum over all frames of min(d2, trim2)
 * (trim2 <= 0: plain sum). */
static double frame_robust_cost(const struct fset *fs, const struct fpoint *x, const struct fnoise *nz, double trim2)
{
	double F = 0;
	for (uint32_t k = 0; k < fs->nf; k++) {
		double d2 = frame_d2(fs, k, x, nz);
		if (d2 < 0)
			return INFINITY;
		F += trim2 > 0 && d2 > trim2 ? trim2 : d2;
	}
	return F;
}

/* Predicted standard errors of X at x: the X block of the inverse of the Gauss-Newton
 * matrix J~^T J~ (the Cramer-Rao bound when the noise model holds): sqrt of the traces
 * of its rotation (rad^2) and translation (mm^2) parts. 0 when it is singular. */
static void x_std(const struct fset *fs, const struct fpoint *x, const struct fnoise *nz, double *rot_rad,
		  double *trans_mm, double *tau_ns)
{
	double H[169], g[13], cr = 0, ct = 0;
	const int np = fs_np(fs);
	*rot_rad = *trans_mm = *tau_ns = 0;
	if (frame_normal(fs, x, nz, H, g, 0) < 0)
		return;
	for (int c = 0; c < 6 || (np == 13 && c == 6); c++) {
		int col_i = c < 6 ? c : 12;
		double e[13] = {0}, col[13];
		e[col_i] = -1;   /* solve_n solves H x = -g */
		if (!solve_n(H, e, 0, col, np))
			return;
		if (c < 3)
			cr += col[c];
		else if (c < 6)
			ct += col[c];
		else
			*tau_ns = sqrt(fmax(col[12], 0)) * 1e6;
	}
	*rot_rad = sqrt(fmax(cr, 0));
	*trans_mm = sqrt(fmax(ct, 0));
}

#define FRAME_MIN_INLIERS 3
/* LM iterations of the start check (G alone, from init_g: converges in 2-3) */
#define FRAME_CHECK_ITER 5

/* used[i] = 1 for the frames to refine over (by frame index, s->n entries). */
int he_refine_frames(const struct ec_session *s, const uint8_t *used, struct ec_pose X0,
		     const struct handeye_options *o, struct he_offset *oc, struct frefine_out *out)
{
	struct fset fs;
	double scratch[6 * EC_MAX_FRAMES];
	uint8_t prev[EC_MAX_FRAMES];
	fs.s = oc ? oc->s : s;
	fs.oc = oc;
	fs.nf = 0;
	for (uint32_t i = 0; i < fs.s->n; i++)
		if (used[i])
			fs.idx[fs.nf++] = (uint16_t)i;
	if (fs.nf < FRAME_MIN_INLIERS)
		return EC_ENUMERIC;
	if (oc && !oc_set_tau(&fs, oc->tau0_ns))
		return EC_ENOTFOUND;
	struct ec_pose X = X0, G = init_g(&fs, X0, scratch);
	if (!ec_pose_is_finite(G))
		return EC_ENUMERIC;
	struct ec_pose G0 = G;
	double trim2 = o->robust ? o->trim_k * o->trim_k : 0;
	uint32_t rounds = o->robust_rounds ? o->robust_rounds : 1, iters = 0;
	struct fnoise nz;
	memset(fs.inl, 1, sizeof fs.inl);
	/* round 0: robust per-axis scales, trim, fit; then rounds of moment noise model +
	 * trim + fit until the inliers stay the same */
	for (uint32_t round = 0; round <= rounds; round++) {
		if (cancel_requested(o->cancel))
			return EC_ESTATE;
		struct fpoint x = fpoint_make(X, G);
		frame_noise(&fs, &x, round == 0, o->lever_arm, scratch, &nz);
		memcpy(prev, fs.inl, fs.nf);
		int cnt = frame_trim(&fs, &x, &nz, trim2);
		if (cnt < FRAME_MIN_INLIERS)
			return EC_ENUMERIC;
		if (round > 1 && !memcmp(prev, fs.inl, fs.nf))
			break;
		iters += frame_lm(&fs, &X, &G, &nz, o->max_iter, 0);
		if (!ec_pose_is_finite(X) || !ec_pose_is_finite(G))
			return EC_ENUMERIC;
	}
	/* never worse than the start: the start's X with its best G, under the same noise
	 * model and the same robust cost */
	struct fpoint xe = fpoint_make(X, G);
	double c_end = frame_robust_cost(&fs, &xe, &nz, trim2);
	double tau_end = oc ? oc->tau_ns : 0;
	if (oc && !oc_set_tau(&fs, oc->tau0_ns))   /* the start's offset: worked at the start */
		return EC_ENUMERIC;
	struct fset fs0 = fs;
	struct fpoint x0 = fpoint_make(X0, G0);
	frame_trim(&fs0, &x0, &nz, trim2);
	iters += frame_lm(&fs0, &X0, &G0, &nz, FRAME_CHECK_ITER, FIX_X | FIX_TAU);
	x0 = fpoint_make(X0, G0);
	double c_start = frame_robust_cost(&fs, &x0, &nz, trim2);
	out->kept_start = 0;
	if (!(c_end <= c_start)) {
		X = X0;
		G = G0;
		out->kept_start = 1;
		frame_trim(&fs, &x0, &nz, trim2);
	} else if (oc && !oc_set_tau(&fs, tau_end)) {
		return EC_ENUMERIC;
	}
	struct fpoint xf = fpoint_make(X, G);
	x_std(&fs, &xf, &nz, &out->rot_std_rad, &out->trans_std_mm, &out->tau_sd_ns);
	out->tau_ns = oc ? oc->tau_ns : 0;
	out->X = X;
	out->G = G;
	out->nz = nz;
	out->frames = fs.nf;
	uint32_t ni = 0;
	for (uint32_t k = 0; k < fs.nf; k++)
		ni += fs.inl[k];
	out->inlier_frames = ni;
	out->iterations = iters;
	out->cost_start = c_start;
	out->cost_end = c_end;
	memset(out->inlier, 0, sizeof out->inlier);
	for (uint32_t k = 0; k < fs.nf; k++)
		out->inlier[fs.idx[k]] = fs.inl[k];
	return EC_OK;
}
