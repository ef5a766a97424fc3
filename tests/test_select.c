/* test_select.c — the VQ, temporal and exhaustive selections on hand-made and random
 * motion sets with known answers, and every return code. */
#include "ec_test.h"

#include <stdatomic.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/motion.h"
#include "endocal/select.h"

static struct select_ws ws;
static struct ec_motion mo[2000];
static uint32_t out[2000], out2[2000];

static uint64_t rs;
static double urand(void)
{
	rs ^= rs << 13;
	rs ^= rs >> 7;
	rs ^= rs << 17;
	return (double)(rs >> 11) * 0x1.0p-53;
}

static void set_motion(struct ec_motion *m, uint16_t i, uint16_t j, double x, double y, double z)
{
	double n = sqrt(x * x + y * y + z * z), s = z < 0 ? -1 / n : 1 / n;
	m->i = i;
	m->j = j;
	m->axis[0] = (float)(x * s);
	m->axis[1] = (float)(y * s);
	m->axis[2] = (float)(z * s);
	m->angle_rad = 0.5f;
}

/* all motions (i, j), i < j, of nf frames with random axes, in the order i then j */
static uint32_t all_pairs(uint32_t nf, uint64_t seed)
{
	uint32_t c = 0;
	rs = seed;
	for (uint32_t i = 0; i < nf; i++)
		for (uint32_t j = i + 1; j < nf; j++)
			set_motion(&mo[c++], (uint16_t)i, (uint16_t)j, urand() - 0.5, urand() - 0.5,
				   urand() - 0.5);
	return c;
}

static void test_temporal(void **state)
{
	(void)state;
	uint32_t n = 0;
	set_motion(&mo[0], 0, 1, 1, 0, 0);
	set_motion(&mo[1], 0, 2, 0, 1, 0);
	set_motion(&mo[2], 1, 2, 0, 0, 1);
	set_motion(&mo[3], 2, 3, 1, 1, 0);
	set_motion(&mo[4], 1, 3, 1, 0, 1);
	set_motion(&mo[5], 5, 6, 0, 1, 1);   /* frame 4 missing: (5, 6) is still consecutive */
	assert_int_equal(select_temporal(mo, 6, out, 10, &n), EC_OK);
	assert_int_equal(n, 4);
	assert_int_equal(out[0], 0);
	assert_int_equal(out[1], 2);
	assert_int_equal(out[2], 3);
	assert_int_equal(out[3], 5);
	/* 10 frames: 45 motions, 9 consecutive */
	uint32_t m = all_pairs(10, 3);
	assert_int_equal(m, 45);
	assert_int_equal(select_temporal(mo, m, out, 45, &n), EC_OK);
	assert_int_equal(n, 9);
	for (uint32_t q = 0; q < 9; q++) {
		assert_int_equal(mo[out[q]].i, q);
		assert_int_equal(mo[out[q]].j, q + 1);
	}
	/* none consecutive, and the empty array */
	assert_int_equal(select_temporal(&mo[1], 1, out, 10, &n), EC_OK);
	assert_int_equal(n, 0);
	assert_int_equal(select_temporal(NULL, 0, out, 10, &n), EC_OK);
	assert_int_equal(n, 0);
	/* errors leave the outputs untouched */
	n = 77;
	out[0] = 99;
	assert_int_equal(select_temporal(mo, m, out, 8, &n), EC_ECAPACITY);
	assert_int_equal(n, 77);
	assert_int_equal(out[0], 99);
	assert_int_equal(select_temporal(mo, EC_MAX_MOTIONS + 1, out, 10, &n), EC_ECAPACITY);
	assert_int_equal(select_temporal(NULL, 3, out, 10, &n), EC_EARG);
	assert_int_equal(select_temporal(mo, 3, NULL, 10, &n), EC_EARG);
	assert_int_equal(select_temporal(mo, 3, out, 10, NULL), EC_EARG);
	assert_int_equal(n, 77);
}

/* Four axes with known ratings: x, x turned 10 degrees about z, y, z. Pairs in order
 * (0,1) .985, (0,2) 0, (0,3) 0, (1,2) .174, (1,3) 0, (2,3) 0. */
static void test_exhaustive_hand_made(void **state)
{
	(void)state;
	double c = cos(10 * M_PI / 180), s = sin(10 * M_PI / 180);
	set_motion(&mo[0], 0, 1, 1, 0, 0);
	set_motion(&mo[1], 0, 2, c, s, 0);
	set_motion(&mo[2], 1, 2, 0, 1, 0);
	set_motion(&mo[3], 1, 3, 0, 0, 1);
	struct select_exhaustive_report rep;
	uint32_t n = 0;
	/* 0.15 * 6 -> 1 pair: the first rated 0, (0,2) */
	assert_int_equal(select_exhaustive(&ws, mo, 4, 0.15, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(rep.pairs, 6);
	assert_int_equal(rep.kept, 1);
	assert_double_equal(rep.threshold, 0, 0);
	assert_int_equal(n, 2);
	assert_int_equal(out[0], 0);
	assert_int_equal(out[1], 2);
	/* 2 pairs: (0,2), (0,3) */
	assert_int_equal(select_exhaustive(&ws, mo, 4, 0.3, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(n, 3);
	assert_int_equal(out[0], 0);
	assert_int_equal(out[1], 2);
	assert_int_equal(out[2], 3);
	/* 4 pairs: every zero-rated pair, so all four motions */
	assert_int_equal(select_exhaustive(&ws, mo, 4, 0.6, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(rep.kept, 4);
	assert_int_equal(n, 4);
	/* 5 pairs: the threshold becomes sin 10 degrees */
	assert_int_equal(select_exhaustive(&ws, mo, 4, 0.8, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(rep.kept, 5);
	assert_double_equal(rep.threshold, s, 1e-6);
	/* two parallel axes and one orthogonal: the parallel pair is never kept first */
	set_motion(&mo[0], 0, 1, 0, 0, 1);
	set_motion(&mo[1], 0, 2, 0, 0.01, 1);
	set_motion(&mo[2], 1, 2, 1, 0, 0);
	assert_int_equal(select_exhaustive(&ws, mo, 3, 0.5, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(rep.kept, 2);   /* (0,2) and (1,2) */
	assert_int_equal(n, 3);
	assert_int_equal(select_exhaustive(&ws, mo, 3, 0.3, out, 4, &n, &rep, NULL), EC_OK);
	assert_int_equal(n, 2);
	assert_int_equal(out[0], 0);   /* (0,2): rating exactly 0 */
	assert_int_equal(out[1], 2);
}

static int cmp_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;
	return (x > y) - (x < y);
}

/* Random axes against a reference that stores and sorts every rating. */
static void test_exhaustive_against_sorting(void **state)
{
	(void)state;
	static float rating[200000], sorted[200000];
	static uint8_t mark[2000];
	uint32_t nm = 400;
	rs = 5;
	for (uint32_t k = 0; k < nm; k++)
		set_motion(&mo[k], (uint16_t)k, (uint16_t)(k + 2), urand() - 0.5, urand() - 0.5,
			   urand() - 0.5);
	uint64_t P = 0;
	for (uint32_t k = 0; k < nm; k++)
		for (uint32_t l = k + 1; l < nm; l++) {
			const float *a = mo[k].axis, *b = mo[l].axis;
			rating[P++] = fabsf(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
		}
	memcpy(sorted, rating, sizeof(float) * P);
	qsort(sorted, P, sizeof(float), cmp_float);
	const double fr[] = {1e-4, 0.003, 0.02, 0.3, 1.0};
	for (int f = 0; f < 5; f++) {
		uint64_t kept = (uint64_t)ceil(fr[f] * (double)P);
		float th = sorted[kept - 1];
		uint64_t need = kept, q = 0;
		for (uint64_t p = 0; p < P; p++)
			need -= rating[p] < th;
		memset(mark, 0, sizeof(mark));
		for (uint32_t k = 0; k < nm; k++)
			for (uint32_t l = k + 1; l < nm; l++, q++)
				if (rating[q] < th || (rating[q] == th && need > 0)) {
					need -= rating[q] == th;
					mark[k] = mark[l] = 1;
				}
		struct select_exhaustive_report rep;
		uint32_t n = 0;
		assert_int_equal(select_exhaustive(&ws, mo, nm, fr[f], out, nm, &n, &rep, NULL), EC_OK);
		assert_int_equal(rep.pairs, P);
		assert_int_equal(rep.kept, kept);
		assert_double_equal(rep.threshold, th, 0);
		uint32_t c = 0;
		for (uint32_t k = 0; k < nm; k++)
			if (mark[k])
				assert_int_equal(out[c++], k);
		assert_int_equal(n, c);
	}
}

static void test_exhaustive_errors(void **state)
{
	(void)state;
	uint32_t m = all_pairs(10, 9), n = 55;
	out[0] = 1234;
	assert_int_equal(select_exhaustive(NULL, mo, m, 0.1, out, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, NULL, m, 0.1, out, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, NULL, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, out, m, NULL, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, m, 0, out, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, m, 1.5, out, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, m, NAN, out, m, &n, NULL, NULL), EC_EARG);
	assert_int_equal(select_exhaustive(&ws, mo, EC_MAX_MOTIONS + 1, 0.1, out, m, &n, NULL, NULL),
			 EC_ECAPACITY);
	assert_int_equal(select_exhaustive(&ws, mo, 1, 0.1, out, m, &n, NULL, NULL), EC_ENUMERIC);
	assert_int_equal(select_exhaustive(&ws, mo, 0, 0.1, out, m, &n, NULL, NULL), EC_ENUMERIC);
	/* all pairs kept: every motion returned; with too small a cap, nothing written */
	assert_int_equal(select_exhaustive(&ws, mo, m, 1.0, out, m - 1, &n, NULL, NULL), EC_ECAPACITY);
	assert_int_equal(n, 55);
	assert_int_equal(out[0], 1234);
	mo[20].axis[1] = NAN;
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, out, m, &n, NULL, NULL), EC_ENUMERIC);
	assert_int_equal(n, 55);
	mo[20].axis[1] = 0;
	assert_int_equal(select_exhaustive(&ws, mo, m, 1.0, out, m, &n, NULL, NULL), EC_OK);   /* rep NULL */
	assert_int_equal(n, m);
	/* cancelled before the first pass: nothing written; a clear flag changes nothing */
	static atomic_int cancel;
	atomic_store(&cancel, 1);
	n = 55;
	out[0] = 1234;
	struct select_exhaustive_report rep = {1, 2, 3};
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, out, m, &n, &rep, &cancel), EC_ESTATE);
	assert_int_equal(n, 55);
	assert_int_equal(out[0], 1234);
	assert_int_equal(rep.pairs, 1);
	assert_int_equal(select_exhaustive(&ws, mo, m, 0, out, m, &n, &rep, &cancel), EC_EARG);
	atomic_store(&cancel, 0);
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, out2, m, &n, NULL, NULL), EC_OK);
	uint32_t n2 = 0;
	assert_int_equal(select_exhaustive(&ws, mo, m, 0.1, out, m, &n2, NULL, &cancel), EC_OK);
	assert_int_equal(n2, n);
	assert_memory_equal(out, out2, n * sizeof out[0]);
}

static void test_vq_selection(void **state)
{
	(void)state;
	uint32_t n = 0;
	/* 10 frames -> 45 motions: the codebook adapts, every motion is kept */
	uint32_t m = all_pairs(10, 13);
	assert_int_equal(select_vq(&ws, mo, m, NULL, out, 500, &n), EC_OK);
	assert_int_equal(n, 45);
	for (uint32_t q = 0; q < 45; q++)
		assert_int_equal(out[q], q);
	assert_int_equal(ws.vq_result.n_codewords, 45);
	/* 60 frames -> 1770 motions, 64 codevectors: the result of vq_train, in place */
	m = all_pairs(60, 14);
	struct vq_opts o;
	vq_opts_default(&o);
	o.codebook_size = 64;
	assert_int_equal(select_vq(&ws, mo, m, &o, out, 64, &n), EC_OK);
	assert_int_equal(n, ws.vq_result.n_selected);
	assert_true(n > 50 && n <= 64);
	static VQ_WORKSPACE_WITH(2000) vw;
	static struct vq_result vr;
	assert_int_equal(vq_workspace_init(&vw.ws, vw.storage, sizeof vw.storage), EC_OK);
	assert_int_equal(vq_train(&vw.ws, &mo[0].axis[0], sizeof(mo[0]), m, &o, &vr), EC_OK);
	assert_int_equal(vr.n_selected, n);
	assert_memory_equal(vr.selected, out, sizeof(out[0]) * n);
	for (uint32_t q = 0; q < n; q++)
		assert_int_equal(ws.vq_result.nearest[ws.u.vq.ws.cell[out[q]]], (int32_t)out[q]);
	/* the selected axes are spread out: their closest pair is farther apart than the
	 * closest pair of as many motions taken in array order (random axes) */
	double vq_close = 0, seq_close = 0;
	for (uint32_t p = 0; p < n; p++)
		for (uint32_t q = p + 1; q < n; q++) {
			const float *a = mo[out[p]].axis, *b = mo[out[q]].axis;
			double d = fabs((double)a[0] * b[0] + (double)a[1] * b[1] + (double)a[2] * b[2]);
			vq_close = d > vq_close ? d : vq_close;
			a = mo[p].axis;
			b = mo[q].axis;
			d = fabs((double)a[0] * b[0] + (double)a[1] * b[1] + (double)a[2] * b[2]);
			seq_close = d > seq_close ? d : seq_close;
		}
	assert_true(acos(vq_close) > 2 * acos(seq_close));
	/* errors */
	memcpy(out2, out, sizeof(out2));
	uint32_t keep = n;
	assert_int_equal(select_vq(&ws, mo, m, &o, out, n - 1, &n), EC_ECAPACITY);
	assert_int_equal(n, keep);
	assert_memory_equal(out, out2, sizeof(out2));
	assert_int_equal(select_vq(NULL, mo, m, &o, out, 64, &n), EC_EARG);
	assert_int_equal(select_vq(&ws, NULL, m, &o, out, 64, &n), EC_EARG);
	assert_int_equal(select_vq(&ws, mo, m, &o, NULL, 64, &n), EC_EARG);
	assert_int_equal(select_vq(&ws, mo, m, &o, out, 64, NULL), EC_EARG);
	assert_int_equal(select_vq(&ws, mo, EC_MAX_MOTIONS + 1, &o, out, 64, &n), EC_ECAPACITY);
	assert_int_equal(select_vq(&ws, mo, 0, &o, out, 64, &n), EC_ENUMERIC);
	o.codebook_size = 0;
	assert_int_equal(select_vq(&ws, mo, m, &o, out, 64, &n), EC_EARG);
	o.codebook_size = VQ_MAX_CODEBOOK + 1;
	assert_int_equal(select_vq(&ws, mo, m, &o, out, 64, &n), EC_ECAPACITY);
	mo[7].axis[0] = 2;
	o.codebook_size = 64;
	assert_int_equal(select_vq(&ws, mo, m, &o, out, 64, &n), EC_ENUMERIC);
	assert_int_equal(ws.u.vq.ws.bad_index, 7);
	assert_int_equal(n, keep);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_temporal),
		cmocka_unit_test(test_exhaustive_hand_made),
		cmocka_unit_test(test_exhaustive_against_sorting),
		cmocka_unit_test(test_exhaustive_errors),
		cmocka_unit_test(test_vq_selection),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
