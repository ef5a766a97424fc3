/*
 * ndi_driver_internal.h — what the parts of the Polaris driver (ndi_driver.h) share;
 * not for other modules. The driver is one state machine in four files:
 *   ndi_driver.c  configuration (ROM files), the public calls: start/stop, poll glue
 *                 (fd, events, deadline, process, feed), frame queue pop, accessors
 *   ndi_link.c    the link under the state machine: sending a command and its retry,
 *                 the port (open, close, reconnect with back-off), break and baud steps,
 *                 waiting for a quiet line
 *   ndi_setup.c   the set-up sequence (PROBE ... START), replies and timers dispatched
 *                 by state, escalation (retry, break, reconnect)
 *   ndi_wired.c   WIRED: wired (active) tools initialized from the device's own data
 *   ndi_track.c   tracking: request pacing, request/reply pairing, the frame-number
 *                 map, building struct ndi_frame
 * Times are CLOCK_MONOTONIC ns, as in ndi_driver.h. None of these allocates.
 */
#ifndef ENDOCAL_NDI_DRIVER_INTERNAL_H
#define ENDOCAL_NDI_DRIVER_INTERNAL_H

#include <stdint.h>

#include "endocal/ndi_driver.h"

#define MS 1000000LL
#define RESET_SETTLE_NS (100 * MS) /* after RESET, before INIT */

/* ndi_driver.c: a log line through cfg.log (nothing when unset) */
void ndi_drv_log(struct ndi_driver *d, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* the failure kept for ndi_driver_last_error/_status, and logged */
void ndi_drv_set_error(struct ndi_driver *d, int status, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* ndi_link.c */
void ndi_drv_set_state(struct ndi_driver *d, enum ndi_driver_state s);
int ndi_drv_port_open(const struct ndi_driver *d);
void ndi_drv_flush_out(struct ndi_driver *d, int64_t now);
int64_t ndi_drv_timeout_ns(const struct ndi_driver *d, int is_long);
void ndi_drv_send_encoded(struct ndi_driver *d, int len, enum ndi_reply_kind expect, int is_long, int64_t now);
void ndi_drv_send_cmd(struct ndi_driver *d, const char *cmd, enum ndi_reply_kind expect, int is_long,
		      int64_t now);
void ndi_drv_resend(struct ndi_driver *d, int64_t now);
void ndi_drv_close_port(struct ndi_driver *d);
void ndi_drv_go_reconnect(struct ndi_driver *d, int64_t now, int status, const char *why);
void ndi_drv_set_host_baud(struct ndi_driver *d, long baud, int64_t now);
void ndi_drv_go_break(struct ndi_driver *d, int64_t now, const char *why);
int ndi_drv_end_break(struct ndi_driver *d, int64_t now);
void ndi_drv_begin_probe(struct ndi_driver *d, int64_t now);
/* CONNECT: the fd became writable or failed (timed_out 0), or connect_timeout_ms passed
 * (timed_out 1): PROBE once connected, else RECONNECT after the back-off. */
void ndi_drv_connect_event(struct ndi_driver *d, int64_t now, int timed_out);
int64_t ndi_drv_quiet_ns(const struct ndi_driver *d);
int64_t ndi_drv_quiet_deadline_ns(const struct ndi_driver *d);
void ndi_drv_start_quiet(struct ndi_driver *d, int64_t now);

/* ndi_setup.c */
void ndi_drv_on_reply(struct ndi_driver *d, int rc, const struct ndi_reply *r, int64_t now);
void ndi_drv_on_timer(struct ndi_driver *d, int64_t now);

/* ndi_wired.c: WIRED (after LOAD, before START) */
void ndi_drv_enter_wired(struct ndi_driver *d, int64_t now);
/* a reply (EC_OK) in WIRED */
void ndi_drv_wired_reply(struct ndi_driver *d, const struct ndi_reply *r, int64_t now);
/* an ERRORxx in WIRED: that tool is left out (or PHINF's details), the set-up goes on */
void ndi_drv_wired_error(struct ndi_driver *d, unsigned code, int64_t now);
/* START (ndi_setup.c) */
void ndi_drv_enter_start(struct ndi_driver *d, int64_t now);

/* ndi_track.c */
void ndi_drv_enter_tracking(struct ndi_driver *d, int64_t now);
int64_t ndi_drv_drain_deadline_ns(const struct ndi_driver *d);
int ndi_drv_on_tracking_reply(struct ndi_driver *d, const struct ndi_reply *r, int64_t now);
void ndi_drv_tracking_failed(struct ndi_driver *d, int64_t now, int status, const char *why);
void ndi_drv_track_timer(struct ndi_driver *d, int64_t now);

#endif
