"""The simulated car: parameters, a kinematic bicycle model about the rear axle, a pure-pursuit path
follower and a speed profile limited by lateral and longitudinal acceleration.

Frames and units as docs/formats.md ("Frames and units"): world frame from the track file, the car's reference
point is the centre of the rear axle (base_footprint), yaw counter-clockwise from +x, SI units.

Default parameters are ADS-DV-like (the FS-AI car, whose DBC the harness speaks):
- wheelbase 1.530 m, track width 1.201 m, wheel rolling radius 0.253 m: the ADS-DV figures given in the
  brief (the 0.253 m radius also makes the DBC's 1250 rpm wheel-speed ceiling ≈ 33 m/s).
- max steer 21 deg: the range of `VCU2AI_Steer.ANGLE` in the DBC, i.e. the rack's road-wheel limit.
- max steer rate 60 deg/s: a slow, electric-rack-like figure (lock to lock ≈ 0.7 s); the ADS-DV's real
  figure is not in our sources, and a slower rack only makes the path follower lag a little.
- max lateral acceleration 8 m/s²: what the brief asks, below the ~1.2–1.5 g a FS car's tyres give, so
  the car stays well inside kinematic-model territory (no large slip angles the model ignores).
- max longitudinal acceleration 4 m/s² and deceleration 6 m/s²: modest figures for a 4WD electric
  car with 2 × 195 Nm axle torque limits (DBC), leaving grip margin as the lateral figure does.
- max speed 20 m/s: the vehicle's cap here (the DBC's wheel-speed range allows ≈ 33 m/s); the
  simulator adds its own, lower, configurable cap for test runs.
- understeer gradient 0: the plain kinematic model. A non-zero K (rad of steer per m/s² of lateral
  acceleration, the steady-state δ = L/R + K a_y) makes the true yaw rate r = v tan δ / (L + K v²), so a
  yaw rate predicted from the steering angle and the wheelbase alone is too high (K > 0, understeer) or
  too low (K < 0); harness/car_errors.py draws it per seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harness import detmath as dm


@dataclass
class VehicleParams:
    """Geometry and limits of the simulated car (ADS-DV-like; see the module docstring for why)."""

    wheelbase_m: float = 1.530
    track_width_m: float = 1.201
    wheel_radius_m: float = 0.253
    max_steer_rad: float = math.radians(21.0)
    max_steer_rate_radps: float = math.radians(60.0)
    max_lat_accel_mps2: float = 8.0
    max_long_accel_mps2: float = 4.0
    max_long_decel_mps2: float = 6.0
    max_speed_mps: float = 20.0
    driven_axles: str = "both"  # "front", "rear" or "both": the ADS-DV has a motor on each axle
    understeer_rad_per_mps2: float = 0.0  # K: r = v tan δ / (L + K v²); 0 kinematic, < 0 oversteer

    def __post_init__(self) -> None:
        if self.driven_axles not in ("front", "rear", "both"):
            raise ValueError(f"driven_axles: expected 'front', 'rear' or 'both', got {self.driven_axles!r}")
        for name in ("wheelbase_m", "track_width_m", "wheel_radius_m", "max_steer_rad", "max_steer_rate_radps",
                     "max_lat_accel_mps2", "max_long_accel_mps2", "max_long_decel_mps2", "max_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite value, got {value!r}")
        if not math.isfinite(self.understeer_rad_per_mps2):
            raise ValueError(f"understeer_rad_per_mps2: expected a finite value, got {self.understeer_rad_per_mps2!r}")


def effective_wheelbase_m(params: VehicleParams, v_mps: float) -> float:
    """L + K v², the wheelbase that turns the kinematic relation into the steady-state one with an
    understeer gradient K (r = v tan δ / (L + K v²)). Oversteer (K < 0) would reach a critical speed
    where it vanishes; it is kept at or above L / 2, so r stays finite and at most twice kinematic.
    K = 0 gives L itself (no arithmetic: the plain model's bits)."""
    k = params.understeer_rad_per_mps2
    if k == 0.0:
        return params.wheelbase_m
    return max(params.wheelbase_m + k * v_mps * v_mps, 0.5 * params.wheelbase_m)


@dataclass
class BicycleState:
    """Kinematic bicycle state about the rear axle centre."""

    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float = 0.0
    steer_rad: float = 0.0


def bicycle_step(state: BicycleState, params: VehicleParams, steer_cmd_rad: float, accel_cmd_mps2: float,
                 dt_s: float) -> float:
    """Advance `state` in place by dt_s (one small substep, ~1 ms). Returns the applied acceleration.

    The steering follows its command at the rate limit and stays within ±max_steer; the speed stays in
    [0, max_speed]. Positions integrate with the midpoint rule (exact enough at 1 ms: the error on an arc is
    O(v³ dt³ κ²), far below a micrometre per step). The yaw rate is v tan δ / (L + K v²) at the step's
    mean speed (the kinematic v tan δ / L when the understeer gradient K is 0).
    """
    cmd = min(max(steer_cmd_rad, -params.max_steer_rad), params.max_steer_rad)
    max_delta = params.max_steer_rate_radps * dt_s
    delta = min(max(cmd - state.steer_rad, -max_delta), max_delta)
    state.steer_rad += delta
    accel = min(max(accel_cmd_mps2, -params.max_long_decel_mps2), params.max_long_accel_mps2)
    v_new = min(max(state.v_mps + accel * dt_s, 0.0), params.max_speed_mps)
    applied_accel = (v_new - state.v_mps) / dt_s
    v_mid = 0.5 * (state.v_mps + v_new)
    yaw_rate = v_mid * dm.tan(state.steer_rad) / effective_wheelbase_m(params, v_mid)
    yaw_mid = state.yaw_rad + 0.5 * yaw_rate * dt_s
    state.x_m += v_mid * dm.cos(yaw_mid) * dt_s
    state.y_m += v_mid * dm.sin(yaw_mid) * dt_s
    state.yaw_rad += yaw_rate * dt_s
    state.v_mps = v_new
    return applied_accel


# --- paths ---------------------------------------------------------------------------------------------


@dataclass
class DrivePath:
    """A polyline resampled at (nearly) uniform spacing, open, with arc length and curvature per point."""

    xy_m: np.ndarray  # (K, 2)
    s_m: np.ndarray  # (K,) arc length from the first point
    curvature_1pm: np.ndarray  # (K,) signed, smoothed over `curvature_window_m`
    stop_s_m: float | None = None  # where the car stops; None: the end. A loop's path runs on past it so
    # the pursuit point never leaves the loop while the car brakes.

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    @property
    def stop_at_m(self) -> float:
        return self.length_m if self.stop_s_m is None else min(float(self.stop_s_m), self.length_m)

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point at arc length s (linearly extrapolated past either end)."""
        s = self.s_m
        if s_m <= s[-1] and s_m >= 0.0:
            i = int(np.searchsorted(s, s_m, side="right")) - 1
            i = min(max(i, 0), len(s) - 2)
        elif s_m > s[-1]:
            i = len(s) - 2
        else:
            i = 0
        seg = s[i + 1] - s[i]
        u = (s_m - s[i]) / seg if seg > 0 else 0.0
        p0, p1 = self.xy_m[i], self.xy_m[i + 1]
        return float(p0[0] + u * (p1[0] - p0[0])), float(p0[1] + u * (p1[1] - p0[1]))


def _dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = dm.hypot(*(np.diff(xy, axis=0).T)) > 1e-9
    return xy[keep]


def resample_polyline(xy_m: np.ndarray, spacing_m: float, closed: bool) -> np.ndarray:
    """Points every spacing_m along the polyline (a closed one is closed back to its first point and
    returned without the duplicate end point)."""
    xy = _dedupe(np.asarray(xy_m, dtype=float).reshape(-1, 2))
    if closed:
        if dm.hypot(*(xy[-1] - xy[0])) < 1e-9:
            xy = xy[:-1]
        xy = np.vstack([xy, xy[:1]])
    if len(xy) < 2:
        raise ValueError("a path needs at least 2 distinct points")
    s = np.concatenate([[0.0], np.cumsum(dm.hypot(*(np.diff(xy, axis=0).T)))])
    n = max(int(round(s[-1] / spacing_m)), 1)
    s_new = np.linspace(0.0, s[-1], n + 1)
    out = np.column_stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])])
    return out[:-1] if closed else out


def path_curvature(xy_m: np.ndarray, closed: bool, window_m: float = 2.0) -> np.ndarray:
    """Signed curvature (1/m) per point: the heading change between the segments ±window_m/2 of arc
    either side, over the arc between their midpoints.

    Smoothing over a couple of metres keeps a jagged cone-midpoint line from producing curvature spikes
    that the speed profile would brake for; a real corner is much longer than the window.
    """
    xy = np.asarray(xy_m, dtype=float)
    n = len(xy)
    if n < 3:
        return np.zeros(n)
    ext = np.vstack([xy, xy[:1]]) if closed else xy
    seg = np.diff(ext, axis=0)
    seg_len = dm.hypot(seg[:, 0], seg[:, 1])
    heading = np.unwrap(dm.arctan2(seg[:, 1], seg[:, 0]))
    s_mid = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1] + 0.5 * seg_len
    m = len(heading)  # segment j runs from point j to point j+1
    w = max(int(round(0.5 * window_m / float(np.mean(seg_len)))), 1)
    idx = np.arange(n)
    lo, hi = idx - w, idx + w - 1  # point i lies between segments i-1 and i
    if closed:
        wrap = heading[0] - heading[-1]
        loop_turn = float(heading[-1] - heading[0] + (wrap + np.pi) % (2 * np.pi) - np.pi)
        lap_m = float(np.sum(seg_len))

        def h(j: np.ndarray) -> np.ndarray:
            return heading[j % m] + loop_turn * np.floor_divide(j, m)

        def s(j: np.ndarray) -> np.ndarray:
            return s_mid[j % m] + lap_m * np.floor_divide(j, m)

        return (h(hi) - h(lo)) / np.maximum(s(hi) - s(lo), 1e-9)
    lo, hi = np.clip(lo, 0, m - 1), np.clip(hi, 0, m - 1)
    span = s_mid[hi] - s_mid[lo]
    return np.where(hi > lo, (heading[hi] - heading[lo]) / np.maximum(span, 1e-9), 0.0)


def make_drive_path(xy_m: np.ndarray, closed: bool, laps: int = 1, run_out_m: float = 0.0,
                    spacing_m: float = 0.25, curvature_window_m: float = 2.0,
                    overrun_m: float = 15.0) -> DrivePath:
    """The reference the car drives: an open path resampled every spacing_m. A closed loop is unrolled
    `laps` times and continued for run_out_m (the car stops that far past the start line), plus overrun_m
    more of the loop for the pursuit point to look at."""
    pts = resample_polyline(xy_m, spacing_m, closed)
    kappa = path_curvature(pts, closed, curvature_window_m)
    if closed:
        if laps < 1:
            raise ValueError(f"laps: expected >= 1, got {laps}")
        n = len(pts)
        stop_idx = laps * n + int(math.ceil(max(run_out_m, 0.0) / spacing_m))
        total = stop_idx + int(math.ceil(max(overrun_m, 0.0) / spacing_m)) + 1
        reps = total // n + 2
        pts, kappa = np.tile(pts, (reps, 1))[:total], np.tile(kappa, reps)[:total]
        seg = dm.hypot(*(np.diff(pts, axis=0).T))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        return DrivePath(xy_m=pts, s_m=s, curvature_1pm=kappa, stop_s_m=float(s[stop_idx]))
    seg = dm.hypot(*(np.diff(pts, axis=0).T))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return DrivePath(xy_m=pts, s_m=s, curvature_1pm=kappa)


# --- speed profile -----------------------------------------------------------------------------------


def _running_max(values: np.ndarray, path: DrivePath, window_m: float) -> np.ndarray:
    """Max over ±window_m/2: the profile takes the sharpest curvature nearby, so a polyline's uneven
    heading steps (a few % either way) never let the car exceed the lateral limit."""
    spacing = path.length_m / max(len(values) - 1, 1)
    w = max(int(round(0.5 * window_m / spacing)), 0) if spacing > 0 else 0
    if w == 0 or len(values) < 2:
        return values
    padded = np.pad(values, w, mode="edge")
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1).max(axis=1)


def speed_profile(path: DrivePath, params: VehicleParams, speed_cap_mps: float | None = None,
                  v_start_mps: float = 0.0, v_end_mps: float = 0.0) -> np.ndarray:
    """Speed (m/s) per path point: v = sqrt(a_lat_max / |κ|) capped, then a forward pass for the
    acceleration limit and a backward pass for the deceleration limit (v² = v0² + 2 a ds)."""
    cap = params.max_speed_mps if speed_cap_mps is None else min(speed_cap_mps, params.max_speed_mps)
    kappa = _running_max(np.abs(path.curvature_1pm), path, window_m=2.0)
    v = np.minimum(cap, np.sqrt(params.max_lat_accel_mps2 / np.maximum(kappa, 1e-9)))
    ds = np.diff(path.s_m)
    v = v.copy()
    v[0] = min(v[0], v_start_mps)
    for i in range(len(ds)):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2.0 * params.max_long_accel_mps2 * ds[i]))
    stop = int(np.searchsorted(path.s_m, path.stop_at_m - 1e-9))
    v[stop:] = np.minimum(v[stop:], v_end_mps)
    for i in range(stop - 1, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * params.max_long_decel_mps2 * ds[i]))
    return v


# --- controller ----------------------------------------------------------------------------------------


@dataclass
class ControllerConfig:
    """Pure pursuit for steering, profile feed-forward plus proportional feedback for speed.

    The lookahead (2 m + 0.2 s × v, at most 8 m) came from a sweep over the EUFS tracks at a 10 m/s cap:
    rms cross-track error 4–8 cm on the ordinary tracks (17 cm on the hairpins), against 17–27 cm with
    3 m + 0.4 s × v; shorter still starts to weave against the 60 deg/s steering rate limit.
    """

    control_hz: float = 100.0
    lookahead_min_m: float = 2.0
    lookahead_gain_s: float = 0.2  # lookahead grows with speed: L_d = min + gain * v (4 m at 10 m/s)
    lookahead_max_m: float = 8.0
    speed_gain_1ps: float = 2.0  # a = a_profile + gain * (v_profile - v)
    search_back_m: float = 2.0  # progress search window around the last projection
    search_ahead_m: float = 6.0


@dataclass
class PathFollower:
    """Pure-pursuit steering and profile speed control along a DrivePath (about the rear axle)."""

    path: DrivePath
    speed_mps: np.ndarray  # profile per path point
    params: VehicleParams
    config: ControllerConfig = field(default_factory=ControllerConfig)
    index: int = 0  # last projection onto the path

    def __post_init__(self) -> None:
        ds = np.diff(self.path.s_m)
        v2 = self.speed_mps ** 2
        accel = np.zeros_like(self.speed_mps)
        accel[:-1] = (v2[1:] - v2[:-1]) / (2.0 * np.maximum(ds, 1e-9))
        self._accel_ff = accel
        self._spacing_m = float(np.mean(ds)) if len(ds) else 1.0

    def project(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Arc length of the nearest path point in a window around the last one, and the signed
        cross-track error (m, left of the path positive)."""
        back = int(self.config.search_back_m / self._spacing_m) + 1
        ahead = int(self.config.search_ahead_m / self._spacing_m) + 1
        lo = max(self.index - back, 0)
        hi = min(self.index + ahead, len(self.path.s_m) - 1)
        pts = self.path.xy_m[lo:hi + 1]
        d2 = (pts[:, 0] - x_m) ** 2 + (pts[:, 1] - y_m) ** 2
        self.index = lo + int(np.argmin(d2))
        return self._refine(x_m, y_m)

    def _refine(self, x_m: float, y_m: float) -> tuple[float, float]:
        i = self.index
        xy, s = self.path.xy_m, self.path.s_m
        best: tuple[float, float, float] | None = None
        for j in (i - 1, i):
            if j < 0 or j + 1 >= len(s):
                continue
            p0, p1 = xy[j], xy[j + 1]
            dx, dy = p1[0] - p0[0], p1[1] - p0[1]
            seg2 = dx * dx + dy * dy
            u = ((x_m - p0[0]) * dx + (y_m - p0[1]) * dy) / seg2 if seg2 > 0 else 0.0
            u = min(max(u, 0.0), 1.0)
            px, py = p0[0] + u * dx, p0[1] + u * dy
            d = dm.hypot(x_m - px, y_m - py)
            cross = dx * (y_m - p0[1]) - dy * (x_m - p0[0])
            signed = math.copysign(d, cross) if d > 0 else 0.0
            cand = (d, s[j] + u * (s[j + 1] - s[j]), signed)
            if best is None or cand[0] < best[0]:
                best = cand
        if best is None:
            return float(s[i]), 0.0
        return best[1], best[2]

    def command(self, state: BicycleState) -> tuple[float, float, float, float]:
        """(steer command rad, accel command m/s², progress s m, cross-track error m)."""
        s_now, cte = self.project(state.x_m, state.y_m)
        cfg = self.config
        lookahead = min(cfg.lookahead_min_m + cfg.lookahead_gain_s * state.v_mps, cfg.lookahead_max_m)
        tx, ty = self.path.point_at(s_now + lookahead)
        dx, dy = tx - state.x_m, ty - state.y_m
        c, sn = dm.cos(state.yaw_rad), dm.sin(state.yaw_rad)
        fwd, left = c * dx + sn * dy, -sn * dx + c * dy
        dist2 = fwd * fwd + left * left
        curvature = 2.0 * left / dist2 if dist2 > 1e-9 else 0.0
        # steer for the car's real response (L + K v²: a driver learns the car's understeer), so the drive
        # stays on the line and only the sensors see the difference
        wheelbase_eff = effective_wheelbase_m(self.params, state.v_mps)
        steer = dm.arctan(curvature * wheelbase_eff)
        steer = min(max(steer, -self.params.max_steer_rad), self.params.max_steer_rad)
        v_ref = float(np.interp(s_now, self.path.s_m, self.speed_mps))
        a_ff = float(self._accel_ff[min(self.index, len(self._accel_ff) - 1)])
        # the profile plans on the path's curvature; where the car must turn tighter than that (a corner
        # entered a little wide), also respect the lateral limit on the curvature actually commanded
        kappa_cmd = abs(dm.tan(steer)) / wheelbase_eff
        v_lat = math.sqrt(self.params.max_lat_accel_mps2 / kappa_cmd) if kappa_cmd > 1e-9 else math.inf
        if v_lat < v_ref:
            v_ref, a_ff = v_lat, min(a_ff, 0.0)
        accel = a_ff + cfg.speed_gain_1ps * (v_ref - state.v_mps)
        if s_now >= self.path.stop_at_m - 0.05:  # at the end: brake to a stop rather than decay towards it
            accel = -self.params.max_long_decel_mps2
        return steer, accel, s_now, cte


# --- a whole drive --------------------------------------------------------------------------------------


@dataclass
class Trajectory:
    """Dense ground truth at the physics rate. t_us is int64 microseconds on the log's clock; yaw is
    continuous (not wrapped) so it interpolates."""

    t_us: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    steer_rad: np.ndarray
    accel_mps2: np.ndarray  # applied longitudinal acceleration over the step that ends here
    steer_cmd_rad: np.ndarray
    s_m: np.ndarray  # progress along the reference path
    cte_m: np.ndarray  # cross-track error at the last control step
    yaw_rate_radps: np.ndarray | None = None  # true yaw rate at each instant (None: not recorded, e.g. a
    # synthetic trajectory; the sensors then take the vehicle model's v tan δ / (L + K v²))

    def interp(self, t_us: np.ndarray) -> dict[str, np.ndarray]:
        """Linear interpolation of every field at the given times (clamped to the drive's span)."""
        t0 = self.t_us[0]
        tq = (np.asarray(t_us, dtype=np.int64) - t0).astype(float)
        tb = (self.t_us - t0).astype(float)
        names = ["x_m", "y_m", "yaw_rad", "v_mps", "steer_rad", "steer_cmd_rad", "s_m"]
        if self.yaw_rate_radps is not None:
            names.append("yaw_rate_radps")
        out = {name: np.interp(tq, tb, getattr(self, name)) for name in names}
        # acceleration is piecewise constant per step: take the step the query time falls in
        idx = np.clip(np.searchsorted(self.t_us, np.asarray(t_us, dtype=np.int64), side="left"), 0,
                      len(self.t_us) - 1)
        out["accel_mps2"] = self.accel_mps2[idx]
        return out


def yaw_rate_from(v_mps: np.ndarray, steer_rad: np.ndarray, wheelbase_m: float,
                  understeer_rad_per_mps2: float = 0.0) -> np.ndarray:
    """Steady-state yaw rate (rad/s) r = v tan δ / (L + K v²), the denominator kept at or above L / 2
    (as effective_wheelbase_m); K = 0 is the kinematic v tan δ / L, computed exactly as it always was."""
    v = np.asarray(v_mps)
    tan_steer = dm.tan(np.asarray(steer_rad))
    if understeer_rad_per_mps2 == 0.0:
        return v * tan_steer / wheelbase_m
    return v * tan_steer / np.maximum(wheelbase_m + understeer_rad_per_mps2 * v * v, 0.5 * wheelbase_m)


@dataclass
class DriveConfig:
    """How a drive is run: substep, standstill before and after, time limit."""

    physics_dt_s: float = 0.001
    pre_roll_s: float = 1.0  # standstill before moving off (the node sees the start at rest)
    hold_s: float = 1.0  # standstill after stopping
    max_duration_s: float | None = None  # None: 3 × the profile's time + 30 s
    stop_speed_mps: float = 0.05


def drive(path: DrivePath, speed_mps: np.ndarray, params: VehicleParams, start: BicycleState,
          controller: ControllerConfig, drive_config: DriveConfig, t0_us: int) -> Trajectory:
    """Drive the path from `start` until the car has stopped at its end; return the dense trajectory."""
    dt_us = int(round(drive_config.physics_dt_s * 1e6))
    if dt_us <= 0:
        raise ValueError("physics_dt_s must be at least 1 µs")
    dt_s = dt_us / 1e6
    ctrl_every = max(int(round(1e6 / controller.control_hz / dt_us)), 1)
    follower = PathFollower(path=path, speed_mps=speed_mps, params=params, config=controller)
    if drive_config.max_duration_s is None:
        v_mean = np.maximum(0.5 * (speed_mps[1:] + speed_mps[:-1]), 0.5)
        t_profile = float(np.sum(np.diff(path.s_m) / v_mean))
        max_duration_s = 3.0 * t_profile + 30.0
    else:
        max_duration_s = drive_config.max_duration_s
    max_steps = int(max_duration_s / dt_s)
    pre_steps = int(round(drive_config.pre_roll_s / dt_s))
    hold_steps = int(round(drive_config.hold_s / dt_s))
    st = BicycleState(start.x_m, start.y_m, start.yaw_rad, start.v_mps, start.steer_rad)
    rows: list[tuple[float, ...]] = []
    steer_cmd, accel_cmd = st.steer_rad, 0.0
    s_now, cte = follower.project(st.x_m, st.y_m)
    rows.append((st.x_m, st.y_m, st.yaw_rad, st.v_mps, st.steer_rad, 0.0, steer_cmd, s_now, cte))
    end_s = path.stop_at_m
    stopped_at: int | None = None
    step = 0
    while True:
        step += 1
        if step > max_steps:
            raise RuntimeError(f"drive did not finish within {max_duration_s:.1f} s (at s = {s_now:.1f} m of "
                               f"{end_s:.1f} m)")
        moving = step > pre_steps and stopped_at is None
        if (step - 1) % ctrl_every == 0:
            if moving:
                steer_cmd, accel_cmd, s_now, cte = follower.command(st)
            else:
                s_now, cte = follower.project(st.x_m, st.y_m)
                accel_cmd = -params.max_long_decel_mps2
        a = bicycle_step(st, params, steer_cmd, accel_cmd, dt_s)
        rows.append((st.x_m, st.y_m, st.yaw_rad, st.v_mps, st.steer_rad, a, steer_cmd, s_now, cte))
        if stopped_at is None and moving and s_now > end_s - 1.0 and st.v_mps <= drive_config.stop_speed_mps:
            stopped_at = step
        if stopped_at is not None and step - stopped_at >= hold_steps and st.v_mps == 0.0:
            break
    arr = np.asarray(rows, dtype=float)
    t_us = t0_us + dt_us * np.arange(len(rows), dtype=np.int64)
    # the instantaneous true yaw rate at each row's speed and steer (what a perfect gyro reads there)
    yaw_rate = yaw_rate_from(arr[:, 3], arr[:, 4], params.wheelbase_m, params.understeer_rad_per_mps2)
    return Trajectory(t_us=t_us, x_m=arr[:, 0], y_m=arr[:, 1], yaw_rad=arr[:, 2], v_mps=arr[:, 3],
                      steer_rad=arr[:, 4], accel_mps2=arr[:, 5], steer_cmd_rad=arr[:, 6], s_m=arr[:, 7],
                      cte_m=arr[:, 8], yaw_rate_radps=yaw_rate)
