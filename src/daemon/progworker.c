/*
 * progworker.c — the progress worker (progworker.h): its estimate. The thread, its
 * states and the eventfd are handover.c's, as for the calibration worker.
 */
#include "endocal/progworker.h"
#include "endocal/ec.h"

#include <math.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static double cpu_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static void estimate(struct progworker *w)
{
	struct progworker_request *q = &w->req;
	struct progworker_result *r = &w->res;
	r->request_id = q->request_id;
	r->pairs = q->session.n;
	r->motions = 0;
	r->ready = 0;
	q->opt.cancel = &w->ho.cancel_flag;
	q->opt.rel.n_reps = 1;   /* the relative-motion measure is not judged: keep it minimal */
	q->opt.rel.n_motions = 1;
	r->status = calib_run(&q->session, &q->opt, &w->work, &w->work.report);
	if (r->status == EC_OK) {
		const struct calib_report *p = &w->work.report;
		r->motions = p->motions_candidate;
		r->X = p->X;
		if (accept_judge(p, &q->limits, NULL, &r->verdict) != EC_OK)
			r->status = EC_EARG;
		else
			r->ready = r->verdict.kind == ACCEPT_OK;
	}
	r->have_axes = guide_axes(&q->session, q->opt.theta_t_rad, &r->axes) == EC_OK;
}

/* the first thing the worker thread does: below the loop and the other workers (the
 * nice value is per thread on Linux) */
static void lower_priority(void *ctx)
{
	(void)ctx;
	setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), PROGWORKER_NICE);
}

/* one estimate, in the worker thread (handover.h) */
static void run_estimate(void *ctx)
{
	struct progworker *w = ctx;
	double t0 = now_ms(), c0 = cpu_ms();
	estimate(w);
	w->res.ms = now_ms() - t0;
	w->res.cpu_ms = cpu_ms() - c0;
}

int progworker_start(struct progworker *w)
{
	if (!w)
		return EC_EARG;
	const struct handover_job job = {.run = run_estimate, .thread_init = lower_priority, .ctx = w};
	return handover_start(&w->ho, &job);
}

int progworker_fd(const struct progworker *w) { return w ? handover_fd(&w->ho) : -1; }

struct progworker_request *progworker_request(struct progworker *w)
{
	return w && handover_idle(&w->ho) ? &w->req : NULL;
}

int progworker_submit(struct progworker *w) { return w ? handover_submit(&w->ho) : EC_EARG; }

int progworker_cancel(struct progworker *w) { return w ? handover_cancel(&w->ho) : EC_EARG; }

int progworker_take(struct progworker *w, struct progworker_result *out)
{
	if (!w || !out)
		return EC_EARG;
	return handover_take(&w->ho, out, &w->res, sizeof *out);
}

void progworker_stop(struct progworker *w)
{
	if (w)
		handover_stop(&w->ho);
}
