/*
 * vision.cpp — OpenCV behind the C interface of vision.h: chessboard corners with
 * sub-pixel refinement, the board's orientation fixed from its square colours, the grid
 * pose by solvePnP, Zhang's intrinsics (calibrateCamera), FileStorage intrinsics files,
 * projection and the first paper's reprojection check. Image files are not here
 * (imgfile.h: libpng and TurboJPEG, so nothing links OpenCV's imgcodecs).
 *
 * Corner order (vision.h fixes the board frame): cv::findChessboardCorners returns the
 * C x R corners row by row, but it may start at any of the board's ends. The four
 * labellings that keep the grid structure are tried: identity, reversed rows, reversed
 * columns, both (a half turn). Two of them are right-handed in the image (grid z pointing
 * away from the camera, i.e. (p10 - p00) x (p01 - p00) > 0 with v pointing down); of these
 * two (a half turn apart) the right one is the one whose "black" squares (a + b even,
 * square (0,0) between corners (0,0) and (1,1)) are dark. Since C + R is odd, a half turn
 * swaps the colour of every interior square, so the test is decisive whenever the image
 * has contrast; otherwise the verdict is VISION_AMBIGUOUS, never a guess.
 *
 * Invariants: every extern "C" function catches every exception (cv::Exception,
 * std::bad_alloc, anything) and returns a status; outputs are written only on success.
 * The context's vectors and matrices are reused from frame to frame (OpenCV's own
 * internals still allocate: the context lives in a worker thread, not the real-time loop).
 */
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/core/utils/logger.hpp>

#include <cerrno>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <algorithm>
#include <cstring>
#include <string>
#include <vector>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

extern "C" {
#include "endocal/ec.h"
#include "endocal/vision.h"
}

namespace {

/* Library code never prints: OpenCV's own log (e.g. "Can't open file ... in write mode")
 * is silenced when this library is loaded; our callers report through return codes. */
struct quiet_opencv {
	quiet_opencv() { cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT); }
} quiet_opencv_instance;

void say(char *why, size_t why_len, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
void say(char *why, size_t why_len, const char *fmt, ...)
{
	if (!why || why_len == 0)
		return;
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(why, why_len, fmt, ap);
	va_end(ap);
}

bool file_exists(const char *path)
{
	struct stat st;
	return stat(path, &st) == 0;
}

cv::Mat camera_matrix(const struct vision_intrinsics *K)
{
	cv::Mat M = (cv::Mat_<double>(3, 3) << K->fx, 0, K->cx, 0, K->fy, K->cy, 0, 0, 1);
	return M;
}

cv::Mat dist_coeffs(const struct vision_intrinsics *K)
{
	cv::Mat d(1, (int)K->n_dist, CV_64F);
	for (uint32_t k = 0; k < K->n_dist; k++)
		d.at<double>(0, (int)k) = K->dist[k];
	return d;
}

struct ec_pose pose_from_rt(const cv::Mat &rvec, const cv::Mat &tvec)
{
	cv::Mat R;
	cv::Rodrigues(rvec, R);
	double r[9];
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			r[3 * i + j] = R.at<double>(i, j);
	struct ec_pose p;
	p.q = ec_quat_from_mat3(r);
	p.t = ec_v3(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
	return p;
}

void rt_from_pose(struct ec_pose p, cv::Mat &rvec, cv::Mat &tvec)
{
	double r[9];
	ec_quat_to_mat3(p.q, r);
	cv::Mat R(3, 3, CV_64F, r);
	cv::Rodrigues(R, rvec);
	tvec = (cv::Mat_<double>(3, 1) << p.t.x, p.t.y, p.t.z);
}

/* Mean grey level of a 3x3 patch around (u, v), clamped to the image. */
double patch_mean(const cv::Mat &img, double u, double v)
{
	int cu = (int)std::lround(u), cv_ = (int)std::lround(v);
	double s = 0;
	int n = 0;
	for (int dv = -1; dv <= 1; dv++)
		for (int du = -1; du <= 1; du++) {
			int x = cu + du, y = cv_ + dv;
			if (x < 0 || y < 0 || x >= img.cols || y >= img.rows)
				continue;
			s += img.at<uint8_t>(y, x);
			n++;
		}
	return n ? s / n : -1;
}

}  // namespace

struct vision_ctx {
	struct vision_config cfg;
	cv::Mat K, dist;
	std::vector<cv::Point3f> obj;
	std::vector<cv::Point2f> found, ordered, proj;
	cv::Mat rvec, tvec;
	cv::Mat smooth, small;
	int win = 5;
	std::vector<float> resid, sorted;
	std::vector<cv::Point2f> redo;
	std::vector<size_t> redo_idx;
};

/* ---- checks ------------------------------------------------------------------------ */

extern "C" int vision_board_check(const struct vision_board *b, char *why, size_t why_len)
{
	if (!b) {
		say(why, why_len, "no board given");
		return EC_EARG;
	}
	if (b->cols < 2 || b->rows < 2) {
		say(why, why_len, "board %ux%u: at least 2x2 inner corners are needed", b->cols, b->rows);
		return EC_EARG;
	}
	if ((uint64_t)b->cols * b->rows > VISION_MAX_CORNERS) {
		say(why, why_len, "board %ux%u: more than %d inner corners", b->cols, b->rows, VISION_MAX_CORNERS);
		return EC_EARG;
	}
	if ((b->cols + b->rows) % 2 == 0) {
		say(why, why_len,
		    "board %ux%u: columns + rows of inner corners must be odd, or a half turn of the board "
		    "looks the same and its pose is ambiguous",
		    b->cols, b->rows);
		return EC_EARG;
	}
	if (!(std::isfinite(b->square_mm) && b->square_mm > 0)) {
		say(why, why_len, "board %ux%u: square size %g mm must be positive", b->cols, b->rows, b->square_mm);
		return EC_EARG;
	}
	return EC_OK;
}

extern "C" int vision_board_parse(const char *text, struct vision_board *b)
{
	if (!text || !b)
		return EC_EARG;
	unsigned c = 0, r = 0;
	int used = 0;
	if (sscanf(text, "%u%*[xX]%u%n", &c, &r, &used) != 2 || text[used] != '\0' || c == 0 || r == 0 ||
	    text[0] < '0' || text[0] > '9')
		return EC_EPARSE;
	b->cols = c;
	b->rows = r;
	return EC_OK;
}

extern "C" int vision_intrinsics_check(const struct vision_intrinsics *K, char *why, size_t why_len)
{
	if (!K) {
		say(why, why_len, "no intrinsics given");
		return EC_EARG;
	}
	if (!(std::isfinite(K->fx) && std::isfinite(K->fy) && K->fx > 0 && K->fy > 0)) {
		say(why, why_len, "intrinsics: focal lengths fx=%g fy=%g must be positive", K->fx, K->fy);
		return EC_EARG;
	}
	if (!(std::isfinite(K->cx) && std::isfinite(K->cy))) {
		say(why, why_len, "intrinsics: principal point is not finite");
		return EC_EARG;
	}
	if (K->n_dist != 0 && K->n_dist != 4 && K->n_dist != 5 && K->n_dist != 8) {
		say(why, why_len, "intrinsics: %u distortion coefficients (0, 4, 5 or 8 are supported)", K->n_dist);
		return EC_EARG;
	}
	for (uint32_t k = 0; k < VISION_MAX_DIST; k++)
		if (!std::isfinite(K->dist[k]) || (k >= K->n_dist && K->dist[k] != 0)) {
			say(why, why_len, "intrinsics: distortion coefficient %u is not finite or unused but non-zero", k);
			return EC_EARG;
		}
	if ((K->width == 0) != (K->height == 0)) {
		say(why, why_len, "intrinsics: image size %ux%u: both or neither must be 0", K->width, K->height);
		return EC_EARG;
	}
	if (K->width && (K->cx < 0 || K->cy < 0 || K->cx > K->width || K->cy > K->height)) {
		say(why, why_len, "intrinsics: principal point (%g, %g) outside the %ux%u image", K->cx, K->cy,
		    K->width, K->height);
		return EC_EARG;
	}
	return EC_OK;
}

/* ---- context ----------------------------------------------------------------------- */

extern "C" int vision_ctx_create(const struct vision_config *cfg, struct vision_ctx **out, char *why, size_t why_len)
{
	if (!cfg || !out) {
		say(why, why_len, "no configuration given");
		return EC_EARG;
	}
	int rc = vision_board_check(&cfg->board, why, why_len);
	if (rc)
		return rc;
	if (!(cfg->max_rms_px >= 0) || !std::isfinite(cfg->max_rms_px)) {
		say(why, why_len, "max_rms_px %g must be >= 0", cfg->max_rms_px);
		return EC_EARG;
	}
	try {
		vision_ctx *c = new vision_ctx();
		c->cfg = *cfg;
		if (c->cfg.max_rms_px == 0)
			c->cfg.max_rms_px = VISION_DEFAULT_MAX_RMS_PX;
		c->obj.reserve(cfg->board.cols * cfg->board.rows);
		for (uint32_t j = 0; j < cfg->board.rows; j++)
			for (uint32_t i = 0; i < cfg->board.cols; i++)
				c->obj.emplace_back((float)(i * cfg->board.square_mm), (float)(j * cfg->board.square_mm), 0.f);
		c->found.reserve(c->obj.size());
		c->ordered.reserve(c->obj.size());
		c->proj.reserve(c->obj.size());
		*out = c;
		return EC_OK;
	} catch (...) {
		say(why, why_len, "out of memory creating the vision context");
		return EC_ESYS;
	}
}

extern "C" void vision_ctx_destroy(struct vision_ctx *ctx)
{
	delete ctx;
}

namespace {

/* Detects, orders and refines. Returns EC_OK, or EC_ENOTFOUND with *verdict set. */
int detect(vision_ctx *c, const cv::Mat &img, enum vision_verdict *verdict)
{
	const int C = (int)c->cfg.board.cols, R = (int)c->cfg.board.rows;
	c->found.clear();
	/* Two passes, cheapest first. A global threshold after histogram equalization finds a
	 * well-lit board in ~2 ms (VGA). Adaptive thresholding copes with vignetting but costs
	 * ~100 ms on a board cut off by the image border, and ADAPTIVE together with NORMALIZE
	 * took 4.8 s on such an image here: never combined. */
	bool ok = cv::findChessboardCorners(img, cv::Size(C, R), c->found,
					    cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK);
	if (!ok && !(c->cfg.flags & VISION_NO_ADAPTIVE)) {
		c->found.clear();
		/* the adaptive pass runs at most at 640 px width (936 ms -> 331 ms on a cut-off
		 * board at 1280x720); its corners are refined at full resolution below */
		if (img.cols > 800) {
			const double scale = 640.0 / img.cols;
			cv::resize(img, c->small, cv::Size(), scale, scale, cv::INTER_AREA);
			ok = cv::findChessboardCorners(c->small, cv::Size(C, R), c->found,
						       cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_FAST_CHECK);
			for (cv::Point2f &p : c->found)
				p = cv::Point2f((float)((p.x + 0.5) / scale - 0.5), (float)((p.y + 0.5) / scale - 0.5));
		} else {
			ok = cv::findChessboardCorners(img, cv::Size(C, R), c->found,
						       cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_FAST_CHECK);
		}
	}
	if (!ok || (int)c->found.size() != C * R) {
		*verdict = VISION_NOT_FOUND;
		return EC_ENOTFOUND;
	}
	/* A corner on the image border means the board may be cut off (the detector can
	 * lock onto a partial board whose outer row is the image edge): refuse it. */
	const float border = 2.0f;
	for (const cv::Point2f &p : c->found)
		if (p.x < border || p.y < border || p.x > img.cols - 1 - border || p.y > img.rows - 1 - border) {
			*verdict = VISION_NOT_FOUND;
			return EC_ENOTFOUND;
		}
	/* sub-pixel refinement: half window below half the smallest corner spacing */
	double min_sp = 1e30;
	for (int j = 0; j < R; j++)
		for (int i = 0; i < C; i++) {
			const cv::Point2f &p = c->found[j * C + i];
			if (i + 1 < C)
				min_sp = std::min(min_sp, (double)cv::norm(p - c->found[j * C + i + 1]));
			if (j + 1 < R)
				min_sp = std::min(min_sp, (double)cv::norm(p - c->found[(j + 1) * C + i]));
		}
	int win = c->cfg.subpix_win ? (int)c->cfg.subpix_win : (int)std::floor(min_sp * 0.4);
	win = std::max(2, std::min(win, 11));
	c->win = win;
	/* refine on a slightly smoothed copy: on sharp edges the gradient lives in single
	 * pixels and cornerSubPix locks towards pixel positions (~0.07 px on a frontal,
	 * axis-aligned board); a sigma of 1 px spreads it without moving the saddle point */
	cv::GaussianBlur(img, c->smooth, cv::Size(0, 0), 1.0);
	cv::cornerSubPix(c->smooth, c->found, cv::Size(win, win), cv::Size(-1, -1),
			 cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 40, 0.001));

	/* the four labellings: idx(i, j) in the detector's order */
	int best = -1;
	double best_contrast = 0;
	for (int lab = 0; lab < 4; lab++) {
		auto at = [&](int i, int j) -> const cv::Point2f & {
			int ii = (lab & 1) ? C - 1 - i : i, jj = (lab & 2) ? R - 1 - j : j;
			return c->found[jj * C + ii];
		};
		cv::Point2f ex = at(1, 0) - at(0, 0), ey = at(0, 1) - at(0, 0);
		if (ex.x * ey.y - ex.y * ey.x <= 0)
			continue;   /* left-handed: grid z would point at the camera */
		double black = 0, white = 0;
		int nb = 0, nw = 0;
		for (int b = 0; b + 1 < R; b++)
			for (int a = 0; a + 1 < C; a++) {
				cv::Point2f m = (at(a, b) + at(a + 1, b) + at(a, b + 1) + at(a + 1, b + 1)) * 0.25f;
				double g = patch_mean(img, m.x, m.y);
				if ((a + b) % 2 == 0) {
					black += g;
					nb++;
				} else {
					white += g;
					nw++;
				}
			}
		double contrast = (nw ? white / nw : 0) - (nb ? black / nb : 0);
		if (contrast > best_contrast) {
			best_contrast = contrast;
			best = lab;
		}
	}
	/* C, R >= 2 with C + R odd leaves at least one interior square: a board with 1 row of
	 * squares (2 x 3 corners) still has two. 8 grey levels is far below any real board. */
	if (best < 0 || best_contrast < 8.0) {
		*verdict = VISION_AMBIGUOUS;
		return EC_ENOTFOUND;
	}
	c->ordered.resize(C * R);
	for (int j = 0; j < R; j++)
		for (int i = 0; i < C; i++) {
			int ii = (best & 1) ? C - 1 - i : i, jj = (best & 2) ? R - 1 - j : j;
			c->ordered[j * C + i] = c->found[jj * C + ii];
		}
	return EC_OK;
}

/* A corner that the detector placed badly (seen at the board's edge on steep views: a
 * few px off, where cornerSubPix's small window cannot reach the saddle) stands out
 * against the first pose: residual above max(0.5 px, 6 x median). Such corners (at most
 * a quarter of them) are refined again from their reprojected position, and the pose is
 * solved again from the first one. Returns solvePnP's success. */
bool refine_outliers(vision_ctx *c)
{
	const size_t n = c->ordered.size();
	cv::projectPoints(c->obj, c->rvec, c->tvec, c->K, c->dist, c->proj);
	c->resid.resize(n);
	for (size_t k = 0; k < n; k++)
		c->resid[k] = (float)cv::norm(c->proj[k] - c->ordered[k]);
	c->sorted = c->resid;
	std::nth_element(c->sorted.begin(), c->sorted.begin() + n / 2, c->sorted.end());
	const float thr = std::max(0.5f, 6.0f * c->sorted[n / 2]);
	c->redo.clear();
	c->redo_idx.clear();
	for (size_t k = 0; k < n; k++)
		if (c->resid[k] > thr) {
			c->redo.push_back(c->proj[k]);
			c->redo_idx.push_back(k);
		}
	if (c->redo.empty() || c->redo.size() > n / 4)
		return true;
	cv::cornerSubPix(c->smooth, c->redo, cv::Size(c->win, c->win), cv::Size(-1, -1),
			 cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 40, 0.001));
	for (size_t i = 0; i < c->redo.size(); i++)
		c->ordered[c->redo_idx[i]] = c->redo[i];
	return cv::solvePnP(c->obj, c->ordered, c->K, c->dist, c->rvec, c->tvec, true, cv::SOLVEPNP_ITERATIVE);
}

int check_image(const vision_ctx *c, const uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride,
		bool need_k)
{
	if (!grey || width == 0 || height == 0 || width > 16384 || height > 16384 || stride < width)
		return EC_EARG;
	if (need_k && c->cfg.K.width && (c->cfg.K.width != width || c->cfg.K.height != height))
		return EC_EARG;
	return EC_OK;
}

}  // namespace

extern "C" int vision_pose(struct vision_ctx *ctx, const uint8_t *grey, uint32_t width, uint32_t height,
			   uint32_t stride, struct vision_result *out)
{
	if (!ctx || !out)
		return EC_EARG;
	int rc = check_image(ctx, grey, width, height, stride, true);
	if (rc)
		return rc;
	if (vision_intrinsics_check(&ctx->cfg.K, nullptr, 0))
		return EC_EARG;
	try {
		vision_ctx *c = ctx;
		cv::Mat img((int)height, (int)width, CV_8UC1, const_cast<uint8_t *>(grey), stride);
		enum vision_verdict verdict = VISION_POSE;
		const uint32_t n = c->cfg.board.cols * c->cfg.board.rows;
		if (detect(c, img, &verdict) != EC_OK) {
			out->verdict = verdict;
			out->T_camera_from_grid = ec_pose_identity();
			out->rms_px = 0;
			out->n_corners = 0;
			return EC_OK;
		}
		if (c->K.empty()) {
			c->K = camera_matrix(&c->cfg.K);
			c->dist = dist_coeffs(&c->cfg.K);
		}
		bool ok = cv::solvePnP(c->obj, c->ordered, c->K, c->dist, c->rvec, c->tvec, false, cv::SOLVEPNP_ITERATIVE);
		if (ok)
			ok = refine_outliers(c);
		struct ec_pose E = ec_pose_identity();
		double rms = 0;
		if (ok) {
			E = pose_from_rt(c->rvec, c->tvec);
			cv::projectPoints(c->obj, c->rvec, c->tvec, c->K, c->dist, c->proj);
			double s = 0;
			for (uint32_t k = 0; k < n; k++) {
				cv::Point2f d = c->proj[k] - c->ordered[k];
				s += (double)d.x * d.x + (double)d.y * d.y;
			}
			rms = std::sqrt(s / n);
		}
		if (!ok || !ec_pose_is_finite(E) || !std::isfinite(rms) || E.t.z <= 0) {
			verdict = VISION_PNP_FAILED;
			E = ec_pose_identity();
			rms = 0;
		} else if (rms > c->cfg.max_rms_px) {
			verdict = VISION_RMS_TOO_HIGH;
			E = ec_pose_identity();
		}
		out->verdict = verdict;
		out->T_camera_from_grid = E;
		out->rms_px = rms;
		out->n_corners = n;
		for (uint32_t k = 0; k < n; k++) {
			out->corner_px[k][0] = c->ordered[k].x;
			out->corner_px[k][1] = c->ordered[k].y;
		}
		return EC_OK;
	} catch (...) {
		return EC_ENUMERIC;
	}
}

extern "C" int vision_corners(struct vision_ctx *ctx, const uint8_t *grey, uint32_t width, uint32_t height,
			      uint32_t stride, float corner_px[][2])
{
	if (!ctx || !corner_px)
		return EC_EARG;
	int rc = check_image(ctx, grey, width, height, stride, false);
	if (rc)
		return rc;
	try {
		cv::Mat img((int)height, (int)width, CV_8UC1, const_cast<uint8_t *>(grey), stride);
		enum vision_verdict verdict;
		if (detect(ctx, img, &verdict) != EC_OK)
			return EC_ENOTFOUND;
		for (size_t k = 0; k < ctx->ordered.size(); k++) {
			corner_px[k][0] = ctx->ordered[k].x;
			corner_px[k][1] = ctx->ordered[k].y;
		}
		return EC_OK;
	} catch (...) {
		return EC_ENUMERIC;
	}
}

/* ---- intrinsics ---------------------------------------------------------------------- */

extern "C" int vision_calibrate(const struct vision_board *b, uint32_t width, uint32_t height, uint32_t n_views,
				const float (*corner_px)[2], uint32_t n_dist, struct vision_intrinsics *out,
				double *rms_px)
{
	if (!b || !corner_px || !out || !rms_px || vision_board_check(b, nullptr, 0) || n_views < 3 ||
	    n_views > VISION_MAX_VIEWS || width == 0 || height == 0 || (n_dist != 4 && n_dist != 5 && n_dist != 8))
		return EC_EARG;
	try {
		const uint32_t n = b->cols * b->rows;
		std::vector<std::vector<cv::Point3f>> obj(n_views);
		std::vector<std::vector<cv::Point2f>> img(n_views);
		for (uint32_t v = 0; v < n_views; v++) {
			for (uint32_t j = 0; j < b->rows; j++)
				for (uint32_t i = 0; i < b->cols; i++)
					obj[v].emplace_back((float)(i * b->square_mm), (float)(j * b->square_mm), 0.f);
			for (uint32_t k = 0; k < n; k++) {
				const float *p = corner_px[v * n + k];
				if (!std::isfinite(p[0]) || !std::isfinite(p[1]))
					return EC_EARG;
				img[v].emplace_back(p[0], p[1]);
			}
		}
		int flags = n_dist == 4 ? cv::CALIB_FIX_K3 : n_dist == 8 ? cv::CALIB_RATIONAL_MODEL : 0;
		cv::Mat K, d;
		std::vector<cv::Mat> rv, tv;
		double rms = cv::calibrateCamera(obj, img, cv::Size((int)width, (int)height), K, d, rv, tv, flags,
						 cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 100,
								  1e-12));
		struct vision_intrinsics r;
		std::memset(&r, 0, sizeof r);
		r.width = width;
		r.height = height;
		r.fx = K.at<double>(0, 0);
		r.fy = K.at<double>(1, 1);
		r.cx = K.at<double>(0, 2);
		r.cy = K.at<double>(1, 2);
		r.n_dist = n_dist;
		for (uint32_t k = 0; k < n_dist && k < (uint32_t)d.total(); k++)
			r.dist[k] = d.at<double>((int)k);
		if (!std::isfinite(rms) || vision_intrinsics_check(&r, nullptr, 0))
			return EC_ENUMERIC;
		*out = r;
		*rms_px = rms;
		return EC_OK;
	} catch (...) {
		return EC_ENUMERIC;
	}
}

extern "C" int vision_intrinsics_read(const char *path, struct vision_intrinsics *out, char *why, size_t why_len)
{
	if (!path || !out) {
		say(why, why_len, "no intrinsics file given");
		return EC_EARG;
	}
	if (!file_exists(path)) {
		say(why, why_len, "%s: no such file", path);
		return EC_ENOTFOUND;
	}
	try {
		cv::FileStorage fs;
		try {
			if (!fs.open(path, cv::FileStorage::READ)) {
				say(why, why_len, "%s: not an OpenCV FileStorage file (YAML or XML)", path);
				return EC_EPARSE;
			}
		} catch (const cv::Exception &e) {
			say(why, why_len, "%s: not an OpenCV FileStorage file: %s", path, e.msg.c_str());
			return EC_EPARSE;
		}
		cv::Mat K, d;
		cv::FileNode nk = fs["camera_matrix"];
		if (nk.empty()) {
			say(why, why_len, "%s: key camera_matrix is missing", path);
			return EC_EPARSE;
		}
		try {
			nk >> K;
		} catch (const cv::Exception &) {
			K.release();
		}
		if (K.rows != 3 || K.cols != 3 || K.channels() != 1) {
			say(why, why_len, "%s: key camera_matrix is not a 3x3 matrix", path);
			return EC_EPARSE;
		}
		K.convertTo(K, CV_64F);
		cv::FileNode nd = fs["distortion_coefficients"];
		if (nd.empty()) {
			say(why, why_len, "%s: key distortion_coefficients is missing", path);
			return EC_EPARSE;
		}
		try {
			nd >> d;
		} catch (const cv::Exception &) {
			d.release();
		}
		if (d.channels() != 1 || (d.rows != 1 && d.cols != 1 && !d.empty())) {
			say(why, why_len, "%s: key distortion_coefficients is not a 1xN or Nx1 matrix", path);
			return EC_EPARSE;
		}
		d.convertTo(d, CV_64F);
		size_t nd_n = d.total();
		if (nd_n != 0 && nd_n != 4 && nd_n != 5 && nd_n != 8 && nd_n != 12 && nd_n != 14) {
			say(why, why_len, "%s: key distortion_coefficients has %zu entries (4, 5, 8, 12 or 14 expected)",
			    path, nd_n);
			return EC_EPARSE;
		}
		struct vision_intrinsics r;
		std::memset(&r, 0, sizeof r);
		for (size_t k = 8; k < nd_n; k++)
			if (d.at<double>((int)k) != 0) {
				say(why, why_len,
				    "%s: key distortion_coefficients: entry %zu (thin prism / tilt) is non-zero; only "
				    "k1 k2 p1 p2 k3 k4 k5 k6 are supported",
				    path, k);
				return EC_EPARSE;
			}
		r.n_dist = nd_n > 8 ? 8 : (uint32_t)nd_n;
		for (uint32_t k = 0; k < r.n_dist; k++)
			r.dist[k] = d.at<double>((int)k);
		if (K.at<double>(0, 1) != 0 || K.at<double>(1, 0) != 0 || K.at<double>(2, 0) != 0 ||
		    K.at<double>(2, 1) != 0 || K.at<double>(2, 2) != 1) {
			say(why, why_len, "%s: key camera_matrix is not of the form [fx 0 cx; 0 fy cy; 0 0 1]", path);
			return EC_EPARSE;
		}
		r.fx = K.at<double>(0, 0);
		r.fy = K.at<double>(1, 1);
		r.cx = K.at<double>(0, 2);
		r.cy = K.at<double>(1, 2);
		cv::FileNode nw = fs["image_width"], nh = fs["image_height"];
		if (!nw.empty() || !nh.empty()) {
			if (!nw.isInt() || !nh.isInt() || (int)nw <= 0 || (int)nh <= 0) {
				say(why, why_len, "%s: keys image_width/image_height must both be positive integers", path);
				return EC_EPARSE;
			}
			r.width = (uint32_t)(int)nw;
			r.height = (uint32_t)(int)nh;
		}
		char sub[200] = "";
		if (vision_intrinsics_check(&r, sub, sizeof sub)) {
			say(why, why_len, "%s: %s", path, sub);
			return EC_EARG;
		}
		*out = r;
		return EC_OK;
	} catch (...) {
		say(why, why_len, "%s: could not be read", path);
		return EC_EPARSE;
	}
}

extern "C" int vision_intrinsics_write(const char *path, const struct vision_intrinsics *K, double rms_px, char *why,
				       size_t why_len)
{
	if (!path || !K || vision_intrinsics_check(K, why, why_len))
		return EC_EARG;
	try {
		std::string p(path);
		size_t dot = p.find_last_of('.'), slash = p.find_last_of('/');
		std::string ext = (dot != std::string::npos && (slash == std::string::npos || dot > slash)) ? p.substr(dot)
													     : ".yml";
		if (ext != ".xml" && ext != ".yml" && ext != ".yaml")
			ext = ".yml";
		std::string tmp = p + ".tmp" + std::to_string((long)getpid()) + ext;
		{
			cv::FileStorage fs(tmp, cv::FileStorage::WRITE);
			if (!fs.isOpened()) {
				say(why, why_len, "%s: cannot write (%s)", tmp.c_str(), std::strerror(errno));
				return EC_ESYS;
			}
			if (K->width) {
				fs << "image_width" << (int)K->width;
				fs << "image_height" << (int)K->height;
			}
			fs << "camera_matrix" << camera_matrix(K);
			fs << "distortion_coefficients" << dist_coeffs(K);
			if (rms_px >= 0)
				fs << "avg_reprojection_error" << rms_px;
			fs.release();
		}
		int fd = open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
		if (fd < 0 || fsync(fd) != 0) {
			int e = errno;
			if (fd >= 0)
				close(fd);
			unlink(tmp.c_str());
			say(why, why_len, "%s: cannot sync (%s)", tmp.c_str(), std::strerror(e));
			return EC_ESYS;
		}
		close(fd);
		if (rename(tmp.c_str(), path) != 0) {
			int e = errno;
			unlink(tmp.c_str());
			say(why, why_len, "%s: cannot rename into place (%s)", path, std::strerror(e));
			return EC_ESYS;
		}
		return EC_OK;
	} catch (...) {
		say(why, why_len, "%s: could not be written", path);
		return EC_ESYS;
	}
}

/* ---- projection ---------------------------------------------------------------------- */

extern "C" int vision_project(const struct vision_intrinsics *K, struct ec_pose T_camera_from_grid, uint32_t n,
			      const struct ec_vec3 *p_grid, double (*uv)[2])
{
	if (!K || !p_grid || !uv || n == 0 || vision_intrinsics_check(K, nullptr, 0) ||
	    !ec_pose_is_finite(T_camera_from_grid))
		return EC_EARG;
	try {
		std::vector<cv::Point3d> obj(n);
		for (uint32_t k = 0; k < n; k++) {
			struct ec_vec3 pc = ec_pose_apply(T_camera_from_grid, p_grid[k]);
			if (!(pc.z > 0))
				return EC_ENUMERIC;
			obj[k] = cv::Point3d(p_grid[k].x, p_grid[k].y, p_grid[k].z);
		}
		cv::Mat rvec, tvec;
		rt_from_pose(T_camera_from_grid, rvec, tvec);
		std::vector<cv::Point2d> img;
		cv::projectPoints(obj, rvec, tvec, camera_matrix(K), dist_coeffs(K), img);
		for (uint32_t k = 0; k < n; k++)
			if (!std::isfinite(img[k].x) || !std::isfinite(img[k].y))
				return EC_ENUMERIC;
		for (uint32_t k = 0; k < n; k++) {
			uv[k][0] = img[k].x;
			uv[k][1] = img[k].y;
		}
		return EC_OK;
	} catch (...) {
		return EC_ENUMERIC;
	}
}

extern "C" int vision_reproj_check(const struct vision_intrinsics *K, const struct vision_board *b,
				   struct ec_pose X_marker_from_camera, struct ec_pose G_tracker_from_grid,
				   struct ec_pose H_tracker_from_marker, struct ec_pose E_camera_from_grid,
				   double *mean_px, double *mean_centroid_px)
{
	if (!K || !b || vision_board_check(b, nullptr, 0))
		return EC_EARG;
	try {
		const uint32_t n = b->cols * b->rows;
		std::vector<struct ec_vec3> pts(n);
		for (uint32_t j = 0; j < b->rows; j++)
			for (uint32_t i = 0; i < b->cols; i++)
				pts[j * b->cols + i] = ec_v3(i * b->square_mm, j * b->square_mm, 0);
		/* E_pred = X^-1 H^-1 G: grid -> tracker -> marker -> camera */
		struct ec_pose E_pred = ec_pose_compose(
			ec_pose_inverse(X_marker_from_camera),
			ec_pose_compose(ec_pose_inverse(H_tracker_from_marker), G_tracker_from_grid));
		std::vector<double> a(2 * n), o(2 * n);
		int rc = vision_project(K, E_pred, n, pts.data(), reinterpret_cast<double(*)[2]>(a.data()));
		if (rc)
			return rc;
		rc = vision_project(K, E_camera_from_grid, n, pts.data(), reinterpret_cast<double(*)[2]>(o.data()));
		if (rc)
			return rc;
		double ca[2] = {0, 0}, co[2] = {0, 0};
		for (uint32_t k = 0; k < n; k++)
			for (int d = 0; d < 2; d++) {
				ca[d] += a[2 * k + d] / n;
				co[d] += o[2 * k + d] / n;
			}
		double s = 0, sc = 0;
		for (uint32_t k = 0; k < n; k++) {
			s += std::hypot(a[2 * k] - o[2 * k], a[2 * k + 1] - o[2 * k + 1]);
			sc += std::hypot((a[2 * k] - ca[0]) - (o[2 * k] - co[0]), (a[2 * k + 1] - ca[1]) - (o[2 * k + 1] - co[1]));
		}
		if (mean_px)
			*mean_px = s / n;
		if (mean_centroid_px)
			*mean_centroid_px = sc / n;
		return EC_OK;
	} catch (...) {
		return EC_ENUMERIC;
	}
}
