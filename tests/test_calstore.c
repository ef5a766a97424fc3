/*
 * test_calstore.c — the saved calibration: exact round trip, the backup of the
 * previous result, every validation error naming file and key, and atomicity: a
 * child saving in a loop is SIGKILLed at random instants and the file left behind is
 * always one complete record the child wrote (the old or the new one), never torn.
 */
#include "ec_test.h"

#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "endocal/calstore.h"
#include "endocal/ec.h"
#include "endocal/version.h"

#define N_KILLS 150          /* SIGKILLs at random instants */
#define KILL_MAX_DELAY_US 3000

static char dir[256];

static int setup(void **state)
{
	(void)state;
	snprintf(dir, sizeof dir, "/tmp/test_calstore.XXXXXX");
	assert_non_null(mkdtemp(dir));
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	const char *names[] = {CALSTORE_FILE, CALSTORE_BACKUP, ".handeye.json.tmp", ".handeye.json.bak.tmp", "big"};
	char p[512];
	for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
		snprintf(p, sizeof p, "%s/%s", dir, names[i]);
		unlink(p);
	}
	rmdir(dir);
	return 0;
}

static struct calstore_record record(int64_t k)
{
	struct calstore_record r;
	memset(&r, 0, sizeof r);
	r.X.q = ec_quat_normalize((struct ec_quat){0.9, 0.1 * (double)(k % 7), -0.2, 0.3});
	r.X.t = (struct ec_vec3){12.5 + (double)k, -3.25, 101.0 / 3.0};
	r.utime = 1765530000000000 + k;
	snprintf(r.method, sizeof r.method, "cga-vq \"%d\"", (int)(k % 100));
	snprintf(r.tool_id, sizeof r.tool_id, "scope-8700339");
	snprintf(r.camera_id, sizeof r.camera_id, "cam\\0");
	r.pairs_used = 300;
	r.motions_total = 44850;
	r.motions_used = (uint32_t)(500 + k);
	r.latency_ns = -12345678;
	r.quality = (struct calstore_quality){0.021, 0.12, 0.05, 0.4, 1.5, 0.0003, 12.25, 81.0};
	return r;
}

static void assert_record_equal(const struct calstore_record *a, const struct calstore_record *b)
{
	assert_memory_equal(&a->X, &b->X, sizeof a->X);   /* 17 digits: bit-exact */
	assert_int_equal(a->utime, b->utime);
	assert_string_equal(a->method, b->method);
	assert_string_equal(a->tool_id, b->tool_id);
	assert_string_equal(a->camera_id, b->camera_id);
	assert_int_equal(a->pairs_used, b->pairs_used);
	assert_int_equal(a->motions_total, b->motions_total);
	assert_int_equal(a->motions_used, b->motions_used);
	assert_int_equal(a->latency_ns, b->latency_ns);
	assert_memory_equal(&a->quality, &b->quality, sizeof a->quality);
}

static void test_roundtrip_and_backup(void **state)
{
	(void)state;
	struct calstore_error err;
	struct calstore_record a = record(1), b = record(2), c = record(3), got;
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_ENOTFOUND);
	assert_non_null(strstr(err.msg, CALSTORE_FILE));

	mode_t old = umask(077);
	assert_int_equal(calstore_save(dir, &a, &err), EC_OK);
	umask(old);
	char p[512];
	struct stat st;
	snprintf(p, sizeof p, "%s/%s", dir, CALSTORE_FILE);
	assert_int_equal(stat(p, &st), 0);
	assert_int_equal(st.st_mode & 0777, 0644);   /* readable by the cart's other processes */
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_OK);
	assert_record_equal(&got, &a);
	assert_string_equal(got.software_version, ENDOCAL_VERSION);
	assert_int_equal(calstore_load(dir, CALSTORE_PREVIOUS, &got, &err), EC_ENOTFOUND);

	assert_int_equal(calstore_save(dir, &b, &err), EC_OK);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_OK);
	assert_record_equal(&got, &b);
	assert_int_equal(calstore_load(dir, CALSTORE_PREVIOUS, &got, &err), EC_OK);
	assert_record_equal(&got, &a);
	assert_int_equal(calstore_save(dir, &c, &err), EC_OK);
	assert_int_equal(calstore_load(dir, CALSTORE_PREVIOUS, &got, &err), EC_OK);
	assert_record_equal(&got, &b);
	/* no temporary left behind */
	snprintf(p, sizeof p, "%s/.handeye.json.tmp", dir);
	assert_int_equal(access(p, F_OK), -1);

	/* negative w is stored as the same rotation with w >= 0 */
	struct calstore_record n = record(4);
	n.X.q = (struct ec_quat){-n.X.q.w, -n.X.q.x, -n.X.q.y, -n.X.q.z};
	assert_int_equal(calstore_save(dir, &n, &err), EC_OK);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_OK);
	assert_true(got.X.q.w > 0);
	assert_true(ec_pose_rot_diff_deg(got.X, n.X) < 1e-9);
}

static char text[CALSTORE_MAX_BYTES];
static size_t text_len;

static void formatted(int64_t k)
{
	struct calstore_record r = record(k);
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_OK);
	assert_int_equal(strlen(text), text_len);
}

/* replace the first occurrence of from by to in text */
static void edit(const char *from, const char *to)
{
	char *at = strstr(text, from);
	assert_non_null(at);
	size_t fl = strlen(from), tl = strlen(to);
	memmove(at + tl, at + fl, strlen(at + fl) + 1);
	memcpy(at, to, tl);
	text_len = strlen(text);
}

static void expect_parse_error(int want, const char *key_in_msg)
{
	struct calstore_record out;
	memset(&out, 0x5a, sizeof out);
	struct calstore_error err;
	int rc = calstore_parse(text, text_len, "f.json", &out, &err);
	if (rc != want)
		fail_msg("want %s, got %s (%s)", ec_name(want), ec_name(rc), err.msg);
	assert_non_null(strstr(err.msg, "f.json"));
	if (key_in_msg && !strstr(err.msg, key_in_msg))
		fail_msg("'%s' not named in: %s", key_in_msg, err.msg);
	const unsigned char *b = (const unsigned char *)&out;
	for (size_t i = 0; i < sizeof out; i++)
		assert_int_equal(b[i], 0x5a);   /* untouched */
}

static void test_parse_errors(void **state)
{
	(void)state;
	struct calstore_record out;
	formatted(1);
	assert_int_equal(calstore_parse(text, text_len, NULL, &out, NULL), EC_OK);

	formatted(1);
	edit("\"motions_used\"", "\"motions_usedX\"");
	expect_parse_error(EC_ENOTFOUND, "motions_used");
	formatted(1);
	edit(CALSTORE_FORMAT, "endocal-handeye-2");
	expect_parse_error(EC_EPARSE, "format");
	formatted(1);
	edit("\"pairs_used\": 300", "\"pairs_used\": 300.5");
	expect_parse_error(EC_EPARSE, "pairs_used");
	formatted(1);
	edit("\"pairs_used\": 300", "\"pairs_used\": -3");
	expect_parse_error(EC_EPARSE, "pairs_used");
	formatted(1);
	edit("\"pairs_used\": 300", "\"pairs_used\": \"300\"");
	expect_parse_error(EC_EPARSE, "pairs_used");
	formatted(1);
	edit("\"t_mm\": [", "\"t_mm\": [1, ");
	expect_parse_error(EC_EPARSE, "t_mm");
	formatted(1);
	edit("\"t_mm\": [\n    13.5,", "\"t_mm\": [\n    13.5000001,");   /* the matrix still says 13.5 */
	expect_parse_error(EC_EPARSE, "X_marker_from_camera");
	formatted(1);
	edit("\"q_wxyz\": [\n    ", "\"q_wxyz\": [\n    2");
	expect_parse_error(EC_EPARSE, "q_wxyz");
	formatted(1);
	edit("\"quality\": {", "\"quality\": {\"cond\": 1,");   /* duplicate key */
	expect_parse_error(EC_EPARSE, NULL);
	formatted(1);
	char longid[CALSTORE_ID_LEN + 8];
	memset(longid, 'a', sizeof longid - 1);
	longid[sizeof longid - 1] = 0;
	edit("scope-8700339", longid);
	expect_parse_error(EC_ECAPACITY, "tool_id");
	/* a torn file: every truncation is an error, with a line number */
	formatted(1);
	size_t full = text_len;
	for (size_t cut = 0; cut < full; cut += 7) {
		text_len = cut;
		expect_parse_error(EC_EPARSE, NULL);
	}
	assert_int_equal(calstore_parse(NULL, 0, NULL, &out, NULL), EC_EARG);
	assert_int_equal(calstore_parse(text, full, NULL, NULL, NULL), EC_EARG);
}

/* G (the live check's reference): saved bit-exactly, optional for older files, both
 * keys or neither */
static void test_grid_pose(void **state)
{
	(void)state;
	struct calstore_record r = record(2), out;
	r.have_G = 1;
	r.G.q = ec_quat_normalize((struct ec_quat){-0.3, 0.5, 0.1, -0.7});   /* w < 0: written as -q */
	r.G.t = (struct ec_vec3){-120.25, 33.0 / 7.0, 1234.5};
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_OK);
	assert_int_equal(calstore_parse(text, text_len, NULL, &out, NULL), EC_OK);
	assert_int_equal(out.have_G, 1);
	assert_memory_equal(&out.G.t, &r.G.t, sizeof r.G.t);
	assert_true(ec_pose_rot_diff_deg(out.G, r.G) < 1e-9);
	assert_true(out.G.q.w >= 0);
	/* a file written before G existed still loads, without it */
	formatted(2);
	assert_non_null(strstr(text, "\"q_wxyz\""));
	assert_null(strstr(text, "grid_q_wxyz"));
	memset(&out, 0x5a, sizeof out);
	assert_int_equal(calstore_parse(text, text_len, NULL, &out, NULL), EC_OK);
	assert_int_equal(out.have_G, 0);
	/* one key without the other, or a G that is not a rotation: refused, named */
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_OK);
	edit("\"grid_t_mm\"", "\"grid_t_mmX\"");
	expect_parse_error(EC_EPARSE, "grid_t_mm");
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_OK);
	edit("\"grid_q_wxyz\": [\n    ", "\"grid_q_wxyz\": [\n    3");
	expect_parse_error(EC_EPARSE, "grid_q_wxyz");
	r.G.q.w = 2;
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_ENUMERIC);
}

/* the acceptance verdict: written, read back, optional in older files, checked */
static void test_acceptance_record(void **state)
{
	(void)state;
	struct calstore_record r = record(3), got;
	struct calstore_error err;
	r.forced = 1;
	snprintf(r.forced_reasons, sizeof r.forced_reasons, "predicted 2.1 mm > 1.5 mm");
	assert_int_equal(calstore_format(&r, text, sizeof text, &text_len), EC_OK);
	assert_non_null(strstr(text, "\"verdict\": \"forced\""));
	assert_int_equal(calstore_parse(text, text_len, "f.json", &got, &err), EC_OK);
	assert_int_equal(got.accept_known, 1);
	assert_int_equal(got.forced, 1);
	assert_string_equal(got.forced_reasons, "predicted 2.1 mm > 1.5 mm");

	formatted(3);   /* not forced */
	assert_non_null(strstr(text, "\"verdict\": \"accepted\""));
	assert_null(strstr(text, "reasons"));
	assert_int_equal(calstore_parse(text, text_len, "f.json", &got, &err), EC_OK);
	assert_int_equal(got.accept_known, 1);
	assert_int_equal(got.forced, 0);
	assert_string_equal(got.forced_reasons, "");

	/* a file saved before the gate: no acceptance member */
	char *at = strstr(text, ",\n  \"acceptance\"");
	assert_non_null(at);
	strcpy(at, "\n}");
	text_len = strlen(text);
	assert_int_equal(calstore_parse(text, text_len, "f.json", &got, &err), EC_OK);
	assert_int_equal(got.accept_known, 0);
	assert_int_equal(got.forced, 0);

	formatted(3);
	edit("\"accepted\"", "\"maybe\"");
	expect_parse_error(EC_EPARSE, "acceptance.verdict");
	formatted(3);
	edit("\"accepted\"", "\"forced\"");   /* forced without its reasons */
	expect_parse_error(EC_ENOTFOUND, NULL);
}

static void test_format_errors(void **state)
{
	(void)state;
	struct calstore_record r = record(1);
	size_t len = 777;
	char small[64];
	assert_int_equal(calstore_format(&r, small, sizeof small, &len), EC_ECAPACITY);
	assert_int_equal(len, 777);
	r.quality.cond = NAN;
	assert_int_equal(calstore_format(&r, text, sizeof text, &len), EC_ENUMERIC);
	r = record(1);
	r.X.q.w = 2;
	assert_int_equal(calstore_format(&r, text, sizeof text, &len), EC_ENUMERIC);
	r = record(1);
	r.X.t.y = INFINITY;
	assert_int_equal(calstore_format(&r, text, sizeof text, &len), EC_ENUMERIC);
	r = record(1);
	memset(r.method, 'm', sizeof r.method);
	assert_int_equal(calstore_format(&r, text, sizeof text, &len), EC_EARG);
	assert_int_equal(calstore_format(NULL, text, sizeof text, &len), EC_EARG);
	assert_int_equal(len, 777);
	struct calstore_error err;
	r = record(1);
	r.quality.cond = NAN;
	assert_int_equal(calstore_save(dir, &r, &err), EC_ENUMERIC);
}

static void test_save_and_load_system_errors(void **state)
{
	(void)state;
	struct calstore_error err;
	struct calstore_record r = record(1), got;
	assert_int_equal(calstore_save("/nonexistent/endocal", &r, &err), EC_ESYS);
	assert_non_null(strstr(err.msg, "/nonexistent/endocal"));
	/* a directory that is a file */
	char p[512];
	snprintf(p, sizeof p, "%s/big", dir);
	FILE *f = fopen(p, "w");
	assert_non_null(f);
	for (int i = 0; i < CALSTORE_MAX_BYTES + 10; i++)
		fputc(' ', f);
	fclose(f);
	assert_int_equal(calstore_save(p, &r, &err), EC_ESYS);
	assert_non_null(strstr(err.msg, "big"));
	/* an oversized handeye.json */
	char q[512];
	snprintf(q, sizeof q, "%s/%s", dir, CALSTORE_FILE);
	assert_int_equal(rename(p, q), 0);
	memset(&got, 0x5a, sizeof got);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_ECAPACITY);
	assert_int_equal(((unsigned char *)&got)[0], 0x5a);
	/* a file that is a directory: unreadable */
	unlink(q);
	assert_int_equal(mkdir(q, 0755), 0);
	int rc = calstore_load(dir, CALSTORE_CURRENT, &got, &err);
	assert_true(rc == EC_ESYS);
	/* and saving over it fails, leaving it there */
	assert_int_equal(calstore_save(dir, &r, &err), EC_ESYS);
	rmdir(q);
	assert_int_equal(calstore_load(NULL, CALSTORE_CURRENT, &got, &err), EC_EARG);
	assert_int_equal(calstore_load(dir, (enum calstore_which)5, &got, &err), EC_EARG);
	assert_int_equal(calstore_save(NULL, &r, &err), EC_EARG);
	assert_int_equal(calstore_save(dir, NULL, &err), EC_EARG);
}

/* A write that fails half-way (a full disk, here a file size limit in a child):
 * handeye.json stays the old record and no half-written temporary is left behind. */
static void test_failed_write_leaves_nothing(void **state)
{
	(void)state;
	struct calstore_error err;
	struct calstore_record old = record(5), got;
	assert_int_equal(calstore_save(dir, &old, &err), EC_OK);
	pid_t pid = fork();
	assert_true(pid >= 0);
	if (pid == 0) {
		signal(SIGXFSZ, SIG_IGN);   /* write returns EFBIG instead of killing */
		struct rlimit rl = {100, 100};
		if (setrlimit(RLIMIT_FSIZE, &rl) != 0)
			_exit(10);
		struct calstore_record fresh = record(6);
		struct calstore_error e;
		int rc = calstore_save(dir, &fresh, &e);
		_exit(rc == EC_ESYS && errno == EFBIG && strstr(e.msg, "write") ? 0 : 11);
	}
	int status;
	assert_int_equal(waitpid(pid, &status, 0), pid);
	assert_true(WIFEXITED(status));
	assert_int_equal(WEXITSTATUS(status), 0);
	char p[512];
	snprintf(p, sizeof p, "%s/.handeye.json.tmp", dir);
	assert_int_equal(access(p, F_OK), -1);
	assert_int_equal(calstore_load(dir, CALSTORE_CURRENT, &got, &err), EC_OK);
	assert_record_equal(&got, &old);
}

static unsigned lcg(unsigned *s)
{
	*s = *s * 1103515245u + 12345u;
	return *s >> 8;
}

/* The child saves records k = base, base+1, ... forever; the pipe tells the parent
 * which k were completed. After SIGKILL the file must be a record the child was
 * saving or had saved: k in [last completed, last completed + 1]. */
static void test_sigkill_during_saves(void **state)
{
	(void)state;
	struct calstore_error err;
	struct calstore_record r = record(0), got;
	assert_int_equal(calstore_save(dir, &r, &err), EC_OK);
	unsigned s = 99;
	int64_t base = 1;
	int torn = 0, landed_new = 0, kept_old = 0;
	for (int n = 0; n < N_KILLS; n++) {
		int pfd[2];
		assert_int_equal(pipe(pfd), 0);
		pid_t pid = fork();
		assert_true(pid >= 0);
		if (pid == 0) {
			close(pfd[0]);
			for (int64_t k = base;; k++) {
				struct calstore_record c = record(k);
				if (calstore_save(dir, &c, NULL) != EC_OK)
					_exit(3);
				if (write(pfd[1], &k, sizeof k) != sizeof k)
					_exit(4);
			}
		}
		close(pfd[1]);
		struct timespec d = {0, (long)(lcg(&s) % KILL_MAX_DELAY_US) * 1000};
		nanosleep(&d, NULL);
		kill(pid, SIGKILL);
		int status;
		assert_int_equal(waitpid(pid, &status, 0), pid);
		assert_true(WIFSIGNALED(status));
		int64_t done = base - 1, k;
		while (read(pfd[0], &k, sizeof k) == sizeof k)
			done = k;
		close(pfd[0]);
		int rc = calstore_load(dir, CALSTORE_CURRENT, &got, &err);
		if (rc != EC_OK) {
			torn++;
			print_error("after kill %d: %s\n", n, err.msg);
			continue;
		}
		int64_t got_k = got.utime - record(0).utime;
		assert_true(got_k == done || got_k == done + 1);
		struct calstore_record want = record(got_k);
		assert_record_equal(&got, &want);
		got_k == done ? kept_old++ : landed_new++;
		/* the backup, when there is one, is whole too */
		rc = calstore_load(dir, CALSTORE_PREVIOUS, &got, &err);
		assert_true(rc == EC_OK || rc == EC_ENOTFOUND);
		base = (got_k > done ? got_k : done) + 1;
	}
	assert_int_equal(torn, 0);
	print_message("kills %d: file was the last completed save %d times, the one in flight %d times\n",
		      N_KILLS, kept_old, landed_new);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_roundtrip_and_backup, setup, teardown),
		cmocka_unit_test(test_parse_errors),
		cmocka_unit_test(test_format_errors),
		cmocka_unit_test(test_grid_pose),
		cmocka_unit_test(test_acceptance_record),
		cmocka_unit_test_setup_teardown(test_save_and_load_system_errors, setup, teardown),
		cmocka_unit_test_setup_teardown(test_failed_write_leaves_nothing, setup, teardown),
		cmocka_unit_test_setup_teardown(test_sigkill_during_saves, setup, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
