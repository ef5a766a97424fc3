/*
 * select.c — the VQ, temporal and exhaustive selections of motions (select.h).
 *
 * Exhaustive pair rating without storing pairs: the k best of P = M (M - 1) / 2 ratings
 * are found by a two-level radix selection on the float bit pattern of the rating
 * r = |a . b| (for r >= 0 the bit patterns order like the values): pass 1 counts the
 * ratings by their top 16 bits and finds the bucket B where the running count reaches
 * k; pass 2 counts the ratings of bucket B by their low 16 bits and finds the exact
 * threshold pattern T and how many pairs rated exactly T are still needed; pass 3 marks
 * the motions of every pair rated below T and of the first needed pairs rated T.
 * The three passes are one loop (rate_pass), so each rating is computed by the same
 * float expression every time, in chunks of CHUNK along the inner index so the dot
 * products run as vector code.
 */
#include <math.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/select.h"
#include "cancel_internal.h"

#define CHUNK 64

int select_vq(struct select_ws *ws, const struct ec_motion *m, uint32_t n,
	      const struct vq_opts *opts, uint32_t *out, uint32_t cap, uint32_t *n_out)
{
	if (!ws || !m || !out || !n_out)
		return EC_EARG;
	if (n > SELECT_MAX_MOTIONS)
		return EC_ECAPACITY;
	int rc = vq_workspace_init(&ws->u.vq.ws, ws->u.vq.storage, sizeof(ws->u.vq.storage));
	if (rc != EC_OK)
		return rc;
	rc = vq_train(&ws->u.vq.ws, &m[0].axis[0], sizeof(m[0]), n, opts, &ws->vq_result);
	if (rc != EC_OK)
		return rc;
	const struct vq_result *r = &ws->vq_result;
	if (r->n_selected > cap)
		return EC_ECAPACITY;
	memcpy(out, r->selected, sizeof(out[0]) * r->n_selected);
	*n_out = r->n_selected;
	return EC_OK;
}

int select_temporal(const struct ec_motion *m, uint32_t n, uint32_t *out, uint32_t cap,
		    uint32_t *n_out)
{
	if ((!m && n > 0) || !out || !n_out)
		return EC_EARG;
	if (n > EC_MAX_MOTIONS)
		return EC_ECAPACITY;
	uint32_t c = 0;
	for (uint32_t k = 0; k < n; k++)
		c += m[k].j == m[k].i + 1u;
	if (c > cap)
		return EC_ECAPACITY;
	c = 0;
	for (uint32_t k = 0; k < n; k++)
		if (m[k].j == m[k].i + 1u)
			out[c++] = k;
	*n_out = c;
	return EC_OK;
}

static inline uint32_t key_of(float r)
{
	uint32_t k;
	memcpy(&k, &r, sizeof(k));
	return k;
}

/* ratings of motion k against l = k + 1 + t, t < len (len <= CHUNK), into r[] */
static void rate_chunk(const float *restrict x, const float *restrict y,
		       const float *restrict z, uint32_t k, uint32_t l0, uint32_t len,
		       float *restrict r)
{
	const float xk = x[k], yk = y[k], zk = z[k];
	if (len == CHUNK) {
		for (uint32_t t = 0; t < CHUNK; t++)
			r[t] = fabsf(xk * x[l0 + t] + yk * y[l0 + t] + zk * z[l0 + t]);
	} else {
		for (uint32_t t = 0; t < len; t++)
			r[t] = fabsf(xk * x[l0 + t] + yk * y[l0 + t] + zk * z[l0 + t]);
	}
}

enum pass { PASS_HIGH, PASS_LOW, PASS_MARK };

/* One pass over every pair (k, l), k < l, with the ratings of rate_chunk:
 *   PASS_HIGH  hist[key >> 16]++
 *   PASS_LOW   hist[key & 0xffff]++ for the keys of bucket B
 *   PASS_MARK  marks both motions of each pair rated below T, and of the first
 *              `need` pairs rated exactly T (in the order (k, l) lexicographic)
 * The pass is tested against cancel once per row k. Returns EC_OK or EC_ESTATE. */
static int rate_pass(struct select_ws *ws, uint32_t n, enum pass pass, uint32_t B, uint32_t T, uint64_t need,
		     const atomic_int *cancel)
{
	const float *x = ws->u.ex.x, *y = ws->u.ex.y, *z = ws->u.ex.z;
	uint32_t *hist = ws->u.ex.hist;
	uint8_t *mark = ws->u.ex.mark;
	uint64_t taken = 0;
	float r[CHUNK];
	for (uint32_t k = 0; k + 1 < n; k++) {
		if (cancel_requested(cancel))
			return EC_ESTATE;
		for (uint32_t l = k + 1; l < n; l += CHUNK) {
			uint32_t len = n - l < CHUNK ? n - l : CHUNK;
			rate_chunk(x, y, z, k, l, len, r);
			switch (pass) {
			case PASS_HIGH:
				for (uint32_t t = 0; t < len; t++)
					hist[key_of(r[t]) >> 16]++;
				break;
			case PASS_LOW:
				for (uint32_t t = 0; t < len; t++) {
					uint32_t key = key_of(r[t]);
					if (key >> 16 == B)
						hist[key & 0xffff]++;
				}
				break;
			case PASS_MARK:
				for (uint32_t t = 0; t < len; t++) {
					uint32_t key = key_of(r[t]);
					if (key < T || (key == T && taken < need)) {
						taken += key == T;
						mark[k] = 1;
						mark[l + t] = 1;
					}
				}
				break;
			}
		}
	}
	return EC_OK;
}

int select_exhaustive(struct select_ws *ws, const struct ec_motion *m, uint32_t n,
		      double fraction, uint32_t *out, uint32_t cap, uint32_t *n_out,
		      struct select_exhaustive_report *rep, const atomic_int *cancel)
{
	if (!ws || !m || !out || !n_out)
		return EC_EARG;
	if (!(fraction > 0 && fraction <= 1))
		return EC_EARG;
	if (n > SELECT_MAX_MOTIONS)
		return EC_ECAPACITY;
	if (n < 2)
		return EC_ENUMERIC;
	if (cancel_requested(cancel))
		return EC_ESTATE;
	float *x = ws->u.ex.x, *y = ws->u.ex.y, *z = ws->u.ex.z;
	uint32_t *hist = ws->u.ex.hist;
	uint8_t *mark = ws->u.ex.mark;
	for (uint32_t k = 0; k < n; k++) {
		const float *a = m[k].axis;
		if (!isfinite(a[0]) || !isfinite(a[1]) || !isfinite(a[2]))
			return EC_ENUMERIC;
		x[k] = a[0];
		y[k] = a[1];
		z[k] = a[2];
	}
	uint64_t pairs = (uint64_t)n * (n - 1) / 2;
	double want = ceil(fraction * (double)pairs);
	uint64_t kept = want < 1 ? 1 : want > (double)pairs ? pairs : (uint64_t)want;
	int rc;
	/* pass 1: top 16 bits */
	memset(hist, 0, sizeof(ws->u.ex.hist));
	if ((rc = rate_pass(ws, n, PASS_HIGH, 0, 0, 0, cancel)) != EC_OK)
		return rc;
	uint64_t below = 0;
	uint32_t B = 0;
	while (below + hist[B] < kept)
		below += hist[B++];
	uint64_t need = kept - below;

	/* pass 2: low 16 bits inside bucket B */
	memset(hist, 0, sizeof(ws->u.ex.hist));
	if ((rc = rate_pass(ws, n, PASS_LOW, B, 0, 0, cancel)) != EC_OK)
		return rc;
	uint32_t lo = 0;
	while (hist[lo] < need)
		need -= hist[lo++];
	uint32_t T = B << 16 | lo;

	/* pass 3: mark the motions of the kept pairs */
	memset(mark, 0, n);
	if ((rc = rate_pass(ws, n, PASS_MARK, 0, T, need, cancel)) != EC_OK)
		return rc;
	uint32_t c = 0;
	for (uint32_t k = 0; k < n; k++)
		c += mark[k];
	if (c > cap)
		return EC_ECAPACITY;
	c = 0;
	for (uint32_t k = 0; k < n; k++)
		if (mark[k])
			out[c++] = k;
	*n_out = c;
	if (rep) {
		float th;
		memcpy(&th, &T, sizeof(th));
		rep->pairs = pairs;
		rep->kept = kept;
		rep->threshold = th;
	}
	return EC_OK;
}
