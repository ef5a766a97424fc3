/*
 * bench_progress.c — what one ENDOCAL_PROGRESS estimate costs: the daemon's progress
 * worker (progworker.h, the code endocald runs, at its nice level) on synthetic
 * hand-held sessions of N pairs at 15 Hz (the synthetic camera's default rate), the
 * daemon's default options. Prints per size "N cpu_median_ms cpu_min_ms wall_median_ms
 * reps motions ready|not-ready predicted_deg predicted_mm": the worker's own measures of
 * the estimate (calib_run + verdict + axes), CPU time of its thread and wall time.
 *   bench_progress [N...]   (default 100 500 1024), 7 estimates per size
 */
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/progworker.h"
#include "endocal/synth.h"

#define REPS 7

static struct progworker w;
static struct synth_truth truth;

static int cmp(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
	unsigned sizes[8] = {100, 500, 1024};
	int ns = 3;
	if (argc > 1) {
		ns = 0;
		for (int i = 1; i < argc && ns < 8; i++)
			sizes[ns++] = (unsigned)strtoul(argv[i], NULL, 10);
	}
	if (progworker_start(&w) != EC_OK)
		return 1;
	for (int k = 0; k < ns; k++) {
		double ms[REPS], cpu[REPS];
		struct progworker_result res;
		for (int r = 0; r < REPS; r++) {
			struct progworker_request *q = progworker_request(&w);
			struct synth_params p;
			synth_params_default(&p);
			p.n_frames = sizes[k];
			p.seed = 5;
			p.rate_hz = 15;
			if (!q || synth_generate(&p, &q->session, &truth, NULL) != EC_OK)
				return 1;
			calib_options_default(&q->opt);
			accept_limits_default(&q->limits);
			q->request_id = r;
			if (progworker_submit(&w) != EC_OK)
				return 1;
			struct pollfd pf = {progworker_fd(&w), POLLIN, 0};
			if (poll(&pf, 1, 60000) != 1 || progworker_take(&w, &res) != EC_OK)
				return 1;
			ms[r] = res.ms;
			cpu[r] = res.cpu_ms;
		}
		qsort(ms, REPS, sizeof ms[0], cmp);
		qsort(cpu, REPS, sizeof cpu[0], cmp);
		printf("%u %.1f %.1f %.1f %d %u %s %.3f %.3f\n", sizes[k], cpu[REPS / 2], cpu[0], ms[REPS / 2], REPS,
		       res.motions, res.ready ? "ready" : "not-ready", res.verdict.rot_deg, res.verdict.trans_mm);
	}
	progworker_stop(&w);
	return 0;
}
