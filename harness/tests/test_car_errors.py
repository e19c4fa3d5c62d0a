"""Randomised car errors (harness/car_errors.py): the draws follow their documented distributions, the
simulator applies each one where it belongs (drive, gyro, wheels, steering, perception), meta.json
records them without leaking them into "vehicle", cones_truth.jsonl pairs with cones.jsonl, and with the
feature off nothing moves by a single byte.

Statistical tolerances as in test_sim.py: a standard deviation from N samples has relative standard
error ≈ 1/sqrt(2N), a proportion p from n trials sqrt(p(1-p)/n); each bound says how many it allows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.car_errors import CarErrorRanges, CarErrors, apply_car_errors, deg_per_g_to_rad_per_mps2, draw_car_errors
from harness.record import (
    CONES_JSONL,
    CONES_TRUTH_JSONL,
    load_cones_jsonl,
    load_cones_truth,
    load_run,
    load_track_file,
    main,
    write_run,
)
from harness.sensors import SensorsConfig, bias_walk_radps
from harness.sim import SimConfig, SimResult, randomised_config, simulate
from harness.track import Track
from harness.vehicle import VehicleParams

REPO = Path(__file__).resolve().parents[2]
ACCEL_TRACK = REPO / "tracks" / "acceleration.csv"
SKIDPAD_TRACK = REPO / "tracks" / "skidpad.csv"
DEG = math.radians(1.0)
N_DRAWS = 500


@pytest.fixture(scope="module")
def accel_track() -> Track:
    return load_track_file(ACCEL_TRACK)


@pytest.fixture(scope="module")
def draws() -> list[CarErrors]:
    """One car per seed 0..499, as `--randomise` draws them."""
    out = []
    for seed in range(N_DRAWS):
        errors = randomised_config(seed).car_errors
        assert errors is not None
        out.append(errors)
    return out


def with_errors(seed: int, **changes: Any) -> SimConfig:
    """The car drawn for `seed`, with some values set (so a test does not depend on a lucky draw)."""
    cfg = randomised_config(seed)
    assert cfg.car_errors is not None
    return dataclasses.replace(cfg, car_errors=dataclasses.replace(cfg.car_errors, **changes))


# --- the draws -----------------------------------------------------------------------------------------------


def test_same_seed_same_car_other_seed_another() -> None:
    assert randomised_config(5).car_errors == randomised_config(5).car_errors
    assert randomised_config(5).car_errors != randomised_config(6).car_errors
    assert draw_car_errors(np.random.default_rng(3)) == draw_car_errors(np.random.default_rng(3))


def test_simulate_randomise_draws_the_car_of_randomised_config(accel_track) -> None:
    res = simulate(accel_track, SimConfig(seed=9, randomise=True, max_duration_s=None))
    assert res.car_errors == randomised_config(9).car_errors and res.true_car == res.car_errors
    assert res.config.vehicle == VehicleParams()  # the config keeps the nominal car


def test_draws_follow_their_distributions(draws) -> None:
    r = CarErrorRanges()
    steer = np.array([d.steer_offset_rad for d in draws])
    assert np.max(np.abs(steer)) <= math.radians(1.0)
    # N(0, 0.3°) clipped at 3.3σ: the clip removes < 0.1 % of the mass; SE of the std ≈ 3.2 %, allow 4 SE
    assert np.std(steer) == pytest.approx(math.radians(0.3), rel=0.13)
    radius = np.array([d.wheel_radius_error_frac for d in draws])
    assert np.max(np.abs(radius)) <= 0.03 and np.std(radius) == pytest.approx(0.01, rel=0.13)
    spread = np.array([d.wheel_radius_spread_frac for d in draws]).ravel()  # 2000 values: SE 1.6 %
    assert np.max(np.abs(spread)) <= r.wheel_radius_spread_max_frac
    assert np.std(spread) == pytest.approx(0.002, rel=0.07)
    k = np.array([d.understeer_rad_per_mps2 for d in draws])
    assert np.min(k) >= deg_per_g_to_rad_per_mps2(-0.5) and np.max(k) <= deg_per_g_to_rad_per_mps2(2.5)
    oversteer = float(np.mean(k < 0))  # 15 %: SE 1.6 %, allow 4 SE
    assert oversteer == pytest.approx(0.15, abs=4 * math.sqrt(0.15 * 0.85 / N_DRAWS))
    assert np.max(k) > deg_per_g_to_rad_per_mps2(2.3)  # the understeer range is used to its top
    standstill = np.array([d.standstill_s for d in draws])
    assert float(np.mean(standstill == 0.0)) == pytest.approx(0.25, abs=4 * math.sqrt(0.25 * 0.75 / N_DRAWS))
    assert np.min(standstill) >= 0.0 and np.max(standstill) <= 3.0 and np.max(standstill) > 2.8
    bias = np.array([d.gyro_bias_radps for d in draws])
    assert np.std(bias) == pytest.approx(math.radians(0.2), rel=0.13)
    for name, lo, hi in [("slip_per_mps2", 0.002, 0.008),
                         ("gyro_noise_std_radps", math.radians(0.2), math.radians(0.4)),
                         ("perception_rate_hz", 10.0, 15.0),
                         ("perception_fov_rad", math.radians(110.0), math.radians(130.0)),
                         ("perception_range_max_m", 10.0, 15.0), ("perception_latency_s", 0.0, 0.08)]:
        v = np.array([getattr(d, name) for d in draws])
        # uniform: within the bounds, and spread over them (a 500-draw min/max sits within 1 % of the ends)
        assert np.min(v) >= lo and np.max(v) <= hi, name
        assert np.min(v) < lo + 0.02 * (hi - lo) and np.max(v) > hi - 0.02 * (hi - lo), name
    assert all(d.gyro_bias_walk_radps_per_sqrt_s == math.radians(0.005) for d in draws)


def test_apply_car_errors_leaves_the_nominal_configs_alone() -> None:
    vehicle, sensors = VehicleParams(), SensorsConfig()
    errors = draw_car_errors(np.random.default_rng(1))
    true_vehicle, true_sensors = apply_car_errors(vehicle, sensors, errors)
    assert vehicle == VehicleParams() and sensors == SensorsConfig()
    assert true_vehicle.understeer_rad_per_mps2 == errors.understeer_rad_per_mps2
    assert true_vehicle.wheel_radius_m == vehicle.wheel_radius_m  # true radii go to the wheel model only
    assert true_sensors.steer.bias_rad == errors.steer_offset_rad
    assert true_sensors.perception.range_max_m == errors.perception_range_max_m
    # detection still falls with range, to p_detect_far at the drawn maximum range
    p = true_sensors.perception
    assert p.p_detect(np.array([p.range_max_m]))[0] == pytest.approx(p.p_detect_far)


# --- the car the sensors see ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def accel_run(accel_track) -> SimResult:
    """A randomised straight: 2 s standstill, a 2.5 % larger rolling radius."""
    return simulate(accel_track, with_errors(21, standstill_s=2.0, wheel_radius_error_frac=0.025))


def test_gyro_reads_true_yaw_rate_plus_the_drawn_bias(accel_run) -> None:
    ce, yaw = accel_run.car_errors, accel_run.yaw_rate
    assert ce is not None and yaw is not None
    tj = accel_run.trajectory
    assert yaw.bias_radps[0] == ce.gyro_bias_radps
    start = yaw.t_us < tj.t_us[0] + 2_000_000  # at rest (the drawn standstill): the gyro reads its bias
    assert np.all(tj.v_mps[tj.t_us <= tj.t_us[0] + 2_000_000] == 0.0) and tj.v_mps[2001] > 0.0
    resid = yaw.measured_radps[start] - yaw.true_radps[start]
    n = int(start.sum())
    walk_2s = ce.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(2.0)
    assert np.mean(resid) == pytest.approx(ce.gyro_bias_radps, abs=4 * ce.gyro_noise_std_radps / math.sqrt(n)
                                           + 3 * walk_2s)
    # over the whole run: residual = bias(t) + white noise of the drawn σ
    noise = yaw.measured_radps - yaw.true_radps - yaw.bias_radps
    assert abs(np.mean(noise)) < 4 * ce.gyro_noise_std_radps / math.sqrt(len(noise))
    assert np.std(noise) == pytest.approx(ce.gyro_noise_std_radps, rel=0.1)  # ≈ 1200 samples: SE 2 %
    # and the bias random-walks: increments of σ walk·√(10 ms) (≈ 1200 of them: SE 2 %, allow 10 %)
    assert np.std(np.diff(yaw.bias_radps)) == pytest.approx(ce.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(0.01),
                                                            rel=0.1)


def test_bias_walk_drifts_by_sigma_sqrt_t() -> None:
    t_us = np.arange(0, 20_000_001, 10_000, dtype=np.int64)
    sigma = math.radians(0.005)
    ends = np.array([bias_walk_radps(t_us, sigma, np.random.default_rng(s))[-1] for s in range(400)])
    # after 20 s the walk has spread to σ √20 (400 runs: SE of the std 3.5 %, allow 4 SE)
    assert np.std(ends) == pytest.approx(sigma * math.sqrt(20.0), rel=0.14)
    assert not np.any(bias_walk_radps(t_us, 0.0, np.random.default_rng(0)))


def test_wheel_speeds_see_the_true_radius_and_the_drawn_slip(accel_run) -> None:
    ce, ws = accel_run.car_errors, accel_run.wheel_speeds
    assert ce is not None and ws is not None
    st = accel_run.trajectory.interp(ws.t_us)
    nominal_m = accel_run.config.vehicle.wheel_radius_m
    scale = np.array(ce.wheel_radius_scale())
    cruise = (st["v_mps"] > 5.0) & (np.abs(st["accel_mps2"]) < 0.01)
    assert cruise.sum() > 200
    # what a node with the nominal radius takes for each wheel's speed, over the true ground speed
    ratio = ws.measured_radps[cruise] * nominal_m / st["v_mps"][cruise, None]
    # per sample: 1 rpm rounding (0.27 % at 10 m/s) and 0.13 % noise; the mean of > 200 is within 0.05 %
    assert np.allclose(np.mean(ratio, axis=0), 1.0 / scale, atol=5e-4)
    assert np.mean(ratio) == pytest.approx(1.0 / (1.0 + ce.wheel_radius_error_frac), abs=0.003)  # ± the spread
    launch = (st["v_mps"] > 2.0) & (st["accel_mps2"] > 3.9)  # 4 m/s² off the line: the drawn slip on all four
    ratio_launch = ws.measured_radps[launch] * nominal_m / st["v_mps"][launch, None]
    expected = (1.0 + ce.slip_per_mps2 * st["accel_mps2"][launch, None]) / scale
    assert np.mean(ratio_launch / expected) == pytest.approx(1.0, abs=1e-3)


def test_standstill_zero_moves_from_the_first_sample(accel_track) -> None:
    res = simulate(accel_track, with_errors(4, standstill_s=0.0))
    tj = res.trajectory
    assert tj.v_mps[0] == 0.0 and tj.v_mps[1] > 0.0
    assert res.stats["distance_m"] == pytest.approx(res.stats["path_length_m"], abs=1.0)


@pytest.fixture(scope="module")
def corner_run() -> SimResult:
    """The skidpad with a strongly understeering car (2.5 deg/g) and a +0.5° steering offset."""
    return simulate(load_track_file(SKIDPAD_TRACK),
                    with_errors(8, understeer_rad_per_mps2=deg_per_g_to_rad_per_mps2(2.5),
                                steer_offset_rad=math.radians(0.5)))


def test_understeer_lowers_the_yaw_rate_below_the_kinematic_one(corner_run) -> None:
    ce, yaw, steer = corner_run.car_errors, corner_run.yaw_rate, corner_run.steer
    assert ce is not None and yaw is not None and steer is not None
    wheelbase_m = corner_run.config.vehicle.wheelbase_m
    st = corner_run.trajectory.interp(yaw.t_us)
    steer_meas = np.interp(yaw.t_us.astype(float), steer.t_us.astype(float), steer.measured_rad)
    corner = (st["v_mps"] > 6.0) & (np.abs(st["steer_rad"]) > math.radians(6.0))
    assert corner.sum() > 500
    v = st["v_mps"][corner]
    kinematic = v * np.tan(steer_meas[corner] - ce.steer_offset_rad) / wheelbase_m
    expected = wheelbase_m / (wheelbase_m + ce.understeer_rad_per_mps2 * v ** 2)  # ≈ 0.83 at 8.5 m/s
    assert np.mean(expected) < 0.88
    # steer noise 0.1° on ~11° (1 % a sample) averages out over > 500 samples; allow 0.5 %
    assert np.mean(yaw.true_radps[corner] / kinematic) == pytest.approx(np.mean(expected), rel=0.005)


def test_recorded_yaw_rate_is_the_heading_change(corner_run) -> None:
    tj = corner_run.trajectory
    assert tj.yaw_rate_radps is not None
    dt_s = np.diff(tj.t_us) / 1e6
    d_yaw = np.diff(tj.yaw_rad) / dt_s  # each step's yaw rate: its end steer, its mean speed
    # the recorded rate at the step's end (its end speed) differs by at most ½ Δv tan δ / L ≈ 4e-4 rad/s
    assert np.max(np.abs(d_yaw - tj.yaw_rate_radps[1:])) < 1e-3
    moving = tj.v_mps[1:] > 5.0
    assert np.mean(np.abs(d_yaw - tj.yaw_rate_radps[1:])[moving]) < 1e-5


def test_steering_sensor_reads_the_offset(corner_run) -> None:
    ce, steer = corner_run.car_errors, corner_run.steer
    assert ce is not None and steer is not None
    err = steer.measured_rad - steer.true_rad
    sigma = math.sqrt(math.radians(0.1) ** 2 + math.radians(0.1) ** 2 / 12)  # noise and 0.1° rounding
    assert np.mean(err) == pytest.approx(math.radians(0.5), abs=4 * sigma / math.sqrt(len(err)))


def test_perception_runs_at_the_drawn_rate_and_latency(corner_run) -> None:
    ce = corner_run.car_errors
    assert ce is not None
    stamps = np.array([f.stamp_us for f in corner_run.cone_frames])
    assert np.all(np.diff(stamps) == round(1e6 / ce.perception_rate_hz))
    lat_s = np.array([f.delivery_us - f.stamp_us for f in corner_run.cone_frames]) / 1e6
    assert np.median(lat_s) == pytest.approx(ce.perception_latency_s, abs=0.002)


# --- the run directory ---------------------------------------------------------------------------------------


def test_meta_records_the_calibration_and_keeps_the_nominal_vehicle(tmp_path, accel_run) -> None:
    out = write_run(accel_run, tmp_path / "r")
    meta = json.loads((out / "meta.json").read_text())
    ce = accel_run.car_errors
    assert ce is not None and meta["randomised"] is True
    nominal = VehicleParams()
    assert meta["vehicle"]["wheel_radius_m"] == nominal.wheel_radius_m
    assert meta["vehicle"]["wheelbase_m"] == nominal.wheelbase_m
    assert meta["vehicle"]["track_width_m"] == nominal.track_width_m
    assert "car_errors" not in meta["config"]  # the true values only under "calibration"
    cal = meta["calibration"]
    for f in dataclasses.fields(CarErrors):
        value = getattr(ce, f.name)
        assert cal[f.name] == (list(value) if isinstance(value, tuple) else value), f.name
    assert cal["wheel_radius_true_m"] == pytest.approx(list(ce.wheel_radius_true_m(nominal.wheel_radius_m)))
    assert cal["wheel_radius_nominal_m"] == nominal.wheel_radius_m
    assert cal["gyro_bias_end_radps"] == accel_run.yaw_rate.bias_radps[-1]
    plain = json.loads((write_run(simulate(load_track_file(ACCEL_TRACK), SimConfig(seed=1)), tmp_path / "p")
                        / "meta.json").read_text())
    assert plain["randomised"] is False and plain["calibration"]["standstill_s"] == 1.0
    assert plain["calibration"]["wheel_radius_true_m"] == [nominal.wheel_radius_m] * 4


def test_cones_truth_pairs_with_cones_jsonl(tmp_path, accel_run) -> None:
    out = write_run(accel_run, tmp_path / "r")
    cones_lines = (out / CONES_JSONL).read_text().splitlines()
    truth_lines = (out / CONES_TRUTH_JSONL).read_text().splitlines()
    assert len(cones_lines) == len(truth_lines) == len(accel_run.cone_frames)
    tags = accel_run.track.tags
    same_tag = total = 0
    for c_line, t_line, frame in zip(cones_lines, truth_lines, accel_run.cone_frames):
        c, t = json.loads(c_line), json.loads(t_line)
        assert set(t) == {"t", "truth"} and c_line[:c_line.index(",")] == t_line[:t_line.index(",")]  # same t
        assert len(t["truth"]) == len(c["cones"]) and t["truth"] == frame.truth_index.tolist()
        assert all(-1 <= i < len(tags) for i in t["truth"])
        for cone, i in zip(c["cones"], t["truth"]):
            if i >= 0:
                total += 1
                same_tag += cone["tag"] == tags[i]
    assert same_tag / total > 0.85  # the tag agrees but for the 5 % unknown and 2 % swapped
    loaded = load_cones_truth(out / CONES_TRUTH_JSONL)
    frames = load_cones_jsonl(out / CONES_JSONL)
    assert [f.stamp_us for f in loaded] == [f.stamp_us for f in frames]
    assert all(len(a.truth_index) == len(b.tags) for a, b in zip(loaded, frames))
    run = load_run(out)
    assert run.cones_truth is not None and len(run.cones_truth) == len(run.cone_frames)


def test_cli_randomise(tmp_path) -> None:
    out = tmp_path / "cli"
    assert main(["--track", str(ACCEL_TRACK), "--seed", "3", "--out", str(out), "--randomise",
                 "--perception-hz", "12"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    drawn = randomised_config(3).car_errors
    assert drawn is not None and meta["randomised"] is True
    assert meta["calibration"]["steer_offset_rad"] == drawn.steer_offset_rad
    assert meta["calibration"]["perception_rate_hz"] == 12.0  # an explicit flag wins over the draw
    assert meta["vehicle"]["wheel_radius_m"] == VehicleParams().wheel_radius_m


# --- off by default ------------------------------------------------------------------------------------------

# sha256 of can.log, cones.jsonl and truth.csv of
#   python -m harness record --track tracks/acceleration.csv --seed 1 --out /tmp/before
# made with the code as it was BEFORE car errors existed (commit 0d8798c). The feature off must keep
# those bytes; if an intended change to the simulator moves them, recompute and say so in the change.
BEFORE_CAR_ERRORS_SHA256 = {
    "can.log": "0557891e904ce517b241aa2d3b8d5b10a6f073c44fc140979cc702b259e19192",
    "cones.jsonl": "c0c7ead26d8655ca89a0e73cff8fa08d9970226908034c03e35c3c1abfe2a6d4",
    "truth.csv": "e6d672e67fd237b355e4aad97b846b0d0efa95ab1c35bf36a72cd93e774c556d",
}


@pytest.mark.floatsens
def test_feature_off_leaves_the_outputs_byte_identical(tmp_path) -> None:
    out = tmp_path / "off"
    assert main(["--track", str(ACCEL_TRACK), "--seed", "1", "--out", str(out)]) == 0
    for name, digest in BEFORE_CAR_ERRORS_SHA256.items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest, name
    meta = json.loads((out / "meta.json").read_text())
    assert meta["randomised"] is False and meta["config"]["randomise"] is False
