/*
 * test_codec.c - host test program for hd2_codec.c.
 *
 *   ./test_codec            self-tests: CRC-32, SHA-256 (FIPS 180-4 examples), HMAC-SHA256
 *                           (RFC 4231 test cases), round trips, replay window basics.
 *   ./test_codec --lines    line protocol on stdin/stdout, driven by
 *                           tests/unit/test_firmware_codec.py with the shared vectors:
 *
 *   K <hex>|-                          set the HMAC key (or none)              -> "OK"
 *   D <0|1> <seen,seen,...|-> <hex>    decode (1: with the key) into a window that has
 *                                      accepted the listed seqs      -> "OK <fields>" | "ERR <NAME>"
 *   E <0|1> <TYPE> <fields>            encode (1: signed)                  -> "<hex>" | "ERR"
 *   R <seq> <seq> ...                  replay verdicts from a fresh window -> "1101..."
 *
 * <fields> = seq session timestamp_us echo_timestamp_us echo_seq echo_hold_us flags, then
 * the payload fields in wire order (docs/protocol.md), integers in decimal, floats as "f"
 * followed by their 8 hex digits of binary32 bits (so nothing is lost in printing).
 */
#include "hd2_codec.h"

#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures = 0;

#define CHECK(cond)                                                                  \
    do {                                                                             \
        if (!(cond)) {                                                               \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
            failures++;                                                              \
        }                                                                            \
    } while (0)

/* ---------------------------------------------------------------------------------- */

static size_t from_hex(const char *hex, uint8_t *out, size_t cap)
{
    size_t n = strlen(hex), i;
    if (n % 2 != 0 || n / 2 > cap) {
        return (size_t)-1;
    }
    for (i = 0; i < n / 2; i++) {
        unsigned v;
        if (sscanf(hex + 2 * i, "%2x", &v) != 1) {
            return (size_t)-1;
        }
        out[i] = (uint8_t)v;
    }
    return n / 2;
}

static void print_hex(const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        printf("%02x", p[i]);
    }
}

static int hex_equals(const uint8_t *p, size_t n, const char *hex)
{
    uint8_t want[128];
    size_t m = from_hex(hex, want, sizeof want);
    return m == n && memcmp(p, want, n) == 0;
}

static uint32_t bits_of(float f)
{
    uint32_t b;
    memcpy(&b, &f, sizeof b);
    return b;
}

static float float_of(uint32_t b)
{
    float f;
    memcpy(&f, &b, sizeof f);
    return f;
}

/* ---------------------------------------------------------------------------------- */
/* Self-tests.                                                                          */

static void sha256_hex_check(const uint8_t *msg, size_t len, const char *want)
{
    hd2_sha256_t ctx;
    uint8_t d[32];
    hd2_sha256_init(&ctx);
    hd2_sha256_update(&ctx, msg, len);
    hd2_sha256_final(&ctx, d);
    CHECK(hex_equals(d, 32, want));
}

static void hmac_hex_check(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t len,
                           const char *want, size_t want_len)
{
    hd2_hmac_key_t k;
    uint8_t mac[32];
    hd2_hmac_key_init(&k, key, key_len);
    hd2_hmac_sha256(&k, msg, len, mac);
    CHECK(hex_equals(mac, want_len, want));
}

static void test_crc32(void)
{
    const uint8_t check[] = "123456789";
    CHECK(hd2_crc32(0, check, 9) == 0xCBF43926ul);
    CHECK(hd2_crc32(0, check, 0) == 0);
    CHECK(hd2_crc32(hd2_crc32(0, check, 4), check + 4, 5) == 0xCBF43926ul);
}

static void test_sha256(void)
{
    static uint8_t million[1000];
    const char *two_blocks = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    hd2_sha256_t ctx;
    uint8_t d[32];
    unsigned i;

    sha256_hex_check((const uint8_t *)"", 0,
                     "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
    sha256_hex_check((const uint8_t *)"abc", 3,
                     "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    sha256_hex_check((const uint8_t *)two_blocks, strlen(two_blocks),
                     "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
    memset(million, 'a', sizeof million); /* one million 'a', fed in 1000-byte pieces */
    hd2_sha256_init(&ctx);
    for (i = 0; i < 1000; i++) {
        hd2_sha256_update(&ctx, million, sizeof million);
    }
    hd2_sha256_final(&ctx, d);
    CHECK(hex_equals(d, 32, "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"));
    /* 55, 56, 63 and 64 bytes: the padding boundaries */
    sha256_hex_check(million, 55, "9f4390f8d30c2dd92ec9f095b65e2b9ae9b0a925a5258e241c9f1e910f734318");
    sha256_hex_check(million, 56, "b35439a4ac6f0948b6d6f9e3c6af0f5f590ce20f1bde7090ef7970686ec6738a");
    sha256_hex_check(million, 63, "7d3e74a05d7db15bce4ad9ec0658ea98e3f06eeecf16b4c6fff2da457ddc2f34");
    sha256_hex_check(million, 64, "ffe054fe7ae0cb6dc65c3af9b61d5209f439851db43d0ba5997337df154668eb");
}

static void test_hmac(void)
{
    uint8_t key[131], data[152];
    const char *t2 = "what do ya want for nothing?";
    const char *t6 = "Test Using Larger Than Block-Size Key - Hash Key First";
    const char *t7 = "This is a test using a larger than block-size key and a larger than "
                     "block-size data. The key needs to be hashed before being used by the "
                     "HMAC algorithm.";

    /* RFC 4231 test case 1 */
    memset(key, 0x0b, 20);
    hmac_hex_check(key, 20, (const uint8_t *)"Hi There", 8,
                   "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7", 32);
    /* 2: a short key */
    hmac_hex_check((const uint8_t *)"Jefe", 4, (const uint8_t *)t2, strlen(t2),
                   "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843", 32);
    /* 3 */
    memset(key, 0xaa, 20);
    memset(data, 0xdd, 50);
    hmac_hex_check(key, 20, data, 50,
                   "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe", 32);
    /* 5: truncated to 128 bits, as this protocol does */
    memset(key, 0x0c, 20);
    hmac_hex_check(key, 20, (const uint8_t *)"Test With Truncation", 20,
                   "a3b6167473100ee06e0c796c2955552b", 16);
    /* 6 and 7: a 131-byte key, hashed first */
    memset(key, 0xaa, 131);
    hmac_hex_check(key, 131, (const uint8_t *)t6, strlen(t6),
                   "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54", 32);
    hmac_hex_check(key, 131, (const uint8_t *)t7, strlen(t7),
                   "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2", 32);
}

static void test_round_trip(void)
{
    hd2_hmac_key_t key;
    hd2_packet_t pkt, got;
    uint8_t buf[HD2_MAX_PACKET_SIZE];
    size_t n;

    memset(&pkt, 0, sizeof pkt);
    pkt.type = HD2_TELEMETRY;
    pkt.header.seq = 42;
    pkt.header.timestamp_us = 0x0102030405060708ull;
    pkt.header.echo_seq = HD2_NO_SEQ;
    pkt.p.telemetry.theta = -1.5f;
    pkt.p.telemetry.battery_v = 24.0f;
    pkt.p.telemetry.applied_command_seq = HD2_NO_SEQ;
    hd2_hmac_key_init(&key, (const uint8_t *)"key", 3);

    n = hd2_encode(&pkt, &key, buf, sizeof buf);
    CHECK(n == 136 && n == hd2_packet_size(HD2_TELEMETRY, 1));
    CHECK(hd2_decode(buf, n, &key, NULL, &got) == HD2_OK);
    CHECK(got.header.timestamp_us == 0x0102030405060708ull);
    CHECK(got.header.flags == HD2_FLAG_SIGNED);
    CHECK(got.p.telemetry.theta == -1.5f && got.p.telemetry.battery_v == 24.0f);
    CHECK(hd2_decode(buf, n, NULL, NULL, &got) == HD2_OK); /* no key: tag not checked */
    buf[n - 1] ^= 1u;
    CHECK(hd2_decode(buf, n, &key, NULL, &got) == HD2_BAD_SIGNATURE);

    n = hd2_encode(&pkt, NULL, buf, sizeof buf);
    CHECK(n == 120);
    CHECK(hd2_decode(buf, n, &key, NULL, &got) == HD2_UNSIGNED);
    CHECK(hd2_encode(&pkt, NULL, buf, 119) == 0); /* no room */
    pkt.p.telemetry.i1 = float_of(0x7FC00000ul); /* NaN is never encoded */
    CHECK(hd2_encode(&pkt, NULL, buf, sizeof buf) == 0);
    pkt.p.telemetry.i1 = 0.0f;
    pkt.header.seq = HD2_NO_SEQ;
    CHECK(hd2_encode(&pkt, NULL, buf, sizeof buf) == 0);
    CHECK(hd2_next_seq(0xFFFFFFFEul) == 0 && hd2_next_seq(7) == 8);
}

static void test_replay(void)
{
    hd2_replay_t w;
    hd2_replay_init(&w);
    CHECK(hd2_replay_accept(&w, 100));
    CHECK(!hd2_replay_accept(&w, 100));
    CHECK(hd2_replay_check(&w, 37) && hd2_replay_accept(&w, 37)); /* 63 behind */
    CHECK(!hd2_replay_check(&w, 36));                             /* 64 behind */
    CHECK(hd2_replay_accept(&w, 0x80000064ul) == 0);              /* 2^31 ahead: old */
    CHECK(hd2_replay_accept(&w, 0x80000063ul));                   /* 2^31 - 1 ahead */
}

static int self_test(void)
{
    test_crc32();
    test_sha256();
    test_hmac();
    test_round_trip();
    test_replay();
    if (failures == 0) {
        printf("test_codec: all self-tests passed\n");
    }
    return failures == 0 ? 0 : 1;
}

/* ---------------------------------------------------------------------------------- */
/* Line protocol.                                                                       */

/* The next token of *cursor separated by any of seps, NUL-terminated in place (strtok_r
 * is POSIX, not C99). NULL at the end. */
static char *next_token(char **cursor, const char *seps)
{
    char *start = *cursor, *end;
    if (!start) return NULL;
    start += strspn(start, seps);
    if (*start == '\0') {
        *cursor = start;
        return NULL;
    }
    end = start + strcspn(start, seps);
    if (*end != '\0') *end++ = '\0';
    *cursor = end;
    return start;
}

static const char *type_name(hd2_type_t t)
{
    switch (t) {
    case HD2_HELLO: return "HELLO";
    case HD2_HELLO_ACK: return "HELLO_ACK";
    case HD2_COMMAND: return "COMMAND";
    case HD2_TELEMETRY: return "TELEMETRY";
    }
    return "?";
}

static void print_f(float f) { printf(" f%08" PRIx32, bits_of(f)); }

static void print_packet(const hd2_packet_t *p)
{
    const hd2_header_t *h = &p->header;
    printf("OK %s %" PRIu32 " %" PRIu32 " %" PRIu64 " %" PRIu64 " %" PRIu32 " %" PRIu32 " %u",
           type_name(p->type), h->seq, h->session, h->timestamp_us, h->echo_timestamp_us,
           h->echo_seq, h->echo_hold_us, (unsigned)h->flags);
    switch (p->type) {
    case HD2_COMMAND:
        print_f(p->p.command.u1);
        print_f(p->p.command.u2);
        printf(" %u", (unsigned)p->p.command.flags);
        break;
    case HD2_TELEMETRY: {
        const hd2_telemetry_t *t = &p->p.telemetry;
        printf(" %" PRIu32 " %" PRIu32 " %" PRIu64, t->sample_index, t->sample_period_us,
               t->sample_time_us);
        print_f(t->x);
        print_f(t->y);
        print_f(t->theta);
        print_f(t->v1);
        print_f(t->v2);
        print_f(t->i1);
        print_f(t->i2);
        print_f(t->u1);
        print_f(t->u2);
        print_f(t->battery_v);
        printf(" %u %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32, (unsigned)t->status,
               t->commands_received, t->commands_missed, t->commands_rejected,
               t->applied_command_seq);
        break;
    }
    case HD2_HELLO:
        printf(" %" PRIu32 " %" PRIu32 " %" PRIu32, p->p.hello.nonce, p->p.hello.sample_period_us,
               p->p.hello.watchdog_timeout_us);
        break;
    case HD2_HELLO_ACK: {
        const hd2_hello_ack_t *a = &p->p.hello_ack;
        printf(" %" PRIu32 " %u %u %u %" PRIu32 " %" PRIu32 " %" PRIu32, a->nonce,
               (unsigned)a->firmware_major, (unsigned)a->firmware_minor,
               (unsigned)a->firmware_patch, a->capabilities, a->sample_period_us,
               a->watchdog_timeout_us);
        print_f(a->u_max);
        printf(" %" PRIu32, a->last_command_seq);
        break;
    }
    }
    printf("\n");
}

/* Reads the next space-separated token as an unsigned integer, or a float "fXXXXXXXX". */
static int next_u64(char **save, uint64_t *v)
{
    char *tok = next_token(save, " \n");
    char *end;
    if (!tok) return 0;
    *v = strtoull(tok, &end, 10);
    return *end == '\0';
}

static int next_u32(char **save, uint32_t *v)
{
    uint64_t x;
    if (!next_u64(save, &x) || x > 0xFFFFFFFFull) return 0;
    *v = (uint32_t)x;
    return 1;
}

static int next_u16(char **save, uint16_t *v)
{
    uint64_t x;
    if (!next_u64(save, &x) || x > 0xFFFFu) return 0;
    *v = (uint16_t)x;
    return 1;
}

static int next_u8(char **save, uint8_t *v)
{
    uint64_t x;
    if (!next_u64(save, &x) || x > 0xFFu) return 0;
    *v = (uint8_t)x;
    return 1;
}

static int next_f(char **save, float *f)
{
    char *tok = next_token(save, " \n");
    char *end;
    unsigned long bits;
    if (!tok || tok[0] != 'f') return 0;
    bits = strtoul(tok + 1, &end, 16);
    if (*end != '\0') return 0;
    *f = float_of((uint32_t)bits);
    return 1;
}

static int parse_fields(char **s, hd2_packet_t *p)
{
    hd2_header_t *h = &p->header;
    int ok = next_u32(s, &h->seq) && next_u32(s, &h->session) && next_u64(s, &h->timestamp_us) &&
             next_u64(s, &h->echo_timestamp_us) && next_u32(s, &h->echo_seq) &&
             next_u32(s, &h->echo_hold_us) && next_u8(s, &h->flags);
    if (!ok) return 0;
    switch (p->type) {
    case HD2_COMMAND:
        return next_f(s, &p->p.command.u1) && next_f(s, &p->p.command.u2) &&
               next_u16(s, &p->p.command.flags);
    case HD2_TELEMETRY: {
        hd2_telemetry_t *t = &p->p.telemetry;
        return next_u32(s, &t->sample_index) && next_u32(s, &t->sample_period_us) &&
               next_u64(s, &t->sample_time_us) && next_f(s, &t->x) && next_f(s, &t->y) &&
               next_f(s, &t->theta) && next_f(s, &t->v1) && next_f(s, &t->v2) &&
               next_f(s, &t->i1) && next_f(s, &t->i2) && next_f(s, &t->u1) &&
               next_f(s, &t->u2) && next_f(s, &t->battery_v) && next_u16(s, &t->status) &&
               next_u32(s, &t->commands_received) && next_u32(s, &t->commands_missed) &&
               next_u32(s, &t->commands_rejected) && next_u32(s, &t->applied_command_seq);
    }
    case HD2_HELLO:
        return next_u32(s, &p->p.hello.nonce) && next_u32(s, &p->p.hello.sample_period_us) &&
               next_u32(s, &p->p.hello.watchdog_timeout_us);
    case HD2_HELLO_ACK: {
        hd2_hello_ack_t *a = &p->p.hello_ack;
        return next_u32(s, &a->nonce) && next_u8(s, &a->firmware_major) &&
               next_u8(s, &a->firmware_minor) && next_u8(s, &a->firmware_patch) &&
               next_u32(s, &a->capabilities) && next_u32(s, &a->sample_period_us) &&
               next_u32(s, &a->watchdog_timeout_us) && next_f(s, &a->u_max) &&
               next_u32(s, &a->last_command_seq);
    }
    }
    return 0;
}

static int parse_type(const char *name, hd2_type_t *t)
{
    if (!name) return 0;
    if (strcmp(name, "HELLO") == 0) *t = HD2_HELLO;
    else if (strcmp(name, "HELLO_ACK") == 0) *t = HD2_HELLO_ACK;
    else if (strcmp(name, "COMMAND") == 0) *t = HD2_COMMAND;
    else if (strcmp(name, "TELEMETRY") == 0) *t = HD2_TELEMETRY;
    else return 0;
    return 1;
}

static int line_mode(void)
{
    static char line[8192];
    hd2_hmac_key_t key;
    int have_key = 0;

    while (fgets(line, sizeof line, stdin)) {
        char *save = line;
        char *cmd = next_token(&save, " \n");
        if (!cmd) continue;
        if (strcmp(cmd, "K") == 0) {
            char *hex = next_token(&save, " \n");
            uint8_t secret[128];
            size_t n;
            if (!hex || strcmp(hex, "-") == 0) {
                have_key = 0;
            } else if ((n = from_hex(hex, secret, sizeof secret)) != (size_t)-1) {
                hd2_hmac_key_init(&key, secret, n);
                have_key = 1;
            }
            printf("OK\n");
        } else if (strcmp(cmd, "D") == 0) {
            char *use_key = next_token(&save, " \n");
            char *seen = next_token(&save, " \n");
            char *hex = next_token(&save, " \n");
            static uint8_t buf[4096];
            hd2_replay_t window;
            hd2_packet_t pkt;
            hd2_status_t st;
            size_t n;
            if (!use_key || !seen) {
                printf("ERR PARSE\n");
                continue;
            }
            n = hex ? from_hex(hex, buf, sizeof buf) : 0; /* an empty datagram has no hex */
            if (n == (size_t)-1) {
                printf("ERR PARSE\n");
                continue;
            }
            hd2_replay_init(&window);
            if (strcmp(seen, "-") != 0) {
                char *save2 = seen;
                char *s;
                while ((s = next_token(&save2, ",")) != NULL) {
                    hd2_replay_accept(&window, (uint32_t)strtoul(s, NULL, 10));
                }
            }
            st = hd2_decode(buf, n, (use_key[0] == '1' && have_key) ? &key : NULL, &window, &pkt);
            if (st == HD2_OK) print_packet(&pkt);
            else printf("ERR %s\n", hd2_status_name(st));
        } else if (strcmp(cmd, "E") == 0) {
            char *sign = next_token(&save, " \n");
            hd2_packet_t pkt;
            uint8_t buf[HD2_MAX_PACKET_SIZE];
            size_t n;
            memset(&pkt, 0, sizeof pkt);
            if (!sign || !parse_type(next_token(&save, " \n"), &pkt.type) ||
                !parse_fields(&save, &pkt)) {
                printf("ERR PARSE\n");
                continue;
            }
            n = hd2_encode(&pkt, (sign[0] == '1' && have_key) ? &key : NULL, buf, sizeof buf);
            if (n == 0) {
                printf("ERR\n");
            } else {
                print_hex(buf, n);
                printf("\n");
            }
        } else if (strcmp(cmd, "R") == 0) {
            hd2_replay_t window;
            uint32_t seq;
            hd2_replay_init(&window);
            while (next_u32(&save, &seq)) {
                putchar(hd2_replay_accept(&window, seq) ? '1' : '0');
            }
            printf("\n");
        } else {
            printf("ERR UNKNOWN\n");
        }
        fflush(stdout);
    }
    return 0;
}

int main(int argc, char **argv)
{
    if (argc > 1 && strcmp(argv[1], "--lines") == 0) {
        return line_mode();
    }
    return self_test();
}
