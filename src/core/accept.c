/*
 * accept.c — the acceptance gate's verdict (accept.h).
 */
#include "endocal/accept.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"

#define DEG (180.0 / M_PI)

void accept_limits_default(struct accept_limits *l)
{
	l->rot_deg = ACCEPT_DEFAULT_ROT_DEG;
	l->trans_mm = ACCEPT_DEFAULT_TRANS_MM;
	l->g_spread_mm = ACCEPT_DEFAULT_G_SPREAD_MM;
}

static int positive(double v) { return isfinite(v) && v > 0; }

int accept_limits_check(const struct accept_limits *l)
{
	return l && positive(l->rot_deg) && positive(l->trans_mm) && positive(l->g_spread_mm) ? EC_OK : EC_EARG;
}

const char *accept_kind_name(enum accept_kind k)
{
	switch (k) {
	case ACCEPT_OK: return "accepted";
	case ACCEPT_BELOW: return "below limits";
	case ACCEPT_UNJUDGED: return "not judged";
	}
	return "not judged";
}

/* appends "; " (unless first) and text to buf (cap), cut to fit */
static void append(char *buf, size_t cap, const char *text)
{
	size_t n = strlen(buf);
	if (n + 1 < cap)
		snprintf(buf + n, cap - n, "%s%s", n ? "; " : "", text);
}

int accept_judge(const struct calib_report *r, const struct accept_limits *l, const struct guide_axes *axes,
		 struct accept_verdict *out)
{
	struct accept_limits def;
	if (!l) {
		accept_limits_default(&def);
		l = &def;
	}
	if (!r || !out || accept_limits_check(l) != EC_OK)
		return EC_EARG;
	struct accept_verdict v;
	memset(&v, 0, sizeof v);
	v.limits = *l;
	int have_pred = r->method == CALIB_CGA && r->he.refined && r->he.have_G && isfinite(r->he.rot_std_rad) &&
			isfinite(r->he.trans_std_mm);
	v.rot_deg = have_pred ? r->he.rot_std_rad * DEG : NAN;
	v.trans_mm = have_pred ? r->he.trans_std_mm : NAN;
	v.g_spread_mm = r->have_quality ? r->spread.trans_rms_mm : NAN;
	if (!have_pred) {
		v.kind = ACCEPT_UNJUDGED;
		snprintf(v.message, sizeof v.message,
			 "not judged: no predicted error (only the CGA method with its frame refinement predicts one)");
		*out = v;
		return EC_OK;
	}
	char t[96];
	if (!(v.rot_deg <= l->rot_deg)) {
		v.failed |= ACCEPT_FAIL_ROT;
		snprintf(t, sizeof t, "predicted %.3g deg > %.3g deg", v.rot_deg, l->rot_deg);
		append(v.reasons, sizeof v.reasons, t);
	}
	if (!(v.trans_mm <= l->trans_mm)) {
		v.failed |= ACCEPT_FAIL_TRANS;
		snprintf(t, sizeof t, "predicted %.3g mm > %.3g mm", v.trans_mm, l->trans_mm);
		append(v.reasons, sizeof v.reasons, t);
	}
	if (!(v.g_spread_mm <= l->g_spread_mm)) {
		v.failed |= ACCEPT_FAIL_G_SPREAD;
		if (r->have_quality)
			snprintf(t, sizeof t, "G spread %.3g mm > %.3g mm", v.g_spread_mm, l->g_spread_mm);
		else
			snprintf(t, sizeof t, "G spread not computed (limit %.2g mm)", l->g_spread_mm);
		append(v.reasons, sizeof v.reasons, t);
	}
	if (r->he.inlier_frames < ACCEPT_MIN_FRAMES) {
		v.failed |= ACCEPT_FAIL_FRAMES;
		snprintf(t, sizeof t, "%u inlier frames < %d (too few to trust the prediction)", r->he.inlier_frames,
			 ACCEPT_MIN_FRAMES);
		append(v.reasons, sizeof v.reasons, t);
	}
	if (v.failed) {
		v.kind = ACCEPT_BELOW;
		snprintf(v.message, sizeof v.message, "below the acceptance limits: %s; collect more motions%s%s", v.reasons,
			 axes ? ": " : "", axes ? guide_rotation_name(axes->weakest_camera) : "");
	} else {
		v.kind = ACCEPT_OK;
		snprintf(v.message, sizeof v.message,
			 "accepted: predicted %.2g deg, %.2g mm, G spread %.2g mm (limits %.2g deg, %.2g mm, %.2g mm)",
			 v.rot_deg, v.trans_mm, v.g_spread_mm, l->rot_deg, l->trans_mm, l->g_spread_mm);
	}
	*out = v;
	return EC_OK;
}

int accept_judge_session(const struct ec_session *s, double theta_t_rad, const struct calib_report *r,
			 const struct accept_limits *l, struct accept_verdict *out)
{
	if (!s)
		return EC_EARG;
	struct guide_axes g;
	int have = guide_axes(s, theta_t_rad, &g) == EC_OK;
	return accept_judge(r, l, have ? &g : NULL, out);
}
