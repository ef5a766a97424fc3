/*
 * test_alloc.c — no heap allocation on the calibration path: relative motions ->
 * screw congruence gate -> linear solve (Givens accumulation, Eigen 8x8 SVD through
 * the shim) -> robust refinement, on a 270-frame session with outliers; and a whole
 * calib_run (motions generated from the frames, gate, VQ on a sample with the sphere
 * index, solve with the frame refinement, quality measures, truth error) with the
 * default options, the motion refinement, and every selection (VQ, ALL, TEMPORAL,
 * EXHAUSTIVE), on sessions both below and above the size where the VQ stores its
 * candidates (16 x 4096 pairs); and a whole timeoffset_calibrate (coarse offset, pairing,
 * joint refinement of X, G and the offset, the calibrations around it).
 *
 * How it sees allocations: this executable defines the allocator itself
 * (alloc_count.h, shared with test_daemon_alloc.c), so besides our objects it counts
 * the allocations of the shared libraries too: libstdc++'s operator new and new[]
 * (Eigen's heap objects), OpenCV's aligned buffers (posix_memalign), and glibc's own
 * strdup, strndup, asprintf, fopen... test_counting_works proves each of those routes
 * counts. Counting is armed only around the calibration (cmocka allocates too), for
 * every thread of the process.
 *
 * What it cannot see: memory mapped directly with mmap/brk (no library on this path
 * does), allocations made inside glibc through its private __libc_malloc (dlopen and
 * dlerror, thread creation's stack cache: none of them runs here), stack use (alloca,
 * VLAs, large locals: handeye.h and motion.h state their stack bounds), and static
 * storage (struct calib_work is static by design). Under AddressSanitizer (SAN=1) the
 * sanitizer owns the allocator: the replacement is left out and the counting tests
 * are skipped there (test_counting_works says so).
 */
#include "ec_test.h"

#include <dlfcn.h>
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/handeye.h"
#include "endocal/motion.h"
#include "endocal/timeoffset.h"

#include "handeye_synth.h"

#include "alloc_count.h"

#define COUNTING ALLOC_COUNTING

static struct ec_session S;
static struct ec_motion M[EC_MAX_MOTIONS];
static struct calib_work W;

static void test_counting_works(void **state)
{
	(void)state;
	if (!COUNTING) {
		print_message("built with AddressSanitizer: the sanitizer owns the allocator, not counted\n");
		skip();
	}
	/* through volatile pointers, so that the compiler cannot elide the calls */
	void *(*volatile do_malloc)(size_t) = malloc;
	void (*volatile do_free)(void *) = free;
	int (*volatile do_pm)(void **, size_t, size_t) = posix_memalign;
	void *(*volatile do_aa)(size_t, size_t) = aligned_alloc;
	char *(*volatile do_strdup)(const char *) = strdup;
	/* libstdc++'s operator new / delete (what Eigen's heap objects would call) */
	void *(*op_new)(size_t) = (void *(*)(size_t))dlsym(RTLD_DEFAULT, "_Znwm");
	void (*op_delete)(void *) = (void (*)(void *))dlsym(RTLD_DEFAULT, "_ZdlPv");
	assert_non_null(op_new);
	assert_non_null(op_delete);
	struct {
		const char *what;
		int n;
	} r[6];
	int k = 0;
#define ROUTE(name, stmt)                              \
	do {                                           \
		n_alloc = n_free = 0;                  \
		armed = 1;                             \
		stmt;                                  \
		armed = 0;                             \
		r[k].what = name;                      \
		r[k++].n = (int)(n_alloc + n_free);    \
	} while (0)
	ROUTE("malloc", { void *volatile p = do_malloc(16); do_free(p); });
	ROUTE("posix_memalign", { void *p = NULL; if (!do_pm(&p, 64, 100)) do_free(p); });
	ROUTE("aligned_alloc", { void *volatile p = do_aa(64, 128); do_free(p); });
	ROUTE("strdup", { char *volatile p = do_strdup("endocal"); do_free(p); });
	ROUTE("operator new", { void *volatile p = op_new(24); op_delete(p); });
	ROUTE("fopen", { FILE *f = fopen("/dev/null", "r"); if (f) fclose(f); });
#undef ROUTE
	for (int q = 0; q < k; q++) {
		print_message("%-15s %d allocator calls counted\n", r[q].what, r[q].n);
		assert_true(r[q].n >= 2);   /* the allocation and its release */
	}
}

static void test_whole_calibration_allocates_nothing(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(270, 61);
	c.outlier_frac = 0.05;
	synth_session(&c, &S, &X, NULL);
	if (!COUNTING)
		skip();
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

static void run_calib_counted(const struct calib_options *o, struct ec_pose X, double max_deg)
{
	if (!COUNTING)
		skip();
	struct calib_report r;
	n_alloc = n_free = 0;
	armed = 1;
	int rc = calib_run(&S, o, &W, &r);
	armed = 0;
	assert_int_equal(rc, EC_OK);
	assert_int_equal(n_alloc, 0);
	assert_int_equal(n_free, 0);
	assert_true(r.have_truth);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < max_deg);
	if (o->select == CALIB_SELECT_VQ)
		assert_true(r.codebook_size > 0 && r.motions_used > 0);
}

/* A synthetic session of frames into S (outliers: fraction of misdetected boards), and
 * the default options (CGA + VQ, gate, frame refinement, quality) with its truth. */
static struct ec_pose session_and_defaults(uint32_t frames, uint64_t seed, double outliers, struct calib_options *o)
{
	struct ec_pose X;
	struct synth_cfg c = synth_default(frames, seed);
	c.outlier_frac = outliers;
	synth_session(&c, &S, &X, NULL);
	calib_options_default(o);
	o->have_truth = 1;
	o->X_truth = X;
	return X;
}

static void test_calib_run_allocates_nothing(void **state)
{
	(void)state;
	struct calib_options o;
	struct ec_pose X = session_and_defaults(270, 62, 0.05, &o);
	run_calib_counted(&o, X, 0.2);
	assert_true(W.report.he.refined && W.report.he.have_G && W.report.have_quality);
	assert_true(W.report.vq_trained < W.report.motions_candidate);   /* a sample, stored path */
	o.he.refine_frames = 0;      /* the motion refinement */
	run_calib_counted(&o, X, 0.2);
	o.he.refine_frames = 1;
	o.refine_all_frames = 0;
	run_calib_counted(&o, X, 0.2);
	o.refine_all_frames = 1;
	o.select = CALIB_SELECT_ALL;
	run_calib_counted(&o, X, 0.2);
	o.select = CALIB_SELECT_TEMPORAL;   /* the weak baseline: only that it runs */
	run_calib_counted(&o, X, 180);
	o.select = CALIB_SELECT_VQ;
	o.method = CALIB_TSAI;
	run_calib_counted(&o, X, 0.2);

	/* EXHAUSTIVE (O(M^2)): on 60 frames */
	X = session_and_defaults(60, 63, 0, &o);
	o.select = CALIB_SELECT_EXHAUSTIVE;
	run_calib_counted(&o, X, 1.0);

	/* past 16 x 4096 pairs: the sample drawn from random pairs, one more pass */
	X = session_and_defaults(400, 64, 0, &o);
	run_calib_counted(&o, X, 0.2);
	assert_true(W.report.build.pairs > 16 * CALIB_DEFAULT_VQ_SAMPLE);
	assert_int_equal(W.report.vq_trained, CALIB_DEFAULT_VQ_SAMPLE);
}

static struct sync_sample hand[EC_MAX_FRAMES], eye[EC_MAX_FRAMES];
static struct timeoffset_work TW;
static struct ec_session P;

static void test_timeoffset_calibrate_allocates_nothing(void **state)
{
	(void)state;
	if (!COUNTING)
		skip();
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
