"""Seeded procedural FS-like tracks, and the building blocks the thesis tracks use too.

A generated track is a closed loop: a star-shaped polygon (vertices at jittered angles and radii around a
centre, so it cannot cross itself) whose corners are rounded with circular arcs of random radius no
tighter than the FS hairpin (centre-line radius >= 4.5 m), then checked: no self-intersection, minimum
turn radius, clearance between parts of the track that are not neighbours along it, cone spacing. A
candidate that fails is dropped and the next sub-seed is tried, a bounded number of times.

Cones follow the FS rules' habits: blue on the left, yellow on the right, at most 5 m apart along a
boundary and closer in corners (spacing ~ boundary radius x 0.4 rad, at least 1.5 m), two big orange
cones each side of the start line, and the car's start (rear axle) on the start line facing along the
track.

Randomness: one ``numpy.random.Generator``, passed in or made from the seed; attempt k uses
``default_rng(SeedSequence([base, k]))`` so a retry never depends on how far an earlier attempt got.

CLI: ``python -m harness.trackgen --seed N --cones 1000 --out tracks/gen_1000.csv`` (or ``--length M``).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from harness import detmath as dm
from harness.track import (
    Track,
    cone_counts,
    polyline_self_intersections,
    resample_polyline,
    save_eufs_csv,
)


class TrackGenError(RuntimeError):
    """No valid track could be made with the parameters given."""


# ------------------------------------------------------------------------------------ centre paths


@dataclass
class CentrePath:
    """A densely sampled centre line with its exact heading and curvature (from its construction)."""

    xy_m: np.ndarray  # (M, 2)
    heading_rad: np.ndarray  # (M,)
    curvature_per_m: np.ndarray  # (M,) signed, + = turning left
    s_m: np.ndarray  # (M,) arc length from the first sample
    length_m: float  # total length (a closed path: back to the first sample)
    closed: bool


@dataclass(frozen=True)
class Straight:
    length_m: float


@dataclass(frozen=True)
class Arc:
    radius_m: float
    angle_rad: float  # + left (counter-clockwise), - right


Segment = Straight | Arc


def turtle_path(start_xy_m: tuple[float, float], start_yaw_rad: float, segments: Sequence[Segment],
                step_m: float = 0.25, closed: bool = False) -> CentrePath:
    """Sample a path made of straights and circular arcs. With ``closed`` the last sample before the
    start is dropped (the path must end where it began: checked to 1 mm)."""
    x, y = float(start_xy_m[0]), float(start_xy_m[1])
    h = float(start_yaw_rad)
    xs, ys, hs, ks = [x], [y], [h], [0.0]
    for seg in segments:
        if isinstance(seg, Straight):
            if seg.length_m < 0:
                raise ValueError(f"negative straight {seg.length_m} m")
            n = max(1, int(math.ceil(seg.length_m / step_m)))
            t = np.arange(1, n + 1) * (seg.length_m / n)
            xs.extend(x + t * dm.cos(h))
            ys.extend(y + t * dm.sin(h))
            hs.extend([h] * n)
            ks.extend([0.0] * n)
            x, y = x + seg.length_m * dm.cos(h), y + seg.length_m * dm.sin(h)
        else:
            r, a = seg.radius_m, seg.angle_rad
            if r <= 0:
                raise ValueError(f"arc radius {r} m must be > 0")
            sign = 1.0 if a >= 0 else -1.0
            cx, cy = x - sign * r * dm.sin(h), y + sign * r * dm.cos(h)
            n = max(1, int(math.ceil(abs(a) * r / step_m)))
            hh = h + np.arange(1, n + 1) * (a / n)
            xs.extend(cx + sign * r * dm.sin(hh))
            ys.extend(cy - sign * r * dm.cos(hh))
            hs.extend(hh)
            ks.extend([sign / r] * n)
            h = h + a
            x, y = cx + sign * r * dm.sin(h), cy - sign * r * dm.cos(h)
    xy = np.column_stack([xs, ys])
    heading = np.asarray(hs)
    kappa = np.asarray(ks)
    if closed:
        if dm.hypot(*(xy[-1] - xy[0])) > 1e-3:
            raise ValueError(f"closed path does not close: ends {dm.hypot(*(xy[-1] - xy[0])):.3f} m from its start")
        xy, heading, kappa = xy[:-1], heading[:-1], kappa[:-1]
        kappa[0] = ks[-1] if len(ks) > 1 else 0.0
    seg_len = dm.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    length = float(s[-1] + (dm.hypot(*(xy[0] - xy[-1])) if closed else 0.0))
    return CentrePath(xy, heading, kappa, s, length, closed)


def fillet_polygon(vertices_xy_m: np.ndarray, radii_m: np.ndarray, step_m: float = 0.25) -> CentrePath:
    """A closed path along a polygon's edges with each corner rounded by an arc of the given radius.
    The path starts on edge 0 where vertex 0's arc ends. Raises ValueError when two arcs need more of
    an edge than it has."""
    v = np.asarray(vertices_xy_m, dtype=float)
    n = len(v)
    d_out = np.roll(v, -1, axis=0) - v
    edge_len = dm.hypot(*d_out.T)
    d_out = d_out / edge_len[:, None]
    d_in = np.roll(d_out, 1, axis=0)
    turn = dm.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], (d_in * d_out).sum(1))
    tangent = np.asarray(radii_m, dtype=float) * dm.tan(np.abs(turn) / 2.0)
    spare = edge_len - tangent - np.roll(tangent, -1)
    if (spare < -1e-9).any():
        raise ValueError("corner arcs overlap on an edge")
    segments: list[Segment] = []
    for i in range(n):  # edge i's straight, then the arc at vertex i+1
        nxt = (i + 1) % n
        segments.append(Straight(max(0.0, float(spare[i]))))
        segments.append(Arc(float(radii_m[nxt]), float(turn[nxt])))
    start = v[0] + d_out[0] * tangent[0]
    yaw = dm.arctan2(d_out[0, 1], d_out[0, 0])
    return turtle_path((float(start[0]), float(start[1])), yaw, segments, step_m=step_m, closed=True)


# ------------------------------------------------------------------------------------- cone layout


@dataclass(frozen=True)
class ConeSpacing:
    """FS-like cone spacing along a boundary (FS rules: at most 5 m, closer in corners)."""

    max_m: float = 5.0
    min_m: float = 1.5
    angle_per_cone_rad: float = 0.4  # in a corner of boundary radius r: one cone every r * this

    def spacing_m(self, boundary_curvature_per_m: np.ndarray) -> np.ndarray:
        k = np.abs(boundary_curvature_per_m)
        with np.errstate(divide="ignore"):
            sp = np.where(k > 1e-9, self.angle_per_cone_rad / np.maximum(k, 1e-12), self.max_m)
        return np.clip(sp, self.min_m, self.max_m)


@dataclass
class Boundary:
    """One side of the track, densely sampled: points, arc length (m) and curvature (1/m)."""

    xy_m: np.ndarray
    s_m: np.ndarray
    curvature_per_m: np.ndarray
    length_m: float
    closed: bool

    def point_at(self, s_m: np.ndarray) -> np.ndarray:
        s = np.asarray(s_m, dtype=float)
        if self.closed:
            s = np.mod(s, self.length_m)
            xs = np.concatenate([self.xy_m[:, 0], self.xy_m[:1, 0]])
            ys = np.concatenate([self.xy_m[:, 1], self.xy_m[:1, 1]])
            ss = np.concatenate([self.s_m, [self.length_m]])
        else:
            xs, ys, ss = self.xy_m[:, 0], self.xy_m[:, 1], self.s_m
        return np.column_stack([np.interp(s, ss, xs), np.interp(s, ss, ys)])


def offset_boundary(path: CentrePath, offset_m: np.ndarray | float) -> Boundary:
    """The curve ``offset_m`` to the left of the path (negative: to the right). Its curvature is the
    path's, corrected for the offset: k / (1 - k d)."""
    d = np.broadcast_to(np.asarray(offset_m, dtype=float), path.s_m.shape)
    normal = np.column_stack([-dm.sin(path.heading_rad), dm.cos(path.heading_rad)])
    xy = path.xy_m + normal * d[:, None]
    k = path.curvature_per_m
    denom = 1.0 - k * d
    if (denom <= 0.05).any():
        raise ValueError("offset larger than the turn radius: the boundary folds over itself")
    kb = k / denom
    seg = dm.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s[-1] + (dm.hypot(*(xy[0] - xy[-1])) if path.closed else 0.0))
    return Boundary(xy, s, kb, length, path.closed)


def place_cones(boundary: Boundary, s_from_m: float, s_to_m: float, n_cones: int | None = None,
                spacing: ConeSpacing = ConeSpacing()) -> np.ndarray:
    """Cones strictly between arc lengths ``s_from_m`` and ``s_to_m`` along the boundary (which are
    themselves occupied, e.g. by big orange cones, or are open ends), evenly spaced in "cone density"
    (1 / local spacing), so corners get more. ``n_cones`` None: as few as keep every gap within the local
    spacing; a number: exactly that many (ValueError when that leaves a gap over ``spacing.max_m``). On a
    closed boundary ``s_to_m`` may wrap past the end."""
    s_from, s_to = float(s_from_m), float(s_to_m)
    if boundary.closed and s_to <= s_from:
        s_to += boundary.length_m
    if s_to <= s_from:
        raise ValueError("empty interval")
    n_samples = max(8, int(math.ceil((s_to - s_from) / 0.1)))
    s = np.linspace(s_from, s_to, n_samples + 1)
    ss = np.mod(s, boundary.length_m) if boundary.closed else s
    src_s = boundary.s_m
    src_k = boundary.curvature_per_m
    if boundary.closed:
        src_s = np.concatenate([src_s, [boundary.length_m]])
        src_k = np.concatenate([src_k, src_k[:1]])
    # curvature is piecewise constant (lines and arcs): take the sample's own value, not a blend
    idx = np.clip(np.searchsorted(src_s, ss, side="left"), 0, len(src_k) - 1)  # sample i: segment ending at i
    density = 1.0 / spacing.spacing_m(src_k[idx])
    u = np.concatenate([[0.0], np.cumsum((density[1:] + density[:-1]) / 2.0 * np.diff(s))])
    if n_cones is None:
        n_cones = max(0, int(math.ceil(u[-1] - 1e-9)) - 1)
    if n_cones < 0:
        raise ValueError("n_cones must be >= 0")
    targets = u[-1] * np.arange(1, n_cones + 1) / (n_cones + 1)
    s_cones = np.interp(targets, u, s)
    pts = boundary.point_at(s_cones)
    ends = boundary.point_at(np.array([s_from, s_to]))
    chain = np.vstack([ends[:1], pts, ends[1:]])
    gaps = dm.hypot(*np.diff(chain, axis=0).T)
    if len(gaps) and gaps.max() > spacing.max_m + 1e-6:
        raise ValueError(f"{n_cones} cones leave a gap of {gaps.max():.2f} m (> {spacing.max_m} m)")
    return pts


def natural_cone_count(boundary: Boundary, s_from_m: float, s_to_m: float,
                       spacing: ConeSpacing = ConeSpacing()) -> int:
    return len(place_cones(boundary, s_from_m, s_to_m, None, spacing))


# ------------------------------------------------------------------------------------- validation


def min_clearance_m(xy_m: np.ndarray, closed: bool, min_separation_m: float, step_m: float = 1.0) -> float:
    """Smallest distance between two points of the line that are more than ``min_separation_m`` apart
    along it (the distance between parts of the track that are not neighbours)."""
    pts = resample_polyline(xy_m, step_m, closed)
    n = len(pts)
    seg = dm.hypot(*np.diff(np.vstack([pts, pts[:1]]) if closed else pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])[:n]
    total = float(seg.sum())
    best = math.inf
    chunk = max(1, 2_000_000 // max(1, n))
    for i0 in range(0, n, chunk):
        si = s[i0:i0 + chunk, None]
        sep = np.abs(si - s[None, :])
        if closed:
            sep = np.minimum(sep, total - sep)
        d = dm.hypot(*(pts[i0:i0 + chunk, None, :] - pts[None, :, :]).transpose(2, 0, 1))
        d = np.where(sep > min_separation_m, d, np.inf)
        best = min(best, float(d.min()))
    return best


@dataclass(frozen=True)
class GenParams:
    """What a generated track must satisfy, and the shape knobs."""

    min_radius_m: float = 4.5  # centre line; the FS hairpin (9 m outside diameter) with margin
    max_radius_m: float = 40.0  # corner arcs are drawn from [min, max] (log-uniform), then shrunk to fit
    width_min_m: float = 3.0
    width_max_m: float = 5.0
    boundary_gap_m: float = 3.0  # cones of two parts of the track are at least this far apart
    corner_every_m: float = 35.0  # about one polygon corner per this much track
    radius_jitter: float = 0.5  # vertex radius drawn from [1 - j, 1 + j] x the mean radius
    aspect_max: float = 2.0  # the loop is stretched by up to this ratio along a random axis
    big_orange_offset_m: float = 1.0  # big orange cones at +-this along the track from the start line
    max_attempts: int = 40
    spacing: ConeSpacing = ConeSpacing()


def _width_profile(rng: np.random.Generator, s_m: np.ndarray, length_m: float, p: GenParams) -> np.ndarray:
    """A smooth width along the track within [min, max]: a few low harmonics of random phase."""
    n_harm = 3
    a = rng.normal(size=n_harm) / np.arange(1, n_harm + 1)
    phase = rng.uniform(0, 2 * math.pi, size=n_harm)
    theta = 2 * math.pi * s_m / length_m
    f = sum(a[i] * dm.cos((i + 1) * theta + phase[i]) for i in range(n_harm))
    span = float(f.max() - f.min())
    f = (f - f.min()) / span if span > 1e-9 else np.full_like(f, 0.5)
    return p.width_min_m + (p.width_max_m - p.width_min_m) * f


def _candidate_path(rng: np.random.Generator, length_m: float, p: GenParams) -> CentrePath:
    n_vert = max(6, int(round(length_m / p.corner_every_m)))
    # vertex angles: evenly spread, jittered by up to 40 % of a step (stay sorted: star-shaped polygon)
    step = 2 * math.pi / n_vert
    theta = np.arange(n_vert) * step + rng.uniform(-0.4, 0.4, size=n_vert) * step
    radius = 1.0 + rng.uniform(-p.radius_jitter, p.radius_jitter, size=n_vert)
    unit = np.column_stack([radius * dm.cos(theta), radius * dm.sin(theta)])
    aspect = rng.uniform(1.0, p.aspect_max)
    axis = rng.uniform(0, math.pi)
    rot = np.array([[dm.cos(axis), -dm.sin(axis)], [dm.sin(axis), dm.cos(axis)]])
    unit = unit @ rot.T
    unit = unit @ np.diag([aspect, 1.0])
    unit = unit @ rot
    radii_frac = rng.uniform(0.0, 1.0, size=n_vert)
    radii = p.min_radius_m * (p.max_radius_m / p.min_radius_m) ** radii_frac
    perim = float(dm.hypot(*np.diff(np.vstack([unit, unit[:1]]), axis=0).T).sum())
    scale = length_m / perim
    for _ in range(6):  # the arcs cut corners: grow the polygon until the path has the length asked
        unit, radii, r = _fit_radii(unit, radii, scale, p.min_radius_m)
        path = fillet_polygon(unit * scale, r)
        scale *= length_m / path.length_m
    unit, radii, r = _fit_radii(unit, radii, scale, p.min_radius_m)
    return fillet_polygon(unit * scale, r)


def _fit_radii(unit: np.ndarray, radii_m: np.ndarray, scale: float, min_radius_m: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shrink corner radii until neighbouring arcs fit on their shared edge. A corner that cannot keep
    the minimum radius (too sharp for its edges) is taken out of the polygon (which stays star-shaped)
    and the rest refitted. Returns the polygon kept, its wanted radii and the radii that fit."""
    unit, radii_m = unit.copy(), np.array(radii_m, dtype=float)
    while len(unit) >= 5:
        v = unit * scale
        d_out = np.roll(v, -1, axis=0) - v
        edge_len = dm.hypot(*d_out.T)
        d_out = d_out / edge_len[:, None]
        d_in = np.roll(d_out, 1, axis=0)
        turn = dm.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], (d_in * d_out).sum(1))
        tan_half = dm.tan(np.minimum(np.abs(turn), math.radians(179)) / 2.0)
        r = radii_m.copy()
        for _ in range(60):
            t = r * tan_half
            need = t + np.roll(t, -1)
            over = need > edge_len * 0.999
            if not over.any():
                break
            f = np.where(over, edge_len * 0.999 / np.maximum(need, 1e-12), 1.0)
            r = r * np.minimum(f, np.roll(f, 1))
        bad = (r < min_radius_m - 1e-9) | (np.abs(turn) > math.radians(170))
        if not bad.any():
            return unit, radii_m, r
        # Neighbouring corners share an edge and so are often shrunk by the same factor: a tie that the
        # last bits would break. The ratio is in (0, 1]: compare it on a 1e-9 grid, so a tie is a tie
        # (the lowest index wins) on every machine.
        ratio = np.rint(r / np.maximum(radii_m, 1e-9) * 1e9)
        worst = int(np.argmin(np.where(bad, ratio, np.inf)))
        unit = np.delete(unit, worst, axis=0)
        radii_m = np.delete(radii_m, worst)
    raise ValueError("too few corners left after dropping the ones too sharp to round")


def _validate(path: CentrePath, width_m: np.ndarray, p: GenParams) -> None:
    k = np.abs(path.curvature_per_m)
    if k.max() > 1.0 / p.min_radius_m + 1e-6:
        raise ValueError(f"turn radius {1.0 / k.max():.2f} m below {p.min_radius_m} m")
    coarse = resample_polyline(path.xy_m, 2.0, True)
    if polyline_self_intersections(coarse, True):
        raise ValueError("centre line crosses itself")
    need = p.width_max_m + p.boundary_gap_m
    # parts closer along the track than a half circle of diameter `need` are neighbours, not a conflict
    if min_clearance_m(path.xy_m, True, math.pi * need / 2.0 + 1.0) < need:
        raise ValueError("two parts of the track come closer than the clearance")


def _build_track(path: CentrePath, width_m: np.ndarray, p: GenParams, n_cones: int | None, name: str) -> Track:
    left = offset_boundary(path, width_m / 2.0)
    right = offset_boundary(path, -width_m / 2.0)
    off = p.big_orange_offset_m
    cones: list[np.ndarray] = []
    tags: list[str] = []
    nat_left = natural_cone_count(left, off, left.length_m - off, p.spacing)
    nat_right = natural_cone_count(right, off, right.length_m - off, p.spacing)
    if n_cones is None:
        n_left, n_right = nat_left, nat_right
    else:
        n_lr = n_cones - 4
        if n_lr < nat_left + nat_right:
            raise ValueError(f"{n_cones} cones are too few for {path.length_m:.0f} m of track")
        n_left = int(round(n_lr * nat_left / (nat_left + nat_right)))
        n_right = n_lr - n_left
    for b, n, tag in ((left, n_left, "blue"), (right, n_right, "yellow")):
        cones.append(b.point_at(np.array([off, b.length_m - off])))
        tags.extend(["big_orange", "big_orange"])
        cones.append(place_cones(b, off, b.length_m - off, n, p.spacing))
        tags.extend([tag] * n)
    xy = np.vstack(cones)
    start = (float(path.xy_m[0, 0]), float(path.xy_m[0, 1]), float(path.heading_rad[0]))
    return Track(name=name, cones_xy_m=xy, tags=tags, car_start=start, closed=True,
                 meta={"centre_xy_m": path.xy_m.copy(), "centre_length_m": path.length_m,
                       "width_m": width_m.copy()})


def _start_on_straight(path: CentrePath, width_m: np.ndarray) -> tuple[CentrePath, np.ndarray]:
    """Roll the path so it starts at the middle of its longest straight (where the start line goes)."""
    straight = np.abs(path.curvature_per_m) < 1e-9
    n = len(straight)
    if straight.all() or not straight.any():
        return path, width_m
    order = np.roll(np.arange(n), -int(np.argmin(straight)))  # begin on a curve: no run wraps round
    m = straight[order]
    best_len, best_mid = 0, 0
    i = 0
    while i < n:
        if m[i]:
            j = i
            while j < n and m[j]:
                j += 1
            if j - i > best_len:
                best_len, best_mid = j - i, int(order[i + (j - i) // 2])
            i = j
        else:
            i += 1
    xy = np.roll(path.xy_m, -best_mid, axis=0)
    h = np.roll(path.heading_rad, -best_mid)
    k = np.roll(path.curvature_per_m, -best_mid)
    seg = dm.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return CentrePath(xy, h, k, s, path.length_m, True), np.roll(width_m, -best_mid)


def _length_for_cones(n_cones: int, p: GenParams) -> float:
    # both sides at ~4.3 m a cone on average: ~2 cones per 4.3 m of track
    return max(80.0, (n_cones - 4) * 4.3 / 2.0)


def generate(seed: int, n_cones: int | None = None, length_m: float | None = None,
             rng: np.random.Generator | None = None, params: GenParams = GenParams()) -> Track:
    """A closed FS-like track. ``length_m``: the centre line's length; ``n_cones``: the total number of
    cones (blue + yellow + 4 big orange), met exactly; both: that length with that many cones; neither:
    500 m. ``rng`` given: sub-seeds come from it; otherwise from ``seed``. Deterministic: the same seed
    (or generator state) and arguments give the same track. Raises TrackGenError when no attempt gives a
    valid track."""
    p = params
    if n_cones is not None and n_cones < 40:
        raise TrackGenError(f"n_cones={n_cones}: a loop needs at least 40 cones")
    if length_m is not None and length_m < 80.0:
        raise TrackGenError(f"length_m={length_m}: a loop needs at least 80 m")
    if rng is None:
        rng = np.random.default_rng(seed)
    base = int(rng.integers(0, 2**63 - 1))
    target_len = length_m if length_m is not None else (_length_for_cones(n_cones, p) if n_cones else 500.0)
    reasons: list[str] = []
    for attempt in range(p.max_attempts):
        sub = np.random.default_rng(np.random.SeedSequence([base, attempt]))
        try:
            shape_rng_state = sub.bit_generator.state
            length = target_len
            for _ in range(8):  # for a cone count: same shape, rescaled until the natural count fits
                sub.bit_generator.state = shape_rng_state
                path = _candidate_path(sub, length, p)
                width = _width_profile(sub, path.s_m, path.length_m, p)
                if n_cones is None or length_m is not None:
                    break
                left = offset_boundary(path, width / 2.0)
                right = offset_boundary(path, -width / 2.0)
                off = p.big_orange_offset_m
                nat = (natural_cone_count(left, off, left.length_m - off, p.spacing)
                       + natural_cone_count(right, off, right.length_m - off, p.spacing) + 4)
                if 0.93 * n_cones <= nat <= n_cones:
                    break
                length *= 0.97 * n_cones / nat
            else:
                raise ValueError("could not fit the cone count")
            path, width = _start_on_straight(path, width)
            _validate(path, width, p)
            name = f"gen_s{seed}_" + (f"n{n_cones}" if n_cones is not None else f"l{int(round(path.length_m))}")
            track = _build_track(path, width, p, n_cones, name)
            if sub.uniform() < 0.5:  # clockwise half the time
                track = _reverse(track, path, width)
            track.meta.update({"seed": seed, "attempt": attempt, "generator": "harness.trackgen",
                               "params": asdict(p)})
            return track
        except ValueError as e:
            reasons.append(f"attempt {attempt}: {e}")
    raise TrackGenError(f"no valid track in {p.max_attempts} attempts (seed {seed}, n_cones {n_cones}, "
                        f"length_m {length_m}): " + "; ".join(reasons[-5:]))


def generate_finger(seed: int, finger_length_m: float = 80.0, gap_m: float = 9.0,
                    rng: np.random.Generator | None = None, params: GenParams = GenParams()) -> Track:
    """A closed track with a hairpin beside itself: the car passes beside track it drove earlier, well
    before it returns to the start (a test of lap-closure detection that must not close there).

    Counter-clockwise, starting in the middle of the bottom straight heading +x: 40 m on, a 90 deg left
    turn (r 30 m) into a "finger" going north for ``finger_length_m``, a 180 deg left hairpin of radius
    ``gap_m`` / 2 (>= the minimum turn radius, so ``gap_m`` >= 9 m), back south for ``finger_length_m``
    with its centre line ``gap_m`` beside the way out (the inner cones of the two legs, both blue,
    ``gap_m`` - width apart), a right turn (r 8 m) into a top straight heading -x 22 m above the bottom
    one (too far to see across), a U-turn of two left turns (r 11 m) and the bottom straight back to
    the start. Nothing is random but the width profile (``_width_profile``, from ``seed`` or ``rng``),
    so the shape is fixed and the cone layout follows the same FS habits as ``generate``. The track
    passes ``_validate`` (clearance ``width_max + boundary_gap`` between parts that are not neighbours).
    Raises TrackGenError when the parameters give no valid track."""
    p = params
    if gap_m / 2.0 < p.min_radius_m - 1e-9:
        raise TrackGenError(f"gap_m={gap_m}: the hairpin radius {gap_m / 2.0} m is below {p.min_radius_m} m")
    if finger_length_m < 10.0:
        raise TrackGenError(f"finger_length_m={finger_length_m}: too short")
    if rng is None:
        rng = np.random.default_rng(seed)
    r_in, r_out, r_u, s_on, s_back = 30.0, 8.0, 11.0, 40.0, 40.0  # r_out + 2 r_u = r_in: back to y = 0
    top_m = s_on + r_in - gap_m - r_out + s_back  # the top straight ends where the U-turn brings it to x = -s_back
    segments: list[Segment] = [Straight(s_on), Arc(r_in, math.pi / 2), Straight(finger_length_m),
                               Arc(gap_m / 2.0, math.pi), Straight(finger_length_m), Arc(r_out, -math.pi / 2),
                               Straight(top_m), Arc(r_u, math.pi / 2), Arc(r_u, math.pi / 2), Straight(s_back)]
    try:
        path = turtle_path((0.0, 0.0), 0.0, segments, closed=True)
        width = _width_profile(rng, path.s_m, path.length_m, p)
        _validate(path, width, p)
        track = _build_track(path, width, p, None, f"finger_s{seed}_f{int(round(finger_length_m))}_g{gap_m:g}")
    except ValueError as e:
        raise TrackGenError(f"finger track (seed {seed}, finger {finger_length_m} m, gap {gap_m} m): {e}") from None
    s_leg = s_on + r_in * math.pi / 2
    track.meta.update({"seed": seed, "generator": "harness.trackgen.generate_finger", "params": asdict(p),
                       "finger_length_m": finger_length_m, "gap_m": gap_m,
                       # along the centre line from the start: where the way out and the way back run
                       "finger_out_s_m": (s_leg, s_leg + finger_length_m),
                       "finger_back_s_m": (s_leg + finger_length_m + math.pi * gap_m / 2.0,
                                           s_leg + 2.0 * finger_length_m + math.pi * gap_m / 2.0)})
    return track


def _reverse(track: Track, path: CentrePath, width_m: np.ndarray) -> Track:
    """The same loop driven the other way: colours swap sides, the car turns round on the start line."""
    swap = {"blue": "yellow", "yellow": "blue"}
    tags = [swap.get(t, t) for t in track.tags]
    x, y, yaw = track.car_start
    centre = np.vstack([path.xy_m[:1], path.xy_m[:0:-1]])
    meta = dict(track.meta)
    meta["centre_xy_m"] = centre
    meta["width_m"] = np.concatenate([width_m[:1], width_m[:0:-1]])
    return Track(name=track.name, cones_xy_m=track.cones_xy_m, tags=tags,
                 car_start=(x, y, dm.arctan2(-dm.sin(yaw), -dm.cos(yaw))), closed=True, meta=meta)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.trackgen", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--cones", type=int, default=None, help="total cones (blue + yellow + 4 big orange)")
    ap.add_argument("--length", type=float, default=None, help="centre-line length, m")
    ap.add_argument("--out", type=Path, required=True, help="EUFS CSV to write")
    ap.add_argument("--plot", type=Path, default=None, help="also write a PNG of the track")
    args = ap.parse_args(argv)
    try:
        track = generate(args.seed, n_cones=args.cones, length_m=args.length)
    except TrackGenError as e:
        print(f"trackgen: {e}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_eufs_csv(track, args.out)
    counts = cone_counts(track)
    print(f"{args.out}: {len(track)} cones {counts}, centre line {track.meta['centre_length_m']:.1f} m, "
          f"attempt {track.meta['attempt']}")
    if args.plot is not None:
        plot_track(track, args.plot)
        print(f"{args.plot}: plot")
    return 0


def plot_track(track: Track, out_png: Path, centre_xy_m: np.ndarray | None = None) -> None:
    """A PNG of the cones (and a centre line, when given or known)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"blue": "tab:blue", "yellow": "gold", "orange": "darkorange", "big_orange": "red"}
    fig, ax = plt.subplots(figsize=(9, 9))
    for tag, c in colours.items():
        m = track.mask(tag)
        if m.any():
            ax.plot(*track.cones_xy_m[m].T, "o", color=c, ms=3, label=f"{tag} ({int(m.sum())})")
    line = centre_xy_m if centre_xy_m is not None else track.meta.get("centre_xy_m", track.line_xy_m)
    if line is not None:
        ax.plot(*np.asarray(line).T, "k-", lw=0.6, label="centre line")
    x, y, yaw = track.car_start
    ax.arrow(x, y, 3 * dm.cos(yaw), 3 * dm.sin(yaw), width=0.4, color="green", label="car_start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(track.name)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
