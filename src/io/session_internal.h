/* session_internal.h — what the session readers of src/io share (session_csv.c,
 * session_lcmlog.c); not part of the public API. */
#ifndef ENDOCAL_SESSION_INTERNAL_H
#define ENDOCAL_SESSION_INTERNAL_H

#include "endocal/session_io.h"

/* Fills *err (when not NULL) with line, field ("" for NULL) and the printf-style message;
 * returns code, so that a reader can `return session_fail(err, EC_EPARSE, ...)`. */
int session_fail(struct session_error *err, int code, uint32_t line, const char *field, const char *fmt, ...)
	__attribute__((format(printf, 5, 6)));

/* Zeroes *err (when not NULL) and names the file. */
void session_err_begin(struct session_error *err, const char *file);

#endif
