/*
 * coneslam deterministic math: the only transcendental functions the core may call.
 *
 * Contract: every function here gives the same bits for the same input on every IEEE 754 binary64
 * machine (x86_64 SSE2, aarch64, ...), because it is built only from + - * /, sqrt, comparisons and
 * exact integer/bit operations, evaluated in a fixed order: no libm transcendental (glibc's differ
 * between architectures and pick FMA variants at run time), no long double, no FMA. That holds only
 * when this file is compiled with -ffp-contract=off and without -ffast-math, in round-to-nearest,
 * with subnormals not flushed to zero (the defaults; the core never changes them). A contraction
 * into FMA would silently change bits, so tests/test_math.c pins a hash of the outputs.
 *
 * Accuracy: max error under 1 ulp against a correctly rounded result on every domain measured
 * (tests/test_math.c prints the figures; sin/cos ~0.8, tan ~0.93, exp ~0.75, log ~0.64, atan2
 * ~0.66 ulp worst over tens of millions of points). Every NaN result is the one canonical quiet NaN (bits 0x7ff8000000000000), never a
 * propagated payload, so even NaN bits match across machines.
 *
 * Pure functions: no state, no allocation, thread-safe and reentrant; loops are bounded.
 */
#ifndef CONESLAM_CS_MATH_H
#define CONESLAM_CS_MATH_H

#include <math.h> /* sqrt() only, for the inline cs_sqrt */
#include <stdbool.h>
#include <stdint.h>

/* Nearest doubles to pi, 2 pi, pi/2 (CS_TWO_PI and CS_HALF_PI are exactly 2x and 0.5x CS_PI). */
#define CS_PI 3.14159265358979323846
#define CS_TWO_PI 6.28318530717958647692
#define CS_HALF_PI 1.57079632679489661923

/*
 * sin, cos, tan of x in radians. Accurate for every finite x: Cody-Waite reduction with pi/2 in
 * four parts for |x| < 2^20, exact Payne-Hanek reduction (integer arithmetic on the bits of 2/pi)
 * beyond. +-inf and NaN give NaN. tan is finite everywhere (no double is a pole of tan).
 */
double cs_sin(double x);
double cs_cos(double x);
double cs_tan(double x);
/* Both at once, one reduction; the same bits as cs_sin and cs_cos. s and c must not be NULL. */
void cs_sincos(double x, double *s, double *c);

/* Angle of (x, y) in [-pi, pi], with the C99 Annex F special cases (signed zeros, infinities). */
double cs_atan2(double y, double x);
/* The prototype of a cheaper atan2 (plain double, no double-double; a few ulp, measured in
 * tests/test_math.c), deterministic like the rest. Built with -DCS_MATH_FAST_ATAN2=1, cs_atan2 itself
 * takes this path for finite nonzero arguments; off by default (docs/performance.md). */
double cs_atan2_fast(double y, double x);

/* e^x: 0 below about -745.13 (through the subnormals), +inf above about 709.78. */
double cs_exp(double x);

/* Natural log: x < 0 or NaN -> NaN, +-0 -> -inf, +inf -> +inf; subnormal x handled exactly. */
double cs_log(double x);

/*
 * sqrt(x). Calls sqrt(), which is allowed: IEEE 754 requires it correctly rounded, so every
 * conforming machine returns the same bits (it compiles to sqrtsd / fsqrt). Only NaN results are
 * canonicalised (x86 and aarch64 give sqrt(-1) different NaN sign bits). Inline: the filters call
 * it in their innermost loops, and a call there cost more than the square root (docs/performance.md).
 */
double cs_math_canonical_nan(void);
static inline double cs_sqrt(double x) {
    return x >= 0.0 ? sqrt(x) : cs_math_canonical_nan(); /* NaN and x < 0 fail the test; -0 gives -0 */
}

/*
 * a wrapped into (-pi, pi]: the result r satisfies -CS_PI < r <= CS_PI. Exact identity for
 * |a| <= CS_PI, except -CS_PI, returned as +CS_PI. For any other finite a (same reduction as cs_sin,
 * any magnitude) the true wrapped angle is rounded once; when that rounding lands on -CS_PI the
 * result is +CS_PI instead, which is the same angle to within 2.5e-16 rad. Idempotent.
 * +-inf and NaN give NaN.
 */
double cs_wrap_pi_reduce(double a); /* the general case of cs_wrap_pi, |a| > CS_PI or not finite */
static inline double cs_wrap_pi(double a) {
    /* Inline fast path for the common case, an angle already in range (NaN fails both tests). */
    if (a <= CS_PI && a >= -CS_PI) {
        return a == -CS_PI ? CS_PI : a;
    }
    return cs_wrap_pi_reduce(a);
}

/*
 * sqrt(x*x + y*y), plain: no scaling, so it overflows for |x| or |y| above ~1e154 and loses
 * precision below ~1e-154. Our magnitudes (metres, m/s, radians) are nowhere near either.
 */
static inline double cs_hypot2(double x, double y) {
    return cs_sqrt(x * x + y * y);
}

/*
 * The least-squares rigid 2-D fit (Procrustes) of point pairs p_i -> q_i: the rotation R that minimises
 * sum |R (p_i - mean p) - (q_i - mean q)|^2, in two passes over the same pairs: cs_procrustes_add_mean
 * for each pair, cs_procrustes_means (false below two pairs), cs_procrustes_add_cross for each pair
 * again, then cs_procrustes_rotation. The translation that goes with it is q_mean - R p_mean (bx, by
 * and ax, ay after cs_procrustes_means); the caller forms it in its own frame.
 */
typedef struct {
    double ax, ay; /* sum, then mean, of p */
    double bx, by; /* sum, then mean, of q */
    double sdot;   /* sum (p - mean p) . (q - mean q) */
    double scross; /* sum (p - mean p) x (q - mean q) */
    uint32_t n;    /* pairs added in the first pass */
} cs_procrustes_t;

static inline void cs_procrustes_add_mean(cs_procrustes_t *f, double px, double py, double qx, double qy) {
    f->ax += px, f->ay += py, f->bx += qx, f->by += qy;
    f->n++;
}

static inline bool cs_procrustes_means(cs_procrustes_t *f) {
    if (f->n < 2) {
        return false;
    }
    f->ax /= f->n, f->ay /= f->n, f->bx /= f->n, f->by /= f->n;
    return true;
}

static inline void cs_procrustes_add_cross(cs_procrustes_t *f, double px, double py, double qx, double qy) {
    px -= f->ax, py -= f->ay, qx -= f->bx, qy -= f->by;
    f->sdot += px * qx + py * qy;
    f->scross += px * qy - py * qx;
}

static inline double cs_procrustes_rotation(const cs_procrustes_t *f) {
    return cs_atan2(f->scross, f->sdot);
}

#endif
