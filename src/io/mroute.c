/*
 * mroute.c — the routing-table look-up of mroute.h: /proc/net/route read line by line
 * into a stack buffer, the most specific up route covering the group kept.
 */
#include "endocal/mroute.h"

#include "endocal/ec.h"

#include <arpa/inet.h>
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define RTF_UP_FLAG 0x0001u

int mroute_group(const char *lcm_url, char group[16])
{
	if (!lcm_url || !group)
		return EC_EARG;
	group[0] = 0;
	if (strncmp(lcm_url, "udpm://", 7) != 0)
		return lcm_url[0] ? EC_ENOTFOUND : (strcpy(group, MROUTE_DEFAULT_GROUP), EC_OK);
	const char *p = lcm_url + 7;
	size_t n = strcspn(p, ":?");
	if (n == 0) {
		strcpy(group, MROUTE_DEFAULT_GROUP);
		return EC_OK;
	}
	if (n >= 16)
		return EC_EPARSE;
	char g[16];
	memcpy(g, p, n);
	g[n] = 0;
	struct in_addr a;
	if (inet_pton(AF_INET, g, &a) != 1 || (ntohl(a.s_addr) >> 28) != 0xe)
		return EC_EPARSE;
	memcpy(group, g, n + 1);
	return EC_OK;
}

static void say(char *why, size_t len, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void say(char *why, size_t len, const char *fmt, ...)
{
	if (!why || !len)
		return;
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(why, len, fmt, ap);
	va_end(ap);
}

int mroute_check(const char *table_path, const char *lcm_url, struct mroute_info *info, char *why, size_t why_len)
{
	if (!table_path || !lcm_url || !info)
		return EC_EARG;
	memset(info, 0, sizeof *info);
	info->prefix_len = -1;
	say(why, why_len, "%s", "");
	int rc = mroute_group(lcm_url, info->group);
	if (rc == EC_ENOTFOUND) {
		say(why, why_len, "'%s' is not udpm: no multicast route needed", lcm_url);
		return rc;
	}
	if (rc != EC_OK) {
		say(why, why_len, "the group of '%s' is not an IPv4 multicast address", lcm_url);
		return EC_EPARSE;
	}
	struct in_addr ga;
	inet_pton(AF_INET, info->group, &ga);
	uint32_t g = ga.s_addr;   /* the table prints the in-memory (network-order) word as hex */
	FILE *f = fopen(table_path, "re");
	if (!f) {
		int e = errno;
		say(why, why_len, "cannot read the routing table %s (%s)", table_path, strerror(e));
		errno = e;
		return EC_ESYS;
	}
	char line[512];
	long lineno = 0;
	int best = -1;
	rc = EC_OK;
	while (fgets(line, sizeof line, f)) {
		lineno++;
		if (lineno == 1)
			continue;   /* header */
		char iface[16];
		unsigned dest, gw, flags, refcnt, use, metric, mask;
		if (sscanf(line, "%15s %x %x %x %u %u %u %x", iface, &dest, &gw, &flags, &refcnt, &use, &metric, &mask) != 8) {
			say(why, why_len, "%s:%ld: not a routing-table line", table_path, lineno);
			rc = EC_EPARSE;
			break;
		}
		if (!(flags & RTF_UP_FLAG) || (g & mask) != (dest & mask))
			continue;
		int len = __builtin_popcount(mask);
		if (len > best) {
			best = len;
			snprintf(info->iface, sizeof info->iface, "%s", iface);
			info->prefix_len = len;
		}
	}
	fclose(f);
	if (rc != EC_OK)
		return rc;
	if (best < 0) {
		say(why, why_len, "no route to LCM's multicast group %s in %s", info->group, table_path);
		return EC_ENOTFOUND;
	}
	say(why, why_len, "LCM's multicast group %s is routed via %s (/%d)", info->group, info->iface, info->prefix_len);
	return EC_OK;
}
