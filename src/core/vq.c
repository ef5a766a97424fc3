/*
 * vq.c — LBG training of rotation axes (vq.h): the schedule of stages, the centroid
 * step, the splits and the selection of one axis per cell. The nearest-codevector
 * assignment, with its bounds and the slot layout, is vq_assign.c; the spatial index
 * that assigns further axes to a trained codebook is vq_index.c.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/vq.h"
#include "cancel_internal.h"
#include "vq_internal.h"

void vq_opts_default(struct vq_opts *o)
{
	if (!o)
		return;
	o->codebook_size = VQ_DEFAULT_CODEBOOK;
	o->epsilon = VQ_DEFAULT_EPSILON;
	o->epsilon_split = VQ_DEFAULT_EPSILON_SPLIT;
	o->max_iter = VQ_DEFAULT_MAX_ITER;
	o->seed = 1;
	o->brute_force = 0;
	o->split_random = 0;
	o->cancel = NULL;
}

/* splitmix64 (Steele, Lea, Flood 2014): a full-period 64-bit generator, enough for
 * split directions and identical on every platform. */
static uint64_t rng_next(uint64_t *s)
{
	uint64_t z = (*s += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

static double rng_uniform(uint64_t *s)   /* [0, 1) */
{
	return (double)(rng_next(s) >> 11) * 0x1.0p-53;
}


static float *take_f(unsigned char **p, size_t n)
{
	float *r = (float *)(void *)*p;
	*p += VQ_ALIGN16(4 * n);
	return r;
}

static uint32_t *take_u32(unsigned char **p, size_t n)
{
	uint32_t *r = (uint32_t *)(void *)*p;
	*p += VQ_ALIGN16(4 * n);
	return r;
}

static uint16_t *take_u16(unsigned char **p, size_t n)
{
	uint16_t *r = (uint16_t *)(void *)*p;
	*p += VQ_ALIGN16(2 * n);
	return r;
}

int vq_workspace_init(struct vq_workspace *ws, void *storage, size_t bytes)
{
	if (!ws || !storage || bytes < VQ_STORAGE_BYTES(1))
		return EC_EARG;
	/* the most axes that fit: the storage grows with n, so a binary search */
	size_t lo = 1, hi = VQ_MAX_POINTS;
	while (lo < hi) {
		size_t mid = lo + (hi - lo + 1) / 2;
		if (VQ_STORAGE_BYTES(mid) <= bytes)
			lo = mid;
		else
			hi = mid - 1;
	}
	size_t n = lo, slots = VQ_SLOTS(n);
	unsigned char *p = (unsigned char *)storage;
	p += (16 - ((uintptr_t)p & 15)) & 15;
	ws->px = take_f(&p, slots);
	ws->py = take_f(&p, slots);
	ws->pz = take_f(&p, slots);
	ws->lb = take_f(&p, slots);
	ws->l2 = take_f(&p, slots);
	ws->sid = take_u32(&p, slots);
	ws->scratch = take_u32(&p, VQ_SCRATCH(n));
	ws->slot_of = take_u32(&p, n);
	ws->move_id = take_u32(&p, n);
	(void)take_u32(&p, n);   /* spare: keeps the 16-bit arrays last */
	ws->scell = take_u16(&p, slots);
	ws->sj2 = take_u16(&p, slots);
	ws->cell = take_u16(&p, n);
	ws->move_to = take_u16(&p, n);
	ws->cap = (uint32_t)n;
	return EC_OK;
}

static double update(struct vq_workspace *ws)
{
	double sabs = 0;
	for (uint32_t j = 0; j < ws->k; j++) {
		double *s = ws->sum[j];
		double ns = sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]);
		ws->delta[j] = 0;
		if (ws->cnt[j] == 0 || !(ns > TINY_SUM)) {
			/* keep cw[j]; its share of the distortion is cnt - 2 S . c (+ sum |p|^2) */
			const double *c = ws->cw[j];
			sabs += s[0] * c[0] + s[1] * c[1] + s[2] * c[2];
			continue;
		}
		double c[3] = {s[0] / ns, s[1] / ns, s[2] / ns};
		ws->delta[j] = dist3(c, ws->cw[j]) * (1 + 1e-12) + 1e-15;
		memcpy(ws->cw[j], c, sizeof(c));
		sabs += ns;
	}
	double D = ws->p2 + (double)ws->n - 2.0 * sabs;
	return D > 0 ? D : 0;
}

static void record(struct vq_workspace *ws, double D)
{
	if (ws->n_history < VQ_MAX_HISTORY) {
		ws->history[ws->n_history] = D / ws->n;
		ws->history_k[ws->n_history] = ws->k;
		ws->n_history++;
	}
}

/* ---- splitting -------------------------------------------------------------------- */

/* A unit vector orthogonal to unit c, in a direction drawn from the generator. */
static void tangent(uint64_t *rng, const double c[3], double t[3])
{
	for (int tries = 0; tries < 64; tries++) {
		double r[3] = {2 * rng_uniform(rng) - 1, 2 * rng_uniform(rng) - 1,
			       2 * rng_uniform(rng) - 1};
		double rc = r[0] * c[0] + r[1] * c[1] + r[2] * c[2];
		t[0] = r[0] - rc * c[0];
		t[1] = r[1] - rc * c[1];
		t[2] = r[2] - rc * c[2];
		double nt = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
		if (nt > 0.1) {
			t[0] /= nt;
			t[1] /= nt;
			t[2] /= nt;
			return;
		}
	}
	/* practically unreachable (probability < 1e-40): any fixed orthogonal direction */
	double e[3] = {fabs(c[0]) < 0.5 ? 1.0 : 0.0, fabs(c[0]) < 0.5 ? 0.0 : 1.0, 0.0};
	t[0] = c[1] * e[2] - c[2] * e[1];
	t[1] = c[2] * e[0] - c[0] * e[2];
	t[2] = c[0] * e[1] - c[1] * e[0];
	normalize3(t);
}

/*
 * The principal split direction of a cell: the direction of largest spread of its axes
 * in the tangent plane at c. m holds the second moments sum p p^T of the cnt
 * sign-aligned axes (xx yy zz xy xz yz); c is their normalized sum, so the projection
 * P M P (P = I - c c^T) is the scatter about the centroid in the tangent plane, and
 * power iteration from the random tangent t converges to its largest eigenvector (the
 * seed still picks the start, hence the children's order). On return t is that unit
 * direction and the offset PCA_FRAC times the rms spread along it (for a normal
 * spread, the centroids of the two halves lie at 0.8 sigma), clamped like the random
 * one; a cell without spread keeps t and off.
 */
static double principal(const double m[6], uint32_t cnt, const double c[3], double t[3], double off)
{
	double S[3][3] = {{m[0], m[3], m[4]}, {m[3], m[1], m[5]}, {m[4], m[5], m[2]}};
	double v[3] = {t[0], t[1], t[2]}, lam = 0;
	for (int it = 0; it < PCA_ITER; it++) {
		double w[3];
		for (int r = 0; r < 3; r++)
			w[r] = S[r][0] * v[0] + S[r][1] * v[1] + S[r][2] * v[2];
		double wc = w[0] * c[0] + w[1] * c[1] + w[2] * c[2];
		for (int r = 0; r < 3; r++)
			w[r] -= wc * c[r];
		double nw = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
		if (!(nw > 1e-300))
			return off;
		lam = nw;
		for (int r = 0; r < 3; r++)
			v[r] = w[r] / nw;
	}
	memcpy(t, v, sizeof(v));
	double sg = sqrt(lam / cnt);
	double o = PCA_FRAC * sg;
	return o < SPLIT_MIN ? SPLIT_MIN : o > SPLIT_MAX ? SPLIT_MAX : o;
}

/*
 * Splits the newk - K cells of largest distortion (the codevectors are the centroids of
 * the last update, whose deltas are still pending), then regroups the slots. Bounds
 * stay valid: children move by at most maxdisp from the parent, and the axes of split
 * cells get exact distances to both children.
 */
static void split(struct vq_workspace *ws, uint32_t newk, int split_random)
{
	uint32_t K = ws->k, nsplit = newk - K;
	double *cd = ws->cell_d;
	uint32_t *child = ws->rank;   /* child[j]: index of j's second child, or EMPTY */

	memset(ws->mom, 0, sizeof(ws->mom[0]) * K);
	for (uint32_t j = 0; j < K; j++)
		cd[j] = 0;
	FOR_SLOTS(ws, s, {
		uint32_t a = ws->scell[s];
		double d2 = snorm2(ws, s) + 1.0 - 2.0 * fabs(sdot(ws, s, ws->cw[a]));
		cd[a] += d2 > 0 ? d2 : 0;
		double x = ws->px[s], y = ws->py[s], z = ws->pz[s];
		double *m = ws->mom[a];
		m[0] += x * x;
		m[1] += y * y;
		m[2] += z * z;
		m[3] += x * y;
		m[4] += x * z;
		m[5] += y * z;
	});
	/* choose the nsplit largest (ties: lower index) by repeated selection: at most
	 * 1024^2 / 4 comparisons, once per stage */
	for (uint32_t j = 0; j < K; j++)
		child[j] = nsplit == K ? 0 : EMPTY;
	for (uint32_t r = 0; nsplit < K && r < nsplit; r++) {
		uint32_t bj = EMPTY;
		for (uint32_t j = 0; j < K; j++)
			if (child[j] == EMPTY && (bj == EMPTY || cd[j] > cd[bj]))
				bj = j;
		child[bj] = 0;
	}
	double maxdisp = 0;
	uint32_t next = K;
	for (uint32_t j = 0; j < K; j++) {
		if (child[j] == EMPTY)
			continue;
		child[j] = next++;
		double rms = ws->cnt[j] ? sqrt(cd[j] / ws->cnt[j]) : 0;
		double off = SPLIT_FRAC * rms;
		off = off < SPLIT_MIN ? SPLIT_MIN : off > SPLIT_MAX ? SPLIT_MAX : off;
		double t[3], *c = ws->cw[j];
		tangent(&ws->rng, c, t);
		if (!split_random && ws->cnt[j] > 1)
			off = principal(ws->mom[j], ws->cnt[j], c, t, off);
		double c1[3] = {c[0] + off * t[0], c[1] + off * t[1], c[2] + off * t[2]};
		double c2[3] = {c[0] - off * t[0], c[1] - off * t[1], c[2] - off * t[2]};
		normalize3(c1);
		normalize3(c2);
		double m1 = dist3(c1, c), m2 = dist3(c2, c);
		maxdisp = m1 > maxdisp ? m1 : maxdisp;
		maxdisp = m2 > maxdisp ? m2 : maxdisp;
		memcpy(ws->cw[child[j]], c2, sizeof(c2));
		memcpy(ws->cw[j], c1, sizeof(c1));
		ws->half_sep[child[j]] = ws->half_sep[j];   /* only sizes the first neighbourhoods */
	}
	maxdisp = maxdisp * (1 + 1e-12) + 1e-15;

	/* pending deltas of the last update: every other codevector moved by at most the
	 * largest of them (excluding the own one), then by at most maxdisp */
	double d1 = 0, d2 = 0;
	uint32_t j1 = EMPTY;
	for (uint32_t j = 0; j < K; j++) {
		double d = ws->delta[j];
		if (d > d1) {
			d2 = d1;
			d1 = d;
			j1 = j;
		} else if (d > d2) {
			d2 = d;
		}
	}
	FOR_SLOTS(ws, s, {
		uint32_t a = ws->scell[s];
		/* every codevector but the own one (and its children) moved by at most
		 * (a == j1 ? d2 : d1) + maxdisp; the runner-up and its children join the rest */
		double mv = (a == j1 ? d2 : d1) + maxdisp;
		double l3 = (double)ws->lb[s] - mv, l2 = (double)ws->l2[s] - mv;
		double l = l2 < l3 ? l2 : l3;
		if (child[a] == EMPTY) {
			ws->lb[s] = dn_f(l);
			ws->sj2[s] = (uint16_t)a;
			ws->l2[s] = (float)FAR;
		} else {
			uint32_t ch = child[a];
			double t1 = sdot(ws, s, ws->cw[a]), t2 = sdot(ws, s, ws->cw[ch]);
			double a1 = fabs(t1), a2 = fabs(t2), pp = snorm2(ws, s);
			uint32_t b = a2 > a1 ? ch : a;   /* tie: the lower index, a */
			double tb = b == a ? t1 : t2, ao = b == a ? a2 : a1;
			if (tb < 0)
				negate_slot(ws, s);
			ws->scell[s] = (uint16_t)b;
			ws->lb[s] = dn_f(l);
			ws->sj2[s] = (uint16_t)(b == a ? ch : a);   /* the sibling */
			ws->l2[s] = lo_f(pp + 1.0 - 2.0 * ao);
		}
	});
	vq_regroup(ws, newk);
	ws->nb_valid = 0;
	memset(ws->delta, 0, sizeof(ws->delta[0]) * newk);
	vq_recompute_sums(ws);
}

/* ---- training ---------------------------------------------------------------------- */

/* insertion sort: at most VQ_MAX_CODEBOOK entries */
static void sort_u32(uint32_t *v, uint32_t n)
{
	for (uint32_t i = 1; i < n; i++) {
		uint32_t x = v[i], j = i;
		while (j > 0 && v[j - 1] > x) {
			v[j] = v[j - 1];
			j--;
		}
		v[j] = x;
	}
}

int vq_train(struct vq_workspace *ws, const float *axes, size_t stride_bytes, uint32_t n,
	     const struct vq_opts *opts, struct vq_result *out)
{
	struct vq_opts o;
	if (!ws || !axes || !out)
		return EC_EARG;
	if (opts)
		o = *opts;
	else
		vq_opts_default(&o);
	if (stride_bytes < 3 * sizeof(float) || stride_bytes % sizeof(float) != 0)
		return EC_EARG;
	if (o.codebook_size == 0 || !isfinite(o.epsilon) || !(o.epsilon > 0) || o.max_iter == 0 ||
	    !isfinite(o.epsilon_split) || !(o.epsilon_split > 0))
		return EC_EARG;
	if (n > ws->cap || o.codebook_size > VQ_MAX_CODEBOOK)
		return EC_ECAPACITY;
	if (n == 0) {
		ws->bad_index = 0;
		return EC_ENUMERIC;
	}
	if (cancel_requested(o.cancel))
		return EC_ESTATE;
	size_t stride = stride_bytes / sizeof(float);
	for (uint32_t i = 0; i < n; i++) {
		const float *a = axes + (size_t)i * stride;
		double x = a[0], y = a[1], z = a[2];
		double nn = sqrt(x * x + y * y + z * z);
		if (!isfinite(nn) || fabs(nn - 1.0) > VQ_UNIT_TOL) {
			ws->bad_index = i;
			return EC_ENUMERIC;
		}
	}
	/* slots 0..n-1 in input order, as one cell's run, until the first regroup */
	double p2 = 0;
	for (uint32_t i = 0; i < n; i++) {
		const float *a = axes + (size_t)i * stride;
		double x = a[0], y = a[1], z = a[2];
		double nn = sqrt(x * x + y * y + z * z);
		ws->px[i] = (float)(x / nn);
		ws->py[i] = (float)(y / nn);
		ws->pz[i] = (float)(z / nn);
		ws->sid[i] = i;
		ws->scell[i] = 0;
		ws->sj2[i] = 0;
		ws->lb[i] = 0;
		ws->l2[i] = (float)FAR;
		p2 += snorm2(ws, i);
	}
	ws->n = n;
	ws->p2 = p2;
	ws->k = 1;
	ws->seg[0] = 0;
	ws->live[0] = n;
	ws->seg[1] = n;
	ws->n_ovf = 0;
	ws->n_history = 0;
	ws->rng = o.seed;
	ws->nb_valid = 0;

	struct vq_result st;
	memset(&st, 0, sizeof(st));
	st.n_points = n;
	st.converged = 1;

	if (n <= o.codebook_size) {
		/* the codebook is the axes: zero distortion; duplicates share a cell */
		for (uint32_t i = 0; i < n; i++) {
			double c[3] = {ws->px[i], ws->py[i], ws->pz[i]};
			normalize3(c);
			memcpy(ws->cw[i], c, sizeof(c));
			ws->scell[i] = (uint16_t)i;
			ws->sj2[i] = (uint16_t)i;
			ws->l2[i] = (float)FAR;
			ws->delta[i] = 0;
		}
		vq_regroup(ws, n);
		vq_recompute_sums(ws);
		vq_assign(ws, 1, &st);
	} else {
		/* stage 1: one codevector, the normalized sum of the axes */
		double c[3] = {0, 0, 0};
		for (uint32_t i = 0; i < n; i++) {
			c[0] += ws->px[i];
			c[1] += ws->py[i];
			c[2] += ws->pz[i];
		}
		double nc = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
		if (!(nc > TINY_SUM)) {
			c[0] = ws->px[0];
			c[1] = ws->py[0];
			c[2] = ws->pz[0];
		}
		normalize3(c);
		memcpy(ws->cw[0], c, sizeof(c));
		ws->delta[0] = 0;
		ws->half_sep[0] = FAR;
		for (uint32_t i = 0; i < n; i++) {
			if (sdot(ws, i, c) < 0)
				negate_slot(ws, i);
			ws->lb[i] = (float)FAR;
			ws->l2[i] = (float)FAR;
		}
		vq_regroup(ws, 1);
		vq_recompute_sums(ws);
		double D_prev = HUGE_VAL, D = HUGE_VAL;
		for (;;) {
			int stage_ok = 0;
			st.stages++;
			for (uint32_t it = 0; it < o.max_iter; it++) {
				if (cancel_requested(o.cancel))
					return EC_ESTATE;
				vq_assign(ws, o.brute_force, &st);
				D = update(ws);
				record(ws, D);
				st.iterations++;
				/* the last stage to epsilon; the earlier ones only place the
				 * codevectors that the next split and stage move again */
				double eps = ws->k == o.codebook_size ? o.epsilon : o.epsilon_split;
				if (D_prev - D <= eps * D) {
					stage_ok = 1;
					break;
				}
				D_prev = D;
			}
			if (!stage_ok)
				st.converged = 0;
			if (ws->k == o.codebook_size)
				break;
			uint32_t newk = 2 * ws->k < o.codebook_size ? 2 * ws->k : o.codebook_size;
			split(ws, newk, o.split_random);
			D_prev = D;
		}
		if (cancel_requested(o.cancel))
			return EC_ESTATE;
		/* final assignment: the cells become the Voronoi cells of the codebook */
		vq_assign(ws, o.brute_force, &st);
	}

	/* per cell the member with the largest |a . c| (the lowest input index on ties) */
	uint32_t K = ws->k;
	double *bestdot = ws->cell_d;
	for (uint32_t j = 0; j < K; j++) {
		st.nearest[j] = -1;
		st.count[j] = 0;
		bestdot[j] = -1;
	}
	double dsum = 0;
	FOR_SLOTS(ws, s, {
		uint32_t a = ws->scell[s], id = ws->sid[s];
		double ad = fabs(sdot(ws, s, ws->cw[a]));
		double d2 = snorm2(ws, s) + 1.0 - 2.0 * ad;
		dsum += d2 > 0 ? d2 : 0;
		st.count[a]++;
		ws->cell[id] = (uint16_t)a;
		if (ad > bestdot[a] || (ad == bestdot[a] && id < (uint32_t)st.nearest[a])) {
			bestdot[a] = ad;
			st.nearest[a] = (int32_t)id;
		}
	});
	st.n_codewords = K;
	st.distortion = dsum / n;
	for (uint32_t j = 0; j < K; j++) {
		const double *c = ws->cw[j];
		double sg = c[2] < 0 ? -1.0 : 1.0;
		st.codebook[j][0] = (float)(sg * c[0]);
		st.codebook[j][1] = (float)(sg * c[1]);
		st.codebook[j][2] = (float)(sg * c[2]);
		if (st.nearest[j] >= 0)
			st.selected[st.n_selected++] = (uint32_t)st.nearest[j];
	}
	sort_u32(st.selected, st.n_selected);
	memcpy(out, &st, sizeof(st));
	return EC_OK;
}
