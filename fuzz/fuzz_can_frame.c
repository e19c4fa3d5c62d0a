/* Fuzz target: a stream of raw CAN frames (id, len, bytes) through the DBC codec into the core. Frames
 * decode to odometry that goes into a real filter, so absurd values reach the core's checks too. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_can_odom.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

static cs_slam_t g_slam;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    cs_params_t p;
    cs_params_default(&p);
    p.n_particles = 4;
    cs_pose_t start = {0, 0, 0};
    if (cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, start, 1) != CS_OK) {
        return 0;
    }
    cs_can_odom_t dec;
    cs_can_odom_init(&dec, true);
    int64_t t = 1000;
    /* Each record: 2 bytes id (low 11 bits), 1 byte length, 2 bytes stamp step, then up to 8 data bytes. */
    size_t i = 0;
    while (i + 5 <= size) {
        uint32_t id = (uint32_t)(data[i] | (data[i + 1] << 8)) & 0x7FFu;
        /* Steer the id towards the three the node listens to, so the fuzzer reaches the decoders. */
        static const uint32_t ids[4] = {0x525, 0x523, 0x501, 0};
        if ((data[i + 1] & 0xC0u) != 0xC0u) {
            id = ids[data[i + 1] >> 6] ? ids[data[i + 1] >> 6] : id;
        }
        uint8_t len = (uint8_t)(data[i + 2] % 9u);
        t += (int64_t)(data[i + 3] | (data[i + 4] << 8)) - 1000;
        i += 5;
        uint8_t buf[8] = {0};
        size_t take = len <= size - i ? len : size - i;
        memcpy(buf, data + i, take);
        i += take;
        cs_odom_sample_t s;
        if (cs_can_odom_frame(&dec, id, buf, len, t, &s)) {
            cs_status_t st = cs_slam_add_odometry(&g_slam, &s);
            (void)st;
        }
    }
    cs_frame_t f = {t, 0, NULL};
    cs_status_t st = cs_slam_add_frame(&g_slam, &f);
    (void)st;
    return 0;
}
