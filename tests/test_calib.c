/*
 * test_calib.c — the calibration pipeline end to end: synthetic sessions with known X
 * (noise-free: exact; noisy: within tolerances; with misdetected boards: the gate and
 * the robust refinement keep the error small), every method and selection, the real
 * SciKit-Surgery viking recording against its stored reference, and every error code.
 */
#include "ec_test.h"

#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include <time.h>

#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/session_io.h"
#include "endocal/synth.h"

#define EXACT_DEG 1e-6
#define EXACT_MM 1e-6
#define NOISY_ROT_TOL_DEG 0.06    /* default noise, 270 frames: 0.023 deg measured (frame refinement) */
#define NOISY_TRANS_TOL_MM 0.3    /* 0.089 mm measured */
#define OUTLIER_ROT_TOL_DEG 0.2   /* the bound with 5% misdetected boards */
#define OUTLIER_TRANS_TOL_MM 1.0
#define VIKING_ROT_TOL_DEG 1.0    /* issue 2: within 1 degree and 3 mm of the stored reference */
#define VIKING_TRANS_TOL_MM 3.0

static struct ec_session s;
static struct synth_truth truth;
static struct synth_trajectory traj;
static struct calib_work work;

static void make_session(uint32_t frames, uint64_t seed, int noisy, double outliers)
{
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = frames;
	p.seed = seed;
	p.outlier_fraction = outliers;
	if (!noisy)
		p.eye_noise_deg = p.eye_noise_mm = p.eye_noise_depth_mm = p.hand_noise_deg = p.hand_noise_mm = 0;
	assert_int_equal(synth_generate(&p, &s, &truth, &traj), EC_OK);
}

static void opts_truth(struct calib_options *o)
{
	calib_options_default(o);
	o->have_truth = 1;
	o->X_truth = truth.X_marker_from_camera;
}

static void test_noise_free_exact_every_method(void **state)
{
	(void)state;
	make_session(120, 7, 0, 0);
	for (int m = 0; m < CALIB_N_METHODS; m++) {
		struct calib_options o;
		struct calib_report r;
		opts_truth(&o);
		o.method = (enum calib_method)m;
		o.select = m >= CALIB_OPENCV_TSAI ? CALIB_SELECT_ALL : CALIB_SELECT_VQ;
		int rc = calib_run(&s, &o, &work, &r);
		if (m == CALIB_OPENCV_TSAI || m == CALIB_OPENCV_DANIILIDIS) {
			/* OpenCV 4.6 does not align quaternion signs of A and B: with motions
			 * beyond ~120 degrees these two go wrong or fail (cv_handeye.h); only
			 * check that the failure is reported, not a crash or a NaN */
			assert_true(rc == EC_OK || rc == EC_ENUMERIC);
			if (rc == EC_OK) {
				/* an answer must be a pose, reported with its error, on every frame */
				assert_true(ec_pose_is_finite(r.X));
				double qn = r.X.q.w * r.X.q.w + r.X.q.x * r.X.q.x + r.X.q.y * r.X.q.y + r.X.q.z * r.X.q.z;
				assert_true(fabs(qn - 1) < 1e-9);
				assert_int_equal(r.frames_used, 120);
				assert_int_equal(r.method, (enum calib_method)m);
				assert_true(r.have_truth);
				assert_true(isfinite(r.truth.rot_err_deg) && r.truth.rot_err_deg >= 0 &&
					    r.truth.rot_err_deg <= 180);
				assert_true(isfinite(r.truth.trans_err_mm) && r.truth.trans_err_mm >= 0);
				assert_double_equal(r.X_mat4[3], r.X.t.x, 1e-12);
				assert_double_equal(r.X_mat4[11], r.X.t.z, 1e-12);
				print_message("%s: OK, %.3g deg %.3g mm\n", calib_method_name((enum calib_method)m),
					      r.truth.rot_err_deg, r.truth.trans_err_mm);
			}
			continue;
		}
		assert_int_equal(rc, EC_OK);
		assert_true(r.have_truth);
		if (r.truth.rot_err_deg > EXACT_DEG || r.truth.trans_err_mm > EXACT_MM)
			fail_msg("%s: %.3g deg %.3g mm", calib_method_name((enum calib_method)m), r.truth.rot_err_deg,
				 r.truth.trans_err_mm);
	}
}

static void test_noisy_default_within_tolerance(void **state)
{
	(void)state;
	make_session(270, 11, 1, 0);
	struct calib_options o;
	struct calib_report r;
	opts_truth(&o);
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
	assert_true(r.truth.rot_err_deg < NOISY_ROT_TOL_DEG);
	assert_true(r.truth.trans_err_mm < NOISY_TRANS_TOL_MM);
	/* the papers' pipeline really ran: pre-selection, gate, VQ cells, CGA */
	assert_int_equal(r.build.pairs, 270 * 269 / 2);
	assert_true(r.build.small_angle > 0);
	assert_true(r.gated);
	assert_int_equal(r.codebook_size, VQ_DEFAULT_CODEBOOK);
	assert_true(r.motions_used > VQ_DEFAULT_CODEBOOK / 2 && r.motions_used <= VQ_DEFAULT_CODEBOOK);
	/* the smallest singular values (the 2-D null space) separate from the rest */
	assert_true(r.he.linear.sv[5] > 10 * r.he.linear.sv[6] && r.he.linear.cond >= 1);
	assert_true(r.have_quality);
	assert_true(r.spread.trans_rms_mm > 0 && r.spread.trans_rms_mm < 5);
	assert_true(r.total_ms > 0);
	/* temporal order is the weak baseline the VQ paper warns about */
	struct calib_report rt;
	o.select = CALIB_SELECT_TEMPORAL;
	o.gate = 0;
	o.he.refine = 0;
	assert_int_equal(calib_run(&s, &o, &work, &rt), EC_OK);
	assert_int_equal(rt.motions_used, 269);
	assert_true(rt.truth.rot_err_deg > 3 * r.truth.rot_err_deg);
}

static void test_outliers_gate_keeps_error_small(void **state)
{
	(void)state;
	for (uint64_t seed = 21; seed < 23; seed++) {
		make_session(270, seed, 1, 0.05);
		struct calib_options o;
		struct calib_report r;
		opts_truth(&o);
		assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
		if (r.truth.rot_err_deg >= OUTLIER_ROT_TOL_DEG || r.truth.trans_err_mm >= OUTLIER_TRANS_TOL_MM)
			fail_msg("seed %u: %.3f deg %.3f mm", (unsigned)seed, r.truth.rot_err_deg, r.truth.trans_err_mm);
		assert_true(r.gate.kept < r.gate.in);
	}
}

static void test_all_and_tsai_selections(void **state)
{
	(void)state;
	make_session(150, 5, 1, 0);
	static const enum calib_select sel[] = {CALIB_SELECT_ALL, CALIB_SELECT_TEMPORAL, CALIB_SELECT_VQ};
	for (unsigned k = 0; k < sizeof sel / sizeof sel[0]; k++) {
		struct calib_options o;
		struct calib_report r;
		opts_truth(&o);
		o.method = CALIB_TSAI;
		o.select = sel[k];
		assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
		assert_true(r.motions_used > 0);
		assert_true(ec_pose_is_finite(r.X));
		if (sel[k] != CALIB_SELECT_TEMPORAL)   /* temporal order is poor, by design of the test */
			assert_true(r.truth.rot_err_deg < 0.5 && r.truth.trans_err_mm < 1.5);
	}
}

static void test_viking_recording(void **state)
{
	(void)state;
	const char *top = getenv("ENDOCAL_TOP");
	char dir[512], ref[600];
	snprintf(dir, sizeof dir, "%s/tests/data/sksurgery-viking-18_36_09", top ? top : ".");
	snprintf(ref, sizeof ref, "%s/calib.left.handeye.txt", dir);
	struct session_error err;
	struct ec_pose cam_from_marker;
	assert_int_equal(session_viking_load(dir, 10, &s, &err), EC_OK);
	assert_int_equal(session_read_mat4_txt(ref, &cam_from_marker, &err), EC_OK);
	struct calib_options o;
	struct calib_report r;
	calib_options_default(&o);
	o.have_truth = 1;
	o.X_truth = ec_pose_inverse(cam_from_marker);   /* the stored hand-eye is T_camera_from_marker */
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
	/* 45 motions, fewer than N_rs: the codebook shrinks to the motions there are */
	assert_true(r.codebook_size <= 45 && r.codebook_size == r.motions_candidate);
	print_message("viking: %.3f deg, %.3f mm from the reference, %u motions\n", r.truth.rot_err_deg,
		      r.truth.trans_err_mm, r.motions_used);
	assert_true(r.truth.rot_err_deg < VIKING_ROT_TOL_DEG);
	assert_true(r.truth.trans_err_mm < VIKING_TRANS_TOL_MM);
}

static void test_errors_leave_report_untouched(void **state)
{
	(void)state;
	make_session(30, 3, 1, 0);
	struct calib_options o;
	struct calib_report r;
	memset(&r, 0x5a, sizeof r);
	unsigned char before[sizeof r];
	memcpy(before, &r, sizeof r);

	assert_int_equal(calib_run(NULL, NULL, &work, &r), EC_EARG);
	assert_int_equal(calib_run(&s, NULL, NULL, &r), EC_EARG);
	assert_int_equal(calib_run(&s, NULL, &work, NULL), EC_EARG);
	calib_options_default(&o);
	o.method = CALIB_N_METHODS;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	calib_options_default(&o);
	o.theta_t_rad = 2.0;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	calib_options_default(&o);
	o.vq.codebook_size = VQ_MAX_CODEBOOK + 1;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	calib_options_default(&o);
	o.exhaustive_fraction = -0.5;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	/* options of the stages, rejected by the stage itself */
	calib_options_default(&o);
	o.gate_opt.k_sigma = -1;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	calib_options_default(&o);
	o.vq.epsilon = 0;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	calib_options_default(&o);
	o.he.trim_k = NAN;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	/* invalid quality options: a result without quality, not a failure */
	struct calib_report rq;
	calib_options_default(&o);
	o.rel.n_reps = 0;
	assert_int_equal(calib_run(&s, &o, &work, &rq), EC_OK);
	assert_int_equal(rq.have_quality, 0);
	/* OpenCV on the frames of one selected motion (2 frames): degenerate data */
	calib_options_default(&o);
	o.method = CALIB_OPENCV_PARK;
	o.vq.codebook_size = 1;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_ENUMERIC);

	uint32_t n = s.n;
	s.n = EC_MAX_FRAMES + 1;
	assert_int_equal(calib_run(&s, NULL, &work, &r), EC_ECAPACITY);
	s.n = 2;
	assert_int_equal(calib_run(&s, NULL, &work, &r), EC_ENUMERIC);
	s.n = n;
	s.pair[4].E.t.y = NAN;
	assert_int_equal(calib_run(&s, NULL, &work, &r), EC_ENUMERIC);
	/* all poses equal: every motion is below theta_t */
	for (uint32_t i = 0; i < s.n; i++)
		s.pair[i] = s.pair[0];
	assert_int_equal(calib_run(&s, NULL, &work, &r), EC_ENUMERIC);
	assert_memory_equal(&r, before, sizeof r);
}

static void test_names_round_trip(void **state)
{
	(void)state;
	for (int m = 0; m < CALIB_N_METHODS; m++) {
		enum calib_method back = CALIB_N_METHODS;
		assert_int_equal(calib_method_parse(calib_method_name((enum calib_method)m), &back), EC_OK);
		assert_int_equal(back, m);
	}
	for (int k = 0; k < CALIB_N_SELECTS; k++) {
		enum calib_select back = CALIB_N_SELECTS;
		assert_int_equal(calib_select_parse(calib_select_name((enum calib_select)k), &back), EC_OK);
		assert_int_equal(back, k);
	}
	enum calib_method m = CALIB_TSAI;
	assert_int_equal(calib_method_parse("opencv", &m), EC_EARG);
	assert_int_equal(m, CALIB_TSAI);
	assert_string_equal(calib_stage_name(CALIB_ST_SOLVE), "solve");
}

/* Cancel (calib_options.cancel): a flag already set returns EC_ESTATE at once with the
 * report untouched; a flag set by another thread 100 ms into a run of 1024 frames
 * (theta_t 0.5 deg, 1024 codewords: motions and gate about 60 ms, then over a second
 * of VQ training; with ALL, a solve over 500,000 motions of about 700 ms) stops it
 * with EC_ESTATE, report untouched, wherever it is. */
static atomic_int cancel_flag;
static atomic_int cancel_started;
static struct calib_options cancel_opt;
static struct calib_report cancel_report;
static int cancel_rc;

static void *cancel_worker(void *arg)
{
	(void)arg;
	atomic_store(&cancel_started, 1);
	cancel_rc = calib_run(&s, &cancel_opt, &work, &cancel_report);
	return NULL;
}

static void cancel_while_running(enum calib_select sel)
{
	calib_options_default(&cancel_opt);
	cancel_opt.select = sel;
	cancel_opt.theta_t_rad = 0.5 * M_PI / 180.0;
	cancel_opt.vq.codebook_size = VQ_MAX_CODEBOOK;
	cancel_opt.cancel = &cancel_flag;
	memset(&cancel_report, 0x5a, sizeof cancel_report);
	unsigned char before[sizeof cancel_report];
	memcpy(before, &cancel_report, sizeof cancel_report);
	atomic_store(&cancel_flag, 0);
	atomic_store(&cancel_started, 0);
	pthread_t th;
	assert_int_equal(pthread_create(&th, NULL, cancel_worker, NULL), 0);
	while (!atomic_load(&cancel_started))
		sched_yield();
	nanosleep(&(struct timespec){0, 100 * 1000 * 1000}, NULL);
	atomic_store(&cancel_flag, 1);
	assert_int_equal(pthread_join(th, NULL), 0);
	assert_int_equal(cancel_rc, EC_ESTATE);
	assert_memory_equal(&cancel_report, before, sizeof cancel_report);
}

static void test_cancel(void **state)
{
	(void)state;
	make_session(30, 3, 1, 0);
	struct calib_options o;
	struct calib_report r;
	memset(&r, 0x5a, sizeof r);
	unsigned char before[sizeof r];
	memcpy(before, &r, sizeof r);
	calib_options_default(&o);
	assert_null(o.cancel);
	atomic_store(&cancel_flag, 1);
	o.cancel = &cancel_flag;
	for (int sel = 0; sel < CALIB_N_SELECTS; sel++) {
		o.select = (enum calib_select)sel;
		assert_int_equal(calib_run(&s, &o, &work, &r), EC_ESTATE);
	}
	o.select = CALIB_SELECT_VQ;
	/* invalid options and sessions are reported as such, not as cancelled */
	o.theta_t_rad = -1;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_EARG);
	o.theta_t_rad = 0.2;
	s.pair[2].H.q.w = NAN;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_ENUMERIC);
	assert_memory_equal(&r, before, sizeof r);
	/* a clear flag changes nothing */
	make_session(60, 4, 1, 0);
	struct calib_report r0;
	calib_options_default(&o);
	assert_int_equal(calib_run(&s, &o, &work, &r0), EC_OK);
	atomic_store(&cancel_flag, 0);
	o.cancel = &cancel_flag;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
	assert_memory_equal(&r.X, &r0.X, sizeof r.X);
	assert_int_equal(r.motions_used, r0.motions_used);

	make_session(EC_MAX_FRAMES, 5, 1, 0);
	cancel_while_running(CALIB_SELECT_VQ);
	/* ALL stores every candidate: a session whose candidates fit, so that the job is
	 * still running when cancelled rather than refused for capacity first */
	make_session(1000, 5, 1, 0);
	cancel_while_running(CALIB_SELECT_ALL);
	atomic_store(&cancel_flag, 0);
}


/* The full-data LBG when every candidate fits in the sample: calib_run selects exactly
 * what select_vq selects from all its candidates (the stored motions of ec_motion_build +
 * ec_motion_gate, 90 frames, 4005 pairs: the gate's tolerance sample is all of them),
 * with the axes as the passes compute them (float: their last bits differ from
 * ec_motion_build's double, so the double axes' selection overlaps but need not agree). */
static struct ec_motion stored[90 * 89 / 2];
static uint32_t sel_idx[VQ_MAX_CODEBOOK], sel_dbl[VQ_MAX_CODEBOOK];
static struct select_ws sws;

static void test_sample_all_is_full_data_lbg(void **state)
{
	(void)state;
	make_session(90, 21, 1, 0);
	struct calib_options o;
	struct calib_report r;
	opts_truth(&o);
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
	uint32_t n = 0, k = 0, kd = 0;
	assert_int_equal(ec_motion_build(&s, o.theta_t_rad, stored, 90 * 89 / 2, &n, NULL), EC_OK);
	assert_int_equal(ec_motion_gate(&s, stored, &n, &o.gate_opt, NULL), EC_OK);
	assert_int_equal(r.motions_candidate, n);   /* the same candidates */
	assert_int_equal(r.vq_trained, n);          /* all of them: below the default sample */
	assert_int_equal(select_vq(&sws, stored, n, &o.vq, sel_dbl, VQ_MAX_CODEBOOK, &kd), EC_OK);
	for (uint32_t q = 0; q < n; q++)
		assert_int_equal(ec_scan_pair(&work.scan, stored[q].i, stored[q].j, &stored[q]), EC_SCAN_KEPT);
	assert_int_equal(select_vq(&sws, stored, n, &o.vq, sel_idx, VQ_MAX_CODEBOOK, &k), EC_OK);
	assert_int_equal(r.motions_used, k);
	uint32_t same = 0;
	for (uint32_t q = 0; q < k; q++) {
		assert_int_equal(work.chosen[q].i, stored[sel_idx[q]].i);
		assert_int_equal(work.chosen[q].j, stored[sel_idx[q]].j);
		for (uint32_t t = 0; t < kd; t++)
			same += sel_dbl[t] == sel_idx[q];
	}
	print_message("%u candidates, %u selected; %u of them also selected on ec_motion_build's axes (%u)\n", n,
		      k, same, kd);
	assert_true(same >= 0.8 * k);
}

/* The longest session, 4096 frames (8.4 M motions), in the same fixed work: trained on
 * the default sample, every candidate assigned, the error within the 270-frame bound. */
static void test_longest_session(void **state)
{
	(void)state;
	make_session(EC_MAX_FRAMES, 23, 1, 0);
	struct calib_options o;
	struct calib_report r;
	opts_truth(&o);
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_OK);
	print_message("4096 frames: %u candidates, %u trained, %u used, %.4f deg %.3f mm, %.0f ms\n",
		      r.motions_candidate, r.vq_trained, r.motions_used, r.truth.rot_err_deg, r.truth.trans_err_mm,
		      r.total_ms);
	assert_int_equal(r.build.pairs, EC_MAX_MOTIONS);
	assert_true(r.motions_candidate > EC_MAX_MOTIONS / 2);
	assert_int_equal(r.vq_trained, CALIB_DEFAULT_VQ_SAMPLE);
	assert_true(r.motions_used > VQ_DEFAULT_CODEBOOK / 2 && r.motions_used <= VQ_DEFAULT_CODEBOOK);
	assert_int_equal(r.he.refine_nframes, EC_MAX_FRAMES);
	assert_true(r.truth.rot_err_deg < NOISY_ROT_TOL_DEG);
	assert_true(r.truth.trans_err_mm < NOISY_TRANS_TOL_MM);
	/* ALL stores its motions: more than it can hold is a capacity error, not a crash */
	o.select = CALIB_SELECT_ALL;
	assert_int_equal(calib_run(&s, &o, &work, &r), EC_ECAPACITY);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_noise_free_exact_every_method),
		cmocka_unit_test(test_noisy_default_within_tolerance),
		cmocka_unit_test(test_outliers_gate_keeps_error_small),
		cmocka_unit_test(test_all_and_tsai_selections),
		cmocka_unit_test(test_viking_recording),
		cmocka_unit_test(test_errors_leave_report_untouched),
		cmocka_unit_test(test_names_round_trip),
		cmocka_unit_test(test_cancel),
		cmocka_unit_test(test_sample_all_is_full_data_lbg),
		cmocka_unit_test(test_longest_session),
	};
	return cmocka_run_group_tests_name("calib", tests, NULL, NULL);
}
