"""The rig path end to end: the simulator behind a real OPC UA server (asyncua), the OPC UA
source as its client, the bus, the estimator service; against the simulator read directly."""

import math
import threading
import time

import numpy as np
import zenoh

from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate
from services.bus.sessions import free_port, open_router, session_config
from services.estimator import EstimatorService, EstimatorServiceConfig
from services.sources.opcua import OpcUaSource, default_mapping
from services.sources.virtual_rig import VirtualRig

OVER = {"load": {"case": 3}, "duration": 2.0, "sample_rate": 1000.0}
LOGIN = ("operator", "a password for the tests")  # the gateway's user who may write the limit
USERS = dict([LOGIN])


def test_opcua_path_gives_the_estimates_of_the_direct_simulator():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    est_session, src_session = (zenoh.open(session_config("client", connect=[endpoint])) for _ in range(2))
    stop = threading.Event()
    rig = VirtualRig("ch5_water", OVER, port=free_port(), speed=1.0, users=USERS)
    service = EstimatorService(EstimatorServiceConfig(vehicle="rig", control=False), est_session)
    source = OpcUaSource(rig.url, default_mapping(), "rig", "axle1", src_session, login=LOGIN)
    threads = [
        threading.Thread(target=service.run, args=(stop,), daemon=True),
        threading.Thread(target=rig.run, args=(stop,), daemon=True),
    ]
    # the rig runs its programme from the moment it is up: it starts once the estimator is
    # ready (its kernels loaded, or compiled on a cold cache), so the source sees it from the start
    threads[0].start()
    assert service.ready.wait(180)
    threads[1].start()
    assert rig.ready.wait(20)
    src = threading.Thread(target=source.run, args=(stop,), daemon=True)  # ends 2 s after the last data
    src.start()
    src.join(timeout=60)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and service.workers.get(("rig", "axle1")) is None:
        time.sleep(0.1)
    time.sleep(1.0)
    stop.set()
    for th in threads:
        th.join(timeout=10)
    for s in (est_session, src_session):
        s.close()
    router.close()
    assert rig.samples == 2001
    # from the first sample after the client subscribed (a gateway keeps no history: how soon
    # that is depends on the machine's load) to the end, every one reached the bus
    assert source.first_t < 1.0 and source.last_t == 2.0
    assert source.late == 0 and source.published == round((source.last_t - source.first_t) * 1000) + 1
    w = service.workers[("rig", "axle1")]
    assert w.stats.samples == source.published and w.tracker.lost == 0
    # the same samples read directly from the simulator, through the same estimator
    sc = load_scenario("ch5_water", OVER)
    rec = simulate(sc)
    first = int(np.searchsorted(rec.columns["t"], source.first_t - 1e-9))
    assert first == len(rec.columns["t"]) - source.published
    direct, _ = estimate_recording(rec.slice(first, len(rec.columns["t"])), sc.rig, EstimatorSettings())
    # what is published: the interval of mu0 (a replay's mu0 column is its middle), the force
    latest = w.online.latest
    for end in ("mu0_low", "mu0_high"):
        live, replayed = getattr(latest, end), float(direct[end][-1])
        assert (np.isnan(live) and np.isnan(replayed)) or abs(live - replayed) < 0.005, (end, live, replayed)
    assert abs(w.online.latest.creep_force - direct["creep_force"][-1]) < 0.5


def test_a_source_started_before_the_gateway_retries_and_a_looping_rig_runs_on_in_time():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    session = zenoh.open(session_config("client", connect=[endpoint]))
    stop = threading.Event()
    rig = VirtualRig(
        "ch5_water", {"duration": 0.5, "sample_rate": 1000.0}, port=free_port(), speed=1.0, repeat=True, users=USERS
    )
    source = OpcUaSource(rig.url, default_mapping(), "rig", "axle1", session, idle_timeout=20.0, login=LOGIN)
    src = threading.Thread(target=source.run, args=(stop,), daemon=True)
    src.start()  # nothing listens yet: the source retries, backing off, and says so in its books
    deadline = time.monotonic() + 20
    while source.refusals.counts["connect"] < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert source.refusals.counts["connect"] >= 2 and src.is_alive()
    gateway = threading.Thread(target=rig.run, args=(stop,), daemon=True)
    gateway.start()
    deadline = time.monotonic() + 60
    # a gateway keeps no history: from the first sample after the (late) subscription, over 1.2 s,
    # so across at least two restarts of the 0.5 s programme
    while not source.last_t > source.first_t + 1.2 and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    src.join(timeout=10)
    gateway.join(timeout=10)
    session.close()
    router.close()
    assert source.last_t > source.first_t + 1.2 and source.late == 0  # the times ran on across the loops
    assert source.published >= 0.9 * round((source.last_t - source.first_t) * 1000)  # nothing lost meanwhile


def _write_limit(url: str, value: float, login=None):
    """A client's write of the gateway's limit tag: None if taken, else the refusal's status name."""
    import asyncio

    from asyncua import Client, ua

    async def write():
        client = Client(url)
        if login is not None:
            client.set_user(login[0])
            client.set_password(login[1])
        try:
            async with client:
                node = client.get_node(default_mapping()["torque_limit"])
                await node.write_value(ua.DataValue(ua.Variant(value, ua.VariantType.Double)))
                return None, await node.read_value()
        except ua.UaStatusCodeError as exc:
            return type(exc).__name__, None

    return asyncio.run(write())


def _read_limit(url: str) -> float:
    import asyncio

    from asyncua import Client

    async def read():
        async with Client(url) as client:  # anonymous: a read is allowed
            return await client.get_node(default_mapping()["torque_limit"]).read_value()

    return asyncio.run(read())


FOREIGN = 0.123  # N m: a limit no source of this run writes


def test_the_limit_tag_is_written_by_the_source_alone():
    """An anonymous client may not write the limit of a gateway with users; a source refuses to
    run with a gateway where it may; a foreign write by a logged-in client is found, evented and
    written over at the next cycle."""
    from services.sources.opcua import GatewayInsecure

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    session = zenoh.open(session_config("client", connect=[endpoint]))
    events = []
    spy = session.declare_subscriber("adhesion/rig/axle1/event", lambda s: events.append(s.payload.to_bytes()))
    stop = threading.Event()
    open_rig = VirtualRig("ch5_water", {"duration": 30.0, "sample_rate": 1000.0}, port=free_port(), repeat=True)
    rig = VirtualRig("ch5_water", {"duration": 30.0, "sample_rate": 1000.0}, port=free_port(), repeat=True, users=USERS)
    gateways = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in (open_rig, rig)]
    for g in gateways:
        g.start()
    try:
        assert open_rig.ready.wait(20) and rig.ready.wait(20)
        careless = OpcUaSource(open_rig.url, default_mapping(), "rig", "axle9", session, idle_timeout=10.0)
        try:
            careless.run(threading.Event())
            raise AssertionError("a source ran with a gateway that anonymous clients may write")
        except GatewayInsecure as exc:
            assert "anonymous client may write the torque limit" in str(exc)
        assert _write_limit(rig.url, 1e9)[0] == "BadUserAccessDenied"  # anonymous: read only
        source = OpcUaSource(rig.url, default_mapping(), "rig", "axle1", session, idle_timeout=10.0, login=LOGIN)
        src = threading.Thread(target=source.run, args=(stop,), daemon=True)
        src.start()
        deadline = time.monotonic() + 30
        while source.published < 200 and time.monotonic() < deadline:  # the source is running
            time.sleep(0.02)
        assert source.published >= 200
        refused, _ = _write_limit(rig.url, FOREIGN, login=LOGIN)  # another client with the password
        assert refused is None
        while source.foreign_writes == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert source.foreign_writes >= 1
        # written over: the tag holds the source's limit again (no command path here: "no limit")
        while time.monotonic() < deadline and _read_limit(rig.url) != OpcUaSource.GATEWAY_NO_LIMIT:
            time.sleep(0.01)
        assert _read_limit(rig.url) == OpcUaSource.GATEWAY_NO_LIMIT
        assert rig.limits_seen[-1] == math.inf  # the drive holds the source's limit again
        while time.monotonic() < deadline and not any(b"foreign_limit_write" in e for e in events):
            time.sleep(0.02)
        assert any(b"foreign_limit_write" in e for e in events)
    finally:
        stop.set()
        for g in gateways:
            g.join(timeout=10)
        spy.undeclare()
        session.close()
        router.close()
