"""Track files: the EUFS CSV layout (docs/formats.md, "Track files"), the AMZ FSSIM YAML layout, an optional
driving line beside a track, and the track's centre line (from the driving line, or inferred from the cones).

Formats
- EUFS CSV: ``tag,x,y,direction,x_variance,y_variance,xy_covariance``, one cone a row; tags in
  :data:`CONE_TAGS`, one ``car_start`` row (``direction`` = start yaw, rad). EUFS's own ``midpoint`` rows
  (centre-line hints, e.g. in its skidpad) are kept in ``Track.meta["midpoints_xy_m"]``, not as cones. A
  row repeating the header (files concatenated by hand, e.g. EUFS's track_created.csv) is skipped.
- FSSIM YAML (AMZ-Racing/fssim ``tracks_yaml``): ``cones_left`` -> blue, ``cones_right`` -> yellow,
  ``cones_orange`` -> orange, ``cones_orange_big`` -> big_orange, ``starting_pose_front_wing`` [x, y, yaw].
  FSSIM's start pose is the *front wing's* position; ours (docs/formats.md) is the centre of the rear axle,
  so the importer moves it back along the yaw by ``front_wing_to_rear_axle_m`` (default
  :data:`FSSIM_FRONT_WING_TO_REAR_AXLE_M`).
- Driving line ``<name>.line.csv``: ``x,y`` per row in driving order, loaded with its track.

Everything here is plain numpy; no global state.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness import detmath as dm

CONE_TAGS = ("blue", "yellow", "orange", "big_orange")
EUFS_HEADER = ("tag", "x", "y", "direction", "x_variance", "y_variance", "xy_covariance")
EUFS_MIDPOINT_TAG = "midpoint"

# FSSIM gives the front wing's pose; this is the distance from the rear axle's centre to the front wing's
# leading edge of an FS car: wheelbase ~1.53 m (FSSIM's car, and the rules' 1.525 m minimum) plus ~0.67 m
# from the front axle to the wing tip (0.23 m tyre radius + the rules' 0.70 m wing overhang allowance,
# trimmed to a typical car). An estimate: pass your car's figure to load_fssim_yaml when you know it.
FSSIM_FRONT_WING_TO_REAR_AXLE_M = 2.2
FSSIM_CONE_KEYS = {
    "cones_left": "blue",
    "cones_right": "yellow",
    "cones_orange": "orange",
    "cones_orange_big": "big_orange",
}

# Centre-line inference tunables (see centerline()).
_TURN_PENALTY = 1.5  # nearest-neighbour walk: a step turning by angle a costs distance * (1 + k (1 - cos a))
_MIN_MAX_STEP_M = 6.0  # a walk never stops for a gap shorter than this
_MAX_STEP_FACTOR = 3.0  # ... nor for one shorter than this many median cone spacings
_SMOOTH_WINDOW_M = 2.0  # moving-average window along the centre line
_DUPLICATE_CONE_M = 1e-3  # cones of one colour closer than this are one cone (EUFS skidpad lists one twice)
_PREPEND_START_MAX_M = 30.0  # open track: join car_start to the line when it is at most this far behind
_NORMAL_BASE_M = 1.5  # a boundary's normal is taken across +-this much of it
_BISECTION_STEPS = 12  # finding the equidistant point along a normal: brackets of a few metres -> ~1 mm
_AGREE_M = 0.5  # the two sides' centre estimates are averaged where they are this close


class TrackError(ValueError):
    """A track file that cannot be used; the message names the file and the line."""


@dataclass
class Track:
    """Cones in the world frame (metres), their tags, the start pose and an optional driving line."""

    name: str
    cones_xy_m: np.ndarray  # (N, 2) float64
    tags: list[str]  # len N, each in CONE_TAGS
    car_start: tuple[float, float, float]  # x_m, y_m, yaw_rad
    line_xy_m: np.ndarray | None = None  # (M, 2) driving line in driving order, or None
    attribution: str = ""
    closed: bool | None = None  # None: infer (loop if the centre line closes on itself)
    meta: dict = field(default_factory=dict)

    def mask(self, tag: str) -> np.ndarray:
        return np.array([t == tag for t in self.tags], dtype=bool)

    def __len__(self) -> int:
        return len(self.tags)


def cone_counts(track: Track) -> dict[str, int]:
    """Cones per tag, every tag of CONE_TAGS present (0 when absent)."""
    return {tag: int(sum(1 for t in track.tags if t == tag)) for tag in CONE_TAGS}


# --------------------------------------------------------------------------------------------- loading


def load_eufs_csv(path: str | Path, *, infer_missing_car_start: bool = False) -> Track:
    """Load an EUFS track CSV (and ``<stem>.line.csv`` beside it, when present).

    A file without a ``car_start`` row is an error unless ``infer_missing_car_start``: then the start is
    put between the first blue cone and its nearest yellow cone, facing along the blue boundary with
    yellow on the right, and ``meta["car_start_inferred"]`` is True.
    """
    path = Path(path)
    cones: list[tuple[float, float]] = []
    tags: list[str] = []
    midpoints: list[tuple[float, float]] = []
    start: tuple[float, float, float] | None = None
    start_lineno = 0
    with path.open(newline="") as f:
        reader = csv.reader(f)
        for lineno, row in enumerate(reader, start=1):
            if not row or all(not c.strip() for c in row):
                continue
            if row[0].strip() == "tag" and len(row) > 1 and row[1].strip() == "x":
                continue  # the header, or a repeat of it
            if len(row) < 3:
                raise TrackError(f"{path}:{lineno}: expected at least tag,x,y; got {row!r}")
            tag = row[0].strip()
            try:
                x, y = float(row[1]), float(row[2])
                direction = float(row[3]) if len(row) > 3 and row[3].strip() else 0.0
            except ValueError as e:
                raise TrackError(f"{path}:{lineno}: bad number: {e}") from None
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(direction)):
                raise TrackError(f"{path}:{lineno}: non-finite value in {row!r}")
            if tag == "car_start":
                if start is not None:
                    raise TrackError(f"{path}:{lineno}: a second car_start row (the first is on line {start_lineno})")
                start = (x, y, direction)
                start_lineno = lineno
            elif tag in CONE_TAGS:
                cones.append((x, y))
                tags.append(tag)
            elif tag == EUFS_MIDPOINT_TAG:
                midpoints.append((x, y))
            else:
                raise TrackError(f"{path}:{lineno}: unknown tag {tag!r} (expected one of {CONE_TAGS + ('car_start',)})")
    cones_xy = np.asarray(cones, dtype=float).reshape(-1, 2)
    meta: dict = {}
    if midpoints:
        meta["midpoints_xy_m"] = np.asarray(midpoints, dtype=float)
    if start is None:
        if not infer_missing_car_start:
            raise TrackError(f"{path}: no car_start row")
        start = _infer_car_start(cones_xy, tags, path)
        meta["car_start_inferred"] = True
    line = None
    line_path = path.with_suffix("").with_suffix(".line.csv") if path.suffix == ".csv" else None
    if line_path is not None and line_path.exists():
        line = load_line_csv(line_path)
    return Track(name=path.stem, cones_xy_m=cones_xy, tags=tags, car_start=start, line_xy_m=line, meta=meta)


def _infer_car_start(cones_xy: np.ndarray, tags: list[str], path: Path) -> tuple[float, float, float]:
    blue = cones_xy[[t == "blue" for t in tags]]
    yellow = cones_xy[[t == "yellow" for t in tags]]
    if len(blue) == 0 or len(yellow) == 0:
        raise TrackError(f"{path}: no car_start row, and no blue and yellow cones to infer one from")
    b = blue[0]
    y = yellow[int(np.argmin(dm.hypot(*(yellow - b).T)))]
    if len(blue) >= 2:  # along the blue boundary, towards the side that keeps yellow on the right
        others = blue[1:]
        along = others[int(np.argmin(dm.hypot(*(others - b).T)))] - b
        to_yellow = y - b
        if along[0] * to_yellow[1] - along[1] * to_yellow[0] > 0:
            along = -along
        yaw = dm.arctan2(along[1], along[0])
    else:
        across = b - y  # points to the car's left
        yaw = dm.arctan2(-across[0], across[1])  # the left vector rotated by -90 deg
    mid = (b + y) / 2.0
    return (float(mid[0]), float(mid[1]), yaw)


def load_line_csv(path: str | Path) -> np.ndarray:
    path = Path(path)
    pts: list[tuple[float, float]] = []
    with path.open(newline="") as f:
        for lineno, row in enumerate(csv.reader(f), start=1):
            if not row:
                continue
            if lineno == 1 and row[0].strip() == "x":
                continue
            try:
                pts.append((float(row[0]), float(row[1])))
            except (ValueError, IndexError):
                raise TrackError(f"{path}:{lineno}: expected x,y; got {row!r}") from None
    if len(pts) < 2:
        raise TrackError(f"{path}: a driving line needs at least 2 points")
    return np.asarray(pts, dtype=float)


def load_fssim_yaml(path: str | Path, *, front_wing_to_rear_axle_m: float = FSSIM_FRONT_WING_TO_REAR_AXLE_M) -> Track:
    """Load an AMZ FSSIM track YAML; the start pose becomes a rear-axle pose (see the module doc).

    ``meta`` keeps ``fssim_start_front_wing`` (the pose as written) and ``fssim_timekeeping_xy_m``
    (``tk_device``, the timing gate positions) when present.
    """
    import yaml  # PyYAML; imported here so the CSV side does not need it

    path = Path(path)
    try:
        root = yaml.compose(path.read_text(), Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise TrackError(f"{where}: not valid YAML: {getattr(e, 'problem', e)}") from None
    if not isinstance(root, yaml.MappingNode):
        line = root.start_mark.line + 1 if root is not None else 1
        raise TrackError(f"{path}:{line}: expected a mapping of cones_left, cones_right, ...")

    def number(node: yaml.Node) -> float:
        if not isinstance(node, yaml.ScalarNode):
            raise TrackError(f"{path}:{node.start_mark.line + 1}: expected a number")
        try:
            v = float(node.value)
        except ValueError:
            raise TrackError(f"{path}:{node.start_mark.line + 1}: bad number {node.value!r}") from None
        if not math.isfinite(v):
            raise TrackError(f"{path}:{node.start_mark.line + 1}: non-finite number {node.value!r}")
        return v

    def points(key: str, node: yaml.Node) -> list[tuple[float, float]]:
        if isinstance(node, yaml.ScalarNode) and node.value in ("", "null", "~", "[]"):
            return []
        if not isinstance(node, yaml.SequenceNode):
            raise TrackError(f"{path}:{node.start_mark.line + 1}: {key}: expected a list of [x, y]")
        out = []
        for item in node.value:
            if not isinstance(item, yaml.SequenceNode) or len(item.value) < 2:
                raise TrackError(f"{path}:{item.start_mark.line + 1}: {key}: expected [x, y]")
            out.append((number(item.value[0]), number(item.value[1])))
        return out

    cones: list[tuple[float, float]] = []
    tags: list[str] = []
    front_wing: tuple[float, float, float] | None = None
    meta: dict = {}
    for key_node, value_node in root.value:
        key = str(key_node.value)
        if key in FSSIM_CONE_KEYS:
            pts = points(key, value_node)
            cones.extend(pts)
            tags.extend([FSSIM_CONE_KEYS[key]] * len(pts))
        elif key == "starting_pose_front_wing":
            if not isinstance(value_node, yaml.SequenceNode) or len(value_node.value) != 3:
                raise TrackError(f"{path}:{value_node.start_mark.line + 1}: starting_pose_front_wing: "
                                 "expected [x, y, yaw]")
            x, y, yaw = (number(n) for n in value_node.value)
            front_wing = (x, y, yaw)
        elif key == "tk_device":
            meta["fssim_timekeeping_xy_m"] = np.asarray(points(key, value_node), dtype=float).reshape(-1, 2)
    if front_wing is None:
        raise TrackError(f"{path}: no starting_pose_front_wing")
    x, y, yaw = front_wing
    start = (x - front_wing_to_rear_axle_m * dm.cos(yaw), y - front_wing_to_rear_axle_m * dm.sin(yaw), yaw)
    meta["fssim_start_front_wing"] = front_wing
    meta["fssim_front_wing_to_rear_axle_m"] = front_wing_to_rear_axle_m
    return Track(name=path.stem, cones_xy_m=np.asarray(cones, dtype=float).reshape(-1, 2), tags=tags,
                 car_start=start, meta=meta)


def load_track(path: str | Path, **kwargs: Any) -> Track:
    """Load a track by its suffix: ``.csv`` EUFS (:func:`load_eufs_csv`), ``.yaml``/``.yml`` FSSIM
    (:func:`load_fssim_yaml`); keyword arguments go to that loader."""
    path = Path(path)
    suffix = path.suffix.lower()
    if path.name.lower().endswith(".line.csv"):
        raise TrackError(f"{path}: this is a driving line; load the track file beside it")
    if suffix == ".csv":
        return load_eufs_csv(path, **kwargs)
    if suffix in (".yaml", ".yml"):
        return load_fssim_yaml(path, **kwargs)
    raise TrackError(f"{path}: unknown track format {suffix!r} (expected .csv EUFS or .yaml FSSIM)")


def save_eufs_csv(track: Track, path: str | Path) -> None:
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(EUFS_HEADER)
        for (x, y), tag in zip(track.cones_xy_m, track.tags):
            w.writerow([tag, f"{x:.4f}", f"{y:.4f}", "0.0", "0.0", "0.0", "0.0"])
        for x, y in track.meta.get("midpoints_xy_m", np.zeros((0, 2))):
            w.writerow([EUFS_MIDPOINT_TAG, f"{x:.4f}", f"{y:.4f}", "0.0", "0.0", "0.0", "0.0"])
        sx, sy, syaw = track.car_start
        w.writerow(["car_start", f"{sx:.4f}", f"{sy:.4f}", f"{syaw:.6f}", "0.0", "0.0", "0.0"])
    if track.line_xy_m is not None:
        line_path = path.with_suffix("").with_suffix(".line.csv")
        with line_path.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(("x", "y"))
            for x, y in track.line_xy_m:
                w.writerow([f"{x:.4f}", f"{y:.4f}"])


# ------------------------------------------------------------------------------------ polyline geometry


def _closed_ext(xy: np.ndarray, closed: bool) -> np.ndarray:
    return np.vstack([xy, xy[:1]]) if closed else xy


def _drop_repeats(xy: np.ndarray, closed: bool, tol_m: float = 1e-9) -> np.ndarray:
    keep = np.ones(len(xy), dtype=bool)
    if len(xy) > 1:
        keep[1:] = dm.hypot(*np.diff(xy, axis=0).T) > tol_m
    out = xy[keep]
    if closed and len(out) > 1 and dm.hypot(*(out[-1] - out[0])) <= tol_m:
        out = out[:-1]
    return out


def polyline_length_m(xy: np.ndarray, closed: bool = False) -> float:
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 2:
        return 0.0
    return float(dm.hypot(*np.diff(_closed_ext(xy, closed), axis=0).T).sum())


def resample_polyline(xy: np.ndarray, spacing_m: float, closed: bool = False) -> np.ndarray:
    """Points evenly spaced by arc length (spacing as near ``spacing_m`` as divides the length). An open
    polyline keeps both end points; a closed one does not repeat its first point at the end."""
    if spacing_m <= 0:
        raise ValueError("spacing_m must be > 0")
    xy = _drop_repeats(np.asarray(xy, dtype=float), closed)
    if len(xy) < 2:
        return xy.copy()
    ext = _closed_ext(xy, closed)
    s = np.concatenate([[0.0], np.cumsum(dm.hypot(*np.diff(ext, axis=0).T))])
    total = s[-1]
    if closed:
        n = max(3, int(round(total / spacing_m)))
        t = np.arange(n) * (total / n)
    else:
        n = max(1, int(round(total / spacing_m)))
        t = np.linspace(0.0, total, n + 1)
    return np.column_stack([np.interp(t, s, ext[:, 0]), np.interp(t, s, ext[:, 1])])


def _closest_on_segments(q: np.ndarray, a: np.ndarray, ab: np.ndarray, seg_len: np.ndarray, s0: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    seg_len2 = np.maximum(seg_len**2, 1e-18)
    out_p = np.empty_like(q)
    out_s = np.empty(len(q))
    out_d = np.empty(len(q))
    chunk = max(1, 1_000_000 // max(1, len(a)))
    for i in range(0, len(q), chunk):
        qc = q[i:i + chunk]
        t = np.clip(((qc[:, None, :] - a[None]) * ab[None]).sum(-1) / seg_len2[None], 0.0, 1.0)
        p = a[None] + t[..., None] * ab[None]
        d2 = ((qc[:, None, :] - p) ** 2).sum(-1)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(qc))
        out_p[i:i + chunk] = p[rows, j]
        out_s[i:i + chunk] = s0[j] + t[rows, j] * seg_len[j]
        out_d[i:i + chunk] = np.sqrt(d2[rows, j])
    return out_p, out_s, out_d


def closest_points_on_polyline(query_xy: np.ndarray, poly_xy: np.ndarray, closed: bool = False
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query point: the closest point on the polyline, its arc length from the polyline's start
    (m) and its distance (m). Exact; large inputs are split into square tiles of queries, each checked
    only against the segments that can hold its nearest point (triangle inequality from the tile's
    centre)."""
    q = np.asarray(query_xy, dtype=float).reshape(-1, 2)
    ext = _closed_ext(np.asarray(poly_xy, dtype=float), closed)
    if len(ext) == 1:
        d = dm.hypot(*(q - ext[0]).T)
        return np.repeat(ext[:1], len(q), axis=0), np.zeros(len(q)), d
    a = ext[:-1]
    ab = ext[1:] - a
    seg_len = dm.hypot(*ab.T)
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    if len(q) * len(a) <= 200_000:
        return _closest_on_segments(q, a, ab, seg_len, s0)
    tile_m = 25.0
    keys = np.floor(q / tile_m).astype(np.int64)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    sk = keys[order]
    breaks = np.flatnonzero((np.diff(sk, axis=0) != 0).any(axis=1)) + 1
    out_p = np.empty_like(q)
    out_s = np.empty(len(q))
    out_d = np.empty(len(q))
    half_diag = tile_m * math.sqrt(2.0) / 2.0
    seg_len2 = np.maximum(seg_len**2, 1e-18)
    for idx in np.split(order, breaks):
        centre = (keys[idx[0]] + 0.5) * tile_m
        t = np.clip(((centre - a) * ab).sum(-1) / seg_len2, 0.0, 1.0)
        dc = dm.hypot(*(centre - (a + t[:, None] * ab)).T)
        cand = np.flatnonzero(dc <= dc.min() + 2.0 * half_diag + 1e-9)
        p, s, d = _closest_on_segments(q[idx], a[cand], ab[cand], seg_len[cand], s0[cand])
        out_p[idx], out_s[idx], out_d[idx] = p, s, d
    return out_p, out_s, out_d


def polyline_self_intersections(xy: np.ndarray, closed: bool = False) -> list[tuple[int, int]]:
    """Index pairs (i, j), i < j, of non-adjacent segments that cross (segment k runs from point k to
    k+1, the last of a closed polyline back to point 0). Touching end to end does not count."""
    ext = _closed_ext(np.asarray(xy, dtype=float), closed)
    a, b = ext[:-1], ext[1:]
    n = len(a)
    if n < 3:
        return []

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    lo, hi = np.minimum(a, b), np.maximum(a, b)
    pairs: list[tuple[int, int]] = []
    chunk = max(1, 4_000_000 // n)
    for i0 in range(0, n, chunk):
        ii = np.arange(i0, min(n, i0 + chunk))
        ai, bi = a[ii][:, None], b[ii][:, None]
        # bounding boxes first, then the exact orientation test
        box = ((lo[ii][:, None, 0] <= hi[None, :, 0]) & (lo[None, :, 0] <= hi[ii][:, None, 0])
               & (lo[ii][:, None, 1] <= hi[None, :, 1]) & (lo[None, :, 1] <= hi[ii][:, None, 1]))
        jj = np.arange(n)[None, :]
        later = jj > ii[:, None] + 1
        if closed:
            later &= ~((ii[:, None] == 0) & (jj == n - 1))
        cand_i, cand_j = np.nonzero(box & later)
        if cand_i.size == 0:
            continue
        p1, p2 = ai[cand_i, 0], bi[cand_i, 0]
        q1, q2 = a[cand_j], b[cand_j]
        o1, o2 = orient(p1, p2, q1), orient(p1, p2, q2)
        o3, o4 = orient(q1, q2, p1), orient(q1, q2, p2)
        hit = (o1 * o2 < 0) & (o3 * o4 < 0)
        pairs.extend((int(ii[x]), int(y)) for x, y in zip(cand_i[hit], cand_j[hit]))
    return pairs


def polylines_cross(a_xy: np.ndarray, b_xy: np.ndarray, closed: bool = False) -> bool:
    """True when a segment of one polyline properly crosses a segment of the other."""
    a = _closed_ext(np.asarray(a_xy, dtype=float), closed)
    b = _closed_ext(np.asarray(b_xy, dtype=float), closed)
    if len(a) < 2 or len(b) < 2:
        return False
    p1, p2 = a[:-1][:, None], a[1:][:, None]
    q1, q2 = b[:-1][None], b[1:][None]

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    hit = (orient(p1, p2, q1) * orient(p1, p2, q2) < 0) & (orient(q1, q2, p1) * orient(q1, q2, p2) < 0)
    return bool(hit.any())


def polyline_heading_rad(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Heading of the polyline at each point (central differences; one-sided at open ends)."""
    xy = np.asarray(xy, dtype=float)
    if closed:
        d = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    else:
        d = np.gradient(xy, axis=0)
    return dm.arctan2(d[:, 1], d[:, 0])


def _moving_average(xy: np.ndarray, window_pts: int, closed: bool) -> np.ndarray:
    if window_pts < 2 or len(xy) < 3:
        return xy.copy()
    half = min(window_pts // 2, (len(xy) - 1) // 2)
    if half < 1:
        return xy.copy()
    if closed:
        padded = np.vstack([xy[-half:], xy, xy[:half]])
    else:  # odd reflection about the end points keeps each end where it is and its direction
        head = 2 * xy[0] - xy[half:0:-1]
        tail = 2 * xy[-1] - xy[-2:-half - 2:-1]
        padded = np.vstack([head, xy, tail])
    k = 2 * half + 1
    c = np.cumsum(np.vstack([np.zeros((1, 2)), padded]), axis=0)
    return (c[k:] - c[:-k]) / k


# ----------------------------------------------------------------------------------- centre line


@dataclass
class _Boundary:
    xy_m: np.ndarray  # (K, 2) cones in driving order
    closed: bool
    n_cones: int  # cones of this side offered (after de-duplication)


def _dedupe(xy: np.ndarray) -> np.ndarray:
    """Drop repeated cones (same position to ~1 mm), keeping the first of each."""
    if len(xy) == 0:
        return xy
    keys = np.round(xy / _DUPLICATE_CONE_M).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return xy[np.sort(first)]


def _max_step_m(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return _MIN_MAX_STEP_M
    d = dm.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return max(_MIN_MAX_STEP_M, _MAX_STEP_FACTOR * float(np.median(d.min(axis=1))))


def _order_cones(xy: np.ndarray, start: tuple[float, float, float]) -> _Boundary:
    """Walk the cones of one side from the start in the start's direction: each step goes to the unvisited
    cone of least distance * (1 + k (1 - cos turn)), and the walk stops at a gap over the max step.
    Cones it skipped are then put in where they lengthen the chain least (if within the max step)."""
    xy = _dedupe(np.asarray(xy, dtype=float).reshape(-1, 2))
    n = len(xy)
    if n == 0:
        return _Boundary(xy, False, 0)
    sx, sy, syaw = start
    heading = np.array([dm.cos(syaw), dm.sin(syaw)])
    rel = xy - np.array([sx, sy])
    dist = dm.hypot(*rel.T)
    ahead = rel @ heading >= -0.5  # 0.5 m slack: a cone abeam of the car is "ahead"
    first = int(np.flatnonzero(ahead)[np.argmin(dist[ahead])]) if ahead.any() else int(np.argmin(dist))
    max_step = _max_step_m(xy)
    used = np.zeros(n, dtype=bool)
    used[first] = True
    chain = [first]
    prev_dir = heading
    while not used.all():
        d = xy - xy[chain[-1]]
        dn = dm.hypot(*d.T)
        cos_turn = (d @ prev_dir) / np.maximum(dn, 1e-12)
        cost = np.where(used, np.inf, dn * (1.0 + _TURN_PENALTY * (1.0 - cos_turn)))
        j = int(np.argmin(cost))
        if dn[j] > max_step:
            break
        used[j] = True
        chain.append(j)
        prev_dir = d[j] / dn[j]
    gap_m = dm.hypot(*(xy[chain[-1]] - xy[chain[0]]))
    closed = len(chain) >= 4 and gap_m <= max_step and gap_m < 0.3 * polyline_length_m(xy[chain])
    # cheapest insertion of the cones the walk skipped
    changed = True
    while changed and not used.all():
        changed = False
        pts = xy[chain]
        ext = _closed_ext(pts, closed)
        seg = dm.hypot(*np.diff(ext, axis=0).T)
        for c in np.flatnonzero(~used):
            da = dm.hypot(*(ext[:-1] - xy[c]).T)
            db = dm.hypot(*(ext[1:] - xy[c]).T)
            extra = da + db - seg
            options: list[tuple[float, str, int]] = []
            if len(extra):
                options.append((float(np.min(extra)), "mid", int(np.argmin(extra))))
            if not closed:
                options.append((float(dm.hypot(*(pts[0] - xy[c]))), "head", 0))
                options.append((float(dm.hypot(*(pts[-1] - xy[c]))), "tail", 0))
            extra_m, where, k = min(options)
            if extra_m > max_step:
                continue
            if where == "mid":
                chain.insert(k + 1, int(c))
            elif where == "head":
                chain.insert(0, int(c))
            else:
                chain.append(int(c))
            used[c] = True
            changed = True
            break
    return _Boundary(xy[chain], closed, n)


def _equidistant_along_normals(side: np.ndarray, other: np.ndarray, closed: bool, step_m: float,
                               toward_right: bool) -> np.ndarray:
    """Densify one boundary; from each point, go along the boundary's normal (towards the other side)
    to where the distances to the two boundaries are equal. Points whose ray finds no such place are
    dropped. Following normals keeps the result in the boundary's order, and being equidistant puts it
    on the centre line even where the track is wide and round (pairing a hairpin's inner apex with the
    nearest point of the outer side would not)."""
    d = resample_polyline(side, step_m, closed)
    if len(d) < 2:
        return d
    k = max(1, int(round(_NORMAL_BASE_M / step_m)))  # heading over +-k points smooths the cone-to-cone kinks
    if closed:
        fwd = np.roll(d, -k, axis=0) - np.roll(d, k, axis=0)
    else:
        idx = np.arange(len(d))
        fwd = d[np.minimum(idx + k, len(d) - 1)] - d[np.maximum(idx - k, 0)]
    fwd = fwd / np.maximum(dm.hypot(*fwd.T), 1e-12)[:, None]
    normal = np.column_stack([fwd[:, 1], -fwd[:, 0]]) if toward_right else np.column_stack([-fwd[:, 1], fwd[:, 0]])

    def gap(t: np.ndarray) -> np.ndarray:  # distance to own side minus distance to the other side
        x = d + t[:, None] * normal
        return closest_points_on_polyline(x, side, closed)[2] - closest_points_on_polyline(x, other, closed)[2]

    lo = np.zeros(len(d))
    hi = closest_points_on_polyline(d, other, closed)[2].copy()
    f_hi = gap(hi)
    for _ in range(4):  # a ray not aimed at the nearest point of the other side needs to go further
        short = f_hi < 0
        if not short.any():
            break
        lo = np.where(short, hi, lo)
        hi = np.where(short, hi * 1.6 + 0.1, hi)
        f_hi = gap(hi)
    ok = f_hi >= 0
    for _ in range(_BISECTION_STEPS):
        mid = (lo + hi) / 2.0
        f = gap(mid)
        lo = np.where(f < 0, mid, lo)
        hi = np.where(f < 0, hi, mid)
    t = (lo + hi) / 2.0
    return (d + t[:, None] * normal)[ok]


def _midline(left: _Boundary, right: _Boundary, step_m: float, closed: bool) -> np.ndarray:
    """The centre line: equidistant points found from each side (see _equidistant_along_normals),
    averaged where the two agree, smoothed."""
    a = resample_polyline(_equidistant_along_normals(left.xy_m, right.xy_m, closed, step_m, True), step_m, closed)
    b = resample_polyline(_equidistant_along_normals(right.xy_m, left.xy_m, closed, step_m, False), step_m, closed)
    if len(b) >= 2:
        pb, _, dist = closest_points_on_polyline(a, b, closed)
        a = np.where((dist <= _AGREE_M)[:, None], (a + pb) / 2.0, a)
    mid = resample_polyline(a, step_m, closed)
    return _moving_average(mid, int(round(_SMOOTH_WINDOW_M / step_m)), closed)


def _orient(line: np.ndarray, closed: bool, start: tuple[float, float, float]) -> np.ndarray:
    """Roll (closed) or flip (open) so the line starts at the point nearest car_start and heads along its yaw."""
    sx, sy, syaw = start
    car = np.array([sx, sy])
    heading = np.array([dm.cos(syaw), dm.sin(syaw)])
    if closed:
        i = int(np.argmin(dm.hypot(*(line - car).T)))
        line = np.roll(line, -i, axis=0)
        if (line[1] - line[-1]) @ heading < 0:
            line = np.roll(line[::-1], 1, axis=0)
        return line
    if dm.hypot(*(line[-1] - car)) < dm.hypot(*(line[0] - car)):
        line = line[::-1]
    return line


@dataclass
class CentreLine:
    """A centre line and what it was made from."""

    xy_m: np.ndarray  # (K, 2) in driving order
    closed: bool
    source: str  # "line" (the track's driving line) or "cones" (inferred)
    left_xy_m: np.ndarray | None = None  # ordered boundaries it was inferred from (cones source only)
    right_xy_m: np.ndarray | None = None


def _line_is_closed(line: np.ndarray) -> bool:
    steps = dm.hypot(*np.diff(line, axis=0).T)
    gap = dm.hypot(*(line[-1] - line[0]))
    return len(line) >= 4 and gap <= max(1.0, 1.5 * float(np.median(steps)))


def boundaries(track: Track) -> tuple[np.ndarray, np.ndarray, bool]:
    """The left (blue, plus the big orange cones on that side) and right (yellow, plus big orange)
    boundaries as cones in driving order, and whether they close into a loop. Raises TrackError when a
    side has fewer than two cones."""
    line = _infer_centre_line(track, 0.5)
    assert line.left_xy_m is not None and line.right_xy_m is not None
    return line.left_xy_m, line.right_xy_m, line.closed


def _infer_centre_line(track: Track, spacing_m: float) -> CentreLine:
    blue = track.cones_xy_m[track.mask("blue")]
    yellow = track.cones_xy_m[track.mask("yellow")]
    if len(blue) < 2 or len(yellow) < 2:
        raise TrackError(f"{track.name}: cannot infer a centre line from {len(blue)} blue and {len(yellow)} yellow "
                         "cones; give the track a driving line (<name>.line.csv)")
    step_m = min(1.0, spacing_m)
    left, right = _order_cones(blue, track.car_start), _order_cones(yellow, track.car_start)
    closed = (left.closed and right.closed) if track.closed is None else bool(track.closed)
    prelim = _midline(left, right, step_m, closed)

    # Big orange cones mark the start and finish lines on the boundaries: put each on its side.
    big = track.cones_xy_m[track.mask("big_orange")]
    if len(big):
        half_width_m = float(np.median(np.concatenate([
            closest_points_on_polyline(left.xy_m, prelim, closed)[2],
            closest_points_on_polyline(right.xy_m, prelim, closed)[2]])))
        p, s, d = closest_points_on_polyline(big, prelim, closed)
        vertex = np.argmin(dm.hypot(*(p[:, None, :] - prelim[None]).transpose(2, 0, 1)), axis=1)
        h = polyline_heading_rad(prelim, closed)[vertex]
        rel = big - p
        side = dm.cos(h) * rel[:, 1] - dm.sin(h) * rel[:, 0]
        length_m = polyline_length_m(prelim, closed)
        at_end = (not closed) & ((s <= 1e-6) | (s >= length_m - 1e-6))
        near = d <= 2.0 * half_width_m + 0.5
        near |= at_end & (d <= half_width_m + _max_step_m(blue))
        add_left = big[near & (side > 0)]
        add_right = big[near & (side < 0)]
        if len(add_left) or len(add_right):
            left = _order_cones(np.vstack([blue, add_left]), track.car_start)
            right = _order_cones(np.vstack([yellow, add_right]), track.car_start)
            if track.closed is None:
                closed = left.closed and right.closed

    if polylines_cross(left.xy_m, right.xy_m, closed):
        raise TrackError(f"{track.name}: the blue and yellow boundaries put in order from the cones cross each "
                         "other (a figure of eight?); give the track a driving line (<name>.line.csv)")
    mid = _midline(left, right, step_m, closed)
    if closed and polyline_self_intersections(resample_polyline(mid, 2.0, True), True):
        raise TrackError(f"{track.name}: the centre line inferred from the cones crosses itself (a figure of "
                         "eight, or cones the walk could not order); give the track a driving line (<name>.line.csv)")
    for side_name, b in (("blue", left), ("yellow", right)):
        if len(b.xy_m) < 0.8 * b.n_cones:
            raise TrackError(f"{track.name}: only {len(b.xy_m)} of {b.n_cones} {side_name} cones could be put in "
                             "order along a boundary; give the track a driving line (<name>.line.csv)")
    line = resample_polyline(mid, spacing_m, closed)
    line = _orient(line, closed, track.car_start)
    if not closed:
        sx, sy, syaw = track.car_start
        car = np.array([sx, sy])
        heading = np.array([dm.cos(syaw), dm.sin(syaw)])
        gap = line[0] - car
        if gap @ heading > spacing_m and dm.hypot(*gap) <= _PREPEND_START_MAX_M:
            line = np.vstack([resample_polyline(np.vstack([car, line[0]]), spacing_m)[:-1], line])
    return CentreLine(line, closed, "cones", left.xy_m, right.xy_m)


def centre_line(track: Track, spacing_m: float = 0.5) -> CentreLine:
    """The centre line with its provenance (see :func:`centerline`)."""
    if spacing_m <= 0:
        raise ValueError("spacing_m must be > 0")
    if track.line_xy_m is not None:
        raw = np.asarray(track.line_xy_m, dtype=float)
        closed = _line_is_closed(raw) if track.closed is None else bool(track.closed)
        line = resample_polyline(raw, spacing_m, closed)
        if closed:
            line = _orient(line, True, track.car_start)
        return CentreLine(line, closed, "line")
    return _infer_centre_line(track, spacing_m)


def centerline(track: Track, spacing_m: float = 0.5) -> np.ndarray:
    """The track's centre line as (K, 2) points about ``spacing_m`` apart, in driving order, starting near
    car_start and heading along its yaw.

    With a driving line: the line, resampled (a closed line is rolled to start nearest car_start; an open
    one is kept as given). Otherwise inferred from the cones: blue is the left boundary, yellow the right;
    each side is put in order by a nearest-neighbour walk from the start (turns penalised, skipped cones
    inserted afterwards) and big orange cones join the side they stand on. From every point of each
    (densified, cone-to-cone) boundary the line goes along the boundary's normal to the point as far
    from one boundary as from the other; the two sides' results are averaged where they agree,
    smoothed over ~2 m and resampled. On an open track whose first centre point lies ahead of
    car_start (within 30 m) the line starts at car_start; a closed loop is rolled to start at the point
    nearest car_start. Raises TrackError when the cones do not give a usable line (too few, a figure of
    eight, cones that cannot be ordered): give such a track a driving line.
    """
    return centre_line(track, spacing_m).xy_m


def is_closed(track: Track) -> bool:
    """True when the track is a loop: ``track.closed`` when set; otherwise whether the driving line returns
    to its start, or (no line) whether both inferred boundaries close on themselves."""
    if track.closed is not None:
        return bool(track.closed)
    if track.line_xy_m is not None:
        return _line_is_closed(np.asarray(track.line_xy_m, dtype=float))
    return _infer_centre_line(track, 1.0).closed
