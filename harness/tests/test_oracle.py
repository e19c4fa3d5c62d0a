"""The oracle map (harness.oracle) and the rigid fit (harness.rigid_fit): hand computations, synthetic
detections with known noise, known transforms, and a short simulated run through the node."""

from __future__ import annotations

import configparser
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from harness import detmath as dm
from harness import evaluate as ev
from harness import oracle, record, rigid_fit, sim
from harness.node import node_binary, run_replay
from harness.track import Track, load_eufs_csv

REPO_ROOT = Path(__file__).resolve().parents[2]
EXACT = 1e-12  # a handful of double operations on small numbers: rounding only


def blue_track(xy_m: np.ndarray) -> Track:
    return Track(name="synthetic", cones_xy_m=np.asarray(xy_m, dtype=float).reshape(-1, 2),
                 tags=["blue"] * len(xy_m), car_start=(0.0, 0.0, 0.0), line_xy_m=None)


# --------------------------------------------------------------------------------- hand computations


def test_information_weighted_mean_by_hand() -> None:
    # R_a = diag(1, 4), R_b = diag(4, 1), R_c = [[2, 1], [1, 2]] (inverse [[2, -1], [-1, 2]] / 3).
    # sum R^-1 = [[23/12, -1/3], [-1/3, 23/12]], det 513/144; sum R^-1 z = (0, 0) + (1/2, 2) + (1, -1) = (3/2, 1).
    xy = np.array([[0.0, 0.0], [2.0, 2.0], [1.0, -1.0], [7.0, 7.0]])
    cov = np.array([[1.0, 0.0, 4.0], [4.0, 0.0, 1.0], [2.0, 1.0, 2.0], [0.5, 0.0, 0.5]])
    group = np.array([0, 0, 0, 2])  # group 1 has no detection; group 2 one
    mean, p, count = oracle.information_weighted_mean(xy, cov, group, 3)
    assert count.tolist() == [3, 0, 1]
    assert mean[0] == pytest.approx([154 / 171, 116 / 171], abs=EXACT)
    assert p[0] == pytest.approx([92 / 171, 16 / 171, 92 / 171], abs=EXACT)
    assert np.all(np.isnan(mean[1])) and np.all(np.isnan(p[1]))
    assert mean[2] == pytest.approx([7.0, 7.0], abs=EXACT) and p[2] == pytest.approx([0.5, 0.0, 0.5], abs=EXACT)


def test_detection_placed_with_pose_mount_and_polar_covariance() -> None:
    # Car at (1, 2) facing +y, sensor 0.5 m ahead of the rear axle, a cone 5 m straight ahead of the sensor:
    # in the world at (1, 2 + 5.5); range error along y, bearing error (5 m x sigma_b) across, along x.
    det = oracle.Detections(np.array([10.0]), np.array([1]), np.array([0]), np.array([[5.5, 0.0]]),
                            np.array(["blue"], dtype=object))
    truth = ev.PoseSeries(np.array([9.0, 11.0]), np.array([[1.0, 2.0], [1.0, 2.0]]), np.full(2, math.pi / 2))
    w = oracle.detections_in_world(det, truth, oracle.PerceptionNoise(0.1, 0.02, 0.5, "test"))
    assert w.valid.tolist() == [True]
    assert w.xy_m[0] == pytest.approx([1.0, 7.5], abs=EXACT)
    assert w.sensor_xy_m[0] == pytest.approx([1.0, 2.5], abs=EXACT) and w.range_m[0] == pytest.approx(5.0, abs=EXACT)
    assert w.cov_m2[0] == pytest.approx([(5 * 0.02) ** 2, 0.0, 0.1 ** 2], abs=EXACT)
    om = oracle.build_oracle_map(blue_track(np.array([[1.0, 7.4]])), truth, oracle.OracleInputs(
        det, np.array([0]), oracle.PerceptionNoise(0.1, 0.02, 0.5, "test")))
    assert om.cones.xy_m[0] == pytest.approx([1.0, 7.5], abs=EXACT)  # one detection: both estimates are it
    assert om.cones_iwm.xy_m[0] == pytest.approx([1.0, 7.5], abs=EXACT) and om.cones.n_obs.tolist() == [1]


def test_tags_are_voted_as_the_node_does() -> None:
    tags = np.array(["blue", "yellow", "yellow", "unknown", "orange", "big_orange", "unknown"], dtype=object)
    group = np.array([0, 0, 0, 1, 1, 1, 2])
    # 2 yellow over 1 blue; a tie between orange and big_orange goes to orange (first in the node's enum order)
    assert oracle.vote_tags(tags, group, 4) == ["yellow", "orange", "unknown", "unknown"]


def test_default_min_obs_is_the_nodes_confirmation_count() -> None:
    cfg = configparser.ConfigParser(inline_comment_prefixes=(";",))
    cfg.read(REPO_ROOT / "config" / "coneslam.ini")
    assert oracle.DEFAULT_MIN_OBS == cfg.getint("lifecycle", "lm_confirm_obs") == ev.EvalParams().oracle_min_obs


# ------------------------------------------------------------------------------ synthetic detections


def circle_run(seed: int, sigma_r_m: float = 0.1, sigma_b_rad: float = 0.1, mount_x_m: float = 0.5,
               radius_m: float = 20.0) -> tuple[Track, oracle.OracleInputs, ev.PoseSeries]:
    """One lap at 5 m/s round a circle, cones 1.5 m either side every 5 deg, 15 Hz frames, every cone in
    the 110 deg / 1-15 m view detected, range and bearing noise as harness.sensors draws it."""
    rng = np.random.default_rng(seed)
    ang = np.radians(np.arange(0.0, 360.0, 5.0))
    cones = np.vstack([np.column_stack([r * dm.cos(ang), r * dm.sin(ang)]) for r in (radius_m - 1.5, radius_m + 1.5)])
    t = np.arange(0.0, 2.0 * math.pi * radius_m / 5.0, 1.0 / 15.0)
    th = 5.0 * t / radius_m
    px, py, yaw = radius_m * dm.cos(th), radius_m * dm.sin(th), th + math.pi / 2
    frame, xy, assoc = [], [], []
    for k in range(len(t)):
        c, s = dm.cos(yaw[k]), dm.sin(yaw[k])
        dx, dy = cones[:, 0] - px[k], cones[:, 1] - py[k]
        xs, ys = c * dx + s * dy - mount_x_m, -s * dx + c * dy
        rng_m, b = dm.hypot(xs, ys), dm.arctan2(ys, xs)
        vis = np.flatnonzero((rng_m >= 1.0) & (rng_m <= 15.0) & (np.abs(b) <= math.radians(55.0)))
        r_meas = rng_m[vis] + rng.normal(0.0, sigma_r_m, len(vis))
        b_meas = b[vis] + rng.normal(0.0, sigma_b_rad, len(vis))
        xy.append(np.column_stack([mount_x_m + r_meas * dm.cos(b_meas), r_meas * dm.sin(b_meas)]))
        assoc.append(vis)
        frame += [k] * len(vis)
    det = oracle.Detections(t, np.arange(1, len(t) + 1), np.asarray(frame), np.vstack(xy),
                            np.asarray(["blue"] * len(frame), dtype=object))
    truth = ev.PoseSeries(t, np.column_stack([px, py]), ev.wrap_angle_rad(yaw))
    noise = oracle.PerceptionNoise(sigma_r_m, sigma_b_rad, mount_x_m, "test")
    return blue_track(cones), oracle.OracleInputs(det, np.concatenate(assoc), noise), truth


def nees(cmap: ev.ConeMap, true_xy_m: np.ndarray) -> np.ndarray:
    e = cmap.xy_m - true_xy_m[cmap.ids]
    a, b, d = cmap.cov_m2.T
    return (d * e[:, 0] ** 2 - 2.0 * b * e[:, 0] * e[:, 1] + a * e[:, 1] ** 2) / (a * d - b * b)


def test_oracle_on_synthetic_detections_reaches_the_noise_limit() -> None:
    """Two laps' worth of cones (288, each seen ~40 times): the oracle's error is what its covariance says.

    If the estimate is unbiased with covariance P, e^T P^-1 e is chi^2 with 2 dof per cone (mean 2,
    variance 4), so its mean over 288 cones has a standard deviation of 2 / sqrt(288) = 0.12: [1.6, 2.4]
    is more than 3 of those either way. The MSE / mean trace(P) ratio is as noisy (a few %) plus the
    spread of the cones' variances; [0.8, 1.2] leaves a similar margin.
    """
    maps, trues = [], []
    for seed in (0, 1):
        track, inputs, truth = circle_run(seed)
        om = oracle.build_oracle_map(track, truth, inputs)
        assert len(om.cones) == len(track) and om.n_used == len(inputs.detections)
        maps.append(om)
        trues.append(track.cones_xy_m)
    ml = np.concatenate([nees(m.cones, t) for m, t in zip(maps, trues)])
    assert 1.6 <= ml.mean() <= 2.4
    sq = np.concatenate([np.sum((m.cones.xy_m - t[m.cones.ids]) ** 2, axis=1) for m, t in zip(maps, trues)])
    pred = np.concatenate([m.cones.cov_m2[:, 0] + m.cones.cov_m2[:, 2] for m in maps])
    assert 0.8 <= sq.mean() / pred.mean() <= 1.2
    # The information-weighted mean alone is not consistent here (NEES ~10, cones placed ~r sigma_b^2 / 2 too
    # far out): why the oracle refines it to the maximum-likelihood estimate.
    iwm = np.concatenate([nees(m.cones_iwm, t) for m, t in zip(maps, trues)])
    assert iwm.mean() > 4.0


def test_maximum_likelihood_removes_the_linearisation_bias() -> None:
    # A parked car sees one cone 13 m ahead 400 times (sigma_b = 0.1 rad): the information-weighted mean lands
    # about r sigma_b^2 / 2 = 6.5 cm beyond it; the maximum-likelihood estimate's own sigma along the line of
    # sight is 0.1 m / sqrt(400) = 5 mm, and it stays within 3 of those.
    rng = np.random.default_rng(5)
    n = 400
    r_meas, b_meas = 13.0 + rng.normal(0.0, 0.1, n), rng.normal(0.0, 0.1, n)
    det = oracle.Detections(np.arange(n) / 15.0, np.arange(1, n + 1), np.arange(n),
                            np.column_stack([r_meas * dm.cos(b_meas), r_meas * dm.sin(b_meas)]),
                            np.asarray(["blue"] * n, dtype=object))
    truth = ev.PoseSeries(np.array([-1.0, 100.0]), np.zeros((2, 2)), np.zeros(2))
    inputs = oracle.OracleInputs(det, np.zeros(n, dtype=np.int64), oracle.PerceptionNoise(0.1, 0.1, 0.0, "test"))
    om = oracle.build_oracle_map(blue_track(np.array([[13.0, 0.0]])), truth, inputs)
    assert om.cones_iwm.xy_m[0, 0] - 13.0 == pytest.approx(0.065, abs=0.015)
    assert abs(om.cones.xy_m[0, 0] - 13.0) < 0.015


def test_nearest_cone_fallback_agrees_with_the_truth_on_synthetic_detections() -> None:
    track, inputs, truth = circle_run(2)
    world = oracle.detections_in_world(inputs.detections, truth, inputs.noise)
    nearest = oracle.nearest_cone_association(world, track.cones_xy_m)
    assert np.mean(nearest == inputs.association) > 0.9
    assert np.mean((nearest >= 0) & (nearest != inputs.association)) < 0.02


# ----------------------------------------------------------------------------------------- rigid fit


def autocross_xy() -> tuple[np.ndarray, list[str]]:
    tr = load_eufs_csv(REPO_ROOT / "tracks" / "autocross.csv")
    return tr.cones_xy_m, tr.tags


def displaced(xy: np.ndarray, seed: int, noise_m: float = 0.05) -> tuple[np.ndarray, rigid_fit.RigidTransform]:
    """Rotate by 0.5 deg about (20, -10), shift by (0.3, -0.2) m, add noise: returns the map and the transform."""
    to_origin = rigid_fit.RigidTransform(0.0, -20.0, 10.0)
    turn = rigid_fit.RigidTransform(math.radians(0.5))
    back_and_shift = rigid_fit.RigidTransform(0.0, 20.0 + 0.3, -10.0 - 0.2)
    applied = to_origin.then(turn).then(back_and_shift)
    return applied.apply(xy) + np.random.default_rng(seed).normal(0.0, noise_m, xy.shape), applied


def tolerances(xy: np.ndarray, noise_m: float) -> tuple[float, float]:
    """5 standard deviations of the least-squares fit: sigma / sqrt(N) (m) and sigma / sqrt(sum |p - mean|^2) (rad)."""
    spread = float(np.sum((xy - xy.mean(axis=0)) ** 2))
    return 5.0 * noise_m / math.sqrt(len(xy)), 5.0 * noise_m / math.sqrt(spread)


def residual_transform(applied: rigid_fit.RigidTransform, fitted: rigid_fit.RigidTransform,
                       xy: np.ndarray) -> tuple[float, float]:
    """The fit composed with the applied transform should be the identity: (|shift| at the map's centre, |angle|)."""
    both = applied.then(fitted)
    return float(np.linalg.norm(both.shift_at_m(xy.mean(axis=0)))), abs(both.rotation_rad)


def test_kabsch_recovers_an_exact_transform() -> None:
    src = np.random.default_rng(1).uniform(-50.0, 50.0, (30, 2))
    tf = rigid_fit.RigidTransform(0.3, 1.5, -2.0)
    got = rigid_fit.kabsch_2d(src, tf.apply(src))
    assert got.rotation_rad == pytest.approx(0.3, abs=1e-12)
    assert (got.tx_m, got.ty_m) == pytest.approx((1.5, -2.0), abs=1e-10)  # 50 m lever arm x 1e-12 rad


def test_rigid_fit_is_the_identity_on_the_true_map() -> None:
    xy, tags = autocross_xy()
    fit = rigid_fit.fit_rigid(xy, tags, xy, tags)
    assert fit.fitted and fit.n_pairs == len(xy)
    assert abs(fit.transform.rotation_rad) < 1e-14 and abs(fit.transform.tx_m) < 1e-12
    assert abs(fit.transform.ty_m) < 1e-12 and fit.rms_residual_m < 1e-12


def test_rigid_fit_recovers_a_known_transform() -> None:
    xy, tags = autocross_xy()
    est, applied = displaced(xy, seed=3)
    fit = rigid_fit.fit_rigid(est, tags, xy, tags)
    tol_m, tol_rad = tolerances(xy, 0.05)
    shift_m, angle_rad = residual_transform(applied, fit.transform, xy)
    assert fit.fitted and fit.n_pairs == len(xy)
    assert shift_m < tol_m and angle_rad < tol_rad  # 0.017 m and 0.018 deg here; the fit is off by ~1/4 of that
    assert math.degrees(fit.transform.rotation_rad) == pytest.approx(-0.5, abs=math.degrees(tol_rad))


def test_rigid_fit_ignores_a_few_outliers() -> None:
    xy, tags = autocross_xy()
    est, applied = displaced(xy, seed=4)
    clean = rigid_fit.fit_rigid(est, tags, xy, tags)
    est[10] += (2.5, 1.0)  # a cone mapped 2.7 m off: outside the final 1 m gate
    est[100] += (0.0, -0.8)  # one 0.8 m off: inside it, but down-weighted
    est = np.vstack([est, [[xy[50, 0] + 5.0, xy[50, 1] + 5.0]]])  # and a phantom
    fit = rigid_fit.fit_rigid(est, tags + ["blue"], xy, tags)
    tol_m, tol_rad = tolerances(xy, 0.05)
    shift_m, angle_rad = residual_transform(applied, fit.transform, xy)
    assert shift_m < tol_m and angle_rad < tol_rad
    # and the outliers moved it by less than one standard deviation of the fit (tolerances are 5 of them)
    centre = xy.mean(axis=0, keepdims=True)
    assert float(np.linalg.norm(fit.transform.apply(centre) - clean.transform.apply(centre))) < tol_m / 5.0
    assert abs(fit.transform.rotation_rad - clean.transform.rotation_rad) < tol_rad / 5.0


def test_rigid_fit_respects_colours_and_needs_pairs() -> None:
    true_xy = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    # yellow estimates next to blue cones are never paired; unknown ones pair with any class
    i, j, _ = rigid_fit.nearest_admissible(true_xy + 0.1, ["yellow", "unknown", "blue"], true_xy,
                                           ["blue", "yellow", "blue"], 1.0)
    assert i.tolist() == [1, 2] and j.tolist() == [1, 2]
    fit = rigid_fit.fit_rigid(true_xy + 0.1, ["yellow"] * 3, true_xy, ["blue"] * 3)
    assert not fit.fitted and "need 3" in fit.reason and fit.transform == rigid_fit.RigidTransform()


# ------------------------------------------------------------------------------ a short simulated run


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory, build_dir: Path) -> tuple[Path, Path]:
    """tracks/acceleration.csv (seed 4; about 12 s of driving), replayed through the node with FastSLAM 2.0."""
    base = tmp_path_factory.mktemp("oracle_run")
    run_dir, out_dir = base / "run", base / "out"
    track = record.load_track_file(REPO_ROOT / "tracks" / "acceleration.csv")
    result = sim.simulate(track, sim.SimConfig(seed=4), np.random.default_rng(4))
    record.write_run(result, run_dir, track_source="tracks/acceleration.csv")
    truth_path = run_dir / oracle.CONES_TRUTH_JSONL
    if not truth_path.exists():  # until harness.record writes it: the same format, from the simulator's frames
        truth_path.write_text("".join(json.dumps({"t": round(f.stamp_us / 1e6, 6),
                                                  "truth": [int(i) for i in f.truth_index]}) + "\n"
                                      for f in result.cone_frames))
    run_replay(run_dir, out_dir, algorithm="fastslam2", seed=4, node=node_binary(build_dir))
    return run_dir, out_dir


def test_oracle_on_a_simulated_run(short_run: tuple[Path, Path]) -> None:
    run_dir, out_dir = short_run
    rm = ev.evaluate_run(run_dir, out_dir, algorithm="fastslam2", write_plots=False)
    orc = rm.oracle
    assert orc is not None and orc.available and orc.association == oracle.ASSOCIATION_TRUTH
    assert orc.n_cones > 20 and orc.n_in_radius >= 0.95 * orc.n_cones  # the physical limit scores (nearly) all
    assert orc.noise_source.endswith("meta.json")
    assert [(lv.min_obs, lv.estimator) for lv in orc.levels] == [
        (1, oracle.ESTIMATOR_ML), (2, oracle.ESTIMATOR_ML), (3, oracle.ESTIMATOR_ML), (3, oracle.ESTIMATOR_IWM)]
    assert orc.node_over_oracle_mse == pytest.approx(rm.overall.mse_m2 / orc.mse_m2, rel=1e-12)
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["oracle"]["n_in_radius"] == orc.n_in_radius and metrics["rigid_fit"]["fitted"] is True
    s = metrics["summary"]
    assert rm.rigid_fit is not None
    assert s["n_in_radius_oracle"] == orc.n_in_radius and s["n_in_radius_fit"] == rm.rigid_fit.n_in_radius
    md = (out_dir / "metrics.md").read_text()
    assert "## Map vs oracle" in md and "after best rigid fit: shift" in md and "physical limit" in md


def test_oracle_falls_back_to_the_nearest_cone(short_run: tuple[Path, Path], tmp_path: Path) -> None:
    run_dir, out_dir = short_run
    bare = tmp_path / "run"
    shutil.copytree(run_dir, bare)
    (bare / oracle.CONES_TRUTH_JSONL).unlink()
    out = tmp_path / "out"
    shutil.copytree(out_dir, out)
    rm = ev.evaluate_run(bare, out, write_plots=False)
    orc = rm.oracle
    assert orc is not None and orc.available and orc.association == oracle.ASSOCIATION_NEAREST
    assert orc.n_in_radius >= 0.95 * orc.n_cones
    assert any("no cones_truth.jsonl" in n for n in rm.notes)
    # detection by detection, against the simulator's association
    track = load_eufs_csv(run_dir / "track.csv")
    inputs, _ = oracle.load_oracle_inputs(run_dir, len(track))
    assert inputs is not None and inputs.association is not None
    world = oracle.detections_in_world(inputs.detections, ev.load_truth_csv(run_dir / "truth.csv"), inputs.noise)
    nearest = oracle.nearest_cone_association(world, track.cones_xy_m)
    assert np.mean(nearest == inputs.association) > 0.9


def test_run_without_truth_has_no_oracle(short_run: tuple[Path, Path], tmp_path: Path) -> None:
    run_dir, out_dir = short_run
    car_log = tmp_path / "run"
    shutil.copytree(run_dir, car_log)
    (car_log / "truth.csv").unlink()
    out = tmp_path / "out"
    shutil.copytree(out_dir, out)
    rm = ev.evaluate_run(car_log, out, write_plots=False)
    assert rm.oracle is not None and not rm.oracle.available and "no truth.csv" in rm.oracle.reason
    assert "oracle: not available (no truth.csv" in ev.report_text(rm)
    assert rm.rigid_fit is not None and rm.rigid_fit.fitted  # needs only the track
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["oracle"]["available"] is False and metrics["summary"]["n_in_radius_oracle"] is None


@pytest.mark.parametrize("mangle, message", [
    (lambda lines: lines[:2] + [lines[2].replace('"truth": [', '"truth": [0, ')] + lines[3:], ":3: 'truth' must list"),
    (lambda lines: lines[:1] + ['{"t": 1, "truth": []}'] + lines[2:], ":2: t 1.000000 differs"),
    (lambda lines: lines[:-1], "lines, but cones.jsonl has"),
    (lambda lines: lines[:4] + ["not json"] + lines[5:], ":5: not JSON"),
])
def test_malformed_cones_truth_names_file_and_line(short_run: tuple[Path, Path], tmp_path: Path, mangle,
                                                   message: str) -> None:  # noqa: ANN001 - a lambda
    run_dir, _ = short_run
    bad = tmp_path / "run"
    shutil.copytree(run_dir, bad)
    path = bad / oracle.CONES_TRUTH_JSONL
    path.write_text("\n".join(mangle(path.read_text().splitlines())) + "\n")
    with pytest.raises(ev.EvaluationError, match=r"cones_truth\.jsonl") as err:
        oracle.load_oracle_inputs(bad, len(load_eufs_csv(bad / "track.csv")))
    assert message in str(err.value)


def test_truth_index_outside_the_track_is_an_error(short_run: tuple[Path, Path], tmp_path: Path) -> None:
    run_dir, _ = short_run
    bad = tmp_path / "run"
    shutil.copytree(run_dir, bad)
    path = bad / oracle.CONES_TRUTH_JSONL
    lines = path.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if json.loads(line)["truth"])
    obj = json.loads(lines[k])
    obj["truth"][0] = 999
    lines[k] = json.dumps(obj)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ev.EvaluationError, match=rf"cones_truth\.jsonl:{k + 1}: truth index 999"):
        oracle.load_oracle_inputs(bad, len(load_eufs_csv(bad / "track.csv")))
