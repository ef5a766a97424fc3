/*
 * progress_view.c — ENDOCAL_PROGRESS in the terminal (client.h, progress_view_print),
 * for `endocal collect start --progress` and `endocal watch --channel progress`.
 *
 *   412 pairs  err [##########----------] 0.74/1.5 mm 0.12/0.5 deg  axes 11/19 ^#|##.#.#|#.##..##.#..  tilt ...
 *
 * The bar: how far the predicted error is from its limit, the worse of rotation and
 * translation (r = max(rot / rot limit, trans / trans limit)): full at the limit
 * (r <= 1 and ready; one short of full when under the limits but not ready: too few
 * frames or the G spread), 1 / r of it above; empty with no estimate. The map: the hemisphere of
 * rotation axes as its cells (guide.h): '^' + the cap, the middle ring of 6, the
 * equatorial ring of 12, '#' covered, '.' not.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "client.h"
#include "endocal/guide.h"
#include "endocal/json.h"

#define BAR 20

static void json_num_or_null(struct json_writer *w, const char *k, double v)
{
	json_key(w, k);
	if (isfinite(v))
		json_number(w, v);
	else
		json_put_null(w);
}

static void print_json(const struct bus_progress *m, FILE *f)
{
	struct json_writer w;
	json_init_file(&w, f);
	json_begin_object(&w);
	json_kv_int(&w, "utime", m->utime);
	json_kv_int(&w, "request_id", m->request_id);
	json_kv_int(&w, "pairs", m->pairs);
	json_kv_int(&w, "motions", m->motions);
	json_num_or_null(&w, "predicted_rot_err_deg", m->predicted_rot_err_deg);
	json_num_or_null(&w, "predicted_trans_err_mm", m->predicted_trans_err_mm);
	json_num_or_null(&w, "g_spread_mm", m->g_spread_mm);
	json_kv_number(&w, "accept_rot_deg", m->accept_rot_deg);
	json_kv_number(&w, "accept_trans_mm", m->accept_trans_mm);
	json_kv_number(&w, "accept_g_spread_mm", m->accept_g_spread_mm);
	if (m->has_x) {
		double M[16];
		ec_pose_to_mat4(m->X, M);
		json_kv_mat4(&w, "X_marker_from_camera", M);
	}
	json_kv_number(&w, "coverage", m->coverage);
	json_key(&w, "weakest_axis");
	json_number_array(&w, m->weakest_axis, 3);
	json_kv_int(&w, "covered_cells", m->covered_cells);
	json_kv_string(&w, "advice", m->advice);
	json_kv_bool(&w, "ready", m->ready);
	json_kv_number(&w, "estimate_ms", m->estimate_ms);
	json_end_object(&w);
	json_finish(&w);   /* ends the line */
}

void progress_view_print(const struct bus_progress *m, int tty, int json, FILE *f)
{
	if (json) {
		print_json(m, f);
		fflush(f);
		return;
	}
	double r = fmax(m->predicted_rot_err_deg / m->accept_rot_deg, m->predicted_trans_err_mm / m->accept_trans_mm);
	int fill = !isfinite(r) ? 0 : r <= 1 ? BAR : (int)lround(BAR / r);
	if (!m->ready && fill == BAR)
		fill = BAR - 1;   /* under the limits but not ready (too few frames, G spread) */
	char bar[BAR + 1];
	for (int k = 0; k < BAR; k++)
		bar[k] = k < fill ? '#' : '-';
	bar[BAR] = 0;
	char err[96];
	if (isfinite(r))
		snprintf(err, sizeof err, "%.2g/%.2g mm %.2g/%.2g deg", m->predicted_trans_err_mm, m->accept_trans_mm,
			 m->predicted_rot_err_deg, m->accept_rot_deg);
	else
		snprintf(err, sizeof err, "no estimate yet");
	char map[GUIDE_CELLS + 4];
	int n = 0, covered = 0;
	map[n++] = '^';
	map[n++] = (m->covered_cells >> GUIDE_CELL_CAP) & 1 ? '#' : '.';
	map[n++] = '|';
	for (int k = 0; k < 6; k++)
		map[n++] = (m->covered_cells >> (GUIDE_CELL_MIDDLE + k)) & 1 ? '#' : '.';
	map[n++] = '|';
	for (int k = 0; k < 12; k++)
		map[n++] = (m->covered_cells >> (GUIDE_CELL_EQUATOR + k)) & 1 ? '#' : '.';
	map[n] = 0;
	for (int k = 0; k < GUIDE_CELLS; k++)
		covered += (m->covered_cells >> k) & 1;
	if (tty)
		fputs("\r\033[K", f);
	fprintf(f, "%4d pairs  err [%s] %s  axes %2d/%d %s  %s%s", m->pairs, bar, err, covered, GUIDE_CELLS, map,
		m->ready ? "READY  " : "", m->advice);
	if (!tty)
		fputc('\n', f);
	fflush(f);
}
