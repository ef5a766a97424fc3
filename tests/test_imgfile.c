/*
 * test_imgfile.c — grey image files (imgfile.h) on the real filesystem: PNG and PGM
 * round trips bit for bit (from a strided source), JPEG within a few grey levels, the
 * ECAPACITY size query, colour and 16-bit PNGs made grey as OpenCV's imread did (bytes
 * below written by hand with zlib, not by our writer), ASCII PGM with comments and
 * maxval scaling, 16-bit PGM, refusals (no file, not an image, truncated, bad
 * extension), and the atomic write (no temporary left behind, also on failure).
 */
#include "ec_test.h"

#include <dirent.h>
#include <errno.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "endocal/ec.h"
#include "endocal/imgfile.h"

#define W 37
#define H 23
#define STRIDE 40

static char dir[64];
static uint8_t src[H * STRIDE];

static const char *at(const char *name)
{
	static char p[2][400];
	static int k;
	k ^= 1;
	snprintf(p[k], sizeof p[k], "%s/%s", dir, name);
	return p[k];
}

static void put(const char *name, const void *data, size_t n)
{
	FILE *f = fopen(at(name), "wb");
	assert_non_null(f);
	assert_int_equal(fwrite(data, 1, n, f), n);
	fclose(f);
}

static int entries(void)
{
	DIR *d = opendir(dir);
	int n = 0;
	for (struct dirent *e; (e = readdir(d));)
		n += e->d_name[0] != '.';
	closedir(d);
	return n;
}

static int setup(void **state)
{
	(void)state;
	snprintf(dir, sizeof dir, "/tmp/test_imgfile.%d", (int)getpid());
	mkdir(dir, 0700);
	for (int r = 0; r < H; r++)
		for (int c = 0; c < STRIDE; c++)
			src[r * STRIDE + c] = c < W ? (uint8_t)(r * 11 + c * 5) : 0xee;
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	DIR *d = opendir(dir);
	for (struct dirent *e; (e = readdir(d));)
		if (e->d_name[0] != '.')
			unlink(at(e->d_name));
	closedir(d);
	rmdir(dir);
	return 0;
}

static void check_lossless(const char *name)
{
	assert_int_equal(imgfile_write(at(name), src, W, H, STRIDE), EC_OK);
	uint32_t w = 0, h = 0;
	assert_int_equal(imgfile_read(at(name), NULL, 0, &w, &h), EC_ECAPACITY);
	assert_int_equal(w, W);
	assert_int_equal(h, H);
	static uint8_t back[W * H];
	assert_int_equal(imgfile_read(at(name), back, W * H - 1, &w, &h), EC_ECAPACITY);
	assert_int_equal(imgfile_read(at(name), back, sizeof back, &w, &h), EC_OK);
	for (int r = 0; r < H; r++)
		assert_memory_equal(back + r * W, src + r * STRIDE, W);
}

static void test_round_trips(void **state)
{
	(void)state;
	check_lossless("a.png");
	check_lossless("b.PGM");
	assert_int_equal(imgfile_write(at("c.jpeg"), src, W, H, STRIDE), EC_OK);
	static uint8_t back[W * H];
	uint32_t w, h;
	assert_int_equal(imgfile_read(at("c.jpeg"), back, sizeof back, &w, &h), EC_OK);
	assert_int_equal(w, W);
	assert_int_equal(h, H);
	int m = 0;
	for (int r = 0; r < H; r++)
		for (int c = 0; c < W; c++) {
			int d = abs((int)back[r * W + c] - (int)src[r * STRIDE + c]);
			m = d > m ? d : m;
		}
	assert_true(m <= 12);
	/* the format is told by the bytes, not the name */
	assert_int_equal(rename(at("a.png"), at("a.jpg")), 0);
	assert_int_equal(imgfile_read(at("a.jpg"), back, sizeof back, &w, &h), EC_OK);
	assert_int_equal(entries(), 3);   /* a.jpg b.PGM c.jpeg: no temporary file left */
	/* the written file is as readable as any the user writes (umask applies) */
	struct stat st;
	assert_int_equal(stat(at("b.PGM"), &st), 0);
	mode_t um = umask(0);
	umask(um);
	assert_int_equal(st.st_mode & 0777, 0666 & ~um);
}

/* 2x1 RGB (255,0,0) (0,0,255) and 2x1 16-bit grey 0x1234 0xabcd, written with zlib */
static const uint8_t png_rgb[] = {
	0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52, 0x00, 0x00,
	0x00, 0x02, 0x00, 0x00, 0x00, 0x01, 0x08, 0x02, 0x00, 0x00, 0x00, 0x7b, 0x40, 0xe8, 0xdd, 0x00, 0x00, 0x00,
	0x0d, 0x49, 0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0xf8, 0xcf, 0x00, 0x04, 0xff, 0x01, 0x07, 0x00, 0x01, 0xff,
	0xe2, 0x23, 0x9e, 0x59, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82};
static const uint8_t png_g16[] = {
	0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52, 0x00, 0x00,
	0x00, 0x02, 0x00, 0x00, 0x00, 0x01, 0x10, 0x00, 0x00, 0x00, 0x00, 0x81, 0xd9, 0xfc, 0x15, 0x00, 0x00, 0x00,
	0x0d, 0x49, 0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0x10, 0x32, 0x59, 0x7d, 0x16, 0x00, 0x03, 0x0c, 0x01, 0xbf,
	0x6e, 0xb9, 0xc6, 0x5d, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82};

static void test_other_encodings(void **state)
{
	(void)state;
	uint8_t g[4];
	uint32_t w, h;
	put("rgb.png", png_rgb, sizeof png_rgb);
	assert_int_equal(imgfile_read(at("rgb.png"), g, sizeof g, &w, &h), EC_OK);
	assert_int_equal(w, 2);
	assert_int_equal(h, 1);
	assert_true(abs(g[0] - 76) <= 1);   /* 0.299 * 255 */
	assert_true(abs(g[1] - 29) <= 1);   /* 0.114 * 255 */
	put("g16.png", png_g16, sizeof png_g16);
	assert_int_equal(imgfile_read(at("g16.png"), g, sizeof g, &w, &h), EC_OK);
	assert_int_equal(g[0], 0x12);
	assert_int_equal(g[1], 0xab);
	static const char p2[] = "P2\n# a comment\n3 1 # trailing\n15\n0 15\n7\n";
	put("a.pgm", p2, sizeof p2 - 1);
	assert_int_equal(imgfile_read(at("a.pgm"), g, sizeof g, &w, &h), EC_OK);
	assert_int_equal(w, 3);
	assert_int_equal(g[0], 0);
	assert_int_equal(g[1], 255);
	assert_int_equal(g[2], 119);   /* 7/15 of 255, rounded */
	static const uint8_t p5_16[] = {'P', '5', '\n', '2', ' ', '1', '\n', '6', '5', '5', '3', '5', '\n', 0xff, 0xff, 0x80, 0x00};
	put("b.pgm", p5_16, sizeof p5_16);
	assert_int_equal(imgfile_read(at("b.pgm"), g, sizeof g, &w, &h), EC_OK);
	assert_int_equal(g[0], 255);
	assert_int_equal(g[1], 128);
}

static void test_refusals(void **state)
{
	(void)state;
	static uint8_t back[W * H];
	uint32_t w = 7, h = 7;
	assert_int_equal(imgfile_read(at("none.png"), back, sizeof back, &w, &h), EC_ENOTFOUND);
	put("text.png", "not an image", 12);
	assert_int_equal(imgfile_read(at("text.png"), back, sizeof back, &w, &h), EC_EPARSE);
	put("empty.pgm", "", 0);
	assert_int_equal(imgfile_read(at("empty.pgm"), back, sizeof back, &w, &h), EC_EPARSE);
	assert_int_equal(imgfile_read(dir, back, sizeof back, &w, &h), EC_EPARSE);   /* a directory */
	/* truncated PNG, PGM and JPEG */
	put("cut.png", png_rgb, sizeof png_rgb - 20);
	assert_int_equal(imgfile_read(at("cut.png"), back, sizeof back, &w, &h), EC_EPARSE);
	assert_int_equal(imgfile_write(at("full.pgm"), src, W, H, STRIDE), EC_OK);
	assert_int_equal(truncate(at("full.pgm"), 100), 0);
	assert_int_equal(imgfile_read(at("full.pgm"), back, sizeof back, &w, &h), EC_EPARSE);
	assert_int_equal(imgfile_write(at("full.jpg"), src, W, H, STRIDE), EC_OK);
	assert_int_equal(truncate(at("full.jpg"), 200), 0);
	assert_int_equal(imgfile_read(at("full.jpg"), back, sizeof back, &w, &h), EC_EPARSE);
	static const char bad_max[] = "P2\n1 1\n15\n16\n";
	put("max.pgm", bad_max, sizeof bad_max - 1);
	assert_int_equal(imgfile_read(at("max.pgm"), back, sizeof back, &w, &h), EC_EPARSE);
	assert_int_equal(w, 7);   /* outputs untouched on failure */
	/* writing */
	int before = entries();
	assert_int_equal(imgfile_write(at("x.bmp"), src, W, H, STRIDE), EC_EARG);
	assert_int_equal(imgfile_write(at("noext"), src, W, H, STRIDE), EC_EARG);
	assert_int_equal(imgfile_write(at("x.png"), src, W, H, W - 1), EC_EARG);
	assert_int_equal(imgfile_write(at("x.png"), src, 0, H, STRIDE), EC_EARG);
	assert_int_equal(imgfile_write(at("x.png"), src, IMGFILE_MAX_SIDE + 1, 1, IMGFILE_MAX_SIDE + 1), EC_EARG);
	assert_int_equal(imgfile_write(at("no/such/dir.png"), src, W, H, STRIDE), EC_ESYS);
	/* a directory in the way of the rename: fails, and the temporary is removed */
	assert_int_equal(mkdir(at("taken.png"), 0700), 0);
	assert_int_equal(imgfile_write(at("taken.png"), src, W, H, STRIDE), EC_ESYS);
	assert_int_equal(entries(), before + 1);   /* only taken.png itself */
	rmdir(at("taken.png"));
	assert_int_equal(imgfile_read(NULL, back, sizeof back, &w, &h), EC_EARG);
	assert_int_equal(imgfile_write(NULL, src, W, H, STRIDE), EC_EARG);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_round_trips),
		cmocka_unit_test(test_other_encodings),
		cmocka_unit_test(test_refusals),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
