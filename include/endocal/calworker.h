/*
 * calworker.h — the daemon's calibration worker: one thread that runs the heavy,
 * non-real-time jobs off the loop, while tracking and publishing go on:
 *   CALWORKER_CALIBRATE  the pairs written to STATE_DIR/session.csv (for `endocal
 *                        calibrate FILE` offline), calib_run (motions, gate, selection,
 *                        CGA solve, quality) on that copy of the collected pairs, then
 *                        calstore_save of the result (the fsyncs happen here, never in
 *                        the loop);
 *   CALWORKER_LATENCY    sync_estimate_latency on copies of the raw tracker and camera
 *                        streams of the collection.
 *
 * Hand-over without copies in between: when the worker is idle the loop fills the
 * request buffer (calworker_request) in place and calls calworker_submit; the worker
 * owns the request until it posts the result; the loop is woken through the eventfd
 * and copies the result out with calworker_take. One job at a time. The thread and
 * this hand-over are handover.h's (shared with the progress worker).
 *
 * Cancel: calworker_cancel marks the job and sets the cancel flag that the worker
 * hands to calib_run (calib_options.cancel, whatever the request's opt.cancel was),
 * so a running calibration stops at its next check (calib.h: between stages, every
 * Lloyd iteration of the VQ training, every 4096 motions of the solve; the longest
 * stretch without a check is the gate or the motion build of 1024 pairs, under 50 ms
 * measured) instead of running to its end (1024 pairs, 1024 motions, theta_t near 0:
 * 5.5 s on the 2-core build machine). The result is reported as cancelled (status
 * EC_ESTATE) and, for a calibration, not saved. Once a calibration's result is being
 * saved a cancel is refused (EC_ESTATE): the file and the announced result never
 * disagree. The latency job is not interrupted (it is short); its result is only
 * reported as cancelled.
 *
 * Memory: struct calworker holds the calib_work of calib.h (tens of MiB): keep it in
 * static storage. calib_run and calstore_save allocate nothing after start (CGA path:
 * see calib.h); writing session.csv goes through stdio, which does (the worker is not
 * the real-time loop).
 */
#ifndef ENDOCAL_CALWORKER_H
#define ENDOCAL_CALWORKER_H

#include <stdint.h>

#include "endocal/accept.h"
#include "endocal/calib.h"
#include "endocal/calstore.h"
#include "endocal/handover.h"
#include "endocal/motion.h"
#include "endocal/report.h"
#include "endocal/sync.h"
#include "endocal/timeoffset.h"

#define CALWORKER_LOG_HAND 16384   /* raw tracker samples kept for latency: 4.5 min at 60 Hz */
#define CALWORKER_LOG_EYE 8192     /* raw camera poses: 4.5 min at 30 Hz */
#define CALWORKER_MSG_LEN 640
#define CALWORKER_SESSION_FILE "session.csv"   /* the pairs of the last calibration, in state_dir */

enum calworker_kind { CALWORKER_CALIBRATE = 1, CALWORKER_LATENCY = 2 };

struct calworker_request {
	enum calworker_kind kind;
	int64_t request_id;
	/* CALIBRATE */
	struct calib_options opt;
	struct ec_session session;            /* the pairs, copied from the collection */
	char state_dir[CALSTORE_ID_LEN * 4];  /* where handeye.json is saved ("" = do not save) */
	char tool_id[CALSTORE_ID_LEN];
	char camera_id[CALSTORE_ID_LEN];
	int64_t latency_ns;                   /* latency the pairs were made with */
	int estimate_offset;                  /* 1: calibrate the raw logs below (hand, eye) with
						 the time offset estimated with X (timeoffset.h)
						 instead of the pairs; sync.max_gap_ns used */
	struct accept_limits limits;          /* the acceptance gate's (accept.h); a field left 0
						 takes accept.h's default */
	int force;                            /* 1: save even below the limits (recorded as forced) */
	/* LATENCY (and CALIBRATE with estimate_offset) */
	struct sync_config sync;              /* interpolation limits for the hand stream */
	struct sync_latency_opts lat_opt;
	uint32_t n_hand, n_eye;
	struct sync_sample hand[CALWORKER_LOG_HAND];
	struct sync_sample eye[CALWORKER_LOG_EYE];
};

struct calworker_result {
	enum calworker_kind kind;
	int64_t request_id;
	int status;                    /* EC_OK, the job's failure, EC_EQUALITY (below the acceptance
					  limits, not saved), or EC_ESTATE when cancelled */
	char message[CALWORKER_MSG_LEN];
	double ms;                     /* wall time of the job */
	/* CALIBRATE, status EC_OK */
	struct calib_report report;    /* also with EC_EQUALITY */
	struct accept_verdict verdict; /* also with EC_EQUALITY */
	struct calstore_record record; /* what was (or would have been) saved */
	int save_status;               /* calstore_save's return (EC_OK: saved) */
	char save_message[CALWORKER_MSG_LEN];
	/* LATENCY, status EC_OK */
	struct sync_latency latency;
	/* CALIBRATE with estimate_offset: the estimate (offset_ns used for the pairs) */
	int offset_estimated;
	struct timeoffset_calib offset;
};

struct calworker {
	struct handover ho;            /* the thread and whose req and res are (handover.h); its
					  cancel_flag is calib_run's, committed: the running
					  calibration is being saved, too late to cancel */
	struct calworker_request req;
	struct calworker_result res;
	struct calib_work work;
	struct timeoffset_work to_work;      /* the joint refinement's scratch */
	struct ec_session to_pairs;          /* the pairs made at the estimated offset */
	char report[REPORT_MAX_BYTES];   /* handeye-report.svg is formatted here (report.h) */
};

/* Starts the thread. Returns EC_OK, EC_EARG (NULL), EC_ESYS (eventfd or thread). */
int calworker_start(struct calworker *w);

/* The eventfd to poll (POLLIN: a result waits); -1 when not started. */
int calworker_fd(const struct calworker *w);

/* The request buffer to fill when the worker is idle, else NULL (a job is running or
 * its result has not been taken). */
struct calworker_request *calworker_request(struct calworker *w);

/* Starts the job in the request buffer. Returns EC_OK, EC_ESTATE (not idle), EC_EARG. */
int calworker_submit(struct calworker *w);

/* Marks the running job cancelled. Returns EC_OK, EC_ESTATE (nothing running, or its
 * result already being saved), EC_EARG. */
int calworker_cancel(struct calworker *w);

/* 1 while a job is submitted or running (its result not posted yet). */
int calworker_busy(struct calworker *w);

/* Copies the posted result out and makes the worker idle. Returns EC_OK, EC_EAGAIN
 * (none), EC_EARG. *out untouched unless EC_OK. */
int calworker_take(struct calworker *w, struct calworker_result *out);

/* Stops and joins. A running calibration is cancelled first (as by calworker_cancel,
 * unless its result is being saved), so the join waits milliseconds, not for the end
 * of the job; a job submitted but not started never runs. Whatever result is left is
 * not taken. Safe when never started. */
void calworker_stop(struct calworker *w);

#endif
