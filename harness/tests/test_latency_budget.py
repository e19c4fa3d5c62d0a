"""The latency budget check (scripts/latency-budget.sh, harness/latency_budget.py) covers the back-end's
work: its runs are closed tracks driven two laps, each replay must show a closure and an adoption, and the
frames while the back-end was CLOSING (and every frame that ran a solver slice) are reported apart.

The budget itself is not asserted here (a loaded CI host is no place to judge 5 ms); the script does
that on a quiet host. Logs: the replays are left in pytest's tmp_path (printed on failure).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from harness import latency_budget as lb
from harness.node import REPO_ROOT
from harness.track import is_closed, load_track


def test_budget_runs_are_closed_tracks_driven_twice() -> None:
    for r in lb.RUNS:
        assert r.laps >= 2, r
        assert is_closed(load_track(r.track)), r


def _prepared(out: Path, closed_lap_run: Path) -> None:
    """The session's Autocross two-lap run where measure() looks for it (it is the same simulation)."""
    (autocross,) = [r for r in lb.RUNS if r.name == "autocross"]
    assert (autocross.seed, autocross.laps) == (1, 2)
    shutil.copytree(closed_lap_run, out / f"{autocross.name}_s{autocross.seed}_l{autocross.laps}")


def test_budget_run_closes_and_reports_closing_frames(closed_lap_run: Path, build_dir: Path, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("CS_BUILD_DIR", str(build_dir))
    _prepared(tmp_path, closed_lap_run)
    lb.main(["--runs", "autocross", "--out", str(tmp_path), "--algorithms", "fastslam2,ekf"])
    text = capsys.readouterr().out
    print(text)
    assert "did not close" not in text and "while CLOSING" in text, text
    rows = lb.measure([r for r in lb.RUNS if r.name == "autocross"], tmp_path, ["fastslam2"],
                      REPO_ROOT / "config" / "coneslam.ini", progress=lambda _m: None)
    (f,) = rows
    assert f.closed and f.closures_accepted == 1 and f.adoptions >= 1 and f.mode == "LOCALISING", f
    assert 1 < f.closing_frames <= f.solve_frames < f.frames, f
    assert 0 < f.closing_max_us <= f.solve_max_us <= f.max_us, f


def test_budget_fails_when_the_run_does_not_close(closed_lap_run: Path, build_dir: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The back-end switched off: no closure, so the check fails whatever the latency."""
    monkeypatch.setenv("CS_BUILD_DIR", str(build_dir))
    _prepared(tmp_path, closed_lap_run)
    ini = (REPO_ROOT / "config" / "coneslam.ini").read_text()
    assert "\nbe_enabled = 1\n" in ini
    cfg = tmp_path / "no_backend.ini"
    cfg.write_text(ini.replace("\nbe_enabled = 1\n", "\nbe_enabled = 0\n"))
    assert lb.main(["--runs", "autocross", "--out", str(tmp_path), "--config", str(cfg)]) == 1
    text = capsys.readouterr().out
    assert "autocross/fastslam2: the back-end did not close the lap (closures_accepted 0, adoptions 0" in text, text


def _stats(max_us: float) -> dict:
    """stats.json as figures() reads it, with this worst case (the closure's figures fixed)."""
    return {"latency_us": {"count": 100, "median": 300.0, "p99": 900.0, "max": max_us},
            "closing_latency_us": {"count": 5, "max": 1500.0}, "solve_latency_us": {"count": 9, "max": 1800.0},
            "backend": {"closures_accepted": 1, "adoptions": 1, "mode": "LOCALISING"}}


def test_a_preempted_frame_is_replayed_and_a_real_overrun_fails(tmp_path: Path) -> None:
    """Over the budget: replayed (up to ATTEMPTS), judged by the best attempt, every attempt reported. A
    spike in one attempt passes on the next; an overrun in every attempt (the same deterministic work
    each time) stays over; within the budget at once: one replay only."""
    def replay_with(maxima: list[float]) -> tuple[list[int], Callable[[int], tuple[Path, dict]]]:
        calls: list[int] = []

        def replay(k: int) -> tuple[Path, dict]:
            calls.append(k)
            return tmp_path, _stats(maxima[k])
        return calls, replay

    calls, replay = replay_with([6024.3, 2820.1, 9999.0])
    f = lb.best_attempt("gen_1000", "fastslam2", replay, 5000.0)
    assert calls == [0, 1] and f.max_us == 2820.1 and f.attempts_max_us == (6024.3, 2820.1), f
    calls, replay = replay_with([7000.0, 6500.0, 6800.0])
    f = lb.best_attempt("gen_1000", "fastslam2", replay, 5000.0)
    assert calls == [0, 1, 2] and f.max_us == 6500.0 and f.max_us > 5000.0, f
    calls, replay = replay_with([3000.0, 1.0, 1.0])
    f = lb.best_attempt("gen_1000", "fastslam2", replay, 5000.0)
    assert calls == [0] and f.attempts_max_us == (3000.0,), f
    calls, replay = replay_with([7000.0, 1.0, 1.0])
    f = lb.best_attempt("gen_1000", "fastslam2", replay, None)  # no budget: one replay, as measured
    assert calls == [0] and f.max_us == 7000.0, f
