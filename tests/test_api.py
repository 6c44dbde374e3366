"""The API through the real uvicorn server on loopback: REST, validation, SSE, the bus, restarts."""

import json
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import uvicorn
import zenoh

from services import bus
from services.api import ApiSettings, create_app
from services.bus.sessions import free_port, open_router, session_config


class Server:
    def __init__(self, settings):
        self.port = free_port()
        self.app = create_app(settings)
        config = uvicorn.Config(
            self.app, host="127.0.0.1", port=self.port, log_level="warning", timeout_graceful_shutdown=1
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(timeout=10)
        assert not self.thread.is_alive()

    def get(self, path):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}{path}", timeout=5) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())


def estimate(t, mu0=0.08, condition="low", axle="axle1", certainty="definite"):
    return bus.decode_message(bus.encode_message(
        "estimate", "t1", axle, int(t * 100), t=t, mu0=mu0, mu0_low=0.8 * mu0, mu0_high=1.25 * mu0, mu_used=0.7 * mu0,
        mu_used_std=0.002, log_mu0_std=0.11, tested_low=0.8 * mu0, tested_high=1.25 * mu0, tested_age=2.0, mu=mu0,
        creepage=0.02 + t / 100,
        creep_force=20.0, t_e=1.0, t_load=5.0, omega_roller=10.0, condition=condition, certainty=certainty,
        mu_std=0.003,
    ))  # fmt: skip


def test_rest_validation_sse_and_restart(tmp_path):
    db = tmp_path / "a.sqlite"
    with Server(ApiSettings(db=str(db), flush_period=0.02)) as s:
        hub = s.app.state.hub
        for k in range(50):
            hub.ingest("estimate", estimate(k * 0.01))
        time.sleep(0.2)
        code, axles = s.get("/axles")
        assert code == 200 and axles[0]["vehicle"] == "t1" and axles[0]["condition"] == "low"
        code, fr = s.get("/axles/axle1/friction")
        assert code == 200 and fr["mu0"] == 0.08 and fr["stale"] is False
        assert (fr["certainty"], fr["shown"], fr["mu_std"]) == ("definite", "low", 0.003)
        code, h = s.get("/axles/axle1/history?start=0.1&end=0.3&limit=5")
        assert code == 200 and len(h["estimates"]) == 5 and h["truncated"] is True
        assert h["estimates"][0]["t"] == pytest.approx(0.1)
        code, err = s.get("/axles/axle1/history?limit=0")
        assert code == 422 and err["detail"][0]["loc"] == ["query", "limit"]
        code, err = s.get("/axles/axle1/history?start=abc")
        assert code == 422 and err["detail"][0]["loc"] == ["query", "start"]
        assert s.get("/axles/nope/friction")[0] == 404
        code, health = s.get("/health")
        assert health["stored_estimates"] == 50
        code, sessions = s.get("/sessions")  # times as Unix seconds and as ISO 8601 UTC, the same instants
        import datetime as dt

        first = sessions[0]
        assert code == 200 and first["started_utc"].endswith("Z") and first["estimates"] == 50
        assert dt.datetime.fromisoformat(first["started_utc"]).timestamp() == pytest.approx(first["started"], abs=1e-3)
        code, spec = s.get("/openapi.json")
        assert code == 200 and "/axles/{axle}/history" in spec["paths"]
        # live events: an alarm shows up on the SSE stream
        got = []

        def listen():
            with urllib.request.urlopen(f"http://127.0.0.1:{s.port}/stream", timeout=5) as r:
                for line in r:
                    got.append(line.decode())
                    if line.startswith(b"event: alarm"):
                        return

        th = threading.Thread(target=listen, daemon=True)
        th.start()
        time.sleep(0.3)
        alarm = {
            "v": 1,
            "kind": "alarm",
            "vehicle": "t1",
            "axle": "axle1",
            "seq": 0,
            "t": 0.5,
            "event": "onset",
            "condition": "low",
        }
        hub.ingest("alarm", alarm)
        hub.ingest("estimate", estimate(0.6, condition="low_or_very_low", certainty="uncertain"))
        th.join(timeout=5)
        assert any(line.startswith("event: alarm") for line in got)
        # a range of bands: the friction says so, as a person reads it, with the interval and the
        # adhesion in use, and the tested friction aged by the estimate's own age
        code, fr = s.get("/axles/axle1/friction")
        assert (fr["condition"], fr["certainty"], fr["shown"]) == ("low_or_very_low", "uncertain", "low or very low")
        assert (fr["mu0_low"], fr["mu0_high"], fr["mu_used"]) == pytest.approx((0.064, 0.1, 0.056))
        assert fr["tested_age_s"] >= 2.0 and fr["tested_low"] == pytest.approx(0.064)
        assert s.get("/alarms")[1][0]["event"] == "onset"
        time.sleep(0.1)
    # a restart keeps every estimate that was stored
    with Server(ApiSettings(db=str(db))) as s:
        code, h = s.get("/axles/axle1/history?limit=10000")
        assert code == 200 and len(h["estimates"]) == 51 and h["truncated"] is False
        assert s.get("/axles/axle1/friction")[0] == 404  # no live estimate since the restart
        assert s.get("/alarms")[1][0]["condition"] == "low"


def test_a_client_that_stops_reading_is_ended_and_the_api_lives_on(tmp_path):
    """A stream whose client never reads fills its queue: it is ended and counted, with no
    exception in the server's loop, and the API goes on serving, new streams too."""
    import logging
    import socket

    errors: list[logging.LogRecord] = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = errors.append
    logging.getLogger("uvicorn.error").addHandler(handler)
    try:
        with Server(ApiSettings(db=str(tmp_path / "slow.sqlite"), stream_queue=50)) as s:
            hub = s.app.state.hub
            stuck = socket.create_connection(("127.0.0.1", s.port), timeout=5)
            stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            stuck.sendall(f"GET /stream HTTP/1.1\r\nHost: 127.0.0.1:{s.port}\r\n\r\n".encode())
            deadline = time.monotonic() + 30
            while not hub.listeners and time.monotonic() < deadline:
                time.sleep(0.01)
            assert hub.listeners, "the stream did not open"
            k = 0
            while hub.evicted_streams == 0 and time.monotonic() < deadline:  # bounded: 30 s at most
                for _ in range(200):
                    hub.ingest("estimate", estimate(k * 0.01))
                    k += 1
                time.sleep(0.001)
            assert hub.evicted_streams == 1 and not hub.listeners
            code, health = s.get("/health")
            assert code == 200 and health["evicted_streams"] == 1
            got = []

            def listen():
                with urllib.request.urlopen(f"http://127.0.0.1:{s.port}/stream", timeout=5) as r:
                    for line in r:
                        if line.startswith(b"event: "):
                            got.append(line)
                            return

            th = threading.Thread(target=listen, daemon=True)
            th.start()
            while not hub.listeners and time.monotonic() < deadline:
                time.sleep(0.01)
            hub.ingest("estimate", estimate(k * 0.01))
            th.join(timeout=10)
            assert got == [b"event: estimate\n"]
            stuck.close()
    finally:
        logging.getLogger("uvicorn.error").removeHandler(handler)
    assert not errors, [r.getMessage() for r in errors]


def test_a_client_gone_between_two_pings_leaves_no_traceback(tmp_path, monkeypatch):
    """An SSE client that goes away while its stream is quiet (between keep-alive comments) is
    let go without an error in the server's log, and the next stream is served."""
    import logging
    import socket

    from services.api.routes import live

    monkeypatch.setattr(live, "KEEPALIVE", 0.2)  # pings five times a second, not every 15 s
    errors: list[logging.LogRecord] = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = errors.append
    logging.getLogger("uvicorn.error").addHandler(handler)
    try:
        with Server(ApiSettings(db=str(tmp_path / "ping.sqlite"))) as s:
            hub = s.app.state.hub
            for _ in range(3):
                c = socket.create_connection(("127.0.0.1", s.port), timeout=5)
                c.sendall(f"GET /stream HTTP/1.1\r\nHost: 127.0.0.1:{s.port}\r\n\r\n".encode())
                got = b""
                while got.count(b": ping") < 2:  # two pings: the stream is quiet and kept alive
                    got += c.recv(4096)
                assert b"text/event-stream" in got
                c.close()  # gone between pings
            deadline = time.monotonic() + 10
            while hub.listeners and time.monotonic() < deadline:  # each let go at its next ping
                time.sleep(0.05)
            assert not hub.listeners
            hub.ingest("alarm", {"v": 1, "kind": "alarm", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 0.5,
                                 "event": "onset", "condition": "low"})  # fmt: skip
    finally:
        logging.getLogger("uvicorn.error").removeHandler(handler)
    assert not errors, [r.getMessage() for r in errors]


def test_estimates_from_the_bus(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    try:
        with Server(ApiSettings(db=str(tmp_path / "b.sqlite"), connect=[endpoint])) as s:
            pub_session = zenoh.open(session_config("client", connect=[endpoint]))
            try:
                time.sleep(0.5)
                pub_session.put("adhesion/t1/axle2/estimate", b"garbage")
                deadline = time.monotonic() + 10
                code = 404
                while code != 200 and time.monotonic() < deadline:
                    msg = bus.encode_message("estimate", "t1", "axle2", 1, t=1.0, mu0=0.3, mu0_std=0.01, mu=0.29,
                                             creepage=0.001, creep_force=30.0, t_e=2.0, t_load=10.0,
                                             omega_roller=10.0, condition="wet")  # fmt: skip
                    pub_session.put("adhesion/t1/axle2/estimate", msg)
                    time.sleep(0.1)
                    code, fr = s.get("/axles/axle2/friction?vehicle=t1")
                assert code == 200 and fr["condition"] == "wet" and fr["mu0"] == 0.3
                assert s.get("/health")[1]["malformed_messages"] >= 1
            finally:
                pub_session.close()
    finally:
        router.close()


def test_stale_axles_and_the_curve(tmp_path):
    from adhesion.contact import CreepModel
    from adhesion.params import load_rig

    model = CreepModel(load_rig())
    with Server(ApiSettings(db=str(tmp_path / "c.sqlite"), flush_period=0.05)) as s:
        hub = s.app.state.hub
        for k in range(400):  # points along the water curve at 2.09 m/s
            g = 0.0005 + 0.4 * k / 400
            f = float(model.force(g, 2.09, 0.08, 0.2))
            msg = estimate(k * 0.01, mu0=0.08)
            msg.update(creepage=g, creep_force=f, omega_roller=2.09 / 0.2)
            hub.ingest("estimate", msg)
        code, c = s.get("/axles/axle1/curve")
        assert code == 200 and len(c["points"]) == 400
        assert abs(c["mu0"] - 0.08) < 0.005 and c["mu0_low"] < c["mu0"] < c["mu0_high"]
        assert len(c["fitted"]) == 101
        # a source that stops: after a second without estimates the axle is stale, condition unknown
        time.sleep(1.2)
        code, fr = s.get("/axles/axle1/friction")
        assert fr["stale"] is True and fr["condition"] == "unknown"
        assert s.get("/axles")[1][0]["stale"] is True


def post(port, path, body=None, token=None):
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}{path}",
        method="POST",
        data=json.dumps(body or {}).encode(),
        headers={"Content-Type": "application/json"},
    )
    if token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read()), r.headers
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read()), e.headers


def test_changes_need_the_token_and_gaps_show(tmp_path):
    alarm = {
        "v": 1,
        "kind": "alarm",
        "vehicle": "t1",
        "axle": "axle1",
        "seq": 0,
        "t": 0.5,
        "event": "onset",
        "condition": "low",
    }
    # no token configured: nothing may be changed, whatever is sent
    with Server(ApiSettings(db=str(tmp_path / "n.sqlite"))) as s:
        s.app.state.hub.ingest("alarm", alarm)
        code, err, headers = post(s.port, "/alarms/1/acknowledge", token="anything")
        assert code == 401 and "no token configured" in err["detail"] and headers["WWW-Authenticate"] == "Bearer"
    with Server(ApiSettings(db=str(tmp_path / "t.sqlite"), token="s3cret", flush_period=0.02)) as s:
        hub = s.app.state.hub
        hub.ingest("alarm", alarm)
        aid = s.get("/alarms")[1][0]["id"]
        assert post(s.port, f"/alarms/{aid}/acknowledge")[0] == 401
        assert post(s.port, f"/alarms/{aid}/acknowledge", token="wrong")[0] == 401
        assert s.get("/alarms")[1][0]["acknowledged"] is None  # refused requests changed nothing
        code, done, _ = post(s.port, f"/alarms/{aid}/acknowledge", {"note": "sanded"}, token="s3cret")
        assert code == 200 and done["acknowledged"] > 0 and done["acknowledged_note"] == "sanded"
        assert post(s.port, "/alarms/999/acknowledge", token="s3cret")[0] == 404
        assert post(s.port, "/alarms/0/acknowledge", token="s3cret")[0] == 422
        # a stretch without estimates is reported as a gap, not filled in
        for t in [0.0, 0.01, 0.02, 1.52, 1.53]:
            hub.ingest("estimate", estimate(t))
        hub.ingest("event", {"v": 1, "kind": "event", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 1.52,
                             "event": "source_restart", "detail": "test"})  # fmt: skip
        time.sleep(0.2)
        code, h = s.get("/axles/axle1/history")
        assert code == 200 and len(h["estimates"]) == 5
        assert h["gaps"] == [{"after": 0.02, "before": 1.52, "seconds": pytest.approx(1.5)}]
        assert s.get("/events")[1][0]["event"] == "source_restart"


def test_a_failing_store_keeps_what_it_can_and_counts_what_it_drops(tmp_path, monkeypatch):
    import services.api.hub as hub_module
    from services.api.hub import Hub
    from services.store import Store

    class FailingStore(Store):
        fail = True

        def add_estimates(self, rows, received):
            if self.fail:
                raise OSError("attempt to write a readonly database")
            super().add_estimates(rows, received)

    monkeypatch.setattr(hub_module, "MAX_PENDING", 25)
    store = FailingStore(str(tmp_path / "f.sqlite"))
    hub = Hub(store, flush_period=3600)  # flushed by hand here
    try:
        for k in range(10):
            hub.ingest("estimate", estimate(k * 0.01))
        assert not hub.flush() and hub.pending == 10 and hub.dropped == 0 and hub.store_errors == 1
        assert hub.problems(time.time(), bus=False)[0].startswith("the store fails (1 errors); 10 estimates wait")
        for k in range(10, 30):
            hub.ingest("estimate", estimate(k * 0.01))
        assert not hub.flush() and hub.pending == 25 and hub.dropped == 5  # 30 waited, 25 kept: the 5 oldest
        store.fail = False
        assert hub.flush() and hub.pending == 0 and store.count() == 25
        assert hub.problems(time.time(), bus=False) == []
    finally:
        hub.close()
        store.close()


def _chattr(flag: str, path) -> bool:
    import subprocess

    return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0


def test_the_store_recovers_from_a_file_made_read_only_and_loses_nothing(tmp_path):
    """The file made immutable under a running API, the API restarted while it is: the store is
    never opened onto a read-only handle, what arrives waits in the spool beside it (through
    another restart), and once the file is writable again every row and event is stored."""
    from services.api.hub import Hub
    from services.store import Store
    from services.store.spool import spool_path_for

    db = tmp_path / "s.sqlite"
    spool = spool_path_for(str(db))
    store = Store(db)
    hub = Hub(store, flush_period=3600, spool=spool)
    for k in range(5):
        hub.ingest("estimate", estimate(k * 0.01))
    assert hub.flush() and store.count() == 5
    hub.close()
    store.close()
    if not _chattr("+i", db):
        pytest.skip("chattr +i is not allowed here (needs CAP_LINUX_IMMUTABLE)")
    try:
        store = Store(db)  # `up` restarts the API onto the immutable file
        assert store.open_error is not None and "readonly" in store.open_error
        hub = Hub(store, flush_period=3600, spool=spool)
        assert hub.problems(time.time(), bus=False)[0].startswith("the store is not open read-write")
        for k in range(5, 10):
            hub.ingest("estimate", estimate(k * 0.01))
        hub.ingest("event", {"v": 1, "kind": "event", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 0.09,
                             "event": "source_restart", "detail": "while read-only"})  # fmt: skip
        assert not hub.flush() and hub.pending == 5
        hub.close()  # and again, the spool on disk
        store.close()
        store = Store(db)
        hub = Hub(store, flush_period=3600, spool=spool)
        assert hub.pending == 5 and Path(spool).exists()
    finally:
        _chattr("-i", db)
    assert hub.flush() and hub.reopened == 1 and not Path(spool).exists()
    assert store.count() == 10 and [e["detail"] for e in store.events(10)] == ["while read-only"]
    assert hub.problems(time.time(), bus=False) == []
    hub.close()
    store.close()


def test_a_store_whose_file_is_deleted_opens_a_new_one(tmp_path):
    from services.api.hub import Hub
    from services.store import Store

    db = tmp_path / "d.sqlite"
    store = Store(db)
    hub = Hub(store, flush_period=3600)
    hub.ingest("estimate", estimate(0.0))
    assert hub.flush()
    for p in tmp_path.glob("d.sqlite*"):
        p.unlink()
    assert store.replaced()
    hub.ingest("estimate", estimate(0.01))
    assert hub.flush() and hub.reopened == 1
    hub.close()
    store.close()
    fresh = Store(db)  # the rows after the deletion are where anyone reads
    assert fresh.count() == 1
    fresh.close()
