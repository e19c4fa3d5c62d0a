"""The studio's Live tab: the node's /slam/map, /slam/pose and /slam/status over DDS, in a real browser.

A publisher process stands in for the node: it writes harness/dds_types.py's real message types on the
node's topic names with the node's writer QoS (reliable; map and status transient-local), on a private
domain id (`unique_domain_id`) with the loopback-only Cyclone configuration (`loopback_env`), as
harness/tests/test_dds.py keeps DDS on `lo`. The studio under test reads the same domain with the same
configuration (create_app(live_config_xml=loopback_config_xml())). Headless Debian chromium drives the
page as in test_studio.py; what it shows is checked as DOM text and by pixel probes on the canvas.

The real node cannot stand in here: it publishes on DDS only live, and live needs a CAN interface (this
kernel has none; docs/studio.md says how to run it against vcan0 by hand).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

from harness import dds_types as dt
from harness.dds_io import loopback_config_xml, loopback_env, unique_domain_id
from harness.studio.live import LiveFeed
from harness.studio.server import create_app, free_socket
from harness.tests.test_socketcan import vcan  # noqa: F401 - the vcan0 fixture
from harness.tests.test_studio import open_studio_page

REPO_ROOT = Path(__file__).resolve().parents[2]

# The publisher: commands as JSON lines on stdin, one JSON reply line each on stdout.
PUBLISHER = r'''
import json, math, sys, time
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from cyclonedds._clayer import ddspy_write
from harness import dds_types as dt
from harness.dds_io import _qos, cones_message, loopback_config_xml

domain = int(sys.argv[1])
dom = Domain(domain, loopback_config_xml())
p = DomainParticipant(domain)
w = {"map": DataWriter(p, Topic(p, dt.TOPIC_MAP, dt.ConeArrayWithCovariance), _qos(True, True, 1)),
     "pose": DataWriter(p, Topic(p, dt.TOPIC_POSE, dt.Odometry), _qos(True, False, 1)),
     "status": DataWriter(p, Topic(p, dt.TOPIC_STATUS, dt.Status), _qos(True, True, 1))}
print(json.dumps({"ready": domain}), flush=True)

def pose(x, y, yaw, stamp_us):
    m = dt.Odometry(header=dt.Header(stamp=dt.Time.from_us(stamp_us), frame_id="map"), child_frame_id="base_footprint")
    m.pose.pose.position = dt.Point(x=x, y=y)
    m.pose.pose.orientation = dt.Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    m.twist.twist.linear.x = 5.0
    return m

for line in sys.stdin:
    c = json.loads(line)
    op = c["op"]
    if op == "quit":
        break
    if op == "matched":
        out = {k: len(v.get_matched_subscriptions()) for k, v in w.items()}
    elif op == "map":
        m = cones_message(c.get("stamp_us", 1_000_000), [tuple(x) for x in c["cones"]], frame_id=c.get("frame", "map"))
        if c.get("nan"):
            m.blue_cones[0].point.x = math.nan
        w["map"].write(m)
        out = {}
    elif op == "poses":
        for x, y, yaw, stamp_us in c["poses"]:
            w["pose"].write(pose(x, y, yaw, stamp_us))
            time.sleep(c.get("dt_s", 0.0))
        out = {}
    elif op == "pose_nan":
        w["pose"].write(pose(math.nan, 0.0, 0.0, c["stamp_us"]))
        out = {}
    elif op == "status":
        stamp = dt.Time.from_us(c.get("stamp_us", 1_000_000))
        w["status"].write(dt.Status(header=dt.Header(stamp=stamp, frame_id="map"), **c["fields"]))
        out = {}
    elif op == "status_padded":
        # A valid Status followed by 100 bytes the type does not have: a sample of an unexpected size.
        ser = dt.Status(header=dt.Header(frame_id="map"), **c["fields"]).serialize()
        out = {"rc": ddspy_write(w["status"]._ref, ser + bytes(100)), "size": len(ser) + 100}
    elif op == "status_truncated":
        ser = dt.Status(header=dt.Header(frame_id="map"), algorithm="ekf").serialize()
        out = {"rc": ddspy_write(w["status"]._ref, ser[:12])}
    print(json.dumps({"done": op, **out}), flush=True)
'''


class Publisher:
    """The stand-in node: a child process writing the node's topics on `domain`."""

    def __init__(self, domain: int) -> None:
        env = loopback_env()
        env["PYTHONPATH"] = str(REPO_ROOT)
        self.proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(domain)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=REPO_ROOT)
        assert json.loads(self._line(30.0)) == {"ready": domain}

    def _line(self, timeout_s: float) -> str:
        stdout = self.proc.stdout
        assert stdout is not None
        out: list[str] = []
        t = threading.Thread(target=lambda: out.append(stdout.readline()), daemon=True)
        t.start()
        t.join(timeout_s)
        if not out or not out[0]:
            raise AssertionError(f"publisher said nothing within {timeout_s} s (exit {self.proc.poll()})")
        return out[0]

    def cmd(self, op: str, **kw: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"op": op, **kw}) + "\n")
        self.proc.stdin.flush()
        reply = json.loads(self._line(20.0))
        assert reply["done"] == op, reply
        return reply

    def wait_matched(self, want: int = 1, timeout_s: float = 20.0) -> dict[str, int]:
        t0 = time.monotonic()
        while True:
            m = self.cmd("matched")
            if all(m[k] == want for k in ("map", "pose", "status")):
                return m
            assert time.monotonic() - t0 < timeout_s, f"studio readers matched: {m}, wanted {want} each"
            time.sleep(0.05)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
                self.proc.stdin.close()
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5)


class Studio:
    """A studio server (uvicorn in a thread, 127.0.0.1) whose Live tab reads `domain` on loopback."""

    def __init__(self, work: Path, build_dir: Path, domain: int) -> None:
        import uvicorn

        self.app = create_app(work, build_dir, live_domain=domain, live_config_xml=loopback_config_xml())
        sock = free_socket(0)
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", ws="websockets-sansio"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started:
            assert time.monotonic() < deadline, "the studio server did not start"
            time.sleep(0.05)
        self.url = f"http://127.0.0.1:{sock.getsockname()[1]}/"

    @property
    def feed(self) -> LiveFeed:
        return self.app.state.live

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture(scope="module")
def node_domain() -> int:
    return unique_domain_id("test_studio_live")


@pytest.fixture(scope="module")
def publisher(node_domain: int) -> Iterator[Publisher]:
    pub = Publisher(node_domain)
    yield pub
    pub.close()


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory, build_dir: Path, node_domain: int) -> Iterator[Studio]:
    s = Studio(tmp_path_factory.mktemp("studio_live"), build_dir, node_domain)
    yield s
    s.stop()


def _open_live(browser, url: str):
    ctx, pg, errors = open_studio_page(browser, url)
    pg.get_by_test_id("tab-live").click()
    return ctx, pg, errors


def _pixel(pg, px: float, py: float) -> list[int]:
    return pg.evaluate("""([x, y]) => { const c = document.querySelector('#canvas'), d = window.devicePixelRatio || 1;
        return Array.from(c.getContext('2d').getImageData(Math.round(x * d), Math.round(y * d), 1, 1).data); }""",
                       [px, py])


def _blue(p: list[int]) -> bool:  # COLORS.blue #1f5fd6
    return p[2] > 150 and p[0] < 120


def _yellow(p: list[int]) -> bool:  # COLORS.yellow #e6c200
    return p[0] > 200 and p[1] > 150 and p[2] < 90


# A straight with cones each side every 4 m; the car drives along y = 0 (away from the cones' pixels).
CONES = [[4.0 * i, 2.5, "blue"] for i in range(6)] + [[4.0 * i, -2.5, "yellow"] for i in range(6)]
STATUS = {"mode": dt.StatusConstants.MODE_MAPPING, "backend_mode": dt.StatusConstants.BACKEND_CLOSING,
          "algorithm": "fastslam2", "lap": 2, "cones_in_map": len(CONES), "cones_samples": 1234,
          "faults": dt.StatusConstants.FAULT_LOOP_SLIP | dt.StatusConstants.FAULT_LOW_NEFF, "effective_particles": 41.5}


def test_no_node_state(browser, tmp_path: Path, build_dir: Path) -> None:
    """Nothing publishes on the domain: the page says so, names the domain, and draws no map."""
    domain = unique_domain_id("test_studio_live:no-node")
    s = Studio(tmp_path, build_dir, domain)
    try:
        ctx, pg, errors = _open_live(browser, s.url)
        pg.wait_for_function("document.querySelector('[data-testid=live-state]').dataset.state === 'none'",
                             timeout=15000)
        text = pg.get_by_test_id("live-state").text_content()
        assert text.startswith(f"no node seen on DDS domain {domain} (loopback)"), text
        assert pg.get_by_test_id("live-mode").text_content() == "–"
        time.sleep(0.5)  # a few more live messages: still nothing
        assert pg.evaluate("studio.live.count") >= 3
        assert pg.evaluate("studio.live.map.length") == 0 and pg.evaluate("studio.live.pose") is None
        assert s.feed.started and s.feed.error is None
        ctx.close()
        assert not errors, errors
    finally:
        s.stop()
    assert s.feed.closed


def test_live_map_pose_status_render(browser, studio: Studio, publisher: Publisher) -> None:
    ctx, pg, errors = _open_live(browser, studio.url)
    try:
        publisher.wait_matched(1)
        publisher.cmd("map", cones=CONES)
        publisher.cmd("status", fields=STATUS)
        t0_us = 5_000_000
        poses = [[0.2 * k, 0.0, 0.0, t0_us + 20_000 * k] for k in range(60)]  # 12 m along x at 50 Hz
        t_pub = time.monotonic()
        publisher.cmd("poses", poses=poses, dt_s=0.02)
        pub_s = time.monotonic() - t_pub
        pg.wait_for_function(f"studio.live.map.length === {len(CONES)} && studio.live.pose && "
                             f"studio.live.pose.stamp_us === {poses[-1][3]}", timeout=10000)
        pg.wait_for_function("document.querySelector('[data-testid=live-mode]').textContent === 'CLOSING'")
        assert pg.get_by_test_id("live-node-mode").text_content() == "MAPPING"
        assert pg.get_by_test_id("live-state").text_content().startswith("live: DDS domain")
        faults = pg.eval_on_selector_all("[data-testid=live-faults] .fault", "els => els.map(e => e.textContent)")
        assert faults == ["LOOP_SLIP", "LOW_NEFF"]
        counters = pg.get_by_test_id("live-counters").text_content()
        assert "cones_samples 1234" in counters and "lap 2" in counters and "effective_particles 41.500" in counters
        assert "fastslam2, lap 2" in pg.get_by_test_id("live-algo").text_content()
        # the path: every 0.2 m pose is at least PATH_STEP_M from the last point. The pose writer is reliable
        # keep-last 1 (as the node's): only the newest is guaranteed, on loopback nearly every one arrives.
        path = pg.evaluate("studio.live.path")
        assert len(poses) - 10 <= len(path) <= len(poses) and path[-1] == pytest.approx([poses[-1][0], 0.0], abs=1e-3)
        # the rate to the page is bounded (15 Hz) while poses came at 50 Hz
        n0 = pg.evaluate("studio.live.count")
        time.sleep(1.0)
        rate_hz = pg.evaluate("studio.live.count") - n0
        assert 5 <= rate_hz <= 18, f"{rate_hz} live messages in 1 s (LIVE_HZ 15; fewer on a loaded machine)"
        print(f"\nlive: 60 poses published in {pub_s:.2f} s; page messages {rate_hz}/s")
        # pixels: every map cone is a filled disc of its colour at its position
        pg.get_by_test_id("live-fit").click()
        pg.evaluate("studio.render()")
        assert pg.evaluate("studio.drawn.liveMap") == len(CONES)
        box = pg.get_by_test_id("canvas").bounding_box()
        for x, y, tag in CONES:
            sx, sy = pg.evaluate("([x, y]) => studio.worldToScreen(x, y)", [x, y])
            assert 0 < sx < box["width"] and 0 < sy < box["height"]
            p = _pixel(pg, sx, sy)
            assert (_blue if tag == "blue" else _yellow)(p), f"{tag} cone at ({x}, {y}): pixel {p}"
        # the car: drawn in red at the last pose, the path red along y = 0
        cx, cy = pg.evaluate("([x, y]) => studio.worldToScreen(x, y)", [poses[-1][0], 0.0])
        car = _pixel(pg, cx, cy)
        assert car[0] > 150 and car[1] < 100 and car[2] < 100, car
        # a new status is shown as it comes: a re-localising node with a CAN fault
        faults = dt.StatusConstants.FAULT_CAN_DOWN | (1 << 13)
        publisher.cmd("status", fields={**STATUS, "backend_mode": 3, "faults": faults})
        pg.wait_for_function("document.querySelector('[data-testid=live-mode]').textContent === 'RELOCALISING'")
        faults = pg.eval_on_selector_all("[data-testid=live-faults] .fault", "els => els.map(e => e.textContent)")
        assert faults == ["bit 13", "CAN_DOWN"]
        # the ground-truth overlay from the track list
        pg.get_by_test_id("live-overlay").select_option("tracks/acceleration.csv")
        pg.wait_for_function("studio.live.overlay && studio.live.overlay.cones.length > 0", timeout=10000)
        pg.evaluate("studio.render()")
        assert pg.evaluate("studio.drawn.overlay") == pg.evaluate("studio.live.overlay.cones.length")
        assert not errors, errors
    finally:
        ctx.close()


def test_bad_samples_are_counted_not_fatal(browser, studio: Studio, publisher: Publisher) -> None:
    """Samples that deserialise but make no sense are rejected whole and counted; a sample with bytes past
    the type's end is read as the type; a truncated one never leaves the writer (Cyclone refuses it); the
    map shown stays the last good one and the server keeps serving."""
    feed = studio.feed
    feed.start()
    publisher.wait_matched(1)
    good_map = feed.map_version

    def until(what: str, cond) -> None:  # map, pose and status are keep-last 1: one bad sample at a time
        t0 = time.monotonic()
        while not cond():
            assert time.monotonic() - t0 < 10.0, f"{what}: {feed.rejected}, {feed.status}"
            time.sleep(0.01)

    def rejected(reason: str) -> int:
        return feed.rejected.get(reason, 0)

    too_many = [[0.1 * i, 5.0, "blue"] for i in range(12000)]
    for reason, send in (("map_capacity", lambda: publisher.cmd("map", cones=too_many)),
                         ("map_nonfinite", lambda: publisher.cmd("map", cones=CONES, nan=True)),
                         ("map_frame_id", lambda: publisher.cmd("map", cones=CONES, frame="odom")),
                         ("pose_nonfinite", lambda: publisher.cmd("pose_nan", stamp_us=9_000_000))):
        n = rejected(reason)
        send()
        until(reason, lambda reason=reason, n=n: rejected(reason) == n + 1)  # bound now: until() polls
    padded = publisher.cmd("status_padded", fields={**STATUS, "lap": 7})
    assert padded["rc"] == 0, padded
    until("padded status", lambda: feed.status is not None and feed.status["fields"]["lap"] == 7)
    truncated = publisher.cmd("status_truncated")
    assert truncated["rc"] < 0, truncated  # DDS_RETCODE_BAD_PARAMETER (-3): refused by the writer
    assert feed.map_version == good_map and len(feed.map) == len(CONES)  # the good map stays
    # the deserialisation failure path: a reader whose take raises counts the sample and goes on
    ok = dt.Status(header=dt.Header(frame_id="map"), mode=1, lap=9)

    class BadThenGood:
        def __init__(self) -> None:
            self.calls = 0

        def take(self, n: int) -> list[Any]:
            self.calls += 1
            if self.calls == 1:
                raise ValueError("buffer too short")
            return [ok] if self.calls == 2 else []

    m0 = feed.malformed["status"]
    feed._take("status", BadThenGood(), feed._on_status)
    assert feed.malformed["status"] == m0 + 1 and feed.status is not None and feed.status["fields"]["lap"] == 9
    assert "rt/slam/status: malformed sample: ValueError: buffer too short" in (feed.last_error or "")
    # the page shows the counts and is still live
    ctx, pg, errors = _open_live(browser, studio.url)
    try:
        pg.wait_for_function("document.querySelector('[data-testid=live-rx]').dataset.malformed === '1'", timeout=10000)
        rx = pg.get_by_test_id("live-rx")
        assert int(rx.get_attribute("data-rejected")) >= 4
        text = rx.text_content()
        assert "map_capacity 1" in text and "pose_nonfinite 1" in text and "buffer too short" in text
        assert pg.evaluate("studio.live.map.length") == len(CONES)
        assert not errors, errors
    finally:
        ctx.close()
    import urllib.request

    with urllib.request.urlopen(studio.url + "api/info", timeout=5) as r:
        assert r.status == 200 and json.loads(r.read())["live"]["domain"] == feed.domain_id


def test_shutdown_closes_the_participant(studio: Studio, publisher: Publisher) -> None:
    """The server's shutdown deletes the studio's participant: the node's writers lose their reader."""
    studio.feed.start()
    publisher.wait_matched(1)
    studio.stop()
    assert studio.feed.closed and not studio.feed._entities
    publisher.wait_matched(0, timeout_s=10.0)


@pytest.mark.vcan
def test_real_node_on_vcan(vcan, tmp_path: Path, build_dir: Path) -> None:  # noqa: F811 - the vcan0 fixture
    """The real coneslam-node live on vcan0 (no CAN traffic), DDS on loopback: the studio's feed matches its
    C writers (idlc -t types, matched by name) and shows its status: STARTING, CAN silent. Skipped on a
    kernel without CAN; scripts/vm-run.sh runs it in a VM (docs/studio.md)."""
    import os
    import signal

    from harness.node import node_binary

    domain = unique_domain_id("test_studio_live:node")
    cfg = tmp_path / "live.ini"
    cfg.write_text("[loop]\nrt_priority = 0\nmlock = false\n")
    log_path = tmp_path / "node.log"
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config_xml())
    with log_path.open("w") as log:
        proc = subprocess.Popen([str(node_binary(build_dir)), "--config", str(cfg), "--can", vcan.iface, "--domain",
                                 str(domain), "--dds-loopback", "--out", str(tmp_path / "out")],
                                stdout=log, stderr=subprocess.STDOUT, env=env)
    feed = LiveFeed(domain, loopback_config_xml())
    try:
        feed.start()
        assert feed.error is None, feed.error
        t0 = time.monotonic()
        while feed.status is None or feed.map_version == 0:
            assert proc.poll() is None, f"node exited {proc.returncode}: {log_path.read_text()}"
            assert time.monotonic() - t0 < 60.0, f"no status/map from the node in 60 s: {feed.snapshot({})}"
            time.sleep(0.05)
        st = feed.status
        print(f"\nnode seen after {time.monotonic() - t0:.1f} s: {st['mode_name']}/{st['backend_name']} "
              f"{st['fault_names']}; matched {feed.matched}")
        assert st["mode_name"] in ("STARTING", "MAPPING") and st["backend_name"] == "MAPPING"
        assert "CAN_SILENT" in st["fault_names"] and st["algorithm"] in ("fastslam2", "ekf")
        assert feed.map == [] and sum(feed.malformed.values()) == 0 and not feed.rejected
    finally:
        feed.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert proc.returncode == 0, log_path.read_text()
