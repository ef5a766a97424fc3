/*
 * test_notify.c — our sd_notify protocol (no libsystemd) against a datagram socket
 * acting as systemd's NOTIFY_SOCKET: the exact messages, status flattening and truncation,
 * the watchdog period from WATCHDOG_USEC/WATCHDOG_PID, an abstract socket name, and the
 * no-op outside systemd.
 */
#include "ec_test.h"

#include <stddef.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/notify.h"

static int sock = -1;
static char path[108];

static int setup(void **state)
{
	(void)state;
	snprintf(path, sizeof path, "/tmp/test_notify.%d.sock", (int)getpid());
	unlink(path);
	sock = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	assert_true(sock >= 0);
	struct sockaddr_un a = {.sun_family = AF_UNIX};
	memcpy(a.sun_path, path, strlen(path) + 1);
	assert_int_equal(bind(sock, (struct sockaddr *)&a, sizeof a), 0);
	struct timeval tv = {2, 0};
	setsockopt(sock, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
	setenv("NOTIFY_SOCKET", path, 1);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	close(sock);
	unlink(path);
	unsetenv("NOTIFY_SOCKET");
	return 0;
}

static void expect(const char *want)
{
	char buf[1024];
	ssize_t n = recv(sock, buf, sizeof buf - 1, 0);
	assert_true(n > 0);
	buf[n] = 0;
	assert_string_equal(buf, want);
}

static void test_messages(void **state)
{
	(void)state;
	assert_int_equal(notify_ready("tracking, camera up"), EC_OK);
	expect("READY=1\nSTATUS=tracking, camera up");
	assert_int_equal(notify_status("tracker lost:\nno reply"), EC_OK);
	expect("STATUS=tracker lost: no reply");
	assert_int_equal(notify_watchdog(), EC_OK);
	expect("WATCHDOG=1");
	assert_int_equal(notify_reloading(), EC_OK);
	expect("RELOADING=1");
	assert_int_equal(notify_stopping("SIGTERM"), EC_OK);
	expect("STOPPING=1\nSTATUS=SIGTERM");
	char longs[600];
	memset(longs, 'x', sizeof longs - 1);
	longs[sizeof longs - 1] = 0;
	assert_int_equal(notify_status(longs), EC_OK);
	char want[300] = "STATUS=";
	memset(want + 7, 'x', 200);
	want[207] = 0;
	expect(want);
	assert_int_equal(notify_status(NULL), EC_EARG);
	assert_int_equal(notify_ready(NULL), EC_EARG);
	assert_int_equal(notify_stopping(NULL), EC_EARG);
}

static void test_send_failure(void **state)
{
	(void)state;
	setenv("NOTIFY_SOCKET", "/tmp/test_notify.nobody-listens", 1);
	assert_int_equal(notify_watchdog(), EC_ESYS);
	setenv("NOTIFY_SOCKET", path, 1);
}

/* systemd may hand out an abstract socket: '@' stands for the leading NUL */
static void test_abstract_socket(void **state)
{
	(void)state;
	char name[64];
	snprintf(name, sizeof name, "@endocal-test-notify-%d", (int)getpid());
	int s = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	assert_true(s >= 0);
	struct sockaddr_un a = {.sun_family = AF_UNIX};
	memcpy(a.sun_path + 1, name + 1, strlen(name) - 1);
	assert_int_equal(bind(s, (struct sockaddr *)&a, (socklen_t)(offsetof(struct sockaddr_un, sun_path) + strlen(name))), 0);
	setenv("NOTIFY_SOCKET", name, 1);
	assert_int_equal(notify_status("abstract"), EC_OK);
	char buf[64];
	ssize_t n = recv(s, buf, sizeof buf - 1, MSG_DONTWAIT);
	assert_true(n > 0);
	buf[n] = 0;
	assert_string_equal(buf, "STATUS=abstract");
	close(s);
	setenv("NOTIFY_SOCKET", "relative/path", 1);   /* neither form: refused, not sent somewhere */
	assert_int_equal(notify_watchdog(), EC_ESYS);
	setenv("NOTIFY_SOCKET", path, 1);
}

static void test_outside_systemd(void **state)
{
	(void)state;
	unsetenv("NOTIFY_SOCKET");
	assert_int_equal(notify_ready("x"), EC_ENOTFOUND);
	assert_int_equal(notify_watchdog(), EC_ENOTFOUND);
}

static void test_watchdog_period(void **state)
{
	(void)state;
	unsetenv("WATCHDOG_USEC");
	unsetenv("WATCHDOG_PID");
	assert_int_equal(notify_watchdog_period_ns(), 0);
	setenv("WATCHDOG_USEC", "3000000", 1);
	assert_int_equal(notify_watchdog_period_ns(), 1500000000LL);
	char pid[32];
	snprintf(pid, sizeof pid, "%d", (int)getpid());
	setenv("WATCHDOG_PID", pid, 1);
	assert_int_equal(notify_watchdog_period_ns(), 1500000000LL);
	setenv("WATCHDOG_PID", "1", 1);   /* meant for another process */
	assert_int_equal(notify_watchdog_period_ns(), 0);
	setenv("WATCHDOG_PID", pid, 1);
	setenv("WATCHDOG_USEC", "bogus", 1);
	assert_int_equal(notify_watchdog_period_ns(), 0);
	unsetenv("WATCHDOG_USEC");
	unsetenv("WATCHDOG_PID");
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_messages),
		cmocka_unit_test(test_send_failure),
		cmocka_unit_test(test_abstract_socket),
		cmocka_unit_test(test_outside_systemd),
		cmocka_unit_test(test_watchdog_period),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
