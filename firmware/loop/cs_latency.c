#define _POSIX_C_SOURCE 200809L
#include "cs_latency.h"

#include <string.h>
#include <time.h>

void cs_latency_reset(cs_latency_t *l) {
    memset(l, 0, sizeof *l);
}

void cs_latency_add(cs_latency_t *l, uint64_t ns) {
    l->count++;
    l->sum_ns += ns;
    if (ns > l->max_ns) {
        l->max_ns = ns;
    }
    uint64_t us = ns / 1000u;
    if (us >= CS_LAT_MAX_US) {
        l->overflow++;
    } else {
        l->hist[us]++;
    }
}

double cs_latency_quantile_us(const cs_latency_t *l, double q) {
    if (l->count == 0) {
        return 0.0;
    }
    uint64_t rank = (uint64_t)(q * (double)(l->count - 1)) + 1; /* 1-based rank of the quantile sample */
    uint64_t seen = 0;
    for (uint32_t i = 0; i < CS_LAT_MAX_US; i++) {
        seen += l->hist[i];
        if (seen >= rank) {
            return (double)(i + 1);
        }
    }
    return cs_latency_max_us(l); /* in the overflow: the max is the honest upper bound */
}

double cs_latency_max_us(const cs_latency_t *l) {
    return (double)l->max_ns / 1000.0;
}

double cs_latency_mean_us(const cs_latency_t *l) {
    return l->count ? (double)l->sum_ns / 1000.0 / (double)l->count : 0.0;
}

uint64_t cs_monotonic_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}
