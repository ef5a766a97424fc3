/*
 * handover.h — one job at a time handed from the daemon's loop to a worker thread, and
 * its result handed back: the part the calibration worker (calworker.h) and the
 * progress worker (progworker.h) share. The worker owns its request and result buffers;
 * this module owns the thread, the lock and the state that says whose they are.
 *
 * States under mu:
 *   HANDOVER_IDLE     the loop may fill the request (handover_idle says so)
 *   HANDOVER_RUNNING  submitted or running: the worker thread owns request and result
 *   HANDOVER_DONE     the result is posted: the loop's to copy out (handover_take)
 * The eventfd is written once per posted result (POLLIN: a result waits) and read back
 * to zero by handover_take, so the loop polls it with its other descriptors and never
 * blocks on the worker.
 *
 * Cancellation: handover_cancel sets `cancelled` and the atomic `cancel_flag` (give its
 * address to what runs long, e.g. calib_options.cancel, which checks it at its own
 * points); it is refused once the job committed (handover_commit: "too late, the result
 * is being saved"). The job's finish hook learns under the lock, as its result is
 * posted, whether the job was cancelled before it committed, so an answer and the
 * cancel that raced it cannot disagree.
 *
 * Clock: none here (the jobs time themselves). Memory: nothing is allocated; the struct
 * lives in the caller's (static) storage inside the worker's own struct. Threads: every
 * function but handover_commit is the loop's (one thread); handover_commit and
 * handover_cancelled are the job's.
 */
#ifndef ENDOCAL_HANDOVER_H
#define ENDOCAL_HANDOVER_H

#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>

enum handover_state { HANDOVER_IDLE = 0, HANDOVER_RUNNING = 1, HANDOVER_DONE = 2 };

struct handover_job {
	/* the job: in the worker thread, without the lock; reads the request, writes the result */
	void (*run)(void *ctx);
	/* optional: under the lock, after run and before the result is posted; cancelled is
	 * 1 when handover_cancel (or handover_stop) came before any handover_commit */
	void (*finish)(void *ctx, int cancelled);
	/* optional: the first thing the worker thread does (its priority, its name) */
	void (*thread_init)(void *ctx);
	void *ctx;
};

struct handover {
	pthread_t thread;
	pthread_mutex_t mu;
	pthread_cond_t cv;
	int efd;
	int started, stop;
	int state;                     /* enum handover_state */
	int cancelled;                 /* the running job was cancelled (until the next submit) */
	int committed;                 /* the running job passed handover_commit */
	atomic_int cancel_flag;        /* set with cancelled and by stop; cleared by submit */
	struct handover_job job;
};

/* Starts the worker thread for job (copied). Returns EC_OK, EC_EARG (h, job or job->run
 * NULL), EC_ESYS (eventfd or thread). */
int handover_start(struct handover *h, const struct handover_job *job);

/* The eventfd to poll (POLLIN: a result waits); -1 when not started. */
int handover_fd(const struct handover *h);

/* 1 when started and idle (the loop may fill the request), else 0. */
int handover_idle(struct handover *h);

/* Hands the filled request to the thread; clears cancelled, committed and cancel_flag.
 * Returns EC_OK, EC_ESTATE (not idle), EC_EARG (NULL or not started). */
int handover_submit(struct handover *h);

/* Marks the running job cancelled and sets cancel_flag. Returns EC_OK, EC_ESTATE
 * (nothing submitted or running, or it committed), EC_EARG (NULL or not started). */
int handover_cancel(struct handover *h);

/* 1 while a job is submitted or running (its result not posted), else 0. */
int handover_busy(struct handover *h);

/* From the job: the point past which a cancel is refused. Returns EC_OK (committed:
 * handover_cancel answers EC_ESTATE from now on), or EC_ESTATE when the job was
 * cancelled already (it stays cancelled; nothing is committed), EC_EARG. */
int handover_commit(struct handover *h);

/* Copies size bytes of the posted result res to out, under the lock, and makes the
 * worker idle. Returns EC_OK, EC_EAGAIN (no result posted, or not started), EC_EARG
 * (h, out or res NULL). out untouched unless EC_OK. */
int handover_take(struct handover *h, void *out, const void *res, size_t size);

/* Stops and joins the thread. A running job is cancelled first (as by handover_cancel,
 * unless it committed), so the join waits for the job's next cancel check, not its end;
 * a job submitted but not started never runs. A posted result is left untaken. Safe
 * when never started. */
void handover_stop(struct handover *h);

#endif
