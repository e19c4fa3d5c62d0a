"""The robustness bars (harness/robust.py) on a CI subset: CI_TRACKS generated tracks of 300-400 m the
node was never tuned on, one randomised car each, CI_LAPS laps, both algorithms, the default config;
simulated once per session (fixture ``ci_suite``), every figure in out/robust-ci/summary.md.

Bars measured NOT met are strict xfails whose reason carries the measured figure (MEASURED below): the
bar is not loosened, the run still happens, and the day it is met the test XPASSes, which fails the
suite until the mark goes. The figures are deterministic (the harness and the node are bit-exact), so
the marks are stable; when the core changes, re-measure (``pytest harness/tests/test_robust.py`` prints
each bar's figures on failure, and out/robust-ci/summary.md has them all) and update MEASURED.
The full suite (20 generated + the public closed tracks, 3 laps) is scripts/robust-suite.sh.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from harness import robust, suite
from harness.node import REPO_ROOT, node_binary

CI_TRACKS = 7
CI_LAPS = 2
CI_LENGTH_MIN_M = 300.0
CI_LENGTH_SPAN_M = 100.0  # 300-400 m
ALGORITHMS = ("fastslam2", "ekf")
OUT = REPO_ROOT / "out" / "robust-ci"

# The CI subset's measured figures per (bar, algorithm): "met" decides the strict xfail, "figures" is what
# the reason carries (median over the subset; worst run in brackets). Measured with the core at commit
# 71ef81e (f03e583 gave the same met/not-met, with fastslam2 (b) 0.986 x DR and ekf (b) 0.295 x DR); the EKF
# figures again after its delayed initialisation (ekf (b) 0.190 -> 0.194 x DR).
MEASURED: dict[tuple[str, str], dict[str, object]] = {
    ("a", "fastslam2"): {"met": True, "figures": "DR after convergence: median 0.248 %, 0.294 deg/100 m "
                                                 "(worst run 0.744 %, 1.281 deg/100 m)"},
    ("a", "ekf"): {"met": True, "figures": "DR after convergence: median 0.239 %, 0.296 deg/100 m "
                                           "(worst run 0.730 %, 1.267 deg/100 m)"},
    ("b", "fastslam2"): {"met": False, "figures": "first lap: median 0.170 % of the lap (<= 0.5 % met) but 0.881 x "
                                                  "dead reckoning (> 0.5 x) (worst run 0.385 %, 2.11 x DR)"},
    ("b", "ekf"): {"met": True, "figures": "first lap: median 0.036 % of the lap, 0.194 x dead reckoning "
                                           "(worst run 0.074 %, 0.433 x DR)"},
}


def _bar_case(bar: str, algorithm: str) -> object:
    m = MEASURED[(bar, algorithm)]
    marks = [] if m["met"] else [pytest.mark.xfail(strict=True, reason=f"bar not met: {m['figures']}")]
    return pytest.param(algorithm, marks=marks, id=algorithm)


@pytest.fixture(scope="session")
def ci_suite(build_dir: Path) -> robust.RobustResult:
    """The CI subset, simulated and replayed once for every test here (its wall time is printed)."""
    tracks = robust.generated_tracks(CI_TRACKS, CI_LENGTH_MIN_M, CI_LENGTH_SPAN_M)
    cases = robust.make_cases(tracks, 1, CI_LAPS, OUT)
    setup = robust.NodeSetup(str(node_binary(build_dir)), str(robust.DEFAULT_CONFIG))
    t0 = time.perf_counter()
    res = robust.run_robust(cases, ALGORITHMS, setup, OUT, map_plots=1)
    print(f"\nrobust CI subset: {len(res.results)} runs in {time.perf_counter() - t0:.1f} s; {OUT / 'summary.md'}")
    return res


# --------------------------------------------------------------------------------------- the cases


def test_cases_avoid_the_tuning_seeds_and_span_the_lengths() -> None:
    tracks = robust.generated_tracks(robust.DEFAULT_N_TRACKS)
    cases = robust.make_cases(tracks, 2, 3, "/nonexistent")
    seeds = [c.run_seed for c in cases] + [t.gen_seed for t in tracks]
    assert not set(seeds) & set(robust.TUNING_SEEDS)
    assert len({c.run_seed for c in cases}) == len(cases)
    lengths = [t.length_m for t in tracks if t.length_m is not None]
    assert len(lengths) == len(tracks)
    assert all(300.0 <= x < 800.0 for x in lengths) and max(lengths) - min(lengths) > 300.0
    assert [c.run_seed for c in cases[:2]] == [2000, 3000]
    with pytest.raises(robust.RobustError):
        robust.make_cases([robust.TrackSpec("x", "generated", 0, gen_seed=100, length_m=300.0)], 1, 1, "/x")


def test_public_tracks_keep_the_loops_and_say_why_not() -> None:
    specs, skipped = robust.public_tracks()
    names = {s.name for s in specs}
    assert "eufs_small_track" in names and "eufs_FSDS_Training" in names
    assert any(s.infer_start for s in specs if s.name == "eufs_track_created")
    why = dict(skipped)
    assert "open" in why["eufs/acceleration.csv"] and "open" in why["fssim/acceleration.yaml"]
    assert "figure of eight" in why["eufs/skidpad.csv"]


def test_suite_delegates_robust() -> None:
    with pytest.raises(SystemExit) as e:
        suite.main(["--robust", "--help"])
    assert e.value.code == 0


def test_true_calibration_in_the_nodes_terms() -> None:
    meta = {"vehicle": {"track_width_m": 1.2},
            "calibration": {"steer_offset_rad": 0.01, "understeer_rad_per_mps2": 0.002, "gyro_bias_radps": 0.001,
                            "gyro_bias_end_radps": 0.0012, "wheel_radius_error_frac": 0.01,
                            "wheel_radius_spread_frac": [0.0, 0.0, 0.0, 0.0]}}
    t = robust.true_calibration(meta)
    assert t["true_gyro_bias_end_radps"] == 0.0012
    assert t["true_wheel_diff_scale"] == pytest.approx(1.0 / 1.01 - 1.0)
    assert t["true_wheel_diff_offset_radpm"] == 0.0


def test_a_failing_case_is_reported_and_the_suite_goes_on(build_dir: Path, tmp_path: Path) -> None:
    """A track that cannot load fails its simulation; a run dir the node cannot read fails its replay:
    both are listed (summary.md, runs.csv), neither stops the suite nor counts in a median."""
    setup = robust.NodeSetup(str(node_binary(build_dir)), str(robust.DEFAULT_CONFIG), timeout_s=30.0)
    bad = robust.TrackSpec("missing", "public", 0, path=str(tmp_path / "no_such_track.csv"))
    res = robust.run_robust(robust.make_cases([bad], 1, 1, tmp_path), ALGORITHMS, setup, tmp_path, jobs=0,
                            plots=False)
    assert [r.ok for r in res.results] == [False, False]
    assert all(b.met is False for b in res.bars if b.bar in "ab")
    text = (tmp_path / "summary.md").read_text()
    assert "Simulations that failed" in text and "missing_s2500" in text
    assert "missing_s2500" in (tmp_path / "runs.csv").read_text()
    empty = robust.Case(bad, 2500, 1, str(tmp_path / "empty_run"), str(tmp_path / "empty_dr"))
    Path(empty.run_dir).mkdir()
    r = robust.run_case(robust.RunJob(empty, "ekf", str(tmp_path / "out_empty"), setup))
    assert not r.ok and r.error


# ------------------------------------------------------------------------------------ the CI subset


def test_ci_runs_all_ran(ci_suite: robust.RobustResult) -> None:
    failed = [f"{r.case_id}/{r.algorithm}: {r.error.strip().splitlines()[0]}" for r in ci_suite.results if not r.ok]
    assert not failed, failed
    assert len(ci_suite.results) == CI_TRACKS * len(ALGORITHMS)
    for name in ("summary.md", "runs.csv", "error_over_distance.png", "dr_drift.png", "first_lap.png"):
        assert (OUT / name).is_file(), name
    assert all(r.row["dr_rpe_after_n_segments"] > 0 for r in ci_suite.results)


def test_ci_figures_are_deterministic(ci_suite: robust.RobustResult, build_dir: Path, tmp_path: Path) -> None:
    """The same run replayed again gives the same figures (everything but the host's latencies)."""
    first = ci_suite.results[0]
    case = next(c for c in robust.make_cases(robust.generated_tracks(1, CI_LENGTH_MIN_M, CI_LENGTH_SPAN_M), 1,
                                             CI_LAPS, OUT) if c.case_id == first.case_id)
    job = robust.RunJob(case, first.algorithm, str(tmp_path / "again"),
                        robust.NodeSetup(str(node_binary(build_dir)), str(robust.DEFAULT_CONFIG)))
    again = robust.run_case(job)
    assert again.ok, again.error
    for k, v in first.row.items():
        if "latency" in k:
            continue
        w = again.row[k]
        same = (isinstance(v, float) and isinstance(w, float) and math.isnan(v) and math.isnan(w)) or v == w
        assert same, f"{k}: {v!r} then {w!r}"


@pytest.mark.parametrize("algorithm", [_bar_case("a", a) for a in ALGORITHMS])
def test_bar_a_dead_reckoning_drift_after_convergence(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """(a) DR after calibration converged: <= 1 % of distance and <= 1 deg/100 m, median over the suite."""
    bar = ci_suite.bar("a", algorithm)
    assert bar.met, bar.text


@pytest.mark.parametrize("algorithm", [_bar_case("b", a) for a in ALGORITHMS])
def test_bar_b_first_lap_end_error(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """(b) SLAM first-lap end error <= 0.5 % of the lap and <= half of DR's, median over the suite."""
    bar = ci_suite.bar("b", algorithm)
    assert bar.met, bar.text


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_bar_c_latency_worst_case_reported(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """(c) the per-frame latency worst case is reported (host wall clock: not a pass/fail figure here;
    scripts/latency-budget.sh checks the budget on a quiet host)."""
    bar = ci_suite.bar("c", algorithm)
    assert bar.met is None
    assert bar.figures["max_worst_us"] > 0 and math.isfinite(bar.figures["p99_worst_us"]), bar.text
    assert bar.text in (OUT / "summary.md").read_text()


# ------------------------------------------------------------ issue 9: lap closure and the corrected map
# On the same CI subset: the closure accepted in every run, the map (>= 98 % of the cones within 0.5 m,
# no off-side cone apart from the 1 m-spaced small orange ones) and the pose (RMSE <= 0.2 m over the run).
# Figures measured on this subset are in MEASURED_MAP; a bar not met is a strict xfail carrying them.
MEASURED_MAP: dict[tuple[str, str], dict[str, object]] = {
    ("closure", "fastslam2"): {"met": True, "figures": "7 of 7 runs closed and adopted"},
    ("closure", "ekf"): {"met": True, "figures": "7 of 7 runs closed and adopted"},
    ("map", "fastslam2"): {"met": False, "figures": "in radius per run 0.429-0.993 (median 0.774), off side 2-131; "
                                                    "0 of 7 runs >= 0.98 with 0 off side (after a rigid fit median "
                                                    "0.993: the maps are turned about the start by 0.1-0.5 deg)"},
    ("map", "ekf"): {"met": False, "figures": "in radius per run 0.474-0.994 (median 0.942), off side 1-80; "
                                              "0 of 7 runs >= 0.98 with 0 off side (after a rigid fit median 1.000, "
                                              "worst 0.985)"},
    ("pose", "fastslam2"): {"met": False, "figures": "pose RMSE per run 0.41-1.70 m (median 0.59 m)"},
    ("pose", "ekf"): {"met": False, "figures": "pose RMSE per run 0.42-1.20 m (median 0.51 m)"},
}


def _map_case(bar: str, algorithm: str) -> object:
    m = MEASURED_MAP.get((bar, algorithm), {"met": True, "figures": ""})
    marks = [] if m["met"] else [pytest.mark.xfail(strict=True, reason=f"bar not met: {m['figures']}")]
    return pytest.param(algorithm, marks=marks, id=algorithm)


def _runs(ci_suite: robust.RobustResult, algorithm: str) -> list[robust.RunResult]:
    runs = [r for r in ci_suite.results if r.algorithm == algorithm and r.ok]
    assert runs, f"no {algorithm} run"
    return runs


def _backend(run: robust.RunResult) -> dict[str, object]:
    import json

    return dict(json.loads((Path(run.out_dir) / "slam" / "stats.json").read_text()).get("backend", {}))


@pytest.mark.parametrize("algorithm", [_map_case("closure", a) for a in ALGORITHMS])
def test_bar_closure_accepted_in_every_run(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """Every run (closed track, 2+ laps) accepts exactly one closure and adopts the corrected map."""
    figs = [(r.case_id, _backend(r)) for r in _runs(ci_suite, algorithm)]
    bad = [(c, b.get("closures_accepted"), b.get("adoptions")) for c, b in figs
           if b.get("closures_accepted") != 1 or not b.get("adoptions")]
    assert not bad, f"runs without one closure and an adoption (case, closures, adoptions): {bad}"


@pytest.mark.parametrize("algorithm", [_map_case("map", a) for a in ALGORITHMS])
def test_bar_map_within_half_a_metre(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """>= 98 % of the cones within 0.5 m and no off-side cone (small orange apart), in every run."""
    rows = [(r.case_id, r.row["n_in_radius"] / r.row["n_true"], r.row["n_off_side_except_orange"])
            for r in _runs(ci_suite, algorithm)]
    text = ", ".join(f"{c}: {f:.3f} / {o}" for c, f, o in rows)
    assert all(f >= 0.98 and o == 0 for _, f, o in rows), f"in radius / off side per run: {text}"


@pytest.mark.parametrize("algorithm", [_map_case("pose", a) for a in ALGORITHMS])
def test_bar_pose_rmse_over_the_run(ci_suite: robust.RobustResult, algorithm: str) -> None:
    """Pose RMSE <= 0.2 m over the whole run, in every run."""
    rows = [(r.case_id, r.row["pose_rmse_m"]) for r in _runs(ci_suite, algorithm)]
    text = ", ".join(f"{c}: {v:.2f} m" for c, v in rows)
    assert all(v <= 0.2 for _, v in rows), f"pose RMSE per run: {text}"
