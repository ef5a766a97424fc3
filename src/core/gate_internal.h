/*
 * gate_internal.h — what the stored gate (motion.c, ec_motion_gate) and the gate of the
 * on-the-fly motions (motion_scan.c) share: the option check and the tolerances from
 * the samples' robust scales (private to src/core).
 */
#ifndef ENDOCAL_GATE_INTERNAL_H
#define ENDOCAL_GATE_INTERNAL_H

#include <math.h>

#include "endocal/motion.h"
#include "robust_internal.h"

static inline int gate_options_ok(const struct ec_gate_options *o)
{
	return isfinite(o->angle_tol_rad) && isfinite(o->d_tol_mm) && isfinite(o->k_sigma) &&
	       o->k_sigma > 0 && isfinite(o->angle_floor_rad) && o->angle_floor_rad >= 0 &&
	       isfinite(o->d_floor_mm) && o->d_floor_mm >= 0 && isfinite(o->frame_reject_frac);
}

/* Centers, robust scales and tolerances of the screw residuals sa[0..ns-1] (angle, rad)
 * and sd[] (slide, mm) into r (sa, sd reordered); ns 0 leaves the scales 0, so the
 * floors apply. A fixed tolerance (> 0 in o) is about the residual itself: center 0. */
static inline void gate_tolerances(const struct ec_gate_options *o, double *sa, double *sd, uint32_t ns,
				   struct ec_gate_report *r)
{
	if (ns > 0) {
		robust_center_scale(sa, ns, &r->angle_median_rad, &r->angle_scale_rad);
		robust_center_scale(sd, ns, &r->d_median_mm, &r->d_scale_mm);
	}
	r->angle_tol_rad = o->angle_tol_rad > 0 ? o->angle_tol_rad : fmax(o->k_sigma * r->angle_scale_rad, o->angle_floor_rad);
	r->d_tol_mm = o->d_tol_mm > 0 ? o->d_tol_mm : fmax(o->k_sigma * r->d_scale_mm, o->d_floor_mm);
	if (o->angle_tol_rad > 0)
		r->angle_median_rad = 0;
	if (o->d_tol_mm > 0)
		r->d_median_mm = 0;
}

#endif
