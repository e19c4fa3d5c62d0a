/* The lap-closure back-end: each factor's Jacobian against numerical differentiation, the profile
 * Cholesky against a dense solve, and the smoother recovering a known lap (poses, cones and a
 * calibration error) from a drifted initial guess, in bounded slices, with the same bits whatever
 * the slice size. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "backend/cs_be.h"
#include "backend/cs_sky.h"
#include "coneslam/cs_slam.h"
#include "cs_filter.h"
#include "cs_math.h"
#include "cs_scene.h"
#include "cs_motion.h"
#include "cs_test.h"

static cs_slam_t g_slam;

static double urand(uint64_t *s) {
    *s = *s * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(*s >> 11) / 9007199254740992.0;
}

static void factor_jacobians_match_numerical(void) {
    uint64_t seed = 7;
    for (int trial = 0; trial < 20; trial++) {
        cs_pose_t xi = {urand(&seed) * 10 - 5, urand(&seed) * 10 - 5, urand(&seed) * 6 - 3};
        cs_pose_t xj = {xi.x_m + urand(&seed) * 2, xi.y_m + urand(&seed) * 2, xi.yaw_rad + urand(&seed) - 0.5};
        cs_motion_t z;
        cs_motion_identity(&z);
        z.dx_m = 1.1, z.dy_m = 0.2, z.dyaw_rad = 0.3, z.dist_m = 1.2, z.dt_s = 0.1;
        double cal[CS_BE_CAL_N] = {0.01, -0.002, 0.03, 0.004}, e[3], ji[3][3], jj[3][3], jc[3][CS_BE_CAL_N];
        const double dke = 7.5;
        cs_be_between(&xi, &xj, &z, dke, cal, e, ji, jj, jc);
        const double h = 1e-6;
        for (int c = 0; c < 6 + CS_BE_CAL_N; c++) {
            cs_pose_t a = xi, b = xj;
            double ca[CS_BE_CAL_N], ep[3], em[3], t1[3][3], t2[3][3], t3[3][CS_BE_CAL_N];
            memcpy(ca, cal, sizeof ca);
            double *v = c < 3   ? (c == 0   ? &a.x_m
                                   : c == 1 ? &a.y_m
                                            : &a.yaw_rad)
                        : c < 6 ? (c == 3   ? &b.x_m
                                   : c == 4 ? &b.y_m
                                            : &b.yaw_rad)
                                : &ca[c - 6];
            double v0 = *v;
            *v = v0 + h;
            cs_be_between(&a, &b, &z, dke, ca, ep, t1, t2, t3);
            *v = v0 - h;
            cs_be_between(&a, &b, &z, dke, ca, em, t1, t2, t3);
            for (int r = 0; r < 3; r++) {
                double num = (ep[r] - em[r]) / (2 * h);
                double ana = c < 3 ? ji[r][c] : c < 6 ? jj[r][c - 3] : jc[r][c - 6];
                CS_CHECK_NEAR(ana, num, 1e-6);
            }
        }
        cs_be_obs_t o = {3.0, 1.0, 3.1623, 0.3218, 0, 0, 0};
        double mx = xi.x_m + 4, my = xi.y_m - 2, e2[2], jx[2][3], jm[2][2];
        cs_be_rangebearing(&xi, mx, my, &o, e2, jx, jm);
        for (int c = 0; c < 5; c++) {
            cs_pose_t a = xi;
            double m[2] = {mx, my}, ep[2], em[2], t1[2][3], t2[2][2];
            double *v = c == 0 ? &a.x_m : c == 1 ? &a.y_m : c == 2 ? &a.yaw_rad : &m[c - 3];
            double v0 = *v;
            *v = v0 + h;
            cs_be_rangebearing(&a, m[0], m[1], &o, ep, t1, t2);
            *v = v0 - h;
            cs_be_rangebearing(&a, m[0], m[1], &o, em, t1, t2);
            for (int r = 0; r < 2; r++) {
                double ana = c < 3 ? jx[r][c] : jm[r][c - 3];
                CS_CHECK_NEAR(ana, (ep[r] - em[r]) / (2 * h), 1e-6);
            }
        }
    }
}

/* A random SPD matrix with a band and a corner block (a ring): profile solve vs dense elimination. */
#define SKY_N 60
static void profile_cholesky_matches_dense_solve(void) {
    static double a[SKY_N][SKY_N], h[SKY_N * SKY_N], b[SKY_N], x[SKY_N];
    static uint32_t fc[SKY_N], rp[SKY_N + 1];
    uint64_t seed = 3;
    memset(a, 0, sizeof a);
    for (int i = 0; i < SKY_N; i++) {
        for (int j = 0; j <= i; j++) {
            bool nz = i - j <= 4 || (i >= SKY_N - 5 && j < 5);
            if (nz) {
                a[i][j] = a[j][i] = urand(&seed) - 0.5;
            }
        }
        a[i][i] = 10.0 + urand(&seed);
        b[i] = urand(&seed) - 0.5;
    }
    for (int i = 0; i < SKY_N; i++) {
        fc[i] = (uint32_t)i;
        for (int j = 0; j < i; j++) {
            if (a[i][j] != 0.0) {
                fc[i] = (uint32_t)j;
                break;
            }
        }
    }
    uint32_t n = cs_sky_layout(SKY_N, fc, rp, SKY_N * SKY_N);
    CS_CHECK(n > 0);
    for (uint32_t i = 0; i < SKY_N; i++) {
        for (uint32_t j = fc[i]; j <= i; j++) {
            *cs_sky_at(h, rp, fc, i, j) = a[i][j];
        }
    }
    uint32_t cursor = 0;
    double work = 0.0;
    int calls = 0;
    cs_status_t st;
    do {
        st = cs_sky_factor(h, rp, fc, SKY_N, &cursor, 50.0, &work); /* tiny slices */
        calls++;
    } while (st == CS_E_FULL && calls < 10000);
    CS_CHECK_EQ_INT(st, CS_OK);
    CS_CHECK(calls > 5);
    memcpy(x, b, sizeof x);
    cs_sky_solve(h, rp, fc, SKY_N, x);
    for (int i = 0; i < SKY_N; i++) {
        double r = -b[i];
        for (int j = 0; j < SKY_N; j++) {
            r += a[i][j] * x[j];
        }
        CS_CHECK_NEAR(r, 0.0, 1e-12);
    }
    /* Not positive definite: a status, not a NaN. */
    *cs_sky_at(h, rp, fc, 0, 0) = -1.0;
    cursor = 0;
    CS_CHECK_EQ_INT(cs_sky_factor(h, rp, fc, SKY_N, &cursor, 1e9, &work), CS_E_NUMERIC);
}

/* ---- a known lap --------------------------------------------------------------------------- */

#define LAP_KF 240
#define LAP_CONES 80
#define LAP_R 30.0

static cs_pose_t lap_truth(uint32_t k) {
    double a = 2.0 * 3.14159265358979323846 * (double)k / LAP_KF;
    cs_pose_t p = {LAP_R * cs_cos(a), LAP_R * cs_sin(a), cs_wrap_pi(a + 1.5707963267948966)};
    return p;
}

static void cone_truth(uint32_t i, double *x, double *y) {
    double a = 2.0 * 3.14159265358979323846 * (double)(i / 2) / (LAP_CONES / 2);
    double r = (i % 2) ? LAP_R + 2.0 : LAP_R - 2.0;
    *x = r * cs_cos(a);
    *y = r * cs_sin(a);
}

/* Fills the record of 1.2 laps (the last 0.2 re-observing the first cones) with exact detections and
 * odometry whose yaw carries a gyro bias; the initial guess is the dead reckoning. */
static void build_lap(cs_slam_t *slam, double gyro_bias_radps) {
    cs_params_t p;
    cs_params_default(&p);
    p.be_enabled = 0; /* the test drives the back-end itself */
    /* The lap carries a gyro bias the online calibration never saw: free the heading-rate residuals
     * (the defaults hold them at the online values, see docs/backend.md). */
    p.be_gyro_bias_sigma_radps = 0.005;
    p.be_curvature_sigma_radpm = 0.002;
    CS_CHECK_EQ_INT(cs_slam_init(slam, CS_ALGO_EKF, &p, lap_truth(0), 1), CS_OK);
    slam->params.be_enabled = 1;
    cs_be_t *be = &slam->be;
    uint32_t n_kf = LAP_KF + LAP_KF / 5;
    be->n_kf = 0;
    be->n_obs = 0;
    be->n_lm = LAP_CONES;
    for (uint32_t i = 0; i < LAP_CONES; i++) {
        memset(&be->lm[i], 0, sizeof be->lm[i]);
        be->lm[i].merged_into = CS_SLOT_NONE;
        be->lm[i].fe_id = i;
        be->lm[i].votes[i % 2] = 1;
    }
    cs_pose_t dr = lap_truth(0);
    for (uint32_t k = 0; k < n_kf; k++) {
        cs_be_kf_t *kf = &be->kf[be->n_kf++];
        memset(kf, 0, sizeof *kf);
        cs_pose_t t = lap_truth(k);
        cs_motion_identity(&kf->odo);
        if (k > 0) {
            cs_pose_t tp = lap_truth(k - 1);
            double s, c;
            cs_sincos(tp.yaw_rad, &s, &c);
            double dx = t.x_m - tp.x_m, dy = t.y_m - tp.y_m;
            kf->odo.dx_m = c * dx + s * dy;
            kf->odo.dy_m = -s * dx + c * dy;
            kf->odo.dt_s = 0.1;
            kf->odo.dyaw_rad = cs_wrap_pi(t.yaw_rad - tp.yaw_rad) + gyro_bias_radps * kf->odo.dt_s;
            kf->odo.dist_m = cs_sqrt(dx * dx + dy * dy);
            kf->odo.turn_rad = fabs(kf->odo.dyaw_rad);
            dr = cs_pose_apply(dr, &kf->odo);
        }
        kf->fe_pose = k == 0 ? t : dr;
        kf->pose = kf->fe_pose;
        kf->travel_m = k * 0.785;
        kf->obs_first = be->n_obs;
        for (uint32_t i = 0; i < LAP_CONES; i++) {
            double cx, cy;
            cone_truth(i, &cx, &cy);
            double s, c;
            cs_sincos(t.yaw_rad, &s, &c);
            double ox = c * (cx - t.x_m) + s * (cy - t.y_m), oy = -s * (cx - t.x_m) + c * (cy - t.y_m);
            if (ox < 0.5 || ox * ox + oy * oy > 15.0 * 15.0) {
                continue;
            }
            cs_be_obs_t *o = &be->obs[be->n_obs++];
            o->x_m = ox, o->y_m = oy, o->range_m = cs_sqrt(ox * ox + oy * oy), o->kf = k, o->lm = i;
            o->bearing_rad = cs_atan2(oy, ox);
            kf->n_obs++;
            if (be->lm[i].n_obs++ == 0) {
                be->lm[i].first_kf = k;
                /* The cone where dead reckoning puts it. */
                cs_sincos(kf->pose.yaw_rad, &s, &c);
                be->lm[i].x_m = kf->pose.x_m + c * ox - s * oy;
                be->lm[i].y_m = kf->pose.y_m + s * ox + c * oy;
            }
            be->lm[i].last_kf = k;
        }
    }
    be->phase = CS_BE_PREPARE;
    be->merge_rounds = 0;
    be->status.mode = CS_MODE_CLOSING;
}

static uint32_t solve_to_end(cs_slam_t *slam, double work_per_frame) {
    slam->params.be_work_per_frame = work_per_frame;
    slam->params.be_max_iterations = 30;
    uint32_t slices = 0;
    while (!cs_be_solve_slice(slam) && slam->be.phase != CS_BE_IDLE && slices < 100000) {
        slices++;
    }
    return slices;
}

static void smoother_recovers_a_known_lap(void) {
    const double bias = 0.004;
    build_lap(&g_slam, bias);
    double drift_x = g_slam.be.kf[LAP_KF].pose.x_m - lap_truth(LAP_KF).x_m;
    double drift_y = g_slam.be.kf[LAP_KF].pose.y_m - lap_truth(LAP_KF).y_m;
    CS_CHECK(drift_x * drift_x + drift_y * drift_y > 1.0); /* the guess is metres off */
    (void)solve_to_end(&g_slam, 1e12);
    CS_CHECK_EQ_INT(g_slam.be.phase, CS_BE_DONE);
    double max_err = 0.0;
    for (uint32_t k = 0; k < g_slam.be.n_kf; k++) {
        cs_pose_t t = lap_truth(k), x = g_slam.be.kf[k].pose;
        double e = cs_sqrt((t.x_m - x.x_m) * (t.x_m - x.x_m) + (t.y_m - x.y_m) * (t.y_m - x.y_m));
        max_err = e > max_err ? e : max_err;
    }
    printf("  lap: %u keyframes, %u cones, %u observations, %u iterations, max pose error %.2e m, bias %.6f\n",
           g_slam.be.n_kf, g_slam.be.n_lm, g_slam.be.n_obs, g_slam.be.status.iterations, max_err, g_slam.be.calib[0]);
    CS_CHECK(max_err < 1e-3);
    /* At constant speed a gyro bias and a curvature error turn the car alike: their sum is what the
     * data fixes (0.1 s and 0.785 m per keyframe). */
    CS_CHECK_NEAR(g_slam.be.calib[0] * 0.1 - g_slam.be.calib[1] * 0.785, bias * 0.1, 1e-6);
    for (uint32_t i = 0; i < LAP_CONES; i++) {
        double cx, cy;
        cone_truth(i, &cx, &cy);
        CS_CHECK_NEAR(g_slam.be.lm[i].x_m, cx, 1e-3);
        CS_CHECK_NEAR(g_slam.be.lm[i].y_m, cy, 1e-3);
    }
}

/* The front end's gyro bias was 0.01 rad/s off (and unsure: sigma 0.01) for the lap's first 2 s, then
 * right (sigma 1e-4); the calibration knows the truth at the solve. Without the heading fix the smoother
 * takes those 2 s of heading error for odometry noise spread over the lap (metres off); with it each
 * stretch is re-corrected with the blended bias, and the lap comes out right to millimetres. */
static double solve_with_an_early_bias_error(uint32_t heading_fix) {
    build_lap(&g_slam, 0.0);
    g_slam.params.be_gyro_bias_sigma_radps = 1e-6; /* held: only the heading fix can mend it */
    g_slam.params.be_curvature_sigma_radpm = 1e-6;
    g_slam.params.be_heading_fix = heading_fix;
    g_slam.calib.x[CS_CAL_GYRO_BIAS] = 0.0;
    g_slam.calib.P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS] = 1e-8;
    cs_be_t *be = &g_slam.be;
    cs_pose_t dr = be->kf[0].pose;
    for (uint32_t k = 1; k < be->n_kf; k++) {
        cs_be_kf_t *kf = &be->kf[k];
        kf->stamp_us = (cs_time_us_t)k * 100000;
        bool early = (double)k * kf->odo.dt_s <= 2.0;
        double b_used = early ? 0.01 : 0.0, v_used = early ? 1e-4 : 1e-8;
        /* Integrated gyro - b_used (the true bias 0): the heading and, by half of it, the chord turn. */
        double err = -b_used * kf->odo.dt_s, sn = sin(0.5 * err), cn = cos(0.5 * err), dx = kf->odo.dx_m;
        kf->odo.dx_m = cn * dx - sn * kf->odo.dy_m;
        kf->odo.dy_m = sn * dx + cn * kf->odo.dy_m;
        kf->odo.dyaw_rad += err;
        kf->odo.gyro_bias_int_rad = b_used * kf->odo.dt_s;
        kf->odo.gyro_bias_dt_s = kf->odo.dt_s;
        kf->odo.gyro_bias_var_int_rad2ps = v_used * kf->odo.dt_s;
        dr = cs_pose_apply(dr, &kf->odo);
        kf->fe_pose = kf->pose = dr;
    }
    cs_be_heading_fix(&g_slam);
    (void)solve_to_end(&g_slam, 1e12);
    double max_err = 0.0;
    for (uint32_t k = 0; k < be->n_kf; k++) {
        cs_pose_t t = lap_truth(k), x = be->kf[k].pose;
        double e = cs_sqrt((t.x_m - x.x_m) * (t.x_m - x.x_m) + (t.y_m - x.y_m) * (t.y_m - x.y_m));
        max_err = e > max_err ? e : max_err;
    }
    return max_err;
}

static void heading_fix_undoes_an_early_bias_error(void) {
    double without = solve_with_an_early_bias_error(0), with = solve_with_an_early_bias_error(1);
    printf("  max pose error over the lap: %.3f m without the heading fix, %.2e m with it\n", without, with);
    CS_CHECK(without > 0.5);
    CS_CHECK(with < 0.01); /* what is left: the blend keeps a trace of the early estimate (v_T + q tau > 0) */
}

static void slices_give_the_same_bits(void) {
    static cs_pose_t one[LAP_KF * 2];
    build_lap(&g_slam, 0.002);
    uint32_t s1 = solve_to_end(&g_slam, 1e12);
    for (uint32_t k = 0; k < g_slam.be.n_kf; k++) {
        one[k] = g_slam.be.kf[k].pose;
    }
    build_lap(&g_slam, 0.002);
    uint32_t s2 = solve_to_end(&g_slam, 2e4);
    printf("  slices: %u at an unbounded budget, %u at 2e4 multiply-adds\n", s1 + 1, s2 + 1);
    CS_CHECK(s2 > 10 * (s1 + 1));
    for (uint32_t k = 0; k < g_slam.be.n_kf; k++) {
        CS_CHECK(memcmp(&one[k], &g_slam.be.kf[k].pose, sizeof one[k]) == 0);
    }
}

/* An autocross ends standing a few metres past the line. The search runs every few keyframes, and a
 * car at rest makes none, so the closure the run-out allows used to be missed: it is searched at once
 * when the car has stood still for a second with keyframes unsearched, or at the end of input. */
static cs_scene_t g_ring;

static void drive_one_lap(double run_out_m) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.centre_radius_m = 25.0;
    cfg.laps = 1.0 + run_out_m / (2.0 * CS_PI * cfg.centre_radius_m);
    cs_scene_build(&g_ring, &cfg);
    cs_params_t p;
    cs_scene_params(&g_ring, &p);
    CS_REQUIRE(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, g_ring.start, 3) == CS_OK);
    (void)cs_scene_run(&g_ring, &g_slam, NULL, NULL, NULL, NULL, 0);
}

/* Stands still for seconds_s after the drive: zero wheel speeds, and the view from where the car stopped. */
static void stand(double seconds_s) {
    double t_end = g_ring.cfg.laps * 2.0 * CS_PI * g_ring.cfg.centre_radius_m / g_ring.cfg.speed_mps;
    cs_pose_t at = cs_scene_truth(&g_ring, t_end);
    static cs_cone_obs_t cones[CS_MAX_CONES_PER_FRAME];
    uint32_t n = 0;
    for (uint32_t k = 0; k < g_ring.n_cones && n < CS_MAX_CONES_PER_FRAME; k++) {
        double dx = g_ring.x_m[k] - at.x_m, dy = g_ring.y_m[k] - at.y_m, c = cos(at.yaw_rad), s = sin(at.yaw_rad);
        double vx = c * dx + s * dy, vy = -s * dx + c * dy;
        if (hypot(vx, vy) < g_ring.cfg.max_range_m && hypot(vx, vy) > 1.0 &&
            fabs(atan2(vy, vx)) < 0.5 * g_ring.cfg.fov_rad) {
            cones[n++] = (cs_cone_obs_t){vx, vy, g_ring.tag[k]};
        }
    }
    cs_time_us_t t0 = 1000000 + (cs_time_us_t)llround(t_end * 1e6);
    for (uint32_t i = 1; i <= (uint32_t)(seconds_s * 100.0); i++) {
        cs_odom_sample_t o = {.stamp_us = t0 + (cs_time_us_t)i * 10000};
        CS_IGNORE(cs_slam_add_odometry(&g_slam, &o));
        if (i % 10 == 0) {
            cs_frame_t f = {o.stamp_us, n, cones};
            CS_IGNORE(cs_slam_add_frame(&g_slam, &f));
        }
    }
}

static uint32_t closures(void) {
    cs_backend_status_t st = {0};
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &st), CS_OK);
    return st.closures_accepted;
}

static void a_lap_ending_at_rest_is_closed(void) {
    drive_one_lap(8.0);
    uint32_t driving = closures();
    stand(0.5);
    uint32_t half_second = closures();
    stand(1.5);
    uint32_t at_rest = closures();
    printf("  closures accepted: after the drive %u, 0.5 s at rest %u, 1.5 s at rest %u\n", driving, half_second,
           at_rest);
    CS_CHECK_EQ_INT(driving, 0); /* the case this covers: the periodic search did not reach the run-out */
    CS_CHECK_EQ_INT(at_rest, 1);
    drive_one_lap(8.0);
    CS_CHECK_EQ_INT(cs_slam_finish(&g_slam), CS_OK);
    printf("  closures accepted at the end of input: %u\n", closures());
    CS_CHECK_EQ_INT(closures(), 1);
}

/* A lap on which the filter's pose drifts 1.5 m and 1.2 degrees off between half a lap and 0.9 lap: the car comes back to the start metres from where the filter thinks it is. The accepted closure moves the filter's pose by its correction at once (be_closure_jump),
 * so that while the solve runs the next lap meets the cones mapped at its start instead of founding
 * them again from the drifted pose; the adoption afterwards takes the jump out of what it carries over. */
typedef struct {
    bool seen_closing;
    double closing_err_m; /* pose error at the first frame in CLOSING */
    double max_closing_err_m;
} jump_probe_t;

static void jump_cb(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth, uint32_t n_cones) {
    (void)stamp_us, (void)n_cones;
    jump_probe_t *jp = ctx;
    double travel = slam->be.kf[slam->be.n_kf - 1].travel_m, lap = 2.0 * CS_PI * g_ring.cfg.centre_radius_m;
    if (travel > 0.5 * lap && travel < 0.9 * lap) {
        /* 1.5 m and 1.2 degrees over 0.4 lap, a step per frame (the test's own filter: it may move it). Not
         * near the cone spacing (3 m): a ring shifted by one spacing matches itself, and the search refuses
         * that closure as ambiguous, as it should. */
        double f = 1.0 / (0.4 * lap / (g_ring.cfg.speed_mps / g_ring.cfg.frame_hz));
        cs_filter_move_pose((cs_slam_t *)slam, 0.021 * f, 1.2 * f, -0.9 * f);
    }
    if (slam->be.status.mode != CS_MODE_CLOSING) {
        return;
    }
    cs_pose_estimate_t e;
    CS_IGNORE(cs_slam_get_pose(slam, &e));
    double err = hypot(e.pose.x_m - truth->x_m, e.pose.y_m - truth->y_m);
    if (!jp->seen_closing) {
        jp->seen_closing = true;
        jp->closing_err_m = err;
    }
    jp->max_closing_err_m = err > jp->max_closing_err_m ? err : jp->max_closing_err_m;
}

static void closure_jump_run(cs_algorithm_t algo, uint32_t jump, jump_probe_t *jp, cs_scene_map_check_t *mc,
                             cs_backend_status_t *st) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.centre_radius_m = 25.0;
    cfg.laps = 1.6;
    cs_scene_build(&g_ring, &cfg);
    cs_params_t p;
    cs_scene_params(&g_ring, &p);
    p.be_closure_jump = jump;
    CS_REQUIRE(cs_slam_init(&g_slam, algo, &p, g_ring.start, 5) == CS_OK);
    memset(jp, 0, sizeof *jp);
    (void)cs_scene_run(&g_ring, &g_slam, jump_cb, jp, NULL, NULL, 0);
    CS_CHECK_EQ_INT(cs_slam_finish(&g_slam), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, st), CS_OK);
    cs_scene_check_map(&g_ring, &g_slam, 0.5, mc);
}

static void closure_jump_puts_the_filter_on_the_start_map(void) {
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        jump_probe_t off, on;
        cs_scene_map_check_t moff, mon;
        cs_backend_status_t soff, son;
        closure_jump_run(algo, 0, &off, &moff, &soff);
        closure_jump_run(algo, 1, &on, &mon, &son);
        printf("  %s: closure shift %.2f m; pose error while solving (first/worst) without the jump %.2f/%.2f m, "
               "with it %.2f/%.2f m; map within 0.5 m %u/%u (%u duplicates) and %u/%u (%u)\n",
               a == 0 ? "fastslam2" : "ekf", son.closure_shift_m, off.closing_err_m, off.max_closing_err_m,
               on.closing_err_m, on.max_closing_err_m, moff.matched, g_ring.n_cones, moff.duplicates, mon.matched,
               g_ring.n_cones, mon.duplicates);
        CS_CHECK_EQ_INT(son.closures_accepted, 1);
        CS_CHECK(on.seen_closing);
        CS_CHECK(son.closure_shift_m > 1.0);
        CS_CHECK(off.closing_err_m > 1.0);
        CS_CHECK(on.max_closing_err_m < 0.3);
        CS_CHECK(mon.matched >= moff.matched);
        CS_CHECK_EQ_INT(mon.duplicates, 0);
    }
}

CS_TEST_MAIN(CS_CASE(factor_jacobians_match_numerical), CS_CASE(profile_cholesky_matches_dense_solve),
             CS_CASE(smoother_recovers_a_known_lap), CS_CASE(slices_give_the_same_bits),
             CS_CASE(heading_fix_undoes_an_early_bias_error), CS_CASE(a_lap_ending_at_rest_is_closed),
             CS_CASE(closure_jump_puts_the_filter_on_the_start_map))
