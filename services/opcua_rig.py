"""The rig path over OPC UA: `adhesion virtual-rig` (the simulator served like the rig's gateway)
and the OPC UA acquisition source (a client subscribing to the gateway's tags).

The gateway exposes one scalar variable a signal (stator current and voltage, motor speed,
encoder counts, the generator current through the Hall clamp) and a writable torque limit.
Each sample's values share one SourceTimestamp, the sample time (from 2000-01-01 UTC); the
source groups data changes by it into rows, publishes the rows as sample batches on the bus,
and writes the estimator's torque limits to the gateway. Node ids come from a mapping file:

    [nodes]
    i_alpha = "ns=2;s=Rig.i_alpha"
    ...
    generator_current = "ns=2;s=Rig.generator_current"   # A; becomes t_load with the rig's k_phi
    torque_limit = "ns=2;s=Rig.torque_limit"             # written by the source
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import logging
import math
import threading
import time

import numpy as np

from adhesion.params import ParameterError, read_toml
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.zsession import reliable_publisher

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


def stamp(t: float) -> dt.datetime:
    return EPOCH + dt.timedelta(microseconds=round(t * 1e6))


def unstamp(ts: dt.datetime) -> float:
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=dt.UTC)
    return (ts - EPOCH).total_seconds()


class VirtualRig:
    """The simulator behind an OPC UA server shaped like the rig's gateway."""

    def __init__(self, scenario_name: str, overrides: dict | None = None, port: int = 4840, speed: float = 1.0):
        self.scenario = load_scenario(scenario_name, overrides or {})
        self.sim = Simulator(self.scenario)
        self.port, self.speed = port, speed
        self.url = f"opc.tcp://127.0.0.1:{port}/adhesion/"
        self.tpa = self.scenario.rig.load.torque_per_amp
        self.ready = threading.Event()
        self.samples = 0
        self.limits_seen: list[float] = []

    async def serve(self, stop: threading.Event) -> None:
        from asyncua import Server, ua

        server = Server()
        await server.init()
        server.set_endpoint(self.url)
        server.set_server_name("adhesion virtual rig")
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
        await limit_node.set_writable()
        async with server:
            self.ready.set()
            start = time.monotonic()
            chunk = max(1, int(round(0.005 * self.scenario.sample_rate)))
            while not self.sim.done and not stop.is_set():
                limit = float(await limit_node.read_value())
                limit = math.inf if limit >= 1e9 else max(0.0, limit)
                self.limits_seen.append(limit)
                b = self.sim.step(chunk, torque_limit=limit)
                current = b["t_load"] / self.tpa  # what the Hall clamp reports [A]
                for k in range(len(b["t"])):
                    ts = stamp(float(b["t"][k]))
                    for name in FLOAT_SIGNALS:
                        v = current[k] if name == "generator_current" else b[name][k]
                        await server.write_attribute_value(
                            nodes[name].nodeid, ua.DataValue(ua.Variant(float(v), ua.VariantType.Double),
                                                             SourceTimestamp=ts))  # fmt: skip
                    for name in INT_SIGNALS:
                        await server.write_attribute_value(
                            nodes[name].nodeid, ua.DataValue(ua.Variant(int(b[name][k]), ua.VariantType.Int64),
                                                             SourceTimestamp=ts))  # fmt: skip
                self.samples += len(b["t"])
                wait = start + self.sim.t / self.speed - time.monotonic()
                await asyncio.sleep(max(0.0, wait))
            # the programme is over; the gateway stays up (with its last values) until stopped
            while not stop.is_set():
                await asyncio.sleep(0.05)

    def run(self, stop: threading.Event) -> None:
        asyncio.run(self.serve(stop))


class OpcUaSource:
    """An OPC UA client of the gateway, publishing sample batches and writing torque limits."""

    def __init__(self, url: str, mapping: dict[str, str], vehicle: str, axle: str, session, rig=None,
                 batch_rows: int = 10, accept_commands_from: str = "estimator"):  # fmt: skip
        from adhesion.params import load_rig

        self.url, self.mapping, self.vehicle, self.axle = url, mapping, vehicle, axle
        self.session = session
        self.tpa = (rig or load_rig()).load.torque_per_amp
        self.batch_rows = batch_rows
        self.accept_from = accept_commands_from
        self.rows: dict[float, dict] = {}
        self.batch: list[dict] = []
        self.seq = 0
        self.published = 0
        self.first_t = math.nan  # s, the first sample published (a gateway keeps no history)
        self.last_t = math.nan
        self.newest_t = -math.inf  # s, the newest sample time seen in any notification
        self.late = 0  # rows completed after a later row was already published: dropped
        self.commands = 0
        self.rejected = 0
        self._limit: float | None = None
        self._lock = threading.Lock()

    def _on_command(self, sample) -> None:
        try:
            msg = bus.decode_message(sample.payload.to_bytes(), "command")
            if msg["issuer"] != self.accept_from:
                raise bus.CodecError(f"command from {msg['issuer']!r}")
            with self._lock:
                self._limit = 1e9 if msg["torque_limit"] is None else float(msg["torque_limit"])
                self.commands += 1
        except bus.CodecError:
            self.rejected += 1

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
        if math.isnan(self.first_t):
            self.first_t = float(cols["t"][0])
        self.last_t = float(cols["t"][-1])

    async def run(self, stop: threading.Event, idle_timeout: float = 2.0) -> None:
        from asyncua import Client, ua

        pub = reliable_publisher(self.session, bus.key(self.vehicle, self.axle, "samples"))
        sub_cmd = self.session.declare_subscriber(bus.key(self.vehicle, self.axle, "command"), self._on_command)
        names = {self.mapping[s]: s for s in SIGNALS}
        last_data = [time.monotonic()]
        source = self

        class Handler:
            def datachange_notification(self, node, val, data):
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
            async with Client(self.url) as client:
                nodes = [client.get_node(self.mapping[s]) for s in SIGNALS]
                limit_node = client.get_node(self.mapping["torque_limit"])
                sub = await client.create_subscription(5, Handler())
                # report every write, also of an unchanged value (a count between pulses): a sample
                # is complete only when all its signals have arrived with its timestamp
                every_write = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
                await sub._subscribe(nodes, mfilter=every_write, queuesize=100_000, sampling_interval=0.0)
                while not stop.is_set() and time.monotonic() - last_data[0] < idle_timeout:
                    with self._lock:
                        limit, self._limit = self._limit, None
                    if limit is not None:
                        await limit_node.write_value(ua.DataValue(ua.Variant(limit, ua.VariantType.Double)))
                    self._flush(pub)
                    await asyncio.sleep(0.005)
                self._flush(pub, final=True)
        finally:
            sub_cmd.undeclare()
            pub.undeclare()


def main_virtual_rig(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="adhesion virtual-rig", description=__doc__)
    ap.add_argument("--scenario", default="ch5_water")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--port", type=int, default=4840)
    ap.add_argument("--rate", type=float, default=1000.0, help="samples per second on the gateway")
    ap.add_argument("--speed", type=float, default=1.0)
    args = ap.parse_args(argv)
    from adhesion.params import assignments_to_table

    over = {**assignments_to_table(args.set), "sample_rate": args.rate}
    rig = VirtualRig(args.scenario, over, args.port, args.speed)
    print(f"virtual rig         {rig.url}", flush=True)
    stop = threading.Event()
    try:
        rig.run(stop)
    except KeyboardInterrupt:
        stop.set()
    return 0
