/*
 * test_daemon_alloc.c — the daemon's loop allocates nothing after start-up.
 *
 * The whole daemon runs in this process (daemon_init + daemon_step) against the real
 * pieces: polaris-sim on a pty (tracker at 60 Hz through the NDI driver), the synthetic
 * camera with the vision worker, LCM over udpm in a private network namespace (this
 * test enters one: a user namespace when not root, loopback up, a multicast route).
 * After a warm-up (tracker and camera up, pairs formed, status published) a steady
 * stretch of several seconds runs with collection on and commands arriving; malloc,
 * calloc, realloc and the aligned allocators are interposed for the whole process and
 * counted only in the loop thread (the workers, LCM's receive thread and the camera's
 * renderer own their buffers and may allocate). Expected: zero.
 *
 * Skipped under the sanitizers (they replace malloc themselves).
 */
#include "ec_test.h"

#if defined(__SANITIZE_ADDRESS__)
/* the sanitizers own malloc: nothing to count here */
static void test_skipped_under_asan(void **state)
{
	(void)state;
	skip();
}
int main(void)
{
	const struct CMUnitTest tests[] = {cmocka_unit_test(test_skipped_under_asan)};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
#else

#include <string.h>

#include "daemon_harness.h"
#include "endocal/bus.h"
#include "endocal/calstore.h"
#include "endocal/config.h"
#include "endocal/daemon.h"
#include "endocal/ec.h"

/* The stretch counted lasts STEADY_S and then until it has done the work below (a loaded
 * machine renders and detects slower: at nice 19 beside a busy loop the camera gave 4
 * images in 4 s), at most STEADY_MAX_S; the warm-up waits on events, at most WARMUP_MAX_S */
#define STEADY_S 4.0
#define STEADY_MAX_S 90.0
#define WARMUP_MAX_S 90.0
#define MIN_TRACKER_FRAMES 150 /* in the stretch: 60 Hz * 4 s with margin */
#define MIN_PAIRS 10

/* the interposer (alloc_count.h), counting only the thread that arms it */
#define ALLOC_COUNT_PER_THREAD
#include "alloc_count.h"

/* ---- set-up ---- */

static char rom[256], link_path[256], pidfile[256];
static pid_t sim_pid = -1;
static int netns_ok;
static struct daemon d;

static int group_setup(void **state)
{
	(void)state;
	if (getenv("ENDOCAL_SANITIZED"))
		return 0;
	if (h_enter_netns() != 0) {
		print_message("cannot enter a network namespace with a multicast route: skipped\n");
		return 0;
	}
	netns_ok = 1;
	assert_int_equal(h_setup_paths("test_daemon_alloc"), 0);
	snprintf(rom, sizeof rom, "%s/scope.rom", h_dir);
	snprintf(link_path, sizeof link_path, "%s/tty", h_dir);
	snprintf(pidfile, sizeof pidfile, "%s/sim.pid", h_dir);
	assert_int_equal(h_write_file(rom, "test tool definition\n"), 0);

	char *sim_argv[] = {"polaris-sim", "--link", link_path, "--pidfile", pidfile, "--quiet", NULL};
	sim_pid = h_spawn(sim_argv, NULL, NULL);
	assert_true(sim_pid > 0);
	assert_int_equal(h_wait_file(link_path, 5), 0);

	static struct config c;
	config_defaults(&c);
	struct config_error err;
	char kv[600];
#define SET(...)                                                                        \
	do {                                                                            \
		snprintf(kv, sizeof kv, __VA_ARGS__);                                   \
		if (config_set_arg(&c, kv, &err) != EC_OK)                              \
			fail_msg("%s", err.msg);                                        \
	} while (0)
	SET("serial.port=%s", link_path);
	SET("serial.transport=tty");
	SET("serial.break_pidfile=%s", pidfile);
	SET("tool=%s", rom);
	SET("camera.source=synthetic");
	SET("state_dir=%s", h_dir);
	SET("startup.degraded_timeout_s=1");
	if (config_check(&c, &err) != EC_OK)
		fail_msg("%s", err.msg);
	/* a saved calibration with its grid pose, so that the live check (ENDOCAL_CHECK) runs
	 * on every pair of the stretch too */
	struct calstore_record rec;
	memset(&rec, 0, sizeof rec);
	rec.X = (struct ec_pose){{1, 0, 0, 0}, {10, 20, 150}};
	rec.have_G = 1;
	rec.G = (struct ec_pose){{1, 0, 0, 0}, {0, 0, 1000}};
	snprintf(rec.method, sizeof rec.method, "test");
	struct calstore_error cerr;
	if (calstore_save(h_dir, &rec, &cerr) != EC_OK)
		fail_msg("%s", cerr.msg);
	struct daemon_options opt = {.quiet = 1};
	char why[DAEMON_ERR_LEN];
	int rc = daemon_init(&d, &c, &opt, why, sizeof why);
	if (rc != EC_OK)
		fail_msg("daemon_init: %s", why);
	return 0;
}

static int group_teardown(void **state)
{
	(void)state;
	if (!netns_ok)
		return 0;
	daemon_fini(&d);
	if (sim_pid > 0)
		h_stop(sim_pid, 5, NULL);
	h_cleanup();
	return 0;
}

static void test_interposer_counts(void **state)
{
	(void)state;
	unsigned long before = n_alloc;
	armed = 1;
	void *volatile p = malloc(64);
	armed = 0;
	free(p);
	assert_int_equal(n_alloc, before + 1);
	/* and calls made inside shared libraries (glibc's strdup here) are seen too */
	armed = 1;
	char *volatile s = strdup("interposed");
	armed = 0;
	free(s);
	assert_int_equal(n_alloc, before + 2);
}

/* a client on its own bus, as the CLI would be */
static struct bus client;

static void send_cmd(int verb, int64_t id)
{
	struct bus_command m;
	memset(&m, 0, sizeof m);
	m.utime = bus_utime_now();
	m.request_id = id;
	m.verb = verb;
	assert_int_equal(bus_publish_command(&client, BUS_CH_COMMAND, &m), EC_OK);
}

static void test_steady_loop_does_not_allocate(void **state)
{
	(void)state;
	if (!netns_ok)
		skip();
	assert_int_equal(bus_open(&client, NULL), EC_OK);
	/* warm-up: everything up and every code path of the stretch taken once */
	double t0 = h_now();
	int sent = 0;
	while (h_now() - t0 < WARMUP_MAX_S) {
		assert_int_equal(daemon_step(&d, 50), EC_OK);
		if (!sent && d.tracker_state == BUS_DEV_UP && d.camera_state == BUS_DEV_UP) {
			send_cmd(BUS_CMD_START_COLLECT, 1);
			send_cmd(BUS_CMD_GET_RESULT, 2);
			sent = 1;
		}
		if (sent && d.collection.n >= 5 && d.ticks > 25 && d.count.commands >= 2)
			break;
	}
	if (!(d.tracker_state == BUS_DEV_UP && d.camera_state == BUS_DEV_UP && d.collection.n >= 5))
		fail_msg("warm-up did not reach tracking + camera + collecting: tracker %d camera %d pairs %u",
			 d.tracker_state, d.camera_state, d.collection.n);

	struct daemon_counters c0 = d.count;
	uint32_t n0 = d.collection.n;
	int ticks0 = d.ticks;
	unsigned long a0 = n_alloc;
	double t1 = h_now();
	int cmds = 0;
	for (;;) {
		const double t = h_now() - t1;
		const int done = t >= STEADY_S && cmds == 3 && d.count.commands - c0.commands >= 3 &&
				 d.count.tracker_frames - c0.tracker_frames >= MIN_TRACKER_FRAMES &&
				 d.count.pairs - c0.pairs >= MIN_PAIRS && d.collection.n > n0 && d.ticks - ticks0 >= 30;
		if (done || t >= STEADY_MAX_S)
			break;
		if (cmds < 3 && h_now() - t1 > 1.0 * (cmds + 1)) {
			send_cmd(cmds == 1 ? BUS_CMD_STOP_COLLECT : BUS_CMD_START_COLLECT, 10 + cmds);   /* not counted */
			cmds++;
		}
		armed = 1;
		int rc = daemon_step(&d, 50);
		armed = 0;
		assert_int_equal(rc, EC_OK);
	}
	const double stretch_s = h_now() - t1;
	unsigned long allocs = n_alloc - a0;
	uint64_t frames = d.count.tracker_frames - c0.tracker_frames, pairs = d.count.pairs - c0.pairs;
	print_message("steady %.1f s (at least %.1f): %llu tracker frames, %llu images, %llu pairs, %u collected, %d status, %llu "
		      "commands, %lu allocations in the loop\n",
		      stretch_s, STEADY_S, (unsigned long long)frames,
		      (unsigned long long)(d.count.camera_frames - c0.camera_frames), (unsigned long long)pairs,
		      d.collection.n - n0, (d.ticks - ticks0) / 10, (unsigned long long)(d.count.commands - c0.commands),
		      allocs);
	/* the stretch did the real work, the live check included */
	assert_true(d.chk_on);
	assert_true(frames >= MIN_TRACKER_FRAMES);
	assert_true(pairs >= MIN_PAIRS);
	assert_true(d.collection.n > n0);
	assert_true(d.ticks - ticks0 >= 30);
	assert_true(d.count.commands - c0.commands >= 3);
	assert_int_equal(allocs, 0);
	bus_close(&client);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_interposer_counts),
		cmocka_unit_test(test_steady_loop_does_not_allocate),
	};
	return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
#endif
