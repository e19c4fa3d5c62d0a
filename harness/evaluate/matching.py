"""One-to-one matching of estimated to true cones, greedy by distance (see the package docstring)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .inputs import UNKNOWN_TAG

MATCHING_METHOD = "greedy_by_distance"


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
