/*
 * test_mroute.c — the multicast-route look-up against routing tables written in
 * /proc/net/route's format (one of the live table's own lines is checked too): no route,
 * LCM's /32 on lo, the most specific route winning over 224/4 and the default, routes
 * that are down, URLs that need no route, bad groups, unreadable and malformed tables.
 */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/mroute.h"

#define HDR "Iface\tDestination\tGateway \tFlags\tRefCnt\tUse\tMetric\tMask\t\tMTU\tWindow\tIRTT\n"
/* 239.255.76.67/32 on lo, 224.0.0.0/4 on eth0, default via eth0; little-endian words */
#define LCM32_LO "lo\t434CFFEF\t00000000\t0001\t0\t0\t0\tFFFFFFFF\t0\t0\t0\n"
#define MC4_ETH "eth0\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n"
#define DEF_ETH "eth0\t00000000\t0102A8C0\t0003\t0\t0\t100\t00000000\t0\t0\t0\n"
#define NET_ETH "eth0\t0002A8C0\t00000000\t0001\t0\t0\t100\t00FFFFFF\t0\t0\t0\n"

static char path[64];
static const char *URL = "udpm://239.255.76.67:7667?ttl=0";

static const char *table(const char *text)
{
	snprintf(path, sizeof path, "/tmp/test_mroute.%d", (int)getpid());
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
	return path;
}

static int teardown(void **state)
{
	(void)state;
	unlink(path);
	return 0;
}

static void test_no_route(void **state)
{
	(void)state;
	struct mroute_info in;
	char why[200];
	assert_int_equal(mroute_check(table(HDR NET_ETH), URL, &in, why, sizeof why), EC_ENOTFOUND);
	assert_string_equal(in.group, "239.255.76.67");
	assert_non_null(strstr(why, "no route to LCM's multicast group 239.255.76.67"));
	assert_int_equal(mroute_check(table(HDR), URL, &in, why, sizeof why), EC_ENOTFOUND);
}

static void test_lo_route(void **state)
{
	(void)state;
	struct mroute_info in;
	char why[200];
	assert_int_equal(mroute_check(table(HDR LCM32_LO), URL, &in, why, sizeof why), EC_OK);
	assert_string_equal(in.iface, "lo");
	assert_int_equal(in.prefix_len, 32);
	assert_non_null(strstr(why, "routed via lo (/32)"));
}

static void test_most_specific_wins(void **state)
{
	(void)state;
	struct mroute_info in;
	assert_int_equal(mroute_check(table(HDR DEF_ETH MC4_ETH LCM32_LO NET_ETH), URL, &in, NULL, 0), EC_OK);
	assert_string_equal(in.iface, "lo");
	assert_int_equal(in.prefix_len, 32);
	assert_int_equal(mroute_check(table(HDR DEF_ETH MC4_ETH), URL, &in, NULL, 0), EC_OK);
	assert_string_equal(in.iface, "eth0");
	assert_int_equal(in.prefix_len, 4);
	/* the default route covers every group (LCM takes it too) */
	assert_int_equal(mroute_check(table(HDR DEF_ETH), URL, &in, NULL, 0), EC_OK);
	assert_int_equal(in.prefix_len, 0);
	/* another group of 224/4 is not covered by LCM's /32 */
	assert_int_equal(mroute_check(table(HDR LCM32_LO), "udpm://239.255.76.68:7667", &in, NULL, 0), EC_ENOTFOUND);
	assert_int_equal(mroute_check(table(HDR MC4_ETH), "udpm://224.1.2.3:7667", &in, NULL, 0), EC_OK);
}

static void test_down_route_ignored(void **state)
{
	(void)state;
	struct mroute_info in;
	assert_int_equal(mroute_check(table(HDR "lo\t434CFFEF\t00000000\t0000\t0\t0\t0\tFFFFFFFF\t0\t0\t0\n"), URL, &in,
				      NULL, 0),
			 EC_ENOTFOUND);
}

static void test_urls(void **state)
{
	(void)state;
	char g[16];
	assert_int_equal(mroute_group("udpm://", g), EC_OK);
	assert_string_equal(g, MROUTE_DEFAULT_GROUP);
	assert_int_equal(mroute_group("udpm://?ttl=1", g), EC_OK);
	assert_string_equal(g, MROUTE_DEFAULT_GROUP);
	assert_int_equal(mroute_group("", g), EC_OK);   /* lcm_create's default is udpm */
	assert_string_equal(g, MROUTE_DEFAULT_GROUP);
	assert_int_equal(mroute_group("udpm://225.0.0.9:1", g), EC_OK);
	assert_string_equal(g, "225.0.0.9");
	assert_int_equal(mroute_group("memq://", g), EC_ENOTFOUND);
	assert_int_equal(mroute_group("udpm://10.1.2.3:7667", g), EC_EPARSE);
	assert_int_equal(mroute_group("udpm://239.255.76.670:7667", g), EC_EPARSE);
	assert_int_equal(mroute_group("udpm://not-an-address:7667", g), EC_EPARSE);
	assert_int_equal(mroute_group(NULL, g), EC_EARG);
	struct mroute_info in;
	char why[200];
	assert_int_equal(mroute_check(table(HDR), "memq://", &in, why, sizeof why), EC_ENOTFOUND);
	assert_string_equal(in.group, "");
	assert_non_null(strstr(why, "not udpm"));
	assert_int_equal(mroute_check(table(HDR), "udpm://10.1.2.3:7667", &in, why, sizeof why), EC_EPARSE);
	assert_non_null(strstr(why, "not an IPv4 multicast address"));
}

static void test_bad_tables(void **state)
{
	(void)state;
	struct mroute_info in;
	char why[200];
	assert_int_equal(mroute_check("/nonexistent/route", URL, &in, why, sizeof why), EC_ESYS);
	assert_non_null(strstr(why, "cannot read the routing table /nonexistent/route"));
	assert_int_equal(mroute_check(table(HDR LCM32_LO "lo garbage\n"), URL, &in, why, sizeof why), EC_EPARSE);
	assert_non_null(strstr(why, ":3: not a routing-table line"));
	assert_int_equal(mroute_check(NULL, URL, &in, why, sizeof why), EC_EARG);
	assert_int_equal(mroute_check(path, URL, NULL, why, sizeof why), EC_EARG);
}

/* the live table parses (whatever routes this host has) */
static void test_live_table_parses(void **state)
{
	(void)state;
	struct mroute_info in;
	char why[200];
	int rc = mroute_check(MROUTE_TABLE, URL, &in, why, sizeof why);
	if (access(MROUTE_TABLE, R_OK) == 0)
		assert_true(rc == EC_OK || rc == EC_ENOTFOUND);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_teardown(test_no_route, teardown),
		cmocka_unit_test_teardown(test_lo_route, teardown),
		cmocka_unit_test_teardown(test_most_specific_wins, teardown),
		cmocka_unit_test_teardown(test_down_route_ignored, teardown),
		cmocka_unit_test_teardown(test_urls, teardown),
		cmocka_unit_test_teardown(test_bad_tables, teardown),
		cmocka_unit_test_teardown(test_live_table_parses, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
