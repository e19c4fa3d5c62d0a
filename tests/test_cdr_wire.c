/*
 * The node's CDR against an independent CDR implementation: rosbags (pure Python, ROS 2's serialisation
 * rules from the .msg field lists), the wire-format check of issue 15.
 *
 * As a ctest (no arguments): cs_dds_decode_cones() decodes two eufs_msgs/msg/ConeArrayWithCovariance
 * samples serialised by rosbags 0.11.9 from the upstream field lists (little- and big-endian; the bytes
 * are below, and harness/tests/test_bags.py checks that rosbags still writes exactly these). No DDS here:
 * the aarch64 ctest runs under qemu-user, where Cyclone's threads do not progress (scripts/cross-build.sh).
 * As a probe (harness/tests/test_bags.py drives it, on the host):
 *   test_cdr_wire decode CAP FRAME FILE...  one JSON line per FILE (one serialised sample each): the
 *                                           decoder's verdict with cap CAP (1..CS_DDS_MAX_CONES_IN) and
 *                                           expected frame_id FRAME ("" any), stamp and cones
 *   test_cdr_wire publish DIR               the adapter (firmware/dds/cs_dds.c) publishes a map, map updates,
 *                                           a pose and a status on a loopback-only domain; each serialised
 *                                           sample (dds_takecdr: the bytes that go on the wire) is written
 *                                           as DIR/{map,updates,pose,status}.cdr; stdout: the inputs as JSON
 * Exit status: 0 ok, 1 a check failed, 2 bad arguments or I/O, 3 DDS unavailable or a sample not taken.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "cs_dds.h"
#include "cs_dds_reader.h"
#include "cs_test.h"

/* ddsi_serdata.h (dds_takecdr's samples) spells `asm` the GNU way; this file is ISO C11 (cs_dds.c does
 * the same). */
#ifndef asm
#define asm __asm__
#define CS_WIRE_DEFINED_ASM
#endif
#include "dds/ddsi/ddsi_serdata.h"
#ifdef CS_WIRE_DEFINED_ASM
#undef asm
#undef CS_WIRE_DEFINED_ASM
#endif

int cs_test_failures = 0;
int cs_test_checks = 0;
const char *cs_test_case_name = NULL;

/* ---- rosbags' bytes ---------------------------------------------------------------------------- */

/* eufs_msgs/msg/ConeArrayWithCovariance, header.stamp 1702570000 s 123456789 ns, frame "base_footprint";
 * blue (1, -2, 0) and (1.25, -1.875, 0.5), yellow (3.5, 4.25, 0), no orange, big orange (-0.125, 7, 0),
 * unknown (99.5, -0.0625, 0); covariances in the sample, not read by the decoder. rosbags 0.11.9,
 * Typestore.serialize_cdr(little_endian=True / False). */
/* Byte tables, 16 to a row as rosbags printed them: */
/* clang-format off */
static const uint8_t k_rosbags_le[340] = {
    0x00, 0x01, 0x00, 0x00, 0x10, 0x28, 0x7b, 0x65, 0x15, 0xcd, 0x5b, 0x07, 0x0f, 0x00, 0x00, 0x00,
    0x62, 0x61, 0x73, 0x65, 0x5f, 0x66, 0x6f, 0x6f, 0x74, 0x70, 0x72, 0x69, 0x6e, 0x74, 0x00, 0x00,
    0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf0, 0x3f, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0xc0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47,
    0xe1, 0x7a, 0x84, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47, 0xe1, 0x7a, 0x94, 0x3f, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0xf4, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xfe, 0xbf, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0xe0, 0x3f, 0x7b, 0x14, 0xae, 0x47, 0xe1, 0x7a, 0xa4, 0x3f, 0xfc, 0xa9, 0xf1, 0xd2,
    0x4d, 0x62, 0x50, 0x3f, 0xfc, 0xa9, 0xf1, 0xd2, 0x4d, 0x62, 0x50, 0x3f, 0x0a, 0xd7, 0xa3, 0x70,
    0x3d, 0x0a, 0xb7, 0x3f, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x0c, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x11, 0x40, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47, 0xe1, 0x7a, 0x84, 0x3f, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47,
    0xe1, 0x7a, 0x84, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0xc0, 0xbf, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1c, 0x40, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47, 0xe1, 0x7a, 0x94, 0x3f, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x7b, 0x14, 0xae, 0x47,
    0xe1, 0x7a, 0x94, 0x3f, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0xe0, 0x58, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xb0, 0xbf, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf0, 0x3f, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0xf0, 0x3f,
};
static const uint8_t k_rosbags_be[340] = {
    0x00, 0x00, 0x00, 0x00, 0x65, 0x7b, 0x28, 0x10, 0x07, 0x5b, 0xcd, 0x15, 0x00, 0x00, 0x00, 0x0f,
    0x62, 0x61, 0x73, 0x65, 0x5f, 0x66, 0x6f, 0x6f, 0x74, 0x70, 0x72, 0x69, 0x6e, 0x74, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x02, 0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0x84, 0x7a, 0xe1,
    0x47, 0xae, 0x14, 0x7b, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x3f, 0x94, 0x7a, 0xe1, 0x47, 0xae, 0x14, 0x7b, 0x3f, 0xf4, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0xbf, 0xfe, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0xe0, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x3f, 0xa4, 0x7a, 0xe1, 0x47, 0xae, 0x14, 0x7b, 0x3f, 0x50, 0x62, 0x4d,
    0xd2, 0xf1, 0xa9, 0xfc, 0x3f, 0x50, 0x62, 0x4d, 0xd2, 0xf1, 0xa9, 0xfc, 0x3f, 0xb7, 0x0a, 0x3d,
    0x70, 0xa3, 0xd7, 0x0a, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x40, 0x0c, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x40, 0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x3f, 0x84, 0x7a, 0xe1, 0x47, 0xae, 0x14, 0x7b, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0x84, 0x7a, 0xe1,
    0x47, 0xae, 0x14, 0x7b, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0xbf, 0xc0, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x40, 0x1c, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x3f, 0x94, 0x7a, 0xe1, 0x47, 0xae, 0x14, 0x7b, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0x94, 0x7a, 0xe1,
    0x47, 0xae, 0x14, 0x7b, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x40, 0x58, 0xe0, 0x00,
    0x00, 0x00, 0x00, 0x00, 0xbf, 0xb0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0xf0, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00,
};
/* clang-format on */

typedef struct {
    double x, y;
    cs_tag_t tag;
} want_cone_t;

static const want_cone_t k_rosbags_cones[5] = {{1.0, -2.0, CS_TAG_BLUE},
                                               {1.25, -1.875, CS_TAG_BLUE},
                                               {3.5, 4.25, CS_TAG_YELLOW},
                                               {-0.125, 7.0, CS_TAG_BIG_ORANGE},
                                               {99.5, -0.0625, CS_TAG_UNKNOWN}};

static cs_cone_obs_t g_buf[CS_DDS_MAX_CONES_IN];

static cs_dds_limits_t probe_limits(const char *frame_id) {
    /* Stamps are not checked against a clock here: the samples are fixed, the wire format is the point. */
    cs_dds_limits_t l = {frame_id, 100.0, 0, -1};
    return l;
}

static void decodes_rosbags_samples(void) {
    const uint8_t *samples[2] = {k_rosbags_le, k_rosbags_be};
    const size_t lens[2] = {sizeof k_rosbags_le, sizeof k_rosbags_be};
    for (int v = 0; v < 2; v++) {
        cs_dds_limits_t lim = probe_limits("base_footprint");
        cs_frame_t f;
        CS_CHECK_EQ_INT(cs_dds_decode_cones(samples[v], lens[v], &lim, 0, &f, g_buf, 8), CS_DDS_REJECT_NONE);
        CS_CHECK_EQ_INT(f.n_cones, 5);
        CS_CHECK_EQ_INT(f.stamp_us, 1702570000123456);
        for (uint32_t i = 0; i < 5 && i < f.n_cones; i++) {
            CS_CHECK(g_buf[i].x_m == k_rosbags_cones[i].x && g_buf[i].y_m == k_rosbags_cones[i].y);
            CS_CHECK_EQ_INT(g_buf[i].tag, k_rosbags_cones[i].tag);
        }
        /* One short of the cones: the whole sample is rejected. */
        CS_CHECK_EQ_INT(cs_dds_decode_cones(samples[v], lens[v], &lim, 0, &f, g_buf, 4), CS_DDS_REJECT_CAPACITY);
    }
}

/* ---- the adapter's publications ------------------------------------------------------------------ */

#define STAMP_US 1702570000654321LL

static cs_dds_t g_dds;

static const cs_landmark_t k_landmarks[6] = {
    {7, CS_TAG_YELLOW, 1.0, 2.0, 0.1, 0.01, 0.2, 5, true},
    {8, CS_TAG_BLUE, 3.0, 4.0, 0.3, 0.02, 0.4, 6, true},
    {9, CS_TAG_BIG_ORANGE, 5.0, 6.0, 0.5, 0.0, 0.6, 7, true},
    {10, CS_TAG_BLUE, 7.0, -8.5, 0.7, -0.03, 0.8, 8, true},
    {11, CS_TAG_UNKNOWN, -1.25, 0.125, 0.9, 0.04, 1.0, 9, true},
    {12, CS_TAG_ORANGE, 2.5, -3.75, 1.1, 0.0, 1.2, 10, true},
};
static const cs_change_kind_t k_kinds[3] = {CS_CHANGE_NEW, CS_CHANGE_UPDATED, CS_CHANGE_REMOVED};
static const cs_pose_estimate_t k_pose = {STAMP_US,
                                          {1.5, -2.25, 0.75},
                                          {{0.04, 0.001, 0.002}, {0.0011, 0.05, 0.003}, {0.002, 0.003, 0.01}}};
static const cs_dds_twist_t k_twist = {3.5, 0.2, 0.01, 0.0004};

/* The Status fields by width, each filled with a distinct value (64-bit ones above 2^32), so a swapped or
 * narrowed field shows on the other side. */
/* clang-format off */
#define STATUS_U32(X) \
    X(lap) X(cones_in_map) X(latency_median_us) X(latency_p99_us) X(latency_max_us) X(loop_max_cycle_us) \
    X(faults) X(closures_accepted) X(closures_rejected) X(closure_matches) X(adoptions)
#define STATUS_U64(X) \
    X(latency_count) X(loop_slips) X(can_frames) X(can_odom_samples) X(can_ignored_id) X(can_rejected_length) \
    X(can_rejected_range) X(can_rejected_unpack) X(odom_rejected) X(cones_samples) X(cones_frames_accepted) \
    X(cones_rejected_malformed) X(cones_rejected_nonfinite) X(cones_rejected_range) X(cones_rejected_capacity) \
    X(cones_rejected_frame_id) X(cones_rejected_too_old) X(cones_rejected_future) X(cones_rejected_core)
/* clang-format on */
#define STATUS_I64(X) X(closure_stamp_us) X(adopted_stamp_us)
#define STATUS_F64(X) X(effective_particles) X(closure_shift_m) X(closure_rot_rad) X(closure_rms_m)

static cs_dds_status_t status_input(void) {
    cs_dds_status_t st;
    memset(&st, 0, sizeof st);
    st.stamp_us = STAMP_US;
    st.mode = CS_DDS_MODE_LOCALISATION;
    st.backend_mode = CS_MODE_CLOSING; /* not the mode's value: a swap with `mode` shows */
    st.algorithm = "fastslam2";
    uint32_t k32 = 100;
    uint64_t k64 = 0x100000000ull;
    int64_t ki64 = STAMP_US; /* alternating sign: a negative value read as unsigned shows */
    double kf = 87.25;
#define SET32(f) st.f = (k32 += 11u);
#define SET64(f) st.f = (k64 += 0x100000001ull);
#define SETI64(f) st.f = (ki64 = -ki64 + 1000003);
#define SETF64(f) st.f = (kf = -kf * 0.3125 + 0.1);
    STATUS_U32(SET32)
    STATUS_U64(SET64)
    STATUS_I64(SETI64)
    STATUS_F64(SETF64)
#undef SET32
#undef SET64
#undef SETI64
#undef SETF64
    return st;
}

static dds_entity_t reader_on(const dds_topic_descriptor_t *desc, const char *name, bool transient) {
    return cs_test_reader_on(g_dds.participant, desc, name, transient, true);
}

/* The serialised sample (encapsulation header first, as on the wire) carrying STAMP_US, waiting up to
 * 2 s; samples of another process on the same domain (other stamps) are dropped. Caller frees. */
static uint8_t *take_cdr(dds_entity_t rd, size_t *len) {
    int32_t sec;
    uint32_t nsec;
    cs_dds_us_to_stamp(STAMP_US, &sec, &nsec);
    for (int i = 0; i < 200; i++) {
        struct ddsi_serdata *sd = NULL;
        dds_sample_info_t si;
        if (dds_takecdr(rd, &sd, 1, &si, DDS_ANY_STATE) == 1) {
            const uint32_t size = ddsi_serdata_size(sd);
            uint8_t *b = size >= 12 && si.valid_data ? malloc(size) : NULL;
            if (b != NULL) {
                ddsi_serdata_to_ser(sd, 0, size, b);
            }
            ddsi_serdata_unref(sd);
            uint32_t s_le = b ? (uint32_t)b[4] | (uint32_t)b[5] << 8 | (uint32_t)b[6] << 16 | (uint32_t)b[7] << 24 : 0;
            uint32_t n_le = b ? (uint32_t)b[8] | (uint32_t)b[9] << 8 | (uint32_t)b[10] << 16 | (uint32_t)b[11] << 24
                              : 0;
            if (b != NULL && s_le == (uint32_t)sec && n_le == nsec) {
                *len = size;
                return b;
            }
            free(b);
            continue;
        }
        dds_sleepfor(DDS_MSECS(10));
    }
    return NULL;
}

typedef struct {
    const char *name;
    uint8_t *cdr;
    size_t len;
} sample_t;

/* Opens the adapter, publishes the fixed inputs, takes the four samples. 0 ok, 3 DDS trouble. */
static int publish_and_take(sample_t out[4]) {
    char err[256];
    cs_dds_config_t cfg;
    cs_dds_config_default(&cfg);
    cfg.cyclone_config_xml = cs_dds_loopback_config();
    const uint32_t domain = 100u + (uint32_t)getpid() % 50u; /* test_dds uses 150..229 */
    if (cs_dds_open(&g_dds, domain, &cfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "test_cdr_wire: %s\n", err);
        return 3;
    }
    dds_entity_t rd[4] = {reader_on(&eufs_msgs_msg_dds__ConeArrayWithCovariance__desc, CS_DDS_TOPIC_MAP, true),
                          reader_on(&coneslam_msgs_msg_dds__ConeUpdateArray__desc, CS_DDS_TOPIC_MAP_UPDATES, false),
                          reader_on(&nav_msgs_msg_dds__Odometry__desc, CS_DDS_TOPIC_POSE, false),
                          reader_on(&coneslam_msgs_msg_dds__Status__desc, CS_DDS_TOPIC_STATUS, true)};
    cs_map_change_t changes[3];
    for (int i = 0; i < 3; i++) {
        changes[i].kind = k_kinds[i];
        changes[i].landmark = k_landmarks[i + 3];
    }
    const cs_dds_status_t st = status_input();
    int rc = 0;
    if (rd[0] < 0 || rd[1] < 0 || rd[2] < 0 || rd[3] < 0 ||
        cs_dds_publish_landmarks(&g_dds, k_landmarks, 6, STAMP_US) != CS_OK ||
        cs_dds_publish_updates(&g_dds, changes, 3, STAMP_US) != CS_OK ||
        cs_dds_publish_pose(&g_dds, &k_pose, &k_twist) != CS_OK || cs_dds_publish_status(&g_dds, &st) != CS_OK) {
        fprintf(stderr, "test_cdr_wire: creating a reader or publishing failed\n");
        rc = 3;
    }
    static const char *names[4] = {"map", "updates", "pose", "status"};
    for (int i = 0; i < 4; i++) {
        out[i].name = names[i];
        out[i].cdr = rc == 0 ? take_cdr(rd[i], &out[i].len) : NULL;
        if (out[i].cdr == NULL && rc == 0) {
            fprintf(stderr, "test_cdr_wire: no %s sample within 2 s\n", names[i]);
            rc = 3;
        }
    }
    cs_dds_close(&g_dds);
    return rc;
}

/* ---- probe modes ------------------------------------------------------------------------------- */

static const char *tag_name(cs_tag_t t) {
    static const char *names[] = {"unknown", "blue", "yellow", "orange", "big_orange"};
    return (unsigned)t < 5u ? names[t] : "?";
}

static uint8_t *read_all(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return NULL;
    }
    size_t cap = 4096, n = 0;
    uint8_t *b = malloc(cap);
    size_t got;
    while (b != NULL && (got = fread(b + n, 1, cap - n, f)) > 0) {
        n += got;
        if (n == cap) {
            uint8_t *nb = realloc(b, cap * 2);
            if (nb == NULL) {
                free(b);
                fclose(f);
                return NULL;
            }
            b = nb;
            cap *= 2;
        }
    }
    fclose(f);
    *len = n;
    return b;
}

static int decode_files(int argc, char **argv) {
    char *end = NULL;
    long cap = argc > 2 ? strtol(argv[2], &end, 10) : 0;
    if (argc < 5 || end == NULL || *end != 0 || cap < 1 || cap > CS_DDS_MAX_CONES_IN) {
        fprintf(stderr, "usage: test_cdr_wire decode CAP(1..%d) FRAME FILE...\n", CS_DDS_MAX_CONES_IN);
        return 2;
    }
    for (int a = 4; a < argc; a++) {
        size_t len = 0;
        uint8_t *b = read_all(argv[a], &len);
        if (b == NULL) {
            fprintf(stderr, "test_cdr_wire: cannot read %s\n", argv[a]);
            return 2;
        }
        cs_dds_limits_t lim = probe_limits(argv[3]);
        cs_frame_t f;
        cs_dds_reject_t r = cs_dds_decode_cones(b, len, &lim, 0, &f, g_buf, (uint32_t)cap);
        printf("{\"file\": \"%s\", \"bytes\": %zu, \"receive_buffer_bytes\": %u, \"reason\": \"%s\"", argv[a], len,
               (unsigned)CS_DDS_CDR_MAX_BYTES, cs_dds_reject_name(r));
        if (r == CS_DDS_REJECT_NONE) {
            printf(", \"stamp_us\": %lld, \"cones\": [", (long long)f.stamp_us);
            for (uint32_t i = 0; i < f.n_cones; i++) {
                printf("%s[%.17g, %.17g, \"%s\"]", i ? ", " : "", f.cones[i].x_m, f.cones[i].y_m,
                       tag_name(f.cones[i].tag));
            }
            printf("]");
        }
        printf("}\n");
        free(b);
    }
    return 0;
}

static void print_inputs(void) {
    printf("{\"stamp_us\": %lld, \"landmarks\": [", (long long)STAMP_US);
    for (int i = 0; i < 6; i++) {
        const cs_landmark_t *l = &k_landmarks[i];
        printf("%s[%u, \"%s\", %.17g, %.17g, %.17g, %.17g, %.17g]", i ? ", " : "", l->id, tag_name(l->tag), l->x_m,
               l->y_m, l->cov_xx_m2, l->cov_xy_m2, l->cov_yy_m2);
    }
    printf("], \"updates\": [");
    for (int i = 0; i < 3; i++) {
        printf("%s[%u, %d]", i ? ", " : "", k_landmarks[i + 3].id, (int)k_kinds[i]);
    }
    printf("], \"pose\": {\"x\": %.17g, \"y\": %.17g, \"yaw\": %.17g, \"cov\": [", k_pose.pose.x_m, k_pose.pose.y_m,
           k_pose.pose.yaw_rad);
    for (int i = 0; i < 9; i++) {
        printf("%s%.17g", i ? ", " : "", k_pose.cov[i / 3][i % 3]);
    }
    printf("], \"speed_mps\": %.17g, \"yaw_rate_radps\": %.17g, \"speed_var\": %.17g, \"yaw_rate_var\": %.17g},",
           k_twist.speed_mps, k_twist.yaw_rate_radps, k_twist.speed_var_m2ps2, k_twist.yaw_rate_var_rad2ps2);
    const cs_dds_status_t st = status_input();
    printf(" \"status\": {\"mode\": %d, \"backend_mode\": %d, \"algorithm\": \"%s\"", (int)st.mode,
           (int)st.backend_mode, st.algorithm);
#define PRINT_FIELD(f) printf(", \"%s\": %llu", #f, (unsigned long long)st.f);
#define PRINT_I64(f) printf(", \"%s\": %lld", #f, (long long)st.f);
#define PRINT_F64(f) printf(", \"%s\": %.17g", #f, st.f);
    STATUS_U32(PRINT_FIELD)
    STATUS_U64(PRINT_FIELD)
    STATUS_I64(PRINT_I64)
    STATUS_F64(PRINT_F64)
#undef PRINT_FIELD
#undef PRINT_I64
#undef PRINT_F64
    printf("}}\n");
}

static int publish_files(const char *dir) {
    sample_t s[4] = {{0}};
    int rc = publish_and_take(s);
    for (int i = 0; i < 4 && rc == 0; i++) {
        char path[4096];
        snprintf(path, sizeof path, "%s/%s.cdr", dir, s[i].name);
        FILE *f = fopen(path, "wb");
        if (f == NULL || fwrite(s[i].cdr, 1, s[i].len, f) != s[i].len) {
            fprintf(stderr, "test_cdr_wire: cannot write %s\n", path);
            rc = 2;
        }
        if (f != NULL) {
            fclose(f);
        }
    }
    for (int i = 0; i < 4; i++) {
        free(s[i].cdr);
    }
    if (rc == 0) {
        print_inputs();
    }
    return rc;
}

int main(int argc, char **argv) {
    if (argc >= 2 && strcmp(argv[1], "decode") == 0) {
        return decode_files(argc, argv);
    }
    if (argc == 3 && strcmp(argv[1], "publish") == 0) {
        return publish_files(argv[2]);
    }
    if (argc != 1) {
        fprintf(stderr, "usage: test_cdr_wire | test_cdr_wire decode CAP FRAME FILE... | test_cdr_wire publish DIR\n");
        return 2;
    }
    static const cs_test_case_t cases[] = {CS_CASE(decodes_rosbags_samples)};
    int failed = 0;
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        int before = cs_test_failures;
        cs_test_case_name = cases[i].name;
        cases[i].fn();
        failed += cs_test_failures != before;
        printf("%s %s\n", cs_test_failures != before ? "FAIL" : "ok  ", cases[i].name);
    }
    printf("%d cases, %d failed, %d checks\n", (int)(sizeof cases / sizeof cases[0]), failed, cs_test_checks);
    return failed ? 1 : 0;
}
