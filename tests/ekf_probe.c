/*
 * EKF probe for the numpy reference test (harness/tests/test_ekf_reference.py): reads one operation
 * and its operands as whitespace-separated numbers on stdin, runs the Eigen shim on them and prints
 * the resulting state and the full symmetric covariance with 17 significant digits.
 *
 *   predict  dim x[dim] P[dim*dim] F[9] Q[9]
 *   update   dim x[dim] P[dim*dim] j Hx[6] Hm[4] R[4] nu[2]     (Joseph form; on failure "FAIL st", then
 *                                                                  the state, unchanged)
 *   upose    dim x[dim] P[dim*dim] Hx[6] R[4] nu[2]             (pose-only update, as update)
 *   augment  dim x[dim] P[dim*dim] Gx[6] Gz[4] R[4] m[2]      (prints dim+2)
 *   remove   dim x[dim] P[dim*dim] j                           (prints dim-2)
 *   innov    dim x[dim] P[dim*dim] j Hx[6] Hm[4] R[4]          (prints S[4])
 *
 * And the whole filter through the public API, for harness/nees.py (the node's replay loop without the
 * node: the harness decodes the run's CAN log and perception lines into these records):
 *
 *   slam ALGO SEED                     ALGO: ekf or fastslam2
 *   start X Y YAW
 *   param NAME VALUE                   any number; names as in cs_params_table (others: ignored, said)
 *   O STAMP_US FL FR RL RR STEER HAS_YAW YAW_RATE     an odometry sample (rad/s, rad)
 *   F STAMP_US N X1 Y1 TAG1 ... XN YN TAGN            a perception frame (vehicle frame, m)
 *   end
 *
 * prints, per accepted frame, "P STAMP_US X Y YAW C00 C01 C02 C11 C12 C22" (the published pose and
 * its covariance), and at the end "C NAME VALUE" lines with the core's counters.
 */
#include <stdio.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_ekf_shim.h"

#define MAXD 64

static double g_p[MAXD * MAXD];
static double g_x[MAXD];
static double g_work[6 * MAXD];

static int read_n(double *v, int n) {
    for (int i = 0; i < n; i++) {
        if (scanf("%lf", &v[i]) != 1) {
            return -1;
        }
    }
    return 0;
}

static void print_state(uint32_t dim) {
    for (uint32_t i = 0; i < dim; i++) {
        printf("%.17g ", g_x[i]);
    }
    printf("\n");
    for (uint32_t r = 0; r < dim; r++) {
        for (uint32_t c = 0; c < dim; c++) {
            double v = r >= c ? g_p[r * MAXD + c] : g_p[c * MAXD + r];
            printf("%.17g ", v);
        }
    }
    printf("\n");
}

static cs_slam_t g_slam;
static cs_cone_obs_t g_cones[4096];

static void print_pose(const cs_slam_t *slam, long long stamp_us) {
    cs_pose_estimate_t e;
    if (cs_slam_get_pose(slam, &e) != CS_OK) {
        return;
    }
    printf("P %lld %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", stamp_us, e.pose.x_m, e.pose.y_m,
           e.pose.yaw_rad, e.cov[0][0], e.cov[0][1], e.cov[0][2], e.cov[1][1], e.cov[1][2], e.cov[2][2]);
}

static void print_counters(const cs_slam_t *slam) {
    const cs_counters_t *c = cs_slam_counters(slam);
    printf("C frames_accepted %llu\nC associations %llu\nC ambiguous_ignored %llu\nC numeric_failures %llu\n"
           "C landmark_capacity_overflow %llu\nC landmarks_created %llu\nC landmarks_removed %llu\nC map %u\n",
           (unsigned long long)c->frames_accepted, (unsigned long long)c->associations,
           (unsigned long long)c->ambiguous_ignored, (unsigned long long)c->numeric_failures,
           (unsigned long long)c->landmark_capacity_overflow, (unsigned long long)c->landmarks_created,
           (unsigned long long)c->landmarks_removed, cs_slam_map_count(slam));
}

/* One O or F record (the letter already read). */
static int slam_record(const char *kind) {
    long long stamp;
    if (scanf("%lld", &stamp) != 1) {
        return -1;
    }
    if (strcmp(kind, "O") == 0) {
        cs_odom_sample_t o;
        double v[7];
        memset(&o, 0, sizeof o);
        if (read_n(v, 7)) return -1;
        o.stamp_us = stamp;
        o.wheel_fl_radps = v[0];
        o.wheel_fr_radps = v[1];
        o.wheel_rl_radps = v[2];
        o.wheel_rr_radps = v[3];
        o.steer_rad = v[4];
        o.has_yaw_rate = v[5] != 0.0;
        o.yaw_rate_radps = v[6];
        cs_status_t st = cs_slam_add_odometry(&g_slam, &o);
        (void)st; /* rejections are counted by the core */
        return 0;
    }
    unsigned n;
    if (scanf("%u", &n) != 1 || n > sizeof g_cones / sizeof g_cones[0]) return -1;
    for (unsigned i = 0; i < n; i++) {
        double v[3];
        if (read_n(v, 3)) return -1;
        g_cones[i].x_m = v[0];
        g_cones[i].y_m = v[1];
        g_cones[i].tag = (cs_tag_t)(int)v[2];
    }
    cs_frame_t f = {stamp, n, g_cones};
    if (cs_slam_add_frame(&g_slam, &f) == CS_OK) {
        print_pose(&g_slam, stamp);
    }
    return 0;
}

static int slam_main(void) {
    char algo[16], word[64];
    unsigned long long seed;
    cs_pose_t start;
    cs_params_t p;
    cs_params_default(&p);
    if (scanf("%15s %llu start %lf %lf %lf", algo, &seed, &start.x_m, &start.y_m, &start.yaw_rad) != 5) {
        fprintf(stderr, "ekf_probe: expected slam ALGO SEED start X Y YAW\n");
        return 2;
    }
    while (scanf("%63s", word) == 1 && strcmp(word, "param") == 0) {
        char name[64];
        double v;
        if (scanf("%63s %lf", name, &v) != 2) {
            fprintf(stderr, "ekf_probe: bad param line\n");
            return 2;
        }
        if (cs_params_find(name) == NULL) {
            fprintf(stderr, "ekf_probe: not a core parameter, ignored: %s\n", name);
            continue;
        }
        cs_params_set(&p, cs_params_find(name), v);
    }
    cs_algorithm_t a = strcmp(algo, "ekf") == 0 ? CS_ALGO_EKF : CS_ALGO_FASTSLAM2;
    cs_status_t st = cs_slam_init(&g_slam, a, &p, start, seed);
    if (st != CS_OK) {
        fprintf(stderr, "ekf_probe: init failed: %s\n", cs_status_str(st));
        return 2;
    }
    do {
        if (strcmp(word, "end") == 0) {
            print_counters(&g_slam);
            return 0;
        }
        if ((strcmp(word, "O") != 0 && strcmp(word, "F") != 0) || slam_record(word) != 0) {
            fprintf(stderr, "ekf_probe: bad record (%s)\n", word);
            return 2;
        }
    } while (scanf("%63s", word) == 1);
    fprintf(stderr, "ekf_probe: input ended without 'end'\n");
    return 2;
}

int main(void) {
    char op[16];
    unsigned dim;
    if (scanf("%15s", op) != 1) {
        return 2;
    }
    if (strcmp(op, "slam") == 0) {
        return slam_main();
    }
    if (scanf("%u", &dim) != 1 || dim < 3 || dim + 2 > MAXD) {
        fprintf(stderr, "ekf_probe: expected OP DIM with 3 <= DIM <= %d\n", MAXD - 2);
        return 2;
    }
    double full[MAXD * MAXD];
    if (read_n(g_x, (int)dim) || read_n(full, (int)(dim * dim))) {
        fprintf(stderr, "ekf_probe: short input\n");
        return 2;
    }
    for (unsigned r = 0; r < dim; r++) {
        for (unsigned c = 0; c < dim; c++) {
            /* Only the lower triangle goes in: poison the upper one to prove it is never read. */
            g_p[r * MAXD + c] = r >= c ? full[r * dim + c] : 1e300;
        }
    }
    double a[9], b[9], r4[4], v2[2], jj;
    if (strcmp(op, "predict") == 0) {
        if (read_n(a, 9) || read_n(b, 9)) return 2;
        cs_ekf_shim_predict(g_p, dim, MAXD, a, b);
        print_state(dim);
    } else if (strcmp(op, "update") == 0 || strcmp(op, "innov") == 0) {
        if (read_n(&jj, 1) || read_n(a, 6) || read_n(b, 4) || read_n(r4, 4)) return 2;
        if (strcmp(op, "innov") == 0) {
            double s[4];
            cs_ekf_shim_innovation(g_p, MAXD, (uint32_t)jj, a, b, r4, s);
            printf("%.17g %.17g %.17g %.17g\n", s[0], s[1], s[2], s[3]);
            return 0;
        }
        if (read_n(v2, 2)) return 2;
        int st = cs_ekf_shim_update(g_x, g_p, dim, MAXD, (uint32_t)jj, a, b, r4, v2, g_work);
        if (st != 0) {
            printf("FAIL %d\n", st);
        }
        print_state(dim);
    } else if (strcmp(op, "upose") == 0) {
        if (read_n(a, 6) || read_n(r4, 4) || read_n(v2, 2)) return 2;
        int st = cs_ekf_shim_update_pose(g_x, g_p, dim, MAXD, a, r4, v2, g_work);
        if (st != 0) {
            printf("FAIL %d\n", st);
        }
        print_state(dim);
    } else if (strcmp(op, "augment") == 0) {
        if (read_n(a, 6) || read_n(b, 4) || read_n(r4, 4) || read_n(v2, 2)) return 2;
        cs_ekf_shim_augment(g_x, g_p, dim, MAXD, a, b, r4, v2, g_work);
        print_state(dim + 2);
    } else if (strcmp(op, "remove") == 0) {
        if (read_n(&jj, 1)) return 2;
        cs_ekf_shim_remove(g_x, g_p, dim, MAXD, (uint32_t)jj);
        print_state(dim - 2);
    } else {
        fprintf(stderr, "ekf_probe: unknown op %s\n", op);
        return 2;
    }
    return 0;
}
