"""Keyboard driving (the thesis's DriveMap): the harness's car and sensors, stepped in real time.

A `DriveSession` holds the car's kinematic bicycle state (harness.vehicle.bicycle_step at the simulator's
physics step), turns the driver's throttle / brake / steer into commands, and captures perception frames
as they happen (harness.sensors.perceive at the perception rate, with its latency), so what the page draws
is what gets recorded. `finish()` brings the car to a stop, holds it, and then produces the rest of the
sensors from the driven trajectory with the simulator's own functions (wheel speeds, steering, yaw rate,
the DBC-encoded CAN frames, the drive statistics) into a `SimResult`, which `harness.record.write_run`
writes as a normal run directory: `coneslam-node --replay` and the evaluator read it like any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness import detmath as dm
from harness import record
from harness.can_codec import CanCodec
from harness.car_errors import nominal_car_errors
from harness.sensors import (
    ConeFrame,
    perceive,
    sample_times_us,
    simulate_steer,
    simulate_wheel_speeds,
    simulate_yaw_rate,
)
from harness.sim import SimConfig, SimResult, Truth, _spawn_streams, drive_stats, encode_can
from harness.track import Track
from harness.vehicle import BicycleState, Trajectory, bicycle_step, make_drive_path, yaw_rate_from

COAST_DECEL_MPS2 = 0.6  # rolling resistance and drag with neither pedal pressed: the car slows gently
MAX_CATCH_UP_S = 0.25  # a stalled event loop advances at most this much at once (no long physics bursts)


class DriveError(ValueError):
    """A drive that cannot be recorded (never started, nothing driven); the message says why."""


@dataclass
class Controls:
    """The driver's inputs: throttle and brake in [0, 1], steer in [-1, 1] (+1 full left)."""

    throttle: float = 0.0
    brake: float = 0.0
    steer: float = 0.0

    @staticmethod
    def from_message(msg: dict) -> Controls:
        """Controls from a socket message; raises ValueError naming the bad field."""
        out = []
        for name, lo in (("throttle", 0.0), ("brake", 0.0), ("steer", -1.0)):
            v = msg.get(name, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
            out.append(min(max(float(v), lo), 1.0))
        return Controls(*out)


class DriveSession:
    """One keyboard drive through `track`, from its car_start, with the simulator's default car."""

    def __init__(self, track: Track, seed: int = 0, sim_config: SimConfig | None = None) -> None:
        self.track = track
        self.config = sim_config if sim_config is not None else SimConfig(seed=seed)
        self.config.seed = seed
        self.vehicle = self.config.vehicle
        self.perception = self.config.sensors.perception
        self.dt_us = int(round(self.config.physics_dt_s * 1e6))
        self.dt_s = self.dt_us / 1e6
        self.t0_us = int(round(self.config.start_time_s * 1e6))
        rng = np.random.default_rng(seed)
        self._rng_wheel, self._rng_steer, self._rng_yaw, self._rng_cones, _ = _spawn_streams(rng)
        sx, sy, syaw = track.car_start
        self.state = BicycleState(float(sx), float(sy), float(syaw))
        self.controls = Controls()
        self.step = 0
        self.distance_m = 0.0
        self._rows: list[tuple[float, ...]] = [(self.state.x_m, self.state.y_m, self.state.yaw_rad, 0.0,
                                                 self.state.steer_rad, 0.0, 0.0, 0.0, 0.0)]
        self.frames: list[ConeFrame] = []
        self._frame_period_us = 1e6 / self.perception.rate_hz
        self._next_frame_us = float(self.t0_us) + self.perception.phase_s * 1e6
        self._last_delivery_us = -(2 ** 62)
        self.finished = False
        self._owed_s = 0.0

    @property
    def t_us(self) -> int:
        return self.t0_us + self.step * self.dt_us

    @property
    def sim_time_s(self) -> float:
        return self.step * self.dt_s

    def set_controls(self, controls: Controls) -> None:
        self.controls = controls

    def _commands(self) -> tuple[float, float]:
        c, v = self.controls, self.vehicle
        steer_cmd = c.steer * v.max_steer_rad
        if c.brake > 0.0:
            accel = -c.brake * v.max_long_decel_mps2
        elif c.throttle > 0.0:
            accel = c.throttle * v.max_long_accel_mps2
        else:
            accel = -COAST_DECEL_MPS2
        return steer_cmd, accel

    def advance(self, dt_s: float) -> list[ConeFrame]:
        """Step the car by dt_s of simulated time (capped at MAX_CATCH_UP_S); returns the perception frames
        captured meanwhile."""
        if self.finished:
            raise DriveError("the drive has finished")
        self._owed_s = min(self._owed_s + max(dt_s, 0.0), MAX_CATCH_UP_S)
        n = int(self._owed_s / self.dt_s + 1e-9)
        self._owed_s -= n * self.dt_s  # the part of a step left over is owed to the next call: no drift
        return self._run(n, *self._commands())

    def _run(self, n_steps: int, steer_cmd: float, accel_cmd: float) -> list[ConeFrame]:
        new: list[ConeFrame] = []
        st, veh = self.state, self.vehicle
        for _ in range(n_steps):
            x0, y0 = st.x_m, st.y_m
            a = bicycle_step(st, veh, steer_cmd, accel_cmd, self.dt_s)
            self.step += 1
            self.distance_m += math.hypot(st.x_m - x0, st.y_m - y0)
            self._rows.append((st.x_m, st.y_m, st.yaw_rad, st.v_mps, st.steer_rad, a, steer_cmd, self.distance_m, 0.0))
            if self.t_us >= self._next_frame_us:
                new.append(self._capture())
                self._next_frame_us += self._frame_period_us
        return new

    def _capture(self) -> ConeFrame:
        cfg, st = self.perception, self.state
        xy, tags, truth = perceive(st.x_m, st.y_m, st.yaw_rad, self.track.cones_xy_m, self.track.tags, cfg,
                                   self._rng_cones)
        latency_s = cfg.latency_s
        if cfg.latency_jitter_std_s > 0:
            latency_s = max(latency_s + float(self._rng_cones.normal(0.0, cfg.latency_jitter_std_s)), 0.0)
        stamp = self.t_us
        delivery = max(stamp + int(round(latency_s * 1e6)), self._last_delivery_us)
        self._last_delivery_us = delivery
        frame = ConeFrame(stamp, delivery, xy, tags, truth)
        self.frames.append(frame)
        return frame

    def frame_world_xy(self, frame: ConeFrame) -> np.ndarray:
        """A frame's detections in the world frame, at the pose they were captured from."""
        k = (frame.stamp_us - self.t0_us) // self.dt_us
        x, y, yaw = self._rows[k][0], self._rows[k][1], self._rows[k][2]
        c, s = math.cos(yaw), math.sin(yaw)
        d = np.asarray(frame.xy_m, dtype=float).reshape(-1, 2)
        return np.column_stack([x + c * d[:, 0] - s * d[:, 1], y + s * d[:, 0] + c * d[:, 1]])

    def state_message(self) -> dict:
        st = self.state
        return {"type": "state", "t_s": round(self.sim_time_s, 4), "x": st.x_m, "y": st.y_m, "yaw": st.yaw_rad,
                "v_mps": st.v_mps, "steer_rad": st.steer_rad, "distance_m": self.distance_m,
                "frames": len(self.frames)}

    def trajectory(self) -> Trajectory:
        arr = np.asarray(self._rows, dtype=float)
        t_us = self.t0_us + self.dt_us * np.arange(len(arr), dtype=np.int64)
        yaw_rate = yaw_rate_from(arr[:, 3], arr[:, 4], self.vehicle.wheelbase_m, self.vehicle.understeer_rad_per_mps2)
        return Trajectory(t_us=t_us, x_m=arr[:, 0], y_m=arr[:, 1], yaw_rad=arr[:, 2], v_mps=arr[:, 3],
                          steer_rad=arr[:, 4], accel_mps2=arr[:, 5], steer_cmd_rad=arr[:, 6], s_m=arr[:, 7],
                          cte_m=arr[:, 8], yaw_rate_radps=yaw_rate)

    def finish(self, closed: bool = False) -> SimResult:
        """Brake to a stop, hold `hold_s` at rest (as the simulator ends a run), and build the run's
        SimResult from what was driven. Raises DriveError when the car never moved."""
        if self.finished:
            raise DriveError("the drive has already finished")
        if self.distance_m < 1.0:
            raise DriveError(f"the car moved {self.distance_m:.2f} m: drive at least 1 m before recording")
        self.finished = True
        max_stop_steps = int(30.0 / self.dt_s)
        while self.state.v_mps > 0.0 and max_stop_steps > 0:
            self._run(1, self.state.steer_rad, -self.vehicle.max_long_decel_mps2)
            max_stop_steps -= 1
        self._run(int(round(self.config.hold_s / self.dt_s)), self.state.steer_rad, -self.vehicle.max_long_decel_mps2)
        cfg, veh, sens = self.config, self.vehicle, self.config.sensors
        traj = self.trajectory()
        jitter = sens.can_rx_jitter_std_s
        wheel = (simulate_wheel_speeds(traj, veh, sens.wheel_speeds, self._rng_wheel, jitter)
                 if sens.wheel_speeds.enabled else None)
        steer = simulate_steer(traj, sens.steer, self._rng_steer, jitter) if sens.steer.enabled else None
        yaw = simulate_yaw_rate(traj, veh, sens.yaw_rate, self._rng_yaw, jitter) if sens.yaw_rate.enabled else None
        codec = CanCodec(channel=cfg.can_channel)
        can_frames = encode_can(codec, wheel, steer, yaw)
        driven = np.column_stack([traj.x_m, traj.y_m])[::50]
        keep = np.ones(len(driven), dtype=bool)
        keep[1:] = np.hypot(*np.diff(driven, axis=0).T) > 1e-3
        path = make_drive_path(driven[keep], False, spacing_m=cfg.path_spacing_m,
                               curvature_window_m=cfg.curvature_window_m)
        t_truth = sample_times_us(int(traj.t_us[0]), int(traj.t_us[-1]), cfg.truth_hz)
        st = traj.interp(t_truth)
        yaw_rad = dm.wrap_angle_rad(st["yaw_rad"], upper_closed=True)  # (-pi, pi], as Truth says
        truth = Truth(t_truth, st["x_m"], st["y_m"], yaw_rad, st["v_mps"], st["steer_rad"])
        stats = drive_stats(traj, path, can_frames, self.frames)
        return SimResult(track=self.track, config=cfg, path=path, closed=bool(closed),
                         speed_profile_mps=np.zeros(len(path.s_m)), trajectory=traj, truth=truth,
                         can_frames=can_frames, cone_frames=list(self.frames), wheel_speeds=wheel, steer=steer,
                         yaw_rate=yaw, clip_counts=dict(codec.clip_counts), stats=stats, car_errors=None,
                         true_car=nominal_car_errors(cfg.vehicle, cfg.sensors, cfg.pre_roll_s))

    def write(self, out_dir: str | Path, closed: bool = False, track_source: str | None = None) -> Path:
        """finish() and write the run directory with the recorder (harness.record.write_run)."""
        return record.write_run(self.finish(closed), out_dir, track_source=track_source or "harness.studio")
