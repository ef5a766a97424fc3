/*
 * bus.h — the daemon's LCM bus: publish and receive the endocal message types
 * (the types defined in src/lcmtypes) without any other module seeing <lcm/lcm.h>.
 *
 * Messages are plain fixed-capacity structs defined here (no pointers, no malloc):
 * callers own them, so they can live in static memory. Poses use struct ec_pose
 * (quaternion w x y z Hamilton, translation mm). utime is wall-clock microseconds,
 * t_mono_ns is CLOCK_MONOTONIC nanoseconds of the host.
 *
 * Publishing encodes into a buffer inside struct bus (LCM's generated <type>_publish
 * mallocs on every call) and hands it to lcm_publish. Receiving decodes with bus.c's
 * own bounds-checked reader of the LCM wire format, not LCM's generated decoders,
 * which malloc and trust the length fields of strings and arrays (a negative string
 * length crashes them). A malformed message therefore never crashes nor allocates:
 * it is counted in bus.decode_errors and still reported to the subscriber with a
 * negative status, so that the daemon can answer a malformed command.
 *
 * Threads: one struct bus belongs to one thread (the daemon's loop); none of these
 * functions may be called concurrently on the same struct bus.
 *
 * Channels (DESIGN.md): ENDOCAL_TRACKER, _CAMERA, _PAIR, _STATUS (out, 1 Hz),
 * _TRACKER_HEALTH (out, 1 Hz), _COMMAND (in), _RESULT (out), _CHECK (out, per pair while a
 * calibration is loaded), _PROGRESS (out, ~1 Hz while collecting).
 */
#ifndef ENDOCAL_BUS_H
#define ENDOCAL_BUS_H

#include <stddef.h>
#include <stdint.h>

#include "endocal/rigid.h"

#define BUS_CH_TRACKER "ENDOCAL_TRACKER"
#define BUS_CH_CAMERA "ENDOCAL_CAMERA"
#define BUS_CH_PAIR "ENDOCAL_PAIR"
#define BUS_CH_STATUS "ENDOCAL_STATUS"
#define BUS_CH_COMMAND "ENDOCAL_COMMAND"
#define BUS_CH_RESULT "ENDOCAL_RESULT"
#define BUS_CH_CHECK "ENDOCAL_CHECK"
#define BUS_CH_TRACKER_HEALTH "ENDOCAL_TRACKER_HEALTH"
#define BUS_CH_PROGRESS "ENDOCAL_PROGRESS"

/* Default URL: multicast that never leaves the host (ttl=0). */
#define BUS_DEFAULT_URL "udpm://239.255.76.67:7667?ttl=0"

#define BUS_ID_LEN 64       /* ids, names, methods: bytes including the NUL */
#define BUS_TEXT_LEN 256    /* human-readable messages: bytes including the NUL */
#define BUS_MAX_TOOLS 16    /* tools in one tracker frame */
#define BUS_MAX_METRICS 16  /* named quality figures in one result */
#define BUS_MAX_SUBS 16     /* subscriptions on one struct bus */
#define BUS_SYS_BITS 16     /* system status bits counted in a tracker health message */
#define BUS_MSG_MAX 16384   /* largest encoded message, bytes */
#define BUS_QUEUE 1024      /* messages LCM keeps per subscription until handled (its default: 30) */

/* Tool states: the tracker's own BX codes (tool_pose.lcm). */
enum bus_tool_state { BUS_TOOL_VALID = 1, BUS_TOOL_MISSING = 2, BUS_TOOL_DISABLED = 4 };
/* Device and calibration states (status.lcm). */
enum bus_dev_state { BUS_DEV_DOWN = 0, BUS_DEV_STARTING = 1, BUS_DEV_UP = 2, BUS_DEV_LOST = 3 };
enum bus_cal_state {
	BUS_CAL_IDLE = 0,
	BUS_CAL_COLLECTING = 1,
	BUS_CAL_RUNNING = 2,
	BUS_CAL_DONE = 3,
	BUS_CAL_FAILED = 4,
};
/* Command verbs (command.lcm). */
enum bus_verb {
	BUS_CMD_START_COLLECT = 1,
	BUS_CMD_STOP_COLLECT = 2,
	BUS_CMD_CALIBRATE = 3,
	BUS_CMD_CANCEL = 4,
	BUS_CMD_CLEAR = 5,
	BUS_CMD_GET_RESULT = 6,
	BUS_CMD_ESTIMATE_LATENCY = 7,
	BUS_CMD_RECHECK = 8,
};
/* Command flags (command.lcm), bits of bus_command.flags. */
enum bus_command_flag {
	BUS_FLAG_FORCE = 1,            /* CALIBRATE: save even below the acceptance limits */
	BUS_FLAG_ESTIMATE_OFFSET = 2,  /* CALIBRATE: estimate the time offset together with X */
};

struct bus_tool {
	char tool_id[BUS_ID_LEN];
	int handle;                        /* tracker port handle */
	int state;                         /* enum bus_tool_state */
	struct ec_pose T_tracker_from_tool; /* meaningful when state == BUS_TOOL_VALID */
	double rms_mm;
	uint32_t port_status;
	uint32_t frame_number;
};

/* ENDOCAL_TRACKER: all tools of one tracker frame. */
struct bus_tracker_frame {
	int64_t utime;       /* wall clock, us (publish time) */
	int64_t t_mono_ns;   /* host CLOCK_MONOTONIC of the frame, ns */
	uint32_t frame_number;
	uint32_t system_status;
	int n_tools;         /* 0..BUS_MAX_TOOLS */
	struct bus_tool tools[BUS_MAX_TOOLS];
};

/* ENDOCAL_CAMERA: the grid seen in one image. */
struct bus_camera_pose {
	int64_t utime;
	int64_t t_mono_ns;   /* image time stamp, CLOCK_MONOTONIC ns */
	int64_t sequence;
	char camera_id[BUS_ID_LEN];
	int found;           /* 0: no grid in the image, pose meaningless */
	struct ec_pose T_camera_from_grid;
	double reproj_rms_px;
	int n_corners;
};

/* ENDOCAL_PAIR: marker pose interpolated at the image instant. */
struct bus_pose_pair {
	int64_t utime;
	int64_t t_mono_ns;   /* image time stamp, CLOCK_MONOTONIC ns */
	int64_t sequence;
	int64_t latency_ns;  /* camera-to-tracker latency applied */
	struct ec_pose H;    /* T_tracker_from_marker */
	struct ec_pose E;    /* T_camera_from_grid */
	int collected;       /* index in the collection, -1 when not collecting */
};

/* ENDOCAL_STATUS, 1 Hz. */
struct bus_status {
	int64_t utime;
	int64_t t_mono_ns;
	char version[BUS_ID_LEN];
	int tracker_state;   /* enum bus_dev_state */
	char tracker_message[BUS_TEXT_LEN];
	int camera_state;    /* enum bus_dev_state */
	char camera_message[BUS_TEXT_LEN];
	int calib_state;     /* enum bus_cal_state */
	char calib_message[BUS_TEXT_LEN];
	float tracker_hz, camera_hz, pair_hz;
	int64_t tracker_frames, camera_frames, pairs;
	int64_t drops_no_tracker, drops_too_fast, drops_no_grid;
	int64_t bus_decode_errors, commands;
	int32_t pairs_collected, pairs_capacity;
	int64_t latency_ns;
	int has_result;
};

/* One tool of ENDOCAL_TRACKER_HEALTH (tool_health.lcm). */
struct bus_tool_health {
	char tool_id[BUS_ID_LEN];
	int handle;
	int wired;
	char port[8];
	char serial[16];
	int state;                 /* enum bus_tool_state of the last sample, 0 none yet */
	uint32_t port_status;
	int64_t valid, missing, out_of_volume, partially_in_volume;
};

/* ENDOCAL_TRACKER_HEALTH, 1 Hz (tracker_health.lcm): the tracker's own health. */
struct bus_tracker_health {
	int64_t utime;
	int64_t t_mono_ns;
	char state[BUS_ID_LEN];
	char transport[BUS_ID_LEN];
	char port[BUS_ID_LEN * 4];
	char firmware[BUS_ID_LEN];
	char mode[8];
	int32_t baud;
	uint32_t system_status;
	int64_t frames;
	int n_bits;                /* 0..BUS_SYS_BITS */
	int64_t sys_frames[BUS_SYS_BITS];
	int64_t frames_lost, frames_lost_stalled, frames_lost_down, crc_errors, timeouts, reconnects, setups;
	int n_tools;               /* 0..BUS_MAX_TOOLS */
	struct bus_tool_health tools[BUS_MAX_TOOLS];
};

/* ENDOCAL_COMMAND: answered by a bus_result with the same request_id. */
struct bus_command {
	int64_t utime;
	int64_t request_id;
	int verb;                     /* enum bus_verb (unchecked here: the daemon validates) */
	char selection[BUS_ID_LEN];   /* "" (default), "vq", "temporal", "all" */
	int32_t n_motions;            /* 0: default */
	double theta_t_deg;           /* 0: default */
	int apply_latency;
	int32_t flags;                /* enum bus_command_flag bits */
};

/* ENDOCAL_RESULT. */
struct bus_result {
	int64_t utime;
	int64_t request_id;    /* 0 when unsolicited (start-up, new calibration) */
	int verb;
	int32_t status;        /* enum ec_status */
	char status_name[BUS_ID_LEN];
	char message[BUS_TEXT_LEN];
	int has_x;
	struct ec_pose X;      /* T_marker_from_camera */
	int64_t calib_utime;   /* when X was computed, wall clock us */
	char method[BUS_ID_LEN];
	char tool_id[BUS_ID_LEN];
	char camera_id[BUS_ID_LEN];
	int32_t pairs_used, motions_total, motions_used;
	double rot_rms_deg, trans_rms_mm, calib_ms;
	int64_t latency_ns;
	int n_metrics;         /* 0..BUS_MAX_METRICS */
	char metric_name[BUS_MAX_METRICS][BUS_ID_LEN];
	double metric_value[BUS_MAX_METRICS];
};

/* Live check states (check.lcm; check.h's enum check_state). */
enum bus_check_state { BUS_CHECK_HOLDS = 1, BUS_CHECK_ABOVE = 2, BUS_CHECK_BROKEN = 3, BUS_CHECK_RECHECKING = 4 };

/* ENDOCAL_CHECK: the calibration in force against one pair (check.h). */
struct bus_check {
	int64_t utime;
	int64_t t_mono_ns;       /* image time of the pair, CLOCK_MONOTONIC ns */
	int64_t sequence;
	double overlay_err_mm;
	double reproj_err_px;    /* NaN when the image's corners were not available */
	double rot_err_deg;
	int holds;
	int state;               /* enum bus_check_state */
	char message[BUS_TEXT_LEN];
};

/* ENDOCAL_PROGRESS: the calibration estimated on the pairs so far (progress.lcm). */
struct bus_progress {
	int64_t utime;
	int64_t request_id;            /* of the collection's start command; 0 if none */
	int32_t pairs, motions;        /* pairs collected; motions after pre-selection and gate */
	double predicted_rot_err_deg;  /* NaN: no estimate (too few pairs, degenerate) */
	double predicted_trans_err_mm;
	double g_spread_mm;            /* NaN: no estimate */
	int has_x;                     /* X is the estimate (else identity) */
	struct ec_pose X;              /* T_marker_from_camera on the pairs so far */
	double accept_rot_deg, accept_trans_mm, accept_g_spread_mm;
	double coverage;               /* 0..1 (guide.h) */
	double weakest_axis[3];        /* unit, marker frame */
	int32_t covered_cells;         /* bit k: guide cell k covered */
	char advice[BUS_TEXT_LEN];
	int ready;
	double estimate_ms;
};

enum bus_type {
	BUS_T_TRACKER = 1,
	BUS_T_CAMERA,
	BUS_T_PAIR,
	BUS_T_STATUS,
	BUS_T_COMMAND,
	BUS_T_RESULT,
	BUS_T_CHECK,
	BUS_T_HEALTH,
	BUS_T_PROGRESS,
};

/*
 * A subscriber's callback. status is EC_OK for a well-formed message, or, for a
 * message that could not be decoded: EC_EPROTO (wrong type fingerprint, truncated,
 * bad length field, missing NUL, trailing bytes) or EC_ECAPACITY (a string or array
 * longer than the struct holds). On failure msg is still given: zero except for the
 * fields decoded before the fault (a command's request_id survives a bad tail).
 * msg points into the bus and is valid only during the call.
 */
typedef void (*bus_handler)(void *ctx, int status, const void *msg);

/* Any one message (storage for a receiver that takes several types). */
union bus_any {
	struct bus_tracker_frame tracker;
	struct bus_camera_pose camera;
	struct bus_pose_pair pair;
	struct bus_status status;
	struct bus_command command;
	struct bus_result result;
	struct bus_check check;
	struct bus_tracker_health health;
	struct bus_progress progress;
};

struct bus_sub {
	struct bus *bus;
	enum bus_type type;
	bus_handler fn;
	void *ctx;
	void *lcm_sub;
};

struct bus {
	void *lcm;                 /* lcm_t *, opaque outside bus.c */
	int64_t decode_errors;     /* messages received that failed to decode */
	char decode_error[112];    /* the last such failure in words, with its byte offset
	                              ("wrong type fingerprint (another LCM type) (at byte 0
	                              of 48)"); valid in the handler that got the failure */
	int64_t received;          /* messages received on subscribed channels */
	int64_t published;
	int n_subs;
	struct bus_sub subs[BUS_MAX_SUBS];
	union bus_any rx;          /* the message being delivered */
	uint8_t tx[BUS_MSG_MAX];   /* encode buffer */
};

/* Opens the bus on url (NULL: BUS_DEFAULT_URL; "memq://" for in-process tests).
 * Returns EC_OK, EC_EARG (b NULL), or EC_ESYS when LCM cannot be created (bad URL,
 * or no multicast route for udpm; see platform notes); *b is untouched then.
 * May allocate (start-up only). */
int bus_open(struct bus *b, const char *url);

/* Releases the bus; safe on a zeroed or already-closed struct bus. */
void bus_close(struct bus *b);

/* The fd to poll for POLLIN; a negative value if the bus is not open. */
int bus_fd(const struct bus *b);

/* Delivers at most one pending message to its subscriber, without blocking.
 * Returns EC_OK when one was handled, EC_EAGAIN when none was pending, EC_EARG
 * (not open), EC_ESYS when LCM failed. Call it again while it returns EC_OK. */
int bus_handle(struct bus *b);

/* Like bus_handle but waits up to timeout_ms (>= 0) for a message (CLI use). */
int bus_handle_wait(struct bus *b, int timeout_ms);

/* Subscribes fn (called from bus_handle) to channel for messages of type.
 * Returns EC_OK, EC_EARG (NULL, unknown type, bus not open), EC_ECAPACITY (more than
 * BUS_MAX_SUBS), EC_ESYS (LCM refused). May allocate (start-up only). */
int bus_subscribe(struct bus *b, const char *channel, enum bus_type type, bus_handler fn, void *ctx);

/* Encode m into the bus buffer and publish it on channel. No allocation (besides what
 * the LCM provider itself does: memq:// copies, udpm:// does not).
 * Returns EC_OK; EC_EARG (NULL, not open, a string not NUL-terminated within its
 * field, a count out of range); EC_ECAPACITY (encoded larger than BUS_MSG_MAX);
 * EC_ESYS (lcm_publish failed). */
int bus_publish_tracker(struct bus *b, const char *channel, const struct bus_tracker_frame *m);
int bus_publish_camera(struct bus *b, const char *channel, const struct bus_camera_pose *m);
int bus_publish_pair(struct bus *b, const char *channel, const struct bus_pose_pair *m);
int bus_publish_status(struct bus *b, const char *channel, const struct bus_status *m);
int bus_publish_command(struct bus *b, const char *channel, const struct bus_command *m);
int bus_publish_result(struct bus *b, const char *channel, const struct bus_result *m);
int bus_publish_check(struct bus *b, const char *channel, const struct bus_check *m);
int bus_publish_health(struct bus *b, const char *channel, const struct bus_tracker_health *m);
int bus_publish_progress(struct bus *b, const char *channel, const struct bus_progress *m);

/* Publishes data as it is, without encoding (replaying logs; tests of the daemon's
 * handling of malformed input). Returns EC_OK, EC_EARG (NULL, not open), EC_ECAPACITY
 * (n > BUS_MSG_MAX), EC_ESYS. */
int bus_publish_raw(struct bus *b, const char *channel, const void *data, uint32_t n);

/* Decode one encoded message (as received on the wire) of the given type into out.
 * Returns EC_OK, EC_EARG (NULL, unknown type), EC_EPROTO or EC_ECAPACITY as for
 * bus_handler; *out is untouched on failure. Exposed for tests and for tools that
 * read LCM log files. Allocation-free. */
int bus_decode(enum bus_type type, const void *data, uint32_t size, void *out);
/* The same, and on a decoding failure the reason in words with its byte offset into
 * why[0..cap) (as struct bus.decode_error); why may be NULL. */
int bus_decode_why(enum bus_type type, const void *data, uint32_t size, void *out, char *why, size_t cap);

/* Encode m (a struct of the given type) into buf; returns the encoded size (> 0), or
 * EC_EARG / EC_ECAPACITY as for the publish functions. */
int bus_encode(enum bus_type type, const void *m, void *buf, int cap);

/* Copies src into the fixed field dst[cap], truncating, always NUL-terminated. */
void bus_strcpy(char *dst, int cap, const char *src);

/* Wall clock in microseconds since the epoch (utime) and CLOCK_MONOTONIC in ns. */
int64_t bus_utime_now(void);
int64_t bus_mono_ns_now(void);

#endif
