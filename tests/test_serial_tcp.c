/* test_serial_tcp.c — the TCP transport of serial.h on real loopback sockets: address
 * parsing (default port, IPv6 brackets, every refusal), a non-blocking connect finished
 * by finish_open, bytes both ways, the socket options set, no break, a refused connect
 * and a peer that closes (EC_ENOTFOUND: the driver reconnects). */
#include "ec_test.h"

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/serial.h"

static void test_parse_address(void **state)
{
	(void)state;
	char host[64];
	unsigned port = 1;
	assert_int_equal(serial_tcp_parse_address("192.168.1.20", host, sizeof host, &port), EC_OK);
	assert_string_equal(host, "192.168.1.20");
	assert_int_equal(port, SERIAL_TCP_DEFAULT_PORT);
	assert_int_equal(serial_tcp_parse_address("vega.local:9000", host, sizeof host, &port), EC_OK);
	assert_string_equal(host, "vega.local");
	assert_int_equal(port, 9000);
	assert_int_equal(serial_tcp_parse_address("[::1]:8766", host, sizeof host, &port), EC_OK);
	assert_string_equal(host, "::1");
	assert_int_equal(port, 8766);
	assert_int_equal(serial_tcp_parse_address("[fe80::1]", host, sizeof host, &port), EC_OK);
	assert_int_equal(port, SERIAL_TCP_DEFAULT_PORT);
	static const char *const bad[] = {"", ":8765", "host:", "host:0", "host:65536", "host:12x", "host:-1",
					  "host:+1", "::1", "[::1", "[::1]x", "[]:1"};
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		port = 77;
		assert_int_equal(serial_tcp_parse_address(bad[i], host, sizeof host, &port), EC_EARG);
		assert_int_equal(port, 77); /* untouched */
	}
	assert_int_equal(serial_tcp_parse_address("averylonghostname", host, 8, &port), EC_EARG);
	assert_int_equal(serial_tcp_parse_address(NULL, host, sizeof host, &port), EC_EARG);
	assert_int_equal(serial_ops_by_name("tcp"), &serial_tcp_ops);
	assert_int_equal(serial_tcp_ops.no_line, 1);
	assert_int_equal(serial_sp_ops.no_line, 0);
	assert_null(serial_sp_ops.finish_open);
}

/* A listening socket on 127.0.0.1, port chosen by the kernel. */
static int listener(unsigned *port)
{
	int fd = socket(AF_INET, SOCK_STREAM, 0);
	assert_true(fd >= 0);
	struct sockaddr_in a;
	memset(&a, 0, sizeof a);
	a.sin_family = AF_INET;
	a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
	assert_int_equal(bind(fd, (struct sockaddr *)&a, sizeof a), 0);
	assert_int_equal(listen(fd, 1), 0);
	socklen_t l = sizeof a;
	assert_int_equal(getsockname(fd, (struct sockaddr *)&a, &l), 0);
	*port = ntohs(a.sin_port);
	return fd;
}

/* Opens s on 127.0.0.1:port and finishes the connect (poll POLLOUT, finish_open). */
static void connect_to(struct serial_port *s, unsigned port)
{
	char addr[32];
	snprintf(addr, sizeof addr, "127.0.0.1:%u", port);
	serial_port_init(s, &serial_tcp_ops);
	int rc = s->ops->open(s, addr, 115200);
	assert_true(rc == EC_OK || rc == EC_EAGAIN);
	assert_true(s->fd >= 0);
	for (int i = 0; rc == EC_EAGAIN && i < 100; i++) {
		struct pollfd p = {s->fd, POLLOUT, 0};
		poll(&p, 1, 50);
		rc = s->ops->finish_open(s);
	}
	assert_int_equal(rc, EC_OK);
}

static long read_some(struct serial_port *s, void *buf, size_t cap)
{
	long r = EC_EAGAIN;
	for (int i = 0; r == EC_EAGAIN && i < 100; i++) {
		struct pollfd p = {s->fd, POLLIN, 0};
		poll(&p, 1, 50);
		r = s->ops->read(s, buf, cap);
	}
	return r;
}

static void test_connect_exchange_close(void **state)
{
	(void)state;
	unsigned port;
	int lfd = listener(&port);
	struct serial_port s;
	connect_to(&s, port);
	int peer = accept(lfd, NULL, NULL);
	assert_true(peer >= 0);

	int v = 0;
	socklen_t l = sizeof v;
	assert_int_equal(getsockopt(s.fd, IPPROTO_TCP, TCP_NODELAY, &v, &l), 0);
	assert_int_equal(v, 1);
	assert_int_equal(getsockopt(s.fd, SOL_SOCKET, SO_KEEPALIVE, &v, &l), 0);
	assert_int_equal(v, 1);
	assert_int_equal(getsockopt(s.fd, IPPROTO_TCP, TCP_KEEPIDLE, &v, &l), 0);
	assert_int_equal(v, 2);
	unsigned ut = 0;
	l = sizeof ut;
	assert_int_equal(getsockopt(s.fd, IPPROTO_TCP, TCP_USER_TIMEOUT, &ut, &l), 0);
	assert_int_equal(ut, 5000);

	char buf[64];
	assert_int_equal(s.ops->read(&s, buf, sizeof buf), EC_EAGAIN); /* nothing yet, no wait */
	assert_int_equal(s.ops->write(&s, "INIT:E3A5\r", 10), 10);
	assert_int_equal(read(peer, buf, sizeof buf), 10);
	assert_memory_equal(buf, "INIT:E3A5\r", 10);
	assert_int_equal(write(peer, "OKAYA896\r", 9), 9);
	assert_int_equal(read_some(&s, buf, sizeof buf), 9);
	assert_memory_equal(buf, "OKAYA896\r", 9);

	/* no line: a rate is only recorded, a break refused, ending one harmless */
	assert_int_equal(s.ops->set_baud(&s, 921600), EC_OK);
	assert_int_equal(s.baud, 921600);
	assert_int_equal(s.ops->set_break(&s, 1), EC_EARG);
	assert_int_equal(s.ops->set_break(&s, 0), EC_OK);
	assert_int_equal(write(peer, "junk", 4), 4);
	usleep(20000);
	assert_int_equal(s.ops->flush_input(&s), EC_OK);
	assert_int_equal(s.ops->read(&s, buf, sizeof buf), EC_EAGAIN);

	close(peer); /* the device closes: the port is gone */
	assert_int_equal(read_some(&s, buf, sizeof buf), EC_ENOTFOUND);
	s.ops->close(&s);
	assert_int_equal(s.fd, -1);
	s.ops->close(&s); /* harmless twice */
	assert_int_equal(s.ops->read(&s, buf, sizeof buf), EC_EARG);
	close(lfd);
}

static void test_refused(void **state)
{
	(void)state;
	unsigned port;
	int lfd = listener(&port);
	close(lfd); /* nobody listens there now */
	char addr[32];
	snprintf(addr, sizeof addr, "127.0.0.1:%u", port);
	struct serial_port s;
	serial_port_init(&s, &serial_tcp_ops);
	int rc = s.ops->open(&s, addr, 0);
	for (int i = 0; rc == EC_EAGAIN && i < 100; i++) {
		struct pollfd p = {s.fd, POLLOUT, 0};
		poll(&p, 1, 50);
		rc = s.ops->finish_open(&s);
	}
	assert_int_equal(rc, EC_ENOTFOUND);
	assert_int_equal(s.last_errno, ECONNREFUSED);
	assert_int_equal(s.fd, -1); /* closed on failure */
	assert_int_equal(s.ops->open(&s, "no-port:", 0), EC_EARG);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_parse_address),
		cmocka_unit_test(test_connect_exchange_close),
		cmocka_unit_test(test_refused),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
