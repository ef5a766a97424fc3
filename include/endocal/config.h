/*
 * config.h — the daemon's configuration: /etc/endocal/endocald.conf plus command-line
 * overrides, into one fixed-size struct config (no allocation, no pointers).
 *
 * File syntax: one "key = value" per line; blank lines and lines whose first non-blank
 * character is '#' are ignored; " #" after a value starts a comment; a value may be put
 * in double quotes to keep a '#' or surrounding blanks. Keys are those of the table in
 * config.c (config_key_count / config_key_info list them with their help): unknown keys,
 * repeated keys (except `tool`, which appends) and values out of range are errors.
 * Errors read "FILE:LINE: key 'KEY': what", or "command line: key 'KEY': what" for
 * overrides, so an operator sees at once where to look.
 *
 * Units are in the key names (_ms, _mm, _deg, _s); inside struct config they are kept
 * as written (the daemon converts to ns/rad where it uses them).
 *
 * Live reload (SIGHUP): keys flagged live (latency, sync thresholds, calibration
 * defaults) may change in a running daemon; config_restart_key says which other key
 * changed, so the daemon can report that a restart is needed for it.
 */
#ifndef ENDOCAL_CONFIG_H
#define ENDOCAL_CONFIG_H

#include <stddef.h>
#include <stdint.h>

#define CONFIG_DEFAULT_PATH "/etc/endocal/endocald.conf"
#define CONFIG_PATH_MAX 256
#define CONFIG_ID_LEN 64
#define CONFIG_MAX_TOOLS 8          /* tool ROM files (<= NDI_MAX_TOOLS) */
#define CONFIG_MAX_LINE 1024        /* bytes of one line of the file */
#define CONFIG_ERR_LEN 512

enum config_camera_source {
	CONFIG_CAMERA_V4L2 = 0,
	CONFIG_CAMERA_SYNTHETIC = 1,   /* rendered chessboard following a synthetic session */
	CONFIG_CAMERA_REPLAY = 2,      /* recorded frames (image_source.h replay) */
};

enum config_tracker_mode { CONFIG_TRACK_AUTO = 0, CONFIG_TRACK_BX = 1, CONFIG_TRACK_TX = 2 };

struct config {
	/* tracker */
	char serial_port[CONFIG_PATH_MAX];       /* serial.port */
	long serial_baud;                        /* serial.baud: a rate the Polaris' COMM knows */
	char serial_transport[16];               /* serial.transport: "serialport" or "tty" (pty) */
	char serial_break_pidfile[CONFIG_PATH_MAX]; /* serial.break_pidfile: tty transport, the emulator's
						    pid file: it gets SIGUSR1 as the break */
	int tracker_mode;                        /* tracker.mode: enum config_tracker_mode */
	uint32_t n_tools;                        /* tool = ROM (repeatable), in load order */
	char tool_rom[CONFIG_MAX_TOOLS][CONFIG_PATH_MAX];
	uint32_t marker_tool;                    /* tracker.marker_tool: index of the endoscope's marker tree */
	int rt_priority;                         /* tracker.rt_priority: SCHED_FIFO priority, 0 = off */
	/* camera */
	int camera_source;                       /* camera.source: enum config_camera_source */
	char camera_device[CONFIG_PATH_MAX];     /* camera.device */
	uint32_t camera_width, camera_height;    /* camera.width / camera.height (0: driver's) */
	uint32_t camera_fps;                     /* camera.fps (0: driver's) */
	uint32_t camera_fourcc;                  /* camera.format: auto (0), GREY, YUYV, MJPG */
	char camera_id[CONFIG_ID_LEN];           /* camera.id */
	char replay_dir[CONFIG_PATH_MAX];        /* camera.replay_dir */
	char replay_stamps[CONFIG_PATH_MAX];     /* camera.replay_stamps ("" -> dir/stamps.txt) */
	char intrinsics[CONFIG_PATH_MAX];        /* camera.intrinsics (OpenCV YAML/XML) */
	uint32_t board_cols, board_rows;         /* board.size = CxR inner corners */
	double board_square_mm;                  /* board.square_mm */
	double vision_max_rms_px;                /* vision.max_rms_px */
	/* synthetic camera and demo session */
	uint64_t synth_seed;                     /* synth.seed */
	double synth_fps;                        /* synth.fps */
	uint32_t synth_session_frames;           /* synth.session_frames: frames of the `endocal synth` session */
	double synth_session_rate_hz;            /* synth.session_rate_hz: its rate (it loops after frames/rate) */
	double synth_noise;                      /* synth.noise: grey-level noise sigma of the render */
	int synth_motion;                        /* synth.motion: enum synth_motion of the session */
	int64_t synth_epoch_ns;                  /* synth.epoch_ns: CLOCK_MONOTONIC of session time 0;
						    0: the first frame of each tracker session (polaris-sim
						    plays its session from TSTART) */
	double synth_stall_at_s, synth_stall_s;  /* synth.stall_at_s / synth.stall_s: fault injection, the
						    synthetic camera stops for stall_s at stall_at_s (0: never) */
	double synth_head_turn[2];               /* camera.synthetic_head_turn_deg = D@T: the synthetic camera's
						    head turns by D degrees about the optical axis T s after the
						    daemon started (X changes); D = 0: never */
	char synth_eye_stream[CONFIG_PATH_MAX];  /* camera.synthetic_eye_stream: a recorded eye stream (stamped CSV
						    t,x,y,z,qw,qx,qy,qz: T_camera_from_grid, mm, t in s of session
						    time) the synthetic camera renders instead of its session; "" none */
	double synth_grid_move[2];               /* camera.synthetic_grid_move_mm = D@T: the grid slides D mm along
						    its x axis T s after start (G changes); D = 0: never */
	/* live check of the calibration in force (live) */
	double check_max_overlay_mm;             /* check.max_overlay_mm */
	double check_max_rot_deg;                /* check.max_rot_deg */
	double check_window_s;                   /* check.window_s */
	double check_recheck_s;                  /* check.recheck_s */
	double check_recheck_max_s;              /* check.recheck_max_s */
	double check_recheck_min_rot_deg;        /* check.recheck_min_rot_deg */
	/* bus, storage */
	char lcm_url[CONFIG_PATH_MAX];           /* lcm.url */
	char state_dir[CONFIG_PATH_MAX];         /* state_dir */
	/* synchronization (live) */
	double latency_ms;                       /* sync.latency_ms: camera stamp - tracker stamp of one instant */
	double sync_max_gap_ms;                  /* sync.max_gap_ms: bracketing tracker frames farther apart: drop */
	double sync_max_step_deg;                /* sync.max_step_deg: rotation between them above this: drop */
	double sync_max_step_mm;                 /* sync.max_step_mm: translation between them above this: drop */
	double collect_min_interval_ms;          /* collect.min_interval_ms: between collected pairs */
	double collect_progress_hz;              /* collect.progress_hz: ENDOCAL_PROGRESS rate, 0 = off */
	int collect_auto_stop;                   /* collect.auto_stop: 1 = stop once ready held 2 s */
	uint32_t collect_max_pairs;              /* collect.max_pairs: the collection's capacity,
						    3..EC_MAX_FRAMES (default EC_MAX_FRAMES; restart) */
	/* calibration defaults (live) */
	char calib_selection[16];                /* calib.selection: vq, temporal, all */
	uint32_t calib_n_motions;                /* calib.n_motions: VQ codebook size */
	double calib_theta_t_deg;                /* calib.theta_t_deg */
	double calib_accept_rot_deg;             /* calib.accept_rot_deg: acceptance limits (accept.h) */
	double calib_accept_trans_mm;            /* calib.accept_trans_mm */
	double calib_accept_g_spread_mm;         /* calib.accept_g_spread_mm */
	/* systemd */
	double degraded_timeout_s;               /* startup.degraded_timeout_s: READY=1 anyway after this */
};

struct config_error {
	char msg[CONFIG_ERR_LEN];
};

/* The built-in defaults (those written in systemd/endocald.conf). */
void config_defaults(struct config *c);

/* Sets one key from its text value; origin names where it comes from ("FILE:LINE" or
 * "command line") for err. Returns EC_OK; EC_ENOTFOUND (no such key); EC_EPARSE (value
 * malformed or out of range, or `tool` given more than CONFIG_MAX_TOOLS times:
 * EC_ECAPACITY then); EC_EARG (NULL). *c is unchanged on failure. */
int config_set(struct config *c, const char *key, const char *value, const char *origin,
	       struct config_error *err);

/* Parses "key=value" (a command-line override, e.g. --set serial.port=/dev/ttyS0). */
int config_set_arg(struct config *c, const char *arg, struct config_error *err);

/* Reads a configuration file on top of *c. Returns EC_OK; EC_ENOTFOUND (no such file);
 * EC_ESYS (unreadable); EC_EPARSE / EC_ECAPACITY (a line without '=', a line longer
 * than CONFIG_MAX_LINE, or the errors of config_set; key repeated); err names file,
 * line and key. *c is unchanged unless EC_OK (the file applies as a whole or not). */
int config_load_file(struct config *c, const char *path, struct config_error *err);

/* Parses text as if it were the file called name (tests, embedded defaults). */
int config_load_text(struct config *c, const char *text, size_t len, const char *name,
		     struct config_error *err);

/* Cross-key checks once everything is read: a source needing a device/dir has one,
 * the marker tool exists, the board is C x R with C + R odd, intrinsics given unless
 * synthetic, sync thresholds positive. Returns EC_OK or EC_EPARSE naming the key. */
int config_check(const struct config *c, struct config_error *err);

/* The first key whose value differs between a and b and that needs a restart (not
 * live), or NULL when a running daemon can take b as it is. */
const char *config_restart_key(const struct config *a, const struct config *b);

/* Writes c as a configuration file text (every key, "key = value" lines) into buf,
 * NUL-terminated. Returns the length (>= 0), EC_ECAPACITY, EC_EARG. */
int config_format(const struct config *c, char *buf, size_t cap);

/* The key table, for help output: number of keys, and key i's name, help line and
 * whether it is live. Returns EC_OK or EC_EARG (i out of range). */
int config_key_count(void);
int config_key_info(int i, const char **name, const char **help, int *live);

/* Names of enum values for status lines ("v4l2", "synthetic", "replay"). */
const char *config_camera_source_name(int source);

#endif
