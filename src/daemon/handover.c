/*
 * handover.c — one job at a time between the loop and a worker thread (handover.h).
 * The worker thread sleeps on cv until a job is submitted or it is told to stop; it
 * runs the job without the lock (the loop only ever waits for mu for the few
 * instructions the other side holds it), then, under the lock, lets the job settle
 * (finish), marks the result posted and writes the eventfd.
 */
#include "endocal/handover.h"
#include "endocal/ec.h"

#include <stdint.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

static void *run(void *arg)
{
	struct handover *h = arg;
	if (h->job.thread_init)
		h->job.thread_init(h->job.ctx);
	pthread_mutex_lock(&h->mu);
	for (;;) {
		while (!h->stop && h->state != HANDOVER_RUNNING)
			pthread_cond_wait(&h->cv, &h->mu);
		if (h->stop)
			break;
		pthread_mutex_unlock(&h->mu);
		h->job.run(h->job.ctx);
		pthread_mutex_lock(&h->mu);
		if (h->job.finish)
			h->job.finish(h->job.ctx, h->cancelled && !h->committed);
		h->state = HANDOVER_DONE;
		uint64_t one = 1;
		if (write(h->efd, &one, sizeof one) != sizeof one) {
			/* only on counter overflow; the fd is readable anyway */
		}
	}
	pthread_mutex_unlock(&h->mu);
	return NULL;
}

int handover_start(struct handover *h, const struct handover_job *job)
{
	if (!h || !job || !job->run)
		return EC_EARG;
	h->started = h->stop = 0;
	h->state = HANDOVER_IDLE;
	h->cancelled = h->committed = 0;
	atomic_init(&h->cancel_flag, 0);
	h->job = *job;
	h->efd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
	if (h->efd < 0)
		return EC_ESYS;
	pthread_mutex_init(&h->mu, NULL);
	pthread_cond_init(&h->cv, NULL);
	if (pthread_create(&h->thread, NULL, run, h) != 0) {
		close(h->efd);
		h->efd = -1;
		return EC_ESYS;
	}
	h->started = 1;
	return EC_OK;
}

int handover_fd(const struct handover *h) { return h && h->started ? h->efd : -1; }

static int state_is(struct handover *h, int state)
{
	if (!h || !h->started)
		return 0;
	pthread_mutex_lock(&h->mu);
	int is = h->state == state;
	pthread_mutex_unlock(&h->mu);
	return is;
}

int handover_idle(struct handover *h) { return state_is(h, HANDOVER_IDLE); }

int handover_busy(struct handover *h) { return state_is(h, HANDOVER_RUNNING); }

int handover_submit(struct handover *h)
{
	if (!h || !h->started)
		return EC_EARG;
	pthread_mutex_lock(&h->mu);
	if (h->state != HANDOVER_IDLE) {
		pthread_mutex_unlock(&h->mu);
		return EC_ESTATE;
	}
	h->state = HANDOVER_RUNNING;
	h->cancelled = 0;
	atomic_store(&h->cancel_flag, 0);
	h->committed = 0;
	pthread_cond_signal(&h->cv);
	pthread_mutex_unlock(&h->mu);
	return EC_OK;
}

/* with mu held */
static int cancel_locked(struct handover *h)
{
	if (h->state != HANDOVER_RUNNING || h->committed)
		return EC_ESTATE;
	h->cancelled = 1;
	atomic_store(&h->cancel_flag, 1);
	return EC_OK;
}

int handover_cancel(struct handover *h)
{
	if (!h || !h->started)
		return EC_EARG;
	pthread_mutex_lock(&h->mu);
	int rc = cancel_locked(h);
	pthread_mutex_unlock(&h->mu);
	return rc;
}

int handover_commit(struct handover *h)
{
	if (!h)
		return EC_EARG;
	pthread_mutex_lock(&h->mu);
	int rc = h->cancelled ? EC_ESTATE : EC_OK;
	if (rc == EC_OK)
		h->committed = 1;
	pthread_mutex_unlock(&h->mu);
	return rc;
}

int handover_take(struct handover *h, void *out, const void *res, size_t size)
{
	if (!h || !out || !res)
		return EC_EARG;
	if (!h->started)
		return EC_EAGAIN;
	pthread_mutex_lock(&h->mu);
	if (h->state != HANDOVER_DONE) {
		pthread_mutex_unlock(&h->mu);
		return EC_EAGAIN;
	}
	memcpy(out, res, size);
	h->state = HANDOVER_IDLE;
	uint64_t v;
	if (read(h->efd, &v, sizeof v) < 0) {
		/* EAGAIN: nothing to clear */
	}
	pthread_mutex_unlock(&h->mu);
	return EC_OK;
}

void handover_stop(struct handover *h)
{
	if (!h || !h->started)
		return;
	pthread_mutex_lock(&h->mu);
	h->stop = 1;
	cancel_locked(h);
	pthread_cond_signal(&h->cv);
	pthread_mutex_unlock(&h->mu);
	pthread_join(h->thread, NULL);
	close(h->efd);
	h->efd = -1;
	h->started = 0;
}
