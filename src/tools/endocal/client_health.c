/*
 * client_health.c — how `endocal status` shows ENDOCAL_TRACKER_HEALTH: the tracker's
 * link, the system status bits seen (with the frames that carried each), and per tool
 * the share of valid samples, the missing and out-of-volume counts, and a wired tool's
 * port and serial number. Text for a technician, or one JSON object.
 */
#include <stdio.h>

#include "client.h"
#include "endocal/json.h"

/* NDI system status bits 0..9 (the rest are reserved), as a technician reads them */
static const char *const sys_bit_name[BUS_SYS_BITS] = {
	"sync_error",     "too_much_infrared", "crc_error",          "recoverable_exception",
	"hardware_failure", "hardware_change", "port_occupied",      "port_unoccupied",
	"diagnostic_pending", "temperature_out_of_range", "bit10", "bit11", "bit12", "bit13", "bit14", "bit15",
};

static const char *tool_state_word(int s)
{
	return s == BUS_TOOL_VALID ? "valid" : s == BUS_TOOL_MISSING ? "missing" : s == BUS_TOOL_DISABLED ? "disabled" : "none";
}

void client_health_text(FILE *f, const struct bus_tracker_health *h)
{
	char rate[32] = "";
	if (h->baud > 0)
		snprintf(rate, sizeof rate, ", %d baud", (int)h->baud);
	fprintf(f, "tracker link %s, %s %s%s, %s, firmware '%s'\n", h->state, h->transport, h->port, rate,
		h->mode[0] ? h->mode : "not tracking", h->firmware);
	fprintf(f, "tracker seen %lld frames; lost %lld in tracking (%lld of them while this host was late), %lld "
		   "while down; %lld CRC errors, %lld timeouts, %lld reconnects, %lld set-ups\n",
		(long long)h->frames, (long long)h->frames_lost, (long long)h->frames_lost_stalled,
		(long long)h->frames_lost_down, (long long)h->crc_errors,
		(long long)h->timeouts, (long long)h->reconnects, (long long)h->setups);
	int any = 0;
	for (int b = 0; b < h->n_bits; b++)
		if (h->sys_frames[b] > 0) {
			fprintf(f, "%s%s %lld frames (%.1f%%)", any ? ", " : "system bits  ", sys_bit_name[b],
				(long long)h->sys_frames[b],
				h->frames > 0 ? 100.0 * (double)h->sys_frames[b] / (double)h->frames : 0.0);
			any = 1;
		}
	if (any)
		fprintf(f, "; now 0x%04X\n", (unsigned)h->system_status);
	else
		fprintf(f, "system bits  none seen (now 0x%04X)\n", (unsigned)h->system_status);
	for (int i = 0; i < h->n_tools; i++) {
		const struct bus_tool_health *t = &h->tools[i];
		long long n = (long long)(t->valid + t->missing);
		fprintf(f, "tool %-7d %s handle %02X%s%s%s%s: %s now, valid %lld of %lld (%.1f%%), missing %lld, out of "
			   "volume %lld, partly in volume %lld\n",
			i, t->tool_id, (unsigned)t->handle, t->wired ? ", wired port " : "", t->wired ? t->port : "",
			t->wired ? " serial " : "", t->wired ? t->serial : "", tool_state_word(t->state),
			(long long)t->valid, n, n > 0 ? 100.0 * (double)t->valid / (double)n : 0.0, (long long)t->missing,
			(long long)t->out_of_volume, (long long)t->partially_in_volume);
	}
}

void client_health_json(struct json_writer *w, const struct bus_tracker_health *h)
{
	json_begin_object(w);
	json_kv_string(w, "state", h->state);
	json_kv_string(w, "transport", h->transport);
	json_kv_string(w, "port", h->port);
	json_kv_string(w, "firmware", h->firmware);
	json_kv_string(w, "mode", h->mode);
	json_kv_int(w, "baud", h->baud);
	json_kv_int(w, "system_status", h->system_status);
	json_kv_int(w, "frames", h->frames);
	json_key(w, "system_bit_frames");
	json_begin_object(w);
	for (int b = 0; b < h->n_bits; b++)
		json_kv_int(w, sys_bit_name[b], h->sys_frames[b]);
	json_end_object(w);
	json_kv_int(w, "frames_lost", h->frames_lost);
	json_kv_int(w, "frames_lost_stalled", h->frames_lost_stalled);
	json_kv_int(w, "frames_lost_down", h->frames_lost_down);
	json_kv_int(w, "crc_errors", h->crc_errors);
	json_kv_int(w, "timeouts", h->timeouts);
	json_kv_int(w, "reconnects", h->reconnects);
	json_kv_int(w, "setups", h->setups);
	json_key(w, "tools");
	json_begin_array(w);
	for (int i = 0; i < h->n_tools; i++) {
		const struct bus_tool_health *t = &h->tools[i];
		json_begin_object(w);
		json_kv_int(w, "tool", i);
		json_kv_string(w, "tool_id", t->tool_id);
		json_kv_int(w, "handle", t->handle);
		json_kv_bool(w, "wired", t->wired);
		json_kv_string(w, "port", t->port);
		json_kv_string(w, "serial", t->serial);
		json_kv_string(w, "state", tool_state_word(t->state));
		json_kv_int(w, "port_status", t->port_status);
		json_kv_int(w, "valid", t->valid);
		json_kv_int(w, "missing", t->missing);
		json_kv_int(w, "out_of_volume", t->out_of_volume);
		json_kv_int(w, "partially_in_volume", t->partially_in_volume);
		json_end_object(w);
	}
	json_end_array(w);
	json_end_object(w);
}
