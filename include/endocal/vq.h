/*
 * vq.h — LBG vector quantization of rotation axes (the data selection of Schmidt, Vogt
 * and Niemann): a codebook of N_rs axis directions trained on the unit rotation axes of
 * the relative motions, and per cell the ONE input axis nearest to its codevector.
 *
 * Distortion measure. Axes are lines, not arrows: a and -a are the same rotation axis
 * for the hand-eye problem (upstream flips them to z >= 0, but two axes near the equator
 * are then antipodal although they are almost parallel lines). The distance used here is
 * therefore the chordal distance between lines,
 *     d(a, c)^2 = min(|a - c|^2, |a + c|^2) = |a|^2 + |c|^2 - 2 |a . c|,
 * i.e. Euclidean distance on the unit vectors after choosing the sign of a that is
 * nearer to c. It is a true metric (the quotient of Euclidean space by x ~ -x), so the
 * triangle-inequality bounds below are valid, and it has no seam at the equator.
 * Codevectors are kept ON the unit sphere: the centroid of a cell is the normalized sum
 * of its sign-aligned members, S / |S|, which is the unit vector minimizing the cell's
 * summed squared distance (for unit c the sum is sum|a|^2 + n - 2 c.S). This is the
 * generalized Lloyd (LBG) iteration for unit codevectors ("spherical k-means" on the
 * projective plane): the nearest codevector is then simply the one with the largest
 * |a . c|, a codevector is itself an axis direction, and the distortion of the codebook
 * is sum|a|^2 + M - 2 sum_j |S_j|, computable from the cell sums in O(N_rs) without
 * touching the axes. The reported distortion is the mean of d^2 over the axes
 * (d^2 = 2 (1 - cos angle) for unit vectors: 1e-3 is an angle of about 1.8 degrees).
 *
 * Training (Linde, Buzo, Gray 1980, splitting method):
 *   stage 1: one codevector, the normalized sum of the axes; Lloyd iterations.
 *   stage s: K -> K' = min(2 K, N) codevectors: the K' - K cells of largest distortion
 *            (all of them while 2 K <= N; ties: lower index first) are split into
 *            c +- delta t (then normalized), t a unit tangent direction. By default
 *            (split_random = 0) t is the principal direction of the cell's spread in
 *            the tangent plane at c (power iteration on the projected second moments,
 *            started from a random tangent) and delta = 0.8 times the rms spread along
 *            t, which puts the children near the centroids of the cell's two halves;
 *            with split_random = 1, t is the random tangent itself and delta = half
 *            the cell's rms radius (the plain LBG perturbation). Random tangents come
 *            from a seeded generator (splitmix64, never rand()); delta is clamped to
 *            [1e-4, 0.5]. The first child keeps the parent's index, the second gets
 *            index K + (rank among the split cells).
 *   each stage: Lloyd iterations (nearest-codevector assignment, then centroids) until
 *            (D_prev - D) <= eps * D, D the distortion after the centroid step and
 *            D_prev the one before (for the first iteration of a stage: the distortion
 *            at the end of the previous stage), or max_iter iterations; eps is epsilon
 *            for the last stage (K = N) and epsilon_split for the stages before it.
 *            The intermediate stages only place the codevectors that the next split
 *            and stage move again, so they need not converge tightly: with the default
 *            epsilon_split = 1e-2 the training takes about a fifth of the iterations
 *            of epsilon_split = epsilon (70 instead of 417 at 270 frames, N = 500) for
 *            the same final distortion (within 0.3 % at 100, 270 and 500 frames, mean
 *            of 8 seeds; docs/bench-vq.md). Set epsilon_split = epsilon for the textbook
 *            schedule (every stage to the same tolerance).
 *   final:   one more assignment against the final codebook, so the cells are exactly
 *            the nearest-codevector (Voronoi) cells of the returned codebook.
 * Empty cells keep their codevector unchanged and yield no motion. A cell whose
 * sign-aligned sum is zero keeps its codevector too.
 * Distortion never increases from one iteration to the next, across splits included.
 *
 * Few axes: with n <= N_rs the codebook adapts to K = n and is the axes themselves
 * (zero distortion, the LBG optimum for n codevectors): every axis is selected except
 * an exact duplicate of an earlier one (its cell is the earlier one's, ties going to the
 * lower index). 10 frames give 45 motions, all of them kept with N_rs = 500.
 *
 * Speed, and why the result is still exact LBG. Every iteration is the plain Lloyd
 * step; only the nearest-codevector search is pruned, with bounds in the style of
 * Hamerly (2010) that never change which codevector is found:
 *   - the axes are kept grouped by cell, coordinates in separate float arrays, so the
 *     test of a cell is a 4-wide SSE loop with the cell's constants in registers;
 *   - per axis, the exact distance u to its codevector (one float dot product), a lower
 *     bound l2 on the distance to its runner-up codevector (moved by the runner-up's own
 *     displacement after each centroid step) and a lower bound l3 on the distance to all
 *     others (moved by the largest displacement among the codevectors near its cell,
 *     or capped by the distance to the codevectors farther away);
 *   - per cell, half the distance s to the nearest other codevector;
 *   an axis with u <= max(s, min(l2, l3)) keeps its codevector: that is 90 % of the axes
 *   of an iteration, at about one nanosecond each. The others are redone in double; if
 *   still in doubt and l3 clears the rest, one dot product with the runner-up decides;
 *   only then is the axis compared with every codevector within 2 u of its own (farther
 *   ones cannot be nearer, by the triangle inequality). Neighbourhoods of codevectors
 *   cost O(K^2) and are rebuilt only when the codevectors have drifted by a quarter of
 *   their mean half separation (bounds account for the drift in between). Splits move
 *   each child by a known distance, so the bounds survive them.
 *   Every float bound is rounded outward (squared distances widened by 4e-6, bounds
 *   scaled by 1 -+ 2^-20), every double one widened by 1e-14 in its square, so a float
 *   or double rounding can make the search do more work, never take a wrong codevector.
 *   The assignment therefore equals that of the exhaustive search in double
 *   (opts.brute_force = 1, kept as the reference for tests and the benchmark), exact
 *   ties apart (both break them towards the lower codevector index), and so do the
 *   iterates, the codebook and the selection: tests/test_vq.c compares them bit for bit.
 *   Times: docs/bench-vq.md (270 frames, 30,000 axes, 500 codevectors: with the
 *   defaults 67 Lloyd iterations and about 45 ms of CPU on the shared 2-core build machine
 *   under load, against 440 iterations and about 115 ms with epsilon = 1e-4 in every stage
 *   and random splits; 360 M instead of 875 M instructions under callgrind; 28 times less
 *   than the exhaustive search; the cost is linear in the number of axes).
 *
 * Memory: all state lives in struct vq_workspace and the storage bound to it, both the
 * caller's (about 1.2 MiB plus VQ_STORAGE_BYTES(n), 70 bytes per axis: 2.4 MiB for the
 * calibration's 16,384-axis sample, 36 MiB for half a million axes; keep them in static
 * storage); nothing is allocated, nothing is printed, no I/O. One workspace serves one
 * call at a time.
 */
#ifndef ENDOCAL_VQ_H
#define ENDOCAL_VQ_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "endocal/motion.h"

#define VQ_MAX_CODEBOOK 1024              /* largest N_rs */
#define VQ_MAX_POINTS (1u << 23)          /* largest number of axes of one training */
#define VQ_MAX_HISTORY 8192               /* distortions recorded per training */
#define VQ_DEFAULT_CODEBOOK 500
#define VQ_DEFAULT_EPSILON 1e-4
#define VQ_DEFAULT_EPSILON_SPLIT 1e-2
#define VQ_DEFAULT_MAX_ITER 1000
#define VQ_UNIT_TOL 1e-3                  /* | |a| - 1 | allowed for an input axis */
#define VQ_NB_MAX 96                      /* neighbourhood list of a codevector (private) */

struct vq_opts {
	uint32_t codebook_size;   /* N_rs, 1..VQ_MAX_CODEBOOK (default 500) */
	double epsilon;           /* relative distortion change ending the last stage, > 0 (1e-4) */
	double epsilon_split;     /* the same for the stages before it, > 0 (1e-2) */
	uint32_t max_iter;        /* Lloyd iterations per stage at most, >= 1 (1000) */
	uint64_t seed;            /* split perturbations; any value (default 1) */
	int brute_force;          /* 1: exhaustive nearest search (reference); 0: bounds (0) */
	int split_random;         /* 1: split along a random tangent; 0: along the cell's
	                             principal direction (0) */
	const atomic_int *cancel; /* NULL (default): never; else the call gives up with
	                             EC_ESTATE once *cancel != 0 (read at the start, before
	                             every Lloyd iteration and after every split; another
	                             thread sets it) */
};

/* Fills *o with the defaults above. */
void vq_opts_default(struct vq_opts *o);

struct vq_result {
	uint32_t n_points;        /* axes trained on */
	uint32_t n_codewords;     /* K = min(N_rs, n_points) */
	uint32_t n_selected;      /* non-empty cells = entries of selected[] */
	float codebook[VQ_MAX_CODEBOOK][3];   /* unit codevectors, flipped to z >= 0 */
	uint32_t count[VQ_MAX_CODEBOOK];      /* axes in each cell */
	int32_t nearest[VQ_MAX_CODEBOOK];     /* per cell: input index of its member with the
	                                         largest |a . c| (ties: lower index); -1 if empty */
	uint32_t selected[VQ_MAX_CODEBOOK];   /* the nearest[] of the non-empty cells, ascending */
	double distortion;        /* mean over the axes of d^2 to their codevector, final */
	uint32_t stages;          /* splitting stages run (1 for K = 1; 0 when n <= N_rs) */
	uint32_t iterations;      /* Lloyd iterations in all stages */
	int converged;            /* 1 if every stage met its tolerance, 0 if one hit max_iter */
	/* work done, for the benchmark: */
	uint64_t tightened;       /* axis visits the float test could not clear (redone in double) */
	uint64_t scanned;         /* of those, axes compared with several codevectors */
	uint64_t dots;            /* double-precision axis-codevector dot products in assignments */
};

/* private: per-cell constants of the float bound test (vq.c) */
struct vq_cellc {
	float cx, cy, cz;   /* the codevector */
	float dl, rh, hs;   /* neighbourhood displacement, radius, half separation */
	float k1, k0;       /* sqrt(x) <= k1 x + k0 near the cell's typical distance */
};

/* Axis storage. The arrays indexed by axis or slot live in memory the caller binds to
 * the workspace (vq_workspace_init), sized for the most axes it will train on: a
 * calibration trains on a sample of a few thousand axes (calib.h), a benchmark on
 * half a million, with the same code. Slots: the axes plus the slack of the cell
 * segments. */
#define VQ_SLOTS(n) ((size_t)(n) + (size_t)(n) / 4 + 5 * ((size_t)(n) / 16) + 8 * (size_t)VQ_MAX_CODEBOOK)
#define VQ_SCRATCH(n) (2 * (size_t)(n) > VQ_SLOTS(n) ? 2 * (size_t)(n) : VQ_SLOTS(n))
#define VQ_ALIGN16(b) (((size_t)(b) + 15) & ~(size_t)15)
/* bytes of storage for n axes (14 arrays, each 16-byte aligned): about 70 n + 300 KiB */
#define VQ_STORAGE_BYTES(n)                                                               \
	(5 * VQ_ALIGN16(4 * VQ_SLOTS(n)) + VQ_ALIGN16(4 * VQ_SLOTS(n)) +                  \
	 2 * VQ_ALIGN16(2 * VQ_SLOTS(n)) + VQ_ALIGN16(4 * VQ_SCRATCH(n)) +                \
	 3 * VQ_ALIGN16(4 * (size_t)(n)) + 2 * VQ_ALIGN16(2 * (size_t)(n)) + 16)

/* Scratch of vq_train. Its members are private to vq.c except those marked readable,
 * valid after a successful vq_train until the next call with the same workspace
 * (bad_index: after EC_ENUMERIC). About 1.2 MiB of its own, plus the bound storage. */
struct vq_workspace {
	/* readable after success: */
	uint16_t *cell;                   /* cell[i]: codevector index of axis i (in storage) */
	uint32_t n_history;               /* entries in history[] (capped at VQ_MAX_HISTORY) */
	double history[VQ_MAX_HISTORY];   /* mean d^2 after each Lloyd iteration's centroid step */
	uint32_t history_k[VQ_MAX_HISTORY];   /* codebook size during that iteration */
	uint32_t bad_index;   /* after EC_ENUMERIC: index of the first invalid axis */
	uint32_t cap;         /* axes the bound storage holds (0: none bound) */

	/* private: the axes in slots, grouped by cell (see vq_train.c), in the storage */
	float *px, *py, *pz;              /* sign-aligned axis */
	float *lb;                        /* lower bound of d(axis, cw[j]), j not its cell nor sj2 */
	uint32_t *sid;                    /* input index of the axis in the slot */
	uint16_t *scell;                  /* its cell */
	uint16_t *sj2;                    /* the runner-up codevector (its cell: none) */
	float *l2;                        /* lower bound of d(axis, cw[sj2]) */
	uint32_t *slot_of;                /* slot of input axis i */
	uint32_t *scratch;                /* doubtful slots (from 0), then grouped by cell (from
	                                     cap); or the slots' destinations while regrouping */
	uint32_t *move_id;                /* the moves of a step: input index, new cell */
	uint16_t *move_to;
	uint32_t seg[VQ_MAX_CODEBOOK + 1];    /* first slot of each cell; seg[K]: overflow */
	uint32_t live[VQ_MAX_CODEBOOK];       /* slots in use from seg[a] on */
	uint32_t n_ovf;                   /* axes in the overflow slots after seg[K] */
	struct vq_cellc cc[VQ_MAX_CODEBOOK];
	double cw[VQ_MAX_CODEBOOK][3];    /* codevectors (unit, double) */
	double cwx[VQ_MAX_CODEBOOK], cwy[VQ_MAX_CODEBOOK], cwz[VQ_MAX_CODEBOOK];   /* the same, by coordinate */
	float cwxf[VQ_MAX_CODEBOOK], cwyf[VQ_MAX_CODEBOOK], cwzf[VQ_MAX_CODEBOOK];   /* in float (nb_build) */
	float bestf[VQ_MAX_CODEBOOK], rho2f[VQ_MAX_CODEBOOK];   /* nb_build's float scratch */
	double sum[VQ_MAX_CODEBOOK][3];   /* sign-aligned sums of the cells */
	uint32_t cnt[VQ_MAX_CODEBOOK];
	double delta[VQ_MAX_CODEBOOK];    /* displacement of each codevector, last step */
	double half_sep[VQ_MAX_CODEBOOK]; /* half the distance to the nearest other one */
	double radius[VQ_MAX_CODEBOOK];   /* R_a of the doubtful axes of a cell */
	double cell_d[VQ_MAX_CODEBOOK];   /* per-cell distortion (splitting rank) */
	double mom[VQ_MAX_CODEBOOK][6];   /* per-cell second moments xx yy zz xy xz yz (splitting) */
	uint32_t first[VQ_MAX_CODEBOOK + 1];
	uint16_t nbr[VQ_MAX_CODEBOOK][VQ_NB_MAX];   /* codevector neighbourhoods */
	float nbd[VQ_MAX_CODEBOOK][VQ_NB_MAX];    /* their distances (lower bounds) */
	double drift[VQ_MAX_CODEBOOK];    /* displacement since the neighbourhoods were built */
	double hs0[VQ_MAX_CODEBOOK], rho0[VQ_MAX_CODEBOOK];
	double hs_mean;
	float deltaf[VQ_MAX_CODEBOOK];    /* delta[], rounded up to float */
	int nb_valid;
	uint32_t nnb[VQ_MAX_CODEBOOK];
	double rho[VQ_MAX_CODEBOOK], dloc[VQ_MAX_CODEBOOK];
	uint32_t nb[VQ_MAX_CODEBOOK];     /* candidate list of one cell */
	double nbx[VQ_MAX_CODEBOOK], nby[VQ_MAX_CODEBOOK], nbz[VQ_MAX_CODEBOOK];
	double cdt[VQ_MAX_CODEBOOK], cad[VQ_MAX_CODEBOOK];   /* dots with the candidates */
	uint32_t rank[VQ_MAX_CODEBOOK];
	uint64_t rng;
	uint32_t n, k;
	double p2;                        /* sum of |a|^2 over the axes */
};

/* Binds bytes of caller storage at storage (any alignment; VQ_STORAGE_BYTES(n) of it
 * hold n axes) to ws, which then trains on up to ws->cap axes. The storage must outlive
 * the workspace's use; nothing is allocated. Returns EC_OK, or EC_EARG (NULL, or too
 * little storage for one axis), ws untouched then. */
int vq_workspace_init(struct vq_workspace *ws, void *storage, size_t bytes);

/* A workspace with storage for n axes in one object, for static storage:
 *   static VQ_WORKSPACE_WITH(65536) w;  ...  vq_workspace_init(&w.ws, w.storage, sizeof w.storage); */
#define VQ_WORKSPACE_WITH(n)                                                              \
	struct {                                                                          \
		struct vq_workspace ws;                                                   \
		_Alignas(16) unsigned char storage[VQ_STORAGE_BYTES(n)];                  \
	}

/*
 * Trains the codebook on n unit axes and selects one axis per non-empty cell.
 * The axes are read as 3 floats at axes, axes + stride_bytes, ... (so an array of
 * struct ec_motion can be passed as &m[0].axis[0] with stride sizeof(struct ec_motion),
 * and a float[n][3] with stride 3 * sizeof(float)); each must be finite with norm
 * within VQ_UNIT_TOL of 1 (it is renormalized); its sign does not matter.
 * opts may be NULL for the defaults. Deterministic: the same axes, options and seed
 * give the same result on every run (a different seed gives a different codebook of
 * the same quality, as splitting directions differ).
 * Returns EC_OK with *out filled and ws->cell / ws->history valid, or
 *   EC_EARG       ws, axes or out NULL; stride_bytes < 3 floats or not a multiple of
 *                 sizeof(float); codebook_size 0; epsilon or epsilon_split not finite
 *                 or <= 0; max_iter 0
 *   EC_ECAPACITY  n > ws->cap (no storage bound: cap 0), or codebook_size > VQ_MAX_CODEBOOK
 *   EC_ENUMERIC   n == 0 (nothing to quantize), or an axis non-finite or not unit
 *                 (ws->bad_index names the first one)
 *   EC_ESTATE     cancelled: opts->cancel was set before the training ended (the
 *                 arguments are checked first; one Lloyd iteration at most runs
 *                 after the flag is set: about 5 ms for 500,000 axes)
 * and leaves *out untouched on failure (the workspace is scratch and may change).
 */
int vq_train(struct vq_workspace *ws, const float *axes, size_t stride_bytes, uint32_t n,
	     const struct vq_opts *opts, struct vq_result *out);

/* ---- assigning further axes to a trained codebook: a spatial index on the sphere ---- */

/*
 * The nearest codevector of an axis (largest |a . c|, ties to the lower index, the
 * measure of vq_train) without scanning the codebook, for the calibration's one pass
 * over all motions after training on a sample (calib.h).
 * Index: the codebook as 2K points +-c on the unit sphere; the half space z >= 0 (an axis
 * is first flipped there) cut into cubes of side 2/VQ_INDEX_G (grid VQ_INDEX_G x
 * VQ_INDEX_G x VQ_INDEX_G / 2 over [-1, 1]^2 x [0, 1]); each cube that meets the unit
 * sphere lists the points that can be nearest to SOME point of the cube: with m its
 * centre, r its half diagonal and c0 the point nearest m, a point c can be nearest to a
 * p in the cube only if |m - c| <= 2 r + |m - c0| (triangle inequality; for unit
 * points the Euclidean nearest is the one of largest p . c, whatever |p|). The lists
 * are built coarse to fine (cubes of side 1/4 from all points, their 64 children of side
 * 1/16 from the parent's list, and theirs of side 1/64), each when an axis first falls
 * in it, and a look-up is one cube and a few dot
 * products. The lists hold at most
 * VQ_INDEX_ENTRIES entries; a cube whose list does not fit (or that the sphere misses,
 * for an axis far from unit) falls back to the scan of all 2K points: slower, never
 * wrong. Radii are widened by 1e-6 so that a rounding at a cube's face cannot lose a
 * candidate. The result equals the exhaustive search in double (tests/test_vq.c).
 */
#define VQ_INDEX_G 128
#define VQ_INDEX_CELLS (VQ_INDEX_G * VQ_INDEX_G * (VQ_INDEX_G / 2))
#define VQ_INDEX_COARSE ((VQ_INDEX_G / 4) * (VQ_INDEX_G / 4) * (VQ_INDEX_G / 8))
#define VQ_INDEX_TOP ((VQ_INDEX_G / 16) * (VQ_INDEX_G / 16) * (VQ_INDEX_G / 32))
#define VQ_INDEX_ENTRIES (1u << 18)

struct vq_index {
	uint32_t k;                          /* codevectors */
	double px[2 * VQ_MAX_CODEBOOK], py[2 * VQ_MAX_CODEBOOK], pz[2 * VQ_MAX_CODEBOOK];
	                                     /* point 2j: c_j, 2j + 1: -c_j */
	uint32_t off[VQ_INDEX_CELLS];        /* cube q lists entry[off[q] .. + len[q] - 1] */
	uint16_t len[VQ_INDEX_CELLS];        /* 0: scan every point; 0xffff: not built yet */
	uint16_t entry[VQ_INDEX_ENTRIES];    /* point indices, by distance from the cube centre */
	float lo[VQ_INDEX_ENTRIES];          /* that distance minus the cube's radius, rounded
	                                        down (a lower bound of the distance to any point
	                                        of the cube when positive; negative for a point
	                                        within the radius, never clamped to 0) */
	uint32_t coff[VQ_INDEX_COARSE];
	uint16_t clen[VQ_INDEX_COARSE];
	uint16_t centry[VQ_INDEX_ENTRIES];
	uint32_t toff[VQ_INDEX_TOP];
	uint16_t tlen[VQ_INDEX_TOP];
	uint16_t tentry[VQ_INDEX_ENTRIES / 4];
	uint32_t n_entries, n_centries, n_tentries;   /* entries in use */
	double hs2[VQ_MAX_CODEBOOK];         /* per codevector: (half the line distance to the
	                                        nearest other one)^2, rounded down */
	uint32_t n_built, n_full;            /* fine cubes built; of those, scanning all points */
	double best[VQ_MAX_CODEBOOK];        /* vq_index_offer: per codevector the largest |a . c|
	                                        of the axes offered to it, -1 for none yet */
	uint8_t dead[VQ_INDEX_CELLS / 8];    /* vq_index_offer: bit q set once no axis in fine
	                                        cube q can raise the best of its nearest codevector */
	uint8_t first_only[VQ_INDEX_CELLS / 8];   /* bit q: only the first point of cube q's
	                                        list may still be raised (a dot product tells) */
	uint32_t n_dead;                     /* cubes found dead */
};

/* Prepares the index of the codebook that the last successful vq_train on ws produced
 * (its double-precision codevectors); the cubes' lists are built when an axis first
 * falls in them. Returns EC_OK, or EC_EARG (NULL, or ws holds no trained codebook).
 * Cost: O(K) now, O(K) per coarse cube and O(parent list) per cube an axis reaches
 * (hand-held sessions reach a few hundred). */
int vq_index_build(struct vq_index *ix, const struct vq_workspace *ws);

/* The codevector nearest the axis (x, y, z) (either sign), and |a . c| into *dot. The
 * index serves unit axes (|a|^2 within 1e-6 of 1); any other non-zero axis is answered
 * by the scan of the codebook (same answer, K dot products). Builds the axis' cube on
 * first use (so ix is written: one thread per index). The list is scanned in order of
 * distance from the cube centre and left once the next entry's lower bound exceeds the
 * distance to the best point found: about 4 dot products per axis. */
uint32_t vq_index_nearest(struct vq_index *ix, double x, double y, double z, double *dot);

/* The same with a guess: when the axis is nearer to codevector hint than half the
 * distance from hint to every other codevector, hint is the answer (one dot product);
 * else as vq_index_nearest. hint >= k: no guess. Same result as vq_index_nearest. The
 * calibration passes the previous motion's codevector: motions (i, j), (i, j + 1) of
 * a recorded trajectory mostly share a cell. */
uint32_t vq_index_nearest_hint(struct vq_index *ix, double x, double y, double z, uint32_t hint, double *dot);

/*
 * Per codevector the axis nearest it among those whose nearest codevector it is, in one
 * pass over the axes (the calibration's selection): vq_index_build sets best[] to -1;
 * vq_index_offer(ix, a, hint) looks up c, the nearest codevector of a (as
 * vq_index_nearest_hint with *hint, which it then sets to c), and when |a . c| > best[c]
 * (strictly: the first of equal axes stays) records it there and returns c; else it
 * returns VQ_INDEX_NONE. The result is that of calling vq_index_nearest on every axis.
 * Why it is cheaper: once an axis of fine cube q raises nothing, the cube is tested: if
 * for every point P (+-c) in its list no axis of the cube can have p . P > best[c]
 * (with m the cube's centre and r its widened half diagonal, |p - P| >= |m - P| - r, the
 * bound the list keeps in lo[], and p . P = (|p|^2 + 1 - |p - P|^2) / 2), no later axis in the cube can raise a best (the
 * bests only grow), and the cube is marked dead: such axes cost the cube's computation
 * and one bit. A cube where this holds for every point but the first of its list (the
 * one nearest its centre: the cubes around a codevector, which never die) is marked so,
 * and its axes cost one dot product more. On long sessions all but the
 * cubes around the codevectors die within the first rows of motions.
 */
#define VQ_INDEX_NONE UINT32_MAX
uint32_t vq_index_offer(struct vq_index *ix, double x, double y, double z, uint32_t *hint);
/* vq_index_offer on the n axes at axes + k stride_bytes (float x, y, z each, k = 0 ..
 * n - 1) in order; the k of those that raised a best into at[], their codevector into
 * cell[] (n entries each at most), their number returned. The dead-cube test runs in
 * float here: about 20 instructions for an axis of a dead cube. */
uint32_t vq_index_offer_axes(struct vq_index *ix, const float *axes, size_t stride_bytes, uint32_t n,
			     uint32_t *hint, uint32_t *at, uint32_t *cell);

#endif
