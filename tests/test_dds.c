/*
 * The DDS adapter (firmware/dds/cs_dds.c).
 * - The cone-sample decoder on hand-built samples: XCDR1 and XCDR2, both endiannesses, every
 *   truncation, every rejection reason, and a capacity overflow that must not write past the buffer.
 * - In-process round trips through Cyclone on a loopback-only domain: samples serialised by Cyclone's
 *   own C serialiser taken by cs_dds_take_cones(), and every publish function read back with Cyclone's
 *   deserialiser (the adapter's output is ours, so that is safe).
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "cs_dds.h"
#include "cs_dds_reader.h"
#include "cs_test.h"

/* ---- a small CDR writer for hand-built samples ------------------------------------------------- */

typedef struct {
    uint8_t b[8192];
    size_t n; /* bytes written, header included */
    bool le;
    bool xcdr2;
} cdr_t;

static void put_raw(cdr_t *c, const void *p, size_t n) {
    memcpy(c->b + c->n, p, n);
    c->n += n;
}

static void align(cdr_t *c, size_t a) {
    while ((c->n - 4) % a != 0) {
        c->b[c->n++] = 0;
    }
}

static void put_u32(cdr_t *c, uint32_t v) {
    align(c, 4);
    uint8_t x[4];
    for (int i = 0; i < 4; i++) {
        x[c->le ? i : 3 - i] = (uint8_t)(v >> (8 * i));
    }
    put_raw(c, x, 4);
}

static void put_f64(cdr_t *c, double d) {
    align(c, c->xcdr2 ? 4 : 8);
    uint64_t v;
    memcpy(&v, &d, 8);
    uint8_t x[8];
    for (int i = 0; i < 8; i++) {
        x[c->le ? i : 7 - i] = (uint8_t)(v >> (8 * i));
    }
    put_raw(c, x, 8);
}

typedef struct {
    double x, y, z, cov[4];
} hcone_t;

/* A ConeArrayWithCovariance with counts[s] cones in sequence s, cones taken in order from cones[]. */
static void build(cdr_t *c, bool le, bool xcdr2, int32_t sec, uint32_t nsec, const char *frame,
                  const uint32_t counts[5], const hcone_t *cones) {
    memset(c, 0, sizeof *c);
    c->le = le;
    c->xcdr2 = xcdr2;
    uint16_t enc = (uint16_t)((xcdr2 ? 0x0006 : 0x0000) | (le ? 1 : 0));
    c->b[0] = (uint8_t)(enc >> 8);
    c->b[1] = (uint8_t)enc;
    c->n = 4;
    put_u32(c, (uint32_t)sec);
    put_u32(c, nsec);
    uint32_t len = (uint32_t)strlen(frame) + 1u;
    put_u32(c, len);
    put_raw(c, frame, len);
    size_t k = 0;
    for (int s = 0; s < 5; s++) {
        size_t dh = 0;
        if (xcdr2) {
            put_u32(c, 0);
            dh = c->n;
        }
        put_u32(c, counts[s]);
        for (uint32_t i = 0; i < counts[s]; i++, k++) {
            put_f64(c, cones[k].x);
            put_f64(c, cones[k].y);
            put_f64(c, cones[k].z);
            for (int j = 0; j < 4; j++) {
                put_f64(c, cones[k].cov[j]);
            }
        }
        if (xcdr2) {
            uint32_t size = (uint32_t)(c->n - dh);
            uint8_t *p = c->b + dh - 4;
            for (int i = 0; i < 4; i++) {
                p[le ? i : 3 - i] = (uint8_t)(size >> (8 * i));
            }
        }
    }
}

static const int64_t k_now_us = 1702570000150000; /* 1702570000.150000 s */
static hcone_t g_hc[400];

static void fill_cones(void) {
    for (int i = 0; i < 400; i++) {
        g_hc[i] = (hcone_t){1.0 + 0.25 * i, -2.0 + 0.125 * i, 0.0, {0.01, 0.0, 0.0, 0.02}};
    }
}

static cs_dds_limits_t default_limits(void) {
    cs_dds_limits_t l = {"base_footprint", 100.0, 500000, 100000};
    return l;
}

static cs_cone_obs_t g_buf[CS_DDS_MAX_CONES_IN + 1];

static void decodes_every_encoding(void) {
    fill_cones();
    const uint32_t counts[5] = {2, 1, 0, 1, 1};
    const cs_tag_t want_tag[5] = {CS_TAG_BLUE, CS_TAG_BLUE, CS_TAG_YELLOW, CS_TAG_BIG_ORANGE, CS_TAG_UNKNOWN};
    for (int v = 0; v < 4; v++) {
        cdr_t c;
        build(&c, (v & 1) != 0, (v & 2) != 0, 1702570000, 123456789, "base_footprint", counts, g_hc);
        cs_dds_limits_t lim = default_limits();
        cs_frame_t f;
        cs_dds_reject_t r = cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 64);
        CS_CHECK_EQ_INT(r, CS_DDS_REJECT_NONE);
        CS_CHECK_EQ_INT(f.n_cones, 5);
        CS_CHECK_EQ_INT(f.stamp_us, 1702570000123456);
        CS_CHECK(f.cones == g_buf);
        for (int i = 0; i < 5; i++) {
            CS_CHECK_EQ_INT(g_buf[i].tag, want_tag[i]);
            CS_CHECK(g_buf[i].x_m == g_hc[i].x);
            CS_CHECK(g_buf[i].y_m == g_hc[i].y);
        }
    }
}

static void every_truncation_is_malformed(void) {
    fill_cones();
    const uint32_t counts[5] = {3, 2, 1, 0, 1};
    for (int v = 0; v < 4; v++) {
        cdr_t c;
        build(&c, (v & 1) != 0, (v & 2) != 0, 1702570000, 100000000, "base_footprint", counts, g_hc);
        cs_dds_limits_t lim = default_limits();
        for (size_t len = 0; len < c.n; len++) {
            cs_frame_t f;
            cs_dds_reject_t r = cs_dds_decode_cones(c.b, len, &lim, k_now_us, &f, g_buf, 64);
            if (r != CS_DDS_REJECT_MALFORMED) {
                fprintf(stderr, "variant %d, length %zu of %zu: %s\n", v, len, c.n, cs_dds_reject_name(r));
            }
            CS_CHECK_EQ_INT(r, CS_DDS_REJECT_MALFORMED);
        }
    }
}

static void capacity_rejects_whole_sample_without_overrun(void) {
    fill_cones();
    const uint32_t counts[5] = {3, 3, 0, 0, 0};
    cdr_t c;
    build(&c, true, false, 1702570000, 100000000, "base_footprint", counts, g_hc);
    cs_dds_limits_t lim = default_limits();
    for (int i = 0; i < 8; i++) {
        g_buf[i] = (cs_cone_obs_t){-777.0, -777.0, CS_TAG_COUNT};
    }
    cs_frame_t f = {0};
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_CAPACITY);
    for (int i = 4; i < 8; i++) {
        CS_CHECK(g_buf[i].x_m == -777.0); /* nothing written past cap */
    }
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 6), CS_DDS_REJECT_NONE);
    CS_CHECK_EQ_INT(f.n_cones, 6);
    /* A count far beyond the bytes present is malformed (and no multiplication overflows). */
    const uint32_t none[5] = {0, 0, 0, 0, 0};
    build(&c, true, false, 1702570000, 0, "base_footprint", none, g_hc);
    c.n -= 4; /* drop the last count and write a huge one */
    put_u32(&c, 0xffffffffu);
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
}

static cs_dds_reject_t decode_one(hcone_t cone, const char *frame, int32_t sec, uint32_t nsec,
                                  const cs_dds_limits_t *lim) {
    const uint32_t counts[5] = {1, 0, 0, 0, 0};
    cdr_t c;
    build(&c, true, false, sec, nsec, frame, counts, &cone);
    cs_frame_t f;
    return cs_dds_decode_cones(c.b, c.n, lim, k_now_us, &f, g_buf, 4);
}

static void every_rejection_reason(void) {
    cs_dds_limits_t lim = default_limits();
    const hcone_t ok = {5.0, 1.0, 0.0, {0.01, 0, 0, 0.01}};
    const int32_t sec = 1702570000;
    const uint32_t nsec = 100000000; /* 50 ms before k_now_us */
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_NONE);
    hcone_t bad = ok;
    bad.x = NAN;
    CS_CHECK_EQ_INT(decode_one(bad, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_NONFINITE);
    bad = ok;
    bad.cov[3] = INFINITY;
    CS_CHECK_EQ_INT(decode_one(bad, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_NONFINITE);
    bad = ok;
    bad.z = -INFINITY;
    CS_CHECK_EQ_INT(decode_one(bad, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_NONFINITE);
    bad = ok;
    bad.y = 100.5;
    CS_CHECK_EQ_INT(decode_one(bad, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_RANGE);
    bad.y = 1e200; /* squares to inf: still "range", not a pass */
    CS_CHECK_EQ_INT(decode_one(bad, "base_footprint", sec, nsec, &lim), CS_DDS_REJECT_RANGE);
    CS_CHECK_EQ_INT(decode_one(ok, "map", sec, nsec, &lim), CS_DDS_REJECT_FRAME_ID);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint_link", sec, nsec, &lim), CS_DDS_REJECT_FRAME_ID);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprin", sec, nsec, &lim), CS_DDS_REJECT_FRAME_ID);
    CS_CHECK_EQ_INT(decode_one(ok, "", sec, nsec, &lim), CS_DDS_REJECT_FRAME_ID);
    /* stamps: 0.5 s old is the limit; 0.1 s ahead is the limit */
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec - 1, 650000000, &lim), CS_DDS_REJECT_NONE);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec - 1, 649999000, &lim), CS_DDS_REJECT_TOO_OLD);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec, 250000000, &lim), CS_DDS_REJECT_NONE);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec, 250001000, &lim), CS_DDS_REJECT_FUTURE);
    CS_CHECK_EQ_INT(decode_one(ok, "base_footprint", sec, 1000000000u, &lim), CS_DDS_REJECT_MALFORMED);
    /* checks switched off */
    cs_dds_limits_t any = {"", 100.0, 0, -1};
    CS_CHECK_EQ_INT(decode_one(ok, "odom", 0, 0, &any), CS_DDS_REJECT_NONE);
    CS_CHECK_EQ_INT(decode_one(ok, "odom", sec + 3600, 0, &any), CS_DDS_REJECT_NONE);
    any.expected_frame_id = NULL;
    CS_CHECK_EQ_INT(decode_one(ok, "odom", sec, nsec, &any), CS_DDS_REJECT_NONE);
    /* capacity comes before the cheaper checks' reasons: one reason per sample */
    const uint32_t counts[5] = {5, 0, 0, 0, 0};
    hcone_t five[5] = {ok, ok, ok, ok, bad};
    cdr_t c;
    build(&c, true, false, sec, nsec, "map", counts, five);
    cs_frame_t f;
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_CAPACITY);
}

static void malformed_headers(void) {
    cs_dds_limits_t lim = default_limits();
    const uint32_t counts[5] = {1, 0, 0, 0, 0};
    const hcone_t ok = {5.0, 1.0, 0.0, {0}};
    cdr_t c;
    cs_frame_t f;
    static const uint16_t bad_enc[] = {0x0002, 0x0003, 0x0008, 0x0009, 0x000a, 0x000b, 0x0100, 0xffff};
    for (size_t i = 0; i < sizeof bad_enc / sizeof bad_enc[0]; i++) {
        build(&c, true, false, 1702570000, 100000000, "base_footprint", counts, &ok);
        c.b[0] = (uint8_t)(bad_enc[i] >> 8);
        c.b[1] = (uint8_t)bad_enc[i];
        CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
    }
    /* an unterminated frame_id */
    build(&c, true, false, 1702570000, 100000000, "base_footprint", counts, &ok);
    c.b[4 + 12 + 14] = 'x';
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
    /* a zero-length string (not even the terminator) */
    build(&c, true, false, 1702570000, 100000000, "base_footprint", counts, &ok);
    memset(c.b + 12, 0, 4);
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
    /* a string length running past the end */
    build(&c, true, false, 1702570000, 100000000, "base_footprint", counts, &ok);
    c.b[12] = 0xff;
    c.b[13] = 0xff;
    CS_CHECK_EQ_INT(cs_dds_decode_cones(c.b, c.n, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
    CS_CHECK_EQ_INT(cs_dds_decode_cones(NULL, 0, &lim, k_now_us, &f, g_buf, 4), CS_DDS_REJECT_MALFORMED);
}

static void stamps(void) {
    CS_CHECK_EQ_INT(cs_dds_stamp_to_us(1, 999999999u), 1999999);
    CS_CHECK_EQ_INT(cs_dds_stamp_to_us(-1, 500000000u), -500000);
    int32_t s;
    uint32_t ns;
    cs_dds_us_to_stamp(-1, &s, &ns);
    CS_CHECK_EQ_INT(s, -1);
    CS_CHECK_EQ_INT(ns, 999999000);
    cs_dds_us_to_stamp(1702570000123456, &s, &ns);
    CS_CHECK_EQ_INT(s, 1702570000);
    CS_CHECK_EQ_INT(ns, 123456000);
    cs_dds_us_to_stamp(INT64_MAX, &s, &ns);
    CS_CHECK_EQ_INT(s, INT32_MAX);
}

/* ---- through Cyclone, in one process ----------------------------------------------------------- */

static cs_dds_t g_dds;
static cs_slam_t g_slam;

static uint32_t test_domain(void) {
    return 150u + (uint32_t)getpid() % 80u;
}

static int64_t realtime_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static dds_entity_t reader_on(const dds_topic_descriptor_t *desc, const char *name, bool transient) {
    return cs_test_reader_on(g_dds.participant, desc, name, transient, false);
}

/* Takes one sample into a Cyclone-allocated (loaned) buffer, waiting up to 2 s. */
static bool take_loan(dds_entity_t rd, void **sample, dds_sample_info_t *si) {
    for (int i = 0; i < 200; i++) {
        *sample = NULL;
        if (dds_take(rd, sample, si, 1, 1) == 1) {
            return true;
        }
        dds_sleepfor(DDS_MSECS(10));
    }
    return false;
}

static void open_errors_name_the_cause(void) {
    char err[256];
    cs_dds_config_t cfg;
    cs_dds_config_default(&cfg);
    cfg.cyclone_config_xml = cs_dds_loopback_config();
    CS_CHECK_EQ_INT(cs_dds_open(&g_dds, 300, &cfg, err, sizeof err), CS_E_STATE);
    CS_CHECK(strstr(err, "domain 300") != NULL);
    printf("  (domain 300: %s)\n", err);
    cfg.max_range_m = NAN;
    CS_CHECK_EQ_INT(cs_dds_open(&g_dds, test_domain(), &cfg, err, sizeof err), CS_E_ARG);
    CS_CHECK(strstr(err, "max_range_m") != NULL);
    cs_dds_config_default(&cfg);
    cfg.cones_depth = 0;
    CS_CHECK_EQ_INT(cs_dds_open(&g_dds, test_domain(), &cfg, err, sizeof err), CS_E_ARG);
    CS_CHECK(strstr(err, "cones_depth") != NULL);
    cs_dds_close(&g_dds); /* safe on a closed adapter */
}

static void cyclone_round_trip(void) {
    char err[256];
    cs_dds_config_t cfg;
    cs_dds_config_default(&cfg);
    cfg.cyclone_config_xml = cs_dds_loopback_config();
    cfg.cones_depth = 16;
    if (cs_dds_open(&g_dds, test_domain(), &cfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "%s\n", err);
        CS_CHECK(false);
        return;
    }
    CS_CHECK(cs_dds_fd(&g_dds) >= 0);
    CS_CHECK_EQ_INT(cs_dds_wait(&g_dds, 0), 0);
    cs_frame_t f;
    CS_CHECK_EQ_INT(cs_dds_take_cones(&g_dds, realtime_us(), &f, g_buf, 4), CS_DDS_NONE);

    /* A writer in the same participant: Cyclone's own serialiser makes the bytes we decode. */
    dds_entity_t t = dds_create_topic(g_dds.participant, &eufs_msgs_msg_dds__ConeArrayWithCovariance__desc,
                                      CS_DDS_TOPIC_CONES, NULL, NULL);
    dds_entity_t w = dds_create_writer(g_dds.participant, t, NULL, NULL);
    CS_CHECK(w > 0);
    static eufs_msgs_msg_dds__ConeWithCovariance_ cones[10];
    for (int i = 0; i < 10; i++) {
        cones[i].point.x = 2.0 + i;
        cones[i].point.y = 0.5 * i - 2.0;
        cones[i].covariance[0] = cones[i].covariance[3] = 0.01;
    }
    eufs_msgs_msg_dds__ConeArrayWithCovariance_ m;
    memset(&m, 0, sizeof m);
    int64_t stamp = realtime_us() - 20000;
    cs_dds_us_to_stamp(stamp, &m.header.stamp.sec, &m.header.stamp.nanosec);
    m.header.frame_id = "base_footprint";
    m.blue_cones = (dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_){2, 2, cones, false};
    m.yellow_cones = (dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_){1, 1, cones + 2, false};
    m.unknown_color_cones = (dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_){1, 1, cones + 3, false};
    CS_CHECK_EQ_INT(dds_write(w, &m), DDS_RETCODE_OK);
    CS_CHECK(cs_dds_wait(&g_dds, 2000000) & CS_DDS_WAIT_CONES);
    CS_CHECK_EQ_INT(cs_dds_take_cones(&g_dds, realtime_us(), &f, g_buf, 4), CS_DDS_FRAME);
    CS_CHECK_EQ_INT(f.n_cones, 4);
    CS_CHECK_EQ_INT(f.stamp_us, stamp);
    CS_CHECK_EQ_INT(g_buf[0].tag, CS_TAG_BLUE);
    CS_CHECK_EQ_INT(g_buf[2].tag, CS_TAG_YELLOW);
    CS_CHECK_EQ_INT(g_buf[3].tag, CS_TAG_UNKNOWN);
    CS_CHECK(g_buf[3].x_m == 5.0 && g_buf[3].y_m == -0.5);
    CS_CHECK_EQ_INT(cs_dds_take_cones(&g_dds, realtime_us(), &f, g_buf, 4), CS_DDS_NONE);

    /* Over capacity (10 > 4) and a wrong frame: rejected, counted, buffer untouched past cap. */
    m.blue_cones = (dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_){10, 10, cones, false};
    g_buf[4].x_m = -777.0;
    CS_CHECK_EQ_INT(dds_write(w, &m), DDS_RETCODE_OK);
    m.blue_cones._length = 1;
    m.header.frame_id = "odom";
    CS_CHECK_EQ_INT(dds_write(w, &m), DDS_RETCODE_OK);
    /* Larger than the receive buffer: rejected from its size, never copied. */
    static eufs_msgs_msg_dds__ConeWithCovariance_ many[CS_DDS_MAX_CONES_IN + 50];
    m.header.frame_id = "base_footprint";
    m.blue_cones = (dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_){CS_DDS_MAX_CONES_IN + 50,
                                                                         CS_DDS_MAX_CONES_IN + 50, many, false};
    CS_CHECK_EQ_INT(dds_write(w, &m), DDS_RETCODE_OK);
    cs_dds_reject_t want[3] = {CS_DDS_REJECT_CAPACITY, CS_DDS_REJECT_FRAME_ID, CS_DDS_REJECT_CAPACITY};
    for (int i = 0; i < 3; i++) {
        (void)cs_dds_wait(&g_dds, 2000000);
        CS_CHECK_EQ_INT(cs_dds_take_cones(&g_dds, realtime_us(), &f, g_buf, 4), CS_DDS_REJECTED);
        CS_CHECK_EQ_INT(cs_dds_last_reject(&g_dds), want[i]);
    }
    CS_CHECK(g_buf[4].x_m == -777.0);
    const cs_dds_counters_t *c = cs_dds_counters(&g_dds);
    CS_CHECK_EQ_INT(c->samples, 4);
    CS_CHECK_EQ_INT(c->accepted, 1);
    CS_CHECK_EQ_INT(c->rejected[CS_DDS_REJECT_CAPACITY], 2);
    CS_CHECK_EQ_INT(c->rejected[CS_DDS_REJECT_FRAME_ID], 1);

    /* The eventfd became readable. */
    uint64_t v = 0;
    CS_CHECK(read(cs_dds_fd(&g_dds), &v, sizeof v) == (ssize_t)sizeof v && v > 0);
    cs_dds_drain_fd(&g_dds);
    /* Wake-up from the guard condition. */
    cs_dds_wake(&g_dds);
    CS_CHECK_EQ_INT(cs_dds_wait(&g_dds, 1000000), CS_DDS_WAIT_WOKEN);
    CS_CHECK_EQ_INT(cs_dds_wait(&g_dds, 0), 0);

    /* Outputs, read back with Cyclone's deserialiser. */
    dds_entity_t r_map = reader_on(&eufs_msgs_msg_dds__ConeArrayWithCovariance__desc, CS_DDS_TOPIC_MAP, true);
    dds_entity_t r_pose = reader_on(&nav_msgs_msg_dds__Odometry__desc, CS_DDS_TOPIC_POSE, false);
    dds_entity_t r_upd = reader_on(&coneslam_msgs_msg_dds__ConeUpdateArray__desc, CS_DDS_TOPIC_MAP_UPDATES, false);
    dds_entity_t r_st = reader_on(&coneslam_msgs_msg_dds__Status__desc, CS_DDS_TOPIC_STATUS, true);
    CS_CHECK(r_map > 0 && r_pose > 0 && r_upd > 0 && r_st > 0);

    cs_landmark_t lms[4] = {
        {7, CS_TAG_YELLOW, 1.0, 2.0, 0.1, 0.01, 0.2, 5, true},
        {8, CS_TAG_BLUE, 3.0, 4.0, 0.3, 0.02, 0.4, 5, true},
        {9, CS_TAG_BIG_ORANGE, 5.0, 6.0, 0.5, 0.0, 0.6, 5, true},
        {10, CS_TAG_BLUE, 7.0, 8.0, 0.7, 0.0, 0.8, 5, true},
    };
    CS_CHECK_EQ_INT(cs_dds_publish_landmarks(&g_dds, lms, 4, 1702570000500000), CS_OK);
    void *s = NULL;
    dds_sample_info_t si;
    if (take_loan(r_map, &s, &si)) {
        const eufs_msgs_msg_dds__ConeArrayWithCovariance_ *mm = s;
        CS_CHECK(strcmp(mm->header.frame_id, "map") == 0);
        CS_CHECK_EQ_INT(mm->header.stamp.sec, 1702570000);
        CS_CHECK_EQ_INT(mm->header.stamp.nanosec, 500000000);
        CS_CHECK_EQ_INT(mm->blue_cones._length, 2);
        CS_CHECK_EQ_INT(mm->yellow_cones._length, 1);
        CS_CHECK_EQ_INT(mm->orange_cones._length, 0);
        CS_CHECK_EQ_INT(mm->big_orange_cones._length, 1);
        CS_CHECK_EQ_INT(mm->unknown_color_cones._length, 0);
        CS_CHECK(mm->blue_cones._buffer[1].point.x == 7.0);
        CS_CHECK(mm->yellow_cones._buffer[0].covariance[1] == 0.01 &&
                 mm->yellow_cones._buffer[0].covariance[2] == 0.01);
        CS_CHECK(mm->big_orange_cones._buffer[0].covariance[3] == 0.6);
        dds_return_loan(r_map, &s, 1);
    } else {
        CS_CHECK(false);
    }

    cs_pose_estimate_t e = {1702570000250000,
                            {1.0, 2.0, 1.0},
                            {{0.1, 0.01, 0.02}, {0.01, 0.2, 0.03}, {0.02, 0.03, 0.3}}};
    CS_CHECK_EQ_INT(cs_dds_publish_pose(&g_dds, &e, NULL), CS_OK);
    if (take_loan(r_pose, &s, &si)) {
        const nav_msgs_msg_dds__Odometry_ *o = s;
        CS_CHECK(strcmp(o->header.frame_id, "map") == 0);
        CS_CHECK(strcmp(o->child_frame_id, "base_footprint") == 0);
        CS_CHECK(o->pose.pose.position.x == 1.0 && o->pose.pose.position.y == 2.0);
        CS_CHECK_NEAR(2.0 * atan2(o->pose.pose.orientation.z, o->pose.pose.orientation.w), 1.0, 1e-12);
        CS_CHECK(o->pose.covariance[0] == 0.1 && o->pose.covariance[1] == 0.01 && o->pose.covariance[5] == 0.02);
        CS_CHECK(o->pose.covariance[6] == 0.01 && o->pose.covariance[7] == 0.2 && o->pose.covariance[11] == 0.03);
        CS_CHECK(o->pose.covariance[30] == 0.02 && o->pose.covariance[31] == 0.03 && o->pose.covariance[35] == 0.3);
        CS_CHECK(o->pose.covariance[14] == 0.0 && o->pose.covariance[21] == 0.0);
        CS_CHECK(o->twist.covariance[0] == CS_DDS_UNKNOWN_VAR && o->twist.covariance[35] == CS_DDS_UNKNOWN_VAR);
        dds_return_loan(r_pose, &s, 1);
    } else {
        CS_CHECK(false);
    }

    static cs_map_change_t ch[CS_DDS_MAX_UPDATES + 3];
    for (uint32_t i = 0; i < CS_DDS_MAX_UPDATES + 3; i++) {
        ch[i].kind = i % 3 == 0 ? CS_CHANGE_NEW : i % 3 == 1 ? CS_CHANGE_UPDATED : CS_CHANGE_REMOVED;
        ch[i].landmark = lms[i % 4];
        ch[i].landmark.id = i;
    }
    CS_CHECK_EQ_INT(cs_dds_publish_updates(&g_dds, ch, CS_DDS_MAX_UPDATES + 3, 1702570000600000), CS_OK);
    uint32_t got = 0;
    for (int k = 0; k < 2; k++) {
        if (take_loan(r_upd, &s, &si)) {
            const coneslam_msgs_msg_dds__ConeUpdateArray_ *u = s;
            for (uint32_t i = 0; i < u->updates._length; i++, got++) {
                CS_CHECK_EQ_INT(u->updates._buffer[i].id, got);
                CS_CHECK_EQ_INT(u->updates._buffer[i].flag, got % 3);
                CS_CHECK_EQ_INT(u->updates._buffer[i].tag, lms[got % 4].tag);
            }
            dds_return_loan(r_upd, &s, 1);
        }
    }
    CS_CHECK_EQ_INT(got, CS_DDS_MAX_UPDATES + 3);

    cs_dds_status_t st;
    memset(&st, 0, sizeof st);
    st.stamp_us = 1702570000700000;
    st.mode = CS_DDS_MODE_MAPPING;
    st.algorithm = "fastslam2";
    st.lap = 2;
    st.faults = CS_DDS_FAULT_CAN_SILENT | CS_DDS_FAULT_CLOCK;
    cs_dds_status_fill(&st, NULL, cs_dds_counters(&g_dds));
    CS_CHECK_EQ_INT(cs_dds_publish_status(&g_dds, &st), CS_OK);
    if (take_loan(r_st, &s, &si)) {
        const coneslam_msgs_msg_dds__Status_ *m2 = s;
        CS_CHECK(strcmp(m2->algorithm, "fastslam2") == 0);
        CS_CHECK_EQ_INT(m2->mode, CS_DDS_MODE_MAPPING);
        CS_CHECK_EQ_INT(m2->lap, 2);
        CS_CHECK_EQ_INT(m2->cones_samples, 4);
        CS_CHECK_EQ_INT(m2->cones_frames_accepted, 1);
        CS_CHECK_EQ_INT(m2->cones_rejected_capacity, 2);
        CS_CHECK_EQ_INT(m2->cones_rejected_frame_id, 1);
        CS_CHECK_EQ_INT(m2->faults, 1u | 512u);
        dds_return_loan(r_st, &s, 1);
    } else {
        CS_CHECK(false);
    }

    /* A real map from the core: the adapter iterates it (empty right after init). */
    cs_params_t p;
    cs_params_default(&p);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, (cs_pose_t){0, 0, 0}, 1), CS_OK);
    CS_CHECK_EQ_INT(cs_dds_publish_map(&g_dds, &g_slam, 1702570000800000), CS_OK);
    if (take_loan(r_map, &s, &si)) {
        const eufs_msgs_msg_dds__ConeArrayWithCovariance_ *mm = s;
        CS_CHECK_EQ_INT(mm->blue_cones._length + mm->yellow_cones._length + mm->unknown_color_cones._length, 0);
        dds_return_loan(r_map, &s, 1);
    }
    CS_CHECK_EQ_INT(cs_dds_counters(&g_dds)->writes_failed, 0);
    cs_dds_close(&g_dds);
    CS_CHECK_EQ_INT(cs_dds_publish_status(&g_dds, &st), CS_E_ARG);
}

CS_TEST_MAIN(CS_CASE(decodes_every_encoding), CS_CASE(every_truncation_is_malformed),
             CS_CASE(capacity_rejects_whole_sample_without_overrun), CS_CASE(every_rejection_reason),
             CS_CASE(malformed_headers), CS_CASE(stamps), CS_CASE(open_errors_name_the_cause),
             CS_CASE(cyclone_round_trip))
