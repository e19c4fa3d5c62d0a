"""The live node on vcan0, in real time (marked `vcan`: scripts/vm-test.sh runs these in a VM here; on a
Linux host with CAN they run directly).

A simulated run drives the node as the car would: python-can sends its CAN frames at their log times,
the cyclonedds Python package publishes its cone frames at their delivery times with capture stamps, a
subscriber collects map, pose and status. Then: the node's final map is evaluated with the harness's
evaluator against the accuracy bars; the run the node recorded replays to the same map bit for bit; and
bad input (malformed CAN frames, bad cone samples) is counted on /slam/status without touching the map.
DDS stays on loopback (a unique domain id per test).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from harness import bars
from harness.dds_io import DdsPeer, loopback_config_xml, unique_domain_id
from harness.faults import (
    LIVE_TEST_CONFIG,
    START_TIMEOUT_S,
    Feeder,
    can_events,
    poses_to_track_frame,
    start_node,
    stop_node,
    to_track_frame,
)
from harness.node import REPO_ROOT, run_replay
from harness.suite import make_run
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture
from harness.track import load_eufs_csv

pytestmark = pytest.mark.vcan



def _start_node(tmp: Path, iface: str, domain: int, algorithm: str) -> tuple[subprocess.Popen[bytes], Path, Path, Path]:
    return start_node(tmp, iface, domain, LIVE_TEST_CONFIG, algorithm)


def _stop(proc: subprocess.Popen[bytes], tmp: Path) -> str:
    return stop_node(proc, tmp)


@dataclass
class LiveSession:
    track: str
    run_dir: Path
    out: Path
    rec: Path
    cfg: Path
    tmp: Path
    log: str
    offset_s: float
    late_s: float
    n_status: int
    n_pose: int
    n_map: int


@pytest.fixture(scope="module", params=["acceleration", "skidpad"])
def live_session(request: pytest.FixtureRequest, vcan: Vcan,  # noqa: F811
                 tmp_path_factory: pytest.TempPathFactory) -> LiveSession:
    """One real-time drive of the track through the live node (seed 0), shared by the tests below."""
    track = request.param
    tmp = tmp_path_factory.mktemp(f"live_{track}")
    run_dir = tmp / "sim"
    make_run(REPO_ROOT / "tracks" / f"{track}.csv", 0, run_dir)
    domain = unique_domain_id(track)
    with DdsPeer(domain) as peer:
        proc, cfg, out, rec = _start_node(tmp, vcan.iface, domain, "fastslam2")
        peer.wait_matched(timeout_s=START_TIMEOUT_S)
        feeder = Feeder(run_dir, vcan.iface, peer)
        feeder.run()
        time.sleep(0.5)
        status = DdsPeer.take_all(peer.status_reader)
        poses = DdsPeer.take_all(peer.pose_reader)
        maps = DdsPeer.take_all(peer.map_reader)
        log = _stop(proc, tmp)
    return LiveSession(track, run_dir, out, rec, cfg, tmp, log, feeder.offset_s, feeder.late_s, len(status),
                       len(poses), len(maps))


def test_live_outputs_and_bit_for_bit_replay(live_session: LiveSession) -> None:
    s = live_session
    assert s.n_status and s.n_pose and s.n_map, f"outputs missing: status {s.n_status}, pose {s.n_pose}, map {s.n_map}"
    stats = json.loads((s.out / "stats.json").read_text())
    assert stats["counters"]["frames_accepted"] > 50 and stats["can"]["samples"] > 500, s.log
    # Live and replay agree: the node's recording replays to the same final map and path, bit for bit.
    rep = run_replay(s.rec, s.tmp / "replayed", algorithm="fastslam2", config=s.cfg)
    assert (s.out / "map.csv").read_text() == (rep.out_dir / "map.csv").read_text(), s.log
    assert (s.out / "poses.csv").read_text() == (rep.out_dir / "poses.csv").read_text()


@pytest.mark.xfail(strict=True, reason="bar not met: FastSLAM 2.0 misses the thesis's Acceleration and Skidpad "
                                        "bars in replay too (see test_accuracy.KNOWN_UNMET)")
def test_live_meets_the_accuracy_bar(live_session: LiveSession) -> None:
    s = live_session
    start = load_eufs_csv(s.run_dir / "track.csv").car_start
    judged = s.tmp / "judged"
    judged.mkdir(exist_ok=True)
    to_track_frame(s.out / "map.csv", start, judged / "map.csv")
    poses_to_track_frame(s.out / "poses.csv", start, s.offset_s, judged / "poses.csv")
    (judged / "stats.json").write_text((s.out / "stats.json").read_text())
    from harness import plots

    rm = plots.evaluate_run(s.run_dir, judged, algorithm="fastslam2", write_plots=True)
    check = bars.check(s.track, "fastslam2", [rm.summary()])
    print(bars.table([check]), f"\nfeeder was at most {s.late_s * 1e3:.1f} ms late; outputs in {judged}")
    assert check.met, f"{s.track} live: " + "; ".join(check.failures) + f" (outputs in {judged})"


def test_bad_input_is_counted_and_leaves_the_map_alone(vcan: Vcan, tmp_path: Path) -> None:  # noqa: F811
    run_dir = tmp_path / "sim"
    make_run(REPO_ROOT / "tracks" / "acceleration.csv", 1, run_dir)
    domain = unique_domain_id("bad")
    can_ev = can_events(run_dir)
    t_mid = can_ev[len(can_ev) // 2][0]

    def bad_can(f: Feeder) -> None:
        f.bus.send(can.Message(arbitration_id=0x525, data=b"\x01\x02\x03", is_extended_id=False))  # wrong length
        f.bus.send(can.Message(arbitration_id=0x523, data=b"\x00" * 8, is_extended_id=False))  # wrong length
        f.bus.send(can.Message(arbitration_id=0x100, data=b"\x00" * 8, is_extended_id=False))  # not ours: filtered
        f.bus.send(can.Message(arbitration_id=0x525, data=(2000).to_bytes(2, "little") * 4,
                               is_extended_id=False))  # 2000 rpm: beyond the DBC's 1250

    def bad_cones(f: Feeder) -> None:
        now = int(time.time() * 1e6)
        f.peer.publish_cones(now, [(math.nan, 1.0, "blue")])
        f.peer.publish_cones(now, [(1.0 + 0.01 * i, 1.0, "blue") for i in range(300)])  # over capacity
        f.peer.publish_cones(now, [(3.0, 1.0, "blue")], frame_id="camera")
        f.peer.publish_cones(now - 60_000_000, [(3.0, 1.0, "blue")])  # a minute old
        f.peer.publish_cones(now + 60_000_000, [(3.0, 1.0, "blue")])  # a minute ahead
        f.peer.publish_cones(now, [(5000.0, 0.0, "blue")])  # absurd distance

    with DdsPeer(domain) as peer:
        proc, cfg, out, rec = _start_node(tmp_path, vcan.iface, domain, "fastslam2")
        peer.wait_matched(timeout_s=START_TIMEOUT_S)
        feeder = Feeder(run_dir, vcan.iface, peer,
                        extra=[(t_mid, 2, ("call", bad_can)), (t_mid, 3, ("call", bad_cones))])
        feeder.run()
        time.sleep(1.0)
        status = DdsPeer.take_all(peer.status_reader)
        _stop(proc, tmp_path)
    st = status[-1]
    assert st.can_rejected_length >= 2 and st.can_rejected_range >= 1
    assert st.cones_rejected_nonfinite >= 1 and st.cones_rejected_capacity >= 1
    assert st.cones_rejected_frame_id >= 1 and st.cones_rejected_too_old >= 1 and st.cones_rejected_future >= 1
    assert st.cones_rejected_range >= 1
    stats = json.loads((out / "stats.json").read_text())
    assert stats["can"]["ignored_id"] == 0, "the kernel filter must keep foreign ids out"
    # The map is the one the good input alone gives: replay the recording without the bad CAN frames.
    clean = tmp_path / "clean_recording"
    clean.mkdir()
    for name in ("cones.jsonl", "meta.json"):
        (clean / name).write_text((rec / name).read_text())
    good = [ln for ln in (rec / "can.log").read_text().splitlines()
            if not (" 525#010203 " in ln or " 523#0000000000000000 " in ln or " 525#D007D007D007D007 " in ln)]
    assert len(good) == len((rec / "can.log").read_text().splitlines()) - 3
    (clean / "can.log").write_text("\n".join(good) + "\n")
    rep = run_replay(clean, tmp_path / "clean_out", algorithm="fastslam2", config=cfg)
    assert (out / "map.csv").read_text() == (rep.out_dir / "map.csv").read_text()


# ---- early exits: one cleanup path -------------------------------------------------------------------
def _asan_node() -> Path:
    """coneslam-node from the ASan + UBSan build (CS_ASAN_NODE, else CS_ASAN_BUILD_DIR/firmware, else build-asan)."""
    if os.environ.get("CS_ASAN_NODE"):
        return Path(os.environ["CS_ASAN_NODE"])
    build = Path(os.environ.get("CS_ASAN_BUILD_DIR", REPO_ROOT / "build-asan"))
    return build / "firmware" / "coneslam-node"


# Allocations the runtimes keep for the process's life by design (LeakSanitizer suppressions, by frame).
# A strdup inside glibc is __GI___strdup (ours would be ASan's __interceptor_strdup): the time-zone and
# name-service caches it keeps; the unwinder cannot see its caller.
LSAN_RUNTIME_KEEPS = ("libstdc++.so",      # libstdc++'s emergency exception-allocation pool (72704 bytes)
                      "tzset", "__tzfile_read", "__tzstring",  # glibc's time-zone cache (localtime)
                      "__GI___strdup")


@pytest.mark.parametrize("how", ["start_map_missing", "record_dir_uncreatable"])
def test_an_early_exit_closes_everything(vcan: Vcan, tmp_path: Path, how: str) -> None:  # noqa: F811
    """An exit after CAN and DDS are open (a start map that cannot be read: exit 2; a record directory that
    cannot be created: exit 3) goes through the one cleanup path: LeakSanitizer, with globals not counted
    as roots (use_globals=0: the node's state is static, so what only a global still points to at exit was
    never closed), finds nothing. Before cs_live_run had one cleanup path, the start map's exit left the
    DDS participant, the CAN socket, the recorder's and the outputs' files open, and this reported 17
    allocations (29.7 kB) of them. Suppressed: what the C and C++ runtimes keep for the process's life on
    purpose (glibc's time-zone cache, libstdc++'s exception pool), never the node's or Cyclone's."""
    node = _asan_node()
    if not node.exists():
        pytest.skip(f"no ASan build of the node at {node} (scripts/test.sh builds build-asan; or set CS_ASAN_NODE)")
    cfg = tmp_path / "early.ini"
    record = tmp_path / "rec"
    if how == "start_map_missing":
        cfg.write_text(LIVE_TEST_CONFIG + f"[persist]\nstart_map = {tmp_path / 'no-such.map'}\n")
        want = 2
    else:
        blocker = tmp_path / "a-file"
        blocker.write_text("not a directory\n")
        record = blocker / "rec"  # mkdir fails: ENOTDIR
        cfg.write_text(LIVE_TEST_CONFIG)
        want = 3
    supp = tmp_path / "lsan.supp"
    supp.write_text("".join(f"leak:{f}\n" for f in LSAN_RUNTIME_KEEPS))
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config_xml(),
               ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:fast_unwind_on_malloc=0",
               LSAN_OPTIONS=f"use_globals=0:suppressions={supp}", UBSAN_OPTIONS="print_stacktrace=1")
    r = subprocess.run([str(node), "--config", str(cfg), "--can", vcan.iface, "--domain", str(unique_domain_id(how)),
                        "--dds-loopback", "--record", str(record), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300, env=env)
    log = REPO_ROOT / "out" / "early-exit" / f"{how}-{node.parent.name}-{node.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text(r.stdout + r.stderr)
    assert "LeakSanitizer" not in r.stderr, f"leaks on the {how} exit (log: {log}):\n{r.stderr[-6000:]}"
    assert r.returncode == want, f"exit {r.returncode} (expected {want}; log: {log}):\n{r.stderr[-4000:]}"
