/*
 * calworker.c — the calibration worker (calworker.h): its jobs. The thread, its states
 * (idle: the loop may fill req; running: the worker owns req and res; done: res is the
 * loop's to take) and the eventfd are handover.c's.
 */
#include "endocal/calworker.h"
#include "endocal/ec.h"
#include "endocal/session_io.h"
#include "endocal/version.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static int64_t wall_utime(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static void copy_str(char *dst, size_t cap, const char *src)
{
	size_t n = strnlen(src, cap - 1);
	memcpy(dst, src, n);
	dst[n] = 0;
}

/* The calibration of the raw logs with the offset estimated (calworker.h). */
static int calibrate_offset(struct calworker *w)
{
	const struct calworker_request *q = &w->req;
	struct calworker_result *r = &w->res;
	struct timeoffset_opts to = {0};
	to.max_gap_ns = q->sync.max_gap_ns;
	r->offset_estimated = 1;
	int rc = timeoffset_calibrate(q->hand, q->n_hand, q->eye, q->n_eye, &to, 1, 0, &q->opt, &w->work, &w->to_work,
				      &w->to_pairs, &r->report, &r->offset);
	if (rc != EC_OK) {
		if (r->offset.stage == TIMEOFFSET_ST_COARSE && rc == EC_ENUMERIC)
			snprintf(r->message, sizeof r->message,
				 "calibration with the time offset failed on %u tracker and %u camera samples: %s",
				 q->n_hand, q->n_eye, timeoffset_reason_str(r->offset.coarse.reason));
		else
			snprintf(r->message, sizeof r->message,
				 "calibration with the time offset failed on %u tracker and %u camera samples: %s",
				 q->n_hand, q->n_eye, ec_strerror(rc));
	}
	return rc;
}

static void do_calibrate(struct calworker *w)
{
	const struct calworker_request *q = &w->req;
	struct calworker_result *r = &w->res;
	/* the worker's flag, so that calworker_cancel stops the run (calib.h) */
	w->req.opt.cancel = &w->ho.cancel_flag;
	w->req.opt.he.cancel = &w->ho.cancel_flag;
	r->offset_estimated = 0;
	if (q->estimate_offset) {
		r->status = calibrate_offset(w);
		if (r->status != EC_OK)
			return;
	}
	const struct ec_session *pairs = q->estimate_offset ? &w->to_pairs : &q->session;
	if (q->state_dir[0]) {
		/* the pairs calibrated, for `endocal calibrate FILE` offline (support, audits);
		 * a failure to write them does not stop the calibration */
		char path[sizeof q->state_dir + 32];
		struct session_error se;
		snprintf(path, sizeof path, "%s/%s", q->state_dir, CALWORKER_SESSION_FILE);
		session_csv_write(path, pairs, &se);
	}
	if (!q->estimate_offset) {
		int rc = calib_run(&q->session, &q->opt, &w->work, &r->report);
		r->status = rc;
		if (rc != EC_OK) {
			snprintf(r->message, sizeof r->message, "calibration failed on %u pairs: %s", q->session.n,
				 ec_strerror(rc));
			return;
		}
	}
	const struct calib_report *p = &r->report;
	struct calstore_record *c = &r->record;
	memset(c, 0, sizeof *c);
	c->X = p->X;
	c->utime = wall_utime();
	snprintf(c->method, sizeof c->method, "%s+%s", calib_method_name(p->method), calib_select_name(p->select));
	copy_str(c->tool_id, sizeof c->tool_id, q->tool_id);
	copy_str(c->camera_id, sizeof c->camera_id, q->camera_id);
	copy_str(c->software_version, sizeof c->software_version, ENDOCAL_VERSION);
	c->pairs_used = p->frames;
	c->motions_total = p->build.kept;
	c->motions_used = p->motions_used;
	c->latency_ns = q->estimate_offset ? r->offset.offset_ns : q->latency_ns;   /* the offset used */
	c->quality.rot_rms_deg = p->he.rot_rms_rad * 180.0 / M_PI;
	c->quality.trans_rms_mm = p->he.trans_rms_mm;
	c->quality.cond = p->he.linear.cond;
	c->quality.calib_ms = p->total_ms;
	if (p->have_quality) {
		c->quality.g_rot_rms_deg = p->spread.rot_rms_deg;
		c->quality.g_trans_rms_mm = p->spread.trans_rms_mm;
		c->quality.rel_trans_pct = p->rel.trans_pct_mean;
		c->quality.rel_quat_norm = p->rel.quat_norm_mean;
	}
	/* G for the live check (check.h): the refinement's, else the mean of H_i X E_i */
	if (p->he.have_G) {
		c->have_G = 1;
		c->G = p->he.G;
	} else if (p->have_quality) {
		c->have_G = 1;
		c->G = p->spread.G_mean;
	}
	if (q->estimate_offset)
		snprintf(r->message, sizeof r->message,
			 "calibrated on %u pairs, %u motions in %.0f ms, time offset estimated with X: %.2f ms (sd %.2f)",
			 p->frames, p->motions_used, p->total_ms, (double)r->offset.offset_ns * 1e-6,
			 r->offset.offset_sd_ns * 1e-6);
	else
		snprintf(r->message, sizeof r->message, "calibrated on %u pairs, %u motions in %.0f ms", p->frames,
			 p->motions_used, p->total_ms);
	/* the acceptance gate: a result below the limits is not saved unless forced */
	struct accept_limits lim;
	accept_limits_default(&lim);
	if (q->limits.rot_deg != 0)
		lim.rot_deg = q->limits.rot_deg;
	if (q->limits.trans_mm != 0)
		lim.trans_mm = q->limits.trans_mm;
	if (q->limits.g_spread_mm != 0)
		lim.g_spread_mm = q->limits.g_spread_mm;
	if (accept_judge_session(&q->session, q->opt.theta_t_rad, p, &lim, &r->verdict) != EC_OK) {
		r->status = EC_EARG;
		snprintf(r->message, sizeof r->message, "calibration not judged: invalid acceptance limits");
		return;
	}
	if (r->verdict.kind != ACCEPT_OK) {
		if (!q->force) {
			r->status = EC_EQUALITY;
			snprintf(r->message, sizeof r->message, "%s (%u pairs; not saved)", r->verdict.message, p->frames);
			return;
		}
		c->forced = 1;
		copy_str(c->forced_reasons, sizeof c->forced_reasons,
			 r->verdict.reasons[0] ? r->verdict.reasons : r->verdict.message);
		size_t n = strlen(r->message);
		snprintf(r->message + n, sizeof r->message - n, "; FORCED below the acceptance limits: %s",
			 c->forced_reasons);
	}
	/* past this point a cancel comes too late: the result is being saved */
	int cancelled = handover_commit(&w->ho) != EC_OK;
	if (cancelled || !q->state_dir[0]) {
		r->save_status = EC_ENOTFOUND;
		copy_str(r->save_message, sizeof r->save_message, cancelled ? "cancelled: not saved" : "not saved");
		return;
	}
	struct calstore_error err;
	r->save_status = calstore_save(q->state_dir, c, &err);
	copy_str(r->save_message, sizeof r->save_message, r->save_status == EC_OK ? "saved" : err.msg);
	if (r->save_status != EC_OK)
		return;
	/* the page a person reads, beside the result; a failure to write it is logged by
	 * the message, the result stands */
	char when[32], src[96];
	snprintf(src, sizeof src, "endocald collection (%u pairs%s)", pairs->n,
		 q->estimate_offset ? ", paired at the estimated time offset" : "");
	/* the acceptance gate's verdict (accept.h), or "not evaluated" when it did not judge */
	char verdict[sizeof r->verdict.message + 16];
	snprintf(verdict, sizeof verdict, "%s%s", r->verdict.message, q->force && r->verdict.kind != ACCEPT_OK ? " (FORCED)" : "");
	struct report_info info = {"endocal " ENDOCAL_VERSION, report_time_utc(c->utime, when, sizeof when), src,
				   r->verdict.kind == ACCEPT_UNJUDGED || !r->verdict.message[0] ? NULL : verdict};
	if (report_svg_save(q->state_dir, pairs, p, &w->work, &info, w->report, &err) != EC_OK)
		snprintf(r->save_message, sizeof r->save_message, "saved; %s not written: %.200s", REPORT_FILE, err.msg);
}

static void do_latency(struct calworker *w)
{
	const struct calworker_request *q = &w->req;
	struct calworker_result *r = &w->res;
	int rc = sync_estimate_latency(q->hand, q->n_hand, q->eye, q->n_eye, &q->sync, &q->lat_opt, &r->latency);
	r->status = rc;
	if (rc == EC_OK)
		snprintf(r->message, sizeof r->message,
			 "latency %.2f ms from %u camera intervals (speed difference rms %.3f rad/s, contrast %.1f)",
			 (double)r->latency.latency_ns * 1e-6, r->latency.n_used, r->latency.rms_rad_s,
			 r->latency.contrast);
	else if (rc == EC_ENUMERIC)
		snprintf(r->message, sizeof r->message, "latency estimation failed on %u tracker and %u camera samples: %s",
			 q->n_hand, q->n_eye, timeoffset_reason_str((enum timeoffset_reason)r->latency.reason));
	else
		snprintf(r->message, sizeof r->message,
			 "latency estimation failed on %u tracker and %u camera samples: %s (move the endoscope with "
			 "varying rotation speed while collecting)",
			 q->n_hand, q->n_eye, ec_strerror(rc));
}

/* one job, in the worker thread (handover.h) */
static void run_job(void *ctx)
{
	struct calworker *w = ctx;
	struct calworker_result *r = &w->res;
	r->kind = w->req.kind;
	r->request_id = w->req.request_id;
	r->message[0] = 0;
	r->save_message[0] = 0;
	r->save_status = EC_ENOTFOUND;
	double t0 = now_ms();
	if (w->req.kind == CALWORKER_CALIBRATE)
		do_calibrate(w);
	else if (w->req.kind == CALWORKER_LATENCY)
		do_latency(w);
	else {
		r->status = EC_EARG;
		snprintf(r->message, sizeof r->message, "unknown job %d", (int)w->req.kind);
	}
	r->ms = now_ms() - t0;
}

/* under the hand-over's lock, as the result is posted: a cancel that came before the
 * save began is what the answer says */
static void finish_job(void *ctx, int cancelled)
{
	struct calworker_result *r = &((struct calworker *)ctx)->res;
	if (cancelled) {
		r->status = EC_ESTATE;
		snprintf(r->message, sizeof r->message, "cancelled (the job ran %.0f ms)", r->ms);
	}
}

int calworker_start(struct calworker *w)
{
	if (!w)
		return EC_EARG;
	const struct handover_job job = {.run = run_job, .finish = finish_job, .ctx = w};
	return handover_start(&w->ho, &job);
}

int calworker_fd(const struct calworker *w) { return w ? handover_fd(&w->ho) : -1; }

struct calworker_request *calworker_request(struct calworker *w)
{
	return w && handover_idle(&w->ho) ? &w->req : NULL;
}

int calworker_submit(struct calworker *w) { return w ? handover_submit(&w->ho) : EC_EARG; }

int calworker_cancel(struct calworker *w) { return w ? handover_cancel(&w->ho) : EC_EARG; }

int calworker_busy(struct calworker *w) { return w ? handover_busy(&w->ho) : 0; }

int calworker_take(struct calworker *w, struct calworker_result *out)
{
	if (!w || !out)
		return EC_EARG;
	return handover_take(&w->ho, out, &w->res, sizeof *out);
}

void calworker_stop(struct calworker *w)
{
	if (w)
		handover_stop(&w->ho);
}
