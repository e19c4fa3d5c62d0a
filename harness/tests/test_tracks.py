"""Track files, the centre line, the thesis tracks and the generator.

Run: ``cd /work/main && .venv/bin/python -m pytest harness/tests/test_tracks.py -q``
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest

from harness import thesis_tracks, trackgen
from harness.track import (
    CONE_TAGS,
    FSSIM_FRONT_WING_TO_REAR_AXLE_M,
    Track,
    TrackError,
    boundaries,
    centerline,
    centre_line,
    closest_points_on_polyline,
    cone_counts,
    is_closed,
    load_eufs_csv,
    load_fssim_yaml,
    load_track,
    polyline_heading_rad,
    polyline_self_intersections,
    save_eufs_csv,
)

REPO = Path(__file__).resolve().parents[2]
TRACKS = REPO / "tracks"
PUBLIC_EUFS = sorted((TRACKS / "public" / "eufs").glob("*.csv"))
PUBLIC_FSSIM = sorted((TRACKS / "public" / "fssim").glob("*.yaml"))
FIGURE_OF_EIGHT = {"skidpad"}  # public tracks whose centre line cannot come from the cones
THESIS_NAMES = list(thesis_tracks.THESIS_COUNTS)

# Saved coordinates have 4 decimals: a round trip moves a cone by at most 0.5e-4 m per axis.
ROUND_TRIP_TOL_M = 1e-4


def _load(path: Path) -> Track:
    return load_track(path, infer_missing_car_start=True) if path.suffix == ".csv" else load_track(path)


def _raw_eufs_counts(path: Path) -> dict[str, int]:
    """Rows per tag, counted straight from the CSV (independent of the loader)."""
    counts: dict[str, int] = {}
    with path.open(newline="") as f:
        for row in csv.reader(f):
            if row and row[0] != "tag":
                counts[row[0]] = counts.get(row[0], 0) + 1
    return counts


def _gaps_m(xy: np.ndarray, closed: bool) -> np.ndarray:
    ext = np.vstack([xy, xy[:1]]) if closed else xy
    return np.hypot(*np.diff(ext, axis=0).T)


# ------------------------------------------------------------------------------------------ loaders


def test_public_tracks_are_present():
    assert len(PUBLIC_EUFS) == 15 and len(PUBLIC_FSSIM) == 2
    assert (TRACKS / "public" / "eufs" / "LICENSE").exists()
    assert (TRACKS / "public" / "fssim" / "LICENSE.md").exists()


@pytest.mark.parametrize("path", PUBLIC_EUFS, ids=lambda p: p.name)
def test_every_public_eufs_track_loads(path: Path):
    track = _load(path)
    raw = _raw_eufs_counts(path)
    assert cone_counts(track) == {tag: raw.get(tag, 0) for tag in CONE_TAGS}
    assert len(track.tags) == len(track.cones_xy_m)
    assert np.isfinite(track.cones_xy_m).all() and all(math.isfinite(v) for v in track.car_start)
    assert track.meta.get("car_start_inferred", False) == ("car_start" not in raw)
    if "midpoint" in raw:
        assert len(track.meta["midpoints_xy_m"]) == raw["midpoint"]


def test_missing_car_start_is_an_error_unless_inferred():
    path = TRACKS / "public" / "eufs" / "track_created.csv"
    with pytest.raises(TrackError, match=re.escape(str(path)) + ": no car_start row"):
        load_eufs_csv(path)
    track = load_eufs_csv(path, infer_missing_car_start=True)
    x, y, yaw = track.car_start
    car = np.array([x, y])
    blue = track.cones_xy_m[track.mask("blue")]
    yellow = track.cones_xy_m[track.mask("yellow")]
    # the inferred start stands between the two sides, blue on its left and yellow on its right
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    for pts, sign in ((blue, 1.0), (yellow, -1.0)):
        near = pts[np.argmin(np.hypot(*(pts - car).T))]
        rel = near - car
        assert sign * (heading[0] * rel[1] - heading[1] * rel[0]) > 0
        assert np.hypot(*rel) < 2.0  # this track is ~0.8 m wide: the start is between two adjacent cones


def test_fssim_import_maps_keys_and_moves_the_start_to_the_rear_axle():
    import yaml

    path = TRACKS / "public" / "fssim" / "skidpad.yaml"
    raw = yaml.safe_load(path.read_text())
    track = load_fssim_yaml(path)
    assert cone_counts(track) == {"blue": len(raw["cones_left"]), "yellow": len(raw["cones_right"]),
                                  "orange": len(raw["cones_orange"]), "big_orange": len(raw["cones_orange_big"])}
    np.testing.assert_allclose(track.cones_xy_m[track.mask("blue")], raw["cones_left"], atol=1e-12)
    np.testing.assert_allclose(track.cones_xy_m[track.mask("yellow")], raw["cones_right"], atol=1e-12)
    fx, fy, fyaw = raw["starting_pose_front_wing"]
    x, y, yaw = track.car_start
    assert yaw == fyaw
    assert math.hypot(fx - x, fy - y) == pytest.approx(FSSIM_FRONT_WING_TO_REAR_AXLE_M, abs=1e-9)
    # the rear axle is behind the wing: the wing lies ahead along the yaw
    assert (fx - x) * math.cos(yaw) + (fy - y) * math.sin(yaw) == pytest.approx(FSSIM_FRONT_WING_TO_REAR_AXLE_M)
    assert track.meta["fssim_start_front_wing"] == (fx, fy, fyaw)
    assert track.meta["fssim_timekeeping_xy_m"].shape == (len(raw["tk_device"]), 2)


def test_fssim_front_wing_offset_can_be_given():
    path = TRACKS / "public" / "fssim" / "acceleration.yaml"  # its start yaw is 0.087 rad, not 0
    track = load_fssim_yaml(path, front_wing_to_rear_axle_m=1.0)
    fx, fy, fyaw = track.meta["fssim_start_front_wing"]
    x, y, _ = track.car_start
    assert (x, y) == pytest.approx((fx - math.cos(fyaw), fy - math.sin(fyaw)), abs=1e-12)


def test_load_track_dispatches_on_suffix(tmp_path: Path):
    src = TRACKS / "public" / "fssim" / "acceleration.yaml"
    yml = tmp_path / "accel.yml"
    yml.write_text(src.read_text())
    assert cone_counts(load_track(yml)) == cone_counts(load_track(src))
    assert load_track(TRACKS / "simple0.csv").name == "simple0"
    with pytest.raises(TrackError, match="unknown track format"):
        load_track(tmp_path / "track.json")
    with pytest.raises(TrackError, match="driving line"):
        load_track(TRACKS / "skidpad.line.csv")


@pytest.mark.parametrize("path", [TRACKS / "skidpad.csv", TRACKS / "autocross.csv",
                                  TRACKS / "public" / "eufs" / "skidpad.csv",
                                  TRACKS / "public" / "fssim" / "skidpad.yaml"], ids=lambda p: p.name)
def test_round_trip_save_load(path: Path, tmp_path: Path):
    track = _load(path)
    out = tmp_path / f"{path.stem}.csv"
    save_eufs_csv(track, out)
    again = load_eufs_csv(out)
    assert again.tags == track.tags
    np.testing.assert_allclose(again.cones_xy_m, track.cones_xy_m, atol=ROUND_TRIP_TOL_M)
    np.testing.assert_allclose(again.car_start, track.car_start, atol=ROUND_TRIP_TOL_M)
    if track.line_xy_m is not None:
        assert again.line_xy_m is not None
        np.testing.assert_allclose(again.line_xy_m, track.line_xy_m, atol=ROUND_TRIP_TOL_M)
    else:
        assert again.line_xy_m is None
    if "midpoints_xy_m" in track.meta:
        np.testing.assert_allclose(again.meta["midpoints_xy_m"], track.meta["midpoints_xy_m"], atol=ROUND_TRIP_TOL_M)


# ------------------------------------------------------------------------------- malformed files

GOOD_ROWS = ["tag,x,y,direction,x_variance,y_variance,xy_covariance", "blue,1.0,1.5,0,0,0,0",
             "yellow,1.0,-1.5,0,0,0,0", "car_start,0.0,0.0,0.0,0,0,0"]


@pytest.mark.parametrize("bad_row, line, message", [
    ("blue,1.0,abc,0,0,0,0", 3, "bad number"),
    ("blue,1.0,nan,0,0,0,0", 3, "non-finite"),
    ("purple,1.0,2.0,0,0,0,0", 3, "unknown tag 'purple'"),
    ("blue,1.0", 3, "expected at least tag,x,y"),
    ("car_start,1.0,2.0,0.5,0,0,0", 5, "a second car_start row (the first is on line 3)"),
])
def test_malformed_eufs_csv_names_file_and_line(tmp_path: Path, bad_row: str, line: int, message: str):
    path = tmp_path / "bad.csv"
    rows = GOOD_ROWS[:2] + [bad_row] + GOOD_ROWS[2:]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(TrackError, match=re.escape(f"{path}:{line}: {message}")):
        load_eufs_csv(path)


def test_eufs_csv_without_car_start_names_file(tmp_path: Path):
    path = tmp_path / "nostart.csv"
    path.write_text("\n".join(GOOD_ROWS[:3]) + "\n")
    with pytest.raises(TrackError, match=re.escape(f"{path}: no car_start row")):
        load_eufs_csv(path)


def test_malformed_line_csv_names_file_and_line(tmp_path: Path):
    (tmp_path / "t.csv").write_text("\n".join(GOOD_ROWS) + "\n")
    line = tmp_path / "t.line.csv"
    line.write_text("x,y\n0,0\n1,zero\n")
    with pytest.raises(TrackError, match=re.escape(f"{line}:3: expected x,y")):
        load_eufs_csv(tmp_path / "t.csv")


GOOD_YAML = """cones_left:
- - 1.0
  - 1.5
cones_right:
- - 1.0
  - -1.5
starting_pose_front_wing:
- 0.0
- 0.0
- 0.0
"""


@pytest.mark.parametrize("text, where, message", [
    (GOOD_YAML.replace("  - -1.5", "  - minus"), ":6", "bad number 'minus'"),
    (GOOD_YAML.replace("- - 1.0\n  - 1.5", "- 7.0"), ":2", "cones_left: expected [x, y]"),
    (GOOD_YAML.replace("- 0.0\n- 0.0\n- 0.0\n", "- 0.0\n- 0.0\n"), ":8",
     "starting_pose_front_wing: expected [x, y, yaw]"),
    (GOOD_YAML.split("starting_pose_front_wing")[0], "", "no starting_pose_front_wing"),
    ("- just\n- a list\n", ":1", "expected a mapping"),
    ("cones_left: [1, 2\n", ":2", "not valid YAML"),
])
def test_malformed_fssim_yaml_names_file_and_line(tmp_path: Path, text: str, where: str, message: str):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(TrackError, match=re.escape(f"{path}{where}: {message}")):
        load_fssim_yaml(path)


# --------------------------------------------------------------------------------- thesis tracks


@pytest.fixture(scope="module")
def thesis() -> dict[str, Track]:
    """The thesis tracks as committed (read from tracks/, not rebuilt)."""
    return {name: load_eufs_csv(TRACKS / f"{name}.csv") for name in THESIS_NAMES}


@pytest.mark.parametrize("name", THESIS_NAMES)
def test_thesis_track_cone_counts(thesis: dict[str, Track], name: str):
    assert cone_counts(thesis[name]) == thesis_tracks.THESIS_COUNTS[name]


@pytest.mark.parametrize("name", THESIS_NAMES)
def test_committed_thesis_tracks_match_their_builder(thesis: dict[str, Track], name: str):
    """tracks/<name>.csv is what harness/thesis_tracks.py builds (rerun it after changing the builder)."""
    built = thesis_tracks.BUILDERS[name]()
    assert built.tags == thesis[name].tags
    np.testing.assert_allclose(thesis[name].cones_xy_m, built.cones_xy_m, atol=ROUND_TRIP_TOL_M)
    np.testing.assert_allclose(thesis[name].car_start, built.car_start, atol=ROUND_TRIP_TOL_M)
    assert (built.line_xy_m is None) == (thesis[name].line_xy_m is None)


def test_thesis_main_rewrites_the_files(tmp_path: Path):
    assert thesis_tracks.main(["--out", str(tmp_path)]) == 0
    for name in THESIS_NAMES:
        assert (tmp_path / f"{name}.csv").read_text() == (TRACKS / f"{name}.csv").read_text()
    assert (tmp_path / "skidpad.line.csv").read_text() == (TRACKS / "skidpad.line.csv").read_text()


@pytest.mark.parametrize("name, width_m", [("acceleration", 3.0), ("wide", 15.0)])
def test_straight_runs_geometry(thesis: dict[str, Track], name: str, width_m: float):
    t = thesis[name]
    blue, yellow = t.cones_xy_m[t.mask("blue")], t.cones_xy_m[t.mask("yellow")]
    big, small = t.cones_xy_m[t.mask("big_orange")], t.cones_xy_m[t.mask("orange")]
    assert np.allclose(blue[:, 1], width_m / 2) and np.allclose(yellow[:, 1], -width_m / 2)
    # 75 m start line to finish line, each marked by a big orange cone each side
    assert sorted(big[:, 0]) == pytest.approx([0.0, 0.0, 75.0, 75.0])
    assert sorted(big[:, 1]) == pytest.approx([-width_m / 2] * 2 + [width_m / 2] * 2)
    # cones every 5 m along each side, big orange included
    for side in (blue, yellow):
        xs = np.sort(np.concatenate([side[:, 0], [0.0, 75.0]]))
        assert np.diff(xs) == pytest.approx(np.full(len(xs) - 1, 5.0))
    # small orange: after the finish line, inside the lane's extension, each with a neighbour ~1 m away
    assert (small[:, 0] > 75.0).all() and (np.abs(small[:, 1]) <= width_m / 2 + 1e-9).all()
    d = np.hypot(*(small[:, None] - small[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    assert (nearest >= 1.0 - 1e-9).all()
    if name == "acceleration":  # the thesis's "column of small red cones close to each other", 1 m apart
        assert nearest == pytest.approx(np.ones(len(small)))
    # the car starts a few metres before the start line, on the lane's centre, facing down it
    x, y, yaw = t.car_start
    assert -6.0 <= x <= -1.0 and y == 0.0 and yaw == 0.0


def test_simple0_geometry(thesis: dict[str, Track]):
    t = thesis["simple0"]
    r_in, width = 15.25 / 2, 3.0
    centres = np.array([[0.0, 9.125], [30.0, 9.125]])
    for tag, radius in (("blue", r_in), ("yellow", r_in + width)):
        pts = t.cones_xy_m[t.mask(tag)]
        # each cone is on a curve (a circle of the inner diameter 15.25 m, or 3 m further out) or on a
        # straight (lines 3 m apart)
        d_curve = np.min(np.hypot(*(pts[:, None] - centres[None]).transpose(2, 0, 1)), axis=1)
        on_curve = np.isclose(d_curve, radius, atol=1e-3) & ((pts[:, 0] <= 1e-3) | (pts[:, 0] >= 30 - 1e-3))
        on_straight = np.isclose(np.abs(pts[:, 1] - 9.125), radius, atol=1e-3) & (pts[:, 0] >= 0) & (pts[:, 0] <= 30)
        assert (on_curve | on_straight).all(), tag
        assert on_curve.sum() == {"blue": 16, "yellow": 20}[tag]
    # spacing <= 5 m on both boundaries, tighter in the curves than on the straights
    left, right, closed = boundaries(t)
    assert closed
    for side in (left, right):
        g = _gaps_m(side, True)
        assert g.max() <= 5.0 + 1e-3
    blue = t.cones_xy_m[t.mask("blue")]
    curve_blue = blue[(blue[:, 0] < -1e-9) | (blue[:, 0] > 30 + 1e-9)]
    around = np.argsort(np.arctan2(curve_blue[:, 1] - 9.125, curve_blue[:, 0] - 30))
    gap_curve = np.hypot(*np.diff(curve_blue[around], axis=0).T)
    assert np.median(gap_curve[gap_curve < 5]) < 4.0


def test_skidpad_geometry(thesis: dict[str, Track]):
    t = thesis["skidpad"]
    r_in, r_out = 15.25 / 2, 21.25 / 2
    right_c, left_c = np.array([0.0, -9.125]), np.array([0.0, 9.125])
    assert math.dist(right_c, left_c) == pytest.approx(18.25)
    rings = {}
    for tag in ("blue", "yellow"):
        pts = t.cones_xy_m[t.mask(tag)]
        d_right, d_left = np.hypot(*(pts - right_c).T), np.hypot(*(pts - left_c).T)
        for name, d, mine in (("right", d_right, d_right < d_left), ("left", d_left, d_left < d_right)):
            rings[(tag, name, "inner")] = int((mine & np.isclose(d, r_in, atol=1e-3)).sum())
            rings[(tag, name, "outer")] = int((mine & np.isclose(d, r_out, atol=1e-3)).sum())
    # 16 inside the inner circle and 13 outside the outer one, per circle; blue on the driver's left
    assert rings[("yellow", "right", "inner")] == 16 and rings[("blue", "right", "outer")] == 13
    assert rings[("blue", "left", "inner")] == 16 and rings[("yellow", "left", "outer")] == 13
    assert sum(rings.values()) == 58  # every blue and yellow cone is on one of the four circles
    # the driving line: enter, two laps clockwise round the right circle, two counter-clockwise round
    # the left, exit; on the circles it runs mid-path (radius 9.125 m, 1.5 m from each cone line)
    line = t.line_xy_m
    assert line is not None and not is_closed(t)
    assert line[0] == pytest.approx(t.car_start[:2], abs=1e-9)
    on_right = np.isclose(np.hypot(*(line - right_c).T), 9.125, atol=1e-3)
    on_left = np.isclose(np.hypot(*(line - left_c).T), 9.125, atol=1e-3)
    on_lane = np.isclose(line[:, 1], 0.0, atol=1e-9)
    assert (on_right | on_left | on_lane).all()
    turn = np.unwrap(polyline_heading_rad(line))
    turn -= turn[0]
    first_left = int(np.argmax(on_left & ~on_lane))
    assert turn[first_left - 1] == pytest.approx(-4 * math.pi, abs=0.05)  # two clockwise laps first
    assert turn[-1] == pytest.approx(0.0, abs=0.05)  # then two counter-clockwise: back to heading +x
    assert (turn >= -4 * math.pi - 0.05).all()
    assert 15.0 <= line[-1, 0] < thesis_tracks.SKIDPAD_EXIT_CLOSE_X_M and line[-1, 1] == 0.0
    # big orange either side of the timing line, small orange only in the exit
    big = t.cones_xy_m[t.mask("big_orange")]
    assert (np.abs(big[:, 0]) <= 2.0).all()
    assert (t.cones_xy_m[t.mask("orange")][:, 0] > 7.0).all()


def test_autocross_geometry(thesis: dict[str, Track]):
    t = thesis["autocross"]
    path, width = thesis_tracks.autocross_path()
    # the big turn: its inner (blue, left of a counter-clockwise run) cones at 24 m from its centre
    blue = t.cones_xy_m[t.mask("blue")]
    big_turn = blue[blue[:, 0] > 45.5]
    assert len(big_turn) >= 15
    d = np.hypot(*(big_turn - np.array([45.0, 26.0])).T)
    assert d == pytest.approx(np.full(len(d), 24.0), abs=1e-3)  # inner diameter 48 m
    # hairpins: outside diameter >= 9 m wherever the centre line turns tighter than 10 m radius
    k = np.abs(path.curvature_per_m)
    tight = k > 1 / 10.0
    assert tight.any()
    assert (2 * (1 / k[tight] + width[tight] / 2) >= 9.0).all()
    # width 3-15 m, mostly 3-4 m
    assert width.min() == pytest.approx(3.0) and width.max() == pytest.approx(15.0)
    assert np.mean(width <= 4.0 + 1e-9) > 0.6
    # from the cones: the narrowest part is 3 m between the cone lines, the widest about 15 m
    yellow = t.cones_xy_m[t.mask("yellow")]
    across = np.hypot(*(blue[:, None] - yellow[None]).transpose(2, 0, 1)).min(axis=1)
    assert across.min() >= 3.0 - 1e-3
    assert across.max() >= 14.9
    # spacing along each boundary <= 5 m (FS rules), and tighter in corners than on straights
    left, right, closed = boundaries(t)
    assert closed
    for side in (left, right):
        g = _gaps_m(side, True)
        assert g.max() <= 5.0 + 1e-3
        assert g.min() >= 1.0
    gaps = _gaps_m(left, True)
    mids = (left + np.roll(left, -1, axis=0)) / 2
    _, s_m, _ = closest_points_on_polyline(mids, path.xy_m, True)
    idx = np.clip(np.searchsorted(path.s_m, s_m), 0, len(k) - 1)
    assert np.median(gaps[k[idx] > 1 / 15.0]) < np.median(gaps[k[idx] == 0.0])


def test_thesis_track_shapes(thesis: dict[str, Track]):
    assert [is_closed(thesis[n]) for n in THESIS_NAMES] == [False, False, True, False, True]


def _readme_counts() -> dict[str, dict[str, int]]:
    rows = {}
    for line in (TRACKS / "README.md").read_text().splitlines():
        m = re.match(r"\|\s*`([^`]+)`[^|]*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|", line)
        if m:
            b, y, o, bo, total = (int(v) for v in m.groups()[1:])
            assert b + y + o + bo == total, line
            rows[m.group(1)] = {"blue": b, "yellow": y, "orange": o, "big_orange": bo}
    return rows


def test_readme_lists_every_track_with_its_counts():
    listed = _readme_counts()
    files = [p for p in sorted(TRACKS.rglob("*")) if p.suffix in (".csv", ".yaml") and not p.name.endswith(".line.csv")]
    assert {str(p.relative_to(TRACKS)) for p in files} == set(listed)
    for p in files:
        assert cone_counts(_load(p)) == listed[str(p.relative_to(TRACKS))], p


# ------------------------------------------------------------------------------------- centre line

CENTRE_TRACKS = ([TRACKS / f"{n}.csv" for n in THESIS_NAMES if n != "skidpad"]
                 + [p for p in PUBLIC_EUFS if p.stem not in FIGURE_OF_EIGHT]
                 + [TRACKS / "public" / "fssim" / "acceleration.yaml"])
OPEN_TRACKS = {"acceleration", "wide"}


def _sides(track: Track, line: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blue and yellow cones, each with the big orange cones standing on its side of the line."""
    blue = track.cones_xy_m[track.mask("blue")]
    yellow = track.cones_xy_m[track.mask("yellow")]
    big = track.cones_xy_m[track.mask("big_orange")]
    if len(big):
        j = np.argmin(np.hypot(*(big[:, None] - line[None]).transpose(2, 0, 1)), axis=1)
        rel = big - line[j]
        side = np.cos(heading[j]) * rel[:, 1] - np.sin(heading[j]) * rel[:, 0]
        blue, yellow = np.vstack([blue, big[side > 0]]), np.vstack([yellow, big[side < 0]])
    return blue, yellow


@pytest.mark.parametrize("path", CENTRE_TRACKS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_centre_line_lies_between_the_boundaries(path: Path):
    track = _load(path)
    cl = centre_line(track, 0.5)
    line = cl.xy_m
    assert cl.source == "cones"
    assert cl.closed == (path.stem not in OPEN_TRACKS and "acceleration" not in path.stem)
    # spacing as asked (resampled evenly; one step may be shorter where an open line was joined to the start)
    steps = _gaps_m(line, cl.closed)
    assert np.median(steps) == pytest.approx(0.5, abs=0.02)
    # starts near car_start, heading along its yaw
    x, y, yaw = track.car_start
    assert math.dist(line[0], (x, y)) < 2.0
    h = polyline_heading_rad(line, cl.closed)
    assert math.cos(h[0] - yaw) > math.cos(math.radians(30))
    blue, yellow = _sides(track, line, h)
    dists = []
    for pts, sign in ((blue, 1.0), (yellow, -1.0)):
        d = np.hypot(*(line[:, None] - pts[None]).transpose(2, 0, 1))
        j = d.argmin(axis=1)
        rel = pts[j] - line
        # inside the corridor: the nearest blue cone is on the left of every centre point, yellow right
        assert (sign * (np.cos(h) * rel[:, 1] - np.sin(h) * rel[:, 0]) > 0).all()
        dists.append(d.min(axis=1))
    # roughly midway: a point midway between two cone lines w apart with cones up to g apart sees its
    # nearest cone on each side between w/2 and sqrt((w/2)^2 + (g/2)^2) away, so the two distances
    # differ by at most g/2; allow 0.4 m more for the line's own error (cone-to-cone chords, smoothing)
    left, right, _ = boundaries(track)
    g_max = max(_gaps_m(left, cl.closed).max(), _gaps_m(right, cl.closed).max())
    asym = np.abs(dists[0] - dists[1])
    assert asym.max() <= g_max / 2 + 0.4
    # and equidistant from the two boundary lines (cone to cone) to 0.6 m (0.25 m on our tracks): the
    # 2 m smoothing pulls the line inward in tight corners of EUFS's hand-placed tracks
    dl = closest_points_on_polyline(line, left, cl.closed)[2]
    dr = closest_points_on_polyline(line, right, cl.closed)[2]
    tol_m = 0.25 if path.parent == TRACKS else 0.6
    assert np.abs(dl - dr).max() <= tol_m
    if cl.closed:
        assert not polyline_self_intersections(line[::4], True)


@pytest.mark.parametrize("name", ["acceleration", "wide"])
def test_open_centre_line_runs_from_the_car_to_the_finish(thesis: dict[str, Track], name: str):
    line = centerline(thesis[name], 0.5)
    assert line[0] == pytest.approx([-3.0, 0.0], abs=1e-9)
    assert line[-1] == pytest.approx([75.0, 0.0], abs=0.01)  # the big orange finish line ends the lane
    assert np.abs(line[:, 1]).max() < 1e-9
    assert (np.diff(line[:, 0]) > 0).all()


def test_inferred_centre_line_follows_the_true_one():
    """autocross and generated tracks know their centre line; the inferred one stays within 0.3 m of it
    (the cone-to-cone chords cut corners by s^2 / 8r and the 2 m smoothing rounds them)."""
    tracks = [thesis_tracks.autocross(), trackgen.generate(7, n_cones=300), trackgen.generate(8, length_m=900)]
    for track in tracks:
        track.closed = None  # infer that too
        cl = centre_line(track, 0.5)
        assert cl.closed
        _, _, dev = closest_points_on_polyline(cl.xy_m, track.meta["centre_xy_m"], True)
        assert dev.max() < 0.3, track.name
        # and it covers the whole loop, not only part of it
        _, _, back = closest_points_on_polyline(track.meta["centre_xy_m"], cl.xy_m, True)
        assert back.max() < 0.3, track.name


@pytest.mark.parametrize("path", [TRACKS / "public" / "eufs" / "skidpad.csv",
                                  TRACKS / "public" / "fssim" / "skidpad.yaml"], ids=lambda p: p.name)
def test_figure_of_eight_without_a_line_is_a_clear_error(path: Path):
    with pytest.raises(TrackError, match="driving line"):
        centerline(_load(path))


def test_centre_line_from_a_driving_line_is_resampled():
    t = load_eufs_csv(TRACKS / "skidpad.csv")
    line = centerline(t, 1.0)
    assert np.median(_gaps_m(line, False)) == pytest.approx(1.0, abs=0.01) and t.line_xy_m is not None
    assert line[0] == pytest.approx(t.line_xy_m[0]) and line[-1] == pytest.approx(t.line_xy_m[-1])


def test_closed_line_is_rolled_to_start_at_the_car():
    track = thesis_tracks.simple0()
    loop = centerline(track, 0.5)
    rolled = np.roll(loop, 100, axis=0)  # the same loop, listed from elsewhere
    t2 = Track("loop", track.cones_xy_m, track.tags, track.car_start, line_xy_m=rolled)
    line = centerline(t2, 0.5)
    assert is_closed(t2)
    assert math.dist(line[0], track.car_start[:2]) < 0.5
    assert line[1][0] > line[0][0]  # heading +x like the car


# ---------------------------------------------------------------------------------------- generator


def test_generator_is_deterministic():
    a = trackgen.generate(42, n_cones=400)
    b = trackgen.generate(42, n_cones=400)
    assert a.tags == b.tags
    assert np.array_equal(a.cones_xy_m, b.cones_xy_m) and a.car_start == b.car_start
    c = trackgen.generate(43, n_cones=400)
    assert not np.array_equal(a.cones_xy_m[:50], c.cones_xy_m[:50])
    # a Generator passed in gives the same track for the same state, and does not touch numpy's global RNG
    np.random.seed(0)
    before = np.random.random()
    np.random.seed(0)
    d = trackgen.generate(0, n_cones=400, rng=np.random.default_rng(5))
    e = trackgen.generate(0, n_cones=400, rng=np.random.default_rng(5))
    assert np.array_equal(d.cones_xy_m, e.cones_xy_m)
    assert np.random.random() == before


@pytest.mark.floatsens
def test_committed_generated_track_matches_the_generator(tmp_path: Path):
    """tracks/gen_1000.csv is `python -m harness.trackgen --seed 1 --cones 1000`, byte for byte, on every
    CPU (regenerate it when the generator changes on purpose). The generator's arithmetic is IEEE-exact
    (harness/detmath.py), so the file does not depend on the machine that wrote it."""
    out = tmp_path / "gen_1000.csv"
    assert trackgen.main(["--seed", "1", "--cones", "1000", "--out", str(out)]) == 0
    assert out.read_bytes() == (TRACKS / "gen_1000.csv").read_bytes(), \
        "the generator no longer writes tracks/gen_1000.csv: regenerate it if the change is intended"


class _UlpNudged:
    """detmath with every result moved by one ulp (up or down): a stand-in for another CPU's libm."""

    def __init__(self, direction: float) -> None:
        self._dir = direction

    def _nudge(self, v):  # noqa: ANN001, ANN202 - float or array
        out = np.nextafter(v, self._dir * np.inf)
        return float(out) if isinstance(v, float) else out

    def __getattr__(self, name: str):  # noqa: ANN204
        from harness import detmath

        f = getattr(detmath, name)

        def nudged(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            r = f(*args, **kwargs)
            return tuple(self._nudge(v) for v in r) if isinstance(r, tuple) else self._nudge(r)

        return nudged


@pytest.mark.floatsens
@pytest.mark.parametrize("direction", [1.0, -1.0], ids=["up", "down"])
@pytest.mark.parametrize("kwargs", [{"seed": 1, "n_cones": 1000}, {"seed": 7, "n_cones": 300},
                                    {"seed": 8, "length_m": 900.0}], ids=lambda k: "-".join(map(str, k.values())))
def test_generator_does_not_amplify_an_ulp(monkeypatch: pytest.MonkeyPatch, kwargs: dict, direction: float):
    """The cause of the cross-CPU failure, as a test: with numpy's own sin/cos/tan/arctan2 moved by one
    ulp (what another CPU's SIMD kernels do), the old generator made a different track (seed 1, 1000
    cones: centre line 2292 -> 2310 m, cones up to 54-90 m apart), because corner fitting chose which
    corner to drop with argmin over ratios that tie between neighbouring corners. Now a one-ulp change of
    every transcendental moves no cone by more than a nanometre."""
    import harness.track as track_mod

    base = trackgen.generate(**kwargs)
    monkeypatch.setattr(trackgen, "dm", _UlpNudged(direction))
    monkeypatch.setattr(track_mod, "dm", _UlpNudged(direction))
    nudged = trackgen.generate(**kwargs)
    assert nudged.meta["attempt"] == base.meta["attempt"] and nudged.tags == base.tags
    assert np.abs(nudged.cones_xy_m - base.cones_xy_m).max() < 1e-9


def _check_generated(track: Track) -> None:
    p = trackgen.GenParams()
    centre = track.meta["centre_xy_m"]
    width = track.meta["width_m"]
    assert track.closed and is_closed(track)
    # minimum turn radius: the circle through three centre points 2 m apart (a tighter one would show)
    pts = np.vstack([centre, centre[:8]])[::8]
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    cross = (b - a)[:, 0] * (c - b)[:, 1] - (b - a)[:, 1] * (c - b)[:, 0]
    r = np.hypot(*(b - a).T) * np.hypot(*(c - b).T) * np.hypot(*(c - a).T) / np.maximum(2 * np.abs(cross), 1e-12)
    assert r.min() >= p.min_radius_m - 0.05  # 5 cm for sampling the arcs at 0.25 m
    # no self-intersection, of the centre line or either boundary
    assert not polyline_self_intersections(centre[::4], True)
    left, right, closed = boundaries(track)
    assert closed
    assert not polyline_self_intersections(left, True) and not polyline_self_intersections(right, True)
    # width 3-5 m, cones <= 5 m apart along each boundary, big orange at the start, car on the start line
    assert width.min() >= 3.0 - 1e-9 and width.max() <= 5.0 + 1e-9
    for side in (left, right):
        assert _gaps_m(side, True).max() <= 5.0 + 1e-3
    big = track.cones_xy_m[track.mask("big_orange")]
    assert len(big) == 4
    car = np.array(track.car_start[:2])
    assert np.hypot(*(big - car).T).max() < 3.5  # +-1 m along, +-2.5 m across at most
    assert math.dist(car, centre[0]) < 1e-9


@pytest.mark.parametrize("seed, n_cones", [(0, 220), (3, 500), (11, 1200)])
def test_generator_cone_count_and_validity(seed: int, n_cones: int):
    track = trackgen.generate(seed, n_cones=n_cones)
    assert len(track) == pytest.approx(n_cones, rel=0.05)  # asked for; it meets it exactly
    assert len(track) == n_cones
    _check_generated(track)


@pytest.mark.parametrize("seed, length_m", [(1, 300.0), (2, 2000.0)])
def test_generator_length_and_validity(seed: int, length_m: float):
    track = trackgen.generate(seed, length_m=length_m)
    from harness.track import polyline_length_m

    assert polyline_length_m(track.meta["centre_xy_m"], True) == pytest.approx(length_m, rel=0.05)
    _check_generated(track)


def test_generator_gives_up_with_a_clear_error():
    impossible = trackgen.GenParams(min_radius_m=60.0, max_radius_m=61.0, max_attempts=3)
    with pytest.raises(trackgen.TrackGenError, match="no valid track in 3 attempts"):
        trackgen.generate(0, length_m=150.0, params=impossible)
    with pytest.raises(trackgen.TrackGenError, match="at least 40 cones"):
        trackgen.generate(0, n_cones=10)


def test_generator_cli(tmp_path: Path):
    out = tmp_path / "g.csv"
    assert trackgen.main(["--seed", "5", "--cones", "300", "--out", str(out)]) == 0
    t = load_eufs_csv(out)
    assert len(t) == 300
    np.testing.assert_allclose(t.cones_xy_m, trackgen.generate(5, n_cones=300).cones_xy_m, atol=ROUND_TRIP_TOL_M)
