"""Plots of an evaluated run and of a suite (matplotlib, Agg backend, PNG files).

The map plot follows the thesis's evaluator figures (5.1-5.10): true cones as dots coloured by class
with the match radius drawn around each, estimates as crosses, plus the driven (truth) and estimated
paths, off-side estimates and missed cones marked.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from harness import evaluate  # noqa: E402 - the pictures depend on the metrics, never the other way

if TYPE_CHECKING:
    from harness.evaluate import ConeMap, LatencyMetrics, LiveMapSeries, PoseErrorSeries, PoseSeries, RunMetrics
    from harness.track import Track

CLASS_COLOURS = {
    "blue": "#1f4fd6",
    "yellow": "#e0b000",
    "orange": "#ff8c00",
    "big_orange": "#c0392b",
    "unknown": "#7f7f7f",
}
CLASS_MARKER_SIZE = {"blue": 18, "yellow": 18, "orange": 14, "big_orange": 40, "unknown": 18}
DPI = 130


def _save(fig: Figure, path: Path) -> Path:
    """The end of every picture here: lay the figure out, write it to ``path`` (PNG at DPI), close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _figsize_for(xy: np.ndarray, width_in: float = 12.0) -> tuple[float, float]:
    """A figure size that keeps the track's aspect ratio within readable bounds."""
    if len(xy) == 0:
        return width_in, width_in * 0.6
    span = np.ptp(xy, axis=0) + 6.0
    ratio = float(span[1] / span[0])
    return width_in, float(np.clip(width_in * ratio, 3.5, 12.0))


def plot_map(track: Track, est: ConeMap, est_for_true: np.ndarray, true_for_est: np.ndarray,
             radius_m: float, path: str | Path, title: str = "",
             truth_xy_m: np.ndarray | None = None, est_path_xy_m: np.ndarray | None = None) -> Path:
    """Map vs truth: radius circles, true cones (dots), estimates (crosses), paths; PNG at ``path``."""
    path = Path(path)
    all_xy = np.vstack([a for a in (track.cones_xy_m, est.xy_m, truth_xy_m) if a is not None and len(a)]
                       or [np.zeros((1, 2))])
    fig, ax = plt.subplots(figsize=_figsize_for(all_xy))
    circles = [Circle((x, y), radius_m) for x, y in track.cones_xy_m]
    ax.add_collection(PatchCollection(circles, facecolor="#2ecc71", edgecolor="#27ae60", alpha=0.22,
                                      linewidth=0.5, zorder=1))
    if truth_xy_m is not None and len(truth_xy_m):
        ax.plot(truth_xy_m[:, 0], truth_xy_m[:, 1], "-", color="black", lw=1.0, alpha=0.7, zorder=2,
                label="driven path (truth)")
    if est_path_xy_m is not None and len(est_path_xy_m):
        ax.plot(est_path_xy_m[:, 0], est_path_xy_m[:, 1], "--", color="#c2185b", lw=1.0, zorder=3,
                label="estimated path")
    tags = np.asarray(track.tags, dtype=object)
    for tag, colour in CLASS_COLOURS.items():
        sel = tags == tag
        if sel.any():
            ax.scatter(track.cones_xy_m[sel, 0], track.cones_xy_m[sel, 1], s=CLASS_MARKER_SIZE[tag], c=colour,
                       marker="o", zorder=4, linewidths=0)
    # Error lines of matched pairs (the thesis's red line of case B).
    mt = np.flatnonzero(est_for_true >= 0)
    if len(mt):
        a, b = track.cones_xy_m[mt], est.xy_m[est_for_true[mt]]
        ax.plot(np.vstack([a[:, 0], b[:, 0]]), np.vstack([a[:, 1], b[:, 1]]), "-", color="red", lw=0.8, zorder=5)
    est_tags = np.asarray(est.tags, dtype=object)
    for tag, colour in CLASS_COLOURS.items():
        sel = est_tags == tag
        if sel.any():
            ax.scatter(est.xy_m[sel, 0], est.xy_m[sel, 1], s=36, c=colour, marker="x", linewidths=1.3, zorder=6)
    off = true_for_est < 0
    if off.any():
        ax.scatter(est.xy_m[off, 0], est.xy_m[off, 1], s=160, facecolors="none", edgecolors="red",
                   linewidths=1.4, zorder=7)
    missed = est_for_true < 0
    if missed.any():
        ax.scatter(track.cones_xy_m[missed, 0], track.cones_xy_m[missed, 1], s=160, facecolors="none",
                   edgecolors="black", linewidths=1.4, linestyle=":", zorder=7)
    handles: list[Artist] = [
        Line2D([], [], ls="", marker="o", color="grey", label="true cone"),
        Line2D([], [], ls="", marker="x", color="grey", label="estimate"),
        Line2D([], [], ls="", marker="o", markersize=11, markerfacecolor="#2ecc71", alpha=0.4,
               markeredgecolor="#27ae60", label=f"radius {radius_m:g} m"),
        Line2D([], [], ls="", marker="o", markersize=11, markerfacecolor="none", markeredgecolor="red",
               label=f"off side ({int(off.sum())})"),
        Line2D([], [], ls="", marker="o", markersize=11, markerfacecolor="none", markeredgecolor="black",
               label=f"missed ({int(missed.sum())})"),
    ]
    handles += [Line2D([], [], ls="", marker="o", color=CLASS_COLOURS[t], label=t)
                for t in CLASS_COLOURS if t in track.tags or t in est.tags]
    handles += ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_aspect("equal", adjustable="datalim")
    lo, hi = all_xy.min(axis=0) - 3.0, all_xy.max(axis=0) + 3.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title, fontsize=10)
    return _save(fig, path)


def plot_errors(series: PoseErrorSeries | None, live: LiveMapSeries | None, path: str | Path,
                title: str = "") -> Path | None:
    """Position and yaw error over time, and live-map coverage when available; None if nothing to plot."""
    panels = (1 if series is not None and len(series.t_s) else 0) * 2 + (1 if live is not None and len(live.t_s) else 0)
    if panels == 0:
        return None
    path = Path(path)
    fig, axes = plt.subplots(panels, 1, figsize=(10, 2.4 * panels + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    starts = [s.t_s[0] for s in (series, live) if s is not None and len(s.t_s)]
    t0 = min(starts)
    i = 0
    if series is not None and len(series.t_s):
        t = series.t_s - t0
        axes[0].plot(t, series.position_error_m, color="#1f77b4", lw=1.0)
        rmse = math.sqrt(float(np.mean(series.position_error_m ** 2)))
        axes[0].axhline(rmse, color="#1f77b4", ls=":", lw=1.0, label=f"RMSE {rmse:.3f} m")
        axes[0].set_ylabel("position error [m]")
        axes[0].legend(loc="upper left", fontsize=8)
        yaw_deg = np.degrees(series.yaw_error_rad)
        axes[1].plot(t, yaw_deg, color="#d62728", lw=1.0)
        axes[1].axhline(0.0, color="black", lw=0.5)
        axes[1].set_ylabel("yaw error [deg]")
        i = 2
    if live is not None and len(live.t_s):
        axes[i].step(live.t_s - t0, live.coverage, where="post", color="#2ca02c", lw=1.0)
        axes[i].set_ylim(-0.05, 1.05)
        axes[i].set_ylabel("live coverage")
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[-1].set_xlabel("time since first pose [s]")
    axes[0].set_title(title, fontsize=10)
    return _save(fig, path)


def plot_latency(latency: LatencyMetrics, path: str | Path, title: str = "") -> Path | None:
    """Histogram of update latency (from samples or a histogram in stats.json), else its summary figures."""
    if not latency.available:
        return None
    path = Path(path)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    marks = [(n, v, c) for n, v, c in (("median", latency.median_us, "#2ca02c"), ("p99", latency.p99_us, "#ff7f0e"),
                                        ("max", latency.max_us, "#d62728")) if v is not None]
    if latency.samples_us:
        ax.hist(np.asarray(latency.samples_us), bins=60, color="#7f7f7f")
        ax.set_ylabel("updates")
    elif latency.histogram_counts and latency.histogram_edges_us:
        edges = np.asarray(latency.histogram_edges_us)
        ax.bar(edges[:-1], latency.histogram_counts, width=np.diff(edges), align="edge", color="#7f7f7f")
        ax.set_ylabel("updates")
    else:
        ax.barh([n for n, _, _ in marks], [v for _, v, _ in marks], color=[c for _, _, c in marks])
        for i, (_, v, _) in enumerate(marks):
            ax.text(v, i, f" {v:.0f} µs", va="center", fontsize=8)
        ax.set_title((title + "\n" if title else "") + "stats.json carries no histogram: summary figures only",
                     fontsize=10)
        ax.set_xlabel("update latency [µs]")
        return _save(fig, path)
    for n, v, c in marks:
        ax.axvline(v, color=c, lw=1.2, ls="--", label=f"{n} {v:.0f} µs")
    ax.set_xlabel("update latency [µs]")
    ax.legend(fontsize=8)
    ax.set_title(title + (f" (n = {latency.count})" if latency.count is not None else ""), fontsize=10)
    return _save(fig, path)


def plot_run(rm: RunMetrics, track: Track, est: ConeMap, truth: PoseSeries | None, poses: PoseSeries | None,
             out_dir: str | Path) -> list[str]:
    """The run's PNGs into ``out_dir``: map.png, errors.png, latency.png (those that have data)."""
    out_dir = Path(out_dir)
    o = rm.overall
    label = f"{rm.track} / {rm.algorithm or '?'}"
    title = (f"{label}: detected {o.n_estimated}/{o.n_true}, in radius {o.n_in_radius}/{o.n_true}, "
             f"off side {o.n_off_side}, mean MSE "
             f"{o.mse_m2:.4f} m²" if math.isfinite(o.mse_m2) else f"{label}: no matched cones")
    files: list[str] = []
    assert rm.cones is not None
    files.append(str(plot_map(track, est, rm.cones.matching.est_for_true, rm.cones.matching.true_for_est,
                              rm.params.radius_m, out_dir / "map.png", title,
                              truth.xy_m if truth is not None else None,
                              poses.xy_m if poses is not None else None)))
    p = plot_errors(rm.pose_series, rm.live_series, out_dir / "errors.png", f"{label}: pose error over time")
    if p is not None:
        files.append(str(p))
    p = plot_latency(rm.latency, out_dir / "latency.png", f"{label}: update latency")
    if p is not None:
        files.append(str(p))
    return files


def evaluate_run(run_dir: str | Path, out_dir: str | Path, track_path: str | Path | None = None,
                 params: evaluate.EvalParams | None = None, algorithm: str | None = None,
                 write_plots: bool = True) -> RunMetrics:
    """harness.evaluate.evaluate_run with this module's pictures (map.png, errors.png, latency.png) when
    write_plots: metrics.json, metrics.md and the PNGs into OUT_DIR."""
    return evaluate.evaluate_run(run_dir, out_dir, track_path, params, algorithm, write_plots=write_plots,
                                 plot_writer=plot_run)


def evaluate_main(argv: list[str] | None = None) -> int:
    """`python -m harness evaluate`: the evaluator's CLI with the pictures."""
    return evaluate.main(argv, plot_writer=plot_run)


# ---------------------------------------------------------------------------------------------- suite

SUITE_PANELS = (
    ("mean_mse_m2", "mean MSE of matched cones [m²]", "mean_mse_m2"),
    ("n_off_side", "off-side cones", "n_off_side"),
    ("n_missed", "missed cones", None),
    ("pose_rmse_m", "pose RMSE [m]", None),
    ("latency_p99_us", "update latency p99 [µs]", None),
)


def plot_suite_summary(groups: Sequence[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Per track x algorithm, mean (bar) and worst (whisker) over seeds of the key metrics, thesis as diamonds.

    Each group: ``track``, ``algorithm``, ``n_runs``, and for each metric ``<key>_mean``, ``<key>_worst``,
    and where the thesis has it ``thesis_<key>``.
    """
    path = Path(path)
    tracks = list(dict.fromkeys(g["track"] for g in groups))
    algorithms = list(dict.fromkeys(g["algorithm"] for g in groups))
    width = 0.8 / max(1, len(algorithms))
    fig, axes = plt.subplots(len(SUITE_PANELS), 1, figsize=(max(8.0, 1.8 * len(tracks) + 4), 2.3 * len(SUITE_PANELS)),
                             sharex=True, squeeze=False)
    colours = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"]
    for ax, (key, label, thesis_key) in zip(axes[:, 0], SUITE_PANELS):
        for ai, alg in enumerate(algorithms):
            xs, means, worsts, th = [], [], [], []
            for ti, tr in enumerate(tracks):
                g = next((g for g in groups if g["track"] == tr and g["algorithm"] == alg), None)
                if g is None:
                    continue
                x = ti - 0.4 + width * (ai + 0.5)
                xs.append(x)
                means.append(_finite_or_nan(g.get(f"{key}_mean")))
                worsts.append(_finite_or_nan(g.get(f"{key}_worst")))
                th.append(_finite_or_nan(g.get(f"thesis_{thesis_key}")) if thesis_key else math.nan)
            if not xs:
                continue
            means_a, worsts_a = np.asarray(means), np.asarray(worsts)
            ax.bar(xs, np.nan_to_num(means_a), width=width * 0.9, color=colours[ai % len(colours)],
                   label=f"{alg} (mean over seeds)")
            ok = np.isfinite(worsts_a) & np.isfinite(means_a)
            ax.errorbar(np.asarray(xs)[ok], means_a[ok], yerr=[np.zeros(ok.sum()), np.abs(worsts_a[ok] - means_a[ok])],
                        fmt="none", ecolor="black", capsize=3, lw=0.8)
            th_a = np.asarray(th)
            if np.isfinite(th_a).any():
                ax.scatter(np.asarray(xs)[np.isfinite(th_a)], th_a[np.isfinite(th_a)], marker="D", s=28,
                           color="black", zorder=5, label="thesis" if ai == 0 else None)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, axis="y", lw=0.3, alpha=0.5)
        top = ax.get_ylim()[1]
        if key.startswith("n_"):  # counts: whole numbers, at least 0..1
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            top = max(top, 1.0)
        ax.set_ylim(0.0, top if top > 0 else 1.0)  # every panel is a count, an error or a time: >= 0
    axes[0, 0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[-1, 0].set_xticks(range(len(tracks)))
    axes[-1, 0].set_xticklabels(tracks)
    axes[0, 0].set_title(title or "suite: bar = mean over seeds, whisker = worst seed, diamond = thesis", fontsize=10)
    return _save(fig, path)


def _finite_or_nan(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


# ----------------------------------------------------------------------------------- robustness suite

ALGORITHM_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd")


def plot_error_over_distance(curves: dict[str, list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]],
                             path: str | Path, title: str = "") -> Path:
    """Position error over true distance, one line per run: a row per algorithm, SLAM left, dead reckoning
    right, shared log scale, so the SLAM's correction and DR's growth read side by side.

    ``curves[algorithm]``: (label, slam_distance_m, slam_error_m, dr_distance_m, dr_error_m) per run."""
    path = Path(path)
    algorithms = list(curves)
    fig, axes = plt.subplots(max(1, len(algorithms)), 2, figsize=(13, 3.4 * max(1, len(algorithms)) + 0.6),
                             sharex=True, sharey=True, squeeze=False)
    for ai, alg in enumerate(algorithms):
        for col, name in ((0, "SLAM"), (1, "dead reckoning")):
            ax = axes[ai, col]
            for _label, sd, se, dd, de in curves[alg]:
                d, e = (sd, se) if col == 0 else (dd, de)
                if len(d):
                    ax.plot(d, np.maximum(e, 1e-3), lw=0.7, alpha=0.6)
            ax.set_yscale("log")
            ax.set_title(f"{alg}: {name} ({len(curves[alg])} runs)", fontsize=9)
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
            if col == 0:
                ax.set_ylabel("position error [m]")
    for ax in axes[-1]:
        ax.set_xlabel("true distance driven [m]")
    fig.suptitle(title or "pose error over distance, one line per run", fontsize=10)
    return _save(fig, path)


def plot_drift_before_after(groups: dict[str, dict[str, np.ndarray]], trans_bar_pct: float, yaw_bar_deg_per_100m: float,
                            path: str | Path, title: str = "") -> Path:
    """Box plots of dead-reckoning drift per segment, before vs after the calibration converged, per
    algorithm, with the bar as a dashed line.

    ``groups[algorithm]``: arrays ``trans_before``, ``trans_after`` (% of distance), ``yaw_before``,
    ``yaw_after`` (deg/100 m), pooled over the runs' segments."""
    path = Path(path)
    algorithms = list(groups)
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 3.0 * len(algorithms) + 4), 4.2), squeeze=False)
    for ax, (key, label, bar) in zip(axes[0], (("trans", "translation drift [% of distance]", trans_bar_pct),
                                               ("yaw", "yaw drift [deg / 100 m]", yaw_bar_deg_per_100m))):
        data, labels, colours = [], [], []
        for ai, alg in enumerate(algorithms):
            for phase in ("before", "after"):
                v = np.asarray(groups[alg].get(f"{key}_{phase}", np.zeros(0)), dtype=float)
                data.append(v if len(v) else np.array([np.nan]))
                labels.append(f"{alg}\n{phase} ({len(v)})")
                colours.append(ALGORITHM_COLOURS[ai % len(ALGORITHM_COLOURS)])
        box = ax.boxplot(data, patch_artist=True, showfliers=True, whis=(0, 100),
                         medianprops={"color": "black", "lw": 1.2})
        for patch, c, lab in zip(box["boxes"], colours, labels):
            patch.set_facecolor(c)
            patch.set_alpha(0.35 if "before" in lab else 0.8)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7)
        ax.axhline(bar, color="red", ls="--", lw=1.0, label=f"bar {bar:g}")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        ax.grid(True, axis="y", lw=0.3, alpha=0.5)
        ax.legend(fontsize=8)
    fig.suptitle(title or "dead-reckoning drift per segment (whiskers: min/max)", fontsize=10)
    return _save(fig, path)


def plot_first_lap_scatter(points: dict[str, tuple[np.ndarray, np.ndarray]], bar_pct: float, bar_ratio: float,
                           path: str | Path, title: str = "") -> Path:
    """First-lap end error, SLAM against dead reckoning of the same run (% of the lap, log-log), with the
    bar's two limits: below ``bar_pct`` and below ``bar_ratio`` times dead reckoning.

    ``points[algorithm]``: (dr_error_pct, slam_error_pct) arrays, one entry per run."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6.8, 5.6))
    every = [v for dr, sl in points.values() for v in list(dr) + list(sl) if np.isfinite(v) and v > 0]
    lo = max(1e-3, min(every) / 2.0) if every else 1e-2
    hi = max(every) * 2.0 if every else 10.0
    for ai, (alg, (dr, sl)) in enumerate(points.items()):
        ax.scatter(np.maximum(dr, lo), np.maximum(sl, lo), s=22, color=ALGORITHM_COLOURS[ai % len(ALGORITHM_COLOURS)],
                   label=f"{alg} ({len(dr)} runs)", alpha=0.8)
    xs = np.array([lo, hi])
    ax.plot(xs, xs, ":", color="grey", lw=1.0, label="SLAM = DR")
    ax.plot(xs, bar_ratio * xs, "--", color="red", lw=1.0, label=f"SLAM = {bar_ratio:g} × DR")
    ax.axhline(bar_pct, color="red", ls="-.", lw=1.0, label=f"{bar_pct:g} % of the lap")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("dead reckoning: first-lap end error [% of lap]")
    ax.set_ylabel("SLAM: first-lap end error [% of lap]")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    ax.set_title(title or "first-lap end error: SLAM vs dead reckoning (bar: below both red lines)", fontsize=9)
    return _save(fig, path)
