"""``mwip app``: the live browser app (extra ``app``; docs/app.md)."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

from mwip.cli._common import CliError, scenario_protocol

__all__ = ["add_app"]


def add_app(sub) -> None:
    """Add ``mwip app`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "app", help="a live browser app: push the robot, drive it, tune it, watch it recover",
        description="Serve a local web page on which the simulation runs live. Binds to "
        "127.0.0.1 unless --host says otherwise.",
    )  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="TOML protocol file (default: the paper's, "
                   "without its pushes)")  # fmt: skip
    s.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0: any free)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1, this machine only)")  # fmt: skip
    s.add_argument("--no-browser", action="store_true", help="do not open a browser")
    s.add_argument("--controller", action="append", metavar="NAME",
                   help="the robot's controller (a catalogue name or module:attr); give two "
                   "for side by side (default dscndo)")  # fmt: skip
    s.add_argument("--export-dir", metavar="DIR", default="mwip-app-runs",
                   help="the only folder the page's exports are written to "
                   "(default ./mwip-app-runs)")  # fmt: skip
    s.set_defaults(func=_cmd_app)


def _cmd_app(args) -> int:
    from mwip._validate import whole_number
    from mwip.errors import ParameterError

    try:
        port = whole_number("app", "--port", args.port, minimum=0, maximum=65535)
    except ParameterError as exc:
        raise CliError(str(exc)) from None
    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError:
        raise CliError('mwip app needs the extra app: pip install "mwip[app]"') from None
    from mwip.app.server import AppConfig, serve
    from mwip.app.session import Session
    from mwip.control.catalog import ALL_CONTROLLERS

    names = args.controller or ["dscndo"]
    if len(names) > 2:
        raise CliError(f"--controller given {len(names)} times: at most 2 robots side by side")
    for name in names:
        if name not in ALL_CONTROLLERS and ":" not in name:
            raise CliError(f"--controller {name}: choose one of {', '.join(ALL_CONTROLLERS)} or "
                           "give module:attr")  # fmt: skip
    extra = tuple(n for n in names if n not in ALL_CONTROLLERS)
    protocol = scenario_protocol(args.scenario) if args.scenario else None

    def make_session() -> Session:
        return Session(protocol, controllers=names, extra_controllers=extra)

    try:
        # A bad scenario or controller fails here, in one line; one sample loads the
        # compiled loop (or compiles it once after an upgrade) before the first page.
        make_session().advance(1)
    except ParameterError as exc:
        raise CliError(str(exc)) from None
    export_dir = Path(args.export_dir).resolve()
    if export_dir.exists() and not export_dir.is_dir():
        raise CliError(f"--export-dir {args.export_dir}: is not a folder")
    _check_port(args.host, port)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: --host {args.host}: the app is reachable from other machines; anyone "
              "who can reach it can run simulations and write into the export folder",
              file=sys.stderr)  # fmt: skip

    def ready(url: str) -> None:
        print(f"mwip app at {url} (Ctrl-C stops it); exports go to {export_dir}", flush=True)
        if not args.no_browser:
            import webbrowser

            webbrowser.open(url)

    config = AppConfig(make_session=make_session, export_dir=export_dir, extra_controllers=extra)
    try:
        serve(config, host=args.host, port=port, on_ready=ready)
    except KeyboardInterrupt:
        pass
    return 0


def _check_port(host: str, port: int) -> None:
    """Refuse a port that cannot be bound, in one line (before the server starts)."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise CliError(
                f"--host {host} --port {port}: cannot listen there ({exc.strerror}); "
                "choose another --port (0: any free one)"
            ) from None
