"""Pose consistency of the EKF: NEES over the robustness suite's cases.

    python -m harness.nees [--tracks 6] [--seeds 1] [--laps 2] [--out out/nees] [--jobs N] [--build DIR]

Why: a filter whose covariance is smaller than its error gates associations too tightly (duplicates at a
lap closure), weights observations wrongly and hands the back-end a pose it trusts too much. The normalised
estimation error squared of the pose, NEES_k = e_k^T P_k^-1 e_k with e = (x, y, yaw) estimate - truth and P
the published 3x3 pose covariance, is chi2 with 3 degrees of freedom when the filter is consistent: mean
3, and 5 % of the frames above the 95 % bound 7.815 (Bar-Shalom, Li, Kirubarajan, "Estimation with
Applications to Tracking and Navigation", 5.4).

Cases are the robustness suite's (harness/robust.py): generated closed tracks (trackgen seeds 1000+i,
300-800 m) with a randomised car (run seeds 2000+i), the default config (config/coneslam.ini), nothing set
per case; tuning seeds 100-123 and thesis seeds 1-3 are refused. The node writes no covariance, so each run
goes through tests/ekf_probe (the core's public API, the node's replay loop re-done here: the CAN log
decoded as firmware/can/cs_can_odom.c does, perception lines in arrival order, the same parameters from the
config and meta.json). ``--check-node`` also replays the node and checks the probe's poses are its poses,
bit for bit.

Per run: mean and median NEES, the fraction of frames above the bound, the position RMSE and the map size;
a table on stdout and in OUT/summary.md, every frame's NEES in OUT/<case>.csv, and OUT/nees.png.
"""

from __future__ import annotations

import argparse
import configparser
import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from harness.node import REPO_ROOT

CHI2_3_P95 = 7.814727903251178  # 95 % quantile of chi2 with 3 degrees of freedom
DEFAULT_CONFIG = REPO_ROOT / "config" / "coneslam.ini"
DEFAULT_OUT = REPO_ROOT / "out" / "nees"
TUNING_SEEDS = range(100, 124)
THESIS_SEEDS = range(1, 4)
NODE_SECTIONS = ("node", "can", "dds", "loop", "persist")  # the node's own keys, not the core's parameters
VEHICLE_KEYS = ("wheel_radius_m", "wheelbase_m", "track_width_m")  # meta.json overrides, as the replay does

# firmware/can (ADS-DV DBC): ids, lengths, scales; the decoder's age limits (cs_can_odom.c).
CAN_SPEEDS, CAN_STEER, CAN_DYNAMICS2 = 0x525, 0x523, 0x501
RPM_TO_RADPS = 2.0 * math.pi / 60.0
DEG_TO_RAD = math.pi / 180.0
STEER_MAX_AGE_US = 50_000
YAW_MAX_AGE_US = 50_000
TAGS = {"unknown": 0, "blue": 1, "yellow": 2, "orange": 3, "big_orange": 4}


class NeesError(RuntimeError):
    """A run could not be evaluated; the message says why."""


# ------------------------------------------------------------------------------------ replay input


def seconds_to_us(text: str) -> int:
    """Exact decimal seconds to integer microseconds, the 7th digit rounding (firmware cs_parse_seconds_us)."""
    text = text.strip()
    neg = text.startswith("-")
    whole, _, frac = text.lstrip("-").partition(".")
    us = int(whole) * 1_000_000 + int((frac + "000000")[:6])
    if len(frac) > 6 and frac[6] >= "5":
        us += 1
    return -us if neg else us


def _i16(lo: int, hi: int) -> int:
    v = lo | (hi << 8)
    return v - 0x10000 if v & 0x8000 else v


@dataclass
class _Odom:
    """cs_can_odom_t: the latest steering and yaw rate, and a sample per wheel-speed frame."""

    use_yaw_rate: bool
    steer_rad: float = 0.0
    steer_us: int = 0
    have_steer: bool = False
    yaw_radps: float = 0.0
    yaw_us: int = 0
    have_yaw: bool = False

    def frame(self, can_id: int, data: bytes, stamp_us: int) -> str | None:
        if can_id == CAN_STEER and len(data) == 6:
            raw = _i16(data[0], data[1])
            if -210 <= raw <= 210:
                self.steer_rad, self.steer_us, self.have_steer = raw * 0.1 * DEG_TO_RAD, stamp_us, True
        elif can_id == CAN_DYNAMICS2 and len(data) == 6:
            self.yaw_radps, self.yaw_us, self.have_yaw = _i16(data[4], data[5]) * 0.0078125 * DEG_TO_RAD, stamp_us, True
        elif can_id == CAN_SPEEDS and len(data) == 8:
            w = [data[2 * i] | (data[2 * i + 1] << 8) for i in range(4)]
            if any(v > 1250 for v in w) or not self.have_steer or stamp_us - self.steer_us > STEER_MAX_AGE_US:
                return None
            has_yaw = self.use_yaw_rate and self.have_yaw and stamp_us - self.yaw_us <= YAW_MAX_AGE_US
            speeds = " ".join(repr(float(v) * RPM_TO_RADPS) for v in w)
            yaw = self.yaw_radps if has_yaw else 0.0
            return f"O {stamp_us} {speeds} {self.steer_rad!r} {1 if has_yaw else 0} {yaw!r}"
        return None


def _can_records(path: Path) -> list[tuple[int, int, bytes]]:
    """(stamp_us, id, data) of the classic data frames of a candump -L log, in file order."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or not parts[0].startswith("(") or "##" in parts[2] or "#R" in parts[2]:
            continue
        ident, _, hexdata = parts[2].partition("#")
        out.append((seconds_to_us(parts[0][1:-1]), int(ident, 16), bytes.fromhex(hexdata)))
    return out


def _frame_records(path: Path) -> list[tuple[int, str]]:
    """(arrival_us, "F ..." record) per perception line; bad cones dropped as the replay drops them."""
    out = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        d = json.loads(line, parse_float=str, parse_int=str)
        stamp = seconds_to_us(d["t"])
        arrival = seconds_to_us(d["t_rx"]) if "t_rx" in d else stamp
        cones = []
        for c in d.get("cones", [])[:1024]:
            x, y, tag = float(c.get("x", "nan")), float(c.get("y", "nan")), c.get("tag", "unknown")
            if math.isfinite(x) and math.isfinite(y) and tag in TAGS:
                cones.append(f"{x!r} {y!r} {TAGS[tag]}")
        out.append((arrival, f"F {stamp} {len(cones)} " + " ".join(cones)))
    return out


def config_params(config: Path | None) -> tuple[dict[str, str], bool]:
    """The core's parameters from an INI config (every key outside the node's sections) and use_yaw_rate."""
    if config is None:
        return {}, True
    cp = configparser.ConfigParser(interpolation=None, inline_comment_prefixes=("#", ";"))
    cp.read(config)
    params = {k: v for s in cp.sections() if s not in NODE_SECTIONS for k, v in cp.items(s) if v.strip()}
    use_yaw = cp.get("can", "use_yaw_rate", fallback="true").strip().lower() in ("1", "true", "yes", "on")
    return params, use_yaw


def probe_input(run_dir: Path, config: Path | None, algorithm: str = "ekf", seed: int = 1) -> str:
    """The probe's input for a run directory: what the node's replay feeds the core, in its order."""
    params, use_yaw = config_params(config)
    meta_path = run_dir / "meta.json"
    if meta_path.exists():
        vehicle = json.loads(meta_path.read_text()).get("vehicle") or {}
        params.update({k: repr(float(vehicle[k])) for k in VEHICLE_KEYS if k in vehicle})
    start = "0 0 0"
    track = run_dir / "track.csv"
    if track.exists():
        for line in track.read_text().splitlines():
            if line.startswith("car_start,"):
                start = " ".join(line.split(",")[1:4])
                break
    odom = _Odom(use_yaw)
    can = sorted(_can_records(run_dir / "can.log"), key=lambda r: r[0])  # stable, as the replay's merge sort
    frames = sorted(_frame_records(run_dir / "cones.jsonl"), key=lambda r: r[0])
    lines = [f"slam {algorithm} {seed}", f"start {start}"] + [f"param {k} {v}" for k, v in params.items()]
    a = b = 0
    while a < len(can) or b < len(frames):
        if b >= len(frames) or (a < len(can) and can[a][0] <= frames[b][0]):
            rec = odom.frame(can[a][1], can[a][2], can[a][0])
            a += 1
            if rec is not None:
                lines.append(rec)
        else:
            lines.append(frames[b][1])
            b += 1
    lines.append("end")
    return "\n".join(lines) + "\n"


@dataclass
class ProbeRun:
    stamp_us: np.ndarray  # (n,)
    pose: np.ndarray  # (n, 3): x, y, yaw
    cov: np.ndarray  # (n, 3, 3)
    counters: dict[str, int]
    log: str


def run_probe(probe: Path, text: str, timeout_s: float = 900.0) -> ProbeRun:
    proc = subprocess.run([str(probe)], input=text, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise NeesError(f"{probe} exited with {proc.returncode}: {proc.stderr.strip()}")
    rows, counters = [], {}
    for line in proc.stdout.splitlines():
        if line.startswith("P "):
            rows.append([float(t) for t in line.split()[1:]])
        elif line.startswith("C "):
            _, name, value = line.split()
            counters[name] = int(value)
    a = np.array(rows, dtype=float).reshape(-1, 10)
    c = np.empty((len(a), 3, 3))
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        c[:, i, j] = c[:, j, i] = a[:, 4 + k]
    return ProbeRun(a[:, 0].astype(np.int64), a[:, 1:4], c, counters, proc.stderr)


# ------------------------------------------------------------------------------------------- NEES


def truth_at(run_dir: Path, stamp_us: np.ndarray) -> np.ndarray:
    """The simulator's truth (truth.csv) at the frame stamps: position linear, yaw linear unwrapped."""
    from harness import evaluate

    t = evaluate.load_truth_csv(run_dir / "truth.csv")
    ts = stamp_us.astype(float) * 1e-6
    yaw = np.unwrap(t.yaw_rad)
    return np.column_stack([np.interp(ts, t.t_s, t.xy_m[:, 0]), np.interp(ts, t.t_s, t.xy_m[:, 1]),
                            np.interp(ts, t.t_s, yaw)])


def nees(pose: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per frame; NaN where P is singular (the start: the pose is known exactly)."""
    e = pose - truth
    e[:, 2] = (e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    out = np.full(len(e), np.nan)
    for k in range(len(e)):
        try:
            out[k] = float(e[k] @ np.linalg.solve(cov[k], e[k]))
        except np.linalg.LinAlgError:
            pass
    return out


@dataclass(frozen=True)
class NeesFigures:
    case: str
    frames: int
    mean_nees: float
    median_nees: float
    frac_above_p95: float
    pos_rmse_m: float
    yaw_rmse_deg: float
    map: int
    numeric_failures: int
    node_match: str  # "yes", "NO", or "-" when not checked

    def row(self) -> str:
        return (f"| {self.case} | {self.frames} | {self.mean_nees:.2f} | {self.median_nees:.2f} | "
                f"{100 * self.frac_above_p95:.1f} | {self.pos_rmse_m:.3f} | {self.yaw_rmse_deg:.3f} | {self.map} | "
                f"{self.numeric_failures} | {self.node_match} |")


TABLE_HEAD = ("| case | frames | mean NEES | median NEES | % frames > chi2(3) 95 % | pos RMSE [m] | yaw RMSE [deg] | "
              "map | numeric failures | = node |\n|---|---|---|---|---|---|---|---|---|---|")


def figures(case: str, run: ProbeRun, truth: np.ndarray, node_match: str = "-",
            skip_s: float = 1.0) -> tuple[NeesFigures, np.ndarray]:
    """The run's figures over the frames after the first skip_s (the pose starts known exactly: P = 0)."""
    v = nees(run.pose, run.cov, truth)
    t = (run.stamp_us - run.stamp_us[0]) * 1e-6
    sel = (t >= skip_s) & np.isfinite(v)
    err = run.pose - truth
    dyaw = (err[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    fig = NeesFigures(case, int(sel.sum()), float(np.mean(v[sel])), float(np.median(v[sel])),
                      float(np.mean(v[sel] > CHI2_3_P95)), float(np.sqrt(np.mean(np.sum(err[sel, :2] ** 2, axis=1)))),
                      float(np.degrees(np.sqrt(np.mean(dyaw[sel] ** 2)))), run.counters.get("map", -1),
                      run.counters.get("numeric_failures", -1), node_match)
    return fig, v


def node_matches(node: Path, run_dir: Path, out_dir: Path, run: ProbeRun, config: Path | None, seed: int) -> str:
    """Replays the node on the run and compares its poses.csv with the probe's poses, bit for bit."""
    from harness import evaluate
    from harness.node import run_replay

    run_replay(run_dir, out_dir, algorithm="ekf", seed=seed, config=config, node=node,
               extra_args=["--timeline-period", "0"])
    p = evaluate.load_poses_csv(out_dir / "poses.csv")
    ok = (len(p) == len(run.pose) and np.array_equal(p.xy_m, run.pose[:, :2])
          and np.array_equal(p.yaw_rad, run.pose[:, 2]))
    return "yes" if ok else "NO"


# ------------------------------------------------------------------------------------------ cases


@dataclass(frozen=True)
class NeesJob:
    case_id: str
    track_index: int
    run_seed: int
    laps: int
    run_dir: str
    out_dir: str
    build_dir: str
    config: str | None
    check_node: bool


def cases(n_tracks: int, seeds: int, laps: int, out: Path, build_dir: Path, config: Path | None,
          check_node: bool = False, first: int = 0) -> list[NeesJob]:
    from harness import robust

    tracks = robust.generated_tracks(first + n_tracks)[first:]
    jobs = []
    for c in robust.make_cases(tracks, seeds, laps, out):
        if c.run_seed in TUNING_SEEDS or c.run_seed in THESIS_SEEDS:
            raise NeesError(f"{c.case_id}: run seed {c.run_seed} is a tuning or thesis seed")
        jobs.append(NeesJob(c.case_id, c.track.index, c.run_seed, laps, c.run_dir, str(out / c.case_id),
                            str(build_dir), str(config) if config else None, check_node))
    return jobs


def _simulate(job: NeesJob) -> None:
    from harness import record, robust, sim

    if (Path(job.run_dir) / "meta.json").exists():
        return
    spec = robust.generated_tracks(job.track_index + 1)[job.track_index]
    result = sim.simulate(robust.load_spec(spec), sim.SimConfig(seed=job.run_seed, laps=job.laps, randomise=True))
    record.write_run(result, job.run_dir, track_source=spec.source)


def evaluate_job(job: NeesJob) -> tuple[NeesFigures, str]:
    """Simulate (or reuse) the case, run the probe, compute the figures; also writes OUT/<case>.csv."""
    _simulate(job)
    build = Path(job.build_dir)
    probe = build / "tests" / "ekf_probe"
    cfg = Path(job.config) if job.config else None
    run = run_probe(probe, probe_input(Path(job.run_dir), cfg, seed=job.run_seed))
    truth = truth_at(Path(job.run_dir), run.stamp_us)
    match = "-"
    if job.check_node:
        match = node_matches(build / "firmware" / "coneslam-node", Path(job.run_dir), Path(job.out_dir) / "node", run,
                             cfg, job.run_seed)
    fig, v = figures(job.case_id, run, truth, match)
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "nees.csv", np.column_stack([run.stamp_us * 1e-6, v]), delimiter=",", header="t,nees",
               comments="", fmt="%.6f")
    return fig, run.log


def plot(figs: Sequence[NeesFigures], out: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for f in figs:
        d = np.loadtxt(out / f.case / "nees.csv", delimiter=",", skiprows=1).reshape(-1, 2)
        ax.semilogy(d[:, 0] - d[0, 0], d[:, 1], lw=0.6, label=f.case)
    ax.axhline(3.0, color="k", lw=1, label="3 (consistent mean)")
    ax.axhline(CHI2_3_P95, color="k", ls="--", lw=1, label="chi2(3) 95 %")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pose NEES")
    ax.legend(fontsize=6)
    png = out / "nees.png"
    fig.savefig(png, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return png


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.nees", description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks", type=int, default=6, help="generated tracks (trackgen seeds 1000+i)")
    ap.add_argument("--first", type=int, default=0, help="index of the first generated track")
    ap.add_argument("--seeds", type=int, default=1, help="runs per track")
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    ap.add_argument("--build", type=Path, default=Path(os.environ.get("CS_BUILD_DIR", REPO_ROOT / "build")))
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--check-node", action="store_true", help="also replay the node: its poses must be the probe's")
    args = ap.parse_args(argv)
    jobs = cases(args.tracks, args.seeds, args.laps, args.out, args.build, args.config, args.check_node, args.first)
    t0 = time.perf_counter()
    figs: list[NeesFigures] = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for i, (f, _) in enumerate(pool.map(evaluate_job, jobs)):
            figs.append(f)
            print(f"[{i + 1}/{len(jobs)}] {f.case}: mean NEES {f.mean_nees:.2f} ({time.perf_counter() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
    table = TABLE_HEAD + "\n" + "\n".join(f.row() for f in figs)
    means = np.array([f.mean_nees for f in figs])
    summary = (f"EKF pose NEES, {len(figs)} runs, {args.laps} laps, config {args.config}: median of the mean NEES "
               f"{np.median(means):.2f} (consistent: 3; 95 % bound per frame {CHI2_3_P95:.3f})\n\n{table}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.md").write_text(summary)
    png = plot(figs, args.out)
    print(summary)
    print(f"summary: {args.out / 'summary.md'}" + (f", plot: {png}" if png else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
