"""The live node's fault bits on /slam/status, on vcan0 (marked `vcan`: scripts/vm-test.sh runs these in a
VM here). One real-time drive of Acceleration with faults put in mid-run: bad CAN and cone input and a
cone stamp a minute ahead at 3 s (CAN_REJECTS, PERCEPTION_REJECTS, CLOCK), the wheel speeds silent from
5 s to 7 s (CAN_SILENT + WHEEL_SILENT), no cone frames from 8.5 s to 10 s (PERCEPTION_SILENT), and after
the drive the interface set down and up again (CAN_DOWN). Each bit must be seen set on /slam/status while
its fault holds and clear after. LOOP_SLIP and LOW_NEFF are checked against the counters the same status
carries, on every sample (the VM's timing makes slips come and go by themselves). stats.json must carry
the same counters as the last status.

Timing in the VM is not the car's: the timeouts are widened (300 ms CAN, 1 s perception) and every check
is "some status in this window", never an exact time. The exact set/clear times are checked on the host
through the replay path (test_health.py).
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path
from typing import Any

import can
import pytest

from harness import dds_types as dt
from harness.dds_io import DdsPeer, unique_domain_id
from harness.faults import LIVE_TEST_CONFIG as CONFIG
from harness.faults import START_TIMEOUT_S, Feeder, ReaderLog, deep_reader, ip, start_node
from harness.node import REPO_ROOT
from harness.suite import make_run
from harness.tests.test_live import _stop
from harness.tests.test_socketcan import Vcan, vcan  # noqa: F401 - the vcan0 fixture

pytestmark = pytest.mark.vcan
B = dt.StatusConstants
# test_live's config (relaxed stamp limits, no RT) with the health timeouts widened for the VM.
HEALTH_CONFIG = CONFIG.replace("[dds]\n", "[dds]\nperception_silence_ms = 1000\n", 1) + """[can]
wheel_silence_ms = 300
steer_silence_ms = 300
"""


def _start(tmp: Path, iface: str, domain: int) -> tuple[subprocess.Popen[bytes], Path]:
    proc, _cfg, out, _rec = start_node(tmp, iface, domain, HEALTH_CONFIG, record=False)
    return proc, out


def _status_log(peer: DdsPeer) -> ReaderLog:
    """Every /slam/status sample, with its arrival time, from a reader of its own (deep history)."""
    return ReaderLog(deep_reader(peer, dt.TOPIC_STATUS, dt.Status))


def _t(s: Any) -> float:
    return s.header.stamp.sec + s.header.stamp.nanosec * 1e-9


def _window(samples: list[Any], t0: float, t1: float) -> list[Any]:
    return [s for s in samples if t0 <= _t(s) < t1]


def _set_in(samples: list[Any], bit: int, t0: float, t1: float) -> bool:
    return any(s.faults & bit for s in _window(samples, t0, t1))


def _clear_in(samples: list[Any], bit: int, t0: float, t1: float) -> bool:
    return any(not s.faults & bit for s in _window(samples, t0, t1))


def test_fault_bits_set_while_the_fault_holds_and_clear_after(vcan: Vcan, tmp_path: Path) -> None:  # noqa: F811
    run_dir = tmp_path / "sim"
    make_run(REPO_ROOT / "tracks" / "acceleration.csv", 2, run_dir)
    domain = unique_domain_id("health")

    def bad_input(f: Feeder) -> None:
        f.bus.send(can.Message(arbitration_id=0x525, data=b"\x01\x02\x03", is_extended_id=False))  # wrong length
        now = int(time.time() * 1e6)
        f.peer.publish_cones(now, [(math.nan, 1.0, "blue")])          # nonfinite
        f.peer.publish_cones(now + 60_000_000, [(3.0, 1.0, "blue")])  # a minute ahead: CLOCK

    with DdsPeer(domain) as peer:
        proc, out = _start(tmp_path, vcan.iface, domain)
        log = _status_log(peer)
        peer.wait_matched(timeout_s=START_TIMEOUT_S)
        feeder = Feeder(run_dir, vcan.iface, peer)
        t_sim0 = feeder.events[0][0]
        at = lambda s: t_sim0 + int(s * 1e6)  # noqa: E731 - sim time of a second mark
        feeder.events = [e for e in feeder.events
                         if not (e[2][0] == "can" and e[2][1] == 0x525 and at(5.0) <= e[0] < at(7.0))
                         and not (e[2][0] == "cones" and at(8.5) <= e[0] < at(10.0))]
        feeder.events.append((at(3.0), 2, ("call", bad_input)))
        feeder.events.sort(key=lambda e: (e[0], e[1]))
        feeder.run()
        wall = lambda s: feeder.offset_s + (t_sim0 * 1e-6 + s)  # noqa: E731 - node clock at a second mark
        time.sleep(1.0)
        if vcan.admin:
            ip("link", "set", vcan.iface, "down")
            down = log.wait(lambda s: s.faults & B.FAULT_CAN_DOWN, 20.0, "CAN_DOWN after ip link set down")
            ip("link", "set", vcan.iface, "up")
            log.wait(lambda s: _t(s) > _t(down) and not s.faults & B.FAULT_CAN_DOWN, 20.0, "CAN_DOWN cleared after up")
        time.sleep(0.5)
        samples = log.close()
        node_log = _stop(proc, tmp_path)
    assert samples, node_log
    # Event bits: set around 3 s, clear a second later (the hold is 400 ms).
    for bit in (B.FAULT_CAN_REJECTS, B.FAULT_PERCEPTION_REJECTS, B.FAULT_CLOCK):
        assert _set_in(samples, bit, wall(3.0), wall(4.0)), (hex(bit), node_log)
        assert _clear_in(samples, bit, wall(4.0), wall(5.0)), (hex(bit), node_log)
    # Wheel silence 5..7 s.
    for bit in (B.FAULT_CAN_SILENT, B.FAULT_WHEEL_SILENT):
        assert _set_in(samples, bit, wall(5.5), wall(7.0)), hex(bit)
        assert _clear_in(samples, bit, wall(7.3), wall(8.5)), hex(bit)
    assert not _set_in(samples, B.FAULT_STEER_SILENT, wall(5.5), wall(7.0)), "the steering was not silent"
    # Perception silence 8.5..10 s (1 s timeout).
    assert _set_in(samples, B.FAULT_PERCEPTION_SILENT, wall(9.6), wall(10.0))
    assert _clear_in(samples, B.FAULT_PERCEPTION_SILENT, wall(10.2), wall(12.0))
    if vcan.admin:
        assert _set_in(samples, B.FAULT_CAN_DOWN, wall(12.0), 1e12)
    _check_counter_bits(samples)
    _check_stats_match_status(json.loads((out / "stats.json").read_text()), samples[-1])


def _check_counter_bits(samples: list[Any]) -> None:
    """LOOP_SLIP follows loop_slips: set when it rose since the previous status; clear when it has not
    moved over the last three (more than the 400 ms hold). LOW_NEFF is N_eff < 0.1 x 100 particles."""
    for i in range(1, len(samples)):
        s, p = samples[i], samples[i - 1]
        if s.loop_slips > p.loop_slips:
            assert s.faults & B.FAULT_LOOP_SLIP, i
        if i >= 3 and s.loop_slips == samples[i - 3].loop_slips and _t(s) - _t(samples[i - 3]) > 0.45:
            assert not s.faults & B.FAULT_LOOP_SLIP, i
        if s.cones_frames_accepted > 0:
            assert bool(s.faults & B.FAULT_LOW_NEFF) == (s.effective_particles < 10.0), i
        assert not s.faults & ~0x703FF, f"undocumented bit in {s.faults:#x}"


def _check_stats_match_status(stats: dict, last: Any) -> None:
    """stats.json carries every counter /slam/status does (the last status may be a few cycles older)."""
    d = stats["dds"]
    for field, key in (("cones_samples", "samples"), ("cones_rejected_malformed", "rejected_malformed"),
                       ("cones_rejected_nonfinite", "rejected_nonfinite"), ("cones_rejected_range", "rejected_range"),
                       ("cones_rejected_capacity", "rejected_capacity"),
                       ("cones_rejected_frame_id", "rejected_frame_id"),
                       ("cones_rejected_too_old", "rejected_too_old"), ("cones_rejected_future", "rejected_future")):
        got = getattr(last, field)
        assert d[key] >= got and d[key] - got <= 2, (key, d[key], got)
    assert d["rejected_nonfinite"] >= 1 and d["rejected_future"] >= 1
    assert stats["live"]["loop_slips"] >= last.loop_slips
    assert stats["can"]["rejected_length"] == last.can_rejected_length
    assert stats["loop"]["frames_rejected"] >= last.cones_rejected_core
