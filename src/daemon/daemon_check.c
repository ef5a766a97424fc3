/*
 * daemon_check.c — the live check of the calibration in force, in the daemon: every
 * drained pair goes through check_pair (check.h) against the loaded X and G and is
 * published on ENDOCAL_CHECK; the corners the vision worker detected are kept for the
 * few images whose pairs are not formed yet; `recheck` (BUS_CMD_RECHECK) is answered when
 * its pairs are judged; holds turning false is logged once and shown in the status.
 * Runs in the loop thread: nothing here blocks or allocates.
 */
#include "daemon_internal.h"

#include <math.h>
#include <string.h>

#define RECHECK_GRACE_NS 3000000000LL   /* no pair for recheck_max_s + this: answered */

static void cfg_of(const struct config *c, struct check_config *k)
{
	check_config_default(k);
	k->max_overlay_mm = c->check_max_overlay_mm;
	k->max_rot_deg = c->check_max_rot_deg;
	k->window_s = c->check_window_s;
	k->recheck_s = c->check_recheck_s;
	k->recheck_max_s = c->check_recheck_max_s;
	k->recheck_min_rot_deg = c->check_recheck_min_rot_deg;
}

int daemon_check_init(struct daemon *d)
{
	struct check_config k;
	cfg_of(&d->cfg, &k);
	d->chk_on = 0;
	d->recheck_pending = 0;
	d->corner_head = 0;
	for (int i = 0; i < DAEMON_CORNER_RING; i++)
		d->corner_ring[i].sequence = -1;
	return check_init(&d->chk, &k, &d->board, &d->K);
}

void daemon_check_reload(struct daemon *d)
{
	struct check_config k;
	cfg_of(&d->cfg, &k);
	if (check_set_config(&d->chk, &k) != EC_OK)
		daemon_log(d, "endocald: check: limits refused on reload, the previous ones stay");
}

static void recheck_answer(struct daemon *d, int status, const char *msg)
{
	if (!d->recheck_pending)
		return;
	d->recheck_pending = 0;
	daemon_answer(d, d->recheck_request_id, BUS_CMD_RECHECK, status, "%s", msg);
}

void daemon_check_set(struct daemon *d, struct ec_pose X, int have_G, struct ec_pose G)
{
	if (d->recheck_pending)
		recheck_answer(d, EC_ESTATE, "recheck: abandoned, a new calibration is in force");
	if (!have_G || check_set_calibration(&d->chk, X, G) != EC_OK) {
		check_clear_calibration(&d->chk);
		d->chk_on = 0;
		daemon_log(d, "endocald: check: the calibration has no saved grid pose (saved before the live check "
			      "existed): no live check until the next calibration");
		return;
	}
	d->chk_on = 1;
	daemon_log(d, "endocald: check: calibration checked live on %s (limits %.1f mm, %.1f deg for %.1f s)",
		   BUS_CH_CHECK, d->chk.cfg.max_overlay_mm, d->chk.cfg.max_rot_deg, d->chk.cfg.window_s);
}

void daemon_check_corners(struct daemon *d, int64_t sequence, uint32_t n, const float (*px)[2])
{
	if (!d->chk_on || n != d->chk.n_corners || n > VISION_MAX_CORNERS)
		return;
	uint32_t i = d->corner_head++ % DAEMON_CORNER_RING;
	d->corner_ring[i].sequence = sequence;
	d->corner_ring[i].n = n;
	memcpy(d->corner_ring[i].px, px, n * sizeof px[0]);
}

static const float (*corners_of(struct daemon *d, int64_t sequence))[2]
{
	for (int i = 0; i < DAEMON_CORNER_RING; i++)
		if (d->corner_ring[i].sequence == sequence)
			return (const float(*)[2])d->corner_ring[i].px;
	return NULL;
}

void daemon_check_pair(struct daemon *d, const struct sync_pair *p)
{
	if (!d->chk_on)
		return;
	struct check_sample s;
	if (check_pair(&d->chk, p->t_image_ns, p->H, p->E, corners_of(d, (int64_t)p->sequence), &s) != EC_OK)
		return;
	if (s.turned_false)
		daemon_log(d, "endocald: %s", d->chk.message);   /* once: holds is latched */
	if (s.recheck_done) {
		const struct check_recheck_report *r = &d->chk.report;
		daemon_log(d, "endocald: %s", r->message);
		int ok = r->verdict == CHECK_V_GRID_MOVED || r->verdict == CHECK_V_GRID_SAME;
		recheck_answer(d, ok ? EC_OK : r->verdict == CHECK_V_X_BROKEN ? EC_ENUMERIC : EC_ESTATE, r->message);
	}
	struct bus_check *m = &d->chk_msg;
	m->utime = bus_utime_now();
	m->t_mono_ns = p->t_image_ns;
	m->sequence = (int64_t)p->sequence;
	m->overlay_err_mm = s.overlay_err_mm;
	m->reproj_err_px = s.reproj_err_px;
	m->rot_err_deg = s.rot_err_deg;
	m->holds = s.holds;
	m->state = s.state == CHECK_HOLDS	 ? BUS_CHECK_HOLDS
		   : s.state == CHECK_ABOVE	 ? BUS_CHECK_ABOVE
		   : s.state == CHECK_BROKEN	 ? BUS_CHECK_BROKEN
						 : BUS_CHECK_RECHECKING;
	if (!s.holds)
		bus_strcpy(m->message, BUS_TEXT_LEN, d->chk.message);
	else if (s.state == CHECK_RECHECKING)
		set_text(m->message, BUS_TEXT_LEN, "rechecking: %u pairs so far; move the scope over the grid",
			 d->chk.rc_n);
	else if (d->chk.report.verdict != CHECK_V_NONE)
		bus_strcpy(m->message, BUS_TEXT_LEN, d->chk.report.message);
	else
		m->message[0] = 0;
	if (bus_publish_check(&d->bus, BUS_CH_CHECK, m) != EC_OK)
		d->count.publish_errors++;
}

void daemon_check_recheck(struct daemon *d, int64_t request_id, int verb, int64_t now)
{
	if (!d->chk_on) {
		daemon_answer(d, request_id, verb, EC_ESTATE,
			      d->have_result ? "recheck: the calibration in force has no saved grid pose: recalibrate"
					     : "recheck: no calibration in force");
		return;
	}
	if (d->recheck_pending || check_recheck_start(&d->chk) != EC_OK) {
		daemon_answer(d, request_id, verb, EC_ESTATE, "recheck: one is already running (request %lld)",
			      (long long)d->recheck_request_id);
		return;
	}
	d->recheck_pending = 1;
	d->recheck_request_id = request_id;
	d->recheck_deadline_ns = now + (int64_t)llround((d->chk.cfg.recheck_max_s) * 1e9) + RECHECK_GRACE_NS;
	daemon_log(d, "endocald: check: recheck %lld started: move the scope over the grid for %.0f s",
		   (long long)request_id, d->chk.cfg.recheck_s);
	/* answered when its pairs are judged */
}

void daemon_check_tick(struct daemon *d, int64_t now)
{
	if (!d->recheck_pending || now < d->recheck_deadline_ns)
		return;
	/* no pairs came (the grid out of view, a camera or tracker down): nothing judged */
	d->chk.rechecking = 0;
	char msg[BUS_TEXT_LEN];
	set_text(msg, sizeof msg, "recheck: %u pairs in %.0f s, not enough to judge: keep the grid in view and retry",
		 d->chk.rc_n, d->chk.cfg.recheck_max_s + RECHECK_GRACE_NS * 1e-9);
	daemon_log(d, "endocald: %s", msg);
	d->recheck_pending = 1;
	recheck_answer(d, EC_ETIMEOUT, msg);
}

const char *daemon_check_problem(const struct daemon *d)
{
	if (!d->chk_on || d->chk.holds)
		return "";
	return d->chk.message;
}
