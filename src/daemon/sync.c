/*
 * sync.c — tracker ring, camera queue, interpolation and latency estimation (sync.h).
 *
 * The ring and plain arrays are read through one small view (base, head, count,
 * capacity), so the interpolation rules are written once and the estimator uses
 * exactly what the pairing uses. Invariant of the ring: times strictly increase from
 * head to head + n - 1, which makes the bracketing frames a binary search.
 */
#include "endocal/sync.h"
#include "endocal/ec.h"

#include <math.h>
#include <string.h>

#define WAIT_MARGIN_NS 100000000LL    /* extra wait for a late tracker frame: 100 ms */
#define MAX_ABS_LATENCY_NS 10000000000LL

struct view {
	const struct sync_sample *a;
	uint32_t head, n, cap;
};

static const struct sync_sample *at(const struct view *v, uint32_t i) { return &v->a[(v->head + i) % v->cap]; }

int sync_config_check(const struct sync_config *cfg)
{
	if (!cfg || cfg->max_gap_ns <= 0 || !(cfg->max_step_rad > 0) || !isfinite(cfg->max_step_rad) ||
	    !(cfg->max_step_mm > 0) || !isfinite(cfg->max_step_mm) || cfg->latency_ns > MAX_ABS_LATENCY_NS ||
	    cfg->latency_ns < -MAX_ABS_LATENCY_NS)
		return EC_EARG;
	return EC_OK;
}

int sync_init(struct sync *s, const struct sync_config *cfg)
{
	if (!s || sync_config_check(cfg) != EC_OK)
		return EC_EARG;
	memset(s, 0, sizeof *s);
	s->cfg = *cfg;
	return EC_OK;
}

int sync_set_config(struct sync *s, const struct sync_config *cfg)
{
	if (!s || sync_config_check(cfg) != EC_OK)
		return EC_EARG;
	s->cfg = *cfg;
	return EC_OK;
}

void sync_reset(struct sync *s)
{
	if (!s)
		return;
	s->head = s->n = 0;
	s->p_head = s->p_n = 0;
}

int sync_push_tracker(struct sync *s, int64_t t_ns, int valid, const struct ec_pose *H)
{
	if (!s || (valid && (!H || !ec_pose_is_finite(*H))))
		return EC_EARG;
	if (s->n > 0 && t_ns <= s->ring[(s->head + s->n - 1) % SYNC_RING].t_ns) {
		s->count.tracker_refused++;
		return EC_ESTATE;
	}
	struct sync_sample *slot;
	if (s->n == SYNC_RING) {
		slot = &s->ring[s->head];
		s->head = (s->head + 1) % SYNC_RING;
	} else {
		slot = &s->ring[(s->head + s->n) % SYNC_RING];
		s->n++;
	}
	slot->t_ns = t_ns;
	slot->valid = valid != 0;
	slot->H = valid ? *H : ec_pose_identity();
	s->count.tracker_frames++;
	if (!valid)
		s->count.tracker_missing++;
	return EC_OK;
}

int sync_push_camera(struct sync *s, int64_t t_image_ns, uint64_t sequence, const struct ec_pose *E)
{
	if (!s || !E || !ec_pose_is_finite(*E))
		return EC_EARG;
	if (s->p_n == SYNC_PENDING) {
		s->p_head = (s->p_head + 1) % SYNC_PENDING;
		s->p_n--;
		s->count.overflow++;
	}
	struct sync_camera *c = &s->pending[(s->p_head + s->p_n) % SYNC_PENDING];
	c->t_image_ns = t_image_ns;
	c->sequence = sequence;
	c->E = *E;
	s->p_n++;
	s->count.camera_poses++;
	return EC_OK;
}

/* The interpolation rules of sync.h on a view. */
static int interp(const struct view *v, const struct sync_config *cfg, int64_t t, struct ec_pose *H, int64_t *gap)
{
	if (v->n == 0)
		return EC_EAGAIN;
	if (t > at(v, v->n - 1)->t_ns)
		return EC_EAGAIN;
	if (t < at(v, 0)->t_ns)
		return EC_ENOTFOUND;
	/* largest i with t_i <= t */
	uint32_t lo = 0, hi = v->n - 1;
	while (lo < hi) {
		uint32_t mid = lo + (hi - lo + 1) / 2;
		if (at(v, mid)->t_ns <= t)
			lo = mid;
		else
			hi = mid - 1;
	}
	const struct sync_sample *a = at(v, lo);
	if (a->t_ns == t) {
		if (!a->valid)
			return EC_ENOTFOUND;
		*H = a->H;
		if (gap)
			*gap = 0;
		return EC_OK;
	}
	const struct sync_sample *b = at(v, lo + 1);   /* exists: t < newest */
	int64_t dt = b->t_ns - a->t_ns;
	if (!a->valid || !b->valid || dt > cfg->max_gap_ns)
		return EC_ENOTFOUND;
	if (ec_quat_angle_between(a->H.q, b->H.q) > cfg->max_step_rad ||
	    ec_v3_norm(ec_v3_sub(b->H.t, a->H.t)) > cfg->max_step_mm)
		return EC_ENUMERIC;
	double s = (double)(t - a->t_ns) / (double)dt;
	struct ec_pose r;
	r.q = ec_quat_slerp(a->H.q, b->H.q, s);
	r.t = ec_v3_add(ec_v3_scale(a->H.t, 1 - s), ec_v3_scale(b->H.t, s));
	*H = r;
	if (gap)
		*gap = dt;
	return EC_OK;
}

int sync_pose_at(const struct sync *s, int64_t t_ns, struct ec_pose *H, int64_t *gap_ns)
{
	if (!s || !H)
		return EC_EARG;
	struct view v = {s->ring, s->head, s->n, SYNC_RING};
	return interp(&v, &s->cfg, t_ns, H, gap_ns);
}

int sync_interpolate(const struct sync_sample *samples, uint32_t n, const struct sync_config *cfg, int64_t t_ns,
		     struct ec_pose *H, int64_t *gap_ns)
{
	if ((!samples && n) || !H || sync_config_check(cfg) != EC_OK)
		return EC_EARG;
	struct view v = {samples, 0, n, n ? n : 1};
	return interp(&v, cfg, t_ns, H, gap_ns);
}

int sync_next_pair(struct sync *s, int64_t now_ns, struct sync_pair *out)
{
	if (!s || !out)
		return EC_EARG;
	struct view v = {s->ring, s->head, s->n, SYNC_RING};
	while (s->p_n > 0) {
		const struct sync_camera *c = &s->pending[s->p_head];
		int64_t t = c->t_image_ns - s->cfg.latency_ns;
		struct ec_pose H;
		int64_t gap = 0;
		int rc = interp(&v, &s->cfg, t, &H, &gap);
		if (rc == EC_EAGAIN && now_ns - t <= s->cfg.max_gap_ns + WAIT_MARGIN_NS)
			return EC_EAGAIN;   /* the frame after t may still come */
		s->p_head = (s->p_head + 1) % SYNC_PENDING;
		s->p_n--;
		if (rc == EC_OK) {
			out->t_image_ns = c->t_image_ns;
			out->t_ns = t;
			out->sequence = c->sequence;
			out->H = H;
			out->E = c->E;
			out->gap_ns = gap;
			s->count.pairs++;
			return EC_OK;
		}
		if (rc == EC_ENUMERIC)
			s->count.too_fast++;
		else
			s->count.no_tracker++;
	}
	return EC_EAGAIN;
}

/* ---- latency ---- */

/* The core estimator (timeoffset.h): the same angular-speed alignment as the offline
 * path, with the sync configuration's max_gap_ns. */
int sync_estimate_latency(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
			  uint32_t n_eye, const struct sync_config *cfg, const struct sync_latency_opts *opts,
			  struct sync_latency *out)
{
	if (!hand || !eye || !out || sync_config_check(cfg) != EC_OK || n_hand < 2 || n_eye < 2)
		return EC_EARG;
	struct timeoffset_opts to = {0};
	if (opts) {
		to.max_ns = opts->max_ns;
		to.step_ns = opts->step_ns;
		to.baseline_ns = opts->baseline_ns;
	}
	if (to.max_ns < 0 || to.step_ns < 0 || to.baseline_ns < 0)
		return EC_EARG;
	to.max_gap_ns = cfg->max_gap_ns;
	struct timeoffset_coarse c;
	int rc = timeoffset_coarse(hand, n_hand, eye, n_eye, &to, &c);
	if (rc != EC_OK) {
		if (rc == EC_ENUMERIC)
			out->reason = (int)c.reason;
		return rc;
	}
	struct sync_latency r;
	r.latency_ns = c.offset_ns;
	r.rms_rad_s = c.rms_rad_s;
	r.speed_rms_rad_s = c.speed_rms_rad_s;
	r.contrast = c.contrast;
	r.n_used = c.n_used;
	r.sd_ns = c.sd_ns;
	r.reason = TIMEOFFSET_OK;
	*out = r;
	return EC_OK;
}
