#!/usr/bin/env python3
"""Side by side: coneslam's FastSLAM 2.0 against PythonRobotics' FastSLAM 2.0 on one recorded run.

    python bench/pythonrobotics_compare.py PYTHONROBOTICS_CHECKOUT --run RUN_DIR [--node NODE]
                                           [--frames N] [--particles N]

PYTHONROBOTICS_CHECKOUT is a checkout of AtsushiSakai/PythonRobotics (MIT). It is imported from where
it is, never copied into this repository: its SLAM/FastSLAM2/fast_slam2.py is run as it is, through
its own functions (fast_slam2(particles, u, z) per frame), with its module constants set for the run
(N_PARTICLE, NTH, DT, Q).

The run is a coneslam run directory as `python -m harness record` writes it (it needs cones_truth.jsonl
and truth.csv, which the golden runs in tests/golden/ do not carry). The two
filters run one after the other, never at once, on the same frames:
  1. coneslam-node --replay RUN --algorithm fastslam2 (the node's own per-frame latency of
     cs_slam_add_frame, CLOCK_MONOTONIC, from stats.json), default parameters (100 particles);
  2. PythonRobotics' fast_slam2() per frame, timed with time.perf_counter_ns around that call.
     It is given what it needs and cannot make itself: the true association (cones_truth.jsonl; false
     positives dropped), and odometry (speed, yaw rate) from the run's truth.csv. That favours its
     accuracy, not its cost, which is what is compared. numpy runs on one BLAS thread (as the node
     runs on one core), and its time is taken both as wall time and as the thread's CPU time.
With --frames N both see only the run's first N cone frames (and the CAN log up to the last of them).
Prints the latency distributions and the per-update ratio of the medians and of the worst cases:
PythonRobotics' thread CPU time over coneslam's wall time (the conservative way round on a shared
machine, where a 100 ms Python call is preempted far more often than a 300 us C one).
"""

from __future__ import annotations

import os

# One thread for numpy's BLAS/LAPACK, set before numpy loads: coneslam's update runs on one core, and a
# BLAS thread pool only adds hand-over cost to 2x2 and 3x3 products (on a loaded 2-core machine it
# made PythonRobotics' first frame take seconds).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent


def truncate_run(run: Path, frames: int, out: Path) -> Path:
    """The run's first `frames` cone frames and the CAN lines up to the last one's stamp, in out."""
    out.mkdir(parents=True, exist_ok=True)
    cones = run.joinpath("cones.jsonl").read_text().splitlines()[:frames]
    truth = run.joinpath("cones_truth.jsonl").read_text().splitlines()[:frames]
    t_end = json.loads(cones[-1])["t"] + 0.2  # the sync needs odometry a little past the last frame
    can = [ln for ln in run.joinpath("can.log").read_text().splitlines()
           if ln.startswith("(") and float(ln[1:ln.index(")")]) <= t_end]
    out.joinpath("cones.jsonl").write_text("\n".join(cones) + "\n")
    out.joinpath("cones_truth.jsonl").write_text("\n".join(truth) + "\n")
    out.joinpath("can.log").write_text("\n".join(can) + "\n")
    for name in ("meta.json", "track.csv", "truth.csv"):
        if run.joinpath(name).exists():
            out.joinpath(name).write_bytes(run.joinpath(name).read_bytes())
    return out


def run_coneslam(node: Path, run: Path, out: Path) -> dict:
    cmd = [str(node), "--replay", str(run), "--out", str(out), "--algorithm", "fastslam2", "--seed", "1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited with {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    stats = json.loads(out.joinpath("stats.json").read_text())
    return stats["latency_us"]


def load_frames(run: Path) -> tuple[list[float], list[np.ndarray]]:
    """Per cone frame: its stamp and z (3 x n: range, bearing, true landmark index)."""
    stamps, zs = [], []
    cones = run.joinpath("cones.jsonl").read_text().splitlines()
    truth = run.joinpath("cones_truth.jsonl").read_text().splitlines()
    for c_line, t_line in zip(cones, truth):
        c, t = json.loads(c_line), json.loads(t_line)
        cols = [[math.hypot(k["x"], k["y"]), math.atan2(k["y"], k["x"]), idx]
                for k, idx in zip(c["cones"], t["truth"]) if idx >= 0]
        stamps.append(float(c["t"]))
        zs.append(np.array(cols, dtype=float).T.reshape(3, -1))
    return stamps, zs


def odometry(run: Path, stamps: list[float]) -> list[np.ndarray]:
    """u = [speed; yaw rate] over each frame interval, from truth.csv (interpolated at the stamps)."""
    data = np.genfromtxt(run / "truth.csv", delimiter=",", names=True)
    t, v, yaw = data["t"], data["v"], np.unwrap(data["yaw"])
    us, prev = [], stamps[0]
    for s in stamps:
        dt = s - prev
        rate = (np.interp(s, t, yaw) - np.interp(prev, t, yaw)) / dt if dt > 0 else 0.0
        us.append(np.array([[float(np.interp(s, t, v))], [float(rate)]]))
        prev = s
    return us


def run_pythonrobotics(checkout: Path, run: Path, particles: int) -> tuple[np.ndarray, np.ndarray]:
    sys.path.insert(0, str(checkout))
    os.environ.setdefault("MPLBACKEND", "Agg")
    mod: Any = importlib.import_module("SLAM.FastSLAM2.fast_slam2")  # untyped, outside this repository
    meta = json.loads(run.joinpath("meta.json").read_text())
    perc = meta["noise"]["perception"]
    mod.N_PARTICLE = particles
    mod.NTH = particles / 1.5
    mod.Q = np.diag([perc["sigma_range_m"], perc["sigma_bearing_rad"]]) ** 2
    mod.show_animation = False
    np.random.seed(1)
    stamps, zs = load_frames(run)
    us = odometry(run, stamps)
    n_landmarks = sum(1 for _ in run.joinpath("track.csv").read_text().splitlines()[1:])
    ps = [mod.Particle(n_landmarks) for _ in range(particles)]
    wall_us, cpu_us = [], []
    prev = stamps[0]
    for k, (s, u, z) in enumerate(zip(stamps, us, zs)):
        mod.DT = s - prev if s > prev else 1e-3
        prev = s
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        ps = mod.fast_slam2(ps, u, z)
        wall_us.append((time.perf_counter_ns() - t0) / 1000.0)
        cpu_us.append((time.thread_time_ns() - c0) / 1000.0)
        if k % 100 == 0:
            print(f"  PythonRobotics: frame {k}/{len(stamps)}, {wall_us[-1] / 1000.0:.1f} ms", flush=True)
    return np.array(wall_us), np.array(cpu_us)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkout", type=Path, help="a PythonRobotics checkout (never committed here)")
    ap.add_argument("--run", type=Path, required=True,
                    help="a run directory with cones_truth.jsonl and truth.csv (python -m harness record)")
    ap.add_argument("--node", type=Path, default=None,
                    help="coneslam-node (default: $CS_BUILD_DIR/firmware/coneslam-node, else build/)")
    ap.add_argument("--frames", type=int, default=0, help="only the run's first N cone frames (0: all)")
    ap.add_argument("--particles", type=int, default=100, help="PythonRobotics' N_PARTICLE (coneslam: 100)")
    args = ap.parse_args(argv)
    if not args.checkout.joinpath("SLAM", "FastSLAM2", "fast_slam2.py").exists():
        ap.error(f"{args.checkout} has no SLAM/FastSLAM2/fast_slam2.py: not a PythonRobotics checkout")
    missing = [n for n in ("can.log", "cones.jsonl", "cones_truth.jsonl", "truth.csv", "track.csv", "meta.json")
               if not args.run.joinpath(n).exists()]
    if missing:
        ap.error(f"{args.run} has no {', '.join(missing)}: PythonRobotics needs the true association and odometry "
                 f"(a `python -m harness record` run directory has them; the golden runs do not)")
    node = args.node or Path(os.environ.get("CS_BUILD_DIR", REPO_ROOT / "build")) / "firmware" / "coneslam-node"
    if not node.exists():
        ap.error(f"{node} does not exist: build the project first")
    with tempfile.TemporaryDirectory(prefix="cs_prcompare_") as tmp:
        run = args.run
        if args.frames > 0:
            run = truncate_run(args.run, args.frames, Path(tmp) / "run")
        print(f"run {args.run} ({'first ' + str(args.frames) if args.frames > 0 else 'all'} frames)")
        print("1/2 coneslam FastSLAM 2.0 (coneslam-node --replay) ...", flush=True)
        ours = run_coneslam(node, run, Path(tmp) / "out")
        print("2/2 PythonRobotics FastSLAM 2.0 ...", flush=True)
        pr_wall, pr_cpu = run_pythonrobotics(args.checkout, run, args.particles)
    print(f"{'':34s} {'frames':>7s} {'median_us':>12s} {'p99_us':>12s} {'max_us':>12s}")
    print(f"{'coneslam, wall (node stats.json)':34s} {ours['count']:7d} {ours['median']:12.1f} {ours['p99']:12.1f} "
          f"{ours['max']:12.1f}")
    for name, lat in (("wall", pr_wall), ("thread CPU", pr_cpu)):
        med, p99, mx = (float(np.percentile(lat, q)) for q in (50, 99, 100))
        print(f"{'PythonRobotics, ' + name:34s} {len(lat):7d} {med:12.1f} {p99:12.1f} {mx:12.1f}")
    # Against PythonRobotics' thread CPU time: on a shared machine its long calls are preempted far
    # more often than coneslam's short ones, so its wall time would flatter the ratio.
    med, mx = float(np.median(pr_cpu)), float(np.max(pr_cpu))
    print(f"per-update ratio PythonRobotics (thread CPU) / coneslam (wall): median {med / ours['median']:.0f}x, "
          f"worst {mx / ours['max']:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
