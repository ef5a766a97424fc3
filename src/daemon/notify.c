/*
 * notify.c — the sd_notify protocol (notify.h), spoken directly: one datagram on an
 * AF_UNIX socket to $NOTIFY_SOCKET (a path, or '@' + an abstract name), and the watchdog
 * period from $WATCHDOG_USEC / $WATCHDOG_PID. systemd documents this protocol as stable
 * and meant to be implemented without libsystemd (sd_notify(3), "Notes"); linking
 * libsystemd for these two calls mapped seven shared libraries into the daemon (libsystemd,
 * libcap, libgcrypt, libgpg-error, liblz4, liblzma, libzstd: docs/architecture.md,
 * "Shared libraries").
 *
 * Messages are built on the stack (no allocation: WATCHDOG=1 is sent from the real-time
 * loop); each one opens a datagram socket, sends without blocking, and closes it, as
 * libsystemd's sd_notify does.
 */
#include "endocal/notify.h"
#include "endocal/ec.h"

#include <errno.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#define STATUS_MAX 200

static int send_msg(const char *msg)
{
	const char *at = getenv("NOTIFY_SOCKET");
	if (!at || !at[0])
		return EC_ENOTFOUND;
	struct sockaddr_un a = {.sun_family = AF_UNIX};
	size_t len = strlen(at);
	if ((at[0] != '/' && at[0] != '@') || len >= sizeof a.sun_path) {
		errno = EINVAL;
		return EC_ESYS;
	}
	memcpy(a.sun_path, at, len);
	if (at[0] == '@')
		a.sun_path[0] = '\0';   /* abstract name: no terminating NUL, the length says */
	socklen_t alen = (socklen_t)(offsetof(struct sockaddr_un, sun_path) + len + (at[0] == '/'));
	int fd = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
	if (fd < 0)
		return EC_ESYS;
	ssize_t n = sendto(fd, msg, strlen(msg), MSG_NOSIGNAL, (struct sockaddr *)&a, alen);
	int e = errno;
	close(fd);
	if (n < 0) {
		errno = e;
		return EC_ESYS;
	}
	return EC_OK;
}

/* a whole unsigned decimal number; 0 on success */
static int parse_u64(const char *s, uint64_t *v)
{
	if (!s || !s[0])
		return -1;
	uint64_t x = 0;
	for (; *s; s++) {
		if (*s < '0' || *s > '9' || x > (UINT64_MAX - 9) / 10)
			return -1;
		x = x * 10 + (uint64_t)(*s - '0');
	}
	*v = x;
	return 0;
}

/* "PREFIXSTATUS=line" with newlines flattened, into buf */
static void with_status(char *buf, size_t cap, const char *prefix, const char *status)
{
	int n = snprintf(buf, cap, "%sSTATUS=", prefix);
	size_t at = n > 0 ? (size_t)n : 0;
	for (size_t i = 0; status[i] && i < STATUS_MAX && at + 1 < cap; i++)
		buf[at++] = status[i] == '\n' || status[i] == '\r' ? ' ' : status[i];
	buf[at] = '\0';
}

int notify_ready(const char *status)
{
	if (!status)
		return EC_EARG;
	char buf[STATUS_MAX + 32];
	with_status(buf, sizeof buf, "READY=1\n", status);
	return send_msg(buf);
}

int notify_status(const char *status)
{
	if (!status)
		return EC_EARG;
	char buf[STATUS_MAX + 32];
	with_status(buf, sizeof buf, "", status);
	return send_msg(buf);
}

int notify_watchdog(void) { return send_msg("WATCHDOG=1"); }

int notify_reloading(void) { return send_msg("RELOADING=1"); }

int notify_stopping(const char *status)
{
	if (!status)
		return EC_EARG;
	char buf[STATUS_MAX + 32];
	with_status(buf, sizeof buf, "STOPPING=1\n", status);
	return send_msg(buf);
}

int64_t notify_watchdog_period_ns(void)
{
	uint64_t usec = 0, pid = 0;
	if (parse_u64(getenv("WATCHDOG_USEC"), &usec) != 0 || usec == 0 || usec > INT64_MAX / 1000)
		return 0;
	/* WATCHDOG_PID, when set, names the process the watchdog is meant for */
	const char *p = getenv("WATCHDOG_PID");
	if (p && (parse_u64(p, &pid) != 0 || pid != (uint64_t)getpid()))
		return 0;
	return (int64_t)(usec * 1000 / 2);
}
