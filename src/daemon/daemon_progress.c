/*
 * daemon_progress.c — ENDOCAL_PROGRESS: while collecting, every 1 / collect.progress_hz
 * seconds the pairs so far are copied to the progress worker (progworker.h; a copy of
 * up to EC_MAX_FRAMES pairs, the only work done here), and each estimate it posts is
 * published with the advice completed from what the loop itself sees: "grid not seen"
 * when no grid pose came since the previous estimate while images without a grid did
 * (or no pose at all for DAEMON_GRID_LOST_NS), "hold still" when pairs were dropped as
 * too fast since the previous estimate. collect.auto_stop stops the collection once the estimates
 * have said ready for DAEMON_AUTO_STOP_NS. Loop thread; nothing blocks or allocates.
 */
#include "daemon_internal.h"

#include <math.h>
#include <string.h>

static void apply_options(const struct daemon *d, struct progworker_request *q)
{
	calib_options_default(&q->opt);
	enum calib_select s;
	if (calib_select_parse(d->cfg.calib_selection, &s) == EC_OK)
		q->opt.select = s;
	q->opt.vq.codebook_size = d->cfg.calib_n_motions;
	q->opt.theta_t_rad = d->cfg.calib_theta_t_deg * M_PI / 180.0;
	q->limits = (struct accept_limits){d->cfg.calib_accept_rot_deg, d->cfg.calib_accept_trans_mm,
					   d->cfg.calib_accept_g_spread_mm};
}

void daemon_progress_start(struct daemon *d, int64_t request_id, int64_t now)
{
	d->collect_request_id = request_id;
	d->progress_next_ns = now;   /* the first estimate at the next tick */
	d->ready_since_ns = 0;
	d->too_fast_at_progress = d->sync.count.too_fast;
	d->poses_at_progress = d->count.poses;
	d->no_grid_at_progress = d->count.drops_no_grid;
}

void daemon_collection_stop(struct daemon *d, const char *why)
{
	d->collecting = 0;
	d->ready_since_ns = 0;
	if (d->calib_state == BUS_CAL_COLLECTING)
		d->calib_state = BUS_CAL_IDLE;
	set_text(d->calib_message, sizeof d->calib_message, "collection stopped%s%s: %u pairs", why ? " " : "",
		 why ? why : "", d->collection.n);
	daemon_log(d, "endocald: %s", d->calib_message);
}

void daemon_progress_tick(struct daemon *d, int64_t now)
{
	double hz = d->cfg.collect_progress_hz;
	if (!d->collecting || !(hz > 0) || now < d->progress_next_ns)
		return;
	struct progworker_request *q = progworker_request(&d->prog);
	if (!q)
		return;   /* the previous estimate still runs: this one waits for it */
	int64_t period = (int64_t)llround(1e9 / hz);
	/* on the period's grid, so that ticks of 100 ms keep the mean rate exact */
	d->progress_next_ns += period;
	if (d->progress_next_ns <= now)
		d->progress_next_ns = now + period;
	apply_options(d, q);
	q->request_id = d->collect_request_id;
	q->session.n = d->collection.n;
	memcpy(q->session.pair, d->collection.pair, d->collection.n * sizeof d->collection.pair[0]);
	if (progworker_submit(&d->prog) != EC_OK)
		d->count.publish_errors++;
}

void daemon_handle_progress(struct daemon *d, int64_t now)
{
	struct progworker_result *r = &d->prog_result;
	if (progworker_take(&d->prog, r) != EC_OK || r->status == EC_ESTATE)
		return;   /* cancelled (a calibration was requested): nothing to say */
	struct bus_progress *m = &d->progress;
	memset(m, 0, sizeof *m);
	m->utime = bus_utime_now();
	m->request_id = r->request_id;
	m->pairs = (int32_t)r->pairs;
	m->motions = (int32_t)r->motions;
	int est = r->status == EC_OK;
	m->predicted_rot_err_deg = est ? r->verdict.rot_deg : NAN;
	m->predicted_trans_err_mm = est ? r->verdict.trans_mm : NAN;
	m->g_spread_mm = est ? r->verdict.g_spread_mm : NAN;
	m->has_x = est;
	m->X = est ? r->X : ec_pose_identity();
	m->accept_rot_deg = d->cfg.calib_accept_rot_deg;
	m->accept_trans_mm = d->cfg.calib_accept_trans_mm;
	m->accept_g_spread_mm = d->cfg.calib_accept_g_spread_mm;
	if (r->have_axes) {
		m->coverage = r->axes.coverage;
		m->weakest_axis[0] = r->axes.weakest_marker.x;
		m->weakest_axis[1] = r->axes.weakest_marker.y;
		m->weakest_axis[2] = r->axes.weakest_marker.z;
		for (int k = 0; k < GUIDE_CELLS; k++)
			if (r->axes.cell_covered[k])
				m->covered_cells |= (int32_t)(1u << k);
	}
	m->ready = r->ready;
	m->estimate_ms = r->ms;
	/* not seen: images came since the last estimate but none had the grid, or no pose
	 * at all for DAEMON_GRID_LOST_NS (a slow camera that sees the grid is not "not seen") */
	int new_pose = d->count.poses > d->poses_at_progress;
	int new_blank = d->count.drops_no_grid > d->no_grid_at_progress;
	struct guide_state st = {
		.grid_not_seen = !new_pose && (new_blank || d->last_pose_ns == 0 || now - d->last_pose_ns > DAEMON_GRID_LOST_NS),
		.too_fast = d->sync.count.too_fast > d->too_fast_at_progress,
		.ready = r->ready,
		.have_axes = r->have_axes,
		.weakest_camera = r->axes.weakest_camera,
	};
	d->too_fast_at_progress = d->sync.count.too_fast;
	d->poses_at_progress = d->count.poses;
	d->no_grid_at_progress = d->count.drops_no_grid;
	guide_advice(&st, m->advice, sizeof m->advice);
	if (bus_publish_progress(&d->bus, BUS_CH_PROGRESS, m) != EC_OK)
		d->count.publish_errors++;
	d->progress_published++;

	if (!r->ready) {
		d->ready_since_ns = 0;
		return;
	}
	if (d->ready_since_ns == 0)
		d->ready_since_ns = now;
	if (d->collecting && d->cfg.collect_auto_stop && now - d->ready_since_ns >= DAEMON_AUTO_STOP_NS) {
		char why[BUS_TEXT_LEN];
		set_text(why, sizeof why, "by itself (collect.auto_stop): ready for %.1f s, predicted %.2g deg, %.2g mm",
			 (double)(now - d->ready_since_ns) * 1e-9, m->predicted_rot_err_deg, m->predicted_trans_err_mm);
		daemon_collection_stop(d, why);
	}
}
