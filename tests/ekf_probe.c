/*
 * EKF probe for the numpy reference test (harness/tests/test_ekf_reference.py): reads one operation
 * and its operands as whitespace-separated numbers on stdin, runs the Eigen shim on them and prints
 * the resulting state and the full symmetric covariance with 17 significant digits.
 *
 *   predict  dim x[dim] P[dim*dim] F[9] Q[9]
 *   update   dim x[dim] P[dim*dim] j Hx[6] Hm[4] R[4] nu[2]
 *   augment  dim x[dim] P[dim*dim] Gx[6] Gz[4] R[4] m[2]      (prints dim+2)
 *   remove   dim x[dim] P[dim*dim] j                           (prints dim-2)
 *   innov    dim x[dim] P[dim*dim] j Hx[6] Hm[4] R[4]          (prints S[4])
 */
#include <stdio.h>
#include <string.h>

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

int main(void) {
    char op[16];
    unsigned dim;
    if (scanf("%15s %u", op, &dim) != 2 || dim < 3 || dim + 2 > MAXD) {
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
            return 0;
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
