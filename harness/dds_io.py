"""DDS helpers for tests and live feeders: publish perception frames, subscribe to the node's outputs.

Everything runs on a Cyclone domain created with the loopback-only configuration of docs/platform.md
(`loopback_config_xml()`), so nothing leaves the machine; pick a domain with `unique_domain_id()` so
parallel test processes do not cross. Processes started by a test (the C node, the probe) get the same
configuration through `loopback_env()` (CYCLONEDDS_URI accepts the XML itself).

Waiting is for DDS matching, never fixed sleeps: `DdsPeer.wait_matched()` returns as soon as the node's
endpoints are discovered (docs/platform.md: `import cyclonedds` and discovery can take seconds in a VM).

QoS here mirrors what the node offers (firmware/dds/cs_dds.h): map and status readers are reliable and
transient-local (they get the last map/status even when they join late), updates reliable, pose reliable
keep-last 1; the cone writer is reliable (the node's best-effort reader matches it).
"""

import math
import os
import time
import zlib
from collections.abc import Callable, Iterable
from typing import Any

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from harness import dds_types as dt

_MAX_BLOCK_NS = 1_000_000_000


def loopback_config_xml() -> str:
    """Cyclone config confining DDS to `lo` (no multicast, unicast discovery to 127.0.0.1).

    Verified with Cyclone C 0.10.2 and cyclonedds-python 11.0.1. The domain id is given in code
    (`id="any"`)."""
    return (
        '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
        "<MaxAutoParticipantIndex>20</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
        "</Discovery></Domain></CycloneDDS>"
    )


def loopback_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of `base` (default: os.environ) with CYCLONEDDS_URI set to the loopback config."""
    env = dict(os.environ if base is None else base)
    env["CYCLONEDDS_URI"] = loopback_config_xml()
    return env


def unique_domain_id(key: str = "") -> int:
    """A DDS domain id in 1..230 from this process's pid and `key` (e.g. the test's node id).

    Parallel test processes (pytest-xdist workers) have different pids, and tests in one process pass
    different keys, so concurrent runs land on different domains unless the hash collides (1 in 230)."""
    return 1 + zlib.crc32(f"{os.getpid()}:{key}".encode()) % 230


def cones_message(stamp_us: int, cones: Iterable[tuple[float, float, str]], frame_id: str = "base_footprint",
                  variance_m2: float = 0.01) -> dt.ConeArrayWithCovariance:
    """A perception frame: cones as (x_m, y_m, tag) in the vehicle frame, tag as in track files."""
    msg = dt.ConeArrayWithCovariance(header=dt.Header(stamp=dt.Time.from_us(stamp_us), frame_id=frame_id))
    for x, y, tag in cones:
        field_name = dt.CONE_FIELDS.get(tag)
        if field_name is None:
            raise ValueError(f"unknown cone tag {tag!r}; expected one of {sorted(dt.CONE_FIELDS)}")
        getattr(msg, field_name).append(
            dt.ConeWithCovariance(point=dt.Point(x=float(x), y=float(y), z=0.0),
                                  # an IDL array field holds a list (mypy reads its type as cyclonedds's `array`)
                                  covariance=[variance_m2, 0.0, 0.0, variance_m2]))  # type: ignore[arg-type]
    return msg


def map_cones(msg: dt.ConeArrayWithCovariance) -> list[tuple[float, float, str]]:
    """(x_m, y_m, tag) of every cone in a map (or perception) message."""
    out: list[tuple[float, float, str]] = []
    for tag, field_name in dt.CONE_FIELDS.items():
        out += [(c.point.x, c.point.y, tag) for c in getattr(msg, field_name)]
    return out


def pose_yaw_rad(msg: dt.Odometry) -> float:
    q = msg.pose.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _qos(reliable: bool, transient: bool, depth: int) -> Qos:
    rel = Policy.Reliability.Reliable(_MAX_BLOCK_NS) if reliable else Policy.Reliability.BestEffort
    dur = Policy.Durability.TransientLocal if transient else Policy.Durability.Volatile
    return Qos(rel, dur, Policy.History.KeepLast(depth))


class DdsPeer:
    """The other side of the node: a cone publisher and readers of every output, on one domain.

    Use as a context manager (entities are deleted on exit)."""

    def __init__(self, domain_id: int, config_xml: str | None = None) -> None:
        self.domain_id = domain_id
        self._domain = Domain(domain_id, config_xml if config_xml is not None else loopback_config_xml())
        self.participant = DomainParticipant(domain_id)
        p = self.participant
        self.cones_writer = DataWriter(p, Topic(p, dt.TOPIC_CONES, dt.ConeArrayWithCovariance),
                                       _qos(reliable=True, transient=False, depth=16))
        self.map_reader = DataReader(p, Topic(p, dt.TOPIC_MAP, dt.ConeArrayWithCovariance),
                                     _qos(reliable=True, transient=True, depth=1))
        self.updates_reader = DataReader(p, Topic(p, dt.TOPIC_MAP_UPDATES, dt.ConeUpdateArray),
                                         _qos(reliable=True, transient=False, depth=256))
        self.pose_reader = DataReader(p, Topic(p, dt.TOPIC_POSE, dt.Odometry),
                                      _qos(reliable=True, transient=False, depth=64))
        self.status_reader = DataReader(p, Topic(p, dt.TOPIC_STATUS, dt.Status),
                                        _qos(reliable=True, transient=True, depth=1))

    def __enter__(self) -> "DdsPeer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        # Deleting the participant deletes its readers, writers and topics.
        self.participant = None  # type: ignore[assignment]
        self.cones_writer = self.map_reader = self.updates_reader = None  # type: ignore[assignment]
        self.pose_reader = self.status_reader = None  # type: ignore[assignment]
        self._domain = None  # type: ignore[assignment]

    def wait_matched(self, timeout_s: float = 20.0, outputs: bool = True) -> float:
        """Waits until the node's cone reader (and, with `outputs`, all four of its writers) matched.

        Returns the seconds it took; raises TimeoutError naming what did not match."""
        t0 = time.monotonic()
        while True:
            pending = []
            if not self.cones_writer.get_matched_subscriptions():
                pending.append(dt.TOPIC_CONES + " reader")
            if outputs:
                for name, rd in ((dt.TOPIC_MAP, self.map_reader), (dt.TOPIC_MAP_UPDATES, self.updates_reader),
                                 (dt.TOPIC_POSE, self.pose_reader), (dt.TOPIC_STATUS, self.status_reader)):
                    if not rd.get_matched_publications():
                        pending.append(name + " writer")
            if not pending:
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"DDS domain {self.domain_id}: not matched after {timeout_s} s: "
                                   f"{', '.join(pending)}")
            time.sleep(0.01)

    def publish(self, msg: dt.ConeArrayWithCovariance) -> None:
        self.cones_writer.write(msg)

    def publish_cones(self, stamp_us: int, cones: Iterable[tuple[float, float, str]],
                      frame_id: str = "base_footprint") -> dt.ConeArrayWithCovariance:
        msg = cones_message(stamp_us, cones, frame_id)
        self.cones_writer.write(msg)
        return msg

    @staticmethod
    def wait_for(reader: DataReader, predicate: Callable[[Any], bool] = lambda _s: True,
                 timeout_s: float = 10.0, what: str = "sample") -> Any:
        """Takes samples from `reader` until one satisfies `predicate`; returns it (TimeoutError if none)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            for s in reader.take(64):
                if predicate(s):
                    return s
            time.sleep(0.005)
        raise TimeoutError(f"no matching {what} within {timeout_s} s")

    @staticmethod
    def take_all(reader: DataReader) -> list[Any]:
        out: list[Any] = []
        while True:
            got = reader.take(256)
            if not got:
                return out
            out += got


def now_us() -> int:
    """CLOCK_REALTIME in microseconds, the clock the node validates perception stamps against."""
    return time.time_ns() // 1000
