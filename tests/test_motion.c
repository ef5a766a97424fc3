/*
 * test_motion.c — relative motions: A X = X B on exact data, the angle pre-selection
 * (counts, angles, axes), capacity and validity errors, and the screw congruence gate
 * (exact data kept whole, gross eye outliers removed with their frames, fixed and
 * derived tolerances, reports that add up, outputs untouched on failure), and the row
 * classification of the motions generated on the fly against the one-pair one.
 */
#include "ec_test.h"

#include "endocal/ec.h"
#include "endocal/motion.h"

#include <string.h>

#include "handeye_synth.h"

#define THETA_T (15.0 * M_PI / 180.0)
#define EXACT_TOL 1e-9        /* mm, and rad */
#define AXIS_TOL 1e-6         /* stored as float */

static struct ec_session S;
static struct ec_motion M[EC_MAX_MOTIONS];

static void test_poses_satisfy_ax_xb(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_exact(20, 1);
	synth_session(&c, &S, &X, NULL);
	struct ec_motion m = {3, 11, {0, 0, 1}, 0};
	struct ec_pose A, B;
	assert_int_equal(ec_motion_poses(&S, &m, &A, &B), EC_OK);
	struct ec_pose AX = ec_pose_compose(A, X), XB = ec_pose_compose(X, B);
	assert_true(ec_pose_rot_diff_deg(AX, XB) < 1e-7);
	assert_true(ec_pose_trans_diff_mm(AX, XB) < EXACT_TOL);
	/* A = H_j^-1 H_i explicitly */
	struct ec_pose Aw = ec_pose_compose(ec_pose_inverse(S.pair[11].H), S.pair[3].H);
	assert_true(ec_pose_trans_diff_mm(A, Aw) < 1e-12);
	/* errors leave the outputs untouched */
	struct ec_pose keep = {{7, 7, 7, 7}, {7, 7, 7}}, keep2 = keep;
	struct ec_motion bad = {3, 20, {0, 0, 1}, 0}, same = {4, 4, {0, 0, 1}, 0};
	assert_int_equal(ec_motion_poses(&S, &bad, &keep, &keep2), EC_EARG);
	assert_int_equal(ec_motion_poses(&S, &same, &keep, &keep2), EC_EARG);
	assert_int_equal(ec_motion_poses(NULL, &m, &keep, &keep2), EC_EARG);
	assert_int_equal(ec_motion_poses(&S, &m, NULL, &keep2), EC_EARG);
	assert_double_equal(keep.q.w, 7, 0);
	assert_double_equal(keep2.t.z, 7, 0);
}

static void test_build_counts_angles_axes(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(60, 2);
	synth_session(&c, &S, &X, NULL);
	uint32_t n = 0;
	struct ec_motion_build_report rep;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_OK);
	assert_int_equal(rep.pairs, 60 * 59 / 2);
	assert_int_equal(rep.kept, n);
	assert_int_equal(rep.kept + rep.small_angle + rep.near_half_turn, rep.pairs);
	assert_true(n > 100);
	uint32_t prev = 0;
	for (uint32_t k = 0; k < n; k++) {
		assert_true(M[k].i < M[k].j && M[k].j < 60);
		uint32_t key = M[k].i * 1024u + M[k].j;
		assert_true(k == 0 || key > prev);   /* ordered by i then j */
		prev = key;
		struct ec_pose A, B;
		assert_int_equal(ec_motion_poses(&S, &M[k], &A, &B), EC_OK);
		struct ec_vec3 rv = ec_quat_to_rotvec(A.q);
		double ang = ec_v3_norm(rv);
		assert_double_equal(M[k].angle_rad, ang, AXIS_TOL);
		assert_true(ang >= THETA_T - AXIS_TOL && ang <= M_PI - THETA_T + AXIS_TOL);
		struct ec_vec3 ax = {M[k].axis[0], M[k].axis[1], M[k].axis[2]};
		assert_double_equal(ec_v3_norm(ax), 1.0, AXIS_TOL);
		assert_true(M[k].axis[2] >= 0);
		assert_double_equal(fabs(ec_v3_dot(ax, ec_v3_scale(rv, 1.0 / ang))), 1.0, AXIS_TOL);
	}
}

/* frames rotating about z by the given angles: pairs' angles are known differences */
static void set_z_rotations(const double *deg, uint32_t n)
{
	memset(&S, 0, sizeof S);
	S.n = n;
	for (uint32_t k = 0; k < n; k++) {
		S.pair[k].H.q = ec_quat_from_axis_angle(ec_v3(0, 0, 1), deg[k] * M_PI / 180.0);
		S.pair[k].E.q = S.pair[k].H.q;
	}
}

static void test_build_angle_bands(void **state)
{
	(void)state;
	/* pairs: (0,1) 10 deg small; (0,2) 170 near half; (0,3) 90 kept; (1,2) 160 kept;
	 * (1,3) 80 kept; (2,3) 80 kept; (0,4) 350 -> 10 small; (1,4) 340 -> 20 kept;
	 * (2,4) 180 near half; (3,4) 260 -> 100 kept */
	const double deg[5] = {0, 10, 170, 90, 350};
	set_z_rotations(deg, 5);
	uint32_t n = 0;
	struct ec_motion_build_report rep;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_OK);
	assert_int_equal(rep.pairs, 10);
	assert_int_equal(rep.small_angle, 2);
	assert_int_equal(rep.near_half_turn, 2);
	assert_int_equal(n, 6);
	/* theta_t = 0 keeps all but the exact half turn... and the identity pair */
	const double deg2[3] = {0, 0, 45};
	set_z_rotations(deg2, 3);
	assert_int_equal(ec_motion_build(&S, 0, M, EC_MAX_MOTIONS, &n, &rep), EC_OK);
	assert_int_equal(n, 2);
	assert_int_equal(rep.small_angle, 1);
	/* fewer than 2 frames: no motion, not an error */
	S.n = 1;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	assert_int_equal(n, 0);
}

static void test_build_errors_untouched(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(10, 3);
	synth_session(&c, &S, &X, NULL);
	struct ec_motion sentinel = {77, 88, {7, 7, 7}, 7};
	M[0] = sentinel;
	uint32_t n = 12345;
	struct ec_motion_build_report rep = {1, 2, 3, 4};
	/* capacity: too many frames, or too small an output */
	S.n = EC_MAX_FRAMES + 1;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_ECAPACITY);
	S.n = 10;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, 44, &n, &rep), EC_ECAPACITY);
	/* arguments */
	assert_int_equal(ec_motion_build(&S, -0.1, M, EC_MAX_MOTIONS, &n, &rep), EC_EARG);
	assert_int_equal(ec_motion_build(&S, M_PI / 2, M, EC_MAX_MOTIONS, &n, &rep), EC_EARG);
	assert_int_equal(ec_motion_build(&S, NAN, M, EC_MAX_MOTIONS, &n, &rep), EC_EARG);
	assert_int_equal(ec_motion_build(NULL, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_EARG);
	assert_int_equal(ec_motion_build(&S, THETA_T, NULL, EC_MAX_MOTIONS, &n, &rep), EC_EARG);
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, NULL, &rep), EC_EARG);
	/* invalid poses */
	assert_int_equal(ec_session_first_invalid(&S), -1);
	S.pair[6].E.t.y = NAN;
	assert_int_equal(ec_session_first_invalid(&S), 6);
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_ENUMERIC);
	S.pair[6].E.t.y = 1;
	S.pair[4].H.q.w *= 1.01;   /* not a unit quaternion */
	assert_int_equal(ec_session_first_invalid(&S), 4);
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, &rep), EC_ENUMERIC);
	assert_int_equal(n, 12345);
	assert_int_equal(rep.pairs, 1);
	assert_int_equal(rep.near_half_turn, 4);
	assert_int_equal(M[0].i, 77);
	assert_double_equal(M[0].angle_rad, 7, 0);
	S.n = EC_MAX_FRAMES + 1;
	assert_int_equal(ec_session_first_invalid(&S), 0);
	assert_int_equal(ec_session_first_invalid(NULL), 0);
}

static void test_gate_exact_keeps_all(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_exact(80, 4);
	synth_session(&c, &S, &X, NULL);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	uint32_t n0 = n;
	struct ec_gate_report rep;
	assert_int_equal(ec_motion_gate(&S, M, &n, NULL, &rep), EC_OK);
	assert_int_equal(n, n0);
	assert_int_equal(rep.in, n0);
	assert_int_equal(rep.kept, n0);
	assert_int_equal(rep.frames_dropped, 0);
	assert_true(rep.angle_scale_rad < 1e-10 && rep.d_scale_mm < 1e-8);
	/* derived tolerances fall back to their floors on noise-free data */
	struct ec_gate_options o;
	ec_gate_options_default(&o);
	assert_double_equal(rep.angle_tol_rad, o.angle_floor_rad, 0);
	assert_double_equal(rep.d_tol_mm, o.d_floor_mm, 0);
}

static int touches(const struct ec_motion *m, const uint8_t *bad) { return bad[m->i] || bad[m->j]; }

static void test_gate_drops_outlier_frames(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(200, 5);
	c.outlier_frac = 0.05;
	uint8_t bad[EC_MAX_FRAMES] = {0};
	uint32_t nout = synth_session(&c, &S, &X, bad);
	assert_true(nout >= 5);


	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	uint32_t n0 = n, clean_in = 0;
	for (uint32_t k = 0; k < n; k++)
		clean_in += !touches(&M[k], bad);
	struct ec_gate_report rep;
	assert_int_equal(ec_motion_gate(&S, M, &n, NULL, &rep), EC_OK);
	assert_int_equal(rep.in, n0);
	assert_int_equal(rep.kept, n);
	assert_int_equal(rep.kept + rep.angle + rep.d + rep.frame, rep.in);
	assert_int_equal(rep.frames_dropped, nout);
	uint32_t clean_kept = 0;
	for (uint32_t k = 0; k < n; k++) {
		assert_false(touches(&M[k], bad));   /* no motion of an outlier frame survives */
		clean_kept++;
	}
	assert_true(clean_kept > 0.95 * clean_in);
	/* derived tolerances: around 4 robust sigmas of ~0.25 deg / ~2.5 mm noise */
	assert_true(rep.angle_tol_rad > 0.3 * M_PI / 180 && rep.angle_tol_rad < 3 * M_PI / 180);
	assert_true(rep.d_tol_mm > 2 && rep.d_tol_mm < 30);
	assert_double_equal(rep.angle_tol_rad, 4.0 * rep.angle_scale_rad, 1e-15);

	/* without the frame consensus, some outlier motions pass the screw tests */
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	struct ec_gate_options o;
	ec_gate_options_default(&o);
	o.frame_reject_frac = 0;
	assert_int_equal(ec_motion_gate(&S, M, &n, &o, &rep), EC_OK);
	assert_int_equal(rep.frames_dropped, 0);
	assert_int_equal(rep.frame, 0);
	uint32_t leaked = 0;
	for (uint32_t k = 0; k < n; k++)
		leaked += touches(&M[k], bad);
	assert_true(leaked > 0);
	/* fixed tolerances are used as given, about a zero center */
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	o.angle_tol_rad = 0.1 * M_PI / 180;
	o.d_tol_mm = 1.0;
	uint32_t before = n;
	assert_int_equal(ec_motion_gate(&S, M, &n, &o, &rep), EC_OK);
	assert_double_equal(rep.angle_tol_rad, o.angle_tol_rad, 0);
	assert_double_equal(rep.d_tol_mm, 1.0, 0);
	assert_double_equal(rep.angle_median_rad, 0, 0);
	assert_true(n < 0.7 * before);
	for (uint32_t k = 0; k < n; k++) {
		struct ec_pose A, B;
		ec_motion_poses(&S, &M[k], &A, &B);
		double aa = ec_v3_norm(ec_quat_to_rotvec(A.q)), ab = ec_v3_norm(ec_quat_to_rotvec(B.q));
		assert_true(fabs(aa - ab) <= o.angle_tol_rad + 1e-12);
	}
}

/* ec_scan_row (8 lanes where the CPU has AVX2, then 4, then one) gives every motion the
 * class and the axis and angle of ec_scan_pair, bit for bit: a session with misdetected
 * boards (all classes occur), rows started at every offset so that each loop and tail
 * sees every lane. */
static struct ec_scan SC;
static struct ec_motion ROW[EC_MAX_FRAMES];

static void test_scan_row_same_as_pair(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(300, 7);
	c.outlier_frac = 0.05;
	synth_session(&c, &S, &X, NULL);
	struct ec_gate_report rep;
	struct ec_gate_options o;
	ec_gate_options_default(&o);
	assert_int_equal(ec_scan_init(&SC, &S, THETA_T, &o, &rep), EC_OK);
	uint32_t bad = 0, seen[EC_SCAN_N_CLASSES] = {0};
	for (uint32_t i = 0; i + 1 < S.n; i++) {
		uint32_t j0 = i + 1 + i % 11 < S.n ? i + 1 + i % 11 : i + 1;
		uint32_t count[EC_SCAN_N_CLASSES] = {0}, want[EC_SCAN_N_CLASSES] = {0};
		uint32_t got = ec_scan_row(&SC, i, j0, S.n, 1, ROW, count), k = 0;
		for (uint32_t j = j0; j < S.n; j++) {
			struct ec_motion m;
			enum ec_scan_class cl = ec_scan_pair(&SC, i, j, &m);
			want[cl]++;
			seen[cl]++;
			if (cl != EC_SCAN_KEPT)
				continue;
			bad += k >= got || ROW[k].i != m.i || ROW[k].j != m.j || memcmp(ROW[k].axis, m.axis, sizeof m.axis) ||
			       ROW[k].angle_rad != m.angle_rad;
			k++;
		}
		bad += k != got || memcmp(count, want, sizeof count) != 0;
	}
	assert_int_equal(bad, 0);
	for (int cl = 0; cl < EC_SCAN_N_CLASSES; cl++)
		assert_true(seen[cl] > 0);   /* every class was compared */
}

static void test_gate_errors_untouched(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(30, 6);
	synth_session(&c, &S, &X, NULL);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	struct ec_motion first = M[0];
	uint32_t n0 = n;
	struct ec_gate_report rep;
	memset(&rep, 0x5a, sizeof rep);
	struct ec_gate_report rep0 = rep;
	/* a non-finite pose used by some motion */
	S.pair[M[n / 2].j].E.q.x = NAN;
	assert_int_equal(ec_motion_gate(&S, M, &n, NULL, &rep), EC_ENUMERIC);
	S.pair[M[n / 2].j].E.q.x = 0;
	synth_session(&c, &S, &X, NULL);
	/* an index out of range */
	M[n - 1].j = 30;
	assert_int_equal(ec_motion_gate(&S, M, &n, NULL, &rep), EC_EARG);
	M[n - 1].j = 29;
	struct ec_gate_options o;
	ec_gate_options_default(&o);
	o.k_sigma = 0;
	assert_int_equal(ec_motion_gate(&S, M, &n, &o, &rep), EC_EARG);
	ec_gate_options_default(&o);
	o.d_floor_mm = NAN;
	assert_int_equal(ec_motion_gate(&S, M, &n, &o, &rep), EC_EARG);
	assert_int_equal(ec_motion_gate(NULL, M, &n, NULL, &rep), EC_EARG);
	assert_int_equal(ec_motion_gate(&S, M, NULL, NULL, &rep), EC_EARG);
	assert_int_equal(n, n0);
	assert_int_equal(M[0].i, first.i);
	assert_int_equal(M[0].j, first.j);
	assert_memory_equal(&rep, &rep0, sizeof rep);
	/* an empty list is fine */
	uint32_t zero = 0;
	assert_int_equal(ec_motion_gate(&S, M, &zero, NULL, NULL), EC_OK);
	assert_int_equal(zero, 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_poses_satisfy_ax_xb),
		cmocka_unit_test(test_build_counts_angles_axes),
		cmocka_unit_test(test_build_angle_bands),
		cmocka_unit_test(test_build_errors_untouched),
		cmocka_unit_test(test_gate_exact_keeps_all),
		cmocka_unit_test(test_gate_drops_outlier_frames),
		cmocka_unit_test(test_gate_errors_untouched),
		cmocka_unit_test(test_scan_row_same_as_pair),
	};
	return cmocka_run_group_tests_name("motion", tests, NULL, NULL);
}
