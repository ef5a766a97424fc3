/*
 * endocal intrinsics — camera intrinsics by Zhang's method from chessboard images.
 *   endocal intrinsics IMAGE... --board COLSxROWS --square MM --out FILE [--model 4|5|8]
 * Images without a complete board are skipped (named on stderr); at least 3 views are
 * needed (10-20 at varied tilts give good results). Writes OpenCV FileStorage YAML with
 * camera_matrix, distortion_coefficients, image_width, image_height and
 * avg_reprojection_error, and prints them. Exit 0, 1 (too few views, unreadable image,
 * calibration failed, cannot write), 2 (usage).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/vision.h"
#include "vision_cli.h"

static void usage(FILE *f)
{
	fprintf(f, "usage: endocal intrinsics IMAGE... --board COLSxROWS --square MM --out FILE [--model 4|5|8]\n");
}

static int cmd_intrinsics(int argc, char **argv)
{
	static const char *const names[] = {"--board", "--square", "--out", "--model", NULL};
	const char *val[4] = {0};
	static const char *images[VISION_MAX_VIEWS * 4];
	struct vcli_args args = {.names = names, .val = val, .pos = images,
				 .pos_cap = (int)(sizeof images / sizeof images[0])};
	int parse_rc = vcli_parse("intrinsics", argc, argv, &args, usage);
	if (parse_rc >= 0)
		return parse_rc;
	const char *board = val[0], *square = val[1], *out = val[2], *model = val[3] ? val[3] : "5";
	const int n_img = args.n_pos;
	struct vision_config cfg = {0};
	if (!out || n_img == 0) {
		usage(stderr);
		return 2;
	}
	if (vcli_board("intrinsics", board, square, &cfg.board))
		return 2;
	uint32_t n_dist = (uint32_t)atoi(model);
	if (strcmp(model, "4") && strcmp(model, "5") && strcmp(model, "8")) {
		fprintf(stderr, "endocal intrinsics: --model must be 4, 5 or 8 distortion coefficients\n");
		return 2;
	}
	char why[512];
	struct vision_ctx *ctx;
	if (vision_ctx_create(&cfg, &ctx, why, sizeof why)) {
		fprintf(stderr, "endocal intrinsics: %s\n", why);
		return 1;
	}
	const uint32_t nc = cfg.board.cols * cfg.board.rows;
	float(*corners)[2] = malloc(sizeof(float[2]) * nc * VISION_MAX_VIEWS);
	uint8_t *img = NULL;
	size_t cap = 0;
	uint32_t W = 0, H = 0, views = 0;
	int status = 0;
	for (int k = 0; k < n_img && corners; k++) {
		uint32_t w = 0, h = 0;
		int rc = imgfile_read(images[k], img, cap, &w, &h);
		if (rc == EC_ECAPACITY) {
			free(img);
			cap = (size_t)w * h;
			img = malloc(cap);
			rc = img ? imgfile_read(images[k], img, cap, &w, &h) : EC_ESYS;
		}
		if (rc) {
			fprintf(stderr, "endocal intrinsics: %s: cannot read the image: %s\n", images[k], ec_strerror(rc));
			status = 1;
			break;
		}
		if (views == 0 && W == 0) {
			W = w;
			H = h;
		}
		if (w != W || h != H) {
			fprintf(stderr, "endocal intrinsics: %s: %ux%u, but the first image is %ux%u\n", images[k], w, h, W, H);
			status = 1;
			break;
		}
		if (views >= VISION_MAX_VIEWS) {
			fprintf(stderr, "endocal intrinsics: %s: skipped, %d views is the maximum\n", images[k],
				VISION_MAX_VIEWS);
			continue;
		}
		rc = vision_corners(ctx, img, w, h, w, &corners[(size_t)views * nc]);
		if (rc == EC_ENOTFOUND) {
			fprintf(stderr, "endocal intrinsics: %s: no complete %ux%u board: skipped\n", images[k],
				cfg.board.cols, cfg.board.rows);
			continue;
		}
		if (rc) {
			fprintf(stderr, "endocal intrinsics: %s: %s\n", images[k], ec_strerror(rc));
			status = 1;
			break;
		}
		views++;
	}
	if (!corners) {
		fprintf(stderr, "endocal intrinsics: out of memory\n");
		status = 1;
	}
	struct vision_intrinsics K;
	double rms = 0;
	if (status == 0 && views < 3) {
		fprintf(stderr, "endocal intrinsics: %u views with a complete board; at least 3 are needed\n", views);
		status = 1;
	}
	if (status == 0) {
		int rc = vision_calibrate(&cfg.board, W, H, views, (const float(*)[2])corners, n_dist, &K, &rms);
		if (rc) {
			fprintf(stderr, "endocal intrinsics: calibration failed: %s\n", ec_strerror(rc));
			status = 1;
		}
	}
	if (status == 0 && vision_intrinsics_write(out, &K, rms, why, sizeof why)) {
		fprintf(stderr, "endocal intrinsics: --out: %s\n", why);
		status = 1;
	}
	if (status == 0) {
		printf("views %u, image %ux%u, reprojection RMS %.4f px\n", views, W, H, rms);
		printf("fx %.4f fy %.4f cx %.4f cy %.4f\n", K.fx, K.fy, K.cx, K.cy);
		printf("distortion");
		for (uint32_t k = 0; k < K.n_dist; k++)
			printf(" %.6g", K.dist[k]);
		printf("\nwritten to %s\n", out);
	}
	free(img);
	free(corners);
	vision_ctx_destroy(ctx);
	return status;
}
ENDOCAL_COMMAND(intrinsics, cmd_intrinsics, "camera intrinsics (Zhang) from chessboard images");
