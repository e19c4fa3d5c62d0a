"""The end of a replay finishes the back-end: a closure at the return of a one-lap run (the thesis's test
cases are one lap) starts a solve that the remaining frames cannot complete in their per-frame slices; the
node then runs it to its end (cs_slam_finish) and adopts it, so the final map is the corrected one.
Before, the run ended CLOSING with the front end's map: thesis Autocross, 10 seeds, FastSLAM 124.3 -> 140.3
and EKF SLAM 193.9 -> 202.8 cones within 0.5 m on average (harness suite --tracks autocross --seeds 0-9)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from harness.node import node_binary, run_replay
from harness.suite import make_run

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def one_lap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(REPO_ROOT / "tracks" / "autocross.csv", 1, tmp_path_factory.mktemp("one_lap") / "run", laps=1)


@pytest.mark.parametrize("algorithm", ["fastslam2", "ekf"])
def test_a_closing_solve_is_finished_at_the_end(one_lap: Path, build_dir: Path, tmp_path: Path,
                                                 algorithm: str) -> None:
    out = tmp_path / algorithm
    r = run_replay(one_lap, out, algorithm=algorithm, seed=1, node=node_binary(build_dir))
    be = r.stats["backend"]
    with (out / "events.csv").open(newline="") as f:
        events = [(int(e["stamp_us"]), e["event"], e["detail"]) for e in csv.DictReader(f)]
    with (out / "poses.csv").open(newline="") as f:
        last_pose_us = round(float(list(csv.DictReader(f))[-1]["t"]) * 1e6)
    closures = [t for t, e, _ in events if e == "closure"]
    adoptions = [t for t, e, _ in events if e == "adoption"]
    assert len(closures) == 1, f"the return to the start closes the lap: {events}"
    assert be["adoptions"] >= 1 and be["mode"] == "LOCALISING", be
    assert adoptions and adoptions[-1] >= closures[0], events
    assert abs(adoptions[-1] - last_pose_us) <= 1, "the finishing adoption is stamped with the last frame"
    assert [d for _, e, d in events if e == "mode"][-1] == "LOCALISING"
