/*
 * imgfile_impl.h — the libpng wrapper (png_io.c, the only file that includes <png.h>)
 * behind imgfile.c. Same conventions as imgfile.h.
 */
#ifndef ENDOCAL_IMGFILE_IMPL_H
#define ENDOCAL_IMGFILE_IMPL_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

/* 1 when data starts with the PNG signature */
int png_io_is_png(const uint8_t *data, size_t n);

/* Decodes the PNG in data[0..n) to grey as imgfile.h says; buf NULL or cap too small:
 * size only and EC_ECAPACITY. EC_OK, EC_EPARSE, EC_ECAPACITY, EC_ESYS (out of memory). */
int png_io_read_grey(const uint8_t *data, size_t n, uint8_t *buf, size_t cap, uint32_t *width,
		     uint32_t *height);

/* Writes a grey PNG to f (not closed). EC_OK, EC_ESYS (write failed or out of memory). */
int png_io_write_grey(FILE *f, const uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride);

#endif
