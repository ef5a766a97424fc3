/*
 * vq_assign.c — the nearest-codevector assignment step of the LBG quantizer (vq.c),
 * bounded and cell-grouped.
 *
 * Algorithm and distortion measure: include/endocal/vq.h. How the assignment step is
 * made cheap without changing its result:
 *
 * Layout. The axes live in slots grouped by cell: cell a owns the slots
 * seg[a] .. seg[a] + live[a] - 1 (and has room up to seg[a + 1]); axes that moved into a
 * full cell wait in the overflow slots from seg[K] on, until the next regrouping
 * (regroup(): after every split, when the overflow holds more than n / 16 axes, and
 * when one step moves more than n / 4).
 * Coordinates are stored as separate float arrays, so the test of one cell runs over
 * contiguous memory with the cell's constants in registers, four axes per vector.
 *
 * Invariants between steps (n axes, K codevectors cw[], double, unit):
 *   - the axis in slot s is multiplied by the sign that made it point towards
 *     cw[scell[s]] when it was last examined; sum[j], cnt[j] are the sum and number of
 *     the axes of cell j, so the centroid step and the distortion cost O(K);
 *   - with a = scell[s] and j2 = sj2[s] (j2 == a: no runner-up known):
 *       l2[s] <= d(axis, cw[j2])                       (FAR when j2 == a)
 *       lb[s] <= d(axis, cw[j]) for every j other than a and j2
 *     at the positions before the last centroid step (delta[j] bounds each move, and
 *     assign() folds them in first).
 *
 * Test of an axis p of cell a: its exact distance u to cw[a] is recomputed (cheaper here
 * than carrying an upper bound: one float dot product in the vector loop), the bounds
 * become l2 - delta[j2] and l3 = min(lb - dloc[a], rho[a] - u) (see nb_build), and if
 * u <= max(min(l2, l3), half_sep[a]) no other codevector can be nearer.
 * Every float quantity is rounded outward: d^2 is over-estimated by E2F, which covers
 * the float dot product, and bounds are multiplied down by DNF after each operation, so
 * a float test never clears an axis that the exact test would not. Axes it cannot clear
 * are redone in double (pass 2); if l3 still clears all but the runner-up, one dot
 * product with it decides; the rest are compared with the candidate codevectors of
 * their cell (candidates()), again in double, which sets the runner-up anew.
 */
#include <math.h>
#include <string.h>

#include "endocal/vq.h"
#include "vq_internal.h"

/* ---- layout --------------------------------------------------------------------- */

static void swap_slots(struct vq_workspace *ws, uint32_t s, uint32_t t)
{
	float f;
	uint32_t u;
	uint16_t h;
	f = ws->px[s], ws->px[s] = ws->px[t], ws->px[t] = f;
	f = ws->py[s], ws->py[s] = ws->py[t], ws->py[t] = f;
	f = ws->pz[s], ws->pz[s] = ws->pz[t], ws->pz[t] = f;
	f = ws->lb[s], ws->lb[s] = ws->lb[t], ws->lb[t] = f;
	u = ws->sid[s], ws->sid[s] = ws->sid[t], ws->sid[t] = u;
	h = ws->sj2[s], ws->sj2[s] = ws->sj2[t], ws->sj2[t] = h;
	f = ws->l2[s], ws->l2[s] = ws->l2[t], ws->l2[t] = f;
	u = ws->scratch[s], ws->scratch[s] = ws->scratch[t], ws->scratch[t] = u;
}

static void copy_slot(struct vq_workspace *ws, uint32_t to, uint32_t from)
{
	ws->px[to] = ws->px[from];
	ws->py[to] = ws->py[from];
	ws->pz[to] = ws->pz[from];
	ws->lb[to] = ws->lb[from];
	ws->sid[to] = ws->sid[from];
	ws->scell[to] = ws->scell[from];
	ws->sj2[to] = ws->sj2[from];
	ws->l2[to] = ws->l2[from];
	ws->slot_of[ws->sid[to]] = to;
}

/*
 * Regroups the occupied slots by scell[] into newk cells with room for growth (a
 * quarter, plus 4), in place: a permutation applied by following its cycles, each swap
 * putting one axis where it belongs. The overflow becomes empty.
 */
void vq_regroup(struct vq_workspace *ws, uint32_t newk)
{
	uint32_t *cnt = ws->nb, *fill = ws->first;   /* scratch */
	uint32_t used = ws->seg[ws->k] + ws->n_ovf;
	memset(cnt, 0, sizeof(cnt[0]) * newk);
	FOR_SLOTS(ws, s, cnt[ws->scell[s]]++);
	uint32_t pos = 0;
	for (uint32_t a = 0; a < newk; a++) {
		fill[a] = pos;
		pos += cnt[a] + cnt[a] / 4 + 4;
	}
	uint32_t range = pos > used ? pos : used;
	for (uint32_t s = 0; s < range; s++)
		ws->scratch[s] = EMPTY;
	FOR_SLOTS(ws, s, ws->scratch[s] = fill[ws->scell[s]]++);
	for (uint32_t s = 0; s < range; s++)
		while (ws->scratch[s] != EMPTY && ws->scratch[s] != s)
			swap_slots(ws, s, ws->scratch[s]);   /* scell stays behind: set below */
	pos = 0;
	for (uint32_t a = 0; a < newk; a++) {
		ws->seg[a] = pos;
		ws->live[a] = cnt[a];
		pos += cnt[a] + cnt[a] / 4 + 4;
	}
	ws->k = newk;
	ws->seg[newk] = pos;
	ws->n_ovf = 0;
	for (uint32_t a = 0; a < newk; a++)
		for (uint32_t s = ws->seg[a]; s < ws->seg[a] + ws->live[a]; s++) {
			ws->scell[s] = (uint16_t)a;
			ws->slot_of[ws->sid[s]] = s;
		}
}

/* Moves the axis of input index id into cell b's run (b != its cell; the sums already
 * count it in b), or into the overflow when b's run is full. The overflow always has
 * room: assign() regroups instead when a step moves more than n / 4 axes, and after a
 * step that leaves more than n / 16 in the overflow, so at most 5 n / 16 ever wait
 * there, and VQ_MAX_SLOTS exceeds the n + n / 4 + 4 K slots of the runs by
 * 5 VQ_MAX_POINTS / 16 + 4 VQ_MAX_CODEBOOK. */
static void relocate(struct vq_workspace *ws, uint32_t id, uint32_t b)
{
	uint32_t s = ws->slot_of[id], ovf = ws->seg[ws->k], to;
	int room = ws->live[b] < ws->seg[b + 1] - ws->seg[b];
	if (s >= ovf) {
		if (!room) {
			ws->scell[s] = (uint16_t)b;   /* stays in the overflow */
			return;
		}
		to = ws->seg[b] + ws->live[b]++;
		copy_slot(ws, to, s);
		ws->scell[to] = (uint16_t)b;
		uint32_t last = ovf + --ws->n_ovf;
		if (last != s)
			copy_slot(ws, s, last);
		return;
	}
	uint32_t a = ws->scell[s];
	to = room ? ws->seg[b] + ws->live[b]++ : ovf + ws->n_ovf++;
	copy_slot(ws, to, s);
	ws->scell[to] = (uint16_t)b;
	uint32_t last = ws->seg[a] + --ws->live[a];
	if (last != s)
		copy_slot(ws, s, last);
}

void vq_recompute_sums(struct vq_workspace *ws)
{
	memset(ws->sum, 0, sizeof(ws->sum[0]) * ws->k);
	memset(ws->cnt, 0, sizeof(ws->cnt[0]) * ws->k);
	FOR_SLOTS(ws, s, {
		sum_slot(ws, ws->scell[s], s, 1.0);
		ws->cnt[ws->scell[s]]++;
	});
}

/* ---- codevectors ----------------------------------------------------------------- */

/*
 * Neighbourhoods of the codevectors, rebuilt by nb_build (O(K^2 / 2) dot products) only
 * when the codevectors have drifted by more than NB_REFRESH times the mean half
 * separation since the last build; in between, nb_bounds derives valid values from the
 * drift (drift[j] = how far cw[j] moved since the build, Dm the largest):
 *   half_sep[a]  >= half_sep at build - (drift[a] + Dm) / 2: a lower bound of half the
 *                distance from cw[a] to its nearest other codevector
 *   nbr[a][]     the codevectors j != a with d(cw[a], cw[j]) < rho0[a] at the build,
 *                ascending, with those distances as lower bounds in nbd[a][]; rho0[a] =
 *                NB_RHO times the nearest-neighbour distance then; nnb[a] = NB_NONE if
 *                more than NB_MAX were that near (no list: every codevector may be near)
 *   rho[a]       = rho0[a] - drift[a] - Dm (FAR without a list): every codevector left out
 *                of the list is at least that far from cw[a] now
 *   dloc[a]      the largest displacement delta[j] of the last step among the listed ones
 * so that for an axis p of cell a and any j != a:
 *   d(p, cw[j]) >= min(l_old - dloc[a], rho[a] - d(p, cw[a]))
 * (a listed codevector moved by at most dloc[a]; any other is rho[a] away from cw[a]).
 */
/* Lists k in j's neighbourhood and j in k's (j < k) when their squared distance,
 * d2 (a lower bound), is below the neighbourhood's squared radius; a list that
 * overflows becomes NB_NONE and its radius -1 (nothing more is listed). */
static void nb_pair(struct vq_workspace *ws, uint32_t j, uint32_t k, double d2, double *rho2)
{
	if (d2 < rho2[j]) {
		uint32_t t = ws->nnb[j];
		if (t < NB_MAX) {
			ws->nbr[j][t] = (uint16_t)k;
			ws->nbd[j][t] = dn_f(d2 > 0 ? sqrt(d2) : 0);
			ws->nnb[j] = t + 1;
		} else {
			ws->nnb[j] = NB_NONE;
			rho2[j] = -1;
		}
	}
	if (d2 < rho2[k]) {
		uint32_t t = ws->nnb[k];
		if (t < NB_MAX) {
			ws->nbr[k][t] = (uint16_t)j;
			ws->nbd[k][t] = dn_f(d2 > 0 ? sqrt(d2) : 0);
			ws->nnb[k] = t + 1;
		} else {
			ws->nnb[k] = NB_NONE;
			rho2[k] = -1;
		}
	}
}

#define NB_DOT_F 6e-7f   /* nb_build: bound of a float |c_j . c_k|'s error, with room */
#define NB_D2_F 2.5e-6f  /* nb_build: 2 NB_DOT_F plus the rounding of 2 - 2 ad in float */

static void nb_build(struct vq_workspace *ws)
{
	uint32_t K = ws->k;
	double *best = ws->cell_d;   /* scratch: largest |c_j . c_k| per j */
	double *rho2 = ws->radius;   /* scratch: squared rho */
	ws->nb_valid = 1;
	if (K < 2) {
		ws->hs0[0] = FAR;
		ws->rho0[0] = FAR;
		ws->nnb[0] = 0;
		ws->drift[0] = 0;
		ws->hs_mean = FAR;
		return;
	}
	for (uint32_t j = 0; j < K; j++) {
		best[j] = -1;
		ws->nnb[j] = 0;
		ws->drift[j] = 0;
		double r = NB_RHO * 2.0 * ws->half_sep[j];
		ws->rho0[j] = r < FAR ? r : FAR;
		rho2[j] = ws->rho0[j] * ws->rho0[j];
	}
	double *X = ws->cwx, *Y = ws->cwy, *Z = ws->cwz;
	for (uint32_t j = 0; j < K; j++) {
		X[j] = ws->cw[j][0];
		Y[j] = ws->cw[j][1];
		Z[j] = ws->cw[j][2];
	}
#if defined(__SSE2__)
	/* the pairs in float, four at a time, as a filter: |c_j . c_k| in float is within
	 * 3e-7 of the double value (input and operation roundings), so NB_DOT_F above it
	 * bounds it and the squared distance below it (NB_D2_F also covers the rounding of
	 * 2 - 2 ad); a pair the filter lets through goes to nb_pair with its double d2, so
	 * the lists are those of the double test; best[] gets the float maximum plus
	 * NB_DOT_F (a valid, hardly looser bound of the nearest neighbour) */
	float *Xf = ws->cwxf, *Yf = ws->cwyf, *Zf = ws->cwzf, *bf = ws->bestf, *r2f = ws->rho2f;
	for (uint32_t j = 0; j < K; j++) {
		Xf[j] = (float)X[j];
		Yf[j] = (float)Y[j];
		Zf[j] = (float)Z[j];
		bf[j] = -1.0f;
		r2f[j] = rho2[j] > 0 ? (float)rho2[j] * (1.0f + 0x1.0p-20f) : -1.0f;
	}
#endif
	for (uint32_t j = 0; j < K; j++) {
		const double cx = X[j], cy = Y[j], cz = Z[j];
		double bj = best[j];
		uint32_t k = j + 1;
#if defined(__SSE2__)
		const __m128 vx = _mm_set1_ps(Xf[j]), vy = _mm_set1_ps(Yf[j]), vz = _mm_set1_ps(Zf[j]);
		const __m128 sign = _mm_set1_ps(-0.0f), two = _mm_set1_ps(2.0f), c2 = _mm_set1_ps(2.0f - NB_D2_F);
		__m128 vb = _mm_set1_ps(-1.0f);
		for (; k + 4 <= K; k += 4) {
			__m128 dt = _mm_add_ps(_mm_add_ps(_mm_mul_ps(vx, _mm_loadu_ps(Xf + k)), _mm_mul_ps(vy, _mm_loadu_ps(Yf + k))),
					       _mm_mul_ps(vz, _mm_loadu_ps(Zf + k)));
			__m128 ad = _mm_andnot_ps(sign, dt);
			vb = _mm_max_ps(vb, ad);
			_mm_storeu_ps(bf + k, _mm_max_ps(_mm_loadu_ps(bf + k), ad));
			__m128 d2 = _mm_sub_ps(c2, _mm_mul_ps(two, ad));
			unsigned near = (unsigned)_mm_movemask_ps(
				_mm_or_ps(_mm_cmplt_ps(d2, _mm_set1_ps(r2f[j])), _mm_cmplt_ps(d2, _mm_loadu_ps(r2f + k))));
			while (near) {
				uint32_t kk = k + (uint32_t)__builtin_ctz(near);
				near &= near - 1;
				nb_pair(ws, j, kk, 2.0 - 2.0 * fabs(cx * X[kk] + cy * Y[kk] + cz * Z[kk]) - E2, rho2);
			}
		}
		float v4[4];
		_mm_storeu_ps(v4, _mm_max_ps(vb, _mm_set1_ps(bf[j])));
		float m = v4[0] > v4[1] ? v4[0] : v4[1];
		m = v4[2] > m ? v4[2] : m;
		m = v4[3] > m ? v4[3] : m;
		if (m >= 0) {
			double mb = (double)m + NB_DOT_F;
			bj = mb > bj ? mb : bj;
		}
#endif
		for (; k < K; k++) {
			double ad = fabs(cx * X[k] + cy * Y[k] + cz * Z[k]);
			bj = ad > bj ? ad : bj;
			best[k] = ad > best[k] ? ad : best[k];
			nb_pair(ws, j, k, 2.0 - 2.0 * ad - E2, rho2);
		}
		best[j] = bj;
	}
	double hsum = 0;
	for (uint32_t j = 0; j < K; j++) {
		ws->hs0[j] = 0.5 * lo_dist(2.0 - 2.0 * best[j]);
		hsum += ws->hs0[j];
		if (ws->nnb[j] == NB_NONE)
			ws->rho0[j] = FAR;
	}
	ws->hs_mean = hsum / K;
}

/* Folds the last step's displacements into the drift, rebuilds the neighbourhoods if
 * they are stale, and derives half_sep, rho and dloc (see nb_build). */
static void nb_bounds(struct vq_workspace *ws, double dmax)
{
	uint32_t K = ws->k;
	double dm = 0;
	for (uint32_t j = 0; j < K; j++) {
		ws->drift[j] += ws->delta[j];
		dm = ws->drift[j] > dm ? ws->drift[j] : dm;
	}
	if (!ws->nb_valid || dm > NB_REFRESH * ws->hs_mean) {
		nb_build(ws);
		dm = 0;
	}
	if (K < 2) {
		ws->half_sep[0] = FAR;
		ws->rho[0] = FAR;
		ws->dloc[0] = 0;
		return;
	}
	for (uint32_t a = 0; a < K; a++) {
		double h = ws->hs0[a] - 0.5 * (ws->drift[a] + dm);
		ws->half_sep[a] = h > 0 ? h : 0;
		if (ws->nnb[a] == NB_NONE) {
			ws->rho[a] = FAR;
			ws->dloc[a] = dmax;
			continue;
		}
		ws->rho[a] = ws->rho0[a] - ws->drift[a] - dm;
		double dl = 0;
		for (uint32_t t = 0; t < ws->nnb[a]; t++) {
			double d = ws->delta[ws->nbr[a][t]];
			dl = d > dl ? d : dl;
		}
		ws->dloc[a] = dl;
	}
}

/* The float constants of the test of each cell, rounded outward. */
static void cell_constants(struct vq_workspace *ws)
{
	for (uint32_t a = 0; a < ws->k; a++) {
		struct vq_cellc *c = &ws->cc[a];
		c->cx = (float)ws->cw[a][0];
		c->cy = (float)ws->cw[a][1];
		c->cz = (float)ws->cw[a][2];
		c->dl = up_f(ws->dloc[a]);
		ws->deltaf[a] = up_f(ws->delta[a]);
		c->rh = dn_f(ws->rho[a]);
		c->hs = dn_f(ws->half_sep[a]);
		/* sqrt(x) <= x / (2 u0) + u0 / 2 for any u0 > 0 (equality at x = u0^2): an upper
		 * bound of u without a square root, tight for axes at the cell's typical
		 * distance u0 (half the separation: the radius of a round cell) */
		double u0 = ws->half_sep[a];
		u0 = u0 < 1e-3 ? 1e-3 : u0 > 1.0 ? 1.0 : u0;
		float u0f = (float)u0;
		c->k1 = 0.5f / u0f;
		c->k0 = 0.5f * u0f;
	}
}

/* The candidates for the doubtful axes of cell a, whose distances to cw[a] are at most
 * R: every codevector that may be nearer than cw[a] (d(cw[a], cw[j]) < 2 R), and a
 * itself, in index order, copied to nb / nbc. Returns their number. */
static void put_cand(struct vq_workspace *ws, uint32_t nc, uint32_t j)
{
	ws->nb[nc] = j;
	ws->nbx[nc] = ws->cw[j][0];
	ws->nby[nc] = ws->cw[j][1];
	ws->nbz[nc] = ws->cw[j][2];
}

static uint32_t candidates(struct vq_workspace *ws, uint32_t a, double R, uint32_t *own)
{
	uint32_t K = ws->k, nc = 0;
	double lim = 2.0 * R, lim2 = lim * lim;
	if (ws->nnb[a] != NB_NONE && lim <= ws->rho[a]) {
		*own = UINT32_MAX;
		for (uint32_t t = 0; t < ws->nnb[a]; t++) {
			uint32_t j = ws->nbr[a][t];
			if (*own == UINT32_MAX && j > a) {
				*own = nc;
				put_cand(ws, nc++, a);
			}
			if (ws->nbd[a][t] - ws->drift[a] - ws->drift[j] < lim)
				put_cand(ws, nc++, j);
		}
		if (*own == UINT32_MAX) {
			*own = nc;
			put_cand(ws, nc++, a);
		}
		return nc;
	}
	const double *ca = ws->cw[a];
	for (uint32_t j = 0; j < K; j++) {
		const double *e = ws->cw[j];
		double ad = fabs(ca[0] * e[0] + ca[1] * e[1] + ca[2] * e[2]);
		if (j == a)
			*own = nc;
		if (j == a || 2.0 - 2.0 * ad - E2 < lim2)
			put_cand(ws, nc++, j);
	}
	return nc;
}

/* Counts the axis in slot s (cell a) in cell b instead, negated first if neg, and
 * queues its slot move (done after the step, so that slot numbers stay valid). */
static void move_cell(struct vq_workspace *ws, uint32_t s, uint32_t a, uint32_t b, int neg,
		      uint32_t *nmove)
{
	sum_slot(ws, a, s, -1.0);
	ws->cnt[a]--;
	if (neg)
		negate_slot(ws, s);
	sum_slot(ws, b, s, 1.0);
	ws->cnt[b]++;
	if (b != a) {
		ws->move_id[*nmove] = ws->sid[s];
		ws->move_to[*nmove] = (uint16_t)b;
		(*nmove)++;
	}
}

/* ---- assignment ------------------------------------------------------------------- */

static inline v4f vsel(v4i m, v4f a, v4f b)   /* m ? a : b, lane by lane */
{
	return (v4f)(((v4i)a & m) | ((v4i)b & ~m));
}

static inline v4f splat(float x)
{
	v4f v = {x, x, x, x};
	return v;
}

/* The float test of one axis (the scalar twin of the vector loop in float_pass):
 * updates *lbp and returns nonzero when the axis cannot be cleared. */
static inline int float_test(const struct vq_cellc *c, float x, float y, float z, float *lbp,
			     float *l2p, float d2move)
{
	float dt = x * c->cx + y * c->cy + z * c->cz;
	float d2 = (2.0f + E2F) - 2.0f * dt;   /* >= the squared distance */
	float uu = (d2 * c->k1 + c->k0) * UPF; /* >= the distance */
	float l = *lbp - c->dl, lr = c->rh - uu;
	l = lr < l ? lr : l;
	l = (l > 0 ? l : 0) * DNF;
	float l2 = *l2p - d2move;
	l2 = (l2 > 0 ? l2 : 0) * DNF;
	*lbp = l;
	*l2p = l2;
	l = l2 < l ? l2 : l;
	float m = c->hs > l ? c->hs : l;
	return (d2 > m * m) | (dt < DOT_MIN);
}

/* Pass 1: the float test of every axis, cell by cell; lists the doubtful slots in
 * scratch[] and returns their number. */
static uint32_t float_pass(struct vq_workspace *ws)
{
	uint32_t nd = 0;
	float *restrict px = ws->px, *restrict py = ws->py, *restrict pz = ws->pz;
	float *restrict lb = ws->lb;
	for (uint32_t a = 0; a < ws->k; a++) {
		const struct vq_cellc *c = &ws->cc[a];
		uint32_t s = ws->seg[a], end = s + ws->live[a];
#if defined(__SSE2__)
		/* the same operations with SSE's min, max and sign-mask instructions, which the
		 * portable vector code below cannot name */
		const __m128 xcx = _mm_set1_ps(c->cx), xcy = _mm_set1_ps(c->cy), xcz = _mm_set1_ps(c->cz);
		const __m128 xdl = _mm_set1_ps(c->dl), xrh = _mm_set1_ps(c->rh), xhs = _mm_set1_ps(c->hs);
		const __m128 xk1 = _mm_set1_ps(c->k1), xk0 = _mm_set1_ps(c->k0);
		const __m128 xc2 = _mm_set1_ps(2.0f + E2F), xup = _mm_set1_ps(UPF), xdn = _mm_set1_ps(DNF);
		const __m128 xzero = _mm_setzero_ps(), xdmin = _mm_set1_ps(DOT_MIN);
		for (; s + 4 <= end; s += 4) {
			__m128 x = _mm_loadu_ps(px + s), y = _mm_loadu_ps(py + s);
			__m128 z = _mm_loadu_ps(pz + s), l0 = _mm_loadu_ps(lb + s);
			__m128 dt = _mm_add_ps(_mm_add_ps(_mm_mul_ps(x, xcx), _mm_mul_ps(y, xcy)),
					       _mm_mul_ps(z, xcz));
			__m128 d2 = _mm_sub_ps(xc2, _mm_add_ps(dt, dt));
			__m128 uu = _mm_mul_ps(_mm_add_ps(_mm_mul_ps(d2, xk1), xk0), xup);
			__m128 l = _mm_min_ps(_mm_sub_ps(l0, xdl), _mm_sub_ps(xrh, uu));
			l = _mm_mul_ps(_mm_max_ps(l, xzero), xdn);
			/* the runner-up moved by its own displacement (gathered lane by lane) */
			const float *df = ws->deltaf;
			const uint16_t *j2 = ws->sj2 + s;
			__m128 dj = _mm_setr_ps(df[j2[0]], df[j2[1]], df[j2[2]], df[j2[3]]);
			__m128 l2 = _mm_sub_ps(_mm_loadu_ps(ws->l2 + s), dj);
			l2 = _mm_mul_ps(_mm_max_ps(l2, xzero), xdn);
			_mm_storeu_ps(lb + s, l);
			_mm_storeu_ps(ws->l2 + s, l2);
			__m128 m = _mm_max_ps(xhs, _mm_min_ps(l, l2));
			__m128 bad = _mm_or_ps(_mm_cmpgt_ps(d2, _mm_mul_ps(m, m)), _mm_cmplt_ps(dt, xdmin));
			unsigned mask = (unsigned)_mm_movemask_ps(bad);
			while (mask) {
				ws->scratch[nd++] = s + (uint32_t)__builtin_ctz(mask);
				mask &= mask - 1;
			}
		}
#else
		const v4f cx = splat(c->cx), cy = splat(c->cy), cz = splat(c->cz);
		const v4f dl = splat(c->dl), rh = splat(c->rh), hs = splat(c->hs);
		const v4f k1 = splat(c->k1), k0 = splat(c->k0);
		const v4f two = splat(2.0f), c2 = splat(2.0f + E2F), up = splat(UPF), dn = splat(DNF);
		const v4f zero = splat(0.0f), dmin = splat(DOT_MIN);
		for (; s + 4 <= end; s += 4) {
			v4f x, y, z, l0;
			memcpy(&x, px + s, sizeof(x));
			memcpy(&y, py + s, sizeof(y));
			memcpy(&z, pz + s, sizeof(z));
			memcpy(&l0, lb + s, sizeof(l0));
			v4f dt = x * cx + y * cy + z * cz;
			v4f d2 = c2 - two * dt;
			v4f uu = (d2 * k1 + k0) * up;
			v4f l = l0 - dl, lr = rh - uu;
			l = vsel(lr < l, lr, l);
			l = vsel(l > zero, l, zero) * dn;
			const uint16_t *j2 = ws->sj2 + s;
			v4f dj = {ws->deltaf[j2[0]], ws->deltaf[j2[1]], ws->deltaf[j2[2]], ws->deltaf[j2[3]]};
			v4f l2;
			memcpy(&l2, ws->l2 + s, sizeof(l2));
			l2 = l2 - dj;
			l2 = vsel(l2 > zero, l2, zero) * dn;
			memcpy(lb + s, &l, sizeof(l));
			memcpy(ws->l2 + s, &l2, sizeof(l2));
			l = vsel(l2 < l, l2, l);
			v4f m = vsel(hs > l, hs, l);
			v4i bad = (d2 > m * m) | (dt < dmin);
			if (bad[0] | bad[1] | bad[2] | bad[3])
				for (uint32_t q = 0; q < 4; q++)
					if (bad[q])
						ws->scratch[nd++] = s + q;
		}
#endif
		for (; s < end; s++)
			if (float_test(c, px[s], py[s], pz[s], &lb[s], &ws->l2[s], ws->deltaf[ws->sj2[s]]))
				ws->scratch[nd++] = s;
	}
	uint32_t o = ws->seg[ws->k];
	for (uint32_t s = o; s < o + ws->n_ovf; s++)
		if (float_test(&ws->cc[ws->scell[s]], px[s], py[s], pz[s], &lb[s], &ws->l2[s],
			       ws->deltaf[ws->sj2[s]]))
			ws->scratch[nd++] = s;
	return nd;
}

/*
 * One assignment step: every axis to its nearest codevector (ties: lower index), with
 * the bounds of the invariants; the sums follow the moves at once, the slots after the
 * step. Folds delta[] into the bounds and zeroes it.
 */
void vq_assign(struct vq_workspace *ws, int brute, struct vq_result *st)
{
	uint32_t K = ws->k, nscan = 0, ndoubt = 0, nmove = 0;
	uint64_t scanned = 0, dots = 0, ndots = 0;
	double dmax = 0;
	for (uint32_t j = 0; j < K; j++)
		dmax = ws->delta[j] > dmax ? ws->delta[j] : dmax;

	if (brute) {
		FOR_SLOTS(ws, s, ws->scratch[nscan++] = s);
	} else {
		nb_bounds(ws, dmax);
		cell_constants(ws);
		ndoubt = float_pass(ws);
		for (uint32_t j = 0; j < K; j++)
			ws->radius[j] = 0;   /* after nb_build, which uses it as scratch */
		/* pass 2, in double: the exact distance to the own codevector */
		for (uint32_t q = 0; q < ndoubt; q++) {
			uint32_t s = ws->scratch[q], a = ws->scell[s];
			double dt = sdot(ws, s, ws->cw[a]);
			if (dt < 0) {
				sum_slot(ws, a, s, -2.0);
				negate_slot(ws, s);
				dt = -dt;
			}
			/* compared squared: u2 >= the squared distance to the own codevector */
			double pp = snorm2(ws, s);
			double u2 = (pp + 1.0 - 2.0 * dt) + E2;
			double l3 = ws->lb[s], l2 = ws->l2[s];
			double l = l2 < l3 ? l2 : l3;
			double m = ws->half_sep[a] > l ? ws->half_sep[a] : l;
			if (u2 <= m * m && u2 < SKIP_LIM * SKIP_LIM)
				continue;
			/* the runner-up: if every other codevector is provably farther than the own
			 * one (l3), one dot product decides between the two */
			uint32_t j2 = ws->sj2[s];
			if (j2 != a && u2 <= l3 * l3 && u2 < SKIP_LIM * SKIP_LIM) {
				double t2 = sdot(ws, s, ws->cw[j2]), a2 = fabs(t2);
				ndots++;
				if (dt > a2 || (dt == a2 && a < j2)) {
					ws->l2[s] = lo_f(pp + 1.0 - 2.0 * a2);
					continue;
				}
				/* j2 is nearer than a, so nearer than the rest too: they swap roles */
				move_cell(ws, s, a, j2, t2 < 0, &nmove);
				ws->sj2[s] = (uint16_t)a;
				ws->l2[s] = lo_f(pp + 1.0 - 2.0 * dt);
				continue;
			}
			double u = sqrt(u2);
			if (u > ws->radius[a])
				ws->radius[a] = u;
			ws->scratch[nscan++] = s;
		}
		dots = ndoubt + ndots;
	}
	memset(ws->delta, 0, sizeof(ws->delta[0]) * K);

	/* group the doubtful slots by cell (counting sort), so that each cell's candidate
	 * list is built once */
	memset(ws->first, 0, sizeof(ws->first[0]) * (K + 1));
	for (uint32_t q = 0; q < nscan; q++)
		ws->first[ws->scell[ws->scratch[q]] + 1]++;
	for (uint32_t j = 0; j < K; j++)
		ws->first[j + 1] += ws->first[j];
	for (uint32_t q = 0; q < nscan; q++) {
		uint32_t s = ws->scratch[q];
		ws->scratch[ws->cap + ws->first[ws->scell[s]]++] = s;
	}
	/* first[a] is now the end of cell a's run in scratch[cap...], its start the
	 * previous end */

	uint32_t ncand = 0, own = 0;
	if (brute) {
		for (uint32_t j = 0; j < K; j++)
			put_cand(ws, j, j);
		ncand = K;
	}
	double *cdt = ws->cdt, *cad = ws->cad;
	uint32_t start = 0;
	for (uint32_t a = 0; a < K; a++) {
		uint32_t end = ws->first[a];
		if (end == start)
			continue;
		double R = ws->radius[a];
		if (brute)
			own = a;
		else
			ncand = candidates(ws, a, R, &own);
		for (uint32_t q = start; q < end; q++) {
			uint32_t s = ws->scratch[ws->cap + q];
			double x = ws->px[s], y = ws->py[s], z = ws->pz[s];
			for (uint32_t c = 0; c < ncand; c++) {
				cdt[c] = x * ws->nbx[c] + y * ws->nby[c] + z * ws->nbz[c];
				cad[c] = fabs(cdt[c]);
			}
			/* best, runner-up and third (the first of equal values wins: candidates are
			 * in index order): three branch-free passes over a short list, one pass
			 * with branches over a long one; both give the same answer */
			uint32_t best = 0, second = UINT32_MAX;
			double b1 = cad[0], b2 = -1, b3 = -1;
			if (ncand <= 16) {
				for (uint32_t c = 1; c < ncand; c++) {
					int gt = cad[c] > b1;
					best = gt ? c : best;
					b1 = gt ? cad[c] : b1;
				}
				for (uint32_t c = 0; c < ncand; c++) {
					double v = c == best ? -1 : cad[c];
					int gt = v > b2;
					second = gt ? c : second;
					b2 = gt ? v : b2;
				}
				for (uint32_t c = 0; c < ncand; c++) {
					double v = c == best || c == second ? -1 : cad[c];
					b3 = v > b3 ? v : b3;
				}
			} else {
				for (uint32_t c = 1; c < ncand; c++) {
					double v = cad[c];
					if (v > b1) {
						b3 = b2;
						b2 = b1;
						second = best;
						b1 = v;
						best = c;
					} else if (v > b2) {
						b3 = b2;
						b2 = v;
						second = c;
					} else if (v > b3) {
						b3 = v;
					}
				}
			}
			double bdot = cdt[best], adot = cad[own];
			dots += ncand;
			scanned++;
			uint32_t b = ws->nb[best];
			if (b != a || bdot < 0)
				move_cell(ws, s, a, b, bdot < 0, &nmove);
			double pp = snorm2(ws, s);
			double l = b2 >= 0 ? lo_f(pp + 1.0 - 2.0 * b2) : FAR;
			double l3 = b3 >= 0 ? lo_f(pp + 1.0 - 2.0 * b3) : FAR;
			if (ncand < K) {
				/* codevectors left out are at least lim - d(p, cw[a]) away */
				double out = 2.0 * R - hi_dist(pp + 1.0 - 2.0 * adot);
				l = out < l ? out : l;
				l3 = out < l3 ? out : l3;
			}
			if (b2 >= 0) {
				ws->sj2[s] = (uint16_t)ws->nb[second];
				ws->l2[s] = dn_f(l);
				ws->lb[s] = dn_f(l3);
			} else {
				ws->sj2[s] = (uint16_t)b;   /* no runner-up */
				ws->l2[s] = (float)FAR;
				ws->lb[s] = dn_f(l);
			}
		}
		start = end;
	}
	if (nmove > ws->n / 4) {
		/* many moves: label the slots and regroup them all */
		for (uint32_t q = 0; q < nmove; q++)
			ws->scell[ws->slot_of[ws->move_id[q]]] = ws->move_to[q];
		vq_regroup(ws, K);
	} else {
		for (uint32_t q = 0; q < nmove; q++)
			relocate(ws, ws->move_id[q], ws->move_to[q]);
		if (ws->n_ovf > ws->n / 16)
			vq_regroup(ws, K);
	}
	st->tightened += ndoubt;
	st->scanned += scanned;
	st->dots += dots;
}

/* Centroid step: cw[j] = sum[j] / |sum[j]|, delta[j] = how far it moved. Returns the
 * total distortion sum |p_i - cw_cell(i)|^2 of the current cells and signs. */
