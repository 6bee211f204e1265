/*
 * hd2_codec.h - the HD2 link protocol, version 1, in portable C99.
 *
 * The wire format is specified in docs/protocol.md; this codec and the Python one
 * (service/hd2ctl/link/protocol.py) are checked against the same test vectors
 * (tests/vectors/protocol_vectors.json, run by tests/unit/test_firmware_codec.py).
 *
 * Portable: no malloc, no Arduino headers, no assumption about the host's byte order or
 * struct layout (every field is packed byte by byte, little-endian), float32 converted with
 * memcpy. Builds on AVR (avr-gcc, where double is 32-bit) and on x86 with
 * gcc -std=c99 -Wall -Wextra -Werror. Needs IEEE 754 binary32 floats.
 *
 * Contents: packet structs, hd2_encode / hd2_decode, CRC-32, SHA-256 and HMAC-SHA256
 * (written from FIPS 180-4 and RFC 2104), and the 64-entry anti-replay window.
 */
#ifndef HD2_CODEC_H
#define HD2_CODEC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define HD2_PROTOCOL_VERSION 1u
#define HD2_MAGIC_0 0x48u /* 'H' */
#define HD2_MAGIC_1 0x32u /* '2' */

#define HD2_HEADER_SIZE 40u
#define HD2_CRC_SIZE 4u
#define HD2_TAG_SIZE 16u /* HMAC-SHA256 truncated to 16 bytes */
#define HD2_MAX_PACKET_SIZE 256u

#define HD2_PAYLOAD_HELLO 12u
#define HD2_PAYLOAD_HELLO_ACK 28u
#define HD2_PAYLOAD_COMMAND 12u
#define HD2_PAYLOAD_TELEMETRY 76u

#define HD2_NO_SEQ 0xFFFFFFFFul
#define HD2_REPLAY_WINDOW 64u

/* Packet types (header byte 3). */
typedef enum {
    HD2_HELLO = 1,
    HD2_HELLO_ACK = 2,
    HD2_COMMAND = 3,
    HD2_TELEMETRY = 4
} hd2_type_t;

/* Header flags (byte 4). */
#define HD2_FLAG_SIGNED 0x01u

/* COMMAND flags. */
#define HD2_CMD_ENABLE 0x0001u
#define HD2_CMD_ESTOP 0x0002u
#define HD2_CMD_CLEAR_ESTOP 0x0004u
#define HD2_CMD_RESET_ODOMETRY 0x0008u

/* TELEMETRY status flags. */
#define HD2_ST_WATCHDOG_TRIPPED 0x0001u
#define HD2_ST_SATURATED 0x0002u
#define HD2_ST_ESTOP_LATCHED 0x0004u
#define HD2_ST_MOTORS_ENABLED 0x0008u
#define HD2_ST_LOW_BATTERY 0x0010u
#define HD2_ST_OVERCURRENT 0x0020u
#define HD2_ST_ODOMETRY_RESET 0x0040u

/* HELLO_ACK capabilities. */
#define HD2_CAP_SIGNING 0x0001ul
#define HD2_CAP_ENCODERS 0x0002ul
#define HD2_CAP_CURRENT_SENSORS 0x0004ul
#define HD2_CAP_BATTERY_SENSE 0x0008ul
#define HD2_CAP_ODOMETRY 0x0010ul

/* Decode results: HD2_OK or the DropReason (same names as the Python DropReason). */
typedef enum {
    HD2_OK = 0,
    HD2_TRUNCATED,
    HD2_OVERSIZED,
    HD2_BAD_MAGIC,
    HD2_BAD_VERSION,
    HD2_BAD_TYPE,
    HD2_BAD_LENGTH,
    HD2_BAD_CRC,
    HD2_BAD_SIGNATURE,
    HD2_UNSIGNED,
    HD2_REPLAYED,
    HD2_NON_FINITE,
    HD2_WRONG_SOURCE /* set by the transport, never by hd2_decode */
} hd2_status_t;

/* "TRUNCATED", "BAD_CRC", ... ("OK" for HD2_OK). */
const char *hd2_status_name(hd2_status_t status);

typedef struct {
    uint32_t seq;
    uint32_t session;
    uint64_t timestamp_us;
    uint64_t echo_timestamp_us;
    uint32_t echo_seq; /* HD2_NO_SEQ when none */
    uint32_t echo_hold_us;
    uint8_t flags; /* on decode: as received; on encode: SIGNED is set from the key */
} hd2_header_t;

typedef struct {
    float u1, u2; /* V */
    uint16_t flags; /* HD2_CMD_* */
} hd2_command_t;

typedef struct {
    uint32_t sample_index;
    uint32_t sample_period_us;
    uint64_t sample_time_us;
    float x, y, theta;  /* m, m, rad (odometry) */
    float v1, v2;       /* rad/s, right and left sprocket */
    float i1, i2;       /* A */
    float u1, u2;       /* V applied (saturated) during the interval */
    float battery_v;    /* V */
    uint16_t status;    /* HD2_ST_* */
    uint32_t commands_received;
    uint32_t commands_missed;
    uint32_t commands_rejected;
    uint32_t applied_command_seq; /* HD2_NO_SEQ when none */
} hd2_telemetry_t;

typedef struct {
    uint32_t nonce;
    uint32_t sample_period_us;    /* 0 = keep */
    uint32_t watchdog_timeout_us; /* 0 = keep */
} hd2_hello_t;

typedef struct {
    uint32_t nonce;
    uint8_t firmware_major, firmware_minor, firmware_patch;
    uint32_t capabilities;
    uint32_t sample_period_us;
    uint32_t watchdog_timeout_us;
    float u_max; /* V */
    uint32_t last_command_seq; /* HD2_NO_SEQ when none */
} hd2_hello_ack_t;

typedef struct {
    hd2_type_t type;
    hd2_header_t header;
    union {
        hd2_command_t command;
        hd2_telemetry_t telemetry;
        hd2_hello_t hello;
        hd2_hello_ack_t hello_ack;
    } p;
} hd2_packet_t;

/* ---- SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104) ---- */

typedef struct {
    uint32_t h[8];
    uint32_t bytes_lo, bytes_hi; /* message length so far, in bytes (64-bit) */
    uint8_t block[64];
    uint8_t used; /* bytes waiting in block */
} hd2_sha256_t;

void hd2_sha256_init(hd2_sha256_t *ctx);
void hd2_sha256_update(hd2_sha256_t *ctx, const uint8_t *data, size_t len);
void hd2_sha256_final(hd2_sha256_t *ctx, uint8_t digest[32]);

/* A key prepared once: the hash states after the inner and outer padded key blocks. */
typedef struct {
    hd2_sha256_t inner, outer;
} hd2_hmac_key_t;

void hd2_hmac_key_init(hd2_hmac_key_t *key, const uint8_t *secret, size_t secret_len);
void hd2_hmac_sha256(const hd2_hmac_key_t *key, const uint8_t *msg, size_t len,
                     uint8_t mac[32]);

/* ---- CRC-32 (zlib / IEEE 802.3, reflected 0xEDB88320) ---- */

/* crc = hd2_crc32(0, data, len) for a whole buffer; pass the previous value to continue. */
uint32_t hd2_crc32(uint32_t crc, const uint8_t *data, size_t len);

/* ---- Anti-replay window: 64 entries, serial-number arithmetic over u32 ---- */

typedef struct {
    uint32_t newest;
    uint64_t bitmap; /* bit k: newest - k accepted */
    uint8_t started;
} hd2_replay_t;

void hd2_replay_init(hd2_replay_t *w);
/* 1 if hd2_replay_accept would take seq, else 0; changes nothing. */
int hd2_replay_check(const hd2_replay_t *w, uint32_t seq);
/* 1 and records seq, or 0 for a replayed or too-old seq. */
int hd2_replay_accept(hd2_replay_t *w, uint32_t seq);

/* ---- Codec ---- */

/* The exact datagram length of a packet type (0 for an unknown type). */
size_t hd2_packet_size(hd2_type_t type, int is_signed);

/*
 * Writes the datagram for pkt into out (capacity cap) and returns its length, or 0 when
 * cap is too small, the type is unknown, seq is HD2_NO_SEQ or a float is not finite.
 * key NULL: unsigned; otherwise signed with it.
 */
size_t hd2_encode(const hd2_packet_t *pkt, const hd2_hmac_key_t *key, uint8_t *out, size_t cap);

/*
 * Parses and verifies one datagram, checks in the order of docs/protocol.md. key NULL: the
 * tag of a signed packet is not checked; otherwise unsigned packets are HD2_UNSIGNED.
 * replay NULL: no replay check; otherwise seq must pass it and is recorded (last check).
 * On HD2_OK *out holds the packet; on any other status *out is unspecified.
 */
hd2_status_t hd2_decode(const uint8_t *data, size_t len, const hd2_hmac_key_t *key,
                        hd2_replay_t *replay, hd2_packet_t *out);

/* The seq after seq: +1 modulo 2^32, skipping HD2_NO_SEQ. */
uint32_t hd2_next_seq(uint32_t seq);

#ifdef __cplusplus
}
#endif

#endif /* HD2_CODEC_H */
