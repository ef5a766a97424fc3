/*
 * endocal pose — the grid pose E = T_camera_from_grid in image files.
 *   endocal pose IMAGE... --intrinsics FILE --board COLSxROWS --square MM
 *                [--max-rms PX] [--json]
 * Per image: the 4x4 pose (mm, row-major) and its reprojection RMS, or the reason there
 * is none. --json: one object per image per line with keys image, found, T (16 numbers,
 * row-major; null without a pose), rms_px, verdict, and error when the image could not
 * be read. Exit 0 when every image was read (a board not found is a result, not a
 * failure), 1 when one could not be, 2 on usage errors.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/json.h"
#include "endocal/vision.h"
#include "vision_cli.h"

static const char *verdict_text(enum vision_verdict v)
{
	switch (v) {
	case VISION_POSE:
		return "pose";
	case VISION_NOT_FOUND:
		return "board not found (out of view, cut off or blurred)";
	case VISION_AMBIGUOUS:
		return "board found but its orientation is ambiguous (square colours unclear)";
	case VISION_RMS_TOO_HIGH:
		return "reprojection RMS above the threshold";
	case VISION_PNP_FAILED:
		return "pose estimation failed";
	}
	return "?";
}

static const char *verdict_key(enum vision_verdict v)
{
	static const char *k[] = {"pose", "not_found", "ambiguous", "rms_too_high", "pnp_failed"};
	return (unsigned)v < 5 ? k[v] : "unknown";
}

static void usage(FILE *f)
{
	fprintf(f, "usage: endocal pose IMAGE... --intrinsics FILE --board COLSxROWS --square MM [--max-rms PX] "
		   "[--json]\n");
}

static void json_line(const char *image, const struct vision_result *r, const char *error)
{
	char buf[2048];
	struct json_writer w;
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_kv_string(&w, "image", image);
	json_kv_bool(&w, "found", r && r->verdict == VISION_POSE);
	json_key(&w, "T");
	if (r && r->verdict == VISION_POSE) {
		double M[16];
		ec_pose_to_mat4(r->T_camera_from_grid, M);
		json_mat4(&w, M);
	} else {
		json_put_null(&w);
	}
	json_key(&w, "rms_px");
	if (r && (r->verdict == VISION_POSE || r->verdict == VISION_RMS_TOO_HIGH))
		json_number(&w, r->rms_px);
	else
		json_put_null(&w);
	if (r)
		json_kv_string(&w, "verdict", verdict_key(r->verdict));
	if (error)
		json_kv_string(&w, "error", error);
	json_end_object(&w);
	if (json_finish(&w) == EC_OK)
		printf("%s\n", buf);
	else
		printf("{\"image\":null,\"found\":false,\"T\":null,\"rms_px\":null,\"error\":\"output too long\"}\n");
}

static int cmd_pose(int argc, char **argv)
{
	static const char *const names[] = {"--intrinsics", "--board", "--square", "--max-rms", NULL};
	static const char *const flags[] = {"--json", NULL};
	const char *val[4] = {0};
	int json = 0;
	static const char *images[4096];
	struct vcli_args args = {.names = names, .val = val, .flags = flags, .flag = &json, .pos = images,
				 .pos_cap = (int)(sizeof images / sizeof images[0])};
	int parse_rc = vcli_parse("pose", argc, argv, &args, usage);
	if (parse_rc >= 0)
		return parse_rc;
	const char *kfile = val[0], *board = val[1], *square = val[2], *maxrms = val[3];
	const int n_img = args.n_pos;
	struct vision_config cfg = {0};
	if (!kfile || n_img == 0) {
		usage(stderr);
		return 2;
	}
	if (vcli_board("pose", board, square, &cfg.board))
		return 2;
	if (maxrms && (vcli_number("pose", "--max-rms", maxrms, &cfg.max_rms_px) || cfg.max_rms_px <= 0)) {
		fprintf(stderr, "endocal pose: --max-rms must be a positive number of pixels\n");
		return 2;
	}
	char why[512];
	int rc = vision_intrinsics_read(kfile, &cfg.K, why, sizeof why);
	if (rc) {
		fprintf(stderr, "endocal pose: --intrinsics: %s\n", why);
		return 1;
	}
	struct vision_ctx *ctx;
	if (vision_ctx_create(&cfg, &ctx, why, sizeof why)) {
		fprintf(stderr, "endocal pose: %s\n", why);
		return 1;
	}
	static struct vision_result res;
	uint8_t *img = NULL;
	size_t cap = 0;
	int failed = 0;
	for (int k = 0; k < n_img; k++) {
		uint32_t w = 0, h = 0;
		rc = imgfile_read(images[k], img, cap, &w, &h);
		if (rc == EC_ECAPACITY) {
			free(img);
			cap = (size_t)w * h;
			img = malloc(cap);
			rc = img ? imgfile_read(images[k], img, cap, &w, &h) : EC_ESYS;
		}
		char msg[600] = "";
		if (rc == EC_OK && cfg.K.width && (w != cfg.K.width || h != cfg.K.height)) {
			snprintf(msg, sizeof msg, "image is %ux%u but the intrinsics are for %ux%u", w, h, cfg.K.width,
				 cfg.K.height);
			rc = EC_EARG;
		} else if (rc == EC_OK) {
			rc = vision_pose(ctx, img, w, h, w, &res);
			if (rc)
				snprintf(msg, sizeof msg, "pose estimation failed: %s", ec_strerror(rc));
		} else {
			snprintf(msg, sizeof msg, "cannot read the image: %s", ec_strerror(rc));
		}
		if (rc) {
			failed = 1;
			fprintf(stderr, "endocal pose: %s: %s\n", images[k], msg);
			if (json)
				json_line(images[k], NULL, msg);
			continue;
		}
		if (json) {
			json_line(images[k], &res, NULL);
		} else if (res.verdict == VISION_POSE) {
			double M[16];
			ec_pose_to_mat4(res.T_camera_from_grid, M);
			printf("%s: T_camera_from_grid (mm), reprojection RMS %.3f px\n", images[k], res.rms_px);
			for (int r = 0; r < 4; r++)
				printf("  %12.6f %12.6f %12.6f %12.4f\n", M[4 * r], M[4 * r + 1], M[4 * r + 2], M[4 * r + 3]);
		} else if (res.verdict == VISION_RMS_TOO_HIGH) {
			printf("%s: no pose: %s (%.3f px > %.3f px)\n", images[k], verdict_text(res.verdict), res.rms_px,
			       cfg.max_rms_px ? cfg.max_rms_px : VISION_DEFAULT_MAX_RMS_PX);
		} else {
			printf("%s: no pose: %s\n", images[k], verdict_text(res.verdict));
		}
	}
	free(img);
	vision_ctx_destroy(ctx);
	return failed;
}
ENDOCAL_COMMAND(pose, cmd_pose, "grid pose T_camera_from_grid in chessboard images");
