/* test_session_lcmlog.c — the daemon's collection from an LCM event log: logs are written
 * with liblcm's own writer (lcm_eventlog_write_event, reached through the module under
 * test, which is the one file including <lcm/eventlog.h>), then read back: the collection
 * bit for bit and in index order, other channels and uncollected pairs skipped, the last
 * collection when one restarts, and every refusal (missing pair, late start, undecodable
 * event, nothing collected, no file) with its reason and *out untouched. */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "../src/io/session_lcmlog.c"

static struct ec_session sess, guard;
static char path[64];

static int setup(void **state)
{
	(void)state;
	strcpy(path, "/tmp/test_session_lcmlog.XXXXXX");
	int fd = mkstemp(path);
	if (fd < 0)
		return -1;
	close(fd);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	return unlink(path);
}

struct w {
	lcm_eventlog_t *log;
	int64_t n;
};

static void w_open(struct w *w)
{
	w->log = lcm_eventlog_create(path, "w");
	assert_non_null(w->log);
	w->n = 0;
}

static void w_raw(struct w *w, const char *channel, const void *data, int len)
{
	lcm_eventlog_event_t e = {w->n, 1000 * w->n, (int32_t)strlen(channel), len, (char *)channel, (void *)data};
	w->n++;
	assert_int_equal(lcm_eventlog_write_event(w->log, &e), 0);
}

/* a pair whose values tell its index: k-th of its collection, collected index c */
static void w_pair(struct w *w, const char *channel, int k, int c)
{
	struct bus_pose_pair m = {0};
	m.utime = 1700000000000000 + k;
	m.t_mono_ns = 5000000000 + 33333333LL * k;
	m.sequence = k;
	m.latency_ns = 1234567;
	m.H = (struct ec_pose){{cos(0.01 * k), sin(0.01 * k), 0, 0}, {1.0 / 3 + k, 2, 3}};
	m.E = (struct ec_pose){{1, 0, 0, 0}, {4, 5, 6.1 * k}};
	m.collected = c;
	uint8_t buf[BUS_MSG_MAX];
	int n = bus_encode(BUS_T_PAIR, &m, buf, sizeof buf);
	assert_true(n > 0);
	w_raw(w, channel, buf, n);
}

static void check_pair(const struct ec_pair *p, int k)
{
	assert_true(p->t_ns == 5000000000 + 33333333LL * k - 1234567);
	assert_true(p->H.q.w == cos(0.01 * k) && p->H.q.x == sin(0.01 * k));   /* bit for bit */
	assert_true(p->H.t.x == 1.0 / 3 + k && p->E.t.z == 6.1 * k);
}

static void test_collection_in_order_others_skipped(void **state)
{
	(void)state;
	struct w w;
	w_open(&w);
	w_pair(&w, "ENDOCAL_PAIR", 100, -1);   /* before the collection */
	for (int k = 0; k < 40; k++) {
		w_pair(&w, "ENDOCAL_PAIR", k, k);
		w_raw(&w, "ENDOCAL_STATUS", "x", 1);   /* another channel: not decoded */
		if (k % 10 == 0)
			w_pair(&w, "ENDOCAL_PAIR", 200 + k, -1);   /* between two collected ones */
	}
	lcm_eventlog_destroy(w.log);
	struct session_lcmlog_stats st;
	struct session_error err;
	assert_int_equal(session_lcmlog_read(path, NULL, &sess, &st, &err), EC_OK);
	assert_int_equal(sess.n, 40);
	for (int k = 0; k < 40; k++)
		check_pair(&sess.pair[k], k);
	assert_int_equal(st.events, 1 + 40 * 2 + 4);
	assert_int_equal(st.on_channel, 1 + 40 + 4);
	assert_int_equal(st.not_collected, 5);
	assert_int_equal(st.collections, 1);
	/* the same pairs on another channel name */
	assert_int_equal(session_lcmlog_read(path, "ENDOCAL_STATUS", &sess, NULL, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "is not an endocal.pose_pair: message too short (truncated) (at byte 0 of 1)"));
}

static void test_last_collection_wins(void **state)
{
	(void)state;
	struct w w;
	w_open(&w);
	for (int k = 0; k < 10; k++)
		w_pair(&w, "ENDOCAL_PAIR", 50 + k, k);
	for (int k = 0; k < 7; k++)   /* cleared and collected again */
		w_pair(&w, "ENDOCAL_PAIR", k, k);
	lcm_eventlog_destroy(w.log);
	struct session_lcmlog_stats st;
	assert_int_equal(session_lcmlog_read(path, "ENDOCAL_PAIR", &sess, &st, NULL), EC_OK);
	assert_int_equal(sess.n, 7);
	check_pair(&sess.pair[6], 6);
	assert_int_equal(st.collections, 2);
}

/* every refusal leaves *out as it was */
static void expect_refused(int code, const char *channel, const char *want)
{
	memset(&guard, 0x5a, sizeof guard);
	memcpy(&sess, &guard, sizeof sess);
	struct session_error err;
	assert_int_equal(session_lcmlog_read(path, channel, &sess, NULL, &err), code);
	assert_memory_equal(&sess, &guard, sizeof sess);
	if (!strstr(err.msg, want))
		fail_msg("message '%s' lacks '%s'", err.msg, want);
	assert_string_equal(err.file, path);
}

static void test_refusals(void **state)
{
	(void)state;
	struct w w;
	/* a pair of the collection missing */
	w_open(&w);
	for (int k = 0; k < 10; k++)
		if (k != 4)
			w_pair(&w, "ENDOCAL_PAIR", k, k);
	lcm_eventlog_destroy(w.log);
	expect_refused(EC_EPARSE, NULL, "event 4: collection index 5 where 4 was expected");
	/* the recording started after the collection */
	w_open(&w);
	for (int k = 3; k < 10; k++)
		w_pair(&w, "ENDOCAL_PAIR", k, k);
	lcm_eventlog_destroy(w.log);
	expect_refused(EC_EPARSE, NULL, "collection index 3 without index 0 before it");
	/* a truncated pair: the decoder's reason and offset */
	w_open(&w);
	w_pair(&w, "ENDOCAL_PAIR", 0, 0);
	uint8_t buf[BUS_MSG_MAX];
	struct bus_pose_pair m = {0};
	int n = bus_encode(BUS_T_PAIR, &m, buf, sizeof buf);
	w_raw(&w, "ENDOCAL_PAIR", buf, n - 2);
	lcm_eventlog_destroy(w.log);
	expect_refused(EC_EPARSE, NULL, "event 1 on ENDOCAL_PAIR is not an endocal.pose_pair: message too short");
	/* nothing collected */
	w_open(&w);
	w_pair(&w, "ENDOCAL_PAIR", 0, -1);
	w_raw(&w, "OTHER", "abc", 3);
	lcm_eventlog_destroy(w.log);
	expect_refused(EC_ENOTFOUND, NULL, "no pair of a collection on ENDOCAL_PAIR (2 events, 1 on the channel, 1 outside");
	/* not an LCM log at all: no event, so nothing collected */
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs("t,hx,hy\n1,2,3\n", f);
	fclose(f);
	expect_refused(EC_ENOTFOUND, NULL, "0 events");
	/* no such file */
	struct session_error err;
	assert_int_equal(session_lcmlog_read("/nonexistent/x.lcmlog", NULL, &sess, NULL, &err), EC_ESYS);
	assert_non_null(strstr(err.msg, "No such file"));
	assert_int_equal(session_lcmlog_read(NULL, NULL, &sess, NULL, &err), EC_EARG);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_collection_in_order_others_skipped),
		cmocka_unit_test(test_last_collection_wins),
		cmocka_unit_test(test_refusals),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
