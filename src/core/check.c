/*
 * check.c — the live check of the calibration in force (check.h): per-pair errors of
 * G_i = H_i X E_i against the saved G, the latched holds flag, and the recheck that
 * tells a moved grid from a changed X.
 */
#include "endocal/check.h"
#include "endocal/ec.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define DEG (M_PI / 180.0)

void check_config_default(struct check_config *c)
{
	if (!c)
		return;
	c->max_overlay_mm = 2.0;
	c->max_rot_deg = 3.0;
	c->window_s = 1.0;
	c->recheck_s = 1.0;
	c->recheck_max_s = 5.0;
	c->recheck_min_rot_deg = 15.0;
	c->recheck_max_spread_mm = 2.0;
	c->recheck_ratio = 1.5;
}

static int pos(double v) { return isfinite(v) && v > 0; }

int check_config_valid(const struct check_config *c)
{
	if (!c || !pos(c->max_overlay_mm) || !pos(c->max_rot_deg) || !pos(c->window_s) || !pos(c->recheck_s) ||
	    !pos(c->recheck_max_s) || c->recheck_max_s < c->recheck_s || !isfinite(c->recheck_min_rot_deg) ||
	    c->recheck_min_rot_deg < 0 || !pos(c->recheck_max_spread_mm) || !isfinite(c->recheck_ratio) ||
	    c->recheck_ratio < 1)
		return EC_EARG;
	return EC_OK;
}

const char *check_verdict_name(enum check_verdict v)
{
	switch (v) {
	case CHECK_V_NONE: return "none";
	case CHECK_V_GRID_MOVED: return "grid moved";
	case CHECK_V_GRID_SAME: return "grid in place";
	case CHECK_V_X_BROKEN: return "X no longer holds";
	case CHECK_V_UNDECIDED: return "undecided";
	case CHECK_V_TOO_STILL: return "hand too still";
	case CHECK_V_TOO_FEW: return "too few pairs";
	}
	return "?";
}

int check_init(struct check *c, const struct check_config *cfg, const struct vision_board *board,
	       const struct vision_intrinsics *K)
{
	if (!c || !cfg || !board || !K || check_config_valid(cfg) != EC_OK)
		return EC_EARG;
	if (board->cols < 2 || board->rows < 2 || (uint64_t)board->cols * board->rows > VISION_MAX_CORNERS ||
	    !pos(board->square_mm))
		return EC_EARG;
	memset(c, 0, sizeof *c);
	c->cfg = *cfg;
	c->board = *board;
	c->K = *K;
	c->n_corners = board->cols * board->rows;
	for (uint32_t j = 0; j < board->rows; j++)
		for (uint32_t i = 0; i < board->cols; i++)
			c->corner[j * board->cols + i] = ec_v3(i * board->square_mm, j * board->square_mm, 0);
	c->above_since_ns = INT64_MIN;
	return EC_OK;
}

int check_set_config(struct check *c, const struct check_config *cfg)
{
	if (!c || check_config_valid(cfg) != EC_OK)
		return EC_EARG;
	c->cfg = *cfg;
	return EC_OK;
}

int check_set_calibration(struct check *c, struct ec_pose X, struct ec_pose G)
{
	if (!c)
		return EC_EARG;
	if (!ec_pose_is_finite(X) || !ec_pose_is_finite(G))
		return EC_ENUMERIC;
	c->X = X;
	c->G = G;
	c->have_calib = 1;
	c->holds = 1;
	c->above_since_ns = INT64_MIN;
	c->worst_overlay_mm = c->worst_rot_deg = 0;
	c->message[0] = 0;
	c->rechecking = 0;
	c->rc_n = 0;
	return EC_OK;
}

void check_clear_calibration(struct check *c)
{
	if (!c)
		return;
	c->have_calib = 0;
	c->holds = 0;
	c->rechecking = 0;
	c->message[0] = 0;
}

double check_overlay_mm(const struct check *c, struct ec_pose A, struct ec_pose B)
{
	/* |A p - B p| = |p - D p| with D = A^-1 B: one relative pose, then the corners */
	struct ec_pose D = ec_pose_compose(ec_pose_inverse(A), B);
	double s = 0;
	for (uint32_t k = 0; k < c->n_corners; k++) {
		struct ec_vec3 d = ec_v3_sub(ec_pose_apply(D, c->corner[k]), c->corner[k]);
		s += ec_v3_dot(d, d);
	}
	return sqrt(s / c->n_corners);
}

/* OpenCV's pinhole + distortion model (vision.h); 0 when the point is at or behind the
 * camera plane */
static int project(const struct vision_intrinsics *K, struct ec_vec3 p, double *u, double *v)
{
	if (!(p.z > 1e-9))
		return 0;
	double x = p.x / p.z, y = p.y / p.z;
	const double *k = K->dist;
	double r2 = x * x + y * y, r4 = r2 * r2, r6 = r4 * r2;
	double radial = (1 + k[0] * r2 + k[1] * r4 + k[4] * r6) / (1 + k[5] * r2 + k[6] * r4 + k[7] * r6);
	double xd = x * radial + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x);
	double yd = y * radial + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y;
	*u = K->fx * xd + K->cx;
	*v = K->fy * yd + K->cy;
	return 1;
}

static double reproj_px(const struct check *c, struct ec_pose H, const float (*corner_px)[2])
{
	if (!corner_px)
		return NAN;
	/* E_pred = X^-1 H^-1 G: the saved grid seen from this camera pose */
	struct ec_pose Ep = ec_pose_compose(ec_pose_inverse(ec_pose_compose(H, c->X)), c->G);
	double s = 0;
	for (uint32_t k = 0; k < c->n_corners; k++) {
		double u, v;
		if (!project(&c->K, ec_pose_apply(Ep, c->corner[k]), &u, &v))
			return NAN;
		double du = u - corner_px[k][0], dv = v - corner_px[k][1];
		s += du * du + dv * dv;
	}
	return sqrt(s / c->n_corners);
}

/* ---- recheck ---- */

/* mean of n poses: translations averaged, quaternions sign-aligned to the first, summed
 * and normalized (the chordal mean: exact for identical rotations, close for a spread of
 * a few degrees) */
struct mean_acc {
	struct ec_quat q0, q;
	struct ec_vec3 t;
	uint32_t n;
};

static void mean_add(struct mean_acc *m, struct ec_pose p)
{
	if (m->n == 0)
		m->q0 = p.q;
	struct ec_quat a = p.q;
	if (a.w * m->q0.w + a.x * m->q0.x + a.y * m->q0.y + a.z * m->q0.z < 0)
		a = (struct ec_quat){-a.w, -a.x, -a.y, -a.z};
	m->q = (struct ec_quat){m->q.w + a.w, m->q.x + a.x, m->q.y + a.y, m->q.z + a.z};
	m->t = ec_v3_add(m->t, p.t);
	m->n++;
}

static struct ec_pose mean_get(const struct mean_acc *m)
{
	struct ec_pose p = {ec_quat_normalize(m->q), ec_v3_scale(m->t, 1.0 / m->n)};
	return p;
}

/* the error at the camera's working distance L: overlay with the rotation weighted by L */
static double residual2(const struct check *c, struct ec_pose A, struct ec_pose B, double L)
{
	double o = check_overlay_mm(c, A, B);
	double r = ec_pose_rot_diff_deg(A, B) * DEG * L;
	return o * o + r * r;
}

void check_recheck_judge(const struct check *c, double duration_s, struct check_recheck_report *r)
{
	memset(r, 0, sizeof *r);
	r->pairs = c->rc_n;
	r->duration_s = duration_s;
	r->G_new = c->G;
	const uint32_t n = c->rc_n;
	for (uint32_t i = 1; i < n; i++) {
		double a = ec_pose_rot_diff_deg(c->rc_H[0], c->rc_H[i]);
		if (a > r->hand_rot_deg)
			r->hand_rot_deg = a;
	}
	if (n < CHECK_RECHECK_MIN_PAIRS) {
		r->verdict = CHECK_V_TOO_FEW;
		snprintf(r->message, sizeof r->message,
			 "recheck: only %u pairs in %.1f s: keep the grid in view while rechecking", n, duration_s);
		return;
	}
	if (r->hand_rot_deg < c->cfg.recheck_min_rot_deg) {
		r->verdict = CHECK_V_TOO_STILL;
		snprintf(r->message, sizeof r->message,
			 "recheck: the scope turned only %.0f deg in %.1f s (%.0f needed to tell a moved grid from a "
			 "changed X): tilt it over the grid while rechecking",
			 r->hand_rot_deg, duration_s, c->cfg.recheck_min_rot_deg);
		return;
	}
	struct mean_acc ga = {0}, xb = {0};
	for (uint32_t i = 0; i < n; i++) {
		mean_add(&ga, ec_pose_compose(c->rc_H[i], ec_pose_compose(c->X, c->rc_E[i])));
		/* X_i = H_i^-1 G E_i^-1 */
		mean_add(&xb, ec_pose_compose(ec_pose_inverse(c->rc_H[i]),
					      ec_pose_compose(c->G, ec_pose_inverse(c->rc_E[i]))));
	}
	struct ec_pose GA = mean_get(&ga), XB = mean_get(&xb);
	double sa = 0, sb = 0;
	for (uint32_t i = 0; i < n; i++) {
		double L = ec_v3_norm(c->rc_E[i].t);
		struct ec_pose Gi = ec_pose_compose(c->rc_H[i], ec_pose_compose(c->X, c->rc_E[i]));
		struct ec_pose GBi = ec_pose_compose(c->rc_H[i], ec_pose_compose(XB, c->rc_E[i]));
		sa += residual2(c, GA, Gi, L);
		sb += residual2(c, c->G, GBi, L);
	}
	r->residual_a_mm = sqrt(sa / n);
	r->residual_b_mm = sqrt(sb / n);
	r->G_new = GA;
	r->moved_mm = check_overlay_mm(c, c->G, GA);
	r->moved_deg = ec_pose_rot_diff_deg(c->G, GA);
	const double A = r->residual_a_mm, B = r->residual_b_mm, k = c->cfg.recheck_ratio;
	int agree = A <= c->cfg.recheck_max_spread_mm;
	if (agree && r->moved_mm <= c->cfg.max_overlay_mm && r->moved_deg <= c->cfg.max_rot_deg) {
		/* nothing moved: both explanations fit, and both say the calibration holds */
		r->verdict = CHECK_V_GRID_SAME;
		snprintf(r->message, sizeof r->message,
			 "recheck: calibration holds, the grid is where it was (%.1f mm, %.1f deg); %u pairs over %.0f "
			 "deg of hand rotation agree within %.2f mm",
			 r->moved_mm, r->moved_deg, n, r->hand_rot_deg, A);
	} else if (agree && B >= k * A) {
		r->verdict = CHECK_V_GRID_MOVED;
		snprintf(r->message, sizeof r->message,
			 "recheck: the grid moved by %.1f mm, %.1f deg; %u pairs over %.0f deg of hand rotation agree "
			 "on its new pose within %.2f mm (a changed X would leave %.2f mm): grid re-anchored, X "
			 "unchanged, calibration holds",
			 r->moved_mm, r->moved_deg, n, r->hand_rot_deg, A, B);
	} else if (!agree || A >= k * B) {
		r->verdict = CHECK_V_X_BROKEN;
		snprintf(r->message, sizeof r->message,
			 "recheck: X no longer holds: %u pairs over %.0f deg of hand rotation disagree on the grid "
			 "(%.2f mm; a changed X fits them to %.2f mm): recalibrate",
			 n, r->hand_rot_deg, A, B);
	} else {
		r->verdict = CHECK_V_UNDECIDED;
		snprintf(r->message, sizeof r->message,
			 "recheck: cannot tell a moved grid (%.2f mm) from a changed X (%.2f mm) over %.0f deg of hand "
			 "rotation: tilt the scope over the grid more and recheck",
			 A, B, r->hand_rot_deg);
	}
}

int check_recheck_start(struct check *c)
{
	if (!c || !c->have_calib || c->rechecking)
		return EC_ESTATE;
	c->rechecking = 1;
	c->recheck_t0_ns = INT64_MIN;
	c->rc_n = 0;
	return EC_OK;
}

/* a recheck's pair; 1 when the recheck ended with it */
static int recheck_pair(struct check *c, int64_t t_ns, struct ec_pose H, struct ec_pose E, int *turned_false)
{
	if (c->recheck_t0_ns == INT64_MIN)
		c->recheck_t0_ns = t_ns;
	if (c->rc_n < CHECK_RECHECK_MAX) {
		c->rc_H[c->rc_n] = H;
		c->rc_E[c->rc_n] = E;
		c->rc_n++;
	}
	double dur = (double)(t_ns - c->recheck_t0_ns) * 1e-9;
	if (dur < c->cfg.recheck_s && c->rc_n < CHECK_RECHECK_MAX)
		return 0;
	if (dur < c->cfg.recheck_max_s && c->rc_n < CHECK_RECHECK_MAX) {
		/* long enough; wait for the hand to turn enough, and for enough pairs */
		double span = 0;
		for (uint32_t i = 1; i < c->rc_n && span < c->cfg.recheck_min_rot_deg; i++) {
			double a = ec_pose_rot_diff_deg(c->rc_H[0], c->rc_H[i]);
			if (a > span)
				span = a;
		}
		if (span < c->cfg.recheck_min_rot_deg || c->rc_n < CHECK_RECHECK_MIN_PAIRS)
			return 0;
	}
	check_recheck_judge(c, dur, &c->report);
	c->rechecking = 0;
	switch (c->report.verdict) {
	case CHECK_V_GRID_MOVED:
	case CHECK_V_GRID_SAME:
		c->G = c->report.G_new;
		c->holds = 1;
		c->above_since_ns = INT64_MIN;
		c->worst_overlay_mm = c->worst_rot_deg = 0;
		c->message[0] = 0;
		break;
	case CHECK_V_X_BROKEN:
		if (c->holds)
			*turned_false = 1;
		c->holds = 0;
		snprintf(c->message, sizeof c->message, "calibration no longer holds (%s): recalibrate",
			 c->report.message + strlen("recheck: "));
		break;
	default:
		break;
	}
	return 1;
}

int check_pair(struct check *c, int64_t t_ns, struct ec_pose H, struct ec_pose E, const float (*corner_px)[2],
	       struct check_sample *out)
{
	if (!c || !out)
		return EC_EARG;
	if (!c->have_calib)
		return EC_ESTATE;
	if (!ec_pose_is_finite(H) || !ec_pose_is_finite(E))
		return EC_ENUMERIC;
	struct ec_pose Gi = ec_pose_compose(H, ec_pose_compose(c->X, E));
	out->overlay_err_mm = check_overlay_mm(c, c->G, Gi);
	out->rot_err_deg = ec_pose_rot_diff_deg(c->G, Gi);
	out->reproj_err_px = reproj_px(c, H, corner_px);
	out->turned_false = 0;
	out->recheck_done = 0;
	if (c->rechecking) {
		out->recheck_done = recheck_pair(c, t_ns, H, E, &out->turned_false);
	} else {
		int above = out->overlay_err_mm > c->cfg.max_overlay_mm || out->rot_err_deg > c->cfg.max_rot_deg;
		if (!above) {
			c->above_since_ns = INT64_MIN;
			c->worst_overlay_mm = c->worst_rot_deg = 0;
		} else {
			if (c->above_since_ns == INT64_MIN)
				c->above_since_ns = t_ns;
			if (out->overlay_err_mm > c->worst_overlay_mm)
				c->worst_overlay_mm = out->overlay_err_mm;
			if (out->rot_err_deg > c->worst_rot_deg)
				c->worst_rot_deg = out->rot_err_deg;
			if (c->holds && (double)(t_ns - c->above_since_ns) * 1e-9 >= c->cfg.window_s) {
				c->holds = 0;
				out->turned_false = 1;
				if (out->overlay_err_mm > c->cfg.max_overlay_mm)
					snprintf(c->message, sizeof c->message,
						 "calibration no longer holds (overlay %.1f mm): recalibrate, or `endocal "
						 "request recheck` if the grid was moved",
						 out->overlay_err_mm);
				else
					snprintf(c->message, sizeof c->message,
						 "calibration no longer holds (overlay %.1f mm, rotation %.1f deg): "
						 "recalibrate, or `endocal request recheck` if the grid was moved",
						 out->overlay_err_mm, out->rot_err_deg);
			}
		}
	}
	out->holds = c->holds;
	if (c->rechecking)
		out->state = CHECK_RECHECKING;
	else if (!c->holds)
		out->state = CHECK_BROKEN;
	else if (c->above_since_ns != INT64_MIN)
		out->state = CHECK_ABOVE;
	else
		out->state = CHECK_HOLDS;
	return EC_OK;
}
