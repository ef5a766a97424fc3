/*
 * test_jpeg.c — the TurboJPEG wrapper (jpeg.h) on real JPEG bytes it encodes itself:
 * the size from the header, decoding into a strided buffer (padding untouched), the
 * whole-frame rule (no EOI: refused; zero padding after EOI: accepted), damaged entropy
 * data refused, a size mismatch, the argument checks, and a colour 4:2:2 MJPEG frame
 * without Huffman tables (as USB cameras send them) decoded to its luma.
 */
#include "ec_test.h"

#include <string.h>

#include "endocal/ec.h"
#include "endocal/jpeg.h"

#define W 64
#define H 48
#define STRIDE 80

static uint8_t img[H * W];

static void make_image(void)
{
	/* smooth (JPEG keeps it within a few grey levels) with a square of contrast */
	for (int r = 0; r < H; r++)
		for (int c = 0; c < W; c++)
			img[r * W + c] = (uint8_t)(40 + 2 * c + r + ((r / 16 + c / 16) % 2 ? 60 : 0));
}

static int max_diff(const uint8_t *a, const uint8_t *b, int stride_b)
{
	int m = 0;
	for (int r = 0; r < H; r++)
		for (int c = 0; c < W; c++) {
			int d = abs((int)a[r * W + c] - (int)b[r * stride_b + c]);
			m = d > m ? d : m;
		}
	return m;
}

/* a codec and the test image encoded at the given quality */
static struct jpeg_codec *encoded(int quality, uint8_t **jpg, size_t *n)
{
	make_image();
	struct jpeg_codec *c;
	assert_int_equal(jpeg_codec_create(&c), EC_OK);
	*jpg = NULL;
	*n = 0;
	assert_int_equal(jpeg_encode_grey(c, img, W, H, W, quality, jpg, n), EC_OK);
	return c;
}

static void test_round_trip(void **state)
{
	(void)state;
	uint8_t *jpg;
	size_t n;
	struct jpeg_codec *c = encoded(95, &jpg, &n);
	assert_true(n > 100 && jpg[0] == 0xff && jpg[1] == 0xd8 && jpg[n - 2] == 0xff && jpg[n - 1] == 0xd9);
	uint32_t w = 0, h = 0;
	assert_int_equal(jpeg_size(c, jpg, n, &w, &h), EC_OK);
	assert_int_equal(w, W);
	assert_int_equal(h, H);

	static uint8_t out[H * STRIDE];
	memset(out, 0xa5, sizeof out);
	assert_int_equal(jpeg_decode_grey(c, jpg, n, out, W, H, STRIDE), EC_OK);
	assert_true(max_diff(img, out, STRIDE) <= 8);
	for (int r = 0; r < H; r++)
		for (int k = W; k < STRIDE; k++)
			assert_int_equal(out[r * STRIDE + k], 0xa5);   /* the stride's padding is not written */

	/* a driver's zero padding after EOI is accepted; the same pixels come out */
	static uint8_t padded[8192 + 64];
	assert_true(n + 64 <= sizeof padded);
	memcpy(padded, jpg, n);
	memset(padded + n, 0, 64);
	static uint8_t out2[H * STRIDE];
	memset(out2, 0xa5, sizeof out2);
	assert_int_equal(jpeg_decode_grey(c, padded, n + 64, out2, W, H, STRIDE), EC_OK);
	assert_memory_equal(out, out2, sizeof out);
	jpeg_free(jpg);
	jpeg_codec_destroy(c);
}

static void test_refusals(void **state)
{
	(void)state;
	uint8_t *jpg;
	size_t n;
	struct jpeg_codec *c = encoded(90, &jpg, &n);
	static uint8_t out[H * W];
	/* truncated (lost USB packets): no EOI */
	assert_int_equal(jpeg_decode_grey(c, jpg, n / 2, out, W, H, W), EC_EPARSE);
	/* EOI present but the entropy data cut out of the middle */
	static uint8_t cut[8192];
	size_t half = n / 2;
	memcpy(cut, jpg, half);
	memcpy(cut + half, jpg + n - 2, 2);
	assert_int_equal(jpeg_decode_grey(c, cut, half + 2, out, W, H, W), EC_EPARSE);
	/* another size than the caller's buffer */
	assert_int_equal(jpeg_decode_grey(c, jpg, n, out, W / 2, H, W), EC_EARG);
	assert_int_equal(jpeg_decode_grey(c, jpg, n, out, W, H + 1, W), EC_EARG);
	/* not a JPEG at all (SOI, junk, EOI: libjpeg reads it as a stream of tables only) */
	static const uint8_t junk[] = {0xff, 0xd8, 'n', 'o', 't', 0xff, 0xd9};
	uint32_t w, h;
	assert_int_equal(jpeg_size(c, junk, sizeof junk, &w, &h), EC_EPARSE);
	assert_int_equal(jpeg_decode_grey(c, junk, sizeof junk, out, W, H, W), EC_EPARSE);
	/* arguments */
	assert_int_equal(jpeg_decode_grey(NULL, jpg, n, out, W, H, W), EC_EARG);
	assert_int_equal(jpeg_decode_grey(c, jpg, n, out, W, H, W - 1), EC_EARG);
	assert_int_equal(jpeg_decode_grey(c, jpg, 0, out, W, H, W), EC_EARG);
	assert_int_equal(jpeg_size(c, NULL, n, &w, &h), EC_EARG);
	uint8_t *o2 = NULL;
	size_t n2 = 0;
	assert_int_equal(jpeg_encode_grey(c, img, W, H, W, 0, &o2, &n2), EC_EARG);
	assert_int_equal(jpeg_encode_grey(c, img, W, H, W, 101, &o2, &n2), EC_EARG);
	assert_int_equal(jpeg_encode_grey(c, img, W, H, W - 1, 90, &o2, &n2), EC_EARG);
	assert_null(o2);
	assert_int_equal(jpeg_codec_create(NULL), EC_EARG);
	jpeg_free(jpg);
	jpeg_codec_destroy(c);
	jpeg_codec_destroy(NULL);
	jpeg_free(NULL);
}

/* A 32x16 colour MJPEG frame as USB cameras send them: YCbCr 4:2:2, no Huffman tables
 * (DHT segments cut out: the decoder must use the standard ones). Left half RGB
 * (200,100,50), right half (20,180,240); made once with TurboJPEG (quality 90). */
static const uint8_t mjpeg_422_no_dht[] = {
	0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10, 0x4a, 0x46, 0x49, 0x46, 0x00, 0x01, 0x01, 0x00, 0x00, 0x01,
	0x00, 0x01, 0x00, 0x00, 0xff, 0xdb, 0x00, 0x43, 0x00, 0x03, 0x02, 0x02, 0x03, 0x02, 0x02, 0x03,
	0x03, 0x03, 0x03, 0x04, 0x03, 0x03, 0x04, 0x05, 0x08, 0x05, 0x05, 0x04, 0x04, 0x05, 0x0a, 0x07,
	0x07, 0x06, 0x08, 0x0c, 0x0a, 0x0c, 0x0c, 0x0b, 0x0a, 0x0b, 0x0b, 0x0d, 0x0e, 0x12, 0x10, 0x0d,
	0x0e, 0x11, 0x0e, 0x0b, 0x0b, 0x10, 0x16, 0x10, 0x11, 0x13, 0x14, 0x15, 0x15, 0x15, 0x0c, 0x0f,
	0x17, 0x18, 0x16, 0x14, 0x18, 0x12, 0x14, 0x15, 0x14, 0xff, 0xdb, 0x00, 0x43, 0x01, 0x03, 0x04,
	0x04, 0x05, 0x04, 0x05, 0x09, 0x05, 0x05, 0x09, 0x14, 0x0d, 0x0b, 0x0d, 0x14, 0x14, 0x14, 0x14,
	0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14,
	0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14,
	0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0x14, 0xff, 0xc0,
	0x00, 0x11, 0x08, 0x00, 0x10, 0x00, 0x20, 0x03, 0x01, 0x21, 0x00, 0x02, 0x11, 0x01, 0x03, 0x11,
	0x01, 0xff, 0xda, 0x00, 0x0c, 0x03, 0x01, 0x00, 0x02, 0x11, 0x03, 0x11, 0x00, 0x3f, 0x00, 0xa9,
	0x45, 0x7e, 0x1e, 0x7f, 0x48, 0x1d, 0x45, 0x15, 0xfe, 0x84, 0x1f, 0xe4, 0x61, 0xcb, 0xd1, 0x5f,
	0xe7, 0xb9, 0xfe, 0xb9, 0x9d, 0x45, 0x15, 0xfe, 0x84, 0x1f, 0xe4, 0x61, 0xff, 0xd9};

static void test_colour_mjpeg_without_huffman_tables(void **state)
{
	(void)state;
	struct jpeg_codec *c;
	assert_int_equal(jpeg_codec_create(&c), EC_OK);
	uint8_t g[16 * 32];
	assert_int_equal(jpeg_decode_grey(c, mjpeg_422_no_dht, sizeof mjpeg_422_no_dht, g, 32, 16, 32), EC_OK);
	/* grey is the luma Y = 0.299 R + 0.587 G + 0.114 B: 124.2 left, 139.0 right (away
	 * from the edge, where the DCT rings) */
	for (int r = 0; r < 16; r++)
		for (int k = 0; k < 10; k++) {
			assert_true(abs(g[r * 32 + k] - 124) <= 2);
			assert_true(abs(g[r * 32 + 22 + k] - 139) <= 2);
		}
	jpeg_codec_destroy(c);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_round_trip),
		cmocka_unit_test(test_refusals),
		cmocka_unit_test(test_colour_mjpeg_without_huffman_tables),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
