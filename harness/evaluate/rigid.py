"""The map after its best rigid fit onto the true cones (harness.rigid_fit), scored again."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.rigid_fit import fit_rigid
from harness.track import Track

from .cones import ClassMetrics, evaluate_cones
from .inputs import ConeMap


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
