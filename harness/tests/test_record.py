"""Recorded run directories (docs/formats.md) and the CAN codec: written, read back, decoded, reproducible."""

from __future__ import annotations

import csv
import filecmp
import json
import math
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from harness import __version__
from harness.can_codec import (
    IMU_DBC_PATH,
    VCU_DBC_PATH,
    CanCodec,
    DynamicsSample,
    SteerSample,
    WheelSpeedsSample,
    load_dbc,
)
from harness.record import RUN_FILES, load_run, main, write_run
from harness.sim import SimConfig, SimResult, simulate
from harness.tests.test_sim import circle_track
from harness.track import load_eufs_csv, save_eufs_csv

RPM = 2 * math.pi / 60


@pytest.fixture(scope="module")
def track():
    return circle_track(15.0)


@pytest.fixture(scope="module")
def run_a(tmp_path_factory, track) -> tuple[SimResult, Path]:
    res = simulate(track, SimConfig(seed=11), np.random.default_rng(11))
    return res, write_run(res, tmp_path_factory.mktemp("run_a"))


# --- codec -------------------------------------------------------------------------------------------------


def test_dbc_copies_are_the_shared_originals() -> None:
    shared = Path("/work/shared/data/can")
    if not shared.exists():
        pytest.skip("shared data not mounted")
    assert VCU_DBC_PATH.read_bytes() == (shared / VCU_DBC_PATH.name).read_bytes()
    assert IMU_DBC_PATH.read_bytes() == (shared / IMU_DBC_PATH.name).read_bytes()


def test_codec_round_trip_and_ids() -> None:
    codec = CanCodec()
    assert (codec.speeds_id, codec.steer_id, codec.dynamics_id) == (0x525, 0x523, 0x501)
    assert codec.cycle_time_s("VCU2AI_Speeds") == 0.01 and codec.cycle_time_s("VCU2AI_Steer") == 0.01
    msg = codec.encode_speeds(1_702_570_000_123_456, 100 * RPM, 101 * RPM, 99 * RPM, 100.4 * RPM)
    assert msg.arbitration_id == 0x525 and len(msg.data) == 8 and msg.timestamp == pytest.approx(1702570000.123456)
    assert bytes(msg.data) == bytes.fromhex("6400650063006400")  # four uint16 LE rpm
    back = codec.decode(msg)
    assert isinstance(back, WheelSpeedsSample) and back.stamp_us == 1_702_570_000_123_456
    assert back.rr_radps == pytest.approx(100 * RPM)  # 1 rpm resolution
    steer = codec.decode(codec.encode_steer(0, math.radians(-12.34), angle_request_rad=math.radians(-12.0)))
    assert isinstance(steer, SteerSample)
    assert steer.angle_max_rad is not None and steer.angle_request_rad is not None
    assert math.degrees(steer.angle_rad) == pytest.approx(-12.3, abs=1e-9)
    assert math.degrees(steer.angle_max_rad) == pytest.approx(21.0)  # the DBC's bound
    assert math.degrees(steer.angle_request_rad) == pytest.approx(-12.0)
    dyn = codec.decode(codec.encode_dynamics(0, math.radians(33.3), 1.25, -3.5))
    assert isinstance(dyn, DynamicsSample)
    assert math.degrees(dyn.yaw_rate_radps) == pytest.approx(33.3, abs=0.0078125 / 2)
    assert dyn.accel_long_mps2 == pytest.approx(1.25, abs=0.002)
    assert dyn.accel_lat_mps2 == pytest.approx(-3.5, abs=0.002)
    assert codec.decode(can.Message(arbitration_id=0x123, data=b"\0", is_extended_id=False)) is None
    assert codec.clip_counts == {}


def test_codec_clips_and_counts_instead_of_wrapping() -> None:
    codec = CanCodec()
    steer = codec.decode(codec.encode_steer(0, math.radians(30.0)))
    assert isinstance(steer, SteerSample)
    assert math.degrees(steer.angle_rad) == pytest.approx(21.0)  # clipped to the DBC's max, not wrapped
    wheels = codec.decode(codec.encode_speeds(0, -5.0, 2000 * RPM, 10 * RPM, 10 * RPM))
    assert isinstance(wheels, WheelSpeedsSample)
    assert wheels.fl_radps == 0.0 and wheels.fr_radps == pytest.approx(1250 * RPM)
    dyn = codec.decode(codec.encode_dynamics(0, math.radians(-400.0)))
    assert isinstance(dyn, DynamicsSample)
    assert math.degrees(dyn.yaw_rate_radps) == pytest.approx(-256.0)
    assert codec.clip_counts == {"VCU2AI_Steer.ANGLE": 1, "VCU2AI_Steer.ANGLE_REQUEST": 1,
                                 "VCU2AI_Speeds.FL_WHEEL_SPEED": 1, "VCU2AI_Speeds.FR_WHEEL_SPEED": 1,
                                 "AI2LOG_Dynamics2.Yaw_rate_degps": 1}
    with pytest.raises(ValueError):
        codec.encode_steer(0, float("nan"))


def signals(db: cantools.database.can.Database, m: can.Message) -> dict[str, Any]:
    """One frame's signals, decoded with cantools straight from the DBC (not through CanCodec)."""
    d = db.decode_message(m.arbitration_id, bytes(m.data))
    assert isinstance(d, dict)
    return d


# --- the run directory ---------------------------------------------------------------------------------------


def test_run_directory_has_the_files(run_a) -> None:
    _, out = run_a
    for name in RUN_FILES:
        assert (out / name).is_file(), name


def test_can_log_decodes_with_cantools_to_the_values_sent(run_a) -> None:
    res, out = run_a
    lines = (out / "can.log").read_text().splitlines()
    assert lines[0].startswith("(1702570000.") and " vcan0 525#" in lines[0]
    vcu, imu = load_dbc(VCU_DBC_PATH), load_dbc(IMU_DBC_PATH)
    msgs = list(can.CanutilsLogReader(str(out / "can.log")))
    assert len(msgs) == len(res.can_frames)
    stamps = np.array([m.timestamp for m in msgs])
    assert np.all(np.diff(stamps) >= 0)
    speeds = [signals(vcu, m) for m in msgs if m.arbitration_id == 0x525]
    steers = [signals(vcu, m) for m in msgs if m.arbitration_id == 0x523]
    dyn = [signals(imu, m) for m in msgs if m.arbitration_id == 0x501]
    rpm = np.array([[d["FL_WHEEL_SPEED"], d["FR_WHEEL_SPEED"], d["RL_WHEEL_SPEED"], d["RR_WHEEL_SPEED"]]
                    for d in speeds])
    # within the DBC's quantisation: 1 rpm, 0.1 deg, 1/128 deg/s (half a step, plus float slack)
    assert np.max(np.abs(rpm * RPM - res.wheel_speeds.measured_radps)) <= 0.5 * RPM + 1e-9
    angle_deg = np.array([d["ANGLE"] for d in steers])
    assert np.max(np.abs(angle_deg - np.degrees(res.steer.measured_rad))) <= 0.05 + 1e-9
    yaw_dps = np.array([d["Yaw_rate_degps"] for d in dyn])
    assert np.max(np.abs(yaw_dps - np.degrees(res.yaw_rate.measured_radps))) <= 0.0078125 / 2 + 1e-9
    # and the stamps are the receive stamps, to the microsecond
    rx = np.sort(np.concatenate([res.wheel_speeds.rx_us, res.steer.rx_us, res.yaw_rate.rx_us]))
    assert np.array_equal(np.round(stamps * 1e6).astype(np.int64), rx)
    # the wheels were really turning: mean rear wheel speed ≈ the car's speed
    moving = rpm[:, 2] > 100
    assert np.mean(rpm[moving, 2:] * RPM * 0.253) == pytest.approx(
        np.mean(res.trajectory.v_mps[res.trajectory.v_mps > 100 * RPM * 0.253]), rel=0.05)


def test_cones_jsonl_parses_in_delivery_order(run_a) -> None:
    res, out = run_a
    lines = (out / "cones.jsonl").read_text().splitlines()
    assert len(lines) == len(res.cone_frames)
    prev_t = -math.inf
    for line, frame in zip(lines, res.cone_frames):
        obj = json.loads(line)
        assert set(obj) == {"t", "t_rx", "cones"}  # t_rx: delivery time, written by default
        assert obj["t"] == pytest.approx(frame.stamp_us / 1e6, abs=1e-6) and obj["t"] >= prev_t
        assert obj["t_rx"] == pytest.approx(frame.delivery_us / 1e6, abs=1e-6) and obj["t_rx"] >= obj["t"]
        prev_t = obj["t"]
        xy = np.array([[c["x"], c["y"]] for c in obj["cones"]]).reshape(-1, 2)
        assert np.allclose(xy, frame.xy_m, atol=5e-5)  # written to 0.1 mm
        assert [c["tag"] for c in obj["cones"]] == frame.tags


def test_truth_and_track_csv_parse(run_a, track) -> None:
    res, out = run_a
    with (out / "truth.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "x", "y", "yaw", "v", "steer"]
    data = np.array(rows[1:], dtype=float)
    assert len(data) == len(res.truth.t_us)
    assert np.allclose(np.diff(data[:, 0]), 0.01, atol=2e-6)  # 100 Hz
    assert np.allclose(data[:, 1], res.truth.x_m, atol=1e-6) and np.all(np.abs(data[:, 3]) <= math.pi + 1e-6)
    trk = load_eufs_csv(out / "track.csv")
    assert np.allclose(trk.cones_xy_m, track.cones_xy_m, atol=1e-4) and trk.tags == track.tags


def test_meta_json_carries_the_car_and_the_config(run_a) -> None:
    res, out = run_a
    meta = json.loads((out / "meta.json").read_text())
    assert meta["track"]["name"] == "circle_r15" and meta["seed"] == 11
    assert meta["harness_version"] == __version__
    assert meta["vehicle"]["wheel_radius_m"] == 0.253 and meta["vehicle"]["wheelbase_m"] == 1.53
    assert meta["vehicle"]["track_width_m"] == 1.201
    assert meta["noise"]["perception"]["sigma_range_m"] == 0.1
    assert meta["config"]["vehicle"]["max_lat_accel_mps2"] == 8.0
    assert meta["can"]["messages"]["yaw_rate"]["id"] == 0x501


def test_load_run_decodes_odometry(run_a) -> None:
    res, out = run_a
    run = load_run(out)
    assert np.allclose(run.wheel_radps, res.wheel_speeds.measured_radps, atol=1e-9)
    assert np.allclose(run.steer_rad, res.steer.measured_rad, atol=math.radians(0.05) + 1e-12)
    assert len(run.cone_frames) == len(res.cone_frames) and run.truth is not None and run.track is not None
    assert run.vehicle["wheelbase_m"] == 1.53 and run.unknown_can_frames == 0


def test_same_seed_gives_identical_files_and_another_seed_differs(tmp_path, track, run_a) -> None:
    _, out_a = run_a
    out_b = write_run(simulate(track, SimConfig(seed=11), np.random.default_rng(11)), tmp_path / "b")
    for name in RUN_FILES:
        assert filecmp.cmp(out_a / name, out_b / name, shallow=False), name
    out_c = write_run(simulate(track, SimConfig(seed=12), np.random.default_rng(12)), tmp_path / "c")
    assert not filecmp.cmp(out_a / "can.log", out_c / "can.log", shallow=False)
    assert not filecmp.cmp(out_a / "cones.jsonl", out_c / "cones.jsonl", shallow=False)
    assert filecmp.cmp(out_a / "truth.csv", out_c / "truth.csv", shallow=False)  # same drive, other noise


def test_cli_writes_a_run(tmp_path, track) -> None:
    save_eufs_csv(track, tmp_path / "circle.csv")  # also writes circle.line.csv, the driving line
    out = tmp_path / "runs" / "circle_s5"
    assert main(["--track", str(tmp_path / "circle.csv"), "--seed", "5", "--out", str(out),
                 "--perception-hz", "12", "--no-yaw-rate"]) == 0
    run = load_run(out)
    assert run.meta["seed"] == 5 and run.meta["config"]["sensors"]["perception"]["rate_hz"] == 12.0
    assert len(run.yaw_rate_radps) == 0 and len(run.wheel_radps) > 100
    stamps = np.array([f.stamp_us for f in run.cone_frames])
    assert np.all(np.diff(stamps) == round(1e6 / 12))
