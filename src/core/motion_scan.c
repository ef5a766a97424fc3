/*
 * motion_scan.c — the motions of a session generated from its frames on every pass
 * (motion.h, "motions generated on the fly"): the pre-selection of ec_motion_build and
 * the screw tests of ec_motion_gate in one classification per motion, with the gate's
 * tolerances and frame consensus taken from samples so that nothing grows with the
 * number of motions.
 *
 * Per motion (i, j): q = q_Hj* q_Hi (the rotation of A, whose axis the selection uses)
 * and a = q_Hi q_Hj* (the same rotation seen from the tracker, whose axis the slide of
 * ec_motion_gate uses) share the scalar part w = q_Hi . q_Hj, and vec(a) = vec(q) - 2 C
 * with C = v_i x v_j, so both cost little more than one product. The rest is screw_residual of motion.c
 * in the same arithmetic, except the angle test (see motion.h).
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/motion.h"
#include "robust_internal.h"

/* what the pre-selection computed for the screw test and the axis */
struct pre {
	double w, aw;              /* scalar part of A (q_Hj* q_Hi), |w| */
	double cx, cy, cz;         /* C = v_i x v_j */
	double px, py, pz;         /* vec(q) */
	double sa;                 /* |vec(q)| */
};

/* pre-selection: 0 kept, else the class */
static inline enum ec_scan_class pre_select(const struct ec_scan *sc, uint32_t i, uint32_t j, struct pre *p)
{
	double wi = sc->hw[i], xi = sc->hx[i], yi = sc->hy[i], zi = sc->hz[i];
	double wj = sc->hw[j], xj = sc->hx[j], yj = sc->hy[j], zj = sc->hz[j];
	double w = wj * wi + xj * xi + yj * yi + zj * zi;
	/* q = q_j* q_i as ec_motion_build: (wj wi + vj.vi, wj vi - wi vj - vj x vi) */
	double x = wj * xi - xj * wi - yj * zi + zj * yi;
	double y = wj * yi + xj * zi - yj * wi - zj * xi;
	double z = wj * zi - xj * yi + yj * xi - zj * wi;
	double aw = fabs(w);
	if (aw > sc->c_small || (x == 0 && y == 0 && z == 0))
		return EC_SCAN_SMALL_ANGLE;
	if (aw < sc->c_half)
		return EC_SCAN_NEAR_HALF_TURN;
	p->w = w;
	p->aw = aw;
	p->cx = yi * zj - zi * yj;
	p->cy = zi * xj - xi * zj;
	p->cz = xi * yj - yi * xj;
	p->px = x;
	p->py = y;
	p->pz = z;
	p->sa = sqrt(x * x + y * y + z * z);
	return EC_SCAN_KEPT;
}

/* the screw tests: EC_SCAN_KEPT, EC_SCAN_ANGLE or EC_SCAN_D (frames not looked at);
 * with dang_y not NULL also the residuals: the half-angle pair (y, x) and d_A - d_B */
static inline enum ec_scan_class screw_test(const struct ec_scan *sc, uint32_t i, uint32_t j, const struct pre *p,
					    double *dang_y, double *dang_x, double *dd)
{
	/* vec(a) = vec(q_Hi q_Hj*) = vec(q) - 2 C */
	double ax = p->px - 2.0 * p->cx, ay = p->py - 2.0 * p->cy, az = p->pz - 2.0 * p->cz;
	double tax = sc->htx[i] - sc->htx[j], tay = sc->hty[i] - sc->hty[j], taz = sc->htz[i] - sc->htz[j];
	double sa = p->sa;
	double da = sa > 0 ? (tax * ax + tay * ay + taz * az) / sa : 0.0;
	if (p->w < 0)
		da = -da;
	/* b = q_Ej q_Ei* */
	double wi = sc->ew[i], xi = sc->ex[i], yi = sc->ey[i], zi = sc->ez[i];
	double wj = sc->ew[j], xj = sc->ex[j], yj = sc->ey[j], zj = sc->ez[j];
	double bw = wj * wi + xj * xi + yj * yi + zj * zi;
	double bx = -wj * xi + xj * wi - yj * zi + zj * yi;
	double by = -wj * yi + xj * zi + yj * wi - zj * xi;
	double bz = -wj * zi - xj * yi + yj * xi + zj * wi;
	double sb = sqrt(bx * bx + by * by + bz * bz), wb = fabs(bw);
	double tbx = sc->etx[j] - sc->etx[i], tby = sc->ety[j] - sc->ety[i], tbz = sc->etz[j] - sc->etz[i];
	double db = sb > 0 ? (tbx * bx + tby * by + tbz * bz) / sb : 0.0;
	if (bw < 0)
		db = -db;
	double y = sa * wb - p->aw * sb, x = p->aw * wb + sa * sb;
	if (dang_y) {
		*dang_y = y;
		*dang_x = x;
		*dd = da - db;
	}
	if (!sc->gate)
		return EC_SCAN_KEPT;
	if (!((sc->lo_any || y >= x * sc->t_lo) && (sc->hi_any || y <= x * sc->t_hi)))
		return EC_SCAN_ANGLE;
	if (!(fabs(da - db - sc->d_center) <= sc->d_tol))
		return EC_SCAN_D;
	return EC_SCAN_KEPT;
}

static inline void put_axis(const struct pre *p, uint32_t i, uint32_t j, int want_angle, struct ec_motion *m)
{
	/* axis of the rotation with w >= 0, then flipped to z >= 0 (as ec_motion_build) */
	double f = (p->w < 0 ? -1.0 : 1.0) / p->sa;
	if (p->pz * f < 0)
		f = -f;
	m->i = (uint16_t)i;
	m->j = (uint16_t)j;
	m->axis[0] = (float)(p->px * f);
	m->axis[1] = (float)(p->py * f);
	m->axis[2] = (float)(p->pz * f);
	m->angle_rad = want_angle ? (float)(2.0 * atan2(p->sa, p->aw)) : 0.0f;
}

static enum ec_scan_class classify(const struct ec_scan *sc, uint32_t i, uint32_t j, int want_angle,
				   struct ec_motion *m)
{
	struct pre p;
	enum ec_scan_class c = pre_select(sc, i, j, &p);
	if (c != EC_SCAN_KEPT)
		return c;
	if (sc->gate) {
		c = screw_test(sc, i, j, &p, NULL, NULL, NULL);
		if (c != EC_SCAN_KEPT)
			return c;
		if (sc->drop[i] || sc->drop[j])
			return EC_SCAN_FRAME;
	}
	if (m)
		put_axis(&p, i, j, want_angle, m);
	return EC_SCAN_KEPT;
}

enum ec_scan_class ec_scan_pair(const struct ec_scan *sc, uint32_t i, uint32_t j, struct ec_motion *m)
{
	if (i > j) {
		uint32_t t = i;
		i = j;
		j = t;
	}
	return classify(sc, i, j, 1, m);
}

uint32_t ec_scan_row(const struct ec_scan *sc, uint32_t i, uint32_t j0, uint32_t j1, int want_angle,
		     struct ec_motion *out, uint32_t count[EC_SCAN_N_CLASSES])
{
	uint32_t k = 0;
	for (uint32_t j = j0; j < j1; j++) {
		enum ec_scan_class c = classify(sc, i, j, want_angle, &out[k]);
		count[c]++;
		k += c == EC_SCAN_KEPT;
	}
	return k;
}

/* pair index p (lexicographic (i, j), i < j) of an n-frame session: walks rows forward */
struct pair_walk {
	uint32_t n, i;
	uint64_t row_start;        /* index of (i, i + 1) */
};

static void walk_to(struct pair_walk *w, uint64_t p, uint32_t *i, uint32_t *j)
{
	while (p >= w->row_start + (w->n - 1 - w->i)) {
		w->row_start += w->n - 1 - w->i;
		w->i++;
	}
	*i = w->i;
	*j = w->i + 1 + (uint32_t)(p - w->row_start);
}

static int gate_options_ok(const struct ec_gate_options *o)
{
	return isfinite(o->angle_tol_rad) && isfinite(o->d_tol_mm) && isfinite(o->k_sigma) &&
	       o->k_sigma > 0 && isfinite(o->angle_floor_rad) && o->angle_floor_rad >= 0 &&
	       isfinite(o->d_floor_mm) && o->d_floor_mm >= 0 && isfinite(o->frame_reject_frac);
}

int ec_scan_init(struct ec_scan *sc, const struct ec_session *s, double theta_t_rad,
		 const struct ec_gate_options *gate, struct ec_gate_report *rep)
{
	if (!sc || !s || !isfinite(theta_t_rad) || theta_t_rad < 0 || theta_t_rad >= 0.5 * M_PI)
		return EC_EARG;
	if (gate && !gate_options_ok(gate))
		return EC_EARG;
	if (s->n > EC_MAX_FRAMES)
		return EC_ECAPACITY;
	if (s->n < 2 || ec_session_first_invalid(s) >= 0)
		return EC_ENUMERIC;
	uint32_t N = s->n;
	sc->n = N;
	sc->gate = 0;
	sc->c_small = cos(0.5 * theta_t_rad);
	sc->c_half = cos(0.5 * (M_PI - theta_t_rad));
	for (uint32_t f = 0; f < N; f++) {
		const struct ec_pair *pr = &s->pair[f];
		sc->hw[f] = pr->H.q.w, sc->hx[f] = pr->H.q.x, sc->hy[f] = pr->H.q.y, sc->hz[f] = pr->H.q.z;
		sc->htx[f] = pr->H.t.x, sc->hty[f] = pr->H.t.y, sc->htz[f] = pr->H.t.z;
		sc->ew[f] = pr->E.q.w, sc->ex[f] = pr->E.q.x, sc->ey[f] = pr->E.q.y, sc->ez[f] = pr->E.q.z;
		sc->etx[f] = pr->E.t.x, sc->ety[f] = pr->E.t.y, sc->etz[f] = pr->E.t.z;
	}
	memset(sc->drop, 0, N);
	struct ec_gate_report r;
	memset(&r, 0, sizeof r);
	if (!gate) {
		if (rep)
			*rep = r;
		return EC_OK;
	}

	/* tolerances: an evenly strided sample of the pairs, those pre-selected */
	double sa[EC_GATE_SAMPLES], sd[EC_GATE_SAMPLES];
	uint64_t pairs = (uint64_t)N * (N - 1) / 2;
	uint64_t T = pairs < EC_GATE_SAMPLES ? pairs : EC_GATE_SAMPLES;
	struct pair_walk w = {N, 0, 0};
	uint32_t ns = 0;
	for (uint64_t k = 0; k < T; k++) {
		uint32_t i, j;
		walk_to(&w, k * pairs / T, &i, &j);
		struct pre p;
		if (pre_select(sc, i, j, &p) != EC_SCAN_KEPT)
			continue;
		double y, x, dd;
		screw_test(sc, i, j, &p, &y, &x, &dd);
		sa[ns] = 2.0 * atan2(y, x);
		sd[ns] = dd;
		if (!isfinite(sa[ns]) || !isfinite(sd[ns]))
			return EC_ENUMERIC;
		ns++;
	}
	if (ns > 0) {
		robust_center_scale(sa, ns, &r.angle_median_rad, &r.angle_scale_rad);
		robust_center_scale(sd, ns, &r.d_median_mm, &r.d_scale_mm);
	}
	r.angle_tol_rad = gate->angle_tol_rad > 0 ? gate->angle_tol_rad
						  : fmax(gate->k_sigma * r.angle_scale_rad, gate->angle_floor_rad);
	r.d_tol_mm = gate->d_tol_mm > 0 ? gate->d_tol_mm : fmax(gate->k_sigma * r.d_scale_mm, gate->d_floor_mm);
	if (gate->angle_tol_rad > 0)
		r.angle_median_rad = 0;
	if (gate->d_tol_mm > 0)
		r.d_median_mm = 0;
	sc->gate = 1;
	sc->a_center = r.angle_median_rad;
	sc->a_tol = r.angle_tol_rad;
	double lo = 0.5 * (r.angle_median_rad - r.angle_tol_rad), hi = 0.5 * (r.angle_median_rad + r.angle_tol_rad);
	sc->lo_any = !(lo > -0.5 * M_PI);
	sc->hi_any = !(hi < 0.5 * M_PI);
	sc->t_lo = sc->lo_any ? 0 : tan(lo);
	sc->t_hi = sc->hi_any ? 0 : tan(hi);
	sc->d_center = r.d_median_mm;
	sc->d_tol = r.d_tol_mm;

	/* consensus: per frame, the screw tests with evenly spread partners */
	if (gate->frame_reject_frac > 0) {
		uint32_t F = N - 1 < EC_GATE_FRAME_SAMPLES ? N - 1 : EC_GATE_FRAME_SAMPLES;
		for (uint32_t f = 0; f < N; f++) {
			uint32_t seen = 0, fail = 0;
			for (uint32_t k = 0; k < F; k++) {
				uint32_t g = (uint32_t)((f + 1 + (uint64_t)k * (N - 1) / F) % N);
				uint32_t i = f < g ? f : g, j = f < g ? g : f;
				struct pre p;
				if (pre_select(sc, i, j, &p) != EC_SCAN_KEPT)
					continue;
				seen++;
				fail += screw_test(sc, i, j, &p, NULL, NULL, NULL) != EC_SCAN_KEPT;
			}
			sc->drop[f] = seen >= gate->frame_min_motions && seen > 0 &&
				      (double)fail > gate->frame_reject_frac * (double)seen;
			r.frames_dropped += sc->drop[f];
		}
	}
	if (rep)
		*rep = r;
	return EC_OK;
}
