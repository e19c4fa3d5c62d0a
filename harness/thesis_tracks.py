"""The seed thesis's five test cases (its Table 3.1), built from their geometry and written as EUFS CSVs.

``python -m harness.thesis_tracks [--out tracks] [--plot DIR]`` rewrites ``acceleration.csv``,
``wide.csv``, ``simple0.csv``, ``skidpad.csv`` + ``skidpad.line.csv`` and ``autocross.csv``.
Deterministic: no randomness at all, so the files only change when this code does.

Conventions for all five: the world frame of docs/formats.md; the car drives +x from its start; blue cones
on the driver's left, yellow on the right; cone centres sit on the boundary lines (a "3 m wide" track has
its cone centres 3 m apart; FSSIM and the rules put cones just outside the lines instead); ``car_start``
is the rear axle, 3 m before the start line (skidpad: 15 m, at the start of the entry lane).

Cone counts match the thesis's tables (§5.2): acceleration 14 blue, 14 yellow, 4 big orange, 16 small
orange; wide 14, 14, 4, 14; simple0 25, 29, 4, 0; skidpad 29, 29, 4, 14; autocross 105, 114, 4, 0.
Layouts the thesis does not give (where its small orange cones stand, the autocross's shape) are ours and
described at each function.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from harness import detmath as dm
from harness.track import Track, cone_counts, save_eufs_csv
from harness.trackgen import Arc, CentrePath, ConeSpacing, Segment, Straight, offset_boundary, place_cones, turtle_path

REPO_TRACKS_DIR = Path(__file__).resolve().parent.parent / "tracks"
CAR_BEHIND_START_LINE_M = 3.0  # rear axle behind the start line; with FSSIM's ~2.2 m wing offset the
# nose is ~0.8 m behind the line, close to the FS acceleration staging (foremost point 0.3 m behind)
ATTRIBUTION = "coneslam: built by harness/thesis_tracks.py from the thesis's Table 3.1 geometry"

# Thesis cone counts per tag (Tables 5.1-5.10, the "Correct" column).
THESIS_COUNTS: dict[str, dict[str, int]] = {
    "acceleration": {"blue": 14, "yellow": 14, "orange": 16, "big_orange": 4},
    "wide": {"blue": 14, "yellow": 14, "orange": 14, "big_orange": 4},
    "simple0": {"blue": 25, "yellow": 29, "orange": 0, "big_orange": 4},
    "skidpad": {"blue": 29, "yellow": 29, "orange": 14, "big_orange": 4},
    "autocross": {"blue": 105, "yellow": 114, "orange": 0, "big_orange": 4},
}


class _Cones:
    def __init__(self) -> None:
        self.xy: list[tuple[float, float]] = []
        self.tags: list[str] = []

    def add(self, tag: str, pts: np.ndarray | Sequence[tuple[float, float]]) -> None:
        for x, y in np.asarray(pts, dtype=float).reshape(-1, 2):
            self.xy.append((float(x), float(y)))
            self.tags.append(tag)

    def track(self, name: str, car_start: tuple[float, float, float], closed: bool,
              line: np.ndarray | None = None, meta: dict | None = None) -> Track:
        return Track(name=name, cones_xy_m=np.asarray(self.xy, dtype=float).reshape(-1, 2), tags=list(self.tags),
                     car_start=car_start, line_xy_m=line, attribution=ATTRIBUTION, closed=closed, meta=meta or {})


# ---------------------------------------------------------------------------------- straight-line runs

ACCEL_LENGTH_M = 75.0  # start line to finish line
ACCEL_CONE_STEP_M = 5.0


def _straight_run(name: str, width_m: float, runoff_side_cones: int, end_line_y_m: Sequence[float]) -> Track:
    """Start line at x = 0, finish line at x = 75 m, each marked by a big orange cone on each side;
    blue (y = +w/2) and yellow (y = -w/2) every 5 m between them (x = 5 ... 70: 14 a side). After the
    finish, the run-off: ``runoff_side_cones`` small orange cones a side continuing the boundaries 1 m
    apart (x = 76, 77, ...), closed 1 m further on by a line of small orange cones across the lane at
    the given y positions."""
    c = _Cones()
    half = width_m / 2.0
    xs = np.arange(ACCEL_CONE_STEP_M, ACCEL_LENGTH_M - 1e-9, ACCEL_CONE_STEP_M)
    c.add("blue", [(x, half) for x in xs])
    c.add("yellow", [(x, -half) for x in xs])
    c.add("big_orange", [(0.0, half), (0.0, -half), (ACCEL_LENGTH_M, half), (ACCEL_LENGTH_M, -half)])
    run_x = ACCEL_LENGTH_M + np.arange(1, runoff_side_cones + 1) * 1.0
    c.add("orange", [(x, half) for x in run_x])
    c.add("orange", [(x, -half) for x in run_x])
    end_x = ACCEL_LENGTH_M + runoff_side_cones + 1.0
    c.add("orange", [(end_x, y) for y in end_line_y_m])
    return c.track(name, (-CAR_BEHIND_START_LINE_M, 0.0, 0.0), closed=False,
                   meta={"width_m": width_m, "start_line_x_m": 0.0, "finish_line_x_m": ACCEL_LENGTH_M,
                         "runoff_end_x_m": end_x})


def acceleration() -> Track:
    """Thesis: "a straight line with a length of 75 m from starting line to finish line ... at least 3 m
    wide. Cones ... at intervals of about 5 m." 3 m wide. Run-off: 6 small orange a side at x = 76..81
    and 4 across at x = 82, y = -1.5, -0.5, 0.5, 1.5 (the thesis's "last column of small red cones located
    close to each other": four, 1 m apart) = 16."""
    return _straight_run("acceleration", 3.0, 6, (-1.5, -0.5, 0.5, 1.5))


def wide() -> Track:
    """Thesis: the acceleration layout 15 m wide. Run-off: 5 small orange a side at x = 76..80 and 4
    across the 15 m at x = 81, y = -7.5, -2.5, 2.5, 7.5 (5 m apart) = 14."""
    return _straight_run("wide", 15.0, 5, (-7.5, -2.5, 2.5, 7.5))


# --------------------------------------------------------------------------------------------- simple0

SIMPLE0_WIDTH_M = 3.0
SIMPLE0_INNER_RADIUS_M = 15.25 / 2.0
SIMPLE0_STRAIGHT_M = 30.0


def simple0() -> Track:
    """Thesis: "two curves and two straight lines ... 3 meters wide and the curves have an inner diameter
    of 15.25 meters". An oval driven counter-clockwise: straights y = 0 (start, +x) and y = 18.25 m
    (back, -x), 30 m long, semicircles round (0, 9.125) and (30, 9.125) (centre-line radius 9.125 m, inner
    7.625 m, outer 10.625 m). Blue is the inner side. Straights: a cone every 5 m; on the start straight
    the cones at x = 15 give way to the start line's big orange pairs at x = 14 and 16. Curves: inner 8
    cones per semicircle (3.42 m apart), outer 10 (3.71 m apart), both including the cones where the
    curve meets the straights. Counts: blue 2x8 + 4 + 5 = 25, yellow 2x10 + 4 + 5 = 29, big orange 4."""
    c = _Cones()
    r_in = SIMPLE0_INNER_RADIUS_M
    r_c = r_in + SIMPLE0_WIDTH_M / 2.0
    r_out = r_in + SIMPLE0_WIDTH_M
    length = SIMPLE0_STRAIGHT_M
    start_x = length / 2.0
    for tag, r, n_curve in (("blue", r_in, 8), ("yellow", r_out, 10)):
        y_bottom = r_c - r  # the side's line on the start straight
        y_top = r_c + r
        c.add(tag, [(x, y_bottom) for x in (5.0, 10.0, 20.0, 25.0)])
        c.add(tag, [(x, y_top) for x in (25.0, 20.0, 15.0, 10.0, 5.0)])
        ang = np.linspace(-math.pi / 2, math.pi / 2, n_curve)  # right curve, bottom to top
        c.add(tag, np.column_stack([length + r * dm.cos(ang), r_c + r * dm.sin(ang)]))
        ang = np.linspace(math.pi / 2, 3 * math.pi / 2, n_curve)  # left curve, top to bottom
        c.add(tag, np.column_stack([r * dm.cos(ang), r_c + r * dm.sin(ang)]))
    for tag_y in (r_c - r_in, r_c - r_out):
        c.add("big_orange", [(start_x - 1.0, tag_y), (start_x + 1.0, tag_y)])
    return c.track("simple0", (start_x - CAR_BEHIND_START_LINE_M, 0.0, 0.0), closed=True,
                   meta={"width_m": SIMPLE0_WIDTH_M, "inner_radius_m": r_in, "start_line_x_m": start_x})


# --------------------------------------------------------------------------------------------- skidpad

SKIDPAD_INNER_DIAMETER_M = 15.25
SKIDPAD_OUTER_DIAMETER_M = 21.25
SKIDPAD_CENTRE_SPACING_M = 18.25
SKIDPAD_ENTRY_M = 15.0  # car_start to the timing line
SKIDPAD_EXIT_LINE_END_X_M = 20.0  # where the driving line stops, 5 m before the closing orange line
SKIDPAD_EXIT_CONES_X_M = (10.0, 13.0, 16.0, 19.0, 22.0)
SKIDPAD_EXIT_CLOSE_X_M = 25.0


def skidpad() -> Track:
    """The FS skidpad (FSG rules; thesis: "two pairs of concentric circles in a figure-of-eight ... inner
    circles 15.25 m in diameter. 16 cones ... around the inside and 13 ... around the outside of each
    outer circle ... driving path 3 meters wide"). The car enters along +x on y = 0; the circles are
    centred at (0, -9.125) (right, driven clockwise) and (0, +9.125) (left, counter-clockwise), 18.25 m
    apart, so both centre lines (radius 9.125 m) pass through the origin, the timing line x = 0.

    Colours follow "blue on the driver's left": the right circle's inner cones are yellow and its outer
    blue; the left circle's inner blue and outer yellow (as EUFS's skidpad; FSSIM's lists them the other
    way round). Inner: 16 cones, 22.5 deg apart, one on the timing line (2.99 m apart). Outer: 13 cones
    22.5 deg apart on the 270 deg away from the lanes (4.17 m apart). Big orange: one each side of the
    timing line on each inner circle, at x = +-1.5 m. Small orange, in the exit lane: 5 a side on
    y = +-1.5 at x = 10..22 (3 m apart) and 4 across at x = 25 (y = -1.5, -0.5, 0.5, 1.5). No cones in the
    entry lane (the thesis counts none).

    The driving line (FS procedure): from car_start along the entry, two laps of the right circle, two
    of the left, out along the exit to x = 20 m."""
    c = _Cones()
    r_in = SKIDPAD_INNER_DIAMETER_M / 2.0
    r_out = SKIDPAD_OUTER_DIAMETER_M / 2.0
    half = SKIDPAD_CENTRE_SPACING_M / 2.0
    step = math.radians(22.5)
    right_c = np.array([0.0, -half])
    left_c = np.array([0.0, half])

    def ring(centre: np.ndarray, r: float, angles: np.ndarray) -> np.ndarray:
        return np.column_stack([centre[0] + r * dm.cos(angles), centre[1] + r * dm.sin(angles)])

    inner = np.arange(16) * step
    outer = np.arange(13) * step
    # right circle: the timing-line side is at +90 deg; outer cones skip the 90 deg facing the lanes
    c.add("yellow", ring(right_c, r_in, math.pi / 2 + inner))
    c.add("blue", ring(right_c, r_out, math.pi / 2 + math.pi / 4 + outer))
    # left circle: the timing-line side is at -90 deg
    c.add("blue", ring(left_c, r_in, -math.pi / 2 + inner))
    c.add("yellow", ring(left_c, r_out, -math.pi / 2 + math.pi / 4 + outer))
    dy = math.sqrt(r_in**2 - 1.5**2)
    c.add("big_orange", [(-1.5, half - dy), (1.5, half - dy), (-1.5, -(half - dy)), (1.5, -(half - dy))])
    c.add("orange", [(x, 1.5) for x in SKIDPAD_EXIT_CONES_X_M])
    c.add("orange", [(x, -1.5) for x in SKIDPAD_EXIT_CONES_X_M])
    c.add("orange", [(SKIDPAD_EXIT_CLOSE_X_M, y) for y in (-1.5, -0.5, 0.5, 1.5)])

    r_c = (r_in + r_out) / 2.0
    step_m = 0.25
    entry = np.column_stack([np.arange(-SKIDPAD_ENTRY_M, 0.0, step_m), np.zeros(int(SKIDPAD_ENTRY_M / step_m))])
    n_lap = int(round(2 * math.pi * r_c / step_m))
    a = np.arange(2 * n_lap) * (2 * math.pi / n_lap)
    right_laps = ring(right_c, r_c, math.pi / 2 - a)  # clockwise from the origin
    left_laps = ring(left_c, r_c, -math.pi / 2 + a)  # counter-clockwise from the origin
    exit_x = np.arange(0.0, SKIDPAD_EXIT_LINE_END_X_M + 1e-9, step_m)
    exit_ = np.column_stack([exit_x, np.zeros_like(exit_x)])
    line = np.vstack([entry, right_laps, left_laps, exit_])
    return c.track("skidpad", (-SKIDPAD_ENTRY_M, 0.0, 0.0), closed=False, line=line,
                   meta={"inner_radius_m": r_in, "outer_radius_m": r_out, "centre_spacing_m": 2 * half,
                         "centre_line_radius_m": r_c})


# ------------------------------------------------------------------------------------------- autocross

AUTOCROSS_BIG_TURN_INNER_DIAMETER_M = 48.0
AUTOCROSS_HAIRPIN_RADIUS_M = 5.0  # centre line; 3 m wide there: outside diameter 13 m (rule: >= 9 m)
AUTOCROSS_COUNTS = {"blue": 105, "yellow": 114}
AUTOCROSS_BIG_ORANGE_OFFSET_M = 1.0  # big orange at +-1 m along the track from the start line


@dataclass(frozen=True)
class _WidthKey:
    s_m: float
    width_m: float


def _width_along(s_m: np.ndarray, keys: Sequence[_WidthKey]) -> np.ndarray:
    """Width through the keys with cosine blends between them (flat at each key)."""
    ks = np.array([k.s_m for k in keys])
    ws = np.array([k.width_m for k in keys])
    out = np.empty_like(s_m)
    for i, s in enumerate(s_m):
        j = int(np.searchsorted(ks, s, side="right")) - 1
        if j < 0:
            out[i] = ws[0]
        elif j >= len(ks) - 1:
            out[i] = ws[-1]
        else:
            t = (s - ks[j]) / (ks[j + 1] - ks[j])
            out[i] = ws[j] + (ws[j + 1] - ws[j]) * (1 - dm.cos(math.pi * t)) / 2.0
    return out


def _autocross_segments() -> tuple[list[Segment], list[_WidthKey]]:
    """The layout, counter-clockwise from the start line (the origin, heading +x). Two straights' lengths
    (None) are solved so the loop closes; widths are keyed to where the named pieces begin."""
    w_big = 4.0
    r_big = AUTOCROSS_BIG_TURN_INNER_DIAMETER_M / 2.0 + w_big / 2.0
    hp = AUTOCROSS_HAIRPIN_RADIUS_M
    named: list[tuple[str, Segment | None]] = [
        ("start_straight", Straight(45.0)),
        ("big_turn", Arc(r_big, math.pi)),  # inner (blue) diameter 48 m
        ("back_straight", Straight(50.0)),  # widens to 15 m in its middle
        ("chicane", Arc(14.0, math.radians(-35))), ("", Arc(14.0, math.radians(70))),
        ("", Arc(14.0, math.radians(-35))),
        ("", Straight(8.0)),
        ("corner_nw", Arc(9.0, math.radians(90))),  # left, now heading -y
        ("", Straight(22.0)),
        ("hairpin_right", Arc(hp, -math.pi)),  # now heading +y
        ("", Straight(12.0)),
        ("hairpin_left", Arc(hp, math.pi)),  # now heading -y
        ("west_side", None),  # solved
        ("corner_sw", Arc(12.0, math.radians(90))),  # left onto the home straight, heading +x
        ("home_straight", None),  # solved
        ("slalom", Arc(8.0, math.radians(45))), ("", Arc(8.0, math.radians(-90))),
        ("", Arc(8.0, math.radians(90))), ("", Arc(8.0, math.radians(-45))),
        ("run_in", Straight(15.0)),  # to the start line
    ]
    x, y, h = 0.0, 0.0, 0.0
    free_dirs = []
    for _, seg in named:
        if seg is None:
            free_dirs.append(np.array([dm.cos(h), dm.sin(h)]))
        elif isinstance(seg, Straight):
            x, y = x + seg.length_m * dm.cos(h), y + seg.length_m * dm.sin(h)
        else:
            sign = 1.0 if seg.angle_rad >= 0 else -1.0
            cx, cy = x - sign * seg.radius_m * dm.sin(h), y + sign * seg.radius_m * dm.cos(h)
            h += seg.angle_rad
            x, y = cx + sign * seg.radius_m * dm.sin(h), cy - sign * seg.radius_m * dm.cos(h)
    lengths = np.linalg.solve(np.column_stack(free_dirs), -np.array([x, y]))
    if (lengths <= 0).any():
        raise AssertionError(f"autocross layout does not close with positive straights: {lengths}")
    it = iter(lengths)
    full: list[Segment] = [seg if seg is not None else Straight(float(next(it))) for _, seg in named]
    s_at = dict(zip((n for n, _ in named), np.concatenate([[0.0], np.cumsum([_seg_len(sg) for sg in full])])))
    total = float(sum(_seg_len(sg) for sg in full))
    keys = [
        _WidthKey(0.0, 4.0),
        _WidthKey(s_at["back_straight"] + 5.0, w_big),  # the big turn at 4 m
        _WidthKey(s_at["back_straight"] + 17.0, 15.0),  # the widest part: 15 m for 16 m
        _WidthKey(s_at["back_straight"] + 33.0, 15.0),
        _WidthKey(s_at["chicane"] + 8.0, 3.5),
        _WidthKey(s_at["corner_nw"] + 4.0, 3.5),
        _WidthKey(s_at["hairpin_right"] - 8.0, 3.0),  # the hairpins at 3 m
        _WidthKey(s_at["west_side"] + 8.0, 3.0),
        _WidthKey(s_at["corner_sw"], 4.0),
        _WidthKey(s_at["slalom"], 3.5),  # slalom at 3.5 m
        _WidthKey(s_at["run_in"], 3.5),
        _WidthKey(total, 4.0),
    ]
    return full, keys


def _seg_len(seg: Segment) -> float:
    return seg.length_m if isinstance(seg, Straight) else abs(seg.angle_rad) * seg.radius_m


def autocross_path() -> tuple[CentrePath, np.ndarray]:
    """The autocross centre line and its width (m) at each sample."""
    segs, keys = _autocross_segments()
    path = turtle_path((0.0, 0.0), 0.0, segs, step_m=0.25, closed=True)
    return path, _width_along(path.s_m, keys)


def autocross() -> Track:
    """Thesis: "a handling track including a big turn with 48 meters inner diameter, straights, hairpin
    turns with a minimum of 9 meters outside diameter and a track width ranging from 3 meters to 15
    meters". Ours, counter-clockwise from the start line at the origin: a 45 m start straight; the big
    left turn (180 deg, inner diameter 48 m, 4 m wide); a 50 m back straight that widens to 15 m; a
    3.5 m-wide chicane; a left corner; a right and a left hairpin (centre-line radius 5 m, 3 m wide:
    outside diameter 13 m); down the west side, a left corner onto the home straight, a slalom (radius
    8 m, 3.5 m wide) and 15 m to the start line; mostly 3-4 m wide. Cones: big
    orange at +-1 m from the start line on each side; blue and yellow between them at FS spacing (<= 5
    m, ~0.4 rad of boundary arc in corners, >= 1.5 m), spread to exactly the thesis's 105 blue and 114
    yellow."""
    path, width = autocross_path()
    left = offset_boundary(path, width / 2.0)
    right = offset_boundary(path, -width / 2.0)
    off = AUTOCROSS_BIG_ORANGE_OFFSET_M
    c = _Cones()
    spacing = ConeSpacing()
    for b, tag in ((left, "blue"), (right, "yellow")):
        c.add("big_orange", b.point_at(np.array([off, b.length_m - off])))
        c.add(tag, place_cones(b, off, b.length_m - off, AUTOCROSS_COUNTS[tag], spacing))
    start = path.xy_m[int(np.argmin(np.abs(path.s_m - (path.length_m - CAR_BEHIND_START_LINE_M))))]
    return c.track("autocross", (float(start[0]), float(start[1]), 0.0), closed=True,
                   meta={"centre_xy_m": path.xy_m, "width_m": width, "centre_length_m": path.length_m})


# -------------------------------------------------------------------------------------------------- main

BUILDERS = {"acceleration": acceleration, "wide": wide, "simple0": simple0, "skidpad": skidpad,
            "autocross": autocross}


def build_all() -> dict[str, Track]:
    return {name: fn() for name, fn in BUILDERS.items()}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.thesis_tracks", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO_TRACKS_DIR, help="directory to write (default: tracks/)")
    ap.add_argument("--plot", type=Path, default=None, help="also write a PNG per track into this directory")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, track in build_all().items():
        counts = cone_counts(track)
        if counts != THESIS_COUNTS[name]:
            raise AssertionError(f"{name}: counts {counts} differ from the thesis's {THESIS_COUNTS[name]}")
        path = args.out / f"{name}.csv"
        save_eufs_csv(track, path)
        print(f"{path}: {counts}" + (" + driving line" if track.line_xy_m is not None else ""))
        if args.plot is not None:
            from harness.trackgen import plot_track

            args.plot.mkdir(parents=True, exist_ok=True)
            plot_track(track, args.plot / f"{name}.png", centre_xy_m=track.meta.get("centre_xy_m", track.line_xy_m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
