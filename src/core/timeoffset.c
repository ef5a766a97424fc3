/*
 * timeoffset.c — the tracker-to-camera time offset: interpolation of the hand stream
 * with its derivative, the coarse estimate from the angular speeds, pairing at an
 * offset, and the joint refinement with X and G (timeoffset.h; the refinement itself is
 * the frame refinement of handeye_frames.c in its offset mode).
 */
#include "endocal/timeoffset.h"
#include "endocal/ec.h"

#include <assert.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "handeye_internal.h"
#include "robust_internal.h"

#define DEFAULT_MAX_GAP_NS 50000000LL

const char *timeoffset_reason_str(enum timeoffset_reason r)
{
	switch (r) {
	case TIMEOFFSET_OK: return "ok";
	case TIMEOFFSET_TOO_FEW: return "too few eye intervals overlap the hand stream";
	case TIMEOFFSET_TOO_SMOOTH:
		return "the motion is too smooth to tell the offset (the angular speed hardly varies: turn the scope "
		       "faster and slower)";
	case TIMEOFFSET_AT_EDGE: return "the best offset lies on the edge of the searched range";
	}
	return "unknown";
}

int timeoffset_interpolate(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
			   struct ec_pose *P, double vel[6], uint32_t *seg)
{
	if ((!hand && n) || !P)
		return EC_EARG;
	if (n == 0 || t_ns > hand[n - 1].t_ns)
		return EC_EAGAIN;
	if (t_ns < hand[0].t_ns)
		return EC_ENOTFOUND;
	uint32_t lo = 0, hi = n - 1;   /* largest i with t_i <= t */
	while (lo < hi) {
		uint32_t mid = lo + (hi - lo + 1) / 2;
		if (hand[mid].t_ns <= t_ns)
			lo = mid;
		else
			hi = mid - 1;
	}
	const struct sync_sample *a = &hand[lo];
	if (!a->valid)
		return EC_ENOTFOUND;
	if (a->t_ns == t_ns && lo + 1 == n) {
		*P = a->H;
		if (vel)
			memset(vel, 0, 6 * sizeof(double));
		if (seg)
			*seg = lo;
		return EC_OK;
	}
	const struct sync_sample *b = &hand[lo + 1];
	int64_t dt = b->t_ns - a->t_ns;
	if (!b->valid || dt > max_gap_ns) {
		if (a->t_ns != t_ns)
			return EC_ENOTFOUND;
		*P = a->H;   /* an exact hit needs no neighbour */
		if (vel)
			memset(vel, 0, 6 * sizeof(double));
		if (seg)
			*seg = lo;
		return EC_OK;
	}
	double s = (double)(t_ns - a->t_ns) / (double)dt;
	struct ec_pose r;
	r.q = ec_quat_slerp(a->H.q, b->H.q, s);
	r.t = ec_v3_add(ec_v3_scale(a->H.t, 1 - s), ec_v3_scale(b->H.t, s));
	*P = r;
	if (vel) {
		double inv = 1e9 / (double)dt;
		struct ec_quat d = ec_quat_mul(b->H.q, ec_quat_conj(a->H.q));   /* q_b q_a*: tracker frame */
		if (d.w < 0)
			d.w = -d.w, d.x = -d.x, d.y = -d.y, d.z = -d.z;
		struct ec_vec3 w = ec_quat_to_rotvec(d);
		vel[0] = w.x * inv, vel[1] = w.y * inv, vel[2] = w.z * inv;
		vel[3] = (b->H.t.x - a->H.t.x) * inv, vel[4] = (b->H.t.y - a->H.t.y) * inv;
		vel[5] = (b->H.t.z - a->H.t.z) * inv;
	}
	if (seg)
		*seg = lo;
	return EC_OK;
}

/* ---- the smoothed hand stream of the joint refinement ---------------------------- */

/* Hand sample j smoothed by a local least-squares polynomial over the samples j - m ..
 * j + m (m <= TIMEOFFSET_SMOOTH_HALF, as many as are valid and no more than max_gap_ns
 * apart on both sides; degree 2 from m = 2, 1 at m = 1, the sample itself at m = 0),
 * evaluated at t_j with its derivative: the rotation in the tangent space at sample j
 * (left increments, tracker frame), the translation per axis. The value is a linear
 * combination of the samples with weights a[0 .. nk-1] on samples k0 .. k0 + nk - 1
 * (their sum is 1), the derivative one with weights d[] (per ns; none at m = 0). */
struct smooth_sample {
	struct ec_pose P;
	struct ec_vec3 w, v;   /* angular velocity (rad/ns, tracker frame) and velocity (mm/ns) */
	int has_d;
	uint32_t k0, nk;
	double a[2 * TIMEOFFSET_SMOOTH_HALF + 1], d[2 * TIMEOFFSET_SMOOTH_HALF + 1];
};

static int step_ok(const struct sync_sample *h, uint32_t k, int64_t max_gap_ns)
{
	return h[k].valid && h[k + 1].valid && h[k + 1].t_ns - h[k].t_ns <= max_gap_ns;
}

static void smooth_sample(const struct sync_sample *h, uint32_t n, int64_t max_gap_ns, uint32_t j,
			  struct smooth_sample *out)
{
	uint32_t m = 0;
	while (m < TIMEOFFSET_SMOOTH_HALF && j >= m + 1 && j + m + 1 < n && step_ok(h, j - m - 1, max_gap_ns) &&
	       step_ok(h, j + m, max_gap_ns))
		m++;
	out->k0 = j - m;
	out->nk = 2 * m + 1;
	out->has_d = m > 0;
	if (m == 0) {
		out->P = h[j].H;
		out->w = out->v = ec_v3(0, 0, 0);
		out->a[0] = 1;
		out->d[0] = 0;
		return;
	}
	/* weights of the fit's value and derivative at s = 0: a_k = phi_k . c0, d_k = phi_k
	 * . c1 with (sum phi phi^T) c_i = e_i, phi = (1, s, s^2), s in units of the window's
	 * mean spacing (the derivative then scaled to per ns) */
	int deg = m >= 2 ? 2 : 1;
	double scale = (double)(2 * m) / (double)(h[j + m].t_ns - h[j - m].t_ns);
	double M[9] = {0}, sk[2 * TIMEOFFSET_SMOOTH_HALF + 1];
	for (uint32_t i = 0; i < out->nk; i++) {
		double s = (double)(h[j - m + i].t_ns - h[j].t_ns) * scale, phi[3] = {1, s, s * s};
		sk[i] = s;
		for (int r = 0; r <= deg; r++)
			for (int c = 0; c <= deg; c++)
				M[3 * r + c] += phi[r] * phi[c];
	}
	double c0[3], c1[3];
	if (deg == 1) {
		double det = M[0] * M[4] - M[1] * M[3];
		c0[0] = M[4] / det, c0[1] = -M[3] / det, c0[2] = 0;
		c1[0] = -M[1] / det, c1[1] = M[0] / det, c1[2] = 0;
	} else {
		/* columns 0 and 1 of the inverse: cofactors over the determinant */
		double k00 = M[4] * M[8] - M[5] * M[7], k01 = M[5] * M[6] - M[3] * M[8], k02 = M[3] * M[7] - M[4] * M[6];
		double det = M[0] * k00 + M[1] * k01 + M[2] * k02;
		double k10 = M[2] * M[7] - M[1] * M[8], k11 = M[0] * M[8] - M[2] * M[6], k12 = M[1] * M[6] - M[0] * M[7];
		c0[0] = k00 / det, c0[1] = k01 / det, c0[2] = k02 / det;
		c1[0] = k10 / det, c1[1] = k11 / det, c1[2] = k12 / det;
	}
	struct ec_quat qjc = ec_quat_conj(h[j].H.q);
	struct ec_vec3 r = {0, 0, 0}, t = {0, 0, 0}, w = {0, 0, 0}, v = {0, 0, 0};
	for (uint32_t i = 0; i < out->nk; i++) {
		const struct sync_sample *k = &h[j - m + i];
		double s = sk[i];
		out->a[i] = c0[0] + c0[1] * s + c0[2] * s * s;
		out->d[i] = (c1[0] + c1[1] * s + c1[2] * s * s) * scale;
		struct ec_vec3 rk = ec_quat_to_rotvec(pos_w(ec_quat_mul(k->H.q, qjc)));
		r = ec_v3_add(r, ec_v3_scale(rk, out->a[i]));
		t = ec_v3_add(t, ec_v3_scale(k->H.t, out->a[i]));
		w = ec_v3_add(w, ec_v3_scale(rk, out->d[i]));
		v = ec_v3_add(v, ec_v3_scale(k->H.t, out->d[i]));
	}
	out->P.q = ec_quat_normalize(ec_quat_mul(ec_quat_from_rotvec(r), h[j].H.q));
	out->P.t = t;
	out->w = w;
	out->v = v;
}

/* sum of x_k y_k over the samples both weight vectors cover */
static double wdot(const struct smooth_sample *sa, const double *x, const struct smooth_sample *sb, const double *y)
{
	double d = 0;
	for (uint32_t i = 0; i < sa->nk; i++) {
		uint32_t k = sa->k0 + i;
		if (k >= sb->k0 && k < sb->k0 + sb->nk)
			d += x[i] * y[k - sb->k0];
	}
	return d;
}

int timeoffset_smooth_segment(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
			      struct timeoffset_smooth_seg *seg)
{
	struct ec_pose raw;
	uint32_t a;
	int rc = timeoffset_interpolate(hand, n, max_gap_ns, t_ns, &raw, NULL, &a);
	if (rc != EC_OK)
		return rc;
	struct smooth_sample sa, sb;
	smooth_sample(hand, n, max_gap_ns, a, &sa);
	seg->a = a;
	seg->ta = hand[a].t_ns;
	seg->has_b = a + 1 < n && step_ok(hand, a, max_gap_ns);
	if (seg->has_b)
		smooth_sample(hand, n, max_gap_ns, a + 1, &sb);
	else   /* an exact hit of a sample with no segment after it */
		sb = sa;
	seg->tb = seg->has_b ? hand[a + 1].t_ns : seg->ta;
	seg->Pa = sa.P, seg->Pb = sb.P;
	seg->wa = sa.w, seg->wb = sb.w, seg->va = sa.v, seg->vb = sb.v;
	seg->hermite = seg->has_b && sa.has_d && sb.has_d;
	const struct smooth_sample *ss[4] = {&sa, &sa, &sb, &sb};
	const double *vv[4] = {sa.a, sa.d, sb.a, sb.d};
	for (int r = 0; r < 4; r++)
		for (int c = r; c < 4; c++)
			seg->G[r][c] = seg->G[c][r] = wdot(ss[r], vv[r], ss[c], vv[c]);
	return EC_OK;
}

int timeoffset_smooth_covers(const struct timeoffset_smooth_seg *seg, int64_t t_ns)
{
	return seg->a != UINT32_MAX && (seg->has_b ? t_ns >= seg->ta && t_ns < seg->tb : t_ns == seg->ta);
}

/* c^T G d for the coefficient vectors of the four weight vectors */
static double quad4(const double G[4][4], const double c[4], const double d[4])
{
	double q = 0;
	for (int r = 0; r < 4; r++)
		for (int k = 0; k < 4; k++)
			q += c[r] * G[r][k] * d[k];
	return q;
}

void timeoffset_smooth_eval(const struct timeoffset_smooth_seg *seg, int64_t t_ns, struct ec_pose *P, double vel[6],
			    double *kappa, double *dkappa_dt)
{
	if (!seg->has_b) {
		*P = seg->Pa;
		memset(vel, 0, 6 * sizeof(double));
		*kappa = seg->G[0][0];
		*dkappa_dt = 0;
		return;
	}
	double dt = (double)(seg->tb - seg->ta);
	double u = (double)(t_ns - seg->ta) / dt;
	struct ec_vec3 rb = ec_quat_to_rotvec(pos_w(ec_quat_mul(seg->Pb.q, ec_quat_conj(seg->Pa.q))));
	double c[4], cd[4];   /* coefficients of (value a, derivative a, value b, derivative b), and d/du */
	struct ec_vec3 r, rd, p, pd;
	if (!seg->hermite) {
		/* a sample without neighbours: the chord (slerp and straight line) */
		c[0] = 1 - u, c[1] = 0, c[2] = u, c[3] = 0;
		cd[0] = -1, cd[1] = 0, cd[2] = 1, cd[3] = 0;
		r = ec_v3_scale(rb, u);
		rd = rb;
		p = ec_v3_add(ec_v3_scale(seg->Pa.t, 1 - u), ec_v3_scale(seg->Pb.t, u));
		pd = ec_v3_sub(seg->Pb.t, seg->Pa.t);
	} else {
		/* cubic Hermite through the smoothed samples and their derivatives: C1 across
		 * samples, so the cost has no kink where camera stamps cross tracker samples */
		double u2 = u * u, u3 = u2 * u;
		c[0] = 2 * u3 - 3 * u2 + 1, c[1] = (u3 - 2 * u2 + u) * dt, c[2] = -2 * u3 + 3 * u2, c[3] = (u3 - u2) * dt;
		cd[0] = 6 * u2 - 6 * u, cd[1] = (3 * u2 - 4 * u + 1) * dt, cd[2] = -6 * u2 + 6 * u, cd[3] = (3 * u2 - 2 * u) * dt;
		r = ec_v3_add(ec_v3_add(ec_v3_scale(seg->wa, c[1]), ec_v3_scale(rb, c[2])), ec_v3_scale(seg->wb, c[3]));
		rd = ec_v3_add(ec_v3_add(ec_v3_scale(seg->wa, cd[1]), ec_v3_scale(rb, cd[2])), ec_v3_scale(seg->wb, cd[3]));
		p = ec_v3_add(ec_v3_add(ec_v3_scale(seg->Pa.t, c[0]), ec_v3_scale(seg->va, c[1])),
			      ec_v3_add(ec_v3_scale(seg->Pb.t, c[2]), ec_v3_scale(seg->vb, c[3])));
		pd = ec_v3_add(ec_v3_add(ec_v3_scale(seg->Pa.t, cd[0]), ec_v3_scale(seg->va, cd[1])),
			       ec_v3_add(ec_v3_scale(seg->Pb.t, cd[2]), ec_v3_scale(seg->vb, cd[3])));
	}
	P->q = ec_quat_normalize(ec_quat_mul(ec_quat_from_rotvec(r), seg->Pa.q));
	P->t = p;
	/* the angular velocity of exp(r(t)) q_a (tracker frame): J_l(r) dr/dt */
	double th2 = ec_v3_dot(r, r), th = sqrt(th2), k1, k2;
	if (th < 1e-4)
		k1 = 0.5 - th2 / 24, k2 = 1.0 / 6.0 - th2 / 120;
	else
		k1 = (1 - cos(th)) / th2, k2 = (th - sin(th)) / (th2 * th);
	struct ec_vec3 rx = ec_v3_cross(r, rd);
	struct ec_vec3 w = ec_v3_add(ec_v3_add(rd, ec_v3_scale(rx, k1)), ec_v3_scale(ec_v3_cross(r, rx), k2));
	double inv = 1e9 / dt;   /* per u -> per s */
	vel[0] = w.x * inv, vel[1] = w.y * inv, vel[2] = w.z * inv;
	vel[3] = pd.x * inv, vel[4] = pd.y * inv, vel[5] = pd.z * inv;
	*kappa = quad4(seg->G, c, c);
	*dkappa_dt = 2 * quad4(seg->G, cd, c) / dt;
}

int timeoffset_interpolate_smooth(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
				  struct ec_pose *P, double vel[6], double *kappa, double *dkappa_dt)
{
	struct timeoffset_smooth_seg seg;
	int rc = timeoffset_smooth_segment(hand, n, max_gap_ns, t_ns, &seg);
	if (rc == EC_OK)
		timeoffset_smooth_eval(&seg, t_ns, P, vel, kappa, dkappa_dt);
	return rc;
}

/* ---- coarse: angular speeds ------------------------------------------------------ */

/* The eye interval starting at k: the first valid sample at least base_ns later, within
 * base_ns + max(max_gap_ns, 2 spacing), spacing the eye's median sample spacing (a
 * camera that delivers few poses, e.g. a detector falling behind, still gives speeds);
 * n_eye when none. */
static uint32_t eye_partner(const struct sync_sample *eye, uint32_t n_eye, uint32_t k, uint32_t j, int64_t base_ns,
			    int64_t slack_ns)
{
	if (j <= k)
		j = k + 1;
	while (j < n_eye && eye[j].t_ns - eye[k].t_ns < base_ns)
		j++;
	if (j >= n_eye || !eye[j].valid || eye[j].t_ns - eye[k].t_ns > base_ns + slack_ns)
		return n_eye;
	return j;
}

/* An eye interval: its ends and the eye's angular speed over it (rad/s). */
struct eye_interval {
	int64_t t0, t1;
	double w;
};

/* The eye intervals (eye_partner from every valid sample), evenly strided down to at
 * most TIMEOFFSET_MAX_INTERVALS; returns how many. They do not depend on the candidate
 * offset, so they are measured once. */
static uint32_t eye_intervals(const struct sync_sample *eye, uint32_t n_eye, int64_t base_ns, int64_t max_gap_ns,
			      struct eye_interval *out)
{
	/* the median spacing of consecutive valid samples, over at most 1024 of them */
	double sp[1024];
	uint32_t n_sp = 0, st = n_eye / 1024 + 1;
	for (uint32_t k = 1; k < n_eye && n_sp < 1024; k += st)
		if (eye[k].valid && eye[k - 1].valid)
			sp[n_sp++] = (double)(eye[k].t_ns - eye[k - 1].t_ns);
	double spacing = n_sp ? median_inplace(sp, n_sp) : 0;
	int64_t slack = 2 * (int64_t)spacing > max_gap_ns ? 2 * (int64_t)spacing : max_gap_ns;
	uint32_t total = 0;
	for (int pass = 0; pass < 2; pass++) {
		double stride = pass && total > TIMEOFFSET_MAX_INTERVALS ? (double)total / TIMEOFFSET_MAX_INTERVALS : 1.0;
		double next = 0;
		uint32_t seen = 0, n = 0;
		for (uint32_t k = 0, j = 0; k < n_eye; k++) {
			if (!eye[k].valid)
				continue;
			uint32_t jj = eye_partner(eye, n_eye, k, j, base_ns, slack);
			if (jj == n_eye)
				continue;
			j = jj;
			if (!pass) {
				total++;
				continue;
			}
			if ((double)seen++ < next || n >= TIMEOFFSET_MAX_INTERVALS)
				continue;
			next += stride;
			out[n].t0 = eye[k].t_ns;
			out[n].t1 = eye[j].t_ns;
			out[n].w = ec_quat_angle_between(eye[k].H.q, eye[j].H.q) / ((double)(eye[j].t_ns - eye[k].t_ns) * 1e-9);
			n++;
		}
		if (pass)
			return n;
	}
	return 0;
}

/* Mean squared difference of the eye's and the hand's angular speeds with the hand
 * shifted by tau (hand at t_eye - tau); INFINITY when fewer than the minimum overlap.
 * A baseline longer than a frame keeps the eye's pose noise from dominating the speed
 * (the angle between two noisy poses is biased upwards, most where the speed is low). */
static double speed_cost(const struct sync_sample *hand, uint32_t n_hand, const struct eye_interval *iv,
			 uint32_t n_iv, int64_t max_gap_ns, int64_t tau, uint32_t *n_used)
{
	double sum = 0;
	uint32_t used = 0;
	for (uint32_t k = 0; k < n_iv; k++) {
		struct ec_pose h0, h1;
		if (timeoffset_interpolate(hand, n_hand, max_gap_ns, iv[k].t0 - tau, &h0, NULL, NULL) != EC_OK ||
		    timeoffset_interpolate(hand, n_hand, max_gap_ns, iv[k].t1 - tau, &h1, NULL, NULL) != EC_OK)
			continue;
		double d = iv[k].w - ec_quat_angle_between(h0.q, h1.q) / ((double)(iv[k].t1 - iv[k].t0) * 1e-9);
		sum += d * d;
		used++;
	}
	*n_used = used;
	return used >= TIMEOFFSET_MIN_INTERVALS ? sum / used : INFINITY;
}

static int stream_ok(const struct sync_sample *a, uint32_t n)
{
	for (uint32_t i = 0; i < n; i++) {
		if (i && a[i].t_ns <= a[i - 1].t_ns)
			return 0;
		if (a[i].valid && !ec_pose_is_finite(a[i].H))
			return 0;
	}
	return 1;
}

int timeoffset_coarse(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
		      uint32_t n_eye, const struct timeoffset_opts *opts, struct timeoffset_coarse *out)
{
	if (!hand || !eye || !out || n_hand < 2 || n_eye < 2)
		return EC_EARG;
	int64_t max_ns = opts && opts->max_ns ? opts->max_ns : TIMEOFFSET_DEFAULT_MAX_NS;
	int64_t step = opts && opts->step_ns ? opts->step_ns : TIMEOFFSET_DEFAULT_STEP_NS;
	int64_t base = opts && opts->baseline_ns ? opts->baseline_ns : TIMEOFFSET_DEFAULT_BASE_NS;
	int64_t gap = opts && opts->max_gap_ns ? opts->max_gap_ns : DEFAULT_MAX_GAP_NS;
	if (max_ns <= 0 || step <= 0 || base <= 0 || base > 1000000000LL || gap <= 0 ||
	    max_ns / step > (TIMEOFFSET_MAX_CANDIDATES - 1) / 2)
		return EC_EARG;
	if (!stream_ok(hand, n_hand) || !stream_ok(eye, n_eye))
		return EC_EARG;

	/* the signal: the eye's own angular speed over its intervals */
	static_assert(TIMEOFFSET_MAX_INTERVALS <= 4096, "eye intervals are on the stack");
	struct eye_interval iv[TIMEOFFSET_MAX_INTERVALS];
	uint32_t n_iv = eye_intervals(eye, n_eye, base, gap, iv);
	double s1 = 0, s2 = 0;
	for (uint32_t k = 0; k < n_iv; k++)
		s1 += iv[k].w, s2 += iv[k].w * iv[k].w;
	uint32_t n_sp = n_iv;
	if (n_sp < TIMEOFFSET_MIN_INTERVALS) {
		out->reason = TIMEOFFSET_TOO_FEW;
		return EC_ENUMERIC;
	}
	double rms = sqrt(s2 / n_sp), mean = s1 / n_sp, sd = sqrt(fmax(s2 / n_sp - mean * mean, 0));
	if (sd < TIMEOFFSET_MIN_SPEED_SD_RAD_S || sd < 0.05 * rms) {
		out->reason = TIMEOFFSET_TOO_SMOOTH;
		return EC_ENUMERIC;
	}

	/* coarse grid of 4 steps over the whole range (8 put the coarse best of a locked
	 * 30/60 Hz test session in the wrong dip of the tracker-phase pattern: 39.5 ms for
	 * 37), then the fine grid of +-8 steps around its best */
	int64_t cstep = 4 * step;
	int32_t half = (int32_t)(max_ns / cstep);
	double cost[TIMEOFFSET_MAX_CANDIDATES], sorted[TIMEOFFSET_MAX_CANDIDATES];
	uint32_t n_c = (uint32_t)(2 * half + 1), best = 0, n_finite = 0, used;
	for (uint32_t c = 0; c < n_c; c++) {
		cost[c] = speed_cost(hand, n_hand, iv, n_iv, gap, (int64_t)((int32_t)c - half) * cstep, &used);
		if (isfinite(cost[c])) {
			sorted[n_finite++] = cost[c];
			if (!isfinite(cost[best]) || cost[c] < cost[best])
				best = c;
		}
	}
	if (n_finite < 3 || !isfinite(cost[best])) {
		out->reason = TIMEOFFSET_TOO_FEW;
		return EC_ENUMERIC;
	}
	if (best == 0 || best == n_c - 1 || !isfinite(cost[best - 1]) || !isfinite(cost[best + 1])) {
		out->reason = TIMEOFFSET_AT_EDGE;
		return EC_ENUMERIC;
	}
	double median = select_kth(sorted, (int)n_finite, (int)n_finite / 2);
	int64_t centre = (int64_t)((int32_t)best - half) * cstep;
	enum { FINE_HALF = 8 };
	double fc[2 * FINE_HALF + 1];
	uint32_t fb = FINE_HALF;
	for (int f = 0; f <= 2 * FINE_HALF; f++) {
		fc[f] = speed_cost(hand, n_hand, iv, n_iv, gap, centre + (int64_t)(f - FINE_HALF) * step, &used);
		if (fc[f] < fc[fb])
			fb = (uint32_t)f;
	}
	if (fb == 0 || fb == 2 * FINE_HALF || !isfinite(fc[fb - 1]) || !isfinite(fc[fb + 1])) {
		out->reason = TIMEOFFSET_AT_EDGE;
		return EC_ENUMERIC;
	}
	double cm = fc[fb - 1], c0 = fc[fb], cp = fc[fb + 1];
	double den = cm - 2 * c0 + cp;
	double frac = den > 0 ? 0.5 * (cm - cp) / den : 0;
	frac = fmin(fmax(frac, -0.5), 0.5);
	int64_t tau = centre + (int64_t)llround(((double)fb - FINE_HALF + frac) * (double)step);
	double c_at = speed_cost(hand, n_hand, iv, n_iv, gap, tau, &used);
	double contrast = c_at > 0 ? median / c_at : INFINITY;
	if (!isfinite(c_at) || contrast < TIMEOFFSET_MIN_CONTRAST) {
		out->reason = isfinite(c_at) ? TIMEOFFSET_TOO_SMOOTH : TIMEOFFSET_TOO_FEW;
		return EC_ENUMERIC;
	}
	/* curvature of the cost per ns^2: den / step^2 (the parabola c0 + den/2 (x/step)^2) */
	double curv = den / ((double)step * (double)step);
	out->offset_ns = tau;
	out->sd_ns = curv > 0 && used ? sqrt(2 * c_at / (used * curv)) : INFINITY;
	out->contrast = contrast;
	out->rms_rad_s = sqrt(c_at);
	out->speed_rms_rad_s = rms;
	out->speed_sd_rad_s = sd;
	out->n_used = used;
	out->reason = TIMEOFFSET_OK;
	return EC_OK;
}

/* ---- pairing and the joint refinement -------------------------------------------- */

int timeoffset_pair(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye, uint32_t n_eye,
		    int64_t offset_ns, int64_t max_gap_ns, struct ec_session *out, uint32_t *n_out_of_range)
{
	if ((!hand && n_hand) || (!eye && n_eye) || !out || !n_out_of_range || max_gap_ns <= 0)
		return EC_EARG;
	uint32_t n_valid = 0;
	for (uint32_t k = 0; k < n_eye; k++)
		n_valid += eye[k].valid != 0;
	/* more than fit: every stride-th valid eye sample (stride as a ratio, evenly) */
	double stride = n_valid > EC_MAX_FRAMES ? (double)n_valid / EC_MAX_FRAMES : 1.0;
	uint32_t n = 0, skipped = 0, v = 0;
	double next = 0;
	for (uint32_t k = 0; k < n_eye; k++) {
		if (!eye[k].valid)
			continue;
		if ((double)v++ < next)
			continue;
		next += stride;
		struct ec_pose H;
		if (n >= EC_MAX_FRAMES ||
		    timeoffset_interpolate(hand, n_hand, max_gap_ns, eye[k].t_ns - offset_ns, &H, NULL, NULL) != EC_OK) {
			skipped++;
			continue;
		}
		out->pair[n].t_ns = eye[k].t_ns;
		out->pair[n].H = H;
		out->pair[n].E = eye[k].H;
		n++;
	}
	out->n = n;
	*n_out_of_range = skipped;
	return EC_OK;
}

/* The hand stream's own noise variances per component (rotation rad^2, translation
 * mm^2): 1.4826^2 median(|d|)^2 / 6 of the second differences d of evenly spaced
 * consecutive samples (var(n1 - 2 n2 + n3) = 6 sigma^2), over at most
 * TIMEOFFSET_NOISE_SAMPLES evenly strided triples. Motion adds to it a little
 * (acceleration times the period squared): an upper bound. */
void timeoffset_hand_noise(const struct sync_sample *h, uint32_t n, double *scratch, double *vr, double *vt)
{
	*vr = *vt = 0;
	if (n < 3)
		return;
	uint32_t stride = (n - 2) / TIMEOFFSET_NOISE_SAMPLES + 1, m = 0;
	double *dr = scratch, *dt = scratch + TIMEOFFSET_NOISE_SAMPLES;
	for (uint32_t j = 1; j + 1 < n && m < TIMEOFFSET_NOISE_SAMPLES; j += stride) {
		const struct sync_sample *a = &h[j - 1], *b = &h[j], *c = &h[j + 1];
		int64_t d1 = b->t_ns - a->t_ns, d2 = c->t_ns - b->t_ns;
		if (!a->valid || !b->valid || !c->valid || llabs(d1 - d2) * 10 > d1)
			continue;
		struct ec_quat q1 = ec_quat_mul(b->H.q, ec_quat_conj(a->H.q)), q2 = ec_quat_mul(c->H.q, ec_quat_conj(b->H.q));
		struct ec_vec3 r = ec_v3_sub(ec_quat_to_rotvec(pos_w(q2)), ec_quat_to_rotvec(pos_w(q1)));
		struct ec_vec3 t = ec_v3_add(ec_v3_sub(c->H.t, ec_v3_scale(b->H.t, 2)), a->H.t);
		/* pooled over the components: the largest of the three stands for them (cheap) */
		dr[m] = fmax(fabs(r.x), fmax(fabs(r.y), fabs(r.z)));
		dt[m] = fmax(fabs(t.x), fmax(fabs(t.y), fabs(t.z)));
		m++;
	}
	if (m < 10)
		return;
	/* the median of the largest |component| of 3 normals is 1.2636 sigma: ((1 + 2^(-1/3)) / 2) quantile */
	const double max3_median = 1.2636;
	double sr = median_inplace(dr, m) / max3_median, st = median_inplace(dt, m) / max3_median;
	*vr = sr * sr / 6;
	*vt = st * st / 6;
}

int timeoffset_refine(const struct sync_sample *hand, uint32_t n_hand, const struct ec_session *pairs,
		      const uint32_t *frames, uint32_t n_frames, struct ec_pose X0, int64_t offset0_ns,
		      const struct timeoffset_opts *topts, const struct handeye_options *opt,
		      struct timeoffset_work *w, struct timeoffset_result *out)
{
	struct handeye_options def;
	if (!opt) {
		handeye_options_default(&def);
		opt = &def;
	}
	if (!hand || !pairs || !w || !out || pairs->n > EC_MAX_FRAMES || !ec_pose_is_finite(X0) ||
	    !(opt->trim_k > 0) || !stream_ok(hand, n_hand))
		return EC_EARG;
	if (cancel_requested(opt->cancel))
		return EC_ESTATE;
	int64_t gap = topts && topts->max_gap_ns ? topts->max_gap_ns : DEFAULT_MAX_GAP_NS;
	int64_t range = topts && topts->range_ns ? topts->range_ns : TIMEOFFSET_DEFAULT_RANGE_NS;
	if (gap <= 0 || range <= 0)
		return EC_EARG;
	uint8_t used[EC_MAX_FRAMES];
	memset(used, 0, sizeof used);
	if (frames) {
		for (uint32_t k = 0; k < n_frames; k++) {
			if (frames[k] >= pairs->n)
				return EC_EARG;
			used[frames[k]] = 1;
		}
	} else {
		memset(used, 1, pairs->n);
	}
	if (w->s.pair != pairs->pair)
		memcpy(&w->s, pairs, sizeof w->s);
	/* only frames that can be interpolated over the whole range take part */
	uint32_t n_ok = 0;
	for (uint32_t i = 0; i < pairs->n; i++) {
		if (!used[i])
			continue;
		struct ec_pose H;
		int64_t t = pairs->pair[i].t_ns - offset0_ns;
		if (timeoffset_interpolate(hand, n_hand, gap, t - range - 1, &H, NULL, NULL) != EC_OK ||
		    timeoffset_interpolate(hand, n_hand, gap, t + range + 1, &H, NULL, NULL) != EC_OK ||
		    !ec_pose_is_finite(pairs->pair[i].E))
			used[i] = 0;
		else
			n_ok++;
	}
	if (n_ok < 3)
		return EC_ENOTFOUND;
	struct he_offset oc;
	oc.hand = hand;
	oc.n_hand = n_hand;
	oc.max_gap_ns = gap;
	oc.s = &w->s;
	oc.vel = w->vel;
	oc.kappa = w->kappa;
	oc.dkappa = w->dkappa;
	oc.seg = w->seg;
	for (uint32_t i = 0; i < pairs->n; i++)
		w->seg[i][0].a = w->seg[i][1].a = UINT32_MAX;
	timeoffset_hand_noise(hand, n_hand, w->scratch, &oc.hr, &oc.ht);
	oc.tau0_ns = oc.tau_ns = (double)offset0_ns;
	oc.range_ns = (double)range;
	struct frefine_out fo;
	int rc = he_refine_frames(NULL, used, X0, opt, &oc, &fo);
	if (rc != EC_OK)
		return rc;
	if (!isfinite(fo.tau_ns))
		return EC_ENUMERIC;
	struct timeoffset_result r;
	r.offset_ns = fo.tau_ns;
	r.sd_ns = fo.tau_sd_ns;
	r.offset_start_ns = (double)offset0_ns;
	r.X = fo.X;
	r.G = fo.G;
	r.rot_std_rad = fo.rot_std_rad;
	r.trans_std_mm = fo.trans_std_mm;
	r.frames = fo.frames;
	r.inlier_frames = fo.inlier_frames;
	r.iterations = fo.iterations;
	r.cost_start = fo.cost_start;
	r.cost_end = fo.cost_end;
	r.kept_start = fo.kept_start;
	*out = r;
	return EC_OK;
}
