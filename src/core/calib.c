/*
 * calib.c — the calibration pipeline of calib.h: motions, gate, selection, solve,
 * quality, with stage timings. The stages themselves live in motion.c, vq.c,
 * select.c, handeye.c, tsai.c, metrics.c and the OpenCV shim; this file only chains
 * them, checks their preconditions once, and keeps the report.
 */
#include "endocal/calib.h"

#include <math.h>
#include <string.h>
#include <time.h>

#include "endocal/cv_handeye.h"
#include "endocal/ec.h"
#include "endocal/select.h"
#include "cancel_internal.h"

static const char *const method_names[CALIB_N_METHODS] = {
	"cga", "tsai", "opencv-tsai", "opencv-park", "opencv-horaud", "opencv-andreff", "opencv-daniilidis",
};
static const char *const select_names[CALIB_N_SELECTS] = {"vq", "temporal", "exhaustive", "all"};
static const char *const stage_names[CALIB_N_STAGES] = {"motions", "gate", "select", "solve", "quality"};

const char *calib_method_name(enum calib_method m)
{
	return (unsigned)m < CALIB_N_METHODS ? method_names[m] : "unknown";
}

const char *calib_select_name(enum calib_select s)
{
	return (unsigned)s < CALIB_N_SELECTS ? select_names[s] : "unknown";
}

const char *calib_stage_name(enum calib_stage st)
{
	return (unsigned)st < CALIB_N_STAGES ? stage_names[st] : "unknown";
}

int calib_method_parse(const char *name, enum calib_method *out)
{
	for (int k = 0; name && k < CALIB_N_METHODS; k++)
		if (!strcmp(name, method_names[k])) {
			*out = (enum calib_method)k;
			return EC_OK;
		}
	return EC_EARG;
}

int calib_select_parse(const char *name, enum calib_select *out)
{
	for (int k = 0; name && k < CALIB_N_SELECTS; k++)
		if (!strcmp(name, select_names[k])) {
			*out = (enum calib_select)k;
			return EC_OK;
		}
	return EC_EARG;
}

void calib_options_default(struct calib_options *o)
{
	memset(o, 0, sizeof *o);
	o->method = CALIB_CGA;
	o->select = CALIB_SELECT_VQ;
	o->theta_t_rad = CALIB_DEFAULT_THETA_T_DEG * M_PI / 180.0;
	o->gate = 1;
	ec_gate_options_default(&o->gate_opt);
	vq_opts_default(&o->vq);
	o->exhaustive_fraction = CALIB_DEFAULT_EXHAUSTIVE_FRACTION;
	handeye_options_default(&o->he);
	o->refine_all_frames = 1;
	o->quality = 1;
	metrics_rel_opts_default(&o->rel);
	o->have_truth = 0;
	o->X_truth = ec_pose_identity();
	o->cancel = NULL;
}

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

/* The consecutive motions (i, i+1), as recorded (no angle pre-selection). A pair
 * without rotation keeps a zero axis: the solvers skip it as a pure translation. */
static uint32_t temporal_motions(const struct ec_session *s, struct ec_motion *out)
{
	uint32_t n = 0;
	for (uint32_t i = 0; i + 1 < s->n; i++) {
		struct ec_motion m = {(uint16_t)i, (uint16_t)(i + 1), {0, 0, 1}, 0};
		struct ec_pose A, B;
		if (ec_motion_poses(s, &m, &A, &B) != EC_OK)
			continue;
		struct ec_vec3 rv = ec_quat_to_rotvec(A.q);
		double ang = ec_v3_norm(rv);
		if (ang > 0) {
			double sg = rv.z < 0 ? -1.0 : 1.0;
			m.axis[0] = (float)(sg * rv.x / ang);
			m.axis[1] = (float)(sg * rv.y / ang);
			m.axis[2] = (float)(sg * rv.z / ang);
		}
		m.angle_rad = (float)ang;
		out[n++] = m;
	}
	return n;
}

/* The frames f with used[f] set, ascending, into out; returns their count. */
static uint32_t flagged_frames(uint32_t n_frames, const uint8_t *used, uint32_t *out)
{
	uint32_t c = 0;
	for (uint32_t i = 0; i < n_frames; i++)
		if (used[i])
			out[c++] = i;
	return c;
}

/* The frames that the motions m[0 .. n-1] use, ascending, into out; returns their
 * count. used is scratch of n_frames flags. */
static uint32_t motion_frames(uint32_t n_frames, const struct ec_motion *m, uint32_t n, uint8_t *used, uint32_t *out)
{
	memset(used, 0, n_frames);
	for (uint32_t k = 0; k < n; k++)
		used[m[k].i] = used[m[k].j] = 1;
	return flagged_frames(n_frames, used, out);
}

static int check_options(const struct calib_options *o)
{
	if ((unsigned)o->method >= CALIB_N_METHODS || (unsigned)o->select >= CALIB_N_SELECTS)
		return EC_EARG;
	if (!(o->theta_t_rad >= 0 && o->theta_t_rad < M_PI / 2))
		return EC_EARG;
	if (o->vq.codebook_size < 1 || o->vq.codebook_size > VQ_MAX_CODEBOOK)
		return EC_EARG;
	if (o->vq_sample > CALIB_MAX_VQ_SAMPLE)
		return EC_EARG;
	if (!(o->exhaustive_fraction >= 0 && o->exhaustive_fraction <= 1))
		return EC_EARG;
	return EC_OK;
}

/* splitmix64, as vq.c: the sample's draws */
static uint64_t rng_next(uint64_t *s)
{
	uint64_t z = (*s += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

static uint64_t rng_below(uint64_t *s, uint64_t n)   /* [0, n), n >= 1 */
{
	return (uint64_t)(((unsigned __int128)rng_next(s) * n) >> 64);
}

/* The pair (i, j), i < j, of lexicographic index p among the n (n - 1) / 2 of n frames. */
static void pair_of(uint64_t p, uint32_t n, uint32_t *i, uint32_t *j)
{
	/* row i starts at i (2 n - i - 1) / 2: solve, then correct the rounding */
	double b = 2.0 * n - 1.0;
	double r = floor(0.5 * (b - sqrt(b * b - 8.0 * (double)p)));
	int64_t k = r < 0 ? 0 : (int64_t)r;
	while (k > 0 && (uint64_t)k * (2 * n - k - 1) / 2 > p)
		k--;
	while ((uint64_t)(k + 1) * (2 * n - k - 2) / 2 <= p)
		k++;
	*i = (uint32_t)k;
	*j = (uint32_t)(k + 1 + (p - (uint64_t)k * (2 * n - k - 1) / 2));
}

/* Every candidate motion, in order (i, j), into out (cap entries, with their angles when
 * want_angle), counting the classes; EC_ECAPACITY when they do not fit, EC_ESTATE when
 * cancelled. */
static int scan_store(struct calib_work *w, struct ec_motion *out, uint32_t cap, uint32_t *n_out,
		      uint32_t count[EC_SCAN_N_CLASSES], const atomic_int *cancel, int want_angle)
{
	const struct ec_scan *sc = &w->scan;
	uint32_t k = 0;
	for (uint32_t i = 0; i + 1 < sc->n; i++) {
		if (cancel_requested(cancel))
			return EC_ESTATE;
		uint32_t len = sc->n - 1 - i;
		if (cap - k >= len) {
			k += ec_scan_row(sc, i, i + 1, sc->n, want_angle, out + k, count);
		} else {
			uint32_t got = ec_scan_row(sc, i, i + 1, sc->n, want_angle, w->row, count);
			if (got > cap - k)
				return EC_ECAPACITY;
			memcpy(out + k, w->row, sizeof(out[0]) * got);
			k += got;
		}
	}
	*n_out = k;
	return EC_OK;
}

/* Every candidate stored in w->chosen (scan_store; angles when want_angle), their count
 * into *nall and *n_cand, their frames flagged in w->used. */
static int store_candidates(struct calib_work *w, uint32_t count[EC_SCAN_N_CLASSES], const atomic_int *cancel,
			    uint32_t *nall, uint32_t *n_cand, int want_angle)
{
	int rc = scan_store(w, w->chosen, EC_MOTION_BUF, nall, count, cancel, want_angle);
	if (rc != EC_OK)
		return rc;
	*n_cand = *nall;
	for (uint32_t k = 0; k < *nall; k++)
		w->used[w->chosen[k].i] = w->used[w->chosen[k].j] = 1;
	return EC_OK;
}

/* Per cell the candidate nearest its codevector (first in (i, j) order on ties), over
 * the n motions m[] (at most EC_MAX_FRAMES); *hint: the previous motion's cell. */
static void keep_nearest(struct calib_work *w, const struct ec_motion *m, uint32_t n, uint32_t *hint)
{
	uint32_t nr = vq_index_offer_axes(&w->index, m[0].axis, sizeof(m[0]), n, hint, w->raise_at, w->raise_cell);
	for (uint32_t r = 0; r < nr; r++)
		w->best[w->raise_cell[r]] = m[w->raise_at[r]];
}

/*
 * VQ selection over motions generated on the fly (calib.h, "select"): trains the
 * codebook on a sample of at most S candidates, then assigns every candidate to its
 * nearest codevector through the sphere index and keeps per cell the nearest one.
 * Sessions of at most 16 S pairs store their candidates (one classification pass) and
 * sample them without replacement in order; longer ones draw S candidates from random
 * pairs and make one more classification pass for the assignment. When all candidates
 * fit in the sample, the result is vq_train's own selection: the full-data LBG.
 * Fills *n_cand, count[], w->used (frames of the candidates) and w->chosen[0 .. *n_sel-1]
 * in (i, j) order.
 */
static int select_vq_scan(struct calib_work *w, const struct calib_options *opt, const atomic_int *cancel,
			  uint32_t count[EC_SCAN_N_CLASSES], uint32_t *n_cand, uint32_t *n_sel)
{
	const struct ec_scan *sc = &w->scan;
	uint32_t N = sc->n;
	uint64_t pairs = (uint64_t)N * (N - 1) / 2;
	uint32_t S = opt->vq_sample ? opt->vq_sample : CALIB_DEFAULT_VQ_SAMPLE;
	if (S < opt->vq.codebook_size)
		S = opt->vq.codebook_size;
	uint64_t rng = opt->vq.seed ^ 0x5eed5a3b1e0fULL;
	uint32_t ns = 0, nall = 0;
	int stored = pairs <= 16 * (uint64_t)S;
	int rc;
	memset(w->used, 0, N);
	if (stored) {
		_Static_assert(16 * (uint64_t)CALIB_MAX_VQ_SAMPLE <= EC_MOTION_BUF, "chosen[] holds 16 S candidates");
		if ((rc = store_candidates(w, count, cancel, &nall, n_cand, 0)) != EC_OK)
			return rc;
		if (nall == 0)
			return EC_OK;
		/* selection sampling (Knuth, Algorithm S): exactly min(S, nall), in order */
		for (uint32_t k = 0; k < nall && ns < S; k++)
			if (nall <= S || rng_below(&rng, nall - k) < S - ns)
				w->sample[ns++] = w->chosen[k];
	} else {
		uint64_t tries = 0, max_tries = 16 * (uint64_t)S;
		while (ns < S && tries < max_tries) {
			uint32_t i, j;
			pair_of(rng_below(&rng, pairs), N, &i, &j);
			tries++;
			if (ec_scan_pair(sc, i, j, &w->sample[ns]) == EC_SCAN_KEPT)
				ns++;
		}
		if (ns == 0) {   /* hardly any candidate: look at them all */
			if ((rc = store_candidates(w, count, cancel, &nall, n_cand, 0)) != EC_OK)
				return rc;
			if (nall == 0)
				return EC_OK;
			stored = 1;
			for (uint32_t k = 0; k < nall && ns < S; k++)
				w->sample[ns++] = w->chosen[k];
		}
	}
	struct vq_opts vo = opt->vq;
	if (!vo.cancel)
		vo.cancel = cancel;
	uint32_t nv;
	rc = select_vq(&w->sel, w->sample, ns, &vo, w->sel_index, VQ_MAX_CODEBOOK, &nv);
	if (rc != EC_OK)
		return rc;
	w->trained = ns;
	if (stored && nall == ns) {
		/* the sample is every candidate: vq_train's selection is the full-data LBG's */
		for (uint32_t k = 0; k < nv; k++) {   /* stored without angles: theirs here */
			w->chosen[k] = w->sample[w->sel_index[k]];
			ec_scan_pair(sc, w->chosen[k].i, w->chosen[k].j, &w->chosen[k]);
		}
		*n_sel = nv;
		return EC_OK;
	}
	if ((rc = vq_index_build(&w->index, &w->sel.u.vq.ws)) != EC_OK)
		return rc;
	uint32_t K = w->sel.vq_result.n_codewords;
	if (stored) {
		uint32_t hint = UINT32_MAX;
		for (uint32_t k = 0; k < nall; k += EC_MAX_FRAMES)
			keep_nearest(w, &w->chosen[k], nall - k < EC_MAX_FRAMES ? nall - k : EC_MAX_FRAMES, &hint);
	} else {
		uint32_t nc = 0, hint = UINT32_MAX;
		for (uint32_t i = 0; i + 1 < N; i++) {
			if (cancel_requested(cancel))
				return EC_ESTATE;
			uint32_t got = ec_scan_row(sc, i, i + 1, N, 0, w->row, count);
			nc += got;
			if (got)
				keep_nearest(w, w->row, got, &hint);
			for (uint32_t k = 0; k < got; k++)
				w->used[w->row[k].j] = 1;
			if (got)
				w->used[i] = 1;
		}
		*n_cand = nc;
	}
	/* the kept ones in (i, j) order, with their angles */
	uint32_t c = 0;
	for (uint32_t j = 0; j < K; j++) {
		if (!(w->index.best[j] >= 0))
			continue;
		struct ec_motion m = w->best[j];
		ec_scan_pair(sc, m.i, m.j, &m);
		uint32_t t = c++;
		while (t > 0 && (w->chosen[t - 1].i > m.i || (w->chosen[t - 1].i == m.i && w->chosen[t - 1].j > m.j))) {
			w->chosen[t] = w->chosen[t - 1];
			t--;
		}
		w->chosen[t] = m;
	}
	*n_sel = c;
	return EC_OK;
}

int calib_run(const struct ec_session *s, const struct calib_options *opt, struct calib_work *w,
	      struct calib_report *out)
{
	struct calib_options defaults;
	if (!s || !w || !out)
		return EC_EARG;
	if (!opt) {
		calib_options_default(&defaults);
		opt = &defaults;
	}
	int rc = check_options(opt);
	if (rc)
		return rc;
	if (s->n > EC_MAX_FRAMES)
		return EC_ECAPACITY;
	if (s->n < 3 || ec_session_first_invalid(s) >= 0)
		return EC_ENUMERIC;
	const atomic_int *cancel = opt->cancel;
	if (cancel_requested(cancel))
		return EC_ESTATE;

	/* built in the work's scratch report so that *out stays untouched on failure */
	struct calib_report *r = &w->report;
	memset(r, 0, sizeof *r);
	r->method = opt->method;
	r->select = opt->select;
	r->frames = s->n;

	double t0 = now_ms(), t1, t2, t3;
	uint32_t n = 0, n_chosen = 0;
	const struct ec_motion *chosen = w->chosen;
	if (opt->select == CALIB_SELECT_TEMPORAL) {
		/* the N - 1 consecutive motions, stored, and ec_motion_gate on them */
		n = temporal_motions(s, w->chosen);
		r->build.pairs = s->n * (s->n - 1) / 2;
		r->build.kept = n;
		t1 = now_ms();
		if (n == 0)
			return EC_ENUMERIC;
		if (cancel_requested(cancel))
			return EC_ESTATE;
		if (opt->gate) {
			rc = ec_motion_gate(s, w->chosen, &n, &opt->gate_opt, &r->gate);
			if (rc)
				return rc;
			r->gated = 1;
			if (n == 0)
				return EC_ENUMERIC;
		}
		t2 = now_ms();
		if (cancel_requested(cancel))
			return EC_ESTATE;
		memset(w->used, 0, s->n);
		for (uint32_t k = 0; k < n; k++)
			w->used[w->chosen[k].i] = w->used[w->chosen[k].j] = 1;
		n_chosen = n;
		r->motions_candidate = n;
		t3 = now_ms();
	} else {
		/* motions generated from the frames: the frames by coordinate and the gate's
		 * tolerances and consensus from samples (stage "motions"); the pre-selection and
		 * the screw tests run inside the selection's passes (stage "select") */
		rc = ec_scan_init(&w->scan, s, opt->theta_t_rad, opt->gate ? &opt->gate_opt : NULL, &r->gate);
		if (rc)
			return rc;
		r->gated = opt->gate != 0;
		t1 = t2 = now_ms();
		if (cancel_requested(cancel))
			return EC_ESTATE;
		uint32_t count[EC_SCAN_N_CLASSES] = {0};
		if (opt->select == CALIB_SELECT_VQ) {
			rc = select_vq_scan(w, opt, cancel, count, &n, &n_chosen);
			if (rc)
				return rc;
			r->codebook_size = w->sel.vq_result.n_codewords;
			r->vq_iterations = w->sel.vq_result.iterations;
			r->vq_distortion = w->sel.vq_result.distortion;
			r->vq_trained = w->trained;
		} else {
			uint32_t nall;
			memset(w->used, 0, s->n);
			rc = store_candidates(w, count, cancel, &nall, &n, 1);
			if (rc)
				return rc;
			n_chosen = n;
		}
		r->build.pairs = s->n * (s->n - 1) / 2;
		r->build.small_angle = count[EC_SCAN_SMALL_ANGLE];
		r->build.near_half_turn = count[EC_SCAN_NEAR_HALF_TURN];
		r->build.kept = r->build.pairs - r->build.small_angle - r->build.near_half_turn;
		if (r->gated) {
			r->gate.in = r->build.kept;
			r->gate.angle = count[EC_SCAN_ANGLE];
			r->gate.d = count[EC_SCAN_D];
			r->gate.frame = count[EC_SCAN_FRAME];
			r->gate.kept = count[EC_SCAN_KEPT];
		}
		if (r->build.kept == 0 || n == 0)
			return EC_ENUMERIC;
		r->motions_candidate = n;
		if (opt->select == CALIB_SELECT_EXHAUSTIVE) {
			/* auto: as many best pairs as give about N_rs motions, for a like-for-like
			 * comparison with VQ */
			double pairs = 0.5 * (double)n * (double)(n - 1), frac = opt->exhaustive_fraction;
			if (frac <= 0)
				frac = pairs > 0 ? fmin(1.0, 0.5 * opt->vq.codebook_size / pairs) : 1.0;
			rc = select_exhaustive(&w->sel, w->chosen, n, frac, w->sel_index, SELECT_MAX_MOTIONS, &n_chosen,
					       NULL, cancel);
			if (rc)
				return rc;
			for (uint32_t k = 0; k < n_chosen; k++)
				w->chosen[k] = w->chosen[w->sel_index[k]];   /* ascending: in place */
		}
		t3 = now_ms();
	}
	if (n_chosen == 0)
		return EC_ENUMERIC;
	if (cancel_requested(cancel))
		return EC_ESTATE;
	r->motions_used = n_chosen;

	uint32_t nf = 0;
	if (opt->select == CALIB_SELECT_TEMPORAL || opt->select == CALIB_SELECT_ALL)
		for (nf = 0; nf < s->n; nf++)
			w->frame[nf] = nf;
	else
		nf = motion_frames(s->n, chosen, n_chosen, w->frame_used, w->frame);
	r->frames_used = nf;

	struct handeye_options he = opt->he;
	if (!he.cancel)
		he.cancel = cancel;
	switch (opt->method) {
	case CALIB_CGA:
		if (opt->refine_all_frames) {
			/* the refinement over every frame the gate kept (the frames of all
			 * candidate motions), the linear step on the selected motions */
			uint32_t nr = flagged_frames(s->n, w->used, w->refine_frame);
			rc = handeye_solve_frames(s, chosen, n_chosen, w->refine_frame, nr, &he, &r->he);
		} else {
			rc = handeye_solve(s, chosen, n_chosen, &he, &r->he);
		}
		if (rc)
			return rc;
		r->X = r->he.X;
		break;
	case CALIB_TSAI:
		rc = tsai_solve_motions(s, chosen, n_chosen, &r->tsai);
		if (rc)
			return rc;
		r->X = r->tsai.X;
		r->motions_used = r->tsai.n_used;
		break;
	default:
		if (nf < 3)   /* OpenCV needs 3 frames; fewer is degenerate data, not a caller bug */
			return EC_ENUMERIC;
		rc = cv_handeye_calibrate(s, w->frame, nf, (enum cv_handeye_method)(opt->method - CALIB_OPENCV_TSAI), &r->X);
		if (rc)
			return rc;
		r->motions_used = 0;
		break;
	}
	double t4 = now_ms();
	if (!ec_pose_is_finite(r->X))
		return EC_ENUMERIC;
	if (cancel_requested(cancel))
		return EC_ESTATE;
	ec_pose_to_mat4(r->X, r->X_mat4);

	if (opt->quality) {
		if (metrics_relative(s, r->X, &opt->rel, &r->rel) == EC_OK &&
		    metrics_g_spread(s, r->X, &r->spread) == EC_OK)
			r->have_quality = 1;
	}
	if (opt->have_truth && metrics_truth_error(r->X, opt->X_truth, &r->truth) == EC_OK)
		r->have_truth = 1;
	double t5 = now_ms();

	r->stage_ms[CALIB_ST_MOTIONS] = t1 - t0;
	r->stage_ms[CALIB_ST_GATE] = t2 - t1;
	r->stage_ms[CALIB_ST_SELECT] = t3 - t2;
	r->stage_ms[CALIB_ST_SOLVE] = t4 - t3;
	r->stage_ms[CALIB_ST_QUALITY] = t5 - t4;
	r->total_ms = t4 - t0;
	*out = *r;
	return EC_OK;
}
