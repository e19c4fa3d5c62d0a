/* FastSLAM's proposal (refine_proposal in src/cs_fastslam.c) forms Hx sig as the transpose of
 * sig Hx^T, which is the same bits only while sig is exactly symmetric; sig starts as the motion
 * covariance q. This holds that premise: q[i][j] and q[j][i] are the same double for motions of every
 * kind (straight, turning, accelerating, with calibration variance) at headings all round. */
#include <stdint.h>
#include <string.h>

#include "coneslam/cs_params.h"
#include "cs_motion.h"
#include "cs_rng.h"
#include "cs_test.h"

static uint64_t bits(double v) {
    uint64_t u;
    memcpy(&u, &v, sizeof u);
    return u;
}

static void motion_covariance_exactly_symmetric(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_rng_t rng;
    cs_rng_seed(&rng, 11);
    int asymmetric = 0, n = 0;
    for (int i = 0; i < 20000; i++) {
        cs_motion_t m;
        cs_motion_arc(20.0 * cs_rng_uniform(&rng), 2.0 * (cs_rng_uniform(&rng) - 0.5), 0.2 * cs_rng_uniform(&rng), &m);
        m.yaw_var_rad2 = 1e-4 * cs_rng_uniform(&rng);
        m.accel_mps2 = 8.0 * cs_rng_uniform(&rng);
        double yaw = 8.0 * (cs_rng_uniform(&rng) - 0.5);
        double q[3][3];
        cs_motion_covariance(&p, &m, yaw, q);
        for (int a = 0; a < 3; a++) {
            for (int b = a + 1; b < 3; b++) {
                asymmetric += bits(q[a][b]) != bits(q[b][a]);
                n++;
            }
        }
    }
    printf("  %d off-diagonal pairs, %d not bit-identical\n", n, asymmetric);
    CS_CHECK_EQ_INT(asymmetric, 0);
}

CS_TEST_MAIN(CS_CASE(motion_covariance_exactly_symmetric))
