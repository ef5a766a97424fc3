/*
 * ndi_driver.c — the Polaris driver of ndi_driver.h: a non-blocking state machine
 * (set-up, tracking, recovery) driven by a poll() loop. This file: configuration and
 * the public calls; ndi_driver_internal.h says which part lives where (ndi_link.c,
 * ndi_setup.c, ndi_track.c).
 *
 * One command is outstanding at a time (the Combined API is request/reply). Each
 * command has a deadline; the state machine moves on a reply, a timeout, a bad reply
 * (after the line has been quiet for quiet_ms, so the rest of a broken reply is not
 * taken for the next one), a RESET, or the port vanishing. Escalation: re-send up to
 * `retries` times; then in set-up a serial break (the device restarts at 9600 and says
 * RESET), and after `retries` breaks, or while tracking, a reconnect: close, back-off,
 * reopen, full set-up.
 *
 * Pacing, pairing and the frame-number map are described in ndi_track.c.
 *
 * Nothing allocates: the ROM images, the parser buffer and the frame queue live in
 * struct ndi_driver.
 */
#include <errno.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"
#include "ndi_driver_internal.h"

#define READ_CHUNK 512
#define READ_MAX_PER_CALL (64 * 1024)

int64_t ndi_driver_now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

void ndi_drv_log(struct ndi_driver *d, const char *fmt, ...)
{
	if (!d->cfg.log)
		return;
	char msg[NDI_DRIVER_LOG_MAX];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	d->cfg.log(d->cfg.log_ctx, msg);
}

void ndi_drv_set_error(struct ndi_driver *d, int status, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(d->last_error, sizeof d->last_error, fmt, ap);
	va_end(ap);
	d->last_status = status;
	ndi_drv_log(d, "%s", d->last_error);
}

const char *ndi_driver_state_name(enum ndi_driver_state s)
{
	switch (s) {
	case NDI_STATE_CLOSED: return "CLOSED";
	case NDI_STATE_PROBE: return "PROBE";
	case NDI_STATE_BREAK: return "BREAK";
	case NDI_STATE_WAIT_RESET: return "WAIT_RESET";
	case NDI_STATE_COMM: return "COMM";
	case NDI_STATE_VER: return "VER";
	case NDI_STATE_FREE: return "FREE";
	case NDI_STATE_LOAD: return "LOAD";
	case NDI_STATE_START: return "START";
	case NDI_STATE_TRACKING: return "TRACKING";
	case NDI_STATE_RECONNECT: return "RECONNECT";
	case NDI_STATE_CONNECT: return "CONNECT";
	case NDI_STATE_WIRED: return "WIRED";
	}
	return "?";
}
/* ---- configuration --------------------------------------------------------------- */

static int load_rom(struct ndi_driver *d, uint32_t i)
{
	const char *path = d->cfg.rom_path[i];
	if (!path) {
		ndi_drv_set_error(d, EC_EARG, "rom %u: no path", (unsigned)i);
		return EC_EARG;
	}
	FILE *f = fopen(path, "rb");
	if (!f) {
		int e = errno;
		ndi_drv_set_error(d, e == ENOENT ? EC_ENOTFOUND : EC_ESYS, "rom file '%s': %s", path, strerror(e));
		return e == ENOENT ? EC_ENOTFOUND : EC_ESYS;
	}
	size_t n = fread(d->rom[i], 1, NDI_ROM_MAX, f);
	int more = fgetc(f) != EOF;
	int err = ferror(f);
	fclose(f);
	if (err) {
		ndi_drv_set_error(d, EC_ESYS, "rom file '%s': read error", path);
		return EC_ESYS;
	}
	if (more) {
		ndi_drv_set_error(d, EC_ECAPACITY, "rom file '%s': larger than %d bytes", path, NDI_ROM_MAX);
		return EC_ECAPACITY;
	}
	if (n == 0) {
		ndi_drv_set_error(d, EC_EPARSE, "rom file '%s': empty", path);
		return EC_EPARSE;
	}
	memset(d->rom[i] + n, 0, NDI_ROM_MAX - n);
	d->rom_len[i] = (uint32_t)n;
	return EC_OK;
}

#define DEF(field, v)          \
	do {                   \
		if (!(field))  \
			(field) = (v); \
	} while (0)

int ndi_driver_init(struct ndi_driver *d, const struct ndi_driver_config *cfg)
{
	if (!d)
		return EC_EARG;
	memset(d, 0, sizeof *d);
	d->deadline_ns = INT64_MAX;
	if (!cfg || !cfg->port || !cfg->port[0]) {
		ndi_drv_set_error(d, EC_EARG, "tracker: no port given");
		return EC_EARG;
	}
	if (strlen(cfg->port) >= SERIAL_PATH_MAX) {
		ndi_drv_set_error(d, EC_EARG, "tracker port '%s': path too long", cfg->port);
		return EC_EARG;
	}
	d->cfg = *cfg;
	strcpy(d->port_path, cfg->port);
	d->cfg.port = d->port_path;
	/* init's failures are returned (and in last_error), not logged: the caller reports */
	d->cfg.log = NULL;
	DEF(d->cfg.transport, &serial_sp_ops);
	DEF(d->cfg.baud, 115200);
	DEF(d->cfg.reply_timeout_ms, 250);
	DEF(d->cfg.long_timeout_ms, 3000);
	DEF(d->cfg.reset_timeout_ms, 7000);
	DEF(d->cfg.break_ms, 300);
	DEF(d->cfg.comm_switch_ms, 150);
	DEF(d->cfg.retries, 3);
	DEF(d->cfg.connect_timeout_ms, 3000);
	DEF(d->cfg.backoff_min_ms, 250);
	DEF(d->cfg.backoff_max_ms, 4000);
	DEF(d->cfg.frame_period_ns, 16666667);
	if (d->cfg.reply_timeout_ms < 0 || d->cfg.long_timeout_ms < 0 || d->cfg.reset_timeout_ms < 0 ||
	    d->cfg.break_ms < 0 || d->cfg.comm_switch_ms < 0 || d->cfg.quiet_ms < 0 || d->cfg.retries < 0 ||
	    d->cfg.backoff_min_ms < 0 || d->cfg.connect_timeout_ms < 0 || d->cfg.backoff_max_ms < d->cfg.backoff_min_ms ||
	    d->cfg.frame_period_ns <= 0) {
		ndi_drv_set_error(d, EC_EARG, "tracker: negative or inconsistent timing in the configuration");
		return EC_EARG;
	}
	if (d->cfg.mode != NDI_TRACK_AUTO && d->cfg.mode != NDI_TRACK_BX && d->cfg.mode != NDI_TRACK_TX) {
		ndi_drv_set_error(d, EC_EARG, "tracker: unknown tracking mode %d", (int)d->cfg.mode);
		return EC_EARG;
	}
	if (ndi_proto_comm_code(d->cfg.baud) < 0) {
		ndi_drv_set_error(d, EC_EARG, "tracker baud %ld: not a Polaris COMM rate", d->cfg.baud);
		return EC_EARG;
	}
	if (d->cfg.transport == &serial_tcp_ops) {
		char host[SERIAL_PATH_MAX];
		unsigned port;
		if (serial_tcp_parse_address(d->port_path, host, sizeof host, &port) != EC_OK) {
			ndi_drv_set_error(d, EC_EARG,
					  "tracker port '%s': not HOST[:PORT] for the tcp transport (port 1..65535, "
					  "default %d; [v6addr]:PORT for IPv6)",
					  d->port_path, SERIAL_TCP_DEFAULT_PORT);
			return EC_EARG;
		}
	}
	if (d->cfg.transport == &serial_tty_ops && !serial_tty_baud_supported(d->cfg.baud)) {
		ndi_drv_set_error(d, EC_EARG, "tracker baud %ld: not available on the tty transport", d->cfg.baud);
		return EC_EARG;
	}
	if (d->cfg.n_roms > NDI_MAX_TOOLS) {
		ndi_drv_set_error(d, EC_EARG, "tracker: %u rom files, at most %d", (unsigned)d->cfg.n_roms, NDI_MAX_TOOLS);
		return EC_EARG;
	}
	for (uint32_t i = 0; i < d->cfg.n_roms; i++) {
		int rc = load_rom(d, i);
		if (rc != EC_OK)
			return rc;
		snprintf(d->rom_name[i], sizeof d->rom_name[i], "%s", d->cfg.rom_path[i]);
		d->cfg.rom_path[i] = d->rom_name[i];
	}
	for (uint32_t i = d->cfg.n_roms; i < NDI_MAX_TOOLS; i++)
		d->cfg.rom_path[i] = NULL;
	d->cfg.log = cfg->log;
	serial_port_init(&d->port, d->cfg.transport);
	d->port.break_pid = d->cfg.break_pid;
	snprintf(d->break_pidfile, sizeof d->break_pidfile, "%s", d->cfg.break_pidfile ? d->cfg.break_pidfile : "");
	d->cfg.break_pidfile = NULL;
	ndi_proto_init(&d->parser);
	d->baud_target = d->cfg.baud;
	d->backoff_ns = (int64_t)d->cfg.backoff_min_ms * MS;
	d->state = NDI_STATE_CLOSED;
	d->last_status = EC_OK;
	d->last_error[0] = '\0';
	d->step = -1; /* initialized, not started */
	return EC_OK;
}
/* ---- public ------------------------------------------------------------------- */

int ndi_driver_start(struct ndi_driver *d, int64_t now_ns)
{
	if (!d || !d->port.ops)
		return EC_EARG;
	if (d->state != NDI_STATE_CLOSED)
		return EC_ESTATE;
	d->step = 0;
	d->backoff_ns = (int64_t)d->cfg.backoff_min_ms * MS;
	ndi_drv_begin_probe(d, now_ns);
	return EC_OK;
}

void ndi_driver_stop(struct ndi_driver *d)
{
	if (!d || !d->port.ops)
		return;
	if (d->state == NDI_STATE_TRACKING && ndi_drv_port_open(d)) {
		char cmd[32];
		int n = ndi_proto_encode(cmd, sizeof cmd, "TSTOP:");
		if (n > 0)
			d->port.ops->write(&d->port, cmd, (size_t)n);
	}
	ndi_drv_close_port(d);
	ndi_drv_set_state(d, NDI_STATE_CLOSED);
	d->step = -1;
}

int ndi_driver_fd(const struct ndi_driver *d)
{
	return d ? d->port.fd : -1;
}

short ndi_driver_events(const struct ndi_driver *d)
{
	if (!d || d->port.fd < 0)
		return 0;
	if (d->state == NDI_STATE_CONNECT)
		return POLLOUT; /* writable once connected (errors come as POLLERR/POLLHUP) */
	return (short)(POLLIN | (d->cmd_sent < d->cmd_len ? POLLOUT : 0));
}

int64_t ndi_driver_deadline_ns(const struct ndi_driver *d)
{
	if (!d)
		return INT64_MAX;
	if (d->waiting && d->parser.len > 0 && d->trunc_check_ns < d->deadline_ns)
		return d->trunc_check_ns;
	return d->deadline_ns;
}

static int feed_bytes(struct ndi_driver *d, const uint8_t *data, size_t n, int64_t now)
{
	int frames = 0;
	d->count.bytes_in += n;
	d->last_rx_ns = now;
	while (n > 0) {
		if (d->quiet_wait) {
			/* waiting for a quiet line after a bad reply: what comes is the rest of it
			 * (or noise), skipped unparsed; parsed, a part of it could look like a
			 * broken header or a line with a CRC and count as an error of its own */
			ndi_proto_skip(&d->parser, n);
			break;
		}
		size_t used = 0;
		int rc = ndi_proto_feed(&d->parser, data, n, &used, &d->reply);
		data += used;
		n -= used;
		if (rc == EC_EAGAIN)
			break;
		uint64_t before = d->count.frames;
		ndi_drv_on_reply(d, rc, &d->reply, now);
		frames += (int)(d->count.frames - before);
		if (!ndi_drv_port_open(d) && d->state == NDI_STATE_RECONNECT)
			break;
	}
	d->count.crc_errors = d->parser.crc_errors;
	d->count.format_errors = d->parser.format_errors;
	d->count.garbage_bytes = d->parser.garbage_bytes;
	if (d->quiet_wait) {
		d->deadline_ns = ndi_drv_quiet_deadline_ns(d);
	} else {
		if (d->draining)
			d->deadline_ns = ndi_drv_drain_deadline_ns(d);
		if (d->waiting && d->parser.len > 0)
			d->trunc_check_ns = now + ndi_drv_quiet_ns(d);
	}
	return frames;
}

int ndi_driver_feed(struct ndi_driver *d, const uint8_t *data, size_t n, int64_t now_ns)
{
	if (!d || (!data && n > 0))
		return EC_EARG;
	if (d->step < 0 && d->state == NDI_STATE_CLOSED)
		return EC_ESTATE;
	return feed_bytes(d, data, n, now_ns);
}

int ndi_driver_process(struct ndi_driver *d, short revents, int64_t now_ns)
{
	if (!d)
		return EC_EARG;
	if (d->state == NDI_STATE_CLOSED)
		return d->step < 0 ? EC_ESTATE : 0;
	int frames = 0;
	if (d->state == NDI_STATE_CONNECT && ndi_drv_port_open(d) && (revents & (POLLOUT | POLLERR | POLLHUP)))
		ndi_drv_connect_event(d, now_ns, 0);
	if (d->state == NDI_STATE_CONNECT) {
		if (now_ns >= d->deadline_ns)
			ndi_drv_connect_event(d, now_ns, 1);
		return 0;
	}
	if (ndi_drv_port_open(d) && (revents & POLLIN)) {
		uint8_t buf[READ_CHUNK];
		size_t total = 0;
		while (total < READ_MAX_PER_CALL && ndi_drv_port_open(d)) {
			long r = d->port.ops->read(&d->port, buf, sizeof buf);
			if (r == EC_EAGAIN)
				break;
			if (r < 0) {
				d->count.port_lost++;
				ndi_drv_go_reconnect(d, now_ns, (int)r, "tracker port: read failed (device gone?)");
				break;
			}
			total += (size_t)r;
			frames += feed_bytes(d, buf, (size_t)r, now_ns);
		}
	}
	if (ndi_drv_port_open(d) && (revents & (POLLERR | POLLHUP | POLLNVAL)) && d->state != NDI_STATE_RECONNECT) {
		d->count.port_lost++;
		ndi_drv_go_reconnect(d, now_ns, EC_ENOTFOUND, "tracker port: hang-up (device unplugged?)");
	}
	if (ndi_drv_port_open(d) && (revents & POLLOUT))
		ndi_drv_flush_out(d, now_ns);
	/* timers; a state change may set a deadline that is already due (bounded loop) */
	for (int i = 0; i < 8 && now_ns >= ndi_driver_deadline_ns(d); i++) {
		uint64_t before = d->count.frames;
		ndi_drv_on_timer(d, now_ns);
		frames += (int)(d->count.frames - before);
	}
	return frames;
}

int ndi_driver_next_frame(struct ndi_driver *d, struct ndi_frame *out)
{
	if (!d || !out)
		return EC_EARG;
	if (d->q_len == 0)
		return EC_EAGAIN;
	*out = d->queue[d->q_head];
	d->q_head = (d->q_head + 1) % NDI_DRIVER_QUEUE;
	d->q_len--;
	return EC_OK;
}

uint32_t ndi_driver_n_tools(const struct ndi_driver *d)
{
	return d ? d->cfg.n_roms + d->n_wired : 0;
}

int ndi_driver_tool_info(const struct ndi_driver *d, uint32_t i, struct ndi_tool_info *out)
{
	if (!d || !out || i >= ndi_driver_n_tools(d))
		return EC_EARG;
	struct ndi_tool_info t;
	memset(&t, 0, sizeof t);
	t.tool = (int32_t)i;
	if (i < d->cfg.n_roms) {
		t.handle = d->handle[i];
		t.rom_path = d->cfg.rom_path[i];
	} else {
		uint32_t k = i - d->cfg.n_roms;
		t.handle = d->wired_handle[k];
		t.wired = 1;
		memcpy(t.port, d->wired_port[k], sizeof t.port);
		memcpy(t.serial, d->wired_serial[k], sizeof t.serial);
	}
	*out = t;
	return EC_OK;
}

enum ndi_driver_state ndi_driver_state(const struct ndi_driver *d)
{
	return d ? d->state : NDI_STATE_CLOSED;
}

const struct ndi_driver_counters *ndi_driver_counters(const struct ndi_driver *d)
{
	return d ? &d->count : NULL;
}

const struct ndi_driver_health *ndi_driver_health(const struct ndi_driver *d)
{
	return d ? &d->health : NULL;
}

const char *ndi_driver_firmware(const struct ndi_driver *d)
{
	return d ? d->firmware : "";
}

long ndi_driver_baud(const struct ndi_driver *d)
{
	return d && d->port.fd >= 0 && !d->port.ops->no_line ? d->port.baud : 0;
}

enum ndi_track_mode ndi_driver_track_mode(const struct ndi_driver *d)
{
	return d && d->state == NDI_STATE_TRACKING ? d->mode_active : NDI_TRACK_AUTO;
}

const char *ndi_driver_last_error(const struct ndi_driver *d)
{
	return d ? d->last_error : "";
}

int ndi_driver_last_status(const struct ndi_driver *d)
{
	return d ? d->last_status : EC_EARG;
}
