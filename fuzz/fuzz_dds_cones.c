/* Fuzz target: one serialised eufs_msgs/ConeArrayWithCovariance sample (as dds_takecdr hands it over)
 * through the node's own bounded CDR decoder and validation. */
#include <stddef.h>
#include <stdint.h>

#include "cs_dds.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static cs_cone_obs_t cones[CS_DDS_MAX_CONES_IN];
    cs_dds_limits_t lim = {"base_footprint", 100.0, 500000, 100000};
    cs_frame_t f;
    (void)cs_dds_decode_cones(data, size, &lim, 1702570000000000, &f, cones, CS_DDS_MAX_CONES_IN);
    return 0;
}
