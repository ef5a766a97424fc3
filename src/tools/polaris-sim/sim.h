/*
 * sim.h — private interface between the parts of polaris-sim (the NDI Polaris
 * emulator): motion sources (sim_motion.c), the device model answering commands
 * (sim_device.c) and the program with its pty, faults and loop (main.c).
 */
#ifndef ENDOCAL_POLARIS_SIM_H
#define ENDOCAL_POLARIS_SIM_H

#include <stdint.h>
#include <stdio.h>

#include "endocal/ndi_proto.h"
#include "endocal/rigid.h"

#define SIM_MAX_HANDLES 12
#define SIM_ROM_MAX 1024

/* ---- motion (sim_motion.c) -------------------------------------------------------- */

struct sim_traj_row {
	double t_s;
	int tool;
	struct ec_pose T;   /* T_tracker_from_tool, mm */
};

struct sim_motion {
	int kind;                  /* 0 built-in, 1 trajectory/session rows */
	int n_tools;               /* tools with a trajectory (built-in: all) */
	struct sim_traj_row *row;  /* sorted by tool, then time */
	size_t n_rows;
	size_t first[SIM_MAX_HANDLES], count[SIM_MAX_HANDLES];
	double period_s[SIM_MAX_HANDLES]; /* loop length per tool */
};

/* Trajectory CSV "t,tool,qw,qx,qy,qz,x,y,z". Returns 0, or -1 with a message
 * "file:line: ..." in err. */
int sim_motion_load_csv(struct sim_motion *m, const char *path, char *err, size_t errcap);
/* The hand poses H of an `endocal synth` session CSV as tool 0. */
int sim_motion_load_session(struct sim_motion *m, const char *path, char *err, size_t errcap);
void sim_motion_builtin(struct sim_motion *m);
/* Pose of tool at t seconds after tracking started; 0, or -1 when the tool has none
 * (reported MISSING). Rows loop; exact row poses at row times, slerp/lerp between. */
int sim_motion_pose(const struct sim_motion *m, int tool, double t_s, struct ec_pose *out);

/* ---- device (sim_device.c) --------------------------------------------------------- */

struct sim_handle {
	int used;
	int stale;        /* "to be freed" (PHSR:01) */
	int initialized;
	int enabled;
	int tool;         /* index in allocation order (motion tool); wired: set by PINIT */
	int wired;        /* a wired (active) tool in port `wired` (1-based), described by itself */
	uint32_t rom_bytes;
	uint8_t rom[SIM_ROM_MAX];
};

struct sim_faults {
	double crc_rate, drop_rate, garbage_rate;
	int split;
	double missing_at, missing_for; int missing_tool;   /* -1 all */
	double ir_at, ir_for;
	double stall_at; int stall_ms;
	double hang_at;
	double hangup_at; int hangup_ms;
	int late_ms; double late_rate;   /* --late-reply-ms MS[@P] */
	double sys_at, sys_for; int sys_bits;                /* --sys-bits S:DUR:MASK */
	double oov_at, oov_for; int oov_tool;                /* --out-of-volume S:DUR[:TOOL] */
	double rate_until;   /* --faults-until S: the reply faults (CRC, drop, garbage, late)
	                        hit tracking replies only before S (0: all along) */
};

struct sim_stats {
	uint64_t commands, replies, crc_rejected, errors_sent;
	uint64_t tracking_replies, bx_replies, tx_replies;
	uint64_t crc_corrupted, bytes_dropped, garbage_inserted, split_replies;
	uint64_t missing_replies, ir_replies, stall_ignored, hang_ignored, hangups;
	uint64_t ir_frames, missing_tool_frames; /* distinct frames (a repeat counts once) */
	uint64_t breaks, resets_sent, baud_changes, baud_mismatch_bytes, garbled_replies;
	uint64_t output_overflow;
	uint64_t late_replies;   /* tracking replies held back --late-reply-ms */
	uint64_t pvwr_commands;  /* ROM chunks written (PVWR answered OKAY) */
	uint64_t connections, conn_closed, conn_dropped; /* tcp: clients accepted, closed, by --drop-conn */
	long baud;
	uint32_t first_tracking_frame; /* the frame the motion's row 0 plays at: the first tracking reply after the first TSTART */
	int tracking;
};

struct sim_device {
	/* configuration */
	double rate_hz;
	uint32_t frame_start;
	const char *firmware;
	int stale_at_boot;
	int active;                /* --active N: wired tools in ports 1..N (handles 1..N) */
	struct sim_motion *motion;
	struct sim_faults fault;
	FILE *frame_log;
	/* state */
	long baud;                 /* the device side's rate */
	int initialized;
	int tracking;
	int64_t t_boot_ns;         /* frame counter origin */
	uint32_t frame_base;
	int64_t t_track0_ns;       /* first TSTART: origin of motion time and fault times */
	int64_t t_tstart_ns;       /* latest TSTART */
	int have_tracked;
	int motion_restart;        /* the next TSTART restarts the motion at 0 (a new TCP client) */
	int motion_origin_pending; /* motion time 0 is the tick of the next tracking reply */
	int origin_first;          /* ... and that reply is the first since start-up: its frame is first_tracking_frame */
	int next_tool;
	int last_tracking;         /* the last command answered was TX/BX with data */
	uint32_t last_reply_frame;
	int have_collect_frame;
	uint32_t last_collect_frame;
	struct sim_handle h[SIM_MAX_HANDLES + 1]; /* index = handle number, 0 unused */
	uint64_t rng;
	struct sim_stats st;
};

void sim_device_boot(struct sim_device *d, int64_t now_ns);
/* Power-on/after-break state: 9600, not initialized, no handles (except --stale). */
void sim_device_reset(struct sim_device *d, int64_t now_ns);
uint32_t sim_device_frame(const struct sim_device *d, int64_t now_ns);
/* Seconds since the first TSTART (fault clock), or -1 before it. */
double sim_device_track_time(const struct sim_device *d, int64_t now_ns);

/* Handles one command line (without '\r'); writes the reply to out (capacity cap), sets
 * *new_baud > 0 when the device must switch rate after sending it. Returns the reply
 * length (0: no reply). */
size_t sim_device_command(struct sim_device *d, const char *line, size_t len, int64_t now_ns,
			  uint8_t *out, size_t cap, long *new_baud);

uint64_t sim_rand(struct sim_device *d);
double sim_uniform(struct sim_device *d);

#endif
