/* Fuzz target: a whole config file through the INI reader and the parameter checks. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "cs_config_file.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static char text[1 << 16];
    if (size >= sizeof text) {
        return 0;
    }
    memcpy(text, data, size);
    text[size] = 0;
    static cs_node_config_t cfg;
    char err[CS_CONFIG_ERR_LEN];
    cs_status_t st = cs_config_load_string(text, &cfg, err, sizeof err);
    (void)st;
    return 0;
}
