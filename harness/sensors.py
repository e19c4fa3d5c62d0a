"""Sensor models: wheel speeds, steering angle, yaw rate (gyro) and cone perception.

Every model is configured by a dataclass (SI units, names carry them) and draws its randomness from a
`numpy.random.Generator` handed in; nothing here touches a global RNG. Measurements are computed from
the dense ground-truth `Trajectory` (vehicle.py) at each sensor's own sample times (int64 µs).

Defaults, and why:
- Wheel speeds, steering and 0x501 at 100 Hz: the DBCs' `GenMsgCycleTime` is 10 ms for `VCU2AI_Speeds`
  (0x525), `VCU2AI_Steer` (0x523) and, in the VCU DBC, `AI2LOG_Dynamics2` (0x501).
- Wheel speed: quantum 1 rpm (the DBC's resolution), noise σ = 0.05 rad/s (≈ 0.5 rpm, ≈ 1.3 cm/s at the
  wheel: a hall-sensor-and-tone-ring figure), slip 0.4 % per m/s² of longitudinal acceleration on the
  driven wheels (all four on the 4WD ADS-DV) and, under braking, on all wheels (≈ 1.6 % at 4 m/s², a
  typical longitudinal slip ratio well below the tyre's peak).
- Steering: quantum 0.1 deg (the DBC's resolution), noise σ = 0.1 deg, bias 0 (configurable).
- Yaw rate: σ = 0.3 deg/s (an L3GD20-class MEMS gyro, the PCAN-GPS's, over a 100 Hz band), bias
  0.1 deg/s (what is left after a standstill calibration); accelerations σ = 0.05 m/s².
- Perception at 15 Hz (the middle of the 10–20 Hz camera/lidar pipelines FS teams run): 110 deg field of
  view (a ZED-2-class stereo camera's horizontal FOV), range 1–15 m (closer cones hide under the nose,
  beyond ~15 m a camera's cone detector thins out), σ_range = 0.1 m and σ_bearing = 0.1 rad (the
  thesis's values), detection probability 0.98 to 5 m falling linearly to 0.5 at 15 m, 0.2 false
  positives per frame, 5 % of tags `unknown` and 2 % swapped (blue↔yellow, orange↔big_orange), latency
  50 ms ± 5 ms (capture to delivery; frames stay in capture order, as one pipeline delivers them).
- CAN receive-time jitter: half-normal, σ = 30 µs (kernel receive stamps trail the sender's schedule).

The true yaw rate comes from the trajectory (the vehicle model's, understeer included), not from
v tan δ / L; the wheel-speed model can be given each wheel's true rolling radius, the gyro a bias random
walk: harness/car_errors.py uses both for its per-seed randomised cars.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harness import detmath as dm

from .vehicle import Trajectory, VehicleParams, yaw_rate_from

RPM_RADPS = 2.0 * math.pi / 60.0

TAG_SWAP = {"blue": "yellow", "yellow": "blue", "orange": "big_orange", "big_orange": "orange"}


@dataclass
class WheelSpeedConfig:
    enabled: bool = True
    rate_hz: float = 100.0
    phase_s: float = 0.0
    noise_std_radps: float = 0.05
    quantum_radps: float | None = RPM_RADPS  # None: no quantisation here (the codec still rounds)
    slip_per_mps2: float = 0.004  # multiplicative slip ratio per m/s² of longitudinal acceleration
    max_slip: float = 0.2


@dataclass
class SteerSensorConfig:
    enabled: bool = True
    rate_hz: float = 100.0
    phase_s: float = 0.002
    noise_std_rad: float = math.radians(0.1)
    bias_rad: float = 0.0
    quantum_rad: float | None = math.radians(0.1)


@dataclass
class YawRateConfig:
    enabled: bool = True
    rate_hz: float = 100.0
    phase_s: float = 0.005
    noise_std_radps: float = math.radians(0.3)
    bias_radps: float = math.radians(0.1)  # at the first sample
    accel_noise_std_mps2: float = 0.05
    bias_walk_radps_per_sqrt_s: float = 0.0  # bias random walk (in-run instability); 0: a constant bias


@dataclass
class PerceptionConfig:
    enabled: bool = True
    rate_hz: float = 15.0
    phase_s: float = 0.0
    fov_rad: float = math.radians(110.0)
    range_min_m: float = 1.0
    range_max_m: float = 15.0
    mount_x_m: float = 0.0  # sensor origin ahead of the rear axle; range, bearing and FOV are taken from it
    sigma_range_m: float = 0.1
    sigma_bearing_rad: float = 0.1
    p_detect_near: float = 0.98
    p_detect_far: float = 0.5
    range_near_m: float = 5.0  # p_detect_near out to here, then linear to p_detect_far at range_max_m
    false_positives_per_frame: float = 0.2  # Poisson mean
    false_positive_tags: tuple[str, ...] = ("blue", "yellow", "orange", "unknown")
    p_tag_unknown: float = 0.05
    p_tag_swap: float = 0.02
    latency_s: float = 0.05
    latency_jitter_std_s: float = 0.005

    def p_detect(self, range_m: np.ndarray) -> np.ndarray:
        r = np.asarray(range_m, dtype=float)
        span = max(self.range_max_m - self.range_near_m, 1e-9)
        u = np.clip((r - self.range_near_m) / span, 0.0, 1.0)
        return self.p_detect_near + u * (self.p_detect_far - self.p_detect_near)


@dataclass
class SensorsConfig:
    wheel_speeds: WheelSpeedConfig = field(default_factory=WheelSpeedConfig)
    steer: SteerSensorConfig = field(default_factory=SteerSensorConfig)
    yaw_rate: YawRateConfig = field(default_factory=YawRateConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    can_rx_jitter_std_s: float = 30e-6


# --- helpers -------------------------------------------------------------------------------------------


def sample_times_us(t_start_us: int, t_end_us: int, rate_hz: float, phase_s: float = 0.0) -> np.ndarray:
    """Sample instants t_start + phase + k·period (period rounded to a whole µs), up to t_end."""
    if rate_hz <= 0:
        raise ValueError(f"rate_hz: expected > 0, got {rate_hz}")
    period_us = int(round(1e6 / rate_hz))
    first = t_start_us + int(round(phase_s * 1e6))
    if first > t_end_us:
        return np.zeros(0, dtype=np.int64)
    n = (t_end_us - first) // period_us + 1
    return first + period_us * np.arange(n, dtype=np.int64)


def quantise(values: np.ndarray, quantum: float | None) -> np.ndarray:
    """Round to the nearest multiple of quantum, halves away from zero (as the C codec's round())."""
    if quantum is None or quantum <= 0:
        return np.asarray(values, dtype=float)
    q = np.asarray(values, dtype=float) / quantum
    return np.sign(q) * np.floor(np.abs(q) + 0.5) * quantum


def rx_stamps_us(t_us: np.ndarray, jitter_std_s: float, rng: np.random.Generator) -> np.ndarray:
    """Receive stamps: the nominal instant plus a half-normal delay (never early)."""
    if jitter_std_s <= 0:
        return np.asarray(t_us, dtype=np.int64).copy()
    delay = np.abs(rng.normal(0.0, jitter_std_s * 1e6, len(t_us)))
    return np.asarray(t_us, dtype=np.int64) + np.round(delay).astype(np.int64)


# --- odometry ------------------------------------------------------------------------------------------


def true_yaw_rate_radps(st: dict[str, np.ndarray], params: VehicleParams) -> np.ndarray:
    """The true yaw rate at interpolated trajectory samples: the trajectory's own record when it has
    one (a simulated drive), else the vehicle model's v tan δ / (L + K v²) (a synthetic trajectory)."""
    if "yaw_rate_radps" in st:
        return st["yaw_rate_radps"]
    return yaw_rate_from(st["v_mps"], st["steer_rad"], params.wheelbase_m, params.understeer_rad_per_mps2)


def true_wheel_speeds_mps(v_mps: np.ndarray, steer_rad: np.ndarray, params: VehicleParams,
                          yaw_rate_radps: np.ndarray | None = None) -> np.ndarray:
    """Ground speed of each wheel centre (N, 4: FL, FR, RL, RR) from the rigid-body kinematics.

    With yaw rate ω about a point on the rear axle line (the given true one; None: the vehicle model's
    v tan δ / (L + K v²)), a point (x, y) in base_footprint moves at (v − ω y, ω x): rear wheels at
    (0, ±T/2), front wheels at (L, ±T/2), each front wheel steered onto its own radius (Ackermann).
    """
    v = np.asarray(v_mps, dtype=float)
    omega = (yaw_rate_from(v, steer_rad, params.wheelbase_m, params.understeer_rad_per_mps2)
             if yaw_rate_radps is None else np.asarray(yaw_rate_radps, dtype=float))
    half_t = 0.5 * params.track_width_m
    v_left = v - omega * half_t
    v_right = v + omega * half_t
    lat = omega * params.wheelbase_m
    return np.column_stack([dm.hypot(v_left, lat), dm.hypot(v_right, lat), np.abs(v_left), np.abs(v_right)])


@dataclass
class WheelSpeedSamples:
    t_us: np.ndarray  # measurement instants
    rx_us: np.ndarray  # CAN receive stamps
    true_radps: np.ndarray  # (N, 4) FL, FR, RL, RR, no slip: ground speed / the wheel's true radius
    measured_radps: np.ndarray  # (N, 4) with slip, noise, quantisation


def simulate_wheel_speeds(traj: Trajectory, params: VehicleParams, cfg: WheelSpeedConfig,
                          rng: np.random.Generator, rx_jitter_std_s: float = 0.0,
                          true_radius_m: tuple[float, float, float, float] | None = None) -> WheelSpeedSamples:
    """Wheel angular speeds as the tone rings measure them: ground speed over each wheel's TRUE rolling
    radius (true_radius_m, FL FR RL RR; None: params.wheel_radius_m for all four), so a node converting
    back with the nominal radius sees the radius error as a speed scale error."""
    t_us = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.rate_hz, cfg.phase_s)
    st = traj.interp(t_us)
    ground_mps = true_wheel_speeds_mps(st["v_mps"], st["steer_rad"], params, true_yaw_rate_radps(st, params))
    radius_m = params.wheel_radius_m if true_radius_m is None else np.asarray(true_radius_m, dtype=float)
    true_radps = ground_mps / radius_m
    accel = st["accel_mps2"]
    slip = np.clip(cfg.slip_per_mps2 * accel, -cfg.max_slip, cfg.max_slip)
    driven = np.array({"front": [1, 1, 0, 0], "rear": [0, 0, 1, 1], "both": [1, 1, 1, 1]}[params.driven_axles],
                      dtype=float)
    # traction slips the driven wheels forward; braking (all four brakes) slips every wheel back
    slip_matrix = np.where(accel[:, None] > 0.0, slip[:, None] * driven[None, :], slip[:, None])
    measured = true_radps * (1.0 + slip_matrix)
    measured = measured + rng.normal(0.0, cfg.noise_std_radps, measured.shape)
    # a tone-ring sensor reports a magnitude, and a wheel that does not turn gives no pulses: it reads 0
    measured = np.where(true_radps > 0.0, np.maximum(measured, 0.0), 0.0)
    measured = quantise(measured, cfg.quantum_radps)
    return WheelSpeedSamples(t_us, rx_stamps_us(t_us, rx_jitter_std_s, rng), true_radps, measured)


@dataclass
class SteerSamples:
    t_us: np.ndarray
    rx_us: np.ndarray
    true_rad: np.ndarray
    measured_rad: np.ndarray
    request_rad: np.ndarray  # the controller's command at that instant (ANGLE_REQUEST)


def simulate_steer(traj: Trajectory, cfg: SteerSensorConfig, rng: np.random.Generator,
                   rx_jitter_std_s: float = 0.0) -> SteerSamples:
    t_us = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.rate_hz, cfg.phase_s)
    st = traj.interp(t_us)
    true = st["steer_rad"]
    measured = quantise(true + cfg.bias_rad + rng.normal(0.0, cfg.noise_std_rad, len(true)), cfg.quantum_rad)
    return SteerSamples(t_us, rx_stamps_us(t_us, rx_jitter_std_s, rng), true, measured, st["steer_cmd_rad"])


@dataclass
class YawRateSamples:
    t_us: np.ndarray
    rx_us: np.ndarray
    true_radps: np.ndarray
    measured_radps: np.ndarray
    accel_long_mps2: np.ndarray  # measured
    accel_lat_mps2: np.ndarray  # measured
    bias_radps: np.ndarray  # the gyro's bias at each sample (constant unless it random-walks)


def bias_walk_radps(t_us: np.ndarray, walk_radps_per_sqrt_s: float, rng: np.random.Generator) -> np.ndarray:
    """A random walk starting at 0 at the first sample, σ walk·√Δt per step: a MEMS gyro's in-run bias
    instability, which a single standstill calibration cannot remove. No draws when the walk is 0."""
    n = len(t_us)
    if walk_radps_per_sqrt_s <= 0.0 or n == 0:
        return np.zeros(n)
    dt_s = np.diff(np.asarray(t_us, dtype=np.int64)).astype(float) / 1e6
    steps = rng.normal(0.0, 1.0, n - 1) * (walk_radps_per_sqrt_s * np.sqrt(dt_s))
    return np.concatenate([[0.0], np.cumsum(steps)])


def simulate_yaw_rate(traj: Trajectory, params: VehicleParams, cfg: YawRateConfig, rng: np.random.Generator,
                      rx_jitter_std_s: float = 0.0) -> YawRateSamples:
    """The gyro (and 0x501's accelerations): the TRUE yaw rate (the trajectory's, understeer included)
    plus the bias (its walk drawn after every other draw, so the noise stream does not move) plus noise."""
    t_us = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.rate_hz, cfg.phase_s)
    st = traj.interp(t_us)
    true = true_yaw_rate_radps(st, params)
    n = len(true)
    noise = rng.normal(0.0, cfg.noise_std_radps, n)
    a_long = st["accel_mps2"] + rng.normal(0.0, cfg.accel_noise_std_mps2, n)
    a_lat = st["v_mps"] * true + rng.normal(0.0, cfg.accel_noise_std_mps2, n)
    rx_us = rx_stamps_us(t_us, rx_jitter_std_s, rng)
    if cfg.bias_walk_radps_per_sqrt_s > 0.0:
        bias = cfg.bias_radps + bias_walk_radps(t_us, cfg.bias_walk_radps_per_sqrt_s, rng)
        measured = true + bias + noise
    else:  # a constant bias, added exactly as before the walk existed
        bias = np.full(n, cfg.bias_radps)
        measured = true + cfg.bias_radps + noise
    return YawRateSamples(t_us, rx_us, true, measured, a_long, a_lat, bias)


# --- perception ----------------------------------------------------------------------------------------


@dataclass
class ConeFrame:
    """One perception frame: cones in base_footprint (metres), capture stamp and delivery time (µs)."""

    stamp_us: int
    delivery_us: int
    xy_m: np.ndarray  # (K, 2)
    tags: list[str]
    truth_index: np.ndarray  # (K,) index into the track's cones, -1 for a false positive


def world_to_vehicle(points_xy_m: np.ndarray, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    c, s = dm.cos(yaw_rad), dm.sin(yaw_rad)
    d = np.asarray(points_xy_m, dtype=float) - np.array([x_m, y_m])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def perceive(x_m: float, y_m: float, yaw_rad: float, cones_xy_m: np.ndarray, tags: list[str],
             cfg: PerceptionConfig, rng: np.random.Generator) -> tuple[np.ndarray, list[str], np.ndarray]:
    """One frame's detections from a pose: (xy in base_footprint (K, 2), tags, truth index (K,))."""
    cones_v = world_to_vehicle(cones_xy_m, x_m, y_m, yaw_rad) if len(cones_xy_m) else np.zeros((0, 2))
    xs = cones_v[:, 0] - cfg.mount_x_m
    ys = cones_v[:, 1]
    rng_m = dm.hypot(xs, ys)
    bearing = dm.arctan2(ys, xs)
    half_fov = 0.5 * cfg.fov_rad
    visible = np.flatnonzero((rng_m >= cfg.range_min_m) & (rng_m <= cfg.range_max_m) & (np.abs(bearing) <= half_fov))
    detected = visible[rng.random(len(visible)) < cfg.p_detect(rng_m[visible])]
    k = len(detected)
    r_meas = np.maximum(rng_m[detected] + rng.normal(0.0, cfg.sigma_range_m, k), 0.0)
    b_meas = bearing[detected] + rng.normal(0.0, cfg.sigma_bearing_rad, k)
    out_tags = [tags[i] for i in detected]
    u = rng.random(k)
    for j in range(k):
        if u[j] < cfg.p_tag_unknown:
            out_tags[j] = "unknown"
        elif u[j] < cfg.p_tag_unknown + cfg.p_tag_swap:
            out_tags[j] = TAG_SWAP.get(out_tags[j], out_tags[j])
    n_fp = int(rng.poisson(cfg.false_positives_per_frame)) if cfg.false_positives_per_frame > 0 else 0
    r_fp = np.sqrt(rng.uniform(cfg.range_min_m ** 2, cfg.range_max_m ** 2, n_fp))  # uniform over the area
    b_fp = rng.uniform(-half_fov, half_fov, n_fp)
    fp_tags = [cfg.false_positive_tags[i] for i in rng.integers(0, len(cfg.false_positive_tags), n_fp)]
    r_all = np.concatenate([r_meas, r_fp])
    b_all = np.concatenate([b_meas, b_fp])
    xy = np.column_stack([cfg.mount_x_m + r_all * dm.cos(b_all), r_all * dm.sin(b_all)])
    truth = np.concatenate([detected, -np.ones(n_fp, dtype=np.int64)]).astype(np.int64)
    all_tags = out_tags + fp_tags
    order = rng.permutation(len(all_tags))  # a detector's output order says nothing about identity
    return xy[order], [all_tags[i] for i in order], truth[order]


def simulate_perception(traj: Trajectory, cones_xy_m: np.ndarray, tags: list[str], cfg: PerceptionConfig,
                        rng: np.random.Generator) -> list[ConeFrame]:
    """Frames captured at rate_hz over the drive, in delivery order (which is capture order)."""
    t_us = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.rate_hz, cfg.phase_s)
    st = traj.interp(t_us)
    latency_s = np.maximum(cfg.latency_s + rng.normal(0.0, cfg.latency_jitter_std_s, len(t_us))
                           if cfg.latency_jitter_std_s > 0 else np.full(len(t_us), cfg.latency_s), 0.0)
    frames: list[ConeFrame] = []
    last_delivery = -(2 ** 62)
    for i, stamp in enumerate(t_us):
        xy, frame_tags, truth = perceive(float(st["x_m"][i]), float(st["y_m"][i]), float(st["yaw_rad"][i]),
                                         cones_xy_m, tags, cfg, rng)
        delivery = max(int(stamp) + int(round(latency_s[i] * 1e6)), last_delivery)
        last_delivery = delivery
        frames.append(ConeFrame(int(stamp), delivery, xy, frame_tags, truth))
    return frames
