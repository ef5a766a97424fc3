/*
 * vivid_capture.c — the program tests/it_v4l2_vivid.sh runs inside a virtual machine
 * whose kernel has the vivid test driver: it captures frames with OUR V4L2 source
 * (src/io/v4l2_source.c, linked statically with the image-source interface) through the
 * poll loop the daemon uses, once per pixel format, and checks what the daemon relies on:
 * the negotiated format and size, CLOCK_MONOTONIC time stamps (increasing, not in the
 * future, recent), sequence numbers that never go back (vivid repeats one when it lags),
 * the pixels (vivid's test pattern is not flat), held-frame release, and service()
 * staying quiet on a healthy device.
 *
 *   vivid_capture DEVICE FRAMES     prints "vivid_capture: ok" and exits 0 on success
 *   vivid_capture --loop CAP OUT IMAGE.pgm
 *       vivid's video loop: the 640x480 grey IMAGE is streamed (as YUYV) into the HDMI
 *       output OUT and comes back on the HDMI input of CAP, which our source captures;
 *       the captured frame must be the image up to an affine grey-level map (vivid may
 *       convert to limited range; mean residual < 2 grey levels) and is dumped as hex between "FRAME 640 480" and "END" so that the host
 *       can run `endocal pose` on what went through V4L2.
 * The V4L2 definitions for the output side come from including v4l2_source.c itself
 * (the house rule: only that file includes <linux/videodev2.h>); the loop's set-up is
 * vivid_loop.h's, shared with the cart VM's feeder.
 *
 * vivid offers no MJPEG; the JPEG decoder (src/io/jpeg.c, TurboJPEG) is linked anyway,
 * statically, as the V4L2 source needs it.
 */
#include <math.h>
#include <poll.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "endocal/ec.h"
#include "endocal/image_source.h"

#include "../src/io/v4l2_source.c"
#include "vivid_loop.h"

static int64_t now_ns(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static int run(const char *dev, uint32_t fourcc, const char *name, int frames)
{
	struct image_v4l2_config c = {.device = dev, .width = 640, .height = 480, .fourcc = fourcc, .fps = 30};
	struct image_source *src;
	char err[IMAGE_ERR_LEN] = "";
	int rc = image_source_open_v4l2(&c, &src, err);
	if (rc) {
		printf("vivid_capture: %s: open failed: %s: %s\n", name, ec_name(rc), err);
		return 1;
	}
	uint32_t w, h;
	image_source_size(src, &w, &h);
	int got = 0, bad = 0, repeats = 0;
	int64_t prev_t = 0, t_first = 0, t_last = 0, max_ahead = INT64_MIN;
	uint32_t prev_seq = 0;
	int64_t deadline = now_ns() + 20000000000;
	while (got < frames && now_ns() < deadline) {
		struct pollfd p = {image_source_fd(src), POLLIN, 0};
		int n = poll(&p, 1, 1000);
		if (n < 0) {
			printf("vivid_capture: poll failed\n");
			bad = 1;
			break;
		}
		if (image_source_service(src, n ? p.revents : 0, now_ns()) != EC_OK) {
			printf("vivid_capture: %s: service: %s\n", name, image_source_last_error(src));
			bad = 1;
			break;
		}
		struct image_frame f;
		while ((rc = image_source_take(src, &f)) == EC_OK) {
			int64_t t = now_ns();
			/* vivid stamps the frame's scheduled time, which runs up to a frame period
			 * ahead of the dequeue here: "recent" is +-0.5 s of CLOCK_MONOTONIC now */
			if (f.t_mono_ns <= prev_t || f.t_mono_ns > t + 500000000 || t - f.t_mono_ns > 500000000) {
				printf("vivid_capture: %s: frame %d: time stamp %lld not increasing or not near CLOCK_MONOTONIC "
				       "(now %lld, previous %lld)\n",
				       name, got, (long long)f.t_mono_ns, (long long)t, (long long)prev_t);
				bad = 1;
			}
			/* never backwards; the same number twice is vivid's own doing when its thread
			 * lags (seen at nice 19 under load: 'sequence 6 after 6', time stamps still
			 * increasing), and the source counts it as no loss: counted here, not failed */
			if (got > 0 && f.sequence < prev_seq) {
				printf("vivid_capture: %s: sequence %u after %u\n", name, f.sequence, prev_seq);
				bad = 1;
			}
			if (got > 0 && f.sequence == prev_seq)
				repeats++;
			/* vivid's colour bars: distinct grey levels along a row */
			int lo = 255, hi = 0;
			for (uint32_t x = 0; x < f.width; x += 8) {
				int v = f.grey[(f.height / 2) * f.stride + x];
				lo = v < lo ? v : lo;
				hi = v > hi ? v : hi;
			}
			if (hi - lo < 50) {
				printf("vivid_capture: %s: frame %d looks flat (%d..%d)\n", name, got, lo, hi);
				bad = 1;
			}
			if (f.t_mono_ns - t > max_ahead)
				max_ahead = f.t_mono_ns - t;
			if (got == 0)
				t_first = f.t_mono_ns;
			t_last = f.t_mono_ns;
			prev_t = f.t_mono_ns;
			prev_seq = f.sequence;
			got++;
			if (image_source_release(src, &f) != EC_OK) {
				printf("vivid_capture: %s: release refused\n", name);
				bad = 1;
			}
		}
		if (rc != EC_EAGAIN) {
			printf("vivid_capture: %s: take: %s: %s\n", name, ec_name(rc), image_source_last_error(src));
			bad = 1;
			break;
		}
	}
	struct image_source_stats st;
	image_source_get_stats(src, &st);
	double fps = got > 1 ? (got - 1) / ((t_last - t_first) * 1e-9) : 0;
	printf("vivid_capture: %s %ux%u: %d frames, %.1f fps, dropped %llu, error buffers %llu, losses %llu, repeated "
	       "sequence numbers %d, stamp - dequeue time at most %+.1f ms\n",
	       name, w, h, got, fps, (unsigned long long)st.dropped, (unsigned long long)st.error_buffers,
	       (unsigned long long)st.losses, repeats, max_ahead * 1e-6);
	if (got < frames || w != 640 || h != 480 || st.losses || st.held)
		bad = 1;
	image_source_close(src);
	return bad;
}

#define LW 640
#define LH 480

static int loop_test(const char *cap, const char *out, const char *pgm)
{
	static uint8_t img[LW * LH];
	FILE *f = fopen(pgm, "rb");
	int w = 0, h = 0, mx = 0;
	if (!f || fscanf(f, "P5 %d %d %d", &w, &h, &mx) != 3 || w != LW || h != LH || mx != 255 || fgetc(f) == EOF ||
	    fread(img, 1, sizeof img, f) != sizeof img) {
		printf("vivid_loop: %s: not a %dx%d 8-bit PGM\n", pgm, LW, LH);
		return 1;
	}
	fclose(f);
	struct vivid_loop loop;
	if (vivid_loop_start(&loop, "vivid_loop", cap, out, LW, LH, V4L2_PIX_FMT_YUYV, 2, img))
		return 1;
	int fo = loop.fo;
	uint32_t bpl = loop.bpl;
	struct image_v4l2_config c = {.device = cap, .width = LW, .height = LH, .fourcc = IMAGE_FMT_YUYV};
	struct image_source *src;
	char err[IMAGE_ERR_LEN] = "";
	if (image_source_open_v4l2(&c, &src, err)) {
		printf("vivid_loop: capture open failed: %s\n", err);
		return 1;
	}
	static uint8_t got[LW * LH];
	double mad = 1e9, gain = 0, offset = 0;
	int n = 0;
	int64_t deadline = now_ns() + 20000000000;
	while (n < 15 && now_ns() < deadline) {
		struct pollfd p = {image_source_fd(src), POLLIN, 0};
		poll(&p, 1, 500);
		image_source_service(src, p.revents, now_ns());
		/* keep the output fed: what the driver has shown goes straight back */
		struct v4l2_buffer ob;
		memset(&ob, 0, sizeof ob);
		ob.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
		ob.memory = V4L2_MEMORY_MMAP;
		while (ioctl(fo, VIDIOC_DQBUF, &ob) == 0) {
			ob.bytesused = bpl * LH;
			ioctl(fo, VIDIOC_QBUF, &ob);
		}
		struct image_frame fr;
		while (image_source_take(src, &fr) == EC_OK) {
			for (int r = 0; r < LH; r++)
				memcpy(got + r * LW, fr.grey + r * fr.stride, LW);
			image_source_release(src, &fr);
			n++;
		}
	}
	/* the loop may map the grey levels (full to limited range): fit got = a img + b and
	 * measure what an affine map does not explain */
	double sx = 0, sy = 0, sxx = 0, sxy = 0, N = (double)LW * LH;
	for (int k = 0; k < LW * LH; k++) {
		double x = img[k], y = got[k];
		sx += x;
		sy += y;
		sxx += x * x;
		sxy += x * y;
	}
	gain = (N * sxy - sx * sy) / (N * sxx - sx * sx);
	offset = (sy - gain * sx) / N;
	double sres = 0;
	for (int k = 0; k < LW * LH; k++)
		sres += fabs(got[k] - (gain * img[k] + offset));
	mad = sres / N;
	image_source_close(src);
	close(fo);
	printf("vivid_loop: %d frames through the HDMI loop; last one = %.4f x image %+.2f, mean residual %.2f grey levels\n",
	       n, gain, offset, mad);
	printf("FRAME %d %d\n", LW, LH);
	for (int k = 0; k < LW * LH; k += 64) {
		for (int j = 0; j < 64; j++)
			printf("%02x", got[k + j]);
		printf("\n");
	}
	printf("END\n");
	int ok = n >= 15 && mad < 2.0 && gain > 0.8 && gain < 1.2;
	printf("vivid_loop: %s\n", ok ? "ok" : "FAILED");
	return !ok;
}

int main(int argc, char **argv)
{
	if (argc == 5 && !strcmp(argv[1], "--loop"))
		return loop_test(argv[2], argv[3], argv[4]);
	const char *dev = argc > 1 ? argv[1] : "/dev/video0";
	int frames = argc > 2 ? atoi(argv[2]) : 20;
	int bad = run(dev, IMAGE_FMT_YUYV, "YUYV", frames);
	bad |= run(dev, IMAGE_FMT_GREY, "GREY", frames);
	bad |= run(dev, 0, "auto", frames / 2);
	/* a device that is not there: a clear error, not a crash */
	struct image_v4l2_config c = {.device = "/dev/video9"};
	struct image_source *src;
	char err[IMAGE_ERR_LEN] = "";
	if (image_source_open_v4l2(&c, &src, err) != EC_ENOTFOUND) {
		printf("vivid_capture: /dev/video9 should not exist\n");
		bad = 1;
	}
	printf("vivid_capture: %s\n", bad ? "FAILED" : "ok");
	return bad;
}
