/*
 * daemon.c — endocald's real-time loop (daemon.h).
 *
 * Structure: daemon_init sets everything up (the only place that allocates or may fail
 * fatally); daemon_step is one poll() and the handlers of what became ready, in a fixed
 * order: signals, tracker, camera images, vision results, LCM commands, worker results,
 * timer. The handlers live with their concern (daemon_internal.h): daemon_pairs.c
 * (tracker, camera, pairing, collection), daemon_cmd.c (commands, answers, worker
 * results), daemon_status.c (status, sd_notify, the broken-bus remedy), daemon_log.c
 * (log lines and the log thread); this file has start-up, the loop, the 100 ms tick,
 * signals and reload. Handlers never block: device I/O is non-blocking, heavy work is in the workers,
 * the calibration file is written by the calibration worker.
 *
 * Invariants: the loop never allocates after init (messages are built in scratch
 * fields of struct daemon and encoded by the bus into its static buffer); every frame
 * taken from the image source is either released at once or handed to the vision
 * worker and released when its result comes back; every command gets exactly one
 * answer (a calibration's when its job ends).
 */
#include "daemon_internal.h"

#include "endocal/notify.h"
#include "endocal/session_io.h"
#include "endocal/version.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/signalfd.h>
#include <sys/timerfd.h>
#include <time.h>
#include <unistd.h>


static struct sync_config sync_cfg_of(const struct config *c)
{
	struct sync_config s;
	s.latency_ns = (int64_t)llround(c->latency_ms * 1e6);
	s.max_gap_ns = (int64_t)llround(c->sync_max_gap_ms * 1e6);
	s.max_step_rad = c->sync_max_step_deg * M_PI / 180.0;
	s.max_step_mm = c->sync_max_step_mm;
	return s;
}
static void on_tick(struct daemon *d, int64_t now)
{
	d->ticks++;
	daemon_update_tracker_state(d);
	daemon_check_tick(d, now);
	daemon_camera_state_update(d, now);
	daemon_progress_tick(d, now);
	if (d->ticks % TICKS_PER_STATUS == 0) {
		uint64_t cur[3] = {d->count.tracker_frames, d->count.camera_frames, d->count.pairs};
		for (int i = 0; i < 3; i++) {
			d->rate_hz[i] = (float)(cur[i] - d->rate_base[i]) * (float)(1e9 / (TICK_NS * TICKS_PER_STATUS));
			d->rate_base[i] = cur[i];
		}
		daemon_publish_status(d, now);
		if (d->ready_sent)
			daemon_notify_line(d, 0);
	}
	if (!d->ready_sent &&
	    ((d->tracker_state == BUS_DEV_UP && d->camera_state == BUS_DEV_UP) || now >= d->degraded_at_ns)) {
		daemon_notify_line(d, 1);
		d->ready_sent = 1;
		daemon_log(d, "endocald: ready%s: %s",
		      d->tracker_state == BUS_DEV_UP && d->camera_state == BUS_DEV_UP ? "" : " (degraded)", d->last_notify);
	}
	/* a bus that cannot be made for want of something from the OS (a route) is not a
	 * fault a restart repairs: the pings go on and the status says what is missing */
	int bus_dead = d->bus_broken && !d->bus_os_missing && now - d->bus_broken_since_ns >= d->bus_giveup_ns;
	if (bus_dead && !d->bus_watchdog_withheld) {
		d->bus_watchdog_withheld = 1;
		daemon_log(d, "endocald: LCM bus broken for %.0f s (%s): %s", (double)(now - d->bus_broken_since_ns) * 1e-9,
		      d->bus_error,
		      d->watchdog_period_ns > 0 ? "WATCHDOG=1 withheld so that systemd restarts endocald"
						: "no systemd watchdog: still recreating it");
	}
	if (d->watchdog_period_ns > 0 && now >= d->watchdog_next_ns && !bus_dead) {
		/* sent from here only: a loop that stops iterating stops the pings */
		notify_watchdog();
		d->watchdog_next_ns = now + d->watchdog_period_ns;
	}
}

/* ---- reload ---- */

static void reload(struct daemon *d)
{
	notify_reloading();
	static struct config fresh;
	struct config_error err;
	config_defaults(&fresh);
	int rc = EC_OK;
	if (d->opt.config_path)
		rc = config_load_file(&fresh, d->opt.config_path, &err);
	for (int i = 0; rc == EC_OK && i < d->opt.n_overrides; i++)
		rc = config_set_arg(&fresh, d->opt.overrides[i], &err);
	if (rc == EC_OK)
		rc = config_check(&fresh, &err);
	if (rc != EC_OK) {
		daemon_log(d, "endocald: reload refused, configuration unchanged: %s", err.msg);
		set_text(d->calib_message, sizeof d->calib_message, "reload refused: %.200s", err.msg);
	} else {
		const char *k = config_restart_key(&d->cfg, &fresh);
		/* take the live keys only */
		d->cfg.latency_ms = fresh.latency_ms;
		d->cfg.sync_max_gap_ms = fresh.sync_max_gap_ms;
		d->cfg.sync_max_step_deg = fresh.sync_max_step_deg;
		d->cfg.sync_max_step_mm = fresh.sync_max_step_mm;
		d->cfg.collect_min_interval_ms = fresh.collect_min_interval_ms;
		memcpy(d->cfg.calib_selection, fresh.calib_selection, sizeof d->cfg.calib_selection);
		d->cfg.calib_n_motions = fresh.calib_n_motions;
		d->cfg.calib_theta_t_deg = fresh.calib_theta_t_deg;
		d->cfg.check_max_overlay_mm = fresh.check_max_overlay_mm;
		d->cfg.check_max_rot_deg = fresh.check_max_rot_deg;
		d->cfg.check_window_s = fresh.check_window_s;
		d->cfg.check_recheck_s = fresh.check_recheck_s;
		d->cfg.check_recheck_max_s = fresh.check_recheck_max_s;
		d->cfg.check_recheck_min_rot_deg = fresh.check_recheck_min_rot_deg;
		daemon_check_reload(d);
		d->cfg.calib_accept_rot_deg = fresh.calib_accept_rot_deg;
		d->cfg.calib_accept_trans_mm = fresh.calib_accept_trans_mm;
		d->cfg.calib_accept_g_spread_mm = fresh.calib_accept_g_spread_mm;
		d->cfg.collect_progress_hz = fresh.collect_progress_hz;
		d->cfg.collect_auto_stop = fresh.collect_auto_stop;
		struct sync_config sc = sync_cfg_of(&d->cfg);
		sync_set_config(&d->sync, &sc);
		daemon_log(d, "endocald: configuration reloaded (latency %.2f ms)%s%s%s", d->cfg.latency_ms,
		      k ? "; key '" : "", k ? k : "", k ? "' changed too: it takes effect after a restart" : "");
	}
	daemon_notify_line(d, 1);   /* READY=1 ends the reload */
}

/* ---- init ---- */

static void tool_name_of(const char *path, char *out, size_t cap)
{
	const char *b = strrchr(path, '/');
	b = b ? b + 1 : path;
	size_t n = strlen(b);
	if (n > 4 && !strcmp(b + n - 4, ".rom"))
		n -= 4;
	if (n >= cap)
		n = cap - 1;
	memcpy(out, b, n);
	out[n] = 0;
}


static void raise_priority(struct daemon *d)
{
	if (d->cfg.rt_priority <= 0)
		return;
	struct rlimit rl;
	if (getrlimit(RLIMIT_RTPRIO, &rl) != 0 || rl.rlim_cur < (rlim_t)d->cfg.rt_priority) {
		daemon_log(d, "endocald: tracker.rt_priority %d not allowed (RLIMIT_RTPRIO %lu): normal scheduling",
		      d->cfg.rt_priority, (unsigned long)rl.rlim_cur);
		return;
	}
	struct sched_param sp = {.sched_priority = d->cfg.rt_priority};
	int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
	if (e != 0)
		daemon_log(d, "endocald: SCHED_FIFO %d refused: %s", d->cfg.rt_priority, strerror(e));
	else
		daemon_log(d, "endocald: loop thread (tracker) at SCHED_FIFO %d", d->cfg.rt_priority);
}

static int init(struct daemon *d, const struct config *cfg, char *err, size_t err_len);

/* camera.synthetic_eye_stream into d->eye_rec (start-up: allocates). */
#define EYE_STREAM_MAX 1000000
static int load_eye_stream(struct daemon *d, const char *path, char *err, size_t err_len)
{
	struct session_stamped_pose *p = malloc(EYE_STREAM_MAX * sizeof *p);
	uint32_t *line = malloc(EYE_STREAM_MAX * sizeof *line);
	size_t n = 0;
	struct session_error se;
	int rc = p && line ? session_stream_read(path, SESSION_STREAM_ENDOCAL, p, line, EYE_STREAM_MAX, &n, &se) : EC_ESYS;
	if (rc == EC_OK && n == 0)
		rc = EC_EPARSE, snprintf(se.file, sizeof se.file, "%s", path), snprintf(se.msg, sizeof se.msg, "no poses"),
		se.line = 0, se.field[0] = 0;
	if (rc == EC_OK && !(d->eye_rec = malloc(n * sizeof *d->eye_rec)))
		rc = EC_ESYS;
	if (rc != EC_OK) {
		char msg[640];
		if (rc == EC_ESYS)
			set_text(err, err_len, "camera.synthetic_eye_stream: %s: out of memory", path);
		else
			set_text(err, err_len, "camera.synthetic_eye_stream: %s", session_error_format(&se, msg, sizeof msg));
		free(p), free(line);
		return rc;
	}
	uint32_t m = 0;
	for (size_t k = 0; k < n; k++) {
		int64_t t = llround(p[k].t_s * 1e9);
		if (m && t <= d->eye_rec[m - 1].t_ns)
			continue;   /* a repeated stamp: the first pose kept */
		d->eye_rec[m].t_ns = t;
		d->eye_rec[m].valid = 1;
		d->eye_rec[m].H = p[k].T;
		m++;
	}
	d->n_eye_rec = m;
	free(p), free(line);
	daemon_log(d, "endocald: synthetic camera: renders the recorded eye stream %s (%u poses, %.3f .. %.3f s)", path,
		   m, (double)d->eye_rec[0].t_ns * 1e-9, (double)d->eye_rec[m - 1].t_ns * 1e-9);
	return EC_OK;
}

int daemon_init(struct daemon *d, const struct config *cfg, const struct daemon_options *opt, char *err,
		size_t err_len)
{
	if (!d || !cfg || !err || err_len == 0)
		return EC_EARG;
	memset(d, 0, offsetof(struct daemon, cal));   /* not the calibration work: tens of MiB */
	d->cfg = *cfg;
	if (opt)
		d->opt = *opt;
	d->timer_fd = d->signal_fd = -1;
	d->log_real_fd = d->log_rd_fd = -1;
	d->t_start_ns = daemon_mono_ns();
	d->last_image_ns = INT64_MIN;
	d->last_collect_ns = INT64_MIN;
	d->tracker_state = BUS_DEV_DOWN;
	d->camera_state = BUS_DEV_DOWN;
	d->calib_state = BUS_CAL_IDLE;
	d->bus_giveup_ns = (int64_t)DAEMON_BUS_GIVEUP_S * 1000000000;
	err[0] = 0;

	/* signals: blocked first, before any thread exists (LCM's receive thread is made by
	 * bus_subscribe), so that every thread inherits the mask and only the signalfd
	 * sees them; a thread with SIGTERM unblocked would take its default action, death
	 * without a clean stop */
	sigset_t set;
	sigemptyset(&set);
	sigaddset(&set, SIGTERM);
	sigaddset(&set, SIGINT);
	sigaddset(&set, SIGHUP);
	pthread_sigmask(SIG_BLOCK, &set, NULL);

	/* the log thread: created with the mask blocked and before raise_priority, so
	 * at normal scheduling; every line from here on goes through the log pipe */
	if (!d->opt.quiet)
		daemon_log_start(d);
	int rc = init(d, cfg, err, err_len);
	if (rc != EC_OK)
		daemon_log_stop(d);   /* main prints the start-up error to the real stderr */
	return rc;
}

static int init(struct daemon *d, const struct config *cfg, char *err, size_t err_len)
{
	sigset_t set;
	sigemptyset(&set);
	sigaddset(&set, SIGTERM);
	sigaddset(&set, SIGINT);
	sigaddset(&set, SIGHUP);
	struct sync_config sc = sync_cfg_of(cfg);
	int rc = sync_init(&d->sync, &sc);
	if (rc != EC_OK) {
		set_text(err, err_len, "sync settings refused (sync.* keys)");
		return rc;
	}
	/* no bus is not a reason to stop tracking: the daemon says what is missing and
	 * retries (daemon_bus_unavailable) */
	rc = bus_open(&d->bus, cfg->lcm_url);
	if (rc == EC_OK) {
		rc = bus_subscribe(&d->bus, BUS_CH_COMMAND, BUS_T_COMMAND, daemon_on_command, d);
		if (rc != EC_OK)
			bus_close(&d->bus);
	}
	if (rc != EC_OK)
		daemon_bus_unavailable(d, d->t_start_ns, rc);

	d->signal_fd = signalfd(-1, &set, SFD_NONBLOCK | SFD_CLOEXEC);
	d->timer_fd = timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC);
	if (d->signal_fd < 0 || d->timer_fd < 0) {
		set_text(err, err_len, "signalfd/timerfd: %s", strerror(errno));
		return EC_ESYS;
	}
	struct itimerspec its = {{0, TICK_NS}, {0, TICK_NS}};
	timerfd_settime(d->timer_fd, 0, &its, NULL);

	/* camera model */
	d->board = (struct vision_board){cfg->board_cols, cfg->board_rows, cfg->board_square_mm};
	char why[DAEMON_ERR_LEN];
	if (cfg->intrinsics[0]) {
		rc = vision_intrinsics_read(cfg->intrinsics, &d->K, why, sizeof why);
		if (rc != EC_OK) {
			set_text(err, err_len, "camera.intrinsics: %s", why);
			return rc;
		}
	} else {
		/* the synthetic camera's built-in model: 640 x 480, 60 degrees across */
		d->K = (struct vision_intrinsics){640, 480, 554.0, 554.0, 319.5, 239.5, 0, {0}};
	}
	struct vision_config vc = {d->board, d->K, cfg->vision_max_rms_px, 0};
	rc = visworker_start(&d->vis, &vc, why, sizeof why);
	if (rc != EC_OK) {
		set_text(err, err_len, "vision: %s", why);
		return rc;
	}
	rc = calworker_start(&d->cal);
	if (rc != EC_OK) {
		set_text(err, err_len, "calibration worker: %s", strerror(errno));
		return rc;
	}
	rc = progworker_start(&d->prog);
	if (rc != EC_OK) {
		set_text(err, err_len, "progress worker: %s", strerror(errno));
		return rc;
	}

	/* synthetic session: the same trajectory polaris-sim plays from its session CSV */
	if (cfg->camera_source == CONFIG_CAMERA_SYNTHETIC) {
		double dur = (double)(cfg->synth_session_frames - 1) / cfg->synth_session_rate_hz;
		rc = synth_trajectory_init(&d->traj, cfg->synth_seed, dur);
		if (rc == EC_OK)
			rc = synth_trajectory_set_motion(&d->traj, (enum synth_motion)cfg->synth_motion);
		if (rc != EC_OK) {
			set_text(err, err_len, "synthetic session: seed/frames/rate refused");
			return rc;
		}
		d->synth_period_s = (double)cfg->synth_session_frames / cfg->synth_session_rate_hz;
		atomic_store(&d->synth_epoch_ns, cfg->synth_epoch_ns ? cfg->synth_epoch_ns : d->t_start_ns);
		if (cfg->synth_eye_stream[0]) {
			rc = load_eye_stream(d, cfg->synth_eye_stream, err, err_len);
			if (rc != EC_OK)
				return rc;
		}
	}

	/* tracker */
	struct ndi_driver_config nc;
	memset(&nc, 0, sizeof nc);
	nc.port = cfg->serial_port;
	nc.transport = serial_ops_by_name(cfg->serial_transport);
	nc.baud = cfg->serial_baud;
	nc.mode = cfg->tracker_mode == CONFIG_TRACK_BX ? NDI_TRACK_BX : cfg->tracker_mode == CONFIG_TRACK_TX ? NDI_TRACK_TX : NDI_TRACK_AUTO;
	nc.n_roms = cfg->n_tools;
	for (uint32_t i = 0; i < cfg->n_tools; i++) {
		nc.rom_path[i] = d->cfg.tool_rom[i];
		tool_name_of(cfg->tool_rom[i], d->tool_name[i], BUS_ID_LEN);
	}
	if (cfg->serial_break_pidfile[0])
		nc.break_pidfile = cfg->serial_break_pidfile;   /* read by the driver at each break */
	nc.log = daemon_tracker_log;
	nc.log_ctx = d;
	rc = ndi_driver_init(&d->drv, &nc);
	if (rc != EC_OK) {
		set_text(err, err_len, "tracker: %s", ndi_driver_last_error(&d->drv));
		return rc;
	}
	rc = ndi_driver_start(&d->drv, daemon_mono_ns());
	if (rc != EC_OK) {
		set_text(err, err_len, "tracker: %s", ndi_driver_last_error(&d->drv));
		return rc;
	}

	/* camera: not fatal, retried */
	rc = daemon_open_camera(d, d->cam_error);
	if (rc != EC_OK) {
		d->cam = NULL;
		d->cam_retry_ns = daemon_mono_ns() + CAM_RETRY_NS;
		daemon_log(d, "endocald: camera not opened (retried every 2 s): %s", d->cam_error);
	}

	rc = daemon_check_init(d);
	if (rc != EC_OK) {
		set_text(err, err_len, "check: board %ux%u or check.* limits refused", d->board.cols, d->board.rows);
		return rc;
	}
	daemon_load_last_result(d);
	raise_priority(d);
	d->degraded_at_ns = d->t_start_ns + (int64_t)llround(cfg->degraded_timeout_s * 1e9);
	d->watchdog_period_ns = notify_watchdog_period_ns();
	d->watchdog_next_ns = d->t_start_ns;
	daemon_log(d, "endocald %s: tracker %s (%s), camera %s, LCM %s, state %s, latency %.2f ms%s", ENDOCAL_VERSION,
	      cfg->serial_port, cfg->serial_transport, config_camera_source_name(cfg->camera_source), cfg->lcm_url,
	      cfg->state_dir, cfg->latency_ms, d->watchdog_period_ns ? ", watchdog on" : "");
	return EC_OK;
}

/* ---- the loop ---- */

enum { P_SERIAL, P_CAMERA, P_BUS, P_TIMER, P_SIGNAL, P_VISION, P_CALIB, P_PROGRESS, P_N };

static int ms_until(int64_t deadline, int64_t now)
{
	if (deadline == INT64_MAX)
		return -1;
	if (deadline <= now)
		return 0;
	int64_t ms = (deadline - now + 999999) / 1000000;
	return ms > 1000 ? 1000 : (int)ms;
}

static void handle_signals(struct daemon *d)
{
	struct signalfd_siginfo si;
	while (read(d->signal_fd, &si, sizeof si) == (ssize_t)sizeof si) {
		if (si.ssi_signo == SIGHUP) {
			daemon_log(d, "endocald: SIGHUP: reloading %s", d->opt.config_path ? d->opt.config_path : "(no file)");
			reload(d);
		} else {
			daemon_log(d, "endocald: %s: stopping", si.ssi_signo == SIGTERM ? "SIGTERM" : "SIGINT");
			d->stop = 1;
		}
	}
}

int daemon_step(struct daemon *d, int max_wait_ms)
{
	struct pollfd p[P_N];
	int64_t now = daemon_mono_ns();
	p[P_SERIAL] = (struct pollfd){ndi_driver_fd(&d->drv), ndi_driver_events(&d->drv), 0};
	p[P_CAMERA] = (struct pollfd){d->cam ? image_source_fd(d->cam) : -1, POLLIN, 0};
	p[P_BUS] = (struct pollfd){d->bus_broken ? -1 : bus_fd(&d->bus), POLLIN, 0};
	p[P_TIMER] = (struct pollfd){d->timer_fd, POLLIN, 0};
	p[P_SIGNAL] = (struct pollfd){d->signal_fd, POLLIN, 0};
	p[P_VISION] = (struct pollfd){visworker_fd(&d->vis), POLLIN, 0};
	p[P_CALIB] = (struct pollfd){calworker_fd(&d->cal), POLLIN, 0};
	p[P_PROGRESS] = (struct pollfd){progworker_fd(&d->prog), POLLIN, 0};
	int timeout = max_wait_ms;
	int t = ms_until(ndi_driver_deadline_ns(&d->drv), now);
	if (t >= 0 && (timeout < 0 || t < timeout))
		timeout = t;
	if (d->cam) {
		t = ms_until(image_source_deadline_ns(d->cam), now);
		if (t >= 0 && (timeout < 0 || t < timeout))
			timeout = t;
	}
	int n = poll(p, P_N, timeout);
	if (n < 0) {
		if (errno == EINTR)
			return EC_OK;
		daemon_log(d, "endocald: poll: %s", strerror(errno));
		return EC_ESYS;
	}
	d->count.loop_iterations++;
	now = ndi_driver_now_ns();
	if (p[P_SIGNAL].revents)
		handle_signals(d);

	/* tracker: every iteration, its deadlines are timers of its own */
	ndi_driver_process(&d->drv, p[P_SERIAL].fd >= 0 ? p[P_SERIAL].revents : 0, now);
	while (ndi_driver_next_frame(&d->drv, &d->frame) == EC_OK)
		daemon_handle_tracker_frame(d, &d->frame, now);

	daemon_handle_images(d, p[P_CAMERA].fd >= 0 ? p[P_CAMERA].revents : 0, now);
	if (p[P_VISION].revents)
		daemon_handle_vision(d, now);
	if (p[P_BUS].fd >= 0 && p[P_BUS].revents)
		daemon_handle_bus(d, p[P_BUS].revents, now);
	if (p[P_CALIB].revents)
		daemon_handle_job(d);
	if (p[P_PROGRESS].revents)
		daemon_handle_progress(d, now);
	if (p[P_TIMER].revents) {
		uint64_t expirations;
		if (read(d->timer_fd, &expirations, sizeof expirations) == (ssize_t)sizeof expirations)
			on_tick(d, now);
	}
	if (d->bus_broken && now >= d->bus_retry_ns)
		daemon_bus_recreate(d, now);
	/* camera poses waiting for a tracker frame that will not come are dropped here */
	daemon_drain_pairs(d, now);
	return EC_OK;
}

int daemon_run(struct daemon *d)
{
	while (!d->stop) {
		if (daemon_step(d, 1000) != EC_OK) {
			d->exit_status = 1;
			break;
		}
	}
	return d->exit_status;
}

void daemon_fini(struct daemon *d)
{
	if (!d)
		return;
	notify_stopping(d->stop ? "stopping on signal" : "stopping");
	ndi_driver_stop(&d->drv);
	visworker_stop(&d->vis);
	while (visworker_take(&d->vis, &d->vres) == EC_OK)
		if (d->cam)
			image_source_release(d->cam, &d->vres.frame);
	image_source_close(d->cam);
	d->cam = NULL;
	progworker_stop(&d->prog);
	if (calworker_busy(&d->cal))
		daemon_log(d, "endocald: calibration request %lld abandoned by the stop", (long long)d->job_request_id);
	else
		calworker_stop(&d->cal);
	bus_close(&d->bus);
	if (d->timer_fd >= 0)
		close(d->timer_fd);
	if (d->signal_fd >= 0)
		close(d->signal_fd);
	d->timer_fd = d->signal_fd = -1;
	free(d->eye_rec);
	d->eye_rec = NULL;
	daemon_log_stop(d);
}
