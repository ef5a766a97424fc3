/*
 * imgfile.c — grey image files (imgfile.h): the whole file is read into memory, its first
 * bytes pick the decoder (PNG: png_io.c; JPEG: jpeg.c; PGM: here), and writes go to a
 * temporary file renamed over the name.
 */
#include "endocal/imgfile.h"
#include "endocal/ec.h"
#include "endocal/jpeg.h"
#include "imgfile_impl.h"

#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

/* the file's bytes (malloc'd) */
static int slurp(const char *path, uint8_t **data, size_t *n)
{
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	if (fd < 0)
		return errno == ENOENT ? EC_ENOTFOUND : EC_ESYS;
	struct stat st;
	if (fstat(fd, &st) != 0) {
		int e = errno;
		close(fd);
		errno = e;
		return EC_ESYS;
	}
	if (!S_ISREG(st.st_mode) || st.st_size <= 0 || (uint64_t)st.st_size > IMGFILE_MAX_BYTES) {
		close(fd);
		return EC_EPARSE;
	}
	size_t len = (size_t)st.st_size, got = 0;
	uint8_t *d = malloc(len);
	if (!d) {
		close(fd);
		return EC_ESYS;
	}
	while (got < len) {
		ssize_t r = read(fd, d + got, len - got);
		if (r < 0 && errno == EINTR)
			continue;
		if (r <= 0) {
			int e = r < 0 ? errno : EIO;
			free(d);
			close(fd);
			errno = e;
			return EC_ESYS;
		}
		got += (size_t)r;
	}
	close(fd);
	*data = d;
	*n = len;
	return EC_OK;
}

/* ---- PGM (Netpbm P5 binary, P2 ASCII) ---------------------------------------------- */

/* the next header number after whitespace and '#' comments; -1 when there is none */
static long pnm_number(const uint8_t *d, size_t n, size_t *at)
{
	size_t i = *at;
	for (;;) {
		while (i < n && isspace(d[i]))
			i++;
		if (i < n && d[i] == '#') {
			while (i < n && d[i] != '\n')
				i++;
			continue;
		}
		break;
	}
	if (i >= n || !isdigit(d[i]))
		return -1;
	long v = 0;
	while (i < n && isdigit(d[i])) {
		v = v * 10 + (d[i] - '0');
		if (v > 1000000)
			return -1;
		i++;
	}
	*at = i;
	return v;
}

static int pgm_read(const uint8_t *d, size_t n, uint8_t *buf, size_t cap, uint32_t *width, uint32_t *height)
{
	int ascii = d[1] == '2';
	size_t at = 2;
	long w = pnm_number(d, n, &at), h = pnm_number(d, n, &at), maxval = pnm_number(d, n, &at);
	if (w <= 0 || h <= 0 || w > IMGFILE_MAX_SIDE || h > IMGFILE_MAX_SIDE || maxval <= 0 || maxval > 65535)
		return EC_EPARSE;
	size_t npx = (size_t)w * (size_t)h, bps = maxval > 255 ? 2 : 1;
	if (!ascii) {
		/* exactly one whitespace byte ends the header of a binary PGM */
		if (at >= n || !isspace(d[at]))
			return EC_EPARSE;
		at++;
		if (n - at < npx * bps)
			return EC_EPARSE;
	}
	if (!buf || cap < npx) {
		*width = (uint32_t)w;
		*height = (uint32_t)h;
		return EC_ECAPACITY;
	}
	for (size_t k = 0; k < npx; k++) {
		long v;
		if (ascii)
			v = pnm_number(d, n, &at);
		else if (bps == 2)
			v = (long)d[at + 2 * k] << 8 | d[at + 2 * k + 1];   /* big-endian */
		else
			v = d[at + k];
		if (v < 0 || v > maxval)
			return EC_EPARSE;
		buf[k] = (uint8_t)(maxval == 255 ? v : (v * 255 + maxval / 2) / maxval);
	}
	*width = (uint32_t)w;
	*height = (uint32_t)h;
	return EC_OK;
}

static int jpeg_read(const uint8_t *d, size_t n, uint8_t *buf, size_t cap, uint32_t *width, uint32_t *height)
{
	struct jpeg_codec *c;
	int rc = jpeg_codec_create(&c);
	if (rc)
		return rc;
	uint32_t w, h;
	rc = jpeg_size(c, d, n, &w, &h);
	if (rc == EC_OK && (w > IMGFILE_MAX_SIDE || h > IMGFILE_MAX_SIDE))
		rc = EC_EPARSE;
	if (rc == EC_OK && (!buf || cap < (size_t)w * h)) {
		*width = w;
		*height = h;
		rc = EC_ECAPACITY;
	}
	if (rc == EC_OK) {
		rc = jpeg_decode_grey(c, d, n, buf, w, h, w);
		if (rc == EC_OK) {
			*width = w;
			*height = h;
		} else {
			rc = EC_EPARSE;
		}
	}
	jpeg_codec_destroy(c);
	return rc;
}

int imgfile_read(const char *path, uint8_t *buf, size_t cap, uint32_t *width, uint32_t *height)
{
	if (!path || !width || !height)
		return EC_EARG;
	uint8_t *d;
	size_t n;
	int rc = slurp(path, &d, &n);
	if (rc)
		return rc;
	if (png_io_is_png(d, n))
		rc = png_io_read_grey(d, n, buf, cap, width, height);
	else if (n >= 3 && d[0] == 0xff && d[1] == 0xd8 && d[2] == 0xff)
		rc = jpeg_read(d, n, buf, cap, width, height);
	else if (n >= 3 && d[0] == 'P' && (d[1] == '5' || d[1] == '2') && isspace(d[2]))
		rc = pgm_read(d, n, buf, cap, width, height);
	else
		rc = EC_EPARSE;
	free(d);
	return rc;
}

/* ---- writing ------------------------------------------------------------------------ */

enum kind { K_NONE, K_PNG, K_JPEG, K_PGM };

static enum kind kind_of(const char *path)
{
	const char *dot = strrchr(path, '.');
	if (!dot || strchr(dot, '/'))
		return K_NONE;
	if (!strcasecmp(dot, ".png"))
		return K_PNG;
	if (!strcasecmp(dot, ".jpg") || !strcasecmp(dot, ".jpeg"))
		return K_JPEG;
	if (!strcasecmp(dot, ".pgm"))
		return K_PGM;
	return K_NONE;
}

static int write_body(FILE *f, enum kind k, const uint8_t *grey, uint32_t w, uint32_t h, uint32_t stride)
{
	if (k == K_PNG)
		return png_io_write_grey(f, grey, w, h, stride);
	if (k == K_PGM) {
		if (fprintf(f, "P5\n%u %u\n255\n", w, h) < 0)
			return EC_ESYS;
		for (uint32_t r = 0; r < h; r++)
			if (fwrite(grey + (size_t)r * stride, 1, w, f) != w)
				return EC_ESYS;
		return EC_OK;
	}
	struct jpeg_codec *c;
	int rc = jpeg_codec_create(&c);
	if (rc)
		return rc;
	uint8_t *out = NULL;
	size_t n = 0;
	rc = jpeg_encode_grey(c, grey, w, h, stride, 95, &out, &n);
	if (rc == EC_OK && fwrite(out, 1, n, f) != n)
		rc = EC_ESYS;
	jpeg_free(out);
	jpeg_codec_destroy(c);
	return rc;
}

int imgfile_write(const char *path, const uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride)
{
	if (!path || !path[0] || !grey || width == 0 || height == 0 || width > IMGFILE_MAX_SIDE ||
	    height > IMGFILE_MAX_SIDE || stride < width)
		return EC_EARG;
	enum kind k = kind_of(path);
	if (k == K_NONE)
		return EC_EARG;
	/* the temporary name: the target's plus pid and a counter, created exclusively with
	 * mode 0666 less the umask (mkstemp's 0600 would make the image private) */
	static _Atomic unsigned seq;
	size_t len = strlen(path);
	char *tmp = malloc(len + 40);
	if (!tmp)
		return EC_ESYS;
	snprintf(tmp, len + 40, "%s.tmp%ld.%u", path, (long)getpid(), seq++);
	int fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
	if (fd < 0) {
		int e = errno;
		free(tmp);
		errno = e;
		return EC_ESYS;
	}
	FILE *f = fdopen(fd, "wb");
	if (!f) {
		int e = errno;
		close(fd);
		unlink(tmp);
		free(tmp);
		errno = e;
		return EC_ESYS;
	}
	int rc = write_body(f, k, grey, width, height, stride);
	int e = errno;
	if (fclose(f) != 0 && rc == EC_OK)
		rc = EC_ESYS, e = errno;
	if (rc == EC_OK && rename(tmp, path) != 0)
		rc = EC_ESYS, e = errno;
	if (rc != EC_OK)
		unlink(tmp);
	free(tmp);
	errno = e;
	return rc;
}
