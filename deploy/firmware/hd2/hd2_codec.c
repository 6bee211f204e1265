/*
 * hd2_codec.c - the HD2 link protocol, version 1 (docs/protocol.md). See hd2_codec.h.
 *
 * Written for this project from the specifications: SHA-256 from FIPS 180-4 (section
 * numbers in the comments), HMAC from RFC 2104, CRC-32 as defined for zlib / IEEE 802.3,
 * the replay window after RFC 4303 section 3.4.3 with RFC 1982 serial arithmetic.
 */
#include "hd2_codec.h"

#include <string.h>

#if defined(__AVR__)
#include <avr/pgmspace.h> /* avr-libc: keep the constant tables in flash, not in 2-8 KB RAM */
#define HD2_ROM PROGMEM
#define HD2_ROM_U32(table, i) ((uint32_t)pgm_read_dword(&(table)[i]))
#else
#define HD2_ROM
#define HD2_ROM_U32(table, i) ((table)[i])
#endif

/* ------------------------------------------------------------------------------------ */
/* Little-endian byte packing (works whatever the host's byte order).                    */

static void put_u8(uint8_t *p, uint8_t v) { p[0] = v; }

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static void put_u64(uint8_t *p, uint64_t v)
{
    put_u32(p, (uint32_t)(v & 0xFFFFFFFFu));
    put_u32(p + 4, (uint32_t)(v >> 32));
}

static uint32_t f32_bits(float f)
{
    uint32_t bits;
    memcpy(&bits, &f, sizeof bits);
    return bits;
}

static float bits_f32(uint32_t bits)
{
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

static void put_f32(uint8_t *p, float f) { put_u32(p, f32_bits(f)); }

static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

static uint64_t get_u64(const uint8_t *p)
{
    return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}

static float get_f32(const uint8_t *p) { return bits_f32(get_u32(p)); }

/* A binary32 is NaN or infinite exactly when its exponent bits are all ones. */
static int bits_finite(uint32_t bits) { return (bits & 0x7F800000ul) != 0x7F800000ul; }

static int f32_finite(float f) { return bits_finite(f32_bits(f)); }

/* ------------------------------------------------------------------------------------ */
/* CRC-32, reflected polynomial 0xEDB88320, init and final XOR 0xFFFFFFFF (as zlib).     */
/* Four bits at a time from a 16-entry table: 64 bytes of table, fine for an AVR.         */

static const uint32_t crc_nibble[16] HD2_ROM = {
    0x00000000ul, 0x1db71064ul, 0x3b6e20c8ul, 0x26d930acul, 0x76dc4190ul, 0x6b6b51f4ul,
    0x4db26158ul, 0x5005713cul, 0xedb88320ul, 0xf00f9344ul, 0xd6d6a3e8ul, 0xcb61b38cul,
    0x9b64c2b0ul, 0x86d3d2d4ul, 0xa00ae278ul, 0xbdbdf21cul,
};

uint32_t hd2_crc32(uint32_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    crc = ~crc;
    for (i = 0; i < len; i++) {
        crc ^= data[i];
        crc = (crc >> 4) ^ HD2_ROM_U32(crc_nibble, crc & 0x0Fu);
        crc = (crc >> 4) ^ HD2_ROM_U32(crc_nibble, crc & 0x0Fu);
    }
    return ~crc;
}

/* ------------------------------------------------------------------------------------ */
/* SHA-256, FIPS 180-4.                                                                   */

/* 4.2.2: the first 32 bits of the fractional parts of the cube roots of the first 64
 * primes. */
static const uint32_t sha_k[64] HD2_ROM = {
    0x428a2f98ul, 0x71374491ul, 0xb5c0fbcful, 0xe9b5dba5ul, 0x3956c25bul, 0x59f111f1ul,
    0x923f82a4ul, 0xab1c5ed5ul, 0xd807aa98ul, 0x12835b01ul, 0x243185beul, 0x550c7dc3ul,
    0x72be5d74ul, 0x80deb1feul, 0x9bdc06a7ul, 0xc19bf174ul, 0xe49b69c1ul, 0xefbe4786ul,
    0x0fc19dc6ul, 0x240ca1ccul, 0x2de92c6ful, 0x4a7484aaul, 0x5cb0a9dcul, 0x76f988daul,
    0x983e5152ul, 0xa831c66dul, 0xb00327c8ul, 0xbf597fc7ul, 0xc6e00bf3ul, 0xd5a79147ul,
    0x06ca6351ul, 0x14292967ul, 0x27b70a85ul, 0x2e1b2138ul, 0x4d2c6dfcul, 0x53380d13ul,
    0x650a7354ul, 0x766a0abbul, 0x81c2c92eul, 0x92722c85ul, 0xa2bfe8a1ul, 0xa81a664bul,
    0xc24b8b70ul, 0xc76c51a3ul, 0xd192e819ul, 0xd6990624ul, 0xf40e3585ul, 0x106aa070ul,
    0x19a4c116ul, 0x1e376c08ul, 0x2748774cul, 0x34b0bcb5ul, 0x391c0cb3ul, 0x4ed8aa4aul,
    0x5b9cca4ful, 0x682e6ff3ul, 0x748f82eeul, 0x78a5636ful, 0x84c87814ul, 0x8cc70208ul,
    0x90befffaul, 0xa4506cebul, 0xbef9a3f7ul, 0xc67178f2ul,
};

/* 5.3.3: the first 32 bits of the fractional parts of the square roots of the first 8
 * primes. */
static const uint32_t sha_h0[8] = {
    0x6a09e667ul, 0xbb67ae85ul, 0x3c6ef372ul, 0xa54ff53aul,
    0x510e527ful, 0x9b05688cul, 0x1f83d9abul, 0x5be0cd19ul,
};

static uint32_t rotr(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

/* 4.1.2 */
static uint32_t ch(uint32_t x, uint32_t y, uint32_t z) { return (x & y) ^ (~x & z); }
static uint32_t maj(uint32_t x, uint32_t y, uint32_t z) { return (x & y) ^ (x & z) ^ (y & z); }
static uint32_t big_sigma0(uint32_t x) { return rotr(x, 2) ^ rotr(x, 13) ^ rotr(x, 22); }
static uint32_t big_sigma1(uint32_t x) { return rotr(x, 6) ^ rotr(x, 11) ^ rotr(x, 25); }
static uint32_t small_sigma0(uint32_t x) { return rotr(x, 7) ^ rotr(x, 18) ^ (x >> 3); }
static uint32_t small_sigma1(uint32_t x) { return rotr(x, 17) ^ rotr(x, 19) ^ (x >> 10); }

static uint32_t get_be32(const uint8_t *p)
{
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) |
           (uint32_t)p[3];
}

static void put_be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)((v >> 16) & 0xFFu);
    p[2] = (uint8_t)((v >> 8) & 0xFFu);
    p[3] = (uint8_t)(v & 0xFFu);
}

/* 6.2.2, one 512-bit block. The message schedule W_t is kept as a rolling window of 16
 * words (W_t depends on W_{t-2}, W_{t-7}, W_{t-15}, W_{t-16} only): 64 bytes of stack
 * instead of 256, which matters on an AVR. */
static void sha256_compress(uint32_t h[8], const uint8_t block[64])
{
    uint32_t w[16];
    uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5], g = h[6], hh = h[7];
    unsigned t;

    for (t = 0; t < 16; t++) {
        w[t] = get_be32(block + 4 * t);
    }
    for (t = 0; t < 64; t++) {
        uint32_t t1, t2;
        if (t >= 16) { /* W_t = s1(W_{t-2}) + W_{t-7} + s0(W_{t-15}) + W_{t-16} */
            w[t & 15u] = small_sigma1(w[(t - 2) & 15u]) + w[(t - 7) & 15u] +
                         small_sigma0(w[(t - 15) & 15u]) + w[t & 15u];
        }
        t1 = hh + big_sigma1(e) + ch(e, f, g) + HD2_ROM_U32(sha_k, t) + w[t & 15u];
        t2 = big_sigma0(a) + maj(a, b, c);
        hh = g;
        g = f;
        f = e;
        e = d + t1;
        d = c;
        c = b;
        b = a;
        a = t1 + t2;
    }
    h[0] += a;
    h[1] += b;
    h[2] += c;
    h[3] += d;
    h[4] += e;
    h[5] += f;
    h[6] += g;
    h[7] += hh;
}

void hd2_sha256_init(hd2_sha256_t *ctx)
{
    memcpy(ctx->h, sha_h0, sizeof ctx->h);
    ctx->bytes_lo = 0;
    ctx->bytes_hi = 0;
    ctx->used = 0;
}

void hd2_sha256_update(hd2_sha256_t *ctx, const uint8_t *data, size_t len)
{
    while (len > 0) {
        size_t room = 64u - ctx->used;
        size_t n = len < room ? len : room;
        memcpy(ctx->block + ctx->used, data, n);
        ctx->used = (uint8_t)(ctx->used + n);
        data += n;
        len -= n;
        ctx->bytes_lo += (uint32_t)n;
        if (ctx->bytes_lo < (uint32_t)n) {
            ctx->bytes_hi++;
        }
        if (ctx->used == 64u) {
            sha256_compress(ctx->h, ctx->block);
            ctx->used = 0;
        }
    }
}

/* 5.1.1 padding: a 1 bit, zeros to 448 mod 512, the message length in bits (64-bit BE). */
void hd2_sha256_final(hd2_sha256_t *ctx, uint8_t digest[32])
{
    uint32_t bits_hi = (ctx->bytes_hi << 3) | (ctx->bytes_lo >> 29);
    uint32_t bits_lo = ctx->bytes_lo << 3;
    unsigned i;

    ctx->block[ctx->used++] = 0x80u;
    if (ctx->used > 56u) {
        memset(ctx->block + ctx->used, 0, 64u - ctx->used);
        sha256_compress(ctx->h, ctx->block);
        ctx->used = 0;
    }
    memset(ctx->block + ctx->used, 0, 56u - ctx->used);
    put_be32(ctx->block + 56, bits_hi);
    put_be32(ctx->block + 60, bits_lo);
    sha256_compress(ctx->h, ctx->block);
    for (i = 0; i < 8; i++) {
        put_be32(digest + 4 * i, ctx->h[i]);
    }
    memset(ctx, 0, sizeof *ctx); /* leave no key-derived state behind */
}

/* ------------------------------------------------------------------------------------ */
/* HMAC-SHA256, RFC 2104: H((K0 ^ opad) || H((K0 ^ ipad) || m)), B = 64.                  */

void hd2_hmac_key_init(hd2_hmac_key_t *key, const uint8_t *secret, size_t secret_len)
{
    uint8_t k0[64];
    uint8_t pad[64];
    unsigned i;

    memset(k0, 0, sizeof k0);
    if (secret_len > sizeof k0) { /* keys longer than B are hashed first */
        hd2_sha256_t ctx;
        hd2_sha256_init(&ctx);
        hd2_sha256_update(&ctx, secret, secret_len);
        hd2_sha256_final(&ctx, k0);
    } else if (secret_len > 0) {
        memcpy(k0, secret, secret_len);
    }
    for (i = 0; i < 64; i++) {
        pad[i] = (uint8_t)(k0[i] ^ 0x36u);
    }
    hd2_sha256_init(&key->inner);
    hd2_sha256_update(&key->inner, pad, sizeof pad);
    for (i = 0; i < 64; i++) {
        pad[i] = (uint8_t)(k0[i] ^ 0x5cu);
    }
    hd2_sha256_init(&key->outer);
    hd2_sha256_update(&key->outer, pad, sizeof pad);
    memset(k0, 0, sizeof k0);
    memset(pad, 0, sizeof pad);
}

void hd2_hmac_sha256(const hd2_hmac_key_t *key, const uint8_t *msg, size_t len,
                     uint8_t mac[32])
{
    hd2_sha256_t ctx;
    uint8_t inner[32];

    ctx = key->inner;
    hd2_sha256_update(&ctx, msg, len);
    hd2_sha256_final(&ctx, inner);
    ctx = key->outer;
    hd2_sha256_update(&ctx, inner, sizeof inner);
    hd2_sha256_final(&ctx, mac);
}

/* Constant-time comparison of n bytes: 1 when equal. */
static int equal_ct(const uint8_t *a, const uint8_t *b, size_t n)
{
    uint8_t diff = 0;
    size_t i;
    for (i = 0; i < n; i++) {
        diff = (uint8_t)(diff | (a[i] ^ b[i]));
    }
    return diff == 0;
}

/* ------------------------------------------------------------------------------------ */
/* Replay window (docs/protocol.md, "The replay window").                                 */

enum { REPLAY_DROP = 0, REPLAY_NEWER = 1, REPLAY_INSIDE = 2 };

/* Classifies seq; *distance is how far ahead (NEWER) or behind (INSIDE) it is. */
static int replay_classify(const hd2_replay_t *w, uint32_t seq, uint32_t *distance)
{
    uint32_t ahead, behind;
    if (!w->started) {
        *distance = 1;
        return REPLAY_NEWER;
    }
    ahead = (uint32_t)(seq - w->newest);
    if (ahead != 0 && ahead < 0x80000000ul) {
        *distance = ahead;
        return REPLAY_NEWER;
    }
    behind = (uint32_t)(w->newest - seq); /* 0 for a repeat of the newest */
    if (behind >= HD2_REPLAY_WINDOW || ((w->bitmap >> behind) & 1u)) {
        return REPLAY_DROP;
    }
    *distance = behind;
    return REPLAY_INSIDE;
}

void hd2_replay_init(hd2_replay_t *w)
{
    w->newest = 0;
    w->bitmap = 0;
    w->started = 0;
}

int hd2_replay_check(const hd2_replay_t *w, uint32_t seq)
{
    uint32_t distance;
    return replay_classify(w, seq, &distance) != REPLAY_DROP;
}

int hd2_replay_accept(hd2_replay_t *w, uint32_t seq)
{
    uint32_t distance = 0;
    switch (replay_classify(w, seq, &distance)) {
    case REPLAY_NEWER:
        w->bitmap = distance >= HD2_REPLAY_WINDOW ? 1u : ((w->bitmap << distance) | 1u);
        w->newest = seq;
        w->started = 1;
        return 1;
    case REPLAY_INSIDE:
        w->bitmap |= (uint64_t)1u << distance;
        return 1;
    default:
        return 0;
    }
}

uint32_t hd2_next_seq(uint32_t seq)
{
    uint32_t next = (uint32_t)(seq + 1u);
    return next == HD2_NO_SEQ ? 0u : next;
}

/* ------------------------------------------------------------------------------------ */
/* Codec.                                                                                 */

const char *hd2_status_name(hd2_status_t status)
{
    switch (status) {
    case HD2_OK: return "OK";
    case HD2_TRUNCATED: return "TRUNCATED";
    case HD2_OVERSIZED: return "OVERSIZED";
    case HD2_BAD_MAGIC: return "BAD_MAGIC";
    case HD2_BAD_VERSION: return "BAD_VERSION";
    case HD2_BAD_TYPE: return "BAD_TYPE";
    case HD2_BAD_LENGTH: return "BAD_LENGTH";
    case HD2_BAD_CRC: return "BAD_CRC";
    case HD2_BAD_SIGNATURE: return "BAD_SIGNATURE";
    case HD2_UNSIGNED: return "UNSIGNED";
    case HD2_REPLAYED: return "REPLAYED";
    case HD2_NON_FINITE: return "NON_FINITE";
    case HD2_WRONG_SOURCE: return "WRONG_SOURCE";
    }
    return "UNKNOWN";
}

static size_t payload_size(unsigned type)
{
    switch (type) {
    case HD2_HELLO: return HD2_PAYLOAD_HELLO;
    case HD2_HELLO_ACK: return HD2_PAYLOAD_HELLO_ACK;
    case HD2_COMMAND: return HD2_PAYLOAD_COMMAND;
    case HD2_TELEMETRY: return HD2_PAYLOAD_TELEMETRY;
    default: return 0;
    }
}

size_t hd2_packet_size(hd2_type_t type, int is_signed)
{
    size_t n = payload_size((unsigned)type);
    if (n == 0) {
        return 0;
    }
    return HD2_HEADER_SIZE + n + HD2_CRC_SIZE + (is_signed ? HD2_TAG_SIZE : 0u);
}

static int payload_finite(const hd2_packet_t *pkt)
{
    switch (pkt->type) {
    case HD2_COMMAND:
        return f32_finite(pkt->p.command.u1) && f32_finite(pkt->p.command.u2);
    case HD2_TELEMETRY: {
        const hd2_telemetry_t *t = &pkt->p.telemetry;
        return f32_finite(t->x) && f32_finite(t->y) && f32_finite(t->theta) &&
               f32_finite(t->v1) && f32_finite(t->v2) && f32_finite(t->i1) &&
               f32_finite(t->i2) && f32_finite(t->u1) && f32_finite(t->u2) &&
               f32_finite(t->battery_v);
    }
    case HD2_HELLO_ACK:
        return f32_finite(pkt->p.hello_ack.u_max);
    case HD2_HELLO:
        return 1;
    }
    return 0;
}

static void write_payload(const hd2_packet_t *pkt, uint8_t *p)
{
    switch (pkt->type) {
    case HD2_COMMAND: {
        const hd2_command_t *c = &pkt->p.command;
        put_f32(p + 0, c->u1);
        put_f32(p + 4, c->u2);
        put_u16(p + 8, c->flags);
        put_u16(p + 10, 0);
        break;
    }
    case HD2_TELEMETRY: {
        const hd2_telemetry_t *t = &pkt->p.telemetry;
        put_u32(p + 0, t->sample_index);
        put_u32(p + 4, t->sample_period_us);
        put_u64(p + 8, t->sample_time_us);
        put_f32(p + 16, t->x);
        put_f32(p + 20, t->y);
        put_f32(p + 24, t->theta);
        put_f32(p + 28, t->v1);
        put_f32(p + 32, t->v2);
        put_f32(p + 36, t->i1);
        put_f32(p + 40, t->i2);
        put_f32(p + 44, t->u1);
        put_f32(p + 48, t->u2);
        put_f32(p + 52, t->battery_v);
        put_u16(p + 56, t->status);
        put_u16(p + 58, 0);
        put_u32(p + 60, t->commands_received);
        put_u32(p + 64, t->commands_missed);
        put_u32(p + 68, t->commands_rejected);
        put_u32(p + 72, t->applied_command_seq);
        break;
    }
    case HD2_HELLO: {
        const hd2_hello_t *h = &pkt->p.hello;
        put_u32(p + 0, h->nonce);
        put_u32(p + 4, h->sample_period_us);
        put_u32(p + 8, h->watchdog_timeout_us);
        break;
    }
    case HD2_HELLO_ACK: {
        const hd2_hello_ack_t *a = &pkt->p.hello_ack;
        put_u32(p + 0, a->nonce);
        put_u8(p + 4, a->firmware_major);
        put_u8(p + 5, a->firmware_minor);
        put_u8(p + 6, a->firmware_patch);
        put_u8(p + 7, 0);
        put_u32(p + 8, a->capabilities);
        put_u32(p + 12, a->sample_period_us);
        put_u32(p + 16, a->watchdog_timeout_us);
        put_f32(p + 20, a->u_max);
        put_u32(p + 24, a->last_command_seq);
        break;
    }
    }
}

size_t hd2_encode(const hd2_packet_t *pkt, const hd2_hmac_key_t *key, uint8_t *out, size_t cap)
{
    size_t plen = payload_size((unsigned)pkt->type);
    size_t crc_at = HD2_HEADER_SIZE + plen;
    size_t total = hd2_packet_size(pkt->type, key != NULL);
    const hd2_header_t *h = &pkt->header;

    if (plen == 0 || cap < total || h->seq == HD2_NO_SEQ || !payload_finite(pkt)) {
        return 0;
    }
    put_u8(out + 0, HD2_MAGIC_0);
    put_u8(out + 1, HD2_MAGIC_1);
    put_u8(out + 2, HD2_PROTOCOL_VERSION);
    put_u8(out + 3, (uint8_t)pkt->type);
    put_u8(out + 4, (uint8_t)((h->flags & ~HD2_FLAG_SIGNED) | (key ? HD2_FLAG_SIGNED : 0u)));
    put_u8(out + 5, 0);
    put_u16(out + 6, (uint16_t)plen);
    put_u32(out + 8, h->seq);
    put_u32(out + 12, h->session);
    put_u64(out + 16, h->timestamp_us);
    put_u64(out + 24, h->echo_timestamp_us);
    put_u32(out + 32, h->echo_seq);
    put_u32(out + 36, h->echo_hold_us);
    write_payload(pkt, out + HD2_HEADER_SIZE);
    put_u32(out + crc_at, hd2_crc32(0, out, crc_at));
    if (key) {
        uint8_t mac[32];
        hd2_hmac_sha256(key, out, crc_at + HD2_CRC_SIZE, mac);
        memcpy(out + crc_at + HD2_CRC_SIZE, mac, HD2_TAG_SIZE);
    }
    return total;
}

/* The payload's floats, as bits, must all be finite. */
static int wire_floats_finite(unsigned type, const uint8_t *p)
{
    unsigned first, count, i;
    switch (type) {
    case HD2_COMMAND: first = 0; count = 2; break;
    case HD2_TELEMETRY: first = 16; count = 10; break;
    case HD2_HELLO_ACK: first = 20; count = 1; break;
    default: return 1;
    }
    for (i = 0; i < count; i++) {
        if (!bits_finite(get_u32(p + first + 4 * i))) {
            return 0;
        }
    }
    return 1;
}

static void read_payload(unsigned type, const uint8_t *p, hd2_packet_t *out)
{
    switch (type) {
    case HD2_COMMAND: {
        hd2_command_t *c = &out->p.command;
        c->u1 = get_f32(p + 0);
        c->u2 = get_f32(p + 4);
        c->flags = get_u16(p + 8);
        break;
    }
    case HD2_TELEMETRY: {
        hd2_telemetry_t *t = &out->p.telemetry;
        t->sample_index = get_u32(p + 0);
        t->sample_period_us = get_u32(p + 4);
        t->sample_time_us = get_u64(p + 8);
        t->x = get_f32(p + 16);
        t->y = get_f32(p + 20);
        t->theta = get_f32(p + 24);
        t->v1 = get_f32(p + 28);
        t->v2 = get_f32(p + 32);
        t->i1 = get_f32(p + 36);
        t->i2 = get_f32(p + 40);
        t->u1 = get_f32(p + 44);
        t->u2 = get_f32(p + 48);
        t->battery_v = get_f32(p + 52);
        t->status = get_u16(p + 56);
        t->commands_received = get_u32(p + 60);
        t->commands_missed = get_u32(p + 64);
        t->commands_rejected = get_u32(p + 68);
        t->applied_command_seq = get_u32(p + 72);
        break;
    }
    case HD2_HELLO: {
        hd2_hello_t *h = &out->p.hello;
        h->nonce = get_u32(p + 0);
        h->sample_period_us = get_u32(p + 4);
        h->watchdog_timeout_us = get_u32(p + 8);
        break;
    }
    case HD2_HELLO_ACK: {
        hd2_hello_ack_t *a = &out->p.hello_ack;
        a->nonce = get_u32(p + 0);
        a->firmware_major = p[4];
        a->firmware_minor = p[5];
        a->firmware_patch = p[6];
        a->capabilities = get_u32(p + 8);
        a->sample_period_us = get_u32(p + 12);
        a->watchdog_timeout_us = get_u32(p + 16);
        a->u_max = get_f32(p + 20);
        a->last_command_seq = get_u32(p + 24);
        break;
    }
    default:
        break;
    }
}

hd2_status_t hd2_decode(const uint8_t *data, size_t len, const hd2_hmac_key_t *key,
                        hd2_replay_t *replay, hd2_packet_t *out)
{
    unsigned type;
    size_t plen, expected, crc_at;
    uint8_t flags;
    uint32_t seq;

    if (len > HD2_MAX_PACKET_SIZE) return HD2_OVERSIZED;
    if (len < 4) return HD2_TRUNCATED;
    if (data[0] != HD2_MAGIC_0 || data[1] != HD2_MAGIC_1) return HD2_BAD_MAGIC;
    if (data[2] != HD2_PROTOCOL_VERSION) return HD2_BAD_VERSION;
    if (len < HD2_HEADER_SIZE) return HD2_TRUNCATED;
    type = data[3];
    plen = payload_size(type);
    if (plen == 0) return HD2_BAD_TYPE;
    if (get_u16(data + 6) != plen) return HD2_BAD_LENGTH;
    flags = data[4];
    crc_at = HD2_HEADER_SIZE + plen;
    expected = crc_at + HD2_CRC_SIZE + ((flags & HD2_FLAG_SIGNED) ? HD2_TAG_SIZE : 0u);
    if (len < expected) return HD2_TRUNCATED;
    if (len > expected) return HD2_BAD_LENGTH;
    if (hd2_crc32(0, data, crc_at) != get_u32(data + crc_at)) return HD2_BAD_CRC;
    if (key) {
        uint8_t mac[32];
        if (!(flags & HD2_FLAG_SIGNED)) return HD2_UNSIGNED;
        hd2_hmac_sha256(key, data, crc_at + HD2_CRC_SIZE, mac);
        if (!equal_ct(mac, data + crc_at + HD2_CRC_SIZE, HD2_TAG_SIZE)) return HD2_BAD_SIGNATURE;
    }
    if (!wire_floats_finite(type, data + HD2_HEADER_SIZE)) return HD2_NON_FINITE;
    seq = get_u32(data + 8);
    if (replay && !hd2_replay_accept(replay, seq)) return HD2_REPLAYED;

    out->type = (hd2_type_t)type;
    out->header.seq = seq;
    out->header.session = get_u32(data + 12);
    out->header.timestamp_us = get_u64(data + 16);
    out->header.echo_timestamp_us = get_u64(data + 24);
    out->header.echo_seq = get_u32(data + 32);
    out->header.echo_hold_us = get_u32(data + 36);
    out->header.flags = flags;
    read_payload(type, data + HD2_HEADER_SIZE, out);
    return HD2_OK;
}
