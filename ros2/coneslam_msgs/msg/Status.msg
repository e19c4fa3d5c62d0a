# coneslam_msgs/msg/Status: generated from firmware/dds/idl/coneslam_msgs.idl by
# `python -m harness.bags gen-msgs`; do not edit (harness/tests/test_bags.py regenerates and diffs it).

# mode
# entities up, no odometry yet
uint8 MODE_STARTING=0
# SLAM: building the map
uint8 MODE_MAPPING=1
# localising on the corrected map after lap closure (backend_mode LOCALISING)
uint8 MODE_LOCALISATION=2
# fed from a recorded run, not live inputs
uint8 MODE_REPLAY=3
# on a known map (--map, a resumed checkpoint), the pose not found yet (backend_mode RELOCALISING)
uint8 MODE_RELOCALISATION=4
# fault bits (Status_.faults), computed by firmware/loop/cs_health.c live and in replay. Two kinds:
#  - conditions, set exactly while they hold (CAN_SILENT, PERCEPTION_SILENT, LOW_NEFF, CAN_DOWN,
#    WHEEL_SILENT, STEER_SILENT);
#  - events, set while the counter behind them rose within the last two status periods ([loop]
#    status_rate_hz: 400 ms by default), so every status published meanwhile shows it, and clear
#    once that counter has been quiet that long (the rest).
# bit 0: wheel speeds or steering silent past [can] wheel_silence_ms /
#   steer_silence_ms (also before the first one)
uint32 FAULT_CAN_SILENT=1
# bit 1: no cone frame accepted by the core for [dds] perception_silence_ms
uint32 FAULT_PERCEPTION_SILENT=2
# bit 2: event: a CAN frame rejected (length, range, unpack) or an
#   odometry sample rejected by the core; foreign ids do not count
uint32 FAULT_CAN_REJECTS=4
# bit 3: event: a cone sample rejected (any cones_rejected_* reason)
uint32 FAULT_PERCEPTION_REJECTS=8
# bit 4: event: a loop cycle overran [loop] loop_period_ms
uint32 FAULT_LOOP_SLIP=16
# bit 5: event: the core skipped an update (factorisation failed)
uint32 FAULT_NUMERIC=32
# bit 6: event: a new landmark found no free slot
uint32 FAULT_MAP_FULL=64
# bit 7: FastSLAM N_eff after the newest frame below [fastslam]
#   low_neff_ratio x particles (never for EKF)
uint32 FAULT_LOW_NEFF=128
# bit 8: event: a DDS write failed
uint32 FAULT_DDS_WRITE=256
# bit 9: event: a cone stamp disagreed with the node clock (rejected
#   too old / future) or led the newest odometry past [sync]
#   sync_max_extrapolation_us
uint32 FAULT_CLOCK=512
# bit 10: a checkpoint or resume file was refused at start (set
#   aside) until the first checkpoint is written, the pose was
#   not found on a known map (backend reloc_failed), or the
#   newest checkpoint write failed (docs/persistence.md)
uint32 FAULT_PERSIST=1024
# bits 11-15: unused. Bits 16-18 detail the CAN side:
# bit 16: the CAN interface is down, gone, or its socket failed
uint32 FAULT_CAN_DOWN=65536
# bit 17: the wheel speeds are what is silent (with CAN_SILENT)
uint32 FAULT_WHEEL_SILENT=131072
# bit 18: the steering angle is what is silent (with CAN_SILENT)
uint32 FAULT_STEER_SILENT=262144
# backend_mode: what the lap-closure back-end is doing with the map (the values of cs_mode_t)
# building the map; no lap closure accepted yet
uint8 BACKEND_MAPPING=0
# a closure was accepted; the lap is being smoothed (a bounded slice per frame)
uint8 BACKEND_CLOSING=1
# the corrected map was adopted: the pose is tracked against it
uint8 BACKEND_LOCALISING=2
# a known map was loaded: the pose is searched for on it (frames not fused)
uint8 BACKEND_RELOCALISING=3

# stamp: node clock at publication; frame "map"
std_msgs/Header header
# Status_Constants::MODE_*
uint8 mode
# "fastslam2" or "ekf"
string algorithm
# laps closed: closures_accepted (0 on the first lap, 1 once closed)
uint32 lap
uint32 cones_in_map
# FastSLAM N_eff after the last frame; EKF: 1
float64 effective_particles
# update latency of perception frames (CLOCK_MONOTONIC around the core call), microseconds
uint64 latency_count
uint32 latency_median_us
uint32 latency_p99_us
uint32 latency_max_us
# cycles that overran the loop period
uint64 loop_slips
uint32 loop_max_cycle_us
# CAN input
uint64 can_frames
uint64 can_odom_samples
uint64 can_ignored_id
uint64 can_rejected_length
uint64 can_rejected_range
uint64 can_rejected_unpack
# by the core (stale or absurd)
uint64 odom_rejected
# perception input (DDS /perception/cones)
# samples taken from DDS
uint64 cones_samples
# processed by the core
uint64 cones_frames_accepted
# bad encoding, truncated, bad string or stamp
uint64 cones_rejected_malformed
uint64 cones_rejected_nonfinite
uint64 cones_rejected_range
uint64 cones_rejected_capacity
uint64 cones_rejected_frame_id
uint64 cones_rejected_too_old
uint64 cones_rejected_future
# by the core (stale, future, before odometry)
uint64 cones_rejected_core
# Status_Constants::FAULT_* bits
uint32 faults
# lap-closure back-end (cs_slam_backend_status)
# Status_Constants::BACKEND_*
uint8 backend_mode
uint32 closures_accepted
# candidates that failed verification
uint32 closures_rejected
# stamp of the frame that accepted it (cones' clock), us; 0: none
int64 closure_stamp_us
# cones matched between the returning car and the stored map
uint32 closure_matches
# drift the closure found: translation, m
float64 closure_shift_m
# and rotation, rad
float64 closure_rot_rad
# residual of the matched cones after that fit, m
float64 closure_rms_m
# corrected maps adopted: the closure's, then one per re-solve
uint32 adoptions
# stamp of the frame of the last adoption, us; 0: none
int64 adopted_stamp_us
