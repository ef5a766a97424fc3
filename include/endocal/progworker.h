/*
 * progworker.h — the daemon's progress worker: one thread that estimates the
 * calibration on the pairs collected so far (ENDOCAL_PROGRESS, about once a second),
 * apart from the calibration worker so that a calibrate request is never kept
 * waiting by an estimate, and apart from the loop so that pairing never is.
 *
 * The estimate is the calibration itself: calib_run with the daemon's options (the
 * same pipeline as `calibrate`, so whatever makes it faster makes the progress
 * cheaper), without the relative-motion quality measure (metrics_relative: the gate
 * does not use it; the G spread is computed), then the acceptance verdict (accept.h)
 * and the axis figures (guide.h). A session on which calib_run fails (fewer than 3
 * pairs, degenerate motions) still gets its axis figures: the advice is what matters
 * then.
 *
 * Hand-over as in calworker.h, through the same module (handover.h): the loop fills
 * the request buffer in place when the worker is idle (progworker_request), submits
 * it, and copies the result out when the eventfd is readable. One estimate at a time: the loop does not queue them (an
 * estimate that takes longer than the period lowers the rate instead).
 * progworker_cancel stops a running estimate at calib_run's next check (the daemon
 * does so when a calibration is requested, so the two do not share the two cores).
 * The thread runs at nice PROGWORKER_NICE (an estimate yields to the loop, the vision
 * and the calibration workers).
 *
 * Memory: struct progworker holds a calib_work of its own (calib.h: tens of MiB): keep
 * it in static storage. Nothing is allocated after start.
 */
#ifndef ENDOCAL_PROGWORKER_H
#define ENDOCAL_PROGWORKER_H

#include <stdint.h>

#include "endocal/accept.h"
#include "endocal/calib.h"
#include "endocal/guide.h"
#include "endocal/handover.h"
#include "endocal/motion.h"

#define PROGWORKER_NICE 10

struct progworker_request {
	int64_t request_id;            /* the collection's (echoed) */
	struct calib_options opt;      /* the daemon's calibration options (cancel and quality
					  are set by the worker) */
	struct accept_limits limits;
	struct ec_session session;     /* the pairs so far, copied from the collection */
};

struct progworker_result {
	int64_t request_id;
	int status;                    /* calib_run's: EC_OK, EC_ENUMERIC (too few pairs or
					  degenerate), EC_ESTATE (cancelled), ... */
	uint32_t pairs, motions;       /* pairs given; motions after pre-selection and gate (0
					  unless status is EC_OK) */
	struct accept_verdict verdict; /* meaningful when status is EC_OK */
	struct ec_pose X;              /* the estimate, when status is EC_OK */
	int ready;                     /* status EC_OK and verdict ACCEPT_OK */
	int have_axes;                 /* guide_axes succeeded */
	struct guide_axes axes;
	double ms;                     /* wall time of the estimate */
	double cpu_ms;                 /* CPU time of the worker thread for it */
};

struct progworker {
	struct handover ho;            /* the thread and whose req and res are (handover.h) */
	struct progworker_request req;
	struct progworker_result res;
	struct calib_work work;
};

/* Starts the thread. Returns EC_OK, EC_EARG (NULL), EC_ESYS (eventfd or thread). */
int progworker_start(struct progworker *w);
/* The eventfd to poll (POLLIN: a result waits); -1 when not started. */
int progworker_fd(const struct progworker *w);
/* The request buffer when idle, else NULL. */
struct progworker_request *progworker_request(struct progworker *w);
/* Starts the estimate in the request buffer. Returns EC_OK, EC_ESTATE (not idle), EC_EARG. */
int progworker_submit(struct progworker *w);
/* Stops the running estimate soon (its result comes with EC_ESTATE). Returns EC_OK, or
 * EC_ESTATE when nothing runs, EC_EARG. */
int progworker_cancel(struct progworker *w);
/* Copies the result out and makes the worker idle. Returns EC_OK, EC_EAGAIN, EC_EARG. */
int progworker_take(struct progworker *w, struct progworker_result *out);
/* Cancels what runs, stops and joins. Safe when never started. */
void progworker_stop(struct progworker *w);

#endif
