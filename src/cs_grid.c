#include "cs_grid.h"

#include <math.h>

/* Cells further out than this from the query are not visited (bounds the work of a huge radius). */
#define CS_GRID_MAX_SPAN 64

static int32_t cell_of(double v_m, double cell_m) {
    double c = floor(v_m / cell_m);
    if (c > 1e9) {
        c = 1e9;
    } else if (c < -1e9) {
        c = -1e9;
    }
    return (int32_t)c;
}

static int32_t bucket_of(int32_t cx, int32_t cy) {
    uint32_t h = (uint32_t)cx * 73856093u ^ (uint32_t)cy * 19349663u;
    h ^= h >> 13;
    return (int32_t)(h & (CS_GRID_BUCKETS - 1));
}

void cs_grid_init(cs_grid_t *g, double cell_m) {
    g->cell_m = cell_m;
    for (uint32_t i = 0; i < CS_GRID_BUCKETS; i++) {
        g->head[i] = -1;
    }
    for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
        g->in_grid[i] = 0;
        g->next[i] = g->prev[i] = -1;
        g->bucket[i] = -1;
    }
}

void cs_grid_insert(cs_grid_t *g, uint32_t slot, double x_m, double y_m) {
    if (slot >= CS_MAX_LANDMARKS) {
        return;
    }
    if (g->in_grid[slot]) {
        cs_grid_move(g, slot, x_m, y_m);
        return;
    }
    int32_t b = bucket_of(cell_of(x_m, g->cell_m), cell_of(y_m, g->cell_m));
    g->x_m[slot] = x_m;
    g->y_m[slot] = y_m;
    g->bucket[slot] = b;
    g->prev[slot] = -1;
    g->next[slot] = g->head[b];
    if (g->head[b] >= 0) {
        g->prev[g->head[b]] = (int32_t)slot;
    }
    g->head[b] = (int32_t)slot;
    g->in_grid[slot] = 1;
}

void cs_grid_remove(cs_grid_t *g, uint32_t slot) {
    if (slot >= CS_MAX_LANDMARKS || !g->in_grid[slot]) {
        return;
    }
    int32_t b = g->bucket[slot];
    if (g->prev[slot] >= 0) {
        g->next[g->prev[slot]] = g->next[slot];
    } else {
        g->head[b] = g->next[slot];
    }
    if (g->next[slot] >= 0) {
        g->prev[g->next[slot]] = g->prev[slot];
    }
    g->next[slot] = g->prev[slot] = -1;
    g->in_grid[slot] = 0;
}

void cs_grid_move(cs_grid_t *g, uint32_t slot, double x_m, double y_m) {
    if (slot >= CS_MAX_LANDMARKS || !g->in_grid[slot]) {
        return;
    }
    int32_t b = bucket_of(cell_of(x_m, g->cell_m), cell_of(y_m, g->cell_m));
    if (b == g->bucket[slot]) {
        g->x_m[slot] = x_m;
        g->y_m[slot] = y_m;
        return;
    }
    cs_grid_remove(g, slot);
    cs_grid_insert(g, slot, x_m, y_m);
}

uint32_t cs_grid_query(const cs_grid_t *g, double x_m, double y_m, double radius_m, uint32_t *out, uint32_t cap,
                       bool *overflow) {
    double d2s[CS_MAX_VISIBLE];
    uint32_t n = 0;
    *overflow = false;
    if (cap > CS_MAX_VISIBLE) {
        cap = CS_MAX_VISIBLE;
    }
    if (cap == 0 || !(radius_m > 0.0)) {
        return 0;
    }
    double r2 = radius_m * radius_m;
    int32_t cx0 = cell_of(x_m - radius_m, g->cell_m), cx1 = cell_of(x_m + radius_m, g->cell_m);
    int32_t cy0 = cell_of(y_m - radius_m, g->cell_m), cy1 = cell_of(y_m + radius_m, g->cell_m);
    int32_t cxc = cell_of(x_m, g->cell_m), cyc = cell_of(y_m, g->cell_m);
    if (cx0 < cxc - CS_GRID_MAX_SPAN) cx0 = cxc - CS_GRID_MAX_SPAN;
    if (cx1 > cxc + CS_GRID_MAX_SPAN) cx1 = cxc + CS_GRID_MAX_SPAN;
    if (cy0 < cyc - CS_GRID_MAX_SPAN) cy0 = cyc - CS_GRID_MAX_SPAN;
    if (cy1 > cyc + CS_GRID_MAX_SPAN) cy1 = cyc + CS_GRID_MAX_SPAN;
    for (int32_t cy = cy0; cy <= cy1; cy++) {
        for (int32_t cx = cx0; cx <= cx1; cx++) {
            int32_t b = bucket_of(cx, cy);
            for (int32_t s = g->head[b]; s >= 0; s = g->next[s]) {
                /* Several cells share a bucket: take a slot only from its own cell, so each slot is
                 * seen once however many of the query's cells hash alike. */
                if (cell_of(g->x_m[s], g->cell_m) != cx || cell_of(g->y_m[s], g->cell_m) != cy) {
                    continue;
                }
                double dx = g->x_m[s] - x_m, dy = g->y_m[s] - y_m;
                double d2 = dx * dx + dy * dy;
                if (d2 > r2) {
                    continue;
                }
                /* Insert sorted by distance, ties by slot: deterministic. */
                if (n == cap) {
                    *overflow = true;
                    if (d2 > d2s[n - 1] || (d2 == d2s[n - 1] && (uint32_t)s > out[n - 1])) {
                        continue;
                    }
                    n--;
                }
                uint32_t k = n;
                while (k > 0 && (d2s[k - 1] > d2 || (d2s[k - 1] == d2 && out[k - 1] > (uint32_t)s))) {
                    d2s[k] = d2s[k - 1];
                    out[k] = out[k - 1];
                    k--;
                }
                d2s[k] = d2;
                out[k] = (uint32_t)s;
                n++;
            }
        }
    }
    return n;
}
