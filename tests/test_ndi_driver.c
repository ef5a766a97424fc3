/* test_ndi_driver.c — the driver state machine on a virtual clock (tests/ndi_mock.h:
 * polaris-sim's device model behind a mock transport): set-up, tracking, the
 * frame-number map, rate fallbacks, TX/BX choice, wired tools, health counts, the
 * network link, ndi_driver_init's return codes, and no malloc while tracking. Recovery
 * from timeouts, bad and late replies and a vanished port: test_ndi_recovery.c. */
#include "ec_test.h"

#include "ndi_mock.h"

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
	tracking_world(2, 2000);
	size_t before = n_frames;
	allocs = 0;
	count_allocs = 1;
	run_until(M.now + 3000 * MS_);
	count_allocs = 0;
	assert_true(n_frames - before >= 170);
	assert_int_equal(allocs, 0);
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
	tracking_world(1, 1500);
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
		cmocka_unit_test(test_no_malloc_while_tracking), cmocka_unit_test(test_comm_fallbacks),
		cmocka_unit_test(test_auto_tx_and_unexpected_reset), cmocka_unit_test(test_init_errors),
		cmocka_unit_test(test_calls_out_of_order),      cmocka_unit_test(test_queue_overrun),
		cmocka_unit_test(test_feed_api),               cmocka_unit_test(test_short_writes),
		cmocka_unit_test(test_frame_counter_jump),      cmocka_unit_test(test_network_link),
		cmocka_unit_test(test_wired_tools),             cmocka_unit_test(test_health_counts),
	};
	return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
