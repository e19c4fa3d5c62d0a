"""Live validation of a drawn track: track width, cone spacing, closed loop, start gate.

Each side is put in order by harness.track's own walk (`_order_cones`, the first step of the centre-line
inference the simulator drives on), so what the studio calls a loop is what the track module calls one.
The rest of that inference (the equidistant midline) takes seconds on a 1000-cone track, too slow to run
on every edit, so it is not repeated here: a boundary pair that the walk orders but whose midline crosses
itself (a figure of eight) passes validation and is refused by `python -m harness record`. Each finding
carries a position, so the page draws it where it is.

Limits (FS Driverless rules, DV handbook figures): the track is at least 3 m wide; cones along a boundary
stand at most 5 m apart; the start is a gate of big orange cones, one on each side of the car.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from harness.track import Track, _order_cones, closest_points_on_polyline, polylines_cross

MIN_TRACK_WIDTH_M = 3.0
MAX_CONE_SPACING_M = 5.0
WIDTH_TOLERANCE_M = 0.25  # a cone's distance to the other boundary's cone-to-cone segments cuts
# corners on a curve, so a 3 m track measures a little under 3 m there
START_GATE_RADIUS_M = 4.0  # big orange cones this close to car_start form its gate


@dataclass
class Finding:
    level: str  # "error" (the car cannot drive it as a track) or "warning" (a rule the track breaks)
    check: str  # "width", "spacing", "closed", "start_gate", "boundaries"
    message: str
    x_m: float | None = None
    y_m: float | None = None


@dataclass
class Validation:
    closed: bool | None
    width_min_m: float | None
    width_max_m: float | None
    spacing_max_m: float | None
    start_gate: bool
    findings: list[Finding] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def _max_gap(xy: np.ndarray, closed: bool) -> tuple[float, np.ndarray]:
    ring = np.vstack([xy, xy[:1]]) if closed else xy
    d = np.hypot(*np.diff(ring, axis=0).T)
    i = int(np.argmax(d))
    return float(d[i]), 0.5 * (ring[i] + ring[i + 1])


def validate_track(track: Track) -> Validation:
    findings: list[Finding] = []
    sx, sy, syaw = track.car_start
    big = track.cones_xy_m[track.mask("big_orange")]
    near = big[np.hypot(big[:, 0] - sx, big[:, 1] - sy) <= START_GATE_RADIUS_M] if len(big) else big
    side = -np.sin(syaw) * (near[:, 0] - sx) + np.cos(syaw) * (near[:, 1] - sy) if len(near) else np.zeros(0)
    gate = bool(np.any(side > 0) and np.any(side < 0))
    if not gate:
        findings.append(Finding("warning", "start_gate", f"no start gate: put a big orange cone on each side of "
                                f"the car within {START_GATE_RADIUS_M:.0f} m of the start", sx, sy))
    blue = track.cones_xy_m[track.mask("blue")]
    yellow = track.cones_xy_m[track.mask("yellow")]
    if len(blue) < 2 or len(yellow) < 2:
        findings.append(Finding("error", "boundaries", f"{len(blue)} blue and {len(yellow)} yellow cones: each "
                                "side needs at least 2 (blue on the left of the car, yellow on the right)"))
        return Validation(None, None, None, None, gate, findings)
    if len(big):  # big orange cones stand in the boundaries at the start and finish lines: each joins its nearer side
        d_blue = np.min(np.hypot(*(big[:, None, :] - blue[None]).transpose(2, 0, 1)), axis=1)
        d_yellow = np.min(np.hypot(*(big[:, None, :] - yellow[None]).transpose(2, 0, 1)), axis=1)
        blue, yellow = np.vstack([blue, big[d_blue <= d_yellow]]), np.vstack([yellow, big[d_blue > d_yellow]])
    left_b, right_b = _order_cones(blue, track.car_start), _order_cones(yellow, track.car_start)
    left, right = left_b.xy_m, right_b.xy_m
    closed = left_b.closed and right_b.closed
    for name, b in (("blue", left_b), ("yellow", right_b)):
        if len(b.xy_m) < b.n_cones:
            findings.append(Finding("warning", "boundaries", f"{b.n_cones - len(b.xy_m)} of {b.n_cones} {name} cones "
                                    "are off the boundary the walk from the start found (a gap, or a stray cone)",
                                    float(b.xy_m[-1, 0]), float(b.xy_m[-1, 1])))
    if polylines_cross(left, right, closed):
        findings.append(Finding("error", "boundaries", "the blue and yellow boundaries cross each other"))
    widths = np.concatenate([closest_points_on_polyline(left, right, closed)[2],
                             closest_points_on_polyline(right, left, closed)[2]])
    for name, side_xy, other in (("blue", left, right), ("yellow", right, left)):
        d = closest_points_on_polyline(side_xy, other, closed)[2]
        for k in np.flatnonzero(d < MIN_TRACK_WIDTH_M - WIDTH_TOLERANCE_M):
            findings.append(Finding("warning", "width", f"track {d[k]:.2f} m wide at this {name} cone "
                                    f"(at least {MIN_TRACK_WIDTH_M:.0f} m)", float(side_xy[k, 0]),
                                    float(side_xy[k, 1])))
    gaps = []
    for name, side_xy in (("blue", left), ("yellow", right)):
        gap, where = _max_gap(side_xy, closed)
        gaps.append(gap)
        if gap > MAX_CONE_SPACING_M + 0.05:  # 5 cm: cones placed "every 5 m" by hand or by rounding
            findings.append(Finding("warning", "spacing", f"{name} cones {gap:.1f} m apart here (at most "
                                    f"{MAX_CONE_SPACING_M:.0f} m)", float(where[0]), float(where[1])))
    if not closed:
        findings.append(Finding("warning", "closed", "the boundaries do not close into a loop (an open track)",
                                float(left[-1, 0]), float(left[-1, 1])))
    return Validation(bool(closed), float(np.min(widths)), float(np.max(widths)), float(max(gaps)), gate, findings)
