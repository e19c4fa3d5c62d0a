"""CAN codec: SI samples <-> python-can frames, through cantools and the DBCs in firmware/can/.

The DBC is the single source of truth (docs/topics.md, "CAN"). Raw bus units (rpm, 0.1 deg, deg/s) never leave
this module: callers hand in and get back SI values (rad/s, rad, m/s²).

A physical value outside the signal's DBC range [minimum, maximum] is clipped to the range and counted
in `CanCodec.clip_counts` ("MESSAGE.SIGNAL" -> count); it is never wrapped. NaN or inf is a bug in the
caller and raises ValueError.

What 0x501 really is (checked against both DBCs): `AI2LOG_Dynamics2`, 6 bytes, little-endian int16s:
`Accel_longitudinal_mps2` and `Accel_lateral_mps2` (scale 0.00195313 m/s², ±64 m/s²) and
`Yaw_rate_degps` (scale 0.0078125 = 1/128 deg/s, ±256 deg/s). Both DBCs define it with the same layout;
the VCU DBC names the sender `PCAN` with a 10 ms cycle time, the PCAN-GPS DBC names the sender `AI` and
gives no cycle time. It is the FS-AI data-logger frame, not the PCAN-GPS module's raw gyro output (that
is `L3GD20_Rotation_A/B` 0x610/0x611, float32 deg/s, `Rotation_Z` = yaw rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import cantools.database

REPO_ROOT = Path(__file__).resolve().parent.parent
DBC_DIR = REPO_ROOT / "firmware" / "can"
VCU_DBC_PATH = DBC_DIR / "ADSDV_2021_VCU_AI_interface_v2.dbc"
IMU_DBC_PATH = DBC_DIR / "PCAN-GPS_for_ADS-DV.dbc"

RADPS_PER_RPM = 2.0 * math.pi / 60.0

_WHEEL_UNIT_TO_SI = {"rpm": RADPS_PER_RPM, "rad/s": 1.0}
_ANGLE_UNIT_TO_SI = {"deg": math.pi / 180.0, "rad": 1.0}
_RATE_UNIT_TO_SI = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
_ACCEL_UNIT_TO_SI = {"m/s^2": 1.0, "m/s2": 1.0}


class CanCodecError(ValueError):
    """A DBC that does not carry what the mapping names, or a value that cannot be encoded."""


@dataclass(frozen=True)
class CanMapping:
    """Which DBC messages and signals carry the odometry (a team with another car changes this)."""

    speeds_message: str = "VCU2AI_Speeds"
    speeds_signals: tuple[str, str, str, str] = ("FL_WHEEL_SPEED", "FR_WHEEL_SPEED", "RL_WHEEL_SPEED",
                                                 "RR_WHEEL_SPEED")
    steer_message: str = "VCU2AI_Steer"
    steer_angle_signal: str = "ANGLE"
    steer_angle_max_signal: str | None = "ANGLE_MAX"
    steer_angle_request_signal: str | None = "ANGLE_REQUEST"
    dynamics_message: str = "AI2LOG_Dynamics2"
    yaw_rate_signal: str = "Yaw_rate_degps"
    accel_long_signal: str | None = "Accel_longitudinal_mps2"
    accel_lat_signal: str | None = "Accel_lateral_mps2"


@dataclass(frozen=True)
class WheelSpeedsSample:
    stamp_us: int
    fl_radps: float
    fr_radps: float
    rl_radps: float
    rr_radps: float


@dataclass(frozen=True)
class SteerSample:
    stamp_us: int
    angle_rad: float
    angle_max_rad: float | None
    angle_request_rad: float | None


@dataclass(frozen=True)
class DynamicsSample:
    stamp_us: int
    yaw_rate_radps: float
    accel_long_mps2: float | None
    accel_lat_mps2: float | None


DecodedSample = WheelSpeedsSample | SteerSample | DynamicsSample


def stamp_us_to_s(stamp_us: int) -> float:
    return stamp_us / 1e6


def stamp_s_to_us(stamp_s: float) -> int:
    return int(round(stamp_s * 1e6))


def _unit_factor(table: dict[str, float], signal: cantools.database.can.Signal, message: str) -> float:
    unit = (signal.unit or "").strip()
    if unit not in table:
        raise CanCodecError(f"{message}.{signal.name}: unit {unit!r} not supported (expected one of {sorted(table)})")
    return table[unit]


def load_dbc(path: Path) -> cantools.database.can.Database:
    """A DBC file as a CAN database (cantools.database.load_file also reads diagnostics databases)."""
    db = cantools.database.load_file(str(path))
    if not isinstance(db, cantools.database.can.Database):
        raise CanCodecError(f"{path}: not a CAN database (DBC), got {type(db).__name__}")
    return db


@dataclass
class CanCodec:
    """Encode SI samples into `can.Message`s and decode them back, with cantools and the DBCs."""

    vcu_dbc_path: Path = VCU_DBC_PATH
    imu_dbc_path: Path | None = IMU_DBC_PATH
    mapping: CanMapping = field(default_factory=CanMapping)
    channel: str = "vcan0"
    clip_counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._vcu_db = load_dbc(self.vcu_dbc_path)
        self._imu_db = load_dbc(self.imu_dbc_path) if self.imu_dbc_path else None
        m = self.mapping
        self.speeds_msg = self._vcu_db.get_message_by_name(m.speeds_message)
        self.steer_msg = self._vcu_db.get_message_by_name(m.steer_message)
        # 0x501 is defined in both DBCs with the same layout; firmware/can/README.md lists both.
        dyn_db = self._imu_db if self._imu_db is not None else self._vcu_db
        try:
            self.dynamics_msg = dyn_db.get_message_by_name(m.dynamics_message)
        except KeyError:
            self.dynamics_msg = self._vcu_db.get_message_by_name(m.dynamics_message)
        self._wheel_factor = [_unit_factor(_WHEEL_UNIT_TO_SI, self.speeds_msg.get_signal_by_name(s), m.speeds_message)
                              for s in m.speeds_signals]
        self._angle_factor = _unit_factor(_ANGLE_UNIT_TO_SI, self.steer_msg.get_signal_by_name(m.steer_angle_signal),
                                          m.steer_message)
        self._rate_factor = _unit_factor(_RATE_UNIT_TO_SI, self.dynamics_msg.get_signal_by_name(m.yaw_rate_signal),
                                         m.dynamics_message)
        self._accel_factor = 1.0
        if m.accel_long_signal:
            self._accel_factor = _unit_factor(_ACCEL_UNIT_TO_SI,
                                              self.dynamics_msg.get_signal_by_name(m.accel_long_signal),
                                              m.dynamics_message)
        self._by_id = {self.speeds_msg.frame_id: self.speeds_msg, self.steer_msg.frame_id: self.steer_msg,
                       self.dynamics_msg.frame_id: self.dynamics_msg}

    # --- DBC facts -------------------------------------------------------------------------------------
    @property
    def speeds_id(self) -> int:
        return int(self.speeds_msg.frame_id)

    @property
    def steer_id(self) -> int:
        return int(self.steer_msg.frame_id)

    @property
    def dynamics_id(self) -> int:
        return int(self.dynamics_msg.frame_id)

    def cycle_time_s(self, message_name: str) -> float | None:
        """The DBC's GenMsgCycleTime for a message (looked up in the VCU DBC first), or None."""
        for db in (self._vcu_db, self._imu_db):
            if db is None:
                continue
            try:
                msg = db.get_message_by_name(message_name)
            except KeyError:
                continue
            if msg.cycle_time:
                return msg.cycle_time / 1000.0
        return None

    def signal_range_si(self, message_name: str, signal_name: str) -> tuple[float | None, float | None]:
        msg = self._by_name(message_name)
        sig = msg.get_signal_by_name(signal_name)
        factor = self._factor_for(msg, sig)
        lo = None if sig.minimum is None else float(sig.minimum) * factor
        hi = None if sig.maximum is None else float(sig.maximum) * factor
        return lo, hi

    def signal_scale_si(self, message_name: str, signal_name: str) -> float:
        msg = self._by_name(message_name)
        sig = msg.get_signal_by_name(signal_name)
        return float(sig.scale) * self._factor_for(msg, sig)

    def total_clipped(self) -> int:
        return sum(self.clip_counts.values())

    # --- encode ----------------------------------------------------------------------------------------
    def encode_speeds(self, stamp_us: int, fl_radps: float, fr_radps: float, rl_radps: float,
                      rr_radps: float) -> can.Message:
        values_si = (fl_radps, fr_radps, rl_radps, rr_radps)
        phys = {name: v / f for name, v, f in zip(self.mapping.speeds_signals, values_si, self._wheel_factor)}
        return self._encode(self.speeds_msg, stamp_us, phys)

    def encode_steer(self, stamp_us: int, angle_rad: float, angle_max_rad: float | None = None,
                     angle_request_rad: float | None = None) -> can.Message:
        m = self.mapping
        phys = {m.steer_angle_signal: angle_rad / self._angle_factor}
        if m.steer_angle_max_signal:
            if angle_max_rad is None:  # the DBC's own upper bound: the rack's mechanical limit
                hi = self.steer_msg.get_signal_by_name(m.steer_angle_max_signal).maximum
                phys[m.steer_angle_max_signal] = float(hi) if hi is not None else 0.0
            else:
                phys[m.steer_angle_max_signal] = angle_max_rad / self._angle_factor
        if m.steer_angle_request_signal:
            req = angle_rad if angle_request_rad is None else angle_request_rad
            phys[m.steer_angle_request_signal] = req / self._angle_factor
        return self._encode(self.steer_msg, stamp_us, phys)

    def encode_dynamics(self, stamp_us: int, yaw_rate_radps: float, accel_long_mps2: float = 0.0,
                        accel_lat_mps2: float = 0.0) -> can.Message:
        m = self.mapping
        phys = {m.yaw_rate_signal: yaw_rate_radps / self._rate_factor}
        if m.accel_long_signal:
            phys[m.accel_long_signal] = accel_long_mps2 / self._accel_factor
        if m.accel_lat_signal:
            phys[m.accel_lat_signal] = accel_lat_mps2 / self._accel_factor
        return self._encode(self.dynamics_msg, stamp_us, phys)

    def _encode(self, msg: cantools.database.can.Message, stamp_us: int, phys: dict[str, float]) -> can.Message:
        clipped: dict[str, float] = {}
        for sig in msg.signals:
            value = float(phys.get(sig.name, 0.0))
            if not math.isfinite(value):
                raise CanCodecError(f"{msg.name}.{sig.name}: cannot encode non-finite value {value!r}")
            lo, hi = sig.minimum, sig.maximum
            if lo is not None and value < lo:
                value = float(lo)
                self._count_clip(msg.name, sig.name)
            elif hi is not None and value > hi:
                value = float(hi)
                self._count_clip(msg.name, sig.name)
            clipped[sig.name] = value
        data = msg.encode(clipped, scaling=True, padding=False, strict=True)
        return can.Message(timestamp=stamp_us_to_s(stamp_us), arbitration_id=msg.frame_id, is_extended_id=False,
                           data=data, channel=self.channel, is_rx=True)

    def _count_clip(self, message: str, signal: str) -> None:
        key = f"{message}.{signal}"
        self.clip_counts[key] = self.clip_counts.get(key, 0) + 1

    # --- decode ----------------------------------------------------------------------------------------
    def decode(self, message: can.Message) -> DecodedSample | None:
        """SI sample of a frame this codec knows, or None for other ids (e.g. other traffic on the bus)."""
        if message.is_extended_id or message.is_error_frame or message.is_remote_frame:
            return None
        msg = self._by_id.get(message.arbitration_id)
        if msg is None:
            return None
        decoded = msg.decode(bytes(message.data), decode_choices=False, scaling=True)
        if not isinstance(decoded, dict):  # a container message: none in our DBCs
            return None

        def value(name: str) -> float:
            v = decoded[name]
            if not isinstance(v, (int, float)):  # decode_choices=False: numbers only
                raise TypeError(f"{msg.name}.{name}: decoded {v!r}, not a number")
            return float(v)
        stamp_us = stamp_s_to_us(message.timestamp)
        m = self.mapping
        if msg is self.speeds_msg:
            fl, fr, rl, rr = (value(s) * f for s, f in zip(m.speeds_signals, self._wheel_factor))
            return WheelSpeedsSample(stamp_us, fl, fr, rl, rr)
        if msg is self.steer_msg:
            angle_max = (value(m.steer_angle_max_signal) * self._angle_factor
                         if m.steer_angle_max_signal else None)
            angle_req = (value(m.steer_angle_request_signal) * self._angle_factor
                         if m.steer_angle_request_signal else None)
            return SteerSample(stamp_us, value(m.steer_angle_signal) * self._angle_factor, angle_max,
                               angle_req)
        accel_long = value(m.accel_long_signal) * self._accel_factor if m.accel_long_signal else None
        accel_lat = value(m.accel_lat_signal) * self._accel_factor if m.accel_lat_signal else None
        return DynamicsSample(stamp_us, value(m.yaw_rate_signal) * self._rate_factor, accel_long, accel_lat)

    # --- helpers ---------------------------------------------------------------------------------------
    def _by_name(self, name: str) -> cantools.database.can.Message:
        for msg in (self.speeds_msg, self.steer_msg, self.dynamics_msg):
            if msg.name == name:
                return msg
        raise KeyError(name)

    def _factor_for(self, msg: cantools.database.can.Message, sig: cantools.database.can.Signal) -> float:
        m = self.mapping
        if msg is self.speeds_msg:
            return self._wheel_factor[list(m.speeds_signals).index(sig.name)] if sig.name in m.speeds_signals else 1.0
        if msg is self.steer_msg:
            return self._angle_factor
        if sig.name == m.yaw_rate_signal:
            return self._rate_factor
        return self._accel_factor
