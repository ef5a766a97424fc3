/*
 * sync.h — pairing tracker and camera samples in time, and estimating the
 * camera-to-tracker latency.
 *
 * Clock: every time is CLOCK_MONOTONIC of the host in ns (tracker frames as mapped by
 * the NDI driver from their frame numbers, images as stamped by their source).
 *
 * Latency: latency_ns = camera stamp - tracker stamp of the same physical instant. An
 * image stamped t_image shows the scene of instant t = t_image - latency_ns, so the
 * marker pose of the pair is the tracker's at t.
 *
 * Pairing: tracker frames go into a ring of the SYNC_RING most recent ones (strictly
 * increasing times; an older or equal stamp is refused and counted). Camera poses are
 * queued (SYNC_PENDING at most) until the tracker frame after their instant has
 * arrived, then paired with H interpolated between the two frames a, b around t:
 *   s = (t - t_a) / (t_b - t_a),  q_H = slerp(q_a, q_b, s),  t_H = (1 - s) t_a + s t_b
 * (translation linear, rotation on the shortest arc). A pair is dropped and counted:
 *   no_tracker  when a or b is a frame without the marker (missing), t is older than
 *               the ring, t_b - t_a > max_gap_ns (frames lost around t), or no frame
 *               after t arrived within max_gap_ns of wall time after t;
 *   too_fast    when the rotation from a to b exceeds max_step_rad or the translation
 *               exceeds max_step_mm: interpolating across such a step is a guess.
 * A camera pose whose instant falls exactly on a frame uses that frame alone.
 *
 * Latency estimation (sync_estimate_latency): the coarse estimator of timeoffset.h (the
 * angular speeds of eye and hand compared over a grid of candidate latencies, sub-step
 * parabola, contrast and standard error; a clear failure when the motion is too smooth),
 * the same as the offline path's, with cfg->max_gap_ns for the hand interpolation.
 *
 * Everything is allocation-free: the caller owns struct sync (about 300 KiB) and the
 * arrays given to the estimator. One struct sync is used by one thread.
 */
#ifndef ENDOCAL_SYNC_H
#define ENDOCAL_SYNC_H

#include <stdint.h>

#include "endocal/rigid.h"
#include "endocal/timeoffset.h"

#define SYNC_RING 4096      /* tracker frames kept: 68 s at 60 Hz (images may be stamped long before
                               their pose arrives: replays, a synthetic camera behind its schedule) */
#define SYNC_PENDING 16     /* camera poses waiting for the tracker */

struct sync_config {
	int64_t latency_ns;     /* camera stamp - tracker stamp of one instant */
	int64_t max_gap_ns;     /* > 0: largest tracker interval interpolated across */
	double max_step_rad;    /* > 0: largest rotation between the two frames */
	double max_step_mm;     /* > 0: largest translation between them */
};

/* A tracker sample (struct sync_sample, timeoffset.h): the marker pose H at t_ns, or
 * valid == 0 when the marker was missing. */

/* A camera pose waiting for its tracker frames. */
struct sync_camera {
	int64_t t_image_ns;
	uint64_t sequence;
	struct ec_pose E;   /* T_camera_from_grid */
};

/* A synchronized pair. */
struct sync_pair {
	int64_t t_image_ns;   /* the image's stamp */
	int64_t t_ns;         /* the instant paired: t_image_ns - latency_ns */
	uint64_t sequence;
	struct ec_pose H;     /* T_tracker_from_marker interpolated at t_ns */
	struct ec_pose E;     /* T_camera_from_grid */
	int64_t gap_ns;       /* t_b - t_a of the frames used (0 on an exact hit) */
};

struct sync_counters {
	uint64_t tracker_frames;   /* accepted into the ring */
	uint64_t tracker_missing;  /* of which without the marker */
	uint64_t tracker_refused;  /* stamps not after the previous one */
	uint64_t camera_poses;     /* queued */
	uint64_t pairs;            /* delivered */
	uint64_t no_tracker;       /* dropped: tracker missing around the instant */
	uint64_t too_fast;         /* dropped: motion between the frames too large */
	uint64_t overflow;         /* dropped: pending queue full (oldest dropped) */
};

struct sync {
	struct sync_config cfg;
	struct sync_sample ring[SYNC_RING];
	uint32_t head;   /* index of the oldest */
	uint32_t n;
	struct sync_camera pending[SYNC_PENDING];
	uint32_t p_head, p_n;
	struct sync_counters count;
};

/* Checks cfg: max_gap_ns > 0, max_step_rad and max_step_mm finite and > 0, |latency|
 * below 10 s. Returns EC_OK or EC_EARG. */
int sync_config_check(const struct sync_config *cfg);

/* Empties s and sets its configuration. Returns EC_OK or EC_EARG (NULL, bad cfg;
 * s untouched then). */
int sync_init(struct sync *s, const struct sync_config *cfg);

/* Changes the configuration (e.g. a new latency) keeping the frames and the queue.
 * EC_OK or EC_EARG (s unchanged). */
int sync_set_config(struct sync *s, const struct sync_config *cfg);

/* Forgets frames and queued camera poses (tracker restarted: its time map is new);
 * counters kept. */
void sync_reset(struct sync *s);

/* Adds a tracker sample (H ignored unless valid). The oldest frame is overwritten when
 * the ring is full. Returns EC_OK, EC_EARG (NULL, valid with a non-finite H) or
 * EC_ESTATE (t_ns not after the newest frame: refused and counted). */
int sync_push_tracker(struct sync *s, int64_t t_ns, int valid, const struct ec_pose *H);

/* Queues a camera pose for pairing. A full queue drops its oldest (counted overflow).
 * Returns EC_OK or EC_EARG (NULL, non-finite E). */
int sync_push_camera(struct sync *s, int64_t t_image_ns, uint64_t sequence, const struct ec_pose *E);

/* Delivers the next pair whose tracker frames are in, dropping (and counting) the
 * queued poses that cannot be paired; now_ns decides when waiting for the tracker has
 * lasted long enough (max_gap_ns after the instant). Returns EC_OK (*out filled),
 * EC_EAGAIN (nothing deliverable now), EC_EARG. Call until EC_EAGAIN after every push. */
int sync_next_pair(struct sync *s, int64_t now_ns, struct sync_pair *out);

/* Marker pose at instant t_ns from the ring (no latency applied, nothing counted).
 * Returns EC_OK (*H filled, *gap_ns if not NULL), EC_EAGAIN (t after the newest frame),
 * EC_ENOTFOUND (no usable frames around t: missing marker, older than the ring, gap
 * too large), EC_ENUMERIC (too fast, as above), EC_EARG. *H untouched unless EC_OK. */
int sync_pose_at(const struct sync *s, int64_t t_ns, struct ec_pose *H, int64_t *gap_ns);

/* Interpolation of a sorted sample array (same rules as the ring, for logs): pose at
 * t_ns from samples[0 .. n-1] with strictly increasing t_ns. Same return codes as
 * sync_pose_at (EC_EAGAIN: t after the last sample). */
int sync_interpolate(const struct sync_sample *samples, uint32_t n, const struct sync_config *cfg, int64_t t_ns,
		     struct ec_pose *H, int64_t *gap_ns);

struct sync_latency_opts {
	int64_t max_ns;    /* search +-max_ns (default 250 ms) */
	int64_t step_ns;   /* grid step (default 1 ms) */
	int64_t baseline_ns; /* interval over which angular speeds are measured (default 100 ms, <= 1 s) */
};

struct sync_latency {
	int64_t latency_ns;      /* estimate: camera stamp - tracker stamp */
	double rms_rad_s;        /* RMS difference of the angular speeds at the estimate */
	double speed_rms_rad_s;  /* RMS of the eye's angular speed (the signal) */
	double contrast;         /* median cost over the grid / cost at the estimate (>= 1; large = sharp) */
	uint32_t n_used;         /* eye intervals compared at the estimate */
	double sd_ns;            /* least-squares standard error of the estimate (timeoffset.h) */
	int reason;              /* enum timeoffset_reason: why it failed (set on EC_ENUMERIC,
				    the only field written then) */
};

/* Estimates the latency from the hand samples (valid ones used, strictly increasing
 * t_ns) and the eye samples (T_camera_from_grid in .H, valid ones used, strictly
 * increasing t_ns) of one session (opts NULL: defaults): timeoffset_coarse with
 * cfg->max_gap_ns (cfg->latency_ns and the step limits are not used).
 * Returns EC_OK; EC_EARG (NULL, bad opts/cfg, fewer than 2 samples, times not strictly
 * increasing); EC_ENUMERIC (too few eye intervals overlap the hand, the motion is too
 * smooth to tell, or the best candidate lies on the edge of the search range:
 * out->reason says which, the only field written). *out untouched otherwise. */
int sync_estimate_latency(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
			  uint32_t n_eye, const struct sync_config *cfg, const struct sync_latency_opts *opts,
			  struct sync_latency *out);

#endif
