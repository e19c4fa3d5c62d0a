"""coneslam harness CLI.

    python -m harness demo [--track tracks/autocross.csv] [--seed 1] [--out out/demo]
    python -m harness record ...      (harness.record: simulate a track, write a run directory)
    python -m harness evaluate ...    (harness.evaluate: metrics and plots of one run)
    python -m harness suite ...       (harness.suite: tracks x seeds x algorithms in parallel)
    python -m harness suite --robust  (harness.robust: untuned node on unseen tracks and randomised cars)
    python -m harness robust ...      (the same)
    python -m harness drift ...       (harness.drift: RPE and first-lap error of one run, --dr for dead reckoning)
    python -m harness trackgen ...    (harness.trackgen: a procedural FS-like track)
    python -m harness thesis-tracks   (harness.thesis_tracks: rewrite the thesis's five test tracks)
    python -m harness import-bag ...  (harness.bags: a rosbag2, MCAP or sqlite3, to a run directory)
    python -m harness export-bag ...  (harness.bags: a run and the node's outputs to a rosbag2)
    python -m harness map-convert MAPFILE OUT.csv [--format eufs|track]  (harness.mapfile: a map file to a track CSV)
    python -m harness studio [--port N] [--no-browser]   (harness.studio: draw, drive, replay, view; docs/studio.md)
    python -m harness export-mcap RUN [OUT]  (harness.mcap_export: a run and the node's outputs for Foxglove)
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Callable
from pathlib import Path

from harness.node import REPO_ROOT, run_replay

ALGORITHMS = ("fastslam2", "ekf")


def demo(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness demo",
                                 description="Simulate a track, run FastSLAM 2.0 and EKF SLAM on it through "
                                             "coneslam-node --replay, print the thesis-style tables and write plots.")
    ap.add_argument("--track", type=Path, default=REPO_ROOT / "tracks" / "autocross.csv")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "demo")
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS))
    args = ap.parse_args(argv)

    import numpy as np

    from harness import evaluate, plots, record, sim  # heavy imports after argument parsing

    run_dir = args.out / "run"
    t0 = time.perf_counter()
    track = record.load_track_file(args.track)
    result = sim.simulate(track, sim.SimConfig(seed=args.seed), np.random.default_rng(args.seed))
    record.write_run(result, run_dir, track_source=str(args.track))
    print(f"simulated {args.track.name} (seed {args.seed}) into {run_dir} in {time.perf_counter() - t0:.1f} s")
    summaries = []
    for algo in args.algorithms.split(","):
        out_dir = args.out / algo
        node = run_replay(run_dir, out_dir, algorithm=algo, seed=args.seed)
        print(node.log.strip())
        rm = plots.evaluate_run(run_dir, out_dir, algorithm=algo)
        print(f"\n===== {algo} =====")
        print(evaluate.report_text(rm))
        summaries.append((algo, rm))
        print(f"plots and metrics: {out_dir}")
    print("\n===== summary (thesis Table 5.11 beside ours) =====")
    for _algo, rm in summaries:
        header, rows = evaluate.summary_table(rm)
        print(evaluate.text_table(header, rows))
    return 0


# Command -> (module, entry point taking the remaining arguments); a module is imported only when its command
# runs, so `python -m harness evaluate` never loads the simulator, nor `record` matplotlib.
COMMANDS: dict[str, tuple[str, str]] = {
    "record": ("harness.record", "main"),
    "evaluate": ("harness.plots", "evaluate_main"),
    "suite": ("harness.suite", "main"),
    "robust": ("harness.robust", "main"),
    "drift": ("harness.drift", "main"),
    "trackgen": ("harness.trackgen", "main"),
    "map-convert": ("harness.mapfile", "main"),
    "import-bag": ("harness.bags", "import_main"),
    "export-bag": ("harness.bags", "export_main"),
    "studio": ("harness.studio.server", "main"),
    "export-mcap": ("harness.mcap_export", "main"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd == "demo":
        return demo(rest)
    if cmd == "thesis-tracks":  # takes no arguments
        from harness import thesis_tracks
        return int(thesis_tracks.main() or 0)
    if cmd in COMMANDS:
        module, function = COMMANDS[cmd]
        entry: Callable[[list[str]], int] = getattr(importlib.import_module(module), function)
        return entry(rest)
    print(f"unknown command {cmd!r}\n{__doc__}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
