"""export-mcap: a simulated run and its replay through the node, read back message by message."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from harness import evaluate as ev
from harness import record, sim
from harness.__main__ import main as cli
from harness.mcap_export import ExportError, export_mcap
from harness.node import node_binary, run_replay
from harness.track import load_eufs_csv

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory, build_dir: Path) -> tuple[Path, Path]:
    track = record.load_track_file(REPO_ROOT / "tracks" / "acceleration.csv")
    run = record.write_run(sim.simulate(track, sim.SimConfig(seed=4), np.random.default_rng(4)),
                           tmp_path_factory.mktemp("mcap") / "run")
    run_replay(run, run / "slam_fastslam2", node=node_binary(build_dir))
    return run, run / "slam_fastslam2"


def _read(path: Path) -> dict[str, list[tuple[str, str, int, int, dict]]]:
    out: dict[str, list] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None and channel.message_encoding == "json" and schema.encoding == "jsonschema"
            json.loads(schema.data)  # every schema is a JSON schema
            out.setdefault(channel.topic, []).append((schema.name, channel.topic, message.log_time,
                                                      message.publish_time, json.loads(message.data)))
    return out


def test_export_reads_back_message_by_message(replayed: tuple[Path, Path], tmp_path: Path) -> None:
    run, node_out = replayed
    out = tmp_path / "run.mcap"
    assert cli(["export-mcap", str(run), str(out)]) == 0  # finds RUN/slam_fastslam2 itself
    topics = _read(out)
    truth = record.load_truth_csv(run / "truth.csv")
    frames = record.load_cones_jsonl(run / "cones.jsonl")
    poses = ev.load_poses_csv(node_out / "poses.csv")
    track = load_eufs_csv(run / "track.csv")
    final = ev.load_map_csv(node_out / "map.csv")
    timeline = ev.load_map_timeline_csv(node_out / "map_timeline.csv")

    # truth: one PoseInFrame per truth.csv row, same stamp and pose; yaw as a z-rotation quaternion
    tp = topics["/truth/pose"]
    assert len(tp) == len(truth.t_us)
    for k, (schema, _, log_ns, _, m) in enumerate(tp):
        assert schema == "foxglove.PoseInFrame" and log_ns == int(truth.t_us[k]) * 1000
        assert m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] == log_ns
        assert m["pose"]["position"]["x"] == truth.x_m[k] and m["pose"]["position"]["y"] == truth.y_m[k]
        q = m["pose"]["orientation"]
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(truth.yaw_rad[k], abs=1e-12)

    # detections: one SceneUpdate per cones.jsonl frame, logged at delivery, stamped at capture
    det = topics["/detections"]
    assert len(det) == len(frames)
    for f, (schema, _, log_ns, pub_ns, m) in zip(frames, det):
        ent = m["entities"][0]
        assert schema == "foxglove.SceneUpdate" and ent["frame_id"] == "base_footprint_truth"
        assert f.rx_us is not None and log_ns == f.rx_us * 1000 and pub_ns == f.stamp_us * 1000
        got = np.array([[c["pose"]["position"]["x"], c["pose"]["position"]["y"]]
                        for c in ent["cylinders"]]).reshape(-1, 2)
        np.testing.assert_array_equal(got, f.xy_m)

    # the track once; the node's map per snapshot and the final map last
    (schema, _, _, _, m), = topics["/track/cones"]
    assert len(m["entities"][0]["cylinders"]) == len(track)
    maps = topics["/slam/map"]
    assert len(maps) == len(timeline) + 1
    assert [len(x[4]["entities"][0]["cylinders"]) for x in maps[:-1]] == [len(s.cones) for s in timeline]
    assert len(maps[-1][4]["entities"][0]["cylinders"]) == len(final)

    # the node's poses and status: one each per poses.csv row, the error against truth plot-friendly
    sp, st = topics["/slam/pose"], topics["/slam/status"]
    assert len(sp) == len(st) == len(poses)
    _, err = ev.evaluate_poses(poses, ev.load_truth_csv(run / "truth.csv"))
    for k in range(len(poses)):
        assert sp[k][4]["pose"]["position"]["x"] == poses.xy_m[k, 0]
        assert st[k][0] == "coneslam.Status"
        e = st[k][4]["position_error_m"]
        assert (e is None and not np.isfinite(err.position_error_m[k])) or e == pytest.approx(err.position_error_m[k])
        assert isinstance(st[k][4]["map_cones"], int) and isinstance(st[k][4]["faults"], int)
    assert st[-1][4]["map_cones"] == len(timeline[-1].cones)

    # transforms for both cars; every topic in log-time order
    children = {m["child_frame_id"] for *_, m in topics["/tf"]}
    assert children == {"base_footprint_truth", "base_footprint"}
    assert len(topics["/tf"]) == len(truth.t_us) + len(poses)
    for msgs in topics.values():
        logs = [x[2] for x in msgs]
        assert logs == sorted(logs)


def test_export_of_a_run_alone_and_bad_input(replayed: tuple[Path, Path], tmp_path: Path) -> None:
    run, _ = replayed
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("track.csv", "truth.csv", "cones.jsonl", "meta.json"):
        (bare / name).write_bytes((run / name).read_bytes())
    counts = export_mcap(bare, tmp_path / "alone.mcap")
    assert set(counts) == {"/track/cones", "/truth/pose", "/tf", "/detections"}
    assert set(_read(tmp_path / "alone.mcap")) == set(counts)
    with pytest.raises(ExportError, match="no track.csv"):
        export_mcap(tmp_path, tmp_path / "x.mcap")
    (bare / "cones.jsonl").write_text('{"t": 1.0, "cones": [{"x": "a"}]}\n')
    assert cli(["export-mcap", str(bare), str(tmp_path / "y.mcap")]) == 2
