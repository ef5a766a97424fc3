/*
 * ndi_setup.c — the Polaris driver's set-up sequence and its event dispatch
 * (ndi_driver.h): PROBE (INIT at 9600), BREAK and WAIT_RESET, COMM and the host switch,
 * VER, FREE (PHSR:01, PHF), LOAD (PHRQ, PVWR chunks, PINIT, PENA per ROM), WIRED
 * (ndi_wired.c), START (TSTART); then ndi_track.c. Every reply and timer goes through ndi_drv_on_reply and
 * ndi_drv_on_timer, which dispatch by state. Escalation: a command is re-sent up to
 * `retries` times; then in set-up a serial break (the device restarts at 9600 and says
 * RESET), and after `retries` breaks, or while tracking, a reconnect.
 */
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"
#include "ndi_driver_internal.h"

/* INIT after a RESET (step 2 of WAIT_RESET). */
static void send_init_after_reset(struct ndi_driver *d, int64_t now)
{
	d->step = 2;
	d->attempt = 0;
	ndi_drv_send_cmd(d, "INIT:", NDI_REPLY_OKAY, 1, now);
}

static void enter_ver(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_VER);
	ndi_drv_send_cmd(d, "VER:0", NDI_REPLY_VER, 0, now);
}

static void enter_comm(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_COMM);
	if (d->baud_target == 9600 || d->port.ops->no_line) {
		/* no line rate to change (at 9600 already, or a network link) */
		enter_ver(d, now);
		return;
	}
	char cmd[16];
	snprintf(cmd, sizeof cmd, "COMM:%c0000", ndi_proto_comm_code(d->baud_target));
	ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 1, now);
}

static void send_load_step(struct ndi_driver *d, int64_t now);

static void enter_load(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_LOAD);
	d->tool_i = 0;
	d->step = 0;
	send_load_step(d, now);
}

static void send_free_step(struct ndi_driver *d, int64_t now)
{
	/* step 0: PHSR:01; step k >= 1: PHF for free_handle[k - 1] */
	if (d->step == 0) {
		ndi_drv_send_cmd(d, "PHSR:01", NDI_REPLY_PHSR, 0, now);
		return;
	}
	if ((uint32_t)d->step > d->n_free) {
		enter_load(d, now);
		return;
	}
	char cmd[16];
	snprintf(cmd, sizeof cmd, "PHF:%02X", d->free_handle[d->step - 1]);
	d->attempt = 0;
	ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 0, now);
}

void ndi_drv_enter_start(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_START);
	ndi_drv_send_cmd(d, "TSTART:", NDI_REPLY_OKAY, 1, now);
}

static void send_load_step(struct ndi_driver *d, int64_t now)
{
	char cmd[32];
	if (d->tool_i >= d->cfg.n_roms) {
		ndi_drv_enter_wired(d, now);
		return;
	}
	uint32_t t = d->tool_i;
	d->attempt = 0;
	switch (d->step) {
	case 0:
		d->chunk_i = 0;
		ndi_drv_send_cmd(d, "PHRQ:*********1****", NDI_REPLY_PHRQ, 0, now);
		return;
	case 1: {
		int n = ndi_proto_encode_pvwr(d->cmd, sizeof d->cmd, d->handle[t], d->chunk_i * NDI_ROM_CHUNK,
					      d->rom[t] + d->chunk_i * NDI_ROM_CHUNK);
		if (n < 0) {
			ndi_drv_go_reconnect(d, now, n, "tracker: cannot encode PVWR");
			return;
		}
		ndi_drv_send_encoded(d, n, NDI_REPLY_OKAY, 0, now);
		return;
	}
	case 2:
		snprintf(cmd, sizeof cmd, "PINIT:%02X", d->handle[t]);
		ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 1, now);
		return;
	default:
		snprintf(cmd, sizeof cmd, "PENA:%02XD", d->handle[t]);
		ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 1, now);
		return;
	}
}

static void parse_firmware(struct ndi_driver *d, const char *text)
{
	const char *k = strstr(text, "Freeze Tag:");
	d->firmware[0] = '\0';
	if (!k)
		return;
	k += strlen("Freeze Tag:");
	while (*k == ' ')
		k++;
	size_t n = strcspn(k, "\n");
	while (n > 0 && k[n - 1] == ' ')
		n--;
	if (n >= sizeof d->firmware)
		n = sizeof d->firmware - 1;
	memcpy(d->firmware, k, n);
	d->firmware[n] = '\0';
}

static void escalate(struct ndi_driver *d, int64_t now, int status)
{
	char why[NDI_DRIVER_LOG_MAX];
	snprintf(why, sizeof why, "tracker: no valid reply to %.*s in state %s", 12, d->cmd,
		 ndi_driver_state_name(d->state));
	for (char *c = why; *c; c++)
		if (*c == '\r' || *c == '\n')
			*c = ' ';
	if (d->state == NDI_STATE_TRACKING) {
		ndi_drv_tracking_failed(d, now, status, why);
		return;
	}
	d->last_status = status;
	if (d->state == NDI_STATE_VER && d->baud_target != 115200) {
		/* the adapter took the rate but the line does not work at it */
		ndi_drv_log(d, "tracker: no answer at %ld baud; falling back to 115200", d->baud_target);
		d->baud_target = 115200;
	}
	ndi_drv_go_break(d, now, why);
}

/* A retry of the current command, or escalation when retries are used up. */
static void retry_or_escalate(struct ndi_driver *d, int64_t now, int status)
{
	if (d->state == NDI_STATE_TRACKING) {
		escalate(d, now, status);
		return;
	}
	int max_attempts = 1 + d->cfg.retries;
	if (d->state == NDI_STATE_PROBE)
		max_attempts = 1; /* at 9600 a silent device needs a break, not patience */
	if (d->attempt < max_attempts)
		ndi_drv_resend(d, now);
	else
		escalate(d, now, status);
}

static void on_device_error(struct ndi_driver *d, int64_t now)
{
	unsigned code = d->parser.device_error;
	d->count.device_errors++;
	char why[NDI_DRIVER_LOG_MAX];
	snprintf(why, sizeof why, "tracker: ERROR%02X (%s) in state %s", code, ndi_proto_device_error_text(code),
		 ndi_driver_state_name(d->state));
	d->waiting = 0;
	if (d->state == NDI_STATE_TRACKING) {
		ndi_drv_set_error(d, EC_EDEVICE, "%s", why);
		ndi_drv_tracking_failed(d, now, EC_EDEVICE, why);
		return;
	}
	if (d->state == NDI_STATE_COMM && code == 0x06 && d->baud_target != 115200) {
		ndi_drv_set_error(d, EC_EDEVICE, "%s: falling back to 115200 baud", why);
		d->baud_target = 115200;
		enter_comm(d, now);
		return;
	}
	if (d->state == NDI_STATE_WIRED && d->step > 0) {
		ndi_drv_log(d, "%s", why);
		ndi_drv_wired_error(d, code, now);
		return;
	}
	if (d->state == NDI_STATE_FREE && d->step > 0) {
		/* a handle that cannot be freed is not worth a reset: go on */
		ndi_drv_log(d, "%s: ignored", why);
		d->step++;
		send_free_step(d, now);
		return;
	}
	ndi_drv_set_error(d, EC_EDEVICE, "%s", why);
	ndi_drv_go_break(d, now, why);
}

static void on_okay_like(struct ndi_driver *d, const struct ndi_reply *r, int64_t now)
{
	switch (d->state) {
	case NDI_STATE_PROBE:
		enter_comm(d, now);
		return;
	case NDI_STATE_WAIT_RESET:
		if (d->step == 2)
			enter_comm(d, now);
		return;
	case NDI_STATE_COMM:
		/* the device has answered at the old rate and switches first */
		d->waiting = 0;
		d->settle = 1;
		d->step = 1;
		d->deadline_ns = now + (int64_t)d->cfg.comm_switch_ms * MS;
		return;
	case NDI_STATE_FREE:
		d->step++;
		send_free_step(d, now);
		return;
	case NDI_STATE_LOAD: {
		uint32_t t = d->tool_i;
		if (d->step == 1) {
			d->chunk_i++;
			if (d->chunk_i * NDI_ROM_CHUNK < d->rom_len[t]) {
				send_load_step(d, now);
				return;
			}
			d->step = 2;
		} else if (d->step == 2) {
			d->step = 3;
		} else if (d->step == 3) {
			ndi_drv_log(d, "tool %u (%s) on handle %02X", (unsigned)t, d->cfg.rom_path[t], d->handle[t]);
			d->tool_i++;
			d->step = 0;
		}
		send_load_step(d, now);
		return;
	}
	case NDI_STATE_START:
		ndi_drv_enter_tracking(d, now);
		return;
	default:
		(void)r;
		return;
	}
}

void ndi_drv_on_reply(struct ndi_driver *d, int rc, const struct ndi_reply *r, int64_t now)
{
	if (rc == EC_OK && r->kind == NDI_REPLY_RESET) {
		d->count.resets++;
		/* the device reset while the line was still held: release it now */
		if (d->state == NDI_STATE_BREAK && ndi_drv_end_break(d, now) != EC_OK)
			return;
		if (d->state == NDI_STATE_WAIT_RESET && d->step == 0) {
			d->step = 1;
			d->settle = 1;
			d->deadline_ns = now + RESET_SETTLE_NS;
			return;
		}
		/* unasked: the device restarted (power cycle, watchdog); set it up again */
		ndi_drv_log(d, "tracker: unexpected RESET in state %s: setting up again", ndi_driver_state_name(d->state));
		ndi_drv_set_host_baud(d, 9600, now);
		if (d->state == NDI_STATE_RECONNECT)
			return;
		ndi_drv_set_state(d, NDI_STATE_WAIT_RESET);
		d->break_tries = 0;
		d->step = 1;
		d->settle = 1;
		d->deadline_ns = now + RESET_SETTLE_NS;
		return;
	}
	if (!d->waiting) {
		/* while draining, the replies still due for timed-out tracking requests */
		if (d->draining && rc == EC_OK && (r->kind == NDI_REPLY_BX || r->kind == NDI_REPLY_TX))
			ndi_drv_on_tracking_reply(d, r, now);
		return; /* otherwise nothing asked: a late reply to a command given up on */
	}
	if (rc == EC_EDEVICE) {
		on_device_error(d, now);
		return;
	}
	if (rc != EC_OK) {
		d->waiting = 0;
		if (d->parser.resync) {
			ndi_drv_start_quiet(d, now); /* the rest of the reply may still come: let it pass */
			return;
		}
		/* a whole reply was rejected: nothing more comes, ask again now */
		retry_or_escalate(d, now, rc);
		return;
	}
	d->waiting = 0;
	if (r->kind == NDI_REPLY_WARNING)
		ndi_drv_log(d, "tracker: WARNING%02X in state %s", r->warning, ndi_driver_state_name(d->state));
	switch (d->state) {
	case NDI_STATE_VER:
		if (r->kind != NDI_REPLY_VER)
			break;
		parse_firmware(d, r->text);
		ndi_drv_log(d, "firmware: '%s'", d->firmware[0] ? d->firmware : "(no Freeze Tag line)");
		ndi_drv_set_state(d, NDI_STATE_FREE);
		d->n_free = 0;
		send_free_step(d, now);
		return;
	case NDI_STATE_FREE:
		if (d->step == 0) {
			if (r->kind != NDI_REPLY_PHSR)
				break;
			d->n_free = r->n_handles;
			for (uint32_t i = 0; i < r->n_handles; i++)
				d->free_handle[i] = r->phsr[i].handle;
			if (d->n_free)
				ndi_drv_log(d, "freeing %u stale handle(s)", (unsigned)d->n_free);
			d->step = 1;
			send_free_step(d, now);
			return;
		}
		on_okay_like(d, r, now);
		return;
	case NDI_STATE_LOAD:
		if (d->step == 0) {
			if (r->kind != NDI_REPLY_PHRQ)
				break;
			d->handle[d->tool_i] = r->handle;
			d->step = 1;
			d->chunk_i = 0;
			send_load_step(d, now);
			return;
		}
		on_okay_like(d, r, now);
		return;
	case NDI_STATE_TRACKING:
		if (r->kind != NDI_REPLY_TX && r->kind != NDI_REPLY_BX)
			break;
		ndi_drv_on_tracking_reply(d, r, now);
		return;
	case NDI_STATE_WIRED:
		if (r->kind == NDI_REPLY_WARNING)
			break;
		ndi_drv_wired_reply(d, r, now);
		return;
	default:
		on_okay_like(d, r, now);
		return;
	}
	/* a WARNING where data was expected: ask again */
	retry_or_escalate(d, now, EC_EPROTO);
}

/* ---- timers ------------------------------------------------------------------ */

void ndi_drv_on_timer(struct ndi_driver *d, int64_t now)
{
	if (d->quiet_wait) {
		int64_t quiet_until = ndi_drv_quiet_deadline_ns(d);
		if (now < quiet_until) {
			d->deadline_ns = quiet_until;
			return;
		}
		d->quiet_wait = 0;
		retry_or_escalate(d, now, EC_EPROTO);
		return;
	}
	if (d->waiting && d->parser.len > 0 && now - d->last_rx_ns >= ndi_drv_quiet_ns(d) &&
	    now < d->deadline_ns) {
		/* part of a reply came, then silence: a byte was lost; do not wait for the
		 * timeout (the next reply would only complete the broken one) */
		d->count.truncated++;
		d->waiting = 0;
		retry_or_escalate(d, now, EC_EPROTO);
		return;
	}
	if (d->waiting && d->draining) {
		/* no reply to the outstanding requests in time: written off, not retried */
		ndi_drv_track_timer(d, now);
		return;
	}
	if (d->waiting) {
		d->count.timeouts++;
		d->waiting = 0;
		d->last_status = EC_ETIMEOUT;
		retry_or_escalate(d, now, EC_ETIMEOUT);
		return;
	}
	switch (d->state) {
	case NDI_STATE_BREAK:
		ndi_drv_end_break(d, now);
		return;
	case NDI_STATE_WAIT_RESET:
		if (d->step == 0) {
			d->count.timeouts++;
			ndi_drv_go_break(d, now, "tracker: no RESET after the break");
		} else if (d->step == 1) {
			send_init_after_reset(d, now);
		}
		return;
	case NDI_STATE_COMM:
		if (d->settle) {
			d->settle = 0;
			int rc = d->port.ops->set_baud(&d->port, d->baud_target);
			if (rc == EC_EARG && d->baud_target != 115200) {
				ndi_drv_set_error(d, rc, "tracker port: %ld baud not possible on this adapter; using 115200",
					  d->baud_target);
				d->baud_target = 115200;
				ndi_drv_go_break(d, now, "tracker: device left at an unusable rate");
				return;
			}
			if (rc != EC_OK) {
				d->count.port_lost++;
				ndi_drv_go_reconnect(d, now, rc, "tracker port: cannot set the baud rate");
				return;
			}
			ndi_drv_log(d, "baud %ld", d->baud_target);
			enter_ver(d, now);
		}
		return;
	case NDI_STATE_TRACKING:
		ndi_drv_track_timer(d, now);
		return;
	case NDI_STATE_RECONNECT:
		ndi_drv_begin_probe(d, now);
		return;
	default:
		d->deadline_ns = INT64_MAX;
		return;
	}
}

