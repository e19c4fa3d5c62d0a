"""Fault injection for the live node on vcan0 and for replays: the machinery the live tests share.

- Run directories as lists of inputs (`RunInputs`), and the transforms a replay variant of a fault is made
  of: cut a drive short, silence CAN ids for a window, shift cone stamps, a burst of extra frames.
- `Feeder`: plays a run's inputs onto vcan0 and DDS in real time. Scheduling is on CLOCK_MONOTONIC (a
  stepped CLOCK_REALTIME must not make the car speed up or stop); cone stamps are either the recorded
  mapping (wall = sim + offset, fixed at start) or "now" (the perception's own clock at send time, so a
  clock step on this machine shows in the stamps as it would on the car).
- `start_node` / `stop_node`: the live node as a child process (loopback DDS), and its clean stop.
- `ReaderLog`: every sample of one DDS reader with its arrival time (a thread of its own).
- Faults: `BusLoad` (cangen at the bus's capacity plus error frames and malformed frames on our ids),
  `ConePublisher` (perception in a process of its own, to be killed and restarted), interface
  delete/re-create, `step_clock`.
- `judge`: the map quality of a run against its truth (cones within 0.5 m, off-side cones, pose RMSE).

`python -m harness.faults publish-cones ...` is the cone publisher's process.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.node import REPO_ROOT

CanEvent = tuple[int, int, bytes]  # (kernel/log stamp us, id, data)
Cone = tuple[float, float, str]
ConeEvent = tuple[int, int, list[Cone]]  # (t_rx us, capture stamp us, cones)
OUR_IDS = (0x525, 0x523, 0x501)
# Emulated CPUs are slow: generous limits for processes to come up and for DDS to match.
START_TIMEOUT_S = 60.0
# The live tests' node config: the stamp-age limit relaxed for emulated CPUs (a late feeder is not what
# they measure), no real-time priority or mlock (the tests do not run with those capabilities).
LIVE_TEST_CONFIG = """[dds]
max_stamp_age_ms = 5000
max_stamp_lead_ms = 1000
[loop]
rt_priority = 0
mlock = false
"""
# A CAN frame whose time passed by more than this is dropped, not sent late: the kernel stamps it at send,
# so a late burst would squeeze the odometry's time (wheel speeds integrated over too short a span) and
# the map would judge the feeder, not the node. A dropped frame is a short silence the node must bridge.
CAN_LATE_DROP_S = 0.02


# ---- run directories ---------------------------------------------------------------------------------
@dataclass
class RunInputs:
    """A run directory's inputs: CAN frames by log stamp, cone frames by arrival."""

    can: list[CanEvent]
    cones: list[ConeEvent]

    @property
    def t0_us(self) -> int:
        return min(self.can[0][0], self.cones[0][0])


def can_events(run_dir: Path) -> list[CanEvent]:
    out = []
    for line in (run_dir / "can.log").read_text().splitlines():
        stamp, _iface, frame = line.split()[:3]
        ident, data = frame.split("#")
        out.append((int(round(float(stamp.strip("()")) * 1e6)), int(ident, 16), bytes.fromhex(data)))
    return out


def cone_events(run_dir: Path) -> list[ConeEvent]:
    out = []
    for line in (run_dir / "cones.jsonl").read_text().splitlines():
        d = json.loads(line)
        out.append((int(round(d["t_rx"] * 1e6)), int(round(d["t"] * 1e6)),
                    [(c["x"], c["y"], c["tag"]) for c in d["cones"]]))
    return out


def load_inputs(run_dir: Path) -> RunInputs:
    return RunInputs(can_events(run_dir), cone_events(run_dir))


def _seconds(t_us: int) -> str:
    sign, t = ("-", -t_us) if t_us < 0 else ("", t_us)
    return f"{sign}{t // 1_000_000}.{t % 1_000_000:06d}"


def write_inputs(src: Path, dst: Path, inputs: RunInputs) -> Path:
    """A run directory at dst: src's other files (meta, track, truth) with these inputs."""
    dst.mkdir(parents=True, exist_ok=True)
    for p in src.iterdir():
        if p.is_file() and p.name not in ("can.log", "cones.jsonl"):
            shutil.copy(p, dst / p.name)
    with (dst / "can.log").open("w") as f:
        for t, ident, data in sorted(inputs.can, key=lambda e: e[0]):
            f.write(f"({_seconds(t)}) vcan0 {ident:03X}#{data.hex().upper()} R\n")
    with (dst / "cones.jsonl").open("w") as f:
        for t_rx, t, cones in sorted(inputs.cones, key=lambda e: e[0]):
            f.write(json.dumps({"t": float(_seconds(t)), "t_rx": float(_seconds(t_rx)),
                                "cones": [{"x": x, "y": y, "tag": g} for x, y, g in cones]}) + "\n")
    return dst


def truncate(inputs: RunInputs, t_end_us: int) -> RunInputs:
    return RunInputs([e for e in inputs.can if e[0] < t_end_us], [e for e in inputs.cones if e[0] < t_end_us])


def silence_can(inputs: RunInputs, ids: tuple[int, ...], t0_us: int, t1_us: int) -> RunInputs:
    """No frame of `ids` in [t0, t1)."""
    return RunInputs([e for e in inputs.can if not (e[1] in ids and t0_us <= e[0] < t1_us)], inputs.cones)


def shift_cone_stamps(inputs: RunInputs, t0_us: int, t1_us: int, delta_us: int) -> RunInputs:
    """Cone frames arriving in [t0, t1) carry stamps delta_us off (a perception clock that jumped)."""
    return RunInputs(inputs.can, [(r, t + delta_us if t0_us <= r < t1_us else t, c) for r, t, c in inputs.cones])


def can_burst(inputs: RunInputs, t0_us: int, t1_us: int, factor: int, spread: bool = True) -> RunInputs:
    """factor x the frame rate of every id in [t0, t1): each frame repeated factor-1 times, evenly
    spaced up to the next frame of its id (the same values again, as a VCU stuck sending too fast), or,
    spread=False, right behind it (a live feeder sends them back to back: no sleep to be late after)."""
    out = list(inputs.can)
    last: dict[int, CanEvent] = {}
    for e in inputs.can:
        prev = last.get(e[1])
        if prev is not None and t0_us <= prev[0] < t1_us:
            step = (e[0] - prev[0]) // factor if spread else 0
            out += [(prev[0] + k * step, prev[1], prev[2]) for k in range(1, factor)]
        last[e[1]] = e
    return RunInputs(sorted(out, key=lambda e: e[0]), inputs.cones)


# ---- map quality -------------------------------------------------------------------------------------
@dataclass
class Quality:
    n_true: int
    n_mapped: int
    n_in_radius: int   # cones within 0.5 m of a true cone of their class (one-to-one)
    n_off_side: int    # estimates without a match
    pose_rmse_m: float

    def delta(self, base: Quality) -> str:
        return (f"in 0.5 m {self.n_in_radius - base.n_in_radius:+d}, off side {self.n_off_side - base.n_off_side:+d}, "
                f"pose RMSE {self.pose_rmse_m - base.pose_rmse_m:+.3f} m")


def judge(run_dir: Path, out_dir: Path, start: tuple[float, float, float] | None = None,
          offset_s: float = 0.0) -> Quality:
    """The node's map.csv and poses.csv against run_dir's truth. Live outputs are in the start pose's
    frame and on wall time: give the track's start pose and the wall-minus-sim offset to move them over."""
    from harness import evaluate as ev
    from harness.track import load_eufs_csv

    track = load_eufs_csv(run_dir / "track.csv")
    map_csv, poses_csv = out_dir / "map.csv", out_dir / "poses.csv"
    if start is not None:
        judged = out_dir / "judged"
        judged.mkdir(exist_ok=True)
        map_csv, poses_csv = judged / "map.csv", judged / "poses.csv"
        to_track_frame(out_dir / "map.csv", start, map_csv)
        poses_to_track_frame(out_dir / "poses.csv", start, offset_s, poses_csv)
    cones = ev.evaluate_cones(track, ev.load_map_csv(map_csv), 0.5).overall
    pose, _ = ev.evaluate_poses(ev.load_poses_csv(poses_csv), ev.load_truth_csv(run_dir / "truth.csv"))
    return Quality(cones.n_true, cones.n_estimated, cones.n_in_radius, cones.n_off_side, pose.position_rmse_m)


def to_track_frame(map_csv: Path, start: tuple[float, float, float], dst: Path) -> None:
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


def poses_to_track_frame(poses_csv: Path, start: tuple[float, float, float], offset_s: float, dst: Path) -> None:
    """Poses into the track frame, stamps back onto the simulation's clock (the node stamped in wall time)."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    lines = poses_csv.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        t, x, y, yaw = line.split(",")[:4]
        px, py = float(x), float(y)
        out.append(f"{float(t) - offset_s:.6f},{x0 + c * px - s * py:.9f},{y0 + s * px + c * py:.9f},"
                   f"{float(yaw) + yaw0:.9f}")
    dst.write_text("\n".join(out) + "\n")


# ---- the live node -----------------------------------------------------------------------------------
def start_node(tmp: Path, iface: str, domain: int, config: str, algorithm: str = "fastslam2",
               record: bool = True, env: dict[str, str] | None = None, nice: int = 0
               ) -> tuple[subprocess.Popen[bytes], Path, Path, Path]:
    """coneslam-node live on iface, DDS on loopback domain `domain`; returns (process, config, out, rec).
    env: more environment for the node (e.g. an LD_PRELOAD probe); nice: its nice value (an emulated
    CPU that cannot run the node and the feeder at full speed gives the feeder, the world, the CPU first)."""
    from harness.dds_io import loopback_config_xml
    from harness.node import node_binary

    cfg = tmp / "live.ini"
    cfg.write_text(config)
    out, rec = tmp / "live_out", tmp / "recorded"
    cmd = [str(node_binary()), "--config", str(cfg), "--can", iface, "--domain", str(domain), "--dds-loopback",
           "--algorithm", algorithm, "--out", str(out)]
    if record:
        cmd += ["--record", str(rec)]
    with (tmp / "node.log").open("w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=(lambda: os.nice(nice)) if nice else None,
                                env=dict(os.environ, CYCLONEDDS_URI=loopback_config_xml(), **(env or {})))
    return proc, cfg, out, rec


def stop_node(proc: subprocess.Popen[bytes], tmp: Path) -> str:
    """SIGINT, wait, and the node's log; the node must exit 0."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    log = (tmp / "node.log").read_text()
    assert proc.returncode == 0, f"node exited {proc.returncode}; log:\n{log}"
    return log


class Feeder:
    """Replays a run's inputs onto vcan0 and DDS in real time (wall clock = sim clock + offset). CAN frames
    more than CAN_LATE_DROP_S late are dropped and counted (dropped_late).

    events: (sim time us, order, action) with action ("can", id, data), ("cones", stamp us, cones) or
    ("call", fn): fn(feeder) at its time. stamps="now": each cone stamp is this machine's clock at send
    minus the frame's recorded delay, instead of the fixed mapping. cones=False leaves the cones to
    another publisher."""

    def __init__(self, run_dir: Path, iface: str, peer: Any, extra: list[Any] | None = None,
                 stamps: str = "fixed", cones: bool = True, inputs: RunInputs | None = None) -> None:
        import can

        inputs = inputs or load_inputs(run_dir)
        # CAN frames packed once here (struct can_frame) and sent on a raw socket of the feeder's own:
        # python-can's per-message path costs several times more, which on an emulated CPU is lateness.
        self.events: list[Any] = [(t, 0, ("can", i, d, _pack(i, d))) for t, i, d in inputs.can]
        if cones:
            self.events += [(t_rx, 1, ("cones", t, c)) for t_rx, t, c in inputs.cones]
        self.events += list(extra or [])
        self.events.sort(key=lambda e: (e[0], e[1]))
        self.inputs = inputs
        self.keep: list[Any] = []  # objects a fault needs alive for the drive (a second DDS writer)
        self.iface = iface
        self.bus = can.Bus(interface="socketcan", channel=iface)  # for callers' own frames (bad input)
        self._raw: socket.socket | None = _raw_socket(iface)
        self.peer = peer
        self.stamps = stamps
        self.late_s = 0.0
        self.send_errors = 0
        self.dropped_late = 0  # CAN frames not sent: their time had passed by more than CAN_LATE_DROP_S
        self.n_can = len(inputs.can)
        self.offset_s: float = 0.0  # wall clock minus sim clock, once run() started
        self.t0_sim_us: int = int(self.events[0][0])
        self._t0_mono = 0.0

    def at(self, s: float) -> int:
        """The sim time (us) s seconds into the drive."""
        return self.t0_sim_us + int(s * 1e6)

    def wall(self, s: float) -> float:
        """The wall time (s) s seconds into the drive, on the clock as it was at the start."""
        return self.offset_s + self.t0_sim_us * 1e-6 + s

    def elapsed_s(self) -> float:
        """Seconds since the drive started (nan before run())."""
        return time.monotonic() - self._t0_mono if self._t0_mono else math.nan

    def now_wall(self) -> float:
        """Now as wall time on the clock as it was at the start (CLOCK_MONOTONIC since the start): the
        node's own clock takes CLOCK_REALTIME's steps out the same way."""
        return self.wall(0.0) + (time.monotonic() - self._t0_mono)

    def run(self) -> None:
        self._t0_mono = time.monotonic() + 0.2
        self.offset_s = time.time() + 0.2 - self.t0_sim_us * 1e-6
        for t, _k, ev in self.events:
            delay = self._t0_mono + (t - self.t0_sim_us) * 1e-6 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                self.late_s = max(self.late_s, -delay)
            if ev[0] == "can":
                if delay < -CAN_LATE_DROP_S:
                    self.dropped_late += 1  # a real bus would not deliver it late either: a gap, not a lie
                    continue
                self.send_raw(ev[3])
            elif ev[0] == "cones":
                self.peer.publish_cones(self.cone_stamp_us(t, ev[1]), ev[2])
            else:  # ("call", fn): a fault or bad input injected at its time
                ev[1](self)
        self.bus.shutdown()
        if self._raw is not None:
            self._raw.close()

    def send_raw(self, frame: bytes) -> None:
        """One packed frame; a send that fails (the interface down or gone) is counted, and the socket
        re-created once the interface is back (deleting an interface unbinds its sockets)."""
        try:
            if self._raw is None:
                raise OSError("no socket")
            self._raw.send(frame)
        except OSError:
            self.send_errors += 1
            if self.send_errors % 50 == 1 and Path("/sys/class/net", self.iface).exists():
                if self._raw is not None:
                    self._raw.close()
                try:
                    self._raw = _raw_socket(self.iface)
                except OSError:
                    self._raw = None

    def cone_stamp_us(self, t_rx_us: int, stamp_us: int) -> int:
        """The capture stamp on the start's wall clock; with stamps="now", plus whatever CLOCK_REALTIME
        was stepped by since (a perception on this machine stamps with the stepped clock)."""
        stepped = time.time() - self.now_wall() if self.stamps == "now" else 0.0
        return int((self.offset_s + stamp_us * 1e-6 + stepped) * 1e6)


def _pack(ident: int, data: bytes) -> bytes:
    """struct can_frame: id, length, 3 pad bytes, 8 data bytes."""
    return struct.pack("=IB3x8s", ident, len(data), data.ljust(8, b"\x00"))


def _raw_socket(iface: str) -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    s.bind((iface,))
    return s


class ReaderLog:
    """Every sample of one DDS reader, with CLOCK_MONOTONIC at arrival, taken by a thread of its own."""

    def __init__(self, reader: Any) -> None:
        self.reader = reader
        self.samples: list[Any] = []
        self.arrivals: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _take(self, n: int) -> None:
        got = self.reader.take(n)
        now = time.monotonic()
        self.samples += got
        self.arrivals += [now] * len(got)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._take(256)
            time.sleep(0.05)

    def close(self) -> list[Any]:
        self._stop.set()
        self._thread.join(timeout=5)
        self._take(4096)
        return self.samples

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        t0 = time.monotonic()
        start = len(self.samples)
        while time.monotonic() - t0 < timeout_s:
            for s in self.samples[start:]:
                if pred(s):
                    return s
            time.sleep(0.05)
        raise AssertionError(f"no sample with {what} within {timeout_s} s")

    def max_gap_s(self, t0: float, t1: float) -> float:
        """The longest time without a sample between monotonic times t0 and t1."""
        ts = [t0] + [a for a in self.arrivals if t0 <= a <= t1] + [t1]
        return max(b - a for a, b in zip(ts, ts[1:]))


def deep_reader(peer: Any, topic: str, typ: type) -> Any:
    """A reader of its own on the peer's participant, reliable, transient-local, depth 4096."""
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from harness.dds_io import _qos

    p = peer.participant
    return DataReader(p, Topic(p, topic, typ), _qos(reliable=True, transient=True, depth=4096))


@dataclass
class FaultRow:
    t_s: float
    faults: int


def read_faults_csv(path: Path) -> list[FaultRow]:
    """faults.csv: one row per change of the health word (t on the node's clock, s)."""
    rows = list(csv.DictReader(path.open()))
    return [FaultRow(float(r["t"]), int(r["faults"], 16)) for r in rows]


def bit_at(rows: list[FaultRow], bit: int, t_s: float) -> bool:
    word = 0
    for r in rows:
        if r.t_s > t_s:
            break
        word = r.faults
    return bool(word & bit)


def first_set(rows: list[FaultRow], bit: int, t0_s: float, t1_s: float) -> float | None:
    """The first time in [t0, t1] the bit is set (it may have been set before t0)."""
    if bit_at(rows, bit, t0_s):
        return t0_s
    return next((r.t_s for r in rows if t0_s <= r.t_s <= t1_s and r.faults & bit), None)


def first_clear(rows: list[FaultRow], bit: int, t0_s: float) -> float | None:
    """The first time from t0 on at which the bit is clear."""
    if not bit_at(rows, bit, t0_s):
        return t0_s
    return next((r.t_s for r in rows if r.t_s >= t0_s and not r.faults & bit), None)


# ---- faults ------------------------------------------------------------------------------------------
def ip(*args: str) -> None:
    ip_exe = shutil.which("ip") or "/sbin/ip"
    subprocess.run([ip_exe, *args], check=True, capture_output=True, timeout=30)


def delete_iface(iface: str) -> None:
    ip("link", "del", iface)


def create_iface(iface: str, mtu: int = 72) -> None:
    ip("link", "add", "dev", iface, "type", "vcan")
    ip("link", "set", iface, "mtu", str(mtu))
    ip("link", "set", "up", iface)


def step_clock(delta_s: float) -> None:
    """Steps CLOCK_REALTIME by delta_s (root; only ever in the test VM: see the caller's guard)."""
    subprocess.run(["date", "-s", f"@{time.time() + delta_s:.6f}"], check=True, capture_output=True, timeout=10)


# Classic CAN at 500 kbit/s (the ADS-DV's bus): an 8-byte standard frame is 111 bits before stuffing,
# up to ~135 with it; 100 % load is ~4000 frames/s. vcan has no bit rate, so "100 %" is that rate.
BUS_FULL_LOAD_FPS = 4000
CAN_ERR_FLAG = 0x20000000


class BusLoad:
    """The bus at full load for a while: cangen with random ids, lengths and data at BUS_FULL_LOAD_FPS
    (some of its random ids are ours: junk payloads the decoder must refuse), plus, from a thread, an
    error frame and a wrong-length frame on each of our ids every 10 ms."""

    def __init__(self, iface: str, seconds: float) -> None:
        self.iface, self.seconds = iface, seconds
        self.n_gen = int(BUS_FULL_LOAD_FPS * seconds)
        self.gen_elapsed_s = math.nan
        self.tx_frames = 0  # frames the interface carried meanwhile (its tx_packets: every sender's)
        self._tx0 = 0
        self.error_frames = 0
        self.bad_frames = 0
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    def start(self) -> None:
        cangen = shutil.which("cangen")
        if cangen is None:
            raise RuntimeError("cangen is missing: apt-get install can-utils (scripts/setup.sh)")
        self._t0 = time.monotonic()
        self._tx0 = self._tx_packets()
        gap_ms = 1000.0 / BUS_FULL_LOAD_FPS
        self._proc = subprocess.Popen([cangen, self.iface, "-I", "r", "-L", "r", "-D", "r", "-g", f"{gap_ms:.3f}",
                                       "-n", str(self.n_gen), "-p", "1"], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL)
        self._thread = threading.Thread(target=self._junk, daemon=True)
        self._thread.start()

    def _junk(self) -> None:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.bind((self.iface,))
        end = self._t0 + self.seconds
        while time.monotonic() < end:
            for ident, data in ((CAN_ERR_FLAG | 0x004, b"\x00\x08" + b"\x00" * 6), (0x525, b"\x01\x02\x03"),
                                (0x523, b"\x00" * 8)):
                try:
                    s.send(_pack(ident, data))
                    self.error_frames += ident & CAN_ERR_FLAG != 0
                    self.bad_frames += ident & CAN_ERR_FLAG == 0
                except OSError:
                    pass
            time.sleep(0.01)
        s.close()

    def _tx_packets(self) -> int:
        try:
            return int(Path("/sys/class/net", self.iface, "statistics", "tx_packets").read_text())
        except (OSError, ValueError):
            return 0

    def stop(self) -> None:
        """At the load's end: cangen stopped if it has not sent its count yet (an emulated CPU is slower)."""
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.terminate()
            self._proc.wait(timeout=30)
        self.gen_elapsed_s = time.monotonic() - self._t0
        self.tx_frames = self._tx_packets() - self._tx0
        if self._thread is not None:
            self._thread.join(timeout=30)

    @property
    def gen_fps(self) -> float:
        """The interface's frame rate during the load (every sender's, the feeder's ~300/s included)."""
        return self.tx_frames / self.gen_elapsed_s if self.gen_elapsed_s > 0 else math.nan


@dataclass
class ConePublisher:
    """The perception as a process of its own (`python -m harness.faults publish-cones`), so that it can
    be killed (SIGKILL: no goodbye on DDS) and another started. The process imports what it needs and
    prints "ready", waits for the wall-minus-sim offset on its stdin, then joins the DDS domain (its
    participant and writer), prints "matched" once the node's reader matched, publishes the run's cone
    frames at wall = sim + offset, skipping those whose time has passed, and prints when it first
    published. A replacement is started ahead and kept ready (a supervisor's warm standby): what the node
    sees of the restart is the new participant's joining, not Python's start-up on an emulated CPU."""

    run_dir: Path
    domain: int
    log: Path
    join_first: bool = False  # join DDS and match before waiting for the offset (the first perception)
    proc: subprocess.Popen[bytes] | None = None
    starts: list[float] = field(default_factory=list)  # CLOCK_MONOTONIC of each start

    def start(self) -> None:
        from harness.dds_io import loopback_env

        self.starts.append(time.monotonic())
        with self.log.open("a") as f:
            self.proc = subprocess.Popen([sys.executable, "-m", "harness.faults", "publish-cones", str(self.run_dir),
                                          str(self.domain)] + (["--join-first"] if self.join_first else []),
                                         stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT,
                                         env=dict(loopback_env(), PYTHONPATH=str(REPO_ROOT)))

    def send_offset(self, offset_s: float) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(f"{offset_s:.6f}\n".encode())
        self.proc.stdin.close()

    def wait_for(self, word: str, count: int, timeout_s: float) -> None:
        """Until the log has `count` lines starting with `word` ("ready", "matched")."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if sum(line.startswith(word) for line in self.log.read_text().splitlines()) >= count:
                return
            time.sleep(0.1)
        raise TimeoutError(f"the cone publisher did not print {word!r} {count}x within {timeout_s} s; log: {self.log}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=30)

    def first_publish_wall_s(self) -> list[float]:
        """The wall time of each start's first published frame (from its log)."""
        return [float(line.split()[1]) for line in self.log.read_text().splitlines() if line.startswith("first ")]


def _publish_cones_main(run_dir: Path, domain: int, join_first: bool) -> int:
    from harness.dds_io import DdsPeer

    events = cone_events(run_dir)
    print(f"ready {time.time():.6f}", flush=True)
    offset_s = math.nan if join_first else float(sys.stdin.readline())
    with DdsPeer(domain) as peer:
        peer.wait_matched(timeout_s=3 * START_TIMEOUT_S, outputs=False)
        print(f"matched {time.time():.6f}", flush=True)
        if join_first:
            offset_s = float(sys.stdin.readline())
        first = True
        for t_rx, t, cones in events:
            delay = offset_s + t_rx * 1e-6 - time.time()
            if delay < -0.05:
                continue  # its time passed while this process was down or starting
            if delay > 0:
                time.sleep(delay)
            peer.publish_cones(int((offset_s + t * 1e-6) * 1e6), cones)
            if first:
                print(f"first {time.time():.6f}", flush=True)
                first = False
        time.sleep(1.0)  # let the last samples go out before the participant goes
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.faults")
    sub = ap.add_subparsers(dest="cmd", required=True)
    pc = sub.add_parser("publish-cones", help="publish a run's cone frames on DDS in real time")
    pc.add_argument("run_dir", type=Path)
    pc.add_argument("domain", type=int)
    pc.add_argument("--join-first", action="store_true", help="join DDS before reading the offset from stdin")
    a = ap.parse_args(argv)
    return _publish_cones_main(a.run_dir, a.domain, a.join_first)


if __name__ == "__main__":
    sys.exit(main())
