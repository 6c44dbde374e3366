"""The options the services share, declared once with their defaults written once.

>>> ap = argparse.ArgumentParser()
>>> add_bus_options(ap); add_db_option(ap)
>>> args = ap.parse_args([])
>>> open_session(args)      # a zenoh client session on the configured endpoints or file
"""

from __future__ import annotations

import argparse
import math

import zenoh

from services.bus.auth import KEY_ENV
from services.bus.sessions import DEFAULT_ENDPOINT, DEFAULT_PORT, session_config

DEFAULT_DB = "out/adhesion.sqlite"  # the API's store
DEFAULT_API_PORT = 8000
DEFAULT_RERUN_WEB_PORT = 9090  # the Rerun web viewer's page
DEFAULT_RERUN_GRPC_PORT = 9876  # the Rerun viewer's data (its proxy)
DEFAULT_OPCUA_PORT = 4840
LOOPBACK = "127.0.0.1"

__all__ = [
    "DEFAULT_API_PORT",
    "DEFAULT_DB",
    "DEFAULT_ENDPOINT",
    "DEFAULT_OPCUA_PORT",
    "DEFAULT_PORT",
    "DEFAULT_RERUN_GRPC_PORT",
    "DEFAULT_RERUN_WEB_PORT",
    "LOOPBACK",
    "add_axle_options",
    "add_bus_options",
    "add_bus_key_option",
    "add_db_option",
    "add_filter_rate_option",
    "bus_endpoints",
    "open_session",
    "rerun_web_url",
]


def add_bus_options(ap: argparse.ArgumentParser, optional: bool = False) -> None:
    """--connect and --zenoh-config (and --no-bus where the bus is optional)."""
    g = ap.add_argument_group("bus")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"zenoh endpoint(s) to connect to, default {DEFAULT_ENDPOINT}")  # fmt: skip
    g.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="a zenoh configuration file (TLS, user and password: docker/secure/client.json5)")  # fmt: skip
    if optional:
        g.add_argument("--no-bus", action="store_true", help="run without the bus")


def add_bus_key_option(ap: argparse.ArgumentParser) -> None:
    """--key-file: the run's key that signs what a service publishes and checks what it takes in."""
    ap.add_argument("--key-file", "--command-key-file", dest="key_file", metavar="FILE", default=None,
                    help=f"the run's bus key (else ${KEY_ENV}): what this service publishes is signed with "
                         "it, and what it takes in without its tag is refused; without one no command is "
                         "applied; `adhesion up` makes one per run")  # fmt: skip


DB_HELP = "the API's store: an SQLite file or a postgresql:// URL"


def add_db_option(ap: argparse.ArgumentParser, help_text: str = DB_HELP) -> None:
    ap.add_argument("--db", default=DEFAULT_DB, help=f"{help_text}, default {DEFAULT_DB}")


def bounded_number(lo: float, hi: float, what: str):
    """An argparse type: a number from lo to hi (NaN and text refused), else an error saying
    ``what`` it should be."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not lo <= value <= hi:  # NaN too
            raise argparse.ArgumentTypeError(f"{what}, got {text!r}")
        return value

    return parse


_filter_rate = bounded_number(0.0, 1.0e9, "0 (every sample) or a rate in Hz")


def add_filter_rate_option(ap: argparse.ArgumentParser, default: float | None, help_text: str) -> None:
    """--filter-rate HZ: the filter's steps a second at most (0: every sample), checked to be finite and
    not negative; EstimatorSettings.filter_rate is ``args.filter_rate or None``."""
    ap.add_argument("--filter-rate", type=_filter_rate, default=default, metavar="HZ", help=help_text)


def add_axle_options(ap: argparse.ArgumentParser, vehicle: str = "rig", axle: str | None = "axle1") -> None:
    ap.add_argument("--vehicle", default=vehicle, help=f"vehicle name on the bus, default {vehicle}")
    if axle is not None:
        ap.add_argument("--axle", default=axle, help=f"axle name on the bus, default {axle}")


def bus_endpoints(args: argparse.Namespace) -> list[str]:
    """The endpoints a service connects to: none with --no-bus, else --connect or the default."""
    if getattr(args, "no_bus", False):
        return []
    return list(args.connect or [DEFAULT_ENDPOINT])


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """A zenoh client session from the bus options."""
    return zenoh.open(session_config("client", connect=args.connect, config_file=args.zenoh_config))


def rerun_web_url(web_port: int = DEFAULT_RERUN_WEB_PORT, grpc_port: int = DEFAULT_RERUN_GRPC_PORT) -> str:
    """The Rerun web viewer's address with the viewer's data proxy, on loopback."""
    return f"http://{LOOPBACK}:{web_port}/?url=rerun%2Bhttp://{LOOPBACK}:{grpc_port}/proxy"
