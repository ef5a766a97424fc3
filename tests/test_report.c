/* test_report.c — the calibration report page: a synthetic session with misdetected
 * boards (known frames) calibrated with calib_run, the page formatted; it holds every
 * part of report.h, marks the misdetected frames as trimmed, escapes text, says
 * "verdict: not evaluated" without a verdict, refuses a buffer too small, and is saved
 * atomically by report_svg_save (no temporary left, mode 0644). Rendering is checked by
 * it_integration.sh (rsvg-convert). */
#include "ec_test.h"

#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "endocal/calstore.h"
#include "endocal/report.h"
#include "endocal/synth.h"

#include "../src/io/report_svg.c"

static struct ec_session s;
static struct synth_truth truth;
static struct calib_work w;
static struct calib_report r;
static char page[REPORT_MAX_BYTES];

static int setup(void **state)
{
	(void)state;
	struct synth_params p;
	synth_params_default(&p);
	p.n_frames = 300;
	p.seed = 7;
	p.outlier_fraction = 0.03;
	if (synth_generate(&p, &s, &truth, NULL) != EC_OK)
		return -1;
	struct calib_options o;
	calib_options_default(&o);
	return calib_run(&s, &o, &w, &r) == EC_OK ? 0 : -1;
}

static size_t count(const char *hay, const char *needle)
{
	size_t n = 0;
	for (const char *p = hay; (p = strstr(p, needle)) != NULL; p++)
		n++;
	return n;
}

static void test_page_has_every_part(void **state)
{
	(void)state;
	struct report_info info = {"endocal 9.9", "2026-12-21T21:00:00Z", "a <test> & \"session\"", NULL};
	size_t len = 0;
	assert_int_equal(report_svg_format(&s, &r, &w, &info, page, sizeof page, &len), EC_OK);
	assert_int_equal(len, strlen(page));
	assert_non_null(strstr(page, "<svg xmlns=\"http://www.w3.org/2000/svg\""));
	assert_non_null(strstr(page, "</svg>\n"));
	const char *parts[] = {"endocal 9.9", "2026-12-21T21:00:00Z", "method cga, selection vq", "verdict: not evaluated",
			       "X = T_marker_from_camera", "predicted error of X: 0.", "G spread (G_i = H_i X E_i, 300 frames)",
			       "rotation axes of the motions", "per-frame residual: rotation", "per-frame residual: translation",
			       "a &lt;test&gt; &amp; &quot;session&quot;"};
	for (size_t k = 0; k < sizeof parts / sizeof parts[0]; k++)
		if (!strstr(page, parts[k]))
			fail_msg("page lacks '%s'", parts[k]);
	/* one mark per selected motion, one dot or cross per frame */
	assert_int_equal(count(page, "class=\"sel\"/>"), r.motions_used + 1);   /* + the legend */
	assert_int_equal(count(page, "class=\"res\"/>") + count(page, "class=\"trim\"/>"), 2 * s.n + 2);
	/* the misdetected boards are among the frames marked trimmed, in both strips */
	uint32_t hit = 0;
	double d_thr = trim_threshold(&s, &r);
	for (uint32_t k = 0; k < truth.n_outliers; k++) {
		struct frame_res fr;
		frame_residual(&s, &r, d_thr, truth.outlier[k], &fr);
		hit += (uint32_t)fr.trimmed;
	}
	/* as many marked as the solver left out, each drawn in both strips */
	assert_int_equal(count(page, "class=\"trim\"/>"), 2 * solver_trimmed(&r) + 1);
	print_message("%u of %u misdetected frames marked trimmed; solver inliers %u of %u\n", hit, truth.n_outliers,
		      r.he.inlier_frames, r.he.refine_nframes);
	assert_true(truth.n_outliers >= 5);
	assert_int_equal(hit, truth.n_outliers);
	/* a verdict given is shown instead */
	info.verdict = "ACCEPTED (rotation 0.04 deg <= 0.2)";
	assert_int_equal(report_svg_format(&s, &r, &w, &info, page, sizeof page, &len), EC_OK);
	assert_non_null(strstr(page, "verdict: ACCEPTED (rotation 0.04 deg &lt;= 0.2)"));
	assert_null(strstr(page, "not evaluated"));
}

static void test_small_buffer_and_args(void **state)
{
	(void)state;
	struct report_info info = {NULL, NULL, NULL, NULL};
	static char small[4096];
	size_t len = 77;
	assert_int_equal(report_svg_format(&s, &r, &w, &info, small, sizeof small, &len), EC_ECAPACITY);
	assert_int_equal(report_svg_format(NULL, &r, &w, &info, page, sizeof page, &len), EC_EARG);
	assert_int_equal(report_svg_format(&s, &r, &w, &info, page, 0, &len), EC_EARG);
	char b[32];
	assert_string_equal(report_time_utc(0, b, sizeof b), "1970-01-01T00:00:00Z");
	assert_string_equal(report_time_utc(1766350800000000, b, sizeof b), "2025-12-21T21:00:00Z");
}

static void test_save_atomic(void **state)
{
	(void)state;
	char dir[] = "/tmp/test_report.XXXXXX";
	assert_non_null(mkdtemp(dir));
	struct report_info info = {"endocal", "t", "src", NULL};
	struct calstore_error err;
	umask(077);
	assert_int_equal(report_svg_save(dir, &s, &r, &w, &info, page, &err), EC_OK);
	char path[128], tmp[128];
	snprintf(path, sizeof path, "%s/%s", dir, REPORT_FILE);
	snprintf(tmp, sizeof tmp, "%s/.%s.tmp", dir, REPORT_FILE);
	struct stat st;
	assert_int_equal(stat(path, &st), 0);
	assert_int_equal(st.st_mode & 0777, 0644);
	assert_true(st.st_size > 10000);
	assert_int_not_equal(stat(tmp, &st), 0);
	/* a directory that is not there: the reason, nothing written */
	assert_int_equal(report_svg_save("/nonexistent/dir", &s, &r, &w, &info, page, &err), EC_ESYS);
	assert_non_null(strstr(err.msg, "/nonexistent/dir: open directory"));
	assert_int_equal(calstore_write_atomic(dir, "a/b", "x", 1, &err), EC_EARG);
	unlink(path);
	assert_int_equal(rmdir(dir), 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_page_has_every_part),
		cmocka_unit_test(test_small_buffer_and_args),
		cmocka_unit_test(test_save_atomic),
	};
	return cmocka_run_group_tests(tests, setup, NULL);
}
