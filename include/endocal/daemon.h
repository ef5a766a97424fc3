/*
 * daemon.h — endocald's real-time loop: one poll() over the tracker's serial fd (NDI
 * driver), the image source's fd, the LCM fd, a 100 ms timerfd, a signalfd (SIGTERM and
 * SIGINT stop, SIGHUP reloads the configuration) and the eventfds of the vision and
 * calibration workers. src/daemon/endocald.c is only its command line around this.
 *
 * Per event:
 *   tracker frame  -> ENDOCAL_TRACKER (all tools); the marker tool into the sync ring
 *                     (and the raw log while collecting)
 *   image          -> vision worker (dropped and counted when it is busy)
 *   grid pose      -> ENDOCAL_CAMERA; into the sync queue; each pair formed ->
 *                     ENDOCAL_PAIR, and into the collection while collecting
 *   command        -> answered on ENDOCAL_RESULT with its request id (every command,
 *                     malformed or unknown ones included: EC_EPROTO / EC_EARG)
 *   1 Hz           -> ENDOCAL_STATUS; sd_notify STATUS= on changes; WATCHDOG=1 every
 *                     half watchdog period while the loop runs
 *                     and, with a calibration loaded, the live check -> ENDOCAL_CHECK
 *                     (daemon_check.c, check.h)
 *   collecting     -> every 1 / collect.progress_hz s the pairs so far go to the progress
 *                     worker (progworker.h); its estimate -> ENDOCAL_PROGRESS, with the
 *                     advice completed from what the loop sees (grid not seen, pairs
 *                     dropped as too fast); collect.auto_stop stops the collection once
 *                     the estimate has been ready for DAEMON_AUTO_STOP_NS
 *   worker result  -> calibration saved (by the worker) and published; latency
 *                     estimate published (and applied when asked, re-pairing the
 *                     collection from the raw logs)
 * READY=1 is sent when the tracker tracks and the camera streams, or after
 * startup.degraded_timeout_s with a STATUS line saying what is missing.
 *
 * Devices never stop the loop: a lost tracker is reconnected by its driver, a lost
 * camera reopened by its source (or, when it could not be opened, again every 2 s);
 * both are reported in the status. The collection survives both.
 *
 * A broken LCM bus does not make the loop spin. It is broken when poll() reports
 * POLLERR/POLLHUP/POLLNVAL on its fd (LCM is then not called: memq:// crashes when
 * handled in that state), or when DAEMON_BUS_BAD_WAKEUPS iterations in a row found it
 * ready but delivered no message (lcm_handle failing, or readable with nothing to
 * read). The loop then stops polling that fd, logs the fault, puts it in the sd_notify
 * STATUS line, and recreates the bus (close, open lcm.url, subscribe) after a back-off
 * of 0.25 s doubling to 8 s, for as long as it stays broken; every recreation is
 * logged and counted. Both remedies, in this order: recreating in-process keeps the
 * collection, the loaded calibration and the tracker session, which a restart would
 * lose; but a bus still broken after bus_giveup_ns (DAEMON_BUS_GIVEUP_S, 30 s) is
 * taken as a fault of this process that it cannot repair, and WATCHDOG=1 is withheld
 * from then on (logged once), so that systemd's WatchdogSec kills and restarts the
 * daemon (pings resume if a later recreation succeeds first). Without a systemd
 * watchdog the daemon keeps trying.
 *
 * A bus that cannot be made at all (at start-up or on a recreation: lcm_create or the
 * subscription fails) is not fatal either: the daemon starts, tracks, pairs and sends
 * READY=1 without it. What is missing is looked up (mroute.h): for udpm, no route to
 * the group, or a route that LCM's self test cannot use; the journal and the STATUS
 * line then say so with the command that fixes it ("LCM DOWN: no route to
 * 239.255.76.67: ip route add 239.255.76.67/32 dev lo src 127.0.0.1"), the bus is
 * retried with the same back-off, and WATCHDOG=1 is NOT withheld: a restart does not
 * make a route (bus_os_missing).
 *
 * Logging never blocks the loop. Unless quiet, daemon_init first puts a pipe of
 * its own (DAEMON_LOG_PIPE_BYTES, O_NONBLOCK on its write end) in place of fd 2, and a
 * log thread (normal scheduling) copies it to the original stderr with blocking
 * writes: a stalled journald stalls that thread only. Every writer to fd 2 goes
 * through it, LCM's and OpenCV's own messages included. The loop writes each line
 * with one write(2) (<= PIPE_BUF: whole or not at all); a line that does not fit is
 * dropped and counted (count.log_dropped), and the next line that fits is followed by
 * "N log lines dropped". daemon_fini puts the original stderr back and gives the
 * thread DAEMON_LOG_FLUSH_MS to copy what is left; so does a failing daemon_init,
 * so that main's start-up error goes to the real stderr. Without the pipe (its set-up
 * failed: logged) lines are written to stderr directly, as blocking as it is.
 *
 * Scheduling: with tracker.rt_priority the loop thread alone runs at SCHED_FIFO; every
 * other thread is at normal scheduling. The workers and the log thread are created by
 * daemon_init before the loop is raised; threads created later from the loop (a camera
 * first opened by the 2 s retry, a recreated LCM bus, and whatever threads the
 * libraries make meanwhile) are created with the loop thread dropped to SCHED_OTHER
 * for the call, then raised back (a failure to raise it back is logged).
 *
 * Memory: struct daemon is large (the collection, raw logs, workers' buffers, the
 * calibration work): keep it static. daemon_init allocates (LCM, OpenCV, threads);
 * daemon_step does not while tracking, pairing, publishing and answering commands
 * (test_daemon_alloc counts). Recovery paths may: opening a camera that could not be
 * opened at start-up (retried every 2 s) and a SIGHUP reload.
 */
#ifndef ENDOCAL_DAEMON_H
#define ENDOCAL_DAEMON_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>

#include "endocal/bus.h"
#include "endocal/calworker.h"
#include "endocal/check.h"
#include "endocal/config.h"
#include "endocal/image_source.h"
#include "endocal/motion.h"
#include "endocal/ndi_driver.h"
#include "endocal/progworker.h"
#include "endocal/sync.h"
#include "endocal/synth.h"
#include "endocal/visworker.h"

#define DAEMON_ERR_LEN 640
#define DAEMON_MAX_OVERRIDES 64
#define DAEMON_BUS_BAD_WAKEUPS 100   /* iterations in a row with the bus ready and no message: broken */
#define DAEMON_BUS_GIVEUP_S 30       /* bus broken this long: WATCHDOG=1 withheld */
#define DAEMON_LOG_PIPE_BYTES (256 * 1024)  /* log lines buffered while stderr does not drain */
#define DAEMON_LOG_FLUSH_MS 200      /* daemon_fini's wait for the log thread */
#define DAEMON_CORNER_RING 8         /* detected corners of the latest images, for ENDOCAL_CHECK */
#define DAEMON_AUTO_STOP_NS 2000000000LL  /* collect.auto_stop: ready for this long */
#define DAEMON_GRID_LOST_NS 3000000000LL  /* no grid pose (nor image) for this long: "grid not seen" */

struct daemon_options {
	const char *config_path;               /* re-read on SIGHUP; NULL: no file */
	int n_overrides;                       /* key=value applied after the file, also on reload */
	const char *overrides[DAEMON_MAX_OVERRIDES];
	int quiet;                             /* 1: no log lines on stderr */
};

struct daemon_counters {
	uint64_t tracker_frames, camera_frames, poses, pairs, collected;
	uint64_t drops_busy;                   /* images dropped: vision worker busy */
	uint64_t drops_no_grid;                /* images without a grid pose */
	uint64_t commands, commands_bad;       /* answered; of which malformed or refused */
	uint64_t publish_errors;
	uint64_t loop_iterations;
	uint64_t bus_faults;                   /* times the bus was found broken */
	uint64_t bus_recreated;                /* successful recreations */
	uint64_t log_dropped;                  /* log lines dropped: stderr not draining */
};

struct daemon {
	struct config cfg;
	struct daemon_options opt;
	int64_t t_start_ns;
	/* bus */
	struct bus bus;
	int bus_broken;                        /* 1: fd not polled, recreation pending */
	uint32_t bus_bad_wakeups;              /* iterations in a row: bus ready, no message */
	int64_t bus_broken_since_ns, bus_retry_ns, bus_backoff_ns;
	int64_t bus_giveup_ns;                 /* DAEMON_BUS_GIVEUP_S; tests may lower it */
	int bus_watchdog_withheld;
	int64_t bus_decode_errors_before;      /* of the buses closed by recreations */
	char bus_error[BUS_TEXT_LEN];          /* why it was last found broken */
	int bus_os_missing;                    /* 1: it cannot be made (no route, ...): no restart */
	char bus_remedy[BUS_TEXT_LEN];         /* the short form for the STATUS line */
	/* tracker */
	struct ndi_driver drv;
	char tool_name[CONFIG_MAX_TOOLS][BUS_ID_LEN];
	uint32_t tracker_session;
	int tracker_state;                     /* enum bus_dev_state */
	/* camera */
	struct image_source *cam;
	int camera_state;                      /* enum bus_dev_state */
	int64_t cam_retry_ns;                  /* next open attempt when cam is NULL */
	int64_t last_image_ns;                 /* when the last image arrived (stall detection) */
	char cam_error[IMAGE_ERR_LEN];
	struct vision_intrinsics K;
	struct vision_board board;
	struct visworker vis;
	/* synthetic camera */
	struct synth_trajectory traj;
	double synth_period_s;
	_Atomic int64_t synth_epoch_ns;
	_Atomic int synth_stalled;             /* synth.stall_s fault done (once per run) */
	struct sync_sample *eye_rec;           /* camera.synthetic_eye_stream (start-up allocation), or NULL */
	uint32_t n_eye_rec;
	/* pairing and collection */
	struct sync sync;
	int collecting;
	int64_t last_collect_ns;
	struct ec_session collection;
	uint32_t n_hand, n_eye;
	struct sync_sample hand_log[CALWORKER_LOG_HAND];
	struct sync_sample eye_log[CALWORKER_LOG_EYE];
	uint64_t eye_seq[CALWORKER_LOG_EYE];
	/* calibration */
	int calib_state;                       /* enum bus_cal_state */
	int64_t job_request_id;
	int job_verb;
	int job_apply_latency;
	char calib_message[BUS_TEXT_LEN];
	int64_t collect_request_id;            /* the start command of the collection (0: none) */
	int64_t progress_next_ns;              /* next progress estimate due */
	int64_t ready_since_ns;                /* progress ready since (0: not ready) */
	int64_t last_pose_ns;                  /* last grid pose found (0: never) */
	uint64_t too_fast_at_progress;         /* sync.count.too_fast at the last estimate */
	uint64_t poses_at_progress;            /* count.poses at the last estimate */
	uint64_t no_grid_at_progress;          /* count.drops_no_grid at the last estimate */
	uint64_t progress_published;
	int have_result;
	struct bus_result last;                /* the current calibration (has_x) */
	/* live check of the calibration in force (daemon_check.c) */
	struct check chk;
	int chk_on;                            /* a calibration with its G is checked */
	int64_t recheck_request_id;            /* a recheck's command, answered when it ends */
	int recheck_pending;
	int64_t recheck_deadline_ns;           /* no pairs by then: answered EC_ETIMEOUT */
	struct bus_check chk_msg;              /* scratch */
	uint32_t corner_head;
	struct {
		int64_t sequence;                  /* -1: empty */
		uint32_t n;
		float px[VISION_MAX_CORNERS][2];
	} corner_ring[DAEMON_CORNER_RING];
	/* loop */
	int timer_fd, signal_fd;
	int ticks;
	int stop;
	int exit_status;
	int ready_sent;
	int64_t degraded_at_ns;
	int64_t watchdog_period_ns, watchdog_next_ns;
	char last_notify[BUS_TEXT_LEN];
	struct daemon_counters count;
	uint64_t log_dropped_reported;
	int log_real_fd, log_rd_fd;            /* the original stderr; the log pipe's read end */
	pthread_t log_thread;
	_Atomic int log_thread_done;
	uint64_t rate_base[3];                 /* tracker frames, images, pairs at the last status */
	float rate_hz[3];
	struct bus_status status;              /* scratch for the 1 Hz message */
	struct bus_tracker_health health;      /* scratch for ENDOCAL_TRACKER_HEALTH (1 Hz) */
	struct bus_result answer;              /* scratch for answers */
	struct bus_tracker_frame tf;           /* scratch for tracker frames */
	struct calworker_result job_result;    /* scratch for a finished job */
	struct progworker_result prog_result;  /* scratch for a progress estimate */
	struct bus_progress progress;          /* scratch for ENDOCAL_PROGRESS */
	struct visworker_result vres;          /* scratch for a vision result */
	struct ndi_frame frame;                /* scratch for a tracker frame */
	struct calworker cal;                  /* last: daemon_init does not clear its work buffers */
	struct progworker prog;                /* (nor this one's) */
};

/* Start-up: opens the bus (fatal if it cannot), the workers, the tracker driver (reads
 * the ROM files: fatal if one is missing), the camera (not fatal: retried), loads and
 * republishes the last calibration from state_dir. SIGTERM, SIGINT and SIGHUP are
 * blocked in the calling thread (and so in every thread created here) and read from
 * a signalfd. cfg must have passed config_check. Returns EC_OK, or the failing
 * module's code with err saying what (the caller exits: start-up errors are fatal). */
int daemon_init(struct daemon *d, const struct config *cfg, const struct daemon_options *opt, char *err,
		size_t err_len);

/* One loop iteration: poll (waiting at most max_wait_ms, and less when a device
 * deadline or the timer comes first), then handle whatever is ready. Returns EC_OK, or
 * EC_ESYS when poll failed other than EINTR (fatal). Sets d->stop on SIGTERM/SIGINT. */
int daemon_step(struct daemon *d, int max_wait_ms);

/* Loops daemon_step until stopped. Returns the exit status for main (0: clean stop). */
int daemon_run(struct daemon *d);

/* Stops devices and workers (a calibration still running is abandoned, not waited
 * for, so that SIGTERM is honoured within a second), closes the bus and puts the
 * original stderr back (waiting at most DAEMON_LOG_FLUSH_MS for the log thread). */
void daemon_fini(struct daemon *d);

#endif
