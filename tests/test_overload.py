"""An estimator behind its sources: the lag measured without a shared clock, the stale batches
shed with an event and counted, a replay published as fast as it goes never shed."""

import itertools

import numpy as np
import pytest

from services.estimator.backlog import FRESH_SHARE, LagClock

BATCH = 0.01  # s of samples a batch


def _ends(first: int, count: int) -> list[float]:
    """Last sample times of batches first .. first + count - 1 of 10 ms (10 kHz)."""
    return [(k + 1) * BATCH - 1e-4 for k in range(first, first + count)]


def test_a_live_source_served_on_time_has_no_lag_whatever_the_transport_delay():
    clock = LagClock()
    delay = 0.003  # s from the sample to the estimator, constant
    for k in range(200):
        t_end = _ends(k, 1)[0]
        shed, lag = clock.stale([t_end], 100.0 + t_end + delay, max_lag=1.0, more_queued=False)
        clock.caught_up(100.0 + t_end + delay)
        assert shed == 0 and lag == pytest.approx(0.0, abs=1e-9)


def test_a_backlog_over_max_lag_is_shed_down_to_fresh_batches_the_newest_kept():
    clock = LagClock()
    for k in range(10):  # on time at first
        t_end = _ends(k, 1)[0]
        clock.stale([t_end], t_end + 0.002, 1.0, False)
        clock.caught_up(t_end + 0.002)
    # then 2 s of batches wait in the queue: taken at once, the oldest 2 s behind
    ends = _ends(10, 200)
    now = ends[-1] + 0.002
    shed, lag = clock.stale(ends, now, max_lag=1.0, more_queued=False)
    assert lag == pytest.approx(ends[-1] - ends[0], abs=1e-6)
    kept = ends[shed:]
    # every batch more than FRESH_SHARE of max_lag behind is shed; the rest are estimated
    assert now - 0.002 - kept[0] <= FRESH_SHARE * 1.0 + 1e-9
    assert now - 0.002 - ends[shed - 1] > FRESH_SHARE * 1.0
    assert len(kept) == round(FRESH_SHARE / BATCH) + 1


def test_a_backlog_within_max_lag_is_estimated_in_full():
    clock = LagClock()
    clock.stale(_ends(0, 1), _ends(0, 1)[0] + 0.002, 1.0, False)
    clock.caught_up(_ends(0, 1)[0] + 0.002)
    ends = _ends(1, 90)  # 0.9 s queued
    shed, lag = clock.stale(ends, ends[-1] + 0.002, max_lag=1.0, more_queued=True)
    assert shed == 0 and lag == pytest.approx(0.89, abs=1e-6)


def test_all_stale_batches_in_hand_are_shed_while_newer_ones_wait_and_the_newest_there_is_kept():
    clock = LagClock()
    clock.stale(_ends(0, 1), _ends(0, 1)[0], 1.0, False)
    clock.caught_up(_ends(0, 1)[0])
    now = 5.0  # 5 s behind: this pass holds 16 batches of 4.99 s ago, more are queued
    shed, _ = clock.stale(_ends(1, 16), now, 1.0, more_queued=True)
    assert shed == 16 and clock.shedding
    # the next pass: still stale (above FRESH_SHARE, though below max_lag): shed on down
    shed, _ = clock.stale(_ends(400, 16), now + 0.01, 1.0, more_queued=True)
    assert shed == 16
    # the queue emptied: its newest batch is estimated however late
    shed, _ = clock.stale(_ends(416, 3), now + 0.02, 1.0, more_queued=False)
    assert shed == 2 and not clock.shedding


def test_a_replay_published_faster_than_real_time_is_never_shed():
    clock = LagClock()
    wall, lags = 0.0, []
    for k in range(0, 3000, 100):  # 100 batches (1 s of samples) a pass, 0.05 s of wall time each
        shed, lag = clock.stale(_ends(k, 100), wall, max_lag=0.5, more_queued=True)
        assert shed == 0
        lags.append(lag)
        wall += 0.05
    # at most the wall time between two passes, never growing: the samples run ahead of the clock
    assert max(lags) <= 0.05 - BATCH + 1e-9


def test_a_source_that_paused_or_started_again_is_not_taken_as_a_backlog():
    clock = LagClock()
    for k in range(10):
        clock.stale(_ends(k, 1), _ends(k, 1)[0], 1.0, False)
        clock.caught_up(_ends(k, 1)[0])
    # the source paused for 3 s and goes on where its times left off: once the queue is found
    # empty its batches are as fresh as they come
    pause = 3.0
    t_end = _ends(10, 1)[0]
    clock.stale([t_end], t_end + pause, 1.0, False)
    clock.caught_up(t_end + pause)
    shed, lag = clock.stale(_ends(11, 2), _ends(12, 1)[0] + pause, 1.0, more_queued=False)
    assert shed == 0 and lag == pytest.approx(BATCH, abs=1e-9)  # the first of the two, a batch behind
    # a new run of the source from t = 0, 2 s queued with it: not judged against the old times
    shed, lag = clock.stale(_ends(0, 200), 200.0, 1.0, more_queued=True)
    assert shed == 0


def test_max_lag_zero_never_sheds():
    clock = LagClock()
    clock.stale(_ends(0, 1), 0.01, 0.0, False)
    clock.caught_up(0.01)
    shed, lag = clock.stale(_ends(1, 500), 100.0, max_lag=0.0, more_queued=True)
    assert shed == 0 and lag > 99.0


@pytest.mark.parametrize("pass_batches", [1, 3, 16])
def test_the_lag_of_a_steady_backlog_grows_with_the_time_behind(pass_batches):
    """An estimator at half the speed of its source: the lag it reports is the time it is behind."""
    clock = LagClock()
    clock.stale(_ends(0, 1), _ends(0, 1)[0], 10.0, False)
    clock.caught_up(_ends(0, 1)[0])
    lags, behind, k, wall = [], [], 1, _ends(0, 1)[0]
    for _ in range(100):
        ends = _ends(k, pass_batches)
        wall += 2 * BATCH * pass_batches  # half the speed: a batch takes two batches' time
        lags.append(clock.stale(ends, wall, 10.0, more_queued=True)[1])
        behind.append(wall - ends[0])
        k += pass_batches
    assert np.allclose(lags, behind, atol=1e-6)


def _serve_held_back(
    tmp_path,
    options: list[str],
    seconds: float,
    hold: tuple[float, float],
    stopped: float = 0.09,
    running: float = 0.01,
) -> tuple[dict, list]:
    """An estimator process serving four axles of ch5_water case 3 at 10 kHz, paced at real time,
    held back (_hold_back) over ``hold`` (s from the first batch); returns what it published
    (events, each axle's last status and its estimates' times) and the batches sent."""
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time

    import zenoh
    from conftest import wait_for

    from adhesion.scenario import load_scenario
    from adhesion.simulate import simulate
    from services import bus
    from services.bus.sessions import free_port, open_router, reliable_publisher, session_config

    axles = [f"axle{k}" for k in range(1, 5)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    ready = tmp_path / "ready"
    log = open(tmp_path / "estimator.log", "w")
    est = subprocess.Popen([sys.executable, "-m", "services", "estimate", "--connect", endpoint, "--no-control",
                            "--vehicle", "ovl", *options, "--ready-file", str(ready)],
                           stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    session = zenoh.open(session_config("client", connect=[endpoint]))
    lock = threading.Lock()
    got = {"event": [], "status": {}, "estimate": {a: [] for a in axles}}

    def on_message(sample):
        kind = str(sample.key_expr).rsplit("/", 1)[1]
        msg = bus.decode_message(sample.payload.to_bytes(), kind)
        with lock:
            if kind == "event":
                got["event"].append(msg)
            elif kind == "status":
                got["status"][msg["axle"]] = msg
            else:
                got["estimate"][msg["axle"]].append(msg["t"])

    subs = [
        session.declare_subscriber(f"adhesion/ovl/*/{kind}", on_message) for kind in ("event", "status", "estimate")
    ]
    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": seconds})
    rec = simulate(sc)
    n = round(BATCH * sc.sample_rate)
    batches = [{c: v[a : a + n] for c, v in rec.columns.items()} for a in range(0, len(rec.columns["t"]) - n + 1, n)]
    pubs = [reliable_publisher(session, bus.key("ovl", a, "samples")) for a in axles]
    try:
        wait_for("the estimator's kernels", ready.exists, timeout=300, hint=f"; see {tmp_path / 'estimator.log'}")
        start = time.monotonic()
        held = threading.Thread(
            target=_hold_back, args=(est.pid, start + hold[0], start + hold[1], stopped, running), daemon=True
        )
        held.start()
        for seq, b in enumerate(batches):  # paced at real time, as a rig's samples come
            payload = bus.encode_samples(b, seq)
            for pub in pubs:
                pub.put(payload)
            wait = start + float(b["t"][-1]) - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        held.join()
        wait_for(
            "every batch in the estimator's books",
            lambda: all(got["status"].get(a, {}).get("batches") == len(batches) for a in axles),
            timeout=60,
        )
    finally:
        os.kill(est.pid, signal.SIGCONT)
        est.terminate()
        est.wait(timeout=30)
        for s in subs:
            s.undeclare()
        session.close()
        router.close()
    return got, batches


def test_an_estimator_held_back_sheds_its_stale_batches_says_so_and_estimates_the_fresh_ones(tmp_path):
    """The estimator process held to a tenth of the time (SIGSTOP and SIGCONT) for 2.5 s while
    four axles' samples come at 10 kHz and real time: it falls behind, sheds what is older than
    max_lag with an event, counts it, and once let run estimates up to the last sample."""
    import re

    # every sample (no filter rate): four axles need about half a core, so a tenth is too little
    # the ladder off: shedding alone (a ladder whose estimates are down ends on a sample it did not publish)
    # and no parking: every axle sheds
    got, batches = _serve_held_back(
        tmp_path,
        ["--filter-rate", "0", "--max-lag", "0.5", "--min-estimate-rate", "0", "--no-parking"],
        5.0,
        (1.0, 3.5),
    )
    last_t = float(batches[-1]["t"][-1])
    for a in got["status"]:
        status = got["status"][a]
        assert status["lost"] == 0 and status["shed"] > 0, status
        events = [e for e in got["event"] if e["axle"] == a]
        kinds = [e["event"] for e in events]
        assert "overload_shed" in kinds and "overload_resumed" in kinds[kinds.index("overload_shed") :], kinds
        # no estimate of a shed sample; the last estimate is of the last sample
        spans = [
            tuple(map(float, re.search(r"from ([\d.]+) to ([\d.]+) s", e["detail"]).groups()))
            for e in events
            if e["event"] == "overload_resumed"
        ]
        t_est = np.array(got["estimate"][a])
        assert not any(((t_est > lo + 1e-6) & (t_est < hi - 1e-6)).any() for lo, hi in spans), spans
        assert sum(hi - lo for lo, hi in spans) > 0.5  # more than max_lag of samples shed
        assert t_est.max() == pytest.approx(last_t, abs=BATCH)
    assert len(got["status"]) == 4


def test_an_estimator_held_back_does_less_a_rung_at_a_time_sheds_nothing_and_steps_back_once_it_keeps_up(tmp_path):
    """Held to a quarter of the time for 2 s (stopped 0.15 s of every 0.2: passes 0.15 s behind,
    never the 3 s of max_lag it is given): each axle's estimates come at 25 Hz instead of 100,
    then its filter steps at 1 kHz instead of 2, each step an event; no batch is shed; once it
    keeps up, after CALM_FOR the filter is back at 2 kHz, and after another the estimates at
    100 Hz."""
    from services.estimator.backlog import CALM_FOR, SETTLE

    # max_lag beyond the hold's 2 s and no parking: on a slow or busy machine the bottom rung may
    # still fall behind while held back (shedding at the default 1 s, in two runs of three beside
    # a soak), and the ladder, not what comes after it, is what this checks
    got, batches = _serve_held_back(
        tmp_path, ["--no-parking", "--max-lag", "3"], 14.0, (1.0, 3.0), stopped=0.15, running=0.05
    )
    assert len(got["status"]) == 4
    for a, status in got["status"].items():
        assert status["lost"] == 0 and status["shed"] == 0, status
        assert (status["filter_rate"], status["estimate_rate"]) == (2000.0, 100.0), status
        events = [e for e in got["event"] if e["axle"] == a and e["event"].startswith("work_")]
        kinds = [e["event"] for e in events]
        assert kinds == ["work_lowered", "work_lowered", "work_restored", "work_restored"], kinds
        details = [e["detail"] for e in events]
        assert "estimates at 25 Hz, the filter at 2000 Hz (from estimates at 100 Hz" in details[0]
        assert "estimates at 25 Hz, the filter at 1000 Hz (from estimates at 25 Hz" in details[1]
        assert details[2].startswith("estimates at 25 Hz, the filter at 2000 Hz again")
        assert details[3].startswith("estimates at 100 Hz, the filter at 2000 Hz again")
        t = [e["t"] for e in events]
        # while held back; the events carry sample times, and the lag at the second may be up to a
        # stop (0.15 s) and a pass more than at the first: SETTLE of wall time is less of sample time
        assert 0.9 <= t[0] and t[1] - t[0] >= SETTLE - 0.3 and t[1] <= 3.0 + 0.3
        assert t[2] - 3.0 >= CALM_FOR - 0.3 and t[3] - t[2] >= CALM_FOR - 0.1  # the calm each waits for
        est = np.array(got["estimate"][a])
        low = (est > t[0] + 0.1) & (est < t[3] - 0.1)
        assert np.diff(est[low]).min() >= 1 / 25 - 1e-6  # 25 Hz while lowered ...
        assert np.diff(est[est > t[3] + 0.1]).max() <= 1 / 100 + 1e-6  # ... 100 Hz after


def test_an_estimator_held_back_at_its_least_work_parks_the_last_axles_and_serves_them_again_once_it_keeps_up(tmp_path):
    """Held to a twentieth of the time for 4 s at its least work (the filter at 1 kHz, estimates
    at 25 Hz): the estimator parks the axles it came to last, axle4 and then axle3, each with an
    event. A parked axle's batches are in its books (none lost) but it has no estimate while
    parked; once the estimator keeps up, they come back one a calm (axle3 first), and every axle
    is served at the end."""
    from services.estimator.backlog import CALM_FOR

    got, batches = _serve_held_back(
        tmp_path, ["--filter-rate", "1000", "--estimate-rate", "25"], 20.0, (1.0, 5.0), stopped=0.19, running=0.01
    )
    events = [e for e in got["event"] if e["event"] in ("axle_parked", "axle_admitted")]
    parked = {e["axle"]: e["t"] for e in events if e["event"] == "axle_parked"}
    admitted = {e["axle"]: e["t"] for e in events if e["event"] == "axle_admitted"}
    order = [e["axle"] for e in events if e["event"] == "axle_parked"]
    assert order[:1] == ["axle4"] and set(order) <= {"axle3", "axle4"} and len(order) == len(set(order)), events
    first = events[0]["detail"]
    assert first.startswith("serving 3 of 4 axles (") and "behind the source at the configured work" in first, first
    assert "its source holds the drive's safe limit" in first, first
    assert sorted(admitted) == sorted(parked), events  # every axle parked is served again ...
    assert sorted(admitted, key=admitted.get) == order[::-1]  # ... the last parked first
    for a, t_parked in parked.items():
        assert admitted[a] - t_parked >= CALM_FOR - 0.5, events  # after a calm
        t_est = np.array(got["estimate"][a])
        assert not ((t_est > t_parked + 0.05) & (t_est < admitted[a] - 0.05)).any()  # nothing while parked
        assert t_est.max() == pytest.approx(float(batches[-1]["t"][-1]), abs=0.05)  # and to the end
    for status in got["status"].values():
        assert status["lost"] == 0 and status["state"] == "estimating", status
    assert got["status"]["axle1"]["shed"] < got["status"]["axle4"]["shed"]


def test_the_work_ladder_steps_down_settles_and_steps_back_after_the_calm():
    from services.estimator.backlog import CALM_FOR, SETTLE, Rung, WorkLadder, work_rungs

    rungs = work_rungs(100.0, 2000.0, 25.0, 500.0)
    assert rungs == [Rung(100.0, 2000.0), Rung(25.0, 2000.0), Rung(25.0, 1000.0), Rung(25.0, 500.0)]
    ladder = WorkLadder(rungs, lower_lag=0.05)
    assert ladder.observe(0.0, 0.01) is None and ladder.rung == rungs[0]
    assert ladder.observe(1.0, 0.06) == rungs[1]
    assert ladder.observe(1.0 + 0.5 * SETTLE, 0.3) is None  # the queue has not told yet
    assert ladder.observe(1.0 + SETTLE, 0.3) == rungs[2]
    # between calm and lower_lag: neither, and the calm counts from the next calm pass
    assert ladder.observe(3.0, 0.03) is None
    assert ladder.observe(4.0, 0.01) is None
    assert ladder.observe(4.0 + CALM_FOR - 0.01, 0.0) is None
    assert ladder.observe(4.0 + CALM_FOR, 0.0) == rungs[1]  # one rung a calm
    assert ladder.observe(4.0 + 2 * CALM_FOR - 0.01, 0.0) is None
    assert ladder.observe(4.0 + 2 * CALM_FOR, 0.0) == rungs[0]
    assert ladder.observe(4.0 + 3 * CALM_FOR, 0.0) is None  # at the top
    assert ladder.observe(float("nan"), float("nan")) is None  # NaN lag: not calm, no step


def test_a_step_up_that_does_not_hold_makes_the_next_wait_twice_as_long():
    from services.estimator.backlog import CALM_FOR, WorkLadder, work_rungs

    ladder = WorkLadder(work_rungs(100.0, 2000.0, None, 1000.0))
    assert ladder.observe(0.0, 0.2).filter_rate == 1000.0
    assert ladder.observe(0.1, 0.0) is None
    assert ladder.observe(0.1 + CALM_FOR, 0.0).filter_rate == 2000.0
    t = 0.1 + CALM_FOR + 1.0
    assert ladder.observe(t, 0.2).filter_rate == 1000.0  # behind again at once
    assert ladder.observe(t + 0.1, 0.0) is None
    assert ladder.observe(t + 0.1 + CALM_FOR, 0.0) is None  # not after one calm ...
    assert ladder.observe(t + 0.1 + 2 * CALM_FOR, 0.0).filter_rate == 2000.0  # ... after two


def test_the_ladder_is_there_only_where_it_can_step_and_steps_before_max_lag():
    from adhesion.estimators import EstimatorSettings
    from services.estimator.backlog import Rung, work_rungs
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.service import build_parser, work_ladder

    def ladder(rate, floor, low_estimates=None, max_lag=1.0):
        return work_ladder(
            EstimatorServiceConfig(
                estimator=EstimatorSettings(filter_rate=rate),
                max_lag=max_lag,
                min_filter_rate=floor,
                min_estimate_rate=low_estimates,
            )
        )

    assert ladder(None, 1000.0) is None and ladder(2000.0, None) is None and ladder(2000.0, 2000.0) is None
    assert ladder(500.0, 1000.0) is None  # a floor above the rate: never stepped down
    assert ladder(2000.0, 1000.0).rungs == [Rung(100.0, 2000.0), Rung(100.0, 1000.0)]
    assert ladder(None, None, 25.0).rungs == [Rung(100.0, None), Rung(25.0, None)]  # every sample, fewer estimates
    assert ladder(2000.0, 1000.0).lower_lag == 0.05
    assert ladder(2000.0, 500.0, max_lag=0.1).lower_lag == pytest.approx(0.025)
    assert work_rungs(100.0, 2000.0, 100.0, 300.0) == [Rung(100.0, 2000.0), Rung(100.0, 1000.0), Rung(100.0, 500.0)]
    ap = build_parser()
    args = ap.parse_args([])
    assert args.min_filter_rate == EstimatorServiceConfig.min_filter_rate == 1000.0
    assert args.min_estimate_rate == EstimatorServiceConfig.min_estimate_rate == 25.0
    for option in ("--min-filter-rate", "--min-estimate-rate"):
        for bad in ("-5", "nan", "fast"):
            with pytest.raises(SystemExit):
                ap.parse_args([option, bad])


def test_the_step_down_lag_sets_the_latency_the_ladder_defends_and_its_calm_with_it():
    """--step-down-lag: the lag at a pass that takes the work down, and a calm of CALM_SHARE of it,
    so that a ladder set to defend 15 ms neither steps up at 10 ms behind nor ignores 16 ms."""
    from adhesion.estimators import EstimatorSettings
    from services.estimator.backlog import CALM_FOR, CALM_LAG, CALM_SHARE, LOWER_LAG
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.service import build_parser, work_ladder

    assert CALM_LAG == pytest.approx(0.02) and LOWER_LAG == EstimatorServiceConfig.step_down_lag == 0.05
    args = build_parser().parse_args(["--step-down-lag", "0.015"])
    cfg = EstimatorServiceConfig(estimator=EstimatorSettings(filter_rate=2000.0), step_down_lag=args.step_down_lag)
    ladder = work_ladder(cfg)
    assert ladder.lower_lag == 0.015
    assert ladder.observe(0.0, 0.014) is None  # within it: no step down ...
    assert ladder.observe(0.5, 0.016).estimate_rate == 25.0  # ... beyond it, one
    calm = CALM_SHARE * 0.015
    assert ladder.observe(1.0, 1.5 * calm) is None and ladder.observe(1.0 + 2 * CALM_FOR, 1.5 * calm) is None
    assert ladder.observe(20.0, calm) is None and ladder.observe(20.0 + CALM_FOR, calm).estimate_rate == 100.0
    # a quarter of max_lag still bounds it, the ladder going before the shedding
    assert work_ladder(
        EstimatorServiceConfig(estimator=EstimatorSettings(filter_rate=2000.0), max_lag=0.04, step_down_lag=0.05)
    ).lower_lag == pytest.approx(0.01)
    for bad in ("0", "-1", "nan", "soon"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["--step-down-lag", bad])


def _hold_back(pid: int, begin: float, end: float, stopped: float = 0.09, running: float = 0.01) -> None:
    """The process stopped for ``stopped`` s of every ``stopped + running`` from ``begin`` to ``end``
    (monotonic clock): by default a tenth of the time, as on a machine with too much to do."""
    import os
    import signal
    import time

    while time.monotonic() < begin:
        time.sleep(0.005)
    try:
        while time.monotonic() < end:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(stopped)
            os.kill(pid, signal.SIGCONT)
            time.sleep(running)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_max_lag_is_an_option_checked_by_name(capsys):
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.service import build_parser

    ap = build_parser()
    assert ap.parse_args([]).max_lag == EstimatorServiceConfig.max_lag == 1.0
    assert ap.parse_args(["--max-lag", "0"]).max_lag == 0.0  # never shed
    for bad in ("-1", "nan", "inf", "1e9", "late"):
        with pytest.raises(SystemExit):
            ap.parse_args(["--max-lag", bad])
        assert "--max-lag" in capsys.readouterr().err


def test_a_vehicle_worker_sheds_with_its_books_kept_and_starts_its_filters_afresh():
    """The car's batches (its four axles and its own sensors) shed as an axle's are: taken into
    the books, said at the start and at the end of the run, and the speed filter started again."""
    import time

    import zenoh

    from adhesion.vehicle_sim import VehicleSimulator, load_vehicle_scenario
    from services import bus
    from services.bus.sessions import session_config
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.vehicle import VehicleWorker

    scenario = load_vehicle_scenario("vehicle_autumn", {"duration": 1.0})
    sim = VehicleSimulator(scenario)
    n = round(BATCH * scenario.sample_rate)
    batches = [bus.decode_samples(bus.encode_samples(sim.step(n), seq)) for seq in range(60)]
    events = []
    with zenoh.open(session_config("peer")) as session:
        sub = session.declare_subscriber(
            "adhesion/train1/car/event", lambda s: events.append(bus.decode_message(s.payload.to_bytes(), "event"))
        )
        # told the route, as under `up`: its start is where a car's filter begins without GPS
        worker = VehicleWorker(
            "train1", EstimatorServiceConfig(vehicle="train1", control=False, vehicle_route="vehicle_autumn"), session
        )
        for b in batches[:20]:
            worker.handle(b)
        speed_filter = worker.speed
        worker.shed(batches[20:50], lag=1.7)
        for b in batches[50:]:
            worker.handle(b)
        placed = worker.speed.last["position"]  # where the car is after the run, by the filter afresh
        # a local subscriber of the same session: its events arrive on zenoh's thread
        deadline = time.monotonic() + 10
        while len(events) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        worker.close()
    assert worker.stats.shed == 30 and worker.stats.batches == 60 and worker.tracker.lost == 0
    assert worker.speed is not speed_filter  # started afresh on the first batch after the run
    # ... from where the car had run to meanwhile, not from the route's start (which placed what
    # it found next, a film on the map, hundreds of metres behind)
    truth = float(np.asarray(batches[-1].columns["true_position"])[-1])
    assert abs(placed - truth) < 2.0, (placed, truth)
    kinds = [e["event"] for e in events]
    assert kinds == ["overload_shed", "overload_resumed"], kinds
    assert "1.70 s behind" in events[0]["detail"]
    t_first, t_last = float(batches[20].columns["t"][0]), float(batches[49].columns["t"][-1])
    assert f"30 batches shed, samples from {t_first:.3f} to {t_last:.3f} s" in events[1]["detail"]


def _pass_at(capacity: float, shed: int = 0):
    """A pass of 10 ms of wall time at the speed that serves ``capacity`` axles in real time."""
    from services.estimator.backlog import Pass

    return Pass(taken=10, shed=shed, busy=0.01, estimated=0.01 * capacity * (10 - shed) / 10)


def test_axles_are_parked_only_at_the_least_work_behind_and_not_catching_up():
    """Admission: over PARK_LAG at every pass for PARK_AFTER, at the ladder's bottom, gaining less
    than PARK_GAIN s a second: PARK_HEADROOM of the axles its speed serves are kept (at least
    PARK_KEEP of them); a backlog that shrinks fast enough, a spike, a higher rung, or a speed that serves
    them all parks nothing."""
    from services.estimator.backlog import PARK_AFTER, PARK_GAIN, PARK_HEADROOM, PARK_LAG, SETTLE, Admission

    adm = Admission()
    slow = _pass_at(40.0)  # serves 40 axles in real time: 34 with the headroom
    assert not adm.observe(0.0, 0.5, 64, False, slow) and not adm.observe(5.0, 0.5, 64, False, slow)
    assert not adm.observe(6.0, 0.5, 64, True, slow)  # the run over PARK_LAG begins here
    assert not adm.observe(6.0 + 0.99 * PARK_AFTER, 0.5, 64, True, slow)
    assert not adm.observe(6.0 + 0.995 * PARK_AFTER, 0.05, 64, True, slow)  # a pass within: the run ends
    assert not adm.observe(7.5, 1.0, 64, True, slow)
    # catching up at twice PARK_GAIN: judged again from there, nothing parked
    assert not adm.observe(7.5 + PARK_AFTER, 1.0 - 2 * PARK_GAIN * PARK_AFTER, 64, True, slow)
    assert adm.limit is None and adm.served(64) == 64
    lag = 1.0 - 2 * PARK_GAIN * PARK_AFTER
    t = 7.5 + 2 * PARK_AFTER
    assert adm.observe(t, lag - 0.5 * PARK_GAIN * PARK_AFTER, 64, True, slow)  # gaining too little
    assert adm.limit == 48 and adm.served(64) == 48 and adm.served(20) == 20  # a quarter at most at once
    # on down to what its speed serves, and no further: the queue of those it kept drains
    got = [adm.limit for k in range(1, 100) if adm.observe(t + 0.1 * k, 0.6, 64, True, slow)]
    assert got == [36, int(PARK_HEADROOM * 40)] == [36, 34], got
    t += 10.0
    # slower still (another process took the cores): parked down to the 8 its speed serves, by
    # a quarter at most, a SETTLE apart at least
    limits, times = [34], []
    for k in range(1, 501):
        if adm.observe(t + 5.0 + 0.1 * k, 0.6, 64, True, _pass_at(10.0)):
            limits.append(adm.limit)
            times.append(t + 5.0 + 0.1 * k)
    assert limits[-1] == int(PARK_HEADROOM * 10) == 8, limits
    assert all(b >= -(-3 * a // 4) for a, b in itertools.pairwise(limits)) and min(np.diff(times)) >= SETTLE - 1e-9
    assert PARK_LAG < 0.6 and not adm.observe(t + 10.0, float("nan"), 64, True, slow)  # NaN: neither


def test_axles_are_parked_where_a_quarter_of_the_batches_at_the_least_work_are_shed_whatever_the_lag():
    """Shedding keeps the lag near FRESH_SHARE of max_lag, passes in between are fresh: the share
    shed over a window of PARK_AFTER decides, not the lag."""
    from services.estimator.backlog import PARK_AFTER, PARK_SHED, Admission

    def window(adm, t0, share, least_work=True):
        """Ten passes over PARK_AFTER, every other one 0.12 s behind and shedding, the rest fresh."""
        adm.observe(t0 - 0.01, 0.0, 32, False)  # a pass at a higher rung: the window starts afresh
        changed = False
        for k in range(11):
            shedding = k % 2 == 0
            done = _pass_at(20.0, shed=round(2 * share * 10) if shedding else 0)
            changed |= adm.observe(t0 + k * PARK_AFTER / 10, 0.12 if shedding else 0.03, 32, least_work, done)
        return changed

    adm = Admission()
    assert not window(adm, 0.0, 0.9, least_work=False)  # not at the least work
    assert not window(adm, 2.0, 0.8 * PARK_SHED) and adm.limit is None
    assert window(adm, 4.0, 1.2 * PARK_SHED) and adm.limit == 24  # a quarter at most (its speed: 17 axles)


def test_after_a_parking_the_next_waits_for_the_queue_of_the_axles_kept_to_drain():
    """Not drained (every pass over PARK_LAG): no parking for DRAIN_WAIT, however behind; drained
    (a pass within it): the evidence counts from then, a SETTLE after the parking at least."""
    from services.estimator.backlog import DRAIN_WAIT, PARK_AFTER, Admission

    adm = Admission()
    slow = _pass_at(8.0)
    adm.observe(0.0, 0.5, 32, True, slow)
    assert adm.observe(PARK_AFTER, 0.5, 32, True, slow) and adm.limit == 24
    t = PARK_AFTER
    assert not any(adm.observe(t + 0.1 * k, 0.5, 32, True, slow) for k in range(1, round(10 * DRAIN_WAIT)))
    assert adm.observe(t + DRAIN_WAIT, 0.5, 32, True, slow) and adm.limit == 18
    t += DRAIN_WAIT
    assert not adm.observe(t + 0.1, 0.05, 32, True, slow)  # drained
    assert not adm.observe(t + 0.2, 0.5, 32, True, slow)  # behind again from here ...
    assert not adm.observe(t + 0.2 + 0.99 * PARK_AFTER, 0.5, 32, True, slow)
    assert adm.observe(t + 0.21 + PARK_AFTER, 0.5, 32, True, slow) and adm.limit == 14  # ... for PARK_AFTER


def test_parked_axles_come_back_where_the_passes_stay_within_park_lag_and_its_speed_serves_more():
    """Calm for the parked axles is PARK_LAG (a busy machine seldom gives CALM_LAG for CALM_FOR),
    and an admission takes no more than PARK_HEADROOM of what the estimator's speed serves."""
    from services.estimator.backlog import CALM_FOR, CALM_LAG, PARK_AFTER, PARK_LAG, Admission

    lag = 0.5 * (CALM_LAG + PARK_LAG)
    for capacity, served in ((9.0, 8), (12.0, 10), (100.0, None)):  # 0.85 x 9 < 9; 0.85 x 12 = 10.2
        adm = Admission(limit=8)
        times = [0.1 * k for k in range(1, 600) if adm.observe(0.1 * k, lag, 32, True, _pass_at(capacity))]
        assert adm.limit == served, (capacity, adm.limit)
        assert not times or (times[0] >= CALM_FOR + 0.1 - 1e-9 and min(np.diff(times), default=CALM_FOR) >= CALM_FOR)
    assert PARK_AFTER < CALM_FOR


def test_parked_axles_come_back_an_eighth_at_a_time_and_an_admission_that_fails_is_undone():
    from services.estimator.backlog import CALM_FOR, DRAIN_WAIT, PARK_AFTER, Admission

    adm = Admission()
    none = _pass_at(0.0)
    adm.observe(0.0, 1.0, 3, True, none)
    assert adm.observe(PARK_AFTER, 1.0, 3, True, none) and adm.limit == 2  # at least one parked ...
    adm.observe(2.0, 0.5, 3, True, none)
    assert adm.observe(PARK_AFTER + DRAIN_WAIT, 0.5, 3, True, none) and adm.limit == 1
    adm.observe(5.0, 0.5, 3, True, none)
    assert not adm.observe(5.0 + DRAIN_WAIT, 0.5, 3, True, none) and adm.limit == 1  # ... and one always served
    # calm: one back (an eighth of one, at least one) after CALM_FOR, then all
    assert not adm.observe(10.0, 0.0, 3, True) and not adm.observe(10.0 + CALM_FOR - 0.01, 0.0, 3, True)
    assert adm.observe(10.0 + CALM_FOR, 0.0, 3, True) and adm.limit == 2
    # behind again at once: the admission is undone, and the next calm is twice as long
    t = 10.0 + CALM_FOR + 0.5
    adm.observe(t, 0.5, 3, True, none)
    assert adm.observe(t + PARK_AFTER, 0.5, 3, True, none) and adm.limit == 1
    t += PARK_AFTER + 0.1
    assert not adm.observe(t, 0.0, 3, True) and not adm.observe(t + CALM_FOR, 0.0, 3, True)
    assert adm.observe(t + 2 * CALM_FOR, 0.0, 3, True) and adm.limit == 2
    assert adm.observe(t + 4 * CALM_FOR, 0.0, 3, True) and adm.limit is None  # every axle again
    # 64 axles come back by eighths of those served: 48 -> 54 -> 61 -> all
    adm = Admission(limit=48)
    got = []
    for k in range(5):  # one calm pass after another: an admission at every CALM_FOR
        adm.observe(100.0 + k * CALM_FOR, 0.0, 64, True)
        got.append(adm.limit)
    assert got == [48, 54, 61, None, None]


def test_max_lag_zero_has_neither_ladder_nor_parking():
    from adhesion.estimators import EstimatorSettings
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.service import EstimatorService, work_ladder

    every = EstimatorServiceConfig(estimator=EstimatorSettings(filter_rate=2000.0), max_lag=0.0)
    assert work_ladder(every) is None
    assert work_ladder(EstimatorServiceConfig(estimator=EstimatorSettings(filter_rate=2000.0))) is not None
    assert EstimatorService(every, session=None).admission is None
    assert EstimatorService(EstimatorServiceConfig(park_axles=False), session=None).admission is None
    assert EstimatorService(EstimatorServiceConfig(), session=None).admission is not None
