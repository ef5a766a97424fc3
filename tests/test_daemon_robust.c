/*
 * test_daemon_robust.c — the daemon's loop under faults of its own plumbing, in this
 * process (daemon_init + daemon_step) on an in-process LCM (memq://), without a tracker
 * (the serial port does not exist: the driver keeps reconnecting) and with the
 * synthetic camera:
 *   - a bus fd stuck in an error state (POLLERR, lcm_handle failing) does not make the
 *     loop spin: the fault is logged, the bus recreated with back-off, commands are
 *     answered again afterwards; a bus that cannot be recreated stops the WATCHDOG=1
 *     pings after the give-up time, so that systemd restarts the daemon;
 *   - a stalled stderr (a pipe nobody reads, full from the start) does not stall the
 *     loop: it answers 200 commands, each of which logs a line, drops and counts the
 *     lines that do not fit, and says how many once stderr drains. A loop that blocks
 *     in write(2) never gets there: SIGALRM ends the test as failed;
 *   - a camera first opened by the loop's 2 s retry while the loop thread runs at
 *     SCHED_FIFO gets its producer thread (and any other thread made meanwhile) at
 *     normal scheduling, and the loop is back at SCHED_FIFO afterwards (skipped when
 *     this process may not use SCHED_FIFO).
 *
 * Busy-spinning is judged by loop iterations per 100 ms timer tick (a count, not a
 * time): a healthy idle loop wakes for the timer, the tracker's reconnect deadlines
 * and the camera's images, tens per tick at most; a spinning one wakes thousands.
 */
#include "ec_test.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <string.h>
#include <dirent.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/socket.h>
#include <sys/un.h>

#include "daemon_harness.h"
#include "endocal/bus.h"
#include "endocal/config.h"
#include "endocal/daemon.h"
#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/vision.h"

#define MAX_ITER_PER_TICK 100.0  /* healthy: ~10; spinning: > 1000 */
#define FAULT_TICKS 20           /* 2 s of timer ticks watched after a fault */
#define GIVEUP_NS 1000000000LL   /* bus give-up time for the test (the daemon's own is longer) */
#define WATCHDOG_USEC "200000"   /* pings every 100 ms */

#define FRAME_W 64               /* the replayed frames */
#define FRAME_H 48

static struct daemon d;
static char rom[300], nowhere[300], sock_path[300];
static int sock = -1;

static int setup(void **state)
{
	(void)state;
	assert_int_equal(h_setup_paths("test_daemon_robust"), 0);
	snprintf(rom, sizeof rom, "%s/scope.rom", h_dir);
	snprintf(nowhere, sizeof nowhere, "%s/no-such-port", h_dir);
	snprintf(sock_path, sizeof sock_path, "%s/notify", h_dir);
	assert_int_equal(h_write_file(rom, "test tool definition\n"), 0);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	if (sock >= 0)
		close(sock);
	h_cleanup();
	return 0;
}

static void start_daemon_with(int quiet, const char *camera_dir)
{
	static struct config c;
	config_defaults(&c);
	struct config_error err;
	char kv[600];
#define SET(...)                                                   \
	do {                                                       \
		snprintf(kv, sizeof kv, __VA_ARGS__);              \
		if (config_set_arg(&c, kv, &err) != EC_OK)         \
			fail_msg("%s", err.msg);                   \
	} while (0)
	SET("serial.port=%s", nowhere);
	SET("serial.transport=tty");
	SET("tool=%s", rom);
	if (camera_dir) {
		SET("camera.source=replay");
		SET("camera.replay_dir=%s", camera_dir);
		char kpath[400], why[300];
		snprintf(kpath, sizeof kpath, "%s/intrinsics.yml", h_dir);
		struct vision_intrinsics K = {FRAME_W, FRAME_H, 60.0, 60.0, 31.5, 23.5, 0, {0}};
		if (vision_intrinsics_write(kpath, &K, -1, why, sizeof why) != EC_OK)
			fail_msg("%s", why);
		SET("camera.intrinsics=%s", kpath);
	} else {
		SET("camera.source=synthetic");
	}
	SET("state_dir=%s", h_dir);
	SET("lcm.url=memq://");
	SET("startup.degraded_timeout_s=0.2");
	if (config_check(&c, &err) != EC_OK)
		fail_msg("%s", err.msg);
	struct daemon_options opt = {.quiet = quiet};
	char why[DAEMON_ERR_LEN];
	int rc = daemon_init(&d, &c, &opt, why, sizeof why);
	if (rc != EC_OK)
		fail_msg("daemon_init: %s", why);
}

static void start_daemon(int quiet) { start_daemon_with(quiet, NULL); }

/* steps until n more timer ticks passed; returns the loop iterations they took */
static uint64_t run_ticks(int n)
{
	int t0 = d.ticks;
	uint64_t i0 = d.count.loop_iterations;
	double w0 = h_now();
	while (d.ticks - t0 < n) {
		assert_int_equal(daemon_step(&d, 50), EC_OK);
		if (h_now() - w0 > 30)
			fail_msg("%d ticks did not come in 30 s", n);
	}
	return d.count.loop_iterations - i0;
}

static void send_cmd(int verb, int64_t id)
{
	struct bus_command m;
	memset(&m, 0, sizeof m);
	m.utime = bus_utime_now();
	m.request_id = id;
	m.verb = verb;
	/* memq://: the daemon's own bus delivers to its own subscription */
	assert_int_equal(bus_publish_command(&d.bus, BUS_CH_COMMAND, &m), EC_OK);
}

/* The bus fd replaced by the write end of a pipe without a reader: poll() reports
 * POLLERR on it at once, every time, and LCM's read of it fails (EBADF). */
static void break_bus_fd(void)
{
	int fd = bus_fd(&d.bus);
	assert_true(fd >= 0);
	int p[2];
	assert_int_equal(pipe(p), 0);
	close(p[0]);
	assert_true(dup2(p[1], fd) == fd);
	close(p[1]);
	struct pollfd q = {fd, POLLIN, 0};
	assert_int_equal(poll(&q, 1, 0), 1);
	assert_true(q.revents & POLLERR);
}

static void test_broken_bus_no_spin_and_recreated(void **state)
{
	(void)state;
	start_daemon(1);
	uint64_t healthy = run_ticks(5);
	print_message("healthy: %.1f loop iterations per tick\n", (double)healthy / 5);
	assert_true((double)healthy / 5 < MAX_ITER_PER_TICK);

	break_bus_fd();
	uint64_t faulty = run_ticks(FAULT_TICKS);
	print_message("broken bus: %.1f loop iterations per tick, %llu faults, %llu recreated\n",
		      (double)faulty / FAULT_TICKS, (unsigned long long)d.count.bus_faults,
		      (unsigned long long)d.count.bus_recreated);
	assert_true((double)faulty / FAULT_TICKS < MAX_ITER_PER_TICK);
	assert_true(d.count.bus_faults >= 1);
	assert_true(d.count.bus_recreated >= 1);
	assert_int_equal(d.bus_broken, 0);

	/* the new bus works: a command is answered */
	uint64_t c0 = d.count.commands;
	send_cmd(BUS_CMD_GET_RESULT, 42);
	for (int i = 0; i < 50 && d.count.commands == c0; i++)
		assert_int_equal(daemon_step(&d, 20), EC_OK);
	assert_int_equal(d.count.commands, c0 + 1);
	daemon_fini(&d);
}

/* next datagram within timeout_s, or -1 */
static int recv_msg(char *buf, size_t cap, double timeout_s)
{
	struct pollfd q = {sock, POLLIN, 0};
	if (poll(&q, 1, (int)(timeout_s * 1e3)) != 1)
		return -1;
	ssize_t n = recv(sock, buf, cap - 1, MSG_DONTWAIT);
	if (n < 0)
		return -1;
	buf[n] = 0;
	return 0;
}

/* WATCHDOG=1 pings counted while stepping for n ticks */
static int pings_over(int n)
{
	int t0 = d.ticks, pings = 0;
	char m[512];
	while (d.ticks - t0 < n) {
		assert_int_equal(daemon_step(&d, 50), EC_OK);
		while (recv_msg(m, sizeof m, 0) == 0)
			if (strcmp(m, "WATCHDOG=1") == 0)
				pings++;
	}
	return pings;
}

static void test_unrecoverable_bus_stops_watchdog(void **state)
{
	(void)state;
	sock = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	assert_true(sock >= 0);
	struct sockaddr_un a = {.sun_family = AF_UNIX};
	assert_true(strlen(sock_path) < sizeof a.sun_path);
	memcpy(a.sun_path, sock_path, strlen(sock_path) + 1);
	assert_int_equal(bind(sock, (struct sockaddr *)&a, sizeof a), 0);
	setenv("NOTIFY_SOCKET", sock_path, 1);
	setenv("WATCHDOG_USEC", WATCHDOG_USEC, 1);
	start_daemon(1);   /* sd_notify reads NOTIFY_SOCKET at each call: left set */
	assert_true(d.watchdog_period_ns > 0);
	int before = pings_over(5);
	print_message("healthy: %d WATCHDOG=1 in 5 ticks\n", before);
	assert_true(before >= 3);

	/* broken, and every recreation fails (no such LCM provider) */
	snprintf(d.cfg.lcm_url, sizeof d.cfg.lcm_url, "nosuchprovider://");
	d.bus_giveup_ns = GIVEUP_NS;
	break_bus_fd();
	uint64_t i0 = d.count.loop_iterations;
	(void)pings_over(15);   /* past the give-up time */
	uint64_t spin = d.count.loop_iterations - i0;
	int after = pings_over(10);
	print_message("bus broken for good: %llu faults, %d WATCHDOG=1 in the 10 ticks after give-up, %.1f "
		      "iterations per tick\n",
		      (unsigned long long)d.count.bus_faults, after, (double)spin / 15);
	assert_true(d.bus_broken);
	assert_true((double)spin / 15 < MAX_ITER_PER_TICK);
	assert_int_equal(after, 0);
	daemon_fini(&d);
	unsetenv("NOTIFY_SOCKET");
	unsetenv("WATCHDOG_USEC");
}

static int saved_stderr = -1;

static void on_alarm(int sig)
{
	(void)sig;
	static const char msg[] = "test_daemon_robust: the loop blocked on its stalled stderr (SIGALRM)\n";
	ssize_t w = write(saved_stderr, msg, sizeof msg - 1);
	(void)w;
	_exit(1);
}

#define LOG_CMDS 200
#define STALL_ALARM_S 60

static void test_stalled_stderr_does_not_stall_loop(void **state)
{
	(void)state;
	int p[2];
	assert_int_equal(pipe2(p, O_CLOEXEC), 0);
	assert_true(fcntl(p[1], F_SETPIPE_SZ, 4096) > 0);
	/* filled to the brim: the next blocking write(2) to it blocks until someone reads */
	assert_int_equal(fcntl(p[1], F_SETFL, O_NONBLOCK), 0);
	static char junk[4096];
	memset(junk, '.', sizeof junk);
	while (write(p[1], junk, sizeof junk) > 0 || write(p[1], junk, 1) > 0) {
	}
	assert_int_equal(errno, EAGAIN);
	assert_int_equal(fcntl(p[1], F_SETFL, 0), 0);
	saved_stderr = dup(STDERR_FILENO);
	assert_true(saved_stderr >= 0);
	signal(SIGALRM, on_alarm);
	alarm(STALL_ALARM_S);
	assert_true(dup2(p[1], STDERR_FILENO) == STDERR_FILENO);
	close(p[1]);

	start_daemon(0);   /* logs its start-up lines */
	/* fd 2 is now the daemon's log pipe: shrunk to one page, so that 200 lines overflow
	 * it (its 256 KiB would take thousands) */
	assert_true(fcntl(STDERR_FILENO, F_SETPIPE_SZ, 4096) > 0);
	uint64_t c0 = d.count.commands;
	for (int i = 0; i < LOG_CMDS; i++)
		send_cmd(BUS_CMD_GET_RESULT, 100 + i);   /* each logs "command N: get result" */
	double t0 = h_now();
	while (d.count.commands - c0 < LOG_CMDS && h_now() - t0 < 30)
		assert_int_equal(daemon_step(&d, 20), EC_OK);
	uint64_t answered = d.count.commands - c0, dropped = d.count.log_dropped;

	/* stderr drains: what got through ends with the count of what did not */
	assert_int_equal(fcntl(p[0], F_SETFL, O_NONBLOCK), 0);
	static char got[1 << 20];
	size_t n_got = 0;
	int said = 0;
	t0 = h_now();
	for (int i = 0; !said && h_now() - t0 < 10; i++) {
		if (i % 10 == 0)
			send_cmd(BUS_CMD_GET_RESULT, 1000 + i);   /* a line to log after the drops */
		assert_int_equal(daemon_step(&d, 20), EC_OK);
		ssize_t r;
		while ((r = read(p[0], got + n_got, sizeof got - 1 - n_got)) > 0)
			n_got += (size_t)r;
		got[n_got] = 0;
		said = strstr(got, "log lines dropped") != NULL;
	}
	daemon_fini(&d);
	alarm(0);
	dup2(saved_stderr, STDERR_FILENO);
	close(saved_stderr);
	close(p[0]);
	print_message("stalled stderr: %llu of %d commands answered, %llu log lines dropped, %zu bytes read after\n",
		      (unsigned long long)answered, LOG_CMDS, (unsigned long long)dropped, n_got);
	assert_int_equal(answered, LOG_CMDS);
	assert_true(dropped > 0);
	assert_true(said);
}

/* threads of this process other than the caller that are not SCHED_OTHER, listed in
 * bad; their count */
static int threads_not_normal(char *bad, size_t cap)
{
	pid_t self = (pid_t)syscall(SYS_gettid);
	DIR *dir = opendir("/proc/self/task");
	assert_non_null(dir);
	int n = 0;
	bad[0] = 0;
	struct dirent *e;
	while ((e = readdir(dir))) {
		pid_t tid = (pid_t)atoi(e->d_name);
		if (tid <= 0 || tid == self)
			continue;
		int pol = sched_getscheduler(tid);
		if (pol < 0 || pol == SCHED_OTHER)
			continue;
		char path[64], comm[32] = "?";
		snprintf(path, sizeof path, "/proc/self/task/%d/comm", (int)tid);
		FILE *f = fopen(path, "r");
		if (f) {
			if (fgets(comm, sizeof comm, f))
				comm[strcspn(comm, "\n")] = 0;
			fclose(f);
		}
		size_t at = strlen(bad);
		snprintf(bad + at, cap - at, " %d(%s, policy %d)", (int)tid, comm, pol);
		n++;
	}
	closedir(dir);
	return n;
}

static void test_camera_opened_by_retry_not_fifo(void **state)
{
	(void)state;
	char cam_dir[400], path[500];
	snprintf(cam_dir, sizeof cam_dir, "%s/replay", h_dir);
	start_daemon_with(1, cam_dir);   /* no such directory yet: the camera is retried */
	assert_null(d.cam);

	struct sched_param fifo = {.sched_priority = 1}, normal = {.sched_priority = 0};
	int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &fifo);
	if (e != 0) {
		daemon_fini(&d);
		print_message("SCHED_FIFO not allowed here (%s): skipped\n", strerror(e));
		skip();
	}
	/* the recording appears: two frames and their stamps */
	assert_int_equal(mkdir(cam_dir, 0755), 0);
	static uint8_t grey[FRAME_W * FRAME_H];
	memset(grey, 128, sizeof grey);
	for (int k = 0; k < 2; k++) {
		snprintf(path, sizeof path, "%s/f%d.pgm", cam_dir, k);
		assert_int_equal(imgfile_write(path, grey, FRAME_W, FRAME_H, FRAME_W), EC_OK);
	}
	snprintf(path, sizeof path, "%s/stamps.txt", cam_dir);
	assert_int_equal(h_write_file(path, "0 f0.pgm\n33333333 f1.pgm\n"), 0);

	double t0 = h_now();
	while (!d.cam && h_now() - t0 < 10)
		assert_int_equal(daemon_step(&d, 50), EC_OK);
	int opened = d.cam != NULL;
	char bad[1024];
	int n_bad = threads_not_normal(bad, sizeof bad);
	int policy;
	struct sched_param now;
	assert_int_equal(pthread_getschedparam(pthread_self(), &policy, &now), 0);
	pthread_setschedparam(pthread_self(), SCHED_OTHER, &normal);
	daemon_fini(&d);
	if (n_bad)
		print_error("threads at real-time scheduling:%s\n", bad);
	assert_true(opened);
	assert_int_equal(n_bad, 0);
	assert_int_equal(policy, SCHED_FIFO);   /* the loop keeps its own priority */
	assert_int_equal(now.sched_priority, 1);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_broken_bus_no_spin_and_recreated),
		cmocka_unit_test(test_unrecoverable_bus_stops_watchdog),
		cmocka_unit_test(test_stalled_stderr_does_not_stall_loop),
		cmocka_unit_test(test_camera_opened_by_retry_not_fifo),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
