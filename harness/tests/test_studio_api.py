"""The studio's server without a browser: its JSON API and the drive socket (Starlette's TestClient)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest
from starlette.testclient import TestClient

from harness.studio.drive import Controls, DriveError, DriveSession
from harness.studio.server import create_app
from harness.track import load_eufs_csv

REPO_ROOT = Path(__file__).resolve().parents[2]

SQUARE: dict[str, Any] = {"name": "sq", "car_start": [-2.0, -7.0, 0.0],
          "cones": [[x, -5.0, "blue"] for x in range(-15, 16, 5)] + [[x, -9.0, "yellow"] for x in range(-19, 20, 5)]}


@pytest.fixture()
def client(tmp_path: Path, build_dir: Path) -> TestClient:
    return TestClient(create_app(tmp_path, build_dir), base_url="http://127.0.0.1")


def test_info_lists_tracks_and_node(client: TestClient) -> None:
    info = client.get("/api/info").json()
    assert "tracks/autocross.csv" in info["tracks"]
    assert info["node"] and info["node_error"] is None


def test_malformed_csv_upload_is_a_clear_400(client: TestClient) -> None:
    r = client.post("/api/track/parse", json={"name": "bad.csv", "text": "tag,x,y\nblue,1,abc\n"})
    assert r.status_code == 400
    assert r.json()["error"] == "bad.csv:2: bad number: could not convert string to float: 'abc'"
    r = client.post("/api/track/parse", json={"name": "t.csv", "text": "tag,x,y\npurple,1,2\ncar_start,0,0,0\n"})
    assert r.status_code == 400 and "unknown tag 'purple'" in r.json()["error"]
    r = client.post("/api/track/parse",
                    json={"name": "s.csv", "text": "blue,1,2\nblue,5,2\nyellow,1,-2\nyellow,5,-2\n"})
    assert r.status_code == 200 and r.json()["track"]["car_start_inferred"] is True  # no car_start row: inferred
    assert r.json()["track"]["car_start"] == [1.0, 0.0, 0.0]
    r = client.post("/api/track/parse", json={"name": "t.txt", "text": "x"})
    assert r.status_code == 400 and "unknown track format" in r.json()["error"]
    r = client.post("/api/track/parse", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 400 and "not JSON" in r.json()["error"]
    r = client.post("/api/track/parse", content=b'{"name": "a.csv", "text": ""}',
                    headers={"Content-Type": "text/plain"})
    assert r.status_code == 400 and "application/json" in r.json()["error"]  # no cross-site simple POSTs


def test_fssim_yaml_import(client: TestClient) -> None:
    text = ("cones_left:\n- [0.0, 2.0]\n- [5.0, 2.0]\ncones_right:\n- [0.0, -2.0]\n- [5.0, -2.0]\n"
            "cones_orange_big:\n- [1.0, 2.0]\nstarting_pose_front_wing: [3.0, 0.0, 0.0]\n")
    r = client.post("/api/track/parse", json={"name": "f.yaml", "text": text})
    assert r.status_code == 200, r.text
    t = r.json()["track"]
    assert sorted(c[2] for c in t["cones"]) == ["big_orange", "blue", "blue", "yellow", "yellow"]
    assert t["car_start"][0] == pytest.approx(3.0 - 2.2)  # front wing moved back to the rear axle


def test_save_then_load_round_trip(client: TestClient, tmp_path: Path) -> None:
    r = client.post("/api/track/save", json={"path": "tr/sq.csv", "track": SQUARE})
    assert r.status_code == 200, r.text
    saved = tmp_path / "tr" / "sq.csv"
    assert Path(r.json()["path"]) == saved
    back = load_eufs_csv(saved)
    assert len(back) == len(SQUARE["cones"]) and back.car_start == (-2.0, -7.0, 0.0)
    t = client.post("/api/track/load", json={"path": str(saved)}).json()["track"]
    assert t["cones"] == [[float(x), float(y), tag] for x, y, tag in SQUARE["cones"]]
    bad = dict(SQUARE, cones=[[0, "a", "blue"]])
    r = client.post("/api/track/save", json={"path": "x.csv", "track": bad})
    assert r.status_code == 400 and r.json()["error"].startswith("track.cones[0].y")
    r = client.post("/api/track/save", json={"path": "x.txt", "track": SQUARE})
    assert r.status_code == 400 and ".csv" in r.json()["error"]
    r = client.post("/api/track/load", json={"path": "nowhere.csv"})
    assert r.status_code == 404


def test_other_hosts_and_origins_are_refused(tmp_path: Path) -> None:
    other = TestClient(create_app(tmp_path), base_url="http://evil.example")
    assert other.get("/api/info").status_code == 400  # DNS rebinding: a foreign Host header
    local = TestClient(create_app(tmp_path), base_url="http://127.0.0.1")
    from starlette.websockets import WebSocketDisconnect
    with pytest.raises(WebSocketDisconnect):
        with local.websocket_connect("/ws/drive", headers={"host": "127.0.0.1", "origin": "http://evil.example"}) as ws:
            ws.receive_text()


def test_validation_findings() -> None:
    app_client = TestClient(create_app(Path("/tmp/studio-validate")), base_url="http://127.0.0.1")
    v = app_client.post("/api/validate", json={"track": SQUARE}).json()
    assert v["closed"] is False  # two straight lines: an open track
    assert v["start_gate"] is False
    assert {f["check"] for f in v["findings"]} >= {"closed", "start_gate"}
    v = app_client.post("/api/validate", json={"track": {"cones": [[0, 0, "blue"]], "car_start": [0, 0, 0]}}).json()
    assert v["closed"] is None and any(f["check"] == "boundaries" and f["level"] == "error" for f in v["findings"])
    r = app_client.post("/api/validate", json={"track": {"cones": [[0, 0, "blue", 1]]}})
    assert r.status_code == 400


def test_drive_socket_records_a_run_that_replays(client: TestClient, tmp_path: Path) -> None:
    track = json.loads(json.dumps(SQUARE))
    with client.websocket_connect("/ws/drive", headers={"host": "127.0.0.1"}) as ws:  # (TestClient says "testserver")
        ws.send_text("{this is not json")
        assert ws.receive_json()["type"] == "error"
        ws.send_json({"type": "controls", "throttle": 1})
        assert "before start" in ws.receive_json()["message"]
        ws.send_json({"type": "start", "track": track, "seed": 3})
        assert ws.receive_json()["type"] == "started"
        ws.send_json({"type": "controls", "throttle": "full"})
        msgs: list[dict[str, Any]] = []
        while not any(m.get("type") == "error" for m in msgs):
            msgs.append(ws.receive_json())
        assert "throttle: expected a finite number" in msgs[-1]["message"]
        ws.send_json({"type": "stop", "record": True})  # not moved yet: refused, and the drive goes on
        while (m := ws.receive_json())["type"] != "error":
            pass
        assert "drive at least 1 m" in m["message"]
        ws.send_json({"type": "controls", "throttle": 1.0, "steer": 0.0})
        t_end = time.monotonic() + 1.5
        state = None
        while time.monotonic() < t_end:
            m = ws.receive_json()
            if m["type"] == "state":
                state = m
        assert state is not None and state["distance_m"] > 1.0
        assert 0.8 < state["rtf"] < 1.1, state  # real time: the sim follows the wall clock
        ws.send_json({"type": "stop", "record": True})
        while (m := ws.receive_json())["type"] != "recorded":
            pass
    run = Path(m["run_dir"])
    assert run.parent == tmp_path / "runs"
    for name in ("can.log", "cones.jsonl", "truth.csv", "meta.json", "track.csv", "cones_truth.jsonl"):
        assert (run / name).stat().st_size > 0, name
    r = client.post("/api/slam", json={"run_dir": str(run), "algorithm": "ekf"})
    assert r.status_code == 200, r.text
    out = Path(r.json()["out_dir"])
    assert (out / "map.csv").exists() and (out / "poses.csv").exists()
    view = client.post("/api/view", json={"run_dir": str(run), "out_dir": str(out)}).json()
    assert len(view["truth"]) > 100 and len(view["poses"]) > 10
    assert view["tables"]["summary"]["header"][0] == "Test case"
    r = client.post("/api/slam", json={"run_dir": str(run), "algorithm": "magic"})
    assert r.status_code == 400
    r = client.post("/api/slam", json={"run_dir": str(tmp_path)})
    assert r.status_code == 400 and "not a run directory" in r.json()["error"]
    r = client.post("/api/view", json={"run_dir": str(tmp_path)})
    assert r.status_code == 400 and "no track.csv" in r.json()["error"]


def test_drive_session_refuses_an_empty_drive() -> None:
    import numpy as np

    from harness.track import Track
    s = DriveSession(Track("t", np.zeros((0, 2)), [], (0.0, 0.0, 0.0)))
    s.advance(0.2)
    with pytest.raises(DriveError, match="drive at least 1 m"):
        s.finish()
    with pytest.raises(ValueError, match="steer"):
        Controls.from_message({"steer": float("nan")})


def test_metrics_do_not_import_the_pictures(tmp_path: Path) -> None:
    """harness.evaluate (which the studio's View uses) never loads harness.plots or matplotlib; the pictures
    depend on the metrics only (issue 11, item 4)."""
    import subprocess
    import sys

    code = ("import sys; import harness.evaluate as ev, harness.studio.view, harness.studio.server; "
            "bad = [m for m in ('harness.plots', 'matplotlib') if m in sys.modules]; "
            "assert not bad, bad; "
            "import harness.plots as p; assert p.evaluate is ev")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    with pytest.raises(ValueError, match="plot_writer"):
        from harness import evaluate as ev
        ev.evaluate_run(tmp_path, tmp_path, write_plots=True)


def test_simulator_outruns_real_time() -> None:
    """The studio steps the car at 1 kHz and perceives at the sensor's rate against the wall clock; on the
    1000-cone track the step must cost well under real time (the figure docs/studio.md reports)."""
    from harness.track import load_track

    s = DriveSession(load_track(REPO_ROOT / "tracks" / "gen_1000.csv"), seed=1)
    s.set_controls(Controls(throttle=0.4, steer=0.1))
    t0 = time.perf_counter()
    for _ in range(20 * 30):  # 20 s of driving in the server's 1/30 s ticks
        s.advance(1.0 / 30.0)
    wall_s = time.perf_counter() - t0
    rtf = s.sim_time_s / wall_s
    print(f"\nstudio simulator on gen_1000 (1000 cones): {s.sim_time_s:.1f} s simulated in {wall_s:.2f} s: "
          f"{rtf:.1f}x real time ({len(s.frames)} perception frames)")
    assert s.sim_time_s == pytest.approx(20.0, abs=0.01)
    assert rtf > 3.0  # a third of a core at most, leaving the event loop and the node room


def test_cli_serves_on_a_free_port_and_prints_the_url(tmp_path: Path) -> None:
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "harness", "studio", "--no-browser", "--workdir", str(tmp_path)],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("studio: serving http://127.0.0.1:"), line
        url = line.split()[2]
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        deadline = time.monotonic() + 10
        while True:
            try:
                with urllib.request.urlopen(url + "api/info", timeout=2) as r:
                    info = json.loads(r.read())
                break
            except OSError:
                assert time.monotonic() < deadline, "the studio did not answer"
                time.sleep(0.1)
        assert info["workdir"] == str(tmp_path)
        with urllib.request.urlopen(url, timeout=2) as r:
            assert b'data-testid="canvas"' in r.read()
        busy = subprocess.run([sys.executable, "-m", "harness", "studio", "--no-browser", "--port", str(port)],
                              cwd=REPO_ROOT, capture_output=True, text=True, timeout=30)
        assert busy.returncode == 3 and f"cannot listen on 127.0.0.1:{port}" in busy.stdout
    finally:
        proc.terminate()
        proc.wait(10)
