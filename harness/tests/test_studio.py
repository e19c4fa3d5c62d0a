"""The studio in a real browser: Debian's chromium, headless, driven by Playwright as a user would.

The path follows docs/studio.md: draw a closed track by clicks, save it, load it back; drive it with the
arrow keys, record, "Run SLAM"; open the View of a run and check the map is drawn. A missing browser is
a failure, not a skip: CI installs it (scripts/setup.sh's chromium + chromium-driver).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np
import pytest

from harness.studio.server import create_app, free_socket
from harness.track import load_eufs_csv

if TYPE_CHECKING:
    from playwright.sync_api import Browser, BrowserContext, Page

REPO_ROOT = Path(__file__).resolve().parents[2]
FRAME_BUDGET_MS = 1000.0 / 60.0  # 60 fps


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory, build_dir: Path) -> Iterator[tuple[str, Path]]:
    import uvicorn

    work = tmp_path_factory.mktemp("studio")
    sock = free_socket(0)
    server = uvicorn.Server(uvicorn.Config(create_app(work, build_dir), log_level="warning", ws="websockets-sansio"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline, "the studio server did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{sock.getsockname()[1]}/", work
    server.should_exit = True
    thread.join(10)


def open_studio_page(browser: Browser, url: str) -> tuple[BrowserContext, Page, list[str]]:
    """The studio at ``url`` in a fresh 1280x800 context, loaded (body[data-ready]); JavaScript errors on the
    page collect into the returned list, which the caller asserts empty at the end."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url)
    pg.wait_for_selector("body[data-ready='1']", timeout=10000)
    return ctx, pg, errors


@pytest.fixture()
def page(browser, studio):
    url, _ = studio
    ctx, pg, errors = open_studio_page(browser, url)
    yield pg
    ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def _screen(pg, x_m: float, y_m: float) -> tuple[float, float]:
    """Page coordinates of a world point on the canvas."""
    box = pg.get_by_test_id("canvas").bounding_box()
    sx, sy = pg.evaluate("([x, y]) => studio.worldToScreen(x, y)", [x_m, y_m])
    return box["x"] + sx, box["y"] + sy


def _drag(pg, a: tuple[float, float], b: tuple[float, float]) -> None:
    pg.mouse.move(*_screen(pg, *a))
    pg.mouse.down()
    pg.mouse.move(*_screen(pg, *b), steps=4)
    pg.mouse.up()


def _draw_square_track(pg) -> None:
    """A 32 x 12 m inner (blue) and 40 x 20 m outer (yellow) rectangle, cones every 4 m, drawn with the
    boundary-line tool; a start gate of two big orange cones; the start pose on the bottom straight."""
    pg.evaluate("studio.fitTo([[-24, -14], [24, 14]])")
    pg.get_by_test_id("tool-line").click()
    pg.get_by_test_id("line-spacing").fill("4")
    for tag, (x0, y0, x1, y1) in (("blue", (-16, -6, 16, 6)), ("yellow", (-20, -10, 20, 10))):
        pg.get_by_test_id("line-tag").select_option(tag)
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        for a, b in zip(corners, corners[1:]):
            _drag(pg, a, b)
    pg.get_by_test_id("tool-big_orange").click()
    for y in (-5.4, -10.6):
        pg.mouse.click(*_screen(pg, -1.0, y))
    pg.get_by_test_id("tool-start").click()
    _drag(pg, (-2.0, -8.0), (1.0, -8.0))


def _wait_valid(pg) -> None:
    """The validation of the last edit says: a closed loop with a start gate."""
    pg.wait_for_function("document.querySelector('[data-testid=val-closed]')?.textContent === 'yes' && "
                         "document.querySelector('[data-testid=val-gate]')?.textContent === 'yes'", timeout=5000)


def test_draw_save_reload(page, studio) -> None:
    url, work = studio
    pg = page
    _draw_square_track(pg)
    _wait_valid(pg)
    n_cones = pg.evaluate("studio.track.cones.length")
    # "every 4 m" divides each side into round(length / 4) equal gaps: blue 32 m -> 8, 12 m -> 3 (22 cones
    # round the loop, corners once), yellow 40 m -> 10, 20 m -> 5 (30 cones); plus the 2 gate cones
    assert n_cones == 22 + 30 + 2
    assert pg.get_by_test_id("cone-count").text_content() == f"{n_cones} cones"
    pg.get_by_test_id("track-name").fill("square")
    pg.get_by_test_id("track-path").fill("tracks/square.csv")
    pg.get_by_test_id("save-track").click()
    pg.wait_for_function("document.querySelector('[data-testid=status]').textContent.startsWith('saved')")
    saved = work / "tracks" / "square.csv"
    track = load_eufs_csv(saved)
    assert len(track) == n_cones
    assert track.tags.count("blue") == 22 and track.tags.count("yellow") == 30 and track.tags.count("big_orange") == 2
    x, y, yaw = track.car_start
    assert (x, y) == pytest.approx((-2.0, -8.0), abs=0.15) and yaw == pytest.approx(0.0, abs=0.05)
    corners = np.array([[-16, -6], [16, -6], [16, 6], [-16, 6], [-20, -10], [20, -10], [20, 10], [-20, 10]], float)
    d = np.min(np.hypot(*(track.cones_xy_m[None] - corners[:, None]).transpose(2, 0, 1)), axis=1)
    assert np.all(d < 0.15), f"corner cones off by {d} m (a click lands within a pixel ≈ 0.04 m here)"
    pg.get_by_test_id("clear-track").click()
    assert pg.evaluate("studio.track.cones.length") == 0
    pg.get_by_test_id("load-track").click()
    pg.wait_for_function(f"studio.track.cones.length === {n_cones}")
    assert pg.get_by_test_id("track-name").input_value() == "square"


def test_drive_record_and_replay(page, studio) -> None:
    url, work = studio
    pg = page
    _draw_square_track(pg)
    _wait_valid(pg)
    pg.get_by_test_id("tab-drive").click()
    pg.get_by_test_id("drive-start").click()
    pg.wait_for_function("studio.drive.running === true", timeout=5000)
    pg.get_by_test_id("canvas").focus()
    pg.keyboard.down("ArrowUp")
    time.sleep(2.0)
    pg.keyboard.up("ArrowUp")
    pg.keyboard.down("ArrowLeft")
    time.sleep(0.5)
    pg.keyboard.up("ArrowLeft")
    pg.keyboard.down("s")
    time.sleep(0.5)
    pg.keyboard.up("s")
    state = pg.evaluate("studio.drive.state")
    assert state["distance_m"] > 5.0, state  # 2 s at 4 m/s² is 8 m
    assert 0.8 < state["rtf"] < 1.2, state
    assert state["y"] > -8.0 + 0.05, "steering left did not turn the car left"
    assert pg.evaluate("studio.drive.detections.length") > 0, "no detections drawn"
    pg.get_by_test_id("drive-stop").click()
    pg.wait_for_function("document.querySelector('[data-testid=run-dir]').value !== ''", timeout=15000)
    run = Path(pg.get_by_test_id("run-dir").input_value())
    for name in ("can.log", "cones.jsonl", "truth.csv", "meta.json", "track.csv"):
        assert (run / name).stat().st_size > 0, name
    pg.get_by_test_id("run-slam").click()
    pg.wait_for_selector("[data-testid=eval-table][data-state=done]", timeout=60000)
    out = run / "slam_fastslam2"
    assert (out / "map.csv").exists() and (out / "stats.json").exists()
    n_map = len((out / "map.csv").read_text().strip().splitlines()) - 1
    assert n_map > 0 and pg.evaluate("studio.drawn.map") == n_map
    assert "node's map" in pg.get_by_test_id("status").text_content()


@pytest.fixture(scope="module")
def replayed_run(studio, build_dir: Path) -> tuple[Path, Path]:
    from harness import record, sim
    from harness.node import node_binary, run_replay

    _, work = studio
    track = record.load_track_file(REPO_ROOT / "tracks" / "acceleration.csv")
    run = record.write_run(sim.simulate(track, sim.SimConfig(seed=2), np.random.default_rng(2)), work / "accel")
    run_replay(run, run / "fastslam2", node=node_binary(build_dir))
    return run, run / "fastslam2"


def _pixel(pg, px: float, py: float) -> list[int]:
    return pg.evaluate("""([x, y]) => { const c = document.querySelector('#canvas'), d = window.devicePixelRatio || 1;
        return Array.from(c.getContext('2d').getImageData(Math.round(x * d), Math.round(y * d), 1, 1).data); }""",
                       [px, py])


def test_view_renders_the_map(page, replayed_run) -> None:
    run, out = replayed_run
    pg = page
    pg.get_by_test_id("tab-view").click()
    pg.get_by_test_id("view-run-dir").fill(str(run))
    pg.get_by_test_id("view-out-dir").fill(str(out))
    pg.get_by_test_id("view-load").click()
    pg.wait_for_selector("[data-testid=eval-table][data-state=done]", timeout=30000)
    est = np.loadtxt(out / "map.csv", delimiter=",", skiprows=1, usecols=(2, 3), ndmin=2)
    assert pg.evaluate("studio.drawn.map") == len(est)
    assert pg.evaluate("studio.drawn.truth") == 48
    assert "In radius" in pg.get_by_test_id("table-summary").text_content()
    pg.evaluate("studio.render()")
    # pixel probe: the map's cones are drawn as coloured rings of 3.5 px or more around their positions
    box = pg.get_by_test_id("canvas").bounding_box()
    hits = 0
    for x, y in est[:10]:
        sx, sy = pg.evaluate("([x, y]) => studio.worldToScreen(x, y)", [float(x), float(y)])
        r_px = max(3.5, 0.15 * pg.evaluate("studio.view.scale"))
        ring = [_pixel(pg, sx + r_px * math.cos(a), sy + r_px * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 12)]
        hits += any(p[2] > 150 and p[0] < 120 or (p[0] > 200 and p[1] > 150 and p[2] < 90) for p in ring)
    assert hits >= 8, f"only {hits} of 10 map cones show a blue/yellow ring on the canvas"
    corner = _pixel(pg, 3, box["height"] - 30)
    assert corner[:3] in ([250, 250, 250], [227, 227, 227], [200, 200, 200]), corner  # background or grid
    # the time slider: the first snapshot has fewer cones than the final map
    n_snap = pg.evaluate("studio.viewData.timeline.length")
    assert n_snap > 2
    pg.get_by_test_id("timeline-slider").fill("0")
    pg.wait_for_function("studio.snapshot === 0")
    pg.evaluate("studio.render()")
    assert pg.evaluate("studio.drawn.map") == pg.evaluate("studio.viewData.timeline[0].cones.length") < len(est)
    assert "t = 0.0 s" in pg.get_by_test_id("timeline-label").text_content()


def test_frame_time_with_1000_cones(page) -> None:
    pg = page
    pg.get_by_test_id("repo-tracks").select_option("tracks/gen_1000.csv")
    pg.wait_for_function("studio.track.cones.length >= 1000", timeout=10000)
    n = pg.evaluate("studio.track.cones.length")
    result = pg.evaluate("studio.benchFrames(180)")
    print(f"\nstudio frame time, {n} cones on the canvas, headless chromium: render mean "
          f"{result['render_mean_ms']:.2f} ms, p95 {result['render_p95_ms']:.2f} ms; frame interval mean "
          f"{result['interval_mean_ms']:.2f} ms, p95 {result['interval_p95_ms']:.2f} ms")
    assert result["cones"] == n
    assert result["render_p95_ms"] < FRAME_BUDGET_MS, result
