/*
 * calib.h — the whole calibration as one call: session -> relative motions ->
 * angle pre-selection -> screw congruence gate -> selection -> solve -> quality.
 * Used by `endocal calibrate` (offline), `endocal bench` and the daemon's
 * calibration worker, so that all three compute exactly the same thing.
 *
 * Stages (DESIGN.md, "The method"):
 *   motions   all N(N-1)/2 motions (i, j) of the session, A = H_j^-1 H_i,
 *             B = E_j E_i^-1, minus those whose rotation angle is below theta_t or
 *             within theta_t of 180 degrees (as ec_motion_build), generated from the
 *             frames on every pass, never all stored (ec_scan_*, motion.h); stage time
 *             "motions" is ec_scan_init (the frames and the gate's samples)
 *   gate      screw congruence of A and B with tolerances and per-frame consensus from
 *             samples (ec_scan_init; optional, gate = 0 skips it); the tests run inside
 *             the selection's passes, so stage "gate" is 0 except for TEMPORAL, which
 *             stores its N - 1 motions and runs ec_motion_gate on them
 *   select    VQ: LBG codebook of N_rs axes trained on a seeded sample of vq_sample
 *             candidates, every candidate assigned to its nearest codevector through
 *             the sphere index (vq_index_nearest), one real motion per cell, the one
 *             nearest its codevector (with every candidate in the sample: vq_train's
 *             own selection, the full-data LBG);
 *             TEMPORAL: the consecutive motions (i, i+1) only, as recorded, without
 *             the angle pre-selection (the naive baseline of the VQ paper; the gate
 *             still applies unless disabled);
 *             EXHAUSTIVE: the motions of the best-rated motion pairs by axis dot
 *             product (select.h, O(M^2): for comparison only; the best
 *             exhaustive_fraction of the pairs);
 *             ALL: every motion that passed the pre-selection and the gate (at most
 *             EC_MOTION_BUF: EC_ECAPACITY beyond, about 1024 frames; EXHAUSTIVE at most
 *             SELECT_MAX_MOTIONS candidates)
 *   solve     CGA: the motor method on the selected motions + the refinement of X and G
 *             over the frames (handeye.h; every frame the gate kept unless
 *             refine_all_frames = 0); TSAI: Tsai-Lenz on the
 *             same motions (tsai.h); OPENCV_*: cv::calibrateHandEye on the frames that
 *             the selected motions use (all frames for TEMPORAL and ALL), since
 *             OpenCV takes absolute poses and forms its own motions
 *   quality   the VQ paper's relative-motion error (100 random motions x 100
 *             repetitions), the spread of G_i = H_i X E_i, and the error against a
 *             known X when one is given (metrics.h)
 *
 * Memory: every buffer is in the caller's struct calib_work (25.7 MiB for any session up
 * to EC_MAX_FRAMES frames, CALIB_WORK_BYTES checked by a static assert: keep it in
 * static storage); the CGA and TSAI paths allocate nothing. The OPENCV_* methods
 * allocate inside OpenCV: they are peers for comparison, not the product path.
 * Time: stage durations are measured with CLOCK_MONOTONIC (reading the clock is the
 * only system call made here). Not thread-safe for one struct calib_work; distinct
 * works may run concurrently.
 */
#ifndef ENDOCAL_CALIB_H
#define ENDOCAL_CALIB_H

#include <stdatomic.h>
#include <stdint.h>

#include "endocal/handeye.h"
#include "endocal/metrics.h"
#include "endocal/motion.h"
#include "endocal/select.h"
#include "endocal/tsai.h"
#include "endocal/vq.h"

enum calib_method {
	CALIB_CGA = 0,
	CALIB_TSAI,
	CALIB_OPENCV_TSAI,
	CALIB_OPENCV_PARK,
	CALIB_OPENCV_HORAUD,
	CALIB_OPENCV_ANDREFF,
	CALIB_OPENCV_DANIILIDIS,
	CALIB_N_METHODS
};

enum calib_select {
	CALIB_SELECT_VQ = 0,
	CALIB_SELECT_TEMPORAL,
	CALIB_SELECT_EXHAUSTIVE,
	CALIB_SELECT_ALL,
	CALIB_N_SELECTS
};

#define CALIB_DEFAULT_THETA_T_DEG 15.0
#define CALIB_DEFAULT_EXHAUSTIVE_FRACTION 0.0   /* auto: about N_rs / 2 pairs */
#define CALIB_DEFAULT_VQ_SAMPLE 4096            /* axes the LBG codebook is trained on */
#define CALIB_MAX_VQ_SAMPLE 32768

struct calib_options {
	enum calib_method method;      /* default CALIB_CGA */
	enum calib_select select;      /* default CALIB_SELECT_VQ */
	double theta_t_rad;            /* angle pre-selection, [0, pi/2) (default 15 deg) */
	int gate;                      /* 1 (default): screw congruence gate */
	struct ec_gate_options gate_opt;
	struct vq_opts vq;             /* codebook size N_rs, epsilon, seed (also of the sample) */
	uint32_t vq_sample;            /* VQ: candidates the codebook is trained on, at least N_rs,
					  at most CALIB_MAX_VQ_SAMPLE; 0 (default):
					  CALIB_DEFAULT_VQ_SAMPLE */
	double exhaustive_fraction;    /* best fraction of motion pairs kept, (0, 1]; 0 (default):
					  N_rs / 2 pairs, so about as many motions as VQ */
	struct handeye_options he;     /* CGA solver and refinement */
	int refine_all_frames;         /* CGA: 1 (default): the frame refinement (he.refine_frames)
					  uses every frame of the motions left after the gate,
					  the linear step only the selected ones; 0: only the
					  frames of the selected motions */
	int quality;                   /* 1 (default): compute the quality measures */
	struct metrics_rel_opts rel;   /* 100 motions x 100 repetitions by default */
	int have_truth;                /* 1: X_truth is set and its error is reported */
	struct ec_pose X_truth;        /* T_marker_from_camera, known */
	const atomic_int *cancel;      /* NULL (default): never cancelled; else calib_run gives
					  up with EC_ESTATE once another thread sets *cancel
					  to non-zero (see calib_run) */
};

/* The papers' method with the defaults documented above. */
void calib_options_default(struct calib_options *o);

/* Names as on the command line ("cga", "opencv-park", "vq", ...); never NULL. */
const char *calib_method_name(enum calib_method m);
const char *calib_select_name(enum calib_select s);
/* Returns EC_OK, or EC_EARG for an unknown name (*out untouched). */
int calib_method_parse(const char *name, enum calib_method *out);
int calib_select_parse(const char *name, enum calib_select *out);

enum calib_stage { CALIB_ST_MOTIONS, CALIB_ST_GATE, CALIB_ST_SELECT, CALIB_ST_SOLVE, CALIB_ST_QUALITY, CALIB_N_STAGES };
/* "motions", "gate", "select", "solve", "quality". */
const char *calib_stage_name(enum calib_stage st);

struct calib_report {
	struct ec_pose X;              /* T_marker_from_camera, mm */
	double X_mat4[16];             /* the same, row-major 4x4 */
	enum calib_method method;
	enum calib_select select;
	uint32_t frames;               /* pairs in the session */
	struct ec_motion_build_report build;
	int gated;                     /* 1 when the gate ran */
	struct ec_gate_report gate;
	uint32_t motions_candidate;    /* motions offered to the selection */
	uint32_t motions_used;         /* motions given to the solver (CGA, TSAI) */
	uint32_t frames_used;          /* frames given to OpenCV (OPENCV_*), else frames
					  touched by the selected motions */
	uint32_t codebook_size;        /* VQ: codewords trained (N_rs, or fewer) */
	uint32_t vq_trained;           /* VQ: candidates in the training sample (all of them
					  when they fit: then the selection is the full-data LBG's) */
	uint32_t vq_iterations;
	double vq_distortion;
	struct handeye_result he;      /* CGA: linear and refined solutions, singular values */
	struct tsai_result tsai;       /* TSAI */
	int have_quality;
	struct metrics_rel rel;
	struct metrics_spread spread;
	int have_truth;
	struct metrics_truth truth;
	double stage_ms[CALIB_N_STAGES];
	double total_ms;               /* motions + gate + select + solve (quality excluded) */
};

/* Scratch and buffers of one calibration; keep it in static storage. Its size does not
 * depend on the session: CALIB_WORK_BYTES at most (checked below), whatever the number
 * of frames (up to EC_MAX_FRAMES) and motions (up to EC_MAX_MOTIONS, never all stored). */
struct calib_work {
	struct ec_scan scan;           /* the frames by coordinate, the gate (460 KiB) */
	struct ec_motion row[EC_MAX_FRAMES];   /* one row (i, i+1 .. N-1) of candidates */
	struct ec_motion sample[CALIB_MAX_VQ_SAMPLE];   /* VQ training sample (640 KiB) */
	struct select_ws sel;          /* LBG on the sample / exhaustive rating (5.6 MiB) */
	struct vq_index index;         /* nearest codevector on the sphere (8.5 MiB) */
	struct ec_motion best[VQ_MAX_CODEBOOK];   /* per cell the candidate nearest it */
	uint32_t raise_at[EC_MAX_FRAMES], raise_cell[EC_MAX_FRAMES];   /* vq_index_offer_axes */
	uint32_t sel_index[SELECT_MAX_MOTIONS];
	uint32_t trained;
	/* the stored motions: the selected ones, or the candidates of sessions of at most
	 * 16 CALIB_DEFAULT_VQ_SAMPLE pairs (VQ) or of ALL, EXHAUSTIVE, TEMPORAL (10 MiB) */
	struct ec_motion chosen[EC_MOTION_BUF];
	uint32_t frame[EC_MAX_FRAMES];
	uint32_t refine_frame[EC_MAX_FRAMES];
	uint8_t frame_used[EC_MAX_FRAMES];
	uint8_t used[EC_MAX_FRAMES];   /* frames of the candidates */
	struct calib_report report;   /* built here, copied to the caller's on success */
};

#define CALIB_WORK_BYTES (26u << 20)   /* 26 MiB (25.7 today) */
_Static_assert(sizeof(struct calib_work) <= CALIB_WORK_BYTES, "calib_work grew: say so in calib.h");

/*
 * Runs the calibration of session s with options opt (NULL: defaults) into *out.
 * Returns EC_OK, or
 *   EC_EARG       NULL s/work/out, or invalid options: an unknown method or selection,
 *                 theta_t out of range, a bad codebook size, exhaustive_fraction
 *                 outside [0, 1] (checked before any work), or gate_opt, vq or he
 *                 options that their stage rejects (motion.h, vq.h, handeye.h; found
 *                 when the stage runs). Invalid rel options only leave have_quality 0.
 *   EC_ECAPACITY  s->n > EC_MAX_FRAMES; ALL, EXHAUSTIVE: more candidates than they
 *                 store (EC_MOTION_BUF, SELECT_MAX_MOTIONS)
 *   EC_ENUMERIC   a pose is invalid (ec_session_first_invalid names it), fewer than 3
 *                 pairs, no motion left after the pre-selection or the gate, fewer
 *                 than 3 frames for OPENCV_*, or the solver found the motions
 *                 degenerate (parallel axes, no real root, OpenCV failed on them)
 *   EC_ESYS       OpenCV failed (OPENCV_* only)
 *   EC_ESTATE     cancelled: opt->cancel was set (the options and the session are
 *                 checked first, so a flag set before the call returns EC_ESTATE at
 *                 once for valid input). The flag is read between the stages, once
 *                 per row (i, i+1 .. N-1) of every pass over the motions (at most
 *                 4095 motions), in the VQ training before every Lloyd iteration, in
 *                 the exhaustive rating once per motion of each pass, and in the CGA
 *                 solve every HANDEYE_CANCEL_STRIDE motions and between refinement
 *                 rounds; ec_scan_init (the gate's samples: at most 4096 + 64 N
 *                 motions) and the sample's draws run to their end, and so do the
 *                 OPENCV_* and TSAI solves (peers) and the quality measures.
 * and leaves *out untouched on failure.
 */
int calib_run(const struct ec_session *s, const struct calib_options *opt, struct calib_work *work,
	      struct calib_report *out);

#endif
