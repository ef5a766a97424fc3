/*
 * vq_index.c — nearest codevector of an axis through a grid of cubes over the unit
 * sphere (vq.h, "assigning further axes"): per cube the codevector points that can be
 * nearest to some point of it, built coarse to fine.
 *
 * Why a list is complete: for p in the cube, m its centre and r its half diagonal,
 * |p - m| <= r. With c0 the point nearest m and c the point nearest p,
 * |m - c| <= |m - p| + |p - c| <= r + |p - c0| <= r + r + |m - c0|. So every point
 * with |m - c| > 2 r + |m - c0| is never nearest for the cube, and the list keeps the
 * rest. A child cube lies inside its parent, so its candidates are among the parent's
 * (the nearest point of any p in the child is in the parent's list), including the
 * point nearest the child's centre.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/vq.h"

#if defined(__SSE2__)
#include <xmmintrin.h>
#endif

#define G VQ_INDEX_G
#define GC (VQ_INDEX_G / 4)            /* coarse grid: 4 x 4 x 4 children per cube */
#define GT (VQ_INDEX_G / 16)           /* top grid */
#define HT (2.0 / GT)
#define H (2.0 / G)                    /* side of a fine cube */
#define HC (2.0 / GC)
#define WIDEN 2e-6                     /* radius widening: roundings at the faces */
#define SHELL 1e-5                     /* cubes within this of the unit sphere get a list */
#define UNIT_TOL 1e-6                  /* | |a|^2 - 1 | served by the index */
#define NONE UINT32_MAX

/* Whether the cube [x0, x0 + h] x [y0, ...] x [z0, ...] comes within SHELL of the unit sphere. */
static int meets_sphere(double x0, double y0, double z0, double h)
{
	double lo2 = 0, hi2 = 0;
	double c[3] = {x0, y0, z0};
	for (int k = 0; k < 3; k++) {
		double a = c[k], b = c[k] + h;
		double near = a > 0 ? a : b < 0 ? b : 0;
		double far = fabs(a) > fabs(b) ? fabs(a) : fabs(b);
		lo2 += near * near;
		hi2 += far * far;
	}
	return sqrt(lo2) <= 1.0 + SHELL && sqrt(hi2) >= 1.0 - SHELL;
}

/* The points of from[0 .. n-1] (all 2K points when from is NULL) that can be nearest for
 * the cube of corner (x0, y0, z0) and side h, appended to out at *used (cap entries),
 * sorted by distance from the cube's centre, with that distance minus the radius in lo
 * (when lo is not NULL). Returns their number, or NONE when they do not fit. */
static uint32_t cube_list(const struct vq_index *ix, const uint16_t *from, uint32_t n, double x0, double y0,
			  double z0, double h, uint16_t *out, float *lo, uint32_t *used, uint32_t cap)
{
	double mx = x0 + 0.5 * h, my = y0 + 0.5 * h, mz = z0 + 0.5 * h;
	double m2 = mx * mx + my * my + mz * mz;
	double r = 0.5 * h * sqrt(3.0) * (1 + 1e-9) + WIDEN;
	double best = -HUGE_VAL;
	for (uint32_t t = 0; t < n; t++) {
		uint32_t q = from ? from[t] : t;
		double d = mx * ix->px[q] + my * ix->py[q] + mz * ix->pz[q];
		best = d > best ? d : best;
	}
	double d02 = m2 + 1.0 - 2.0 * best;
	double d0 = sqrt(d02 > 0 ? d02 : 0) * (1 + 1e-9) + 1e-12;
	double lim = 2.0 * r + d0, lim2 = lim * lim * (1 + 1e-9) + 1e-12;
	uint32_t c = 0, base = *used;
	for (uint32_t t = 0; t < n; t++) {
		uint32_t q = from ? from[t] : t;
		double d2 = m2 + 1.0 - 2.0 * (mx * ix->px[q] + my * ix->py[q] + mz * ix->pz[q]);
		if (d2 > lim2)
			continue;
		if (base + c >= cap)
			return NONE;
		/* insertion by distance (lists are short) */
		float l = 0;
		if (lo) {
			/* negative for a point within r of the centre: clamping it to 0 would make
			 * lo + mp (vq_index_nearest) exceed the distance of an axis to it */
			double d = sqrt(d2 > 0 ? d2 : 0) - r;
			l = (float)(d * (d > 0 ? 1 - 1e-6 : 1 + 1e-6));
		}
		uint32_t k = c++;
		while (lo && k > 0 && lo[base + k - 1] > l) {
			out[base + k] = out[base + k - 1];
			lo[base + k] = lo[base + k - 1];
			k--;
		}
		out[base + k] = (uint16_t)q;
		if (lo)
			lo[base + k] = l;
	}
	*used += c;
	return c;
}

int vq_index_build(struct vq_index *ix, const struct vq_workspace *ws)
{
	if (!ix || !ws || ws->k < 1 || ws->k > VQ_MAX_CODEBOOK)
		return EC_EARG;
	uint32_t K = ws->k;
	ix->k = K;
	for (uint32_t j = 0; j < K; j++) {
		ix->px[2 * j] = ws->cw[j][0];
		ix->py[2 * j] = ws->cw[j][1];
		ix->pz[2 * j] = ws->cw[j][2];
		ix->px[2 * j + 1] = -ws->cw[j][0];
		ix->py[2 * j + 1] = -ws->cw[j][1];
		ix->pz[2 * j + 1] = -ws->cw[j][2];
	}
	for (uint32_t j = 0; j < K; j++)
		ix->hs2[j] = 4.0;
	for (uint32_t j = 0; j < K; j++) {
		const double *a = ws->cw[j];
		for (uint32_t k = j + 1; k < K; k++) {
			const double *b = ws->cw[k];
			double d2 = 2.0 - 2.0 * fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
			if (d2 < ix->hs2[j])
				ix->hs2[j] = d2;
			if (d2 < ix->hs2[k])
				ix->hs2[k] = d2;
		}
	}
	/* (d / 2)^2, rounded down */
	for (uint32_t j = 0; j < K; j++) {
		double h = 0.25 * ix->hs2[j] * (1 - 1e-9) - 1e-12;
		ix->hs2[j] = h > 0 ? h : 0;
	}
	for (uint32_t j = 0; j < K; j++)
		ix->best[j] = -1;
	memset(ix->dead, 0, sizeof(ix->dead));
	memset(ix->first_only, 0, sizeof(ix->first_only));
	ix->n_dead = 0;
	memset(ix->len, 0xff, sizeof(ix->len));
	memset(ix->clen, 0xff, sizeof(ix->clen));
	memset(ix->tlen, 0xff, sizeof(ix->tlen));
	ix->n_entries = ix->n_centries = ix->n_tentries = ix->n_built = ix->n_full = 0;
	return EC_OK;
}

/* Builds fine cube q (and its parent when needed). */
static void build_cube(struct vq_index *ix, uint32_t gx, uint32_t gy, uint32_t gz, uint32_t q)
{
	uint32_t np = 2 * ix->k;
	double x0 = -1.0 + gx * H, y0 = -1.0 + gy * H, z0 = gz * H;
	ix->n_built++;
	ix->len[q] = 0;
	if (!meets_sphere(x0, y0, z0, H)) {
		ix->n_full++;
		return;
	}
	uint32_t cx = gx / 4, cy = gy / 4, cz = gz / 4, p = (cz * GC + cy) * GC + cx;
	if (ix->clen[p] == 0xffff) {
		uint32_t tx = cx / 4, ty = cy / 4, tz = cz / 4, tp = (tz * GT + ty) * GT + tx;
		if (ix->tlen[tp] == 0xffff) {
			uint32_t tb = ix->n_tentries, got = NONE;
			ix->toff[tp] = tb;
			if (meets_sphere(-1.0 + tx * HT, -1.0 + ty * HT, tz * HT, HT))
				got = cube_list(ix, NULL, np, -1.0 + tx * HT, -1.0 + ty * HT, tz * HT, HT, ix->tentry, NULL,
						&ix->n_tentries, VQ_INDEX_ENTRIES / 4);
			if (got == NONE || got > 0xfffe) {
				ix->n_tentries = tb;
				got = 0;
			}
			ix->tlen[tp] = (uint16_t)got;
		}
		uint32_t before = ix->n_centries, got = NONE;
		ix->coff[p] = before;
		if (meets_sphere(-1.0 + cx * HC, -1.0 + cy * HC, cz * HC, HC)) {
			if (ix->tlen[tp] > 0)
				got = cube_list(ix, ix->tentry + ix->toff[tp], ix->tlen[tp], -1.0 + cx * HC, -1.0 + cy * HC,
						cz * HC, HC, ix->centry, NULL, &ix->n_centries, VQ_INDEX_ENTRIES);
			else
				got = cube_list(ix, NULL, np, -1.0 + cx * HC, -1.0 + cy * HC, cz * HC, HC, ix->centry,
						NULL, &ix->n_centries, VQ_INDEX_ENTRIES);
		}
		if (got == NONE || got > 0xfffe) {
			ix->n_centries = before;
			got = 0;
		}
		ix->clen[p] = (uint16_t)got;
	}
	uint32_t before = ix->n_entries, got;
	if (ix->clen[p] > 0)
		got = cube_list(ix, ix->centry + ix->coff[p], ix->clen[p], x0, y0, z0, H, ix->entry, ix->lo,
				&ix->n_entries, VQ_INDEX_ENTRIES);
	else
		got = cube_list(ix, NULL, np, x0, y0, z0, H, ix->entry, ix->lo, &ix->n_entries, VQ_INDEX_ENTRIES);
	if (got == NONE || got > 0xfffe) {
		ix->n_entries = before;
		ix->n_full++;
		return;
	}
	ix->off[q] = before;
	ix->len[q] = (uint16_t)got;
}

/* The fine cube of unit axis (x, y, z), z >= 0 (vq_index_nearest's arithmetic): its
 * index, and its coordinates in g[]. */
static uint32_t fine_cube(double x, double y, double z, int g[3])
{
	int gx = (int)((x + 1.0) * (G / 2)), gy = (int)((y + 1.0) * (G / 2)), gz = (int)(z * (G / 2));
	gx = gx < 0 ? 0 : gx > G - 1 ? G - 1 : gx;
	gy = gy < 0 ? 0 : gy > G - 1 ? G - 1 : gy;
	gz = gz > G / 2 - 1 ? G / 2 - 1 : gz;
	g[0] = gx;
	g[1] = gy;
	g[2] = gz;
	return ((uint32_t)gz * G + (uint32_t)gy) * G + (uint32_t)gx;
}

/* The point (of the 2K) nearest the axis (x, y, z), z >= 0, |a|^2 = n2: from the list of
 * fine cube q at g[] (built here on first use) when unit, the axis lying in that cube
 * or within WIDEN of it; else by the scan of all points. Its dot product into *dot. */
static uint32_t nearest_point(struct vq_index *ix, double x, double y, double z, double n2, int unit, uint32_t q,
			      const int g[3], double *dot)
{
	uint32_t b = 0, e = 0;
	double mp = 0;
	if (unit) {
		if (ix->len[q] == 0xffff)
			build_cube(ix, (uint32_t)g[0], (uint32_t)g[1], (uint32_t)g[2], q);
		b = ix->off[q];
		e = b + ix->len[q];
		/* |p - m|, m the cube's centre: lo[] holds |m - c| - r, so |m - c| - |p - m| is
		 * lo + (r - |p - m|) */
		double ux = x - (-1.0 + (g[0] + 0.5) * H), uy = y - (-1.0 + (g[1] + 0.5) * H), uz = z - (g[2] + 0.5) * H;
		double r = 0.5 * H * sqrt(3.0) * (1 + 1e-9) + WIDEN;
		mp = r - sqrt(ux * ux + uy * uy + uz * uz) * (1 + 1e-9) - 1e-12;
		mp = mp > 0 ? mp : 0;
	}
	uint32_t bp = 0;
	double bd = -HUGE_VAL;
	if (e > b) {
		/* by distance from the centre: stop once no later entry can be nearer than the
		 * best, |m - c| - r > |p - best| (squared, widened) */
		for (uint32_t t = b; t < e; t++) {
			double l = ix->lo[t] + mp;
			if (t > b && l > 0 && l * l > (n2 + 1.0 - 2.0 * bd) * (1 + 1e-9) + 1e-12)
				break;
			uint32_t p = ix->entry[t];
			double d = x * ix->px[p] + y * ix->py[p] + z * ix->pz[p];
			if (d > bd || (d == bd && p < bp)) {
				bd = d;
				bp = p;
			}
		}
	} else {
		for (uint32_t p = 0; p < 2 * ix->k; p++) {
			double d = x * ix->px[p] + y * ix->py[p] + z * ix->pz[p];
			if (d > bd) {
				bd = d;
				bp = p;
			}
		}
	}
	*dot = bd;
	return bp;
}

/* The axis flipped to z >= 0 (a and -a are one axis), |a|^2 into *n2 and, when it is
 * unit (returned), its fine cube into *q and g[] (else *q = 0). */
static int axis_cube(double *x, double *y, double *z, double *n2, uint32_t *q, int g[3])
{
	if (*z < 0) {
		*x = -*x;
		*y = -*y;
		*z = -*z;
	}
	*n2 = *x * *x + *y * *y + *z * *z;
	int unit = fabs(*n2 - 1.0) <= UNIT_TOL;
	g[0] = g[1] = g[2] = 0;
	*q = unit ? fine_cube(*x, *y, *z, g) : 0;
	return unit;
}

uint32_t vq_index_nearest(struct vq_index *ix, double x, double y, double z, double *dot)
{
	double n2, bd;
	int g[3];
	uint32_t q;
	int unit = axis_cube(&x, &y, &z, &n2, &q, g);
	uint32_t bp = nearest_point(ix, x, y, z, n2, unit, q, g, &bd);
	if (dot)
		*dot = bd;
	return bp >> 1;
}

/* Whether the hint answers: |a - c|^2 for the sign of c nearer a (|a|^2 = n2) below
 * the squared half separation of c, so every other codevector is farther (triangle
 * inequality), strictly; |a . c| into *dot. */
static int hint_holds(const struct vq_index *ix, double x, double y, double z, double n2, uint32_t hint, double *dot)
{
	if (hint >= ix->k)
		return 0;
	double d = fabs(x * ix->px[2 * hint] + y * ix->py[2 * hint] + z * ix->pz[2 * hint]);
	*dot = d;
	return (n2 + 1.0 - 2.0 * d) * (1 + 1e-9) + 1e-12 < ix->hs2[hint];
}

uint32_t vq_index_nearest_hint(struct vq_index *ix, double x, double y, double z, uint32_t hint, double *dot)
{
	double d;
	if (hint_holds(ix, x, y, z, x * x + y * y + z * z, hint, &d)) {
		if (dot)
			*dot = d;
		return hint;
	}
	return vq_index_nearest(ix, x, y, z, dot);
}

/* How far no axis in built fine cube q can raise the best of a point of its list
 * (vq_index_offer): for an axis p of the cube (|p|^2 <= 1 + UNIT_TOL, |p - m| <= r) and
 * a listed point P, |p - P| >= |m - P| - r >= lo (the entry's lower bound), so
 * p . P = (|p|^2 + |P|^2 - |p - P|^2) / 2 <= (2 + UNIT_TOL - lo^2) / 2, which must not
 * exceed best (1e-12 covers |P|^2's rounding). Returns 2 when that holds for every
 * entry (dead), 1 when for every entry but the first (the point nearest the centre,
 * mostly the codevector whose cell holds the cube: its own test is one dot product per
 * axis), else 0. A cube without a list (len 0: all points scanned) stays 0. */
static int entry_done(const struct vq_index *ix, uint32_t t)
{
	double l = ix->lo[t];
	return l > 0 && 0.5 * (2.0 + UNIT_TOL - l * l) + 1e-12 <= ix->best[ix->entry[t] >> 1];
}

static int cube_state(const struct vq_index *ix, uint32_t q)
{
	uint32_t b = ix->off[q], e = b + ix->len[q];
	if (ix->len[q] == 0xffff || e == b)
		return 0;
	for (uint32_t t = b + 1; t < e; t++)
		if (!entry_done(ix, t))
			return 0;
	return entry_done(ix, b) ? 2 : 1;
}

#define BIT_SET(m, q) ((m)[(q) >> 3] & (1u << ((q) & 7)))

/* vq_index_offer for an axis flipped to z >= 0 with |a|^2 = n2 and, when unit, its
 * cube q at g[] (alive). */
static uint32_t offer(struct vq_index *ix, double x, double y, double z, double n2, int unit, uint32_t q,
		      const int g[3], uint32_t *hint)
{
	double dot;
	uint32_t c;
	if (hint_holds(ix, x, y, z, n2, *hint, &dot)) {
		c = *hint;   /* (a cube not built yet stays alive) */
	} else {
		c = nearest_point(ix, x, y, z, n2, unit, q, g, &dot) >> 1;
	}
	*hint = c;
	if (dot > ix->best[c]) {
		ix->best[c] = dot;
		return c;
	}
	int st = unit ? cube_state(ix, q) : 0;
	if (st == 2) {
		ix->dead[q >> 3] |= (uint8_t)(1u << (q & 7));
		ix->n_dead++;
	} else if (st == 1) {
		ix->first_only[q >> 3] |= (uint8_t)(1u << (q & 7));
	}
	return VQ_INDEX_NONE;
}

/* Whether live cube q is marked first-only and the axis (z >= 0) cannot raise the best
 * of that first entry: then it raises nothing. */
static inline int first_only_skip(const struct vq_index *ix, uint32_t q, double x, double y, double z)
{
	if (!BIT_SET(ix->first_only, q))
		return 0;
	uint32_t p = ix->entry[ix->off[q]];
	return x * ix->px[p] + y * ix->py[p] + z * ix->pz[p] <= ix->best[p >> 1];
}

uint32_t vq_index_offer(struct vq_index *ix, double x, double y, double z, uint32_t *hint)
{
	double n2;
	int g[3];
	uint32_t q;
	int unit = axis_cube(&x, &y, &z, &n2, &q, g);
	if (unit && (BIT_SET(ix->dead, q) || first_only_skip(ix, q, x, y, z)))
		return VQ_INDEX_NONE;
	return offer(ix, x, y, z, n2, unit, q, g, hint);
}

/* The axis k of offer_axes with its cube q (valid when fu, the float unit test, held;
 * then q is not dead): the first-only test, then offer(); a raise appended to at[],
 * cell[]. */
static void offer_one(struct vq_index *ix, const float *a, int fu, uint32_t q, uint32_t k, uint32_t *hint,
		      uint32_t *at, uint32_t *cell, uint32_t *nr)
{
	double x = a[0], y = a[1], z = a[2];
	uint32_t c;
	if (fu) {   /* q is not dead */
		if (z < 0) {
			x = -x;
			y = -y;
			z = -z;
		}
		if (first_only_skip(ix, q, x, y, z))
			return;
		int g[3] = {(int)(q % G), (int)(q / G % G), (int)(q / (G * G))};
		c = offer(ix, x, y, z, x * x + y * y + z * z, 1, q, g, hint);
	} else {
		c = vq_index_offer(ix, x, y, z, hint);
	}
	if (c != VQ_INDEX_NONE) {
		at[*nr] = k;
		cell[(*nr)++] = c;
	}
}

typedef float v4f __attribute__((vector_size(16)));
typedef int32_t v4i __attribute__((vector_size(16)));

static inline v4f vsel(v4i m, v4f a, v4f b)   /* m ? a : b, lane by lane */
{
	return (v4f)(((v4i)a & m) | ((v4i)b & ~m));
}

/* The cubes of four axes (lane l: x[l], y[l], z[l]) in float, with the unit test in
 * fu[]: a face rounded the other way puts the axis within 1e-7 of the cube, which the
 * radius' widening (WIDEN) covers, and |n2 - 1| <= UNIT_TOL_F in float implies
 * |a|^2 within UNIT_TOL of 1 (the float sum of squares is off by less than 3e-7). */
#define UNIT_TOL_F 5e-7f
static inline void cubes4(v4f *px, v4f *py, v4f *pz, v4i *q, v4i *fu)
{
	v4f x = *px, y = *py, z = *pz;
	const v4f one = {1, 1, 1, 1}, half_g = {G / 2, G / 2, G / 2, G / 2};
	const v4f top = {G - 1, G - 1, G - 1, G - 1}, ztop = {G / 2 - 1, G / 2 - 1, G / 2 - 1, G / 2 - 1};
	const v4i sign = {INT32_MIN, INT32_MIN, INT32_MIN, INT32_MIN};
	v4i flip = (z < 0) & sign;   /* negated when z < 0, as vq_index_offer */
	x = (v4f)((v4i)x ^ flip);
	y = (v4f)((v4i)y ^ flip);
	z = (v4f)((v4i)z ^ flip);
	*px = x, *py = y, *pz = z;
	v4f n2 = x * x + y * y + z * z;
	*fu = (n2 >= 1.0f - UNIT_TOL_F) & (n2 <= 1.0f + UNIT_TOL_F);
	v4f fx = (x + one) * half_g, fy = (y + one) * half_g, fz = z * half_g;
#if defined(__SSE2__)
	fx = (v4f)_mm_min_ps((__m128)fx, (__m128)top);
	fy = (v4f)_mm_min_ps((__m128)fy, (__m128)top);
	fz = (v4f)_mm_min_ps((__m128)fz, (__m128)ztop);
#else
	fx = vsel(fx < top, fx, top);
	fy = vsel(fy < top, fy, top);
	fz = vsel(fz < ztop, fz, ztop);
#endif
	v4i gx = __builtin_convertvector(fx, v4i), gy = __builtin_convertvector(fy, v4i);
	v4i gz = __builtin_convertvector(fz, v4i);
	*q = (gz * G + gy) * G + gx;
}

uint32_t vq_index_offer_axes(struct vq_index *ix, const float *axes, size_t stride_bytes, uint32_t n,
			     uint32_t *hint, uint32_t *at, uint32_t *cell)
{
	size_t st = stride_bytes / sizeof(float);
	uint32_t nr = 0, k = 0;
	for (; k + 4 <= n; k += 4) {
		const float *a0 = axes + (size_t)k * st, *a1 = a0 + st, *a2 = a1 + st, *a3 = a2 + st;
		v4f x = {a0[0], a1[0], a2[0], a3[0]}, y = {a0[1], a1[1], a2[1], a3[1]};
		v4f z = {a0[2], a1[2], a2[2], a3[2]};
		v4i q, fu;
		cubes4(&x, &y, &z, &q, &fu);
		const float *al[4] = {a0, a1, a2, a3};
		for (uint32_t l = 0; l < 4; l++) {
			uint32_t ql = (uint32_t)q[l];
			if (fu[l]) {
				if (BIT_SET(ix->dead, ql))
					continue;
				if (first_only_skip(ix, ql, x[l], y[l], z[l]))   /* offer_one's test, inline */
					continue;
			}
			offer_one(ix, al[l], fu[l] != 0, ql, k + l, hint, at, cell, &nr);
		}
	}
	for (; k < n; k++) {
		const float *a = axes + (size_t)k * st;
		v4f x = {a[0], 0, 0, 0}, y = {a[1], 0, 0, 0}, z = {a[2], 0, 0, 0};
		v4i q, fu;
		cubes4(&x, &y, &z, &q, &fu);
		if (!fu[0] || !BIT_SET(ix->dead, (uint32_t)q[0]))
			offer_one(ix, a, fu[0] != 0, (uint32_t)q[0], k, hint, at, cell, &nr);
	}
	return nr;
}
