"""The store, on SQLite and on a throw-away PostgreSQL server alike: what is written is read back,
sessions follow a vehicle across restarts of the API, a failed write leaves nothing half done,
and the API serves its history from either."""

import time

import pytest

from services.store import PostgresStore, Store, open_store


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    if request.param == "sqlite":
        return str(tmp_path / "store.sqlite")
    return request.getfixturevalue("postgres_url")


def row(t, axle="axle1", vehicle="t1", mu0=0.1, condition="wet"):
    return {"vehicle": vehicle, "axle": axle, "seq": int(t * 100), "t": t, "mu0": mu0, "mu0_std": 0.01, "mu": mu0,
            "creepage": 0.01, "creep_force": 20.0, "t_e": 1.0, "t_load": 5.0, "omega_roller": 10.0,
            "condition": condition, "mu_std": 0.005, "certainty": "definite"}  # fmt: skip


def test_open_store_picks_the_back_end(db):
    store = open_store(db)
    try:
        assert isinstance(store, PostgresStore if db.startswith("postgresql://") else Store)
    finally:
        store.close()


def test_estimates_history_sessions_and_axles(db):
    store = open_store(db, session_gap=10.0)
    try:
        store.add_estimates([row(k * 0.01) for k in range(30)], received=1000.0)
        store.add_estimates([row(k * 0.01, axle="axle2") for k in range(5)], received=1001.0)
        assert store.count() == 35
        assert store.axles() == [("t1", "axle1"), ("t1", "axle2")]
        rows, cut = store.history("t1", "axle1", 0.05, 0.2, limit=10)
        assert cut and len(rows) == 10 and rows[0]["t"] == pytest.approx(0.05) and rows[0]["certainty"] == "definite"
        rows, cut = store.history("t1", "axle1", 0.05, 0.2, limit=100)
        assert not cut and len(rows) == 16
        (session,) = store.sessions()
        assert session["estimates"] == 35 and session["axles"] == ["axle1", "axle2"]
        assert session["started"] == 1000.0 and session["last"] == 1001.0
        assert len(store.session_estimates(session["id"], "axle2")) == 5
        assert store.session(session["id"] + 99) is None
    finally:
        store.close()
    # a restarted API continues the session within the gap, and opens a new one after it
    store = open_store(db, session_gap=10.0)
    try:
        store.add_estimates([row(1.0)], received=1005.0)
        assert len(store.sessions()) == 1
        store.add_estimates([row(2.0)], received=1100.0)
        newest, first = store.sessions()
        assert newest["id"] > first["id"] and newest["estimates"] == 1 and first["estimates"] == 36
    finally:
        store.close()


def test_alarms_acknowledged_and_events_in_order(db):
    store = open_store(db)
    try:
        store.add_alarm({"vehicle": "t1", "axle": "axle1", "seq": 0, "t": 4.5, "event": "onset", "condition": "low",
                         "certainty": "uncertain"}, received=10.0)  # fmt: skip
        store.add_alarm(
            {"vehicle": "t1", "axle": "axle1", "seq": 1, "t": 6.0, "event": "clearance", "condition": "wet"},
            received=12.0,
        )
        newest, oldest = store.alarms(10)
        assert newest["event"] == "clearance" and oldest["certainty"] == "uncertain"
        acked = store.acknowledge_alarm(oldest["id"], when=20.0, note="checked the rail")
        assert acked["acknowledged"] == 20.0 and acked["acknowledged_note"] == "checked the rail"
        assert store.acknowledge_alarm(oldest["id"] + 100, when=20.0, note="") is None
        for k, name in enumerate(("source_restart", "model_inconsistent", "model_consistent")):
            store.add_event(
                {"vehicle": "t1", "axle": "axle1", "seq": k, "t": float(k), "event": name, "detail": "d"},
                received=30.0 + k,
            )
        assert [e["event"] for e in store.events(2)] == ["model_consistent", "model_inconsistent"]
        between = store.between("events", "t1", 30.5, 32.0)
        assert [e["event"] for e in between] == ["model_inconsistent", "model_consistent"]
        assert [a["event"] for a in store.between("alarms", "t1", 0.0, 11.0)] == ["onset"]
    finally:
        store.close()


def test_a_failed_write_leaves_nothing_half_done(db):
    store = open_store(db)
    try:
        store.add_estimates([row(0.0)], received=100.0)
        bad = [row(0.01), {**row(0.02), "mu0": object()}]  # the second cannot be stored
        with pytest.raises(Exception):  # noqa: B017 (each back end raises its own binding error)
            store.add_estimates(bad, received=101.0)
        assert store.count() == 1
        store.add_estimates([row(0.03)], received=102.0)  # the store carries on
        assert store.count() == 2 and store.sessions()[0]["estimates"] == 2
    finally:
        store.close()


def test_the_api_serves_history_from_postgresql(postgres_url):
    from test_api import Server, estimate

    from services.api import ApiSettings

    with Server(ApiSettings(db=postgres_url, flush_period=0.02)) as s:
        hub = s.app.state.hub
        for k in range(20):
            hub.ingest("estimate", estimate(k * 0.01))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and s.app.state.hub.pending:
            time.sleep(0.02)
        code, h = s.get("/axles/axle1/history")
        assert code == 200 and len(h["estimates"]) == 20
        code, sessions = s.get("/sessions")
        assert code == 200 and sessions[0]["estimates"] == 20
