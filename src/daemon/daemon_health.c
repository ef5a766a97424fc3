/*
 * daemon_health.c — ENDOCAL_TRACKER_HEALTH (tracker_health.lcm), published once a second
 * with ENDOCAL_STATUS: what the tracker's replies say of its health (system status bits
 * counted per frame: temperature out of range, diagnostic pending, too much infrared,
 * ...; per tool the valid, missing and out-of-volume samples; wired tools with their
 * port and serial number) and the link's own counts, so a technician sees why tracking
 * degrades. A type of its own on a channel of its own, because ENDOCAL_STATUS is
 * published and its fingerprint is in every client (docs/tracker.md, "Tracker health").
 * Everything is copied from the driver into d->health: no allocation.
 */
#include "daemon_internal.h"

#include <stdio.h>
#include <string.h>

void daemon_tool_id(const struct daemon *d, int32_t tool, unsigned h, char *out, size_t cap)
{
	struct ndi_tool_info ti;
	if (tool >= 0 && (uint32_t)tool < d->cfg.n_tools)
		bus_strcpy(out, (int)cap, d->tool_name[tool]);
	else if (tool >= 0 && ndi_driver_tool_info(&d->drv, (uint32_t)tool, &ti) == EC_OK && ti.wired)
		set_text(out, cap, "wired-%s", ti.port[0] ? ti.port : "?");
	else
		set_text(out, cap, "handle-%02X", h);
}

void daemon_publish_tracker_health(struct daemon *d, int64_t now)
{
	struct bus_tracker_health *m = &d->health;
	const struct ndi_driver_health *h = ndi_driver_health(&d->drv);
	const struct ndi_driver_counters *c = ndi_driver_counters(&d->drv);
	memset(m, 0, sizeof *m);
	m->utime = bus_utime_now();
	m->t_mono_ns = now;
	bus_strcpy(m->state, sizeof m->state, ndi_driver_state_name(ndi_driver_state(&d->drv)));
	bus_strcpy(m->transport, sizeof m->transport, d->cfg.serial_transport);
	bus_strcpy(m->port, sizeof m->port, d->cfg.serial_port);
	bus_strcpy(m->firmware, sizeof m->firmware, ndi_driver_firmware(&d->drv));
	enum ndi_track_mode mode = ndi_driver_track_mode(&d->drv);
	bus_strcpy(m->mode, sizeof m->mode, mode == NDI_TRACK_TX ? "TX" : mode == NDI_TRACK_BX ? "BX" : "");
	m->baud = (int32_t)ndi_driver_baud(&d->drv);
	m->system_status = h->system_status;
	m->frames = (int64_t)h->frames;
	m->n_bits = BUS_SYS_BITS < NDI_SYS_BITS ? BUS_SYS_BITS : NDI_SYS_BITS;
	for (int b = 0; b < m->n_bits; b++)
		m->sys_frames[b] = (int64_t)h->sys_frames[b];
	m->frames_lost = (int64_t)c->frames_lost;
	m->frames_lost_stalled = (int64_t)c->frames_lost_stalled;
	m->frames_lost_down = (int64_t)c->frames_lost_down;
	m->crc_errors = (int64_t)c->crc_errors;
	m->timeouts = (int64_t)c->timeouts;
	m->reconnects = (int64_t)c->reconnects;
	m->setups = (int64_t)c->setups;
	uint32_t n = ndi_driver_n_tools(&d->drv);
	for (uint32_t i = 0; i < n && m->n_tools < BUS_MAX_TOOLS; i++) {
		struct ndi_tool_info ti;
		if (ndi_driver_tool_info(&d->drv, i, &ti) != EC_OK)
			continue;
		const struct ndi_tool_health *th = &h->tool[i];
		struct bus_tool_health *t = &m->tools[m->n_tools++];
		daemon_tool_id(d, (int32_t)i, ti.handle, t->tool_id, sizeof t->tool_id);
		t->handle = ti.handle;
		t->wired = ti.wired;
		bus_strcpy(t->port, sizeof t->port, ti.port);
		bus_strcpy(t->serial, sizeof t->serial, ti.serial);
		t->state = th->status;
		t->port_status = th->port_status;
		t->valid = (int64_t)th->valid;
		t->missing = (int64_t)th->missing;
		t->out_of_volume = (int64_t)th->out_of_volume;
		t->partially_in_volume = (int64_t)th->partially_in_volume;
	}
	if (bus_publish_health(&d->bus, BUS_CH_TRACKER_HEALTH, m) != EC_OK)
		d->count.publish_errors++;
}
