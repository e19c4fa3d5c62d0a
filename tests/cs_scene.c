#include "cs_scene.h"

#include <math.h>
#include <string.h>

#include "cs_rng.h"

#define PI 3.14159265358979323846

void cs_scene_default_config(cs_scene_config_t *cfg) {
    memset(cfg, 0, sizeof *cfg);
    cfg->centre_radius_m = 15.0;
    cfg->width_m = 4.0;
    cfg->spacing_m = 3.0;
    cfg->speed_mps = 5.0;
    cfg->laps = 2.0;
    cfg->odom_hz = 100.0;
    cfg->frame_hz = 10.0;
    cfg->sigma_range_m = 0.05;
    cfg->sigma_bearing_rad = 0.01;
    cfg->sigma_wheel_radps = 0.05;
    cfg->sigma_steer_rad = 0.002;
    cfg->max_range_m = 12.0;
    cfg->fov_rad = 2.0;
    cfg->max_cones_per_frame = 64;
    cfg->seed = 1;
}

void cs_scene_config_for_cones(cs_scene_config_t *cfg, uint32_t n_cones) {
    /* Two boundaries; the circumference at the centre line carries n/2 spacings. */
    cfg->centre_radius_m = (double)n_cones * 0.5 * cfg->spacing_m / (2.0 * PI);
}

void cs_scene_build(cs_scene_t *scene, const cs_scene_config_t *cfg) {
    memset(scene, 0, sizeof *scene);
    scene->cfg = *cfg;
    uint32_t n = 0;
    for (int side = 0; side < 2 && n < CS_SCENE_MAX_CONES; side++) {
        double r = cfg->centre_radius_m + (side == 0 ? -0.5 : 0.5) * cfg->width_m;
        uint32_t k = (uint32_t)floor(2.0 * PI * r / cfg->spacing_m + 0.5);
        for (uint32_t i = 0; i < k && n < CS_SCENE_MAX_CONES; i++) {
            double a = 2.0 * PI * (double)i / (double)k;
            scene->x_m[n] = r * cos(a);
            scene->y_m[n] = r * sin(a);
            scene->tag[n] = side == 0 ? CS_TAG_BLUE : CS_TAG_YELLOW;
            n++;
        }
    }
    scene->n_cones = n;
    scene->start = cs_scene_truth(scene, 0.0);
}

cs_pose_t cs_scene_truth(const cs_scene_t *scene, double t_s) {
    double rc = scene->cfg.centre_radius_m;
    double a = scene->cfg.speed_mps * t_s / rc; /* angle travelled, counter-clockwise from +x */
    cs_pose_t p;
    p.x_m = rc * cos(a);
    p.y_m = rc * sin(a);
    p.yaw_rad = atan2(sin(a + 0.5 * PI), cos(a + 0.5 * PI));
    return p;
}

void cs_scene_params(const cs_scene_t *scene, cs_params_t *p) {
    cs_params_default(p);
    p->obs_sigma_range_m = scene->cfg.sigma_range_m;
    p->obs_sigma_bearing_rad = scene->cfg.sigma_bearing_rad;
    p->obs_max_range_m = scene->cfg.max_range_m;
    p->obs_fov_rad = scene->cfg.fov_rad;
    /* The scene's odometry has no slip, quantisation or calibration error (wheel sigma 0.05 rad/s,
     * steering 0.002 rad): a hundredth of the default motion variances (a tenth of the sigmas)
     * matches it; an over-stated process noise lets particles random-walk between sparse
     * observations. */
    p->noise_along_m2_per_m *= 0.01;
    p->noise_along_slip_m2_per_m_mps2 *= 0.01;
    p->noise_cross_m2_per_m *= 0.01;
    p->noise_yaw_rad2_per_m *= 0.01;
    p->noise_yaw_rad2_per_s *= 0.01;
    p->noise_yaw_rad2_per_rad *= 0.01;
}

static uint64_t frame_index_time_us(double t_s) {
    return (uint64_t)llround(t_s * 1e6);
}

uint32_t cs_scene_run(const cs_scene_t *scene, cs_slam_t *slam, cs_scene_frame_cb_t cb, void *ctx,
                      cs_scene_clock_cb_t clock_ns, double *latencies_us, uint32_t max_latencies) {
    const cs_scene_config_t *cfg = &scene->cfg;
    const cs_params_t *p = &slam->params;
    cs_rng_t rng;
    cs_rng_seed(&rng, cfg->seed);
    double duration_s = cfg->laps * 2.0 * PI * cfg->centre_radius_m / cfg->speed_mps;
    double steer = atan(p->wheelbase_m / cfg->centre_radius_m);
    /* Each wheel rolls at its own distance from the turn centre (rigid body about the rear axle). */
    double rate = cfg->speed_mps / cfg->centre_radius_m;
    double half_t = 0.5 * p->track_width_m;
    double rl_w = (cfg->speed_mps - rate * half_t) / p->wheel_radius_m;
    double rr_w = (cfg->speed_mps + rate * half_t) / p->wheel_radius_m;
    double fl_w = hypot(cfg->speed_mps - rate * half_t, rate * p->wheelbase_m) / p->wheel_radius_m;
    double fr_w = hypot(cfg->speed_mps + rate * half_t, rate * p->wheelbase_m) / p->wheel_radius_m;
    const cs_time_us_t t0_us = 1000000; /* stamps start at 1 s */
    uint64_t n_odom = (uint64_t)(duration_s * cfg->odom_hz);
    double frame_dt = 1.0 / cfg->frame_hz;
    double next_frame_s = frame_dt;
    uint32_t frames = 0;
    static cs_cone_obs_t cones[CS_SCENE_MAX_CONES];
    static double dist2[CS_SCENE_MAX_CONES];
    for (uint64_t i = 0; i <= n_odom; i++) {
        double t = (double)i / cfg->odom_hz;
        cs_odom_sample_t o;
        memset(&o, 0, sizeof o);
        o.stamp_us = t0_us + (cs_time_us_t)frame_index_time_us(t);
        o.wheel_fl_radps = fl_w + cfg->sigma_wheel_radps * cs_rng_gauss(&rng);
        o.wheel_fr_radps = fr_w + cfg->sigma_wheel_radps * cs_rng_gauss(&rng);
        o.wheel_rl_radps = rl_w + cfg->sigma_wheel_radps * cs_rng_gauss(&rng);
        o.wheel_rr_radps = rr_w + cfg->sigma_wheel_radps * cs_rng_gauss(&rng);
        o.steer_rad = steer + cfg->sigma_steer_rad * cs_rng_gauss(&rng);
        cs_status_t ost = cs_slam_add_odometry(slam, &o);
        (void)ost; /* rejections are counted by the core; tests read the counters */
        /* A frame whose stamp the odometry now covers. */
        while (next_frame_s <= t + 1e-9) {
            cs_pose_t truth = cs_scene_truth(scene, next_frame_s);
            double c = cos(truth.yaw_rad), s = sin(truth.yaw_rad);
            uint32_t n = 0;
            for (uint32_t k = 0; k < scene->n_cones; k++) {
                double dx = scene->x_m[k] - truth.x_m, dy = scene->y_m[k] - truth.y_m;
                double vx = c * dx + s * dy, vy = -s * dx + c * dy;
                double r = sqrt(vx * vx + vy * vy), b = atan2(vy, vx);
                if (r > cfg->max_range_m || r < 1.0 || fabs(b) > 0.5 * cfg->fov_rad) {
                    continue;
                }
                double rn = r + cfg->sigma_range_m * cs_rng_gauss(&rng);
                double bn = b + cfg->sigma_bearing_rad * cs_rng_gauss(&rng);
                /* Keep the nearest max_cones_per_frame (insertion by distance). */
                uint32_t pos = n;
                if (n == cfg->max_cones_per_frame) {
                    if (r >= dist2[n - 1]) {
                        continue;
                    }
                    pos = n - 1;
                } else {
                    n++;
                }
                while (pos > 0 && dist2[pos - 1] > r) {
                    dist2[pos] = dist2[pos - 1];
                    cones[pos] = cones[pos - 1];
                    pos--;
                }
                dist2[pos] = r;
                cones[pos].x_m = rn * cos(bn);
                cones[pos].y_m = rn * sin(bn);
                cones[pos].tag = scene->tag[k];
            }
            cs_frame_t f = {t0_us + (cs_time_us_t)frame_index_time_us(next_frame_s), n, cones};
            uint64_t a = clock_ns ? clock_ns() : 0;
            cs_status_t fst = cs_slam_add_frame(slam, &f);
            (void)fst;
            uint64_t b2 = clock_ns ? clock_ns() : 0;
            if (latencies_us != NULL && frames < max_latencies) {
                latencies_us[frames] = (double)(b2 - a) * 1e-3;
            }
            frames++;
            if (cb != NULL) {
                cb(ctx, slam, f.stamp_us, &truth, n);
            }
            next_frame_s += frame_dt;
        }
    }
    return frames;
}

void cs_scene_check_map(const cs_scene_t *scene, const cs_slam_t *slam, double tol_m, cs_scene_map_check_t *out) {
    memset(out, 0, sizeof *out);
    static cs_landmark_t lms[CS_MAX_LANDMARKS];
    uint32_t n = 0;
    cs_map_iter_t it = {0};
    while (n < CS_MAX_LANDMARKS && cs_slam_map_next(slam, &it, &lms[n])) {
        n++;
    }
    double sum2 = 0.0;
    for (uint32_t k = 0; k < scene->n_cones; k++) {
        double best = HUGE_VAL;
        uint32_t near = 0;
        for (uint32_t i = 0; i < n; i++) {
            double d = hypot(lms[i].x_m - scene->x_m[k], lms[i].y_m - scene->y_m[k]);
            if (d < best) {
                best = d;
            }
            if (d < 2.0 * tol_m) {
                near++;
            }
        }
        if (best <= tol_m) {
            out->matched++;
            sum2 += best * best;
            if (best > out->max_err_m) {
                out->max_err_m = best;
            }
        } else {
            out->missing++;
        }
        if (near > 1) {
            out->duplicates += near - 1;
        }
    }
    for (uint32_t i = 0; i < n; i++) {
        double best = HUGE_VAL;
        for (uint32_t k = 0; k < scene->n_cones; k++) {
            double d = hypot(lms[i].x_m - scene->x_m[k], lms[i].y_m - scene->y_m[k]);
            if (d < best) {
                best = d;
            }
        }
        if (best > tol_m) {
            out->spurious++;
        }
    }
    out->rms_err_m = out->matched ? sqrt(sum2 / out->matched) : 0.0;
}
