/* Association: colour rules, gating, one-to-one assignment, the spatial grid against brute force,
 * and a landmark's estimate converging to the truth under noise. */
#include <math.h>
#include <string.h>

#include "coneslam/cs_params.h"
#include "cs_assoc.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_rng.h"
#include "cs_test.h"

static void colour_rules(void) {
    CS_CHECK(cs_tag_compatible(CS_TAG_BLUE, CS_TAG_BLUE));
    CS_CHECK(!cs_tag_compatible(CS_TAG_BLUE, CS_TAG_YELLOW));
    CS_CHECK(!cs_tag_compatible(CS_TAG_ORANGE, CS_TAG_BIG_ORANGE));
    CS_CHECK(cs_tag_compatible(CS_TAG_UNKNOWN, CS_TAG_YELLOW));
    CS_CHECK(cs_tag_compatible(CS_TAG_BIG_ORANGE, CS_TAG_UNKNOWN));
    cs_lm_t lm;
    memset(&lm, 0, sizeof lm);
    CS_CHECK_EQ_INT(cs_lm_tag(&lm), CS_TAG_UNKNOWN);
    cs_params_t p;
    cs_params_default(&p);
    cs_lm_hit(&p, &lm, CS_TAG_YELLOW);
    cs_lm_hit(&p, &lm, CS_TAG_BLUE);
    cs_lm_hit(&p, &lm, CS_TAG_YELLOW);
    cs_lm_hit(&p, &lm, CS_TAG_UNKNOWN);
    CS_CHECK_EQ_INT(cs_lm_tag(&lm), CS_TAG_YELLOW); /* majority of known colours */
}

static void gating_and_one_to_one(void) {
    cs_params_t p;
    cs_params_default(&p);
    /* obs 0 fits slot 7 (d2 1) and slot 8 (d2 2); obs 1 fits slot 7 (d2 0.5) only; obs 2 is in no
     * gate but near (d2 12): ambiguous; obs 3 has nothing: new. */
    cs_assoc_pair_t pairs[] = {{0, 7, 1.0, 1.0}, {0, 8, 2.0, 1.0}, {1, 7, 0.5, 1.0}, {2, 9, 12.0, 1.0}};
    double min_d2[4] = {1.0, 0.5, 12.0, HUGE_VAL};
    uint32_t assign[4];
    cs_obs_fate_t fate[4];
    cs_assoc_solve(&p, NULL, pairs, 4, 4, min_d2, assign, fate);
    CS_CHECK_EQ_INT(fate[1], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(assign[1], 7);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(assign[0], 8); /* slot 7 went to the better obs 1 */
    CS_CHECK_EQ_INT(fate[2], CS_OBS_AMBIGUOUS);
    CS_CHECK_EQ_INT(fate[3], CS_OBS_NEW);
    /* Two observations of one cone: the second is ambiguous, not a duplicate landmark. */
    cs_assoc_pair_t two[] = {{0, 3, 0.2, 1.0}, {1, 3, 0.4, 1.0}};
    double md[2] = {0.2, 0.4};
    cs_assoc_solve(&p, NULL, two, 2, 2, md, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(fate[1], CS_OBS_AMBIGUOUS);
}

static void mahalanobis(void) {
    double s[2][2] = {{4.0, 0.0}, {0.0, 1.0}};
    double nu[2] = {2.0, 1.0}, d2, ld;
    CS_CHECK(cs_mahalanobis2(s, nu, &d2, &ld));
    CS_CHECK_NEAR(d2, 2.0, 1e-15);
    CS_CHECK_NEAR(ld, log(4.0), 1e-14);
    double bad[2][2] = {{1.0, 2.0}, {2.0, 1.0}}; /* indefinite */
    CS_CHECK(!cs_mahalanobis2(bad, nu, &d2, &ld));
}

static void grid_matches_brute_force(void) {
    static cs_grid_t g;
    cs_grid_init(&g, 2.0);
    cs_rng_t rng;
    cs_rng_seed(&rng, 42);
    enum {
        N = 1000
    };
    static double x[N], y[N];
    for (uint32_t i = 0; i < N; i++) {
        x[i] = cs_rng_uniform(&rng) * 400.0 - 200.0;
        y[i] = cs_rng_uniform(&rng) * 400.0 - 200.0;
        cs_grid_insert(&g, i, x[i], y[i]);
    }
    /* Move some, remove some. */
    for (uint32_t i = 0; i < N; i += 7) {
        x[i] += 3.3;
        y[i] -= 1.1;
        cs_grid_move(&g, i, x[i], y[i]);
    }
    for (uint32_t i = 0; i < N; i += 11) {
        cs_grid_remove(&g, i);
    }
    int mismatches = 0;
    for (int q = 0; q < 300; q++) {
        double qx = cs_rng_uniform(&rng) * 400.0 - 200.0, qy = cs_rng_uniform(&rng) * 400.0 - 200.0;
        double rad = 1.0 + 20.0 * cs_rng_uniform(&rng);
        uint32_t out[CS_MAX_VISIBLE];
        bool ovf;
        uint32_t n = cs_grid_query(&g, qx, qy, rad, out, CS_MAX_VISIBLE, &ovf);
        uint32_t expect = 0;
        for (uint32_t i = 0; i < N; i++) {
            if (i % 11 != 0 && hypot(x[i] - qx, y[i] - qy) <= rad) {
                expect++;
            }
        }
        if (n != expect || ovf) {
            mismatches++;
        }
        for (uint32_t k = 1; k < n; k++) {
            double dk = hypot(x[out[k]] - qx, y[out[k]] - qy), dp = hypot(x[out[k - 1]] - qx, y[out[k - 1]] - qy);
            if (dk < dp) {
                mismatches++;
            }
        }
    }
    CS_CHECK_EQ_INT(mismatches, 0);
    /* Capped query keeps the nearest and says it overflowed. */
    uint32_t out[4];
    bool ovf;
    uint32_t n = cs_grid_query(&g, 0.0, 0.0, 100.0, out, 4, &ovf);
    CS_CHECK_EQ_INT(n, 4);
    CS_CHECK(ovf);
}

static void landmark_converges(void) {
    /* A cone at (10, 3) seen 400 times from known poses along a line, with the thesis's noise
     * (0.1 m range, 0.1 rad bearing). The estimate must approach the truth and its covariance must
     * shrink; with 400 observations the 2-sigma bound is about 0.03 m across the line of sight. */
    cs_params_t p;
    cs_params_default(&p);
    cs_rng_t rng;
    cs_rng_seed(&rng, 7);
    double cx = 10.0, cy = 3.0;
    cs_lm_t lm;
    memset(&lm, 0, sizeof lm);
    for (int i = 0; i < 400; i++) {
        cs_pose_t pose = {-2.0 + 0.02 * i, 0.0, 0.1};
        double dx = cx - pose.x_m, dy = cy - pose.y_m;
        cs_obs_t o;
        o.range_m = hypot(dx, dy) + 0.1 * cs_rng_gauss(&rng);
        o.bearing_rad = atan2(dy, dx) - pose.yaw_rad + 0.1 * cs_rng_gauss(&rng);
        o.x_m = o.range_m * cos(o.bearing_rad);
        o.y_m = o.range_m * sin(o.bearing_rad);
        o.tag = CS_TAG_BLUE;
        if (i == 0) {
            double mx, my, cov[2][2];
            cs_lm_from_obs(&p, &pose, &o, &mx, &my, cov);
            cs_lm_found(&p, &lm, mx, my, cov, o.tag);
        } else {
            CS_CHECK(cs_lm_update(&p, &pose, &o, &lm));
        }
    }
    double err = hypot(lm.mx_m - cx, lm.my_m - cy);
    CS_CHECK(err < 0.08);
    CS_CHECK(lm.pxx_m2 > 0.0 && lm.pyy_m2 > 0.0 && lm.pxx_m2 * lm.pyy_m2 > lm.pxy_m2 * lm.pxy_m2);
    CS_CHECK(sqrt(lm.pxx_m2 + lm.pyy_m2) < 0.08);
    printf("  landmark error after 400 obs: %.4f m, sigma %.4f m\n", err, sqrt(lm.pxx_m2 + lm.pyy_m2));
}

static void visibility(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_pose_t pose = {0.0, 0.0, 0.0};
    CS_CHECK(cs_lm_visible(&p, &pose, 5.0, 0.0));
    CS_CHECK(!cs_lm_visible(&p, &pose, -5.0, 0.0));                     /* behind */
    CS_CHECK(!cs_lm_visible(&p, &pose, p.obs_max_range_m * 0.95, 0.0)); /* outside the margin */
    CS_CHECK(!cs_lm_visible(&p, &pose, 0.1, 0.0));                      /* too close to be measured */
}

static void lifecycle(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_lm_t lm;
    double cov[2][2] = {{0.01, 0.0}, {0.0, 0.01}};
    cs_lm_found(&p, &lm, 1.0, 2.0, cov, CS_TAG_BLUE);
    CS_CHECK(!(lm.flags & CS_LM_CONFIRMED));
    for (uint32_t i = 1; i < p.lm_tentative_max_misses; i++) {
        CS_CHECK(!cs_lm_missed(&p, &lm));
    }
    CS_CHECK(cs_lm_missed(&p, &lm)); /* a false detection is dropped */
    cs_lm_found(&p, &lm, 1.0, 2.0, cov, CS_TAG_BLUE);
    for (uint32_t i = 1; i < p.lm_confirm_obs; i++) {
        cs_lm_hit(&p, &lm, CS_TAG_BLUE);
    }
    CS_CHECK(lm.flags & CS_LM_CONFIRMED);
    for (uint32_t i = 1; i < p.lm_confirmed_max_misses; i++) {
        CS_CHECK(!cs_lm_missed(&p, &lm));
    }
    cs_lm_hit(&p, &lm, CS_TAG_BLUE); /* a hit resets the run of misses */
    for (uint32_t i = 1; i < p.lm_confirmed_max_misses; i++) {
        CS_CHECK(!cs_lm_missed(&p, &lm));
    }
    CS_CHECK(cs_lm_missed(&p, &lm));
}

/* The runner-up test: a match whose best free rival explains the detection almost as well is
 * ambiguous (ignored); a rival another detection took is no rival. Far detections do not found. */
static void ambiguity_and_found_range(void) {
    cs_params_t p;
    cs_params_default(&p);
    p.assoc_ambiguity_d2 = 4.0;
    uint32_t assign[3];
    cs_obs_fate_t fate[3];
    /* obs 0: slot 1 at d2 1, slot 2 at d2 3 (free): ambiguous. */
    cs_assoc_pair_t a[] = {{0, 1, 1.0, 1.0}, {0, 2, 3.0, 1.0}};
    double ma[1] = {1.0};
    cs_assoc_solve(&p, NULL, a, 2, 1, ma, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_AMBIGUOUS);
    CS_CHECK_EQ_INT(assign[0], CS_SLOT_NONE);
    /* The same, but the rival 6 worse: matched. */
    cs_assoc_pair_t b[] = {{0, 1, 1.0, 1.0}, {0, 2, 7.0, 1.0}};
    cs_assoc_solve(&p, NULL, b, 2, 1, ma, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(assign[0], 1);
    /* obs 0 fits slot 1 (d2 1) and slot 2 (d2 2); obs 1 fits slot 2 (d2 0.5): slot 2 is taken, so
     * obs 0 keeps slot 1. */
    cs_assoc_pair_t c[] = {{0, 1, 1.0, 1.0}, {0, 2, 2.0, 1.0}, {1, 2, 0.5, 1.0}};
    double mc[2] = {1.0, 0.5};
    cs_assoc_solve(&p, NULL, c, 3, 2, mc, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(assign[0], 1);
    CS_CHECK_EQ_INT(fate[1], CS_OBS_MATCHED);
    CS_CHECK_EQ_INT(assign[1], 2);
    /* Off: the old greedy behaviour. */
    p.assoc_ambiguity_d2 = 0.0;
    cs_assoc_pair_t d[] = {{0, 1, 1.0, 1.0}, {0, 2, 3.0, 1.0}};
    cs_assoc_solve(&p, NULL, d, 2, 1, ma, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_MATCHED);
    /* Found range: with nothing near, a close detection founds, a far one is only ignored. */
    p.obs_found_max_range_m = 10.0;
    cs_obs_t obs[2];
    memset(obs, 0, sizeof obs);
    obs[0].range_m = 5.0;
    obs[1].range_m = 12.0;
    double none[2] = {HUGE_VAL, HUGE_VAL};
    cs_assoc_solve(&p, obs, NULL, 0, 2, none, assign, fate);
    CS_CHECK_EQ_INT(fate[0], CS_OBS_NEW);
    CS_CHECK_EQ_INT(fate[1], CS_OBS_AMBIGUOUS);
}

/* The candidate search widens with range (cross-range sigma) and pose uncertainty, within a cap. */
static void search_radius(void) {
    cs_params_t p;
    cs_params_default(&p);
    double r0 = cs_assoc_search_radius_m(&p, 0.0, 0.0, 0.0);
    double r5 = cs_assoc_search_radius_m(&p, 5.0, 0.0, 0.0);
    double r15 = cs_assoc_search_radius_m(&p, 15.0, 0.0, 0.0);
    CS_CHECK_NEAR(r0, p.assoc_search_radius_m, 1e-15);
    CS_CHECK_NEAR(r5, p.assoc_search_radius_m + 3.0 * 5.0 * p.obs_sigma_bearing_rad, 1e-12);
    CS_CHECK(r15 > r5);
    CS_CHECK(cs_assoc_search_radius_m(&p, 5.0, 0.25, 0.0) > r5);
    CS_CHECK(cs_assoc_search_radius_m(&p, 200.0, 100.0, 1.0) <= 4.0 * p.assoc_search_radius_m);
}

CS_TEST_MAIN(CS_CASE(colour_rules), CS_CASE(gating_and_one_to_one), CS_CASE(mahalanobis),
             CS_CASE(grid_matches_brute_force), CS_CASE(landmark_converges), CS_CASE(visibility), CS_CASE(lifecycle),
             CS_CASE(ambiguity_and_found_range), CS_CASE(search_radius))
