/*
 * bench_vq.c — times vq_train (and the brute-force reference) on the rotation axes of
 * synthetic hand-held sessions. Built and run by tests/bench_vq.sh; prints markdown
 * table rows on stdout.
 *
 *   bench_vq [--brute] [--textbook] [--reps R] [--seed S] [--exhaustive PAIRS] FRAMES:NRS ...
 *
 * --textbook trains with the plain LBG schedule instead of the defaults: every stage to
 * epsilon (epsilon_split = epsilon) and random split directions (split_random = 1).
 * Times are CPU time of this process (best of R runs), and the wall time next to it;
 * --brute adds one run of the exhaustive-search reference (opts.brute_force) and says
 * whether its result is identical; --exhaustive PAIRS times select_exhaustive instead,
 * keeping that many of the best pairs.
 * A session of FRAMES orientations is a smooth random walk (angular velocity itself a
 * random walk, orientation kept within a cone of about 60 degrees of a mean, as a hand
 * holding an endoscope in front of a grid), sampled at 30 Hz. All FRAMES (FRAMES - 1) / 2
 * relative rotations R_j^-1 R_i are formed and pre-selected like the calibration does
 * (angle >= 15 degrees and >= 15 degrees away from 180), axes flipped to z >= 0.
 * "uniform:M:NRS" instead draws M axes uniformly on the hemisphere.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "endocal/ec.h"
#include "endocal/rigid.h"
#include "endocal/select.h"
#include "endocal/vq.h"

#define THETA_T_RAD (15.0 * M_PI / 180.0)

#define BENCH_MAX_AXES EC_MOTION_BUF   /* the axes of a 1024-frame session */
static VQ_WORKSPACE_WITH(BENCH_MAX_AXES) wsb;
#define ws (wsb.ws)
static float axes[BENCH_MAX_AXES][3];
static struct ec_quat frames[EC_MAX_FRAMES];

static uint64_t rs = 0x1234567;
static double urand(void)
{
	rs ^= rs << 13;
	rs ^= rs >> 7;
	rs ^= rs << 17;
	return (double)(rs >> 11) * 0x1.0p-53;
}

static double gauss(void)
{
	double u = urand() + 1e-300, v = urand();
	return sqrt(-2 * log(u)) * cos(2 * M_PI * v);
}

static uint32_t session_axes(uint32_t nf)
{
	struct ec_quat q = {1, 0, 0, 0}, mean = q;
	struct ec_vec3 w = {0, 0, 0};   /* rad/s */
	const double dt = 1.0 / 30;
	for (uint32_t k = 0; k < nf; k++) {
		/* angular velocity: random walk with damping and a pull back to the mean pose */
		struct ec_vec3 back = ec_quat_to_rotvec(ec_quat_mul(ec_quat_conj(q), mean));
		w.x = 0.97 * w.x + 0.25 * gauss() + 0.6 * back.x;
		w.y = 0.97 * w.y + 0.25 * gauss() + 0.6 * back.y;
		w.z = 0.97 * w.z + 0.25 * gauss() + 0.6 * back.z;
		q = ec_quat_normalize(ec_quat_mul(q, ec_quat_from_rotvec(ec_v3_scale(w, dt))));
		frames[k] = q;
	}
	uint32_t m = 0;
	for (uint32_t i = 0; i < nf; i++)
		for (uint32_t j = i + 1; j < nf; j++) {
			struct ec_vec3 rv = ec_quat_to_rotvec(ec_quat_mul(ec_quat_conj(frames[j]), frames[i]));
			double ang = ec_v3_norm(rv);
			if (ang < THETA_T_RAD || fabs(ang - M_PI) < THETA_T_RAD)
				continue;
			double s = rv.z < 0 ? -1 / ang : 1 / ang;
			axes[m][0] = (float)(rv.x * s);
			axes[m][1] = (float)(rv.y * s);
			axes[m][2] = (float)(rv.z * s);
			m++;
		}
	return m;
}

static uint32_t uniform_axes(uint32_t m)
{
	for (uint32_t i = 0; i < m; i++) {
		double z = urand(), phi = 2 * M_PI * urand(), r = sqrt(1 - z * z);
		axes[i][0] = (float)(r * cos(phi));
		axes[i][1] = (float)(r * sin(phi));
		axes[i][2] = (float)z;
	}
	return m;
}

static double now_ms(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

static double cpu_ms(void)
{
	struct timespec t;
	clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
	return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

static struct select_ws sws;
static struct ec_motion mot[BENCH_MAX_AXES];
static uint32_t sel[BENCH_MAX_AXES];

/* exhaustive pair rating on the same axes: one run, CPU time */
static int run_exhaustive(const char *label, uint32_t m, double pairs)
{
	double fraction = pairs / ((double)m * (m - 1) / 2);
	for (uint32_t i = 0; i < m; i++) {
		memcpy(mot[i].axis, axes[i], sizeof(mot[i].axis));
		mot[i].i = 0;
		mot[i].j = 2;
	}
	struct select_exhaustive_report rep;
	uint32_t n = 0;
	double c0 = cpu_ms();
	int rc = select_exhaustive(&sws, mot, m, fraction, sel, BENCH_MAX_AXES, &n, &rep, NULL);
	double c = cpu_ms() - c0;
	if (rc != EC_OK) {
		fprintf(stderr, "select_exhaustive: %s\n", ec_strerror(rc));
		return 1;
	}
	printf("| %s | %u | %llu | %llu (fraction %.2g) | %u | %.0f |\n", label, m,
	       (unsigned long long)rep.pairs, (unsigned long long)rep.kept, fraction, n, c);
	return 0;
}

int main(int argc, char **argv)
{
	if (vq_workspace_init(&ws, wsb.storage, sizeof wsb.storage) != EC_OK)
		return 1;
	int brute = 0, reps = 5, textbook = 0;
	uint64_t seed = 1;
	double pairs = 0;
	int a = 1;
	for (; a < argc && argv[a][0] == '-'; a++) {
		if (!strcmp(argv[a], "--brute"))
			brute = 1;
		else if (!strcmp(argv[a], "--textbook"))
			textbook = 1;
		else if (!strcmp(argv[a], "--reps") && a + 1 < argc)
			reps = atoi(argv[++a]);
		else if (!strcmp(argv[a], "--seed") && a + 1 < argc)
			seed = strtoull(argv[++a], NULL, 0);
		else if (!strcmp(argv[a], "--exhaustive") && a + 1 < argc)
			pairs = atof(argv[++a]);
		else {
			fprintf(stderr, "usage: bench_vq [--brute] [--textbook] [--reps R] [--seed S] [--exhaustive PAIRS]\n"
					"                FRAMES:NRS|uniform:M:NRS ...\n");
			return 2;
		}
	}
	for (; a < argc; a++) {
		uint32_t nf = 0, m, nrs = 0;
		char label[64];
		rs = 0x1234567;
		if (!strncmp(argv[a], "uniform:", 8)) {
			if (sscanf(argv[a] + 8, "%u:%u", &m, &nrs) != 2 || m > BENCH_MAX_AXES)
				return 2;
			m = uniform_axes(m);
			snprintf(label, sizeof(label), "uniform on the hemisphere");
		} else {
			if (sscanf(argv[a], "%u:%u", &nf, &nrs) != 2 || nf > 1024)   /* all motions must fit in axes[] */
				return 2;
			m = session_axes(nf);
			snprintf(label, sizeof(label), "%u frames", nf);
		}
		if (pairs > 0) {
			if (run_exhaustive(label, m, pairs))
				return 1;
			continue;
		}
		struct vq_opts o;
		vq_opts_default(&o);
		o.codebook_size = nrs;
		o.seed = seed;
		if (textbook) {
			o.epsilon_split = o.epsilon;
			o.split_random = 1;
		}
		static struct vq_result res, ref;
		double best = HUGE_VAL, bestw = HUGE_VAL;
		for (int r = 0; r < reps; r++) {
			double w0 = now_ms(), c0 = cpu_ms();
			int rc = vq_train(&ws, &axes[0][0], sizeof(axes[0]), m, &o, &res);
			double c = cpu_ms() - c0, w = now_ms() - w0;
			if (rc != EC_OK) {
				fprintf(stderr, "vq_train: %s\n", ec_strerror(rc));
				return 1;
			}
			best = c < best ? c : best;
			bestw = w < bestw ? w : bestw;
		}
		char refcol[96] = "-";
		if (brute) {
			o.brute_force = 1;
			double c0 = cpu_ms();
			if (vq_train(&ws, &axes[0][0], sizeof(axes[0]), m, &o, &ref) != EC_OK)
				return 1;
			double tref = cpu_ms() - c0;
			int eq = ref.n_selected == res.n_selected && ref.iterations == res.iterations &&
				 !memcmp(ref.selected, res.selected, sizeof(ref.selected[0]) * ref.n_selected) &&
				 !memcmp(ref.codebook, res.codebook, sizeof(ref.codebook[0]) * ref.n_codewords);
			snprintf(refcol, sizeof(refcol), "%.0f (x%.0f), %s", tref, tref / best,
				 eq ? "identical" : "DIFFERENT");
		}
		double mean_deg = 2 * asin(sqrt(res.distortion) / 2) * 180 / M_PI;
		printf("| %s | %s | %u | %u | %u | %u | %.1f | %.1f | %.1f %% | %.3e | %.2f | %s |\n", label,
		       textbook ? "textbook" : "default", m, nrs, res.n_selected, res.iterations, best, bestw,
		       100.0 * (double)res.tightened / ((double)m * (res.iterations + 1)), res.distortion, mean_deg,
		       refcol);
		fflush(stdout);
	}
	return 0;
}
