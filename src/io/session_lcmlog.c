/*
 * session_lcmlog.c — the daemon's collection from an LCM event log (session_io.h,
 * session_lcmlog_read); the only file that includes <lcm/eventlog.h>.
 *
 * The log is read event by event with liblcm's lcm_eventlog_read_next_event (the
 * format is LCM's: we keep no parser of our own); each event on the channel is decoded
 * by bus_decode, the daemon's own bounds-checked reader of endocal.pose_pair, so a
 * recording and the live bus are read by the same code. The collection index that the
 * daemon puts in every pair (-1 outside a collection) orders the pairs; a gap or a
 * repeat means the log lost a pair and is refused rather than calibrated on a different
 * set. Pairs are decoded into heap scratch (this is src/io) and copied out only when the
 * whole log was read.
 */
#include <errno.h>
#include <lcm/eventlog.h>
#include <stdlib.h>
#include <string.h>

#include "endocal/bus.h"
#include "endocal/ec.h"
#include "endocal/session_io.h"
#include "session_internal.h"

/* the collection so far; index 0 after pairs starts a new one */
static int add_pair(struct ec_session *s, const struct bus_pose_pair *m, int64_t event,
		    struct session_lcmlog_stats *st, struct session_error *err)
{
	if (m->collected == 0 && s->n > 0) {
		s->n = 0;
		st->collections++;
	} else if (m->collected == 0) {
		st->collections++;
	}
	if ((uint32_t)m->collected != s->n) {
		if (s->n == 0)
			return session_fail(err, EC_EPARSE, 0, "collected",
					    "event %lld: collection index %d without index 0 before it: the "
					    "recording started after the collection did",
					    (long long)event, m->collected);
		return session_fail(err, EC_EPARSE, 0, "collected",
				    "event %lld: collection index %d where %u was expected: the log is missing a "
				    "pair of the collection (or repeats one)",
				    (long long)event, m->collected, s->n);
	}
	if (s->n >= EC_MAX_FRAMES)
		return session_fail(err, EC_ECAPACITY, 0, "collected", "event %lld: more than %d pairs in one collection",
				    (long long)event, EC_MAX_FRAMES);
	struct ec_pair *p = &s->pair[s->n++];
	p->t_ns = m->t_mono_ns - m->latency_ns;   /* the instant the daemon paired */
	p->H = m->H;
	p->E = m->E;
	return EC_OK;
}

int session_lcmlog_read(const char *path, const char *channel, struct ec_session *out,
			struct session_lcmlog_stats *stats, struct session_error *err)
{
	session_err_begin(err, path);
	if (!path || !out)
		return session_fail(err, EC_EARG, 0, "", "no file or no output");
	const char *ch = channel ? channel : BUS_CH_PAIR;
	lcm_eventlog_t *log = lcm_eventlog_create(path, "r");
	if (!log)
		return session_fail(err, EC_ESYS, 0, "", "cannot open as an LCM log: %s", strerror(errno));
	struct ec_session *s = malloc(sizeof *s);
	if (!s) {
		lcm_eventlog_destroy(log);
		return session_fail(err, EC_ESYS, 0, "", "out of memory");
	}
	s->n = 0;
	struct session_lcmlog_stats st = {0};
	int rc = EC_OK;
	for (lcm_eventlog_event_t *e; rc == EC_OK && (e = lcm_eventlog_read_next_event(log)) != NULL;
	     lcm_eventlog_free_event(e)) {
		st.events++;
		if (strcmp(e->channel, ch))
			continue;
		st.on_channel++;
		struct bus_pose_pair m;
		char why[112];
		if (bus_decode_why(BUS_T_PAIR, e->data, (uint32_t)e->datalen, &m, why, sizeof why) != EC_OK)
			rc = session_fail(err, EC_EPARSE, 0, "", "event %lld on %s is not an endocal.pose_pair: %s",
					  (long long)e->eventnum, ch, why);
		else if (m.collected < 0)
			st.not_collected++;
		else
			rc = add_pair(s, &m, e->eventnum, &st, err);
	}
	/* lcm_eventlog_read_next_event returns NULL at the end and on a torn last event
	 * alike: a recording stopped by a signal may end inside one, which loses that event
	 * only (a lost pair of the collection shows as an index gap above) */
	lcm_eventlog_destroy(log);
	if (rc == EC_OK && s->n == 0)
		rc = session_fail(err, EC_ENOTFOUND, 0, "",
				  "no pair of a collection on %s (%llu events, %llu on the channel, %llu outside a "
				  "collection)",
				  ch, (unsigned long long)st.events, (unsigned long long)st.on_channel,
				  (unsigned long long)st.not_collected);
	if (rc == EC_OK) {
		out->n = s->n;
		memcpy(out->pair, s->pair, s->n * sizeof s->pair[0]);
	}
	if (stats && rc == EC_OK)
		*stats = st;
	free(s);
	return rc;
}
