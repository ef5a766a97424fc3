/* test_ndi_driver.c — the driver state machine on a virtual clock: a mock transport
 * (struct serial_ops) hands every command to polaris-sim's device model (included
 * below) and delivers its replies after a wire delay, so set-up, tracking, the
 * frame-number map, timeouts, breaks, reconnects and back-off are checked exactly and
 * fast. Also: ndi_driver_init's return codes, and no malloc while tracking. */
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

/* ---- malloc counting (linked with -Wl,--wrap=malloc,...) ----------------------------- */
void *__real_malloc(size_t n);
void *__real_calloc(size_t a, size_t b);
void *__real_realloc(void *p, size_t n);
void *__wrap_malloc(size_t n);
void *__wrap_calloc(size_t a, size_t b);
void *__wrap_realloc(void *p, size_t n);
static int count_allocs;
static long allocs;
void *__wrap_malloc(size_t n)
{
	allocs += count_allocs;
	return __real_malloc(n);
}
void *__wrap_calloc(size_t a, size_t b)
{
	allocs += count_allocs;
	return __real_calloc(a, b);
}
void *__wrap_realloc(void *p, size_t n)
{
	allocs += count_allocs;
	return __real_realloc(p, n);
}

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

/* ---- tests ---------------------------------------------------------------------------- */

static void test_setup_sequence(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(3);
	assert_int_equal(start(&c), EC_OK);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_PROBE);
	run_until(M.now + 2000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	/* INIT, COMM, VER, PHSR, then per tool PHRQ, ceil(len / 64) PVWR, PINIT, PENA */
	char want[2048] = "INIT COMM VER PHSR ";
	static const int chunks[3] = {12, 1, 16};
	for (int t = 0; t < 3; t++) {
		strcat(want, "PHRQ ");
		for (int k = 0; k < chunks[t]; k++)
			strcat(want, "PVWR ");
		strcat(want, "PINIT PENA ");
	}
	strcat(want, "PHSR TSTART BX "); /* PHSR:02: no wired tool */
	assert_memory_equal(M.cmds, want, strlen(want));
	/* the device holds each ROM as written: the file, then zeros to the chunk end */
	static const size_t len[3] = {752, 64, 1000};
	for (int t = 0; t < 3; t++) {
		const struct sim_handle *h = &dev.h[t + 1];
		assert_true(h->enabled);
		assert_int_equal(h->rom_bytes, (uint32_t)chunks[t] * 64);
		for (size_t k = 0; k < (size_t)chunks[t] * 64; k++)
			assert_int_equal(h->rom[k], k < len[t] ? (uint8_t)((k * 7 + (size_t)t * 13 + 1) & 0xFF) : 0);
	}
	assert_int_equal(ndi_driver_baud(&drv), 115200);
	assert_int_equal(dev.baud, 115200);
	assert_string_equal(ndi_driver_firmware(&drv), "test 001");
	assert_int_equal(ndi_driver_track_mode(&drv), NDI_TRACK_BX);
	assert_int_equal(ndi_driver_counters(&drv)->setups, 1);
	assert_int_equal(ndi_driver_counters(&drv)->breaks, 0);
	/* VER went out only once the device had switched (comm_switch_ms > COMM_DELAY_NS) */
	assert_int_equal(ndi_driver_counters(&drv)->timeouts, 0);
	assert_int_equal(ndi_driver_counters(&drv)->retries, 0);
	ndi_driver_stop(&drv);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_CLOSED);
	assert_int_equal(ndi_driver_fd(&drv), -1);
}

static void test_tracking_map_and_wrap(void **state)
{
	(void)state;
	setup_world(0xFFFFFF80u, NULL);
	M.jitter_us = 3000; /* replies 0.5 .. 3.5 ms late */
	struct ndi_driver_config c = base_cfg(2);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 12000 * MS_);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_true(n_frames >= 600);
	for (size_t i = 1; i < n_frames; i++)
		if (ndi_proto_frame_delta(frames[i - 1].frame, frames[i].frame) != 1)
			print_message("gap at %zu: %u -> %u, arrivals %lld %lld\n", i, frames[i - 1].frame, frames[i].frame,
				      (long long)frames[i - 1].t_arrival_ns, (long long)frames[i].t_arrival_ns);
	assert_int_equal(k->frames_lost, 0);
	assert_int_equal(k->timeouts, 0);
	assert_int_equal(k->crc_errors, 0);
	int wrapped = 0;
	double max_step_err = 0, max_arr_err = 0, max_abs_err = 0;
	const int64_t boot = dev.t_boot_ns;
	for (size_t i = 1; i < n_frames; i++) {
		const struct ndi_frame *a = &frames[i - 1], *b = &frames[i];
		assert_int_equal(ndi_proto_frame_delta(a->frame, b->frame), 1);
		assert_int_equal(b->frame_index, a->frame_index + 1);
		assert_int_equal(b->session, 1);
		wrapped |= b->frame < a->frame;
		assert_true(b->t_frame_ns <= b->t_arrival_ns);
		if (i > 120) { /* after the map has seen two seconds */
			double e = fabs((double)(b->t_frame_ns - a->t_frame_ns) - (double)P_NS);
			double ea = fabs((double)(b->t_arrival_ns - a->t_arrival_ns) - (double)P_NS);
			if (e > max_step_err)
				max_step_err = e;
			/* frame k is current from boot + tick(k) / 60 s on */
			uint32_t tick = b->frame - dev.frame_start;
			double t_cur = (double)boot + (double)tick * 1e9 / 60.0;
			double ea2 = fabs((double)b->t_frame_ns - t_cur);
			if (ea2 > max_abs_err)
				max_abs_err = ea2;
			if (ea > max_arr_err)
				max_arr_err = ea;
		}
		assert_int_equal(b->n_tools, 2);
		assert_int_equal(b->tool[0].tool, 0);
		assert_int_equal(b->tool[1].tool, 1);
		assert_int_equal(b->tool[0].status, NDI_HANDLE_VALID);
		assert_true(b->binary);
	}
	assert_true(wrapped);
	print_message("arrival step error max %.0f us, pose-time step error max %.0f us, pose time vs truth max %.0f us\n",
		      max_arr_err / 1e3, max_step_err / 1e3, max_abs_err / 1e3);
	assert_true(max_abs_err < MAP_ABS_TOL_NS);
	assert_true(max_arr_err > 1e6);                  /* the jitter is there */
	assert_true(max_step_err < MAP_JITTER_TOL_NS);   /* and the map removes it */
	/* poses: the built-in motion at the frame's tick, to float precision */
	for (size_t i = 0; i < n_frames; i += 37) {
		struct ec_pose want;
		int64_t tick = (int64_t)(frames[i].frame - dev.st.first_tracking_frame);
		assert_int_equal(sim_motion_pose(&motion, 1, (double)tick / 60.0, &want), 0);
		const struct ec_pose *got = &frames[i].tool[1].T_tracker_from_tool;
		assert_double_equal(got->t.x, want.t.x, 1e-4);
		assert_double_equal(got->t.z, want.t.z, 2e-4);
		assert_true(ec_quat_angle_between(got->q, want.q) < 1e-6);
	}
}

static void test_no_malloc_while_tracking(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(2);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 2000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	size_t before = n_frames;
	allocs = 0;
	count_allocs = 1;
	run_until(M.now + 3000 * MS_);
	count_allocs = 0;
	assert_true(n_frames - before >= 170);
	assert_int_equal(allocs, 0);
}

static void test_timeout_retry_then_reconnect(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	/* 150 ms of silence: one or two timeouts, retries, no reconnect */
	M.mute = 1;
	run_until(M.now + 150 * MS_);
	M.mute = 0;
	run_until(M.now + 500 * MS_);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_true(k->timeouts >= 1 && k->timeouts <= 2);
	assert_int_equal(k->reconnects, 0);
	assert_true(k->frames_lost >= 8);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	/* silent for good: retries (3) exhausted -> RECONNECT; the device hangs until a break */
	M.mute = 1;
	dev.tracking = 1;
	run_until(M.now + 450 * MS_);
	assert_int_equal(k->reconnects, 1);
	assert_int_equal(ndi_driver_last_status(&drv), EC_ETIMEOUT);
	assert_true(strstr(ndi_driver_last_error(&drv), "reconnecting") != NULL);
	/* reopen, INIT at 9600 unanswered (device at 115200) -> break -> RESET -> set-up */
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(k->breaks, 1);
	assert_int_equal(M.breaks, 1);
	assert_int_equal(k->resets, 1);
	assert_int_equal(k->setups, 2);
	assert_int_equal(frames[n_frames - 1].session, 2);
	assert_int_equal(frames[n_frames - 1].frame_index + 1 <= 60 * 3, 1);
}

static void test_port_vanishes_backoff(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	M.vanish = 1;
	M.present = 0;
	int64_t t_lost = M.now;
	run_until(M.now + 1 * MS_); /* the next process call reads the error */
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_RECONNECT);
	assert_int_equal(k->port_lost, 1);
	assert_int_equal(ndi_driver_fd(&drv), -1);
	assert_int_equal(ndi_driver_events(&drv), 0);
	/* back-off: 250, 500, 1000, 1000 ms between open attempts */
	int64_t dl = ndi_driver_deadline_ns(&drv);
	assert_true(dl - t_lost >= 249 * MS_ && dl - t_lost <= 252 * MS_);
	run_until(dl);
	assert_int_equal(k->open_failures, 1);
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 500 * MS_);
	run_until(ndi_driver_deadline_ns(&drv));
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 1000 * MS_);
	run_until(ndi_driver_deadline_ns(&drv));
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 1000 * MS_);
	assert_int_equal(k->open_failures, 3);
	/* plugged in again; the device kept its 115200 and its tracking */
	M.present = 1;
	run_until(M.now + 4000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(k->setups, 2);
	assert_int_equal(k->reconnects, 1);
	assert_true(k->breaks >= 1);
}

static void test_comm_fallbacks(void **state)
{
	(void)state;
	/* the device refuses the rate: ERROR06, then 115200 */
	setup_world(0, NULL);
	M.reject_comm = 1;
	struct ndi_driver_config c = base_cfg(1);
	c.baud = 921600;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 300 * MS_);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_counters(&drv)->device_errors, 1);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(ndi_driver_baud(&drv), 115200);
	/* the adapter cannot do 1228739: the device is reset by a break and 115200 used */
	setup_world(0, NULL);
	M.adapter_max = 921600;
	c.baud = 1228739;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(ndi_driver_baud(&drv), 115200);
	assert_int_equal(dev.baud, 115200);
	assert_int_equal(ndi_driver_counters(&drv)->breaks, 1);
	/* the adapter takes 921600 but the cable does not carry it: VER unanswered, break,
	 * and the set-up again at 115200 */
	setup_world(0, NULL);
	M.line_max = 230400;
	c.baud = 921600;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 5000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(ndi_driver_baud(&drv), 115200);
	assert_int_equal(ndi_driver_counters(&drv)->breaks, 1);
	assert_int_equal(ndi_driver_counters(&drv)->timeouts, 4); /* VER: 1 + 3 retries */
}

static void test_auto_tx_and_unexpected_reset(void **state)
{
	(void)state;
	/* at 115200 a TX round trip with 3 tools (233 characters) takes 20.2 ms: BX kept */
	assert_int_equal(ndi_driver_round_trip_wire_ns(NDI_TRACK_TX, 3, 115200), 20225694);
	assert_int_equal(ndi_driver_round_trip_wire_ns(NDI_TRACK_BX, 3, 115200), 12934027);
	assert_int_equal(ndi_driver_round_trip_wire_ns(NDI_TRACK_TX, 3, 0), 0);
	setup_world(0, "AURORA Rev 008");
	struct ndi_driver_config c = base_cfg(3);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 2500 * MS_);
	assert_int_equal(ndi_driver_track_mode(&drv), NDI_TRACK_BX);
	assert_true(frames[n_frames - 1].binary);
	assert_int_equal(ndi_driver_counters(&drv)->frames_lost, 0);
	ndi_driver_stop(&drv);
	/* at 230400 it takes 10.1 ms, within 0.8 of a frame: TX, and no frame lost */
	setup_world(0, "AURORA Rev 008");
	c.baud = 230400;
	n_frames = 0;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 2500 * MS_);
	assert_int_equal(ndi_driver_track_mode(&drv), NDI_TRACK_TX);
	assert_int_equal(ndi_driver_counters(&drv)->frames_lost, 0);
	ndi_driver_stop(&drv);
	/* TX forced at 115200 with 3 tools: the wire cannot keep up, frames are lost (and
	 * counted as the link's: a reply takes more than half a period) */
	setup_world(0, "AURORA Rev 008");
	c.baud = 115200;
	c.mode = NDI_TRACK_TX;
	n_frames = 0;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 2500 * MS_);
	const struct ndi_driver_counters *kk = ndi_driver_counters(&drv);
	print_message("TX forced, 3 tools, 115200 baud: %llu frames, %llu lost (%llu while a reply took > P/2)\n",
		      (unsigned long long)kk->frames, (unsigned long long)kk->frames_lost,
		      (unsigned long long)kk->frames_lost_stalled);
	assert_true(kk->frames_lost > 10); /* 20.2 ms a round trip for 16.7 ms frames: ~1 in 6 */
	assert_int_equal(kk->frames_lost_stalled, kk->frames_lost);
	ndi_driver_stop(&drv);
	c.mode = NDI_TRACK_AUTO;
	setup_world(0, "AURORA Rev 008");
	c.baud = 230400;
	n_frames = 0;
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 2500 * MS_);
	assert_false(frames[n_frames - 1].binary);
	assert_int_equal(frames[n_frames - 1].n_tools, 3);
	/* the device restarts by itself (power glitch): RESET unasked -> set up again */
	sim_device_reset(&dev, M.now);
	M.qn = 0;
	uint16_t crc = ndi_proto_crc16(0, "RESET", 5);
	uint8_t b[16];
	int n = sprintf((char *)b, "RESET%04X\r", crc);
	/* the device now talks at 9600: the host still at 115200 would see garbage, so
	 * deliver the RESET as if the host had been at 9600 (a real device resets to 9600
	 * and the driver hears RESET only then); this exercises the unasked-RESET path */
	push_reply(b, (size_t)n, M.now + MS_);
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(ndi_driver_counters(&drv)->resets, 1);
	assert_int_equal(ndi_driver_counters(&drv)->setups, 2);
	assert_int_equal(ndi_driver_track_mode(&drv), NDI_TRACK_TX);
}

static void test_init_errors(void **state)
{
	(void)state;
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(ndi_driver_init(NULL, &c), EC_EARG);
	assert_int_equal(ndi_driver_init(&drv, NULL), EC_EARG);
	c.port = NULL;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	c = base_cfg(1);
	c.baud = 4800;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	assert_true(strstr(ndi_driver_last_error(&drv), "4800") != NULL);
	c = base_cfg(1);
	c.transport = &serial_tcp_ops;
	c.port = "vega:99999";
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	assert_true(strstr(ndi_driver_last_error(&drv), "'vega:99999': not HOST[:PORT]") != NULL);
	c.port = "192.168.1.20";
	assert_int_equal(ndi_driver_init(&drv, &c), EC_OK);
	c = base_cfg(1);
	c.transport = &serial_tty_ops;
	c.baud = 1228739;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	c = base_cfg(1);
	c.n_roms = NDI_MAX_TOOLS + 1;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	c = base_cfg(1);
	c.retries = -1;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	c = base_cfg(1);
	c.mode = (enum ndi_track_mode)7;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EARG);
	c = base_cfg(1);
	c.rom_path[0] = "/nonexistent/tool.rom";
	assert_int_equal(ndi_driver_init(&drv, &c), EC_ENOTFOUND);
	assert_true(strstr(ndi_driver_last_error(&drv), "/nonexistent/tool.rom") != NULL);
	char p[64];
	snprintf(p, sizeof p, "/tmp/endocal-test-ndi-%d-empty.rom", (int)getpid());
	FILE *f = fopen(p, "wb");
	fclose(f);
	c.rom_path[0] = p;
	assert_int_equal(ndi_driver_init(&drv, &c), EC_EPARSE);
	f = fopen(p, "wb");
	for (int i = 0; i <= NDI_ROM_MAX; i++)
		fputc(1, f);
	fclose(f);
	assert_int_equal(ndi_driver_init(&drv, &c), EC_ECAPACITY);
	assert_true(strstr(ndi_driver_last_error(&drv), "larger than") != NULL);
	unlink(p);
	/* exactly NDI_ROM_MAX is fine */
	f = fopen(p, "wb");
	for (int i = 0; i < NDI_ROM_MAX; i++)
		fputc(1, f);
	fclose(f);
	assert_int_equal(ndi_driver_init(&drv, &c), EC_OK);
	unlink(p);
}

static void test_calls_out_of_order(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(0);
	assert_int_equal(ndi_driver_init(&drv, &c), EC_OK);
	assert_int_equal(ndi_driver_process(&drv, 0, M.now), EC_ESTATE);
	assert_int_equal(ndi_driver_feed(&drv, (const uint8_t *)"x", 1, M.now), EC_ESTATE);
	assert_int_equal(ndi_driver_deadline_ns(&drv), INT64_MAX);
	struct ndi_frame f;
	memset(&f, 0x77, sizeof f);
	struct ndi_frame g = f;
	assert_int_equal(ndi_driver_next_frame(&drv, &f), EC_EAGAIN);
	assert_memory_equal(&f, &g, sizeof f); /* untouched */
	assert_int_equal(ndi_driver_next_frame(&drv, NULL), EC_EARG);
	assert_int_equal(ndi_driver_next_frame(NULL, &f), EC_EARG);
	assert_int_equal(ndi_driver_process(NULL, 0, 0), EC_EARG);
	assert_int_equal(ndi_driver_feed(NULL, NULL, 0, 0), EC_EARG);
	assert_int_equal(ndi_driver_start(&drv, M.now), EC_OK);
	assert_int_equal(ndi_driver_start(&drv, M.now), EC_ESTATE);
	assert_int_equal(ndi_driver_feed(&drv, NULL, 1, M.now), EC_EARG);
	/* no tools: tracking still runs; frames carry no tool */
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(n_frames > 0);
	assert_int_equal(frames[0].n_tools, 0);
	assert_string_equal(ndi_driver_state_name(NDI_STATE_WAIT_RESET), "WAIT_RESET");
	assert_string_equal(ndi_driver_state_name((enum ndi_driver_state)99), "?");
	ndi_driver_stop(&drv);
	ndi_driver_stop(&drv); /* harmless twice */
	assert_int_equal(ndi_driver_process(&drv, 0, M.now), EC_ESTATE);
	assert_int_equal(ndi_driver_feed(&drv, (const uint8_t *)"x", 1, M.now), EC_ESTATE);
}

static void test_queue_overrun(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	/* run without popping: the queue keeps the newest NDI_DRIVER_QUEUE frames */
	for (int guard = 0; guard < 100000 && ndi_driver_state(&drv) != NDI_STATE_TRACKING; guard++) {
		int64_t dl = ndi_driver_deadline_ns(&drv);
		int64_t next = dl;
		for (size_t i = 0; i < M.qn; i++)
			if (M.q[i].at < next)
				next = M.q[i].at;
		M.now = next > M.now ? next : M.now;
		deliver();
		ndi_driver_process(&drv, M.rx_off < M.rx_len ? POLLIN : 0, M.now);
	}
	int64_t t_end = M.now + 1000 * MS_;
	while (M.now < t_end) {
		int64_t next = ndi_driver_deadline_ns(&drv);
		for (size_t i = 0; i < M.qn; i++)
			if (M.q[i].at < next)
				next = M.q[i].at;
		M.now = next > M.now ? next : M.now;
		deliver();
		ndi_driver_process(&drv, M.rx_off < M.rx_len ? POLLIN : 0, M.now);
	}
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_true(k->frames > NDI_DRIVER_QUEUE);
	assert_int_equal(k->frames_overrun, k->frames - NDI_DRIVER_QUEUE);
	struct ndi_frame f, last;
	int n = 0;
	while (ndi_driver_next_frame(&drv, &f) == EC_OK) {
		last = f;
		n++;
	}
	assert_int_equal(n, NDI_DRIVER_QUEUE);
	assert_int_equal(last.frame_index, k->frames - 1);
}

static void test_feed_api(void **state)
{
	(void)state;
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	/* the caller reads the bytes itself: answer the next request by hand */
	M.mute = 1;
	int64_t t = M.now + 40 * MS_; /* frames move on meanwhile */
	run_until(t);
	assert_true(drv.waiting);
	assert_memory_equal(last_line, "BX:0801", 7);
	uint8_t out[NDI_PROTO_MAX_REPLY];
	long nb;
	size_t n = sim_device_command(&dev, last_line, last_line_len, M.now, out, sizeof out, &nb);
	assert_true(n > 8);
	/* in two pieces: nothing, then one frame */
	assert_int_equal(ndi_driver_feed(&drv, out, 5, M.now), 0);
	assert_int_equal(ndi_driver_feed(&drv, out + 5, n - 5, M.now), 1);
	struct ndi_frame f;
	assert_int_equal(ndi_driver_next_frame(&drv, &f), EC_OK);
	assert_int_equal(f.t_arrival_ns, M.now);
	assert_int_equal(f.n_tools, 1);
	assert_int_equal(f.tool[0].status, NDI_HANDLE_VALID);
	assert_int_equal(ndi_proto_frame_delta(frames[n_frames - 1].frame, f.frame) >= 1, 1);
}

static void test_short_writes(void **state)
{
	(void)state;
	/* the port takes 7 bytes per call and then says EAGAIN: commands go out in pieces
	 * as POLLOUT comes, and the set-up and tracking work as before */
	setup_world(0, NULL);
	M.write_max = 7;
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	assert_true(ndi_driver_events(&drv) & POLLOUT); /* INIT is 10 bytes */
	run_until(M.now + 2000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(M.writes_short > 20);
	assert_true(n_frames > 30);
	assert_int_equal(ndi_driver_counters(&drv)->timeouts, 0);
}

static void test_frame_counter_jump(void **state)
{
	(void)state;
	setup_world(1000, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	size_t before = n_frames;
	uint64_t idx = frames[n_frames - 1].frame_index;
	/* the device's counter goes back by 500 (as after an unseen TSTART:80) */
	dev.frame_base -= 500;
	run_until(M.now + 1000 * MS_);
	assert_true(n_frames > before + 50);
	const struct ndi_frame *f = &frames[before];
	assert_int_equal(f->session, 2);
	assert_int_equal(f->frame_index, 0);
	assert_true(idx > 10);
	for (size_t i = before + 1; i < n_frames; i++) {
		assert_int_equal(frames[i].frame_index, frames[i - 1].frame_index + 1);
		assert_true(frames[i].t_frame_ns > frames[i - 1].t_frame_ns);
		assert_true(frames[i].t_frame_ns <= frames[i].t_arrival_ns);
	}
	assert_int_equal(ndi_driver_counters(&drv)->frames_lost, 0);
}

static void test_rest_of_broken_reply_skipped(void **state)
{
	(void)state;
	/* a BX header rejected, then the rest of that reply: bytes that happen to read as an
	 * ASCII line with a hex CRC ('ABCD1234' CR; float data can) are skipped with the rest,
	 * not counted as a second CRC error: one damaged reply, one error, one retry */
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	M.mute = 1;
	run_until(M.now + 5 * MS_);
	assert_true(drv.waiting);
	static const uint8_t broken[] = {0xC4, 0xA5, 0x10, 0x00, 0x00, 0x00, 'A', 'B', 'C', 'D', '1', '2', '3', '4', '\r'};
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	const uint64_t garbage0 = k->garbage_bytes;
	assert_int_equal(ndi_driver_feed(&drv, broken, 6, M.now), 0);
	assert_true(drv.quiet_wait);
	assert_int_equal(ndi_driver_feed(&drv, broken + 6, sizeof broken - 6, M.now + MS_), 0);
	M.mute = 0;
	run_until(M.now + 1000 * MS_);
	print_message("broken header and its rest: %llu CRC errors, %llu format errors, %llu retries, %llu garbage bytes\n",
		      (unsigned long long)k->crc_errors, (unsigned long long)k->format_errors,
		      (unsigned long long)k->retries, (unsigned long long)(k->garbage_bytes - garbage0));
	assert_int_equal(k->crc_errors, 1);
	assert_int_equal(k->format_errors, 0);
	assert_int_equal(k->retries, 1);
	assert_int_equal(k->timeouts, 0);
	assert_int_equal(k->garbage_bytes - garbage0, sizeof broken - 6);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(k->frames > 60);
}

static void test_noise_ends_quiet_wait(void **state)
{
	(void)state;
	/* a rejected BX header makes the driver wait for a quiet line before it asks again;
	 * a line that never goes quiet (noise every 10 ms, device silent) must not hold it
	 * there: the wait ends after the reply timeout, the request fails, and after the
	 * retries the driver reconnects */
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	M.mute = 1;
	run_until(M.now + 5 * MS_);
	assert_true(drv.waiting);
	static const uint8_t bad_header[6] = {0xC4, 0xA5, 0x10, 0x00, 0x00, 0x00};
	assert_int_equal(ndi_driver_feed(&drv, bad_header, sizeof bad_header, M.now), 0);
	assert_true(drv.quiet_wait);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(k->crc_errors, 1);
	uint64_t retries0 = k->retries;
	static const uint8_t noise[1] = {'x'};
	for (int i = 0; i < 300; i++) { /* 3 s */
		run_until(M.now + 10 * MS_);
		ndi_driver_feed(&drv, noise, sizeof noise, M.now);
	}
	assert_true(k->retries > retries0);
	assert_true(k->reconnects >= 1);
}

/* Largest |t_frame - the instant the frame became current| over frames[from..to). */
static double max_map_error_ns(size_t from, size_t to)
{
	double worst = 0;
	for (size_t i = from; i < to; i++) {
		uint32_t tick = frames[i].frame - dev.frame_start;
		double t_cur = (double)dev.t_boot_ns + (double)tick * 1e9 / 60.0;
		double e = fabs((double)frames[i].t_frame_ns - t_cur);
		if (e > worst)
			worst = e;
		assert_true(frames[i].t_frame_ns <= frames[i].t_arrival_ns);
	}
	return worst;
}

static void test_late_reply_keeps_pairing(void **state)
{
	(void)state;
	/* the device answers one BX request 150 ms late, beyond the 100 ms reply timeout,
	 * and answers the retry (sent meanwhile) right after it. The late reply carries the
	 * frame of the first request: timed from the retry's send time it would move the
	 * frame-number map ~80 ms later for good, and a new request sent on it would find
	 * the retry's reply still due (one reply behind from then on) */
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	const size_t before = n_frames;
	assert_true(before > 150);
	const double err_before = max_map_error_ns(120, before);
	assert_int_equal(M.overlaps, 0);
	M.late_next = 1;
	M.late_ns = 150 * MS_;
	run_until(M.now + 3000 * MS_);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(M.late_sent, 1);
	assert_int_equal(k->timeouts, 1);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(n_frames > before + 150);
	const double err_after = max_map_error_ns(before, n_frames);
	print_message("late reply: pose time vs truth max %.0f us before, %.0f us after; overlapping requests %ld\n",
		      err_before / 1e3, err_after / 1e3, M.overlaps);
	assert_true(err_before < MAP_ABS_TOL_NS);
	assert_true(err_after < MAP_ABS_TOL_NS);
	/* only the retry went out while a reply was due; every later request waited for it */
	assert_int_equal(M.overlaps, 1);
	assert_int_equal(k->late_replies, 1);
	assert_int_equal(k->requests_written_off, 0);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);

	/* the other case a reply after a timeout can be: the device dropped the requests
	 * (150 ms deaf) and answers only the retry. Taken as the answer to the oldest
	 * request, the bound is looser but true; the requests left are written off after a
	 * reply timeout of silence, and request and reply are paired again */
	const size_t mid = n_frames;
	const uint64_t timeouts0 = k->timeouts;
	M.mute = 1;
	run_until(M.now + 150 * MS_);
	M.mute = 0;
	run_until(M.now + 3000 * MS_);
	const uint64_t dropped = k->timeouts - timeouts0;
	assert_true(dropped >= 1 && dropped <= 2);
	assert_int_equal(k->requests_written_off, dropped);
	assert_int_equal(k->late_replies, 2);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(M.overlaps, 1);
	assert_true(n_frames > mid + 150);
	const double err_drop = max_map_error_ns(mid, n_frames);
	print_message("dropped requests: %llu written off, pose time vs truth max %.0f us\n",
		      (unsigned long long)k->requests_written_off, err_drop / 1e3);
	assert_true(err_drop < MAP_ABS_TOL_NS);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);
}

static void test_bad_reply_while_draining(void **state)
{
	(void)state;
	/* a late reply, and the reply to the retry (sent at the timeout) damaged: that reply
	 * answered the retry, so the driver asks again at once; it must not wait a reply
	 * timeout of silence for an answer that has come, nor leave the damage unretried */
	setup_world(0, NULL);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	const uint64_t lost0 = k->frames_lost;
	M.late_next = 1;
	M.late_ns = 150 * MS_;
	M.corrupt_after_late = 1;
	run_until(M.now + 2000 * MS_);
	print_message("late reply, then a bad one: %llu timeouts, %llu CRC errors, %llu retries, %llu written off, "
		      "%llu frames lost\n",
		      (unsigned long long)k->timeouts, (unsigned long long)k->crc_errors, (unsigned long long)k->retries,
		      (unsigned long long)k->requests_written_off, (unsigned long long)(k->frames_lost - lost0));
	assert_int_equal(M.late_sent, 1);
	assert_int_equal(M.corrupted, 1);
	assert_int_equal(k->timeouts, 1);
	assert_int_equal(k->crc_errors, 1);
	assert_int_equal(k->retries, k->timeouts + k->crc_errors);
	assert_int_equal(k->requests_written_off, 0);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(M.overlaps, 1);
	/* the late reply's 150 ms (9 frames) and the damaged one's frame, no drain wait on top */
	assert_true(k->frames_lost - lost0 <= 11);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);

	/* the same with a byte of that reply lost: truncated after quiet_ms, retried */
	const uint64_t lost1 = k->frames_lost, retries1 = k->retries;
	M.late_next = 1;
	M.corrupt_after_late = 2;
	run_until(M.now + 2000 * MS_);
	print_message("late reply, then a truncated one: %llu truncated, %llu retries, %llu written off, %llu frames "
		      "lost\n",
		      (unsigned long long)k->truncated, (unsigned long long)(k->retries - retries1),
		      (unsigned long long)k->requests_written_off, (unsigned long long)(k->frames_lost - lost1));
	assert_int_equal(M.late_sent, 2);
	assert_int_equal(M.corrupted, 2);
	assert_int_equal(k->timeouts, 2);
	assert_int_equal(k->truncated, 1);
	assert_int_equal(k->retries, k->timeouts + k->crc_errors + k->truncated);
	assert_int_equal(k->requests_written_off, 0);
	assert_true(k->frames_lost - lost1 <= 11);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);
}

/* Over a link without a line (TCP): CONNECT until the connect completes, INIT then VER
 * (no COMM), tracking with every frame; a silent device gets a new connection, never a
 * break; a connect that never completes times out into the back-off. */
static void test_network_link(void **state)
{
	(void)state;
	setup_world(0, NULL);
	M.net = 1;
	M.connect_at = M.now + 30 * MS_;
	struct ndi_driver_config c = base_cfg(2);
	c.transport = &mock_net_ops;
	c.connect_timeout_ms = 200;
	assert_int_equal(start(&c), EC_OK);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_CONNECT);
	assert_int_equal(ndi_driver_events(&drv), POLLOUT);
	run_until(M.now + 20 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_CONNECT);
	run_until(M.now + 2000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(M.connects_finished, 1);
	assert_true(strncmp(M.cmds, "INIT VER PHSR ", 14) == 0); /* no COMM */
	assert_null(strstr(M.cmds, "COMM"));
	assert_int_equal(ndi_driver_baud(&drv), 0);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_true(n_frames > 100);
	assert_int_equal(k->frames_lost, 0);

	/* the device goes silent: retries, then a new connection (no break) */
	M.mute = 1;
	int64_t t_mute = M.now;
	run_until(M.now + 1500 * MS_);
	assert_int_equal(M.breaks, 0);
	assert_int_equal(k->breaks, 0);
	assert_true(k->reconnects >= 1);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING); /* n_open un-muted it */
	assert_int_equal(k->setups, 2);
	size_t before = n_frames;
	run_until(M.now + 1000 * MS_);
	assert_true(n_frames - before >= 59);
	assert_int_equal(k->frames_lost, 0);
	/* the gap is counted from the frame times: the silence, the back-off, the set-up */
	size_t s2 = 1;
	while (s2 < n_frames && frames[s2].session == frames[s2 - 1].session)
		s2++;
	assert_true(s2 < before);
	double gap_frames = (double)(frames[s2].t_frame_ns - frames[s2 - 1].t_frame_ns) * 60e-9 - 1;
	print_message("silent %.1f ms after the last frame: %.1f frame periods without a frame, %llu counted\n",
		      (double)(t_mute - frames[s2 - 1].t_frame_ns) / 1e6, gap_frames,
		      (unsigned long long)k->frames_lost_down);
	assert_true(gap_frames > 20); /* the silence alone: retries of 100 ms */
	assert_true(k->frames_lost_down >= (uint64_t)(gap_frames - 2) && k->frames_lost_down <= (uint64_t)(gap_frames + 2));

	/* a connect that never completes: CONNECT times out, counted, retried after the back-off */
	M.vanish = 1;
	M.connect_at = INT64_MAX;
	uint64_t fails = k->open_failures;
	run_until(M.now + 2000 * MS_); /* back-off 250, connect 200, back-off 500, connect 200 */
	print_message("open failures %llu -> %llu, state %s, %s\n", (unsigned long long)fails,
		      (unsigned long long)k->open_failures, ndi_driver_state_name(ndi_driver_state(&drv)),
		      ndi_driver_last_error(&drv));
	assert_true(k->open_failures >= fails + 2);
	assert_true(strstr(ndi_driver_last_error(&drv), "connect timed out") != NULL);
	assert_int_equal(M.breaks, 0);
	ndi_driver_stop(&drv);
}

/* Wired tools: PHSR:02 after the ROMs, then PINIT, PHINF, PENA for each, in handle
 * order, tools n_roms.. with the port and serial the device reports; none is written. */
static void test_wired_tools(void **state)
{
	(void)state;
	setup_world(0, NULL);
	dev.active = 2;
	sim_device_boot(&dev, M.now);
	struct ndi_driver_config c = base_cfg(1);
	assert_int_equal(start(&c), EC_OK);
	assert_int_equal(ndi_driver_n_tools(&drv), 1); /* before WIRED: the ROM files only */
	run_until(M.now + 1500 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_non_null(strstr(M.cmds, "PINIT PENA PHSR PINIT PHINF PENA PINIT PHINF PENA TSTART "));
	assert_int_equal(ndi_driver_n_tools(&drv), 3);
	struct ndi_tool_info ti, guard;
	memset(&guard, 0x5A, sizeof guard);
	ti = guard;
	assert_int_equal(ndi_driver_tool_info(&drv, 3, &ti), EC_EARG);
	assert_memory_equal(&ti, &guard, sizeof ti); /* untouched */
	assert_int_equal(ndi_driver_tool_info(&drv, 0, &ti), EC_OK);
	assert_int_equal(ti.wired, 0);
	assert_int_equal(ti.handle, 3); /* handles 1 and 2 are the wired tools' */
	assert_string_equal(ti.rom_path, rom_path[0]);
	for (uint32_t i = 1; i <= 2; i++) {
		char serial[16], port[4];
		snprintf(serial, sizeof serial, "3A1F%04X", (unsigned)i);
		snprintf(port, sizeof port, "%02u", (unsigned)i);
		assert_int_equal(ndi_driver_tool_info(&drv, i, &ti), EC_OK);
		assert_int_equal(ti.tool, (int)i);
		assert_int_equal(ti.wired, 1);
		assert_int_equal(ti.handle, i);
		assert_string_equal(ti.port, port);
		assert_string_equal(ti.serial, serial);
		assert_null(ti.rom_path);
	}
	assert_int_equal(dev.st.pvwr_commands, 12); /* the 752-byte ROM only */
	assert_true(n_frames > 30);
	const struct ndi_frame *f = &frames[n_frames - 1];
	assert_int_equal(f->n_tools, 3);
	for (uint32_t i = 0; i < 3; i++) {
		int want = f->tool[i].handle == 3 ? 0 : f->tool[i].handle;
		assert_int_equal(f->tool[i].tool, want);
		assert_int_equal(f->tool[i].status, NDI_HANDLE_VALID);
	}
	ndi_driver_stop(&drv);
}

/* Health: system status bits counted per frame (temperature out of range for 0.5 s),
 * per tool the out-of-volume samples (tool 1 for 0.5 s), reported MISSING. */
static void test_health_counts(void **state)
{
	(void)state;
	setup_world(0, NULL);
	dev.fault.sys_at = 0.5;
	dev.fault.sys_for = 0.5;
	dev.fault.sys_bits = NDI_SYS_TEMPERATURE;
	dev.fault.oov_at = 1.0;
	dev.fault.oov_for = 0.5;
	dev.fault.oov_tool = 1;
	struct ndi_driver_config c = base_cfg(2);
	assert_int_equal(start(&c), EC_OK);
	run_until(M.now + 3000 * MS_);
	const struct ndi_driver_health *h = ndi_driver_health(&drv);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(k->frames_lost, 0);
	assert_int_equal(h->frames, k->frames);
	print_message("temperature bit in %llu frames, tool 1 out of volume in %llu, of %llu\n",
		      (unsigned long long)h->sys_frames[9], (unsigned long long)h->tool[1].out_of_volume,
		      (unsigned long long)h->frames);
	assert_true(h->sys_frames[9] >= 29 && h->sys_frames[9] <= 31); /* 0.5 s at 60 Hz */
	for (int b = 0; b < NDI_SYS_BITS; b++)
		if (b != 9)
			assert_int_equal(h->sys_frames[b], 0);
	assert_int_equal(h->system_status, 0); /* the last reply: over */
	assert_true(h->tool[1].out_of_volume >= 29 && h->tool[1].out_of_volume <= 31);
	assert_int_equal(h->tool[1].missing, h->tool[1].out_of_volume);
	assert_int_equal(h->tool[0].out_of_volume, 0);
	assert_int_equal(h->tool[0].missing, 0);
	assert_int_equal(h->tool[0].valid, h->frames);
	assert_int_equal(h->tool[1].valid + h->tool[1].missing, h->frames);
	assert_int_equal(h->tool[0].status, NDI_HANDLE_VALID);
	assert_int_equal(h->tool[0].port_status, 0x31);
	assert_int_equal(h->foreign_samples, 0);
	assert_null(ndi_driver_health(NULL));
	ndi_driver_stop(&drv);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_setup_sequence),          cmocka_unit_test(test_tracking_map_and_wrap),
		cmocka_unit_test(test_no_malloc_while_tracking), cmocka_unit_test(test_timeout_retry_then_reconnect),
		cmocka_unit_test(test_port_vanishes_backoff),   cmocka_unit_test(test_comm_fallbacks),
		cmocka_unit_test(test_auto_tx_and_unexpected_reset), cmocka_unit_test(test_init_errors),
		cmocka_unit_test(test_calls_out_of_order),      cmocka_unit_test(test_queue_overrun),
		cmocka_unit_test(test_feed_api),               cmocka_unit_test(test_short_writes),
		cmocka_unit_test(test_frame_counter_jump),      cmocka_unit_test(test_noise_ends_quiet_wait),
		cmocka_unit_test(test_late_reply_keeps_pairing), cmocka_unit_test(test_network_link),
		cmocka_unit_test(test_wired_tools),     cmocka_unit_test(test_health_counts),
		cmocka_unit_test(test_bad_reply_while_draining), cmocka_unit_test(test_rest_of_broken_reply_skipped),
	};
	return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
