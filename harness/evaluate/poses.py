"""The pose metrics: the node's poses against the interpolated truth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import interpolate_truth, wrap_angle_rad
from .inputs import EvaluationError, PoseSeries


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
