"""The acquisition and estimator services over real Zenoh sessions on loopback: the closed loop
of thesis Figure 4-15 across the bus."""

import math
import threading
import time

import numpy as np
import pytest
import zenoh

from adhesion.params import load_rig
from adhesion.slip import SlipLoopSettings
from services import bus
from services.bus.auth import BusKey
from services.bus.sessions import Inbox, Outbox, free_port, open_router, reliable_publisher, session_config
from services.estimator import EstimatorService, EstimatorServiceConfig
from services.sources import SimSource, SimSourceConfig


@pytest.fixture()
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = open_router(endpoint)
    yield endpoint
    r.close()


KEY = BusKey(bytes(range(32)))  # the run's key, shared by the estimator and the source


def client(endpoint):
    return zenoh.open(session_config("client", connect=[endpoint]))


def test_closed_loop_over_the_bus(router):
    est_session, src_session, obs_session = client(router), client(router), client(router)
    received = {"estimate": [], "alarm": [], "command": []}

    def observe(sample):
        _, _, kind = bus.parse_key(str(sample.key_expr))
        if kind in received:
            received[kind].append(bus.decode_message(sample.payload.to_bytes(), kind))

    obs = obs_session.declare_subscriber("adhesion/**", observe)
    stop = threading.Event()
    service = EstimatorService(EstimatorServiceConfig(vehicle="train1", bus_key=KEY), est_session)
    worker = threading.Thread(target=service.run, args=(stop,), daemon=True)
    worker.start()
    assert service.ready.wait(180)  # a cold numba cache compiles first
    source = SimSource(
        SimSourceConfig(
            vehicle="train1",
            axle="axle1",
            scenario="ch5_water",
            overrides={"load": {"case": 3}, "duration": 2.0},
            speed=1.0,
            bus_key=KEY,
        ),  # real time: commands fresh when busy
        src_session,
    )
    t0 = time.monotonic()
    stats = source.run()
    assert time.monotonic() - t0 < 30

    def taken_in():
        w = service.workers.get(("train1", "axle1"))
        return w is not None and w.stats.batches >= stats.batches

    deadline = time.monotonic() + 30  # the estimator has taken every batch in: bounded, not a sleep
    while time.monotonic() < deadline and not (taken_in() and len(received["estimate"]) >= 195):
        time.sleep(0.05)
    # garbage on a samples key is counted and dropped, the service carries on. Sent once the
    # routes are known to have formed (estimates came through), since a client's put made before
    # it has heard of the estimator's subscription is filtered at the sender and never arrives.
    # unsigned, it is refused by its tag; signed with the run's key, by the codec
    obs_session.put("adhesion/train1/axle1/samples", b"not a batch")
    obs_session.put(
        "adhesion/train1/axle1/samples",
        b"not a batch",
        attachment=KEY.sign("adhesion/train1/axle1/samples", b"not a batch"),
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (service.malformed < 1 or service.unauthenticated < 1):
        time.sleep(0.05)
    stop.set()
    worker.join(timeout=10)
    assert not worker.is_alive()
    obs.undeclare()
    for s in (est_session, src_session, obs_session):
        s.close()

    w = service.workers[("train1", "axle1")]
    assert service.malformed == 1 and service.unauthenticated == 1
    assert stats.batches == 201 and w.stats.batches == 201
    assert w.tracker.lost == 0 and w.tracker.duplicates == 0
    # estimates at 100 Hz, no NaN on the wire, and right once the contact is excited
    est = received["estimate"]
    assert 190 <= len(est) <= 210
    late = [e for e in est if e["t"] > 1.0]
    assert all(e["mu0"] is not None and math.isfinite(e["mu0"]) for e in late)
    assert abs(np.median([e["mu0"] for e in late]) - 0.08) < 0.03
    # the low-adhesion alarm, and commands that came back and were applied
    assert any(a["event"] == "onset" and a["condition"] in ("low", "very_low") for a in received["alarm"])
    assert received["command"] and stats.commands > 0 and stats.limits_applied > 0
    assert all(c["issuer"] == "estimator" for c in received["command"])
    # on the water patch the estimator moved the slip loop's set point off its fallback
    setpoints = [c.get("creepage_setpoint") for c in received["command"]]
    assert any(
        sp is not None and 0.005 <= sp <= 0.05 and sp != SlipLoopSettings().fallback_creepage for sp in setpoints
    )


def run_source_under_commands(router, duration, send):
    """Run a simulated source (v/a1, 2x real time) while another client calls send(client, source)
    every 10 ms; the source's stats."""
    src_session, other = client(router), client(router)
    source = SimSource(
        SimSourceConfig(
            vehicle="v", axle="a1", scenario="ch5_base", overrides={"duration": duration}, speed=2.0, bus_key=KEY
        ),
        src_session,
    )
    stop = threading.Event()

    def keep_sending():
        while not stop.is_set():
            send(other, source)
            stop.wait(0.01)

    th = threading.Thread(target=keep_sending, daemon=True)
    th.start()
    stats = source.run()
    stop.set()
    th.join(timeout=5)
    for s in (src_session, other):
        s.close()
    return stats


def test_a_message_over_the_limit_is_dropped_on_arrival_and_the_next_one_delivered(router):
    """The largest batch the codec admits (every column of the wire format at its most rows)
    arrives; one byte over the sessions' MAX_MESSAGE_BYTES is dropped by zenoh before anything
    buffers it, and the stream goes on: the next message, put after it, is delivered."""
    from services.bus.sessions import MAX_MESSAGE_BYTES

    largest = bus.HEADER.size + 2 * len(bus.SAMPLE_COLUMNS) + 8 * bus.MAX_ROWS * len(bus.SAMPLE_COLUMNS)
    assert largest + 1024 < MAX_MESSAGE_BYTES  # with room for the tag in the attachment
    sub_session, pub_session = client(router), client(router)
    try:
        sub = sub_session.declare_subscriber("adhesion/test/axle1/samples", zenoh.handlers.FifoChannel(16))
        pub = reliable_publisher(pub_session, "adhesion/test/axle1/samples")
        sizes = []
        deadline = time.monotonic() + 20
        while not sizes and time.monotonic() < deadline:  # until the subscription is routed
            pub.put(b"hello")
            time.sleep(0.05)
            while (s := sub.try_recv()) is not None:
                sizes.append(len(s.payload.to_bytes()))
        assert sizes, "the subscription was never routed"
        for size in (largest, MAX_MESSAGE_BYTES + 1, 100):
            pub.put(bytes(size))
        got = []
        while 100 not in got and time.monotonic() < deadline + 30:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            got.append(len(s.payload.to_bytes()))
        assert [g for g in got if g != len(b"hello")] == [largest, 100]
    finally:
        pub_session.close()
        sub_session.close()


def test_commands_from_a_stranger_are_refused(router):
    def attack(rogue, source):
        rogue.put(
            "adhesion/v/a1/command",
            bus.encode_message("command", "v", "a1", 0, t=0.0, torque_limit=0.0, status="x", issuer="mallory"),
        )
        rogue.put("adhesion/v/a1/command", b"{broken")

    stats = run_source_under_commands(router, 0.5, attack)
    assert stats.commands == 0 and stats.commands_rejected > 10
    # no valid command ever came: the drive's slip loop held its fallback creepage within the
    # drive's own limit all along, never the forger's 0
    assert stats.last_limit == load_rig().motor.torque_limit
    assert stats.last_setpoint == SlipLoopSettings().fallback_creepage


def test_stale_commands_are_not_applied(router):
    """An estimator far behind sends limits computed from samples long gone: refused by their t."""

    def lagging_estimator(late, source):
        lag = max(0.0, source.commands.published_t - 0.5)  # half a second behind the rig
        payload = bus.encode_message(
            "command", "v", "a1", 0, t=lag, torque_limit=1.0, status="estimate", issuer="estimator"
        )  # signed: the estimator's own, only late
        late.put("adhesion/v/a1/command", payload, attachment=KEY.sign("adhesion/v/a1/command", payload))

    stats = run_source_under_commands(router, 2.0, lagging_estimator)
    # only while the rig had sent under 0.6 s of samples could a command be fresh enough
    assert stats.commands_stale > 50 and stats.commands < stats.commands_stale / 3
    # the last fresh one lapsed (command_timeout) to the slip loop's fallback: no stale limit,
    # and not "none"
    assert stats.last_limit == load_rig().motor.torque_limit and stats.lapses >= 1
    assert stats.last_setpoint == SlipLoopSettings().fallback_creepage


def test_a_recording_replayed_over_the_bus(router, tmp_path):
    from adhesion.recording import write_recording
    from adhesion.simulate import simulate
    from services.sources import ReplaySource

    sc = __import__("adhesion.scenario", fromlist=["load_scenario"]).load_scenario(
        "ch5_oil", {"load": {"case": 2}, "duration": 1.0, "sample_rate": 2000.0}
    )
    path = write_recording(tmp_path / "r.parquet", simulate(sc))
    est_session, src_session = client(router), client(router)
    stop = threading.Event()
    service = EstimatorService(EstimatorServiceConfig(vehicle="lab", control=False), est_session)
    worker = threading.Thread(target=service.run, args=(stop,), daemon=True)
    worker.start()
    assert service.ready.wait(180)  # a cold numba cache compiles first
    stats = ReplaySource(str(path), "lab", "axle3", src_session, speed=math.inf).run()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (
        ("lab", "axle3") not in service.workers or service.workers[("lab", "axle3")].stats.batches < stats.batches
    ):
        time.sleep(0.05)
    stop.set()
    worker.join(timeout=10)
    for s in (est_session, src_session):
        s.close()
    w = service.workers[("lab", "axle3")]
    assert w.stats.batches == stats.batches == 101 and w.tracker.lost == 0  # 2 kHz, 20 samples a batch
    assert abs(w.online.latest.mu0 - 0.04) < 0.02


def test_a_backlog_is_taken_in_one_filter_call_with_the_same_estimates(router):
    """An estimator that has fallen behind runs an axle's queued batches through one filter call
    (AxleWorker.handle_many): the same estimates, to the digit, and the same books (a gap and a
    duplicate inside the backlog counted as one by one), with fewer commands (one per call),
    the last the same."""
    from adhesion.scenario import load_scenario
    from adhesion.simulate import simulate
    from services.estimator.worker import AxleWorker

    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": 0.6})
    rec = simulate(sc)
    # what a simulator source publishes: encode_samples keeps the bus's columns of the recording
    batches = [
        bus.decode_samples(bus.encode_samples({c: np.asarray(rec[c])[a : a + 100] for c in rec.columns}, i))
        for i, a in enumerate(range(0, len(rec), 100))
    ]
    arrived = batches[:20] + batches[21:33] + [batches[32]] + batches[33:]  # 20 lost, 32 twice
    pub_session, obs_session = client(router), client(router)
    got: dict[str, list[dict]] = {"one": [], "many": []}
    commands: dict[str, list[dict]] = {"one": [], "many": []}

    probed = threading.Event()

    def observe(sample):
        if str(sample.key_expr).endswith("probe/estimate"):
            probed.set()
            return
        msg = bus.decode_message(sample.payload.to_bytes())
        (got if msg["kind"] == "estimate" else commands)[msg["axle"]].append(msg)

    subs = [obs_session.declare_subscriber(f"adhesion/lab/*/{kind}", observe) for kind in ("estimate", "command")]
    # the routes have formed once a probe on the same key expression comes through (a put made
    # before the publisher's session has heard of the subscription is dropped at the sender)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not probed.wait(0.05):
        pub_session.put("adhesion/lab/probe/estimate", b"{}")
    assert probed.is_set()
    cfg = EstimatorServiceConfig(vehicle="lab", bus_key=KEY)
    one = AxleWorker("lab", "one", sc.rig, cfg, pub_session)
    many = AxleWorker("lab", "many", sc.rig, cfg, pub_session)
    for b in arrived:
        one.handle(b)
    for k in range(0, len(arrived), 7):  # backlogs of 7 batches, 0.05 s of samples at most per call
        many.handle_many(arrived[k : k + 7])
    deadline = time.monotonic() + 30  # bounded: every estimate and every command arrives

    def all_in() -> bool:
        estimates = min(len(got["one"]), len(got["many"])) >= one.stats.estimates
        return estimates and all(len(commands[w.axle]) >= w.stats.commands for w in (one, many))

    while time.monotonic() < deadline and not all_in():
        time.sleep(0.05)
    for s in subs:
        s.undeclare()
    one.close()
    many.close()
    pub_session.close()
    obs_session.close()
    taken = len(batches) - 1  # all but the one lost
    assert len(got["one"]) == len(got["many"]) == one.stats.estimates == many.stats.estimates >= taken - 1
    for a, b in zip(got["one"], got["many"], strict=True):
        assert {k: v for k, v in a.items() if k not in ("axle", "seq", "torque_limit")} == {
            k: v for k, v in b.items() if k not in ("axle", "seq", "torque_limit")
        }
    for w in (one, many):
        assert (w.stats.batches, w.tracker.lost, w.tracker.duplicates) == (taken, 1, 1)
    # one command per call: a backlog of 7 runs as 5 batches (MERGE_SECONDS) and 2
    groups = math.ceil(len(arrived) / 7)
    assert len(commands["one"]) == taken and taken / 5 <= len(commands["many"]) <= 2 * groups
    last_one, last_many = commands["one"][-1], commands["many"][-1]
    assert (last_one["t"], last_one["status"]) == (last_many["t"], last_many["status"])
    # the controller smooths by time constants stepped at each call: a few % apart, not the same
    assert last_many["torque_limit"] == pytest.approx(last_one["torque_limit"], rel=0.03)


def test_an_outbox_holds_puts_until_flushed_and_keeps_their_order(router):
    """The estimator service's outbox: what its publishers put goes out at `flush`, all of it, in
    the order it was put (estimates and signed commands alike), and not before."""
    pub_session, sub_session = client(router), client(router)
    sub = sub_session.declare_subscriber("adhesion/**", zenoh.handlers.FifoChannel(1000))
    direct = pub_session.declare_publisher("adhesion/t/axle1/status")
    got = []

    def receive_until(done, timeout=30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not done():
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            att = s.attachment.to_bytes() if s.attachment is not None else None
            got.append((str(s.key_expr).rsplit("/", 1)[-1], s.payload.to_bytes(), att))
        return done()

    # the route must have formed first: a client's put before it knows the subscriber is dropped
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not got:
        direct.put(b"hello")
        receive_until(lambda: bool(got), timeout=0.2)
    assert got, "no route to the subscriber"
    receive_until(lambda: False, timeout=0.3)
    got.clear()

    outbox = Outbox(pub_session, hold=3600.0)
    estimates = outbox.declare_publisher("adhesion/t/axle1/estimate")
    commands = reliable_publisher(outbox, "adhesion/t/axle1/command", KEY)  # signed, held and flushed alike
    for n in range(25):
        estimates.put(b"e%d" % n)
        commands.put(b"c%d" % n)
    assert len(outbox) == 50 and not outbox.due()
    direct.put(b"marker")  # on the same link after them: had they gone, they would come first
    assert receive_until(lambda: any(p == b"marker" for _, p, _ in got))
    assert got == [("status", b"marker", None)], "held messages went out before the flush"
    got.clear()
    outbox.flush()
    assert len(outbox) == 0
    assert receive_until(lambda: len(got) >= 50)
    tag = lambda payload: KEY.sign("adhesion/t/axle1/command", payload)  # noqa: E731
    expected = [
        m for n in range(25) for m in (("estimate", b"e%d" % n, None), ("command", b"c%d" % n, tag(b"c%d" % n)))
    ]
    assert got == expected
    # due once the oldest held message has waited `hold`; undeclaring a publisher puts what is held
    quick = Outbox(pub_session, hold=0.0)
    assert not quick.due()
    last = quick.declare_publisher("adhesion/t/axle2/estimate")
    last.put(b"last")
    assert quick.due()
    got.clear()
    last.undeclare()
    assert receive_until(lambda: got == [("estimate", b"last", None)])
    for p in (estimates, commands, direct):
        p.undeclare()
    sub.undeclare()
    for s in (pub_session, sub_session):
        s.close()


def test_an_inbox_sleeps_until_a_sample_comes_and_keeps_each_queues_order(router):
    """The estimator service's inbox: the taker sleeps on empty queues (no polling) and a sample
    wakes it; what the waiter thread took comes before the rest of its queue, so over many
    sleeps and wakes every sample of two subscriptions is taken once, in the order sent."""
    pub_session, sub_session = client(router), client(router)
    subs = [
        sub_session.declare_subscriber(f"adhesion/t/axle{a}/samples", zenoh.handlers.FifoChannel(10_000))
        for a in (1, 2)
    ]
    pubs = [reliable_publisher(pub_session, f"adhesion/t/axle{a}/samples") for a in (1, 2)]
    inbox = Inbox(subs)
    got: dict[int, list[int]] = {0: [], 1: []}

    def take_all():
        for sample in inbox.take(64):
            axle, n = divmod(int(sample.payload.to_bytes()), 1_000_000)
            if n:  # 0: a probe of the route, however late it comes
                got[axle].append(n)

    # the route forms first: a put before the router knows the subscriber is dropped
    deadline = time.monotonic() + 30
    routed: set[int] = set()
    while time.monotonic() < deadline and len(routed) < 2:
        for axle in (0, 1):
            pubs[axle].put(b"%d" % (axle * 1_000_000))
        inbox.wait(0.2)
        routed |= {int(s.payload.to_bytes()) // 1_000_000 for s in inbox.take(64)}
    assert routed == {0, 1}, "no route to the subscribers"
    for n in range(1, 301):
        # bursts of two to ten samples, each into a taker that has gone to sleep on the queues
        for axle in (0, 1) if n % 3 else (1,):
            pubs[axle].put(b"%d" % (axle * 1_000_000 + n))
        if n % 5 == 0:
            started = time.monotonic()
            inbox.wait(120.0)
            assert time.monotonic() - started < 120.0, "a sample did not wake the inbox"
        take_all()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (len(got[0]) < 200 or len(got[1]) < 300):
        inbox.wait(0.5)
        take_all()
    assert got[0] == [n for n in range(1, 301) if n % 3]
    assert got[1] == list(range(1, 301))
    # closing lets the waiters go; undeclaring ends the one in recv
    inbox.wait(0.01)
    inbox.close()
    for sub in subs:
        sub.undeclare()
    for w in inbox._waiters:
        w.join(timeout=10)
    assert not any(w.is_alive() for w in inbox._waiters)
    for p in pubs:
        p.undeclare()
    for s in (pub_session, sub_session):
        s.close()


def test_idle_looks_stop_where_they_find_nothing_and_come_back_where_batches_come_in_bursts():
    """A lone axle: the looks after a pass never find a batch, and after the share of spells
    whose looks did falls below LOOK_WORTH only one spell in LOOK_PROBE looks. Axles in bursts
    again: the probes find batches, and within four probes every spell looks again."""
    import math

    from services.estimator.service import LOOK_DECAY, LOOK_PROBE, LOOK_WORTH, IdleLooks

    looks = IdleLooks()
    looked = []
    for spell in range(1, 101):
        if looks.begin():
            looked.append(spell)
            looks.found(False)
    # looking at spell i while (1 - LOOK_DECAY)^(i - 1) >= LOOK_WORTH
    last = 1 + math.floor(math.log(LOOK_WORTH) / math.log(1.0 - LOOK_DECAY))
    assert looked == list(range(1, last + 1)) + list(range(LOOK_PROBE * (last // LOOK_PROBE + 1), 101, LOOK_PROBE))
    for _ in range(4 * LOOK_PROBE):
        if looks.begin():
            looks.found(True)
    assert all(looks.begin() for _ in range(3 * LOOK_PROBE))


def test_a_flood_on_one_axle_is_shed_unread_and_the_others_are_served(router):
    """A key holder floods axle 'flood' while 'real' sends its batches: in a pass that did not
    empty the queue, the flood beyond its share (FAIR_SHARE times the busiest other axle's bytes)
    is shed before decoding, counted and evented; every batch of 'real' is estimated. A pass
    that emptied the queue sheds nothing, and a lone fast axle is never trimmed."""
    from adhesion.scenario import load_scenario
    from adhesion.simulate import simulate
    from services.estimator.service import FAIR_SHARE

    rec = simulate(load_scenario("ch5_water", {"load": {"case": 3}, "duration": 0.4}))
    cols = {c: np.asarray(rec[c]) for c in rec.columns if not c.startswith("true_")}
    payloads = [
        bus.encode_samples({c: v[a : a + 100] for c, v in cols.items()}, i)
        for i, a in enumerate(range(0, len(rec), 100))
    ]
    pub, est = client(router), client(router)
    sub = est.declare_subscriber("adhesion/lab/*/samples", zenoh.handlers.FifoChannel(100_000))
    pubs = {a: reliable_publisher(pub, f"adhesion/lab/{a}/samples", KEY) for a in ("real", "flood", "probe")}
    # the route has formed once a probe comes through
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and sub.try_recv() is None:
        pubs["probe"].put(payloads[0])
        time.sleep(0.02)
    while sub.try_recv() is not None:
        pass
    real = payloads[:10]
    flood = payloads * 8  # 320 batches: 32 times the real axle's bytes
    for k, p in enumerate(flood):
        pubs["flood"].put(p)
        if k % 32 == 0 and k // 32 < len(real):
            pubs["real"].put(real[k // 32])
    taken = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(taken) < len(flood) + len(real):
        s = sub.try_recv()
        if s is None:
            time.sleep(0.01)
        else:
            taken.append(s)
    assert len(taken) == len(flood) + len(real)
    service = EstimatorService(EstimatorServiceConfig(vehicle="lab", bus_key=KEY, control=False), est)
    service._pass(taken, drained=False)
    workers = service.workers
    assert workers[("lab", "real")].stats.batches == len(real)  # every real batch estimated
    flood_kept = workers[("lab", "flood")].stats.batches
    real_bytes = sum(map(len, real))
    assert flood_kept * len(payloads[0]) <= FAIR_SHARE * real_bytes + len(payloads[0])
    assert service.over_share == len(flood) - flood_kept > 0
    assert workers[("lab", "flood")].stats.shed == service.over_share
    # the queue emptied: nothing shed, however uneven; nor a lone axle's flood
    again = EstimatorService(EstimatorServiceConfig(vehicle="lab", bus_key=KEY, control=False), est)
    again._pass(taken, drained=True)
    lone = EstimatorService(EstimatorServiceConfig(vehicle="lab", bus_key=KEY, control=False), est)
    lone._pass([s for s in taken if "/flood/" in str(s.key_expr)], drained=False)
    assert again.over_share == lone.over_share == 0
    for svc in (service, again, lone):
        for w in svc.workers.values():
            w.close()
    sub.undeclare()
    pub.close()
    est.close()
