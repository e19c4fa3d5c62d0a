"""The studio's server: a Starlette app on 127.0.0.1 (uvicorn), the page in static/, a JSON API and
one WebSocket for driving.

    python -m harness studio [--port N] [--no-browser] [--workdir DIR] [--domain N | --config FILE] [--dds-loopback]

API (JSON in and out; a bad request gets 400 with {"error": "..."}, never a crash):
    GET  /api/info                      workdir, the node binary (or why not), the repository's tracks
    POST /api/track/load   {path}       a track file (EUFS CSV or FSSIM YAML) -> track
    POST /api/track/parse  {name, text} an uploaded file's text (its name's suffix picks the format) -> track
    POST /api/track/save   {path, track} writes EUFS CSV (harness.track.save_eufs_csv) -> {path, csv}
    POST /api/validate     {track}      width, spacing, closed loop, start gate (harness.studio.validate)
    GET  /api/runs                      run directories under the workdir and their node outputs
    POST /api/slam         {run_dir, algorithm}  coneslam-node --replay (harness.node.run_replay) -> out_dir
    POST /api/view         {run_dir, out_dir}    map vs truth, errors, latency, tables (harness.studio.view)
    WS   /ws/drive         {"type": "start", track, seed} / {"type": "controls", throttle, brake, steer} /
                           {"type": "stop", record: bool}; the server sends "state" (pose, detections) at
                           STATE_HZ, "recorded" {run_dir} and "error" {message}
    WS   /ws/live          the node's /slam/map, /slam/pose, /slam/status over DDS (harness.studio.live): the
                           server sends "live" messages at LIVE_HZ (pose, new path points, the map and status
                           when they changed, counters); the DDS participant is made on the first connection
A track is {"name": str, "cones": [[x_m, y_m, tag], ...], "car_start": [x_m, y_m, yaw_rad]}.
"""

from __future__ import annotations

import argparse
import asyncio
import configparser
import contextlib
import json
import math
import socket
import tempfile
import time
import webbrowser
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from harness import node as node_module
from harness import record
from harness.evaluate import EvaluationError
from harness.record import RunError
from harness.studio.drive import Controls, DriveError, DriveSession
from harness.studio.live import DEFAULT_DOMAIN_ID, MAX_DOMAIN_ID, LiveFeed, domain_from_config
from harness.studio.validate import validate_track
from harness.studio.view import list_runs, view_data
from harness.track import CONE_TAGS, Track, TrackError, load_track, save_eufs_csv

STATIC_DIR = Path(__file__).resolve().parent / "static"
HOST = "127.0.0.1"
ALLOWED_HOSTS = ("127.0.0.1", "localhost")
STATE_HZ = 30.0  # pose + detections to the page; the physics steps at the simulator's 1 kHz underneath
LIVE_HZ = 15.0  # live map/pose/status to the page at most this often (the node's pose comes at 50 Hz)
MAX_CONES = 20000
MAX_BODY_BYTES = 8 * 1024 * 1024
ALGORITHMS = ("fastslam2", "ekf")


class BadRequest(ValueError):
    """A request the studio cannot serve; the message goes back to the page as it is."""


# --- tracks as JSON -------------------------------------------------------------------------------------


def _finite(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadRequest(f"{what}: expected a finite number, got {v!r}")
    return float(v)


def track_from_json(obj: Any) -> Track:
    if not isinstance(obj, dict):
        raise BadRequest("track: expected an object {name, cones, car_start}")
    name = obj.get("name", "studio")
    if not isinstance(name, str) or not name.strip():
        name = "studio"
    cones = obj.get("cones")
    if not isinstance(cones, list):
        raise BadRequest("track.cones: expected a list of [x_m, y_m, tag]")
    if len(cones) > MAX_CONES:
        raise BadRequest(f"track.cones: {len(cones)} cones, at most {MAX_CONES}")
    xy, tags = [], []
    for i, c in enumerate(cones):
        if not isinstance(c, (list, tuple)) or len(c) != 3:
            raise BadRequest(f"track.cones[{i}]: expected [x_m, y_m, tag], got {c!r}")
        if c[2] not in CONE_TAGS:
            raise BadRequest(f"track.cones[{i}]: unknown tag {c[2]!r} (expected one of {', '.join(CONE_TAGS)})")
        xy.append((_finite(c[0], f"track.cones[{i}].x"), _finite(c[1], f"track.cones[{i}].y")))
        tags.append(str(c[2]))
    start = obj.get("car_start", [0.0, 0.0, 0.0])
    if not isinstance(start, (list, tuple)) or len(start) != 3:
        raise BadRequest(f"track.car_start: expected [x_m, y_m, yaw_rad], got {start!r}")
    car_start = tuple(_finite(v, f"track.car_start[{k}]") for k, v in enumerate(start))
    return Track(name=name.strip(), cones_xy_m=np.asarray(xy, dtype=float).reshape(-1, 2), tags=tags,
                 car_start=car_start)  # type: ignore[arg-type]


def track_to_json(track: Track) -> dict[str, Any]:
    return {"name": track.name, "cones": [[float(x), float(y), t] for (x, y), t in zip(track.cones_xy_m, track.tags)],
            "car_start": [float(v) for v in track.car_start],
            "car_start_inferred": bool(track.meta.get("car_start_inferred", False))}


def load_track_file(path: Path) -> Track:
    """harness.record's loader (EUFS CSV, FSSIM YAML); an EUFS file without a car_start row gets one
    inferred by harness.track (between the first blue cone and its nearest yellow one) for the page."""
    if path.suffix.lower() == ".csv":
        return load_track(path, infer_missing_car_start=True)
    return record.load_track_file(path)


# --- the app --------------------------------------------------------------------------------------------


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


async def _body(request: Request) -> dict[str, Any]:
    # JSON only: a cross-site page can POST text/plain without a CORS preflight, never application/json
    if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
        raise BadRequest("expected Content-Type: application/json")
    raw = await request.body()
    if len(raw) > MAX_BODY_BYTES:
        raise BadRequest(f"request body of {len(raw)} bytes, at most {MAX_BODY_BYTES}")
    try:
        obj = json.loads(raw or b"{}")
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadRequest(f"request body is not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise BadRequest("request body: expected a JSON object")
    return obj


def _str(body: dict[str, Any], key: str) -> str:
    v = body.get(key)
    if not isinstance(v, str) or not v.strip():
        raise BadRequest(f"{key}: expected a non-empty string")
    return v.strip()


def create_app(workdir: str | Path | None = None, build_dir: str | Path | None = None,
               live_domain: int = DEFAULT_DOMAIN_ID, live_config_xml: str | None = None) -> Starlette:
    """The studio app; runs, saved tracks and node outputs go under `workdir` (default out/studio).

    The Live tab reads DDS domain `live_domain` with `live_config_xml` (None: CYCLONEDDS_URI or Cyclone's
    defaults; harness.dds_io.loopback_config_xml() for loopback only). app.state.live is the LiveFeed; it
    opens DDS on the first /ws/live connection and closes it at the server's shutdown."""
    work = Path(workdir) if workdir is not None else node_module.REPO_ROOT / "out" / "studio"
    work.mkdir(parents=True, exist_ok=True)
    live = LiveFeed(live_domain, live_config_xml)

    def resolve(p: str) -> Path:
        path = Path(p).expanduser()
        return path if path.is_absolute() else work / path

    def guarded(handler: Callable[[Request], Awaitable[Any]]) -> Callable[[Request], Awaitable[JSONResponse]]:
        async def wrapped(request: Request) -> JSONResponse:
            try:
                return JSONResponse(await handler(request))
            except (BadRequest, TrackError, RunError, EvaluationError, DriveError) as e:
                return _error(400, str(e))
            except FileNotFoundError as e:
                return _error(404, f"{e.filename or e}: no such file")
            except node_module.NodeError as e:
                return _error(500, str(e))
            except OSError as e:
                return _error(400, f"{getattr(e, 'filename', '') or ''}: {e.strerror or e}")
            except Exception as e:  # noqa: BLE001 - a bug of ours: said to the page, the server goes on
                return _error(500, f"{type(e).__name__}: {e}")
        return wrapped

    async def index(request: Request) -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html")

    async def info(request: Request) -> dict[str, Any]:
        tracks_dir = node_module.REPO_ROOT / "tracks"
        tracks = sorted(str(p.relative_to(node_module.REPO_ROOT)) for p in tracks_dir.rglob("*")
                        if p.suffix.lower() in (".csv", ".yaml", ".yml") and not p.name.endswith(".line.csv"))
        try:
            node_path, node_error = str(node_module.node_binary(build_dir)), None
        except node_module.NodeError as e:
            node_path, node_error = None, str(e)
        return {"workdir": str(work), "node": node_path, "node_error": node_error, "tracks": tracks,
                "repo": str(node_module.REPO_ROOT), "algorithms": list(ALGORITHMS),
                "live": {"domain": live.domain_id, "loopback": live.config_xml is not None, "hz": LIVE_HZ}}

    async def track_load(request: Request) -> dict[str, Any]:
        body = await _body(request)
        raw = Path(_str(body, "path")).expanduser()
        path = raw if raw.is_absolute() else (node_module.REPO_ROOT / raw if (node_module.REPO_ROOT / raw).exists()
                                              else work / raw)
        track = await run_in_threadpool(load_track_file, path)
        return {"track": track_to_json(track), "path": str(path)}

    async def track_parse(request: Request) -> dict[str, Any]:
        body = await _body(request)
        name = Path(_str(body, "name")).name
        text = body.get("text")
        if not isinstance(text, str):
            raise BadRequest("text: expected the file's text")
        suffix = Path(name).suffix.lower()
        if suffix not in (".csv", ".yaml", ".yml"):
            raise BadRequest(f"{name}: unknown track format {suffix!r} (expected .csv EUFS or .yaml FSSIM)")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_text(text)
            try:
                track = load_track_file(path)
            except (TrackError, ValueError) as e:
                raise BadRequest(str(e).replace(str(path), name)) from None
        return {"track": track_to_json(track)}

    async def track_save(request: Request) -> dict[str, Any]:
        body = await _body(request)
        path = resolve(_str(body, "path"))
        if path.suffix.lower() != ".csv":
            raise BadRequest(f"{path}: the studio saves EUFS CSV; give a .csv name")
        track = track_from_json(body.get("track"))
        path.parent.mkdir(parents=True, exist_ok=True)
        save_eufs_csv(track, path)
        return {"path": str(path), "csv": path.read_text()}

    async def validate(request: Request) -> dict[str, Any]:
        body = await _body(request)
        track = track_from_json(body.get("track"))
        return (await run_in_threadpool(validate_track, track)).to_dict()

    async def runs(request: Request) -> dict[str, Any]:
        return {"runs": await run_in_threadpool(list_runs, work)}

    async def slam(request: Request) -> dict[str, Any]:
        body = await _body(request)
        run_dir = resolve(_str(body, "run_dir"))
        algorithm = body.get("algorithm", "fastslam2")
        if algorithm not in ALGORITHMS:
            raise BadRequest(f"algorithm: expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
        if not (run_dir / "meta.json").exists():
            raise BadRequest(f"{run_dir}: not a run directory (no meta.json)")
        out_dir = run_dir / f"slam_{algorithm}"
        exe = node_module.node_binary(build_dir)
        t0 = time.perf_counter()
        result = await run_in_threadpool(lambda: node_module.run_replay(run_dir, out_dir, algorithm=algorithm,
                                                                        node=exe, check=False))
        if result.returncode != 0:
            raise node_module.NodeError(f"coneslam-node exited with {result.returncode}:\n{result.log}")
        return {"out_dir": str(out_dir), "log": result.log.strip(), "seconds": time.perf_counter() - t0}

    async def view(request: Request) -> dict[str, Any]:
        body = await _body(request)
        run_dir = resolve(_str(body, "run_dir"))
        out = body.get("out_dir")
        out_dir = resolve(out) if isinstance(out, str) and out.strip() else None
        return await run_in_threadpool(view_data, run_dir, out_dir)

    async def drive_ws(ws: WebSocket) -> None:
        origin = ws.headers.get("origin")
        if origin is not None and origin.split("://", 1)[-1] != ws.headers.get("host"):
            await ws.close(code=1008)  # another site's page: browsers do not stop cross-site sockets
            return
        await ws.accept()
        try:
            await DriveSocket(ws, work).serve()
        except WebSocketDisconnect:
            pass  # the page went away mid-drive: the drive ends unrecorded

    async def live_ws(ws: WebSocket) -> None:
        origin = ws.headers.get("origin")
        if origin is not None and origin.split("://", 1)[-1] != ws.headers.get("host"):
            await ws.close(code=1008)
            return
        await ws.accept()
        await run_in_threadpool(live.start)  # the first time: import cyclonedds, make the participant
        have: dict[str, int] = {}
        gone = asyncio.Event()

        async def reader() -> None:  # the page sends nothing we need; this notices it leaving
            try:
                while True:
                    await ws.receive_text()
            except (WebSocketDisconnect, RuntimeError):
                gone.set()

        task = asyncio.create_task(reader())
        try:
            while not gone.is_set():
                await ws.send_text(json.dumps(live.snapshot(have), allow_nan=False))
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(gone.wait(), timeout=1.0 / LIVE_HZ)
        except (WebSocketDisconnect, RuntimeError):
            pass  # the page went away between two messages
        finally:
            task.cancel()

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:  # Starlette's lifespan protocol
        yield
        await run_in_threadpool(live.close)

    routes = [
        Route("/", index),
        Route("/api/info", guarded(info)),
        Route("/api/track/load", guarded(track_load), methods=["POST"]),
        Route("/api/track/parse", guarded(track_parse), methods=["POST"]),
        Route("/api/track/save", guarded(track_save), methods=["POST"]),
        Route("/api/validate", guarded(validate), methods=["POST"]),
        Route("/api/runs", guarded(runs)),
        Route("/api/slam", guarded(slam), methods=["POST"]),
        Route("/api/view", guarded(view), methods=["POST"]),
        WebSocketRoute("/ws/drive", drive_ws),
        WebSocketRoute("/ws/live", live_ws),
        Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
    ]
    # DNS rebinding: a page of another site resolved to 127.0.0.1 still sends its own Host
    app = Starlette(routes=routes, lifespan=lifespan,
                    middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=list(ALLOWED_HOSTS))])
    app.state.live = live
    return app


class DriveSocket:
    """One page's drive: messages in (a reader task), the physics stepped against the wall clock."""

    def __init__(self, ws: WebSocket, workdir: Path) -> None:
        self.ws = ws
        self.workdir = workdir
        self.session: DriveSession | None = None
        self.closed_track = False
        self.inbox: asyncio.Queue[str | None] = asyncio.Queue()
        self.wall_start = 0.0
        self.compute_s = 0.0

    async def _reader(self) -> None:
        try:
            while True:
                await self.inbox.put(await self.ws.receive_text())
        except (WebSocketDisconnect, RuntimeError):
            await self.inbox.put(None)

    async def send(self, obj: dict[str, Any]) -> None:
        await self.ws.send_text(json.dumps(obj))

    async def serve(self) -> None:
        reader = asyncio.create_task(self._reader())
        period = 1.0 / STATE_HZ
        last = time.perf_counter()
        try:
            while True:
                try:
                    text = await asyncio.wait_for(self.inbox.get(), timeout=period)
                except asyncio.TimeoutError:
                    text = ""
                if text is None:
                    return
                if text:
                    await self.handle(text)
                now = time.perf_counter()
                if self.session is not None and not self.session.finished and now - last >= period * 0.9:
                    await self.tick(now - last)
                    last = now
                elif self.session is None:
                    last = now
        finally:
            reader.cancel()

    async def tick(self, wall_dt_s: float) -> None:
        assert self.session is not None
        t0 = time.perf_counter()
        frames = self.session.advance(wall_dt_s)
        self.compute_s += time.perf_counter() - t0
        msg = self.session.state_message()
        wall = time.perf_counter() - self.wall_start
        msg["wall_s"] = wall
        msg["rtf"] = self.session.sim_time_s / wall if wall > 0 else 1.0
        msg["compute_rtf"] = self.session.sim_time_s / self.compute_s if self.compute_s > 0 else None
        if frames:
            f = frames[-1]
            xy = self.session.frame_world_xy(f)
            msg["detections"] = [[round(float(x), 3), round(float(y), 3), t] for (x, y), t in zip(xy, f.tags)]
        await self.send(msg)

    async def handle(self, text: str) -> None:
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
                raise BadRequest('expected a JSON object with a "type"')
            kind = msg["type"]
            if kind == "start":
                track = track_from_json(msg.get("track"))
                seed = msg.get("seed", 0)
                if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 32:
                    raise BadRequest(f"seed: expected an integer in [0, 2^32), got {seed!r}")
                self.closed_track = bool(msg.get("closed", False))
                self.session = DriveSession(track, seed=seed)
                self.wall_start = time.perf_counter()
                self.compute_s = 0.0
                await self.send({"type": "started", "t0_us": self.session.t0_us,
                                 "range_max_m": self.session.perception.range_max_m,
                                 "fov_rad": self.session.perception.fov_rad})
            elif kind == "controls":
                if self.session is None:
                    raise BadRequest("controls before start")
                self.session.set_controls(Controls.from_message(msg))
            elif kind == "stop":
                if self.session is None:
                    raise BadRequest("stop before start")
                session, self.session = self.session, None
                if msg.get("record", True):
                    stamp = time.strftime("%Y%m%d-%H%M%S")
                    name = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in session.track.name)[:40]
                    out = self.workdir / "runs" / f"{name}-{stamp}"
                    k = 1
                    while out.exists():
                        k += 1
                        out = self.workdir / "runs" / f"{name}-{stamp}-{k}"
                    try:
                        run_dir = await run_in_threadpool(session.write, out, self.closed_track)
                    except DriveError:
                        if not session.finished:
                            self.session = session  # nothing driven yet: the drive goes on
                        raise
                    await self.send({"type": "recorded", "run_dir": str(run_dir), "frames": len(session.frames),
                                     "distance_m": session.distance_m, "sim_s": session.sim_time_s})
                else:
                    await self.send({"type": "stopped"})
            else:
                raise BadRequest(f"unknown message type {kind!r} (start, controls, stop)")
        except json.JSONDecodeError as e:
            await self.send({"type": "error", "message": f"not JSON: {e}"})
        except (BadRequest, DriveError, ValueError, OSError) as e:
            await self.send({"type": "error", "message": str(e)})
        except WebSocketDisconnect:
            raise
        except Exception as e:  # noqa: BLE001 - a bug of ours: said to the page, the socket stays up
            await self.send({"type": "error", "message": f"{type(e).__name__}: {e}"})


# --- CLI ------------------------------------------------------------------------------------------------


def free_socket(port: int) -> socket.socket:
    """A listening socket on 127.0.0.1 (port 0: a free one the OS picks)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((HOST, port))
    sock.listen(64)
    return sock


def main(argv: list[str] | None = None) -> int:
    import uvicorn

    ap = argparse.ArgumentParser(prog="python -m harness studio",
                                 description="Draw a track, drive it, replay it through coneslam-node, view runs.")
    ap.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    ap.add_argument("--no-browser", action="store_true", help="do not open a browser")
    ap.add_argument("--workdir", type=Path, default=None, help="where runs and tracks go (default out/studio)")
    dom = ap.add_mutually_exclusive_group()
    dom.add_argument("--domain", type=int, default=None,
                     help=f"DDS domain of the node for the Live tab (default {DEFAULT_DOMAIN_ID}, the node's default)")
    dom.add_argument("--config", type=Path, default=None,
                     help="take the domain from a node INI config ([dds] domain_id)")
    ap.add_argument("--dds-loopback", action="store_true",
                    help="keep DDS on the loopback interface (as coneslam-node --dds-loopback)")
    args = ap.parse_args(argv)
    domain = DEFAULT_DOMAIN_ID
    if args.domain is not None:
        if not 0 <= args.domain <= MAX_DOMAIN_ID:
            ap.error(f"--domain {args.domain}: expected an integer in [0, {MAX_DOMAIN_ID}]")
        domain = args.domain
    elif args.config is not None:
        try:
            domain = domain_from_config(args.config)
        except (OSError, ValueError, configparser.Error) as e:
            ap.error(f"--config: {e}")
    try:
        sock = free_socket(args.port)
    except OSError as e:
        print(f"studio: cannot listen on {HOST}:{args.port}: {e.strerror or e}")
        return 3
    url = f"http://{HOST}:{sock.getsockname()[1]}/"
    from harness.dds_io import loopback_config_xml

    app = create_app(args.workdir, live_domain=domain,
                     live_config_xml=loopback_config_xml() if args.dds_loopback else None)
    loopback = ", loopback" if args.dds_loopback else ""
    print(f"studio: serving {url}  (Live: DDS domain {domain}{loopback}; Ctrl-C to stop)",
          flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws="websockets-sansio"))
    try:
        server.run(sockets=[sock])  # on Ctrl-C uvicorn shuts down (the lifespan closes DDS), then re-raises it
    except KeyboardInterrupt:
        pass
    return 0
