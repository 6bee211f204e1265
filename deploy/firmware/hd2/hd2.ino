/*
 * hd2.ino - firmware of the modified HD2 tracked robot: the robot end of the hd2ctl link.
 *
 * Protocol: docs/protocol.md (v1); codec: hd2_codec.c/.h beside this file (portable C99,
 * checked on the host against the shared test vectors). This sketch adds the hardware:
 * two quadrature encoders (interrupts, x4 decoding), two ACS712 current sensors, battery
 * voltage, two PWM + direction motor drivers, odometry, the watchdog, and UDP over WiFi.
 *
 * Board:  Arduino Mega 2560 (5 V, 16 MHz, 8 KB RAM; an Uno has too few interrupt pins).
 * WiFi:   ESP8266 (ESP-01, AT firmware >= 1.5) on Serial3, through the WiFiEsp library
 *         (standard Arduino UDP API). Any shield with that API fits: change only the "Link
 *         adapter" section (WiFi101/WiFiNINA: WiFiUDP; Ethernet: EthernetUDP).
 *
 * Pins (Mega 2560)                     Constants to measure on your robot (below)
 *   2, 3    right encoder A, B (INT)     ENCODER_COUNTS_PER_REV  x4 counts per sprocket turn
 *   18, 19  left encoder A, B (INT)      SPROCKET_RADIUS_M, HALF_TRACK_M   odometry
 *   9, 8    right motor PWM, DIR         ACS712_V_PER_A, *_CURRENT_SIGN    current sensors
 *   10, 7   left motor PWM, DIR          BATTERY_DIVIDER                    battery sense
 *   A0, A1  right, left ACS712 output    *_MOTOR_SIGN, *_ENCODER_SIGN       directions
 *   A2      battery divider (47k/10k)
 *   A15     unconnected (noise for the session id)
 *   14, 15  Serial3 TX3/RX3 -> ESP8266 RX/TX (3.3 V levels on ESP RX: use a divider)
 *   13      LED: on = a peer is configured, blinking = no WiFi
 *
 * Behaviour (the emulator, hd2ctl.robot.firmware, models the same):
 *   - Sample interval k runs between two sample boundaries, every sample_period_us (default
 *     10 ms). At a boundary the firmware measures (encoders -> sprocket speeds, currents,
 *     battery), integrates odometry, sends TELEMETRY for the interval that just ended, then
 *     latches the newest valid command for the next interval. A command arriving mid-interval
 *     waits for the next boundary, so each interval is driven by one command, and TELEMETRY
 *     says which one (applied_command_seq).
 *   - Watchdog: checked at each boundary. No fresh valid command within watchdog_timeout_us
 *     (default 100 ms) -> the next interval gets 0 V and WATCHDOG_TRIPPED. Tripped at boot.
 *   - ESTOP cuts the PWM at once (mid-interval) and latches; CLEAR_ESTOP (with ESTOP and
 *     ENABLE clear) releases the latch. A valid ESTOP is honoured even if replayed or late.
 *   - Voltages are saturated at min(U_MAX_V, battery) and quantised to the 8-bit PWM duty;
 *     TELEMETRY reports the voltage actually applied (its time average if cut mid-interval).
 *   - HELLO: answered with HELLO_ACK; its source becomes the peer. Proposals are clamped to
 *     the ranges below; a new period starts at the next boundary.
 *   - With a key (HD2_USE_KEY 1) only signed packets are taken, and commands must carry this
 *     boot's session id (so commands recorded before a reboot cannot be replayed after it).
 *
 * Cost on an AVR at 16 MHz (estimates, not measured): unsigned encode/decode well under
 * 1 ms; a signed packet needs 3 SHA-256 compressions, a few ms each, so with a key keep the
 * sample period at 20 ms or more, or use an ARM board (Due, Zero, ESP32) for 10 ms.
 */
#include <Arduino.h>
#include <WiFiEsp.h>
#include <WiFiEspUdp.h>
#include <math.h>
#include <string.h>

#include "hd2_codec.h"

/* ==== Configuration ================================================================== */

static const char WIFI_SSID[] = "hd2-robot";       /* the router on the robot */
static const char WIFI_PASS[] = "change-me-please";
static const uint16_t UDP_PORT = 47000;            /* hd2ctl's default robot port */

/* Shared HMAC key: set HD2_USE_KEY to 1 and put the same 32 random bytes in the laptop's
 * config (python -c "import secrets; print(secrets.token_hex(32))"). Never ship the test
 * key of tests/vectors/. */
#define HD2_USE_KEY 0
#if HD2_USE_KEY
static const uint8_t HD2_KEY[32] = {0 /* your 32 key bytes */};
#endif

static const uint8_t FW_MAJOR = 1, FW_MINOR = 0, FW_PATCH = 0;

/* Timing: defaults and the ranges a HELLO may set (microseconds). */
static const uint32_t DEFAULT_PERIOD_US = 10000ul;
static const uint32_t MIN_PERIOD_US = 5000ul, MAX_PERIOD_US = 100000ul;
static const uint32_t DEFAULT_WATCHDOG_US = 100000ul;
static const uint32_t MIN_WATCHDOG_US = 20000ul, MAX_WATCHDOG_US = 10000000ul;

/* Pins. */
static const uint8_t PIN_ENC_R_A = 2, PIN_ENC_R_B = 3;
static const uint8_t PIN_ENC_L_A = 18, PIN_ENC_L_B = 19;
static const uint8_t PIN_PWM_R = 9, PIN_DIR_R = 8;
static const uint8_t PIN_PWM_L = 10, PIN_DIR_L = 7;
static const uint8_t PIN_CUR_R = A0, PIN_CUR_L = A1, PIN_BATTERY = A2, PIN_NOISE = A15;
static const uint8_t PIN_LED = 13;

/* Robot geometry and sensors (defaults match hd2ctl's HD2-like plant; measure yours). */
static const float SPROCKET_RADIUS_M = 0.065f;
static const float HALF_TRACK_M = 0.25f;
/* x4 decoding of a 16 CPR motor encoder behind a 30:1 gearbox. Each edge costs an interrupt
 * of ~6 us (digitalRead): keep edges per second per side under ~20000 (here ~3700 at
 * 12 rad/s), or read the ports directly in the ISRs. */
static const float ENCODER_COUNTS_PER_REV = 4.0f * 16.0f * 30.0f;
static const float ACS712_V_PER_A = 0.100f;   /* ACS712-20A: 100 mV/A (5A: 0.185, 30A: 0.066) */
static const float ADC_VREF_V = 5.0f;
static const float BATTERY_DIVIDER = (47.0f + 10.0f) / 10.0f;
static const float U_MAX_V = 24.0f;           /* never apply more than this */
static const float LOW_BATTERY_V = 21.0f;
static const float MIN_BATTERY_FOR_PWM_V = 5.0f; /* below: sensor fault, keep motors off */
static const float OVERCURRENT_A = 15.0f;
static const uint32_t OVERCURRENT_HOLDOFF_US = 500000ul;
static const int8_t RIGHT_MOTOR_SIGN = 1, LEFT_MOTOR_SIGN = 1;     /* +u drives forward */
static const int8_t RIGHT_ENCODER_SIGN = 1, LEFT_ENCODER_SIGN = -1; /* +count = forward */
static const int8_t RIGHT_CURRENT_SIGN = 1, LEFT_CURRENT_SIGN = 1;
static const uint8_t CURRENT_OVERSAMPLE = 4;

enum { RIGHT = 0, LEFT = 1 };

/* ==== Link adapter: the only code that knows the WiFi library ======================== */

static WiFiEspUDP udp;

struct Peer {
    IPAddress ip;
    uint16_t port;
    bool known;
};

static void link_begin()
{
    Serial3.begin(115200);
    WiFi.init(&Serial3);
    while (WiFi.status() == WL_NO_SHIELD) { /* no ESP8266: blink fast, motors stay off */
        digitalWrite(PIN_LED, !digitalRead(PIN_LED));
        delay(100);
    }
    while (WiFi.begin(WIFI_SSID, WIFI_PASS) != WL_CONNECTED) {
        digitalWrite(PIN_LED, !digitalRead(PIN_LED));
        delay(500);
    }
    udp.begin(UDP_PORT);
}

/* One pending datagram into buf: its length, 0 when none, -1 when larger than cap (it is
 * drained and dropped: OVERSIZED). */
static int link_receive(uint8_t *buf, size_t cap, IPAddress *ip, uint16_t *port)
{
    int size = udp.parsePacket();
    if (size <= 0) return 0;
    *ip = udp.remoteIP();
    *port = udp.remotePort();
    if ((size_t)size > cap) {
        while (udp.available() > 0) udp.read();
        return -1;
    }
    return udp.read(buf, cap);
}

static void link_send(const Peer &peer, const uint8_t *buf, size_t n)
{
    if (!peer.known || n == 0) return;
    udp.beginPacket(peer.ip, peer.port);
    udp.write(buf, n);
    udp.endPacket();
}

/* ==== State ============================================================================ */

/* Encoders (written by the ISRs). */
static volatile int32_t enc_count[2];
static volatile uint8_t enc_state[2];
/* Quadrature table: index (previous AB << 2) | current AB -> -1, 0, +1. */
static const int8_t QDEC[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

#if HD2_USE_KEY
static hd2_hmac_key_t key;
#endif
static const hd2_hmac_key_t *key_ptr = NULL; /* NULL: unsigned link */
static hd2_replay_t cmd_window;
static Peer peer;
static uint32_t session_id;
static uint32_t tx_seq = 0;

static uint32_t period_us = DEFAULT_PERIOD_US, pending_period_us = DEFAULT_PERIOD_US;
static uint32_t watchdog_us = DEFAULT_WATCHDOG_US;
static uint64_t next_boundary_us;
static uint32_t sample_index = 0;

/* The newest fresh command (the one the next boundary latches). */
static bool have_command = false;
static uint32_t cmd_seq;
static float cmd_u[2];
static uint16_t cmd_flags;
static uint64_t last_fresh_us;

/* Echo of the last accepted peer packet. */
static bool have_echo = false;
static uint32_t echo_seq;
static uint64_t echo_ts_us, echo_rx_us;

/* The interval now running. */
static uint64_t iv_start_us, iv_cut_us; /* iv_cut_us: 0 = not cut */
static float iv_u[2];                   /* applied voltages (after saturation, quantised) */
static uint32_t iv_seq = HD2_NO_SEQ;
static uint16_t iv_status = HD2_ST_WATCHDOG_TRIPPED;

static bool estop_latched = false, reset_odometry = false;
static uint64_t overcurrent_until_us = 0;

/* Measurements and odometry. */
static int32_t last_count[2];
static float odo_x = 0, odo_y = 0, odo_theta = 0;
static float current_zero_v[2] = {2.5f, 2.5f};
static float battery_v = 0;

static uint32_t commands_received = 0, commands_missed = 0, commands_rejected = 0;

/* ==== Time ============================================================================= */

/* micros() wraps every 71.6 minutes; extend it to 64 bits (called every loop). */
static uint64_t now_us()
{
    static uint32_t last = 0, high = 0;
    uint32_t t = micros();
    if (t < last) high++;
    last = t;
    return ((uint64_t)high << 32) | t;
}

static uint32_t clamp_u32(uint32_t v, uint32_t lo, uint32_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* ==== Encoders ========================================================================= */

static void encoder_step(uint8_t side, uint8_t pin_a, uint8_t pin_b)
{
    uint8_t ab = (uint8_t)((digitalRead(pin_a) << 1) | digitalRead(pin_b));
    uint8_t idx = (uint8_t)((enc_state[side] << 2) | ab);
    enc_count[side] += QDEC[idx];
    enc_state[side] = ab;
}

static void isr_right() { encoder_step(RIGHT, PIN_ENC_R_A, PIN_ENC_R_B); }
static void isr_left() { encoder_step(LEFT, PIN_ENC_L_A, PIN_ENC_L_B); }

static void read_counts(int32_t out[2])
{
    noInterrupts();
    out[0] = enc_count[0];
    out[1] = enc_count[1];
    interrupts();
}

/* ==== Analog sensors ==================================================================== */

static float adc_volts(uint8_t pin, uint8_t samples)
{
    uint32_t sum = 0;
    for (uint8_t i = 0; i < samples; i++) sum += (uint32_t)analogRead(pin);
    return (float)sum / (float)samples * (ADC_VREF_V / 1023.0f);
}

static float read_current(uint8_t side)
{
    uint8_t pin = side == RIGHT ? PIN_CUR_R : PIN_CUR_L;
    int8_t sign = side == RIGHT ? RIGHT_CURRENT_SIGN : LEFT_CURRENT_SIGN;
    return sign * (adc_volts(pin, CURRENT_OVERSAMPLE) - current_zero_v[side]) / ACS712_V_PER_A;
}

static float read_battery() { return adc_volts(PIN_BATTERY, 4) * BATTERY_DIVIDER; }

/* ACS712 zero-current output, with the motors off (at boot). */
static void calibrate_current_sensors()
{
    current_zero_v[RIGHT] = adc_volts(PIN_CUR_R, 64);
    current_zero_v[LEFT] = adc_volts(PIN_CUR_L, 64);
}

/* ==== Motors ============================================================================ */

static void drive(uint8_t side, int16_t signed_duty)
{
    uint8_t pwm = side == RIGHT ? PIN_PWM_R : PIN_PWM_L;
    uint8_t dir = side == RIGHT ? PIN_DIR_R : PIN_DIR_L;
    int8_t sign = side == RIGHT ? RIGHT_MOTOR_SIGN : LEFT_MOTOR_SIGN;
    int16_t d = (int16_t)(signed_duty * sign);
    digitalWrite(dir, d >= 0 ? HIGH : LOW);
    analogWrite(pwm, d >= 0 ? d : -d);
}

static void motors_off()
{
    drive(RIGHT, 0);
    drive(LEFT, 0);
}

/* Saturate u at min(U_MAX_V, battery), quantise to the 8-bit duty, drive, and return the
 * voltage actually applied. *saturated is set when u was clipped. */
static float apply_voltage(uint8_t side, float u, bool *saturated)
{
    float limit = battery_v < U_MAX_V ? battery_v : U_MAX_V;
    float mag = fabsf(u);
    if (mag > limit) {
        mag = limit;
        *saturated = true;
    }
    long duty = (long)(mag / battery_v * 255.0f + 0.5f);
    if (duty > 255) duty = 255;
    int16_t signed_duty = (int16_t)(u < 0 ? -duty : duty);
    drive(side, signed_duty);
    return (float)signed_duty * battery_v / 255.0f;
}

/* Cut the motors now, mid-interval (e-stop). */
static void cut_now(uint64_t now)
{
    motors_off();
    if (iv_cut_us == 0) iv_cut_us = now;
}

/* ==== Packets out ======================================================================= */

static void fill_header(hd2_header_t *h, uint64_t now)
{
    h->seq = tx_seq;
    tx_seq = hd2_next_seq(tx_seq);
    h->session = session_id;
    h->timestamp_us = now;
    h->flags = 0;
    if (have_echo) {
        uint64_t hold = now - echo_rx_us;
        h->echo_seq = echo_seq;
        h->echo_timestamp_us = echo_ts_us;
        h->echo_hold_us = hold > 0xFFFFFFFFull ? 0xFFFFFFFFul : (uint32_t)hold;
    } else {
        h->echo_seq = HD2_NO_SEQ;
        h->echo_timestamp_us = 0;
        h->echo_hold_us = 0;
    }
}

static void send_packet(const hd2_packet_t *pkt)
{
    uint8_t buf[HD2_MAX_PACKET_SIZE];
    link_send(peer, buf, hd2_encode(pkt, key_ptr, buf, sizeof buf));
}

static void send_hello_ack(uint32_t nonce, uint64_t now)
{
    hd2_packet_t pkt;
    memset(&pkt, 0, sizeof pkt);
    pkt.type = HD2_HELLO_ACK;
    fill_header(&pkt.header, now);
    hd2_hello_ack_t *a = &pkt.p.hello_ack;
    a->nonce = nonce;
    a->firmware_major = FW_MAJOR;
    a->firmware_minor = FW_MINOR;
    a->firmware_patch = FW_PATCH;
    a->capabilities = HD2_CAP_ENCODERS | HD2_CAP_CURRENT_SENSORS | HD2_CAP_BATTERY_SENSE |
                      HD2_CAP_ODOMETRY | (key_ptr ? HD2_CAP_SIGNING : 0ul);
    a->sample_period_us = pending_period_us;
    a->watchdog_timeout_us = watchdog_us;
    a->u_max = U_MAX_V;
    a->last_command_seq = cmd_window.started ? cmd_window.newest : HD2_NO_SEQ;
    send_packet(&pkt);
}

/* ==== Packets in ======================================================================== */

static void on_command(const hd2_packet_t *pkt, uint64_t now)
{
    const hd2_command_t *c = &pkt->p.command;
    uint32_t seq = pkt->header.seq;
    uint32_t before = cmd_window.newest;
    bool started = cmd_window.started;

    if (c->flags & HD2_CMD_ESTOP) { /* a stop is never ignored, fresh, late or repeated */
        estop_latched = true;
        cut_now(now);
    }
    if (key_ptr && pkt->header.session != session_id) { /* recorded in another boot */
        commands_rejected++;
        return;
    }
    if (!hd2_replay_accept(&cmd_window, seq)) { /* replayed or too old: REPLAYED */
        commands_rejected++;
        return;
    }
    commands_received++;
    have_echo = true;
    echo_seq = seq;
    echo_ts_us = pkt->header.timestamp_us;
    echo_rx_us = now;
    if (started && cmd_window.newest == before) { /* late: fills a gap, never applied */
        if (commands_missed > 0) commands_missed--;
        return;
    }
    if (started) commands_missed += (uint32_t)(seq - before) - 1u;
    have_command = true;
    cmd_seq = seq;
    cmd_u[RIGHT] = c->u1;
    cmd_u[LEFT] = c->u2;
    cmd_flags = c->flags;
    last_fresh_us = now;
    if ((c->flags & HD2_CMD_CLEAR_ESTOP) && !(c->flags & (HD2_CMD_ESTOP | HD2_CMD_ENABLE))) {
        estop_latched = false;
    }
    if (c->flags & HD2_CMD_RESET_ODOMETRY) reset_odometry = true;
}

static void on_hello(const hd2_packet_t *pkt, IPAddress ip, uint16_t port, uint64_t now)
{
    const hd2_hello_t *h = &pkt->p.hello;
    peer.ip = ip;
    peer.port = port;
    peer.known = true;
    digitalWrite(PIN_LED, HIGH);
    if (h->sample_period_us != 0) {
        pending_period_us = clamp_u32(h->sample_period_us, MIN_PERIOD_US, MAX_PERIOD_US);
    }
    if (h->watchdog_timeout_us != 0) {
        watchdog_us = clamp_u32(h->watchdog_timeout_us, MIN_WATCHDOG_US, MAX_WATCHDOG_US);
    }
    have_echo = true;
    echo_seq = pkt->header.seq;
    echo_ts_us = pkt->header.timestamp_us;
    echo_rx_us = now;
    send_hello_ack(h->nonce, now);
}

static void poll_link(uint64_t now)
{
    static uint8_t buf[HD2_MAX_PACKET_SIZE];
    IPAddress ip;
    uint16_t port;
    int n;
    uint8_t budget = 8; /* datagrams per loop pass: a flood cannot starve the sampling */

    while (budget-- > 0 && (n = link_receive(buf, sizeof buf, &ip, &port)) != 0) {
        hd2_packet_t pkt;
        if (n < 0) { /* OVERSIZED */
            commands_rejected++;
            continue;
        }
        /* The replay check is done here, after the type is known (HELLO is exempt). */
        if (hd2_decode(buf, (size_t)n, key_ptr, NULL, &pkt) != HD2_OK) {
            commands_rejected++;
            continue;
        }
        if (pkt.type == HD2_HELLO) {
            on_hello(&pkt, ip, port, now);
        } else if (pkt.type != HD2_COMMAND) { /* TELEMETRY / HELLO_ACK travel the other way */
            commands_rejected++;
        } else if (!peer.known || !(ip == peer.ip) || port != peer.port) { /* WRONG_SOURCE */
            commands_rejected++;
        } else {
            on_command(&pkt, now);
        }
    }
}

/* ==== The sample boundary ============================================================== */

static void sample_boundary(uint64_t now)
{
    float dt = (float)(now - iv_start_us) * 1e-6f;
    int32_t counts[2];
    float v[2], cur[2];
    hd2_packet_t pkt;

    /* 1. Measure interval k. */
    read_counts(counts);
    for (uint8_t s = 0; s < 2; s++) {
        int8_t sign = s == RIGHT ? RIGHT_ENCODER_SIGN : LEFT_ENCODER_SIGN;
        int32_t delta = (counts[s] - last_count[s]) * sign;
        last_count[s] = counts[s];
        v[s] = dt > 0 ? (float)delta * (2.0f * (float)M_PI / ENCODER_COUNTS_PER_REV) / dt : 0;
        cur[s] = read_current(s);
    }
    battery_v = read_battery();

    /* 2. Odometry: v = r (v1 + v2) / 2, omega = r (v1 - v2) / (2 R), midpoint heading. */
    float lin = 0.5f * SPROCKET_RADIUS_M * (v[RIGHT] + v[LEFT]);
    float omega = SPROCKET_RADIUS_M * (v[RIGHT] - v[LEFT]) / (2.0f * HALF_TRACK_M);
    float mid = odo_theta + 0.5f * omega * dt;
    odo_x += lin * cosf(mid) * dt;
    odo_y += lin * sinf(mid) * dt;
    odo_theta += omega * dt;

    /* 3. TELEMETRY for interval k. */
    float share = 1.0f; /* fraction of the interval the voltages were applied */
    uint32_t applied = iv_seq;
    if (iv_cut_us != 0) {
        share = dt > 0 ? (float)(iv_cut_us - iv_start_us) * 1e-6f / dt : 0;
        applied = HD2_NO_SEQ;
    }
    uint16_t status = iv_status;
    if (estop_latched) status |= HD2_ST_ESTOP_LATCHED;
    if (battery_v < LOW_BATTERY_V) status |= HD2_ST_LOW_BATTERY;
    if (fabsf(cur[RIGHT]) > OVERCURRENT_A || fabsf(cur[LEFT]) > OVERCURRENT_A) {
        status |= HD2_ST_OVERCURRENT;
        overcurrent_until_us = now + OVERCURRENT_HOLDOFF_US;
    }
    if (peer.known) {
        memset(&pkt, 0, sizeof pkt);
        pkt.type = HD2_TELEMETRY;
        fill_header(&pkt.header, now);
        hd2_telemetry_t *t = &pkt.p.telemetry;
        t->sample_index = sample_index;
        t->sample_period_us = period_us;
        t->sample_time_us = now;
        t->x = odo_x;
        t->y = odo_y;
        t->theta = odo_theta;
        t->v1 = v[RIGHT];
        t->v2 = v[LEFT];
        t->i1 = cur[RIGHT];
        t->i2 = cur[LEFT];
        t->u1 = iv_u[RIGHT] * share;
        t->u2 = iv_u[LEFT] * share;
        t->battery_v = battery_v;
        t->status = status;
        t->commands_received = commands_received;
        t->commands_missed = commands_missed;
        t->commands_rejected = commands_rejected;
        t->applied_command_seq = applied;
        send_packet(&pkt); /* encode refuses NaN: a broken sensor sends nothing */
    }
    sample_index++;

    /* 4. Latch the voltages of interval k+1. */
    period_us = pending_period_us;
    iv_start_us = now;
    iv_cut_us = 0;
    iv_status = 0;
    if (reset_odometry) { /* interval k+1 starts from the origin */
        odo_x = odo_y = odo_theta = 0;
        iv_status = HD2_ST_ODOMETRY_RESET;
        reset_odometry = false;
    }
    bool stale = !have_command || now - last_fresh_us > watchdog_us;
    bool stop = stale || estop_latched || now < overcurrent_until_us ||
                battery_v < MIN_BATTERY_FOR_PWM_V;
    if (stale) iv_status |= HD2_ST_WATCHDOG_TRIPPED;
    if (stop) {
        motors_off();
        iv_u[RIGHT] = iv_u[LEFT] = 0;
        iv_seq = HD2_NO_SEQ;
    } else if (!(cmd_flags & HD2_CMD_ENABLE)) { /* a valid "motors off" command */
        motors_off();
        iv_u[RIGHT] = iv_u[LEFT] = 0;
        iv_seq = cmd_seq;
    } else {
        bool saturated = false;
        iv_u[RIGHT] = apply_voltage(RIGHT, cmd_u[RIGHT], &saturated);
        iv_u[LEFT] = apply_voltage(LEFT, cmd_u[LEFT], &saturated);
        iv_seq = cmd_seq;
        iv_status |= HD2_ST_MOTORS_ENABLED;
        if (saturated) iv_status |= HD2_ST_SATURATED;
    }
}

/* ==== Arduino entry points ============================================================= */

static uint32_t make_session_id()
{
    hd2_sha256_t h;
    uint8_t digest[32];
    hd2_sha256_init(&h);
    for (uint8_t i = 0; i < 64; i++) { /* ADC noise of a floating pin, and timing jitter */
        uint16_t a = (uint16_t)analogRead(PIN_NOISE);
        uint32_t t = micros();
        hd2_sha256_update(&h, (const uint8_t *)&a, sizeof a);
        hd2_sha256_update(&h, (const uint8_t *)&t, sizeof t);
    }
    hd2_sha256_final(&h, digest);
    uint32_t id = (uint32_t)digest[0] | ((uint32_t)digest[1] << 8) |
                  ((uint32_t)digest[2] << 16) | ((uint32_t)digest[3] << 24);
    return id != 0 ? id : 1u;
}

void setup()
{
    pinMode(PIN_LED, OUTPUT);
    pinMode(PIN_PWM_R, OUTPUT);
    pinMode(PIN_DIR_R, OUTPUT);
    pinMode(PIN_PWM_L, OUTPUT);
    pinMode(PIN_DIR_L, OUTPUT);
    motors_off();
#if defined(__AVR_ATmega2560__)
    TCCR2B = (uint8_t)((TCCR2B & 0xF8) | 0x01); /* pins 9, 10: 31 kHz PWM, out of hearing */
#endif
    pinMode(PIN_ENC_R_A, INPUT_PULLUP);
    pinMode(PIN_ENC_R_B, INPUT_PULLUP);
    pinMode(PIN_ENC_L_A, INPUT_PULLUP);
    pinMode(PIN_ENC_L_B, INPUT_PULLUP);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_R_A), isr_right, CHANGE);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_R_B), isr_right, CHANGE);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_L_A), isr_left, CHANGE);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_L_B), isr_left, CHANGE);

    Serial.begin(115200);
    calibrate_current_sensors();
    battery_v = read_battery();
    session_id = make_session_id();
#if HD2_USE_KEY
    hd2_hmac_key_init(&key, HD2_KEY, sizeof HD2_KEY);
    key_ptr = &key;
#endif
    hd2_replay_init(&cmd_window);
    link_begin();
    Serial.print(F("hd2: up, session "));
    Serial.print(session_id, HEX);
    Serial.print(F(", udp port "));
    Serial.println(UDP_PORT);

    read_counts(last_count);
    iv_start_us = now_us();
    next_boundary_us = iv_start_us + period_us;
}

void loop()
{
    uint64_t now = now_us();
    poll_link(now);
    if (now >= next_boundary_us) {
        sample_boundary(now);
        next_boundary_us += period_us;
        if (next_boundary_us <= now) { /* overran whole periods: skip them, do not run late */
            next_boundary_us = now + period_us;
        }
    }
}
