"""One run's metrics from loaded inputs: :func:`evaluate` and the record it returns."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from harness.thesis import KNOWN_TABLE_5_11_TYPOS, MEAN_MSE_WEIGHTING_NOTE, ThesisResult, thesis_result
from harness.track import Track

from .cones import ClassMetrics, ConeEvaluation, evaluate_cones
from .geometry import corridor_inward_unit
from .inputs import ConeMap, MapSnapshot, PoseSeries
from .live_map import LiveMapMetrics, LiveMapSeries, evaluate_live_map
from .matching import MATCHING_METHOD
from .oracle_ref import evaluate_oracle_or_reason, oracle_notes
from .poses import PoseErrorSeries, PoseMetrics, evaluate_poses
from .rigid import RigidFitMetrics, evaluate_rigid_fit
from .stats import LatencyMetrics, parse_stats

if TYPE_CHECKING:
    from harness.oracle import OracleInputs, OracleMetrics


def _clean(v: Any) -> Any:
    """JSON-ready: numpy scalars to Python, nan/inf to None, tuples to lists."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    return v


@dataclass
class EvalParams:
    radius_m: float = 0.5  # the thesis's result radius
    corridor_weight: float = 2.0  # factor on squared error toward the corridor
    # Live-map region: the perception's field of view (harness.sensors: 110 deg) out to 10 m, 5 m inside
    # its 15 m range, so a cone in the region has been in view for several frames before it counts.
    live_range_m: float = 10.0
    live_fov_deg: float = 110.0
    # The oracle map keeps cones seen this often: the node's lm_confirm_obs (config/coneslam.ini).
    oracle_min_obs: int = 3


@dataclass
class RunMetrics:
    track: str
    algorithm: str | None
    params: EvalParams
    matching: str
    corridor_reference: str | None
    classes: dict[str, ClassMetrics]
    overall: ClassMetrics
    overall_except_orange: ClassMetrics
    pose: PoseMetrics | None
    live_map: LiveMapMetrics
    latency: LatencyMetrics
    counters: dict[str, float]
    stats_other: dict[str, Any]
    thesis: ThesisResult | None
    notes: list[str]
    oracle: OracleMetrics | None = None  # always set by evaluate(); available False says why not
    rigid_fit: RigidFitMetrics | None = None
    # For the plots, not serialised:
    cones: ConeEvaluation | None = field(default=None, repr=False)
    pose_series: PoseErrorSeries | None = field(default=None, repr=False)
    live_series: LiveMapSeries | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """Everything but the per-cone arrays, JSON-ready (nan becomes null)."""
        def opt(v: Any) -> Any:
            return asdict(v) if v is not None else None
        record: dict[str, Any] = _clean({
            "track": self.track, "algorithm": self.algorithm, "params": asdict(self.params),
            "matching": self.matching, "corridor_reference": self.corridor_reference,
            "summary": self.summary(),
            "classes": {k: asdict(v) for k, v in self.classes.items()},
            "overall": asdict(self.overall), "overall_except_orange": asdict(self.overall_except_orange),
            "pose": opt(self.pose), "live_map": asdict(self.live_map), "latency": asdict(self.latency),
            "counters": self.counters, "stats_other": self.stats_other, "thesis": opt(self.thesis),
            "oracle": opt(self.oracle), "rigid_fit": opt(self.rigid_fit),
            "notes": self.notes,
        })
        return record

    def summary(self) -> dict[str, Any]:
        """The Table 5.11 figures plus ours, flat (what the suite aggregates)."""
        o, x, orange = self.overall, self.overall_except_orange, self.classes["orange"]
        nan = math.nan
        p = self.pose
        return {
            "n_detected": o.n_estimated, "n_true": o.n_true, "n_in_radius": o.n_in_radius,
            "n_off_side": o.n_off_side, "mean_mse_m2": o.mse_m2,
            "n_off_side_except_orange": x.n_off_side, "n_off_side_orange": orange.n_off_side,
            "n_missed": o.n_missed, "n_duplicated": o.n_duplicated, "n_wrong_tag": o.n_wrong_tag,
            "corridor_weighted_mse_m2": o.corridor_weighted_mse_m2,
            "mean_inward_error_m": o.mean_inward_error_m, "max_inward_error_m": o.max_inward_error_m,
            "pose_mse_m2": p.position_mse_m2 if p else nan, "pose_rmse_m": p.position_rmse_m if p else nan,
            "pose_max_error_m": p.position_max_error_m if p else nan,
            "yaw_rmse_deg": p.yaw_rmse_deg if p else nan,
            "live_mean_coverage": self.live_map.mean_coverage,
            "latency_median_us": self.latency.median_us if self.latency.median_us is not None else nan,
            "latency_p99_us": self.latency.p99_us if self.latency.p99_us is not None else nan,
            "latency_max_us": self.latency.max_us if self.latency.max_us is not None else nan,
            **self._oracle_fit_summary(),
        }

    def _oracle_fit_summary(self) -> dict[str, Any]:
        """The oracle's and the rigid fit's flat figures (nan when not available)."""
        nan = math.nan
        orc = self.oracle if self.oracle is not None and self.oracle.available else None
        fit = self.rigid_fit if self.rigid_fit is not None and self.rigid_fit.fitted else None
        return {
            "n_cones_oracle": orc.n_cones if orc else nan, "n_in_radius_oracle": orc.n_in_radius if orc else nan,
            "mean_mse_m2_oracle": orc.mse_m2 if orc else nan,
            "in_radius_ratio_node_oracle": orc.node_over_oracle_in_radius if orc else nan,
            "mse_ratio_node_oracle": orc.node_over_oracle_mse if orc else nan,
            "n_in_radius_fit": fit.n_in_radius if fit else nan, "mean_mse_m2_fit": fit.mse_m2 if fit else nan,
            "fit_shift_m": fit.shift_norm_m if fit else nan, "fit_rotation_deg": fit.rotation_deg if fit else nan,
        }


def evaluate(track: Track, est: ConeMap, poses: PoseSeries | None, truth: PoseSeries | None,
             stats: dict[str, Any] | None, timeline: list[MapSnapshot] | None = None,
             params: EvalParams | None = None, algorithm: str | None = None,
             track_name: str | None = None, oracle_inputs: OracleInputs | None = None,
             oracle_reason: str = "no detections (cones.jsonl) given") -> RunMetrics:
    """All metrics of one run from loaded inputs (no files touched).

    ``oracle_inputs`` (harness.oracle.load_oracle_inputs) with ``truth`` give the oracle map's figures;
    without them the oracle is recorded as not available, with ``oracle_reason``.
    """
    params = params or EvalParams()
    notes: list[str] = [f"matching: {MATCHING_METHOD}, radius {params.radius_m} m, tags must agree "
                        f"except 'unknown' estimates, which may match any class"]
    corridor = corridor_inward_unit(track)  # once: the oracle's and the fitted maps are scored with it too
    cones = evaluate_cones(track, est, params.radius_m, params.corridor_weight, corridor)
    if cones.corridor_reference is None:
        notes.append("corridor-weighted error: no driving line and no blue+yellow boundaries; plain squared error")
    pose = pose_series = None
    if poses is not None and truth is not None:
        pose, pose_series = evaluate_poses(poses, truth)
        if pose.n_poses_scored < pose.n_poses:
            notes.append(f"{pose.n_poses - pose.n_poses_scored} pose stamp(s) outside the truth's span, not scored")
    else:
        notes.append("pose metrics not available: " + ("no poses.csv" if poses is None else "no truth.csv"))
    live, live_series = evaluate_live_map(track, timeline, truth, params.radius_m, params.live_range_m,
                                          params.live_fov_deg)
    counters: dict[str, float]
    other: dict[str, Any]
    if stats is None:
        latency, counters, other = LatencyMetrics(available=False), {}, {}
        notes.append("no stats.json: latency and counters not available")
    else:
        latency, counters, other = parse_stats(stats)
    if algorithm is None and isinstance(other.get("algorithm"), str):
        algorithm = other["algorithm"]
    name = track_name or track.name
    thesis = thesis_result(name, algorithm) if algorithm else None
    if thesis is not None and algorithm is not None:
        typo = KNOWN_TABLE_5_11_TYPOS.get((name, algorithm))
        notes += ["thesis: " + typo] if typo is not None else []
        notes.append("thesis: " + MEAN_MSE_WEIGHTING_NOTE)
    orc = evaluate_oracle_or_reason(track, truth, oracle_inputs, oracle_reason, cones.overall, params, corridor)
    notes += oracle_notes(orc)
    fit = evaluate_rigid_fit(track, est, params.radius_m, params.corridor_weight, cones.overall, corridor)
    if not fit.fitted:
        notes.append(f"rigid fit: not fitted ({fit.reason})")
    return RunMetrics(
        track=name, algorithm=algorithm, params=params, matching=MATCHING_METHOD,
        corridor_reference=cones.corridor_reference, classes=cones.classes, overall=cones.overall,
        overall_except_orange=cones.overall_except_orange, pose=pose, live_map=live, latency=latency,
        counters=counters, stats_other=other, thesis=thesis, notes=notes, oracle=orc, rigid_fit=fit,
        cones=cones, pose_series=pose_series, live_series=live_series,
    )
