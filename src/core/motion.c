/*
 * motion.c — relative motions of a session: the angle pre-selection of the VQ paper
 * (Schmidt, Vogt, Niemann) and the screw congruence gate of the CGA paper
 * (Rivera-Rovelo et al.; the congruence theorem of Chen / Daniilidis).
 *
 * Invariants: nothing here allocates or keeps state; motions are only frame indices
 * plus the axis/angle of A, and A, B are recomputed from the session when needed (a
 * quaternion product costs less than reading 100 bytes per motion back from memory).
 * Robust scales are medians over an evenly strided sample of at most EC_GATE_SAMPLES
 * motions kept on the stack, so the cost is O(n) whatever n.
 */
#include "endocal/motion.h"
#include "endocal/cga.h"
#include "endocal/ec.h"

#include <math.h>
#include <string.h>

#include "gate_internal.h"
#include "robust_internal.h"

static int quat_ok(struct ec_quat q)
{
	double n2 = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z;
	return isfinite(n2) && fabs(n2 - 1.0) <= 2e-6;
}

static int pose_ok(struct ec_pose p) { return ec_pose_is_finite(p) && quat_ok(p.q); }

int ec_session_first_invalid(const struct ec_session *s)
{
	if (!s || s->n > EC_MAX_FRAMES)
		return 0;
	for (uint32_t k = 0; k < s->n; k++)
		if (!pose_ok(s->pair[k].H) || !pose_ok(s->pair[k].E))
			return (int)k;
	return -1;
}

int ec_motion_poses(const struct ec_session *s, const struct ec_motion *m, struct ec_pose *A,
		    struct ec_pose *B)
{
	if (!s || !m || !A || !B || s->n > EC_MAX_FRAMES || m->i >= s->n || m->j >= s->n || m->i == m->j)
		return EC_EARG;
	const struct ec_pair *pi = &s->pair[m->i], *pj = &s->pair[m->j];
	*A = ec_pose_compose(ec_pose_inverse(pj->H), pi->H);
	*B = ec_pose_compose(pj->E, ec_pose_inverse(pi->E));
	return EC_OK;
}

int ec_motion_build(const struct ec_session *s, double theta_t_rad, struct ec_motion *out,
		    uint32_t cap, uint32_t *n_out, struct ec_motion_build_report *rep)
{
	if (!s || !out || !n_out || !isfinite(theta_t_rad) || theta_t_rad < 0 || theta_t_rad >= 0.5 * M_PI)
		return EC_EARG;
	if (s->n > EC_MAX_FRAMES)
		return EC_ECAPACITY;
	uint32_t N = s->n;
	uint32_t pairs = N > 1 ? N * (N - 1) / 2 : 0;
	if (cap < pairs)
		return EC_ECAPACITY;
	if (ec_session_first_invalid(s) >= 0)
		return EC_ENUMERIC;
	/* The angle of A = H_j^-1 H_i depends only on the rotations: with c = cos of the
	 * thresholds on the half angle, |w| of q_j* q_i is compared directly. */
	double c_small = cos(0.5 * theta_t_rad);          /* |w| > c_small: angle < theta_t */
	double c_half = cos(0.5 * (M_PI - theta_t_rad));  /* |w| < c_half: angle > pi - theta_t */
	struct ec_motion_build_report r = {pairs, 0, 0, 0};
	uint32_t k = 0;
	for (uint32_t i = 0; i + 1 < N; i++) {
		struct ec_quat qi = s->pair[i].H.q;
		for (uint32_t j = i + 1; j < N; j++) {
			struct ec_quat qj = s->pair[j].H.q;
			/* q = qj* qi */
			double w = qj.w * qi.w + qj.x * qi.x + qj.y * qi.y + qj.z * qi.z;
			double x = qj.w * qi.x - qj.x * qi.w - qj.y * qi.z + qj.z * qi.y;
			double y = qj.w * qi.y + qj.x * qi.z - qj.y * qi.w - qj.z * qi.x;
			double z = qj.w * qi.z - qj.x * qi.y + qj.y * qi.x - qj.z * qi.w;
			double aw = fabs(w);
			if (aw > c_small || (x == 0 && y == 0 && z == 0)) {
				r.small_angle++;
				continue;
			}
			if (aw < c_half) {
				r.near_half_turn++;
				continue;
			}
			double sn = sqrt(x * x + y * y + z * z);
			/* axis of the rotation with w >= 0, then flipped to z >= 0 */
			double f = (w < 0 ? -1.0 : 1.0) / sn;
			if (z * f < 0)
				f = -f;
			struct ec_motion *mo = &out[k++];
			mo->i = (uint16_t)i;
			mo->j = (uint16_t)j;
			mo->axis[0] = (float)(x * f);
			mo->axis[1] = (float)(y * f);
			mo->axis[2] = (float)(z * f);
			mo->angle_rad = (float)(2.0 * atan2(sn, aw));
		}
	}
	r.kept = k;
	*n_out = k;
	if (rep)
		*rep = r;
	return EC_OK;
}

void ec_gate_options_default(struct ec_gate_options *o)
{
	o->angle_tol_rad = 0;
	o->d_tol_mm = 0;
	o->k_sigma = 4.0;
	o->angle_floor_rad = 0.05 * M_PI / 180.0;
	o->d_floor_mm = 0.05;
	o->frame_reject_frac = 0.5;
	o->frame_min_motions = 4;
}

/* Screw residuals of one motion: angle_A - angle_B (rad) and d_A - d_B (mm), motors
 * sign-aligned (w >= 0) so that both angles are in [0, pi] and the axes of A and B
 * correspond (n_A = R_X n_B). Returns 0 when a result is non-finite.
 * Cheap forms (this runs once per motion): the axis is invariant under its own
 * rotation, so for B = (q_B, t_B) with t_B = t_Ej - R_B t_Ei, t_B . v_B =
 * (t_Ej - t_Ei) . v_B; for A, conjugating by q_Hj gives t_A . v_A = (t_Hi - t_Hj) .
 * vec(q_Hi q_Hj*), with the same scalar part. d = t . v / |v| (the slide along the
 * axis); the angle difference is one atan2 of the two half-angle pairs. */
static int screw_residual(const struct ec_session *s, const struct ec_motion *m, double *dang,
			  double *dd)
{
	const struct ec_pair *pi = &s->pair[m->i], *pj = &s->pair[m->j];
	struct ec_quat a = ec_quat_mul(pi->H.q, ec_quat_conj(pj->H.q));
	struct ec_quat b = ec_quat_mul(pj->E.q, ec_quat_conj(pi->E.q));
	struct ec_vec3 ta = ec_v3_sub(pi->H.t, pj->H.t), tb = ec_v3_sub(pj->E.t, pi->E.t);
	double sa = sqrt(a.x * a.x + a.y * a.y + a.z * a.z), wa = fabs(a.w);
	double sb = sqrt(b.x * b.x + b.y * b.y + b.z * b.z), wb = fabs(b.w);
	double da = sa > 0 ? (ta.x * a.x + ta.y * a.y + ta.z * a.z) / sa : 0.0;
	double db = sb > 0 ? (tb.x * b.x + tb.y * b.y + tb.z * b.z) / sb : 0.0;
	if (a.w < 0)
		da = -da;
	if (b.w < 0)
		db = -db;
	*dang = 2.0 * atan2(sa * wb - wa * sb, wa * wb + sa * sb);
	*dd = da - db;
	return isfinite(*dang) && isfinite(*dd);
}

int ec_motion_gate(const struct ec_session *s, struct ec_motion *m, uint32_t *n,
		   const struct ec_gate_options *opt, struct ec_gate_report *rep)
{
	struct ec_gate_options def;
	if (!opt) {
		ec_gate_options_default(&def);
		opt = &def;
	}
	if (!s || !m || !n || s->n > EC_MAX_FRAMES || !gate_options_ok(opt))
		return EC_EARG;
	uint32_t N = *n;
	/* pass 1: indices, and the finiteness of every frame used (so that nothing can
	 * fail once m is being rewritten) */
	uint8_t used[EC_MAX_FRAMES];
	memset(used, 0, s->n);
	for (uint32_t k = 0; k < N; k++) {
		if (m[k].i >= s->n || m[k].j >= s->n || m[k].i == m[k].j)
			return EC_EARG;
		used[m[k].i] = used[m[k].j] = 1;
	}
	for (uint32_t f = 0; f < s->n; f++)
		if (used[f] && (!ec_pose_is_finite(s->pair[f].H) || !ec_pose_is_finite(s->pair[f].E)))
			return EC_ENUMERIC;
	/* the robust scales from an evenly strided sample */
	double sa[EC_GATE_SAMPLES], sd[EC_GATE_SAMPLES];
	uint32_t stride = N / EC_GATE_SAMPLES + 1, ns = 0;
	for (uint32_t k = 0; k < N && ns < EC_GATE_SAMPLES; k += stride) {
		if (!screw_residual(s, &m[k], &sa[ns], &sd[ns]))
			return EC_ENUMERIC;
		ns++;
	}
	struct ec_gate_report r;
	memset(&r, 0, sizeof r);
	r.in = N;
	gate_tolerances(opt, sa, sd, ns, &r);

	/* pass 2: the screw tests, compacting in place (order kept), with per-frame
	 * counts of motions seen and failed for the consensus */
	uint32_t fail[EC_MAX_FRAMES], seen[EC_MAX_FRAMES];
	memset(fail, 0, sizeof(uint32_t) * s->n);
	memset(seen, 0, sizeof(uint32_t) * s->n);
	uint32_t out = 0;
	for (uint32_t k = 0; k < N; k++) {
		double da, dd;
		screw_residual(s, &m[k], &da, &dd);   /* finite: checked in pass 1 */
		uint16_t i = m[k].i, j = m[k].j;
		seen[i]++;
		seen[j]++;
		if (!(fabs(da - r.angle_median_rad) <= r.angle_tol_rad)) {
			r.angle++;
		} else if (!(fabs(dd - r.d_median_mm) <= r.d_tol_mm)) {
			r.d++;
		} else {
			m[out++] = m[k];
			continue;
		}
		fail[i]++;
		fail[j]++;
	}
	/* pass 3: frames that fail too often take all their remaining motions with them */
	if (opt->frame_reject_frac > 0) {
		uint8_t *drop = used;   /* reused: pass 1 is done with it */
		for (uint32_t f = 0; f < s->n; f++) {
			drop[f] = seen[f] >= opt->frame_min_motions && seen[f] > 0 &&
				  (double)fail[f] > opt->frame_reject_frac * (double)seen[f];
			r.frames_dropped += drop[f];
		}
		if (r.frames_dropped) {
			uint32_t kept = 0;
			for (uint32_t k = 0; k < out; k++) {
				if (drop[m[k].i] || drop[m[k].j]) {
					r.frame++;
					continue;
				}
				m[kept++] = m[k];
			}
			out = kept;
		}
	}
	r.kept = out;
	*n = out;
	if (rep)
		*rep = r;
	return EC_OK;
}
