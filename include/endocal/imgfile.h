/*
 * imgfile.h — 8-bit grey image files: PNG (libpng), JPEG (TurboJPEG, jpeg.h) and binary
 * or ASCII PGM (our own reader/writer), for the offline commands (`endocal pose`,
 * `intrinsics`, `render`) and the replay camera source. Not OpenCV's imgcodecs: that
 * library alone maps ~140 shared libraries (GDAL, poppler, OpenEXR, ...) into every
 * process that links it (docs/architecture.md, "Shared libraries").
 *
 * Reading: the format is told by the file's first bytes (not its name); colour is made
 * grey the way OpenCV's imread(IMREAD_GRAYSCALE) does it: JPEG keeps its luma Y; PNG
 * RGB(A) and palette images go through libpng's rgb_to_gray with 0.299 R + 0.587 G +
 * 0.114 B, alpha is dropped, 16-bit samples keep their high byte, 1/2/4-bit grey is
 * expanded; PGM with maxval below 255 is scaled to 0..255, above 255 (16-bit) too.
 * Images up to IMGFILE_MAX_SIDE pixels a side.
 *
 * Writing: PNG (lossless), JPEG (quality 95) or binary PGM by the name's extension,
 * atomically (a temporary file in the same directory, renamed over the name), so a
 * reader never sees half a frame.
 */
#ifndef ENDOCAL_IMGFILE_H
#define ENDOCAL_IMGFILE_H

#include <stddef.h>
#include <stdint.h>

#define IMGFILE_MAX_SIDE 16384
#define IMGFILE_MAX_BYTES (256u << 20)   /* larger files are refused (EC_EPARSE) */

/* Reads an image file as 8-bit grey into buf (row stride = width). If buf is NULL or cap
 * is too small, only *width and *height are set and EC_ECAPACITY returned (so a caller
 * can size its buffer). Returns EC_OK, EC_ENOTFOUND (no such file), EC_ESYS (cannot read
 * it: errno kept), EC_EPARSE (not a PNG, JPEG or PGM, or a damaged or oversized one),
 * EC_ECAPACITY, EC_EARG (NULL path/width/height). */
int imgfile_read(const char *path, uint8_t *buf, size_t cap, uint32_t *width, uint32_t *height);

/* Writes a grey image (row r at grey + r*stride) as PNG, JPEG or PGM by the file name's
 * extension (.png .jpg .jpeg .pgm, any case). Returns EC_OK, EC_EARG (NULL, empty, side
 * above IMGFILE_MAX_SIDE, stride < width, another extension), EC_ESYS (cannot create,
 * write or rename: errno kept; no file is left behind). */
int imgfile_write(const char *path, const uint8_t *grey, uint32_t width, uint32_t height, uint32_t stride);

#endif
