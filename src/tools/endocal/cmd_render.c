/*
 * endocal render — images of the calibration chessboard as the synthetic camera sees
 * it (exact plane projection, anti-aliased, optional blur and noise): test input for
 * `endocal pose` / `endocal intrinsics` and for the replay source.
 *
 *   endocal render --board COLSxROWS --square MM (--intrinsics FILE | --size WxH [--focal PX])
 *                  (--pose TX,TY,TZ,RX,RY,RZ | --view DIST,TILT,AZIMUTH,ROLL)
 *                  [--noise SIGMA] [--blur SIGMA_PX] [--seed N] [--background GREY] --out IMAGE
 *   endocal render ... --session SEED --frames N [--rate HZ] --out-dir DIR
 *
 * --pose: E = T_camera_from_grid as translation (mm) and rotation vector (degrees).
 * --view: a camera DIST mm from the board centre, its axis tilted TILT degrees from the
 *         board normal towards AZIMUTH, rolled ROLL degrees about the axis.
 * --session: renders the synthetic hand-held session of synth.h with that seed (the
 *         same trajectory `endocal synth` and the tracker emulator use): frame i at
 *         t = i / rate, E = synth_trajectory_eval(t). DIR gets frame_NNNNN.png, the
 *         replay list stamps.txt ("t_ns file") and truth.txt ("t_ns file" + the 16 numbers
 *         of E row-major).
 * Prints the rendered pose (one JSON object per image) on stdout. Exit 0, 1, 2 (usage).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "cli.h"
#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/image_source.h"
#include "endocal/json.h"
#include "endocal/synth.h"
#include "endocal/vision.h"
#include "vision_cli.h"

static void usage(FILE *f)
{
	fprintf(f, "usage: endocal render --board COLSxROWS --square MM (--intrinsics FILE | --size WxH [--focal PX])\n"
		   "         (--pose TX,TY,TZ,RX,RY,RZ | --view DIST,TILT,AZIMUTH,ROLL | --session SEED --frames N "
		   "[--rate HZ])\n"
		   "         [--noise SIGMA] [--blur SIGMA_PX] [--seed N] [--background GREY] (--out IMAGE | --out-dir DIR)\n");
}

static void print_truth(const char *image, struct ec_pose E)
{
	char buf[1024];
	struct json_writer w;
	double M[16];
	ec_pose_to_mat4(E, M);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_kv_string(&w, "image", image);
	json_kv_mat4(&w, "T_camera_from_grid", M);
	json_end_object(&w);
	if (json_finish(&w) == EC_OK)
		printf("%s\n", buf);
}

static int cmd_render(int argc, char **argv)
{
	const char *opt[16] = {0};
	static const char *const names[] = {"--board", "--square", "--intrinsics", "--size", "--focal", "--pose",
					    "--view", "--noise", "--blur", "--seed", "--background", "--out",
					    "--session", "--frames", "--rate", "--out-dir", NULL};
	enum { BOARD, SQUARE, INTR, SIZE, FOCAL, POSE, VIEW, NOISE, BLUR, SEED, BG, OUT, SESSION, FRAMES, RATE, OUTDIR };
	struct vcli_args args = {.names = names, .val = opt};
	int parse_rc = vcli_parse("render", argc, argv, &args, usage);
	if (parse_rc >= 0)
		return parse_rc;
	struct image_synth_config sc = {0};
	if (vcli_board("render", opt[BOARD], opt[SQUARE], &sc.board))
		return 2;
	char why[512];
	if (opt[INTR]) {
		if (vision_intrinsics_read(opt[INTR], &sc.K, why, sizeof why)) {
			fprintf(stderr, "endocal render: --intrinsics: %s\n", why);
			return 1;
		}
		if (!sc.K.width) {
			fprintf(stderr, "endocal render: --intrinsics: %s has no image_width/image_height\n", opt[INTR]);
			return 1;
		}
	} else if (opt[SIZE]) {
		unsigned w = 0, h = 0;
		char x;
		if (sscanf(opt[SIZE], "%u%c%u", &w, &x, &h) != 3 || x != 'x' || w < 16 || h < 16 || w > 4096 || h > 4096) {
			fprintf(stderr, "endocal render: --size: '%s' is not WxH (16..4096)\n", opt[SIZE]);
			return 2;
		}
		double f = 0.9 * w;
		if (opt[FOCAL] && (vcli_number("render", "--focal", opt[FOCAL], &f) || f <= 0))
			return 2;
		sc.K.width = w;
		sc.K.height = h;
		sc.K.fx = sc.K.fy = f;
		sc.K.cx = (w - 1) / 2.0;
		sc.K.cy = (h - 1) / 2.0;
	} else {
		fprintf(stderr, "endocal render: --intrinsics FILE or --size WxH is required\n");
		return 2;
	}
	double v;
	if (opt[NOISE] && (vcli_number("render", "--noise", opt[NOISE], &sc.noise_sigma) || sc.noise_sigma < 0))
		return 2;
	if (opt[BLUR] && (vcli_number("render", "--blur", opt[BLUR], &sc.blur_sigma_px) || sc.blur_sigma_px < 0))
		return 2;
	if (opt[SEED]) {
		if (vcli_number("render", "--seed", opt[SEED], &v) || v < 0)
			return 2;
		sc.seed = (uint64_t)v;
	}
	sc.background = 90;
	if (opt[BG]) {
		if (vcli_number("render", "--background", opt[BG], &v) || v < 0 || v > 255)
			return 2;
		sc.background = (uint8_t)v;
	}
	struct image_synth *r;
	if (image_synth_create(&sc, &r, why, sizeof why)) {
		fprintf(stderr, "endocal render: %s\n", why);
		return 1;
	}
	uint8_t *img = malloc((size_t)sc.K.width * sc.K.height);
	int status = 0;
	if (!img) {
		fprintf(stderr, "endocal render: out of memory\n");
		status = 1;
	} else if (opt[SESSION]) {
		double seed, frames, rate = SYNTH_DEFAULT_RATE_HZ;
		if (!opt[FRAMES] || !opt[OUTDIR] || vcli_number("render", "--session", opt[SESSION], &seed) ||
		    vcli_number("render", "--frames", opt[FRAMES], &frames) || frames < 1 || frames > 100000 ||
		    (opt[RATE] && (vcli_number("render", "--rate", opt[RATE], &rate) || rate <= 0 || rate > 1000))) {
			fprintf(stderr, "endocal render: --session SEED needs --frames N (1..100000), --out-dir DIR and "
					"optionally --rate HZ (0, 1000]\n");
			status = 2;
			goto done;
		}
		struct synth_trajectory tr;
		uint32_t n = (uint32_t)frames;
		if (synth_trajectory_init(&tr, (uint64_t)seed, n > 1 ? (n - 1) / rate : 1.0 / rate)) {
			fprintf(stderr, "endocal render: cannot build the session trajectory\n");
			status = 1;
			goto done;
		}
		mkdir(opt[OUTDIR], 0755);
		char path[4200];
		snprintf(path, sizeof path, "%s/stamps.txt", opt[OUTDIR]);
		FILE *st = fopen(path, "w");
		snprintf(path, sizeof path, "%s/truth.txt", opt[OUTDIR]);
		FILE *tt = st ? fopen(path, "w") : NULL;
		if (!st || !tt) {
			fprintf(stderr, "endocal render: --out-dir: cannot write in %s\n", opt[OUTDIR]);
			if (st)
				fclose(st);
			status = 1;
			goto done;
		}
		fprintf(st, "# t_ns file (endocal render --session %s, %u frames at %g Hz)\n", opt[SESSION], n, rate);
		fprintf(tt, "# t_ns file T_camera_from_grid (16 numbers, row-major, mm)\n");
		for (uint32_t i = 0; i < n && status == 0; i++) {
			double t = i / rate;
			long long t_ns = (long long)llround(t * 1e9);
			struct ec_pose E;
			synth_trajectory_eval(&tr, t, &E, NULL);
			char name[64];
			snprintf(name, sizeof name, "frame_%05u.png", i);
			snprintf(path, sizeof path, "%s/%s", opt[OUTDIR], name);
			if (image_synth_render(r, E, i, img, sc.K.width) || imgfile_write(path, img, sc.K.width, sc.K.height, sc.K.width)) {
				fprintf(stderr, "endocal render: %s: cannot render or write\n", path);
				status = 1;
				break;
			}
			fprintf(st, "%lld %s\n", t_ns, name);
			double M[16];
			ec_pose_to_mat4(E, M);
			fprintf(tt, "%lld %s", t_ns, name);
			for (int k = 0; k < 16; k++)
				fprintf(tt, " %.17g", M[k]);
			fprintf(tt, "\n");
		}
		if (fclose(st) || fclose(tt)) {
			fprintf(stderr, "endocal render: --out-dir: write error in %s\n", opt[OUTDIR]);
			status = 1;
		}
		if (status == 0)
			printf("%u frames in %s (stamps.txt, truth.txt)\n", n, opt[OUTDIR]);
	} else {
		struct ec_pose E;
		double p[6];
		if (!opt[OUT] || (!opt[POSE] == !opt[VIEW])) {
			fprintf(stderr, "endocal render: --out IMAGE and one of --pose / --view are required\n");
			status = 2;
			goto done;
		}
		if (opt[POSE]) {
			if (vcli_list("render", "--pose", opt[POSE], p, 6)) {
				status = 2;
				goto done;
			}
			E.t = ec_v3(p[0], p[1], p[2]);
			E.q = ec_quat_from_rotvec(ec_v3_scale(ec_v3(p[3], p[4], p[5]), M_PI / 180));
		} else {
			if (vcli_list("render", "--view", opt[VIEW], p, 4) || p[0] <= 0) {
				status = 2;
				goto done;
			}
			E = vcli_view_pose(&sc.board, p[0], p[1], p[2], p[3]);
		}
		if (image_synth_render(r, E, 0, img, sc.K.width)) {
			fprintf(stderr, "endocal render: the pose is not finite\n");
			status = 2;
		} else if (imgfile_write(opt[OUT], img, sc.K.width, sc.K.height, sc.K.width)) {
			fprintf(stderr, "endocal render: --out: cannot write %s (.png, .jpg or .pgm)\n", opt[OUT]);
			status = 1;
		} else {
			print_truth(opt[OUT], E);
		}
	}
done:
	free(img);
	image_synth_destroy(r);
	return status;
}
ENDOCAL_COMMAND(render, cmd_render, "render chessboard images as the synthetic camera sees them");
