"""Recorded runs (docs/formats.md, "Run directory"): write a simulated run directory, and read one back on the
harness side.

    python -m harness.record --track tracks/X.csv --seed N --out runs/X_sN [--perception-hz 15 ...]
    python -m harness.record --track tracks/X.csv --seed N --out runs/X_sN --randomise

Files: can.log (candump -L, python-can's CanutilsLogWriter; each line ends with python-can's " R"
receive flag), cones.jsonl (one frame a line, in delivery order, `t` = capture stamp), truth.csv,
track.csv (EUFS), meta.json, and cones_truth.jsonl: the simulator's ground-truth association, one line
per cones.jsonl line in the same order, `{"t": <the same t>, "truth": [i0, i1, ...]}` with the index
into track.csv's cones of each detection in that frame's "cones" order, -1 for a false positive (for
an oracle evaluator; the node never reads it: read it with `load_cones_truth`). Nothing time- or
machine-dependent is written, so the same track, config and seed give byte-identical files.

--randomise draws the car's physical errors from the seed (harness/car_errors.py: steering offset,
wheel radii, understeer, slip, gyro bias and walk, standstill, perception rate/FOV/range/latency;
explicit --perception-hz/--fov-deg/--range-max-m/--latency-s still win). meta.json's "vehicle" keeps
the NOMINAL geometry (the node's replay reads it over its config); the true values are only under
"calibration" (every run has one: for a plain run it is the config's own figures), with
"randomised": true/false.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import can
import numpy as np

from . import __version__
from . import track as track_module
from .can_codec import CanCodec, DynamicsSample, SteerSample, WheelSpeedsSample, stamp_s_to_us
from .car_errors import calibration_record
from .sim import SimConfig, SimResult, Truth, randomised_config, simulate
from .track import Track, load_eufs_csv, save_eufs_csv

CAN_LOG = "can.log"
CONES_JSONL = "cones.jsonl"
CONES_TRUTH_JSONL = "cones_truth.jsonl"
TRUTH_CSV = "truth.csv"
TRACK_CSV = "track.csv"
META_JSON = "meta.json"
FORMAT_VERSION = 1
RUN_FILES = (CAN_LOG, CONES_JSONL, TRUTH_CSV, TRACK_CSV, META_JSON, CONES_TRUTH_JSONL)


class RunError(ValueError):
    """A run directory that cannot be read; the message names the file and the line or key."""


# --- writing ---------------------------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def build_meta(result: SimResult, track_source: str | None = None) -> dict[str, Any]:
    cfg = result.config
    veh = cfg.vehicle
    codec = CanCodec(channel=cfg.can_channel)
    meta: dict[str, Any] = {
        "format": "coneslam-run",
        "format_version": FORMAT_VERSION,
        "harness_version": __version__,
        "generator": "harness.sim",
        "track": {
            "name": result.track.name,
            "source": track_source,
            "cones": len(result.track),
            "closed": result.closed,
            "laps": cfg.laps if result.closed else 1,
            "attribution": result.track.attribution,
        },
        "seed": cfg.seed,
        "start_time_s": cfg.start_time_s,
        "vehicle": {
            "wheel_radius_m": veh.wheel_radius_m,
            "wheelbase_m": veh.wheelbase_m,
            "track_width_m": veh.track_width_m,
            "max_steer_rad": veh.max_steer_rad,
            "driven_axles": veh.driven_axles,
            "base_frame": "base_footprint: centre of the rear axle, x forward, y left",
        },
        "can": {
            "channel": cfg.can_channel,
            "dbc": ["firmware/can/" + codec.vcu_dbc_path.name] + (
                ["firmware/can/" + codec.imu_dbc_path.name] if codec.imu_dbc_path else []),
            "messages": {
                "wheel_speeds": {"name": codec.speeds_msg.name, "id": codec.speeds_id,
                                 "enabled": cfg.sensors.wheel_speeds.enabled},
                "steer": {"name": codec.steer_msg.name, "id": codec.steer_id, "enabled": cfg.sensors.steer.enabled},
                "yaw_rate": {"name": codec.dynamics_msg.name, "id": codec.dynamics_id,
                             "enabled": cfg.sensors.yaw_rate.enabled},
            },
            "frames": len(result.can_frames),
            "clipped": dict(sorted(result.clip_counts.items())),
        },
        "cones": {"frames": len(result.cone_frames), "frame": "base_footprint"},
        "noise": _jsonable(cfg.sensors),
        "config": {k: v for k, v in _jsonable(cfg).items() if k != "car_errors"},  # true values: calibration
        "stats": _jsonable(result.stats),
        "randomised": result.car_errors is not None,
        "calibration": build_calibration(result),
    }
    return meta


def build_calibration(result: SimResult) -> dict[str, Any]:
    """meta.json's "calibration": the car's true values (car_errors.calibration_record), plus the gyro
    bias at the last sample when it random-walked. "noise" and "config" stay the nominal configuration."""
    true_car = result.true_car
    if true_car is None:
        return {}
    cal = calibration_record(true_car, result.config.vehicle.wheel_radius_m)
    yaw = result.yaw_rate
    if yaw is not None and len(yaw.bias_radps):
        cal["gyro_bias_end_radps"] = float(yaw.bias_radps[-1])
    return _jsonable(cal)


def write_can_log(frames: Sequence[can.Message], path: Path, channel: str = "vcan0") -> None:
    with can.CanutilsLogWriter(str(path), channel=channel) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def _fmt(v: float, digits: int) -> str:
    s = f"{v:.{digits}f}"
    return "0." + "0" * digits if s == "-0." + "0" * digits else s


def write_cones_jsonl(result: SimResult, path: Path, rx_stamps: bool = True) -> None:
    with path.open("w", newline="\n") as f:
        for frame in result.cone_frames:
            cones = ", ".join(f'{{"x": {_fmt(float(x), 4)}, "y": {_fmt(float(y), 4)}, "tag": "{tag}"}}'
                              for (x, y), tag in zip(frame.xy_m, frame.tags))
            rx = f', "t_rx": {frame.delivery_us / 1e6:.6f}' if rx_stamps else ""
            f.write(f'{{"t": {frame.stamp_us / 1e6:.6f}{rx}, "cones": [{cones}]}}\n')


def write_cones_truth_jsonl(result: SimResult, path: Path) -> None:
    """cones_truth.jsonl: per cone frame (cones.jsonl's order and `t`), each detection's index into the
    track's cones in the frame's detection order, -1 for a false positive. A separate file, so
    cones.jsonl stays what the node parses and what a real car's recorder writes."""
    with path.open("w", newline="\n") as f:
        for frame in result.cone_frames:
            indices = ", ".join(str(int(i)) for i in frame.truth_index)
            f.write(f'{{"t": {frame.stamp_us / 1e6:.6f}, "truth": [{indices}]}}\n')


def write_truth_csv(truth: Truth, path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(("t", "x", "y", "yaw", "v", "steer"))
        for k in range(len(truth.t_us)):
            w.writerow((f"{truth.t_us[k] / 1e6:.6f}", _fmt(truth.x_m[k], 6), _fmt(truth.y_m[k], 6),
                        _fmt(truth.yaw_rad[k], 6), _fmt(truth.v_mps[k], 6), _fmt(truth.steer_rad[k], 6)))


def write_run(result: SimResult, out_dir: str | Path, track_source: str | None = None,
              rx_stamps: bool = True) -> Path:
    """Write the run directory; returns its path. rx_stamps (the default) adds each frame's delivery time
    (`t_rx`) to cones.jsonl, so a replay consumes frames when the car would have received them (after
    the odometry of their latency), as the live node does (docs/formats.md)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_can_log(result.can_frames, out / CAN_LOG, result.config.can_channel)
    write_cones_jsonl(result, out / CONES_JSONL, rx_stamps)
    write_cones_truth_jsonl(result, out / CONES_TRUTH_JSONL)
    write_truth_csv(result.truth, out / TRUTH_CSV)
    save_eufs_csv(result.track, out / TRACK_CSV)
    meta = build_meta(result, track_source)
    (out / META_JSON).write_text(json.dumps(meta, indent=2) + "\n")
    return out


# --- reading ---------------------------------------------------------------------------------------------


@dataclass
class LoadedConeFrame:
    stamp_us: int
    xy_m: np.ndarray  # (K, 2) base_footprint
    tags: list[str]
    rx_us: int | None = None


@dataclass
class ConeTruthFrame:
    """One line of cones_truth.jsonl: the frame's capture stamp and each detection's track-cone index."""

    stamp_us: int
    truth_index: np.ndarray  # (K,) int64 into the track's cones, -1 for a false positive


@dataclass
class RecordedRun:
    """A run directory as the harness sees it: SI samples decoded from can.log with the DBCs."""

    path: Path
    meta: dict[str, Any]
    can_messages: list[can.Message]
    wheel_t_us: np.ndarray
    wheel_radps: np.ndarray  # (N, 4) FL, FR, RL, RR
    steer_t_us: np.ndarray
    steer_rad: np.ndarray
    yaw_t_us: np.ndarray
    yaw_rate_radps: np.ndarray
    cone_frames: list[LoadedConeFrame]
    truth: Truth | None
    track: Track | None
    unknown_can_frames: int = 0
    cones_truth: list[ConeTruthFrame] | None = None  # cones_truth.jsonl when the run has one (simulated)

    @property
    def vehicle(self) -> dict[str, Any]:
        return dict(self.meta.get("vehicle", {}))


def jsonl_objects(path: Path, error: type[ValueError] = RunError) -> list[tuple[int, dict[str, Any]]]:
    """(line number, object) for each non-blank line of a JSON-lines file (cones.jsonl, cones_truth.jsonl);
    a line that is not a JSON object raises ``error`` naming the file and line. The one reader of these
    files: the loaders below and the oracle's stricter ones (harness.oracle, with EvaluationError) parse
    the fields."""
    out = []
    with path.open() as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as e:
                raise error(f"{path}:{lineno}: not JSON: {e}") from None
            if not isinstance(obj, dict):
                raise error(f"{path}:{lineno}: expected a JSON object, got {type(obj).__name__}")
            out.append((lineno, obj))
    return out


def load_cones_jsonl(path: Path) -> list[LoadedConeFrame]:
    frames: list[LoadedConeFrame] = []
    for lineno, obj in jsonl_objects(path):
        try:
            t = float(obj["t"])
            cones = obj["cones"]
            xy = np.array([[float(c["x"]), float(c["y"])] for c in cones], dtype=float).reshape(-1, 2)
            tags = [str(c["tag"]) for c in cones]
            rx = stamp_s_to_us(float(obj["t_rx"])) if "t_rx" in obj else None
        except (ValueError, KeyError, TypeError) as e:
            raise RunError(f"{path}:{lineno}: bad cone frame: {e!r}") from None
        if not math.isfinite(t) or not np.all(np.isfinite(xy)):
            raise RunError(f"{path}:{lineno}: non-finite value")
        frames.append(LoadedConeFrame(stamp_s_to_us(t), xy, tags, rx))
    return frames


def load_cones_truth(path: str | Path) -> list[ConeTruthFrame]:
    """Read cones_truth.jsonl (one ConeTruthFrame a line, in cones.jsonl's order)."""
    path = Path(path)
    frames: list[ConeTruthFrame] = []
    for lineno, obj in jsonl_objects(path):
        try:
            t = float(obj["t"])
            truth = np.array([int(i) for i in obj["truth"]], dtype=np.int64)
        except (ValueError, KeyError, TypeError) as e:
            raise RunError(f"{path}:{lineno}: bad cone truth line: {e!r}") from None
        if not math.isfinite(t):
            raise RunError(f"{path}:{lineno}: non-finite value")
        frames.append(ConeTruthFrame(stamp_s_to_us(t), truth))
    return frames


def load_truth_csv(path: Path) -> Truth:
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != 6:
        raise RunError(f"{path}: expected columns t,x,y,yaw,v,steer")
    t_us = np.round(data[:, 0] * 1e6).astype(np.int64)
    return Truth(t_us, data[:, 1], data[:, 2], data[:, 3], data[:, 4], data[:, 5])


def load_run(run_dir: str | Path, codec: CanCodec | None = None) -> RecordedRun:
    run = Path(run_dir)
    meta_path = run / META_JSON
    meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if not isinstance(meta, dict):
        raise RunError(f"{meta_path}: expected a JSON object")
    codec = codec if codec is not None else CanCodec()
    messages = list(can.CanutilsLogReader(str(run / CAN_LOG)))
    wheel_t, wheel_v, steer_t, steer_v, yaw_t, yaw_v = [], [], [], [], [], []
    unknown = 0
    for msg in messages:
        sample = codec.decode(msg)
        if isinstance(sample, WheelSpeedsSample):
            wheel_t.append(sample.stamp_us)
            wheel_v.append((sample.fl_radps, sample.fr_radps, sample.rl_radps, sample.rr_radps))
        elif isinstance(sample, SteerSample):
            steer_t.append(sample.stamp_us)
            steer_v.append(sample.angle_rad)
        elif isinstance(sample, DynamicsSample):
            yaw_t.append(sample.stamp_us)
            yaw_v.append(sample.yaw_rate_radps)
        else:
            unknown += 1
    cones_path = run / CONES_JSONL
    frames = load_cones_jsonl(cones_path) if cones_path.exists() else []
    truth = load_truth_csv(run / TRUTH_CSV) if (run / TRUTH_CSV).exists() else None
    trk = load_eufs_csv(run / TRACK_CSV) if (run / TRACK_CSV).exists() else None
    cones_truth = load_cones_truth(run / CONES_TRUTH_JSONL) if (run / CONES_TRUTH_JSONL).exists() else None
    return RecordedRun(path=run, meta=meta, can_messages=messages,
                       wheel_t_us=np.asarray(wheel_t, dtype=np.int64),
                       wheel_radps=np.asarray(wheel_v, dtype=float).reshape(-1, 4),
                       steer_t_us=np.asarray(steer_t, dtype=np.int64), steer_rad=np.asarray(steer_v, dtype=float),
                       yaw_t_us=np.asarray(yaw_t, dtype=np.int64), yaw_rate_radps=np.asarray(yaw_v, dtype=float),
                       cone_frames=frames, truth=truth, track=trk, unknown_can_frames=unknown, cones_truth=cones_truth)


# --- CLI -------------------------------------------------------------------------------------------------


def load_track_file(path: Path) -> Track:
    """EUFS CSV, or (when harness.track offers it) the FSSIM YAML layout."""
    if path.suffix.lower() in (".yaml", ".yml"):
        for name in ("load_fssim_yaml", "load_fssim", "load_track"):
            loader = getattr(track_module, name, None)
            if loader is not None:
                return loader(path)
        raise SystemExit(f"{path}: harness.track has no FSSIM YAML loader yet")
    generic = getattr(track_module, "load_track", None)
    return generic(path) if generic is not None else load_eufs_csv(path)


def build_config(args: argparse.Namespace) -> SimConfig:
    cfg = SimConfig(seed=args.seed, laps=args.laps, speed_cap_mps=args.speed_cap_mps)
    p = cfg.sensors.perception
    if args.perception_hz is not None:
        p.rate_hz = args.perception_hz
    if args.fov_deg is not None:
        p.fov_rad = math.radians(args.fov_deg)
    if args.range_max_m is not None:
        p.range_max_m = args.range_max_m
    if args.sigma_range_m is not None:
        p.sigma_range_m = args.sigma_range_m
    if args.sigma_bearing_rad is not None:
        p.sigma_bearing_rad = args.sigma_bearing_rad
    if args.false_positives is not None:
        p.false_positives_per_frame = args.false_positives
    if args.latency_s is not None:
        p.latency_s = args.latency_s
    if args.no_yaw_rate:
        cfg.sensors.yaw_rate.enabled = False
    if args.start_time_s is not None:
        cfg.start_time_s = args.start_time_s
    return randomise_config(cfg, args) if getattr(args, "randomise", False) else cfg


def randomise_config(cfg: SimConfig, args: argparse.Namespace) -> SimConfig:
    """--randomise: draw the car for the seed (sim.randomised_config); perception figures given
    explicitly on the command line replace the drawn ones, so a sweep over one of them stays possible."""
    cfg = randomised_config(cfg.seed, cfg)
    assert cfg.car_errors is not None
    car = cfg.car_errors
    if args.perception_hz is not None:
        car = dataclasses.replace(car, perception_rate_hz=args.perception_hz)
    if args.fov_deg is not None:
        car = dataclasses.replace(car, perception_fov_rad=math.radians(args.fov_deg))
    if args.range_max_m is not None:
        car = dataclasses.replace(car, perception_range_max_m=args.range_max_m)
    if args.latency_s is not None:
        car = dataclasses.replace(car, perception_latency_s=args.latency_s)
    return dataclasses.replace(cfg, car_errors=car)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.record", description="Simulate a track and write a run dir.")
    ap.add_argument("--track", required=True, type=Path, help="EUFS track CSV (or FSSIM YAML)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, type=Path, help="run directory to write")
    ap.add_argument("--path", type=Path, default=None, help="driving line CSV (x,y) to use instead of the centre line")
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--speed-cap-mps", type=float, default=SimConfig.speed_cap_mps)
    ap.add_argument("--perception-hz", type=float, default=None)
    ap.add_argument("--fov-deg", type=float, default=None)
    ap.add_argument("--range-max-m", type=float, default=None)
    ap.add_argument("--sigma-range-m", type=float, default=None)
    ap.add_argument("--sigma-bearing-rad", type=float, default=None)
    ap.add_argument("--false-positives", type=float, default=None, help="Poisson mean per frame")
    ap.add_argument("--latency-s", type=float, default=None)
    ap.add_argument("--no-yaw-rate", action="store_true", help="leave 0x501 out of can.log")
    ap.add_argument("--start-time-s", type=float, default=None)
    ap.add_argument("--randomise", "--randomize", dest="randomise", action="store_true",
                    help="draw the car's physical errors (steering offset, wheel radii, understeer, slip, gyro bias, "
                         "standstill, perception rate/FOV/range/latency) from the seed; meta.json's calibration "
                         "records them")
    ap.add_argument("--no-rx-stamps", dest="rx_stamps", action="store_false",
                    help="leave out each cone frame's delivery time t_rx (replay then consumes frames at capture time)")
    args = ap.parse_args(argv)

    trk = load_track_file(args.track)
    path_xy = track_module.load_line_csv(args.path) if args.path is not None else None
    cfg = build_config(args)
    t_start = time.perf_counter()
    result = simulate(trk, cfg, np.random.default_rng(args.seed), path_xy_m=path_xy)
    out = write_run(result, args.out, track_source=str(args.track), rx_stamps=args.rx_stamps)
    elapsed = time.perf_counter() - t_start
    st = result.stats
    print(f"{out}: {st['distance_m']:.0f} m in {st['duration_s']:.1f} s simulated, {len(result.can_frames)} CAN "
          f"frames, {len(result.cone_frames)} cone frames; rms cross-track {st['rms_cte_m']:.3f} m; "
          f"clipped {sum(result.clip_counts.values())}; {elapsed:.2f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
