"""The OPC UA source: a client of the rig's gateway (or of `adhesion virtual-rig`, the simulator
served like it) subscribing to its tags.

The gateway exposes one scalar variable a signal (stator current and voltage, motor speed,
encoder counts, the generator current through the Hall clamp) and a writable torque limit.
Each sample's values share one SourceTimestamp, the sample time (from 2000-01-01 UTC); the
source groups data changes by it into rows, publishes the rows as sample batches on the bus,
and writes the estimator's torque limits to the gateway, every cycle (a foreign write to the
tag stands one cycle at most, and is evented). The source logs in with a user name and
password (``--opcua-login FILE``, one line ``user:password``) and refuses to run with a
gateway on which an anonymous client may write the limit tag (``--allow-anonymous-gateway``
overrides it, for a gateway on a closed network). Node ids come from a mapping file:

    [nodes]
    i_alpha = "ns=2;s=Rig.i_alpha"
    ...
    generator_current = "ns=2;s=Rig.generator_current"   # A; becomes t_load with the rig's k_phi
    torque_limit = "ns=2;s=Rig.torque_limit"             # written by the source
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import datetime as dt
import logging
import math
import threading
import time

import numpy as np
import zenoh

from adhesion.params import ParameterError, read_toml
from adhesion.readhesion import safe_torque_limit
from services import bus
from services.bus.auth import BusKey, key_from, read_private_file
from services.bus.events import EventPublisher
from services.bus.sessions import reliable_publisher
from services.refusals import Refusals
from services.sources.base import CommandGate, SourceStats

log = logging.getLogger("adhesion.opcua")
EPOCH = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)
FLOAT_SIGNALS = ("i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor", "generator_current")
INT_SIGNALS = ("roller_count", "wheel_count")
SIGNALS = FLOAT_SIGNALS + INT_SIGNALS
NAMESPACE = "urn:adhesion:virtual-rig"


def default_mapping(ns: int = 2) -> dict[str, str]:
    return {name: f"ns={ns};s=Rig.{name}" for name in (*SIGNALS, "torque_limit")}


def load_mapping(path) -> dict[str, str]:
    data = read_toml(path)
    nodes = data.get("nodes")
    if not isinstance(nodes, dict):
        raise ParameterError(f"{path}: [nodes]: missing table of signal = node id")
    missing = [s for s in (*SIGNALS, "torque_limit") if s not in nodes]
    if missing:
        raise ParameterError(f"{path}: [nodes] {missing[0]}: missing node id")
    unknown = sorted(set(nodes) - set(SIGNALS) - {"torque_limit"})
    if unknown:
        raise ParameterError(f"{path}: [nodes] {unknown[0]}: unknown signal (known: {', '.join(SIGNALS)})")
    return {k: str(v) for k, v in nodes.items()}


class GatewayInsecure(RuntimeError):
    """A gateway on which an anonymous client may write the torque limit."""


def read_login(path) -> tuple[str, str]:
    """(user, password) of a file holding one line ``user:password``, readable by its owner alone."""
    text = read_private_file(path, "login file", ParameterError)
    user, colon, password = text.partition(":")
    if not colon or not user or not password:
        raise ParameterError(f"login file {path}: expected one line user:password")
    return user, password


def stamp(t: float) -> dt.datetime:
    return EPOCH + dt.timedelta(microseconds=round(t * 1e6))


def unstamp(ts: dt.datetime) -> float:
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=dt.UTC)
    return (ts - EPOCH).total_seconds()


class OpcUaSource:
    """An OPC UA client of the gateway, publishing sample batches and writing torque limits."""

    GATEWAY_NO_LIMIT = 1e9  # N m: what the gateway's torque_limit tag holds for "no limit"

    def __init__(self, url: str, mapping: dict[str, str], vehicle: str, axle: str, session, rig=None,
                 batch_rows: int = 10, accept_commands_from: str = "estimator", idle_timeout: float = 2.0,
                 bus_key: BusKey | None = None, commanded: bool = True, login: tuple[str, str] | None = None,
                 allow_anonymous_gateway: bool = False):  # fmt: skip
        from adhesion.params import load_rig

        self.url, self.mapping, self.vehicle, self.axle = url, mapping, vehicle, axle
        self.session = session
        rig = rig or load_rig()
        self.tpa = rig.load.torque_per_amp
        self.batch_rows = batch_rows
        self.rows: dict[float, dict] = {}
        self.batch: list[dict] = []
        self.seq = 0
        self.published = 0
        self.first_t = math.nan  # s, the first sample published (a gateway keeps no history)
        self.last_t = math.nan
        self.newest_t = -math.inf  # s, the newest sample time seen in any notification
        self.late = 0  # rows completed after a later row was already published: dropped
        self.idle_timeout = idle_timeout  # s without data from the gateway after which the source ends
        self.stats = SourceStats()
        self.refusals = Refusals(log, "OPC UA gateway", period=30.0)
        # asyncua logs every publish at INFO (57 MB in 30 s): hours of running need its warnings only
        logging.getLogger("asyncua").setLevel(max(logging.WARNING, logging.getLogger("asyncua").level))
        self.commands = CommandGate(
            vehicle,
            axle,
            accept_commands_from,
            self.stats,
            bus_key,
            rig.motor.torque_limit,
            safe_torque_limit(rig),
            commanded=commanded,
        )
        self.bus_key = bus_key
        self.login, self.allow_anonymous_gateway = login, allow_anonymous_gateway
        self.foreign_writes = 0  # values of the limit tag this source did not write
        self._written: collections.deque = collections.deque(maxlen=16)  # limits it wrote lately
        self._events: EventPublisher | None = None
        self._seen_limit = False

    REORDER_WINDOW = 0.02  # s: a row is published once samples this much newer have been seen

    def _row_done(self, t: float, row: dict, pub) -> None:
        self.batch.append({"t": t, **row})
        if len(self.batch) >= 2 * self.batch_rows:
            self._flush(pub)

    def _flush(self, pub, final: bool = False) -> None:
        """Publish the complete rows in time order. Notifications of one sample can complete
        after those of a later one; rows wait a reorder window so time never runs backwards."""
        if not self.batch:
            return
        horizon = math.inf if final else self.newest_t - self.REORDER_WINDOW
        self.batch.sort(key=lambda r: r["t"])
        ready = [r for r in self.batch if r["t"] <= horizon]
        self.batch = [r for r in self.batch if r["t"] > horizon]
        rows = [r for r in ready if not r["t"] <= self.last_t]
        self.late += len(ready) - len(rows)
        if not rows:
            return
        cols = {"t": np.array([r["t"] for r in rows])}
        for name in FLOAT_SIGNALS[:-1]:
            cols[name] = np.array([r[name] for r in rows], float)
        cols["t_load"] = np.array([r["generator_current"] for r in rows], float) * self.tpa
        for name in INT_SIGNALS:
            cols[name] = np.array([r[name] for r in rows], np.int64)
        pub.put(bus.encode_samples(cols, self.seq))
        self.seq += 1
        self.published += len(rows)
        self.stats.batches += 1
        self.stats.samples += len(rows)
        self.commands.published_t = float(cols["t"][-1])
        if math.isnan(self.first_t):
            self.first_t = float(cols["t"][0])
        self.last_t = float(cols["t"][-1])

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        asyncio.run(self.serve(stop or threading.Event()))
        return self.stats

    async def _connect_and_run(self, handler, pub, stop: threading.Event, last_data: list[float]) -> None:
        """Connect (again and again, backing off from 0.5 to 8 s while the gateway is not there),
        then take its samples until stopped or idle for idle_timeout."""
        from asyncua import Client

        attempt = 0
        while not stop.is_set() and time.monotonic() - last_data[0] < self.idle_timeout:
            try:
                await self._refuse_anonymous_writers()
                client = Client(self.url)
                if self.login is not None:
                    client.set_user(self.login[0])
                    client.set_password(self.login[1])
                async with client:
                    attempt = 0
                    await self._take_samples(client, handler, pub, stop, last_data)
                return
            except (TimeoutError, OSError, ConnectionError) as exc:
                attempt += 1
                wait = min(8.0, 0.5 * 2 ** (attempt - 1))
                self.refusals("connect", f"{self.url}: {type(exc).__name__}: {exc}; trying again in {wait:g} s")
                deadline = time.monotonic() + wait
                while not stop.is_set() and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)

    async def _refuse_anonymous_writers(self) -> None:
        """GatewayInsecure if an anonymous client may write the limit tag (tried: the value it
        holds written back), unless allowed; connection errors pass through (tried again)."""
        from asyncua import Client, ua

        if self.allow_anonymous_gateway:
            return
        try:
            async with Client(self.url) as anonymous:
                node = anonymous.get_node(self.mapping["torque_limit"])
                value = await node.read_value()
                await node.write_value(ua.DataValue(ua.Variant(float(value), ua.VariantType.Double)))
        except ua.UaStatusCodeError:  # refused (BadUserAccessDenied, BadIdentityTokenRejected...): as it should be
            return
        raise GatewayInsecure(
            f"{self.url}: an anonymous client may write the torque limit "
            f"({self.mapping['torque_limit']}); give the gateway users and a read-only "
            "anonymous role, or run with --allow-anonymous-gateway on a closed network"
        )

    def _limit_changed(self, value) -> None:
        """A data change of the limit tag: evented when it is not a value this source wrote."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        first, self._seen_limit = not self._seen_limit, True
        if first or v in self._written:  # the first is what the tag held when this source came
            return
        self.foreign_writes += 1
        self.refusals("foreign write", f"the limit tag holds {value!r}, not this source's; written over")
        if self._events is not None and self.foreign_writes <= 20:
            self._events.put(
                self.commands.published_t,
                "foreign_limit_write",
                f"the gateway's limit tag held {v:.6g}, written by another client; written over",
            )

    async def _take_samples(self, client, handler, pub, stop: threading.Event, last_data: list[float]) -> None:
        from asyncua import ua

        nodes = [client.get_node(self.mapping[s]) for s in SIGNALS]
        limit_node = client.get_node(self.mapping["torque_limit"])
        sub = await client.create_subscription(5, handler)
        # report every write, also of an unchanged value (a count between pulses): a sample
        # is complete only when all its signals have arrived with its timestamp
        every_write = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
        await sub._subscribe(nodes, mfilter=every_write, queuesize=100_000, sampling_interval=0.0)
        await sub._subscribe([limit_node], mfilter=every_write, queuesize=1000, sampling_interval=0.0)
        last_data[0] = time.monotonic()
        while not stop.is_set() and time.monotonic() - last_data[0] < self.idle_timeout:
            # the limit in force, as on every source: fresh commands, lapsing without them; written
            # every cycle, so a foreign write to the tag (another client) stands one cycle at most
            limit = min(self.commands.limit(), self.GATEWAY_NO_LIMIT)
            self._written.append(float(limit))
            await limit_node.write_value(ua.DataValue(ua.Variant(limit, ua.VariantType.Double)))
            self._flush(pub)
            await asyncio.sleep(0.005)
        self._flush(pub, final=True)

    async def serve(self, stop: threading.Event) -> None:
        pub = reliable_publisher(self.session, bus.key(self.vehicle, self.axle, "samples"), self.bus_key)
        sub_cmd = self.session.declare_subscriber(self.commands.key_expr, self.commands.on_sample)
        events = self._events = EventPublisher(self.session, self.vehicle, self.axle, self.bus_key)
        self.commands.on_change = lambda event, detail: events.put(self.commands.published_t, event, detail)
        names = {self.mapping[s]: s for s in SIGNALS}
        limit_id = self.mapping["torque_limit"]
        last_data = [time.monotonic()]
        source = self

        class Handler:
            def status_change_notification(self, status):  # the gateway's subscription changed state
                source.refusals("subscription", f"status {status}")

            def datachange_notification(self, node, val, data):
                if node.nodeid.to_string() == limit_id:
                    source._limit_changed(val)
                    return
                ts = data.monitored_item.Value.SourceTimestamp
                if ts is None:
                    return
                t = unstamp(ts)
                if t > 1e8:  # the variable's initial value, stamped with the wall clock
                    return
                source.newest_t = max(source.newest_t, t)
                row = source.rows.setdefault(t, {})
                row[names[node.nodeid.to_string()]] = val
                last_data[0] = time.monotonic()
                if len(row) == len(SIGNALS):
                    del source.rows[t]
                    source._row_done(t, row, pub)

        try:
            await self._connect_and_run(Handler(), pub, stop, last_data)
        finally:
            sub_cmd.undeclare()
            pub.undeclare()
            events.undeclare()


NAME = "opcua"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--opcua", metavar="URL", help="read the rig's OPC UA gateway instead of simulating")
    ap.add_argument("--mapping", metavar="NODES.toml", help="node ids of the gateway's signals ([nodes] table)")
    ap.add_argument("--opcua-login", metavar="FILE", help="the gateway's user and password: one line user:password")
    ap.add_argument(
        "--allow-anonymous-gateway",
        action="store_true",
        help="run also where an anonymous client may write the limit tag (a closed network)",
    )


def selected(args: argparse.Namespace) -> bool:
    return bool(args.opcua)


def from_args(args: argparse.Namespace, session: zenoh.Session) -> OpcUaSource:
    mapping = load_mapping(args.mapping) if args.mapping else default_mapping()
    login = read_login(args.opcua_login) if args.opcua_login else None
    return OpcUaSource(args.opcua, mapping, args.vehicle, args.axle, session, idle_timeout=math.inf,
                       bus_key=key_from(args.key_file, "source"), commanded=not args.no_commands, login=login,
                       allow_anonymous_gateway=args.allow_anonymous_gateway)  # fmt: skip
