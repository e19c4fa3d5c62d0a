"""The accuracy bars of the harness issue, as code: the thesis's Table 5.11 is the baseline.

With the thesis's noise (sigma_range 0.1 m, sigma_bearing 0.1 rad, r = 0.5 m) and prediction from wheel
speeds and steering, over several seeds per track:

- FastSLAM 2.0: mean cone MSE (over seeds) at or below the thesis's FastSLAM figure; cones within r (mean
  over seeds) at least the thesis's count; off-side 0 in every run except the 1 m-spaced small orange
  cones, which are reported apart; no run diverges.
- EKF SLAM: better than the thesis's EKF row on all three figures (MSE below, in-radius at least, off-side
  at most), and no run diverges.

The thesis's counts are its per-class tables' sums (Table 5.11 misprints some; see harness/thesis.py).
A run "diverges" when its pose error ever exceeds DIVERGED_POSE_ERROR_M or it maps under half the cones
within r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from harness.thesis import thesis_result

DIVERGED_POSE_ERROR_M = 5.0
DIVERGED_RECALL = 0.5


@dataclass
class BarCheck:
    track: str
    algorithm: str
    n_runs: int
    mean_mse_m2: float
    mean_in_radius: float
    min_in_radius: int
    n_true: int
    worst_off_side_except_orange: int
    mean_off_side_orange: float
    worst_pose_max_error_m: float
    mean_pose_rmse_m: float
    thesis_mse_m2: float
    thesis_in_radius: int
    thesis_off_side: int
    failures: list[str] = field(default_factory=list)

    @property
    def met(self) -> bool:
        return not self.failures


def diverged(summary: dict[str, Any]) -> bool:
    pose_max = summary.get("pose_max_error_m", math.nan)
    recall = summary["n_in_radius"] / max(1, summary["n_true"])
    return not (pose_max <= DIVERGED_POSE_ERROR_M) or recall < DIVERGED_RECALL


def check(track: str, algorithm: str, summaries: Sequence[dict[str, Any]]) -> BarCheck:
    th = thesis_result(track, algorithm)
    if th is None:
        raise KeyError(f"no thesis figures for {track}/{algorithm}")
    base = th.totals_from_classes()
    n = len(summaries)
    mse = float(sum(s["mean_mse_m2"] for s in summaries) / n)
    in_r = [int(s["n_in_radius"]) for s in summaries]
    off = [int(s["n_off_side_except_orange"]) for s in summaries]
    c = BarCheck(track=track, algorithm=algorithm, n_runs=n, mean_mse_m2=mse, mean_in_radius=sum(in_r) / n,
                 min_in_radius=min(in_r), n_true=int(summaries[0]["n_true"]),
                 worst_off_side_except_orange=max(off),
                 mean_off_side_orange=sum(float(s["n_off_side_orange"]) for s in summaries) / n,
                 worst_pose_max_error_m=max(float(s.get("pose_max_error_m", math.nan)) for s in summaries),
                 mean_pose_rmse_m=sum(float(s["pose_rmse_m"]) for s in summaries) / n,
                 thesis_mse_m2=base.mean_mse_m2, thesis_in_radius=base.n_in_radius, thesis_off_side=base.n_off_side)
    n_div = sum(diverged(s) for s in summaries)
    if n_div:
        c.failures.append(f"{n_div}/{n} runs diverged")
    if algorithm == "fastslam2":
        if not mse <= base.mean_mse_m2:
            c.failures.append(f"mean MSE {mse:.4f} > thesis {base.mean_mse_m2:.4f} m²")
        if not c.mean_in_radius >= base.n_in_radius:
            c.failures.append(f"in radius {c.mean_in_radius:.1f} < thesis {base.n_in_radius}")
        if c.worst_off_side_except_orange > 0:
            c.failures.append(f"off-side (without small orange) up to {c.worst_off_side_except_orange} > 0")
    else:
        if not mse < base.mean_mse_m2:
            c.failures.append(f"mean MSE {mse:.4f} not below thesis EKF {base.mean_mse_m2:.4f} m²")
        if not c.mean_in_radius >= base.n_in_radius:
            c.failures.append(f"in radius {c.mean_in_radius:.1f} < thesis EKF {base.n_in_radius}")
        mean_off = sum(float(s["n_off_side"]) for s in summaries) / n
        if not mean_off <= base.n_off_side:
            c.failures.append(f"off-side {mean_off:.1f} > thesis EKF {base.n_off_side}")
    return c


def table(checks: Sequence[BarCheck]) -> str:
    head = ("| track | algorithm | runs | mean MSE [m²] (thesis) | in radius mean/min (thesis) / true | "
            "worst off-side w/o small orange | small orange off-side (mean) | pose RMSE mean [m] | "
            "worst pose error [m] | bar |")
    lines = [head, "|" + "---|" * 10]
    for c in checks:
        lines.append(f"| {c.track} | {c.algorithm} | {c.n_runs} | {c.mean_mse_m2:.4f} ({c.thesis_mse_m2:.4f}) | "
                     f"{c.mean_in_radius:.1f}/{c.min_in_radius} ({c.thesis_in_radius}) / {c.n_true} | "
                     f"{c.worst_off_side_except_orange} | {c.mean_off_side_orange:.1f} | {c.mean_pose_rmse_m:.3f} | "
                     f"{c.worst_pose_max_error_m:.2f} | {'met' if c.met else 'NOT met: ' + '; '.join(c.failures)} |")
    return "\n".join(lines)
