"""A run's metrics as text and Markdown tables, laid out like the thesis's tables."""

from __future__ import annotations

import math
from pathlib import Path

from harness.thesis import THESIS_ALGORITHM_LABELS, THESIS_CLASS_LABELS, THESIS_TRACK_LABELS, summary_discrepancies

from .inputs import UNKNOWN_TAG
from .run import RunMetrics

CLASS_LABELS = dict(THESIS_CLASS_LABELS, unknown="Unknown colour (est.)", all="All classes",
                    all_except_orange="All but small red")
ROW_ORDER = ("blue", "yellow", "big_orange", "orange")  # the thesis's table order


def _fmt(v: float | int | None, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, int):
        return str(v)
    return f"{v + 0.0:.{digits}f}" if abs(v) >= 0.5 * 10.0 ** -digits else f"{0.0:.{digits}f}"


def text_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    def line(r: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
    return "\n".join([line(header), "  ".join("-" * w for w in widths)] + [line(r) for r in rows])


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    def esc(c: str) -> str:
        return c.replace("|", "\\|")
    out = ["| " + " | ".join(esc(h) for h in header) + " |",
           "|" + "|".join("---" if i < 2 else "---:" for i in range(len(header))) + "|"]
    out += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def class_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """The per-class table laid out like thesis Table 5.1, with the thesis's figures beside ours."""
    th = rm.thesis
    cols = ["Metric", "Type", "Calculated", "Correct", "MSE [m²]"]
    if th is not None:
        cols += [f"thesis {th.table} Calc.", "Correct", "MSE [m²]"]
    classes = list(ROW_ORDER) + ([UNKNOWN_TAG] if rm.classes[UNKNOWN_TAG].n_estimated else [])
    rows: list[list[str]] = []

    def add(metric: str, tag: str, ours: list[str], thesis_vals: list[str]) -> None:
        r = [metric, CLASS_LABELS.get(tag, tag)] + ours
        if th is not None:
            r += thesis_vals
        rows.append(r)

    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Cones detected" if i == 0 else "", tag, [str(c.n_estimated), str(c.n_true), ""],
            [str(t.n_estimated), str(t.n_true), ""] if t else ["", "", ""])
    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Cone in radius" if i == 0 else "", tag, [str(c.n_in_radius), str(c.n_true), _fmt(c.mse_m2)],
            [str(t.n_in_radius), str(t.n_true), f"{t.mse_m2:.4f}"] if t else ["", "", ""])
    add("", "Mean MSE (weighted)", ["", "", _fmt(rm.overall.mse_m2)],
        ["", "", f"{th.mean_mse_weighted_m2:.4f}"] if th else [])
    add("", "", ["Off side", "Calculated", ""], ["Off side", "Calculated", ""] if th else [])
    for i, tag in enumerate(classes):
        c = rm.classes[tag]
        t = th.per_class.get(tag) if th else None
        add("Off side cones" if i == 0 else "", tag, [str(c.n_off_side), str(c.n_estimated), ""],
            [str(t.n_off_side), str(t.n_estimated), ""] if t else ["", "", ""])
    return cols, rows


def extra_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """Our metrics beyond the thesis, per class and overall."""
    cols = ["Class", "", "Missed", "Duplicated", "Off far (A)", "Off extra (C)", "Wrong tag",
            "RMSE [m]", "Max err [m]", "Corridor-w. MSE [m²]", "Mean inward [m]", "Max inward [m]"]
    rows = []
    names = list(ROW_ORDER) + ([UNKNOWN_TAG] if rm.classes[UNKNOWN_TAG].n_estimated else [])
    for c in [rm.classes[n] for n in names] + [rm.overall_except_orange, rm.overall]:
        rows.append([CLASS_LABELS.get(c.name, c.name), "", str(c.n_missed), str(c.n_duplicated),
                     str(c.n_off_side_far), str(c.n_off_side_extra), str(c.n_wrong_tag), _fmt(c.rmse_m),
                     _fmt(c.max_error_m), _fmt(c.corridor_weighted_mse_m2), _fmt(c.mean_inward_error_m),
                     _fmt(c.max_inward_error_m)])
    return cols, rows


def summary_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """One line like thesis Table 5.11, the thesis's row beneath when it has one."""
    cols = ["Test case", "Algorithm", "Detected", "In radius", "Off side", "Mean MSE [m²]",
            "Off side w/o small orange", "Missed", "Duplicated", "Pose RMSE [m]", "Yaw RMSE [deg]",
            "Live coverage", "Latency p99 [µs]"]
    o, s = rm.overall, rm.summary()
    rows = [[rm.track, rm.algorithm or "?", f"{o.n_estimated} / {o.n_true}", f"{o.n_in_radius} / {o.n_true}",
             str(o.n_off_side), _fmt(o.mse_m2), str(s["n_off_side_except_orange"]), str(o.n_missed),
             str(o.n_duplicated), _fmt(s["pose_rmse_m"]), _fmt(s["yaw_rmse_deg"], 2),
             _fmt(s["live_mean_coverage"], 3), _fmt(s["latency_p99_us"], 0)]]
    th = rm.thesis
    if th is not None:
        p = th.summary
        rows.append([f"thesis ({THESIS_TRACK_LABELS[th.track]})", THESIS_ALGORITHM_LABELS[th.algorithm],
                     f"{p.n_detected} / {p.n_true_detected}", f"{p.n_in_radius} / {p.n_true_in_radius}",
                     str(p.n_off_side), f"{p.mean_mse_m2:.4f}", "", "", "", "", "", "", ""])
        if summary_discrepancies(th):  # Table 5.11 has a typo here: show what its per-class table sums to
            q = th.totals_from_classes()
            rows.append([f"thesis (Table {th.table} sums)", THESIS_ALGORITHM_LABELS[th.algorithm],
                         f"{q.n_detected} / {q.n_true_detected}", f"{q.n_in_radius} / {q.n_true_in_radius}",
                         str(q.n_off_side), f"{q.mean_mse_m2:.4f}", "", "", "", "", "", "", ""])
    return cols, rows


ORACLE_ESTIMATOR_LABELS = {"maximum_likelihood": "max. likelihood", "information_weighted_mean": "inf.-weighted mean"}


def oracle_table(rm: RunMetrics) -> tuple[list[str], list[list[str]]]:
    """Map vs oracle: the node's map, the same after the best rigid fit, and the oracle's variants."""
    cols = ["Map", "Estimator", "Cones", "In radius", "Off side", "MSE [m²]", "Noise-predicted MSE [m²]"]
    o, n = rm.overall, rm.overall.n_true
    rows = [[f"node ({rm.algorithm or '?'})", "", str(o.n_estimated), f"{o.n_in_radius} / {n}", str(o.n_off_side),
             _fmt(o.mse_m2), ""]]
    fit = rm.rigid_fit
    if fit is not None and fit.fitted:
        rows.append(["node after rigid fit", "", str(o.n_estimated), f"{fit.n_in_radius} / {n}",
                     str(fit.n_off_side), _fmt(fit.mse_m2), ""])
    orc = rm.oracle
    if orc is None or not orc.available:
        return cols, rows
    for lv in orc.levels:
        rows.append([f"oracle, seen >= {lv.min_obs}" + (" *" if lv.min_obs == orc.min_obs else ""),
                     ORACLE_ESTIMATOR_LABELS.get(lv.estimator, lv.estimator), str(lv.n_cones),
                     f"{lv.n_in_radius} / {n}", str(lv.n_off_side), _fmt(lv.mse_m2), _fmt(lv.predicted_mse_m2)])
    return cols, rows


def oracle_fit_lines(rm: RunMetrics) -> list[str]:
    """One line for the node against the oracle, one for the rigid fit (each says when it is not there)."""
    orc, fit = rm.oracle, rm.rigid_fit
    out = []
    if orc is None or not orc.available:
        out.append(f"oracle: not available ({orc.reason if orc is not None else 'not computed'})")
    else:
        out.append(f"node / oracle (*; the oracle is the physical limit of the map: true poses, "
                   f"{orc.association} association, same detections): in radius "
                   f"{_fmt(orc.node_over_oracle_in_radius, 3)}, MSE {_fmt(orc.node_over_oracle_mse, 2)}")
    if fit is None or not fit.fitted:
        out.append(f"after best rigid fit: not fitted ({fit.reason if fit is not None else 'not computed'})")
    else:
        out.append(f"after best rigid fit: shift {_fmt(fit.shift_norm_m, 3)} m ({_fmt(fit.shift_m[0], 3)}, "
                   f"{_fmt(fit.shift_m[1], 3)}), rotation {_fmt(fit.rotation_deg, 3)} deg, in radius "
                   f"{fit.raw_n_in_radius}→{fit.n_in_radius}, MSE {_fmt(fit.raw_mse_m2)}→{_fmt(fit.mse_m2)} m² "
                   f"({fit.n_pairs} pairs, rms residual {_fmt(fit.rms_residual_m, 3)} m; the raw score stays the bar)")
    return out


def report_text(rm: RunMetrics) -> str:
    parts = [f"== {rm.track} / {rm.algorithm or '?'}: per cone class (radius {rm.params.radius_m} m) ==",
             text_table(*class_table(rm)), "", "== beyond the thesis ==", text_table(*extra_table(rm)), "",
             "== summary (thesis Table 5.11) ==", text_table(*summary_table(rm)), "",
             "== map vs oracle ==", text_table(*oracle_table(rm))]
    parts += oracle_fit_lines(rm) + [""]
    parts += _pose_live_latency_lines(rm)
    parts += [f"note: {n}" for n in rm.notes]
    return "\n".join(parts)


def _pose_live_latency_lines(rm: RunMetrics) -> list[str]:
    out = []
    p = rm.pose
    if p is not None:
        out.append(f"pose: {p.n_poses_scored}/{p.n_poses} scored, position MSE {_fmt(p.position_mse_m2)} m², "
                   f"RMSE {_fmt(p.position_rmse_m)} m, max {_fmt(p.position_max_error_m)} m, final "
                   f"{_fmt(p.position_final_error_m)} m; yaw RMSE {_fmt(p.yaw_rmse_deg, 2)} deg, max "
                   f"{_fmt(math.degrees(p.yaw_max_error_rad) if math.isfinite(p.yaw_max_error_rad) else None, 2)} deg")
    else:
        out.append("pose: not available")
    lv = rm.live_map
    if lv.available:
        out.append(f"live map (ahead {lv.fov_deg:g} deg within {lv.range_m:g} m, {lv.n_snapshots_scored}/"
                   f"{lv.n_snapshots} snapshots): coverage mean {_fmt(lv.mean_coverage, 3)}, median "
                   f"{_fmt(lv.median_coverage, 3)}, min {_fmt(lv.min_coverage, 3)}, fully covered "
                   f"{_fmt(lv.fraction_fully_covered, 3)}; region MSE {_fmt(lv.region_mse_m2)} m²; time to map "
                   f"mean {_fmt(lv.mean_time_to_map_s, 3)} s, max {_fmt(lv.max_time_to_map_s, 3)} s; "
                   f"{lv.n_cones_never_mapped}/{lv.n_cones_seen_in_region} cones never mapped")
    else:
        out.append(f"live map: not available ({lv.reason})")
    la = rm.latency
    if la.available:
        out.append(f"latency: count {_fmt(la.count)}, median {_fmt(la.median_us, 1)} µs, "
                   f"p99 {_fmt(la.p99_us, 1)} µs, "
                   f"max {_fmt(la.max_us, 1)} µs")
    else:
        out.append("latency: not available")
    return out


def report_markdown(rm: RunMetrics, plot_files: list[str] | None = None) -> str:
    parts = [f"# {rm.track} / {rm.algorithm or '?'}", "",
             f"Radius {rm.params.radius_m} m, matching {rm.matching}, corridor weight "
             f"{rm.params.corridor_weight:g} (reference: {rm.corridor_reference or 'none'}).", "",
             "## Per cone class (like thesis Table 5.1)", "", markdown_table(*class_table(rm)), "",
             "## Beyond the thesis", "", markdown_table(*extra_table(rm)), "",
             "## Summary (like thesis Table 5.11)", "", markdown_table(*summary_table(rm)), "",
             "## Map vs oracle", "", markdown_table(*oracle_table(rm)), ""]
    parts += [f"- {line}" for line in oracle_fit_lines(rm)] + [""]
    parts += [f"- {line}" for line in _pose_live_latency_lines(rm)]
    if rm.notes:
        parts += ["", "## Notes", ""] + [f"- {n}" for n in rm.notes]
    if plot_files:
        parts += ["", "## Plots", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in plot_files]
    parts.append("")
    return "\n".join(parts)
