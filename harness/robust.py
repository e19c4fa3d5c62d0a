"""The robustness suite: the default node, untuned, on tracks and cars it has never seen.

    python -m harness suite --robust [--tracks 20] [--seeds 1] [--laps 3] [--out out/robust] ...
    python -m harness robust ...                    (the same)

Why: a SLAM tuned on a handful of tracks and one car can be tuned to them. Here every case is a track
it was not tuned on and a car drawn at random (``SimConfig(randomise=True)``: steering offset, wheel
radii, understeer, slip, walking gyro bias, standstill, perception rate/FOV/range/latency), run with ONE
configuration (config/coneslam.ini, the node's defaults): nothing is set per track or per seed.

Cases: ``--tracks N`` generated closed tracks (``trackgen.generate(seed=1000+i, length_m=300 +
(i*137) % 500)``) plus the closed public tracks under tracks/public (open and figure-of-eight ones are
skipped, with the reason printed), each with ``--seeds K`` runs (generated track i, k-th seed:
2000 + i + 1000 k; public track j: 2500 + j + 1000 k), ``--laps`` laps, both algorithms. Tuning used
trackgen seeds and run seeds 100-123; these stay at 1000+ and 2000+, apart from them.

Per (case, algorithm): the node's replay and the evaluator (in radius, off side, MSE, pose RMSE, map vs
oracle, in radius after the best rigid fit), the drift figures (harness.drift) of the SLAM poses and of a
dead-reckoning replay of the same run with its cones removed (first-lap end error of both and their
ratio; relative pose error before/after the calibration converged), the node's learnt calibration
(stats.json) beside the car's truth (meta.json), latency p99/max.

The bars (harness issue "Accuracy on a car it was not tuned on"), per algorithm, median over the suite:
(a) dead reckoning after the calibration converged drifts <= 1 % of distance and <= 1 deg per 100 m
(each run's median over its "after" segments, then the median over runs); (b) the SLAM's position error
at the end of the first lap <= 0.5 % of the lap AND <= half the dead-reckoning error of the same run
(the median of each figure; the worst run reported); (c) the per-frame latency worst case, reported.

Output (``--out``): summary.md (bars, per-algorithm median/worst tables, calibration, per-run table),
runs.csv (every figure of every run), error_over_distance.png, dr_drift.png, first_lap.png, and map
plots of the first ``--map-plots`` cases in out/<case>/<algorithm>/slam/. Simulations and replays run
in a process pool (``--jobs``, default the CPU count) with progress bars; a run that fails is listed
and left out of the medians, and the suite goes on.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from harness import drift
from harness.node import REPO_ROOT
from harness.suite import write_csv  # one CSV writer for both suites: union of keys, non-finite as empty

DEFAULT_N_TRACKS = 20
DEFAULT_SEEDS_PER_TRACK = 1
DEFAULT_LAPS = 3
DEFAULT_ALGORITHMS = ("fastslam2", "ekf")
DEFAULT_OUT = REPO_ROOT / "out" / "robust"
DEFAULT_PUBLIC_DIR = REPO_ROOT / "tracks" / "public"
DEFAULT_CONFIG = REPO_ROOT / "config" / "coneslam.ini"
GEN_SEED_BASE = 1000  # trackgen seed of generated track i: 1000 + i
RUN_SEED_BASE = 2000  # run seed of generated track i, k-th seed: 2000 + i + SEED_STRIDE * k
PUBLIC_RUN_SEED_BASE = 2500  # public track j: 2500 + j + SEED_STRIDE * k
SEED_STRIDE = 1000
TUNING_SEEDS = range(100, 124)  # the tuning's trackgen and run seeds: never used here
LENGTH_MIN_M = 300.0
LENGTH_SPAN_M = 500.0
LENGTH_STRIDE_M = 137.0
NODE_TIMEOUT_S = 600.0

# The bars (exactly as the issue states them).
BAR_DR_TRANS_PCT = 1.0  # (a) position drift after convergence, % of distance
BAR_DR_YAW_DEG_PER_100M = 1.0  # (a) yaw drift after convergence
BAR_LAP_PCT = 0.5  # (b) SLAM first-lap end error, % of the lap
BAR_LAP_RATIO = 0.5  # (b) SLAM / dead-reckoning first-lap end error


class RobustError(RuntimeError):
    """The suite cannot start (no node, a bad option); the message says what to do."""


# -------------------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class TrackSpec:
    """A track to drive: generated (gen_seed, length_m) or a file (path)."""

    name: str
    kind: str  # "generated" or "public"
    index: int  # i (generated) or j (public): the run seed's offset
    gen_seed: int | None = None
    length_m: float | None = None
    path: str | None = None
    infer_start: bool = False  # a public file without car_start (tracks/README.md: track_created.csv)

    @property
    def source(self) -> str:
        return self.path if self.path else f"trackgen:seed={self.gen_seed},length_m={self.length_m:g}"


def generated_length_m(i: int, min_m: float = LENGTH_MIN_M, span_m: float = LENGTH_SPAN_M) -> float:
    """Case i's length, spread over [min_m, min_m + span_m) by the index alone (no generator draw)."""
    return min_m + (i * LENGTH_STRIDE_M) % span_m


def generated_tracks(n: int, min_m: float = LENGTH_MIN_M, span_m: float = LENGTH_SPAN_M) -> list[TrackSpec]:
    """N generated closed tracks, trackgen seeds 1000 + i (apart from the tuning's 100-123)."""
    out = []
    for i in range(n):
        length = generated_length_m(i, min_m, span_m)
        out.append(TrackSpec(f"gen{GEN_SEED_BASE + i}_l{length:.0f}", "generated", i, GEN_SEED_BASE + i, length))
    return out


def load_spec(spec: TrackSpec) -> Any:
    """The spec's harness.track.Track (generated, or loaded from its file)."""
    from harness import record, trackgen
    from harness import track as track_module

    if spec.kind == "generated":
        assert spec.gen_seed is not None and spec.length_m is not None
        return trackgen.generate(seed=spec.gen_seed, length_m=spec.length_m)
    assert spec.path is not None
    if spec.infer_start:
        return track_module.load_eufs_csv(spec.path, infer_missing_car_start=True)
    return record.load_track_file(Path(spec.path))


def _probe_public(path: Path) -> tuple[bool, str]:
    """(a loop that loads, or False) and why not / how it was loaded."""
    from harness import sim
    from harness import track as track_module

    infer = False
    try:
        trk = track_module.load_track(path)
    except track_module.TrackError as e:
        if "car_start" not in str(e):
            return False, f"does not load: {e}"
        infer = True
        trk = track_module.load_eufs_csv(path, infer_missing_car_start=True)
    try:
        _, closed = sim.driving_line(trk)
    except (track_module.TrackError, sim.SimError, ValueError) as e:
        return False, f"no driving line (figure of eight?): {str(e).splitlines()[0]}"
    if not closed:
        return False, "open track: no lap to close"
    return True, "car_start inferred" if infer else ""


def public_tracks(public_dir: Path = DEFAULT_PUBLIC_DIR) -> tuple[list[TrackSpec], list[tuple[str, str]]]:
    """The closed public tracks that load, and (file, reason) for each one skipped."""
    specs: list[TrackSpec] = []
    skipped: list[tuple[str, str]] = []
    files = sorted(p for p in Path(public_dir).rglob("*")
                   if p.suffix in (".csv", ".yaml", ".yml") and not p.name.endswith(".line.csv"))
    for p in files:
        ok, why = _probe_public(p)
        rel = str(p.relative_to(public_dir)) if p.is_relative_to(public_dir) else str(p)
        if not ok:
            skipped.append((rel, why))
            continue
        name = f"{p.parent.name}_{p.stem}"
        specs.append(TrackSpec(name, "public", len(specs), path=str(p), infer_start=why == "car_start inferred"))
    return specs, skipped


@dataclass(frozen=True)
class Case:
    """One simulated run: a track, a randomised car (its run seed) and laps; both algorithms replay it."""

    track: TrackSpec
    run_seed: int
    laps: int
    run_dir: str
    dr_dir: str  # the dead-reckoning copy (cones removed)

    @property
    def case_id(self) -> str:
        return f"{self.track.name}_s{self.run_seed}"


def run_seed_for(spec: TrackSpec, k: int) -> int:
    base = RUN_SEED_BASE if spec.kind == "generated" else PUBLIC_RUN_SEED_BASE
    return base + spec.index + SEED_STRIDE * k


def make_cases(tracks: Sequence[TrackSpec], seeds_per_track: int, laps: int, suite_dir: str | Path) -> list[Case]:
    """Tracks x seeds; refuses a seed the tuning used (so no case can flatter the tuning)."""
    runs = Path(suite_dir) / "runs"
    cases = []
    for spec in tracks:
        for k in range(seeds_per_track):
            seed = run_seed_for(spec, k)
            if seed in TUNING_SEEDS or (spec.gen_seed is not None and spec.gen_seed in TUNING_SEEDS):
                raise RobustError(f"{spec.name} seed {seed}: a tuning seed (100-123)")
            cid = f"{spec.name}_s{seed}"
            cases.append(Case(spec, seed, laps, str(runs / cid), str(runs / f"{cid}_dr")))
    return cases


def simulate_case(case: Case, reuse: bool = False) -> tuple[Case, str]:
    """Phase 1 worker: simulate the case's randomised car, write the run and its dead-reckoning copy.
    Returns the case and an error text ('' when it went well)."""
    try:
        from harness import record, sim

        if not (reuse and (Path(case.run_dir) / "meta.json").exists()):
            trk = load_spec(case.track)
            result = sim.simulate(trk, sim.SimConfig(seed=case.run_seed, laps=case.laps, randomise=True))
            record.write_run(result, case.run_dir, track_source=case.track.source)
        drift.write_dead_reckoning_run(case.run_dir, case.dr_dir)
        return case, ""
    except Exception:  # noqa: BLE001 - a worker reports, the suite goes on
        return case, traceback.format_exc(limit=4)


def _simulate_fresh(case: Case) -> tuple[Case, str]:
    return simulate_case(case, reuse=False)


def _simulate_reuse(case: Case) -> tuple[Case, str]:
    return simulate_case(case, reuse=True)


# ----------------------------------------------------------------------------------------- the runs


@dataclass(frozen=True)
class NodeSetup:
    """What every replay shares: the one node, the one config, the evaluation parameters."""

    node: str
    config: str | None  # None: the node's built-in defaults
    timeout_s: float = NODE_TIMEOUT_S
    radius_m: float = 0.5
    drift_params: drift.DriftParams = drift.DriftParams()


@dataclass(frozen=True)
class RunJob:
    case: Case
    algorithm: str
    out_dir: str  # slam/ and dr/ below it
    setup: NodeSetup
    write_plots: bool = False


@dataclass
class RunSeries:
    """Per-run arrays for the suite's plots."""

    slam_distance_m: np.ndarray
    slam_error_m: np.ndarray
    dr_distance_m: np.ndarray
    dr_error_m: np.ndarray
    dr_segments: drift.Segments


@dataclass
class RunResult:
    case_id: str
    track: str
    algorithm: str
    run_seed: int
    ok: bool
    out_dir: str
    duration_s: float
    row: dict[str, Any] = field(default_factory=dict)  # every figure, flat (runs.csv)
    series: RunSeries | None = field(default=None, repr=False)
    error: str = ""
    map_png: str = ""  # the evaluator's map plot, when this run was one of the plotted ones


# The evaluator's summary keys a run row keeps (harness.evaluate.RunMetrics.summary).
EVAL_KEYS = ("n_true", "n_detected", "n_in_radius", "n_off_side", "n_off_side_except_orange", "n_missed",
             "mean_mse_m2", "pose_rmse_m", "pose_max_error_m", "yaw_rmse_deg", "n_in_radius_oracle",
             "mean_mse_m2_oracle", "in_radius_ratio_node_oracle", "mse_ratio_node_oracle", "n_in_radius_fit",
             "mean_mse_m2_fit", "fit_shift_m", "fit_rotation_deg", "latency_median_us", "latency_p99_us",
             "latency_max_us")
CAL_KEYS = ("gyro_bias_radps", "wheel_diff_scale", "wheel_diff_offset_radpm", "steer_offset_rad",
            "understeer_radpmps2")
CAL_SIGMA_KEYS = {"gyro_bias_radps": "gyro_bias_sigma_radps", "wheel_diff_scale": "wheel_diff_scale_sigma",
                  "wheel_diff_offset_radpm": "wheel_diff_offset_sigma_radpm",
                  "steer_offset_rad": "steer_offset_sigma_rad", "understeer_radpmps2": "understeer_sigma_radpmps2"}


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def true_calibration(meta: dict[str, Any]) -> dict[str, float]:
    """The car's truth (meta.json "calibration") in the node's calibration terms.

    Direct: steer_offset_rad, understeer_rad_per_mps2, gyro_bias_end_radps (the bias at the end, where the
    node's estimate is read), wheel_radius_error_frac. Derived for the node's rear-wheel yaw model
    (yaw_wheels = rate (1 + scale) + speed * offset): with true radii r_nom (1 + e)(1 + s_RL/RR) the
    measured wheel speeds are v / ((1 + e)(1 + s)), so scale = mean(1/(1 + s_RL), 1/(1 + s_RR)) / (1 + e) - 1
    and offset = (1/(1 + s_RR) - 1/(1 + s_RL)) / ((1 + e) track_width) (slip ignored)."""
    cal = meta.get("calibration") or {}
    nan = math.nan
    out = {"true_steer_offset_rad": float(cal.get("steer_offset_rad", nan)),
           "true_understeer_rad_per_mps2": float(cal.get("understeer_rad_per_mps2", nan)),
           "true_gyro_bias_end_radps": float(cal.get("gyro_bias_end_radps", cal.get("gyro_bias_radps", nan))),
           "true_wheel_radius_error_frac": float(cal.get("wheel_radius_error_frac", nan))}
    spread = cal.get("wheel_radius_spread_frac") or [0.0, 0.0, 0.0, 0.0]
    e = out["true_wheel_radius_error_frac"]
    width = float((meta.get("vehicle") or {}).get("track_width_m", nan))
    inv_l, inv_r = 1.0 / (1.0 + float(spread[2])), 1.0 / (1.0 + float(spread[3]))
    out["true_wheel_diff_scale"] = 0.5 * (inv_l + inv_r) / (1.0 + e) - 1.0
    out["true_wheel_diff_offset_radpm"] = (inv_r - inv_l) / ((1.0 + e) * width)
    return out


# node key -> the truth key it estimates
CAL_TRUTH = {"gyro_bias_radps": "true_gyro_bias_end_radps", "wheel_diff_scale": "true_wheel_diff_scale",
             "wheel_diff_offset_radpm": "true_wheel_diff_offset_radpm", "steer_offset_rad": "true_steer_offset_rad",
             "understeer_radpmps2": "true_understeer_rad_per_mps2"}


def calibration_row(stats: dict[str, Any], meta: dict[str, Any]) -> dict[str, float]:
    """Learnt (cal_*), its sigma (cal_*_sigma), the truth (true_*) and the error (calerr_* = learnt - true)."""
    learnt = stats.get("calibration") or {}
    row: dict[str, float] = dict(true_calibration(meta))
    for k in CAL_KEYS:
        v = float(learnt.get(k, math.nan))
        row[f"cal_{k}"] = v
        row[f"cal_{k}_sigma"] = float(learnt.get(CAL_SIGMA_KEYS[k], math.nan))
        row[f"calerr_{k}"] = v - row[CAL_TRUTH[k]]
    return row


def figures_row(summary: dict[str, Any], slam: drift.DriftFigures, dr: drift.DriftFigures) -> dict[str, Any]:
    """The evaluator's figures, both series' drift figures, and the ones derived from them."""
    row: dict[str, Any] = {k: summary.get(k, math.nan) for k in EVAL_KEYS}
    n_true = float(row["n_true"])
    row["in_radius_frac"] = _ratio(float(row["n_in_radius"]), n_true)
    row["in_radius_fit_frac"] = _ratio(float(row["n_in_radius_fit"]), n_true)
    row.update(slam.summary("slam_"))
    row.update(dr.summary("dr_"))
    row["lap_length_m"] = row.pop("slam_lap_length_m")
    row["distance_m"] = row.pop("slam_distance_m")
    row.pop("dr_lap_length_m")
    row.pop("dr_distance_m")
    row["lap_error_ratio_slam_dr"] = _ratio(slam.lap.error_m, dr.lap.error_m)
    return row


def _replay(job: RunJob, run_dir: str, out_dir: Path) -> dict[str, Any]:
    """One node replay with the suite's node and config; returns its stats.json."""
    from harness.node import run_replay

    s = job.setup
    return run_replay(run_dir, out_dir, algorithm=job.algorithm, seed=job.case.run_seed, config=s.config,
                      node=s.node, timeout_s=s.timeout_s).stats


def _series(poses_slam: Any, poses_dr: Any, truth: Any, dr_fig: drift.DriftFigures) -> RunSeries:
    sd, se = drift.pose_error_over_distance(poses_slam, truth)
    dd, de = drift.pose_error_over_distance(poses_dr, truth)
    return RunSeries(sd, se, dd, de, dr_fig.rpe.segments)


def run_case(job: RunJob) -> RunResult:
    """Phase 2 worker: SLAM replay + evaluation, dead-reckoning replay, drift figures, calibration."""
    import json

    from harness import evaluate

    t0 = time.perf_counter()
    c = job.case
    out = Path(job.out_dir)
    base = RunResult(c.case_id, c.track.name, job.algorithm, c.run_seed, False, job.out_dir, 0.0)
    try:
        stats = _replay(job, c.run_dir, out / "slam")
        _replay(job, c.dr_dir, out / "dr")
        from harness import plots  # the evaluation with its pictures

        rm = plots.evaluate_run(c.run_dir, out / "slam", params=evaluate.EvalParams(radius_m=job.setup.radius_m),
                                   algorithm=job.algorithm, write_plots=job.write_plots)
        meta = json.loads((Path(c.run_dir) / "meta.json").read_text())
        truth = evaluate.load_truth_csv(Path(c.run_dir) / "truth.csv")
        p_slam = evaluate.load_poses_csv(out / "slam" / "poses.csv")
        p_dr = evaluate.load_poses_csv(out / "dr" / "poses.csv")
        slam_fig = drift.drift_figures(p_slam, truth, meta, job.setup.drift_params)
        dr_fig = drift.drift_figures(p_dr, truth, meta, job.setup.drift_params)
    except Exception as e:  # noqa: BLE001 - this run's failure, not the suite's
        base.error = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"
        base.duration_s = time.perf_counter() - t0
        return base
    row: dict[str, Any] = {"case": c.case_id, "track": c.track.name, "kind": c.track.kind, "source": c.track.source,
                           "run_seed": c.run_seed, "laps": c.laps, "algorithm": job.algorithm}
    row.update(figures_row(rm.summary(), slam_fig, dr_fig))
    row.update(calibration_row(stats, meta))
    base.ok, base.row, base.series = True, row, _series(p_slam, p_dr, truth, dr_fig)
    base.map_png = str(out / "slam" / "map.png") if job.write_plots else ""
    base.duration_s = time.perf_counter() - t0
    return base


# -------------------------------------------------------------------------------------- aggregation

# (runs.csv key, label, which way is worse, decimals): the per-algorithm table's rows.
FIGURES: tuple[tuple[str, str, str, int], ...] = (
    ("in_radius_frac", "In radius / true cones", "min", 3),
    ("n_off_side", "Off side", "max", 0),
    ("mean_mse_m2", "Mean MSE [m²]", "max", 4),
    ("pose_rmse_m", "Pose RMSE [m]", "max", 3),
    ("pose_max_error_m", "Pose max error [m]", "max", 3),
    ("in_radius_ratio_node_oracle", "In radius node / oracle", "min", 3),
    ("mse_ratio_node_oracle", "MSE node / oracle", "max", 2),
    ("in_radius_fit_frac", "In radius after rigid fit / true", "min", 3),
    ("slam_lap_end_error_m", "SLAM first-lap end error [m]", "max", 3),
    ("slam_lap_end_error_pct", "SLAM first-lap end error [% of lap]", "max", 3),
    ("dr_lap_end_error_m", "DR first-lap end error [m]", "max", 3),
    ("dr_lap_end_error_pct", "DR first-lap end error [% of lap]", "max", 3),
    ("lap_error_ratio_slam_dr", "SLAM / DR first-lap end error", "max", 3),
    ("dr_rpe_before_trans_median_pct", "DR drift before convergence [%]", "max", 3),
    ("dr_rpe_before_yaw_median_deg_per_100m", "DR yaw drift before convergence [deg/100 m]", "max", 3),
    ("dr_rpe_after_trans_median_pct", "DR drift after convergence [%]", "max", 3),
    ("dr_rpe_after_yaw_median_deg_per_100m", "DR yaw drift after convergence [deg/100 m]", "max", 3),
    ("dr_rpe_after_trans_max_pct", "DR drift after convergence, worst segment [%]", "max", 3),
    ("dr_rpe_after_yaw_max_deg_per_100m", "DR yaw drift after, worst segment [deg/100 m]", "max", 3),
    ("slam_rpe_after_trans_median_pct", "SLAM drift after convergence [%]", "max", 3),
    ("slam_rpe_after_yaw_median_deg_per_100m", "SLAM yaw drift after convergence [deg/100 m]", "max", 3),
    ("latency_p99_us", "Latency p99 [µs]", "max", 0),
    ("latency_max_us", "Latency max [µs]", "max", 0),
)


def finite_values(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    out = []
    for r in rows:
        try:
            v = float(r.get(key, math.nan))
        except (TypeError, ValueError):
            continue
        if math.isfinite(v):
            out.append(v)
    return np.asarray(out, dtype=float)


def median_worst(rows: Sequence[dict[str, Any]], key: str, worse: str = "max") -> tuple[float, float, int]:
    """(median, worst, n) over the rows with a finite value (nan, nan, 0 when none)."""
    v = finite_values(rows, key)
    if len(v) == 0:
        return math.nan, math.nan, 0
    return float(np.median(v)), float(v.max() if worse == "max" else v.min()), len(v)


def ok_rows(results: Sequence[RunResult], algorithm: str) -> list[dict[str, Any]]:
    return [r.row for r in results if r.ok and r.algorithm == algorithm]


@dataclass
class Bar:
    """One bar for one algorithm: met (None: reported only), its figures and a sentence."""

    bar: str  # "a", "b", "c"
    algorithm: str
    met: bool | None
    figures: dict[str, float]
    text: str


def bar_dr_drift(rows: Sequence[dict[str, Any]], algorithm: str, n_failed: int) -> Bar:
    """(a) dead reckoning after convergence: median over runs of each run's median 'after' segment."""
    t_med, t_worst, n = median_worst(rows, "dr_rpe_after_trans_median_pct")
    y_med, y_worst, _ = median_worst(rows, "dr_rpe_after_yaw_median_deg_per_100m")
    met = n > 0 and t_med <= BAR_DR_TRANS_PCT and y_med <= BAR_DR_YAW_DEG_PER_100M
    text = (f"DR drift after convergence: median {t_med:.3f} % (bar <= {BAR_DR_TRANS_PCT:g} %), "
            f"{y_med:.3f} deg/100 m (bar <= {BAR_DR_YAW_DEG_PER_100M:g}); worst run {t_worst:.3f} %, "
            f"{y_worst:.3f} deg/100 m; {n} runs" + (f", {n_failed} failed (not counted)" if n_failed else ""))
    return Bar("a", algorithm, met, {"trans_median_pct": t_med, "yaw_median_deg_per_100m": y_med,
                                     "trans_worst_pct": t_worst, "yaw_worst_deg_per_100m": y_worst, "n_runs": n}, text)


def bar_first_lap(rows: Sequence[dict[str, Any]], algorithm: str, n_failed: int) -> Bar:
    """(b) SLAM first-lap end error: median % of the lap and median SLAM/DR ratio, worst run beside."""
    p_med, p_worst, n = median_worst(rows, "slam_lap_end_error_pct")
    r_med, r_worst, _ = median_worst(rows, "lap_error_ratio_slam_dr")
    m_med, m_worst, _ = median_worst(rows, "slam_lap_end_error_m")
    met = n > 0 and p_med <= BAR_LAP_PCT and r_med <= BAR_LAP_RATIO
    text = (f"SLAM first-lap end error: median {p_med:.3f} % of the lap (bar <= {BAR_LAP_PCT:g} %), "
            f"{r_med:.3f} x dead reckoning (bar <= {BAR_LAP_RATIO:g}); median {m_med:.3f} m; worst run "
            f"{p_worst:.3f} %, {r_worst:.3f} x DR, {m_worst:.3f} m; {n} runs"
            + (f", {n_failed} failed (not counted)" if n_failed else ""))
    return Bar("b", algorithm, met, {"pct_median": p_med, "ratio_median": r_med, "m_median": m_med,
                                     "pct_worst": p_worst, "ratio_worst": r_worst, "m_worst": m_worst, "n_runs": n},
               text)


def bar_latency(rows: Sequence[dict[str, Any]], algorithm: str, n_failed: int) -> Bar:
    """(c) the per-frame latency worst case (host wall clock: reported, never asserted)."""
    p99_med, p99_worst, n = median_worst(rows, "latency_p99_us")
    _, max_worst, _ = median_worst(rows, "latency_max_us")
    text = (f"per-frame latency: worst max {max_worst:.0f} µs, worst p99 {p99_worst:.0f} µs, median p99 "
            f"{p99_med:.0f} µs over {n} runs")
    return Bar("c", algorithm, None, {"max_worst_us": max_worst, "p99_worst_us": p99_worst, "p99_median_us": p99_med,
                                      "n_runs": n}, text)


def check_bars(results: Sequence[RunResult], algorithms: Sequence[str]) -> list[Bar]:
    out = []
    for a in algorithms:
        rows = ok_rows(results, a)
        n_failed = sum(1 for r in results if r.algorithm == a and not r.ok)
        out += [bar_dr_drift(rows, a, n_failed), bar_first_lap(rows, a, n_failed), bar_latency(rows, a, n_failed)]
    return out


# ---------------------------------------------------------------------------------------- reporting


def _f(v: Any, digits: int = 3) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f"{x:.{digits}f}" if math.isfinite(x) else "–"


def _met(m: bool | None) -> str:
    return "reported" if m is None else ("met" if m else "**NOT met**")


def bars_markdown(bars: Sequence[Bar]) -> list[str]:
    names = {"a": "(a) DR drift after calibration converged", "b": "(b) SLAM first-lap end error",
             "c": "(c) per-frame latency worst case"}
    lines = ["## The bars", "", "| Bar | Algorithm | Figures | |", "|---|---|---|---|"]
    lines += [f"| {names[b.bar]} | {b.algorithm} | {b.text} | {_met(b.met)} |" for b in bars]
    return lines + [""]


def algorithm_table_markdown(rows: Sequence[dict[str, Any]], algorithm: str) -> list[str]:
    lines = [f"### {algorithm}", "", "| Figure | Median | Worst | Runs |", "|---|---:|---:|---:|"]
    for key, label, worse, digits in FIGURES:
        med, worst, n = median_worst(rows, key, worse)
        lines.append(f"| {label} | {_f(med, digits)} | {_f(worst, digits)} | {n} |")
    return lines + [""]


def calibration_markdown(results: Sequence[RunResult], algorithms: Sequence[str]) -> list[str]:
    """Learnt minus true per parameter: how well the online calibration finds the car, beside |truth|
    (the error of a node that learnt nothing)."""
    lines = ["## Calibration learnt vs the car's truth", "",
             "learnt − true (median of |·| / worst |·|), |true| (median: the error without calibration), "
             "|learnt − true| / σ (median). Truth: meta.json calibration; the wheel terms derived from the "
             "true radii (see `harness.robust.true_calibration`).", "",
             "| Algorithm | Parameter | median abs error | worst abs error | median abs truth | median abs error/σ |",
             "|---|---|---:|---:|---:|---:|"]
    for a in algorithms:
        rows = ok_rows(results, a)
        for k in CAL_KEYS:
            err = np.abs(finite_values(rows, f"calerr_{k}"))
            tru = np.abs(finite_values(rows, CAL_TRUTH[k]))
            z = [abs(float(r[f"calerr_{k}"])) / float(r[f"cal_{k}_sigma"]) for r in rows
                 if math.isfinite(float(r[f"calerr_{k}"])) and float(r[f"cal_{k}_sigma"]) > 0]
            lines.append(f"| {a} | {k} | {_f(np.median(err) if len(err) else math.nan, 6)} | "
                         f"{_f(err.max() if len(err) else math.nan, 6)} | "
                         f"{_f(np.median(tru) if len(tru) else math.nan, 6)} | "
                         f"{_f(np.median(z) if z else math.nan, 2)} |")
    return lines + [""]


RUN_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("lap_length_m", "Lap [m]", 0), ("in_radius_frac", "In radius", 3), ("n_off_side", "Off side", 0),
    ("mean_mse_m2", "MSE [m²]", 4), ("pose_rmse_m", "Pose RMSE [m]", 3),
    ("in_radius_ratio_node_oracle", "In r. node/oracle", 2), ("in_radius_fit_frac", "In r. after fit", 3),
    ("slam_lap_end_error_m", "SLAM lap err [m]", 3), ("slam_lap_end_error_pct", "SLAM lap err [%]", 3),
    ("dr_lap_end_error_m", "DR lap err [m]", 3), ("lap_error_ratio_slam_dr", "SLAM/DR", 2),
    ("dr_rpe_after_trans_median_pct", "DR after [%]", 3),
    ("dr_rpe_after_yaw_median_deg_per_100m", "DR after [deg/100 m]", 3),
    ("latency_p99_us", "p99 [µs]", 0), ("latency_max_us", "max [µs]", 0),
)


def runs_markdown(results: Sequence[RunResult]) -> list[str]:
    lines = ["## Per run", "", "| Case | Algorithm | " + " | ".join(c[1] for c in RUN_COLUMNS) + " |",
             "|---|---|" + "---:|" * len(RUN_COLUMNS)]
    for r in results:
        if not r.ok:
            lines.append(f"| {r.case_id} | {r.algorithm} | FAILED: {r.error.strip().splitlines()[0][:120]} |")
            continue
        lines.append(f"| {r.case_id} | {r.algorithm} | "
                     + " | ".join(_f(r.row.get(k), d) for k, _, d in RUN_COLUMNS) + " |")
    return lines + [""]


@dataclass
class SuiteInfo:
    """What the summary's header states: which program, which config, which cases, how long."""

    node: str
    node_sha256: str
    config: str | None
    config_sha256: str
    n_generated: int
    n_public: int
    seeds_per_track: int
    laps: int
    algorithms: tuple[str, ...]
    drift_params: drift.DriftParams
    skipped: list[tuple[str, str]] = field(default_factory=list)
    sim_failures: list[tuple[str, str]] = field(default_factory=list)
    wall_s: float = math.nan
    plots: list[str] = field(default_factory=list)
    map_plots: list[str] = field(default_factory=list)


def header_markdown(info: SuiteInfo, results: Sequence[RunResult]) -> list[str]:
    p = info.drift_params
    n_fail = sum(1 for r in results if not r.ok)
    return [
        "# coneslam robustness suite", "",
        f"Node `{info.node}` (sha256 `{info.node_sha256}`), config "
        + (f"`{info.config}` (sha256 `{info.config_sha256}`)" if info.config else "the node's built-in defaults")
        + ": one configuration for every case, nothing tuned per track or seed.", "",
        f"{info.n_generated} generated + {info.n_public} public closed tracks × {info.seeds_per_track} seed(s), "
        f"{info.laps} laps, randomised car per seed, algorithms {', '.join(info.algorithms)}: {len(results)} runs, "
        f"{n_fail} failed; wall time {info.wall_s:.0f} s. RPE: {p.segment_m:g} m segments every {p.step_m:g} m, "
        f"'after convergence' = segments starting at >= {p.converged_m:g} m of true path. DR = the same run "
        f"replayed with every cone removed (pure dead reckoning with the online calibration).", ""]


def summary_markdown(info: SuiteInfo, results: Sequence[RunResult], bars: Sequence[Bar]) -> str:
    lines = header_markdown(info, results) + bars_markdown(bars) + ["## Per algorithm: median and worst over runs", ""]
    for a in info.algorithms:
        lines += algorithm_table_markdown(ok_rows(results, a), a)
    lines += calibration_markdown(results, info.algorithms) + runs_markdown(results)
    if info.skipped:
        lines += ["## Public tracks skipped", ""] + [f"- `{f}`: {why}" for f, why in info.skipped] + [""]
    if info.sim_failures:
        lines += ["## Simulations that failed", ""] + [f"- {c}: {e.strip().splitlines()[-1]}"
                                                       for c, e in info.sim_failures] + [""]
    failed = [r for r in results if not r.ok]
    if failed:
        lines += ["## Failed runs", ""] + [f"- {r.case_id} {r.algorithm}: {r.error.strip().splitlines()[0]} "
                                           f"(`{r.out_dir}`)" for r in failed] + [""]
    if info.plots or info.map_plots:
        lines += ["## Plots", ""] + [f"![{Path(p).stem}]({p})" for p in info.plots + info.map_plots] + [""]
    return "\n".join(lines)


def write_runs_csv(results: Sequence[RunResult], path: Path) -> None:
    """Every figure of every run; a failed run keeps its identity and its error."""
    rows = []
    for r in results:
        row = dict(r.row) if r.ok else {"case": r.case_id, "track": r.track, "run_seed": r.run_seed,
                                        "algorithm": r.algorithm}
        row.update({"ok": r.ok, "duration_s": r.duration_s,
                    "error": r.error.strip().splitlines()[0] if r.error else ""})
        rows.append(row)
    write_csv(rows, path)


def _pooled_segments(results: Sequence[RunResult], converged_m: float) -> dict[str, np.ndarray]:
    """Every run's DR segments pooled, split before / after convergence (the box plot's input)."""
    segs = [r.series.dr_segments for r in results if r.series is not None]
    out: dict[str, np.ndarray] = {}
    for key, attr in (("trans", "trans_error_pct"), ("yaw", "yaw_error_deg_per_100m")):
        for phase in ("before", "after"):
            parts = [getattr(s, attr)[(s.start_m < converged_m) == (phase == "before")] for s in segs]
            out[f"{key}_{phase}"] = np.concatenate(parts) if parts else np.zeros(0)
    return out


def write_suite_plots(results: Sequence[RunResult], algorithms: Sequence[str], suite_dir: Path,
                      converged_m: float) -> list[str]:
    """error_over_distance.png, dr_drift.png, first_lap.png; returns their names (relative to suite_dir)."""
    from harness import plots

    curves: dict[str, list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}
    groups: dict[str, dict[str, np.ndarray]] = {}
    points: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for a in algorithms:
        rs = [r for r in results if r.ok and r.series is not None and r.algorithm == a]
        curves[a] = [(r.case_id, r.series.slam_distance_m, r.series.slam_error_m, r.series.dr_distance_m,
                      r.series.dr_error_m) for r in rs if r.series is not None]
        groups[a] = _pooled_segments(rs, converged_m)
        points[a] = (finite_or_nan(rs, "dr_lap_end_error_pct"), finite_or_nan(rs, "slam_lap_end_error_pct"))
    out = [plots.plot_error_over_distance(curves, suite_dir / "error_over_distance.png"),
           plots.plot_drift_before_after(groups, BAR_DR_TRANS_PCT, BAR_DR_YAW_DEG_PER_100M, suite_dir / "dr_drift.png"),
           plots.plot_first_lap_scatter(points, BAR_LAP_PCT, BAR_LAP_RATIO, suite_dir / "first_lap.png")]
    return [p.name for p in out]


def finite_or_nan(results: Sequence[RunResult], key: str) -> np.ndarray:
    """A figure per run, nan where it has none (so pairs of figures stay aligned)."""
    out = []
    for r in results:
        try:
            out.append(float(r.row.get(key, math.nan)))
        except (TypeError, ValueError):
            out.append(math.nan)
    return np.asarray(out, dtype=float)


# ---------------------------------------------------------------------------------------- the suite


@dataclass
class RobustResult:
    results: list[RunResult]  # in case order, then algorithm order
    bars: list[Bar]
    info: SuiteInfo
    suite_dir: Path

    def bar(self, name: str, algorithm: str) -> Bar:
        return next(b for b in self.bars if b.bar == name and b.algorithm == algorithm)


def _sha256_or_empty(path: str | None) -> str:
    from harness.suite import file_sha256

    return file_sha256(path) if path and Path(path).is_file() else ""


def _node_jobs(cases: Sequence[Case], failed: set[str], algorithms: Sequence[str], setup: NodeSetup,
               suite_dir: Path, map_plots: int) -> list[RunJob]:
    return [RunJob(c, a, str(suite_dir / "out" / c.case_id / a), setup, write_plots=i < map_plots)
            for i, c in enumerate(cases) if c.case_id not in failed for a in algorithms]


def run_robust(cases: Sequence[Case], algorithms: Sequence[str], setup: NodeSetup, suite_dir: str | Path,
               jobs: int | None = None, map_plots: int = 3, plots: bool = True, reuse_runs: bool = False,
               skipped: Sequence[tuple[str, str]] = ()) -> RobustResult:
    """Simulate every case, replay SLAM and dead reckoning per algorithm, evaluate, check the bars, write
    summary.md, runs.csv and the plots. jobs None = os.cpu_count(); 0 = inline (no processes)."""
    from harness.suite import _drive

    node = Path(setup.node)
    if not node.is_file() or not os.access(node, os.X_OK):
        raise RobustError(f"node {node}: not an executable file; build it (scripts/setup.sh) or pass --node")
    t0 = time.perf_counter()
    suite_dir = Path(suite_dir)
    suite_dir.mkdir(parents=True, exist_ok=True)
    n_workers = (os.cpu_count() or 1) if jobs is None else jobs
    executor = ProcessPoolExecutor(max_workers=n_workers) if n_workers > 0 else None
    try:
        sim_out = _drive(executor, _simulate_reuse if reuse_runs else _simulate_fresh, list(cases), "simulate")
        sim_failures = {c.case_id: err for c, err in sim_out if err}
        node_jobs = _node_jobs(cases, set(sim_failures), algorithms, setup, suite_dir, map_plots)
        results: list[RunResult] = _drive(executor, run_case, node_jobs, "replay+evaluate")
    finally:
        if executor is not None:
            executor.shutdown()
    for c in cases:
        if c.case_id in sim_failures:
            results += [RunResult(c.case_id, c.track.name, a, c.run_seed, False, "", 0.0,
                                  error=f"simulation failed: {sim_failures[c.case_id].strip().splitlines()[-1]}")
                        for a in algorithms]
    order = {c.case_id: i for i, c in enumerate(cases)}
    results.sort(key=lambda r: (order[r.case_id], list(algorithms).index(r.algorithm)))
    bars = check_bars(results, algorithms)
    info = SuiteInfo(str(node), _sha256_or_empty(str(node)), setup.config, _sha256_or_empty(setup.config),
                     len({c.track.name for c in cases if c.track.kind == "generated"}),
                     len({c.track.name for c in cases if c.track.kind == "public"}),
                     max(Counter(c.track.name for c in cases).values(), default=0),
                     cases[0].laps if cases else 0, tuple(algorithms), setup.drift_params, list(skipped),
                     sorted(sim_failures.items()))
    write_outputs(results, bars, info, suite_dir, plots, t0)
    return RobustResult(results, bars, info, suite_dir)


def write_outputs(results: Sequence[RunResult], bars: Sequence[Bar], info: SuiteInfo, suite_dir: Path, plots: bool,
                  t0: float) -> None:
    """runs.csv, the plots, then summary.md (last: it names the plots and the wall time)."""
    write_runs_csv(results, suite_dir / "runs.csv")
    if plots and any(r.ok for r in results):
        info.plots = write_suite_plots(results, info.algorithms, suite_dir, info.drift_params.converged_m)
    info.map_plots = [os.path.relpath(r.map_png, suite_dir) for r in results if r.ok and r.map_png]
    info.wall_s = time.perf_counter() - t0
    (suite_dir / "summary.md").write_text(summary_markdown(info, results, bars))


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m harness suite --robust", description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", type=int, default=DEFAULT_N_TRACKS, help="generated tracks (default 20)")
    ap.add_argument("--length-min-m", type=float, default=LENGTH_MIN_M, help="shortest generated track")
    ap.add_argument("--length-span-m", type=float, default=LENGTH_SPAN_M,
                    help="generated lengths: min + (i*137) %% span (default 300-800 m)")
    ap.add_argument("--public-dir", type=Path, default=DEFAULT_PUBLIC_DIR)
    ap.add_argument("--no-public", action="store_true", help="generated tracks only")
    ap.add_argument("--seeds", type=int, default=DEFAULT_SEEDS_PER_TRACK, help="runs (randomised cars) per track")
    ap.add_argument("--laps", type=int, default=DEFAULT_LAPS)
    ap.add_argument("--algorithms", default=",".join(DEFAULT_ALGORITHMS))
    ap.add_argument("--node", type=Path, default=None, help="default: $CS_BUILD_DIR or build/, firmware/coneslam-node")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help="node config for every run ('none': built-in)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--jobs", "--workers", dest="jobs", type=int, default=None,
                    help="processes (default: the CPU count; 0 = inline)")
    ap.add_argument("--segment-m", type=float, default=drift.DriftParams.segment_m)
    ap.add_argument("--step-m", type=float, default=drift.DriftParams.step_m)
    ap.add_argument("--converged-m", type=float, default=drift.DriftParams.converged_m)
    ap.add_argument("--radius", type=float, default=0.5, help="match radius in metres")
    ap.add_argument("--map-plots", type=int, default=3, help="map plots for the first N cases")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--reuse-runs", action="store_true", help="keep run dirs that already have meta.json")
    ap.add_argument("--timeout", type=float, default=NODE_TIMEOUT_S, help="per node replay, seconds")
    ap.add_argument("--fail-on-bars", action="store_true", help="exit 3 when a bar is not met")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    from harness.node import NodeError, node_binary

    try:
        node = args.node if args.node is not None else node_binary()
        tracks = generated_tracks(args.tracks, args.length_min_m, args.length_span_m)
        skipped: list[tuple[str, str]] = []
        if not args.no_public:
            public, skipped = public_tracks(args.public_dir)
            tracks += public
            for f, why in skipped:
                print(f"robust: skipping public track {f}: {why}")
        cases = make_cases(tracks, args.seeds, args.laps, args.out)
        config = None if args.config == "none" else str(Path(args.config).resolve())
        params = drift.DriftParams(args.segment_m, args.step_m, args.converged_m)
        setup = NodeSetup(str(Path(node).resolve()), config, args.timeout, args.radius, params)
        algorithms = [a.strip() for a in args.algorithms.split(",") if a.strip()]
        print(f"robust: {len(cases)} cases x {len(algorithms)} algorithms into {args.out}")
        res = run_robust(cases, algorithms, setup, args.out, args.jobs, 0 if args.no_plots else args.map_plots,
                         not args.no_plots, args.reuse_runs, skipped)
    except (RobustError, NodeError) as e:
        print(f"robust: {e}", file=sys.stderr)
        return 2
    for b in res.bars:
        print(f"bar ({b.bar}) {b.algorithm}: {_met(b.met).strip('*')}: {b.text}")
    n_failed = sum(1 for r in res.results if not r.ok)
    print(f"wrote {args.out / 'summary.md'}, runs.csv" + ("" if args.no_plots else " and plots")
          + f" ({res.info.wall_s:.0f} s)")
    if n_failed:
        print(f"{n_failed} run(s) failed; see 'Failed runs' in the summary", file=sys.stderr)
        return 1
    return 3 if args.fail_on_bars and any(b.met is False for b in res.bars) else 0


if __name__ == "__main__":
    sys.exit(main())
