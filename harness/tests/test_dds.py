"""DDS interop on this host: Python (cyclonedds 11.0.1) against the node's C adapter (Cyclone 0.10.2).

The C side is tests/dds_probe (a build target): it opens firmware/dds/cs_dds.c on a loopback-only domain,
prints every frame it validated or rejected, feeds accepted frames into the real core and publishes
pose, map updates, map and status. These tests publish valid and invalid cone samples, check the
probe's verdicts and counters, and check that its topics arrive here with the right content.

Also: the Python types mirror the IDL field for field (the C side carries no type information, so
nothing else checks the layouts), and a bad domain id fails with a message naming it.

Logs: the probe's stderr goes to out/dds/<test>/probe.stderr (printed on failure).
"""

import json
import math
import queue
import re
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from harness import dds_types as dt
from harness.dds_io import DdsPeer, cones_message, loopback_env, map_cones, now_us, pose_yaw_rad, unique_domain_id

REPO_ROOT = Path(__file__).resolve().parents[2]
IDL_DIR = REPO_ROOT / "firmware" / "dds" / "idl"
OUT_DIR = REPO_ROOT / "out" / "dds"

# Positions match to the bit: the decoder copies doubles, nothing is computed.
# Map positions: the car stands still at the origin, so map = vehicle frame up to the filter's noise;
# 0.3 m is well inside the 0.5 m evaluation radius (docs/evaluation.md) and far above the expected error.
MAP_TOL_M = 0.3

SCENE = [(6.0, 2.0, "blue"), (10.0, 2.25, "blue"), (6.0, -2.0, "yellow"), (10.0, -2.25, "yellow"),
         (4.0, 1.5, "orange"), (3.0, -1.5, "big_orange")]
TAG_CODE = {"unknown": 0, "blue": 1, "yellow": 2, "orange": 3, "big_orange": 4}


@pytest.fixture(scope="module")
def probe_bin(build_dir: Path) -> Path:
    exe = build_dir / "tests" / "dds_probe"
    if not exe.exists():
        pytest.fail(f"{exe} does not exist: build it (cmake --build {build_dir} --target dds_probe)")
    return exe


class Probe:
    """tests/dds_probe as a child process; its stdout JSON lines arrive on a queue."""

    def __init__(self, exe: Path, args: list[str], log_dir: Path, env: dict[str, str]) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stderr_path = log_dir / "probe.stderr"
        self._stderr = self.stderr_path.open("w")
        self.cmd = [str(exe), *args]
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                     text=True, env=env)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.transcript: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def event(self, timeout_s: float = 10.0) -> dict[str, Any]:
        try:
            line = self.lines.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"probe said nothing for {timeout_s} s; {self.where()}") from None
        if line is None:
            raise AssertionError(f"probe exited ({self.proc.wait()}); {self.where()}")
        self.transcript.append(line.rstrip())
        return json.loads(line)

    def expect(self, kind: str, timeout_s: float = 10.0) -> dict[str, Any]:
        ev = self.event(timeout_s)
        assert ev["event"] == kind, f"expected a {kind!r} event, got {ev}; {self.where()}"
        return ev

    def where(self) -> str:
        self._stderr.flush()
        return f"probe stderr in {self.stderr_path}:\n{self.stderr_path.read_text()[-2000:]}"

    def finish(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._stderr.close()
        return rc


def _scene_frame(stamp_us: int) -> dt.ConeArrayWithCovariance:
    return cones_message(stamp_us, SCENE)


def test_interop_end_to_end(probe_bin: Path, request: pytest.FixtureRequest) -> None:
    domain = unique_domain_id(request.node.nodeid)
    cap = 8
    plan: list[tuple[str, Callable[[], dt.ConeArrayWithCovariance]]] = []  # (expected verdict, message maker)
    t = now_us() - 10_000

    def stamp() -> int:
        # Increasing stamps just behind the wall clock (the node checks age against CLOCK_REALTIME).
        nonlocal t
        t = max(t + 1000, now_us() - 10_000)
        return t

    # Messages are made at send time, so their stamps are fresh.
    def valid() -> dt.ConeArrayWithCovariance:
        return _scene_frame(stamp())

    def nan_point() -> dt.ConeArrayWithCovariance:
        m = _scene_frame(stamp())
        m.yellow_cones[1].point.x = math.nan  # type: ignore[index]  # an IDL sequence holds a list
        return m

    def inf_cov() -> dt.ConeArrayWithCovariance:
        m = _scene_frame(stamp())
        m.blue_cones[0].covariance[3] = math.inf  # type: ignore[index]  # an IDL sequence holds a list
        return m

    def far() -> dt.ConeArrayWithCovariance:
        return cones_message(stamp(), SCENE[:2] + [(150.0, 0.0, "unknown")])

    def over_cap() -> dt.ConeArrayWithCovariance:
        return cones_message(stamp(), [(5.0 + 0.5 * i, 1.0, "unknown") for i in range(cap + 1)])

    def huge() -> dt.ConeArrayWithCovariance:
        # Far more than the node's receive buffer holds: rejected from its size alone, never copied.
        # (Deserialised by Cyclone 0.10.2 into a fixed buffer, this would overwrite memory: cs_dds.h.)
        return cones_message(stamp(), [(5.0, 0.001 * i, "blue") for i in range(5000)])

    def wrong_frame() -> dt.ConeArrayWithCovariance:
        return cones_message(stamp(), SCENE, frame_id="map")

    def too_old() -> dt.ConeArrayWithCovariance:
        return cones_message(now_us() - 2_000_000, SCENE)

    def future() -> dt.ConeArrayWithCovariance:
        return cones_message(now_us() + 2_000_000, SCENE)

    def bad_nanosec() -> dt.ConeArrayWithCovariance:
        m = _scene_frame(stamp())
        m.header.stamp.nanosec = 1_500_000_000
        return m

    def empty() -> dt.ConeArrayWithCovariance:
        return cones_message(stamp(), [])

    plan += [("frame", valid)] * 5
    plan += [("nonfinite", nan_point), ("nonfinite", inf_cov), ("range", far), ("capacity", over_cap),
             ("capacity", huge), ("frame_id", wrong_frame), ("too_old", too_old), ("future", future),
             ("malformed", bad_nanosec), ("frame", empty)]
    plan += [("frame", valid)] * 5
    n = len(plan)

    log_dir = OUT_DIR / request.node.name
    probe = Probe(probe_bin, ["--domain", str(domain), "--samples", str(n), "--cap", str(cap), "--wait", "fd",
                              "--loopback", "--timeout-s", "25"], log_dir, loopback_env())
    try:
        ready = probe.expect("ready")
        assert ready["domain"] == domain
        with DdsPeer(domain) as peer:
            match_s = peer.wait_matched(timeout_s=20.0)
            print(f"DDS matched in {match_s:.2f} s on domain {domain}")
            sent: list[tuple[str, dt.ConeArrayWithCovariance]] = []
            for want, make in plan:
                msg = make()
                sent.append((want, msg))
                t_send = time.monotonic()
                peer.publish(msg)
                ev = probe.event()
                rtt_ms = (time.monotonic() - t_send) * 1e3
                if want == "frame":
                    assert ev["event"] == "frame", f"{make.__name__}: {ev}; {probe.where()}"
                    assert ev["stamp_us"] == msg.header.stamp.to_us()
                    want_cones = sorted((x, y, TAG_CODE[tag]) for x, y, tag in map_cones(msg))
                    got_cones = sorted((x, y, tag) for x, y, tag in ev["cones"])
                    assert got_cones == want_cones, f"{make.__name__}: cones differ"
                    assert ev["core"] == "ok", f"core refused the frame: {ev}"
                else:
                    assert ev == {"event": "reject", "reason": want}, f"{make.__name__}: {ev}; {probe.where()}"
                assert rtt_ms < 2000.0, f"{make.__name__}: verdict after {rtt_ms:.0f} ms"

            pub = probe.expect("published")
            allocs = probe.expect("allocs")
            print("probe published:", json.dumps(pub))
            print("probe allocations on the loop thread:", json.dumps(allocs))
            n_frames = sum(1 for w, _ in plan if w == "frame")
            assert pub["samples"] == n
            assert pub["accepted"] == n_frames
            want_rejected = {r: sum(1 for w, _ in plan if w == r) for r in
                             ("malformed", "nonfinite", "range", "capacity", "frame_id", "too_old", "future")}
            assert pub["rejected"] == want_rejected
            assert pub["map"] == "ok" and pub["status"] == "ok" and pub["writes_failed"] == 0

            # --- the probe's outputs, as a ROS 2 subscriber would see them ---
            the_map = peer.wait_for(peer.map_reader, timeout_s=10.0, what="map")
            assert the_map.header.frame_id == "map"
            cones = map_cones(the_map)
            assert len(cones) == pub["map_cones"]
            for x, y, tag in SCENE:
                near = [c for c in cones if math.hypot(c[0] - x, c[1] - y) < MAP_TOL_M]
                assert len(near) == 1, f"map cone for {tag} at ({x}, {y}): {near} in {cones}"
                assert near[0][2] == tag
            assert len(cones) == len(SCENE)
            for c in the_map.blue_cones + the_map.yellow_cones:
                cov = c.covariance
                assert cov[1] == cov[2] and cov[0] > 0.0 and cov[3] > 0.0

            status = peer.wait_for(peer.status_reader, timeout_s=10.0, what="status")
            assert status.algorithm == "fastslam2"
            assert status.mode == dt.StatusConstants.MODE_MAPPING
            assert status.cones_in_map == len(SCENE)
            assert status.cones_samples == n
            assert status.cones_frames_accepted == n_frames
            assert status.cones_rejected_nonfinite == want_rejected["nonfinite"]
            assert status.cones_rejected_range == want_rejected["range"]
            assert status.cones_rejected_capacity == want_rejected["capacity"]
            assert status.cones_rejected_frame_id == want_rejected["frame_id"]
            assert status.cones_rejected_too_old == want_rejected["too_old"]
            assert status.cones_rejected_future == want_rejected["future"]
            assert status.cones_rejected_malformed == want_rejected["malformed"]
            assert status.cones_rejected_core == 0
            assert status.latency_count == n_frames
            assert status.faults & dt.StatusConstants.FAULT_PERCEPTION_REJECTS
            assert abs(status.header.stamp.to_us() - now_us()) < 30_000_000

            # Pose is reliable keep-last 1 at the writer: a reader always gets the newest pose, and on
            # loopback usually every one; only the newest is guaranteed.
            last_stamp_us = max(m.header.stamp.to_us() for w, m in sent if w == "frame")
            last = peer.wait_for(peer.pose_reader, lambda p: p.header.stamp.to_us() == last_stamp_us, timeout_s=10.0,
                                 what=f"pose stamped {last_stamp_us}")
            assert last.header.frame_id == "map" and last.child_frame_id == "base_footprint"
            # Standing still at the origin: the pose stays there (tolerance: filter noise, a few cm).
            assert math.hypot(last.pose.pose.position.x, last.pose.pose.position.y) < 0.2
            assert abs(pose_yaw_rad(last)) < 0.05
            c = last.pose.covariance
            assert all(c[6 * i + j] == c[6 * j + i] for i in range(6) for j in range(6))
            assert c[0] > 0 and c[7] > 0 and c[35] > 0 and c[14] == 0.0
            assert last.twist.covariance[0] == pytest.approx(0.01) and last.twist.covariance[35] == pytest.approx(0.001)

            updates = [u for m in peer.take_all(peer.updates_reader) for u in m.updates]
            new_ids = {u.id for u in updates if u.flag == dt.ConeUpdateConstants.NEW}
            assert len(new_ids) >= len(SCENE)
            assert all(u.flag in (0, 1, 2) and 0 <= u.tag <= 4 for u in updates)
            assert pub["updates_published"] >= 1

            # Measured allocation behaviour (firmware/dds/cs_dds.h "What allocates"): taking a cone sample
            # allocates nothing on the loop thread, accepted or rejected.
            if ready["alloc_counted"]:
                assert allocs["take"]["allocs"] == 0, allocs
                assert allocs["take_none"]["allocs"] == 0, allocs
    finally:
        rc = probe.finish()
    assert rc == 0, f"probe exit {rc}; {probe.where()}"


def test_waitset_env_config_frame_id_option_and_xcdr2(probe_bin: Path, request: pytest.FixtureRequest) -> None:
    """The other wait path (waitset), the config from CYCLONEDDS_URI, a configured input frame, and a
    publisher that sends XCDR2 instead of ROS 2's plain CDR."""
    domain = unique_domain_id(request.node.nodeid)
    probe = Probe(probe_bin, ["--domain", str(domain), "--samples", "3", "--wait", "waitset", "--frame-id", "lidar",
                              "--max-age-us", "0", "--max-future-us", "-1"],
                  OUT_DIR / request.node.name, loopback_env())
    try:
        probe.expect("ready")
        with DdsPeer(domain) as peer:
            xcdr2 = DataWriter(peer.participant, Topic(peer.participant, dt.TOPIC_CONES, dt.ConeArrayWithCovariance),
                               Qos(Policy.Reliability.Reliable(1_000_000_000),
                                   Policy.DataRepresentation(use_xcdrv2_representation=True)))
            peer.wait_matched(outputs=False)
            peer.publish(cones_message(1_000_000, SCENE[:3], frame_id="lidar"))  # an old stamp: age check off
            ev = probe.expect("frame")
            assert ev["stamp_us"] == 1_000_000 and ev["n"] == 3
            peer.publish(cones_message(now_us(), SCENE[:3], frame_id="base_footprint"))
            assert probe.event() == {"event": "reject", "reason": "frame_id"}
            t0 = time.monotonic()
            while not xcdr2.get_matched_subscriptions():
                assert time.monotonic() - t0 < 20.0, "XCDR2 writer did not match"
                time.sleep(0.01)
            msg = cones_message(2_000_000, SCENE, frame_id="lidar")
            xcdr2.write(msg)
            ev = probe.expect("frame")
            assert ev["stamp_us"] == 2_000_000
            assert sorted(ev["cones"]) == sorted([x, y, TAG_CODE[tag]] for x, y, tag in map_cones(msg))
            probe.expect("published")
    finally:
        rc = probe.finish()
    assert rc == 0, probe.where()


def test_bad_domain_is_named(probe_bin: Path, tmp_path: Path) -> None:
    proc = subprocess.run([str(probe_bin), "--domain", "300", "--samples", "1", "--loopback"], capture_output=True,
                          text=True, timeout=30, env=loopback_env())
    assert proc.returncode == 2
    assert "domain 300" in proc.stderr and "0..232" in proc.stderr, proc.stderr


# ---- the Python types mirror firmware/dds/idl/*.idl ----------------------------------------------------------

_IDL_PRIM = {"double": "float64", "int32": "int32", "uint32": "uint32", "uint64": "uint64", "uint8": "uint8",
             "string": "string"}


def _parse_idl() -> tuple[dict[str, list[tuple[str, str]]], dict[str, dict[str, int]]]:
    """Structs (full name -> [(field, type)]) and constant modules (name -> {const: value}) of our IDL."""
    structs: dict[str, list[tuple[str, str]]] = {}
    consts: dict[str, dict[str, int]] = {}
    for path in sorted(IDL_DIR.glob("*.idl")):
        text = re.sub(r"//[^\n]*", "", path.read_text())
        text = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
        tokens = re.findall(r"::|[A-Za-z_][A-Za-z0-9_]*|\d+|[{};<>\[\]=,]", text)
        scope: list[str] = []
        kinds: list[str] = []
        i = 0
        while i < len(tokens):
            tok = tokens[i]
            if tok == "module":
                scope.append(tokens[i + 1])
                kinds.append("module")
                i += 3
            elif tok == "struct":
                name = "::".join(scope + [tokens[i + 1]])
                fields: list[tuple[str, str]] = []
                i += 3
                while tokens[i] != "}":
                    j = tokens.index(";", i)
                    decl = tokens[i:j]
                    if decl[0] == "sequence":
                        typ = "sequence<" + "".join(decl[2:decl.index(">")]) + ">"
                        fname = decl[-1]
                    elif "[" in decl:
                        k = decl.index("[")
                        typ = _IDL_PRIM.get("".join(decl[:k - 1]), "".join(decl[:k - 1])) + f"[{decl[k + 1]}]"
                        fname = decl[k - 1]
                    else:
                        typ = "".join(decl[:-1])
                        typ = _IDL_PRIM.get(typ, typ)
                        fname = decl[-1]
                    fields.append((fname, typ))
                    i = j + 1
                structs[name] = fields
                i += 2
            elif tok == "const":
                consts.setdefault(scope[-1], {})[tokens[i + 2]] = int(tokens[i + 4])
                i += 6
            elif tok == "}":
                scope.pop()
                kinds.pop()
                i += 2
            else:
                raise AssertionError(f"{path.name}: unexpected token {tok!r}")
    return structs, consts


def _py_type(annotation: Any) -> str:
    if isinstance(annotation, type) and hasattr(annotation, "__idl_typename__"):
        return annotation.__idl_typename__
    if annotation is str:
        return "string"
    meta = getattr(annotation, "__metadata__", None)
    assert meta, f"unexpected annotation {annotation!r}"
    m = meta[0]
    if isinstance(m, str):
        # byte is the same single octet as uint8 on the wire (dds_types.py says why it is byte).
        return "uint8" if m == "byte" else m
    text = repr(m)
    if mm := re.fullmatch(r"array\[(\w+), (\d+)\]", text):
        return f"{mm.group(1)}[{mm.group(2)}]"
    if text.startswith("sequence["):
        return f"sequence<{m.subtype.__idl_typename__}>"
    raise AssertionError(f"unexpected annotation {annotation!r}")


def test_python_types_mirror_idl() -> None:
    structs, consts = _parse_idl()
    py = {cls.__idl_typename__: cls for cls in vars(dt).values()
          if isinstance(cls, type) and issubclass(cls, IdlStruct) and cls is not IdlStruct}
    assert set(py) == set(structs), f"only in IDL: {set(structs) - set(py)}, only in Python: {set(py) - set(structs)}"
    for name, fields in structs.items():
        got_fields = [(f, _py_type(a)) for f, a in py[name].__annotations__.items()]
        assert got_fields == fields, f"{name}: Python {got_fields} != IDL {fields}"
        assert py[name].__idl_annotations__.get("extensibility") == "final", name
    for module, cls in (("ConeUpdate_Constants", dt.ConeUpdateConstants), ("Status_Constants", dt.StatusConstants)):
        got = {k: v for k, v in vars(cls).items() if k.isupper()}
        assert got == consts[module], module
    # Fault bits are single, distinct bits.
    bits = [v for k, v in consts["Status_Constants"].items() if k.startswith("FAULT_")]
    assert all(b & (b - 1) == 0 for b in bits) and len(set(bits)) == len(bits)
