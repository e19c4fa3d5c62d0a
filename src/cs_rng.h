/* Seeded PRNG (xoshiro256**, seeded by splitmix64) and Gaussian draws built on the core's own
 * deterministic math, so a seed gives the same sequence on every machine. */
#ifndef CONESLAM_CS_RNG_H
#define CONESLAM_CS_RNG_H

#include <stdint.h>

#include "coneslam/cs_state.h"

void cs_rng_seed(cs_rng_t *rng, uint64_t seed);
uint64_t cs_rng_u64(cs_rng_t *rng);
/* Uniform in [0, 1), 53 random bits. */
double cs_rng_uniform(cs_rng_t *rng);
/* Standard normal (Box-Muller; one draw per call, the second value is discarded for simplicity). */
double cs_rng_gauss(cs_rng_t *rng);

#endif
