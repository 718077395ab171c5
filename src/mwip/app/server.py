"""The app's web server: the page, its WebSocket, the exported files (extra ``app``).

An ASGI application (Starlette, served by uvicorn). ``GET /`` is the page and
``/static/...`` its script and style, shipped inside the package (no network at run time);
``/pages`` says how many pages run; ``/ws`` is one page's live run: each WebSocket owns a
:class:`~mwip.app.session.Session` (tabs share nothing), advanced on the server's clock in
windows of samples, one window a frame, and streamed to the page; closing the page ends its
run. ``/files/NAME`` serves only the files this server exported, from its export folder.

A WebSocket from another origin than the page's is refused, so a web site open in the same
browser cannot drive the app.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from mwip.app.export import export_run
from mwip.app.session import SETTINGS, SPEEDS, Session, gain_keys
from mwip.errors import MwipError, ParameterError

__all__ = ["AppConfig", "create_app", "serve", "frame_message", "FRAME_RATE", "STATIC_FILES"]

#: Frames per second the server sends (the page draws at its display's rate).
FRAME_RATE = 60.0
#: The page's files, served from the package.
STATIC_FILES = {"app.js": "text/javascript", "app.css": "text/css"}
_FILE_NAME = re.compile(r"^[A-Za-z0-9._-]{1,120}$")


@dataclass
class AppConfig:
    """What every page of one server starts from.

    Parameters
    ----------
    make_session : callable
        ``make_session() -> Session``: a fresh run for a new page.
    export_dir : Path
        The only folder the app writes to.
    extra_controllers : tuple of str
        ``module:attr`` controllers the page may pick besides the catalogue.
    exported : dict of str to Path
        The files this server wrote, by name: all that ``/files/NAME`` serves.
    pages : int
        Pages whose run is live.
    lock : threading.Lock
        Held while exporting (one writer at a time names the files).
    """

    make_session: Callable[[], Session]
    export_dir: Path
    extra_controllers: tuple[str, ...] = ()
    exported: dict[str, Path] = field(default_factory=dict)
    pages: int = 0  # pages whose run is live
    lock: threading.Lock = field(default_factory=threading.Lock)


def _static(name: str) -> bytes:
    return resources.files("mwip.app").joinpath("static", name).read_bytes()


def _column(values) -> list:
    """Return a column as JSON numbers, NaN as null (JSON has no NaN)."""
    return [v if math.isfinite(v) else None for v in np.asarray(values, dtype=float).tolist()]


def frame_message(session: Session, windows: list[dict], stats: dict, events_sent: int) -> dict:
    """Return the frame the page draws: the robots' new samples, the clock, the new events.

    Parameters
    ----------
    session : Session
        The page's run.
    windows : list of dict
        The robots' windows just run (:meth:`mwip.app.live.LiveRun.advance`).
    stats : dict
        The loop's measured real-time factor and compute time.
    events_sent : int
        How many timeline events the page has already.

    Returns
    -------
    dict
        JSON-ready (NaN as null).
    """
    robots = []
    for robot, w in zip(session.robots, windows, strict=True):
        s = w["state"]
        run = robot.run
        robots.append({
            "label": run.label, "name": robot.name, "running": run.running,
            "message": "" if run.running else run.result().message,
            "t": _column(w["t"]), "theta": _column(s[:, 1]), "psi": _column(s[:, 0]),
            "alpha": _column(s[:, 2]), "x": _column(s[:, 6]), "y": _column(s[:, 7]),
            "u_r": _column(w["u"][:, 0]), "u_l": _column(w["u"][:, 1]),
            "v": _column(w["v"]), "v_d": _column(w["command"][:, 0]),
            "omega_d": _column(w["command"][:, 1]),
            "tau_hat": [_column(w["tau_hat"][:, i]) for i in range(3)],
            "tau_true": [_column(w["tau_true"][:, i]) for i in range(3)],
            "state": _column(run.state), "blocked": session.replay_blockers(robot)[:1],
        })  # fmt: skip
    return {
        "type": "frame", "time": session.time, "speed": session.speed,
        "paused": session.paused, "robots": robots, "ack": session.drive_seq,
        "events": session.events[events_sent:], "n_events": len(session.events),
        "torque_limit": session.settings["torque_limit_Nm"], "stats": stats,
    }  # fmt: skip


def _hello(session: Session) -> dict:
    p = session.protocol
    return {
        "type": "hello",
        "controllers": list(session.choices),
        "robots": [r.name for r in session.robots],
        "gain_keys": {n: list(gain_keys(n)) for n in session.choices},
        "gains": [r.gains.as_dict().get(r.name, {}) for r in session.robots],
        "settings": session.settings,
        "ranges": {
            k: {"label": v[0], "unit": v[1], "lo": lo, "hi": hi}
            for k, v in SETTINGS.items()
            for lo, hi in [session.setting_range(k)]
        },
        "speeds": list(SPEEDS),
        "sampling_period": p.sampling_period,
        "substep": p.substep,
        "params": {
            "r": session.case.plant.r,
            "l": session.case.plant.l,
            "b": session.case.plant.b,
            "slope": session.case.slope,
        },  # fmt: skip
    }


def _same_origin(headers) -> bool:
    origin = headers.get("origin")
    if origin is None:
        return True  # not a browser page (a script); the bind address limits who can reach it
    return urlsplit(origin).netloc == headers.get("host", "")


async def _run_page(ws, config: AppConfig, pool: ThreadPoolExecutor) -> None:
    """Run one page's session until the page goes away."""
    from starlette.websockets import WebSocketDisconnect

    loop = asyncio.get_running_loop()
    session: Session = await loop.run_in_executor(None, config.make_session)
    inbox: asyncio.Queue = asyncio.Queue()

    async def read() -> None:
        while True:
            text = await ws.receive_text()
            await inbox.put((time.perf_counter(), text))

    reader = asyncio.create_task(read())
    await ws.send_text(json.dumps(_hello(session)))
    period = 1.0 / FRAME_RATE
    last = time.perf_counter()
    budget = 0.0
    events_sent = 0
    sim_time = wall = 0.0
    stats: dict = {"rtf": None, "compute_ms": 0.0, "input_ms": None}
    waits: list[float] = []  # from a message's arrival to the window that uses it, s
    try:
        while not reader.done():
            tick = time.perf_counter()
            replies = []
            while not inbox.empty():
                received, text = inbox.get_nowait()
                waits.append(tick - received)
                replies.append(await _handle(session, text, config, loop))
            if any(r and r.get("type") == "hello" for r in replies):
                events_sent = 0
            dt = min(tick - last, 0.25)
            last = tick
            Ts = session.protocol.sampling_period
            if not session.paused:
                budget += dt * session.speed
            n = int(budget / Ts + 1e-9)
            budget -= n * Ts
            t0 = time.perf_counter()
            windows = await loop.run_in_executor(None, session.advance, n, pool)
            compute = time.perf_counter() - t0
            sim_time += n * Ts
            wall += compute
            if wall > 0.2:
                stats = {"rtf": sim_time / wall, "compute_ms": 1e3 * compute,
                         "input_ms": 1e3 * max(waits) if waits else stats["input_ms"]}  # fmt: skip
                sim_time = wall = 0.0
                waits = []
            for r in replies:
                if r is not None:
                    await ws.send_text(json.dumps(r))
            await ws.send_text(json.dumps(frame_message(session, windows, stats, events_sent)))
            events_sent = len(session.events)
            await asyncio.sleep(max(0.0, period - (time.perf_counter() - tick)))
        reader.result()
    except WebSocketDisconnect:
        pass  # the page closed: its run ends here
    except Exception:  # noqa: BLE001 - a page's failure ends that page only, and is logged
        if getattr(ws, "client_state", None) is not None and ws.client_state.name != "CONNECTED":
            return
        logging.getLogger("mwip.app").exception("the page's run stopped")
    finally:
        reader.cancel()


async def _handle(session: Session, text: str, config: AppConfig, loop) -> dict | None:
    """Apply one message; a bad one becomes an error reply, never a crash."""
    try:
        try:
            message = json.loads(text)
        except ValueError:
            raise ParameterError("message: not JSON") from None
        if isinstance(message, dict) and message.get("type") == "export":
            return await loop.run_in_executor(None, _export, session, message, config)
        reply = session.handle(message)
        if isinstance(message, dict) and message.get("type") in ("controllers", "restart"):
            return _hello(session)
        return reply
    except (MwipError, ValueError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else "error"
        return {"type": "error", "message": text, "settings": session.settings}


def _export(session: Session, message: dict, config: AppConfig) -> dict:
    with config.lock:
        written = export_run(session, message, config.export_dir)
        for path in written:
            config.exported[path.name] = path
    return {"type": "exported", "files": [{"name": p.name, "url": f"/files/{p.name}"}
                                          for p in written],
            "folder": str(config.export_dir)}  # fmt: skip


def create_app(config: AppConfig):
    """Build the ASGI application of ``config``.

    Parameters
    ----------
    config : AppConfig
        The pages' starting run and the export folder.

    Returns
    -------
    starlette.applications.Starlette
        The application (serve it with uvicorn: :func:`serve`).
    """
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
    from starlette.routing import Route, WebSocketRoute

    pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mwip-robot")

    async def index(request):
        return Response(_static("index.html"), media_type="text/html")

    async def static(request):
        name = request.path_params["name"]
        if name not in STATIC_FILES:
            return PlainTextResponse("not found", status_code=404)
        return Response(_static(name), media_type=STATIC_FILES[name])

    async def files(request):
        name = request.path_params["name"]
        path = config.exported.get(name) if _FILE_NAME.match(name) else None
        if path is None or not path.is_file():
            return PlainTextResponse("not found", status_code=404)
        return FileResponse(path, filename=name)

    async def socket(ws):
        if not _same_origin(ws.headers):
            await ws.close(code=1008)
            return
        await ws.accept()
        config.pages += 1
        try:
            await _run_page(ws, config, pool)
        finally:
            config.pages -= 1

    async def pages(request):
        return JSONResponse({"pages": config.pages})

    return Starlette(routes=[
        Route("/", index), Route("/static/{name}", static), Route("/files/{name}", files),
        Route("/pages", pages),
        WebSocketRoute("/ws", socket),
    ])  # fmt: skip


def serve(config: AppConfig, *, host: str = "127.0.0.1", port: int = 8765,
          on_ready=None) -> None:  # fmt: skip
    """Serve the app until interrupted.

    Parameters
    ----------
    config : AppConfig
        What the pages run.
    host : str
        Address to bind (default: this machine only).
    port : int
        TCP port; 0 picks a free one.
    on_ready : callable, optional
        ``on_ready(url)`` once the server listens.
    """
    import uvicorn

    server = uvicorn.Server(
        uvicorn.Config(create_app(config), host=host, port=port, log_level="warning")
    )

    async def main() -> None:
        task = asyncio.create_task(server.serve())
        while not server.started:
            if task.done():
                task.result()
                return
            await asyncio.sleep(0.02)
        sock = server.servers[0].sockets[0].getsockname()
        shown = host if ":" not in host else f"[{host}]"
        if on_ready is not None:
            on_ready(f"http://{shown}:{sock[1]}/")
        await task

    asyncio.run(main())
