"""harness/drift.py on synthetic pose series whose drift is known in closed form: a heading-rate bias,
a distance scale error, a rigid offset, no error; the before/after split; the first-lap end error;
the dead-reckoning copy of a run directory."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from harness import detmath as dm
from harness import drift
from harness.evaluate import PoseSeries, wrap_angle_rad

SPEED_MPS = 10.0
RATE_HZ = 100.0


def straight(length_m: float, standstill_s: float = 0.0) -> PoseSeries:
    """Along +x at SPEED_MPS, sampled at RATE_HZ, after an optional standstill."""
    n_still = int(round(standstill_s * RATE_HZ))
    n_move = int(round(length_m / SPEED_MPS * RATE_HZ)) + 1
    x = np.concatenate([np.zeros(n_still), np.arange(n_move) * (SPEED_MPS / RATE_HZ)])
    t = 1000.0 + np.arange(len(x)) / RATE_HZ
    return PoseSeries(t, np.column_stack([x, np.zeros_like(x)]), np.zeros_like(x))


def circle(radius_m: float, laps: float) -> PoseSeries:
    """Counter-clockwise from (0, -r) heading +x."""
    n = int(round(2.0 * math.pi * radius_m * laps / SPEED_MPS * RATE_HZ)) + 1
    t = 1000.0 + np.arange(n) / RATE_HZ
    a = (t - t[0]) * SPEED_MPS / radius_m
    xy = np.column_stack([radius_m * dm.sin(a), -radius_m * dm.cos(a)])
    return PoseSeries(t, xy, wrap_angle_rad(a))


def integrate(truth: PoseSeries, yaw_rate_bias_radps: float = 0.0, scale: float = 1.0,
              bias_until_m: float = math.inf) -> PoseSeries:
    """Dead reckoning of ``truth``'s own motion with a heading-rate bias (up to ``bias_until_m`` of path)
    and a distance scale: what a car with a biased gyro and a wrong wheel radius would estimate."""
    d = np.diff(truth.xy_m, axis=0)
    step = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    s = np.concatenate([[0.0], np.cumsum(step)])
    dt = np.diff(truth.t_s)
    biased = np.where(s[:-1] < bias_until_m, yaw_rate_bias_radps * dt, 0.0)
    yaw = np.unwrap(truth.yaw_rad) + np.concatenate([[0.0], np.cumsum(biased)])
    err = yaw[:-1] - np.unwrap(truth.yaw_rad)[:-1]  # the estimate's heading error rotates each true step
    c, si = dm.cos(err), dm.sin(err)
    dx = scale * (c * d[:, 0] - si * d[:, 1])
    dy = scale * (si * d[:, 0] + c * d[:, 1])
    xy = truth.xy_m[0] + np.vstack([[0.0, 0.0], np.column_stack([np.cumsum(dx), np.cumsum(dy)])])
    return PoseSeries(truth.t_s.copy(), xy, wrap_angle_rad(yaw))


def test_zero_error_gives_zero() -> None:
    truth = circle(30.0, 3.0)
    rpe = drift.relative_pose_error(truth, truth)
    assert rpe.before.n_segments == 15 and rpe.after.n_segments > 20
    for st in (rpe.before, rpe.after):
        assert st.trans_max_pct == pytest.approx(0.0, abs=1e-9)
        assert st.yaw_max_deg_per_100m == pytest.approx(0.0, abs=1e-9)


def test_rigid_offset_costs_nothing_relative_but_shows_at_the_lap_end() -> None:
    truth = circle(30.0, 2.2)
    th = 0.3
    c, s = dm.cos(th), dm.sin(th)
    xy = truth.xy_m @ np.array([[c, s], [-s, c]]) + np.array([2.0, -1.0])
    moved = PoseSeries(truth.t_s, xy, wrap_angle_rad(truth.yaw_rad + th))
    rpe = drift.relative_pose_error(moved, truth)
    assert rpe.after.trans_max_pct == pytest.approx(0.0, abs=1e-9)
    assert rpe.after.yaw_max_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    lap = drift.first_lap_end_error(moved, truth, 2.0 * math.pi * 30.0, closed=True)
    assert lap.available and lap.error_m > 1.0


def test_heading_rate_bias_gives_its_deg_per_100m() -> None:
    """A bias b [rad/s] at speed v turns the estimate by b * 100 / v rad per 100 m, on any segment; on a
    straight the position then bends away by b D^2 / (2 v) over D metres."""
    bias = math.radians(0.05)  # 0.05 deg/s
    truth = straight(1000.0)
    est = integrate(truth, yaw_rate_bias_radps=bias)
    rpe = drift.relative_pose_error(est, truth)
    expect_deg = math.degrees(bias * 100.0 / SPEED_MPS)  # 0.5 deg/100 m
    assert rpe.after.yaw_median_deg_per_100m == pytest.approx(expect_deg, rel=1e-3)
    assert rpe.before.yaw_max_deg_per_100m == pytest.approx(expect_deg, rel=1e-3)
    expect_pct = bias * 100.0 / (2.0 * SPEED_MPS) * 100.0  # lateral b D^2/(2v) over D = 100 m
    assert rpe.after.trans_median_pct == pytest.approx(expect_pct, rel=1e-2)


def test_heading_rate_bias_on_a_circle() -> None:
    bias = math.radians(0.1)
    truth = circle(25.0, 4.0)
    rpe = drift.relative_pose_error(integrate(truth, yaw_rate_bias_radps=bias), truth)
    assert rpe.after.yaw_median_deg_per_100m == pytest.approx(math.degrees(bias * 100.0 / SPEED_MPS), rel=1e-3)


def test_one_percent_scale_gives_one_percent() -> None:
    truth = straight(600.0)
    rpe = drift.relative_pose_error(integrate(truth, scale=1.01), truth)
    for st in (rpe.before, rpe.after):
        assert st.trans_median_pct == pytest.approx(1.0, rel=1e-6)
        assert st.trans_max_pct == pytest.approx(1.0, rel=1e-6)
        assert st.yaw_max_deg_per_100m == pytest.approx(0.0, abs=1e-9)


def test_segments_every_step_and_the_convergence_split() -> None:
    truth = straight(1000.0)
    est = integrate(truth, yaw_rate_bias_radps=math.radians(0.05), bias_until_m=150.0)
    rpe = drift.relative_pose_error(est, truth)
    assert (rpe.before.n_segments, rpe.after.n_segments) == (15, 76)  # starts 0..140 and 150..900
    assert rpe.before.yaw_median_deg_per_100m > 0.1
    assert rpe.after.yaw_max_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    later = drift.relative_pose_error(est, truth, drift.DriftParams(converged_m=300.0))
    assert (later.before.n_segments, later.after.n_segments) == (30, 61)
    short = drift.relative_pose_error(est, truth, drift.DriftParams(segment_m=50.0, step_m=25.0))
    assert short.before.n_segments + short.after.n_segments == 39


def test_standstill_does_not_count_as_distance() -> None:
    truth = straight(300.0, standstill_s=2.0)
    cum = drift.true_distance_m(truth)
    t = drift.time_at_distance_s(truth.t_s, cum, np.array([0.0, 10.0]))
    assert t[0] == truth.t_s[0]
    assert t[1] == pytest.approx(truth.t_s[0] + 3.0, abs=1e-9)  # 2 s still, then 10 m at 10 m/s
    rpe = drift.relative_pose_error(truth, truth)
    assert rpe.before.n_segments + rpe.after.n_segments == 21


def test_short_series_has_no_segments() -> None:
    truth = straight(90.0)
    rpe = drift.relative_pose_error(truth, truth)
    assert rpe.before.n_segments == 0 and math.isnan(rpe.before.trans_median_pct)


def test_first_lap_end_error_closed_and_open() -> None:
    r = 30.0
    truth = circle(r, 2.5)
    lap_m = 2.0 * math.pi * r
    est = PoseSeries(truth.t_s, truth.xy_m + np.array([0.3, 0.4]), truth.yaw_rad)
    lap = drift.first_lap_end_error(est, truth, lap_m, closed=True)
    assert lap.available
    assert lap.error_m == pytest.approx(0.5, abs=1e-9)
    assert lap.error_pct == pytest.approx(0.5 / lap_m * 100.0, rel=1e-9)
    assert lap.t_s == pytest.approx(truth.t_s[0] + lap_m / SPEED_MPS, abs=0.011)
    line = straight(200.0)
    est_open = PoseSeries(line.t_s, line.xy_m + np.array([0.0, 1.0]) * (line.xy_m[:, :1] / 200.0), line.yaw_rad)
    lap_open = drift.first_lap_end_error(est_open, line, 200.0, closed=False)
    assert lap_open.error_m == pytest.approx(1.0, abs=1e-9) and lap_open.error_pct == pytest.approx(0.5)
    short = drift.first_lap_end_error(truth, truth, 10.0 * lap_m, closed=True)
    assert not short.available and "lap" in short.reason


def test_lap_length_from_meta() -> None:
    meta = {"stats": {"path_length_m": 610.0}, "track": {"closed": True, "laps": 2}, "config": {"run_out_m": 10.0}}
    assert drift.lap_length_from_meta(meta) == (300.0, True)
    meta_open = {"stats": {"path_length_m": 75.0}, "track": {"closed": False, "laps": 1}, "config": {"run_out_m": 10.0}}
    assert drift.lap_length_from_meta(meta_open) == (75.0, False)
    with pytest.raises(drift.DriftError):
        drift.lap_length_from_meta({"track": {}})


def test_dead_reckoning_copy(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    lines = ['{"t": 1702570000.000000, "t_rx": 1702570000.043126, "cones": [{"x": 1.2419, "y": 1.5348, '
             '"tag": "blue"}]}\n', '{"t": 1702570000.086747, "cones": []}\n', "not json\n", "\n"]
    (run / "cones.jsonl").write_text("".join(lines))
    (run / "cones_truth.jsonl").write_text('{"t": 1702570000.000000, "truth": [3]}\n')
    for name in ("can.log", "truth.csv", "track.csv", "meta.json"):
        (run / name).write_text(name + "\n")
    dr = drift.write_dead_reckoning_run(run, tmp_path / "dr")
    assert (dr / "cones.jsonl").read_text().splitlines() == [
        '{"t": 1702570000.000000, "t_rx": 1702570000.043126, "cones": []}', '{"t": 1702570000.086747, "cones": []}']
    assert not (dr / "cones_truth.jsonl").exists()
    for name in ("can.log", "truth.csv", "track.csv", "meta.json"):
        assert (dr / name).read_text() == name + "\n"
    assert all(json.loads(x)["cones"] == [] for x in (dr / "cones.jsonl").read_text().splitlines())


def test_drift_figures_for_run_from_files(tmp_path: Path) -> None:
    truth = circle(30.0, 2.1)
    est = integrate(truth, yaw_rate_bias_radps=math.radians(0.05))
    run, out = tmp_path / "run", tmp_path / "out"
    run.mkdir()
    out.mkdir()
    with (run / "truth.csv").open("w") as f:
        f.write("t,x,y,yaw,v,steer\n")
        for k in range(len(truth)):
            f.write(f"{truth.t_s[k]:.6f},{truth.xy_m[k, 0]!r},{truth.xy_m[k, 1]!r},{truth.yaw_rad[k]!r},10,0\n")
    with (out / "poses.csv").open("w") as f:
        f.write("t,x,y,yaw\n")
        for k in range(0, len(est), 7):  # a pose per "frame", not per truth sample
            f.write(f"{est.t_s[k]:.6f},{est.xy_m[k, 0]!r},{est.xy_m[k, 1]!r},{est.yaw_rad[k]!r}\n")
    lap_m = 2.0 * math.pi * 30.0
    meta = {"stats": {"path_length_m": 2 * lap_m + 10.0}, "track": {"closed": True, "laps": 2},
            "config": {"run_out_m": 10.0}}
    (run / "meta.json").write_text(json.dumps(meta))
    fig = drift.drift_figures_for_run(run, out)
    assert fig.lap.available and fig.lap.lap_length_m == pytest.approx(lap_m)
    assert fig.rpe.after.yaw_median_deg_per_100m == pytest.approx(0.5, rel=1e-2)
    row = fig.summary("dr_")
    assert row["dr_rpe_after_yaw_median_deg_per_100m"] == fig.rpe.after.yaw_median_deg_per_100m
    assert "dr_lap_end_error_pct" in row
