/*
 * json.h — endocal's JSON writer and reader (result files, `endocal calibrate --json`,
 * `--truth FILE`, the truth files of `endocal synth`), a thin layer over jansson
 * (docs/architecture.md: why jansson).
 *
 * Writer: a struct json_writer writes into a caller buffer or a FILE*. Calls nest
 * objects and arrays; the structure is checked (a value in an object needs a key, a
 * key is written once per object, closes match); json_finish encodes the document in
 * one go: strings escaped by jansson (", \, control characters as \uXXXX, UTF-8 kept as
 * it is; a string that is not valid UTF-8 is refused, EC_EARG), reals with %.17g
 * (integral ones get ".0"), integers exact, members in the order written. The first
 * error is sticky and on any error nothing is written. NaN or infinity is never
 * written: it is an error (EC_ENUMERIC).
 *
 *   struct json_writer w; char buf[4096];
 *   json_init_buf(&w, buf, sizeof buf);
 *   json_begin_object(&w);
 *   json_key(&w, "X"); json_mat4(&w, M);
 *   json_key(&w, "motions_used"); json_int(&w, 500);
 *   json_end_object(&w);
 *   int rc = json_finish(&w);   // EC_OK, buf NUL-terminated, w.len bytes
 *
 * Every json_writer must end with json_finish, which frees what the calls built.
 *
 * Reader: functions that take the whole document text, have jansson parse all of it
 * (strict RFC 8259; a key twice in one object is an error), check nesting depth <=
 * JSON_MAX_DEPTH, and return the value of one key of the top-level object. A key may be
 * a path "a.b.c" through nested objects. A syntax error names line and column (1-based,
 * the column in bytes) and jansson's reason; an error about a value (wrong type, wrong
 * shape, missing key) names the key, and the row or element (no column: the parsed
 * tree keeps no positions). Writer and reader allocate (jansson's nodes): used at
 * start-up, by the CLI and in the calibration worker, never in the daemon's loop.
 */
#ifndef ENDOCAL_JSON_H
#define ENDOCAL_JSON_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#define JSON_MAX_DEPTH 32

struct json_writer {
	char *buf;        /* NULL when writing to f */
	size_t cap;
	size_t len;       /* bytes written (buffer mode: excluding the NUL); 0 until json_finish */
	FILE *f;
	int status;       /* first error, EC_OK so far */
	int depth;        /* open containers */
	int indent;       /* spaces per level; 0: compact, one line */
	int done;         /* a top-level value is complete */
	void *root;       /* json_t *: the document being built (jansson, json.c only) */
	void *stack[JSON_MAX_DEPTH];   /* json_t *: the open containers, borrowed from root */
	void *key_iter;   /* the member whose key was written and awaits its value, or NULL */
};

/* Buffer mode: at most cap - 1 bytes and a NUL (cap >= 1). Overflow: EC_ECAPACITY. */
void json_init_buf(struct json_writer *w, char *buf, size_t cap);
/* FILE mode: a failed fwrite gives EC_ESYS. */
void json_init_file(struct json_writer *w, FILE *f);
/* Pretty-printing: indent spaces per level (0..8; default 0 = compact). */
void json_set_indent(struct json_writer *w, int indent);

/* Structure. Misuse (a value in an object without a key, a key outside an object, a
 * close that does not match, depth > JSON_MAX_DEPTH, a second top-level value) sets
 * EC_ESTATE. */
void json_begin_object(struct json_writer *w);
void json_end_object(struct json_writer *w);
void json_begin_array(struct json_writer *w);
void json_end_array(struct json_writer *w);
void json_key(struct json_writer *w, const char *key);

/* Values (json_put_string and json_put_null: jansson owns the names json_string and
 * json_null). json_number with a non-finite v sets EC_ENUMERIC (nothing is written). */
void json_put_string(struct json_writer *w, const char *s);
void json_number(struct json_writer *w, double v);
void json_int(struct json_writer *w, int64_t v);
void json_bool(struct json_writer *w, int v);
void json_put_null(struct json_writer *w);
/* n numbers as a flat array (EC_ENUMERIC if any is not finite). */
void json_number_array(struct json_writer *w, const double *v, size_t n);
/* 4x4 row-major matrix as [[r0],[r1],[r2],[r3]]. */
void json_mat4(struct json_writer *w, const double M[16]);

/* Key + value shorthands. */
void json_kv_number(struct json_writer *w, const char *key, double v);
void json_kv_int(struct json_writer *w, const char *key, int64_t v);
void json_kv_string(struct json_writer *w, const char *key, const char *s);
void json_kv_bool(struct json_writer *w, const char *key, int v);
void json_kv_mat4(struct json_writer *w, const char *key, const double M[16]);

/* Ends the document: EC_ESTATE if objects/arrays are still open or nothing was written,
 * otherwise the sticky status (EC_OK, EC_ECAPACITY, EC_ENUMERIC, EC_ESYS, EC_ESTATE).
 * FILE mode: writes a final newline and fflush()es. Buffer mode: buf stays
 * NUL-terminated at w->len in every case. */
int json_finish(struct json_writer *w);

/* --- reader --- */

struct json_error {
	uint32_t line, column;   /* 1-based place of the problem; 0 when not about a place */
	char key[96];            /* the key looked up, "" when the document itself is bad */
	char msg[160];
};

/* "line L, column C: key 'k': msg" (the parts that are set) into buf; returns buf. */
char *json_error_format(const struct json_error *err, char *buf, size_t cap);

/* Value of key in the top-level object of text[0..len).
 * Returns EC_OK; EC_EPARSE (syntax error anywhere, top level not an object, duplicate
 * key, value of the wrong type or shape, number out of double range); EC_ENOTFOUND (no
 * such key: err->key names it); EC_EARG (NULL argument). Out-parameters are untouched
 * unless EC_OK; err is filled on failure and cleared on success. */
int json_get_number(const char *text, size_t len, const char *key, double *out, struct json_error *err);
/* String value, unescaped to UTF-8 (\uXXXX incl. surrogate pairs), NUL-terminated;
 * longer than cap - 1 bytes: EC_ECAPACITY. */
int json_get_string(const char *text, size_t len, const char *key, char *out, size_t cap,
		    struct json_error *err);
/* 4x4 matrix, row-major: either [[4 numbers] x 4] or a flat array of 16 numbers. */
int json_get_mat4(const char *text, size_t len, const char *key, double M[16], struct json_error *err);
/* Flat array of numbers: up to cap values into out, count in *n; more: EC_ECAPACITY. */
int json_get_number_array(const char *text, size_t len, const char *key, double *out, size_t cap,
			  size_t *n, struct json_error *err);
/* Only validates the whole document (top level any value). EC_OK or EC_EPARSE. */
int json_validate(const char *text, size_t len, struct json_error *err);

/* Reads a whole file into buf (NUL-terminated, *len bytes). Returns EC_OK, EC_ENOTFOUND,
 * EC_ESYS (strerror in err->msg), EC_ECAPACITY (file larger than cap - 1 bytes),
 * EC_EARG. On failure *len is untouched and buf holds an empty string. */
int json_read_file(const char *path, char *buf, size_t cap, size_t *len, struct json_error *err);

#endif
