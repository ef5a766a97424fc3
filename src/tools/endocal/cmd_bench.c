/*
 * endocal bench — the calibration benchmark in the shape of the VQ paper's Table 1:
 * synthetic hand-held sessions of 100, 270, 500 and 1000 frames (several seeds each),
 * every selection (VQ, temporal, exhaustive, all) with our CGA solver and Tsai-Lenz,
 * and the five OpenCV methods on all frames; errors against the ground truth and the
 * time of the whole calibration (motions + gate + selection + solve), then the same on
 * a session with misdetected boards (gross eye-pose outliers).
 *
 *   endocal bench [--frames 100,270,500,1000] [--seeds 3] [--outliers 0.05] [--md FILE]
 *
 * Prints Markdown tables on stdout (and into FILE with --md). Time is wall time of one
 * thread on an otherwise idle machine: the median over the seeds.
 */
#include <errno.h>
#include <stdarg.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cli.h"
#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/synth.h"

#define MAX_SIZES 8
#define MAX_SEEDS 16
#define EXHAUSTIVE_MAX_FRAMES 300   /* O(M^2) in motions: 270 frames take about a second */

static struct ec_session session;
static struct synth_truth truth;
static struct synth_trajectory traj;
static struct calib_work work;

struct combo {
	const char *label;
	enum calib_method method;
	enum calib_select select;
	int refine, gate;
	uint32_t vq_sample;   /* 0: the default sample */
};

/* refine: 0 linear only (the paper's method), 1 refined over every frame the gate kept
 * (the default), 2 refined over the frames of the selected motions only */
static const struct combo combos[] = {
	{"CGA + VQ (ours, default)", CALIB_CGA, CALIB_SELECT_VQ, 1, 1},
	{"CGA + VQ, refined on VQ frames only", CALIB_CGA, CALIB_SELECT_VQ, 2, 1},
	{"CGA + VQ, linear (paper)", CALIB_CGA, CALIB_SELECT_VQ, 0, 1},
	{"CGA + VQ, LBG on <= 32768 (all)", CALIB_CGA, CALIB_SELECT_VQ, 1, 1, CALIB_MAX_VQ_SAMPLE},
	{"CGA + VQ, LBG on <= 32768, linear", CALIB_CGA, CALIB_SELECT_VQ, 0, 1, CALIB_MAX_VQ_SAMPLE},
	{"CGA + exhaustive pairs, linear", CALIB_CGA, CALIB_SELECT_EXHAUSTIVE, 0, 1},
	{"CGA + all motions, linear", CALIB_CGA, CALIB_SELECT_ALL, 0, 1},
	{"CGA + temporal order, linear", CALIB_CGA, CALIB_SELECT_TEMPORAL, 0, 1},
	{"CGA + temporal, linear, no gate", CALIB_CGA, CALIB_SELECT_TEMPORAL, 0, 0},
	{"Tsai-Lenz (C) + VQ", CALIB_TSAI, CALIB_SELECT_VQ, 0, 1},
	{"Tsai-Lenz (C) + all motions", CALIB_TSAI, CALIB_SELECT_ALL, 0, 1},
	{"Tsai-Lenz (C) + temporal order", CALIB_TSAI, CALIB_SELECT_TEMPORAL, 0, 0},
	{"OpenCV TSAI, all frames", CALIB_OPENCV_TSAI, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV PARK, all frames", CALIB_OPENCV_PARK, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV HORAUD, all frames", CALIB_OPENCV_HORAUD, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV ANDREFF, all frames", CALIB_OPENCV_ANDREFF, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV DANIILIDIS, all frames", CALIB_OPENCV_DANIILIDIS, CALIB_SELECT_ALL, 0, 0},
};
#define N_COMBOS (sizeof combos / sizeof combos[0])

static const struct combo robust_combos[] = {
	{"CGA + VQ (ours, default)", CALIB_CGA, CALIB_SELECT_VQ, 1, 1},
	{"CGA + VQ, no gate", CALIB_CGA, CALIB_SELECT_VQ, 1, 0},
	{"CGA + VQ, linear (paper), gate", CALIB_CGA, CALIB_SELECT_VQ, 0, 1},
	{"CGA + VQ, linear (paper), no gate", CALIB_CGA, CALIB_SELECT_VQ, 0, 0},
	{"Tsai-Lenz (C) + all motions, gate", CALIB_TSAI, CALIB_SELECT_ALL, 0, 1},
	{"OpenCV TSAI, all frames", CALIB_OPENCV_TSAI, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV PARK, all frames", CALIB_OPENCV_PARK, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV HORAUD, all frames", CALIB_OPENCV_HORAUD, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV ANDREFF, all frames", CALIB_OPENCV_ANDREFF, CALIB_SELECT_ALL, 0, 0},
	{"OpenCV DANIILIDIS, all frames", CALIB_OPENCV_DANIILIDIS, CALIB_SELECT_ALL, 0, 0},
};
#define OPENCV_MAX_FRAMES 1000   /* OpenCV's methods are quadratic in the frames */
#define N_ROBUST (sizeof robust_combos / sizeof robust_combos[0])

struct cell {
	int n_ok, n_fail;
	double rot[MAX_SEEDS], trans[MAX_SEEDS], ms[MAX_SEEDS], cpu[MAX_SEEDS];
	double stage[CALIB_N_STAGES][MAX_SEEDS];
	double spread[MAX_SEEDS];   /* CGA: spread of the selected axes, deg */
	double motions;
};

/* CPU time of this thread: the figure that does not depend on what else the machine runs
 * (quality metrics are off in the bench, so it is the calibration alone) */
static double cpu_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

static double median(double *v, int n)
{
	qsort(v, (size_t)n, sizeof *v, cmp_double);
	return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static double mean(const double *v, int n)
{
	double s = 0;
	for (int k = 0; k < n; k++)
		s += v[k];
	return s / n;
}

static double maxof(const double *v, int n)
{
	double m = v[0];
	for (int k = 1; k < n; k++)
		m = v[k] > m ? v[k] : m;
	return m;
}

static void out2(FILE *md, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void out2(FILE *md, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vprintf(fmt, ap);
	va_end(ap);
	if (md) {
		va_start(ap, fmt);
		vfprintf(md, fmt, ap);
		va_end(ap);
	}
	fflush(stdout);
}

static int run_cell(const struct combo *c, uint32_t frames, int seeds, double outliers, struct cell *cell)
{
	memset(cell, 0, sizeof *cell);
	for (int sd = 0; sd < seeds; sd++) {
		struct synth_params p;
		synth_params_default(&p);
		p.n_frames = frames;
		p.seed = 1000 + (uint64_t)sd;
		p.outlier_fraction = outliers;
		if (synth_generate(&p, &session, &truth, &traj) != EC_OK)
			return -1;
		struct calib_options o;
		calib_options_default(&o);
		o.method = c->method;
		o.select = c->select;
		o.he.refine = c->refine != 0;
		if (c->refine == 2)
			o.refine_all_frames = 0;
		o.gate = c->gate;
		o.vq_sample = c->vq_sample;
		o.quality = 0;
		o.have_truth = 1;
		o.X_truth = truth.X_marker_from_camera;
		struct calib_report r;
		double c0 = cpu_ms();
		int rc = calib_run(&session, &o, &work, &r);
		double c1 = cpu_ms();
		if (rc != EC_OK || !r.have_truth) {
			cell->n_fail++;
			continue;
		}
		cell->rot[cell->n_ok] = r.truth.rot_err_deg;
		cell->trans[cell->n_ok] = r.truth.trans_err_mm;
		cell->ms[cell->n_ok] = r.total_ms;
		cell->cpu[cell->n_ok] = c1 - c0;
		cell->spread[cell->n_ok] = r.he.linear.axis_spread_rad * 180.0 / M_PI;
		for (int st = 0; st < CALIB_N_STAGES; st++)
			cell->stage[st][cell->n_ok] = r.stage_ms[st];
		cell->motions += c->method >= CALIB_OPENCV_TSAI ? r.frames_used : r.motions_used;
		cell->n_ok++;
	}
	if (cell->n_ok)
		cell->motions /= cell->n_ok;
	return 0;
}

static void print_row(FILE *md, const struct combo *c, struct cell *cell)
{
	if (!cell->n_ok) {
		out2(md, "| %-36s | failed (%d of %d seeds) | | | | | | |\n", c->label, cell->n_fail, cell->n_fail);
		return;
	}
	out2(md, "| %-36s | %8.0f%s | %8.4f | %8.4f | %8.3f | %8.3f | %9.2f | %9.2f |%s\n", c->label,
	     cell->motions, c->method >= CALIB_OPENCV_TSAI ? " fr" : "   ", mean(cell->rot, cell->n_ok),
	     maxof(cell->rot, cell->n_ok), mean(cell->trans, cell->n_ok), maxof(cell->trans, cell->n_ok),
	     median(cell->ms, cell->n_ok), median(cell->cpu, cell->n_ok), cell->n_fail ? " some seeds failed" : "");
}

static void header(FILE *md)
{
	out2(md, "| %-36s | %11s | %8s | %8s | %8s | %8s | %9s | %9s |\n", "method + selection", "motions",
	     "deg mean", "deg max", "mm mean", "mm max", "wall ms", "CPU ms");
	out2(md, "|%s|%s|%s|%s|%s|%s|%s|%s|\n", "--------------------------------------", "-------------:",
	     "---------:", "---------:", "---------:", "---------:", "----------:", "----------:");
}

static int cmd_bench(int argc, char **argv)
{
	static const struct option longopts[] = {
		{"frames", required_argument, 0, 'f'}, {"seeds", required_argument, 0, 's'},
		{"outliers", required_argument, 0, 'o'}, {"md", required_argument, 0, 'm'},
		{"help", no_argument, 0, 'h'}, {0, 0, 0, 0},
	};
	uint32_t sizes[MAX_SIZES] = {100, 270, 500, 1000};
	int n_sizes = 4, seeds = 3;
	double outliers = 0.05;
	const char *md_path = NULL;
	optind = 1;
	for (int c; (c = getopt_long(argc, argv, "h", longopts, NULL)) != -1;) {
		char *end;
		switch (c) {
		case 'f': {
			n_sizes = 0;
			for (char *p = optarg; *p && n_sizes < MAX_SIZES;) {
				long v = strtol(p, &end, 10);
				if (end == p || v < 3 || v > EC_MAX_FRAMES || (*end && *end != ',')) {
					fprintf(stderr, "endocal bench: --frames: '%s' is not a list of frame counts in [3, %d]\n",
						optarg, EC_MAX_FRAMES);
					return 2;
				}
				sizes[n_sizes++] = (uint32_t)v;
				p = *end ? end + 1 : end;
			}
			break;
		}
		case 's':
			seeds = (int)strtol(optarg, &end, 10);
			if (*end || seeds < 1 || seeds > MAX_SEEDS) {
				fprintf(stderr, "endocal bench: --seeds: '%s' is not in [1, %d]\n", optarg, MAX_SEEDS);
				return 2;
			}
			break;
		case 'o':
			if (cli_double("bench", "--outliers", optarg, 0, 0.5, &outliers))
				return 2;
			break;
		case 'm': md_path = optarg; break;
		case 'h':
			printf("usage: endocal bench [--frames 100,270,500,1000] [--seeds 3] [--outliers 0.05] [--md FILE]\n");
			return 0;
		default: return 2;
		}
	}
	FILE *md = NULL;
	if (md_path && !(md = fopen(md_path, "w"))) {
		fprintf(stderr, "endocal bench: %s: %s\n", md_path, strerror(errno));
		return 1;
	}
	const char *machine = getenv("ENDOCAL_MACHINE");
	out2(md, "# Calibration benchmark\n\nMachine: %s.\n\n", machine ? machine : "(not given)");
	struct synth_params p;
	synth_params_default(&p);
	out2(md, "Synthetic hand-held sessions (`endocal synth` defaults: %.0f Hz; eye noise %.2f deg, %.2f mm lateral, "
		 "%.2f mm depth; hand noise %.2f deg, %.2f mm), seeds 1000..%d; errors of X against the ground truth "
		 "(mean and max over the seeds); time = median wall and CPU time of the whole calibration "
		 "(relative motions + pre-selection + gate + selection + solve) on one thread; \"motions\" = motions "
		 "given to the solver, or frames (fr) given to OpenCV. Defaults: theta_t 15 deg, codebook %d.\n\n",
	     p.rate_hz, p.eye_noise_deg, p.eye_noise_mm, p.eye_noise_depth_mm, p.hand_noise_deg, p.hand_noise_mm,
	     999 + seeds, VQ_DEFAULT_CODEBOOK);
	char stages_line[256] = "";
	for (int k = 0; k < n_sizes; k++) {
		char spread_line[256] = "";
		out2(md, "## %u frames (%u motion pairs)\n\n", sizes[k], sizes[k] * (sizes[k] - 1) / 2);
		header(md);
		for (unsigned c = 0; c < N_COMBOS; c++) {
			if (combos[c].select == CALIB_SELECT_EXHAUSTIVE && sizes[k] > EXHAUSTIVE_MAX_FRAMES) {
				out2(md, "| %-36s | skipped: O(M^2) pair rating, M ~ %u motions | | | | | | |\n", combos[c].label,
				     sizes[k] * (sizes[k] - 1) / 2);
				continue;
			}
			if (combos[c].method >= CALIB_OPENCV_TSAI && sizes[k] > OPENCV_MAX_FRAMES) {
				out2(md, "| %-36s | skipped: quadratic in the frames, run up to %d | | | | | | |\n",
				     combos[c].label, OPENCV_MAX_FRAMES);
				continue;
			}
			if (combos[c].select == CALIB_SELECT_ALL && sizes[k] * (sizes[k] - 1) / 2 > EC_MOTION_BUF) {
				out2(md, "| %-36s | skipped: more motions than EC_MOTION_BUF | | | | | | |\n", combos[c].label);
				continue;
			}
			struct cell cell;
			if (run_cell(&combos[c], sizes[k], seeds, 0, &cell)) {
				fprintf(stderr, "endocal bench: synthetic session generation failed\n");
				return 1;
			}
			print_row(md, &combos[c], &cell);
			if (combos[c].method == CALIB_CGA && combos[c].select == CALIB_SELECT_VQ && combos[c].refine == 0 &&
			    cell.n_ok) {
				size_t len = strlen(spread_line);
				snprintf(spread_line + len, sizeof spread_line - len, "%s%s %.2f", len ? "; " : "",
					 combos[c].vq_sample ? "LBG on <= 32768" : "LBG on the sample",
					 mean(cell.spread, cell.n_ok));
			}
			if (c == 0 && cell.n_ok) {
				stages_line[0] = 0;
				size_t len = 0;
				for (int st = 0; st < CALIB_ST_QUALITY; st++)
					len += (size_t)snprintf(stages_line + len, sizeof stages_line - len, "%s%s %.2f",
								st ? ", " : "", calib_stage_name((enum calib_stage)st),
								median(cell.stage[st], cell.n_ok));
			}
		}
		out2(md, "\nDefault pipeline, median wall ms per stage: %s.\n", stages_line);
		out2(md, "Spread of the selected motion axes (handeye.h axis_spread_rad, deg, mean over the seeds): %s.\n\n",
		     spread_line);
	}
	if (outliers > 0) {
		uint32_t nf = 270;
		out2(md, "## Robustness: %u frames, %.0f%% misdetected boards (gross eye-pose outliers)\n\n", nf,
		     outliers * 100);
		header(md);
		for (unsigned c = 0; c < N_ROBUST; c++) {
			struct cell cell;
			if (run_cell(&robust_combos[c], nf, seeds, outliers, &cell)) {
				fprintf(stderr, "endocal bench: synthetic session generation failed\n");
				return 1;
			}
			print_row(md, &robust_combos[c], &cell);
		}
		out2(md, "\n");
	}
	if (md)   /* the time-offset targets (issue 11) are measured by tests/bench_timeoffset.sh */
		fprintf(md, "## Time offset between tracker and camera\n\nSee [bench-timeoffset.md](bench-timeoffset.md) "
			    "(tests/bench_timeoffset.sh, part of make bench).\n");
	if (md && fclose(md)) {
		fprintf(stderr, "endocal bench: %s: %s\n", md_path, strerror(errno));
		return 1;
	}
	return 0;
}
ENDOCAL_COMMAND(bench, cmd_bench, "calibration benchmark on synthetic sessions (VQ paper's Table 1)");
