"""The seed thesis's result figures as data, to print beside ours.

Source: the bachelor thesis this project grew from (ZHAW, EKF SLAM vs FastSLAM; not in this repository;
docs/evaluation.md says how its figures are used), section 5.2 (Tables 5.1-5.10, one per
test case and algorithm) and §5.2.6 (Table 5.11, the summary), §5.3 (update durations). Its results
use a match radius of 0.5 m (§5.2; §3.5 describes 1.5 m, the results do not use it) and perception
noise of sigma 0.10 m in range and 0.1 rad in bearing.

Keys are ours: tracks ``acceleration``, ``wide``, ``simple0``, ``skidpad``, ``autocross``; algorithms
``ekf`` (the thesis's EKFSLAM) and ``fastslam2`` (its "FastSLAM"; its background chapter names AMZ's
FastSLAM 2.0 as the model). The thesis's cone classes map to our tags: "Left cones (blue)" -> blue,
"Right cones (yellow)" -> yellow, "Small red cones" -> orange, "Large red cones" -> big_orange.

Values are transcribed as printed. Where Table 5.11 disagrees with the per-class tables it summarises,
both are kept and :func:`summary_discrepancies` names the difference; the known ones are listed in
``KNOWN_TABLE_5_11_TYPOS``.
"""

from __future__ import annotations

from dataclasses import dataclass

THESIS_RADIUS_M = 0.5
THESIS_RANGE_NOISE_SIGMA_M = 0.10
THESIS_BEARING_NOISE_SIGMA_RAD = 0.1
THESIS_CLASSES = ("blue", "yellow", "orange", "big_orange")
THESIS_CLASS_LABELS = {
    "blue": "Left cones (blue)",
    "yellow": "Right cones (yellow)",
    "big_orange": "Large red cones",
    "orange": "Small red cones",
}
THESIS_ALGORITHM_LABELS = {"ekf": "EKFSLAM", "fastslam2": "FastSLAM"}
THESIS_TRACK_LABELS = {
    "acceleration": "Acceleration",
    "wide": "Wide",
    "simple0": "Simple 0",
    "skidpad": "Skidpad",
    "autocross": "Autocross",
}


@dataclass(frozen=True)
class ThesisClassRow:
    """One cone class of a Table 5.1-5.10."""

    n_estimated: int  # "Cones detected" / Calculated (cones of this class in the final map)
    n_true: int  # "Cones detected" / Correct
    n_in_radius: int  # "Cone in radius" / Calculated
    mse_m2: float  # "Cone in radius" / MSE (printed 0.0000 for a class with no cones)
    n_off_side: int  # "Off side cones" / Off Side


@dataclass(frozen=True)
class ThesisSummary:
    """One row of Table 5.11, as printed."""

    n_detected: int
    n_true_detected: int  # the denominator printed beside "Detected"
    n_in_radius: int
    n_true_in_radius: int  # the denominator printed beside "In radius"
    n_off_side: int
    mean_mse_m2: float


@dataclass(frozen=True)
class ThesisResult:
    track: str
    algorithm: str
    table: str  # the per-class table's number, e.g. "5.1"
    per_class: dict[str, ThesisClassRow]
    mean_mse_weighted_m2: float  # "Mean MSE (weighted)" of the per-class table
    summary: ThesisSummary  # Table 5.11's row

    def totals_from_classes(self) -> ThesisSummary:
        """Table 5.11's row recomputed from the per-class table (sums over classes)."""
        rows = self.per_class.values()
        n_true = sum(r.n_true for r in rows)
        return ThesisSummary(
            n_detected=sum(r.n_estimated for r in rows),
            n_true_detected=n_true,
            n_in_radius=sum(r.n_in_radius for r in rows),
            n_true_in_radius=n_true,
            n_off_side=sum(r.n_off_side for r in rows),
            mean_mse_m2=self.mean_mse_weighted_m2,
        )


def _rows(**classes: tuple[int, int, int, float, int]) -> dict[str, ThesisClassRow]:
    return {tag: ThesisClassRow(*vals) for tag, vals in classes.items()}


# (n_estimated, n_true, n_in_radius, mse_m2, n_off_side) per class, in the order of the thesis's tables.
THESIS_RESULTS: dict[tuple[str, str], ThesisResult] = {
    (r.track, r.algorithm): r
    for r in (
        ThesisResult("acceleration", "ekf", "5.1", _rows(
            blue=(14, 14, 14, 0.0311, 0), yellow=(14, 14, 14, 0.0476, 0),
            big_orange=(4, 4, 4, 0.0188, 0), orange=(14, 16, 14, 0.0552, 0)),
            0.0424, ThesisSummary(36, 38, 36, 38, 0, 0.0424)),
        ThesisResult("acceleration", "fastslam2", "5.2", _rows(
            blue=(14, 14, 14, 0.0056, 0), yellow=(14, 14, 14, 0.0233, 0),
            big_orange=(4, 4, 4, 0.0099, 0), orange=(14, 16, 14, 0.0729, 0)),
            0.0318, ThesisSummary(36, 38, 36, 38, 0, 0.0318)),
        ThesisResult("wide", "ekf", "5.3", _rows(
            blue=(14, 14, 14, 0.0243, 0), yellow=(14, 14, 14, 0.0186, 0),
            big_orange=(4, 4, 4, 0.0201, 0), orange=(14, 14, 14, 0.0294, 0)),
            0.0237, ThesisSummary(36, 36, 36, 36, 0, 0.0237)),
        ThesisResult("wide", "fastslam2", "5.4", _rows(
            blue=(14, 14, 14, 0.0478, 0), yellow=(14, 14, 14, 0.0266, 0),
            big_orange=(4, 4, 4, 0.0039, 0), orange=(14, 14, 14, 0.0239, 0)),
            0.0302, ThesisSummary(36, 36, 36, 36, 0, 0.0302)),
        ThesisResult("simple0", "ekf", "5.5", _rows(
            blue=(26, 25, 25, 0.0333, 1), yellow=(29, 29, 27, 0.1032, 2),
            big_orange=(4, 4, 4, 0.0217, 0), orange=(0, 0, 0, 0.0000, 0)),
            0.0675, ThesisSummary(59, 58, 56, 58, 3, 0.0675)),
        ThesisResult("simple0", "fastslam2", "5.6", _rows(
            blue=(25, 25, 25, 0.0101, 0), yellow=(29, 29, 29, 0.0096, 0),
            big_orange=(4, 4, 4, 0.0055, 0), orange=(0, 0, 0, 0.0000, 0)),
            0.0096, ThesisSummary(58, 58, 58, 38, 0, 0.0096)),
        ThesisResult("skidpad", "ekf", "5.7", _rows(
            blue=(30, 29, 29, 0.0511, 1), yellow=(29, 29, 29, 0.0536, 0),
            big_orange=(4, 4, 4, 0.0113, 0), orange=(14, 14, 14, 0.0162, 0)),
            0.0435, ThesisSummary(77, 76, 76, 76, 1, 0.0435)),
        ThesisResult("skidpad", "fastslam2", "5.8", _rows(
            blue=(29, 29, 29, 0.0033, 0), yellow=(29, 29, 29, 0.0026, 0),
            big_orange=(4, 4, 4, 0.0004, 0), orange=(13, 14, 13, 0.0331, 0)),
            0.0084, ThesisSummary(75, 76, 75, 76, 0, 0.0084)),
        ThesisResult("autocross", "ekf", "5.9", _rows(
            blue=(105, 105, 103, 0.0353, 3), yellow=(118, 114, 111, 0.0648, 14),
            big_orange=(4, 4, 4, 0.0027, 0), orange=(0, 0, 0, 0.0000, 0)),
            0.0497, ThesisSummary(227, 223, 218, 223, 17, 0.0497)),
        ThesisResult("autocross", "fastslam2", "5.10", _rows(
            blue=(107, 105, 103, 0.0056, 4), yellow=(115, 114, 114, 0.0030, 1),
            big_orange=(4, 4, 4, 0.0011, 0), orange=(0, 0, 0, 0.0000, 0)),
            0.0042, ThesisSummary(226, 223, 221, 223, 5, 0.0042)),
    )
}

# Where Table 5.11 does not match the per-class tables (the per-class rows are the more detailed source):
KNOWN_TABLE_5_11_TYPOS: dict[tuple[str, str], str] = {
    ("acceleration", "ekf"): "Table 5.11 prints 36/38 detected and in radius; Table 5.1's rows sum to 46/48",
    ("acceleration", "fastslam2"): "Table 5.11 prints 36/38 detected and in radius; Table 5.2's rows sum to 46/48",
    ("wide", "ekf"): "Table 5.11 prints 36/36 detected and in radius; Table 5.3's rows sum to 46/46",
    ("wide", "fastslam2"): "Table 5.11 prints 36/36 detected and in radius; Table 5.4's rows sum to 46/46",
    ("simple0", "fastslam2"): "Table 5.11 prints 58/38 in radius; Table 5.6's rows sum to 58/58",
}

# How the thesis weighted its "Mean MSE (weighted)": by the number of cones in radius per class
# (what we compute: the MSE over all matched cones) reproduces Tables 5.1-5.4, 5.6, 5.7, 5.9 and 5.10
# to the printed 4 decimals (5.6 within 1e-4, from the rounded per-class MSEs); Tables 5.5 and 5.8 only
# come out when weighted by the true count per class instead. We keep weighting by matches.
MEAN_MSE_WEIGHTING_NOTE = (
    "thesis 'Mean MSE (weighted)' = weighting by cones in radius in Tables 5.1-5.4, 5.6, 5.7, 5.9, 5.10; "
    "Tables 5.5 and 5.8 match weighting by true count instead"
)

# §5.3 / Figure 5.11: update duration per perception frame.
THESIS_PERCEPTIONS_PROCESSED = {"simple0": 98, "autocross": 486}
THESIS_UPDATE_DURATION_S: dict[tuple[str, str, int], float] = {
    # (track, algorithm, perception index) -> seconds; frame 319 carried 4 cones, frame 335 carried 25.
    ("autocross", "ekf", 319): 0.19,
    ("autocross", "ekf", 335): 1.55,
    ("autocross", "fastslam2", 319): 0.03,
    ("autocross", "fastslam2", 335): 0.06,
}


def thesis_result(track: str, algorithm: str) -> ThesisResult | None:
    """The thesis's figures for our track and algorithm names, or None when it has none."""
    return THESIS_RESULTS.get((track, algorithm))


def summary_discrepancies(result: ThesisResult) -> list[str]:
    """Fields of Table 5.11 that differ from the sums of the per-class table."""
    printed, summed = result.summary, result.totals_from_classes()
    out = []
    for name in ("n_detected", "n_true_detected", "n_in_radius", "n_true_in_radius", "n_off_side"):
        a, b = getattr(printed, name), getattr(summed, name)
        if a != b:
            out.append(f"{name}: Table 5.11 {a}, Table {result.table} sums to {b}")
    if abs(printed.mean_mse_m2 - summed.mean_mse_m2) > 5e-5:
        out.append(f"mean_mse_m2: Table 5.11 {printed.mean_mse_m2}, Table {result.table} {summed.mean_mse_m2}")
    return out


def weighted_mean_mse_m2(per_class: dict[str, ThesisClassRow], weight_by: str = "in_radius") -> float:
    """Recompute a 'Mean MSE (weighted)' from per-class rows; weight_by 'in_radius' or 'true'."""
    if weight_by not in ("in_radius", "true"):
        raise ValueError(f"weight_by must be 'in_radius' or 'true', got {weight_by!r}")
    weights = [r.n_in_radius if weight_by == "in_radius" else r.n_true for r in per_class.values()]
    total = sum(weights)
    if total == 0:
        return 0.0
    return sum(w * r.mse_m2 for w, r in zip(weights, per_class.values())) / total
