"""The oracle map: what TRUE poses and TRUE association make of the SAME detections (the map's physical limit).

A SLAM back end gets noisy detections, estimates its own poses and decides itself which detection is
which cone. The oracle keeps the detections (cones.jsonl) and their noise, and removes both of those
problems: every detection is placed in the world with the simulator's true pose at its frame's capture
stamp (truth.csv, linear, yaw unwrapped), and is assigned to the cone that really produced it
(``cones_truth.jsonl``; without it, to the nearest true cone within a gate, see
:func:`nearest_cone_association`). Each true cone's estimate is then the information-weighted mean of
its detections: with z_i a detection's world position and R_i its covariance,

    estimate = (sum R_i^-1)^-1 sum R_i^-1 z_i,    covariance = (sum R_i^-1)^-1,

where R_i = G J diag(sigma_r^2, sigma_b^2) J^T G^T: J is the polar-to-Cartesian Jacobian at the measured
range and bearing (taken from the sensor at (mount_x_m, 0) in base_footprint, as harness.sensors
measures them) and G the true yaw's rotation. This is the least-squares map for the given detections and
poses, so no back end should do better on average: the node's figures divided by the oracle's say how
far the back end is from what its input allows.

The oracle map holds one cone per true cone with at least ``min_obs`` detections (default
:data:`DEFAULT_MIN_OBS`, the node's ``lm_confirm_obs``: a cone seen fewer times is not in the node's map
either), tagged as the node tags a landmark (``cs_lm_tag``: most votes among the known colours, ties to
the first colour in blue, yellow, orange, big_orange order; ``unknown`` with no coloured vote). It is
scored with the evaluator's own cone metrics (:func:`harness.evaluate.evaluate_cones`).

cones_truth.jsonl: one line per cones.jsonl line, in the same order, ``{"t": T, "truth": [i0, i1, ...]}``
with one index per detection of that frame into the track's cones (track.csv order), -1 for a false
positive.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness import detmath as dm
from harness.evaluate import (
    CONE_TAGS,
    ESTIMATE_TAGS,
    UNKNOWN_TAG,
    ClassMetrics,
    ConeMap,
    EvaluationError,
    PoseSeries,
    corridor_inward_unit,
    evaluate_cones,
    interpolate_truth,
)
from harness.record import jsonl_objects
from harness.track import Track

CONES_JSONL = "cones.jsonl"
CONES_TRUTH_JSONL = "cones_truth.jsonl"
META_JSON = "meta.json"
DEFAULT_MIN_OBS = 3  # config/coneslam.ini [lifecycle] lm_confirm_obs: observations that confirm a landmark
REPORT_MIN_OBS = (1, 2, 3)  # the oracle is also scored with these minimum detection counts
ASSOCIATION_TRUTH = "cones_truth.jsonl"
ASSOCIATION_NEAREST = "nearest_true_cone"
NEAREST_GATE_CHI2 = 11.83  # fallback gate: chi^2 with 2 dof at 99.73 % ("3 sigma" in 2-D) ...
NEAREST_GATE_MAX_M = 2.0  # ... and never farther than this (boundary cones stand >= ~2.5 m apart)
ML_ITERATIONS = 5  # Gauss-Newton steps of the maximum-likelihood refinement
STAMP_TOLERANCE_S = 1e-6  # cones.jsonl and cones_truth.jsonl both write microseconds


# ----------------------------------------------------------------------------------------------- inputs


@dataclass
class PerceptionNoise:
    """The perception model's noise and mount (meta.json ``noise.perception``); source says where from."""

    sigma_range_m: float
    sigma_bearing_rad: float
    mount_x_m: float
    source: str


@dataclass
class Detections:
    """Every detection of a run, one row each, frames flattened in file order."""

    frame_t_s: np.ndarray  # (F,) capture stamp of each frame
    frame_line: np.ndarray  # (F,) 1-based line of each frame in cones.jsonl
    frame: np.ndarray  # (N,) index of each detection's frame
    xy_vehicle_m: np.ndarray  # (N, 2) base_footprint
    tags: np.ndarray  # (N,) object: str

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def t_s(self) -> np.ndarray:
        return self.frame_t_s[self.frame]


def _jsonl_objects(path: Path) -> list[tuple[int, dict[str, Any]]]:
    """harness.record's JSON-lines reader, its errors as the evaluator's."""
    return jsonl_objects(path, error=EvaluationError)


def _finite_float(path: Path, lineno: int, what: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise EvaluationError(f"{path}:{lineno}: {what}: expected a finite number, got {v!r}")
    return float(v)


def load_detections(path: str | Path) -> Detections:
    """cones.jsonl (docs/formats.md): ``{"t": capture stamp s, "cones": [{"x", "y", "tag"}, ...]}`` a line."""
    path = Path(path)
    frame_t: list[float] = []
    frame_line: list[int] = []
    frame_idx: list[int] = []
    xy: list[tuple[float, float]] = []
    tags: list[str] = []
    for lineno, obj in _jsonl_objects(path):
        t = _finite_float(path, lineno, "t", obj.get("t"))
        cones = obj.get("cones")
        if not isinstance(cones, list):
            raise EvaluationError(f"{path}:{lineno}: 'cones' must be a list")
        for k, c in enumerate(cones):
            if not isinstance(c, dict):
                raise EvaluationError(f"{path}:{lineno}: cone {k}: expected an object")
            xy.append((_finite_float(path, lineno, f"cone {k} x", c.get("x")),
                       _finite_float(path, lineno, f"cone {k} y", c.get("y"))))
            if c.get("tag") not in ESTIMATE_TAGS:
                raise EvaluationError(f"{path}:{lineno}: cone {k}: unknown tag {c.get('tag')!r}")
            tags.append(c["tag"])
            frame_idx.append(len(frame_t))
        frame_t.append(t)
        frame_line.append(lineno)
    return Detections(np.asarray(frame_t, dtype=float), np.asarray(frame_line, dtype=np.int64),
                      np.asarray(frame_idx, dtype=np.int64), np.asarray(xy, dtype=float).reshape(-1, 2),
                      np.asarray(tags, dtype=object))


def load_truth_association(path: str | Path, det: Detections, n_true: int) -> np.ndarray:
    """cones_truth.jsonl as one true-cone index per detection (-1: false positive).

    Checked line by line against cones.jsonl (same number of lines, same stamps, one index per
    detection, each in [-1, n_true)), because a file that is off by one line would silently score
    every detection against the wrong cone.
    """
    path = Path(path)
    objs = _jsonl_objects(path)
    if len(objs) != len(det.frame_t_s):
        raise EvaluationError(f"{path}: {len(objs)} lines, but {CONES_JSONL} has {len(det.frame_t_s)} frames")
    sizes = np.bincount(det.frame, minlength=len(det.frame_t_s))
    out = []
    for k, (lineno, obj) in enumerate(objs):
        t = _finite_float(path, lineno, "t", obj.get("t"))
        if abs(t - det.frame_t_s[k]) > STAMP_TOLERANCE_S:
            raise EvaluationError(f"{path}:{lineno}: t {t:.6f} differs from {CONES_JSONL} line "
                                  f"{det.frame_line[k]} (t {det.frame_t_s[k]:.6f})")
        idx = obj.get("truth")
        if not isinstance(idx, list) or len(idx) != sizes[k]:
            n = len(idx) if isinstance(idx, list) else type(idx).__name__
            raise EvaluationError(f"{path}:{lineno}: 'truth' must list {sizes[k]} indices (one per detection "
                                  f"of {CONES_JSONL} line {det.frame_line[k]}), got {n}")
        for i in idx:
            if isinstance(i, bool) or not isinstance(i, int) or not -1 <= i < n_true:
                raise EvaluationError(f"{path}:{lineno}: truth index {i!r}: expected an integer in "
                                      f"[-1, {n_true}) (-1 = false positive)")
        out += idx
    return np.asarray(out, dtype=np.int64)


def perception_noise(meta: dict[str, Any], path: Path) -> PerceptionNoise:
    """The run's perception noise from meta.json; the simulator's defaults when the run does not say."""
    from harness.sensors import PerceptionConfig  # the simulator's defaults, for runs without the section

    default = PerceptionConfig()
    p = meta.get("noise", {}).get("perception") if isinstance(meta.get("noise"), dict) else None
    if not isinstance(p, dict):
        return PerceptionNoise(default.sigma_range_m, default.sigma_bearing_rad, default.mount_x_m,
                               f"harness.sensors defaults ({path} has no noise.perception)")
    vals = {}
    for key in ("sigma_range_m", "sigma_bearing_rad", "mount_x_m"):
        v = p.get(key, getattr(default, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise EvaluationError(f"{path}: noise.perception.{key}: expected a finite number, got {v!r}")
        vals[key] = float(v)
    if vals["sigma_range_m"] <= 0 or vals["sigma_bearing_rad"] <= 0:
        raise EvaluationError(f"{path}: noise.perception sigmas must be > 0, got {vals}")
    return PerceptionNoise(vals["sigma_range_m"], vals["sigma_bearing_rad"], vals["mount_x_m"], str(path))


# ----------------------------------------------------------------------------------------------- geometry


@dataclass
class WorldDetections:
    """Detections placed with the true pose; rows outside the truth's time span are not valid.

    Besides the position and its covariance, each row keeps its ray: where the sensor stood, the
    measured range and the measured direction (world frame), which the maximum-likelihood refinement
    compares predictions with.
    """

    xy_m: np.ndarray  # (N, 2)
    cov_m2: np.ndarray  # (N, 3): xx, xy, yy
    valid: np.ndarray  # (N,) bool
    sensor_xy_m: np.ndarray  # (N, 2)
    range_m: np.ndarray  # (N,)
    dir_xy: np.ndarray  # (N, 2) unit vector of the measured bearing in the world frame


def polar_covariance_m2(dir_cos: np.ndarray, dir_sin: np.ndarray, range_m: np.ndarray, sigma_range_m: float,
                        sigma_bearing_rad: float) -> np.ndarray:
    """J diag(sr^2, sb^2) J^T as (N, 3) xx, xy, yy, for a point at ``range_m`` along direction (cos, sin).

    J = [[c, -r s], [s, r c]] is d(x, y)/d(range, bearing); the direction may be in any frame (the
    vehicle's, or the world's when the bearing has the yaw added), the result is in that frame.
    """
    var_r = sigma_range_m ** 2
    var_t = (range_m * sigma_bearing_rad) ** 2  # across the line of sight
    c, s = dir_cos, dir_sin
    return np.column_stack([c * c * var_r + s * s * var_t, c * s * (var_r - var_t), s * s * var_r + c * c * var_t])


def detections_in_world(det: Detections, truth: PoseSeries, noise: PerceptionNoise) -> WorldDetections:
    """World positions and covariances of the detections under the true pose at each capture stamp."""
    xy_car, yaw, valid = interpolate_truth(truth, det.t_s)
    c_yaw, s_yaw = dm.cos(yaw), dm.sin(yaw)
    xv, yv = det.xy_vehicle_m[:, 0], det.xy_vehicle_m[:, 1]
    xs = xv - noise.mount_x_m  # from the sensor, where range and bearing are measured
    range_m = dm.hypot(xs, yv)
    valid = valid & (range_m > 1e-9)
    safe_r = np.where(range_m > 1e-9, range_m, 1.0)
    bc, bs = xs / safe_r, yv / safe_r  # cos and sin of the measured bearing
    wc, ws = c_yaw * bc - s_yaw * bs, s_yaw * bc + c_yaw * bs  # ... of the bearing in the world frame
    sensor = np.column_stack([xy_car[:, 0] + c_yaw * noise.mount_x_m, xy_car[:, 1] + s_yaw * noise.mount_x_m])
    xy = np.column_stack([xy_car[:, 0] + c_yaw * xv - s_yaw * yv, xy_car[:, 1] + s_yaw * xv + c_yaw * yv])
    cov = polar_covariance_m2(wc, ws, range_m, noise.sigma_range_m, noise.sigma_bearing_rad)
    return WorldDetections(xy.reshape(-1, 2), cov.reshape(-1, 3), valid, sensor.reshape(-1, 2), range_m,
                           np.column_stack([wc, ws]).reshape(-1, 2))


def information_weighted_mean(xy_m: np.ndarray, cov_m2: np.ndarray, group: np.ndarray,
                              n_groups: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per group: (sum R^-1)^-1 sum R^-1 z, its covariance (sum R^-1)^-1 as xx, xy, yy, and the count.

    Vectorised with closed-form 2x2 inverses and ``np.bincount`` sums (sequential, so the same bits on
    every machine). A group without members gets nan.
    """
    a, b, d = cov_m2[:, 0], cov_m2[:, 1], cov_m2[:, 2]
    det = a * d - b * b
    ia, ib, id_ = d / det, -b / det, a / det  # R^-1
    x, y = xy_m[:, 0], xy_m[:, 1]

    def total(w: np.ndarray) -> np.ndarray:
        return np.bincount(group, weights=w, minlength=n_groups)[:n_groups]

    sa, sb, sd = total(ia), total(ib), total(id_)
    vx, vy = total(ia * x + ib * y), total(ib * x + id_ * y)
    count = np.bincount(group, minlength=n_groups)[:n_groups].astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        sdet = np.where(count > 0, sa * sd - sb * sb, np.nan)
        pa, pb, pd = sd / sdet, -sb / sdet, sa / sdet
    mean = np.column_stack([pa * vx + pb * vy, pb * vx + pd * vy])
    return mean.reshape(-1, 2), np.column_stack([pa, pb, pd]).reshape(-1, 3), count


def _ml_normal_equations(p: np.ndarray, sensor_xy_m: np.ndarray, range_m: np.ndarray, dir_xy: np.ndarray,
                         group: np.ndarray, n_groups: int, wr: float, wb: float) -> tuple[np.ndarray, ...]:
    """Per group at estimates p: H^T W H (xx, xy, yy), H^T W residual (x, y) and the cost sum r^T W r."""
    dx, dy = p[group, 0] - sensor_xy_m[:, 0], p[group, 1] - sensor_xy_m[:, 1]
    rho = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-9)
    ux, uy = dx / rho, dy / rho  # d range / d (x, y)
    h10, h11 = -uy / rho, ux / rho  # d bearing / d (x, y)
    dr = range_m - rho
    db = dm.arctan2(ux * dir_xy[:, 1] - uy * dir_xy[:, 0], ux * dir_xy[:, 0] + uy * dir_xy[:, 1])

    def total(w: np.ndarray) -> np.ndarray:
        return np.bincount(group, weights=w, minlength=n_groups)[:n_groups]

    return (total(wr * ux * ux + wb * h10 * h10), total(wr * ux * uy + wb * h10 * h11),
            total(wr * uy * uy + wb * h11 * h11), total(wr * ux * dr + wb * h10 * db),
            total(wr * uy * dr + wb * h11 * db), total(wr * dr * dr + wb * db * db))


def refine_maximum_likelihood(sensor_xy_m: np.ndarray, range_m: np.ndarray, dir_xy: np.ndarray,
                              group: np.ndarray, n_groups: int, start_xy_m: np.ndarray, noise: PerceptionNoise,
                              iterations: int = ML_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Per group, Gauss-Newton on sum (dr / sigma_r)^2 + (db / sigma_b)^2 over its detections, from start.

    Why: the information-weighted mean linearises each detection at its own measured bearing, and so
    lands about r sigma_b^2 / 2 beyond the cone (6 cm at 13 m with sigma_b = 0.1 rad) when the cone is
    seen from similar directions (a stationary car, a straight): the measured points lie on an arc
    around the sensor and each one's thin covariance is tangent to it. The maximum-likelihood estimate
    in range and bearing, which this is, has no such first-order bias, so it is the oracle's estimate;
    the information-weighted mean starts it and is reported beside it. A fixed number of iterations
    (deterministic; on simulated runs the largest step is below 0.1 mm by the fourth); a group whose
    cost ends above its start keeps the start. Returns the estimates and their covariance
    (sum H^T W H)^-1 at them, xx, xy, yy.
    """
    wr, wb = 1.0 / noise.sigma_range_m ** 2, 1.0 / noise.sigma_bearing_rad ** 2
    seen = np.bincount(group, minlength=n_groups)[:n_groups] > 0
    start = np.array(start_xy_m, dtype=float).reshape(-1, 2)
    args = (sensor_xy_m, range_m, dir_xy, group, n_groups, wr, wb)
    p = start
    cost0 = None
    for _ in range(iterations):
        a, b, d, gx, gy, cost = _ml_normal_equations(p, *args)
        cost0 = cost if cost0 is None else cost0
        with np.errstate(divide="ignore", invalid="ignore"):
            det = a * d - b * b
            step = np.column_stack([(d * gx - b * gy) / det, (a * gy - b * gx) / det])
        p = np.where(seen[:, None] & np.isfinite(step), p + step, p)
    a, b, d, _, _, cost = _ml_normal_equations(p, *args)
    if cost0 is not None:
        worse = ~(cost <= cost0)
        p = np.where(worse[:, None], start, p)
        if worse.any():
            a, b, d, _, _, _ = _ml_normal_equations(p, *args)
    with np.errstate(divide="ignore", invalid="ignore"):
        det = np.where(seen, a * d - b * b, np.nan)
    return p, np.column_stack([d / det, -b / det, a / det]).reshape(-1, 3)


def nearest_cone_association(world: WorldDetections, true_xy_m: np.ndarray,
                             gate_chi2: float = NEAREST_GATE_CHI2, max_gate_m: float = NEAREST_GATE_MAX_M,
                             chunk: int = 2048) -> np.ndarray:
    """Fallback association without cones_truth.jsonl: the true cone nearest in Mahalanobis distance.

    A detection at 10 m is 1 m (one sigma) off sideways but 0.1 m along its line of sight, so the
    distance is measured with the detection's own covariance (placed with the true pose), not in
    metres. The cone must be within the gate: Mahalanobis^2 <= ``gate_chi2`` (3 sigma in 2-D) and at
    most ``max_gate_m`` away. Others, and invalid rows, get -1 (taken as false positives). On simulated
    runs this agrees with the true association for ~95 % of detections and assigns ~1 % to a wrong
    cone; a false positive within the gate of a cone is taken for it, which the truth would not do.
    """
    n = len(world.valid)
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or len(true_xy_m) == 0:
        return out
    a, b, d = world.cov_m2[:, 0], world.cov_m2[:, 1], world.cov_m2[:, 2]
    det = a * d - b * b
    ia, ib, id_ = d / det, -b / det, a / det
    for lo in range(0, n, chunk):
        sl = slice(lo, min(lo + chunk, n))
        ex = world.xy_m[sl, 0, None] - true_xy_m[None, :, 0]
        ey = world.xy_m[sl, 1, None] - true_xy_m[None, :, 1]
        m2 = ia[sl, None] * ex * ex + 2.0 * ib[sl, None] * ex * ey + id_[sl, None] * ey * ey
        m2 = np.where(ex * ex + ey * ey <= max_gate_m ** 2, m2, np.inf)
        j = np.argmin(m2, axis=1)
        ok = (m2[np.arange(len(j)), j] <= gate_chi2) & world.valid[sl]
        out[sl] = np.where(ok, j, -1)
    return out


def vote_tags(tags: np.ndarray, group: np.ndarray, n_groups: int) -> list[str]:
    """Each group's tag as the node decides a landmark's (``cs_lm_tag``): most votes among the colours,
    ties to the first colour in CONE_TAGS order, ``unknown`` when no detection had a colour."""
    votes = np.zeros((n_groups, len(CONE_TAGS)), dtype=np.int64)
    for k, tag in enumerate(CONE_TAGS):
        sel = tags == tag
        votes[:, k] = np.bincount(group[sel], minlength=n_groups)[:n_groups]
    best = np.argmax(votes, axis=1)  # the first maximum, as cs_lm_tag's strict '>'
    return [CONE_TAGS[b] if votes[i, b] > 0 else UNKNOWN_TAG for i, b in enumerate(best)]


# ------------------------------------------------------------------------------------------- the oracle


@dataclass
class OracleInputs:
    """What the oracle needs from a run directory besides the truth and the track."""

    detections: Detections
    association: np.ndarray | None  # (N,) from cones_truth.jsonl; None: use the nearest-cone fallback
    noise: PerceptionNoise


def load_oracle_inputs(run_dir: str | Path, n_true: int) -> tuple[OracleInputs | None, str]:
    """(inputs, "") from RUN_DIR's cones.jsonl, cones_truth.jsonl (optional) and meta.json, or (None, why not).

    A missing cones.jsonl only makes the oracle unavailable; a malformed file is an EvaluationError.
    """
    run_dir = Path(run_dir)
    cones_path = run_dir / CONES_JSONL
    if not cones_path.exists():
        return None, f"no {CONES_JSONL} in {run_dir}"
    det = load_detections(cones_path)
    truth_path = run_dir / CONES_TRUTH_JSONL
    assoc = load_truth_association(truth_path, det, n_true) if truth_path.exists() else None
    meta_path = run_dir / META_JSON
    meta: Any = {}
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise EvaluationError(f"{meta_path}: not JSON: {e}") from None
    return OracleInputs(det, assoc, perception_noise(meta if isinstance(meta, dict) else {}, meta_path)), ""


ESTIMATOR_ML = "maximum_likelihood"
ESTIMATOR_IWM = "information_weighted_mean"


@dataclass
class OracleMap:
    """The oracle's estimate of every true cone with at least one detection (ids: index in the track).

    ``cones`` is the maximum-likelihood estimate, ``cones_iwm`` the information-weighted mean it starts
    from (same ids, tags and counts; see :func:`refine_maximum_likelihood` for why both).
    """

    cones: ConeMap
    cones_iwm: ConeMap
    association: str  # ASSOCIATION_TRUTH or ASSOCIATION_NEAREST
    n_detections: int
    n_used: int  # placed (inside the truth's span) and assigned to a true cone
    n_unassigned: int  # false positives (or, for the fallback, outside every gate)
    n_outside_truth: int  # capture stamp outside truth.csv's span

    def with_min_obs(self, min_obs: int, estimator: str = ESTIMATOR_ML) -> ConeMap:
        """The cones seen at least ``min_obs`` times, as the given estimator places them."""
        c = self.cones if estimator == ESTIMATOR_ML else self.cones_iwm
        sel = np.flatnonzero(c.n_obs >= min_obs)
        return ConeMap(c.ids[sel], [c.tags[i] for i in sel], c.xy_m[sel], c.cov_m2[sel], c.n_obs[sel])


def build_oracle_map(track: Track, truth: PoseSeries, inputs: OracleInputs) -> OracleMap:
    """True poses, true (or nearest-cone) association, then per true cone the information-weighted
    mean of its detections and the maximum-likelihood estimate from there."""
    det = inputs.detections
    world = detections_in_world(det, truth, inputs.noise)
    if inputs.association is not None:
        assoc, how = np.where(world.valid, inputs.association, -1), ASSOCIATION_TRUTH
    else:
        assoc, how = nearest_cone_association(world, track.cones_xy_m), ASSOCIATION_NEAREST
    use = np.flatnonzero(assoc >= 0)
    g, n_true = assoc[use], len(track)
    mean, cov, count = information_weighted_mean(world.xy_m[use], world.cov_m2[use], g, n_true)
    ml, ml_cov = refine_maximum_likelihood(world.sensor_xy_m[use], world.range_m[use], world.dir_xy[use], g,
                                           n_true, mean, inputs.noise)
    tags = vote_tags(det.tags[use], g, n_true)
    seen = np.flatnonzero(count > 0)
    seen_tags = [tags[i] for i in seen]
    ids = seen.astype(np.int64)
    return OracleMap(ConeMap(ids, seen_tags, ml[seen], ml_cov[seen], count[seen]),
                     ConeMap(ids.copy(), list(seen_tags), mean[seen], cov[seen], count[seen]),
                     how, len(det), len(use), int(world.valid.sum()) - len(use), int((~world.valid).sum()))


@dataclass
class OracleLevel:
    """The oracle map restricted to cones seen at least ``min_obs`` times, scored like the node's map."""

    min_obs: int
    estimator: str  # ESTIMATOR_ML or ESTIMATOR_IWM
    n_cones: int  # true cones with >= min_obs detections: the oracle map's size
    n_in_radius: int
    n_off_side: int
    n_missed: int  # of all true cones (never seen often enough, or placed beyond the radius)
    mse_m2: float
    rmse_m: float
    max_error_m: float
    predicted_mse_m2: float  # mean trace of the oracle's covariance: the MSE the detection noise implies
    in_radius_fraction: float  # n_in_radius / n_cones


@dataclass
class OracleMetrics:
    """The oracle's figures (maximum likelihood, at min_obs) and the node's beside them as ratios
    (nan where undefined); ``levels`` has every scored variant."""

    available: bool
    reason: str  # why not, when not available
    association: str = ""
    noise_source: str = ""
    min_obs: int = DEFAULT_MIN_OBS
    n_frames: int = 0
    n_detections: int = 0
    n_detections_used: int = 0
    n_detections_unassigned: int = 0
    n_detections_outside_truth: int = 0
    n_cones: int = 0  # at min_obs
    n_in_radius: int = 0
    n_off_side: int = 0
    mse_m2: float = math.nan
    predicted_mse_m2: float = math.nan
    iwm_mse_m2: float = math.nan  # the information-weighted mean's, at min_obs
    node_over_oracle_mse: float = math.nan
    node_over_oracle_in_radius: float = math.nan
    levels: list[OracleLevel] = field(default_factory=list)


def score_oracle_level(track: Track, omap: OracleMap, min_obs: int, radius_m: float, corridor_weight: float,
                       estimator: str = ESTIMATOR_ML,
                       corridor: tuple[str | None, np.ndarray] | None = None) -> OracleLevel:
    """One level, with :func:`harness.evaluate.evaluate_cones`: the very metrics the node's map gets."""
    cmap = omap.with_min_obs(min_obs, estimator)
    o = evaluate_cones(track, cmap, radius_m, corridor_weight, corridor).overall
    n = len(cmap)
    pred = float(np.mean(cmap.cov_m2[:, 0] + cmap.cov_m2[:, 2])) if n else math.nan
    return OracleLevel(min_obs, estimator, n, o.n_in_radius, o.n_off_side, o.n_missed, o.mse_m2, o.rmse_m,
                       o.max_error_m, pred, o.n_in_radius / n if n else math.nan)


def _ratio(num: float, den: float) -> float:
    return num / den if math.isfinite(num) and math.isfinite(den) and den > 0 else math.nan


def evaluate_oracle(track: Track, truth: PoseSeries, inputs: OracleInputs, node: ClassMetrics,
                    radius_m: float = 0.5, corridor_weight: float = 2.0, min_obs: int = DEFAULT_MIN_OBS,
                    corridor: tuple[str | None, np.ndarray] | None = None) -> OracleMetrics:
    """The oracle map at each of REPORT_MIN_OBS and ``min_obs`` (and its information-weighted mean at
    ``min_obs``), with the node's ``overall`` figures divided by the oracle's. ``corridor``: the track's
    :func:`harness.evaluate.corridor_inward_unit`, when the caller has it (else computed once here)."""
    if min_obs < 1:
        raise ValueError(f"min_obs must be >= 1, got {min_obs}")
    omap = build_oracle_map(track, truth, inputs)
    corridor = corridor if corridor is not None else corridor_inward_unit(track)
    levels = [score_oracle_level(track, omap, k, radius_m, corridor_weight, ESTIMATOR_ML, corridor)
              for k in sorted(set(REPORT_MIN_OBS) | {min_obs})]
    main = next(lv for lv in levels if lv.min_obs == min_obs)
    iwm = score_oracle_level(track, omap, min_obs, radius_m, corridor_weight, ESTIMATOR_IWM, corridor)
    return OracleMetrics(
        available=True, reason="", association=omap.association, noise_source=inputs.noise.source,
        min_obs=min_obs, n_frames=len(inputs.detections.frame_t_s), n_detections=omap.n_detections,
        n_detections_used=omap.n_used, n_detections_unassigned=omap.n_unassigned,
        n_detections_outside_truth=omap.n_outside_truth, n_cones=main.n_cones, n_in_radius=main.n_in_radius,
        n_off_side=main.n_off_side, mse_m2=main.mse_m2, predicted_mse_m2=main.predicted_mse_m2,
        iwm_mse_m2=iwm.mse_m2, node_over_oracle_mse=_ratio(node.mse_m2, main.mse_m2),
        node_over_oracle_in_radius=_ratio(float(node.n_in_radius), float(main.n_in_radius)),
        levels=levels + [iwm],
    )


def oracle_unavailable(reason: str) -> OracleMetrics:
    return OracleMetrics(available=False, reason=reason)
