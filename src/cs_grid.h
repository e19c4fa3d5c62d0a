/* Spatial hash of landmark slots: candidate search costs what the neighbourhood holds, not what the
 * map holds. Buckets are hashed cells of grid_cell_m; entries are doubly linked through the slots. */
#ifndef CONESLAM_CS_GRID_H
#define CONESLAM_CS_GRID_H

#include "coneslam/cs_state.h"

void cs_grid_init(cs_grid_t *g, double cell_m);
void cs_grid_insert(cs_grid_t *g, uint32_t slot, double x_m, double y_m);
void cs_grid_remove(cs_grid_t *g, uint32_t slot);
/* Moves a slot; re-buckets only when its cell changes. */
void cs_grid_move(cs_grid_t *g, uint32_t slot, double x_m, double y_m);
/* The slots within radius_m of (x, y), nearest first, at most cap of them (the nearest). Returns how
 * many were written; *overflow is set when more were in range. */
uint32_t cs_grid_query(const cs_grid_t *g, double x_m, double y_m, double radius_m, uint32_t *out, uint32_t cap,
                       bool *overflow);

#endif
