/* ndi_mock.h — the virtual world of the driver tests (test_ndi_driver.c,
 * test_ndi_recovery.c): a mock transport (struct serial_ops) hands every command to
 * polaris-sim's device model (included below) and delivers its replies after a wire
 * delay, on a virtual clock (run_until), with faults a test switches on (mute, vanish,
 * late replies, damaged replies, rate limits, short writes); a network variant without a
 * line. Static definitions: include it in one test file. */
#ifndef ENDOCAL_TEST_NDI_MOCK_H
#define ENDOCAL_TEST_NDI_MOCK_H

#include "ec_test.h"

#include <poll.h>
#include <string.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"

/* the emulator's device model and motions (src/tools/polaris-sim) */
#include "../src/tools/polaris-sim/sim_device.c"
#include "../src/tools/polaris-sim/sim_motion.c"

#define MS_ 1000000LL
#define P_NS 16666667LL
#define MAP_JITTER_TOL_NS 500000 /* pose-time step error allowed (arrival jitter 0..3 ms) */
/* pose time vs the instant the frame became current: the map's bound sinks 200 ppm of
 * the time since it was last tightened, so the error depends on the phases the requests
 * happened to hit; measured 441-502 us at 0..3 ms jitter as the set-up's length (the
 * WIRED step's PHSR:02 added one command) moved the phase at which tracking starts */
#define MAP_ABS_TOL_NS 600000
#define COMM_DELAY_NS (50 * MS_) /* the device's own switch after COMM's OKAY (polaris-sim) */

/* a test uses some of these, not all */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"

/* ---- the mock wire ---------------------------------------------------------------------- */

struct pend {
	int64_t at;
	size_t n;
	uint8_t b[NDI_PROTO_MAX_REPLY];
};

static struct mock {
	int present;        /* the path exists */
	int vanish;         /* reads fail: adapter unplugged */
	int mute;           /* the device ignores commands */
	int reject_comm;    /* answer COMM with ERROR06 unless it asks for 115200 */
	long adapter_max;   /* set_baud above this fails with EC_EARG (0: any) */
	long line_max;      /* above this rate nothing gets through (0: any) */
	size_t write_max;   /* bytes accepted per write call (0: all); then EAGAIN once */
	int write_blocked;  /* the next write returns EC_EAGAIN */
	long writes_short;
	long host_baud;
	int64_t now;
	int64_t reset_at;
	int64_t baud_at;    /* COMM: the device switches to baud_next then (0: none) */
	long baud_next;
	uint64_t jitter_seed;
	int jitter_us;      /* reply delay 0..jitter_us on top of the wire time */
	int late_next;      /* late-reply fault: this many of the next tracking replies are */
	int64_t late_ns;    /* held back late_ns (the device is busy: commands that come
	                       meanwhile are answered after it, in order) */
	int64_t busy_until; /* the device answers nothing before then */
	long late_sent;
	int corrupt_after_late; /* the tracking reply after a late one: 1 bad CRC, 2 a byte lost */
	int corrupt_pending;
	long corrupted;
	long overlaps;      /* tracking commands that came while a reply was still due */
	char line[2048];
	size_t line_len;
	struct pend q[64];
	size_t qn;
	uint8_t rx[65536];
	size_t rx_len, rx_off;
	char cmds[8192];    /* names of the commands seen, space separated */
	int opens, breaks;
	int net;            /* the network mock (mock_net_ops): no line, connect delay */
	int64_t connect_at; /* net: the connect completes then (INT64_MAX: never) */
	int connects_finished;
} M;

static struct sim_device dev;
static struct sim_motion motion;
static struct ndi_driver drv;

static void push_reply(const uint8_t *b, size_t n, int64_t at)
{
	assert_true(M.qn < sizeof M.q / sizeof M.q[0]);
	struct pend *p = &M.q[M.qn++];
	p->at = at;
	p->n = n;
	memcpy(p->b, b, n);
}

static int64_t wire_ns(size_t n)
{
	if (M.net)
		return (int64_t)n * 80; /* 100 Mbit/s */
	return (int64_t)n * 10 * 1000000000LL / (M.host_baud ? M.host_baud : 9600);
}

static char last_line[2048];
static size_t last_line_len;

static void device_line(void)
{
	memcpy(last_line, M.line, M.line_len + 1);
	last_line_len = M.line_len;
	if (M.mute || M.host_baud != dev.baud || (M.line_max && M.host_baud > M.line_max))
		return;
	char name[8] = {0};
	size_t k = strcspn(M.line, ": ");
	memcpy(name, M.line, k < 7 ? k : 7);
	if (strlen(M.cmds) + 10 < sizeof M.cmds) {
		strcat(M.cmds, name);
		strcat(M.cmds, " ");
	}
	uint8_t out[NDI_PROTO_MAX_REPLY];
	long nb = 0;
	size_t n;
	/* a busy device reads the command when it is free again */
	const int64_t t_dev = M.now > M.busy_until ? M.now : M.busy_until;
	if (M.reject_comm && !strcmp(name, "COMM") && M.line[5] != '5') {
		uint16_t c = ndi_proto_crc16(0, "ERROR06", 7);
		n = (size_t)sprintf((char *)out, "ERROR06%04X\r", c);
	} else {
		n = sim_device_command(&dev, M.line, M.line_len, t_dev, out, sizeof out, &nb);
	}
	int64_t delay = 500000 + wire_ns(n);
	if (M.jitter_us) {
		M.jitter_seed = M.jitter_seed * 6364136223846793005ULL + 1442695040888963407ULL;
		delay += (int64_t)((M.jitter_seed >> 33) % (uint64_t)M.jitter_us) * 1000;
	}
	if (dev.last_tracking && M.qn > 0)
		M.overlaps++;
	if (M.late_next > 0 && dev.last_tracking) {
		/* the frame is the one current when the command was read; the reply comes late */
		M.late_next--;
		M.late_sent++;
		delay += M.late_ns;
		M.corrupt_pending = M.corrupt_after_late;
	} else if (M.corrupt_pending && dev.last_tracking && n > 8) {
		if (M.corrupt_pending == 1) {
			out[n - 2] ^= 0x01; /* the BX body's CRC */
		} else {
			memmove(out + n / 2, out + n / 2 + 1, n - n / 2 - 1); /* a body byte lost */
			n--;
		}
		M.corrupt_pending = 0;
		M.corrupted++;
	}
	if (n) {
		push_reply(out, n, t_dev + delay);
		M.busy_until = t_dev + delay; /* one command at a time: replies keep their order */
	}
	if (nb > 0) { /* the device switches COMM_DELAY_NS after its OKAY, before the host may */
		M.baud_at = t_dev + delay + COMM_DELAY_NS;
		M.baud_next = nb;
	}
}

static int m_open(struct serial_port *s, const char *path, long baud)
{
	(void)path;
	if (!M.present)
		return EC_ENOTFOUND;
	M.opens++;
	M.vanish = 0;
	s->fd = 1000; /* never polled: the harness calls process itself */
	s->baud = baud;
	M.host_baud = baud;
	M.rx_len = M.rx_off = 0;
	return EC_OK;
}

static int m_set_baud(struct serial_port *s, long baud)
{
	if (M.adapter_max && baud > M.adapter_max)
		return EC_EARG;
	s->baud = baud;
	M.host_baud = baud;
	return EC_OK;
}

static long m_read(struct serial_port *s, void *buf, size_t cap)
{
	(void)s;
	if (M.vanish)
		return EC_ENOTFOUND;
	size_t n = M.rx_len - M.rx_off;
	if (n == 0)
		return EC_EAGAIN;
	if (n > cap)
		n = cap;
	memcpy(buf, M.rx + M.rx_off, n);
	M.rx_off += n;
	return (long)n;
}

static long m_write(struct serial_port *s, const void *buf, size_t n)
{
	(void)s;
	const uint8_t *b = buf;
	if (M.write_max) {
		if (M.write_blocked) {
			M.write_blocked = 0;
			return EC_EAGAIN;
		}
		if (n > M.write_max) {
			n = M.write_max;
			M.writes_short++;
		}
		M.write_blocked = 1;
	}
	for (size_t i = 0; i < n; i++) {
		if (b[i] == '\r') {
			M.line[M.line_len] = '\0';
			device_line();
			M.line_len = 0;
		} else if (M.line_len + 1 < sizeof M.line) {
			M.line[M.line_len++] = (char)b[i];
		}
	}
	return (long)n;
}

static int m_set_break(struct serial_port *s, int on)
{
	(void)s;
	if (on) {
		M.breaks++;
		M.mute = 0;
		M.qn = 0;
		M.baud_at = 0;
		sim_device_reset(&dev, M.now);
		M.reset_at = M.now + 50 * MS_;
	}
	return EC_OK;
}

static int m_flush(struct serial_port *s)
{
	(void)s;
	M.rx_len = M.rx_off = 0;
	return EC_OK;
}

static void m_close(struct serial_port *s)
{
	s->fd = -1;
}

static const struct serial_ops mock_ops = {"mock", m_open, m_set_baud, m_read, m_write, m_set_break, m_flush, m_close};

/* The network mock: a connect that takes until connect_at, no line (a break or a rate
 * switch would fail the test); a new connection finds the device reset, as a Vega. */
static int n_open(struct serial_port *s, const char *path, long baud)
{
	int rc = m_open(s, path, baud);
	if (rc != EC_OK)
		return rc;
	sim_device_reset(&dev, M.now);
	M.qn = 0;
	M.mute = 0;
	return EC_EAGAIN;
}

static int n_finish(struct serial_port *s)
{
	(void)s;
	if (M.now < M.connect_at)
		return EC_EAGAIN;
	M.connects_finished++;
	return EC_OK;
}

static int n_set_baud(struct serial_port *s, long baud)
{
	(void)s;
	(void)baud;
	fail_msg("set_baud on a link without a line");
	return EC_EARG;
}

static int n_set_break(struct serial_port *s, int on)
{
	(void)s;
	if (on)
		fail_msg("a break on a link without a line");
	return EC_OK;
}

static const struct serial_ops mock_net_ops = {"mocknet", n_open,  n_set_baud, m_read, m_write, n_set_break,
					       m_flush,   m_close, n_finish,   1};

/* ---- harness ------------------------------------------------------------------------- */

static struct ndi_frame frames[4096];
static size_t n_frames;
static char rom_path[3][64];

static void deliver(void)
{
	size_t j = 0;
	for (size_t i = 0; i < M.qn; i++) {
		if (M.q[i].at <= M.now) {
			if (M.rx_len + M.q[i].n < sizeof M.rx) {
				memcpy(M.rx + M.rx_len, M.q[i].b, M.q[i].n);
				M.rx_len += M.q[i].n;
			}
		} else {
			M.q[j++] = M.q[i];
		}
	}
	M.qn = j;
	if (M.baud_at && M.now >= M.baud_at) {
		M.baud_at = 0;
		dev.baud = M.baud_next;
	}
	if (M.reset_at && M.now >= M.reset_at) {
		M.reset_at = 0;
		if (M.host_baud == dev.baud) {
			uint16_t c = ndi_proto_crc16(0, "RESET", 5);
			M.rx_len += (size_t)sprintf((char *)M.rx + M.rx_len, "RESET%04X\r", c);
		}
	}
}

/* Runs the virtual clock until t_end, calling the driver at every event. */
static void run_until(int64_t t_end)
{
	for (int guard = 0; guard < 1000000 && M.now < t_end; guard++) {
		int64_t next = t_end;
		int64_t dl = ndi_driver_deadline_ns(&drv);
		if (dl < next)
			next = dl;
		for (size_t i = 0; i < M.qn; i++)
			if (M.q[i].at < next)
				next = M.q[i].at;
		if (M.reset_at && M.reset_at < next)
			next = M.reset_at;
		if (M.baud_at && M.baud_at < next)
			next = M.baud_at;
		int connecting = M.net && ndi_driver_state(&drv) == NDI_STATE_CONNECT && M.now < M.connect_at;
		if (connecting && M.connect_at < next)
			next = M.connect_at;
		if (ndi_driver_fd(&drv) >= 0 && (ndi_driver_events(&drv) & POLLOUT) && !connecting)
			next = M.now; /* the port is writable at once */
		if (next > M.now)
			M.now = next;
		deliver();
		short rev = 0;
		if (ndi_driver_fd(&drv) >= 0) {
			if (M.rx_off < M.rx_len)
				rev |= POLLIN;
			if ((ndi_driver_events(&drv) & POLLOUT) &&
			    !(M.net && ndi_driver_state(&drv) == NDI_STATE_CONNECT && M.now < M.connect_at))
				rev |= POLLOUT;
			if (M.vanish)
				rev |= POLLIN;
		}
		ndi_driver_process(&drv, rev, M.now);
		if (M.rx_off == M.rx_len)
			M.rx_len = M.rx_off = 0;
		struct ndi_frame f;
		while (ndi_driver_next_frame(&drv, &f) == EC_OK)
			if (n_frames < sizeof frames / sizeof frames[0])
				frames[n_frames++] = f;
	}
}

static void write_rom(int i, size_t n)
{
	snprintf(rom_path[i], sizeof rom_path[i], "/tmp/endocal-test-ndi-%d-%d.rom", (int)getpid(), i);
	FILE *f = fopen(rom_path[i], "wb");
	assert_non_null(f);
	for (size_t k = 0; k < n; k++)
		fputc((int)((k * 7 + (size_t)i * 13 + 1) & 0xFF), f);
	fclose(f);
}

static struct ndi_driver_config base_cfg(int n_roms)
{
	struct ndi_driver_config c;
	memset(&c, 0, sizeof c);
	c.port = "/dev/mock";
	c.transport = &mock_ops;
	c.n_roms = (uint32_t)n_roms;
	for (int i = 0; i < n_roms; i++)
		c.rom_path[i] = rom_path[i];
	c.reply_timeout_ms = 100;
	c.long_timeout_ms = 500;
	c.reset_timeout_ms = 1000;
	c.break_ms = 100;
	c.backoff_min_ms = 250;
	c.backoff_max_ms = 1000;
	return c;
}

static void setup_world(uint32_t frame_start, const char *fw)
{
	memset(&M, 0, sizeof M);
	M.present = 1;
	M.now = 1000 * MS_;
	memset(&dev, 0, sizeof dev);
	sim_motion_builtin(&motion);
	dev.motion = &motion;
	dev.rate_hz = 60;
	dev.frame_start = frame_start;
	dev.firmware = fw ? fw : "test 001";
	dev.fault.missing_tool = -1;
	dev.rng = 1;
	sim_device_boot(&dev, M.now);
	n_frames = 0;
}

static int start(struct ndi_driver_config *c)
{
	int rc = ndi_driver_init(&drv, c);
	if (rc != EC_OK)
		return rc;
	return ndi_driver_start(&drv, M.now);
}

/* A fresh world with n_roms tools (frame counter from 0, default firmware), the driver
 * started with base_cfg and run for run_ms: tracking by then (asserted). */
static void tracking_world(int n_roms, int64_t run_ms)
{
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(n_roms);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + run_ms * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
}

static int group_setup(void **state)
{
	(void)state;
	write_rom(0, 752);
	write_rom(1, 64);
	write_rom(2, 1000);
	return 0;
}

static int group_teardown(void **state)
{
	(void)state;
	for (int i = 0; i < 3; i++)
		unlink(rom_path[i]);
	return 0;
}

#pragma GCC diagnostic pop

#endif
