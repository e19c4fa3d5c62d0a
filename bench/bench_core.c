/*
 * Core benchmark: per-update latency (cs_slam_add_frame) for FastSLAM 2.0 at 100 and 500 particles and
 * EKF SLAM at 100 and 250 landmarks, 25 cones per frame, on ring scenes whose maps hold 250 and 1000
 * landmarks (FastSLAM) or 100 and 250 (EKF). Latencies are taken over the second lap, when the map is
 * complete. Prints a table; --csv FILE also writes it as CSV. A program, not a test: it asserts nothing.
 *
 *   bench_core [--laps N] [--csv FILE] [--quick]
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;
static double g_lat[200000];

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

typedef struct {
    const char *name;
    cs_algorithm_t algo;
    uint32_t particles;
    uint32_t cones;
} bench_case_t;

int main(int argc, char **argv) {
    double laps = 2.0;
    const char *csv_path = NULL;
    int quick = 0;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--laps") == 0 && i + 1 < argc) {
            laps = atof(argv[++i]);
        } else if (strcmp(argv[i], "--csv") == 0 && i + 1 < argc) {
            csv_path = argv[++i];
        } else if (strcmp(argv[i], "--quick") == 0) {
            quick = 1;
        } else {
            fprintf(stderr, "usage: %s [--laps N] [--csv FILE] [--quick]\n", argv[0]);
            return 2;
        }
    }
    if (laps < 1.5) {
        laps = 1.5;
    }
    const bench_case_t cases[] = {
        {"fastslam2", CS_ALGO_FASTSLAM2, 100, 250}, {"fastslam2", CS_ALGO_FASTSLAM2, 100, 1000},
        {"fastslam2", CS_ALGO_FASTSLAM2, 500, 250}, {"fastslam2", CS_ALGO_FASTSLAM2, 500, 1000},
        {"ekf", CS_ALGO_EKF, 0, 100},               {"ekf", CS_ALGO_EKF, 0, 250},
    };
    FILE *csv = csv_path ? fopen(csv_path, "w") : NULL;
    if (csv_path && !csv) {
        perror(csv_path);
        return 2;
    }
    if (csv) {
        fprintf(csv, "algorithm,particles,map_landmarks,cones_per_frame,frames,median_us,p99_us,max_us\n");
    }
    printf("coneslam core benchmark: cs_slam_add_frame latency over the second lap (map complete)\n");
    printf("%-10s %9s %8s %6s %7s %10s %10s %10s\n", "algorithm", "particles", "map", "cones", "frames",
           "median_us", "p99_us", "max_us");
    for (size_t c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        if (quick && c % 2 == 1) {
            continue;
        }
        cs_scene_config_t cfg;
        cs_scene_default_config(&cfg);
        cfg.spacing_m = 2.5;
        cfg.max_range_m = 20.0;
        cfg.speed_mps = 10.0;
        cfg.max_cones_per_frame = 25;
        cfg.laps = laps;
        cfg.seed = 17;
        /* Exact odometry: without lap closure (a later issue) a drifting lap would come back as
         * duplicates, and a benchmark of a 1000-landmark map must run on a 1000-landmark map. The
         * filter still runs its full process noise, association and life-cycle. */
        cfg.sigma_wheel_radps = 0.0;
        cfg.sigma_steer_rad = 0.0;
        cs_scene_config_for_cones(&cfg, cases[c].cones);
        cs_scene_build(&g_scene, &cfg);
        cs_params_t p;
        cs_scene_params(&g_scene, &p);
        if (cases[c].algo == CS_ALGO_FASTSLAM2) {
            p.n_particles = cases[c].particles;
        }
        /* Process noise to match the exact odometry, so the filter's own random walk does not
         * duplicate the map on the second lap either (the cost per update does not depend on it). */
        p.noise_along_m2_per_m = p.noise_cross_m2_per_m = 1e-8;
        p.noise_along_slip_m2_per_m_mps2 = 0.0;
        p.noise_yaw_rad2_per_m = p.noise_yaw_rad2_per_rad = 1e-10;
        p.noise_yaw_rad2_per_s = 1e-10;
        if (cs_slam_init(&g_slam, cases[c].algo, &p, g_scene.start, 1) != CS_OK) {
            fprintf(stderr, "init failed\n");
            return 1;
        }
        uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, now_ns, g_lat, 200000);
        if (frames > 200000) {
            frames = 200000;
        }
        /* The second lap onwards: frames after 1/laps of the run. */
        uint32_t first = (uint32_t)((double)frames / laps);
        uint32_t n = frames - first;
        double *lat = g_lat + first;
        qsort(lat, n, sizeof *lat, cmp_double);
        double med = lat[n / 2], p99 = lat[(uint32_t)((double)(n - 1) * 0.99)], max = lat[n - 1];
        uint32_t map = cs_slam_map_count(&g_slam);
        char parts[16];
        snprintf(parts, sizeof parts, "%u", cases[c].particles);
        printf("%-10s %9s %8u %6u %7u %10.1f %10.1f %10.1f\n", cases[c].name,
               cases[c].algo == CS_ALGO_EKF ? "-" : parts, map, cfg.max_cones_per_frame, n, med, p99, max);
        if (csv) {
            fprintf(csv, "%s,%u,%u,%u,%u,%.1f,%.1f,%.1f\n", cases[c].name, cases[c].particles, map,
                    cfg.max_cones_per_frame, n, med, p99, max);
        }
        fflush(stdout);
    }
    if (csv) {
        fclose(csv);
    }
    return 0;
}
