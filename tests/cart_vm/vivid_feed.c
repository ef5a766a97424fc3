/*
 * vivid_feed.c — the cart VM's endoscope (tests/it_cart_vm.sh): streams the rendered
 * frames of the tracker's session into vivid's HDMI output, which vivid loops back to its
 * HDMI capture input, the /dev/video node endocald opens with its own V4L2 source.
 *
 *   vivid_feed CAP OUT FRAMES.raw W H RATE EPOCH_FILE [YUYV|GREY]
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
 * The pixel format (default YUYV) must be the one the capture side is opened with: vivid
 * loops only between equal formats. GREY halves what every step copies (vivid's loop, the
 * daemon's conversion), which matters at vivid's 60 Hz HDMI rate under software emulation.
 * Prints "vivid_feed: streaming" once the output runs; runs until killed.
 * The V4L2 definitions come from including v4l2_source.c, as in vivid_capture.c (the
 * house rule: only that file includes <linux/videodev2.h>); the loop's set-up is
 * tests/vivid_loop.h's, shared with vivid_capture.c.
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
#include "../vivid_loop.h"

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
	if (argc != 8 && !(argc == 9 && (!strcmp(argv[8], "YUYV") || !strcmp(argv[8], "GREY")))) {
		fprintf(stderr, "usage: vivid_feed CAP OUT FRAMES.raw W H RATE EPOCH_FILE [YUYV|GREY]\n");
		return 2;
	}
	uint32_t fourcc = argc == 9 && !strcmp(argv[8], "GREY") ? V4L2_PIX_FMT_GREY : V4L2_PIX_FMT_YUYV;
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
	struct vivid_loop loop;
	if (vivid_loop_start(&loop, "vivid_feed", cap, out, W, H, fourcc, NBUF, NULL))
		return 1;
	int fo = loop.fo;
	int64_t epoch = read_epoch(epoch_file, 0), next_read = mono_ns() + 1000000000;
	printf("vivid_feed: streaming %ld frames of %dx%d %s at %g Hz into %s, looped to %s\n", n, W, H,
	       fourcc == V4L2_PIX_FMT_GREY ? "GREY" : "YUYV", rate, out, cap);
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
			vivid_loop_fill(&loop, b.index, frames + (size_t)k * fsz);
			b.bytesused = loop.bpl * (uint32_t)H;
			ioctl(fo, VIDIOC_QBUF, &b);
			shown++;
		}
	}
}
