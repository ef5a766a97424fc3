/*
 * report_svg.c — the calibration report page (report.h), SVG 1.1 written with
 * snprintf into the caller's buffer: a header of text lines, the motion axes on the
 * hemisphere (left), the per-frame residuals (right, two strips over the frame index).
 * Every number comes from the calib_report and the session; nothing is drawn that the
 * run did not compute (a missing figure reads "n/a"). The page is 1000 x 780 px.
 */
#include "endocal/report.h"

#include <math.h>
#include <stdlib.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "endocal/calstore.h"
#include "endocal/ec.h"
#include "endocal/rigid.h"
#include <time.h>

#define DEG (180.0 / M_PI)
#define W_PX 1000
#define H_PX 780

struct out {
	char *buf;
	size_t cap, n;
	int full;
};

static void put(struct out *o, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void put(struct out *o, const char *fmt, ...)
{
	if (o->full)
		return;
	va_list ap;
	va_start(ap, fmt);
	int k = vsnprintf(o->buf + o->n, o->cap - o->n, fmt, ap);
	va_end(ap);
	if (k < 0 || (size_t)k >= o->cap - o->n) {
		o->full = 1;
		return;
	}
	o->n += (size_t)k;
}

/* text with &, <, >, " escaped */
static void put_text(struct out *o, const char *s)
{
	for (; s && *s; s++) {
		switch (*s) {
		case '&': put(o, "&amp;"); break;
		case '<': put(o, "&lt;"); break;
		case '>': put(o, "&gt;"); break;
		case '"': put(o, "&quot;"); break;
		default: put(o, "%c", *s);
		}
	}
}

static void line_text(struct out *o, double x, double y, const char *cls, const char *fmt, ...)
	__attribute__((format(printf, 5, 6)));
static void line_text(struct out *o, double x, double y, const char *cls, const char *fmt, ...)
{
	char t[512];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(t, sizeof t, fmt, ap);
	va_end(ap);
	put(o, "<text x=\"%.1f\" y=\"%.1f\" class=\"%s\">", x, y, cls);
	put_text(o, t);
	put(o, "</text>\n");
}

/* "%.*f" or n/a */
static const char *num(char *b, size_t cap, double v, int prec)
{
	if (isfinite(v))
		snprintf(b, cap, "%.*f", prec, v);
	else
		snprintf(b, cap, "n/a");
	return b;
}

/* ---- per-frame residuals ---- */

struct frame_res {
	double rot_deg, trans_mm;   /* of G^-1 G_i */
	int trimmed;
};

/* The common grid pose the residuals are taken against. */
static struct ec_pose grid_pose(const struct calib_report *r)
{
	if (r->method == CALIB_CGA && r->he.have_G)
		return r->he.G;
	return r->spread.G_mean;
}

/* d_i of the frame refinement with the lever term left out (report.h) */
static double normalized_residual(const struct handeye_result *h, struct ec_pose E_hat, struct ec_pose E)
{
	struct ec_vec3 er = ec_quat_to_rotvec(ec_quat_mul(E.q, ec_quat_conj(E_hat.q)));
	struct ec_vec3 et = ec_v3_sub(E.t, E_hat.t);
	double e[6] = {er.x, er.y, er.z, et.x, et.y, et.z}, d2 = 0;
	for (int k = 0; k < 3; k++) {
		double vr = h->eye_rot_sigma_rad[k] * h->eye_rot_sigma_rad[k] + h->hand_rot_sigma_rad * h->hand_rot_sigma_rad;
		double vt = h->eye_trans_sigma_mm[k] * h->eye_trans_sigma_mm[k];
		if (!(vr > 0) || !(vt > 0))
			return NAN;
		d2 += e[k] * e[k] / vr + e[3 + k] * e[3 + k] / vt;
	}
	return sqrt(d2);
}

/* d_i of frame i, NAN when the method has no frame noise model */
static double frame_d(const struct ec_session *s, const struct calib_report *r, uint32_t i)
{
	if (r->method != CALIB_CGA || !r->he.have_G)
		return NAN;
	const struct ec_pair *p = &s->pair[i];
	/* E^ = X^-1 H^-1 G: the grid as the camera should see it */
	struct ec_pose E_hat =
		ec_pose_compose(ec_pose_inverse(r->X), ec_pose_compose(ec_pose_inverse(p->H), grid_pose(r)));
	return normalized_residual(&r->he, E_hat, p->E);
}

/* frames the solver left out as outliers: those the gate dropped and those the
 * refinement trimmed (it counts them, it does not name them) */
static uint32_t solver_trimmed(const struct calib_report *r)
{
	if (r->method != CALIB_CGA || !r->he.have_G)
		return 0;
	uint32_t t = r->gated ? r->gate.frames_dropped : 0;
	if (r->he.refine_nframes > r->he.inlier_frames)
		t += r->he.refine_nframes - r->he.inlier_frames;
	return t;
}

static int cmp_desc(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x < y) - (x > y);
}

/* The d_i above which a frame is marked: the solver's count of outliers, taken as the
 * frames with the largest d_i; +inf when there are none. */
static double trim_threshold(const struct ec_session *s, const struct calib_report *r)
{
	uint32_t t = solver_trimmed(r);
	if (t == 0 || s->n == 0)
		return INFINITY;
	double d[EC_MAX_FRAMES];
	uint32_t n = 0;
	for (uint32_t i = 0; i < s->n; i++) {
		double v = frame_d(s, r, i);
		if (isfinite(v))
			d[n++] = v;
	}
	if (n == 0)
		return INFINITY;
	qsort(d, n, sizeof d[0], cmp_desc);
	return d[(t < n ? t : n) - 1];
}

static void frame_residual(const struct ec_session *s, const struct calib_report *r, double d_thr, uint32_t i,
			   struct frame_res *out)
{
	struct ec_pose G = grid_pose(r);
	const struct ec_pair *p = &s->pair[i];
	struct ec_pose Gi = ec_pose_compose(p->H, ec_pose_compose(r->X, p->E));   /* H X E */
	out->rot_deg = ec_pose_rot_diff_deg(G, Gi);
	out->trans_mm = ec_pose_trans_diff_mm(G, Gi);
	double d = frame_d(s, r, i);
	out->trimmed = isfinite(d) && d >= d_thr;
}

/* ---- panels ---- */

static void hemisphere(struct out *o, const struct calib_report *r, const struct calib_work *w)
{
	const double cx = 230, cy = 470, R = 190;
	put(o, "<g id=\"axes\">\n");
	line_text(o, cx - R, cy - R - 22, "h2", "rotation axes of the motions (upper hemisphere, seen from +z)");
	put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"%.1f\" class=\"frame\"/>\n", cx, cy, R);
	for (int ring = 30; ring <= 60; ring += 30)
		put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"%.1f\" class=\"grid\"/>\n", cx, cy, R * sin(ring / DEG));
	put(o, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" class=\"grid\"/>\n", cx - R, cy, cx + R, cy);
	put(o, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" class=\"grid\"/>\n", cx, cy - R, cx, cy + R);
	line_text(o, cx + R + 4, cy + 4, "small", "x");
	line_text(o, cx - 3, cy - R - 4, "small", "y");
	line_text(o, cx + R * sin(30 / DEG) + 2, cy - 2, "small", "30");
	line_text(o, cx + R * sin(60 / DEG) + 2, cy - 2, "small", "60");
	/* what calib_run keeps of the candidates (calib.h): with VQ its training sample
	 * (w->sample, r->vq_trained of them) and the selected motions in w->chosen; with the
	 * other selections every candidate, all of them used, in w->chosen */
	int vq = r->select == CALIB_SELECT_VQ;
	const struct ec_motion *cand = vq ? w->sample : w->chosen;
	uint32_t n = vq ? r->vq_trained : r->motions_candidate;
	if (!vq && n > EC_MOTION_BUF)
		n = EC_MOTION_BUF;
	/* thousands of candidates: every step-th is drawn, enough to show where the axes
	 * lie, and the page stays small */
	uint32_t step = n > REPORT_MAX_DOTS ? (n + REPORT_MAX_DOTS - 1) / REPORT_MAX_DOTS : 1;
	for (uint32_t k = 0; k < n; k += step)
		put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"1.6\" class=\"cand\"/>\n", cx + R * cand[k].axis[0],
		    cy - R * cand[k].axis[1]);
	uint32_t n_sel = r->motions_used < EC_MOTION_BUF ? r->motions_used : EC_MOTION_BUF;
	if (!vq && n_sel > n)
		n_sel = n;
	for (uint32_t k = 0; k < n_sel; k++)
		put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3.2\" class=\"sel\"/>\n", cx + R * w->chosen[k].axis[0],
		    cy - R * w->chosen[k].axis[1]);
	put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"1.6\" class=\"cand\"/>\n", cx - R, cy + R + 24);
	char shown[48] = "";
	if (step > 1)
		snprintf(shown, sizeof shown, "; every %u-th drawn", step);
	if (vq)
		line_text(o, cx - R + 8, cy + R + 28, "small", "%u of the %u candidate motions (VQ training sample%s)", n,
			  r->motions_candidate, shown);
	else
		line_text(o, cx - R + 8, cy + R + 28, "small", "%u candidate motions (after pre-selection%s%s)", n,
			  r->gated ? " and gate" : "", shown);
	put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3.2\" class=\"sel\"/>\n", cx - R, cy + R + 42);
	line_text(o, cx - R + 8, cy + R + 46, "small", "%u selected (%s)%s", n_sel, calib_select_name(r->select),
		  r->method == CALIB_TSAI ? "; TSAI may use fewer" : "");
	put(o, "</g>\n");
}

/* one strip: value per frame, trimmed frames as red crosses */
static void strip(struct out *o, const struct ec_session *s, const struct calib_report *r, double d_thr, double x0,
		  double y0,
		  double w, double h, int trans, const char *title, const char *unit)
{
	double vmax = 0;
	struct frame_res fr;
	for (uint32_t i = 0; i < s->n; i++) {
		frame_residual(s, r, d_thr, i, &fr);
		double v = trans ? fr.trans_mm : fr.rot_deg;
		if (isfinite(v) && v > vmax && !fr.trimmed)   /* the kept frames set the scale */
			vmax = v;
	}
	if (!(vmax > 0))
		vmax = 1;
	vmax *= 1.05;
	put(o, "<g id=\"%s\">\n", trans ? "res_trans" : "res_rot");
	line_text(o, x0, y0 - 8, "h2", "%s", title);
	put(o, "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" class=\"frame\"/>\n", x0, y0, w, h);
	for (int g = 1; g < 4; g++)
		put(o, "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" class=\"grid\"/>\n", x0, y0 + h * g / 4,
		    x0 + w, y0 + h * g / 4);
	char b[32];
	line_text(o, x0 - 4, y0 + 4, "small end", "%s", num(b, sizeof b, vmax, vmax < 1 ? 3 : 2));
	line_text(o, x0 - 4, y0 + h + 4, "small end", "0");
	line_text(o, x0 - 4, y0 + h / 2 + 4, "small end", "%s", unit);
	line_text(o, x0 + w, y0 + h + 14, "small end", "frame %u", s->n ? s->n - 1 : 0);
	line_text(o, x0, y0 + h + 14, "small", "frame 0");
	double dx = s->n > 1 ? w / (s->n - 1) : 0;
	for (uint32_t i = 0; i < s->n; i++) {
		frame_residual(s, r, d_thr, i, &fr);
		double v = trans ? fr.trans_mm : fr.rot_deg;
		if (!isfinite(v))
			continue;
		double x = x0 + dx * i, y = y0 + h - h * fmin(v, vmax) / vmax;   /* off scale: on the top edge */
		if (fr.trimmed)
			put(o, "<path d=\"M%.1f %.1fl5 5m0 -5l-5 5\" class=\"trim\"/>\n", x - 2.5, y - 2.5);
		else
			put(o, "<circle cx=\"%.1f\" cy=\"%.1f\" r=\"1.5\" class=\"res\"/>\n", x, y);
	}
	put(o, "</g>\n");
}

int report_svg_format(const struct ec_session *s, const struct calib_report *r, const struct calib_work *w,
		      const struct report_info *info, char *buf, size_t cap, size_t *len)
{
	if (!s || !r || !w || !info || !buf || !len || cap == 0)
		return EC_EARG;
	struct out o = {buf, cap, 0, 0};
	char b1[32], b2[32], b3[32], b4[32];
	put(&o, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
		"<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%d\" height=\"%d\" viewBox=\"0 0 %d %d\">\n"
		"<style>text{font-family:DejaVu Sans,Helvetica,sans-serif;font-size:13px;fill:#222}"
		".h1{font-size:20px;font-weight:bold}.h2{font-size:14px;font-weight:bold}.small{font-size:11px}"
		".end{text-anchor:end}.verdict{font-size:15px;font-weight:bold;fill:#8a4b00}"
		".frame{fill:none;stroke:#444;stroke-width:1}.grid{fill:none;stroke:#bbb;stroke-width:0.6}"
		".cand{fill:#9a9a9a}.sel{fill:none;stroke:#1f5fbf;stroke-width:1.4}.res{fill:#2b7a2b}"
		".trim{fill:none;stroke:#d22;stroke-width:1.6}</style>\n"
		"<rect width=\"100%%\" height=\"100%%\" fill=\"#fff\"/>\n",
	    W_PX, H_PX, W_PX, H_PX);
	/* header */
	line_text(&o, 20, 32, "h1", "endocal hand-eye calibration report");
	line_text(&o, 20, 54, "", "%s   |   %s   |   method %s, selection %s", info->software ? info->software : "endocal",
		  info->time_utc ? info->time_utc : "time unknown", calib_method_name(r->method),
		  calib_select_name(r->select));
	line_text(&o, 20, 72, "", "source: %s   |   %u frames, %u motion pairs, %u kept by the pre-selection, %u "
				  "candidates, %u used",
		  info->source ? info->source : "?", r->frames, r->build.pairs, r->build.kept, r->motions_candidate,
		  r->motions_used);
	if (info->verdict)
		line_text(&o, 20, 94, "verdict", "verdict: %s", info->verdict);
	else
		line_text(&o, 20, 94, "verdict", "verdict: not evaluated");
	/* X */
	const struct handeye_result *h = &r->he;
	int cga = r->method == CALIB_CGA;
	line_text(&o, 20, 124, "h2", "X = T_marker_from_camera");
	line_text(&o, 20, 142, "", "q (w x y z) = %.8f %.8f %.8f %.8f    t = %.4f %.4f %.4f mm", r->X.q.w, r->X.q.x,
		  r->X.q.y, r->X.q.z, r->X.t.x, r->X.t.y, r->X.t.z);
	line_text(&o, 20, 160, "", "predicted error of X: %s deg, %s mm    residual RMS: %s deg, %s mm",
		  num(b1, sizeof b1, cga && h->refined && h->have_G ? h->rot_std_rad * DEG : NAN, 4),
		  num(b2, sizeof b2, cga && h->refined && h->have_G ? h->trans_std_mm : NAN, 4),
		  num(b3, sizeof b3, cga ? h->rot_rms_rad * DEG : NAN, 4), num(b4, sizeof b4, cga ? h->trans_rms_mm : NAN, 4));
	/* G spread */
	line_text(&o, 20, 178, "", "G spread (G_i = H_i X E_i, %u frames): RMS %s mm, %s deg; max %s mm, %s deg",
		  r->spread.n, num(b1, sizeof b1, r->have_quality ? r->spread.trans_rms_mm : NAN, 3),
		  num(b2, sizeof b2, r->have_quality ? r->spread.rot_rms_deg : NAN, 4),
		  num(b3, sizeof b3, r->have_quality ? r->spread.trans_max_mm : NAN, 3),
		  num(b4, sizeof b4, r->have_quality ? r->spread.rot_max_deg : NAN, 4));
	double d_thr = trim_threshold(s, r);
	uint32_t trimmed = 0;
	struct frame_res fr;
	for (uint32_t i = 0; i < s->n; i++) {
		frame_residual(s, r, d_thr, i, &fr);
		trimmed += (uint32_t)fr.trimmed;
	}
	if (cga && h->have_G)
		line_text(&o, 20, 196, "", "trimmed frames (red): %u, the largest normalized residuals d_i; the gate "
					   "dropped %u frames, the refinement kept %u of its %u",
			  trimmed, r->gated ? r->gate.frames_dropped : 0, h->inlier_frames, h->refine_nframes);
	else
		line_text(&o, 20, 196, "", "trimmed frames: none marked (no frame refinement in this method)");
	hemisphere(&o, r, w);
	strip(&o, s, r, d_thr, 500, 290, 470, 170, 0, "per-frame residual: rotation of G^-1 G_i", "deg");
	strip(&o, s, r, d_thr, 500, 520, 470, 170, 1, "per-frame residual: translation of G^-1 G_i", "mm");
	put(&o, "<circle cx=\"505\" cy=\"745\" r=\"1.5\" class=\"res\"/>\n");
	line_text(&o, 512, 749, "small", "frame kept");
	put(&o, "<path d=\"M582.5 742.5l5 5m0 -5l-5 5\" class=\"trim\"/>\n");
	line_text(&o, 592, 749, "small", "outlier left out by the gate or the refinement (off scale: at the top)");
	put(&o, "</svg>\n");
	*len = o.n;
	return o.full ? EC_ECAPACITY : EC_OK;
}

char *report_time_utc(int64_t utime, char *buf, size_t cap)
{
	time_t t = (time_t)(utime / 1000000);
	struct tm tm;
	if (!gmtime_r(&t, &tm) || strftime(buf, cap, "%Y-%m-%dT%H:%M:%SZ", &tm) == 0)
		snprintf(buf, cap, "time unknown");
	return buf;
}

int report_svg_save(const char *dir, const struct ec_session *s, const struct calib_report *r,
		    const struct calib_work *w, const struct report_info *info, char *buf,
		    struct calstore_error *err)
{
	size_t len = 0;
	int rc = report_svg_format(s, r, w, info, buf, REPORT_MAX_BYTES, &len);
	if (rc != EC_OK) {
		if (err)
			snprintf(err->msg, sizeof err->msg, "%s/%s: cannot format the report: %s", dir ? dir : "",
				 REPORT_FILE, ec_strerror(rc));
		return rc;
	}
	return calstore_write_atomic(dir, REPORT_FILE, buf, len, err);
}
