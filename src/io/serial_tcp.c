/*
 * serial_tcp.c — the TCP transport of serial.h: the NDI Combined API over Ethernet
 * (Polaris Vega, Lyra; port 8765 by default), a byte stream in place of the serial line.
 *
 * open() resolves "HOST[:PORT]", creates a non-blocking socket and starts the connect:
 * EC_OK when it completed at once, EC_EAGAIN while it is under way (the caller polls
 * the fd for POLLOUT and calls finish_open, and owns the connect timeout). Socket
 * options, set before the connect:
 *   TCP_NODELAY        a 10-byte BX request leaves at once (Nagle would hold it until the
 *                      previous reply's ACK, up to 40 ms with delayed ACKs)
 *   SO_KEEPALIVE       idle 2 s, interval 1 s, 3 probes: a peer that vanished without a
 *                      FIN (cable pulled, device powered off) is found in about 5 s even
 *                      when nothing is being sent
 *   TCP_USER_TIMEOUT   5 s: data unacknowledged that long ends the connection (ETIMEDOUT)
 *                      instead of the kernel's retransmission for ~15 minutes
 * The peer closing (read of 0), ECONNRESET, EPIPE, ETIMEDOUT, EHOSTUNREACH, ENETUNREACH
 * and ECONNREFUSED are EC_ENOTFOUND: the device is gone, the driver reconnects. There is
 * no line: set_baud records the rate only, a break is EC_EARG (the driver never asks).
 */
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/serial.h"

#define KEEPIDLE_S 2
#define KEEPINTVL_S 1
#define KEEPCNT 3
#define USER_TIMEOUT_MS 5000

int serial_tcp_parse_address(const char *addr, char *host, size_t hostcap, unsigned *port)
{
	if (!addr || !host || hostcap == 0 || !port)
		return EC_EARG;
	const char *h = addr, *p = NULL;
	size_t hn;
	if (addr[0] == '[') {
		const char *e = strchr(addr, ']');
		if (!e)
			return EC_EARG;
		h = addr + 1;
		hn = (size_t)(e - h);
		if (e[1] == ':')
			p = e + 2;
		else if (e[1])
			return EC_EARG;
	} else {
		const char *c = strrchr(addr, ':');
		if (c && strchr(addr, ':') != c)
			return EC_EARG; /* a bare IPv6 address: brackets needed to tell the port */
		hn = c ? (size_t)(c - addr) : strlen(addr);
		p = c ? c + 1 : NULL;
	}
	if (hn == 0 || hn >= hostcap)
		return EC_EARG;
	unsigned v = SERIAL_TCP_DEFAULT_PORT;
	if (p) {
		char *end;
		errno = 0;
		unsigned long x = strtoul(p, &end, 10);
		if (!*p || *end || errno || x < 1 || x > 65535 || *p == '-' || *p == '+')
			return EC_EARG;
		v = (unsigned)x;
	}
	memcpy(host, h, hn);
	host[hn] = '\0';
	*port = v;
	return EC_OK;
}

static int gone(int e)
{
	return e == ECONNRESET || e == EPIPE || e == ETIMEDOUT || e == EHOSTUNREACH || e == ENETUNREACH ||
	       e == ECONNREFUSED || e == ENOTCONN || e == ECONNABORTED || e == EBADF;
}

static int fail(struct serial_port *s, int e)
{
	s->last_errno = e;
	return gone(e) ? EC_ENOTFOUND : EC_ESYS;
}

static void tcp_close(struct serial_port *s)
{
	if (s && s->fd >= 0) {
		close(s->fd);
		s->fd = -1;
	}
}

static void set_options(int fd)
{
	int one = 1, idle = KEEPIDLE_S, intvl = KEEPINTVL_S, cnt = KEEPCNT;
	unsigned ut = USER_TIMEOUT_MS;
	/* best effort: a failure leaves a working, only slower-to-notice, connection */
	(void)setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
	(void)setsockopt(fd, SOL_SOCKET, SO_KEEPALIVE, &one, sizeof one);
	(void)setsockopt(fd, IPPROTO_TCP, TCP_KEEPIDLE, &idle, sizeof idle);
	(void)setsockopt(fd, IPPROTO_TCP, TCP_KEEPINTVL, &intvl, sizeof intvl);
	(void)setsockopt(fd, IPPROTO_TCP, TCP_KEEPCNT, &cnt, sizeof cnt);
	(void)setsockopt(fd, IPPROTO_TCP, TCP_USER_TIMEOUT, &ut, sizeof ut);
}

static int tcp_open(struct serial_port *s, const char *path, long baud)
{
	if (!s || !path)
		return EC_EARG;
	char host[SERIAL_PATH_MAX], port_s[8];
	unsigned port;
	if (serial_tcp_parse_address(path, host, sizeof host, &port) != EC_OK)
		return EC_EARG;
	tcp_close(s);
	snprintf(s->path, sizeof s->path, "%s", path);
	snprintf(port_s, sizeof port_s, "%u", port);
	struct addrinfo hints, *res = NULL;
	memset(&hints, 0, sizeof hints);
	hints.ai_family = AF_UNSPEC;
	hints.ai_socktype = SOCK_STREAM;
	hints.ai_flags = AI_NUMERICSERV;
	int g = getaddrinfo(host, port_s, &hints, &res);
	if (g != 0 || !res) {
		s->last_errno = g == EAI_SYSTEM ? errno : ENOENT;
		return g == EAI_SYSTEM ? EC_ESYS : EC_ENOTFOUND;
	}
	int fd = socket(res->ai_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (fd < 0) {
		int e = errno;
		freeaddrinfo(res);
		return fail(s, e);
	}
	set_options(fd);
	int rc = connect(fd, res->ai_addr, res->ai_addrlen);
	int e = errno;
	freeaddrinfo(res);
	s->fd = fd;
	s->baud = baud;
	if (rc == 0)
		return EC_OK;
	if (e == EINPROGRESS || e == EINTR)
		return EC_EAGAIN;
	tcp_close(s);
	return fail(s, e);
}

static int tcp_finish_open(struct serial_port *s)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	int err = 0;
	socklen_t len = sizeof err;
	if (getsockopt(s->fd, SOL_SOCKET, SO_ERROR, &err, &len) < 0)
		err = errno;
	if (err == EINPROGRESS || err == EALREADY)
		return EC_EAGAIN;
	if (err == 0) {
		/* SO_ERROR 0 also while the handshake is still going: ask the peer's name */
		struct sockaddr_storage ss;
		socklen_t sl = sizeof ss;
		if (getpeername(s->fd, (struct sockaddr *)&ss, &sl) == 0)
			return EC_OK;
		if (errno == ENOTCONN)
			return EC_EAGAIN;
		err = errno;
	}
	tcp_close(s);
	return fail(s, err);
}

static int tcp_set_baud(struct serial_port *s, long baud)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	s->baud = baud; /* no line: nothing to change */
	return EC_OK;
}

static long tcp_read(struct serial_port *s, void *buf, size_t cap)
{
	if (!s || s->fd < 0 || !buf)
		return EC_EARG;
	for (;;) {
		ssize_t r = recv(s->fd, buf, cap, 0);
		if (r > 0)
			return (long)r;
		if (r == 0) {
			s->last_errno = ECONNRESET; /* the peer closed the connection */
			return EC_ENOTFOUND;
		}
		if (errno == EINTR)
			continue;
		if (errno == EAGAIN || errno == EWOULDBLOCK)
			return EC_EAGAIN;
		return fail(s, errno);
	}
}

static long tcp_write(struct serial_port *s, const void *buf, size_t n)
{
	if (!s || s->fd < 0 || !buf)
		return EC_EARG;
	for (;;) {
		ssize_t w = send(s->fd, buf, n, MSG_NOSIGNAL);
		if (w >= 0)
			return w > 0 ? (long)w : EC_EAGAIN;
		if (errno == EINTR)
			continue;
		if (errno == EAGAIN || errno == EWOULDBLOCK)
			return EC_EAGAIN;
		return fail(s, errno);
	}
}

static int tcp_set_break(struct serial_port *s, int on)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	return on ? EC_EARG : EC_OK; /* ending a break that never was is harmless */
}

static int tcp_flush_input(struct serial_port *s)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	char b[512];
	for (int i = 0; i < 64; i++) { /* bounded: a babbling peer cannot hold us here */
		ssize_t r = recv(s->fd, b, sizeof b, MSG_DONTWAIT);
		if (r <= 0)
			break;
	}
	return EC_OK;
}

const struct serial_ops serial_tcp_ops = {
	"tcp",         tcp_open,  tcp_set_baud,    tcp_read, tcp_write, tcp_set_break, tcp_flush_input,
	tcp_close,     tcp_finish_open, 1,
};
