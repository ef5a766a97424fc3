/*
 * ndi_wired.c — WIRED, the set-up step for wired (active) tools (ndi_driver.h).
 *
 * A wired tool plugged into the device (System Control Unit or Vega port) carries its
 * own description: the device allocates a port handle for it at power-up or when it is
 * plugged, and reads its SROM from the tool, so no ROM file is written. After the ROM
 * files are loaded (LOAD: those handles are initialized by then), PHSR:02 lists the
 * handles still to initialize: the wired tools. Each gets
 *   PINIT:hh          (long timeout: the device reads the tool)
 *   PHINF:hh0021      tool information (option 0001: 8 type, 12 manufacturer, 3 revision,
 *                     8 serial number, 2 port status) then the port location (0020:
 *                     8 device, 1 system, 1 wired 0 / wireless 1, 2 port, 2 channel)
 *   PENA:hhD          dynamic
 * and becomes tool n_roms + k in handle order. A wired tool the device refuses to
 * initialize or enable (ERRORxx) is left out and logged, not worth a reset; PHINF
 * refused leaves only its port and serial unknown. More wired tools than NDI_MAX_TOOLS
 * leaves the rest uninitialized (logged).
 */
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_driver.h"
#include "ndi_driver_internal.h"

#define PHINF_BASIC 33 /* characters of option 0001 */
#define PHINF_LOC 14   /* characters of option 0020 */

/* step 0: PHSR:02; step 1 + 3k + j: tool k, j = 0 PINIT, 1 PHINF, 2 PENA */
static void send_step(struct ndi_driver *d, int64_t now)
{
	if (d->step == 0) {
		ndi_drv_send_cmd(d, "PHSR:02", NDI_REPLY_PHSR, 0, now);
		return;
	}
	uint32_t k = (uint32_t)(d->step - 1) / 3, j = (uint32_t)(d->step - 1) % 3;
	if (k >= d->n_wired) {
		ndi_drv_enter_start(d, now);
		return;
	}
	char cmd[32];
	d->attempt = 0;
	uint8_t h = d->wired_handle[k];
	if (j == 0) {
		snprintf(cmd, sizeof cmd, "PINIT:%02X", h);
		ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 1, now);
	} else if (j == 1) {
		snprintf(cmd, sizeof cmd, "PHINF:%02X0021", h);
		ndi_drv_send_cmd(d, cmd, NDI_REPLY_VER, 0, now); /* free text, decoded here */
	} else {
		snprintf(cmd, sizeof cmd, "PENA:%02XD", h);
		ndi_drv_send_cmd(d, cmd, NDI_REPLY_OKAY, 1, now);
	}
}

void ndi_drv_enter_wired(struct ndi_driver *d, int64_t now)
{
	ndi_drv_set_state(d, NDI_STATE_WIRED);
	d->n_wired = 0;
	send_step(d, now);
}

static int ours(const struct ndi_driver *d, uint8_t h)
{
	for (uint32_t i = 0; i < d->cfg.n_roms; i++)
		if (d->handle[i] == h)
			return 1;
	return 0;
}

/* Tool k's port and serial number from a PHINF:hh0021 reply body. */
static void parse_phinf(struct ndi_driver *d, uint32_t k, const char *text)
{
	size_t n = strlen(text);
	d->wired_port[k][0] = '\0';
	d->wired_serial[k][0] = '\0';
	if (n < PHINF_BASIC + PHINF_LOC) {
		ndi_drv_log(d, "tool %u: PHINF reply of %zu characters, %d expected: port and serial unknown",
			    (unsigned)(d->cfg.n_roms + k), n, PHINF_BASIC + PHINF_LOC);
		return;
	}
	memcpy(d->wired_serial[k], text + 23, 8);
	d->wired_serial[k][8] = '\0';
	const char *loc = text + PHINF_BASIC;
	memcpy(d->wired_port[k], loc + 10, 2);
	d->wired_port[k][2] = '\0';
	if (loc[9] != '0')
		ndi_drv_log(d, "tool %u: PHINF says wireless (location '%.14s')", (unsigned)(d->cfg.n_roms + k), loc);
}

/* Removes wired tool k (refused by the device); the next one takes its place. */
static void drop_tool(struct ndi_driver *d, uint32_t k)
{
	for (uint32_t i = k; i + 1 < d->n_wired; i++) {
		d->wired_handle[i] = d->wired_handle[i + 1];
		memcpy(d->wired_port[i], d->wired_port[i + 1], sizeof d->wired_port[i]);
		memcpy(d->wired_serial[i], d->wired_serial[i + 1], sizeof d->wired_serial[i]);
	}
	d->n_wired--;
}

void ndi_drv_wired_reply(struct ndi_driver *d, const struct ndi_reply *r, int64_t now)
{
	if (d->step == 0) {
		if (r->kind != NDI_REPLY_PHSR) {
			ndi_drv_go_break(d, now, "tracker: PHSR:02 reply not a handle list");
			return;
		}
		uint32_t room = NDI_MAX_TOOLS - d->cfg.n_roms;
		for (uint32_t i = 0; i < r->n_handles; i++) {
			uint8_t h = r->phsr[i].handle;
			if (ours(d, h))
				continue; /* a ROM tool not initialized: LOAD has done it, or failed */
			if (d->n_wired == room) {
				ndi_drv_log(d, "wired tool on handle %02X left out: at most %d tools", h, NDI_MAX_TOOLS);
				continue;
			}
			d->wired_handle[d->n_wired++] = h;
		}
		if (d->n_wired)
			ndi_drv_log(d, "%u wired tool(s) to initialize", (unsigned)d->n_wired);
		d->step = 1;
		send_step(d, now);
		return;
	}
	uint32_t k = (uint32_t)(d->step - 1) / 3, j = (uint32_t)(d->step - 1) % 3;
	if (j == 1)
		parse_phinf(d, k, r->text);
	if (j == 2)
		ndi_drv_log(d, "tool %u (wired, port %s, serial %s) on handle %02X", (unsigned)(d->cfg.n_roms + k),
			    d->wired_port[k][0] ? d->wired_port[k] : "?", d->wired_serial[k][0] ? d->wired_serial[k] : "?",
			    d->wired_handle[k]);
	d->step++;
	send_step(d, now);
}

void ndi_drv_wired_error(struct ndi_driver *d, unsigned code, int64_t now)
{
	uint32_t k = (uint32_t)(d->step - 1) / 3, j = (uint32_t)(d->step - 1) % 3;
	(void)code;
	if (j == 1) { /* PHINF refused: the tool is tracked, its port and serial unknown */
		d->wired_port[k][0] = d->wired_serial[k][0] = '\0';
		d->step++;
	} else {
		ndi_drv_log(d, "wired tool on handle %02X left out", d->wired_handle[k]);
		drop_tool(d, k);
		d->step = (int)(1 + 3 * k); /* the next one (now at k) from its PINIT */
	}
	send_step(d, now);
}
