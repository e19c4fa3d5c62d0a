/* Fuzz target: one can.log line (candump -L) through the replay parser. */
#include <stddef.h>
#include <stdint.h>

#include "cs_replay.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    cs_replay_can_t f;
    bool skipped;
    const char *why = NULL;
    (void)cs_replay_parse_can_line((const char *)data, size, &f, &skipped, &why);
    return 0;
}
