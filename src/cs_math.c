/*
 * Deterministic math for the core (contract in cs_math.h).
 *
 * Method, shared by all functions: reduce the argument exactly (or in double-double, hi + lo, with
 * error far below an ulp), evaluate a short polynomial for the small remaining part, and carry the
 * big terms in double-double with error-free transformations (TwoSum, Dekker's TwoProd through
 * Veltkamp splitting; no FMA), so only the final addition rounds visibly.
 *
 * Polynomial coefficients: minimax on relative error, found by a Remez exchange in 60-digit
 * arithmetic (mpmath), the target functions evaluated from their Taylor series so that nothing
 * cancels near 0, then rounded to the nearest double. For each the interval, number of
 * coefficients and max relative error of the rounded polynomial are stated beside it; the error of
 * the polynomial is then scaled down by how small its term is against the result.
 * Split constants (pi/2 in 33-bit parts, ln 2 in 42 bits plus rest, hi + lo pairs) and the bits of
 * 2/pi were computed with 400-digit mpmath. Everything is in C99 hex-float form, so the value is
 * exactly what is written.
 */
#include "cs_math.h"

#include <float.h>
#include <stdint.h>
#include <string.h>

#if defined(__FAST_MATH__)
#error "cs_math.c must not be built with -ffast-math: it relies on exact IEEE 754 evaluation"
#endif
#if !defined(FLT_EVAL_METHOD) || FLT_EVAL_METHOD != 0
#error "cs_math.c needs FLT_EVAL_METHOD == 0 (no excess precision, e.g. no x87)"
#endif
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF /* GCC ignores this pragma; the build passes -ffp-contract=off */
#endif

/* ---- bits ------------------------------------------------------------------------------------ */

#define CS_SIGN_MASK UINT64_C(0x8000000000000000)
#define CS_EXP_MASK UINT64_C(0x7ff0000000000000)
#define CS_MANT_MASK UINT64_C(0x000fffffffffffff)

static uint64_t cs_math_bits(double x) {
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

static double cs_math_from_bits(uint64_t u) {
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}

/* One NaN for every NaN result: x86 and aarch64 disagree on the sign of a generated NaN. */
static double cs_math_nan(void) {
    return cs_math_from_bits(UINT64_C(0x7ff8000000000000));
}

double cs_math_canonical_nan(void) {
    return cs_math_nan();
}

static int cs_math_is_finite(double x) {
    return (cs_math_bits(x) & CS_EXP_MASK) != CS_EXP_MASK;
}

static int cs_math_is_nan(double x) {
    return x != x;
}

static double cs_math_abs(double x) {
    return cs_math_from_bits(cs_math_bits(x) & ~CS_SIGN_MASK);
}

static int cs_math_sign_bit(double x) {
    return (cs_math_bits(x) & CS_SIGN_MASK) != 0;
}

/* 2^k for -1022 <= k <= 1023, exactly. */
static double cs_math_pow2(int k) {
    return cs_math_from_bits((uint64_t)(k + 1023) << 52);
}

/* Nearest integer (ties to even) as a double, for |v| < 2^51: the add rounds at the units place. */
static double cs_math_round_int(double v) {
    const double magic = 0x1.8p52;
    return (v + magic) - magic;
}

/* ---- error-free transformations --------------------------------------------------------------- */

/* s + e == a + b exactly (Knuth's TwoSum, any order of magnitudes). */
static void cs_math_two_sum(double a, double b, double *s, double *e) {
    double sum = a + b;
    double bb = sum - a;
    *e = (a - (sum - bb)) + (b - bb);
    *s = sum;
}

/* s + e == a + b exactly, when |a| >= |b| or a == 0 (Dekker's Fast2Sum). */
static void cs_math_fast_two_sum(double a, double b, double *s, double *e) {
    double sum = a + b;
    *e = b - (sum - a);
    *s = sum;
}

/* Veltkamp split: x == hi + lo, each with at most 26 significant bits. Needs |x| < 2^995. */
static void cs_math_split(double x, double *hi, double *lo) {
    double c = 134217729.0 * x; /* 2^27 + 1 */
    double h = c - (c - x);
    *hi = h;
    *lo = x - h;
}

/* p + e == a * b exactly (Dekker's TwoProd without FMA), barring under/overflow. */
static void cs_math_two_prod(double a, double b, double *p, double *e) {
    double ah, al, bh, bl;
    double prod = a * b;
    cs_math_split(a, &ah, &al);
    cs_math_split(b, &bh, &bl);
    *e = ((ah * bh - prod) + ah * bl + al * bh) + al * bl;
    *p = prod;
}

/* (qh + ql) ~= (ah + al) / (bh + bl), to about 2^-100 relative: one Newton correction. */
static void cs_math_dd_div(double ah, double al, double bh, double bl, double *qh, double *ql) {
    double q = ah / bh;
    double ph, pl;
    cs_math_two_prod(q, bh, &ph, &pl);
    /* ah - ph is exact (Sterbenz: ph is within an ulp of ah). */
    *ql = ((((ah - ph) - pl) + al) - q * bl) / bh;
    *qh = q;
}

/* ---- constants -------------------------------------------------------------------------------- */

/* pi/2 = PIO2_1 + PIO2_2 + PIO2_3 + PIO2_3T to ~2^-152. The first three have 33 significant bits,
 * so n * part is exact for |n| < 2^20: that bounds the Cody-Waite path to |x| < 2^20. */
static const double PIO2_1 = 0x1.921fb544p+0;
static const double PIO2_2 = 0x1.0b4611a6p-34;
static const double PIO2_3 = 0x1.3198a2ep-69;
static const double PIO2_3T = 0x1.b839a252049c1p-104;
static const double INV_PIO2 = 0x1.45f306dc9c883p-1; /* 2/pi rounded */

/* hi + lo pairs, lo = the rounded rest */
static const double PIO2_HI = 0x1.921fb54442d18p+0, PIO2_LO = 0x1.1a62633145c07p-54;
static const double PI_HI = 0x1.921fb54442d18p+1, PI_LO = 0x1.1a62633145c07p-53;
static const double PIO4_HI = 0x1.921fb54442d18p-1, PIO4_LO = 0x1.1a62633145c07p-55;
static const double ATAN_HALF_HI = 0x1.dac670561bb4fp-2, ATAN_HALF_LO = 0x1.a2b7f222f65e2p-56;

/* ln 2 = LN2_HI + LN2_LO; LN2_HI has 42 significant bits so k * LN2_HI is exact for |k| < 2^11. */
static const double LN2_HI = 0x1.62e42fefa38p-1;
static const double LN2_LO = 0x1.ef35793c7673p-45;
static const double INV_LN2 = 0x1.71547652b82fep+0;
static const double SQRT2 = 0x1.6a09e667f3bcdp+0;

/* Bits of 2/pi after the binary point, 32 a word, most significant first (1280 bits; the largest
 * double needs words up to index 36). */
#define CS_TWO_OVER_PI_WORDS 40
static const uint32_t TWO_OVER_PI[CS_TWO_OVER_PI_WORDS] = {
    0xa2f9836eu, 0x4e441529u, 0xfc2757d1u, 0xf534ddc0u, 0xdb629599u, 0x3c439041u, 0xfe5163abu, 0xdebbc561u,
    0xb7246e3au, 0x424dd2e0u, 0x06492eeau, 0x09d1921cu, 0xfe1deb1cu, 0xb129a73eu, 0xe88235f5u, 0x2ebb4484u,
    0xe99c7026u, 0xb45f7e41u, 0x3991d639u, 0x835339f4u, 0x9c845f8bu, 0xbdf9283bu, 0x1ff897ffu, 0xde05980fu,
    0xef2f118bu, 0x5a0a6d1fu, 0x6d367ecfu, 0x27cb09b7u, 0x4f463f66u, 0x9e5fea2du, 0x7527bac7u, 0xebe5f17bu,
    0x3d0739f7u, 0x8a5292eau, 0x6bfb5fb1u, 0x1f8d5d08u, 0x56033046u, 0xfc7b6babu, 0xf0cfbc20u, 0x9af4361du,
};

/* ---- argument reduction x = n pi/2 + r, |r| <= ~pi/4 --------------------------------------------- */

/* Cody-Waite for pi/4 < ax < 2^20. Returns n mod 4, r = rh + rl (error < 2^-120 absolute). */
static int cs_math_rem_pio2_medium(double ax, double *rh, double *rl) {
    double nd = cs_math_round_int(ax * INV_PIO2);
    double a, ea, b, eb;
    /* nd * PIO2_1 is exact and close to ax, so the subtraction is exact too (Sterbenz). */
    double t = ax - nd * PIO2_1;
    cs_math_two_sum(t, -(nd * PIO2_2), &a, &ea);
    cs_math_two_sum(a, -(nd * PIO2_3), &b, &eb);
    /* Near a multiple of pi/2 the leading parts cancel; the exact error terms keep ~100 bits. */
    cs_math_two_sum(b, (ea + eb) - nd * PIO2_3T, rh, rl);
    return (int)((int64_t)nd & 3);
}

/* Bits [pos, pos + 31] of the little-endian 9-limb integer p (zero above the top). */
static uint32_t cs_math_get32(const uint32_t p[9], int pos) {
    int limb = pos / 32;
    int sh = pos % 32;
    uint64_t lo = (uint64_t)p[limb] >> sh;
    uint64_t hi = (sh != 0 && limb + 1 < 9) ? (uint64_t)p[limb + 1] << (32 - sh) : 0u;
    return (uint32_t)((lo | hi) & 0xffffffffu);
}

/*
 * Payne-Hanek for ax >= 2^20 (finite): ax = m 2^E with m a 53-bit integer, so ax * 2/pi mod 4 needs
 * only the bits of 2/pi from about position E on (earlier ones multiply m 2^E into multiples of 4).
 * m times 7 words (224 bits) of them, in exact integer arithmetic, leaves at least 191 fraction
 * bits; 128 of them are kept, enough for the closest any double comes to a multiple of pi/2
 * (about 2^-62 relative). Returns n mod 4, r = rh + rl.
 */
static int cs_math_rem_pio2_large(double ax, double *rh, double *rl) {
    uint64_t ix = cs_math_bits(ax);
    int e_bits = (int)(ix >> 52);
    uint64_t m = (ix & CS_MANT_MASK) | (UINT64_C(1) << 52);
    int e = e_bits - 1075;                /* ax = m * 2^e, e >= -32 here */
    int k0 = (e >= 2) ? (e - 2) / 32 : 0; /* first word whose bits matter mod 4 */
    int frac_bits = 32 * (k0 + 7) - e;    /* binary point of the product, from bit 0 */
    uint32_t mw[2] = {(uint32_t)(m & 0xffffffffu), (uint32_t)(m >> 32)};
    uint32_t ww[7];
    uint32_t p[9] = {0};
    for (int j = 0; j < 7; j++) {
        ww[j] = TWO_OVER_PI[k0 + 6 - j]; /* little-endian limbs */
    }
    for (int i = 0; i < 2; i++) {
        uint64_t carry = 0;
        for (int j = 0; j < 7; j++) {
            uint64_t cur = (uint64_t)mw[i] * ww[j] + p[i + j] + carry;
            p[i + j] = (uint32_t)(cur & 0xffffffffu);
            carry = cur >> 32;
        }
        p[i + 7] = (uint32_t)carry;
    }
    int q = (int)(cs_math_get32(p, frac_bits) & 3u);
    uint64_t hi = ((uint64_t)cs_math_get32(p, frac_bits - 32) << 32) | cs_math_get32(p, frac_bits - 64);
    uint64_t lo = ((uint64_t)cs_math_get32(p, frac_bits - 96) << 32) | cs_math_get32(p, frac_bits - 128);
    int neg = (int)(hi >> 63);
    if (neg) { /* fraction >= 1/2: round n up, r = -(1 - fraction) */
        q = (q + 1) & 3;
        hi = ~hi;
        lo = ~lo + 1u;
        if (lo == 0) {
            hi += 1u;
        }
    }
    int lz = 0;
    for (int i = 0; i < 127 && (hi >> 63) == 0; i++) {
        hi = (hi << 1) | (lo >> 63);
        lo <<= 1;
        lz++;
    }
    if ((hi >> 63) == 0) { /* fraction exactly 0: cannot happen for a double, pi is irrational */
        *rh = 0.0;
        *rl = 0.0;
        return q;
    }
    /* fraction = (a 2^-53 + b 2^-106) 2^-lz, a and b 53-bit integers (exact conversions) */
    double a = (double)(hi >> 11);
    double b = (double)(((hi & 0x7ffu) << 42) | (lo >> 22));
    double fh = a * cs_math_pow2(-53 - lz);
    double fl = b * cs_math_pow2(-106 - lz);
    double ph, pl;
    cs_math_two_prod(fh, PIO2_HI, &ph, &pl);
    pl += fh * PIO2_LO + fl * PIO2_HI;
    cs_math_fast_two_sum(ph, pl, rh, rl);
    if (neg) {
        *rh = -*rh;
        *rl = -*rl;
    }
    return q;
}

/* ax finite, >= 0. */
static int cs_math_rem_pio2(double ax, double *rh, double *rl) {
    if (ax <= PIO4_HI) {
        *rh = ax;
        *rl = 0.0;
        return 0;
    }
    if (ax < 0x1p20) {
        return cs_math_rem_pio2_medium(ax, rh, rl);
    }
    return cs_math_rem_pio2_large(ax, rh, rl);
}

/* ---- sin / cos / tan kernels on |r| <= ~pi/4, r = rh + rl ---------------------------------------- */

/* sin r = r - r^3 S(r^2). Minimax, 7 coefficients, z in [0, 0.617], rel. error 2^-54.0. */
static double cs_math_poly_s(double z) {
    return 0x1.5555555555555p-3 +
           z * (-0x1.111111111111p-7 +
                z * (0x1.a01a01a019928p-13 +
                     z * (-0x1.71de3a545ed6bp-19 +
                          z * (0x1.ae64540fffd72p-26 + z * (-0x1.61217d0466669p-33 + z * 0x1.ab16b738b77fap-41)))));
}

/* cos r = 1 - r^2/2 + r^4 C(r^2). Minimax, 6 coefficients, z in [0, 0.617], rel. error 2^-54.0. */
static double cs_math_poly_c(double z) {
    return 0x1.5555555555555p-5 +
           z * (-0x1.6c16c16c16962p-10 +
                z * (0x1.a01a019f4d977p-16 +
                     z * (-0x1.27e4fa1693bd8p-22 + z * (0x1.1eeb67b39e5c8p-29 + z * -0x1.907cd5d9bd7d2p-37))));
}

/* sin(rh + rl) = sh + sl with sh = rh: sin(rh) + rl cos(rh), cos(rh) ~ 1 - rh^2/2. */
static void cs_math_sin_k(double rh, double rl, double *sh, double *sl) {
    double z = rh * rh;
    double v = z * rh;
    *sl = (rl - 0.5 * z * rl) - v * cs_math_poly_s(z);
    *sh = rh;
}

/* cos(rh + rl) = ch + cl: cos(rh) - rl sin(rh); 1 - rh^2/2 carried exactly. */
static void cs_math_cos_k(double rh, double rl, double *ch, double *cl) {
    double zh, zl;
    cs_math_two_prod(rh, rh, &zh, &zl);
    double hz = 0.5 * zh;
    double w = 1.0 - hz;
    double e1 = (1.0 - w) - hz; /* exact: the rounding error of w */
    *cl = (e1 - 0.5 * zl) + (zh * zh * cs_math_poly_c(zh) - rl * rh);
    *ch = w;
}

/* ---- sin, cos, sincos, tan ------------------------------------------------------------------- */

/* Below 2^-27, sin x and tan x round to x and cos x rounds to 1. */
#define CS_TRIG_TINY 0x1p-27

double cs_sin(double x) {
    if (!cs_math_is_finite(x)) {
        return cs_math_nan();
    }
    double ax = cs_math_abs(x);
    if (ax < CS_TRIG_TINY) {
        return x;
    }
    double rh, rl, h, l;
    int n = cs_math_rem_pio2(ax, &rh, &rl);
    if (n & 1) {
        cs_math_cos_k(rh, rl, &h, &l);
    } else {
        cs_math_sin_k(rh, rl, &h, &l);
    }
    double y = h + l;
    if (n & 2) {
        y = -y;
    }
    return cs_math_sign_bit(x) ? -y : y;
}

double cs_cos(double x) {
    if (!cs_math_is_finite(x)) {
        return cs_math_nan();
    }
    double ax = cs_math_abs(x);
    if (ax < CS_TRIG_TINY) {
        return 1.0;
    }
    double rh, rl, h, l;
    int n = cs_math_rem_pio2(ax, &rh, &rl);
    if (n & 1) {
        cs_math_sin_k(rh, rl, &h, &l);
    } else {
        cs_math_cos_k(rh, rl, &h, &l);
    }
    double y = h + l;
    return ((n + 1) & 2) ? -y : y;
}

void cs_sincos(double x, double *s, double *c) {
    if (!cs_math_is_finite(x)) {
        *s = cs_math_nan();
        *c = cs_math_nan();
        return;
    }
    double ax = cs_math_abs(x);
    if (ax < CS_TRIG_TINY) {
        *s = x;
        *c = 1.0;
        return;
    }
    double rh, rl, sh, sl, ch, cl;
    int n = cs_math_rem_pio2(ax, &rh, &rl);
    cs_math_sin_k(rh, rl, &sh, &sl);
    cs_math_cos_k(rh, rl, &ch, &cl);
    double sr = sh + sl;
    double cr = ch + cl;
    double ys = (n & 1) ? cr : sr;
    double yc = (n & 1) ? sr : cr;
    if (n & 2) {
        ys = -ys;
    }
    if ((n + 1) & 2) {
        yc = -yc;
    }
    *s = cs_math_sign_bit(x) ? -ys : ys;
    *c = yc;
}

/* tan = sin/cos (even n) or -cos/sin (odd n), divided in double-double so one rounding remains. */
double cs_tan(double x) {
    if (!cs_math_is_finite(x)) {
        return cs_math_nan();
    }
    double ax = cs_math_abs(x);
    if (ax < CS_TRIG_TINY) {
        return x;
    }
    double rh, rl, sh, sl, ch, cl, qh, ql, y;
    int n = cs_math_rem_pio2(ax, &rh, &rl);
    cs_math_sin_k(rh, rl, &sh, &sl);
    cs_math_cos_k(rh, rl, &ch, &cl);
    cs_math_fast_two_sum(sh, sl, &sh, &sl);
    cs_math_fast_two_sum(ch, cl, &ch, &cl);
    if (n & 1) {
        cs_math_dd_div(ch, cl, sh, sl, &qh, &ql);
        y = -(qh + ql);
    } else {
        cs_math_dd_div(sh, sl, ch, cl, &qh, &ql);
        y = qh + ql;
    }
    return cs_math_sign_bit(x) ? -y : y;
}

/* ---- atan2 ----------------------------------------------------------------------------------- */

/* atan u = u - u^3 A(u^2). Minimax, 12 coefficients, z in [0, (7/16)^2], rel. error 2^-53.8. */
static double cs_math_poly_a(double z) {
    return 0x1.5555555555555p-2 +
           z * (-0x1.99999999998cap-3 +
                z * (0x1.24924924858e8p-3 +
                     z * (-0x1.c71c71bd52eeap-4 +
                          z * (0x1.745d1552e8d7p-4 +
                               z * (-0x1.3b1376694c06cp-4 +
                                    z * (0x1.110ca60ef640dp-4 +
                                         z * (-0x1.e17131ed68dbdp-5 +
                                              z * (0x1.ab5e0ae0ec316p-5 +
                                                   z * (-0x1.701255ab338b3p-5 +
                                                        z * (0x1.0f87a102a2648p-5 + z * -0x1.e4a235b9b63aep-7))))))))));
}

/*
 * atan(th + tl) = vh + vl for 2^-27 <= t <= 1. Reduced to |u| <= 7/16 through
 * atan t = atan c + atan((t - c) / (1 + t c)) with c = 1/2 on [7/16, 11/16) and c = 1 above; the
 * quotient is kept in double-double.
 */
static void cs_math_atan_dd(double th, double tl, double *vh, double *vl) {
    double uh, ul, ch = 0.0, cl = 0.0;
    if (th < 0x1.cp-2) { /* 7/16 */
        uh = th;
        ul = tl;
    } else {
        double dh, dl;
        if (th < 0x1.6p-1) { /* 11/16: u = (2t - 1) / (2 + t); 2t - 1 is exact */
            cs_math_two_sum(2.0, th, &dh, &dl);
            cs_math_dd_div(2.0 * th - 1.0, 2.0 * tl, dh, dl + tl, &uh, &ul);
            ch = ATAN_HALF_HI;
            cl = ATAN_HALF_LO;
        } else { /* u = (t - 1) / (1 + t); t - 1 is exact */
            cs_math_two_sum(1.0, th, &dh, &dl);
            cs_math_dd_div(th - 1.0, tl, dh, dl + tl, &uh, &ul);
            ch = PIO4_HI;
            cl = PIO4_LO;
        }
    }
    double z = uh * uh;
    /* atan(uh + ul) ~ atan(uh) + ul / (1 + uh^2) */
    double tail = ul / (1.0 + z) - uh * z * cs_math_poly_a(z);
    double h, e;
    cs_math_two_sum(ch, uh, &h, &e);
    cs_math_fast_two_sum(h, e + (cl + tail), vh, vl);
}

/* v = k - v for a constant k = kh + kl, in double-double. */
static void cs_math_dd_rsub(double kh, double kl, double *vh, double *vl) {
    double h, e;
    cs_math_two_sum(kh, -*vh, &h, &e);
    cs_math_fast_two_sum(h, e + (kl - *vl), vh, vl);
}

/*
 * The prototype of a cheaper atan2 (issue 14; docs/performance.md): plain double arithmetic, no
 * double-double, for finite a, b > 0 with angle atan(a / b) in [0, pi/2]. One quotient t = min/max,
 * one more to fold t > tan(pi/8) onto |u| <= tan(pi/8) (atan t = pi/4 + atan((t-1)/(t+1))), and a
 * 10-coefficient polynomial: atan u = u - u^3 F(u^2), F fitted by weighted least squares on
 * Chebyshev nodes (numpy, the target from its Taylor series), z in [0, 0.1718], rel. error of the
 * polynomial 2^-53.3. Every step rounds, so the result is a few ulp off (tests/test_math.c measures
 * it), not the < 1 ulp of cs_atan2; still only + - * / in a fixed order, so the same bits on every
 * IEEE 754 machine. Off by default: CS_MATH_FAST_ATAN2=1 makes cs_atan2 use it.
 */
static double cs_math_poly_f(double z) {
    return 0x1.5555555555307p-2 +
           z * (-0x1.99999999482ddp-3 +
                z * (0x1.249249052eec0p-3 +
                     z * (-0x1.c71c65bc7ab22p-4 +
                          z * (0x1.745bc1d92d58dp-4 +
                               z * (-0x1.3afc26ebcb2b9p-4 +
                                    z * (0x1.1004d0fa1541ap-4 +
                                         z * (-0x1.d25238bc0a9e2p-5 +
                                              z * (0x1.6512e8788e188p-5 + z * -0x1.5c494948b4755p-6))))))));
}

#define CS_TAN_PI_8 0x1.a827999fcef32p-2

static double cs_math_atan_pos_fast(double a, double b) {
    int swap = a > b;
    double t = swap ? b / a : a / b;
    double c = 0.0, cl = 0.0;
    if (t > CS_TAN_PI_8) {
        t = (t - 1.0) / (t + 1.0);
        c = PIO4_HI;
        cl = PIO4_LO;
    }
    double z = t * t;
    double v = c + (t + (cl - t * z * cs_math_poly_f(z)));
    return swap ? PIO2_HI - v + PIO2_LO : v;
}

/* Finite, nonzero |y|, |x|: the angle in (0, pi), before the sign of y. */
static double cs_math_atan2_finite(double ay, double ax, int x_neg) {
    int swap = ay > ax;
    double a = swap ? ax : ay;
    double b = swap ? ay : ax;
    double t = a / b;
    double vh, vl;
    if (t < 0x1p-27) {
        vh = t; /* atan t rounds to t; t is the correctly rounded a / b (even if subnormal) */
        vl = 0.0;
    } else {
        /* tl = (a - t b) / b via exact t b; scale first so the split cannot overflow and the
         * error terms cannot underflow (a >= 2^-27 b here). Scaling by 2^+-600 is exact. */
        if (b > 0x1p500) {
            a *= 0x1p-600;
            b *= 0x1p-600;
        } else if (b < 0x1p-500) {
            a *= 0x1p600;
            b *= 0x1p600;
        }
        double ph, pl;
        cs_math_two_prod(t, b, &ph, &pl);
        double tl = ((a - ph) - pl) / b;
        cs_math_atan_dd(t, tl, &vh, &vl);
    }
    if (swap) {
        cs_math_dd_rsub(PIO2_HI, PIO2_LO, &vh, &vl);
    }
    if (x_neg) {
        cs_math_dd_rsub(PI_HI, PI_LO, &vh, &vl);
    }
    return vh + vl;
}

/* The fast kernel's angle in (0, pi) for finite, nonzero |y|, |x|, before the sign of y. */
static double cs_math_atan2_fast_finite(double ay, double ax, int x_neg) {
    double r = cs_math_atan_pos_fast(ay, ax);
    return x_neg ? (PI_HI - r) + PI_LO : r;
}

double cs_atan2_fast(double y, double x) {
    double ay = cs_math_abs(y), ax = cs_math_abs(x);
    if (!cs_math_is_finite(ay) || !cs_math_is_finite(ax) || !(ay > 0.0) || !(ax > 0.0)) {
        return cs_atan2(y, x); /* NaN, zeros, infinities: the special cases, as C99 Annex F has them */
    }
    double r = cs_math_atan2_fast_finite(ay, ax, cs_math_sign_bit(x));
    return cs_math_sign_bit(y) ? -r : r;
}

#ifndef CS_MATH_FAST_ATAN2
#define CS_MATH_FAST_ATAN2 0
#endif

double cs_atan2(double y, double x) {
    if (cs_math_is_nan(x) || cs_math_is_nan(y)) {
        return cs_math_nan();
    }
    int y_neg = cs_math_sign_bit(y);
    int x_neg = cs_math_sign_bit(x);
    double ay = cs_math_abs(y);
    double ax = cs_math_abs(x);
    double r;
    if (ay == 0.0) {             /* NOLINT(bugprone-branch-clone): special cases of one value, each its own IEEE rule */
        r = x_neg ? PI_HI : 0.0; /* atan2(+-0, +0 or x > 0) = +-0, atan2(+-0, -0 or x < 0) = +-pi */
    } else if (!cs_math_is_finite(ay)) {
        if (!cs_math_is_finite(ax)) {
            r = x_neg ? 3.0 * PIO4_HI : PIO4_HI; /* 3 * PIO4_HI rounds to the nearest of 3pi/4 */
        } else {
            r = PIO2_HI;
        }
    } else if (!cs_math_is_finite(ax)) {
        r = x_neg ? PI_HI : 0.0;
    } else if (ax == 0.0) {
        r = PIO2_HI;
    } else if (CS_MATH_FAST_ATAN2) {
        r = cs_math_atan2_fast_finite(ay, ax, x_neg);
    } else {
        r = cs_math_atan2_finite(ay, ax, x_neg);
    }
    return y_neg ? -r : r;
}

/* ---- exp ------------------------------------------------------------------------------------- */

/* exp r = 1 + r + r^2 P(r). Minimax, 11 coefficients, r in [-0.3466, 0.3466], rel. error 2^-57.2. */
static double cs_math_poly_p(double r) {
    return 0x1p-1 +
           r * (0x1.5555555555557p-3 +
                r * (0x1.555555555554ep-5 +
                     r * (0x1.11111111100ecp-7 +
                          r * (0x1.6c16c16c1a07cp-10 +
                               r * (0x1.a01a01abe0615p-13 +
                                    r * (0x1.a01a0190604c5p-16 +
                                         r * (0x1.71de0246e2be8p-19 +
                                              r * (0x1.27e510dc629dep-22 +
                                                   r * (0x1.af4dc1c2b0b4dp-26 + r * 0x1.1f19f5a697c8p-29)))))))));
}

double cs_exp(double x) {
    if (cs_math_is_nan(x)) {
        return cs_math_nan();
    }
    if (x > 710.0) { /* also +inf; 709.78 < x <= 710 overflows below, as IEEE rounding says */
        return cs_math_from_bits(CS_EXP_MASK);
    }
    if (x < -746.0) { /* also -inf; -746 <= x < -745.13 underflows to 0 below */
        return 0.0;
    }
    if (cs_math_abs(x) < 0x1p-54) {
        return 1.0 + x;
    }
    /* x = k ln2 + r, |r| <= ~ln2/2; x - kd LN2_HI is exact (Sterbenz), r + c carries the rest. */
    double kd = cs_math_round_int(x * INV_LN2);
    int k = (int)kd;
    double rh = x - kd * LN2_HI;
    double rlo = kd * LN2_LO;
    double r = rh - rlo;
    double c = (rh - r) - rlo;
    /* exp(r + c) ~ exp(r) (1 + c) ~ exp(r) + c (1 + r) */
    double q = r * r * cs_math_poly_p(r) + c * (1.0 + r);
    double sh, sl, yh, yl;
    cs_math_two_sum(r, q, &sh, &sl);
    cs_math_fast_two_sum(1.0, sh, &yh, &yl);
    double y = yh + (yl + sl);
    if (k > 1023) {
        return (y * 2.0) * cs_math_pow2(k - 1); /* k = 1024: overflows to +inf when it should */
    }
    if (k < -1021) {
        /* the result may be subnormal: one rounding, in the last multiply */
        return (y * cs_math_pow2(k + 1000)) * 0x1p-1000;
    }
    return y * cs_math_pow2(k);
}

/* ---- log ------------------------------------------------------------------------------------- */

/* log(1+f) = 2s + s z Q(z), s = f/(2+f), z = s^2. Minimax, 8 coefficients, z in [0, 0.02944]
 * ((3 - 2 sqrt 2)^2 and a margin), rel. error 2^-54.0. */
static double cs_math_poly_q(double z) {
    return 0x1.5555555555555p-1 +
           z * (0x1.9999999999a38p-2 +
                z * (0x1.2492492476b5cp-2 +
                     z * (0x1.c71c72017e746p-3 +
                          z * (0x1.745cf8f61afcep-3 +
                               z * (0x1.3b1c38386f2d9p-3 + z * (0x1.0fbe4dac856a8p-3 + z * 0x1.0c0665b09f2b8p-3))))));
}

double cs_log(double x) {
    if (cs_math_is_nan(x) || x < 0.0) {
        return cs_math_nan();
    }
    if (x == 0.0) {
        return -cs_math_from_bits(CS_EXP_MASK);
    }
    if (!cs_math_is_finite(x)) {
        return x;
    }
    int k = 0;
    if (x < 0x1p-1022) { /* subnormal: scale into the normals, exactly */
        x *= 0x1p54;
        k = -54;
    }
    /* x = 2^k m, m in [sqrt2/2, sqrt2) */
    uint64_t ix = cs_math_bits(x);
    k += (int)(ix >> 52) - 1023;
    double m = cs_math_from_bits((ix & CS_MANT_MASK) | (UINT64_C(1023) << 52));
    if (m > SQRT2) {
        m *= 0.5;
        k += 1;
    }
    double kd = (double)k;
    double f = m - 1.0; /* exact */
    double s = f / (2.0 + f);
    double z = s * s;
    double qh, ql;
    cs_math_two_prod(f, f, &qh, &ql);
    qh *= 0.5; /* f^2/2 = qh + ql exactly */
    ql *= 0.5;
    /* log(1+f) = f - f^2/2 + s (f^2/2 + R), R = z Q(z) (since 2s = f - s f) */
    double t = s * (qh + z * cs_math_poly_q(z)) - ql;
    double mh, ml, hh, hl;
    cs_math_two_sum(f, -qh, &mh, &ml);
    cs_math_two_sum(kd * LN2_HI, mh, &hh, &hl);
    return hh + (hl + ((ml + t) + kd * LN2_LO));
}

/* ---- wrap_pi (sqrt and hypot2 are inline in cs_math.h) --------------------------------------- */

double cs_wrap_pi_reduce(double a) {
    if (!cs_math_is_finite(a)) {
        return cs_math_nan();
    }
    double aa = cs_math_abs(a);
    if (aa <= PI_HI) { /* already in [-CS_PI, CS_PI] */
        return (a == -PI_HI) ? PI_HI : a;
    }
    /* |a| = n pi/2 + r; the wrapped angle is (n mod 4) pi/2 + r, moved into (-pi, pi]. */
    double rh, rl, kh, kl, h, e;
    int n = cs_math_rem_pio2(aa, &rh, &rl);
    switch (n) {
    case 1:
        kh = PIO2_HI;
        kl = PIO2_LO;
        break;
    case 2:
        if (rh > 0.0) { /* pi + r > pi: take r - pi */
            kh = -PI_HI;
            kl = -PI_LO;
        } else {
            kh = PI_HI;
            kl = PI_LO;
        }
        break;
    case 3:
        kh = -PIO2_HI;
        kl = -PIO2_LO;
        break;
    default:
        kh = 0.0;
        kl = 0.0;
        break;
    }
    cs_math_two_sum(kh, rh, &h, &e);
    double w = h + (e + (kl + rl));
    if (cs_math_sign_bit(a)) {
        w = -w;
    }
    /* The true value lies in (-pi, pi]; its rounding can only reach -CS_PI at the low end, which
     * names the same angle as +CS_PI (2.4e-16 rad apart). The upper clamp is only defensive. */
    if (w <= -PI_HI || w > PI_HI) {
        w = PI_HI;
    }
    return w;
}
