/*
 * synth.c — synthetic hand-held endoscope sessions (see synth.h for the model).
 *
 * The trajectory is analytic: every degree of freedom of the camera relative to the
 * grid (distance, tilt, tilt azimuth, roll, look-at point) is a bias plus a short sum of
 * sinusoids, so it is smooth (C-infinity), can be evaluated at any time, and two streams
 * at different rates sample the same motion. The camera pose is built from these by a
 * look-at construction: optical axis through the look-at point, the camera's x axis
 * from the grid's x axis projected onto the image plane and turned by the roll. With
 * the tilt at most SYNTH_TILT_MAX_DEG (< 90) the projection never degenerates.
 *
 * Random numbers: xoshiro256** (Blackman, Vigna) seeded through splitmix64; normals by
 * Box-Muller. The trajectory and the truth come from the stream of `seed`, the noise and
 * the outliers from an independent stream derived from it.
 */
#include "endocal/synth.h"

#include <math.h>
#include <string.h>

#include "endocal/ec.h"

#define DEG (M_PI / 180.0)
#define TREMOR_AMP 0.004        /* tremor amplitude, in units of each DOF's half range */
#define NOISE_STREAM 0x6e6f697365ull   /* "noise": decorrelates the noise stream */

/* --- PRNG --- */

static uint64_t splitmix64(uint64_t *x)
{
	uint64_t z = (*x += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

void synth_rng_seed(struct synth_rng *r, uint64_t seed)
{
	uint64_t x = seed;
	for (int k = 0; k < 4; k++)
		r->s[k] = splitmix64(&x);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

uint64_t synth_rng_next(struct synth_rng *r)
{
	uint64_t *s = r->s;
	uint64_t result = rotl(s[1] * 5, 7) * 9;
	uint64_t t = s[1] << 17;
	s[2] ^= s[0];
	s[3] ^= s[1];
	s[1] ^= s[2];
	s[0] ^= s[3];
	s[2] ^= t;
	s[3] = rotl(s[3], 45);
	return result;
}

double synth_rng_uniform(struct synth_rng *r)
{
	return (double)(synth_rng_next(r) >> 11) * 0x1.0p-53;
}

double synth_rng_gauss(struct synth_rng *r)
{
	/* 1 - u is in (0, 1], so the log is finite */
	double u1 = 1.0 - synth_rng_uniform(r), u2 = synth_rng_uniform(r);
	return sqrt(-2.0 * log(u1)) * cos(2.0 * M_PI * u2);
}

static double uniform_in(struct synth_rng *r, double lo, double hi)
{
	return lo + (hi - lo) * synth_rng_uniform(r);
}

static struct ec_vec3 random_unit_vec(struct synth_rng *r)
{
	for (;;) {   /* normalized Gaussian vector: uniform on the sphere */
		struct ec_vec3 v = ec_v3(synth_rng_gauss(r), synth_rng_gauss(r), synth_rng_gauss(r));
		double n = ec_v3_norm(v);
		if (n > 1e-6)
			return ec_v3_scale(v, 1.0 / n);
	}
}

static struct ec_quat random_rotation(struct synth_rng *r)
{
	for (;;) {   /* normalized Gaussian 4-vector: uniform on SO(3) */
		struct ec_quat q = {synth_rng_gauss(r), synth_rng_gauss(r), synth_rng_gauss(r),
				    synth_rng_gauss(r)};
		double n = sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
		if (n > 1e-6) {
			struct ec_quat u = {q.w / n, q.x / n, q.y / n, q.z / n};
			if (u.w < 0)
				u.w = -u.w, u.x = -u.x, u.y = -u.y, u.z = -u.z;
			return u;
		}
	}
}

/* --- trajectory --- */

static void wave_init(struct synth_wave *w, struct synth_rng *r, double duration_s)
{
	/* Hand motion: slow waves, faster for short sessions so they still move, but never
	 * above SYNTH_WAVE_MAX_HZ (with the amplitudes below that keeps rotation rates of
	 * each degree of freedom under ~60 deg/s, as a hand moves an endoscope). */
	double f_hi = SYNTH_WAVE_MAX_HZ;
	double f_lo = fmin(0.7 * f_hi, fmax(0.05, 0.5 / duration_s));
	double sum = 0;
	for (int k = 0; k < SYNTH_N_WAVES; k++) {
		w->amp[k] = uniform_in(r, 0.3, 1.0);
		sum += w->amp[k];
		w->freq_hz[k] = uniform_in(r, f_lo, f_hi);
		w->phase_rad[k] = uniform_in(r, 0, 2 * M_PI);
	}
	for (int k = 0; k < SYNTH_N_WAVES; k++)
		w->amp[k] /= sum;
	w->amp[SYNTH_N_WAVES] = TREMOR_AMP;
	w->freq_hz[SYNTH_N_WAVES] = uniform_in(r, 3.0, 8.0);
	w->phase_rad[SYNTH_N_WAVES] = uniform_in(r, 0, 2 * M_PI);
}

static double wave_eval(const struct synth_wave *w, double t)
{
	double v = 0;
	for (int k = 0; k <= SYNTH_N_WAVES; k++)
		v += w->amp[k] * sin(2 * M_PI * w->freq_hz[k] * t + w->phase_rad[k]);
	return v;
}

static const char *const motion_names[SYNTH_N_MOTIONS] = {"hand", "roll"};

const char *synth_motion_name(enum synth_motion m)
{
	return (unsigned)m < SYNTH_N_MOTIONS ? motion_names[m] : "unknown";
}

int synth_motion_parse(const char *name, enum synth_motion *out)
{
	for (int k = 0; name && k < SYNTH_N_MOTIONS; k++)
		if (!strcmp(name, motion_names[k])) {
			*out = (enum synth_motion)k;
			return EC_OK;
		}
	return EC_EARG;
}

int synth_trajectory_set_motion(struct synth_trajectory *tr, enum synth_motion motion)
{
	if (!tr || (unsigned)motion >= SYNTH_N_MOTIONS)
		return EC_EARG;
	tr->motion = motion;
	return EC_OK;
}

int synth_trajectory_init(struct synth_trajectory *tr, uint64_t seed, double duration_s)
{
	if (!tr || !isfinite(duration_s) || !(duration_s > 0))
		return EC_EARG;
	struct synth_trajectory t;
	struct synth_rng r;
	synth_rng_seed(&r, seed);
	t.duration_s = duration_s;
	t.motion = SYNTH_MOTION_HAND;
	wave_init(&t.dist, &r, duration_s);
	wave_init(&t.tilt, &r, duration_s);
	wave_init(&t.azimuth, &r, duration_s);
	wave_init(&t.roll, &r, duration_s);
	wave_init(&t.look_x, &r, duration_s);
	wave_init(&t.look_y, &r, duration_s);
	t.azimuth0_rad = uniform_in(&r, 0, 2 * M_PI);
	t.azimuth_rate_rad_s = (synth_rng_uniform(&r) < 0.5 ? -1 : 1) *
			       fmin(SYNTH_AZIMUTH_MAX_RATE_DEG_S * DEG, uniform_in(&r, 0.5, 1.5) * 2 * M_PI / duration_s);
	t.roll0_rad = uniform_in(&r, 0, 2 * M_PI);
	/* one to 1.5 full turns of roll over the session, unless that is faster than a hand */
	t.roll_rate_rad_s = (synth_rng_uniform(&r) < 0.5 ? -1 : 1) *
			    fmin(SYNTH_ROLL_MAX_RATE_DEG_S * DEG, uniform_in(&r, 1.0, 1.5) * 2 * M_PI / duration_s);
	t.X_marker_from_camera.q = random_rotation(&r);
	t.X_marker_from_camera.t = ec_v3_scale(random_unit_vec(&r), uniform_in(&r, 100, 250));
	t.G_tracker_from_grid.q = random_rotation(&r);
	t.G_tracker_from_grid.t = ec_v3_scale(random_unit_vec(&r), uniform_in(&r, 800, 1600));
	*tr = t;
	return EC_OK;
}

/* T_grid_from_camera at time t by the look-at construction (see the file comment). */
static struct ec_pose grid_from_camera(const struct synth_trajectory *tr, double t_s)
{
	/* a roll-only session: everything but the roll as at t = 0 */
	double t = tr->motion == SYNTH_MOTION_ROLL ? 0.0 : t_s;
	double half = 0.5 * (SYNTH_DIST_MAX_MM - SYNTH_DIST_MIN_MM);
	double d = SYNTH_DIST_MIN_MM + half + half * wave_eval(&tr->dist, t);
	double tilt = fabs(SYNTH_TILT_MAX_DEG * DEG * (0.5 + 0.5 * wave_eval(&tr->tilt, t)));
	double az = tr->azimuth0_rad + tr->azimuth_rate_rad_s * t + SYNTH_WIGGLE_RAD * wave_eval(&tr->azimuth, t);
	double roll = tr->roll0_rad + tr->roll_rate_rad_s * t_s + SYNTH_WIGGLE_RAD * wave_eval(&tr->roll, t_s);
	struct ec_vec3 look = ec_v3(0.5 * SYNTH_GRID_W_MM + SYNTH_GRID_WANDER_MM * wave_eval(&tr->look_x, t),
				    0.5 * SYNTH_GRID_H_MM + SYNTH_GRID_WANDER_MM * wave_eval(&tr->look_y, t), 0);
	/* from the look-at point towards the camera; the camera is on the grid's -z side */
	struct ec_vec3 n = ec_v3(sin(tilt) * cos(az), sin(tilt) * sin(az), -cos(tilt));
	struct ec_vec3 c = ec_v3_add(look, ec_v3_scale(n, d));
	struct ec_vec3 zc = ec_v3_scale(n, -1.0);
	struct ec_vec3 ex = ec_v3(1, 0, 0);
	struct ec_vec3 x0 = ec_v3_sub(ex, ec_v3_scale(zc, ec_v3_dot(ex, zc)));
	x0 = ec_v3_scale(x0, 1.0 / ec_v3_norm(x0));
	struct ec_vec3 y0 = ec_v3_cross(zc, x0);
	struct ec_vec3 xc = ec_v3_add(ec_v3_scale(x0, cos(roll)), ec_v3_scale(y0, sin(roll)));
	struct ec_vec3 yc = ec_v3_cross(zc, xc);
	double R[9] = {xc.x, yc.x, zc.x, xc.y, yc.y, zc.y, xc.z, yc.z, zc.z};
	struct ec_pose p = {ec_quat_from_mat3(R), c};
	return p;
}

void synth_trajectory_eval(const struct synth_trajectory *tr, double t_s,
			   struct ec_pose *T_camera_from_grid, struct ec_pose *T_tracker_from_marker)
{
	struct ec_pose grid_cam = grid_from_camera(tr, t_s);
	if (T_camera_from_grid)
		*T_camera_from_grid = ec_pose_inverse(grid_cam);
	if (T_tracker_from_marker) {
		/* H = G E^-1 X^-1: tracker <- grid <- camera <- marker */
		struct ec_pose tc = ec_pose_compose(tr->G_tracker_from_grid, grid_cam);
		*T_tracker_from_marker = ec_pose_compose(tc, ec_pose_inverse(tr->X_marker_from_camera));
	}
}

/* --- noise and outliers --- */

void synth_params_default(struct synth_params *p)
{
	memset(p, 0, sizeof *p);
	p->n_frames = 300;
	p->seed = 1;
	p->rate_hz = SYNTH_DEFAULT_RATE_HZ;
	p->eye_noise_deg = SYNTH_DEFAULT_EYE_NOISE_DEG;
	p->eye_noise_mm = SYNTH_DEFAULT_EYE_NOISE_MM;
	p->eye_noise_depth_mm = SYNTH_DEFAULT_EYE_NOISE_DEPTH_MM;
	p->hand_noise_deg = SYNTH_DEFAULT_HAND_NOISE_DEG;
	p->hand_noise_mm = SYNTH_DEFAULT_HAND_NOISE_MM;
}

static struct ec_quat small_rotation(struct synth_rng *r, double sigma_rad)
{
	struct ec_vec3 rv = ec_v3(sigma_rad * synth_rng_gauss(r), sigma_rad * synth_rng_gauss(r),
				  sigma_rad * synth_rng_gauss(r));
	return ec_quat_from_rotvec(rv);
}

/* (q, t) -> (dq q, t + dt): a rotation noise of sigma rot_rad per axis on the left
 * (in the "to" frame), then translation noise of sigma sx, sy, sz mm per axis of that
 * frame, drawn in this order. */
static struct ec_pose perturb(struct synth_rng *r, double rot_rad, double sx, double sy, double sz, struct ec_pose P)
{
	struct ec_quat dq = small_rotation(r, rot_rad);
	struct ec_vec3 dt = ec_v3(sx * synth_rng_gauss(r), sy * synth_rng_gauss(r), sz * synth_rng_gauss(r));
	struct ec_pose out = {ec_quat_normalize(ec_quat_mul(dq, P.q)), ec_v3_add(P.t, dt)};
	return out;
}

struct ec_pose synth_perturb_eye(struct synth_rng *r, const struct synth_params *p, struct ec_pose E)
{
	return perturb(r, p->eye_noise_deg * DEG, p->eye_noise_mm, p->eye_noise_mm, p->eye_noise_depth_mm, E);
}

struct ec_pose synth_perturb_hand(struct synth_rng *r, const struct synth_params *p, struct ec_pose H)
{
	return perturb(r, p->hand_noise_deg * DEG, p->hand_noise_mm, p->hand_noise_mm, p->hand_noise_mm, H);
}

/* A misdetected board: kind 0 the half-turn ambiguity, kind 1 a wrong pose. */
static struct ec_pose outlier_pose(struct synth_rng *r, int kind, struct ec_pose E)
{
	struct ec_vec3 centre = ec_v3(0.5 * SYNTH_GRID_W_MM, 0.5 * SYNTH_GRID_H_MM, 0);
	if (kind == 0) {
		/* grid -> grid: p -> Rz(pi) (p - c) + c; E' = E * flip */
		struct ec_pose flip = {{0, 0, 0, 1}, ec_v3(2 * centre.x, 2 * centre.y, 0)};
		return ec_pose_compose(E, flip);
	}
	/* camera -> camera: rotate about the grid centre's image, then shift */
	struct ec_vec3 cc = ec_pose_apply(E, centre);
	struct ec_quat dq = ec_quat_from_axis_angle(random_unit_vec(r), uniform_in(r, 3, 10) * DEG);
	struct ec_vec3 shift = ec_v3_scale(random_unit_vec(r), uniform_in(r, 5, 20));
	struct ec_pose d = {dq, ec_v3_add(ec_v3_sub(cc, ec_quat_rotate(dq, cc)), shift)};
	return ec_pose_compose(d, E);
}

static int finite_nonneg(double v) { return isfinite(v) && v >= 0; }

int synth_params_check(const struct synth_params *p)
{
	if (!p)
		return EC_EARG;
	if (p->n_frames < 2 || p->n_frames > EC_MAX_FRAMES || !isfinite(p->rate_hz) || !(p->rate_hz > 0) ||
	    p->rate_hz > 1000 || !finite_nonneg(p->eye_noise_deg) || !finite_nonneg(p->eye_noise_mm) ||
	    !finite_nonneg(p->eye_noise_depth_mm) || !finite_nonneg(p->hand_noise_deg) ||
	    !finite_nonneg(p->hand_noise_mm) || !finite_nonneg(p->outlier_fraction) ||
	    p->outlier_fraction > 0.5 || !isfinite(p->time_offset_s) || fabs(p->time_offset_s) > 1.0 ||
	    (unsigned)p->motion >= SYNTH_N_MOTIONS)
		return EC_EARG;
	return EC_OK;
}

int synth_generate(const struct synth_params *p, struct ec_session *out, struct synth_truth *truth,
		   struct synth_trajectory *traj)
{
	if (!p || !out || !truth || synth_params_check(p) != EC_OK)
		return EC_EARG;

	struct synth_trajectory tr;
	int rc = synth_trajectory_init(&tr, p->seed, (p->n_frames - 1) / p->rate_hz);
	if (rc == EC_OK)
		rc = synth_trajectory_set_motion(&tr, p->motion);
	if (rc != EC_OK)
		return rc;
	struct synth_rng r;
	synth_rng_seed(&r, p->seed ^ NOISE_STREAM);

	/* outlier frames: partial Fisher-Yates, then marked in a bitmap-like flag array */
	uint32_t n = p->n_frames;
	uint32_t n_out = (uint32_t)lround(p->outlier_fraction * n);
	uint32_t idx[EC_MAX_FRAMES];
	int8_t kind[EC_MAX_FRAMES];
	for (uint32_t i = 0; i < n; i++) {
		idx[i] = i;
		kind[i] = -1;
	}
	for (uint32_t k = 0; k < n_out; k++) {
		uint32_t j = k + (uint32_t)(synth_rng_uniform(&r) * (n - k));
		if (j >= n)
			j = n - 1;
		uint32_t tmp = idx[k];
		idx[k] = idx[j];
		idx[j] = tmp;
		kind[idx[k]] = (int8_t)(k & 1);
	}

	truth->X_marker_from_camera = tr.X_marker_from_camera;
	truth->G_tracker_from_grid = tr.G_tracker_from_grid;
	truth->n_outliers = 0;
	out->n = n;
	for (uint32_t i = 0; i < n; i++) {
		double t = i / p->rate_hz;
		struct ec_pose E, H;
		synth_trajectory_eval(&tr, t, &E, NULL);
		synth_trajectory_eval(&tr, t + p->time_offset_s, NULL, &H);
		if (kind[i] >= 0) {
			E = outlier_pose(&r, kind[i], E);
			truth->outlier[truth->n_outliers++] = i;
		}
		out->pair[i].t_ns = llround(t * 1e9);
		out->pair[i].E = synth_perturb_eye(&r, p, E);
		out->pair[i].H = synth_perturb_hand(&r, p, H);
	}
	if (traj)
		*traj = tr;
	return EC_OK;
}
