/*
 * client.h — what the LCM subcommands of `endocal` share (status, collect, request,
 * result, watch): option parsing for the bus, sending a command and waiting for its
 * answer, printing results. Private to src/tools/endocal.
 *
 * The bus URL is --lcm-url URL, else $ENDOCAL_LCM_URL, else BUS_DEFAULT_URL, so that a
 * shell on the cart talks to the daemon without options.
 */
#ifndef ENDOCAL_TOOLS_CLIENT_H
#define ENDOCAL_TOOLS_CLIENT_H

#include <stdint.h>
#include <stdio.h>

#include "endocal/bus.h"

struct client {
	struct bus bus;
	const char *url;
	double timeout_s;     /* --timeout S (default given to client_args) */
	int json;             /* --json */
	int64_t request_id;   /* of the command in flight */
	int got;              /* its answer arrived */
	struct bus_result result;
	int got_status;
	struct bus_status status;
};

/* Takes the common options out of argv (--lcm-url, --timeout, --json), leaving the
 * others in order in argv[1..*argc-1]. Returns 0, or 2 after printing a usage error. */
int client_args(struct client *c, const char *cmd, int *argc, char **argv, double default_timeout_s);

/* Opens the bus and subscribes to results (and status when want_status). Returns 0,
 * or 1 after printing why. */
int client_open(struct client *c, const char *cmd, int want_status);

/* Sends a command (verb and calibrate options from *cmd_msg) with a fresh request id
 * and waits for its answer up to c->timeout_s. Returns 0 when the answer came (its
 * status may be a failure: see c->result), 1 on timeout or bus failure (printed). */
int client_request(struct client *c, const char *cmd, struct bus_command *cmd_msg);

/* Prints a result: human-readable, or one JSON object with --json. Returns the exit
 * status the command should have: 0 when result->status is EC_OK, else 1. */
int client_print_result(const struct client *c, const char *cmd, const struct bus_result *r, FILE *f);

/* Prints a status message (human-readable or JSON), with the tracker's health when h
 * is not NULL (ENDOCAL_TRACKER_HEALTH; a JSON member "tracker_health"). */
void client_print_status(const struct client *c, const struct bus_status *s, const struct bus_tracker_health *h,
			 FILE *f);

struct json_writer;
/* client_health.c: the tracker health as text lines, or as one JSON object (value). */
void client_health_text(FILE *f, const struct bus_tracker_health *h);
void client_health_json(struct json_writer *w, const struct bus_tracker_health *h);

void client_close(struct client *c);

/* ENDOCAL_PROGRESS for people (progress_view.c): one line with the pairs, a bar of the
 * predicted error toward its acceptance limit, the coverage with a map of the axis
 * cells, READY, and the advice. tty: redraws the line in place ("\r", erase to the end
 * of the line, no newline); else one plain line per message. json: one JSON object
 * per line instead. */
void progress_view_print(const struct bus_progress *m, int tty, int json, FILE *f);

#endif
