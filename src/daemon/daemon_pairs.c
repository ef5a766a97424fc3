/*
 * daemon_pairs.c — from tracker frames and grid poses to pose pairs: the tracker frame
 * handler (ENDOCAL_TRACKER, the sync ring, the raw hand log while collecting), the
 * camera (the image source opened and retried, images handed to the vision worker, its
 * grid poses published on ENDOCAL_CAMERA and pushed to sync with the raw eye log), the
 * pairs drained from sync (ENDOCAL_PAIR) and the collection they go into.
 */
#include "daemon_internal.h"

#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

/* ---- collection ---- */

void daemon_collection_clear(struct daemon *d)
{
	d->collection.n = 0;
	d->n_hand = d->n_eye = 0;
	d->last_collect_ns = INT64_MIN;
}

static void collect_pair(struct daemon *d, const struct sync_pair *p, int *index)
{
	*index = -1;
	if (!d->collecting)
		return;
	int64_t min_ns = (int64_t)llround(d->cfg.collect_min_interval_ms * 1e6);
	if (d->last_collect_ns != INT64_MIN && p->t_image_ns - d->last_collect_ns < min_ns)
		return;
	if (d->collection.n >= d->cfg.collect_max_pairs) {
		d->collecting = 0;
		set_text(d->calib_message, sizeof d->calib_message,
			 "collection full: %u pairs (collect.max_pairs); collection stopped", d->cfg.collect_max_pairs);
		daemon_log(d, "endocald: %s", d->calib_message);
		if (d->calib_state == BUS_CAL_COLLECTING)
			d->calib_state = BUS_CAL_IDLE;
		return;
	}
	struct ec_pair *q = &d->collection.pair[d->collection.n];
	q->t_ns = p->t_ns;
	q->H = p->H;
	q->E = p->E;
	*index = (int)d->collection.n++;
	d->last_collect_ns = p->t_image_ns;
	d->count.collected++;
}

/* Rebuilds the collection from the raw logs with the current latency (after the
 * latency was changed): the same pairing rules, the same minimum interval. */
uint32_t daemon_repair_collection(struct daemon *d)
{
	struct sync_config sc = d->sync.cfg;
	d->collection.n = 0;
	d->last_collect_ns = INT64_MIN;
	int64_t min_ns = (int64_t)llround(d->cfg.collect_min_interval_ms * 1e6);
	for (uint32_t k = 0; k < d->n_eye && d->collection.n < d->cfg.collect_max_pairs; k++) {
		const struct sync_sample *e = &d->eye_log[k];
		if (d->last_collect_ns != INT64_MIN && e->t_ns - d->last_collect_ns < min_ns)
			continue;
		struct ec_pose H;
		int64_t t = e->t_ns - sc.latency_ns;
		if (sync_interpolate(d->hand_log, d->n_hand, &sc, t, &H, NULL) != EC_OK)
			continue;
		struct ec_pair *q = &d->collection.pair[d->collection.n++];
		q->t_ns = t;
		q->H = H;
		q->E = e->H;
		d->last_collect_ns = e->t_ns;
	}
	return d->collection.n;
}

/* ---- pairing ---- */

void daemon_drain_pairs(struct daemon *d, int64_t now)
{
	struct sync_pair p;
	while (sync_next_pair(&d->sync, now, &p) == EC_OK) {
		d->count.pairs++;
		int index;
		collect_pair(d, &p, &index);
		struct bus_pose_pair m = {bus_utime_now(), p.t_image_ns, (int64_t)p.sequence, d->sync.cfg.latency_ns,
					  p.H, p.E, index};
		if (bus_publish_pair(&d->bus, BUS_CH_PAIR, &m) != EC_OK)
			d->count.publish_errors++;
		daemon_check_pair(d, &p);
	}
}

/* ---- tracker ---- */

void daemon_tracker_log(void *ctx, const char *msg)
{
	struct daemon *d = ctx;
	daemon_log(d, "endocald: tracker: %s", msg);
}

static void synth_follow_tracker(struct daemon *d, const struct ndi_frame *f)
{
	if (d->cfg.camera_source != CONFIG_CAMERA_SYNTHETIC || d->cfg.synth_epoch_ns != 0)
		return;
	/* polaris-sim plays its session from the first frame the driver sees: session time
	 * 0 is this session's first frame, frame_index periods before this one. Taken at
	 * every frame, not only the first: the driver's frame-number map tightens as
	 * requests accumulate (its first estimate is early by up to a period), and the
	 * camera's epoch must follow the stamps the tracker frames get (taken once, the
	 * camera ran 3-8 ms early: it_daemon_timeoffset's joint offset -4.2 ms) */
	int64_t epoch = f->t_frame_ns - (int64_t)f->frame_index * d->drv.cfg.frame_period_ns;
	atomic_store(&d->synth_epoch_ns, epoch);
}

void daemon_handle_tracker_frame(struct daemon *d, const struct ndi_frame *f, int64_t now)
{
	d->count.tracker_frames++;
	if (f->session != d->tracker_session) {
		/* a new TSTART: a new frame-number map, so older frames are not comparable */
		d->tracker_session = f->session;
		sync_reset(&d->sync);
		daemon_log(d, "endocald: tracker: session %u started (frame %u)", f->session, f->frame);
	}
	synth_follow_tracker(d, f);
	struct bus_tracker_frame *m = &d->tf;
	m->utime = bus_utime_now();
	m->t_mono_ns = f->t_frame_ns;
	m->frame_number = f->frame;
	m->system_status = f->system_status;
	m->n_tools = 0;
	int marker_valid = 0;
	struct ec_pose H = ec_pose_identity();
	for (uint32_t i = 0; i < f->n_tools && m->n_tools < BUS_MAX_TOOLS; i++) {
		const struct ndi_tool_sample *s = &f->tool[i];
		struct bus_tool *t = &m->tools[m->n_tools++];
		daemon_tool_id(d, s->tool, s->handle, t->tool_id, BUS_ID_LEN);
		t->handle = s->handle;
		t->state = s->status;
		t->T_tracker_from_tool = s->T_tracker_from_tool;
		t->rms_mm = s->rms_mm;
		t->port_status = s->port_status;
		t->frame_number = f->frame;
		if (s->tool == (int32_t)d->cfg.marker_tool && s->status == NDI_HANDLE_VALID &&
		    ec_pose_is_finite(s->T_tracker_from_tool)) {
			marker_valid = 1;
			H = s->T_tracker_from_tool;
		}
	}
	if (bus_publish_tracker(&d->bus, BUS_CH_TRACKER, m) != EC_OK)
		d->count.publish_errors++;
	if (sync_push_tracker(&d->sync, f->t_frame_ns, marker_valid, &H) == EC_OK && d->collecting &&
	    d->n_hand < CALWORKER_LOG_HAND) {
		struct sync_sample *l = &d->hand_log[d->n_hand];
		if (d->n_hand == 0 || f->t_frame_ns > d->hand_log[d->n_hand - 1].t_ns) {
			l->t_ns = f->t_frame_ns;
			l->valid = marker_valid;
			l->H = H;
			d->n_hand++;
		}
	}
	daemon_drain_pairs(d, now);
}

void daemon_update_tracker_state(struct daemon *d)
{
	enum ndi_driver_state s = ndi_driver_state(&d->drv);
	int st = s == NDI_STATE_TRACKING ? BUS_DEV_UP : s == NDI_STATE_RECONNECT ? BUS_DEV_LOST
				       : s == NDI_STATE_CLOSED ? BUS_DEV_DOWN
							       : BUS_DEV_STARTING;
	if (st != d->tracker_state) {
		daemon_log(d, "endocald: tracker %s (%s)%s%s", ndi_driver_state_name(s), d->cfg.serial_port,
		      st == BUS_DEV_LOST ? ": " : "", st == BUS_DEV_LOST ? ndi_driver_last_error(&d->drv) : "");
		d->tracker_state = st;
	}
}

/* ---- camera ---- */

/* The synthetic camera's faults (config.h): the rendered image changes, the tracker does
 * not. Times count from the daemon's start. A head turned by D about the optical axis is
 * X' = X Rz(D), so the camera sees E' = Rz(-D) E; a grid slid by D along its own x axis is
 * G' = G Tx(D), so E' = E Tx(D). */
static void synth_faults(const struct daemon *d, int64_t t_mono_ns, struct ec_pose *E)
{
	double since_start = (double)(t_mono_ns - d->t_start_ns) * 1e-9;
	const double *turn = d->cfg.synth_head_turn, *move = d->cfg.synth_grid_move;
	if (turn[0] != 0 && since_start >= turn[1]) {
		struct ec_pose Rz = {ec_quat_from_axis_angle(ec_v3(0, 0, 1), -turn[0] * M_PI / 180.0), ec_v3(0, 0, 0)};
		*E = ec_pose_compose(Rz, *E);
	}
	if (move[0] != 0 && since_start >= move[1]) {
		struct ec_pose Tx = {{1, 0, 0, 0}, ec_v3(move[0], 0, 0)};
		*E = ec_pose_compose(*E, Tx);
	}
}

#define EYE_STREAM_MAX_GAP_NS 50000000LL
static int synth_pose_at(void *user, int64_t t_mono_ns, struct ec_pose *E)
{
	struct daemon *d = user;
	int64_t epoch = atomic_load(&d->synth_epoch_ns);
	double t = (double)(t_mono_ns - epoch) * 1e-9;
	if (d->cfg.synth_stall_s > 0 && t >= d->cfg.synth_stall_at_s && !atomic_exchange(&d->synth_stalled, 1)) {
		/* fault injection: the producer thread stops, as a hung camera does; once, at
		 * the first frame due at or after stall_at_s (a loaded producer skips late
		 * frames, so a window of one frame period could be skipped whole) */
		struct timespec ts = {(time_t)d->cfg.synth_stall_s,
				      (long)((d->cfg.synth_stall_s - floor(d->cfg.synth_stall_s)) * 1e9)};
		nanosleep(&ts, NULL);
	}
	if (d->n_eye_rec) {
		/* a recorded eye stream: interpolated at session time; the grid out of view
		 * (behind the camera) outside it and across its gaps */
		if (timeoffset_interpolate(d->eye_rec, d->n_eye_rec, EYE_STREAM_MAX_GAP_NS, t_mono_ns - epoch, E, NULL,
					   NULL) != EC_OK)
			*E = (struct ec_pose){{1, 0, 0, 0}, {0, 0, -1000}};
		synth_faults(d, t_mono_ns, E);
		return 0;
	}
	if (t < 0)
		t = 0;
	t = fmod(t, d->synth_period_s);
	synth_trajectory_eval(&d->traj, t, E, NULL);
	synth_faults(d, t_mono_ns, E);
	return 0;
}

int daemon_open_camera(struct daemon *d, char *why)
{
	const struct config *c = &d->cfg;
	why[0] = 0;
	if (c->camera_source == CONFIG_CAMERA_V4L2) {
		struct image_v4l2_config v = {c->camera_device, c->camera_width, c->camera_height, c->camera_fourcc,
					      c->camera_fps, 0, 0, 0};
		return image_source_open_v4l2(&v, &d->cam, why);
	}
	if (c->camera_source == CONFIG_CAMERA_REPLAY) {
		struct image_replay_config r = {c->replay_dir, c->replay_stamps[0] ? c->replay_stamps : NULL,
						IMAGE_PACE_REALTIME, 0};
		return image_source_open_replay(&r, &d->cam, why);
	}
	struct image_synth_source_config s;
	memset(&s, 0, sizeof s);
	s.render.K = d->K;
	s.render.board = d->board;
	s.render.background = 90;
	s.render.noise_sigma = c->synth_noise;
	s.render.blur_sigma_px = 0.6;
	s.render.supersample = 4;
	s.render.seed = c->synth_seed;
	s.fps = c->synth_fps;
	s.pacing = IMAGE_PACE_REALTIME;
	s.pose_at = synth_pose_at;
	s.user = d;
	if (c->synth_head_turn[0] != 0)
		daemon_log(d, "endocald: synthetic camera: fault injection: the camera head turns by %g deg about the "
			      "optical axis at %.3f s CLOCK_MONOTONIC (%g s after start)",
			   c->synth_head_turn[0], (double)d->t_start_ns * 1e-9 + c->synth_head_turn[1], c->synth_head_turn[1]);
	if (c->synth_grid_move[0] != 0)
		daemon_log(d, "endocald: synthetic camera: fault injection: the grid slides %g mm along its x axis at "
			      "%.3f s CLOCK_MONOTONIC (%g s after start)",
			   c->synth_grid_move[0], (double)d->t_start_ns * 1e-9 + c->synth_grid_move[1], c->synth_grid_move[1]);
	return image_source_open_synth(&s, &d->cam, why);
}

void daemon_camera_state_update(struct daemon *d, int64_t now)
{
	int st;
	if (!d->cam) {
		st = BUS_DEV_DOWN;
	} else {
		enum image_source_state s = image_source_state(d->cam);
		if (s == IMAGE_SOURCE_LOST)
			st = BUS_DEV_LOST;
		else if (s == IMAGE_SOURCE_ENDED)
			st = BUS_DEV_DOWN;
		else if (d->last_image_ns == INT64_MIN)
			st = BUS_DEV_STARTING;
		else if (now - d->last_image_ns > CAM_STALL_NS)
			st = BUS_DEV_LOST;   /* streaming, but nothing comes: a stalled camera */
		else
			st = BUS_DEV_UP;
	}
	if (st != d->camera_state) {
		const char *why = d->cam ? image_source_last_error(d->cam) : d->cam_error;
		daemon_log(d, "endocald: camera %s%s%s", st == BUS_DEV_UP ? "up" : st == BUS_DEV_LOST ? "lost" : st == BUS_DEV_DOWN ? "down" : "starting",
		      why[0] ? ": " : "", why);
		d->camera_state = st;
	}
}

/* Recovery paths run from the loop thread create threads (the camera's producer, LCM's
 * receive thread, OpenCV's pool), and a thread inherits its creator's policy: made
 * while the loop is at SCHED_FIFO, they would be real-time too, and a busy renderer
 * or decoder at SCHED_FIFO starves everything below it. So the loop thread drops to
 * normal scheduling around such a call and returns to its own priority after. This
 * covers threads created inside libraries, which explicit thread attributes in our
 * own pthread_create calls would not. Returns the policy to restore, -1 if none. */
int daemon_sched_normal_begin(struct sched_param *saved)
{
	int policy;
	if (pthread_getschedparam(pthread_self(), &policy, saved) != 0 || policy == SCHED_OTHER)
		return -1;
	struct sched_param normal = {.sched_priority = 0};
	return pthread_setschedparam(pthread_self(), SCHED_OTHER, &normal) == 0 ? policy : -1;
}

void daemon_sched_normal_end(struct daemon *d, int policy, const struct sched_param *saved)
{
	if (policy < 0)
		return;
	int e = pthread_setschedparam(pthread_self(), policy, saved);
	if (e != 0)
		daemon_log(d, "endocald: loop thread not returned to real-time priority %d: %s (normal scheduling now)",
		      saved->sched_priority, strerror(e));
}

void daemon_handle_images(struct daemon *d, short revents, int64_t now)
{
	if (!d->cam) {
		if (now >= d->cam_retry_ns) {
			struct sched_param saved;
			int policy = daemon_sched_normal_begin(&saved);
			int rc = daemon_open_camera(d, d->cam_error);
			daemon_sched_normal_end(d, policy, &saved);
			if (rc != EC_OK) {
				d->cam = NULL;
				d->cam_retry_ns = now + CAM_RETRY_NS;
			} else {
				daemon_log(d, "endocald: camera %s opened", config_camera_source_name(d->cfg.camera_source));
			}
		}
		return;
	}
	image_source_service(d->cam, revents, now);
	struct image_frame f;
	while (image_source_take(d->cam, &f) == EC_OK) {
		d->count.camera_frames++;
		d->last_image_ns = now;
		if (visworker_submit(&d->vis, &f) != EC_OK) {
			d->count.drops_busy++;
			image_source_release(d->cam, &f);
		}
	}
}

void daemon_handle_vision(struct daemon *d, int64_t now)
{
	struct visworker_result *r = &d->vres;
	while (visworker_take(&d->vis, r) == EC_OK) {
		if (d->cam)
			image_source_release(d->cam, &r->frame);
		int found = r->status == EC_OK && r->res.verdict == VISION_POSE;
		struct bus_camera_pose m;
		memset(&m, 0, sizeof m);
		m.utime = bus_utime_now();
		m.t_mono_ns = r->frame.t_mono_ns;
		m.sequence = r->frame.sequence;
		bus_strcpy(m.camera_id, BUS_ID_LEN, d->cfg.camera_id);
		m.found = found;
		m.T_camera_from_grid = found ? r->res.T_camera_from_grid : ec_pose_identity();
		m.reproj_rms_px = r->status == EC_OK ? r->res.rms_px : 0;
		m.n_corners = r->status == EC_OK ? (int)r->res.n_corners : 0;
		if (bus_publish_camera(&d->bus, BUS_CH_CAMERA, &m) != EC_OK)
			d->count.publish_errors++;
		if (!found) {
			d->count.drops_no_grid++;
			continue;
		}
		d->count.poses++;
		daemon_check_corners(d, (int64_t)r->frame.sequence, r->res.n_corners, (const float(*)[2])r->res.corner_px);
		d->last_pose_ns = now;
		const struct ec_pose *E = &r->res.T_camera_from_grid;
		if (sync_push_camera(&d->sync, r->frame.t_mono_ns, r->frame.sequence, E) == EC_OK && d->collecting &&
		    d->n_eye < CALWORKER_LOG_EYE &&
		    (d->n_eye == 0 || r->frame.t_mono_ns > d->eye_log[d->n_eye - 1].t_ns)) {
			d->eye_log[d->n_eye].t_ns = r->frame.t_mono_ns;
			d->eye_log[d->n_eye].valid = 1;
			d->eye_log[d->n_eye].H = *E;
			d->eye_seq[d->n_eye] = r->frame.sequence;
			d->n_eye++;
		}
		daemon_drain_pairs(d, now);
	}
}

