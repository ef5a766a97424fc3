/*
 * vivid_loop.h — vivid's HDMI video loop, for the programs that run in a test VM with the
 * vivid driver: tests/vivid_capture.c (it_v4l2_vivid.sh: an image through the loop,
 * captured back by our V4L2 source) and tests/cart_vm/vivid_feed.c (it_cart_vm.sh: the
 * cart's endoscope). What vivid's output node is streamed with is written into its
 * output buffers; vivid loops it back to the HDMI input of its capture node.
 *
 * Header-only (static functions): each program is one gcc command of its script, and
 * the V4L2 definitions come from the program having included src/io/v4l2_source.c
 * before this file (the house rule: only that file includes <linux/videodev2.h>).
 *
 *   vivid_loop_start  switches the capture node CAP to its HDMI input with Loop Video on
 *                     and the OSD text off (settings vivid keeps after close: the
 *                     capture node is closed again, for whoever captures), opens the
 *                     output node OUT (non-blocking) on its HDMI output at W x H in
 *                     FOURCC (V4L2_PIX_FMT_YUYV, or V4L2_PIX_FMT_GREY: vivid loops only
 *                     when the capture side is set to the same format),
 *                     maps up to nbuf (<= VIVID_LOOP_MAXBUF) buffers, fills each with
 *                     GREY (W x H 8-bit) or mid-grey when GREY is NULL, queues them and
 *                     starts streaming. Returns 0, or 1 after printing "WHO: reason".
 *   vivid_loop_fill   writes the grey image into output buffer INDEX as YUYV (Y = grey,
 *                     U = V = 128), or as it is (GREY).
 * Nothing is freed: the programs run until they exit.
 */
#ifndef ENDOCAL_TESTS_VIVID_LOOP_H
#define ENDOCAL_TESTS_VIVID_LOOP_H

#include <fcntl.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#define VIVID_LOOP_MAXBUF 4

struct vivid_loop {
	int fo;                    /* the output node */
	int w, h;
	uint32_t fourcc;           /* V4L2_PIX_FMT_YUYV or V4L2_PIX_FMT_GREY */
	uint32_t bpl;              /* bytes per line of an output buffer */
	uint32_t n;                /* buffers mapped */
	uint8_t *map[VIVID_LOOP_MAXBUF];
};

/* the index of the input (output = 0) or output (output = 1) whose name holds name, or -1 */
static int vivid_find_io(int fd, int output, const char *name)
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

/* sets the control called name (vivid's controls have no fixed ids) */
static int vivid_set_ctrl(int fd, const char *name, int value)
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

static void vivid_loop_fill(const struct vivid_loop *l, uint32_t index, const uint8_t *grey)
{
	/* one 16-bit store per pixel (Y, then U or V = 128), which the compiler vectorises: the
	 * cart VM's feeder fills 60 frames a second under software emulation */
	for (int r = 0; r < l->h; r++) {
		uint8_t *d = l->map[index] + (size_t)r * l->bpl;
		const uint8_t *g = grey + (size_t)r * l->w;
		if (l->fourcc == V4L2_PIX_FMT_GREY) {
			memcpy(d, g, (size_t)l->w);
			continue;
		}
		for (int c = 0; c < l->w; c++) {
			uint16_t v = (uint16_t)(g[c] | 0x8000u);
			memcpy(d + 2 * c, &v, sizeof v);
		}
	}
}

static int vivid_loop_start(struct vivid_loop *l, const char *who, const char *cap, const char *out, int w, int h,
			    uint32_t fourcc, uint32_t nbuf, const uint8_t *grey)
{
	int fc = open(cap, O_RDWR), fo = open(out, O_RDWR | O_NONBLOCK);
	if (fc < 0 || fo < 0) {
		printf("%s: cannot open %s / %s\n", who, cap, out);
		return 1;
	}
	int in = vivid_find_io(fc, 0, "HDMI"), on = vivid_find_io(fo, 1, "HDMI");
	if (in < 0 || on < 0 || ioctl(fc, VIDIOC_S_INPUT, &in) < 0 || ioctl(fo, VIDIOC_S_OUTPUT, &on) < 0) {
		printf("%s: no HDMI input/output to loop through (%d, %d)\n", who, in, on);
		return 1;
	}
	/* vivid writes its status text over the top-left of captured frames unless told not to */
	if (vivid_set_ctrl(fc, "Loop Video", 1) < 0 || vivid_set_ctrl(fc, "OSD Text Mode", 2) < 0) {
		printf("%s: cannot switch on Loop Video / switch off the OSD text\n", who);
		return 1;
	}
	close(fc);
	struct v4l2_format fmt = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT};
	fmt.fmt.pix.width = (uint32_t)w;
	fmt.fmt.pix.height = (uint32_t)h;
	fmt.fmt.pix.pixelformat = fourcc;
	fmt.fmt.pix.field = V4L2_FIELD_NONE;
	if (ioctl(fo, VIDIOC_S_FMT, &fmt) < 0 || fmt.fmt.pix.width != (uint32_t)w || fmt.fmt.pix.height != (uint32_t)h ||
	    fmt.fmt.pix.pixelformat != fourcc) {
		printf("%s: output S_FMT %dx%d %s refused\n", who, w, h, fourcc == V4L2_PIX_FMT_GREY ? "GREY" : "YUYV");
		return 1;
	}
	l->fo = fo;
	l->fourcc = fourcc;
	l->w = w;
	l->h = h;
	l->bpl = fmt.fmt.pix.bytesperline;
	if (nbuf > VIVID_LOOP_MAXBUF)
		nbuf = VIVID_LOOP_MAXBUF;
	struct v4l2_requestbuffers req = {.count = nbuf, .type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
	if (ioctl(fo, VIDIOC_REQBUFS, &req) < 0 || req.count < 2) {
		printf("%s: output REQBUFS failed\n", who);
		return 1;
	}
	l->n = 0;
	for (uint32_t i = 0; i < req.count && i < nbuf; i++) {
		struct v4l2_buffer b = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP, .index = i};
		if (ioctl(fo, VIDIOC_QUERYBUF, &b) < 0) {
			printf("%s: output QUERYBUF %u failed\n", who, i);
			return 1;
		}
		l->map[i] = mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fo, b.m.offset);
		if (l->map[i] == MAP_FAILED) {
			printf("%s: output buffer %u: mmap failed\n", who, i);
			return 1;
		}
		l->n++;
		if (grey)
			vivid_loop_fill(l, i, grey);
		else
			memset(l->map[i], 128, b.length);
		b.bytesused = l->bpl * (uint32_t)h;
		if (ioctl(fo, VIDIOC_QBUF, &b) < 0) {
			printf("%s: output QBUF %u failed\n", who, i);
			return 1;
		}
	}
	enum v4l2_buf_type t = V4L2_BUF_TYPE_VIDEO_OUTPUT;
	if (ioctl(fo, VIDIOC_STREAMON, &t) < 0) {
		printf("%s: output STREAMON failed\n", who);
		return 1;
	}
	return 0;
}

#endif
