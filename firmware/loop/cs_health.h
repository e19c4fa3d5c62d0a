/*
 * The node's health word: the fault bits of /slam/status (Status.faults), computed in one place from
 * what the loop already counts, for live and replay alike. firmware/dds/idl/coneslam_msgs.idl documents
 * every bit; the values here are the same (cs_live.c checks that at compile time against the IDL).
 *
 * Two kinds of bit:
 * - conditions, set exactly while they hold: a signal silent for longer than its timeout, the CAN
 *   interface down, N_eff below its floor;
 * - events, set while the counter behind them rose within the last hold_us (two status periods, so
 *   every /slam/status published in that time shows it, whatever the phase of the status timer), and
 *   cleared once it has been quiet for that long: rejected input, loop slips, numeric skips, a full
 *   map, failed DDS writes, stamps that disagree with the node clock.
 * PERSIST is a condition the caller states (persist_fault): a checkpoint or resume file refused at start
 * holds it until the first checkpoint is written; a failed checkpoint write holds it until one succeeds;
 * the core's reloc_failed (the pose not found on a known map) holds it while it holds.
 * No heap, no I/O, no clock of its own: the caller passes the time. One thread.
 */
#ifndef CONESLAM_FW_CS_HEALTH_H
#define CONESLAM_FW_CS_HEALTH_H

#include <stdbool.h>
#include <stdint.h>

#define CS_FAULT_CAN_SILENT (1u << 0)         /* wheel speeds or steering silent past their timeout */
#define CS_FAULT_PERCEPTION_SILENT (1u << 1)  /* no cone frame accepted by the core within its timeout */
#define CS_FAULT_CAN_REJECTS (1u << 2)        /* CAN frames rejected (length, range, unpack, core) */
#define CS_FAULT_PERCEPTION_REJECTS (1u << 3) /* cone samples rejected (DDS validation or the core) */
#define CS_FAULT_LOOP_SLIP (1u << 4)          /* a loop cycle overran its period */
#define CS_FAULT_NUMERIC (1u << 5)            /* the core skipped an update (factorisation failed) */
#define CS_FAULT_MAP_FULL (1u << 6)           /* a new landmark found no free slot */
#define CS_FAULT_LOW_NEFF (1u << 7)           /* FastSLAM N_eff below low_neff_ratio x particles */
#define CS_FAULT_DDS_WRITE (1u << 8)          /* a DDS write failed */
#define CS_FAULT_CLOCK (1u << 9)              /* a cone stamp disagreed with the node clock or odometry */
/* PERSIST: a checkpoint refused at start, a known map the pose was not found on, a failed write. */
#define CS_FAULT_PERSIST (1u << 10)
#define CS_FAULT_CAN_DOWN (1u << 16)     /* the CAN interface is down, gone or its socket failed */
#define CS_FAULT_WHEEL_SILENT (1u << 17) /* detail of CAN_SILENT: the wheel speeds */
#define CS_FAULT_STEER_SILENT (1u << 18) /* detail of CAN_SILENT: the steering angle */
#define CS_FAULT_BITS 19u                /* bit positions 0..18 (11..15 unused) */
#define CS_FAULT_ALL 0x707FFu

/* The event counters, in the order of cs_health_input_t.events. */
typedef enum {
    CS_HEALTH_EV_CAN_REJECTS = 0,
    CS_HEALTH_EV_CONE_REJECTS,
    CS_HEALTH_EV_LOOP_SLIPS,
    CS_HEALTH_EV_NUMERIC,
    CS_HEALTH_EV_MAP_FULL,
    CS_HEALTH_EV_DDS_WRITE,
    CS_HEALTH_EV_CLOCK,
    CS_HEALTH_EV_COUNT
} cs_health_event_t;

typedef struct {
    int64_t wheel_silence_us;      /* [can] wheel_silence_ms */
    int64_t steer_silence_us;      /* [can] steer_silence_ms */
    int64_t perception_silence_us; /* [dds] perception_silence_ms */
    int64_t hold_us;               /* how long an event bit stays set: two status periods */
    double low_neff_ratio;         /* [fastslam] low_neff_ratio; 0: never */
} cs_health_config_t;

/* What the word is computed from, sampled by the caller. All times on one clock (the one input stamps
 * are on: CLOCK_REALTIME live, the recorded arrival times in replay). */
typedef struct {
    int64_t now_us;
    bool can_down;
    bool have_speed, have_steer, have_frame;
    int64_t speed_us, steer_us;          /* newest wheel-speed and steering stamps */
    int64_t frame_us;                    /* arrival of the newest frame the core accepted */
    uint64_t events[CS_HEALTH_EV_COUNT]; /* monotonic counters (totals since start) */
    bool persist_fault;                  /* PERSIST: see CS_FAULT_PERSIST (the caller's checkpoint state) */
    double neff;                         /* FastSLAM N_eff after the newest frame */
    uint32_t n_particles;                /* 0 (EKF, or no frame yet): LOW_NEFF never set */
} cs_health_input_t;

typedef struct {
    cs_health_config_t cfg;
    uint32_t faults; /* the current word */
    uint32_t seen;   /* every bit ever set */
    bool started;
    uint64_t last[CS_HEALTH_EV_COUNT];
    int64_t rose_us[CS_HEALTH_EV_COUNT];
    bool rose[CS_HEALTH_EV_COUNT];
    uint64_t raised[CS_FAULT_BITS];  /* clear -> set transitions per bit */
    uint64_t cleared[CS_FAULT_BITS]; /* set -> clear transitions per bit */
} cs_health_t;

void cs_health_init(cs_health_t *h, const cs_health_config_t *cfg);
/* Recomputes the word from in, counts the transitions, and returns the new word. */
uint32_t cs_health_update(cs_health_t *h, const cs_health_input_t *in);
/* "CAN_SILENT", ... for a bit position 0..CS_FAULT_BITS-1; NULL for an unused position. */
const char *cs_health_bit_name(uint32_t bit);

#endif
