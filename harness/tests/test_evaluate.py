"""The evaluator on hand-built cases: thesis Fig 3.4 cases A/B/C, classes, corridor, poses, live map, CLI."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness import evaluate as ev
from harness import suite, thesis
from harness.node import REPO_ROOT
from harness.track import Track, save_eufs_csv

# Float tolerances: the metrics are sums of a handful of squares of decimal inputs, so they differ
# from the exact value only by double rounding (~1e-16 relative); 1e-12 m^2 (or m, rad) is far below
# any real difference and far above rounding.
EXACT_M2 = 1e-12
EXACT_M = 1e-12
EXACT_RAD = 1e-12


def make_track(xy: list[tuple[float, float]], tags: list[str], line: list[tuple[float, float]] | None = None,
               name: str = "hand") -> Track:
    return Track(name=name, cones_xy_m=np.asarray(xy, dtype=float).reshape(-1, 2), tags=list(tags),
                 car_start=(0.0, 0.0, 0.0), line_xy_m=None if line is None else np.asarray(line, dtype=float))


def cones(track: Track, est_xy: list[tuple[float, float]], est_tags: list[str], radius_m: float = 0.5,
          corridor_weight: float = 2.0) -> ev.ConeEvaluation:
    return ev.evaluate_cones(track, ev.ConeMap.from_arrays(est_xy, est_tags), radius_m, corridor_weight)


def straight_track(length_m: float = 20.0, half_width_m: float = 1.5, with_line: bool = True) -> Track:
    """Blue at y = +w (left), yellow at y = -w, every 5 m; centre line y = 0."""
    xs = np.arange(0.0, length_m + 1e-9, 5.0)
    xy = [(x, half_width_m) for x in xs] + [(x, -half_width_m) for x in xs]
    tags = ["blue"] * len(xs) + ["yellow"] * len(xs)
    line = [(-5.0, 0.0), (length_m + 5.0, 0.0)] if with_line else None
    return make_track(xy, tags, line)


# ----------------------------------------------------------------------------- thesis Figure 3.4 cases


def test_case_a_estimate_outside_radius_is_a_miss_and_off_side() -> None:
    tr = make_track([(0.0, 0.0)], ["blue"])
    r = cones(tr, [(0.6, 0.0)], ["blue"])  # 0.6 m > r = 0.5 m
    b = r.classes["blue"]
    assert (b.n_true, b.n_estimated, b.n_in_radius, b.n_missed) == (1, 1, 0, 1)
    assert (b.n_off_side, b.n_off_side_far, b.n_off_side_extra, b.n_duplicated) == (1, 1, 0, 0)
    assert math.isnan(b.mse_m2)


def test_case_b_estimate_inside_radius_matches_with_squared_distance() -> None:
    tr = make_track([(2.0, 1.0)], ["yellow"])
    r = cones(tr, [(2.3, 0.8)], ["yellow"])
    y = r.classes["yellow"]
    assert (y.n_in_radius, y.n_missed, y.n_off_side) == (1, 0, 0)
    assert y.mse_m2 == pytest.approx(0.3 ** 2 + 0.2 ** 2, abs=EXACT_M2)
    assert r.overall.mse_m2 == pytest.approx(0.13, abs=EXACT_M2)


def test_radius_boundary_is_inclusive() -> None:
    tr = make_track([(0.0, 0.0)], ["blue"])
    assert cones(tr, [(0.5, 0.0)], ["blue"]).classes["blue"].n_in_radius == 1
    assert cones(tr, [(0.5 + 1e-9, 0.0)], ["blue"]).classes["blue"].n_in_radius == 0


def test_case_c_nearest_matches_others_are_off_side_and_a_duplicate() -> None:
    tr = make_track([(0.0, 0.0), (5.0, 0.0)], ["blue", "blue"])
    r = cones(tr, [(0.3, 0.0), (0.1, 0.0), (-0.4, 0.0), (5.0, 0.2)], ["blue"] * 4)
    b = r.classes["blue"]
    assert r.matching.est_for_true.tolist() == [1, 3]  # the nearest of the three
    assert (b.n_in_radius, b.n_missed) == (2, 0)
    assert (b.n_off_side, b.n_off_side_extra, b.n_off_side_far) == (2, 2, 0)
    assert b.n_duplicated == 1  # one true cone with several estimates, not a miss
    assert b.mse_m2 == pytest.approx((0.1 ** 2 + 0.2 ** 2) / 2, abs=EXACT_M2)


def test_one_estimate_never_matches_two_true_cones() -> None:
    # Two small orange cones 0.8 m apart, one estimate within r of both, nearer the first.
    tr = make_track([(0.0, 0.0), (0.8, 0.0)], ["orange", "orange"])
    r = cones(tr, [(0.35, 0.0)], ["orange"])
    o = r.classes["orange"]
    assert r.matching.est_for_true.tolist() == [0, -1]
    assert (o.n_in_radius, o.n_missed, o.n_off_side) == (1, 1, 0)
    assert o.n_duplicated == 0


def test_neighbours_closer_than_2r_are_not_duplicates() -> None:
    # Big orange cones 0.5 m apart (as in EUFS's acceleration), each estimated 0.1 m off: both within r of both.
    tr = make_track([(0.0, 0.0), (0.5, 0.0)], ["big_orange", "big_orange"])
    r = cones(tr, [(0.1, 0.0), (0.6, 0.0)], ["big_orange", "big_orange"])
    b = r.classes["big_orange"]
    assert (b.n_in_radius, b.n_off_side, b.n_duplicated) == (2, 0, 0)
    assert r.matching.n_admissible_within_r.tolist() == [1, 2]  # the second sees both estimates


def test_greedy_takes_the_globally_nearest_pair_first() -> None:
    # Estimate 0 is nearest to true 1 (0.1 m) though listed first near true 0 too; estimate 1 then takes true 0.
    tr = make_track([(0.0, 0.0), (0.6, 0.0)], ["blue", "blue"])
    r = cones(tr, [(0.5, 0.0), (0.05, 0.0)], ["blue", "blue"])
    assert r.matching.est_for_true.tolist() == [1, 0]


def test_counts_balance_on_random_maps() -> None:
    rng = np.random.default_rng(7)
    tags = list(ev.CONE_TAGS)
    for _ in range(20):
        n_true, n_est = int(rng.integers(0, 30)), int(rng.integers(0, 40))
        tr = make_track([tuple(p) for p in rng.uniform(0, 10, (n_true, 2))], list(rng.choice(tags, n_true)))
        est_tags = list(rng.choice(tags + ["unknown"], n_est))
        r = cones(tr, [tuple(p) for p in rng.uniform(0, 10, (n_est, 2))], est_tags, radius_m=1.0)
        o = r.overall
        assert o.n_in_radius + o.n_missed == o.n_true
        assert o.n_in_radius + o.n_off_side == o.n_estimated
        assert o.n_off_side_far + o.n_off_side_extra == o.n_off_side
        assert sum(r.classes[t].n_in_radius for t in ev.CONE_TAGS) == o.n_in_radius
        assert sum(c.n_off_side for c in r.classes.values()) == o.n_off_side
        m = r.matching
        assert len(set(m.est_for_true[m.est_for_true >= 0].tolist())) == o.n_in_radius  # one-to-one


# ------------------------------------------------------------------------------------- classes, unknown


def test_classes_are_matched_apart_and_a_wrong_colour_is_flagged() -> None:
    tr = make_track([(0.0, 0.0)], ["blue"])
    r = cones(tr, [(0.1, 0.0)], ["yellow"])
    assert r.classes["blue"].n_missed == 1
    y = r.classes["yellow"]
    assert (y.n_estimated, y.n_off_side, y.n_off_side_far, y.n_wrong_tag) == (1, 1, 1, 1)
    assert r.overall.n_in_radius == 0


def test_unknown_tag_matches_any_class_and_is_reported_in_its_own_row() -> None:
    tr = make_track([(0.0, 0.0), (5.0, 0.0)], ["blue", "big_orange"])
    r = cones(tr, [(0.2, 0.0), (5.0, 0.1)], ["unknown", "unknown"])
    assert r.classes["blue"].n_in_radius == 1 and r.classes["blue"].n_estimated == 0
    assert r.classes["big_orange"].n_in_radius == 1
    u = r.classes["unknown"]
    assert (u.n_true, u.n_estimated, u.n_in_radius, u.n_off_side) == (0, 2, 2, 0)
    assert u.mse_m2 == pytest.approx((0.04 + 0.01) / 2, abs=EXACT_M2)
    assert r.classes["blue"].mse_m2 == pytest.approx(0.04, abs=EXACT_M2)


def test_small_orange_off_side_is_reported_apart() -> None:
    tr = make_track([(0.0, 0.0), (1.0, 0.0), (10.0, 3.0)], ["orange", "orange", "blue"])
    r = cones(tr, [(0.0, 0.0), (1.0, 0.05), (0.5, 0.0), (10.0, 3.0)], ["orange", "orange", "orange", "blue"])
    assert r.classes["orange"].n_off_side == 1
    assert r.overall.n_off_side == 1
    assert r.overall_except_orange.n_off_side == 0
    assert r.overall_except_orange.n_true == 1


def test_empty_map() -> None:
    tr = straight_track()
    r = cones(tr, [], [])
    o = r.overall
    assert (o.n_estimated, o.n_in_radius, o.n_off_side, o.n_missed) == (0, 0, 0, len(tr))
    assert math.isnan(o.mse_m2)


# -------------------------------------------------------------------------------------------- corridor


@pytest.mark.parametrize("with_line", [True, False], ids=["driving_line", "inferred_from_cones"])
def test_error_toward_the_corridor_scores_worse_than_away(with_line: bool) -> None:
    tr = straight_track(with_line=with_line)
    est_xy = [tuple(p) for p in tr.cones_xy_m]
    k = 2  # blue cone at (10, 1.5)
    toward, away = list(est_xy), list(est_xy)
    toward[k] = (10.0, 1.5 - 0.3)  # toward the centre line y = 0
    away[k] = (10.0, 1.5 + 0.3)
    rt, ra = cones(tr, toward, tr.tags), cones(tr, away, tr.tags)
    bt, ba = rt.classes["blue"], ra.classes["blue"]
    assert bt.mse_m2 == pytest.approx(ba.mse_m2, abs=EXACT_M2)  # plain MSE cannot tell them apart
    assert bt.corridor_weighted_mse_m2 > ba.corridor_weighted_mse_m2
    assert bt.mean_inward_error_m > 0 > ba.mean_inward_error_m
    if with_line:  # the exact figures when the centre line is known: weight 2 on 0.3^2, over 5 blue cones
        assert bt.corridor_weighted_mse_m2 == pytest.approx(2 * 0.09 / 5, abs=EXACT_M2)
        assert ba.corridor_weighted_mse_m2 == pytest.approx(0.09 / 5, abs=EXACT_M2)
        assert bt.max_inward_error_m == pytest.approx(0.3, abs=EXACT_M)


def test_yellow_side_sign_and_along_track_error_unweighted() -> None:
    tr = straight_track()
    est = [tuple(p) for p in tr.cones_xy_m]
    k = 5 + 1  # yellow cone at (5, -1.5)
    est[k] = (5.0, -1.5 + 0.2)  # toward the centre from the right boundary
    r = cones(tr, est, tr.tags)
    assert r.classes["yellow"].mean_inward_error_m == pytest.approx(0.2 / 5, abs=EXACT_M)
    est[k] = (5.3, -1.5)  # along the track: no corridor weight
    r = cones(tr, est, tr.tags)
    assert r.classes["yellow"].corridor_weighted_mse_m2 == pytest.approx(r.classes["yellow"].mse_m2, abs=EXACT_M2)


def test_cone_beyond_the_end_of_an_open_line_points_across_the_track() -> None:
    # Small orange cones after the finish, beyond the line's end at x = 20: inward is still -y for y > 0.
    tr = make_track([(30.0, 1.5), (30.0, -1.5)], ["orange", "orange"], line=[(0.0, 0.0), (20.0, 0.0)])
    _, inward = ev.corridor_inward_unit(tr)
    assert inward[0] == pytest.approx([0.0, -1.0], abs=1e-12)
    assert inward[1] == pytest.approx([0.0, 1.0], abs=1e-12)


# ------------------------------------------------------------------------------------------------ poses


def line_truth(t_s: np.ndarray, yaw_rad: float = 0.0) -> ev.PoseSeries:
    return ev.PoseSeries(t_s, np.column_stack([t_s, np.zeros_like(t_s)]), np.full(len(t_s), yaw_rad))


def test_pose_mse_and_rmse() -> None:
    truth = line_truth(np.arange(0.0, 10.01, 0.01))
    t = np.array([1.0, 2.0, 3.0, 4.0])
    poses = ev.PoseSeries(t, np.column_stack([t, [0.3, -0.3, 0.3, -0.3]]), np.zeros(4))
    pm, series = ev.evaluate_poses(poses, truth)
    assert pm.position_mse_m2 == pytest.approx(0.09, abs=EXACT_M2)
    assert pm.position_rmse_m == pytest.approx(0.3, abs=EXACT_M)
    assert pm.yaw_rmse_rad == 0.0
    assert series.position_error_m == pytest.approx([0.3] * 4, abs=EXACT_M)


def test_yaw_error_wraps() -> None:
    truth = line_truth(np.array([0.0, 10.0]), math.radians(179.0))
    poses = ev.PoseSeries(np.array([5.0]), np.array([[5.0, 0.0]]), np.array([math.radians(-179.0)]))
    pm, series = ev.evaluate_poses(poses, truth)
    # -179 deg lies 2 deg counter-clockwise of 179 deg: the signed error is +2 deg, not -358 deg.
    assert series.yaw_error_rad[0] == pytest.approx(math.radians(2.0), abs=EXACT_RAD)
    assert pm.yaw_rmse_deg == pytest.approx(2.0, abs=1e-9)  # degrees; rounding of radians() and back


def test_truth_is_interpolated_at_pose_stamps_and_yaw_across_pi() -> None:
    truth = ev.PoseSeries(np.array([0.0, 1.0, 2.0]), np.array([[0.0, 0.0], [1.0, 2.0], [4.0, 2.0]]),
                          np.array([math.radians(170.0), math.radians(-170.0), math.radians(-150.0)]))
    xy, yaw, valid = ev.interpolate_truth(truth, np.array([0.5, 1.5, 2.5, -0.1]))
    assert valid.tolist() == [True, True, False, False]
    assert xy[0] == pytest.approx([0.5, 1.0], abs=EXACT_M)
    assert xy[1] == pytest.approx([2.5, 2.0], abs=EXACT_M)
    # Halfway between 170 and -170 deg is 180 deg (the short way round), not 0.
    assert abs(ev.wrap_angle_rad(yaw[0] - math.pi)) == pytest.approx(0.0, abs=1e-12)
    assert yaw[1] == pytest.approx(math.radians(-160.0), abs=1e-12)
    poses = ev.PoseSeries(np.array([1.5, 2.5]), np.array([[2.5, 2.0], [9.0, 9.0]]), np.array([yaw[1], 0.0]))
    pm, _ = ev.evaluate_poses(poses, truth)
    assert (pm.n_poses, pm.n_poses_scored) == (2, 1)  # the stamp after the truth ends is not scored
    assert pm.position_mse_m2 == pytest.approx(0.0, abs=EXACT_M2)


def test_poses_on_another_clock_are_an_error() -> None:
    truth = line_truth(np.arange(0.0, 10.0, 0.1))
    poses = ev.PoseSeries(np.array([1e6, 2e6]), np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(ev.EvaluationError, match="time span"):
        ev.evaluate_poses(poses, truth)


# --------------------------------------------------------------------------------------------- live map


def test_live_map_coverage_and_time_to_map() -> None:
    # Car at x = t along the x axis, yaw 0; cones ahead at x = 5 (blue) and x = 8 (yellow).
    tr = make_track([(5.0, 1.0), (8.0, -1.0)], ["blue", "yellow"])
    truth = line_truth(np.arange(0.0, 10.01, 0.5))
    snaps = [
        ev.MapSnapshot(0.0, ev.ConeMap.empty()),
        ev.MapSnapshot(0.5, ev.ConeMap.from_arrays([(5.0, 1.1)], ["blue"])),
        ev.MapSnapshot(1.0, ev.ConeMap.from_arrays([(5.0, 1.1), (8.0, -1.0)], ["blue", "yellow"])),
    ]
    lm, series = ev.evaluate_live_map(tr, snaps, truth, radius_m=0.5, range_m=10.0, fov_deg=110.0)
    assert lm.available
    assert series is not None and series.coverage.tolist() == [0.0, 0.5, 1.0]
    assert lm.mean_coverage == pytest.approx(0.5, abs=1e-12)
    assert lm.min_coverage == 0.0 and lm.fraction_fully_covered == pytest.approx(1 / 3, abs=1e-12)
    assert lm.mean_time_to_map_s == pytest.approx(0.75, abs=1e-12)  # 0.5 s and 1.0 s after entering
    assert lm.region_mse_m2 == pytest.approx((0.01 + 0.01 + 0.0) / 3, abs=EXACT_M2)


def test_live_map_region_excludes_cones_behind_and_out_of_range() -> None:
    tr = make_track([(-3.0, 0.0), (30.0, 0.0), (4.0, 0.5)], ["blue", "blue", "yellow"])
    truth = line_truth(np.array([0.0, 1.0]))
    snaps = [ev.MapSnapshot(0.0, ev.ConeMap.from_arrays([(4.0, 0.5)], ["yellow"]))]
    lm, series = ev.evaluate_live_map(tr, snaps, truth, 0.5, 10.0, 110.0)
    assert series is not None and series.n_region.tolist() == [1] and lm.mean_coverage == 1.0


def test_live_map_without_a_timeline_is_not_available() -> None:
    lm, series = ev.evaluate_live_map(straight_track(), None, None, 0.5, 10.0, 110.0)
    assert not lm.available and "map_timeline.csv" in lm.reason and series is None


# ---------------------------------------------------------------------------------------- stats.json


def node_stats(count: int = 100, median: float = 400.0, p99: float = 900.0, max_us: float = 1200.0,
               histogram: dict[str, list[int]] | None = None) -> dict[str, Any]:
    """A stats.json with exactly the sections every node run writes (firmware/output/cs_outputs.c), small values."""
    def latency(**extra: Any) -> dict[str, Any]:
        return {"count": count, "median": median, "p99": p99, "max": max_us, "mean": median,
                "over_100000_us": 0, **extra}
    frame = latency(max_stamp_us=1000) if histogram is None else latency(max_stamp_us=1000, histogram=histogram)
    return {"algorithm": "ekf", "seed": 0, "map_landmarks": 12, "latency_us": frame,
            "odom_latency_us": latency(), "closing_latency_us": latency(), "solve_latency_us": latency(),
            "counters": {"frames_accepted": count, "frames_rejected_stale": 2}, "can": {"frames": 50},
            "loop": {"frames_in": count, "frames_rejected": 0, "odom_rejected": 0}}


def test_stats_of_the_node_schema() -> None:
    stats = node_stats(10, 500, 900.5, 1000, histogram={"edges_us": [0, 100, 200, 300], "counts": [1, 2, 7]})
    stats["health"] = {"faults": 0, "seen": 1, "bits": {"CAN_SILENT": {"bit": 1, "set": False}}}  # optional
    lat, counters, other = ev.parse_stats(stats)
    assert lat.available and (lat.count, lat.median_us, lat.p99_us, lat.max_us) == (10, 500.0, 900.5, 1000.0)
    assert lat.histogram_edges_us == [0.0, 100.0, 200.0, 300.0] and lat.histogram_counts == [1, 2, 7]
    assert counters["counters.frames_accepted"] == 10.0 and counters["counters.frames_rejected_stale"] == 2.0
    assert counters["odom_latency_us.p99"] == 900.5 and counters["health.bits.CAN_SILENT.bit"] == 1.0
    assert "latency_us.count" not in counters  # the frame latency is the latency record, not a counter
    assert other == {"algorithm": "ekf", "health.bits.CAN_SILENT.set": False}


@pytest.mark.parametrize("change, message", [
    (lambda s: s.pop("counters"), "missing section 'counters'"),
    (lambda s: s.update(update_latency_us=s["latency_us"]), "unknown section 'update_latency_us'"),
    (lambda s: s.update(loop=[1, 2]), "section 'loop' should be an object, got list"),
    (lambda s: s.update(seed="0"), "section 'seed' should be an integer, got str"),
    (lambda s: s["latency_us"].pop("p99"), "section 'latency_us': missing 'p99'"),
    (lambda s: s["odom_latency_us"].update(median="fast"), "'median' is not a number"),
    (lambda s: s["solve_latency_us"].update(p50=1.0), "unknown field 'p50'"),
    (lambda s: s["closing_latency_us"].pop("over_100000_us"), "expected one over_<N>_us overflow count"),
    (lambda s: s["latency_us"].update(histogram={"bin_width_us": 100, "counts": [1]}), "exactly 'edges_us'"),
    (lambda s: s["latency_us"].update(histogram={"edges_us": [0, 1], "counts": [1, 2]}), "2 edges for 2 counts"),
])
def test_stats_that_drift_from_the_schema_are_an_error(change: Any, message: str, tmp_path: Path) -> None:
    """A section the node stops or starts writing, or one of another layout, is named, never guessed at."""
    stats = node_stats(histogram={"edges_us": [0, 10], "counts": [3]})
    change(stats)
    with pytest.raises(ev.EvaluationError, match=re.escape(message)):
        ev.parse_stats(stats)
    path = tmp_path / "stats.json"
    path.write_text(json.dumps(stats))
    with pytest.raises(ev.EvaluationError, match=re.escape(str(path))):
        ev.load_stats_json(path)
    with pytest.raises(ev.EvaluationError, match="missing section 'algorithm'"):
        ev.parse_stats({})


def test_the_node_writes_what_the_schema_reads(build_dir: Path, tmp_path: Path) -> None:
    """The schema is the node's: a real replay's stats.json reads with no error, every section known."""
    from harness.node import run_replay

    run_dir = suite.make_run(REPO_ROOT / "tracks" / "acceleration.csv", 1, tmp_path / "run")
    out = tmp_path / "out"
    out.mkdir()
    run_replay(run_dir, out, node=build_dir / "firmware" / "coneslam-node")
    stats = ev.load_stats_json(out / "stats.json")
    lat, counters, _ = ev.parse_stats(stats)
    assert lat.count == counters["counters.frames_accepted"] and lat.histogram_counts is not None
    assert set(ev.REQUIRED_SECTIONS) <= set(stats) <= set(ev.REQUIRED_SECTIONS) | set(ev.OPTIONAL_SECTIONS)


# ----------------------------------------------------------------------------------------------- thesis


def test_thesis_tables_are_transcribed_consistently() -> None:
    for key, res in thesis.THESIS_RESULTS.items():
        diffs = thesis.summary_discrepancies(res)
        assert bool(diffs) == (key in thesis.KNOWN_TABLE_5_11_TYPOS), (key, diffs)
        # Our weighting (by cones in radius) or the true count reproduces each printed weighted mean
        # to the printed 4 decimals; 1e-4 m^2 allows for the rounding of the per-class MSEs.
        best = min(abs(thesis.weighted_mean_mse_m2(res.per_class, w) - res.mean_mse_weighted_m2)
                   for w in ("in_radius", "true"))
        assert best < 1e-4, key
    assert len(thesis.THESIS_RESULTS) == 10
    assert thesis.thesis_result("autocross", "ekf").summary.n_off_side == 17  # type: ignore[union-attr]


def test_thesis_row_shows_beside_ours() -> None:
    tr = make_track([(0.0, 0.0)], ["blue"], name="skidpad")
    rm = ev.evaluate(tr, ev.ConeMap.from_arrays([(0.1, 0.0)], ["blue"]), None, None, None, algorithm="fastslam2")
    text = ev.report_text(rm)
    assert "thesis 5.8" in text and "FastSLAM" in text and "75 / 76" in text


# -------------------------------------------------------------------------------------------------- CLI


def write_run(tmp_path: Path, track_name: str = "acceleration") -> tuple[Path, Path, Track]:
    run_dir, out_dir = tmp_path / "run", tmp_path / "out"
    run_dir.mkdir()
    out_dir.mkdir()
    xs = np.arange(0.0, 50.1, 5.0)
    xy = ([(x, 1.5) for x in xs] + [(x, -1.5) for x in xs] + [(0.0, 2.0), (0.0, -2.0)]
          + [(55.0 + i, 1.5) for i in range(3)])
    tags = ["blue"] * len(xs) + ["yellow"] * len(xs) + ["big_orange"] * 2 + ["orange"] * 3
    tr = make_track(xy, tags, name=track_name)
    save_eufs_csv(tr, run_dir / "track.csv")
    (run_dir / "meta.json").write_text(json.dumps({"track": track_name, "seed": 3, "vehicle": {}}))
    t = np.arange(0.0, 10.001, 0.01)
    with (run_dir / "truth.csv").open("w") as f:
        f.write("t,x,y,yaw,v,steer\n")
        for ti in t:
            f.write(f"{1000.0 + ti:.6f},{5.0 * ti:.6f},0.0,0.0,5.0,0.0\n")
    with (out_dir / "map.csv").open("w") as f:
        f.write("id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs\n")
        for i, ((x, y), tag) in enumerate(zip(xy, tags)):
            if i == 1:
                continue  # one blue cone missed
            f.write(f"{i},{tag},{x + 0.1:.4f},{y:.4f},0.01,0.0,0.01,4\n")
        f.write("99,yellow,25.0,0.0,0.02,0.0,0.02,1\n")  # a phantom in the middle of the track
    with (out_dir / "poses.csv").open("w") as f:
        f.write("t,x,y,yaw\n")
        for ti in np.arange(0.0, 10.0, 0.1):
            f.write(f"{1000.0 + ti:.6f},{5.0 * ti:.6f},0.2,0.01\n")
    (out_dir / "stats.json").write_text(json.dumps(node_stats(
        histogram={"edges_us": [0, 300, 400, 500, 1000], "counts": [0, 50, 45, 5]})))
    return run_dir, out_dir, tr


def test_cli_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir, out_dir, tr = write_run(tmp_path)
    rc = ev.main([str(run_dir), str(out_dir), "--algorithm", "fastslam2"])
    out = capsys.readouterr().out
    assert rc == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    s = metrics["summary"]
    assert (s["n_true"], s["n_detected"], s["n_in_radius"], s["n_missed"], s["n_off_side"]) == (27, 27, 26, 1, 1)
    assert s["mean_mse_m2"] == pytest.approx(0.01, abs=1e-8)  # 4-decimal CSV positions, 0.1 m error each
    assert s["pose_rmse_m"] == pytest.approx(0.2, abs=1e-5)  # 6-decimal CSV stamps and positions
    assert s["latency_p99_us"] == 900.0
    assert metrics["live_map"]["available"] is False
    assert metrics["track"] == "acceleration" and metrics["thesis"]["table"] == "5.2"
    assert metrics["counters"]["counters.frames_accepted"] == 100
    md = (out_dir / "metrics.md").read_text()
    assert "Cones detected" in md and "Mean MSE (weighted)" in md and "map.png" in md
    for name in ("map.png", "errors.png", "latency.png"):
        data = (out_dir / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    assert "Cones detected" in out and "thesis (Acceleration)" in out and "36 / 38" in out  # as printed
    assert "thesis (Table 5.2 sums)" in out and "46 / 48" in out  # what its per-class table adds up to


def test_cli_empty_map_and_missing_optional_files(tmp_path: Path) -> None:
    run_dir, out_dir, tr = write_run(tmp_path, track_name="mytrack")
    (out_dir / "map.csv").write_text("id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs\n")
    (out_dir / "stats.json").unlink()
    assert ev.main([str(run_dir), str(out_dir)]) == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["summary"]["n_in_radius"] == 0 and metrics["summary"]["n_missed"] == len(tr)
    assert metrics["summary"]["mean_mse_m2"] is None
    assert metrics["latency"]["available"] is False and metrics["thesis"] is None
    assert not (out_dir / "latency.png").exists()


def test_cli_live_map_from_timeline(tmp_path: Path) -> None:
    run_dir, out_dir, tr = write_run(tmp_path)
    with (out_dir / "map_timeline.csv").open("w") as f:
        f.write("t,id,tag,x,y\n")
        for t in np.arange(1000.0, 1010.0, 1.0):
            for i, ((x, y), tag) in enumerate(zip(tr.cones_xy_m, tr.tags)):
                if x <= 5.0 * (t - 1000.0) + 12.0:  # the map reaches 12 m ahead of the car
                    f.write(f"{t:.6f},{i},{tag},{x:.4f},{y:.4f}\n")
    rm = ev.evaluate_run(run_dir, out_dir, write_plots=False)
    assert rm.live_map.available and rm.live_map.n_snapshots == 10
    assert rm.live_map.mean_coverage == 1.0  # the region reaches 10 m < 12 m
    assert rm.live_map.n_cones_never_mapped == 0


def test_cli_reports_a_bad_map_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir, out_dir, _ = write_run(tmp_path)
    (out_dir / "map.csv").write_text("id,tag,x,y\n0,purple,1,2\n")
    assert ev.main([str(run_dir), str(out_dir), "--no-plots"]) == 2
    assert "purple" in capsys.readouterr().err


def test_to_dict_is_strict_json() -> None:
    tr = straight_track()
    rm = ev.evaluate(tr, ev.ConeMap.empty(), None, None, node_stats(count=0))
    json.dumps(rm.to_dict(), allow_nan=False)


# ------------------------------------------------------------------------------ suite bookkeeping
# These exercise harness.suite's aggregation and summary writing. The "node" here is a stand-in script
# that copies the true track into map.csv; it exists only in these tests, in tmp_path, and its results
# are checked for bookkeeping, never reported as coneslam's.


FAKE_NODE = '''#!{python}
"""Test stand-in for coneslam-node: writes the true cones, shifted by 0.1 m per algorithm index."""
import argparse, csv, json, pathlib, sys
ap = argparse.ArgumentParser()
ap.add_argument("--replay"); ap.add_argument("--out"); ap.add_argument("--algorithm")
ap.add_argument("--seed", type=int)
a = ap.parse_args()
if a.algorithm == "broken":
    print("stand-in failing on purpose"); sys.exit(3)
run, out = pathlib.Path(a.replay), pathlib.Path(a.out)
shift = 0.1 if a.algorithm == "fastslam2" else 0.2
rows = [r for r in csv.reader(open(run / "track.csv")) if r and r[0] not in ("tag", "car_start")]
with open(out / "map.csv", "w") as f:
    f.write("id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs\\n")
    for i, r in enumerate(rows):
        f.write(f"{{i}},{{r[0]}},{{float(r[1]) + shift}},{{r[2]}},0.01,0,0.01,3\\n")
truth = [r for r in csv.reader(open(run / "truth.csv"))][1:]
with open(out / "poses.csv", "w") as f:
    f.write("t,x,y,yaw\\n")
    for r in truth[::10]:
        f.write(f"{{r[0]}},{{float(r[1])}},{{float(r[2]) + 0.01 * a.seed}},{{r[3]}}\\n")
lat = {{"count": 1, "median": 10 + a.seed, "p99": 20 + a.seed, "max": 30, "mean": 10, "over_100000_us": 0}}
json.dump({{"algorithm": a.algorithm, "seed": a.seed, "map_landmarks": len(rows), "latency_us": lat,
           "odom_latency_us": lat, "closing_latency_us": lat, "solve_latency_us": lat, "counters": {{}}, "can": {{}},
           "loop": {{}}}}, open(out / "stats.json", "w"))
'''


def fake_simulation(job: suite.RunJob) -> tuple[suite.RunJob, str]:
    """Stand-in for harness.sim + harness.record: the CLI test's tiny run, whatever the seed."""
    if job.seed == 13:
        return job, "Traceback ...\nSimError: stand-in failing on purpose for seed 13"
    run_dir = Path(job.run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = run_dir.parent / f"_build_{job.seed}"
    tmp.mkdir(exist_ok=True)
    made_run, _, _ = write_run(tmp, track_name=job.track)
    made_run.rename(run_dir)
    return job, ""


def fake_node(tmp_path: Path) -> Path:
    import sys
    p = tmp_path / "fake-node"
    p.write_text(FAKE_NODE.format(python=sys.executable))
    p.chmod(0o755)
    return p


def job_result(track: str, algorithm: str, seed: int, ok: bool = True, **summary: float) -> suite.JobResult:
    return suite.JobResult(track, seed, algorithm, ok, f"/x/{seed}", 0.1, summary=dict(summary) if ok else {},
                           error="" if ok else "node exited with 3")


def test_suite_aggregates_mean_and_worst_in_the_right_direction() -> None:
    results = [
        job_result("skidpad", "ekf", 0, n_true=76, n_in_radius=76, n_off_side=0, mean_mse_m2=0.01,
                   live_mean_coverage=0.9),
        job_result("skidpad", "ekf", 1, n_true=76, n_in_radius=70, n_off_side=3, mean_mse_m2=0.03,
                   live_mean_coverage=0.7),
        job_result("skidpad", "ekf", 2, ok=False),
        job_result("skidpad", "fastslam2", 0, n_true=76, n_in_radius=75, n_off_side=1, mean_mse_m2=math.nan),
    ]
    groups = suite.aggregate(results)
    assert [(g["track"], g["algorithm"]) for g in groups] == [("skidpad", "ekf"), ("skidpad", "fastslam2")]
    e, f = groups
    assert (e["n_runs"], e["n_failed"], e["failed_seeds"]) == (3, 1, "2")
    assert e["n_in_radius_mean"] == 73.0 and e["n_in_radius_worst"] == 70.0  # fewer matched is worse
    assert e["n_off_side_worst"] == 3.0 and e["mean_mse_m2_worst"] == 0.03
    assert e["mean_mse_m2_mean"] == pytest.approx(0.02, abs=1e-15)  # mean of two decimals: rounding only
    assert e["live_mean_coverage_worst"] == 0.7
    assert math.isnan(f["mean_mse_m2_mean"]) and math.isnan(f["pose_rmse_m_mean"])  # nothing finite: no number
    assert e["thesis_n_off_side"] == 1 and f["thesis_mean_mse_m2"] == 0.0084  # Tables 5.11 skidpad rows


def test_suite_summary_lists_failures_and_the_thesis(tmp_path: Path) -> None:
    results = [job_result("autocross", "fastslam2", 0, n_true=223, n_detected=224, n_in_radius=220, n_off_side=4,
                          mean_mse_m2=0.005), job_result("autocross", "fastslam2", 1, ok=False)]
    groups = suite.write_summary(results, tmp_path, "/path/node", "ab12", plots=True)
    md = (tmp_path / "summary.md").read_text()
    assert "sha256 `ab12`" in md and "| autocross | fastslam2 | 1/2 | 224 / 224 of 223 |" in md
    assert "↳ thesis (Table 5.10) | FastSLAM | 1 | 226 / 223 | 221 / 223 | 5 | 0.0042" in md
    assert "## Failed jobs" in md and "seed 1 fastslam2: node exited with 3" in md
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert rows[0]["n_in_radius_mean"] == "220.0" and rows[0]["pose_rmse_m_mean"] == ""
    assert len(list(csv.DictReader((tmp_path / "results.csv").open()))) == 2
    assert (tmp_path / "summary.png").read_bytes()[:4] == b"\x89PNG" and groups[0]["n_failed"] == 1


def test_suite_runs_jobs_through_a_stand_in_node(tmp_path: Path) -> None:
    node = fake_node(tmp_path)
    results = suite.run_suite([("acceleration", Path("unused.csv"))], [0, 1, 13], ["fastslam2", "ekf", "broken"], node,
                              tmp_path / "suite", workers=0, write_plots=False, simulate_fn=fake_simulation)
    by = {(r.seed, r.algorithm): r for r in results}
    assert len(results) == 9
    assert by[(0, "fastslam2")].ok and by[(1, "ekf")].ok
    assert not by[(0, "broken")].ok and "exited with 3" in by[(0, "broken")].error
    assert not by[(13, "ekf")].ok and "simulation failed" in by[(13, "ekf")].error
    assert "stand-in failing" in (tmp_path / "suite/out/acceleration/seed0/broken/node.log").read_text()
    # The stand-in shifts every cone by 0.1 m (fastslam2) or 0.2 m (ekf): MSE 0.01 / 0.04 m^2, 4-decimal CSV.
    assert by[(0, "fastslam2")].summary["mean_mse_m2"] == pytest.approx(0.01, abs=1e-8)
    assert by[(1, "ekf")].summary["mean_mse_m2"] == pytest.approx(0.04, abs=1e-8)
    groups = {(g["track"], g["algorithm"]): g for g in suite.aggregate(results)}
    g = groups[("acceleration", "fastslam2")]
    assert (g["n_runs"], g["n_failed"]) == (3, 1)
    # Pose y offset 0.01 m x seed: seeds 0 and 1 give RMSE 0 and 0.01 m; mean 0.005, worst 0.01 (CSV 6 decimals).
    assert g["pose_rmse_m_mean"] == pytest.approx(0.005, abs=1e-6)
    assert g["pose_rmse_m_worst"] == pytest.approx(0.01, abs=1e-6)
    assert groups[("acceleration", "broken")]["n_failed"] == 3
    md = (tmp_path / "suite/summary.md").read_text()
    assert str(node) in md and suite.file_sha256(node) in md


def test_suite_uses_a_process_pool(tmp_path: Path) -> None:
    node = fake_node(tmp_path)
    results = suite.run_suite([("wide", Path("unused.csv"))], [0, 1], ["fastslam2"], node, tmp_path / "suite",
                              workers=2, write_plots=False, simulate_fn=fake_simulation)
    assert [r.ok for r in results] == [True, True]


def test_suite_refuses_a_missing_node(tmp_path: Path) -> None:
    with pytest.raises(suite.SuiteError, match="build it first"):
        suite.run_suite([], [0], ["ekf"], tmp_path / "nope", tmp_path / "suite", workers=0)


def test_parse_seeds() -> None:
    assert suite.parse_seeds("0-3") == [0, 1, 2, 3]
    assert suite.parse_seeds("1,5,9") == [1, 5, 9]
    assert suite.parse_seeds("3") == [0, 1, 2]


# ------------------------------------------------------------------------------- oracle and rigid fit
# harness/tests/test_oracle.py has the oracle's and the fit's own tests; these check the evaluator's use.


def write_detections(run_dir: Path, tr: Track, with_truth: bool = True) -> None:
    """Noiseless cones.jsonl (4 decimals, as harness.record writes) from write_run's truth (x = 5 t, yaw 0),
    15 Hz, cones within 1-15 m and 55 deg of the heading; cones_truth.jsonl beside it; noise in meta.json."""
    meta = json.loads((run_dir / "meta.json").read_text())
    meta["noise"] = {"perception": {"sigma_range_m": 0.1, "sigma_bearing_rad": 0.1, "mount_x_m": 0.0}}
    (run_dir / "meta.json").write_text(json.dumps(meta))
    lines, truth_lines = [], []
    for k in range(150):
        t = k / 15.0
        rel = tr.cones_xy_m - (5.0 * t, 0.0)
        r = np.sqrt(np.sum(rel ** 2, axis=1))
        vis = [i for i in range(len(tr)) if 1.0 <= r[i] <= 15.0 and rel[i, 0] >= r[i] * 0.5735]  # cos 55 deg
        cones_txt = ", ".join(f'{{"x": {rel[i, 0]:.4f}, "y": {rel[i, 1]:.4f}, "tag": "{tr.tags[i]}"}}' for i in vis)
        lines.append(f'{{"t": {1000.0 + t:.6f}, "cones": [{cones_txt}]}}')
        truth_lines.append(json.dumps({"t": round(1000.0 + t, 6), "truth": vis}))
    (run_dir / "cones.jsonl").write_text("\n".join(lines) + "\n")
    if with_truth:
        (run_dir / "cones_truth.jsonl").write_text("\n".join(truth_lines) + "\n")


def test_rigid_fit_and_missing_oracle_in_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir, out_dir, tr = write_run(tmp_path)  # the map: every cone 0.1 m too far in x, one missed, a phantom
    assert ev.main([str(run_dir), str(out_dir), "--no-plots"]) == 0
    out = capsys.readouterr().out
    fit = json.loads((out_dir / "metrics.json").read_text())["rigid_fit"]
    # The fit moves the map back by 0.1 m (the phantom, 1.5 m from any yellow cone, is outside the last gates);
    # 4-decimal CSV positions: exact to rounding.
    assert fit["fitted"] is True and fit["shift_m"] == pytest.approx([-0.1, 0.0], abs=1e-9)
    assert fit["rotation_deg"] == pytest.approx(0.0, abs=1e-9) and fit["n_pairs"] == 26
    assert (fit["raw_n_in_radius"], fit["n_in_radius"]) == (26, 26) and fit["mse_m2"] == pytest.approx(0.0, abs=1e-15)
    assert "after best rigid fit: shift 0.100 m (-0.100, 0.000), rotation 0.000 deg, in radius 26→26" in out
    assert "oracle: not available (no cones.jsonl" in out and "== map vs oracle ==" in out


def test_oracle_in_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir, out_dir, tr = write_run(tmp_path)
    write_detections(run_dir, tr)
    assert ev.main([str(run_dir), str(out_dir), "--no-plots"]) == 0
    out = capsys.readouterr().out
    metrics = json.loads((out_dir / "metrics.json").read_text())
    orc = metrics["oracle"]
    assert orc["available"] is True and orc["association"] == "cones_truth.jsonl"
    assert orc["noise_source"].endswith("meta.json") and orc["min_obs"] == 3
    # noiseless detections: the oracle puts every cone seen 3+ times where it is (4-decimal detections); the
    # 4 cones at x = 0, beside the car's start, are never ahead of it
    assert orc["n_in_radius"] == orc["n_cones"] == len(tr) - 4 and orc["mse_m2"] < 1e-8
    assert metrics["summary"]["mse_ratio_node_oracle"] > 1e4
    assert metrics["summary"]["in_radius_ratio_node_oracle"] == pytest.approx(26 / orc["n_in_radius"], abs=1e-15)
    assert "oracle, seen >= 3 *" in out and "node / oracle" in out and "physical limit" in out
    json.dumps(metrics, allow_nan=False)
    (run_dir / "cones_truth.jsonl").unlink()
    assert ev.main([str(run_dir), str(out_dir), "--no-plots"]) == 0
    orc = json.loads((out_dir / "metrics.json").read_text())["oracle"]
    assert orc["association"] == "nearest_true_cone" and orc["n_in_radius"] == orc["n_cones"]
    assert "no cones_truth.jsonl" in capsys.readouterr().out


def test_malformed_cones_truth_stops_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir, out_dir, tr = write_run(tmp_path)
    write_detections(run_dir, tr)
    path = run_dir / "cones_truth.jsonl"
    lines = path.read_text().splitlines()
    obj = json.loads(lines[6])
    obj["truth"][0] = "a"
    lines[6] = json.dumps(obj)
    path.write_text("\n".join(lines) + "\n")
    assert ev.main([str(run_dir), str(out_dir), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert f"{path}:7: truth index 'a'" in err


def test_suite_summary_has_the_oracle_table(tmp_path: Path) -> None:
    results = [job_result("skidpad", "ekf", 0, n_true=76, n_in_radius=70, mean_mse_m2=0.02, n_in_radius_oracle=76,
                          mean_mse_m2_oracle=0.002, in_radius_ratio_node_oracle=70 / 76, mse_ratio_node_oracle=10.0,
                          n_in_radius_fit=74, mean_mse_m2_fit=0.01)]
    groups = suite.write_summary(results, tmp_path, "/path/node", "ab12", plots=False)
    assert groups[0]["n_in_radius_oracle_mean"] == 76 and groups[0]["mse_ratio_node_oracle_worst"] == 10.0
    md = (tmp_path / "summary.md").read_text()
    assert "## Map vs oracle, and after the best rigid fit" in md
    assert "| skidpad | ekf | 76 / 76 | 0.0020 / 0.0020 | 0.921 / 0.921 | 10.000 / 10.000 | 74 / 74 |" in md
