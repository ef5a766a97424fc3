/*
 * ndi_driver.h — the Polaris driver: a non-blocking state machine over a serial
 * transport (serial.h) and the protocol module (ndi_proto.h), made for a poll() loop.
 *
 * Set-up, then tracking (docs/tracker.md explains each state):
 *   CONNECT    network transport only (serial.h no_line): the non-blocking connect,
 *              until it completes (then PROBE) or connect_timeout_ms passes (RECONNECT)
 *   PROBE      open at 9600 8N1, INIT
 *   BREAK      no answer to INIT: serial break held for break_ms
 *   WAIT_RESET break released; waiting for RESET (up to reset_ms), then INIT again
 *   COMM       COMM to the configured rate; after its OKAY (sent by the device at the old
 *              rate, the device switches first) wait comm_switch_ms, switch the host
 *   VER        VER:0 at the new rate (proves the switch; logs the firmware)
 *   FREE       PHSR:01 and PHF for each stale handle
 *   LOAD       per ROM: PHRQ, PVWR in 64-byte chunks, PINIT, PENA (dynamic)
 *   WIRED      PHSR:02: the handles still to initialize are wired (active) tools plugged
 *              into the device, which holds their description (no ROM file): per tool
 *              PINIT, PHINF:hh0021 (serial number, port), PENA (dynamic). They become the
 *              tools n_roms, n_roms + 1, ... in handle order (ndi_driver_tool_info)
 *   START      TSTART
 *   TRACKING   BX:0801 (or TX:0801) requests, back to back, at least 0.27 period apart
 *   RECONNECT  port closed after a failure; reopened after a back-off (doubling from
 *              backoff_min_ms to backoff_max_ms), then PROBE again
 * Over a link without a line (TCP: serial.h no_line) there is no rate and no break:
 * COMM is skipped (VER follows INIT), and where a serial line would get a break (no
 * answer to INIT, retries used up in set-up) the driver reconnects instead: BREAK is
 * never entered (WAIT_RESET only after an unasked RESET). ndi_driver_baud is 0 there.
 * Pairing: the Combined API numbers no requests; replies come in request order, and a
 * request the device drops is never answered. A timed-out tracking request therefore
 * stays outstanding after its retry goes out, and each tracking reply is taken as the
 * answer to the oldest outstanding request (its send time feeds the frame map: if that
 * one was dropped, the reply answers a later one, so the bound is looser but true).
 * After a reply, while requests are still outstanding, no new request goes out until
 * they are answered (their replies are frames like any other) or the line has been
 * quiet for reply_timeout_ms (each outstanding request gets at most one reply timeout
 * in all); then they are written off (requests_written_off) and tracking goes on. A
 * reply that comes bad or stops half way meanwhile answered the oldest of them: it is
 * counted and retried like any bad reply (the retry waits for the others). So a
 * late reply neither shifts t_frame_ns nor leaves the driver one reply behind
 * (late_replies counts them). Not covered: a device late beyond the reply timeout on
 * every reply, or a reply more than a reply timeout after the one before it while
 * draining; such a reply is taken for the next request's (t_frame_ns clamped to
 * t_arrival_ns), as without this rule.
 * A reply that does not come within its timeout is retried (`retries` times); after
 * that, during set-up the driver breaks and resets the device (after `retries` + 1
 * breaks it reconnects), and while tracking it goes to RECONNECT. A rejected reply (CRC,
 * format) is counted and the command re-sent at once (after a rejected BX header once
 * the line has been quiet for quiet_ms, or after the reply timeout if it never goes
 * quiet); a reply that stops half way is counted
 * `truncated` after quiet_ms of silence and re-sent. Garbage between replies is counted
 * and skipped. A vanished port (unplugged adapter, hung-up pty) goes to RECONNECT at
 * once; an unasked RESET restarts the set-up; a rate the device refuses (ERROR06) or
 * the line does not carry falls back to 115200. The loop goes on in every case: no call
 * fails because the device did, and every state is visible (ndi_driver_state,
 * ndi_driver_counters, ndi_driver_last_error).
 *
 * BX or TX: NDI_TRACK_AUTO uses BX except when the VER:0 reply's "Freeze Tag:" line
 * names a firmware in NDI_DRIVER_TX_FIRMWARE (known to return bad BX replies), three
 * or more tools are loaded, and the link carries TX at the frame rate (a request and
 * its TX reply take at most NDI_DRIVER_LINK_SHARE of a frame period on the wire: at
 * 115200 baud 3 tools take 20 ms, more than a 16.7 ms frame, so BX is kept and the
 * reason logged; TCP always carries it); then TX. NDI_TRACK_BX / NDI_TRACK_TX force one
 * (a forced TX the link cannot carry is logged: frames will be lost).
 *
 * Time: every time argument is CLOCK_MONOTONIC in ns (int64), read by the caller right
 * after poll() returns (ndi_driver_now_ns gives it). A frame carries
 *   t_arrival_ns  the now_ns of the call in which its last byte was read, and
 *   t_frame_ns    from a running map frame number -> host time: the host time at which
 *                 the frame became the device's current frame, estimated from the send
 *                 times of all requests (a request answered with frame k was sent
 *                 before frame k + 1 began: the latest such bound over all requests,
 *                 allowed to drift 200 ppm), so neither reply length nor arrival
 *                 jitter becomes pose-time jitter. Always
 *                 t_frame_ns <= t_arrival_ns; the device's own constant latency from
 *                 exposure to "current frame" is not in it (the daemon's sync estimates
 *                 a constant latency anyway).
 * Requests go out back to back, at least 0.27 period apart: with replies shorter than a
 * period (BX at >= 115200 baud) no frame is lost; repeats are counted.
 *
 * Use from a poll loop (no call blocks for more than a few ms; nothing allocates):
 *   static struct ndi_driver drv;
 *   ndi_driver_init(&drv, &cfg);            // reads the ROM files
 *   ndi_driver_start(&drv, now);
 *   for (;;) {
 *       struct pollfd p = {ndi_driver_fd(&drv), ndi_driver_events(&drv), 0};
 *       int timeout_ms = ms until ndi_driver_deadline_ns(&drv);
 *       poll(&p, p.fd >= 0, timeout_ms);     // the daemon adds its other fds
 *       ndi_driver_process(&drv, p.revents, ndi_driver_now_ns());
 *       while (ndi_driver_next_frame(&drv, &frame) == EC_OK) use(frame);
 *   }
 * ndi_driver_process is to be called when the fd is ready and when the deadline has
 * passed (calling it more often is harmless).
 */
#ifndef ENDOCAL_NDI_DRIVER_H
#define ENDOCAL_NDI_DRIVER_H

#include <stdint.h>

#include "endocal/ndi_proto.h"
#include "endocal/rigid.h"
#include "endocal/serial.h"

#define NDI_ROM_MAX 1024           /* bytes of one .rom (SROM) file */
#define NDI_DRIVER_QUEUE 16        /* completed frames kept until popped */
#define NDI_DRIVER_LOG_MAX 256     /* characters of one log message */
#define NDI_FIRMWARE_MAX 64        /* characters of the Freeze Tag kept */
#define NDI_DRIVER_OUTSTANDING 8   /* send times kept of unanswered tracking requests */
/* Freeze Tags (after "Freeze Tag:", spaces trimmed) that get TX in NDI_TRACK_AUTO with
 * three or more tools, as reported for scikit-surgerynditracker. */
#define NDI_DRIVER_TX_FIRMWARE {"AURORA Rev 007", "AURORA Rev 008"}
/* Share of a frame period a tracking round trip may take on the wire for AUTO to pick
 * TX (the rest: the device's turnaround and the host's scheduling). */
#define NDI_DRIVER_LINK_SHARE 0.8

enum ndi_track_mode {
	NDI_TRACK_AUTO = 0,
	NDI_TRACK_BX,
	NDI_TRACK_TX,
};

enum ndi_driver_state {
	NDI_STATE_CLOSED = 0, /* not started, or stopped */
	NDI_STATE_PROBE,
	NDI_STATE_BREAK,
	NDI_STATE_WAIT_RESET,
	NDI_STATE_COMM,
	NDI_STATE_VER,
	NDI_STATE_FREE,
	NDI_STATE_LOAD,
	NDI_STATE_START,
	NDI_STATE_TRACKING,
	NDI_STATE_RECONNECT,
	NDI_STATE_CONNECT,    /* network transport: connect under way (connect_timeout_ms) */
	NDI_STATE_WIRED,      /* wired (active) tools found by PHSR:02 initialized, enabled */
};

#define NDI_TOOL_SERIAL_MAX 9    /* 8 characters of a PHINF serial number + NUL */

/* What the driver knows of one of its tools (ndi_driver_tool_info). */
struct ndi_tool_info {
	int32_t tool;           /* index: 0 .. n_roms - 1 the ROM files, then wired tools */
	uint8_t handle;         /* device port handle in the current set-up */
	uint8_t wired;          /* 1: a wired (active) tool described by the device itself */
	char port[3];           /* wired: the physical port from PHINF ("01".."12"), else "" */
	char serial[NDI_TOOL_SERIAL_MAX]; /* wired: PHINF serial number (8 characters), else "" */
	const char *rom_path;   /* ROM tools: the file (owned by the driver), else NULL */
};

struct ndi_driver_config {
	const char *port;                     /* device path (copied), required */
	const struct serial_ops *transport;   /* NULL -> &serial_sp_ops */
	long baud;                            /* 0 -> 115200; a COMM rate of ndi_proto.h */
	enum ndi_track_mode mode;
	uint32_t n_roms;                      /* <= NDI_MAX_TOOLS */
	const char *rom_path[NDI_MAX_TOOLS];  /* passive tool definitions, loaded in order
	                                         (read and their names copied by init) */
	int break_pid;                        /* tty transport: SIGUSR1 on break (emulator) */
	const char *break_pidfile;            /* or NULL; else the pid is read from this file at
	                                         every break (copied by init): an emulator
	                                         restarted meanwhile has a new pid */
	/* timing, ms; 0 -> the default in brackets */
	int reply_timeout_ms;                 /* [250] short commands, BX/TX */
	int long_timeout_ms;                  /* [3000] INIT, COMM, PINIT, PENA, TSTART */
	int reset_timeout_ms;                 /* [7000] RESET after a break */
	int break_ms;                         /* [300] break held */
	int comm_switch_ms;                   /* [150] after COMM's OKAY before switching */
	int quiet_ms;                         /* [20 characters at the rate, >= 20 ms] silence
	                                         that ends a partial reply (truncated) or
	                                         follows a rejected BX header */
	int retries;                          /* [3] re-sends of one command (0 means 3) */
	int connect_timeout_ms;               /* [3000] network transport: connect completes */
	int backoff_min_ms;                   /* [250] */
	int backoff_max_ms;                   /* [4000] */
	int64_t frame_period_ns;              /* [16666667] device frame period (60 Hz) */
	/* optional: receives log lines (state changes, firmware, faults); never NULL msg */
	void (*log)(void *ctx, const char *msg);
	void *log_ctx;
};

/* One tool of a frame. */
struct ndi_tool_sample {
	int32_t tool;                 /* index into cfg.rom_path, -1 for a handle not ours */
	uint8_t handle;               /* device port handle */
	uint8_t status;               /* enum ndi_handle_status */
	uint32_t port_status;         /* NDI_PORT_* */
	struct ec_pose T_tracker_from_tool; /* mm, meaningful when status == NDI_HANDLE_VALID;
	                                       quaternion renormalized (TX has 4 decimals, BX
	                                       float32); identity otherwise */
	double rms_mm;                /* marker fit error, mm (0 unless valid) */
};

/* One device frame. */
struct ndi_frame {
	uint32_t frame;          /* device frame number (wraps at 2^32) */
	uint64_t frame_index;    /* frames since tracking (re)started, wrap-free */
	uint32_t session;        /* 1 for the first TSTART, +1 each time tracking restarts or
	                            the device's frame counter jumps (frame_index restarts) */
	int64_t t_arrival_ns;    /* CLOCK_MONOTONIC when its last byte was read */
	int64_t t_frame_ns;      /* CLOCK_MONOTONIC from the frame-number map */
	uint16_t system_status;  /* NDI_SYS_* */
	uint8_t binary;          /* 1 BX, 0 TX */
	uint32_t n_tools;
	struct ndi_tool_sample tool[NDI_MAX_TOOLS];
};

struct ndi_driver_counters {
	uint64_t frames;           /* frames queued */
	uint64_t frames_lost;      /* frame numbers skipped while tracking */
	uint64_t frames_lost_stalled; /* of those, skipped while a request went out more than
	                              half a period late, a reply took more than half a
	                              period (process not scheduled, device slow, reply too
	                              long for the rate) or a request failed (fault); the
	                              rest would be the driver's own pacing fault */
	uint64_t frames_repeated;  /* replies repeating the last frame number (normal: polling
	                              is faster than the frames) */
	uint64_t frames_overrun;   /* frames dropped because the queue was full */
	uint64_t crc_errors;       /* replies rejected for CRC */
	uint64_t format_errors;    /* CRC-valid replies that did not decode */
	uint64_t garbage_bytes;    /* bytes skipped between replies */
	uint64_t device_errors;    /* ERRORxx replies */
	uint64_t timeouts;         /* replies not in time */
	uint64_t truncated;        /* replies that stopped short (line quiet, reply incomplete) */
	uint64_t retries;          /* commands re-sent */
	uint64_t breaks;           /* serial breaks sent */
	uint64_t resets;           /* RESET replies */
	uint64_t reconnects;       /* set-ups started again after a failure */
	uint64_t port_lost;        /* open port vanished (hang-up, unplug, read error) */
	uint64_t open_failures;    /* attempts to open the port that failed */
	uint64_t setups;           /* set-ups that reached TRACKING */
	uint64_t too_much_ir;      /* frames with NDI_SYS_TOO_MUCH_IR */
	uint64_t tools_missing;    /* tool samples MISSING */
	uint64_t late_replies;     /* tracking replies that came while an earlier, timed-out
	                              request was still unanswered (timed from that request) */
	uint64_t requests_written_off; /* timed-out tracking requests never answered (the
	                              device dropped them): given up after a reply timeout
	                              of silence following a late reply */
	uint64_t frames_lost_down; /* frame periods without a frame between the last frame of one
	                              tracking session and the first of the next (link down,
	                              device restarting, set-up), from t_frame_ns, +-1; the
	                              frame numbers cannot tell, a restarted device counts anew */
	uint64_t bytes_in;
	uint64_t bytes_out;
};

#define NDI_SYS_BITS 16 /* system status bits counted (NDI_SYS_*) */

/* What the replies say of one tool since ndi_driver_init (by tool index). */
struct ndi_tool_health {
	uint8_t status;                 /* last sample: enum ndi_handle_status, 0 none yet */
	uint32_t port_status;           /* last sample's NDI_PORT_* bits */
	uint64_t valid, missing, disabled;  /* samples (one per new frame) */
	uint64_t out_of_volume;         /* samples with NDI_PORT_OUT_OF_VOLUME */
	uint64_t partially_in_volume;   /* samples with NDI_PORT_PARTIALLY_IN_VOLUME */
};

/* The tracker's health as its replies carry it, for the status a technician reads
 * (why tracking degrades): counted per new frame, never reset while the driver lives. */
struct ndi_driver_health {
	uint16_t system_status;               /* NDI_SYS_* of the last tracking reply */
	uint64_t frames;                      /* new frames seen */
	uint64_t sys_frames[NDI_SYS_BITS];    /* of those, with system status bit i set
	                                         (0x01 << i: sync error, too much IR, CRC,
	                                         recoverable, hw failure, hw change, port
	                                         occupied, unoccupied, diagnostic pending,
	                                         temperature out of range, ...) */
	struct ndi_tool_health tool[NDI_MAX_TOOLS];
	uint64_t foreign_samples;             /* samples of handles that are not our tools */
};

/* The driver; the caller owns the storage. Members are private except through the
 * functions below. */
struct ndi_driver {
	struct ndi_driver_config cfg;
	char port_path[SERIAL_PATH_MAX];
	char rom_name[NDI_MAX_TOOLS][SERIAL_PATH_MAX];
	char break_pidfile[SERIAL_PATH_MAX];
	struct serial_port port;
	struct ndi_proto_parser parser;
	struct ndi_reply reply;
	enum ndi_driver_state state;
	int step;                      /* position inside the state's command sequence */
	int attempt;                   /* sends of the current command */
	int waiting;                   /* a reply is awaited */
	int quiet_wait;                /* after a bad reply: waiting for silence */
	int64_t quiet_since_ns;        /* when that wait began (it ends by the reply timeout) */
	int64_t deadline_ns;           /* next timer, INT64_MAX none */
	int64_t trunc_check_ns;        /* when a pending partial reply counts as truncated */
	int64_t last_rx_ns;
	int64_t backoff_ns;
	long baud_target;
	enum ndi_track_mode mode_active;
	char cmd[NDI_PROTO_MAX_COMMAND];
	uint32_t cmd_len, cmd_sent;    /* pending output */
	enum ndi_reply_kind cmd_expect;
	int cmd_long;
	/* tools */
	uint32_t rom_len[NDI_MAX_TOOLS];
	uint8_t rom[NDI_MAX_TOOLS][NDI_ROM_MAX];
	uint8_t handle[NDI_MAX_TOOLS];
	uint32_t n_free;               /* stale handles to free */
	uint8_t free_handle[NDI_MAX_HANDLES];
	uint32_t tool_i, chunk_i;
	uint32_t n_wired;              /* wired tools found in this set-up (PHSR:02) */
	uint8_t wired_handle[NDI_MAX_TOOLS];
	char wired_port[NDI_MAX_TOOLS][3];
	char wired_serial[NDI_MAX_TOOLS][NDI_TOOL_SERIAL_MAX];
	char firmware[NDI_FIRMWARE_MAX];
	/* tracking */
	uint32_t session;
	int have_frame;
	uint32_t last_frame;
	uint64_t frame_index;
	int64_t last_t_frame_ns;       /* t_frame_ns of the last frame queued, 0 none yet */
	int map_valid;
	double map_lo_ns;              /* lower bound of the device frame phase (map_update) */
	int64_t map_last_ns;
	int64_t sent_ns;               /* when the newest tracking request was sent */
	uint32_t n_out;                /* tracking requests sent and not yet answered (a timed-
	                                  out one counts until answered or written off) */
	int64_t out_ns[NDI_DRIVER_OUTSTANDING]; /* send times of the oldest n_out, oldest
	                                  first (beyond the capacity the last is repeated:
	                                  an earlier time is a safe bound) */
	int draining;                  /* a reply came with requests still unanswered: no
	                                  new request until they are answered or written off
	                                  (waiting stays set: their replies are checked as any) */
	int64_t drain_limit_ns;        /* the wait for them ends by then at the latest */
	int ask_late, reply_slow;      /* stall marks of the current and the last request */
	int64_t next_ask_ns;
	int break_tries;               /* breaks sent in this set-up */
	int fails;                     /* consecutive failed tracking requests */
	int settle;                    /* a settle/switch timer runs (no reply awaited) */
	uint16_t pending_sys;
	/* output */
	struct ndi_frame queue[NDI_DRIVER_QUEUE];
	uint32_t q_head, q_len;
	struct ndi_driver_counters count;
	struct ndi_driver_health health;
	int last_status;               /* enum ec_status of the last failure, for status */
	char last_error[NDI_DRIVER_LOG_MAX];
};

/* Validates cfg, copies it, reads each ROM file. No port is opened.
 * Returns EC_OK; EC_EARG (NULL, no port, n_roms > NDI_MAX_TOOLS, baud without COMM code,
 * baud not supported by the tty transport, a tcp port that is not HOST[:PORT], negative
 * timing); EC_ENOTFOUND (a ROM file
 * missing), EC_ECAPACITY (a ROM larger than NDI_ROM_MAX), EC_EPARSE (an empty ROM),
 * EC_ESYS (a ROM unreadable). The file and reason are in ndi_driver_last_error. */
int ndi_driver_init(struct ndi_driver *d, const struct ndi_driver_config *cfg);

/* Opens the port and begins the set-up (state PROBE), or RECONNECT if the port cannot
 * be opened yet (it keeps trying). Returns EC_OK, EC_EARG (d NULL, not initialized),
 * EC_ESTATE (already started). */
int ndi_driver_start(struct ndi_driver *d, int64_t now_ns);

/* Sends TSTOP when tracking (without waiting for its reply), closes the port, state
 * CLOSED. Frames still queued stay poppable. Harmless when closed. */
void ndi_driver_stop(struct ndi_driver *d);

/* The fd to poll, or -1 when none is open (RECONNECT, CLOSED): poll only the deadline. */
int ndi_driver_fd(const struct ndi_driver *d);

/* poll events for that fd: POLLIN, plus POLLOUT while a command is partly written. */
short ndi_driver_events(const struct ndi_driver *d);

/* When ndi_driver_process must be called at the latest (CLOCK_MONOTONIC ns), or
 * INT64_MAX when only the fd matters. */
int64_t ndi_driver_deadline_ns(const struct ndi_driver *d);

/* Handles revents of the fd (0 when only the timer fired) and every timer due at now_ns:
 * reads what is readable, parses, advances the state machine, writes the next command.
 * Returns the number of frames newly queued (>= 0), or EC_EARG (d NULL) / EC_ESTATE
 * (not started since init, or stopped). Device and port faults never fail this call: they change the state
 * and the counters. */
int ndi_driver_process(struct ndi_driver *d, short revents, int64_t now_ns);

/* Same as ndi_driver_process for bytes the caller read itself (tests, replays).
 * Returns frames newly queued (>= 0), EC_EARG (d NULL, or data NULL with n > 0),
 * EC_ESTATE (not started since init, or stopped). */
int ndi_driver_feed(struct ndi_driver *d, const uint8_t *data, size_t n, int64_t now_ns);

/* Pops the oldest completed frame. EC_OK, EC_EAGAIN (none), EC_EARG; *out untouched
 * unless EC_OK. */
int ndi_driver_next_frame(struct ndi_driver *d, struct ndi_frame *out);

/* Tools known now: the ROM files, plus the wired tools found by the last set-up (0 of
 * those before WIRED has run; a set-up after a reconnect finds them again, in handle
 * order, so a tool keeps its index as long as the same tools are plugged in). */
uint32_t ndi_driver_n_tools(const struct ndi_driver *d);
/* Tool i (0 .. ndi_driver_n_tools - 1). EC_OK, EC_EARG (NULL, i out of range; *out
 * untouched). */
int ndi_driver_tool_info(const struct ndi_driver *d, uint32_t i, struct ndi_tool_info *out);

enum ndi_driver_state ndi_driver_state(const struct ndi_driver *d);
/* "PROBE", "TRACKING", ...; never NULL. */
const char *ndi_driver_state_name(enum ndi_driver_state s);
const struct ndi_driver_counters *ndi_driver_counters(const struct ndi_driver *d);
/* System status bits and per-tool volume counts from the replies (NULL when d is). */
const struct ndi_driver_health *ndi_driver_health(const struct ndi_driver *d);
/* Freeze Tag of the firmware ("" until VER has answered). */
const char *ndi_driver_firmware(const struct ndi_driver *d);
/* Rate in use on the host side (9600 during set-up, the target once switched); 0 when
 * no port is open or the link has no line (tcp). */
long ndi_driver_baud(const struct ndi_driver *d);
/* NDI_TRACK_BX or NDI_TRACK_TX once tracking; NDI_TRACK_AUTO before. */
enum ndi_track_mode ndi_driver_track_mode(const struct ndi_driver *d);
/* The last failure as a sentence ("" when none) and its status (EC_OK when none). */
const char *ndi_driver_last_error(const struct ndi_driver *d);
int ndi_driver_last_status(const struct ndi_driver *d);

/* Time on the wire (8N1: 10 bits a byte) of one tracking request and its reply (mode
 * NDI_TRACK_BX or NDI_TRACK_TX) with n_tools valid tools at baud, ns: BX 12 + 8 + 1 +
 * 42 n + 2 bytes, TX 12 + 2 + 70 n + 9 characters. 0 when baud <= 0 (no line: TCP). */
int64_t ndi_driver_round_trip_wire_ns(enum ndi_track_mode mode, uint32_t n_tools, long baud);

/* CLOCK_MONOTONIC now, ns. */
int64_t ndi_driver_now_ns(void);

#endif
