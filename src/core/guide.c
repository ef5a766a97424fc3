/*
 * guide.c — rotation-axis coverage, weakest axis and advice (guide.h).
 */
#include "endocal/guide.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"

/* splitmix64 finalizer: the fixed hash that picks the sampled pairs */
static uint64_t mix(uint64_t z)
{
	z += 0x9e3779b97f4a7c15ull;
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

/* unit axis and angle of a rotation; 0 when the angle is 0 */
static double axis_angle(struct ec_quat q, struct ec_vec3 *axis)
{
	struct ec_vec3 rv = ec_quat_to_rotvec(q);
	double ang = ec_v3_norm(rv);
	if (!(ang > 0))
		return 0;
	*axis = ec_v3_scale(rv, 1.0 / ang);
	return ang;
}

static void scatter_add(double S[6], struct ec_vec3 a)
{
	S[0] += a.x * a.x, S[1] += a.x * a.y, S[2] += a.x * a.z;
	S[3] += a.y * a.y, S[4] += a.y * a.z, S[5] += a.z * a.z;
}

/* Eigen-decomposition of the symmetric 3x3 S (xx xy xz yy yz zz) by cyclic Jacobi:
 * eigenvalues ascending in l, the unit eigenvector of the smallest in *v0. */
static void sym3_smallest(const double S[6], double l[3], struct ec_vec3 *v0)
{
	double a[3][3] = {{S[0], S[1], S[2]}, {S[1], S[3], S[4]}, {S[2], S[4], S[5]}};
	double v[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
	for (int sweep = 0; sweep < 50; sweep++) {
		double off = fabs(a[0][1]) + fabs(a[0][2]) + fabs(a[1][2]);
		if (off < 1e-15 * (fabs(a[0][0]) + fabs(a[1][1]) + fabs(a[2][2]) + 1e-300))
			break;
		for (int p = 0; p < 2; p++)
			for (int q = p + 1; q < 3; q++) {
				if (a[p][q] == 0)
					continue;
				double th = 0.5 * atan2(2 * a[p][q], a[q][q] - a[p][p]);
				double c = cos(th), s = sin(th);
				for (int k = 0; k < 3; k++) {   /* a <- a J */
					double akp = a[k][p], akq = a[k][q];
					a[k][p] = c * akp - s * akq;
					a[k][q] = s * akp + c * akq;
				}
				for (int k = 0; k < 3; k++) {   /* a <- J^T a */
					double apk = a[p][k], aqk = a[q][k];
					a[p][k] = c * apk - s * aqk;
					a[q][k] = s * apk + c * aqk;
				}
				for (int k = 0; k < 3; k++) {   /* v <- v J */
					double vkp = v[k][p], vkq = v[k][q];
					v[k][p] = c * vkp - s * vkq;
					v[k][q] = s * vkp + c * vkq;
				}
			}
	}
	int idx[3] = {0, 1, 2};
	for (int i = 0; i < 3; i++)
		for (int j = i + 1; j < 3; j++)
			if (a[idx[j]][idx[j]] < a[idx[i]][idx[i]]) {
				int t = idx[i];
				idx[i] = idx[j];
				idx[j] = t;
			}
	for (int i = 0; i < 3; i++)
		l[i] = a[idx[i]][idx[i]];
	int m = idx[0];
	struct ec_vec3 e = ec_v3(v[0][m], v[1][m], v[2][m]);
	double n = ec_v3_norm(e);
	*v0 = n > 0 ? ec_v3_scale(e, 1.0 / n) : ec_v3(1, 0, 0);
}

static int cell_of(struct ec_vec3 a)
{
	if (a.z < 0)
		a = ec_v3_scale(a, -1.0);
	if (a.z >= 18.0 / 19.0)
		return GUIDE_CELL_CAP;
	double az = atan2(a.y, a.x);
	if (az < 0)
		az += 2 * M_PI;
	int ring = a.z >= 12.0 / 19.0;
	int sectors = ring ? 6 : 12;
	int k = (int)(az / (2 * M_PI / sectors));
	if (k >= sectors)
		k = sectors - 1;
	return (ring ? GUIDE_CELL_MIDDLE : GUIDE_CELL_EQUATOR) + k;
}

int guide_axes(const struct ec_session *s, double theta_t_rad, struct guide_axes *out)
{
	if (!s || !out || !(theta_t_rad >= 0 && theta_t_rad < M_PI / 2) || s->n > EC_MAX_FRAMES)
		return EC_EARG;
	if (s->n < 2 || ec_session_first_invalid(s) >= 0)
		return EC_ENUMERIC;
	struct guide_axes g;
	memset(&g, 0, sizeof g);
	uint64_t n = s->n, pairs = n * (n - 1) / 2;
	uint64_t take = pairs <= GUIDE_SAMPLE ? pairs : GUIDE_SAMPLE;
	double SA[6] = {0}, SB[6] = {0};
	uint32_t i = 0, j = 1;
	for (uint64_t k = 0; k < take; k++) {
		struct ec_motion m = {0, 0, {0, 0, 1}, 0};
		if (pairs <= GUIDE_SAMPLE) {   /* every pair, in order */
			m.i = (uint16_t)i, m.j = (uint16_t)j;
			if (++j == n)
				j = ++i + 1;
		} else {
			uint64_t h = mix(k);
			uint32_t a = (uint32_t)(h % n), b = (uint32_t)((h >> 32) % (n - 1));
			if (b >= a)
				b++;
			m.i = (uint16_t)a, m.j = (uint16_t)b;
		}
		struct ec_pose A, B;
		if (ec_motion_poses(s, &m, &A, &B) != EC_OK)
			continue;
		g.sampled++;
		struct ec_vec3 aA = {0, 0, 1}, aB = {0, 0, 1};
		double ang = axis_angle(A.q, &aA);
		if (ang < theta_t_rad || ang > M_PI - theta_t_rad || axis_angle(B.q, &aB) <= 0)
			continue;
		g.counted++;
		scatter_add(SA, aA);
		scatter_add(SB, aB);
		g.cell[cell_of(aB)]++;
	}
	if (g.counted == 0)
		return EC_ENUMERIC;
	uint32_t min_c = (uint32_t)ceil(GUIDE_CELL_MIN_FRACTION * g.counted);
	if (min_c < GUIDE_CELL_MIN_MOTIONS)
		min_c = GUIDE_CELL_MIN_MOTIONS;
	for (int c = 0; c < GUIDE_CELLS; c++) {
		g.cell_covered[c] = g.cell[c] >= min_c;
		g.covered += g.cell_covered[c];
	}
	g.coverage = (double)g.covered / GUIDE_CELLS;
	for (int k = 0; k < 6; k++)
		SA[k] /= g.counted, SB[k] /= g.counted;
	double lA[3];
	sym3_smallest(SA, lA, &g.weakest_marker);
	sym3_smallest(SB, g.scatter_eig_camera, &g.weakest_camera);
	*out = g;
	return EC_OK;
}

const char *guide_rotation_name(struct ec_vec3 d)
{
	double x = fabs(d.x), y = fabs(d.y), z = fabs(d.z);
	if (z >= x && z >= y)
		return "roll the scope about its shaft";
	return x >= y ? "tilt the scope up and down (about its x axis)" : "tilt the scope left and right (about its y axis)";
}

void guide_advice(const struct guide_state *st, char *out, unsigned cap)
{
	if (!out || cap == 0)
		return;
	const char *a;
	if (!st)
		a = "keep moving the scope over the grid";
	else if (st->grid_not_seen)
		a = "grid not seen: point the scope at the grid";
	else if (st->too_fast)
		a = "hold still: motion too fast";
	else if (st->ready)
		a = "ready: stop collecting and calibrate";
	else if (st->have_axes)
		a = guide_rotation_name(st->weakest_camera);
	else
		a = "keep moving the scope over the grid";
	snprintf(out, cap, "%s", a);
}
