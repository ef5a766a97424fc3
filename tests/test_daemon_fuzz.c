/*
 * test_daemon_fuzz.c — 1,000 malformed or random commands to a running endocald over
 * LCM udpm (private network namespace; polaris-sim as the tracker): random bytes,
 * valid commands with unknown verbs, truncations, flipped bits, hostile string lengths,
 * other message types on the command channel. The daemon must keep running, answer
 * every one exactly once (with the request id whenever it survived the damage), count
 * the undecodable ones, still serve a valid command afterwards, and stop on SIGTERM
 * within 1 s with status 0. Under the sanitizer build the daemon runs instrumented.
 * The 1 s is of the CPU time a runnable thread could get meanwhile (measured by one that
 * spins while the daemon stops): the stop waits for the vision worker's detection in
 * progress, which took 7 s of wall time at nice 19 beside a busy loop, for a few hundred
 * ms of CPU; on a machine with a free core the two are the same.
 */
#include "ec_test.h"

#include "daemon_harness.h"
#include "endocal/bus.h"
#include "endocal/ec.h"

#define N_FUZZ 1000
#define FUZZ_GAP_US 2000        /* between messages: UDP on loopback, no need to flood */
#define ANSWER_WAIT_S 20.0      /* after the burst, for the last answers (jobs included) */
#define STOP_LIMIT_MS 1000.0   /* of CPU time available to a thread (see above) */
#define STOP_WALL_MAX_S 30.0   /* after that, SIGKILL and fail */
#define ID_BASE 7000000

static pid_t sim_pid = -1, dm_pid = -1;
static int ready;
static struct bus bus;
static unsigned char answered[N_FUZZ];
static int answers_total, answers_dup, status_seen, answers_malformed, answers_serial_words;
static struct bus_status last_status;
static char log_path[300];

static void on_result(void *ctx, int status, const void *msg)
{
	(void)ctx;
	const struct bus_result *r = msg;
	if (status != EC_OK)
		return;
	answers_total++;
	/* a bad LCM message is explained in LCM's terms, never the serial protocol's */
	if (strstr(r->message, "malformed command: not decoded as endocal.command: ")) {
		answers_malformed++;
		if (strstr(r->message, "CRC") || strstr(r->message, "framing"))
			answers_serial_words++;
	}
	int64_t k = r->request_id - ID_BASE;
	if (k >= 0 && k < N_FUZZ) {
		if (answered[k])
			answers_dup++;
		answered[k] = 1;
	}
}

static void on_status(void *ctx, int status, const void *msg)
{
	(void)ctx;
	if (status == EC_OK) {
		last_status = *(const struct bus_status *)msg;
		status_seen++;
	}
}

static void pump(double seconds)
{
	double t0 = h_now();
	while (h_now() - t0 < seconds)
		bus_handle_wait(&bus, 10);
}

static int setup(void **state)
{
	(void)state;
	if (h_enter_netns() != 0) {
		print_message("no network namespace with a multicast route here: skipped\n");
		return 0;
	}
	assert_int_equal(h_setup_paths("test_daemon_fuzz"), 0);
	char rom[300], tty[300], pidf[300];
	snprintf(rom, sizeof rom, "%s/scope.rom", h_dir);
	snprintf(tty, sizeof tty, "%s/tty", h_dir);
	snprintf(pidf, sizeof pidf, "%s/sim.pid", h_dir);
	snprintf(log_path, sizeof log_path, "%s/endocald.log", h_dir);
	assert_int_equal(h_write_file(rom, "tool\n"), 0);
	char *sim_argv[] = {"polaris-sim", "--link", tty, "--pidfile", pidf, "--quiet", NULL};
	sim_pid = h_spawn(sim_argv, NULL, NULL);
	assert_int_equal(h_wait_file(pidf, 5), 0);
	char a_port[400], a_pidf[400], a_rom[400], a_state[400];
	snprintf(a_port, sizeof a_port, "serial.port=%s", tty);
	snprintf(a_pidf, sizeof a_pidf, "serial.break_pidfile=%s", pidf);
	snprintf(a_rom, sizeof a_rom, "tool=%s", rom);
	snprintf(a_state, sizeof a_state, "state_dir=%s", h_dir);
	char *dm_argv[] = {"endocald", "--no-config", "--set", a_port, "--set", "serial.transport=tty", "--set", a_pidf,
			   "--set", a_rom, "--set", "camera.source=synthetic", "--set", a_state, "--set",
			   "startup.degraded_timeout_s=2", NULL};
	dm_pid = h_spawn(dm_argv, log_path, NULL);
	assert_true(dm_pid > 0);
	assert_int_equal(bus_open(&bus, NULL), EC_OK);
	assert_int_equal(bus_subscribe(&bus, BUS_CH_RESULT, BUS_T_RESULT, on_result, NULL), EC_OK);
	assert_int_equal(bus_subscribe(&bus, BUS_CH_STATUS, BUS_T_STATUS, on_status, NULL), EC_OK);
	assert_true(bus_fd(&bus) >= 0);
	double t0 = h_now();
	while (status_seen < 2 && h_now() - t0 < 20)
		pump(0.1);
	if (status_seen < 2)
		fail_msg("no status from endocald within 20 s (log %s)", log_path);
	ready = 1;
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	if (dm_pid > 0)
		h_stop(dm_pid, 5, NULL);
	if (sim_pid > 0)
		h_stop(sim_pid, 5, NULL);
	bus_close(&bus);
	h_cleanup();
	return 0;
}

/* SIGTERM, then spins until the process has exited: *cpu_ms is the CPU time this thread
 * got meanwhile (what a runnable thread at the daemon's priority could get), *wall_ms
 * the time. The exit status (0..255, 128 + signal), or -1 after STOP_WALL_MAX_S. */
static int stop_measured(pid_t pid, double *wall_ms, double *cpu_ms)
{
	struct timespec c0, c1;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
	const double t0 = h_now();
	kill(pid, SIGTERM);
	int st = 0, rc;
	volatile unsigned long spin = 0;
	for (;;) {
		if (waitpid(pid, &st, WNOHANG) == pid) {
			rc = WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
			break;
		}
		if (h_now() - t0 > STOP_WALL_MAX_S) {
			kill(pid, SIGKILL);
			waitpid(pid, &st, 0);
			rc = -1;
			break;
		}
		for (int i = 0; i < 20000; i++)
			spin++;
	}
	*wall_ms = (h_now() - t0) * 1e3;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
	*cpu_ms = (double)(c1.tv_sec - c0.tv_sec) * 1e3 + (double)(c1.tv_nsec - c0.tv_nsec) * 1e-6;
	return rc;
}

static unsigned lcg(unsigned *s)
{
	*s = *s * 1103515245u + 12345u;
	return *s >> 8;
}

static void put_be32(uint8_t *p, uint32_t v)
{
	p[0] = (uint8_t)(v >> 24), p[1] = (uint8_t)(v >> 16), p[2] = (uint8_t)(v >> 8), p[3] = (uint8_t)v;
}

static void test_fuzz_commands_all_answered(void **state)
{
	(void)state;
	if (!ready)
		skip();
	unsigned s = 20261212;
	uint8_t buf[BUS_MSG_MAX];
	int expect_id[N_FUZZ];   /* 1: the request id must survive this damage */
	int malformed = 0;
	memset(answered, 0, sizeof answered);
	answers_total = answers_dup = answers_malformed = answers_serial_words = 0;
	for (int k = 0; k < N_FUZZ; k++) {
		struct bus_command c;
		memset(&c, 0, sizeof c);
		c.request_id = ID_BASE + k;
		c.verb = (int)(lcg(&s) % 26) - 5;   /* -5 .. 20: mostly unknown verbs */
		if (lcg(&s) % 4 == 0)
			bus_strcpy(c.selection, BUS_ID_LEN, lcg(&s) % 2 ? "vq" : "bogus");
		c.n_motions = (int32_t)(lcg(&s) % 2000) - 500;
		c.theta_t_deg = (double)(lcg(&s) % 200) - 50;
		int n = bus_encode(BUS_T_COMMAND, &c, buf, sizeof buf);
		assert_true(n > 25);
		expect_id[k] = 0;
		switch (k % 6) {
		case 0:   /* noise */
			n = (int)(lcg(&s) % 200);
			for (int i = 0; i < n; i++)
				buf[i] = (uint8_t)lcg(&s);
			malformed++;
			break;
		case 1:   /* well-formed, odd values */
			expect_id[k] = 1;
			break;
		case 2:   /* truncated after the request id */
			n = 24 + (int)(lcg(&s) % (unsigned)(n - 24));
			expect_id[k] = 1;
			malformed++;
			break;
		case 3:   /* flipped bits after the request id: may or may not decode */
			for (int f = 0; f < 3; f++)
				buf[24 + lcg(&s) % (unsigned)(n - 24)] ^= (uint8_t)(1u << (lcg(&s) % 8));
			expect_id[k] = 1;
			break;
		case 4:   /* hostile string length */
			put_be32(buf + 25, lcg(&s) % 2 ? 0x80000000u : 0x7ffffff0u);
			expect_id[k] = 1;
			malformed++;
			break;
		case 5: { /* another type on the command channel */
			struct bus_status st;
			memset(&st, 0, sizeof st);
			n = bus_encode(BUS_T_STATUS, &st, buf, sizeof buf);
			malformed++;
			break;
		}
		}
		assert_int_equal(bus_publish_raw(&bus, BUS_CH_COMMAND, buf, (uint32_t)n), EC_OK);
		while (bus_handle(&bus) == EC_OK) {
		}
		usleep(FUZZ_GAP_US);
	}
	double t0 = h_now();
	while (answers_total < N_FUZZ && h_now() - t0 < ANSWER_WAIT_S)
		pump(0.1);
	int missing_ids = 0;
	for (int k = 0; k < N_FUZZ; k++)
		if (expect_id[k] && !answered[k])
			missing_ids++;
	print_message("%d sent (%d malformed), %d answers, %d duplicate, %d known ids unanswered\n", N_FUZZ, malformed,
		      answers_total, answers_dup, missing_ids);
	assert_int_equal(waitpid(dm_pid, NULL, WNOHANG), 0);   /* still running */
	assert_int_equal(answers_dup, 0);
	assert_int_equal(missing_ids, 0);
	assert_int_equal(answers_total, N_FUZZ);
	print_message("%d answers say why a command was malformed\n", answers_malformed);
	assert_true(answers_malformed >= malformed);
	assert_int_equal(answers_serial_words, 0);
	/* the undecodable ones are counted by the daemon */
	int seen = status_seen;
	while (status_seen < seen + 2)
		pump(0.1);
	assert_true(last_status.bus_decode_errors >= malformed);
	assert_true(last_status.commands >= N_FUZZ);
}

static void test_still_serves_then_stops_fast(void **state)
{
	(void)state;
	if (!ready)
		skip();
	struct bus_command c;
	memset(&c, 0, sizeof c);
	c.request_id = ID_BASE + 5;   /* reuse a slot: cleared first */
	c.verb = BUS_CMD_GET_RESULT;
	answered[5] = 0;
	assert_int_equal(bus_publish_command(&bus, BUS_CH_COMMAND, &c), EC_OK);
	double t0 = h_now();
	while (!answered[5] && h_now() - t0 < 5)
		pump(0.05);
	assert_true(answered[5]);
	double ms, cpu_ms;
	int st = stop_measured(dm_pid, &ms, &cpu_ms);
	dm_pid = -1;
	print_message("SIGTERM: exit status %d after %.0f ms, in which a spinning thread got %.0f ms of CPU\n", st, ms,
		      cpu_ms);
	assert_int_equal(st, 0);
	assert_true(cpu_ms <= STOP_LIMIT_MS);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_fuzz_commands_all_answered),
		cmocka_unit_test(test_still_serves_then_stops_fast),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
