"""ROS 2 bags in and out: a team's rosbag2 (MCAP or sqlite3) as a run directory, and a run as a rosbag2.

    python -m harness import-bag BAG OUT_RUN [--map-topics FILE] [--force]
    python -m harness import-bag --print-default-map
    python -m harness export-bag RUN [--node-out DIR] OUT_BAG [--storage mcap|sqlite3]
    python -m harness.bags gen-msgs [--check]      (ros2/coneslam_msgs/msg/*.msg from the IDL)

Why: FS teams record their cars with `ros2 bag record`, not candump. import-bag turns such a bag into the
run directory the node replays (harness/record.py's format): wheel speeds, steering and yaw rate are
*encoded* into can.log frames with the car's DBC through harness/can_codec.py (the simulator's path), so
the node's own CAN decoder is exercised on the team's data; cones go to cones.jsonl (capture stamp from
the header, delivery stamp `t_rx` from the bag's receive time); odometry ground truth to truth.csv; a track
topic and an initial pose to track.csv. export-bag does the reverse with standard types so that
`ros2 bag play` feeds a team's stack. `rosbags` (pure Python, no ROS install) reads, writes and serialises.

Topic map (`--map-topics FILE`, YAML; `--print-default-map` prints the default, which reads eufs_msgs bags
and the bags export-bag writes): one list of candidate topics per role; the first candidate whose topic
is in the bag is used, and its `type` must be the bag's type for that topic (else a clear error).

    role          run-directory stream                   keys (besides topic, type, stamp: header|log)
    wheel_speeds  can.log VCU2AI_Speeds (0x525), required  fields: [FL, FR, RL, RR] paths; unit rpm|rad/s|m/s
    steer         can.log VCU2AI_Steer (0x523), required   field: path; unit rad|deg
    yaw_rate      can.log AI2LOG_Dynamics2 (0x501)         field; unit rad/s|deg/s; accel_fields: [long, lat] (m/s^2)
    cones         cones.jsonl, required                   fields: {tag: sequence path}; frame_id; t_rx: log|none
    truth         truth.csv                               (nav_msgs/msg/Odometry)
    track         track.csv cones                         fields as for cones (cones in the map frame)
    start_pose    track.csv car_start                     (PoseWithCovarianceStamped, PoseStamped or Odometry)

A field path is dotted attributes; `name[i]` indexes an array, `position[steering]` takes the element of
`position` at the index of "steering" in the sibling `name` (sensor_msgs/JointState). `scale` (default 1)
multiplies the SI value (a steering-wheel-to-road-wheel ratio, a sign). Top-level `vehicle`
(wheel_radius_m, wheelbase_m, track_width_m: meta.json "vehicle", which the node's replay reads over its
config), `can_channel` and `limits` (max_gap_s: a gap reported per stream; max_latency_s: a cone frame's
t_rx is dropped, counted, when the bag received it before its capture stamp or later than this after).
The file replaces the default whole; an optional role may be left out or `[]`. Unknown keys are errors.

Bad input never raises a traceback at the CLI: an unreadable or truncated bag, a wrong type, a missing
field, a required role absent is a BagError naming it; a message that does not deserialise, a stamp
that goes backwards on its topic, a zero or invalid header stamp, a non-finite value, a cone frame in
another frame_id is skipped and counted (the import report and meta.json "import" list every count).

What is exact (round trip run -> export-bag -> import-bag, harness/tests/test_bags.py): CAN stamps and
every signal the node reads (rpm as float32 holds the DBC's integer rpm; steering and yaw rate as
float64), cone stamps, t_rx and coordinates (float64; written with repr, which strtod reads back to the
same double), truth to its 6 decimals, track to its 4. Not carried: ANGLE_REQUEST (the AI's command:
import writes the measured angle there; the node never reads it), CAN ids the DBC mapping does not know,
cones_truth.jsonl, truth's steer column (written as nan), and the order of cones inside a frame:
ConeArrayWithCovariance holds one sequence per colour, so an imported frame lists blue, yellow, orange,
big_orange, unknown cones — the order the live node's DDS decoder yields (cs_dds_decode_cones), and so
what a live --record writes. Bag stamps are ns, the node's are µs: both are floored, as the node floors
DDS stamps (cs_dds_stamp_to_us).
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import re
import shutil
import struct
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from harness import detmath as dm

REPO_ROOT = Path(__file__).resolve().parent.parent
CONESLAM_IDL = REPO_ROOT / "firmware" / "dds" / "idl" / "coneslam_msgs.idl"
CONESLAM_MSG_DIR = REPO_ROOT / "ros2" / "coneslam_msgs" / "msg"
CONESLAM_MSG_NAMES = ("ConeUpdate", "ConeUpdateArray", "Status")
RADPS_PER_RPM = 2.0 * math.pi / 60.0


class BagError(ValueError):
    """A bag, topic map, run directory or node output that cannot be used; the message says which and why."""


# --- message definitions -------------------------------------------------------------------------------

# eufs_msgs (gitlab.com/eufs/eufs_msgs, MIT), ROS 2 field lists; steering in rad, wheel speeds in rpm.
EUFS_MSG_DEFS: dict[str, str] = {
    "eufs_msgs/msg/ConeWithCovariance": "geometry_msgs/Point point\nfloat64[4] covariance\n",
    "eufs_msgs/msg/ConeArrayWithCovariance": (
        "std_msgs/Header header\nConeWithCovariance[] blue_cones\nConeWithCovariance[] yellow_cones\n"
        "ConeWithCovariance[] orange_cones\nConeWithCovariance[] big_orange_cones\n"
        "ConeWithCovariance[] unknown_color_cones\n"),
    "eufs_msgs/msg/WheelSpeeds": ("float32 steering\nfloat32 lf_speed\nfloat32 rf_speed\nfloat32 lb_speed\n"
                                  "float32 rb_speed\n"),
    "eufs_msgs/msg/WheelSpeedsStamped": "std_msgs/Header header\nWheelSpeeds speeds\n",
}
# ConeArrayWithCovariance sequence -> the tag names of track files and cones.jsonl, in field order.
EUFS_CONE_FIELDS: dict[str, str] = {"blue": "blue_cones", "yellow": "yellow_cones", "orange": "orange_cones",
                                    "big_orange": "big_orange_cones", "unknown": "unknown_color_cones"}

_IDL_TYPES = {"double": "float64", "float": "float32", "boolean": "bool", "string": "string", "octet": "byte",
              "uint8": "uint8", "int8": "int8", "uint16": "uint16", "int16": "int16", "uint32": "uint32",
              "int32": "int32", "uint64": "uint64", "int64": "int64"}
_IDL_COMMENT = re.compile(r"^\s*//\s?(.*)$")
_IDL_CONST = re.compile(r"^\s*const\s+(\w+)\s+(\w+)\s*=\s*([^;]+);\s*(?://\s?(.*))?$")
_IDL_FIELD = re.compile(r"^\s*([\w:<>]+)\s+(\w+)(?:\[(\d+)\])?\s*;\s*(?://\s?(.*))?$")


def _idl_type_to_msg(idl_type: str, package: str) -> str:
    """An IDL member type as a .msg type: `double` -> float64, `pkg::msg::dds_::T_` -> pkg/T (T in the same
    package), `sequence<X>` -> X[]."""
    seq = re.fullmatch(r"sequence<(.+)>", idl_type)
    if seq:
        return _idl_type_to_msg(seq.group(1), package) + "[]"
    if idl_type in _IDL_TYPES:
        return _IDL_TYPES[idl_type]
    named = re.fullmatch(r"(\w+)::msg::dds_::(\w+)_", idl_type)
    if named is None:
        raise BagError(f"{CONESLAM_IDL}: IDL type {idl_type!r} has no .msg equivalent here")
    pkg, name = named.groups()
    return name if pkg == package else f"{pkg}/{name}"


def _idl_member(line: str, package: str) -> tuple[str, str | None] | None:
    """A const or field line as (.msg line, its trailing comment), or None when it is neither."""
    if m := _IDL_CONST.match(line):
        typ, name, value, note = m.groups()
        return f"{_idl_type_to_msg(typ, package)} {name}={value.strip()}", note
    if m := _IDL_FIELD.match(line):
        typ, name, size, note = m.groups()
        return _idl_type_to_msg(typ, package) + (f"[{size}]" if size else "") + f" {name}", note
    return None


def msg_texts_from_idl(idl_text: str, package: str = "coneslam_msgs") -> dict[str, str]:
    """The .msg text of every struct in coneslam_msgs.idl, with its `<T>_Constants` module's constants first.

    Why generated: the node's C types come from the IDL (idlc), and ROS 2 peers match by type name with no
    type information, so a .msg that drifted from the IDL would fail silently on the wire. Comments travel
    along as `#` lines before the member they annotate; a comment-only line indented past its member
    (a trailing comment's continuation) stays with that member."""
    consts: dict[str, list[str]] = {}
    structs: dict[str, list[str]] = {}
    target: list[str] | None = None
    pending: list[str] = []
    last = -1  # index in target of the last member line, -1 when the previous line was no member
    indent = 0
    for lineno, line in enumerate(idl_text.splitlines(), start=1):
        if m := re.match(r"^\s*module\s+(\w+)_Constants\s*\{", line):
            target, pending, last = consts.setdefault(m.group(1), []), [], -1
        elif m := re.match(r"^\s*struct\s+(\w+)_\s*\{", line):
            target, pending, last = structs.setdefault(m.group(1), []), [], -1
        elif target is None:
            continue
        elif re.match(r"^\s*\};", line):
            target = None
        elif m := _IDL_COMMENT.match(line):
            if last >= 0 and line.index("//") > indent:
                target.insert(last, f"# {m.group(1).rstrip()}")
                last += 1
            else:
                pending.append(m.group(1).rstrip())
                last = -1
        elif member := _idl_member(line, package):
            text, note = member
            target += [f"# {c}" for c in pending + ([note.strip()] if note else [])]
            target.append(text)
            pending, last = [], (len(target) - 1 if note else -1)
            indent = len(line) - len(line.lstrip())
        elif line.strip():
            raise BagError(f"{CONESLAM_IDL}:{lineno}: cannot read {line.strip()!r}")
        else:
            last = -1
    out: dict[str, str] = {}
    for name, body in structs.items():
        head = [f"# {package}/msg/{name}: generated from firmware/dds/idl/{package}.idl by",
                "# `python -m harness.bags gen-msgs`; do not edit (harness/tests/test_bags.py regenerates and "
                "diffs it).",
                ""]
        const_lines = consts.get(name, [])
        out[name] = "\n".join(head + const_lines + ([""] if const_lines else []) + body) + "\n"
    return out


def coneslam_msg_defs(msg_dir: Path = CONESLAM_MSG_DIR) -> dict[str, str]:
    """coneslam_msgs' .msg texts from ros2/coneslam_msgs/msg (what a ROS 2 workspace builds)."""
    defs: dict[str, str] = {}
    for name in CONESLAM_MSG_NAMES:
        path = msg_dir / f"{name}.msg"
        try:
            defs[f"coneslam_msgs/msg/{name}"] = path.read_text()
        except OSError as e:
            raise BagError(f"{path}: {e.strerror}: run `python -m harness.bags gen-msgs`") from None
    return defs


def make_typestore() -> Any:
    """ROS 2 Humble's standard types plus eufs_msgs and coneslam_msgs: what export-bag writes with, and
    what import-bag falls back on for a bag that carries no message definitions (sqlite3 from Humble)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in {**EUFS_MSG_DEFS, **coneslam_msg_defs()}.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


# --- topic map -----------------------------------------------------------------------------------------

DEFAULT_MAPPING_YAML = """\
# coneslam topic map (harness/bags.py explains every key). Per role, candidate topics in order: the first
# one present in the bag is used. This default reads eufs_msgs bags (EUFS sim / ros_can topics) and the
# bags `python -m harness export-bag` writes.
format: coneslam-topic-map/1
wheel_speeds:
  - {topic: /ros_can/wheel_speeds, type: eufs_msgs/msg/WheelSpeedsStamped, stamp: header, unit: rpm,
     fields: [speeds.lf_speed, speeds.rf_speed, speeds.lb_speed, speeds.rb_speed]}
steer:
  - {topic: /coneslam/steering, type: sensor_msgs/msg/JointState, stamp: header, field: "position[steering]",
     unit: rad}
  - {topic: /ros_can/wheel_speeds, type: eufs_msgs/msg/WheelSpeedsStamped, stamp: header, field: speeds.steering,
     unit: rad}
yaw_rate:
  - {topic: /imu/data, type: sensor_msgs/msg/Imu, stamp: header, field: angular_velocity.z, unit: rad/s,
     accel_fields: [linear_acceleration.x, linear_acceleration.y]}
  - {topic: /imu, type: sensor_msgs/msg/Imu, stamp: header, field: angular_velocity.z, unit: rad/s,
     accel_fields: [linear_acceleration.x, linear_acceleration.y]}
cones:
  - {topic: /perception/cones, type: eufs_msgs/msg/ConeArrayWithCovariance, stamp: header,
     frame_id: base_footprint, t_rx: log}
  - {topic: /ground_truth/cones, type: eufs_msgs/msg/ConeArrayWithCovariance, stamp: header,
     frame_id: base_footprint, t_rx: log}
truth:
  - {topic: /ground_truth/odom, type: nav_msgs/msg/Odometry, stamp: header}
track:
  - {topic: /ground_truth/track, type: eufs_msgs/msg/ConeArrayWithCovariance}
start_pose:
  - {topic: /initialpose, type: geometry_msgs/msg/PoseWithCovarianceStamped}
# vehicle: {wheel_radius_m: 0.253, wheelbase_m: 1.53, track_width_m: 1.201}   # else the bag's coneslam
#                                                                            # metadata, else the node's config
can_channel: vcan0
limits: {max_gap_s: 0.5, max_latency_s: 1.0}
"""

ROLES = ("wheel_speeds", "steer", "yaw_rate", "cones", "truth", "track", "start_pose")
REQUIRED_ROLES = ("wheel_speeds", "steer", "cones")
_UNITS_SI: dict[str, dict[str, float]] = {
    "wheel_speeds": {"rpm": RADPS_PER_RPM, "rad/s": 1.0, "m/s": 1.0},  # m/s: divided by the wheel radius
    "steer": {"rad": 1.0, "deg": math.pi / 180.0},
    "yaw_rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
}
_ROLE_KEYS: dict[str, set[str]] = {
    "wheel_speeds": {"fields", "unit", "scale"}, "steer": {"field", "unit", "scale"},
    "yaw_rate": {"field", "unit", "scale", "accel_fields"}, "cones": {"fields", "frame_id", "t_rx"},
    "truth": set(), "track": {"fields"}, "start_pose": set(),
}
_FIXED_TYPES: dict[str, tuple[str, ...]] = {
    "truth": ("nav_msgs/msg/Odometry",),
    "start_pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/PoseStamped",
                   "nav_msgs/msg/Odometry"),
}
VEHICLE_KEYS = ("wheel_radius_m", "wheelbase_m", "track_width_m")


@dataclass(frozen=True)
class Source:
    """One candidate topic for a role, as the topic map gives it."""

    role: str
    topic: str
    msgtype: str
    stamp: str = "header"
    fields: tuple[str, ...] = ()
    cone_fields: tuple[tuple[str, str], ...] = ()
    unit: str = ""
    scale: float = 1.0
    frame_id: str = ""
    t_rx: str = "log"


@dataclass
class TopicMap:
    sources: dict[str, list[Source]]
    vehicle: dict[str, float]
    can_channel: str = "vcan0"
    max_gap_s: float = 0.5
    max_latency_s: float = 1.0
    origin: str = "default"


def _req(entry: dict[str, Any], key: str, where: str) -> Any:
    if key not in entry:
        raise BagError(f"{where}: missing key {key!r}")
    return entry[key]


def _str_list(value: Any, n: int | None, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value) or (
            n is not None and len(value) != n):
        raise BagError(f"{where}: expected a list of {n if n is not None else 'some'} field paths, got {value!r}")
    return tuple(value)


def _parse_source(role: str, entry: Any, where: str) -> Source:
    """One candidate of a role; every key checked, so a typo is an error rather than a silent default."""
    if not isinstance(entry, dict):
        raise BagError(f"{where}: expected a mapping with topic and type, got {entry!r}")
    unknown = set(entry) - {"topic", "type", "stamp"} - _ROLE_KEYS[role]
    if unknown:
        raise BagError(f"{where}: unknown key(s) {sorted(unknown)} (allowed: topic, type, stamp, "
                       f"{', '.join(sorted(_ROLE_KEYS[role]))})")
    topic, msgtype = str(_req(entry, "topic", where)), str(_req(entry, "type", where))
    if msgtype.count("/") != 2:
        raise BagError(f"{where}: type {msgtype!r} must be package/msg/Name")
    if role in _FIXED_TYPES and msgtype not in _FIXED_TYPES[role]:
        raise BagError(f"{where}: {role} reads {', '.join(_FIXED_TYPES[role])}, not {msgtype}")
    stamp = str(entry.get("stamp", "header"))
    if stamp not in ("header", "log"):
        raise BagError(f"{where}: stamp must be header or log, got {stamp!r}")
    kw: dict[str, Any] = {}
    if role in _UNITS_SI:
        unit = str(_req(entry, "unit", where))
        if unit not in _UNITS_SI[role]:
            raise BagError(f"{where}: unit {unit!r} not one of {sorted(_UNITS_SI[role])}")
        scale = entry.get("scale", 1.0)
        if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale == 0:
            raise BagError(f"{where}: scale must be a finite non-zero number, got {scale!r}")
        n = 4 if role == "wheel_speeds" else 1
        paths = _req(entry, "fields", where) if n == 4 else [_req(entry, "field", where)]
        kw.update(unit=unit, scale=float(scale), fields=_str_list(paths, n, where))
        if "accel_fields" in entry:
            kw["fields"] += _str_list(entry["accel_fields"], 2, where + ".accel_fields")
    if role in ("cones", "track"):
        cf = entry.get("fields", EUFS_CONE_FIELDS)
        if not isinstance(cf, dict) or not cf or not set(cf) <= set(EUFS_CONE_FIELDS):
            raise BagError(f"{where}: fields must map tags ({', '.join(EUFS_CONE_FIELDS)}) to sequence fields")
        kw["cone_fields"] = tuple((str(tag), str(path)) for tag, path in cf.items())
    if role == "cones":
        kw["frame_id"] = str(entry.get("frame_id", "base_footprint"))
        kw["t_rx"] = str(entry.get("t_rx", "log"))
        if kw["t_rx"] not in ("log", "none"):
            raise BagError(f"{where}: t_rx must be log or none, got {kw['t_rx']!r}")
    return Source(role=role, topic=topic, msgtype=msgtype, stamp=stamp, **kw)


def parse_topic_map(doc: Any, origin: str) -> TopicMap:
    """A topic map from its YAML document; BagError names the file and the offending key."""
    if not isinstance(doc, dict):
        raise BagError(f"{origin}: a topic map is a YAML mapping")
    unknown = set(doc) - set(ROLES) - {"format", "vehicle", "can_channel", "limits"}
    if unknown:
        raise BagError(f"{origin}: unknown key(s) {sorted(unknown)}")
    if doc.get("format", "coneslam-topic-map/1") != "coneslam-topic-map/1":
        raise BagError(f"{origin}: format {doc.get('format')!r} is not coneslam-topic-map/1")
    sources: dict[str, list[Source]] = {}
    for role in ROLES:
        entries = doc.get(role) or []
        if not isinstance(entries, list):
            entries = [entries]
        sources[role] = [_parse_source(role, e, f"{origin}: {role}[{i}]") for i, e in enumerate(entries)]
        if role in REQUIRED_ROLES and not sources[role]:
            raise BagError(f"{origin}: role {role!r} is required")
    vehicle = doc.get("vehicle") or {}
    if not isinstance(vehicle, dict) or set(vehicle) - set(VEHICLE_KEYS) or not all(
            isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in vehicle.values()):
        raise BagError(f"{origin}: vehicle takes positive numbers for {', '.join(VEHICLE_KEYS)}, got {vehicle!r}")
    limits = doc.get("limits") or {}
    if not isinstance(limits, dict) or set(limits) - {"max_gap_s", "max_latency_s"} or not all(
            isinstance(v, (int, float)) and v > 0 for v in limits.values()):
        raise BagError(f"{origin}: limits takes positive max_gap_s and max_latency_s, got {limits!r}")
    return TopicMap(sources=sources, vehicle={k: float(v) for k, v in vehicle.items()},
                    can_channel=str(doc.get("can_channel", "vcan0")), max_gap_s=float(limits.get("max_gap_s", 0.5)),
                    max_latency_s=float(limits.get("max_latency_s", 1.0)), origin=origin)


def load_topic_map(path: Path | None) -> TopicMap:
    if path is None:
        return parse_topic_map(yaml.safe_load(DEFAULT_MAPPING_YAML), "default topic map")
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise BagError(f"{path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise BagError(f"{path}: not valid YAML: {e}") from None
    return parse_topic_map(doc, str(path))


# --- field paths ---------------------------------------------------------------------------------------

_STEP = re.compile(r"^(\w+)(?:\[([^\]]+)\])?$")


def _fields_of(store: Any, msgtype: str) -> list[tuple[str, Any]]:
    return list(store.fielddefs[msgtype][1])


def check_path(store: Any, msgtype: str, path: str, where: str) -> None:
    """Walks a field path through the type's definition (the bag's own, when it carries one) before any
    message is read, so a wrong path fails once, clearly, naming the fields that do exist."""
    from rosbags.interfaces import Nodetype

    current = msgtype
    steps = path.split(".")
    for k, step in enumerate(steps):
        m = _STEP.match(step)
        fields = dict(_fields_of(store, current))
        if m is None or m.group(1) not in fields:
            raise BagError(f"{where}: {current} has no field {step!r} (fields: {', '.join(fields)})")
        node, arg = fields[m.group(1)]
        last = k == len(steps) - 1
        if node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            if m.group(2) is None:
                raise BagError(f"{where}: {step!r} is an array: index it, e.g. {step}[0]")
            if not m.group(2).isdigit() and "name" not in fields:
                raise BagError(f"{where}: {step!r}: a name index needs a sibling 'name' array ({current})")
            node, arg = arg[0]
        elif m.group(2) is not None:
            raise BagError(f"{where}: {m.group(1)!r} is not an array")
        if node == Nodetype.NAME:
            if last:
                raise BagError(f"{where}: {path!r} ends at a message ({arg}), not a number")
            current = arg
        elif not last:
            raise BagError(f"{where}: {'.'.join(steps[:k + 1])!r} is a {arg[0]}, it has no field {steps[k + 1]!r}")
        elif arg[0] in ("string", "bool"):
            raise BagError(f"{where}: {path!r} is a {arg[0]}, not a number")


def compile_path(path: str) -> Callable[[Any], Any]:
    """A getter for a checked field path."""
    steps = []
    for step in path.split("."):
        m = _STEP.match(step)
        assert m is not None  # check_path ran first
        steps.append((m.group(1), m.group(2)))

    def get(msg: Any) -> Any:
        obj = msg
        for name, index in steps:
            parent, obj = obj, getattr(obj, name)
            if index is not None:
                obj = obj[int(index)] if index.isdigit() else obj[list(parent.name).index(index)]
        return obj

    return get


# --- reading a bag -------------------------------------------------------------------------------------


def _bag_paths(bag: Path) -> Path:
    """The path rosbags opens: a bag directory, or its single storage file when metadata.yaml is missing
    (a bag copied without it), or a bare .mcap / .db3."""
    if not bag.exists():
        raise BagError(f"{bag}: no such file or directory")
    if bag.is_dir() and not (bag / "metadata.yaml").exists():
        files = sorted(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
        if len(files) != 1:
            raise BagError(f"{bag}: no metadata.yaml and {len(files)} .mcap/.db3 files: not a rosbag2 bag")
        return files[0]
    if bag.is_file() and bag.suffix not in (".mcap", ".db3"):
        raise BagError(f"{bag}: not a rosbag2 bag (a directory with metadata.yaml, or a .mcap or .db3 file)")
    return bag


def bag_custom_data(bag: Path) -> dict[str, str]:
    """metadata.yaml's custom_data (where export-bag puts the run's meta.json); {} when absent."""
    meta = bag / "metadata.yaml" if bag.is_dir() else None
    if meta is None or not meta.exists():
        return {}
    try:
        doc = yaml.safe_load(meta.read_text())
        custom = doc["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return {}  # the reader reports a broken metadata.yaml with its own words
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def _read_error(bag: Path, e: BaseException) -> BagError:
    text = str(e) or type(e).__name__
    hint = ""
    if "magic" in text.lower():
        hint = " (a truncated MCAP file, e.g. the recorder was killed: `mcap recover` repairs it)"
    elif "malformed" in text.lower() or "database" in text.lower():
        hint = " (a damaged sqlite3 file: `sqlite3 FILE .recover` salvages what is left)"
    return BagError(f"{bag}: cannot read the bag: {text}{hint}")


def _reader_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and its storage back-ends raise on a damaged bag (struct/zstd/lz4/sqlite errors surface
    as these or as the plain exceptions listed)."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    extra: list[type[BaseException]] = []
    try:
        import apsw
        extra.append(apsw.Error)
    except ImportError:
        pass
    return (AnyReaderError, ReaderError, SerdeError, TypesysError, OSError, ValueError, KeyError, IndexError,
            EOFError, AssertionError, UnicodeDecodeError, RuntimeError, *extra)


# --- import: per-role extraction -----------------------------------------------------------------------


class _Skip(Exception):
    """One message that cannot be used; `reason` is the counter it goes to."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


@dataclass
class StreamStats:
    """What happened to one role's topic: messages seen and used, skips by reason, gaps."""

    role: str
    topic: str
    msgtype: str
    messages: int = 0
    used: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    first_skip: str = ""
    gaps: int = 0
    max_gap_s: float = 0.0
    adjusted: dict[str, int] = field(default_factory=dict)
    last_stamp_us: int | None = None

    def skip(self, reason: str, detail: str = "") -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1
        if not self.first_skip:
            self.first_skip = f"{reason}: {detail}" if detail else reason

    def adjust(self, what: str) -> None:
        self.adjusted[what] = self.adjusted.get(what, 0) + 1

    def to_json(self) -> dict[str, Any]:
        return {"topic": self.topic, "type": self.msgtype, "messages": self.messages, "used": self.used,
                "skipped": dict(sorted(self.skipped.items())), "first_skip": self.first_skip, "gaps": self.gaps,
                "max_gap_s": round(self.max_gap_s, 6), "adjusted": dict(sorted(self.adjusted.items()))}


@dataclass
class Collected:
    """Everything the import keeps from the bag, in SI units and microseconds."""

    can: list[tuple[int, int, tuple[float, ...]]] = field(default_factory=list)  # (stamp_us, can id, values)
    cones: list[tuple[int, int | None, list[tuple[float, float, str]]]] = field(default_factory=list)
    truth: list[tuple[int, float, float, float, float]] = field(default_factory=list)  # t_us, x, y, yaw, v
    track: list[tuple[float, float, str]] | None = None
    start_pose: tuple[float, float, float] | None = None


def _header_stamp_us(msg: Any) -> int:
    """sec * 1e6 + nanosec // 1000, as the node's cs_dds_stamp_to_us; a zero stamp (never set by the
    publisher) or nanosec >= 1e9 is unusable."""
    stamp = msg.header.stamp
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if nsec >= 1_000_000_000 or nsec < 0:
        raise _Skip("bad_stamp")
    if sec == 0 and nsec == 0:
        raise _Skip("zero_stamp")
    return sec * 1_000_000 + nsec // 1000


def _yaw_from_quaternion(q: Any) -> float:
    w, x, y, z = float(q.w), float(q.x), float(q.y), float(q.z)
    return float(dm.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise _Skip("nonfinite")


def _cone_xy(cone: Any) -> tuple[float, float]:
    p = cone.point if hasattr(cone, "point") else cone
    return float(p.x), float(p.y)


def _check_cone_fields(store: Any, src: Source, where: str) -> None:
    """Each tag's field must be a sequence of messages with point.x/.y (ConeWithCovariance) or x/y (Point)."""
    from rosbags.interfaces import Nodetype

    fields = dict(_fields_of(store, src.msgtype))
    for tag, path in src.cone_fields:
        if path not in fields or fields[path][0] not in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            raise BagError(f"{where}: {src.msgtype} has no sequence {path!r} for {tag} cones "
                           f"(fields: {', '.join(fields)})")
        node, elem = fields[path][1][0]
        inner = dict(_fields_of(store, elem)) if node == Nodetype.NAME else {}
        if "point" in inner:
            inner = dict(_fields_of(store, inner["point"][1]))
        if not {"x", "y"} <= set(inner):
            raise BagError(f"{where}: {src.msgtype}.{path} elements have neither point.x/.y nor x/y")


def _cone_list(msg: Any, src: Source) -> list[tuple[float, float, str]]:
    cones = []
    for tag, path in src.cone_fields:
        for cone in getattr(msg, path):
            x, y = _cone_xy(cone)
            _finite(x, y)
            cones.append((x, y, tag))
    return cones


Extractor = Callable[[Any, int, int], None]  # (message, stamp_us, log_us) -> appends to Collected


def _can_extractor(src: Source, store: Any, vehicle: dict[str, float], out: Collected, can_id: int,
                   where: str) -> Extractor:
    """Wheel speeds, steering or yaw rate as SI values for the codec; units and scale applied here."""
    for path in src.fields:
        check_path(store, src.msgtype, path, where)
    getters = [compile_path(p) for p in src.fields]
    factor = _UNITS_SI[src.role][src.unit] * src.scale
    if src.role == "wheel_speeds" and src.unit == "m/s":
        if "wheel_radius_m" not in vehicle:
            raise BagError(f"{where}: unit m/s needs vehicle.wheel_radius_m in the topic map")
        factor /= vehicle["wheel_radius_m"]
    n_scaled = 4 if src.role == "wheel_speeds" else 1  # accel_fields (m/s^2) are not scaled

    def extract(msg: Any, stamp_us: int, _log_us: int) -> None:
        values = [float(g(msg)) for g in getters]
        _finite(*values)
        out.can.append((stamp_us, can_id, tuple(v * factor if i < n_scaled else v for i, v in enumerate(values))))

    return extract


def _cones_extractor(src: Source, store: Any, out: Collected, max_latency_us: int, stats: StreamStats,
                     where: str) -> Extractor:
    _check_cone_fields(store, src, where)

    def extract(msg: Any, stamp_us: int, log_us: int) -> None:
        if src.frame_id and str(msg.header.frame_id) != src.frame_id:
            raise _Skip("frame_id", f"frame_id {str(msg.header.frame_id)!r}, the topic map expects {src.frame_id!r}")
        cones = _cone_list(msg, src)
        rx_us: int | None = None
        if src.t_rx == "log":
            rx_us = log_us
            if not 0 <= log_us - stamp_us <= max_latency_us:
                rx_us = None  # another clock (sim time vs wall time) or a recorder backlog: capture time only
                stats.adjust("t_rx_dropped")
        out.cones.append((stamp_us, rx_us, cones))

    return extract


def _truth_extractor(out: Collected) -> Extractor:
    def extract(msg: Any, stamp_us: int, _log_us: int) -> None:
        p = msg.pose.pose
        x, y, yaw = float(p.position.x), float(p.position.y), _yaw_from_quaternion(p.orientation)
        v = float(msg.twist.twist.linear.x)
        _finite(x, y, yaw, v)
        out.truth.append((stamp_us, x, y, yaw, v))

    return extract


def _track_extractor(src: Source, store: Any, out: Collected, where: str) -> Extractor:
    _check_cone_fields(store, src, where)

    def extract(msg: Any, _stamp_us: int, _log_us: int) -> None:
        out.track = _cone_list(msg, src)  # the last track message wins (a latched topic repeats it)

    return extract


def _start_extractor(out: Collected) -> Extractor:
    def extract(msg: Any, _stamp_us: int, _log_us: int) -> None:
        pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        x, y, yaw = float(pose.position.x), float(pose.position.y), _yaw_from_quaternion(pose.orientation)
        _finite(x, y, yaw)
        if out.start_pose is None:
            out.start_pose = (x, y, yaw)

    return extract


def _make_extractor(src: Source, store: Any, topic_map: TopicMap, out: Collected, stats: StreamStats,
                    can_ids: dict[str, int]) -> Extractor:
    where = f"{topic_map.origin}: {src.role} {src.topic}"
    if src.stamp == "header" and "header" not in dict(_fields_of(store, src.msgtype)):
        raise BagError(f"{where}: {src.msgtype} has no header: use stamp: log")
    if src.role in can_ids:
        return _can_extractor(src, store, topic_map.vehicle, out, can_ids[src.role], where)
    if src.role == "cones":
        return _cones_extractor(src, store, out, int(topic_map.max_latency_s * 1e6), stats, where)
    if src.role == "truth":
        return _truth_extractor(out)
    if src.role == "track":
        return _track_extractor(src, store, out, where)
    return _start_extractor(out)


# --- import: the driver --------------------------------------------------------------------------------


@dataclass
class ImportResult:
    """What import-bag did: per role the topic and its counts, and what it wrote."""

    bag: Path
    out_dir: Path
    topic_map: str
    streams: dict[str, StreamStats]
    absent: list[str]
    ignored_topics: dict[str, str]
    can_frames: int = 0
    cone_frames: int = 0
    truth_rows: int = 0
    track_cones: int = 0
    clipped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"bag": str(self.bag), "topic_map": self.topic_map,
                "streams": {r: s.to_json() for r, s in self.streams.items()}, "absent": self.absent,
                "ignored_topics": self.ignored_topics, "can_frames": self.can_frames,
                "cone_frames": self.cone_frames, "truth_rows": self.truth_rows, "track_cones": self.track_cones,
                "clipped": self.clipped, "notes": self.notes}

    def report_text(self) -> str:
        lines = [f"import-bag {self.bag} -> {self.out_dir} (topic map: {self.topic_map})"]
        for role, s in self.streams.items():
            extra = "".join(f"; skipped {k} {v}" for k, v in sorted(s.skipped.items()))
            extra += f" (first: {s.first_skip})" if s.first_skip else ""
            extra += "".join(f"; {k} {v}" for k, v in sorted(s.adjusted.items()))
            extra += f"; {s.gaps} gap(s) over the limit, longest {s.max_gap_s:.3f} s" if s.gaps else ""
            lines.append(f"  {role:<12} {s.topic} ({s.msgtype}): {s.messages} messages, {s.used} used{extra}")
        if self.absent:
            lines.append(f"  not in the bag (optional): {', '.join(self.absent)}")
        if self.ignored_topics:
            lines.append(f"  topics not imported: {', '.join(f'{t} ({m})' for t, m in self.ignored_topics.items())}")
        clipped = ", ".join(f"{k} {v}" for k, v in self.clipped.items()) or "none"
        lines.append(f"  wrote can.log {self.can_frames} frames (clipped to the DBC range: {clipped}), cones.jsonl "
                     f"{self.cone_frames} frames, truth.csv {self.truth_rows} rows, track.csv {self.track_cones} cones")
        lines += [f"  note: {n}" for n in self.notes]
        lines.append(f"  {self.elapsed_s:.1f} s")
        return "\n".join(lines)


def _bag_topics(reader: Any, bag: Path) -> dict[str, str]:
    topics: dict[str, str] = {}
    for conn in reader.connections:
        if topics.setdefault(conn.topic, conn.msgtype) != conn.msgtype:
            raise BagError(f"{bag}: topic {conn.topic} carries two types ({topics[conn.topic]}, {conn.msgtype})")
    return topics


def _select_sources(topic_map: TopicMap, topics: dict[str, str], store: Any,
                    bag: Path) -> tuple[dict[str, Source], list[str]]:
    """Per role the first candidate topic present in the bag; a wrong type is an error, not a fallback."""
    chosen: dict[str, Source] = {}
    absent: list[str] = []
    for role in ROLES:
        candidates = topic_map.sources[role]
        src = next((s for s in candidates if s.topic in topics), None)
        if src is None:
            if role in REQUIRED_ROLES:
                have = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "no topics"
                raise BagError(f"{bag}: no {role} topic: the topic map ({topic_map.origin}) tries "
                               f"{', '.join(s.topic for s in candidates)}; the bag has {have}")
            if candidates:
                absent.append(role)
            continue
        if topics[src.topic] != src.msgtype:
            raise BagError(f"{bag}: {src.topic} is {topics[src.topic]}, but the topic map's {role} reads "
                           f"{src.msgtype} (write a topic map for this bag: --print-default-map shows the format)")
        if src.msgtype not in store.fielddefs:
            raise BagError(f"{bag}: {src.topic}: the bag carries no definition of {src.msgtype} and coneslam "
                           f"knows none")
        chosen[role] = src
    return chosen, absent


Handler = Callable[[Any, int], None]


def _stamped(extract: Extractor, src: Source, stats: StreamStats, max_gap_us: int) -> Handler:
    """Stamp checks common to every role: a usable stamp, never backwards on its topic, gaps counted."""
    use_header = src.stamp == "header" and src.role not in ("track", "start_pose")

    def handle(msg: Any, log_ns: int) -> None:
        stats.messages += 1
        log_us = log_ns // 1000
        last = stats.last_stamp_us
        try:
            stamp_us = _header_stamp_us(msg) if use_header else log_us
            if last is not None and stamp_us < last:
                raise _Skip("stamp_backwards", f"stamp {seconds_text(stamp_us)} s after {seconds_text(last)} s")
            extract(msg, stamp_us, log_us)
        except _Skip as s:
            stats.skip(s.reason, f"bag time {log_ns / 1e9:.6f} s" + (f": {s.detail}" if s.detail else ""))
            return
        except (AttributeError, IndexError, ValueError, TypeError) as e:
            stats.skip("field_missing", f"bag time {log_ns / 1e9:.6f} s: {e}")
            return
        if last is not None and stamp_us - last > max_gap_us:
            stats.gaps += 1
            stats.max_gap_s = max(stats.max_gap_s, (stamp_us - last) / 1e6)
        stats.last_stamp_us = stamp_us
        stats.used += 1

    return handle


def _read_bag(reader: Any, topic_map: TopicMap, out: Collected, can_ids: dict[str, int],
              bag: Path) -> tuple[dict[str, StreamStats], list[str], dict[str, str]]:
    """One pass over the bag's mapped topics in receive order, each message through its roles' handlers."""
    topics = _bag_topics(reader, bag)
    chosen, absent = _select_sources(topic_map, topics, reader.typestore, bag)
    streams: dict[str, StreamStats] = {}
    by_topic: dict[str, list[Handler]] = {}
    for role, src in chosen.items():
        stats = streams[role] = StreamStats(role, src.topic, src.msgtype)
        extract = _make_extractor(src, reader.typestore, topic_map, out, stats, can_ids)
        by_topic.setdefault(src.topic, []).append(_stamped(extract, src, stats, int(topic_map.max_gap_s * 1e6)))
    ignored = {t: m for t, m in sorted(topics.items()) if t not in by_topic}
    conns = [c for c in reader.connections if c.topic in by_topic]
    bad_message = _reader_errors() + (struct.error,)
    for conn, log_ns, raw in reader.messages(connections=conns):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except bad_message as e:  # one message that does not match its type: count it, go on
            for role in (r for r, s in chosen.items() if s.topic == conn.topic):
                streams[role].messages += 1
                streams[role].skip("undecodable", f"bag time {log_ns / 1e9:.6f} s: {e}")
            continue
        for handle in by_topic[conn.topic]:
            handle(msg, log_ns)
    return streams, absent, ignored


def _require_used(streams: dict[str, StreamStats], bag: Path) -> None:
    for role in REQUIRED_ROLES:
        s = streams[role]
        if s.used == 0:
            why = ", ".join(f"{k} {v}" for k, v in sorted(s.skipped.items())) or "no messages"
            hint = ""
            if "zero_stamp" in s.skipped:
                hint = " (zero header stamps: set `stamp: log` for this topic in a topic map)"
            elif "frame_id" in s.skipped:
                hint = " (set the cones' frame_id in a topic map; \"\" accepts any)"
            raise BagError(f"{bag}: {role}: nothing usable on {s.topic} ({s.messages} messages: {why}; first: "
                           f"{s.first_skip}){hint}")


def import_bag(bag: Path, out_dir: Path, topic_map: TopicMap | None = None, force: bool = False) -> ImportResult:
    """Reads BAG, writes the run directory OUT_DIR (through OUT_DIR.partial, so a failure leaves nothing
    half-written); BagError for anything that cannot be imported."""
    from rosbags.highlevel import AnyReader

    from harness.can_codec import CanCodec

    t0 = time.perf_counter()
    topic_map = topic_map if topic_map is not None else load_topic_map(None)
    if out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise BagError(f"{out_dir}: exists and is not empty (--force replaces it)")
    path = _bag_paths(bag)
    codec = CanCodec(channel=topic_map.can_channel)
    can_ids = {"wheel_speeds": codec.speeds_id, "steer": codec.steer_id, "yaw_rate": codec.dynamics_id}
    out = Collected()
    try:
        with AnyReader([path], default_typestore=make_typestore()) as reader:
            streams, absent, ignored = _read_bag(reader, topic_map, out, can_ids, bag)
    except BagError:
        raise
    except _reader_errors() as e:
        raise _read_error(bag, e) from None
    _require_used(streams, bag)
    result = ImportResult(bag, out_dir, topic_map.origin, streams, absent, ignored)
    _write_imported_run(out_dir, out, codec, topic_map, result, bag_custom_data(bag), force)
    result.elapsed_s = time.perf_counter() - t0
    return result


# --- import: writing the run directory -----------------------------------------------------------------


def seconds_text(t_us: int) -> str:
    """Exact decimal seconds of a microsecond stamp, as the node's replay parses them (cs_parse_seconds_us)."""
    sign, a = ("-" if t_us < 0 else ""), abs(int(t_us))
    return f"{sign}{a // 1_000_000}.{a % 1_000_000:06d}"


def parse_seconds_us(text: str, where: str) -> int:
    """The inverse of seconds_text, exact (no float on the way): '1702570000.066667' -> 1702570000066667."""
    m = re.fullmatch(r"\s*(-?)(\d+)(?:\.(\d{1,6})\d*)?\s*", text)
    if m is None:
        raise BagError(f"{where}: {text!r} is not a time in seconds")
    us = int(m.group(2)) * 1_000_000 + int((m.group(3) or "0").ljust(6, "0"))
    return -us if m.group(1) else us


def _write_can_log(path: Path, samples: list[tuple[int, int, tuple[float, ...]]], codec: Any) -> int:
    """Encodes with the DBC (can_codec, the simulator's path) and streams the frames out in receive-stamp
    order, ties by CAN id (as the simulator orders them)."""
    import can

    samples.sort(key=lambda s: (s[0], s[1]))
    with can.CanutilsLogWriter(str(path), channel=codec.channel) as writer:
        for stamp_us, can_id, v in samples:
            if can_id == codec.speeds_id:
                msg = codec.encode_speeds(stamp_us, *v)
            elif can_id == codec.steer_id:
                msg = codec.encode_steer(stamp_us, v[0])  # ANGLE_REQUEST := the measured angle (not in a bag)
            else:
                msg = codec.encode_dynamics(stamp_us, *v)
            writer.on_message_received(msg)
    return len(samples)


def _write_cones_jsonl(path: Path, frames: list[tuple[int, int | None, list[tuple[float, float, str]]]]) -> int:
    """repr() is the shortest text that reads back as the same double (the node uses strtod)."""
    with path.open("w", newline="\n") as f:
        for stamp_us, rx_us, cones in frames:
            body = ", ".join(f'{{"x": {x!r}, "y": {y!r}, "tag": "{tag}"}}' for x, y, tag in cones)
            rx = f', "t_rx": {seconds_text(rx_us)}' if rx_us is not None else ""
            f.write(f'{{"t": {seconds_text(stamp_us)}{rx}, "cones": [{body}]}}\n')
    return len(frames)


def _write_truth(path: Path, rows: list[tuple[int, float, float, float, float]]) -> int:
    from harness.record import write_truth_csv
    from harness.sim import Truth

    a = np.array([r[1:] for r in rows], dtype=float).reshape(-1, 4)
    t_us = np.array([r[0] for r in rows], dtype=np.int64)
    write_truth_csv(Truth(t_us, a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.full(len(rows), np.nan)), path)
    return len(rows)


def _write_track(path: Path, out: Collected, result: ImportResult) -> None:
    """track.csv: the track topic's cones (unknown-colour ones dropped: track files have no such tag) and
    the start pose (the start topic, else the first truth pose, else the origin)."""
    from harness.track import CONE_TAGS, Track, save_eufs_csv

    cones = [c for c in (out.track or []) if c[2] in CONE_TAGS]
    if out.track is not None and len(cones) < len(out.track):
        result.notes.append(f"track: {len(out.track) - len(cones)} cones of unknown colour left out of track.csv")
    start = out.start_pose
    if start is None:
        start = (out.truth[0][1], out.truth[0][2], out.truth[0][3]) if out.truth else (0.0, 0.0, 0.0)
        result.notes.append(f"car_start from the {'first truth pose' if out.truth else 'origin'} (no start pose topic)")
    xy = np.array([c[:2] for c in cones], dtype=float).reshape(-1, 2)
    save_eufs_csv(Track("imported", xy, [c[2] for c in cones], start), path)
    result.track_cones = len(cones)


def _imported_meta(original: dict[str, Any], topic_map: TopicMap, codec: Any, result: ImportResult,
                   cones_frame: str) -> dict[str, Any]:
    """meta.json: the exported run's own meta.json when the bag carries it (export-bag puts it in
    custom_data), with the import's figures on top; `vehicle` from the topic map wins over the bag's."""
    from harness import __version__

    meta = dict(original)
    meta.update({"format": "coneslam-run", "format_version": 1, "harness_version": __version__,
                 "generator": "harness.bags import-bag"})
    vehicle = dict(meta.get("vehicle") or {})
    vehicle.update(topic_map.vehicle)
    if vehicle:
        meta["vehicle"] = vehicle
    else:
        meta.pop("vehicle", None)
        result.notes.append("no vehicle geometry in the bag or the topic map: the node's config supplies it")
    meta["can"] = {"channel": codec.channel,
                   "dbc": ["firmware/can/" + codec.vcu_dbc_path.name] + (
                       ["firmware/can/" + codec.imu_dbc_path.name] if codec.imu_dbc_path else []),
                   "messages": {"wheel_speeds": {"name": codec.speeds_msg.name, "id": codec.speeds_id},
                                "steer": {"name": codec.steer_msg.name, "id": codec.steer_id},
                                "yaw_rate": {"name": codec.dynamics_msg.name, "id": codec.dynamics_id,
                                             "enabled": "yaw_rate" in result.streams}},
                   "frames": result.can_frames, "clipped": result.clipped}
    meta["cones"] = {"frames": result.cone_frames, "frame": cones_frame}
    meta["import"] = result.to_json()
    return meta


def _original_meta(custom: dict[str, str], result: ImportResult) -> dict[str, Any]:
    text = custom.get("coneslam.meta_json")
    if text is None:
        return {}
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        result.notes.append(f"the bag's coneslam.meta_json is not JSON ({e}): ignored")
        return {}
    return meta if isinstance(meta, dict) else {}


def _write_imported_run(out_dir: Path, out: Collected, codec: Any, topic_map: TopicMap, result: ImportResult,
                        custom: dict[str, str], force: bool) -> None:
    partial = out_dir.with_name(out_dir.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        result.can_frames = _write_can_log(partial / "can.log", out.can, codec)
        result.clipped = dict(sorted(codec.clip_counts.items()))
        result.cone_frames = _write_cones_jsonl(partial / "cones.jsonl", out.cones)
        if out.truth:
            result.truth_rows = _write_truth(partial / "truth.csv", out.truth)
        if out.track is not None or out.start_pose is not None:
            _write_track(partial / "track.csv", out, result)
        cones_src = next(s for s in topic_map.sources["cones"] if s.topic == result.streams["cones"].topic)
        meta = _imported_meta(_original_meta(custom, result), topic_map, codec, result,
                              cones_src.frame_id or "base_footprint")
        (partial / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        if out_dir.exists() and force:
            shutil.rmtree(out_dir)
        partial.rename(out_dir)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


# --- export --------------------------------------------------------------------------------------------

# What export-bag writes (the default topic map's first candidates read exactly these back).
EXPORT_TOPICS: dict[str, tuple[str, str]] = {
    "start_pose": ("/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
    "track": ("/ground_truth/track", "eufs_msgs/msg/ConeArrayWithCovariance"),
    "yaw_rate": ("/imu/data", "sensor_msgs/msg/Imu"),
    "steer": ("/coneslam/steering", "sensor_msgs/msg/JointState"),
    "wheel_speeds": ("/ros_can/wheel_speeds", "eufs_msgs/msg/WheelSpeedsStamped"),
    "cones": ("/perception/cones", "eufs_msgs/msg/ConeArrayWithCovariance"),
    "truth": ("/ground_truth/odom", "nav_msgs/msg/Odometry"),
    "pose": ("/slam/pose", "nav_msgs/msg/Odometry"),
    "map": ("/slam/map", "eufs_msgs/msg/ConeArrayWithCovariance"),
    "map_updates": ("/slam/map_updates", "coneslam_msgs/msg/ConeUpdateArray"),
    "status": ("/slam/status", "coneslam_msgs/msg/Status"),
}
_LATCHED = ("start_pose", "track", "map", "status")  # transient-local, as the node offers map and status
UNKNOWN_VAR = 1.0e6  # firmware/dds/cs_dds.h CS_DDS_UNKNOWN_VAR: "unknown" to any fusing filter


class _Msgs:
    """Builds the exported messages from the typestore's classes (fields by name, so a definition that
    changed fails here, loudly, rather than on a team's machine)."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self.t = store.types

    def header(self, t_us: int, frame_id: str) -> Any:
        sec, us = divmod(int(t_us), 1_000_000)
        return self.t["std_msgs/msg/Header"](stamp=self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=us * 1000),
                                             frame_id=frame_id)

    def vec(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, kind: str = "Vector3") -> Any:
        return self.t[f"geometry_msgs/msg/{kind}"](x=float(x), y=float(y), z=float(z))

    def quat(self, yaw_rad: float) -> Any:
        s, c = dm.sincos(0.5 * float(yaw_rad))
        return self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(s), w=float(c))

    def pose(self, x: float, y: float, yaw: float, cov36: np.ndarray) -> Any:
        pose = self.t["geometry_msgs/msg/Pose"](position=self.vec(x, y, 0.0, "Point"), orientation=self.quat(yaw))
        return self.t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov36)

    def odometry(self, t_us: int, x: float, y: float, yaw: float, v_mps: float | None, pose_var: float) -> Any:
        """Pose in map, twist in base_footprint. Ground truth is exact (pose_var 0); poses.csv records no
        covariance, so the node's pose gets UNKNOWN_VAR on x, y, yaw (z, roll, pitch fixed: 0), as the node
        marks an unknown twist."""
        pose_cov = np.zeros(36)
        pose_cov[[0, 7, 35]] = pose_var
        twist_cov = np.zeros(36)
        twist_cov[::7] = UNKNOWN_VAR
        if v_mps is not None:
            twist_cov[0] = 0.0
        twist = self.t["geometry_msgs/msg/Twist"](linear=self.vec(v_mps or 0.0), angular=self.vec())
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(t_us, "map"), child_frame_id="base_footprint", pose=self.pose(x, y, yaw, pose_cov),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=twist_cov))

    def cone_array(self, t_us: int, frame_id: str,
                   cones: Sequence[tuple[float, float, str, Sequence[float] | np.ndarray]]) -> Any:
        cone_t = self.t["eufs_msgs/msg/ConeWithCovariance"]
        seqs: dict[str, list[Any]] = {f: [] for f in EUFS_CONE_FIELDS.values()}
        for x, y, tag, cov in cones:
            seqs[EUFS_CONE_FIELDS[tag]].append(cone_t(point=self.vec(x, y, 0.0, "Point"),
                                                      covariance=np.asarray(cov, dtype=np.float64)))
        return self.t["eufs_msgs/msg/ConeArrayWithCovariance"](header=self.header(t_us, frame_id), **seqs)

    def wheel_speeds(self, t_us: int, radps: tuple[float, ...], steer_rad: float) -> Any:
        rpm = [float(np.float32(v / RADPS_PER_RPM)) for v in radps]
        speeds = self.t["eufs_msgs/msg/WheelSpeeds"](steering=float(steer_rad), lf_speed=rpm[0], rf_speed=rpm[1],
                                                     lb_speed=rpm[2], rb_speed=rpm[3])
        return self.t["eufs_msgs/msg/WheelSpeedsStamped"](header=self.header(t_us, "base_footprint"), speeds=speeds)

    def steering(self, t_us: int, angle_rad: float) -> Any:
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(t_us, "base_footprint"), name=["steering"], position=np.array([angle_rad]),
            velocity=np.zeros(0), effort=np.zeros(0))

    def imu(self, t_us: int, yaw_rate_radps: float, accel_long_mps2: float, accel_lat_mps2: float) -> Any:
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0  # REP 145: no orientation estimate
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(t_us, "base_footprint"), orientation=self.t["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=no_orientation,
            angular_velocity=self.vec(0.0, 0.0, yaw_rate_radps), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vec(accel_long_mps2, accel_lat_mps2, 0.0),
            linear_acceleration_covariance=np.zeros(9))

    def initial_pose(self, t_us: int, x: float, y: float, yaw: float) -> Any:
        cov = np.zeros(36)
        cov[[0, 7, 35]] = 1e-6  # the car_start is where the map's frame is put: as exact as the node's floor
        return self.t["geometry_msgs/msg/PoseWithCovarianceStamped"](header=self.header(t_us, "map"),
                                                                     pose=self.pose(x, y, yaw, cov))

    def updates(self, t_us: int, rows: list[tuple[int, float, float, int, int, np.ndarray]]) -> Any:
        u = self.t["coneslam_msgs/msg/ConeUpdate"]
        return self.t["coneslam_msgs/msg/ConeUpdateArray"](
            header=self.header(t_us, "map"),
            updates=[u(id=i, x=x, y=y, tag=tag, flag=flag, covariance=np.asarray(cov, dtype=np.float64))
                     for i, x, y, tag, flag, cov in rows])

    def status(self, t_us: int, values: dict[str, Any]) -> Any:
        """Every Status field by its .msg type (so a field added to the IDL is filled, with 0)."""
        from rosbags.interfaces import Nodetype

        kw: dict[str, Any] = {}
        for name, (node, arg) in _fields_of(self.store, "coneslam_msgs/msg/Status"):
            if node == Nodetype.NAME:
                kw[name] = self.header(t_us, "map")
            elif arg[0] == "string":
                kw[name] = str(values.get(name, ""))
            elif arg[0].startswith("float"):
                kw[name] = float(values.get(name, 0.0))
            else:
                kw[name] = int(values.get(name, 0))
        return self.t["coneslam_msgs/msg/Status"](**kw)


@dataclass
class RunInputs:
    """A run directory's inputs as export-bag needs them (can.log decoded with the DBC, in file order)."""

    meta: dict[str, Any]
    wheel: list[tuple[int, tuple[float, float, float, float]]]
    steer: list[tuple[int, float]]
    yaw: list[tuple[int, float, float, float]]
    unknown_can: int
    cones: list[Any]
    truth: Any
    track: Any


def _load_can(path: Path, codec: Any) -> tuple[list[Any], list[Any], list[Any], int]:
    import can

    from harness.can_codec import DynamicsSample, SteerSample, WheelSpeedsSample

    wheel, steer, yaw, unknown = [], [], [], 0
    try:
        for msg in can.CanutilsLogReader(str(path)):
            sample = codec.decode(msg)
            if isinstance(sample, WheelSpeedsSample):
                wheel.append((sample.stamp_us, (sample.fl_radps, sample.fr_radps, sample.rl_radps, sample.rr_radps)))
            elif isinstance(sample, SteerSample):
                steer.append((sample.stamp_us, sample.angle_rad))
            elif isinstance(sample, DynamicsSample):
                yaw.append((sample.stamp_us, sample.yaw_rate_radps, sample.accel_long_mps2 or 0.0,
                            sample.accel_lat_mps2 or 0.0))
            else:
                unknown += 1
    except OSError as e:
        raise BagError(f"{path}: {e.strerror or e}") from None
    except (ValueError, IndexError, KeyError, TypeError) as e:
        raise BagError(f"{path}: not a candump -L log: {e}") from None
    return wheel, steer, yaw, unknown


def load_run_inputs(run: Path) -> RunInputs:
    from harness.can_codec import CanCodec
    from harness.record import RunError, load_cones_jsonl, load_truth_csv
    from harness.track import TrackError, load_eufs_csv

    if not (run / "can.log").exists() or not (run / "cones.jsonl").exists():
        raise BagError(f"{run}: not a run directory (can.log and cones.jsonl are required)")
    try:
        meta = json.loads((run / "meta.json").read_text()) if (run / "meta.json").exists() else {}
        channel = str((meta.get("can") or {}).get("channel", "vcan0")) if isinstance(meta, dict) else "vcan0"
        wheel, steer, yaw, unknown = _load_can(run / "can.log", CanCodec(channel=channel))
        cones = load_cones_jsonl(run / "cones.jsonl")
        truth = load_truth_csv(run / "truth.csv") if (run / "truth.csv").exists() else None
        track = load_eufs_csv(run / "track.csv", infer_missing_car_start=True) if (run / "track.csv").exists() else None
    except json.JSONDecodeError as e:
        raise BagError(f"{run / 'meta.json'}: not JSON: {e}") from None
    except (RunError, TrackError, OSError, ValueError) as e:
        raise BagError(f"{run}: {e}") from None
    if not isinstance(meta, dict):
        raise BagError(f"{run / 'meta.json'}: expected a JSON object")
    return RunInputs(meta, wheel, steer, yaw, unknown, cones, truth, track)


def _cone_covariances(xy: np.ndarray, sigma_range_m: float, sigma_bearing_rad: float) -> np.ndarray:
    """Row-major 2x2 (x, y) covariance of each detection from the range/bearing noise the run was made
    with: J diag(σr², σb²) Jᵀ with J the polar-to-Cartesian Jacobian at the cone."""
    r = dm.hypot(xy[:, 0], xy[:, 1])
    s, c = dm.sincos(dm.arctan2(xy[:, 1], xy[:, 0]))
    vr, vb = sigma_range_m ** 2, (r * sigma_bearing_rad) ** 2
    cxy = c * s * (vr - vb)
    return np.stack([c * c * vr + s * s * vb, cxy, cxy, s * s * vr + c * c * vb], axis=1)


Item = tuple[int, int, int, str, Any]  # (bag time ns, rank, sequence, stream, the builder's argument)


def _sorted_stream(stream: str, rank: int, items: Sequence[tuple[int, Any]]) -> Iterator[Item]:
    """One stream in bag-time order (stable: equal stamps keep file order); items are (t_us, argument)."""
    order = sorted(range(len(items)), key=lambda k: items[k][0])
    for seq, k in enumerate(order):
        yield (items[k][0] * 1000, rank, seq, stream, items[k][1])


def _input_builders(run: RunInputs, msgs: _Msgs, notes: list[str]) -> dict[str, Callable[[Any], Any]]:
    """stream -> message from one item's argument (built when written, so a long run is never all in memory
    as messages)."""
    noise = ((run.meta.get("noise") or {}).get("perception") or {})
    sigma_r, sigma_b = float(noise.get("sigma_range_m", 0.1)), float(noise.get("sigma_bearing_rad", 0.01))
    steer_t = np.array([t for t, _ in run.steer], dtype=np.int64)

    def latest_steer(t_us: int) -> float:
        k = int(np.searchsorted(steer_t, t_us, side="right")) - 1
        return run.steer[k][1] if k >= 0 else 0.0

    def cones_msg(frame: Any) -> Any:
        keep = [i for i, tag in enumerate(frame.tags) if tag in EUFS_CONE_FIELDS]
        cov = _cone_covariances(frame.xy_m[keep], sigma_r, sigma_b) if keep else np.zeros((0, 4))
        return msgs.cone_array(frame.stamp_us, "base_footprint",
                               [(frame.xy_m[i, 0], frame.xy_m[i, 1], frame.tags[i], cov[j])
                                for j, i in enumerate(keep)])

    dropped = sum(1 for f in run.cones for tag in f.tags if tag not in EUFS_CONE_FIELDS)
    if dropped:
        notes.append(f"{dropped} cones with a tag the node does not know left out (its replay drops them too)")
    tr = run.truth
    return {
        "yaw_rate": lambda s: msgs.imu(*s),
        "steer": lambda s: msgs.steering(*s),
        "wheel_speeds": lambda s: msgs.wheel_speeds(s[0], s[1], latest_steer(s[0])),
        "cones": cones_msg,
        "truth": lambda k: msgs.odometry(int(tr.t_us[k]), tr.x_m[k], tr.y_m[k], tr.yaw_rad[k], tr.v_mps[k], 0.0),
    }


def _input_streams(run: RunInputs) -> list[Iterator[Item]]:
    """Ranks put equal stamps in the simulator's can.log order (0x501, 0x523, 0x525), then cones, truth."""
    streams = [_sorted_stream("yaw_rate", 1, [(s[0], s) for s in run.yaw]),
               _sorted_stream("steer", 2, [(s[0], s) for s in run.steer]),
               _sorted_stream("wheel_speeds", 3, [(s[0], s) for s in run.wheel]),
               _sorted_stream("cones", 4, [(f.rx_us if f.rx_us is not None else f.stamp_us, f) for f in run.cones])]
    if run.truth is not None:
        streams.append(_sorted_stream("truth", 5, [(int(t), k) for k, t in enumerate(run.truth.t_us)]))
    return streams


def _csv_rows(path: Path, header: Sequence[str]) -> Iterator[tuple[int, list[str]]]:
    """(line number, cells) of a node output CSV whose first line is `header`, streamed (a long run's
    map_timeline.csv has a row per landmark per second); BagError names file:line."""
    try:
        with path.open() as f:
            first = f.readline()
            if first.strip().split(",")[:len(header)] != list(header):
                raise BagError(f"{path}:1: expected the header {','.join(header)}")
            for lineno, line in enumerate(f, start=2):
                cells = line.strip().split(",")
                if len(cells) < len(header):
                    raise BagError(f"{path}:{lineno}: expected {len(header)} columns, got {len(cells)}")
                yield lineno, cells
    except OSError as e:
        raise BagError(f"{path}: {e.strerror or e}") from None


def _num(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise BagError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise BagError(f"{where}: {text!r} is not finite")
    return v


Landmark = tuple[str, float, float, tuple[float, float, float, float]]  # tag, x, y, row-major covariance
_NO_COV = (0.0, 0.0, 0.0, 0.0)
_TIMELINE = ("t", "id", "tag", "x", "y")


def _final_map(node_out: Path) -> dict[int, Landmark]:
    final: dict[int, Landmark] = {}
    path = node_out / "map.csv"
    for lineno, c in _csv_rows(path, ("id", "tag", "x", "y", "cov_xx", "cov_xy", "cov_yy")):
        where = f"{path}:{lineno}"
        xx, xy, yy = (_num(v, where) for v in c[4:7])
        final[int(_num(c[0], where))] = (c[1], _num(c[2], where), _num(c[3], where), (xx, xy, xy, yy))
    return final


def _last_timeline_us(node_out: Path) -> int:
    path = node_out / "map_timeline.csv"
    last = 0
    if path.exists():
        for lineno, c in _csv_rows(path, _TIMELINE):
            last = max(last, parse_seconds_us(c[0], f"{path}:{lineno}"))
    return last


def _snapshots(node_out: Path, t_final_us: int) -> Iterator[tuple[int, dict[int, Landmark]]]:
    """The confirmed map over time, one snapshot at a time: map_timeline.csv's once-a-second snapshots (it
    records no covariance: zeros), then map.csv (with covariances) at t_final_us."""
    path = node_out / "map_timeline.csv"
    if path.exists():
        cur_t: int | None = None
        cur: dict[int, Landmark] = {}
        for lineno, c in _csv_rows(path, _TIMELINE):
            where = f"{path}:{lineno}"
            t_us = parse_seconds_us(c[0], where)
            if cur_t is not None and t_us != cur_t:
                if t_us < cur_t:
                    raise BagError(f"{where}: t goes backwards")
                yield cur_t, cur
                cur = {}
            cur_t = t_us
            cur[int(_num(c[1], where))] = (sys.intern(c[2]), _num(c[3], where), _num(c[4], where), _NO_COV)
        if cur_t is not None:
            yield cur_t, cur
    yield t_final_us, _final_map(node_out)


def _map_updates(prev: dict[int, Landmark], cur: dict[int, Landmark], tag_code: dict[str, int],
                 flags: dict[str, int]) -> list[tuple[int, float, float, int, int, tuple[float, ...]]]:
    """NEW / UPDATED / REMOVED between two snapshots, as the node's /slam/map_updates reports them."""
    rows: list[tuple[int, float, float, int, int, tuple[float, ...]]] = []
    for lid, (tag, x, y, cov) in sorted(cur.items()):
        if lid not in prev:
            rows.append((lid, x, y, tag_code.get(tag, 0), flags["NEW"], cov))
        elif prev[lid][:3] != (tag, x, y):
            rows.append((lid, x, y, tag_code.get(tag, 0), flags["UPDATED"], cov))
    for lid, (tag, x, y, cov) in sorted(prev.items()):
        if lid not in cur:
            rows.append((lid, x, y, tag_code.get(tag, 0), flags["REMOVED"], cov))
    return rows


def backend_modes(status_type: Any) -> dict[str, int]:
    """stats.json's back-end mode names ("MAPPING", ...) to Status' BACKEND_* values, read off the message
    type's constants (so a mode the IDL gains is exported, never folded into 0)."""
    return {n[len("BACKEND_"):]: int(getattr(status_type, n)) for n in dir(status_type) if n.startswith("BACKEND_")}


def _status_values(stats: dict[str, Any], mode_replay: int, backend_modes: dict[str, int]) -> dict[str, Any]:
    """coneslam_msgs/Status fields from the replay's stats.json (what the live node would have published
    last); fields a replay does not measure (loop slips, N_eff) stay 0. backend_modes: the back-end's mode
    names in stats.json ("MAPPING", ...) to Status' BACKEND_* values."""
    def g(*keys: str) -> Any:
        d: Any = stats
        for k in keys:
            d = d.get(k, {}) if isinstance(d, dict) else {}
        return d if isinstance(d, (int, float)) else 0

    def lat(k: str) -> int:
        return int(round(g("latency_us", k)))

    return {"mode": mode_replay, "algorithm": str(stats.get("algorithm", "")), "cones_in_map": g("map_landmarks"),
            "latency_count": g("latency_us", "count"), "latency_median_us": lat("median"),
            "latency_p99_us": lat("p99"), "latency_max_us": lat("max"), "can_frames": g("can", "frames"),
            "can_odom_samples": g("can", "samples"), "can_ignored_id": g("can", "ignored_id"),
            "can_rejected_length": g("can", "rejected_length"), "can_rejected_range": g("can", "rejected_range"),
            "can_rejected_unpack": g("can", "rejected_unpack"),
            "odom_rejected": g("counters", "odom_rejected_stale") + g("counters", "odom_rejected_input"),
            "cones_samples": g("replay", "cones_lines"), "cones_frames_accepted": g("counters", "frames_accepted"),
            "cones_rejected_malformed": g("replay", "cones_malformed"),
            "cones_rejected_core": g("counters", "frames_rejected_stale") + g("counters", "frames_rejected_future")
            + g("counters", "frames_rejected_no_odom"),
            "backend_mode": backend_modes.get(str(stats.get("backend", {}).get("mode", "MAPPING")), 0),
            **{k: g("backend", k) for k in ("closures_accepted", "closures_rejected", "closure_stamp_us",
                                            "closure_matches", "closure_shift_m", "closure_rot_rad", "closure_rms_m",
                                            "adoptions", "adopted_stamp_us")}}


def _known_cones(snap: dict[int, Landmark]) -> list[tuple[float, float, str, tuple[float, ...]]]:
    return [(x, y, tag, cov) for _, (tag, x, y, cov) in sorted(snap.items()) if tag in EUFS_CONE_FIELDS]


def _map_items(node_out: Path, t_final_us: int) -> Iterator[Item]:
    for seq, (t_us, snap) in enumerate(_snapshots(node_out, t_final_us)):
        yield (t_us * 1000, 7, seq, "map", (t_us, snap))


def _update_items(node_out: Path, t_final_us: int, msgs: _Msgs) -> Iterator[Item]:
    u = msgs.t["coneslam_msgs/msg/ConeUpdate"]
    tag_code = {"unknown": u.TAG_UNKNOWN, "blue": u.TAG_BLUE, "yellow": u.TAG_YELLOW, "orange": u.TAG_ORANGE,
                "big_orange": u.TAG_BIG_ORANGE}
    flags = {"NEW": u.NEW, "UPDATED": u.UPDATED, "REMOVED": u.REMOVED}
    prev: dict[int, Landmark] = {}
    for seq, (t_us, snap) in enumerate(_snapshots(node_out, t_final_us)):
        rows = _map_updates(prev, snap, tag_code, flags)
        if rows:
            yield (t_us * 1000, 8, seq, "map_updates", (t_us, rows))
        prev = snap


def _output_streams(node_out: Path, msgs: _Msgs, notes: list[str],
                    builders: dict[str, Callable[[Any], Any]]) -> list[Iterator[Item]]:
    """/slam/pose (poses.csv), /slam/map and /slam/map_updates (map_timeline.csv, map.csv), /slam/status
    (stats.json); adds their message builders to `builders`. Map snapshots are read while the bag is
    written (two at a time), so a long run's timeline is never all in memory."""
    path = node_out / "poses.csv"
    poses: list[tuple[int, float, float, float]] = []
    for n, c in _csv_rows(path, ("t", "x", "y", "yaw")):
        where = f"{path}:{n}"
        poses.append((parse_seconds_us(c[0], where), _num(c[1], where), _num(c[2], where), _num(c[3], where)))
    t_final = max(max((p[0] for p in poses), default=0), _last_timeline_us(node_out))
    _final_map(node_out)  # a broken map.csv fails here, before anything is written
    builders.update({"pose": lambda p: msgs.odometry(p[0], p[1], p[2], p[3], None, UNKNOWN_VAR),
                     "map": lambda a: msgs.cone_array(a[0], "map", _known_cones(a[1])),
                     "map_updates": lambda a: msgs.updates(*a), "status": lambda a: msgs.status(*a)})
    streams = [_sorted_stream("pose", 6, [(p[0], p) for p in poses]), _map_items(node_out, t_final),
               _update_items(node_out, t_final, msgs)]
    stats_path = node_out / "stats.json"
    if stats_path.exists():
        try:
            stats = json.loads(stats_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise BagError(f"{stats_path}: {e}") from None
        if not isinstance(stats, dict):
            raise BagError(f"{stats_path}: expected a JSON object")
        st = msgs.t["coneslam_msgs/msg/Status"]
        values = _status_values(stats, st.MODE_REPLAY, backend_modes(st))
        streams.append(_sorted_stream("status", 9, [(t_final, (t_final, values))]))
    else:
        notes.append(f"{stats_path} missing: no /slam/status")
    return streams


@dataclass
class ExportResult:
    bag: Path
    storage: str
    counts: dict[str, int]
    notes: list[str]
    elapsed_s: float = 0.0

    def report_text(self) -> str:
        lines = [f"export-bag -> {self.bag} ({self.storage})"]
        lines += [f"  {EXPORT_TOPICS[s][0]:<22} {EXPORT_TOPICS[s][1]:<45} {n}" for s, n in self.counts.items()]
        lines += [f"  note: {n}" for n in self.notes]
        lines.append(f"  {self.elapsed_s:.1f} s")
        return "\n".join(lines)


def _latched_qos() -> list[Any]:
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(sec=0, nsec=0)
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                QosLiveliness.AUTOMATIC, zero, False)]


def _start_items(run: RunInputs, msgs: _Msgs, notes: list[str]) -> list[Iterator[Item]]:
    """/ground_truth/track and /initialpose once, at the run's first stamp (before any data)."""
    firsts = [s[0][0] for s in (run.wheel, run.steer, run.yaw) if s] + [f.stamp_us for f in run.cones[:1]]
    t0 = min(firsts, default=0)
    if run.track is None:
        return []
    cones = [(float(x), float(y), tag, (0.0, 0.0, 0.0, 0.0))
             for (x, y), tag in zip(run.track.cones_xy_m, run.track.tags)]
    out = [_sorted_stream("track", 0, [(t0, msgs.cone_array(t0, "map", cones))])]
    if run.track.meta.get("car_start_inferred"):
        notes.append("track.csv has no car_start: no /initialpose (the replay starts at the origin)")
    else:
        out.append(_sorted_stream("start_pose", 0, [(t0, msgs.initial_pose(t0, *run.track.car_start))]))
    return out


def _write_bag(out_bag: Path, storage: str, store: Any, streams: list[Iterator[Item]],
               builders: dict[str, Callable[[Any], Any]], custom: dict[str, str]) -> dict[str, int]:
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    counts: dict[str, int] = {}
    with Writer(out_bag, version=8, storage_plugin=plugin) as writer:
        for key, value in custom.items():
            writer.set_custom_data(key, value)
        conns: dict[str, Any] = {}
        for t_ns, _rank, _seq, stream, arg in heapq.merge(*streams):
            if stream not in conns:
                topic, msgtype = EXPORT_TOPICS[stream]
                conns[stream] = writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=(
                    _latched_qos() if stream in _LATCHED else ()))
            msg = builders[stream](arg) if stream in builders else arg
            writer.write(conns[stream], t_ns, store.serialize_cdr(msg, EXPORT_TOPICS[stream][1]))
            counts[stream] = counts.get(stream, 0) + 1
    return {s: counts[s] for s in EXPORT_TOPICS if s in counts}


def export_bag(run_dir: Path, out_bag: Path, node_out: Path | None = None, storage: str = "mcap") -> ExportResult:
    """A run (and, with node_out, the node's outputs) as a rosbag2 of standard types; the run's meta.json
    rides along in metadata.yaml custom_data (coneslam.meta_json), for import-bag to restore."""
    t0 = time.perf_counter()
    if out_bag.exists():
        raise BagError(f"{out_bag}: exists (rosbag2 bags are written into a new directory)")
    if storage not in ("mcap", "sqlite3"):
        raise BagError(f"storage {storage!r} is not mcap or sqlite3")
    run = load_run_inputs(run_dir)
    notes: list[str] = []
    if run.unknown_can:
        notes.append(f"{run.unknown_can} CAN frames with ids the DBC mapping does not decode are not carried")
    store = make_typestore()
    msgs = _Msgs(store)
    streams = _start_items(run, msgs, notes) + _input_streams(run)
    builders = _input_builders(run, msgs, notes)
    if node_out is not None:
        if not (node_out / "poses.csv").exists() or not (node_out / "map.csv").exists():
            raise BagError(f"{node_out}: not a node output directory (poses.csv and map.csv are required)")
        streams += _output_streams(node_out, msgs, notes, builders)
    custom = {"coneslam.format": "coneslam-bag/1", "coneslam.meta_json": json.dumps(run.meta, sort_keys=True)}
    try:
        counts = _write_bag(out_bag, storage, store, streams, builders, custom)
    except BaseException:
        shutil.rmtree(out_bag, ignore_errors=True)
        raise
    return ExportResult(out_bag, storage, counts, notes, time.perf_counter() - t0)


# --- CLI -----------------------------------------------------------------------------------------------


def import_main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness import-bag",
                                 description="A rosbag2 (MCAP or sqlite3) to a run directory the node replays.")
    ap.add_argument("bag", type=Path, nargs="?", help="bag directory (metadata.yaml), or a .mcap / .db3 file")
    ap.add_argument("out_run", type=Path, nargs="?", help="run directory to write")
    ap.add_argument("--map-topics", type=Path, default=None, help="topic map (YAML); default: eufs_msgs topics")
    ap.add_argument("--print-default-map", action="store_true", help="print the default topic map and exit")
    ap.add_argument("--force", action="store_true", help="replace OUT_RUN when it exists")
    args = ap.parse_args(argv)
    if args.print_default_map:
        print(DEFAULT_MAPPING_YAML, end="")
        return 0
    if args.bag is None or args.out_run is None:
        ap.error("BAG and OUT_RUN are required")
    try:
        result = import_bag(args.bag, args.out_run, load_topic_map(args.map_topics), force=args.force)
    except BagError as e:
        print(f"import-bag: {e}", file=sys.stderr)
        return 2
    print(result.report_text())
    return 0


def export_main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness export-bag",
                                 description="A run directory (and the node's outputs) to a rosbag2 of standard "
                                             "types, for ros2 bag play.")
    ap.add_argument("run", type=Path, help="run directory (can.log, cones.jsonl, ...)")
    ap.add_argument("out_bag", type=Path, help="bag directory to create")
    ap.add_argument("--node-out", type=Path, default=None, help="the node's --out directory (poses.csv, map.csv, ...)")
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    args = ap.parse_args(argv)
    try:
        result = export_bag(args.run, args.out_bag, args.node_out, args.storage)
    except BagError as e:
        print(f"export-bag: {e}", file=sys.stderr)
        return 2
    print(result.report_text())
    return 0


def gen_msgs_main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.bags gen-msgs",
                                 description="Write ros2/coneslam_msgs/msg/*.msg from "
                                             "firmware/dds/idl/coneslam_msgs.idl.")
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 when a file differs")
    args = ap.parse_args(argv)
    try:
        texts = msg_texts_from_idl(CONESLAM_IDL.read_text())
    except (OSError, BagError) as e:
        print(f"gen-msgs: {e}", file=sys.stderr)
        return 2
    stale = [n for n, t in texts.items() if not (CONESLAM_MSG_DIR / f"{n}.msg").exists()
             or (CONESLAM_MSG_DIR / f"{n}.msg").read_text() != t]
    if args.check:
        print("\n".join(f"{CONESLAM_MSG_DIR / n}.msg differs from the IDL" for n in stale) or "up to date")
        return 1 if stale else 0
    CONESLAM_MSG_DIR.mkdir(parents=True, exist_ok=True)
    for name in stale:
        (CONESLAM_MSG_DIR / f"{name}.msg").write_text(texts[name])
        print(f"wrote {CONESLAM_MSG_DIR / name}.msg")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"import-bag": import_main, "export-bag": export_main, "gen-msgs": gen_msgs_main}
    if not argv or argv[0] not in commands:
        print(__doc__)
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
