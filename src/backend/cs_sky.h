/* Sparse symmetric positive-definite solve in fixed memory: a bandwidth-reducing ordering of a graph
 * (reverse Cuthill-McKee) and a Cholesky factorisation in profile (skyline) storage that can be
 * run a bounded number of rows at a time.
 *
 * Profile storage: row i of the lower triangle holds columns first_col[i] .. i at
 * h[row_ptr[i] .. row_ptr[i + 1]), the diagonal last. Fill-in of a Cholesky factor stays inside
 * the profile, so the factor overwrites the matrix in place. Caller owns every array. */
#ifndef CONESLAM_CS_SKY_H
#define CONESLAM_CS_SKY_H

#include <stdint.h>

#include "coneslam/cs_types.h"

/* Reverse Cuthill-McKee order of an undirected graph in CSR form (neighbours of v are
 * adj[adj_start[v] .. adj_start[v + 1])). order[p] is the node at position p, pos_of[v] its position.
 * level is scratch of n entries. Deterministic: ties are broken by node index. */
void cs_sky_order_rcm(uint32_t n, const uint32_t *adj_start, const uint32_t *adj, uint32_t *order, uint32_t *pos_of,
                      uint32_t *level);

/* Lays out row_ptr (n + 1 entries) for first_col; returns the entries needed, or 0 if over cap. */
uint32_t cs_sky_layout(uint32_t n, const uint32_t *first_col, uint32_t *row_ptr, uint32_t cap);

/* The stored entry (i, j), i >= j >= first_col[i]. */
static inline double *cs_sky_at(double *h, const uint32_t *row_ptr, const uint32_t *first_col, uint32_t i, uint32_t j) {
    return &h[row_ptr[i] + (j - first_col[i])];
}

/* Factors rows *cursor .. while the multiply-adds spent stay within budget (at least one row).
 * Returns CS_OK with *cursor == n when done, CS_E_FULL when the budget ran out (call again),
 * CS_E_NUMERIC when a pivot is not positive (the matrix is not positive definite). *work += the
 * multiply-adds spent. */
cs_status_t cs_sky_factor(double *h, const uint32_t *row_ptr, const uint32_t *first_col, uint32_t n, uint32_t *cursor,
                          double budget, double *work);

/* Solves L L^T x = b in place with the factor from cs_sky_factor. */
void cs_sky_solve(const double *h, const uint32_t *row_ptr, const uint32_t *first_col, uint32_t n, double *b);

#endif
