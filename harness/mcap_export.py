"""A run directory and the node's outputs as an MCAP file for Foxglove.

    python -m harness export-mcap RUN_DIR [OUT.mcap] [--node-out DIR]

JSON-encoded messages under Foxglove's well-known schema names (schema encoding "jsonschema"), so Foxglove
draws them without a plugin:

| topic | schema | from |
|---|---|---|
| /track/cones | foxglove.SceneUpdate | track.csv: the true cones, once, frame "map" |
| /tf | foxglove.FrameTransform | truth.csv (map -> base_footprint_truth) and poses.csv (map -> base_footprint) |
| /truth/pose | foxglove.PoseInFrame | truth.csv, frame "map" |
| /detections | foxglove.SceneUpdate | cones.jsonl, in base_footprint_truth, at capture stamp (log time: delivery) |
| /slam/pose | foxglove.PoseInFrame | poses.csv |
| /slam/map | foxglove.SceneUpdate | map_timeline.csv's snapshots, then map.csv at the last pose |
| /slam/status | coneslam.Status | per pose: position and yaw error against truth, map size, fault bits |
| /slam/events | foxglove.Log | events.csv (mode changes, closures) |

Node outputs come from --node-out (default: the first of RUN/slam_fastslam2, RUN/slam_ekf, RUN/fastslam2,
RUN/ekf holding map.csv); without any, the file holds the run alone.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from harness import evaluate as ev
from harness import record
from harness.track import load_eufs_csv

CONE_RGBA = {"blue": (0.12, 0.37, 0.84, 1.0), "yellow": (0.9, 0.76, 0.0, 1.0), "orange": (1.0, 0.5, 0.05, 1.0),
             "big_orange": (0.85, 0.29, 0.0, 1.0), "unknown": (0.5, 0.5, 0.5, 1.0)}
CONE_SIZE_M = {"big_orange": (0.285, 0.285, 0.505)}  # FS rules' cone figures: base x base x height
SMALL_CONE_SIZE_M = (0.228, 0.228, 0.325)
NODE_OUT_CANDIDATES = ("slam_fastslam2", "slam_ekf", "fastslam2", "ekf")

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": {"type": "object", "properties": {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
        "translation": _VEC3, "rotation": _QUAT}},
    "foxglove.PoseInFrame": {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    "foxglove.SceneUpdate": {"type": "object", "properties": {
        "deletions": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": {"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}}}},
            "cylinders": {"type": "array", "items": {"type": "object", "properties": {
                "pose": _POSE, "size": _VEC3, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"},
                "color": _COLOR}}}}}}}},
    "foxglove.Log": {"type": "object", "properties": {
        "timestamp": _TIME, "level": {"type": "integer"}, "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer"}}},
    "coneslam.Status": {"type": "object", "properties": {
        "timestamp": _TIME, "position_error_m": {"type": ["number", "null"]},
        "yaw_error_deg": {"type": ["number", "null"]}, "map_cones": {"type": "integer"},
        "faults": {"type": "integer"}}},
}


class ExportError(ValueError):
    """A run that cannot be exported; the message names the file."""


def _time(t_us: int) -> dict[str, int]:
    return {"sec": int(t_us // 1_000_000), "nsec": int(t_us % 1_000_000) * 1000}


def _quat(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def _pose(x: float, y: float, yaw: float) -> dict[str, Any]:
    return {"position": {"x": float(x), "y": float(y), "z": 0.0}, "orientation": _quat(float(yaw))}


def scene_update(t_us: int, frame_id: str, entity_id: str, xy: np.ndarray, tags: list[str],
                 lifetime_us: int = 0) -> dict[str, Any]:
    """One entity of cones (cylinders tapered to a point, coloured by tag) replacing the last of its id."""
    cylinders = []
    for (x, y), tag in zip(np.asarray(xy, dtype=float).reshape(-1, 2), tags):
        sx, sy, sz = CONE_SIZE_M.get(tag, SMALL_CONE_SIZE_M)
        r, g, b, a = CONE_RGBA.get(tag, CONE_RGBA["unknown"])
        cylinders.append({"pose": {"position": {"x": float(x), "y": float(y), "z": sz / 2},
                                   "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                          "size": {"x": sx, "y": sy, "z": sz}, "bottom_scale": 1.0, "top_scale": 0.15,
                          "color": {"r": r, "g": g, "b": b, "a": a}})
    return {"deletions": [], "entities": [{"timestamp": _time(t_us), "frame_id": frame_id, "id": entity_id,
                                           "lifetime": _time(lifetime_us), "frame_locked": False,
                                           "metadata": [{"key": "cones", "value": str(len(cylinders))}],
                                           "cylinders": cylinders}]}


def find_node_out(run_dir: Path) -> Path | None:
    for name in NODE_OUT_CANDIDATES:
        if (run_dir / name / "map.csv").exists():
            return run_dir / name
    return None


def _read_faults(path: Path) -> tuple[np.ndarray, np.ndarray]:
    t, bits = [], []
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            try:
                t.append(int(round(float(row["t"]) * 1e6)))
                bits.append(int(row["faults"], 0))
            except (KeyError, TypeError, ValueError) as e:
                raise ExportError(f"{path}: bad row {row!r}: {e}") from None
    return np.asarray(t, dtype=np.int64), np.asarray(bits, dtype=np.int64)


def messages(run_dir: Path, node_out: Path | None) -> Iterable[tuple[str, int, int, dict[str, Any]]]:
    """(topic, log_time_us, publish_time_us, message) of everything the file holds, unsorted."""
    track_path = run_dir / "track.csv"
    if not track_path.exists():
        raise ExportError(f"{run_dir}: not a run directory (no track.csv)")
    track = load_eufs_csv(track_path)
    truth = record.load_truth_csv(run_dir / "truth.csv")
    frames = record.load_cones_jsonl(run_dir / "cones.jsonl") if (run_dir / "cones.jsonl").exists() else []
    t0 = int(truth.t_us[0]) if len(truth.t_us) else 0
    yield "/track/cones", t0, t0, scene_update(t0, "map", "track", track.cones_xy_m, track.tags)
    for k in range(len(truth.t_us)):
        t = int(truth.t_us[k])
        x, y, yaw = float(truth.x_m[k]), float(truth.y_m[k]), float(truth.yaw_rad[k])
        yield "/truth/pose", t, t, {"timestamp": _time(t), "frame_id": "map", "pose": _pose(x, y, yaw)}
        yield "/tf", t, t, {"timestamp": _time(t), "parent_frame_id": "map", "child_frame_id": "base_footprint_truth",
                            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _quat(yaw)}
    for fr in frames:
        rx = fr.rx_us if fr.rx_us is not None else fr.stamp_us
        yield "/detections", rx, fr.stamp_us, scene_update(fr.stamp_us, "base_footprint_truth", "detections",
                                                           fr.xy_m, fr.tags)
    if node_out is None:
        return
    poses = ev.load_poses_csv(node_out / "poses.csv")
    pose_t_us = np.round(poses.t_s * 1e6).astype(np.int64)
    ev_truth = ev.load_truth_csv(run_dir / "truth.csv")
    _, err = ev.evaluate_poses(poses, ev_truth)
    timeline = (ev.load_map_timeline_csv(node_out / "map_timeline.csv")
                if (node_out / "map_timeline.csv").exists() else [])
    snap_t_us = np.asarray([int(round(s.t_s * 1e6)) for s in timeline], dtype=np.int64)
    fault_t, fault_bits = (_read_faults(node_out / "faults.csv") if (node_out / "faults.csv").exists()
                           else (np.zeros(0, np.int64), np.zeros(0, np.int64)))
    for k in range(len(poses)):
        t = int(pose_t_us[k])
        x, y, yaw = float(poses.xy_m[k, 0]), float(poses.xy_m[k, 1]), float(poses.yaw_rad[k])
        yield "/slam/pose", t, t, {"timestamp": _time(t), "frame_id": "map", "pose": _pose(x, y, yaw)}
        yield "/tf", t, t, {"timestamp": _time(t), "parent_frame_id": "map", "child_frame_id": "base_footprint",
                            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _quat(yaw)}
        i_snap = int(np.searchsorted(snap_t_us, t, side="right")) - 1
        i_fault = int(np.searchsorted(fault_t, t, side="right")) - 1
        pe = float(err.position_error_m[k]) if k < len(err.position_error_m) else math.nan
        ye = float(err.yaw_error_rad[k]) if k < len(err.yaw_error_rad) else math.nan
        yield "/slam/status", t, t, {
            "timestamp": _time(t), "position_error_m": pe if math.isfinite(pe) else None,
            "yaw_error_deg": math.degrees(ye) if math.isfinite(ye) else None,
            "map_cones": len(timeline[i_snap].cones) if i_snap >= 0 else 0,
            "faults": int(fault_bits[i_fault]) if i_fault >= 0 else 0}
    for s, t in zip(timeline, snap_t_us):
        yield "/slam/map", int(t), int(t), scene_update(int(t), "map", "slam_map", s.cones.xy_m, s.cones.tags)
    final = ev.load_map_csv(node_out / "map.csv")
    t_end = int(pose_t_us[-1]) if len(pose_t_us) else t0
    yield "/slam/map", t_end, t_end, scene_update(t_end, "map", "slam_map", final.xy_m, final.tags)
    if (node_out / "events.csv").exists():
        with (node_out / "events.csv").open(newline="") as f:
            for row in csv.DictReader(f):
                try:
                    t = int(row["stamp_us"])
                except (KeyError, TypeError, ValueError):
                    raise ExportError(f"{node_out / 'events.csv'}: bad row {row!r}") from None
                yield "/slam/events", t, t, {"timestamp": _time(t), "level": 2,
                                             "message": f"{row.get('event', '')}: {row.get('detail', '')}",
                                             "name": "coneslam-node", "file": "events.csv", "line": 0}


def export_mcap(run_dir: str | Path, out_path: str | Path, node_out: str | Path | None = None) -> dict[str, int]:
    """Write the MCAP file; returns the message count per topic."""
    from mcap.writer import CompressionType, Writer

    run_dir = Path(run_dir)
    node_dir = Path(node_out) if node_out is not None else find_node_out(run_dir)
    if node_dir is not None and not (node_dir / "poses.csv").exists():
        raise ExportError(f"{node_dir}: no poses.csv (not the node's output directory)")
    items = sorted(messages(run_dir, node_dir), key=lambda m: (m[1], m[0]))
    counts: dict[str, int] = {}
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    topic_schema = {"/track/cones": "foxglove.SceneUpdate", "/detections": "foxglove.SceneUpdate",
                    "/slam/map": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform",
                    "/truth/pose": "foxglove.PoseInFrame", "/slam/pose": "foxglove.PoseInFrame",
                    "/slam/status": "coneslam.Status", "/slam/events": "foxglove.Log"}
    with out_path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="coneslam harness")
        schema_ids = {name: writer.register_schema(name, "jsonschema", json.dumps(s).encode())
                      for name, s in SCHEMAS.items()}
        channels: dict[str, int] = {}
        for topic, log_us, pub_us, msg in items:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "json", schema_ids[topic_schema[topic]])
            writer.add_message(channels[topic], log_time=log_us * 1000, data=json.dumps(msg).encode(),
                               publish_time=pub_us * 1000, sequence=counts.get(topic, 0))
            counts[topic] = counts.get(topic, 0) + 1
        writer.finish()  # type: ignore[no-untyped-call]  # mcap 1.6's Writer.finish has no annotations
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness export-mcap", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("out", type=Path, nargs="?", default=None, help="default RUN_DIR/run.mcap")
    ap.add_argument("--node-out", type=Path, default=None,
                    help="the node's output directory (default: found beside the run)")
    args = ap.parse_args(argv)
    out = args.out if args.out is not None else args.run_dir / "run.mcap"
    try:
        counts = export_mcap(args.run_dir, out, args.node_out)
    except (ExportError, record.RunError, ev.EvaluationError, OSError, ValueError) as e:
        print(f"export-mcap: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0
