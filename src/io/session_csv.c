/*
 * session_csv.c — the session CSV (reader and writer) and the loader of the
 * SciKit-Surgery viking recordings (see session_io.h for the formats and rules).
 *
 * The reader takes the whole text (a file is read into memory first), walks it line by
 * line and parses into a heap scratch session; only a fully valid text is copied to the
 * caller's session, so a failure never leaves half a session behind. Numbers must be
 * plain decimal ([+-]digits[.digits][e[+-]digits]); strtod does the conversion after that
 * check, so "0x1p3", "1e", "nan" or "inf" never slip through as numbers.
 */
#include "endocal/session_io.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/json.h"
#include "endocal/rigid.h"
#include "session_internal.h"

#define N_COLS 15
#define MAX_FILE_BYTES (64u << 20)   /* no valid session comes near this */
#define QUAT_EXACT_TOL 1e-15         /* |q|^2 this close to 1 is kept bit for bit */

static const char *const col_name[N_COLS] = {"t",  "hx",  "hy",  "hz",  "hqw", "hqx", "hqy", "hqz",
					     "ex", "ey",  "ez",  "eqw", "eqx", "eqy", "eqz"};

static void copy_str(char *dst, size_t cap, const char *src)
{
	if (!cap)
		return;
	size_t n = src ? strlen(src) : 0;
	if (n >= cap)
		n = cap - 1;
	if (n)
		memcpy(dst, src, n);
	dst[n] = 0;
}

int session_fail(struct session_error *err, int code, uint32_t line, const char *field, const char *fmt, ...)
{
	if (err) {
		err->line = line;
		copy_str(err->field, sizeof err->field, field ? field : "");
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err->msg, sizeof err->msg, fmt, ap);
		va_end(ap);
	}
	return code;
}

void session_err_begin(struct session_error *err, const char *file)
{
	if (!err)
		return;
	memset(err, 0, sizeof *err);
	copy_str(err->file, sizeof err->file, file ? file : "");
}

char *session_error_format(const struct session_error *err, char *buf, size_t cap)
{
	if (!buf || !cap)
		return buf;
	buf[0] = 0;
	if (!err)
		return buf;
	size_t n = 0;
#define PUT(...)                                                                 \
	do {                                                                     \
		if (n < cap) {                                                   \
			int k_ = snprintf(buf + n, cap - n, __VA_ARGS__);        \
			n = k_ < 0 ? cap : n + (size_t)k_;                       \
		}                                                                \
	} while (0)
	if (err->file[0])
		PUT("%s:", err->file);
	if (err->line)
		PUT("%u:", (unsigned)err->line);
	if (n)
		PUT(" ");
	if (err->field[0])
		PUT("field '%s': ", err->field);
	PUT("%s", err->msg);
#undef PUT
	return buf;
}

/* Token of the text, shown in messages: at most 40 bytes, non-printables as '?'. */
static void show(char *dst, size_t cap, const char *s, size_t len)
{
	size_t n = len < cap - 4 ? len : cap - 4, k;
	for (k = 0; k < n; k++)
		dst[k] = (s[k] >= 0x20 && s[k] < 0x7f) ? s[k] : '?';
	if (n < len)
		dst[k++] = '.', dst[k++] = '.', dst[k++] = '.';
	dst[k] = 0;
}

static int is_blank(char c) { return c == ' ' || c == '\t'; }

/* Strict decimal number: [+-]digits[.digits] or [+-].digits, then optional exponent. */
static int is_decimal(const char *s, size_t len)
{
	size_t k = 0, digits = 0;
	if (k < len && (s[k] == '+' || s[k] == '-'))
		k++;
	while (k < len && s[k] >= '0' && s[k] <= '9')
		k++, digits++;
	if (k < len && s[k] == '.') {
		k++;
		while (k < len && s[k] >= '0' && s[k] <= '9')
			k++, digits++;
	}
	if (!digits)
		return 0;
	if (k < len && (s[k] == 'e' || s[k] == 'E')) {
		k++;
		if (k < len && (s[k] == '+' || s[k] == '-'))
			k++;
		size_t ed = 0;
		while (k < len && s[k] >= '0' && s[k] <= '9')
			k++, ed++;
		if (!ed)
			return 0;
	}
	return k == len;
}

static int is_nan_or_inf(const char *s, size_t len)
{
	if (len && (s[0] == '+' || s[0] == '-'))
		s++, len--;
	return (len == 3 && (!strncasecmp(s, "nan", 3) || !strncasecmp(s, "inf", 3))) ||
	       (len == 8 && !strncasecmp(s, "infinity", 8));
}

/* Parses s[0..len) (already trimmed) as a finite double. Returns 0, or -1 with msg. */
static int parse_number(const char *s, size_t len, double *out, char *msg, size_t cap)
{
	char tok[48];
	if (!len) {
		snprintf(msg, cap, "empty value (a number is needed)");
		return -1;
	}
	if (is_nan_or_inf(s, len)) {
		show(tok, sizeof tok, s, len);
		snprintf(msg, cap, "NaN or infinity is not allowed: '%s'", tok);
		return -1;
	}
	if (!is_decimal(s, len) || len >= 400) {
		show(tok, sizeof tok, s, len);
		snprintf(msg, cap, "not a number: '%s'", tok);
		return -1;
	}
	char buf[400];
	memcpy(buf, s, len);
	buf[len] = 0;
	double v = strtod(buf, NULL);
	if (!isfinite(v)) {
		show(tok, sizeof tok, s, len);
		snprintf(msg, cap, "number out of range: '%s'", tok);
		return -1;
	}
	*out = v;
	return 0;
}

/* Unit quaternion from 4 read values; returns 0 or -1 (norm too far from 1). */
static int read_quat(const double v[4], struct ec_quat *q, double *norm)
{
	double n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3];
	*norm = sqrt(n2);
	if (!(fabs(*norm - 1.0) <= SESSION_QUAT_NORM_TOL))
		return -1;
	struct ec_quat r = {v[0], v[1], v[2], v[3]};
	/* a written unit quaternion comes back bit for bit; only real deviations get scaled */
	*q = fabs(n2 - 1.0) <= QUAT_EXACT_TOL ? r : ec_quat_normalize(r);
	return 0;
}

static int parse_header(const char *s, size_t len, uint32_t line, struct session_error *err)
{
	/* compare column by column, so the message can name the first wrong one */
	size_t pos = 0;
	for (int c = 0; c < N_COLS; c++) {
		size_t a = pos;
		while (pos < len && s[pos] != ',')
			pos++;
		size_t b = pos, e = pos;
		while (a < b && is_blank(s[a]))
			a++;
		while (e > a && is_blank(s[e - 1]))
			e--;
		char tok[48];
		show(tok, sizeof tok, s + a, e - a);
		if (e - a != strlen(col_name[c]) || memcmp(s + a, col_name[c], e - a))
			return session_fail(err, EC_EPARSE, line, col_name[c],
				    "wrong header: column %d is '%s', expected '%s' (header must be " SESSION_CSV_HEADER ")",
				    c + 1, tok, col_name[c]);
		if (c < N_COLS - 1) {
			if (pos >= len)
				return session_fail(err, EC_EPARSE, line, col_name[c + 1],
					    "wrong header: column '%s' is missing (header must be " SESSION_CSV_HEADER ")",
					    col_name[c + 1]);
			pos++;
		}
	}
	if (pos < len)
		return session_fail(err, EC_EPARSE, line, "", "wrong header: extra text after 'eqz' (header must be " SESSION_CSV_HEADER ")");
	return EC_OK;
}

static int parse_row(const char *s, size_t len, uint32_t line, double prev_t, int have_prev,
		     struct ec_pair *out, double *t_out, struct session_error *err)
{
	double v[N_COLS];
	char msg[160];
	size_t pos = 0;
	int c;
	for (c = 0; c < N_COLS; c++) {
		size_t a = pos;
		while (pos < len && s[pos] != ',')
			pos++;
		size_t e = pos;
		while (a < e && is_blank(s[a]))
			a++;
		while (e > a && is_blank(s[e - 1]))
			e--;
		if (parse_number(s + a, e - a, &v[c], msg, sizeof msg))
			return session_fail(err, EC_EPARSE, line, col_name[c], "%s", msg);
		if (pos >= len)
			break;
		pos++;   /* past the comma */
		if (c == N_COLS - 1)
			return session_fail(err, EC_EPARSE, line, "", "extra field after 'eqz' (a row has %d fields)", N_COLS);
	}
	if (c < N_COLS - 1)
		return session_fail(err, EC_EPARSE, line, col_name[c + 1], "missing field (row has %d of %d fields)", c + 1,
			    N_COLS);
	if (fabs(v[0]) >= SESSION_MAX_T_S)
		return session_fail(err, EC_EPARSE, line, "t", "time %.17g s is out of range (|t| < %g s)", v[0], SESSION_MAX_T_S);
	if (have_prev && v[0] < prev_t)
		return session_fail(err, EC_EPARSE, line, "t", "time goes backwards: %.17g s after %.17g s", v[0], prev_t);
	struct ec_pair p;
	double norm;
	if (read_quat(&v[4], &p.H.q, &norm))
		return session_fail(err, EC_EPARSE, line, "hqw", "quaternion hqw..hqz has norm %.9g, not 1 within %g", norm,
			    SESSION_QUAT_NORM_TOL);
	if (read_quat(&v[11], &p.E.q, &norm))
		return session_fail(err, EC_EPARSE, line, "eqw", "quaternion eqw..eqz has norm %.9g, not 1 within %g", norm,
			    SESSION_QUAT_NORM_TOL);
	p.t_ns = llround(v[0] * 1e9);
	p.H.t = ec_v3(v[1], v[2], v[3]);
	p.E.t = ec_v3(v[8], v[9], v[10]);
	*out = p;
	*t_out = v[0];   /* order is checked on the value as read, not the rounded ns */
	return EC_OK;
}

int session_csv_parse(const char *text, size_t len, const char *name, struct ec_session *out,
		      struct session_error *err)
{
	session_err_begin(err, name);
	if (!text || !out || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL text, session or error)");
	struct ec_session *tmp = malloc(sizeof *tmp);
	if (!tmp)
		return session_fail(err, EC_ESYS, 0, "", "out of memory for the scratch session");
	tmp->n = 0;
	int rc = EC_OK;
	uint32_t line = 0, first_blank = 0;
	int header = 0;
	double prev_t = 0;
	size_t pos = 0;
	while (pos < len && rc == EC_OK) {
		size_t a = pos;
		while (pos < len && text[pos] != '\n')
			pos++;
		size_t e = pos;
		if (pos < len)
			pos++;   /* past the LF */
		line++;
		if (e - a + 1 > SESSION_MAX_LINE) {
			rc = session_fail(err, EC_EPARSE, line, "", "line longer than %d bytes", SESSION_MAX_LINE);
			break;
		}
		if (e > a && text[e - 1] == '\r')
			e--;
		const char *s = text + a;
		size_t n = e - a;
		if (line == 1 && n >= 3 && !memcmp(s, "\xef\xbb\xbf", 3))
			s += 3, n -= 3;   /* UTF-8 byte order mark from spreadsheet exports */
		size_t k = 0;
		while (k < n && is_blank(s[k]))
			k++;
		if (k == n) {
			if (!first_blank)
				first_blank = line;
			continue;
		}
		if (first_blank) {
			rc = session_fail(err, EC_EPARSE, first_blank, "",
				  first_blank == 1 ? "blank first line (the header must be on line 1)"
						   : "blank line inside the data (only trailing blank lines are allowed)");
			break;
		}
		if (!header) {
			rc = parse_header(s, n, line, err);
			header = 1;
			continue;
		}
		if (tmp->n >= EC_MAX_FRAMES) {
			rc = session_fail(err, EC_ECAPACITY, line, "", "more than %d data rows (the compiled-in capacity)",
				  EC_MAX_FRAMES);
			break;
		}
		rc = parse_row(s, n, line, prev_t, tmp->n > 0, &tmp->pair[tmp->n], &prev_t, err);
		if (rc == EC_OK)
			tmp->n++;
	}
	if (rc == EC_OK && !header)
		rc = session_fail(err, EC_EPARSE, line ? 1 : 0, "", "empty file: no header line");
	else if (rc == EC_OK && tmp->n == 0)
		rc = session_fail(err, EC_EPARSE, 0, "", "no data rows after the header");
	if (rc == EC_OK) {
		out->n = tmp->n;
		memcpy(out->pair, tmp->pair, tmp->n * sizeof tmp->pair[0]);
		session_err_begin(err, name);
	}
	free(tmp);
	return rc;
}

/* Whole file into a malloc'ed, NUL-terminated buffer. */
static int slurp(const char *path, char **buf, size_t *len, struct session_error *err)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		return session_fail(err, errno == ENOENT ? EC_ENOTFOUND : EC_ESYS, 0, "", "cannot open: %s", strerror(errno));
	size_t cap = 1 << 16, n = 0;
	char *b = malloc(cap);
	int rc = EC_OK;
	if (!b)
		rc = session_fail(err, EC_ESYS, 0, "", "out of memory");
	while (rc == EC_OK) {
		if (n + 1 >= cap) {
			if (cap >= MAX_FILE_BYTES) {
				rc = session_fail(err, EC_ECAPACITY, 0, "", "file larger than %u MiB", MAX_FILE_BYTES >> 20);
				break;
			}
			char *nb = realloc(b, cap * 2);
			if (!nb) {
				rc = session_fail(err, EC_ESYS, 0, "", "out of memory");
				break;
			}
			b = nb;
			cap *= 2;
		}
		size_t got = fread(b + n, 1, cap - 1 - n, f);
		n += got;
		if (got == 0) {
			if (ferror(f))
				rc = session_fail(err, EC_ESYS, 0, "", "read error: %s", strerror(errno));
			break;
		}
	}
	fclose(f);
	if (rc != EC_OK) {
		free(b);
		return rc;
	}
	b[n] = 0;
	*buf = b;
	*len = n;
	return EC_OK;
}

int session_csv_read(const char *path, struct ec_session *out, struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || !out || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL path, session or error)");
	char *buf;
	size_t len;
	int rc = slurp(path, &buf, &len, err);
	if (rc != EC_OK)
		return rc;
	rc = session_csv_parse(buf, len, path, out, err);
	free(buf);
	return rc;
}

int session_csv_fwrite(FILE *f, const struct ec_session *s)
{
	if (!f || !s || s->n > EC_MAX_FRAMES)
		return EC_EARG;
	for (uint32_t i = 0; i < s->n; i++)
		if (!ec_pose_is_finite(s->pair[i].H) || !ec_pose_is_finite(s->pair[i].E))
			return EC_EARG;
	if (fprintf(f, "%s\n", SESSION_CSV_HEADER) < 0)
		return EC_ESYS;
	for (uint32_t i = 0; i < s->n; i++) {
		const struct ec_pair *p = &s->pair[i];
		if (fprintf(f,
			    "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n",
			    (double)p->t_ns / 1e9, p->H.t.x, p->H.t.y, p->H.t.z, p->H.q.w, p->H.q.x, p->H.q.y, p->H.q.z,
			    p->E.t.x, p->E.t.y, p->E.t.z, p->E.q.w, p->E.q.x, p->E.q.y, p->E.q.z) < 0)
			return EC_ESYS;
	}
	return ferror(f) ? EC_ESYS : EC_OK;
}

/* Writes path atomically: write(f, ctx) into path.tmp, fsync, rename. write returns
 * EC_OK, EC_EARG (what it was given cannot be written: earg_msg) or EC_ESYS. */
static int atomic_write(const char *path, int (*write)(FILE *f, const void *ctx), const void *ctx,
			const char *earg_msg, struct session_error *err)
{
	char tmp[sizeof err->file + 8];
	if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
		return session_fail(err, EC_EARG, 0, "", "path too long");
	FILE *f = fopen(tmp, "wb");
	if (!f)
		return session_fail(err, errno == ENOENT ? EC_ENOTFOUND : EC_ESYS, 0, "", "cannot create %s: %s", tmp,
			    strerror(errno));
	int rc = write(f, ctx);
	if (rc == EC_EARG) {
		fclose(f);
		unlink(tmp);
		return session_fail(err, rc, 0, "", "%s", earg_msg);
	}
	/* the data must be on disk before the name points at it */
	if (rc == EC_OK && (fflush(f) != 0 || fsync(fileno(f)) != 0))
		rc = EC_ESYS;
	int e = errno;
	if (fclose(f) != 0 && rc == EC_OK) {
		rc = EC_ESYS;
		e = errno;
	}
	if (rc == EC_OK && rename(tmp, path) != 0) {
		rc = EC_ESYS;
		e = errno;
	}
	if (rc != EC_OK) {
		unlink(tmp);
		return session_fail(err, rc, 0, "", "write failed: %s", strerror(e));
	}
	return EC_OK;
}

static int write_session_cb(FILE *f, const void *ctx) { return session_csv_fwrite(f, ctx); }

int session_csv_write(const char *path, const struct ec_session *s, struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || !s || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL path, session or error)");
	char msg[96];
	snprintf(msg, sizeof msg, "session not writable (more than %d pairs or a non-finite pose)", EC_MAX_FRAMES);
	return atomic_write(path, write_session_cb, s, msg, err);
}

struct stream_ctx {
	const struct session_stamped_pose *p;
	size_t n;
};

static int write_stream_cb(FILE *f, const void *ctx)
{
	const struct stream_ctx *c = ctx;
	for (size_t k = 0; k < c->n; k++)
		if (!isfinite(c->p[k].t_s) || !ec_pose_is_finite(c->p[k].T) || (k && c->p[k].t_s < c->p[k - 1].t_s))
			return EC_EARG;
	if (fprintf(f, SESSION_STREAM_HEADER "\n") < 0)
		return EC_ESYS;
	for (size_t k = 0; k < c->n; k++) {
		const struct ec_pose *T = &c->p[k].T;
		if (fprintf(f, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", c->p[k].t_s, T->t.x, T->t.y, T->t.z,
			    T->q.w, T->q.x, T->q.y, T->q.z) < 0)
			return EC_ESYS;
	}
	return EC_OK;
}

int session_stream_write(const char *path, const struct session_stamped_pose *p, size_t n,
			 struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || (!p && n) || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL path, poses or error)");
	struct stream_ctx c = {p, n};
	return atomic_write(path, write_stream_cb, &c, "stream not writable (a non-finite pose or time going back)",
			    err);
}

/* --- viking 4x4 text matrices --- */

static int parse_mat4_text(const char *text, size_t len, double M[16], struct session_error *err)
{
	uint32_t line = 0, row = 0;
	size_t pos = 0;
	char msg[160], field[8];
	while (pos < len) {
		size_t a = pos;
		while (pos < len && text[pos] != '\n')
			pos++;
		size_t e = pos;
		if (pos < len)
			pos++;
		line++;
		if (e > a && text[e - 1] == '\r')
			e--;
		uint32_t col = 0;
		size_t k = a;
		for (;;) {
			while (k < e && (is_blank(text[k])))
				k++;
			if (k >= e)
				break;
			size_t b = k;
			while (k < e && !is_blank(text[k]))
				k++;
			snprintf(field, sizeof field, "m%u%u", (unsigned)(row < 4 ? row : 3), (unsigned)(col < 4 ? col : 3));
			if (row >= 4)
				return session_fail(err, EC_EPARSE, line, "", "text after the 4 rows of the matrix");
			if (col >= 4)
				return session_fail(err, EC_EPARSE, line, field, "more than 4 numbers in row %u", (unsigned)row + 1);
			if (parse_number(text + b, k - b, &M[4 * row + col], msg, sizeof msg))
				return session_fail(err, EC_EPARSE, line, field, "%s", msg);
			col++;
		}
		if (col == 0)
			continue;   /* blank line */
		if (col < 4) {
			snprintf(field, sizeof field, "m%u%u", (unsigned)row, (unsigned)col);
			return session_fail(err, EC_EPARSE, line, field, "row %u has %u numbers, expected 4", (unsigned)row + 1,
				    (unsigned)col);
		}
		row++;
	}
	if (row < 4)
		return session_fail(err, EC_EPARSE, line, "", "only %u rows, a 4x4 matrix needs 4", (unsigned)row);
	return EC_OK;
}

int session_read_mat4_txt(const char *path, struct ec_pose *out, struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || !out || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL path, pose or error)");
	char *buf;
	size_t len;
	int rc = slurp(path, &buf, &len, err);
	if (rc != EC_OK)
		return rc;
	double M[16];
	rc = parse_mat4_text(buf, len, M, err);
	free(buf);
	if (rc != EC_OK)
		return rc;
	struct ec_pose p;
	if (ec_pose_from_mat4(M, &p) != EC_OK)
		return session_fail(err, EC_EPARSE, 0, "",
			    "not a rigid transform (rotation not orthonormal with det +1 within 1e-6, or last row not 0 0 0 1)");
	*out = p;
	return EC_OK;
}

int session_viking_load(const char *dir, uint32_t n_frames, struct ec_session *out, struct session_error *err)
{
	session_err_begin(err, dir);
	if (!dir || !out || !err || n_frames == 0 || n_frames > EC_MAX_FRAMES)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL, or frame count not in 1..%d)", EC_MAX_FRAMES);
	struct ec_session *tmp = malloc(sizeof *tmp);
	if (!tmp)
		return session_fail(err, EC_ESYS, 0, "", "out of memory for the scratch session");
	int rc = EC_OK;
	for (uint32_t i = 0; i < n_frames && rc == EC_OK; i++) {
		static const char *const name[3] = {"calib.device_tracking", "calib.calib_obj_tracking",
						    "calib.left.extrinsics"};
		struct ec_pose T[3];
		for (int k = 0; k < 3 && rc == EC_OK; k++) {
			char path[sizeof err->file];
			if (snprintf(path, sizeof path, "%s/%s.%u.txt", dir, name[k], (unsigned)i) >= (int)sizeof path) {
				rc = session_fail(err, EC_EARG, 0, "", "directory name too long");
				break;
			}
			rc = session_read_mat4_txt(path, &T[k], err);
		}
		if (rc != EC_OK)
			break;
		/* H = inv(T_tracker_from_platemarker) * T_tracker_from_scopemarker */
		tmp->pair[i].H = ec_pose_compose(ec_pose_inverse(T[1]), T[0]);
		tmp->pair[i].E = T[2];
		tmp->pair[i].t_ns = (int64_t)i * 1000000000;
	}
	if (rc == EC_OK) {
		out->n = n_frames;
		memcpy(out->pair, tmp->pair, n_frames * sizeof tmp->pair[0]);
		session_err_begin(err, dir);
	}
	free(tmp);
	return rc;
}

/* --- truth JSON --- */

#define TRUTH_MAX_BYTES (1u << 20)
#define TRUTH_KEY "X_marker_from_camera"

int session_truth_read(const char *path, struct ec_pose *X, struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || !X || !err)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL path, pose or error)");
	char *buf = malloc(TRUTH_MAX_BYTES);
	if (!buf)
		return session_fail(err, EC_ESYS, 0, "", "out of memory");
	size_t len;
	struct json_error je;
	int rc = json_read_file(path, buf, TRUTH_MAX_BYTES, &len, &je);
	double M[16];
	if (rc == EC_OK)
		rc = json_get_mat4(buf, len, TRUTH_KEY, M, &je);
	free(buf);
	if (rc != EC_OK) {
		if (je.column)
			return session_fail(err, rc, je.line, je.key, "%s (column %u)", je.msg, (unsigned)je.column);
		return session_fail(err, rc, 0, je.key, "%s", je.msg);
	}
	struct ec_pose p;
	if (ec_pose_from_mat4(M, &p) != EC_OK)
		return session_fail(err, EC_EPARSE, 0, TRUTH_KEY,
			    "not a rigid transform (rotation not orthonormal with det +1 within 1e-6, or last row not 0 0 0 1)");
	*X = p;
	return EC_OK;
}

/* --- ETH hand_eye_calibration CSV --- */

static const char *const eth_col[8] = {"t", "x", "y", "z", "qx", "qy", "qz", "qw"};

static const char *const stream_col[8] = {"t", "x", "y", "z", "qw", "qx", "qy", "qz"};

/* The header of the project's stamped stream, blanks ignored. */
static int is_stream_header(const char *s, size_t len)
{
	static const char want[] = SESSION_STREAM_HEADER;
	size_t k = 0;
	for (size_t i = 0; i < len; i++) {
		if (is_blank(s[i]))
			continue;
		if (k >= sizeof want - 1 || s[i] != want[k])
			return 0;
		k++;
	}
	return k == sizeof want - 1;
}

static int stamped_read(const char *path, enum session_stream_format fmt, struct session_stamped_pose *out,
			uint32_t *line_of, size_t cap, size_t *n, struct session_error *err);

int session_eth_read(const char *path, struct session_stamped_pose *out, size_t cap, size_t *n,
		     struct session_error *err)
{
	return stamped_read(path, SESSION_STREAM_ETHZ, out, NULL, cap, n, err);
}

int session_stream_read(const char *path, enum session_stream_format fmt, struct session_stamped_pose *out,
			uint32_t *line_of, size_t cap, size_t *n, struct session_error *err)
{
	if (fmt != SESSION_STREAM_ENDOCAL && fmt != SESSION_STREAM_ETHZ) {
		session_err_begin(err, path);
		return session_fail(err, EC_EARG, 0, "", "unknown stream format %d", (int)fmt);
	}
	return stamped_read(path, fmt, out, line_of, cap, n, err);
}

static int stamped_read(const char *path, enum session_stream_format fmt, struct session_stamped_pose *out,
			uint32_t *line_of, size_t cap, size_t *n, struct session_error *err)
{
	const char *const *col = fmt == SESSION_STREAM_ETHZ ? eth_col : stream_col;
	int want_header = fmt == SESSION_STREAM_ENDOCAL;
	session_err_begin(err, path);
	if (!path || !out || !n || !err || cap == 0)
		return session_fail(err, EC_EARG, 0, "", "invalid argument (NULL, or capacity 0)");
	char *text;
	size_t len;
	int rc = slurp(path, &text, &len, err);
	if (rc != EC_OK)
		return rc;
	struct session_stamped_pose *tmp = malloc(cap * sizeof *tmp);
	uint32_t *ltmp = malloc(cap * sizeof *ltmp);
	if (!tmp || !ltmp) {
		free(text);
		free(tmp);
		free(ltmp);
		return session_fail(err, EC_ESYS, 0, "", "out of memory for %zu poses", cap);
	}
	size_t count = 0, pos = 0;
	uint32_t line = 0;
	char msg[160];
	while (pos < len && rc == EC_OK) {
		size_t a = pos;
		while (pos < len && text[pos] != '\n')
			pos++;
		size_t e = pos;
		if (pos < len)
			pos++;
		line++;
		if (e > a && text[e - 1] == '\r')
			e--;
		size_t k = a;
		while (k < e && is_blank(text[k]))
			k++;
		if (k == e)
			continue;   /* blank lines carry nothing */
		if (want_header) {
			want_header = 0;
			if (!is_stream_header(text + a, e - a)) {
				char shown[64];
				show(shown, sizeof shown, text + a, e - a);
				rc = session_fail(err, EC_EPARSE, line, "", "header '%s' is not '" SESSION_STREAM_HEADER "'", shown);
				break;
			}
			continue;
		}
		if (count >= cap) {
			rc = session_fail(err, EC_ECAPACITY, line, "", "more than %zu poses (the capacity given)", cap);
			break;
		}
		double v[8];
		int c = 0;
		size_t q = a;
		for (c = 0; c < 8 && rc == EC_OK; c++) {
			size_t b = q;
			while (q < e && text[q] != ',')
				q++;
			size_t fe = q;
			while (b < fe && is_blank(text[b]))
				b++;
			while (fe > b && is_blank(text[fe - 1]))
				fe--;
			if (parse_number(text + b, fe - b, &v[c], msg, sizeof msg)) {
				rc = session_fail(err, EC_EPARSE, line, col[c], "%s", msg);
				break;
			}
			if (q >= e) {
				c++;
				break;
			}
			q++;
			if (c == 7)
				rc = session_fail(err, EC_EPARSE, line, "", "extra field after '%s' (a line has 8 fields)", col[7]);
		}
		if (rc != EC_OK)
			break;
		if (c < 8) {
			rc = session_fail(err, EC_EPARSE, line, col[c], "missing field (line has %d of 8 fields)", c);
			break;
		}
		if (count && v[0] < tmp[count - 1].t_s) {
			rc = session_fail(err, EC_EPARSE, line, "t", "time goes backwards: %.17g s after %.17g s", v[0],
				  tmp[count - 1].t_s);
			break;
		}
		if (fabs(v[0]) >= SESSION_STREAM_MAX_T_S) {
			rc = session_fail(err, EC_EPARSE, line, "t", "time %.17g s out of range (|t| < %g)", v[0], SESSION_STREAM_MAX_T_S);
			break;
		}
		int eth = fmt == SESSION_STREAM_ETHZ;
		double qv[4] = {v[7], v[4], v[5], v[6]}, norm;   /* ethz: w last in the file */
		if (!eth)
			qv[0] = v[4], qv[1] = v[5], qv[2] = v[6], qv[3] = v[7];
		struct session_stamped_pose sp;
		if (read_quat(qv, &sp.T.q, &norm)) {
			rc = session_fail(err, EC_EPARSE, line, eth ? "qx" : "qw", "quaternion %s has norm %.9g, not 1 within %g",
				  eth ? "qx..qw" : "qw..qz", norm, SESSION_QUAT_NORM_TOL);
			break;
		}
		sp.t_s = v[0];
		double sc = eth ? 1e3 : 1.0;   /* ethz: m -> mm */
		sp.T.t = ec_v3(v[1] * sc, v[2] * sc, v[3] * sc);
		ltmp[count] = line;
		tmp[count++] = sp;
	}
	free(text);
	if (rc == EC_OK && count == 0)
		rc = session_fail(err, EC_EPARSE, 0, "", "no poses in the file");
	if (rc == EC_OK) {
		memcpy(out, tmp, count * sizeof *tmp);
		if (line_of)
			memcpy(line_of, ltmp, count * sizeof *ltmp);
		*n = count;
		session_err_begin(err, path);
	}
	free(tmp);
	free(ltmp);
	return rc;
}
