/* Latency statistics with fixed memory: a 1 us histogram up to CS_LAT_MAX_US plus an overflow count,
 * exact count/sum/max. Median and p99 come from the histogram (1 us resolution). */
#ifndef CONESLAM_FW_CS_LATENCY_H
#define CONESLAM_FW_CS_LATENCY_H

#include <stdint.h>

#define CS_LAT_MAX_US 100000

typedef struct {
    uint64_t count;
    uint64_t sum_ns;
    uint64_t max_ns;
    uint64_t overflow; /* samples beyond CS_LAT_MAX_US */
    uint32_t hist[CS_LAT_MAX_US];
} cs_latency_t;

void cs_latency_reset(cs_latency_t *l);
void cs_latency_add(cs_latency_t *l, uint64_t ns);
/* Quantile q in [0, 1] in microseconds (upper edge of its 1 us bin); 0 when empty. */
double cs_latency_quantile_us(const cs_latency_t *l, double q);
double cs_latency_max_us(const cs_latency_t *l);
double cs_latency_mean_us(const cs_latency_t *l);

/* CLOCK_MONOTONIC in nanoseconds. */
uint64_t cs_monotonic_ns(void);

#endif
