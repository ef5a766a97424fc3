/*
 * synth.h — synthetic hand-held endoscope sessions with known ground truth.
 *
 * A session is an endoscope moved smoothly by hand in front of a planar calibration
 * grid (chessboard) while an optical tracker follows the marker tree on the scope:
 *
 *   - The trajectory (struct synth_trajectory) is a smooth, analytic function of time:
 *     every degree of freedom is a bias plus a sum of a few random sinusoids (slow hand
 *     motion, 0.05-SYNTH_WAVE_MAX_HZ, plus a small 3-8 Hz tremor), so poses exist at any t
 *     and two streams (tracker at 60 Hz, camera at 30 Hz) can sample the SAME session.
 *     The camera looks at a point that wanders within +-SYNTH_GRID_WANDER_MM of the grid
 *     centre (so the grid stays in view), from a distance of SYNTH_DIST_MIN_MM to
 *     SYNTH_DIST_MAX_MM, with a viewing tilt (angle between the optical axis and the grid
 *     normal) of 0 to SYNTH_TILT_MAX_DEG; the tilt direction (azimuth) drifts and the roll
 *     about the optical axis turns 1 to 1.5 times all the way round over the session,
 *     but never faster than SYNTH_ROLL_MAX_RATE_DEG_S (a hand), so sessions shorter than
 *     6 s turn less than a full circle. Relative motions of such a session reach 180
 *     degrees when it is long enough.
 *   - Motion kinds (enum synth_motion): SYNTH_MOTION_HAND is the hand-held motion above;
 *     SYNTH_MOTION_ROLL keeps the camera centre, the viewing tilt and azimuth and the
 *     look-at point at their values of t = 0 and moves only the roll, so every relative
 *     motion is a rotation about the optical axis (the shaft of a straight scope): a
 *     one-axis session on which hand-eye calibration is degenerate (X's rotation about
 *     that axis and its translation along it are not observable).
 *   - Frames: grid frame with the board in z = 0 and its z axis pointing away from the
 *     camera (OpenCV's chessboard convention: E = T_camera_from_grid has t.z > 0).
 *     Ground truth X = T_marker_from_camera is random: uniform random orientation,
 *     translation of length 100-250 mm in a random direction. G = T_tracker_from_grid is
 *     random and constant: the grid 0.8-1.6 m from the tracker. The hand pose follows
 *     from the chain: H = G E^-1 X^-1 (T_tracker_from_marker).
 *   - Noise (Gaussian, independent per frame and per axis; sigmas are per axis):
 *       eye  E' = (dq * q_E, t_E + dt): dt in camera coordinates with sigma
 *            eye_noise_mm along x and y and eye_noise_depth_mm along z (the optical
 *            axis: PnP is worst in depth); dq a rotation vector with sigma eye_noise_deg
 *            per component (applied on the rotation only, i.e. about the grid origin,
 *            as a PnP pose error does).
 *       hand H' = (dq * q_H, t_H + dt): isotropic in tracker coordinates, sigma
 *            hand_noise_mm per axis and hand_noise_deg per rotation-vector component.
 *     The RMS rotation error is therefore sigma * sqrt(3).
 *   - Outliers (misdetected boards): round(outlier_fraction * n) distinct frames get a
 *     gross eye-pose error, alternately (in the order drawn) (a) the board's half-turn
 *     ambiguity: E * Rz(pi) about the grid centre, or (b) a wrong pose: a rotation of
 *     3-10 degrees about a random axis through the grid centre plus a translation of
 *     5-20 mm in a random direction. Their indices are reported in ascending order.
 *   - Time offset: the hand stream is sampled at t + time_offset_s (the eye at t), so a
 *     positive offset means the tracker poses are "from the future" of the eye poses.
 *   - Determinism: one seed gives one session, bit for bit (xoshiro256** seeded by
 *     splitmix64; no rand(), no global state).
 *
 * Pure: no I/O, no allocation; every function is reentrant.
 */
#ifndef ENDOCAL_SYNTH_H
#define ENDOCAL_SYNTH_H

#include <stdint.h>

#include "endocal/motion.h"
#include "endocal/rigid.h"

#define SYNTH_DIST_MIN_MM 40.0
#define SYNTH_DIST_MAX_MM 200.0
#define SYNTH_TILT_MAX_DEG 50.0
#define SYNTH_GRID_W_MM 45.0     /* grid extent along its x axis; origin at a corner */
#define SYNTH_GRID_H_MM 35.0     /* grid extent along its y axis */
#define SYNTH_GRID_WANDER_MM 8.0 /* look-at point: grid centre +- this along x and y */
#define SYNTH_N_WAVES 3          /* slow sinusoids per degree of freedom */
#define SYNTH_WAVE_MAX_HZ 0.35   /* fastest slow wave */
#define SYNTH_WIGGLE_RAD 0.4     /* amplitude of the waves on azimuth and roll */
#define SYNTH_ROLL_MAX_RATE_DEG_S 60.0
#define SYNTH_AZIMUTH_MAX_RATE_DEG_S 45.0

/* Defaults (synth_params_default). */
#define SYNTH_DEFAULT_RATE_HZ 30.0
#define SYNTH_DEFAULT_EYE_NOISE_DEG 0.15
#define SYNTH_DEFAULT_EYE_NOISE_MM 0.4
#define SYNTH_DEFAULT_EYE_NOISE_DEPTH_MM 1.0
#define SYNTH_DEFAULT_HAND_NOISE_DEG 0.1
#define SYNTH_DEFAULT_HAND_NOISE_MM 0.25

/* Deterministic PRNG (xoshiro256**), exposed so that emulators reuse the noise model. */
struct synth_rng {
	uint64_t s[4];
};
void synth_rng_seed(struct synth_rng *r, uint64_t seed);
uint64_t synth_rng_next(struct synth_rng *r);
/* Uniform in [0, 1) with 53 random bits. */
double synth_rng_uniform(struct synth_rng *r);
/* Standard normal (Box-Muller: each call draws two uniforms and returns one value, so the
 * stream stays a plain function of the call count). */
double synth_rng_gauss(struct synth_rng *r);

/* One scalar degree of freedom of the hand motion: bias + sum of sinusoids, in [-1, 1]
 * after normalization (amplitudes sum to 1), plus a drift in rad/s for angles. */
struct synth_wave {
	double amp[SYNTH_N_WAVES + 1];   /* last one is the tremor */
	double freq_hz[SYNTH_N_WAVES + 1];
	double phase_rad[SYNTH_N_WAVES + 1];
};

enum synth_motion { SYNTH_MOTION_HAND = 0, SYNTH_MOTION_ROLL = 1, SYNTH_N_MOTIONS };

/* "hand", "roll"; "unknown" otherwise. */
const char *synth_motion_name(enum synth_motion m);
/* Returns EC_OK, or EC_EARG for an unknown name (*out untouched). */
int synth_motion_parse(const char *name, enum synth_motion *out);

/* The smooth trajectory of one session, and the constant transforms of its chain. */
struct synth_trajectory {
	double duration_s;
	enum synth_motion motion;                  /* SYNTH_MOTION_HAND after init */
	struct synth_wave dist, tilt, azimuth, roll, look_x, look_y;
	double azimuth0_rad, azimuth_rate_rad_s;   /* azimuth = azimuth0 + rate t + wiggle */
	double roll0_rad, roll_rate_rad_s;         /* |roll_rate| * duration >= 2 pi */
	struct ec_pose X_marker_from_camera;       /* ground truth */
	struct ec_pose G_tracker_from_grid;        /* constant */
};

/* Builds a trajectory of duration_s seconds (> 0, finite) from seed: waves, X and G.
 * Returns EC_OK, or EC_EARG (NULL, duration not > 0 or not finite); *tr untouched then. */
int synth_trajectory_init(struct synth_trajectory *tr, uint64_t seed, double duration_s);

/* Sets the motion kind of tr (see above); the waves, X and G stay. Returns EC_OK, or
 * EC_EARG (NULL, unknown kind). */
int synth_trajectory_set_motion(struct synth_trajectory *tr, enum synth_motion motion);

/* Noise-free poses at time t_s (seconds from the start; any finite t, also outside
 * [0, duration]): *T_camera_from_grid = E(t), *T_tracker_from_marker = H(t) = G E(t)^-1 X^-1.
 * Either output may be NULL. */
void synth_trajectory_eval(const struct synth_trajectory *tr, double t_s,
			   struct ec_pose *T_camera_from_grid, struct ec_pose *T_tracker_from_marker);

struct synth_params {
	uint32_t n_frames;          /* 2..EC_MAX_FRAMES */
	uint64_t seed;
	double rate_hz;             /* eye frame rate; frame i is at t = i / rate_hz; (0, 1000] */
	double eye_noise_deg;       /* sigma per rotation-vector component, >= 0 */
	double eye_noise_mm;        /* sigma along camera x and y, >= 0 */
	double eye_noise_depth_mm;  /* sigma along camera z (depth), >= 0 */
	double hand_noise_deg;      /* sigma per rotation-vector component, >= 0 */
	double hand_noise_mm;       /* sigma per axis, >= 0 */
	double outlier_fraction;    /* [0, 0.5]: fraction of frames with a misdetected board */
	double time_offset_s;       /* hand sampled at t + this; |offset| <= 1 s */
	enum synth_motion motion;   /* SYNTH_MOTION_HAND (default) or SYNTH_MOTION_ROLL */
};

/* The defaults above; n_frames 300, seed 1, no outliers, no time offset. */
void synth_params_default(struct synth_params *p);

struct synth_truth {
	struct ec_pose X_marker_from_camera;
	struct ec_pose G_tracker_from_grid;
	uint32_t n_outliers;
	uint32_t outlier[EC_MAX_FRAMES];   /* ascending frame indices of the misdetected boards */
};

/* Generates a session: frame i at t_ns = round(i / rate_hz * 1e9), E_i from the trajectory
 * at t_i plus eye noise (plus an outlier error for the chosen frames), H_i from the
 * trajectory at t_i + time_offset_s plus hand noise. The trajectory is
 * synth_trajectory_init(seed, (n_frames - 1) / rate_hz); noise and outliers come from an
 * independent stream of the same seed, so sessions that differ only in noise share the
 * trajectory and truth (the motion kind is p->motion). If traj is not NULL it receives the trajectory used.
 * Returns EC_OK, or EC_EARG (NULL session or truth, a parameter out of its range or not
 * finite); nothing is written then. */
int synth_generate(const struct synth_params *p, struct ec_session *out, struct synth_truth *truth,
		   struct synth_trajectory *traj);

/* Adds the eye / hand noise model above to a pose with the rng (for emulators streaming
 * a trajectory). The sigmas are taken from p; p's other fields are ignored. */
struct ec_pose synth_perturb_eye(struct synth_rng *r, const struct synth_params *p, struct ec_pose E);
struct ec_pose synth_perturb_hand(struct synth_rng *r, const struct synth_params *p, struct ec_pose H);


/* EC_OK when every field of p is in its range above, else EC_EARG (also for NULL). */
int synth_params_check(const struct synth_params *p);

/* Two unsynchronized streams of one session (synth_streams.c), for time-offset tests:
 * eye sample k stamped t_k = round(k / p->rate_hz s) showing instant t_k (E plus eye noise,
 * no outliers), hand sample j stamped s_j = round(j / hand_rate_hz s) over the same span
 * (plus 0.5 s either side) showing instant s_j + p->time_offset_s (H plus hand noise), so
 * the offset (camera stamp - tracker stamp of one instant, timeoffset.h) is
 * p->time_offset_s. p->n_frames eye samples (up to EC_MAX_FRAMES); the trajectory and
 * truth are synth_generate's for the same p. Stamps in ns. speed (> 0, normally 1)
 * scales the trajectory's time (2: everything turns twice as fast). Returns EC_OK, or
 * EC_EARG (NULL, bad p, hand_rate_hz not in (0, 1000], cap_hand too small for
 * (n_frames / rate_hz + 1) hand_rate_hz + 2 samples); *n_hand the samples written. */
struct sync_sample;
int synth_generate_streams(const struct synth_params *p, double hand_rate_hz, double speed,
			   struct sync_sample *hand, uint32_t cap_hand, uint32_t *n_hand, struct sync_sample *eye,
			   struct synth_truth *truth);

#endif
