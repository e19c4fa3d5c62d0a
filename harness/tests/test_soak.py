"""The soak's short version (harness/soak.py; the hour is scripts/soak.sh): three minutes of Autocross laps
(four laps: the lap closes, is smoothed and adopted, then the back-end localises) replayed through the
node with the soak's probe preloaded. The same properties as the hour's bars: no RSS growth after the
first lap (pages locked in at start, as the live node does; as non-root, where mlockall is refused, the
growth may not pass the static state's size, which is what the first touch of it can add), no heap call
between the first and the last core call, the counters equal what went in and are far from wrapping,
and the frame update's p99 (the loop thread's CPU time, so a busy CI machine does not count) does not
drift. The drift bound here is 100 %, not the hour's 10 %: in a three-minute drive the lap closure's
smoothing runs through the middle windows (the first adoption comes at ~173 s) and the first third's
p99 is 40-70 % below the last's; the hour, where the closure is one window of twelve, judges the 10 %.
Takes ~30-60 s (most of it simulating the drive).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from harness import soak
from harness.node import node_binary

MINUTES = 3.0
DRIFT_BOUND = 1.0


def _bss_kb(exe: Path) -> int:
    """The .bss section's size (the node's static state), kB."""
    out = subprocess.run(["size", "-A", str(exe)], capture_output=True, text=True, check=True).stdout
    m = re.search(r"^\.bss\s+(\d+)", out, re.M)
    return int(m.group(1)) // 1024 if m else 0


def test_short_soak_holds_the_soak_bars(tmp_path: Path) -> None:
    r = soak.soak_replay(MINUTES, tmp_path, sample_s=0.05, window_s=30.0)
    report = soak.table(r)
    png = soak.plot(r, tmp_path / "soak-replay.png")
    print(report, f"\nplot: {png}")
    assert r.drive_s >= MINUTES * 60 - 5 and r.laps >= 3.5, report
    assert r.heap_calls_total > 0, "the probe counted nothing: is it preloaded?\n" + report
    assert r.heap_calls_loop == 0, report
    if r.mlock == 0:
        assert r.rss_growth_kb == 0, report
    else:
        assert r.rss_growth_kb <= _bss_kb(node_binary()), report
    assert not [c for c in r.counter_checks if c.startswith("FAIL")], report
    # The probe tells frame updates from odometry pushes by CPU time; on a loaded CI machine some pushes
    # run long enough to be taken for frames (seen: 2821 found for 2782, 1.4 %). A check of the method,
    # not a bar: 5 % still catches a probe that counts the wrong calls.
    assert abs(r.frames_classified - r.frames_node) <= max(5, r.frames_node // 20), report
    assert len(r.windows) >= 3 and r.p99_drift <= DRIFT_BOUND, report
