/*
 * frames_pack.c — host helper of tests/it_cart_vm.sh: reads the images named in an
 * `endocal render --session` stamps.txt (through the project's own image reader) and
 * writes them one after the other as raw 8-bit grey (WxH each, no header), the file the
 * VM's feeder (vivid_feed.c) maps.
 *   frames_pack DIR OUT.raw      prints "frames_pack: N frames WxH"; exit 0, 1
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/vision.h"

int main(int argc, char **argv)
{
	if (argc != 3) {
		fprintf(stderr, "usage: frames_pack DIR OUT.raw\n");
		return 1;
	}
	char path[4096], name[256];
	snprintf(path, sizeof path, "%s/stamps.txt", argv[1]);
	FILE *st = fopen(path, "r"), *out = fopen(argv[2], "wb");
	if (!st || !out) {
		fprintf(stderr, "frames_pack: cannot open %s or %s\n", path, argv[2]);
		return 1;
	}
	static uint8_t img[1920 * 1080];
	char line[512];
	unsigned n = 0, w0 = 0, h0 = 0;
	long long t;
	while (fgets(line, sizeof line, st)) {
		if (line[0] == '#' || sscanf(line, "%lld %255s", &t, name) != 2)
			continue;
		snprintf(path, sizeof path, "%s/%s", argv[1], name);
		uint32_t w, h;
		int rc = vision_image_read(path, img, sizeof img, &w, &h);
		if (rc != EC_OK || (n && (w != w0 || h != h0))) {
			fprintf(stderr, "frames_pack: %s: %s\n", path, rc != EC_OK ? ec_name(rc) : "size differs");
			return 1;
		}
		w0 = w;
		h0 = h;
		if (fwrite(img, 1, (size_t)w * h, out) != (size_t)w * h) {
			fprintf(stderr, "frames_pack: %s: write failed\n", argv[2]);
			return 1;
		}
		n++;
	}
	fclose(st);
	if (fclose(out) != 0 || n == 0) {
		fprintf(stderr, "frames_pack: no frames written\n");
		return 1;
	}
	printf("frames_pack: %u frames %ux%u\n", n, w0, h0);
	return 0;
}
