"""Status.lap on /slam/status, live (marked `vcan`: scripts/vm-test.sh runs it in a VM on hosts without CAN).

The field is the laps the core's back-end has closed (cs_backend_status_t.closures_accepted, filled by
cs_dds_status_fill in firmware/dds/cs_dds.c): 0 on the first lap, 1 from the accepted lap closure on (the
back-end accepts one closure per run). Two laps of tracks/simple0.csv are driven through the live node in
real time while a subscriber collects every status; the lap must start at 0, end at 1, never go back, and
equal closures_accepted in every sample. tests/test_status_lap.c checks the same on the host, without DDS.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from harness.dds_io import DdsPeer, unique_domain_id
from harness.faults import LIVE_TEST_CONFIG, START_TIMEOUT_S, Feeder, ReaderLog, start_node, stop_node
from harness.node import REPO_ROOT
from harness.suite import make_run
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture

pytestmark = pytest.mark.vcan



def test_status_lap_counts_the_lap_closure(vcan: Vcan, tmp_path: Path) -> None:  # noqa: F811
    run_dir = make_run(REPO_ROOT / "tracks" / "simple0.csv", 0, tmp_path / "sim", laps=2)
    domain = unique_domain_id("status_lap")
    with DdsPeer(domain) as peer:
        proc, _cfg, out, _rec = start_node(tmp_path, vcan.iface, domain, LIVE_TEST_CONFIG, record=False)
        peer.wait_matched(timeout_s=START_TIMEOUT_S)
        log = ReaderLog(peer.status_reader)
        feeder = Feeder(run_dir, vcan.iface, peer)
        feeder.run()
        time.sleep(1.0)  # a status period (5 Hz) or more after the last input
        samples = log.close()
        node_log = stop_node(proc, tmp_path)
    where = (f"node log {tmp_path / 'node.log'}, outputs {out}; feeder at most {feeder.late_s * 1e3:.0f} ms late, "
             f"{feeder.dropped_late} of {feeder.n_can} CAN frames dropped as too late")
    laps = [s.lap for s in samples]
    assert len(laps) >= 20, f"{len(laps)} statuses in ~35 s at 5 Hz ({where})\n{node_log[-2000:]}"
    # What holds however the drive went: the lap is the back-end's closure count, from 0, never back.
    assert all(s.lap == s.closures_accepted for s in samples), f"lap != closures_accepted ({where})"
    assert laps[0] == 0, f"lap {laps[0]} at the start ({where})"
    assert all(b >= a for a, b in zip(laps, laps[1:])), f"lap went back: {laps} ({where})"
    # The closure itself needs the drive: odometry is the lap's distance, and a feeder that dropped more than
    # a few frames for lateness (an overloaded VM host) drove another, shorter run. A closure found anyway is
    # judged; a missing one after such a drive is not judged (skipped with its figures), as in test_fault_matrix.
    stats = json.loads((out / "stats.json").read_text())
    backend = stats["backend"]
    real_time = feeder.dropped_late <= feeder.n_can // 50
    if backend["closures_accepted"] != 1 and not real_time:
        pytest.skip(f"closure not judged: the feeder could not keep real time ({where}); backend {backend}")
    assert backend["closures_accepted"] == 1, (f"two laps of simple0 close once: backend {backend}, "
                                               f"can {stats['can']}, counters {stats['counters']} ({where})\n"
                                               f"{node_log[-3000:]}")
    assert laps[-1] == 1, f"lap {laps[-1]} at the end, after the closure ({where})"
