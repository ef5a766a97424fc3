/*
 * mroute.h — does LCM's udpm multicast group have a route on this host?
 *
 * LCM udpm refuses to start when no route covers its group ("LCM requires a valid
 * multicast route"), and its message does not say which group or how to add one. The
 * daemon asks here first, so that its status line and journal name what is missing and
 * the command that fixes it (docs/operations.md, "What a cart needs from its OS").
 *
 * The routing table is Linux's /proc/net/route (IPv4, main table; the format of
 * net/ipv4/fib_trie.c: a header line, then Iface, Destination, Gateway, Flags, RefCnt,
 * Use, Metric, Mask, ... with addresses as 8 hex digits in host byte order). Only routes
 * flagged up (RTF_UP) count, as for LCM. The default route covers every group.
 * src/io/mroute.c does the file I/O; no allocation.
 */
#ifndef ENDOCAL_MROUTE_H
#define ENDOCAL_MROUTE_H

#include <stddef.h>
#include <stdint.h>

#define MROUTE_DEFAULT_GROUP "239.255.76.67"   /* LCM's, when the URL names none */
#define MROUTE_TABLE "/proc/net/route"

struct mroute_info {
	char group[16];     /* the group of the URL, dotted quad */
	char iface[16];     /* the most specific route covering it (when EC_OK) */
	int prefix_len;     /* that route's prefix length, 0..32 */
};

/* The multicast group of an LCM URL: "udpm://G:PORT?..." or "udpm://" (LCM's default
 * group). Returns EC_OK with group set, EC_ENOTFOUND when the URL is not udpm (no route
 * needed: memq://, file://), EC_EPARSE when G is not an IPv4 multicast address (224/4),
 * EC_EARG on NULL. */
int mroute_group(const char *lcm_url, char group[16]);

/* Looks up the group of lcm_url (mroute_group) in the routing table at table_path
 * (MROUTE_TABLE on a live system; tests give a file of their own). Returns
 *   EC_OK        a route covers the group: info->iface, info->prefix_len
 *   EC_ENOTFOUND the URL is udpm and no route covers its group (info->group set), or the
 *                URL is not udpm (info->group empty): tell them apart by info->group[0]
 *   EC_ESYS      the table cannot be read (errno kept), e.g. a sandbox hides it
 *   EC_EPARSE    the URL's group is not multicast, or the table's line N is malformed
 *                (why says which)
 *   EC_EARG      NULL argument
 * why (may be NULL) receives a one-line explanation for the journal. */
int mroute_check(const char *table_path, const char *lcm_url, struct mroute_info *info, char *why, size_t why_len);

#endif
