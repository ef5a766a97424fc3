/*
 * endocal report — the calibration report page (report.h) made offline:
 *
 *   endocal report SESSION.csv --out F.svg     calibrates the session (defaults of
 *                                               endocal calibrate, or --method/--select)
 *   endocal report DIR/handeye.json --out F.svg
 *       the saved result: its time, software version and method; the pairs it was made
 *       from are DIR/session.csv (the daemon writes both), calibrated again with that
 *       method to draw the motions and residuals; the page says whether the X so found
 *       is the saved one (to 1e-9) and shows the saved X either way.
 * Exit 0 when the page was written (atomically), 1 on a failure (reason on stderr),
 * 2 on a usage error.
 */
#include <getopt.h>
#include <libgen.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cli.h"
#include "endocal/accept.h"
#include "endocal/calstore.h"
#include "endocal/calworker.h"
#include "endocal/ec.h"
#include "endocal/report.h"
#include "endocal/session_io.h"
#include "endocal/version.h"

static struct ec_session session;
static struct calib_work work;
static char page[REPORT_MAX_BYTES];

static void usage(FILE *f)
{
	fprintf(f, "usage: endocal report SESSION.csv|handeye.json --out F.svg [--method M] [--select S]\n"
		   "  the report page of a calibration: motion axes, per-frame residuals, G spread, X with\n"
		   "  its predicted error, version, time, method, verdict (SESSION.csv: calibrated now)\n");
}

static int ends_with(const char *s, const char *tail)
{
	size_t a = strlen(s), b = strlen(tail);
	return a >= b && !strcmp(s + a - b, tail);
}

/* the saved record of a handeye.json file (any name) */
static int read_record(const char *path, struct calstore_record *rec)
{
	static char text[CALSTORE_MAX_BYTES + 1];
	FILE *f = fopen(path, "rb");
	if (!f) {
		perror(path);
		return 1;
	}
	size_t n = fread(text, 1, sizeof text, f);
	fclose(f);
	struct calstore_error err;
	if (n > CALSTORE_MAX_BYTES || calstore_parse(text, n, path, rec, &err) != EC_OK) {
		fprintf(stderr, "endocal report: %s\n", n > CALSTORE_MAX_BYTES ? "file larger than a result" : err.msg);
		return 1;
	}
	return 0;
}

static int cmd_report(int argc, char **argv)
{
	enum { O_OUT = 256, O_METHOD, O_SELECT };
	static const struct option longopts[] = {
		{"out", required_argument, 0, O_OUT},       {"method", required_argument, 0, O_METHOD},
		{"select", required_argument, 0, O_SELECT}, {"selection", required_argument, 0, O_SELECT},
		{"help", no_argument, 0, 'h'},              {0, 0, 0, 0},
	};
	const char *out = NULL;
	struct calib_options o;
	calib_options_default(&o);
	optind = 1;
	for (int c; (c = getopt_long(argc, argv, "h", longopts, NULL)) != -1;) {
		switch (c) {
		case O_OUT: out = optarg; break;
		case O_METHOD:
			if (calib_method_parse(optarg, &o.method))
				return cli_bad_value("report", "--method", optarg, "unknown method");
			break;
		case O_SELECT:
			if (calib_select_parse(optarg, &o.select))
				return cli_bad_value("report", "--select", optarg, "unknown selection");
			break;
		case 'h': usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
	}
	if (!out || optind + 1 != argc) {
		usage(stderr);
		return 2;
	}
	const char *in = argv[optind];
	char dirbuf[4096], when[32], src[4400], software[96];
	struct calstore_record rec;
	int saved = ends_with(in, ".json");
	const char *csv = in;
	char csvbuf[4200];
	snprintf(software, sizeof software, "endocal %s", ENDOCAL_VERSION);
	report_time_utc((int64_t)time(NULL) * 1000000, when, sizeof when);
	if (saved) {
		if (read_record(in, &rec))
			return 1;
		snprintf(dirbuf, sizeof dirbuf, "%s", in);
		snprintf(csvbuf, sizeof csvbuf, "%s/%s", dirname(dirbuf), CALWORKER_SESSION_FILE);
		csv = csvbuf;
		/* "cga+vq": the method and the selection the result was made with */
		char m[CALSTORE_ID_LEN];
		snprintf(m, sizeof m, "%s", rec.method);
		char *plus = strchr(m, '+');
		if (plus)
			*plus = 0;
		if (calib_method_parse(m, &o.method) || (plus && calib_select_parse(plus + 1, &o.select))) {
			fprintf(stderr, "endocal report: %s: method '%s' is not one this version knows\n", in, rec.method);
			return 1;
		}
		snprintf(software, sizeof software, "endocal %s (saved)", rec.software_version);
		report_time_utc(rec.utime, when, sizeof when);
	}
	struct session_error serr;
	char msg[640];
	if (session_csv_read(csv, &session, &serr) != EC_OK) {
		fprintf(stderr, "endocal report: %s%s\n", session_error_format(&serr, msg, sizeof msg),
			saved ? " (the pairs of the saved result: the daemon writes them beside handeye.json)" : "");
		return 1;
	}
	struct calib_report r;
	int rc = calib_run(&session, &o, &work, &r);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal report: %s: calibration failed: %s\n", csv, ec_strerror(rc));
		return 1;
	}
	/* the acceptance gate's verdict with its default limits (the daemon's may differ:
	 * calib.accept_* in its configuration) */
	struct accept_limits lim;
	accept_limits_default(&lim);
	static struct accept_verdict av;
	static char verdict[sizeof av.message + 32];
	const char *verdict_txt = NULL;
	if (accept_judge_session(&session, o.theta_t_rad, &r, &lim, &av) == EC_OK && av.kind != ACCEPT_UNJUDGED &&
	    av.message[0]) {
		snprintf(verdict, sizeof verdict, "%s (default limits)", av.message);
		verdict_txt = verdict;
	}
	if (saved) {
		double d = fmax(ec_pose_rot_diff_deg(r.X, rec.X), ec_pose_trans_diff_mm(r.X, rec.X));
		snprintf(src, sizeof src, "%s with %s (%s the saved X%s)", in, csv,
			 d <= 1e-9 ? "recomputed: equal to" : "recomputed: DIFFERS from", d <= 1e-9 ? "" : ", which is shown");
		r.X = rec.X;
	} else {
		snprintf(src, sizeof src, "%s", in);
	}
	struct report_info info = {software, when, src, verdict_txt};
	char outdir[4096], outname[4096];
	snprintf(outdir, sizeof outdir, "%s", out);
	snprintf(outname, sizeof outname, "%s", out);
	size_t len = 0;
	rc = report_svg_format(&session, &r, &work, &info, page, sizeof page, &len);
	struct calstore_error err = {""};
	if (rc == EC_OK)
		rc = calstore_write_atomic(dirname(outdir), basename(outname), page, len, &err);
	if (rc != EC_OK) {
		fprintf(stderr, "endocal report: %s: %s\n", out, err.msg[0] ? err.msg : ec_strerror(rc));
		return 1;
	}
	printf("endocal report: %s written (%zu bytes): %u frames, %u motions\n", out, len, r.frames, r.motions_used);
	return 0;
}
ENDOCAL_COMMAND(report, cmd_report, "the calibration report page (SVG) of a session or a saved handeye.json");
