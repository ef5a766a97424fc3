/*
 * vq_internal.h — what the two halves of the LBG quantizer share (private to
 * src/core/vq*.c): the rounding constants of the bounds, the slot helpers and the
 * functions of vq_assign.c that the training loop of vq.c calls.
 */
#ifndef ENDOCAL_VQ_INTERNAL_H
#define ENDOCAL_VQ_INTERNAL_H

#include <math.h>
#include <stdint.h>

#include "endocal/vq.h"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#define FAR 4.0          /* more than any distance between unit vectors (2) */
#define E2 1e-14         /* widening of a squared distance computed in double */
#define E2F 4e-6f        /* widening of a squared distance computed in float */
#define UPF (1.0f + 0x1.0p-20f)   /* float roundings: 2^-24 per operation, several */
#define DNF (1.0f - 0x1.0p-20f)
#define DOT_MIN 0.25f    /* float test: axes this far from their codevector go to double */
#define SKIP_LIM 1.414   /* largest u for which the sign of an axis is provably right */
#define TINY_SUM 1e-12   /* a cell sum shorter than this keeps its codevector */
#define NB_RHO 3.0       /* neighbourhood radius / nearest-neighbour distance */
#define NB_NONE UINT32_MAX
#define NB_MAX VQ_NB_MAX
#define NB_REFRESH 0.25 /* rebuild the neighbourhoods after this drift / mean half separation */
#define SPLIT_FRAC 0.5   /* split offset = this times the cell's rms radius */
#define SPLIT_MIN 1e-4
#define PCA_FRAC 0.8     /* principal split offset = this times the rms spread along it */
#define PCA_ITER 12      /* power iterations for the principal direction */
#define SPLIT_MAX 0.5
#define EMPTY UINT32_MAX

typedef float v4f __attribute__((vector_size(16)));
typedef int32_t v4i __attribute__((vector_size(16)));

static inline double sdot(const struct vq_workspace *ws, uint32_t s, const double c[3])
{
	return (double)ws->px[s] * c[0] + (double)ws->py[s] * c[1] + (double)ws->pz[s] * c[2];
}

static inline double snorm2(const struct vq_workspace *ws, uint32_t s)
{
	double x = ws->px[s], y = ws->py[s], z = ws->pz[s];
	return x * x + y * y + z * z;
}

/* Distances from a squared distance computed in double as |p|^2 + 1 - 2 |p.c|: lower
 * and upper bounds that absorb its rounding (|c| = 1 to 1e-16, terms of order 1). */
static inline double lo_dist(double d2)
{
	d2 -= E2;
	return d2 > 0 ? sqrt(d2) : 0;
}

static inline double hi_dist(double d2)
{
	return sqrt((d2 > 0 ? d2 : 0) + E2);
}

/* float storage of bounds, rounded outward (a float cast may round either way) */
static inline float up_f(double u)
{
	return (float)(u * (1 + 1e-6) + 1e-30);
}

static inline float dn_f(double l)
{
	return (float)((l > 0 ? l : 0) * (1 - 1e-6));
}

/* a lower bound of the distance as float, from a squared distance computed in double */
static inline float lo_f(double d2)
{
	double v = (d2 - E2) * (1 - 1e-6);
	if (!(v > 0))
		return 0.0f;
	float f = (float)v * (1.0f - 0x1.0p-22f);   /* <= v: one rounding up, undone */
#if defined(__SSE2__)
	f = _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(f)));   /* sqrtf without the errno check */
#else
	f = sqrtf(f);
#endif
	return f * (1.0f - 0x1.0p-22f);               /* the same for the root */
}

static inline void normalize3(double v[3])
{
	double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
	v[0] /= n;
	v[1] /= n;
	v[2] /= n;
}

static inline double dist3(const double a[3], const double b[3])
{
	double x = a[0] - b[0], y = a[1] - b[1], z = a[2] - b[2];
	return sqrt(x * x + y * y + z * z);
}

static inline void sum_slot(struct vq_workspace *ws, uint32_t j, uint32_t s, double w)
{
	ws->sum[j][0] += w * ws->px[s];
	ws->sum[j][1] += w * ws->py[s];
	ws->sum[j][2] += w * ws->pz[s];
}

static inline void negate_slot(struct vq_workspace *ws, uint32_t s)
{
	ws->px[s] = -ws->px[s];
	ws->py[s] = -ws->py[s];
	ws->pz[s] = -ws->pz[s];
}

/* Runs the statement for every occupied slot s: the cells' runs, then the overflow
 * (run r <= K starts at seg[r] and holds live[r] axes, or n_ovf for r = K). */
#define FOR_SLOTS(ws, s, ...)                                                           \
	for (uint32_t r_ = 0; r_ <= (ws)->k; r_++)                                      \
		for (uint32_t s = (ws)->seg[r_],                                        \
			      e_ = s + (r_ < (ws)->k ? (ws)->live[r_] : (ws)->n_ovf);   \
		     s < e_; s++)                                                       \
			__VA_ARGS__

/* vq_assign.c: regroups the occupied slots by scell[] into newk cells (the overflow
 * becomes empty) */
void vq_regroup(struct vq_workspace *ws, uint32_t newk);
/* vq_assign.c: sum[] and cnt[] from the slots */
void vq_recompute_sums(struct vq_workspace *ws);
/* vq_assign.c: one assignment step (every axis to its nearest codevector; brute: by
 * exhaustive search), statistics into st */
void vq_assign(struct vq_workspace *ws, int brute, struct vq_result *st);

#endif
