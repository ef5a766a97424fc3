/*
 * ndi_link.c — the link under the Polaris driver's state machine (ndi_driver.h): a
 * command sent and re-sent with its deadline, the port opened, closed and reopened after
 * a back-off (doubling from backoff_min_ms to backoff_max_ms), the serial break and the
 * host's baud switch, and the wait for a quiet line after a bad reply (the rest of a
 * broken reply must not be taken for the next one). One command is outstanding at a
 * time: the Combined API is request/reply.
 */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"
#include "ndi_driver_internal.h"

/* ---- plumbing ------------------------------------------------------------------- */

void ndi_drv_set_state(struct ndi_driver *d, enum ndi_driver_state s)
{
	if (d->state != s)
		ndi_drv_log(d, "state %s -> %s", ndi_driver_state_name(d->state), ndi_driver_state_name(s));
	d->state = s;
	d->step = 0;
	d->attempt = 0;
	d->waiting = 0;
	d->quiet_wait = 0;
	d->settle = 0;
	d->n_out = 0;
	d->draining = 0;
	d->deadline_ns = INT64_MAX;
}

int ndi_drv_port_open(const struct ndi_driver *d)
{
	return d->port.fd >= 0;
}

/* Writes what is pending; a vanished port sends the driver to RECONNECT. */
void ndi_drv_flush_out(struct ndi_driver *d, int64_t now)
{
	while (d->cmd_sent < d->cmd_len && ndi_drv_port_open(d)) {
		long w = d->port.ops->write(&d->port, d->cmd + d->cmd_sent, d->cmd_len - d->cmd_sent);
		if (w == EC_EAGAIN)
			return;
		if (w < 0) {
			d->count.port_lost++;
			ndi_drv_go_reconnect(d, now, (int)w, "tracker port: write failed");
			return;
		}
		d->cmd_sent += (uint32_t)w;
		d->count.bytes_out += (uint64_t)w;
	}
}

int64_t ndi_drv_timeout_ns(const struct ndi_driver *d, int is_long)
{
	return (int64_t)(is_long ? d->cfg.long_timeout_ms : d->cfg.reply_timeout_ms) * MS;
}

/* Sends d->cmd[0..len) (already encoded), expecting `expect`, deadline by its class. */
void ndi_drv_send_encoded(struct ndi_driver *d, int len, enum ndi_reply_kind expect, int is_long, int64_t now)
{
	d->cmd_len = (uint32_t)len;
	d->cmd_sent = 0;
	d->cmd_expect = expect;
	d->cmd_long = is_long;
	d->attempt++;
	d->waiting = 1;
	d->quiet_wait = 0;
	d->settle = 0;
	ndi_proto_expect(&d->parser, expect);
	d->deadline_ns = now + ndi_drv_timeout_ns(d, is_long);
	ndi_drv_flush_out(d, now);
}

/* Encodes cmd (colon form) and sends it. */
void ndi_drv_send_cmd(struct ndi_driver *d, const char *cmd, enum ndi_reply_kind expect, int is_long,
		     int64_t now)
{
	int n = ndi_proto_encode(d->cmd, sizeof d->cmd, cmd);
	if (n < 0) { /* cannot happen with our own commands; keep the loop alive anyway */
		ndi_drv_go_reconnect(d, now, n, "tracker: internal command encoding failure");
		return;
	}
	ndi_drv_send_encoded(d, n, expect, is_long, now);
}

/* Sends the already encoded command again (a retry). */
void ndi_drv_resend(struct ndi_driver *d, int64_t now)
{
	ndi_proto_flush(&d->parser);
	d->cmd_sent = 0;
	d->attempt++;
	d->waiting = 1;
	d->quiet_wait = 0;
	d->count.retries++;
	ndi_proto_expect(&d->parser, d->cmd_expect);
	d->deadline_ns = now + ndi_drv_timeout_ns(d, d->cmd_long);
	ndi_drv_flush_out(d, now);
}

void ndi_drv_close_port(struct ndi_driver *d)
{
	if (ndi_drv_port_open(d)) {
		if (!d->port.ops->no_line)
			d->port.ops->set_break(&d->port, 0);
		d->port.ops->close(&d->port);
	}
	d->cmd_len = d->cmd_sent = 0;
	ndi_proto_flush(&d->parser);
}

/* Closes the port and arms the reopen timer with the current back-off, doubled next time. */
static void wait_reopen(struct ndi_driver *d, int64_t now)
{
	ndi_drv_close_port(d);
	ndi_drv_set_state(d, NDI_STATE_RECONNECT);
	d->deadline_ns = now + d->backoff_ns;
	d->backoff_ns *= 2;
	if (d->backoff_ns > (int64_t)d->cfg.backoff_max_ms * MS)
		d->backoff_ns = (int64_t)d->cfg.backoff_max_ms * MS;
	if (d->backoff_ns <= 0)
		d->backoff_ns = MS;
}

void ndi_drv_go_reconnect(struct ndi_driver *d, int64_t now, int status, const char *why)
{
	ndi_drv_set_error(d, status, "%s; reconnecting in %lld ms", why, (long long)(d->backoff_ns / MS));
	d->count.reconnects++;
	wait_reopen(d, now);
}

void ndi_drv_set_host_baud(struct ndi_driver *d, long baud, int64_t now)
{
	if (d->port.baud == baud || d->port.ops->no_line)
		return;
	int rc = d->port.ops->set_baud(&d->port, baud);
	if (rc != EC_OK) {
		d->count.port_lost++;
		ndi_drv_go_reconnect(d, now, rc, "tracker port: cannot set the baud rate");
	}
}

/* The pid in FILE (the emulator's, now: it may have been restarted since), else OLD. A
 * break is rare and the file one line: read where the break is sent. */
static int pidfile_pid(const char *file, int old)
{
	FILE *f = fopen(file, "r");
	int pid = 0;
	if (f) {
		if (fscanf(f, "%d", &pid) != 1)
			pid = 0;
		fclose(f);
	}
	return pid > 0 ? pid : old;
}

void ndi_drv_go_break(struct ndi_driver *d, int64_t now, const char *why)
{
	if (d->port.ops->no_line) {
		/* no line, no break: a device that does not answer over the network gets a new
		 * connection (a Vega starts a fresh session for each) */
		char msg[NDI_DRIVER_LOG_MAX];
		snprintf(msg, sizeof msg, "%s (network link: no break, new connection)", why);
		ndi_drv_go_reconnect(d, now, EC_ETIMEOUT, msg);
		return;
	}
	if (d->break_tries > d->cfg.retries) {
		ndi_drv_go_reconnect(d, now, EC_ETIMEOUT, "tracker: no RESET after repeated breaks");
		return;
	}
	ndi_drv_log(d, "%s: sending a serial break", why);
	ndi_drv_set_state(d, NDI_STATE_BREAK);
	d->break_tries++;
	d->count.breaks++;
	d->cmd_len = d->cmd_sent = 0;
	/* the device comes back at 9600 */
	ndi_drv_set_host_baud(d, 9600, now);
	if (d->state != NDI_STATE_BREAK)
		return;
	ndi_proto_flush(&d->parser);
	if (d->break_pidfile[0])
		d->port.break_pid = pidfile_pid(d->break_pidfile, d->port.break_pid);
	int rc = d->port.ops->set_break(&d->port, 1);
	if (rc != EC_OK) {
		d->count.port_lost++;
		ndi_drv_go_reconnect(d, now, rc, "tracker port: cannot send a break");
		return;
	}
	d->settle = 1;
	d->deadline_ns = now + (int64_t)d->cfg.break_ms * MS;
}

/* Releases the break: WAIT_RESET (RESET awaited until reset_timeout_ms, the break count
 * of this set-up kept). EC_OK, or the transport's failure (then RECONNECT). */
int ndi_drv_end_break(struct ndi_driver *d, int64_t now)
{
	int rc = d->port.ops->set_break(&d->port, 0);
	if (rc != EC_OK) {
		d->count.port_lost++;
		ndi_drv_go_reconnect(d, now, rc, "tracker port: cannot end the break");
		return rc;
	}
	int tries = d->break_tries;
	ndi_drv_set_state(d, NDI_STATE_WAIT_RESET);
	d->break_tries = tries;
	ndi_proto_expect(&d->parser, NDI_REPLY_NONE);
	d->deadline_ns = now + (int64_t)d->cfg.reset_timeout_ms * MS;
	return EC_OK;
}

/* The port could not be opened (or connected): counted, said, reopened after the back-off. */
static void open_failed(struct ndi_driver *d, int64_t now, int rc, const char *what)
{
	d->count.open_failures++;
	ndi_drv_set_error(d, rc, "tracker port '%s': %s (%s); retrying in %lld ms", d->port_path, what,
			  d->port.last_errno ? strerror(d->port.last_errno) : ec_strerror(rc),
			  (long long)(d->backoff_ns / MS));
	wait_reopen(d, now);
}

static void start_probe(struct ndi_driver *d, int64_t now)
{
	ndi_proto_flush(&d->parser);
	d->break_tries = 0;
	ndi_drv_set_state(d, NDI_STATE_PROBE);
	ndi_drv_send_cmd(d, "INIT:", NDI_REPLY_OKAY, 1, now);
}

void ndi_drv_begin_probe(struct ndi_driver *d, int64_t now)
{
	d->port.last_errno = 0;
	int rc = d->port.ops->open(&d->port, d->port_path, 9600);
	if (rc == EC_EAGAIN && d->port.ops->finish_open) {
		/* a network connect under way: CONNECT until it completes or times out */
		ndi_drv_set_state(d, NDI_STATE_CONNECT);
		d->deadline_ns = now + (int64_t)d->cfg.connect_timeout_ms * MS;
		return;
	}
	if (rc != EC_OK) {
		open_failed(d, now, rc, ec_strerror(rc));
		return;
	}
	start_probe(d, now);
}

void ndi_drv_connect_event(struct ndi_driver *d, int64_t now, int timed_out)
{
	if (timed_out) {
		d->port.last_errno = ETIMEDOUT;
		d->port.ops->close(&d->port);
		open_failed(d, now, EC_ETIMEOUT, "connect timed out");
		return;
	}
	int rc = d->port.ops->finish_open(&d->port);
	if (rc == EC_EAGAIN)
		return;
	if (rc != EC_OK) {
		open_failed(d, now, rc, "connect failed");
		return;
	}
	ndi_drv_log(d, "connected to %s", d->port_path);
	start_probe(d, now);
}

/* ---- replies in set-up ------------------------------------------------------------ */

/* After a bad reply: wait for quiet_ms of silence, then retry or escalate. */
int64_t ndi_drv_quiet_ns(const struct ndi_driver *d)
{
	if (d->cfg.quiet_ms > 0)
		return (int64_t)d->cfg.quiet_ms * MS;
	/* 20 character times at the current rate, at least 20 ms: USB-serial adapters
	 * deliver in bursts up to their latency timer apart (16 ms on FTDI) */
	long baud = d->port.baud > 0 ? d->port.baud : 9600;
	int64_t q = (int64_t)20 * 10 * 1000000000LL / baud;
	return q > 20 * MS ? q : 20 * MS;
}

/* When the wait for a quiet line gives up: a line that never goes quiet (noise, a
 * babbling adapter) would otherwise hold the driver there for ever, with no timeout
 * counted and no reconnect. The wait is bounded by the command's own reply timeout. */
static int64_t quiet_limit_ns(const struct ndi_driver *d)
{
	return d->quiet_since_ns + ndi_drv_timeout_ns(d, d->cmd_long);
}

/* The next deadline while waiting for quiet: ndi_drv_quiet_ns after the last byte, at most the
 * limit above. */
int64_t ndi_drv_quiet_deadline_ns(const struct ndi_driver *d)
{
	int64_t q = d->last_rx_ns + ndi_drv_quiet_ns(d), lim = quiet_limit_ns(d);
	return q < lim ? q : lim;
}

void ndi_drv_start_quiet(struct ndi_driver *d, int64_t now)
{
	d->quiet_wait = 1;
	d->quiet_since_ns = now;
	d->deadline_ns = ndi_drv_quiet_deadline_ns(d);
}
