"""The live-map metric: how much of the region ahead of the car each map snapshot covers."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.track import Track

from .geometry import interpolate_truth
from .inputs import MapSnapshot, PoseSeries
from .matching import match_cones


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
