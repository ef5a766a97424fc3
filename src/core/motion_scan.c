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
 * with C = v_i x v_j, so both cost little more than one product. The rest is
 * screw_residual of motion.c, except the angle test (see motion.h). The passes classify
 * in float, eight motions per AVX2 register where the CPU has it and four per SSE
 * register otherwise (CLASSIFY: one text for both vector loops and the scalar
 * ec_scan_pair); the gate's samples (tolerances, consensus) use double.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/motion.h"
#include "gate_internal.h"
#include "robust_internal.h"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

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

/* ---- the float classification: one text for a scalar and a 4-lane vector ---------- */

typedef float v4f __attribute__((vector_size(16)));
typedef int32_t v4i __attribute__((vector_size(16)));

static inline v4f ld4(const float *p)
{
	v4f v;
	memcpy(&v, p, sizeof v);
	return v;
}

static inline v4i ld4i(const int32_t *p)
{
	v4i v;
	memcpy(&v, p, sizeof v);
	return v;
}

static inline v4f splat4(float x)
{
	v4f v = {x, x, x, x};
	return v;
}

/* the frame arrays of sc->f[] */
enum { F_HW, F_HX, F_HY, F_HZ, F_HTX, F_HTY, F_HTZ, F_EW, F_EX, F_EY, F_EZ, F_ETX, F_ETY, F_ETZ };

static inline float s_abs(float a) { return fabsf(a); }
static inline float s_sqrt(float a) { return sqrtf(a); }
static inline float s_sel(int32_t m, float a, float b) { return m ? a : b; }
static inline v4f v_abs(v4f a) { return (v4f)((v4i)a & 0x7fffffff); }
static inline v4f v_sel(v4i m, v4f a, v4f b) { return (v4f)(((v4i)a & m) | ((v4i)b & ~m)); }
static inline v4f v_sqrt(v4f a)
{
#if defined(__SSE2__)
	return (v4f)_mm_sqrt_ps((__m128)a);
#else
	v4f r = {sqrtf(a[0]), sqrtf(a[1]), sqrtf(a[2]), sqrtf(a[3])};
	return r;
#endif
}

#define S_CMP(op, a, b) (-(int32_t)((a) op (b)))
#define V_CMP(op, a, b) ((a) op (b))

/* Classifies the motions (i, j) of the lanes: J(k) loads frame array k at the lanes' j,
 * I(k) the value of frame i (broadcast), DROPJ the lanes' drop masks. Leaves the masks
 * small, half, fang, fd, ffr, kept and the kept lanes' axis ox, oy, oz. */
#define CLASSIFY(T, M, ABS, SQRT, SEL, CMP, ALLSET)                                          \
	T wj = J(F_HW), xj = J(F_HX), yj = J(F_HY), zj = J(F_HZ);                            \
	T w = wj * I(F_HW) + xj * I(F_HX) + yj * I(F_HY) + zj * I(F_HZ);                     \
	T x = wj * I(F_HX) - xj * I(F_HW) - yj * I(F_HZ) + zj * I(F_HY);                     \
	T y = wj * I(F_HY) + xj * I(F_HZ) - yj * I(F_HW) - zj * I(F_HX);                     \
	T z = wj * I(F_HZ) - xj * I(F_HY) + yj * I(F_HX) - zj * I(F_HW);                     \
	T aw = ABS(w), n2 = x * x + y * y + z * z;                                            \
	M small = CMP(>, aw, sc->fc_small) | CMP(==, n2, 0.0f);                              \
	M half = ~small & CMP(<, aw, sc->fc_half);                                           \
	M pre = ~small & ~half;                                                               \
	T sa = SQRT(n2);                                                                      \
	M fang = pre & 0, fd = pre & 0, ffr = pre & 0, kept = pre;                            \
	if (sc->gate) {                                                                       \
		T cx = I(F_HY) * zj - I(F_HZ) * yj, cy = I(F_HZ) * xj - I(F_HX) * zj;         \
		T cz = I(F_HX) * yj - I(F_HY) * xj;                                           \
		T ax = x - 2.0f * cx, ay = y - 2.0f * cy, az = z - 2.0f * cz;                 \
		T na = (I(F_HTX) - J(F_HTX)) * ax + (I(F_HTY) - J(F_HTY)) * ay +               \
		       (I(F_HTZ) - J(F_HTZ)) * az;                                            \
		T da = na / SEL(pre, sa, one);                                                \
		da = SEL(CMP(<, w, 0.0f), -da, da);                                           \
		T ewj = J(F_EW), exj = J(F_EX), eyj = J(F_EY), ezj = J(F_EZ);                 \
		T bw = ewj * I(F_EW) + exj * I(F_EX) + eyj * I(F_EY) + ezj * I(F_EZ);         \
		T bx = -ewj * I(F_EX) + exj * I(F_EW) - eyj * I(F_EZ) + ezj * I(F_EY);        \
		T by = -ewj * I(F_EY) + exj * I(F_EZ) + eyj * I(F_EW) - ezj * I(F_EX);        \
		T bz = -ewj * I(F_EZ) - exj * I(F_EY) + eyj * I(F_EX) + ezj * I(F_EW);        \
		T sb = SQRT(bx * bx + by * by + bz * bz), wb = ABS(bw);                       \
		T nb = (J(F_ETX) - I(F_ETX)) * bx + (J(F_ETY) - I(F_ETY)) * by +               \
		       (J(F_ETZ) - I(F_ETZ)) * bz;                                            \
		M bpos = CMP(>, sb, 0.0f);                                                    \
		T db = SEL(bpos, nb / SEL(bpos, sb, one), zero);                              \
		db = SEL(CMP(<, bw, 0.0f), -db, db);                                          \
		T yy = sa * wb - aw * sb, xx = aw * wb + sa * sb;                             \
		M angok = (sc->lo_any ? ALLSET : CMP(>=, yy, xx * sc->ft_lo)) &               \
			  (sc->hi_any ? ALLSET : CMP(<=, yy, xx * sc->ft_hi));                \
		M dok = CMP(<=, ABS(da - db - sc->fd_center), sc->fd_tol);                    \
		M drop = DROPJ | sc->dropm[i];                                                \
		fang = pre & ~angok;                                                          \
		fd = pre & angok & ~dok;                                                      \
		ffr = pre & angok & dok & drop;                                               \
		kept = pre & angok & dok & ~drop;                                             \
	}                                                                                     \
	T f = SEL(CMP(<, w, 0.0f), -one, one) / SEL(pre, sa, one);                            \
	f = SEL(CMP(<, z * f, 0.0f), -f, f);                                                  \
	T ox = x * f, oy = y * f, oz = z * f;

/* ec_scan_row's vector loop, W lanes of types T (float) and M (mask), with the lane
 * helpers of CLASSIFY (J, I, DROPJ defined by the caller) and SPLAT: the motions (i, j)
 * from j on while W fit below j1, the kept ones appended at out[k], the classes added
 * to count[]; j and k are advanced. */
#define ROW_LOOP(W, T, M, SPLAT, ABS, SQRT, SEL, POPC)                                         \
	do {                                                                                  \
		const T one = SPLAT(1.0f), zero = SPLAT(0.0f);                                 \
		const M nil = {0}, allset = ~nil;                                             \
		M nsm = nil, nhf = nil, nan = nil, nd = nil, nfr = nil;                        \
		uint32_t jstart = j;                                                          \
		for (; j + W <= j1; j += W) {                                                 \
			CLASSIFY(T, M, ABS, SQRT, SEL, V_CMP, allset)                        \
			nsm += small;                                                         \
			nhf += half;                                                          \
			nan += fang;                                                          \
			nd += fd;                                                             \
			nfr += ffr;                                                           \
			for (int q = 0; q < W; q++)                                           \
				if (kept[q]) {                                                \
					struct ec_motion *m = &out[k++];                      \
					m->i = (uint16_t)i;                                   \
					m->j = (uint16_t)(j + (uint32_t)q);                   \
					m->axis[0] = ox[q];                                   \
					m->axis[1] = oy[q];                                   \
					m->axis[2] = oz[q];                                   \
					m->angle_rad = want_angle ? (float)(2.0 * atan2((double)sa[q], (double)aw[q])) \
								  : 0.0f;                     \
				}                                                             \
		}                                                                             \
		count[EC_SCAN_SMALL_ANGLE] += POPC(nsm);                                      \
		count[EC_SCAN_NEAR_HALF_TURN] += POPC(nhf);                                   \
		count[EC_SCAN_ANGLE] += POPC(nan);                                            \
		count[EC_SCAN_D] += POPC(nd);                                                 \
		count[EC_SCAN_FRAME] += POPC(nfr);                                            \
		count[EC_SCAN_KEPT] += (j - jstart) - POPC(nsm + nhf + nan + nd + nfr);       \
	} while (0)

/* one motion, scalar float; returns its class and, when kept and m != NULL, *m */
static enum ec_scan_class classify_f(const struct ec_scan *sc, uint32_t i, uint32_t j, int want_angle,
				     struct ec_motion *m)
{
	const float one = 1.0f, zero = 0.0f;
#define J(k) (sc->f[k][j])
#define I(k) (sc->f[k][i])
#define DROPJ (sc->dropm[j])
	CLASSIFY(float, int32_t, s_abs, s_sqrt, s_sel, S_CMP, -1)
#undef J
#undef I
#undef DROPJ
	(void)zero;
	if (small)
		return EC_SCAN_SMALL_ANGLE;
	if (half)
		return EC_SCAN_NEAR_HALF_TURN;
	if (fang)
		return EC_SCAN_ANGLE;
	if (fd)
		return EC_SCAN_D;
	if (ffr)
		return EC_SCAN_FRAME;
	(void)kept;
	if (m) {
		m->i = (uint16_t)i;
		m->j = (uint16_t)j;
		m->axis[0] = ox;
		m->axis[1] = oy;
		m->axis[2] = oz;
		m->angle_rad = want_angle ? (float)(2.0 * atan2((double)sa, (double)aw)) : 0.0f;
	}
	return EC_SCAN_KEPT;
}

static inline uint32_t popc4(v4i m)
{
	return (uint32_t)(-(m[0] + m[1] + m[2] + m[3]));
}

enum ec_scan_class ec_scan_pair(const struct ec_scan *sc, uint32_t i, uint32_t j, struct ec_motion *m)
{
	if (i > j) {
		uint32_t t = i;
		i = j;
		j = t;
	}
	return classify_f(sc, i, j, 1, m);
}

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
/* Eight motions per AVX2 register where the CPU has it (chosen at run time): the same
 * CLASSIFY text on 8-lane vectors, i.e. the same float operations lane by lane (add,
 * mul, div, sqrt, compare; no fused multiply-add: ISO C mode leaves contraction off), so
 * the classes and axes are those of the 4-lane loop and of ec_scan_pair. */
#include <immintrin.h>
#define SCAN_AVX2 1
#define AVX2 __attribute__((target("avx2")))
typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

AVX2 static inline v8f ld8(const float *p)
{
	v8f v;
	memcpy(&v, p, sizeof v);
	return v;
}

AVX2 static inline v8i ld8i(const int32_t *p)
{
	v8i v;
	memcpy(&v, p, sizeof v);
	return v;
}

AVX2 static inline v8f splat8(float x)
{
	v8f v = {x, x, x, x, x, x, x, x};
	return v;
}

AVX2 static inline v8f v8_abs(v8f a) { return (v8f)((v8i)a & 0x7fffffff); }
AVX2 static inline v8f v8_sel(v8i m, v8f a, v8f b) { return (v8f)(((v8i)a & m) | ((v8i)b & ~m)); }
AVX2 static inline v8f v8_sqrt(v8f a) { return (v8f)_mm256_sqrt_ps((__m256)a); }

AVX2 static inline uint32_t popc8(v8i m)
{
	return (uint32_t)(-(m[0] + m[1] + m[2] + m[3] + m[4] + m[5] + m[6] + m[7]));
}

/* ec_scan_row's vector loop for j = *jp .. while 8 fit below j1: the kept motions
 * appended at out[*kp], the classes counted; *jp and *kp advanced. */
AVX2 static void scan_row8(const struct ec_scan *sc, uint32_t i, uint32_t *jp, uint32_t j1, int want_angle,
			   struct ec_motion *out, uint32_t *kp, uint32_t count[EC_SCAN_N_CLASSES])
{
	uint32_t k = *kp, j = *jp;
#define J(c) (ld8(sc->f[c] + j))
#define I(c) (splat8(sc->f[c][i]))
#define DROPJ (ld8i(sc->dropm + j))
	ROW_LOOP(8, v8f, v8i, splat8, v8_abs, v8_sqrt, v8_sel, popc8);
#undef J
#undef I
#undef DROPJ
	*jp = j;
	*kp = k;
}
#endif

uint32_t ec_scan_row(const struct ec_scan *sc, uint32_t i, uint32_t j0, uint32_t j1, int want_angle,
		     struct ec_motion *out, uint32_t count[EC_SCAN_N_CLASSES])
{
	uint32_t k = 0, j = j0;
#if defined(SCAN_AVX2)
	if (j1 - j0 >= 8 && __builtin_cpu_supports("avx2"))
		scan_row8(sc, i, &j, j1, want_angle, out, &k, count);
#endif
#define J(c) (ld4(sc->f[c] + j))
#define I(c) (splat4(sc->f[c][i]))
#define DROPJ (ld4i(sc->dropm + j))
	ROW_LOOP(4, v4f, v4i, splat4, v_abs, v_sqrt, v_sel, popc4);
#undef J
#undef I
#undef DROPJ
	for (; j < j1; j++) {
		enum ec_scan_class c = classify_f(sc, i, j, want_angle, &out[k]);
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
	for (uint32_t f = 0; f < N; f++) {
		const double *src[14] = {sc->hw, sc->hx, sc->hy, sc->hz, sc->htx, sc->hty, sc->htz,
					 sc->ew, sc->ex, sc->ey, sc->ez, sc->etx, sc->ety, sc->etz};
		for (int c = 0; c < 14; c++)
			sc->f[c][f] = (float)src[c][f];
	}
	memset(sc->drop, 0, N);
	memset(sc->dropm, 0, sizeof(sc->dropm[0]) * N);
	sc->fc_small = (float)sc->c_small;
	sc->fc_half = (float)sc->c_half;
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
	gate_tolerances(gate, sa, sd, ns, &r);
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
	sc->ft_lo = (float)sc->t_lo;
	sc->ft_hi = (float)sc->t_hi;
	sc->fd_center = (float)sc->d_center;
	sc->fd_tol = (float)sc->d_tol;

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
			sc->dropm[f] = sc->drop[f] ? -1 : 0;
			r.frames_dropped += sc->drop[f];
		}
	}
	if (rep)
		*rep = r;
	return EC_OK;
}
