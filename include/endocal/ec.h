/*
 * ec.h — the one status enum of endocal.
 *
 * Every function that can fail returns an int: 0 (EC_OK) on success, a negative
 * enum ec_status on failure, and a positive value only where its header says it
 * is a count. Out-parameters are left untouched when a call fails.
 *
 * The classes are kept apart on purpose (libserialport, ndicapi):
 *   EC_EARG      the caller broke a precondition (NULL, out of range): a bug upstream
 *   EC_ESYS      the OS said no; errno is kept by the caller that saw it
 *   EC_EPROTO    bytes on a wire that break the framing or the CRC
 *   EC_EDEVICE   the device answered with its own error (NDI ERRORxx: the code is
 *                kept in a separate field, see ndi_proto.h)
 *   EC_ENUMERIC  degenerate data: parallel axes, no real root, NaN in or out
 *   EC_ECAPACITY more input than the compile-time capacity allows
 *   EC_EPARSE    malformed input text (CSV, JSON, config): the parser says where
 *   EC_ETIMEOUT  an answer did not come in time
 *   EC_ESTATE    the call is not valid in the object's current state
 *   EC_ENOTFOUND a named thing does not exist (file, key, tool)
 *   EC_EAGAIN    nothing to do yet; call again when the fd is readable
 *   EC_EQUALITY  a result that was computed but falls short of the acceptance limits
 *                (accept.h): numerically fine, not good enough to be used
 */
#ifndef ENDOCAL_EC_H
#define ENDOCAL_EC_H

enum ec_status {
	EC_OK = 0,
	EC_EARG = -1,
	EC_ESYS = -2,
	EC_EPROTO = -3,
	EC_EDEVICE = -4,
	EC_ENUMERIC = -5,
	EC_ECAPACITY = -6,
	EC_EPARSE = -7,
	EC_ETIMEOUT = -8,
	EC_ESTATE = -9,
	EC_ENOTFOUND = -10,
	EC_EAGAIN = -11,
	EC_EQUALITY = -12,
};

/* The sentence a user reads for a status code; never NULL (unknown codes included). */
const char *ec_strerror(int status);

/* The enum's name ("EC_EPROTO") for logs and JSON; never NULL. */
const char *ec_name(int status);

#endif
