/* Fuzz target: one map file / checkpoint image through the map-file reader, with and without the
 * checksum check (random bytes almost never carry a right CRC: without the check the fuzzer reaches the
 * body's parser), and through the track-CSV reader. A file that parses is written again and must parse
 * to the same count (the writer and the reader agree on what is valid). */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include "cs_mapfile.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static cs_mapfile_t m, m2;
    static char out[CS_MAPFILE_MAX_BYTES];
    cs_mapfile_error_t e;
    const char *text = (const char *)data;
    (void)cs_mapfile_parse(text, size, true, &m, &e);
    if (cs_mapfile_parse(text, size, false, &m, &e) == CS_MAPFILE_OK) {
        size_t n = cs_mapfile_write(&m, out, sizeof out);
        if (n == 0 || cs_mapfile_parse(out, n, true, &m2, &e) != CS_MAPFILE_OK || m2.n_cones != m.n_cones) {
            abort(); /* a file the reader accepts must survive the writer */
        }
    }
    (void)cs_mapfile_parse_track_csv(text, size, 0.01, &m, &e);
    return 0;
}
