/*
 * daemon_status.c — what endocald says about itself: the 1 Hz ENDOCAL_STATUS message,
 * the sd_notify STATUS line, and the broken-bus remedy (daemon.h: fault detection,
 * recreation with back-off, the status line while it lasts).
 */
#include "daemon_internal.h"

#include "endocal/mroute.h"
#include "endocal/notify.h"
#include "endocal/version.h"

#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

/* ---- status, systemd ---- */

static const char *dev_word(int st)
{
	return st == BUS_DEV_UP ? "up" : st == BUS_DEV_LOST ? "LOST" : st == BUS_DEV_STARTING ? "starting" : "down";
}

void daemon_notify_line(struct daemon *d, int ready)
{
	char line[BUS_TEXT_LEN];
	set_text(line, sizeof line, "tracker %s, camera %s, %u pairs collected%s%s%s%s", dev_word(d->tracker_state),
		 dev_word(d->camera_state), d->collection.n, d->have_result ? ", calibration loaded" : "",
		 daemon_check_problem(d)[0] ? " but NO LONGER HOLDS" : "",
		 !d->bus_broken ? "" : d->bus_os_missing ? ", LCM DOWN: " : ", LCM bus BROKEN (recreating)",
		 d->bus_broken && d->bus_os_missing ? d->bus_remedy : "");
	if (ready) {
		notify_ready(line);
	} else if (strcmp(line, d->last_notify) != 0) {
		notify_status(line);
	}
	bus_strcpy(d->last_notify, sizeof d->last_notify, line);
}

void daemon_publish_status(struct daemon *d, int64_t now)
{
	struct bus_status *s = &d->status;
	memset(s, 0, sizeof *s);
	s->utime = bus_utime_now();
	s->t_mono_ns = now;
	bus_strcpy(s->version, BUS_ID_LEN, ENDOCAL_VERSION);
	s->tracker_state = d->tracker_state;
	const char *te = ndi_driver_last_error(&d->drv);
	set_text(s->tracker_message, BUS_TEXT_LEN, "%s %s%s%s", ndi_driver_state_name(ndi_driver_state(&d->drv)),
		 d->cfg.serial_port, te[0] ? "; last error: " : "", te);
	s->camera_state = d->camera_state;
	const char *ce = d->cam ? image_source_last_error(d->cam) : d->cam_error;
	set_text(s->camera_message, BUS_TEXT_LEN, "%s%s%s", config_camera_source_name(d->cfg.camera_source),
		 ce[0] ? ": " : "", ce);
	if (d->camera_state == BUS_DEV_LOST && d->cam && image_source_state(d->cam) == IMAGE_SOURCE_STREAMING)
		set_text(s->camera_message, BUS_TEXT_LEN, "%s: no image for %.1f s (stalled)",
			 config_camera_source_name(d->cfg.camera_source), (double)(now - d->last_image_ns) * 1e-9);
	s->calib_state = d->calib_state;
	if (d->collecting && d->calib_state != BUS_CAL_RUNNING)
		set_text(s->calib_message, BUS_TEXT_LEN, "collecting: %u pairs, %u tracker and %u camera samples logged",
			 d->collection.n, d->n_hand, d->n_eye);
	else if (d->calib_state != BUS_CAL_RUNNING && daemon_check_problem(d)[0])
		bus_strcpy(s->calib_message, BUS_TEXT_LEN, daemon_check_problem(d));   /* the live check */
	else
		bus_strcpy(s->calib_message, BUS_TEXT_LEN, d->calib_message);
	s->tracker_hz = d->rate_hz[0];
	s->camera_hz = d->rate_hz[1];
	s->pair_hz = d->rate_hz[2];
	s->tracker_frames = (int64_t)d->count.tracker_frames;
	s->camera_frames = (int64_t)d->count.camera_frames;
	s->pairs = (int64_t)d->count.pairs;
	s->drops_no_tracker = (int64_t)d->sync.count.no_tracker;
	s->drops_too_fast = (int64_t)d->sync.count.too_fast;
	s->drops_no_grid = (int64_t)(d->count.drops_no_grid + d->count.drops_busy);
	s->bus_decode_errors = d->bus_decode_errors_before + d->bus.decode_errors;
	s->commands = (int64_t)d->count.commands;
	s->pairs_collected = (int32_t)d->collection.n;
	s->pairs_capacity = (int32_t)d->cfg.collect_max_pairs;
	s->latency_ns = d->sync.cfg.latency_ns;
	s->has_result = d->have_result;
	if (bus_publish_status(&d->bus, BUS_CH_STATUS, s) != EC_OK)
		d->count.publish_errors++;
	daemon_publish_tracker_health(d, now);
}

/* ---- a broken bus ---- */

/* The bus is broken from now: not polled, recreated after the first back-off. */
static void bus_mark_broken(struct daemon *d, int64_t now, int os_missing)
{
	d->bus_broken = 1;
	d->bus_os_missing = os_missing;
	d->bus_broken_since_ns = now;
	d->bus_backoff_ns = BUS_RETRY_MIN_NS;
	d->bus_retry_ns = now + d->bus_backoff_ns;
	d->bus_bad_wakeups = 0;
}

static void bus_fault(struct daemon *d, int64_t now, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void bus_fault(struct daemon *d, int64_t now, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(d->bus_error, sizeof d->bus_error, fmt, ap);
	va_end(ap);
	d->count.bus_faults++;
	bus_mark_broken(d, now, 0);
	daemon_log(d, "endocald: LCM bus broken: %s; not polled, recreated in %.2f s", d->bus_error,
	      (double)d->bus_backoff_ns * 1e-9);
	daemon_notify_line(d, 0);
}

/* What the OS lacks for the bus of lcm.url that failed with rc: bus_error (the journal's
 * sentence) and bus_remedy (the short form for the STATUS line), each with the command
 * that fixes it. */
static void bus_what_is_missing(struct daemon *d, int rc)
{
	struct mroute_info mi;
	char why[BUS_TEXT_LEN];
	int mr = mroute_check(MROUTE_TABLE, d->cfg.lcm_url, &mi, why, sizeof why);
	if (mr == EC_ENOTFOUND && mi.group[0]) {
		set_text(d->bus_remedy, sizeof d->bus_remedy, "no route to %s: ip route add %s/32 dev lo src 127.0.0.1",
			 mi.group, mi.group);
		set_text(d->bus_error, sizeof d->bus_error,
			 "%s: LCM udpm needs one; run 'ip route add %s/32 dev lo src 127.0.0.1' (what "
			 "endocal-lcm-route.service does at boot)", why, mi.group);
	} else if (mr == EC_OK && mi.group[0]) {
		set_text(d->bus_remedy, sizeof d->bus_remedy, "%s routed via %s but LCM fails: ip route replace %s/32 dev lo src 127.0.0.1",
			 mi.group, mi.iface, mi.group);
		set_text(d->bus_error, sizeof d->bus_error,
			 "LCM at '%s' fails (%s) although %s; its looped-back datagrams must come from 127.0.0.1 "
			 "(the unit's IPAddressAllow=): run 'ip route replace %s/32 dev lo src 127.0.0.1'",
			 d->cfg.lcm_url, ec_name(rc), why, mi.group);
	} else if (mr == EC_ESYS && mi.group[0]) {
		set_text(d->bus_remedy, sizeof d->bus_remedy, "LCM fails and %s", why);
		set_text(d->bus_error, sizeof d->bus_error,
			 "LCM at '%s' fails (%s) and %s (LCM reads it too: no ProcSubset=pid in the unit)",
			 d->cfg.lcm_url, ec_name(rc), why);
	} else {
		set_text(d->bus_remedy, sizeof d->bus_remedy, "LCM at '%s' cannot be opened (%s)", d->cfg.lcm_url, ec_name(rc));
		set_text(d->bus_error, sizeof d->bus_error, "LCM at '%s' cannot be opened (%s; LCM's own message is above)",
			 d->cfg.lcm_url, ec_name(rc));
	}
}

void daemon_bus_unavailable(struct daemon *d, int64_t now, int rc)
{
	bus_mark_broken(d, now, 1);
	bus_what_is_missing(d, rc);
	daemon_log(d, "endocald: LCM bus DOWN: %s; tracking goes on, no LCM messages until it is fixed, retried in %.2f s "
		   "and then every %.0f s at most", d->bus_error, (double)d->bus_backoff_ns * 1e-9, (double)BUS_RETRY_MAX_NS * 1e-9);
	daemon_notify_line(d, 0);
}

/* Recovery path (allocates: LCM's own set-up). The old bus is closed first, so that a
 * recreation that fails leaves no bus (publishing counts errors) rather than the
 * broken one. */
void daemon_bus_recreate(struct daemon *d, int64_t now)
{
	d->bus_decode_errors_before += d->bus.decode_errors;
	bus_close(&d->bus);
	struct sched_param saved;
	int policy = daemon_sched_normal_begin(&saved);   /* LCM makes its receive thread here */
	int rc = bus_open(&d->bus, d->cfg.lcm_url);
	if (rc == EC_OK) {
		rc = bus_subscribe(&d->bus, BUS_CH_COMMAND, BUS_T_COMMAND, daemon_on_command, d);
		if (rc != EC_OK)
			bus_close(&d->bus);
	}
	daemon_sched_normal_end(d, policy, &saved);
	if (rc != EC_OK) {
		d->bus_backoff_ns = d->bus_backoff_ns * 2 > BUS_RETRY_MAX_NS ? BUS_RETRY_MAX_NS : d->bus_backoff_ns * 2;
		d->bus_retry_ns = now + d->bus_backoff_ns;
		if (d->bus_os_missing)
			bus_what_is_missing(d, rc);
		daemon_log(d, "endocald: LCM bus not recreated at '%s' (%s), broken for %.1f s%s%s: next try in %.2f s",
		      d->cfg.lcm_url, ec_name(rc), (double)(now - d->bus_broken_since_ns) * 1e-9,
		      d->bus_os_missing ? ": " : "", d->bus_os_missing ? d->bus_error : "",
		      (double)d->bus_backoff_ns * 1e-9);
		if (d->bus_os_missing)
			daemon_notify_line(d, 0);
		return;
	}
	d->count.bus_recreated++;
	d->bus_broken = 0;
	d->bus_os_missing = 0;
	d->bus_watchdog_withheld = 0;
	daemon_log(d, "endocald: LCM bus recreated at '%s' after %.1f s broken (%s)", d->cfg.lcm_url,
	      (double)(now - d->bus_broken_since_ns) * 1e-9, d->bus_error);
	daemon_notify_line(d, 0);
}

/* The bus fd was reported ready (revents != 0). */
void daemon_handle_bus(struct daemon *d, short revents, int64_t now)
{
	if (revents & (POLLERR | POLLHUP | POLLNVAL)) {
		/* not handed to LCM: with its fd in that state it may read garbage or crash */
		bus_fault(d, now, "poll() reports %s on the LCM fd %d",
			  revents & POLLNVAL ? "POLLNVAL" : revents & POLLERR ? "POLLERR" : "POLLHUP", bus_fd(&d->bus));
		return;
	}
	int handled = 0, rc = EC_OK;
	while (handled < MAX_BUS_PER_STEP && (rc = bus_handle(&d->bus)) == EC_OK)
		handled++;
	if (handled > 0) {
		d->bus_bad_wakeups = 0;
		return;
	}
	/* ready and nothing delivered: once is a race, every time is a spin */
	if (++d->bus_bad_wakeups >= DAEMON_BUS_BAD_WAKEUPS)
		bus_fault(d, now, "LCM fd %d ready %u times in a row without a message (last: %s)", bus_fd(&d->bus),
			  d->bus_bad_wakeups, rc == EC_ESYS ? "lcm_handle failed" : "nothing to read");
}

