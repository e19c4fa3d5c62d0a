/* Odometry self-calibration (src/cs_calib.c): each state converges to its truth on a synthetic car whose
 * errors are known, the integrated yaw rate is the corrected gyro (zero at standstill), glitches are
 * rejected and counted, and nothing moving is learnt without a gyro. */
#include <math.h>
#include <string.h>

#include "coneslam/cs_params.h"
#include "cs_calib.h"
#include "cs_math.h"
#include "cs_rng.h"
#include "cs_test.h"

/* The synthetic car's true errors (what the calibration must find). */
typedef struct {
    double gyro_bias_radps;
    double diff_scale; /* rear-wheel yaw = r (1 + s) + v o */
    double diff_offset_radpm;
    double steer_offset_rad; /* measured = true + this */
    double understeer;       /* r = v tan(delta) / (L + k v^2) */
} truth_t;

static const truth_t k_truth = {0.0035, -0.012, 0.0015, 0.006, 0.003};

/* One sample of a car weaving at a varying speed: speed 4-11 m/s, steering sweeping +-0.12 rad, so
 * every state is excited (speed separates bias from offset, turning separates scale). */
static cs_calib_input_t sample(const cs_params_t *p, const truth_t *t, cs_rng_t *rng, int i, bool standstill,
                               bool gyro) {
    double time_s = 0.01 * (double)i;
    double v = standstill ? 0.0 : 7.5 + 3.5 * cs_sin(0.11 * time_s);
    double delta = standstill ? 0.0 : 0.12 * cs_sin(0.7 * time_s) + 0.03 * cs_sin(0.23 * time_s);
    double r = v * cs_tan(delta) / (p->wheelbase_m + t->understeer * v * v);
    cs_calib_input_t in;
    memset(&in, 0, sizeof in);
    in.stamp_us = (cs_time_us_t)i * 10000;
    in.speed_mps = v;
    in.steer_rad = delta + t->steer_offset_rad + p->steer_sigma_rad * cs_rng_gauss(rng);
    in.wheel_yaw_radps = standstill ? 0.0
                                    : r * (1.0 + t->diff_scale) + v * t->diff_offset_radpm +
                                          1.41421356 * p->wheel_speed_sigma_mps / p->track_width_m * cs_rng_gauss(rng);
    in.has_gyro = gyro;
    in.gyro_radps = gyro ? r + t->gyro_bias_radps + p->yaw_rate_sigma_radps * cs_rng_gauss(rng) : 0.0;
    in.standstill = standstill;
    return in;
}

static cs_calib_t g_cal;

/* 3 s standing, then 150 s of driving. */
static void drive(const cs_params_t *p, const truth_t *t, bool gyro, uint64_t seed) {
    cs_rng_t rng;
    cs_rng_seed(&rng, seed);
    cs_calib_init(p, &g_cal);
    for (int i = 0; i < 15300; i++) {
        cs_calib_input_t in = sample(p, t, &rng, i, i < 300, gyro);
        cs_calib_update(p, &g_cal, &in);
    }
}

static double sigma(int i) {
    return sqrt(g_cal.P[i][i]);
}

/* Every state within 4 sigma of its truth, and each sigma well below its prior (it learnt). */
static void every_state_converges_to_its_truth(void) {
    cs_params_t p;
    cs_params_default(&p);
    for (uint64_t seed = 1; seed <= 3; seed++) {
        drive(&p, &k_truth, true, seed);
        const double truth[CS_CALIB_N] = {k_truth.gyro_bias_radps, k_truth.diff_scale, k_truth.diff_offset_radpm,
                                          k_truth.steer_offset_rad, k_truth.understeer};
        const double prior[CS_CALIB_N] = {p.gyro_bias_sigma_radps, p.wheel_diff_scale_sigma,
                                          p.wheel_diff_offset_sigma_radpm, p.steer_offset_sigma_rad,
                                          p.understeer_sigma_radpmps2};
        for (int i = 0; i < CS_CALIB_N; i++) {
            printf("  seed %llu state %d: %.6g (truth %.6g) sigma %.3g (prior %.3g)\n", (unsigned long long)seed, i,
                   g_cal.x[i], truth[i], sigma(i), prior[i]);
            CS_CHECK(fabs(g_cal.x[i] - truth[i]) < 4.0 * sigma(i));
            CS_CHECK(sigma(i) < 0.2 * prior[i]);
        }
        CS_CHECK(g_cal.n_standstill == 300);
        CS_CHECK(g_cal.n_moving > 14000);
    }
}

/* The same car with no errors: every estimate stays near zero (no state is dragged by the others or
 * by the noise; this is what the lagged regressor is for). */
static void a_perfect_car_stays_perfect(void) {
    cs_params_t p;
    cs_params_default(&p);
    truth_t zero = {0.0, 0.0, 0.0, 0.0, 0.0};
    drive(&p, &zero, true, 9);
    for (int i = 0; i < CS_CALIB_N; i++) {
        CS_CHECK(fabs(g_cal.x[i]) < 4.0 * sigma(i));
    }
}

static void yaw_rate_is_the_corrected_gyro_and_zero_at_standstill(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_calib_init(&p, &g_cal);
    g_cal.x[CS_CAL_GYRO_BIAS] = 0.01;
    cs_calib_input_t in;
    memset(&in, 0, sizeof in);
    in.speed_mps = 5.0;
    in.has_gyro = true;
    in.gyro_radps = 0.31;
    double rate, var;
    cs_calib_yaw_rate(&p, &g_cal, &in, &rate, &var);
    CS_CHECK_NEAR(rate, 0.30, 1e-15);
    CS_CHECK(var > p.yaw_rate_sigma_radps * p.yaw_rate_sigma_radps);
    in.standstill = true;
    in.speed_mps = 0.0;
    cs_calib_yaw_rate(&p, &g_cal, &in, &rate, &var);
    CS_CHECK_NEAR(rate, 0.0, 0.0);
    /* No gyro: between the rear-wheel and the kinematic rate, nearer the less noisy one. */
    in.standstill = false;
    in.has_gyro = false;
    in.speed_mps = 8.0;
    in.steer_rad = 0.1;
    in.wheel_yaw_radps = 0.4;
    double kin = 8.0 * cs_tan(0.1) / p.wheelbase_m;
    cs_calib_yaw_rate(&p, &g_cal, &in, &rate, &var);
    CS_CHECK(rate > fmin(kin, 0.4) && rate < fmax(kin, 0.4));
}

static void a_glitch_is_rejected_and_counted(void) {
    cs_params_t p;
    cs_params_default(&p);
    drive(&p, &k_truth, true, 4);
    double before[CS_CALIB_N];
    memcpy(before, g_cal.x, sizeof before);
    uint32_t rejected = g_cal.n_rejected;
    cs_calib_input_t in;
    memset(&in, 0, sizeof in);
    in.stamp_us = 200000000;
    in.speed_mps = 8.0;
    in.has_gyro = true;
    in.gyro_radps = 2.0; /* a kerb strike: 2 rad/s that neither wheels nor steering saw */
    cs_calib_update(&p, &g_cal, &in);
    CS_CHECK(g_cal.n_rejected == rejected + 1);
    for (int i = 0; i < CS_CALIB_N; i++) {
        CS_CHECK_NEAR(g_cal.x[i], before[i], 0.0);
    }
}

/* Without a gyro only the difference of the rear wheels' and the steering's errors is observable:
 * nothing is learnt while moving, so no state drifts along the unobservable direction. */
static void without_a_gyro_nothing_moving_is_learnt(void) {
    cs_params_t p;
    cs_params_default(&p);
    drive(&p, &k_truth, false, 5);
    for (int i = 0; i < CS_CALIB_N; i++) {
        CS_CHECK_NEAR(g_cal.x[i], 0.0, 0.0);
    }
    CS_CHECK(g_cal.n_moving == 0);
}

static void off_means_nominal(void) {
    cs_params_t p;
    cs_params_default(&p);
    p.calib_enabled = 0;
    drive(&p, &k_truth, true, 6);
    for (int i = 0; i < CS_CALIB_N; i++) {
        CS_CHECK_NEAR(g_cal.x[i], 0.0, 0.0);
    }
}

/* The rolling radius from the rear-wheel yaw scale: a wheel 1 % larger than nominal reads the yaw and
 * the speed 1 % low; the corrected speed is the true one. */
static void speed_is_corrected_by_the_wheel_scale(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_calib_init(&p, &g_cal);
    g_cal.x[CS_CAL_DIFF_SCALE] = 1.0 / 1.01 - 1.0;
    cs_calib_input_t in;
    memset(&in, 0, sizeof in);
    in.speed_mps = 10.0 / 1.01;
    in.has_gyro = true;
    CS_CHECK_NEAR(cs_calib_speed_mps(&p, &g_cal, &in), 10.0, 1e-12);
    p.speed_scale_from_wheel_yaw = 0;
    CS_CHECK_NEAR(cs_calib_speed_mps(&p, &g_cal, &in), 10.0 / 1.01, 0.0);
}

CS_TEST_MAIN(CS_CASE(every_state_converges_to_its_truth), CS_CASE(a_perfect_car_stays_perfect),
             CS_CASE(yaw_rate_is_the_corrected_gyro_and_zero_at_standstill), CS_CASE(a_glitch_is_rejected_and_counted),
             CS_CASE(without_a_gyro_nothing_moving_is_learnt), CS_CASE(off_means_nominal),
             CS_CASE(speed_is_corrected_by_the_wheel_scale))
