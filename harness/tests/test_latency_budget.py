"""The latency budget check (scripts/latency-budget.sh, harness/latency_budget.py) covers the back-end's
work: its runs are closed tracks driven two laps, each replay must show a closure and an adoption, and the
frames while the back-end was CLOSING (and every frame that ran a solver slice) are reported apart.

The budget itself is not asserted here (a loaded CI host is no place to judge 5 ms); the script does
that on a quiet host. Logs: the replays are left in pytest's tmp_path (printed on failure).
"""

from __future__ import annotations

import shutil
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
