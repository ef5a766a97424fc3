/*
 * timeoffset.h — the time offset between the tracker's and the camera's clocks, found
 * from the poses themselves: coarsely from the angular speeds, then together with X and
 * G in the frame refinement of handeye.h. One estimator for the offline path (`endocal
 * calibrate --hand --eye`) and the daemon (`request latency`, calibration on command).
 *
 * Offset: offset = camera stamp - tracker stamp of the same physical instant (as
 * sync.h's latency_ns and the result's sync.latency_ms). The image stamped t_eye shows
 * the scene of tracker time t_eye - offset, so its pair's hand pose is the hand stream
 * interpolated there.
 *
 * Streams: struct sync_sample arrays with strictly increasing t_ns (ns, any common
 * origin); a sample with valid == 0 is a gap. The hand holds T_tracker_from_marker, the
 * eye T_camera_from_grid (E), both mm. The hand stream is the one interpolated
 * (timeoffset_interpolate): slerp of the rotation and a straight line for the
 * translation between the two samples around t, refused (EC_ENOTFOUND) when either is
 * invalid or they are more than max_gap_ns apart.
 *
 * Coarse estimate (timeoffset_coarse). The marker and the camera are one rigid body, so
 * their angular speeds |w| are equal at every instant whatever X is. The eye's angular
 * speed over a baseline of about baseline_ns (from an eye sample to the first one at
 * least baseline_ns later, at most baseline_ns + max(max_gap_ns, twice the eye's median
 * spacing) later: the
 * angle between the two poses over their time apart) is
 * compared with the hand's over the same interval shifted by a candidate offset tau;
 * the cost is the mean squared difference. tau runs over [-max_ns, max_ns] on a grid of
 * 4 step_ns, then of step_ns within 8 step_ns of the best (at most
 * TIMEOFFSET_MAX_INTERVALS intervals, evenly strided, are compared); the best of the fine grid is
 * refined to sub-step by a parabola through it and its two neighbours. Figures:
 *   contrast = median cost of the coarse grid / cost at the estimate (>= 1; how sharp
 *              the minimum is: 1 means the speeds do not say anything about tau);
 *   sd_ns    = sqrt(2 c0 / (n c'')) with c0 the cost at the minimum, c'' the parabola's
 *              curvature, n the intervals: the least-squares standard error of tau when
 *              the speed differences are independent (optimistic when they are not:
 *              the intervals overlap).
 * Too smooth: when the eye's angular speed hardly varies (its standard deviation over
 * the intervals is below TIMEOFFSET_MIN_SPEED_SD_RAD_S, or below 5% of its RMS), or
 * the contrast is below TIMEOFFSET_MIN_CONTRAST, shifting the hand changes nothing and
 * the offset cannot be told: EC_ENUMERIC with out->reason = TIMEOFFSET_TOO_SMOOTH.
 * Known weakness: with tracker noise, interpolation midway between two noisy tracker
 * frames halves their noise variance, so the cost dips with the phase of tau against
 * the tracker's frame grid (seen up to half a tracker period when the clocks are
 * locked). The joint refinement removes most of it (it compares poses, not speeds).
 *
 * Joint refinement (timeoffset_refine): from a first X (e.g. handeye_solve on the pairs
 * made at the coarse offset), the frame refinement of handeye.h with one more
 * parameter, the offset: frame i's hand pose is H(t_i - offset), interpolated from the
 * hand stream, with its derivative (the segment's angular velocity w, tracker frame,
 * and linear velocity v), so d H / d offset enters the Jacobian as the increment of G
 * (w, w x (t_G - t_H) + v) would. Same noise model (estimated from the residuals), same
 * robust rounds and trimming. The offset's standard error is the offset entry of the
 * inverse Gauss-Newton matrix (the Cramer-Rao bound when the noise model holds). The
 * offset may move at most range_ns from its start; a step for which a frame's hand pose
 * cannot be interpolated is refused as a cost increase would be.
 * The hand stream is smoothed first (timeoffset_interpolate_smooth: a local quadratic
 * over 7 samples at each of the two samples around t, the cubic Hermite curve through
 * their values and derivatives between them): interpolating the
 * raw samples, the segment's velocity carries sqrt(2) sigma / period of tracker noise
 * (~8 deg/s at 0.1 deg, 60 Hz), which is an error in the variables the offset is
 * fitted through: the estimates' errors were twice their predicted sd (24 synthetic
 * sessions at 8 ms: rms 0.78 ms against a predicted 0.31) and X paid 0.08 deg per ms
 * of it; smoothed, rms 0.52 ms against 0.39 predicted. The final pairs
 * (timeoffset_calibrate) still interpolate the raw stream, as with an offset given.
 * The interpolated value carries kappa = the sum of its weights squared times the
 * hand's noise variance (1/3 on a sample, 0.30 midway; unsmoothed it would be 1 and
 * 1/2). Left out, the cost dips wherever the camera stamps fall where kappa is
 * lowest, a bias of up to a few ms when the clocks are locked (seen unsmoothed: 3.5
 * ms on a 30/60 Hz session). So each frame's covariance is the fitted one plus
 * (kappa_i - mean kappa) times the hand noise, which is measured on the hand stream
 * itself (robust second differences of consecutive samples, rotation and translation,
 * per component).
 *
 * Pure: no I/O, no allocation (the caller owns struct timeoffset_work, 3.7 MiB at
 * EC_MAX_FRAMES 4096, 2.9 MiB of it the smoothed segments), no global state.
 */
#ifndef ENDOCAL_TIMEOFFSET_H
#define ENDOCAL_TIMEOFFSET_H

#include <stdint.h>

#include "endocal/handeye.h"
#include "endocal/motion.h"
#include "endocal/rigid.h"

/* A stamped pose of one stream (shared with sync.h). */
struct sync_sample {
	int64_t t_ns;
	int valid;
	struct ec_pose H;   /* the pose: hand T_tracker_from_marker, or eye T_camera_from_grid */
};

#define TIMEOFFSET_DEFAULT_MAX_NS 250000000LL   /* search +-250 ms */
#define TIMEOFFSET_DEFAULT_STEP_NS 1000000LL    /* fine grid 1 ms */
#define TIMEOFFSET_DEFAULT_BASE_NS 100000000LL  /* speeds over 100 ms */
#define TIMEOFFSET_MAX_CANDIDATES 4001          /* grid points, fine and coarse each */
#define TIMEOFFSET_MIN_INTERVALS 20
#define TIMEOFFSET_MAX_INTERVALS 4096          /* eye intervals compared (evenly strided) */
#define TIMEOFFSET_MIN_SPEED_SD_RAD_S 0.02      /* ~1 deg/s */
#define TIMEOFFSET_MIN_CONTRAST 1.5
#define TIMEOFFSET_DEFAULT_RANGE_NS 50000000LL  /* joint refinement: +-50 ms from the start */

/* Hand pose at t_ns from hand[0 .. n-1] (strictly increasing t_ns), and when vel is not
 * NULL its velocity on that segment: vel[0..2] the angular velocity in the tracker frame
 * (rad/s; q(t) = exp(w t / 2) q_a), vel[3..5] the translation's (mm/s); 0 on an exact
 * hit of a sample with no following segment. *seg (if not NULL) = index a of the sample
 * at or before t. Returns EC_OK; EC_EAGAIN (t after the last sample), EC_ENOTFOUND
 * (before the first, an invalid sample at a or b, or t_b - t_a > max_gap_ns), EC_EARG
 * (NULL hand with n > 0, NULL P). *P untouched unless EC_OK. */
int timeoffset_interpolate(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
			   struct ec_pose *P, double vel[6], uint32_t *seg);

/* The hand pose at t_ns as the joint refinement sees it: the hand stream smoothed, then
 * interpolated. Each of the two samples a, b around t is replaced by a local
 * least-squares polynomial through the samples a - m .. a + m (m up to
 * TIMEOFFSET_SMOOTH_HALF, fewer near an end, a gap or an invalid sample; degree 2, or 1
 * at m = 1, the sample itself at m = 0), evaluated with its derivative at its own stamp
 * (rotation in the tangent space at the sample), and the segment between them is the
 * cubic Hermite curve through those values and derivatives (the rotation as exp(r(t))
 * q_a, r in the tangent space at a): continuous with its derivative across samples,
 * so the cost has no kink where camera stamps cross tracker samples (with a chord
 * between smoothed samples, camera clocks locked to the tracker's made the estimate
 * snap to the offsets that put camera stamps on tracker samples). A sample without
 * neighbours (m = 0) gives the chord (slerp, straight line). vel[6] is the velocity at
 * t (the angular one in the tracker frame, rad/s; mm/s). *kappa = the variance of the
 * value in units of one sample's noise variance (the samples' noise independent: the
 * sum of the squared weights of the linear combination, 1/3 on a sample for m = 3,
 * against 1 unsmoothed), *dkappa_dt its derivative along t (per ns). Returns as
 * timeoffset_interpolate; all outputs are required. */
#define TIMEOFFSET_SMOOTH_HALF 3
int timeoffset_interpolate_smooth(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
				  struct ec_pose *P, double vel[6], double *kappa, double *dkappa_dt);

/* The same in two steps, so that a caller evaluating many t on few segments (the joint
 * refinement's trial steps) smooths each segment once: timeoffset_smooth_segment fills
 * *seg for the segment of t_ns (returns as timeoffset_interpolate), which covers
 * (timeoffset_smooth_covers) t in [t_a, t_b); timeoffset_smooth_eval evaluates it at a t
 * it covers. A segment with a = UINT32_MAX covers nothing. */
struct timeoffset_smooth_seg {
	uint32_t a;          /* the sample at or before t; UINT32_MAX: none */
	int has_b;           /* 0: an exact hit of a sample with no segment after it */
	int hermite;         /* 1: both ends have derivatives (cubic Hermite), 0: the chord */
	int64_t ta, tb;
	struct ec_pose Pa, Pb;      /* the smoothed samples a and a + 1 */
	struct ec_vec3 wa, wb, va, vb;   /* their derivatives: rad/ns (tracker frame), mm/ns */
	double G[4][4];             /* Gram matrix of the weights of (value a, derivative a,
				       value b, derivative b) over the samples */
};
int timeoffset_smooth_segment(const struct sync_sample *hand, uint32_t n, int64_t max_gap_ns, int64_t t_ns,
			      struct timeoffset_smooth_seg *seg);
int timeoffset_smooth_covers(const struct timeoffset_smooth_seg *seg, int64_t t_ns);
void timeoffset_smooth_eval(const struct timeoffset_smooth_seg *seg, int64_t t_ns, struct ec_pose *P, double vel[6],
			    double *kappa, double *dkappa_dt);

struct timeoffset_opts {
	int64_t max_ns;       /* search +-max_ns (0: TIMEOFFSET_DEFAULT_MAX_NS) */
	int64_t step_ns;      /* fine grid step (0: default 1 ms) */
	int64_t baseline_ns;  /* speed baseline (0: default 100 ms; <= 1 s) */
	int64_t max_gap_ns;   /* > 0: hand interval interpolated across; also the eye's
				 baseline may exceed baseline_ns by at most this */
	int64_t range_ns;     /* joint refinement: largest move from the start (0: 50 ms) */
};

enum timeoffset_reason {
	TIMEOFFSET_OK = 0,
	TIMEOFFSET_TOO_FEW,       /* fewer than TIMEOFFSET_MIN_INTERVALS eye intervals overlap the hand */
	TIMEOFFSET_TOO_SMOOTH,    /* the angular speed hardly varies: the offset cannot be told */
	TIMEOFFSET_AT_EDGE,       /* the best candidate is on the edge of the search range */
};

/* A name for a reason ("too few overlapping intervals", ...); never NULL. */
const char *timeoffset_reason_str(enum timeoffset_reason r);

struct timeoffset_coarse {
	int64_t offset_ns;        /* estimate: camera stamp - tracker stamp */
	double sd_ns;             /* its least-squares standard error (see above) */
	double contrast;          /* median coarse-grid cost / cost at the estimate */
	double rms_rad_s;         /* RMS speed difference at the estimate */
	double speed_rms_rad_s;   /* RMS of the eye's angular speed (the signal) */
	double speed_sd_rad_s;    /* its standard deviation (how much it varies) */
	uint32_t n_used;          /* intervals compared at the estimate */
	enum timeoffset_reason reason;   /* why it failed (set on EC_ENUMERIC too) */
};

/* Coarse offset of eye against hand (opts NULL: defaults; max_gap_ns 0 then means
 * 50 ms). Returns EC_OK; EC_EARG (NULL, bad opts, fewer than 2 samples, times not
 * strictly increasing, a valid non-finite pose); EC_ENUMERIC with out->reason set and
 * the rest of *out untouched (too few intervals, too smooth, minimum at the edge). */
int timeoffset_coarse(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
		      uint32_t n_eye, const struct timeoffset_opts *opts, struct timeoffset_coarse *out);

/* Pairs every valid eye sample whose hand pose at t_eye - offset_ns can be interpolated:
 * out->pair[k] = (t_ns = t_eye, H interpolated, E = eye pose), in eye order, at most
 * EC_MAX_FRAMES (the eye samples are then taken evenly strided over the whole stream).
 * *n_out_of_range gets the eye samples not paired (outside the hand's time span or in a
 * gap). Returns EC_OK, EC_EARG (NULL, max_gap_ns <= 0). */
int timeoffset_pair(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye, uint32_t n_eye,
		    int64_t offset_ns, int64_t max_gap_ns, struct ec_session *out, uint32_t *n_out_of_range);

/* Scratch of the joint refinement: the pairs at the current offset and the hand's
 * velocity at each. */
#define TIMEOFFSET_NOISE_SAMPLES 4096   /* hand triples the stream's own noise is measured on */
struct timeoffset_work {
	struct ec_session s;
	double vel[EC_MAX_FRAMES][6];
	double kappa[EC_MAX_FRAMES];
	double dkappa[EC_MAX_FRAMES];
	struct timeoffset_smooth_seg seg[EC_MAX_FRAMES][2];   /* each pair's last two smoothed hand segments */
	double scratch[3 * TIMEOFFSET_NOISE_SAMPLES];
};

struct timeoffset_result {
	double offset_ns;          /* camera stamp - tracker stamp, refined */
	double sd_ns;              /* its predicted standard error */
	double offset_start_ns;    /* where it started */
	struct ec_pose X, G;       /* X = T_marker_from_camera, G = T_tracker_from_grid, refined with it */
	double rot_std_rad, trans_std_mm;   /* predicted error of X (as handeye_result) */
	uint32_t frames, inlier_frames, iterations;
	double cost_start, cost_end;        /* robust cost at the start (X0, its best G, the
					       start offset) and at the end, same noise model */
	int kept_start;                     /* 1 when the end was not lower: the start is kept */
};

/* Joint refinement of (X, G, offset) over the frames frames[0 .. n_frames-1] (indices
 * into pairs; NULL: all) of pairs (from timeoffset_pair: t_ns = eye stamp, E the eye
 * pose; H is ignored and recomputed), starting from X0 and offset0_ns. opt as for
 * handeye_solve (its refine_frames, lever_arm, robust, trim_k, robust_rounds, max_iter,
 * cancel are used; NULL: defaults). Returns EC_OK; EC_EARG (NULL, pairs->n >
 * EC_MAX_FRAMES, a frame index out of range, bad options); EC_ENOTFOUND (fewer than 3
 * frames whose hand pose can be interpolated at offset0_ns +- range_ns); EC_ENUMERIC
 * (fewer than 3 inliers, non-finite result); EC_ESTATE (cancelled). *out untouched on
 * failure; w is scratch. */
int timeoffset_refine(const struct sync_sample *hand, uint32_t n_hand, const struct ec_session *pairs,
		      const uint32_t *frames, uint32_t n_frames, struct ec_pose X0, int64_t offset0_ns,
		      const struct timeoffset_opts *topts, const struct handeye_options *opt,
		      struct timeoffset_work *w, struct timeoffset_result *out);


/*
 * The whole calibration from two streams (calib_offset.c): with estimate = 0, the pairs
 * made at offset_ns (timeoffset_pair) are calibrated (calib_run). With estimate = 1:
 * the coarse offset (timeoffset_coarse), calib_run on the pairs made there, the joint
 * refinement of (X, G, offset) from that X, then the pairs made again at the refined
 * offset and calib_run on them: the report is that last one (its X, quality and G
 * spread are those of the pairs at the offset found); offset_ns is then ignored.
 * pairs receives the pairs of the report. Returns EC_OK; the codes of timeoffset_coarse
 * (EC_ENUMERIC with tc->coarse.reason), timeoffset_refine and calib_run; EC_ENOTFOUND
 * when fewer than 3 eye samples can be paired. tc->stage says which step failed.
 */
#include "endocal/calib.h"

enum timeoffset_stage { TIMEOFFSET_ST_COARSE, TIMEOFFSET_ST_PAIR, TIMEOFFSET_ST_CALIB, TIMEOFFSET_ST_JOINT,
			TIMEOFFSET_ST_DONE };

struct timeoffset_calib {
	int estimated;                    /* 1: the offset was estimated */
	int64_t offset_ns;                /* the offset the report's pairs were made with */
	double offset_sd_ns;              /* its standard error (0 when given) */
	struct timeoffset_coarse coarse;  /* estimated: the coarse step */
	struct timeoffset_result joint;   /* estimated: the joint refinement */
	uint32_t eye_unpaired;            /* eye samples left out of the pairs */
	enum timeoffset_stage stage;      /* the step that failed, or DONE */
	double coarse_ms, joint_ms;       /* CPU time (the thread's) of the coarse step and of the
					     joint refinement (the calibrations not included) */
};

int timeoffset_calibrate(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
			 uint32_t n_eye, const struct timeoffset_opts *topts, int estimate, int64_t offset_ns,
			 const struct calib_options *copt, struct calib_work *cw, struct timeoffset_work *tw,
			 struct ec_session *pairs, struct calib_report *rep, struct timeoffset_calib *tc);

#endif
