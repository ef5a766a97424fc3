/*
 * png_io.c — grey PNG through libpng 1.6 (imgfile_impl.h): the only file that includes
 * <png.h>. The read transforms are those of OpenCV's PNG decoder for IMREAD_GRAYSCALE,
 * so a colour PNG gives the same grey pixels as before (imgfile.h). libpng's messages
 * never reach stderr: errors jump back here and become return codes.
 */
#include "imgfile_impl.h"
#include "endocal/ec.h"
#include "endocal/imgfile.h"

#include <png.h>
#include <stdlib.h>
#include <string.h>

static void on_error(png_structp p, png_const_charp msg)
{
	(void)msg;
	png_longjmp(p, 1);
}

static void on_warning(png_structp p, png_const_charp msg)
{
	(void)p;
	(void)msg;
}

int png_io_is_png(const uint8_t *data, size_t n)
{
	return n >= 8 && png_sig_cmp(data, 0, 8) == 0;
}

struct mem_reader {
	const uint8_t *data;
	size_t n, at;
};

static void mem_read(png_structp p, png_bytep out, png_size_t len)
{
	struct mem_reader *m = png_get_io_ptr(p);
	if (len > m->n - m->at)
		png_error(p, "truncated");
	memcpy(out, m->data + m->at, len);
	m->at += len;
}

int png_io_read_grey(const uint8_t *data, size_t n, uint8_t *buf, size_t cap, uint32_t *width,
		     uint32_t *height)
{
	png_structp p = png_create_read_struct(PNG_LIBPNG_VER_STRING, NULL, on_error, on_warning);
	if (!p)
		return EC_ESYS;
	png_infop info = png_create_info_struct(p);
	png_bytep *volatile rows = NULL;
	volatile int rc = EC_EPARSE;
	struct mem_reader m = {data, n, 0};
	if (!info) {
		rc = EC_ESYS;
		goto out;
	}
	if (setjmp(png_jmpbuf(p)))
		goto out;
	png_set_read_fn(p, &m, mem_read);
	png_read_info(p, info);
	png_uint_32 w = png_get_image_width(p, info), h = png_get_image_height(p, info);
	int depth = png_get_bit_depth(p, info), type = png_get_color_type(p, info);
	if (w == 0 || h == 0 || w > IMGFILE_MAX_SIDE || h > IMGFILE_MAX_SIDE)
		goto out;
	if (!buf || cap < (size_t)w * h) {
		*width = w;
		*height = h;
		rc = EC_ECAPACITY;
		goto out;
	}
	png_set_strip_16(p);
	png_set_strip_alpha(p);
	if (type == PNG_COLOR_TYPE_PALETTE)
		png_set_palette_to_rgb(p);
	if ((type & PNG_COLOR_MASK_COLOR) == 0 && depth < 8)
		png_set_expand_gray_1_2_4_to_8(p);
	if ((type & PNG_COLOR_MASK_COLOR) || type == PNG_COLOR_TYPE_PALETTE)
		png_set_rgb_to_gray(p, 1, 0.299, 0.587);
	png_set_interlace_handling(p);
	png_read_update_info(p, info);
	if (png_get_channels(p, info) != 1 || png_get_bit_depth(p, info) != 8 || png_get_rowbytes(p, info) != w)
		goto out;
	rows = malloc(h * sizeof *rows);
	if (!rows) {
		rc = EC_ESYS;
		goto out;
	}
	for (png_uint_32 r = 0; r < h; r++)
		rows[r] = buf + (size_t)r * w;
	png_read_image(p, rows);
	png_read_end(p, NULL);
	*width = w;
	*height = h;
	rc = EC_OK;
out:
	free(rows);
	png_destroy_read_struct(&p, info ? &info : NULL, NULL);
	return rc;
}

int png_io_write_grey(FILE *f, const uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride)
{
	png_structp p = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, on_error, on_warning);
	if (!p)
		return EC_ESYS;
	png_infop info = png_create_info_struct(p);
	if (!info || setjmp(png_jmpbuf(p))) {
		png_destroy_write_struct(&p, info ? &info : NULL);
		return EC_ESYS;
	}
	png_init_io(p, f);
	/* fast: a rendered session writes hundreds of frames; the files stay lossless */
	png_set_compression_level(p, 1);
	png_set_IHDR(p, info, width, height, 8, PNG_COLOR_TYPE_GRAY, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
		     PNG_FILTER_TYPE_DEFAULT);
	png_write_info(p, info);
	for (uint32_t r = 0; r < height; r++)
		png_write_row(p, grey + (size_t)r * stride);
	png_write_end(p, NULL);
	png_destroy_write_struct(&p, &info);
	return EC_OK;
}
