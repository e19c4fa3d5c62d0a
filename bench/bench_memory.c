/*
 * Memory of the core's state (cs_slam_t) at this build's capacities, by the capacity each part
 * scales with (include/coneslam/cs_config.h): what live mode's mlockall makes resident, since the
 * node places one cs_slam_t in static storage. Prints a table: part, the capacities it scales with,
 * bytes, MiB, share of cs_slam_t. A program, not a test.
 *
 *   bench_memory
 */
#include <stddef.h>
#include <stdio.h>

#include "coneslam/cs_state.h"

#define MIB (1024.0 * 1024.0)
#define FIELD(type, field) sizeof(((type *)0)->field)

typedef struct {
    const char *part;
    const char *scales_with;
    size_t bytes;
} mem_row_t;

int main(void) {
    const size_t total = sizeof(cs_slam_t);
    const size_t fs_pool = FIELD(cs_fastslam_t, pool);
    const size_t fs_refs = FIELD(cs_fastslam_t, refcount) + FIELD(cs_fastslam_t, pool_free);
    const size_t fs_parts = FIELD(cs_fastslam_t, parts);
    const size_t fs = sizeof(cs_fastslam_t);
    const size_t ekf_p = FIELD(cs_ekf_t, P) + FIELD(cs_ekf_t, work) + FIELD(cs_ekf_t, x);
    const size_t ekf = sizeof(cs_ekf_t);
    const size_t union_bytes = FIELD(cs_slam_t, u);
    const size_t be_h = FIELD(cs_be_t, h);
    const size_t be_obs = FIELD(cs_be_t, obs);
    const size_t be = sizeof(cs_be_t);
    const size_t reloc = sizeof(cs_reloc_t);
    const size_t reported = FIELD(cs_slam_t, reported);
    const size_t rest = total - union_bytes - be - reloc - reported;
    const mem_row_t rows[] = {
        {"FastSLAM block pool (landmarks)", "CS_MAX_PARTICLES x CS_MAX_LANDMARKS", fs_pool},
        {"FastSLAM pool refcounts + free list", "CS_MAX_PARTICLES x CS_MAX_LANDMARKS / CS_LM_BLOCK", fs_refs},
        {"FastSLAM particles (2 arrays of block tables)", "CS_MAX_PARTICLES x CS_MAX_LANDMARKS / CS_LM_BLOCK",
         fs_parts},
        {"FastSLAM rest (slots, grid, scratch)", "CS_MAX_LANDMARKS, CS_MAX_CONES_PER_FRAME",
         fs - fs_pool - fs_refs - fs_parts},
        {"EKF covariance + work + state", "CS_EKF_MAX_LANDMARKS^2", ekf_p},
        {"EKF rest (slots, grid, tentative)", "CS_EKF_MAX_SLOTS", ekf - ekf_p},
        {"filter union (max of the two)", "the larger filter", union_bytes},
        {"back-end profile (skyline H)", "CS_BE_PROFILE", be_h},
        {"back-end observations", "CS_BE_MAX_OBS", be_obs},
        {"back-end rest (keyframes, cones, solver)", "CS_BE_MAX_KEYFRAMES, CS_BE_MAX_LANDMARKS", be - be_h - be_obs},
        {"re-localisation", "CS_RELOC_HASH, CS_MAX_LANDMARKS", reloc},
        {"change reporting", "CS_MAX_LANDMARKS", reported},
        {"rest (params, sync, calibration, ...)", "CS_ODOM_RING_LEN", rest},
    };
    printf("cs_slam_t at capacities: particles %d, landmarks %d, LM block %d, EKF landmarks %d, EKF slots %d,\n"
           "  BE keyframes %d, BE landmarks %d, BE obs %d, BE profile %d, reloc hash %d\n",
           CS_MAX_PARTICLES, CS_MAX_LANDMARKS, CS_LM_BLOCK, CS_EKF_MAX_LANDMARKS, CS_EKF_MAX_SLOTS, CS_BE_MAX_KEYFRAMES,
           CS_BE_MAX_LANDMARKS, CS_BE_MAX_OBS, CS_BE_PROFILE, CS_RELOC_HASH);
    printf("%-48s %-52s %12s %9s %7s\n", "part", "scales with", "bytes", "MiB", "share");
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++) {
        /* The union's two members overlap: only the union row counts toward the total. */
        int in_union = i < 6;
        printf("%-48s %-52s %12zu %9.2f %6.1f%%%s\n", rows[i].part, rows[i].scales_with, rows[i].bytes,
               (double)rows[i].bytes / MIB, 100.0 * (double)rows[i].bytes / (double)total,
               in_union ? " (in union)" : "");
    }
    printf("%-48s %-52s %12zu %9.2f %6.1f%%\n", "cs_slam_t", "", total, (double)total / MIB, 100.0);
    return 0;
}
