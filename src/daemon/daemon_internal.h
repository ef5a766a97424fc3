/*
 * daemon_internal.h — what the files of endocald's loop share (daemon.h is the public
 * side). struct daemon is one object owned by the loop thread; every function here runs
 * in that thread unless it says otherwise, and none blocks or allocates except where
 * it says it is a recovery path. Times are CLOCK_MONOTONIC nanoseconds ("now" is the
 * loop's time of this iteration).
 *
 *   daemon.c         start-up, the loop, the 100 ms tick, signals, reload
 *   daemon_pairs.c   tracker frames, camera images and poses, pairing, the collection
 *   daemon_cmd.c     commands and their answers, worker results, the saved calibration
 *   daemon_status.c  ENDOCAL_STATUS, the sd_notify STATUS line, the broken-bus remedy
 *   daemon_check.c   the live check of the calibration in force (ENDOCAL_CHECK, recheck)
 *   daemon_progress.c  ENDOCAL_PROGRESS: estimates submitted, published; auto-stop
 *   daemon_log.c     log lines and the log thread
 */
#ifndef ENDOCAL_DAEMON_INTERNAL_H
#define ENDOCAL_DAEMON_INTERNAL_H

#include "endocal/daemon.h"
#include "endocal/ec.h"

#include <sched.h>
#include <stdarg.h>
#include <stdio.h>
#include <time.h>

#define TICK_NS 100000000LL              /* timerfd period: 100 ms */
#define TICKS_PER_STATUS 10              /* status at 1 Hz */
#define CAM_RETRY_NS 2000000000LL        /* camera open retried every 2 s */
#define CAM_STALL_NS 2000000000LL        /* no image for 2 s: camera reported stalled */
#define MAX_BUS_PER_STEP 64              /* LCM messages handled per iteration */
#define MIN_PAIRS_TO_CALIBRATE 3
#define BUS_RETRY_MIN_NS 250000000LL     /* first bus recreation after a fault */
#define BUS_RETRY_MAX_NS 8000000000LL    /* back-off cap */

static inline int64_t daemon_mono_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* snprintf into a fixed field, cut to its capacity */
static inline void set_text(char *dst, size_t cap, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static inline void set_text(char *dst, size_t cap, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(dst, cap, fmt, ap);
	va_end(ap);
}

/* ---- daemon_log.c ---- */

/* One log line (no newline needed) on fd 2 with one write(2); dropped and counted
 * (count.log_dropped) when the log pipe is full. Any thread. */
void daemon_log(struct daemon *d, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* Puts the log pipe and its thread in place of fd 2 (not fatal: logged). Start-up. */
void daemon_log_start(struct daemon *d);
/* Puts the original stderr back, waiting at most DAEMON_LOG_FLUSH_MS for the thread. */
void daemon_log_stop(struct daemon *d);

/* ---- daemon_pairs.c ---- */

void daemon_collection_clear(struct daemon *d);
/* Rebuilds the collection from the raw logs with the current latency; returns its size. */
uint32_t daemon_repair_collection(struct daemon *d);
/* Publishes every pair sync has ready by now (ENDOCAL_PAIR), collecting them. */
void daemon_drain_pairs(struct daemon *d, int64_t now);
/* The driver's log callback (ctx is the daemon). */
void daemon_tracker_log(void *ctx, const char *msg);
void daemon_handle_tracker_frame(struct daemon *d, const struct ndi_frame *f, int64_t now);
/* Tracker and camera states from their drivers, a log line on each change. */
void daemon_update_tracker_state(struct daemon *d);
void daemon_camera_state_update(struct daemon *d, int64_t now);
/* Opens the configured image source into d->cam; why gets the reason on failure
 * (IMAGE_ERR_LEN). Allocates (start-up, or the 2 s retry). */
int daemon_open_camera(struct daemon *d, char *why);
/* The camera fd's events (0 when none); retries the open when there is no camera. */
void daemon_handle_images(struct daemon *d, short revents, int64_t now);
/* Grid poses from the vision worker: ENDOCAL_CAMERA, sync, the eye log, pairs. */
void daemon_handle_vision(struct daemon *d, int64_t now);
/* Drops the loop thread to SCHED_OTHER around a call that creates threads (daemon.h,
 * "Scheduling"); returns the policy to restore, -1 if none. _end restores it. */
int daemon_sched_normal_begin(struct sched_param *saved);
void daemon_sched_normal_end(struct daemon *d, int policy, const struct sched_param *saved);

/* ---- daemon_cmd.c ---- */

/* The bus's handler of ENDOCAL_COMMAND (ctx is the daemon). */
void daemon_on_command(void *ctx, int status, const void *msg);
/* A finished calibration-worker job: answered, published, state updated. */
void daemon_handle_job(struct daemon *d);
/* Loads handeye.json from state_dir as the calibration in force, and publishes it. */
void daemon_load_last_result(struct daemon *d);
/* An answer to a command: a result without a calibration, with status and message. */
void daemon_answer(struct daemon *d, int64_t request_id, int verb, int status, const char *fmt, ...)
	__attribute__((format(printf, 5, 6)));

/* ---- daemon_check.c ---- */

/* Start-up: the check with the configured board, intrinsics and limits (no calibration). */
int daemon_check_init(struct daemon *d);
/* The calibration in force (X and, when saved, G): checked from the next pair on. */
void daemon_check_set(struct daemon *d, struct ec_pose X, int have_G, struct ec_pose G);
/* The live limits after a reload. */
void daemon_check_reload(struct daemon *d);
/* A grid pose's detected corners (kept for the pair made of it). */
void daemon_check_corners(struct daemon *d, int64_t sequence, uint32_t n, const float (*px)[2]);
/* One drained pair: checked and published on ENDOCAL_CHECK. */
void daemon_check_pair(struct daemon *d, const struct sync_pair *p);
/* BUS_CMD_RECHECK (answered when the recheck ends). */
void daemon_check_recheck(struct daemon *d, int64_t request_id, int verb, int64_t now);
/* The 100 ms tick: a recheck that gets no pairs is answered. */
void daemon_check_tick(struct daemon *d, int64_t now);
/* "" while the calibration holds (or none is checked), else why not (for the status). */
const char *daemon_check_problem(const struct daemon *d);

/* ---- daemon_progress.c ---- */

/* From the tick: submits an estimate when one is due and the progress worker is idle. */
void daemon_progress_tick(struct daemon *d, int64_t now);
/* The progress worker's fd was readable: publishes the estimate (and auto-stops). */
void daemon_handle_progress(struct daemon *d, int64_t now);
/* A collection starts (request_id of its command) or stops. */
void daemon_progress_start(struct daemon *d, int64_t request_id, int64_t now);
/* Stops the collection (STOP_COLLECT and auto-stop); why goes to the status and log. */
void daemon_collection_stop(struct daemon *d, const char *why);

/* ---- daemon_status.c ---- */

/* The sd_notify status line; ready: with READY=1, else only when it changed. */
void daemon_notify_line(struct daemon *d, int ready);
void daemon_publish_status(struct daemon *d, int64_t now);
/* daemon_health.c: ENDOCAL_TRACKER_HEALTH, published with each status */
void daemon_publish_tracker_health(struct daemon *d, int64_t now);
/* The name of tool index `tool` (handle h) in messages: the ROM file stem, "wired-PORT"
 * for a wired tool, "handle-HH" for a handle that is not ours. */
void daemon_tool_id(const struct daemon *d, int32_t tool, unsigned h, char *out, size_t cap);
/* The bus fd was ready (revents != 0): handled, or found broken. */
void daemon_handle_bus(struct daemon *d, short revents, int64_t now);
/* Recovery path (allocates): closes and reopens the bus, with back-off on failure. */
void daemon_bus_recreate(struct daemon *d, int64_t now);
/* The bus could not be made (open or subscribe returned rc): marks it broken with the
 * reason and its remedy (daemon.h), so that the loop retries with back-off. */
void daemon_bus_unavailable(struct daemon *d, int64_t now, int rc);

#endif
