"""`adhesion virtual-rig`: the simulator behind an OPC UA server shaped like the rig's gateway
(a tool beside the sources, for rehearsing the OPC UA path without the rig).

Each sample's values share one SourceTimestamp, the sample time (from 2000-01-01 UTC); the
torque_limit tag is read before every few milliseconds of programme. With ``users`` (``--users
FILE``, lines ``user:password``) a client logs in to write it and an anonymous one may only
read, as a rig's gateway should be set up; without, anyone may write it (the OPC UA source
refuses to run with such a gateway unless told otherwise).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import threading
import time
from typing import Any, cast

from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services.options import DEFAULT_OPCUA_PORT
from services.sources.opcua import FLOAT_SIGNALS, INT_SIGNALS, NAMESPACE, read_login, stamp


class PasswordUsers:
    """asyncua's user manager for a gateway with users: the right password logs in with the role
    that may write (Admin), an anonymous client reads only (User), a wrong password is refused."""

    def __init__(self, users: dict[str, str]):
        self.users = dict(users)

    def get_user(self, iserver, username=None, password=None, certificate=None):
        import hmac

        from asyncua.crypto.permission_rules import User, UserRole

        if username is None:
            return User(role=UserRole.User)
        known = self.users.get(username)
        if known is not None and password is not None and hmac.compare_digest(known.encode(), password.encode()):
            return User(role=UserRole.Admin, name=username)
        return None


class VirtualRig:
    """The simulator behind an OPC UA server shaped like the rig's gateway."""

    def __init__(
        self,
        scenario_name: str,
        overrides: dict | None = None,
        port: int = DEFAULT_OPCUA_PORT,
        speed: float = 1.0,
        repeat: bool = False,
        users: dict[str, str] | None = None,
    ):
        self.scenario = load_scenario(scenario_name, overrides or {})
        self.sim = Simulator(self.scenario)
        self.port, self.speed, self.repeat = port, speed, repeat
        self.url = f"opc.tcp://127.0.0.1:{port}/adhesion/"
        self.tpa = self.scenario.rig.load.torque_per_amp
        self.ready = threading.Event()
        self.samples = 0
        self.limits_seen: list[float] = []
        self.limits_refused = 0
        self.users = users  # user -> password of the clients that may write the limit; None: anyone

    NO_LIMIT = 1e9  # N m: what a client writes for "no limit"

    def _checked_limit(self, value, previous: float) -> float:
        """The gateway's writable limit as the drive takes it: the "no limit" value is none, and a
        value that is not a number, negative or above the drive's own limit is refused (counted,
        the previous limit kept), as a drive would refuse it."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        if v >= self.NO_LIMIT:
            return math.inf
        if not 0.0 <= v <= self.scenario.rig.motor.torque_limit:
            self.limits_refused += 1
            return previous
        return v

    async def _nodes(self, server, ua):
        idx = await server.register_namespace(NAMESPACE)
        rig = await server.nodes.objects.add_object(idx, "Rig")
        nodes = {}
        for name in FLOAT_SIGNALS:
            nodes[name] = await rig.add_variable(ua.NodeId(f"Rig.{name}", idx), name, 0.0)
        for name in INT_SIGNALS:
            nodes[name] = await rig.add_variable(
                ua.NodeId(f"Rig.{name}", idx), name, ua.Variant(0, ua.VariantType.Int64)
            )
        limit_node = await rig.add_variable(ua.NodeId("Rig.torque_limit", idx), "torque_limit", 1e9)
        if self.users is None:  # with users, only a logged-in client (asyncua's Admin role) writes it
            await limit_node.set_writable()
        state = await rig.add_variable(ua.NodeId("Rig.state", idx), "state", "starting")
        return nodes, limit_node, state

    async def _write_samples(self, server, ua, nodes, b) -> None:
        current = b["t_load"] / self.tpa  # what the Hall clamp reports [A]
        for k in range(len(b["t"])):
            ts = stamp(float(b["t"][k]))
            for name in FLOAT_SIGNALS:
                v = current[k] if name == "generator_current" else b[name][k]
                await server.write_attribute_value(
                    nodes[name].nodeid, ua.DataValue(ua.Variant(float(v), ua.VariantType.Double), SourceTimestamp=ts)
                )
            for name in INT_SIGNALS:
                await server.write_attribute_value(
                    nodes[name].nodeid,
                    ua.DataValue(ua.Variant(int(b[name][k]), ua.VariantType.Int64), SourceTimestamp=ts),
                )

    async def serve(self, stop: threading.Event) -> None:
        """The gateway; with ``repeat`` the programme runs again and again, its times continuing
        (the simulated rig never jumps back to rest in time), the tag Rig.state saying which run."""
        from asyncua import Server, ua

        # PasswordUsers keeps asyncua's UserManager protocol (get_user) without importing asyncua early
        users = cast(Any, PasswordUsers(self.users)) if self.users is not None else None
        server = Server(user_manager=users)
        await server.init()
        server.set_endpoint(self.url)
        server.set_server_name("adhesion virtual rig")
        nodes, limit_node, state = await self._nodes(server, ua)
        async with server:
            self.ready.set()
            start = time.monotonic()
            chunk = max(1, int(round(0.005 * self.scenario.sample_rate)))
            limit, offset, run = math.inf, 0.0, 1
            await state.write_value(f"running {self.scenario.name}, run {run}")
            while not stop.is_set():
                if self.sim.done:
                    if not self.repeat:
                        break
                    offset, run = offset + self.sim.t, run + 1
                    self.sim = Simulator(self.scenario)
                    await state.write_value(f"running {self.scenario.name}, run {run}")
                limit = self._checked_limit(await limit_node.read_value(), limit)
                self.limits_seen.append(limit)
                b = self.sim.step(chunk, torque_limit=limit)
                b["t"] = b["t"] + offset
                await self._write_samples(server, ua, nodes, b)
                self.samples += len(b["t"])
                wait = start + (offset + self.sim.t) / self.speed - time.monotonic()
                await asyncio.sleep(max(0.0, wait))
            await state.write_value("finished: the last values stay until the gateway stops")
            while not stop.is_set():  # the gateway stays up, with its last values, until stopped
                await asyncio.sleep(0.05)

    def run(self, stop: threading.Event) -> None:
        asyncio.run(self.serve(stop))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion virtual-rig", description=__doc__)
    ap.add_argument("--scenario", default="ch5_water")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--port", type=int, default=DEFAULT_OPCUA_PORT)
    ap.add_argument("--rate", type=float, default=1000.0, help="samples per second on the gateway")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--once", action="store_true", help="run the programme once (default: again and again)")
    ap.add_argument(
        "--users", metavar="FILE", help="a file of one line user:password: the client that may write the limit"
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from adhesion.params import assignments_to_table

    over = {**assignments_to_table(args.set), "sample_rate": args.rate}
    users = dict([read_login(args.users)]) if args.users else None
    rig = VirtualRig(args.scenario, over, args.port, args.speed, repeat=not args.once, users=users)
    logging.basicConfig(level=logging.INFO)
    logging.getLogger("asyncua").setLevel(logging.WARNING)  # it logs every write at INFO
    print(f"virtual rig         {rig.url}", flush=True)
    stop = threading.Event()
    try:
        rig.run(stop)
    except KeyboardInterrupt:
        stop.set()
    return 0
