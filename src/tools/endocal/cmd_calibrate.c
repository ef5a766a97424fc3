/*
 * endocal calibrate — offline hand-eye calibration of a recorded session.
 *
 *   endocal calibrate SESSION.csv [options]
 *   endocal calibrate --viking DIR --frames N [options]   (SciKit-Surgery recording)
 *   endocal calibrate --hand H.csv --eye E.csv [--format endocal|ethz] [--eye-inverse]
 *                     [--offset-ms D | --estimate-offset] [--max-gap-ms G] [options]
 *       two raw, unsynchronized pose streams (calibrate_streams.c)
 *   endocal calibrate --lcm-log FILE [--channel ENDOCAL_PAIR] [options]
 *       the daemon's collection from an lcm-logger recording of its pairs
 *   endocal calibrate [--select S --motions N --theta-t DEG --json ...]
 *       without a session: asks the running daemon over LCM (as endocal request calibrate)
 *
 * Reads the pose pairs, runs the pipeline of calib.h and prints X with the motions
 * used, singular values, timings and quality; --json prints one JSON object instead.
 * Nothing is computed until the whole input has been read and checked; a malformed
 * file is reported with its line and field, and the exit status is 1.
 * The acceptance gate (accept.h, the daemon's) judges the result: "verdict: ..." (JSON:
 * "verdict", "verdict_reasons", "verdict_message"); below the limits the exit status is
 * 3 (the result is printed all the same).
 */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calibrate_streams.h"
#include "cli.h"
#include "endocal/accept.h"
#include "endocal/bus.h"
#include "endocal/calib.h"
#include "endocal/ec.h"
#include "endocal/json.h"
#include "endocal/session_io.h"
#include "endocal/version.h"

#define DEG (180.0 / M_PI)

static struct ec_session session;
static struct calib_work work;
static struct streams_info streams;   /* the --hand/--eye path's figures */
static int have_streams;

static void usage(FILE *f)
{
	fprintf(f,
		"usage: endocal calibrate SESSION.csv [options]\n"
		"       endocal calibrate --viking DIR --frames N [options]\n"
		"       endocal calibrate --hand H.csv --eye E.csv [--format endocal|ethz] [--eye-inverse]\n"
		"                         [--offset-ms D | --estimate-offset] [--max-gap-ms G] [options]\n"
		"       endocal calibrate --lcm-log FILE [--channel CH] [options]\n"
		"           (the pairs of the daemon's collection in an lcm-logger recording, default\n"
		"           channel ENDOCAL_PAIR: the daemon's calibration re-run exactly)\n"
		"       endocal calibrate [--select vq|temporal|all] [--motions N] [--theta-t DEG] [--json]\n"
		"           (no session: the running daemon calibrates its collection, over LCM)\n"
		"  SESSION.csv has the header " SESSION_CSV_HEADER "\n"
		"  (t in s, mm, quaternions w,x,y,z; H = T_tracker_from_marker, E = T_camera_from_grid)\n"
		"options:\n"
		"  --method M            cga (default) | tsai | opencv-tsai | opencv-park | opencv-horaud |\n"
		"                        opencv-andreff | opencv-daniilidis\n"
		"  --select S            vq (default) | temporal | exhaustive | all (--selection: the same)\n"
		"  --codebook N          VQ codebook size N_rs (default %d; fewer motions: fewer cells)\n"
		"  --angle-threshold DEG angle pre-selection theta_t (default %.0f)\n"
		"  --seed N              VQ split perturbation and sample seed (default 1)\n"
		"  --vq-sample N         candidates the VQ codebook is trained on (default 4096, at\n"
		"                        most 32768; all of them when fewer)\n"
		"  --exhaustive-fraction F  best fraction of motion pairs kept by --select exhaustive\n"
		"                        (default: about N_rs / 2 pairs)\n"
		"  --no-gate             skip the screw congruence gate\n"
		"  --no-refine           report the linear CGA solution only\n"
		"  --no-robust           refine without trimming motions with large residuals\n"
		"  --length-scale S      scale lengths by S before the linear step (default: automatic)\n"
		"  --truth FILE          JSON with X_marker_from_camera (4x4 row-major, mm): report the error\n"
		"  --accept-rot DEG      acceptance limit of the predicted rotation error (default %.2g)\n"
		"  --accept-trans MM     acceptance limit of the predicted translation error (default %.2g)\n"
		"  --accept-g-spread MM  acceptance limit of the G spread (default %.2g)\n"
		"  --json                one JSON object on stdout\n"
		"two streams (--hand, --eye): one pose per line, the tracker's T_tracker_from_marker and the\n"
		"camera's T_camera_from_grid, not synchronized; the tracker is interpolated at the camera stamps\n"
		"  --format F            endocal (default): header " SESSION_STREAM_HEADER " (s, mm, w first);\n"
		"                        ethz: no header, t, x, y, z, qx, qy, qz, qw (s, metres, w last)\n"
		"  --eye-inverse         the eye file holds T_grid_from_camera (ethz's W_E)\n"
		"  --offset-ms D         camera stamp - tracker stamp of one instant, ms (default 0)\n"
		"  --estimate-offset     estimate the offset with X (angular speeds, then jointly)\n"
		"  --max-gap-ms G        largest tracker interval interpolated across (default %g)\n"
		"exit status: 0 accepted (or not judged: no predicted error), 1 bad input or failed,\n"
		"  2 usage, 3 below the acceptance limits\n",
		VQ_DEFAULT_CODEBOOK, CALIB_DEFAULT_THETA_T_DEG, ACCEPT_DEFAULT_ROT_DEG, ACCEPT_DEFAULT_TRANS_MM,
		ACCEPT_DEFAULT_G_SPREAD_MM, STREAMS_DEFAULT_MAX_GAP_MS);
}

static int parse_double(const char *opt, const char *s, double lo, double hi, double *out)
{
	return cli_double("calibrate", opt, s, lo, hi, out);
}

static void print_pose(const char *name, const struct ec_pose *X, const double M[16])
{
	printf("%s (T_marker_from_camera, mm):\n", name);
	for (int r = 0; r < 4; r++)
		printf("  %12.8f %12.8f %12.8f %12.5f\n", M[4 * r], M[4 * r + 1], M[4 * r + 2], M[4 * r + 3]);
	printf("  q (w x y z) = %.8f %.8f %.8f %.8f   t (mm) = %.5f %.5f %.5f\n", X->q.w, X->q.x, X->q.y, X->q.z,
	       X->t.x, X->t.y, X->t.z);
}

static void print_text(const struct calib_report *r, const struct calib_options *o, const char *src,
		       const struct accept_verdict *v)
{
	printf("endocal calibrate %s: %s, method %s, selection %s\n", ENDOCAL_VERSION, src, calib_method_name(r->method),
	       calib_select_name(r->select));
	if (have_streams)
		streams_print_text(&streams);
	print_pose("X", &r->X, r->X_mat4);
	printf("frames %u; motion pairs %u; pre-selection (theta_t %.1f deg) kept %u, dropped %u small-angle, %u near 180 deg\n",
	       r->frames, r->build.pairs, o->theta_t_rad * DEG, r->build.kept, r->build.small_angle,
	       r->build.near_half_turn);
	if (r->gated)
		printf("screw congruence gate: kept %u of %u; dropped %u angle, %u slide, %u with %u outlier frames "
		       "(tolerances %.3f deg, %.3f mm)\n",
		       r->gate.kept, r->gate.in, r->gate.angle, r->gate.d, r->gate.frame, r->gate.frames_dropped,
		       r->gate.angle_tol_rad * DEG, r->gate.d_tol_mm);
	else
		printf("screw congruence gate: off\n");
	printf("selection: %u candidates -> %u motions used", r->motions_candidate, r->motions_used);
	if (r->select == CALIB_SELECT_VQ)
		printf(" (codebook %u, %u LBG iterations, distortion %.3g)", r->codebook_size, r->vq_iterations,
		       r->vq_distortion);
	if (r->method >= CALIB_OPENCV_TSAI)
		printf("; OpenCV given %u frames", r->frames_used);
	printf("\n");
	if (r->method == CALIB_CGA) {
		const struct handeye_result *h = &r->he;
		printf("linear CGA solve: singular values (two smallest) %.4g %.4g, condition %.4g, axis spread %.2f deg, "
		       "length scale %.4g\n",
		       h->linear.sv[6], h->linear.sv[7], h->linear.cond, h->linear.axis_spread_rad * DEG, h->length_scale);
		printf("  residual RMS at the linear X: %.4f deg, %.4f mm\n", h->rot_rms_linear_rad * DEG,
		       h->trans_rms_linear_mm);
		if (h->refined && h->have_G) {
			printf("refinement of X and G over %u frames: %u inlier frames, %u iterations%s\n", h->refine_nframes,
			       h->inlier_frames, h->iterations,
			       h->refine_kept_start ? " (did not lower the cost: the linear X is kept)" : "");
			printf("  noise estimated per camera axis: rotation %.3f %.3f %.3f deg, translation %.3f %.3f %.3f mm; "
			       "hand rotation %.3f deg\n",
			       h->eye_rot_sigma_rad[0] * DEG, h->eye_rot_sigma_rad[1] * DEG, h->eye_rot_sigma_rad[2] * DEG,
			       h->eye_trans_sigma_mm[0], h->eye_trans_sigma_mm[1], h->eye_trans_sigma_mm[2],
			       h->hand_rot_sigma_rad * DEG);
			printf("  predicted error of X (from that noise): %.4f deg, %.4f mm\n", h->rot_std_rad * DEG,
			       h->trans_std_mm);
			printf("  G = T_tracker_from_grid: q (w x y z) = %.8f %.8f %.8f %.8f   t (mm) = %.4f %.4f %.4f\n",
			       h->G.q.w, h->G.q.x, h->G.q.y, h->G.q.z, h->G.t.x, h->G.t.y, h->G.t.z);
		} else if (h->refined) {
			printf("refinement over motions: %u iterations, %u of %u motions inliers, residual RMS %.4f deg, %.4f mm "
			       "(noise scales %.4f deg, %.4f mm)\n",
			       h->iterations, h->inliers, h->refine_motions, h->rot_rms_rad * DEG, h->trans_rms_mm,
			       h->rot_sigma_rad * DEG, h->trans_sigma_mm);
		}
	}
	printf("timing (ms):");
	for (int st = 0; st < CALIB_N_STAGES; st++)
		printf(" %s %.2f", calib_stage_name((enum calib_stage)st), r->stage_ms[st]);
	printf("; total (without quality) %.2f\n", r->total_ms);
	if (r->have_quality) {
		printf("quality, %u random motions x %u repetitions: translation error %.3f %% (sd %.3f), "
		       "quaternion difference %.5f, Cardan errors %.4f %.4f %.4f deg\n",
		       r->rel.n_motions, r->rel.n_reps, r->rel.trans_pct_mean, r->rel.trans_pct_std,
		       r->rel.quat_norm_mean, r->rel.cardan_deg_mean[0], r->rel.cardan_deg_mean[1],
		       r->rel.cardan_deg_mean[2]);
		printf("spread of G_i = H_i X E_i over %u frames: RMS %.3f mm, %.4f deg (max %.3f mm, %.4f deg)\n",
		       r->spread.n, r->spread.trans_rms_mm, r->spread.rot_rms_deg, r->spread.trans_max_mm,
		       r->spread.rot_max_deg);
	}
	if (r->have_truth)
		printf("error against the truth: %.4f deg, %.4f mm\n", r->truth.rot_err_deg, r->truth.trans_err_mm);
	printf("verdict: %s\n", v->message);
}

static int print_json(const struct calib_report *r, const struct calib_options *o, const char *src,
		      const struct accept_verdict *v)
{
	struct json_writer w;
	json_init_file(&w, stdout);
	json_begin_object(&w);
	json_kv_string(&w, "software", "endocal " ENDOCAL_VERSION);
	json_kv_string(&w, "input", src);
	json_kv_string(&w, "method", calib_method_name(r->method));
	json_kv_string(&w, "select", calib_select_name(r->select));
	json_kv_string(&w, "verdict", accept_kind_name(v->kind));
	json_kv_string(&w, "verdict_reasons", v->reasons);
	json_kv_string(&w, "verdict_message", v->message);
	json_key(&w, "acceptance_limits");
	json_begin_object(&w);
	json_kv_number(&w, "rot_deg", v->limits.rot_deg);
	json_kv_number(&w, "trans_mm", v->limits.trans_mm);
	json_kv_number(&w, "g_spread_mm", v->limits.g_spread_mm);
	json_end_object(&w);
	json_kv_mat4(&w, "X", r->X_mat4);
	json_key(&w, "q_wxyz");
	double q[4] = {r->X.q.w, r->X.q.x, r->X.q.y, r->X.q.z}, t[3] = {r->X.t.x, r->X.t.y, r->X.t.z};
	json_number_array(&w, q, 4);
	json_key(&w, "t_mm");
	json_number_array(&w, t, 3);
	if (r->have_truth) {
		json_kv_number(&w, "rot_err_deg", r->truth.rot_err_deg);
		json_kv_number(&w, "trans_err_mm", r->truth.trans_err_mm);
	}
	json_kv_int(&w, "frames", r->frames);
	json_kv_int(&w, "motion_pairs", r->build.pairs);
	json_kv_number(&w, "angle_threshold_deg", o->theta_t_rad * DEG);
	json_kv_int(&w, "motions_preselected", r->build.kept);
	json_kv_int(&w, "dropped_small_angle", r->build.small_angle);
	json_kv_int(&w, "dropped_near_half_turn", r->build.near_half_turn);
	if (r->gated) {
		json_key(&w, "gate");
		json_begin_object(&w);
		json_kv_int(&w, "in", r->gate.in);
		json_kv_int(&w, "kept", r->gate.kept);
		json_kv_int(&w, "dropped_angle", r->gate.angle);
		json_kv_int(&w, "dropped_slide", r->gate.d);
		json_kv_int(&w, "dropped_frame", r->gate.frame);
		json_kv_int(&w, "frames_dropped", r->gate.frames_dropped);
		json_kv_number(&w, "angle_tol_deg", r->gate.angle_tol_rad * DEG);
		json_kv_number(&w, "slide_tol_mm", r->gate.d_tol_mm);
		json_end_object(&w);
	}
	json_kv_int(&w, "motions_candidate", r->motions_candidate);
	json_kv_int(&w, "motions_used", r->motions_used);
	json_kv_int(&w, "frames_used", r->frames_used);
	if (r->select == CALIB_SELECT_VQ) {
		json_kv_int(&w, "codebook_size", r->codebook_size);
		json_kv_int(&w, "vq_iterations", r->vq_iterations);
		json_kv_int(&w, "vq_trained", r->vq_trained);
	}
	if (r->method == CALIB_CGA) {
		const struct handeye_result *h = &r->he;
		json_key(&w, "singular_values");
		json_number_array(&w, h->linear.sv, 8);
		json_kv_number(&w, "sv_smallest", h->linear.sv[7]);
		json_kv_number(&w, "sv_second_smallest", h->linear.sv[6]);
		json_kv_number(&w, "condition", h->linear.cond);
		json_kv_bool(&w, "refined", h->refined);
		json_key(&w, "linear");
		json_begin_object(&w);
		double Ml[16];
		ec_pose_to_mat4(h->linear.X, Ml);
		json_kv_mat4(&w, "X", Ml);
		if (r->have_truth) {
			struct metrics_truth lt;
			if (metrics_truth_error(h->linear.X, o->X_truth, &lt) == EC_OK) {
				json_kv_number(&w, "rot_err_deg", lt.rot_err_deg);
				json_kv_number(&w, "trans_err_mm", lt.trans_err_mm);
			}
		}
		json_kv_number(&w, "residual_rot_rms_deg", h->rot_rms_linear_rad * DEG);
		json_kv_number(&w, "residual_trans_rms_mm", h->trans_rms_linear_mm);
		json_end_object(&w);
		if (h->refined) {
			json_kv_int(&w, "inliers", h->inliers);
			json_kv_number(&w, "residual_rot_rms_deg", h->rot_rms_rad * DEG);
			json_kv_number(&w, "residual_trans_rms_mm", h->trans_rms_mm);
		}
		if (h->refined && h->have_G) {
			json_kv_int(&w, "refine_frames", h->refine_nframes);
			json_kv_int(&w, "inlier_frames", h->inlier_frames);
			json_kv_bool(&w, "refine_kept_linear", h->refine_kept_start);
			json_kv_number(&w, "predicted_rot_err_deg", h->rot_std_rad * DEG);
			json_kv_number(&w, "predicted_trans_err_mm", h->trans_std_mm);
			double MG[16];
			ec_pose_to_mat4(h->G, MG);
			json_kv_mat4(&w, "G_tracker_from_grid", MG);
		}
	}
	json_key(&w, "timing_ms");
	json_begin_object(&w);
	for (int st = 0; st < CALIB_N_STAGES; st++)
		json_kv_number(&w, calib_stage_name((enum calib_stage)st), r->stage_ms[st]);
	json_kv_number(&w, "total", r->total_ms);
	json_end_object(&w);
	if (r->have_quality) {
		json_key(&w, "quality");
		json_begin_object(&w);
		json_kv_int(&w, "random_motions", r->rel.n_motions);
		json_kv_int(&w, "repetitions", r->rel.n_reps);
		json_kv_number(&w, "trans_err_pct", r->rel.trans_pct_mean);
		json_kv_number(&w, "quat_diff_norm", r->rel.quat_norm_mean);
		json_key(&w, "cardan_err_deg");
		json_number_array(&w, r->rel.cardan_deg_mean, 3);
		json_kv_number(&w, "G_spread_trans_rms_mm", r->spread.trans_rms_mm);
		json_kv_number(&w, "G_spread_rot_rms_deg", r->spread.rot_rms_deg);
		json_end_object(&w);
	}
	if (have_streams)
		streams_print_json(&w, &streams);
	json_end_object(&w);
	int rc = json_finish(&w);
	fputc('\n', stdout);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal calibrate: writing JSON failed: %s\n", ec_strerror(rc));
		return 1;
	}
	return 0;
}

/* The acceptance verdict (accept.h; the axes of s name the missing rotation when s is
 * given), then the report; the exit status: 0, 1 (JSON not written), 3 below limits. */
static int report(const struct calib_report *r, const struct calib_options *o, const char *name,
		  const struct ec_session *s, const struct accept_limits *lim, int json)
{
	struct accept_verdict vd;
	int rc = s ? accept_judge_session(s, o->theta_t_rad, r, lim, &vd) : accept_judge(r, lim, NULL, &vd);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal calibrate: acceptance limits invalid\n");
		return 2;
	}
	if (json) {
		if (print_json(r, o, name, &vd))
			return 1;
	} else {
		print_text(r, o, name, &vd);
	}
	if (vd.kind == ACCEPT_BELOW) {
		fprintf(stderr, "endocal calibrate: %s: %s\n", name, vd.message);
		return 3;
	}
	return 0;
}

/* endocal request's implementation (cmd_request.c), shared by the daemon client verbs */
int endocal_request_main(int argc, char **argv, const char *cmd, int verb);

/* A session file or --viking: offline. Neither: the daemon's collection, over LCM. */
static int wants_offline(int argc, char **argv)
{
	static const char *const with_value[] = {"--method", "--select", "--codebook", "--angle-threshold", "--seed",
						 "--exhaustive-fraction", "--length-scale", "--truth", "--frames", "--vq-sample",
						 "--selection", "--motions", "--theta-t", "--timeout", "--lcm-url",
						 "--accept-rot", "--accept-trans", "--accept-g-spread", "--channel"};
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--viking") || !strncmp(a, "--viking=", 9) || !strcmp(a, "--help") || !strcmp(a, "-h") ||
		    !strcmp(a, "--lcm-log") || !strncmp(a, "--lcm-log=", 10) ||
		    !strcmp(a, "--hand") || !strncmp(a, "--hand=", 7) || !strcmp(a, "--eye") || !strncmp(a, "--eye=", 6))
			return 1;
		if (a[0] != '-')
			return 1;
		for (size_t k = 0; k < sizeof with_value / sizeof with_value[0]; k++)
			if (!strcmp(a, with_value[k])) {
				i++;
				break;
			}
	}
	return 0;
}

static int cmd_calibrate(int argc, char **argv)
{
	if (!wants_offline(argc, argv))
		return endocal_request_main(argc, argv, "calibrate", BUS_CMD_CALIBRATE);
	enum { O_METHOD = 256, O_SELECT, O_CODEBOOK, O_ANGLE, O_SEED, O_EXH, O_NOGATE, O_NOREFINE, O_NOROBUST,
	       O_LSCALE, O_TRUTH, O_JSON, O_VIKING, O_FRAMES, O_HAND, O_EYE, O_FORMAT, O_EYEINV, O_OFFSET, O_ESTIMATE,
	       O_MAXGAP, O_ACC_ROT, O_ACC_TRANS, O_ACC_G, O_VQSAMPLE, O_LCMLOG,
	       O_CHANNEL };
	static const struct option longopts[] = {
		{"method", required_argument, 0, O_METHOD},      {"select", required_argument, 0, O_SELECT},
		{"selection", required_argument, 0, O_SELECT},   /* the old spelling of the daemon's verb */
		{"codebook", required_argument, 0, O_CODEBOOK},  {"angle-threshold", required_argument, 0, O_ANGLE},
		{"seed", required_argument, 0, O_SEED},          {"exhaustive-fraction", required_argument, 0, O_EXH},
		{"no-gate", no_argument, 0, O_NOGATE},           {"no-refine", no_argument, 0, O_NOREFINE},
		{"no-robust", no_argument, 0, O_NOROBUST},       {"length-scale", required_argument, 0, O_LSCALE},
		{"truth", required_argument, 0, O_TRUTH},        {"json", no_argument, 0, O_JSON},
		{"viking", required_argument, 0, O_VIKING},      {"frames", required_argument, 0, O_FRAMES},
		{"hand", required_argument, 0, O_HAND},          {"eye", required_argument, 0, O_EYE},
		{"format", required_argument, 0, O_FORMAT},      {"eye-inverse", no_argument, 0, O_EYEINV},
		{"offset-ms", required_argument, 0, O_OFFSET},   {"estimate-offset", no_argument, 0, O_ESTIMATE},
		{"max-gap-ms", required_argument, 0, O_MAXGAP},
		{"accept-rot", required_argument, 0, O_ACC_ROT}, {"accept-trans", required_argument, 0, O_ACC_TRANS},
		{"accept-g-spread", required_argument, 0, O_ACC_G}, {"vq-sample", required_argument, 0, O_VQSAMPLE},
		{"lcm-log", required_argument, 0, O_LCMLOG},     {"channel", required_argument, 0, O_CHANNEL},
		{"help", no_argument, 0, 'h'},                   {0, 0, 0, 0},
	};
	struct calib_options o;
	calib_options_default(&o);
	struct accept_limits lim;
	accept_limits_default(&lim);
	const char *truth = NULL, *viking = NULL, *lcmlog = NULL, *channel = NULL;
	int json = 0, have_offset = 0, stream_opt = 0;
	double v, frames = 0;
	struct streams_opts so = {NULL, NULL, SESSION_STREAM_ENDOCAL, 0, 0, 0, STREAMS_DEFAULT_MAX_GAP_MS};
	optind = 1;
	for (int c; (c = getopt_long(argc, argv, "h", longopts, NULL)) != -1;) {
		switch (c) {
		case O_METHOD:
			if (calib_method_parse(optarg, &o.method)) {
				fprintf(stderr, "endocal calibrate: --method: unknown method '%s'\n", optarg);
				return 2;
			}
			break;
		case O_SELECT:
			if (calib_select_parse(optarg, &o.select)) {
				fprintf(stderr, "endocal calibrate: --select: unknown selection '%s'\n", optarg);
				return 2;
			}
			break;
		case O_CODEBOOK:
			if (parse_double("--codebook", optarg, 1, VQ_MAX_CODEBOOK, &v) || v != floor(v))
				return 2;
			o.vq.codebook_size = (uint32_t)v;
			break;
		case O_ANGLE:
			if (parse_double("--angle-threshold", optarg, 0, 89.999, &v))
				return 2;
			o.theta_t_rad = v / DEG;
			break;
		case O_SEED:
			if (parse_double("--seed", optarg, 0, 9007199254740992.0, &v) || v != floor(v))
				return 2;
			o.vq.seed = (uint64_t)v;
			break;
		case O_VQSAMPLE:
			if (parse_double("--vq-sample", optarg, 1, CALIB_MAX_VQ_SAMPLE, &v) || v != floor(v))
				return 2;
			o.vq_sample = (uint32_t)v;
			break;
		case O_EXH:
			if (parse_double("--exhaustive-fraction", optarg, 1e-9, 1, &o.exhaustive_fraction))
				return 2;
			break;
		case O_NOGATE: o.gate = 0; break;
		case O_NOREFINE: o.he.refine = 0; break;
		case O_NOROBUST: o.he.robust = 0; break;
		case O_LSCALE:
			if (parse_double("--length-scale", optarg, 1e-9, 1e9, &o.he.length_scale))
				return 2;
			break;
		case O_TRUTH: truth = optarg; break;
		case O_JSON: json = 1; break;
		case O_VIKING: viking = optarg; break;
		case O_LCMLOG: lcmlog = optarg; break;
		case O_CHANNEL: channel = optarg; break;
		case O_FRAMES:
			if (parse_double("--frames", optarg, 1, EC_MAX_FRAMES, &frames) || frames != floor(frames))
				return 2;
			break;
		case O_HAND: so.hand = optarg; break;
		case O_EYE: so.eye = optarg; break;
		case O_FORMAT:
			if (!strcmp(optarg, "endocal"))
				so.fmt = SESSION_STREAM_ENDOCAL;
			else if (!strcmp(optarg, "ethz"))
				so.fmt = SESSION_STREAM_ETHZ;
			else
				return cli_bad_value("calibrate", "--format", optarg, "not endocal or ethz");
			stream_opt = 1;
			break;
		case O_EYEINV: so.eye_inverse = 1, stream_opt = 1; break;
		case O_OFFSET:
			if (parse_double("--offset-ms", optarg, -10000, 10000, &so.offset_ms))
				return 2;
			have_offset = 1, stream_opt = 1;
			break;
		case O_ESTIMATE: so.estimate = 1, stream_opt = 1; break;
		case O_MAXGAP:
			if (parse_double("--max-gap-ms", optarg, 0.001, 10000, &so.max_gap_ms))
				return 2;
			stream_opt = 1;
			break;
		case O_ACC_ROT:
			if (parse_double("--accept-rot", optarg, 1e-9, 180, &lim.rot_deg))
				return 2;
			break;
		case O_ACC_TRANS:
			if (parse_double("--accept-trans", optarg, 1e-9, 1e6, &lim.trans_mm))
				return 2;
			break;
		case O_ACC_G:
			if (parse_double("--accept-g-spread", optarg, 1e-9, 1e6, &lim.g_spread_mm))
				return 2;
			break;
		case 'h': usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
	}
	const char *src = optind < argc ? argv[optind] : NULL;
	if (so.hand || so.eye || stream_opt) {
		if (!so.hand || !so.eye || src || viking || lcmlog) {
			fprintf(stderr, "endocal calibrate: --hand and --eye go together, without a session file, --viking "
					"or --lcm-log\n");
			return 2;
		}
		if (have_offset && so.estimate) {
			fprintf(stderr, "endocal calibrate: --offset-ms and --estimate-offset exclude each other\n");
			return 2;
		}
	} else if ((src != NULL) + (viking != NULL) + (lcmlog != NULL) != 1 || optind + (src != NULL) != argc ||
		   (viking && frames == 0) || (channel && !lcmlog)) {
		usage(stderr);
		return 2;
	}
	struct session_error serr;
	char msg[640];
	if (so.hand) {
		if (truth) {
			if (session_truth_read(truth, &o.X_truth, &serr) != EC_OK) {
				fprintf(stderr, "endocal calibrate: %s\n", session_error_format(&serr, msg, sizeof msg));
				return 1;
			}
			o.have_truth = 1;
		}
		struct calib_report r;
		if (streams_calibrate(&so, &o, &r, &streams))
			return 1;
		have_streams = 1;
		char both[1100];
		snprintf(both, sizeof both, "%s + %s", so.hand, so.eye);
		return report(&r, &o, both, NULL, &lim, json);   /* the paired session stays inside */
	}
	int rc = viking ? session_viking_load(viking, (uint32_t)frames, &session, &serr)
		 : lcmlog ? session_lcmlog_read(lcmlog, channel, &session, NULL, &serr)
			  : session_csv_read(src, &session, &serr);
	if (lcmlog)
		src = lcmlog;
	if (rc != EC_OK) {
		fprintf(stderr, "endocal calibrate: %s\n", session_error_format(&serr, msg, sizeof msg));
		return 1;
	}
	if (truth) {
		if (session_truth_read(truth, &o.X_truth, &serr) != EC_OK) {
			fprintf(stderr, "endocal calibrate: %s\n", session_error_format(&serr, msg, sizeof msg));
			return 1;
		}
		o.have_truth = 1;
	}
	int bad = ec_session_first_invalid(&session);
	if (bad >= 0) {
		if (lcmlog)
			fprintf(stderr, "endocal calibrate: %s: pair %d of the collection has an invalid pose\n", src, bad);
		else
			fprintf(stderr, "endocal calibrate: %s: sample %d (data line %d) has an invalid pose\n",
				viking ? viking : src, bad, bad + 2);
		return 1;
	}
	struct calib_report r;
	rc = calib_run(&session, &o, &work, &r);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal calibrate: %s: calibration failed: %s (%s)%s\n", viking ? viking : src,
			ec_strerror(rc), ec_name(rc),
			rc == EC_ENUMERIC ? ": the motions are degenerate (too few, parallel rotation axes, "
					    "or no consistent solution); record more varied motions" : "");
		return 1;
	}
	return report(&r, &o, viking ? viking : src, &session, &lim, json);
}
ENDOCAL_COMMAND(calibrate, cmd_calibrate, "offline hand-eye calibration of a recorded session (CSV, LCM log)");
