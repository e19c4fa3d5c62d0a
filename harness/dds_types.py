"""The node's DDS types for cyclonedds-python, mirroring firmware/dds/idl/*.idl field for field.

Type names follow rmw_cyclonedds (ROS 2 `pkg/msg/T` is DDS `pkg::msg::dds_::T_`), so a ROS 2 node, the
C node and these classes all match by name. Every struct is final (XCDR1), as ROS 2 and idlc's default.

`uint8` fields are declared `types.byte` here: idlc 0.10.2 describes IDL `uint8` as TK_BYTE in its
type information while cyclonedds-python's `types.uint8` is TK_UINT8, and the C library 0.10.2 was
seen to crash in type lookup on that mismatch (docs/platform.md). The C side is generated without
type information (`idlc -t`, firmware/dds/cs_dds.h explains), so matching is by name only either way; `byte`
keeps a type-information-carrying C peer (e.g. a C tool built with plain idlc) safe too. On the wire
`byte` and `uint8` are the same single octet.
"""

# No `from __future__ import annotations`: cyclonedds resolves the field annotations as objects.
from dataclasses import dataclass, field

import cyclonedds.idl.types as t
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final


def _zeros(n: int) -> list[float]:
    return [0.0] * n


# --- builtin_interfaces / std_msgs -----------------------------------------------------------------


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0

    @classmethod
    def from_us(cls, stamp_us: int) -> "Time":
        sec, us = divmod(int(stamp_us), 1_000_000)
        return cls(sec=sec, nanosec=us * 1000)

    def to_us(self) -> int:
        return int(self.sec) * 1_000_000 + int(self.nanosec) // 1000


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


# --- geometry_msgs / nav_msgs ----------------------------------------------------------------------


@final
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@final
@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: _zeros(36))


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@final
@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: _zeros(36))


@final
@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


# --- eufs_msgs ---------------------------------------------------------------------------------------


@final
@dataclass
class ConeWithCovariance(IdlStruct, typename="eufs_msgs::msg::dds_::ConeWithCovariance_"):
    point: Point = field(default_factory=Point)
    covariance: t.array[t.float64, 4] = field(default_factory=lambda: _zeros(4))


@final
@dataclass
class ConeArrayWithCovariance(IdlStruct, typename="eufs_msgs::msg::dds_::ConeArrayWithCovariance_"):
    header: Header = field(default_factory=Header)
    blue_cones: t.sequence[ConeWithCovariance] = field(default_factory=list)
    yellow_cones: t.sequence[ConeWithCovariance] = field(default_factory=list)
    orange_cones: t.sequence[ConeWithCovariance] = field(default_factory=list)
    big_orange_cones: t.sequence[ConeWithCovariance] = field(default_factory=list)
    unknown_color_cones: t.sequence[ConeWithCovariance] = field(default_factory=list)


# Track-file / cs_tag_t colour names -> ConeArrayWithCovariance field, in the message's field order.
CONE_FIELDS: dict[str, str] = {
    "blue": "blue_cones",
    "yellow": "yellow_cones",
    "orange": "orange_cones",
    "big_orange": "big_orange_cones",
    "unknown": "unknown_color_cones",
}


# --- coneslam_msgs -----------------------------------------------------------------------------------


class ConeUpdateConstants:
    """coneslam_msgs::msg::ConeUpdate_Constants (firmware/dds/idl/coneslam_msgs.idl)."""

    NEW = 0
    UPDATED = 1
    REMOVED = 2
    TAG_UNKNOWN = 0
    TAG_BLUE = 1
    TAG_YELLOW = 2
    TAG_ORANGE = 3
    TAG_BIG_ORANGE = 4


class StatusConstants:
    """coneslam_msgs::msg::Status_Constants (firmware/dds/idl/coneslam_msgs.idl)."""

    MODE_STARTING = 0
    MODE_MAPPING = 1
    MODE_LOCALISATION = 2
    MODE_REPLAY = 3
    MODE_RELOCALISATION = 4
    FAULT_CAN_SILENT = 1
    FAULT_PERCEPTION_SILENT = 2
    FAULT_CAN_REJECTS = 4
    FAULT_PERCEPTION_REJECTS = 8
    FAULT_LOOP_SLIP = 16
    FAULT_NUMERIC = 32
    FAULT_MAP_FULL = 64
    FAULT_LOW_NEFF = 128
    FAULT_DDS_WRITE = 256
    FAULT_CLOCK = 512
    FAULT_PERSIST = 1024
    FAULT_CAN_DOWN = 65536
    FAULT_WHEEL_SILENT = 131072
    FAULT_STEER_SILENT = 262144
    BACKEND_MAPPING = 0
    BACKEND_CLOSING = 1
    BACKEND_LOCALISING = 2
    BACKEND_RELOCALISING = 3


TAG_NAMES: dict[int, str] = {0: "unknown", 1: "blue", 2: "yellow", 3: "orange", 4: "big_orange"}


@final
@dataclass
class ConeUpdate(IdlStruct, typename="coneslam_msgs::msg::dds_::ConeUpdate_"):
    id: t.uint32 = 0
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    tag: t.byte = 0
    flag: t.byte = 0
    covariance: t.array[t.float64, 4] = field(default_factory=lambda: _zeros(4))


@final
@dataclass
class ConeUpdateArray(IdlStruct, typename="coneslam_msgs::msg::dds_::ConeUpdateArray_"):
    header: Header = field(default_factory=Header)
    updates: t.sequence[ConeUpdate] = field(default_factory=list)


@final
@dataclass
class Status(IdlStruct, typename="coneslam_msgs::msg::dds_::Status_"):
    header: Header = field(default_factory=Header)
    mode: t.byte = 0
    algorithm: str = ""
    lap: t.uint32 = 0
    cones_in_map: t.uint32 = 0
    effective_particles: t.float64 = 0.0
    latency_count: t.uint64 = 0
    latency_median_us: t.uint32 = 0
    latency_p99_us: t.uint32 = 0
    latency_max_us: t.uint32 = 0
    loop_slips: t.uint64 = 0
    loop_max_cycle_us: t.uint32 = 0
    can_frames: t.uint64 = 0
    can_odom_samples: t.uint64 = 0
    can_ignored_id: t.uint64 = 0
    can_rejected_length: t.uint64 = 0
    can_rejected_range: t.uint64 = 0
    can_rejected_unpack: t.uint64 = 0
    odom_rejected: t.uint64 = 0
    cones_samples: t.uint64 = 0
    cones_frames_accepted: t.uint64 = 0
    cones_rejected_malformed: t.uint64 = 0
    cones_rejected_nonfinite: t.uint64 = 0
    cones_rejected_range: t.uint64 = 0
    cones_rejected_capacity: t.uint64 = 0
    cones_rejected_frame_id: t.uint64 = 0
    cones_rejected_too_old: t.uint64 = 0
    cones_rejected_future: t.uint64 = 0
    cones_rejected_core: t.uint64 = 0
    faults: t.uint32 = 0
    backend_mode: t.byte = 0
    closures_accepted: t.uint32 = 0
    closures_rejected: t.uint32 = 0
    closure_stamp_us: t.int64 = 0
    closure_matches: t.uint32 = 0
    closure_shift_m: t.float64 = 0.0
    closure_rot_rad: t.float64 = 0.0
    closure_rms_m: t.float64 = 0.0
    adoptions: t.uint32 = 0
    adopted_stamp_us: t.int64 = 0


# DDS topic names (ROS 2 topic /x/y is DDS topic rt/x/y).
TOPIC_CONES = "rt/perception/cones"
TOPIC_MAP = "rt/slam/map"
TOPIC_MAP_UPDATES = "rt/slam/map_updates"
TOPIC_POSE = "rt/slam/pose"
TOPIC_STATUS = "rt/slam/status"
