"""The node's map file (``coneslam-node --save-map``, checkpoints; docs/persistence.md) in Python: a strict
reader (the same layout, bounds and CRC-32 as ``firmware/persist/cs_mapfile.c``) and converters to the EUFS track
CSV and to the harness's own track CSV.

    python -m harness map-convert MAPFILE OUT.csv [--format eufs|track]

- ``eufs``: ``tag,x,y,direction,x_variance,y_variance,xy_covariance`` with each cone's covariance from the
  map (full precision) and a ``car_start`` row at the file's pose: what EUFS tools and
  ``harness.track.load_eufs_csv`` load.
- ``track``: the harness's track CSV, written by :func:`harness.track.save_eufs_csv` (4 decimals, zero
  variances), usable as ``--track`` for the simulator or ``coneslam-node --map`` as a start map.

Cones tagged ``unknown`` have no place in a track file; they are left out and counted.
The map body itself is ``map.csv``'s layout after ``#`` comment lines: ``csv.DictReader(line for line in f
if not line.startswith("#"))`` or ``pandas.read_csv(path, comment="#")`` load it.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.track import CONE_TAGS, EUFS_HEADER, Track, save_eufs_csv

MAGIC = "# coneslam-map v"
VERSION = 1
MAX_LINE = 256  # bytes, newline included (CS_MAPFILE_MAX_LINE)
CSV_HEADER = "id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs"
TAGS = ("unknown", "blue", "yellow", "orange", "big_orange")
CALIB_DOUBLES = ("gyro_bias_radps", "gyro_bias_sigma_radps", "wheel_diff_scale", "wheel_diff_scale_sigma",
                 "wheel_diff_offset_radpm", "wheel_diff_offset_sigma_radpm", "steer_offset_rad",
                 "steer_offset_sigma_rad", "understeer_radpmps2", "understeer_sigma_radpmps2")
CALIB_UINTS = ("n_standstill", "n_moving", "n_rejected")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d{1,4})?\Z")
_UINT = re.compile(r"(0|[1-9]\d{0,19})\Z")


class MapFileError(ValueError):
    """A map file that cannot be used; the message names the file and the line."""


@dataclass
class MapFile:
    kind: str  # "map" or "checkpoint"
    stamp_us: int
    algorithm: str  # fastslam2, ekf, none
    mode: str  # MAPPING, CLOSING, LOCALISING, ...
    closures: int
    adoptions: int
    pose: tuple[float, float, float] | None  # x_m, y_m, yaw_rad
    pose_cov: tuple[float, ...] | None  # xx, xy, xyaw, yy, yyaw, yawyaw
    calibration: dict[str, float] | None
    ids: np.ndarray  # (N,) int64
    tags: list[str]
    xy_m: np.ndarray  # (N, 2)
    cov_m2: np.ndarray  # (N, 3): xx, xy, yy
    n_obs: np.ndarray  # (N,) int64
    header: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.tags)


def _num(path: Path, lineno: int, what: str, text: str) -> float:
    if not _NUMBER.match(text):
        raise MapFileError(f"{path}:{lineno}: {what}: not a finite number: {text!r}")
    v = float(text)
    if not math.isfinite(v):
        raise MapFileError(f"{path}:{lineno}: {what}: not finite: {text!r}")
    return v


def _uint(path: Path, lineno: int, what: str, text: str, max_value: int = 2**32 - 1) -> int:
    if not _UINT.match(text) or int(text) > max_value:
        raise MapFileError(f"{path}:{lineno}: {what}: expected an integer in [0, {max_value}]: {text!r}")
    return int(text)


def read_mapfile(path: str | Path) -> MapFile:
    """Reads and checks a map file (magic, version, every header key in order, the cone rows, the count, the
    CRC-32 trailer). Raises :class:`MapFileError` on anything the node would refuse."""
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise MapFileError(f"{path}: empty file")
    if not data.endswith(b"\n"):
        raise MapFileError(f"{path}: truncated (no final newline)")
    if b"\r" in data or b"\0" in data:
        raise MapFileError(f"{path}: CR or NUL bytes")
    raw_lines = data.split(b"\n")[:-1]
    for i, ln in enumerate(raw_lines, start=1):
        if len(ln) + 1 > MAX_LINE:
            raise MapFileError(f"{path}:{i}: longer than {MAX_LINE - 1} bytes")
    try:
        lines = [ln.decode("ascii") for ln in raw_lines]
    except UnicodeDecodeError:
        raise MapFileError(f"{path}: not ASCII") from None
    if not lines[0].startswith(MAGIC):
        raise MapFileError(f"{path}:1: not a coneslam map file (expected {MAGIC}{VERSION!r})")
    version = lines[0][len(MAGIC):]
    if not _UINT.match(version):
        raise MapFileError(f"{path}:1: bad version {version!r}")
    if int(version) != VERSION:
        raise MapFileError(f"{path}:1: format version {version}; this reader reads version {VERSION}")
    trailer = lines[-1]
    m = re.fullmatch(r"# crc32 = ([0-9a-f]{8})", trailer)
    if m is None:
        raise MapFileError(f"{path}:{len(lines)}: expected the trailer '# crc32 = xxxxxxxx' (truncated?)")
    body_len = len(data) - len(trailer) - 1
    crc = zlib.crc32(data[:body_len])
    if crc != int(m[1], 16):
        raise MapFileError(f"{path}: checksum {m[1]}, the body's is {crc:08x}: the file is corrupt")

    pos = 1
    header: dict[str, str] = {}

    def key(name: str) -> str:
        nonlocal pos
        if pos >= len(lines) - 1:
            raise MapFileError(f"{path}:{pos + 1}: expected '# {name} = ...'")
        prefix = f"# {name} = "
        if not lines[pos].startswith(prefix):
            raise MapFileError(f"{path}:{pos + 1}: expected '# {name} = ...', got {lines[pos]!r}")
        header[name] = lines[pos][len(prefix):]
        pos += 1
        return header[name]

    kind = key("kind")
    if kind not in ("map", "checkpoint"):
        raise MapFileError(f"{path}:{pos}: kind {kind!r}: expected map or checkpoint")
    stamp_us = _uint(path, pos + 1, "stamp_us", key("stamp_us"), 2**62)
    algorithm = key("algorithm")
    if algorithm not in ("fastslam2", "ekf", "none"):
        raise MapFileError(f"{path}:{pos}: algorithm {algorithm!r}")
    mode = key("mode")
    if not re.fullmatch(r"[A-Z_]+", mode):
        raise MapFileError(f"{path}:{pos}: mode {mode!r}")
    closures = _uint(path, pos + 1, "closures", key("closures"))
    adoptions = _uint(path, pos + 1, "adoptions", key("adoptions"))
    pose_text, cov_text = key("pose"), key("pose_cov")
    pose: tuple[float, float, float] | None = None
    pose_cov: tuple[float, ...] | None = None
    if pose_text != "none":
        f = pose_text.split(" ")
        g = cov_text.split(" ")
        if len(f) != 3 or len(g) != 6:
            raise MapFileError(f"{path}:{pos}: pose: expected 3 numbers and pose_cov 6")
        px, py, pyaw = (_num(path, pos - 1, "pose", v) for v in f)
        pose = (px, py, pyaw)
        pose_cov = tuple(_num(path, pos, "pose_cov", v) for v in g)
    elif cov_text != "none":
        raise MapFileError(f"{path}:{pos}: pose_cov must be none when pose is none")
    calibration = None
    cal = key("calibration")
    if cal == "present":
        calibration = {}
        for n in CALIB_DOUBLES:
            calibration[n] = _num(path, pos + 1, n, key(f"calib.{n}"))
        for n in CALIB_UINTS:
            calibration[n] = float(_uint(path, pos + 1, n, key(f"calib.{n}")))
    elif cal != "none":
        raise MapFileError(f"{path}:{pos}: calibration {cal!r}: expected present or none")
    n_cones = _uint(path, pos + 1, "cones", key("cones"))
    if pos >= len(lines) or lines[pos] != CSV_HEADER:
        raise MapFileError(f"{path}:{pos + 1}: expected the column header {CSV_HEADER!r}")
    rows = lines[pos + 1:-1]
    if len(rows) != n_cones:
        raise MapFileError(f"{path}: {len(rows)} cone rows, the header declares {n_cones}")
    ids, tags, xy, cov, n_obs = [], [], [], [], []
    for i, row in enumerate(rows, start=pos + 2):
        f = row.split(",")
        if len(f) != 8:
            raise MapFileError(f"{path}:{i}: expected 8 fields ({CSV_HEADER})")
        if f[1] not in TAGS:
            raise MapFileError(f"{path}:{i}: tag {f[1]!r}")
        ids.append(_uint(path, i, "id", f[0]))
        tags.append(f[1])
        xy.append((_num(path, i, "x", f[2]), _num(path, i, "y", f[3])))
        cov.append(tuple(_num(path, i, k, v) for k, v in zip(("cov_xx", "cov_xy", "cov_yy"), f[4:7])))
        n_obs.append(_uint(path, i, "n_obs", f[7]))
    if len(set(ids)) != len(ids):
        raise MapFileError(f"{path}: duplicate cone ids")
    return MapFile(kind=kind, stamp_us=stamp_us, algorithm=algorithm, mode=mode, closures=closures,
                   adoptions=adoptions, pose=pose, pose_cov=pose_cov, calibration=calibration,
                   ids=np.asarray(ids, dtype=np.int64), tags=tags, xy_m=np.asarray(xy, dtype=float).reshape(-1, 2),
                   cov_m2=np.asarray(cov, dtype=float).reshape(-1, 3), n_obs=np.asarray(n_obs, dtype=np.int64),
                   header=header)


def to_track(mf: MapFile, name: str = "map") -> tuple[Track, int]:
    """The map's cones as a :class:`Track` (car_start = the file's pose, else the origin) and how many
    ``unknown`` cones were left out."""
    keep = [i for i, t in enumerate(mf.tags) if t in CONE_TAGS]
    start = mf.pose if mf.pose is not None else (0.0, 0.0, 0.0)
    track = Track(name=name, cones_xy_m=mf.xy_m[keep].reshape(-1, 2), tags=[mf.tags[i] for i in keep],
                  car_start=(float(start[0]), float(start[1]), float(start[2])),
                  meta={"source": "coneslam map file", "kind": mf.kind, "stamp_us": mf.stamp_us})
    return track, len(mf.tags) - len(keep)


def write_eufs_csv(mf: MapFile, path: str | Path) -> int:
    """EUFS CSV with the map's covariances (%.17g) and a car_start row; returns the unknown cones left out."""
    path = Path(path)
    dropped = 0
    with path.open("w", newline="") as f:
        f.write(",".join(EUFS_HEADER) + "\n")
        for (x, y), tag, (cxx, cxy, cyy) in zip(mf.xy_m, mf.tags, mf.cov_m2):
            if tag not in CONE_TAGS:
                dropped += 1
                continue
            f.write(f"{tag},{x:.17g},{y:.17g},0.0,{cxx:.17g},{cyy:.17g},{cxy:.17g}\n")
        sx, sy, syaw = mf.pose if mf.pose is not None else (0.0, 0.0, 0.0)
        f.write(f"car_start,{sx:.17g},{sy:.17g},{syaw:.17g},0.0,0.0,0.0\n")
    return dropped


def convert(map_path: str | Path, out_path: str | Path, fmt: str = "eufs") -> int:
    """map-convert: returns the unknown cones left out."""
    mf = read_mapfile(map_path)
    if fmt == "eufs":
        return write_eufs_csv(mf, out_path)
    if fmt == "track":
        track, dropped = to_track(mf, Path(out_path).stem)
        save_eufs_csv(track, out_path)
        return dropped
    raise ValueError(f"unknown format {fmt!r} (expected eufs or track)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness map-convert",
                                 description="Convert a coneslam map file (--save-map, checkpoint.map) to an EUFS "
                                             "track CSV (with covariances) or the harness's track CSV.")
    ap.add_argument("mapfile", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--format", choices=("eufs", "track"), default="eufs")
    args = ap.parse_args(argv)
    try:
        mf = read_mapfile(args.mapfile)
        dropped = convert(args.mapfile, args.out, args.format)
    except (OSError, MapFileError) as e:
        print(f"map-convert: {e}", file=sys.stderr)
        return 2
    print(f"{args.mapfile}: {mf.kind}, {len(mf)} cones, mode {mf.mode}, {mf.closures} closures -> {args.out} "
          f"({args.format}{f', {dropped} unknown-colour cones left out' if dropped else ''})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
