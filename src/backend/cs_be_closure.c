/* Lap-closure detection. The cones seen over the last closure_local_travel_m (the local map, in the
 * filter's present frame) are matched against the cones stored long before (first seen at least
 * closure_min_travel_m of driving ago, in the frame the filter had then). The two frames differ by
 * the drift in between, so the search is over that drift: rotations within closure_max_rot_rad
 * about the car and shifts within closure_drift_frac of the driving between the sightings. Every
 * same-colour pair votes for the shift it implies; the best cells are refined by a rigid fit, and a
 * closure is accepted only when enough cones match, the residual is small and no rival shift 1.5 m
 * or more away explains nearly as many (a straight beside a straight, a hairpin beside itself). */
#include <math.h>
#include <string.h>

#include "cs_assoc.h"
#include "cs_be.h"
#include "cs_math.h"

#define CELL_M 0.5
#define HASH_N 4096u
#define HASH_EMPTY UINT32_MAX
#define MAX_ROT 21u
#define TOP_CELLS 8u /* = the rows of cs_be_t.hyp_pairs */

typedef struct {
    double x_m, y_m, window_m;
    cs_tag_t tag;
    uint32_t lm;
} cone_t;

typedef struct {
    double rot_rad, tx_m, ty_m;
    uint32_t n;
    double rms_m;
} hypothesis_t;

static bool colours_match(cs_tag_t a, cs_tag_t b) {
    if (a == CS_TAG_UNKNOWN || b == CS_TAG_UNKNOWN) {
        return true;
    }
    bool oa = a == CS_TAG_ORANGE || a == CS_TAG_BIG_ORANGE, ob = b == CS_TAG_ORANGE || b == CS_TAG_BIG_ORANGE;
    return a == b || (oa && ob);
}

/* The local map: cones seen since keyframe k0. */
static uint32_t gather_local(const cs_slam_t *slam, uint32_t k0, cone_t *out) {
    const cs_be_t *be = &slam->be;
    uint32_t n = 0;
    for (uint32_t i = 0; i < be->n_lm && n < CS_BE_CLOSE_LOCAL; i++) {
        const cs_be_lm_t *lm = &be->lm[i];
        if (lm->merged_into != CS_SLOT_NONE || lm->last_kf < k0 || lm->n_obs < 2 ||
            !cs_be_fe_position(slam, lm, &out[n].x_m, &out[n].y_m)) {
            continue;
        }
        out[n].tag = cs_be_lm_tag(lm);
        out[n].window_m = 0.0;
        out[n].lm = i;
        n++;
    }
    return n;
}

/* The stored map near the car: cones first seen closure_min_travel_m or more ago, each with the
 * drift window of the driving since. */
static uint32_t gather_stored(const cs_slam_t *slam, const cs_pose_t *pivot, double travel_m, cone_t *out) {
    const cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    uint32_t n = 0;
    for (uint32_t i = 0; i < be->n_lm && n < CS_BE_CLOSE_STORED; i++) {
        const cs_be_lm_t *lm = &be->lm[i];
        double first_m = be->kf[lm->first_kf].travel_m, since_m = travel_m - first_m;
        bool too_late = p->closure_start_travel_m > 0.0 && first_m > p->closure_start_travel_m;
        if (lm->merged_into != CS_SLOT_NONE || since_m < p->closure_min_travel_m || too_late || lm->n_obs < 2 ||
            !cs_be_fe_position(slam, lm, &out[n].x_m, &out[n].y_m)) {
            continue;
        }
        double window = p->closure_drift_frac * since_m;
        window = window > p->closure_min_window_m ? window : p->closure_min_window_m;
        double dx = out[n].x_m - pivot->x_m, dy = out[n].y_m - pivot->y_m, reach = p->obs_max_range_m + window;
        if (dx * dx + dy * dy > reach * reach) {
            continue;
        }
        out[n].window_m = window;
        out[n].tag = cs_be_lm_tag(lm);
        out[n].lm = i;
        n++;
    }
    return n;
}

static uint32_t hash_slot(const cs_be_t *be, uint32_t key) {
    uint32_t h = (key * 2654435761u) >> 20;
    for (uint32_t probe = 0; probe < HASH_N; probe++) {
        uint32_t s = (h + probe) & (HASH_N - 1u);
        if (be->hyp_key[s] == key || be->hyp_key[s] == HASH_EMPTY) {
            return s;
        }
    }
    return HASH_EMPTY;
}

static double rot_of(const cs_params_t *p, uint32_t n_rot, uint32_t r) {
    return n_rot > 1 ? -p->closure_max_rot_rad + 2.0 * p->closure_max_rot_rad * (double)r / (double)(n_rot - 1) : 0.0;
}

/* Every same-colour (local, stored) pair votes for the shift it implies at each searched rotation. */
static void vote(cs_be_t *be, const cs_params_t *p, const cs_pose_t *pivot, const cone_t *loc, uint32_t nl,
                 const cone_t *sto, uint32_t ns, uint32_t n_rot) {
    for (uint32_t s = 0; s < HASH_N; s++) {
        be->hyp_key[s] = HASH_EMPTY;
        be->hyp_count[s] = 0;
    }
    uint32_t used = 0;
    for (uint32_t r = 0; r < n_rot; r++) {
        double sn, cn;
        cs_sincos(rot_of(p, n_rot, r), &sn, &cn);
        for (uint32_t i = 0; i < nl; i++) {
            double ax = loc[i].x_m - pivot->x_m, ay = loc[i].y_m - pivot->y_m;
            double qx = pivot->x_m + cn * ax - sn * ay, qy = pivot->y_m + sn * ax + cn * ay;
            for (uint32_t j = 0; j < ns; j++) {
                double tx = sto[j].x_m - qx, ty = sto[j].y_m - qy;
                if (!colours_match(loc[i].tag, sto[j].tag) || tx * tx + ty * ty > sto[j].window_m * sto[j].window_m) {
                    continue;
                }
                int32_t ix = (int32_t)floor(tx / CELL_M + 0.5), iy = (int32_t)floor(ty / CELL_M + 0.5);
                if (ix <= -1024 || ix >= 1024 || iy <= -1024 || iy >= 1024) {
                    continue;
                }
                uint32_t key = (r << 22) | ((uint32_t)(ix + 1024) << 11) | (uint32_t)(iy + 1024);
                uint32_t slot = hash_slot(be, key);
                if (slot == HASH_EMPTY || (be->hyp_key[slot] == HASH_EMPTY && used >= HASH_N * 3u / 4u)) {
                    continue; /* table full: the votes already cast decide */
                }
                if (be->hyp_key[slot] == HASH_EMPTY) {
                    be->hyp_key[slot] = key;
                    used++;
                }
                if (be->hyp_count[slot] < UINT16_MAX) {
                    be->hyp_count[slot]++;
                }
            }
        }
    }
}

/* Greedy one-to-one matching of local cones to stored ones under the transform; fills pairs. */
static uint32_t match(const cs_params_t *p, const cs_pose_t *pivot, const hypothesis_t *h, const cone_t *loc,
                      uint32_t nl, const cone_t *sto, uint32_t ns, uint32_t *pair_of_local, double *d2_of_local) {
    double sn, cn, r2 = p->closure_match_radius_m * p->closure_match_radius_m;
    cs_sincos(h->rot_rad, &sn, &cn);
    uint32_t n = 0;
    for (uint32_t i = 0; i < nl; i++) {
        double ax = loc[i].x_m - pivot->x_m, ay = loc[i].y_m - pivot->y_m;
        double qx = pivot->x_m + cn * ax - sn * ay + h->tx_m, qy = pivot->y_m + sn * ax + cn * ay + h->ty_m;
        pair_of_local[i] = UINT32_MAX;
        d2_of_local[i] = r2;
        for (uint32_t j = 0; j < ns; j++) {
            double dx = sto[j].x_m - qx, dy = sto[j].y_m - qy, d2 = dx * dx + dy * dy;
            if (d2 < d2_of_local[i] && colours_match(loc[i].tag, sto[j].tag)) {
                d2_of_local[i] = d2;
                pair_of_local[i] = j;
            }
        }
        n = cs_claim_unique(pair_of_local, d2_of_local, i, n); /* one stored cone, one local cone */
    }
    return n;
}

/* Least-squares rigid fit of the matched pairs about the pivot; sets h's transform, n and rms. */
static void fit(const cs_pose_t *pivot, const cone_t *loc, uint32_t nl, const cone_t *sto,
                const uint32_t *pair_of_local, hypothesis_t *h) {
    cs_procrustes_t f = {0};
    for (uint32_t i = 0; i < nl; i++) {
        if (pair_of_local[i] != UINT32_MAX) {
            const cone_t *q = &sto[pair_of_local[i]];
            cs_procrustes_add_mean(&f, loc[i].x_m - pivot->x_m, loc[i].y_m - pivot->y_m, q->x_m - pivot->x_m,
                                   q->y_m - pivot->y_m);
        }
    }
    h->n = f.n;
    if (!cs_procrustes_means(&f)) {
        h->rms_m = HUGE_VAL;
        return;
    }
    for (uint32_t i = 0; i < nl; i++) {
        if (pair_of_local[i] != UINT32_MAX) {
            const cone_t *q = &sto[pair_of_local[i]];
            cs_procrustes_add_cross(&f, loc[i].x_m - pivot->x_m, loc[i].y_m - pivot->y_m, q->x_m - pivot->x_m,
                                    q->y_m - pivot->y_m);
        }
    }
    h->rot_rad = cs_procrustes_rotation(&f);
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    h->tx_m = f.bx - (cn * f.ax - sn * f.ay);
    h->ty_m = f.by - (sn * f.ax + cn * f.ay);
    double sse = 0;
    for (uint32_t i = 0; i < nl; i++) {
        if (pair_of_local[i] != UINT32_MAX) {
            double lx = loc[i].x_m - pivot->x_m, ly = loc[i].y_m - pivot->y_m;
            double dx = pivot->x_m + cn * lx - sn * ly + h->tx_m - sto[pair_of_local[i]].x_m;
            double dy = pivot->y_m + sn * lx + cn * ly + h->ty_m - sto[pair_of_local[i]].y_m;
            sse += dx * dx + dy * dy;
        }
    }
    h->rms_m = cs_sqrt(sse / f.n);
}

/* Local cones that, under the fitted transform, land near stored cones (within 2.5 m) but match none:
 * a true closure puts the local map onto the same cones, a false one next to them. */
static uint32_t conflicts(const cs_params_t *p, const cs_pose_t *pivot, const hypothesis_t *h, const cone_t *loc,
                          uint32_t nl, const cone_t *sto, uint32_t ns, const uint32_t *pair_of_local) {
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    uint32_t n = 0;
    for (uint32_t i = 0; i < nl; i++) {
        if (pair_of_local[i] != UINT32_MAX) {
            continue;
        }
        double ax = loc[i].x_m - pivot->x_m, ay = loc[i].y_m - pivot->y_m;
        double qx = pivot->x_m + cn * ax - sn * ay + h->tx_m, qy = pivot->y_m + sn * ax + cn * ay + h->ty_m;
        double near = HUGE_VAL;
        for (uint32_t j = 0; j < ns; j++) {
            double dx = sto[j].x_m - qx, dy = sto[j].y_m - qy, d2 = dx * dx + dy * dy;
            near = d2 < near ? d2 : near;
        }
        if (near > p->closure_match_radius_m * p->closure_match_radius_m && near < 2.5 * 2.5) {
            n++;
        }
    }
    return n;
}

/* A hypothesis the acceptance test itself would take, residual and colours alike: only such a one is a
 * rival. A shift by one cone spacing along a straight matches about as many cones of each side as the
 * true one, but carries the start's big orange cones onto blue and yellow ones (conflicts). */
static bool plausible(const cs_params_t *p, const cs_pose_t *pivot, const hypothesis_t *h, const cone_t *loc,
                      uint32_t nl, const cone_t *sto, uint32_t ns, const uint32_t *pair_of_local) {
    return h->rms_m <= p->closure_max_rms_m && 4u * conflicts(p, pivot, h, loc, nl, sto, ns, pair_of_local) <= h->n;
}

/* Refines the TOP_CELLS most-voted cells: match, fit, match again, fit again. */
static uint32_t refine(cs_be_t *be, const cs_params_t *p, const cs_pose_t *pivot, const cone_t *loc, uint32_t nl,
                       const cone_t *sto, uint32_t ns, uint32_t n_rot, hypothesis_t *hyp, uint32_t *pairs) {
    uint32_t nh = 0;
    double d2[CS_BE_CLOSE_LOCAL];
    for (uint32_t t = 0; t < TOP_CELLS; t++) {
        uint32_t best = HASH_EMPTY;
        for (uint32_t s = 0; s < HASH_N; s++) {
            if (be->hyp_key[s] != HASH_EMPTY && be->hyp_count[s] > 0 &&
                (best == HASH_EMPTY || be->hyp_count[s] > be->hyp_count[best])) {
                best = s;
            }
        }
        if (best == HASH_EMPTY || be->hyp_count[best] < 3) {
            break;
        }
        uint32_t key = be->hyp_key[best];
        be->hyp_count[best] = 0;
        hypothesis_t *h = &hyp[nh];
        h->rot_rad = rot_of(p, n_rot, key >> 22);
        h->tx_m = ((double)((key >> 11) & 2047u) - 1024.0) * CELL_M;
        h->ty_m = ((double)(key & 2047u) - 1024.0) * CELL_M;
        uint32_t *pr = &pairs[(size_t)nh * CS_BE_CLOSE_LOCAL];
        for (int round = 0; round < 2; round++) {
            (void)match(p, pivot, h, loc, nl, sto, ns, pr, d2);
            fit(pivot, loc, nl, sto, pr, h);
        }
        h->n = match(p, pivot, h, loc, nl, sto, ns, pr, d2);
        nh++;
    }
    return nh;
}

/* Which local cones are themselves stored cones: the filter tracked them from the stored map into the
 * local one (it associated the returning car's detections with the cones it mapped then). Returns how
 * many. */
static uint32_t mark_tracked(const cone_t *loc, uint32_t nl, const cone_t *sto, uint32_t ns, bool *tracked) {
    uint32_t n = 0;
    for (uint32_t i = 0; i < nl; i++) {
        tracked[i] = false;
        for (uint32_t j = 0; j < ns && !tracked[i]; j++) {
            tracked[i] = sto[j].lm == loc[i].lm;
        }
        n += tracked[i];
    }
    return n;
}

/* The front end closed the loop itself: closure_min_matches or more stored cones are in the local map
 * (association by tracking, which no cone spacing's shift along a straight imitates). Accepted as a
 * closure with no correction, the tracked cones paired with themselves. */
static void accept_tracked(cs_slam_t *slam, const cone_t *loc, uint32_t nl, const bool *tracked, uint32_t n,
                           uint32_t last) {
    cs_be_t *be = &slam->be;
    for (uint32_t i = 0; i < CS_BE_CLOSE_LOCAL; i++) {
        be->pair_local[i] = be->pair_stored[i] = i < nl && tracked[i] ? loc[i].lm : CS_SLOT_NONE;
    }
    be->status.closures_accepted++;
    be->status.closure_matches = n;
    be->status.closure_rot_rad = be->status.closure_shift_m = be->status.closure_rms_m = 0.0;
    be->status.closure_stamp_us = be->kf[last].stamp_us;
}

/* The local map without the tracked cones: the search matches what the filter founded anew. */
static uint32_t drop_tracked(cone_t *loc, uint32_t nl, const bool *tracked) {
    uint32_t n = 0;
    for (uint32_t i = 0; i < nl; i++) {
        if (!tracked[i]) {
            loc[n++] = loc[i];
        }
    }
    return n;
}

bool cs_be_closure_search(cs_slam_t *slam, double *rot_rad, double *tx_m, double *ty_m) {
    cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    uint32_t last = be->n_kf - 1;
    double travel = be->kf[last].travel_m;
    if (be->n_kf < 2 || travel < p->closure_min_travel_m + p->closure_local_travel_m) {
        return false;
    }
    uint32_t k0 = last;
    while (k0 > 0 && be->kf[k0 - 1].travel_m >= travel - p->closure_local_travel_m) {
        k0--;
    }
    cone_t loc[CS_BE_CLOSE_LOCAL], sto[CS_BE_CLOSE_STORED];
    const cs_pose_t *pivot = &be->kf[last].fe_pose;
    uint32_t nl = gather_local(slam, k0, loc), ns = gather_stored(slam, pivot, travel, sto);
    bool tracked[CS_BE_CLOSE_LOCAL];
    uint32_t n_tracked = mark_tracked(loc, nl, sto, ns, tracked);
    if (n_tracked >= p->closure_min_matches) {
        accept_tracked(slam, loc, nl, tracked, n_tracked, last);
        *rot_rad = *tx_m = *ty_m = 0.0;
        return true;
    }
    nl = drop_tracked(loc, nl, tracked);
    if (nl < p->closure_min_matches || ns < p->closure_min_matches) {
        return false;
    }
    uint32_t n_rot = 2u * (uint32_t)ceil(p->closure_max_rot_rad / 0.01) + 1u;
    n_rot = n_rot > MAX_ROT ? MAX_ROT : n_rot;
    vote(be, p, pivot, loc, nl, sto, ns, n_rot);
    hypothesis_t hyp[TOP_CELLS];
    uint32_t *pairs = be->hyp_pairs;
    uint32_t nh = refine(be, p, pivot, loc, nl, sto, ns, n_rot, hyp, pairs);
    uint32_t best = UINT32_MAX;
    for (uint32_t h = 0; h < nh; h++) {
        if (best == UINT32_MAX || hyp[h].n > hyp[best].n ||
            (hyp[h].n == hyp[best].n && hyp[h].rms_m < hyp[best].rms_m)) {
            best = h;
        }
    }
    if (best == UINT32_MAX || hyp[best].n < p->closure_min_matches) {
        return false;
    }
    uint32_t rival = 0;
    for (uint32_t h = 0; h < nh; h++) {
        double dx = hyp[h].tx_m - hyp[best].tx_m, dy = hyp[h].ty_m - hyp[best].ty_m;
        if (dx * dx + dy * dy >= 1.5 * 1.5 && hyp[h].n > rival &&
            plausible(p, pivot, &hyp[h], loc, nl, sto, ns, &pairs[(size_t)h * CS_BE_CLOSE_LOCAL])) {
            rival = hyp[h].n;
        }
    }
    uint32_t n_conflict = conflicts(p, pivot, &hyp[best], loc, nl, sto, ns, &pairs[(size_t)best * CS_BE_CLOSE_LOCAL]);
    if (hyp[best].rms_m > p->closure_max_rms_m || (double)rival >= p->closure_ambiguity_ratio * (double)hyp[best].n ||
        4u * n_conflict > hyp[best].n) {
        be->status.closures_rejected++;
        return false;
    }
    const uint32_t *pr = &pairs[(size_t)best * CS_BE_CLOSE_LOCAL];
    for (uint32_t i = 0; i < nl; i++) {
        be->pair_local[i] = loc[i].lm;
        be->pair_stored[i] = pr[i] == UINT32_MAX ? CS_SLOT_NONE : sto[pr[i]].lm;
    }
    for (uint32_t i = nl; i < CS_BE_CLOSE_LOCAL; i++) {
        be->pair_local[i] = be->pair_stored[i] = CS_SLOT_NONE;
    }
    be->status.closures_accepted++;
    be->status.closure_matches = hyp[best].n;
    be->status.closure_rot_rad = hyp[best].rot_rad;
    be->status.closure_shift_m = cs_sqrt(hyp[best].tx_m * hyp[best].tx_m + hyp[best].ty_m * hyp[best].ty_m);
    be->status.closure_rms_m = hyp[best].rms_m;
    be->status.closure_stamp_us = be->kf[last].stamp_us;
    *rot_rad = hyp[best].rot_rad;
    *tx_m = hyp[best].tx_m;
    *ty_m = hyp[best].ty_m;
    return true;
}
