/*
 * synth_streams.c — a synthetic session as two unsynchronized, separately stamped pose
 * streams (synth.h: synth_generate_streams), for the time-offset estimator.
 */
#include <math.h>
#include <stddef.h>

#include "endocal/ec.h"
#include "endocal/synth.h"
#include "endocal/timeoffset.h"

/* a noise stream of its own, so the streams do not share draws with synth_generate */
#define STREAMS_NOISE 0x5be0cd19137e2179ULL

int synth_generate_streams(const struct synth_params *p, double hand_rate_hz, double speed,
			   struct sync_sample *hand, uint32_t cap_hand, uint32_t *n_hand, struct sync_sample *eye,
			   struct synth_truth *truth)
{
	if (!p || !hand || !n_hand || !eye || !truth || !isfinite(hand_rate_hz) || !(hand_rate_hz > 0) ||
	    hand_rate_hz > 1000 || !isfinite(speed) || !(speed > 0))
		return EC_EARG;
	if (synth_params_check(p) != EC_OK)
		return EC_EARG;
	double span = (p->n_frames - 1) / p->rate_hz;
	uint32_t nh = (uint32_t)floor((span + 1.0) * hand_rate_hz) + 1;
	if (nh > cap_hand)
		return EC_EARG;
	struct synth_trajectory tr;
	if (synth_trajectory_init(&tr, p->seed, span) != EC_OK)
		return EC_EARG;
	struct synth_rng r;
	synth_rng_seed(&r, p->seed ^ STREAMS_NOISE);
	for (uint32_t k = 0; k < p->n_frames; k++) {
		double t = k / p->rate_hz;
		struct ec_pose E;
		synth_trajectory_eval(&tr, t * speed, &E, NULL);
		eye[k].t_ns = llround(t * 1e9);
		eye[k].valid = 1;
		eye[k].H = synth_perturb_eye(&r, p, E);
	}
	for (uint32_t j = 0; j < nh; j++) {
		double s = j / hand_rate_hz - 0.5;
		struct ec_pose H;
		synth_trajectory_eval(&tr, (s + p->time_offset_s) * speed, NULL, &H);
		hand[j].t_ns = llround(s * 1e9);
		hand[j].valid = 1;
		hand[j].H = synth_perturb_hand(&r, p, H);
	}
	*n_hand = nh;
	truth->X_marker_from_camera = tr.X_marker_from_camera;
	truth->G_tracker_from_grid = tr.G_tracker_from_grid;
	truth->n_outliers = 0;
	return EC_OK;
}
