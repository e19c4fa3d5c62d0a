"""The fault bits of /slam/status, produced on the host through the replay path (no CAN needed).

The replay computes the same health word as the live node (firmware/loop/cs_health.c) after every input, on
the recorded arrival clock, and writes every change of it to faults.csv and a summary to stats.json. Each
test takes the golden run tests/golden/acceleration_s0, puts one fault into it mid-run (a gap in a
signal, a rejected frame, a bad stamp, a tiny map), and checks that the bit documented for it in
firmware/dds/idl/coneslam_msgs.idl is set while the condition holds and clear after, and that the map
output is unchanged where the fault does not touch the map. Bits only the live node can raise (CAN_DOWN,
LOOP_SLIP, DDS_WRITE) are in test_live.py (vcan, in the VM); NUMERIC is checked here only as "never
raised without numeric_failures" (no input found that makes the core's factorisation fail).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from harness import dds_types as dt
from harness.node import REPO_ROOT, run_replay

GOLDEN = REPO_ROOT / "tests" / "golden" / "acceleration_s0"
B = dt.StatusConstants
HOLD_S = 0.4  # two status periods at the default status_rate_hz = 5: how long an event bit stays set
T0 = 1702570000.0  # the golden run's clock origin


@dataclass
class Replay:
    out: Path
    stats: dict
    rows: list[tuple[float, int]]  # faults.csv: (t, word) at each change

    def word_at(self, t: float) -> int:
        """The health word in force at time t (the last change at or before t)."""
        w = 0
        for tt, ww in self.rows:
            if tt > t:
                break
            w = ww
        return w

    def spans(self, bit: int) -> list[tuple[float, float]]:
        """[set, cleared) intervals of one bit (cleared = inf while still set at the end)."""
        out, start = [], None
        for t, w in self.rows:
            if w & bit and start is None:
                start = t
            elif not w & bit and start is not None:
                out.append((start, t))
                start = None
        if start is not None:
            out.append((start, float("inf")))
        return out


def _replay(run_dir: Path, out: Path, algorithm: str = "fastslam2", config: str | None = None) -> Replay:
    cfg = None
    if config is not None:
        cfg = out.parent / f"{out.name}.ini"
        cfg.write_text(config)
    res = run_replay(run_dir, out, algorithm=algorithm, config=cfg)
    lines = (res.out_dir / "faults.csv").read_text().splitlines()
    assert lines[0] == "t,faults,names"
    rows = []
    for line in lines[1:]:
        t, word, names = line.split(",")
        w = int(word, 16)
        # The names column spells out the word, bit by bit, with the IDL's names.
        want = [k[len("FAULT_"):] for k, v in vars(B).items() if k.startswith("FAULT_") and w & v]
        assert sorted(names.split("|") if names else []) == sorted(want), line
        rows.append((float(t), w))
    return Replay(res.out_dir, json.loads((res.out_dir / "stats.json").read_text()), rows)


def _copy_golden(dst: Path) -> Path:
    dst.mkdir(parents=True)
    for name in ("can.log", "cones.jsonl", "meta.json", "track.csv"):
        shutil.copy(GOLDEN / name, dst / name)
    return dst


def _can_lines(run: Path) -> list[str]:
    return (run / "can.log").read_text().splitlines()


def _t_of_can(line: str) -> float:
    return float(line.split()[0].strip("()"))


def _drop_can(run: Path, ident: str, t_from: float, t_to: float) -> None:
    keep = [ln for ln in _can_lines(run) if not (f" {ident}#" in ln and t_from <= _t_of_can(ln) - T0 < t_to)]
    (run / "can.log").write_text("\n".join(keep) + "\n")


def _insert_can(run: Path, t_rel: float, frame: str) -> None:
    lines = _can_lines(run) + [f"({T0 + t_rel:.6f}) vcan0 {frame} R"]
    lines.sort(key=_t_of_can)
    (run / "can.log").write_text("\n".join(lines) + "\n")


def _cones(run: Path) -> list[dict]:
    return [json.loads(ln) for ln in (run / "cones.jsonl").read_text().splitlines()]


def _write_cones(run: Path, frames: list[dict]) -> None:
    frames.sort(key=lambda d: d["t_rx"])
    (run / "cones.jsonl").write_text("".join(json.dumps(d) + "\n" for d in frames))


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> Replay:
    return _replay(GOLDEN, tmp_path_factory.mktemp("health") / "golden")


def test_golden_run_health_and_outputs_unchanged(baseline: Replay) -> None:
    """The golden run, as committed: its map and path are still the expected bytes, and its health says
    what is true of it: silent before the first CAN frame and cone frame, its first cone frame rejected
    by the core (stamped before the first odometry), and all clear at the end."""
    exp = GOLDEN / "expected_fastslam2"
    for name in ("map.csv", "poses.csv"):
        assert (baseline.out / name).read_bytes() == (exp / name).read_bytes(), name
    first = baseline.rows[0][1]
    assert first & B.FAULT_CAN_SILENT and first & B.FAULT_WHEEL_SILENT and first & B.FAULT_PERCEPTION_SILENT
    assert baseline.stats["health"]["faults"] == 0 and baseline.rows[-1][1] == 0
    assert baseline.stats["counters"]["frames_rejected_stale"] == 1
    assert baseline.stats["health"]["bits"]["PERCEPTION_REJECTS"]["raised"] == 1
    # Nothing the run does not contain: no CAN rejects, no clock trouble, no full map, no numeric skips.
    for name in ("CAN_REJECTS", "CLOCK", "MAP_FULL", "NUMERIC", "CAN_DOWN", "LOOP_SLIP", "DDS_WRITE"):
        assert baseline.stats["health"]["bits"][name]["raised"] == 0, name
    # The word in stats.json is the last row of faults.csv; every bit ever set is in "seen".
    seen = 0
    for _t, w in baseline.rows:
        seen |= w
    assert baseline.stats["health"]["seen"] == seen


@pytest.mark.parametrize("ident,detail", [("525", B.FAULT_WHEEL_SILENT), ("523", B.FAULT_STEER_SILENT)])
def test_can_signal_silent_sets_and_clears(tmp_path: Path, baseline: Replay, ident: str, detail: int) -> None:
    """Wheel speeds (0x525) or steering (0x523) silent from 4 s to 6 s: CAN_SILENT and the detail bit
    are set once the silence passes [can] *_silence_ms (100 ms) and clear with the first frame after."""
    run = _copy_golden(tmp_path / "run")
    _drop_can(run, ident, 4.0, 6.0)
    r = _replay(run, tmp_path / "out")
    spans = [s for s in r.spans(detail) if s[0] > T0 + 1.0]
    assert len(spans) == 1, spans
    set_t, clear_t = spans[0][0] - T0, spans[0][1] - T0
    assert 4.09 <= set_t <= 4.25, set_t        # the last frame came before 4.0 s (100 Hz) + 100 ms
    assert 6.0 <= clear_t <= 6.05, clear_t     # the first frame back
    for t in (4.3, 5.0, 5.9):
        assert r.word_at(T0 + t) & B.FAULT_CAN_SILENT, t
    assert not r.word_at(T0 + 6.2) & (B.FAULT_CAN_SILENT | detail)
    assert r.stats["health"]["faults"] & (B.FAULT_CAN_SILENT | detail) == 0


def test_perception_silent_sets_and_clears(tmp_path: Path) -> None:
    """No cone frame from 5 s to 7 s: PERCEPTION_SILENT once [dds] perception_silence_ms (500 ms) has
    passed since the last accepted frame, clear with the first frame after."""
    run = _copy_golden(tmp_path / "run")
    frames = _cones(run)
    kept = [d for d in frames if not 5.0 <= d["t_rx"] - T0 < 7.0]
    _write_cones(run, kept)
    last_before = max(d["t_rx"] for d in kept if d["t_rx"] - T0 < 5.0) - T0
    first_after = min(d["t_rx"] for d in kept if d["t_rx"] - T0 >= 7.0) - T0
    r = _replay(run, tmp_path / "out")
    spans = [s for s in r.spans(B.FAULT_PERCEPTION_SILENT) if s[0] > T0 + 1.0]
    assert len(spans) == 1, spans
    set_t, clear_t = spans[0][0] - T0, spans[0][1] - T0
    # Evaluated at every input (CAN at 100 Hz): set within 10 ms of the timeout.
    assert last_before + 0.5 < set_t <= last_before + 0.52, (last_before, set_t)
    assert abs(clear_t - first_after) < 1e-6, (first_after, clear_t)
    assert not r.stats["health"]["faults"] & B.FAULT_PERCEPTION_SILENT


def test_can_rejects_set_for_the_hold_then_clear(tmp_path: Path, baseline: Replay) -> None:
    """A wheel-speed frame of the wrong length and one out of its DBC range at 5 s: CAN_REJECTS is set at
    5 s, for the hold (two status periods), and clear after; the map is the golden one (both frames are
    rejected before the core)."""
    run = _copy_golden(tmp_path / "run")
    _insert_can(run, 5.0005, "525#010203")
    _insert_can(run, 5.0006, "525#" + (2000).to_bytes(2, "little").hex().upper() * 4)
    r = _replay(run, tmp_path / "out")
    assert r.stats["can"]["rejected_length"] == 1 and r.stats["can"]["rejected_range"] == 1
    spans = r.spans(B.FAULT_CAN_REJECTS)
    assert len(spans) == 1, spans
    set_t, clear_t = spans[0][0] - T0, spans[0][1] - T0
    assert abs(set_t - 5.0005) < 1e-6
    assert HOLD_S < clear_t - 5.0006 <= HOLD_S + 0.011, clear_t  # cleared at the first input past the hold
    assert (r.out / "map.csv").read_bytes() == (baseline.out / "map.csv").read_bytes()


def test_perception_rejects_set_for_the_hold_then_clear(tmp_path: Path) -> None:
    """A cone frame stamped 0.2 s before the newest one (stale: the core rejects it; not old enough for
    CLOCK) at 6 s: PERCEPTION_REJECTS for the hold, then clear."""
    run = _copy_golden(tmp_path / "run")
    frames = _cones(run)
    at = next(d for d in frames if d["t_rx"] - T0 >= 6.0)
    stale = dict(at, t=at["t"] - 0.2, t_rx=at["t_rx"] + 0.001)
    _write_cones(run, frames + [stale])
    r = _replay(run, tmp_path / "out")
    assert r.stats["counters"]["frames_rejected_stale"] == 2  # the golden run's first frame is the other
    assert not r.spans(B.FAULT_CLOCK)
    spans = [s for s in r.spans(B.FAULT_PERCEPTION_REJECTS) if s[0] > T0 + 1.0]
    assert len(spans) == 1, spans
    assert abs(spans[0][0] - stale["t_rx"]) < 1e-6
    assert HOLD_S < spans[0][1] - stale["t_rx"] <= HOLD_S + 0.011
    assert not r.stats["health"]["faults"] & B.FAULT_PERCEPTION_REJECTS


def test_clock_set_by_a_stamp_far_from_the_node_clock(tmp_path: Path) -> None:
    """A cone frame received at 6 s but stamped 10 s in the future, and one stamped 10 s in the past at
    8 s: CLOCK is set at each for the hold, and clear after. (The future one also leads the odometry past
    the sync limit: the core rejects it. The old one is older than the newest frame: stale.)"""
    run = _copy_golden(tmp_path / "run")
    frames = _cones(run)
    a = next(d for d in frames if d["t_rx"] - T0 >= 6.0)
    b = next(d for d in frames if d["t_rx"] - T0 >= 8.0)
    fut = dict(a, t=a["t_rx"] + 10.0, t_rx=a["t_rx"] + 0.001)
    old = dict(b, t=b["t_rx"] - 10.0, t_rx=b["t_rx"] + 0.001)
    _write_cones(run, frames + [fut, old])
    r = _replay(run, tmp_path / "out")
    spans = r.spans(B.FAULT_CLOCK)
    assert len(spans) == 2, spans
    for (s, c), ev in zip(spans, (fut, old)):
        assert abs(s - ev["t_rx"]) < 1e-6 and HOLD_S < c - ev["t_rx"] <= HOLD_S + 0.011
    assert r.stats["counters"]["frames_rejected_future"] == 1
    assert not r.stats["health"]["faults"] & B.FAULT_CLOCK


def test_map_full_set_while_landmarks_find_no_slot(tmp_path: Path) -> None:
    """EKF with room for 8 landmarks on a track of ~45 cones: MAP_FULL is set exactly while new landmarks
    keep finding no slot (each rise of landmark_capacity_overflow holds it for two status periods)."""
    r = _replay(GOLDEN, tmp_path / "out", algorithm="ekf", config="[ekf]\nekf_max_landmarks = 8\n")
    overflow = r.stats["counters"]["landmark_capacity_overflow"]
    assert overflow > 0
    spans = r.spans(B.FAULT_MAP_FULL)
    assert spans and r.stats["health"]["bits"]["MAP_FULL"]["raised"] == len(spans)
    # The default capacity never fills on this run.
    ok = _replay(GOLDEN, tmp_path / "default", algorithm="ekf")
    assert ok.stats["counters"]["landmark_capacity_overflow"] == 0 and not ok.spans(B.FAULT_MAP_FULL)


def test_low_neff_follows_the_configured_floor(tmp_path: Path, baseline: Replay) -> None:
    """LOW_NEFF is N_eff after the newest frame below [fastslam] low_neff_ratio x particles: with the
    floor at 0 it never sets; at 1.0 it is set after almost every frame (N_eff < N unless the weights
    are equal); at the default 0.1 the golden run dips below once and recovers. EKF never sets it."""
    never = _replay(GOLDEN, tmp_path / "never", config="[fastslam]\nlow_neff_ratio = 0\n")
    assert not never.spans(B.FAULT_LOW_NEFF)
    always = _replay(GOLDEN, tmp_path / "always", config="[fastslam]\nlow_neff_ratio = 1\n")
    assert always.stats["health"]["seen"] & B.FAULT_LOW_NEFF
    assert always.rows[-1][1] & B.FAULT_LOW_NEFF
    spans = baseline.spans(B.FAULT_LOW_NEFF)
    assert len(spans) >= 1 and all(c < float("inf") for _s, c in spans)
    ekf = _replay(GOLDEN, tmp_path / "ekf", algorithm="ekf", config="[fastslam]\nlow_neff_ratio = 1\n")
    assert not ekf.spans(B.FAULT_LOW_NEFF)
    # The floor changes only the health word, never the map.
    assert (always.out / "map.csv").read_bytes() == (baseline.out / "map.csv").read_bytes()


def test_every_documented_bit_is_named_and_numbered_as_the_idl_says() -> None:
    """Every FAULT_ constant of the IDL is a bit the node computes (firmware/loop/cs_health.h has it, with the
    same value) and every bit the node computes is in the IDL."""
    idl = (REPO_ROOT / "firmware" / "dds" / "idl" / "coneslam_msgs.idl").read_text()
    documented = {m[0]: int(m[1]) for m in re.findall(r"const uint32 FAULT_(\w+) = (\d+);", idl)}
    header = (REPO_ROOT / "firmware" / "loop" / "cs_health.h").read_text()
    used = {m[0]: 1 << int(m[1]) for m in re.findall(r"#define CS_FAULT_(\w+) \(1u << (\d+)\)", header)}
    assert documented == used
    found = re.search(r"#define CS_FAULT_ALL (0x[0-9A-Fa-f]+)u", header)
    assert found is not None, "cs_health.h defines CS_FAULT_ALL"
    all_mask = int(found[1], 16)
    assert all_mask == sum(used.values())
