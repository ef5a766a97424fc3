/*
 * polaris-sim — an NDI Polaris emulator on a pseudo-terminal (or a given tty), so the
 * real driver (`endocal track`, the daemon) can be run and tested without a tracker.
 *
 * It creates a pty, prints "pty: /dev/pts/N" on stdout (and keeps a symlink --link to
 * it, re-pointed when the pty is re-created after a simulated hang-up), then answers
 * like a Polaris (sim_device.c). Wire faithfulness on a pty:
 *   - Baud rate: a pty has no rate, but both ends share its termios. The emulator keeps
 *     its own device rate (9600 at power-up and after a break, changed by COMM
 *     --comm-delay after its OKAY) and compares it with the rate the host set on the pty: on a
 *     mismatch the host's bytes are discarded and the replies garbled, as on a UART.
 *   - Break: a pty carries none. SIGUSR1 is the break (the driver's tty transport sends
 *     it when configured with the emulator's pid, see --pidfile). On a real tty (--tty)
 *     a break is also seen in-band through PARMRK (bytes FF 00 00).
 *     After a break the device resets: 9600, no handles, then "RESET" after --reset-ms.
 * Over TCP (--tcp ADDR:PORT, loopback addresses only): a Polaris Vega/Lyra. It listens,
 * prints "tcp: ADDR:PORT" (the port chosen when 0 was asked), and serves one client at
 * a time: a new client replaces the one before (closed) and finds the device reset as
 * after a power cycle (9600, not initialized, no handles, frame counter restarted), as
 * a new connection to a Vega starts a new session. No rate, no break on a socket: the
 * device takes COMM (OKAY) without a rate to switch; SIGUSR1 still resets it.
 * Faults (docs/tracker.md): --crc-rate, --drop-rate, --garbage-rate, --split,
 * --missing, --ir, --stall, --late-reply-ms, --hang, --hangup (pty), --drop-conn (tcp). Counters go to --stats (key=value) at
 * every fault and at exit (SIGTERM, SIGINT, --duration).
 */
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include "endocal/ndi_proto.h"
#include "sim.h"

static volatile sig_atomic_t got_term;
static int sig_pipe[2] = {-1, -1};

static void on_signal(int sig)
{
	if (sig == SIGUSR1) {
		int e = errno;
		char c = 'B';
		if (write(sig_pipe[1], &c, 1) < 0) {
			/* the pipe is full: a break is pending already */
		}
		errno = e;
	} else {
		got_term = 1;
	}
}

static int64_t now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

struct sim {
	struct sim_device dev;
	struct sim_motion motion;
	const char *tty_path;   /* serve this tty instead of a pty */
	const char *tcp_addr;   /* serve TCP on this loopback ADDR:PORT instead */
	int listen_fd;          /* tcp: the listening socket */
	double drop_conn_at;    /* tcp: --drop-conn S (close the client then), 0 none */
	int drop_conn_done;
	const char *link_path;
	const char *stats_path;
	FILE *send_log;
	int master;             /* fd we read and write */
	int slave_keep;         /* pty: our own slave fd, so the master never sees a hang-up */
	char pts[128];
	int quiet;
	int reset_ms;
	int comm_delay_ms;      /* COMM: from the OKAY to the device's own switch */
	double duration_s;
	/* input line */
	char line[2048];
	size_t line_len;
	int brk_state;          /* PARMRK: 0 none, 1 got FF, 2 got FF 00 */
	/* pending events */
	int64_t reset_at_ns;    /* send RESET then */
	int64_t reopen_at_ns;   /* hang-up: re-create the pty then */
	int64_t baud_at_ns;     /* COMM: switch the device to baud_next then (0: none) */
	long baud_next;
	int stall_done, hang_active, hangup_done;
	int64_t stall_until_ns;
	/* --late-reply-ms: a tracking reply held back until late_at_ns; the device is busy
	 * meanwhile (input waits in the pty, bytes already read in backlog), so later
	 * commands are answered after it, in order, as by a device that handles one command
	 * at a time */
	uint8_t late_buf[NDI_PROTO_MAX_REPLY];
	size_t late_n;
	int64_t late_at_ns;
	uint32_t late_frame;
	int late_prev;          /* the last tracking reply was late: the next one is not */
	uint8_t backlog[4096];
	size_t backlog_n;
};

static void say(const struct sim *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void say(const struct sim *s, const char *fmt, ...)
{
	if (s->quiet)
		return;
	va_list ap;
	va_start(ap, fmt);
	fprintf(stderr, "polaris-sim: ");
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
}

static void write_stats(const struct sim *s)
{
	if (!s->stats_path)
		return;
	char tmp[512];
	snprintf(tmp, sizeof tmp, "%s.tmp", s->stats_path);
	FILE *f = fopen(tmp, "w");
	if (!f)
		return;
	const struct sim_stats *st = &s->dev.st;
#define K(name) fprintf(f, #name "=%llu\n", (unsigned long long)st->name)
	K(commands); K(replies); K(crc_rejected); K(errors_sent); K(tracking_replies); K(bx_replies);
	K(tx_replies); K(crc_corrupted); K(bytes_dropped); K(garbage_inserted); K(split_replies);
	K(missing_replies); K(ir_replies); K(ir_frames); K(missing_tool_frames); K(stall_ignored);
	K(hang_ignored); K(hangups); K(breaks); K(resets_sent); K(baud_changes); K(baud_mismatch_bytes);
	K(garbled_replies); K(output_overflow); K(late_replies); K(connections); K(conn_closed); K(pvwr_commands);
	K(conn_dropped);
#undef K
	fprintf(f, "baud=%ld\nfirst_tracking_frame=%u\ntracking=%d\n", s->dev.baud, st->first_tracking_frame,
		st->tracking);
	/* the frame clock: frame k is current from t_boot_ns + (k - frame_base) / rate on */
	fprintf(f, "t_boot_ns=%lld\nframe_base=%u\n", (long long)s->dev.t_boot_ns, s->dev.frame_base);
	fclose(f);
	rename(tmp, s->stats_path);
}

static const struct {
	long baud;
	speed_t code;
} speeds[] = {
	{9600, B9600},     {19200, B19200},   {38400, B38400},   {57600, B57600},
	{115200, B115200}, {230400, B230400}, {460800, B460800}, {921600, B921600},
};

static long baud_of_speed(speed_t sp)
{
	for (size_t i = 0; i < sizeof speeds / sizeof speeds[0]; i++)
		if (speeds[i].code == sp)
			return speeds[i].baud;
	return -1;
}

static int speed_of_baud(long b, speed_t *sp)
{
	for (size_t i = 0; i < sizeof speeds / sizeof speeds[0]; i++)
		if (speeds[i].baud == b) {
			*sp = speeds[i].code;
			return 0;
		}
	return -1;
}

/* The rate the host side runs at: the pty's shared termios, or ours on a real tty. */
static long host_baud(const struct sim *s)
{
	struct termios t;
	if (s->tty_path || s->tcp_addr)
		return s->dev.baud; /* a real line (ours is the rate) or no line at all */
	if (tcgetattr(s->master, &t) < 0)
		return -1;
	return baud_of_speed(cfgetospeed(&t));
}

static int open_pty(struct sim *s)
{
	int m = posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
	if (m < 0 || grantpt(m) < 0 || unlockpt(m) < 0) {
		fprintf(stderr, "polaris-sim: cannot create a pty: %s\n", strerror(errno));
		if (m >= 0)
			close(m);
		return -1;
	}
	const char *name = ptsname(m);
	if (!name || strlen(name) >= sizeof s->pts) {
		fprintf(stderr, "polaris-sim: no pty name\n");
		close(m);
		return -1;
	}
	strcpy(s->pts, name);
	int keep = open(s->pts, O_RDWR | O_NOCTTY | O_CLOEXEC);
	if (keep < 0) {
		fprintf(stderr, "polaris-sim: cannot open %s: %s\n", s->pts, strerror(errno));
		close(m);
		return -1;
	}
	struct termios t;
	if (tcgetattr(keep, &t) == 0) {
		cfmakeraw(&t);
		cfsetispeed(&t, B9600);
		cfsetospeed(&t, B9600);
		tcsetattr(keep, TCSANOW, &t);
	}
	fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
	s->master = m;
	s->slave_keep = keep;
	if (s->link_path) {
		char tmp[512];
		snprintf(tmp, sizeof tmp, "%s.new", s->link_path);
		unlink(tmp);
		if (symlink(s->pts, tmp) < 0 || rename(tmp, s->link_path) < 0) {
			fprintf(stderr, "polaris-sim: cannot link %s: %s\n", s->link_path, strerror(errno));
			return -1;
		}
	}
	printf("pty: %s\n", s->pts);
	fflush(stdout);
	return 0;
}

static int open_tty(struct sim *s)
{
	int fd = open(s->tty_path, O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
	if (fd < 0) {
		fprintf(stderr, "polaris-sim: %s: %s\n", s->tty_path, strerror(errno));
		return -1;
	}
	struct termios t;
	if (tcgetattr(fd, &t) < 0) {
		fprintf(stderr, "polaris-sim: %s: not a tty\n", s->tty_path);
		close(fd);
		return -1;
	}
	cfmakeraw(&t);
	t.c_cflag |= CLOCAL | CREAD;
	t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT);
	t.c_iflag |= PARMRK; /* a break reads as FF 00 00 */
	cfsetispeed(&t, B9600);
	cfsetospeed(&t, B9600);
	tcsetattr(fd, TCSANOW, &t);
	s->master = fd;
	s->slave_keep = -1;
	printf("tty: %s\n", s->tty_path);
	fflush(stdout);
	return 0;
}

/* --tcp ADDR:PORT: a listening socket on a loopback address; prints "tcp: ADDR:PORT". */
static int open_listen(struct sim *s)
{
	char host[64];
	const char *c = strrchr(s->tcp_addr, ':');
	size_t hn = c ? (size_t)(c - s->tcp_addr) : 0;
	char *e = NULL;
	long port = c ? strtol(c + 1, &e, 10) : -1;
	struct sockaddr_in a;
	memset(&a, 0, sizeof a);
	a.sin_family = AF_INET;
	if (!c || hn == 0 || hn >= sizeof host || !c[1] || *e || port < 0 || port > 65535) {
		fprintf(stderr, "polaris-sim: --tcp %s: expected ADDR:PORT (e.g. 127.0.0.1:8765, 0 for any free port)\n",
			s->tcp_addr);
		return -1;
	}
	memcpy(host, s->tcp_addr, hn);
	host[hn] = '\0';
	if (inet_pton(AF_INET, host, &a.sin_addr) != 1 || (ntohl(a.sin_addr.s_addr) >> 24) != 127) {
		fprintf(stderr, "polaris-sim: --tcp %s: only a loopback IPv4 address (127.x.x.x) is served\n",
			s->tcp_addr);
		return -1;
	}
	a.sin_port = htons((uint16_t)port);
	int fd = socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0), one = 1;
	if (fd < 0 || setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) < 0 ||
	    bind(fd, (struct sockaddr *)&a, sizeof a) < 0 || listen(fd, 4) < 0) {
		fprintf(stderr, "polaris-sim: --tcp %s: %s\n", s->tcp_addr, strerror(errno));
		if (fd >= 0)
			close(fd);
		return -1;
	}
	socklen_t al = sizeof a;
	getsockname(fd, (struct sockaddr *)&a, &al);
	s->listen_fd = fd;
	s->master = s->slave_keep = -1;
	printf("tcp: %s:%u\n", host, (unsigned)ntohs(a.sin_port));
	fflush(stdout);
	return 0;
}

static void drop_client(struct sim *s, const char *why)
{
	if (s->master < 0)
		return;
	close(s->master);
	s->master = -1;
	s->late_n = 0;
	s->backlog_n = 0;
	s->line_len = 0;
	s->dev.st.conn_closed++;
	say(s, "client gone (%s)", why);
}

static void set_device_baud(struct sim *s, long b)
{
	s->dev.baud = b;
	s->dev.st.baud = b;
	if (s->tty_path) {
		speed_t sp;
		struct termios t;
		if (speed_of_baud(b, &sp) == 0 && tcgetattr(s->master, &t) == 0) {
			tcdrain(s->master);
			cfsetispeed(&t, sp);
			cfsetospeed(&t, sp);
			tcsetattr(s->master, TCSANOW, &t);
		}
	}
}

static void raw_write(struct sim *s, const uint8_t *b, size_t n)
{
	while (n > 0) {
		ssize_t w = write(s->master, b, n);
		if (w < 0 && errno == EINTR)
			continue;
		if (w <= 0) {
			s->dev.st.output_overflow += n;
			return;
		}
		b += w;
		n -= (size_t)w;
	}
}

/* Sends a reply with the configured wire faults; garbled when the rates differ. */
static void send_reply(struct sim *s, uint8_t *b, size_t n, int faults)
{
	struct sim_device *d = &s->dev;
	if (n == 0)
		return;
	d->st.replies++;
	if (host_baud(s) != d->baud) {
		for (size_t i = 0; i < n; i++)
			b[i] = (uint8_t)(0x80 | sim_rand(d)); /* framing errors read as high garbage */
		d->st.garbled_replies++;
		raw_write(s, b, n);
		return;
	}
	if (faults && d->fault.crc_rate > 0 && sim_uniform(d) < d->fault.crc_rate) {
		if (b[0] == 0xC4 && n > 8) {
			b[n - 2] ^= 0x01; /* body CRC */
		} else if (n >= 5) {
			uint8_t *c = &b[n - 2]; /* last CRC digit: change it to another hex digit */
			*c = *c == '0' ? '1' : '0';
		}
		d->st.crc_corrupted++;
		write_stats(s);
	}
	if (faults && d->fault.garbage_rate > 0 && sim_uniform(d) < d->fault.garbage_rate) {
		uint8_t g[8];
		size_t k = 1 + sim_rand(d) % sizeof g;
		for (size_t i = 0; i < k; i++) {
			g[i] = (uint8_t)sim_rand(d);
			if (g[i] == '\r' || g[i] == 0xC4)
				g[i] = '#';
		}
		raw_write(s, g, k);
		d->st.garbage_inserted += k;
	}
	if (faults && d->fault.drop_rate > 0 && n > 2 && sim_uniform(d) < d->fault.drop_rate) {
		size_t at = sim_rand(d) % (n - 1); /* never the last byte */
		memmove(b + at, b + at + 1, n - at - 1);
		n--;
		d->st.bytes_dropped++;
		write_stats(s);
	}
	if (d->fault.split && n > 1) {
		/* 2 to 4 pieces cut at random places, 200 us apart: the driver sees partial
		 * replies in separate reads (one byte alone included when a cut falls so) */
		size_t cuts[3], nc = 1 + sim_rand(d) % 3, i = 0;
		for (size_t k = 0; k < nc; k++)
			cuts[k] = 1 + sim_rand(d) % (n - 1);
		for (size_t a = 0; a < nc; a++) /* sort the cuts */
			for (size_t c2 = a + 1; c2 < nc; c2++)
				if (cuts[c2] < cuts[a]) {
					size_t t = cuts[a];
					cuts[a] = cuts[c2];
					cuts[c2] = t;
				}
		for (size_t k = 0; k <= nc; k++) {
			size_t end = k < nc ? cuts[k] : n;
			if (end > i) {
				raw_write(s, b + i, end - i);
				i = end;
				if (i < n)
					usleep(200);
			}
		}
		d->st.split_replies++;
		return;
	}
	raw_write(s, b, n);
}

static void do_break(struct sim *s, int64_t now)
{
	s->dev.st.breaks++;
	s->hang_active = 0;
	s->line_len = 0;
	s->late_n = 0; /* a reply held back is lost with the reset, and what waited behind it */
	s->backlog_n = 0;
	s->baud_at_ns = 0; /* a COMM not yet carried out is forgotten */
	sim_device_reset(&s->dev, now);
	set_device_baud(s, 9600);
	s->reset_at_ns = now + (int64_t)s->reset_ms * 1000000;
	say(s, "break: device reset, RESET in %d ms", s->reset_ms);
	write_stats(s);
}

static void handle_line(struct sim *s, int64_t now)
{
	struct sim_device *d = &s->dev;
	double tt = sim_device_track_time(d, now);
	if (d->fault.hang_at > 0 && tt >= d->fault.hang_at && !s->hang_active && d->st.hang_ignored == 0) {
		s->hang_active = 1;
		say(s, "fault: hang (silent until a break)");
	}
	if (s->hang_active) {
		d->st.hang_ignored++;
		return;
	}
	if (d->fault.stall_ms > 0 && !s->stall_done && tt >= d->fault.stall_at) {
		s->stall_done = 1;
		s->stall_until_ns = now + (int64_t)d->fault.stall_ms * 1000000;
		say(s, "fault: stall for %d ms", d->fault.stall_ms);
	}
	if (now < s->stall_until_ns) {
		d->st.stall_ignored++;
		write_stats(s);
		return;
	}
	uint8_t out[NDI_PROTO_MAX_REPLY];
	long nb = 0;
	size_t n = sim_device_command(d, s->line, s->line_len, now, out, sizeof out, &nb);
	/* wire faults hit tracking replies only (set-up stays deterministic), and only
	 * before --faults-until, so that a host stopping after it has seen every one */
	const int wire = d->last_tracking && (d->fault.rate_until <= 0 || tt < d->fault.rate_until);
	if (wire && n > 0 && d->fault.late_ms > 0) {
		/* the frame is the one current now; the reply leaves late */
		if (!s->late_prev && sim_uniform(d) < d->fault.late_rate) {
			memcpy(s->late_buf, out, n);
			s->late_n = n;
			s->late_at_ns = now + (int64_t)d->fault.late_ms * 1000000;
			s->late_frame = d->last_reply_frame;
			s->late_prev = 1;
			d->st.late_replies++;
			write_stats(s);
			return;
		}
		s->late_prev = 0;
	}
	send_reply(s, out, n, wire);
	if (d->last_tracking && s->send_log)
		fprintf(s->send_log, "%u,%lld\n", d->last_reply_frame, (long long)now_ns());
	if (nb > 0) {
		/* the device switches --comm-delay after its OKAY (the main loop does it), so a
		 * host that switches sooner talks to a device still at the old rate and loses
		 * its next command, as on a UART */
		s->baud_next = nb;
		s->baud_at_ns = now + (int64_t)s->comm_delay_ms * 1000000;
	}
}

static void switch_baud(struct sim *s)
{
	if (!s->tty_path)
		tcdrain(s->master);
	set_device_baud(s, s->baud_next);
	s->dev.st.baud_changes++;
	s->baud_at_ns = 0;
	say(s, "baud %ld", s->baud_next);
	write_stats(s);
}

static void on_input(struct sim *s, const uint8_t *b, size_t n, int64_t now)
{
	struct sim_device *d = &s->dev;
	if (host_baud(s) != d->baud) {
		d->st.baud_mismatch_bytes += n;
		s->line_len = 0;
		return;
	}
	for (size_t i = 0; i < n; i++) {
		if (s->late_n) { /* busy with a late reply: the rest waits */
			size_t k = n - i;
			if (k > sizeof s->backlog - s->backlog_n)
				k = sizeof s->backlog - s->backlog_n;
			memcpy(s->backlog + s->backlog_n, b + i, k);
			s->backlog_n += k;
			return;
		}
		uint8_t c = b[i];
		if (s->tty_path) { /* PARMRK: FF 00 00 is a break, FF FF a literal FF */
			if (s->brk_state == 0 && c == 0xFF) {
				s->brk_state = 1;
				continue;
			}
			if (s->brk_state == 1) {
				s->brk_state = c == 0x00 ? 2 : 0;
				continue;
			}
			if (s->brk_state == 2) {
				s->brk_state = 0;
				if (c == 0x00)
					do_break(s, now);
				continue;
			}
		}
		if (c == '\r') {
			if (s->line_len > 0)
				handle_line(s, now);
			s->line_len = 0;
			continue;
		}
		if (s->line_len < sizeof s->line - 1)
			s->line[s->line_len++] = (char)c;
	}
}

static void hangup(struct sim *s, int64_t now)
{
	say(s, "fault: hang-up for %d ms", s->dev.fault.hangup_ms);
	close(s->master);
	if (s->slave_keep >= 0)
		close(s->slave_keep);
	s->master = s->slave_keep = -1;
	if (s->link_path)
		unlink(s->link_path);
	s->late_n = 0;
	s->backlog_n = 0;
	s->dev.st.hangups++;
	s->reopen_at_ns = now + (int64_t)s->dev.fault.hangup_ms * 1000000;
	write_stats(s);
}

/* A client connects: it replaces the one before, and the device starts afresh, as a
 * Vega does for a new connection (a power cycle: 9600, no handles, frame counter anew). */
static void accept_client(struct sim *s, int64_t now)
{
	int fd = accept4(s->listen_fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);
	if (fd < 0)
		return;
	if (s->master >= 0)
		drop_client(s, "replaced by a new client");
	int one = 1;
	(void)setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
	s->master = fd;
	s->dev.st.connections++;
	s->hang_active = 0;
	s->reset_at_ns = 0;
	s->baud_at_ns = 0;
	sim_device_reset(&s->dev, now);
	s->dev.motion_restart = 1; /* each connection replays the session from its start */
	set_device_baud(s, 9600);
	say(s, "client connected: device reset");
	write_stats(s);
}

static int parse_window(const char *arg, double *at, double *dur, int *extra)
{
	char *e;
	*at = strtod(arg, &e);
	if (e == arg || *e != ':')
		return -1;
	const char *p = e + 1;
	*dur = strtod(p, &e);
	if (e == p)
		return -1;
	if (*e == ':' && extra) {
		p = e + 1;
		*extra = (int)strtol(p, &e, 10);
		if (e == p)
			return -1;
	}
	return *e ? -1 : 0;
}

/* optarg as a number in [lo, hi]; 0 or -1 */
static int num(const char *arg, double lo, double hi, double *v)
{
	char *e;
	errno = 0;
	double x = strtod(arg, &e);
	if (e == arg || *e || errno || !(x >= lo && x <= hi))
		return -1;
	*v = x;
	return 0;
}

static void usage(FILE *f)
{
	fprintf(f,
		"usage: polaris-sim [options]\n"
		"  --link PATH          keep a symlink PATH to the pty (re-pointed after --hangup)\n"
		"  --tty PATH           serve this tty (a real UART) instead of creating a pty\n"
		"  --tcp ADDR:PORT      serve TCP on a loopback address instead (a Polaris Vega; port 0:\n"
		"                       any free one, printed as 'tcp: ADDR:PORT'); one client at a time\n"
		"  --pidfile FILE       write our pid (the driver's break side channel: SIGUSR1)\n"
		"  --stats FILE         counters as key=value, rewritten at each fault and at exit\n"
		"  --frame-log FILE     every tracking sample sent: frame,tick,tool,status,qw,qx,qy,qz,x,y,z,rms\n"
		"  --send-log FILE      frame,t_sent_ns (CLOCK_MONOTONIC) of every tracking reply written\n"
		"  --trajectory CSV     poses from t,tool,qw,qx,qy,qz,x,y,z (t s since tracking start)\n"
		"  --session CSV        tool 0 follows the hand poses H of an endocal synth session\n"
		"  (default: a built-in smooth motion for every tool)\n"
		"  --rate HZ            frame rate [60]    --frame-start N   first frame number [0]\n"
		"  --boot-baud B        the device's rate at start [9600]: one whose power stayed on at\n"
		"                       another rate, which a host probing at 9600 must break to reach\n"
		"  --firmware TAG       Freeze Tag in VER [polaris-sim 001]\n"
		"  --stale N            N handles waiting to be freed at power-up\n"
		"  --active N           N wired (active) tools plugged in (ports 1..N, handles 1..N)\n"
		"  --reset-ms MS        delay from break to RESET [50]\n"
		"  --comm-delay MS      delay from COMM's OKAY to the device's own switch [50]\n"
		"  --duration S         exit after S seconds\n"
		"faults (times S in seconds since the first TSTART):\n"
		"  --seed N  --crc-rate P  --drop-rate P  --garbage-rate P  --split (2-4 writes per reply)\n"
		"  --faults-until S     CRC, drop, garbage and late-reply faults only before S\n"
		"  --missing S:DUR[:TOOL]  --ir S:DUR  --stall S:MS  --hang S  --hangup S:MS\n"
		"  --drop-conn S        tcp: close the client's connection at S\n"
		"  --sys-bits S:DUR:MASK  system status |= MASK (hex: 100 diagnostic pending, 200\n"
		"                       temperature out of range) for DUR s\n"
		"  --out-of-volume S:DUR[:TOOL]  the tool (all without TOOL) MISSING, port status 0x40\n"
		"  --late-reply-ms MS[@P]  a tracking reply (probability P, default 0.01; never two in\n"
		"                       a row) held back MS ms; later commands wait behind it\n"
		"  --quiet\n");
}

static const char *opt_name(const struct option *o, int val)
{
	for (; o->name; o++)
		if (o->val == val)
			return o->name;
	return "?";
}

int main(int argc, char **argv)
{
	static struct sim s;
	const char *pidfile = NULL, *traj = NULL, *session = NULL, *frame_log = NULL;
	double boot_baud = 0;
	uint64_t seed = 1;
	s.master = s.slave_keep = s.listen_fd = -1;
	s.reset_ms = 50;
	s.comm_delay_ms = 50;
	s.dev.rate_hz = 60;
	s.dev.firmware = "polaris-sim 001";
	s.dev.fault.missing_tool = -1;
	s.dev.fault.oov_tool = -1;
	enum { O_LINK = 256, O_TTY, O_PID, O_STATS, O_FLOG, O_TRAJ, O_SESS, O_RATE, O_FSTART, O_BOOTBAUD, O_FW, O_STALE,
	       O_RESETMS, O_DUR, O_SEED, O_CRC, O_DROP, O_GARB, O_SPLIT, O_MISS, O_IR, O_STALL, O_HANG,
	       O_HANGUP, O_QUIET, O_SLOG, O_CDELAY, O_LATE, O_TCP, O_DROPC, O_ACTIVE, O_SYSB, O_OOV, O_FUNTIL, O_HELP };
	static const struct option opts[] = {
		{"link", 1, 0, O_LINK},         {"tty", 1, 0, O_TTY},         {"pidfile", 1, 0, O_PID},
		{"stats", 1, 0, O_STATS},       {"frame-log", 1, 0, O_FLOG},  {"trajectory", 1, 0, O_TRAJ},
		{"session", 1, 0, O_SESS},      {"rate", 1, 0, O_RATE},       {"frame-start", 1, 0, O_FSTART},
		{"boot-baud", 1, 0, O_BOOTBAUD},
		{"firmware", 1, 0, O_FW},       {"stale", 1, 0, O_STALE},     {"reset-ms", 1, 0, O_RESETMS},
		{"duration", 1, 0, O_DUR},      {"seed", 1, 0, O_SEED},       {"crc-rate", 1, 0, O_CRC},
		{"drop-rate", 1, 0, O_DROP},    {"garbage-rate", 1, 0, O_GARB}, {"split", 0, 0, O_SPLIT},
		{"missing", 1, 0, O_MISS},      {"ir", 1, 0, O_IR},           {"stall", 1, 0, O_STALL},
		{"hang", 1, 0, O_HANG},         {"hangup", 1, 0, O_HANGUP},   {"quiet", 0, 0, O_QUIET},
		{"help", 0, 0, O_HELP},         {"send-log", 1, 0, O_SLOG},  {"comm-delay", 1, 0, O_CDELAY},
		{"late-reply-ms", 1, 0, O_LATE}, {"tcp", 1, 0, O_TCP},        {"drop-conn", 1, 0, O_DROPC},
		{"active", 1, 0, O_ACTIVE},     {"sys-bits", 1, 0, O_SYSB},   {"out-of-volume", 1, 0, O_OOV},
		{"faults-until", 1, 0, O_FUNTIL},
		{0, 0, 0, 0},
	};
	int c;
	double dummy;
	while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
		struct sim_faults *f = &s.dev.fault;
		int bad = 0;
		switch (c) {
		case O_LINK: s.link_path = optarg; break;
		case O_TTY: s.tty_path = optarg; break;
		case O_TCP: s.tcp_addr = optarg; break;
		case O_OOV: bad = parse_window(optarg, &f->oov_at, &f->oov_for, &f->oov_tool); break;
		case O_SYSB: {
			const char *c2 = strrchr(optarg, ':');
			char win[64];
			size_t k = c2 ? (size_t)(c2 - optarg) : 0;
			char *e = NULL;
			bad = !c2 || k >= sizeof win;
			if (!bad) {
				memcpy(win, optarg, k);
				win[k] = '\0';
				f->sys_bits = (int)strtol(c2 + 1, &e, 16);
				bad = parse_window(win, &f->sys_at, &f->sys_for, NULL) || !c2[1] || *e || f->sys_bits <= 0 ||
				      f->sys_bits > 0xFFFF;
			}
			break;
		}
		case O_ACTIVE: bad = num(optarg, 0, 4, &dummy); s.dev.active = (int)dummy; break;
		case O_DROPC: bad = num(optarg, 1e-3, 1e9, &s.drop_conn_at); break;
		case O_PID: pidfile = optarg; break;
		case O_STATS: s.stats_path = optarg; break;
		case O_FLOG: frame_log = optarg; break;
		case O_TRAJ: traj = optarg; break;
		case O_SESS: session = optarg; break;
		case O_RATE: bad = num(optarg, 1, 1000, &s.dev.rate_hz); break;
		case O_FSTART: s.dev.frame_start = (uint32_t)strtoul(optarg, NULL, 0); break;
		case O_BOOTBAUD: bad = num(optarg, 9600, 1228739, &boot_baud); break;
		case O_FW: s.dev.firmware = optarg; break;
		case O_STALE: bad = num(optarg, 0, SIM_MAX_HANDLES, &dummy); s.dev.stale_at_boot = (int)dummy; break;
		case O_RESETMS: bad = num(optarg, 0, 60000, &dummy); s.reset_ms = (int)dummy; break;
		case O_CDELAY: bad = num(optarg, 0, 10000, &dummy); s.comm_delay_ms = (int)dummy; break;
		case O_DUR: bad = num(optarg, 0, 1e9, &s.duration_s); break;
		case O_SEED: seed = strtoull(optarg, NULL, 0); break;
		case O_CRC: bad = num(optarg, 0, 1, &f->crc_rate); break;
		case O_DROP: bad = num(optarg, 0, 1, &f->drop_rate); break;
		case O_GARB: bad = num(optarg, 0, 1, &f->garbage_rate); break;
		case O_FUNTIL: bad = num(optarg, 1e-3, 1e9, &f->rate_until); break;
		case O_SPLIT: f->split = 1; break;
		case O_MISS: bad = parse_window(optarg, &f->missing_at, &f->missing_for, &f->missing_tool); break;
		case O_IR: bad = parse_window(optarg, &f->ir_at, &f->ir_for, NULL); break;
		case O_STALL: bad = parse_window(optarg, &f->stall_at, &dummy, NULL); f->stall_ms = (int)dummy; break;
		case O_HANG: bad = num(optarg, 1e-3, 1e9, &f->hang_at); break;
		case O_HANGUP: bad = parse_window(optarg, &f->hangup_at, &dummy, NULL); f->hangup_ms = (int)dummy; break;
		case O_QUIET: s.quiet = 1; break;
		case O_LATE: {
			char ms[32];
			const char *at = strchr(optarg, '@');
			size_t k = at ? (size_t)(at - optarg) : strlen(optarg);
			f->late_rate = 0.01;
			bad = k == 0 || k >= sizeof ms;
			if (!bad) {
				memcpy(ms, optarg, k);
				ms[k] = '\0';
				bad = num(ms, 1, 60000, &dummy) || (at && num(at + 1, 0, 1, &f->late_rate));
				f->late_ms = (int)dummy;
			}
			break;
		}
		case O_SLOG:
			s.send_log = fopen(optarg, "w");
			bad = !s.send_log;
			break;
		case O_HELP: usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
		if (bad) {
			fprintf(stderr, "polaris-sim: bad value '%s' for --%s\n", optarg, opt_name(opts, c));
			return 2;
		}
	}
	if (optind < argc) {
		usage(stderr);
		return 2;
	}
	char err[512];
	if (s.tcp_addr && s.tty_path) {
		fprintf(stderr, "polaris-sim: --tcp and --tty exclude each other\n");
		return 2;
	}
	if (s.drop_conn_at > 0 && !s.tcp_addr) {
		fprintf(stderr, "polaris-sim: --drop-conn needs --tcp\n");
		return 2;
	}
	if (traj && session) {
		fprintf(stderr, "polaris-sim: --trajectory and --session exclude each other\n");
		return 2;
	}
	if (traj ? sim_motion_load_csv(&s.motion, traj, err, sizeof err)
		 : session ? sim_motion_load_session(&s.motion, session, err, sizeof err) : (sim_motion_builtin(&s.motion), 0)) {
		fprintf(stderr, "polaris-sim: %s\n", err);
		return 1;
	}
	s.dev.motion = &s.motion;
	s.dev.rng = seed ? seed * 0x9E3779B97F4A7C15ULL : 1;
	if (frame_log) {
		s.dev.frame_log = fopen(frame_log, "w");
		if (!s.dev.frame_log) {
			fprintf(stderr, "polaris-sim: %s: %s\n", frame_log, strerror(errno));
			return 1;
		}
		fprintf(s.dev.frame_log, "frame,tick,tool,status,qw,qx,qy,qz,x,y,z,rms\n");
	}
	if (pipe2(sig_pipe, O_NONBLOCK | O_CLOEXEC) < 0) {
		perror("polaris-sim: pipe");
		return 1;
	}
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal;
	sigaction(SIGUSR1, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	sigaction(SIGINT, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	if (s.tcp_addr ? open_listen(&s) : s.tty_path ? open_tty(&s) : open_pty(&s))
		return 1;
	if (pidfile) {
		FILE *f = fopen(pidfile, "w");
		if (!f) {
			fprintf(stderr, "polaris-sim: %s: %s\n", pidfile, strerror(errno));
			return 1;
		}
		fprintf(f, "%d\n", (int)getpid());
		fclose(f);
	}
	int64_t t_start = now_ns();
	sim_device_boot(&s.dev, t_start);
	if (boot_baud > 0) {
		/* its power stayed on while the host went away: still at the rate set before */
		s.dev.baud = (long)boot_baud;
		s.dev.st.baud = (long)boot_baud;
	}
	write_stats(&s);

	while (!got_term) {
		int64_t now = now_ns();
		if (s.duration_s > 0 && (double)(now - t_start) / 1e9 >= s.duration_s)
			break;
		int timeout = 20;
		if (s.baud_at_ns) { /* the COMM switch on time, not up to a poll period late */
			int64_t ms = (s.baud_at_ns - now + 999999) / 1000000;
			timeout = ms < 0 ? 0 : ms < timeout ? (int)ms : timeout;
		}
		if (s.late_n) {
			int64_t ms = (s.late_at_ns - now + 999999) / 1000000;
			timeout = ms < 0 ? 0 : ms < timeout ? (int)ms : timeout;
		}
		/* busy with a late reply: input stays in the pty until it has gone */
		struct pollfd p[3] = {{sig_pipe[0], POLLIN, 0}, {s.master, s.late_n ? 0 : POLLIN, 0}, {s.listen_fd, POLLIN, 0}};
		/* the listening socket last: with no client, p[1] is skipped by an fd of -1 */
		int np = s.listen_fd >= 0 ? 3 : s.master >= 0 ? 2 : 1;
		if (poll(p, (nfds_t)np, timeout) < 0 && errno != EINTR) {
			perror("polaris-sim: poll");
			break;
		}
		now = now_ns();
		if (p[0].revents & POLLIN) {
			char b[16];
			while (read(sig_pipe[0], b, sizeof b) > 0) {
			}
			if (s.master >= 0)
				do_break(&s, now);
		}
		if (np >= 2 && s.master >= 0 && (p[1].revents & (POLLIN | POLLHUP | POLLERR))) {
			uint8_t b[4096];
			ssize_t r = read(s.master, b, sizeof b);
			if (r > 0)
				on_input(&s, b, (size_t)r, now);
			else if (s.tcp_addr && (r == 0 || (errno != EAGAIN && errno != EINTR)))
				drop_client(&s, r == 0 ? "closed by the host" : strerror(errno));
		}
		if (np == 3 && (p[2].revents & POLLIN))
			accept_client(&s, now);
		if (s.late_n && now >= s.late_at_ns && s.master >= 0) {
			size_t n = s.late_n;
			s.late_n = 0;
			send_reply(&s, s.late_buf, n, 1);
			if (s.send_log)
				fprintf(s.send_log, "%u,%lld\n", s.late_frame, (long long)now_ns());
			if (s.backlog_n) { /* the commands that came meanwhile, in order */
				uint8_t b[sizeof s.backlog];
				size_t k = s.backlog_n;
				memcpy(b, s.backlog, k);
				s.backlog_n = 0;
				on_input(&s, b, k, now_ns());
			}
		}
		if (s.baud_at_ns && now >= s.baud_at_ns)
			switch_baud(&s);
		if (s.reset_at_ns && now >= s.reset_at_ns && s.master >= 0) {
			uint8_t out[32];
			uint16_t crc = ndi_proto_crc16(0, "RESET", 5);
			int n = snprintf((char *)out, sizeof out, "RESET%04X\r", crc);
			send_reply(&s, out, (size_t)n, 0);
			s.dev.st.resets_sent++;
			s.reset_at_ns = 0;
			write_stats(&s);
		}
		double tt = sim_device_track_time(&s.dev, now);
		if (!s.tty_path && !s.tcp_addr && s.dev.fault.hangup_ms > 0 && !s.hangup_done && tt >= s.dev.fault.hangup_at &&
		    s.master >= 0) {
			s.hangup_done = 1;
			hangup(&s, now);
		}
		if (s.tcp_addr && s.drop_conn_at > 0 && !s.drop_conn_done && tt >= s.drop_conn_at && s.master >= 0) {
			s.drop_conn_done = 1;
			say(&s, "fault: connection dropped");
			s.dev.st.conn_dropped++;
			drop_client(&s, "--drop-conn");
			write_stats(&s);
		}
		if (s.reopen_at_ns && now >= s.reopen_at_ns) {
			s.reopen_at_ns = 0;
			if (open_pty(&s))
				break;
			say(&s, "back after hang-up on %s", s.pts);
		}
		if (s.dev.frame_log)
			fflush(s.dev.frame_log);
		if (s.send_log)
			fflush(s.send_log);
	}
	write_stats(&s);
	if (s.dev.frame_log)
		fclose(s.dev.frame_log);
	if (s.link_path)
		unlink(s.link_path);
	return 0;
}
