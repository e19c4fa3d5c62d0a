/* The DDS adapter; cs_dds.h has the contract, the topic/QoS table and the allocation notes. */
#define _GNU_SOURCE /* eventfd */
#include "cs_dds.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

/* ddsi_serdata.h (for dds_takecdr's serialised samples) pulls in ddsrt's GCC atomics, which spell
 * `asm` the GNU way; this file is ISO C11 (-std=c11), where only `__asm__` exists. */
#ifndef asm
#define asm __asm__
#define CS_DDS_DEFINED_ASM
#endif
#include "dds/ddsi/ddsi_serdata.h"
#ifdef CS_DDS_DEFINED_ASM
#undef asm
#undef CS_DDS_DEFINED_ASM
#endif

/* ---- configuration ------------------------------------------------------------------------------ */

void cs_dds_config_default(cs_dds_config_t *cfg) {
    memset(cfg, 0, sizeof *cfg);
    cfg->cyclone_config_xml = NULL;
    cfg->cones_topic = CS_DDS_TOPIC_CONES;
    cfg->expected_frame_id = "base_footprint";
    cfg->map_frame_id = "map";
    cfg->base_frame_id = "base_footprint";
    cfg->max_range_m = 100.0;
    cfg->max_age_us = 500000;
    cfg->max_future_us = 100000;
    cfg->cones_depth = 4;
    cfg->updates_depth = 64;
}

const char *cs_dds_loopback_config(void) {
    return "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/></Interfaces>"
           "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
           "<MaxAutoParticipantIndex>20</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
           "</Discovery></Domain></CycloneDDS>";
}

const char *cs_dds_reject_name(cs_dds_reject_t reason) {
    switch (reason) {
    case CS_DDS_REJECT_NONE: return "none";
    case CS_DDS_REJECT_MALFORMED: return "malformed";
    case CS_DDS_REJECT_NONFINITE: return "nonfinite";
    case CS_DDS_REJECT_RANGE: return "range";
    case CS_DDS_REJECT_CAPACITY: return "capacity";
    case CS_DDS_REJECT_FRAME_ID: return "frame_id";
    case CS_DDS_REJECT_TOO_OLD: return "too_old";
    case CS_DDS_REJECT_FUTURE: return "future";
    case CS_DDS_REJECT_COUNT: break;
    }
    return "?";
}

/* ---- time --------------------------------------------------------------------------------------- */

cs_time_us_t cs_dds_stamp_to_us(int32_t sec, uint32_t nanosec) {
    return (cs_time_us_t)sec * 1000000 + (cs_time_us_t)(nanosec / 1000u);
}

void cs_dds_us_to_stamp(cs_time_us_t t_us, int32_t *sec, uint32_t *nanosec) {
    cs_time_us_t s = t_us / 1000000, us = t_us % 1000000;
    if (us < 0) {
        s -= 1;
        us += 1000000;
    }
    /* builtin_interfaces/Time has an int32 sec (ROS 2's own limit): clamp rather than wrap. */
    if (s > INT32_MAX) {
        s = INT32_MAX;
        us = 999999;
    } else if (s < INT32_MIN) {
        s = INT32_MIN;
        us = 0;
    }
    *sec = (int32_t)s;
    *nanosec = (uint32_t)us * 1000u;
}

/* ---- the decoder -------------------------------------------------------------------------------- */

/* A bounded reader over one serialised sample. pos is relative to the payload (after the 4-byte
 * encapsulation header), which is what CDR alignment is relative to. */
typedef struct {
    const uint8_t *p;
    size_t len;
    size_t pos;
    size_t align8; /* 8 for XCDR1, 4 for XCDR2 */
    bool le;
    bool xcdr2;
    bool ok;
} cs_rd_t;

static bool rd_align(cs_rd_t *r, size_t a) {
    size_t np = (r->pos + a - 1u) & ~(a - 1u);
    if (np > r->len) {
        r->ok = false;
        return false;
    }
    r->pos = np;
    return true;
}

static uint32_t rd_u32(cs_rd_t *r) {
    if (!r->ok || !rd_align(r, 4) || r->len - r->pos < 4) {
        r->ok = false;
        return 0;
    }
    const uint8_t *b = r->p + r->pos;
    r->pos += 4;
    if (r->le) {
        return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
    }
    return (uint32_t)b[3] | (uint32_t)b[2] << 8 | (uint32_t)b[1] << 16 | (uint32_t)b[0] << 24;
}

static double rd_f64(cs_rd_t *r) {
    if (!r->ok || !rd_align(r, r->align8) || r->len - r->pos < 8) {
        r->ok = false;
        return 0.0;
    }
    const uint8_t *b = r->p + r->pos;
    r->pos += 8;
    uint64_t v = 0;
    for (int i = 0; i < 8; i++) {
        v |= (uint64_t)b[r->le ? i : 7 - i] << (8 * i);
    }
    double d;
    memcpy(&d, &v, sizeof d);
    return d;
}

/* The five sequences of ConeArrayWithCovariance, in field order, and the tag each carries. */
static const cs_tag_t k_seq_tags[5] = {CS_TAG_BLUE, CS_TAG_YELLOW, CS_TAG_ORANGE, CS_TAG_BIG_ORANGE, CS_TAG_UNKNOWN};

/* The encapsulation header: byte order and XCDR version. false for any other representation (parameter
 * lists, delimited: not this type). */
static bool rd_open(const uint8_t *cdr, size_t len, cs_rd_t *r) {
    const uint16_t enc = (uint16_t)((uint16_t)cdr[0] << 8 | cdr[1]);
    *r = (cs_rd_t){cdr + 4, len - 4, 0, 8, false, false, true};
    switch (enc) {
    case 0x0000: return true;               /* CDR_BE */
    case 0x0001: r->le = true; return true; /* CDR_LE */
    case 0x0006:
        r->xcdr2 = true;
        r->align8 = 4;
        return true; /* CDR2_BE (final types: plain) */
    case 0x0007:
        r->xcdr2 = true;
        r->align8 = 4;
        r->le = true;
        return true; /* CDR2_LE */
    default: return false;
    }
}

/* The message header: Time stamp {int32 sec; uint32 nanosec}, string frame_id (length incl. the
 * terminator, which must be there). false when malformed. */
typedef struct {
    int32_t sec;
    uint32_t nanosec;
    const char *frame_id;
    size_t frame_id_chars;
} cs_rd_header_t;

static bool rd_header(cs_rd_t *r, cs_rd_header_t *h) {
    h->sec = (int32_t)rd_u32(r);
    h->nanosec = rd_u32(r);
    const uint32_t id_len = rd_u32(r);
    if (!r->ok || id_len == 0 || id_len > r->len - r->pos || r->p[r->pos + id_len - 1] != 0) {
        return false;
    }
    h->frame_id = (const char *)(r->p + r->pos);
    h->frame_id_chars = id_len - 1u;
    r->pos += id_len;
    return h->nanosec < 1000000000u;
}

/* What the five cone sequences held beyond what fits or is valid (each judged after the whole sample). */
typedef struct {
    uint32_t n; /* cones written to buf */
    bool over_cap;
    bool nonfinite;
    bool far;
} cs_rd_cones_t;

/* One sequence's count cones into buf from c->n on (7 doubles each: x, y, z, 4 covariances). */
static void rd_cones(cs_rd_t *r, uint32_t count, cs_tag_t tag, double r2_max, cs_cone_obs_t *buf, cs_rd_cones_t *c) {
    for (uint32_t i = 0; i < count; i++) {
        double v[7];
        for (int k = 0; k < 7; k++) {
            v[k] = rd_f64(r);
            if (!isfinite(v[k])) {
                c->nonfinite = true;
            }
        }
        if (v[0] * v[0] + v[1] * v[1] > r2_max) {
            c->far = true;
        }
        buf[c->n].x_m = v[0];
        buf[c->n].y_m = v[1];
        buf[c->n].tag = tag;
        c->n++;
    }
}

/* The five sequences of ConeArrayWithCovariance, in field order, into buf[0..cap). false when malformed;
 * a sequence that does not fit is skipped whole (over_cap) and so is every one after it. */
static bool rd_sequences(cs_rd_t *r, double max_range_m, cs_cone_obs_t *buf, uint32_t cap, cs_rd_cones_t *c) {
    const double r2_max = max_range_m * max_range_m;
    *c = (cs_rd_cones_t){0, false, false, false};
    for (int s = 0; s < 5; s++) {
        if (r->xcdr2) {
            (void)rd_u32(r); /* DHEADER of a sequence of structs: its byte size; every read is checked anyway */
        }
        const uint32_t count = rd_u32(r);
        if (!r->ok) {
            return false;
        }
        if (count == 0) {
            continue;
        }
        /* Enough bytes for count cones? (Each cone is 7 doubles; only the first one may need alignment.) */
        if (!rd_align(r, r->align8) || (r->len - r->pos) / CS_DDS_CONE_CDR_BYTES < count) {
            return false;
        }
        if (c->over_cap || count > cap - c->n) {
            c->over_cap = true;
            r->pos += (size_t)count * CS_DDS_CONE_CDR_BYTES; /* checked above */
            continue;
        }
        rd_cones(r, count, k_seq_tags[s], r2_max, buf, c);
        if (!r->ok) {
            return false;
        }
    }
    return true;
}

/* A well-formed sample's verdict, in the documented order: capacity, frame id, age, lead, non-finite
 * values, range. */
static cs_dds_reject_t judge(const cs_dds_limits_t *limits, const cs_rd_header_t *h, const cs_rd_cones_t *c,
                             cs_time_us_t now_us) {
    if (c->over_cap) {
        return CS_DDS_REJECT_CAPACITY;
    }
    const char *want = limits->expected_frame_id;
    if (want != NULL && want[0] != 0) {
        size_t want_len = strlen(want);
        if (want_len != h->frame_id_chars || memcmp(want, h->frame_id, want_len) != 0) {
            return CS_DDS_REJECT_FRAME_ID;
        }
    }
    const cs_time_us_t stamp_us = cs_dds_stamp_to_us(h->sec, h->nanosec);
    if (limits->max_age_us > 0 && now_us - stamp_us > limits->max_age_us) {
        return CS_DDS_REJECT_TOO_OLD;
    }
    if (limits->max_future_us >= 0 && stamp_us - now_us > limits->max_future_us) {
        return CS_DDS_REJECT_FUTURE;
    }
    if (c->nonfinite) {
        return CS_DDS_REJECT_NONFINITE;
    }
    if (c->far) {
        return CS_DDS_REJECT_RANGE;
    }
    return CS_DDS_REJECT_NONE;
}

cs_dds_reject_t cs_dds_decode_cones(const uint8_t *cdr, size_t len, const cs_dds_limits_t *limits, cs_time_us_t now_us,
                                    cs_frame_t *out, cs_cone_obs_t *buf, uint32_t cap) {
    if (cdr == NULL || len < 4 || limits == NULL || out == NULL || (buf == NULL && cap > 0)) {
        return CS_DDS_REJECT_MALFORMED;
    }
    cs_rd_t r;
    cs_rd_header_t h;
    cs_rd_cones_t c;
    if (!rd_open(cdr, len, &r) || !rd_header(&r, &h) || !rd_sequences(&r, limits->max_range_m, buf, cap, &c)) {
        return CS_DDS_REJECT_MALFORMED;
    }
    cs_dds_reject_t verdict = judge(limits, &h, &c, now_us);
    if (verdict == CS_DDS_REJECT_NONE) {
        out->stamp_us = cs_dds_stamp_to_us(h.sec, h.nanosec);
        out->n_cones = c.n;
        out->cones = buf;
    }
    return verdict;
}

/* ---- open / close ------------------------------------------------------------------------------- */

static void on_data_available(dds_entity_t reader, void *arg) {
    /* Runs on a Cyclone thread: wake the loop, touch nothing else. */
    (void)reader;
    const int fd = (int)(intptr_t)arg;
    const uint64_t one = 1;
    ssize_t w = write(fd, &one, sizeof one);
    (void)w; /* EAGAIN: the counter is saturated, the loop is awake anyway */
}

static bool copy_id(char *dst, const char *src, const char *what, char *err, size_t err_len) {
    if (src == NULL) {
        src = "";
    }
    size_t n = strlen(src);
    if (n > CS_DDS_FRAME_ID_MAX) {
        snprintf(err, err_len, "dds: %s '%.40s...' is longer than %d characters", what, src, CS_DDS_FRAME_ID_MAX);
        return false;
    }
    memcpy(dst, src, n + 1);
    return true;
}

static dds_qos_t *writer_qos(dds_durability_kind_t durability, int32_t depth) {
    dds_qos_t *q = dds_create_qos();
    dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, 0); /* never block the loop */
    dds_qset_durability(q, durability);
    dds_qset_history(q, DDS_HISTORY_KEEP_LAST, depth);
    const dds_data_representation_id_t rep[1] = {DDS_DATA_REPRESENTATION_XCDR1}; /* what ROS 2 reads */
    dds_qset_data_representation(q, 1, rep);
    return q;
}

static const char *domain_hint(uint32_t domain_id) {
    /* Cyclone's default port mapping (7400 + 250 * domain + ...) runs out of ports above 232. */
    return domain_id > 232u ? " (domain ids are 0..232 with the default port mapping)" : "";
}

/* The config's checks and copies into d: frame ids, limits. false with err set when a value is out of range
 * (cs_dds_open returns CS_E_ARG); nothing is created yet, so there is nothing to undo. */
static bool take_config(cs_dds_t *d, uint32_t domain_id, const cs_dds_config_t *c, char *err, size_t err_len) {
    if (!copy_id(d->expected_frame_id, c->expected_frame_id, "expected_frame_id", err, err_len) ||
        !copy_id(d->map_frame_id, c->map_frame_id, "map_frame_id", err, err_len) ||
        !copy_id(d->base_frame_id, c->base_frame_id, "base_frame_id", err, err_len)) {
        return false;
    }
    if (!(c->max_range_m > 0.0 && c->max_range_m < 1.0e6)) {
        snprintf(err, err_len, "dds: max_range_m = %g must be in (0, 1e6) m", c->max_range_m);
        return false;
    }
    if (c->cones_depth < 1 || c->cones_depth > 64) {
        snprintf(err, err_len, "dds: cones_depth = %u must be in 1..64", c->cones_depth);
        return false;
    }
    if (c->updates_depth < 1 || c->updates_depth > 1024) {
        snprintf(err, err_len, "dds: updates_depth = %u must be in 1..1024", c->updates_depth);
        return false;
    }
    d->max_range_m = c->max_range_m;
    d->max_age_us = c->max_age_us;
    d->max_future_us = c->max_future_us;
    d->domain_id = domain_id;
    return true;
}

/* The domain (only with a Cyclone configuration of our own) and the participant. */
static bool create_participant(cs_dds_t *d, uint32_t domain_id, const char *cyclone_xml, char *err, size_t err_len) {
    dds_return_t rc;
    if (cyclone_xml != NULL) {
        d->domain = dds_create_domain(domain_id, cyclone_xml);
        if (d->domain < 0) {
            rc = d->domain;
            d->domain = 0;
            snprintf(err, err_len, "dds: domain %u with the given Cyclone configuration: %s%s", domain_id,
                     dds_strretcode(rc), domain_hint(domain_id));
            return false;
        }
    }
    d->participant = dds_create_participant(domain_id, NULL, NULL);
    if (d->participant < 0) {
        rc = d->participant;
        d->participant = 0;
        snprintf(err, err_len, "dds: participant on domain %u: %s%s (check CYCLONEDDS_URI)", domain_id,
                 dds_strretcode(rc), domain_hint(domain_id));
        return false;
    }
    return true;
}

/* The five topics, in the order they were always created (they live under the participant). */
enum {
    TOPIC_CONES,
    TOPIC_MAP,
    TOPIC_UPDATES,
    TOPIC_POSE,
    TOPIC_STATUS,
    TOPIC_COUNT
};

static bool create_topics(cs_dds_t *d, const char *cones_topic, dds_entity_t topics[TOPIC_COUNT], char *err,
                          size_t err_len) {
    const struct {
        const dds_topic_descriptor_t *desc;
        const char *name;
    } t[TOPIC_COUNT] = {
        {&eufs_msgs_msg_dds__ConeArrayWithCovariance__desc, cones_topic},
        {&eufs_msgs_msg_dds__ConeArrayWithCovariance__desc, CS_DDS_TOPIC_MAP},
        {&coneslam_msgs_msg_dds__ConeUpdateArray__desc, CS_DDS_TOPIC_MAP_UPDATES},
        {&nav_msgs_msg_dds__Odometry__desc, CS_DDS_TOPIC_POSE},
        {&coneslam_msgs_msg_dds__Status__desc, CS_DDS_TOPIC_STATUS},
    };
    for (int i = 0; i < TOPIC_COUNT; i++) {
        topics[i] = dds_create_topic(d->participant, t[i].desc, t[i].name, NULL, NULL);
        if (topics[i] < 0) {
            snprintf(err, err_len, "dds: topic %s: %s", t[i].name, dds_strretcode(topics[i]));
            return false;
        }
    }
    return true;
}

/* The cone reader: best effort, volatile, keep-last depth, XCDR1 or XCDR2; its data-available listener
 * writes the eventfd the loop polls. */
static bool create_reader(cs_dds_t *d, dds_entity_t topic, const char *cones_topic, uint32_t depth, char *err,
                          size_t err_len) {
    d->event_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    if (d->event_fd < 0) {
        snprintf(err, err_len, "dds: eventfd: %s", strerror(errno));
        return false;
    }
    d->listener = dds_create_listener((void *)(intptr_t)d->event_fd);
    dds_lset_data_available(d->listener, on_data_available);

    dds_qos_t *q = dds_create_qos();
    dds_qset_reliability(q, DDS_RELIABILITY_BEST_EFFORT, 0);
    dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
    dds_qset_history(q, DDS_HISTORY_KEEP_LAST, (int32_t)depth);
    const dds_data_representation_id_t reps[2] = {DDS_DATA_REPRESENTATION_XCDR1, DDS_DATA_REPRESENTATION_XCDR2};
    dds_qset_data_representation(q, 2, reps);
    d->rd_cones = dds_create_reader(d->participant, topic, q, d->listener);
    dds_delete_qos(q);
    if (d->rd_cones < 0) {
        dds_return_t rc = d->rd_cones;
        d->rd_cones = 0;
        snprintf(err, err_len, "dds: reader on %s: %s", cones_topic, dds_strretcode(rc));
        return false;
    }
    return true;
}

/* The four writers (QoS table in cs_dds.h). */
static bool create_writers(cs_dds_t *d, const dds_entity_t topics[TOPIC_COUNT], uint32_t updates_depth, char *err,
                           size_t err_len) {
    const struct {
        dds_entity_t *wr;
        dds_entity_t topic;
        const char *name;
        dds_durability_kind_t durability;
        int32_t depth;
    } w[4] = {
        {&d->wr_map, topics[TOPIC_MAP], CS_DDS_TOPIC_MAP, DDS_DURABILITY_TRANSIENT_LOCAL, 1},
        {&d->wr_updates, topics[TOPIC_UPDATES], CS_DDS_TOPIC_MAP_UPDATES, DDS_DURABILITY_VOLATILE,
         (int32_t)updates_depth},
        {&d->wr_pose, topics[TOPIC_POSE], CS_DDS_TOPIC_POSE, DDS_DURABILITY_VOLATILE, 1},
        {&d->wr_status, topics[TOPIC_STATUS], CS_DDS_TOPIC_STATUS, DDS_DURABILITY_TRANSIENT_LOCAL, 1},
    };
    for (int i = 0; i < 4; i++) {
        dds_qos_t *q = writer_qos(w[i].durability, w[i].depth);
        *w[i].wr = dds_create_writer(d->participant, w[i].topic, q, NULL);
        dds_delete_qos(q);
        if (*w[i].wr < 0) {
            dds_return_t rc = *w[i].wr;
            *w[i].wr = 0;
            snprintf(err, err_len, "dds: writer on %s: %s", w[i].name, dds_strretcode(rc));
            return false;
        }
    }
    return true;
}

/* The waitset cs_dds_wait() blocks on: the reader's read condition and a guard for cs_dds_wake(). */
static bool create_waitset(cs_dds_t *d, char *err, size_t err_len) {
    dds_return_t rc;
    d->waitset = dds_create_waitset(d->participant);
    if (d->waitset < 0) {
        rc = d->waitset;
        d->waitset = 0;
        snprintf(err, err_len, "dds: waitset: %s", dds_strretcode(rc));
        return false;
    }
    d->readcond = dds_create_readcondition(d->rd_cones, DDS_ANY_STATE);
    d->guard = dds_create_guardcondition(d->participant);
    if (d->readcond < 0 || d->guard < 0) {
        snprintf(err, err_len, "dds: read/guard condition: %s",
                 dds_strretcode(d->readcond < 0 ? d->readcond : d->guard));
        return false;
    }
    if ((rc = dds_waitset_attach(d->waitset, d->readcond, CS_DDS_WAIT_CONES)) < 0 ||
        (rc = dds_waitset_attach(d->waitset, d->guard, CS_DDS_WAIT_WOKEN)) < 0) {
        snprintf(err, err_len, "dds: waitset attach: %s", dds_strretcode(rc));
        return false;
    }
    return true;
}

/* The send messages: fixed parts set once, sequences point into cs_dds_t, nothing is released. */
static void bind_messages(cs_dds_t *d) {
    d->map_msg.header.frame_id = d->map_frame_id;
    dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_ *seqs[5] = {&d->map_msg.blue_cones, &d->map_msg.yellow_cones,
                                                                    &d->map_msg.orange_cones,
                                                                    &d->map_msg.big_orange_cones,
                                                                    &d->map_msg.unknown_color_cones};
    for (int s = 0; s < 5; s++) {
        seqs[s]->_buffer = d->map_cones;
        seqs[s]->_release = false;
    }
    d->updates_msg.header.frame_id = d->map_frame_id;
    d->updates_msg.updates._buffer = d->updates;
    d->updates_msg.updates._release = false;
    d->pose_msg.header.frame_id = d->map_frame_id;
    d->pose_msg.child_frame_id = d->base_frame_id;
    d->status_msg.header.frame_id = d->map_frame_id;
    d->status_msg.algorithm = d->algorithm;
}

cs_status_t cs_dds_open(cs_dds_t *d, uint32_t domain_id, const cs_dds_config_t *cfg, char *err, size_t err_len) {
    static char dummy[1];
    if (err == NULL || err_len == 0) {
        err = dummy;
        err_len = sizeof dummy;
    }
    err[0] = 0;
    if (d == NULL) {
        snprintf(err, err_len, "dds: no adapter");
        return CS_E_ARG;
    }
    memset(d, 0, sizeof *d);
    d->event_fd = -1;
    cs_dds_config_t c;
    if (cfg != NULL) {
        c = *cfg;
    } else {
        cs_dds_config_default(&c);
    }
    if (!take_config(d, domain_id, &c, err, err_len)) {
        return CS_E_ARG;
    }
    const char *cones_topic = c.cones_topic != NULL && c.cones_topic[0] != 0 ? c.cones_topic : CS_DDS_TOPIC_CONES;
    dds_entity_t topics[TOPIC_COUNT];
    if (!create_participant(d, domain_id, c.cyclone_config_xml, err, err_len) ||
        !create_topics(d, cones_topic, topics, err, err_len) ||
        !create_reader(d, topics[TOPIC_CONES], cones_topic, c.cones_depth, err, err_len) ||
        !create_writers(d, topics, c.updates_depth, err, err_len) || !create_waitset(d, err, err_len)) {
        goto fail;
    }
    bind_messages(d);
    d->open = true;
    return CS_OK;
fail:
    cs_dds_close(d); /* deletes whatever was created, in the order cs_dds_close documents */
    return CS_E_STATE;
}

void cs_dds_close(cs_dds_t *d) {
    if (d == NULL) {
        return;
    }
    /* Deleting the participant deletes every entity under it (reader first, so the listener is gone
     * before the eventfd closes). */
    if (d->participant > 0) {
        (void)dds_delete(d->participant);
    }
    if (d->domain > 0) {
        (void)dds_delete(d->domain);
    }
    if (d->listener != NULL) {
        dds_delete_listener(d->listener);
    }
    if (d->event_fd >= 0) {
        close(d->event_fd);
    }
    d->participant = d->domain = 0;
    d->rd_cones = d->wr_map = d->wr_updates = d->wr_pose = d->wr_status = 0;
    d->waitset = d->readcond = d->guard = 0;
    d->listener = NULL;
    d->event_fd = -1;
    d->open = false;
}

/* ---- input -------------------------------------------------------------------------------------- */

cs_dds_take_t cs_dds_take_cones(cs_dds_t *d, cs_time_us_t now_us, cs_frame_t *out_frame, cs_cone_obs_t *buf,
                                uint32_t cap) {
    if (d == NULL || !d->open || out_frame == NULL || buf == NULL || cap == 0 || cap > CS_DDS_MAX_CONES_IN) {
        return CS_DDS_ERROR;
    }
    /* Dispose/unregister notifications carry no data: skip a bounded number of them. */
    for (int attempt = 0; attempt < 8; attempt++) {
        struct ddsi_serdata *sd = NULL;
        dds_sample_info_t si;
        dds_return_t n = dds_takecdr(d->rd_cones, &sd, 1, &si, DDS_ANY_STATE);
        if (n < 0) {
            d->counters.take_errors++;
            return CS_DDS_ERROR;
        }
        if (n == 0) {
            return CS_DDS_NONE;
        }
        if (!si.valid_data) {
            ddsi_serdata_unref(sd);
            d->counters.no_data++;
            continue;
        }
        d->counters.samples++;
        cs_dds_reject_t why;
        const uint32_t size = ddsi_serdata_size(sd);
        if (size <= sizeof d->cdr) {
            ddsi_serdata_to_ser(sd, 0, size, d->cdr);
            const cs_dds_limits_t lim = {d->expected_frame_id, d->max_range_m, d->max_age_us, d->max_future_us};
            why = cs_dds_decode_cones(d->cdr, size, &lim, now_us, out_frame, buf, cap);
        } else {
            /* Larger than any sample we could accept: too many cones, or a frame_id longer than the
             * longest we compare. The header says which; nothing past it is read. */
            why = CS_DDS_REJECT_CAPACITY;
            if (d->expected_frame_id[0] != 0 && size >= 16) {
                ddsi_serdata_to_ser(sd, 0, 16, d->cdr);
                const bool le = (d->cdr[1] & 1u) != 0;
                const uint8_t *b = d->cdr + 12;
                const uint32_t id_len = le ? (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 |
                                                 (uint32_t)b[3] << 24
                                           : (uint32_t)b[3] | (uint32_t)b[2] << 8 | (uint32_t)b[1] << 16 |
                                                 (uint32_t)b[0] << 24;
                if (id_len > CS_DDS_FRAME_ID_MAX + 1u) {
                    why = CS_DDS_REJECT_FRAME_ID;
                }
            }
        }
        ddsi_serdata_unref(sd);
        d->last_reject = why;
        if (why != CS_DDS_REJECT_NONE) {
            d->counters.rejected[why]++;
            return CS_DDS_REJECTED;
        }
        d->counters.accepted++;
        d->counters.cones_accepted += out_frame->n_cones;
        return CS_DDS_FRAME;
    }
    return CS_DDS_NONE;
}

cs_dds_reject_t cs_dds_last_reject(const cs_dds_t *d) {
    return d->last_reject;
}

const cs_dds_counters_t *cs_dds_counters(const cs_dds_t *d) {
    return &d->counters;
}

int cs_dds_fd(const cs_dds_t *d) {
    return d->event_fd;
}

void cs_dds_drain_fd(cs_dds_t *d) {
    uint64_t v;
    if (d->event_fd >= 0) {
        ssize_t r = read(d->event_fd, &v, sizeof v); /* EAGAIN when already drained */
        (void)r;
    }
}

int cs_dds_wait(cs_dds_t *d, int64_t timeout_us) {
    if (d == NULL || !d->open) {
        return -1;
    }
    dds_attach_t xs[2];
    dds_return_t n = dds_waitset_wait(d->waitset, xs, 2, timeout_us <= 0 ? 0 : DDS_USECS(timeout_us));
    if (n < 0) {
        return -1;
    }
    int bits = 0;
    for (dds_return_t i = 0; i < n && i < 2; i++) {
        bits |= (int)xs[i];
    }
    if (bits & CS_DDS_WAIT_WOKEN) {
        (void)dds_set_guardcondition(d->guard, false);
    }
    return bits;
}

void cs_dds_wake(cs_dds_t *d) {
    if (d != NULL && d->guard > 0) {
        (void)dds_set_guardcondition(d->guard, true);
    }
}

/* ---- output ------------------------------------------------------------------------------------- */

static void set_stamp(builtin_interfaces_msg_dds__Time_ *t, cs_time_us_t stamp_us) {
    cs_dds_us_to_stamp(stamp_us, &t->sec, &t->nanosec);
}

static cs_status_t write_msg(cs_dds_t *d, dds_entity_t wr, const void *msg, uint64_t *published) {
    if (dds_write(wr, msg) != DDS_RETCODE_OK) {
        d->counters.writes_failed++;
        return CS_E_STATE;
    }
    (*published)++;
    return CS_OK;
}

static uint32_t tag_seq(cs_tag_t tag) {
    switch (tag) {
    case CS_TAG_BLUE: return 0;
    case CS_TAG_YELLOW: return 1;
    case CS_TAG_ORANGE: return 2;
    case CS_TAG_BIG_ORANGE: return 3;
    case CS_TAG_UNKNOWN:
    case CS_TAG_COUNT: break;
    }
    return 4;
}

cs_status_t cs_dds_publish_landmarks(cs_dds_t *d, const cs_landmark_t *lms, uint32_t n, cs_time_us_t stamp_us) {
    if (d == NULL || !d->open || (lms == NULL && n > 0)) {
        return CS_E_ARG;
    }
    if (n > CS_DDS_MAP_CAP) {
        d->counters.map_truncated += n - CS_DDS_MAP_CAP;
        n = CS_DDS_MAP_CAP;
    }
    uint32_t count[5] = {0}, start[5], fill[5];
    for (uint32_t i = 0; i < n; i++) {
        count[tag_seq(lms[i].tag)]++;
    }
    uint32_t off = 0;
    for (int s = 0; s < 5; s++) {
        start[s] = fill[s] = off;
        off += count[s];
    }
    for (uint32_t i = 0; i < n; i++) {
        const cs_landmark_t *lm = &lms[i];
        eufs_msgs_msg_dds__ConeWithCovariance_ *c = &d->map_cones[fill[tag_seq(lm->tag)]++];
        c->point.x = lm->x_m;
        c->point.y = lm->y_m;
        c->point.z = 0.0;
        c->covariance[0] = lm->cov_xx_m2;
        c->covariance[1] = lm->cov_xy_m2;
        c->covariance[2] = lm->cov_xy_m2;
        c->covariance[3] = lm->cov_yy_m2;
    }
    dds_sequence_eufs_msgs_msg_dds__ConeWithCovariance_ *seqs[5] = {&d->map_msg.blue_cones, &d->map_msg.yellow_cones,
                                                                    &d->map_msg.orange_cones,
                                                                    &d->map_msg.big_orange_cones,
                                                                    &d->map_msg.unknown_color_cones};
    for (int s = 0; s < 5; s++) {
        seqs[s]->_buffer = d->map_cones + start[s];
        seqs[s]->_length = seqs[s]->_maximum = count[s];
        seqs[s]->_release = false;
    }
    set_stamp(&d->map_msg.header.stamp, stamp_us);
    return write_msg(d, d->wr_map, &d->map_msg, &d->counters.maps_published);
}

cs_status_t cs_dds_publish_map(cs_dds_t *d, const cs_slam_t *slam, cs_time_us_t stamp_us) {
    if (d == NULL || !d->open || slam == NULL) {
        return CS_E_ARG;
    }
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    uint32_t n = 0;
    while (cs_slam_map_next(slam, &it, &lm)) {
        if (n < CS_DDS_MAP_CAP) {
            d->map_stage[n++] = lm;
        } else {
            d->counters.map_truncated++;
        }
    }
    return cs_dds_publish_landmarks(d, d->map_stage, n, stamp_us);
}

cs_status_t cs_dds_publish_updates(cs_dds_t *d, const cs_map_change_t *changes, uint32_t n, cs_time_us_t stamp_us) {
    if (d == NULL || !d->open || (changes == NULL && n > 0)) {
        return CS_E_ARG;
    }
    cs_status_t st = CS_OK;
    set_stamp(&d->updates_msg.header.stamp, stamp_us);
    for (uint32_t first = 0; first < n; first += CS_DDS_MAX_UPDATES) {
        const uint32_t m = n - first < CS_DDS_MAX_UPDATES ? n - first : CS_DDS_MAX_UPDATES;
        for (uint32_t i = 0; i < m; i++) {
            const cs_map_change_t *ch = &changes[first + i];
            coneslam_msgs_msg_dds__ConeUpdate_ *u = &d->updates[i];
            u->id = ch->landmark.id;
            u->x = ch->landmark.x_m;
            u->y = ch->landmark.y_m;
            u->tag = (uint8_t)((unsigned)ch->landmark.tag < CS_TAG_COUNT ? ch->landmark.tag : CS_TAG_UNKNOWN);
            u->flag = ch->kind == CS_CHANGE_NEW       ? coneslam_msgs_msg_ConeUpdate_Constants_NEW
                      : ch->kind == CS_CHANGE_UPDATED ? coneslam_msgs_msg_ConeUpdate_Constants_UPDATED
                                                      : coneslam_msgs_msg_ConeUpdate_Constants_REMOVED;
            u->covariance[0] = ch->landmark.cov_xx_m2;
            u->covariance[1] = ch->landmark.cov_xy_m2;
            u->covariance[2] = ch->landmark.cov_xy_m2;
            u->covariance[3] = ch->landmark.cov_yy_m2;
        }
        d->updates_msg.updates._length = d->updates_msg.updates._maximum = m;
        if (write_msg(d, d->wr_updates, &d->updates_msg, &d->counters.updates_published) != CS_OK) {
            st = CS_E_STATE;
        }
    }
    return st;
}

cs_status_t cs_dds_publish_pose(cs_dds_t *d, const cs_pose_estimate_t *e, const cs_dds_twist_t *twist) {
    if (d == NULL || !d->open || e == NULL) {
        return CS_E_ARG;
    }
    nav_msgs_msg_dds__Odometry_ *m = &d->pose_msg;
    set_stamp(&m->header.stamp, e->stamp_us);
    m->pose.pose.position.x = e->pose.x_m;
    m->pose.pose.position.y = e->pose.y_m;
    m->pose.pose.position.z = 0.0;
    m->pose.pose.orientation.x = 0.0;
    m->pose.pose.orientation.y = 0.0;
    m->pose.pose.orientation.z = sin(0.5 * e->pose.yaw_rad);
    m->pose.pose.orientation.w = cos(0.5 * e->pose.yaw_rad);
    /* (x, y, yaw) -> rows/columns (0, 1, 5) of the 6x6 over (x, y, z, roll, pitch, yaw). */
    static const int k_idx[3] = {0, 1, 5};
    memset(m->pose.covariance, 0, sizeof m->pose.covariance);
    /* Symmetrised on the way out: the core's 3x3 can differ from its transpose in the last bit
     * (FastSLAM's weighted sum computes w*d[a]*d[b] and w*d[b]*d[a] separately), and consumers check. */
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            m->pose.covariance[k_idx[i] * 6 + k_idx[j]] = i == j ? e->cov[i][i] : 0.5 * (e->cov[i][j] + e->cov[j][i]);
        }
    }
    /* A car standing at its start pose is exactly where the map says (its variance is 0), but
     * consumers invert this matrix: floor the diagonal at (1 mm)^2 and (1 mrad)^2. */
    for (int i = 0; i < 3; i++) {
        double *v = &m->pose.covariance[k_idx[i] * 6 + k_idx[i]];
        if (!(*v >= 1e-6)) {
            *v = 1e-6;
        }
    }
    memset(&m->twist, 0, sizeof m->twist);
    if (twist != NULL) {
        m->twist.twist.linear.x = twist->speed_mps;
        m->twist.twist.angular.z = twist->yaw_rate_radps;
        m->twist.covariance[0] = twist->speed_var_m2ps2;
        m->twist.covariance[35] = twist->yaw_rate_var_rad2ps2;
    } else {
        for (size_t i = 0; i < 6; i++) {
            m->twist.covariance[i * 7] = CS_DDS_UNKNOWN_VAR; /* the diagonal of the 6x6 */
        }
    }
    return write_msg(d, d->wr_pose, m, &d->counters.poses_published);
}

void cs_dds_status_fill(cs_dds_status_t *st, const cs_slam_t *slam, const cs_dds_counters_t *dds) {
    if (st == NULL) {
        return;
    }
    if (slam != NULL) {
        const cs_counters_t *c = cs_slam_counters(slam);
        st->cones_in_map = cs_slam_map_count(slam);
        st->effective_particles = cs_slam_neff(slam);
        st->odom_rejected = c->odom_rejected_stale + c->odom_rejected_input;
        st->cones_frames_accepted = c->frames_accepted;
        st->cones_rejected_core = c->frames_rejected_stale + c->frames_rejected_future + c->frames_rejected_no_odom;
        cs_backend_status_t b;
        if (cs_slam_backend_status(slam, &b) == CS_OK) {
            st->lap = b.closures_accepted; /* laps the back-end closed: it accepts one closure per run */
            st->backend_mode = b.mode;
            st->closures_accepted = b.closures_accepted;
            st->closures_rejected = b.closures_rejected;
            st->closure_stamp_us = b.closure_stamp_us;
            st->closure_matches = b.closure_matches;
            st->closure_shift_m = b.closure_shift_m;
            st->closure_rot_rad = b.closure_rot_rad;
            st->closure_rms_m = b.closure_rms_m;
            st->adoptions = b.adoptions;
            st->adopted_stamp_us = b.adopted_stamp_us;
        }
    }
    if (dds != NULL) {
        st->cones_samples = dds->samples;
        st->cones_rejected_malformed = dds->rejected[CS_DDS_REJECT_MALFORMED];
        st->cones_rejected_nonfinite = dds->rejected[CS_DDS_REJECT_NONFINITE];
        st->cones_rejected_range = dds->rejected[CS_DDS_REJECT_RANGE];
        st->cones_rejected_capacity = dds->rejected[CS_DDS_REJECT_CAPACITY];
        st->cones_rejected_frame_id = dds->rejected[CS_DDS_REJECT_FRAME_ID];
        st->cones_rejected_too_old = dds->rejected[CS_DDS_REJECT_TOO_OLD];
        st->cones_rejected_future = dds->rejected[CS_DDS_REJECT_FUTURE];
        if (slam == NULL) {
            st->cones_frames_accepted = dds->accepted;
        }
    }
}

cs_status_t cs_dds_publish_status(cs_dds_t *d, const cs_dds_status_t *s) {
    if (d == NULL || !d->open || s == NULL) {
        return CS_E_ARG;
    }
    coneslam_msgs_msg_dds__Status_ *m = &d->status_msg;
    set_stamp(&m->header.stamp, s->stamp_us);
    m->mode = (uint8_t)s->mode;
    const char *algo = s->algorithm != NULL ? s->algorithm : "";
    size_t an = strlen(algo);
    if (an >= sizeof d->algorithm) {
        an = sizeof d->algorithm - 1;
    }
    memcpy(d->algorithm, algo, an);
    d->algorithm[an] = 0;
    m->lap = s->lap;
    m->cones_in_map = s->cones_in_map;
    m->effective_particles = s->effective_particles;
    m->latency_count = s->latency_count;
    m->latency_median_us = s->latency_median_us;
    m->latency_p99_us = s->latency_p99_us;
    m->latency_max_us = s->latency_max_us;
    m->loop_slips = s->loop_slips;
    m->loop_max_cycle_us = s->loop_max_cycle_us;
    m->can_frames = s->can_frames;
    m->can_odom_samples = s->can_odom_samples;
    m->can_ignored_id = s->can_ignored_id;
    m->can_rejected_length = s->can_rejected_length;
    m->can_rejected_range = s->can_rejected_range;
    m->can_rejected_unpack = s->can_rejected_unpack;
    m->odom_rejected = s->odom_rejected;
    m->cones_samples = s->cones_samples;
    m->cones_frames_accepted = s->cones_frames_accepted;
    m->cones_rejected_malformed = s->cones_rejected_malformed;
    m->cones_rejected_nonfinite = s->cones_rejected_nonfinite;
    m->cones_rejected_range = s->cones_rejected_range;
    m->cones_rejected_capacity = s->cones_rejected_capacity;
    m->cones_rejected_frame_id = s->cones_rejected_frame_id;
    m->cones_rejected_too_old = s->cones_rejected_too_old;
    m->cones_rejected_future = s->cones_rejected_future;
    m->cones_rejected_core = s->cones_rejected_core;
    m->faults = s->faults;
    m->backend_mode = (uint8_t)s->backend_mode;
    m->closures_accepted = s->closures_accepted;
    m->closures_rejected = s->closures_rejected;
    m->closure_stamp_us = s->closure_stamp_us;
    m->closure_matches = s->closure_matches;
    m->closure_shift_m = s->closure_shift_m;
    m->closure_rot_rad = s->closure_rot_rad;
    m->closure_rms_m = s->closure_rms_m;
    m->adoptions = s->adoptions;
    m->adopted_stamp_us = s->adopted_stamp_us;
    return write_msg(d, d->wr_status, m, &d->counters.statuses_published);
}
