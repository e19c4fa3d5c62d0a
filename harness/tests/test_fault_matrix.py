"""The fault matrix (issue 12, deliverable 1): the live node on vcan0 through one short drive per fault,
each compared with the same drive without it (marked `vcan`: scripts/vm-test.sh runs these in a VM
here; on a Linux host with vcan they run directly, the root-only cases as root).

The drive: the first DRIVE_S seconds of Skidpad (seed 0: the entry and most of the first circle), fed in
real time by harness.faults.Feeder. Every fault starts FAULT_AT_S into it. For each case: the node never
exits or stalls (pose keeps arriving, the process is alive until SIGINT and exits 0); the fault's bits are
set in faults.csv while it holds and clear within RECOVERY_S after it ends; its counters in stats.json
show it; the map (cones within 0.5 m of truth, off-side cones, pose RMSE) is within TOL of the fault-free
drive's. A table per case is printed (pytest -s, or the captured output of a failure).

VM timing is not the car's: the perception timeout is widened to 500 ms, the recovery limit is 2 s, and
a pose gap up to 1 s is not a stall there. Latency figures printed here are the VM's; the budget is
checked on the host by test_fault_replay_latency (replay variants of the input-side faults).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from harness import dds_types as dt
from harness.dds_io import DdsPeer, unique_domain_id
from harness.faults import LIVE_TEST_CONFIG as CONFIG
from harness.faults import (
    START_TIMEOUT_S,
    BusLoad,
    ConePublisher,
    FaultRow,
    Feeder,
    Quality,
    ReaderLog,
    RunInputs,
    can_burst,
    create_iface,
    deep_reader,
    delete_iface,
    first_clear,
    first_set,
    judge,
    load_inputs,
    read_faults_csv,
    shift_cone_stamps,
    silence_can,
    start_node,
    step_clock,
    stop_node,
    truncate,
    write_inputs,
)
from harness.node import REPO_ROOT, run_replay
from harness.suite import make_run
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture
from harness.track import load_eufs_csv

B = dt.StatusConstants
DRIVE_S = 20.0
FAULT_AT_S = 6.0
# The perception's kill comes earlier: on the VM's emulated CPU a new participant's joining and matching
# took seconds, and a cold restart (Python and cyclonedds imported anew) more than the 14 s left after 6 s.
PUBLISHER_KILL_S = 2.0
RECOVERY_S = 2.0       # from the fault's end to its bits clear (VM; the exact times are the host replay's)
STALL_S = 1.0          # the longest pose gap that is not a stall (VM)
# The map and stall checks need a drive fed in real time: when the feeder (Python on the VM's emulated CPU,
# on a shared host) had to drop more than this share of the CAN frames for lateness (harness.faults.Feeder),
# they are skipped with the figures, not judged.
LATE_OK_SHARE = 0.02
# Map tolerance against the fault-free drive: live arrival order differs run to run, and a fault loses a
# few frames (a cone seen fewer times is confirmed later or not at all).
TOL_IN_RADIUS = 3      # cones within 0.5 m: at most this many fewer
TOL_OFF_SIDE = 3       # off-side cones: at most this many more
TOL_POSE_RMSE_M = 0.3  # pose RMSE: at most this much worse
# EKF SLAM: a frame costs ~0.1 ms on the host against FastSLAM 2.0's ~0.4 ms (100 particles); under the VM's
# emulated CPU, on a shared host, FastSLAM's frames took up to 0.2 s and the node fell behind the drive.
ALGORITHM = "ekf"
# In the VM the node runs at nice 10: one emulated vCPU cannot run it and the feeder at full speed, and a
# feeder that falls behind squeezes the odometry's time; the world does not wait for the node, so the
# feeder (the bus, the perception) gets the CPU first and the node what is left, as on an overloaded car.
NODE_NICE = 10 if os.environ.get("CS_VM") == "1" else 0
FAULT_CONFIG = CONFIG.replace("[dds]\n", "[dds]\nperception_silence_ms = 500\n", 1)


@dataclass
class Drive:
    run_dir: Path
    inputs: RunInputs
    start: tuple[float, float, float]


@dataclass
class Outcome:
    """One live drive: what the node wrote and what the test saw."""

    name: str
    quality: Quality
    rows: list[FaultRow]
    stats: dict[str, Any]
    statuses: list[Any]
    max_pose_gap_s: float
    feeder: Feeder
    marks: dict[str, float] = field(default_factory=dict)  # wall times of the fault's events
    notes: list[str] = field(default_factory=list)
    log: str = ""
    pub: ConePublisher | None = None         # the cone publisher's process (cone_process cases)
    standby: ConePublisher | None = None     # the one that replaces it


@dataclass
class Case:
    name: str
    bits: int                                # set while it holds, clear after
    t0_s: float                              # the fault, seconds into the drive
    t1_s: float
    prepare: Callable[[RunInputs, Feeder | None], RunInputs] = lambda i, _f: i
    calls: Callable[[Feeder, Outcome], list[Any]] = lambda _f, _o: []
    stamps: str = "fixed"
    root: bool = False                       # needs root (ip link, date -s)
    vm_only: bool = False                    # steps the clock: never on a real host
    cone_process: bool = False               # cones from a publisher process of their own
    counters: Callable[[dict[str, Any], dict[str, Any], Outcome], list[str]] = lambda _s, _b, _o: []
    map_xfail: str = ""                      # the map is not expected within TOL: why (strict xfail)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    tmp = tmp_path_factory.mktemp("fault_drive")
    full = make_run(REPO_ROOT / "tracks" / "skidpad.csv", 0, tmp / "full")
    inputs = load_inputs(full)
    run_dir = write_inputs(full, tmp / "drive", truncate(inputs, inputs.t0_us + int(DRIVE_S * 1e6)))
    return Drive(run_dir, load_inputs(run_dir), load_eufs_csv(run_dir / "track.csv").car_start)


def _at(inputs: RunInputs, s: float) -> int:
    return inputs.t0_us + int(s * 1e6)


def _live(case: Case, drive: Drive, iface: str, tmp: Path) -> Outcome:
    """One live drive of `case` (the fault-free drive when case.bits == 0 and nothing is injected)."""
    domain = unique_domain_id("fm-" + case.name)
    with DdsPeer(domain) as peer:
        proc, _cfg, out, _rec = start_node(tmp, iface, domain, FAULT_CONFIG, ALGORITHM, record=False, nice=NODE_NICE)
        statuses = ReaderLog(deep_reader(peer, dt.TOPIC_STATUS, dt.Status))
        poses = ReaderLog(peer.pose_reader)  # volatile, as the node's pose writer
        peer.wait_matched(timeout_s=START_TIMEOUT_S)
        inputs = case.prepare(drive.inputs, None)
        feeder = Feeder(drive.run_dir, iface, peer, stamps=case.stamps, cones=not case.cone_process, inputs=inputs)
        outcome = Outcome(case.name, Quality(0, 0, 0, 0, math.nan), [], {}, [], math.nan, feeder)
        if case.cone_process:  # the perception and its standby, both ready before the drive
            outcome.pub = ConePublisher(drive.run_dir, domain, tmp / "publisher.log", join_first=True)
            outcome.standby = ConePublisher(drive.run_dir, domain, tmp / "publisher.log")
            outcome.pub.start()
            outcome.standby.start()
            outcome.pub.wait_for("ready", 2, 3 * START_TIMEOUT_S)
            outcome.pub.wait_for("matched", 1, 3 * START_TIMEOUT_S)
        feeder.events += case.calls(feeder, outcome) + _marks(feeder, outcome, case)
        feeder.events.sort(key=lambda e: (e[0], e[1]))
        t_run0 = time.monotonic()
        feeder.run()
        t_run1 = time.monotonic()
        feeder.keep.clear()  # a second DDS participant goes with its drive, not with the module's outcomes
        time.sleep(1.0)
        for p in (outcome.pub, outcome.standby):
            if p is not None:
                p.kill()
        outcome.max_pose_gap_s = poses.max_gap_s(t_run0 + 1.0, t_run1)
        alive = proc.poll() is None
        outcome.statuses = statuses.close()
        poses.close()
        outcome.log = stop_node(proc, tmp)
        assert alive, f"{case.name}: the node was gone before SIGINT; log:\n{outcome.log}"
    outcome.rows = read_faults_csv(out / "faults.csv")
    outcome.stats = json.loads((out / "stats.json").read_text())
    outcome.quality = judge(drive.run_dir, out, drive.start, feeder.offset_s)
    return outcome


# ---- the cases ---------------------------------------------------------------------------------------
def _silence(ids: tuple[int, ...], seconds: float) -> Callable[[RunInputs, Feeder | None], RunInputs]:
    return lambda i, _f: silence_can(i, ids, _at(i, FAULT_AT_S), _at(i, FAULT_AT_S + seconds))


def _stamp_jumps(i: RunInputs, _f: Feeder | None) -> RunInputs:
    i = shift_cone_stamps(i, _at(i, FAULT_AT_S), _at(i, FAULT_AT_S + 1.5), 10_000_000)
    return shift_cone_stamps(i, _at(i, FAULT_AT_S + 3.0), _at(i, FAULT_AT_S + 4.5), -10_000_000)


def _burst(i: RunInputs, _f: Feeder | None) -> RunInputs:
    return can_burst(i, _at(i, FAULT_AT_S), _at(i, FAULT_AT_S + 2.0), 10, spread=False)


def _call(t_us: int, fn: Callable[[Feeder], None]) -> tuple[int, int, tuple[str, Callable[[Feeder], None]]]:
    return (t_us, 2, ("call", fn))


def _mark(o: Outcome, name: str) -> None:
    """When a fault's event really happened (the feeder may run late), on the start's wall clock."""
    o.marks[name] = o.feeder.now_wall()


def _marks(f: Feeder, o: Outcome, case: Case) -> list[Any]:
    """Marks at the fault's start and end, after the inputs due then (order 4)."""
    return [(f.at(case.t0_s), 4, ("call", lambda _f: _mark(o, "t0"))),
            (f.at(case.t1_s), 4, ("call", lambda _f: _mark(o, "t1")))]


def _bus_load_calls(f: Feeder, o: Outcome) -> list[Any]:
    load = BusLoad(f.iface, 5.0)

    def start(_f: Feeder) -> None:
        _mark(o, "load_start")
        load.start()

    def stop(_f: Feeder) -> None:
        load.stop()
        _mark(o, "load_end")
        o.notes.append(f"bus load: {load.tx_frames} frames on {load.iface} in {load.gen_elapsed_s:.2f} s "
                       f"({load.gen_fps:.0f}/s; cangen's target 4000/s); {load.error_frames} error frames, "
                       f"{load.bad_frames} wrong-length frames on our ids")
        o.marks["error_frames_sent"] = load.error_frames
        o.marks["bad_frames_sent"] = load.bad_frames
    return [_call(f.at(FAULT_AT_S), start), _call(f.at(FAULT_AT_S + 5.0), stop)]


def _publisher_calls(f: Feeder, o: Outcome) -> list[Any]:
    """The perception process (joined and matched before the drive, told the wall-minus-sim offset at its
    start), killed with SIGKILL at PUBLISHER_KILL_S, and its standby (imported, not joined) told to go at
    once: the gap is the new participant's joining and matching."""
    assert o.pub is not None and o.standby is not None
    pub, standby = o.pub, o.standby

    def first(fd: Feeder) -> None:
        pub.send_offset(fd.offset_s)

    def kill(_f: Feeder) -> None:
        pub.kill()
        _mark(o, "killed")

    def restart(fd: Feeder) -> None:
        standby.send_offset(fd.offset_s)
        _mark(o, "restarted")
    return [(f.t0_sim_us, -1, ("call", first)), _call(f.at(PUBLISHER_KILL_S), kill),
            _call(f.at(PUBLISHER_KILL_S), restart)]


def _second_publisher_calls(f: Feeder, o: Outcome) -> list[Any]:
    """A second participant publishing the same frames with the same stamps (a second perception
    instance started by mistake) from FAULT_AT_S for 4 s: the core refuses each copy it gets second."""
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from harness.dds_io import _qos, cones_message

    p = DomainParticipant(f.peer.domain_id)
    w = DataWriter(p, Topic(p, dt.TOPIC_CONES, dt.ConeArrayWithCovariance), _qos(True, False, 16))
    t0 = time.monotonic()
    while not w.get_matched_subscriptions() and time.monotonic() - t0 < START_TIMEOUT_S:
        time.sleep(0.05)  # matched to the node's reader before the drive: its copies must arrive
    o.marks["second_writer"] = 0.0
    out = []
    for t_rx, t, cones in f.inputs.cones:
        if f.at(FAULT_AT_S) <= t_rx < f.at(FAULT_AT_S + 4.0):
            out.append((t_rx, 3, ("call", lambda fd, t_rx=t_rx, t=t, c=cones: w.write(
                cones_message(fd.cone_stamp_us(t_rx, t), c)))))
    o.notes.append(f"second publisher: {len(out)} duplicate frames")
    o.marks["duplicates"] = float(len(out))
    f.keep += [p, w]
    return out


def _iface_calls(f: Feeder, o: Outcome) -> list[Any]:
    def down(fd: Feeder) -> None:
        delete_iface(fd.iface)
        _mark(o, "deleted")

    def up(fd: Feeder) -> None:
        create_iface(fd.iface)
        _mark(o, "created")
    return [_call(f.at(FAULT_AT_S), down), _call(f.at(FAULT_AT_S + 1.0), up)]


def _clock_calls(f: Feeder, o: Outcome) -> list[Any]:
    def fwd(_f: Feeder) -> None:
        step_clock(10.0)
    def back(_f: Feeder) -> None:
        step_clock(-10.0)
    return [_call(f.at(FAULT_AT_S), fwd), _call(f.at(FAULT_AT_S + 4.0), back)]


def _grew(name: str, path: tuple[str, ...], at_least: float = 1, absolute: bool = False
          ) -> Callable[[dict[str, Any], dict[str, Any], Outcome], list[str]]:
    """The counter at `path` in stats.json grew by at_least over the fault-free drive's (absolute: is at
    least at_least: for counters an overloaded fault-free drive may raise too)."""
    def check(s: dict[str, Any], b: dict[str, Any], _o: Outcome) -> list[str]:
        def get(d: dict[str, Any]) -> float:
            v: Any = d
            for k in path:
                v = v.get(k, {}) if isinstance(v, dict) else {}
            return float(v) if isinstance(v, (int, float)) else math.nan
        v, v0 = get(s), 0.0 if absolute else get(b)
        return [] if v - v0 >= at_least else [f"{name}: {v0} -> {v} (expected +{at_least} or more)"]
    return check


def _all(*checks: Callable[[dict[str, Any], dict[str, Any], Outcome], list[str]]
         ) -> Callable[[dict[str, Any], dict[str, Any], Outcome], list[str]]:
    return lambda s, b, o: [m for c in checks for m in c(s, b, o)]


CAN_SILENT = B.FAULT_CAN_SILENT
CASES = [
    Case("wheel_silent_0.2s", CAN_SILENT | B.FAULT_WHEEL_SILENT, FAULT_AT_S, FAULT_AT_S + 0.2,
         prepare=_silence((0x525,), 0.2)),
    Case("steer_silent_2s", CAN_SILENT | B.FAULT_STEER_SILENT, FAULT_AT_S, FAULT_AT_S + 2.0,
         prepare=_silence((0x523,), 2.0),
         counters=_grew("frames ahead of the odometry", ("counters", "frames_rejected_future"), 10, absolute=True)),
    # 20 s shortened to 10 s: a 20 s silence needs a drive of 30 s or more, and eleven such drives would
    # take the VM run past its ~8 minutes; the host replay variant runs the full 20 s.
    Case("wheel_silent_10s", CAN_SILENT | B.FAULT_WHEEL_SILENT, FAULT_AT_S, FAULT_AT_S + 10.0,
         prepare=_silence((0x525,), 10.0),
         counters=_grew("frames ahead of the odometry", ("counters", "frames_rejected_future"), 50, absolute=True),
         map_xfail="no odometry for 10 s: the core integrates across the gap from the samples either side of it "
                   "and the pose is lost (re-localising on the node's own map after a gap is not built)"),
    Case("bus_full_load_5s", B.FAULT_CAN_REJECTS, FAULT_AT_S, FAULT_AT_S + 5.0, calls=_bus_load_calls,
         counters=_all(_grew("wrong-length frames", ("can", "rejected_length"), 100),
                       _grew("error frames", ("live", "socketcan", "error_frames"), 100))),
    Case("publisher_killed_restarted", B.FAULT_PERCEPTION_SILENT, PUBLISHER_KILL_S, PUBLISHER_KILL_S,
         calls=_publisher_calls, cone_process=True),
    Case("second_publisher", B.FAULT_PERCEPTION_REJECTS, FAULT_AT_S, FAULT_AT_S + 4.0,
         calls=_second_publisher_calls,
         counters=_grew("duplicate frames refused as stale", ("counters", "frames_rejected_stale"), 20)),
    Case("cone_stamps_jump_10s", B.FAULT_CLOCK | B.FAULT_PERCEPTION_REJECTS | B.FAULT_PERCEPTION_SILENT,
         FAULT_AT_S, FAULT_AT_S + 4.5, prepare=_stamp_jumps,
         counters=_all(_grew("future stamps", ("dds", "rejected_future"), 10),
                       _grew("old stamps", ("dds", "rejected_too_old"), 10))),
    Case("realtime_stepped_10s", B.FAULT_CLOCK, FAULT_AT_S, FAULT_AT_S + 4.0, calls=_clock_calls, stamps="now",
         root=True, vm_only=True, counters=_grew("clock steps", ("live", "clock", "steps"), 2)),
    Case("interface_deleted_recreated", B.FAULT_CAN_DOWN | CAN_SILENT, FAULT_AT_S, FAULT_AT_S + 1.0,
         calls=_iface_calls, root=True, counters=_grew("socket re-opens", ("live", "socketcan", "reopens"), 1)),
    Case("can_burst_10x_2s", 0, FAULT_AT_S, FAULT_AT_S + 2.0, prepare=_burst,
         counters=_grew("CAN frames", ("can", "frames"), 1000)),
]
BASELINE = Case("fault_free", 0, 0.0, 0.0)


@pytest.fixture(scope="module")
def baseline(drive: Drive, vcan: Vcan, tmp_path_factory: pytest.TempPathFactory) -> Outcome:  # noqa: F811
    return _live(BASELINE, drive, vcan.iface, tmp_path_factory.mktemp("fm_baseline"))


def _table(case: Case, o: Outcome, base: Outcome, recovery: dict[str, float | None]) -> str:
    q, qb = o.quality, base.quality
    lat = o.stats.get("latency_us", {})
    lines = [f"== {case.name}: {o.quality.delta(qb)}",
             f"   map: {q.n_in_radius}/{q.n_true} within 0.5 m (fault-free {qb.n_in_radius}), off side {q.n_off_side} "
             f"({qb.n_off_side}), pose RMSE {q.pose_rmse_m:.3f} m ({qb.pose_rmse_m:.3f})",
             "   recovery: " + (", ".join(f"{k} {'never' if v is None else f'{v:.2f} s'}" for k, v in recovery.items())
                                or "no bit expected"),
             f"   max pose gap {o.max_pose_gap_s:.2f} s; feeder at most {o.feeder.late_s * 1e3:.0f} ms late, "
             f"{o.feeder.dropped_late}/{o.feeder.n_can} CAN frames dropped for lateness; "
             f"VM latency p99 {lat.get('p99', math.nan):.0f} us, max {lat.get('max', math.nan):.0f} us",
             "   counters: " + json.dumps({"can": o.stats.get("can", {}),
                                       **{k: o.stats.get("live", {}).get(k, {}) for k in ("socketcan", "clock")}}),
             "   dds: " + json.dumps({k: v for k, v in o.stats.get("dds", {}).items()
                                  if "rejected" in k or k == "samples"})]
    return "\n".join(lines + ["   " + n for n in o.notes])


def _check_bits(case: Case, o: Outcome, end_wall_s: float) -> tuple[list[str], dict[str, float | None]]:
    fails, recovery = [], {}
    t0 = o.marks.get("t0", o.feeder.wall(case.t0_s))
    for b in range(32):
        bit = 1 << b
        if not case.bits & bit:
            continue
        name = next(k[6:] for k, v in vars(B).items() if k.startswith("FAULT_") and v == bit)
        if first_set(o.rows, bit, t0, end_wall_s + 1.0) is None:
            fails.append(f"{name} never set between the fault's start and 1 s after its end")
        t_clear = first_clear(o.rows, bit, end_wall_s)
        recovery[name] = None if t_clear is None else t_clear - end_wall_s
        if t_clear is None or t_clear - end_wall_s > RECOVERY_S:
            fails.append(f"{name} not clear within {RECOVERY_S} s of the fault's end (recovery {recovery[name]})")
    return fails, recovery


def _run_case(case: Case, drive: Drive, vcan: Vcan, tmp: Path) -> Outcome:  # noqa: F811
    if case.root and not vcan.admin:
        pytest.skip(f"{case.name} needs root (ip link / date -s)")
    if case.vm_only and os.environ.get("CS_VM") != "1":
        pytest.skip(f"{case.name} steps CLOCK_REALTIME: only inside the test VM (CS_VM=1)")
    return _live(case, drive, vcan.iface, tmp)


_OUTCOMES: dict[str, Outcome] = {}


@pytest.fixture(scope="module", params=CASES, ids=[c.name for c in CASES])
def outcome(request: pytest.FixtureRequest, drive: Drive, vcan: Vcan,  # noqa: F811
            tmp_path_factory: pytest.TempPathFactory, baseline: Outcome) -> tuple[Case, Outcome]:
    case: Case = request.param
    o = _run_case(case, drive, vcan, tmp_path_factory.mktemp("fm_" + case.name))
    o.notes.append(f"outputs in {tmp_path_factory.getbasetemp()}")
    return case, o


@pytest.mark.vcan
def test_fault_is_seen_and_recovered(outcome: tuple[Case, Outcome], baseline: Outcome) -> None:
    case, o = outcome
    end = o.marks.get("t1", o.feeder.wall(case.t1_s))
    if o.pub is not None:
        firsts = sorted(o.pub.first_publish_wall_s())
        assert len(firsts) >= 2, f"the restarted publisher never published; log:\n{o.log}"
        end = firsts[1]
        o.notes.append(f"publisher killed at +0 s, restarted, first frame {firsts[1] - o.marks['killed']:.2f} s after")
    fails, recovery = _check_bits(case, o, end)
    fails += case.counters(o.stats, baseline.stats, o)
    realtime = o.feeder.dropped_late <= LATE_OK_SHARE * o.feeder.n_can
    if realtime and o.max_pose_gap_s > STALL_S:
        fails.append(f"pose stalled: {o.max_pose_gap_s:.2f} s without a pose (limit {STALL_S} s)")
    print(_table(case, o, baseline, recovery))
    assert not fails, f"{case.name}: " + "; ".join(fails) + "\n" + _table(case, o, baseline, recovery)
    if not realtime:
        pytest.skip(f"{case.name}: bits and counters hold; the stall check is not judged: the feeder dropped "
                    f"{o.feeder.dropped_late}/{o.feeder.n_can} CAN frames for lateness (limit {LATE_OK_SHARE:.0%}): "
                    "the drive was not real time")


@pytest.mark.vcan
def test_map_within_tolerance_of_the_fault_free_drive(outcome: tuple[Case, Outcome], baseline: Outcome) -> None:
    case, o = outcome
    q, qb = o.quality, baseline.quality
    late = max(f.dropped_late / max(1, f.n_can) for f in (o.feeder, baseline.feeder))
    if late > LATE_OK_SHARE:
        pytest.skip(f"{case.name}: map {q.delta(qb)} not judged: a feeder dropped {late:.1%} of the CAN frames for "
                    f"lateness (limit {LATE_OK_SHARE:.0%}): the drives were not real time (an overloaded VM host)")
    fails = []
    if q.n_in_radius < qb.n_in_radius - TOL_IN_RADIUS:
        fails.append(f"within 0.5 m {q.n_in_radius} < {qb.n_in_radius} - {TOL_IN_RADIUS}")
    if q.n_off_side > qb.n_off_side + TOL_OFF_SIDE:
        fails.append(f"off side {q.n_off_side} > {qb.n_off_side} + {TOL_OFF_SIDE}")
    if not q.pose_rmse_m <= qb.pose_rmse_m + TOL_POSE_RMSE_M:
        fails.append(f"pose RMSE {q.pose_rmse_m:.3f} > {qb.pose_rmse_m:.3f} + {TOL_POSE_RMSE_M} m")
    print(f"== {case.name}: map {q.delta(qb)}")
    if case.map_xfail:  # a strict expected failure: once the map holds, this fails and the mark must go
        if fails:
            pytest.xfail(f"{case.map_xfail}: " + "; ".join(fails))
        pytest.fail(f"{case.name}: the map is within tolerance now ({q.delta(qb)}): drop map_xfail")
    assert not fails, f"{case.name}: " + "; ".join(fails)


# ---- the host replay variant of the input-side faults ------------------------------------------------
@dataclass
class ReplayCase:
    name: str
    bits: int
    t0_s: float
    t1_s: float
    prepare: Callable[[RunInputs], RunInputs]
    map_xfail: str = ""


def _at_full(i: RunInputs, s: float) -> int:
    return i.t0_us + int(s * 1e6)


LONG_SILENCE = ("no odometry for 20 s: the core integrates across the gap and the pose is lost "
                "(re-localising on the node's own map after a gap is not built)")
REPLAY_CASES = [
    ReplayCase("wheel_silent_0.2s", CAN_SILENT | B.FAULT_WHEEL_SILENT, 8.0, 8.2,
               lambda i: silence_can(i, (0x525,), _at_full(i, 8.0), _at_full(i, 8.2))),
    ReplayCase("wheel_silent_2s", CAN_SILENT | B.FAULT_WHEEL_SILENT, 8.0, 10.0,
               lambda i: silence_can(i, (0x525,), _at_full(i, 8.0), _at_full(i, 10.0))),
    ReplayCase("wheel_silent_20s", CAN_SILENT | B.FAULT_WHEEL_SILENT, 8.0, 28.0,
               lambda i: silence_can(i, (0x525,), _at_full(i, 8.0), _at_full(i, 28.0)), LONG_SILENCE),
    ReplayCase("steer_silent_20s", CAN_SILENT | B.FAULT_STEER_SILENT, 8.0, 28.0,
               lambda i: silence_can(i, (0x523,), _at_full(i, 8.0), _at_full(i, 28.0)), LONG_SILENCE),
    ReplayCase("cone_stamps_+10s", B.FAULT_CLOCK, 8.0, 10.0,
               lambda i: shift_cone_stamps(i, _at_full(i, 8.0), _at_full(i, 10.0), 10_000_000)),
    ReplayCase("cone_stamps_-10s", B.FAULT_PERCEPTION_REJECTS, 8.0, 10.0,
               lambda i: shift_cone_stamps(i, _at_full(i, 8.0), _at_full(i, 10.0), -10_000_000)),
    ReplayCase("can_burst_10x_2s", 0, 8.0, 10.0, lambda i: can_burst(i, _at_full(i, 8.0), _at_full(i, 10.0), 10)),
]


def test_fault_replay_variants(tmp_path: Path) -> None:
    """The input-side faults on the full Skidpad (35 s, seed 0), replayed on the host: bits in faults.csv
    (the replay's clock is the inputs' arrival stamps, so set and clear times are exact: within 0.5 s of
    the fault's end), the map against the fault-free replay (TOL; the 20 s silences are expected to lose
    it, checked to), and the worst frame latency from the node's own stats: at most the budget
    ([loop] latency_budget_us) or three times the fault-free replay's worst on this (shared) machine."""
    from harness.latency_budget import budget_us

    full = make_run(REPO_ROOT / "tracks" / "skidpad.csv", 0, tmp_path / "full")
    inputs = load_inputs(full)
    base = run_replay(full, tmp_path / "base_out", algorithm="fastslam2")
    qb = judge(full, tmp_path / "base_out")
    limit_us = max(budget_us(REPO_ROOT / "config" / "coneslam.ini"), 3.0 * base.stats["latency_us"]["max"])
    lines, fails, lost = [f"fault-free: {qb}; worst frame {base.stats['latency_us']['max']:.0f} us"], [], []
    t0 = inputs.t0_us * 1e-6
    for c in REPLAY_CASES:
        run = write_inputs(full, tmp_path / c.name, c.prepare(inputs))
        r = run_replay(run, tmp_path / f"{c.name}_out", algorithm="fastslam2")
        q = judge(run, tmp_path / f"{c.name}_out")
        rows = read_faults_csv(tmp_path / f"{c.name}_out" / "faults.csv")
        lat = r.stats["latency_us"]
        rec = []
        for b in (b for b in range(32) if c.bits & (1 << b)):
            if first_set(rows, 1 << b, t0 + c.t0_s, t0 + c.t1_s + 0.5) is None:
                fails.append(f"{c.name}: bit {1 << b:#x} never set")
            t_clear = first_clear(rows, 1 << b, t0 + c.t1_s)
            rec.append(f"{1 << b:#x} clear after {'never' if t_clear is None else f'{t_clear - t0 - c.t1_s:.3f} s'}")
            if t_clear is None or t_clear - t0 - c.t1_s > 0.5:
                fails.append(f"{c.name}: bit {1 << b:#x} not clear 0.5 s after the fault")
        within = (q.n_in_radius >= qb.n_in_radius - TOL_IN_RADIUS and q.n_off_side <= qb.n_off_side + TOL_OFF_SIDE
                  and q.pose_rmse_m <= qb.pose_rmse_m + TOL_POSE_RMSE_M)
        if c.map_xfail:
            lost.append(c.name) if not within else fails.append(f"{c.name}: map within tolerance now: drop map_xfail")
        elif not within:
            fails.append(f"{c.name}: map {q.delta(qb)}")
        if lat["max"] > limit_us:
            fails.append(f"{c.name}: worst frame {lat['max']:.0f} us > {limit_us:.0f} us")
        lines.append(f"{c.name}: {q.delta(qb)}; worst frame {lat['max']:.0f} us, p99 {lat['p99']:.0f} us; "
                     f"{'; '.join(rec) or 'no bit expected'}; core rejected "
                     f"{ {k: v for k, v in r.stats['counters'].items() if k.startswith('frames_rejected') and v} }")
    print("\n".join(lines))
    assert not fails, "; ".join(fails) + "\n" + "\n".join(lines)
    assert lost == [c.name for c in REPLAY_CASES if c.map_xfail], lost
