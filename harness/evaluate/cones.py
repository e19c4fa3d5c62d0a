"""The cone metrics of one map: per class, overall and without the small orange cones."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.track import CONE_TAGS, Track

from .geometry import corridor_inward_unit
from .inputs import UNKNOWN_TAG, ConeMap
from .matching import Matching, match_cones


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
