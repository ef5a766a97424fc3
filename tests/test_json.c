/* test_json.c — json.h over jansson: writer (escaping, round trip of doubles, every
 * structure error, nothing written on an error) and reader (keys, paths, 4x4 matrices;
 * the bad documents, each with jansson's reason at its line and byte column, or the key
 * and what is wrong with its value). */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/json.h"

static char buf[8192];

static void test_writer_round_trip(void **state)
{
	(void)state;
	const double M[16] = {0.1, -0.2, 1.0 / 3.0, 1e-300, 4, 5, 6, 7, 8, 9, -0.0, 11, 0, 0, 0, 1};
	const char *tricky = "q\"uote\\ back/slash\ttab\nnl\x01" "ctl \xc3\xa9 UTF-8";
	for (int indent = 0; indent <= 2; indent += 2) {
		struct json_writer w;
		json_init_buf(&w, buf, sizeof buf);
		json_set_indent(&w, indent);
		json_begin_object(&w);
		json_kv_mat4(&w, "X_marker_from_camera", M);
		json_kv_number(&w, "pi", M_PI);
		json_kv_number(&w, "tiny", 4.9406564584124654e-324);
		json_kv_int(&w, "big", INT64_MIN);
		json_kv_string(&w, "name", tricky);
		json_kv_bool(&w, "yes", 1);
		json_key(&w, "nothing");
		json_put_null(&w);
		json_key(&w, "timing_ms");
		json_begin_object(&w);
		json_kv_number(&w, "total", 12.5);
		json_key(&w, "empty");
		json_begin_array(&w);
		json_end_array(&w);
		json_end_object(&w);
		json_key(&w, "list");
		json_number_array(&w, M, 3);
		json_end_object(&w);
		assert_int_equal(json_finish(&w), EC_OK);
		assert_int_equal(strlen(buf), w.len);
		print_message("%s\n", buf);
		struct json_error err;
		assert_int_equal(json_validate(buf, w.len, &err), EC_OK);
		double R[16], v;
		assert_int_equal(json_get_mat4(buf, w.len, "X_marker_from_camera", R, &err), EC_OK);
		assert_memory_equal(R, M, sizeof M);   /* %.17g: bit for bit, -0 included */
		assert_int_equal(json_get_number(buf, w.len, "pi", &v, &err), EC_OK);
		assert_double_equal(v, M_PI, 0);
		assert_int_equal(json_get_number(buf, w.len, "tiny", &v, &err), EC_OK);
		assert_double_equal(v, 4.9406564584124654e-324, 0);
		assert_int_equal(json_get_number(buf, w.len, "timing_ms.total", &v, &err), EC_OK);
		assert_double_equal(v, 12.5, 0);
		char s[128];
		assert_int_equal(json_get_string(buf, w.len, "name", s, sizeof s, &err), EC_OK);
		assert_string_equal(s, tricky);
		double a[8];
		size_t n = 99;
		assert_int_equal(json_get_number_array(buf, w.len, "list", a, 8, &n, &err), EC_OK);
		assert_int_equal(n, 3);
		assert_double_equal(a[2], 1.0 / 3.0, 0);
		assert_int_equal(json_get_number_array(buf, w.len, "timing_ms.empty", a, 8, &n, &err), EC_OK);
		assert_int_equal(n, 0);
	}
}

static void test_writer_errors(void **state)
{
	(void)state;
	struct json_writer w;
	/* NaN is never written */
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_kv_number(&w, "ok", 1);
	json_kv_number(&w, "bad", NAN);
	json_kv_number(&w, "later", 2);
	json_end_object(&w);
	assert_int_equal(json_finish(&w), EC_ENUMERIC);
	assert_string_equal(buf, "");   /* on an error nothing is written */
	double M[16] = {0};
	M[5] = INFINITY;
	json_init_buf(&w, buf, sizeof buf);
	json_mat4(&w, M);
	assert_int_equal(json_finish(&w), EC_ENUMERIC);
	assert_string_equal(buf, "");
	/* buffer too small: stays NUL-terminated inside its capacity */
	char small[16];
	memset(small, 'x', sizeof small);
	json_init_buf(&w, small, 10);
	json_begin_object(&w);
	json_kv_string(&w, "key", "a long value");
	json_end_object(&w);
	assert_int_equal(json_finish(&w), EC_ECAPACITY);
	assert_true(strlen(small) < 10);
	assert_int_equal(small[10], 'x');   /* nothing beyond cap */
	/* misuse of the structure */
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_number(&w, 1);   /* value without a key */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_array(&w);
	json_key(&w, "k");   /* key in an array */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_array(&w);
	json_end_object(&w);   /* wrong close */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);   /* never closed */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_key(&w, "dangling");
	json_end_object(&w);   /* key without a value */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_number(&w, 1);
	json_number(&w, 2);   /* two top-level values */
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	assert_int_equal(json_finish(&w), EC_ESTATE);   /* nothing written */
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_kv_int(&w, "k", 1);
	json_kv_int(&w, "k", 2);   /* a key twice: the document would be refused on reading */
	json_end_object(&w);
	assert_int_equal(json_finish(&w), EC_ESTATE);
	json_init_buf(&w, buf, sizeof buf);
	json_begin_object(&w);
	json_kv_string(&w, "s", "bad \xff UTF-8");   /* not UTF-8: refused, not passed on */
	json_end_object(&w);
	assert_int_equal(json_finish(&w), EC_EARG);
	assert_string_equal(buf, "");
	json_init_buf(&w, buf, sizeof buf);
	for (int k = 0; k <= JSON_MAX_DEPTH; k++)
		json_begin_array(&w);
	assert_int_equal(json_finish(&w), EC_ESTATE);   /* too deep */
	json_init_buf(&w, NULL, 10);
	json_number(&w, 1);
	assert_int_equal(json_finish(&w), EC_EARG);
	json_init_buf(&w, buf, sizeof buf);
	json_set_indent(&w, 9);
	assert_int_equal(json_finish(&w), EC_EARG);
	assert_int_equal(json_finish(NULL), EC_EARG);
	/* FILE mode */
	FILE *f = tmpfile();
	assert_non_null(f);
	json_init_file(&w, f);
	json_begin_object(&w);
	json_kv_int(&w, "motions_used", 500);
	json_end_object(&w);
	assert_int_equal(json_finish(&w), EC_OK);
	rewind(f);
	size_t n = fread(buf, 1, sizeof buf - 1, f);
	buf[n] = 0;
	assert_string_equal(buf, "{\"motions_used\":500}\n");
	fclose(f);
	f = fopen("/dev/full", "w");
	if (f) {
		setvbuf(f, NULL, _IONBF, 0);
		json_init_file(&w, f);
		json_begin_object(&w);
		json_end_object(&w);
		assert_int_equal(json_finish(&w), EC_ESYS);
		fclose(f);
	}
}

struct bad_doc {
	const char *text;
	const char *key;
	int rc;
	uint32_t line, column;
	const char *msg_part;
};

static void test_reader_errors(void **state)
{
	(void)state;
	/* syntax errors: jansson's reason, placed at the start of the token it stopped on
	 * (line, column in bytes); errors about a value: the key and what, no place */
	static const struct bad_doc bad[] = {
		{"{\"a\": 1,\n \"b\": 2\n \"c\": 3}", "a", EC_EPARSE, 3, 2, "'}' expected near '\"c\"'"},
		{"{\"a\": 1} x", "a", EC_EPARSE, 1, 10, "end of file expected"},
		{"{\"a\": 1, \"a\": 2}", "a", EC_EPARSE, 1, 10, "duplicate object key"},
		{"{\"a\": 1}", "b", EC_ENOTFOUND, 0, 0, "no such key"},
		{"{\"a\": {\"b\": 1}}", "a.c", EC_ENOTFOUND, 0, 0, "no such key"},
		{"{\"a\": 1}", "a.b", EC_EPARSE, 0, 0, "'a' is a number, not an object"},
		{"{\"a\": \"1\"}", "a", EC_EPARSE, 0, 0, "a string, expected a number"},
		{"{\"a\": NaN}", "a", EC_EPARSE, 1, 7, "invalid token near 'NaN'"},
		{"{\"a\": 1e999}", "a", EC_EPARSE, 1, 7, "real number overflow"},
		{"{\"a\": 01}", "a", EC_EPARSE, 1, 7, "invalid token near '0'"},
		{"{\"a\": 1.}", "a", EC_EPARSE, 1, 7, "invalid token near '1.'"},
		{"{\"a\": -}", "a", EC_EPARSE, 1, 7, "invalid token near '-'"},
		{"{\"a\": \"x\\q\"}", "a", EC_EPARSE, 1, 7, "invalid escape"},
		{"{\"a\": \"\\udc00\"}", "a", EC_EPARSE, 1, 7, "invalid Unicode '\\uDC00'"},
		{"{\"a\": \"\\ud800x\"}", "a", EC_EPARSE, 1, 7, "invalid Unicode '\\uD800'"},
		{"{\"a\": \"abc", "a", EC_EPARSE, 1, 7, "premature end of input"},
		{"{\"a\": \"a\tb\"}", "a", EC_EPARSE, 1, 7, "control character 0x9"},
		{"{\"a\": [1, 2", "a", EC_EPARSE, 1, 12, "']' expected near end of file"},
		{"{\"a\" 1}", "a", EC_EPARSE, 1, 6, "':' expected"},
		{"{1: 2}", "a", EC_EPARSE, 1, 2, "string or '}' expected"},
		{"[1, 2]", "a", EC_EPARSE, 0, 0, "an array, not an object"},
		{"", "a", EC_EPARSE, 1, 1, "unexpected token near end of file"},
		{"{\"a\": tru}", "a", EC_EPARSE, 1, 7, "invalid token near 'tru'"},
		{"{\"a\":\n  [1,\n   2,, 3]}", "a", EC_EPARSE, 3, 6, "unexpected token near ','"},
		{"{\"\xc3\xa9\": x}", "a", EC_EPARSE, 1, 8, "invalid token near 'x'"},   /* column in bytes */
		{"{\"m\": [[1,0,0,0],[0,1,0,0],[0,0,1,0]]}", "m", EC_EPARSE, 0, 0, "3 rows"},
		{"{\"m\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1],[0,0,0,1]]}", "m", EC_EPARSE, 0, 0, "more than 4 rows"},
		{"{\"m\": [[1,0,0,0],[0,1,0,0,5],[0,0,1,0],[0,0,0,1]]}", "m", EC_EPARSE, 0, 0, "more than 4"},
		{"{\"m\": [[1,0,0,0],[0,1,0],[0,0,1,0],[0,0,0,1]]}", "m", EC_EPARSE, 0, 0, "row 1 has 3"},
		{"{\"m\": [[1,0,0,0],[0,\"1\",0,0],[0,0,1,0],[0,0,0,1]]}", "m", EC_EPARSE, 0, 0, "row 1: element 1 is a string"},
		{"{\"m\": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0]}", "m", EC_EPARSE, 0, 0, "15 numbers"},
		{"{\"m\": [[1,0,0,0], 5]}", "m", EC_EPARSE, 0, 0, "row 1 is a number"},
		{"{\"m\": {\"a\": 1}}", "m", EC_EPARSE, 0, 0, "an object, expected a 4x4"},
	};
	char fmt[512];
	for (unsigned k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		struct json_error err;
		double v = 7, M[16];
		memset(M, 0x5a, sizeof M);
		size_t len = strlen(bad[k].text);
		int rc = bad[k].key[0] == 'm' ? json_get_mat4(bad[k].text, len, bad[k].key, M, &err)
					       : json_get_number(bad[k].text, len, bad[k].key, &v, &err);
		print_message("case %2u: %s\n", k, json_error_format(&err, fmt, sizeof fmt));
		assert_int_equal(rc, bad[k].rc);
		assert_int_equal(err.line, bad[k].line);
		assert_int_equal(err.column, bad[k].column);
		assert_string_equal(err.key, bad[k].key);
		assert_non_null(strstr(err.msg, bad[k].msg_part));
		assert_double_equal(v, 7, 0);   /* untouched */
		assert_int_equal(((unsigned char *)M)[0], 0x5a);
	}
	/* nesting beyond the limit */
	char deep[200];
	struct json_error err;
	for (int levels = JSON_MAX_DEPTH; levels <= JSON_MAX_DEPTH + 1; levels++) {
		strcpy(deep, "{\"a\":");   /* the object, then levels - 1 arrays */
		for (int k = 1; k < levels; k++)
			strcat(deep, "[");
		for (int k = 1; k < levels; k++)
			strcat(deep, "]");
		strcat(deep, "}");
		int rc = json_validate(deep, strlen(deep), &err);
		assert_int_equal(rc, levels <= JSON_MAX_DEPTH ? EC_OK : EC_EPARSE);
	}
	assert_non_null(strstr(err.msg, "nesting"));
	deep[strlen(deep) - 1] = 0;   /* and unterminated: a syntax error at the end */
	assert_int_equal(json_validate(deep, strlen(deep), &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "end of file"));
	/* wrong types and capacities of the other getters */
	const char *doc = "{\"s\": \"hello\", \"n\": 3, \"arr\": [1, 2, 3], \"mixed\": [1, true]}";
	char s[6];
	double a[2];
	size_t n = 42;
	assert_int_equal(json_get_string(doc, strlen(doc), "n", s, sizeof s, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "a number, expected a string"));
	assert_int_equal(json_get_string(doc, strlen(doc), "s", s, 5, &err), EC_ECAPACITY);
	assert_int_equal(json_get_string(doc, strlen(doc), "s", s, 6, &err), EC_OK);
	assert_string_equal(s, "hello");
	assert_int_equal(json_get_number_array(doc, strlen(doc), "arr", a, 2, &n, &err), EC_ECAPACITY);
	assert_int_equal(n, 42);
	assert_int_equal(json_get_number_array(doc, strlen(doc), "mixed", a, 2, &n, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "element 1 is a boolean"));
	assert_int_equal(json_get_number_array(doc, strlen(doc), "s", a, 2, &n, &err), EC_EPARSE);
	assert_int_equal(n, 42);
	/* arguments */
	double v;
	assert_int_equal(json_get_number(NULL, 0, "a", &v, &err), EC_EARG);
	assert_int_equal(json_get_number(doc, strlen(doc), "", &v, &err), EC_EARG);
	assert_int_equal(json_get_number(doc, strlen(doc), "n", NULL, &err), EC_EARG);
	/* success clears the error */
	assert_int_equal(json_get_number(doc, strlen(doc), "n", &v, &err), EC_OK);
	assert_string_equal(err.msg, "");
	assert_int_equal(err.line, 0);
	/* not NUL-terminated input: only len bytes are read */
	const char trunc[] = {'{', '"', 'n', '"', ':', '5', '}', 'X', 'X'};
	assert_int_equal(json_get_number(trunc, 7, "n", &v, &err), EC_OK);
	assert_double_equal(v, 5, 0);
	/* the surrogate pair and \u escapes decode to UTF-8 */
	const char *u = "{\"u\": \"\\u00e9\\ud83d\\ude00\\/\"}";
	char out[16];
	assert_int_equal(json_get_string(u, strlen(u), "u", out, sizeof out, &err), EC_OK);
	assert_string_equal(out, "\xc3\xa9\xf0\x9f\x98\x80/");
}

static void test_read_file(void **state)
{
	(void)state;
	char path[] = "/tmp/test_json.XXXXXX";
	int fd = mkstemp(path);
	assert_true(fd >= 0);
	const char *doc = "{\"X_marker_from_camera\": [1,0,0,10, 0,1,0,20, 0,0,1,30, 0,0,0,1]}\n";
	assert_int_equal(write(fd, doc, strlen(doc)), (ssize_t)strlen(doc));
	close(fd);
	char b[128];
	size_t len = 0;
	struct json_error err;
	assert_int_equal(json_read_file(path, b, sizeof b, &len, &err), EC_OK);
	assert_int_equal(len, strlen(doc));
	double M[16];
	assert_int_equal(json_get_mat4(b, len, "X_marker_from_camera", M, &err), EC_OK);
	assert_double_equal(M[7], 20, 0);
	size_t len2 = 99;
	assert_int_equal(json_read_file(path, b, 20, &len2, &err), EC_ECAPACITY);
	assert_int_equal(len2, 99);
	assert_int_equal(json_read_file(path, b, strlen(doc) + 1, &len2, &err), EC_OK);   /* exactly fits */
	unlink(path);
	assert_int_equal(json_read_file(path, b, sizeof b, &len2, &err), EC_ENOTFOUND);
	assert_non_null(strstr(err.msg, path));
	assert_int_equal(json_read_file("/tmp", b, sizeof b, &len2, &err), EC_ESYS);
	assert_int_equal(json_read_file(NULL, b, sizeof b, &len2, &err), EC_EARG);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_writer_round_trip),
		cmocka_unit_test(test_writer_errors),
		cmocka_unit_test(test_reader_errors),
		cmocka_unit_test(test_read_file),
	};
	return cmocka_run_group_tests_name("json", tests, NULL, NULL);
}
