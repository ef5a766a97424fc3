/*
 * json.c — json.h over jansson (Debian's libjansson, docs/architecture.md says why):
 * jansson parses (RFC 8259, duplicate keys rejected) and encodes (escaping, %.17g
 * reals); this file keeps what endocal adds around it: the streaming writer API with its
 * structure checks, typed lookups of dotted keys with shape checks (4x4 matrices), the
 * nesting limit, and errors in endocal's form (line, column in bytes, key, message).
 *
 * Writer: each call adds to a jansson tree (a stack of the open containers and, in an
 * object, the member whose key came last and waits for its value); json_finish checks
 * the structure, encodes the tree once into the buffer or the FILE and frees it. On any
 * error nothing is written. Reader: every lookup parses the whole document (so a
 * damaged file is never half-believed), walks the dotted key, checks the type, frees.
 * Both allocate (jansson's nodes): start-up, CLI and the calibration worker only, never
 * the daemon's loop.
 */
#include "endocal/json.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#include "endocal/ec.h"

/* ------------------------------------------------------------------ writer */

static void fail_w(struct json_writer *w, int code)
{
	if (w->status == EC_OK)
		w->status = code;
}

void json_init_buf(struct json_writer *w, char *buf, size_t cap)
{
	memset(w, 0, sizeof *w);
	w->buf = buf;
	w->cap = cap;
	if (!buf || !cap)
		w->status = EC_EARG;
	else
		buf[0] = 0;
}

void json_init_file(struct json_writer *w, FILE *f)
{
	memset(w, 0, sizeof *w);
	w->f = f;
	if (!f)
		w->status = EC_EARG;
}

void json_set_indent(struct json_writer *w, int indent)
{
	if (indent < 0 || indent > 8) {
		fail_w(w, EC_EARG);
		return;
	}
	w->indent = indent;
}

/* Places v (a new reference, may be NULL when jansson refused to make it) where the
 * structure says: the top level, the end of the open array, or the member of the key. */
static void add(struct json_writer *w, json_t *v, int code_if_null)
{
	if (w->status != EC_OK) {
		json_decref(v);
		return;
	}
	if (!v) {
		fail_w(w, code_if_null);
		return;
	}
	if (w->depth == 0) {
		if (w->done) {   /* a second top-level value */
			json_decref(v);
			fail_w(w, EC_ESTATE);
			return;
		}
		w->root = v;
		w->done = 1;
		return;
	}
	json_t *top = w->stack[w->depth - 1];
	if (json_is_array(top)) {
		if (json_array_append_new(top, v) != 0)
			fail_w(w, EC_ESYS);
		return;
	}
	if (!w->key_iter) {   /* a value in an object without a key */
		json_decref(v);
		fail_w(w, EC_ESTATE);
		return;
	}
	if (json_object_iter_set_new(top, w->key_iter, v) != 0)
		fail_w(w, EC_ESYS);
	w->key_iter = NULL;
}

static void begin(struct json_writer *w, int is_object)
{
	if (w->status != EC_OK)
		return;
	if (w->depth >= JSON_MAX_DEPTH) {
		fail_w(w, EC_ESTATE);
		return;
	}
	json_t *c = is_object ? json_object() : json_array();
	add(w, json_incref(c), EC_ESYS);   /* the parent (or root) holds one reference ... */
	if (w->status != EC_OK) {
		json_decref(c);
		return;
	}
	w->stack[w->depth++] = c;   /* ... the stack borrows the other until the close */
	json_decref(c);
	w->done = 0;
}

static void end(struct json_writer *w, int is_object)
{
	if (w->status != EC_OK)
		return;
	if (w->depth == 0 || (json_is_object((json_t *)w->stack[w->depth - 1]) != is_object) || w->key_iter) {
		fail_w(w, EC_ESTATE);   /* nothing open, the wrong close, or a key without value */
		return;
	}
	w->depth--;
	if (w->depth == 0)
		w->done = 1;
}

void json_begin_object(struct json_writer *w) { begin(w, 1); }
void json_end_object(struct json_writer *w) { end(w, 1); }
void json_begin_array(struct json_writer *w) { begin(w, 0); }
void json_end_array(struct json_writer *w) { end(w, 0); }

void json_key(struct json_writer *w, const char *key)
{
	if (w->status != EC_OK)
		return;
	if (!key) {
		fail_w(w, EC_EARG);
		return;
	}
	json_t *top = w->depth ? w->stack[w->depth - 1] : NULL;
	/* outside an object, a key after a key, or a key written twice */
	if (!json_is_object(top) || w->key_iter || json_object_get(top, key)) {
		fail_w(w, EC_ESTATE);
		return;
	}
	/* the member exists from now on (null) and gets its value from the next call */
	if (json_object_set_new(top, key, json_null()) != 0) {
		fail_w(w, EC_EARG);   /* jansson refuses keys that are not UTF-8 */
		return;
	}
	w->key_iter = json_object_iter_at(top, key);
}

/* a string that is not UTF-8 is refused by jansson: the caller's data, EC_EARG */
void json_put_string(struct json_writer *w, const char *s) { add(w, s ? json_string(s) : NULL, EC_EARG); }

void json_number(struct json_writer *w, double v)
{
	add(w, isfinite(v) ? json_real(v) : NULL, isfinite(v) ? EC_ESYS : EC_ENUMERIC);
}

void json_int(struct json_writer *w, int64_t v) { add(w, json_integer((json_int_t)v), EC_ESYS); }
void json_bool(struct json_writer *w, int v) { add(w, json_boolean(v), EC_ESYS); }
void json_put_null(struct json_writer *w) { add(w, json_null(), EC_ESYS); }

void json_number_array(struct json_writer *w, const double *v, size_t n)
{
	for (size_t k = 0; k < n; k++)
		if (!isfinite(v[k])) {
			fail_w(w, EC_ENUMERIC);
			return;
		}
	json_begin_array(w);
	for (size_t k = 0; k < n; k++)
		json_number(w, v[k]);
	json_end_array(w);
}

void json_mat4(struct json_writer *w, const double M[16])
{
	for (int k = 0; k < 16; k++)
		if (!isfinite(M[k])) {
			fail_w(w, EC_ENUMERIC);
			return;
		}
	json_begin_array(w);
	for (int r = 0; r < 4; r++)
		json_number_array(w, M + 4 * r, 4);
	json_end_array(w);
}

void json_kv_number(struct json_writer *w, const char *key, double v)
{
	json_key(w, key);
	json_number(w, v);
}

void json_kv_int(struct json_writer *w, const char *key, int64_t v)
{
	json_key(w, key);
	json_int(w, v);
}

void json_kv_string(struct json_writer *w, const char *key, const char *s)
{
	json_key(w, key);
	json_put_string(w, s);
}

void json_kv_bool(struct json_writer *w, const char *key, int v)
{
	json_key(w, key);
	json_bool(w, v);
}

void json_kv_mat4(struct json_writer *w, const char *key, const double M[16])
{
	json_key(w, key);
	json_mat4(w, M);
}

int json_finish(struct json_writer *w)
{
	if (!w)
		return EC_EARG;
	if (w->status == EC_OK && (w->depth != 0 || !w->done))
		w->status = EC_ESTATE;   /* still open, or nothing written */
	size_t flags = JSON_ENCODE_ANY | JSON_REAL_PRECISION(17) | (w->indent ? JSON_INDENT(w->indent) : JSON_COMPACT);
	if (w->status == EC_OK && w->buf) {
		size_t need = json_dumpb(w->root, NULL, 0, flags);
		if (need == 0 || need >= w->cap) {   /* room for the NUL too */
			w->status = need == 0 ? EC_ESYS : EC_ECAPACITY;
		} else {
			json_dumpb(w->root, w->buf, need, flags);
			w->buf[need] = 0;
			w->len = need;
		}
	} else if (w->status == EC_OK) {
		if (json_dumpf(w->root, w->f, flags) != 0 || fputc('\n', w->f) == EOF || fflush(w->f) != 0)
			w->status = EC_ESYS;
		else
			w->len = json_dumpb(w->root, NULL, 0, flags) + 1;
	}
	json_decref(w->root);
	w->root = NULL;
	w->depth = 0;
	w->key_iter = NULL;
	return w->status;
}

/* ------------------------------------------------------------------ reader */

static void copy_str(char *dst, size_t cap, const char *src)
{
	size_t n = src ? strlen(src) : 0;
	if (n >= cap)
		n = cap - 1;
	if (n)
		memcpy(dst, src, n);
	dst[n] = 0;
}

static void err_clear(struct json_error *err, const char *key)
{
	if (!err)
		return;
	memset(err, 0, sizeof *err);
	copy_str(err->key, sizeof err->key, key);
}

static int fail_r(struct json_error *e, const char *key, int code, const char *fmt, ...)
	__attribute__((format(printf, 4, 5)));
static int fail_r(struct json_error *e, const char *key, int code, const char *fmt, ...)
{
	if (!e)
		return code;
	copy_str(e->key, sizeof e->key, key);
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(e->msg, sizeof e->msg, fmt, ap);
	va_end(ap);
	return code;
}

/* jansson reports the line and the byte offset of the place it stopped; the column is
 * counted in bytes from that line's start, as json.h promises */
static void place(struct json_error *e, const char *text, size_t len, const json_error_t *je)
{
	if (!e || je->line < 1)
		return;
	size_t at = je->position > 0 ? (size_t)je->position : 0, bol = 0;
	if (at > len)
		at = len;
	/* jansson stops after the token it names ("... near 'tok'"): point at its start */
	const char *near = strstr(je->text, " near '");
	if (near) {
		const char *tok = near + 7, *q = strrchr(tok, '\'');
		size_t n = q && q > tok ? (size_t)(q - tok) : 0;
		if (n && n <= at && !memcmp(text + at - n, tok, n))
			at -= n;
	}
	for (size_t k = 0; k < at; k++)
		if (text[k] == '\n')
			bol = k + 1;
	e->line = (uint32_t)je->line;
	e->column = (uint32_t)(at - bol + 1);
}

/* 1 when containers nest more than limit deep below and including v */
static int deeper_than(const json_t *v, int limit)
{
	if (!json_is_array(v) && !json_is_object(v))
		return 0;
	if (limit <= 0)
		return 1;
	if (json_is_array(v)) {
		for (size_t k = 0; k < json_array_size(v); k++)
			if (deeper_than(json_array_get(v, k), limit - 1))
				return 1;
	} else if (json_is_object(v)) {
		const char *k;
		json_t *m;
		json_object_foreach((json_t *)v, k, m)
			if (deeper_than(m, limit - 1))
				return 1;
	}
	return 0;
}

/* The whole document, parsed and checked; NULL with the error filled. */
static json_t *load(const char *text, size_t len, const char *key, struct json_error *err, int *rc)
{
	json_error_t je;
	json_t *root = json_loadb(text, len, JSON_REJECT_DUPLICATES | JSON_DECODE_ANY, &je);
	if (!root) {
		place(err, text, len, &je);
		*rc = fail_r(err, key, EC_EPARSE, "%s", je.text);
		return NULL;
	}
	/* containers nest JSON_MAX_DEPTH deep at most (a container is one level) */
	if (deeper_than(root, JSON_MAX_DEPTH)) {
		json_decref(root);
		*rc = fail_r(err, key, EC_EPARSE, "nesting deeper than %d levels", JSON_MAX_DEPTH);
		return NULL;
	}
	*rc = EC_OK;
	return root;
}

int json_validate(const char *text, size_t len, struct json_error *err)
{
	err_clear(err, "");
	if (!text)
		return EC_EARG;
	int rc;
	json_decref(load(text, len, "", err, &rc));
	return rc;
}

static const char *type_name(const json_t *v)
{
	switch (json_typeof(v)) {
	case JSON_OBJECT: return "an object";
	case JSON_ARRAY: return "an array";
	case JSON_STRING: return "a string";
	case JSON_INTEGER:
	case JSON_REAL: return "a number";
	case JSON_TRUE:
	case JSON_FALSE: return "a boolean";
	default: return "null";
	}
}

/* The value at the dotted key (borrowed from root), or NULL with the error. */
static const json_t *find(const json_t *root, const char *key, struct json_error *err, int *rc)
{
	if (!json_is_object(root)) {
		*rc = fail_r(err, key, EC_EPARSE, "the document is %s, not an object", type_name(root));
		return NULL;
	}
	const json_t *v = root;
	char part[96];
	for (const char *p = key;;) {
		const char *dot = strchr(p, '.');
		size_t n = dot ? (size_t)(dot - p) : strlen(p);
		if (n == 0 || n >= sizeof part) {
			*rc = fail_r(err, key, EC_EARG, "empty or too long part in the key");
			return NULL;
		}
		memcpy(part, p, n);
		part[n] = 0;
		if (!json_is_object(v)) {
			*rc = fail_r(err, key, EC_EPARSE, "'%.*s' is %s, not an object", (int)(p - key - 1), key,
				     type_name(v));
			return NULL;
		}
		v = json_object_get(v, part);
		if (!v) {
			*rc = fail_r(err, key, EC_ENOTFOUND, "no such key");
			return NULL;
		}
		if (!dot)
			break;
		p = dot + 1;
	}
	*rc = EC_OK;
	return v;
}

/* load + find for the getters: root to decref, value borrowed from it */
static const json_t *lookup(const char *text, size_t len, const char *key, struct json_error *err, json_t **root,
			    int *rc)
{
	err_clear(err, key);
	*root = NULL;
	if (!text || !key || !*key) {
		*rc = EC_EARG;
		return NULL;
	}
	*root = load(text, len, key, err, rc);
	return *root ? find(*root, key, err, rc) : NULL;
}

int json_get_number(const char *text, size_t len, const char *key, double *out, struct json_error *err)
{
	if (!out)
		return EC_EARG;
	json_t *root;
	int rc;
	const json_t *v = lookup(text, len, key, err, &root, &rc);
	if (v && !json_is_number(v))
		rc = fail_r(err, key, EC_EPARSE, "the value is %s, expected a number", type_name(v));
	else if (v)
		*out = json_number_value(v);
	json_decref(root);
	return rc;
}

int json_get_string(const char *text, size_t len, const char *key, char *out, size_t cap, struct json_error *err)
{
	if (!out || !cap)
		return EC_EARG;
	json_t *root;
	int rc;
	const json_t *v = lookup(text, len, key, err, &root, &rc);
	if (v && !json_is_string(v)) {
		rc = fail_r(err, key, EC_EPARSE, "the value is %s, expected a string", type_name(v));
	} else if (v && json_string_length(v) >= cap) {
		rc = fail_r(err, key, EC_ECAPACITY, "string of %zu bytes, at most %zu fit", json_string_length(v), cap - 1);
	} else if (v) {
		memcpy(out, json_string_value(v), json_string_length(v) + 1);
	}
	json_decref(root);
	return rc;
}

/* n numbers of array a into v (cap), "element k is ..." when one is not a number */
static int numbers(const json_t *a, double *v, size_t cap, const char *what, const char *key, struct json_error *err)
{
	size_t n = json_array_size(a);
	if (n > cap)
		return fail_r(err, key, EC_ECAPACITY, "%s has %zu elements, at most %zu fit", what, n, cap);
	for (size_t k = 0; k < n; k++) {
		const json_t *e = json_array_get(a, k);
		if (!json_is_number(e))
			return fail_r(err, key, EC_EPARSE, "%s: element %zu is %s, expected a number", what, k, type_name(e));
		v[k] = json_number_value(e);
	}
	return EC_OK;
}

int json_get_number_array(const char *text, size_t len, const char *key, double *out, size_t cap, size_t *n,
			  struct json_error *err)
{
	if (!out || !n)
		return EC_EARG;
	json_t *root;
	int rc;
	const json_t *v = lookup(text, len, key, err, &root, &rc);
	double *tmp = v && json_is_array(v) ? malloc((json_array_size(v) + 1) * sizeof *tmp) : NULL;
	if (v && !json_is_array(v))
		rc = fail_r(err, key, EC_EPARSE, "the value is %s, expected an array of numbers", type_name(v));
	else if (v && !tmp)
		rc = fail_r(err, key, EC_ESYS, "out of memory");
	else if (v && (rc = numbers(v, tmp, cap, "the array", key, err)) == EC_OK) {
		/* copied only now: out is untouched unless the whole array is good */
		memcpy(out, tmp, json_array_size(v) * sizeof *tmp);
		*n = json_array_size(v);
	}
	free(tmp);
	json_decref(root);
	return rc;
}

int json_get_mat4(const char *text, size_t len, const char *key, double M[16], struct json_error *err)
{
	if (!M)
		return EC_EARG;
	json_t *root;
	int rc;
	const json_t *v = lookup(text, len, key, err, &root, &rc);
	double tmp[16];
	if (!v)
		goto out;
	if (!json_is_array(v)) {
		rc = fail_r(err, key, EC_EPARSE, "the value is %s, expected a 4x4 matrix", type_name(v));
		goto out;
	}
	size_t rows = json_array_size(v);
	if (rows > 0 && !json_is_array(json_array_get(v, 0))) {
		/* flat: 16 numbers */
		if (rows != 16) {
			rc = fail_r(err, key, EC_EPARSE, "flat matrix has %zu numbers, expected 16", rows);
			goto out;
		}
		rc = numbers(v, tmp, 16, "the matrix", key, err);
		goto out;
	}
	for (size_t r = 0; r < rows; r++)
		if (!json_is_array(json_array_get(v, r))) {
			rc = fail_r(err, key, EC_EPARSE, "row %zu is %s, expected 4 numbers", r,
				    type_name(json_array_get(v, r)));
			goto out;
		}
	if (rows != 4) {
		rc = fail_r(err, key, EC_EPARSE, "matrix has %zu rows, expected 4%s", rows, rows > 4 ? " (more than 4 rows)" : "");
		goto out;
	}
	for (size_t r = 0; r < 4; r++) {
		const json_t *row = json_array_get(v, r);
		char what[32];
		snprintf(what, sizeof what, "row %zu", r);
		if (json_array_size(row) != 4) {
			rc = fail_r(err, key, EC_EPARSE, "row %zu has %zu numbers, expected 4%s", r, json_array_size(row),
				    json_array_size(row) > 4 ? " (more than 4)" : "");
			goto out;
		}
		if ((rc = numbers(row, tmp + 4 * r, 4, what, key, err)) != EC_OK)
			goto out;
	}
out:
	if (rc == EC_OK)
		memcpy(M, tmp, sizeof tmp);
	json_decref(root);
	return rc;
}

char *json_error_format(const struct json_error *err, char *buf, size_t cap)
{
	char place_txt[48] = "", key_txt[sizeof err->key + 12] = "";
	if (err && err->line)
		snprintf(place_txt, sizeof place_txt, "line %u, column %u: ", (unsigned)err->line, (unsigned)err->column);
	if (err && err->key[0])
		snprintf(key_txt, sizeof key_txt, "key '%s': ", err->key);
	if (buf && cap)
		snprintf(buf, cap, "%s%s%s", place_txt, key_txt, err ? err->msg : "");
	return buf;
}

int json_read_file(const char *path, char *buf, size_t cap, size_t *len, struct json_error *err)
{
	err_clear(err, "");
	if (!path || !buf || cap < 1 || !len)
		return EC_EARG;
	FILE *f = fopen(path, "rb");
	if (!f) {
		int e = errno;
		if (err)
			snprintf(err->msg, sizeof err->msg, "cannot open %s: %s", path, strerror(e));
		return e == ENOENT ? EC_ENOTFOUND : EC_ESYS;
	}
	size_t n = fread(buf, 1, cap - 1, f);
	int rc = EC_OK;
	if (ferror(f)) {
		if (err)
			snprintf(err->msg, sizeof err->msg, "cannot read %s: %s", path, strerror(errno));
		rc = EC_ESYS;
	} else if (n == cap - 1 && fgetc(f) != EOF) {
		if (err)
			snprintf(err->msg, sizeof err->msg, "%s is larger than %zu bytes", path, cap - 1);
		rc = EC_ECAPACITY;
	}
	fclose(f);
	buf[rc == EC_OK ? n : 0] = 0;
	if (rc == EC_OK)
		*len = n;
	return rc;
}
