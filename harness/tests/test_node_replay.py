"""coneslam-node --replay end to end: outputs, exit codes, bad input (reported with its line number,
counted, and without effect on the map), determinism, and the committed CAN codec."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness import record, sim
from harness.node import REPO_ROOT, node_binary, run_replay


@pytest.fixture(scope="module")
def node(build_dir: Path) -> Path:
    return node_binary(build_dir)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run") / "acceleration_s3"
    track = record.load_track_file(REPO_ROOT / "tracks" / "acceleration.csv")
    result = sim.simulate(track, sim.SimConfig(seed=3), np.random.default_rng(3))
    record.write_run(result, d, track_source="tracks/acceleration.csv")
    return d


def _read(path: Path) -> str:
    return path.read_text()


@pytest.mark.parametrize("algorithm", ["fastslam2", "ekf"])
def test_outputs_and_stats(node: Path, run_dir: Path, tmp_path: Path, algorithm: str) -> None:
    out = tmp_path / algorithm
    r = run_replay(run_dir, out, algorithm=algorithm, seed=1, node=node)
    assert r.returncode == 0, r.log
    with (out / "map.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == ["id", "tag", "x", "y", "cov_xx", "cov_xy", "cov_yy", "n_obs"]
    assert len({row["id"] for row in rows}) == len(rows), "landmark ids must be unique"
    assert len(rows) > 20
    poses = (out / "poses.csv").read_text().splitlines()
    assert poses[0] == "t,x,y,yaw"
    lines = [ln for ln in (run_dir / "cones.jsonl").read_text().splitlines() if ln.strip()]
    st = r.stats
    c = st["counters"]
    # Every perception line was either processed (one pose row each) or rejected by a counted reason.
    rejected = c["frames_rejected_stale"] + c["frames_rejected_future"] + c["frames_rejected_no_odom"]
    assert c["frames_accepted"] + rejected == len(lines)
    assert len(poses) - 1 == c["frames_accepted"]
    assert st["latency_us"]["count"] == c["frames_accepted"]
    assert 0 < st["latency_us"]["median"] <= st["latency_us"]["p99"] <= st["latency_us"]["max"] + 1.0
    assert st["map_landmarks"] == len(rows)
    # Every wheel-speed frame of the log became an odometry sample (steering is present from the start).
    n_speed = sum(1 for ln in (run_dir / "can.log").read_text().splitlines() if " 525#" in ln)
    assert st["can"]["speeds"] == n_speed
    assert st["can"]["samples"] + st["can"]["speeds_without_steer"] == n_speed
    assert c["odom_accepted"] == st["can"]["samples"]


def test_replay_is_deterministic(node: Path, run_dir: Path, tmp_path: Path) -> None:
    a = run_replay(run_dir, tmp_path / "a", seed=7, node=node)
    b = run_replay(run_dir, tmp_path / "b", seed=7, node=node)
    c = run_replay(run_dir, tmp_path / "c", seed=8, node=node)
    for name in ("map.csv", "poses.csv", "map_timeline.csv"):
        assert _read(a.out_dir / name) == _read(b.out_dir / name), name
    assert _read(a.out_dir / "poses.csv") != _read(c.out_dir / "poses.csv"), "the seed must reach the particles"


def test_malformed_lines_are_counted_and_harmless(node: Path, run_dir: Path, tmp_path: Path) -> None:
    clean = run_replay(run_dir, tmp_path / "clean", seed=2, node=node)
    bad = tmp_path / "bad_run"
    shutil.copytree(run_dir, bad)
    can_lines = (bad / "can.log").read_text().splitlines()
    garbage_can = ["garbage", "(1702570000.5) vcan0 525#ZZ", "(1702570000.5) vcan0 5255#00", "(abc) vcan0 525#00",
                   "(1702570000.5) vcan0 525#000102030405060708", "(1702570000.5) vcan0 525#0 R"]
    # Interleave the bad lines with the good ones; the good ones stay exactly as they were.
    at = [10, 20, 30, 40, 50, 60]
    for k, (i, g) in enumerate(zip(at, garbage_can)):
        can_lines.insert(i + k, g)
    (bad / "can.log").write_text("\n".join(can_lines) + "\n")
    cone_lines = (bad / "cones.jsonl").read_text().splitlines()
    garbage_cones = ["{not json", '{"cones": []}', '{"t": "soon", "cones": []}', "[1, 2]", '{"t": 1, "cones": 5}']
    for k, g in enumerate(garbage_cones):
        cone_lines.insert(5 + 3 * k, g)
    (bad / "cones.jsonl").write_text("\n".join(cone_lines) + "\n")
    r = run_replay(bad, tmp_path / "bad", seed=2, node=node)
    assert r.returncode == 0, r.log
    rep = r.stats["replay"]
    assert rep["can_malformed"] == len(garbage_can)
    assert rep["cones_malformed"] == len(garbage_cones)
    # Each problem is reported with file and line number (first ones at least).
    assert f"can.log:{at[0] + 1}: malformed CAN line" in r.log
    assert "cones.jsonl:6: malformed perception line" in r.log
    # Skipped lines leave the map and the path untouched.
    assert _read(clean.out_dir / "map.csv") == _read(r.out_dir / "map.csv")
    assert _read(clean.out_dir / "poses.csv") == _read(r.out_dir / "poses.csv")


def test_bad_cone_entries_are_dropped_and_counted(node: Path, run_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "entries"
    shutil.copytree(run_dir, bad)
    lines = (bad / "cones.jsonl").read_text().splitlines()
    d = json.loads(lines[20])
    d["cones"] += [{"x": 1.0, "y": 2.0, "tag": "purple"}, {"x": "near", "y": 0.0}, {"y": 1.0}]
    lines[20] = json.dumps(d)
    (bad / "cones.jsonl").write_text("\n".join(lines) + "\n")
    r = run_replay(bad, tmp_path / "out", node=node)
    assert r.stats["replay"]["cones_bad_entries"] == 3
    assert "cones.jsonl:21: 3 cone entries" in r.log


def test_unusable_inputs_fail_clearly(node: Path, run_dir: Path, tmp_path: Path) -> None:
    missing = tmp_path / "missing"
    shutil.copytree(run_dir, missing)
    (missing / "can.log").unlink()
    r = run_replay(missing, tmp_path / "o1", node=node, check=False)
    assert r.returncode == 3 and "can.log" in r.log and "No such file" in r.log
    meta_bad = tmp_path / "meta_bad"
    shutil.copytree(run_dir, meta_bad)
    meta = json.loads((meta_bad / "meta.json").read_text())
    meta["vehicle"]["wheelbase_m"] = 42.0
    (meta_bad / "meta.json").write_text(json.dumps(meta))
    r = run_replay(meta_bad, tmp_path / "o2", node=node, check=False)
    assert r.returncode == 3 and "vehicle.wheelbase_m = 42 is out of range" in r.log
    no_odom = tmp_path / "no_odom"
    shutil.copytree(run_dir, no_odom)
    (no_odom / "can.log").write_text("")
    r = run_replay(no_odom, tmp_path / "o3", node=node, check=False)
    assert r.returncode == 3 and "no odometry" in r.log


def test_command_line_errors(node: Path, run_dir: Path, tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(node), *args], capture_output=True, text=True, timeout=60, check=False)

    assert run("--help").returncode == 0
    r = run("--replay", str(run_dir), "--out", str(tmp_path / "x"), "--algorithm", "graphslam")
    assert r.returncode == 2 and "graphslam" in r.stderr
    r = run("--replay", str(run_dir), "--out", str(tmp_path / "x"), "--seed", "-1")
    assert r.returncode == 2 and "--seed" in r.stderr
    r = run("--bogus")
    assert r.returncode == 2 and "--bogus" in r.stderr
    cfg = tmp_path / "bad.ini"
    cfg.write_text("[vehicle]\nwheelbase = 1.5\n")
    r = run("--replay", str(run_dir), "--out", str(tmp_path / "x"), "--config", str(cfg))
    assert r.returncode == 2 and "unknown key 'wheelbase'" in r.stderr


def test_config_file_reaches_the_core(node: Path, run_dir: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "c.ini"
    cfg.write_text("[node]\nalgorithm = ekf\n")
    r = run_replay(run_dir, tmp_path / "o", node=node, extra_args=[], config=cfg, algorithm="ekf")
    assert r.stats["algorithm"] == "ekf"
    # The flag overrides the file.
    r = run_replay(run_dir, tmp_path / "o2", node=node, config=cfg, algorithm="fastslam2")
    assert r.stats["algorithm"] == "fastslam2"


def test_can_codec_is_regenerated_identically() -> None:
    r = subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "gen_can_codec.py"), "--check"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
