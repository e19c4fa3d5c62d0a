"""The Live view's data: the node's /slam/map, /slam/pose and /slam/status, read over Cyclone DDS.

`LiveFeed` owns one DDS participant with three readers (the types, topic names and reader QoS of
harness/dds_types.py and harness/dds_io.py, which mirror firmware/dds/cs_dds.h: map and status reliable +
transient-local, so a studio that joins late gets the node's last map and status at once; pose reliable,
volatile). One background thread waits on a waitset and takes samples one at a time, so a sample that
does not deserialise costs only itself: it is counted as malformed (with its error text) and the thread
goes on. Samples that deserialise but make no sense (non-finite numbers, a map of more than
MAX_LIVE_CONES cones, a wrong frame_id) are rejected whole and counted by reason, as the node treats its
own inputs. The server reads `snapshot()` (a copy under a lock) at a bounded rate per page.

The participant is created by `start()` (the first Live page that connects; the studio's other tabs never
touch DDS) and deleted by `close()` (the server's shutdown). Nothing here listens on a TCP port; DDS uses
the domain's UDP ports as Cyclone is configured (CYCLONEDDS_URI or its defaults, or loopback only with
`config_xml=loopback_config_xml()`, the node's --dds-loopback convention).
"""

from __future__ import annotations

import configparser
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from harness import dds_types as dt

# [dds] domain_id's default (firmware/config/cs_config_file.c; config/coneslam.ini).
DEFAULT_DOMAIN_ID = 0
MAX_DOMAIN_ID = 232  # Cyclone's default port mapping (firmware/dds/cs_dds.c)
MAX_LIVE_CONES = 10000  # a map message with more cones is rejected (the node's cap is CS_DDS_MAP_CAP: 1536)
MAX_PATH_POINTS = 20000  # the pose path kept for the page (oldest dropped)
PATH_STEP_M = 0.1  # a pose joins the path when it is this far from the last point
TAKE_BURST = 512  # samples taken per reader per wake-up at most
SILENT_AFTER_S = 2.0  # no sample for this long: the page says the node went silent
MAP_FRAME = "map"
TOPICS = {"map": dt.TOPIC_MAP, "pose": dt.TOPIC_POSE, "status": dt.TOPIC_STATUS}

MODE_NAMES = {v: k[len("MODE_"):] for k, v in vars(dt.StatusConstants).items() if k.startswith("MODE_")}
# backend_mode carries cs_mode_t (include/coneslam/cs_types.h); 3 is RELOCALISING (a known map was loaded and the
# pose on it is being searched for) whether or not the IDL's Status_Constants name it yet.
BACKEND_NAMES = {3: "RELOCALISING"} | {v: k[len("BACKEND_"):] for k, v in vars(dt.StatusConstants).items()
                                        if k.startswith("BACKEND_")}
FAULT_NAMES = {v: k[len("FAULT_"):] for k, v in vars(dt.StatusConstants).items() if k.startswith("FAULT_")}


def fault_names(faults: int) -> list[str]:
    """The names of the set bits of Status_.faults; a bit the IDL does not define is "bit N"."""
    return [FAULT_NAMES.get(1 << b, f"bit {b}") for b in range(32) if faults >> b & 1]


def domain_from_config(path: str | Path) -> int:
    """[dds] domain_id of a node INI config (DEFAULT_DOMAIN_ID when the file does not set it)."""
    cp = configparser.ConfigParser(inline_comment_prefixes=("#", ";"), strict=False, interpolation=None)
    with open(path, encoding="utf-8") as f:
        cp.read_file(f)
    raw = cp.get("dds", "domain_id", fallback=str(DEFAULT_DOMAIN_ID)).strip()
    if not raw.isdigit() or int(raw) > MAX_DOMAIN_ID:
        raise ValueError(f"{path}: [dds] domain_id = {raw!r}: expected an integer in [0, {MAX_DOMAIN_ID}]")
    return int(raw)


class Rejected(ValueError):
    """A sample that deserialised but cannot be shown; the message is its reason (a counter key)."""


def _finite(*vals: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


def map_to_json(msg: dt.ConeArrayWithCovariance) -> list[list[Any]]:
    n = sum(len(getattr(msg, f)) for f in dt.CONE_FIELDS.values())
    if n > MAX_LIVE_CONES:
        raise Rejected("capacity")
    if msg.header.frame_id != MAP_FRAME:
        raise Rejected("frame_id")
    out: list[list[Any]] = []
    for tag, field_name in dt.CONE_FIELDS.items():
        for c in getattr(msg, field_name):
            if not _finite(c.point.x, c.point.y):
                raise Rejected("nonfinite")
            out.append([round(c.point.x, 4), round(c.point.y, 4), tag])
    return out


def pose_to_json(msg: dt.Odometry) -> dict[str, Any]:
    if msg.header.frame_id != MAP_FRAME:
        raise Rejected("frame_id")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    if not _finite(p.x, p.y, q.x, q.y, q.z, q.w) or q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12:
        raise Rejected("nonfinite")
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    v = msg.twist.twist.linear.x
    return {"x": p.x, "y": p.y, "yaw": yaw, "stamp_us": msg.header.stamp.to_us(),
            "v_mps": v if _finite(v) else None}


_STATUS_SKIP = {"header", "mode", "backend_mode", "faults", "algorithm"}


def status_to_json(msg: dt.Status) -> dict[str, Any]:
    out: dict[str, Any] = {"stamp_us": msg.header.stamp.to_us(), "mode": int(msg.mode),
                           "mode_name": MODE_NAMES.get(int(msg.mode), f"unknown ({int(msg.mode)})"),
                           "backend_mode": int(msg.backend_mode),
                           "backend_name": BACKEND_NAMES.get(int(msg.backend_mode),
                                                             f"unknown ({int(msg.backend_mode)})"),
                           "algorithm": msg.algorithm[:64], "faults": int(msg.faults),
                           "fault_names": fault_names(int(msg.faults))}
    fields: dict[str, Any] = {}
    for name in msg.__dataclass_fields__:
        if name in _STATUS_SKIP:
            continue
        v = getattr(msg, name)
        fields[name] = (v if math.isfinite(v) else None) if isinstance(v, float) else int(v)
    out["fields"] = fields
    return out


class LiveFeed:
    """The latest map, pose, path and status the node published on `domain_id` (thread-safe)."""

    def __init__(self, domain_id: int = DEFAULT_DOMAIN_ID, config_xml: str | None = None) -> None:
        if not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise ValueError(f"DDS domain {domain_id}: expected 0..{MAX_DOMAIN_ID}")
        self.domain_id = domain_id
        self.config_xml = config_xml
        self._lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._entities: dict[str, Any] = {}
        self.started = False
        self.closed = False
        self.error: str | None = None
        self.t_start = 0.0
        # state, under _lock
        self.map: list[list[Any]] = []
        self.map_stamp_us = 0
        self.map_version = 0
        self.pose: dict[str, Any] | None = None
        self.path: deque[tuple[int, float, float]] = deque(maxlen=MAX_PATH_POINTS)
        self.path_seq = 0
        self.path_version = 0  # bumped when the path is restarted (the node restarted: stamps went back)
        self.status: dict[str, Any] | None = None
        self.status_version = 0
        self.samples = {"map": 0, "pose": 0, "status": 0}
        self.malformed = {"map": 0, "pose": 0, "status": 0}
        self.rejected: dict[str, int] = {}
        self.last_error: str | None = None
        self.last_rx = {"map": 0.0, "pose": 0.0, "status": 0.0}
        self.matched = {"map": 0, "pose": 0, "status": 0}

    # --- lifetime ------------------------------------------------------------------------------------

    def start(self) -> None:
        """Creates the participant, readers and thread (once; later calls return at once). A failure
        (a bad domain, Cyclone refusing the configuration) is kept in `error`, not raised."""
        with self._start_lock:
            if self.started or self.closed:
                return
            self.started = True
            self.t_start = time.monotonic()
            try:
                self._open()
            except Exception as e:  # noqa: BLE001 - shown on the page; the studio goes on without Live
                self.error = f"DDS domain {self.domain_id}: {type(e).__name__}: {e}"
                self._delete_entities()
                return
            self._thread = threading.Thread(target=self._run, name=f"studio-live-dds-{self.domain_id}", daemon=True)
            self._thread.start()

    def _open(self) -> None:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from harness.dds_io import _qos  # the harness's reader QoS (mirrors firmware/dds/cs_dds.h)

        e = self._entities
        if self.config_xml is not None:
            e["domain"] = Domain(self.domain_id, self.config_xml)
        p = e["participant"] = DomainParticipant(self.domain_id)
        e["map"] = DataReader(p, Topic(p, dt.TOPIC_MAP, dt.ConeArrayWithCovariance), _qos(True, True, 1))
        e["pose"] = DataReader(p, Topic(p, dt.TOPIC_POSE, dt.Odometry), _qos(True, False, 64))
        e["status"] = DataReader(p, Topic(p, dt.TOPIC_STATUS, dt.Status), _qos(True, True, 1))
        ws = e["waitset"] = WaitSet(p)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for k in ("map", "pose", "status"):
            e[f"cond_{k}"] = ReadCondition(e[k], mask)
            ws.attach(e[f"cond_{k}"])

    def close(self) -> None:
        """Stops the thread and deletes the participant (and with it its readers and topics)."""
        with self._start_lock:
            if self.closed:
                return
            self.closed = True
            self._stop.set()
            ws = self._entities.get("waitset")
            if ws is not None:
                ws.set_trigger(True)
            if self._thread is not None:
                self._thread.join(5.0)
            self._delete_entities()

    def _delete_entities(self) -> None:
        # Deterministic deletion (cyclonedds-python deletes an entity when its object is collected; samples
        # or conditions holding references would delay that): the participant takes its children along,
        # the domain (ours only when we created it) last.
        for key in ("participant", "domain"):
            ent = self._entities.get(key)
            if ent is not None:
                ent.__del__()
        self._entities.clear()

    # --- the reader thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        from cyclonedds.util import duration

        e = self._entities
        ws = e["waitset"]
        handlers = {"map": self._on_map, "pose": self._on_pose, "status": self._on_status}
        last_match = 0.0
        while not self._stop.is_set():
            try:
                ws.wait(duration(milliseconds=200))
                for key, handle in handlers.items():
                    self._take(key, e[key], handle)
                now = time.monotonic()
                if now - last_match > 0.5:
                    last_match = now
                    matched = {k: len(e[k].get_matched_publications()) for k in handlers}
                    with self._lock:
                        self.matched = matched
            except Exception as ex:  # noqa: BLE001 - never let the thread die; say what happened
                with self._lock:
                    self.last_error = f"{type(ex).__name__}: {ex}"
                time.sleep(0.05)

    def _take(self, key: str, reader: Any, handle: Any) -> None:
        for _ in range(TAKE_BURST):
            try:
                got = reader.take(1)
            except Exception as ex:  # noqa: BLE001 - a sample that does not deserialise: taken, counted, gone
                with self._lock:
                    self.samples[key] += 1
                    self.malformed[key] += 1
                    self.last_error = f"{TOPICS[key]}: malformed sample: {type(ex).__name__}: {ex}"[:300]
                    self.last_rx[key] = time.monotonic()
                continue
            if not got:
                return
            sample = got[0]
            if not hasattr(sample, "header"):
                continue  # an invalid sample (instance state change): no data
            try:
                handle(sample)
            except Rejected as r:
                with self._lock:
                    self.samples[key] += 1
                    reason = f"{key}_{r}"
                    self.rejected[reason] = self.rejected.get(reason, 0) + 1
                    self.last_rx[key] = time.monotonic()
            except Exception as ex:  # noqa: BLE001 - a value we did not foresee: counted as malformed
                with self._lock:
                    self.samples[key] += 1
                    self.malformed[key] += 1
                    self.last_error = f"{TOPICS[key]}: {type(ex).__name__}: {ex}"[:300]

    def _on_map(self, msg: dt.ConeArrayWithCovariance) -> None:
        cones = map_to_json(msg)
        with self._lock:
            self.samples["map"] += 1
            self.last_rx["map"] = time.monotonic()
            self.map, self.map_stamp_us = cones, msg.header.stamp.to_us()
            self.map_version += 1

    def _on_pose(self, msg: dt.Odometry) -> None:
        pose = pose_to_json(msg)
        with self._lock:
            self.samples["pose"] += 1
            self.last_rx["pose"] = time.monotonic()
            if self.pose is not None and pose["stamp_us"] + 1_000_000 < self.pose["stamp_us"]:
                self.path.clear()  # stamps went back by more than a second: a new run
                self.path_version += 1
            self.pose = pose
            if not self.path or math.hypot(pose["x"] - self.path[-1][1], pose["y"] - self.path[-1][2]) >= PATH_STEP_M:
                self.path_seq += 1
                self.path.append((self.path_seq, round(pose["x"], 3), round(pose["y"], 3)))

    def _on_status(self, msg: dt.Status) -> None:
        st = status_to_json(msg)
        with self._lock:
            self.samples["status"] += 1
            self.last_rx["status"] = time.monotonic()
            self.status = st
            self.status_version += 1

    # --- for the server ------------------------------------------------------------------------------

    def snapshot(self, have: dict[str, int]) -> dict[str, Any]:
        """What a page that already holds `have` (map_version, status_version, path_seq, path_version from
        the previous snapshot; empty at first) needs: the pose, new path points, the map and status only
        when they changed, the counters. Updates `have` in place."""
        now = time.monotonic()
        with self._lock:
            last = max(self.last_rx.values())
            out: dict[str, Any] = {
                "type": "live", "domain": self.domain_id, "started": self.started, "error": self.error,
                "loopback": self.config_xml is not None,
                "seen": last > 0.0, "age_s": (now - last) if last > 0.0 else None,
                "silent": last > 0.0 and now - last > SILENT_AFTER_S,
                "waited_s": now - self.t_start if self.started else 0.0,
                "matched": dict(self.matched), "samples": dict(self.samples), "malformed": dict(self.malformed),
                "rejected": dict(self.rejected), "last_error": self.last_error, "pose": self.pose,
            }
            if have.get("path_version", -1) != self.path_version or not self.path or \
                    have.get("path_seq", 0) < self.path[0][0] - 1:
                out["path_reset"] = True
                pts = list(self.path)
            else:
                seq = have.get("path_seq", 0)
                pts = [p for p in self.path if p[0] > seq] if self.path[-1][0] > seq else []
            out["path_append"] = [[x, y] for _, x, y in pts]
            have["path_version"] = self.path_version
            have["path_seq"] = self.path_seq
            if have.get("map_version", 0) != self.map_version:
                out["map"] = {"cones": self.map, "stamp_us": self.map_stamp_us, "version": self.map_version}
                have["map_version"] = self.map_version
            if have.get("status_version", 0) != self.status_version:
                out["status"] = self.status
                have["status_version"] = self.status_version
        return out
