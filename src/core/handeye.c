/*
 * handeye.c — the CGA motor hand-eye solver (Rivera-Rovelo, Herold-Garcia,
 * Bayro-Corrochano; algebraically Daniilidis' dual-quaternion method) and a robust,
 * noise-weighted Levenberg-Marquardt refinement of X. See handeye.h for the equations.
 *
 * The refinement over frames (default) estimates X and G together, each frame once,
 * with camera-frame residuals whitened by a noise model fitted to the data (per-axis
 * eye noise, hand rotation through the lever arm); see handeye.h for what is minimized.
 *
 * Invariants: no allocation, no global state. The 6x8 blocks are folded row by row
 * into an 8x8 upper triangle with Givens rotations, so R^T R equals the normal matrix
 * C^T C of the stacked system without ever squaring its condition number, and the
 * singular values / right singular vectors of R are those of C. Motion poses are
 * recomputed from the session on each pass over the motions (cheaper than storing
 * them for 523,776 motions).
 */
#include "endocal/handeye.h"
#include "endocal/ec.h"

#include <math.h>
#include <string.h>

#include "handeye_internal.h"
#include "robust_internal.h"

/* automatic length scale: this over the RMS translation of the motions */
#define AUTO_SCALE 0.1

/* ---- the linear method ----------------------------------------------------------- */

static void put_cross(double *row0, int stride, int col, struct ec_vec3 v)
{
	/* writes [v]x into the 3x3 block whose top-left is row0[col] (rows stride apart) */
	double *r0 = row0, *r1 = row0 + stride, *r2 = row0 + 2 * stride;
	r0[col] = 0;
	r0[col + 1] = -v.z;
	r0[col + 2] = v.y;
	r1[col] = v.z;
	r1[col + 1] = 0;
	r1[col + 2] = -v.x;
	r2[col] = -v.y;
	r2[col + 1] = v.x;
	r2[col + 2] = 0;
}

void handeye_block(struct cga_motor A, struct cga_motor B, struct ec_mat68 *D)
{
	struct cga_line la = cga_motor_line(cga_motor_canonical(A));
	struct cga_line lb = cga_motor_line(cga_motor_canonical(B));
	struct ec_vec3 dm = ec_v3_sub(la.a, lb.a), sm = ec_v3_add(la.a, lb.a);
	struct ec_vec3 dd = ec_v3_sub(la.m, lb.m), sd = ec_v3_add(la.m, lb.m);
	double *m = D->m;
	memset(m, 0, sizeof D->m);
	/* rows 0-2: a R - R b = 0 (vector part) */
	m[0] = dm.x, m[8] = dm.y, m[16] = dm.z;
	put_cross(m, 8, 1, sm);
	/* rows 3-5: (a' R - R b') + (a R' - R' b) = 0 */
	m[24] = dd.x, m[32] = dd.y, m[40] = dd.z;
	put_cross(m + 24, 8, 1, sd);
	m[28] = dm.x, m[36] = dm.y, m[44] = dm.z;
	put_cross(m + 24, 8, 5, sm);
}

void handeye_accum_init(struct handeye_accum *acc, double length_scale)
{
	memset(acc, 0, sizeof *acc);
	acc->length_scale = length_scale;
}

/* Folds one row into the triangle: Givens rotations zero x[k] against r[k][k]. */
static void givens_row(double *r, double *x)
{
	for (int k = 0; k < 8; k++) {
		double xk = x[k];
		if (xk == 0)
			continue;
		double rk = r[9 * k];
		double h = sqrt(rk * rk + xk * xk);
		double c = rk / h, s = xk / h;
		r[9 * k] = h;
		x[k] = 0;
		for (int j = k + 1; j < 8; j++) {
			double a = r[8 * k + j], b = x[j];
			r[8 * k + j] = c * a + s * b;
			x[j] = c * b - s * a;
		}
	}
}

static int unit_quat_motor(struct cga_motor M)
{
	double n2 = M.s * M.s + M.e23 * M.e23 + M.e31 * M.e31 + M.e12 * M.e12;
	return fabs(n2 - 1.0) <= 2e-6;
}

int handeye_accum_add(struct handeye_accum *acc, struct cga_motor A, struct cga_motor B)
{
	if (!acc)
		return EC_EARG;
	if (!cga_motor_is_finite(A) || !cga_motor_is_finite(B) || !unit_quat_motor(A) ||
	    !unit_quat_motor(B) || !(acc->length_scale > 0) || !isfinite(acc->length_scale))
		return EC_ENUMERIC;
	/* scaling lengths scales the dual parts (q' = 1/2 t q) */
	double k = acc->length_scale;
	A.ei1 *= k, A.ei2 *= k, A.ei3 *= k, A.ei123 *= k;
	B.ei1 *= k, B.ei2 *= k, B.ei3 *= k, B.ei123 *= k;
	struct ec_mat68 D;
	handeye_block(A, B, &D);
	for (int i = 0; i < 48; i++)
		if (!isfinite(D.m[i]))
			return EC_ENUMERIC;
	for (int row = 0; row < 6; row++)
		givens_row(acc->r.m, &D.m[8 * row]);
	acc->motions++;
	/* axis of A for the spread test (sign-free, so a a^T of the unit axis) */
	struct cga_line la = cga_motor_line(cga_motor_canonical(A));
	double sn = ec_v3_norm(la.a);
	if (sn >= sin(0.5 * HANDEYE_MIN_ANGLE_RAD)) {
		struct ec_vec3 n = ec_v3_scale(la.a, 1.0 / sn);
		acc->scatter[0] += n.x * n.x;
		acc->scatter[1] += n.x * n.y;
		acc->scatter[2] += n.x * n.z;
		acc->scatter[3] += n.y * n.y;
		acc->scatter[4] += n.y * n.z;
		acc->scatter[5] += n.z * n.z;
		acc->rotational++;
	}
	return EC_OK;
}

/* Eigenvalues l1 >= l2 >= l3 of a symmetric 3x3 (xx, xy, xz, yy, yz, zz), by the
 * trigonometric closed form (Smith 1961). */
static void sym3_eigenvalues(const double S[6], double l[3])
{
	double a = S[0], b = S[3], c = S[5], d = S[1], e = S[4], f = S[2];
	double p1 = d * d + e * e + f * f;
	double q = (a + b + c) / 3.0;
	double p2 = (a - q) * (a - q) + (b - q) * (b - q) + (c - q) * (c - q) + 2.0 * p1;
	double p = sqrt(p2 / 6.0);
	if (!(p > 0)) {
		l[0] = l[1] = l[2] = q;
		return;
	}
	double B00 = (a - q) / p, B11 = (b - q) / p, B22 = (c - q) / p;
	double B01 = d / p, B12 = e / p, B02 = f / p;
	double detB = B00 * (B11 * B22 - B12 * B12) - B01 * (B01 * B22 - B12 * B02) +
		      B02 * (B01 * B12 - B11 * B02);
	double r = fmin(1.0, fmax(-1.0, 0.5 * detB));
	double phi = acos(r) / 3.0;
	l[0] = q + 2.0 * p * cos(phi);
	l[2] = q + 2.0 * p * cos(phi + 2.0 * M_PI / 3.0);
	l[1] = 3.0 * q - l[0] - l[2];
}

int handeye_accum_solve(const struct handeye_accum *acc, double min_axis_spread_rad,
			struct handeye_linear *out)
{
	if (!acc || !out || !isfinite(min_axis_spread_rad) || min_axis_spread_rad < 0)
		return EC_EARG;
	if (acc->rotational < 2 || !(acc->length_scale > 0))
		return EC_ENUMERIC;
	double l[3];
	sym3_eigenvalues(acc->scatter, l);
	if (!(l[0] > 0) || !isfinite(l[1]))
		return EC_ENUMERIC;
	double spread = atan(sqrt(fmax(l[1], 0.0) / l[0]));
	if (!(spread >= min_axis_spread_rad) || spread == 0)
		return EC_ENUMERIC;

	double sv[8];
	struct ec_mat8 V;
	if (linalg_svd8(&acc->r, sv, &V) != EC_OK)
		return EC_ENUMERIC;
	if (!(sv[0] > 0) || !(sv[5] > 1e-12 * sv[0]))
		return EC_ENUMERIC;
	double v7[8], v8[8];
	for (int r = 0; r < 8; r++) {
		v7[r] = V.m[8 * r + 6];
		v8[r] = V.m[8 * r + 7];
	}
	const double *u1 = v7, *w1 = v7 + 4, *u2 = v8, *w2 = v8 + 4;
	/* R~ R' + R'~ R = 0 on alpha v7 + beta v8: the quadratic form
	 * [alpha beta] [[q11 q12] [q12 q22]] [alpha beta]^T = 0 */
	double q11 = dot4(u1, w1), q22 = dot4(u2, w2), q12 = 0.5 * (dot4(u1, w2) + dot4(u2, w1));
	double tr = 0.5 * (q11 + q22), df = 0.5 * (q11 - q22);
	double rad = sqrt(df * df + q12 * q12);
	double e1 = tr + rad, e2 = tr - rad;
	/* real roots iff the form is indefinite (or singular): e1 >= 0 >= e2 */
	if (!(e1 >= 0 && e2 <= 0) || !(rad > 0))
		return EC_ENUMERIC;
	/* unit eigenvectors: g1 for e1, g2 = perp(g1) for e2 */
	double g1x, g1y;
	if (df >= 0) {
		g1x = df + rad;
		g1y = q12;
	} else {
		g1x = q12;
		g1y = rad - df;
	}
	double gn = sqrt(g1x * g1x + g1y * g1y);
	g1x /= gn;
	g1y /= gn;
	double g2x = -g1y, g2y = g1x;
	double s1 = sqrt(-e2), s2 = sqrt(e1);
	double cand[2][2] = {{s1 * g1x + s2 * g2x, s1 * g1y + s2 * g2y},
			     {s1 * g1x - s2 * g2x, s1 * g1y - s2 * g2y}};
	double P[2];
	for (int c = 0; c < 2; c++) {
		double a = cand[c][0], b = cand[c][1];
		P[c] = a * a * dot4(u1, u1) + 2 * a * b * dot4(u1, u2) + b * b * dot4(u2, u2);
	}
	/* paper step 5: the root mu = a / b maximizing mu^2 u1.u1 + 2 mu u1.u2 + u2.u2,
	 * i.e. P / b^2, compared without dividing (b may be 0) */
	int pick = P[0] * cand[1][1] * cand[1][1] >= P[1] * cand[0][1] * cand[0][1] ? 0 : 1;
	if (!(P[pick] > 0))
		return EC_ENUMERIC;
	double alpha = cand[pick][0] / sqrt(P[pick]), beta = cand[pick][1] / sqrt(P[pick]);
	struct cga_dq8 x;
	for (int r = 0; r < 8; r++)
		x.v[r] = alpha * v7[r] + beta * v8[r];
	/* back to mm: the dual part carries the length scale */
	for (int r = 4; r < 8; r++)
		x.v[r] /= acc->length_scale;
	struct cga_motor M;
	if (cga_motor_normalize(cga_motor_from_dq8(x), &M) != EC_OK)
		return EC_ENUMERIC;
	M = cga_motor_canonical(M);
	struct ec_pose X = cga_motor_to_pose(M);
	if (!ec_pose_is_finite(X))
		return EC_ENUMERIC;
	struct handeye_linear r;
	r.M_X = M;
	r.X = X;
	memcpy(r.sv, sv, sizeof r.sv);
	r.cond = sv[0] / sv[5];
	r.axis_spread_rad = spread;
	r.alpha = alpha;
	r.beta = beta;
	r.mu = beta != 0 ? alpha / beta : 0.0;
	*out = r;
	return EC_OK;
}

/* ---- residuals of a motion, options, the whole solve ---------------------------- */

/* Residuals and (when J != NULL) their 6x6 Jacobian, rows e_rot then e_t, columns
 * delta (left rotation increment of R_X) then dt. */
void he_residual_jac(struct ec_pose A, struct ec_pose B, struct ec_pose X, double e[6],
		     double J[36])
{
	struct ec_quat qa = pos_w(A.q), qb = pos_w(B.q);
	struct ec_vec3 a = {qa.x, qa.y, qa.z};
	struct ec_vec3 p = ec_quat_rotate(X.q, ec_v3(qb.x, qb.y, qb.z));   /* vec of qX qB qX* */
	/* c = qA* (wB, p) */
	double cw = qa.w * qb.w + ec_v3_dot(a, p);
	struct ec_vec3 cv = ec_v3_sub(ec_v3_sub(ec_v3_scale(p, qa.w), ec_v3_scale(a, qb.w)), ec_v3_cross(a, p));
	double sg = cw >= 0 ? 2.0 : -2.0;
	e[0] = sg * cv.x, e[1] = sg * cv.y, e[2] = sg * cv.z;
	struct ec_vec3 c = ec_quat_rotate(X.q, B.t);            /* R_X t_B */
	struct ec_vec3 ra = ec_quat_rotate(A.q, X.t);           /* R_A t_X */
	e[3] = ra.x - X.t.x + A.t.x - c.x;
	e[4] = ra.y - X.t.y + A.t.y - c.y;
	e[5] = ra.z - X.t.z + A.t.z - c.z;
	if (!J)
		return;
	/* d e_rot / d delta = sg (wA I - [a]x)(-[p]x) */
	double M1[9] = {qa.w, a.z, -a.y, -a.z, qa.w, a.x, a.y, -a.x, qa.w};   /* wA I - [a]x */
	double Pm[9] = {0, p.z, -p.y, -p.z, 0, p.x, p.y, -p.x, 0};            /* -[p]x */
	double RA[9];
	ec_quat_to_mat3(A.q, RA);
	memset(J, 0, 36 * sizeof(double));
	for (int r = 0; r < 3; r++)
		for (int k = 0; k < 3; k++) {
			double s = 0;
			for (int j = 0; j < 3; j++)
				s += M1[3 * r + j] * Pm[3 * j + k];
			J[6 * r + k] = sg * s;
		}
	/* d e_t / d delta = [c]x ; d e_t / d dt = R_A - I */
	double Cx[9] = {0, -c.z, c.y, c.z, 0, -c.x, -c.y, c.x, 0};
	for (int r = 0; r < 3; r++)
		for (int k = 0; k < 3; k++) {
			J[6 * (3 + r) + k] = Cx[3 * r + k];
			J[6 * (3 + r) + 3 + k] = RA[3 * r + k] - (r == k);
		}
}

void handeye_residual(struct ec_pose A, struct ec_pose B, struct ec_pose X, double e_rot[3],
		      double e_t[3])
{
	double e[6];
	he_residual_jac(A, B, X, e, NULL);
	for (int k = 0; k < 3; k++) {
		e_rot[k] = e[k];
		e_t[k] = e[3 + k];
	}
}

void handeye_options_default(struct handeye_options *o)
{
	o->length_scale = 0;
	o->min_axis_spread_rad = 0.01;
	o->refine = 1;
	o->robust = 1;
	o->max_iter = 50;
	o->robust_rounds = 3;
	o->trim_k = 4.5;
	o->rot_sigma_rad = 0;
	o->trans_sigma_mm = 0;
	o->refine_max_motions = 8192;
	o->refine_frames = 1;
	o->lever_arm = 1;
	o->cancel = NULL;
}

static int options_ok(const struct handeye_options *o)
{
	return isfinite(o->length_scale) && o->length_scale >= 0 && isfinite(o->min_axis_spread_rad) &&
	       o->min_axis_spread_rad >= 0 && isfinite(o->trim_k) && o->trim_k > 0 &&
	       isfinite(o->rot_sigma_rad) && o->rot_sigma_rad >= 0 && isfinite(o->trans_sigma_mm) &&
	       o->trans_sigma_mm >= 0 && (o->refine == 0 || o->refine == 1) &&
	       (o->robust == 0 || o->robust == 1) && (o->refine_frames == 0 || o->refine_frames == 1) &&
	       (o->lever_arm == 0 || o->lever_arm == 1);
}

int handeye_solve(const struct ec_session *s, const struct ec_motion *m, uint32_t n,
		  const struct handeye_options *opt, struct handeye_result *out)
{
	return handeye_solve_frames(s, m, n, NULL, 0, opt, out);
}

int handeye_solve_frames(const struct ec_session *s, const struct ec_motion *m, uint32_t n, const uint32_t *frames,
			 uint32_t n_frames, const struct handeye_options *opt, struct handeye_result *out)
{
	struct handeye_options def;
	if (!opt) {
		handeye_options_default(&def);
		opt = &def;
	}
	if (!s || !m || !out || s->n > EC_MAX_FRAMES || !options_ok(opt))
		return EC_EARG;
	if (n > EC_MOTION_BUF)
		return EC_ECAPACITY;
	if (cancel_requested(opt->cancel))
		return EC_ESTATE;
	if (frames) {
		for (uint32_t k = 0; k < n_frames; k++)
			if (frames[k] >= s->n)
				return EC_EARG;
		for (uint32_t k = 0; k < n_frames; k++)
			if (!ec_pose_is_finite(s->pair[frames[k]].H) || !ec_pose_is_finite(s->pair[frames[k]].E))
				return EC_ENUMERIC;
	}
	/* pass 1: validity and the automatic length scale. Measured on synthetic sessions
	 * (270 frames, 500 motions): 1/RMS gave 0.03-0.10 deg, 0.1/RMS (about 1/1000 for
	 * typical hand-held motions, the DESIGN.md observation) 0.01-0.06 deg with the same
	 * translation error, 0.01/RMS no further change, and mm (scale 1) 0.06-0.20 deg. */
	double t2 = 0;
	for (uint32_t k = 0; k < n; k++) {
		if (CANCEL_AT(k, opt->cancel))
			return EC_ESTATE;
		struct ec_pose A, B;
		if (ec_motion_poses(s, &m[k], &A, &B) != EC_OK)
			return EC_EARG;
		if (!ec_pose_is_finite(A) || !ec_pose_is_finite(B))
			return EC_ENUMERIC;
		t2 += ec_v3_dot(A.t, A.t) + ec_v3_dot(B.t, B.t);
	}
	double scale = opt->length_scale;
	if (scale == 0)
		scale = t2 > 0 && isfinite(t2) ? AUTO_SCALE / sqrt(t2 / (2.0 * n)) : 1.0;
	/* pass 2: accumulate */
	struct handeye_accum acc;
	handeye_accum_init(&acc, scale);
	for (uint32_t k = 0; k < n; k++) {
		if (CANCEL_AT(k, opt->cancel))
			return EC_ESTATE;
		struct ec_pose A, B;
		ec_motion_poses(s, &m[k], &A, &B);
		int rc = handeye_accum_add(&acc, cga_motor_from_pose(A), cga_motor_from_pose(B));
		if (rc != EC_OK)
			return rc;
	}
	struct handeye_linear lin;
	int rc = handeye_accum_solve(&acc, opt->min_axis_spread_rad, &lin);
	if (rc != EC_OK)
		return rc;

	struct handeye_result r;
	memset(&r, 0, sizeof r);
	r.linear = lin;
	r.length_scale = scale;
	r.motions = n;
	rc = he_rms(s, m, n, 1, lin.X, NULL, opt->cancel, &r.rot_rms_linear_rad, &r.trans_rms_linear_mm);
	if (rc != EC_OK)
		return rc;
	r.X = lin.X;
	r.inliers = n;
	r.refine_motions = 0;
	r.rot_rms_rad = r.rot_rms_linear_rad;
	r.trans_rms_mm = r.trans_rms_linear_mm;
	if (opt->refine && opt->refine_frames) {
		struct frefine_out fo;
		uint8_t used[EC_MAX_FRAMES];
		memset(used, 0, sizeof used);
		if (frames)
			for (uint32_t k = 0; k < n_frames; k++)
				used[frames[k]] = 1;
		else
			for (uint32_t k = 0; k < n; k++)
				used[m[k].i] = used[m[k].j] = 1;
		rc = he_refine_frames(s, used, lin.X, opt, NULL, &fo);
		if (rc != EC_OK)
			return rc;
		r.X = fo.X;
		r.G = fo.G;
		r.have_G = 1;
		r.refined = 1;
		r.refine_kept_start = fo.kept_start;
		r.refine_nframes = fo.frames;
		r.inlier_frames = fo.inlier_frames;
		r.iterations = fo.iterations;
		r.refine_cost_start = fo.cost_start;
		r.refine_cost_end = fo.cost_end;
		double vr = 0, vt = 0;
		for (int c = 0; c < 3; c++) {
			r.eye_rot_sigma_rad[c] = sqrt(fo.nz.r[c]);
			r.eye_trans_sigma_mm[c] = sqrt(fo.nz.t[c]);
			vr += fo.nz.r[c] / 3;
			vt += fo.nz.t[c] / 3;
		}
		r.hand_rot_sigma_rad = sqrt(fo.nz.b);
		r.rot_std_rad = fo.rot_std_rad;
		r.trans_std_mm = fo.trans_std_mm;
		r.rot_sigma_rad = sqrt(vr);
		r.trans_sigma_mm = sqrt(vt);
		/* motion statistics over the motions whose two frames are inliers */
		double sr = 0, st = 0;
		uint32_t c = 0;
		for (uint32_t k = 0; k < n; k++) {
			if (CANCEL_AT(k, opt->cancel))
				return EC_ESTATE;
			if (!fo.inlier[m[k].i] || !fo.inlier[m[k].j])
				continue;
			struct ec_pose A, B;
			ec_motion_poses(s, &m[k], &A, &B);
			double e[6];
			he_residual_jac(A, B, r.X, e, NULL);
			sr += e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
			st += e[3] * e[3] + e[4] * e[4] + e[5] * e[5];
			c++;
		}
		r.refine_motions = n;
		r.inliers = c;
		r.rot_rms_rad = c ? sqrt(sr / c) : 0;
		r.trans_rms_mm = c ? sqrt(st / c) : 0;
	} else if (opt->refine) {
		struct refine_out ro;
		rc = he_refine_motions(s, m, n, lin.X, opt, &ro);
		if (rc != EC_OK)
			return rc;
		r.X = ro.X;
		r.refined = 1;
		r.inliers = ro.inliers;
		r.refine_motions = ro.used;
		r.iterations = ro.iterations;
		r.rot_sigma_rad = ro.sc.rot;
		r.trans_sigma_mm = ro.sc.t;
		r.rot_rms_rad = ro.rot_rms;
		r.trans_rms_mm = ro.t_rms;
	}
	r.M_X = cga_motor_canonical(cga_motor_from_pose(r.X));
	ec_pose_to_mat4(r.X, r.X_mat4);
	*out = r;
	return EC_OK;
}
