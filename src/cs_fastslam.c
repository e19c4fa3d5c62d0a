/*
 * FastSLAM 2.0 (Montemerlo et al. 2003) over landmark slots shared by all particles.
 *
 * Memory: each particle's map is an array of copy-on-write blocks of CS_LM_BLOCK landmarks from one
 * pool; resampling copies block references, not landmarks, so its cost does not grow with the map.
 * A slot is one landmark id across the filter: particles that found a landmark from the same
 * observation share its slot, which keeps ids stable across resampling. Slots no particle holds are
 * reclaimed a few per frame.
 */
#include <math.h>
#include <string.h>

#include "cs_assert.h"
#include "cs_assoc.h"
#include "cs_filter.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_motion.h"
#include "cs_rng.h"

#define CS_GC_PER_FRAME 8u
#define LOG_2PI 1.8378770664093454836 /* log(2 pi): a literal, so no libm and the same bits everywhere */
#define CS_SLOT_FAILED (CS_SLOT_NONE - 1u)

static cs_particle_t *live(cs_fastslam_t *fs) {
    return fs->parts[fs->cur];
}

static const cs_particle_t *live_c(const cs_fastslam_t *fs) {
    return fs->parts[fs->cur];
}

static uint32_t pool_alloc(cs_fastslam_t *fs) {
    if (fs->n_pool_free == 0) {
        return CS_SLOT_NONE;
    }
    uint32_t b = fs->pool_free[--fs->n_pool_free];
    CS_ASSERT(b < CS_BLOCK_POOL && fs->refcount[b] == 0); /* a free block is referenced by no particle */
    fs->refcount[b] = 1;
    return b;
}

static void block_release(cs_fastslam_t *fs, uint32_t b) {
    if (b == CS_SLOT_NONE) {
        return;
    }
    CS_ASSERT(fs->refcount[b] > 0); /* released once per reference taken */
    if (--fs->refcount[b] == 0) {
        CS_ASSERT(fs->n_pool_free < CS_BLOCK_POOL);
        fs->pool_free[fs->n_pool_free++] = b;
    }
}

static const cs_lm_t *lm_get(const cs_fastslam_t *fs, const cs_particle_t *pt, uint32_t slot) {
    uint32_t b = pt->block[slot / CS_LM_BLOCK];
    if (b == CS_SLOT_NONE) {
        return NULL;
    }
    const cs_lm_t *lm = &fs->pool[b].lm[slot % CS_LM_BLOCK];
    return (lm->flags & CS_LM_ACTIVE) ? lm : NULL;
}

/* Writable landmark of a particle: clones a shared block first (copy-on-write). */
static cs_lm_t *lm_write(cs_fastslam_t *fs, cs_particle_t *pt, uint32_t slot) {
    uint32_t bi = slot / CS_LM_BLOCK;
    uint32_t b = pt->block[bi];
    if (b == CS_SLOT_NONE) {
        uint32_t nb = pool_alloc(fs);
        if (nb == CS_SLOT_NONE) {
            return NULL;
        }
        memset(&fs->pool[nb], 0, sizeof fs->pool[nb]);
        pt->block[bi] = nb;
        b = nb;
    } else if (fs->refcount[b] > 1) {
        uint32_t nb = pool_alloc(fs);
        if (nb == CS_SLOT_NONE) {
            return NULL;
        }
        fs->pool[nb] = fs->pool[b];
        fs->refcount[b]--;
        pt->block[bi] = nb;
        b = nb;
    }
    return &fs->pool[b].lm[slot % CS_LM_BLOCK];
}

static uint32_t slot_alloc(cs_fastslam_t *fs) {
    cs_slots_t *sl = &fs->slots;
    if (sl->n_free == 0) {
        return CS_SLOT_NONE;
    }
    uint32_t s = sl->free_stack[--sl->n_free];
    sl->used[s] = 1;
    sl->n_used++;
    if (s / CS_LM_BLOCK + 1 > fs->hi_block) {
        fs->hi_block = s / CS_LM_BLOCK + 1;
    }
    return s;
}

static bool slot_held(const cs_fastslam_t *fs, uint32_t slot) {
    const cs_particle_t *pt = live_c(fs);
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        if (lm_get(fs, &pt[i], slot) != NULL) {
            return true;
        }
    }
    return false;
}

static void slot_free(cs_slam_t *slam, uint32_t slot) {
    cs_fastslam_t *fs = &slam->u.fs;
    cs_slots_t *sl = &fs->slots;
    cs_grid_remove(&fs->grid, slot);
    sl->used[slot] = 0;
    sl->gen[slot]++;
    sl->n_used--;
    sl->free_stack[sl->n_free++] = slot;
    slam->counters.landmarks_removed++;
}

static void gc_enqueue(cs_fastslam_t *fs, uint32_t slot) {
    cs_slots_t *sl = &fs->slots;
    if (!sl->gc_queued[slot] && sl->gc_n < CS_MAX_LANDMARKS) {
        sl->gc_queued[slot] = 1;
        sl->gc_queue[sl->gc_n++] = slot;
    }
}

/* Bounded reclamation: the queue of slots some particle dropped, then a sweep that finds slots
 * whose holders all died in resampling. */
static void gc_step(cs_slam_t *slam) {
    cs_fastslam_t *fs = &slam->u.fs;
    cs_slots_t *sl = &fs->slots;
    for (uint32_t k = 0; k < CS_GC_PER_FRAME && sl->gc_n > 0; k++) {
        uint32_t s = sl->gc_queue[--sl->gc_n];
        sl->gc_queued[s] = 0;
        if (sl->used[s] && !slot_held(fs, s)) {
            slot_free(slam, s);
        }
    }
    for (uint32_t k = 0; k < CS_GC_PER_FRAME; k++) {
        uint32_t s = sl->sweep_cursor;
        sl->sweep_cursor = (s + 1) % CS_MAX_LANDMARKS;
        if (sl->used[s] && !sl->gc_queued[s] && !slot_held(fs, s)) {
            slot_free(slam, s);
        }
    }
}

void cs_fs_init(cs_slam_t *slam, cs_pose_t start) {
    cs_fastslam_t *fs = &slam->u.fs;
    fs->n_particles = slam->params.n_particles;
    fs->cur = 0;
    fs->best = 0;
    fs->neff = (double)fs->n_particles;
    fs->hi_block = 0;
    fs->mark_counter = 0;
    fs->pred_counter = 0;
    for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
        fs->hit_mark[i] = 0;
        fs->pred_mark[i] = 0;
    }
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        for (int a = 0; a < 2; a++) {
            cs_particle_t *pt = &fs->parts[a][i];
            pt->pose = start;
            pt->log_w = 0.0;
            for (uint32_t b = 0; b < CS_BLOCKS_PER_MAP; b++) {
                pt->block[b] = CS_SLOT_NONE;
            }
        }
    }
    /* Pool blocks pop in ascending order. */
    fs->n_pool_free = CS_BLOCK_POOL;
    for (uint32_t i = 0; i < CS_BLOCK_POOL; i++) {
        fs->pool_free[i] = CS_BLOCK_POOL - 1u - i;
        fs->refcount[i] = 0;
    }
    cs_slots_t *sl = &fs->slots;
    sl->n_free = CS_MAX_LANDMARKS;
    sl->gc_n = 0;
    sl->sweep_cursor = 0;
    sl->n_used = 0;
    for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
        sl->free_stack[i] = CS_MAX_LANDMARKS - 1u - i;
        sl->gen[i] = 0;
        sl->used[i] = 0;
        sl->gc_queued[i] = 0;
    }
    cs_grid_init(&fs->grid, slam->params.grid_cell_m);
}

/* S = T Hx^T + Hm Pm Hm^T + R, with T = Hx Q (2x3) given: the innovation covariance of a landmark
 * seen from an uncertain pose (the hot loop of the filter: written out, symmetric by construction). */
static void innovation_cov_t(double t[2][3], double hx[2][3], double hm[2][2], const cs_lm_t *lm, double r[2][2],
                             double s[2][2]) {
    double u0x = hm[0][0] * lm->pxx_m2 + hm[0][1] * lm->pxy_m2, u0y = hm[0][0] * lm->pxy_m2 + hm[0][1] * lm->pyy_m2;
    double u1x = hm[1][0] * lm->pxx_m2 + hm[1][1] * lm->pxy_m2, u1y = hm[1][0] * lm->pxy_m2 + hm[1][1] * lm->pyy_m2;
    s[0][0] = r[0][0] + t[0][0] * hx[0][0] + t[0][1] * hx[0][1] + t[0][2] * hx[0][2] + u0x * hm[0][0] + u0y * hm[0][1];
    s[1][1] = r[1][1] + t[1][0] * hx[1][0] + t[1][1] * hx[1][1] + t[1][2] * hx[1][2] + u1x * hm[1][0] + u1y * hm[1][1];
    s[0][1] = s[1][0] = r[0][1] + t[0][0] * hx[1][0] + t[0][1] * hx[1][1] + t[0][2] * hx[1][2] + u0x * hm[1][0] +
                        u0y * hm[1][1];
}

/* S = Hx Q Hx^T + Hm Pm Hm^T + R. */
static void innovation_cov(double hx[2][3], double q[3][3], double hm[2][2], const cs_lm_t *lm, double r[2][2],
                           double s[2][2]) {
    double t[2][3]; /* written out: GCC -O2 kept these loops, and they ran once per prediction */
    t[0][0] = hx[0][0] * q[0][0] + hx[0][1] * q[1][0] + hx[0][2] * q[2][0];
    t[0][1] = hx[0][0] * q[0][1] + hx[0][1] * q[1][1] + hx[0][2] * q[2][1];
    t[0][2] = hx[0][0] * q[0][2] + hx[0][1] * q[1][2] + hx[0][2] * q[2][2];
    t[1][0] = hx[1][0] * q[0][0] + hx[1][1] * q[1][0] + hx[1][2] * q[2][0];
    t[1][1] = hx[1][0] * q[0][1] + hx[1][1] * q[1][1] + hx[1][2] * q[2][1];
    t[1][2] = hx[1][0] * q[0][2] + hx[1][1] * q[1][2] + hx[1][2] * q[2][2];
    innovation_cov_t(t, hx, hm, lm, r, s);
}

/* Draw from N(mu, sig) with a 3x3 Cholesky factor; a non-positive pivot contributes no noise. */
static cs_pose_t sample_pose(cs_rng_t *rng, const double mu[3], double sig[3][3]) {
    double l[3][3] = {{0}};
    for (int j = 0; j < 3; j++) {
        double d = sig[j][j];
        for (int k = 0; k < j; k++) {
            d -= l[j][k] * l[j][k];
        }
        if (!(d > 1e-300)) {
            continue; /* column stays zero */
        }
        l[j][j] = cs_sqrt(d);
        for (int i = j + 1; i < 3; i++) {
            double v = sig[i][j];
            for (int k = 0; k < j; k++) {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v / l[j][j];
        }
    }
    double n[3];
    for (int i = 0; i < 3; i++) {
        n[i] = cs_rng_gauss(rng);
    }
    cs_pose_t x;
    x.x_m = mu[0] + l[0][0] * n[0];
    x.y_m = mu[1] + l[1][0] * n[0] + l[1][1] * n[1];
    x.yaw_rad = cs_wrap_pi(mu[2] + l[2][0] * n[0] + l[2][1] * n[1] + l[2][2] * n[2]);
    return x;
}

/* FastSLAM 2.0 proposal: fold one associated observation into the pose Gaussian (mu, sig), and
 * return its log-likelihood under the proposal so far. Taken in turn, the observations' likelihoods
 * multiply to the frame's (Montemerlo et al.): each sees the pose as the earlier ones left it, so the
 * shared pose uncertainty is counted once, not once per cone.
 * sig is exactly symmetric (q is built so: cs_motion_covariance writes q[i][j] and q[j][i] from one
 * expression, tests/test_perf_symmetry.c holds it; every step below keeps it so), and S too, which the
 * arithmetic uses: Hx sig == (sig Hx^T)^T bit for bit (products commute), so it is formed once, and
 * S^-1 has one off-diagonal quotient. Each value is still the same expression as written out in full. */
static double refine_proposal(const cs_params_t *p, const cs_obs_t *o, const cs_lm_t *lm, double mu[3],
                              double sig[3][3]) {
    cs_pose_t m = {mu[0], mu[1], mu[2]};
    double zr, zb, hx[2][3], hm[2][2], r[2][2];
    if (!cs_obs_predict(&m, lm->mx_m, lm->my_m, &zr, &zb, hx, hm)) {
        return 0.0;
    }
    cs_obs_noise(p, o->range_m, r);
    double sht[3][2], t[2][3]; /* sig Hx^T and its transpose Hx sig */
    for (int i = 0; i < 3; i++) {
        sht[i][0] = sig[i][0] * hx[0][0] + sig[i][1] * hx[0][1] + sig[i][2] * hx[0][2];
        sht[i][1] = sig[i][0] * hx[1][0] + sig[i][1] * hx[1][1] + sig[i][2] * hx[1][2];
        t[0][i] = sht[i][0];
        t[1][i] = sht[i][1];
    }
    double s[2][2];
    /* Sx = Hx sig Hx^T + (Hm Pm Hm^T + R) */
    innovation_cov_t(t, hx, hm, lm, r, s);
    double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    if (!(det > 0.0)) {
        return 0.0;
    }
    double si01 = -s[0][1] / det; /* == -s[1][0] / det */
    double si[2][2] = {{s[1][1] / det, si01}, {si01, s[0][0] / det}};
    double k[3][2];
    for (int i = 0; i < 3; i++) {
        k[i][0] = sht[i][0] * si[0][0] + sht[i][1] * si[1][0];
        k[i][1] = sht[i][0] * si[0][1] + sht[i][1] * si[1][1];
    }
    double nu[2] = {o->range_m - zr, cs_wrap_pi(o->bearing_rad - zb)};
    double d2 = nu[0] * (si[0][0] * nu[0] + si[0][1] * nu[1]) + nu[1] * (si[1][0] * nu[0] + si[1][1] * nu[1]);
    for (int i = 0; i < 3; i++) {
        mu[i] += k[i][0] * nu[0] + k[i][1] * nu[1];
    }
    mu[2] = cs_wrap_pi(mu[2]);
    /* sig -= K S K^T == K (sig Hx^T)^T, symmetrised (each pair once: the sum commutes); diagonal
     * kept non-negative. */
    double ns[3][3];
    for (int i = 0; i < 3; i++) {
        ns[i][0] = sig[i][0] - (k[i][0] * sht[0][0] + k[i][1] * sht[0][1]);
        ns[i][1] = sig[i][1] - (k[i][0] * sht[1][0] + k[i][1] * sht[1][1]);
        ns[i][2] = sig[i][2] - (k[i][0] * sht[2][0] + k[i][1] * sht[2][1]);
    }
    for (int i = 0; i < 3; i++) {
        for (int j = i; j < 3; j++) {
            sig[i][j] = sig[j][i] = 0.5 * (ns[i][j] + ns[j][i]);
        }
        if (sig[i][i] < 0.0) {
            sig[i][i] = 0.0;
        }
    }
    return -0.5 * d2 - LOG_2PI - 0.5 * cs_log(det);
}

/* Whether a fixed (adopted) landmark lies within localise_clearance_m of detection k seen from x;
 * (s, c) are the sine and cosine of x's heading. */
static bool near_fixed(const cs_slam_t *slam, const cs_particle_t *pt, const cs_pose_t *x, double s, double c,
                       const cs_obs_t *o, uint32_t k) {
    const cs_fastslam_t *fs = &slam->u.fs;
    double r2 = slam->params.localise_clearance_m * slam->params.localise_clearance_m;
    double wx = x->x_m + c * o->x_m - s * o->y_m, wy = x->y_m + s * o->x_m + c * o->y_m;
    for (uint32_t i = 0; i < fs->n_cand[k]; i++) {
        const cs_lm_t *lm = lm_get(fs, pt, fs->cand[k][i]);
        if (lm != NULL && (lm->flags & CS_LM_FIXED)) {
            double dx = lm->mx_m - wx, dy = lm->my_m - wy;
            if (dx * dx + dy * dy < r2) {
                return true;
            }
        }
    }
    return false;
}

/* A new mark value for an array of per-slot marks (hit_mark, pred_mark): after 2^32 particle
 * updates the counter wraps, and every old mark is forgotten once. */
static uint32_t next_mark(uint32_t *counter, uint32_t *marks) {
    if (++*counter == 0) {
        for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
            marks[i] = 0;
        }
        *counter = 1;
    }
    return *counter;
}

/* One particle's frame: its pose moved by the motion (pred) with the motion's covariance (q), the
 * heading's sine and cosine, and the marks of this particle's update. */
typedef struct {
    cs_pose_t pred;
    double q[3][3];
    double sin_yaw, cos_yaw;
    uint32_t pred_mark;
} cs_fs_view_t;

/* The cached prediction of slot's landmark from this particle's predicted pose, made the first time
 * the particle meets it in this frame: range, bearing and innovation covariance. Its ok folds in
 * what cs_mahalanobis2 checks of S (det > 0 and finite, S00 > 0), which depends on S only. */
static uint32_t predict_once(cs_fastslam_t *fs, const cs_params_t *p, cs_fs_view_t *v, const cs_lm_t *lm, uint32_t slot,
                             double range_m, uint32_t *n_pred) {
    if (fs->pred_mark[slot] == v->pred_mark) {
        return fs->pred_idx[slot];
    }
    uint32_t ci = (*n_pred)++;
    fs->pred_mark[slot] = v->pred_mark;
    fs->pred_idx[slot] = (uint16_t)ci;
    double hx[2][3], hm[2][2], r[2][2];
    bool ok = cs_obs_predict(&v->pred, lm->mx_m, lm->my_m, &fs->pred[ci].zr_m, &fs->pred[ci].zb_rad, hx, hm);
    if (ok) {
        double(*s)[2] = fs->pred[ci].s;
        cs_obs_noise(p, range_m, r);
        innovation_cov(hx, v->q, hm, lm, r, s);
        double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        ok = det > 0.0 && s[0][0] > 0.0 && det - det == 0.0;
    }
    fs->pred[ci].ok = ok;
    return ci;
}

/* nu^T S^-1 nu, the same expression (and so the same bits) as cs_mahalanobis2, for an S that
 * predict_once found positive definite. False when the result is not finite. */
static bool gate_d2(double s[2][2], const double nu[2], double *d2) {
    double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    double v = (s[1][1] * nu[0] * nu[0] - (s[0][1] + s[1][0]) * nu[0] * nu[1] + s[0][0] * nu[1] * nu[1]) / det;
    *d2 = v;
    return v == v && v - v == 0.0;
}

/* Job 1, association at the predicted pose, with the motion's uncertainty in the gate: fills the
 * scratch's pairs, min_d2, assign and fate, and returns how many pairs there are. */
static uint32_t associate(cs_slam_t *slam, const cs_particle_t *pt, cs_fs_view_t *v, const cs_obs_t *obs,
                          uint32_t n_obs) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    cs_assoc_scratch_t *sc = &fs->scratch;
    /* A colour penalty only adds, so a pair already outside new_landmark_chi2 needs no colour. */
    bool tag_adds = p->assoc_tag_mismatch_d2 >= 0.0;
    uint32_t n_pairs = 0, n_pred = 0;
    for (uint32_t k = 0; k < n_obs; k++) {
        sc->min_d2[k] = HUGE_VAL;
        double wx = v->pred.x_m + v->cos_yaw * obs[k].x_m - v->sin_yaw * obs[k].y_m;
        double wy = v->pred.y_m + v->sin_yaw * obs[k].x_m + v->cos_yaw * obs[k].y_m;
        for (uint32_t c = 0; c < fs->n_cand[k]; c++) {
            uint32_t slot = fs->cand[k][c];
            const cs_lm_t *lm = lm_get(fs, pt, slot);
            if (lm == NULL) {
                continue;
            }
            /* The frame's candidate list is wide (it covers the spread of every particle); from this
             * particle's own pose a landmark this far is no rival: skip the full innovation. */
            double ex = lm->mx_m - wx, ey = lm->my_m - wy;
            if (ex * ex + ey * ey > fs->cand_r2_m2[k]) {
                continue;
            }
            uint32_t ci = predict_once(fs, p, v, lm, slot, obs[k].range_m, &n_pred);
            if (!fs->pred[ci].ok) {
                continue;
            }
            double(*s)[2] = fs->pred[ci].s;
            double nu[2] = {obs[k].range_m - fs->pred[ci].zr_m, cs_wrap_pi(obs[k].bearing_rad - fs->pred[ci].zb_rad)};
            double d2;
            if (!gate_d2(s, nu, &d2)) {
                continue;
            }
            if (d2 < sc->min_d2[k]) {
                sc->min_d2[k] = d2;
            }
            if (d2 >= p->new_landmark_chi2 && tag_adds) {
                continue;
            }
            /* Another colour still counts against founding a duplicate (tags swap), and may match
             * at a penalty. */
            d2 += cs_tag_compatible(obs[k].tag, cs_lm_tag(lm)) ? 0.0 : p->assoc_tag_mismatch_d2;
            if (d2 < p->new_landmark_chi2) {
                sc->pairs[n_pairs].obs = k;
                sc->pairs[n_pairs].slot = slot;
                sc->pairs[n_pairs].d2 = d2;
                sc->pairs[n_pairs].det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
                n_pairs++;
            }
        }
    }
    cs_assoc_solve(p, obs, sc->pairs, n_pairs, n_obs, sc->min_d2, sc->assign, sc->fate);
    return n_pairs;
}

/* Job 2, the importance weight and the proposal: (mu, sig) starts at the predicted pose and its
 * motion covariance and is refined by each matched observation in turn; returns the frame's log
 * weight from the same sequence. (Charging an unmatched detection its nearest candidate's
 * likelihood was tried: on randomised cars it made the pose worse, 1.2 -> 5.8 m RMSE on one run.) */
static double weigh(const cs_slam_t *slam, const cs_particle_t *pt, const cs_fs_view_t *v, const cs_obs_t *obs,
                    uint32_t n_obs, double mu[3], double sig[3][3]) {
    const cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    const cs_assoc_scratch_t *sc = &fs->scratch;
    double log_w = 0.0;
    mu[0] = v->pred.x_m;
    mu[1] = v->pred.y_m;
    mu[2] = v->pred.yaw_rad;
    memcpy(sig, v->q, sizeof v->q);
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] == CS_OBS_NEW) {
            log_w += p->new_landmark_log_weight;
        } else if (sc->fate[k] == CS_OBS_MATCHED) {
            const cs_lm_t *lm = lm_get(fs, pt, sc->assign[k]);
            if (lm != NULL) {
                log_w += refine_proposal(p, &obs[k], lm, mu, sig);
            }
        }
    }
    return log_w;
}

/* Job 4a: observation k founds a landmark in this particle, in the slot the first particle to found
 * it from this observation took (so particles agree on its id). */
static void found_landmark(cs_slam_t *slam, cs_particle_t *pt, const cs_pose_t *x, const cs_obs_t *o, uint32_t k,
                           uint32_t mark) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    uint32_t slot = fs->new_slot[k];
    if (slot == CS_SLOT_FAILED) {
        return;
    }
    double mx, my, cov[2][2];
    cs_lm_from_obs(p, x, o, &mx, &my, cov);
    if (slot == CS_SLOT_NONE) {
        slot = slot_alloc(fs);
        if (slot == CS_SLOT_NONE) {
            fs->new_slot[k] = CS_SLOT_FAILED;
            slam->counters.landmark_capacity_overflow++;
            return;
        }
        fs->new_slot[k] = slot;
        cs_grid_insert(&fs->grid, slot, mx, my);
        slam->counters.landmarks_created++;
    }
    cs_lm_t *lm = lm_write(fs, pt, slot);
    if (lm == NULL) {
        slam->counters.pool_exhausted++;
        return;
    }
    cs_lm_found(p, lm, mx, my, cov, o->tag);
    fs->hit_mark[slot] = mark;
}

/* Job 4, landmark updates from the sampled pose x: matched ones move (fixed ones only count), new
 * ones are founded unless the fixed map explains them; each one touched gets this update's mark. */
static void update_landmarks(cs_slam_t *slam, cs_particle_t *pt, const cs_pose_t *x, double sin_yaw, double cos_yaw,
                             const cs_obs_t *obs, uint32_t n_obs, uint32_t mark) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    const cs_assoc_scratch_t *sc = &fs->scratch;
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] == CS_OBS_MATCHED) {
            uint32_t slot = sc->assign[k];
            const cs_lm_t *seen = lm_get(fs, pt, slot);
            if (seen != NULL && (seen->flags & CS_LM_FIXED)) {
                /* Localisation: the adopted map is not moved (and its blocks stay shared). */
                fs->hit_mark[slot] = mark;
                slam->counters.associations++;
                continue;
            }
            cs_lm_t *lm = lm_write(fs, pt, slot);
            if (lm == NULL) {
                slam->counters.pool_exhausted++;
                continue;
            }
            if (!cs_lm_update(p, x, &obs[k], lm)) {
                slam->counters.numeric_failures++;
            }
            cs_lm_hit(p, lm, obs[k].tag);
            fs->hit_mark[slot] = mark;
            slam->counters.associations++;
        } else if (sc->fate[k] == CS_OBS_NEW &&
                   near_fixed(slam, pt, x, sin_yaw, cos_yaw, &obs[k], k)) { /* NOLINT(bugprone-branch-clone) */
            /* Localisation: a detection next to the fixed map is that map's cone seen badly, not a new one
             * (counted as ambiguous, like the detection between gates below: a reason of its own). */
            slam->counters.ambiguous_ignored++;
        } else if (sc->fate[k] == CS_OBS_NEW) {
            found_landmark(slam, pt, x, &obs[k], k, mark);
        } else {
            slam->counters.ambiguous_ignored++;
        }
    }
}

/* Job 5, the life-cycle: landmarks that should have been seen from x and were not (hit_mark !=
 * mark) count a miss, and go when the life-cycle says so. vis is the frame's visibility test moved
 * to x. */
static void check_misses(cs_slam_t *slam, cs_particle_t *pt, const cs_vis_t *vis, uint32_t mark) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    for (uint32_t v = 0; v < fs->n_visible; v++) {
        uint32_t slot = fs->visible[v];
        if (fs->hit_mark[slot] == mark) {
            continue;
        }
        const cs_lm_t *lm = lm_get(fs, pt, slot);
        if (lm == NULL || (lm->flags & CS_LM_FIXED) || !cs_vis_test(vis, lm->mx_m, lm->my_m)) {
            continue;
        }
        cs_lm_t *w = lm_write(fs, pt, slot);
        if (w == NULL) {
            slam->counters.pool_exhausted++;
            continue;
        }
        if (cs_lm_missed(p, w)) {
            w->flags = 0;
            gc_enqueue(fs, slot);
        }
    }
}

/* One particle's FastSLAM 2.0 step: associate, weigh (and refine the proposal), sample the pose,
 * update the landmarks, check the misses. vis0 is the frame's visibility test (its range and field
 * of view limits hold for every particle; only the pose part is the particle's). */
static void update_particle(cs_slam_t *slam, cs_particle_t *pt, const cs_motion_t *mo, const cs_obs_t *obs,
                            uint32_t n_obs, const cs_vis_t *vis0) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_assoc_scratch_t *sc = &fs->scratch;
    cs_fs_view_t v;
    v.pred = cs_pose_apply(pt->pose, mo);
    cs_motion_covariance(&slam->params, mo, v.pred.yaw_rad, v.q);
    cs_sincos(v.pred.yaw_rad, &v.sin_yaw, &v.cos_yaw);
    v.pred_mark = next_mark(&fs->pred_counter, fs->pred_mark);
    uint32_t n_pairs = associate(slam, pt, &v, obs, n_obs);

    double mu[3], sig[3][3];
    double log_w = weigh(slam, pt, &v, obs, n_obs, mu, sig);
    cs_pose_t x = sample_pose(&slam->rng, mu, sig); /* job 3 */
    pt->pose = x;
    pt->log_w += log_w;

    uint32_t mark = next_mark(&fs->mark_counter, fs->hit_mark);
    /* A landmark an ambiguous observation may have seen is not missed. */
    for (uint32_t i = 0; i < n_pairs; i++) {
        if (sc->fate[sc->pairs[i].obs] == CS_OBS_AMBIGUOUS) {
            fs->hit_mark[sc->pairs[i].slot] = mark; /* every pair is within new_landmark_chi2 */
        }
    }
    cs_vis_t vis = *vis0;
    vis.x_m = x.x_m;
    vis.y_m = x.y_m;
    cs_sincos(x.yaw_rad, &vis.sin_yaw, &vis.cos_yaw);
    update_landmarks(slam, pt, &x, vis.sin_yaw, vis.cos_yaw, obs, n_obs, mark);
    check_misses(slam, pt, &vis, mark);
}

void cs_resample_systematic(const double *w, uint32_t n, double u01, uint32_t *idx) {
    double step = 1.0 / (double)n;
    double u = u01 * step;
    double cum = w[0];
    uint32_t j = 0;
    for (uint32_t i = 0; i < n; i++) {
        double target = u + (double)i * step;
        while (target > cum && j + 1 < n) {
            j++;
            cum += w[j];
        }
        idx[i] = j;
    }
}

static void resample(cs_slam_t *slam) {
    cs_fastslam_t *fs = &slam->u.fs;
    uint32_t n = fs->n_particles;
    cs_particle_t *src = fs->parts[fs->cur];
    cs_particle_t *dst = fs->parts[1u - fs->cur];
    uint32_t *idx = fs->resample_idx;
    cs_resample_systematic(fs->weights, n, cs_rng_uniform(&slam->rng), idx);
    uint32_t new_best = CS_SLOT_NONE;
    /* Only the blocks below hi_block are copied: above it every particle's blocks are CS_SLOT_NONE
     * in both arrays (none ever held a landmark there), so a whole-particle copy would move
     * CS_BLOCKS_PER_MAP references (1 KiB at 4096 landmarks) to write what is already there. */
    uint32_t hb = fs->hi_block;
    for (uint32_t i = 0; i < n; i++) {
        uint32_t j = idx[i];
        dst[i].pose = src[j].pose;
        dst[i].log_w = 0.0;
        for (uint32_t b = 0; b < hb; b++) {
            uint32_t blk = src[j].block[b];
            dst[i].block[b] = blk;
            if (blk != CS_SLOT_NONE) {
                fs->refcount[blk]++;
            }
        }
        if (j == fs->best && new_best == CS_SLOT_NONE) {
            new_best = i;
        }
    }
    for (uint32_t i = 0; i < n; i++) {
        for (uint32_t b = 0; b < fs->hi_block; b++) {
            block_release(fs, src[i].block[b]);
            src[i].block[b] = CS_SLOT_NONE;
        }
    }
    fs->cur = 1u - fs->cur;
    fs->best = (new_best == CS_SLOT_NONE) ? 0 : new_best;
    for (uint32_t i = 0; i < n; i++) {
        fs->weights[i] = 1.0 / (double)n;
    }
    slam->counters.resamples++;
}

static void estimate(cs_slam_t *slam) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_particle_t *pt = live_c(fs);
    double mx = 0.0, my = 0.0, ms = 0.0, mc = 0.0;
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        double w = fs->weights[i], s, c;
        mx += w * pt[i].pose.x_m;
        my += w * pt[i].pose.y_m;
        cs_sincos(pt[i].pose.yaw_rad, &s, &c);
        ms += w * s;
        mc += w * c;
    }
    cs_pose_estimate_t *e = &slam->estimate;
    e->pose.x_m = mx;
    e->pose.y_m = my;
    e->pose.yaw_rad = cs_atan2(ms, mc);
    double cov[3][3] = {{0}};
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        double w = fs->weights[i];
        double d[3] = {pt[i].pose.x_m - mx, pt[i].pose.y_m - my, cs_wrap_pi(pt[i].pose.yaw_rad - e->pose.yaw_rad)};
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++) {
                cov[a][b] += w * d[a] * d[b];
            }
        }
    }
    memcpy(e->cov, cov, sizeof cov);
}

/* Candidates and the visible set come from the grid once per frame, around the best particle's
 * predicted pose: the grid holds landmarks where the best particle believes them, so its frame is
 * the one the grid is consistent with (the weighted mean pose can sit metres away from every
 * particle's map once particles spread). Each particle then judges them from its own pose. Returns
 * that pose. */
static cs_pose_t frame_candidates(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    cs_pose_t mean = cs_pose_apply(live(fs)[fs->best].pose, motion);
    double s, c;
    cs_sincos(mean.yaw_rad, &s, &c);
    double var_xy = slam->estimate.cov[0][0] + slam->estimate.cov[1][1], var_yaw = slam->estimate.cov[2][2];
    for (uint32_t k = 0; k < n_obs; k++) {
        fs->n_cand[k] = cs_assoc_candidates(p, &fs->grid, &mean, s, c, &obs[k], var_xy, var_yaw, fs->cand[k],
                                            &slam->counters);
        fs->new_slot[k] = CS_SLOT_NONE;
        /* From a particle's own pose: the base radius plus sqrt(new_landmark_chi2) cross-range sigmas,
         * so every landmark that could stop this detection founding a new one is still looked at. */
        double rk = p->assoc_search_radius_m +
                    cs_sqrt(p->new_landmark_chi2) * obs[k].range_m * p->obs_sigma_bearing_rad;
        fs->cand_r2_m2[k] = rk * rk;
    }
    fs->n_visible = cs_assoc_visible(p, &fs->grid, &mean, fs->visible, &slam->counters);
    return mean;
}

void cs_fs_update(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs) {
    cs_fastslam_t *fs = &slam->u.fs;
    const cs_params_t *p = &slam->params;
    uint32_t n = fs->n_particles;
    cs_particle_t *pt = live(fs);
    cs_pose_t mean = frame_candidates(slam, motion, obs, n_obs);

    cs_vis_t vis0; /* the range and field-of-view limits, once a frame; each particle sets the pose */
    cs_vis_init(p, &mean, &vis0);
    for (uint32_t i = 0; i < n; i++) {
        update_particle(slam, &pt[i], motion, obs, n_obs, &vis0);
    }

    /* Normalise the weights (in log space first, so a long run cannot underflow). */
    double max_lw = -HUGE_VAL;
    for (uint32_t i = 0; i < n; i++) {
        if (pt[i].log_w > max_lw) {
            max_lw = pt[i].log_w;
        }
    }
    double sum = 0.0;
    for (uint32_t i = 0; i < n; i++) {
        pt[i].log_w -= max_lw;
        fs->weights[i] = cs_exp(pt[i].log_w);
        sum += fs->weights[i];
    }
    double sum_sq = 0.0;
    uint32_t best = 0;
    for (uint32_t i = 0; i < n; i++) {
        fs->weights[i] /= sum;
        sum_sq += fs->weights[i] * fs->weights[i];
        if (fs->weights[i] > fs->weights[best]) {
            best = i;
        }
    }
    fs->best = best;
    fs->neff = 1.0 / sum_sq;
    estimate(slam);

    /* The grid keeps each slot where the best particle believes it. */
    for (uint32_t k = 0; k < n_obs; k++) {
        for (uint32_t j = 0; j <= fs->n_cand[k]; j++) {
            uint32_t slot = (j < fs->n_cand[k]) ? fs->cand[k][j] : fs->new_slot[k];
            if (slot >= CS_MAX_LANDMARKS) {
                continue;
            }
            const cs_lm_t *lm = lm_get(fs, &pt[best], slot);
            if (lm != NULL) {
                cs_grid_move(&fs->grid, slot, lm->mx_m, lm->my_m);
            }
        }
    }

    if (fs->neff < p->resample_neff_ratio * (double)n) {
        resample(slam);
    }
    gc_step(slam);
}

bool cs_fs_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out) {
    const cs_fastslam_t *fs = &slam->u.fs;
    if (slot >= CS_MAX_LANDMARKS || !fs->slots.used[slot]) {
        return false;
    }
    const cs_lm_t *lm = lm_get(fs, &live_c(fs)[fs->best], slot);
    if (lm == NULL) {
        return false;
    }
    out->id = slot + (uint32_t)CS_MAX_LANDMARKS * fs->slots.gen[slot];
    out->tag = cs_lm_tag(lm);
    out->x_m = lm->mx_m;
    out->y_m = lm->my_m;
    out->cov_xx_m2 = lm->pxx_m2;
    out->cov_xy_m2 = lm->pxy_m2;
    out->cov_yy_m2 = lm->pyy_m2;
    out->n_obs = lm->n_obs;
    out->confirmed = (lm->flags & CS_LM_CONFIRMED) != 0;
    return true;
}

void cs_fs_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m) {
    cs_fastslam_t *fs = &slam->u.fs;
    cs_particle_t *pt = live(fs);
    double s, c;
    cs_sincos(rot_rad, &s, &c);
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        cs_pose_t *x = &pt[i].pose;
        double px = x->x_m, py = x->y_m;
        x->x_m = c * px - s * py + tx_m;
        x->y_m = s * px + c * py + ty_m;
        x->yaw_rad = cs_wrap_pi(x->yaw_rad + rot_rad);
    }
    estimate(slam);
}

cs_pose_t cs_fs_best_pose(const cs_slam_t *slam) {
    const cs_fastslam_t *fs = &slam->u.fs;
    return live_c(fs)[fs->best].pose;
}

/* Adoption, step 1: every particle's map emptied, and every slot not kept freed. keep_mark marks in
 * hit_mark the slots that stay. */
static void adopt_clear(cs_slam_t *slam, const cs_map_lm_t *lms, uint32_t n, uint32_t keep_mark) {
    cs_fastslam_t *fs = &slam->u.fs;
    cs_slots_t *sl = &fs->slots;
    cs_particle_t *pt = live(fs);
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        for (uint32_t b = 0; b < fs->hi_block; b++) {
            block_release(fs, pt[i].block[b]);
            pt[i].block[b] = CS_SLOT_NONE;
        }
    }
    for (uint32_t i = 0; i < n; i++) {
        if (lms[i].slot < CS_MAX_LANDMARKS && sl->used[lms[i].slot] && sl->gen[lms[i].slot] == lms[i].gen) {
            fs->hit_mark[lms[i].slot] = keep_mark;
        }
    }
    for (uint32_t s = 0; s < CS_MAX_LANDMARKS; s++) {
        sl->gc_queued[s] = 0;
        if (sl->used[s] && fs->hit_mark[s] != keep_mark) {
            slot_free(slam, s);
        }
    }
    sl->gc_n = 0;
}

void cs_fs_adopt(cs_slam_t *slam, const cs_pose_estimate_t *pose, const cs_map_lm_t *lms, uint32_t n, bool fix) {
    cs_fastslam_t *fs = &slam->u.fs;
    cs_particle_t *pt = live(fs);
    if (++fs->mark_counter == 0) {
        for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
            fs->hit_mark[i] = 0;
        }
        fs->mark_counter = 1;
    }
    uint32_t keep = fs->mark_counter;
    adopt_clear(slam, lms, n, keep);
    /* Particle 0 gets the map; the others share its blocks (copy-on-write keeps them apart later). */
    for (uint32_t i = 0; i < n; i++) {
        uint32_t slot = lms[i].slot;
        bool kept = slot < CS_MAX_LANDMARKS && fs->hit_mark[slot] == keep && fs->slots.used[slot];
        if (!kept) {
            slot = slot_alloc(fs);
            if (slot == CS_SLOT_NONE) {
                slam->counters.landmark_capacity_overflow++;
                continue;
            }
            fs->hit_mark[slot] = keep;
            cs_grid_insert(&fs->grid, slot, lms[i].lm.mx_m, lms[i].lm.my_m);
        } else {
            cs_grid_move(&fs->grid, slot, lms[i].lm.mx_m, lms[i].lm.my_m);
        }
        cs_lm_t *lm = lm_write(fs, &pt[0], slot);
        if (lm == NULL) {
            slam->counters.pool_exhausted++;
            continue;
        }
        *lm = lms[i].lm;
        lm->flags = (uint8_t)(CS_LM_ACTIVE | CS_LM_CONFIRMED | (fix ? CS_LM_FIXED : 0u));
        lm->misses = 0;
    }
    double mu[3] = {pose->pose.x_m, pose->pose.y_m, pose->pose.yaw_rad};
    double sig[3][3];
    memcpy(sig, pose->cov, sizeof sig);
    for (uint32_t i = 0; i < fs->n_particles; i++) {
        if (i > 0) {
            for (uint32_t b = 0; b < fs->hi_block; b++) {
                pt[i].block[b] = pt[0].block[b];
                if (pt[i].block[b] != CS_SLOT_NONE) {
                    fs->refcount[pt[i].block[b]]++;
                }
            }
        }
        pt[i].pose = i == 0 ? pose->pose : sample_pose(&slam->rng, mu, sig);
        pt[i].log_w = 0.0;
        fs->weights[i] = 1.0 / (double)fs->n_particles;
    }
    fs->best = 0;
    fs->neff = (double)fs->n_particles;
    estimate(slam);
}
