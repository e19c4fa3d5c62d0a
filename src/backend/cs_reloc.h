/* Known maps and re-localisation (cs_slam_load_map): the known cones go into the filter as its fixed
 * map; until the car's pose on it is found, frames are not fused but gathered into a local map in the
 * car's odometry frame, and a bounded search (a vote over rotations and translations, then a rigid
 * fit and its verification) finds the pose that lays the local map onto the known one. State lives in
 * cs_slam_t.reloc; no heap; work per frame bounded by params.reloc_work_per_frame. */
#ifndef CONESLAM_CS_RELOC_H
#define CONESLAM_CS_RELOC_H

#include "coneslam/cs_slam.h"
#include "coneslam/cs_state.h"

/* At cs_slam_init: no known map. */
void cs_reloc_init(cs_slam_t *slam);
/* cs_slam_load_map after its pointer and state checks. */
cs_status_t cs_reloc_load(cs_slam_t *slam, const cs_known_map_t *map);
/* True while the pose on a loaded map is being searched for: the frame goes to cs_reloc_frame, not to
 * the filter and the back-end. */
bool cs_reloc_holding(const cs_slam_t *slam);
/* Before the first frame is synchronised (the sync's first odometry sample still at its base): a resume's
 * hint moved on over its gap, and its window judged (see cs_known_map_t.hint_stamp_us). */
void cs_reloc_first_frame(cs_slam_t *slam);
void cs_reloc_frame(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                    uint32_t n_obs);

#endif
