/*
 * ndi_proto.h — the NDI Combined API (Polaris) on the wire: command encoding with
 * CRC and an incremental reply parser. Pure: no I/O, no allocation, no clock.
 *
 * Framing (docs/tracker.md, the protocol notes):
 *   command  NAME:params + %04X CRC16 + '\r'   (or NAME params '\r' without CRC)
 *   ASCII    body + %04X CRC16(body) + '\r'     (body may hold '\n', never '\r')
 *   BX       C4 A5, u16 body length, u16 CRC16(first 4 bytes), body, u16 CRC16(body)
 * CRC16 is CRC-16/ARC: reflected polynomial 0xA001, initial value 0, no final xor.
 *
 * Replies do not name themselves: the caller tells the parser what it waits for
 * (ndi_proto_expect) before it sends a command. ERRORxx, WARNINGxx and RESET are
 * recognized whatever is expected (RESET arrives unasked after a serial break).
 *
 * Invariants of the parser: it reads only the bytes it is given (never past n), keeps
 * at most NDI_PROTO_MAX_REPLY bytes of a pending reply, and resynchronizes by itself:
 * bytes that cannot belong to a reply are counted in `garbage_bytes` and dropped; an
 * ASCII line whose CRC fails is searched for a valid reply starting later in the line,
 * within the longest reply body (1126 bytes: TX with NDI_MAX_TOOLS handles), so a
 * truncated reply or noise followed by a whole reply yields the whole one, and the
 * search stays linear in the line length.
 *
 * Frames in decoded poses: T_tracker_from_tool, quaternion w, x, y, z first (the
 * Polaris sends q0 first), translation in mm; TX gives 4 decimals for q and 2 for mm,
 * BX gives float32 values, both stored exactly in doubles.
 */
#ifndef ENDOCAL_NDI_PROTO_H
#define ENDOCAL_NDI_PROTO_H

#include <stddef.h>
#include <stdint.h>

#include "endocal/rigid.h"

#define NDI_MAX_TOOLS 16          /* handles per TX/BX reply kept; more -> EC_ECAPACITY */
#define NDI_MAX_HANDLES 32        /* entries of a PHSR reply kept */
#define NDI_PROTO_MAX_REPLY 4096  /* longest reply (bytes on the wire) accepted */
#define NDI_PROTO_MAX_COMMAND 256 /* longest encoded command (PVWR is 144 bytes) */
#define NDI_VER_MAX 1023          /* characters of a VER reply kept */
#define NDI_ROM_CHUNK 64          /* bytes per PVWR */

/* CRC-16/ARC of n bytes, continued from crc (start with 0). */
uint16_t ndi_proto_crc16(uint16_t crc, const void *data, size_t n);

/* Encodes `cmd` (e.g. "TX:0801", "INIT:", "PHSR:01" — the colon form, everything the
 * CRC covers) followed by its 4 upper-case hex CRC and '\r' into out (NUL-terminated,
 * the NUL not counted). Returns the length written (> 0), EC_EARG (NULL, empty cmd, no
 * ':' in cmd, or a '\r' or '\n' inside), or EC_ECAPACITY (out too small); out untouched
 * on failure. */
int ndi_proto_encode(char *out, size_t cap, const char *cmd);

/* PVWR:hhAAAA + 128 hex digits of the 64 bytes at chunk (callers zero-pad the last
 * chunk) + CRC + '\r'. addr is the byte address (a multiple of 64, < 0x10000); handle
 * 0x01..0xFF. Returns the length, EC_EARG, or EC_ECAPACITY; out untouched on failure. */
int ndi_proto_encode_pvwr(char *out, size_t cap, unsigned handle, unsigned addr,
			  const uint8_t chunk[NDI_ROM_CHUNK]);

/* The value of the n (1..8) hex digits at s, either case, as the device and hosts write
 * handles, status words and CRCs. Returns EC_OK, or EC_EARG (NULL, n out of range, or a
 * character that is not a hex digit); *v untouched then. */
int ndi_proto_hex_field(const char *s, size_t n, uint32_t *v);

/* The COMM baud code for a rate: '0' 9600, '1' 14400, '2' 19200, '3' 38400, '4' 57600,
 * '5' 115200, '6' 921600, '7' 1228739, 'A' 230400. Returns the character, or EC_EARG for
 * any other rate. ndi_proto_comm_baud does the inverse (EC_EARG for an unknown code). */
int ndi_proto_comm_code(long baud);
long ndi_proto_comm_baud(int code);

/* Signed distance b - a between two 32-bit frame numbers across wrap-around
 * (0xFFFFFFFF -> 0x00000000 is +1). */
static inline int32_t ndi_proto_frame_delta(uint32_t a, uint32_t b)
{
	return (int32_t)(uint32_t)(b - a);
}

/* What a reply is decoded as. */
enum ndi_reply_kind {
	NDI_REPLY_NONE = 0,
	NDI_REPLY_OKAY,    /* "OKAY" (INIT, COMM, PVWR, PINIT, PENA, PHF, TSTART, TSTOP, ...) */
	NDI_REPLY_RESET,   /* "RESET": the device restarted at 9600 (after a break) */
	NDI_REPLY_WARNING, /* "WARNINGxx": success with a caveat; code in reply.warning */
	NDI_REPLY_VER,     /* free text (VER) */
	NDI_REPLY_PHSR,    /* handle list */
	NDI_REPLY_PHRQ,    /* one 2-hex handle */
	NDI_REPLY_TX,      /* ASCII tracking data, option 0801 */
	NDI_REPLY_BX,      /* binary tracking data, option 0801 */
};

/* Per-handle status of TX/BX (the BX byte values). */
enum ndi_handle_status {
	NDI_HANDLE_VALID = 1,
	NDI_HANDLE_MISSING = 2,
	NDI_HANDLE_DISABLED = 4,
};

/* Port status bits (TX/BX, per handle). */
#define NDI_PORT_OCCUPIED 0x01u
#define NDI_PORT_SWITCH1 0x02u
#define NDI_PORT_SWITCH2 0x04u
#define NDI_PORT_SWITCH3 0x08u
#define NDI_PORT_INITIALIZED 0x10u
#define NDI_PORT_ENABLED 0x20u
#define NDI_PORT_OUT_OF_VOLUME 0x40u
#define NDI_PORT_PARTIALLY_IN_VOLUME 0x80u

/* System status bits (TX/BX, per reply). */
#define NDI_SYS_SYNC_ERROR 0x01u
#define NDI_SYS_TOO_MUCH_IR 0x02u
#define NDI_SYS_CRC_ERROR 0x04u
#define NDI_SYS_RECOVERABLE 0x08u
#define NDI_SYS_HW_FAILURE 0x10u
#define NDI_SYS_HW_CHANGE 0x20u
#define NDI_SYS_PORT_OCCUPIED 0x40u
#define NDI_SYS_PORT_UNOCCUPIED 0x80u
#define NDI_SYS_DIAG_PENDING 0x100u   /* a diagnostic is pending (ask SSTAT) */
#define NDI_SYS_TEMPERATURE 0x200u    /* temperature out of range */

/* One handle of a TX or BX reply. */
struct ndi_handle_data {
	uint8_t handle;                  /* device port handle, 0x01..0xFF */
	uint8_t status;                  /* enum ndi_handle_status */
	uint32_t port_status;            /* NDI_PORT_* bits; 0 when DISABLED */
	uint32_t frame;                  /* device frame number (60 Hz, wraps); 0 when DISABLED */
	struct ec_pose T_tracker_from_tool; /* mm; identity unless VALID */
	double rms_mm;                   /* marker fit error, mm; 0 unless VALID */
};

/* One PHSR entry. */
struct ndi_phsr_entry {
	uint8_t handle;
	uint16_t status;   /* the 3-hex handle status */
};

/* A decoded reply. Only the members of `kind` are meaningful. */
struct ndi_reply {
	enum ndi_reply_kind kind;
	uint16_t warning;                     /* WARNING: the device's code */
	uint8_t handle;                       /* PHRQ: allocated handle */
	uint16_t system_status;               /* TX/BX: NDI_SYS_* bits */
	uint32_t n_handles;                   /* TX/BX/PHSR: entries below */
	struct ndi_handle_data tool[NDI_MAX_TOOLS];      /* TX/BX, device order */
	struct ndi_phsr_entry phsr[NDI_MAX_HANDLES];     /* PHSR */
	char text[NDI_VER_MAX + 1];           /* VER: body without CRC, NUL-terminated */
	uint32_t wire_bytes;                  /* bytes of this reply on the wire */
};

/* Parser state; callers own the storage (static or embedded in the driver). */
struct ndi_proto_parser {
	enum ndi_reply_kind expect;   /* set by ndi_proto_expect */
	uint32_t len;                 /* bytes pending in buf */
	uint32_t bin_need;            /* binary frame: total bytes expected, 0 = ASCII */
	uint16_t device_error;        /* last ERRORxx code (0x01..0xFF), 0 none yet */
	uint8_t resync;               /* the last EC_EPROTO may have left the rest of a reply
	                                 on the line (BX header rejected): 1, else 0 */
	uint64_t garbage_bytes;       /* bytes dropped that were not part of a valid reply */
	uint64_t crc_errors;          /* framed replies rejected for their CRC */
	uint64_t format_errors;       /* CRC-valid replies that did not decode as expected */
	uint64_t replies;             /* replies returned (OK or EDEVICE) */
	uint8_t buf[NDI_PROTO_MAX_REPLY];
	struct ndi_reply scratch;     /* decoded here first, so *out stays untouched on failure */
};

/* Empties the parser, zeroes its counters, expects NDI_REPLY_OKAY. */
void ndi_proto_init(struct ndi_proto_parser *p);

/* Drops pending bytes (counted as garbage), keeps counters and expectation. The driver
 * calls it before it sends a command after a timeout. */
void ndi_proto_flush(struct ndi_proto_parser *p);

/* Drops pending bytes and the next n bytes unlooked-at, all counted as garbage (the rest
 * of a broken reply, which may hold what looks like a reply or a header of its own). */
void ndi_proto_skip(struct ndi_proto_parser *p, size_t n);

/* Sets what the next reply is decoded as: NDI_REPLY_OKAY, VER, PHSR, PHRQ, TX, BX, or
 * NDI_REPLY_NONE (nothing asked: only RESET, WARNINGxx and ERRORxx decode, any other
 * reply is EC_EPROTO). RESET, WARNINGxx and ERRORxx are recognized whatever is expected.
 * Returns EC_OK, or EC_EARG (p NULL, RESET, WARNING or an unknown kind). */
int ndi_proto_expect(struct ndi_proto_parser *p, enum ndi_reply_kind kind);

/*
 * Feeds n bytes (n may be 0). Consumes bytes until one reply completes or the input
 * ends; *consumed says how many were used (call again with the rest).
 * Returns:
 *   EC_OK       *out holds a reply (kind OKAY, RESET, WARNING, VER, PHSR, PHRQ, TX, BX)
 *   EC_EDEVICE  the device answered ERRORxx; the code is in p->device_error; *out untouched
 *   EC_EPROTO   a framed reply failed its CRC (p->crc_errors + 1) or a CRC-valid reply
 *               did not decode as the expected kind (p->format_errors + 1); *out untouched
 *   EC_ECAPACITY a TX/BX/PHSR reply had more handles than NDI_MAX_TOOLS/NDI_MAX_HANDLES
 *               (counted in format_errors); *out untouched
 *   EC_EAGAIN   all n bytes consumed, no reply complete yet; *out untouched
 *   EC_EARG     p, consumed or out NULL, or data NULL with n > 0; nothing consumed
 */
int ndi_proto_feed(struct ndi_proto_parser *p, const uint8_t *data, size_t n, size_t *consumed,
		   struct ndi_reply *out);

/* The sentence for a device error code (ERROR01 "invalid command", ...); never NULL. */
const char *ndi_proto_device_error_text(unsigned code);

/* "OKAY", "TX", ... for logs; never NULL. */
const char *ndi_proto_kind_name(enum ndi_reply_kind kind);

#endif
