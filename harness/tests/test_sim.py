"""Vehicle model, controller, speed profile and sensor models: do they do what their configs say?

Statistical checks use fixed seeds and tolerances derived from the sample size (a standard deviation
estimated from N Gaussian samples has relative standard error 1/sqrt(2N); a proportion p from n
trials has standard error sqrt(p(1-p)/n)); each tolerance says how many such errors it allows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness import detmath as dm
from harness.sensors import (
    RPM_RADPS,
    PerceptionConfig,
    SteerSensorConfig,
    WheelSpeedConfig,
    YawRateConfig,
    perceive,
    quantise,
    sample_times_us,
    simulate_perception,
    simulate_steer,
    simulate_wheel_speeds,
    simulate_yaw_rate,
    true_wheel_speeds_mps,
)
from harness.sim import SimConfig, SimError, driving_line, simulate
from harness.track import Track
from harness.vehicle import (
    BicycleState,
    DrivePath,
    Trajectory,
    VehicleParams,
    bicycle_step,
    make_drive_path,
    path_curvature,
    resample_polyline,
    speed_profile,
    yaw_rate_from,
)

T0_US = 1_702_570_000_000_000


def circle_track(radius_m: float = 15.0, half_width_m: float = 1.5, n_cones: int = 40) -> Track:
    """A counter-clockwise circle starting at the origin heading +x, with its driving line."""
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    line = np.column_stack([radius_m * np.sin(t), radius_m - radius_m * np.cos(t)])
    a = np.linspace(0.0, 2 * np.pi, n_cones, endpoint=False)
    blue = np.column_stack([(radius_m - half_width_m) * np.sin(a), radius_m - (radius_m - half_width_m) * np.cos(a)])
    yellow = np.column_stack([(radius_m + half_width_m) * np.sin(a), radius_m - (radius_m + half_width_m) * np.cos(a)])
    return Track(name=f"circle_r{radius_m:g}", cones_xy_m=np.vstack([blue, yellow]),
                 tags=["blue"] * n_cones + ["yellow"] * n_cones, car_start=(0.0, 0.0, 0.0), line_xy_m=line,
                 closed=True)


def straight_track(length_m: float = 80.0, start_offset_m: float = 0.0) -> Track:
    xs = np.arange(0.0, length_m + 1e-9, 5.0)
    cones = np.vstack([np.column_stack([xs, np.full_like(xs, 1.5)]), np.column_stack([xs, np.full_like(xs, -1.5)])])
    return Track(name="straight", cones_xy_m=cones, tags=["blue"] * len(xs) + ["yellow"] * len(xs),
                 car_start=(0.0, start_offset_m, 0.0), line_xy_m=np.array([[0.0, 0.0], [length_m, 0.0]]),
                 closed=False)


def constant_trajectory(v_mps: float, steer_rad: float, accel_mps2: float = 0.0, duration_s: float = 30.0,
                        dt_s: float = 0.001) -> Trajectory:
    """A synthetic dense trajectory with constant speed (or constant acceleration) and steering."""
    n = int(duration_s / dt_s) + 1
    t = np.arange(n) * dt_s
    v = v_mps + accel_mps2 * t
    z = np.zeros(n)
    return Trajectory(t_us=T0_US + np.round(t * 1e6).astype(np.int64), x_m=z.copy(), y_m=z.copy(), yaw_rad=z.copy(),
                      v_mps=v, steer_rad=np.full(n, steer_rad), accel_mps2=np.full(n, accel_mps2),
                      steer_cmd_rad=np.full(n, steer_rad), s_m=z.copy(), cte_m=z.copy())


# --- vehicle, path, controller ----------------------------------------------------------------------------


def test_curvature_of_a_resampled_circle() -> None:
    r = 12.0
    t = np.linspace(0, 2 * np.pi, 1000, endpoint=False)
    pts = resample_polyline(np.column_stack([r * np.cos(t), r * np.sin(t)]), 0.25, closed=True)
    kappa = path_curvature(pts, closed=True, window_m=2.0)
    # polyline chords make the heading step unevenly; within 3 % of 1/R is what a 1000-gon gives
    assert np.allclose(kappa, 1.0 / r, rtol=0.03)


def test_controller_tracks_a_circle() -> None:
    res = simulate(circle_track(15.0), SimConfig(laps=2, speed_cap_mps=10.0))
    tj = res.trajectory
    moving = tj.v_mps > 0.5
    radial_err_m = np.hypot(tj.x_m, tj.y_m - 15.0) - 15.0
    # pure pursuit has no steady-state error on a circle; what is left is the steer-rate-limited entry
    # from standstill and the polyline's chords: within 5 cm everywhere, 1 cm rms
    assert np.max(np.abs(radial_err_m[moving])) < 0.05
    assert np.sqrt(np.mean(radial_err_m[moving] ** 2)) < 0.01
    assert res.stats["max_speed_mps"] == pytest.approx(10.0, abs=0.05)  # it does reach the cap
    # two laps plus the 10 m run-out, to within the stopping tolerance (1 m)
    assert res.stats["distance_m"] == pytest.approx(2 * 2 * np.pi * 15.0 + 10.0, abs=1.0)


def test_controller_tracks_a_straight_and_stops_at_its_end() -> None:
    res = simulate(straight_track(80.0, start_offset_m=0.5), SimConfig(speed_cap_mps=10.0))
    tj = res.trajectory
    # starting 0.5 m off the line (lookahead 3–7 m while accelerating), pure pursuit overshoots by under
    # 10 % of the offset and is within 1 cm of the line after 30 m of travel
    assert np.min(tj.y_m) > -0.05
    assert np.max(np.abs(tj.y_m[tj.x_m > 30.0])) < 0.01
    assert tj.x_m[-1] == pytest.approx(80.0, abs=0.5)  # stopped at the end of the open path, within 0.5 m
    assert tj.v_mps[-1] == 0.0
    assert np.all(np.diff(tj.x_m) > -1e-9)  # never reverses


def test_understeer_gradient_slows_the_yaw_rate() -> None:
    k = math.radians(2.0) / 9.80665  # 2 deg/g
    params = VehicleParams(understeer_rad_per_mps2=k)
    steer, v = math.radians(8.0), 10.0
    st = BicycleState(0.0, 0.0, 0.0, v_mps=v, steer_rad=steer)
    bicycle_step(st, params, steer, 0.0, 0.001)
    expected = v * math.tan(steer) / (params.wheelbase_m + k * v * v)  # r = v tan δ / (L + K v²)
    assert st.yaw_rad / 0.001 == pytest.approx(expected, rel=1e-12)
    assert yaw_rate_from(np.array([v]), np.array([steer]), params.wheelbase_m, k)[0] == pytest.approx(expected)
    # strong oversteer: the denominator is held at L / 2 (twice the kinematic rate), never through zero
    assert yaw_rate_from(np.array([30.0]), np.array([steer]), 1.5, -0.01)[0] == pytest.approx(
        30.0 * math.tan(steer) / 0.75)
    # K = 0 is the kinematic model, bit for bit
    vs, steers = np.linspace(0.0, 15.0, 31), np.linspace(-0.3, 0.3, 31)
    assert np.array_equal(yaw_rate_from(vs, steers, 1.53), vs * dm.tan(steers) / 1.53)


def test_drive_records_the_true_yaw_rate() -> None:
    k = math.radians(2.0) / 9.80665
    res = simulate(circle_track(15.0), SimConfig(vehicle=VehicleParams(understeer_rad_per_mps2=k)))
    tj = res.trajectory
    assert tj.yaw_rate_radps is not None
    assert np.allclose(tj.yaw_rate_radps, tj.v_mps * np.tan(tj.steer_rad) / (1.53 + k * tj.v_mps ** 2), atol=1e-12)
    # the driver steers for the car's real response: on the circle at 10 m/s, r = v / R, with more steer
    steady = tj.v_mps > 9.9
    assert np.median(tj.yaw_rate_radps[steady]) == pytest.approx(tj.v_mps[steady].mean() / 15.0, rel=0.01)
    assert np.median(np.tan(tj.steer_rad[steady])) == pytest.approx((1.53 + k * 100.0) / 15.0, rel=0.02)
    assert res.yaw_rate is not None
    assert np.allclose(res.yaw_rate.true_radps, np.interp(res.yaw_rate.t_us, tj.t_us, tj.yaw_rate_radps))


def test_speed_profile_respects_acceleration_limits() -> None:
    params = VehicleParams()
    s = np.linspace(0, 200, 801)
    xy = np.column_stack([s, 8.0 * np.sin(s / 12.0)])  # a slalom: curvature up to 8/144 ≈ 0.056 1/m
    path = make_drive_path(xy, closed=False)
    v = speed_profile(path, params, speed_cap_mps=15.0)
    kappa = np.abs(path.curvature_1pm)
    assert np.all(v ** 2 * kappa <= params.max_lat_accel_mps2 + 1e-9)
    ds = np.diff(path.s_m)
    dv2 = np.diff(v ** 2)
    assert np.all(dv2 <= 2 * params.max_long_accel_mps2 * ds + 1e-9)
    assert np.all(-dv2 <= 2 * params.max_long_decel_mps2 * ds + 1e-9)
    assert v[0] == 0.0 and v[-1] == 0.0 and v.max() <= 15.0


def test_simulated_lateral_acceleration_stays_within_limit() -> None:
    params = VehicleParams()
    res = simulate(circle_track(8.0, n_cones=24), SimConfig(laps=2, speed_cap_mps=20.0))
    tj = res.trajectory
    lat = tj.v_mps ** 2 * np.abs(np.tan(tj.steer_rad)) / params.wheelbase_m
    # the profile caps v² κ at 8 m/s²; the car's curvature follows the path's to within the pursuit's lag,
    # so allow 5 %; and it must drive near the limit, not crawl (≥ 90 % of sqrt(a R))
    assert lat.max() <= 1.05 * params.max_lat_accel_mps2
    assert tj.v_mps.max() >= 0.9 * math.sqrt(params.max_lat_accel_mps2 * 8.0)


def test_closed_path_is_started_at_the_car_and_driven_in_its_direction() -> None:
    trk = circle_track(15.0)
    assert trk.line_xy_m is not None
    trk.line_xy_m = trk.line_xy_m[::-1]  # listed clockwise: the start yaw (+x) says counter-clockwise
    line, closed = driving_line(trk)
    assert closed
    assert np.hypot(*line[0]) < 0.5
    assert line[1][1] > line[0][1] - 1e-9 and line[1][0] > 0  # heading +x, turning left


def test_open_path_against_start_direction_is_refused() -> None:
    trk = straight_track()
    assert trk.line_xy_m is not None
    trk.line_xy_m = trk.line_xy_m[::-1]
    with pytest.raises(SimError):
        simulate(trk, SimConfig())


# --- odometry sensors ------------------------------------------------------------------------------------


def test_sample_times_follow_the_rate() -> None:
    t = sample_times_us(T0_US, T0_US + 1_000_000, 100.0, 0.002)
    assert t[0] == T0_US + 2000 and np.all(np.diff(t) == 10_000) and len(t) == 100


def test_quantise_rounds_to_multiples() -> None:
    q = 0.1
    v = quantise(np.array([0.04, 0.05, -0.05, 0.149, 2.26]), q)
    assert np.allclose(v, [0.0, 0.1, -0.1, 0.1, 2.3])


def test_wheel_speed_kinematics_in_a_steady_turn() -> None:
    p = VehicleParams()
    steer = math.radians(10.0)
    v = 6.0
    speeds = true_wheel_speeds_mps(np.array([v]), np.array([steer]), p)[0]
    r_rear = p.wheelbase_m / math.tan(steer)  # turn radius of the rear axle centre
    omega = v / r_rear
    half_t = p.track_width_m / 2
    expected = [omega * math.hypot(r_rear - half_t, p.wheelbase_m), omega * math.hypot(r_rear + half_t, p.wheelbase_m),
                omega * (r_rear - half_t), omega * (r_rear + half_t)]
    assert np.allclose(speeds, expected, rtol=1e-12)
    assert speeds[0] < speeds[1] and speeds[2] < speeds[3] and speeds[2] < speeds[0]  # inner/rear run slower


def test_sensors_take_the_trajectory_yaw_rate() -> None:
    p = VehicleParams()
    traj = constant_trajectory(8.0, math.radians(5.0), duration_s=2.0)
    kinematic = 8.0 * math.tan(math.radians(5.0)) / p.wheelbase_m
    traj.yaw_rate_radps = np.full(len(traj.t_us), 0.7 * kinematic)  # an understeering car's
    yr = simulate_yaw_rate(traj, p, YawRateConfig(), np.random.default_rng(1))
    assert np.allclose(yr.true_radps, 0.7 * kinematic)
    ws = simulate_wheel_speeds(traj, p, WheelSpeedConfig(), np.random.default_rng(1),
                               true_radius_m=(0.25, 0.25, 0.26, 0.26))
    rear_ground_mps = ws.true_radps[:, 2:] * 0.26
    # the rear wheels' speed difference is the yaw rate times the track width
    assert np.allclose(rear_ground_mps[:, 1] - rear_ground_mps[:, 0], 0.7 * kinematic * p.track_width_m)
    assert np.allclose(ws.true_radps[:, 0] * 0.25, true_wheel_speeds_mps(
        traj.v_mps[:1], traj.steer_rad[:1], p, np.array([0.7 * kinematic]))[0, 0])


def test_wheel_speed_noise_matches_config() -> None:
    p = VehicleParams()
    traj = constant_trajectory(8.0, math.radians(5.0))
    cfg = WheelSpeedConfig(noise_std_radps=0.2, quantum_radps=None, slip_per_mps2=0.0)
    ws = simulate_wheel_speeds(traj, p, cfg, np.random.default_rng(1))
    assert len(ws.t_us) == 3001 and np.all(np.diff(ws.t_us) == 10_000)  # 100 Hz, the DBC's 10 ms cycle
    resid = ws.measured_radps - ws.true_radps
    n = resid.size  # 12004 samples: std's relative standard error ≈ 0.65 %; allow 5 % (≈ 8 errors)
    assert np.std(resid) == pytest.approx(0.2, rel=0.05)
    assert abs(np.mean(resid)) < 4 * 0.2 / math.sqrt(n)  # unbiased without slip


def test_wheel_speed_quantisation_is_one_rpm() -> None:
    p = VehicleParams()
    traj = constant_trajectory(8.0, math.radians(5.0))
    cfg = WheelSpeedConfig(noise_std_radps=0.05, slip_per_mps2=0.0)
    ws = simulate_wheel_speeds(traj, p, cfg, np.random.default_rng(2))
    rpm = ws.measured_radps / RPM_RADPS
    assert np.allclose(rpm, np.round(rpm), atol=1e-9)
    # noise plus uniform rounding error: std = sqrt(σ² + q²/12), within 5 %
    expected = math.sqrt(0.05 ** 2 + RPM_RADPS ** 2 / 12)
    assert np.std(ws.measured_radps - ws.true_radps) == pytest.approx(expected, rel=0.05)


def test_wheel_slip_grows_with_acceleration_on_driven_wheels() -> None:
    traj = constant_trajectory(5.0, 0.0, accel_mps2=3.0, duration_s=4.0)
    cfg = WheelSpeedConfig(noise_std_radps=0.0, quantum_radps=None, slip_per_mps2=0.005)
    rear = simulate_wheel_speeds(traj, VehicleParams(driven_axles="rear"), cfg, np.random.default_rng(3))
    ratio = rear.measured_radps / rear.true_radps
    assert np.allclose(ratio[:, 2:], 1.015, atol=1e-12)  # 0.5 %/(m/s²) × 3 m/s² on the driven rear wheels
    assert np.allclose(ratio[:, :2], 1.0, atol=1e-12)  # undriven fronts roll freely
    braking = constant_trajectory(20.0, 0.0, accel_mps2=-4.0, duration_s=4.0)
    b = simulate_wheel_speeds(braking, VehicleParams(driven_axles="rear"), cfg, np.random.default_rng(3))
    assert np.allclose(b.measured_radps / b.true_radps, 0.98, atol=1e-12)  # braking slips all four


def test_steer_sensor_noise_bias_and_quantisation() -> None:
    traj = constant_trajectory(5.0, math.radians(7.33))
    cfg = SteerSensorConfig(noise_std_rad=math.radians(0.5), bias_rad=math.radians(0.3))
    st = simulate_steer(traj, cfg, np.random.default_rng(4))
    tenth_deg = np.degrees(st.measured_rad) * 10
    assert np.allclose(tenth_deg, np.round(tenth_deg), atol=1e-6)  # on the DBC's 0.1 deg grid
    resid = st.measured_rad - st.true_rad
    n = len(resid)
    expected_std = math.sqrt(math.radians(0.5) ** 2 + math.radians(0.1) ** 2 / 12)
    assert np.std(resid) == pytest.approx(expected_std, rel=0.05)  # 3001 samples: SE 1.3 %, allow ≈ 4 SE
    assert np.mean(resid) == pytest.approx(math.radians(0.3), abs=4 * expected_std / math.sqrt(n))


def test_yaw_rate_noise_and_bias() -> None:
    p = VehicleParams()
    traj = constant_trajectory(10.0, math.radians(4.0))
    cfg = YawRateConfig(noise_std_radps=math.radians(1.0), bias_radps=math.radians(0.5))
    yr = simulate_yaw_rate(traj, p, cfg, np.random.default_rng(5))
    assert np.allclose(yr.true_radps, 10.0 * math.tan(math.radians(4.0)) / p.wheelbase_m)
    resid = yr.measured_radps - yr.true_radps
    n = len(resid)
    assert np.std(resid) == pytest.approx(math.radians(1.0), rel=0.05)  # 3001 samples, SE 1.3 %
    assert np.mean(resid) == pytest.approx(math.radians(0.5), abs=4 * math.radians(1.0) / math.sqrt(n))


# --- perception ------------------------------------------------------------------------------------------


def cone_field(spacing_m: float = 1.0, extent_m: float = 20.0) -> tuple[np.ndarray, list[str]]:
    g = np.arange(-extent_m, extent_m + 1e-9, spacing_m)
    xx, yy = np.meshgrid(g, g)
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    tags = ["blue" if y > 0 else "yellow" for y in xy[:, 1]]
    return xy, tags


def run_static_frames(cfg: PerceptionConfig, n_frames: int, seed: int):
    cones, tags = cone_field()
    rng = np.random.default_rng(seed)
    return cones, tags, [perceive(0.0, 0.0, 0.3, cones, tags, cfg, rng) for _ in range(n_frames)]


def test_perception_range_bearing_noise_matches_config() -> None:
    cfg = PerceptionConfig(false_positives_per_frame=0.0, p_tag_unknown=0.0, p_tag_swap=0.0, mount_x_m=0.8)
    cones, _, frames = run_static_frames(cfg, 80, seed=6)
    c, s = math.cos(0.3), math.sin(0.3)
    dr, db = [], []
    for xy, _, truth in frames:
        true_v = np.column_stack([c * cones[truth, 0] + s * cones[truth, 1],
                                  -s * cones[truth, 0] + c * cones[truth, 1]])
        true_v[:, 0] -= cfg.mount_x_m
        meas = xy.copy()
        meas[:, 0] -= cfg.mount_x_m
        dr.append(np.hypot(*meas.T) - np.hypot(*true_v.T))
        db.append(np.angle(np.exp(1j * (np.arctan2(meas[:, 1], meas[:, 0]) - np.arctan2(true_v[:, 1], true_v[:, 0])))))
    dr_all, db_all = np.concatenate(dr), np.concatenate(db)
    assert len(dr_all) > 10_000  # ≈ 155 detections a frame: SE of a std ≈ 0.7 %; allow 5 %
    assert np.std(dr_all) == pytest.approx(cfg.sigma_range_m, rel=0.05)
    assert np.std(db_all) == pytest.approx(cfg.sigma_bearing_rad, rel=0.05)
    assert abs(np.mean(dr_all)) < 4 * cfg.sigma_range_m / math.sqrt(len(dr_all))


def test_perception_respects_fov_and_range_and_detection_falls_with_range() -> None:
    cfg = PerceptionConfig(false_positives_per_frame=0.0, sigma_range_m=0.0, sigma_bearing_rad=0.0)
    cones, _, frames = run_static_frames(cfg, 300, seed=7)
    c, s = math.cos(0.3), math.sin(0.3)
    v = np.column_stack([c * cones[:, 0] + s * cones[:, 1], -s * cones[:, 0] + c * cones[:, 1]])
    rng_m, bearing = np.hypot(*v.T), np.arctan2(v[:, 1], v[:, 0])
    in_view = (rng_m >= cfg.range_min_m) & (rng_m <= cfg.range_max_m) & (np.abs(bearing) <= cfg.fov_rad / 2)
    hits = np.zeros(len(cones))
    for _, _, truth in frames:
        assert np.all(in_view[truth])  # nothing outside the FOV or range limits is ever seen
        hits[truth] += 1
    rate = hits / len(frames)
    for lo, hi in [(1.0, 5.0), (5.0, 8.0), (8.0, 11.0), (11.0, 13.0), (13.0, 15.0)]:
        sel = in_view & (rng_m >= lo) & (rng_m < hi)
        p_expected = float(np.mean(cfg.p_detect(rng_m[sel])))
        n_trials = int(sel.sum()) * len(frames)
        se = math.sqrt(p_expected * (1 - p_expected) / n_trials)
        assert abs(float(np.mean(rate[sel])) - p_expected) < 5 * se + 1e-3, (lo, hi)
    near = in_view & (rng_m < 5.0)
    far = in_view & (rng_m > 13.0)
    assert rate[near].mean() > rate[far].mean() + 0.3


def test_false_positive_rate_and_placement() -> None:
    cfg = PerceptionConfig(false_positives_per_frame=1.5)
    rng = np.random.default_rng(8)
    counts: list[int] = []
    radii: list[float] = []
    bearings: list[float] = []
    for _ in range(4000):
        xy, tags, truth = perceive(0.0, 0.0, 0.0, np.zeros((0, 2)), [], cfg, rng)
        assert np.all(truth == -1)
        assert set(tags) <= set(cfg.false_positive_tags)
        counts.append(len(truth))
        radii.extend(np.hypot(*xy.T))
        bearings.extend(np.arctan2(xy[:, 1], xy[:, 0]))
    counts_a = np.asarray(counts)
    # Poisson: mean = variance = λ; 4000 frames give SE sqrt(λ/4000) ≈ 0.019 on the mean; allow 4 SE
    assert counts_a.mean() == pytest.approx(1.5, abs=4 * math.sqrt(1.5 / 4000))
    assert counts_a.var() == pytest.approx(1.5, rel=0.1)
    r = np.asarray(radii)
    assert r.min() >= cfg.range_min_m and r.max() <= cfg.range_max_m
    assert np.max(np.abs(bearings)) <= cfg.fov_rad / 2
    # uniform over the annular sector's area: E[r²] = (r_min² + r_max²) / 2
    assert np.mean(r ** 2) == pytest.approx((cfg.range_min_m ** 2 + cfg.range_max_m ** 2) / 2, rel=0.03)


def test_colour_confusion_rates() -> None:
    cfg = PerceptionConfig(false_positives_per_frame=0.0, p_tag_unknown=0.1, p_tag_swap=0.05)
    cones, tags, frames = run_static_frames(cfg, 60, seed=9)
    n = unknown = swapped = 0
    for _, out_tags, truth in frames:
        for tag, i in zip(out_tags, truth):
            n += 1
            unknown += tag == "unknown"
            swapped += tag != "unknown" and tag != tags[i]
    for observed, p in [(unknown / n, 0.1), (swapped / n, 0.05)]:
        assert abs(observed - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_perception_latency_and_delivery_order() -> None:
    traj = constant_trajectory(5.0, 0.0, duration_s=20.0)
    cones, tags = cone_field(2.0)
    cfg = PerceptionConfig(rate_hz=20.0, latency_s=0.08, latency_jitter_std_s=0.01)
    frames = simulate_perception(traj, cones, tags, cfg, np.random.default_rng(10))
    stamps = np.array([f.stamp_us for f in frames])
    delivery = np.array([f.delivery_us for f in frames])
    assert np.all(np.diff(stamps) == 50_000)  # 20 Hz, stamped at capture
    assert np.all(np.diff(delivery) >= 0)  # one pipeline: delivered in capture order
    lat = (delivery - stamps) / 1e6
    assert np.mean(lat) == pytest.approx(0.08, abs=4 * 0.01 / math.sqrt(len(lat)) + 2e-4)


def test_different_seeds_give_different_noise_same_drive() -> None:
    trk = circle_track(15.0)
    a = simulate(trk, SimConfig(seed=1, laps=1))
    b = simulate(trk, SimConfig(seed=2, laps=1))
    assert np.array_equal(a.truth.x_m, b.truth.x_m)  # the drive does not depend on sensor noise
    assert a.wheel_speeds is not None and b.wheel_speeds is not None
    assert not np.array_equal(a.wheel_speeds.measured_radps, b.wheel_speeds.measured_radps)
    assert [f.tags for f in a.cone_frames] != [f.tags for f in b.cone_frames]


def test_drive_path_for_loops_runs_on_past_the_stop() -> None:
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    path: DrivePath = make_drive_path(np.column_stack([10 * np.cos(t), 10 * np.sin(t)]), closed=True, laps=3,
                                      run_out_m=5.0)
    assert path.stop_at_m == pytest.approx(3 * 2 * np.pi * 10 + 5.0, abs=0.5)
    assert path.length_m > path.stop_at_m + 10.0
