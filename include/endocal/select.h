/*
 * select.h — the three data selections of the VQ paper (Schmidt, Vogt, Niemann) over an
 * array of relative motions (struct ec_motion, motion.h): which motions go to the
 * hand-eye solver.
 *
 *   select_vq          LBG vector quantization of the rotation axes (vq.h): one motion
 *                      per non-empty cell, the one whose axis is nearest to the cell's
 *                      codevector. The paper's method. Cost: see vq.h (tens of ms for
 *                      30,000 motions and 500 codevectors).
 *   select_temporal    consecutive frames only, the motions (i, i + 1): what a naive
 *                      calibration uses, and what the paper shows to be poor. Pass the
 *                      motions BEFORE the angle pre-selection to reproduce that baseline:
 *                      at 30 Hz consecutive frames rotate by far less than 15 degrees,
 *                      so the pre-selected array holds few of them, or none. O(M).
 *   select_exhaustive  the earlier method the paper compares with: every PAIR of
 *                      motions is rated by |a . b| of their unit axes (0 = orthogonal =
 *                      best: two motions with orthogonal axes determine the rotation
 *                      of X best), the best `fraction` of all M (M - 1) / 2 pairs is kept,
 *                      and the motions that appear in a kept pair are returned.
 *                      Cost O(M^2): three passes over all pairs (a histogram of the
 *                      ratings, a finer one inside the bucket holding the threshold, then
 *                      the marking), about 3 * M^2 / 2 dot products, with no storage per
 *                      pair. 30,000 motions take seconds; 500,000 (1000 frames) take
 *                      hours, which is the point the paper makes.
 *                      Each kept pair brings at most two motions, and every motion is
 *                      in about fraction * M pairs of the best: to hand the solver about
 *                      N motions, keep about N / 2 pairs, fraction ~ N / (M (M - 1)).
 *                      With a fraction of 1 % of 30,000 motions every motion is kept.
 *
 * All three write indices into the motion array m[], ascending, to out[] (capacity cap),
 * and their count to *n_out. Nothing is allocated, nothing printed; the workspace is the
 * caller's (keep it in static storage: about 5.6 MiB, shared by the three through a union)
 * and must not be used by two calls at once. Out-parameters are untouched on failure.
 */
#ifndef ENDOCAL_SELECT_H
#define ENDOCAL_SELECT_H

#include <stdatomic.h>
#include <stdint.h>

#include "endocal/motion.h"
#include "endocal/vq.h"

#define SELECT_DEFAULT_FRACTION 1e-4   /* exhaustive: share of all pairs kept */
#define SELECT_HIST 65536              /* buckets of each rating histogram (private) */
/* most motions select_vq and select_exhaustive take (the calibration hands select_vq its
 * training sample and select_exhaustive its candidates; more than 65,536 motions would
 * take the exhaustive rating hours) */
#define SELECT_MAX_MOTIONS 65536

struct select_exhaustive_report {
	uint64_t pairs;       /* M (M - 1) / 2 rated pairs */
	uint64_t kept;        /* pairs kept: ceil(fraction * pairs), at least 1 */
	float threshold;      /* largest |a . b| among the kept pairs */
};

struct select_ws {
	union {
		VQ_WORKSPACE_WITH(SELECT_MAX_MOTIONS) vq;   /* u.vq.ws, bound by select_vq */
		struct {   /* private to select_exhaustive */
			float x[SELECT_MAX_MOTIONS], y[SELECT_MAX_MOTIONS], z[SELECT_MAX_MOTIONS];
			uint8_t mark[SELECT_MAX_MOTIONS];
			uint32_t hist[SELECT_HIST];
		} ex;
	} u;
	struct vq_result vq_result;   /* the result of the last select_vq */
};

/*
 * VQ selection: vq_train over the axes of m[0..n-1] (read in place), then the selected
 * motions, ascending. opts as for vq_train (NULL: defaults). ws->vq_result keeps the
 * codebook, cells and statistics of the run, and ws->u.vq.ws.cell[k] the cell of motion k.
 * Returns EC_OK, or
 *   EC_EARG       ws, m, out or n_out NULL, or an option invalid (see vq_train)
 *   EC_ECAPACITY  n > SELECT_MAX_MOTIONS, codebook_size > VQ_MAX_CODEBOOK, or more motions
 *                 selected than cap (cap >= min(n, codebook_size) always suffices)
 *   EC_ENUMERIC   n == 0, or an axis not finite or not unit (ws->u.vq.ws.bad_index)
 *   EC_ESTATE     cancelled through opts->cancel (see vq_train)
 */
int select_vq(struct select_ws *ws, const struct ec_motion *m, uint32_t n,
	      const struct vq_opts *opts, uint32_t *out, uint32_t cap, uint32_t *n_out);

/*
 * Temporal order: the indices k with m[k].j == m[k].i + 1, in array order (ascending).
 * Returns EC_OK (possibly with *n_out = 0: no consecutive motion in the array), or
 *   EC_EARG       m (with n > 0), out or n_out NULL
 *   EC_ECAPACITY  n > EC_MAX_MOTIONS, or more such motions than cap
 */
int select_temporal(const struct ec_motion *m, uint32_t n, uint32_t *out, uint32_t cap,
		    uint32_t *n_out);

/*
 * Exhaustive pair rating: keeps the kept = ceil(fraction * M (M - 1) / 2) pairs (k, l),
 * k < l, of smallest |m[k].axis . m[l].axis| (ratings compared as floats; among equal
 * ratings the pairs first in the order (k, l) lexicographic), and returns every motion
 * that appears in a kept pair, ascending. fraction in (0, 1]; rep may be NULL.
 * cancel: NULL, or a flag another thread sets to non-zero to stop the call; it is
 * read at the start and once per motion k in each pass (a row of at most M ratings:
 * well under a millisecond for 500,000 motions).
 * Returns EC_OK, or
 *   EC_EARG       ws, m, out or n_out NULL, fraction not in (0, 1]
 *   EC_ECAPACITY  n > SELECT_MAX_MOTIONS, or more motions to return than cap (cap >= n
 *                 always suffices)
 *   EC_ENUMERIC   n < 2 (no pair), or an axis not finite
 *   EC_ESTATE     cancelled (*cancel != 0; the arguments are checked first)
 */
int select_exhaustive(struct select_ws *ws, const struct ec_motion *m, uint32_t n,
		      double fraction, uint32_t *out, uint32_t cap, uint32_t *n_out,
		      struct select_exhaustive_report *rep, const atomic_int *cancel);

#endif
