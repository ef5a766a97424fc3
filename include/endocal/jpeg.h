/*
 * jpeg.h — 8-bit grey JPEG decoding and encoding in memory, over libjpeg-turbo's
 * TurboJPEG API (src/io/jpeg.c, the only file that includes <turbojpeg.h>).
 *
 * Used for V4L2 MJPEG frames (src/io/v4l2_source.c: one decoder per camera, created at
 * open, used by the thread that services the camera) and for JPEG image files
 * (imgfile.h). Decoding a colour (YCbCr) JPEG to grey keeps the luma plane Y as it is
 * (the chroma planes are not decoded), the same pixels OpenCV's imread(IMREAD_GRAYSCALE)
 * gives. Motion-JPEG frames without Huffman tables (some USB cameras omit DHT) get the
 * standard tables (libjpeg-turbo does this itself).
 *
 * Threads: a struct jpeg_codec belongs to one thread at a time. Memory: libjpeg's
 * per-image working memory is allocated and freed inside each call (the codec is not for
 * the daemon's real-time loop; the camera is serviced by the capture path, which already
 * copies or converts every frame).
 */
#ifndef ENDOCAL_JPEG_H
#define ENDOCAL_JPEG_H

#include <stddef.h>
#include <stdint.h>

struct jpeg_codec;   /* a TurboJPEG decompressor and compressor: opaque */

/* EC_OK (*out set), EC_EARG (NULL), EC_ESYS (out of memory; *out untouched). */
int jpeg_codec_create(struct jpeg_codec **out);
void jpeg_codec_destroy(struct jpeg_codec *c);   /* NULL is a no-op */

/* The size of the JPEG in data[0..n) from its header. EC_OK, EC_EARG (NULL, n == 0),
 * EC_EPARSE (no JPEG header there). */
int jpeg_size(struct jpeg_codec *c, const uint8_t *data, size_t n, uint32_t *width, uint32_t *height);

/* Decodes data[0..n) to grey straight into grey (row r at grey + r*stride). The frame
 * must be whole: it must start with the SOI marker and end with EOI (trailing zero bytes,
 * a driver's padding, are allowed), else a frame truncated by lost USB packets would be
 * "decoded" with its missing part filled in; and libjpeg's warnings (corrupt entropy
 * data) count as failures too: a damaged frame is dropped, never measured.
 * Returns EC_OK, EC_EARG (NULL, n == 0, stride < width, the JPEG is not width x height),
 * EC_EPARSE (not a whole, clean JPEG; grey may have been partly written). */
int jpeg_decode_grey(struct jpeg_codec *c, const uint8_t *data, size_t n, uint8_t *grey, uint32_t width,
		     uint32_t height, uint32_t stride);

/* Encodes a grey image (row r at grey + r*stride) as a baseline greyscale JPEG of the
 * given quality (1..100). *out (size *n) is allocated by the library: free it with
 * jpeg_free. Returns EC_OK, EC_EARG (NULL, zero size, stride < width, quality out of
 * range), EC_ESYS (the encoder failed: out of memory). */
int jpeg_encode_grey(struct jpeg_codec *c, const uint8_t *grey, uint32_t width, uint32_t height,
		     uint32_t stride, int quality, uint8_t **out, size_t *n);
void jpeg_free(uint8_t *buf);   /* NULL is a no-op */

#endif
