/*
 * ndi_proto.c — NDI Combined API framing: CRC-16/ARC, command encoding, and the
 * incremental reply parser of ndi_proto.h.
 *
 * The parser is a byte-at-a-time state machine over one pending buffer:
 *   ASCII mode  printable bytes and '\n' accumulate until '\r'; any other byte drops the
 *               pending line as garbage (no ASCII reply holds it). At '\r' the line is
 *               checked: its last 4 characters are the hex CRC of what precedes them.
 *               When the whole line fails, later start positions are tried (longest
 *               first), so garbage or a truncated reply before a whole reply costs only
 *               the garbage. A line without 4 hex digits before '\r' is garbage.
 *   binary mode C4 A5 starts a BX frame: 6 header bytes (length + header CRC), then
 *               length + 2 bytes. A bad header CRC, an oversized length or a bad body
 *               CRC reject the frame (EC_EPROTO) and parsing goes on after it.
 * Invariants: len <= NDI_PROTO_MAX_REPLY; bytes are only read from [data, data + n);
 * decoded numbers come from explicit little-endian assembly and memcpy (no unaligned
 * loads); a reply is decoded into p->scratch and copied to *out only on success.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "endocal/ec.h"
#include "endocal/ndi_proto.h"

static const uint16_t crc_table[256] = {
	0x0000, 0xC0C1, 0xC181, 0x0140, 0xC301, 0x03C0, 0x0280, 0xC241,
	0xC601, 0x06C0, 0x0780, 0xC741, 0x0500, 0xC5C1, 0xC481, 0x0440,
	0xCC01, 0x0CC0, 0x0D80, 0xCD41, 0x0F00, 0xCFC1, 0xCE81, 0x0E40,
	0x0A00, 0xCAC1, 0xCB81, 0x0B40, 0xC901, 0x09C0, 0x0880, 0xC841,
	0xD801, 0x18C0, 0x1980, 0xD941, 0x1B00, 0xDBC1, 0xDA81, 0x1A40,
	0x1E00, 0xDEC1, 0xDF81, 0x1F40, 0xDD01, 0x1DC0, 0x1C80, 0xDC41,
	0x1400, 0xD4C1, 0xD581, 0x1540, 0xD701, 0x17C0, 0x1680, 0xD641,
	0xD201, 0x12C0, 0x1380, 0xD341, 0x1100, 0xD1C1, 0xD081, 0x1040,
	0xF001, 0x30C0, 0x3180, 0xF141, 0x3300, 0xF3C1, 0xF281, 0x3240,
	0x3600, 0xF6C1, 0xF781, 0x3740, 0xF501, 0x35C0, 0x3480, 0xF441,
	0x3C00, 0xFCC1, 0xFD81, 0x3D40, 0xFF01, 0x3FC0, 0x3E80, 0xFE41,
	0xFA01, 0x3AC0, 0x3B80, 0xFB41, 0x3900, 0xF9C1, 0xF881, 0x3840,
	0x2800, 0xE8C1, 0xE981, 0x2940, 0xEB01, 0x2BC0, 0x2A80, 0xEA41,
	0xEE01, 0x2EC0, 0x2F80, 0xEF41, 0x2D00, 0xEDC1, 0xEC81, 0x2C40,
	0xE401, 0x24C0, 0x2580, 0xE541, 0x2700, 0xE7C1, 0xE681, 0x2640,
	0x2200, 0xE2C1, 0xE381, 0x2340, 0xE101, 0x21C0, 0x2080, 0xE041,
	0xA001, 0x60C0, 0x6180, 0xA141, 0x6300, 0xA3C1, 0xA281, 0x6240,
	0x6600, 0xA6C1, 0xA781, 0x6740, 0xA501, 0x65C0, 0x6480, 0xA441,
	0x6C00, 0xACC1, 0xAD81, 0x6D40, 0xAF01, 0x6FC0, 0x6E80, 0xAE41,
	0xAA01, 0x6AC0, 0x6B80, 0xAB41, 0x6900, 0xA9C1, 0xA881, 0x6840,
	0x7800, 0xB8C1, 0xB981, 0x7940, 0xBB01, 0x7BC0, 0x7A80, 0xBA41,
	0xBE01, 0x7EC0, 0x7F80, 0xBF41, 0x7D00, 0xBDC1, 0xBC81, 0x7C40,
	0xB401, 0x74C0, 0x7580, 0xB541, 0x7700, 0xB7C1, 0xB681, 0x7640,
	0x7200, 0xB2C1, 0xB381, 0x7340, 0xB101, 0x71C0, 0x7080, 0xB041,
	0x5000, 0x90C1, 0x9181, 0x5140, 0x9301, 0x53C0, 0x5280, 0x9241,
	0x9601, 0x56C0, 0x5780, 0x9741, 0x5500, 0x95C1, 0x9481, 0x5440,
	0x9C01, 0x5CC0, 0x5D80, 0x9D41, 0x5F00, 0x9FC1, 0x9E81, 0x5E40,
	0x5A00, 0x9AC1, 0x9B81, 0x5B40, 0x9901, 0x59C0, 0x5880, 0x9841,
	0x8801, 0x48C0, 0x4980, 0x8941, 0x4B00, 0x8BC1, 0x8A81, 0x4A40,
	0x4E00, 0x8EC1, 0x8F81, 0x4F40, 0x8D01, 0x4DC0, 0x4C80, 0x8C41,
	0x4400, 0x84C1, 0x8581, 0x4540, 0x8701, 0x47C0, 0x4680, 0x8641,
	0x8201, 0x42C0, 0x4380, 0x8341, 0x4100, 0x81C1, 0x8081, 0x4040,
};

uint16_t ndi_proto_crc16(uint16_t crc, const void *data, size_t n)
{
	const uint8_t *b = data;
	for (size_t i = 0; i < n; i++)
		crc = (uint16_t)(crc_table[(crc ^ b[i]) & 0xFFu] ^ (crc >> 8));
	return crc;
}

static const char hexdig[] = "0123456789ABCDEF";

int ndi_proto_encode(char *out, size_t cap, const char *cmd)
{
	if (!out || !cmd || !cmd[0] || !strchr(cmd, ':') || strpbrk(cmd, "\r\n"))
		return EC_EARG;
	size_t n = strlen(cmd);
	if (n + 6 > cap) /* 4 CRC digits, '\r', NUL */
		return EC_ECAPACITY;
	uint16_t crc = ndi_proto_crc16(0, cmd, n);
	memcpy(out, cmd, n);
	for (int i = 0; i < 4; i++)
		out[n + (size_t)i] = hexdig[(crc >> (12 - 4 * i)) & 0xF];
	out[n + 4] = '\r';
	out[n + 5] = '\0';
	return (int)(n + 5);
}

int ndi_proto_encode_pvwr(char *out, size_t cap, unsigned handle, unsigned addr,
			  const uint8_t chunk[NDI_ROM_CHUNK])
{
	if (!out || !chunk || handle < 1 || handle > 0xFF || addr % NDI_ROM_CHUNK || addr > 0xFFFF)
		return EC_EARG;
	char cmd[5 + 2 + 4 + 2 * NDI_ROM_CHUNK + 1];
	int k = snprintf(cmd, sizeof cmd, "PVWR:%02X%04X", handle, addr);
	for (int i = 0; i < NDI_ROM_CHUNK; i++) {
		cmd[k++] = hexdig[chunk[i] >> 4];
		cmd[k++] = hexdig[chunk[i] & 0xF];
	}
	cmd[k] = '\0';
	return ndi_proto_encode(out, cap, cmd);
}

static const struct {
	long baud;
	char code;
} comm_codes[] = {
	{9600, '0'}, {14400, '1'}, {19200, '2'}, {38400, '3'}, {57600, '4'},
	{115200, '5'}, {921600, '6'}, {1228739, '7'}, {230400, 'A'},
};

int ndi_proto_comm_code(long baud)
{
	for (size_t i = 0; i < sizeof comm_codes / sizeof comm_codes[0]; i++)
		if (comm_codes[i].baud == baud)
			return comm_codes[i].code;
	return EC_EARG;
}

long ndi_proto_comm_baud(int code)
{
	if (code == 'a')
		code = 'A';
	for (size_t i = 0; i < sizeof comm_codes / sizeof comm_codes[0]; i++)
		if (comm_codes[i].code == code)
			return comm_codes[i].baud;
	return EC_EARG;
}

/* ---- parser ------------------------------------------------------------------- */

#define BX_MAGIC0 0xC4u
#define BX_MAGIC1 0xA5u
#define BX_HEADER 6u
/* longest ASCII body of a reply: TX with NDI_MAX_TOOLS handles of 70 characters, or a
 * VER text of NDI_VER_MAX; a later start of a line would make a longer one */
#define NDI_PROTO_MAX_BODY (2 + NDI_MAX_TOOLS * 70 + 4 > NDI_VER_MAX ? 2 + NDI_MAX_TOOLS * 70 + 4 : NDI_VER_MAX)

void ndi_proto_init(struct ndi_proto_parser *p)
{
	if (!p)
		return;
	p->expect = NDI_REPLY_OKAY;
	p->len = 0;
	p->bin_need = 0;
	p->device_error = 0;
	p->resync = 0;
	p->garbage_bytes = 0;
	p->crc_errors = 0;
	p->format_errors = 0;
	p->replies = 0;
}

void ndi_proto_flush(struct ndi_proto_parser *p)
{
	if (!p)
		return;
	p->garbage_bytes += p->len;
	p->len = 0;
	p->bin_need = 0;
}

void ndi_proto_skip(struct ndi_proto_parser *p, size_t n)
{
	if (!p)
		return;
	ndi_proto_flush(p);
	p->garbage_bytes += n;
}

int ndi_proto_expect(struct ndi_proto_parser *p, enum ndi_reply_kind kind)
{
	if (!p)
		return EC_EARG;
	switch (kind) {
	case NDI_REPLY_NONE:
	case NDI_REPLY_OKAY:
	case NDI_REPLY_VER:
	case NDI_REPLY_PHSR:
	case NDI_REPLY_PHRQ:
	case NDI_REPLY_TX:
	case NDI_REPLY_BX:
		p->expect = kind;
		return EC_OK;
	default:
		return EC_EARG;
	}
}

static int hexval(uint8_t c)
{
	if (c >= '0' && c <= '9')
		return c - '0';
	if (c >= 'A' && c <= 'F')
		return c - 'A' + 10;
	if (c >= 'a' && c <= 'f')
		return c - 'a' + 10;
	return -1;
}

/* n hex digits at s into *v; 0 on success, -1 when one is not a hex digit. */
static int hexn(const uint8_t *s, int n, uint32_t *v)
{
	uint32_t r = 0;
	for (int i = 0; i < n; i++) {
		int h = hexval(s[i]);
		if (h < 0)
			return -1;
		r = (r << 4) | (uint32_t)h;
	}
	*v = r;
	return 0;
}

int ndi_proto_hex_field(const char *s, size_t n, uint32_t *v)
{
	uint32_t r;
	if (!s || !v || n == 0 || n > 8 || hexn((const uint8_t *)s, (int)n, &r))
		return EC_EARG;
	*v = r;
	return EC_OK;
}

/* sign + ndig decimal digits at s, divided by scale. */
static int decfield(const uint8_t *s, int ndig, double scale, double *v)
{
	if (s[0] != '+' && s[0] != '-')
		return -1;
	long r = 0;
	for (int i = 1; i <= ndig; i++) {
		if (s[i] < '0' || s[i] > '9')
			return -1;
		r = r * 10 + (s[i] - '0');
	}
	*v = (s[0] == '-' ? -(double)r : (double)r) / scale;
	return 0;
}

static int body_is(const uint8_t *b, size_t n, const char *lit)
{
	size_t k = strlen(lit);
	return n == k && !memcmp(b, lit, k);
}

static void clear_handle(struct ndi_handle_data *h)
{
	memset(h, 0, sizeof *h);
	h->T_tracker_from_tool.q.w = 1.0;
}

/* Decodes an option-0801 TX body into r; EC_OK, EC_EPROTO (format), EC_ECAPACITY. */
static int decode_tx(const uint8_t *b, size_t n, struct ndi_reply *r)
{
	size_t i = 0;
	uint32_t count, v;
	if (n < 2 + 4 || hexn(b, 2, &count))
		return EC_EPROTO;
	if (count > NDI_MAX_TOOLS)
		return EC_ECAPACITY;
	i = 2;
	for (uint32_t k = 0; k < count; k++) {
		struct ndi_handle_data *h = &r->tool[k];
		clear_handle(h);
		if (i + 2 > n || hexn(b + i, 2, &v))
			return EC_EPROTO;
		h->handle = (uint8_t)v;
		i += 2;
		int need_status = 1;
		if (i + 7 <= n && !memcmp(b + i, "MISSING", 7)) {
			h->status = NDI_HANDLE_MISSING;
			i += 7;
		} else if (i + 8 <= n && !memcmp(b + i, "DISABLED", 8)) {
			h->status = NDI_HANDLE_DISABLED;
			i += 8;
			/* firmware differ on whether status and frame follow DISABLED: take both */
			need_status = !(i < n && b[i] == '\n');
		} else {
			double q[4], t[3], rms;
			if (i + 51 > n)
				return EC_EPROTO;
			for (int c = 0; c < 4; c++)
				if (decfield(b + i + 6 * (size_t)c, 5, 1e4, &q[c]))
					return EC_EPROTO;
			for (int c = 0; c < 3; c++)
				if (decfield(b + i + 24 + 7 * (size_t)c, 6, 1e2, &t[c]))
					return EC_EPROTO;
			if (decfield(b + i + 45, 5, 1e4, &rms))
				return EC_EPROTO;
			h->status = NDI_HANDLE_VALID;
			h->T_tracker_from_tool.q = (struct ec_quat){q[0], q[1], q[2], q[3]};
			h->T_tracker_from_tool.t = (struct ec_vec3){t[0], t[1], t[2]};
			h->rms_mm = rms;
			i += 51;
		}
		if (need_status) {
			if (i + 16 > n || hexn(b + i, 8, &h->port_status) || hexn(b + i + 8, 8, &h->frame))
				return EC_EPROTO;
			i += 16;
		}
		if (i >= n || b[i] != '\n')
			return EC_EPROTO;
		i++;
	}
	if (i + 4 != n || hexn(b + i, 4, &v))
		return EC_EPROTO;
	r->system_status = (uint16_t)v;
	r->n_handles = count;
	r->kind = NDI_REPLY_TX;
	return EC_OK;
}

static uint32_t le32(const uint8_t *b)
{
	return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
}

static float lefloat(const uint8_t *b)
{
	uint32_t u = le32(b);
	float f;
	memcpy(&f, &u, sizeof f);
	return f;
}

/* Decodes an option-0801 BX body (without header and CRC). */
static int decode_bx(const uint8_t *b, size_t n, struct ndi_reply *r)
{
	if (n < 1 + 2)
		return EC_EPROTO;
	uint32_t count = b[0];
	if (count > NDI_MAX_TOOLS)
		return EC_ECAPACITY;
	size_t i = 1;
	for (uint32_t k = 0; k < count; k++) {
		struct ndi_handle_data *h = &r->tool[k];
		clear_handle(h);
		if (i + 2 > n)
			return EC_EPROTO;
		h->handle = b[i];
		h->status = b[i + 1];
		i += 2;
		if (h->status == NDI_HANDLE_DISABLED)
			continue;
		if (h->status == NDI_HANDLE_VALID) {
			float v[8];
			if (i + 32 > n)
				return EC_EPROTO;
			for (int c = 0; c < 8; c++) {
				v[c] = lefloat(b + i + 4 * (size_t)c);
				if (!isfinite(v[c]))
					return EC_EPROTO;
			}
			h->T_tracker_from_tool.q = (struct ec_quat){v[0], v[1], v[2], v[3]};
			h->T_tracker_from_tool.t = (struct ec_vec3){v[4], v[5], v[6]};
			h->rms_mm = v[7];
			i += 32;
		} else if (h->status != NDI_HANDLE_MISSING) {
			return EC_EPROTO;
		}
		if (i + 8 > n)
			return EC_EPROTO;
		h->port_status = le32(b + i);
		h->frame = le32(b + i + 4);
		i += 8;
	}
	if (i + 2 != n)
		return EC_EPROTO;
	r->system_status = (uint16_t)(b[i] | b[i + 1] << 8);
	r->n_handles = count;
	r->kind = NDI_REPLY_BX;
	return EC_OK;
}

static int decode_phsr(const uint8_t *b, size_t n, struct ndi_reply *r)
{
	uint32_t count, v;
	if (n < 2 || hexn(b, 2, &count))
		return EC_EPROTO;
	if (count > NDI_MAX_HANDLES)
		return EC_ECAPACITY;
	if (n != 2 + 5 * (size_t)count)
		return EC_EPROTO;
	for (uint32_t k = 0; k < count; k++) {
		const uint8_t *e = b + 2 + 5 * (size_t)k;
		if (hexn(e, 2, &v))
			return EC_EPROTO;
		r->phsr[k].handle = (uint8_t)v;
		if (hexn(e + 2, 3, &v))
			return EC_EPROTO;
		r->phsr[k].status = (uint16_t)v;
	}
	r->n_handles = count;
	r->kind = NDI_REPLY_PHSR;
	return EC_OK;
}

/* Decodes a CRC-valid ASCII body according to p->expect into p->scratch. */
static int decode_ascii(struct ndi_proto_parser *p, const uint8_t *b, size_t n)
{
	struct ndi_reply *r = &p->scratch;
	uint32_t v;
	r->kind = NDI_REPLY_NONE;
	r->n_handles = 0;
	if (body_is(b, n, "RESET")) {
		r->kind = NDI_REPLY_RESET;
		return EC_OK;
	}
	if (n == 7 && !memcmp(b, "ERROR", 5) && !hexn(b + 5, 2, &v)) {
		p->device_error = (uint16_t)v;
		return EC_EDEVICE;
	}
	if (n == 9 && !memcmp(b, "WARNING", 7) && !hexn(b + 7, 2, &v)) {
		r->kind = NDI_REPLY_WARNING;
		r->warning = (uint16_t)v;
		return EC_OK;
	}
	switch (p->expect) {
	case NDI_REPLY_OKAY:
		if (!body_is(b, n, "OKAY"))
			return EC_EPROTO;
		r->kind = NDI_REPLY_OKAY;
		return EC_OK;
	case NDI_REPLY_VER: {
		size_t k = n < NDI_VER_MAX ? n : NDI_VER_MAX;
		memcpy(r->text, b, k);
		r->text[k] = '\0';
		r->kind = NDI_REPLY_VER;
		return EC_OK;
	}
	case NDI_REPLY_PHRQ:
		if (n != 2 || hexn(b, 2, &v))
			return EC_EPROTO;
		r->handle = (uint8_t)v;
		r->kind = NDI_REPLY_PHRQ;
		return EC_OK;
	case NDI_REPLY_PHSR:
		return decode_phsr(b, n, r);
	case NDI_REPLY_TX:
		return decode_tx(b, n, r);
	default: /* NONE, or BX answered in ASCII with something else than an error */
		return EC_EPROTO;
	}
}

static int is_text(uint8_t c)
{
	return (c >= 0x20 && c <= 0x7E) || c == '\n';
}

/* Result of a complete frame: counts it and copies scratch to *out on success. */
static int finish(struct ndi_proto_parser *p, int rc, uint32_t wire, struct ndi_reply *out)
{
	if (rc == EC_OK) {
		p->scratch.wire_bytes = wire;
		*out = p->scratch;
		p->replies++;
	} else if (rc == EC_EDEVICE) {
		p->replies++;
	} else if (rc == EC_EPROTO || rc == EC_ECAPACITY) {
		p->format_errors++;
	}
	return rc;
}

/* A complete ASCII line buf[0..len) (without '\r'). Returns EC_EAGAIN when it was only
 * garbage, else the reply's status. */
static int ascii_line(struct ndi_proto_parser *p, struct ndi_reply *out)
{
	const uint8_t *b = p->buf;
	size_t n = p->len;
	uint32_t want;
	if (n < 5 || hexn(b + n - 4, 4, &want)) {
		p->garbage_bytes += n + 1;
		return EC_EAGAIN;
	}
	size_t body_end = n - 4;
	/* the whole line first; then later starts, but only within the longest body any
	 * reply has (NDI_PROTO_MAX_BODY), which bounds the search to O(n * that) */
	size_t first_late = body_end > NDI_PROTO_MAX_BODY ? body_end - NDI_PROTO_MAX_BODY : 1;
	for (size_t s = 0; s < body_end; s = s == 0 ? first_late : s + 1) {
		if (s > 0 && !((b[s] >= 'A' && b[s] <= 'Z') || (b[s] >= '0' && b[s] <= '9') ||
			       (b[s] >= 'a' && b[s] <= 'z')))
			continue; /* a reply starts with a letter or a digit */
		if (ndi_proto_crc16(0, b + s, body_end - s) != want)
			continue;
		p->garbage_bytes += s;
		return finish(p, decode_ascii(p, b + s, body_end - s), (uint32_t)(n + 1 - s), out);
	}
	p->crc_errors++;
	return EC_EPROTO;
}

/* A complete binary frame buf[0..len). */
static int binary_frame(struct ndi_proto_parser *p, struct ndi_reply *out)
{
	const uint8_t *b = p->buf;
	size_t n = p->len;
	uint16_t crc = (uint16_t)(b[n - 2] | b[n - 1] << 8);
	if (ndi_proto_crc16(0, b + BX_HEADER, n - BX_HEADER - 2) != crc) {
		p->crc_errors++;
		return EC_EPROTO;
	}
	if (p->expect != NDI_REPLY_BX)
		return finish(p, EC_EPROTO, (uint32_t)n, out);
	p->scratch.kind = NDI_REPLY_NONE;
	return finish(p, decode_bx(b + BX_HEADER, n - BX_HEADER - 2, &p->scratch), (uint32_t)n, out);
}

static void reset_buf(struct ndi_proto_parser *p)
{
	p->len = 0;
	p->bin_need = 0;
}

int ndi_proto_feed(struct ndi_proto_parser *p, const uint8_t *data, size_t n, size_t *consumed,
		   struct ndi_reply *out)
{
	if (!p || !consumed || !out || (!data && n > 0))
		return EC_EARG;
	size_t i = 0;
	p->resync = 0;
	while (i < n) {
		uint8_t c = data[i];
		if (p->bin_need) {
			if (p->len == 1 && c != BX_MAGIC1) {
				/* the C4 was noise: drop it and look at c again in ASCII mode */
				p->garbage_bytes++;
				reset_buf(p);
				continue;
			}
			p->buf[p->len++] = c;
			i++;
			if (p->len == BX_HEADER) {
				uint16_t hcrc = (uint16_t)(p->buf[4] | p->buf[5] << 8);
				uint32_t body = (uint32_t)(p->buf[2] | p->buf[3] << 8);
				if (ndi_proto_crc16(0, p->buf, 4) != hcrc) {
					p->crc_errors++;
					p->resync = 1;
					reset_buf(p);
					*consumed = i;
					return EC_EPROTO;
				}
				if (body + BX_HEADER + 2 > NDI_PROTO_MAX_REPLY) {
					p->format_errors++;
					p->resync = 1;
					reset_buf(p);
					*consumed = i;
					return EC_EPROTO;
				}
				p->bin_need = body + BX_HEADER + 2;
			}
			if (p->len >= BX_HEADER && p->len == p->bin_need) {
				int rc = binary_frame(p, out);
				reset_buf(p);
				*consumed = i;
				return rc;
			}
			continue;
		}
		i++;
		if (c == '\r') {
			if (p->len == 0) {
				p->garbage_bytes++;
				continue;
			}
			int rc = ascii_line(p, out);
			reset_buf(p);
			if (rc == EC_EAGAIN)
				continue;
			*consumed = i;
			return rc;
		}
		if (c == BX_MAGIC0) {
			p->garbage_bytes += p->len;
			p->buf[0] = c;
			p->len = 1;
			p->bin_need = BX_HEADER; /* provisional until the header is checked */
			continue;
		}
		if (!is_text(c)) {
			p->garbage_bytes += p->len + 1;
			reset_buf(p);
			continue;
		}
		if (p->len == NDI_PROTO_MAX_REPLY) {
			/* longer than any reply: the line is garbage, keep looking after it */
			p->garbage_bytes += p->len;
			reset_buf(p);
		}
		p->buf[p->len++] = c;
	}
	*consumed = n;
	return EC_EAGAIN;
}

const char *ndi_proto_device_error_text(unsigned code)
{
	switch (code) {
	case 0x01: return "invalid command";
	case 0x02: return "command too long";
	case 0x03: return "command too short";
	case 0x04: return "invalid CRC in command";
	case 0x05: return "command timed out";
	case 0x06: return "bad COMM settings";
	case 0x07: return "wrong number of parameters";
	case 0x08: return "invalid port handle";
	case 0x09: return "invalid tracking priority";
	case 0x0A: return "invalid LED";
	case 0x0B: return "invalid LED state";
	case 0x0C: return "command invalid in the current mode";
	case 0x0D: return "no tool in the port";
	case 0x0E: return "port not initialized";
	case 0x0F: return "port not enabled";
	case 0x10: return "system not initialized";
	case 0x11: return "unable to stop tracking";
	case 0x12: return "unable to start tracking";
	case 0x2B: return "port handle not allocated";
	case 0x2D: return "all port handles in use";
	case 0xF1: return "too much infrared light";
	default: return "device error";
	}
}

const char *ndi_proto_kind_name(enum ndi_reply_kind kind)
{
	switch (kind) {
	case NDI_REPLY_NONE: return "NONE";
	case NDI_REPLY_OKAY: return "OKAY";
	case NDI_REPLY_RESET: return "RESET";
	case NDI_REPLY_WARNING: return "WARNING";
	case NDI_REPLY_VER: return "VER";
	case NDI_REPLY_PHSR: return "PHSR";
	case NDI_REPLY_PHRQ: return "PHRQ";
	case NDI_REPLY_TX: return "TX";
	case NDI_REPLY_BX: return "BX";
	}
	return "?";
}
