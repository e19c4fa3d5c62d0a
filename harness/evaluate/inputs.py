"""Loading a run's files: the node's map.csv, poses.csv and map_timeline.csv, the simulator's truth.csv.

Every reader checks its header and each value and raises :class:`EvaluationError` naming the file, the line
and what is wrong."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.track import CONE_TAGS

UNKNOWN_TAG = "unknown"
ESTIMATE_TAGS = CONE_TAGS + (UNKNOWN_TAG,)


class EvaluationError(ValueError):
    """An input the evaluator cannot use; the message names the file and what is wrong."""


@dataclass
class ConeMap:
    """Estimated cones in the world frame (a final map or one snapshot)."""

    ids: np.ndarray  # (N,) int64
    tags: list[str]
    xy_m: np.ndarray  # (N, 2)
    cov_m2: np.ndarray  # (N, 3): xx, xy, yy (nan where not given)
    n_obs: np.ndarray  # (N,) int64 (-1 where not given)

    def __len__(self) -> int:
        return len(self.tags)

    @staticmethod
    def empty() -> ConeMap:
        return ConeMap(np.zeros(0, np.int64), [], np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64))

    @staticmethod
    def from_arrays(xy_m: Any, tags: list[str]) -> ConeMap:
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        n = len(xy)
        if len(tags) != n:
            raise ValueError(f"{n} positions but {len(tags)} tags")
        return ConeMap(np.arange(n, dtype=np.int64), list(tags), xy, np.full((n, 3), np.nan), np.full(n, -1))


@dataclass
class PoseSeries:
    """Poses over time: t in seconds, position in metres, yaw in radians."""

    t_s: np.ndarray
    xy_m: np.ndarray  # (N, 2)
    yaw_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class MapSnapshot:
    t_s: float
    cones: ConeMap


def _read_csv(path: Path, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict[str, list[str]]:
    """Columns by header name; an empty file or a header-only file gives empty columns."""
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    cols: dict[str, list[str]] = {name: [] for name in required + optional}
    if not rows:
        return cols
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise EvaluationError(f"{path}: header {header} lacks column(s) {missing}")
    index = {name: header.index(name) for name in required + optional if name in header}
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise EvaluationError(f"{path}:{lineno}: {len(row)} fields, header has {len(header)}")
        for name in required + optional:
            cols[name].append(row[index[name]].strip() if name in index else "")
    return cols


def _floats(path: Path, name: str, values: list[str], default: float | None = None) -> np.ndarray:
    out = np.empty(len(values))
    for i, v in enumerate(values):
        if v == "" and default is not None:
            out[i] = default
            continue
        try:
            out[i] = float(v)
        except ValueError:
            raise EvaluationError(f"{path}:{i + 2}: column {name!r}: not a number: {v!r}") from None
    return out


def _tags(path: Path, values: list[str]) -> list[str]:
    for i, t in enumerate(values):
        if t not in ESTIMATE_TAGS:
            raise EvaluationError(f"{path}:{i + 2}: unknown tag {t!r} (expected one of {ESTIMATE_TAGS})")
    return list(values)


def load_map_csv(path: str | Path) -> ConeMap:
    """The node's ``map.csv``: ``id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs`` (covariances and n_obs optional)."""
    path = Path(path)
    c = _read_csv(path, ("id", "tag", "x", "y"), ("cov_xx", "cov_xy", "cov_yy", "n_obs"))
    xy = np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise EvaluationError(f"{path}: non-finite cone position")
    cov = np.column_stack([_floats(path, k, c[k], default=math.nan) for k in ("cov_xx", "cov_xy", "cov_yy")])
    return ConeMap(
        ids=_floats(path, "id", c["id"]).astype(np.int64),
        tags=_tags(path, c["tag"]),
        xy_m=xy,
        cov_m2=cov.reshape(-1, 3),
        n_obs=_floats(path, "n_obs", c["n_obs"], default=-1).astype(np.int64),
    )


def load_poses_csv(path: str | Path) -> PoseSeries:
    """The node's ``poses.csv``: ``t,x,y,yaw`` (seconds, metres, radians)."""
    path = Path(path)
    c = _read_csv(path, ("t", "x", "y", "yaw"))
    return PoseSeries(
        t_s=_floats(path, "t", c["t"]),
        xy_m=np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2),
        yaw_rad=_floats(path, "yaw", c["yaw"]),
    )


def load_truth_csv(path: str | Path) -> PoseSeries:
    """The simulator's ``truth.csv``: ``t,x,y,yaw,v,steer``; only the pose columns are used here."""
    path = Path(path)
    c = _read_csv(path, ("t", "x", "y", "yaw"), ("v", "steer"))
    truth = PoseSeries(
        t_s=_floats(path, "t", c["t"]),
        xy_m=np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2),
        yaw_rad=_floats(path, "yaw", c["yaw"]),
    )
    if len(truth) and np.any(np.diff(truth.t_s) <= 0):
        raise EvaluationError(f"{path}: time stamps must increase strictly")
    return truth


def load_map_timeline_csv(path: str | Path) -> list[MapSnapshot]:
    """``map_timeline.csv``: ``t,id,tag,x,y``; rows sharing a ``t`` are one map snapshot."""
    path = Path(path)
    c = _read_csv(path, ("t", "id", "tag", "x", "y"))
    t = _floats(path, "t", c["t"])
    ids = _floats(path, "id", c["id"]).astype(np.int64)
    tags = _tags(path, c["tag"])
    xy = np.column_stack([_floats(path, "x", c["x"]), _floats(path, "y", c["y"])]).reshape(-1, 2)
    snapshots = []
    for t_s in np.unique(t):
        sel = np.flatnonzero(t == t_s)
        n = len(sel)
        snapshots.append(MapSnapshot(float(t_s), ConeMap(ids[sel], [tags[i] for i in sel], xy[sel],
                                                         np.full((n, 3), np.nan), np.full(n, -1))))
    return snapshots
