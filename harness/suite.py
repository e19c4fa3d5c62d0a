"""A suite: tracks x seeds x algorithms, simulated, replayed through the node and evaluated, in parallel.

    python -m harness.suite --tracks acceleration,skidpad --seeds 0-4 --algorithms fastslam2,ekf \
        [--node build/firmware/coneslam-node] [--out out/suite] [--workers N]
    python -m harness.suite --robust [...]   (the robustness suite: harness/robust.py and its options)

Two phases over a ProcessPoolExecutor (workers = os.cpu_count() unless told), each with a progress bar:
1. simulate + record one run directory per (track, seed) — :func:`make_run`, the adapter onto
   ``harness.sim`` / ``harness.record``; both algorithms replay the same run;
2. per (track, seed, algorithm): ``NODE --replay RUN_DIR --out OUT_DIR --algorithm A --seed N`` (its
   output into ``OUT_DIR/node.log``), then ``harness.evaluate`` on OUT_DIR.

Layout under ``--out``: ``runs/<track>/seed<N>/`` (run dirs), ``out/<track>/seed<N>/<algorithm>/`` (node
outputs, metrics, plots), and the summary: ``results.csv`` (one row per job), ``summary.csv`` and
``summary.md`` (per track x algorithm: mean and worst over seeds of each metric, beside the thesis's
figures), ``summary.png``. The summary names the node binary and its SHA-256, so a table always says
which program produced it; a job that failed is counted and listed, never averaged in.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import math
import os
import subprocess
import sys
import time
import traceback
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from tqdm import tqdm

from harness.thesis import THESIS_ALGORITHM_LABELS, thesis_result

DEFAULT_NODE = Path("build/firmware/coneslam-node")
DEFAULT_TRACKS_DIR = Path("tracks")
DEFAULT_TRACKS = ("acceleration", "wide", "simple0", "skidpad", "autocross")
DEFAULT_ALGORITHMS = ("fastslam2", "ekf")
NODE_TIMEOUT_S = 600.0

# The per-run summary keys (harness.evaluate.RunMetrics.summary) the suite aggregates, and which way is
# worse: "max" = a larger value is worse, "min" = a smaller one is.
SUITE_METRICS: tuple[tuple[str, str, str], ...] = (
    ("n_detected", "Detected", "max"),
    ("n_in_radius", "In radius", "min"),
    ("n_off_side", "Off side", "max"),
    ("n_off_side_except_orange", "Off side w/o small orange", "max"),
    ("n_off_side_orange", "Off side small orange", "max"),
    ("mean_mse_m2", "Mean MSE [m²]", "max"),
    ("n_missed", "Missed", "max"),
    ("n_duplicated", "Duplicated", "max"),
    ("corridor_weighted_mse_m2", "Corridor-weighted MSE [m²]", "max"),
    ("max_inward_error_m", "Max inward error [m]", "max"),
    ("pose_rmse_m", "Pose RMSE [m]", "max"),
    ("yaw_rmse_deg", "Yaw RMSE [deg]", "max"),
    ("live_mean_coverage", "Live coverage", "min"),
    ("latency_median_us", "Latency median [µs]", "max"),
    ("latency_p99_us", "Latency p99 [µs]", "max"),
    ("latency_max_us", "Latency max [µs]", "max"),
    # The oracle map (harness.oracle: true poses and association, same detections) and the node's map after
    # its best rigid fit (harness.rigid_fit); their own table in summary.md.
    ("n_in_radius_oracle", "Oracle in radius", "min"),
    ("mean_mse_m2_oracle", "Oracle MSE [m²]", "max"),
    ("in_radius_ratio_node_oracle", "In radius node/oracle", "min"),
    ("mse_ratio_node_oracle", "MSE node/oracle", "max"),
    ("n_in_radius_fit", "In radius after rigid fit", "min"),
    ("mean_mse_m2_fit", "MSE after rigid fit [m²]", "max"),
)
ORACLE_FIT_KEYS = ("n_in_radius_oracle", "mean_mse_m2_oracle", "in_radius_ratio_node_oracle", "mse_ratio_node_oracle",
                   "n_in_radius_fit", "mean_mse_m2_fit")
# Thesis Table 5.11 figures per summary key.
THESIS_KEYS = {"n_detected": "n_detected", "n_in_radius": "n_in_radius", "n_off_side": "n_off_side",
               "mean_mse_m2": "mean_mse_m2"}


class SuiteError(RuntimeError):
    """The suite cannot start (no node, no track); the message says what to do."""


# ------------------------------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class RunJob:
    """Simulate and record one (track, seed)."""

    track: str
    track_path: str
    seed: int
    run_dir: str
    randomise: bool = False  # a randomised car (harness/car_errors.py) instead of the thesis's exact one


@dataclass(frozen=True)
class NodeJob:
    """Replay one run through the node with one algorithm, then evaluate."""

    track: str
    seed: int
    algorithm: str
    run_dir: str
    out_dir: str
    node: str
    radius_m: float = 0.5
    write_plots: bool = True
    timeout_s: float = NODE_TIMEOUT_S


@dataclass
class JobResult:
    track: str
    seed: int
    algorithm: str
    ok: bool
    out_dir: str
    duration_s: float
    summary: dict[str, Any] = field(default_factory=dict)  # RunMetrics.summary() when ok
    error: str = ""  # why not, when not ok


def make_run(track_path: str | Path, seed: int, run_dir: str | Path, randomise: bool = False, laps: int = 1) -> Path:
    """Simulate ``track_path`` with ``seed`` and write the run directory (docs/formats.md) to ``run_dir``.

    The adapter onto the simulator: ``harness.record.load_track_file`` reads the track, ``harness.sim``
    drives it with ``SimConfig(seed=seed)`` and a ``numpy.random.default_rng(seed)``, and
    ``harness.record.write_run`` writes can.log, cones.jsonl, truth.csv, track.csv and meta.json.
    ``randomise``: the seed also draws the car's physical errors (``SimConfig(randomise=True)``).
    ``laps``: laps of a closed track (two or more let the back-end close the lap and adopt its map).
    """
    from harness import record, sim  # imported in the worker: python-can and cantools are not light

    track = record.load_track_file(Path(track_path))
    result = sim.simulate(track, sim.SimConfig(seed=seed, randomise=randomise, laps=laps), np.random.default_rng(seed))
    return record.write_run(result, run_dir, track_source=str(track_path))


def run_simulation(job: RunJob) -> tuple[RunJob, str]:
    """Phase 1 worker: returns the job and an error text ('' when it went well)."""
    try:
        make_run(job.track_path, job.seed, job.run_dir, job.randomise)
        return job, ""
    except Exception:  # a worker reports, the suite goes on with the other runs
        return job, traceback.format_exc(limit=4)


def node_command(job: NodeJob) -> list[str]:
    return [job.node, "--replay", job.run_dir, "--out", job.out_dir, "--algorithm", job.algorithm,
            "--seed", str(job.seed)]


def run_node_and_evaluate(job: NodeJob) -> JobResult:
    """Phase 2 worker: the node's replay into OUT_DIR (log in node.log), then the evaluator."""
    from harness import evaluate  # after fork/spawn, in the worker

    t0 = time.perf_counter()
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def failed(msg: str) -> JobResult:
        return JobResult(job.track, job.seed, job.algorithm, False, job.out_dir, time.perf_counter() - t0, error=msg)

    log_path = out / "node.log"
    try:
        with log_path.open("w") as log:
            proc = subprocess.run(node_command(job), stdout=log, stderr=subprocess.STDOUT, timeout=job.timeout_s,
                                  check=False)
    except subprocess.TimeoutExpired:
        return failed(f"node timed out after {job.timeout_s:g} s (log: {log_path})")
    except OSError as e:
        return failed(f"node could not start: {e}")
    if proc.returncode != 0:
        return failed(f"node exited with {proc.returncode} (log: {log_path})")
    try:
        from harness import plots  # the evaluation with its pictures (matplotlib only in the workers)

        rm = plots.evaluate_run(job.run_dir, job.out_dir, params=evaluate.EvalParams(radius_m=job.radius_m),
                                   algorithm=job.algorithm, write_plots=job.write_plots)
    except Exception as e:  # noqa: BLE001 - a bad output is this job's failure, not the suite's
        return failed(f"evaluation failed: {type(e).__name__}: {e}")
    return JobResult(job.track, job.seed, job.algorithm, True, job.out_dir, time.perf_counter() - t0,
                     summary=rm.summary())


# ------------------------------------------------------------------------------------------- aggregation


def _finite(values: Iterable[Any]) -> np.ndarray:
    out = []
    for v in values:
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(f):
            out.append(f)
    return np.asarray(out, dtype=float)


def aggregate(results: Sequence[JobResult]) -> list[dict[str, Any]]:
    """Per (track, algorithm), in first-seen order: runs, failures, and for each metric the mean and the
    worst over the successful seeds (nan when no seed gave a finite value), plus the thesis's figures."""
    groups: dict[tuple[str, str], list[JobResult]] = {}
    for r in results:
        groups.setdefault((r.track, r.algorithm), []).append(r)
    rows = []
    for (track, algorithm), rs in groups.items():
        ok = [r for r in rs if r.ok]
        row: dict[str, Any] = {
            "track": track, "algorithm": algorithm, "n_runs": len(rs), "n_failed": len(rs) - len(ok),
            "seeds": " ".join(str(r.seed) for r in sorted(rs, key=lambda r: r.seed)),
            "failed_seeds": " ".join(str(r.seed) for r in sorted(rs, key=lambda r: r.seed) if not r.ok),
            "n_true": _first_finite(r.summary.get("n_true") for r in ok),
        }
        for key, _, worse in SUITE_METRICS:
            vals = _finite(r.summary.get(key) for r in ok)
            row[f"{key}_mean"] = float(vals.mean()) if len(vals) else math.nan
            row[f"{key}_worst"] = (float(vals.max() if worse == "max" else vals.min())) if len(vals) else math.nan
        th = thesis_result(track, algorithm)
        for key, th_key in THESIS_KEYS.items():
            row[f"thesis_{key}"] = getattr(th.summary, th_key) if th is not None else math.nan
        row["thesis_n_true"] = th.summary.n_true_detected if th is not None else math.nan
        rows.append(row)
    return rows


def _first_finite(values: Iterable[Any]) -> float:
    v = _finite(values)
    return float(v[0]) if len(v) else math.nan


def _cell(v: Any, key: str) -> str:
    """A number for the tables: counts without decimals when whole, µs whole, the rest 4 decimals."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(f):
        return "–"
    if key.startswith("n_"):
        return f"{f:.0f}" if f.is_integer() else f"{f:.1f}"
    if key.endswith("_us"):
        return f"{f:.0f}"
    if key.endswith("_deg") or key.endswith("coverage") or "_ratio_" in key:
        return f"{f:.3f}"
    return f"{f:.4f}"


def _mean_worst(row: dict[str, Any], key: str) -> str:
    return f"{_cell(row[f'{key}_mean'], key)} / {_cell(row[f'{key}_worst'], key)}"


def summary_markdown(groups: Sequence[dict[str, Any]], results: Sequence[JobResult], node: str,
                     node_sha256: str, title: str = "coneslam suite") -> str:
    """The suite's summary: thesis Table 5.11 columns (mean / worst over seeds) with the thesis row beneath,
    then our further metrics, then failures."""
    lines = [f"# {title}", "",
             f"Node: `{node}` (sha256 `{node_sha256}`). {len(results)} jobs, "
             f"{sum(1 for r in results if not r.ok)} failed. Each cell: mean / worst over the seeds that ran.", "",
             "## Like thesis Table 5.11", "",
             "| Test case | Algorithm | Seeds | Detected | In radius | Off side | Mean MSE [m²] | "
             "Off side w/o small orange |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for g in groups:
        n_true = _cell(g["n_true"], "n_true")
        lines.append(f"| {g['track']} | {g['algorithm']} | {g['n_runs'] - g['n_failed']}/{g['n_runs']} | "
                     f"{_mean_worst(g, 'n_detected')} of {n_true} | {_mean_worst(g, 'n_in_radius')} of {n_true} | "
                     f"{_mean_worst(g, 'n_off_side')} | {_mean_worst(g, 'mean_mse_m2')} | "
                     f"{_mean_worst(g, 'n_off_side_except_orange')} |")
        th = thesis_result(g["track"], g["algorithm"])
        if th is not None:
            s = th.summary
            lines.append(f"| ↳ thesis (Table {th.table}) | {THESIS_ALGORITHM_LABELS[g['algorithm']]} | 1 | "
                         f"{s.n_detected} / {s.n_true_detected} | {s.n_in_radius} / {s.n_true_in_radius} | "
                         f"{s.n_off_side} | {s.mean_mse_m2:.4f} | |")
    lines += ["", "Thesis rows are Table 5.11 as printed (see `harness/thesis.py` for its known typos).", "",
              "## Beyond the thesis", ""]
    extra = [(k, label) for k, label, _ in SUITE_METRICS if k not in ORACLE_FIT_KEYS
             and k not in ("n_detected", "n_in_radius", "n_off_side", "mean_mse_m2", "n_off_side_except_orange")]
    oracle_fit = [(k, label) for k, label, _ in SUITE_METRICS if k in ORACLE_FIT_KEYS]
    sections: list[tuple[str, list[tuple[str, str]]]] = [
        ("", extra), ("Map vs oracle, and after the best rigid fit", oracle_fit)]
    for title, cols in sections:
        if title:
            lines += ["", f"## {title}", "", "The oracle (true poses and association on the same detections) is "
                      "the physical limit of the map; the rigid fit shows a displaced-but-consistent map. Raw "
                      "scores stay the bar.", ""]
        lines.append("| Test case | Algorithm | " + " | ".join(label for _, label in cols) + " |")
        lines.append("|---|---|" + "---:|" * len(cols))
        for g in groups:
            cells = " | ".join(_mean_worst(g, k) for k, _ in cols)
            lines.append(f"| {g['track']} | {g['algorithm']} | {cells} |")
    failed = [r for r in results if not r.ok]
    if failed:
        lines += ["", "## Failed jobs", ""]
        lines += [f"- {r.track} seed {r.seed} {r.algorithm}: {r.error.strip().splitlines()[-1] if r.error else '?'}"
                  f" (`{r.out_dir}`)" for r in failed]
    lines.append("")
    return "\n".join(lines)


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})


def result_rows(results: Sequence[JobResult]) -> list[dict[str, Any]]:
    rows = []
    for r in sorted(results, key=lambda r: (r.track, r.algorithm, r.seed)):
        d = {k: v for k, v in asdict(r).items() if k != "summary"}
        d["error"] = d["error"].strip().splitlines()[-1] if d["error"] else ""
        d.update(r.summary)
        rows.append(d)
    return rows


def write_summary(results: Sequence[JobResult], suite_dir: str | Path, node: str, node_sha256: str,
                  plots: bool = True) -> list[dict[str, Any]]:
    """results.csv, summary.csv, summary.md (and summary.png) into ``suite_dir``; returns the groups."""
    suite_dir = Path(suite_dir)
    suite_dir.mkdir(parents=True, exist_ok=True)
    groups = aggregate(results)
    write_csv(result_rows(results), suite_dir / "results.csv")
    write_csv(groups, suite_dir / "summary.csv")
    (suite_dir / "summary.md").write_text(summary_markdown(groups, results, node, node_sha256))
    if plots and groups:
        from harness import plots as plots_module

        plots_module.plot_suite_summary(groups, suite_dir / "summary.png")
    return groups


# ------------------------------------------------------------------------------------------- the suite


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def resolve_track(name_or_path: str, tracks_dir: Path) -> tuple[str, Path]:
    p = Path(name_or_path)
    if p.suffix in (".csv", ".yaml", ".yml") and p.exists():
        return p.stem, p
    for ext in (".csv", ".yaml"):
        cand = tracks_dir / f"{name_or_path}{ext}"
        if cand.exists():
            return name_or_path, cand
    raise SuiteError(f"track {name_or_path!r}: neither a file nor {tracks_dir}/{name_or_path}.csv")


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> 0..4, '1,3,7' -> those, '5' -> 0..4 (a count)."""
    text = text.strip()
    if "-" in text and "," not in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    if "," in text:
        return [int(s) for s in text.split(",") if s.strip()]
    return list(range(int(text)))


def _drive(executor: Executor | None, fn: Callable[[Any], Any], jobs: Sequence[Any], desc: str) -> list[Any]:
    """Run ``fn`` over ``jobs`` (in the executor, or inline when None) with a progress bar."""
    out = []
    with tqdm(total=len(jobs), desc=desc, unit="job", dynamic_ncols=True) as bar:
        if executor is None:
            for j in jobs:
                out.append(fn(j))
                bar.update()
        else:
            futures: list[Future[Any]] = [executor.submit(fn, j) for j in jobs]
            for fut in as_completed(futures):
                out.append(fut.result())
                bar.update()
    return out


def run_suite(tracks: Sequence[tuple[str, Path]], seeds: Sequence[int], algorithms: Sequence[str], node: str | Path,
              suite_dir: str | Path, workers: int | None = None, radius_m: float = 0.5, reuse_runs: bool = False,
              write_plots: bool = True, timeout_s: float = NODE_TIMEOUT_S,
              simulate_fn: Callable[[RunJob], tuple[RunJob, str]] = run_simulation,
              randomise: bool = False) -> list[JobResult]:
    """Both phases, then the summary. workers None = os.cpu_count(); 0 = inline (no processes)."""
    node = Path(node)
    if not node.is_file() or not os.access(node, os.X_OK):
        raise SuiteError(f"node {node}: not an executable file; build it first (cmake --build build) or pass --node")
    suite_dir = Path(suite_dir)
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    run_jobs = [RunJob(t, str(p), s, str(suite_dir / "runs" / t / f"seed{s}"), randomise) for t, p in tracks
                for s in seeds]
    executor: ProcessPoolExecutor | None = ProcessPoolExecutor(max_workers=n_workers) if n_workers > 0 else None
    try:
        todo = [j for j in run_jobs if not (reuse_runs and (Path(j.run_dir) / "meta.json").exists())]
        sim_errors = {(j.track, j.seed): err for j, err in _drive(executor, simulate_fn, todo, "simulate") if err}
        node_jobs = [NodeJob(j.track, j.seed, a, j.run_dir, str(suite_dir / "out" / j.track / f"seed{j.seed}" / a),
                             str(node.resolve()), radius_m, write_plots, timeout_s)
                     for j in run_jobs for a in algorithms if (j.track, j.seed) not in sim_errors]
        results: list[JobResult] = _drive(executor, run_node_and_evaluate, node_jobs, "node+evaluate")
    finally:
        if executor is not None:
            executor.shutdown()
    for (track, seed), err in sim_errors.items():
        for a in algorithms:
            results.append(JobResult(track, seed, a, False, "", 0.0, error=f"simulation failed: {err}"))
    results.sort(key=lambda r: (r.track, r.algorithm, r.seed))
    write_summary(results, suite_dir, str(node), file_sha256(node), plots=write_plots)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--robust" in argv:  # the robustness suite (harness/robust.py) has its own options
        from harness import robust

        return robust.main([a for a in argv if a != "--robust"])
    ap = argparse.ArgumentParser(prog="python -m harness.suite", description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", default=",".join(DEFAULT_TRACKS),
                    help="comma-separated names (tracks/<name>.csv) or files")
    ap.add_argument("--tracks-dir", type=Path, default=DEFAULT_TRACKS_DIR)
    ap.add_argument("--seeds", default="0-4", help="'0-4', '1,3,7' or a count")
    ap.add_argument("--algorithms", default=",".join(DEFAULT_ALGORITHMS))
    ap.add_argument("--node", type=Path, default=DEFAULT_NODE, help=f"the node binary (default {DEFAULT_NODE})")
    ap.add_argument("--out", type=Path, default=Path("out/suite"), help="suite directory")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: os.cpu_count(); 0 = inline)")
    ap.add_argument("--radius", type=float, default=0.5, help="match radius in metres")
    ap.add_argument("--reuse-runs", action="store_true", help="keep run dirs that already have meta.json")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--randomise", action="store_true",
                    help="each seed also draws a randomised car (steering offset, wheel radii, understeer, gyro bias, "
                         "perception): the thesis's cases on a car the node was not tuned on")
    ap.add_argument("--timeout", type=float, default=NODE_TIMEOUT_S, help="per node run, seconds")
    args = ap.parse_args(argv)
    try:
        tracks = [resolve_track(t.strip(), args.tracks_dir) for t in args.tracks.split(",") if t.strip()]
        algorithms = [a.strip() for a in args.algorithms.split(",") if a.strip()]
        results = run_suite(tracks, parse_seeds(args.seeds), algorithms, args.node, args.out, args.workers,
                            args.radius, args.reuse_runs, not args.no_plots, args.timeout,
                            randomise=args.randomise)
    except SuiteError as e:
        print(f"suite: {e}", file=sys.stderr)
        return 2
    print((args.out / "summary.md").read_text())
    n_failed = sum(1 for r in results if not r.ok)
    print(f"wrote {args.out / 'summary.md'}, summary.csv, results.csv" + (", summary.png" if not args.no_plots else ""))
    if n_failed:
        print(f"{n_failed} job(s) failed; see the 'Failed jobs' section and each node.log", file=sys.stderr)
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
