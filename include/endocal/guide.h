/*
 * guide.h — what the motions of a session cover, and what the technician should do
 * next: the rotation-axis coverage, the weakest rotation direction and one sentence
 * of advice (ENDOCAL_PROGRESS, the acceptance gate's message; docs/calibration.md,
 * "Coverage and the weakest axis").
 *
 * Motions looked at: the relative motions (i, j) of the session, A = H_j^-1 H_i
 * (marker frame) and B = E_j E_i^-1 (camera frame, motion.h), all of them when there
 * are at most GUIDE_SAMPLE pairs, else GUIDE_SAMPLE pairs drawn by a fixed hash of
 * their index (deterministic, the same session gives the same figures), of which
 * those whose rotation angle of A is in [theta_t, 180 deg - theta_t] count (the
 * angle pre-selection of calib.h: the other motions carry no usable axis).
 *
 * Coverage (0..1): the rotation axes of B (camera frame: the pole is the optical axis,
 * i.e. the shaft of a straight scope), sign-folded onto the upper hemisphere z >= 0,
 * fall into GUIDE_CELLS = 19 cells of equal area (2 pi / 19 sr each; on a sphere the
 * area of a band is proportional to its height in z): a polar cap z >= 18/19 (within
 * 18.7 deg of the shaft: rolls), a ring 12/19 <= z < 18/19 of 6 sectors of azimuth
 * (60 deg each, from the camera's x axis) and an equatorial ring z < 12/19 of 12
 * sectors (30 deg: tilts). An axis very near the equator may fall on either side
 * (a and -a are the same axis): noise can light both of two opposite cells. A cell counts as
 * covered when it holds at least GUIDE_CELL_MIN_FRACTION of the counted motions and at
 * least GUIDE_CELL_MIN_MOTIONS of them; coverage = covered cells / GUIDE_CELLS.
 * Weakest axis: the unit eigenvector of the smallest eigenvalue of the axis scatter
 * S = mean(a a^T) (a the unit axes): the rotation direction least present in the
 * motions. It is computed for A (marker frame, weakest_marker, what ENDOCAL_PROGRESS
 * carries) and for B (camera frame, weakest_camera, what the advice names); with
 * exact data they are the same direction seen through X (a_A = R_X a_B). With every
 * motion about one axis (a roll-only session) the two smallest eigenvalues are ~0
 * and the weakest axis is one of the directions across it.
 *
 * Pure, allocation-free, reentrant; no I/O.
 */
#ifndef ENDOCAL_GUIDE_H
#define ENDOCAL_GUIDE_H

#include <stdint.h>

#include "endocal/motion.h"
#include "endocal/rigid.h"

#define GUIDE_SAMPLE 4096
#define GUIDE_CELLS 19           /* 12 equatorial + 6 middle + 1 cap */
#define GUIDE_CELL_EQUATOR 0     /* cells 0..11: equatorial ring, sector k at 30 k deg */
#define GUIDE_CELL_MIDDLE 12     /* cells 12..17: middle ring, sector k at 60 k deg */
#define GUIDE_CELL_CAP 18        /* the polar cap */
#define GUIDE_CELL_MIN_FRACTION 0.01
#define GUIDE_CELL_MIN_MOTIONS 2
#define GUIDE_ADVICE_LEN 96

struct guide_axes {
	uint32_t sampled;               /* motion pairs looked at */
	uint32_t counted;               /* of those, within the angle pre-selection */
	uint32_t cell[GUIDE_CELLS];     /* counted motions per cell (GUIDE_CELL_*) */
	uint8_t cell_covered[GUIDE_CELLS]; /* 1: the cell counts as covered */
	uint32_t covered;               /* cells counted as covered */
	double coverage;                /* covered / GUIDE_CELLS */
	struct ec_vec3 weakest_marker;  /* unit, marker frame (see above) */
	struct ec_vec3 weakest_camera;  /* unit, camera frame */
	double scatter_eig_camera[3];   /* eigenvalues of S (camera frame), ascending, sum 1 */
};

/* The figures above for session s with the angle pre-selection theta_t_rad ([0, pi/2)).
 * Returns EC_OK; EC_EARG (NULL, theta_t out of range, s->n > EC_MAX_FRAMES);
 * EC_ENUMERIC (fewer than 2 pairs, a non-finite pose, or no motion within the
 * pre-selection: nothing to say about axes). *out untouched on failure. */
int guide_axes(const struct ec_session *s, double theta_t_rad, struct guide_axes *out);

/* What keeps a collection from being useful right now, found by the daemon's loop. */
struct guide_state {
	int grid_not_seen;   /* no grid detected in the last second (camera up or not) */
	int too_fast;        /* pairs were dropped as too fast since the last update */
	int ready;           /* the predicted error is under the acceptance limits */
	int have_axes;       /* axes below is meaningful */
	struct ec_vec3 weakest_camera;
};

/* The rotation named for a camera-frame direction: "tilt the scope up and down (about
 * its x axis)", "tilt the scope left and right (about its y axis)" or "roll the scope
 * about its shaft", by the largest component of d. Never NULL. */
const char *guide_rotation_name(struct ec_vec3 d_camera);

/* One short sentence a technician can act on, into out (cap >= 1, NUL-terminated,
 * cut to cap): first "grid not seen: point the scope at the grid", then "hold still:
 * motion too fast", then "ready: stop collecting and calibrate", then the rotation
 * that is missing (guide_rotation_name of the weakest camera axis), and "keep moving
 * the scope over the grid" when there are no axes yet. */
void guide_advice(const struct guide_state *st, char *out, unsigned cap);

#endif
