/*
 * Core benchmark: per-update latency (cs_slam_add_frame) of FastSLAM 2.0 and EKF SLAM, 25 cones per
 * frame, on ring scenes whose maps hold the given number of landmarks. Latencies are taken over the
 * second lap, when the map is complete. Prints a table (assoc/fr: the filter's associations per frame
 * over the run, summed over particles: the work a frame does, which a ring's curvature changes); --csv
 * FILE also writes it as CSV. A program, not a test: it asserts nothing.
 *
 *   bench_core [--laps N] [--csv FILE] [--quick] [--cpu-clock] [--no-backend] [--sweep NAME]
 *              [--case ALGO,PARTICLES,MAP]
 *
 * Sweeps (--sweep, default "default"):
 *   default    FastSLAM 2.0 at 100 and 500 particles on 250 and 1000 landmarks, EKF at 100 and 250
 *   landmarks  FastSLAM 2.0, 100 particles, 250 -> 4000 landmarks, and the median's growth 250 -> 4000
 *   particles  FastSLAM 2.0, 50 -> 1000 particles, 250 landmarks
 *   ekf        EKF SLAM, 100 -> 600 landmarks
 *   all        the four above
 * --case runs one configuration (e.g. --case fastslam2,100,250 or --case ekf,0,600), for a profiler.
 * --cpu-clock times with CLOCK_THREAD_CPUTIME_ID instead of CLOCK_MONOTONIC (see now_ns);
 * --no-backend turns the lap-closure back-end off (see g_no_backend).
 *
 * A case beyond the capacities this binary was built with (cs_config.h: CS_MAX_PARTICLES,
 * CS_MAX_LANDMARKS, CS_EKF_MAX_LANDMARKS) is listed as skipped; bench_core_sweep is the same program
 * built on a core with capacities that cover every sweep (bench/CMakeLists.txt).
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"

#define BENCH_MAX_FRAMES 200000u

static cs_slam_t g_slam;
static cs_scene_t g_scene;
static double g_lat[BENCH_MAX_FRAMES];

/* Wall clock by default; --cpu-clock takes this thread's CPU time instead, which leaves out the
 * time the scheduler gave to other processes (on a shared machine that is most of the tail). */
static clockid_t g_clock = CLOCK_MONOTONIC;
/* --no-backend: be_enabled = 0, the filter's own cost (the back-end's solver slices run inside
 * cs_slam_add_frame too, and how much of them a lap needs depends on the map's size and shape). */
static bool g_no_backend = false;

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(g_clock, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

typedef struct {
    cs_algorithm_t algo;
    uint32_t particles; /* FastSLAM 2.0 only */
    uint32_t cones;     /* landmarks in the scene's map */
} bench_case_t;

typedef struct {
    uint32_t frames; /* timed (second lap on) */
    uint32_t map;    /* landmarks the filter holds at the end */
    double median_us, p99_us, max_us;
    double assoc_per_frame; /* associations per frame over the run: the work a frame does */
} bench_result_t;

static const char *algo_name(cs_algorithm_t a) {
    return a == CS_ALGO_EKF ? "ekf" : "fastslam2";
}

/* Whether this binary's capacities hold the case (the map gets a margin for tentative landmarks). */
static bool fits(const bench_case_t *c) {
    if (c->algo == CS_ALGO_EKF) {
        return c->cones <= CS_EKF_MAX_LANDMARKS;
    }
    return c->particles <= CS_MAX_PARTICLES && c->cones + c->cones / 8u <= CS_MAX_LANDMARKS;
}

static void scene_config(uint32_t cones, double laps, cs_scene_config_t *cfg) {
    cs_scene_default_config(cfg);
    cfg->spacing_m = 2.5;
    cfg->max_range_m = 20.0;
    cfg->speed_mps = 10.0;
    cfg->max_cones_per_frame = 25;
    cfg->laps = laps;
    cfg->seed = 17;
    /* Exact odometry: the benchmark measures the filter's cost on a map of the stated size, so a
     * drifting lap must not come back as duplicates. The filter still runs its full process noise,
     * association and life-cycle. */
    cfg->sigma_wheel_radps = 0.0;
    cfg->sigma_steer_rad = 0.0;
    cs_scene_config_for_cones(cfg, cones);
}

static int run_case(const bench_case_t *c, double laps, bench_result_t *out) {
    cs_scene_config_t cfg;
    scene_config(c->cones, laps, &cfg);
    cs_scene_build(&g_scene, &cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    if (c->algo == CS_ALGO_FASTSLAM2) {
        p.n_particles = c->particles;
    }
    /* Process noise to match the exact odometry, so the filter's own random walk does not
     * duplicate the map on the second lap either (the cost per update does not depend on it). */
    p.noise_along_m2_per_m = p.noise_cross_m2_per_m = 1e-8;
    p.noise_along_slip_m2_per_m_mps2 = 0.0;
    p.noise_yaw_rad2_per_m = p.noise_yaw_rad2_per_rad = 1e-10;
    p.noise_yaw_rad2_per_s = 1e-10;
    if (g_no_backend) {
        p.be_enabled = 0;
    }
    if (cs_slam_init(&g_slam, c->algo, &p, g_scene.start, 1) != CS_OK) {
        fprintf(stderr, "bench_core: cs_slam_init refused %s, %u particles, %u landmarks\n", algo_name(c->algo),
                c->particles, c->cones);
        return -1;
    }
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, now_ns, g_lat, BENCH_MAX_FRAMES);
    if (frames > BENCH_MAX_FRAMES) {
        frames = BENCH_MAX_FRAMES;
    }
    /* The second lap onwards: frames after 1/laps of the run. */
    uint32_t first = (uint32_t)((double)frames / laps);
    uint32_t n = frames - first;
    if (n == 0) {
        return -1;
    }
    double *lat = g_lat + first;
    qsort(lat, n, sizeof *lat, cmp_double);
    out->frames = n;
    out->map = cs_slam_map_count(&g_slam);
    out->median_us = lat[n / 2];
    out->p99_us = lat[(uint32_t)((double)(n - 1) * 0.99)];
    out->max_us = lat[n - 1];
    out->assoc_per_frame = (double)cs_slam_counters(&g_slam)->associations / (double)frames;
    return 0;
}

/* Runs one case and prints its row (and CSV line); returns its median, or a negative value when the
 * case was skipped or failed. */
static double bench_one(const bench_case_t *c, double laps, FILE *csv) {
    char parts[16];
    snprintf(parts, sizeof parts, "%u", c->particles);
    const char *pcol = c->algo == CS_ALGO_EKF ? "-" : parts;
    if (!fits(c)) {
        printf("%-10s %9s %8u  skipped: over this build's capacities (particles %d, landmarks %d, EKF %d); "
               "see bench_core_sweep\n",
               algo_name(c->algo), pcol, c->cones, CS_MAX_PARTICLES, CS_MAX_LANDMARKS, CS_EKF_MAX_LANDMARKS);
        return -1.0;
    }
    bench_result_t r;
    if (run_case(c, laps, &r) != 0) {
        printf("%-10s %9s %8u  failed\n", algo_name(c->algo), pcol, c->cones);
        return -1.0;
    }
    printf("%-10s %9s %8u %6u %7u %10.1f %10.1f %10.1f %9.1f\n", algo_name(c->algo), pcol, r.map, 25u, r.frames,
           r.median_us, r.p99_us, r.max_us, r.assoc_per_frame);
    if (csv) {
        fprintf(csv, "%s,%u,%u,%u,%u,%.1f,%.1f,%.1f,%.2f\n", algo_name(c->algo), c->particles, r.map, 25u, r.frames,
                r.median_us, r.p99_us, r.max_us, r.assoc_per_frame);
    }
    fflush(stdout);
    return r.median_us;
}

static void run_list(const char *title, const bench_case_t *cases, size_t n, bool quick, double laps, FILE *csv,
                     double *medians) {
    printf("-- %s\n", title);
    for (size_t i = 0; i < n; i++) {
        medians[i] = (quick && i % 2 == 1) ? -1.0 : bench_one(&cases[i], laps, csv);
    }
}

static const bench_case_t DEFAULT_CASES[] = {
    {CS_ALGO_FASTSLAM2, 100, 250},  {CS_ALGO_FASTSLAM2, 100, 1000}, {CS_ALGO_FASTSLAM2, 500, 250},
    {CS_ALGO_FASTSLAM2, 500, 1000}, {CS_ALGO_EKF, 0, 100},          {CS_ALGO_EKF, 0, 250},
};
static const bench_case_t LANDMARK_CASES[] = {
    {CS_ALGO_FASTSLAM2, 100, 250},  {CS_ALGO_FASTSLAM2, 100, 500},  {CS_ALGO_FASTSLAM2, 100, 1000},
    {CS_ALGO_FASTSLAM2, 100, 2000}, {CS_ALGO_FASTSLAM2, 100, 4000},
};
static const bench_case_t PARTICLE_CASES[] = {
    {CS_ALGO_FASTSLAM2, 50, 250},  {CS_ALGO_FASTSLAM2, 100, 250},  {CS_ALGO_FASTSLAM2, 200, 250},
    {CS_ALGO_FASTSLAM2, 500, 250}, {CS_ALGO_FASTSLAM2, 1000, 250},
};
static const bench_case_t EKF_CASES[] = {
    {CS_ALGO_EKF, 0, 100}, {CS_ALGO_EKF, 0, 200}, {CS_ALGO_EKF, 0, 300},
    {CS_ALGO_EKF, 0, 400}, {CS_ALGO_EKF, 0, 500}, {CS_ALGO_EKF, 0, 600},
};
#define N_OF(a) (sizeof(a) / sizeof((a)[0]))

static int parse_case(const char *s, bench_case_t *c) {
    char algo[16];
    unsigned parts, map;
    if (sscanf(s, "%15[a-z0-9],%u,%u", algo, &parts, &map) != 3) {
        return -1;
    }
    if (strcmp(algo, "ekf") == 0) {
        c->algo = CS_ALGO_EKF;
    } else if (strcmp(algo, "fastslam2") == 0) {
        c->algo = CS_ALGO_FASTSLAM2;
    } else {
        return -1;
    }
    c->particles = c->algo == CS_ALGO_EKF ? 0u : parts;
    c->cones = map;
    return map > 0 && (c->algo == CS_ALGO_EKF || parts > 0) ? 0 : -1;
}

static void run_sweeps(const char *sweep, bool quick, double laps, FILE *csv) {
    double med[8];
    bool all = strcmp(sweep, "all") == 0;
    if (all || strcmp(sweep, "default") == 0) {
        run_list("default: FastSLAM 2.0 at 100/500 particles on 250/1000 landmarks, EKF at 100/250", DEFAULT_CASES,
                 N_OF(DEFAULT_CASES), quick, laps, csv, med);
    }
    if (all || strcmp(sweep, "landmarks") == 0) {
        run_list("landmark sweep: FastSLAM 2.0, 100 particles", LANDMARK_CASES, N_OF(LANDMARK_CASES), false, laps, csv,
                 med);
        if (med[0] > 0.0 && med[4] > 0.0) {
            printf("   median growth 250 -> 4000 landmarks: %.2fx\n", med[4] / med[0]);
        }
    }
    if (all || strcmp(sweep, "particles") == 0) {
        run_list("particle sweep: FastSLAM 2.0, 250 landmarks", PARTICLE_CASES, N_OF(PARTICLE_CASES), false, laps, csv,
                 med);
    }
    if (all || strcmp(sweep, "ekf") == 0) {
        run_list("EKF sweep", EKF_CASES, N_OF(EKF_CASES), false, laps, csv, med);
    }
}

static void usage(const char *argv0) {
    fprintf(stderr,
            "usage: %s [--laps N] [--csv FILE] [--quick] [--cpu-clock] [--no-backend]\n"
            "          [--sweep default|landmarks|particles|ekf|all]\n"
            "          [--case ALGO,PARTICLES,MAP]\n",
            argv0);
}

int main(int argc, char **argv) {
    double laps = 2.0;
    const char *csv_path = NULL, *sweep = "default", *one = NULL;
    bool quick = false;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--laps") == 0 && i + 1 < argc) {
            laps = atof(argv[++i]);
        } else if (strcmp(argv[i], "--csv") == 0 && i + 1 < argc) {
            csv_path = argv[++i];
        } else if (strcmp(argv[i], "--sweep") == 0 && i + 1 < argc) {
            sweep = argv[++i];
        } else if (strcmp(argv[i], "--case") == 0 && i + 1 < argc) {
            one = argv[++i];
        } else if (strcmp(argv[i], "--quick") == 0) {
            quick = true;
        } else if (strcmp(argv[i], "--cpu-clock") == 0) {
            g_clock = CLOCK_THREAD_CPUTIME_ID;
        } else if (strcmp(argv[i], "--no-backend") == 0) {
            g_no_backend = true;
        } else {
            usage(argv[0]);
            return 2;
        }
    }
    const char *sweeps[] = {"default", "landmarks", "particles", "ekf", "all"};
    bool known = false;
    for (size_t i = 0; i < N_OF(sweeps); i++) {
        known = known || strcmp(sweep, sweeps[i]) == 0;
    }
    bench_case_t single;
    if (!known || (one != NULL && parse_case(one, &single) != 0)) {
        usage(argv[0]);
        return 2;
    }
    if (laps < 1.5) {
        laps = 1.5;
    }
    FILE *csv = csv_path ? fopen(csv_path, "w") : NULL;
    if (csv_path && !csv) {
        perror(csv_path);
        return 2;
    }
    if (csv) {
        fprintf(csv,
                "algorithm,particles,map_landmarks,cones_per_frame,frames,median_us,p99_us,max_us,assoc_per_frame\n");
    }
    printf("coneslam core benchmark: cs_slam_add_frame latency over the second lap (map complete)\n");
    printf("capacities: particles %d, landmarks %d, EKF landmarks %d; clock %s; back-end %s\n", CS_MAX_PARTICLES,
           CS_MAX_LANDMARKS, CS_EKF_MAX_LANDMARKS,
           g_clock == CLOCK_MONOTONIC ? "CLOCK_MONOTONIC (wall)" : "CLOCK_THREAD_CPUTIME_ID (this thread's CPU)",
           g_no_backend ? "off" : "on");
    printf("%-10s %9s %8s %6s %7s %10s %10s %10s %9s\n", "algorithm", "particles", "map", "cones", "frames",
           "median_us", "p99_us", "max_us", "assoc/fr");
    int rc = 0;
    if (one != NULL) {
        rc = bench_one(&single, laps, csv) < 0.0 ? 1 : 0;
    } else {
        run_sweeps(sweep, quick, laps, csv);
    }
    if (csv) {
        fclose(csv);
    }
    return rc;
}
