/*
 * ndi_track.c — tracking in the Polaris driver (ndi_driver.h): request pacing,
 * request/reply pairing, the frame-number map, and the frames queued.
 *
 * Tracking requests go out back to back (the next one when the reply is in), but at
 * least ASK_SPACING of a period apart, so no frame can be skipped as long as a reply
 * takes less than a period (at 115200 baud a BX reply of 2 tools takes 8 ms on the
 * wire) and a fast device is not polled in a busy loop. A reply repeating the last
 * frame number is counted (frames_repeated) and only feeds the map. The spacing is not
 * a divisor of the period, so requests fall at every phase of the device's frame.
 *
 * Pairing (push_out, pop_out, after_tracking_reply): a timed-out tracking request
 * stays outstanding, a reply answers the oldest outstanding request, and no request is
 * sent while others are outstanding after a reply, so a late reply is timed from its
 * own request and the driver never runs one reply behind.
 *
 * Frame-number map (map_update): each request bounds the device's frame phase from
 * below; t_frame = the tightest bound + index * period. It depends on when requests
 * were sent, not on when replies came, so reply length and arrival jitter do not
 * reach the pose time; t_frame <= t_arrival.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"
#include "ndi_driver_internal.h"

#define ASK_SPACING 0.27         /* of a period: least time between two tracking requests */
#define MAP_DRIFT 200e-6         /* the map's bound sinks by 200 ppm of the elapsed time */

static const char *const tx_firmware[] = NDI_DRIVER_TX_FIRMWARE;

static int firmware_wants_tx(const char *fw)
{
	for (size_t i = 0; i < sizeof tx_firmware / sizeof tx_firmware[0]; i++)
		if (!strcmp(fw, tx_firmware[i]))
			return 1;
	return 0;
}


int64_t ndi_driver_round_trip_wire_ns(enum ndi_track_mode mode, uint32_t n_tools, long baud)
{
	if (baud <= 0)
		return 0;
	/* request "BX:0801" + CRC + CR = 12; BX reply: header 6, count 1, per valid tool
	 * handle + status + 32 + 8, system status 2, CRC 2; TX reply: count 2, per tool handle
	 * 2 + transform 51 + port status 8 + frame 8 + LF, system status 4, CRC 4, CR */
	int64_t bytes = 12 + (mode == NDI_TRACK_TX ? 2 + 70 * (int64_t)n_tools + 9 : 8 + 1 + 42 * (int64_t)n_tools + 2);
	return bytes * 10 * 1000000000LL / baud;
}

void ndi_drv_enter_tracking(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_TRACKING);
	const uint32_t n_tools = ndi_driver_n_tools(d);
	const long line_baud = d->port.ops->no_line ? 0 : d->port.baud;
	const int64_t tx_ns = ndi_driver_round_trip_wire_ns(NDI_TRACK_TX, n_tools, line_baud);
	const int tx_fits = (double)tx_ns <= NDI_DRIVER_LINK_SHARE * (double)d->cfg.frame_period_ns;
	if (d->cfg.mode == NDI_TRACK_BX || d->cfg.mode == NDI_TRACK_TX) {
		d->mode_active = d->cfg.mode;
		if (d->cfg.mode == NDI_TRACK_TX && !tx_fits)
			ndi_drv_log(d, "TX forced: a TX round trip with %u tool(s) takes %.1f ms at %ld baud, more than "
				       "%.0f%% of a frame: frames will be lost",
				    (unsigned)n_tools, (double)tx_ns / 1e6, line_baud, 100 * NDI_DRIVER_LINK_SHARE);
	} else if (n_tools >= 3 && firmware_wants_tx(d->firmware)) {
		d->mode_active = tx_fits ? NDI_TRACK_TX : NDI_TRACK_BX;
		if (!tx_fits)
			ndi_drv_log(d, "firmware '%s' is listed for TX, but TX with %u tools takes %.1f ms at %ld baud, "
				       "more than %.0f%% of a frame: BX kept (a faster rate or TCP carries TX)",
				    d->firmware, (unsigned)n_tools, (double)tx_ns / 1e6, line_baud,
				    100 * NDI_DRIVER_LINK_SHARE);
	} else {
		d->mode_active = NDI_TRACK_BX;
	}
	d->session++;
	d->have_frame = 0;
	d->map_valid = 0;
	d->frame_index = 0;
	d->fails = 0;
	d->reply_slow = 0;
	d->ask_late = 0;
	d->break_tries = 0;
	d->count.setups++;
	d->backoff_ns = (int64_t)d->cfg.backoff_min_ms * MS;
	char link[32];
	if (d->port.ops->no_line)
		snprintf(link, sizeof link, "over %s", d->port.ops->name);
	else
		snprintf(link, sizeof link, "at %ld baud", d->port.baud);
	ndi_drv_log(d, "tracking with %s %s, %u tool(s), firmware '%s'", d->mode_active == NDI_TRACK_TX ? "TX" : "BX",
		    link, (unsigned)ndi_driver_n_tools(d), d->firmware);
	d->next_ask_ns = now;
	d->deadline_ns = now;
}

/* ---- request/reply pairing ------------------------------------------------------- */

/* The Combined API has no request numbers: replies come in the order of the requests,
 * and a request the device dropped is never answered. A timed-out request therefore
 * stays outstanding (it may still be answered, late), and each tracking reply is taken
 * as the answer to the oldest outstanding request: if that request was in fact dropped,
 * the reply answers a later one, sent later, so the oldest send time is still a true
 * lower bound for the frame map (map_update) - only a looser one. */
static void push_out(struct ndi_driver *d, int64_t sent)
{
	if (d->n_out < NDI_DRIVER_OUTSTANDING)
		d->out_ns[d->n_out] = sent;
	if (d->n_out < UINT32_MAX)
		d->n_out++;
}

/* Send time of the oldest outstanding request, which the reply just read answers (or
 * one sent after it); removed from the list. n_out > 0. */
static int64_t pop_out(struct ndi_driver *d)
{
	int64_t sent = d->out_ns[0];
	uint32_t kept = d->n_out < NDI_DRIVER_OUTSTANDING ? d->n_out : NDI_DRIVER_OUTSTANDING;
	memmove(d->out_ns, d->out_ns + 1, (kept - 1) * sizeof d->out_ns[0]);
	if (d->n_out > NDI_DRIVER_OUTSTANDING) /* the next one's time is unknown: an earlier one */
		d->out_ns[NDI_DRIVER_OUTSTANDING - 1] = d->out_ns[NDI_DRIVER_OUTSTANDING - 2];
	d->n_out--;
	return sent;
}

/* While draining: a reply timeout after the last byte, at most drain_limit_ns. */
int64_t ndi_drv_drain_deadline_ns(const struct ndi_driver *d)
{
	int64_t q = d->last_rx_ns + ndi_drv_timeout_ns(d, 0);
	return q < d->drain_limit_ns ? q : d->drain_limit_ns;
}

static void ask_frame(struct ndi_driver *d, int64_t now)
{
	d->attempt = 0;
	d->ask_late = now - d->next_ask_ns > d->cfg.frame_period_ns / 2;
	d->sent_ns = now;
	push_out(d, now);
	if (d->mode_active == NDI_TRACK_TX)
		ndi_drv_send_cmd(d, "TX:0801", NDI_REPLY_TX, 0, now);
	else
		ndi_drv_send_cmd(d, "BX:0801", NDI_REPLY_BX, 0, now);
}

/* ---- tracking replies ------------------------------------------------------------ */

static void queue_frame(struct ndi_driver *d, const struct ndi_frame *f)
{
	if (d->q_len == NDI_DRIVER_QUEUE) {
		d->q_head = (d->q_head + 1) % NDI_DRIVER_QUEUE;
		d->q_len--;
		d->count.frames_overrun++;
	}
	d->queue[(d->q_head + d->q_len) % NDI_DRIVER_QUEUE] = *f;
	d->q_len++;
	d->count.frames++;
}

static int tool_of_handle(const struct ndi_driver *d, uint8_t h)
{
	for (uint32_t i = 0; i < d->cfg.n_roms; i++)
		if (d->handle[i] == h)
			return (int)i;
	for (uint32_t k = 0; k < d->n_wired; k++)
		if (d->wired_handle[k] == h)
			return (int)(d->cfg.n_roms + k);
	return -1;
}

static struct ec_quat normalized(struct ec_quat q)
{
	double n = sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
	if (!(n > 0.5 && n < 1.5))
		return q; /* leave an implausible value visible rather than invent one */
	return (struct ec_quat){q.w / n, q.x / n, q.y / n, q.z / n};
}

/*
 * Frame-number map. A request sent at s that returns frame index k proves that frame
 * k + 1 had not begun at s (the device handles the request after it was sent), so
 * with frame k current from phi + k P on: phi > s - (k + 1) P. The driver keeps the
 * largest such lower bound L over all requests (repeats included) and reports
 * t_frame = L + k P. Requests fall at every phase of the device frame (ASK_SPACING is
 * no divisor of the period), so L comes within a fraction of a millisecond of phi. An
 * upper bound would need the unknown delay until the device reads the request, so none
 * is used. L sinks by MAP_DRIFT of the elapsed time, so that a device clock running
 * fast against the host's is followed; a slow one pushes L up by itself.
 */
static void map_update(struct ndi_driver *d, int64_t sent, uint64_t idx)
{
	const double P = (double)d->cfg.frame_period_ns;
	double lo = (double)sent - (double)(idx + 1) * P;
	if (d->map_valid) {
		d->map_lo_ns -= MAP_DRIFT * (double)(sent - d->map_last_ns);
		if (lo > d->map_lo_ns)
			d->map_lo_ns = lo;
	} else {
		d->map_lo_ns = lo;
		d->map_valid = 1;
	}
	d->map_last_ns = sent;
}

/* Next request: back to back, but not sooner than ASK_SPACING after the last one. */
static void schedule_ask(struct ndi_driver *d, int64_t now, int64_t spacing)
{
	int64_t next = d->sent_ns + spacing;
	d->next_ask_ns = next > now ? next : now;
	d->deadline_ns = d->next_ask_ns;
}

/* Draining: the reply to the oldest outstanding request is awaited (waiting stays set,
 * so that a reply that comes bad or stops half way is rejected, counted and retried as
 * any other: it answered that request), with the drain's deadline instead of a reply
 * timeout; when it passes, ndi_drv_track_timer writes the requests off. */
static void keep_draining(struct ndi_driver *d, int64_t now)
{
	if (!d->draining) {
		d->draining = 1;
		d->drain_limit_ns = now + (int64_t)(d->n_out < 64 ? d->n_out : 64) * ndi_drv_timeout_ns(d, 0);
	}
	d->waiting = 1; /* the parser still expects the tracking reply */
	d->deadline_ns = ndi_drv_drain_deadline_ns(d);
}

/* After a tracking reply: the next request, or - when requests are still unanswered
 * (one timed out and was re-sent, and this was the late reply to it) - none until they
 * are answered or a reply timeout of silence has passed (then they are written off):
 * a request sent now would be answered by a reply still due, and be one behind for
 * good. Each outstanding request gets at most one reply timeout in all. */
static void after_tracking_reply(struct ndi_driver *d, int64_t now, int64_t spacing)
{
	if (d->n_out == 0) {
		d->draining = 0;
		schedule_ask(d, now, spacing);
		return;
	}
	keep_draining(d, now);
}

/* The health counts of a new frame: system status bits, per tool valid/missing and
 * the volume bits of its port status. */
static void note_health(struct ndi_driver *d, const struct ndi_frame *f)
{
	struct ndi_driver_health *h = &d->health;
	h->system_status = f->system_status;
	h->frames++;
	for (int b = 0; b < NDI_SYS_BITS; b++)
		if (f->system_status & (1u << b))
			h->sys_frames[b]++;
	for (uint32_t i = 0; i < f->n_tools; i++) {
		const struct ndi_tool_sample *s = &f->tool[i];
		if (s->tool < 0 || s->tool >= NDI_MAX_TOOLS) {
			h->foreign_samples++;
			continue;
		}
		struct ndi_tool_health *t = &h->tool[s->tool];
		t->status = s->status;
		t->port_status = s->port_status;
		if (s->status == NDI_HANDLE_VALID)
			t->valid++;
		else if (s->status == NDI_HANDLE_MISSING)
			t->missing++;
		else
			t->disabled++;
		if (s->port_status & NDI_PORT_OUT_OF_VOLUME)
			t->out_of_volume++;
		if (s->port_status & NDI_PORT_PARTIALLY_IN_VOLUME)
			t->partially_in_volume++;
	}
}

/* A tracking reply: returns 1 when a new frame was queued. */
int ndi_drv_on_tracking_reply(struct ndi_driver *d, const struct ndi_reply *r, int64_t now)
{
	const int64_t P = d->cfg.frame_period_ns;
	const int64_t spacing = (int64_t)((double)P * ASK_SPACING);
	if (d->n_out > 1)
		d->count.late_replies++;
	/* the send time of the request this reply answers, or of an earlier one */
	const int64_t sent = d->n_out > 0 ? pop_out(d) : d->sent_ns;
	int have_fn = 0;
	uint32_t fn = 0;
	for (uint32_t i = 0; i < r->n_handles; i++)
		if (r->tool[i].status != NDI_HANDLE_DISABLED) {
			fn = r->tool[i].frame;
			have_fn = 1;
			break;
		}
	d->fails = 0;
	int slow = now - sent > P / 2;
	int stalled = slow || d->reply_slow || d->ask_late;
	d->reply_slow = slow;
	if (have_fn && d->have_frame) {
		int32_t delta = ndi_proto_frame_delta(d->last_frame, fn);
		if (delta == 0) {
			d->count.frames_repeated++;
			map_update(d, sent, d->frame_index);
			after_tracking_reply(d, now, spacing);
			return 0;
		}
		if (delta < 0 || delta > 60 * 3600) {
			/* the counter restarted behind our back: a new time base */
			ndi_drv_log(d, "frame counter jumped from %08X to %08X: map restarted", (unsigned)d->last_frame,
			      (unsigned)fn);
			d->map_valid = 0;
			d->session++;
			d->frame_index = 0;
		} else {
			d->frame_index += (uint64_t)delta;
			d->count.frames_lost += (uint64_t)(delta - 1);
			if (stalled)
				d->count.frames_lost_stalled += (uint64_t)(delta - 1);
		}
	} else if (!have_fn && d->have_frame) {
		d->frame_index++;
	}
	int first_of_session = !d->have_frame;
	d->have_frame = 1;
	d->last_frame = fn;

	double tf;
	if (have_fn) {
		map_update(d, sent, d->frame_index);
		tf = d->map_lo_ns + (double)d->frame_index * (double)P;
	} else {
		tf = (double)sent; /* no frame number without a tool: the request time */
	}

	struct ndi_frame f;
	f.frame = fn;
	f.frame_index = d->frame_index;
	f.session = d->session;
	f.t_arrival_ns = now;
	f.t_frame_ns = (int64_t)tf;
	if (f.t_frame_ns > now)
		f.t_frame_ns = now;
	if (first_of_session && d->last_t_frame_ns > 0 && f.t_frame_ns > d->last_t_frame_ns) {
		/* a new session (reconnect, restart): the periods since the last frame had none */
		int64_t gap = (f.t_frame_ns - d->last_t_frame_ns + P / 2) / P - 1;
		if (gap > 0)
			d->count.frames_lost_down += (uint64_t)gap;
	}
	d->last_t_frame_ns = f.t_frame_ns;
	f.system_status = r->system_status;
	f.binary = r->kind == NDI_REPLY_BX;
	f.n_tools = r->n_handles;
	for (uint32_t i = 0; i < r->n_handles; i++) {
		struct ndi_tool_sample *s = &f.tool[i];
		const struct ndi_handle_data *h = &r->tool[i];
		s->tool = tool_of_handle(d, h->handle);
		s->handle = h->handle;
		s->status = h->status;
		s->port_status = h->port_status;
		s->T_tracker_from_tool = h->T_tracker_from_tool;
		if (h->status == NDI_HANDLE_VALID)
			s->T_tracker_from_tool.q = normalized(h->T_tracker_from_tool.q);
		s->rms_mm = h->rms_mm;
		if (h->status == NDI_HANDLE_MISSING)
			d->count.tools_missing++;
	}
	if (r->system_status & NDI_SYS_TOO_MUCH_IR)
		d->count.too_much_ir++;
	note_health(d, &f);
	queue_frame(d, &f);
	after_tracking_reply(d, now, have_fn ? spacing : P);
	return 1;
}

/* A tracking request failed (timeout, bad reply, device error). */
void ndi_drv_tracking_failed(struct ndi_driver *d, int64_t now, int status, const char *why)
{
	d->waiting = 0;
	d->quiet_wait = 0;
	d->reply_slow = 1; /* frames skipped until the next good reply are the fault's */
	/* a bad or partial reply, or an ERRORxx, answered the oldest outstanding request; a
	 * timed-out one stays outstanding: its reply may still come */
	if (status != EC_ETIMEOUT && d->n_out > 0)
		pop_out(d);
	d->fails++;
	if (d->fails > d->cfg.retries) {
		ndi_drv_go_reconnect(d, now, status, why);
		return;
	}
	d->count.retries++;
	ndi_proto_flush(&d->parser);
	d->next_ask_ns = now;
	d->deadline_ns = now;
	if (d->draining) {
		/* a bad reply while draining: the retry goes out at once when it was the last
		 * one due, else once the others are answered or written off */
		if (d->n_out == 0)
			d->draining = 0;
		else
			keep_draining(d, now);
	}
}

/* The tracking timer: the end of a drain (the requests still outstanding written off),
 * then the next request when it is due. */
void ndi_drv_track_timer(struct ndi_driver *d, int64_t now)
{
	if (d->draining) {
		int64_t until = ndi_drv_drain_deadline_ns(d);
		if (now < until) {
			d->deadline_ns = until;
			return;
		}
		/* silence: the requests still outstanding were dropped by the device */
		d->count.requests_written_off += d->n_out;
		d->n_out = 0;
		d->draining = 0;
		d->waiting = 0;
		ndi_proto_flush(&d->parser);
	}
	if (!d->waiting && now >= d->next_ask_ns)
		ask_frame(d, now);
}
