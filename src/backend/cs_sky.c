/* Reverse Cuthill-McKee ordering and profile Cholesky (see cs_sky.h). Both are written for a fixed
 * evaluation order so that the bits do not depend on the machine. */
#include "cs_sky.h"

#include "cs_math.h"

#define UNSEEN UINT32_MAX

static uint32_t degree(const uint32_t *adj_start, uint32_t v) {
    return adj_start[v + 1] - adj_start[v];
}

/* Breadth-first search from start over unvisited nodes, appending to order from *tail; neighbours of
 * each node in ascending (degree, index). Marks level[] with the BFS depth. Returns the last node. */
static uint32_t bfs(const uint32_t *adj_start, const uint32_t *adj, uint32_t start, uint32_t *order, uint32_t *tail,
                    uint32_t *level) {
    uint32_t head = *tail;
    order[(*tail)++] = start;
    level[start] = 0;
    uint32_t last = start;
    while (head < *tail) {
        uint32_t v = order[head++];
        last = v;
        uint32_t first_new = *tail;
        for (uint32_t e = adj_start[v]; e < adj_start[v + 1]; e++) {
            uint32_t u = adj[e];
            if (level[u] != UNSEEN) {
                continue;
            }
            level[u] = level[v] + 1;
            /* Insertion into the new run, ordered by (degree, index). */
            uint32_t k = (*tail)++;
            while (k > first_new) {
                uint32_t w = order[k - 1];
                uint32_t dw = degree(adj_start, w), du = degree(adj_start, u);
                if (dw < du || (dw == du && w < u)) {
                    break;
                }
                order[k] = w;
                k--;
            }
            order[k] = u;
        }
    }
    return last;
}

void cs_sky_order_rcm(uint32_t n, const uint32_t *adj_start, const uint32_t *adj, uint32_t *order, uint32_t *pos_of,
                      uint32_t *level) {
    for (uint32_t v = 0; v < n; v++) {
        level[v] = UNSEEN;
    }
    uint32_t tail = 0;
    for (uint32_t root = 0; root < n; root++) {
        if (level[root] != UNSEEN) {
            continue;
        }
        /* A pseudo-peripheral start: the last node reached from the component's first node, of least
         * degree in the deepest level. The trial search is undone before the real one. */
        uint32_t comp_start = tail;
        uint32_t last = bfs(adj_start, adj, root, order, &tail, level);
        uint32_t depth = level[last], start = last;
        for (uint32_t p = comp_start; p < tail; p++) {
            uint32_t v = order[p];
            if (level[v] == depth && degree(adj_start, v) < degree(adj_start, start)) {
                start = v;
            }
        }
        for (uint32_t p = comp_start; p < tail; p++) {
            level[order[p]] = UNSEEN;
        }
        tail = comp_start;
        (void)bfs(adj_start, adj, start, order, &tail, level);
    }
    /* Reverse: fill-in of a Cholesky factor is smaller with the wavefront running backwards. */
    for (uint32_t a = 0, b = n; a + 1 < b; a++, b--) {
        uint32_t t = order[a];
        order[a] = order[b - 1];
        order[b - 1] = t;
    }
    for (uint32_t p = 0; p < n; p++) {
        pos_of[order[p]] = p;
    }
}

uint32_t cs_sky_layout(uint32_t n, const uint32_t *first_col, uint32_t *row_ptr, uint32_t cap) {
    uint64_t total = 0;
    for (uint32_t i = 0; i < n; i++) {
        row_ptr[i] = (uint32_t)total;
        total += (uint64_t)(i - first_col[i]) + 1u;
        if (total > cap) {
            return 0;
        }
    }
    row_ptr[n] = (uint32_t)total;
    return (uint32_t)total;
}

static double dot(const double *a, const double *b, uint32_t len) {
    double s = 0.0;
    for (uint32_t k = 0; k < len; k++) {
        s += a[k] * b[k];
    }
    return s;
}

cs_status_t cs_sky_factor(double *h, const uint32_t *row_ptr, const uint32_t *first_col, uint32_t n, uint32_t *cursor,
                          double budget, double *work) {
    double spent = 0.0;
    while (*cursor < n) {
        uint32_t i = *cursor;
        uint32_t fi = first_col[i];
        double *li = &h[row_ptr[i]];
        for (uint32_t j = fi; j < i; j++) {
            uint32_t fj = first_col[j];
            uint32_t k0 = fi > fj ? fi : fj;
            const double *lj = &h[row_ptr[j]];
            double s = li[j - fi] - dot(&li[k0 - fi], &lj[k0 - fj], j - k0);
            li[j - fi] = s / lj[j - fj];
            spent += (double)(j - k0) + 1.0;
        }
        double d = li[i - fi] - dot(li, li, i - fi);
        spent += (double)(i - fi) + 1.0;
        if (!(d > 0.0) || d != d) {
            *work += spent;
            return CS_E_NUMERIC;
        }
        li[i - fi] = cs_sqrt(d);
        (*cursor)++;
        if (spent >= budget && *cursor < n) {
            *work += spent;
            return CS_E_FULL;
        }
    }
    *work += spent;
    return CS_OK;
}

void cs_sky_solve(const double *h, const uint32_t *row_ptr, const uint32_t *first_col, uint32_t n, double *b) {
    /* L y = b, row by row. */
    for (uint32_t i = 0; i < n; i++) {
        uint32_t fi = first_col[i];
        const double *li = &h[row_ptr[i]];
        b[i] = (b[i] - dot(li, &b[fi], i - fi)) / li[i - fi];
    }
    /* L^T x = y, column-oriented over the rows of L. */
    for (uint32_t i = n; i-- > 0;) {
        uint32_t fi = first_col[i];
        const double *li = &h[row_ptr[i]];
        b[i] /= li[i - fi];
        double xi = b[i];
        for (uint32_t k = fi; k < i; k++) {
            b[k] -= li[k - fi] * xi;
        }
    }
}
