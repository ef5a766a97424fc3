/*
 * test_calworker.c — the calibration worker on synthetic sessions: a calibration job
 * returns X near the truth and saves it (and the pairs) in the state directory; a
 * second job is refused while one runs; a cancelled job is reported cancelled and not
 * saved; a degenerate session fails with its reason and saves nothing; the latency job
 * finds a known offset; a calibration with the time offset estimated from the raw logs
 * finds it within 1 ms and saves it with X; the eventfd is readable exactly while a
 * result waits; a result below the acceptance limits is refused with EC_EQUALITY and
 * not saved (the previous file stays byte for byte), and saved marked as forced on
 * request.
 */
#include "ec_test.h"

#include <poll.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "endocal/calstore.h"
#include "endocal/calworker.h"
#include "endocal/ec.h"
#include "endocal/synth.h"

#define ROT_TOL_DEG 0.5
#define TRANS_TOL_MM 2.0
#define WAIT_MS 60000

static struct calworker w;
static struct calworker_result res;
static struct synth_truth truth;
static char dir[64];

static int readable(int fd, int ms)
{
	struct pollfd p = {fd, POLLIN, 0};
	return poll(&p, 1, ms) == 1;
}

static void wait_result(void)
{
	assert_true(readable(calworker_fd(&w), WAIT_MS));
	assert_int_equal(calworker_take(&w, &res), EC_OK);
	assert_false(readable(calworker_fd(&w), 0));   /* cleared */
}

static struct calworker_request *calibrate_request(uint32_t n, uint64_t seed, int64_t id)
{
	struct calworker_request *q = calworker_request(&w);
	assert_non_null(q);
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = n;
	p.seed = seed;
	assert_int_equal(synth_generate(&p, &q->session, &truth, NULL), EC_OK);
	q->kind = CALWORKER_CALIBRATE;
	q->request_id = id;
	calib_options_default(&q->opt);
	snprintf(q->state_dir, sizeof q->state_dir, "%s", dir);
	snprintf(q->tool_id, sizeof q->tool_id, "scope");
	snprintf(q->camera_id, sizeof q->camera_id, "cam0");
	q->latency_ns = 1234;
	q->estimate_offset = 0;
	return q;
}

static int setup(void **state)
{
	(void)state;
	snprintf(dir, sizeof dir, "/tmp/test_calworker.XXXXXX");
	assert_non_null(mkdtemp(dir));
	assert_int_equal(calworker_start(&w), EC_OK);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	calworker_stop(&w);
	char p[128];
	const char *names[] = {CALSTORE_FILE, CALSTORE_BACKUP, CALWORKER_SESSION_FILE};
	for (size_t i = 0; i < 3; i++) {
		snprintf(p, sizeof p, "%s/%s", dir, names[i]);
		unlink(p);
	}
	rmdir(dir);
	return 0;
}

static void test_calibrate_saves(void **state)
{
	(void)state;
	assert_false(readable(calworker_fd(&w), 0));
	assert_int_equal(calworker_take(&w, &res), EC_EAGAIN);
	calibrate_request(300, 5, 41);
	assert_int_equal(calworker_submit(&w), EC_OK);
	/* one job at a time */
	assert_null(calworker_request(&w));
	assert_int_equal(calworker_submit(&w), EC_ESTATE);
	wait_result();
	assert_int_equal(res.kind, CALWORKER_CALIBRATE);
	assert_int_equal(res.request_id, 41);
	if (res.status != EC_OK)
		fail_msg("%s", res.message);
	double rot = ec_pose_rot_diff_deg(res.record.X, truth.X_marker_from_camera);
	double tr = ec_pose_trans_diff_mm(res.record.X, truth.X_marker_from_camera);
	print_message("X error %.4f deg, %.4f mm; %s; %s\n", rot, tr, res.message, res.save_message);
	assert_true(rot < ROT_TOL_DEG);
	assert_true(tr < TRANS_TOL_MM);
	assert_int_equal(res.save_status, EC_OK);
	struct calstore_record back;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &back, &err), EC_OK);
	assert_memory_equal(&back.X, &res.record.X, sizeof back.X);
	assert_string_equal(back.tool_id, "scope");
	assert_int_equal(back.latency_ns, 1234);
	assert_int_equal(back.pairs_used, 300);
	char p[128];
	snprintf(p, sizeof p, "%s/%s", dir, CALWORKER_SESSION_FILE);
	struct stat st;
	assert_int_equal(stat(p, &st), 0);
	assert_true(st.st_size > 1000);
	assert_non_null(calworker_request(&w));   /* idle again */
}

static void test_cancel_is_not_saved(void **state)
{
	(void)state;
	struct calstore_record before, after;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &before, &err), EC_OK);
	assert_int_equal(calworker_cancel(&w), EC_ESTATE);   /* nothing running */
	calibrate_request(600, 9, 42);
	assert_int_equal(calworker_submit(&w), EC_OK);
	int rc = calworker_cancel(&w);
	wait_result();
	assert_int_equal(res.request_id, 42);
	if (rc == EC_OK) {
		assert_int_equal(res.status, EC_ESTATE);
		assert_non_null(strstr(res.message, "cancelled"));
		assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &after, &err), EC_OK);
		assert_memory_equal(&after.X, &before.X, sizeof after.X);   /* the old one stays */
	} else {
		/* the job reached its save before the cancel: then it stands, saved */
		assert_int_equal(rc, EC_ESTATE);
		assert_int_equal(res.status, EC_OK);
		assert_int_equal(res.save_status, EC_OK);
	}
}

/* A long job (1024 pairs, theta_t 0.5 deg, 1024 codewords: seconds of selection) is
 * stopped by the cancel flag that calib_run reads, not run to its end: the cancel
 * right after the submit is always in time (nothing can be saved yet), the result is
 * EC_ESTATE and nothing is saved. */
static struct calworker_request *long_request(int64_t id)
{
	struct calworker_request *q = calibrate_request(EC_MAX_FRAMES, 11, id);
	q->opt.theta_t_rad = 0.5 * M_PI / 180.0;
	q->opt.vq.codebook_size = VQ_MAX_CODEBOOK;
	return q;
}

static void test_cancel_stops_long_job(void **state)
{
	(void)state;
	struct calstore_record before, after;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &before, &err), EC_OK);
	long_request(45);
	assert_int_equal(calworker_submit(&w), EC_OK);
	assert_int_equal(calworker_cancel(&w), EC_OK);
	wait_result();
	assert_int_equal(res.request_id, 45);
	assert_int_equal(res.status, EC_ESTATE);
	assert_non_null(strstr(res.message, "cancelled"));
	assert_int_not_equal(res.save_status, EC_OK);
	print_message("%s\n", res.message);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &after, &err), EC_OK);
	assert_memory_equal(&after.X, &before.X, sizeof after.X);
	/* the next job is not cancelled by the last one's flag */
	calibrate_request(300, 5, 46);
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	if (res.status != EC_OK)
		fail_msg("%s", res.message);
	assert_int_equal(res.save_status, EC_OK);
}

/* calworker_stop during a long job cancels it: the join returns without the job
 * having saved anything (without the cancel it would run to its end and save: the
 * stop waits until the job has begun, then 50 ms more). */
static void test_stop_cancels_running_job(void **state)
{
	(void)state;
	struct calstore_record before, after;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &before, &err), EC_OK);
	long_request(47);
	/* the job has started once it writes its session.csv (just before calib_run) */
	char p[128];
	snprintf(p, sizeof p, "%s/%s", dir, CALWORKER_SESSION_FILE);
	unlink(p);
	assert_int_equal(calworker_submit(&w), EC_OK);
	struct stat st;
	for (int k = 0; k < WAIT_MS && stat(p, &st) != 0; k++)
		usleep(1000);
	assert_int_equal(stat(p, &st), 0);
	usleep(50000);
	calworker_stop(&w);
	assert_int_equal(calworker_fd(&w), -1);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &after, &err), EC_OK);
	assert_memory_equal(&after.X, &before.X, sizeof after.X);
	assert_int_equal(after.utime, before.utime);
	assert_int_equal(calworker_start(&w), EC_OK);   /* for the tests after this one */
}

static void test_degenerate_session_fails(void **state)
{
	(void)state;
	struct calworker_request *q = calibrate_request(10, 3, 43);
	for (uint32_t i = 0; i < q->session.n; i++)
		q->session.pair[i] = q->session.pair[0];   /* no motion at all */
	struct calstore_record before, after;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &before, &err), EC_OK);
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_true(res.status < 0);
	assert_non_null(strstr(res.message, "failed"));
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &after, &err), EC_OK);
	assert_memory_equal(&after.X, &before.X, sizeof after.X);
}

static void test_latency_job(void **state)
{
	(void)state;
	struct calworker_request *q = calworker_request(&w);
	assert_non_null(q);
	/* a session sampled at 60 Hz: hand from it, eye from the same poses stamped late */
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = 1000;
	p.rate_hz = 60;
	p.eye_noise_deg = 0.05;
	p.hand_noise_deg = 0;   /* see sync.h: hand noise with phase-locked clocks biases the estimate */
	static struct ec_session s;
	assert_int_equal(synth_generate(&p, &s, &truth, NULL), EC_OK);
	const int64_t latency = 25000000;
	q->kind = CALWORKER_LATENCY;
	q->request_id = 44;
	q->sync = (struct sync_config){0, 50000000, 0.5, 50};
	q->lat_opt = (struct sync_latency_opts){0, 0, 0};
	q->n_hand = s.n;
	q->n_eye = s.n / 2;
	for (uint32_t i = 0; i < s.n; i++) {
		q->hand[i] = (struct sync_sample){s.pair[i].t_ns, 1, s.pair[i].H};
		if (i % 2 == 0)
			q->eye[i / 2] = (struct sync_sample){s.pair[i].t_ns + latency, 1, s.pair[i].E};
	}
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_int_equal(res.kind, CALWORKER_LATENCY);
	if (res.status != EC_OK)
		fail_msg("%s", res.message);
	print_message("%s\n", res.message);
	assert_true(llabs(res.latency.latency_ns - latency) < 2000000);
	/* too few samples: the estimator's refusal comes back with a reason */
	q = calworker_request(&w);
	q->kind = CALWORKER_LATENCY;
	q->n_hand = 5;
	q->n_eye = 5;
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_true(res.status < 0);
	assert_non_null(strstr(res.message, "latency estimation failed"));
}

static void test_calibrate_estimates_offset(void **state)
{
	(void)state;
	struct calworker_request *q = calibrate_request(300, 9, 45);
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = 300;
	p.seed = 9;
	p.time_offset_s = 0.033;
	q->estimate_offset = 1;
	q->sync = (struct sync_config){0, 50000000, 0.5, 50};
	assert_int_equal(synth_generate_streams(&p, 60, 1, q->hand, CALWORKER_LOG_HAND, &q->n_hand, q->eye, &truth),
			 EC_OK);
	q->n_eye = p.n_frames;
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	if (res.status != EC_OK)
		fail_msg("%s", res.message);
	print_message("%s\n", res.message);
	assert_true(res.offset_estimated);
	assert_true(llabs(res.record.latency_ns - 33000000) < 1000000);
	assert_true(ec_pose_rot_diff_deg(res.record.X, truth.X_marker_from_camera) < ROT_TOL_DEG);
	assert_non_null(strstr(res.message, "time offset estimated with X"));
	struct calstore_record back;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &back, &err), EC_OK);
	assert_int_equal(back.latency_ns, res.record.latency_ns);   /* handeye.json carries the offset used */
	/* a constant angular speed: the reason comes back, nothing saved */
	q = calibrate_request(300, 9, 46);
	q->estimate_offset = 1;
	q->sync = (struct sync_config){0, 50000000, 0.5, 50};
	q->n_hand = 600;
	q->n_eye = 280;
	for (uint32_t j = 0; j < 600; j++)
		q->hand[j] = (struct sync_sample){(int64_t)j * 16666667, 1,
						  {ec_quat_from_rotvec(ec_v3(0, 0, 0.7 * j / 60.0)), ec_v3(1, 2, 3)}};
	for (uint32_t k = 0; k < 280; k++)
		q->eye[k] = (struct sync_sample){300000000 + (int64_t)k * 33333333, 1,
						 {ec_quat_from_rotvec(ec_v3(0, 0, -0.7 * (0.3 + k / 30.0))), ec_v3(0, 0, 99)}};
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_int_equal(res.status, EC_ENUMERIC);
	assert_non_null(strstr(res.message, "too smooth"));
}

static void test_arguments(void **state)
{
	(void)state;
	static struct calworker idle;   /* never started */
	assert_int_equal(calworker_fd(&idle), -1);
	assert_null(calworker_request(&idle));
	assert_int_equal(calworker_submit(&idle), EC_EARG);
	assert_int_equal(calworker_cancel(&idle), EC_EARG);
	assert_int_equal(calworker_take(&idle, &res), EC_EAGAIN);
	assert_int_equal(calworker_busy(&idle), 0);
	calworker_stop(&idle);   /* harmless */
	assert_int_equal(calworker_start(NULL), EC_EARG);
	assert_int_equal(calworker_take(&w, NULL), EC_EARG);
}

static void read_file(const char *path, char *buf, size_t cap, size_t *len)
{
	FILE *f = fopen(path, "rb");
	assert_non_null(f);
	*len = fread(buf, 1, cap, f);
	fclose(f);
}

static void test_acceptance_gate(void **state)
{
	(void)state;
	char path[128], before[CALSTORE_MAX_BYTES], after[CALSTORE_MAX_BYTES];
	size_t nb, na;
	snprintf(path, sizeof path, "%s/%s", dir, CALSTORE_FILE);
	calibrate_request(300, 3, 1);
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_int_equal(res.status, EC_OK);
	assert_int_equal(res.verdict.kind, ACCEPT_OK);
	read_file(path, before, sizeof before, &nb);

	/* one second of motion: predicted 1.5 mm, above a limit of 1 mm */
	struct calworker_request *q = calibrate_request(30, 3, 2);
	q->limits.trans_mm = 1.0;
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_int_equal(res.status, EC_EQUALITY);
	assert_int_equal(res.verdict.kind, ACCEPT_BELOW);
	assert_non_null(strstr(res.message, "below the acceptance limits: predicted"));
	assert_non_null(strstr(res.message, "not saved"));
	assert_int_equal(res.save_status, EC_ENOTFOUND);
	read_file(path, after, sizeof after, &na);
	assert_int_equal(na, nb);
	assert_memory_equal(after, before, nb);

	/* forced: saved, and the file says so and why */
	q = calibrate_request(30, 3, 3);
	q->limits.trans_mm = 1.0;
	q->force = 1;
	assert_int_equal(calworker_submit(&w), EC_OK);
	wait_result();
	assert_int_equal(res.status, EC_OK);
	assert_int_equal(res.save_status, EC_OK);
	assert_non_null(strstr(res.message, "FORCED"));
	struct calstore_record rec;
	struct calstore_error err;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &rec, &err), EC_OK);
	assert_int_equal(rec.forced, 1);
	assert_non_null(strstr(rec.forced_reasons, "mm > 1 mm"));
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_acceptance_gate),
		cmocka_unit_test(test_calibrate_saves),
		cmocka_unit_test(test_cancel_is_not_saved),
		cmocka_unit_test(test_cancel_stops_long_job),
		cmocka_unit_test(test_stop_cancels_running_job),
		cmocka_unit_test(test_degenerate_session_fails),
		cmocka_unit_test(test_latency_job),
		cmocka_unit_test(test_calibrate_estimates_offset),
		cmocka_unit_test(test_arguments),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
