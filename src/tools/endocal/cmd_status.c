/*
 * endocal status — prints the daemon's next ENDOCAL_STATUS message (sent once a
 * second): tracker, camera, pairing, collection and calibration state, and the
 * tracker's health from ENDOCAL_TRACKER_HEALTH (sent with it: system status bits
 * counted, per tool valid/missing/out of volume, wired tools with port and serial).
 * A daemon that sends no health message (older than this client) gets a line saying so.
 *   endocal status [--json] [--timeout S] [--lcm-url URL]
 * Exit 0 with a status, 1 when none came in time (daemon not running, or no route).
 */
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "cli.h"
#include "client.h"
#include "endocal/ec.h"

static struct bus_tracker_health health;
static int got_health;

static void on_health(void *ctx, int status, const void *msg)
{
	(void)ctx;
	if (status == EC_OK) {
		health = *(const struct bus_tracker_health *)msg;
		got_health = 1;
	}
}

static int cmd_status(int argc, char **argv)
{
	static struct client c;
	if (client_args(&c, "status", &argc, argv, 3.0))
		return 2;
	if (argc > 1) {
		fprintf(stderr, "usage: endocal status [--json] [--timeout S] [--lcm-url URL]\n");
		return !strcmp(argv[1], "--help") ? 0 : 2;
	}
	if (client_open(&c, "status", 1))
		return 1;
	if (bus_subscribe(&c.bus, BUS_CH_TRACKER_HEALTH, BUS_T_HEALTH, on_health, NULL) != EC_OK) {
		fprintf(stderr, "endocal status: cannot subscribe to %s on '%s'\n", BUS_CH_TRACKER_HEALTH, c.url);
		client_close(&c);
		return 1;
	}
	struct timespec t0;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	int waited_ms = 0;
	/* both come once a second, health right after status: wait for the pair, but no
	 * more than 1.5 s for the health once the status is in */
	int status_ms = -1;
	while ((!c.got_status || !got_health) && waited_ms < (int)(c.timeout_s * 1000) &&
	       !(status_ms >= 0 && waited_ms - status_ms > 1500)) {
		bus_handle_wait(&c.bus, 100);
		struct timespec t;
		clock_gettime(CLOCK_MONOTONIC, &t);
		waited_ms = (int)((t.tv_sec - t0.tv_sec) * 1000 + (t.tv_nsec - t0.tv_nsec) / 1000000);
		if (c.got_status && status_ms < 0)
			status_ms = waited_ms;
	}
	if (!c.got_status) {
		fprintf(stderr, "endocal status: no status from endocald within %.1f s on '%s' (is it running?)\n",
			c.timeout_s, c.url);
		client_close(&c);
		return 1;
	}
	client_print_status(&c, &c.status, got_health ? &health : NULL, stdout);
	if (!got_health && !c.json)
		printf("health       no %s message (endocald older than this client?)\n", BUS_CH_TRACKER_HEALTH);
	client_close(&c);
	return 0;
}
ENDOCAL_COMMAND(status, cmd_status, "the daemon's status (tracker, camera, pairs, calibration) over LCM");
