/*
 * vision.h — the eye side of the calibration: chessboard corners, the grid pose
 * E = T_camera_from_grid, camera intrinsics, and the reprojection check of the first
 * paper. Implemented over OpenCV in src/shim/vision.cpp behind extern "C"; no C++
 * exception ever crosses this interface (every entry point catches and returns a code).
 *
 * Board convention (fixed to the board, never to the detector's corner order):
 *   A board has C x R INNER corners (C columns along the grid x axis, R rows along y),
 *   C + R odd (so the board is not symmetric under a half turn; other boards are refused
 *   with EC_EARG), squares of side s mm. Corner (i, j), i = 0..C-1, j = 0..R-1, has the
 *   object point (i*s, j*s, 0) in the grid frame; z = x cross y points into the board
 *   (away from a camera that sees it). The square [-s,0] x [-s,0] (the one diagonally
 *   outside corner (0,0)) is black. The printed board thus has (C+1) x (R+1) squares
 *   and square (a, b) covering [a*s,(a+1)*s] x [b*s,(b+1)*s], a = -1..C-1, b = -1..R-1,
 *   is black when a + b is even.
 *   OpenCV's detector may start from either end of the board (and, for a square-ish
 *   board, in a transposed order); the shim reorders the corners by sampling the
 *   square colours so that corner k = j*C + i is always corner (i, j) above.
 *
 * Intrinsics: OpenCV's pinhole + distortion model (k1 k2 p1 p2 [k3 [k4 k5 k6]]), pixel
 * centres at integer coordinates (OpenCV's convention: pixel (0,0) covers [-0.5,0.5]^2).
 *
 * Threads: a struct vision_ctx belongs to one thread at a time (the daemon's vision
 * worker). The other functions are reentrant.
 */
#ifndef ENDOCAL_VISION_H
#define ENDOCAL_VISION_H

#include <stddef.h>
#include <stdint.h>

#include "endocal/rigid.h"

#define VISION_MAX_CORNERS 1024    /* C * R at most */
#define VISION_MAX_DIST 8          /* k1 k2 p1 p2 k3 k4 k5 k6 */
#define VISION_MAX_VIEWS 256       /* views for vision_calibrate */
#define VISION_DEFAULT_MAX_RMS_PX 1.0

struct vision_board {
	uint32_t cols;      /* C: inner corners along grid x, >= 2 */
	uint32_t rows;      /* R: inner corners along grid y, >= 2; C + R odd; C*R <= VISION_MAX_CORNERS */
	double square_mm;   /* s > 0 */
};

struct vision_intrinsics {
	uint32_t width, height;   /* image size the intrinsics belong to, pixels; 0 x 0 = any size */
	double fx, fy, cx, cy;    /* pixels */
	uint32_t n_dist;          /* 0, 4, 5 or 8 coefficients in use (the rest are 0) */
	double dist[VISION_MAX_DIST];   /* k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV order) */
};

/* Returns EC_OK, or EC_EARG when the board breaks a rule above: why (if not NULL,
 * why_len > 0) gets a sentence naming the rule ("board 8x6: C + R must be odd ..."). */
int vision_board_check(const struct vision_board *b, char *why, size_t why_len);

/* Parses "CxR" (e.g. "9x6") into b->cols/rows (square_mm untouched). EC_OK, EC_EPARSE
 * (not two positive integers joined by 'x'), EC_EARG (NULL). */
int vision_board_parse(const char *text, struct vision_board *b);

/* Returns EC_OK or EC_EARG (non-finite or non-positive focal length, n_dist not in
 * {0,4,5,8}, only one of width/height zero, principal point outside a known image size).
 * why as above. */
int vision_intrinsics_check(const struct vision_intrinsics *K, char *why, size_t why_len);

/* ---- pose of the grid in one grey image ---------------------------------------- */

struct vision_config {
	struct vision_board board;
	struct vision_intrinsics K;
	double max_rms_px;        /* poses with a larger reprojection RMS are refused; 0 -> default */
	uint32_t subpix_win;      /* half window of cornerSubPix, px; 0 -> automatic from the square size */
	uint32_t flags;           /* VISION_NO_ADAPTIVE or 0 */
};
/* Skip the second, adaptive-threshold detection pass (needed for uneven lighting such as
 * vignetting; ~100 ms on a VGA frame whose board is cut off by the border). */
#define VISION_NO_ADAPTIVE 1u

enum vision_verdict {
	VISION_POSE = 0,          /* pose found and accepted */
	VISION_NOT_FOUND,         /* no complete C x R board in the image (out of view, cut off, blurred) */
	VISION_AMBIGUOUS,         /* corners found but the square colours did not fix the board's orientation */
	VISION_RMS_TOO_HIGH,      /* pose found, reprojection RMS above max_rms_px */
	VISION_PNP_FAILED,        /* solvePnP failed or gave a non-finite pose / a board behind the camera */
};

struct vision_result {
	enum vision_verdict verdict;
	struct ec_pose T_camera_from_grid;   /* valid when verdict == VISION_POSE (else identity) */
	double rms_px;            /* reprojection RMS of the pose (VISION_POSE, VISION_RMS_TOO_HIGH); else 0 */
	uint32_t n_corners;       /* C*R when corners were found (ordered as above), else 0 */
	float corner_px[VISION_MAX_CORNERS][2];   /* corner k = j*C + i at (u, v) pixels */
};

struct vision_ctx;   /* reusable buffers (cv::Mat) of one worker: opaque */

/* Creates a context for cfg (copied). Returns EC_OK, EC_EARG (NULL, board or intrinsics
 * refused; why says which), EC_ESYS (out of memory). *out untouched on failure. */
int vision_ctx_create(const struct vision_config *cfg, struct vision_ctx **out, char *why, size_t why_len);
void vision_ctx_destroy(struct vision_ctx *ctx);   /* NULL is a no-op */

/* Finds the board in an 8-bit grey image (row r at grey + r*stride; width x height must
 * equal the intrinsics' size unless that is 0 x 0), refines the corners to sub-pixel
 * accuracy, fixes their order from the square colours, solves E = T_camera_from_grid by
 * solvePnP (iterative, with the distortion model) and its reprojection RMS in pixels,
 * re-refines corners whose residual stands out (> max(0.5 px, 6 x median)) and solves
 * again. A board with a corner within 2 px of the image border counts as cut off
 * (VISION_NOT_FOUND). The image is only read.
 * The context's buffers are reused; OpenCV's detector still allocates internally, so
 * call this from a worker thread, not a real-time loop.
 * Returns EC_OK with out->verdict saying whether there is a pose (never a wrong one on
 * purpose: see the verdicts), or EC_EARG (NULL, size differs from the intrinsics,
 * stride < width, width or height 0 or above 16384), or EC_ENUMERIC (OpenCV threw: out untouched).
 * On EC_OK *out is fully written; on failure untouched. */
int vision_pose(struct vision_ctx *ctx, const uint8_t *grey, uint32_t width, uint32_t height,
		uint32_t stride, struct vision_result *out);

/* Corners only (for collecting intrinsics views): same detection, refinement and
 * ordering as vision_pose; the context's intrinsics are not used (they may be all 0).
 * Returns EC_OK (corner_px filled, C*R of them), EC_ENOTFOUND (no board / ambiguous:
 * corner_px untouched), EC_EARG, EC_ENUMERIC. */
int vision_corners(struct vision_ctx *ctx, const uint8_t *grey, uint32_t width, uint32_t height,
		   uint32_t stride, float corner_px[][2]);

/* ---- intrinsics ---------------------------------------------------------------- */

/* Zhang's method (cv::calibrateCamera) on n_views views of the board, view v's corners
 * at corner_px[v * C*R + k] (ordered as above). n_dist 4, 5 or 8 picks the model
 * (8 = rational). On EC_OK *out gets the intrinsics (width, height set) and *rms_px the
 * overall reprojection RMS. Returns EC_EARG (NULL, n_views < 3 or > VISION_MAX_VIEWS,
 * bad board), EC_ENUMERIC (OpenCV failed or non-finite result); outputs untouched then. */
int vision_calibrate(const struct vision_board *b, uint32_t width, uint32_t height,
		     uint32_t n_views, const float (*corner_px)[2], uint32_t n_dist,
		     struct vision_intrinsics *out, double *rms_px);

/* Reads OpenCV FileStorage YAML/XML (format from the file name or content) with
 * camera_matrix (3x3), distortion_coefficients (1xN or Nx1, N in 0,4,5,8; 12/14 accepted
 * only when the extra terms are 0) and the optional image_width/image_height (absent: 0,
 * meaning "any image size").
 * Returns EC_OK, EC_ENOTFOUND (no such file), EC_EPARSE (not FileStorage, a key
 * missing or of the wrong shape: why names the file and the key), EC_EARG (values
 * break vision_intrinsics_check). *out untouched on failure. */
int vision_intrinsics_read(const char *path, struct vision_intrinsics *out, char *why, size_t why_len);

/* Writes K as FileStorage YAML (camera_matrix, distortion_coefficients, image_width,
 * image_height, and avg_reprojection_error when rms_px >= 0), atomically (tmp + rename).
 * Returns EC_OK, EC_EARG, EC_ESYS (cannot write; why names the path). */
int vision_intrinsics_write(const char *path, const struct vision_intrinsics *K, double rms_px,
			    char *why, size_t why_len);

/* ---- projection and the first paper's reprojection check ------------------------ */

/* Projects n grid points (mm, grid frame) through E = T_camera_from_grid and K (with
 * distortion) to pixels. Returns EC_OK, EC_EARG (NULL, n == 0), EC_ENUMERIC (a point at
 * or behind the camera plane z <= 0; uv untouched). */
int vision_project(const struct vision_intrinsics *K, struct ec_pose T_camera_from_grid,
		   uint32_t n, const struct ec_vec3 *p_grid, double (*uv)[2]);

/* The reprojection check of the first paper (its section V, eq. 33-35): the grid
 * corners are projected through the pose predicted by the calibration,
 *   E_pred = X^-1 H^-1 G   (T_camera_from_grid = (T_marker_from_camera)^-1 *
 *                           (T_tracker_from_marker)^-1 * T_tracker_from_grid),
 * and through the observed E; *mean_px is the mean pixel distance of the C*R pairs
 * (eq. 35). With the centroid correction (eq. 33-34) each projected set is first moved
 * so that its centroid is at the centroid of the observed set, i.e. the residual
 * translation of the whole pattern is removed and what is left measures rotation and
 * scale disagreement: *mean_centroid_px. Either output may be NULL.
 * Returns EC_OK, EC_EARG (NULL K/board, bad board), EC_ENUMERIC (a corner behind the
 * camera for either pose); outputs untouched on failure. */
int vision_reproj_check(const struct vision_intrinsics *K, const struct vision_board *b,
			struct ec_pose X_marker_from_camera, struct ec_pose G_tracker_from_grid,
			struct ec_pose H_tracker_from_marker, struct ec_pose E_camera_from_grid,
			double *mean_px, double *mean_centroid_px);

/* Image files and MJPEG frames are read and written by imgfile.h and jpeg.h (libpng and
 * TurboJPEG), not through OpenCV: see docs/architecture.md, "Shared libraries". */

#endif
