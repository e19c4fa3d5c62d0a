#define _GNU_SOURCE
#include "cs_checkpoint.h"

#include <errno.h>
#include <sched.h>
#include <stdio.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#include "cs_latency.h"
#include "cs_outputs.h"

#define WRITER_NICE 10 /* below the loop and the DDS threads: the file can wait, the loop cannot */

static void *writer_main(void *arg) {
    cs_checkpoint_t *c = arg;
    /* Linux: setpriority on a thread id sets that thread's nice value. */
    (void)setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), WRITER_NICE);
    pthread_mutex_lock(&c->mu);
    for (;;) {
        int k = c->state[0] == CS_CKPT_SLOT_READY ? 0 : c->state[1] == CS_CKPT_SLOT_READY ? 1 : -1;
        if (k < 0) {
            if (c->stop) {
                break;
            }
            pthread_cond_wait(&c->cv, &c->mu);
            continue;
        }
        c->state[k] = CS_CKPT_SLOT_WRITING;
        pthread_mutex_unlock(&c->mu);

        uint64_t t0 = cs_monotonic_ns();
        size_t n = cs_mapfile_write(&c->slot[k], c->text, sizeof c->text);
        uint64_t t1 = cs_monotonic_ns();
        char err[256] = "";
        bool ok = n > 0;
        if (!ok) {
            snprintf(err, sizeof err, "checkpoint: serialisation failed (buffer)");
        } else {
            ok = cs_mapfile_write_atomic(c->path, c->text, n, err, sizeof err);
        }
        uint64_t t2 = cs_monotonic_ns();

        pthread_mutex_lock(&c->mu);
        cs_checkpoint_stats_t *s = &c->stats;
        if (t1 - t0 > s->max_format_ns) s->max_format_ns = t1 - t0;
        if (t2 - t1 > s->max_write_ns) s->max_write_ns = t2 - t1;
        if (ok) {
            s->written++;
            s->last_stamp_us = c->slot[k].stamp_us;
            s->last_bytes = n;
        } else {
            s->failed++;
            snprintf(s->last_error, sizeof s->last_error, "%s", err);
        }
        s->last_failed = !ok;
        c->state[k] = CS_CKPT_SLOT_FREE;
    }
    pthread_mutex_unlock(&c->mu);
    return NULL;
}

bool cs_checkpoint_open(cs_checkpoint_t *c, const char *dir, double period_s, char *err, size_t err_len) {
    memset(c, 0, offsetof(cs_checkpoint_t, slot));
    if (!(period_s > 0.0 && period_s <= 86400.0)) {
        snprintf(err, err_len, "checkpoint period %g s: expected (0, 86400]", period_s);
        return false;
    }
    if (snprintf(c->path, sizeof c->path, "%s/%s", dir, CS_CHECKPOINT_NAME) >= (int)sizeof c->path - 16) {
        snprintf(err, err_len, "checkpoint directory: path too long");
        return false;
    }
    if (!cs_mkdir_p(dir)) {
        snprintf(err, err_len, "checkpoint directory %s: cannot create: %s", dir, strerror(errno));
        return false;
    }
    c->period_us = (int64_t)(period_s * 1e6);
    pthread_mutex_init(&c->mu, NULL);
    pthread_cond_init(&c->cv, NULL);
    /* Explicitly SCHED_OTHER: a thread inherits its creator's policy, and the loop may be SCHED_FIFO. */
    pthread_attr_t attr;
    pthread_attr_init(&attr);
    pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
    pthread_attr_setschedpolicy(&attr, SCHED_OTHER);
    struct sched_param sp = {.sched_priority = 0};
    pthread_attr_setschedparam(&attr, &sp);
    int rc = pthread_create(&c->thread, &attr, writer_main, c);
    pthread_attr_destroy(&attr);
    if (rc != 0) {
        snprintf(err, err_len, "checkpoint writer thread: %s", strerror(rc));
        pthread_cond_destroy(&c->cv);
        pthread_mutex_destroy(&c->mu);
        return false;
    }
    c->open = true;
    return true;
}

bool cs_checkpoint_frame(cs_checkpoint_t *c, const cs_slam_t *slam, cs_time_us_t stamp_us) {
    if (!c->open) {
        return false;
    }
    bool due = false;
    cs_backend_status_t b;
    if (cs_slam_backend_status(slam, &b) == CS_OK) {
        if (c->have_be && (b.closures_accepted != c->closures || b.adoptions != c->adoptions)) {
            due = true;
        }
        c->have_be = true;
        c->closures = b.closures_accepted;
        c->adoptions = b.adoptions;
    }
    if (!c->have_next) {
        c->have_next = true;
        c->next_us = stamp_us + c->period_us;
    } else if (stamp_us >= c->next_us) {
        due = true;
    }
    if (!due) {
        return false;
    }
    /* Periodic ones stay on the grid of the first frame's stamp (deterministic in replay); a stamp that
     * jumped ahead skips the missed ones. */
    if (c->next_us <= stamp_us) {
        c->next_us += ((stamp_us - c->next_us) / c->period_us + 1) * c->period_us;
    }
    pthread_mutex_lock(&c->mu);
    int k = c->state[0] == CS_CKPT_SLOT_FREE ? 0 : c->state[1] == CS_CKPT_SLOT_FREE ? 1 : -1;
    if (k < 0) {
        /* One is being written, the other waits: replace the waiting one. */
        k = c->state[0] == CS_CKPT_SLOT_READY ? 0 : c->state[1] == CS_CKPT_SLOT_READY ? 1 : -1;
        if (k >= 0) {
            c->stats.superseded++;
        }
    }
    if (k < 0) {
        pthread_mutex_unlock(&c->mu); /* cannot happen with two slots and one writer; never wait */
        return false;
    }
    c->state[k] = CS_CKPT_SLOT_FILLING;
    pthread_mutex_unlock(&c->mu);

    uint64_t t0 = cs_monotonic_ns();
    cs_mapfile_from_slam(slam, CS_MAPFILE_KIND_CHECKPOINT, stamp_us, &c->slot[k]);
    uint64_t dt = cs_monotonic_ns() - t0;

    pthread_mutex_lock(&c->mu);
    int other = 1 - k;
    if (c->state[other] == CS_CKPT_SLOT_READY) {
        c->state[other] = CS_CKPT_SLOT_FREE;
        c->stats.superseded++;
    }
    c->state[k] = CS_CKPT_SLOT_READY;
    c->stats.snapshots++;
    c->stats.sum_snapshot_ns += dt;
    if (dt > c->stats.max_snapshot_ns) {
        c->stats.max_snapshot_ns = dt;
    }
    pthread_cond_signal(&c->cv);
    pthread_mutex_unlock(&c->mu);
    return true;
}

void cs_checkpoint_stats(cs_checkpoint_t *c, cs_checkpoint_stats_t *out) {
    if (!c->open) {
        *out = c->stats; /* closed (the thread is gone) or never opened (zeros) */
        return;
    }
    pthread_mutex_lock(&c->mu);
    *out = c->stats;
    pthread_mutex_unlock(&c->mu);
}

void cs_checkpoint_close(cs_checkpoint_t *c) {
    if (!c->open) {
        return;
    }
    pthread_mutex_lock(&c->mu);
    c->stop = true;
    pthread_cond_signal(&c->cv);
    pthread_mutex_unlock(&c->mu);
    pthread_join(c->thread, NULL);
    pthread_cond_destroy(&c->cv);
    pthread_mutex_destroy(&c->mu);
    c->open = false;
}

cs_resume_t cs_checkpoint_read(const char *path, bool set_aside, char *buf, size_t cap, cs_mapfile_t *out, char *msg,
                               size_t msg_len) {
    struct stat st;
    if (stat(path, &st) != 0 && errno == ENOENT) {
        snprintf(msg, msg_len, "%s: no such file", path);
        return CS_RESUME_NONE;
    }
    cs_mapfile_error_t e;
    if (cs_mapfile_read_file(path, buf, cap, false, 0.0, out, &e) == CS_MAPFILE_OK) {
        snprintf(msg, msg_len, "%s: %s of %u cones at stamp %lld us", path, cs_mapfile_kind_name(out->kind),
                 out->n_cones, (long long)out->stamp_us);
        return CS_RESUME_OK;
    }
    if (!set_aside) {
        snprintf(msg, msg_len, "%s: unusable (%s): %s", path, cs_mapfile_status_str(e.status), e.msg);
        return CS_RESUME_BAD;
    }
    char aside[4200];
    for (int n = 1; n <= 999; n++) {
        snprintf(aside, sizeof aside, "%s.bad-%d", path, n);
        if (access(aside, F_OK) != 0) {
            break;
        }
    }
    if (rename(path, aside) == 0) {
        snprintf(msg, msg_len, "%s: unusable (%s): %s; set aside as %s", path, cs_mapfile_status_str(e.status), e.msg,
                 aside);
    } else {
        snprintf(msg, msg_len, "%s: unusable (%s): %s; could not set it aside: %s", path,
                 cs_mapfile_status_str(e.status), e.msg, strerror(errno));
    }
    return CS_RESUME_BAD;
}

cs_known_map_t cs_resume_known_map(const cs_mapfile_t *m, cs_pose_t hint, const cs_resume_rules_t *rules,
                                   bool keep_mapping, bool resume) {
    const double pi = 3.14159265358979323846;
    double radius = rules->hint_radius_m < 0.0 ? -1.0 : rules->hint_radius_m;
    double yaw = rules->hint_yaw_rad < pi ? rules->hint_yaw_rad : pi;
    if (resume && !m->have_pose) {
        radius = -1.0; /* a checkpoint without a pose: anywhere, any heading */
        yaw = pi;
    }
    cs_known_map_t k = cs_mapfile_known_map(m, hint, radius, yaw, keep_mapping);
    if (resume && m->have_pose && m->stamp_us > 0) {
        k.hint_stamp_us = m->stamp_us;
        k.hint_max_speed_mps = rules->max_speed_mps;
        k.hint_max_accel_mps2 = rules->max_accel_mps2;
        k.hint_max_yaw_rate_radps = rules->max_yaw_rate_radps;
        k.hint_max_yaw_accel_radps2 = rules->max_yaw_accel_radps2;
    }
    return k;
}

cs_status_t cs_persist_load_map(cs_slam_t *slam, const cs_known_map_t *map) {
#ifdef CS_NO_LOAD_MAP
    (void)slam;
    (void)map;
    return CS_E_STATE;
#else
    return cs_slam_load_map(slam, map);
#endif
}

bool cs_persist_save_map(const char *path, const cs_slam_t *slam, cs_time_us_t stamp_us, uint32_t *n_cones,
                         size_t *n_bytes, char *err, size_t err_len) {
    static cs_mapfile_t m;
    static char text[CS_MAPFILE_MAX_BYTES];
    cs_mapfile_from_slam(slam, CS_MAPFILE_KIND_MAP, stamp_us, &m);
    size_t n = cs_mapfile_write(&m, text, sizeof text);
    if (n == 0) {
        snprintf(err, err_len, "%s: serialisation failed", path);
        return false;
    }
    if (!cs_mapfile_write_atomic(path, text, n, err, err_len)) {
        return false;
    }
    *n_cones = m.n_cones;
    *n_bytes = n;
    return true;
}
