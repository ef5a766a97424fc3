/*
 * test_vision.c — grid pose from rendered chessboards at known poses (distances 50-400
 * mm, tilts up to 50 degrees, roll all round, noise and blur), the board convention
 * (never a half turn), "no pose" for boards out of view or cut off, the verdicts, the
 * board rule (C + R odd), FileStorage intrinsics files and the reprojection check.
 * The full accuracy distribution over a larger sweep is in tests/bench_vision.sh.
 */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/jpeg.h"
#include "endocal/image_source.h"
#include "endocal/vision.h"
#include "vision_fixture.h"

#define POSE_TOL_MM 0.3
#define POSE_TOL_DEG 0.5
#define W 640
#define H 480

static uint8_t img[W * H];

struct rig {
	struct vision_board b;
	struct vision_intrinsics K;
	struct image_synth *r;
	struct vision_ctx *ctx;
};

static void rig_make(struct rig *g, double dist_mm, double noise, double blur, uint64_t seed)
{
	g->K = fixture_K(W, H);
	g->b.cols = 9;
	g->b.rows = 6;
	g->b.square_mm = fixture_square_mm(&g->K, 9, 6, dist_mm, 0.6);
	/* supersample 4 (21 samples per edge pixel) keeps the test fast under ASan; the
	 * benchmark sweep renders with the default 8 (89 samples) */
	struct image_synth_config sc = {.K = g->K, .board = g->b, .background = 90, .noise_sigma = noise,
					.blur_sigma_px = blur, .seed = seed, .supersample = 4};
	char why[200];
	assert_int_equal(image_synth_create(&sc, &g->r, why, sizeof why), EC_OK);
	struct vision_config vc = {.board = g->b, .K = g->K};
	assert_int_equal(vision_ctx_create(&vc, &g->ctx, why, sizeof why), EC_OK);
}

static void rig_free(struct rig *g)
{
	image_synth_destroy(g->r);
	vision_ctx_destroy(g->ctx);
}

static struct vision_result res;

static enum vision_verdict run(struct rig *g, struct ec_pose E, uint64_t frame)
{
	assert_int_equal(image_synth_render(g->r, E, frame, img, W), EC_OK);
	assert_int_equal(vision_pose(g->ctx, img, W, H, W, &res), EC_OK);
	return res.verdict;
}

/* distances x tilts x rolls with noise and blur: every pose within tolerance */
static void test_pose_sweep(void **state)
{
	(void)state;
	const double dists[] = {50, 120, 250, 400};
	const double tilts[] = {0, 25, 50};
	int n = 0;
	double worst_mm = 0, worst_deg = 0;
	for (unsigned id = 0; id < sizeof dists / sizeof dists[0]; id++) {
		struct rig g;
		rig_make(&g, dists[id], 2.0, 1.0, 7 + id);
		for (unsigned it = 0; it < sizeof tilts / sizeof tilts[0]; it++)
			for (int roll = 0; roll < 360; roll += 120) {
				/* rolls 120 degrees apart, shifted per distance and tilt: all round over the sweep */
				double az = 37.0 * (n % 10);
				struct ec_pose E =
					fixture_pose(&g.b, dists[id], tilts[it], az, roll + 13 * it + 29 * id, 0, 0);
				enum vision_verdict v = run(&g, E, (uint64_t)n);
				if (v != VISION_POSE)
					fail_msg("no pose at %g mm, tilt %g, roll %d: verdict %d rms %g", dists[id], tilts[it],
						 roll, v, res.rms_px);
				double e_mm = ec_pose_trans_diff_mm(res.T_camera_from_grid, E);
				double e_deg = ec_pose_rot_diff_deg(res.T_camera_from_grid, E);
				if (e_mm > worst_mm)
					worst_mm = e_mm;
				if (e_deg > worst_deg)
					worst_deg = e_deg;
				if (e_mm > POSE_TOL_MM || e_deg > POSE_TOL_DEG)
					fail_msg("pose error %.3f mm %.3f deg at %g mm, tilt %g, roll %d", e_mm, e_deg,
						 dists[id], tilts[it], roll);
				/* the first corner is corner (0,0): the grid origin projects there */
				struct ec_vec3 o = {0, 0, 0};
				double uv[1][2];
				assert_int_equal(vision_project(&g.K, E, 1, &o, uv), EC_OK);
				assert_true(hypot(uv[0][0] - res.corner_px[0][0], uv[0][1] - res.corner_px[0][1]) < 1.0);
				n++;
			}
		rig_free(&g);
	}
	print_message("pose sweep: %d poses, worst %.3f mm, %.3f deg\n", n, worst_mm, worst_deg);
}

/* The half turn: a board rolled in steps of 45 degrees, including exactly 180, always
 * comes back with its own orientation (a half-turn error would be ~180 degrees). */
static void test_never_half_turn(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 150, 1.0, 0.5, 3);
	for (int roll = 0; roll < 360; roll += 45) {
		struct ec_pose E = fixture_pose(&g.b, 150, 20, 60, roll, 0, 0);
		assert_int_equal(run(&g, E, (uint64_t)roll), VISION_POSE);
		assert_true(ec_pose_rot_diff_deg(res.T_camera_from_grid, E) < POSE_TOL_DEG);
	}
	rig_free(&g);
}

/* Steep views where the detector leaves board-edge corners ~4 px off (found by the
 * benchmark sweep): without re-refining them from the first pose these gave 0.74 mm /
 * 0.63 deg at RMS 0.73 px. */
static void test_steep_view_bad_corner_recovered(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 400, 2.0, 1.0, 107);
	struct ec_pose E = fixture_pose(&g.b, 400, 40, 23042, 328, 0, 0);
	assert_int_equal(run(&g, E, 562), VISION_POSE);
	assert_true(res.rms_px < 0.1);
	assert_true(ec_pose_trans_diff_mm(res.T_camera_from_grid, E) < POSE_TOL_MM);
	assert_true(ec_pose_rot_diff_deg(res.T_camera_from_grid, E) < POSE_TOL_DEG);
	rig_free(&g);
}

static void test_out_of_view_and_cut_off(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 200, 1.0, 0.5, 4);
	double bw = (g.b.cols + 1) * g.b.square_mm;
	/* aimed far beside the board: nothing of it in the image */
	assert_int_equal(run(&g, fixture_pose(&g.b, 200, 0, 0, 0, 4 * bw, 0), 1), VISION_NOT_FOUND);
	/* board behind the camera */
	struct ec_pose E = fixture_pose(&g.b, 200, 0, 0, 0, 0, 0);
	E.t.z = -E.t.z;
	assert_int_equal(run(&g, E, 2), VISION_NOT_FOUND);
	/* cut off by the image border at several offsets: never a pose */
	for (int k = 0; k < 4; k += 3) {
		/* the board is ~200 px wide in a 640 x 480 image: these offsets put its centre
		 * from 1.5 to 1.95 board widths (x) and 1.1 to 1.46 (y) off the image centre */
		double offx = (1.5 + 0.15 * k) * bw, offy = (1.1 + 0.12 * k) * bw;
		assert_int_equal(run(&g, fixture_pose(&g.b, 200, 0, 0, 0, offx, 0), 3 + k), VISION_NOT_FOUND);
		assert_int_equal(run(&g, fixture_pose(&g.b, 200, 0, 0, 0, -offx, 0), 7 + k), VISION_NOT_FOUND);
		assert_int_equal(run(&g, fixture_pose(&g.b, 200, 0, 0, 0, 0, offy), 13 + k), VISION_NOT_FOUND);
		assert_int_equal(run(&g, fixture_pose(&g.b, 200, 10, 0, 33, 0, -offy), 17 + k), VISION_NOT_FOUND);
	}
	/* too close: the board overfills the image */
	assert_int_equal(run(&g, fixture_pose(&g.b, 40, 0, 0, 0, 0, 0), 20), VISION_NOT_FOUND);
	assert_int_equal(res.n_corners, 0);
	rig_free(&g);
}

/* The wrong lens model (no distortion) on a distorted image: RMS above the threshold. */
static void test_rms_too_high(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 150, 0.5, 0.5, 5);
	struct vision_config vc = {.board = g.b, .K = g.K, .max_rms_px = 0.3};
	vc.K.n_dist = 0;
	memset(vc.K.dist, 0, sizeof vc.K.dist);
	struct vision_ctx *bad;
	assert_int_equal(vision_ctx_create(&vc, &bad, NULL, 0), EC_OK);
	/* closer than the board was sized for: it fills the image, out to where the
	 * distortion is strong enough that no pose can absorb it */
	struct ec_pose E = fixture_pose(&g.b, 95, 20, 0, 10, 0, 0);
	assert_int_equal(image_synth_render(g.r, E, 0, img, W), EC_OK);
	assert_int_equal(vision_pose(bad, img, W, H, W, &res), EC_OK);
	print_message("wrong lens model: rms %.3f px\n", res.rms_px);
	assert_int_equal(res.verdict, VISION_RMS_TOO_HIGH);
	assert_true(res.rms_px > 0.3);
	assert_int_equal(res.n_corners, 54);
	vision_ctx_destroy(bad);
	rig_free(&g);
}

/* Square centres painted mid-grey: the corners are still found, the colours cannot
 * tell the orientation: VISION_AMBIGUOUS, not a guess. */
static void test_ambiguous_colours(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 150, 0.0, 0.0, 6);
	struct ec_pose E = fixture_pose(&g.b, 150, 0, 0, 0, 0, 0);
	assert_int_equal(image_synth_render(g.r, E, 0, img, W), EC_OK);
	for (uint32_t j = 0; j + 1 < g.b.rows; j++)
		for (uint32_t i = 0; i + 1 < g.b.cols; i++) {
			struct ec_vec3 p = ec_v3((i + 0.5) * g.b.square_mm, (j + 0.5) * g.b.square_mm, 0);
			double uv[1][2];
			assert_int_equal(vision_project(&g.K, E, 1, &p, uv), EC_OK);
			for (int dv = -2; dv <= 2; dv++)
				for (int du = -2; du <= 2; du++)
					img[((int)lround(uv[0][1]) + dv) * W + (int)lround(uv[0][0]) + du] = 125;
		}
	assert_int_equal(vision_pose(g.ctx, img, W, H, W, &res), EC_OK);
	assert_int_equal(res.verdict, VISION_AMBIGUOUS);
	float corners[VISION_MAX_CORNERS][2];
	corners[0][0] = -7;
	assert_int_equal(vision_corners(g.ctx, img, W, H, W, corners), EC_ENOTFOUND);
	assert_true(corners[0][0] == -7);   /* untouched */
	rig_free(&g);
}

static void test_board_rules_and_args(void **state)
{
	(void)state;
	char why[200] = "";
	struct vision_board b = {8, 6, 5.0};
	assert_int_equal(vision_board_check(&b, why, sizeof why), EC_EARG);
	assert_non_null(strstr(why, "odd"));
	b.cols = 9;
	assert_int_equal(vision_board_check(&b, why, sizeof why), EC_OK);
	b.square_mm = 0;
	assert_int_equal(vision_board_check(&b, why, sizeof why), EC_EARG);
	b.square_mm = 1.25;
	b.rows = 1;
	assert_int_equal(vision_board_check(&b, why, sizeof why), EC_EARG);
	b.cols = 33;
	b.rows = 32;
	assert_int_equal(vision_board_check(&b, why, sizeof why), EC_EARG);   /* > VISION_MAX_CORNERS */
	assert_int_equal(vision_board_check(NULL, why, sizeof why), EC_EARG);

	struct vision_board p = {0, 0, 3};
	assert_int_equal(vision_board_parse("9x6", &p), EC_OK);
	assert_int_equal(p.cols, 9);
	assert_int_equal(p.rows, 6);
	assert_double_equal(p.square_mm, 3, 0);
	assert_int_equal(vision_board_parse("9x", &p), EC_EPARSE);
	assert_int_equal(vision_board_parse("x6", &p), EC_EPARSE);
	assert_int_equal(vision_board_parse("9x6y", &p), EC_EPARSE);
	assert_int_equal(vision_board_parse("-9x6", &p), EC_EPARSE);
	assert_int_equal(vision_board_parse(NULL, &p), EC_EARG);
	assert_int_equal(p.cols, 9);

	struct vision_config vc = {.board = {8, 6, 5.0}, .K = fixture_K(W, H)};
	struct vision_ctx *ctx = (struct vision_ctx *)0x1;
	assert_int_equal(vision_ctx_create(&vc, &ctx, why, sizeof why), EC_EARG);
	assert_true(ctx == (struct vision_ctx *)0x1);
	vc.board.cols = 9;
	vc.K.fx = -1;
	assert_int_equal(vision_ctx_create(&vc, &ctx, why, sizeof why), EC_OK);   /* K checked per image */
	assert_int_equal(vision_pose(ctx, img, W, H, W, &res), EC_EARG);
	vision_ctx_destroy(ctx);
	vc.K = fixture_K(W, H);
	assert_int_equal(vision_ctx_create(&vc, &ctx, why, sizeof why), EC_OK);
	res.rms_px = -5;
	assert_int_equal(vision_pose(ctx, img, W + 1, H, W + 1, &res), EC_EARG);   /* size differs from K */
	assert_int_equal(vision_pose(ctx, img, W, H, W - 1, &res), EC_EARG);
	assert_int_equal(vision_pose(ctx, NULL, W, H, W, &res), EC_EARG);
	assert_double_equal(res.rms_px, -5, 0);   /* untouched */
	vision_ctx_destroy(ctx);
	vision_ctx_destroy(NULL);

	struct vision_intrinsics K = fixture_K(W, H);
	K.n_dist = 3;
	assert_int_equal(vision_intrinsics_check(&K, why, sizeof why), EC_EARG);
	K = fixture_K(W, H);
	K.cx = 2000;
	assert_int_equal(vision_intrinsics_check(&K, why, sizeof why), EC_EARG);
	K = fixture_K(W, H);
	K.n_dist = 4;   /* k3 unused but the fixture's is 0: fine */
	assert_int_equal(vision_intrinsics_check(&K, why, sizeof why), EC_OK);
	K.dist[4] = 0.1;
	assert_int_equal(vision_intrinsics_check(&K, why, sizeof why), EC_EARG);
}

static const char *tmpfile_path(const char *name)
{
	static char p[256];
	snprintf(p, sizeof p, "/tmp/endocal-test-vision-%d-%s", (int)getpid(), name);
	return p;
}

static void write_text(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
}

static void test_intrinsics_files(void **state)
{
	(void)state;
	char why[300] = "";
	struct vision_intrinsics K = fixture_K(W, H), back;
	const char *p = tmpfile_path("k.yml");
	assert_int_equal(vision_intrinsics_write(p, &K, 0.12, why, sizeof why), EC_OK);
	memset(&back, 0, sizeof back);
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_OK);
	assert_int_equal(back.width, W);
	assert_int_equal(back.height, H);
	assert_double_equal(back.fx, K.fx, 1e-9);
	assert_double_equal(back.cy, K.cy, 1e-9);
	assert_int_equal(back.n_dist, 5);
	for (int k = 0; k < 5; k++)
		assert_double_equal(back.dist[k], K.dist[k], 1e-12);
	unlink(p);

	/* a file as OpenCV's calibration sample writes it (extra keys, 5 coefficients as 5x1) */
	write_text(p, "%YAML:1.0\n---\ncalibration_time: \"x\"\nimage_width: 640\nimage_height: 480\n"
		      "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
		      "   data: [ 600., 0., 320., 0., 601., 240., 0., 0., 1. ]\n"
		      "distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n"
		      "   data: [ -0.2, 0.05, 0., 0., 0.01 ]\navg_reprojection_error: 0.2\n");
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_OK);
	assert_double_equal(back.fy, 601, 0);
	assert_double_equal(back.dist[4], 0.01, 0);

	/* missing key: named */
	write_text(p, "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
		      "   data: [ 600., 0., 320., 0., 601., 240., 0., 0., 1. ]\n");
	back.fx = 12345;
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_EPARSE);
	assert_non_null(strstr(why, "distortion_coefficients"));
	assert_non_null(strstr(why, p));
	assert_double_equal(back.fx, 12345, 0);   /* untouched */

	/* wrong shape */
	write_text(p, "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n"
		      "   data: [ 600., 0., 0., 1. ]\ndistortion_coefficients: [0, 0, 0, 0]\n");
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_EPARSE);
	assert_non_null(strstr(why, "camera_matrix"));

	/* not FileStorage at all */
	write_text(p, "this is : [ not yaml\n");
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_EPARSE);

	/* a negative focal length: parsed, refused */
	write_text(p, "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
		      "   data: [ -600., 0., 320., 0., 601., 240., 0., 0., 1. ]\n"
		      "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 4\n   dt: d\n"
		      "   data: [ 0., 0., 0., 0. ]\n");
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_EARG);
	unlink(p);
	assert_int_equal(vision_intrinsics_read(p, &back, why, sizeof why), EC_ENOTFOUND);
	assert_int_equal(vision_intrinsics_write("/nonexistent-dir/k.yml", &K, -1, why, sizeof why), EC_ESYS);
	K.fx = 0;
	assert_int_equal(vision_intrinsics_write(p, &K, -1, why, sizeof why), EC_EARG);
}

/* eq. 33-35 on exact data: 0 px; a translated prediction moves only the plain mean;
 * a rotated one moves both. */
static void test_reproj_check(void **state)
{
	(void)state;
	struct vision_intrinsics K = fixture_K(W, H);
	struct vision_board b = {9, 6, 4.0};
	struct ec_pose E = fixture_pose(&b, 120, 20, 30, 40, 0, 0);
	struct ec_pose X = {ec_quat_from_axis_angle(ec_v3(1, 2, 3), 0.7), {30, -20, 150}};
	struct ec_pose G = {ec_quat_from_axis_angle(ec_v3(-1, 0, 1), 2.0), {100, 200, 1200}};
	/* H from the chain G = H X E */
	struct ec_pose Hm = ec_pose_compose(G, ec_pose_inverse(ec_pose_compose(X, E)));
	double m = -1, mc = -1;
	assert_int_equal(vision_reproj_check(&K, &b, X, G, Hm, E, &m, &mc), EC_OK);
	assert_double_equal(m, 0, 1e-6);
	assert_double_equal(mc, 0, 1e-6);
	/* observed E shifted sideways by 1 mm in the camera frame: ~ f/z px plain, ~0 centred */
	struct ec_pose Es = E;
	Es.t.x += 1.0;
	assert_int_equal(vision_reproj_check(&K, &b, X, G, Hm, Es, &m, &mc), EC_OK);
	assert_true(m > 0.5 * K.fx / E.t.z && m < 1.5 * K.fx / E.t.z);
	assert_true(mc < 0.1 * m);
	/* rotated about the optical axis by 1 degree: both grow */
	struct ec_pose Er = {ec_quat_mul(ec_quat_from_axis_angle(ec_v3(0, 0, 1), M_PI / 180), E.q), E.t};
	assert_int_equal(vision_reproj_check(&K, &b, X, G, Hm, Er, &m, &mc), EC_OK);
	assert_true(mc > 0.3);
	assert_int_equal(vision_reproj_check(&K, &b, X, G, Hm, Er, NULL, NULL), EC_OK);
	struct ec_pose Eb = E;
	Eb.t.z = -Eb.t.z;
	m = 42;
	assert_int_equal(vision_reproj_check(&K, &b, X, G, Hm, Eb, &m, &mc), EC_ENUMERIC);
	assert_double_equal(m, 42, 0);
	struct vision_board bad = {8, 6, 4.0};
	assert_int_equal(vision_reproj_check(&K, &bad, X, G, Hm, E, &m, &mc), EC_EARG);
	assert_int_equal(vision_reproj_check(NULL, &b, X, G, Hm, E, &m, &mc), EC_EARG);
}

static void test_image_files(void **state)
{
	(void)state;
	struct rig g;
	rig_make(&g, 150, 1.0, 0.5, 8);
	struct ec_pose E = fixture_pose(&g.b, 150, 10, 0, 0, 0, 0);
	assert_int_equal(image_synth_render(g.r, E, 0, img, W), EC_OK);
	static uint8_t back[W * H];
	uint32_t w = 0, h = 0;
	const char *p = tmpfile_path("x.png");
	assert_int_equal(imgfile_write(p, img, W, H, W), EC_OK);
	assert_int_equal(imgfile_read(p, NULL, 0, &w, &h), EC_ECAPACITY);
	assert_int_equal(w, W);
	assert_int_equal(h, H);
	assert_int_equal(imgfile_read(p, back, sizeof back, &w, &h), EC_OK);
	assert_memory_equal(back, img, sizeof img);   /* PNG is lossless */
	unlink(p);
	/* JPEG: lossy, but the pose survives */
	p = tmpfile_path("x.jpg");
	assert_int_equal(imgfile_write(p, img, W, H, W), EC_OK);
	assert_int_equal(imgfile_read(p, back, sizeof back, &w, &h), EC_OK);
	assert_int_equal(vision_pose(g.ctx, back, W, H, W, &res), EC_OK);
	assert_int_equal(res.verdict, VISION_POSE);
	assert_true(ec_pose_trans_diff_mm(res.T_camera_from_grid, E) < POSE_TOL_MM);
	/* and from memory, as an MJPEG buffer arrives */
	FILE *f = fopen(p, "rb");
	assert_non_null(f);
	static uint8_t jpg[W * H];
	size_t n = fread(jpg, 1, sizeof jpg, f);
	fclose(f);
	static uint8_t dec[W * H];
	struct jpeg_codec *jc;
	assert_int_equal(jpeg_codec_create(&jc), EC_OK);
	assert_int_equal(jpeg_decode_grey(jc, jpg, n, dec, W, H, W), EC_OK);
	assert_memory_equal(dec, back, sizeof dec);
	assert_int_equal(jpeg_decode_grey(jc, jpg, n, dec, W / 2, H, W), EC_EARG);
	assert_int_equal(jpeg_decode_grey(jc, jpg, n / 4, dec, W, H, W), EC_EPARSE);
	jpeg_codec_destroy(jc);
	unlink(p);
	assert_int_equal(imgfile_read(p, back, sizeof back, &w, &h), EC_ENOTFOUND);
	write_text(p, "not an image");
	assert_int_equal(imgfile_read(p, back, sizeof back, &w, &h), EC_EPARSE);
	unlink(p);
	assert_int_equal(imgfile_write(tmpfile_path("x.bmpx"), img, W, H, W), EC_EARG);
	rig_free(&g);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_board_rules_and_args),
		cmocka_unit_test(test_pose_sweep),
		cmocka_unit_test(test_never_half_turn),
		cmocka_unit_test(test_steep_view_bad_corner_recovered),
		cmocka_unit_test(test_out_of_view_and_cut_off),
		cmocka_unit_test(test_rms_too_high),
		cmocka_unit_test(test_ambiguous_colours),
		cmocka_unit_test(test_intrinsics_files),
		cmocka_unit_test(test_reproj_check),
		cmocka_unit_test(test_image_files),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
