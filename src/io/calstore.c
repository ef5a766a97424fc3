/*
 * calstore.c — the saved calibration (calstore.h): JSON through json.h, and the
 * write-fsync-rename-fsync(dir) protocol that keeps handeye.json whole through a
 * crash or power cut at any instant.
 *
 * Why each step: the data must be on disk before the rename makes it visible, or a
 * power cut after the rename can leave a renamed but empty file (ext4 with
 * data=writeback, xfs); the directory must be fsync'ed or the rename itself may be
 * lost, bringing back the old file after the daemon announced the new one. The
 * backup is made by a hard link of the current file renamed over the old backup, so
 * the backup too is replaced atomically and never copied half-way.
 */
#include "endocal/calstore.h"
#include "endocal/ec.h"
#include "endocal/json.h"
#include "endocal/version.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#define TMP_NAME ".handeye.json.tmp"
#define BAK_TMP_NAME ".handeye.json.bak.tmp"
#define AGREE_TOL 1e-9    /* matrix vs q/t on load: both are written with 17 digits */
#define UNIT_TOL 1e-9     /* |q| - 1 accepted on save and load */
#define MAX_EXACT_INT 9007199254740992.0   /* 2^53: integers a double holds exactly */

static void set_err(struct calstore_error *err, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void set_err(struct calstore_error *err, const char *fmt, ...)
{
	if (!err)
		return;
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(err->msg, sizeof err->msg, fmt, ap);
	va_end(ap);
}

static int terminated(const char *s) { return memchr(s, '\0', CALSTORE_ID_LEN) != NULL; }

static int quality_finite(const struct calstore_quality *q)
{
	const double v[] = {q->rot_rms_deg, q->trans_rms_mm, q->g_rot_rms_deg, q->g_trans_rms_mm,
			    q->rel_trans_pct, q->rel_quat_norm, q->cond, q->calib_ms};
	for (size_t i = 0; i < sizeof v / sizeof v[0]; i++)
		if (!isfinite(v[i]))
			return 0;
	return 1;
}

static double qnorm(struct ec_quat q) { return sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z); }

/* ---- format ---- */

int calstore_format(const struct calstore_record *rec, char *buf, size_t cap, size_t *len)
{
	if (!rec || !buf || cap == 0 || !len)
		return EC_EARG;
	if (!terminated(rec->method) || !terminated(rec->tool_id) || !terminated(rec->camera_id) ||
	    memchr(rec->forced_reasons, '\0', sizeof rec->forced_reasons) == NULL)
		return EC_EARG;
	if (!ec_pose_is_finite(rec->X) || fabs(qnorm(rec->X.q) - 1) > UNIT_TOL || !quality_finite(&rec->quality))
		return EC_ENUMERIC;
	if (rec->have_G && (!ec_pose_is_finite(rec->G) || fabs(qnorm(rec->G.q) - 1) > UNIT_TOL))
		return EC_ENUMERIC;
	struct ec_pose X = rec->X;
	if (X.q.w < 0)   /* one sign on disk: q and -q are the same rotation */
		X.q = (struct ec_quat){-X.q.w, -X.q.x, -X.q.y, -X.q.z};
	double M[16];
	ec_pose_to_mat4(X, M);
	const double q[4] = {X.q.w, X.q.x, X.q.y, X.q.z};
	const double t[3] = {X.t.x, X.t.y, X.t.z};

	char when[48] = "";
	time_t secs = (time_t)(rec->utime / 1000000);
	struct tm tm;
	if (rec->utime >= 0 && gmtime_r(&secs, &tm)) {
		char base[32];
		strftime(base, sizeof base, "%Y-%m-%dT%H:%M:%S", &tm);
		snprintf(when, sizeof when, "%s.%06dZ", base, (int)(rec->utime % 1000000));
	}

	struct json_writer w;
	json_init_buf(&w, buf, cap);
	json_set_indent(&w, 2);
	json_begin_object(&w);
	json_kv_string(&w, "format", CALSTORE_FORMAT);
	json_key(&w, "q_wxyz");
	json_number_array(&w, q, 4);
	json_key(&w, "t_mm");
	json_number_array(&w, t, 3);
	json_kv_mat4(&w, "X_marker_from_camera", M);
	json_kv_int(&w, "utime", rec->utime);
	json_kv_string(&w, "time", when);
	json_kv_string(&w, "method", rec->method);
	json_kv_string(&w, "tool_id", rec->tool_id);
	json_kv_string(&w, "camera_id", rec->camera_id);
	json_kv_string(&w, "software_version", ENDOCAL_VERSION);
	json_kv_int(&w, "pairs_used", rec->pairs_used);
	json_kv_int(&w, "motions_total", rec->motions_total);
	json_kv_int(&w, "motions_used", rec->motions_used);
	json_kv_int(&w, "latency_ns", rec->latency_ns);
	json_key(&w, "quality");
	json_begin_object(&w);
	json_kv_number(&w, "rot_rms_deg", rec->quality.rot_rms_deg);
	json_kv_number(&w, "trans_rms_mm", rec->quality.trans_rms_mm);
	json_kv_number(&w, "g_rot_rms_deg", rec->quality.g_rot_rms_deg);
	json_kv_number(&w, "g_trans_rms_mm", rec->quality.g_trans_rms_mm);
	json_kv_number(&w, "rel_trans_pct", rec->quality.rel_trans_pct);
	json_kv_number(&w, "rel_quat_norm", rec->quality.rel_quat_norm);
	json_kv_number(&w, "cond", rec->quality.cond);
	json_kv_number(&w, "calib_ms", rec->quality.calib_ms);
	json_end_object(&w);
	if (rec->have_G) {
		struct ec_pose G = rec->G;
		if (G.q.w < 0)
			G.q = (struct ec_quat){-G.q.w, -G.q.x, -G.q.y, -G.q.z};
		const double gq[4] = {G.q.w, G.q.x, G.q.y, G.q.z};
		const double gt[3] = {G.t.x, G.t.y, G.t.z};
		json_key(&w, "grid_q_wxyz");
		json_number_array(&w, gq, 4);
		json_key(&w, "grid_t_mm");
		json_number_array(&w, gt, 3);
	}
	json_key(&w, "acceptance");
	json_begin_object(&w);
	json_kv_string(&w, "verdict", rec->forced ? "forced" : "accepted");
	if (rec->forced)
		json_kv_string(&w, "reasons", rec->forced_reasons);
	json_end_object(&w);
	json_end_object(&w);
	int rc = json_finish(&w);
	if (rc != EC_OK)
		return rc;
	*len = w.len;
	return EC_OK;
}

/* ---- parse ---- */

struct parse {
	const char *text;
	size_t len;
	const char *name;
	struct calstore_error *err;
	int rc;   /* first failure, sticky */
};

static void fail_json(struct parse *p, int rc, const struct json_error *je)
{
	if (p->rc)
		return;
	p->rc = rc;
	char where[400];
	json_error_format(je, where, sizeof where);
	set_err(p->err, "%s: %s", p->name, where);
}

static void fail_key(struct parse *p, int rc, const char *key, const char *what)
{
	if (p->rc)
		return;
	p->rc = rc;
	set_err(p->err, "%s: key '%s': %s", p->name, key, what);
}

static double get_num(struct parse *p, const char *key)
{
	double v = 0;
	struct json_error je;
	if (p->rc)
		return 0;
	int rc = json_get_number(p->text, p->len, key, &v, &je);
	if (rc != EC_OK) {
		fail_json(p, rc, &je);
		return 0;
	}
	if (!isfinite(v))
		fail_key(p, EC_EPARSE, key, "not a finite number");
	return v;
}

static int64_t get_int(struct parse *p, const char *key, double lo, double hi)
{
	double v = get_num(p, key);
	if (p->rc)
		return 0;
	if (v != floor(v) || v < lo || v > hi) {
		char what[96];
		snprintf(what, sizeof what, "expected an integer in [%.0f, %.0f]", lo, hi);
		fail_key(p, EC_EPARSE, key, what);
		return 0;
	}
	return (int64_t)v;
}

static void get_str(struct parse *p, const char *key, char *out, size_t cap)
{
	struct json_error je;
	if (p->rc)
		return;
	int rc = json_get_string(p->text, p->len, key, out, cap, &je);
	if (rc != EC_OK)
		fail_json(p, rc, &je);
}

static void get_array(struct parse *p, const char *key, double *out, size_t n)
{
	struct json_error je;
	size_t got = 0;
	if (p->rc)
		return;
	int rc = json_get_number_array(p->text, p->len, key, out, n, &got, &je);
	if (rc != EC_OK) {
		fail_json(p, rc == EC_ECAPACITY ? EC_EPARSE : rc, &je);
		return;
	}
	if (got != n) {
		char what[64];
		snprintf(what, sizeof what, "expected %zu numbers, found %zu", n, got);
		fail_key(p, EC_EPARSE, key, what);
		return;
	}
	for (size_t i = 0; i < n; i++)
		if (!isfinite(out[i]))
			fail_key(p, EC_EPARSE, key, "not a finite number");
}

/* G: optional (files saved before it), but both keys or neither */
static void get_grid(struct parse *p, struct calstore_record *r)
{
	if (p->rc)
		return;
	double q[4], t[3];
	size_t got = 0;
	struct json_error je;
	int hq = json_get_number_array(p->text, p->len, "grid_q_wxyz", q, 4, &got, &je) != EC_ENOTFOUND;
	int ht = json_get_number_array(p->text, p->len, "grid_t_mm", t, 3, &got, &je) != EC_ENOTFOUND;
	if (!hq && !ht)
		return;
	if (hq != ht) {
		fail_key(p, EC_EPARSE, hq ? "grid_t_mm" : "grid_q_wxyz", "missing (grid_q_wxyz and grid_t_mm go together)");
		return;
	}
	get_array(p, "grid_q_wxyz", q, 4);
	get_array(p, "grid_t_mm", t, 3);
	if (p->rc)
		return;
	r->G.q = (struct ec_quat){q[0], q[1], q[2], q[3]};
	r->G.t = (struct ec_vec3){t[0], t[1], t[2]};
	if (fabs(qnorm(r->G.q) - 1) > UNIT_TOL) {
		fail_key(p, EC_EPARSE, "grid_q_wxyz", "not a unit quaternion");
		return;
	}
	r->have_G = 1;
}

int calstore_parse(const char *text, size_t len, const char *name, struct calstore_record *out,
		   struct calstore_error *err)
{
	if (!text || !out)
		return EC_EARG;
	struct parse p = {text, len, name ? name : "<text>", err, EC_OK};
	struct calstore_record r;
	memset(&r, 0, sizeof r);
	struct json_error je;

	int rc = json_validate(text, len, &je);
	if (rc != EC_OK) {
		fail_json(&p, rc, &je);
		return p.rc;
	}
	char format[CALSTORE_ID_LEN];
	get_str(&p, "format", format, sizeof format);
	if (!p.rc && strcmp(format, CALSTORE_FORMAT) != 0)
		fail_key(&p, EC_EPARSE, "format", "not an endocal-handeye-1 file");

	double q[4], t[3], M[16];
	get_array(&p, "q_wxyz", q, 4);
	get_array(&p, "t_mm", t, 3);
	if (!p.rc) {
		rc = json_get_mat4(text, len, "X_marker_from_camera", M, &je);
		if (rc != EC_OK)
			fail_json(&p, rc, &je);
	}
	if (!p.rc) {
		r.X.q = (struct ec_quat){q[0], q[1], q[2], q[3]};
		r.X.t = (struct ec_vec3){t[0], t[1], t[2]};
		struct ec_pose fromM;
		if (fabs(qnorm(r.X.q) - 1) > UNIT_TOL)
			fail_key(&p, EC_EPARSE, "q_wxyz", "not a unit quaternion");
		else if (ec_pose_from_mat4(M, &fromM) != EC_OK)
			fail_key(&p, EC_EPARSE, "X_marker_from_camera", "not a rigid transform");
		else {
			double Mq[16];
			ec_pose_to_mat4(r.X, Mq);
			for (int i = 0; i < 16; i++)
				if (fabs(Mq[i] - M[i]) > AGREE_TOL * (i % 4 == 3 ? 1 + fabs(M[i]) : 1)) {
					fail_key(&p, EC_EPARSE, "X_marker_from_camera", "disagrees with q_wxyz and t_mm");
					break;
				}
		}
	}
	r.utime = get_int(&p, "utime", -MAX_EXACT_INT, MAX_EXACT_INT);
	get_str(&p, "method", r.method, sizeof r.method);
	get_str(&p, "tool_id", r.tool_id, sizeof r.tool_id);
	get_str(&p, "camera_id", r.camera_id, sizeof r.camera_id);
	get_str(&p, "software_version", r.software_version, sizeof r.software_version);
	r.pairs_used = (uint32_t)get_int(&p, "pairs_used", 0, UINT32_MAX);
	r.motions_total = (uint32_t)get_int(&p, "motions_total", 0, UINT32_MAX);
	r.motions_used = (uint32_t)get_int(&p, "motions_used", 0, UINT32_MAX);
	r.latency_ns = get_int(&p, "latency_ns", -MAX_EXACT_INT, MAX_EXACT_INT);
	r.quality.rot_rms_deg = get_num(&p, "quality.rot_rms_deg");
	r.quality.trans_rms_mm = get_num(&p, "quality.trans_rms_mm");
	r.quality.g_rot_rms_deg = get_num(&p, "quality.g_rot_rms_deg");
	r.quality.g_trans_rms_mm = get_num(&p, "quality.g_trans_rms_mm");
	r.quality.rel_trans_pct = get_num(&p, "quality.rel_trans_pct");
	r.quality.rel_quat_norm = get_num(&p, "quality.rel_quat_norm");
	r.quality.cond = get_num(&p, "quality.cond");
	r.quality.calib_ms = get_num(&p, "quality.calib_ms");
	get_grid(&p, &r);
	if (!p.rc) {   /* optional: files saved before the acceptance gate have none */
		char verdict[CALSTORE_ID_LEN];
		rc = json_get_string(text, len, "acceptance.verdict", verdict, sizeof verdict, &je);
		if (rc == EC_OK) {
			r.accept_known = 1;
			if (!strcmp(verdict, "forced")) {
				r.forced = 1;
				get_str(&p, "acceptance.reasons", r.forced_reasons, sizeof r.forced_reasons);
			} else if (strcmp(verdict, "accepted") != 0) {
				fail_key(&p, EC_EPARSE, "acceptance.verdict", "expected \"accepted\" or \"forced\"");
			}
		} else if (rc != EC_ENOTFOUND) {
			fail_json(&p, rc, &je);
		}
	}
	if (p.rc)
		return p.rc;
	*out = r;
	if (err)
		err->msg[0] = '\0';
	return EC_OK;
}

/* ---- file system ---- */

static int write_all(int fd, const char *buf, size_t n)
{
	while (n > 0) {
		ssize_t k = write(fd, buf, n);
		if (k < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		buf += k;
		n -= (size_t)k;
	}
	return 0;
}

static int sys_fail(struct calstore_error *err, const char *dir, const char *file, const char *op)
{
	int e = errno;
	set_err(err, "%s/%s: %s: %s", dir, file, op, strerror(e));
	errno = e;
	return EC_ESYS;
}

/* a failed save leaves no half-written temporary behind (a full disk, a file size
 * limit): only the old file, as before the call */
static void drop_tmp(int dfd, const char *tmp)
{
	int e = errno;
	unlinkat(dfd, tmp, 0);
	errno = e;
}

/* Writes text into dir/tmp (created 0644, fsync'ed, closed); on failure removes it. */
static int write_tmp(int dfd, const char *dir, const char *tmp, const char *text, size_t len,
		     struct calstore_error *err)
{
	int fd = openat(dfd, tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
	if (fd < 0)
		return sys_fail(err, dir, tmp, "create");
	int rc = EC_OK;
	/* the file mode is what other processes need to read the result, whatever umask */
	if (fchmod(fd, 0644) != 0 || write_all(fd, text, len) != 0 || fsync(fd) != 0) {
		rc = sys_fail(err, dir, tmp, "write");
		close(fd);
	} else if (close(fd) != 0) {
		rc = sys_fail(err, dir, tmp, "close");
	}
	if (rc != EC_OK)
		drop_tmp(dfd, tmp);
	return rc;
}

/* Renames dir/tmp over dir/name, then fsyncs the directory so the rename lasts. */
static int commit_tmp(int dfd, const char *dir, const char *tmp, const char *name, struct calstore_error *err)
{
	if (renameat(dfd, tmp, dfd, name) != 0) {
		int rc = sys_fail(err, dir, name, "rename");
		drop_tmp(dfd, tmp);
		return rc;
	}
	if (fsync(dfd) != 0)
		return sys_fail(err, dir, ".", "fsync directory");
	if (err)
		err->msg[0] = '\0';
	return EC_OK;
}

static int open_dir(const char *dir, struct calstore_error *err)
{
	int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	if (dfd < 0) {
		int e = errno;
		set_err(err, "%s: open directory: %s", dir, strerror(e));
		errno = e;
	}
	return dfd;
}

static void close_keep_errno(int fd)
{
	int e = errno;
	close(fd);
	errno = e;
}

int calstore_save(const char *dir, const struct calstore_record *rec, struct calstore_error *err)
{
	if (!dir || !rec)
		return EC_EARG;
	char text[CALSTORE_MAX_BYTES];
	size_t len = 0;
	int rc = calstore_format(rec, text, sizeof text, &len);
	if (rc != EC_OK) {
		set_err(err, "%s/%s: cannot format the result: %s", dir, CALSTORE_FILE, ec_strerror(rc));
		return rc;
	}
	int dfd = open_dir(dir, err);
	if (dfd < 0)
		return EC_ESYS;
	rc = write_tmp(dfd, dir, TMP_NAME, text, len, err);
	if (rc != EC_OK)
		goto out;
	/* keep the previous result: link, then rename over the old backup */
	if (unlinkat(dfd, BAK_TMP_NAME, 0) != 0 && errno != ENOENT) {
		rc = sys_fail(err, dir, BAK_TMP_NAME, "remove stale");
		drop_tmp(dfd, TMP_NAME);
		goto out;
	}
	if (linkat(dfd, CALSTORE_FILE, dfd, BAK_TMP_NAME, 0) == 0) {
		if (renameat(dfd, BAK_TMP_NAME, dfd, CALSTORE_BACKUP) != 0) {
			rc = sys_fail(err, dir, CALSTORE_BACKUP, "rename backup");
			drop_tmp(dfd, TMP_NAME);
			goto out;
		}
	} else if (errno != ENOENT) {
		rc = sys_fail(err, dir, CALSTORE_FILE, "link as backup");
		drop_tmp(dfd, TMP_NAME);
		goto out;
	}
	rc = commit_tmp(dfd, dir, TMP_NAME, CALSTORE_FILE, err);
out:
	close_keep_errno(dfd);
	return rc;
}

int calstore_write_atomic(const char *dir, const char *name, const char *text, size_t len,
			  struct calstore_error *err)
{
	if (!dir || !name || !*name || strchr(name, '/') || (!text && len))
		return EC_EARG;
	char tmp[CALSTORE_ID_LEN + 8];
	if (snprintf(tmp, sizeof tmp, ".%s.tmp", name) >= (int)sizeof tmp)
		return EC_EARG;
	int dfd = open_dir(dir, err);
	if (dfd < 0)
		return EC_ESYS;
	int rc = write_tmp(dfd, dir, tmp, text ? text : "", len, err);
	if (rc == EC_OK)
		rc = commit_tmp(dfd, dir, tmp, name, err);
	close_keep_errno(dfd);
	return rc;
}

int calstore_load(const char *dir, enum calstore_which which, struct calstore_record *out,
		  struct calstore_error *err)
{
	if (!dir || !out || (which != CALSTORE_CURRENT && which != CALSTORE_PREVIOUS))
		return EC_EARG;
	char path[4096];
	int n = snprintf(path, sizeof path, "%s/%s", dir, which == CALSTORE_CURRENT ? CALSTORE_FILE : CALSTORE_BACKUP);
	if (n < 0 || (size_t)n >= sizeof path)
		return EC_EARG;
	char text[CALSTORE_MAX_BYTES];
	size_t len = 0;
	struct json_error je;
	int rc = json_read_file(path, text, sizeof text, &len, &je);
	if (rc != EC_OK) {
		if (rc == EC_ENOTFOUND)
			set_err(err, "%s: no saved calibration", path);
		else if (rc == EC_ECAPACITY)
			set_err(err, "%s: larger than %d bytes: not a calibration file", path, CALSTORE_MAX_BYTES);
		else
			set_err(err, "%s: %s", path, je.msg);
		return rc;
	}
	return calstore_parse(text, len, path, out, err);
}
