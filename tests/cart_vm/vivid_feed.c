/*
 * vivid_feed.c — the cart VM's endoscope (tests/it_cart_vm.sh): streams the rendered
 * frames of the tracker's session into vivid's HDMI output, which vivid loops back to its
 * HDMI capture input, the /dev/video node endocald opens with its own V4L2 source.
 *
 *   vivid_feed CAP OUT FRAMES.raw W H RATE EPOCH_FILE
 *
 * FRAMES.raw: N frames of W x H 8-bit grey, frame k the session at k / RATE s
 * (frames_pack.c). EPOCH_FILE holds the CLOCK_MONOTONIC ns of session time 0 (the
 * tracker session's first frame, found by guest.sh from the daemon's journal and its
 * tracker stream); re-read every second, so a new tracker session is followed. Before it
 * exists, frame 0 is shown. At each output buffer the frame of "now" is written (the
 * session loops, as the emulator's does); vivid's own delay from output to capture is the
 * daemon's camera latency (request latency measures it).
 * First: the capture node is switched to HDMI with Loop Video on and the OSD text off
 * (settings the driver keeps after close), so endocald finds a looping camera.
 * Prints "vivid_feed: streaming" once the output runs; runs until killed.
 * The V4L2 definitions come from including v4l2_source.c, as in vivid_capture.c (the
 * house rule: only that file includes <linux/videodev2.h>).
 */
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/image_source.h"

#include "../../src/io/v4l2_source.c"

int vision_jpeg_decode(const uint8_t *data, size_t n, uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride)
{
	(void)data;
	(void)n;
	(void)grey;
	(void)width;
	(void)height;
	(void)stride;
	return EC_EPARSE;   /* not linked into this program */
}

static int64_t mono_ns(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static int find_io(int fd, int output, const char *name)
{
	for (uint32_t i = 0; i < 16; i++) {
		char nm[64] = "";
		if (output) {
			struct v4l2_output o = {.index = i};
			if (ioctl(fd, VIDIOC_ENUMOUTPUT, &o) < 0)
				return -1;
			snprintf(nm, sizeof nm, "%s", (const char *)o.name);
		} else {
			struct v4l2_input in = {.index = i};
			if (ioctl(fd, VIDIOC_ENUMINPUT, &in) < 0)
				return -1;
			snprintf(nm, sizeof nm, "%s", (const char *)in.name);
		}
		if (strstr(nm, name))
			return (int)i;
	}
	return -1;
}

static int set_ctrl(int fd, const char *name, int value)
{
	struct v4l2_queryctrl q = {.id = V4L2_CTRL_FLAG_NEXT_CTRL};
	while (ioctl(fd, VIDIOC_QUERYCTRL, &q) == 0) {
		if (!strcmp((const char *)q.name, name)) {
			struct v4l2_control c = {q.id, value};
			return ioctl(fd, VIDIOC_S_CTRL, &c);
		}
		q.id |= V4L2_CTRL_FLAG_NEXT_CTRL;
	}
	return -1;
}

static int64_t read_epoch(const char *path, int64_t old)
{
	FILE *f = fopen(path, "r");
	long long e;
	if (!f)
		return old;
	int ok = fscanf(f, "%lld", &e) == 1;
	fclose(f);
	return ok ? (int64_t)e : old;
}

#define NBUF 4

int main(int argc, char **argv)
{
	if (argc != 8) {
		fprintf(stderr, "usage: vivid_feed CAP OUT FRAMES.raw W H RATE EPOCH_FILE\n");
		return 2;
	}
	const char *cap = argv[1], *out = argv[2], *epoch_file = argv[7];
	int W = atoi(argv[4]), H = atoi(argv[5]);
	double rate = atof(argv[6]);
	int fr = open(argv[3], O_RDONLY);
	struct stat sb;
	if (fr < 0 || fstat(fr, &sb) < 0 || W <= 0 || H <= 0 || rate <= 0 || sb.st_size < (off_t)W * H) {
		printf("vivid_feed: %s: no frames of %dx%d\n", argv[3], W, H);
		return 1;
	}
	size_t fsz = (size_t)W * H;
	long n = (long)(sb.st_size / (off_t)fsz);
	const uint8_t *frames = mmap(NULL, (size_t)sb.st_size, PROT_READ, MAP_SHARED, fr, 0);
	if (frames == MAP_FAILED) {
		printf("vivid_feed: mmap failed\n");
		return 1;
	}
	int fc = open(cap, O_RDWR), fo = open(out, O_RDWR | O_NONBLOCK);
	if (fc < 0 || fo < 0) {
		printf("vivid_feed: cannot open %s / %s\n", cap, out);
		return 1;
	}
	int in = find_io(fc, 0, "HDMI"), on = find_io(fo, 1, "HDMI");
	if (in < 0 || on < 0 || ioctl(fc, VIDIOC_S_INPUT, &in) < 0 || ioctl(fo, VIDIOC_S_OUTPUT, &on) < 0) {
		printf("vivid_feed: no HDMI input/output to loop through (%d, %d)\n", in, on);
		return 1;
	}
	if (set_ctrl(fc, "Loop Video", 1) < 0 || set_ctrl(fc, "OSD Text Mode", 2) < 0) {
		printf("vivid_feed: cannot switch on Loop Video / switch off the OSD text\n");
		return 1;
	}
	close(fc);
	struct v4l2_format fmt = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT};
	fmt.fmt.pix.width = (uint32_t)W;
	fmt.fmt.pix.height = (uint32_t)H;
	fmt.fmt.pix.pixelformat = V4L2_PIX_FMT_YUYV;
	fmt.fmt.pix.field = V4L2_FIELD_NONE;
	if (ioctl(fo, VIDIOC_S_FMT, &fmt) < 0 || fmt.fmt.pix.width != (uint32_t)W || fmt.fmt.pix.height != (uint32_t)H) {
		printf("vivid_feed: output S_FMT %dx%d YUYV refused\n", W, H);
		return 1;
	}
	uint32_t bpl = fmt.fmt.pix.bytesperline;
	struct v4l2_requestbuffers req = {.count = NBUF, .type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
	if (ioctl(fo, VIDIOC_REQBUFS, &req) < 0 || req.count < 2) {
		printf("vivid_feed: output REQBUFS failed\n");
		return 1;
	}
	uint8_t *map[NBUF];
	int64_t epoch = read_epoch(epoch_file, 0), next_read = mono_ns() + 1000000000;
	for (uint32_t i = 0; i < req.count && i < NBUF; i++) {
		struct v4l2_buffer b = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP, .index = i};
		if (ioctl(fo, VIDIOC_QUERYBUF, &b) < 0)
			return 1;
		map[i] = mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fo, b.m.offset);
		if (map[i] == MAP_FAILED)
			return 1;
		memset(map[i], 128, b.length);
		b.bytesused = bpl * (uint32_t)H;
		if (ioctl(fo, VIDIOC_QBUF, &b) < 0)
			return 1;
	}
	enum v4l2_buf_type t = V4L2_BUF_TYPE_VIDEO_OUTPUT;
	if (ioctl(fo, VIDIOC_STREAMON, &t) < 0) {
		printf("vivid_feed: output STREAMON failed\n");
		return 1;
	}
	printf("vivid_feed: streaming %ld frames of %dx%d at %g Hz into %s, looped to %s\n", n, W, H, rate, out, cap);
	fflush(stdout);
	unsigned long long shown = 0;
	for (;;) {
		struct pollfd p = {fo, POLLOUT, 0};
		poll(&p, 1, 1000);
		int64_t now = mono_ns();
		if (now >= next_read) {
			int64_t e = read_epoch(epoch_file, epoch);
			if (e != epoch)
				printf("vivid_feed: session epoch %lld ns (after %llu frames)\n", (long long)e, shown);
			fflush(stdout);
			epoch = e;
			next_read = now + 1000000000;
		}
		struct v4l2_buffer b = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
		while (ioctl(fo, VIDIOC_DQBUF, &b) == 0) {
			long k = 0;
			if (epoch > 0 && now > epoch)
				k = (long)llround((double)(now - epoch) * 1e-9 * rate) % n;
			const uint8_t *g = frames + (size_t)k * fsz;
			uint8_t *d = map[b.index];
			for (int r = 0; r < H; r++)
				for (int c = 0; c < W; c++) {
					d[r * bpl + 2 * c] = g[r * W + c];
					d[r * bpl + 2 * c + 1] = 128;
				}
			b.bytesused = bpl * (uint32_t)H;
			ioctl(fo, VIDIOC_QBUF, &b);
			shown++;
		}
	}
}
