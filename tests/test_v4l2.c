/*
 * test_v4l2.c — the V4L2 source without a device: the pure helpers (format choice, YUYV
 * to grey, buffer verdicts, sequence gaps, back-off) and the whole state machine against
 * a fake device that answers the ioctls through v4l2_sys (open, format negotiation,
 * mmap streaming, error buffers, foreign clocks, sequence gaps, unplug with POLLHUP or
 * ENODEV, back-off and reopen, buffers held across a loss, MJPEG decoding).
 */
#include "ec_test.h"

#include "../src/io/v4l2_source.c"
#include "endocal/imgfile.h"

#define FW 64
#define FH 48
#define FBPL_GREY 80   /* padded rows: the zero-copy frame must carry the stride */

struct fake {
	int open_errno;
	int is_open;
	uint32_t caps;
	uint32_t formats[4], n_formats;
	uint32_t fmt, w, h, bpl, sizeimage;
	uint32_t ts_flags;           /* QUERYBUF/DQBUF time stamp type */
	uint32_t give_bufs;
	uint8_t mem[8][FW * FH * 2 + 4096];
	int queued[8], done[8], n_done, done_q[64];
	uint32_t done_flags[64], done_seq[64], done_used[64];
	int64_t done_t_ns[64];
	int streaming;
	int gone;                    /* unplugged: every ioctl fails with ENODEV */
	int maps, unmaps, opens, closes;
	unsigned long fail_req;      /* fault injection: the fail_nth call of this ioctl fails */
	int fail_nth, fail_calls, fail_errno;
	int mmap_fail_nth;           /* the nth mmap fails (0: none) */
};
static struct fake F;

static int fake_open(const char *path, int flags)
{
	(void)path;
	assert_true(flags & O_NONBLOCK);
	assert_true(flags & O_CLOEXEC);
	if (F.open_errno || F.gone) {
		errno = F.gone ? ENOENT : F.open_errno;
		return -1;
	}
	F.is_open = 1;
	F.opens++;
	return 42;
}

static int fake_close(int fd)
{
	assert_int_equal(fd, 42);
	F.is_open = 0;
	F.closes++;
	F.streaming = 0;
	/* closing the last fd frees the driver's queue, as vb2 does */
	for (int i = 0; i < 8; i++)
		F.queued[i] = 0;
	F.n_done = 0;
	return 0;
}

static uint32_t fake_bpl(uint32_t fmt)
{
	return fmt == V4L2_PIX_FMT_YUYV ? FW * 2 : fmt == V4L2_PIX_FMT_GREY ? FBPL_GREY : 0;
}

static int fake_ioctl(int fd, unsigned long req, void *arg)
{
	assert_int_equal(fd, 42);
	if (F.gone) {
		errno = ENODEV;
		return -1;
	}
	if (F.fail_req == req && ++F.fail_calls == F.fail_nth) {
		errno = F.fail_errno;
		return -1;
	}
	switch (req) {
	case VIDIOC_QUERYCAP: {
		struct v4l2_capability *c = arg;
		c->capabilities = F.caps | V4L2_CAP_DEVICE_CAPS;
		c->device_caps = F.caps;
		return 0;
	}
	case VIDIOC_ENUM_FMT: {
		struct v4l2_fmtdesc *d = arg;
		if (d->index >= F.n_formats) {
			errno = EINVAL;
			return -1;
		}
		d->pixelformat = F.formats[d->index];
		return 0;
	}
	case VIDIOC_G_FMT:
	case VIDIOC_S_FMT: {
		struct v4l2_format *f = arg;
		if (req == VIDIOC_S_FMT) {
			F.fmt = f->fmt.pix.pixelformat;
			/* like real drivers: the size is what the device can do */
		}
		f->fmt.pix.pixelformat = F.fmt;
		f->fmt.pix.width = FW;
		f->fmt.pix.height = FH;
		f->fmt.pix.bytesperline = fake_bpl(F.fmt);
		f->fmt.pix.sizeimage = F.fmt == V4L2_PIX_FMT_MJPEG ? 8192 : fake_bpl(F.fmt) * FH;
		F.sizeimage = f->fmt.pix.sizeimage;
		return 0;
	}
	case VIDIOC_S_PARM:
		return 0;
	case VIDIOC_REQBUFS: {
		struct v4l2_requestbuffers *r = arg;
		if (r->count)
			r->count = F.give_bufs ? F.give_bufs : r->count;
		return 0;
	}
	case VIDIOC_QUERYBUF: {
		struct v4l2_buffer *b = arg;
		b->flags = F.ts_flags;
		b->length = sizeof F.mem[0];
		b->m.offset = b->index * 4096;
		return 0;
	}
	case VIDIOC_QBUF: {
		struct v4l2_buffer *b = arg;
		assert_true(b->index < 8);
		assert_false(F.queued[b->index]);
		F.queued[b->index] = 1;
		return 0;
	}
	case VIDIOC_DQBUF: {
		struct v4l2_buffer *b = arg;
		if (!F.n_done) {
			errno = EAGAIN;
			return -1;
		}
		int i = F.done_q[0];
		b->index = (uint32_t)i;
		b->flags = F.done_flags[0];
		b->sequence = F.done_seq[0];
		b->bytesused = F.done_used[0];
		b->timestamp.tv_sec = F.done_t_ns[0] / 1000000000;
		b->timestamp.tv_usec = (F.done_t_ns[0] % 1000000000) / 1000;
		F.n_done--;
		memmove(F.done_q, F.done_q + 1, sizeof F.done_q[0] * F.n_done);
		memmove(F.done_flags, F.done_flags + 1, sizeof F.done_flags[0] * F.n_done);
		memmove(F.done_seq, F.done_seq + 1, sizeof F.done_seq[0] * F.n_done);
		memmove(F.done_used, F.done_used + 1, sizeof F.done_used[0] * F.n_done);
		memmove(F.done_t_ns, F.done_t_ns + 1, sizeof F.done_t_ns[0] * F.n_done);
		return 0;
	}
	case VIDIOC_STREAMON:
		F.streaming = 1;
		return 0;
	case VIDIOC_STREAMOFF:
		F.streaming = 0;
		for (int i = 0; i < 8; i++)
			F.queued[i] = 0;
		F.n_done = 0;
		return 0;
	}
	errno = ENOTTY;
	return -1;
}

static void *fake_mmap(void *addr, size_t len, int prot, int flags, int fd, off_t off)
{
	(void)addr;
	(void)prot;
	(void)flags;
	assert_int_equal(fd, 42);
	assert_true(len == sizeof F.mem[0]);
	if (F.mmap_fail_nth && F.maps + 1 == F.mmap_fail_nth) {
		F.mmap_fail_nth = 0;
		errno = ENOMEM;
		return MAP_FAILED;
	}
	F.maps++;
	return F.mem[off / 4096];
}

static int fake_munmap(void *addr, size_t len)
{
	(void)addr;
	(void)len;
	F.unmaps++;
	return 0;
}

static const struct v4l2_sys fake_sys = {fake_open, fake_close, fake_ioctl, fake_mmap, fake_munmap};

/* The driver fills the oldest queued buffer with a pattern and marks it done. */
static int fake_frame(uint32_t seq, uint32_t flags, int64_t t_ns, uint32_t used)
{
	for (int i = 0; i < 8; i++)
		if (F.queued[i]) {
			F.queued[i] = 0;
			if (F.fmt == V4L2_PIX_FMT_YUYV)
				for (int k = 0; k < FW * FH; k++) {
					F.mem[i][2 * k] = (uint8_t)(k + seq);
					F.mem[i][2 * k + 1] = 0x80;
				}
			else if (F.fmt == V4L2_PIX_FMT_GREY)
				for (int r = 0; r < FH; r++)
					for (int c = 0; c < FBPL_GREY; c++)
						F.mem[i][r * FBPL_GREY + c] = c < FW ? (uint8_t)(r * FW + c + seq) : 0xee;
			F.done_q[F.n_done] = i;
			F.done_flags[F.n_done] = flags | V4L2_BUF_FLAG_DONE;
			F.done_seq[F.n_done] = seq;
			F.done_used[F.n_done] = used ? used : F.sizeimage;
			F.done_t_ns[F.n_done] = t_ns;
			F.n_done++;
			return i;
		}
	return -1;
}

static void fake_reset(uint32_t fmt0, uint32_t fmt1)
{
	memset(&F, 0, sizeof F);
	F.caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
	F.formats[F.n_formats++] = fmt0;
	if (fmt1)
		F.formats[F.n_formats++] = fmt1;
	F.ts_flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
	v4l2_sys = &fake_sys;
}

static const uint32_t MONO = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;

static void test_helpers(void **state)
{
	(void)state;
	const uint32_t all[] = {V4L2_PIX_FMT_MJPEG, V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_GREY};
	const uint32_t two[] = {V4L2_PIX_FMT_MJPEG, V4L2_PIX_FMT_YUYV};
	const uint32_t mj[] = {V4L2_PIX_FMT_RGB24, V4L2_PIX_FMT_MJPEG};
	const uint32_t none[] = {V4L2_PIX_FMT_RGB24, V4L2_PIX_FMT_NV12};
	assert_int_equal(choose_format(all, 3, 0), V4L2_PIX_FMT_GREY);
	assert_int_equal(choose_format(two, 2, 0), V4L2_PIX_FMT_YUYV);   /* MJPEG only if nothing else */
	assert_int_equal(choose_format(mj, 2, 0), V4L2_PIX_FMT_MJPEG);
	assert_int_equal(choose_format(none, 2, 0), 0);
	assert_int_equal(choose_format(all, 0, 0), 0);
	assert_int_equal(choose_format(all, 3, IMAGE_FMT_MJPG), V4L2_PIX_FMT_MJPEG);
	assert_int_equal(choose_format(two, 2, IMAGE_FMT_GREY), 0);
	assert_int_equal(IMAGE_FMT_GREY, V4L2_PIX_FMT_GREY);
	assert_int_equal(IMAGE_FMT_YUYV, V4L2_PIX_FMT_YUYV);
	assert_int_equal(IMAGE_FMT_MJPG, V4L2_PIX_FMT_MJPEG);

	const uint8_t yuyv[2][8] = {{10, 1, 20, 2, 30, 3, 40, 4}, {50, 5, 60, 6, 70, 7, 80, 8}};
	uint8_t g[2][5];
	memset(g, 0xaa, sizeof g);
	yuyv_to_grey(&yuyv[0][0], 8, 4, 2, &g[0][0], 5);
	const uint8_t want[2][5] = {{10, 20, 30, 40, 0xaa}, {50, 60, 70, 80, 0xaa}};
	assert_memory_equal(g, want, sizeof g);   /* the stride's tail is untouched */

	assert_int_equal(buffer_verdict(MONO, 100, 100), BUF_OK);
	assert_int_equal(buffer_verdict(MONO | V4L2_BUF_FLAG_ERROR, 100, 100), BUF_ERROR);
	assert_int_equal(buffer_verdict(V4L2_BUF_FLAG_TIMESTAMP_COPY, 100, 100), BUF_CLOCK);
	assert_int_equal(buffer_verdict(V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN, 100, 100), BUF_CLOCK);
	assert_int_equal(buffer_verdict(MONO, 99, 100), BUF_SHORT);
	assert_int_equal(buffer_verdict(MONO, 0, 0), BUF_SHORT);

	assert_int_equal(seq_gap(5, 6), 0);
	assert_int_equal(seq_gap(5, 9), 3);
	assert_int_equal(seq_gap(UINT32_MAX, 0), 0);
	assert_int_equal(seq_gap(UINT32_MAX - 1, 1), 2);
	assert_int_equal(seq_gap(4, 4), 0);   /* repeated (seen from vivid under load) */
	assert_int_equal(seq_gap(9, 5), 0);   /* behind */
	assert_int_equal(seq_gap(0, UINT32_MAX), 0);

	int64_t b = 0;
	const int64_t seq[] = {100, 200, 400, 800, 1000, 1000};
	for (int k = 0; k < 6; k++) {
		b = backoff_next(b, 100, 1000);
		assert_true(b == seq[k]);
	}
	char s4[5];
	assert_string_equal(fourcc_str(V4L2_PIX_FMT_YUYV, s4), "YUYV");
	assert_string_equal(fourcc_str(0x01020304, s4), "????");
}

static struct image_source *open_fake(uint32_t fourcc)
{
	struct image_v4l2_config c = {.device = "/dev/video-fake", .fourcc = fourcc, .fps = 30};
	struct image_source *src = NULL;
	char err[IMAGE_ERR_LEN] = "";
	int rc = image_source_open_v4l2(&c, &src, err);
	if (rc)
		fail_msg("open: %s (%s)", ec_name(rc), err);
	return src;
}

static void test_yuyv_stream(void **state)
{
	(void)state;
	fake_reset(V4L2_PIX_FMT_MJPEG, V4L2_PIX_FMT_YUYV);
	struct image_source *src = open_fake(0);
	assert_int_equal(F.fmt, V4L2_PIX_FMT_YUYV);
	assert_true(F.streaming);
	assert_int_equal(F.maps, 4);
	assert_int_equal(image_source_fd(src), 42);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_STREAMING);
	struct image_frame f;
	assert_int_equal(image_source_take(src, &f), EC_EAGAIN);

	fake_frame(10, MONO, 5000000000 + 123456000, 0);
	assert_int_equal(image_source_take(src, &f), EC_OK);
	assert_int_equal(f.width, FW);
	assert_int_equal(f.height, FH);
	assert_int_equal(f.stride, FW);
	assert_int_equal(f.sequence, 10);
	assert_true(f.t_mono_ns == 5000000000 + 123456000);
	for (int k = 0; k < FW * FH; k++)
		assert_int_equal(f.grey[k], (uint8_t)(k + 10));
	/* converted: the driver buffer went straight back */
	int q = 0;
	for (int i = 0; i < 4; i++)
		q += F.queued[i];
	assert_int_equal(q, 4);
	assert_int_equal(image_source_release(src, &f), EC_OK);
	assert_int_equal(image_source_release(src, &f), EC_EARG);

	/* an error buffer, a foreign clock, a short one, then a gap of 2 (seq 11, 12 lost) */
	fake_frame(11, MONO | V4L2_BUF_FLAG_ERROR, 1, 0);
	fake_frame(12, V4L2_BUF_FLAG_TIMESTAMP_COPY, 2, 0);
	fake_frame(13, MONO, 3, 100);
	fake_frame(16, MONO, 4, 0);
	assert_int_equal(image_source_take(src, &f), EC_OK);
	assert_int_equal(f.sequence, 16);
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_int_equal(st.frames, 2);
	assert_int_equal(st.error_buffers, 2);
	assert_int_equal(st.dropped, 3 + 2);   /* three bad buffers + seq 14, 15 */
	assert_int_equal(st.held, 1);
	assert_non_null(strstr(image_source_last_error(src), "CLOCK_MONOTONIC"));
	image_source_release(src, &f);
	image_source_close(src);
	assert_int_equal(F.closes, 1);
	assert_int_equal(F.unmaps, 4);
}

static void test_grey_zero_copy_and_held_limit(void **state)
{
	(void)state;
	fake_reset(V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_GREY);
	struct image_source *src = open_fake(0);
	assert_int_equal(F.fmt, V4L2_PIX_FMT_GREY);
	struct image_frame f[IMAGE_MAX_HELD + 1];
	int idx[IMAGE_MAX_HELD + 1];
	for (int k = 0; k <= IMAGE_MAX_HELD; k++)
		idx[k] = fake_frame((uint32_t)k, MONO, 1000 + k, 0);
	for (int k = 0; k < IMAGE_MAX_HELD; k++) {
		assert_int_equal(image_source_take(src, &f[k]), EC_OK);
		assert_ptr_equal(f[k].grey, F.mem[idx[k]]);   /* no copy */
		assert_int_equal(f[k].stride, FBPL_GREY);
		assert_int_equal(f[k].grey[3 * FBPL_GREY + 5], (uint8_t)(3 * FW + 5 + k));
		assert_false(F.queued[idx[k]]);   /* held: not back with the driver */
	}
	f[IMAGE_MAX_HELD].sequence = 999;
	assert_int_equal(image_source_take(src, &f[IMAGE_MAX_HELD]), EC_ESTATE);
	assert_int_equal(f[IMAGE_MAX_HELD].sequence, 999);
	assert_int_equal(image_source_release(src, &f[1]), EC_OK);
	assert_true(F.queued[idx[1]]);
	assert_int_equal(image_source_take(src, &f[1]), EC_OK);
	assert_int_equal(f[1].sequence, IMAGE_MAX_HELD);
	struct image_frame forged = f[0];
	forged.slot ^= 1u << SLOT_GEN_SHIFT;
	assert_int_equal(image_source_release(src, &forged), EC_EARG);
	for (int k = 0; k < IMAGE_MAX_HELD; k++)
		assert_int_equal(image_source_release(src, &f[k]), EC_OK);
	image_source_close(src);
}

static void test_unplug_backoff_reopen(void **state)
{
	(void)state;
	fake_reset(V4L2_PIX_FMT_GREY, 0);
	struct image_v4l2_config c = {.device = "/dev/video-fake", .backoff_min_ns = 100, .backoff_max_ns = 350};
	struct image_source *src;
	assert_int_equal(image_source_open_v4l2(&c, &src, NULL), EC_OK);
	int i0 = fake_frame(1, MONO, 10, 0);
	struct image_frame held;
	assert_int_equal(image_source_take(src, &held), EC_OK);
	assert_int_equal(image_source_service(src, POLLIN, 1000), EC_OK);

	/* unplugged: poll says POLLERR|POLLHUP */
	F.gone = 1;
	assert_int_equal(image_source_service(src, POLLERR | POLLHUP, 1000), EC_ESTATE);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_LOST);
	assert_int_equal(image_source_fd(src), -1);
	assert_true(image_source_deadline_ns(src) == 1100);
	assert_non_null(strstr(image_source_last_error(src), "POLLHUP"));
	assert_non_null(strstr(image_source_last_error(src), "/dev/video-fake"));
	assert_int_equal(F.closes, 1);
	assert_int_equal(F.maps, 4 + IMAGE_MAX_HELD);   /* GREY's default: room for held frames */
	assert_int_equal(F.unmaps, F.maps - 1);        /* the held buffer stays mapped */
	assert_int_equal(held.grey[0], (uint8_t)(0 + 1));
	assert_ptr_equal(held.grey, F.mem[i0]);
	struct image_frame f;
	assert_int_equal(image_source_take(src, &f), EC_ESTATE);
	/* not yet due */
	assert_int_equal(image_source_service(src, 0, 1099), EC_OK);
	assert_int_equal(F.opens, 1);
	/* due, but a frame of the old stream is held: the reopen waits */
	assert_int_equal(image_source_service(src, 0, 1100), EC_OK);
	assert_int_equal(F.opens, 1);
	assert_true(image_source_deadline_ns(src) == 1200);
	assert_int_equal(image_source_release(src, &held), EC_OK);
	assert_int_equal(F.unmaps, F.maps);
	/* still gone: attempts back off 200, 350 (the cap), 350 */
	int64_t now = 1200;
	const int64_t wait[] = {200, 350, 350};
	for (int k = 0; k < 3; k++) {
		assert_int_equal(image_source_service(src, 0, now), EC_ESTATE);
		assert_true(image_source_deadline_ns(src) == now + wait[k]);
		now += wait[k];
	}
	/* plugged back in */
	F.gone = 0;
	assert_int_equal(image_source_service(src, 0, now), EC_OK);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_STREAMING);
	assert_int_equal(image_source_fd(src), 42);
	assert_true(image_source_deadline_ns(src) == INT64_MAX);
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_int_equal(st.losses, 1);
	assert_int_equal(st.reopens, 1);
	assert_int_equal(st.held, 0);
	fake_frame(0, MONO, 20, 0);   /* a new stream starts its sequence anew: no gap counted */
	assert_int_equal(image_source_take(src, &f), EC_OK);
	image_source_release(src, &f);
	image_source_get_stats(src, &st);
	assert_int_equal(st.dropped, 0);

	/* ENODEV from DQBUF in take: lost as well, back-off restarted at the minimum */
	fake_frame(1, MONO, 30, 0);
	F.gone = 1;
	assert_int_equal(image_source_take(src, &f), EC_ESTATE);
	assert_int_equal(image_source_state(src), IMAGE_SOURCE_LOST);
	assert_non_null(strstr(image_source_last_error(src), "VIDIOC_DQBUF"));
	image_source_get_stats(src, &st);
	assert_int_equal(st.losses, 2);
	image_source_close(src);
}

static void test_open_failures(void **state)
{
	(void)state;
	char err[IMAGE_ERR_LEN];
	struct image_source *src = (struct image_source *)0x1;
	struct image_v4l2_config c = {.device = "/dev/video-fake"};

	fake_reset(V4L2_PIX_FMT_YUYV, 0);
	F.open_errno = ENOENT;
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_ENOTFOUND);
	assert_non_null(strstr(err, "/dev/video-fake"));
	F.open_errno = EACCES;
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_ESYS);
	assert_non_null(strstr(err, "ermission"));

	fake_reset(V4L2_PIX_FMT_YUYV, 0);
	F.caps = V4L2_CAP_VIDEO_OUTPUT | V4L2_CAP_STREAMING;
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_EDEVICE);
	assert_non_null(strstr(err, "capture"));
	assert_int_equal(F.closes, 1);

	fake_reset(V4L2_PIX_FMT_RGB24, V4L2_PIX_FMT_NV12);
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_EDEVICE);
	assert_non_null(strstr(err, "pixel format"));

	fake_reset(V4L2_PIX_FMT_YUYV, 0);
	c.fourcc = IMAGE_FMT_GREY;   /* forced, not offered */
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_EDEVICE);
	c.fourcc = 0;

	fake_reset(V4L2_PIX_FMT_YUYV, 0);
	F.ts_flags = V4L2_BUF_FLAG_TIMESTAMP_COPY;
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_EDEVICE);
	assert_non_null(strstr(err, "CLOCK_MONOTONIC"));
	assert_int_equal(F.maps, F.unmaps);
	assert_int_equal(F.closes, 1);

	fake_reset(V4L2_PIX_FMT_GREY, 0);
	F.give_bufs = 2;   /* GREY holds up to IMAGE_MAX_HELD buffers: 2 is too few */
	assert_int_equal(image_source_open_v4l2(&c, &src, err), EC_EDEVICE);
	assert_non_null(strstr(err, "VIDIOC_REQBUFS"));

	struct image_v4l2_config bad = c;
	bad.n_buffers = 9;
	assert_int_equal(image_source_open_v4l2(&bad, &src, err), EC_EARG);
	bad = c;
	bad.width = 640;
	assert_int_equal(image_source_open_v4l2(&bad, &src, err), EC_EARG);
	bad = c;
	bad.fourcc = IMAGE_FOURCC('R', 'G', 'B', '3');
	assert_int_equal(image_source_open_v4l2(&bad, &src, err), EC_EARG);
	bad = c;
	bad.device = NULL;
	assert_int_equal(image_source_open_v4l2(&bad, &src, err), EC_EARG);
	assert_int_equal(image_source_open_v4l2(NULL, &src, err), EC_EARG);
	assert_true(src == (struct image_source *)0x1);
}

/* Every step of open failing in turn: the status says what kind of failure, the message
 * names the call, and nothing leaks (every mapping unmapped, the fd closed, not
 * streaming). REQBUFS with EINVAL is "no MMAP streaming" (a device fault), with ENOMEM
 * an OS failure. */
static void test_open_fault_paths(void **state)
{
	(void)state;
	struct step {
		unsigned long req;
		int nth, err, rc;
		const char *name;
	} steps[] = {
		{VIDIOC_QUERYCAP, 1, EINVAL, EC_EDEVICE, "VIDIOC_QUERYCAP"},
		{VIDIOC_G_FMT, 1, EIO, EC_ESYS, "VIDIOC_G_FMT"},
		{VIDIOC_S_FMT, 1, EBUSY, EC_ESYS, "VIDIOC_S_FMT"},
		{VIDIOC_REQBUFS, 1, EINVAL, EC_EDEVICE, "VIDIOC_REQBUFS"},
		{VIDIOC_REQBUFS, 1, ENOMEM, EC_ESYS, "VIDIOC_REQBUFS"},
		{VIDIOC_QUERYBUF, 3, EINVAL, EC_ESYS, "VIDIOC_QUERYBUF 2"},
		{VIDIOC_QBUF, 2, EINVAL, EC_ESYS, "VIDIOC_QBUF 1"},
		{VIDIOC_STREAMON, 1, EIO, EC_ESYS, "VIDIOC_STREAMON"},
		{0, 0, 0, EC_ESYS, "mmap buffer 2"},   /* the third mmap fails */
	};
	for (unsigned k = 0; k < sizeof steps / sizeof steps[0]; k++) {
		fake_reset(V4L2_PIX_FMT_YUYV, 0);
		F.fail_req = steps[k].req;
		F.fail_nth = steps[k].nth;
		F.fail_errno = steps[k].err;
		if (!steps[k].req)
			F.mmap_fail_nth = 3;
		struct image_v4l2_config c = {.device = "/dev/video-fake"};
		struct image_source *src = (struct image_source *)0x1;
		char err[IMAGE_ERR_LEN] = "";
		assert_int_equal(image_source_open_v4l2(&c, &src, err), steps[k].rc);
		assert_true(src == (struct image_source *)0x1);
		if (!strstr(err, steps[k].name))
			fail_msg("step %u: \"%s\" does not name %s", k, err, steps[k].name);
		assert_int_equal(F.maps, F.unmaps);
		assert_int_equal(F.opens, F.closes);
		assert_int_equal(F.is_open, 0);
		assert_int_equal(F.streaming, 0);
	}
}

static void test_mjpeg(void **state)
{
	(void)state;
	fake_reset(V4L2_PIX_FMT_MJPEG, 0);
	struct image_source *src = open_fake(0);
	assert_int_equal(F.fmt, V4L2_PIX_FMT_MJPEG);
	/* a real JPEG of a gradient, written by imgfile (TurboJPEG) */
	static uint8_t g[FW * FH];
	for (int k = 0; k < FW * FH; k++)
		g[k] = (uint8_t)(k % FW * 4);
	char p[128];
	snprintf(p, sizeof p, "/tmp/endocal-test-v4l2-%d.jpg", (int)getpid());
	assert_int_equal(imgfile_write(p, g, FW, FH, FW), EC_OK);
	FILE *fp = fopen(p, "rb");
	assert_non_null(fp);
	int i = fake_frame(1, MONO, 7, 0);
	size_t n = fread(F.mem[i], 1, sizeof F.mem[i], fp);
	fclose(fp);
	unlink(p);
	F.done_used[0] = (uint32_t)n;
	struct image_frame f;
	assert_int_equal(image_source_take(src, &f), EC_OK);
	for (int k = 0; k < FW * FH; k += 37)
		assert_true(abs((int)f.grey[k] - (int)g[k]) <= 6);
	image_source_release(src, &f);
	/* a truncated one is dropped as an error buffer */
	i = fake_frame(2, MONO, 8, 0);
	memmove(F.mem[i], F.mem[i ^ 1], 64);
	F.mem[i][0] = 0xff;
	F.mem[i][1] = 0xd8;
	F.done_used[0] = 64;
	assert_int_equal(image_source_take(src, &f), EC_EAGAIN);
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	assert_int_equal(st.error_buffers, 1);
	assert_int_equal(st.dropped, 1);
	image_source_close(src);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_helpers),
		cmocka_unit_test(test_yuyv_stream),
		cmocka_unit_test(test_grey_zero_copy_and_held_limit),
		cmocka_unit_test(test_unplug_backoff_reopen),
		cmocka_unit_test(test_open_failures),
		cmocka_unit_test(test_open_fault_paths),
		cmocka_unit_test(test_mjpeg),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
