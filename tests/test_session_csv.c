/* test_session_csv.c — the session CSV reader and writer (every error with its line and
 * field, round trip bit for bit) and the viking recording loader on tests/data. */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/rigid.h"
#include "endocal/session_io.h"
#include "endocal/synth.h"

#define VIKING_G_TOL_MM 2.0    /* data/README.md: the chain closes within 1.6 mm ... */
#define VIKING_G_TOL_DEG 1.0   /* ... and 1 degree on every frame */
#define HDR SESSION_CSV_HEADER "\n"
#define ROW1 "0.0,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n"
#define ROW2 "0.5,1,2,3,0,1,0,0,4,5,6,0,0,1,0\n"

static struct ec_session sess, sess2, guard;
static char tmpdir[64];

static const char *top(void)
{
	const char *t = getenv("ENDOCAL_TOP");
	return t ? t : ".";
}

static int setup(void **state)
{
	(void)state;
	strcpy(tmpdir, "/tmp/test_session_csv.XXXXXX");
	return mkdtemp(tmpdir) ? 0 : -1;
}

static int teardown(void **state)
{
	(void)state;
	char cmd[128];
	snprintf(cmd, sizeof cmd, "rm -rf '%s'", tmpdir);
	return system(cmd) == 0 ? 0 : -1;
}

static void fill_guard(struct ec_session *s)
{
	memset(s, 0x5a, sizeof *s);
}

static void test_good_variants(void **state)
{
	(void)state;
	struct session_error err;
	static const char *const ok[] = {
		HDR ROW1 ROW2,
		SESSION_CSV_HEADER "\r\n0.0,1,2,3,1,0,0,0,4,5,6,1,0,0,0\r\n0.5,1,2,3,0,1,0,0,4,5,6,0,0,1,0\r\n",
		HDR ROW1 "0.5,1,2,3,0,1,0,0,4,5,6,0,0,1,0",   /* no final newline */
		HDR ROW1 ROW2 "\n\n  \r\n",                  /* trailing blank lines */
		"\xef\xbb\xbf" HDR ROW1 ROW2,                /* byte order mark */
		" t , hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz \n 0.0 , 1,2,3,1,0,0,0,4,5,6,1,0,0,0\t\n" ROW2,
		HDR "0,1,2,3,1.0004,0,0,0,4,5,6,1,0,0,0\n" ROW2,   /* slightly non-unit: normalized */
		HDR "0,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n0,1,2,3,0,1,0,0,4,5,6,0,0,1,0\n",   /* equal times */
	};
	for (unsigned k = 0; k < sizeof ok / sizeof ok[0]; k++) {
		fill_guard(&sess);
		int rc = session_csv_parse(ok[k], strlen(ok[k]), "mem", &sess, &err);
		if (rc != EC_OK) {
			char b[512];
			print_error("case %u: %s\n", k, session_error_format(&err, b, sizeof b));
		}
		assert_int_equal(rc, EC_OK);
		assert_int_equal(sess.n, 2);
		assert_int_equal(err.line, 0);
		assert_double_equal(sess.pair[0].H.t.y, 2, 0);
		assert_double_equal(sess.pair[0].E.t.z, 6, 0);
		assert_double_equal(sess.pair[0].H.q.w, 1, 1e-15);   /* normalized in case 6 */
		assert_double_equal(sess.pair[1].E.q.y, 1, 0);
	}
	assert_int_equal(sess.pair[1].t_ns, 0);
	fill_guard(&sess);
	assert_int_equal(session_csv_parse(ok[0], strlen(ok[0]), "mem", &sess, &err), EC_OK);
	assert_int_equal(sess.pair[1].t_ns, 500000000);
}

struct bad_case {
	const char *text;
	int rc;
	uint32_t line;
	const char *field;
	const char *msg_part;
};

static void test_every_error(void **state)
{
	(void)state;
	static const struct bad_case bad[] = {
		{"t,hx,hy,hz,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy\n" ROW1, EC_EPARSE, 1, "eqz", "missing"},
		{"t,hx,hy,HZ,hqw,hqx,hqy,hqz,ex,ey,ez,eqw,eqx,eqy,eqz\n" ROW1, EC_EPARSE, 1, "hz", "wrong header"},
		{SESSION_CSV_HEADER ",extra\n" ROW1, EC_EPARSE, 1, "", "extra text"},
		{"0,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 1, "t", "wrong header"},
		{HDR ROW1 "1,1,abc,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 3, "hy", "not a number"},
		{HDR ROW1 "1,1,2,3,1,0,0,0,4,5,6,1,0,0\n", EC_EPARSE, 3, "eqz", "missing field"},
		{HDR "1,1,2,3,1,0,0,0,4,5\n", EC_EPARSE, 2, "ez", "missing field"},
		{HDR ROW1 "1,1,2,3,1,0,0,0,4,5,6,1,0,0,0,7\n", EC_EPARSE, 3, "", "extra field"},
		{HDR "0,1,2,3,0.9,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hqw", "norm"},
		{HDR "0,1,2,3,1,0,0,0,4,5,6,1,0.1,0,0\n", EC_EPARSE, 2, "eqw", "norm"},
		{HDR "0,1,2,3,1,0,0,0,4,5,nan,1,0,0,0\n", EC_EPARSE, 2, "ez", "NaN"},
		{HDR "inf,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "t", "infinity"},
		{HDR "0,1,2,3,1,0,0,0,4,5,6,1,0,-Infinity,0\n", EC_EPARSE, 2, "eqy", "infinity"},
		{HDR "0,1,,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hy", "empty"},
		{HDR "0,1e999,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hx", "out of range"},
		{HDR "0,0x10,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hx", "not a number"},
		{HDR "0,1.,2,3e,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hz", "not a number"},
		{HDR "0,1 2,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "hx", "not a number"},
		{HDR "2e9,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n", EC_EPARSE, 2, "t", "out of range"},
		{HDR "1.0,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n" ROW2, EC_EPARSE, 3, "t", "backwards"},
		{HDR ROW1 "\n" ROW2, EC_EPARSE, 3, "", "blank line inside"},
		{"\n" HDR ROW1, EC_EPARSE, 1, "", "blank first line"},
		{"", EC_EPARSE, 0, "", "empty file"},
		{"\n\n", EC_EPARSE, 1, "", "empty file"},
		{HDR, EC_EPARSE, 0, "", "no data rows"},
		{HDR "\r\n", EC_EPARSE, 0, "", "no data rows"},
	};
	struct session_error err;
	char b[512];
	fill_guard(&guard);
	for (unsigned k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		fill_guard(&sess);
		int rc = session_csv_parse(bad[k].text, strlen(bad[k].text), "bad.csv", &sess, &err);
		session_error_format(&err, b, sizeof b);
		print_message("case %2u: %s\n", k, b);
		assert_int_equal(rc, bad[k].rc);
		assert_int_equal(err.line, bad[k].line);
		assert_string_equal(err.field, bad[k].field);
		assert_string_equal(err.file, "bad.csv");
		assert_non_null(strstr(err.msg, bad[k].msg_part));
		assert_memory_equal(&sess, &guard, sizeof sess);   /* untouched */
	}
}

static void test_capacity_and_long_line(void **state)
{
	(void)state;
	static char text[(EC_MAX_FRAMES + 2) * 48 + SESSION_MAX_LINE * 2];
	size_t n = (size_t)sprintf(text, HDR);
	for (int i = 0; i <= EC_MAX_FRAMES; i++)
		n += (size_t)sprintf(text + n, "%d,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n", i);
	struct session_error err;
	fill_guard(&sess);
	fill_guard(&guard);
	assert_int_equal(session_csv_parse(text, n, "big.csv", &sess, &err), EC_ECAPACITY);
	assert_int_equal(err.line, EC_MAX_FRAMES + 2);   /* header + 1024 rows fit */
	assert_memory_equal(&sess, &guard, sizeof sess);
	/* exactly the capacity is fine */
	size_t cut = n - strlen("1024,1,2,3,1,0,0,0,4,5,6,1,0,0,0\n");
	assert_int_equal(session_csv_parse(text, cut, "full.csv", &sess, &err), EC_OK);
	assert_int_equal(sess.n, EC_MAX_FRAMES);
	/* a line longer than SESSION_MAX_LINE */
	n = (size_t)sprintf(text, HDR "0,1,2,3,1,0,0,0,4,5,6,1,0,0,0");
	memset(text + n, ' ', SESSION_MAX_LINE);
	n += SESSION_MAX_LINE;
	text[n++] = '\n';
	fill_guard(&sess);
	assert_int_equal(session_csv_parse(text, n, "long.csv", &sess, &err), EC_EPARSE);
	assert_int_equal(err.line, 2);
	assert_non_null(strstr(err.msg, "longer"));
	assert_memory_equal(&sess, &guard, sizeof sess);
}

static void test_round_trip(void **state)
{
	(void)state;
	struct synth_params p;
	struct synth_truth truth;
	synth_params_default(&p);
	p.n_frames = 500;
	p.seed = 77;
	assert_int_equal(synth_generate(&p, &sess, &truth, NULL), EC_OK);
	sess.pair[3].t_ns = 123456789012345;   /* a large time stamp (34 h) survives too */
	for (uint32_t i = 4; i < sess.n; i++)
		sess.pair[i].t_ns += sess.pair[3].t_ns;
	char path[128];
	snprintf(path, sizeof path, "%s/s.csv", tmpdir);
	struct session_error err;
	assert_int_equal(session_csv_write(path, &sess, &err), EC_OK);
	fill_guard(&sess2);
	assert_int_equal(session_csv_read(path, &sess2, &err), EC_OK);
	assert_int_equal(sess2.n, sess.n);
	assert_memory_equal(sess2.pair, sess.pair, sess.n * sizeof sess.pair[0]);   /* bit for bit */
	char tmp[160];
	snprintf(tmp, sizeof tmp, "%s.tmp", path);
	assert_int_equal(access(tmp, F_OK), -1);   /* the temporary file is gone */
	/* write errors */
	assert_int_equal(session_csv_fwrite(NULL, &sess), EC_EARG);
	sess2.pair[7].E.t.y = NAN;
	assert_int_equal(session_csv_write(path, &sess2, &err), EC_EARG);
	snprintf(path, sizeof path, "%s/no/such/dir.csv", tmpdir);
	assert_int_equal(session_csv_write(path, &sess, &err), EC_ENOTFOUND);
	assert_int_equal(session_csv_write(NULL, &sess, &err), EC_EARG);
	FILE *full = fopen("/dev/full", "w");
	if (full) {
		setvbuf(full, NULL, _IONBF, 0);
		assert_int_equal(session_csv_fwrite(full, &sess), EC_ESYS);
		fclose(full);
	}
	/* read errors */
	snprintf(path, sizeof path, "%s/missing.csv", tmpdir);
	fill_guard(&sess2);
	fill_guard(&guard);
	assert_int_equal(session_csv_read(path, &sess2, &err), EC_ENOTFOUND);
	assert_string_equal(err.file, path);
	assert_int_equal(session_csv_read(tmpdir, &sess2, &err), EC_ESYS);   /* a directory */
	assert_memory_equal(&sess2, &guard, sizeof sess2);
	assert_int_equal(session_csv_read(NULL, &sess2, &err), EC_EARG);
	assert_int_equal(session_csv_parse(NULL, 0, "x", &sess2, &err), EC_EARG);
	assert_int_equal(session_csv_parse("", 0, "x", &sess2, NULL), EC_EARG);
	/* an error read from a file names the file and line */
	snprintf(path, sizeof path, "%s/bad.csv", tmpdir);
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(HDR ROW1 ROW1 "1,1,2,3,1,0,0,0,4,5,6,1,0,0,zz\n", f);
	fclose(f);
	assert_int_equal(session_csv_read(path, &sess2, &err), EC_EPARSE);
	char b[512];
	session_error_format(&err, b, sizeof b);
	char want[256];
	snprintf(want, sizeof want, "%s:4: field 'eqz': not a number: 'zz'", path);
	assert_string_equal(b, want);
	/* truncation of the formatted message */
	session_error_format(&err, b, 8);
	assert_int_equal(strlen(b), 7);
}

static void test_viking_loader(void **state)
{
	(void)state;
	char dir[512], path[600];
	snprintf(dir, sizeof dir, "%s/tests/data/sksurgery-viking-18_36_09", top());
	struct session_error err;
	fill_guard(&sess);
	assert_int_equal(session_viking_load(dir, 10, &sess, &err), EC_OK);
	assert_int_equal(sess.n, 10);
	struct ec_pose handeye, G;
	snprintf(path, sizeof path, "%s/calib.left.handeye.txt", dir);
	assert_int_equal(session_read_mat4_txt(path, &handeye, &err), EC_OK);
	snprintf(path, sizeof path, "%s/calib.left.pattern2marker.txt", dir);
	assert_int_equal(session_read_mat4_txt(path, &G, &err), EC_OK);
	struct ec_pose X = ec_pose_inverse(handeye);   /* T_marker_from_camera */
	for (uint32_t i = 0; i < sess.n; i++) {
		struct ec_pose Gi = ec_pose_compose(ec_pose_compose(sess.pair[i].H, X), sess.pair[i].E);
		assert_true(ec_pose_trans_diff_mm(Gi, G) < VIKING_G_TOL_MM);
		assert_true(ec_pose_rot_diff_deg(Gi, G) < VIKING_G_TOL_DEG);
		assert_int_equal(sess.pair[i].t_ns, (int64_t)i * 1000000000);
	}
	/* entries checked against the text of calib.left.extrinsics.0.txt */
	assert_double_equal(sess.pair[0].E.t.x, -63.98570676, 0);
	assert_double_equal(sess.pair[0].E.t.z, 169.50214123, 0);
	double R[9];
	ec_quat_to_mat3(sess.pair[0].E.q, R);
	assert_double_equal(R[1], -0.01394933, 1e-7);
	assert_double_equal(R[6], -0.08275076, 1e-7);
	/* an 11th frame does not exist: the missing file is named, session untouched */
	memcpy(&guard, &sess, sizeof guard);
	assert_int_equal(session_viking_load(dir, 11, &sess, &err), EC_ENOTFOUND);
	assert_non_null(strstr(err.file, "calib.device_tracking.10.txt"));
	assert_memory_equal(&sess, &guard, sizeof sess);
	assert_int_equal(session_viking_load(dir, 0, &sess, &err), EC_EARG);
	assert_int_equal(session_viking_load(NULL, 3, &sess, &err), EC_EARG);
}

static void write_file(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
}

static void test_mat4_errors(void **state)
{
	(void)state;
	static const struct bad_case bad[] = {
		{"1 0 0 0\r\n0 1 0 0\r\n0 0 1 0\r\n", EC_EPARSE, 3, "", "only 3 rows"},
		{"1 0 0 0\r\n0 1 x 0\r\n0 0 1 0\r\n0 0 0 1\r\n", EC_EPARSE, 2, "m12", "not a number"},
		{"1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", EC_EPARSE, 2, "m13", "3 numbers"},
		{"1 0 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", EC_EPARSE, 1, "m03", "more than 4"},
		{"1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n5\n", EC_EPARSE, 5, "", "after the 4 rows"},
		{"1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n", EC_EPARSE, 0, "", "not a rigid"},
		{"2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", EC_EPARSE, 0, "", "not a rigid"},
		{"1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", EC_EPARSE, 3, "m23", "NaN"},
	};
	char path[128];
	snprintf(path, sizeof path, "%s/m.txt", tmpdir);
	struct session_error err;
	for (unsigned k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		write_file(path, bad[k].text);
		struct ec_pose out = {{7, 7, 7, 7}, {7, 7, 7}};
		int rc = session_read_mat4_txt(path, &out, &err);
		char b[512];
		print_message("mat4 case %u: %s\n", k, session_error_format(&err, b, sizeof b));
		assert_int_equal(rc, bad[k].rc);
		assert_int_equal(err.line, bad[k].line);
		assert_string_equal(err.field, bad[k].field);
		assert_non_null(strstr(err.msg, bad[k].msg_part));
		assert_double_equal(out.q.w, 7, 0);   /* untouched */
	}
	write_file(path, "0 -1 0 10\n1 0 0 20\n0 0 1 30\n0 0 0 1\n\n");
	struct ec_pose out;
	assert_int_equal(session_read_mat4_txt(path, &out, &err), EC_OK);
	assert_double_equal(out.t.y, 20, 0);
	assert_double_equal(ec_quat_to_rotvec(out.q).z, M_PI / 2, 1e-12);
	/* a corrupt frame inside a viking directory: the loader names file and line */
	char name[160];
	const char *ident = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
	for (int i = 0; i < 2; i++) {
		snprintf(name, sizeof name, "%s/calib.device_tracking.%d.txt", tmpdir, i);
		write_file(name, ident);
		snprintf(name, sizeof name, "%s/calib.calib_obj_tracking.%d.txt", tmpdir, i);
		write_file(name, ident);
		snprintf(name, sizeof name, "%s/calib.left.extrinsics.%d.txt", tmpdir, i);
		write_file(name, i ? "1 0 0 0\n0 1 0 0\n0 0 1 oops\n0 0 0 1\n" : ident);
	}
	fill_guard(&sess);
	fill_guard(&guard);
	assert_int_equal(session_viking_load(tmpdir, 2, &sess, &err), EC_EPARSE);
	assert_non_null(strstr(err.file, "calib.left.extrinsics.1.txt"));
	assert_int_equal(err.line, 3);
	assert_string_equal(err.field, "m23");
	assert_memory_equal(&sess, &guard, sizeof sess);
	assert_int_equal(session_viking_load(tmpdir, 1, &sess, &err), EC_OK);
	assert_int_equal(sess.n, 1);
}

static void test_truth_read(void **state)
{
	(void)state;
	char path[128];
	snprintf(path, sizeof path, "%s/truth.json", tmpdir);
	struct session_error err;
	struct ec_pose X, keep = {{7, 7, 7, 7}, {7, 7, 7}};
	write_file(path, "{\"X_marker_from_camera\": [[0,-1,0,10],[1,0,0,20],[0,0,1,30],[0,0,0,1]], \"x\": 1}");
	assert_int_equal(session_truth_read(path, &X, &err), EC_OK);
	assert_double_equal(X.t.z, 30, 0);
	assert_double_equal(ec_quat_to_rotvec(X.q).z, M_PI / 2, 1e-12);
	write_file(path, "{\"X_marker_from_camera\": [0,-1,0,10, 1,0,0,20, 0,0,1,30, 0,0,0,1]}");
	assert_int_equal(session_truth_read(path, &X, &err), EC_OK);
	static const struct bad_case bad[] = {
		{"{\"X\": 1}", EC_ENOTFOUND, 0, "X_marker_from_camera", "no such key"},
		/* a value of the wrong shape: the key names it (the parsed tree keeps no lines) */
		{"{\n\"X_marker_from_camera\": [[1,0,0,0],[0,1,0,0],[0,0,1,0]]}", EC_EPARSE, 0, "X_marker_from_camera", "3 rows"},
		{"{\"X_marker_from_camera\": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}", EC_EPARSE, 0, "X_marker_from_camera", "not a rigid"},
		{"{\"X_marker_from_camera\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],\n}", EC_EPARSE, 2, "X_marker_from_camera",
		 "string or '}' expected near '}' (column 1)"},
	};
	for (unsigned k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		write_file(path, bad[k].text);
		X = keep;
		int rc = session_truth_read(path, &X, &err);
		char b[512];
		print_message("truth case %u: %s\n", k, session_error_format(&err, b, sizeof b));
		assert_int_equal(rc, bad[k].rc);
		assert_int_equal(err.line, bad[k].line);
		assert_string_equal(err.field, bad[k].field);
		assert_string_equal(err.file, path);
		assert_non_null(strstr(err.msg, bad[k].msg_part));
		assert_memory_equal(&X, &keep, sizeof X);
	}
	snprintf(path, sizeof path, "%s/none.json", tmpdir);
	assert_int_equal(session_truth_read(path, &X, &err), EC_ENOTFOUND);
	assert_int_equal(session_truth_read(NULL, &X, &err), EC_EARG);
}

static struct session_stamped_pose stamped[8000], stamped_keep[8000];

static void test_eth_reader(void **state)
{
	(void)state;
	char path[600];
	size_t n = 0;
	struct session_error err;
	snprintf(path, sizeof path, "%s/tests/data/ethz-prime-sense-1/2017-04-09-18-13-10_vicon_prime_sense.csv", top());
	assert_int_equal(session_eth_read(path, stamped, 8000, &n, &err), EC_OK);
	assert_int_equal(n, 7093);   /* the whole recording */
	/* first line: 1491754390.48, 0.333082731203, -1.01325864959, 0.405382691011,
	 * 0.0768004291732, 0.091140838455, -0.694495213352, 0.709557214237 */
	assert_double_equal(stamped[0].t_s, 1491754390.48, 0);
	assert_double_equal(stamped[0].T.t.x, 333.082731203, 1e-9);
	assert_double_equal(stamped[0].T.t.y, -1013.25864959, 1e-9);
	assert_double_equal(stamped[0].T.q.w, 0.709557214237, 1e-6);   /* w last in the file */
	assert_double_equal(stamped[0].T.q.z, -0.694495213352, 1e-6);
	for (size_t k = 1; k < n; k++)
		assert_true(stamped[k].t_s >= stamped[k - 1].t_s);
	snprintf(path, sizeof path, "%s/tests/data/ethz-prime-sense-1/2017-04-09-18-13-10_W_camera_rgb_image_raw.csv",
		 top());
	assert_int_equal(session_eth_read(path, stamped, 8000, &n, &err), EC_OK);
	assert_int_equal(n, 1533);
	assert_double_equal(stamped[0].T.t.z, 873.78549712804932, 1e-9);
	/* the camera poses lie within the Vicon stream's time span */
	assert_true(stamped[0].t_s > 1491754390.48 && stamped[1532].t_s < 1491754461.41);
	/* errors: capacity, then text cases; out and n untouched */
	memcpy(stamped_keep, stamped, sizeof stamped);
	size_t n_keep = n;
	assert_int_equal(session_eth_read(path, stamped, 10, &n, &err), EC_ECAPACITY);
	assert_int_equal(err.line, 11);
	assert_int_equal(n, n_keep);
	static const struct bad_case bad[] = {
		{"1, 0, 0, 0, 0, 0, 0, 1\n0.5, 0, 0, 0, 0, 0, 0, 1\n", EC_EPARSE, 2, "t", "backwards"},
		{"1, 0, 0, 0, 0, 0, 0\n", EC_EPARSE, 1, "qw", "missing"},
		{"1, 0, 0, 0, 0, 0, 0, 1, 5\n", EC_EPARSE, 1, "", "extra field"},
		{"1, 0, 0, 0, 0, 0, 0, 0.5\n", EC_EPARSE, 1, "qx", "norm"},
		{"1, 0, abc, 0, 0, 0, 0, 1\n", EC_EPARSE, 1, "y", "not a number"},
		{"\n\n", EC_EPARSE, 0, "", "no poses"},
	};
	char tpath[128];
	snprintf(tpath, sizeof tpath, "%s/eth.csv", tmpdir);
	for (unsigned k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		write_file(tpath, bad[k].text);
		int rc = session_eth_read(tpath, stamped, 800, &n, &err);
		char b[512];
		print_message("eth case %u: %s\n", k, session_error_format(&err, b, sizeof b));
		assert_int_equal(rc, bad[k].rc);
		assert_int_equal(err.line, bad[k].line);
		assert_string_equal(err.field, bad[k].field);
		assert_non_null(strstr(err.msg, bad[k].msg_part));
		assert_int_equal(n, n_keep);
		assert_memory_equal(stamped, stamped_keep, sizeof stamped);
	}
	write_file(tpath, "2, 0.001, 0, 0, 0, 0, 0, 1\r\n\r\n");
	assert_int_equal(session_eth_read(tpath, stamped, 800, &n, &err), EC_OK);
	assert_int_equal(n, 1);
	assert_double_equal(stamped[0].T.t.x, 1.0, 1e-12);
	assert_int_equal(session_eth_read(tpath, stamped, 0, &n, &err), EC_EARG);
	snprintf(tpath, sizeof tpath, "%s/none.csv", tmpdir);
	assert_int_equal(session_eth_read(tpath, stamped, 800, &n, &err), EC_ENOTFOUND);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_good_variants),
		cmocka_unit_test(test_every_error),
		cmocka_unit_test(test_capacity_and_long_line),
		cmocka_unit_test(test_round_trip),
		cmocka_unit_test(test_viking_loader),
		cmocka_unit_test(test_mat4_errors),
		cmocka_unit_test(test_truth_read),
		cmocka_unit_test(test_eth_reader),
	};
	return cmocka_run_group_tests_name("session_csv", tests, setup, teardown);
}
