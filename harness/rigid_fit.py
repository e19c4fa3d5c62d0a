"""The best 2-D rigid transform of an estimated cone map onto the true cones (ICP with a shrinking gate).

Why: a SLAM map that is right in shape but shifted or turned as a whole (the start pose estimate off by
a few centimetres and a fraction of a degree, a slowly drifting heading) scores like a bad map under the
evaluator's fixed 0.5 m radius, although every cone is where it should be relative to the others. The
raw score stays the bar (the car drives in the map's frame, and a displaced map is displaced for it
too); the fitted one beside it tells a displaced-but-consistent map (after the fit: few misses, small
MSE) from an inconsistent one (the fit does not help).

Method, deterministic and in a fixed number of steps: for each gate in ``gates_m`` (default 3 m down to
1 m), match every estimate to its nearest true cone of an admissible class (same tag, or an ``unknown``
estimate: any class) within the gate, under the transform so far; fit the rotation and translation in
closed form (weighted 2-D Kabsch/Umeyama without scale) to those pairs; repeat. Each pair's weight is
its prior weight times the Cauchy factor 1 / (1 + (d / scale)^2) of its current distance, so one or two
gross outliers inside the gate pull the fit little. Pure numpy; angles through harness.detmath.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness import detmath as dm

UNKNOWN_TAG = "unknown"
DEFAULT_GATES_M = (3.0, 2.5, 2.0, 1.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
DEFAULT_ROBUST_SCALE_M = 0.5  # the evaluator's radius: an error of this size halves a pair's weight
MIN_PAIRS = 3  # fewer pairs than this: no fit (identity), said so


@dataclass(frozen=True)
class RigidTransform:
    """p' = R(rotation) p + translation (about the world origin); metres and radians."""

    rotation_rad: float = 0.0
    tx_m: float = 0.0
    ty_m: float = 0.0

    def apply(self, xy_m: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        c, s = dm.cos(self.rotation_rad), dm.sin(self.rotation_rad)
        return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + self.tx_m, s * xy[:, 0] + c * xy[:, 1] + self.ty_m])

    def then(self, other: RigidTransform) -> RigidTransform:
        """This transform followed by ``other``."""
        c, s = dm.cos(other.rotation_rad), dm.sin(other.rotation_rad)
        return RigidTransform(self.rotation_rad + other.rotation_rad,
                              c * self.tx_m - s * self.ty_m + other.tx_m, s * self.tx_m + c * self.ty_m + other.ty_m)

    def shift_at_m(self, point_xy_m: np.ndarray) -> np.ndarray:
        """How far the transform moves a point: the displacement at the map's centre is the readable
        'shift' (the translation about the origin mixes in rotation x distance from the origin)."""
        p = np.asarray(point_xy_m, dtype=float).reshape(1, 2)
        return (self.apply(p) - p)[0]


def kabsch_2d(src_xy_m: np.ndarray, dst_xy_m: np.ndarray, weights: np.ndarray | None = None) -> RigidTransform:
    """The rotation and translation minimising sum w |R src + t - dst|^2, in closed form.

    With centred points s', d' the 2-D optimum is theta = atan2(sum w (s'x d'y - s'y d'x),
    sum w (s'x d'x + s'y d'y)) and t = mean_d - R mean_s (Umeyama without the scale).
    """
    src = np.asarray(src_xy_m, dtype=float).reshape(-1, 2)
    dst = np.asarray(dst_xy_m, dtype=float).reshape(-1, 2)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    if len(src) != len(dst) or len(w) != len(src):
        raise ValueError(f"kabsch_2d: {len(src)} sources, {len(dst)} destinations, {len(w)} weights")
    if len(src) == 0 or not np.sum(w) > 0:
        raise ValueError("kabsch_2d: no pairs with positive weight")
    wsum = float(np.sum(w))
    ms, md = (w @ src) / wsum, (w @ dst) / wsum
    s, d = src - ms, dst - md
    theta = dm.arctan2(float(w @ (s[:, 0] * d[:, 1] - s[:, 1] * d[:, 0])),
                       float(w @ (s[:, 0] * d[:, 0] + s[:, 1] * d[:, 1])))
    c, sn = dm.cos(theta), dm.sin(theta)
    return RigidTransform(theta, float(md[0] - (c * ms[0] - sn * ms[1])), float(md[1] - (sn * ms[0] + c * ms[1])))


def nearest_admissible(est_xy_m: np.ndarray, est_tags: list[str], true_xy_m: np.ndarray, true_tags: list[str],
                       gate_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate index, true index, distance) of each estimate's nearest admissible true cone within the
    gate; ties to the lower true index. Many estimates may share a true cone (no one-to-one here: the fit
    only needs where each estimate belongs)."""
    if len(est_tags) == 0 or len(true_tags) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z.copy(), np.zeros(0)
    d2 = np.sum((est_xy_m[:, None, :] - true_xy_m[None, :, :]) ** 2, axis=2)
    et = np.asarray(est_tags, dtype=object)[:, None]
    admissible = (et == np.asarray(true_tags, dtype=object)[None, :]) | (et == UNKNOWN_TAG)
    d2 = np.where(admissible, d2, np.inf)
    j = np.argmin(d2, axis=1)
    best = d2[np.arange(len(j)), j]
    i = np.flatnonzero(best <= gate_m * gate_m)
    return i, j[i], np.sqrt(best[i])


@dataclass
class RigidFit:
    transform: RigidTransform
    fitted: bool  # False: too few pairs, the transform is the identity
    n_pairs: int  # pairs of the last step
    rms_residual_m: float  # weighted-pair residual after the last step (nan when not fitted)
    centroid_xy_m: tuple[float, float]  # of the estimates paired in the last step (where the shift is read)
    reason: str = ""


def fit_rigid(est_xy_m: np.ndarray, est_tags: list[str], true_xy_m: np.ndarray, true_tags: list[str],
              weights: np.ndarray | None = None, gates_m: tuple[float, ...] = DEFAULT_GATES_M,
              robust_scale_m: float = DEFAULT_ROBUST_SCALE_M) -> RigidFit:
    """ICP: match under the current transform, refit from the original estimates, for each gate."""
    est = np.asarray(est_xy_m, dtype=float).reshape(-1, 2)
    true = np.asarray(true_xy_m, dtype=float).reshape(-1, 2)
    prior = np.ones(len(est)) if weights is None else np.asarray(weights, dtype=float)
    tf = RigidTransform()
    n_pairs, rms, centroid = 0, math.nan, (math.nan, math.nan)
    for k, gate in enumerate(gates_m):
        i, j, dist = nearest_admissible(tf.apply(est), est_tags, true, true_tags, gate)
        if len(i) < MIN_PAIRS:
            if k == 0:
                return RigidFit(RigidTransform(), False, len(i), math.nan, centroid,
                                f"{len(i)} estimate(s) within {gate:g} m of a true cone (need {MIN_PAIRS})")
            break  # keep the last transform that had enough pairs
        w = prior[i] / (1.0 + (dist / robust_scale_m) ** 2)
        tf = kabsch_2d(est[i], true[j], w)
        res = np.sum((tf.apply(est[i]) - true[j]) ** 2, axis=1)
        n_pairs, rms = len(i), math.sqrt(float(w @ res) / float(np.sum(w)))
        centroid = (float(np.mean(est[i, 0])), float(np.mean(est[i, 1])))
    return RigidFit(tf, True, n_pairs, rms, centroid)
