/*
 * daemon_cmd.c — endocald's commands and their answers: every ENDOCAL_COMMAND gets
 * exactly one answer on ENDOCAL_RESULT with its request id (a calibration's or a latency
 * estimate's when its worker job ends); the calibration in force is kept in d->last and
 * republished on request. Runs in the loop thread: nothing here blocks or allocates.
 */
#include "daemon_internal.h"

#include "endocal/calstore.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

/* the bus_command_flag bits cmd_calibrate acts on; others are refused (EC_EARG) */
#define CALIBRATE_FLAGS_KNOWN (BUS_FLAG_ESTIMATE_OFFSET | BUS_FLAG_FORCE)

/* ---- publishing ---- */

static void publish_result(struct daemon *d, const struct bus_result *r)
{
	if (bus_publish_result(&d->bus, BUS_CH_RESULT, r) != EC_OK)
		d->count.publish_errors++;
}

/* Fills d->answer: a result without a calibration, with status and message. */
static struct bus_result *answer_fill(struct daemon *d, int64_t request_id, int verb, int status, const char *fmt,
				      va_list ap)
{
	struct bus_result *r = &d->answer;
	memset(r, 0, sizeof *r);
	r->utime = bus_utime_now();
	r->request_id = request_id;
	r->verb = verb;
	r->status = status;
	bus_strcpy(r->status_name, BUS_ID_LEN, ec_name(status));
	vsnprintf(r->message, sizeof r->message, fmt, ap);
	r->latency_ns = d->sync.cfg.latency_ns;
	r->pairs_used = (int32_t)d->collection.n;
	return r;
}

static void answer_send(struct daemon *d)
{
	d->count.commands++;
	if (d->answer.status != EC_OK)
		d->count.commands_bad++;
	publish_result(d, &d->answer);
}

static void answer(struct daemon *d, int64_t request_id, int verb, int status, const char *fmt, ...)
	__attribute__((format(printf, 5, 6)));
static void answer(struct daemon *d, int64_t request_id, int verb, int status, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	answer_fill(d, request_id, verb, status, fmt, ap);
	va_end(ap);
	answer_send(d);
}

void daemon_answer(struct daemon *d, int64_t request_id, int verb, int status, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	answer_fill(d, request_id, verb, status, fmt, ap);
	va_end(ap);
	answer_send(d);
}

/* answer() with the latency field set to latency_ns (an estimate) */
static void answer_latency(struct daemon *d, int64_t request_id, int64_t latency_ns, const char *fmt, ...)
	__attribute__((format(printf, 4, 5)));
static void answer_latency(struct daemon *d, int64_t request_id, int64_t latency_ns, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	answer_fill(d, request_id, BUS_CMD_ESTIMATE_LATENCY, EC_OK, fmt, ap);
	va_end(ap);
	d->answer.latency_ns = latency_ns;
	answer_send(d);
}

static void add_metric(struct bus_result *r, const char *name, double v)
{
	if (r->n_metrics >= BUS_MAX_METRICS || !isfinite(v))
		return;
	bus_strcpy(r->metric_name[r->n_metrics], BUS_ID_LEN, name);
	r->metric_value[r->n_metrics] = v;
	r->n_metrics++;
}

/* The calibration as a result message (from a record: saved file or fresh job). */
static void result_of_record(struct bus_result *r, const struct calstore_record *c)
{
	memset(r, 0, sizeof *r);
	r->has_x = 1;
	r->X = c->X;
	r->calib_utime = c->utime;
	bus_strcpy(r->method, BUS_ID_LEN, c->method);
	bus_strcpy(r->tool_id, BUS_ID_LEN, c->tool_id);
	bus_strcpy(r->camera_id, BUS_ID_LEN, c->camera_id);
	r->pairs_used = (int32_t)c->pairs_used;
	r->motions_total = (int32_t)c->motions_total;
	r->motions_used = (int32_t)c->motions_used;
	r->rot_rms_deg = c->quality.rot_rms_deg;
	r->trans_rms_mm = c->quality.trans_rms_mm;
	r->calib_ms = c->quality.calib_ms;
	r->latency_ns = c->latency_ns;
	add_metric(r, "g_rot_rms_deg", c->quality.g_rot_rms_deg);
	add_metric(r, "g_trans_rms_mm", c->quality.g_trans_rms_mm);
	add_metric(r, "rel_trans_pct", c->quality.rel_trans_pct);
	add_metric(r, "rel_quat_norm", c->quality.rel_quat_norm);
	add_metric(r, "cond", c->quality.cond);
	add_metric(r, "forced", c->forced);
}

/* ---- commands ---- */

static const char *verb_name(int verb)
{
	switch (verb) {
	case BUS_CMD_START_COLLECT: return "start collection";
	case BUS_CMD_STOP_COLLECT: return "stop collection";
	case BUS_CMD_CALIBRATE: return "calibrate";
	case BUS_CMD_CANCEL: return "cancel";
	case BUS_CMD_CLEAR: return "clear";
	case BUS_CMD_GET_RESULT: return "get result";
	case BUS_CMD_ESTIMATE_LATENCY: return "estimate latency";
	case BUS_CMD_RECHECK: return "recheck";
	}
	return "?";
}

static void cmd_calibrate(struct daemon *d, const struct bus_command *c)
{
	if (d->collection.n < MIN_PAIRS_TO_CALIBRATE) {
		answer(d, c->request_id, c->verb, EC_ESTATE, "calibrate: %u pairs collected, at least %d needed",
		       d->collection.n, MIN_PAIRS_TO_CALIBRATE);
		return;
	}
	struct calworker_request *q = calworker_request(&d->cal);
	if (!q) {
		answer(d, c->request_id, c->verb, EC_ESTATE, "calibrate: the worker is busy with request %lld",
		       (long long)d->job_request_id);
		return;
	}
	if (c->flags & ~CALIBRATE_FLAGS_KNOWN) {
		answer(d, c->request_id, c->verb, EC_EARG, "calibrate: flags 0x%x not understood by this daemon",
		       (unsigned)(c->flags & ~CALIBRATE_FLAGS_KNOWN));
		return;
	}
	calib_options_default(&q->opt);
	const char *sel = c->selection[0] ? c->selection : d->cfg.calib_selection;
	enum calib_select s;
	if (calib_select_parse(sel, &s) != EC_OK) {
		answer(d, c->request_id, c->verb, EC_EARG, "calibrate: unknown selection '%s' (vq, temporal, all)", sel);
		return;
	}
	q->opt.select = s;
	uint32_t n_motions = c->n_motions > 0 ? (uint32_t)c->n_motions : d->cfg.calib_n_motions;
	if (c->n_motions < 0 || n_motions < 2 || n_motions > VQ_MAX_CODEBOOK) {
		answer(d, c->request_id, c->verb, EC_EARG, "calibrate: n_motions %d outside [2, %d]", (int)c->n_motions,
		       VQ_MAX_CODEBOOK);
		return;
	}
	q->opt.vq.codebook_size = n_motions;
	double theta = c->theta_t_deg != 0 ? c->theta_t_deg : d->cfg.calib_theta_t_deg;
	if (!isfinite(theta) || theta < 0 || theta >= 90) {
		answer(d, c->request_id, c->verb, EC_EARG, "calibrate: theta_t_deg %g outside [0, 90)", theta);
		return;
	}
	q->opt.theta_t_rad = theta * M_PI / 180.0;
	q->kind = CALWORKER_CALIBRATE;
	q->request_id = c->request_id;
	q->session.n = d->collection.n;
	memcpy(q->session.pair, d->collection.pair, d->collection.n * sizeof d->collection.pair[0]);
	bus_strcpy(q->state_dir, sizeof q->state_dir, d->cfg.state_dir);
	bus_strcpy(q->tool_id, sizeof q->tool_id, d->tool_name[d->cfg.marker_tool]);
	bus_strcpy(q->camera_id, sizeof q->camera_id, d->cfg.camera_id);
	q->latency_ns = d->sync.cfg.latency_ns;
	q->estimate_offset = (c->flags & BUS_FLAG_ESTIMATE_OFFSET) != 0;
	if (q->estimate_offset) {
		/* the raw logs, as for the latency: the offset is estimated with X */
		if (d->n_eye < 30 || d->n_hand < 60) {
			answer(d, c->request_id, c->verb, EC_ESTATE,
			       "calibrate --estimate-offset: %u camera and %u tracker samples logged; collect a few seconds "
			       "of motion first",
			       d->n_eye, d->n_hand);
			return;
		}
		q->sync = d->sync.cfg;
		q->n_hand = d->n_hand;
		q->n_eye = d->n_eye;
		memcpy(q->hand, d->hand_log, d->n_hand * sizeof d->hand_log[0]);
		memcpy(q->eye, d->eye_log, d->n_eye * sizeof d->eye_log[0]);
	}
	q->limits = (struct accept_limits){d->cfg.calib_accept_rot_deg, d->cfg.calib_accept_trans_mm,
					   d->cfg.calib_accept_g_spread_mm};
	q->force = (c->flags & BUS_FLAG_FORCE) != 0;
	if (calworker_submit(&d->cal) != EC_OK) {
		answer(d, c->request_id, c->verb, EC_ESTATE, "calibrate: the worker refused the job");
		return;
	}
	d->job_request_id = c->request_id;
	d->job_verb = c->verb;
	d->calib_state = BUS_CAL_RUNNING;
	progworker_cancel(&d->prog);   /* the two cores to the calibration */
	set_text(d->calib_message, sizeof d->calib_message, "calibrating on %u pairs (%s, %u motions%s)",
		 d->collection.n, calib_select_name(s), n_motions, q->force ? ", forced" : "");
	daemon_log(d, "endocald: %s", d->calib_message);
	/* answered when the job ends */
}

static void cmd_latency(struct daemon *d, const struct bus_command *c)
{
	struct calworker_request *q = calworker_request(&d->cal);
	if (!q) {
		answer(d, c->request_id, c->verb, EC_ESTATE, "estimate latency: the worker is busy with request %lld",
		       (long long)d->job_request_id);
		return;
	}
	if (d->n_eye < 30 || d->n_hand < 60) {
		answer(d, c->request_id, c->verb, EC_ESTATE,
		       "estimate latency: %u camera and %u tracker samples logged; collect a few seconds of motion first",
		       d->n_eye, d->n_hand);
		return;
	}
	q->kind = CALWORKER_LATENCY;
	q->request_id = c->request_id;
	q->sync = d->sync.cfg;
	q->lat_opt = (struct sync_latency_opts){0, 0, 0};
	q->n_hand = d->n_hand;
	q->n_eye = d->n_eye;
	memcpy(q->hand, d->hand_log, d->n_hand * sizeof d->hand_log[0]);
	memcpy(q->eye, d->eye_log, d->n_eye * sizeof d->eye_log[0]);
	if (calworker_submit(&d->cal) != EC_OK) {
		answer(d, c->request_id, c->verb, EC_ESTATE, "estimate latency: the worker refused the job");
		return;
	}
	d->job_request_id = c->request_id;
	d->job_verb = c->verb;
	d->job_apply_latency = c->apply_latency;
}

void daemon_on_command(void *ctx, int status, const void *msg)
{
	struct daemon *d = ctx;
	const struct bus_command *c = msg;
	if (status != EC_OK) {
		answer(d, c->request_id, c->verb, EC_EPROTO, "malformed command: not decoded as endocal.command: %s",
		       d->bus.decode_error);
		return;
	}
	daemon_log(d, "endocald: command %lld: %s", (long long)c->request_id, verb_name(c->verb));
	switch (c->verb) {
	case BUS_CMD_START_COLLECT:
		if (!d->collecting) {
			d->collecting = 1;
			d->last_collect_ns = INT64_MIN;
			daemon_progress_start(d, c->request_id, daemon_mono_ns());
		}
		if (d->calib_state != BUS_CAL_RUNNING)
			d->calib_state = BUS_CAL_COLLECTING;
		set_text(d->calib_message, sizeof d->calib_message, "collecting (%u pairs so far)", d->collection.n);
		answer(d, c->request_id, c->verb, EC_OK, "collecting; %u pairs so far, capacity %u", d->collection.n,
		       d->cfg.collect_max_pairs);
		daemon_log(d, "endocald: collection started (%u pairs so far)", d->collection.n);
		return;
	case BUS_CMD_STOP_COLLECT:
		daemon_collection_stop(d, NULL);
		answer(d, c->request_id, c->verb, EC_OK, "collection stopped: %u pairs", d->collection.n);
		return;
	case BUS_CMD_CLEAR:
		daemon_collection_clear(d);
		set_text(d->calib_message, sizeof d->calib_message, "collection cleared%s",
			 d->collecting ? "; still collecting" : "");
		answer(d, c->request_id, c->verb, EC_OK, "%s", d->calib_message);
		return;
	case BUS_CMD_CALIBRATE:
		cmd_calibrate(d, c);
		return;
	case BUS_CMD_ESTIMATE_LATENCY:
		cmd_latency(d, c);
		return;
	case BUS_CMD_CANCEL:
		if (calworker_cancel(&d->cal) == EC_OK)
			answer(d, c->request_id, c->verb, EC_OK,
			       "request %lld cancelled: the calibration stops within milliseconds and nothing is saved",
			       (long long)d->job_request_id);
		else
			answer(d, c->request_id, c->verb, EC_ESTATE,
			       "cancel: nothing is running (or its result is already being saved)");
		return;
	case BUS_CMD_RECHECK:
		daemon_check_recheck(d, c->request_id, c->verb, daemon_mono_ns());
		return;
	case BUS_CMD_GET_RESULT:
		if (!d->have_result) {
			answer(d, c->request_id, c->verb, EC_ENOTFOUND, "no calibration yet (nothing saved in %s)",
			       d->cfg.state_dir);
			return;
		}
		d->answer = d->last;
		d->answer.utime = bus_utime_now();
		d->answer.request_id = c->request_id;
		d->answer.verb = c->verb;
		d->count.commands++;
		publish_result(d, &d->answer);
		return;
	}
	answer(d, c->request_id, c->verb, EC_EARG, "unknown verb %d (1..8)", c->verb);
}

/* ---- worker results ---- */

void daemon_handle_job(struct daemon *d)
{
	struct calworker_result *r = &d->job_result;
	if (calworker_take(&d->cal, r) != EC_OK)
		return;
	if (r->kind == CALWORKER_LATENCY) {
		if (r->status != EC_OK) {
			answer(d, r->request_id, BUS_CMD_ESTIMATE_LATENCY, r->status, "%s", r->message);
			return;
		}
		uint32_t repaired = 0;
		if (d->job_apply_latency) {
			struct sync_config sc = d->sync.cfg;
			sc.latency_ns = r->latency.latency_ns;
			if (sync_set_config(&d->sync, &sc) == EC_OK) {
				d->cfg.latency_ms = (double)sc.latency_ns * 1e-6;
				repaired = daemon_repair_collection(d);
			}
		}
		answer_latency(d, r->request_id, r->latency.latency_ns, "%s%s", r->message,
			       d->job_apply_latency ? "; applied, collection re-paired" : "; not applied");
		if (d->job_apply_latency)
			daemon_log(d, "endocald: latency set to %.2f ms, %u pairs re-paired", (double)r->latency.latency_ns * 1e-6,
			      repaired);
		return;
	}
	if (r->status == EC_EQUALITY) {
		/* below the acceptance limits: not saved, not announced; the calibration in
		 * force (d->last) stays */
		set_text(d->calib_message, sizeof d->calib_message, "%.160s%s", r->message,
			 d->have_result ? "; the previous calibration stays in force" : "");
		d->calib_state = BUS_CAL_FAILED;
		daemon_log(d, "endocald: %s", d->calib_message);
		struct bus_result *m = &d->answer;
		memset(m, 0, sizeof *m);
		m->utime = bus_utime_now();
		m->request_id = r->request_id;
		m->verb = BUS_CMD_CALIBRATE;
		m->status = EC_EQUALITY;
		bus_strcpy(m->status_name, BUS_ID_LEN, ec_name(EC_EQUALITY));
		bus_strcpy(m->message, sizeof m->message, r->message);
		m->latency_ns = d->sync.cfg.latency_ns;
		m->pairs_used = (int32_t)r->report.frames;
		m->motions_total = (int32_t)r->report.build.kept;
		m->motions_used = (int32_t)r->report.motions_used;
		m->calib_ms = r->report.total_ms;
		add_metric(m, "predicted_rot_err_deg", r->verdict.rot_deg);
		add_metric(m, "predicted_trans_err_mm", r->verdict.trans_mm);
		add_metric(m, "g_trans_rms_mm", r->verdict.g_spread_mm);
		add_metric(m, "accept_rot_deg", r->verdict.limits.rot_deg);
		add_metric(m, "accept_trans_mm", r->verdict.limits.trans_mm);
		add_metric(m, "accept_g_spread_mm", r->verdict.limits.g_spread_mm);
		answer_send(d);
		return;
	}
	if (r->status != EC_OK) {
		d->calib_state = BUS_CAL_FAILED;
		bus_strcpy(d->calib_message, sizeof d->calib_message, r->message);
		daemon_log(d, "endocald: %s", r->message);
		answer(d, r->request_id, BUS_CMD_CALIBRATE, r->status, "%s", r->message);
		return;
	}
	struct bus_result *m = &d->answer;
	result_of_record(m, &r->record);
	m->utime = bus_utime_now();
	m->request_id = r->request_id;
	m->verb = BUS_CMD_CALIBRATE;
	m->calib_ms = r->report.total_ms;
	add_metric(m, "inliers", r->report.he.inliers);
	add_metric(m, "motions_candidate", r->report.motions_candidate);
	add_metric(m, "gate_kept", r->report.gated ? r->report.gate.kept : NAN);
	add_metric(m, "job_ms", r->ms);
	add_metric(m, "predicted_rot_err_deg", r->verdict.rot_deg);
	add_metric(m, "predicted_trans_err_mm", r->verdict.trans_mm);
	if (r->save_status == EC_OK) {
		m->status = EC_OK;
		/* save_message is "saved", or says what of the rest (the report page) failed */
		int extra = strcmp(r->save_message, "saved") != 0;
		set_text(m->message, sizeof m->message, "%s; saved in %s/%s%s%s", r->message, d->cfg.state_dir,
			 CALSTORE_FILE, extra ? "; " : "", extra ? r->save_message : "");
		d->calib_state = BUS_CAL_DONE;
	} else {
		m->status = EC_ESYS;
		set_text(m->message, sizeof m->message, "%s; NOT SAVED: %s", r->message, r->save_message);
		d->calib_state = BUS_CAL_FAILED;
	}
	bus_strcpy(m->status_name, BUS_ID_LEN, ec_name(m->status));
	bus_strcpy(d->calib_message, sizeof d->calib_message, m->message);
	daemon_log(d, "endocald: %s", m->message);
	d->last = *m;
	d->have_result = 1;
	daemon_check_set(d, r->record.X, r->record.have_G, r->record.G);
	d->count.commands++;
	publish_result(d, m);
}

void daemon_load_last_result(struct daemon *d)
{
	struct calstore_record rec;
	struct calstore_error err;
	int rc = calstore_load(d->cfg.state_dir, CALSTORE_CURRENT, &rec, &err);
	if (rc == EC_ENOTFOUND) {
		daemon_log(d, "endocald: no saved calibration in %s", d->cfg.state_dir);
		set_text(d->calib_message, sizeof d->calib_message, "no calibration yet");
		return;
	}
	if (rc != EC_OK) {
		/* an unreadable result is not replaced by an older one behind the user's back */
		daemon_log(d, "endocald: saved calibration NOT loaded: %s (the previous one is in %s/%s)", err.msg,
		      d->cfg.state_dir, CALSTORE_BACKUP);
		set_text(d->calib_message, sizeof d->calib_message, "saved calibration invalid: %.200s", err.msg);
		d->calib_state = BUS_CAL_FAILED;
		return;
	}
	result_of_record(&d->last, &rec);
	d->last.status = EC_OK;
	bus_strcpy(d->last.status_name, BUS_ID_LEN, ec_name(EC_OK));
	set_text(d->last.message, sizeof d->last.message, "loaded from %s/%s (saved by endocal %s)%s%.120s",
		 d->cfg.state_dir, CALSTORE_FILE, rec.software_version,
		 rec.forced ? "; FORCED below the acceptance limits: " : "", rec.forced ? rec.forced_reasons : "");
	d->last.utime = bus_utime_now();
	d->have_result = 1;
	d->calib_state = BUS_CAL_DONE;
	daemon_check_set(d, rec.X, rec.have_G, rec.G);
	bus_strcpy(d->calib_message, sizeof d->calib_message, d->last.message);
	daemon_log(d, "endocald: calibration %s", d->last.message);
	publish_result(d, &d->last);
}
