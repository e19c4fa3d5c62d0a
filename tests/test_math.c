/*
 * Tests of the deterministic math (src/cs_math.c): measured accuracy against libm, special values,
 * identities, and a golden hash of output bits that must be the same on every machine.
 *
 * Accuracy is measured against libm's long double functions (x86: 64-bit mantissa, aarch64: 113-bit),
 * so the ulp figures are fractions, not whole ulps. The test itself may use libm and long double; the
 * core may not. Inputs come from a fixed-seed splitmix64 and exact bit/arith operations, so they are
 * the same bits everywhere (as long as this file, too, is built with -ffp-contract=off).
 */
#include "cs_math.h"
#include "cs_test.h"

#include <float.h>
#include <stdint.h>

/* ---- helpers --------------------------------------------------------------------------------- */

static uint64_t bits_of(double x) {
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

static double from_bits(uint64_t u) {
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}

static const uint64_t CANON_NAN = UINT64_C(0x7ff8000000000000);

typedef struct {
    uint64_t s;
} rng_t;

static uint64_t rng_next(rng_t *r) { /* splitmix64 */
    uint64_t z = (r->s += UINT64_C(0x9e3779b97f4a7c15));
    z = (z ^ (z >> 30)) * UINT64_C(0xbf58476d1ce4e5b9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94d049bb133111eb);
    return z ^ (z >> 31);
}

static double rng_uniform(rng_t *r, double lo, double hi) {
    double u = (double)(rng_next(r) >> 11) * 0x1p-53;
    return lo + (hi - lo) * u;
}

/* Random sign, exponent uniform in [emin, emax] (unbiased binary exponents), random mantissa. */
static double rng_logmag(rng_t *r, int emin, int emax) {
    uint64_t v = rng_next(r);
    int e = emin + (int)(v % (uint64_t)(emax - emin + 1));
    uint64_t mant = rng_next(r) & UINT64_C(0x000fffffffffffff);
    uint64_t sign = (v >> 63) << 63;
    return from_bits(sign | ((uint64_t)(e + 1023) << 52) | mant);
}

/* Any finite double, all bit patterns of sign/exponent/mantissa equally likely (subnormals too). */
static double rng_finite(rng_t *r) {
    uint64_t v = rng_next(r);
    if (((v >> 52) & 0x7ffu) == 0x7ffu) {
        v ^= UINT64_C(1) << 62;
    }
    return from_bits(v);
}

/* Error of y against the reference ref, in ulps of the double nearest ref (2^-1074 at least). */
static double ulp_err(double y, long double ref) {
    if (isnan(y) || isnan(ref)) {
        return (isnan(y) && isnan(ref)) ? 0.0 : 1e30;
    }
    if (isinf(ref) || isinf(y)) {
        return ((long double)y == ref) ? 0.0 : 1e30;
    }
    int e;
    (void)frexpl(ref, &e); /* |ref| = f 2^e, f in [0.5, 1) */
    int ue = e - 53 < -1074 ? -1074 : e - 53;
    long double ulp = ldexpl(1.0L, ue);
    return (double)(fabsl((long double)y - ref) / ulp);
}

typedef struct {
    const char *name;
    double max_ulp;
    double at_x;
    double at_y;
    long n;
} stat_t;

static void stat_add(stat_t *st, double err, double x, double y) {
    st->n++;
    if (err > st->max_ulp) {
        st->max_ulp = err;
        st->at_x = x;
        st->at_y = y;
    }
}

static void stat_print(const stat_t *st) {
    printf("  %-26s max %.3f ulp over %ld points (worst at %.17g", st->name, st->max_ulp, st->n, st->at_x);
    if (st->at_y != 0.0) {
        printf(", %.17g", st->at_y);
    }
    printf(")\n");
}

/* The target is ~2 ulp; the implementation measures under 1 (0.93 worst in a 60M-point scan). With a
 * long double wider than double the reference is near exact and 1 ulp is the bar; where long double
 * is just double (e.g. Apple arm64) the reference itself is ~0.5-1 ulp off, so allow 2. */
#if LDBL_MANT_DIG > DBL_MANT_DIG
#define ULP_LIMIT 1.0
#else
#define ULP_LIMIT 2.0
#endif

/* ---- accuracy -------------------------------------------------------------------------------- */

static void trig_point(stat_t st[3], double x) {
    stat_add(&st[0], ulp_err(cs_sin(x), sinl((long double)x)), x, 0.0);
    stat_add(&st[1], ulp_err(cs_cos(x), cosl((long double)x)), x, 0.0);
    stat_add(&st[2], ulp_err(cs_tan(x), tanl((long double)x)), x, 0.0);
}

static void check_stats(stat_t *st, int n) {
    for (int i = 0; i < n; i++) {
        stat_print(&st[i]);
        CS_CHECK(st[i].max_ulp < ULP_LIMIT);
    }
}

static void test_trig_accuracy(void) {
    rng_t r = {1};
    stat_t a[3] = {{"sin [-10,10]", 0, 0, 0, 0}, {"cos [-10,10]", 0, 0, 0, 0}, {"tan [-10,10]", 0, 0, 0, 0}};
    stat_t b[3] = {{"sin [-1e4,1e4]", 0, 0, 0, 0}, {"cos [-1e4,1e4]", 0, 0, 0, 0}, {"tan [-1e4,1e4]", 0, 0, 0, 0}};
    stat_t c[3] = {{"sin near k*pi/2, k<=2^19", 0, 0, 0, 0},
                   {"cos near k*pi/2, k<=2^19", 0, 0, 0, 0},
                   {"tan near k*pi/2, k<=2^19", 0, 0, 0, 0}};
    stat_t d[3] = {{"sin 2^17..2^1023", 0, 0, 0, 0},
                   {"cos 2^17..2^1023", 0, 0, 0, 0},
                   {"tan 2^17..2^1023", 0, 0, 0, 0}};
    stat_t e[1] = {{"tan steering [-1.5,1.5]", 0, 0, 0, 0}};
    for (int i = 0; i < 60000; i++) {
        trig_point(a, rng_uniform(&r, -10.0, 10.0));
    }
    for (int i = 0; i < 30000; i++) {
        trig_point(b, rng_uniform(&r, -1e4, 1e4));
    }
    /* the hard cases for range reduction: doubles next to multiples of pi/2 */
    for (int i = 0; i < 10000; i++) {
        double k = (double)(rng_next(&r) % (UINT64_C(1) << 19)) + 1.0;
        double x = k * CS_HALF_PI;
        uint64_t u = bits_of(x) + (rng_next(&r) % 9u) - 4u;
        trig_point(c, from_bits(u));
    }
    for (int i = 0; i < 10000; i++) {
        trig_point(d, rng_logmag(&r, 17, 1023));
    }
    for (int i = 0; i < 20000; i++) {
        double x = rng_uniform(&r, -1.5, 1.5);
        stat_add(&e[0], ulp_err(cs_tan(x), tanl((long double)x)), x, 0.0);
    }
    check_stats(a, 3);
    check_stats(b, 3);
    check_stats(c, 3);
    check_stats(d, 3);
    check_stats(e, 1);
}

static void test_atan2_accuracy(void) {
    rng_t r = {2};
    stat_t st[3] = {{"atan2 |y|,|x| in 1e-300..1e300", 0, 0, 0, 0},
                    {"atan2 unit-scale", 0, 0, 0, 0},
                    {"atan2 subnormal/huge mix", 0, 0, 0, 0}};
    for (int i = 0; i < 40000; i++) {
        double y = rng_logmag(&r, -996, 996);
        double x = rng_logmag(&r, -996, 996);
        stat_add(&st[0], ulp_err(cs_atan2(y, x), atan2l((long double)y, (long double)x)), y, x);
    }
    for (int i = 0; i < 40000; i++) {
        double y = rng_uniform(&r, -2.0, 2.0);
        double x = rng_uniform(&r, -2.0, 2.0);
        stat_add(&st[1], ulp_err(cs_atan2(y, x), atan2l((long double)y, (long double)x)), y, x);
    }
    for (int i = 0; i < 10000; i++) {
        double y = rng_finite(&r);
        double x = rng_finite(&r);
        stat_add(&st[2], ulp_err(cs_atan2(y, x), atan2l((long double)y, (long double)x)), y, x);
    }
    check_stats(st, 3);
}

/* The prototype fast atan2 (off by default): a few ulp is its contract. Measured 2026-12 on x86-64:
 * see the printed figures; the bar leaves a margin over them. */
#define FAST_ATAN2_ULP_LIMIT 4.0

static void test_atan2_fast_accuracy(void) {
    rng_t r = {12};
    stat_t st[3] = {{"atan2_fast |y|,|x| 1e-300..1e300", 0, 0, 0, 0},
                    {"atan2_fast unit-scale", 0, 0, 0, 0},
                    {"atan2_fast near the folds", 0, 0, 0, 0}};
    for (int i = 0; i < 40000; i++) {
        double y = rng_logmag(&r, -996, 996);
        double x = rng_logmag(&r, -996, 996);
        stat_add(&st[0], ulp_err(cs_atan2_fast(y, x), atan2l((long double)y, (long double)x)), y, x);
    }
    for (int i = 0; i < 200000; i++) {
        double y = rng_uniform(&r, -2.0, 2.0);
        double x = rng_uniform(&r, -2.0, 2.0);
        stat_add(&st[1], ulp_err(cs_atan2_fast(y, x), atan2l((long double)y, (long double)x)), y, x);
    }
    /* Around t = tan(pi/8) (the fold onto pi/4) and t = 1 (the swap), where rounding steps meet. */
    for (int i = 0; i < 40000; i++) {
        double t = (i % 2 ? 0.41421356237309503 : 1.0) * (1.0 + rng_uniform(&r, -1e-3, 1e-3));
        double x = rng_uniform(&r, 0.1, 100.0) * (i % 4 < 2 ? 1.0 : -1.0);
        stat_add(&st[2], ulp_err(cs_atan2_fast(t * x, x), atan2l((long double)(t * x), (long double)x)), t * x, x);
    }
    for (int i = 0; i < 3; i++) {
        stat_print(&st[i]);
        CS_CHECK(st[i].max_ulp < FAST_ATAN2_ULP_LIMIT);
    }
    /* The special cases are cs_atan2's, bit for bit. */
    const double sp[] = {0.0, -0.0, 1.0, -1.0, (double)HUGE_VAL, -(double)HUGE_VAL, (double)NAN, 0x1p-1074, DBL_MAX};
    for (size_t i = 0; i < sizeof sp / sizeof sp[0]; i++) {
        for (size_t j = 0; j < sizeof sp / sizeof sp[0]; j++) {
            double y = sp[i], x = sp[j];
            int special = y == 0.0 || x == 0.0 || isinf(y) || isinf(x) || isnan(y) || isnan(x);
            if (special) {
                CS_CHECK(bits_of(cs_atan2_fast(y, x)) == bits_of(cs_atan2(y, x)));
            }
        }
    }
}

static void test_exp_log_accuracy(void) {
    rng_t r = {3};
    stat_t st[5] = {{"exp [-745,709]", 0, 0, 0, 0},
                    {"exp [-1,1]", 0, 0, 0, 0},
                    {"log all positive doubles", 0, 0, 0, 0},
                    {"log [0.5,2]", 0, 0, 0, 0},
                    {"log subnormals", 0, 0, 0, 0}};
    for (int i = 0; i < 40000; i++) {
        double x = rng_uniform(&r, -745.0, 709.0);
        stat_add(&st[0], ulp_err(cs_exp(x), expl((long double)x)), x, 0.0);
    }
    for (int i = 0; i < 20000; i++) {
        double x = rng_uniform(&r, -1.0, 1.0);
        stat_add(&st[1], ulp_err(cs_exp(x), expl((long double)x)), x, 0.0);
    }
    for (int i = 0; i < 40000; i++) {
        double x = from_bits(bits_of(rng_finite(&r)) & ~(UINT64_C(1) << 63));
        if (x == 0.0) {
            continue;
        }
        stat_add(&st[2], ulp_err(cs_log(x), logl((long double)x)), x, 0.0);
    }
    for (int i = 0; i < 20000; i++) {
        double x = rng_uniform(&r, 0.5, 2.0);
        stat_add(&st[3], ulp_err(cs_log(x), logl((long double)x)), x, 0.0);
    }
    for (int i = 0; i < 5000; i++) {
        double x = from_bits((rng_next(&r) & UINT64_C(0x000fffffffffffff)) | 1u);
        stat_add(&st[4], ulp_err(cs_log(x), logl((long double)x)), x, 0.0);
    }
    check_stats(st, 5);
}

/* wrap_pi: the angle error |wrap(a) - a mod 2pi|, measured as a chord through sinl/cosl. */
static void test_wrap_accuracy(void) {
    rng_t r = {4};
    double max_err_rad = 0.0, worst = 0.0;
    for (int i = 0; i < 30000; i++) {
        double a = (i % 2) ? rng_uniform(&r, -1e6, 1e6) : rng_uniform(&r, -20.0, 20.0);
        double w = cs_wrap_pi(a);
        CS_CHECK(w > -CS_PI && w <= CS_PI);
        long double ds = sinl((long double)w) - sinl((long double)a);
        long double dc = cosl((long double)w) - cosl((long double)a);
        double err = (double)sqrtl(ds * ds + dc * dc);
        if (err > max_err_rad) {
            max_err_rad = err;
            worst = a;
        }
    }
    printf("  %-26s max %.3g rad (0.5 ulp of pi is 2.2e-16; worst at %.17g)\n", "wrap_pi |a|<=1e6", max_err_rad, worst);
    CS_CHECK(max_err_rad < 3e-16);
}

/* ---- special values -------------------------------------------------------------------------- */

#define CHECK_BITS(expr, expected_double) CS_CHECK(bits_of(expr) == bits_of(expected_double))
#define CHECK_CANON_NAN(expr) CS_CHECK(bits_of(expr) == CANON_NAN)

static void test_trig_special(void) {
    double inf = (double)HUGE_VAL;
    double qnan = from_bits(UINT64_C(0xfff8000000000123)); /* a negative NaN with a payload */
    CHECK_BITS(cs_sin(0.0), 0.0);
    CHECK_BITS(cs_sin(-0.0), -0.0);
    CHECK_BITS(cs_tan(-0.0), -0.0);
    CHECK_BITS(cs_cos(-0.0), 1.0);
    CHECK_BITS(cs_sin(0x1p-1074), 0x1p-1074);
    CHECK_BITS(cs_sin(-1e-300), -1e-300);
    CHECK_CANON_NAN(cs_sin(inf));
    CHECK_CANON_NAN(cs_cos(-inf));
    CHECK_CANON_NAN(cs_tan(inf));
    CHECK_CANON_NAN(cs_sin(qnan));
    CHECK_CANON_NAN(cs_tan(qnan));
    double s, c;
    cs_sincos(qnan, &s, &c);
    CHECK_CANON_NAN(s);
    CHECK_CANON_NAN(c);
    cs_sincos(-0.0, &s, &c);
    CHECK_BITS(s, -0.0);
    CHECK_BITS(c, 1.0);
    CS_CHECK_NEAR(cs_sin(CS_PI), 1.2246467991473532e-16, 1e-31);
    CS_CHECK_NEAR(cs_cos(CS_HALF_PI), 6.123233995736766e-17, 1e-32);
    CS_CHECK(cs_tan(CS_HALF_PI) > 1.6e16); /* finite: the double is not the pole */
    CS_CHECK(cs_tan(-CS_HALF_PI) < -1.6e16);
    CHECK_BITS(cs_cos(CS_PI), -1.0);
    CHECK_BITS(cs_sin(CS_HALF_PI), 1.0);
    /* huge arguments stay finite and in range (Payne-Hanek path) */
    double big[] = {0x1p20, 1e6, 1e22, 0x1.fffffffffffffp1023, -0x1.fffffffffffffp1023, 1e300};
    for (size_t i = 0; i < sizeof big / sizeof big[0]; i++) {
        cs_sincos(big[i], &s, &c);
        CS_CHECK(s >= -1.0 && s <= 1.0 && c >= -1.0 && c <= 1.0);
        CS_CHECK(isfinite(cs_tan(big[i])));
        CHECK_BITS(s, cs_sin(big[i]));
        CHECK_BITS(c, cs_cos(big[i]));
    }
    CS_CHECK_NEAR(cs_sin(1e22), -0.8522008497671888, 1e-16); /* the classic reduction test */
    /* The double closest to a multiple of pi/2 (Muller, Elementary Functions): 6381956970095103
     * 2^797, x mod pi/2 ~ 4.7e-19. Cancellation in the reduction would show here first. */
    double hard = ldexp(6381956970095103.0, 797);
    CS_CHECK(ulp_err(cs_sin(hard), sinl((long double)hard)) < ULP_LIMIT);
    CS_CHECK(ulp_err(cs_cos(hard), cosl((long double)hard)) < ULP_LIMIT);
    CS_CHECK(ulp_err(cs_tan(hard), tanl((long double)hard)) < ULP_LIMIT);
    CHECK_BITS(cs_sin(hard), 1.0); /* 80-digit mpmath: sin = 1 - 1e-37, cos = -4.6871659242546276e-19 */
    CS_CHECK_NEAR(cs_cos(hard), -4.6871659242546276e-19, 1e-34);
}

static void test_atan2_special(void) {
    double inf = (double)HUGE_VAL;
    double pi4 = CS_PI / 4.0, pi34 = 3.0 * CS_PI / 4.0;
    CHECK_BITS(cs_atan2(0.0, 0.0), 0.0);
    CHECK_BITS(cs_atan2(-0.0, 0.0), -0.0);
    CHECK_BITS(cs_atan2(0.0, -0.0), CS_PI);
    CHECK_BITS(cs_atan2(-0.0, -0.0), -CS_PI);
    CHECK_BITS(cs_atan2(0.0, 5.0), 0.0);
    CHECK_BITS(cs_atan2(-0.0, 5.0), -0.0);
    CHECK_BITS(cs_atan2(0.0, -5.0), CS_PI);
    CHECK_BITS(cs_atan2(-0.0, -5.0), -CS_PI);
    CHECK_BITS(cs_atan2(3.0, 0.0), CS_HALF_PI);
    CHECK_BITS(cs_atan2(3.0, -0.0), CS_HALF_PI);
    CHECK_BITS(cs_atan2(-3.0, 0.0), -CS_HALF_PI);
    CHECK_BITS(cs_atan2(inf, 1.0), CS_HALF_PI);
    CHECK_BITS(cs_atan2(-inf, -1.0), -CS_HALF_PI);
    CHECK_BITS(cs_atan2(inf, inf), pi4);
    CHECK_BITS(cs_atan2(-inf, inf), -pi4);
    CHECK_BITS(cs_atan2(inf, -inf), pi34);
    CHECK_BITS(cs_atan2(-inf, -inf), -pi34);
    CHECK_BITS(cs_atan2(1.0, inf), 0.0);
    CHECK_BITS(cs_atan2(-1.0, inf), -0.0);
    CHECK_BITS(cs_atan2(1.0, -inf), CS_PI);
    CHECK_BITS(cs_atan2(-1.0, -inf), -CS_PI);
    CHECK_BITS(cs_atan2(1.0, 1.0), pi4);
    CHECK_BITS(cs_atan2(-2.0, -2.0), -pi34);
    CHECK_BITS(cs_atan2(1e-300, 1e300), 0.0); /* underflows to +0, like C99 */
    CHECK_BITS(cs_atan2(1e300, 1e-300), CS_HALF_PI);
    CHECK_BITS(cs_atan2(0x1p-1074, 1.0), 0x1p-1074);
    CHECK_CANON_NAN(cs_atan2((double)NAN, 1.0));
    CHECK_CANON_NAN(cs_atan2(1.0, -(double)NAN));
    CHECK_CANON_NAN(cs_atan2((double)NAN, (double)NAN));
    /* full range: the result never leaves [-pi, pi] */
    rng_t r = {5};
    for (int i = 0; i < 2000; i++) {
        double v = cs_atan2(rng_finite(&r), rng_finite(&r));
        CS_CHECK(v >= -CS_PI && v <= CS_PI);
    }
}

static void test_exp_log_special(void) {
    double inf = (double)HUGE_VAL;
    CHECK_BITS(cs_exp(0.0), 1.0);
    CHECK_BITS(cs_exp(-0.0), 1.0);
    CHECK_BITS(cs_exp(inf), inf);
    CHECK_BITS(cs_exp(-inf), 0.0);
    CHECK_CANON_NAN(cs_exp((double)NAN));
    CHECK_BITS(cs_exp(1.0), 2.718281828459045);
    CS_CHECK(isfinite(cs_exp(709.78)));
    CS_CHECK(cs_exp(709.782712893384) > 1.7976e308); /* just under DBL_MAX */
    CHECK_BITS(cs_exp(709.79), inf);
    CHECK_BITS(cs_exp(1e300), inf);
    CHECK_BITS(cs_exp(-745.13), 0x1p-1074); /* the smallest subnormal */
    CHECK_BITS(cs_exp(-745.14), 0.0);
    CHECK_BITS(cs_exp(-1e300), 0.0);
    CS_CHECK_NEAR(cs_exp(-708.5) / 0x1p-1022, (double)(expl(-708.5L) / 0x1p-1022L), 1e-15);
    CHECK_BITS(cs_exp(1e-300), 1.0);

    CHECK_BITS(cs_log(1.0), 0.0);
    CHECK_BITS(cs_log(0.0), -inf);
    CHECK_BITS(cs_log(-0.0), -inf);
    CHECK_BITS(cs_log(inf), inf);
    CHECK_CANON_NAN(cs_log(-1.0));
    CHECK_CANON_NAN(cs_log(-inf));
    CHECK_CANON_NAN(cs_log(-0x1p-1074));
    CHECK_CANON_NAN(cs_log((double)NAN));
    CHECK_BITS(cs_log(2.0), 0x1.62e42fefa39efp-1); /* ln 2 rounded */
    CS_CHECK_NEAR(cs_log(0x1p-1074), -744.44007192138126, 2e-13);
    CS_CHECK_NEAR(cs_log(DBL_MAX), 709.78271289338397, 2e-13);
    /* exp(log x) and log(exp x) */
    rng_t r = {6};
    for (int i = 0; i < 2000; i++) {
        double x = rng_uniform(&r, 1e-3, 1e3);
        CS_CHECK_NEAR(cs_exp(cs_log(x)) / x, 1.0, 1e-12);
        double y = rng_uniform(&r, -700.0, 700.0);
        CS_CHECK_NEAR(cs_log(cs_exp(y)), y, 2e-13);
    }
}

static void test_sqrt_hypot(void) {
    CHECK_BITS(cs_sqrt(4.0), 2.0);
    CHECK_BITS(cs_sqrt(-0.0), -0.0);
    CHECK_BITS(cs_sqrt((double)HUGE_VAL), (double)HUGE_VAL);
    CHECK_CANON_NAN(cs_sqrt(-1.0));
    CHECK_CANON_NAN(cs_sqrt(-(double)HUGE_VAL));
    CHECK_CANON_NAN(cs_sqrt(from_bits(UINT64_C(0x7ff0000000000001))));
    CHECK_BITS(cs_sqrt(2.0), sqrt(2.0));
    CHECK_BITS(cs_hypot2(3.0, 4.0), 5.0);
    CHECK_BITS(cs_hypot2(-3.0, 0.0), 3.0);
    CHECK_BITS(cs_hypot2(0.0, -0.0), 0.0);
    CHECK_CANON_NAN(cs_hypot2((double)NAN, 1.0));
    CHECK_BITS(cs_hypot2((double)HUGE_VAL, 1.0), (double)HUGE_VAL);
}

/* ---- identities ------------------------------------------------------------------------------ */

static void test_identities(void) {
    rng_t r = {7};
    double worst_pyth = 0.0;
    for (int i = 0; i < 20000; i++) {
        double x = (i % 2) ? rng_uniform(&r, -10.0, 10.0) : rng_uniform(&r, -1e5, 1e5);
        double s, c;
        cs_sincos(x, &s, &c);
        CHECK_BITS(s, cs_sin(x));
        CHECK_BITS(c, cs_cos(x));
        double d = s * s + c * c - 1.0;
        d = d < 0 ? -d : d;
        worst_pyth = d > worst_pyth ? d : worst_pyth;
        CS_CHECK(s >= -1.0 && s <= 1.0 && c >= -1.0 && c <= 1.0);
        CHECK_BITS(cs_sin(-x), -s); /* odd */
        CHECK_BITS(cs_cos(-x), c);  /* even */
        CHECK_BITS(cs_tan(-x), -cs_tan(x));
        /* atan2 inverts sincos on (-pi, pi] */
        double w = cs_wrap_pi(x);
        double s2, c2;
        cs_sincos(w, &s2, &c2);
        CS_CHECK_NEAR(cs_atan2(s2, c2), w, 1e-15);
    }
    printf("  %-26s max |sin^2+cos^2-1| %.3g\n", "sincos identity", worst_pyth);
    CS_CHECK(worst_pyth <= 0x1p-52);
}

static void test_wrap_special(void) {
    CHECK_BITS(cs_wrap_pi(0.0), 0.0);
    CHECK_BITS(cs_wrap_pi(-0.0), -0.0);
    CHECK_BITS(cs_wrap_pi(CS_PI), CS_PI);
    CHECK_BITS(cs_wrap_pi(-CS_PI), CS_PI); /* -pi and pi are one angle; (-pi, pi] keeps +pi */
    CHECK_BITS(cs_wrap_pi(1.0), 1.0);      /* inside the range: returned as is */
    CHECK_BITS(cs_wrap_pi(-3.0), -3.0);
    CHECK_BITS(cs_wrap_pi(CS_TWO_PI), -0x1.1a62633145c07p-52); /* -(2pi - CS_TWO_PI) rounded */
    /* CS_PI + 1 ulp minus 2 pi rounds to exactly -CS_PI, so it is returned as +CS_PI */
    double next_pi = from_bits(bits_of(CS_PI) + 1u);
    CHECK_BITS(cs_wrap_pi(next_pi), CS_PI);
    CHECK_BITS(cs_wrap_pi(-next_pi), CS_PI);
    double past_pi = from_bits(bits_of(CS_PI) + 4u); /* further past +pi: just above -pi */
    double w = cs_wrap_pi(past_pi);
    CS_CHECK(w > -CS_PI && w < -3.14159265358979);
    CHECK_BITS(cs_wrap_pi(-past_pi), -w);
    /* the double 3*CS_PI is below 3 pi, so it wraps just below +pi; its negation just above -pi */
    CS_CHECK_NEAR(cs_wrap_pi(3.0 * CS_PI), CS_PI, 1e-15);
    CS_CHECK_NEAR(cs_wrap_pi(-3.0 * CS_PI), -CS_PI, 1e-15);
    CS_CHECK(cs_wrap_pi(-3.0 * CS_PI) > -CS_PI);
    CS_CHECK_NEAR(cs_wrap_pi(1e6), 1e6 - 159155.0 * CS_TWO_PI, 1e-9);
    CS_CHECK_NEAR(cs_wrap_pi(0.5 + 100.0 * CS_TWO_PI), 0.5, 1e-13);
    CS_CHECK_NEAR(cs_wrap_pi(-0.5 - 100.0 * CS_TWO_PI), -0.5, 1e-13);
    CHECK_CANON_NAN(cs_wrap_pi((double)HUGE_VAL));
    CHECK_CANON_NAN(cs_wrap_pi((double)NAN));
    /* in range and idempotent for every finite input */
    rng_t r = {8};
    for (int i = 0; i < 5000; i++) {
        double a = (i % 2) ? rng_finite(&r) : rng_uniform(&r, -1e6, 1e6);
        double v = cs_wrap_pi(a);
        CS_CHECK(v > -CS_PI && v <= CS_PI);
        CHECK_BITS(cs_wrap_pi(v), v);
    }
}

/* ---- golden bits ----------------------------------------------------------------------------- */

/*
 * FNV-1a over the raw bits of every function's outputs on 20000 fixed inputs. The expected value
 * was computed once on x86_64 and confirmed identical on aarch64 (gcc cross build under qemu).
 * It is what lets CI catch a change in the math or a machine/compiler that gives other bits (an
 * FMA contraction, a flag like -ffast-math, a libm call sneaking in). If a deliberate change to
 * cs_math.c alters it, update the constant in the same change, after checking on both machines.
 */
#define GOLDEN_HASH UINT64_C(0x1b4fd1845eba57bc)

static uint64_t fnv1a_double(uint64_t h, double v) {
    uint64_t u = bits_of(v);
    for (int i = 0; i < 8; i++) {
        h ^= (u >> (8 * i)) & 0xffu;
        h *= UINT64_C(0x100000001b3);
    }
    return h;
}

static double golden_input(rng_t *r, int i) {
    static const double specials[] = {0.0,
                                      -0.0,
                                      (double)HUGE_VAL,
                                      -(double)HUGE_VAL,
                                      (double)NAN,
                                      0x1p-1074,
                                      -0x1p-1074,
                                      0x1p-1022,
                                      DBL_MAX,
                                      -DBL_MAX,
                                      1.0,
                                      -1.0,
                                      CS_PI,
                                      -CS_PI,
                                      CS_HALF_PI,
                                      CS_TWO_PI,
                                      709.78,
                                      -745.13,
                                      1e6,
                                      0x1p20,
                                      1e22,
                                      0.5,
                                      2.0,
                                      1.5};
    if (i < (int)(sizeof specials / sizeof specials[0])) {
        return specials[i];
    }
    switch (i % 5) {
    case 0: return rng_uniform(r, -10.0, 10.0);
    case 1: return rng_uniform(r, -1e4, 1e4);
    case 2: return rng_uniform(r, -745.0, 710.0);
    case 3: return rng_finite(r);
    default: return rng_logmag(r, -1000, 1000);
    }
}

static void test_golden_bits(void) {
    rng_t r = {20240611};
    uint64_t h = UINT64_C(0xcbf29ce484222325);
    double prev = 1.0;
    for (int i = 0; i < 20000; i++) {
        double x = golden_input(&r, i);
        double s, c;
        cs_sincos(x, &s, &c);
        h = fnv1a_double(h, cs_sin(x));
        h = fnv1a_double(h, cs_cos(x));
        h = fnv1a_double(h, s);
        h = fnv1a_double(h, c);
        h = fnv1a_double(h, cs_tan(x));
        h = fnv1a_double(h, cs_atan2(x, prev));
        h = fnv1a_double(h, cs_atan2(prev, x));
        h = fnv1a_double(h, cs_exp(x));
        h = fnv1a_double(h, cs_log(x));
        h = fnv1a_double(h, cs_log(-x));
        h = fnv1a_double(h, cs_sqrt(x));
        h = fnv1a_double(h, cs_wrap_pi(x));
        h = fnv1a_double(h, cs_hypot2(x, prev));
        prev = x;
    }
    printf("  golden hash 0x%016llx (expected 0x%016llx)\n", (unsigned long long)h, (unsigned long long)GOLDEN_HASH);
    CS_CHECK(h == GOLDEN_HASH);
}

CS_TEST_MAIN(CS_CASE(test_trig_accuracy), CS_CASE(test_atan2_accuracy), CS_CASE(test_atan2_fast_accuracy),
             CS_CASE(test_exp_log_accuracy), CS_CASE(test_wrap_accuracy), CS_CASE(test_trig_special),
             CS_CASE(test_atan2_special), CS_CASE(test_exp_log_special), CS_CASE(test_sqrt_hypot),
             CS_CASE(test_identities), CS_CASE(test_wrap_special), CS_CASE(test_golden_bits))
