/*
 * test_timeoffset.c — the time-offset estimator on two unsynchronized synthetic streams
 * (synth_generate_streams: camera 30 Hz, tracker 60 Hz, default noise): the hand
 * interpolation and its derivative against finite differences, the coarse estimate
 * with its figures, the clear failure on a constant angular speed, the joint
 * refinement's offset column and covariance term against finite differences, the joint
 * refinement of (X, G, offset) to within 1 ms on the offsets with X as accurate
 * as with the true offset given, the smoothed hand stream it fits through (exact on a
 * quadratic motion, its variance factor), its errors against its predicted sd over
 * twelve seeds, the ethz recording's estimate as the minimum of its own objective, and
 * the argument errors.
 */
#include "ec_test.h"

#include <string.h>

/* the frame refinement's static helpers, for the offset column's finite-difference check
 * (chrony's unit-test habit, as test_handeye.c) */
#include "../src/core/handeye_frames.c"

#include "endocal/ec.h"
#include "endocal/metrics.h"
#include "endocal/synth.h"
#include "endocal/session_io.h"
#include "endocal/timeoffset.h"

#define MS 1000000LL
#define HAND_CAP 40000
#define JOINT_TOL_MS 1.0       /* the target */
#define COARSE_TOL_MS 10.0     /* the speeds alone: up to half a tracker period */
#define X_ROT_SLACK_DEG 0.03   /* X error with the estimated offset vs with the truth given */
#define X_TRANS_SLACK_MM 0.3

static struct sync_sample hand[HAND_CAP], eye[EC_MAX_FRAMES];
static uint32_t n_hand;
static struct synth_truth truth;
static struct calib_work cw;
static struct timeoffset_work tw;
static struct ec_session pairs;

static void streams(double offset_ms, uint64_t seed, uint32_t frames)
{
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = frames;
	p.seed = seed;
	p.time_offset_s = offset_ms * 1e-3;
	assert_int_equal(synth_generate_streams(&p, 60.0, 1.0, hand, HAND_CAP, &n_hand, eye, &truth), EC_OK);
}

static void test_interpolate(void **state)
{
	(void)state;
	streams(0, 3, 60);
	struct ec_pose P, P2;
	double vel[6], v2[6];
	uint32_t seg;
	int64_t t = hand[10].t_ns + 5 * MS;
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, t, &P, vel, &seg), EC_OK);
	assert_int_equal(seg, 10);
	/* the velocity is the derivative within the segment */
	const int64_t h = 1 * MS;
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, t + h, &P2, v2, NULL), EC_OK);
	struct ec_vec3 w = ec_quat_to_rotvec(ec_quat_mul(P2.q, ec_quat_conj(P.q)));
	assert_double_equal(w.x / 1e-3, vel[0], 1e-4);
	assert_double_equal(w.y / 1e-3, vel[1], 1e-4);
	assert_double_equal(w.z / 1e-3, vel[2], 1e-4);
	assert_double_equal((P2.t.x - P.t.x) / 1e-3, vel[3], 1e-6);
	/* exact hit, outside, a gap, an invalid sample */
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, hand[4].t_ns, &P, NULL, NULL), EC_OK);
	assert_double_equal(ec_pose_trans_diff_mm(P, hand[4].H), 0, 1e-12);
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, hand[0].t_ns - 1, &P, NULL, NULL), EC_ENOTFOUND);
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, hand[n_hand - 1].t_ns + 1, &P, NULL, NULL),
			 EC_EAGAIN);
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 10 * MS, t, &P, NULL, NULL), EC_ENOTFOUND);
	hand[11].valid = 0;
	assert_int_equal(timeoffset_interpolate(hand, n_hand, 50 * MS, t, &P, NULL, NULL), EC_ENOTFOUND);
	hand[11].valid = 1;
	assert_int_equal(timeoffset_interpolate(NULL, 3, 50 * MS, t, &P, NULL, NULL), EC_EARG);
}

static void test_coarse(void **state)
{
	(void)state;
	const double truths[] = {-50, 8, 33};
	for (int i = 0; i < 3; i++) {
		streams(truths[i], 11, 300);
		struct timeoffset_coarse c;
		assert_int_equal(timeoffset_coarse(hand, n_hand, eye, 300, NULL, &c), EC_OK);
		print_message("coarse: truth %.1f ms, estimate %.2f ms (sd %.2f), contrast %.1f, n %u\n", truths[i],
			      c.offset_ns / 1e6, c.sd_ns / 1e6, c.contrast, c.n_used);
		assert_true(fabs(c.offset_ns / 1e6 - truths[i]) < COARSE_TOL_MS);
		assert_true(c.contrast > TIMEOFFSET_MIN_CONTRAST);
		assert_true(c.sd_ns > 0 && isfinite(c.sd_ns));
	}
}

/* a camera turning at a constant 40 deg/s about its optical axis: no speed variation */
static void test_too_smooth(void **state)
{
	(void)state;
	const double w = 40 * M_PI / 180;
	for (uint32_t j = 0; j < 600; j++) {
		double t = j / 60.0;
		hand[j].t_ns = llround(t * 1e9);
		hand[j].valid = 1;
		hand[j].H.q = ec_quat_from_rotvec(ec_v3(0, 0, w * (t + 0.02)));
		hand[j].H.t = ec_v3(10, 20, 30);
	}
	for (uint32_t k = 0; k < 280; k++) {
		double t = 0.3 + k / 30.0;
		eye[k].t_ns = llround(t * 1e9);
		eye[k].valid = 1;
		eye[k].H.q = ec_quat_from_rotvec(ec_v3(0, 0, -w * t));
		eye[k].H.t = ec_v3(0, 0, 100);
	}
	struct timeoffset_coarse c;
	c.offset_ns = 777;
	assert_int_equal(timeoffset_coarse(hand, 600, eye, 280, NULL, &c), EC_ENUMERIC);
	assert_int_equal(c.reason, TIMEOFFSET_TOO_SMOOTH);
	assert_int_equal(c.offset_ns, 777);
	assert_non_null(strstr(timeoffset_reason_str(c.reason), "too smooth"));
	/* the calibration says so too, at the coarse step */
	struct timeoffset_calib tc;
	struct calib_report rep;
	assert_int_equal(timeoffset_calibrate(hand, 600, eye, 280, NULL, 1, 0, NULL, &cw, &tw, &pairs, &rep, &tc),
			 EC_ENUMERIC);
	assert_int_equal(tc.stage, TIMEOFFSET_ST_COARSE);
	assert_int_equal(tc.coarse.reason, TIMEOFFSET_TOO_SMOOTH);
}

static double rot_err(struct ec_pose X) { return ec_pose_rot_diff_deg(X, truth.X_marker_from_camera); }
static double trans_err(struct ec_pose X) { return ec_pose_trans_diff_mm(X, truth.X_marker_from_camera); }

static void test_joint(void **state)
{
	(void)state;
	const double truths[] = {-50, -17, 0, 8, 33, 80};
	for (int i = 0; i < 6; i++) {
		streams(truths[i], 5, 300);
		struct timeoffset_calib tc;
		struct calib_report rep;
		assert_int_equal(timeoffset_calibrate(hand, n_hand, eye, 300, NULL, 1, 0, NULL, &cw, &tw, &pairs, &rep, &tc),
				 EC_OK);
		double er = rot_err(rep.X), et = trans_err(rep.X);
		/* the same session with the true offset given */
		struct timeoffset_calib tg;
		struct calib_report rg;
		assert_int_equal(timeoffset_calibrate(hand, n_hand, eye, 300, NULL, 0, llround(truths[i] * 1e6), NULL, &cw,
						      &tw, &pairs, &rg, &tg),
				 EC_OK);
		print_message("joint: truth %6.1f ms, coarse %7.2f, joint %7.3f ms (sd %.3f); X error %.4f deg %.3f mm "
			      "(truth given: %.4f deg %.3f mm)\n",
			      truths[i], tc.coarse.offset_ns / 1e6, tc.joint.offset_ns / 1e6, tc.offset_sd_ns / 1e6, er, et,
			      rot_err(rg.X), trans_err(rg.X));
		assert_true(fabs(tc.joint.offset_ns / 1e6 - truths[i]) < JOINT_TOL_MS);
		assert_true(tc.offset_sd_ns > 0 && tc.offset_sd_ns < 1e6);
		assert_true(er < rot_err(rg.X) + X_ROT_SLACK_DEG);
		assert_true(et < trans_err(rg.X) + X_TRANS_SLACK_MM);
		assert_int_equal(tc.stage, TIMEOFFSET_ST_DONE);
	}
}

/* The smoothed hand of the joint refinement: local quadratics and the Hermite segments
 * between them reproduce a quadratic motion (translation) exactly, on samples and
 * between; the velocity is the derivative; the pose, its velocity and the variance
 * factor are continuous across a sample (with its derivative); the variance factor is
 * the sum of the squared weights: 1/3 on a sample inside the stream (7-point
 * quadratic), 1 on the first sample (no neighbours before it). */
static void test_smooth(void **state)
{
	(void)state;
	static struct sync_sample h[40];
	for (int j = 0; j < 40; j++) {
		double s = j / 60.0;
		h[j].t_ns = llround(s * 1e9);
		h[j].valid = 1;
		h[j].H.q = ec_quat_mul(ec_quat_from_rotvec(ec_v3(0.3 * s, 0, 0)), ec_quat_from_rotvec(ec_v3(0, 0, 0.1)));
		h[j].H.t = ec_v3(1 + 20 * s - 30 * s * s, 5, -7 * s * s);
	}
	struct ec_pose P, P2;
	double vel[6], v2[6], k, dk, k2, dk2;
	int64_t t = h[20].t_ns;
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, t, &P, vel, &k, &dk), EC_OK);
	assert_double_equal(P.t.x, h[20].H.t.x, 1e-7);   /* stamps rounded to ns */
	assert_double_equal(P.t.z, h[20].H.t.z, 1e-7);
	assert_double_equal(ec_quat_angle_between(P.q, h[20].H.q), 0, 1e-9);
	assert_double_equal(k, 1.0 / 3.0, 1e-9);
	t = (h[20].t_ns + h[21].t_ns) / 2;
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, t, &P, vel, &k, &dk), EC_OK);
	assert_double_equal(P.t.x, 1 + 20 * (t * 1e-9) - 30 * (t * 1e-9) * (t * 1e-9), 1e-7);   /* exact between too */
	assert_true(k > 0.25 && k < 1.0 / 3.0);   /* lower midway, less so than the chord's 0.29 */
	assert_double_equal(dk, 0, 1e-12);        /* the variance is symmetric about midway */
	assert_double_equal(vel[0], 0.3, 1e-6);   /* rad/s about x */
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, t + MS, &P2, v2, &k2, &dk2), EC_OK);
	assert_double_equal((P2.t.x - P.t.x) / 1e-3, 0.5 * (vel[3] + v2[3]), 1e-6);   /* exact on a quadratic */
	{
		struct ec_pose Pq;
		double vq[6], kp, km, dq;
		assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, t + MS + 1000, &Pq, vq, &kp, &dq), EC_OK);
		assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, t + MS - 1000, &Pq, vq, &km, &dq), EC_OK);
		assert_double_equal((kp - km) / 2000, dk2, 1e-3 * fabs(dk2));   /* per ns */
	}
	/* continuous with its derivative across a sample: no kink for the cost */
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, h[21].t_ns - 1, &P, vel, &k, &dk), EC_OK);
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, h[21].t_ns, &P2, v2, &k2, &dk2), EC_OK);
	for (int c = 0; c < 6; c++)
		assert_double_equal(vel[c], v2[c], 1e-6 * (1 + fabs(v2[c])));
	assert_double_equal(dk, dk2, 1e-12);
	assert_double_equal(k, k2, 1e-9);
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, h[0].t_ns, &P, vel, &k, &dk), EC_OK);
	assert_double_equal(k, 1, 1e-12);
	/* an invalid sample cuts the window: sample 18 smoothed over 17..19 only (linear, 1/3) */
	h[16].valid = 0;
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, h[18].t_ns, &P, vel, &k, &dk), EC_OK);
	assert_double_equal(k, 1.0 / 3.0, 1e-9);
	assert_int_equal(timeoffset_interpolate_smooth(h, 40, 50 * MS, h[15].t_ns + MS, &P, vel, &k, &dk), EC_ENOTFOUND);
}

/* Over twelve sessions (seeds 1..12, offset 8 ms: the camera stamps midway between
 * tracker samples) the joint estimate's errors match its predicted sd: rms error 0.49
 * ms, rms error / sd 1.01, the largest 1.33 ms (seed 4, whose eye noise alone puts it
 * 1.5 ms off: the limit of 300 frames at this noise). With the raw hand stream
 * interpolated (before the smoothing) the same seeds gave rms 0.72 ms and error / sd
 * 2.04: the sd was optimistic and X paid for it. */
static void test_joint_spread(void **state)
{
	(void)state;
	double se = 0, sz = 0, worst = 0;
	const int n = 12;
	for (int seed = 1; seed <= n; seed++) {
		streams(8, (uint64_t)seed, 300);
		struct timeoffset_calib tc;
		struct calib_report rep;
		assert_int_equal(timeoffset_calibrate(hand, n_hand, eye, 300, NULL, 1, 0, NULL, &cw, &tw, &pairs, &rep, &tc),
				 EC_OK);
		double e = tc.joint.offset_ns / 1e6 - 8, z = e / (tc.offset_sd_ns / 1e6);
		se += e * e, sz += z * z, worst = fmax(worst, fabs(e));
	}
	double rms = sqrt(se / n), rz = sqrt(sz / n);
	print_message("joint over %d seeds at 8 ms: rms error %.3f ms, rms error/sd %.2f, largest %.3f ms\n", n, rms, rz,
		      worst);
	assert_true(rms < 0.6);
	assert_true(rz < 1.5);
	assert_true(worst < 1.6);
}

/* ethz prime_sense_1 (tests/data): the joint estimate is the minimum of its own
 * objective. Started 8 ms either side of it, the refinement comes back to within half a
 * millisecond (about 1.5 sd: the trimmed rounds settle on inlier sets that differ by a
 * few of the 1532 frames, whose minima lie a few tenths of a millisecond apart: -19.61
 * and -19.38 ms from -27.7 and -11.7); and the objective's profile over fixed offsets (X and G refined at each,
 * the estimate's noise model and inliers) has its minimum within half a millisecond of
 * it. (The G spread's
 * own minima over fixed offsets lie elsewhere, at -22 ms for the translation and -16
 * ms for the rotation: that is another objective, docs/calibration.md.) */
static struct sync_sample eth_h[8000], eth_e[2000];
static struct session_stamped_pose eth_p[8000];
static uint32_t eth_line[8000];
static uint32_t eth_load(const char *name, int invert, struct sync_sample *out)
{
	char path[600];
	const char *top = getenv("ENDOCAL_TOP");
	snprintf(path, sizeof path, "%s/tests/data/ethz-prime-sense-1/2017-04-09-18-13-10_%s.csv", top ? top : ".", name);
	size_t n = 0;
	struct session_error err;
	assert_int_equal(session_stream_read(path, SESSION_STREAM_ETHZ, eth_p, eth_line, 8000, &n, &err), EC_OK);
	uint32_t m = 0;
	for (size_t k = 0; k < n; k++) {
		int64_t t = llround(eth_p[k].t_s * 1e9);
		if (m && t <= out[m - 1].t_ns)
			continue;   /* a repeated stamp (the Vicon's, printed to 10 ms) */
		out[m].t_ns = t;
		out[m].valid = 1;
		out[m].H = invert ? ec_pose_inverse(eth_p[k].T) : eth_p[k].T;
		m++;
	}
	return m;
}

static void test_ethz_own_minimum(void **state)
{
	(void)state;
	uint32_t nh = eth_load("vicon_prime_sense", 0, eth_h), ne = eth_load("W_camera_rgb_image_raw", 1, eth_e);
	struct calib_options co;
	calib_options_default(&co);
	co.select = CALIB_SELECT_TEMPORAL;
	struct calib_report rep;
	struct timeoffset_calib tc;
	int rc = timeoffset_calibrate(eth_h, nh, eth_e, ne, NULL, 1, 0, &co, &cw, &tw, &pairs, &rep, &tc);
	assert_int_equal(rc, EC_OK);
	double est = tc.joint.offset_ns;
	for (int side = -1; side <= 1; side += 2) {
		int64_t start = llround(est) + side * 8 * MS;
		uint32_t un;
		struct timeoffset_result r;
		assert_int_equal(timeoffset_pair(eth_h, nh, eth_e, ne, start, 50 * MS, &pairs, &un), EC_OK);
		assert_int_equal(timeoffset_refine(eth_h, nh, &pairs, NULL, 0, rep.X, start, NULL, &co.he, &tw, &r), EC_OK);
		print_message("ethz: estimate %.3f ms; from %+.1f ms: %.3f ms\n", est / 1e6, (double)start / 1e6,
			      r.offset_ns / 1e6);
		assert_true(fabs(r.offset_ns - est) < 0.5 * MS);
	}
	/* the profile: the estimate's noise model and inliers, from a refinement there */
	assert_int_equal(timeoffset_pair(eth_h, nh, eth_e, ne, llround(est), 50 * MS, &pairs, &(uint32_t){0}), EC_OK);
	memcpy(&tw.s, &pairs, sizeof tw.s);
	struct he_offset oc = {eth_h, nh, 50 * MS, &tw.s, tw.vel, tw.kappa, tw.dkappa, tw.seg, 0, 0, est, 1e9, est};
	for (uint32_t i = 0; i < pairs.n; i++)
		tw.seg[i][0].a = tw.seg[i][1].a = UINT32_MAX;
	timeoffset_hand_noise(eth_h, nh, tw.scratch, &oc.hr, &oc.ht);
	static uint8_t used[EC_MAX_FRAMES];
	for (uint32_t i = 0; i < pairs.n; i++) {   /* frames interpolable over the profile's range */
		struct ec_pose P;
		int64_t t = pairs.pair[i].t_ns - llround(est);
		used[i] = timeoffset_interpolate(eth_h, nh, 50 * MS, t - 10 * MS, &P, NULL, NULL) == EC_OK &&
			  timeoffset_interpolate(eth_h, nh, 50 * MS, t + 10 * MS, &P, NULL, NULL) == EC_OK;
	}
	static struct frefine_out fo;
	assert_int_equal(he_refine_frames(NULL, used, tc.joint.X, &co.he, &oc, &fo), EC_OK);
	static struct fset fs;
	fs.s = oc.s, fs.oc = &oc, fs.nf = 0;
	for (uint32_t i = 0; i < pairs.n; i++)
		if (used[i])
			fs.inl[fs.nf] = fo.inlier[i], fs.idx[fs.nf++] = (uint16_t)i;
	double best = INFINITY, best_tau = 0, c[17];
	for (int k = 0; k <= 16; k++) {   /* est - 4 .. est + 4 ms, 0.5 ms apart */
		double tau = est + (k - 8) * 0.5 * MS;
		assert_true(oc_set_tau(&fs, tau));
		struct ec_pose X = fo.X, G = fo.G;
		frame_lm(&fs, &X, &G, &fo.nz, 100, FIX_TAU);
		struct fpoint x = fpoint_make(X, G);
		c[k] = frame_robust_cost(&fs, &x, &fo.nz, co.he.trim_k * co.he.trim_k);
		if (c[k] < best)
			best = c[k], best_tau = tau;
	}
	int kb = (int)llround((best_tau - est) / (0.5 * MS)) + 8;
	assert_true(kb > 0 && kb < 16);   /* a minimum inside the profile */
	double den = c[kb - 1] - 2 * c[kb] + c[kb + 1];
	double at = best_tau + 0.25 * MS * (c[kb - 1] - c[kb + 1]) / den;
	print_message("ethz: the objective's profile over fixed offsets: minimum at %.3f ms (estimate %.3f)\n", at / 1e6,
		      est / 1e6);
	assert_true(fabs(at - est) < 0.5 * MS);
}

/* The offset column of the frame refinement (timeoffset.h) against central differences
 * of the residual, at an offset between tracker samples (the interpolation is smooth
 * within a segment), and the kappa gradient term against the difference of d2 with the
 * covariance moving alone. */
static struct sync_sample off_hand[2000], off_eye[200];
static struct ec_session off_s;
static double off_vel[EC_MAX_FRAMES][6], off_kappa[EC_MAX_FRAMES], off_dkappa[EC_MAX_FRAMES];
static struct timeoffset_smooth_seg off_seg[EC_MAX_FRAMES][2];
static void test_offset_jacobian_matches_finite_differences(void **state)
{
	(void)state;
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = 200;
	p.time_offset_s = -0.05;
	struct synth_truth tr;
	uint32_t nh;
	assert_int_equal(synth_generate_streams(&p, 60, 1, off_hand, 2000, &nh, off_eye, &tr), EC_OK);
	uint32_t un;
	assert_int_equal(timeoffset_pair(off_hand, nh, off_eye, 200, -50000000, 50000000, &off_s, &un), EC_OK);
	for (uint32_t i = 0; i < EC_MAX_FRAMES; i++)
		off_seg[i][0].a = off_seg[i][1].a = UINT32_MAX;
	struct he_offset oc = {off_hand, nh, 50000000, &off_s, off_vel, off_kappa, off_dkappa, off_seg, 3e-6, 0.06,
			       -50e6, 50e6, -50e6};
	struct fset fs;
	fs.s = &off_s;
	fs.oc = &oc;
	fs.nf = 1;
	fs.idx[0] = 100;
	fs.inl[0] = 1;
	const double tau = -53.3e6, h = 1e4;   /* ns; 0.01 ms steps inside one segment */
	struct fpoint x = fpoint_make(tr.X_marker_from_camera, tr.G_tracker_from_grid);
	struct fnoise nz = {{1e-5, 1e-5, 2e-5}, {0.2, 0.3, 1.1}, 3e-6, 3e-6, 0.06, 0.75};
	double H[169], g[13], ep[6], em[6], l[3];
	assert_true(oc_set_tau(&fs, tau + h));
	frame_residual(off_s.pair[100].H, off_s.pair[100].E, &x, ep, l, NULL);
	double Fp = frame_normal(&fs, &x, &nz, NULL, NULL, 0);
	assert_true(oc_set_tau(&fs, tau - h));
	frame_residual(off_s.pair[100].H, off_s.pair[100].E, &x, em, l, NULL);
	double Fm = frame_normal(&fs, &x, &nz, NULL, NULL, 0);
	assert_true(oc_set_tau(&fs, tau));
	assert_true(frame_normal(&fs, &x, &nz, H, g, 0) >= 0);
	/* the whole derivative of d2 along the offset (per ms) is 2 g[12] */
	double fd = (Fp - Fm) / (2 * h * 1e-6);
	print_message("d d2 / d offset: analytic %.6g, central difference %.6g\n", 2 * g[12], fd);
	/* (the lever arm's own motion with the offset, in the covariance, is left out: ~2e-4) */
	assert_double_equal(2 * g[12], fd, 1e-3 * fabs(fd) + 1e-9);
	/* the covariance term matters: without it the derivative is measurably off */
	nz.kbar = 0;   /* covariance frozen: kappa_gradient returns 0 */
	assert_true(frame_normal(&fs, &x, &nz, H, g, 0) >= 0);
	nz.kbar = 0.75;
	print_message("without the covariance term: %.6g\n", 2 * g[12]);
	/* and the residual's own derivative: unwhitened column against the difference */
	double e0[6], J12[72];
	frame_residual(off_s.pair[100].H, off_s.pair[100].E, &x, e0, l, J12);
	const double *v = off_vel[100];
	struct ec_vec3 w = ec_v3(v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3);
	struct ec_vec3 u = ec_v3_add(ec_v3_cross(w, ec_v3_sub(x.G.t, off_s.pair[100].H.t)),
				     ec_v3(v[3] * 1e-3, v[4] * 1e-3, v[5] * 1e-3));
	for (int r = 0; r < 6; r++) {
		const double *Jr = &J12[12 * r];
		double a = Jr[6] * w.x + Jr[7] * w.y + Jr[8] * w.z + Jr[9] * u.x + Jr[10] * u.y + Jr[11] * u.z;
		assert_double_equal(a, (ep[r] - em[r]) / (2 * h * 1e-6), 1e-5 * fabs(a) + 1e-9);
	}
}

static void test_errors(void **state)
{
	(void)state;
	streams(0, 2, 50);
	struct timeoffset_coarse c;
	assert_int_equal(timeoffset_coarse(NULL, n_hand, eye, 50, NULL, &c), EC_EARG);
	assert_int_equal(timeoffset_coarse(hand, 1, eye, 50, NULL, &c), EC_EARG);
	struct timeoffset_opts bad = {0};
	bad.max_ns = 10000 * MS;
	bad.step_ns = 1;
	assert_int_equal(timeoffset_coarse(hand, n_hand, eye, 50, &bad, &c), EC_EARG);
	int64_t keep = eye[3].t_ns;
	eye[3].t_ns = eye[2].t_ns;   /* not strictly increasing */
	assert_int_equal(timeoffset_coarse(hand, n_hand, eye, 50, NULL, &c), EC_EARG);
	eye[3].t_ns = keep;
	/* the eye beyond the hand's span: too few intervals */
	for (uint32_t k = 0; k < 50; k++)
		eye[k].t_ns += 1000000 * MS;
	assert_int_equal(timeoffset_coarse(hand, n_hand, eye, 50, NULL, &c), EC_ENUMERIC);
	assert_int_equal(c.reason, TIMEOFFSET_TOO_FEW);
	uint32_t un;
	assert_int_equal(timeoffset_pair(hand, n_hand, eye, 50, 0, 50 * MS, &pairs, &un), EC_OK);
	assert_int_equal(pairs.n, 0);
	assert_int_equal(un, 50);
	struct timeoffset_result r;
	assert_int_equal(timeoffset_refine(hand, n_hand, &pairs, NULL, 0, truth.X_marker_from_camera, 0, NULL, NULL, &tw,
					   &r),
			 EC_ENOTFOUND);
	assert_int_equal(timeoffset_pair(hand, n_hand, eye, 50, 0, 0, &pairs, &un), EC_EARG);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_interpolate), cmocka_unit_test(test_coarse), cmocka_unit_test(test_too_smooth),
		cmocka_unit_test(test_joint),       cmocka_unit_test(test_offset_jacobian_matches_finite_differences),
		cmocka_unit_test(test_errors),      cmocka_unit_test(test_smooth),
		cmocka_unit_test(test_joint_spread),  cmocka_unit_test(test_ethz_own_minimum),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
