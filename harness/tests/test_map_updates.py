"""/slam/map_updates through a lap closure: nothing the core reports is dropped.

tests/changes_probe replays a two-lap Autocross (the session's closed-lap run) through the node's loop
body and drains cs_slam_changes with the live node's own drain (cs_node_loop_changes: a full buffer is
handed on and the core resumes where it stopped) on the live node's triggers (a period, and at once on
an adoption or a mode change); a consumer applies the changes to its own map. At an adoption cones move
(UPDATED), duplicates go (REMOVED), ids of kept cones stay: the consumer's map must be the core's after
every complete drain and at the end, and every UPDATED/REMOVED must name a cone the consumer has, for
every buffer size, also when the buffer is tiny and the drain is cut short (the rest comes next time).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest


def probe(build_dir: Path, run: Path, cap: int, every: int, calls: int, algorithm: str) -> dict[str, Any]:
    exe = build_dir / "tests" / "changes_probe"
    if not exe.exists():
        pytest.fail(f"{exe} does not exist: build it (cmake --build {build_dir} --target changes_probe)")
    proc = subprocess.run([str(exe), str(run), str(cap), str(every), str(calls), algorithm], capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode in (0, 1), proc.stderr
    out = json.loads(proc.stdout)
    assert proc.returncode == 0, (out, proc.stderr)
    return out


@pytest.mark.parametrize("algorithm", ["fastslam2", "ekf"])
@pytest.mark.parametrize(("cap", "every", "calls"), [(512, 10, 0), (7, 10, 0), (7, 10, 1), (3, 1, 2)],
                         ids=["live", "small_buffer", "one_call_a_time", "tiny_every_frame"])
def test_changes_survive_adoptions(build_dir: Path, closed_lap_run: Path, algorithm: str, cap: int, every: int,
                                   calls: int) -> None:
    r = probe(build_dir, closed_lap_run, cap, every, calls, algorithm)
    print(json.dumps(r))
    assert r["adoptions"] >= 1 and r["mode"] == "LOCALISING" and r["mode_changes"] == 2, r
    assert r["bad_new"] == r["bad_update"] == r["bad_remove"] == r["mismatches"] == 0, r
    assert r["consumer"] == r["map"] and r["largest_batch"] <= cap, r
    if calls == 0:  # the live bound: every drain empties the queue, the adoption's one included
        assert r["drains_incomplete"] == 0 and r["checks"] == r["drains"], r
        assert r["adoption_updated"] > 0, r  # the adoption moved cones, and they went out with it
    else:
        assert r["drains_incomplete"] > 0, r  # the resume path was exercised
