/* Fuzz target: one cones.jsonl line through the JSON reader and the replay's frame parser. */
#include <stddef.h>
#include <stdint.h>

#include "cs_replay.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static cs_cone_obs_t cones[CS_REPLAY_MAX_CONES_PER_LINE];
    cs_replay_frame_t fr;
    uint32_t n, bad, over;
    const char *why = NULL;
    (void)cs_replay_parse_cones_line((const char *)data, size, &fr, cones, CS_REPLAY_MAX_CONES_PER_LINE, &n, &bad,
                                     &over, &why);
    return 0;
}
