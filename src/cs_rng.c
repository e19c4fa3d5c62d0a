#include "cs_rng.h"

#include "cs_math.h"

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) {
    return (x << k) | (x >> (64 - k));
}

void cs_rng_seed(cs_rng_t *rng, uint64_t seed) {
    uint64_t x = seed;
    for (int i = 0; i < 4; i++) {
        rng->s[i] = splitmix64(&x);
    }
}

uint64_t cs_rng_u64(cs_rng_t *rng) {
    uint64_t *s = rng->s;
    const uint64_t result = rotl(s[1] * 5u, 7) * 9u;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

double cs_rng_uniform(cs_rng_t *rng) {
    return (double)(cs_rng_u64(rng) >> 11) * 0x1.0p-53;
}

double cs_rng_gauss(cs_rng_t *rng) {
    /* u1 in (0, 1] so log(u1) is finite. */
    double u1 = 1.0 - cs_rng_uniform(rng);
    double u2 = cs_rng_uniform(rng);
    double r = cs_sqrt(-2.0 * cs_log(u1));
    return r * cs_cos(CS_TWO_PI * u2);
}
