"""The simulator: drive a track's centre line (or a given path) and produce what the car's sensors and
logger would: ground truth, CAN frames (cantools-encoded from the DBC) and perception frames.

Seeded and deterministic: the same track, config and seed give the same result, bit for bit. The
sensors each draw from their own child generator (`Generator.spawn`), so switching one sensor off or
retuning it leaves the others' noise unchanged.

Randomised cars (harness/car_errors.py): `SimConfig(randomise=True)` draws the car's physical errors
(steering offset, wheel radii, understeer, slip, gyro bias and its walk, standstill, perception rate,
FOV, range and latency) from a fifth child of the run's generator, spawned after the sensors' four so
their streams do not move; `SimConfig(car_errors=...)` runs a given car; `randomised_config(seed)` draws
the same car as `simulate(track, SimConfig(seed=seed, randomise=True))` would, up front. Off (the
default) the output is bit for bit what it was before car errors existed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import can
import numpy as np

from harness import detmath as dm

from .can_codec import CanCodec
from .car_errors import CarErrors, apply_car_errors, draw_car_errors, nominal_car_errors
from .sensors import (
    ConeFrame,
    SensorsConfig,
    SteerSamples,
    WheelSpeedSamples,
    YawRateSamples,
    sample_times_us,
    simulate_perception,
    simulate_steer,
    simulate_wheel_speeds,
    simulate_yaw_rate,
)
from .track import Track, centre_line
from .vehicle import (
    BicycleState,
    ControllerConfig,
    DriveConfig,
    DrivePath,
    Trajectory,
    VehicleParams,
    drive,
    make_drive_path,
    speed_profile,
)

DEFAULT_START_TIME_S = 1702570000.0  # an epoch-like start so stamps look like a real log's


class SimError(RuntimeError):
    """A track or path the simulator cannot drive; the message says why."""


@dataclass
class SimConfig:
    """Everything that decides a simulated run (written to meta.json)."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    seed: int = 0
    laps: int = 1  # closed loops only
    speed_cap_mps: float = 10.0  # below the vehicle's max speed: a development-run pace
    start_time_s: float = DEFAULT_START_TIME_S
    truth_hz: float = 100.0
    physics_dt_s: float = 0.001
    path_spacing_m: float = 0.25
    curvature_window_m: float = 2.0
    run_out_m: float = 10.0  # closed loops: stop this far past the start line after the last lap
    pre_roll_s: float = 1.0
    hold_s: float = 1.0
    max_duration_s: float | None = None
    closed_gap_m: float = 3.0  # a path whose ends are closer than this is a loop (when the track does not say)
    can_channel: str = "vcan0"
    randomise: bool = False  # draw the car's physical errors from the run's generator (car_errors.py)
    car_errors: CarErrors | None = None  # a given car's errors (wins over randomise); None: nominal car


@dataclass
class Truth:
    """Rear-axle pose in the world frame at truth_hz (yaw wrapped to (-π, π])."""

    t_us: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    steer_rad: np.ndarray


@dataclass
class SimResult:
    track: Track
    config: SimConfig
    path: DrivePath  # the reference driven (loops unrolled)
    closed: bool
    speed_profile_mps: np.ndarray
    trajectory: Trajectory  # dense, at the physics rate
    truth: Truth
    can_frames: list[can.Message]  # in receive-stamp order
    cone_frames: list[ConeFrame]  # in delivery order
    wheel_speeds: WheelSpeedSamples | None
    steer: SteerSamples | None
    yaw_rate: YawRateSamples | None
    clip_counts: dict[str, int]
    stats: dict[str, float]
    car_errors: CarErrors | None = None  # the errors this run's car had; None: the nominal (config's) car
    true_car: CarErrors | None = None  # the car actually simulated, errors or not (meta.json's calibration)


def driving_line(track: Track, path_xy_m: np.ndarray | None = None, closed: bool | None = None,
                 closed_gap_m: float = 3.0) -> tuple[np.ndarray, bool]:
    """The path to drive and whether it is a loop, started at the point nearest the car's start pose.

    Preference: an explicit path, else `harness.track.centre_line` (the track's driving line, or one
    inferred from the cones). A loop given against the start yaw is reversed.
    """
    inferred_closed: bool | None = None
    if path_xy_m is not None:
        xy = np.asarray(path_xy_m, dtype=float).reshape(-1, 2)
    else:
        cl = centre_line(track)  # the track's line, or one inferred from the cones, with its loop detection
        xy, inferred_closed = np.asarray(cl.xy_m, dtype=float).reshape(-1, 2), bool(cl.closed)
    if len(xy) < 2:
        raise SimError(f"track {track.name!r}: a driving path needs at least 2 points")
    if closed is None:
        if track.closed is not None:
            closed = track.closed
        elif inferred_closed is not None:
            closed = inferred_closed
        else:
            closed = bool(dm.hypot(*(xy[-1] - xy[0])) < closed_gap_m)
    sx, sy, syaw = track.car_start
    heading = np.array([dm.cos(syaw), dm.sin(syaw)])
    if closed:
        if dm.hypot(*(xy[-1] - xy[0])) < 1e-6:
            xy = xy[:-1]
        i = int(np.argmin(dm.hypot(xy[:, 0] - sx, xy[:, 1] - sy)))
        tangent = xy[(i + 1) % len(xy)] - xy[i]
        if float(tangent @ heading) < 0.0:  # a loop listed against the start direction: drive it the right way
            xy = xy[::-1]
            i = len(xy) - 1 - i
        xy = np.roll(xy, -i, axis=0)
    else:
        i = int(np.argmin(dm.hypot(xy[:, 0] - sx, xy[:, 1] - sy)))
        j = min(i + 1, len(xy) - 1)
        tangent = xy[j] - xy[j - 1]
        if float(tangent @ heading) < 0.0:
            raise SimError(f"track {track.name!r}: the open path runs against the car's start direction at the "
                           f"point nearest the start")
        xy = xy[i:] if len(xy) - i >= 2 else xy[-2:]
    return xy, bool(closed)


CAR_ERRORS_CHILD = 4  # the run generator's fifth child: after wheel, steer, yaw and cone streams (0–3)


def _spawn_streams(rng: np.random.Generator) -> list[np.random.Generator]:
    """The run's child generators: wheel speeds, steer, yaw rate, cones, car errors. spawn(5) gives the
    same first four children as spawn(4), so the car-error stream leaves the sensors' streams as they were."""
    return rng.spawn(CAR_ERRORS_CHILD + 1)


def randomised_config(seed: int, base: SimConfig | None = None) -> SimConfig:
    """A copy of `base` (default SimConfig()) with seed `seed` and the car errors drawn for it: the same
    car `simulate(track, SimConfig(seed=seed, randomise=True))` draws from `default_rng(seed)`. The drawn
    values can then be inspected or overridden (dataclasses.replace) before simulating."""
    cfg = dataclasses.replace(base if base is not None else SimConfig(), seed=seed)
    errors = draw_car_errors(_spawn_streams(np.random.default_rng(seed))[CAR_ERRORS_CHILD])
    return dataclasses.replace(cfg, randomise=True, car_errors=errors)


def resolve_car(cfg: SimConfig, rng_car: np.random.Generator) -> tuple[CarErrors | None, VehicleParams,
                                                                      SensorsConfig, float]:
    """(errors or None, true vehicle, sensor configs, standstill s) the run simulates. Nothing is drawn
    unless the config randomises."""
    errors = cfg.car_errors
    if errors is None and cfg.randomise:
        errors = draw_car_errors(rng_car)
    if errors is None:
        return None, cfg.vehicle, cfg.sensors, cfg.pre_roll_s
    vehicle, sensors = apply_car_errors(cfg.vehicle, cfg.sensors, errors)
    return errors, vehicle, sensors, errors.standstill_s


def simulate(track: Track, sim_config: SimConfig | None = None, rng: np.random.Generator | None = None,
             path_xy_m: np.ndarray | None = None, closed: bool | None = None) -> SimResult:
    """Drive `track` (its driving line or centre line, or `path_xy_m`) and simulate every sensor.

    rng: the run's generator; None means `numpy.random.default_rng(sim_config.seed)`. With car errors
    the drive uses the true vehicle (understeer) and standstill, the sensors the true wheel radii, gyro
    bias, steering offset and perception figures; SimResult.config stays the nominal config given.
    """
    cfg = sim_config if sim_config is not None else SimConfig()
    if rng is None:
        rng = np.random.default_rng(cfg.seed)
    rng_wheel, rng_steer, rng_yaw, rng_cones, rng_car = _spawn_streams(rng)
    errors, vehicle, sens, pre_roll_s = resolve_car(cfg, rng_car)
    line, is_closed = driving_line(track, path_xy_m, closed, cfg.closed_gap_m)
    path = make_drive_path(line, is_closed, laps=cfg.laps, run_out_m=cfg.run_out_m if is_closed else 0.0,
                           spacing_m=cfg.path_spacing_m, curvature_window_m=cfg.curvature_window_m)
    profile = speed_profile(path, vehicle, cfg.speed_cap_mps)
    sx, sy, syaw = track.car_start
    t0_us = int(round(cfg.start_time_s * 1e6))
    traj = drive(path, profile, vehicle, BicycleState(sx, sy, syaw), cfg.controller,
                 DriveConfig(physics_dt_s=cfg.physics_dt_s, pre_roll_s=pre_roll_s, hold_s=cfg.hold_s,
                             max_duration_s=cfg.max_duration_s), t0_us)

    jitter = sens.can_rx_jitter_std_s
    radii = errors.wheel_radius_true_m(cfg.vehicle.wheel_radius_m) if errors is not None else None
    wheel = (simulate_wheel_speeds(traj, vehicle, sens.wheel_speeds, rng_wheel, jitter, true_radius_m=radii)
             if sens.wheel_speeds.enabled else None)
    steer = simulate_steer(traj, sens.steer, rng_steer, jitter) if sens.steer.enabled else None
    yaw = simulate_yaw_rate(traj, vehicle, sens.yaw_rate, rng_yaw, jitter) if sens.yaw_rate.enabled else None
    frames = (simulate_perception(traj, track.cones_xy_m, track.tags, sens.perception, rng_cones)
              if sens.perception.enabled else [])

    codec = CanCodec(channel=cfg.can_channel)
    can_frames = encode_can(codec, wheel, steer, yaw)
    t_truth = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.truth_hz)
    st = traj.interp(t_truth)
    yaw_rad = dm.wrap_angle_rad(st["yaw_rad"], upper_closed=True)  # (-pi, pi], as Truth says
    truth = Truth(t_truth, st["x_m"], st["y_m"], yaw_rad, st["v_mps"], st["steer_rad"])
    stats = drive_stats(traj, path, can_frames, frames)
    true_car = errors if errors is not None else nominal_car_errors(cfg.vehicle, cfg.sensors, cfg.pre_roll_s)
    return SimResult(track=track, config=cfg, path=path, closed=is_closed, speed_profile_mps=profile,
                     trajectory=traj, truth=truth, can_frames=can_frames, cone_frames=frames, wheel_speeds=wheel,
                     steer=steer, yaw_rate=yaw, clip_counts=dict(codec.clip_counts), stats=stats,
                     car_errors=errors, true_car=true_car)


def encode_can(codec: CanCodec, wheel: WheelSpeedSamples | None, steer: SteerSamples | None,
               yaw: YawRateSamples | None) -> list[can.Message]:
    """The sensors' samples as DBC-encoded CAN frames, in receive-stamp order (ties by id)."""
    keyed: list[tuple[int, int, can.Message]] = []
    if wheel is not None:
        for k in range(len(wheel.t_us)):
            rx = int(wheel.rx_us[k])
            fl, fr, rl, rr = (float(v) for v in wheel.measured_radps[k])
            keyed.append((rx, codec.speeds_id, codec.encode_speeds(rx, fl, fr, rl, rr)))
    if steer is not None:
        for k in range(len(steer.t_us)):
            rx = int(steer.rx_us[k])
            keyed.append((rx, codec.steer_id, codec.encode_steer(rx, float(steer.measured_rad[k]),
                                                                 angle_request_rad=float(steer.request_rad[k]))))
    if yaw is not None:
        for k in range(len(yaw.t_us)):
            rx = int(yaw.rx_us[k])
            keyed.append((rx, codec.dynamics_id, codec.encode_dynamics(rx, float(yaw.measured_radps[k]),
                                                                       float(yaw.accel_long_mps2[k]),
                                                                       float(yaw.accel_lat_mps2[k]))))
    keyed.sort(key=lambda item: (item[0], item[1]))
    return [m for _, _, m in keyed]


def drive_stats(traj: Trajectory, path: DrivePath, can_frames: list[can.Message],
                frames: list[ConeFrame]) -> dict[str, float]:
    """Summary figures of a drive (meta.json's "stats"). Lateral acceleration is v·r with the true yaw
    rate, so an understeering car's figure is its real one."""
    moving = traj.v_mps > 0.5
    yaw_rate = traj.yaw_rate_radps if traj.yaw_rate_radps is not None else np.zeros_like(traj.v_mps)
    lat_accel = np.abs(traj.v_mps * yaw_rate)
    return {
        "duration_s": float((traj.t_us[-1] - traj.t_us[0]) / 1e6),
        "distance_m": float(np.sum(dm.hypot(np.diff(traj.x_m), np.diff(traj.y_m)))),
        "path_length_m": path.stop_at_m,
        "max_speed_mps": float(np.max(traj.v_mps)),
        "max_lat_accel_mps2": float(np.max(lat_accel)),
        "max_abs_cte_m": float(np.max(np.abs(traj.cte_m[moving]))) if np.any(moving) else 0.0,
        "rms_cte_m": float(np.sqrt(np.mean(traj.cte_m[moving] ** 2))) if np.any(moving) else 0.0,
        "can_frames": float(len(can_frames)),
        "cone_frames": float(len(frames)),
        "cones_per_frame_mean": float(np.mean([len(f.tags) for f in frames])) if frames else 0.0,
    }
