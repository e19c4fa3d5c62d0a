"""SocketCAN adapter on a real (virtual) CAN bus: firmware/socketcan/cs_socketcan.c via tests/socketcan_probe.

python-can (interface='socketcan') sends frames encoded with harness/can_codec.py (the DBC), plus
malformed ones; the probe receives them through the node's kernel filters and decodes them with
cs_can_odom. Checked: decoded values (within quantisation), kernel stamps (monotonic, inside the send
window), rejections by reason, ids the kernel filters out, CAN FD rejection, the kernel's drop counter,
and the fault state across `ip link set vcan0 down/up` and a deleted-and-recreated interface.

The tests marked `vcan` need a kernel with CAN and an interface vcan0 (created here when missing and
allowed). This host's kernel has none: run them with scripts/vm-test.sh (a virtme-ng VM). On a Linux box
or the car, `pytest -m vcan harness/tests` runs them directly (as root for the down/up tests).
The unmarked test checks, on any host, that opening fails with a clear message.
Logs of every probe run: out/socketcan/<test>/probe.jsonl (and probe.stderr).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest

from harness.can_codec import CanCodec, DynamicsSample, SteerSample, WheelSpeedsSample

REPO_ROOT = Path(__file__).resolve().parents[2]
LOG_ROOT = REPO_ROOT / "out" / "socketcan"
IFACE = os.environ.get("CS_VCAN_IFACE", "vcan0")

# Kernel stamp vs. the sender's clock: both are CLOCK_REALTIME on one machine and the kernel stamps the
# frame inside the send call, so the stamp lies in [before send, after send]; 1 ms covers the
# microsecond truncation on both sides and nothing else.
STAMP_SLACK_US = 1000
# cs_can_odom's staleness limits (cs_can_odom_init): steering / yaw rate older than this at a wheel-speed
# frame is left out of the sample.
STEER_MAX_AGE_US = 50_000
YAW_MAX_AGE_US = 50_000
# Emulated CPU (TCG): generous waits for processes; none of them is a latency budget.
EVENT_TIMEOUT_S = 20.0


# ---- environment -------------------------------------------------------------------------------------
def af_can_error() -> str | None:
    """None when this kernel can open a raw CAN socket, else the OS's reason."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return e.strerror or str(e)
    s.close()
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    ip = shutil.which("ip") or "/sbin/ip"
    return subprocess.run([ip, *args], capture_output=True, text=True, timeout=15, check=check)


def _iface_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def _iface_mtu(name: str) -> int:
    try:
        return int(Path("/sys/class/net", name, "mtu").read_text())
    except OSError:
        return 0


def _is_admin() -> bool:
    return os.geteuid() == 0


def _create_vcan(name: str) -> None:
    if not _iface_exists(name):
        subprocess.run(["modprobe", "vcan"], capture_output=True, timeout=30)
        _ip("link", "add", "dev", name, "type", "vcan")
    _ip("link", "set", "up", name)


@dataclass
class Vcan:
    iface: str
    admin: bool          # may set it down/up, delete and re-create it
    fd_capable: bool     # MTU 72: CAN FD frames can be sent on it


@pytest.fixture(scope="module")
def vcan() -> Iterator[Vcan]:
    why = af_can_error()
    if why is not None:
        pytest.skip(f"no SocketCAN in this kernel (socket(AF_CAN): {why}); run these with scripts/vm-test.sh")
    created = False
    if not _iface_exists(IFACE):
        if not _is_admin():
            pytest.skip(f"{IFACE} does not exist and creating it needs root (ip link add dev {IFACE} type vcan)")
        try:
            _create_vcan(IFACE)
        except (subprocess.CalledProcessError, OSError) as e:
            err = getattr(e, "stderr", "") or str(e)
            pytest.skip(f"{IFACE} does not exist and could not be created: {err.strip()}")
        created = True
    admin = _is_admin()
    if admin:
        _ip("link", "set", "up", IFACE)
        if _iface_mtu(IFACE) != 72:  # CAN FD MTU, for the FD rejection check (vcan only changes it while down)
            _ip("link", "set", IFACE, "down", check=False)
            _ip("link", "set", IFACE, "mtu", "72", check=False)
            _ip("link", "set", "up", IFACE, check=False)
    yield Vcan(IFACE, admin, _iface_mtu(IFACE) == 72)
    if created:
        _ip("link", "del", IFACE, check=False)
    elif admin and _iface_exists(IFACE):
        _ip("link", "set", "up", IFACE, check=False)


@pytest.fixture(scope="module")
def probe_exe(build_dir: Path) -> Path:
    p = build_dir / "tests" / "socketcan_probe"
    if not p.exists():
        pytest.fail(f"{p} is missing: cmake --build {build_dir} --target socketcan_probe")
    return p


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec(channel=IFACE)


@pytest.fixture()
def log_dir(request: pytest.FixtureRequest) -> Path:
    d = LOG_ROOT / request.node.name.replace("/", "_").replace("[", "_").replace("]", "")
    d.mkdir(parents=True, exist_ok=True)
    return d


# ---- the probe -----------------------------------------------------------------------------------------
@dataclass
class Probe:
    """socketcan_probe as a child process; its JSON lines collected by a reader thread."""

    exe: Path
    iface: str
    n_frames: int
    log_dir: Path
    args: tuple[str, ...] = ()
    events: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._cv = threading.Condition()
        self._log = (self.log_dir / "probe.jsonl").open("w")
        self._err = (self.log_dir / "probe.stderr").open("w")
        cmd = [str(self.exe), self.iface, str(self.n_frames), *self.args]
        self._log.write(json.dumps({"cmd": cmd}) + "\n")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._err, text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                ev = {"event": "garbage", "line": line}
            with self._cv:
                self.events.append(ev)
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def wait_for(self, pred: Callable[[dict], bool], what: str, timeout_s: float = EVENT_TIMEOUT_S,
                 start: int = 0) -> dict:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            i = start
            while True:
                while i < len(self.events):
                    if pred(self.events[i]):
                        return self.events[i]
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    break
                self._cv.wait(min(left, 0.2))
        raise AssertionError(f"probe: no {what} within {timeout_s} s (exit {self.proc.poll()}); "
                             f"logs: {self.log_dir}")

    def wait_open(self) -> dict:
        ev = self.wait_for(lambda e: e["event"] in ("open", "open_failed"), "open line")
        assert ev["event"] == "open", f"probe could not open {self.iface}: {ev.get('error')} (logs: {self.log_dir})"
        return ev

    def frames(self) -> list[dict]:
        with self._cv:
            return [e for e in self.events if e["event"] == "frame"]

    def count(self, event: str) -> int:
        with self._cv:
            return sum(1 for e in self.events if e["event"] == event)

    def finish(self, timeout_s: float = EVENT_TIMEOUT_S) -> dict:
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._reader.join(timeout=5)
        self._log.close()
        self._err.close()
        ends = [e for e in self.events if e["event"] == "end"]
        assert ends, f"probe printed no end line (exit {rc}); logs: {self.log_dir}"
        assert rc == 0, f"probe exit {rc}: {ends[-1]['frames']} of {self.n_frames} frames; logs: {self.log_dir}"
        check_no_heap(ends[-1], self.log_dir)
        return ends[-1]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def check_no_heap(end: dict, log_dir: Path) -> None:
    """No malloc/calloc/realloc/free from the open line to the end line (-1: a sanitizer build, not counted)."""
    assert end["heap_calls"] in (0, -1), f"{end['heap_calls']} heap calls after open; logs: {log_dir}"


@pytest.fixture()
def start_probe(probe_exe: Path, log_dir: Path, vcan: Vcan) -> Iterator[Callable[..., Probe]]:
    started: list[Probe] = []

    def start(n_frames: int, *args: str) -> Probe:
        p = Probe(probe_exe, vcan.iface, n_frames, log_dir, tuple(args))
        started.append(p)
        p.wait_open()
        return p

    yield start
    for p in started:
        p.kill()


def _bus(vcan: Vcan):  # noqa: ANN202 - can.BusABC
    import can
    return can.Bus(interface="socketcan", channel=vcan.iface, fd=vcan.fd_capable, receive_own_messages=False)


@dataclass
class Sent:
    msg: can.Message
    before_us: int
    after_us: int


def _send(bus, msg) -> Sent:  # noqa: ANN001
    before = time.time_ns() // 1000
    bus.send(msg, timeout=1.0)
    after = time.time_ns() // 1000
    return Sent(msg, before, after)


def _raw(arbitration_id: int, data: bytes, **kw) -> object:  # noqa: ANN003
    import can
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw)


# ---- live tests ----------------------------------------------------------------------------------------
@pytest.mark.vcan
def test_decoded_values_and_stamps(vcan: Vcan, codec: CanCodec, start_probe: Callable[..., Probe]) -> None:
    rng = np.random.default_rng(20261214)
    n_cycles = 40
    probe = start_probe(3 * n_cycles)
    sent: list[tuple[str, float | tuple[float, ...], Sent]] = []
    with _bus(vcan) as bus:
        for _ in range(n_cycles):
            steer = float(rng.uniform(-0.35, 0.35))           # rad, inside ±21 deg
            yaw = float(rng.uniform(-2.0, 2.0))               # rad/s
            wheels = tuple(float(v) for v in rng.uniform(0.0, 120.0, size=4))  # rad/s, < 1250 rpm
            sent.append(("steer", steer, _send(bus, codec.encode_steer(0, steer))))
            sent.append(("yaw", yaw, _send(bus, codec.encode_dynamics(0, yaw))))
            sent.append(("speeds", wheels, _send(bus, codec.encode_speeds(0, *wheels))))
    end = probe.finish()
    frames = probe.frames()
    assert len(frames) == len(sent), f"logs: {probe.log_dir}"

    steer_lsb_rad = codec.signal_scale_si("VCU2AI_Steer", "ANGLE")
    yaw_lsb_radps = codec.signal_scale_si("AI2LOG_Dynamics2", "Yaw_rate_degps")
    wheel_lsb_radps = codec.signal_scale_si("VCU2AI_Speeds", "FL_WHEEL_SPEED")
    last_steer_us = last_yaw_us = None
    last_stamp = 0
    n_samples = 0
    for (kind, value, s), f in zip(sent, frames):
        msg = s.msg
        assert f["id"] == msg.arbitration_id and f["len"] == len(msg.data)
        assert bytes.fromhex(f["data"]) == bytes(msg.data)
        # Kernel receive stamps: in order, and inside the send call's window.
        assert f["stamp_us"] >= last_stamp, "kernel stamps went backwards"
        last_stamp = f["stamp_us"]
        assert s.before_us - STAMP_SLACK_US <= f["stamp_us"] <= s.after_us + STAMP_SLACK_US, (
            f"stamp {f['stamp_us']} outside the send window [{s.before_us}, {s.after_us}]")
        ref = codec.decode(msg)  # cantools on the same bytes: the C decode must agree to rounding
        if kind == "steer":
            assert f["result"] == "steer" and isinstance(ref, SteerSample)
            assert abs(f["steer_rad"] - value) <= steer_lsb_rad / 2 + 1e-12   # half an LSB: the encoder rounds
            assert math.isclose(f["steer_rad"], ref.angle_rad, rel_tol=1e-12, abs_tol=1e-15)
            last_steer_us = f["stamp_us"]
        elif kind == "yaw":
            assert f["result"] == "yaw_rate" and isinstance(ref, DynamicsSample)
            assert abs(f["yaw_rate_radps"] - value) <= yaw_lsb_radps / 2 + 1e-12
            assert math.isclose(f["yaw_rate_radps"], ref.yaw_rate_radps, rel_tol=1e-12, abs_tol=1e-15)
            last_yaw_us = f["stamp_us"]
        else:
            fresh_steer = last_steer_us is not None and f["stamp_us"] - last_steer_us <= STEER_MAX_AGE_US
            if not fresh_steer:  # the emulated CPU can stall the sender past the staleness limit
                assert f["result"] == "speeds_without_steer"
                continue
            assert f["result"] == "sample", f
            assert isinstance(ref, WheelSpeedsSample) and isinstance(value, tuple)
            n_samples += 1
            smp = f["sample"]
            assert smp["stamp_us"] == f["stamp_us"]
            got = (smp["fl_radps"], smp["fr_radps"], smp["rl_radps"], smp["rr_radps"])
            for g, v, r in zip(got, value, (ref.fl_radps, ref.fr_radps, ref.rl_radps, ref.rr_radps)):
                assert abs(g - v) <= wheel_lsb_radps / 2 + 1e-12
                assert math.isclose(g, r, rel_tol=1e-12, abs_tol=1e-15)
            assert smp["steer_rad"] == f["steer_rad"]
            assert smp["has_yaw_rate"] == (last_yaw_us is not None and f["stamp_us"] - last_yaw_us <= YAW_MAX_AGE_US)
            if smp["has_yaw_rate"]:
                assert smp["yaw_rate_radps"] == f["yaw_rate_radps"]
    assert n_samples >= n_cycles * 0.8, f"only {n_samples} of {n_cycles} wheel-speed frames became samples"
    sc, od = end["socketcan"], end["can_odom"]
    assert sc["frames"] == len(sent) and sc["rx_total"] == len(sent)
    assert sc["dropped"] == 0 and sc["no_kernel_stamp"] == 0 and sc["read_errors"] == 0
    assert od["samples"] == n_samples and od["steers"] == n_cycles and od["yaw_rates"] == n_cycles
    assert end["fault"] == 0


@pytest.mark.vcan
def test_malformed_unknown_and_fd_frames(vcan: Vcan, codec: CanCodec, start_probe: Callable[..., Probe]) -> None:
    import can
    good_steer = codec.encode_steer(0, 0.1)
    good_speeds = codec.encode_speeds(0, 10.0, 10.0, 10.0, 10.0)
    unknown = [  # never reach the probe: the kernel filters them
        _raw(0x100, b"\x01\x02"),
        _raw(0x524, b"\x00" * 8),                              # the neighbour of 0x525
        _raw(0x7FF, b"\xff"),
        _raw(0x525, bytes(good_speeds.data), is_extended_id=True),  # same low bits, 29-bit id
        can.Message(arbitration_id=0x525, is_remote_frame=True, dlc=8, is_extended_id=False),
        _raw(codec.steer_id | 0x1000, bytes(good_steer.data), is_extended_id=True),
    ]
    steer_raw_out_of_range = (500).to_bytes(2, "little", signed=True) + bytes(good_steer.data[2:])  # 50 deg > 21
    speeds_raw_out_of_range = (2000).to_bytes(2, "little") + bytes(good_speeds.data[2:])        # 2000 > 1250 rpm
    accepted = [  # (message, expected verdict)
        (good_steer, "steer"),
        (_raw(codec.speeds_id, bytes(good_speeds.data[:7])), "rejected_length"),
        (_raw(codec.steer_id, bytes(good_steer.data) + b"\x00\x00"), "rejected_length"),
        (_raw(codec.dynamics_id, b"\x00\x00\x00\x00"), "rejected_length"),
        (_raw(codec.speeds_id, b""), "rejected_length"),
        (_raw(codec.steer_id, steer_raw_out_of_range), "rejected_range"),
        (_raw(codec.speeds_id, speeds_raw_out_of_range), "rejected_range"),
        (good_steer, "steer"),   # fresh steering just before the last speeds (staleness limit 50 ms)
        (good_speeds, "sample"),
    ]
    probe = start_probe(len(accepted))
    with _bus(vcan) as bus:
        for m, _ in accepted[:-2]:
            _send(bus, m)
            for u in unknown:
                _send(bus, u)
        if vcan.fd_capable:  # an FD frame on a listened id: read, rejected, counted, never decoded
            _send(bus, can.Message(arbitration_id=codec.speeds_id, data=bytes(good_speeds.data) + b"\x00" * 4,
                                   is_fd=True, is_extended_id=False))
        try:  # an error frame: the kernel keeps it from a socket that did not ask for error frames
            _send(bus, can.Message(arbitration_id=0x004, data=b"\x00" * 8, is_error_frame=True))
        except can.CanError:
            pass
        _send(bus, accepted[-2][0])
        _send(bus, accepted[-1][0])
    end = probe.finish()
    frames = probe.frames()
    assert [f["result"] for f in frames] == [v for _, v in accepted], f"logs: {probe.log_dir}"
    assert {f["id"] for f in frames} <= {codec.speeds_id, codec.steer_id, codec.dynamics_id}
    # the steering seen last is the good one: the out-of-range frame changed nothing
    assert abs(frames[-1]["sample"]["steer_rad"] - 0.1) <= codec.signal_scale_si("VCU2AI_Steer", "ANGLE") / 2 + 1e-12
    sc, od = end["socketcan"], end["can_odom"]
    assert od["rejected_length"] == 4 and od["rejected_range"] == 2 and od["rejected_unpack"] == 0
    assert od["ignored_id"] == 0, "an unknown id got past the kernel filter"
    assert sc["rejected_extended"] == 0 and sc["rejected_remote"] == 0 and sc["error_frames_ignored"] == 0
    assert sc["rejected_fd"] == (1 if vcan.fd_capable else 0)
    assert sc["rx_total"] == len(accepted) + sc["rejected_fd"]
    assert sc["dropped"] == 0


@pytest.mark.vcan
def test_kernel_drops_are_counted(vcan: Vcan, codec: CanCodec, start_probe: Callable[..., Probe]) -> None:
    n_sent = 400
    # A tiny receive buffer and a probe that does not read for a while: the kernel must drop frames.
    # It reports its cumulative drop count with each frame it queues afterwards, so a sentinel frame sent
    # once the probe has drained the queue carries the total.
    probe = start_probe(n_sent + 1, "--rcvbuf", "1024", "--hold-ms", "3000", "--timeout-ms", "5000")
    t0 = time.monotonic()
    with _bus(vcan) as bus:
        for i in range(n_sent):
            _send(bus, codec.encode_speeds(0, float(i % 100), 0.0, 0.0, 0.0))
        send_s = time.monotonic() - t0
        probe.wait_for(lambda e: e["event"] == "hold_done", "end of hold")
        probe.wait_for(lambda e: e["event"] == "frame", "the frames that fitted in the queue")
        time.sleep(0.5)
        sentinel = codec.encode_speeds(0, 99.0, 99.0, 99.0, 99.0)
        _send(bus, sentinel)
    assert send_s < 3.0, f"sending took {send_s:.1f} s, longer than the probe's hold: the check proves nothing"
    probe.wait_for(lambda e: e["event"] == "frame" and e["data"] == bytes(sentinel.data).hex(), "sentinel frame")
    try:
        rc = probe.proc.wait(timeout=EVENT_TIMEOUT_S)  # exits 1: it times out waiting for n_sent + 1 frames
    except subprocess.TimeoutExpired:
        probe.kill()
        rc = -1
    probe._reader.join(timeout=5)
    assert rc == 1, f"probe exit {rc}; logs: {probe.log_dir}"
    end = [e for e in probe.events if e["event"] == "end"][-1]
    check_no_heap(end, probe.log_dir)
    sc = end["socketcan"]
    assert sc["dropped"] > 0, f"no drops counted; logs: {probe.log_dir}"
    assert sc["frames"] < n_sent // 2, "the receive buffer was not small: the test did not overflow it"
    assert sc["frames"] + sc["dropped"] == n_sent + 1, sc


@pytest.mark.vcan
def test_interface_down_up_raises_and_clears_fault(vcan: Vcan, codec: CanCodec,
                                                   start_probe: Callable[..., Probe]) -> None:
    if not vcan.admin:
        pytest.skip(f"setting {vcan.iface} down and up needs root (CAP_NET_ADMIN)")
    probe = start_probe(10, "--health-ms", "50", "--timeout-ms", "60000")
    with _bus(vcan) as bus:
        for i in range(5):
            _send(bus, codec.encode_steer(0, 0.01 * i))
    probe.wait_for(lambda e: e["event"] == "frame" and len(probe.frames()) >= 5, "first 5 frames")
    mark = len(probe.events)
    _ip("link", "set", vcan.iface, "down")
    down = probe.wait_for(lambda e: e["event"] == "health" and "down" in e["faults"], "down fault", start=mark)
    assert down["errno"] != 0
    mark = len(probe.events)
    time.sleep(0.3)  # stay down across several health checks: the fault must hold
    assert all(e["fault"] != 0 for e in probe.events[mark:] if e["event"] == "health")
    _ip("link", "set", "up", vcan.iface)
    probe.wait_for(lambda e: e["event"] == "health" and e["fault"] == 0, "fault cleared", start=mark)
    with _bus(vcan) as bus:  # a new sender: the old socket also saw the interface go down
        for i in range(5):
            _send(bus, codec.encode_steer(0, 0.1 + 0.01 * i))
    end = probe.finish()
    sc = end["socketcan"]
    assert sc["frames"] == 10 and sc["faults_raised"] >= 1 and sc["faults_cleared"] >= 1
    assert sc["reopens"] == 0, "a down/up keeps the socket bound: no re-open needed"
    assert end["fault"] == 0


@pytest.mark.vcan
def test_interface_deleted_and_recreated_reopens(vcan: Vcan, codec: CanCodec,
                                                 start_probe: Callable[..., Probe]) -> None:
    if not vcan.admin:
        pytest.skip(f"deleting and re-creating {vcan.iface} needs root (CAP_NET_ADMIN)")
    if not Path("/sys/class/net", vcan.iface, "type").read_text().strip() == "280" or \
            "vcan" not in _ip("-d", "link", "show", vcan.iface).stdout:
        pytest.skip(f"{vcan.iface} is not a vcan interface: not deleting it")
    probe = start_probe(6, "--health-ms", "50", "--timeout-ms", "60000")
    opened = probe.events[0]
    assert opened["event"] == "open"
    fd_before = opened["fd"]
    with _bus(vcan) as bus:
        for _ in range(3):
            _send(bus, codec.encode_steer(0, 0.2))
    probe.wait_for(lambda e: e["event"] == "frame" and len(probe.frames()) >= 3, "first 3 frames")
    mark = len(probe.events)
    _ip("link", "del", vcan.iface)
    probe.wait_for(lambda e: e["event"] == "health" and "gone" in e["faults"], "gone fault", start=mark)
    mark = len(probe.events)
    _ip("link", "add", "dev", vcan.iface, "type", "vcan")
    if vcan.fd_capable and _iface_mtu(vcan.iface) != 72:
        _ip("link", "set", vcan.iface, "mtu", "72")
    _ip("link", "set", "up", vcan.iface)
    probe.wait_for(lambda e: e["event"] == "health" and e["fault"] == 0, "fault cleared", start=mark)
    with _bus(vcan) as bus:  # frames on the new interface reach the re-opened, re-filtered socket
        _send(bus, _raw(0x100, b"\x01"))  # still filtered after the re-open
        for _ in range(3):
            _send(bus, codec.encode_steer(0, -0.2))
    end = probe.finish()
    sc, od = end["socketcan"], end["can_odom"]
    assert sc["frames"] == 6 and sc["reopens"] == 1 and sc["reopen_failures"] == 0
    assert od["ignored_id"] == 0
    assert end["fd"] == fd_before, "the re-open must keep the descriptor number (poll sets stay valid)"
    assert end["ifindex"] != opened["ifindex"], "re-created interface, new index, socket re-bound to it"


@pytest.mark.vcan
def test_silence_raises_and_traffic_clears(vcan: Vcan, codec: CanCodec, start_probe: Callable[..., Probe]) -> None:
    probe = start_probe(1, "--silence-ms", "300", "--health-ms", "50")
    ev = probe.wait_for(lambda e: e["event"] == "health" and "silent" in e["faults"], "silent fault")
    assert ev["faults"] == ["silent"]
    with _bus(vcan) as bus:
        _send(bus, codec.encode_steer(0, 0.0))
    end = probe.finish()
    cleared = [e for e in probe.events if e["event"] == "health" and e["fault"] == 0]
    assert cleared and cleared[-1] is [e for e in probe.events if e["event"] == "health"][-1], f"logs: {probe.log_dir}"
    assert end["fault"] == 0 and end["socketcan"]["faults_raised"] == 1 and end["socketcan"]["faults_cleared"] == 1


@pytest.mark.vcan
def test_error_frames_only_when_asked(vcan: Vcan, codec: CanCodec, start_probe: Callable[..., Probe]) -> None:
    import can
    err_frame = can.Message(arbitration_id=0x004, data=b"\x00\x08\x00\x00\x00\x00\x00\x00", is_error_frame=True)
    probe = start_probe(2, "--err-mask", "0x1FFFFFFF")  # CAN_ERR_MASK: every error class
    with _bus(vcan) as bus:
        try:
            _send(bus, err_frame)  # CAN_ERR_CTRL, "controller problem: rx warning level"
        except can.CanError as e:
            pytest.skip(f"this kernel does not pass an error frame sent from user space: {e}")
        _send(bus, codec.encode_steer(0, 0.0))
    end = probe.finish()
    frames = probe.frames()
    assert frames[0]["error_frame"] is True and frames[0]["id"] == 0x004 and frames[0]["result"] == "error_frame"
    assert frames[0]["data"] == bytes(err_frame.data).hex()
    assert frames[1]["error_frame"] is False and frames[1]["result"] == "steer"
    assert end["socketcan"]["error_frames"] == 1 and end["can_odom"]["frames"] == 1  # never decoded as data


# ---- host test: runs everywhere ------------------------------------------------------------------------
def test_open_fails_clearly(probe_exe: Path, log_dir: Path) -> None:
    """A missing interface or a kernel without AF_CAN is a clear one-line error and exit 2."""
    name = "csnosuch0"
    assert not _iface_exists(name)
    r = subprocess.run([str(probe_exe), name, "1", "--timeout-ms", "100"], capture_output=True, text=True, timeout=30)
    (log_dir / "probe.jsonl").write_text(r.stdout)
    (log_dir / "probe.stderr").write_text(r.stderr)
    assert r.returncode == 2, r
    ev = json.loads(r.stdout.splitlines()[0])
    assert ev["event"] == "open_failed"
    why = af_can_error()
    if why is None:
        assert ev["error"].startswith(f"{name}: no such interface ("), ev["error"]
        assert os.strerror(19) in ev["error"] or os.strerror(6) in ev["error"]  # ENODEV / ENXIO
    else:
        assert ev["error"].startswith("SocketCAN unavailable: socket(PF_CAN, SOCK_RAW, CAN_RAW): "), ev["error"]
        assert os.strerror(97) in ev["error"] or why in ev["error"]  # EAFNOSUPPORT
    assert ev["error"] in r.stderr
    # a bad name is refused before any socket call, on every host
    r = subprocess.run([str(probe_exe), "x" * 16, "1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "interface name must be 1..15 characters" in r.stderr
