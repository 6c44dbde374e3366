"""`adhesion api`: the API service (REST, SSE, WebSocket; OpenAPI at /docs) under uvicorn."""

from __future__ import annotations

import argparse

from services.api.app import create_app
from services.api.settings import TOKEN_ENV, ApiSettings
from services.bus.auth import key_from
from services.options import (
    DEFAULT_API_PORT,
    LOOPBACK,
    add_bus_key_option,
    add_bus_options,
    add_db_option,
    bus_endpoints,
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion api", description=__doc__)
    add_db_option(ap)
    add_bus_options(ap, optional=True)
    add_bus_key_option(ap)
    ap.add_argument("--host", default=LOOPBACK, help=f"bind address ({LOOPBACK} unless told otherwise)")
    ap.add_argument("--port", type=int, default=DEFAULT_API_PORT)
    ap.add_argument("--rerun-url", help="the Rerun web viewer's address, linked from the overview page")
    ap.add_argument("--token-file", help=f"file holding the bearer token for changes (else ${TOKEN_ENV})")
    ap.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a Host name (beside 127.0.0.1/localhost) the API answers to, when bound on a network",
    )
    ap.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="a page origin of another host (or null) whose live streams are served",
    )
    ap.add_argument("--access-log", action="store_true", help="log every request (uvicorn's access log)")
    ap.add_argument(
        "--log-level",
        default="info",
        choices=("debug", "info", "warning", "error"),
        help="uvicorn's (up: warning, so that its own lines announce the addresses)",
    )
    ap.add_argument("--max-streams", type=int, default=64, help="concurrent SSE/WebSocket streams at most")
    return ap


def main(argv: list[str] | None = None) -> int:
    import uvicorn

    ap = build_parser()
    args = ap.parse_args(argv)
    token = None
    if args.token_file:
        with open(args.token_file) as fh:
            token = fh.read().strip() or None
        if token is None:
            ap.error(f"--token-file {args.token_file}: the file is empty")
    try:
        bus_key = key_from(args.key_file, "api")
    except ValueError as exc:
        ap.error(str(exc))
    settings = ApiSettings(
        db=args.db,
        bus_key=bus_key,
        connect=bus_endpoints(args),
        host=args.host,
        port=args.port,
        token=token,
        zenoh_config=args.zenoh_config,
        rerun_url=args.rerun_url,
        allowed_hosts=args.allow_host,
        allowed_origins=args.allow_origin,
        max_streams=args.max_streams,
    )
    uvicorn.run(
        create_app(settings),
        host=args.host,
        port=args.port,
        timeout_graceful_shutdown=2,
        log_level=args.log_level,
        access_log=args.access_log,
        timeout_keep_alive=5,
        limit_concurrency=256,
        h11_max_incomplete_event_size=16 * 1024,
    )
    return 0
