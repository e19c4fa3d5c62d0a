"""Re-solves after the closure must not turn the map.

Once the corrected map is adopted, the back-end re-solves everything recorded about once per lap and the
filter adopts each solution. With the gyro-bias and curvature residuals both free (their old defaults,
0.005 rad/s and 0.002 rad/m), the two are one heading-rate direction at a near-constant speed, and each
re-solve turned the whole lap about the start by a different ~0.15 deg: on this randomised run (a tuning
seed, so a regression case and not a reported figure) the in-radius count went 180 -> 68 of 184 at the
last re-solve. Held at the online calibration (the defaults now), the re-solves move the map by at most
0.075 deg and it ends with every cone within 0.5 m. See docs/backend.md.
"""

from __future__ import annotations

import csv
import math
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest

from harness import evaluate, record, sim, trackgen
from harness.node import node_binary, run_replay

SEED = 108  # trackgen and run seed: one of the tuning seeds (100-123), never a reported case
LENGTH_M = 436.0
LAPS = 3
MAX_RESOLVE_TURN_DEG = 0.1  # held: 0.075, 0.010, 0.028 deg measured; free: 0.046, 0.152, 0.151 deg
MIN_FINAL_IN_RADIUS = 0.95  # held: 184/184 measured; free: 68/184


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    trk = trackgen.generate(seed=SEED, length_m=LENGTH_M)
    result = sim.simulate(trk, sim.SimConfig(seed=SEED, laps=LAPS, randomise=True))
    out = tmp_path_factory.mktemp("resolve") / "run"
    record.write_run(result, out, track_source=f"trackgen:seed={SEED},length_m={LENGTH_M:g}")
    return out


def snapshots(out: Path) -> "OrderedDict[float, dict[str, tuple[float, float]]]":
    snaps: OrderedDict[float, dict[str, tuple[float, float]]] = OrderedDict()
    with (out / "map_timeline.csv").open(newline="") as f:
        for r in csv.DictReader(f):
            snaps.setdefault(float(r["t"]), {})[r["id"]] = (float(r["x"]), float(r["y"]))
    return snaps


def rotation_deg(a: dict[str, tuple[float, float]], b: dict[str, tuple[float, float]]) -> float:
    """The rotation of the best rigid fit of the cones both snapshots hold (Kabsch)."""
    ids = sorted(set(a) & set(b))
    pa = np.array([a[i] for i in ids])
    pb = np.array([b[i] for i in ids])
    h = (pa - pa.mean(0)).T @ (pb - pb.mean(0))
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    return math.degrees(math.atan2(r[1, 0], r[0, 0]))


def test_resolves_do_not_turn_the_map(run_dir: Path, build_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "ekf"
    r = run_replay(run_dir, out, algorithm="ekf", seed=SEED, node=node_binary(build_dir))
    be = r.stats["backend"]
    assert be["closures_accepted"] == 1 and be["adoptions"] >= 3, f"expected a closure and re-solves: {be}"
    with (out / "events.csv").open(newline="") as f:
        adopted_s = [int(e["stamp_us"]) / 1e6 for e in csv.DictReader(f) if e["event"] == "adoption"]
    snaps = snapshots(out)
    stamps = list(snaps)
    turns = []
    for t in adopted_s[1:]:  # the first adoption is the closure's own correction
        before = max((s for s in stamps if s < t), default=None)
        after = min((s for s in stamps if s >= t), default=None)
        if before is not None and after is not None:
            turns.append(rotation_deg(snaps[before], snaps[after]))
    assert turns, "no snapshot pair around a re-solve"
    track = record.load_track_file(run_dir / "track.csv")
    ce = evaluate.evaluate_cones(track, evaluate.load_map_csv(out / "map.csv"), 0.5)
    frac = ce.overall.n_in_radius / len(track.tags)
    info = (f"re-solve turns {['%.3f' % x for x in turns]} deg; "
            f"final {ce.overall.n_in_radius}/{len(track.tags)} within 0.5 m")
    print(f"\n{info}")
    assert max(abs(x) for x in turns) <= MAX_RESOLVE_TURN_DEG, info
    assert frac >= MIN_FINAL_IN_RADIUS, info
