/*
 * calibrate_streams.c — `endocal calibrate --hand H.csv --eye E.csv` (calibrate_streams.h).
 *
 * Both files are read whole and checked first (session_stream_read: file, line, field);
 * a repeated stamp drops the later pose (ethz's Vicon prints stamps to 10 ms and repeats
 * a few); a tracker gap longer than --max-gap-ms under a camera pose is refused, naming
 * both files' lines. Then timeoffset_calibrate: pairs at the given offset, or the offset
 * estimated with X.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "calibrate_streams.h"
#include "endocal/ec.h"

#define DEG (180.0 / M_PI)
#define MAX_POSES (1u << 21)

static struct calib_work cwork;
static struct timeoffset_work twork;
static struct ec_session pairs;

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* One stream into samples (ns); repeated stamps dropped and counted. *line_of keeps
 * the file line of every sample kept. Returns 0, or 1 after printing the error. */
static int load(const char *path, enum session_stream_format fmt, int invert, struct sync_sample **out,
		uint32_t **line_out, uint32_t *n_out, uint32_t *repeated, uint32_t *first_repeated)
{
	struct session_stamped_pose *p = malloc(MAX_POSES * sizeof *p);
	uint32_t *line = malloc(MAX_POSES * sizeof *line);
	struct sync_sample *s = malloc(MAX_POSES * sizeof *s);
	size_t n = 0;
	struct session_error err;
	char msg[640];
	if (!p || !line || !s) {
		fprintf(stderr, "endocal calibrate: %s: out of memory\n", path);
		free(p), free(line), free(s);
		return 1;
	}
	int rc = session_stream_read(path, fmt, p, line, MAX_POSES, &n, &err);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal calibrate: %s\n", session_error_format(&err, msg, sizeof msg));
		free(p), free(line), free(s);
		return 1;
	}
	uint32_t m = 0, rep = 0, first = 0;
	for (size_t k = 0; k < n; k++) {
		int64_t t = llround(p[k].t_s * 1e9);
		if (m && t <= s[m - 1].t_ns) {   /* equal (the reader refuses going back) */
			if (!rep++)
				first = line[k];
			continue;
		}
		s[m].t_ns = t;
		s[m].valid = 1;
		s[m].H = invert ? ec_pose_inverse(p[k].T) : p[k].T;
		line[m] = line[k];
		m++;
	}
	free(p);
	*out = s;
	*line_out = line;
	*n_out = m;
	*repeated = rep;
	*first_repeated = first;
	return 0;
}

/* A tracker gap longer than max_gap under an eye pose (at offset): 1 after printing. */
static int check_gaps(const struct streams_opts *so, const struct sync_sample *h, const uint32_t *hl, uint32_t nh,
		      const struct sync_sample *e, const uint32_t *el, uint32_t ne, int64_t offset_ns)
{
	int64_t gap = (int64_t)llround(so->max_gap_ms * 1e6);
	uint32_t a = 0;
	for (uint32_t k = 0; k < ne; k++) {
		int64_t t = e[k].t_ns - offset_ns;
		if (t < h[0].t_ns || t > h[nh - 1].t_ns)
			continue;
		while (a + 1 < nh && h[a + 1].t_ns <= t)
			a++;
		if (a + 1 < nh && h[a].t_ns != t && h[a + 1].t_ns - h[a].t_ns > gap) {
			fprintf(stderr,
				"endocal calibrate: %s: gap of %.1f ms between line %u (t %.3f s) and line %u (t %.3f s) "
				"exceeds --max-gap-ms %g; the camera pose at %s line %u (t %.3f s, offset %.1f ms) falls in "
				"it\n",
				so->hand, (double)(h[a + 1].t_ns - h[a].t_ns) * 1e-6, hl[a], (double)h[a].t_ns * 1e-9,
				hl[a + 1], (double)h[a + 1].t_ns * 1e-9, so->max_gap_ms, so->eye, el[k],
				(double)e[k].t_ns * 1e-9, (double)offset_ns * 1e-6);
			return 1;
		}
	}
	return 0;
}

static const char *stage_name(enum timeoffset_stage st)
{
	switch (st) {
	case TIMEOFFSET_ST_COARSE: return "the coarse offset from the angular speeds";
	case TIMEOFFSET_ST_PAIR: return "pairing the streams";
	case TIMEOFFSET_ST_CALIB: return "the calibration of the pairs";
	case TIMEOFFSET_ST_JOINT: return "the joint refinement of X and the offset";
	case TIMEOFFSET_ST_DONE: return "done";
	}
	return "?";
}

int streams_calibrate(const struct streams_opts *so, const struct calib_options *o, struct calib_report *r,
		      struct streams_info *info)
{
	memset(info, 0, sizeof *info);
	info->so = *so;
	struct sync_sample *h = NULL, *e = NULL;
	uint32_t *hl = NULL, *el = NULL, nh = 0, ne = 0, erep_line = 0;
	int status = 1;
	if (load(so->hand, so->fmt, 0, &h, &hl, &nh, &info->hand_repeated, &info->hand_repeated_line) ||
	    load(so->eye, so->fmt, so->eye_inverse, &e, &el, &ne, &info->eye_repeated, &erep_line))
		goto out;
	info->n_hand = nh;
	info->n_eye = ne;
	if (nh < 2 || ne < 3) {
		fprintf(stderr, "endocal calibrate: %s: %u poses, %s: %u poses: too few to calibrate\n", so->hand, nh,
			so->eye, ne);
		goto out;
	}
	int64_t off = (int64_t)llround(so->offset_ms * 1e6);
	if (check_gaps(so, h, hl, nh, e, el, ne, so->estimate ? 0 : off))
		goto out;
	struct timeoffset_opts to = {0};
	to.max_gap_ns = (int64_t)llround(so->max_gap_ms * 1e6);
	double t0 = now_ms();
	int rc = timeoffset_calibrate(h, nh, e, ne, &to, so->estimate, off, o, &cwork, &twork, &pairs, r, &info->tc);
	info->ms = now_ms() - t0;
	if (rc != EC_OK) {
		const struct timeoffset_calib *tc = &info->tc;
		if (tc->stage == TIMEOFFSET_ST_COARSE && rc == EC_ENUMERIC)
			fprintf(stderr, "endocal calibrate: %s, %s: no time offset: %s\n", so->hand, so->eye,
				timeoffset_reason_str(tc->coarse.reason));
		else if (rc == EC_ENOTFOUND && tc->stage <= TIMEOFFSET_ST_CALIB)
			fprintf(stderr,
				"endocal calibrate: %s, %s: fewer than 3 camera poses fall within the tracker stream "
				"(offset %.1f ms): do the two files record the same session?\n",
				so->hand, so->eye, (double)tc->offset_ns * 1e-6);
		else
			fprintf(stderr, "endocal calibrate: %s, %s: %s failed: %s (%s)\n", so->hand, so->eye,
				stage_name(tc->stage), ec_strerror(rc), ec_name(rc));
		goto out;
	}
	if (so->estimate && check_gaps(so, h, hl, nh, e, el, ne, info->tc.offset_ns))
		goto out;
	info->paired = r->frames;
	status = 0;
out:
	free(h), free(e), free(hl), free(el);
	return status;
}

void streams_print_text(const struct streams_info *info)
{
	const struct timeoffset_calib *tc = &info->tc;
	printf("streams: %s %u tracker poses", info->so.hand, info->n_hand);
	if (info->hand_repeated)
		printf(" (%u repeated stamps dropped, first at line %u)", info->hand_repeated, info->hand_repeated_line);
	printf(", %s %u camera poses%s; %u paired (at most %u, evenly strided), %u outside the tracker's span or in "
	       "a gap\n",
	       info->so.eye, info->n_eye, info->so.eye_inverse ? " (inverted)" : "", info->paired, EC_MAX_FRAMES,
	       tc->eye_unpaired);
	if (tc->estimated) {
		printf("time offset (camera stamp - tracker stamp): %.3f ms, sd %.3f ms, estimated with X and G "
		       "(coarse from angular speeds %.2f ms, sd %.2f, contrast %.1f; joint: %u frames, %u inliers, %u "
		       "iterations%s); CPU %.1f ms coarse + %.1f ms joint; %.1f ms (wall) with the calibrations\n",
		       (double)tc->offset_ns * 1e-6, tc->offset_sd_ns * 1e-6, (double)tc->coarse.offset_ns * 1e-6,
		       tc->coarse.sd_ns * 1e-6, tc->coarse.contrast, tc->joint.frames, tc->joint.inlier_frames,
		       tc->joint.iterations, tc->joint.kept_start ? ", kept the start" : "", tc->coarse_ms, tc->joint_ms, info->ms);
	} else {
		printf("time offset (camera stamp - tracker stamp): %.3f ms, given\n", (double)tc->offset_ns * 1e-6);
	}
}

void streams_print_json(struct json_writer *w, const struct streams_info *info)
{
	const struct timeoffset_calib *tc = &info->tc;
	json_kv_number(w, "time_offset_ms", (double)tc->offset_ns * 1e-6);
	json_kv_number(w, "time_offset_sd_ms", tc->offset_sd_ns * 1e-6);
	json_kv_bool(w, "time_offset_estimated", tc->estimated);
	json_key(w, "streams");
	json_begin_object(w);
	json_kv_string(w, "hand", info->so.hand);
	json_kv_string(w, "eye", info->so.eye);
	json_kv_string(w, "format", info->so.fmt == SESSION_STREAM_ETHZ ? "ethz" : "endocal");
	json_kv_bool(w, "eye_inverse", info->so.eye_inverse);
	json_kv_int(w, "hand_poses", info->n_hand);
	json_kv_int(w, "hand_repeated_stamps", info->hand_repeated);
	json_kv_int(w, "eye_poses", info->n_eye);
	json_kv_int(w, "eye_repeated_stamps", info->eye_repeated);
	json_kv_int(w, "eye_unpaired", tc->eye_unpaired);
	json_kv_int(w, "paired", info->paired);
	json_kv_number(w, "max_gap_ms", info->so.max_gap_ms);
	json_end_object(w);
	if (tc->estimated) {
		json_key(w, "time_offset");
		json_begin_object(w);
		json_kv_number(w, "coarse_ms", (double)tc->coarse.offset_ns * 1e-6);
		json_kv_number(w, "coarse_sd_ms", tc->coarse.sd_ns * 1e-6);
		json_kv_number(w, "coarse_contrast", tc->coarse.contrast);
		json_kv_int(w, "coarse_intervals", tc->coarse.n_used);
		json_kv_number(w, "joint_ms", tc->joint.offset_ns * 1e-6);
		json_kv_number(w, "joint_sd_ms", tc->joint.sd_ns * 1e-6);
		json_kv_int(w, "joint_frames", tc->joint.frames);
		json_kv_int(w, "joint_inlier_frames", tc->joint.inlier_frames);
		json_kv_int(w, "joint_iterations", tc->joint.iterations);
		json_kv_bool(w, "joint_kept_start", tc->joint.kept_start);
		json_kv_number(w, "joint_predicted_rot_err_deg", tc->joint.rot_std_rad * DEG);
		json_kv_number(w, "joint_predicted_trans_err_mm", tc->joint.trans_std_mm);
		json_kv_number(w, "coarse_cpu_ms", tc->coarse_ms);
		json_kv_number(w, "joint_cpu_ms", tc->joint_ms);
		json_kv_number(w, "total_time_ms", info->ms);
		json_end_object(w);
	}
}
