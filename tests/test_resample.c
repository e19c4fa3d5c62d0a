/* Low-variance resampling keeps the distribution: each particle is copied floor(N w) or ceil(N w)
 * times on every draw, and on average exactly N w times. */
#include <math.h>

#include "cs_filter.h"
#include "cs_rng.h"
#include "cs_test.h"

static void counts_match_weights(void) {
    enum {
        N = 100,
        DRAWS = 2000
    };
    double w[N];
    cs_rng_t rng;
    cs_rng_seed(&rng, 3);
    double sum = 0.0;
    for (int i = 0; i < N; i++) {
        w[i] = cs_rng_uniform(&rng) * cs_rng_uniform(&rng); /* skewed weights */
        sum += w[i];
    }
    for (int i = 0; i < N; i++) {
        w[i] /= sum;
    }
    static double mean[N];
    int bounds_violations = 0;
    for (int d = 0; d < DRAWS; d++) {
        uint32_t idx[N];
        cs_resample_systematic(w, N, cs_rng_uniform(&rng), idx);
        int count[N] = {0};
        for (int i = 0; i < N; i++) {
            count[idx[i]]++;
            if (i > 0 && idx[i] < idx[i - 1]) {
                bounds_violations++; /* output is ordered */
            }
        }
        for (int j = 0; j < N; j++) {
            double e = N * w[j];
            /* 1e-9: the cumulative sum's rounding can put a boundary a hair either side. */
            if (count[j] < floor(e - 1e-9) || count[j] > ceil(e + 1e-9)) {
                bounds_violations++;
            }
            mean[j] += count[j];
        }
    }
    CS_CHECK_EQ_INT(bounds_violations, 0);
    /* Mean count per particle against N w: the per-draw count is a Bernoulli on the fractional
     * part, so its std over DRAWS draws is at most 0.5 / sqrt(DRAWS) = 0.011; allow 5 sigma. */
    double worst = 0.0;
    for (int j = 0; j < N; j++) {
        double dev = fabs(mean[j] / DRAWS - N * w[j]);
        if (dev > worst) {
            worst = dev;
        }
    }
    CS_CHECK(worst < 5.0 * 0.5 / sqrt((double)DRAWS));
    printf("  worst mean-count deviation %.4f (bound %.4f)\n", worst, 5.0 * 0.5 / sqrt((double)DRAWS));
}

static void degenerate_weights(void) {
    double w[4] = {0.0, 1.0, 0.0, 0.0};
    uint32_t idx[4];
    cs_resample_systematic(w, 4, 0.999999, idx);
    for (int i = 0; i < 4; i++) {
        CS_CHECK_EQ_INT(idx[i], 1);
    }
    double one[1] = {1.0};
    uint32_t i1[1];
    cs_resample_systematic(one, 1, 0.5, i1);
    CS_CHECK_EQ_INT(i1[0], 0);
}

CS_TEST_MAIN(CS_CASE(counts_match_weights), CS_CASE(degenerate_weights))
