"""Zenoh sessions for the services: embedded defaults on loopback, or a configuration file.

Multicast and gossip scouting are off: a service connects to the endpoints it is given (a
router on this machine by default), so nothing is discovered or exposed by accident.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


def free_port() -> int:
    """An ephemeral TCP port on 127.0.0.1 that was free a moment ago (for tests and `up`)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | Path | None = None,
) -> zenoh.Config:
    """A session's configuration: from a Zenoh JSON5 file if given, else from the arguments."""
    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode {mode!r}: expected client, peer or router")
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        if mode != "router" and not connect:
            connect = [DEFAULT_ENDPOINT]
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def open_router(endpoint: str = DEFAULT_ENDPOINT) -> zenoh.Session:
    """An in-process router listening on one endpoint (loopback by default)."""
    return zenoh.open(session_config("router", listen=[endpoint]))


def reliable_publisher(session: zenoh.Session, key: str):
    """A publisher that blocks under congestion rather than dropping (samples and commands)."""
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
    )
