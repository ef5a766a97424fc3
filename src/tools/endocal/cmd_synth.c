/*
 * endocal synth — writes a synthetic hand-held calibration session (synth.h) as a
 * session CSV (session_io.h) and its ground truth as JSON (json.h):
 *
 *   endocal synth --frames N --seed S --out session.csv --truth truth.json
 *                 [--eye-noise-deg D] [--eye-noise-mm M] [--eye-noise-depth-mm Z]
 *                 [--hand-noise-deg D] [--hand-noise-mm M] [--outliers FRACTION]
 *                 [--time-offset-ms T] [--rate HZ] [--motion hand|roll]
 *
 * Truth JSON keys: X_marker_from_camera and G_tracker_from_grid (4x4 row-major, mm),
 * X_quat_wxyz / X_t_mm, X_angle_deg, params (every generator parameter), outliers (frame
 * indices of the misdetected boards), n_outliers, generator. Both files are written
 * atomically (NAME.tmp, fsync, rename). Exit status: 0 done, 1 a file could not be
 * written, 2 bad options.
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "cli.h"
#include "endocal/ec.h"
#include "endocal/json.h"
#include "endocal/session_io.h"
#include "endocal/synth.h"
#include "endocal/timeoffset.h"
#include "endocal/version.h"

static struct ec_session session;
static struct synth_truth truth;

static void usage(FILE *f)
{
	fprintf(f,
		"usage: endocal synth --frames N --seed S --out SESSION.csv --truth TRUTH.json [options]\n"
		"  --frames N              pose pairs, 2..%d (default 300)\n"
		"  --seed S                generator seed, unsigned 64-bit (default 1)\n"
		"  --out FILE              session CSV to write (required)\n"
		"  --truth FILE            ground truth JSON to write (required)\n"
		"  --eye-noise-deg D       eye rotation noise, sigma per axis (default %g)\n"
		"  --eye-noise-mm M        eye lateral noise, sigma along camera x, y (default %g)\n"
		"  --eye-noise-depth-mm Z  eye depth noise, sigma along camera z (default %g)\n"
		"  --hand-noise-deg D      hand rotation noise, sigma per axis (default %g)\n"
		"  --hand-noise-mm M       hand translation noise, sigma per axis (default %g)\n"
		"  --outliers FRACTION     fraction of misdetected boards, 0..0.5 (default 0)\n"
		"  --time-offset-ms T      hand poses sampled T ms later than eye poses, |T| <= 1000 (default 0)\n"
		"  --hand-out H.csv        also write the session as two unsynchronized streams: the tracker's\n"
		"  --eye-out E.csv         (at --hand-rate) and the camera's (at --rate), stamped CSV\n"
		"                          t,x,y,z,qw,qx,qy,qz, offset --time-offset-ms (endocal calibrate --hand)\n"
		"  --hand-rate HZ          tracker rate of --hand-out, (0, 1000] (default 60)\n"
		"  --motion hand|roll      hand: hand-held motion (default); roll: every rotation about the shaft\n"
		"                          (the optical axis), a one-axis session that cannot be calibrated\n"
		"  --rate HZ               frame rate, (0, 1000] (default %g)\n",
		EC_MAX_FRAMES, SYNTH_DEFAULT_EYE_NOISE_DEG, SYNTH_DEFAULT_EYE_NOISE_MM, SYNTH_DEFAULT_EYE_NOISE_DEPTH_MM,
		SYNTH_DEFAULT_HAND_NOISE_DEG, SYNTH_DEFAULT_HAND_NOISE_MM, SYNTH_DEFAULT_RATE_HZ);
}

static int bad(const char *opt, const char *val, const char *why)
{
	return cli_bad_value("synth", opt, val, why);
}

#define MAX_SEED 9007199254740991ull   /* 2^53 - 1: exact as a JSON number */

/* Writes the truth JSON to path.tmp, fsyncs and renames it to path. */
static int write_truth(const char *path, const struct synth_params *p)
{
	char tmp[4096];
	if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp) {
		fprintf(stderr, "endocal synth: --truth '%s': path too long\n", path);
		return 1;
	}
	FILE *f = fopen(tmp, "w");
	if (!f) {
		fprintf(stderr, "endocal synth: cannot create %s: %s\n", tmp, strerror(errno));
		return 1;
	}
	struct json_writer w;
	double M[16];
	const struct ec_pose X = truth.X_marker_from_camera;
	json_init_file(&w, f);
	json_set_indent(&w, 2);
	json_begin_object(&w);
	json_kv_string(&w, "generator", "endocal synth " ENDOCAL_VERSION);
	ec_pose_to_mat4(X, M);
	json_kv_mat4(&w, "X_marker_from_camera", M);
	ec_pose_to_mat4(truth.G_tracker_from_grid, M);
	json_kv_mat4(&w, "G_tracker_from_grid", M);
	const double qv[4] = {X.q.w, X.q.x, X.q.y, X.q.z}, tv[3] = {X.t.x, X.t.y, X.t.z};
	json_key(&w, "X_quat_wxyz");
	json_number_array(&w, qv, 4);
	json_key(&w, "X_t_mm");
	json_number_array(&w, tv, 3);
	json_kv_number(&w, "X_angle_deg", ec_pose_rot_diff_deg(ec_pose_identity(), X));
	json_key(&w, "params");
	json_begin_object(&w);
	json_kv_int(&w, "frames", p->n_frames);
	json_kv_int(&w, "seed", (int64_t)p->seed);
	json_kv_number(&w, "rate_hz", p->rate_hz);
	json_kv_number(&w, "eye_noise_deg", p->eye_noise_deg);
	json_kv_number(&w, "eye_noise_mm", p->eye_noise_mm);
	json_kv_number(&w, "eye_noise_depth_mm", p->eye_noise_depth_mm);
	json_kv_number(&w, "hand_noise_deg", p->hand_noise_deg);
	json_kv_number(&w, "hand_noise_mm", p->hand_noise_mm);
	json_kv_number(&w, "outlier_fraction", p->outlier_fraction);
	json_kv_number(&w, "time_offset_ms", p->time_offset_s * 1e3);
	json_kv_string(&w, "motion", synth_motion_name(p->motion));
	json_end_object(&w);
	json_kv_int(&w, "n_outliers", truth.n_outliers);
	static double idx[EC_MAX_FRAMES];   /* frame indices: exact as doubles, one line */
	for (uint32_t k = 0; k < truth.n_outliers; k++)
		idx[k] = truth.outlier[k];
	json_key(&w, "outliers");
	json_number_array(&w, idx, truth.n_outliers);
	json_end_object(&w);
	int rc = json_finish(&w);
	int e = errno;
	/* on disk before the name points at it */
	if (rc == EC_OK && fsync(fileno(f)) != 0)
		rc = EC_ESYS, e = errno;
	if (fclose(f) != 0 && rc == EC_OK)
		rc = EC_ESYS, e = errno;
	if (rc == EC_OK && rename(tmp, path) != 0)
		rc = EC_ESYS, e = errno;
	if (rc != EC_OK) {
		unlink(tmp);
		fprintf(stderr, "endocal synth: cannot write %s: %s\n", path,
			rc == EC_ESYS ? strerror(e) : ec_strerror(rc));
		return 1;
	}
	return 0;
}

/* The same session as two unsynchronized stamped streams (synth_generate_streams):
 * the tracker at hand_rate, the camera at p->rate_hz, offset p->time_offset_s. */
static int write_streams(const struct synth_params *p, double hand_rate, const char *hand_out, const char *eye_out)
{
	uint32_t cap = (uint32_t)((p->n_frames / p->rate_hz + 2) * hand_rate) + 4, nh = 0;
	struct sync_sample *h = malloc(cap * sizeof *h), *e = malloc(p->n_frames * sizeof *e);
	struct session_stamped_pose *sp = malloc((cap > p->n_frames ? cap : p->n_frames) * sizeof *sp);
	struct synth_truth tr;
	int status = 1;
	if (!h || !e || !sp) {
		fprintf(stderr, "endocal synth: out of memory for the streams\n");
	} else if (synth_generate_streams(p, hand_rate, 1.0, h, cap, &nh, e, &tr) != EC_OK) {
		fprintf(stderr, "endocal synth: the stream generator refused the parameters\n");
	} else {
		struct session_error err;
		char b[512];
		for (uint32_t k = 0; k < nh; k++)
			sp[k].t_s = (double)h[k].t_ns * 1e-9, sp[k].T = h[k].H;
		int rc = session_stream_write(hand_out, sp, nh, &err);
		if (rc == EC_OK) {
			for (uint32_t k = 0; k < p->n_frames; k++)
				sp[k].t_s = (double)e[k].t_ns * 1e-9, sp[k].T = e[k].H;
			rc = session_stream_write(eye_out, sp, p->n_frames, &err);
		}
		if (rc != EC_OK)
			fprintf(stderr, "endocal synth: %s\n", session_error_format(&err, b, sizeof b));
		else {
			printf("endocal synth: streams: %u tracker poses at %g Hz -> %s, %u camera poses at %g Hz -> %s "
			       "(offset %g ms)\n",
			       nh, hand_rate, hand_out, (unsigned)p->n_frames, p->rate_hz, eye_out, p->time_offset_s * 1e3);
			status = 0;
		}
	}
	free(h), free(e), free(sp);
	return status;
}

static int cmd_synth(int argc, char **argv)
{
	struct synth_params p;
	synth_params_default(&p);
	const char *out = NULL, *truth_path = NULL, *hand_out = NULL, *eye_out = NULL;
	double hand_rate = 60;
	for (int k = 1; k < argc; k++) {
		const char *opt = argv[k];
		if (!strcmp(opt, "--help") || !strcmp(opt, "-h")) {
			usage(stdout);
			return 0;
		}
		/* --name VALUE or --name=VALUE */
		char name[64];
		const char *val = NULL, *eq = strchr(opt, '=');
		if (strncmp(opt, "--", 2) != 0) {
			fprintf(stderr, "endocal synth: unexpected argument '%s'\n", opt);
			usage(stderr);
			return 2;
		}
		size_t nl = eq ? (size_t)(eq - opt) : strlen(opt);
		if (nl >= sizeof name)
			nl = sizeof name - 1;
		memcpy(name, opt, nl);
		name[nl] = 0;
		static const char *const known[] = {"--frames", "--seed", "--out", "--truth", "--eye-noise-deg",
						    "--eye-noise-mm", "--eye-noise-depth-mm", "--hand-noise-deg",
						    "--hand-noise-mm", "--outliers", "--time-offset-ms", "--rate",
						    "--hand-out", "--eye-out", "--hand-rate", "--motion"};
		int found = 0;
		for (unsigned q = 0; q < sizeof known / sizeof known[0]; q++)
			found |= !strcmp(name, known[q]);
		if (!found) {
			fprintf(stderr, "endocal synth: unknown option '%s'\n", name);
			usage(stderr);
			return 2;
		}
		if (eq) {
			val = eq + 1;
		} else if (k + 1 < argc) {
			val = argv[++k];
		} else {
			fprintf(stderr, "endocal synth: option '%s' needs a value\n", name);
			return 2;
		}
		unsigned long long u;
		double d;
		int rc = 0;
		if (!strcmp(name, "--frames")) {
			if (!(rc = cli_u64("synth", name, val, EC_MAX_FRAMES, &u))) {
				if (u < 2)
					return bad(name, val, "at least 2 frames are needed");
				p.n_frames = (uint32_t)u;
			}
		} else if (!strcmp(name, "--seed")) {
			if (!(rc = cli_u64("synth", name, val, MAX_SEED, &u)))
				p.seed = u;
		} else if (!strcmp(name, "--out")) {
			out = val;
		} else if (!strcmp(name, "--truth")) {
			truth_path = val;
		} else if (!strcmp(name, "--eye-noise-deg")) {
			rc = cli_double("synth", name, val, 0, 10, &p.eye_noise_deg);
		} else if (!strcmp(name, "--eye-noise-mm")) {
			rc = cli_double("synth", name, val, 0, 100, &p.eye_noise_mm);
		} else if (!strcmp(name, "--eye-noise-depth-mm")) {
			rc = cli_double("synth", name, val, 0, 100, &p.eye_noise_depth_mm);
		} else if (!strcmp(name, "--hand-noise-deg")) {
			rc = cli_double("synth", name, val, 0, 10, &p.hand_noise_deg);
		} else if (!strcmp(name, "--hand-noise-mm")) {
			rc = cli_double("synth", name, val, 0, 100, &p.hand_noise_mm);
		} else if (!strcmp(name, "--outliers")) {
			rc = cli_double("synth", name, val, 0, 0.5, &p.outlier_fraction);
		} else if (!strcmp(name, "--time-offset-ms")) {
			if (!(rc = cli_double("synth", name, val, -1000, 1000, &d)))
				p.time_offset_s = d * 1e-3;
		} else if (!strcmp(name, "--hand-out")) {
			hand_out = val;
		} else if (!strcmp(name, "--eye-out")) {
			eye_out = val;
		} else if (!strcmp(name, "--hand-rate")) {
			if (!(rc = cli_double("synth", name, val, 0, 1000, &hand_rate)) && !(hand_rate > 0))
				return bad(name, val, "the rate must be above 0 Hz");
		} else if (!strcmp(name, "--motion")) {
			if (synth_motion_parse(val, &p.motion) != EC_OK)
				return bad(name, val, "hand or roll");
		} else if (!strcmp(name, "--rate")) {
			if (!(rc = cli_double("synth", name, val, 0, 1000, &d))) {
				if (!(d > 0))
					return bad(name, val, "the rate must be above 0 Hz");
				p.rate_hz = d;
			}
		}
		if (rc)
			return rc;
		if ((!strcmp(name, "--out") || !strcmp(name, "--truth")) && !*val)
			return bad(name, val, "empty file name");
	}
	if (!out || !truth_path) {
		fprintf(stderr, "endocal synth: %s is required\n", !out ? "--out" : "--truth");
		usage(stderr);
		return 2;
	}
	if (!strcmp(out, truth_path)) {
		fprintf(stderr, "endocal synth: --out and --truth name the same file '%s'\n", out);
		return 2;
	}
	int rc = synth_generate(&p, &session, &truth, NULL);
	if (rc != EC_OK) {   /* the options were checked above: this is a bug */
		fprintf(stderr, "endocal synth: generator refused the parameters: %s\n", ec_strerror(rc));
		return 2;
	}
	struct session_error err;
	rc = session_csv_write(out, &session, &err);
	if (rc != EC_OK) {
		char b[512];
		fprintf(stderr, "endocal synth: %s\n", session_error_format(&err, b, sizeof b));
		return 1;
	}
	if (write_truth(truth_path, &p))
		return 1;
	if ((hand_out != NULL) != (eye_out != NULL)) {
		fprintf(stderr, "endocal synth: --hand-out and --eye-out go together\n");
		return 2;
	}
	if (hand_out && write_streams(&p, hand_rate, hand_out, eye_out))
		return 1;
	printf("endocal synth: %u frames at %g Hz -> %s, truth -> %s (%u misdetected boards, seed %llu)\n",
	       (unsigned)p.n_frames, p.rate_hz, out, truth_path, (unsigned)truth.n_outliers,
	       (unsigned long long)p.seed);
	return 0;
}
ENDOCAL_COMMAND(synth, cmd_synth, "write a synthetic hand-held session (CSV) and its ground truth (JSON)");
