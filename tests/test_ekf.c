#define _POSIX_C_SOURCE 200809L /* clock_gettime */
/* EKF SLAM beyond the closed-loop basics of test_slam.c: the Joseph-form update keeps the joint
 * covariance symmetric positive semi-definite over a long run; a failed factorisation is counted and
 * changes nothing (no clamping); a 1000-cone track maps with no capacity overflow (landmarks beyond the
 * joint state are frozen and keep their ids); adopting a corrected map keeps or renews ids as
 * specified, fixed landmarks never move and the pose converges against them; the per-frame time at
 * 600 cones is printed. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_filter.h"
#include "cs_scene.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;
static double g_full[CS_EKF_DIM * CS_EKF_DIM];

static double p_full(const cs_ekf_t *e, uint32_t r, uint32_t c) {
    return r >= c ? e->P[(size_t)r * CS_EKF_DIM + c] : e->P[(size_t)c * CS_EKF_DIM + r];
}

/* Smallest LDL^T pivot of the joint covariance relative to its largest variance (negative: not PSD). */
static double min_pivot_rel(const cs_ekf_t *e) {
    uint32_t n = 3u + 2u * e->n_lm;
    double max_diag = 0.0, min_piv = HUGE_VAL;
    for (uint32_t r = 0; r < n; r++) {
        for (uint32_t c = 0; c < n; c++) {
            g_full[r * n + c] = p_full(e, r, c);
        }
        max_diag = fmax(max_diag, g_full[r * n + r]);
    }
    for (uint32_t k = 0; k < n; k++) {
        double d = g_full[k * n + k];
        min_piv = fmin(min_piv, d);
        if (!(d > 1e-300)) {
            continue; /* a zero pivot: its row is (numerically) zero, nothing to eliminate */
        }
        for (uint32_t i = k + 1; i < n; i++) {
            double l = g_full[i * n + k] / d;
            for (uint32_t j = k + 1; j <= i; j++) {
                g_full[i * n + j] -= l * g_full[j * n + k];
            }
        }
    }
    return max_diag > 0.0 ? min_piv / max_diag : 0.0;
}

typedef struct {
    uint32_t frames, checked, bad_psd, bad_diag;
    double worst_pivot_rel;
} psd_log_t;

static void check_psd(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                      uint32_t n_cones) {
    (void)stamp_us;
    (void)truth;
    (void)n_cones;
    psd_log_t *log = ctx;
    const cs_ekf_t *e = &slam->u.ekf;
    if (log->frames++ % 10 != 0) {
        return;
    }
    log->checked++;
    for (uint32_t i = 0; i < 3u + 2u * e->n_lm; i++) {
        log->bad_diag += !(p_full(e, i, i) >= 0.0);
    }
    double piv = min_pivot_rel(e);
    log->worst_pivot_rel = fmin(log->worst_pivot_rel, piv);
    log->bad_psd += piv < -1e-9; /* rounding of the elimination itself, relative to the largest variance */
}

static void build(double laps, uint32_t n_cones, double speed_mps) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = laps;
    cfg.speed_mps = speed_mps;
    if (n_cones > 0) {
        cs_scene_config_for_cones(&cfg, n_cones);
    }
    cs_scene_build(&g_scene, &cfg);
}

static void start(cs_params_t *p) {
    cs_scene_params(&g_scene, p);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, p, g_scene.start, 3), CS_OK);
}

static uint32_t map_snapshot(cs_landmark_t *out);

/* The sanitizer build (-O1, instrumented: several times slower) maps fewer cones
 * (still past the joint state's capacity, so that freezing runs under the sanitizers) and skips the
 * timing. */
#ifdef CS_TEST_SANITIZED
#define BIG_CONES 320u
#else
#define BIG_CONES 1000u
#endif

static void joseph_keeps_p_psd(void) {
    build(4.0, 0, 5.0);
    cs_params_t p;
    start(&p);
    psd_log_t log = {0, 0, 0, 0, HUGE_VAL};
    (void)cs_scene_run(&g_scene, &g_slam, check_psd, &log, NULL, NULL, 0);
    printf("  %u frames, %u checked, joint state %u: worst LDL pivot / max variance %.3g, numeric failures %llu\n",
           log.frames, log.checked, g_slam.u.ekf.n_lm, log.worst_pivot_rel,
           (unsigned long long)cs_slam_counters(&g_slam)->numeric_failures);
    CS_CHECK(log.checked > 50);
    CS_CHECK_EQ_INT(log.bad_diag, 0);
    CS_CHECK_EQ_INT(log.bad_psd, 0);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->numeric_failures, 0);
}

/* Feeds frames of the scene from t0_s for dt_s, odometry included (the scene's own driver, cut short). */
static void drive(double t0_s, double t1_s) {
    const double odom_hz = 100.0;
    for (uint32_t i = (uint32_t)(t0_s * odom_hz); i <= (uint32_t)(t1_s * odom_hz); i++) {
        double t = (double)i / odom_hz;
        cs_odom_sample_t o;
        memset(&o, 0, sizeof o);
        o.stamp_us = 1000000 + (cs_time_us_t)llround(t * 1e6);
        double rate = g_scene.cfg.speed_mps / g_scene.cfg.centre_radius_m, half = 0.5 * g_slam.params.track_width_m;
        o.wheel_rl_radps = (g_scene.cfg.speed_mps - rate * half) / g_slam.params.wheel_radius_m;
        o.wheel_rr_radps = (g_scene.cfg.speed_mps + rate * half) / g_slam.params.wheel_radius_m;
        o.wheel_fl_radps = hypot(g_scene.cfg.speed_mps - rate * half, rate * g_slam.params.wheelbase_m) /
                           g_slam.params.wheel_radius_m;
        o.wheel_fr_radps = hypot(g_scene.cfg.speed_mps + rate * half, rate * g_slam.params.wheelbase_m) /
                           g_slam.params.wheel_radius_m;
        o.steer_rad = atan(g_slam.params.wheelbase_m / g_scene.cfg.centre_radius_m);
        CS_IGNORE(cs_slam_add_odometry(&g_slam, &o));
        if (i % 10 != 0) {
            continue;
        }
        cs_pose_t truth = cs_scene_truth(&g_scene, t);
        static cs_cone_obs_t cones[CS_MAX_CONES_PER_FRAME];
        uint32_t n = 0;
        for (uint32_t k = 0; k < g_scene.n_cones && n < CS_MAX_CONES_PER_FRAME; k++) {
            double dx = g_scene.x_m[k] - truth.x_m, dy = g_scene.y_m[k] - truth.y_m;
            double c = cos(truth.yaw_rad), s = sin(truth.yaw_rad);
            double vx = c * dx + s * dy, vy = -s * dx + c * dy;
            if (hypot(vx, vy) < 12.0 && hypot(vx, vy) > 1.0 && fabs(atan2(vy, vx)) < 1.0) {
                cones[n++] = (cs_cone_obs_t){vx, vy, g_scene.tag[k]};
            }
        }
        cs_frame_t f = {o.stamp_us, n, cones};
        CS_IGNORE(cs_slam_add_frame(&g_slam, &f));
    }
}

static void forced_numeric_failure_is_counted(void) {
    build(1.0, 0, 5.0);
    cs_params_t p;
    start(&p);
    drive(0.0, 3.0);
    cs_ekf_t *e = &g_slam.u.ekf;
    CS_CHECK(e->n_lm > 0);
    uint64_t before = cs_slam_counters(&g_slam)->numeric_failures;
    CS_CHECK_EQ_INT(before, 0);
    /* Corrupt one landmark's variances: its innovation covariance is indefinite, and any other update
     * would leave a negative variance. Every update is refused and counted; nothing is clamped. */
    size_t at = (size_t)3 * CS_EKF_DIM + 3;
    e->P[at] = -1e3;
    e->P[at + CS_EKF_DIM + 1] = -1e3;
    drive(3.01, 4.0);
    uint64_t after = cs_slam_counters(&g_slam)->numeric_failures;
    printf("  numeric failures after the corruption: %llu; the corrupted variance is %g\n", (unsigned long long)after,
           e->P[at]);
    CS_CHECK(after > before);
    CS_CHECK(e->P[at] == -1e3); /* reported, not clamped to a floor */
    cs_pose_estimate_t est;
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &est), CS_OK);
    CS_CHECK(isfinite(est.pose.x_m) && isfinite(est.cov[0][0]));
}

/* One lap of a ring of 1000 cones, four times the joint state: every cone is mapped once, with its own
 * id, no new landmark is refused, and most of the map is frozen. (The scene's odometry drifts metres
 * over the 1.5 km lap, so cones are matched within a wide radius; the accuracy of the map is not the
 * point here, and closing a lap of that drift is the back-end's job.) */
static void thousand_cones_map_without_overflow(void) {
    build(1.0, BIG_CONES, 10.0);
    cs_params_t p;
    start(&p);
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    cs_scene_map_check_t near, wide;
    cs_scene_check_map(&g_scene, &g_slam, 0.5, &near);
    cs_scene_check_map(&g_scene, &g_slam, 1.4, &wide); /* under half the 3 m spacing */
    const cs_ekf_t *e = &g_slam.u.ekf;
    static cs_landmark_t map[CS_MAX_LANDMARKS];
    uint32_t n = map_snapshot(map), same_id = 0;
    for (uint32_t i = 0; i < n; i++) {
        for (uint32_t j = i + 1; j < n; j++) {
            same_id += map[i].id == map[j].id;
        }
    }
    printf("  %u cones, %u frames: map %u (joint %u, frozen %u); within 0.5 m %u, within 1.4 m %u; "
           "overflow %llu, numeric failures %llu, ambiguous %llu\n",
           g_scene.n_cones, frames, n, e->n_lm, e->n_frozen, near.matched, wide.matched,
           (unsigned long long)c->landmark_capacity_overflow, (unsigned long long)c->numeric_failures,
           (unsigned long long)c->ambiguous_ignored);
    CS_CHECK(g_scene.n_cones >= BIG_CONES);
    CS_CHECK_EQ_INT(c->landmark_capacity_overflow, 0);
    CS_CHECK_EQ_INT(c->numeric_failures, 0);
    CS_CHECK(e->n_lm <= p.ekf_max_landmarks);
    CS_CHECK(e->n_frozen + e->n_lm == n);
    CS_CHECK(e->n_frozen >= g_scene.n_cones - p.ekf_max_landmarks - 10);
    CS_CHECK_EQ_INT(same_id, 0);
    CS_CHECK(n >= g_scene.n_cones - 5 && n <= g_scene.n_cones + 5);
}

/* A straight road of cones, and each frame one detection seen once only, at the edge of the field of
 * view, which the next frame no longer covers (a false positive, or a cone glimpsed once). Its
 * tentative landmark is never missed in view, so it used to stay: after 64 of them the buffer was full
 * and every later cone went unmapped (counted as capacity overflow). The oldest now give way. */
static void passed_by_tentatives_do_not_block_new_cones(void) {
    cs_params_t p;
    cs_params_default(&p);
    p.be_enabled = 0;
    CS_REQUIRE(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, (cs_pose_t){0.0, 0.0, 0.0}, 3) == CS_OK);
    const double speed = 10.0, edge = 0.5 * p.obs_fov_rad - 0.02, end_m = 300.0;
    static cs_cone_obs_t cones[CS_MAX_CONES_PER_FRAME];
    for (uint32_t i = 0; i <= (uint32_t)(end_m / speed * 100.0); i++) {
        double t = (double)i / 100.0, x = speed * t;
        cs_odom_sample_t o = {.stamp_us = 1000000 + (cs_time_us_t)i * 10000, .steer_rad = 0.0};
        o.wheel_fl_radps = o.wheel_fr_radps = o.wheel_rl_radps = o.wheel_rr_radps = speed / p.wheel_radius_m;
        CS_IGNORE(cs_slam_add_odometry(&g_slam, &o));
        if (i % 10 != 0) {
            continue;
        }
        uint32_t n = 0, frame = i / 10;
        for (double cx = 5.0 * ceil((x + 2.0) / 5.0); cx < x + 15.0 && n + 1 < CS_MAX_CONES_PER_FRAME; cx += 5.0) {
            cones[n++] = (cs_cone_obs_t){cx - x, 1.6, CS_TAG_BLUE};
            cones[n++] = (cs_cone_obs_t){cx - x, -1.6, CS_TAG_YELLOW};
        }
        double side = frame % 2 ? 1.0 : -1.0;
        cones[n++] = (cs_cone_obs_t){6.0 * cos(edge), side * 6.0 * sin(edge), CS_TAG_UNKNOWN};
        cs_frame_t f = {o.stamp_us, n, cones};
        CS_IGNORE(cs_slam_add_frame(&g_slam, &f));
    }
    uint32_t road = 0, mapped = 0;
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    while (cs_slam_map_next(&g_slam, &it, &lm)) {
        road += lm.confirmed && fabs(fabs(lm.y_m) - 1.6) < 0.3;
    }
    for (double cx = 5.0; cx < end_m - 10.0; cx += 5.0) {
        mapped += 2; /* each seen from 15 m out to 2 m: confirmed well before the end */
    }
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    printf("  road cones mapped %u (%u passed); overflow %llu, removed %llu\n", road, mapped,
           (unsigned long long)c->landmark_capacity_overflow, (unsigned long long)c->landmarks_removed);
    CS_CHECK_EQ_INT(c->landmark_capacity_overflow, 0);
    CS_CHECK(road >= mapped);
    CS_CHECK(road <= mapped + 12u); /* and no duplicates: the rest are the last 25 m's cones */
}

/* ---- adoption ------------------------------------------------------------------------------------ */

static cs_map_lm_t g_lms[CS_MAX_LANDMARKS + 4];
static cs_landmark_t g_before[CS_MAX_LANDMARKS];

static uint32_t map_snapshot(cs_landmark_t *out) {
    cs_map_iter_t it = {0};
    uint32_t n = 0;
    while (n < CS_MAX_LANDMARKS && cs_slam_map_next(&g_slam, &it, &out[n])) {
        n++;
    }
    return n;
}

static bool has_id(const cs_landmark_t *lms, uint32_t n, uint32_t id) {
    for (uint32_t i = 0; i < n; i++) {
        if (lms[i].id == id) {
            return true;
        }
    }
    return false;
}

static cs_map_lm_t map_lm_of(const cs_landmark_t *l) {
    cs_map_lm_t m;
    memset(&m, 0, sizeof m);
    m.slot = l->id % CS_MAX_LANDMARKS;
    m.gen = l->id / CS_MAX_LANDMARKS;
    m.lm.mx_m = l->x_m + 0.01; /* the back-end's correction */
    m.lm.my_m = l->y_m;
    m.lm.pxx_m2 = l->cov_xx_m2;
    m.lm.pxy_m2 = l->cov_xy_m2;
    m.lm.pyy_m2 = l->cov_yy_m2;
    m.lm.n_obs = (uint16_t)l->n_obs;
    m.lm.votes[l->tag == CS_TAG_UNKNOWN ? 0 : (int)l->tag - 1] = 5;
    return m;
}

static void adopt_keeps_and_renews_ids(void) {
    build(1.0, 0, 5.0);
    cs_params_t p;
    start(&p);
    (void)cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    uint32_t n0 = map_snapshot(g_before);
    CS_CHECK(n0 > 10);
    /* All but the last cone (dropped); cone 1 with a stale generation and cone 2 with a slot out of
     * range (both renewed); cone 3 twice (the second copy is a new cone with a new id). */
    uint32_t n = 0;
    for (uint32_t i = 0; i + 1 < n0; i++) {
        g_lms[n++] = map_lm_of(&g_before[i]);
    }
    g_lms[1].gen += 7;
    g_lms[2].slot = CS_MAX_LANDMARKS + 5;
    g_lms[n] = g_lms[3];
    g_lms[n++].lm.mx_m += 50.0;
    cs_pose_estimate_t pose = g_slam.estimate;
    pose.pose.x_m += 0.2;
    cs_ekf_adopt(&g_slam, &pose, g_lms, n, true);
    static cs_landmark_t after[CS_MAX_LANDMARKS];
    uint32_t n1 = map_snapshot(after);
    CS_CHECK_EQ_INT(n1, n);
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_lm, 0);
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_tent, 0);
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_frozen, n);
    CS_CHECK(g_slam.estimate.pose.x_m == pose.pose.x_m && g_slam.estimate.cov[0][0] == pose.cov[0][0]);
    uint32_t kept = 0, fresh = 0;
    for (uint32_t i = 0; i < n0; i++) {
        kept += has_id(after, n1, g_before[i].id);
    }
    for (uint32_t i = 0; i < n1; i++) {
        fresh += !has_id(g_before, n0, after[i].id);
    }
    CS_CHECK_EQ_INT(kept, n0 - 3); /* all but the stale, the out-of-range and the dropped one */
    CS_CHECK_EQ_INT(fresh, 3);     /* the stale, the out-of-range and the duplicate */
    CS_CHECK(!has_id(after, n1, g_before[n0 - 1].id));
    CS_CHECK(!has_id(after, n1, g_before[1].id) && !has_id(after, n1, g_before[2].id));
    CS_CHECK(has_id(after, n1, g_before[3].id));
    cs_landmark_t l;
    CS_CHECK(cs_ekf_landmark(&g_slam, g_before[0].id % CS_MAX_LANDMARKS, &l));
    CS_CHECK(l.x_m == g_before[0].x_m + 0.01 && l.confirmed);
    printf("  %u cones before, %u adopted: %u ids kept, %u new\n", n0, n1, kept, fresh);
}

/* The true map, fixed; the pose starts 0.6 m and 3 degrees off: it converges, and the map never moves. */
typedef struct {
    double sum_sq_m2, max_late_m;
    uint32_t n_late, frames, moved;
} loc_log_t;

static void track_localisation(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                               uint32_t n_cones) {
    (void)stamp_us;
    (void)n_cones;
    loc_log_t *log = ctx;
    if (++log->frames < 30) {
        return; /* converging: the first three seconds */
    }
    double d = hypot(slam->estimate.pose.x_m - truth->x_m, slam->estimate.pose.y_m - truth->y_m);
    log->sum_sq_m2 += d * d;
    log->n_late++;
    log->max_late_m = fmax(log->max_late_m, d);
    if (log->frames % 50 == 0) {
        for (uint32_t i = 0; i < g_scene.n_cones; i++) {
            cs_landmark_t l;
            if (!cs_ekf_landmark(slam, i, &l) || l.x_m != g_lms[i].lm.mx_m || l.y_m != g_lms[i].lm.my_m ||
                l.cov_xx_m2 != g_lms[i].lm.pxx_m2) {
                log->moved++;
            }
        }
    }
}

/* g_lms: the scene's true cones as a known map, each with variance var_m2 on both axes and n_obs
 * observations of its true colour. */
static void scene_as_known_map(double var_m2, uint8_t n_obs) {
    for (uint32_t i = 0; i < g_scene.n_cones; i++) {
        memset(&g_lms[i], 0, sizeof g_lms[i]);
        g_lms[i].slot = CS_SLOT_NONE;
        g_lms[i].lm.mx_m = g_scene.x_m[i];
        g_lms[i].lm.my_m = g_scene.y_m[i];
        g_lms[i].lm.pxx_m2 = g_lms[i].lm.pyy_m2 = var_m2;
        g_lms[i].lm.n_obs = n_obs;
        g_lms[i].lm.votes[(int)g_scene.tag[i] - 1] = n_obs;
    }
}

static void adopt_fixed_map_localises(void) {
    build(1.0, 0, 5.0);
    cs_params_t p;
    start(&p);
    scene_as_known_map(1e-4, 20);
    cs_pose_estimate_t pose;
    memset(&pose, 0, sizeof pose);
    pose.pose = g_scene.start;
    pose.pose.x_m += 0.5;
    pose.pose.y_m -= 0.3;
    pose.pose.yaw_rad += 0.05;
    pose.cov[0][0] = pose.cov[1][1] = 0.5;
    pose.cov[2][2] = 0.01;
    cs_ekf_adopt(&g_slam, &pose, g_lms, g_scene.n_cones, true);
    loc_log_t log = {0, 0, 0, 0, 0};
    (void)cs_scene_run(&g_scene, &g_slam, track_localisation, &log, NULL, NULL, 0);
    double rms = sqrt(log.sum_sq_m2 / log.n_late);
    printf("  localisation on %u fixed cones: pose rms %.3f m, max %.3f m after 3 s; map %u, joint %u; moved %u\n",
           g_scene.n_cones, rms, log.max_late_m, cs_slam_map_count(&g_slam), g_slam.u.ekf.n_lm, log.moved);
    CS_CHECK_EQ_INT(log.moved, 0);
    CS_CHECK(rms < 0.1);
    CS_CHECK(log.max_late_m < 0.3);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), g_scene.n_cones); /* nothing new where everything is mapped */
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_lm, 0);
}

/* Without fix the adopted (frozen) cones re-enter the joint state when seen and are refined there. */
static void adopt_then_keep_mapping(void) {
    build(1.0, 0, 5.0);
    cs_params_t p;
    start(&p);
    scene_as_known_map(0.04, 5);
    cs_ekf_adopt(&g_slam, &g_slam.estimate, g_lms, g_scene.n_cones, false);
    (void)cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    cs_scene_map_check_t mc;
    cs_scene_check_map(&g_scene, &g_slam, 0.3, &mc);
    static cs_landmark_t map[CS_MAX_LANDMARKS];
    uint32_t n = map_snapshot(map), refined = 0;
    for (uint32_t i = 0; i < n; i++) {
        refined += map[i].cov_xx_m2 < 0.01 && map[i].cov_yy_m2 < 0.01 && map[i].n_obs > 5;
    }
    printf("  after adoption without fix: joint %u frozen %u; %u of %u refined; map rms %.3f m, duplicates %u\n",
           g_slam.u.ekf.n_lm, g_slam.u.ekf.n_frozen, refined, n, mc.rms_err_m, mc.duplicates);
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_lm, g_scene.n_cones); /* seen again, they re-entered the joint state ... */
    CS_CHECK(refined >= g_scene.n_cones - 2);            /* ... and were refined there */
    CS_CHECK_EQ_INT(n, g_scene.n_cones);
    CS_CHECK_EQ_INT(mc.duplicates, 0);
    CS_CHECK_EQ_INT(mc.missing, 0);
}

/* ---- time per frame ------------------------------------------------------------------------------- */

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double g_lat_us[20000];

static void time_per_frame_600_cones(void) {
#ifdef CS_TEST_SANITIZED
    printf("  (timing skipped in the sanitizer build)\n");
    return;
#endif
    build(1.0, 600, 10.0);
    cs_params_t p;
    start(&p);
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, now_ns, g_lat_us, 20000);
    uint32_t n = frames < 20000 ? frames : 20000;
    qsort(g_lat_us, n, sizeof g_lat_us[0], cmp_double);
    printf("  EKF per frame at %u cones (joint %u, frozen %u): median %.0f us, p99 %.0f us, max %.0f us "
           "(%u frames, not asserted)\n",
           g_scene.n_cones, g_slam.u.ekf.n_lm, g_slam.u.ekf.n_frozen, g_lat_us[n / 2], g_lat_us[(n * 99) / 100],
           g_lat_us[n - 1], frames);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->landmark_capacity_overflow, 0);
}

CS_TEST_MAIN(CS_CASE(joseph_keeps_p_psd), CS_CASE(forced_numeric_failure_is_counted),
             CS_CASE(thousand_cones_map_without_overflow), CS_CASE(adopt_keeps_and_renews_ids),
             CS_CASE(adopt_fixed_map_localises), CS_CASE(adopt_then_keep_mapping),
             CS_CASE(passed_by_tentatives_do_not_block_new_cones), CS_CASE(time_per_frame_600_cones))
