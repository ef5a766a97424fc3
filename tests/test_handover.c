/*
 * test_handover.c — the loop-to-worker hand-over (handover.h) with real threads and its
 * real eventfd: a submitted job runs once in the worker thread and its result comes
 * back through take while the eventfd is readable exactly while a result waits; a
 * second submit is refused while one runs or waits; cancel sets the flag the job sees
 * and the finish hook is told, under the lock; a committed job refuses the cancel; a
 * cancel before the commit makes the commit fail; stop cancels a running job and joins;
 * submit clears the previous job's cancel; thread_init runs in the worker thread before
 * any job; every call on a worker never started, and every NULL, gives its return code
 * with the out-parameter untouched.
 */
#include "ec_test.h"

#include <poll.h>
#include <stdatomic.h>
#include <string.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/handover.h"

#define WAIT_MS 10000   /* a job that does not end in this long is a hang, not load */

enum mode { DOUBLE, SPIN_UNTIL_CANCEL, COMMIT_THEN_GATE, WAIT_CANCEL_THEN_COMMIT };

struct ctx {
	struct handover ho;
	enum mode mode;
	int req, res;                  /* the request and result buffers the hand-over guards */
	atomic_int running, gate;
	int runs, finishes, finish_cancelled, flag_at_start, commit_rc, saw_flag;
	long init_tid, run_tid, inits_before_run;
	int inits;
};

static struct ctx c;

static long tid(void) { return (long)syscall(SYS_gettid); }

static int readable(int fd, int ms)
{
	struct pollfd p = {fd, POLLIN, 0};
	return poll(&p, 1, ms) == 1;
}

/* waits for *flag to become non-zero, up to WAIT_MS; returns whether it did */
static int wait_flag(atomic_int *flag)
{
	for (int i = 0; i < WAIT_MS; i++) {
		if (atomic_load(flag))
			return 1;
		usleep(1000);
	}
	return 0;
}

static void run(void *arg)
{
	struct ctx *x = arg;
	x->runs++;
	x->run_tid = tid();
	x->inits_before_run = x->inits;
	x->flag_at_start = atomic_load(&x->ho.cancel_flag);
	atomic_store(&x->running, 1);
	switch (x->mode) {
	case DOUBLE:
		x->res = 2 * x->req;
		break;
	case SPIN_UNTIL_CANCEL:
		x->saw_flag = wait_flag(&x->ho.cancel_flag);
		break;
	case COMMIT_THEN_GATE:
		x->commit_rc = handover_commit(&x->ho);
		atomic_store(&x->running, 2);
		wait_flag(&x->gate);
		break;
	case WAIT_CANCEL_THEN_COMMIT:
		x->saw_flag = wait_flag(&x->ho.cancel_flag);
		x->commit_rc = handover_commit(&x->ho);
		break;
	}
}

static void finish(void *arg, int cancelled)
{
	struct ctx *x = arg;
	x->finishes++;
	x->finish_cancelled = cancelled;
}

static void thread_init(void *arg)
{
	struct ctx *x = arg;
	x->inits++;
	x->init_tid = tid();
}

static int setup(void **state)
{
	(void)state;
	memset(&c, 0, sizeof c);
	const struct handover_job job = {.run = run, .finish = finish, .thread_init = thread_init, .ctx = &c};
	return handover_start(&c.ho, &job) == EC_OK ? 0 : -1;
}

static int teardown(void **state)
{
	(void)state;
	atomic_store(&c.gate, 1);
	handover_stop(&c.ho);
	return 0;
}

/* submits in mode and waits until the job runs */
static void submit(enum mode mode)
{
	c.mode = mode;
	atomic_store(&c.running, 0);
	assert_int_equal(handover_submit(&c.ho), EC_OK);
	assert_true(wait_flag(&c.running));
}

static void take(void)
{
	assert_true(readable(handover_fd(&c.ho), WAIT_MS));
	int out = -1;
	assert_int_equal(handover_take(&c.ho, &out, &c.res, sizeof out), EC_OK);
	assert_int_equal(out, c.res);
	assert_false(readable(handover_fd(&c.ho), 0));
}

static void test_round_trip(void **state)
{
	(void)state;
	assert_true(handover_fd(&c.ho) >= 0);
	assert_false(readable(handover_fd(&c.ho), 50));
	assert_true(handover_idle(&c.ho));
	assert_false(handover_busy(&c.ho));
	for (int k = 1; k <= 3; k++) {
		c.req = 21 * k;
		c.mode = DOUBLE;
		assert_int_equal(handover_submit(&c.ho), EC_OK);
		assert_false(handover_idle(&c.ho));   /* running or done: the buffers are not the loop's */
		assert_true(readable(handover_fd(&c.ho), WAIT_MS));
		assert_false(handover_busy(&c.ho));
		assert_false(handover_idle(&c.ho));
		assert_int_equal(handover_submit(&c.ho), EC_ESTATE);   /* the result waits */
		int out = -1;
		assert_int_equal(handover_take(&c.ho, &out, &c.res, sizeof out), EC_OK);
		assert_int_equal(out, 42 * k);
		assert_false(readable(handover_fd(&c.ho), 0));
		assert_true(handover_idle(&c.ho));
		out = -7;
		assert_int_equal(handover_take(&c.ho, &out, &c.res, sizeof out), EC_EAGAIN);
		assert_int_equal(out, -7);   /* untouched */
	}
	assert_int_equal(c.runs, 3);
	assert_int_equal(c.finishes, 3);
	assert_int_equal(c.finish_cancelled, 0);
	assert_int_equal(handover_cancel(&c.ho), EC_ESTATE);   /* nothing runs */
}

static void test_cancel_running(void **state)
{
	(void)state;
	submit(SPIN_UNTIL_CANCEL);
	assert_true(handover_busy(&c.ho));
	assert_int_equal(handover_submit(&c.ho), EC_ESTATE);   /* one at a time */
	assert_int_equal(handover_cancel(&c.ho), EC_OK);
	take();
	assert_int_equal(c.saw_flag, 1);
	assert_int_equal(c.finish_cancelled, 1);
	/* the next job starts uncancelled */
	submit(DOUBLE);
	take();
	assert_int_equal(c.flag_at_start, 0);
	assert_int_equal(c.finish_cancelled, 0);
}

static void test_commit_refuses_cancel(void **state)
{
	(void)state;
	submit(COMMIT_THEN_GATE);
	for (int i = 0; i < WAIT_MS && atomic_load(&c.running) != 2; i++)
		usleep(1000);
	assert_int_equal(c.commit_rc, EC_OK);
	assert_int_equal(handover_cancel(&c.ho), EC_ESTATE);   /* too late: it is being saved */
	assert_int_equal(atomic_load(&c.ho.cancel_flag), 0);
	atomic_store(&c.gate, 1);
	take();
	assert_int_equal(c.finish_cancelled, 0);
}

static void test_cancel_before_commit(void **state)
{
	(void)state;
	submit(WAIT_CANCEL_THEN_COMMIT);
	assert_int_equal(handover_cancel(&c.ho), EC_OK);
	take();
	assert_int_equal(c.saw_flag, 1);
	assert_int_equal(c.commit_rc, EC_ESTATE);
	assert_int_equal(c.finish_cancelled, 1);
}

static void test_stop_cancels_running(void **state)
{
	(void)state;
	submit(SPIN_UNTIL_CANCEL);
	struct timespec a, b;
	clock_gettime(CLOCK_MONOTONIC, &a);
	handover_stop(&c.ho);
	clock_gettime(CLOCK_MONOTONIC, &b);
	assert_int_equal(c.saw_flag, 1);   /* the job ended on the flag, not on its timeout */
	assert_true((b.tv_sec - a.tv_sec) * 1000 + (b.tv_nsec - a.tv_nsec) / 1000000 < WAIT_MS / 2);
	assert_int_equal(handover_fd(&c.ho), -1);
	assert_false(handover_idle(&c.ho));
	assert_int_equal(handover_submit(&c.ho), EC_EARG);
	handover_stop(&c.ho);   /* twice is harmless */
}

static void test_thread_init(void **state)
{
	(void)state;
	submit(DOUBLE);
	take();
	assert_int_equal(c.inits, 1);
	assert_int_equal(c.inits_before_run, 1);
	assert_true(c.init_tid == c.run_tid);
	assert_true(c.init_tid != tid());
}

static void test_never_started_and_arguments(void **state)
{
	(void)state;
	static struct handover idle;   /* never started */
	int out = -7, res = 1;
	assert_int_equal(handover_fd(&idle), -1);
	assert_int_equal(handover_fd(NULL), -1);
	assert_false(handover_idle(&idle));
	assert_false(handover_busy(&idle));
	assert_false(handover_idle(NULL));
	assert_int_equal(handover_submit(&idle), EC_EARG);
	assert_int_equal(handover_submit(NULL), EC_EARG);
	assert_int_equal(handover_cancel(&idle), EC_EARG);
	assert_int_equal(handover_cancel(NULL), EC_EARG);
	assert_int_equal(handover_commit(NULL), EC_EARG);
	assert_int_equal(handover_take(&idle, &out, &res, sizeof out), EC_EAGAIN);
	assert_int_equal(handover_take(&c.ho, NULL, &res, sizeof out), EC_EARG);
	assert_int_equal(handover_take(&c.ho, &out, NULL, sizeof out), EC_EARG);
	assert_int_equal(handover_take(NULL, &out, &res, sizeof out), EC_EARG);
	assert_int_equal(out, -7);
	handover_stop(&idle);
	handover_stop(NULL);
	struct handover_job no_run = {.finish = finish, .ctx = &c};
	assert_int_equal(handover_start(&idle, NULL), EC_EARG);
	assert_int_equal(handover_start(&idle, &no_run), EC_EARG);
	assert_int_equal(handover_start(NULL, &no_run), EC_EARG);
	assert_int_equal(handover_fd(&idle), -1);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_round_trip, setup, teardown),
		cmocka_unit_test_setup_teardown(test_cancel_running, setup, teardown),
		cmocka_unit_test_setup_teardown(test_commit_refuses_cancel, setup, teardown),
		cmocka_unit_test_setup_teardown(test_cancel_before_commit, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stop_cancels_running, setup, teardown),
		cmocka_unit_test_setup_teardown(test_thread_init, setup, teardown),
		cmocka_unit_test_setup_teardown(test_never_started_and_arguments, setup, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
