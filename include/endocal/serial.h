/*
 * serial.h — the small transport interface under the NDI driver: a byte pipe with a
 * baud rate and a break, non-blocking, with a file descriptor to poll.
 *
 * Two implementations:
 *   serial_sp_ops   libserialport (production: USB-serial adapters, real UARTs);
 *                   src/io/serial_sp.c is the only file that includes <libserialport.h>.
 *   serial_tty_ops  plain termios on an fd (pseudo-terminals in tests and with the
 *                   emulator: libserialport 0.1.1 cannot open a pty). A pty carries no
 *                   break, so this transport sends SIGUSR1 to `break_pid` (when > 0) on
 *                   a break start: the emulator's documented side channel.
 *   serial_tcp_ops  the same Combined API over TCP (Polaris Vega, Lyra: Ethernet
 *                   devices, port 8765 by default); path "HOST[:PORT]" ("[v6addr]:PORT"
 *                   for IPv6). A byte stream without a line: no rate, no break
 *                   (`no_line`), so the driver skips COMM and never breaks; the connect
 *                   is non-blocking (open returns EC_EAGAIN, finish_open completes it);
 *                   TCP_NODELAY, keepalive (a dead peer is found in about 5 s) and
 *                   TCP_USER_TIMEOUT (5 s) are set. A host name is resolved in open with
 *                   getaddrinfo, which can block on DNS: give a numeric address on a cart.
 * A test may supply its own struct serial_ops.
 *
 * Every port is 8 data bits, no parity, 1 stop bit, no flow control, non-blocking.
 * Errors: EC_EARG (NULL, unsupported rate, port not open), EC_ENOTFOUND (the path does
 * not exist, or the device vanished: EOF, EIO, ENXIO, ENODEV — an unplugged adapter or
 * a hung-up pty), EC_EAGAIN (nothing to read / cannot write now), EC_ESYS (any other OS
 * failure; errno kept in last_errno).
 */
#ifndef ENDOCAL_SERIAL_H
#define ENDOCAL_SERIAL_H

#include <stddef.h>

#define SERIAL_PATH_MAX 256

struct serial_port;

struct serial_ops {
	const char *name; /* "serialport", "tty", "tcp" */
	/* Opens path at baud, 8N1, non-blocking; input and output queues flushed.
	 * EC_OK, EC_EARG, EC_ENOTFOUND, EC_ESYS. */
	int (*open)(struct serial_port *s, const char *path, long baud);
	/* Changes both directions' rate. EC_OK, EC_EARG (rate unsupported), EC_ESYS. */
	int (*set_baud)(struct serial_port *s, long baud);
	/* Bytes read (> 0), EC_EAGAIN, EC_ENOTFOUND, EC_ESYS, EC_EARG. */
	long (*read)(struct serial_port *s, void *buf, size_t cap);
	/* Bytes written (> 0, may be short), EC_EAGAIN, EC_ENOTFOUND, EC_ESYS, EC_EARG. */
	long (*write)(struct serial_port *s, const void *buf, size_t n);
	/* on = 1 starts a break (line held low), 0 ends it. EC_OK, EC_ESYS, EC_EARG. */
	int (*set_break)(struct serial_port *s, int on);
	/* Discards received bytes not read yet. EC_OK, EC_ESYS, EC_EARG. */
	int (*flush_input)(struct serial_port *s);
	/* Closes; harmless on a closed port. */
	void (*close)(struct serial_port *s);
	/* Optional (NULL: open completes at once). When open returned EC_EAGAIN (a connect
	 * under way; fd valid, poll it for POLLOUT), finishes it: EC_OK connected, EC_EAGAIN
	 * not yet, EC_ENOTFOUND (refused, unreachable, reset) or EC_ESYS; on failure the
	 * port is closed. */
	int (*finish_open)(struct serial_port *s);
	/* 1: a byte stream without a serial line (tcp): set_baud only records the rate,
	 * set_break(1) is EC_EARG. 0: a serial line. */
	int no_line;
};

struct serial_port {
	const struct serial_ops *ops;
	int fd;              /* pollable fd, -1 when closed */
	void *handle;        /* implementation data (struct sp_port * for libserialport) */
	long baud;           /* current rate */
	int break_pid;       /* tty: process signalled SIGUSR1 on break start, 0 = none */
	int last_errno;      /* errno of the last EC_ESYS / EC_ENOTFOUND */
	char path[SERIAL_PATH_MAX];
};

extern const struct serial_ops serial_sp_ops;
extern const struct serial_ops serial_tty_ops;
extern const struct serial_ops serial_tcp_ops;

#define SERIAL_TCP_DEFAULT_PORT 8765

/* Splits "HOST[:PORT]" / "[v6]:PORT" into host (NUL-terminated, brackets removed) and
 * port (SERIAL_TCP_DEFAULT_PORT when none). EC_OK, or EC_EARG (NULL, empty host, host
 * longer than hostcap - 1, port not 1..65535) with *port untouched. */
int serial_tcp_parse_address(const char *addr, char *host, size_t hostcap, unsigned *port);

/* "serialport" -> &serial_sp_ops, "tty" -> &serial_tty_ops, "tcp" -> &serial_tcp_ops,
 * else NULL. */
const struct serial_ops *serial_ops_by_name(const char *name);

/* 1 when a termios B-constant exists for baud (9600 ... 921600, 230400 included);
 * 1228739 is not one of them (only libserialport may manage it). */
int serial_tty_baud_supported(long baud);

/* Sets s to closed (fd -1) with the given ops; call before the first open. */
void serial_port_init(struct serial_port *s, const struct serial_ops *ops);

#endif
