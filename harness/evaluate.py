"""The evaluator: a node's outputs against the simulator's truth (docs/evaluation.md: the thesis's metrics and ours).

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
- **Latency**: ``count, median, p99, max`` (microseconds) from the stats.json latency section, and its
  histogram or samples when present; all other numeric entries are kept as counters.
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

import argparse
import csv
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from harness.thesis import (
    MEAN_MSE_WEIGHTING_NOTE,
    THESIS_ALGORITHM_LABELS,
    THESIS_CLASS_LABELS,
    THESIS_TRACK_LABELS,
    KNOWN_TABLE_5_11_TYPOS,
    ThesisResult,
    summary_discrepancies,
    thesis_result,
)
from harness.rigid_fit import fit_rigid
from harness.track import CONE_TAGS, Track, TrackError, centre_line, load_eufs_csv

if TYPE_CHECKING:  # harness.oracle builds on this module, so it is imported where it is used
    from harness.oracle import OracleInputs, OracleMetrics

UNKNOWN_TAG = "unknown"
ESTIMATE_TAGS = CONE_TAGS + (UNKNOWN_TAG,)
MATCHING_METHOD = "greedy_by_distance"
CLASS_LABELS = dict(THESIS_CLASS_LABELS, unknown="Unknown colour (est.)", all="All classes",
                    all_except_orange="All but small red")
ROW_ORDER = ("blue", "yellow", "big_orange", "orange")  # the thesis's table order


class EvaluationError(ValueError):
    """An input the evaluator cannot use; the message names the file and what is wrong."""


# ----------------------------------------------------------------------------------------------- inputs


@dataclass
class ConeMap:
    """Estimated cones in the world frame (a final map or one snapshot)."""

    ids: np.ndarray  # (N,) int64
    tags: list[str]
    xy_m: np.ndarray  # (N, 2)
    cov_m2: np.ndarray  # (N, 3): xx, xy, yy (nan where not given)
    n_obs: np.ndarray  # (N,) int64 (-1 where not given)

    def __len__(self) -> int:
        return len(self.tags)

    @staticmethod
    def empty() -> ConeMap:
        return ConeMap(np.zeros(0, np.int64), [], np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64))

    @staticmethod
    def from_arrays(xy_m: Any, tags: list[str]) -> ConeMap:
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        n = len(xy)
        if len(tags) != n:
            raise ValueError(f"{n} positions but {len(tags)} tags")
        return ConeMap(np.arange(n, dtype=np.int64), list(tags), xy, np.full((n, 3), np.nan), np.full(n, -1))


@dataclass
class PoseSeries:
    """Poses over time: t in seconds, position in metres, yaw in radians."""

    t_s: np.ndarray
    xy_m: np.ndarray  # (N, 2)
    yaw_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class MapSnapshot:
    t_s: float
    cones: ConeMap


def _read_csv(path: Path, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict[str, list[str]]:
    """Columns by header name; an empty file or a header-only file gives empty columns."""
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    cols: dict[str, list[str]] = {name: [] for name in required + optional}
    if not rows:
        return cols
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise EvaluationError(f"{path}: header {header} lacks column(s) {missing}")
    index = {name: header.index(name) for name in required + optional if name in header}
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise EvaluationError(f"{path}:{lineno}: {len(row)} fields, header has {len(header)}")
        for name in required + optional:
            cols[name].append(row[index[name]].strip() if name in index else "")
    return cols


def _floats(path: Path, name: str, values: list[str], default: float | None = None) -> np.ndarray:
    out = np.empty(len(values))
    for i, v in enumerate(values):
        if v == "" and default is not None:
            out[i] = default
            continue
        try:
            out[i] = float(v)
        except ValueError:
            raise EvaluationError(f"{path}:{i + 2}: column {name!r}: not a number: {v!r}") from None
    return out


def _tags(path: Path, values: list[str]) -> list[str]:
    for i, t in enumerate(values):
        if t not in ESTIMATE_TAGS:
            raise EvaluationError(f"{path}:{i + 2}: unknown tag {t!r} (expected one of {ESTIMATE_TAGS})")
    return list(values)


def load_map_csv(path: str | Path) -> ConeMap:
    """The node's ``map.csv``: ``id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs`` (covariances and n_obs optional)."""
    path = Path(path)
    c = _read_csv(path, ("id", "tag", "x", "y"), ("cov_xx", "cov_xy", "cov_yy", "n_obs"))
    xy = np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise EvaluationError(f"{path}: non-finite cone position")
    cov = np.column_stack([_floats(path, k, c[k], default=math.nan) for k in ("cov_xx", "cov_xy", "cov_yy")])
    return ConeMap(
        ids=_floats(path, "id", c["id"]).astype(np.int64),
        tags=_tags(path, c["tag"]),
        xy_m=xy,
        cov_m2=cov.reshape(-1, 3),
        n_obs=_floats(path, "n_obs", c["n_obs"], default=-1).astype(np.int64),
    )


def load_poses_csv(path: str | Path) -> PoseSeries:
    """The node's ``poses.csv``: ``t,x,y,yaw`` (seconds, metres, radians)."""
    path = Path(path)
    c = _read_csv(path, ("t", "x", "y", "yaw"))
    return PoseSeries(
        t_s=_floats(path, "t", c["t"]),
        xy_m=np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2),
        yaw_rad=_floats(path, "yaw", c["yaw"]),
    )


def load_truth_csv(path: str | Path) -> PoseSeries:
    """The simulator's ``truth.csv``: ``t,x,y,yaw,v,steer``; only the pose columns are used here."""
    path = Path(path)
    c = _read_csv(path, ("t", "x", "y", "yaw"), ("v", "steer"))
    truth = PoseSeries(
        t_s=_floats(path, "t", c["t"]),
        xy_m=np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2),
        yaw_rad=_floats(path, "yaw", c["yaw"]),
    )
    if len(truth) and np.any(np.diff(truth.t_s) <= 0):
        raise EvaluationError(f"{path}: time stamps must increase strictly")
    return truth


def load_map_timeline_csv(path: str | Path) -> list[MapSnapshot]:
    """``map_timeline.csv``: ``t,id,tag,x,y``; rows sharing a ``t`` are one map snapshot."""
    path = Path(path)
    c = _read_csv(path, ("t", "id", "tag", "x", "y"))
    t = _floats(path, "t", c["t"])
    ids = _floats(path, "id", c["id"]).astype(np.int64)
    tags = _tags(path, c["tag"])
    xy = np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2)
    snapshots = []
    for t_s in np.unique(t):
        sel = np.flatnonzero(t == t_s)
        n = len(sel)
        snapshots.append(MapSnapshot(float(t_s), ConeMap(ids[sel], [tags[i] for i in sel], xy[sel],
                                                         np.full((n, 3), np.nan), np.full(n, -1))))
    return snapshots


def load_stats_json(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise EvaluationError(f"{path}: not JSON: {e}") from None
    if not isinstance(data, dict):
        raise EvaluationError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


# ---------------------------------------------------------------------------------------------- helpers


def wrap_angle_rad(a: Any) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def interpolate_truth(truth: PoseSeries, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth position, yaw and a validity mask at the given stamps; linear, no extrapolation."""
    t_s = np.asarray(t_s, dtype=float)
    if len(truth) == 0:
        return np.full((len(t_s), 2), np.nan), np.full(len(t_s), np.nan), np.zeros(len(t_s), bool)
    valid = (t_s >= truth.t_s[0]) & (t_s <= truth.t_s[-1])
    x = np.interp(t_s, truth.t_s, truth.xy_m[:, 0])
    y = np.interp(t_s, truth.t_s, truth.xy_m[:, 1])
    yaw = wrap_angle_rad(np.interp(t_s, truth.t_s, np.unwrap(truth.yaw_rad)))
    return np.column_stack([x, y]), yaw, valid


@dataclass
class Matching:
    """A one-to-one matching of estimates to true cones."""

    est_for_true: np.ndarray  # (N_true,) index of the matched estimate or -1
    true_for_est: np.ndarray  # (N_est,) index of the matched true cone or -1
    n_admissible_within_r: np.ndarray  # (N_true,) admissible estimates within r of each true cone
    n_extra_within_r: np.ndarray  # (N_true,) of those, the ones left unmatched (case C extras)
    est_near_admissible: np.ndarray  # (N_est,) bool: within r of a true cone it could match
    est_near_other_class: np.ndarray  # (N_est,) bool: within r of a true cone of another class


def match_cones(true_xy_m: np.ndarray, true_tags: list[str], est_xy_m: np.ndarray, est_tags: list[str],
                radius_m: float) -> Matching:
    """Greedy-by-distance one-to-one matching within ``radius_m`` (see the module docstring)."""
    n_true, n_est = len(true_tags), len(est_tags)
    est_for_true = np.full(n_true, -1, dtype=np.int64)
    true_for_est = np.full(n_est, -1, dtype=np.int64)
    if n_true == 0 or n_est == 0:
        return Matching(est_for_true, true_for_est, np.zeros(n_true, np.int64), np.zeros(n_true, np.int64),
                        np.zeros(n_est, bool), np.zeros(n_est, bool))
    d_m = np.linalg.norm(true_xy_m[:, None, :] - est_xy_m[None, :, :], axis=2)
    tt = np.asarray(true_tags, dtype=object)[:, None]
    et = np.asarray(est_tags, dtype=object)[None, :]
    admissible = (tt == et) | (et == UNKNOWN_TAG)
    within = d_m <= radius_m
    cand = admissible & within
    ti, ej = np.nonzero(cand)
    order = np.lexsort((ej, ti, d_m[ti, ej]))
    for k in order:
        i, j = ti[k], ej[k]
        if est_for_true[i] < 0 and true_for_est[j] < 0:
            est_for_true[i] = j
            true_for_est[j] = i
    return Matching(
        est_for_true=est_for_true,
        true_for_est=true_for_est,
        n_admissible_within_r=cand.sum(axis=1).astype(np.int64),
        n_extra_within_r=(cand & (true_for_est < 0)[None, :]).sum(axis=1).astype(np.int64),
        est_near_admissible=cand.any(axis=0),
        est_near_other_class=(within & ~admissible).any(axis=0),
    )


def corridor_reference(track: Track) -> tuple[str | None, np.ndarray | None, bool]:
    """The reference centre line as (kind, points, closed).

    kind ``centre_line_line`` / ``centre_line_cones``: :func:`harness.track.centre_line` (the track's driving
    line, or the line it infers from the ordered boundaries), a polyline; ``boundary_midpoints``: when that
    inference fails, the midpoints between each boundary cone and the nearest cone of the other boundary
    (a point set); ``None`` when the track has neither a line nor both boundaries.
    """
    try:
        line = centre_line(track, spacing_m=0.5)
        return f"centre_line_{line.source}", line.xy_m, line.closed
    except (TrackError, ValueError):
        pass
    blue = track.cones_xy_m[track.mask("blue")]
    yellow = track.cones_xy_m[track.mask("yellow")]
    if len(blue) == 0 or len(yellow) == 0:
        return None, None, False
    d = np.linalg.norm(blue[:, None, :] - yellow[None, :, :], axis=2)
    mids = np.vstack([(blue + yellow[np.argmin(d, axis=1)]) / 2.0, (yellow + blue[np.argmin(d, axis=0)]) / 2.0])
    return "boundary_midpoints", mids, False


def _nearest_on_polyline(points: np.ndarray, line: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """For each point, the nearest point on the polyline and the unit tangent of its segment."""
    ext = np.vstack([line, line[:1]]) if closed else line
    a, b = ext[:-1], ext[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    keep = seg_len > 1e-9
    a, ab, seg_len = a[keep], ab[keep], seg_len[keep]
    rel = points[:, None, :] - a[None, :, :]
    s = np.clip(np.einsum("pmj,mj->pm", rel, ab) / seg_len ** 2, 0.0, 1.0)
    proj = a[None, :, :] + s[:, :, None] * ab[None, :, :]
    j = np.argmin(np.sum((proj - points[:, None, :]) ** 2, axis=2), axis=1)
    return proj[np.arange(len(points)), j], ab[j] / seg_len[j, None]


def corridor_inward_unit(track: Track) -> tuple[str | None, np.ndarray]:
    """Per true cone, the unit vector toward the reference centre line (nan rows where undefined).

    With a centre line: the part of (nearest point - cone) normal to the line's segment there, so a cone
    beyond the end of an open line (small orange cones after the finish) still points across the track,
    not back along it. With boundary midpoints: toward the nearest midpoint. Undefined when there is no
    reference or the cone lies on it.
    """
    kind, ref, closed = corridor_reference(track)
    n = len(track)
    inward = np.full((n, 2), np.nan)
    if ref is None or n == 0 or len(ref) < 2:
        return kind, inward
    pts = track.cones_xy_m
    if kind == "boundary_midpoints":
        vec = ref[np.argmin(np.linalg.norm(pts[:, None, :] - ref[None, :, :], axis=2), axis=1)] - pts
    else:
        nearest, tangent = _nearest_on_polyline(pts, ref, closed)
        vec = nearest - pts
        vec = vec - np.einsum("ij,ij->i", vec, tangent)[:, None] * tangent
    norm = np.linalg.norm(vec, axis=1)
    ok = norm > 1e-6
    inward[ok] = vec[ok] / norm[ok, None]
    return kind, inward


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


# ----------------------------------------------------------------------------------------- cone metrics


@dataclass
class ClassMetrics:
    """Cone metrics of one class (or of a group of classes). Distances in metres."""

    name: str
    n_true: int
    n_estimated: int  # estimates carrying the class's tag(s)
    n_in_radius: int  # matched pairs counted in this row
    n_missed: int  # true cones of the row without a match
    n_off_side: int  # estimates of the row without a match = far + extra
    n_off_side_far: int  # not within r of any admissible true cone (Fig 3.4 A)
    n_off_side_extra: int  # within r of an admissible true cone that another estimate matched (Fig 3.4 C)
    n_wrong_tag: int  # far estimates within r of a true cone of another class
    n_duplicated: int  # matched true cones with another, unmatched admissible estimate within r (case C)
    mse_m2: float  # mean squared error of the matched pairs (nan: no matches)
    rmse_m: float
    max_error_m: float
    corridor_weighted_mse_m2: float
    mean_inward_error_m: float  # mean of e.u: > 0 means estimates sit inside the corridor
    max_inward_error_m: float


def _aggregate(name: str, true_mask: np.ndarray, est_mask: np.ndarray, match_true_idx: np.ndarray,
               match_err_m: np.ndarray, match_inward_m: np.ndarray, match_cwsq_m2: np.ndarray,
               m: Matching) -> ClassMetrics:
    """Metrics of the true cones in ``true_mask``, the estimates in ``est_mask`` and the given matches."""
    d = np.linalg.norm(match_err_m, axis=1) if len(match_err_m) else np.zeros(0)
    unmatched_est = est_mask & (m.true_for_est < 0)
    far = unmatched_est & ~m.est_near_admissible
    n_in = int(len(match_true_idx))
    inward_ok = match_inward_m[np.isfinite(match_inward_m)]

    def mean_or_nan(v: np.ndarray) -> float:
        return float(np.mean(v)) if len(v) else math.nan

    mse = mean_or_nan(d ** 2)
    return ClassMetrics(
        name=name,
        n_true=int(true_mask.sum()),
        n_estimated=int(est_mask.sum()),
        n_in_radius=n_in,
        n_missed=int((true_mask & (m.est_for_true < 0)).sum()),
        n_off_side=int(unmatched_est.sum()),
        n_off_side_far=int(far.sum()),
        n_off_side_extra=int((unmatched_est & m.est_near_admissible).sum()),
        n_wrong_tag=int((far & m.est_near_other_class).sum()),
        n_duplicated=int((true_mask & (m.est_for_true >= 0) & (m.n_extra_within_r >= 1)).sum()),
        mse_m2=mse,
        rmse_m=math.sqrt(mse) if n_in else math.nan,
        max_error_m=float(d.max()) if n_in else math.nan,
        corridor_weighted_mse_m2=mean_or_nan(match_cwsq_m2),
        mean_inward_error_m=mean_or_nan(inward_ok),
        max_inward_error_m=float(inward_ok.max()) if len(inward_ok) else math.nan,
    )


@dataclass
class ConeEvaluation:
    """Everything about the final map, with the per-cone arrays the plots need."""

    classes: dict[str, ClassMetrics]  # blue, yellow, orange, big_orange, unknown
    overall: ClassMetrics
    overall_except_orange: ClassMetrics
    corridor_reference: str | None
    matching: Matching
    inward_unit: np.ndarray  # (N_true, 2)


def evaluate_cones(track: Track, est: ConeMap, radius_m: float, corridor_weight: float = 2.0,
                   corridor: tuple[str | None, np.ndarray] | None = None) -> ConeEvaluation:
    """The cone metrics of one map. ``corridor``: :func:`corridor_inward_unit` of the track when the caller
    has it already (it takes a second on a 200-cone track, and the oracle and the rigid fit score more maps)."""
    if radius_m <= 0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    m = match_cones(track.cones_xy_m, track.tags, est.xy_m, est.tags, radius_m)
    ref_kind, inward = corridor if corridor is not None else corridor_inward_unit(track)
    true_tags = np.asarray(track.tags, dtype=object)
    est_tags = np.asarray(est.tags, dtype=object)

    mt = np.flatnonzero(m.est_for_true >= 0)  # matched true cones, in true order
    me = m.est_for_true[mt]
    err = (est.xy_m[me] - track.cones_xy_m[mt]).reshape(-1, 2)
    u = inward[mt].reshape(-1, 2)
    e_in = np.einsum("ij,ij->i", err, u)  # nan where u is undefined
    e_sq = np.sum(err ** 2, axis=1)
    e_along_sq = e_sq - np.where(np.isfinite(e_in), e_in, 0.0) ** 2
    cwsq = np.where(np.isfinite(e_in),
                    corridor_weight * np.maximum(e_in, 0.0) ** 2 + np.minimum(e_in, 0.0) ** 2 + e_along_sq,
                    e_sq)
    match_true_tags = true_tags[mt]
    match_est_tags = est_tags[me]

    def agg(name: str, true_mask: np.ndarray, est_mask: np.ndarray, sel: np.ndarray) -> ClassMetrics:
        return _aggregate(name, true_mask, est_mask, mt[sel], err[sel], e_in[sel], cwsq[sel], m)

    classes = {}
    for tag in CONE_TAGS:
        classes[tag] = agg(tag, true_tags == tag, est_tags == tag, match_true_tags == tag)
    classes[UNKNOWN_TAG] = agg(UNKNOWN_TAG, np.zeros(len(true_tags), bool), est_tags == UNKNOWN_TAG,
                               match_est_tags == UNKNOWN_TAG)
    overall = agg("all", np.ones(len(true_tags), bool), np.ones(len(est_tags), bool), np.ones(len(mt), bool))
    # An unknown estimate matched to a small orange cone belongs to the orange side of this split.
    est_orange_side = (est_tags == "orange") | np.isin(np.arange(len(est_tags)), me[match_true_tags == "orange"])
    except_orange = agg("all_except_orange", true_tags != "orange", ~est_orange_side, match_true_tags != "orange")
    return ConeEvaluation(classes, overall, except_orange, ref_kind, m, inward)


# ----------------------------------------------------------------------------------------- pose metrics


@dataclass
class PoseMetrics:
    n_poses: int
    n_poses_scored: int  # stamps inside the truth's time span
    position_mse_m2: float
    position_rmse_m: float
    position_max_error_m: float
    position_final_error_m: float
    yaw_rmse_rad: float
    yaw_max_error_rad: float
    yaw_rmse_deg: float


@dataclass
class PoseErrorSeries:
    t_s: np.ndarray
    position_error_m: np.ndarray
    yaw_error_rad: np.ndarray  # wrapped, signed (estimate - truth)


def evaluate_poses(poses: PoseSeries, truth: PoseSeries) -> tuple[PoseMetrics, PoseErrorSeries]:
    xy_true, yaw_true, valid = interpolate_truth(truth, poses.t_s)
    if len(poses) and not valid.any():
        span = f"[{truth.t_s[0]:.6f}, {truth.t_s[-1]:.6f}] s" if len(truth) else "(empty)"
        raise EvaluationError(
            f"no pose stamp falls in the truth's time span {span}; poses span "
            f"[{poses.t_s.min():.6f}, {poses.t_s.max():.6f}] — both must be seconds on the log's clock")
    t = poses.t_s[valid]
    pos_err = np.linalg.norm(poses.xy_m[valid] - xy_true[valid], axis=1)
    yaw_err = wrap_angle_rad(poses.yaw_rad[valid] - yaw_true[valid])
    n = len(t)
    nan = math.nan
    mse = float(np.mean(pos_err ** 2)) if n else nan
    yaw_rmse = float(np.sqrt(np.mean(yaw_err ** 2))) if n else nan
    metrics = PoseMetrics(
        n_poses=len(poses),
        n_poses_scored=n,
        position_mse_m2=mse,
        position_rmse_m=math.sqrt(mse) if n else nan,
        position_max_error_m=float(pos_err.max()) if n else nan,
        position_final_error_m=float(pos_err[-1]) if n else nan,
        yaw_rmse_rad=yaw_rmse,
        yaw_max_error_rad=float(np.abs(yaw_err).max()) if n else nan,
        yaw_rmse_deg=math.degrees(yaw_rmse) if n else nan,
    )
    return metrics, PoseErrorSeries(t, pos_err, yaw_err)


# ------------------------------------------------------------------------------------------- live map


@dataclass
class LiveMapMetrics:
    available: bool
    reason: str  # why not, when not available
    range_m: float
    fov_deg: float
    n_snapshots: int = 0
    n_snapshots_scored: int = 0  # inside the truth's span and with a non-empty region
    mean_coverage: float = math.nan
    median_coverage: float = math.nan
    min_coverage: float = math.nan
    fraction_fully_covered: float = math.nan
    region_mse_m2: float = math.nan  # matched region cones, pooled over snapshots
    n_cones_seen_in_region: int = 0
    n_cones_never_mapped: int = 0  # in the region at some snapshot, matched at none from then on
    mean_time_to_map_s: float = math.nan
    max_time_to_map_s: float = math.nan


@dataclass
class LiveMapSeries:
    t_s: np.ndarray
    coverage: np.ndarray
    n_region: np.ndarray


def evaluate_live_map(track: Track, snapshots: list[MapSnapshot] | None, truth: PoseSeries | None,
                      radius_m: float, range_m: float, fov_deg: float) -> tuple[LiveMapMetrics, LiveMapSeries | None]:
    if snapshots is None:
        return LiveMapMetrics(False, "no map_timeline.csv among the node's outputs", range_m, fov_deg), None
    if truth is None or len(truth) == 0:
        return LiveMapMetrics(False, "no truth.csv to place the region", range_m, fov_deg), None
    times = np.array([s.t_s for s in snapshots])
    xy_car, yaw_car, valid = interpolate_truth(truth, times)
    n_true = len(track)
    first_in_region = np.full(n_true, math.inf)
    first_mapped_after = np.full(n_true, math.inf)
    t_out, cov_out, n_out, sq_errs = [], [], [], []
    for k, snap in enumerate(snapshots):
        if not valid[k]:
            continue
        m = match_cones(track.cones_xy_m, track.tags, snap.cones.xy_m, snap.cones.tags, radius_m)
        rel = track.cones_xy_m - xy_car[k]
        c, s = math.cos(yaw_car[k]), math.sin(yaw_car[k])
        x_v = c * rel[:, 0] + s * rel[:, 1]
        y_v = -s * rel[:, 0] + c * rel[:, 1]
        region = (np.hypot(x_v, y_v) <= range_m) & (np.abs(np.arctan2(y_v, x_v)) <= math.radians(fov_deg) / 2.0)
        matched = m.est_for_true >= 0
        newly = region & ~np.isfinite(first_in_region)
        first_in_region[newly] = snap.t_s
        mapped_now = matched & np.isfinite(first_in_region) & ~np.isfinite(first_mapped_after)
        first_mapped_after[mapped_now] = snap.t_s
        n_region = int(region.sum())
        if n_region == 0:
            continue
        sel = np.flatnonzero(region & matched)
        sq_errs.append(np.sum((snap.cones.xy_m[m.est_for_true[sel]] - track.cones_xy_m[sel]) ** 2, axis=1))
        t_out.append(snap.t_s)
        cov_out.append(len(sel) / n_region)
        n_out.append(n_region)
    seen = np.isfinite(first_in_region)
    mapped = seen & np.isfinite(first_mapped_after)
    delays = first_mapped_after[mapped] - first_in_region[mapped]
    cov = np.asarray(cov_out)
    sq = np.concatenate(sq_errs) if sq_errs else np.zeros(0)
    metrics = LiveMapMetrics(
        available=True, reason="", range_m=range_m, fov_deg=fov_deg,
        n_snapshots=len(snapshots), n_snapshots_scored=len(cov),
        mean_coverage=float(cov.mean()) if len(cov) else math.nan,
        median_coverage=float(np.median(cov)) if len(cov) else math.nan,
        min_coverage=float(cov.min()) if len(cov) else math.nan,
        fraction_fully_covered=float(np.mean(cov >= 1.0)) if len(cov) else math.nan,
        region_mse_m2=float(sq.mean()) if len(sq) else math.nan,
        n_cones_seen_in_region=int(seen.sum()),
        n_cones_never_mapped=int((seen & ~mapped).sum()),
        mean_time_to_map_s=float(delays.mean()) if len(delays) else math.nan,
        max_time_to_map_s=float(delays.max()) if len(delays) else math.nan,
    )
    return metrics, LiveMapSeries(np.asarray(t_out), cov, np.asarray(n_out))


# -------------------------------------------------------------------------------------------- latency


@dataclass
class LatencyMetrics:
    available: bool
    count: int | None = None
    median_us: float | None = None
    p99_us: float | None = None
    max_us: float | None = None
    histogram_edges_us: list[float] | None = None  # len(counts) + 1
    histogram_counts: list[int] | None = None
    samples_us: list[float] | None = None


_LATENCY_SECTION_KEYS = ("latency_us", "update_latency_us", "update_latency", "latency")


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(float(v)) else None


def _pick(d: dict[str, Any], *names: str) -> float | None:
    for n in names:
        for key in (n, f"{n}_us"):
            if key in d and _number(d[key]) is not None:
                return _number(d[key])
    return None


def parse_stats(stats: dict[str, Any]) -> tuple[LatencyMetrics, dict[str, float], dict[str, Any]]:
    """Latency figures, numeric counters (flattened, dotted keys) and the other entries of stats.json.

    Tolerant by design: the latency section is the first of ``latency_us``, ``update_latency_us``,
    ``update_latency``, ``latency`` or any key containing "latency" whose value is an object; within it
    ``count``, ``median``, ``p99``, ``max`` (with or without ``_us``), and optionally ``histogram``
    ({``edges_us``, ``counts``} or {``bin_width_us``, ``counts``}) or ``samples_us``. Unknown keys are kept.
    """
    section_key = next((k for k in _LATENCY_SECTION_KEYS if isinstance(stats.get(k), dict)), None)
    if section_key is None:
        section_key = next((k for k, v in stats.items() if "latency" in k.lower() and isinstance(v, dict)), None)
    latency = LatencyMetrics(available=False)
    if section_key is not None:
        sec = stats[section_key]
        count = _pick(sec, "count", "n")
        latency = LatencyMetrics(
            available=True,
            count=int(count) if count is not None else None,
            median_us=_pick(sec, "median", "p50"),
            p99_us=_pick(sec, "p99"),
            max_us=_pick(sec, "max"),
        )
        hist = sec.get("histogram")
        if isinstance(hist, dict) and isinstance(hist.get("counts"), list):
            counts = [int(c) for c in hist["counts"] if _number(c) is not None]
            edges = hist.get("edges_us") or hist.get("bin_edges_us")
            if isinstance(edges, list) and len(edges) == len(counts) + 1:
                latency.histogram_edges_us = [float(e) for e in edges]
                latency.histogram_counts = counts
            elif _number(hist.get("bin_width_us")) is not None:
                w = float(hist["bin_width_us"])
                latency.histogram_edges_us = [w * i for i in range(len(counts) + 1)]
                latency.histogram_counts = counts
        samples = sec.get("samples_us", stats.get("latency_samples_us"))
        if isinstance(samples, list):
            latency.samples_us = [float(s) for s in samples if _number(s) is not None]
    counters: dict[str, float] = {}
    other: dict[str, Any] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif _number(v) is not None:
            counters[prefix] = _number(v)  # type: ignore[assignment]
        else:
            other[prefix] = v

    for k, v in stats.items():
        if k != section_key:
            walk(k, v)
    return latency, counters, other


# ------------------------------------------------------------------------------ rigid fit, oracle


@dataclass
class RigidFitMetrics:
    """The map after its best rigid transform onto the true cones (harness.rigid_fit), scored again.

    Beside the raw score, never instead of it: a map that only needs a small shift or turn to score
    well was consistent but displaced; one the fit does not help is inconsistent. The transform maps
    the estimates onto the truth, so the map itself is off by its inverse.
    """

    fitted: bool
    reason: str  # why not, when not fitted
    rotation_deg: float = math.nan
    translation_m: tuple[float, float] = (math.nan, math.nan)  # p' = R p + t, about the world origin
    shift_m: tuple[float, float] = (math.nan, math.nan)  # how far the fit moves the paired estimates' centroid
    shift_norm_m: float = math.nan
    n_pairs: int = 0
    rms_residual_m: float = math.nan
    n_in_radius: int = 0  # the metrics of the transformed map, as ClassMetrics "all"
    n_off_side: int = 0
    n_missed: int = 0
    mse_m2: float = math.nan
    raw_n_in_radius: int = 0  # the same before the fit (= overall), for a self-contained record
    raw_mse_m2: float = math.nan


def evaluate_rigid_fit(track: Track, est: ConeMap, radius_m: float, corridor_weight: float,
                       raw: ClassMetrics, corridor: tuple[str | None, np.ndarray] | None = None) -> RigidFitMetrics:
    """Fit (uniform weights: a back end's own covariances are not always consistent) and rescore."""
    fit = fit_rigid(est.xy_m, est.tags, track.cones_xy_m, track.tags)
    if not fit.fitted:
        return RigidFitMetrics(False, fit.reason, n_in_radius=raw.n_in_radius, n_off_side=raw.n_off_side,
                               n_missed=raw.n_missed, mse_m2=raw.mse_m2, raw_n_in_radius=raw.n_in_radius,
                               raw_mse_m2=raw.mse_m2)
    tf = fit.transform
    moved = ConeMap(est.ids, est.tags, tf.apply(est.xy_m), est.cov_m2, est.n_obs)
    o = evaluate_cones(track, moved, radius_m, corridor_weight, corridor).overall
    shift = tf.shift_at_m(np.asarray(fit.centroid_xy_m))
    return RigidFitMetrics(
        fitted=True, reason="", rotation_deg=math.degrees(tf.rotation_rad), translation_m=(tf.tx_m, tf.ty_m),
        shift_m=(float(shift[0]), float(shift[1])), shift_norm_m=math.sqrt(float(shift @ shift)),
        n_pairs=fit.n_pairs, rms_residual_m=fit.rms_residual_m, n_in_radius=o.n_in_radius,
        n_off_side=o.n_off_side, n_missed=o.n_missed, mse_m2=o.mse_m2, raw_n_in_radius=raw.n_in_radius,
        raw_mse_m2=raw.mse_m2)


def evaluate_oracle_or_reason(track: Track, truth: PoseSeries | None, inputs: OracleInputs | None,
                              reason: str, node: ClassMetrics, params: EvalParams,
                              corridor: tuple[str | None, np.ndarray] | None = None) -> OracleMetrics:
    """The oracle (harness.oracle) when the run has what it needs, else a record that says what is missing."""
    from harness import oracle  # it builds on this module's loaders and metrics

    if truth is None or len(truth) == 0:
        return oracle.oracle_unavailable("no truth.csv (a real car log?): the oracle needs the true poses")
    if inputs is None:
        return oracle.oracle_unavailable(reason or "no detections given")
    return oracle.evaluate_oracle(track, truth, inputs, node, params.radius_m, params.corridor_weight,
                                  params.oracle_min_obs, corridor)


def _oracle_notes(orc: OracleMetrics) -> list[str]:
    if not orc.available:
        return [f"oracle not available: {orc.reason}"]
    out = [f"oracle: true poses and {orc.association} association on the same {orc.n_detections} detections, "
           f"maximum-likelihood position per cone seen >= {orc.min_obs} times: the physical limit of the map"]
    if orc.association != "cones_truth.jsonl":
        from harness.oracle import NEAREST_GATE_CHI2, NEAREST_GATE_MAX_M

        out.append(f"oracle: no cones_truth.jsonl for this track, so each detection went to the true cone "
                   f"nearest in Mahalanobis distance (gate chi^2 {NEAREST_GATE_CHI2:g}, at most "
                   f"{NEAREST_GATE_MAX_M:g} m); "
                   f"false positives near a cone count as that cone")
    if not orc.noise_source.endswith("meta.json"):
        out.append(f"oracle: perception noise from {orc.noise_source}")
    return out


# -------------------------------------------------------------------------------------------- the run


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
        return _clean({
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
    latency, counters, other = parse_stats(stats or {})
    if stats is None:
        notes.append("no stats.json: latency and counters not available")
    if algorithm is None and isinstance(other.get("algorithm"), str):
        algorithm = other["algorithm"]
    name = track_name or track.name
    thesis = thesis_result(name, algorithm) if algorithm else None
    if thesis is not None and (name, algorithm) in KNOWN_TABLE_5_11_TYPOS:
        notes.append("thesis: " + KNOWN_TABLE_5_11_TYPOS[(name, algorithm)])
    if thesis is not None:
        notes.append("thesis: " + MEAN_MSE_WEIGHTING_NOTE)
    orc = evaluate_oracle_or_reason(track, truth, oracle_inputs, oracle_reason, cones.overall, params, corridor)
    notes += _oracle_notes(orc)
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


# ------------------------------------------------------------------------------------------- reporting


def _fmt(v: float | int | None, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, int):
        return str(v)
    return f"{v + 0.0:.{digits}f}" if abs(v) >= 0.5 * 10.0 ** -digits else f"{0.0:.{digits}f}"


def text_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    def line(r: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
    return "\n".join([line(header), "  ".join("-" * w for w in widths)] + [line(r) for r in rows])


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    def esc(c: str) -> str:
        return c.replace("|", "\\|")
    out = ["| " + " | ".join(esc(h) for h in header) + " |",
           "|" + "|".join("---" if i < 2 else "---:" for i in range(len(header))) + "|"]
    out += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def class_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """The per-class table laid out like thesis Table 5.1, with the thesis's figures beside ours."""
    th = rm.thesis
    cols = ["Metric", "Type", "Calculated", "Correct", "MSE [m²]"]
    if th is not None:
        cols += [f"thesis {th.table} Calc.", "Correct", "MSE [m²]"]
    classes = list(ROW_ORDER) + ([UNKNOWN_TAG] if rm.classes[UNKNOWN_TAG].n_estimated else [])
    rows: list[list[str]] = []

    def add(metric: str, tag: str, ours: list[str], thesis_vals: list[str]) -> None:
        r = [metric, CLASS_LABELS.get(tag, tag)] + ours
        if th is not None:
            r += thesis_vals
        rows.append(r)

    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Cones detected" if i == 0 else "", tag, [str(c.n_estimated), str(c.n_true), ""],
            [str(t.n_estimated), str(t.n_true), ""] if t else ["", "", ""])
    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Cone in radius" if i == 0 else "", tag, [str(c.n_in_radius), str(c.n_true), _fmt(c.mse_m2)],
            [str(t.n_in_radius), str(t.n_true), f"{t.mse_m2:.4f}"] if t else ["", "", ""])
    add("", "Mean MSE (weighted)", ["", "", _fmt(rm.overall.mse_m2)],
        ["", "", f"{th.mean_mse_weighted_m2:.4f}"] if th else [])
    add("", "", ["Off side", "Calculated", ""], ["Off side", "Calculated", ""] if th else [])
    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Off side cones" if i == 0 else "", tag, [str(c.n_off_side), str(c.n_estimated), ""],
            [str(t.n_off_side), str(t.n_estimated), ""] if t else ["", "", ""])
    return cols, rows


def extra_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """Our metrics beyond the thesis, per class and overall."""
    cols = ["Class", "", "Missed", "Duplicated", "Off far (A)", "Off extra (C)", "Wrong tag",
            "RMSE [m]", "Max err [m]", "Corridor-w. MSE [m²]", "Mean inward [m]", "Max inward [m]"]
    rows = []
    names = list(ROW_ORDER) + ([UNKNOWN_TAG] if rm.classes[UNKNOWN_TAG].n_estimated else [])
    for c in [rm.classes[n] for n in names] + [rm.overall_except_orange, rm.overall]:
        rows.append([CLASS_LABELS.get(c.name, c.name), "", str(c.n_missed), str(c.n_duplicated),
                     str(c.n_off_side_far), str(c.n_off_side_extra), str(c.n_wrong_tag), _fmt(c.rmse_m),
                     _fmt(c.max_error_m), _fmt(c.corridor_weighted_mse_m2), _fmt(c.mean_inward_error_m),
                     _fmt(c.max_inward_error_m)])
    return cols, rows


def summary_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """One line like thesis Table 5.11, the thesis's row beneath when it has one."""
    cols = ["Test case", "Algorithm", "Detected", "In radius", "Off side", "Mean MSE [m²]",
            "Off side w/o small orange", "Missed", "Duplicated", "Pose RMSE [m]", "Yaw RMSE [deg]",
            "Live coverage", "Latency p99 [µs]"]
    o, s = rm.overall, rm.summary()
    rows = [[rm.track, rm.algorithm or "?", f"{o.n_estimated} / {o.n_true}", f"{o.n_in_radius} / {o.n_true}",
             str(o.n_off_side), _fmt(o.mse_m2), str(s["n_off_side_except_orange"]), str(o.n_missed),
             str(o.n_duplicated), _fmt(s["pose_rmse_m"]), _fmt(s["yaw_rmse_deg"], 2),
             _fmt(s["live_mean_coverage"], 3), _fmt(s["latency_p99_us"], 0)]]
    th = rm.thesis
    if th is not None:
        p = th.summary
        rows.append([f"thesis ({THESIS_TRACK_LABELS[th.track]})", THESIS_ALGORITHM_LABELS[th.algorithm],
                     f"{p.n_detected} / {p.n_true_detected}", f"{p.n_in_radius} / {p.n_true_in_radius}",
                     str(p.n_off_side), f"{p.mean_mse_m2:.4f}", "", "", "", "", "", "", ""])
        if summary_discrepancies(th):  # Table 5.11 has a typo here: show what its per-class table sums to
            q = th.totals_from_classes()
            rows.append([f"thesis (Table {th.table} sums)", THESIS_ALGORITHM_LABELS[th.algorithm],
                         f"{q.n_detected} / {q.n_true_detected}", f"{q.n_in_radius} / {q.n_true_in_radius}",
                         str(q.n_off_side), f"{q.mean_mse_m2:.4f}", "", "", "", "", "", "", ""])
    return cols, rows


ORACLE_ESTIMATOR_LABELS = {"maximum_likelihood": "max. likelihood", "information_weighted_mean": "inf.-weighted mean"}


def oracle_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """Map vs oracle: the node's map, the same after the best rigid fit, and the oracle's variants."""
    cols = ["Map", "Estimator", "Cones", "In radius", "Off side", "MSE [m²]", "Noise-predicted MSE [m²]"]
    o, n = rm.overall, rm.overall.n_true
    rows = [[f"node ({rm.algorithm or '?'})", "", str(o.n_estimated), f"{o.n_in_radius} / {n}", str(o.n_off_side),
             _fmt(o.mse_m2), ""]]
    fit = rm.rigid_fit
    if fit is not None and fit.fitted:
        rows.append(["node after rigid fit", "", str(o.n_estimated), f"{fit.n_in_radius} / {n}",
                     str(fit.n_off_side), _fmt(fit.mse_m2), ""])
    orc = rm.oracle
    for lv in (orc.levels if orc is not None and orc.available else []):
        rows.append([f"oracle, seen >= {lv.min_obs}" + (" *" if lv.min_obs == orc.min_obs else ""),
                     ORACLE_ESTIMATOR_LABELS.get(lv.estimator, lv.estimator), str(lv.n_cones),
                     f"{lv.n_in_radius} / {n}", str(lv.n_off_side), _fmt(lv.mse_m2), _fmt(lv.predicted_mse_m2)])
    return cols, rows


def oracle_fit_lines(rm: RunMetrics) -> list[str]:
    """One line for the node against the oracle, one for the rigid fit (each says when it is not there)."""
    orc, fit = rm.oracle, rm.rigid_fit
    out = []
    if orc is None or not orc.available:
        out.append(f"oracle: not available ({orc.reason if orc is not None else 'not computed'})")
    else:
        out.append(f"node / oracle (*; the oracle is the physical limit of the map: true poses, "
                   f"{orc.association} association, same detections): in radius "
                   f"{_fmt(orc.node_over_oracle_in_radius, 3)}, MSE {_fmt(orc.node_over_oracle_mse, 2)}")
    if fit is None or not fit.fitted:
        out.append(f"after best rigid fit: not fitted ({fit.reason if fit is not None else 'not computed'})")
    else:
        out.append(f"after best rigid fit: shift {_fmt(fit.shift_norm_m, 3)} m ({_fmt(fit.shift_m[0], 3)}, "
                   f"{_fmt(fit.shift_m[1], 3)}), rotation {_fmt(fit.rotation_deg, 3)} deg, in radius "
                   f"{fit.raw_n_in_radius}→{fit.n_in_radius}, MSE {_fmt(fit.raw_mse_m2)}→{_fmt(fit.mse_m2)} m² "
                   f"({fit.n_pairs} pairs, rms residual {_fmt(fit.rms_residual_m, 3)} m; the raw score stays the bar)")
    return out


def report_text(rm: RunMetrics) -> str:
    parts = [f"== {rm.track} / {rm.algorithm or '?'}: per cone class (radius {rm.params.radius_m} m) ==",
             text_table(*class_table(rm)), "", "== beyond the thesis ==", text_table(*extra_table(rm)), "",
             "== summary (thesis Table 5.11) ==", text_table(*summary_table(rm)), "",
             "== map vs oracle ==", text_table(*oracle_table(rm))]
    parts += oracle_fit_lines(rm) + [""]
    parts += _pose_live_latency_lines(rm)
    parts += [f"note: {n}" for n in rm.notes]
    return "\n".join(parts)


def _pose_live_latency_lines(rm: RunMetrics) -> list[str]:
    out = []
    p = rm.pose
    if p is not None:
        out.append(f"pose: {p.n_poses_scored}/{p.n_poses} scored, position MSE {_fmt(p.position_mse_m2)} m², "
                   f"RMSE {_fmt(p.position_rmse_m)} m, max {_fmt(p.position_max_error_m)} m, final "
                   f"{_fmt(p.position_final_error_m)} m; yaw RMSE {_fmt(p.yaw_rmse_deg, 2)} deg, max "
                   f"{_fmt(math.degrees(p.yaw_max_error_rad) if math.isfinite(p.yaw_max_error_rad) else None, 2)} deg")
    else:
        out.append("pose: not available")
    lv = rm.live_map
    if lv.available:
        out.append(f"live map (ahead {lv.fov_deg:g} deg within {lv.range_m:g} m, {lv.n_snapshots_scored}/"
                   f"{lv.n_snapshots} snapshots): coverage mean {_fmt(lv.mean_coverage, 3)}, median "
                   f"{_fmt(lv.median_coverage, 3)}, min {_fmt(lv.min_coverage, 3)}, fully covered "
                   f"{_fmt(lv.fraction_fully_covered, 3)}; region MSE {_fmt(lv.region_mse_m2)} m²; time to map "
                   f"mean {_fmt(lv.mean_time_to_map_s, 3)} s, max {_fmt(lv.max_time_to_map_s, 3)} s; "
                   f"{lv.n_cones_never_mapped}/{lv.n_cones_seen_in_region} cones never mapped")
    else:
        out.append(f"live map: not available ({lv.reason})")
    la = rm.latency
    if la.available:
        out.append(f"latency: count {_fmt(la.count)}, median {_fmt(la.median_us, 1)} µs, "
                   f"p99 {_fmt(la.p99_us, 1)} µs, "
                   f"max {_fmt(la.max_us, 1)} µs")
    else:
        out.append("latency: not available")
    return out


def report_markdown(rm: RunMetrics, plot_files: list[str] | None = None) -> str:
    parts = [f"# {rm.track} / {rm.algorithm or '?'}", "",
             f"Radius {rm.params.radius_m} m, matching {rm.matching}, corridor weight "
             f"{rm.params.corridor_weight:g} (reference: {rm.corridor_reference or 'none'}).", "",
             "## Per cone class (like thesis Table 5.1)", "", markdown_table(*class_table(rm)), "",
             "## Beyond the thesis", "", markdown_table(*extra_table(rm)), "",
             "## Summary (like thesis Table 5.11)", "", markdown_table(*summary_table(rm)), "",
             "## Map vs oracle", "", markdown_table(*oracle_table(rm)), ""]
    parts += [f"- {line}" for line in oracle_fit_lines(rm)] + [""]
    parts += [f"- {line}" for line in _pose_live_latency_lines(rm)]
    if rm.notes:
        parts += ["", "## Notes", ""] + [f"- {n}" for n in rm.notes]
    if plot_files:
        parts += ["", "## Plots", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in plot_files]
    parts.append("")
    return "\n".join(parts)


# ------------------------------------------------------------------------------------------------ CLI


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
    from harness import oracle  # it builds on this module's loaders and metrics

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
    ap = argparse.ArgumentParser(prog="python -m harness.evaluate", description=__doc__.split("\n")[0])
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


if __name__ == "__main__":
    sys.exit(main())
