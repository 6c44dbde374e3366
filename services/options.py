"""The options the services share, declared once with their defaults written once.

>>> ap = argparse.ArgumentParser()
>>> add_bus_options(ap); add_db_option(ap)
>>> args = ap.parse_args([])
>>> open_session(args)      # a zenoh client session on the configured endpoints or file
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

import zenoh

from adhesion.tables import range_reason, spec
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
    "add_setting_options",
    "passed_on",
    "setting",
    "settings_given",
    "bus_endpoints",
    "open_session",
    "rerun_web_url",
]


def add_bus_options(ap: argparse.ArgumentParser, optional: bool = False) -> None:
    """--connect and --zenoh-config (and --no-bus where the bus is optional)."""
    g = ap.add_argument_group("bus")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint(s) to connect to, default {DEFAULT_ENDPOINT}",
    )
    g.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        help="a zenoh configuration file (TLS, user and password: docker/secure/client.json5)",
    )
    if optional:
        g.add_argument("--no-bus", action="store_true", help="run without the bus")


def add_bus_key_option(ap: argparse.ArgumentParser) -> None:
    """--key-file: the run's key that signs what a service publishes and checks what it takes in."""
    ap.add_argument(
        "--key-file",
        "--command-key-file",
        dest="key_file",
        metavar="FILE",
        default=None,
        help=f"the run's bus key (else ${KEY_ENV}): what this service publishes is signed with "
        "it, and what it takes in without its tag is refused; without one no command is "
        "applied; `adhesion up` makes one per run",
    )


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


def add_filter_rate_option(ap: argparse._ActionsContainer, default: float | None, help_text: str) -> None:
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


def setting(default: Any, help: str, *, unit: str = "", off: Any = None, flag: str = "", up: bool = False, **bounds):
    """A service setting, declared once: a dataclass field (:func:`adhesion.tables.spec`, its
    range in ``bounds``: gt, ge, lt, le) that is also a command-line option (:func:`add_setting_options`).

    help : what it sets; off : the value on the command line that stands for None (0 for "never");
    flag : for a bool, the option that sets the opposite of the default (``--no-parking``);
    up : ``adhesion up`` passes it on to its estimators (:func:`passed_on`).
    """
    f = spec(default, unit=unit, **bounds)
    return dataclasses.field(
        default=f.default, metadata={**f.metadata, "help": help, "off": off, "flag": flag, "up": up}
    )


def _settings(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


def _option(f: dataclasses.Field) -> str:
    return f.metadata["flag"] or "--" + f.name.replace("_", "-")


def _given(args: argparse.Namespace, f: dataclasses.Field) -> Any:
    """What the command line set for the setting ``f`` (argparse's name of its option)."""
    return getattr(args, _option(f)[2:].replace("-", "_"))


def _checked(f: dataclasses.Field):
    """The argparse type of a setting: a number in the field's range (or its ``off`` value)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"a number, got {text!r}") from None
        if value == f.metadata["off"]:
            return value
        reason = range_reason(value, f.metadata)
        if reason:
            raise argparse.ArgumentTypeError(reason)
        return value

    return parse


def add_setting_options(ap: argparse._ActionsContainer, cls, *, only_up: bool = False, unset: bool = False) -> None:
    """An option for each :func:`setting` of the dataclass ``cls`` (only those ``up`` passes on,
    with ``only_up``): ``--the-name``, checked against the field's range, its default the field's
    (None with ``unset``: a command that passes on only what it is given), its help the field's."""
    for f in _settings(cls):
        if only_up and not f.metadata["up"]:
            continue
        meta = f.metadata
        off = f"; {meta['off']:g}: never" if meta["off"] is not None else ""
        if isinstance(f.default, bool):  # a flag: the opposite of the default
            ap.add_argument(_option(f), action="store_true", default=None if unset else False, help=meta["help"])
            continue
        default = None if unset else (meta["off"] if f.default is None else f.default)
        shown = "" if unset else f" (default {default:g}{off})"
        ap.add_argument(
            _option(f),
            type=_checked(f),
            default=default,
            metavar=meta["unit"].upper() or "N",
            help=f"{meta['help']}{shown}",
        )


def settings_given(args: argparse.Namespace, cls) -> dict[str, Any]:
    """The values of ``cls``'s settings from options added by :func:`add_setting_options`: an
    ``off`` value as None, a bool's flag as the opposite of its default."""
    values: dict[str, Any] = {}
    for f in _settings(cls):
        value = _given(args, f)
        if isinstance(f.default, bool):
            values[f.name] = (not f.default) if value else f.default
        else:
            values[f.name] = None if value == f.metadata["off"] and f.metadata["off"] is not None else value
    return values


def passed_on(args: argparse.Namespace, cls) -> list[str]:
    """The options of ``cls``'s settings that ``up`` passes on and was given (not None), as arguments."""
    out: list[str] = []
    for f in _settings(cls):
        value = _given(args, f) if f.metadata["up"] else None
        if value is True:
            out.append(_option(f))
        elif value is not None and value is not False:
            out += [_option(f), f"{value:g}"]
    return out
