"""Evaluating a run directory: read its files, write metrics.json and metrics.md; the command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from harness.track import Track, load_eufs_csv

from .inputs import (
    ConeMap,
    EvaluationError,
    PoseSeries,
    load_map_csv,
    load_map_timeline_csv,
    load_poses_csv,
    load_truth_csv,
)
from .report import report_markdown, report_text
from .run import EvalParams, RunMetrics, evaluate
from .stats import load_stats_json

if TYPE_CHECKING:
    from harness.oracle import OracleInputs


def _track_name_from_meta(run_dir: Path, default: str) -> str:
    meta_path = run_dir / "meta.json"
    if not meta_path.exists():
        return default
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise EvaluationError(f"{meta_path}: not JSON: {e}") from None
    track = meta.get("track") if isinstance(meta, dict) else None
    if isinstance(track, dict):
        track = track.get("name")
    if isinstance(track, str) and track:
        return Path(track).stem
    return default


def _load_oracle_inputs(run_dir: Path, track: Track, own_track: bool) -> tuple[OracleInputs | None, str]:
    """RUN_DIR's detections for the oracle; cones_truth.jsonl's indices only refer to RUN_DIR/track.csv."""
    from harness import oracle  # it builds on this package's loaders and metrics

    inputs, reason = oracle.load_oracle_inputs(run_dir, len(track))
    if inputs is not None and not own_track:
        inputs.association = None  # indices into another track: associate by distance instead
    return inputs, reason


PlotWriter = Callable[["RunMetrics", Track, ConeMap, "PoseSeries | None", "PoseSeries | None", Path], list[str]]
"""Draws a run's pictures into a directory and returns their paths: harness.plots.plot_run. The metrics do
not import the pictures; harness.plots.evaluate_run passes its plot_run here."""


def evaluate_run(run_dir: str | Path, out_dir: str | Path, track_path: str | Path | None = None,
                 params: EvalParams | None = None, algorithm: str | None = None,
                 write_plots: bool = False, plot_writer: PlotWriter | None = None) -> RunMetrics:
    """Evaluate OUT_DIR's node outputs against RUN_DIR's truth; write metrics.json and metrics.md, and the
    pictures `plot_writer` draws when write_plots (harness.plots.evaluate_run: the same with its plots)."""
    if write_plots and plot_writer is None:
        raise ValueError("write_plots needs a plot_writer: call harness.plots.evaluate_run for the pictures")
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    track_file = Path(track_path) if track_path is not None else run_dir / "track.csv"
    if not track_file.exists():
        raise EvaluationError(f"{track_file}: no track (pass --track FILE)")
    track = load_eufs_csv(track_file)
    name = _track_name_from_meta(run_dir, track.name) if track_path is None else track.name
    map_path = out_dir / "map.csv"
    if not map_path.exists():
        raise EvaluationError(f"{map_path}: the node's map is missing")
    est = load_map_csv(map_path)
    poses = load_poses_csv(out_dir / "poses.csv") if (out_dir / "poses.csv").exists() else None
    truth = load_truth_csv(run_dir / "truth.csv") if (run_dir / "truth.csv").exists() else None
    stats = load_stats_json(out_dir / "stats.json") if (out_dir / "stats.json").exists() else None
    tl_path = out_dir / "map_timeline.csv"
    timeline = load_map_timeline_csv(tl_path) if tl_path.exists() else None
    oracle_inputs, oracle_reason = _load_oracle_inputs(run_dir, track, own_track=track_path is None)
    rm = evaluate(track, est, poses, truth, stats, timeline, params, algorithm, track_name=name,
                  oracle_inputs=oracle_inputs, oracle_reason=oracle_reason)
    plot_files: list[str] = []
    if write_plots and plot_writer is not None:
        plot_files = plot_writer(rm, track, est, truth, poses, out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(rm.to_dict(), indent=2) + "\n")
    (out_dir / "metrics.md").write_text(report_markdown(rm, plot_files))
    return rm


def main(argv: list[str] | None = None, plot_writer: PlotWriter | None = None) -> int:
    """The CLI: metrics and, unless --no-plots, the pictures from `plot_writer` (default harness.plots.plot_run).
    The CLI is the one place where the two meet, so it alone reaches for harness.plots, at run time; the
    rest of this module (what the studio and the suites use) never imports it."""
    from harness import evaluate as package  # its docstring's first line is the evaluator's one-line summary

    summary = (package.__doc__ or "").split("\n")[0]
    ap = argparse.ArgumentParser(prog="python -m harness.evaluate", description=summary)
    ap.add_argument("run_dir", type=Path, help="recorded run: truth.csv, track.csv, meta.json")
    ap.add_argument("out_dir", type=Path, help="node outputs: map.csv, poses.csv, stats.json; results go here")
    ap.add_argument("--track", type=Path, default=None, help="track file (default RUN_DIR/track.csv)")
    ap.add_argument("--radius", type=float, default=0.5, help="match radius in metres (default 0.5)")
    ap.add_argument("--algorithm", default=None, help="algorithm name (fastslam2, ekf) for the thesis row")
    ap.add_argument("--corridor-weight", type=float, default=2.0, help="weight of error toward the corridor")
    ap.add_argument("--live-range", type=float, default=10.0, help="live-map region range in metres")
    ap.add_argument("--live-fov", type=float, default=110.0, help="live-map region field of view in degrees")
    ap.add_argument("--oracle-min-obs", type=int, default=3,
                    help="oracle map: cones seen at least this often (default 3, the node's lm_confirm_obs)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    args = ap.parse_args(argv)
    params = EvalParams(radius_m=args.radius, corridor_weight=args.corridor_weight,
                        live_range_m=args.live_range, live_fov_deg=args.live_fov,
                        oracle_min_obs=args.oracle_min_obs)
    plots_on = not args.no_plots
    if plots_on and plot_writer is None:
        from harness.plots import plot_run as plot_writer  # matplotlib only when plotting
    try:
        rm = evaluate_run(args.run_dir, args.out_dir, args.track, params, args.algorithm, plots_on, plot_writer)
    except (EvaluationError, OSError) as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 2
    print(report_text(rm))
    print(f"\nwrote {args.out_dir / 'metrics.json'}, {args.out_dir / 'metrics.md'}")
    return 0
