/*
 * v4l2_source.c — a V4L2 camera as an image source: the only file that includes
 * <linux/videodev2.h>.
 *
 * Streaming I/O with mmap buffers on a non-blocking fd (platform notes): QUERYCAP
 * (device_caps when present), ENUM_FMT, S_FMT with read-back of bytesperline and
 * sizeimage, optional S_PARM, REQBUFS MMAP, QUERYBUF + mmap, QBUF all, STREAMON; then
 * each take is one DQBUF (EAGAIN: nothing ready).
 *
 * Pixel formats, in order of preference when not forced: GREY (no copy: the frame IS the
 * driver's buffer, which stays dequeued until release), YUYV (the Y bytes are copied
 * once into one of IMAGE_MAX_HELD grey buffers and the driver buffer is re-queued at
 * once), MJPEG only when nothing else is offered (decoded once, straight into a grey
 * buffer, by TurboJPEG through jpeg.h; the decoder is created with the buffers). Every
 * buffer is checked: V4L2_BUF_FLAG_ERROR, a short payload or an undecodable MJPEG frame
 * -> dropped and counted; a time stamp that is not V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC ->
 * dropped and reported (the device is refused at open already when QUERYBUF says so);
 * sequence gaps are added to the dropped count.
 *
 * Loss and recovery: POLLERR/POLLHUP/POLLNVAL in service, or ENODEV/EIO (or any other
 * DQBUF/QBUF failure) in take, close the fd and unmap every buffer the caller does not
 * hold (a held buffer is unmapped when released: the pixels stay valid until then), set
 * state LOST and schedule a reopen after a back-off that doubles from backoff_min to
 * backoff_max and resets on success. A reopen waits until no old buffer is held.
 *
 * Testability: all OS calls go through `v4l2_sys` (open, close, ioctl, mmap, munmap), so
 * tests/test_v4l2.c includes this file and drives the whole state machine against a fake
 * device; the pure helpers (format choice, YUYV -> grey, buffer verdict, sequence gaps,
 * back-off) are static functions tested directly.
 */
#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/image_source.h"
#include "endocal/jpeg.h"
#include "image_source_impl.h"

#define V4L2_MAX_BUFS 8
#define SLOT_POOL 0x800u   /* slot bit: a converted grey buffer, not a driver buffer */
#define SLOT_IDX 0x7ffu
#define SLOT_GEN_SHIFT 12

struct v4l2_sys {
	int (*open)(const char *path, int flags);
	int (*close)(int fd);
	int (*ioctl)(int fd, unsigned long req, void *arg);
	void *(*mmap)(void *addr, size_t len, int prot, int flags, int fd, off_t off);
	int (*munmap)(void *addr, size_t len);
};

static int os_open(const char *path, int flags)
{
	return open(path, flags);
}
static int os_ioctl(int fd, unsigned long req, void *arg)
{
	int r;
	do
		r = ioctl(fd, req, arg);
	while (r < 0 && errno == EINTR);
	return r;
}
static const struct v4l2_sys v4l2_sys_os = {os_open, close, os_ioctl, mmap, munmap};
static const struct v4l2_sys *v4l2_sys = &v4l2_sys_os;

struct v4l2_buf {
	void *start;
	size_t len;
	int mapped;
	int held;          /* dequeued and handed to the caller (GREY, zero copy) */
	uint32_t gen;      /* generation it was mapped in */
};

struct v4l2_src {
	struct image_source base;
	struct image_v4l2_config cfg;
	char device[256];
	int fd;
	uint32_t gen;               /* incremented at every (re)open */
	uint32_t fourcc, width, height, bytesperline, sizeimage;
	uint32_t n_bufs;
	struct v4l2_buf buf[V4L2_MAX_BUFS];
	uint32_t queued;            /* buffers owned by the driver */
	uint8_t *pool[IMAGE_MAX_HELD];
	int pool_held[IMAGE_MAX_HELD];
	size_t pool_size;
	struct jpeg_codec *jpeg;    /* MJPEG only */
	int have_seq;
	uint32_t last_seq;
	int64_t backoff_ns;
};

/* ---- pure helpers ---- */

/* The format to use from the device's list: the forced one if offered, else GREY, then
 * YUYV, then MJPEG. 0 when none fits. */
static uint32_t choose_format(const uint32_t *offered, uint32_t n, uint32_t forced)
{
	static const uint32_t pref[] = {V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_MJPEG};
	for (uint32_t p = 0; p < sizeof pref / sizeof pref[0]; p++) {
		if (forced && forced != pref[p])
			continue;
		for (uint32_t i = 0; i < n; i++)
			if (offered[i] == pref[p])
				return pref[p];
	}
	return 0;
}

/* Y of YUYV (Y0 U Y1 V): every other byte. The one copy on the way to the vision step. */
static void yuyv_to_grey(const uint8_t *src, uint32_t bytesperline, uint32_t w, uint32_t h, uint8_t *dst,
			 uint32_t dst_stride)
{
	for (uint32_t r = 0; r < h; r++) {
		const uint8_t *s = src + (size_t)r * bytesperline;
		uint8_t *d = dst + (size_t)r * dst_stride;
		for (uint32_t c = 0; c < w; c++)
			d[c] = s[2 * c];
	}
}

enum buf_verdict { BUF_OK, BUF_ERROR, BUF_SHORT, BUF_CLOCK };

static enum buf_verdict buffer_verdict(uint32_t flags, uint32_t bytesused, uint32_t need)
{
	if (flags & V4L2_BUF_FLAG_ERROR)
		return BUF_ERROR;
	if ((flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) != V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC)
		return BUF_CLOCK;
	if (bytesused < need || bytesused == 0)
		return BUF_SHORT;
	return BUF_OK;
}

/* Frames missing between two sequence numbers (wrapping at 2^32). A number that does not
 * advance (repeated, or behind by up to 2^31: vivid repeats one when its thread lags under
 * load) is no loss: 0, not ~2^32 added to the dropped count. */
static uint32_t seq_gap(uint32_t last, uint32_t now)
{
	uint32_t d = now - last;
	return d == 0 || d > 0x80000000u ? 0 : d - 1u;
}

static int64_t backoff_next(int64_t cur, int64_t min_ns, int64_t max_ns)
{
	if (cur < min_ns)
		return min_ns;
	return cur >= max_ns / 2 ? max_ns : 2 * cur;
}

static const char *fourcc_str(uint32_t f, char out[5])
{
	for (int i = 0; i < 4; i++) {
		char ch = (char)((f >> (8 * i)) & 0xff);
		out[i] = (ch >= 32 && ch < 127) ? ch : '?';
	}
	out[4] = '\0';
	return out;
}

/* ---- device ---- */

static void seterr(struct v4l2_src *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void seterr(struct v4l2_src *s, const char *fmt, ...)
{
	char msg[IMAGE_ERR_LEN - 64];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	image_source_set_error(&s->base, "%.60s: %s", s->device, msg);
}

static int xioctl(struct v4l2_src *s, unsigned long req, void *arg)
{
	return v4l2_sys->ioctl(s->fd, req, arg);
}

/* Unmaps what nobody holds, closes the fd. Held buffers stay mapped until released. */
static void teardown(struct v4l2_src *s)
{
	if (s->fd >= 0) {
		enum v4l2_buf_type t = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		xioctl(s, VIDIOC_STREAMOFF, &t);
	}
	for (uint32_t i = 0; i < V4L2_MAX_BUFS; i++)
		if (s->buf[i].mapped && !s->buf[i].held) {
			v4l2_sys->munmap(s->buf[i].start, s->buf[i].len);
			s->buf[i].mapped = 0;
		}
	if (s->fd >= 0)
		v4l2_sys->close(s->fd);
	s->fd = -1;
	s->base.fd = -1;
	s->queued = 0;
	s->have_seq = 0;
}

static int old_buffers_held(const struct v4l2_src *s)
{
	for (uint32_t i = 0; i < V4L2_MAX_BUFS; i++)
		if (s->buf[i].held)
			return 1;
	return 0;
}

/* Gives buffer index to the driver. Returns 0 or -errno. */
static int requeue(struct v4l2_src *s, uint32_t index)
{
	struct v4l2_buffer b;
	memset(&b, 0, sizeof b);
	b.index = index;
	b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	b.memory = V4L2_MEMORY_MMAP;
	if (xioctl(s, VIDIOC_QBUF, &b) < 0)
		return -errno;
	s->queued++;
	return 0;
}

/* Opens and starts streaming. On failure everything is torn down and s->base.err says why. */
static int start(struct v4l2_src *s)
{
	int rc;
	s->fd = v4l2_sys->open(s->device, O_RDWR | O_NONBLOCK | O_CLOEXEC);
	if (s->fd < 0) {
		int e = errno;
		seterr(s, "open: %s", strerror(e));
		return e == ENOENT ? EC_ENOTFOUND : EC_ESYS;
	}
	struct v4l2_capability cap;
	memset(&cap, 0, sizeof cap);
	if (xioctl(s, VIDIOC_QUERYCAP, &cap) < 0) {
		seterr(s, "VIDIOC_QUERYCAP: %s (not a V4L2 device?)", strerror(errno));
		rc = EC_EDEVICE;
		goto fail;
	}
	uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
	if (!(caps & V4L2_CAP_VIDEO_CAPTURE) || !(caps & V4L2_CAP_STREAMING)) {
		seterr(s, "not a streaming video capture device (device_caps 0x%08x)", caps);
		rc = EC_EDEVICE;
		goto fail;
	}
	uint32_t offered[32], n_off = 0;
	for (uint32_t i = 0; i < 32; i++) {
		struct v4l2_fmtdesc fd;
		memset(&fd, 0, sizeof fd);
		fd.index = i;
		fd.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		if (xioctl(s, VIDIOC_ENUM_FMT, &fd) < 0)
			break;
		offered[n_off++] = fd.pixelformat;
	}
	uint32_t want = choose_format(offered, n_off, s->cfg.fourcc);
	if (!want) {
		char a[5];
		seterr(s, "no usable pixel format (%s): GREY, YUYV or MJPEG needed; %u formats offered",
		       s->cfg.fourcc ? fourcc_str(s->cfg.fourcc, a) : "automatic", n_off);
		rc = EC_EDEVICE;
		goto fail;
	}
	struct v4l2_format fmt;
	memset(&fmt, 0, sizeof fmt);
	fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	if (xioctl(s, VIDIOC_G_FMT, &fmt) < 0) {
		seterr(s, "VIDIOC_G_FMT: %s", strerror(errno));
		rc = EC_ESYS;
		goto fail;
	}
	if (s->cfg.width && s->cfg.height) {
		fmt.fmt.pix.width = s->cfg.width;
		fmt.fmt.pix.height = s->cfg.height;
	}
	fmt.fmt.pix.pixelformat = want;
	fmt.fmt.pix.field = V4L2_FIELD_NONE;
	fmt.fmt.pix.bytesperline = 0;
	if (xioctl(s, VIDIOC_S_FMT, &fmt) < 0) {
		seterr(s, "VIDIOC_S_FMT: %s", strerror(errno));
		rc = EC_ESYS;
		goto fail;
	}
	/* the driver may adjust everything: what it read back is what we get */
	struct v4l2_pix_format *px = &fmt.fmt.pix;
	uint32_t bpp = want == V4L2_PIX_FMT_YUYV ? 2 : 1;
	if (px->pixelformat != want || px->width == 0 || px->height == 0 ||
	    (uint64_t)px->width * px->height > IMAGE_MAX_PIXELS ||
	    (want != V4L2_PIX_FMT_MJPEG && (px->bytesperline < px->width * bpp ||
					   px->sizeimage < (uint64_t)px->bytesperline * px->height))) {
		char a[5];
		seterr(s, "VIDIOC_S_FMT gave %s %ux%u, bytesperline %u, sizeimage %u: unusable",
		       fourcc_str(px->pixelformat, a), px->width, px->height, px->bytesperline, px->sizeimage);
		rc = EC_EDEVICE;
		goto fail;
	}
	if (s->base.width && (s->base.width != px->width || s->base.height != px->height)) {
		seterr(s, "after reopening the size is %ux%u, was %ux%u", px->width, px->height, s->base.width,
		       s->base.height);
		rc = EC_EDEVICE;
		goto fail;
	}
	s->fourcc = want;
	s->width = px->width;
	s->height = px->height;
	s->bytesperline = px->bytesperline;
	s->sizeimage = px->sizeimage;
	if (s->cfg.fps) {
		struct v4l2_streamparm parm;
		memset(&parm, 0, sizeof parm);
		parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		parm.parm.capture.timeperframe.numerator = 1;
		parm.parm.capture.timeperframe.denominator = s->cfg.fps;
		xioctl(s, VIDIOC_S_PARM, &parm);   /* a hint: drivers without it keep their rate */
	}
	struct v4l2_requestbuffers req;
	memset(&req, 0, sizeof req);
	/* GREY frames are the driver's buffers and stay dequeued while held: give the
	 * driver IMAGE_MAX_HELD more so it never starves while the daemon holds frames */
	req.count = s->cfg.n_buffers ? s->cfg.n_buffers : want == V4L2_PIX_FMT_GREY ? 4 + IMAGE_MAX_HELD : 4;
	req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	req.memory = V4L2_MEMORY_MMAP;
	if (xioctl(s, VIDIOC_REQBUFS, &req) < 0) {
		int e = errno;   /* seterr's formatting may change errno */
		seterr(s, "VIDIOC_REQBUFS: %s", strerror(e));
		rc = e == EINVAL ? EC_EDEVICE : EC_ESYS;
		goto fail;
	}
	/* IMAGE_MAX_HELD GREY frames may be held, and the driver needs one to fill */
	if (req.count < 2 || req.count > V4L2_MAX_BUFS ||
	    (want == V4L2_PIX_FMT_GREY && req.count < IMAGE_MAX_HELD + 1)) {
		seterr(s, "VIDIOC_REQBUFS gave %u buffers", req.count);
		rc = EC_EDEVICE;
		goto fail;
	}
	s->n_bufs = req.count;
	s->gen++;
	for (uint32_t i = 0; i < s->n_bufs; i++) {
		struct v4l2_buffer b;
		memset(&b, 0, sizeof b);
		b.index = i;
		b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		b.memory = V4L2_MEMORY_MMAP;
		if (xioctl(s, VIDIOC_QUERYBUF, &b) < 0) {
			seterr(s, "VIDIOC_QUERYBUF %u: %s", i, strerror(errno));
			rc = EC_ESYS;
			goto fail;
		}
		if ((b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) != V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) {
			seterr(s, "buffer time stamps are not CLOCK_MONOTONIC (flags 0x%08x): they cannot be paired "
				  "with tracker time",
			       b.flags);
			rc = EC_EDEVICE;
			goto fail;
		}
		if (b.length < (want == V4L2_PIX_FMT_MJPEG ? 1 : s->sizeimage)) {
			seterr(s, "VIDIOC_QUERYBUF %u: length %u below sizeimage %u", i, b.length, s->sizeimage);
			rc = EC_EDEVICE;
			goto fail;
		}
		void *p = v4l2_sys->mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, s->fd, b.m.offset);
		if (p == MAP_FAILED) {
			seterr(s, "mmap buffer %u: %s", i, strerror(errno));
			rc = EC_ESYS;
			goto fail;
		}
		s->buf[i] = (struct v4l2_buf){p, b.length, 1, 0, s->gen};
	}
	for (uint32_t i = 0; i < s->n_bufs; i++) {
		int e = requeue(s, i);
		if (e) {
			seterr(s, "VIDIOC_QBUF %u: %s", i, strerror(-e));
			rc = EC_ESYS;
			goto fail;
		}
	}
	enum v4l2_buf_type t = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	if (xioctl(s, VIDIOC_STREAMON, &t) < 0) {
		seterr(s, "VIDIOC_STREAMON: %s", strerror(errno));
		rc = EC_ESYS;
		goto fail;
	}
	if (want != V4L2_PIX_FMT_GREY && !s->pool[0]) {
		s->pool_size = (size_t)s->width * s->height;
		for (int i = 0; i < IMAGE_MAX_HELD; i++) {
			s->pool[i] = malloc(s->pool_size);
			if (!s->pool[i]) {
				seterr(s, "out of memory");
				rc = EC_ESYS;
				goto fail;
			}
		}
	}
	if (want == V4L2_PIX_FMT_MJPEG && !s->jpeg && jpeg_codec_create(&s->jpeg) != EC_OK) {
		seterr(s, "out of memory (JPEG decoder)");
		rc = EC_ESYS;
		goto fail;
	}
	s->base.fd = s->fd;
	s->base.width = s->width;
	s->base.height = s->height;
	s->base.state = IMAGE_SOURCE_STREAMING;
	s->base.deadline_ns = INT64_MAX;
	s->have_seq = 0;
	return EC_OK;
fail:
	teardown(s);
	return rc;
}

static void lose(struct v4l2_src *s, int64_t now_ns)
{
	teardown(s);
	s->base.stats.losses++;
	s->base.state = IMAGE_SOURCE_LOST;
	s->backoff_ns = backoff_next(s->backoff_ns, s->cfg.backoff_min_ns, s->cfg.backoff_max_ns);
	s->base.deadline_ns = now_ns + s->backoff_ns;
}

static int v4l2_take(struct image_source *base, struct image_frame *out)
{
	struct v4l2_src *s = (struct v4l2_src *)base;
	if (base->state != IMAGE_SOURCE_STREAMING)
		return EC_ESTATE;
	if (base->stats.held >= IMAGE_MAX_HELD) {
		image_source_set_error(base, "%d frames are held: release one before taking the next", IMAGE_MAX_HELD);
		return EC_ESTATE;
	}
	for (uint32_t tries = 0; tries <= s->n_bufs; tries++) {
		struct v4l2_buffer b;
		memset(&b, 0, sizeof b);
		b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		b.memory = V4L2_MEMORY_MMAP;
		if (xioctl(s, VIDIOC_DQBUF, &b) < 0) {
			int e = errno;
			if (e == EAGAIN)
				return EC_EAGAIN;
			seterr(s, "VIDIOC_DQBUF: %s%s", strerror(e),
			       e == ENODEV ? " (unplugged?)" : "; closing and reopening the device");
			lose(s, image_now_ns());
			return EC_ESTATE;
		}
		if (b.index >= s->n_bufs) {
			seterr(s, "VIDIOC_DQBUF returned buffer %u of %u", b.index, s->n_bufs);
			lose(s, image_now_ns());
			return EC_ESTATE;
		}
		s->queued--;
		/* sequence gaps: frames the driver had no buffer for */
		if (s->have_seq)
			base->stats.dropped += seq_gap(s->last_seq, b.sequence);
		s->have_seq = 1;
		s->last_seq = b.sequence;
		uint32_t need = s->fourcc == V4L2_PIX_FMT_MJPEG ? 1 : s->bytesperline * s->height;
		enum buf_verdict v = buffer_verdict(b.flags, b.bytesused, need);
		int p = -1;
		if (v == BUF_OK && s->fourcc != V4L2_PIX_FMT_GREY) {
			for (int i = 0; i < IMAGE_MAX_HELD; i++)
				if (!s->pool_held[i]) {
					p = i;
					break;
				}
			if (s->fourcc == V4L2_PIX_FMT_YUYV)
				yuyv_to_grey(s->buf[b.index].start, s->bytesperline, s->width, s->height, s->pool[p],
					     s->width);
			else if (jpeg_decode_grey(s->jpeg, s->buf[b.index].start, b.bytesused, s->pool[p], s->width,
						  s->height, s->width) != EC_OK)
				v = BUF_ERROR;
		}
		if (v != BUF_OK) {
			base->stats.dropped++;
			if (v == BUF_ERROR || v == BUF_SHORT)
				base->stats.error_buffers++;
			else
				seterr(s, "buffer %u: time stamp not CLOCK_MONOTONIC (flags 0x%08x): dropped", b.index,
				       b.flags);
			int e = requeue(s, b.index);
			if (e) {
				seterr(s, "VIDIOC_QBUF %u: %s", b.index, strerror(-e));
				lose(s, image_now_ns());
				return EC_ESTATE;
			}
			continue;
		}
		struct image_frame f;
		memset(&f, 0, sizeof f);
		f.width = s->width;
		f.height = s->height;
		f.t_mono_ns = (int64_t)b.timestamp.tv_sec * 1000000000 + (int64_t)b.timestamp.tv_usec * 1000;
		f.sequence = b.sequence;
		if (s->fourcc == V4L2_PIX_FMT_GREY) {
			f.grey = s->buf[b.index].start;
			f.stride = s->bytesperline;
			f.slot = (s->gen << SLOT_GEN_SHIFT) | b.index;
			s->buf[b.index].held = 1;
		} else {
			f.grey = s->pool[p];
			f.stride = s->width;
			f.slot = (s->gen << SLOT_GEN_SHIFT) | SLOT_POOL | (uint32_t)p;
			s->pool_held[p] = 1;
			int e = requeue(s, b.index);
			if (e) {
				s->pool_held[p] = 0;
				seterr(s, "VIDIOC_QBUF %u: %s", b.index, strerror(-e));
				lose(s, image_now_ns());
				return EC_ESTATE;
			}
		}
		base->stats.frames++;
		base->stats.held++;
		*out = f;
		return EC_OK;
	}
	return EC_EAGAIN;
}

static int v4l2_release(struct image_source *base, const struct image_frame *f)
{
	struct v4l2_src *s = (struct v4l2_src *)base;
	uint32_t idx = f->slot & SLOT_IDX, gen = f->slot >> SLOT_GEN_SHIFT;
	if (f->slot & SLOT_POOL) {
		if (idx >= IMAGE_MAX_HELD || !s->pool_held[idx] || f->grey != s->pool[idx])
			return EC_EARG;
		s->pool_held[idx] = 0;
		base->stats.held--;
		return EC_OK;
	}
	if (idx >= V4L2_MAX_BUFS || !s->buf[idx].held || s->buf[idx].gen != gen || f->grey != s->buf[idx].start)
		return EC_EARG;
	s->buf[idx].held = 0;
	base->stats.held--;
	if (gen != s->gen || base->state != IMAGE_SOURCE_STREAMING) {
		/* taken before a loss: its mapping outlived the fd; now it can go */
		v4l2_sys->munmap(s->buf[idx].start, s->buf[idx].len);
		s->buf[idx].mapped = 0;
		return EC_OK;
	}
	int e = requeue(s, idx);
	if (e) {
		seterr(s, "VIDIOC_QBUF %u: %s", idx, strerror(-e));
		lose(s, image_now_ns());
	}
	return EC_OK;
}

static int v4l2_service(struct image_source *base, short revents, int64_t now_ns)
{
	struct v4l2_src *s = (struct v4l2_src *)base;
	if (base->state == IMAGE_SOURCE_STREAMING) {
		if (!(revents & (POLLERR | POLLHUP | POLLNVAL)))
			return EC_OK;
		/* vb2 also raises POLLERR when no buffer is queued; with IMAGE_MAX_HELD < n_bufs
		 * one always is, so an error here is the device's */
		seterr(s, "poll: %s%s%s; closing and reopening the device", (revents & POLLERR) ? "POLLERR " : "",
		       (revents & POLLHUP) ? "POLLHUP " : "", (revents & POLLNVAL) ? "POLLNVAL" : "");
		lose(s, now_ns);
		return EC_ESTATE;
	}
	if (base->state != IMAGE_SOURCE_LOST || now_ns < base->deadline_ns)
		return EC_OK;
	if (old_buffers_held(s)) {
		base->deadline_ns = now_ns + s->cfg.backoff_min_ns;
		return EC_OK;
	}
	int rc = start(s);
	if (rc == EC_OK) {
		base->stats.reopens++;
		s->backoff_ns = 0;
		return EC_OK;
	}
	base->state = IMAGE_SOURCE_LOST;
	s->backoff_ns = backoff_next(s->backoff_ns, s->cfg.backoff_min_ns, s->cfg.backoff_max_ns);
	base->deadline_ns = now_ns + s->backoff_ns;
	return EC_ESTATE;
}

static void v4l2_close(struct image_source *base)
{
	struct v4l2_src *s = (struct v4l2_src *)base;
	for (uint32_t i = 0; i < V4L2_MAX_BUFS; i++)
		s->buf[i].held = 0;
	teardown(s);
	for (int i = 0; i < IMAGE_MAX_HELD; i++)
		free(s->pool[i]);
	jpeg_codec_destroy(s->jpeg);
	free(s);
}

static const struct image_source_ops v4l2_ops = {v4l2_take, v4l2_release, v4l2_service, v4l2_close};

int image_source_open_v4l2(const struct image_v4l2_config *cfg, struct image_source **out, char *err)
{
	if (!cfg || !out || !cfg->device || !cfg->device[0] || strlen(cfg->device) >= 256 ||
	    (cfg->n_buffers && (cfg->n_buffers < 2 || cfg->n_buffers > V4L2_MAX_BUFS)) || cfg->backoff_min_ns < 0 ||
	    cfg->backoff_max_ns < 0 || (cfg->width == 0) != (cfg->height == 0) ||
	    (cfg->fourcc && cfg->fourcc != IMAGE_FMT_GREY && cfg->fourcc != IMAGE_FMT_YUYV &&
	     cfg->fourcc != IMAGE_FMT_MJPG)) {
		if (err)
			snprintf(err, IMAGE_ERR_LEN,
				 "V4L2: bad configuration (device path, n_buffers 2..%d, width and height both or "
				 "neither, fourcc GREY/YUYV/MJPG or 0, back-off >= 0)",
				 V4L2_MAX_BUFS);
		return EC_EARG;
	}
	struct v4l2_src *s = calloc(1, sizeof *s);
	if (!s) {
		if (err)
			snprintf(err, IMAGE_ERR_LEN, "V4L2: out of memory");
		return EC_ESYS;
	}
	s->cfg = *cfg;
	snprintf(s->device, sizeof s->device, "%s", cfg->device);
	s->cfg.device = s->device;
	if (!s->cfg.backoff_min_ns)
		s->cfg.backoff_min_ns = 100000000;
	if (!s->cfg.backoff_max_ns)
		s->cfg.backoff_max_ns = 5000000000;
	if (s->cfg.backoff_max_ns < s->cfg.backoff_min_ns)
		s->cfg.backoff_max_ns = s->cfg.backoff_min_ns;
	s->fd = -1;
	s->base.ops = &v4l2_ops;
	s->base.fd = -1;
	s->base.deadline_ns = INT64_MAX;
	int rc = start(s);
	if (rc) {
		if (err)
			snprintf(err, IMAGE_ERR_LEN, "%s", s->base.err);
		v4l2_close(&s->base);
		return rc;
	}
	*out = &s->base;
	return EC_OK;
}
