"""The evaluator: a node's outputs against the simulator's truth (docs/evaluation.md: the thesis's metrics and ours).

A package by concern: ``inputs`` (the run's CSV files), ``stats`` (stats.json against the node's schema),
``geometry`` (angles, truth interpolation, the corridor's reference line), ``matching``, the metrics
(``cones``, ``poses``, ``live_map``), the references beside the raw score (``oracle_ref``, ``rigid``),
``run`` (:func:`evaluate`, :class:`RunMetrics`), ``report`` (tables) and ``cli`` (files in, files out, the
command line). Every name is re-exported here, so ``from harness.evaluate import X`` is the interface.

Inputs: the true track (cones and tags), the node's final map (``map.csv``), its poses (``poses.csv``),
its ``stats.json``, the simulator's ``truth.csv``, and optionally ``map_timeline.csv`` (map snapshots
over time, for the live-map metric).

Metric definitions (r = ``radius_m``, 0.5 m by default as in the thesis's results):

- **Matching.** An estimate may match a true cone when its tag equals the true cone's tag, or when its
  tag is ``unknown`` (then it may match a cone of any class), and the two are within r (d <= r).
  Matching is one-to-one and *greedy by distance*: all admissible pairs within r are taken in order of
  increasing distance (ties: lower true index, then lower estimate index), and a pair is kept when
  neither side is taken yet. So each true cone gets its nearest free estimate (thesis Fig 3.4 case B;
  case C: the nearest of several matches). Greedy differs from an optimal assignment only when one
  estimate is within r of two true cones, i.e. true cones closer than 2r (1 m for r = 0.5 m).
- **Cones detected** (thesis "Cones detected"): estimates in the final map carrying the class's tag,
  against the true count of the class.
- **In radius** (thesis "Cone in radius"): true cones of the class that got a match (by an estimate
  with the class's tag or an ``unknown`` one).
- **Missed**: true cones without a match (in radius + missed = true count). Thesis Fig 3.4 case A.
- **Off side** (thesis "Off side cones"): estimates without a match; split into *far* (not within r of
  any true cone they could match: case A, the estimate counts off side) and *extra* (within r of a true
  cone they could match, which took another, nearer estimate: case C). *Wrong tag* counts the far ones
  that are within r of a true cone of another class (a colour error, not a phantom).
- **Duplicated**: matched true cones with at least one more admissible estimate within r that stayed
  unmatched (case C, counted on the true side, apart from misses). An estimate matched to a
  neighbouring cone closer than 2r does not make a duplicate (EUFS's big orange cones stand 0.5 m apart).
- **MSE** of a class: the mean squared distance of its matched pairs, m^2; "Mean MSE (weighted)" weights
  the per-class MSEs by their number of matches, which is the MSE over all matched cones (see
  ``harness.thesis.MEAN_MSE_WEIGHTING_NOTE`` for how the thesis's own tables weight).
- **Corridor-weighted MSE**: for each true cone, u is the unit vector from it toward the nearest point
  of the track's centre line, taken normal to the line there (``harness.track.centre_line``: the
  track's driving line when it has one, else the line inferred from its boundaries; if that inference
  fails, toward the nearest midpoint between a boundary cone and the nearest cone of the other
  boundary). A matched estimate's error e splits into the inward part e.u and the along part
  e.u_perp; the cone's weighted squared error is ``w * max(e.u, 0)^2 + min(e.u, 0)^2 + (e.u_perp)^2``
  with w = ``corridor_weight`` (default 2): a cone placed into the corridor costs w times the same
  displacement away from it. Also reported: the mean inward error (bias; > 0 means the map narrows the
  track) and the largest inward error. Cones where u is undefined (no reference line) score their
  plain squared error.
- **Small orange cones** are their own class row, and the summary gives off-side with and without them
  (``all_except_orange``): the acceptance rule is zero off-side except the 1 m spaced small orange cones.
- **Pose**: truth is interpolated linearly at each pose stamp (yaw unwrapped, interpolated, rewrapped);
  stamps outside the truth's time span are not scored (counted). ``poses.csv``'s ``t`` is taken as
  seconds on the log's clock, like ``truth.csv`` (no stamp inside the truth's span is an error that
  says so). Position MSE is the mean squared Euclidean distance (the thesis's "MSE of car position"),
  RMSE its root; yaw error is wrapped to [-pi, pi) before squaring (179 deg vs -179 deg is 2 deg).
- **Live map** (needs ``map_timeline.csv``: rows ``t,id,tag,x,y``, all rows with one ``t`` form the map at
  that time, in seconds on the log's clock). At each snapshot the truth pose at t defines the *region*:
  true cones ahead of the car (|bearing from the rear axle| <= fov/2, default 110 deg as the perception
  model) within ``live_range_m`` (default 10 m, 5 m inside the perception's range, so a region cone has
  been in view for several frames). Coverage at t = matched true cones in the region / true cones in
  the region, matching the whole snapshot with the rule above. Reported: mean, median and min coverage
  over snapshots with a non-empty region, the fraction of such snapshots fully covered, the MSE of
  matched region cones pooled over snapshots, and per true cone the time to map (first snapshot it is
  matched minus first snapshot it is in the region). Without the file: reported as not available.
- **Latency**: ``count, median, p99, max`` (microseconds) from stats.json's ``latency_us`` section (the
  whole frame update) and its histogram; stats.json is read against the node's schema (``stats``: a
  missing or unknown section is an error), and all its other numeric entries are kept as counters.
- **Oracle** (``harness.oracle``; needs truth.csv and the run's cones.jsonl, uses cones_truth.jsonl when
  present): the map true poses and true association make of the same detections, one maximum-likelihood
  estimate per true cone seen at least ``oracle_min_obs`` times (the node's lm_confirm_obs), scored with
  the metrics above; the physical limit of the map. Reported beside the node's map, with the ratios
  node MSE / oracle MSE and node in-radius / oracle in-radius. Not available on real car logs (no truth).
- **After the best rigid fit** (``harness.rigid_fit``): the map moved by the rotation and translation that
  best lay it onto the true cones (ICP, shrinking gate), scored again; reported with the shift and the
  rotation, beside the raw score, which stays the bar.
"""

from __future__ import annotations

from harness.track import CONE_TAGS, Track, TrackError, load_eufs_csv

from .cli import PlotWriter, evaluate_run, main
from .cones import ClassMetrics, ConeEvaluation, evaluate_cones
from .geometry import corridor_inward_unit, corridor_reference, interpolate_truth, wrap_angle_rad
from .inputs import (
    ESTIMATE_TAGS,
    UNKNOWN_TAG,
    ConeMap,
    EvaluationError,
    MapSnapshot,
    PoseSeries,
    load_map_csv,
    load_map_timeline_csv,
    load_poses_csv,
    load_truth_csv,
)
from .live_map import LiveMapMetrics, LiveMapSeries, evaluate_live_map
from .matching import MATCHING_METHOD, Matching, match_cones
from .oracle_ref import evaluate_oracle_or_reason
from .poses import PoseErrorSeries, PoseMetrics, evaluate_poses
from .report import (
    CLASS_LABELS,
    ORACLE_ESTIMATOR_LABELS,
    ROW_ORDER,
    class_table,
    extra_table,
    markdown_table,
    oracle_fit_lines,
    oracle_table,
    report_markdown,
    report_text,
    summary_table,
    text_table,
)
from .rigid import RigidFitMetrics, evaluate_rigid_fit
from .run import EvalParams, RunMetrics, evaluate
from .stats import (
    OPTIONAL_SECTIONS,
    REQUIRED_SECTIONS,
    LatencyMetrics,
    check_stats_schema,
    load_stats_json,
    parse_stats,
)

__all__ = [
    "CLASS_LABELS", "CONE_TAGS", "ESTIMATE_TAGS", "MATCHING_METHOD", "ORACLE_ESTIMATOR_LABELS", "ROW_ORDER",
    "UNKNOWN_TAG", "OPTIONAL_SECTIONS", "REQUIRED_SECTIONS", "ClassMetrics", "ConeEvaluation", "ConeMap",
    "EvalParams", "EvaluationError", "LatencyMetrics", "LiveMapMetrics", "LiveMapSeries", "MapSnapshot", "Matching",
    "PlotWriter", "PoseErrorSeries", "PoseMetrics", "PoseSeries", "RigidFitMetrics", "RunMetrics", "Track",
    "TrackError", "check_stats_schema", "class_table", "corridor_inward_unit", "corridor_reference", "evaluate",
    "evaluate_cones", "evaluate_live_map", "evaluate_oracle_or_reason", "evaluate_poses", "evaluate_rigid_fit",
    "evaluate_run", "extra_table", "interpolate_truth", "load_eufs_csv", "load_map_csv", "load_map_timeline_csv",
    "load_poses_csv", "load_stats_json", "load_truth_csv", "main", "markdown_table", "match_cones",
    "oracle_fit_lines", "oracle_table", "parse_stats", "report_markdown", "report_text", "summary_table",
    "text_table", "wrap_angle_rad",
]
