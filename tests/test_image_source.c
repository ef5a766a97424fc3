/*
 * test_image_source.c — the interface over the synthetic and replay sources: poll on the
 * fd, non-blocking take (EC_EAGAIN), held-frame limit, release checks, stamps and
 * sequence numbers, end of session, the rendered pose as ground truth, replay lists with
 * their errors (file and line named).
 */
#include "ec_test.h"

#include <poll.h>
#include <time.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/image_source.h"
#include "endocal/synth.h"
#include "vision_fixture.h"

#define W 320
#define H 240

static struct image_synth_source_config synth_cfg(double fps, enum image_pacing pacing)
{
	struct image_synth_source_config c = {0};
	c.render.K = fixture_K(W, H);
	c.render.board = (struct vision_board){7, 4, fixture_square_mm(&c.render.K, 7, 4, 100, 0.75)};
	c.render.background = 90;
	c.render.noise_sigma = 1;
	c.render.blur_sigma_px = 0.8;
	c.render.seed = 5;
	c.fps = fps;
	c.pacing = pacing;
	c.T_camera_from_grid_fixed = fixture_pose(&c.render.board, 100, 10, 0, 0, 0, 0);
	return c;
}

struct orbit {
	struct vision_board b;
	int calls;
};

static int orbit_pose(void *user, int64_t t_ns, struct ec_pose *E)
{
	struct orbit *o = user;
	o->calls++;
	*E = fixture_pose(&o->b, 100, 20, 0, (double)t_ns * 1e-9 * 90.0, 0, 0);   /* rolls 90 deg/s */
	return t_ns > 2000000000 ? 1 : 0;                                       /* ends after 2 s */
}

static void test_synth_free_pacing(void **state)
{
	(void)state;
	struct image_synth_source_config c = synth_cfg(30, IMAGE_PACE_FREE);
	struct orbit o = {c.render.board, 0};
	c.pose_at = orbit_pose;
	c.user = &o;
	c.t0_mono_ns = 1000000000;   /* 1 s */
	struct image_source *src = NULL;
	char err[IMAGE_ERR_LEN];
	assert_int_equal(image_source_open_synth(&c, &src, err), EC_OK);
	uint32_t w, h;
	image_source_size(src, &w, &h);
	assert_int_equal(w, W);
	assert_int_equal(h, H);
	struct vision_config vc = {.board = c.render.board, .K = c.render.K};
	struct vision_ctx *ctx;
	assert_int_equal(vision_ctx_create(&vc, &ctx, NULL, 0), EC_OK);
	static struct vision_result res;
	uint32_t got = 0;
	for (int spins = 0; spins < 2000 && image_source_state(src) == IMAGE_SOURCE_STREAMING; spins++) {
		struct pollfd p = {image_source_fd(src), POLLIN, 0};
		if (p.fd >= 0)
			assert_true(poll(&p, 1, 2000) >= 0);
		struct image_frame f;
		int rc;
		while ((rc = image_source_take(src, &f)) == EC_OK) {
			assert_int_equal(f.sequence, got);
			assert_true(f.t_mono_ns == 1000000000 + (int64_t)llround(got * 1e9 / 30));
			assert_int_equal(f.has_truth, 1);
			assert_int_equal(f.width, W);
			assert_int_equal(f.stride, W);
			if (got % 10 == 0) {
				assert_int_equal(vision_pose(ctx, f.grey, f.width, f.height, f.stride, &res), EC_OK);
				assert_int_equal(res.verdict, VISION_POSE);
				assert_true(ec_pose_rot_diff_deg(res.T_camera_from_grid, f.T_camera_from_grid_true) < 0.5);
			}
			assert_int_equal(image_source_release(src, &f), EC_OK);
			assert_int_equal(image_source_release(src, &f), EC_EARG);   /* not held any more */
			got++;
		}
		assert_true(rc == EC_EAGAIN || rc == EC_ESTATE);
	}
	/* frames at t = 1.0 .. 2.0 s: 31 of them, then the pose function ends the session */
	assert_int_equal(got, 31);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_ENDED);
	assert_int_equal(image_source_fd(src), -1);
	struct image_frame f;
	assert_int_equal(image_source_take(src, &f), EC_ESTATE);
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_int_equal(st.frames, 31);
	assert_int_equal(st.dropped, 0);
	assert_int_equal(st.held, 0);
	assert_true(image_source_deadline_ns(src) == INT64_MAX);
	assert_int_equal(image_source_service(src, 0, 0), EC_OK);
	vision_ctx_destroy(ctx);
	image_source_close(src);
}

static void test_synth_held_limit_and_args(void **state)
{
	(void)state;
	struct image_synth_source_config c = synth_cfg(100, IMAGE_PACE_FREE);
	c.max_frames = 6;
	struct image_source *src = NULL;
	char err[IMAGE_ERR_LEN] = "";
	assert_int_equal(image_source_open_synth(&c, &src, err), EC_OK);
	struct image_frame f[IMAGE_MAX_HELD + 1];
	for (int k = 0; k < IMAGE_MAX_HELD; k++) {
		int rc;
		while ((rc = image_source_take(src, &f[k])) == EC_EAGAIN)
			usleep(1000);
		assert_int_equal(rc, EC_OK);
	}
	f[IMAGE_MAX_HELD].sequence = 777;
	usleep(20000);
	assert_int_equal(image_source_take(src, &f[IMAGE_MAX_HELD]), EC_ESTATE);
	assert_int_equal(f[IMAGE_MAX_HELD].sequence, 777);   /* untouched */
	assert_non_null(strstr(image_source_last_error(src), "held"));
	struct image_frame forged = f[0];
	forged.slot = 99;
	assert_int_equal(image_source_release(src, &forged), EC_EARG);
	forged = f[0];
	forged.grey = NULL;
	assert_int_equal(image_source_release(src, &forged), EC_EARG);
	for (int k = 0; k < IMAGE_MAX_HELD; k++)
		assert_int_equal(image_source_release(src, &f[k]), EC_OK);
	int n = IMAGE_MAX_HELD, rc;
	struct image_frame g;
	while ((rc = image_source_take(src, &g)) != EC_ESTATE) {
		if (rc == EC_OK) {
			n++;
			image_source_release(src, &g);
		} else {
			usleep(1000);
		}
	}
	assert_int_equal(n, 6);   /* max_frames */
	image_source_close(src);
	image_source_close(NULL);

	assert_int_equal(image_source_take(NULL, &g), EC_EARG);
	assert_int_equal(image_source_release(NULL, &g), EC_EARG);
	assert_int_equal(image_source_fd(NULL), -1);
	c.fps = 0;
	src = (struct image_source *)0x1;
	assert_int_equal(image_source_open_synth(&c, &src, err), EC_EARG);
	assert_true(src == (struct image_source *)0x1);
	c = synth_cfg(30, IMAGE_PACE_FREE);
	c.render.board.cols = 8;
	assert_int_equal(image_source_open_synth(&c, &src, err), EC_EARG);
	assert_non_null(strstr(err, "odd"));
	c = synth_cfg(30, IMAGE_PACE_FREE);
	c.render.K.width = 0;
	c.render.K.height = 0;
	assert_int_equal(image_source_open_synth(&c, &src, err), EC_EARG);
}

/* REALTIME at 20 fps with nobody taking for 1 s: the ring fills, later frames are
 * dropped and counted, and the sequence numbers show the gap. (A frame renders in a
 * few ms, so 1 s leaves room for many more than IMAGE_RING frames even under ASan.) */
static void test_synth_realtime_drops(void **state)
{
	(void)state;
	struct image_synth_source_config c = synth_cfg(20, IMAGE_PACE_REALTIME);
	struct image_source *src;
	assert_int_equal(image_source_open_synth(&c, &src, NULL), EC_OK);
	struct pollfd p = {image_source_fd(src), POLLIN, 0};
	assert_int_equal(poll(&p, 1, 2000), 1);
	usleep(1000000);
	struct image_frame f;
	uint32_t n = 0, last = 0;
	int64_t prev_t = 0;
	while (image_source_take(src, &f) == EC_OK) {
		assert_true(f.t_mono_ns > prev_t);
		prev_t = f.t_mono_ns;
		last = f.sequence;
		image_source_release(src, &f);
		n++;
	}
	assert_true(n >= 1 && n <= IMAGE_RING);
	/* the next frame delivered comes after the dropped ones */
	assert_int_equal(poll(&p, 1, 2000), 1);
	while (image_source_take(src, &f) == EC_EAGAIN)
		assert_int_equal(poll(&p, 1, 2000), 1);
	assert_true(f.sequence > last + 1);
	image_source_release(src, &f);
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_true(st.dropped >= 1);
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	assert_true(f.t_mono_ns <= (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec);
	image_source_close(src);
}

/* REALTIME with rendering slower than the frame rate (a pose function that takes 30 ms
 * at 200 fps): like a camera, the source skips to the current frame slot rather than
 * delivering stale frames, so a frame is never stamped a full period before the instant
 * its predecessor finished rendering; the skipped frames show as sequence gaps and are
 * counted as dropped. (Without the skip the stamps fall 25 ms further behind real time
 * with every frame.) */
#define SLOW_RENDER_US 30000
#define SLOW_FPS 200
struct slow {
	int n;
	int64_t t_ns[64], done_ns[64];   /* per call: the instant asked for, when it returned */
	struct ec_pose E;
};

static int slow_pose(void *user, int64_t t_ns, struct ec_pose *E)
{
	struct slow *s = user;
	usleep(SLOW_RENDER_US);
	*E = s->E;
	if (s->n < 64) {
		struct timespec ts;
		clock_gettime(CLOCK_MONOTONIC, &ts);
		s->t_ns[s->n] = t_ns;
		s->done_ns[s->n] = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
		__atomic_store_n(&s->n, s->n + 1, __ATOMIC_RELEASE);
	}
	return 0;
}

static int64_t slow_done_ns(struct slow *s, int64_t t_ns)
{
	int n = __atomic_load_n(&s->n, __ATOMIC_ACQUIRE);
	for (int i = 0; i < n; i++)
		if (s->t_ns[i] == t_ns)
			return s->done_ns[i];
	fail_msg("no pose call for the stamp %lld", (long long)t_ns);
	return 0;
}

static void test_synth_realtime_skips_late_frames(void **state)
{
	(void)state;
	struct image_synth_source_config c = synth_cfg(SLOW_FPS, IMAGE_PACE_REALTIME);
	static struct slow s;
	memset(&s, 0, sizeof s);
	s.E = c.T_camera_from_grid_fixed;
	c.pose_at = slow_pose;
	c.user = &s;
	const int64_t period_ns = 1000000000 / SLOW_FPS;
	struct image_source *src;
	assert_int_equal(image_source_open_synth(&c, &src, NULL), EC_OK);
	struct image_frame f[6];
	int n = 0;
	while (n < 6) {
		struct pollfd p = {image_source_fd(src), POLLIN, 0};
		assert_int_equal(poll(&p, 1, 2000), 1);
		int rc;
		while (n < 6 && (rc = image_source_take(src, &f[n])) == EC_OK) {
			image_source_release(src, &f[n]);
			n++;
		}
	}
	uint64_t gaps = f[0].sequence;
	for (int i = 1; i < 6; i++) {
		assert_true(f[i].sequence > f[i - 1].sequence + 1);
		gaps += f[i].sequence - f[i - 1].sequence - 1;
		assert_true(f[i].t_mono_ns > slow_done_ns(&s, f[i - 1].t_mono_ns) - period_ns);
	}
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_true(st.dropped >= gaps);
	image_source_close(src);
}

/* The same session as synth.h's: every frame's truth is the trajectory at its stamp. */
static void test_synth_renders_session(void **state)
{
	(void)state;
	struct synth_trajectory tr;
	assert_int_equal(synth_trajectory_init(&tr, 9, 1.0), EC_OK);
	struct image_synth_source_config c = synth_cfg(10, IMAGE_PACE_FREE);
	c.render.K.fx = c.render.K.fy = 0.5 * W;   /* wide angle: the session comes close */
	c.render.K.n_dist = 0;
	memset(c.render.K.dist, 0, sizeof c.render.K.dist);
	c.render.board = (struct vision_board){9, 6, 5.0};
	struct image_session_clock clk = {&tr, 7000000000, 1.0};
	c.pose_at = image_pose_from_session;
	c.user = &clk;
	c.t0_mono_ns = 7000000000;
	struct image_source *src;
	assert_int_equal(image_source_open_synth(&c, &src, NULL), EC_OK);
	int n = 0, rc;
	struct image_frame f;
	while ((rc = image_source_take(src, &f)) != EC_ESTATE) {
		if (rc == EC_EAGAIN) {
			usleep(1000);
			continue;
		}
		struct ec_pose E;
		synth_trajectory_eval(&tr, (f.t_mono_ns - 7000000000) * 1e-9, &E, NULL);
		assert_true(ec_pose_rot_diff_deg(E, f.T_camera_from_grid_true) < 1e-9);
		assert_true(ec_pose_trans_diff_mm(E, f.T_camera_from_grid_true) < 1e-9);
		image_source_release(src, &f);
		n++;
	}
	assert_int_equal(n, 11);   /* t = 0.0 .. 1.0 s at 10 Hz */
	image_source_close(src);
	assert_int_equal(image_pose_from_session(NULL, 0, &f.T_camera_from_grid_true), 1);
}

/* The renderer's area anti-aliasing: along a row crossing one vertical square edge of a
 * frontal board, the pixel sum fixes the edge position; it must be where the geometry
 * puts it (to 0.01 px: 89 lattice samples and 8-bit rounding). Same (seed, frame): the
 * same bytes; another frame: other noise. */
#define EDGE_TOL_PX 0.01
static void test_renderer_exact_edges_and_determinism(void **state)
{
	(void)state;
	struct image_synth_config c = {0};
	c.K = (struct vision_intrinsics){.width = 200, .height = 100, .fx = 500, .fy = 500, .cx = 99.5, .cy = 49.5};
	c.board = (struct vision_board){3, 2, 10.0};
	c.background = 90;
	struct image_synth *r;
	assert_int_equal(image_synth_create(&c, &r, NULL, 0), EC_OK);
	static uint8_t a[200 * 100], b[200 * 100];
	for (int k = 0; k < 5; k++) {
		double tx = 0.0123 + 0.0191 * k;   /* moves the edge by 0.0955 px per step */
		struct ec_pose E = {{1, 0, 0, 0}, {tx, 0, 100}};
		assert_int_equal(image_synth_render(r, E, 0, a, 200), EC_OK);
		double ue = 500 * tx / 100 + 99.5;   /* x = 0: white square (-1,0) left, black (0,0) right */
		const int v = 74, u0 = 60, u1 = 140;
		double sum = 0;
		for (int u = u0; u <= u1; u++)
			sum += a[v * 200 + u];
		double est = (sum + 220.0 * (u0 - 0.5) - 30.0 * (u1 + 0.5)) / (220.0 - 30.0);
		print_message("edge at %.4f px, rendered %.4f\n", ue, est);
		assert_double_equal(est, ue, EDGE_TOL_PX);
		assert_int_equal(a[v * 200 + u0], 220);
		assert_int_equal(a[v * 200 + u1], 30);
	}
	image_synth_destroy(r);
	c.noise_sigma = 3;
	c.seed = 42;
	assert_int_equal(image_synth_create(&c, &r, NULL, 0), EC_OK);
	struct ec_pose E = {{1, 0, 0, 0}, {0, 0, 100}};
	assert_int_equal(image_synth_render(r, E, 7, a, 200), EC_OK);
	assert_int_equal(image_synth_render(r, E, 7, b, 200), EC_OK);
	assert_memory_equal(a, b, sizeof a);
	assert_int_equal(image_synth_render(r, E, 8, b, 200), EC_OK);
	assert_memory_not_equal(a, b, sizeof a);
	E.t.x = NAN;
	assert_int_equal(image_synth_render(r, E, 0, a, 200), EC_EARG);
	assert_int_equal(image_synth_render(r, E, 0, a, 199), EC_EARG);
	image_synth_destroy(r);
	image_synth_destroy(NULL);
	char why[200] = "";
	c.blur_sigma_px = -1;
	assert_int_equal(image_synth_create(&c, &r, why, sizeof why), EC_EARG);
	assert_non_null(strstr(why, "blur"));
}

static char dir[128];

static void write_text(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
}

static void make_session(void)
{
	snprintf(dir, sizeof dir, "/tmp/endocal-test-replay-%d", (int)getpid());
	mkdir(dir, 0755);
	struct image_synth_config rc = synth_cfg(30, IMAGE_PACE_FREE).render;
	struct image_synth *r;
	assert_int_equal(image_synth_create(&rc, &r, NULL, 0), EC_OK);
	static uint8_t img[W * H];
	for (int k = 0; k < 3; k++) {
		assert_int_equal(image_synth_render(r, fixture_pose(&rc.board, 100, 10 * k, 0, 0, 0, 0), k, img, W), EC_OK);
		char p[256];
		snprintf(p, sizeof p, "%s/f%d.png", dir, k);
		assert_int_equal(imgfile_write(p, img, W, H, W), EC_OK);
	}
	image_synth_destroy(r);
	char p[256];
	snprintf(p, sizeof p, "%s/stamps.txt", dir);
	write_text(p, "# t_ns file\n100 f0.png\n\n  133000000 f1.png\n166000000\tf2.png\n");
}

static void clean_session(void)
{
	char cmd[300];
	snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
	assert_int_equal(system(cmd), 0);
}

static void test_replay(void **state)
{
	(void)state;
	make_session();
	struct image_replay_config c = {.dir = dir, .pacing = IMAGE_PACE_FREE};
	struct image_source *src;
	char err[IMAGE_ERR_LEN] = "";
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_OK);
	const int64_t want[3] = {100, 133000000, 166000000};
	int n = 0, rc;
	struct image_frame f;
	while ((rc = image_source_take(src, &f)) != EC_ESTATE) {
		if (rc == EC_EAGAIN) {
			struct pollfd p = {image_source_fd(src), POLLIN, 0};
			poll(&p, 1, 1000);
			continue;
		}
		assert_int_equal(rc, EC_OK);
		assert_true(f.t_mono_ns == want[n]);
		assert_int_equal(f.sequence, n);
		assert_int_equal(f.has_truth, 0);
		image_source_release(src, &f);
		n++;
	}
	assert_int_equal(n, 3);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_ENDED);
	assert_string_equal(image_source_last_error(src), "");
	image_source_close(src);

	/* looped and paced: stamps on the monotonic clock, still increasing over the loop */
	c.loop = 1;
	c.pacing = IMAGE_PACE_REALTIME;
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_OK);
	int64_t prev = 0;
	for (n = 0; n < 5;) {
		struct pollfd p = {image_source_fd(src), POLLIN, 0};
		assert_int_equal(poll(&p, 1, 2000), 1);
		while (image_source_take(src, &f) == EC_OK) {
			assert_true(f.t_mono_ns > prev);
			prev = f.t_mono_ns;
			image_source_release(src, &f);
			n++;
		}
	}
	image_source_close(src);

	/* errors name the file and the line */
	char p[256];
	snprintf(p, sizeof p, "%s/bad.txt", dir);
	c.stamps = p;
	c.loop = 0;
	write_text(p, "100 f0.png\n90 f1.png\n");
	src = (struct image_source *)0x1;
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_EPARSE);
	assert_non_null(strstr(err, "bad.txt:2"));
	assert_true(src == (struct image_source *)0x1);
	write_text(p, "100 f0.png\nabc f1.png\n");
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_EPARSE);
	assert_non_null(strstr(err, "bad.txt:2"));
	write_text(p, "100 f0.png extra\n");
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_EPARSE);
	assert_non_null(strstr(err, "bad.txt:1"));
	write_text(p, "# nothing\n");
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_EPARSE);
	write_text(p, "100 missing.png\n");
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_ENOTFOUND);
	assert_non_null(strstr(err, "missing.png"));
	/* a frame that is no image, met at its turn: the source ends and says which */
	write_text(p, "100 f0.png\n200 bad.txt\n");
	c.pacing = IMAGE_PACE_FREE;   /* REALTIME would skip f0, whose 100 ns slot is long past */
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_OK);
	n = 0;
	while ((rc = image_source_take(src, &f)) != EC_ESTATE)
		if (rc == EC_OK) {
			n++;
			image_source_release(src, &f);
		} else {
			usleep(1000);
		}
	assert_int_equal(n, 1);
	assert_non_null(strstr(image_source_last_error(src), "bad.txt"));
	image_source_close(src);
	snprintf(p, sizeof p, "%s/none.txt", dir);
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_ENOTFOUND);
	c.dir = "/nonexistent-endocal";
	assert_int_equal(image_source_open_replay(&c, &src, err), EC_ENOTFOUND);
	assert_int_equal(image_source_open_replay(NULL, &src, err), EC_EARG);
	clean_session();
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_synth_free_pacing),
		cmocka_unit_test(test_synth_held_limit_and_args),
		cmocka_unit_test(test_synth_realtime_drops),
		cmocka_unit_test(test_synth_realtime_skips_late_frames),
		cmocka_unit_test(test_synth_renders_session),
		cmocka_unit_test(test_renderer_exact_edges_and_determinism),
		cmocka_unit_test(test_replay),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
