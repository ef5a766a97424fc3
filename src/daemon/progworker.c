/*
 * progworker.c — the progress worker thread (progworker.h). States under mu as in
 * calworker.c: 0 idle, 1 submitted or running, 2 done.
 */
#include "endocal/progworker.h"
#include "endocal/ec.h"

#include <math.h>
#include <string.h>
#include <sys/eventfd.h>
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
	q->opt.cancel = &w->cancel_flag;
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

static void *run(void *arg)
{
	struct progworker *w = arg;
	/* below the loop and the other workers (per thread on Linux) */
	setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), PROGWORKER_NICE);
	pthread_mutex_lock(&w->mu);
	for (;;) {
		while (!w->stop && w->state != 1)
			pthread_cond_wait(&w->cv, &w->mu);
		if (w->stop)
			break;
		pthread_mutex_unlock(&w->mu);
		double t0 = now_ms(), c0 = cpu_ms();
		estimate(w);
		w->res.ms = now_ms() - t0;
		w->res.cpu_ms = cpu_ms() - c0;
		pthread_mutex_lock(&w->mu);
		w->state = 2;
		uint64_t one = 1;
		if (write(w->efd, &one, sizeof one) != sizeof one) {
			/* only on counter overflow; the fd is readable anyway */
		}
	}
	pthread_mutex_unlock(&w->mu);
	return NULL;
}

int progworker_start(struct progworker *w)
{
	if (!w)
		return EC_EARG;
	w->started = w->stop = w->state = 0;
	atomic_init(&w->cancel_flag, 0);
	w->efd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
	if (w->efd < 0)
		return EC_ESYS;
	pthread_mutex_init(&w->mu, NULL);
	pthread_cond_init(&w->cv, NULL);
	if (pthread_create(&w->thread, NULL, run, w) != 0) {
		close(w->efd);
		w->efd = -1;
		return EC_ESYS;
	}
	w->started = 1;
	return EC_OK;
}

int progworker_fd(const struct progworker *w) { return w && w->started ? w->efd : -1; }

struct progworker_request *progworker_request(struct progworker *w)
{
	if (!w || !w->started)
		return NULL;
	pthread_mutex_lock(&w->mu);
	int idle = w->state == 0;
	pthread_mutex_unlock(&w->mu);
	return idle ? &w->req : NULL;
}

int progworker_submit(struct progworker *w)
{
	if (!w || !w->started)
		return EC_EARG;
	pthread_mutex_lock(&w->mu);
	if (w->state != 0) {
		pthread_mutex_unlock(&w->mu);
		return EC_ESTATE;
	}
	w->state = 1;
	atomic_store(&w->cancel_flag, 0);
	pthread_cond_signal(&w->cv);
	pthread_mutex_unlock(&w->mu);
	return EC_OK;
}

int progworker_cancel(struct progworker *w)
{
	if (!w || !w->started)
		return EC_EARG;
	pthread_mutex_lock(&w->mu);
	int rc = w->state == 1 ? EC_OK : EC_ESTATE;
	if (rc == EC_OK)
		atomic_store(&w->cancel_flag, 1);
	pthread_mutex_unlock(&w->mu);
	return rc;
}

int progworker_take(struct progworker *w, struct progworker_result *out)
{
	if (!w || !out)
		return EC_EARG;
	if (!w->started)
		return EC_EAGAIN;
	pthread_mutex_lock(&w->mu);
	if (w->state != 2) {
		pthread_mutex_unlock(&w->mu);
		return EC_EAGAIN;
	}
	*out = w->res;
	w->state = 0;
	uint64_t v;
	if (read(w->efd, &v, sizeof v) < 0) {
		/* EAGAIN: nothing to clear */
	}
	pthread_mutex_unlock(&w->mu);
	return EC_OK;
}

void progworker_stop(struct progworker *w)
{
	if (!w || !w->started)
		return;
	pthread_mutex_lock(&w->mu);
	w->stop = 1;
	atomic_store(&w->cancel_flag, 1);
	pthread_cond_signal(&w->cv);
	pthread_mutex_unlock(&w->mu);
	pthread_join(w->thread, NULL);
	close(w->efd);
	w->efd = -1;
	w->started = 0;
}
