/*
 * test_check.c — the live check (check.h) on the synthetic session's own trajectory
 * (the poses the daemon's synthetic camera renders): errors are zero on the truth, the
 * two faults of the synthetic camera (a camera head turned about the optical axis, a grid
 * slid along its x axis) give the errors they must, holds turns false after window_s and
 * stays false, and the recheck tells a moved grid from a changed X (and says when it
 * cannot).
 */
#include "ec_test.h"

#include <string.h>

#include "endocal/check.h"
#include "endocal/ec.h"
#include "endocal/rigid.h"
#include "endocal/synth.h"
#include "endocal/vision.h"

#define DEG (M_PI / 180.0)
#define NS 1000000000LL
#define RATE 15.0   /* pairs per second, the synthetic camera's */

static struct synth_trajectory tr;
static struct check ck;
static const struct vision_board board = {9, 6, 5.0};
static const struct vision_intrinsics K = {640, 480, 554.0, 554.0, 319.5, 239.5, 5, {-0.2, 0.05, 0.001, -0.002, 0.01, 0, 0, 0}};
static struct ec_vec3 obj[54];
static float corners[54][2];

enum fault { NONE, HEAD_TURN, GRID_MOVE };

/* the pair at t seconds, with the fault of the given size (degrees or mm) */
static void pair_at(double t, enum fault f, double size, struct ec_pose *H, struct ec_pose *E)
{
	synth_trajectory_eval(&tr, t, E, H);
	if (f == HEAD_TURN) {
		/* camera head turned by size about the optical axis: X' = X Rz, so E' = Rz^-1 E */
		struct ec_pose Rz = {ec_quat_from_axis_angle(ec_v3(0, 0, 1), -size * DEG), ec_v3(0, 0, 0)};
		*E = ec_pose_compose(Rz, *E);
	} else if (f == GRID_MOVE) {
		/* grid slid by size along its x axis: G' = G Tx, so E' = E Tx */
		struct ec_pose Tx = {{1, 0, 0, 0}, ec_v3(size, 0, 0)};
		*E = ec_pose_compose(*E, Tx);
	}
}

/* corners as the detector would report them: the grid through E and K (OpenCV's own
 * projection, not the check's) */
static void detect(struct ec_pose E)
{
	double uv[54][2];
	assert_int_equal(vision_project(&K, E, 54, obj, uv), EC_OK);
	for (int k = 0; k < 54; k++) {
		corners[k][0] = (float)uv[k][0];
		corners[k][1] = (float)uv[k][1];
	}
}

static int setup(void **state)
{
	(void)state;
	assert_int_equal(synth_trajectory_init(&tr, 11, 1023 / 30.0), EC_OK);
	for (int j = 0; j < 6; j++)
		for (int i = 0; i < 9; i++)
			obj[j * 9 + i] = ec_v3(i * 5.0, j * 5.0, 0);
	struct check_config cfg;
	check_config_default(&cfg);
	assert_int_equal(check_init(&ck, &cfg, &board, &K), EC_OK);
	assert_int_equal(check_set_calibration(&ck, tr.X_marker_from_camera, tr.G_tracker_from_grid), EC_OK);
	return 0;
}

/* feeds pairs from t0 to t1 (s) with fault f; returns how many turned holds false, and the
 * time of the first (in *t_false, else -1) */
static int run(double t0, double t1, enum fault f, double size, struct check_sample *last, double *t_false)
{
	int turned = 0;
	if (t_false)
		*t_false = -1;
	for (double t = t0; t < t1; t += 1 / RATE) {
		struct ec_pose H, E;
		pair_at(t, f, size, &H, &E);
		detect(E);
		assert_int_equal(check_pair(&ck, (int64_t)(t * NS), H, E, (const float(*)[2])corners, last), EC_OK);
		if (last->turned_false) {
			if (!turned && t_false)
				*t_false = t;
			turned++;
		}
	}
	return turned;
}

static void test_truth_holds_exactly(void **state)
{
	(void)state;
	struct check_sample s;
	double worst_mm = 0, worst_deg = 0, worst_px = 0;
	for (double t = 0; t < 34; t += 0.25) {
		struct ec_pose H, E;
		pair_at(t, NONE, 0, &H, &E);
		detect(E);
		assert_int_equal(check_pair(&ck, (int64_t)(t * NS), H, E, (const float(*)[2])corners, &s), EC_OK);
		worst_mm = fmax(worst_mm, s.overlay_err_mm);
		worst_deg = fmax(worst_deg, s.rot_err_deg);
		worst_px = fmax(worst_px, s.reproj_err_px);
		assert_true(s.holds);
		assert_int_equal(s.state, CHECK_HOLDS);
	}
	assert_true(worst_mm < 1e-9);
	assert_true(worst_deg < 1e-6);
	/* the check's projection is OpenCV's model, distortion included (corners are floats) */
	assert_true(worst_px < 1e-3);
	/* without corners: no pixel error, the rest as before */
	struct ec_pose H, E;
	pair_at(3, NONE, 0, &H, &E);
	assert_int_equal(check_pair(&ck, 3 * NS, H, E, NULL, &s), EC_OK);
	assert_true(isnan(s.reproj_err_px));
	assert_true(s.overlay_err_mm < 1e-9);
}

static void test_grid_move_is_its_distance(void **state)
{
	(void)state;
	struct ec_pose H, E;
	struct check_sample s;
	pair_at(5, GRID_MOVE, 20, &H, &E);
	detect(E);
	assert_int_equal(check_pair(&ck, 5 * NS, H, E, (const float(*)[2])corners, &s), EC_OK);
	/* every corner moved by 20 mm: the RMS is 20, the rotation 0 */
	assert_double_equal(s.overlay_err_mm, 20.0, 1e-9);
	assert_true(s.rot_err_deg < 1e-6);
	/* at 40-200 mm from the camera, 20 mm is tens of pixels */
	assert_true(s.reproj_err_px > 40);
	assert_int_equal(s.state, CHECK_ABOVE);
	assert_true(s.holds);   /* not yet for window_s */
}

static void test_head_turn_turns_false_after_window_and_latches(void **state)
{
	(void)state;
	struct check_sample s;
	double t_false;
	assert_int_equal(run(0, 10, NONE, 0, &s, &t_false), 0);
	int turned = run(10, 14, HEAD_TURN, 5, &s, &t_false);
	assert_int_equal(turned, 1);   /* once */
	/* the view turned by 5 degrees; the small grid's corners moved less than 2 mm */
	assert_double_equal(s.rot_err_deg, 5.0, 0.01);
	assert_true(s.overlay_err_mm > 0.8 && s.overlay_err_mm < 2.0);
	/* false once above for window_s (1 s), not earlier, and no later than one pair after */
	assert_true(t_false >= 11.0 - 1e-9 && t_false <= 11.0 + 1.0 / RATE + 1e-9);
	assert_false(s.holds);
	assert_int_equal(s.state, CHECK_BROKEN);
	assert_non_null(strstr(ck.message, "calibration no longer holds (overlay"));
	assert_non_null(strstr(ck.message, "rotation 5.0 deg"));
	/* latched: the head turned back does not make it hold again */
	assert_int_equal(run(14, 16, NONE, 0, &s, NULL), 0);
	assert_false(s.holds);
	/* a new calibration does */
	assert_int_equal(check_set_calibration(&ck, tr.X_marker_from_camera, tr.G_tracker_from_grid), EC_OK);
	assert_int_equal(run(16, 17, NONE, 0, &s, NULL), 0);
	assert_true(s.holds);
}

static void test_short_excursion_does_not_turn_false(void **state)
{
	(void)state;
	struct check_sample s;
	/* 0.8 s above, a pair within, 0.8 s above: never 1 s in a row */
	for (int k = 0; k < 3; k++) {
		assert_int_equal(run(20 + 2 * k, 20.8 + 2 * k, GRID_MOVE, 20, &s, NULL), 0);
		assert_int_equal(run(20.8 + 2 * k, 22 + 2 * k, NONE, 0, &s, NULL), 0);
	}
	assert_true(s.holds);
	/* an overlay fault names the overlay */
	assert_int_equal(run(30, 32, GRID_MOVE, 20, &s, NULL), 1);
	assert_non_null(strstr(ck.message, "calibration no longer holds (overlay 20.0 mm): recalibrate"));
}

/* a recheck of the pairs from t on, with fault f; returns its report */
static const struct check_recheck_report *recheck(double t, enum fault f, double size)
{
	assert_int_equal(check_recheck_start(&ck), EC_OK);
	assert_int_equal(check_recheck_start(&ck), EC_ESTATE);   /* one at a time */
	struct check_sample s;
	for (double u = t; u < t + 6; u += 1 / RATE) {
		struct ec_pose H, E;
		pair_at(u, f, size, &H, &E);
		assert_int_equal(check_pair(&ck, (int64_t)(u * NS), H, E, NULL, &s), EC_OK);
		if (s.recheck_done)
			return &ck.report;
		assert_int_equal(s.state, CHECK_RECHECKING);
	}
	fail_msg("recheck did not end within 6 s");
	return NULL;
}

static void test_recheck_tells_moved_grid_from_changed_x(void **state)
{
	(void)state;
	struct check_sample s;
	/* nothing changed: the grid is where it was */
	const struct check_recheck_report *r = recheck(2, NONE, 0);
	assert_int_equal(r->verdict, CHECK_V_GRID_SAME);
	assert_true(r->hand_rot_deg >= 15 && r->duration_s >= 1 && r->duration_s < 5);
	assert_true(r->moved_mm < 1e-6);

	/* the grid slid 20 mm: holds false, then a recheck finds the new grid and holds again */
	assert_int_equal(run(5, 7, GRID_MOVE, 20, &s, NULL), 1);
	r = recheck(7, GRID_MOVE, 20);
	print_message("grid moved: residual A %.3f mm, B %.3f mm, hand %.0f deg, %u pairs in %.1f s\n",
		      r->residual_a_mm, r->residual_b_mm, r->hand_rot_deg, r->pairs, r->duration_s);
	assert_int_equal(r->verdict, CHECK_V_GRID_MOVED);
	assert_double_equal(r->moved_mm, 20.0, 1e-6);
	assert_true(r->residual_a_mm < 1e-6 && r->residual_b_mm > 1.0);
	assert_non_null(strstr(r->message, "grid moved by 20.0 mm"));
	assert_true(ck.holds);
	assert_int_equal(run(12, 14, GRID_MOVE, 20, &s, NULL), 0);   /* against the new G: exact */
	assert_true(s.holds && s.overlay_err_mm < 1e-6);

	/* the camera head turned: the pairs disagree on any one grid, a new X fits them */
	assert_int_equal(check_set_calibration(&ck, tr.X_marker_from_camera, tr.G_tracker_from_grid), EC_OK);
	r = recheck(15, HEAD_TURN, 5);
	print_message("head turned: residual A %.3f mm, B %.3f mm, hand %.0f deg, %u pairs in %.1f s\n",
		      r->residual_a_mm, r->residual_b_mm, r->hand_rot_deg, r->pairs, r->duration_s);
	assert_int_equal(r->verdict, CHECK_V_X_BROKEN);
	assert_true(r->residual_b_mm < 1e-6);
	assert_false(ck.holds);
	assert_non_null(strstr(ck.message, "calibration no longer holds"));
	assert_non_null(strstr(ck.message, "recalibrate"));
}

static void test_recheck_needs_a_turning_hand_and_pairs(void **state)
{
	(void)state;
	struct check_sample s;
	/* a hand held still: one pose repeated for 6 s */
	struct ec_pose H, E;
	pair_at(4, GRID_MOVE, 20, &H, &E);
	assert_int_equal(check_recheck_start(&ck), EC_OK);
	int done = 0;
	double t = 0;
	for (t = 0; t < 6 && !done; t += 1 / RATE) {
		assert_int_equal(check_pair(&ck, (int64_t)(t * NS), H, E, NULL, &s), EC_OK);
		done = s.recheck_done;
	}
	assert_true(done && t >= 5.0 && t < 5.2);   /* waited recheck_max_s for the hand */
	assert_int_equal(ck.report.verdict, CHECK_V_TOO_STILL);
	assert_non_null(strstr(ck.report.message, "tilt it over the grid"));
	/* G untouched: the check still sees the 20 mm */
	assert_int_equal(check_pair(&ck, 7 * NS, H, E, NULL, &s), EC_OK);
	assert_double_equal(s.overlay_err_mm, 20, 1e-6);
	/* two pairs 5 s apart: too few */
	assert_int_equal(check_recheck_start(&ck), EC_OK);
	assert_int_equal(check_pair(&ck, 10 * NS, H, E, NULL, &s), EC_OK);
	assert_int_equal(check_pair(&ck, 15 * NS, H, E, NULL, &s), EC_OK);
	assert_true(s.recheck_done);
	assert_int_equal(ck.report.verdict, CHECK_V_TOO_FEW);
}

static void test_errors(void **state)
{
	(void)state;
	struct check_config cfg;
	check_config_default(&cfg);
	assert_int_equal(check_config_valid(&cfg), EC_OK);
	cfg.window_s = 0;
	assert_int_equal(check_config_valid(&cfg), EC_EARG);
	assert_int_equal(check_set_config(&ck, &cfg), EC_EARG);
	assert_double_equal(ck.cfg.window_s, 1.0, 0);   /* the old one stays */
	check_config_default(&cfg);
	cfg.recheck_max_s = 0.5;   /* shorter than recheck_s */
	assert_int_equal(check_config_valid(&cfg), EC_EARG);
	check_config_default(&cfg);
	cfg.max_overlay_mm = NAN;
	assert_int_equal(check_config_valid(&cfg), EC_EARG);
	check_config_default(&cfg);
	struct vision_board bad = {1, 6, 5};
	static struct check c2;
	assert_int_equal(check_init(&c2, &cfg, &bad, &K), EC_EARG);
	assert_int_equal(check_init(&c2, &cfg, &board, &K), EC_OK);
	struct check_sample s;
	struct ec_pose H, E;
	pair_at(1, NONE, 0, &H, &E);
	assert_int_equal(check_pair(&c2, 0, H, E, NULL, &s), EC_ESTATE);
	assert_int_equal(check_recheck_start(&c2), EC_ESTATE);
	struct ec_pose nan_pose = H;
	nan_pose.t.x = NAN;
	assert_int_equal(check_set_calibration(&c2, nan_pose, H), EC_ENUMERIC);
	assert_int_equal(check_set_calibration(&c2, tr.X_marker_from_camera, tr.G_tracker_from_grid), EC_OK);
	assert_int_equal(check_pair(&c2, 0, nan_pose, E, NULL, &s), EC_ENUMERIC);
	assert_int_equal(check_pair(&c2, 0, H, E, NULL, NULL), EC_EARG);
	check_clear_calibration(&c2);
	assert_int_equal(check_pair(&c2, 0, H, E, NULL, &s), EC_ESTATE);
	assert_string_equal(check_verdict_name(CHECK_V_GRID_MOVED), "grid moved");
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup(test_truth_holds_exactly, setup),
		cmocka_unit_test_setup(test_grid_move_is_its_distance, setup),
		cmocka_unit_test_setup(test_head_turn_turns_false_after_window_and_latches, setup),
		cmocka_unit_test_setup(test_short_excursion_does_not_turn_false, setup),
		cmocka_unit_test_setup(test_recheck_tells_moved_grid_from_changed_x, setup),
		cmocka_unit_test_setup(test_recheck_needs_a_turning_hand_and_pairs, setup),
		cmocka_unit_test_setup(test_errors, setup),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
