/*
 * test_accept.c — the acceptance gate's verdict (accept.h) and the guide's figures
 * (guide.h) on synthetic sessions: a good session is accepted and its message names
 * the figures; tight limits fail each test with its reason and the missing rotation;
 * a figure at its limit passes; a session without the frame refinement is not judged;
 * invalid limits are refused; a roll-only session (every rotation about the optical
 * axis) is degenerate for calib_run, covers one cell of the hemisphere, and its
 * weakest axis lies across the shaft (the advice names a tilt); a hand-held session
 * covers more and its marker- and camera-frame weakest axes agree through X.
 */
#include "ec_test.h"

#include <string.h>

#include "endocal/accept.h"
#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/guide.h"
#include "endocal/synth.h"

static struct ec_session s;
static struct synth_truth truth;
static struct calib_work work;
static struct calib_report rep;

static void make(uint32_t frames, uint64_t seed, enum synth_motion motion)
{
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = frames;
	p.seed = seed;
	p.motion = motion;
	assert_int_equal(synth_generate(&p, &s, &truth, NULL), EC_OK);
}

static void calibrate(void)
{
	assert_int_equal(calib_run(&s, NULL, &work, &rep), EC_OK);
}

static void test_good_session_accepted(void **state)
{
	(void)state;
	make(300, 3, SYNTH_MOTION_HAND);
	calibrate();
	struct accept_verdict v;
	assert_int_equal(accept_judge_session(&s, CALIB_DEFAULT_THETA_T_DEG * M_PI / 180, &rep, NULL, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_OK);
	assert_int_equal(v.failed, 0);
	assert_string_equal(v.reasons, "");
	assert_double_equal(v.rot_deg, rep.he.rot_std_rad * 180 / M_PI, 1e-12);
	assert_double_equal(v.trans_mm, rep.he.trans_std_mm, 1e-12);
	assert_double_equal(v.g_spread_mm, rep.spread.trans_rms_mm, 1e-12);
	assert_non_null(strstr(v.message, "accepted: predicted"));
	assert_string_equal(accept_kind_name(v.kind), "accepted");
}

static void test_tight_limits_give_reasons(void **state)
{
	(void)state;
	make(300, 3, SYNTH_MOTION_HAND);
	calibrate();
	struct accept_limits l;
	accept_limits_default(&l);
	l.trans_mm = rep.he.trans_std_mm * 0.5;
	struct guide_axes g;
	assert_int_equal(guide_axes(&s, 15 * M_PI / 180, &g), EC_OK);
	struct accept_verdict v;
	assert_int_equal(accept_judge(&rep, &l, &g, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_BELOW);
	assert_int_equal(v.failed, ACCEPT_FAIL_TRANS);
	assert_non_null(strstr(v.reasons, "predicted"));
	assert_non_null(strstr(v.reasons, " mm > "));
	assert_null(strstr(v.reasons, "deg"));
	assert_non_null(strstr(v.message, "below the acceptance limits: predicted"));
	assert_non_null(strstr(v.message, "collect more motions: "));
	assert_non_null(strstr(v.message, guide_rotation_name(g.weakest_camera)));
	assert_string_equal(accept_kind_name(v.kind), "below limits");

	/* all three */
	l.rot_deg = rep.he.rot_std_rad * 180 / M_PI * 0.5;
	l.g_spread_mm = rep.spread.trans_rms_mm * 0.5;
	struct accept_limits tight = l;
	assert_int_equal(accept_judge(&rep, &l, NULL, &v), EC_OK);
	assert_int_equal(v.failed, ACCEPT_FAIL_ROT | ACCEPT_FAIL_TRANS | ACCEPT_FAIL_G_SPREAD);
	assert_non_null(strstr(v.reasons, "G spread"));
	assert_non_null(strstr(v.reasons, " deg > "));
	/* without axes the message names no rotation */
	assert_null(strstr(v.message, "tilt"));
	assert_null(strstr(v.message, "roll"));

	/* too few frames to trust the prediction, whatever it says */
	accept_limits_default(&l);
	struct calib_report few = rep;
	few.he.inlier_frames = ACCEPT_MIN_FRAMES - 1;
	assert_int_equal(accept_judge(&few, &l, NULL, &v), EC_OK);
	assert_int_equal(v.failed, ACCEPT_FAIL_FRAMES);
	assert_non_null(strstr(v.reasons, "59 inlier frames < 60"));
	few.he.inlier_frames = ACCEPT_MIN_FRAMES;
	assert_int_equal(accept_judge(&few, &l, NULL, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_OK);
	l = tight;
	/* exactly at the limits passes */
	l.rot_deg = rep.he.rot_std_rad * 180 / M_PI;
	l.trans_mm = rep.he.trans_std_mm;
	l.g_spread_mm = rep.spread.trans_rms_mm;
	assert_int_equal(accept_judge(&rep, &l, NULL, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_OK);
}

static void test_short_session_below(void **state)
{
	(void)state;
	/* 30 frames at 30 Hz: one second of motion, predicted 1.5 mm at seed 3 */
	make(30, 3, SYNTH_MOTION_HAND);
	calibrate();
	struct accept_verdict v;
	assert_int_equal(accept_judge_session(&s, 15 * M_PI / 180, &rep, NULL, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_BELOW);
	assert_true(v.failed & ACCEPT_FAIL_TRANS);
}

static void test_unjudged_and_bad_limits(void **state)
{
	(void)state;
	make(100, 4, SYNTH_MOTION_HAND);
	struct calib_options o;
	calib_options_default(&o);
	o.he.refine = 0;
	assert_int_equal(calib_run(&s, &o, &work, &rep), EC_OK);
	struct accept_verdict v;
	memset(&v, 0x5a, sizeof v);
	assert_int_equal(accept_judge(&rep, NULL, NULL, &v), EC_OK);
	assert_int_equal(v.kind, ACCEPT_UNJUDGED);
	assert_true(isnan(v.rot_deg));
	assert_string_equal(accept_kind_name(v.kind), "not judged");

	struct accept_limits bad = {0.5, 0, 5};
	struct accept_verdict keep = v;
	assert_int_equal(accept_judge(&rep, &bad, NULL, &v), EC_EARG);
	assert_memory_equal(&v, &keep, sizeof v);
	bad = (struct accept_limits){NAN, 1.5, 5};
	assert_int_equal(accept_limits_check(&bad), EC_EARG);
	assert_int_equal(accept_judge(NULL, NULL, NULL, &v), EC_EARG);
	assert_int_equal(accept_judge_session(NULL, 0.1, &rep, NULL, &v), EC_EARG);
}

static void test_roll_session(void **state)
{
	(void)state;
	make(300, 3, SYNTH_MOTION_ROLL);
	/* every relative motion about one axis: degenerate, or (when the noise spreads the
	 * selected axes past the linear solve's spread test) refused by the gate */
	int rc = calib_run(&s, NULL, &work, &rep);
	if (rc != EC_ENUMERIC) {
		assert_int_equal(rc, EC_OK);
		struct accept_verdict v;
		assert_int_equal(accept_judge_session(&s, CALIB_DEFAULT_THETA_T_DEG * M_PI / 180, &rep, NULL, &v), EC_OK);
		assert_int_equal(v.kind, ACCEPT_BELOW);
	}
	struct guide_axes g;
	assert_int_equal(guide_axes(&s, 15 * M_PI / 180, &g), EC_OK);
	assert_true(g.counted > 100);
	/* the eye axes all near the optical axis: the polar cap, and nothing else */
	assert_int_equal(g.covered, 1);
	assert_int_equal(g.cell[GUIDE_CELL_CAP], g.counted);
	assert_true(g.cell_covered[GUIDE_CELL_CAP]);
	assert_true(g.coverage < 0.1);
	/* the weakest direction is across the shaft: a tilt */
	assert_true(fabs(g.weakest_camera.z) < 0.1);
	assert_true(g.scatter_eig_camera[1] < 1e-3);
	assert_true(g.scatter_eig_camera[2] > 0.99);
	assert_non_null(strstr(guide_rotation_name(g.weakest_camera), "tilt"));
	struct guide_state st = {0, 0, 0, 1, g.weakest_camera};
	char adv[GUIDE_ADVICE_LEN];
	guide_advice(&st, adv, sizeof adv);
	assert_non_null(strstr(adv, "tilt the scope"));
}

static void test_hand_session_axes(void **state)
{
	(void)state;
	make(300, 5, SYNTH_MOTION_HAND);
	struct guide_axes g, g2;
	assert_int_equal(guide_axes(&s, 15 * M_PI / 180, &g), EC_OK);
	assert_true(g.coverage > 0.3);
	assert_double_equal(g.scatter_eig_camera[0] + g.scatter_eig_camera[1] + g.scatter_eig_camera[2], 1.0, 1e-9);
	assert_double_equal(ec_v3_norm(g.weakest_marker), 1.0, 1e-9);
	/* the same direction through X (a_A = R_X a_B), up to sign and noise */
	struct ec_vec3 w = ec_quat_rotate(truth.X_marker_from_camera.q, g.weakest_camera);
	assert_true(fabs(ec_v3_dot(w, g.weakest_marker)) > 0.95);
	/* deterministic */
	assert_int_equal(guide_axes(&s, 15 * M_PI / 180, &g2), EC_OK);
	assert_memory_equal(&g, &g2, sizeof g);
	/* sampled (1024 frames: more pairs than GUIDE_SAMPLE) */
	make(1024, 5, SYNTH_MOTION_HAND);
	assert_int_equal(guide_axes(&s, 15 * M_PI / 180, &g), EC_OK);
	assert_int_equal(g.sampled, GUIDE_SAMPLE);
	/* errors */
	struct guide_axes keep = g;
	assert_int_equal(guide_axes(&s, M_PI / 2, &g), EC_EARG);
	s.n = 1;
	assert_int_equal(guide_axes(&s, 0.1, &g), EC_ENUMERIC);
	assert_memory_equal(&g, &keep, sizeof g);
}

static void test_advice_order(void **state)
{
	(void)state;
	char a[GUIDE_ADVICE_LEN];
	struct guide_state st = {1, 1, 1, 1, {0, 0, 1}};
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "grid not seen: point the scope at the grid");
	st.grid_not_seen = 0;
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "hold still: motion too fast");
	st.too_fast = 0;
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "ready: stop collecting and calibrate");
	st.ready = 0;
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "roll the scope about its shaft");
	st.weakest_camera = ec_v3(0.9, 0.1, 0.2);
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "tilt the scope up and down (about its x axis)");
	st.weakest_camera = ec_v3(0.1, -0.9, 0.2);
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "tilt the scope left and right (about its y axis)");
	st.have_axes = 0;
	guide_advice(&st, a, sizeof a);
	assert_string_equal(a, "keep moving the scope over the grid");
	char tiny[5];
	guide_advice(&st, tiny, sizeof tiny);
	assert_string_equal(tiny, "keep");
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_good_session_accepted), cmocka_unit_test(test_tight_limits_give_reasons),
		cmocka_unit_test(test_short_session_below),   cmocka_unit_test(test_unjudged_and_bad_limits),
		cmocka_unit_test(test_roll_session),          cmocka_unit_test(test_hand_session_axes),
		cmocka_unit_test(test_advice_order),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
