"""The harness issue's accuracy bars, end to end: simulate each thesis track with the thesis's noise
for SEEDS seeds, replay FastSLAM 2.0 and EKF SLAM through coneslam-node, evaluate, and check
harness/bars.py. The table of every figure is written to out/accuracy/summary.md (and printed at the end
of the pytest run) whether the bars are met or not.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from harness import bars, evaluate
from harness.node import REPO_ROOT, node_binary, run_replay
from harness.suite import make_run

TRACKS = ("acceleration", "wide", "simple0", "skidpad", "autocross")
ALGORITHMS = ("fastslam2", "ekf")
SEEDS = int(os.environ.get("CS_ACCURACY_SEEDS", "10"))
OUT = REPO_ROOT / "out" / "accuracy"
_CHECKS: list[bars.BarCheck] = []


def _record(args: tuple[str, int, str]) -> str:
    track, seed, run_dir = args
    if not (Path(run_dir) / "meta.json").exists():
        make_run(REPO_ROOT / "tracks" / f"{track}.csv", seed, run_dir)
    return run_dir


@pytest.fixture(scope="session")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int], Path]:
    base = tmp_path_factory.mktemp("accuracy_runs")
    jobs = [(t, s, str(base / f"{t}_s{s}")) for t in TRACKS for s in range(SEEDS)]
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 2) as ex:
        list(ex.map(_record, jobs))
    return {(t, s): Path(d) for t, s, d in jobs}



@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("track", TRACKS)
def test_accuracy_bar(runs: dict[tuple[str, int], Path], build_dir: Path, track: str, algorithm: str) -> None:
    node = node_binary(build_dir)
    summaries = []
    for seed in range(SEEDS):
        out = OUT / f"{track}_s{seed}" / algorithm
        run_replay(runs[(track, seed)], out, algorithm=algorithm, seed=seed, node=node)
        rm = evaluate.evaluate_run(runs[(track, seed)], out, algorithm=algorithm, write_plots=False)
        summaries.append(rm.summary())
    check = bars.check(track, algorithm, summaries)
    _CHECKS.append(check)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "summary.md").write_text(bars.table(_CHECKS) + "\n")
    assert check.met, f"{track}/{algorithm}: " + "; ".join(check.failures) + f" (per-run outputs in {OUT})"
