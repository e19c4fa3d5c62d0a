"""Drift figures of a pose series against the truth: how fast an estimate walks away, per distance driven.

Why per distance: a map built on a drifting pose is wrong by the drift accumulated between two visits of
the same cone, and a car drives metres, not seconds; so the figures are per metre of TRUE path (KITTI's
and TUM's relative pose error, "RPE"), which compares cars and tracks of any speed.

- **Relative pose error.** Segments of ``segment_m`` metres of true path (default 100 m), one starting
  every ``step_m`` metres (default 10 m), distance counted along the truth from the first pose of the
  series. For a segment from time t0 to t1 the estimated relative motion (the end pose in the estimate's
  start frame) is compared with the true one (in the truth's start frame): translation error = the norm
  of the difference as % of ``segment_m``; yaw error = |wrapped difference of the heading changes| in
  degrees per 100 m. A rigid offset of the whole series (a wrong start pose) costs nothing; a gyro bias,
  a wheel-radius error or a steering offset does. Segments starting before ``converged_m`` (default
  150 m: the online calibration has had its first corners) are "before", the others "after"; each group
  reports its median and max.
- **First-lap end error.** The absolute position error when the car has driven one lap of true path
  (lap length = meta.json stats ``path_length_m`` minus config ``run_out_m``, over the laps; an open
  track: at the end of the series), in metres and in % of the lap: the loop-closure error a SLAM must
  beat, and what dead reckoning alone gives.
- **Dead reckoning.** :func:`write_dead_reckoning_run` copies a run directory with every cone list in
  cones.jsonl emptied (stamps kept, cones_truth.jsonl dropped); the node then only predicts, so its
  poses are pure dead reckoning with its online calibration (:func:`dead_reckoning_replay`).

Poses and truth are :class:`harness.evaluate.PoseSeries` (``load_poses_csv`` / ``load_truth_csv``);
everything is linear interpolation, +-*/ and sqrt, and harness.detmath's sin/cos, so the figures are the
same bits on every CPU.

    python -m harness.drift RUN_DIR OUT_DIR [--segment-m 100] [--step-m 10] [--converged-m 150]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness import detmath as dm
from harness.evaluate import PoseSeries, interpolate_truth, load_poses_csv, load_truth_csv, wrap_angle_rad

CONES_JSONL = "cones.jsonl"
CONES_TRUTH_JSONL = "cones_truth.jsonl"


class DriftError(ValueError):
    """A pose series or run the drift figures cannot use; the message says which and why."""


@dataclass(frozen=True)
class DriftParams:
    segment_m: float = 100.0  # RPE segment length, metres of true path
    step_m: float = 10.0  # a segment starts every step_m metres
    converged_m: float = 150.0  # segments starting at or beyond this distance are "after convergence"


# ------------------------------------------------------------------------------------------ distance


def true_distance_m(truth: PoseSeries) -> np.ndarray:
    """Cumulative distance along the truth's positions from its first sample (non-decreasing), metres.

    A running sum (np.cumsum: sequential, the same bits everywhere) of the sample-to-sample distances."""
    if len(truth) == 0:
        return np.zeros(0)
    d = np.diff(truth.xy_m, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))])


def time_at_distance_s(truth_t_s: np.ndarray, cum_m: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """The first time the cumulative true distance reaches each ``s_m`` (linear between samples).

    First, not any: at a standstill the distance is flat, and a segment starts when the car moves."""
    s_m = np.asarray(s_m, dtype=float)
    n = len(cum_m)
    k = np.clip(np.searchsorted(cum_m, s_m, side="left"), 1, n - 1)
    ds = cum_m[k] - cum_m[k - 1]
    frac = np.where(ds > 0.0, (s_m - cum_m[k - 1]) / np.where(ds > 0.0, ds, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    return truth_t_s[k - 1] + frac * (truth_t_s[k] - truth_t_s[k - 1])


def _sorted_unique(poses: PoseSeries) -> PoseSeries:
    """The series with strictly increasing stamps (a repeated stamp keeps its first pose)."""
    if len(poses) == 0:
        raise DriftError("the pose series is empty")
    order = np.argsort(poses.t_s, kind="stable")
    t = poses.t_s[order]
    keep = np.concatenate([[True], np.diff(t) > 0.0])
    idx = order[keep]
    return PoseSeries(poses.t_s[idx], poses.xy_m[idx], poses.yaw_rad[idx])


def interpolate_poses(poses: PoseSeries, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's position and UNWRAPPED yaw at ``t_s`` (linear; stamps inside the series' span).

    Unwrapped, so a heading change over a segment that passes +-180 deg (or turns more than a full
    circle) is the change driven, not its wrap."""
    p = _sorted_unique(poses)
    yaw_u = np.unwrap(p.yaw_rad)
    xy = np.column_stack([np.interp(t_s, p.t_s, p.xy_m[:, 0]), np.interp(t_s, p.t_s, p.xy_m[:, 1])])
    return xy, np.interp(t_s, p.t_s, yaw_u)


def _truth_at(truth: PoseSeries, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Truth position and unwrapped yaw at ``t_s`` (the truth's own series, interpolated)."""
    yaw_u = np.unwrap(truth.yaw_rad)
    xy, _, _ = interpolate_truth(truth, t_s)
    return xy, np.interp(t_s, truth.t_s, yaw_u)


# ---------------------------------------------------------------------------------- relative pose error


@dataclass
class Segments:
    """Every RPE segment of one series (for plots and pooled statistics)."""

    start_m: np.ndarray  # true distance at the segment's start, from the series' first pose
    trans_error_pct: np.ndarray  # % of the segment length
    yaw_error_deg_per_100m: np.ndarray


@dataclass
class DriftStats:
    """Median and max of one group of segments (nan when the group is empty)."""

    n_segments: int
    trans_median_pct: float = math.nan
    trans_max_pct: float = math.nan
    yaw_median_deg_per_100m: float = math.nan
    yaw_max_deg_per_100m: float = math.nan


@dataclass
class RelativePoseError:
    params: DriftParams
    distance_m: float  # true distance covered by the series
    before: DriftStats  # segments starting before params.converged_m
    after: DriftStats  # segments starting at or after it
    segments: Segments = field(repr=False)

    def summary(self, prefix: str) -> dict[str, float]:
        """Flat figures, keys ``<prefix>rpe_<before|after>_<figure>`` (what runs.csv carries)."""
        out: dict[str, float] = {}
        for name, st in (("before", self.before), ("after", self.after)):
            for k, v in asdict(st).items():
                out[f"{prefix}rpe_{name}_{k}"] = v
        return out


def drift_stats(trans_pct: np.ndarray, yaw_deg_per_100m: np.ndarray) -> DriftStats:
    """Median and max of a group's segment errors."""
    n = len(trans_pct)
    if n == 0:
        return DriftStats(0)
    return DriftStats(n, float(np.median(trans_pct)), float(np.max(trans_pct)),
                      float(np.median(yaw_deg_per_100m)), float(np.max(yaw_deg_per_100m)))


def relative_motion(xy0_m: np.ndarray, yaw0_rad: np.ndarray, xy1_m: np.ndarray,
                    yaw1_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The end pose in the start pose's frame: (N, 2) translation and heading change (unwrapped in)."""
    c, s = dm.cos(yaw0_rad), dm.sin(yaw0_rad)
    d = xy1_m - xy0_m
    local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    return local, yaw1_rad - yaw0_rad


def segment_errors(poses: PoseSeries, truth: PoseSeries, params: DriftParams = DriftParams()) -> tuple[Segments, float]:
    """Every segment's translation (%) and yaw (deg/100 m) error, and the true distance covered.

    Distance counts from the true distance at the first pose; a segment needs both ends inside the
    span of the poses and of the truth."""
    if params.segment_m <= 0 or params.step_m <= 0:
        raise DriftError(f"segment_m and step_m must be > 0, got {params.segment_m}, {params.step_m}")
    p = _sorted_unique(poses)
    if len(truth) < 2:
        raise DriftError("the truth needs at least 2 samples")
    t_lo, t_hi = max(p.t_s[0], truth.t_s[0]), min(p.t_s[-1], truth.t_s[-1])
    if not t_hi > t_lo:
        raise DriftError("the poses and the truth do not overlap in time (both must be seconds on the log's clock)")
    cum = true_distance_m(truth)
    s_lo, s_hi = np.interp([t_lo, t_hi], truth.t_s, cum)
    covered = float(s_hi - s_lo)
    n_seg = 0  # segments that fit, up to a micrometre of rounding in the running sum
    if covered >= params.segment_m - 1e-6:
        n_seg = int(math.floor((covered - params.segment_m) / params.step_m + 1e-6)) + 1
    empty = np.zeros(0)
    if n_seg <= 0:
        return Segments(empty, empty, empty), covered
    start = np.arange(n_seg) * params.step_m
    t0 = np.maximum(time_at_distance_s(truth.t_s, cum, s_lo + start), t_lo)
    t1 = np.minimum(time_at_distance_s(truth.t_s, cum, s_lo + start + params.segment_m), t_hi)
    e_xy0, e_yaw0 = interpolate_poses(p, t0)
    e_xy1, e_yaw1 = interpolate_poses(p, t1)
    g_xy0, g_yaw0 = _truth_at(truth, t0)
    g_xy1, g_yaw1 = _truth_at(truth, t1)
    e_d, e_dyaw = relative_motion(e_xy0, e_yaw0, e_xy1, e_yaw1)
    g_d, g_dyaw = relative_motion(g_xy0, g_yaw0, g_xy1, g_yaw1)
    diff = e_d - g_d
    trans_pct = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]) / params.segment_m * 100.0
    yaw_deg = np.degrees(np.abs(wrap_angle_rad(e_dyaw - g_dyaw))) * (100.0 / params.segment_m)
    return Segments(start, trans_pct, yaw_deg), covered


def relative_pose_error(poses: PoseSeries, truth: PoseSeries, params: DriftParams = DriftParams()) -> RelativePoseError:
    """RPE over distance, split at ``params.converged_m`` into before / after calibration converged."""
    seg, covered = segment_errors(poses, truth, params)
    before = seg.start_m < params.converged_m
    return RelativePoseError(params, covered,
                             drift_stats(seg.trans_error_pct[before], seg.yaw_error_deg_per_100m[before]),
                             drift_stats(seg.trans_error_pct[~before], seg.yaw_error_deg_per_100m[~before]), seg)


def pose_error_over_distance(poses: PoseSeries, truth: PoseSeries) -> tuple[np.ndarray, np.ndarray]:
    """(true distance from the truth's start, absolute position error) at each pose inside the truth's span."""
    xy_true, _, valid = interpolate_truth(truth, poses.t_s)
    cum = true_distance_m(truth)
    d = poses.xy_m[valid] - xy_true[valid]
    return np.interp(poses.t_s[valid], truth.t_s, cum), np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


# --------------------------------------------------------------------------------------- first lap end


@dataclass
class LapEndError:
    """Absolute position error when the car has driven one lap (open track: at the series' end)."""

    available: bool
    reason: str  # why not, when not available
    closed: bool
    lap_length_m: float
    t_s: float = math.nan  # when it was taken (log clock)
    error_m: float = math.nan
    error_pct: float = math.nan  # of the lap length


def lap_length_from_meta(meta: dict[str, Any]) -> tuple[float, bool]:
    """(one lap's true path length in metres, closed) from a run's meta.json.

    Closed: (stats.path_length_m - config.run_out_m) / laps, the path the simulator drove without the
    run-out past the line; open: stats.path_length_m."""
    try:
        path_m = float(meta["stats"]["path_length_m"])
        closed = bool(meta["track"]["closed"])
        laps = int(meta["track"].get("laps", 1)) if closed else 1
        run_out_m = float(meta.get("config", {}).get("run_out_m", 0.0)) if closed else 0.0
    except (KeyError, TypeError, ValueError) as e:
        raise DriftError(f"meta.json lacks the lap figures (stats.path_length_m, track.closed/laps): {e!r}") from None
    if laps < 1 or not path_m > run_out_m:
        raise DriftError(f"meta.json: {laps} laps over {path_m} m with a {run_out_m} m run-out is not a lap")
    return (path_m - run_out_m) / laps, closed


def first_lap_end_error(poses: PoseSeries, truth: PoseSeries, lap_length_m: float, closed: bool) -> LapEndError:
    """The estimate's position error at the time the truth has driven ``lap_length_m`` (closed), or at
    the last pose stamp inside the truth (open)."""
    p = _sorted_unique(poses)
    cum = true_distance_m(truth)
    if closed:
        if len(cum) < 2 or cum[-1] < lap_length_m:
            return LapEndError(False, f"the truth covers {cum[-1] if len(cum) else 0:.1f} m < one lap "
                                      f"({lap_length_m:.1f} m)", closed, lap_length_m)
        t = float(time_at_distance_s(truth.t_s, cum, np.array([lap_length_m]))[0])
    else:
        t = float(min(p.t_s[-1], truth.t_s[-1]))
    if not p.t_s[0] <= t <= p.t_s[-1]:
        return LapEndError(False, f"no pose around t = {t:.6f} s (poses span [{p.t_s[0]:.6f}, {p.t_s[-1]:.6f}])",
                           closed, lap_length_m, t)
    e_xy, _ = interpolate_poses(p, np.array([t]))
    g_xy, _, _ = interpolate_truth(truth, np.array([t]))
    d = e_xy[0] - g_xy[0]
    err = math.sqrt(float(d[0] * d[0] + d[1] * d[1]))
    return LapEndError(True, "", closed, lap_length_m, t, err, err / lap_length_m * 100.0)


# ------------------------------------------------------------------------------------- dead reckoning


class _RawNumber(str):
    """A JSON number kept as its text, so a stamp is copied digit for digit (the node parses decimals)."""


def _stamps_only(line: str) -> str | None:
    """A cones.jsonl line with its cone list emptied ("t" and "t_rx" kept as written); None if unreadable."""
    try:
        obj = json.loads(line, parse_float=_RawNumber, parse_int=_RawNumber)
    except json.JSONDecodeError:
        return None
    if not isinstance(obj, dict) or "t" not in obj:
        return None
    keys = [k for k in ("t", "t_rx") if k in obj]
    fields = ", ".join(f'"{k}": {obj[k]}' for k in keys)
    return "{" + fields + ', "cones": []}\n'


def write_dead_reckoning_run(run_dir: str | Path, dr_dir: str | Path) -> Path:
    """Copy RUN_DIR to DR_DIR with every cone list emptied: the node then has frames (so it still writes
    a pose per frame and runs its calibration) but nothing to correct its prediction with.

    cones_truth.jsonl is left out (it would refer to detections that are gone); an unreadable line of
    cones.jsonl is dropped (the original replay counts it as malformed anyway)."""
    src, dst = Path(run_dir), Path(dr_dir)
    if not (src / CONES_JSONL).exists():
        raise DriftError(f"{src}: no {CONES_JSONL}")
    dst.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.iterdir()):
        if f.is_file() and f.name not in (CONES_JSONL, CONES_TRUTH_JSONL):
            shutil.copyfile(f, dst / f.name)
    (dst / CONES_TRUTH_JSONL).unlink(missing_ok=True)
    with (src / CONES_JSONL).open() as fin, (dst / CONES_JSONL).open("w", newline="\n") as fout:
        for line in fin:
            if line.strip():
                out = _stamps_only(line)
                if out is not None:
                    fout.write(out)
    return dst


def dead_reckoning_replay(run_dir: str | Path, dr_run_dir: str | Path, out_dir: str | Path, algorithm: str,
                          seed: int | None = None, node: str | Path | None = None,
                          config: str | Path | None = None, timeout_s: float = 300.0) -> Path:
    """Write the dead-reckoning copy of RUN_DIR (unless it exists) and replay it; returns OUT_DIR."""
    from harness.node import run_replay  # subprocess only here

    dr = Path(dr_run_dir)
    if not (dr / CONES_JSONL).exists():
        write_dead_reckoning_run(run_dir, dr)
    run_replay(dr, out_dir, algorithm=algorithm, seed=seed, config=config, node=node, timeout_s=timeout_s)
    return Path(out_dir)


# ---------------------------------------------------------------------------------------- one series


@dataclass
class DriftFigures:
    """The drift figures of one pose series of one run."""

    rpe: RelativePoseError
    lap: LapEndError

    def summary(self, prefix: str) -> dict[str, Any]:
        out: dict[str, Any] = self.rpe.summary(prefix)
        out.update({f"{prefix}lap_end_error_m": self.lap.error_m, f"{prefix}lap_end_error_pct": self.lap.error_pct,
                    f"{prefix}lap_length_m": self.lap.lap_length_m, f"{prefix}distance_m": self.rpe.distance_m})
        return out


def drift_figures(poses: PoseSeries, truth: PoseSeries, meta: dict[str, Any],
                  params: DriftParams = DriftParams()) -> DriftFigures:
    """RPE and first-lap end error of ``poses`` (lap length from the run's meta.json)."""
    lap_m, closed = lap_length_from_meta(meta)
    return DriftFigures(relative_pose_error(poses, truth, params), first_lap_end_error(poses, truth, lap_m, closed))


def drift_figures_for_run(run_dir: str | Path, node_out_dir: str | Path,
                          params: DriftParams = DriftParams()) -> DriftFigures:
    """:func:`drift_figures` of NODE_OUT_DIR/poses.csv against RUN_DIR's truth.csv and meta.json."""
    run_dir, node_out_dir = Path(run_dir), Path(node_out_dir)
    meta = json.loads((run_dir / "meta.json").read_text())
    return drift_figures(load_poses_csv(node_out_dir / "poses.csv"), load_truth_csv(run_dir / "truth.csv"), meta,
                         params)


def figures_text(label: str, fig: DriftFigures) -> str:
    """Three lines for a terminal."""
    r, lap = fig.rpe, fig.lap
    lines = [f"{label}: {r.distance_m:.0f} m of true path; RPE over {r.params.segment_m:g} m segments "
             f"(every {r.params.step_m:g} m), converged from {r.params.converged_m:g} m"]
    for name, st in (("before", r.before), ("after", r.after)):
        lines.append(f"  {name:<6} {st.n_segments:4d} segments: translation median {st.trans_median_pct:.3f} % "
                     f"max {st.trans_max_pct:.3f} %; yaw median {st.yaw_median_deg_per_100m:.3f} max "
                     f"{st.yaw_max_deg_per_100m:.3f} deg/100 m")
    lines.append(f"  first-lap end ({lap.lap_length_m:.1f} m lap): " +
                 (f"{lap.error_m:.3f} m = {lap.error_pct:.3f} % of the lap" if lap.available else lap.reason))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.drift", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path, help="run directory: truth.csv, meta.json (and cones.jsonl for --dr)")
    ap.add_argument("out_dir", type=Path, help="node outputs with poses.csv")
    ap.add_argument("--segment-m", type=float, default=DriftParams.segment_m)
    ap.add_argument("--step-m", type=float, default=DriftParams.step_m)
    ap.add_argument("--converged-m", type=float, default=DriftParams.converged_m)
    ap.add_argument("--dr", action="store_true", help="also replay a dead-reckoning copy (into OUT_DIR/dr)")
    ap.add_argument("--algorithm", default="fastslam2", help="for --dr")
    ap.add_argument("--seed", type=int, default=None, help="for --dr")
    args = ap.parse_args(argv)
    params = DriftParams(args.segment_m, args.step_m, args.converged_m)
    try:
        print(figures_text(str(args.out_dir), drift_figures_for_run(args.run_dir, args.out_dir, params)))
        if args.dr:
            out = dead_reckoning_replay(args.run_dir, args.out_dir / "dr_run", args.out_dir / "dr", args.algorithm,
                                        args.seed)
            print(figures_text(f"dead reckoning ({out})", drift_figures_for_run(args.run_dir, out, params)))
    except (DriftError, OSError) as e:
        print(f"drift: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
