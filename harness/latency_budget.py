"""Latency budget check: replays the thesis's Autocross and a procedural 1000-cone track with the
default configuration (config/coneslam.ini), reads each stats.json, prints the figures, and fails when
the worst-case update latency exceeds `[loop] latency_budget_us`. Measured on the host, never in a VM.

    python -m harness.latency_budget [--config config/coneslam.ini] [--out out/latency] [--algorithms fastslam2]
"""

from __future__ import annotations

import argparse
import configparser
import sys
from pathlib import Path

from harness.node import REPO_ROOT, run_replay
from harness.suite import make_run

RUNS = (("autocross", REPO_ROOT / "tracks" / "autocross.csv", 1), ("gen_1000", REPO_ROOT / "tracks" / "gen_1000.csv", 1))


def budget_us(config: Path) -> float:
    cp = configparser.ConfigParser(inline_comment_prefixes=(";",))
    cp.read(config)
    return float(cp["loop"]["latency_budget_us"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.latency_budget", description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, default=REPO_ROOT / "config" / "coneslam.ini")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "latency")
    ap.add_argument("--algorithms", default="fastslam2", help="comma-separated (default: the config's default)")
    args = ap.parse_args(argv)
    budget = budget_us(args.config)
    worst = 0.0
    print(f"latency budget {budget:.0f} us (from {args.config})")
    print(f"{'run':<12} {'algorithm':<10} {'frames':>7} {'median_us':>10} {'p99_us':>9} {'max_us':>9} {'margin':>8}")
    for name, track, seed in RUNS:
        run_dir = args.out / f"{name}_s{seed}"
        if not (run_dir / "meta.json").exists():
            make_run(track, seed, run_dir)
        for algo in args.algorithms.split(","):
            r = run_replay(run_dir, args.out / f"{name}_{algo}", algorithm=algo, seed=seed, config=args.config)
            lat = r.stats["latency_us"]
            worst = max(worst, float(lat["max"]))
            print(f"{name:<12} {algo:<10} {lat['count']:>7} {lat['median']:>10.1f} {lat['p99']:>9.1f} "
                  f"{lat['max']:>9.1f} {budget / max(lat['max'], 1e-9):>7.1f}x")
    ok = worst <= budget
    print(f"worst case {worst:.1f} us {'within' if ok else 'OVER'} the budget of {budget:.0f} us "
          f"(margin {budget / max(worst, 1e-9):.1f}x)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
