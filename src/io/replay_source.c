/*
 * replay_source.c — a recorded session played back as an image source: a directory of
 * PNG/JPEG/PGM frames and a time-stamp list ("<t_ns> <file>" per line). Frames are decoded
 * by imgfile_read (imgfile.h) in the producer thread of the ring, once each,
 * straight into the ring slot. REALTIME pacing rebases the stamps onto CLOCK_MONOTONIC
 * (frame k due at now0 + t_k - t_0, stamped so) and honours their spacing; FREE hands the
 * frames out as fast as they are released, with the recorded stamps.
 */
#include <errno.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "endocal/ec.h"
#include "endocal/imgfile.h"
#include "endocal/image_source.h"
#include "image_source_impl.h"

struct replay_src {
	struct image_source base;
	struct image_replay_config cfg;
	char dir[4096];
	uint32_t n;
	int64_t *t_ns;
	char **file;
	int64_t rebase_ns;   /* added to recorded stamps (REALTIME) */
	int64_t loop_span_ns;
	struct image_ring ring;
};

static int fail(char *err, int rc, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static int fail(char *err, int rc, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err, IMAGE_ERR_LEN, fmt, ap);
		va_end(ap);
	}
	return rc;
}

static void replay_free(struct replay_src *s)
{
	if (s->file)
		for (uint32_t i = 0; i < s->n; i++)
			free(s->file[i]);
	free(s->file);
	free(s->t_ns);
	free(s);
}

/* Parses the list. Returns EC_OK or a status with err naming file and line. */
static int read_list(struct replay_src *s, const char *path, char *err)
{
	FILE *f = fopen(path, "r");
	if (!f)
		return fail(err, errno == ENOENT ? EC_ENOTFOUND : EC_ESYS, "%s: %s", path, strerror(errno));
	char line[4096 + 64];
	uint32_t cap = 0, lineno = 0;
	int rc = EC_OK;
	while (fgets(line, sizeof line, f)) {
		lineno++;
		size_t len = strlen(line);
		if (len == sizeof line - 1 && line[len - 1] != '\n') {
			rc = fail(err, EC_EPARSE, "%s:%u: line too long", path, lineno);
			break;
		}
		char *p = line;
		while (*p == ' ' || *p == '\t')
			p++;
		if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0')
			continue;
		char *end;
		errno = 0;
		long long t = strtoll(p, &end, 10);
		if (end == p || errno || (*end != ' ' && *end != '\t')) {
			rc = fail(err, EC_EPARSE, "%s:%u: expected \"<t_ns> <file>\" with an integer time stamp", path,
				  lineno);
			break;
		}
		while (*end == ' ' || *end == '\t')
			end++;
		char *name = end;
		while (*end && *end != '\n' && *end != '\r' && *end != ' ' && *end != '\t')
			end++;
		char *rest = end;
		while (*rest == ' ' || *rest == '\t' || *rest == '\r' || *rest == '\n')
			rest++;
		if (end == name || *rest != '\0') {
			rc = fail(err, EC_EPARSE, "%s:%u: expected \"<t_ns> <file>\" (one file name without spaces)", path,
				  lineno);
			break;
		}
		*end = '\0';
		if (s->n > 0 && t <= s->t_ns[s->n - 1]) {
			rc = fail(err, EC_EPARSE, "%s:%u: time stamp %lld is not after the previous one (%" PRId64 ")",
				  path, lineno, t, s->t_ns[s->n - 1]);
			break;
		}
		if (s->n >= IMAGE_REPLAY_MAX) {
			rc = fail(err, EC_ECAPACITY, "%s:%u: more than %d frames", path, lineno, IMAGE_REPLAY_MAX);
			break;
		}
		if (s->n == cap) {
			cap = cap ? 2 * cap : 64;
			int64_t *nt = realloc(s->t_ns, cap * sizeof *nt);
			if (nt)
				s->t_ns = nt;
			char **nf = realloc(s->file, cap * sizeof *nf);
			if (nf)
				s->file = nf;
			if (!nt || !nf) {
				rc = fail(err, EC_ESYS, "%s: out of memory", path);
				break;
			}
		}
		s->t_ns[s->n] = t;
		s->file[s->n] = strdup(name);
		if (!s->file[s->n]) {
			rc = fail(err, EC_ESYS, "%s: out of memory", path);
			break;
		}
		s->n++;
	}
	if (rc == EC_OK && ferror(f))
		rc = fail(err, EC_ESYS, "%s: read error", path);
	fclose(f);
	if (rc == EC_OK && s->n == 0)
		rc = fail(err, EC_EPARSE, "%s: no frames listed", path);
	return rc;
}

static int64_t replay_stamp(const struct replay_src *s, uint64_t k)
{
	uint64_t lap = k / s->n, i = k % s->n;
	return s->t_ns[i] + (int64_t)lap * s->loop_span_ns + s->rebase_ns;
}

static int64_t replay_due(void *user, uint64_t k)
{
	struct replay_src *s = user;
	if (!s->cfg.loop && k >= s->n)
		return INT64_MIN;
	return replay_stamp(s, k);
}

static int replay_produce(void *user, uint64_t k, int64_t due_ns, uint8_t *grey, struct image_frame *meta, char *msg)
{
	struct replay_src *s = user;
	(void)due_ns;
	if (!s->cfg.loop && k >= s->n)
		return 1;
	const char *name = s->file[k % s->n];
	char path[8192];
	snprintf(path, sizeof path, "%s/%s", s->dir, name);
	uint32_t w = 0, h = 0;
	int rc = imgfile_read(path, grey, (size_t)s->base.width * s->base.height, &w, &h);
	if (rc == EC_OK && (w != s->base.width || h != s->base.height))
		rc = EC_ECAPACITY;
	if (rc != EC_OK) {
		if (rc == EC_ECAPACITY)
			snprintf(msg, IMAGE_ERR_LEN, "%.160s: %ux%u, but the session's frames are %ux%u", path, w, h,
				 s->base.width, s->base.height);
		else
			snprintf(msg, IMAGE_ERR_LEN, "%.180s: %s", path, ec_strerror(rc));
		return rc;
	}
	meta->t_mono_ns = replay_stamp(s, k);
	return 0;
}

static int replay_take(struct image_source *b, struct image_frame *out)
{
	return image_ring_take(b, &((struct replay_src *)b)->ring, out);
}

static int replay_release(struct image_source *b, const struct image_frame *f)
{
	return image_ring_release(b, &((struct replay_src *)b)->ring, f);
}

static void replay_close(struct image_source *b)
{
	struct replay_src *s = (struct replay_src *)b;
	image_ring_stop(b, &s->ring);
	replay_free(s);
}

static const struct image_source_ops replay_ops = {replay_take, replay_release, NULL, replay_close};

int image_source_open_replay(const struct image_replay_config *cfg, struct image_source **out, char *err)
{
	if (!cfg || !out || !cfg->dir || (cfg->pacing != IMAGE_PACE_REALTIME && cfg->pacing != IMAGE_PACE_FREE))
		return fail(err, EC_EARG, "replay: a directory and a pacing (REALTIME or FREE) are needed");
	if (strlen(cfg->dir) >= 4096)
		return fail(err, EC_EARG, "replay: directory name too long");
	struct stat st;
	if (stat(cfg->dir, &st) != 0 || !S_ISDIR(st.st_mode))
		return fail(err, EC_ENOTFOUND, "%s: no such directory", cfg->dir);
	struct replay_src *s = calloc(1, sizeof *s);
	if (!s)
		return fail(err, EC_ESYS, "replay: out of memory");
	s->cfg = *cfg;
	snprintf(s->dir, sizeof s->dir, "%s", cfg->dir);
	s->cfg.dir = s->dir;
	s->cfg.stamps = NULL;
	char list[8192];
	if (cfg->stamps)
		snprintf(list, sizeof list, "%s", cfg->stamps);
	else
		snprintf(list, sizeof list, "%s/stamps.txt", cfg->dir);
	int rc = read_list(s, list, err);
	if (rc) {
		replay_free(s);
		return rc;
	}
	/* the first frame fixes the size */
	char path[8192];
	snprintf(path, sizeof path, "%s/%s", s->dir, s->file[0]);
	uint32_t w = 0, h = 0;
	rc = imgfile_read(path, NULL, 0, &w, &h);
	if (rc != EC_ECAPACITY) {
		replay_free(s);
		return fail(err, rc == EC_OK ? EC_EPARSE : rc, "%s: %s", path, ec_strerror(rc == EC_OK ? EC_EPARSE : rc));
	}
	if ((uint64_t)w * h > IMAGE_MAX_PIXELS || w == 0 || h == 0) {
		replay_free(s);
		return fail(err, EC_ECAPACITY, "%s: %ux%u is larger than IMAGE_MAX_PIXELS", path, w, h);
	}
	/* mean spacing continues the stamps over a loop */
	s->loop_span_ns = s->t_ns[s->n - 1] - s->t_ns[0] + (s->n > 1 ? (s->t_ns[s->n - 1] - s->t_ns[0]) / (s->n - 1) : 33333333);
	if (cfg->pacing == IMAGE_PACE_REALTIME)
		s->rebase_ns = image_now_ns() - s->t_ns[0];
	s->base.ops = &replay_ops;
	s->base.fd = -1;
	s->base.state = IMAGE_SOURCE_STREAMING;
	s->base.deadline_ns = INT64_MAX;
	s->base.width = w;
	s->base.height = h;
	rc = image_ring_start(&s->base, &s->ring, w, h, cfg->pacing, replay_produce, replay_due, s);
	if (rc) {
		fail(err, rc, "%s", s->base.err);
		replay_free(s);
		return rc;
	}
	*out = &s->base;
	return EC_OK;
}
