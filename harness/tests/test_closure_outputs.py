"""A replay through a lap closure (Autocross, two laps, both algorithms) as the node's outputs show it.

- events.csv (stamp_us,event,detail): the back-end's mode at the first frame and at every change, each
  accepted closure, each adoption of a corrected map; the modes run MAPPING -> CLOSING -> LOCALISING, the
  closure and the first adoption sit on the frames where the mode changed, and the stamps agree with
  stats.json's backend block and with poses.csv (whose columns stay t,x,y,yaw: the golden files).
- stats.json's closing_latency_us counts exactly the frames from the closure's to the adoption's (the
  frames in mode CLOSING), solve_latency_us every frame that ran a solver slice.
- export-bag's /slam/status carries the back-end's mode and closure from stats.json.

Logs: the replays are left in pytest's tmp_path (printed on failure).
"""

from __future__ import annotations

import csv
from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest

from harness.node import run_replay


@pytest.fixture(scope="module", params=["fastslam2", "ekf"])
def replay(request: pytest.FixtureRequest, closed_lap_run: Path, build_dir: Path,
           tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp(f"closure_{request.param}")
    node = run_replay(closed_lap_run, out, algorithm=request.param, seed=1,
                      node=build_dir / "firmware" / "coneslam-node")
    return out, node.stats


def events(out: Path) -> list[tuple[int, str, str]]:
    with (out / "events.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["stamp_us", "event", "detail"]
    assert all(len(r) == 3 for r in rows[1:]), rows
    return [(int(r[0]), r[1], r[2]) for r in rows[1:]]


def pose_stamps_us(out: Path) -> list[int]:
    lines = (out / "poses.csv").read_text().splitlines()
    assert lines[0] == "t,x,y,yaw"  # the golden files' format, unchanged
    return [int(Decimal(line.split(",", 1)[0]) * 1_000_000) for line in lines[1:]]


def test_events_show_mapping_closing_then_localising(replay: tuple[Path, dict[str, Any]]) -> None:
    out, stats = replay
    be = stats["backend"]
    ev = events(out)
    stamps = pose_stamps_us(out)
    where = f"({out})"
    assert [d for _, e, d in ev if e == "mode"] == ["MAPPING", "CLOSING", "LOCALISING"], where
    assert be["mode"] == "LOCALISING" and be["closures_accepted"] == 1 and be["adoptions"] >= 1, where
    assert ev[0] == (stamps[0], "mode", "MAPPING"), where
    assert [t for t, _, _ in ev] == sorted(t for t, _, _ in ev) and {t for t, _, _ in ev} <= set(stamps), where
    assert {e for _, e, _ in ev} <= {"mode", "closure", "adoption", "solve_abandoned"}, where
    (closure,) = [(t, d) for t, e, d in ev if e == "closure"]
    assert closure[0] == be["closure_stamp_us"], where
    assert f"matches={be['closure_matches']} " in closure[1] and "accepted=1 " in closure[1], where
    mode_at = {d: t for t, e, d in ev if e == "mode"}
    assert mode_at["CLOSING"] == closure[0], where
    adoptions = [(t, d) for t, e, d in ev if e == "adoption"]
    assert len(adoptions) == be["adoptions"], where
    assert [d.split()[0] for _, d in adoptions] == [f"adoptions={k}" for k in range(1, len(adoptions) + 1)], where
    assert adoptions[0][0] == mode_at["LOCALISING"] > closure[0], where
    assert adoptions[-1][0] == be["adopted_stamp_us"], where


def test_closing_frames_are_timed_apart(replay: tuple[Path, dict[str, Any]]) -> None:
    out, stats = replay
    be, lat = stats["backend"], stats["latency_us"]
    closing, solve = stats["closing_latency_us"], stats["solve_latency_us"]
    mode_at = {d: t for t, e, d in events(out) if e == "mode"}
    n_closing = sum(1 for t in pose_stamps_us(out) if mode_at["CLOSING"] <= t <= mode_at["LOCALISING"])
    assert closing["count"] == n_closing > 1, out
    # every frame that smoothed the closure ran a slice; the re-solves after it add theirs
    assert n_closing <= solve["count"] < lat["count"], out
    assert closing["max"] <= solve["max"] <= lat["max"], out
    assert be["slices"] >= 1 and be["frames_solving"] >= be["slices"], out


@pytest.mark.parametrize("replay", ["fastslam2"], indirect=True)  # one algorithm is enough for the export
def test_exported_status_carries_the_closure(replay: tuple[Path, dict[str, Any]], closed_lap_run: Path,
                                             tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from harness import bags

    out, stats = replay
    bags.export_bag(closed_lap_run, tmp_path / "bag", node_out=out)
    store = bags.make_typestore()
    with AnyReader([tmp_path / "bag"], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == "/slam/status"]
        status: Any  # a rosbags message, of a class the typestore builds at run time from coneslam_msgs
        (status,) = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    be = stats["backend"]
    assert status.backend_mode == status.BACKEND_LOCALISING and status.mode == status.MODE_REPLAY
    assert (status.closures_accepted, status.closures_rejected, status.closure_matches, status.adoptions) == (
        be["closures_accepted"], be["closures_rejected"], be["closure_matches"], be["adoptions"])
    assert (status.closure_stamp_us, status.adopted_stamp_us) == (be["closure_stamp_us"], be["adopted_stamp_us"])
    assert (status.closure_shift_m, status.closure_rot_rad, status.closure_rms_m) == (
        be["closure_shift_m"], be["closure_rot_rad"], be["closure_rms_m"])
