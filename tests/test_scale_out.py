"""Scale-out on Zenoh: two routers joined to each other on loopback, the sources on one, two
estimator processes sharing the axles by key expression and the API on the other. Every batch
reaches exactly one estimator, none is lost, and the API stores every axle's estimates."""

import json
import os
import sqlite3
import subprocess
import sys

import pytest
import zenoh
from conftest import stop_process, wait_for

from services import bus
from services.bus.auth import write_key_file
from services.bus.sessions import free_port, open_router, session_config
from services.estimator.config import EstimatorServiceConfig
from services.estimator.service import build_parser, in_shard, sample_patterns

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
AXLES = ("axle1", "axle2", "axle3")
# estimator 1 serves axle1 and axle3, estimator 2 the rest of the vehicle by a wildcard that
# axle2 alone matches: the key expressions, not a scheduler, share the work
SHARES = (("adhesion/t7/axle1", "adhesion/t7/axle3"), ("adhesion/t7/axle2",))


def test_axle_selection_by_key_expression_and_shard():
    assert sample_patterns(EstimatorServiceConfig(vehicle="t7")) == ["adhesion/t7/*/samples"]
    cfg = EstimatorServiceConfig(axles=("adhesion/t7/**", "adhesion/*/axle1/samples"))
    assert sample_patterns(cfg) == ["adhesion/t7/**/samples", "adhesion/*/axle1/samples"]
    for bad in ("t7/axle1", "adhesion//axle1"):
        with pytest.raises(ValueError, match="axles"):
            sample_patterns(EstimatorServiceConfig(axles=(bad,)))
    # every axle of a fleet falls to exactly one of n shards, the same in every process
    names = [(f"train{v}", f"axle{a}") for v in range(20) for a in range(8)]
    for n in (2, 3, 5):
        owners = [[i for i in range(n) if in_shard(v, a, (i, n))] for v, a in names]
        assert all(len(o) == 1 for o in owners)
        counts = [sum(o == [i] for o in owners) for i in range(n)]
        assert min(counts) > 0.5 * len(names) / n, counts  # a hash, not all on one


def test_the_estimate_rate_is_an_option_checked_by_name(capsys):
    """A train's estimator may publish fewer estimates than the rig's 100 Hz (its commands follow
    every batch whatever the rate); a rate that is no rate is refused by the option's name."""
    ap = build_parser()
    assert ap.parse_args([]).estimate_rate == EstimatorServiceConfig.estimate_rate == 100.0
    assert ap.parse_args(["--estimate-rate", "25"]).estimate_rate == 25.0
    for bad in ("0", "nan", "inf", "-5", "fast"):
        with pytest.raises(SystemExit):
            ap.parse_args(["--estimate-rate", bad])
        assert "--estimate-rate" in capsys.readouterr().err


def _spawn(args, log):
    return subprocess.Popen([sys.executable, "-m", "services", *args], stdout=log, stderr=subprocess.STDOUT, env=ENV)


def test_two_routers_two_estimators_nothing_lost(tmp_path):
    a = f"tcp/127.0.0.1:{free_port()}"
    b = f"tcp/127.0.0.1:{free_port()}"
    api_port = free_port()
    router_a = open_router(a)
    router_b = zenoh.open(session_config("router", connect=[a], listen=[b]))
    key = ["--command-key-file", str(write_key_file(tmp_path / "command.key"))]
    db = tmp_path / "fleet.sqlite"
    log = open(tmp_path / "services.log", "w")
    procs = []
    statuses: dict[str, dict] = {}
    observer = zenoh.open(session_config("client", connect=[b]))
    probe = zenoh.open(session_config("client", connect=[a]))

    def on_status(sample):
        msg = bus.decode_message(sample.payload.to_bytes(), "status")
        if msg.get("role") == "estimator":
            statuses[msg["axle"]] = msg

    sub = observer.declare_subscriber("adhesion/t7/*/status", on_status)
    try:
        ready = []
        for i, share in enumerate(SHARES):
            ready.append(tmp_path / f"estimator{i}.ready")
            serve = [x for expr in share for x in ("--axles", expr)]
            # the work ladder off: sources at 2x real time on a slow machine could take the
            # estimates down to 25 Hz, and the counts below are of 100 Hz
            procs.append(_spawn(["estimate", "--connect", b, *key, *serve, "--min-estimate-rate", "0",
                                 "--min-filter-rate", "0", "--ready-file", str(ready[-1])], log))  # fmt: skip
        procs.append(_spawn(["api", "--connect", b, "--port", str(api_port), "--db", str(db)], log))
        wait_for(
            "the estimators' kernels",
            lambda: all(p.exists() for p in ready),
            timeout=300,
            hint=f"; log {tmp_path / 'services.log'}",
        )
        # the routes from router A to the subscriptions on router B have formed: a publisher on A
        # sees a matching subscriber for every axle (else a source's first batches go nowhere)
        pubs = [probe.declare_publisher(bus.key("t7", axle, "samples")) for axle in AXLES]
        wait_for("routes across the two routers", lambda: all(p.matching_status.matching for p in pubs), timeout=30)
        for p in pubs:
            p.undeclare()
        stats_files = [tmp_path / f"{axle}.json" for axle in AXLES]
        sources = [
            _spawn(["acquire", "--connect", a, *key, "--vehicle", "t7", "--axle", axle, "--scenario", "ch5_base",
                    "--set", "duration=2.0", "--set", "load.case=3", "--speed", "2", "--stats-json", str(f)], log)
            for axle, f in zip(AXLES, stats_files, strict=True)
        ]  # fmt: skip
        procs += sources
        for s in sources:
            s.wait(timeout=180)
        published = {axle: json.loads(f.read_text()) for axle, f in zip(AXLES, stats_files, strict=True)}

        def all_taken_in():
            return all(axle in statuses and statuses[axle]["samples"] >= published[axle]["samples"] for axle in AXLES)

        wait_for("every sample taken in by an estimator", all_taken_in, timeout=60)

        def stored():
            with sqlite3.connect(db) as con:
                return dict(con.execute("SELECT axle, COUNT(*) FROM estimates WHERE vehicle = 't7' GROUP BY axle"))

        wait_for(
            "the API storing every axle's estimates", lambda: all(stored().get(x, 0) >= 190 for x in AXLES), timeout=30
        )
        counts = stored()
    finally:
        sub.undeclare()
        for s in (observer, probe):
            s.close()
        for p in procs:
            stop_process(p)
        router_b.close()
        router_a.close()
        log.close()
    for axle in AXLES:
        st, src = statuses[axle], published[axle]
        assert src["batches"] >= 200 and st["batches"] == src["batches"], (axle, st, src)
        assert st["samples"] == src["samples"] and st["lost"] == 0 and st["duplicates"] == 0, st
        # 100 estimates a second over 2 s, from one estimator alone (two would store twice as many)
        assert 190 <= counts[axle] <= 210, counts
