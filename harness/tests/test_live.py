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

import csv
import json
import math
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest

from harness import bars, evaluate
from harness.dds_io import DdsPeer, loopback_config_xml, unique_domain_id
from harness.node import REPO_ROOT, node_binary, run_replay
from harness.suite import make_run
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture
from harness.track import load_eufs_csv

pytestmark = pytest.mark.vcan

# Emulated CPUs are slow: generous limits for processes to come up and for DDS to match. The node's
# stamp-age limit is relaxed for the same reason (a late feeder is not what these tests measure).
START_TIMEOUT_S = 60.0
CONFIG = """[dds]
max_stamp_age_ms = 5000
max_stamp_lead_ms = 1000
[loop]
rt_priority = 0
mlock = false
"""


def _can_events(run_dir: Path) -> list[tuple[int, int, bytes]]:
    out = []
    for line in (run_dir / "can.log").read_text().splitlines():
        stamp, _iface, frame = line.split()[:3]
        ident, data = frame.split("#")
        t_us = int(round(float(stamp.strip("()")) * 1e6))
        out.append((t_us, int(ident, 16), bytes.fromhex(data)))
    return out


def _cone_events(run_dir: Path) -> list[tuple[int, int, list[tuple[float, float, str]]]]:
    out = []
    for line in (run_dir / "cones.jsonl").read_text().splitlines():
        d = json.loads(line)
        out.append((int(round(d["t_rx"] * 1e6)), int(round(d["t"] * 1e6)),
                    [(c["x"], c["y"], c["tag"]) for c in d["cones"]]))
    return out


class Feeder:
    """Replays a run's inputs onto vcan0 and DDS in real time (wall clock = sim clock + offset)."""

    def __init__(self, run_dir: Path, iface: str, peer: DdsPeer, extra=None) -> None:  # noqa: ANN001
        self.events = [(t, 0, ("can", i, d)) for t, i, d in _can_events(run_dir)]
        self.events += [(t_rx, 1, ("cones", t, c)) for t_rx, t, c in _cone_events(run_dir)]
        self.events += list(extra or [])
        self.events.sort(key=lambda e: (e[0], e[1]))
        self.bus = can.Bus(interface="socketcan", channel=iface)
        self.peer = peer
        self.late_s = 0.0
        self.offset_s = 0.0  # wall clock minus sim clock, once run() started

    def run(self) -> None:
        t0_sim = self.events[0][0]
        t0_wall = time.time() + 0.2
        self.offset_s = t0_wall - t0_sim * 1e-6
        for t, _k, ev in self.events:
            target = t0_wall + (t - t0_sim) * 1e-6
            delay = target - time.time()
            if delay > 0:
                time.sleep(delay)
            else:
                self.late_s = max(self.late_s, -delay)
            if ev[0] == "can":
                self.bus.send(can.Message(arbitration_id=ev[1], data=ev[2], is_extended_id=False))
            elif ev[0] == "cones":
                stamp_wall_us = int((t0_wall + (ev[1] - t0_sim) * 1e-6) * 1e6)
                self.peer.publish_cones(stamp_wall_us, ev[2])
            else:  # ("call", fn): bad input injected at its time
                ev[1](self)
        self.bus.shutdown()


def _start_node(tmp: Path, iface: str, domain: int, algorithm: str) -> tuple[subprocess.Popen, Path, Path, Path]:
    cfg = tmp / "live.ini"
    cfg.write_text(CONFIG)
    out, rec = tmp / "live_out", tmp / "recorded"
    log = (tmp / "node.log").open("w")
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config_xml())
    proc = subprocess.Popen([str(node_binary()), "--config", str(cfg), "--can", iface, "--domain", str(domain),
                             "--dds-loopback", "--algorithm", algorithm, "--record", str(rec), "--out", str(out)],
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    return proc, cfg, out, rec


def _stop(proc: subprocess.Popen, tmp: Path) -> str:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    log = (tmp / "node.log").read_text()
    assert proc.returncode == 0, f"node exited {proc.returncode}; log:\n{log}"
    return log


def _to_track_frame(map_csv: Path, start: tuple[float, float, float], dst: Path) -> None:
    """The live node's map frame is its start pose; the track's is the world: move the map over."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    rows = list(csv.DictReader(map_csv.open()))
    with dst.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()) if rows else ["id", "tag", "x", "y"])
        w.writeheader()
        for r in rows:
            x, y = float(r["x"]), float(r["y"])
            r["x"], r["y"] = f"{x0 + c * x - s * y:.9f}", f"{y0 + s * x + c * y:.9f}"
            w.writerow(r)


def _poses_to_track_frame(poses_csv: Path, start: tuple[float, float, float], offset_s: float, dst: Path) -> None:
    """Poses into the track frame, stamps back onto the simulation's clock (the node stamped in wall time)."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    lines = poses_csv.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        t, x, y, yaw = line.split(",")
        X, Y = float(x), float(y)
        out.append(f"{float(t) - offset_s:.6f},{x0 + c * X - s * Y:.9f},{y0 + s * X + c * Y:.9f},"
                   f"{float(yaw) + yaw0:.9f}")
    dst.write_text("\n".join(out) + "\n")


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
    _to_track_frame(s.out / "map.csv", start, judged / "map.csv")
    _poses_to_track_frame(s.out / "poses.csv", start, s.offset_s, judged / "poses.csv")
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
    can_ev = _can_events(run_dir)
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
        feeder = Feeder(run_dir, vcan.iface, peer, extra=[(t_mid, 2, ("call", bad_can)), (t_mid, 3, ("call", bad_cones))])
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
    good = [l for l in (rec / "can.log").read_text().splitlines()
            if not (" 525#010203 " in l or " 523#0000000000000000 " in l or " 525#D007D007D007D007 " in l)]
    assert len(good) == len((rec / "can.log").read_text().splitlines()) - 3
    (clean / "can.log").write_text("\n".join(good) + "\n")
    rep = run_replay(clean, tmp_path / "clean_out", algorithm="fastslam2", config=cfg)
    assert (out / "map.csv").read_text() == (rep.out_dir / "map.csv").read_text()
