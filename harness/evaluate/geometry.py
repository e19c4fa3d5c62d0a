"""Angles, truth interpolation and the corridor's reference line: the geometry the metrics share."""

from __future__ import annotations

import numpy as np

from harness.detmath import wrap_angle_rad
from harness.track import Track, TrackError, centre_line

from .inputs import PoseSeries

__all__ = ["corridor_inward_unit", "corridor_reference", "interpolate_truth", "wrap_angle_rad"]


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
