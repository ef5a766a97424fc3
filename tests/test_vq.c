/* test_vq.c — LBG quantization of axes: cells, selection, determinism, convergence,
 * agreement with the exhaustive search, few axes, and every return code. */
#include "ec_test.h"

#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include <time.h>

#include "endocal/ec.h"
#include "endocal/motion.h"
#include "endocal/vq.h"

#define TIE_TOL 1e-6      /* |dot| difference under which two codevectors tie (float codebook) */
#define MONO_TOL 1e-9     /* relative rounding allowed in "distortion never increases" */
#define SEED_QUALITY 0.10 /* two seeds: final distortions within 10 % */
#define SCHEDULE_QUALITY 0.05 /* loose intermediate stages / principal splits: final
                                 distortion at most 5 % above the textbook schedule */

static VQ_WORKSPACE_WITH(20000) wsb;   /* storage for the 20,000 axes of ax[] */
#define ws (wsb.ws)
static struct vq_result res, res2;
static float ax[20000][3];
static struct vq_index ix;

static uint64_t rs;
static double urand(void)
{
	rs ^= rs << 13;
	rs ^= rs >> 7;
	rs ^= rs << 17;
	return (double)(rs >> 11) * 0x1.0p-53;
}

static void set_axis(float *a, double x, double y, double z)
{
	double n = sqrt(x * x + y * y + z * z);
	double s = z < 0 ? -1 / n : 1 / n;
	a[0] = (float)(x * s);
	a[1] = (float)(y * s);
	a[2] = (float)(z * s);
}

/* uniform on the hemisphere */
static void uniform_axes(uint32_t n, uint64_t seed)
{
	rs = seed;
	for (uint32_t i = 0; i < n; i++) {
		double z = urand(), phi = 2 * M_PI * urand(), r = sqrt(1 - z * z);
		set_axis(ax[i], r * cos(phi), r * sin(phi), z);
	}
}

/* clumps of different spreads, as the axes of a hand-held session look */
static void clumped_axes(uint32_t n, uint64_t seed)
{
	rs = seed;
	double ctr[8][3];
	for (int c = 0; c < 8; c++) {
		double z = urand(), phi = 2 * M_PI * urand(), r = sqrt(1 - z * z);
		ctr[c][0] = r * cos(phi);
		ctr[c][1] = r * sin(phi);
		ctr[c][2] = z;
	}
	for (uint32_t i = 0; i < n; i++) {
		int c = (int)(urand() * 8);
		double sp = 0.05 + 0.1 * c;
		set_axis(ax[i], ctr[c][0] + sp * (urand() - 0.5), ctr[c][1] + sp * (urand() - 0.5),
			 ctr[c][2] + sp * (urand() - 0.5));
	}
}

static double adot(const float *a, const float *c)
{
	return fabs((double)a[0] * c[0] + (double)a[1] * c[1] + (double)a[2] * c[2]);
}

static struct vq_opts opts(uint32_t nrs, uint64_t seed)
{
	struct vq_opts o;
	vq_opts_default(&o);
	o.codebook_size = nrs;
	o.seed = seed;
	return o;
}

/* The properties every result must have, checked against its own codebook. */
static void check_result(uint32_t n, const struct vq_result *r)
{
	uint32_t K = r->n_codewords;
	assert_int_equal(r->n_points, n);
	assert_true(K >= 1 && K <= VQ_MAX_CODEBOOK);
	for (uint32_t j = 0; j < K; j++) {
		const float *c = r->codebook[j];
		assert_double_equal(sqrt((double)c[0] * c[0] + (double)c[1] * c[1] + (double)c[2] * c[2]), 1.0, 1e-6);
		assert_true(c[2] >= 0);
	}
	/* every axis is in the cell of its nearest codevector (ties within float rounding) */
	static uint32_t count[VQ_MAX_CODEBOOK];
	memset(count, 0, sizeof(count));
	double dsum = 0;
	for (uint32_t i = 0; i < n; i++) {
		uint32_t a = ws.cell[i];
		assert_true(a < K);
		double best = -1;
		for (uint32_t j = 0; j < K; j++) {
			double d = adot(ax[i], r->codebook[j]);
			best = d > best ? d : best;
		}
		assert_true(adot(ax[i], r->codebook[a]) >= best - TIE_TOL);
		count[a]++;
		dsum += 2 - 2 * adot(ax[i], r->codebook[a]);
	}
	assert_double_equal(r->distortion, dsum / n, 1e-5);
	/* per non-empty cell one motion, the member nearest to the codevector */
	uint32_t nonempty = 0;
	for (uint32_t j = 0; j < K; j++) {
		assert_int_equal(r->count[j], count[j]);
		if (count[j] == 0) {
			assert_int_equal(r->nearest[j], -1);
			continue;
		}
		nonempty++;
		int32_t m = r->nearest[j];
		assert_true(m >= 0 && (uint32_t)m < n);
		assert_int_equal(ws.cell[m], j);
		for (uint32_t i = 0; i < n; i++)
			if (ws.cell[i] == j)
				assert_true(adot(ax[i], r->codebook[j]) <= adot(ax[m], r->codebook[j]) + TIE_TOL);
	}
	assert_int_equal(r->n_selected, nonempty);
	for (uint32_t q = 0; q < r->n_selected; q++) {
		uint32_t m = r->selected[q];
		assert_int_equal(r->nearest[ws.cell[m]], (int32_t)m);
		if (q > 0)
			assert_true(r->selected[q - 1] < m);   /* ascending, so distinct */
	}
}

static void test_defaults(void **state)
{
	(void)state;
	struct vq_opts o;
	memset(&o, 0x55, sizeof(o));
	vq_opts_default(&o);
	assert_int_equal(o.codebook_size, VQ_DEFAULT_CODEBOOK);
	assert_double_equal(o.epsilon, 1e-4, 0);
	assert_double_equal(o.epsilon_split, 1e-2, 0);
	assert_int_equal(o.max_iter, VQ_DEFAULT_MAX_ITER);
	assert_int_equal(o.brute_force, 0);
	assert_int_equal(o.split_random, 0);
	vq_opts_default(NULL);   /* tolerated */
}

static void test_cells_and_selection(void **state)
{
	(void)state;
	uint32_t n = 3000;
	uniform_axes(n, 11);
	struct vq_opts o = opts(64, 1);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(res.n_codewords, 64);
	assert_int_equal(res.stages, 7);   /* 1, 2, 4, ..., 64 */
	assert_true(res.converged);
	check_result(n, &res);
	/* 3000 uniform axes fill all 64 cells */
	assert_int_equal(res.n_selected, 64);

	clumped_axes(n, 12);
	o = opts(100, 3);   /* not a power of two: 64 -> 100 */
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(res.n_codewords, 100);
	assert_int_equal(ws.history_k[ws.n_history - 1], 100);
	check_result(n, &res);
}

/* The bounds only skip work: the iterates are those of the exhaustive search. */
static void test_same_as_brute_force(void **state)
{
	(void)state;
	uint32_t n = 4000;
	static uint16_t cell[4000];
	for (int set = 0; set < 3; set++) {
		if (set != 1)
			clumped_axes(n, 21);
		else
			uniform_axes(n, 22);
		struct vq_opts o = opts(set == 1 ? 128 : 90, 5);
		o.split_random = set == 2;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
		memcpy(cell, ws.cell, sizeof(cell));
		o.brute_force = 1;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res2), EC_OK);
		assert_int_equal(res.iterations, res2.iterations);
		assert_int_equal(res.n_selected, res2.n_selected);
		assert_memory_equal(res.codebook, res2.codebook, sizeof(res.codebook[0]) * res.n_codewords);
		assert_memory_equal(res.selected, res2.selected, sizeof(res.selected[0]) * res.n_selected);
		assert_memory_equal(cell, ws.cell, sizeof(cell));
		assert_double_equal(res.distortion, res2.distortion, 1e-12);
		/* and the pruning did prune */
		assert_true(res.dots < res2.dots / 4);
	}
}

static void test_deterministic_per_seed(void **state)
{
	(void)state;
	uint32_t n = 5000;
	clumped_axes(n, 31);
	struct vq_opts o = opts(128, 77);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res2), EC_OK);
	assert_memory_equal(&res, &res2, sizeof(res));
	/* another seed: other split directions (random splits) or other starts of the
	 * power iteration, hence children in another order (principal splits) */
	for (int rnd = 0; rnd < 2; rnd++) {
		o.seed = 77;
		o.split_random = rnd;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
		o.seed = 78;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res2), EC_OK);
		check_result(n, &res2);
		int differ = 0;
		for (uint32_t j = 0; j < 128; j++)
			differ += fabs(res.codebook[j][0] - res2.codebook[j][0]) > 1e-3;
		assert_true(differ > 10);
		assert_true(fabs(res.distortion - res2.distortion) < SEED_QUALITY * res.distortion);
	}
}

/* Distortion never increases, stages double, and each stage stops exactly when the
 * relative change first falls below epsilon. */
static void test_convergence(void **state)
{
	(void)state;
	uint32_t n = 6000;
	clumped_axes(n, 41);
	for (int e = 0; e < 2; e++) {
		struct vq_opts o = opts(200, 9);
		o.epsilon = e ? 1e-2 : 1e-4;
		o.epsilon_split = o.epsilon;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
		assert_int_equal(ws.n_history, res.iterations);
		assert_int_equal(ws.history_k[0], 1);
		double prev = HUGE_VAL;
		for (uint32_t h = 0; h < ws.n_history; h++) {
			double D = ws.history[h];
			uint32_t k = ws.history_k[h];
			assert_true(D <= prev * (1 + MONO_TOL));
			int last_of_stage = h + 1 == ws.n_history || ws.history_k[h + 1] != k;
			int below = prev - D <= o.epsilon * D;
			assert_int_equal(below, last_of_stage);
			if (h > 0 && k != ws.history_k[h - 1])
				assert_int_equal(k, ws.history_k[h - 1] * 2 < 200 ? ws.history_k[h - 1] * 2 : 200);
			prev = D;
		}
		assert_int_equal(ws.history_k[ws.n_history - 1], 200);
		assert_true(res.distortion <= prev * (1 + MONO_TOL));   /* the final assignment */
		assert_true(res.converged);
		check_result(n, &res);
		if (e == 0)
			res2 = res;
	}
	/* a looser epsilon stops earlier (intermediate stages end elsewhere, so the final
	 * distortion is only of the same order, not necessarily larger) */
	assert_true(res.iterations < res2.iterations / 2);
	assert_true(fabs(res.distortion - res2.distortion) < 0.25 * res2.distortion);

	/* the default schedule: intermediate stages to epsilon_split, the last to epsilon */
	struct vq_opts o = opts(200, 9);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	double prev = HUGE_VAL;
	for (uint32_t h = 0; h < ws.n_history; h++) {
		double D = ws.history[h];
		uint32_t k = ws.history_k[h];
		assert_true(D <= prev * (1 + MONO_TOL));
		int last_of_stage = h + 1 == ws.n_history || ws.history_k[h + 1] != k;
		double eps = k == 200 ? o.epsilon : o.epsilon_split;
		assert_int_equal(prev - D <= eps * D, last_of_stage);
		prev = D;
	}
	assert_true(res.converged);
	check_result(n, &res);

	o = opts(200, 9);
	o.max_iter = 2;
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_false(res.converged);
	assert_true(res.iterations <= 2 * res.stages);
	check_result(n, &res);
}

/* The default schedule (loose intermediate stages, principal splits) against the
 * textbook one (every stage to epsilon, random splits): far fewer iterations, a final
 * distortion as low within SCHEDULE_QUALITY, on both kinds of axes and several seeds;
 * the final stage itself still runs to epsilon. */
static void test_schedule_quality(void **state)
{
	(void)state;
	uint32_t n = 6000;
	for (int set = 0; set < 2; set++) {
		if (set == 0)
			clumped_axes(n, 43);
		else
			uniform_axes(n, 44);
		uint32_t it_fast = 0, it_ref = 0;
		double d_fast = 0, d_ref = 0;
		for (uint64_t seed = 1; seed <= 3; seed++) {
			struct vq_opts o = opts(256, seed);
			assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
			check_result(n, &res);
			assert_true(res.converged);
			it_fast += res.iterations;
			d_fast += res.distortion;
			/* the last stage ended below epsilon, an intermediate one may not have */
			uint32_t h = ws.n_history - 1;
			assert_int_equal(ws.history_k[h], 256);
			assert_true(ws.history[h - 1] - ws.history[h] <= o.epsilon * ws.history[h]);
			o.epsilon_split = o.epsilon;
			o.split_random = 1;
			assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res2), EC_OK);
			it_ref += res2.iterations;
			d_ref += res2.distortion;
		}
		assert_true(it_fast < it_ref / 2);
		assert_true(d_fast <= d_ref * (1 + SCHEDULE_QUALITY));
	}
}

/* 10 frames give 45 motions: with N_rs = 500 every axis is its own codevector. */
static void test_few_axes(void **state)
{
	(void)state;
	uint32_t n = 45;
	uniform_axes(n, 51);
	struct vq_opts o = opts(500, 1);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(res.n_codewords, 45);
	assert_int_equal(res.n_selected, 45);
	assert_int_equal(res.stages, 0);
	for (uint32_t q = 0; q < 45; q++)
		assert_int_equal(res.selected[q], q);
	assert_true(res.distortion < 1e-12);
	check_result(n, &res);
	/* an exact duplicate (even with the other sign) joins the earlier axis's cell */
	ax[30][0] = -ax[7][0];
	ax[30][1] = -ax[7][1];
	ax[30][2] = -ax[7][2];
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(res.n_selected, 44);
	assert_int_equal(ws.cell[30], 7);
	assert_int_equal(res.nearest[30], -1);
	check_result(n, &res);
	/* one axis, one codevector */
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 1, &o, &res), EC_OK);
	assert_int_equal(res.n_selected, 1);
	/* n = N_rs + 1 trains normally */
	uniform_axes(501, 52);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 501, &o, &res), EC_OK);
	assert_int_equal(res.n_codewords, 500);
	check_result(501, &res);
}

/* Lines, not arrows: axes on both sides of the equator flip are one cluster. */
static void test_antipodal_axes_are_one_cluster(void **state)
{
	(void)state;
	uint32_t n = 600;
	rs = 61;
	for (uint32_t i = 0; i < n; i++) {
		double e = 0.02 * (urand() - 0.5), f = 0.02 * (urand() - 0.5);
		if (i % 3 == 2)
			set_axis(ax[i], e, f, 1);      /* near +z */
		else if (i % 3 == 1)
			set_axis(ax[i], -1, e, f);     /* near -x, either sign of z */
		else
			set_axis(ax[i], 1, e, f);      /* near +x */
	}
	struct vq_opts o = opts(2, 1);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	check_result(n, &res);
	for (uint32_t i = 0; i < n; i++)
		if (i % 3 != 2)
			assert_int_equal(ws.cell[i], ws.cell[0]);
		else
			assert_int_not_equal(ws.cell[i], ws.cell[0]);
	assert_true(res.distortion < 1e-3);
}

/* Axes whose sum is zero (either sign is allowed on input): the first codevector falls
 * back to the first axis, and the two lines present give two non-empty cells. */
static void test_zero_mean_axes(void **state)
{
	(void)state;
	uint32_t n = 40;
	for (uint32_t i = 0; i < n; i++) {
		float s = (i % 2) ? -1.0f : 1.0f;
		ax[i][0] = i < 20 ? s : 0.0f;
		ax[i][1] = i < 20 ? 0.0f : s;
		ax[i][2] = 0.0f;
	}
	struct vq_opts o = opts(4, 1);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	check_result(n, &res);
	assert_int_equal(res.n_selected, 2);
	assert_int_equal(res.selected[0], 0);
	assert_int_equal(res.selected[1], 20);
	assert_true(res.distortion < 1e-12);
}

/* Degenerate sets: one codevector, two, and a thousand copies of one axis (zero
 * distortion from the start: every stage ends at once, one cell holds everything). */
static void test_degenerate_sets(void **state)
{
	(void)state;
	uint32_t n = 3000;
	clumped_axes(n, 91);
	for (uint32_t nrs = 1; nrs <= 3; nrs++) {
		struct vq_opts o = opts(nrs, 2);
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
		assert_int_equal(res.n_codewords, nrs);
		check_result(n, &res);
		o.brute_force = 1;
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res2), EC_OK);
		assert_memory_equal(res.codebook, res2.codebook, sizeof(res.codebook[0]) * nrs);
	}
	n = 1000;
	for (uint32_t i = 0; i < n; i++)
		set_axis(ax[i], 0.3, -0.2, 0.9);
	struct vq_opts o = opts(64, 3);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(res.n_codewords, 64);
	assert_int_equal(res.n_selected, 1);
	assert_int_equal(res.selected[0], 0);
	assert_int_equal(res.count[ws.cell[0]], n);
	assert_true(res.distortion < 1e-12);
	assert_true(res.converged);
	assert_true(res.iterations <= 2 * res.stages);
}

/* An array of struct ec_motion is read in place through the stride. */
static void test_motion_stride(void **state)
{
	(void)state;
	static struct ec_motion m[2000];
	uint32_t n = 2000;
	clumped_axes(n, 71);
	for (uint32_t i = 0; i < n; i++) {
		m[i].i = (uint16_t)i;
		m[i].j = (uint16_t)(i + 1);
		memcpy(m[i].axis, ax[i], sizeof(m[i].axis));
		m[i].angle_rad = 1.0f;
	}
	struct vq_opts o = opts(50, 4);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(vq_train(&ws, &m[0].axis[0], sizeof(m[0]), n, &o, &res2), EC_OK);
	assert_memory_equal(&res, &res2, sizeof(res));
}

static void test_errors(void **state)
{
	(void)state;
	uniform_axes(100, 81);
	struct vq_opts o = opts(10, 1);
	memset(&res, 0xA5, sizeof(res));
	res2 = res;
	const size_t st = sizeof(ax[0]);
	assert_int_equal(vq_train(NULL, &ax[0][0], st, 100, &o, &res), EC_EARG);
	assert_int_equal(vq_train(&ws, NULL, st, 100, &o, &res), EC_EARG);
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &o, NULL), EC_EARG);
	assert_int_equal(vq_train(&ws, &ax[0][0], 8, 100, &o, &res), EC_EARG);
	assert_int_equal(vq_train(&ws, &ax[0][0], 13, 100, &o, &res), EC_EARG);
	struct vq_opts b = o;
	b.codebook_size = 0;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b = o;
	b.epsilon = 0;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b.epsilon = -1;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b.epsilon = NAN;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b.epsilon = INFINITY;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b = o;
	b.epsilon_split = 0;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b.epsilon_split = NAN;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b.epsilon_split = INFINITY;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b = o;
	b.max_iter = 0;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_EARG);
	b = o;
	b.codebook_size = VQ_MAX_CODEBOOK + 1;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &b, &res), EC_ECAPACITY);
	/* checked before the axes are read */
	assert_int_equal(vq_train(&ws, &ax[0][0], st, VQ_MAX_POINTS + 1, &o, &res), EC_ECAPACITY);
	assert_int_equal(ws.cap, 20000);
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 20001, &o, &res), EC_ECAPACITY);
	static struct vq_workspace unbound;   /* no storage: nothing fits */
	assert_int_equal(vq_train(&unbound, &ax[0][0], st, 1, &o, &res), EC_ECAPACITY);
	assert_int_equal(vq_workspace_init(&unbound, wsb.storage, VQ_STORAGE_BYTES(1) - 1), EC_EARG);
	assert_int_equal(vq_workspace_init(NULL, wsb.storage, sizeof wsb.storage), EC_EARG);
	assert_int_equal(vq_workspace_init(&unbound, NULL, sizeof wsb.storage), EC_EARG);
	assert_int_equal(vq_workspace_init(&unbound, wsb.storage + 3, VQ_STORAGE_BYTES(100) + 3), EC_OK);
	assert_int_equal(unbound.cap, 100);   /* misaligned storage: aligned inside */
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 0, &o, &res), EC_ENUMERIC);
	ax[37][1] = NAN;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &o, &res), EC_ENUMERIC);
	assert_int_equal(ws.bad_index, 37);
	ax[37][1] = 0;
	ax[37][0] = 0;
	ax[37][2] = 0;   /* zero axis */
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &o, &res), EC_ENUMERIC);
	assert_int_equal(ws.bad_index, 37);
	set_axis(ax[37], 1, 2, 3);
	for (int c = 0; c < 3; c++)
		ax[52][c] *= 1.01f;   /* not unit */
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &o, &res), EC_ENUMERIC);
	assert_int_equal(ws.bad_index, 52);
	set_axis(ax[52], 1, 1, 1);
	ax[60][0] = INFINITY;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, &o, &res), EC_ENUMERIC);
	assert_int_equal(ws.bad_index, 60);
	assert_memory_equal(&res, &res2, sizeof(res));   /* untouched by every failure */
	set_axis(ax[60], 3, 2, 1);
	/* slightly off unit (within VQ_UNIT_TOL) is accepted and renormalized */
	ax[61][0] *= 1.0005f;
	assert_int_equal(vq_train(&ws, &ax[0][0], st, 100, NULL, &res), EC_OK);   /* NULL: defaults */
	assert_int_equal(res.n_codewords, 100);
}

/* Cancel: a flag already set stops the call before any work, a flag set by another
 * thread while the Lloyd iterations run stops them; the result is untouched both
 * times. The threaded run is brute force to epsilon 1e-12 over 1024 codevectors, so
 * it would run for many seconds if the iterations did not read the flag. */
static atomic_int cancel_flag;
static atomic_int cancel_started;
static int cancel_rc;

static void *cancel_worker(void *arg)
{
	struct vq_opts *o = arg;
	atomic_store(&cancel_started, 1);
	cancel_rc = vq_train(&ws, &ax[0][0], sizeof(ax[0]), 20000, o, &res);
	return NULL;
}

static void test_cancel(void **state)
{
	(void)state;
	uniform_axes(20000, 91);
	struct vq_opts o = opts(64, 1);
	assert_null(o.cancel);   /* the default: never cancelled */
	atomic_store(&cancel_flag, 1);
	o.cancel = &cancel_flag;
	memset(&res, 0xA5, sizeof(res));
	res2 = res;
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 20000, &o, &res), EC_ESTATE);
	assert_memory_equal(&res, &res2, sizeof(res));
	/* the few-axes path (n <= N_rs) too */
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 50, &o, &res), EC_ESTATE);
	assert_memory_equal(&res, &res2, sizeof(res));
	/* arguments are checked before the flag */
	o.max_iter = 0;
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 20000, &o, &res), EC_EARG);
	/* a flag that is clear changes nothing: the same result as without one */
	atomic_store(&cancel_flag, 0);
	o = opts(64, 1);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 20000, &o, &res2), EC_OK);
	o.cancel = &cancel_flag;
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), 20000, &o, &res), EC_OK);
	assert_memory_equal(&res, &res2, sizeof(res));

	/* set while the iterations run */
	o = opts(VQ_MAX_CODEBOOK, 1);
	o.epsilon = o.epsilon_split = 1e-12;
	o.brute_force = 1;
	o.cancel = &cancel_flag;
	memset(&res, 0xA5, sizeof(res));
	res2 = res;
	atomic_store(&cancel_started, 0);
	pthread_t th;
	assert_int_equal(pthread_create(&th, NULL, cancel_worker, &o), 0);
	while (!atomic_load(&cancel_started))
		sched_yield();
	nanosleep(&(struct timespec){0, 20 * 1000 * 1000}, NULL);
	atomic_store(&cancel_flag, 1);
	assert_int_equal(pthread_join(th, NULL), 0);
	assert_int_equal(cancel_rc, EC_ESTATE);
	assert_memory_equal(&res, &res2, sizeof(res));
	print_message("cancelled after %u Lloyd iterations\n", ws.n_history);
	atomic_store(&cancel_flag, 0);
}


/* brute-force nearest codevector in double, ties to the lower index (vq.h's measure) */
static uint32_t brute_nearest(const struct vq_workspace *w, double x, double y, double z, double *dot)
{
	uint32_t b = 0;
	double bd = -1;
	for (uint32_t j = 0; j < w->k; j++) {
		double d = fabs(x * w->cw[j][0] + y * w->cw[j][1] + z * w->cw[j][2]);
		if (d > bd) {
			bd = d;
			b = j;
		}
	}
	*dot = bd;
	return b;
}

/* The sphere index gives the exhaustive search's codevector for every axis: trained
 * codebooks of several sizes, random unit axes of both signs, axes on the cubes' faces
 * and on the equator, the codevectors themselves, and non-unit axes (scan fallback). */
static void test_index_same_as_scan(void **state)
{
	(void)state;
	static const uint32_t sizes[] = {1, 2, 7, 64, 500, VQ_MAX_CODEBOOK};
	uint32_t n = 20000;
	rs = 77;
	for (uint32_t i = 0; i < n; i++)
		set_axis(ax[i], urand() - 0.5, urand() - 0.5, urand() - 0.5);
	for (size_t t = 0; t < sizeof(sizes) / sizeof(sizes[0]); t++) {
		struct vq_opts o = opts(sizes[t], 3);
		assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
		assert_int_equal(vq_index_build(&ix, &ws), EC_OK);
		assert_int_equal(ix.k, sizes[t]);
		uint32_t bad = 0, probes = 0;
		for (uint32_t q = 0; q < 60000; q++) {
			double x = 2 * urand() - 1, y = 2 * urand() - 1, z = 2 * urand() - 1;
			if (q % 3 == 1) /* on a face between cubes: a coordinate on the grid */
				x = -1.0 + (double)(rs % (VQ_INDEX_G + 1)) * (2.0 / VQ_INDEX_G);
			if (q % 5 == 2)
				z = 0;
			double nn = sqrt(x * x + y * y + z * z);
			if (!(nn > 1e-3))
				continue;
			x /= nn, y /= nn, z /= nn;
			double scale = q % 7 == 3 ? 1.7 : 1.0;   /* not unit: answered by the scan */
			double d1, d2;
			uint32_t a = vq_index_nearest(&ix, scale * x, scale * y, scale * z, &d1);
			uint32_t b = brute_nearest(&ws, scale * x, scale * y, scale * z, &d2);
			bad += a != b || d1 != d2;
			/* with a guess: the true answer, a random codevector, or none */
			uint32_t hint = q % 3 == 0 ? b : q % 3 == 1 ? (uint32_t)(rs % ws.k) : UINT32_MAX;
			double d3;
			uint32_t c = vq_index_nearest_hint(&ix, scale * x, scale * y, scale * z, hint, &d3);
			bad += c != b || fabs(d3 - d2) > 0;
			probes++;
		}
		for (uint32_t j = 0; j < ws.k; j++) {   /* the codevectors themselves, and negated */
			double d1, d2;
			uint32_t a = vq_index_nearest(&ix, -ws.cw[j][0], -ws.cw[j][1], -ws.cw[j][2], &d1);
			uint32_t b = brute_nearest(&ws, -ws.cw[j][0], -ws.cw[j][1], -ws.cw[j][2], &d2);
			bad += a != b || d1 != d2;
		}
		print_message("K = %u: %u probes, %u cubes built, %u index entries, %u cubes scanning\n", ws.k,
			      probes, ix.n_built, ix.n_entries, ix.n_full);
		assert_int_equal(bad, 0);
	}
	assert_int_equal(vq_index_build(NULL, &ws), EC_EARG);
	assert_int_equal(vq_index_build(&ix, NULL), EC_EARG);
}

/* A dense codebook (500 codevectors trained on a cap of 0.15 rad, ~0.01 apart: several
 * in one cube, as around the density peaks of a long session) and axes in that cap: the
 * list's early exit must not skip a point nearer than the first (cube_list keeps
 * |m - c| - r negative for points inside the cube's radius). */
static void test_index_dense_codebook(void **state)
{
	(void)state;
	uint32_t n = 20000, bad = 0;
	rs = 4242;
	for (uint32_t i = 0; i < n; i++)
		set_axis(ax[i], 0.3 * (urand() - 0.5), 0.3 * (urand() - 0.5), 1.0);
	struct vq_opts o = opts(500, 7);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(vq_index_build(&ix, &ws), EC_OK);
	for (uint32_t q = 0; q < 200000; q++) {
		double x = 0.3 * (urand() - 0.5), y = 0.3 * (urand() - 0.5), z = 1.0, nn = sqrt(x * x + y * y + z * z);
		x /= nn, y /= nn, z /= nn;
		double d1, d2;
		uint32_t a = vq_index_nearest(&ix, x, y, z, &d1);
		uint32_t b = brute_nearest(&ws, x, y, z, &d2);
		bad += a != b || d1 != d2;
	}
	print_message("dense: %u cubes built, %u index entries, %u wrong\n", ix.n_built, ix.n_entries, bad);
	assert_int_equal(bad, 0);
}

/* vq_index_offer keeps per codevector the first axis of largest |a . c| among those
 * nearest it, as the exhaustive search over every axis does, while cubes die: random
 * axes of both signs, bursts of axes around a few points (a trajectory's rows), exact
 * repeats (ties: the first stays), axes on the cubes' faces and non-unit ones; and
 * vq_index_offer_axes on the same axes in batches gives the same raises. */
#define OFFER_N 400000
static float fa[OFFER_N][4];
static struct vq_index ix2;

static void test_offer_same_as_scan(void **state)
{
	(void)state;
	static double bd[VQ_MAX_CODEBOOK];
	static int32_t bi[VQ_MAX_CODEBOOK], oi[VQ_MAX_CODEBOOK], oi2[VQ_MAX_CODEBOOK];
	static uint32_t at[1000], cell[1000];
	uint32_t n = 20000;
	rs = 91;
	for (uint32_t i = 0; i < n; i++)
		set_axis(ax[i], urand() - 0.5, urand() - 0.5, urand() - 0.5);
	struct vq_opts o = opts(500, 5);
	assert_int_equal(vq_train(&ws, &ax[0][0], sizeof(ax[0]), n, &o, &res), EC_OK);
	assert_int_equal(vq_index_build(&ix, &ws), EC_OK);
	assert_int_equal(vq_index_build(&ix2, &ws), EC_OK);
	for (uint32_t j = 0; j < ws.k; j++) {
		bd[j] = -1;
		bi[j] = oi[j] = oi2[j] = -1;
	}
	double px = 0, py = 0, pz = 1;
	for (int32_t q = 0; q < OFFER_N; q++) {
		double x, y, z;
		if (q % 11 == 0 && q > 0) {   /* a repeat of the last axis: a tie */
			memcpy(fa[q], fa[q - 1], sizeof(fa[q]));
			continue;
		}
		do {
			if (q % 4 == 0) {
				x = 2 * urand() - 1, y = 2 * urand() - 1, z = 2 * urand() - 1;
				if (q % 3 == 1)
					x = -1.0 + (double)(rs % (VQ_INDEX_G + 1)) * (2.0 / VQ_INDEX_G);
			} else {   /* near a point that wanders: neighbouring axes, as along a row */
				if (q % 1000 == 1)
					px = 2 * urand() - 1, py = 2 * urand() - 1, pz = 2 * urand() - 1;
				x = px + 0.05 * (urand() - 0.5), y = py + 0.05 * (urand() - 0.5),
				z = pz + 0.05 * (urand() - 0.5);
			}
		} while (!(sqrt(x * x + y * y + z * z) > 1e-3));
		double nn = sqrt(x * x + y * y + z * z) / (q % 97 == 5 ? 1.3 : 1.0);   /* not unit: the scan */
		fa[q][0] = (float)(x / nn), fa[q][1] = (float)(y / nn), fa[q][2] = (float)(z / nn);
	}
	uint32_t hint = UINT32_MAX, hint2 = UINT32_MAX, bad = 0, raised = 0;
	for (int32_t q = 0; q < OFFER_N; q++) {
		double x = fa[q][0], y = fa[q][1], z = fa[q][2], d;
		uint32_t b = brute_nearest(&ws, x, y, z, &d);
		int up = d > bd[b];
		if (up) {
			bd[b] = d;
			bi[b] = q;
		}
		uint32_t c = vq_index_offer(&ix, x, y, z, &hint);
		bad += up ? c != b : c != VQ_INDEX_NONE;
		if (c != VQ_INDEX_NONE) {
			oi[c] = q;
			raised++;
		}
	}
	for (uint32_t q = 0; q < OFFER_N; q += 1000) {
		uint32_t nr = vq_index_offer_axes(&ix2, fa[q], sizeof(fa[0]), 1000, &hint2, at, cell);
		for (uint32_t r = 0; r < nr; r++)
			oi2[cell[r]] = (int32_t)(q + at[r]);
	}
	for (uint32_t j = 0; j < ws.k; j++)
		bad += oi[j] != bi[j] || ix.best[j] != bd[j] || oi2[j] != bi[j] || ix2.best[j] != bd[j];
	print_message("offer: %u raises, %u cubes built, %u dead (batches: %u dead)\n", raised, ix.n_built,
		      ix.n_dead, ix2.n_dead);
	assert_int_equal(bad, 0);
	assert_true(ix.n_dead > 100);   /* the shortcut was taken */
}

int main(void)
{
	if (vq_workspace_init(&ws, wsb.storage, sizeof wsb.storage) != EC_OK)
		return 1;
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_defaults),
		cmocka_unit_test(test_cells_and_selection),
		cmocka_unit_test(test_same_as_brute_force),
		cmocka_unit_test(test_deterministic_per_seed),
		cmocka_unit_test(test_convergence),
		cmocka_unit_test(test_schedule_quality),
		cmocka_unit_test(test_few_axes),
		cmocka_unit_test(test_antipodal_axes_are_one_cluster),
		cmocka_unit_test(test_zero_mean_axes),
		cmocka_unit_test(test_degenerate_sets),
		cmocka_unit_test(test_motion_stride),
		cmocka_unit_test(test_errors),
		cmocka_unit_test(test_cancel),
		cmocka_unit_test(test_index_same_as_scan),
		cmocka_unit_test(test_index_dense_codebook),
		cmocka_unit_test(test_offer_same_as_scan),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
