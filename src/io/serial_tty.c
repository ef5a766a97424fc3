/*
 * serial_tty.c — the termios transport of serial.h, on a plain file descriptor, for
 * pseudo-terminals (tests, the emulator) and any tty libserialport will not open.
 * Also the transport-neutral helpers of serial.h (init, lookup by name).
 *
 * The port is opened O_NONBLOCK and raw (cfmakeraw, CLOCAL, VMIN = 1, VTIME = 0), so a
 * read never waits and an empty queue is EAGAIN, not EOF. A pty has no break: the break start is announced by SIGUSR1 to
 * break_pid (docs/tracker.md), and TIOCSBRK failing on it is not an error then. A pty
 * whose master closed reads as EOF or EIO: both mean the device vanished.
 */
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <string.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/serial.h"

static const struct {
	long baud;
	speed_t code;
} tty_speeds[] = {
	{9600, B9600},     {19200, B19200},   {38400, B38400},   {57600, B57600},
	{115200, B115200}, {230400, B230400}, {460800, B460800}, {921600, B921600},
};

static int speed_of(long baud, speed_t *out)
{
	for (size_t i = 0; i < sizeof tty_speeds / sizeof tty_speeds[0]; i++)
		if (tty_speeds[i].baud == baud) {
			*out = tty_speeds[i].code;
			return 1;
		}
	return 0;
}

int serial_tty_baud_supported(long baud)
{
	speed_t s;
	return speed_of(baud, &s);
}

void serial_port_init(struct serial_port *s, const struct serial_ops *ops)
{
	if (!s)
		return;
	memset(s, 0, sizeof *s);
	s->ops = ops;
	s->fd = -1;
}

const struct serial_ops *serial_ops_by_name(const char *name)
{
	if (!name)
		return NULL;
	if (!strcmp(name, "serialport"))
		return &serial_sp_ops;
	if (!strcmp(name, "tty"))
		return &serial_tty_ops;
	if (!strcmp(name, "tcp"))
		return &serial_tcp_ops;
	return NULL;
}

static int gone(int e)
{
	return e == EIO || e == ENXIO || e == ENODEV || e == ENOENT || e == EBADF;
}

static int fail(struct serial_port *s, int e)
{
	s->last_errno = e;
	return gone(e) ? EC_ENOTFOUND : EC_ESYS;
}

static int tty_set_baud(struct serial_port *s, long baud)
{
	speed_t sp;
	struct termios t;
	if (!s || s->fd < 0 || !speed_of(baud, &sp))
		return EC_EARG;
	if (tcgetattr(s->fd, &t) < 0)
		return fail(s, errno);
	cfsetispeed(&t, sp);
	cfsetospeed(&t, sp);
	if (tcsetattr(s->fd, TCSANOW, &t) < 0)
		return fail(s, errno);
	s->baud = baud;
	return EC_OK;
}

static int tty_open(struct serial_port *s, const char *path, long baud)
{
	speed_t sp;
	if (!s || !path || strlen(path) >= SERIAL_PATH_MAX || !speed_of(baud, &sp))
		return EC_EARG;
	int fd = open(path, O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
	if (fd < 0)
		return errno == ENOENT ? (s->last_errno = errno, EC_ENOTFOUND) : fail(s, errno);
	struct termios t;
	if (tcgetattr(fd, &t) < 0) {
		int e = errno;
		close(fd);
		return fail(s, e);
	}
	cfmakeraw(&t);
	t.c_cflag |= CLOCAL | CREAD;
	t.c_cflag &= ~(tcflag_t)(CSTOPB | PARENB | CRTSCTS);
	/* VMIN 1: with O_NONBLOCK an empty queue reads as EAGAIN; 0 then means hang-up
	 * (VMIN 0 would make an empty queue read as 0 too) */
	t.c_cc[VMIN] = 1;
	t.c_cc[VTIME] = 0;
	cfsetispeed(&t, sp);
	cfsetospeed(&t, sp);
	if (tcsetattr(fd, TCSANOW, &t) < 0) {
		int e = errno;
		close(fd);
		return fail(s, e);
	}
	tcflush(fd, TCIOFLUSH);
	s->fd = fd;
	s->baud = baud;
	if (path != s->path)
		strcpy(s->path, path);
	return EC_OK;
}

static long tty_read(struct serial_port *s, void *buf, size_t cap)
{
	if (!s || s->fd < 0 || !buf)
		return EC_EARG;
	for (;;) {
		ssize_t r = read(s->fd, buf, cap);
		if (r > 0)
			return (long)r;
		if (r == 0) { /* hung up */
			s->last_errno = EIO;
			return cap ? EC_ENOTFOUND : 0;
		}
		if (errno == EINTR)
			continue;
		if (errno == EAGAIN || errno == EWOULDBLOCK)
			return EC_EAGAIN;
		return fail(s, errno);
	}
}

static long tty_write(struct serial_port *s, const void *buf, size_t n)
{
	if (!s || s->fd < 0 || !buf)
		return EC_EARG;
	for (;;) {
		ssize_t r = write(s->fd, buf, n);
		if (r >= 0)
			return r > 0 ? (long)r : EC_EAGAIN;
		if (errno == EINTR)
			continue;
		if (errno == EAGAIN || errno == EWOULDBLOCK)
			return EC_EAGAIN;
		return fail(s, errno);
	}
}

static int tty_set_break(struct serial_port *s, int on)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	if (on && s->break_pid > 0)
		kill((pid_t)s->break_pid, SIGUSR1); /* the emulator's break side channel */
	if (ioctl(s->fd, on ? TIOCSBRK : TIOCCBRK) < 0) {
		if (s->break_pid > 0 && (errno == EINVAL || errno == ENOTTY || errno == EIO))
			return EC_OK;
		return fail(s, errno);
	}
	return EC_OK;
}

static int tty_flush_input(struct serial_port *s)
{
	if (!s || s->fd < 0)
		return EC_EARG;
	if (tcflush(s->fd, TCIFLUSH) < 0)
		return fail(s, errno);
	return EC_OK;
}

static void tty_close(struct serial_port *s)
{
	if (!s || s->fd < 0)
		return;
	close(s->fd);
	s->fd = -1;
}

const struct serial_ops serial_tty_ops = {
	"tty", tty_open, tty_set_baud, tty_read, tty_write, tty_set_break, tty_flush_input, tty_close,
};
