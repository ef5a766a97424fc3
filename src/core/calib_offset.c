/*
 * calib_offset.c — calibration from two unsynchronized pose streams, with the time
 * offset given or estimated together with X (timeoffset.h: timeoffset_calibrate).
 */
#include <math.h>
#include <string.h>
#include <time.h>

#include "endocal/ec.h"
#include "endocal/timeoffset.h"

#define DEFAULT_MAX_GAP_NS 50000000LL

/* CPU time of the calling thread in ms (CLOCK_THREAD_CPUTIME_ID: a shared machine or a
 * busy daemon does not inflate it): the only system call here, for the timings */
static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static int pair_and_run(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
			uint32_t n_eye, int64_t offset_ns, int64_t gap, const struct calib_options *copt,
			struct calib_work *cw, struct ec_session *pairs, struct calib_report *rep,
			struct timeoffset_calib *tc)
{
	tc->stage = TIMEOFFSET_ST_PAIR;
	int rc = timeoffset_pair(hand, n_hand, eye, n_eye, offset_ns, gap, pairs, &tc->eye_unpaired);
	if (rc != EC_OK)
		return rc;
	if (pairs->n < 3)
		return EC_ENOTFOUND;
	tc->stage = TIMEOFFSET_ST_CALIB;
	tc->offset_ns = offset_ns;
	return calib_run(pairs, copt, cw, rep);
}

int timeoffset_calibrate(const struct sync_sample *hand, uint32_t n_hand, const struct sync_sample *eye,
			 uint32_t n_eye, const struct timeoffset_opts *topts, int estimate, int64_t offset_ns,
			 const struct calib_options *copt, struct calib_work *cw, struct timeoffset_work *tw,
			 struct ec_session *pairs, struct calib_report *rep, struct timeoffset_calib *tc)
{
	if (!hand || !eye || !cw || !tw || !pairs || !rep || !tc)
		return EC_EARG;
	memset(tc, 0, sizeof *tc);
	int64_t gap = topts && topts->max_gap_ns ? topts->max_gap_ns : DEFAULT_MAX_GAP_NS;
	if (!estimate) {
		int rc = pair_and_run(hand, n_hand, eye, n_eye, offset_ns, gap, copt, cw, pairs, rep, tc);
		if (rc == EC_OK)
			tc->stage = TIMEOFFSET_ST_DONE;
		return rc;
	}
	tc->estimated = 1;
	tc->stage = TIMEOFFSET_ST_COARSE;
	double t0 = now_ms();
	int rc = timeoffset_coarse(hand, n_hand, eye, n_eye, topts, &tc->coarse);
	tc->coarse_ms = now_ms() - t0;
	if (rc != EC_OK)
		return rc;
	rc = pair_and_run(hand, n_hand, eye, n_eye, tc->coarse.offset_ns, gap, copt, cw, pairs, rep, tc);
	if (rc != EC_OK)
		return rc;
	tc->stage = TIMEOFFSET_ST_JOINT;
	const struct handeye_options *ho = copt ? &copt->he : NULL;
	t0 = now_ms();
	rc = timeoffset_refine(hand, n_hand, pairs, NULL, 0, rep->X, tc->coarse.offset_ns, topts, ho, tw, &tc->joint);
	tc->joint_ms = now_ms() - t0;
	if (rc != EC_OK)
		return rc;
	int64_t off = (int64_t)llround(tc->joint.offset_ns);
	rc = pair_and_run(hand, n_hand, eye, n_eye, off, gap, copt, cw, pairs, rep, tc);
	if (rc != EC_OK)
		return rc;
	tc->offset_sd_ns = tc->joint.sd_ns;
	tc->stage = TIMEOFFSET_ST_DONE;
	return EC_OK;
}
