"""The View tab's data: a run directory and the node's outputs, as JSON for the page.

Everything is read and computed by harness.evaluate (its loaders, its `evaluate_run` with the thesis
columns and the oracle ratio, its tables), so the page shows the figures `python -m harness evaluate`
prints; the page only draws them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from harness import evaluate as ev

MAX_PATH_POINTS = 4000  # paths are thinned to this many points for the page (a 10 min run at 100 Hz is 60 000)
MAX_SNAPSHOTS = 400  # map_timeline.csv snapshots sent to the slider at most (evenly picked)


def _thin(n: int, limit: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int)) if n > limit else np.arange(n)


def _num(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def _cones(xy: np.ndarray, tags: list[str]) -> list[list[Any]]:
    return [[round(float(x), 4), round(float(y), 4), t] for (x, y), t in zip(xy, tags)]


def _path(series: ev.PoseSeries | None) -> list[list[float]]:
    if series is None or not len(series):
        return []
    idx = _thin(len(series), MAX_PATH_POINTS)
    return [[round(float(series.t_s[i]), 4), round(float(series.xy_m[i, 0]), 4), round(float(series.xy_m[i, 1]), 4)]
            for i in idx]


def _table(header_rows: tuple[list[str], list[list[str]]]) -> dict[str, Any]:
    header, rows = header_rows
    return {"header": header, "rows": rows}


def list_runs(root: Path) -> list[dict[str, Any]]:
    """Run directories (with meta.json) under root, and the node output directories beside them (with
    map.csv) that replayed them: <run>/slam_<algo>, <run>/../<algo> as the demo lays them out."""
    runs = []
    for meta in sorted(root.rglob("meta.json")):
        run = meta.parent
        outs = sorted({str(m.parent) for m in list(run.glob("*/map.csv")) + list(run.parent.glob("*/map.csv"))
                       if m.parent != run})
        runs.append({"run_dir": str(run), "outputs": outs})
        if len(runs) >= 500:
            break
    return runs


def view_data(run_dir: str | Path, out_dir: str | Path | None) -> dict[str, Any]:
    """Truth, the node's map and poses, pose error, latency histogram, the evaluator's tables and the map
    timeline of one run. out_dir None: the run alone (truth and track). Raises EvaluationError / RunError
    / OSError with a message naming the file."""
    run_dir = Path(run_dir)
    if not (run_dir / "track.csv").exists():
        raise ev.EvaluationError(f"{run_dir}: not a run directory (no track.csv)")
    track = ev.load_eufs_csv(run_dir / "track.csv")
    truth = ev.load_truth_csv(run_dir / "truth.csv") if (run_dir / "truth.csv").exists() else None
    meta: dict[str, Any] = {}
    if (run_dir / "meta.json").exists():
        meta = json.loads((run_dir / "meta.json").read_text())
    data: dict[str, Any] = {
        "run_dir": str(run_dir), "out_dir": str(out_dir) if out_dir else None,
        "track": {"name": track.name, "cones": _cones(track.cones_xy_m, track.tags),
                  "car_start": list(track.car_start)},
        "truth": _path(truth), "meta": {"seed": meta.get("seed"), "stats": meta.get("stats", {})},
    }
    if out_dir is None:
        return data
    out_dir = Path(out_dir)
    algorithm = None
    if (out_dir / "stats.json").exists():
        algorithm = ev.load_stats_json(out_dir / "stats.json").get("algorithm")
    rm = ev.evaluate_run(run_dir, out_dir, algorithm=algorithm if isinstance(algorithm, str) else None,
                         write_plots=False)
    est = ev.load_map_csv(out_dir / "map.csv")
    poses = ev.load_poses_csv(out_dir / "poses.csv") if (out_dir / "poses.csv").exists() else None
    data["map"] = _cones(est.xy_m, est.tags)
    data["poses"] = _path(poses)
    if rm.pose_series is not None and len(rm.pose_series.t_s):
        ps = rm.pose_series
        idx = _thin(len(ps.t_s), MAX_PATH_POINTS)
        data["pose_error"] = [[round(float(ps.t_s[i]), 4), _num(float(ps.position_error_m[i])),
                               _num(float(ps.yaw_error_rad[i]))] for i in idx]
    else:
        data["pose_error"] = []
    lat = rm.latency
    data["latency"] = {"available": lat.available, "count": lat.count, "median_us": lat.median_us,
                       "p99_us": lat.p99_us, "max_us": lat.max_us, "edges_us": lat.histogram_edges_us,
                       "counts": lat.histogram_counts}
    data["tables"] = {"summary": _table(ev.summary_table(rm)), "classes": _table(ev.class_table(rm)),
                      "oracle": _table(ev.oracle_table(rm))}
    data["report"] = ev.report_text(rm)
    data["summary"] = {k: _num(v) for k, v in rm.summary().items()}
    timeline_path = out_dir / "map_timeline.csv"
    if timeline_path.exists():
        snaps = ev.load_map_timeline_csv(timeline_path)
        data["timeline"] = [{"t_s": s.t_s, "cones": _cones(s.cones.xy_m, s.cones.tags)}
                            for s in (snaps[i] for i in _thin(len(snaps), MAX_SNAPSHOTS))]
    else:
        data["timeline"] = []
    return data
