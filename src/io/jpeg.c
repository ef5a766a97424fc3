/*
 * jpeg.c — grey JPEG in memory over TurboJPEG (jpeg.h): the only file that includes
 * <turbojpeg.h>. libjpeg-turbo 2.1 (Debian 12): the tj* functions of API version 2.
 */
#include "endocal/jpeg.h"
#include "endocal/ec.h"

#include <stdlib.h>
#include <turbojpeg.h>

struct jpeg_codec {
	tjhandle dec;
	tjhandle enc;   /* created on first use: a camera only decodes */
};

int jpeg_codec_create(struct jpeg_codec **out)
{
	if (!out)
		return EC_EARG;
	struct jpeg_codec *c = calloc(1, sizeof *c);
	if (!c)
		return EC_ESYS;
	c->dec = tjInitDecompress();
	if (!c->dec) {
		free(c);
		return EC_ESYS;
	}
	*out = c;
	return EC_OK;
}

void jpeg_codec_destroy(struct jpeg_codec *c)
{
	if (!c)
		return;
	tjDestroy(c->dec);
	if (c->enc)
		tjDestroy(c->enc);
	free(c);
}

int jpeg_size(struct jpeg_codec *c, const uint8_t *data, size_t n, uint32_t *width, uint32_t *height)
{
	if (!c || !data || n == 0 || n > 0xffffffffu || !width || !height)
		return EC_EARG;
	/* a stream of tables only (SOI ... EOI, no frame) returns 0 and leaves the outputs
	 * as they were: start them at 0 so that it counts as "no JPEG" */
	int w = 0, h = 0, sub = -1, cs = -1;
	if (tjDecompressHeader3(c->dec, data, (unsigned long)n, &w, &h, &sub, &cs) != 0 || w <= 0 || h <= 0)
		return EC_EPARSE;
	*width = (uint32_t)w;
	*height = (uint32_t)h;
	return EC_OK;
}

/* SOI at the start, EOI at the end (after any zero padding) */
static int whole_frame(const uint8_t *d, size_t n)
{
	size_t end = n;
	while (end > 2 && d[end - 1] == 0)
		end--;
	return n >= 4 && d[0] == 0xff && d[1] == 0xd8 && d[end - 2] == 0xff && d[end - 1] == 0xd9;
}

int jpeg_decode_grey(struct jpeg_codec *c, const uint8_t *data, size_t n, uint8_t *grey, uint32_t width,
		     uint32_t height, uint32_t stride)
{
	if (!c || !data || !grey || n == 0 || width == 0 || height == 0 || stride < width || n > 0xffffffffu ||
	    width > 65535 || height > 65535)
		return EC_EARG;
	if (!whole_frame(data, n))
		return EC_EPARSE;
	uint32_t w, h;
	int rc = jpeg_size(c, data, n, &w, &h);
	if (rc)
		return rc;
	if (w != width || h != height)
		return EC_EARG;
	/* TJFLAG_STOPONWARNING: corrupt data stops the decode (and fails) instead of a warning */
	if (tjDecompress2(c->dec, data, (unsigned long)n, grey, (int)width, (int)stride, (int)height, TJPF_GRAY,
			  TJFLAG_STOPONWARNING) != 0)
		return EC_EPARSE;
	return EC_OK;
}

int jpeg_encode_grey(struct jpeg_codec *c, const uint8_t *grey, uint32_t width, uint32_t height,
		     uint32_t stride, int quality, uint8_t **out, size_t *n)
{
	if (!c || !grey || !out || !n || width == 0 || height == 0 || stride < width || width > 65535 ||
	    height > 65535 || stride > 0x7fffffffu || quality < 1 || quality > 100)
		return EC_EARG;
	if (!c->enc && !(c->enc = tjInitCompress()))
		return EC_ESYS;
	unsigned char *buf = NULL;
	unsigned long size = 0;
	/* TJFLAG_ACCURATEDCT: libjpeg's default (islow) DCT, as OpenCV's imwrite used; TurboJPEG
	 * would otherwise take the fast, less exact one */
	if (tjCompress2(c->enc, grey, (int)width, (int)stride, (int)height, TJPF_GRAY, &buf, &size, TJSAMP_GRAY,
			quality, TJFLAG_ACCURATEDCT) != 0) {
		tjFree(buf);
		return EC_ESYS;
	}
	*out = buf;
	*n = size;
	return EC_OK;
}

void jpeg_free(uint8_t *buf)
{
	tjFree(buf);
}
