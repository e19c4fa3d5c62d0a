/* Sensor sync (docs/architecture.md, "A frame's path"): odometry in a fixed ring; the motion from the last processed frame to
 * a new frame's stamp is the integral of the odometry, each sample interpolated linearly with its
 * neighbour and the newest one held when the stamp lies beyond it (extrapolation). A full ring folds
 * its oldest sample into the pending motion, so no driven distance is ever lost. */
#ifndef CONESLAM_CS_SYNC_H
#define CONESLAM_CS_SYNC_H

#include "coneslam/cs_params.h"
#include "coneslam/cs_state.h"

void cs_sync_init(cs_sync_t *sync);
/* Appends an entry (already converted to speed and steer). CS_E_STALE if not newer than the newest.
 * *folded is set when the ring was full and its oldest entry was folded into the pending motion. */
cs_status_t cs_sync_push(cs_sync_t *sync, const cs_odom_entry_t *e, bool *folded);
/* Checks whether a frame at t could be processed, without changing anything. */
cs_status_t cs_sync_check_frame(const cs_sync_t *sync, const cs_params_t *p, cs_time_us_t t_us);
/* Integrates the motion from the last frame (or the first odometry) to t and commits t as the new
 * base. Call only after cs_sync_check_frame returned CS_OK. *extrapolated is set when t lies beyond
 * the newest sample. */
void cs_sync_advance(cs_sync_t *sync, cs_time_us_t t_us, cs_motion_t *out, bool *extrapolated);
/* Motion from the last frame to the newest odometry stamp, without committing anything. */
void cs_sync_peek_newest(const cs_sync_t *sync, cs_motion_t *out);

#endif
