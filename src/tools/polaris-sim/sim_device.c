/*
 * sim_device.c — the device model of polaris-sim: what a Polaris answers to each
 * Combined API command (docs/tracker.md lists the subset and the error codes used).
 *
 * Modes: after power-up or a break the device is at 9600 and not initialized (only
 * INIT, COMM, VER are valid: others ERROR10 / 0C); INIT puts it in set-up mode;
 * TSTART in tracking mode, where set-up commands answer ERROR0C and TX/BX answer with
 * the tools' poses at the current 60 Hz frame.
 *
 * Frame clock: tick = floor((now - t_boot) * rate); frame = frame_base + tick (32-bit,
 * wraps). Motion time counts frame ticks from the first tracking reply (TX/BX) after the
 * first TSTART, the first frame the host sees, and continues across resets (breaks,
 * power cycles: the tools go on moving), so tool poses are those of the trajectory at
 * k / rate for tick k: exact rows. A new TCP client (motion_restart) starts the motion
 * again at its first tracking reply, as a new emulator process would: each connection
 * replays the session from its start. (Counted from TSTART's own tick instead, the
 * motion ran ahead of a camera that starts its session at the first frame the driver
 * sees by the ticks between TSTART and the first reply: one frame after a TCP
 * reconnect, and a joint time-offset estimate of -14.7 ms there.)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_proto.h"
#include "sim.h"

uint64_t sim_rand(struct sim_device *d)
{
	/* xorshift64*: reproducible from --seed */
	uint64_t x = d->rng;
	x ^= x >> 12;
	x ^= x << 25;
	x ^= x >> 27;
	d->rng = x;
	return x * 0x2545F4914F6CDD1DULL;
}

double sim_uniform(struct sim_device *d)
{
	return (double)(sim_rand(d) >> 11) / 9007199254740992.0;
}

static int64_t tick_of(const struct sim_device *d, int64_t now_ns)
{
	return (int64_t)floor((double)(now_ns - d->t_boot_ns) * d->rate_hz * 1e-9);
}

/* motion ticks: frames since the first TSTART, continuous across resets */
static int64_t motion_origin, motion_carry;

static int64_t motion_ticks(const struct sim_device *d, int64_t now_ns)
{
	return motion_carry + tick_of(d, now_ns) - motion_origin;
}

uint32_t sim_device_frame(const struct sim_device *d, int64_t now_ns)
{
	return d->frame_base + (uint32_t)tick_of(d, now_ns);
}

double sim_device_track_time(const struct sim_device *d, int64_t now_ns)
{
	if (!d->have_tracked)
		return -1;
	return (double)(now_ns - d->t_track0_ns) / 1e9;
}

void sim_device_reset(struct sim_device *d, int64_t now_ns)
{
	if (d->have_tracked)
		motion_carry = motion_ticks(d, now_ns);
	motion_origin = 0;
	d->baud = 9600;
	d->initialized = 0;
	d->tracking = 0;
	d->t_boot_ns = now_ns;
	d->frame_base = d->frame_start;
	d->next_tool = 0;
	memset(d->h, 0, sizeof d->h);
	/* wired tools are found again at every power-up: a handle each, their SROM read from
	 * the tool (64 bytes here), waiting for PINIT */
	for (int i = 0; i < d->active && i < SIM_MAX_HANDLES; i++) {
		struct sim_handle *w = &d->h[i + 1];
		w->used = 1;
		w->wired = i + 1;
		w->tool = -1;
		w->rom_bytes = 64;
		for (int k = 0; k < 64; k++)
			w->rom[k] = (uint8_t)(0xA0 + i + k);
	}
	d->st.tracking = 0;
	d->st.baud = 9600;
}

void sim_device_boot(struct sim_device *d, int64_t now_ns)
{
	motion_carry = 0;
	sim_device_reset(d, now_ns);
	for (int i = d->active; i < d->active + d->stale_at_boot && i < SIM_MAX_HANDLES; i++) {
		d->h[i + 1].used = 1;
		d->h[i + 1].stale = 1;
		d->h[i + 1].tool = -1;
	}
}

/* ---- reply builders --------------------------------------------------------------- */

static size_t ascii_reply(uint8_t *out, size_t cap, const char *body, size_t n)
{
	if (n + 5 > cap)
		return 0;
	memcpy(out, body, n);
	uint16_t crc = ndi_proto_crc16(0, body, n);
	snprintf((char *)out + n, 6, "%04X", crc);
	out[n + 4] = '\r';
	return n + 5;
}

static size_t text_reply(uint8_t *out, size_t cap, const char *body)
{
	return ascii_reply(out, cap, body, strlen(body));
}

static size_t error_reply(struct sim_device *d, uint8_t *out, size_t cap, unsigned code)
{
	char b[16];
	snprintf(b, sizeof b, "ERROR%02X", code);
	d->st.errors_sent++;
	return text_reply(out, cap, b);
}

/* the protocol module's hex reader, for the commands the device parses */
static int parse_hex(const char *s, size_t n, unsigned *v)
{
	uint32_t r;
	if (ndi_proto_hex_field(s, n, &r) != EC_OK)
		return -1;
	*v = r;
	return 0;
}

static void put_le32(uint8_t *b, uint32_t v)
{
	b[0] = (uint8_t)v;
	b[1] = (uint8_t)(v >> 8);
	b[2] = (uint8_t)(v >> 16);
	b[3] = (uint8_t)(v >> 24);
}

static void put_float(uint8_t *b, float f)
{
	uint32_t u;
	memcpy(&u, &f, sizeof u);
	put_le32(b, u);
}

struct sample {
	int handle;
	int status;      /* NDI_HANDLE_* */
	struct ec_pose T;
	double rms;
	uint32_t port;   /* port status: 0x31 (occupied, initialized, enabled), | 0x40 out of volume */
};

/* The tools' state now, faults applied. Returns the number of handles reported. */
static int collect(struct sim_device *d, int64_t now_ns, struct sample *s, uint16_t *sys, int64_t *mt)
{
	double tt = sim_device_track_time(d, now_ns);
	const struct sim_faults *f = &d->fault;
	int ir = f->ir_for > 0 && tt >= f->ir_at && tt < f->ir_at + f->ir_for;
	int miss = f->missing_for > 0 && tt >= f->missing_at && tt < f->missing_at + f->missing_for;
	int oov = f->oov_for > 0 && tt >= f->oov_at && tt < f->oov_at + f->oov_for;
	int n = 0, any_missing_fault = 0;
	if (d->motion_origin_pending) {
		d->motion_origin_pending = 0;
		motion_origin = tick_of(d, now_ns);
		motion_carry = 0;
		if (d->origin_first) {
			/* the frame row 0 is played at, which tests compare the poses against (at
			 * TSTART's own tick it was a frame early whenever a tick passed before the
			 * first reply: it_ndi_track's session run on a loaded machine) */
			d->origin_first = 0;
			d->st.first_tracking_frame = sim_device_frame(d, now_ns);
		}
	}
	*mt = motion_ticks(d, now_ns);
	double tau = (double)*mt / d->rate_hz;
	*sys = ir ? NDI_SYS_TOO_MUCH_IR : 0;
	if (f->sys_for > 0 && tt >= f->sys_at && tt < f->sys_at + f->sys_for)
		*sys |= (uint16_t)f->sys_bits;
	for (int h = 1; h <= SIM_MAX_HANDLES; h++) {
		struct sim_handle *sh = &d->h[h];
		if (!sh->used || sh->stale || !sh->initialized)
			continue;
		struct sample *x = &s[n++];
		x->handle = h;
		x->rms = 0.1 + 0.01 * sh->tool;
		x->T = ec_pose_identity();
		x->port = 0x31;
		if (!sh->enabled) {
			x->status = NDI_HANDLE_DISABLED;
			continue;
		}
		if (oov && (f->oov_tool < 0 || f->oov_tool == sh->tool)) {
			x->status = NDI_HANDLE_MISSING; /* out of the measurement volume */
			x->port |= NDI_PORT_OUT_OF_VOLUME;
			continue;
		}
		if (ir || (miss && (f->missing_tool < 0 || f->missing_tool == sh->tool))) {
			x->status = NDI_HANDLE_MISSING;
			any_missing_fault = 1;
			continue;
		}
		x->status = sim_motion_pose(d->motion, sh->tool, tau, &x->T) == 0 ? NDI_HANDLE_VALID
										    : NDI_HANDLE_MISSING;
	}
	if (ir)
		d->st.ir_replies++;
	else if (any_missing_fault)
		d->st.missing_replies++;
	uint32_t frame = sim_device_frame(d, now_ns);
	if (!d->have_collect_frame || frame != d->last_collect_frame) {
		d->have_collect_frame = 1;
		d->last_collect_frame = frame;
		if (ir)
			d->st.ir_frames++;
		for (int k = 0; k < n; k++)
			if (!ir && s[k].status == NDI_HANDLE_MISSING && miss &&
			    (f->missing_tool < 0 || f->missing_tool == d->h[s[k].handle].tool))
				d->st.missing_tool_frames++;
	}
	d->last_reply_frame = frame;
	return n;
}

static void log_sample(struct sim_device *d, uint32_t frame, int64_t mt, const struct sample *x, const double q[4],
		       const double t[3], double rms)
{
	if (!d->frame_log)
		return;
	const char *st = x->status == NDI_HANDLE_VALID ? "valid" : x->status == NDI_HANDLE_MISSING ? "missing" : "disabled";
	fprintf(d->frame_log, "%u,%lld,%d,%s,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", frame, (long long)mt,
		d->h[x->handle].tool, st, q[0], q[1], q[2], q[3], t[0], t[1], t[2], rms);
}

static size_t bx_reply(struct sim_device *d, int64_t now_ns, uint8_t *out, size_t cap)
{
	struct sample s[SIM_MAX_HANDLES];
	uint16_t sys;
	int64_t mt;
	int n = collect(d, now_ns, s, &sys, &mt);
	uint32_t frame = sim_device_frame(d, now_ns);
	size_t need = 6 + 1 + (size_t)n * (2 + 32 + 8) + 2 + 2;
	if (need > cap)
		return 0;
	uint8_t *b = out + 6;
	size_t i = 0;
	b[i++] = (uint8_t)n;
	for (int k = 0; k < n; k++) {
		const struct sample *x = &s[k];
		b[i++] = (uint8_t)x->handle;
		b[i++] = (uint8_t)x->status;
		double q[4] = {0}, t[3] = {0}, rms = 0;
		if (x->status == NDI_HANDLE_VALID) {
			float v[8] = {(float)x->T.q.w, (float)x->T.q.x, (float)x->T.q.y, (float)x->T.q.z,
				      (float)x->T.t.x, (float)x->T.t.y, (float)x->T.t.z, (float)x->rms};
			for (int c = 0; c < 8; c++)
				put_float(b + i + 4 * (size_t)c, v[c]);
			i += 32;
			for (int c = 0; c < 4; c++)
				q[c] = v[c];
			for (int c = 0; c < 3; c++)
				t[c] = v[4 + c];
			rms = v[7];
		}
		if (x->status != NDI_HANDLE_DISABLED) {
			put_le32(b + i, x->port);
			put_le32(b + i + 4, frame);
			i += 8;
		}
		log_sample(d, frame, mt, x, q, t, rms);
	}
	b[i++] = (uint8_t)sys;
	b[i++] = (uint8_t)(sys >> 8);
	uint16_t bcrc = ndi_proto_crc16(0, b, i);
	b[i++] = (uint8_t)bcrc;
	b[i++] = (uint8_t)(bcrc >> 8);
	size_t body = i - 2;
	out[0] = 0xC4;
	out[1] = 0xA5;
	out[2] = (uint8_t)body;
	out[3] = (uint8_t)(body >> 8);
	uint16_t hcrc = ndi_proto_crc16(0, out, 4);
	out[4] = (uint8_t)hcrc;
	out[5] = (uint8_t)(hcrc >> 8);
	d->st.bx_replies++;
	return 6 + i;
}

static long rounded(double v, double scale)
{
	return lround(v * scale);
}

static int put_dec(char *p, double v, double scale, int ndig)
{
	long r = rounded(v, scale);
	long lim = 1;
	for (int i = 0; i < ndig; i++)
		lim *= 10;
	if (r >= lim)
		r = lim - 1;
	if (r <= -lim)
		r = -(lim - 1);
	return sprintf(p, "%c%0*ld", r < 0 ? '-' : '+', ndig, r < 0 ? -r : r);
}

static size_t tx_reply(struct sim_device *d, int64_t now_ns, uint8_t *out, size_t cap)
{
	struct sample s[SIM_MAX_HANDLES];
	uint16_t sys;
	int64_t mt;
	int n = collect(d, now_ns, s, &sys, &mt);
	uint32_t frame = sim_device_frame(d, now_ns);
	char body[2048];
	int k = sprintf(body, "%02X", n);
	for (int j = 0; j < n; j++) {
		const struct sample *x = &s[j];
		double q[4] = {0}, t[3] = {0}, rms = 0;
		k += sprintf(body + k, "%02X", x->handle);
		if (x->status == NDI_HANDLE_DISABLED) {
			k += sprintf(body + k, "DISABLED\n");
			log_sample(d, frame, mt, x, q, t, rms);
			continue;
		}
		if (x->status == NDI_HANDLE_MISSING) {
			k += sprintf(body + k, "MISSING");
		} else {
			double qv[4] = {x->T.q.w, x->T.q.x, x->T.q.y, x->T.q.z};
			double tv[3] = {x->T.t.x, x->T.t.y, x->T.t.z};
			for (int c = 0; c < 4; c++) {
				k += put_dec(body + k, qv[c], 1e4, 5);
				q[c] = (double)rounded(qv[c], 1e4) / 1e4;
			}
			for (int c = 0; c < 3; c++) {
				k += put_dec(body + k, tv[c], 1e2, 6);
				t[c] = (double)rounded(tv[c], 1e2) / 1e2;
			}
			k += put_dec(body + k, x->rms, 1e4, 5);
			rms = (double)rounded(x->rms, 1e4) / 1e4;
		}
		k += sprintf(body + k, "%08X%08X\n", (unsigned)x->port, frame);
		log_sample(d, frame, mt, x, q, t, rms);
	}
	k += sprintf(body + k, "%04X", sys);
	d->st.tx_replies++;
	return ascii_reply(out, cap, body, (size_t)k);
}

/* ---- commands ------------------------------------------------------------------- */

static int setup_cmd_ok(struct sim_device *d, unsigned *err)
{
	if (!d->initialized) {
		*err = 0x10;
		return 0;
	}
	if (d->tracking) {
		*err = 0x0C;
		return 0;
	}
	return 1;
}

static struct sim_handle *handle_arg(struct sim_device *d, const char *p, size_t n, unsigned *hv)
{
	if (n < 2 || parse_hex(p, 2, hv) || *hv < 1 || *hv > SIM_MAX_HANDLES || !d->h[*hv].used)
		return NULL;
	return &d->h[*hv];
}

size_t sim_device_command(struct sim_device *d, const char *line, size_t len, int64_t now_ns,
			  uint8_t *out, size_t cap, long *new_baud)
{
	char name[16];
	const char *params;
	size_t plen;
	*new_baud = 0;
	d->st.commands++;
	d->last_tracking = 0;
	const char *colon = memchr(line, ':', len);
	if (colon) {
		/* NAME:params + CRC: the CRC covers everything before its 4 digits */
		unsigned crc;
		if (len < (size_t)(colon - line) + 1 + 4 || parse_hex(line + len - 4, 4, &crc) ||
		    ndi_proto_crc16(0, line, len - 4) != crc) {
			d->st.crc_rejected++;
			return error_reply(d, out, cap, 0x04);
		}
		size_t nl = (size_t)(colon - line);
		if (nl == 0 || nl >= sizeof name)
			return error_reply(d, out, cap, 0x01);
		memcpy(name, line, nl);
		name[nl] = '\0';
		params = colon + 1;
		plen = len - 4 - nl - 1;
	} else {
		const char *sp = memchr(line, ' ', len);
		size_t nl = sp ? (size_t)(sp - line) : len;
		if (nl == 0 || nl >= sizeof name)
			return error_reply(d, out, cap, 0x01);
		memcpy(name, line, nl);
		name[nl] = '\0';
		params = sp ? sp + 1 : line + len;
		plen = sp ? len - nl - 1 : 0;
	}
	unsigned err = 0, hv;
	struct sim_handle *h;

	if (!strcmp(name, "INIT")) {
		if (d->tracking)
			return error_reply(d, out, cap, 0x0C);
		d->initialized = 1;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "COMM")) {
		if (plen != 5)
			return error_reply(d, out, cap, 0x07);
		long b = ndi_proto_comm_baud(params[0]);
		if (b < 0 || params[1] != '0' || params[2] != '0' || params[3] != '0' ||
		    (params[4] != '0' && params[4] != '1'))
			return error_reply(d, out, cap, 0x06);
		*new_baud = b;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "VER")) {
		char b[256];
		snprintf(b, sizeof b,
			 "Polaris Spectra Control Firmware (emulated)\nCompany: endocal polaris-sim\n"
			 "Freeze Tag: %s\nFreeze Date: 01.12.2026\n",
			 d->firmware);
		return text_reply(out, cap, b);
	}
	if (!strcmp(name, "BEEP"))
		return text_reply(out, cap, "1");
	if (!strcmp(name, "TSTART")) {
		if (!d->initialized)
			return error_reply(d, out, cap, 0x10);
		if (d->tracking)
			return error_reply(d, out, cap, 0x0C);
		if (plen == 2 && !memcmp(params, "80", 2))
			d->frame_base = (uint32_t)0 - (uint32_t)tick_of(d, now_ns);
		else if (plen != 0)
			return error_reply(d, out, cap, 0x07);
		d->tracking = 1;
		d->st.tracking = 1;
		d->t_tstart_ns = now_ns;
		int first = !d->have_tracked;
		if (first) {
			d->have_tracked = 1;
			d->t_track0_ns = now_ns; /* the fault clock: first TSTART ever */
			d->st.first_tracking_frame = sim_device_frame(d, now_ns);   /* until the first reply */
			d->origin_first = 1;
		}
		if (first || d->motion_restart) {
			/* motion time 0 at the first tracking reply after the first TSTART, and
			 * again after a new TCP client (until then, from this tick) */
			d->motion_restart = 0;
			d->motion_origin_pending = 1;
			motion_origin = tick_of(d, now_ns);
			motion_carry = 0;
		}
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "TSTOP")) {
		if (!d->tracking)
			return error_reply(d, out, cap, 0x0C);
		d->tracking = 0;
		d->st.tracking = 0;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "TX") || !strcmp(name, "BX")) {
		unsigned opt;
		if (!d->tracking)
			return error_reply(d, out, cap, 0x0C);
		if (plen != 4 || parse_hex(params, 4, &opt) || (opt != 0x0001 && opt != 0x0801))
			return error_reply(d, out, cap, 0x07);
		d->st.tracking_replies++;
		d->last_tracking = 1;
		return name[0] == 'B' ? bx_reply(d, now_ns, out, cap) : tx_reply(d, now_ns, out, cap);
	}
	if (!strcmp(name, "PHSR")) {
		unsigned type = 0;
		if (!d->initialized)
			return error_reply(d, out, cap, 0x10);
		if (plen != 0 && (plen != 2 || parse_hex(params, 2, &type) || type > 4))
			return error_reply(d, out, cap, 0x07);
		char b[8 + 5 * SIM_MAX_HANDLES];
		int n = 0, k = 2;
		for (int i = 1; i <= SIM_MAX_HANDLES; i++) {
			const struct sim_handle *x = &d->h[i];
			int pick = x->used && (type == 0 || (type == 1 && x->stale) ||
					       (type == 2 && !x->stale && !x->initialized && x->rom_bytes) ||
					       (type == 3 && x->initialized && !x->enabled) || (type == 4 && x->enabled));
			if (!pick)
				continue;
			unsigned status = (x->stale ? 0 : 0x01) | (x->initialized ? 0x10 : 0) | (x->enabled ? 0x20 : 0);
			k += sprintf(b + k, "%02X%03X", i, status);
			n++;
		}
		b[0] = "0123456789ABCDEF"[(n >> 4) & 0xF];
		b[1] = "0123456789ABCDEF"[n & 0xF];
		return ascii_reply(out, cap, b, (size_t)k);
	}
	if (!strcmp(name, "PHF")) {
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 2 || !(h = handle_arg(d, params, plen, &hv)))
			return error_reply(d, out, cap, 0x2B);
		memset(h, 0, sizeof *h);
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "PHRQ")) {
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 14)
			return error_reply(d, out, cap, 0x07);
		for (int i = 1; i <= SIM_MAX_HANDLES; i++)
			if (!d->h[i].used) {
				memset(&d->h[i], 0, sizeof d->h[i]);
				d->h[i].used = 1;
				d->h[i].tool = d->next_tool++;
				char b[4];
				snprintf(b, sizeof b, "%02X", i);
				return text_reply(out, cap, b);
			}
		return error_reply(d, out, cap, 0x2D);
	}
	if (!strcmp(name, "PVWR")) {
		unsigned addr;
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 2 + 4 + 128)
			return error_reply(d, out, cap, 0x07);
		if (!(h = handle_arg(d, params, plen, &hv)) || h->stale)
			return error_reply(d, out, cap, 0x2B);
		if (parse_hex(params + 2, 4, &addr) || addr % 64 || addr + 64 > SIM_ROM_MAX)
			return error_reply(d, out, cap, 0x07);
		for (int i = 0; i < 64; i++) {
			unsigned v;
			if (parse_hex(params + 6 + 2 * i, 2, &v))
				return error_reply(d, out, cap, 0x07);
			h->rom[addr + (unsigned)i] = (uint8_t)v;
		}
		if (addr + 64 > h->rom_bytes)
			h->rom_bytes = addr + 64;
		d->st.pvwr_commands++;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "PINIT")) {
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 2 || !(h = handle_arg(d, params, plen, &hv)) || h->stale)
			return error_reply(d, out, cap, 0x2B);
		if (!h->rom_bytes)
			return error_reply(d, out, cap, 0x0D);
		h->initialized = 1;
		if (h->tool < 0) /* a wired tool: the next motion tool, in the host's PINIT order */
			h->tool = d->next_tool++;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "PENA")) {
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 3 || !(h = handle_arg(d, params, plen, &hv)) || h->stale)
			return error_reply(d, out, cap, 0x2B);
		if (params[2] != 'S' && params[2] != 'D' && params[2] != 'B')
			return error_reply(d, out, cap, 0x07);
		if (!h->initialized)
			return error_reply(d, out, cap, 0x0E);
		h->enabled = 1;
		return text_reply(out, cap, "OKAY");
	}
	if (!strcmp(name, "PHINF")) {
		unsigned opt;
		if (!d->initialized)
			return error_reply(d, out, cap, 0x10);
		if (plen != 6 || parse_hex(params + 2, 4, &opt) || !(h = handle_arg(d, params, plen, &hv)) || h->stale)
			return plen != 6 ? error_reply(d, out, cap, 0x07) : error_reply(d, out, cap, 0x2B);
		char b[128];
		int k = 0;
		if (opt & 0x0001) /* type 8, manufacturer 12, revision 3, serial 8, port status 2 */
			k += sprintf(b + k, "%-8s%-12s%03d%08X%02X", "02000000", "ENDOCAL-SIM", 1,
				     h->wired ? 0x3A1F0000u + (unsigned)h->wired : 0u,
				     (h->initialized ? 0x10u : 0) | (h->enabled ? 0x20u : 0) | 0x01u);
		if (opt & 0x0020) /* device 8, system (0 Polaris), wired 0 / wireless 1, port 2, channel 2 */
			k += sprintf(b + k, "%08X0%c%02d00", 0u, h->wired ? '0' : '1', h->wired);
		return ascii_reply(out, cap, b, (size_t)k);
	}
	if (!strcmp(name, "PDIS")) {
		if (!setup_cmd_ok(d, &err))
			return error_reply(d, out, cap, err);
		if (plen != 2 || !(h = handle_arg(d, params, plen, &hv)))
			return error_reply(d, out, cap, 0x2B);
		if (!h->enabled)
			return error_reply(d, out, cap, 0x0F);
		h->enabled = 0;
		return text_reply(out, cap, "OKAY");
	}
	return error_reply(d, out, cap, 0x01);
}
