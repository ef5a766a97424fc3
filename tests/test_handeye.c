/*
 * test_handeye.c — the CGA hand-eye solver: the 6x8 block annihilates the true X,
 * the Givens triangle reproduces the normal matrix, exact recovery on noise-free data
 * (1e-9), named tolerances on noisy data and on data with 5% gross eye outliers
 * (gate + robust refinement), the analytic Jacobian of the refinement against finite
 * differences, and every degenerate case returning EC_ENUMERIC with *out untouched.
 * Includes handeye.c, handeye_frames.c and handeye_motions.c to reach their static
 * helpers (chrony's unit-test habit).
 */
#include "ec_test.h"

#include "../src/core/handeye.c"
#include "../src/core/handeye_frames.c"
#include "../src/core/handeye_motions.c"

#include "endocal/ec.h"

#include "handeye_synth.h"

#define THETA_T (15.0 * M_PI / 180.0)
#define EXACT_ROT_DEG 1e-9
#define EXACT_MM 1e-9
/* noisy session (eye 0.15 deg / 0.4 mm / 1 mm depth, hand 0.1 deg / 0.25 mm), 270 frames */
#define NOISY_ROT_DEG 0.15
#define NOISY_MM 1.0
/* the robustness target: 5% gross eye outliers */
#define OUTLIER_ROT_DEG 0.2
#define OUTLIER_MM 1.0

static struct ec_session S;
static struct ec_motion M[EC_MAX_MOTIONS];

/* an evenly strided subset of n motions, standing in for the VQ selection */
static uint32_t stride_subset(uint32_t total, uint32_t want)
{
	if (want >= total)
		return total;
	for (uint32_t k = 0; k < want; k++)
		M[k] = M[(uint64_t)k * total / want];
	return want;
}

static void test_block_annihilates_truth(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_exact(12, 31);
	synth_session(&c, &S, &X, NULL);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	struct cga_dq8 x = cga_motor_to_dq8(cga_motor_from_pose(X));
	struct handeye_accum acc;
	handeye_accum_init(&acc, 1.0);
	double N[64] = {0};
	for (uint32_t k = 0; k < n; k++) {
		struct ec_pose A, B;
		ec_motion_poses(&S, &M[k], &A, &B);
		struct cga_motor MA = cga_motor_from_pose(A), MB = cga_motor_from_pose(B);
		/* any motor sign gives the same block */
		if (k % 2)
			MA = cga_motor_negate(MA);
		struct ec_mat68 D;
		handeye_block(MA, MB, &D);
		for (int r = 0; r < 6; r++) {
			double s = 0;
			for (int j = 0; j < 8; j++)
				s += D.m[8 * r + j] * x.v[j];
			assert_double_equal(s, 0, 1e-9);
		}
		for (int i = 0; i < 8; i++)
			for (int j = 0; j < 8; j++)
				for (int r = 0; r < 6; r++)
					N[8 * i + j] += D.m[8 * r + i] * D.m[8 * r + j];
		assert_int_equal(handeye_accum_add(&acc, MA, MB), EC_OK);
	}
	assert_int_equal(acc.motions, n);
	/* R^T R == sum D^T D, R upper triangular */
	for (int i = 0; i < 8; i++)
		for (int j = 0; j < 8; j++) {
			double s = 0;
			for (int k = 0; k < 8; k++)
				s += acc.r.m[8 * k + i] * acc.r.m[8 * k + j];
			assert_double_equal(s, N[8 * i + j], 1e-8 * (1 + fabs(N[8 * i + j])));
			if (i > j)
				assert_double_equal(acc.r.m[8 * i + j], 0, 0);
		}
}

static void check_exact(uint32_t frames, uint64_t seed, const struct handeye_options *o)
{
	struct ec_pose X;
	struct synth_cfg c = synth_exact(frames, seed);
	synth_session(&c, &S, &X, NULL);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	n = stride_subset(n, 400);
	struct handeye_result r;
	assert_int_equal(handeye_solve(&S, M, n, o, &r), EC_OK);
	assert_true(ec_pose_rot_diff_deg(r.linear.X, X) < EXACT_ROT_DEG);
	assert_true(ec_pose_trans_diff_mm(r.linear.X, X) < EXACT_MM);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < EXACT_ROT_DEG);
	assert_true(ec_pose_trans_diff_mm(r.X, X) < EXACT_MM);
	/* a 2-D null space: two tiny singular values, a clear gap to the sixth (Eigen
	 * returns them sorted, so sv[7] <= sv[6] needs no test) */
	assert_true(r.linear.sv[6] < 1e-9 * r.linear.sv[0]);
	assert_true(r.linear.sv[5] > 1e6 * r.linear.sv[6]);
	assert_true(r.linear.sv[5] > 1e-3 * r.linear.sv[0]);
	assert_double_equal(r.linear.cond, r.linear.sv[0] / r.linear.sv[5], 1e-12 * r.linear.cond);
	/* the motor, the pose and the 4x4 agree */
	double T[16];
	cga_motor_to_mat4(r.M_X, T);
	for (int k = 0; k < 16; k++)
		assert_double_equal(T[k], r.X_mat4[k], 1e-9);
	assert_true(r.M_X.s >= 0);
	assert_int_equal(r.motions, n);
	if (o->refine && o->refine_frames) {
		/* every motion given, every frame of them an inlier, G = H_i X E_i */
		assert_int_equal(r.refine_motions, n);
		assert_int_equal(r.inliers, n);
		assert_true(r.have_G);
		assert_true(r.refine_nframes >= 3 && r.refine_nframes <= frames);
		assert_int_equal(r.inlier_frames, r.refine_nframes);
		struct ec_pose G = ec_pose_compose(S.pair[0].H, ec_pose_compose(X, S.pair[0].E));
		assert_true(ec_pose_rot_diff_deg(r.G, G) < EXACT_ROT_DEG);
		assert_true(ec_pose_trans_diff_mm(r.G, G) < EXACT_MM);
		return;
	}
	assert_false(r.have_G);
	uint32_t cap = o->refine_max_motions;
	uint32_t used = !o->refine ? 0 : cap && n > cap ? (n + (n + cap - 1) / cap - 1) / ((n + cap - 1) / cap) : n;
	assert_int_equal(r.refine_motions, used);
	assert_int_equal(r.inliers, o->refine ? used : n);
}

static void test_exact_recovery(void **state)
{
	(void)state;
	struct handeye_options o;
	handeye_options_default(&o);
	for (uint64_t seed = 1; seed <= 5; seed++)
		check_exact(60, seed, &o);
	check_exact(10, 6, &o);   /* the size of the viking recording */
	o.refine = 0;
	check_exact(60, 7, &o);
	o.length_scale = 1;       /* plain mm */
	check_exact(60, 8, &o);
	o.length_scale = 1e-3;    /* metres */
	check_exact(60, 9, &o);
	o.refine = 1;
	o.robust = 0;
	check_exact(60, 10, &o);
	o.robust = 1;
	o.lever_arm = 0;             /* per-axis noise scales only */
	check_exact(60, 12, &o);
	o.lever_arm = 1;
	o.refine_frames = 0;         /* the refinement over motions */
	check_exact(60, 13, &o);
	o.robust = 0;
	check_exact(60, 14, &o);
	o.robust = 1;
	o.refine_max_motions = 50;   /* the refinement on a strided eighth */
	check_exact(60, 11, &o);
}

/* sum over the motions M[0 .. n-1] of |e_rot|^2 / sr^2 + |e_t|^2 / st^2 at X */
static double motion_cost(uint32_t n, struct ec_pose X, double sr, double st)
{
	double c = 0;
	for (uint32_t k = 0; k < n; k++) {
		struct ec_pose A, B;
		double er[3], et[3];
		assert_int_equal(ec_motion_poses(&S, &M[k], &A, &B), EC_OK);
		handeye_residual(A, B, X, er, et);
		c += (er[0] * er[0] + er[1] * er[1] + er[2] * er[2]) / (sr * sr) +
		     (et[0] * et[0] + et[1] * et[1] + et[2] * et[2]) / (st * st);
	}
	return c;
}

static void test_noisy_within_tolerance(void **state)
{
	(void)state;
	for (uint64_t seed = 11; seed <= 13; seed++) {
		struct ec_pose X;
		struct synth_cfg c = synth_default(270, seed);
		synth_session(&c, &S, &X, NULL);
		uint32_t n;
		assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
		assert_int_equal(ec_motion_gate(&S, M, &n, NULL, NULL), EC_OK);
		n = stride_subset(n, 500);
		struct handeye_result r;
		assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_OK);
		print_message("seed %d: linear %.4f deg %.3f mm, refined %.4f deg %.3f mm, sigma %.3f deg %.3f mm, inliers %u/%u\n",
			      (int)seed, ec_pose_rot_diff_deg(r.linear.X, X), ec_pose_trans_diff_mm(r.linear.X, X),
			      ec_pose_rot_diff_deg(r.X, X), ec_pose_trans_diff_mm(r.X, X),
			      r.rot_sigma_rad * 180 / M_PI, r.trans_sigma_mm, r.inliers, r.motions);
		assert_true(ec_pose_rot_diff_deg(r.linear.X, X) < NOISY_ROT_DEG);
		assert_true(ec_pose_trans_diff_mm(r.linear.X, X) < NOISY_MM);
		assert_true(ec_pose_rot_diff_deg(r.X, X) < NOISY_ROT_DEG);
		assert_true(ec_pose_trans_diff_mm(r.X, X) < NOISY_MM);
		assert_int_equal(r.refined, 1);
		assert_true(r.inliers > 0.9 * n && r.inliers <= n);
		/* the estimated noise scales are of the order of the simulated noise */
		assert_true(r.rot_sigma_rad > 0.05 * M_PI / 180 && r.rot_sigma_rad < 1.0 * M_PI / 180);
		assert_true(r.trans_sigma_mm > 0.2 && r.trans_sigma_mm < 10);
		/* the refinement lowers the weighted cost it minimizes: without trimming (one
		 * set of motions, the scales it reports), sum |e_rot|^2 / s_r^2 + |e_t|^2 / s_t^2
		 * at the refined X is below that at the linear X */
		struct handeye_options ho;
		handeye_options_default(&ho);
		ho.robust = 0;
		ho.refine_frames = 0;
		struct handeye_result rr;
		assert_int_equal(handeye_solve(&S, M, n, &ho, &rr), EC_OK);
		assert_int_equal(rr.refined, 1);
		double c_lin = motion_cost(n, rr.linear.X, rr.rot_sigma_rad, rr.trans_sigma_mm);
		double c_ref = motion_cost(n, rr.X, rr.rot_sigma_rad, rr.trans_sigma_mm);
		print_message("weighted cost: linear %.6g, refined %.6g\n", c_lin, c_ref);
		assert_true(c_ref < c_lin);
	}
}

static void test_outliers_with_gate(void **state)
{
	(void)state;
	for (uint64_t seed = 21; seed <= 23; seed++) {
		struct ec_pose X;
		struct synth_cfg c = synth_default(270, seed);
		c.outlier_frac = 0.05;
		uint32_t nout = synth_session(&c, &S, &X, NULL);
		assert_true(nout > 5);
		uint32_t n;
		assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
		uint32_t all = n;
		/* the linear solution on ungated motions, for comparison */
		struct handeye_options o;
		handeye_options_default(&o);
		o.refine = 0;
		struct handeye_result r0;
		assert_int_equal(handeye_solve(&S, M, stride_subset(all, 2000), &o, &r0), EC_OK);
		assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
		struct ec_gate_report g;
		assert_int_equal(ec_motion_gate(&S, M, &n, NULL, &g), EC_OK);
		n = stride_subset(n, 500);
		struct handeye_result r;
		assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_OK);
		print_message("seed %d: %u outlier frames, ungated linear %.3f deg %.2f mm; gate dropped %u frames; "
			      "linear %.4f deg %.3f mm, refined %.4f deg %.3f mm\n",
			      (int)seed, nout, ec_pose_rot_diff_deg(r0.X, X), ec_pose_trans_diff_mm(r0.X, X),
			      g.frames_dropped, ec_pose_rot_diff_deg(r.linear.X, X),
			      ec_pose_trans_diff_mm(r.linear.X, X), ec_pose_rot_diff_deg(r.X, X),
			      ec_pose_trans_diff_mm(r.X, X));
		/* the outliers matter: ungated, the error is several times larger */
		assert_true(ec_pose_rot_diff_deg(r0.X, X) > 3 * ec_pose_rot_diff_deg(r.X, X));
		assert_true(ec_pose_rot_diff_deg(r.X, X) < OUTLIER_ROT_DEG);
		assert_true(ec_pose_trans_diff_mm(r.X, X) < OUTLIER_MM);
	}
}

static void test_robust_refinement_without_gate(void **state)
{
	(void)state;
	/* the refinement's trimming alone copes with outlier motions it is given */
	struct ec_pose X;
	struct synth_cfg c = synth_default(200, 24);
	c.outlier_frac = 0.03;
	synth_session(&c, &S, &X, NULL);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	n = stride_subset(n, 1500);
	struct handeye_options o;
	handeye_options_default(&o);
	struct handeye_result r, rn;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_OK);
	o.robust = 0;
	assert_int_equal(handeye_solve(&S, M, n, &o, &rn), EC_OK);
	print_message("robust %.4f deg %.3f mm (%u/%u inliers); plain %.4f deg %.3f mm\n",
		      ec_pose_rot_diff_deg(r.X, X), ec_pose_trans_diff_mm(r.X, X), r.inliers, n,
		      ec_pose_rot_diff_deg(rn.X, X), ec_pose_trans_diff_mm(rn.X, X));
	assert_true(r.inliers < n);
	assert_int_equal(rn.inliers, n);
	assert_true(ec_pose_trans_diff_mm(r.X, X) < ec_pose_trans_diff_mm(rn.X, X));
	assert_true(ec_pose_trans_diff_mm(r.X, X) < OUTLIER_MM);
}

static void test_jacobian_matches_finite_differences(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(20, 41);
	synth_session(&c, &S, &X, NULL);
	/* evaluate away from the optimum so the residuals are not small */
	double off[6] = {0.02, -0.01, 0.015, 3, -2, 1};
	struct ec_pose X0 = apply_step(X, off);
	for (uint32_t k = 0; k < 10; k++) {
		struct ec_motion m = {(uint16_t)k, (uint16_t)(k + 7), {0, 0, 1}, 0};
		struct ec_pose A, B;
		ec_motion_poses(&S, &m, &A, &B);
		double e[6], J[36];
		he_residual_jac(A, B, X0, e, J);
		double er[3], et[3];
		handeye_residual(A, B, X0, er, et);
		for (int r = 0; r < 3; r++) {
			assert_double_equal(er[r], e[r], 0);
			assert_double_equal(et[r], e[3 + r], 0);
		}
		for (int p = 0; p < 6; p++) {
			double h = p < 3 ? 1e-6 : 1e-4, dp[6] = {0}, dm[6] = {0}, ep[6], em[6];
			dp[p] = h;
			dm[p] = -h;
			he_residual_jac(A, B, apply_step(X0, dp), ep, NULL);
			he_residual_jac(A, B, apply_step(X0, dm), em, NULL);
			for (int r = 0; r < 6; r++)
				assert_double_equal(J[6 * r + p], (ep[r] - em[r]) / (2 * h), 1e-6 * (1 + fabs(J[6 * r + p])));
		}
	}
}

/* ---- the frame refinement ---------------------------------------------------------- */

/* Noise as the product's noise model says (synth.h): eye rotation about the grid origin
 * and translation per camera axis, hand rotation about the marker origin and isotropic
 * translation. handeye_synth.h's hand noise turns about the tracker origin instead, so
 * the sessions below start exact and get this noise here. */
#define PIN_EYE_DEG 0.15
#define PIN_EYE_XY_MM 0.4
#define PIN_EYE_Z_MM 1.0
#define PIN_HAND_DEG 0.1
#define PIN_HAND_MM 0.25

static void add_model_noise(struct ec_session *s, uint64_t seed)
{
	struct synth_rng r = {seed * 0x9e3779b97f4a7c15ull + 1};
	double d2r = M_PI / 180.0;
	for (uint32_t i = 0; i < s->n; i++) {
		struct ec_pose *E = &s->pair[i].E, *H = &s->pair[i].H;
		struct ec_vec3 re = {synth_gauss(&r), synth_gauss(&r), synth_gauss(&r)};
		E->q = ec_quat_mul(ec_quat_from_rotvec(ec_v3_scale(re, PIN_EYE_DEG * d2r)), E->q);
		E->t = ec_v3_add(E->t, ec_v3(PIN_EYE_XY_MM * synth_gauss(&r), PIN_EYE_XY_MM * synth_gauss(&r),
					      PIN_EYE_Z_MM * synth_gauss(&r)));
		struct ec_vec3 rh = {synth_gauss(&r), synth_gauss(&r), synth_gauss(&r)};
		H->q = ec_quat_mul(ec_quat_from_rotvec(ec_v3_scale(rh, PIN_HAND_DEG * d2r)), H->q);
		H->t = ec_v3_add(H->t, ec_v3(PIN_HAND_MM * synth_gauss(&r), PIN_HAND_MM * synth_gauss(&r),
					      PIN_HAND_MM * synth_gauss(&r)));
	}
}

static void test_frame_jacobian_matches_finite_differences(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_default(20, 42);
	synth_session(&c, &S, &X, NULL);
	struct ec_pose G = ec_pose_compose(S.pair[0].H, ec_pose_compose(X, S.pair[0].E));
	/* away from the optimum so that the residuals are not small */
	double off[12] = {0.02, -0.01, 0.015, 3, -2, 1, -0.01, 0.02, 0.01, 4, 2, -3};
	apply_step12(&X, &G, off);
	struct fpoint x = fpoint_make(X, G);
	for (uint32_t k = 0; k < S.n; k++) {
		double e[6], l[3], J[72];
		frame_residual(S.pair[k].H, S.pair[k].E, &x, e, l, J);
		/* the lever arm is the grid origin seen from the marker, camera axes */
		struct ec_pose P = ec_pose_compose(ec_pose_inverse(S.pair[k].H), G);
		struct ec_vec3 lv = ec_quat_rotate(ec_quat_conj(X.q), P.t);
		assert_double_equal(l[0], lv.x, 1e-9);
		assert_double_equal(l[1], lv.y, 1e-9);
		assert_double_equal(l[2], lv.z, 1e-9);
		for (int p = 0; p < 12; p++) {
			double h = p % 6 < 3 ? 1e-6 : 1e-4, dp[12] = {0}, dm[12] = {0}, ep[6], em[6];
			dp[p] = h;
			dm[p] = -h;
			struct ec_pose Xp = X, Gp = G, Xm = X, Gm = G;
			apply_step12(&Xp, &Gp, dp);
			apply_step12(&Xm, &Gm, dm);
			struct fpoint xp = fpoint_make(Xp, Gp), xm = fpoint_make(Xm, Gm);
			frame_residual(S.pair[k].H, S.pair[k].E, &xp, ep, NULL, NULL);
			frame_residual(S.pair[k].H, S.pair[k].E, &xm, em, NULL, NULL);
			for (int r = 0; r < 6; r++)
				assert_double_equal(J[12 * r + p], (ep[r] - em[r]) / (2 * h), 1e-6 * (1 + fabs(J[12 * r + p])));
		}
	}
}

static void test_frame_covariance_whitening(void **state)
{
	(void)state;
	/* L L^T reproduces the documented covariance, with the lever-arm blocks */
	struct fnoise nz = {{1e-5, 2e-5, 3e-5}, {0.2, 0.3, 1.1}, 4e-6};
	double l[3] = {30, -60, 150}, L[36];
	assert_true(frame_chol(&nz, l, L));
	double Lx[9] = {0, -l[2], l[1], l[2], 0, -l[0], -l[1], l[0], 0};
	double l2 = l[0] * l[0] + l[1] * l[1] + l[2] * l[2];
	for (int i = 0; i < 6; i++)
		for (int j = 0; j < 6; j++) {
			double v = 0;
			for (int k = 0; k < 6; k++)
				v += L[6 * i + k] * L[6 * j + k];
			double want;
			if (i < 3 && j < 3)
				want = i == j ? nz.r[i] : 0;
			else if (i < 3)
				want = nz.b * Lx[3 * i + (j - 3)];
			else if (j < 3)
				want = nz.b * Lx[3 * j + (i - 3)];
			else
				want = (i == j ? nz.t[i - 3] : 0) + nz.b * ((i == j) * l2 - l[i - 3] * l[j - 3]);
			assert_double_equal(v, want, 1e-12 * (1 + fabs(want)));
		}
	/* a hand share above the whole rotation variance is not a covariance */
	nz.b = 2e-5;
	assert_false(frame_chol(&nz, l, L));
}

/* The refinement's gain, pinned on fixed seeds: 240 independent random frames (this
 * generator's orbit, well conditioned: the linear step is already good here), noise
 * of the product's model, 500 strided motions after the gate. Measured over seeds
 * 61-90: sums linear 0.791 deg / 2.97 mm, motion refinement 0.789 deg / 2.94 mm, frame
 * refinement 0.653 deg / 2.64 mm; per seed the frame refinement stays below 0.041 deg
 * and 0.19 mm. (On the smooth hand-held sessions of `endocal synth` the gain is larger:
 * docs/bench-calib.md.) */
#define PIN_FRAMES 240
#define PIN_SEEDS 30
#define PIN_ROT_DEG 0.05
#define PIN_MM 0.3

static void test_frame_refinement_beats_linear(void **state)
{
	(void)state;
	double lin_r = 0, lin_t = 0, ref_r = 0, ref_t = 0, mot_r = 0, mot_t = 0;
	double e2_r = 0, e2_t = 0, p2_r = 0, p2_t = 0;   /* squared errors, squared predictions */
	for (uint64_t seed = 61; seed < 61 + PIN_SEEDS; seed++) {
		struct ec_pose X;
		struct synth_cfg c = synth_exact(PIN_FRAMES, seed);
		synth_session(&c, &S, &X, NULL);
		add_model_noise(&S, seed);
		uint32_t n;
		assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
		assert_int_equal(ec_motion_gate(&S, M, &n, NULL, NULL), EC_OK);
		n = stride_subset(n, 500);
		struct handeye_options o;
		handeye_options_default(&o);
		struct handeye_result r, rm;
		assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_OK);
		o.refine_frames = 0;
		assert_int_equal(handeye_solve(&S, M, n, &o, &rm), EC_OK);
		double lr = ec_pose_rot_diff_deg(r.linear.X, X), lt = ec_pose_trans_diff_mm(r.linear.X, X);
		double fr = ec_pose_rot_diff_deg(r.X, X), ft = ec_pose_trans_diff_mm(r.X, X);
		double mr = ec_pose_rot_diff_deg(rm.X, X), mt = ec_pose_trans_diff_mm(rm.X, X);
		assert_true(fr < PIN_ROT_DEG);
		assert_true(ft < PIN_MM);
		assert_true(r.refined && r.have_G && !r.refine_kept_start);
		assert_true(r.refine_cost_end <= r.refine_cost_start);
		lin_r += lr, lin_t += lt, ref_r += fr, ref_t += ft, mot_r += mr, mot_t += mt;
		e2_r += fr * fr, e2_t += ft * ft;
		p2_r += pow(r.rot_std_rad * 180 / M_PI, 2), p2_t += r.trans_std_mm * r.trans_std_mm;
		/* the noise model finds the simulated noise: rotation eye + hand per axis,
		 * translation eye + hand per axis (depth worse), hand rotation alone (a 20%
		 * band: ~4 standard errors of a variance from 240 frames) */
		double d2r = M_PI / 180.0;
		double rot = sqrt(PIN_EYE_DEG * PIN_EYE_DEG + PIN_HAND_DEG * PIN_HAND_DEG) * d2r;
		double txy = sqrt(PIN_EYE_XY_MM * PIN_EYE_XY_MM + PIN_HAND_MM * PIN_HAND_MM);
		double tz = sqrt(PIN_EYE_Z_MM * PIN_EYE_Z_MM + PIN_HAND_MM * PIN_HAND_MM);
		for (int k = 0; k < 3; k++)
			assert_double_equal(r.eye_rot_sigma_rad[k], rot, 0.2 * rot);
		assert_double_equal(r.eye_trans_sigma_mm[0], txy, 0.2 * txy);
		assert_double_equal(r.eye_trans_sigma_mm[1], txy, 0.2 * txy);
		assert_double_equal(r.eye_trans_sigma_mm[2], tz, 0.2 * tz);
		assert_double_equal(r.hand_rot_sigma_rad, PIN_HAND_DEG * d2r, 0.3 * PIN_HAND_DEG * d2r);
	}
	print_message("sums: linear %.4f deg %.3f mm, motions %.4f deg %.3f mm, frames %.4f deg %.3f mm\n", lin_r,
		      lin_t, mot_r, mot_t, ref_r, ref_t);
	/* over the seeds, the frame refinement beats the linear step and the motion
	 * refinement in rotation and in translation */
	assert_true(ref_r < 0.9 * lin_r && ref_t < 0.95 * lin_t);
	assert_true(ref_r < 0.9 * mot_r && ref_t < 0.95 * mot_t);
	/* the predicted standard errors are the errors one sees: RMS over the seeds within
	 * a factor 1.5 (measured: 0.0254 deg predicted for 0.0230 deg seen, 0.096 mm for
	 * 0.096 mm) */
	print_message("RMS error %.4f deg %.3f mm, predicted %.4f deg %.3f mm\n", sqrt(e2_r / PIN_SEEDS),
		      sqrt(e2_t / PIN_SEEDS), sqrt(p2_r / PIN_SEEDS), sqrt(p2_t / PIN_SEEDS));
	assert_true(e2_r < 1.5 * 1.5 * p2_r && p2_r < 1.5 * 1.5 * e2_r);
	assert_true(e2_t < 1.5 * 1.5 * p2_t && p2_t < 1.5 * 1.5 * e2_t);
}

static void test_frame_refinement_trims_outlier_frames(void **state)
{
	(void)state;
	/* no gate: the trimming alone must find the misdetected boards */
	struct ec_pose X;
	struct synth_cfg c = synth_exact(200, 71);
	c.outlier_frac = 0.05;
	static uint8_t bad[EC_MAX_FRAMES];
	uint32_t nout = synth_session(&c, &S, &X, bad);
	assert_true(nout >= 5);
	add_model_noise(&S, 71);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	n = stride_subset(n, 3000);
	struct handeye_result r;
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_OK);
	print_message("%u outlier frames: linear %.3f deg %.2f mm, refined %.4f deg %.3f mm, %u/%u inlier frames\n", nout,
		      ec_pose_rot_diff_deg(r.linear.X, X), ec_pose_trans_diff_mm(r.linear.X, X),
		      ec_pose_rot_diff_deg(r.X, X), ec_pose_trans_diff_mm(r.X, X), r.inlier_frames, r.refine_nframes);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < OUTLIER_ROT_DEG);
	assert_true(ec_pose_trans_diff_mm(r.X, X) < OUTLIER_MM);
	assert_true(ec_pose_rot_diff_deg(r.X, X) < 0.5 * ec_pose_rot_diff_deg(r.linear.X, X));
	/* every outlier frame trimmed, at most 1% of the good ones with it */
	assert_true(r.inlier_frames <= r.refine_nframes - nout);
	assert_true(r.inlier_frames >= r.refine_nframes - nout - r.refine_nframes / 100);
	assert_true(r.inliers < n);
}

static void test_frame_refinement_start_check(void **state)
{
	(void)state;
	/* with no LM iteration allowed the refined (X, G) is the start with G unfitted:
	 * the start with its G refitted costs less, so X stays the linear one */
	struct ec_pose X;
	struct synth_cfg c = synth_exact(80, 72);
	synth_session(&c, &S, &X, NULL);
	add_model_noise(&S, 72);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	n = stride_subset(n, 400);
	struct handeye_options o;
	handeye_options_default(&o);
	o.max_iter = 0;
	struct handeye_result r;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_OK);
	assert_int_equal(r.refine_kept_start, 1);
	assert_true(r.refine_cost_start < r.refine_cost_end);
	assert_memory_equal(&r.X, &r.linear.X, sizeof r.X);
	/* with iterations it moves and ends no worse than it began */
	o.max_iter = 50;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_OK);
	assert_int_equal(r.refine_kept_start, 0);
	assert_true(r.refine_cost_end <= r.refine_cost_start);
	assert_true(ec_pose_rot_diff_deg(r.X, r.linear.X) > 0);
}

static void test_solve_frames(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_exact(120, 73);
	synth_session(&c, &S, &X, NULL);
	add_model_noise(&S, 73);
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	/* few motions for the linear step (their frames are a part of the session), every
	 * frame for the refinement */
	n = stride_subset(n, 40);
	static uint32_t fr[EC_MAX_FRAMES];
	for (uint32_t i = 0; i < S.n; i++)
		fr[i] = i;
	struct handeye_result r1, r2, keep;
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r1), EC_OK);
	assert_int_equal(handeye_solve_frames(&S, M, n, fr, S.n, NULL, &r2), EC_OK);
	assert_true(r1.refine_nframes < S.n);
	assert_int_equal(r2.refine_nframes, S.n);
	assert_memory_equal(&r1.linear, &r2.linear, sizeof r1.linear);
	print_message("frames of 40 motions (%u): %.4f deg %.3f mm; all %u frames: %.4f deg %.3f mm\n",
		      r1.refine_nframes, ec_pose_rot_diff_deg(r1.X, X), ec_pose_trans_diff_mm(r1.X, X), r2.refine_nframes,
		      ec_pose_rot_diff_deg(r2.X, X), ec_pose_trans_diff_mm(r2.X, X));
	assert_true(ec_pose_trans_diff_mm(r2.X, X) < PIN_MM);
	assert_true(ec_pose_rot_diff_deg(r2.X, X) < PIN_ROT_DEG);
	/* NULL frames is handeye_solve */
	assert_int_equal(handeye_solve_frames(&S, M, n, NULL, 5, NULL, &r2), EC_OK);
	assert_memory_equal(&r1, &r2, sizeof r1);
	/* a frame outside the session, a non-finite frame: errors, *out untouched */
	memset(&keep, 0x5a, sizeof keep);
	r2 = keep;
	fr[7] = S.n;
	assert_int_equal(handeye_solve_frames(&S, M, n, fr, S.n, NULL, &r2), EC_EARG);
	fr[7] = 7;
	uint32_t unused = 0;
	for (uint32_t i = 0; i < S.n; i++) {
		int in = 0;
		for (uint32_t k = 0; k < n; k++)
			in |= M[k].i == i || M[k].j == i;
		if (!in) {
			unused = i;
			break;
		}
	}
	S.pair[unused].E.t.z = NAN;
	assert_int_equal(handeye_solve_frames(&S, M, n, fr, S.n, NULL, &r2), EC_ENUMERIC);
	assert_memory_equal(&r2, &keep, sizeof r2);
	/* fewer than 3 frames for the refinement (duplicates count once) */
	static const uint32_t two[4] = {3, 9, 3, 9};
	assert_int_equal(handeye_solve_frames(&S, M, n, two, 4, NULL, &r2), EC_ENUMERIC);
	assert_memory_equal(&r2, &keep, sizeof r2);
	/* the same bad frame is harmless when not asked for */
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r2), EC_OK);
	/* options out of range */
	struct handeye_options o;
	handeye_options_default(&o);
	o.refine_frames = 2;
	r2 = keep;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r2), EC_EARG);
	handeye_options_default(&o);
	o.lever_arm = -1;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r2), EC_EARG);
	assert_memory_equal(&r2, &keep, sizeof r2);
}

static void test_degenerate_inputs(void **state)
{
	(void)state;
	struct ec_pose X;
	struct synth_cfg c = synth_exact(30, 51);
	synth_session(&c, &S, &X, NULL);
	struct handeye_result keep, r;
	memset(&keep, 0x5a, sizeof keep);
	r = keep;
	uint32_t n;
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);

	/* fewer than 2 motions */
	assert_int_equal(handeye_solve(&S, M, 0, NULL, &r), EC_ENUMERIC);
	assert_int_equal(handeye_solve(&S, M, 1, NULL, &r), EC_ENUMERIC);

	/* motions whose axes are all parallel: frames rotating about one axis */
	struct ec_pose base = S.pair[0].H;
	for (uint32_t k = 0; k < 30; k++) {
		struct ec_pose dH = {ec_quat_from_axis_angle(ec_v3(0.3, -0.2, 0.9), 0.05 * k),
				     {3.0 * k, -1.0 * k, 2.0 * k}};
		S.pair[k].H = ec_pose_compose(base, dH);
		struct ec_pose G = ec_pose_compose(S.pair[0].H, ec_pose_compose(X, S.pair[0].E));
		S.pair[k].E = ec_pose_compose(ec_pose_inverse(X), ec_pose_compose(ec_pose_inverse(S.pair[k].H), G));
	}
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	assert_true(n > 10);
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_ENUMERIC);

	/* pure translations (the pre-selection would drop them; the solver must too) */
	for (uint32_t k = 0; k < 30; k++) {
		struct ec_pose dH = {{1, 0, 0, 0}, {3.0 * k, -1.0 * (k % 5), 2.0 * (k % 7)}};
		S.pair[k].H = ec_pose_compose(base, dH);
		struct ec_pose G = ec_pose_compose(S.pair[0].H, ec_pose_compose(X, S.pair[0].E));
		S.pair[k].E = ec_pose_compose(ec_pose_inverse(X), ec_pose_compose(ec_pose_inverse(S.pair[k].H), G));
	}
	assert_int_equal(ec_motion_build(&S, 0, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	assert_int_equal(n, 0);
	for (uint32_t k = 0; k < 29; k++) {
		M[k].i = (uint16_t)k;
		M[k].j = (uint16_t)(k + 1);
	}
	assert_int_equal(handeye_solve(&S, M, 29, NULL, &r), EC_ENUMERIC);

	/* NaN anywhere */
	synth_session(&c, &S, &X, NULL);
	assert_int_equal(ec_motion_build(&S, THETA_T, M, EC_MAX_MOTIONS, &n, NULL), EC_OK);
	S.pair[M[3].i].H.t.x = NAN;
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_ENUMERIC);
	S.pair[M[3].i].H.t.x = 0;
	S.pair[M[5].j].E.q.w = INFINITY;
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_ENUMERIC);
	synth_session(&c, &S, &X, NULL);

	/* bad arguments */
	struct handeye_options o;
	handeye_options_default(&o);
	o.length_scale = -1;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_EARG);
	handeye_options_default(&o);
	o.trim_k = NAN;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_EARG);
	handeye_options_default(&o);
	o.refine = 2;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_EARG);
	assert_int_equal(handeye_solve(NULL, M, n, NULL, &r), EC_EARG);
	assert_int_equal(handeye_solve(&S, NULL, n, NULL, &r), EC_EARG);
	assert_int_equal(handeye_solve(&S, M, n, NULL, NULL), EC_EARG);
	M[2].j = 30;   /* out of the session */
	assert_int_equal(handeye_solve(&S, M, n, NULL, &r), EC_EARG);
	M[2].j = M[2].i + 1;

	/* cancelled: a flag already set, for both refinements and without one; options
	 * are checked before the flag */
	static atomic_int cancel;
	atomic_store(&cancel, 1);
	handeye_options_default(&o);
	assert_null(o.cancel);
	o.cancel = &cancel;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_ESTATE);
	o.refine_frames = 0;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_ESTATE);
	o.refine = 0;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_ESTATE);
	o.trim_k = -1;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_EARG);
	assert_memory_equal(&r, &keep, sizeof r);   /* untouched by every failure */
	/* a clear flag: the same result as without one */
	atomic_store(&cancel, 0);
	struct handeye_result r0;
	handeye_options_default(&o);
	assert_int_equal(handeye_solve(&S, M, n, &o, &r0), EC_OK);
	o.cancel = &cancel;
	assert_int_equal(handeye_solve(&S, M, n, &o, &r), EC_OK);
	assert_memory_equal(&r, &r0, sizeof r);
}

static void test_accum_degenerate(void **state)
{
	(void)state;
	struct handeye_linear keep, out;
	memset(&keep, 0x5a, sizeof keep);
	out = keep;
	struct handeye_accum acc;
	/* a null space spanned by (u, u) and (u2, u2): the constraint form is definite,
	 * the quadratic has no real root ("negative discriminant") */
	double v7[8] = {0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5};
	double v8[8] = {0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5, -0.5};
	for (int k = 0; k < 8; k++) {
		v7[k] /= sqrt(2.0);
		v8[k] /= sqrt(2.0);
	}
	handeye_accum_init(&acc, 1.0);
	for (int i = 0; i < 8; i++)
		for (int j = 0; j < 8; j++)
			acc.r.m[8 * i + j] = (i == j) - v7[i] * v7[j] - v8[i] * v8[j];
	acc.motions = acc.rotational = 10;
	acc.scatter[0] = acc.scatter[3] = acc.scatter[5] = 3.0;   /* well-spread axes */
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_ENUMERIC);
	/* the same null space but an indefinite form solves */
	double w7[8] = {1, 0, 0, 0, 0, 0, 0, 0}, w8[8] = {0, 0, 0, 0, 1, 0, 0, 0};
	for (int i = 0; i < 8; i++)
		for (int j = 0; j < 8; j++)
			acc.r.m[8 * i + j] = (i == j) - w7[i] * w7[j] - w8[i] * w8[j];
	/* (w7, w8) span (1,0,0,0 | 0,0,0,0) and (0 | 1,0,0,0): the form is alpha beta,
	 * the roots are alpha = 0 (spurious, real part 0) and beta = 0: X = identity */
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_OK);
	assert_double_equal(out.M_X.s, 1, 1e-12);
	assert_double_equal(ec_pose_trans_diff_mm(out.X, ec_pose_identity()), 0, 1e-12);
	/* rank below 6 */
	out = keep;
	for (int i = 0; i < 64; i++)
		acc.r.m[i] = 0;
	for (int i = 0; i < 5; i++)
		acc.r.m[9 * i] = 1;
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_ENUMERIC);
	/* parallel axes by the scatter matrix, and too few rotational motions */
	for (int i = 0; i < 6; i++)
		acc.r.m[9 * i] = 1;
	acc.scatter[0] = 10;
	acc.scatter[1] = acc.scatter[2] = acc.scatter[3] = acc.scatter[4] = acc.scatter[5] = 0;
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_ENUMERIC);
	acc.scatter[3] = acc.scatter[5] = 3;
	acc.rotational = 1;
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_ENUMERIC);
	acc.rotational = 10;
	assert_int_equal(handeye_accum_solve(&acc, -1, &out), EC_EARG);
	assert_int_equal(handeye_accum_solve(NULL, 0.01, &out), EC_EARG);
	assert_int_equal(handeye_accum_solve(&acc, 0.01, NULL), EC_EARG);
	acc.r.m[3] = NAN;
	assert_int_equal(handeye_accum_solve(&acc, 0.01, &out), EC_ENUMERIC);
	assert_memory_equal(&out, &keep, sizeof out);
	/* add refuses non-finite or non-unit motors and leaves acc unchanged */
	handeye_accum_init(&acc, 1.0);
	struct handeye_accum acc0 = acc;
	struct cga_motor good = cga_motor_identity(), nanm = good, fat = good;
	nanm.ei2 = NAN;
	fat.s = 2;
	assert_int_equal(handeye_accum_add(&acc, nanm, good), EC_ENUMERIC);
	assert_int_equal(handeye_accum_add(&acc, good, fat), EC_ENUMERIC);
	assert_int_equal(handeye_accum_add(NULL, good, good), EC_EARG);
	assert_memory_equal(&acc, &acc0, sizeof acc);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_block_annihilates_truth),
		cmocka_unit_test(test_exact_recovery),
		cmocka_unit_test(test_noisy_within_tolerance),
		cmocka_unit_test(test_outliers_with_gate),
		cmocka_unit_test(test_robust_refinement_without_gate),
		cmocka_unit_test(test_jacobian_matches_finite_differences),
		cmocka_unit_test(test_frame_jacobian_matches_finite_differences),
		cmocka_unit_test(test_frame_covariance_whitening),
		cmocka_unit_test(test_frame_refinement_beats_linear),
		cmocka_unit_test(test_frame_refinement_trims_outlier_frames),
		cmocka_unit_test(test_frame_refinement_start_check),
		cmocka_unit_test(test_solve_frames),
		cmocka_unit_test(test_degenerate_inputs),
		cmocka_unit_test(test_accum_degenerate),
	};
	return cmocka_run_group_tests_name("handeye", tests, NULL, NULL);
}
