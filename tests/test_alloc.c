/*
 * test_alloc.c — no heap allocation on the calibration path: relative motions ->
 * screw congruence gate -> linear solve (Givens accumulation, Eigen 8x8 SVD through
 * the shim) -> robust refinement, on a 270-frame session with outliers; and a whole
 * calib_run (motions, gate, VQ selection, solve with the frame refinement, quality
 * measures, truth error) with the default options, the motion refinement and the
 * other CGA selections; and a whole timeoffset_calibrate (coarse offset, pairing, joint
 * refinement of X, G and the offset, the calibrations around it).
 *
 * Linked with -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free (the
 * LDFLAGS_test_alloc line of the Makefile): every call from our objects, the library
 * and the C++ shim included, goes through the counters below. Counting is armed only
 * around the calibration, so cmocka's own allocations do not count. A sanity test
 * proves the wrapping is in effect (a deliberate malloc is counted).
 */
#include "ec_test.h"

#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/handeye.h"
#include "endocal/motion.h"
#include "endocal/timeoffset.h"

#include "handeye_synth.h"

void *__real_malloc(size_t n);
void *__real_calloc(size_t k, size_t n);
void *__real_realloc(void *p, size_t n);
void __real_free(void *p);
void *__wrap_malloc(size_t n);
void *__wrap_calloc(size_t k, size_t n);
void *__wrap_realloc(void *p, size_t n);
void __wrap_free(void *p);

/* volatile: GCC knows malloc as a builtin that touches no user memory, and would
 * otherwise move these stores and loads across the calls it counts */
static volatile int armed;
static volatile unsigned long n_alloc, n_free;

void *__wrap_malloc(size_t n)
{
	n_alloc = n_alloc + (unsigned long)armed;
	return __real_malloc(n);
}

void *__wrap_calloc(size_t k, size_t n)
{
	n_alloc = n_alloc + (unsigned long)armed;
	return __real_calloc(k, n);
}

void *__wrap_realloc(void *p, size_t n)
{
	n_alloc = n_alloc + (unsigned long)armed;
	return __real_realloc(p, n);
}

void __wrap_free(void *p)
{
	n_free = n_free + (unsigned long)(armed && p);
	__real_free(p);
}

static struct ec_session S;
static struct ec_motion M[EC_MAX_MOTIONS];
static struct calib_work W;

static void test_counting_works(void **state)
{
	(void)state;
	n_alloc = n_free = 0;
	armed = 1;
	/* through volatile pointers, so that the compiler cannot elide the pair */
	void *(*volatile do_malloc)(size_t) = malloc;
	void (*volatile do_free)(void *) = free;
	void *volatile p = do_malloc(16);
	do_free(p);
	armed = 0;
	assert_int_equal(n_alloc, 1);
	assert_int_equal(n_free, 1);
}

static void test_whole_calibration_allocates_nothing(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(270, 61);
	c.outlier_frac = 0.05;
	synth_session(&c, &S, &X, NULL);
	uint32_t n = 0;
	struct ec_motion_build_report br;
	struct ec_gate_report gr;
	struct handeye_result r;
	n_alloc = n_free = 0;
	armed = 1;
	int rc1 = ec_motion_build(&S, 15.0 * M_PI / 180.0, M, EC_MAX_MOTIONS, &n, &br);
	int rc2 = ec_motion_gate(&S, M, &n, NULL, &gr);
	/* every 60th motion stands in for the selection (vq has its own allocation test) */
	uint32_t k = 0;
	for (uint32_t i = 0; i < n; i += 60)
		M[k++] = M[i];
	int rc3 = handeye_solve(&S, M, k, NULL, &r);
	armed = 0;
	assert_int_equal(rc1, EC_OK);
	assert_int_equal(rc2, EC_OK);
	assert_int_equal(rc3, EC_OK);
	assert_int_equal(r.refined, 1);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < 0.2);
	assert_int_equal(n_alloc, 0);
	assert_int_equal(n_free, 0);
}

static void run_calib_counted(const struct calib_options *o, struct ec_pose X)
{
	struct calib_report r;
	n_alloc = n_free = 0;
	armed = 1;
	int rc = calib_run(&S, o, &W, &r);
	armed = 0;
	assert_int_equal(rc, EC_OK);
	assert_int_equal(n_alloc, 0);
	assert_int_equal(n_free, 0);
	assert_true(r.have_truth);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < 0.2);
	if (o->select == CALIB_SELECT_VQ)
		assert_true(r.codebook_size > 0 && r.motions_used > 0);
}

static void test_calib_run_allocates_nothing(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(270, 62);
	c.outlier_frac = 0.05;
	synth_session(&c, &S, &X, NULL);
	struct calib_options o;
	calib_options_default(&o);   /* CGA + VQ, gate, frame refinement, quality on */
	o.have_truth = 1;
	o.X_truth = X;
	run_calib_counted(&o, X);
	assert_true(W.report.he.refined && W.report.he.have_G && W.report.have_quality);
	o.he.refine_frames = 0;      /* the motion refinement */
	run_calib_counted(&o, X);
	o.he.refine_frames = 1;
	o.refine_all_frames = 0;
	run_calib_counted(&o, X);
	o.refine_all_frames = 1;
	o.select = CALIB_SELECT_ALL;
	run_calib_counted(&o, X);
	o.method = CALIB_TSAI;
	run_calib_counted(&o, X);
}

static struct sync_sample hand[EC_MAX_FRAMES], eye[EC_MAX_FRAMES];
static struct timeoffset_work TW;
static struct ec_session P;

static void test_timeoffset_calibrate_allocates_nothing(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(270, 63);
	synth_session(&c, &S, &X, NULL);
	/* the session's poses as two streams, the camera stamped 20 ms late */
	for (uint32_t i = 0; i < S.n; i++) {
		hand[i] = (struct sync_sample){S.pair[i].t_ns, 1, S.pair[i].H};
		eye[i] = (struct sync_sample){S.pair[i].t_ns + 20000000, 1, S.pair[i].E};
	}
	struct calib_options o;
	calib_options_default(&o);
	struct calib_report r;
	struct timeoffset_calib tc;
	n_alloc = n_free = 0;
	armed = 1;
	int rc = timeoffset_calibrate(hand, S.n, eye, S.n, NULL, 1, 0, &o, &W, &TW, &P, &r, &tc);
	armed = 0;
	if (rc != EC_OK)
		fail_msg("timeoffset_calibrate: %d (stage %d, reason %d)", rc, (int)tc.stage, (int)tc.coarse.reason);
	print_message("timeoffset_calibrate: offset %.2f ms; %lu allocations, %lu frees\n", (double)tc.offset_ns * 1e-6,
		      n_alloc, n_free);
	assert_int_equal(n_alloc, 0);
	assert_int_equal(n_free, 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_counting_works),
		cmocka_unit_test(test_whole_calibration_allocates_nothing),
		cmocka_unit_test(test_calib_run_allocates_nothing),
		cmocka_unit_test(test_timeoffset_calibrate_allocates_nothing),
	};
	return cmocka_run_group_tests_name("alloc", tests, NULL, NULL);
}
