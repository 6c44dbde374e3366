"""Sources: what publishes an axle's samples on the bus. One module per kind, each with
``NAME``, ``add_arguments``, ``selected`` and ``from_args`` (base.SourceKind); to add a source,
write its module and list it in SOURCE_KINDS (the first selected one wins; sim is the default).

  sim          the simulated rig, closed loop with the torque limits (sensor faults injectable)
  replay       a recording file (docs/recording.md)
  opcua        the rig's OPC UA gateway (or virtual_rig, the simulator served like it)
  vehicle      a simulated vehicle: its axles and its own sensors on the "car" axle, closed
               loop with each axle's torque limit (docs/VEHICLE.md)
"""

from __future__ import annotations

import argparse
import logging
import sys

from adhesion.params import ParameterError
from services.options import add_axle_options, add_bus_key_option, add_bus_options, open_session
from services.sources import opcua, replay, sim, vehicle
from services.sources.base import CommandGate, Source, SourceStats
from services.sources.opcua import GatewayInsecure, OpcUaSource
from services.sources.replay import ReplaySource
from services.sources.sim import SimSource, SimSourceConfig, parse_injection

SOURCE_KINDS = (opcua, replay, vehicle, sim)  # asked in turn; sim last: the default

__all__ = ["SOURCE_KINDS", "CommandGate", "OpcUaSource", "ReplaySource", "SimSource", "SimSourceConfig", "Source",
           "SourceStats", "main", "parse_injection"]  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="adhesion acquire", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_axle_options(ap)
    ap.add_argument("--speed", type=float, default=1.0, help="x real time (inf: as fast as possible)")
    ap.add_argument("--batch", type=float, default=0.01, help="seconds of samples per message")
    add_bus_options(ap)
    add_bus_key_option(ap)
    ap.add_argument(
        "--no-commands",
        action="store_true",
        help="no re-adhesion control in this run: every command refused, the drive on its own limit",
    )
    ap.add_argument("--stats-json", metavar="FILE", help="write the source's books as JSON at the end")
    for kind in SOURCE_KINDS:
        kind.add_arguments(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    kind = next(k for k in SOURCE_KINDS if k.selected(args))
    with open_session(args) as session:
        try:
            source = kind.from_args(args, session)
        except (ParameterError, ValueError) as exc:
            ap.error(str(exc))
        try:
            stats = source.run()
        except KeyboardInterrupt:
            return 0
        except GatewayInsecure as exc:  # refused to run: a clear line, not a traceback
            print(f"adhesion acquire: error: {exc}", file=sys.stderr)
            return 2
    print(stats)
    if args.stats_json:
        import dataclasses
        import json
        from pathlib import Path

        books = {k: v for k, v in dataclasses.asdict(stats).items() if k != "command_latency_ms"}
        books["command_latency_ms"] = stats.latency_percentiles()
        Path(args.stats_json).write_text(json.dumps(books, default=str) + "\n")
    return 0
