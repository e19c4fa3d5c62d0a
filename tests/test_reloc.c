/* Known maps and re-localisation (cs_slam_load_map, src/backend/cs_reloc.c): a start at the hint
 * localises from the first frame; a car anywhere on the map, or 10 m / 0.5 rad from its hint, is
 * found; a map of another track is not found (reported, map untouched); bad arguments; ids and the
 * calibration kept; no heap; the same bits twice; and the pose RMSE of a known-map start on a
 * skidpad-like and an acceleration-like scene (the bar: 0.1 m).
 *
 * The scenes are paths of constant-curvature segments (the circle of cs_scene.c is symmetric under
 * every rotation, so a global search on it is ambiguous by design: it serves as "another track").
 * RELOC_DEBUG=1 in the environment prints every frame held for the search. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_math.h"
#include "cs_rng.h"
#include "cs_scene.h"
#include "cs_test.h"

#define PI 3.14159265358979323846
#define MAX_SEG 16
#define MAX_CONES 1024

#if !defined(CS_TEST_SANITIZED)
#include "cs_heapcount.h"
#endif

/* ---- scenes ------------------------------------------------------------------------------------ */

/* The scenes are computed with the core's own transcendentals (cs_math.h), not libm's, so that their
 * inputs to the core have the same bits on every machine and the printed pose bits can be compared
 * between x86 and aarch64 (libm's sin/cos/atan2 may differ in the last bit). */
static double hyp(double x, double y) {
    return cs_sqrt(x * x + y * y);
}

static double atan1(double x) {
    return cs_atan2(x, 1.0);
}

typedef struct {
    double len_m;
    double kappa_pm; /* curvature, positive to the left */
} seg_t;

typedef struct {
    uint32_t n_seg;
    seg_t seg[MAX_SEG];
    cs_pose_t seg_start[MAX_SEG];
    double seg_s0[MAX_SEG];
    double total_m;
    bool closed;
    uint32_t n_cones;
    double x_m[MAX_CONES], y_m[MAX_CONES];
    cs_tag_t tag[MAX_CONES];
} track_t;

static track_t g_track, g_other;
static double g_sigma_range_m = 0.05, g_sigma_bearing_rad = 0.01; /* the simulated detections' noise */
static bool g_colourless;                                         /* detections without colour */
static double g_false_per_frame; /* false detections per frame (uniform over the field of view within 12 m) */
static double g_p_miss;          /* probability that a visible cone is not detected in a frame */
static cs_slam_t g_slam, g_slam2;
static cs_landmark_t g_known[CS_MAX_LANDMARKS + 1];

static cs_pose_t seg_pose(const cs_pose_t *a, double k, double u) {
    cs_pose_t p;
    if (k == 0.0) {
        p.x_m = a->x_m + u * cs_cos(a->yaw_rad);
        p.y_m = a->y_m + u * cs_sin(a->yaw_rad);
    } else {
        p.x_m = a->x_m + (cs_sin(a->yaw_rad + k * u) - cs_sin(a->yaw_rad)) / k;
        p.y_m = a->y_m - (cs_cos(a->yaw_rad + k * u) - cs_cos(a->yaw_rad)) / k;
    }
    p.yaw_rad = cs_atan2(cs_sin(a->yaw_rad + k * u), cs_cos(a->yaw_rad + k * u));
    return p;
}

static void track_path(track_t *t, const seg_t *segs, uint32_t n, cs_pose_t start, bool closed) {
    memset(t, 0, sizeof *t);
    t->n_seg = n;
    t->closed = closed;
    cs_pose_t p = start;
    double s = 0.0;
    for (uint32_t i = 0; i < n; i++) {
        t->seg[i] = segs[i];
        t->seg_start[i] = p;
        t->seg_s0[i] = s;
        p = seg_pose(&p, segs[i].kappa_pm, segs[i].len_m);
        s += segs[i].len_m;
    }
    t->total_m = s;
}

static uint32_t seg_at(const track_t *t, double *s) {
    if (t->closed) {
        *s = fmod(*s, t->total_m);
        *s = *s < 0.0 ? *s + t->total_m : *s;
    }
    uint32_t i = 0;
    while (i + 1 < t->n_seg && *s >= t->seg_s0[i + 1]) {
        i++;
    }
    return i;
}

static cs_pose_t track_pose(const track_t *t, double s) {
    uint32_t i = seg_at(t, &s);
    return seg_pose(&t->seg_start[i], t->seg[i].kappa_pm, s - t->seg_s0[i]);
}

static double track_kappa(const track_t *t, double s) {
    uint32_t i = seg_at(t, &s);
    return s > t->seg_s0[i] + t->seg[i].len_m ? 0.0 : t->seg[i].kappa_pm;
}

static void add_cone(track_t *t, double x, double y, cs_tag_t tag) {
    if (t->n_cones < MAX_CONES) {
        t->x_m[t->n_cones] = x;
        t->y_m[t->n_cones] = y;
        t->tag[t->n_cones] = tag;
        t->n_cones++;
    }
}

/* Boundaries width_m apart, a cone every ~spacing_m, jittered (a real track is not laid by a robot). */
static void track_boundaries(track_t *t, double width_m, double spacing_m, double jitter_m, uint64_t seed) {
    cs_rng_t rng;
    cs_rng_seed(&rng, seed);
    for (uint32_t i = 0; i < t->n_seg; i++) {
        for (int side = 0; side < 2; side++) {
            double off = side == 0 ? 0.5 * width_m : -0.5 * width_m;
            double blen = t->seg[i].len_m * (1.0 - t->seg[i].kappa_pm * off);
            uint32_t m = (uint32_t)floor(blen / spacing_m + 0.5);
            m = m < 1 ? 1 : m;
            for (uint32_t j = 0; j < m; j++) {
                double u = ((double)j + 0.5) * t->seg[i].len_m / (double)m;
                cs_pose_t c = seg_pose(&t->seg_start[i], t->seg[i].kappa_pm, u);
                double ja = jitter_m * (2.0 * cs_rng_uniform(&rng) - 1.0);
                double jl = 0.3 * jitter_m * (2.0 * cs_rng_uniform(&rng) - 1.0);
                double x = c.x_m - (off + jl) * cs_sin(c.yaw_rad) + ja * cs_cos(c.yaw_rad);
                double y = c.y_m + (off + jl) * cs_cos(c.yaw_rad) + ja * cs_sin(c.yaw_rad);
                add_cone(t, x, y, side == 0 ? CS_TAG_BLUE : CS_TAG_YELLOW);
            }
        }
    }
}

/* An asymmetric closed loop: four straights, four left corners of different radii (closes exactly). */
static void build_loop(track_t *t) {
    double l1 = 40, l2 = 25, r1 = 12, r2 = 6, r3 = 9, r4 = 7;
    double l3 = l1 + r1 - r2 - r3 + r4, l4 = l2 + r1 + r2 - r3 - r4;
    seg_t s[8] = {{l1, 0}, {0.5 * PI * r1, 1 / r1}, {l2, 0}, {0.5 * PI * r2, 1 / r2},
                  {l3, 0}, {0.5 * PI * r3, 1 / r3}, {l4, 0}, {0.5 * PI * r4, 1 / r4}};
    cs_pose_t start = {0, 0, 0};
    track_path(t, s, 8, start, true);
    track_boundaries(t, 4.0, 3.0, 0.4, 77);
}

/* Another loop of the same kind (straights and left corners, the same spacing and irregularity): the
 * hard case for "another track", whose straights look like this one's. */
static void build_loop2(track_t *t) {
    double l1 = 30, l2 = 35, r1 = 8, r2 = 10, r3 = 7, r4 = 11;
    double l3 = l1 + r1 - r2 - r3 + r4, l4 = l2 + r1 + r2 - r3 - r4;
    seg_t s[8] = {{l1, 0}, {0.5 * PI * r1, 1 / r1}, {l2, 0}, {0.5 * PI * r2, 1 / r2},
                  {l3, 0}, {0.5 * PI * r3, 1 / r3}, {l4, 0}, {0.5 * PI * r4, 1 / r4}};
    cs_pose_t start = {5, -3, 0.3};
    track_path(t, s, 8, start, true);
    track_boundaries(t, 4.0, 3.0, 0.4, 99);
}

/* Skidpad-like: entry, the right circle twice (clockwise), the left circle twice, exit. Circles of
 * 9.125 m centre line about (0, -+9.125); inner cones at 7.625 m, outer at 10.625 m; orange lanes. */
static void build_skidpad(track_t *t) {
    const double rc = 9.125, ri = 7.625, ro = 10.625;
    seg_t s[4] = {{15.0, 0.0}, {4.0 * PI * rc, -1.0 / rc}, {4.0 * PI * rc, 1.0 / rc}, {15.0, 0.0}};
    cs_pose_t start = {-15.0, 0.0, 0.0};
    track_path(t, s, 4, start, false);
    for (int c = 0; c < 2; c++) {
        double cy = c == 0 ? -rc : rc, oy = -cy; /* this circle's centre, the other's */
        for (int k = 0; k < 16; k++) {
            double a = 2.0 * PI * (k + 0.5) / 16.0;
            add_cone(t, ri * cs_cos(a), cy + ri * cs_sin(a), c == 0 ? CS_TAG_YELLOW : CS_TAG_BLUE);
        }
        for (int k = 0; k < 22; k++) {
            double a = 2.0 * PI * (k + 0.5) / 22.0, x = ro * cs_cos(a), y = cy + ro * cs_sin(a);
            if (hyp(x, y - oy) < ro + 0.5) {
                continue; /* inside the other circle's lane */
            }
            add_cone(t, x, y, c == 0 ? CS_TAG_BLUE : CS_TAG_YELLOW);
        }
    }
    for (int k = 0; k < 5; k++) {
        double x = 11.0 + 2.0 * k;
        add_cone(t, -x, 1.5, CS_TAG_ORANGE);
        add_cone(t, -x, -1.5, CS_TAG_ORANGE);
        add_cone(t, x, 1.5, CS_TAG_ORANGE);
        add_cone(t, x, -1.5, CS_TAG_ORANGE);
    }
}

/* Acceleration-like: 75 m and 25 m of run-out, cones every 5 m at 1.5 m either side. */
static void build_accel(track_t *t) {
    seg_t s[1] = {{100.0, 0.0}};
    cs_pose_t start = {0.0, 0.0, 0.0};
    track_path(t, s, 1, start, false);
    for (int k = 0; k <= 20; k++) {
        double x = 5.0 * k;
        cs_tag_t lt = k == 0 || k == 15 ? CS_TAG_BIG_ORANGE : (k > 15 ? CS_TAG_ORANGE : CS_TAG_BLUE);
        cs_tag_t rt = k == 0 || k == 15 ? CS_TAG_BIG_ORANGE : (k > 15 ? CS_TAG_ORANGE : CS_TAG_YELLOW);
        add_cone(t, x, 1.5, lt);
        add_cone(t, x, -1.5, rt);
    }
}

static void build_circle(track_t *t) {
    static cs_scene_t scene;
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cs_scene_build(&scene, &cfg);
    memset(t, 0, sizeof *t);
    for (uint32_t i = 0; i < scene.n_cones && i < MAX_CONES; i++) {
        add_cone(t, scene.x_m[i], scene.y_m[i], scene.tag[i]);
    }
}

/* The known map of a track: its cones with a few cm of error (a map a run made), ids 0..n-1. */
static uint32_t known_map(const track_t *t, double sigma_m, uint64_t seed, cs_landmark_t *out) {
    cs_rng_t rng;
    cs_rng_seed(&rng, seed);
    for (uint32_t i = 0; i < t->n_cones; i++) {
        memset(&out[i], 0, sizeof out[i]);
        out[i].id = i;
        out[i].tag = t->tag[i];
        out[i].x_m = t->x_m[i] + sigma_m * cs_rng_gauss(&rng);
        out[i].y_m = t->y_m[i] + sigma_m * cs_rng_gauss(&rng);
        out[i].cov_xx_m2 = out[i].cov_yy_m2 = sigma_m * sigma_m;
        out[i].n_obs = 20;
        out[i].confirmed = true;
    }
    return t->n_cones;
}

/* The defaults with the scenes' perception noise. The motion noise stays the default: cs_scene_params
 * divides it by 100 for the circle's exact constant-curvature odometry, but these paths step their
 * curvature between segments (an unmodelled heading error of a few mrad per step), and FastSLAM's
 * proposal at a hundredth of the noise cannot follow that (pose RMSE 0.1-0.25 m instead of 0.01-0.02). */
static void params_for(cs_params_t *p) {
    cs_params_default(p);
    p->obs_sigma_range_m = 0.05;
    p->obs_sigma_bearing_rad = 0.01;
    p->obs_max_range_m = 12.0;
    p->obs_fov_rad = 2.0;
}

/* ---- driving ------------------------------------------------------------------------------------ */

typedef struct {
    uint32_t frames;
    uint32_t frames_to_find; /* frames until the mode left RELOCALISING (0: never) */
    double err_at_find_m;
    double sum2_m2; /* pose error^2 over the frames after the find */
    uint32_t n_err;
    double max_err_m;
    double final_err_m;
    double max_frame_us;    /* the slowest frame while relocalising (a shared machine: preemption shows) */
    double search_us[4096]; /* the frames that ran a search slice */
    uint32_t n_search;
    double max_loc_frame_us; /* ... and while localising */
} drive_t;

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e6 + (double)ts.tv_nsec * 1e-3;
}

/* Drives dist_m along t from arc length s0_m at speed_mps: odometry at 100 Hz, frames at 10 Hz with
 * the cones within 12 m and a 2 rad field of view, range/bearing noise 0.05 m / 0.01 rad. */
static void drive(const track_t *t, cs_slam_t *slam, double s0_m, double dist_m, double speed_mps, uint64_t seed,
                  bool timed, drive_t *out) {
    const cs_params_t *p = &slam->params;
    memset(out, 0, sizeof *out);
    cs_rng_t rng;
    cs_rng_seed(&rng, seed);
    const cs_time_us_t t0_us = 1000000;
    double duration_s = dist_m / speed_mps, half_t = 0.5 * p->track_width_m;
    uint64_t n_odom = (uint64_t)(duration_s * 100.0);
    double next_frame_s = 0.1;
    static cs_cone_obs_t cones[CS_MAX_CONES_PER_FRAME];
    double dist[CS_MAX_CONES_PER_FRAME];
    for (uint64_t i = 0; i <= n_odom; i++) {
        double tm = (double)i / 100.0;
        double k = track_kappa(t, s0_m + speed_mps * tm), v = speed_mps, rate = v * k;
        cs_odom_sample_t o;
        memset(&o, 0, sizeof o);
        o.stamp_us = t0_us + (cs_time_us_t)llround(tm * 1e6);
        o.wheel_rl_radps = (v - rate * half_t) / p->wheel_radius_m + 0.05 * cs_rng_gauss(&rng);
        o.wheel_rr_radps = (v + rate * half_t) / p->wheel_radius_m + 0.05 * cs_rng_gauss(&rng);
        o.wheel_fl_radps = hyp(v - rate * half_t, rate * p->wheelbase_m) / p->wheel_radius_m +
                           0.05 * cs_rng_gauss(&rng);
        o.wheel_fr_radps = hyp(v + rate * half_t, rate * p->wheelbase_m) / p->wheel_radius_m +
                           0.05 * cs_rng_gauss(&rng);
        o.steer_rad = atan1(p->wheelbase_m * k) + 0.002 * cs_rng_gauss(&rng);
        CS_IGNORE(cs_slam_add_odometry(slam, &o));
        while (next_frame_s <= tm + 1e-9) {
            cs_pose_t truth = track_pose(t, s0_m + speed_mps * next_frame_s);
            double c = cs_cos(truth.yaw_rad), s = cs_sin(truth.yaw_rad);
            uint32_t n = 0;
            for (uint32_t j = 0; j < t->n_cones; j++) {
                double dx = t->x_m[j] - truth.x_m, dy = t->y_m[j] - truth.y_m;
                double vx = c * dx + s * dy, vy = -s * dx + c * dy, r = hyp(vx, vy), b = cs_atan2(vy, vx);
                if (r > 12.0 || r < 1.0 || fabs(b) > 1.0) {
                    continue;
                }
                if (g_p_miss > 0.0 && cs_rng_uniform(&rng) < g_p_miss) {
                    continue;
                }
                double rn = r + g_sigma_range_m * cs_rng_gauss(&rng), bn = b + g_sigma_bearing_rad * cs_rng_gauss(&rng);
                uint32_t pos = n;
                if (n == CS_MAX_CONES_PER_FRAME) {
                    if (r >= dist[n - 1]) {
                        continue;
                    }
                    pos = n - 1;
                } else {
                    n++;
                }
                while (pos > 0 && dist[pos - 1] > r) {
                    dist[pos] = dist[pos - 1];
                    cones[pos] = cones[pos - 1];
                    pos--;
                }
                dist[pos] = r;
                cones[pos].x_m = rn * cs_cos(bn);
                cones[pos].y_m = rn * cs_sin(bn);
                cones[pos].tag = g_colourless ? CS_TAG_UNKNOWN : t->tag[j];
            }
            /* False detections: at most one a frame, with probability g_false_per_frame, of any colour. */
            if (g_false_per_frame > 0.0 && n < CS_MAX_CONES_PER_FRAME && cs_rng_uniform(&rng) < g_false_per_frame) {
                double rf = 1.0 + 11.0 * cs_sqrt(cs_rng_uniform(&rng)), bf = 2.0 * cs_rng_uniform(&rng) - 1.0;
                cones[n].x_m = rf * cs_cos(bf);
                cones[n].y_m = rf * cs_sin(bf);
                cones[n].tag = (cs_tag_t)(uint32_t)(cs_rng_uniform(&rng) * 3.0); /* unknown, blue or yellow */
                n++;
            }
            cs_frame_t f = {t0_us + (cs_time_us_t)llround(next_frame_s * 1e6), n, cones};
            cs_backend_status_t before;
            CS_IGNORE(cs_slam_backend_status(slam, &before));
            double a = timed ? now_us() : 0.0;
            CS_IGNORE(cs_slam_add_frame(slam, &f));
            double us = timed ? now_us() - a : 0.0;
            out->frames++;
            cs_backend_status_t b2;
            CS_IGNORE(cs_slam_backend_status(slam, &b2));
            if (getenv("RELOC_DEBUG") && before.mode == CS_MODE_RELOCALISING) {
                uint32_t twice = 0;
                for (uint32_t q = 0; q < slam->reloc.n_local; q++) {
                    twice += slam->reloc.local[q].n >= 2 ? 1u : 0u;
                }
                printf("    frame %u: %.0f us, work %llu, searches %u, mode %d, %u obs, local %u (%u twice), phase %d, "
                       "last: %u of %u matched, rival %u, rms %.3f\n",
                       out->frames, us, (unsigned long long)(b2.reloc_work - before.reloc_work), b2.reloc_searches,
                       (int)b2.mode, n, slam->reloc.n_local, twice, (int)slam->reloc.phase, b2.reloc_matches,
                       b2.reloc_local_cones, b2.reloc_rival_matches, b2.reloc_rms_m);
            }
            if (b2.reloc_work != before.reloc_work && out->n_search < 4096) {
                out->search_us[out->n_search++] = us;
            }
            if (before.mode == CS_MODE_RELOCALISING && us > out->max_frame_us) {
                out->max_frame_us = us;
            }
            if (before.mode != CS_MODE_RELOCALISING && us > out->max_loc_frame_us) {
                out->max_loc_frame_us = us;
            }
            if (b2.mode != CS_MODE_RELOCALISING) {
                cs_pose_estimate_t e;
                CS_IGNORE(cs_slam_get_pose(slam, &e));
                double err = hyp(e.pose.x_m - truth.x_m, e.pose.y_m - truth.y_m);
                if (out->frames_to_find == 0) {
                    out->frames_to_find = out->frames;
                    out->err_at_find_m = err;
                }
                out->sum2_m2 += err * err;
                out->n_err++;
                out->max_err_m = err > out->max_err_m ? err : out->max_err_m;
                out->final_err_m = err;
            }
            next_frame_s += 0.1;
        }
    }
}

/* The median of the search frames' times. */
static double median_search_us(drive_t *d) {
    uint32_t n = d->n_search;
    for (uint32_t i = 1; i < n; i++) {
        double v = d->search_us[i];
        uint32_t j = i;
        while (j > 0 && d->search_us[j - 1] > v) {
            d->search_us[j] = d->search_us[j - 1];
            j--;
        }
        d->search_us[j] = v;
    }
    return n > 0 ? d->search_us[n / 2] : 0.0;
}

static double rmse(const drive_t *d) {
    return d->n_err > 0 ? cs_sqrt(d->sum2_m2 / d->n_err) : HUGE_VAL;
}

static cs_known_map_t map_of(const cs_landmark_t *cones, uint32_t n, cs_pose_t hint, double radius_m, double yaw_rad) {
    cs_known_map_t m;
    memset(&m, 0, sizeof m);
    m.cones = cones;
    m.n_cones = n;
    m.pose_hint = hint;
    m.hint_radius_m = radius_m;
    m.hint_yaw_rad = yaw_rad;
    m.keep_mapping = false;
    return m;
}

static const char *algo_name(cs_algorithm_t a) {
    return a == CS_ALGO_EKF ? "ekf" : "fastslam2";
}

/* ---- cases ------------------------------------------------------------------------------------ */

/* Known-map start at the track's start pose (hint radius 0): localising from the first frame. */
static void start_at_hint_run(const track_t *t, const char *name, double dist_m, double speed_mps, double bar_m) {
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        cs_pose_t start = track_pose(t, 0.0);
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, start, 5), CS_OK);
        uint32_t n = known_map(t, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, start, 0.0, 0.0);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        CS_CHECK_EQ_INT(b.mode, CS_MODE_LOCALISING);
        CS_CHECK(b.reloc_found && b.reloc_loaded);
        CS_CHECK_EQ_INT(b.reloc_known_cones, n);
        drive_t d;
        drive(t, &g_slam, 0.0, dist_m, speed_mps, 3, true, &d);
        CS_CHECK_EQ_INT(d.frames_to_find, 1);
        CS_CHECK(rmse(&d) <= bar_m);
        CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), n); /* localisation only: no cone added, none lost */
        printf("  %s %s known-map start: %u frames, pose RMSE %.3f m, max %.3f m (bar %.2f m), "
               "worst frame %.0f us\n",
               name, algo_name(algo), d.frames, rmse(&d), d.max_err_m, bar_m, d.max_loc_frame_us);
    }
}

static void skidpad_start_at_hint(void) {
    build_skidpad(&g_track);
    start_at_hint_run(&g_track, "skidpad", g_track.total_m - 1.0, 6.0, 0.1);
}

static void accel_start_at_hint(void) {
    build_accel(&g_track);
    start_at_hint_run(&g_track, "acceleration", 99.0, 10.0, 0.1);
}

/* A small window at the right pose: the search runs and finds it on the first frames. */
static void small_window_first_frames(void) {
    build_loop(&g_track);
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        cs_pose_t start = track_pose(&g_track, 0.0);
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, start, 5), CS_OK);
        uint32_t n = known_map(&g_track, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, start, 0.5, 0.1);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        drive_t d;
        drive(&g_track, &g_slam, 0.0, 100.0, 5.0, 3, false, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        CS_CHECK(b.reloc_found);
        /* reloc_min_cones (8) cones seen twice: 6 frames from the start of a straight (4 cones a side in view). */
        CS_CHECK(d.frames_to_find >= 1 && d.frames_to_find <= 8);
        CS_CHECK(d.err_at_find_m <= 0.3);
        CS_CHECK(rmse(&d) <= 0.15);
        printf("  loop %s hint 0.5 m / 0.1 rad: found at frame %u (error %.3f m, %u matches, rms %.3f m, "
               "%llu work units), pose RMSE after %.3f m\n",
               algo_name(algo), d.frames_to_find, d.err_at_find_m, b.reloc_matches, b.reloc_rms_m,
               (unsigned long long)b.reloc_work, rmse(&d));
    }
}

static void global_run(cs_algorithm_t algo, cs_slam_t *slam, double s0_m, drive_t *d, cs_backend_status_t *b,
                       bool print) {
    cs_params_t p;
    params_for(&p);
    memset(b, 0, sizeof *b); /* compared with memcmp: the padding too */
    cs_pose_t nowhere = {0.0, 0.0, 0.0};
    CS_CHECK_EQ_INT(cs_slam_init(slam, algo, &p, nowhere, 5), CS_OK);
    uint32_t n = known_map(&g_track, 0.03, 11, g_known);
    cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
    CS_CHECK_EQ_INT(cs_slam_load_map(slam, &m), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_backend_status(slam, b), CS_OK);
    CS_CHECK_EQ_INT(b->mode, CS_MODE_RELOCALISING);
    drive(&g_track, slam, s0_m, 200.0, 5.0, 4, print, d);
    CS_CHECK_EQ_INT(cs_slam_backend_status(slam, b), CS_OK);
    if (print) {
        printf("  loop %s unknown pose (s0 %.0f m, radius -1, any heading): found after %u frames / %.1f m, "
               "error %.3f m at the find, %u of %u local cones matched (rival %u), rms %.3f m, %u searches "
               "(%u rejected), %llu work units in %u frames (median %.0f us, worst %.0f us); pose RMSE after "
               "%.3f m, final %.3f m\n",
               algo_name(algo), s0_m, d->frames_to_find, b->reloc_travel_m, d->err_at_find_m, b->reloc_matches,
               b->reloc_local_cones, b->reloc_rival_matches, b->reloc_rms_m, b->reloc_searches, b->reloc_rejected,
               (unsigned long long)b->reloc_work, d->n_search, median_search_us(d), d->max_frame_us, rmse(d),
               d->final_err_m);
    }
}

/* A car placed mid-track, radius -1 and any heading: found, within 0.3 m. */
static void global_search_finds_pose(void) {
    build_loop(&g_track);
    const double s0[3] = {20.0, 75.0, 130.0};
    for (int a = 0; a < 2; a++) {
        for (int k = 0; k < 3; k++) {
            cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
            if (algo == CS_ALGO_EKF && k > 0) {
                continue;
            }
            drive_t d;
            cs_backend_status_t b;
            global_run(algo, &g_slam, s0[k], &d, &b, true);
            CS_CHECK(b.reloc_found);
            CS_CHECK(!b.reloc_failed);
            CS_CHECK_EQ_INT(b.mode, CS_MODE_LOCALISING);
            CS_CHECK(d.frames_to_find > 0);
            CS_CHECK(d.err_at_find_m <= 0.3);
            CS_CHECK(d.final_err_m <= 0.3);
        }
    }
}

/* A hint 10 m and 0.5 rad off, radius 15 m, heading window 0.8 rad: found. */
static void offset_hint_found(void) {
    build_loop(&g_track);
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        double s0 = 100.0;
        cs_pose_t truth = track_pose(&g_track, s0);
        cs_pose_t hint = {truth.x_m + 6.0, truth.y_m - 8.0, truth.yaw_rad + 0.5};
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, hint, 5), CS_OK);
        uint32_t n = known_map(&g_track, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, hint, 15.0, 0.8);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        drive_t d;
        drive(&g_track, &g_slam, s0, 150.0, 5.0, 6, true, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        CS_CHECK(b.reloc_found);
        CS_CHECK(d.err_at_find_m <= 0.3);
        CS_CHECK(d.final_err_m <= 0.3);
        printf("  loop %s hint 10 m / 0.5 rad off (radius 15 m, 0.8 rad): found after %u frames / %.1f m, error "
               "%.3f m, %u matches, %llu work units in %u frames (median %.0f us, worst %.0f us), pose RMSE after "
               "%.3f m\n",
               algo_name(algo), d.frames_to_find, b.reloc_travel_m, d.err_at_find_m, b.reloc_matches,
               (unsigned long long)b.reloc_work, d.n_search, median_search_us(&d), d.max_frame_us, rmse(&d));
    }
}

/* A resume after a restart's gap: the checkpoint's pose held GAP_S before the first odometry sample, the
 * car driving on at SPEED meanwhile. The core moves the hint on at the first sample's speed and yaw rate
 * (the estimate is near the truth from the first frame, not GAP_S x SPEED behind it) and finds the pose
 * within the first second, in a window widened by what the gap may hide (reported as reloc_gap_s). The
 * same checkpoint without the gap's fields (the hint taken as the pose at the first sample) is a pose
 * SPEED x GAP_S off, which a given-pose start then localises from. */
static void resume_gap_moves_the_hint(void) {
    build_loop(&g_track);
    const double gap_s = 0.8, speed = 8.0, s0 = 100.0;
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        cs_pose_t ck = track_pose(&g_track, s0 - speed * gap_s), truth = track_pose(&g_track, s0);
        CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, ck, 5), CS_OK);
        uint32_t n = known_map(&g_track, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, ck, 0.0, 0.0);            /* the node's defaults: the checkpoint's pose */
        m.hint_stamp_us = 1000000 - (cs_time_us_t)llround(gap_s * 1e6); /* drive() starts at 1 s */
        m.hint_max_speed_mps = 30.0;
        m.hint_max_accel_mps2 = 12.0;
        m.hint_max_yaw_rate_radps = 2.0;
        m.hint_max_yaw_accel_radps2 = 3.0;
        CS_REQUIRE_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        drive_t d;
        drive(&g_track, &g_slam, s0, 60.0, speed, 6, true, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        CS_CHECK_NEAR(b.reloc_gap_s, gap_s, 1e-6);
        CS_CHECK(b.reloc_found);
        CS_CHECK(d.frames_to_find >= 1 && d.frames_to_find <= 10); /* within the first second (10 Hz) */
        CS_CHECK(d.err_at_find_m <= 0.3);
        CS_CHECK(d.final_err_m <= 0.3);
        printf("  %s resume %.1f s after its checkpoint at %.0f m/s (%.1f m on): found after %u frames / %.1f m, "
               "error %.3f m, final %.3f m, %u matches, rival %u\n",
               algo_name(algo), gap_s, speed, hypot(truth.x_m - ck.x_m, truth.y_m - ck.y_m), d.frames_to_find,
               b.reloc_travel_m, d.err_at_find_m, d.final_err_m, b.reloc_matches, b.reloc_rival_matches);
    }
}

/* Another track's map: never found, reported, the map untouched, no crash. */
static void other_track_not_found(void) {
    build_loop(&g_track);
    build_circle(&g_other);
    static cs_landmark_t before[CS_MAX_LANDMARKS];
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        cs_pose_t nowhere = {0.0, 0.0, 0.0};
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, nowhere, 5), CS_OK);
        uint32_t n = known_map(&g_other, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        uint32_t nb = 0;
        cs_map_iter_t it = {0};
        while (cs_slam_map_next(&g_slam, &it, &before[nb])) {
            nb++;
        }
        CS_CHECK_EQ_INT(nb, n);
        drive_t d;
        drive(&g_track, &g_slam, 30.0, 200.0, 5.0, 8, false, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        CS_CHECK(!b.reloc_found);
        CS_CHECK(b.reloc_failed);
        CS_CHECK_EQ_INT(b.mode, CS_MODE_RELOCALISING);
        CS_CHECK(b.reloc_searches > 0 && b.reloc_rejected == b.reloc_searches);
        CS_CHECK_EQ_INT(d.frames_to_find, 0);
        it.next_slot = 0;
        cs_landmark_t lm;
        uint32_t k = 0;
        bool same = true;
        while (cs_slam_map_next(&g_slam, &it, &lm)) {
            same = same && k < nb && lm.id == before[k].id && lm.x_m == before[k].x_m && lm.y_m == before[k].y_m &&
                   lm.tag == before[k].tag;
            k++;
        }
        CS_CHECK(same && k == nb);
        printf("  %s on another track's map: %u searches, all rejected (best %u matches, rival %u, rms %.2f m), "
               "reloc_failed after %.0f m, map unchanged (%u cones)\n",
               algo_name(algo), b.reloc_searches, b.reloc_matches, b.reloc_rival_matches, b.reloc_rms_m,
               b.reloc_travel_m, k);
    }
}

/* Another loop of the same kind, searched globally from a start every 10 m: never accepted. */
static void similar_track_sweep(void) {
    build_loop(&g_track);
    build_loop2(&g_other);
    uint32_t runs = 0, accepted = 0, failed = 0, searches = 0;
    uint32_t worst_n = 0;
    double worst_rms = 0.0;
    for (double s0 = 0.0; s0 < g_track.total_m; s0 += 10.0) {
        cs_params_t p;
        params_for(&p);
        cs_pose_t nowhere = {0.0, 0.0, 0.0};
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, nowhere, 5), CS_OK);
        uint32_t n = known_map(&g_other, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        drive_t d;
        drive(&g_track, &g_slam, s0, 160.0, 5.0, 60 + (uint64_t)s0, false, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        runs++;
        accepted += b.reloc_found ? 1u : 0u;
        failed += b.reloc_failed ? 1u : 0u;
        searches += b.reloc_searches;
        if (b.reloc_found) {
            printf("    accepted from s0 %.0f m: %u of %u matched, rival %u, rms %.3f m, after %.1f m\n", s0,
                   b.reloc_matches, b.reloc_local_cones, b.reloc_rival_matches, b.reloc_rms_m, b.reloc_travel_m);
        }
        if (b.reloc_matches > worst_n) {
            worst_n = b.reloc_matches;
            worst_rms = b.reloc_rms_m;
        }
    }
    CS_CHECK_EQ_INT(accepted, 0);
    CS_CHECK_EQ_INT(failed, runs);
    printf("  loop on a similar loop's map: %u starts, %u searches, %u accepted, %u reloc_failed (the most matched "
           "candidate: %u cones at rms %.2f m)\n",
           runs, searches, accepted, failed, worst_n, worst_rms);
}

/* The symmetric circle: every rotation fits equally, so without a hint no pose is accepted. */
static void symmetric_track_ambiguous(void) {
    build_circle(&g_other);
    cs_params_t p;
    params_for(&p);
    static cs_scene_t scene;
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = 0.5;
    cs_scene_build(&scene, &cfg);
    cs_scene_params(&scene, &p);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, scene.start, 5), CS_OK);
    uint32_t n = known_map(&g_other, 0.03, 11, g_known);
    cs_pose_t nowhere = {0.0, 0.0, 0.0};
    cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    (void)cs_scene_run(&scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    cs_backend_status_t b;
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
    CS_CHECK(!b.reloc_found);
    CS_CHECK(b.reloc_searches > 0);
    CS_CHECK((double)b.reloc_rival_matches >= p.reloc_ambiguity_ratio * (double)b.reloc_matches);
    printf("  circle (symmetric), no hint: %u searches, none accepted (%u matches, rival %u)\n", b.reloc_searches,
           b.reloc_matches, b.reloc_rival_matches);
    /* The same circle with the hint at the start: found. */
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, scene.start, 5), CS_OK);
    m = map_of(g_known, n, scene.start, 1.0, 0.1);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    (void)cs_scene_run(&scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
    CS_CHECK(b.reloc_found);
    printf("  circle with a 1 m / 0.1 rad hint: found (%u matches, rival %u)\n", b.reloc_matches,
           b.reloc_rival_matches);
}

/* The skidpad is symmetric under a half turn about its centre; seen without colours, the two halves
 * are the same and no pose is accepted without a hint; a heading window of 0.5 rad tells them apart. */
static void skidpad_needs_hint_without_colour(void) {
    build_skidpad(&g_track);
    g_colourless = true;
    for (int hinted = 0; hinted < 2; hinted++) {
        cs_params_t p;
        params_for(&p);
        double s0 = 15.0 + 0.75 * 2.0 * PI * 9.125; /* three quarters round the right circle */
        cs_pose_t truth = track_pose(&g_track, s0);
        cs_pose_t hint = {0.0, 0.0, hinted ? truth.yaw_rad + 0.3 : 0.0};
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, hint, 5), CS_OK);
        uint32_t n = known_map(&g_track, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, hint, -1.0, hinted ? 0.5 : PI);
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        drive_t d;
        drive(&g_track, &g_slam, s0, 60.0, 6.0, 9, false, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
        if (hinted) {
            CS_CHECK(b.reloc_found);
            CS_CHECK(d.err_at_find_m <= 0.3);
            CS_CHECK(d.final_err_m <= 0.3);
        } else {
            CS_CHECK(!b.reloc_found);
            CS_CHECK((double)b.reloc_rival_matches >= p.reloc_ambiguity_ratio * (double)b.reloc_matches);
        }
        printf("  skidpad without colours, %s: %s after %.1f m (%u searches, %u matches, rival %u)%s\n",
               hinted ? "heading window 0.5 rad" : "any heading", b.reloc_found ? "found" : "not found",
               b.reloc_travel_m, b.reloc_searches, b.reloc_matches, b.reloc_rival_matches,
               b.reloc_found ? "" : ": the half turn is a rival");
    }
    g_colourless = false;
}

static void bad_arguments(void) {
    cs_params_t p;
    params_for(&p);
    cs_pose_t o = {0.0, 0.0, 0.0};
    build_loop(&g_track);
    uint32_t n = known_map(&g_track, 0.03, 11, g_known);
    cs_known_map_t good = map_of(g_known, n, o, -1.0, PI);
    CS_CHECK_EQ_INT(cs_slam_load_map(NULL, &good), CS_E_ARG);
    memset(&g_slam2, 0, sizeof g_slam2);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam2, &good), CS_E_STATE); /* not initialised */
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, o, 5), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, NULL), CS_E_ARG);
    cs_known_map_t m = good;
    m.cones = NULL;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    m = good;
    m.n_cones = 0;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    m = good;
    m.hint_max_accel_mps2 = -1.0; /* a resume's gap bounds: >= 0 and finite */
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    m = good;
    m.hint_max_yaw_accel_radps2 = NAN;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    m = good;
    m.hint_stamp_us = -1;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    const double bad_values[3] = {NAN, INFINITY, -INFINITY};
    for (int v = 0; v < 3; v++) {
        cs_landmark_t keep3 = g_known[3], keep4 = g_known[4];
        g_known[3].x_m = bad_values[v];
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
        g_known[3] = keep3;
        g_known[4].cov_xy_m2 = bad_values[v];
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
        g_known[4] = keep4;
        m = good;
        m.pose_hint.yaw_rad = bad_values[v];
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
        m = good;
        m.hint_radius_m = bad_values[v];
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    }
    n = known_map(&g_track, 0.03, 11, g_known);
    g_known[5].tag = (cs_tag_t)7;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
    g_known[5].tag = (cs_tag_t)-1;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
    g_known[5].tag = CS_TAG_COUNT;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
    g_known[5].tag = CS_TAG_BLUE;
    g_known[6].cov_xx_m2 = -1e-4;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
    g_known[6].cov_xx_m2 = 1e-4;
    g_known[6].cov_xy_m2 = 1e-3; /* |xy| > cs_sqrt(xx yy): not a covariance */
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &good), CS_E_ARG);
    g_known[6].cov_xy_m2 = 0.0;
    m = good;
    m.hint_yaw_rad = -0.1;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    cs_calibration_t cal;
    memset(&cal, 0, sizeof cal);
    cal.steer_offset_sigma_rad = -0.01;
    m = good;
    m.calibration = &cal;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    cal.steer_offset_sigma_rad = 0.01;
    cal.gyro_bias_radps = NAN;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    /* Over capacity. */
    for (uint32_t i = 0; i <= CS_MAX_LANDMARKS; i++) {
        memset(&g_known[i], 0, sizeof g_known[i]);
        g_known[i].id = i;
        g_known[i].x_m = (double)(i % 64) * 3.0;
        g_known[i].y_m = (double)(i / 64) * 3.0;
        g_known[i].cov_xx_m2 = g_known[i].cov_yy_m2 = 1e-3;
    }
    m = good;
    m.n_cones = CS_MAX_LANDMARKS + 1;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_FULL);
    /* Nothing above changed the filter. */
    cs_backend_status_t b;
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
    CS_CHECK_EQ_INT(b.mode, CS_MODE_MAPPING);
    CS_CHECK(!b.reloc_loaded);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), 0);
    /* At capacity it loads (every slot), and a second load is refused. */
    m.n_cones = CS_MAX_LANDMARKS;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), CS_MAX_LANDMARKS);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_STATE);
    /* After a frame: too late. */
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, o, 5), CS_OK);
    cs_odom_sample_t od;
    memset(&od, 0, sizeof od);
    od.stamp_us = 1000;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &od), CS_OK);
    cs_frame_t f = {1000, 0, NULL};
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
    m.n_cones = 10;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_STATE);
}

/* Ids are kept (first claimant of a slot wins, the rest get fresh ids); the calibration is restored. */
static void ids_and_calibration_kept(void) {
    cs_params_t p;
    params_for(&p);
    cs_pose_t o = {0.0, 0.0, 0.0};
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, o, 5), CS_OK);
        const uint32_t ids[4] = {5, 100 + CS_MAX_LANDMARKS * 3u, 5 + CS_MAX_LANDMARKS, 0};
        for (int i = 0; i < 4; i++) {
            memset(&g_known[i], 0, sizeof g_known[i]);
            g_known[i].id = ids[i];
            g_known[i].x_m = 10.0 * i;
            g_known[i].tag = CS_TAG_YELLOW;
            g_known[i].cov_xx_m2 = 0.0; /* floored */
            g_known[i].cov_yy_m2 = 0.01;
        }
        cs_calibration_t cal;
        memset(&cal, 0, sizeof cal);
        cal.gyro_bias_radps = 0.004;
        cal.gyro_bias_sigma_radps = 1e-4;
        cal.wheel_diff_scale = 0.02;
        cal.wheel_diff_scale_sigma = 0.002;
        cal.steer_offset_rad = -0.01;
        cal.steer_offset_sigma_rad = 0.001;
        cal.understeer_radpmps2 = 0.003;
        cal.understeer_sigma_radpmps2 = 0.0005;
        cal.n_moving = 1234;
        cs_known_map_t m = map_of(g_known, 4, o, 0.0, 0.0);
        m.calibration = &cal;
        CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
        cs_map_iter_t it = {0};
        cs_landmark_t lm;
        uint32_t seen = 0;
        while (cs_slam_map_next(&g_slam, &it, &lm)) {
            int i = (int)floor(lm.x_m / 10.0 + 0.5);
            CS_CHECK(i >= 0 && i < 4);
            if (i == 2) {
                CS_CHECK(lm.id != 5 && lm.id % CS_MAX_LANDMARKS != 5); /* its slot was taken: a fresh id */
                CS_CHECK(lm.id != 0 && lm.id != 100 + CS_MAX_LANDMARKS * 3u);
            } else if (i >= 0 && i < 4) {
                CS_CHECK_EQ_INT(lm.id, ids[i]);
            }
            CS_CHECK_EQ_INT(lm.tag, CS_TAG_YELLOW);
            CS_CHECK(lm.confirmed);
            CS_CHECK(lm.cov_xx_m2 > 0.0);
            seen++;
        }
        CS_CHECK_EQ_INT(seen, 4);
        cs_calibration_t got;
        CS_CHECK_EQ_INT(cs_slam_calibration(&g_slam, &got), CS_OK);
        CS_CHECK(got.gyro_bias_radps == cal.gyro_bias_radps);
        CS_CHECK_NEAR(got.gyro_bias_sigma_radps, cal.gyro_bias_sigma_radps, 1e-15);
        CS_CHECK(got.wheel_diff_scale == cal.wheel_diff_scale);
        CS_CHECK(got.steer_offset_rad == cal.steer_offset_rad);
        CS_CHECK_NEAR(got.understeer_sigma_radpmps2, cal.understeer_sigma_radpmps2, 1e-15);
        CS_CHECK_EQ_INT(got.n_moving, 1234);
    }
}

/* keep_mapping: the known map stays fixed and cones beyond it are mapped. */
static void keep_mapping_maps_beyond(void) {
    build_loop(&g_track);
    cs_params_t p;
    params_for(&p);
    cs_pose_t start = track_pose(&g_track, 0.0);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, start, 5), CS_OK);
    uint32_t n = known_map(&g_track, 0.03, 11, g_known);
    uint32_t half = n / 2; /* the first half of the cones: the first straights and corners */
    cs_known_map_t m = map_of(g_known, half, start, 0.0, 0.0);
    m.keep_mapping = true;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    drive_t d;
    drive(&g_track, &g_slam, 0.0, g_track.total_m, 5.0, 3, false, &d);
    uint32_t count = cs_slam_map_count(&g_slam);
    CS_CHECK(count > half);
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    uint32_t known_same = 0;
    while (cs_slam_map_next(&g_slam, &it, &lm)) {
        if (lm.id < half && lm.x_m == g_known[lm.id].x_m && lm.y_m == g_known[lm.id].y_m) {
            known_same++;
        }
    }
    CS_CHECK_EQ_INT(known_same, half);
    printf("  keep_mapping on half the loop's map: %u known cones fixed, map now %u cones (track %u), "
           "pose RMSE %.3f m\n",
           half, count, n, rmse(&d));
}

/* What a sweep of starts found: every start run, those found, those found wrong (> 0.3 m off), and the
 * worst and mean figures over the found ones. */
typedef struct {
    uint32_t runs, found, wrong;
    double worst_err_m, sum_travel_m, worst_travel_m, worst_final_m;
} sweep_t;

static void sweep_add(sweep_t *t, const drive_t *d, const cs_backend_status_t *b) {
    t->runs++;
    if (!b->reloc_found) {
        return;
    }
    t->found++;
    t->wrong += d->err_at_find_m > 0.3 ? 1u : 0u;
    t->worst_err_m = d->err_at_find_m > t->worst_err_m ? d->err_at_find_m : t->worst_err_m;
    t->worst_final_m = d->final_err_m > t->worst_final_m ? d->final_err_m : t->worst_final_m;
    t->sum_travel_m += b->reloc_travel_m;
    t->worst_travel_m = b->reloc_travel_m > t->worst_travel_m ? b->reloc_travel_m : t->worst_travel_m;
}

/* Every start found, none wrong, each within 0.3 m at the end. */
static void sweep_check(const sweep_t *t) {
    CS_CHECK_EQ_INT(t->wrong, 0);
    CS_CHECK_EQ_INT(t->found, t->runs);
    CS_CHECK(t->worst_final_m <= 0.3);
}

/* The loop searched globally from a start every 10 m around it, at two detection noises, both filters
 * at the coarser step: found every time, never wrong. */
static void global_search_sweep(void) {
    build_loop(&g_track);
    const double noise[2][2] = {{0.05, 0.01}, {0.15, 0.02}};
    for (int nz = 0; nz < 2; nz++) {
        for (int a = 0; a < 2; a++) {
            cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
            g_sigma_range_m = noise[nz][0];
            g_sigma_bearing_rad = noise[nz][1];
            sweep_t t = {0};
            double step = algo == CS_ALGO_EKF ? 10.0 : 20.0;
            for (double s0 = 0.0; s0 < g_track.total_m; s0 += step) {
                cs_params_t p;
                params_for(&p);
                p.obs_sigma_range_m = noise[nz][0];
                p.obs_sigma_bearing_rad = noise[nz][1];
                cs_pose_t nowhere = {0.0, 0.0, 0.0};
                CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, nowhere, 5), CS_OK);
                uint32_t n = known_map(&g_track, 0.03, 11, g_known);
                cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
                CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
                drive_t d;
                drive(&g_track, &g_slam, s0, 120.0, 5.0, 40 + (uint64_t)s0, false, &d);
                cs_backend_status_t b;
                CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
                sweep_add(&t, &d, &b);
            }
            sweep_check(&t);
            printf("  loop %s sweep, noise %.2f m / %.2f rad: found %u of %u starts (every %.0f m), wrong %u, "
                   "worst error at the find %.3f m, driving to the find mean %.1f m / worst %.1f m, worst final "
                   "error %.3f m\n",
                   algo_name(algo), noise[nz][0], noise[nz][1], t.found, t.runs, step, t.wrong, t.worst_err_m,
                   t.found ? t.sum_travel_m / t.found : 0.0, t.worst_travel_m, t.worst_final_m);
        }
    }
    g_sigma_range_m = 0.05;
    g_sigma_bearing_rad = 0.01;
}

/* The harness simulator's camera (harness/sensors.py): range / bearing noise 0.1 m / 0.1 rad (1 m across
 * the bearing at 10 m), 10 % of the visible cones missed, 0.2 false detections a frame, driven at 10 m/s
 * from starts every 20 m with a hint 1.2 m and 0.12 rad off (radius 2 m, 0.2 rad): the realistic resume.
 * The local map of the first commit (an unweighted mean within 1 m) found none of these. */
static void camera_noise_hint_found(void) {
    build_loop(&g_track);
    g_sigma_range_m = 0.1;
    g_sigma_bearing_rad = 0.1;
    g_false_per_frame = 0.2;
    g_p_miss = 0.1;
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        sweep_t t = {0};
        for (double s0 = 0.0; s0 < g_track.total_m; s0 += 20.0) {
            cs_params_t p;
            params_for(&p);
            p.obs_sigma_range_m = 0.1;
            p.obs_sigma_bearing_rad = 0.1;
            cs_pose_t truth = track_pose(&g_track, s0);
            cs_pose_t hint = {truth.x_m + 1.0, truth.y_m - 0.66, truth.yaw_rad + 0.12};
            CS_CHECK_EQ_INT(cs_slam_init(&g_slam, algo, &p, hint, 5), CS_OK);
            uint32_t n = known_map(&g_track, 0.03, 11, g_known);
            cs_known_map_t m = map_of(g_known, n, hint, 2.0, 0.2);
            CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
            drive_t d;
            drive(&g_track, &g_slam, s0, 100.0, 10.0, 70 + (uint64_t)s0, false, &d);
            cs_backend_status_t b;
            CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
            sweep_add(&t, &d, &b);
        }
        sweep_check(&t);
        printf("  loop %s, camera noise 0.1 m / 0.1 rad, 10 %% missed, 0.2 false a frame, 10 m/s, hint 1.2 m / 0.12 "
               "rad off: found %u of %u starts, wrong %u, worst error at the find %.3f m, driving to the find mean "
               "%.1f m / worst %.1f m, worst final error %.3f m\n",
               algo_name(algo), t.found, t.runs, t.wrong, t.worst_err_m, t.found ? t.sum_travel_m / t.found : 0.0,
               t.worst_travel_m, t.worst_final_m);
    }
    g_sigma_range_m = 0.05;
    g_sigma_bearing_rad = 0.01;
    g_false_per_frame = 0.0;
    g_p_miss = 0.0;
}

/* The direct search (a hint within reloc_direct_radius_m / reloc_direct_yaw_rad: the widest, and a start
 * pose's 2 m / 0.3 rad) on the wrong map: the loop driven on its similar loop's map with the simulator's
 * camera noise, misses and false detections, the hint at the true start, a start every 20 m: never
 * accepted, however often it searches (every frame). And twice the same run: the same bits. */
static void direct_search_wrong_map_refused(void) {
    build_loop(&g_track);
    build_loop2(&g_other);
    g_sigma_range_m = 0.1;
    g_sigma_bearing_rad = 0.1;
    g_false_per_frame = 0.2;
    g_p_miss = 0.1;
    for (int w = 0; w < 2; w++) {
        uint32_t runs = 0, accepted = 0, searches = 0, worst_n = 0;
        double radius_m = 0.0, yaw_rad = 0.0;
        for (double s0 = 0.0; s0 < g_track.total_m; s0 += 20.0) {
            cs_params_t p;
            params_for(&p);
            p.obs_sigma_range_m = 0.1;
            p.obs_sigma_bearing_rad = 0.1;
            radius_m = w == 0 ? p.reloc_direct_radius_m : 2.0;
            yaw_rad = w == 0 ? p.reloc_direct_yaw_rad : 0.3;
            cs_pose_t truth = track_pose(&g_track, s0);
            CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, truth, 5), CS_OK);
            uint32_t n = known_map(&g_other, 0.03, 11, g_known);
            cs_known_map_t m = map_of(g_known, n, truth, radius_m, yaw_rad);
            CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
            drive_t d;
            drive(&g_track, &g_slam, s0, 60.0, 10.0, 80 + (uint64_t)s0, false, &d);
            cs_backend_status_t b;
            CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
            runs++;
            searches += b.reloc_searches;
            if (b.reloc_found) {
                accepted++;
                printf("    accepted from s0 %.0f m: %u cones matched, rival %u, after %.1f m, error %.3f m\n", s0,
                       b.reloc_matches, b.reloc_rival_matches, b.reloc_travel_m, d.err_at_find_m);
            }
            worst_n = b.reloc_matches > worst_n ? b.reloc_matches : worst_n;
        }
        CS_CHECK_EQ_INT(accepted, 0);
        CS_CHECK(searches > 10u * runs);
        printf("  direct search (hint %.0f m / %.1f rad at the true start) on a similar loop's map, camera noise: %u "
               "starts, %u searches, %u accepted (the most cones matched at a refusal: %u)\n",
               radius_m, yaw_rad, runs, searches, accepted, worst_n);
    }
    cs_pose_estimate_t e[2];
    for (int k = 0; k < 2; k++) {
        cs_params_t p;
        params_for(&p);
        p.obs_sigma_range_m = 0.1;
        p.obs_sigma_bearing_rad = 0.1;
        cs_pose_t truth = track_pose(&g_track, 30.0);
        cs_pose_t hint = {truth.x_m + 1.0, truth.y_m - 0.66, truth.yaw_rad + 0.12};
        cs_slam_t *s = k == 0 ? &g_slam : &g_slam2;
        CS_CHECK_EQ_INT(cs_slam_init(s, CS_ALGO_FASTSLAM2, &p, hint, 5), CS_OK);
        uint32_t n = known_map(&g_track, 0.03, 11, g_known);
        cs_known_map_t m = map_of(g_known, n, hint, 2.0, 0.2);
        CS_CHECK_EQ_INT(cs_slam_load_map(s, &m), CS_OK);
        drive_t d;
        drive(&g_track, s, 30.0, 30.0, 10.0, 90, false, &d);
        cs_backend_status_t b;
        CS_CHECK_EQ_INT(cs_slam_backend_status(s, &b), CS_OK);
        CS_CHECK(b.reloc_found);
        CS_CHECK_EQ_INT(cs_slam_get_pose(s, &e[k]), CS_OK);
    }
    CS_CHECK(memcmp(&e[0], &e[1], sizeof e[0]) == 0);
    g_sigma_range_m = 0.05;
    g_sigma_bearing_rad = 0.01;
    g_false_per_frame = 0.0;
    g_p_miss = 0.0;
}

static void deterministic(void) {
    build_loop(&g_track);
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        drive_t d1, d2;
        cs_backend_status_t b1, b2;
        global_run(algo, &g_slam, 75.0, &d1, &b1, false);
        global_run(algo, &g_slam2, 75.0, &d2, &b2, false);
        cs_pose_estimate_t e1, e2;
        CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &e1), CS_OK);
        CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam2, &e2), CS_OK);
        CS_CHECK(memcmp(&e1, &e2, sizeof e1) == 0);
        CS_CHECK(memcmp(&b1, &b2, sizeof b1) == 0);
        CS_CHECK_EQ_INT(d1.frames_to_find, d2.frames_to_find);
        CS_CHECK(b1.reloc_found);
        /* The map too, cone by cone. */
        cs_map_iter_t i1 = {0}, i2 = {0};
        cs_landmark_t l1, l2;
        bool same = true;
        memset(&l1, 0, sizeof l1); /* memcmp below: the padding too */
        memset(&l2, 0, sizeof l2);
        while (cs_slam_map_next(&g_slam, &i1, &l1)) {
            same = same && cs_slam_map_next(&g_slam2, &i2, &l2) && memcmp(&l1, &l2, sizeof l1) == 0;
        }
        CS_CHECK(same && !cs_slam_map_next(&g_slam2, &i2, &l2));
        /* The pose's bits, for comparing machines (scripts/cross-build.sh runs this test under qemu). */
        uint64_t bits[3];
        memcpy(&bits[0], &e1.pose.x_m, 8);
        memcpy(&bits[1], &e1.pose.y_m, 8);
        memcpy(&bits[2], &e1.pose.yaw_rad, 8);
        printf("  %s: found after %u frames; final pose bits %016llx %016llx %016llx\n", algo_name(algo),
               d1.frames_to_find, (unsigned long long)bits[0], (unsigned long long)bits[1],
               (unsigned long long)bits[2]);
    }
}

static void no_heap(void) {
#if !defined(CS_TEST_SANITIZED)
    build_loop(&g_track);
    uint32_t n = known_map(&g_track, 0.03, 11, g_known);
    for (int a = 0; a < 2; a++) {
        cs_algorithm_t algo = a == 0 ? CS_ALGO_FASTSLAM2 : CS_ALGO_EKF;
        cs_params_t p;
        params_for(&p);
        cs_pose_t nowhere = {0.0, 0.0, 0.0};
        cs_known_map_t m = map_of(g_known, n, nowhere, -1.0, PI);
        drive_t d;
        g_calls = 0;
        g_counting = 1;
        cs_status_t st = cs_slam_init(&g_slam, algo, &p, nowhere, 5);
        cs_status_t lst = cs_slam_load_map(&g_slam, &m);
        drive(&g_track, &g_slam, 75.0, 120.0, 5.0, 4, false, &d);
        cs_backend_status_t b;
        cs_status_t bst = cs_slam_backend_status(&g_slam, &b);
        g_counting = 0;
        CS_CHECK_EQ_INT(st, CS_OK);
        CS_CHECK_EQ_INT(lst, CS_OK);
        CS_CHECK_EQ_INT(bst, CS_OK);
        CS_CHECK(b.reloc_found);
        CS_CHECK_EQ_INT(g_calls, 0);
        printf("  %s: load + search + localisation, heap calls %lu\n", algo_name(algo), (unsigned long)g_calls);
    }
#endif
}

CS_TEST_MAIN(CS_CASE(bad_arguments), CS_CASE(ids_and_calibration_kept), CS_CASE(skidpad_start_at_hint),
             CS_CASE(accel_start_at_hint), CS_CASE(small_window_first_frames), CS_CASE(global_search_finds_pose),
             CS_CASE(offset_hint_found), CS_CASE(resume_gap_moves_the_hint), CS_CASE(global_search_sweep),
             CS_CASE(camera_noise_hint_found), CS_CASE(direct_search_wrong_map_refused), CS_CASE(other_track_not_found),
             CS_CASE(similar_track_sweep), CS_CASE(symmetric_track_ambiguous),
             CS_CASE(skidpad_needs_hint_without_colour), CS_CASE(keep_mapping_maps_beyond), CS_CASE(deterministic),
             CS_CASE(no_heap))
