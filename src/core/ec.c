/* ec.c — sentences and names for enum ec_status (see ec.h). */
#include "endocal/ec.h"

static const struct {
	int code;
	const char *name;
	const char *text;
} table[] = {
	{EC_OK, "EC_OK", "success"},
	{EC_EARG, "EC_EARG", "invalid argument (caller error)"},
	{EC_ESYS, "EC_ESYS", "operating system call failed"},
	{EC_EPROTO, "EC_EPROTO", "protocol error (bad framing or CRC)"},
	{EC_EDEVICE, "EC_EDEVICE", "the device reported an error"},
	{EC_ENUMERIC, "EC_ENUMERIC", "numerically degenerate input (no unique solution)"},
	{EC_ECAPACITY, "EC_ECAPACITY", "input exceeds the compiled-in capacity"},
	{EC_EPARSE, "EC_EPARSE", "malformed input"},
	{EC_ETIMEOUT, "EC_ETIMEOUT", "timed out waiting for an answer"},
	{EC_ESTATE, "EC_ESTATE", "operation not valid in the current state"},
	{EC_ENOTFOUND, "EC_ENOTFOUND", "not found"},
	{EC_EAGAIN, "EC_EAGAIN", "nothing available yet, try again"},
	{EC_EQUALITY, "EC_EQUALITY", "below the acceptance limits (the result is not used)"},
};

const char *ec_strerror(int status)
{
	for (unsigned k = 0; k < sizeof table / sizeof table[0]; k++)
		if (table[k].code == status)
			return table[k].text;
	return status > 0 ? "success (count)" : "unknown error";
}

const char *ec_name(int status)
{
	for (unsigned k = 0; k < sizeof table / sizeof table[0]; k++)
		if (table[k].code == status)
			return table[k].name;
	return status > 0 ? "EC_OK" : "EC_UNKNOWN";
}
