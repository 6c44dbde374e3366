"""The command path under attack, on the real stack: `adhesion up` on loopback, and what a process
on the same machine can do with a bare Zenoh client and plain HTTP (issue 12's table). Each
attack is bounded in count and time; each ends in an outcome asserted here:

forged commands (issuer "estimator", t = 1e300 or NaN, limit 1e308 or NaN) never set the limit,
nor does a real command re-published on another axle's key; forged samples, estimates, alarms
and events (no tag of the run's key) are neither estimated, stored nor shown;
a sequence number of 2^64-1 and a 50 MB batch do not stop the estimates; hostile JSON (a huge
integer, t = 1e26 or Infinity, nesting 30 000 deep, a 5000-digit number) is counted as malformed
and kills nothing; a foreign Origin or Host is refused; a SIGKILLed API is started again by
`up`; a database locked by another process delays the store and loses nothing; streams past the
cap get 503 while /health answers; a key holder's flood on one axle does not starve the others.
"""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import zenoh
from conftest import stop_process, wait_for

from services import bus
from services.bus.sessions import free_port, session_config

FORGED = 0.4321  # N m: a limit no estimator would compute; it must never reach the drive


def children(pid: int) -> dict[str, int]:
    """up's services by name (the command after `-m services`), pid."""
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    kids = {}
    for p in map(int, out.split()):
        try:
            argv = open(f"/proc/{p}/cmdline").read().split("\0")
        except OSError:
            continue
        if "services" in argv:
            name = argv[argv.index("services") + 1]
            kids[name if name != "acquire" else f"acquire {argv[argv.index('--axle') + 1]}"] = p
    return kids


def http(port: int, path: str, headers: dict | None = None, timeout: float = 10.0):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()
    except (urllib.error.URLError, OSError):  # not listening (yet, or again)
        return None, b"{}"


def health(port):
    code, body = http(port, "/health")
    return code, json.loads(body)


def friction_t(port, axle="axle1"):
    code, body = http(port, f"/axles/{axle}/friction")
    return json.loads(body)["t"] if code == 200 else None


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("attacks")
    zport, aport = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--scenario", "ch5_water", "--axles", "2", "--zenoh-port",
         str(zport), "--api-port", str(aport), "--db", str(tmp / "s.sqlite"), "--rrd", str(tmp / "s.rrd")],
        stdout=open(tmp / "up.log", "w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        wait_for("the first estimates of both axles", lambda: friction_t(aport) and friction_t(aport, "axle2"), 300)
        with zenoh.open(session_config("client", connect=[f"tcp/127.0.0.1:{zport}"])) as session:
            yield {"proc": proc, "api": aport, "db": tmp / "s.sqlite", "zenoh": session, "log": tmp / "up.log"}
    finally:
        stop_process(proc)


@pytest.fixture(scope="module")
def limits(stack):
    """The torque limit the simulated drive applied, sample by sample (the samples' truth column)."""
    seen = {"t": [], "limit": []}
    lock = threading.Lock()

    def on(sample):
        cols = bus.decode_samples(sample.payload.to_bytes()).columns
        with lock:
            seen["t"].append(cols["t"])
            seen["limit"].append(cols["torque_limit"])

    sub = stack["zenoh"].declare_subscriber("adhesion/rig/axle1/samples", on)
    wait_for("samples", lambda: len(seen["t"]) > 5, 20)
    yield seen, lock
    sub.undeclare()


def newest_t(seen, lock) -> float:
    with lock:
        return float(seen["t"][-1][-1])


def _put(session, key: str, payload, attachment=None) -> None:
    """An attacker's message, put so that it arrives (a put by default is dropped when the link is
    busy, and a refusal of what never came would prove nothing)."""
    session.put(key, payload, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK)


def test_forged_and_out_of_range_commands_never_set_the_limit(stack, limits):
    seen, lock = limits
    z, key = stack["zenoh"], "adhesion/rig/axle1/command"
    before = children(stack["proc"].pid)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        t = newest_t(seen, lock)
        for fields in (
            {"t": t, "torque_limit": FORGED},
            {"t": 1e300, "torque_limit": FORGED},
            {"t": t, "torque_limit": 1e308},
        ):
            _put(
                z,
                key,
                bus.encode_message("command", "rig", "axle1", 7, status="estimate", issuer="estimator", **fields),
            )
        for literal in (f'"t":NaN,"torque_limit":{FORGED}', f'"t":{t},"torque_limit":NaN'):
            _put(
                z,
                key,
                (
                    '{"v":1,"kind":"command","vehicle":"rig","axle":"axle1","seq":8,'
                    + literal
                    + ',"status":"estimate","issuer":"estimator"}'
                ).encode(),
            )
        time.sleep(0.01)
    t_attack_end = newest_t(seen, lock)
    wait_for("samples after the attack", lambda: newest_t(seen, lock) > t_attack_end + 1.0, 20)
    with lock:
        applied = np.concatenate(seen["limit"])
    assert not np.any(np.isclose(applied, FORGED)), "a forged limit reached the drive"
    assert np.isfinite(applied).any()  # the estimator's own (signed) limits still apply
    assert children(stack["proc"].pid) == before  # no service died, none was restarted


def test_a_forged_sequence_number_and_a_huge_batch_do_not_stop_the_estimates(stack, limits):
    seen, lock = limits
    z = stack["zenoh"]
    t = newest_t(seen, lock)
    rows = np.arange(10) * 1e-4 + t + 1e-4
    _put(z, "adhesion/rig/axle1/samples", bus.encode_samples({"t": rows, "i_alpha": np.zeros(10)}, 2**64 - 1))
    huge = bytearray(bus.HEADER.pack(bus.MAGIC, bus.VERSION, 0, 5, 3_276_800, 2, 0))  # 50 MB declared and sent
    huge += np.array([0, 1], "<u2").tobytes() + bytes(8 * 3_276_800 * 2)
    _put(z, "adhesion/rig/axle2/samples", bytes(huge))
    t1, t2 = friction_t(stack["api"]), friction_t(stack["api"], "axle2")
    wait_for(
        "estimates of both axles going on",
        lambda: friction_t(stack["api"]) > t1 + 1.0 and friction_t(stack["api"], "axle2") > t2 + 1.0,
        30,
    )


def test_hostile_json_is_counted_and_kills_nothing(stack):
    """Unsigned, it is refused by its tag before any parser sees it (the codec's own refusals of
    such text are held in process: tests/test_command_path.py)."""
    z, port = stack["zenoh"], stack["api"]
    refused0 = health(port)[1]["unauthenticated_messages"]
    stored0 = health(port)[1]["stored_estimates"]
    base = (
        '{"v":1,"kind":"estimate","vehicle":"rig","axle":"axle9","seq":%s,"t":%s,"mu0":0.3,'
        '"mu":0.3,"creepage":0.01,"creep_force":1,"t_e":1,"t_load":1,"omega_roller":1,"condition":"dry"}'
    )
    hostile = [
        base % (2**64, 1.0),
        base % (1, "1e26"),
        base % (1, "Infinity"),
        base % ("9" * 5000, 1.0),
        "[" * 30_000 + "]" * 30_000,
        '{"v":1,"kind":"alarm","vehicle":"rig","axle":"axle1","seq":1,"t":1e26,"event":"onset","condition":"low"}',
        '{"v":1,"kind":"event","vehicle":"rig","axle":"axle1","seq":1,"t":Infinity,"event":"onset","detail":"x"}',
    ]
    for text in hostile:
        kind = json.loads(text)["kind"] if text.startswith('{"v":1,"kind":"a') or '"event"' in text[:40] else "estimate"
        _put(z, f"adhesion/rig/axle1/{kind}", text.encode())
    wait_for(
        "the API to refuse them", lambda: health(port)[1]["unauthenticated_messages"] >= refused0 + len(hostile), 10
    )
    wait_for("estimates still stored", lambda: health(port)[1]["stored_estimates"] > stored0 + 100, 10)
    assert set(children(stack["proc"].pid)) >= {"estimate", "api", "dashboard", "acquire axle1"}
    assert "axle9" not in http(port, "/axles")[1].decode()


FORGED_MU0 = 0.987  # no estimate of a ch5_water contact says this


def test_forged_estimates_alarms_and_events_are_neither_stored_nor_shown(stack):
    """Well-formed messages on axle1's keys, as the estimator and `up` would send them, but
    without the run's tag: none is stored, shown, or moves /health."""
    z, port = stack["zenoh"], stack["api"]
    h0 = health(port)[1]
    t = friction_t(port)
    forged = {
        "estimate": bus.encode_message("estimate", "rig", "axle1", 10**6, t=t + 0.5, mu0=FORGED_MU0, mu=0.9,
                                       creepage=0.001, creep_force=1.0, t_e=1.0, t_load=1.0, omega_roller=10.0,
                                       condition="dry", certainty="definite"),
        "alarm": bus.encode_message("alarm", "rig", "axle1", 10**6, t=t + 0.5, event="onset",
                                    condition="very_low", mu_low=0.012345, mu_high=0.012346),
        "event": bus.encode_message("event", "rig", "stack", 10**6, t=None, event="service_restart",
                                    detail="FORGED restart"),
    }  # fmt: skip
    for _ in range(20):
        for kind, payload in forged.items():
            axle = "stack" if kind == "event" else "axle1"
            _put(z, f"adhesion/rig/{axle}/{kind}", payload)
            _put(z, f"adhesion/rig/{axle}/{kind}", payload, attachment=b"hmac-sha256:" + b"0" * 64)
    wait_for(
        "the API to refuse them",
        lambda: health(port)[1]["unauthenticated_messages"] >= h0["unauthenticated_messages"] + 120,
        10,
    )
    t1 = friction_t(port)
    wait_for("later real estimates", lambda: friction_t(port) > t1 + 0.5, 20)
    code, fr = http(port, "/axles/axle1/friction")
    assert code == 200 and json.loads(fr)["mu0"] != FORGED_MU0
    code, history = http(port, f"/axles/axle1/history?start={t}&limit=10000")
    assert FORGED_MU0 not in [e["mu0"] for e in json.loads(history)["estimates"]]
    assert b"0.012345" not in http(port, "/alarms?limit=10000")[1]
    assert b"FORGED" not in http(port, "/events?limit=10000")[1]
    code, h = health(port)
    assert not any("FORGED" in p for p in h["problems"]) and h["authenticated"] is True


def test_a_real_command_on_another_axle_and_samples_of_a_made_up_axle_make_nothing_act(stack, limits):
    """Axle2's real, signed commands re-published on axle1's key are refused by their tag (it
    covers the key); forged batches of a made-up axle get no worker, no estimate, no command;
    axle1's own commands keep coming through."""
    seen, lock = limits
    z, port = stack["zenoh"], stack["api"]
    captured: list[tuple[bytes, bytes]] = []
    sub = z.declare_subscriber(
        "adhesion/rig/axle2/command",
        lambda s: captured.append((s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else b"")),
    )
    echoed: list[str] = []  # what any service said of the made-up axle (its samples are the attacker's own)
    spy = z.declare_subscriber(
        "adhesion/rig/xoracle/*",
        lambda s: None if str(s.key_expr).endswith("/samples") else echoed.append(str(s.key_expr)),
    )
    try:
        wait_for("axle2's commands", lambda: len(captured) > 20, 20)
        t = newest_t(seen, lock)
        rows = np.arange(100) * 1e-4
        end = time.monotonic() + 3.0
        k = 0
        while time.monotonic() < end:
            for payload, tag in captured[-5:]:
                z.put(
                    "adhesion/rig/axle1/command",
                    payload,
                    attachment=tag,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
            _put(
                z,
                "adhesion/rig/xoracle/samples",
                bus.encode_samples(
                    {"t": rows + t + 0.01 * k, "i_alpha": np.zeros(100), "omega_m": np.full(100, 10.0)}, k
                ),
            )
            k += 1
            time.sleep(0.01)
        t_end = newest_t(seen, lock)
        wait_for("samples after the attack", lambda: newest_t(seen, lock) > t_end + 1.0, 20)
    finally:
        sub.undeclare()
        spy.undeclare()
    assert echoed == []  # the estimator said nothing of, and commanded nothing for, the made-up axle
    assert "xoracle" not in http(port, "/axles")[1].decode()
    log_text = stack["log"].read_text()
    assert "command on adhesion/rig/axle1/command refused (tag)" in log_text
    assert "sample batch refused (tag)" in log_text
    # axle1's own commands were never refused because of the replayed ones: no lapse meanwhile
    events = json.loads(http(port, "/events?limit=10000")[1])
    assert not [
        e
        for e in events
        if e["axle"] == "axle1" and e["event"] == "command_lapse" and e["t"] is not None and t <= e["t"] <= t_end
    ], events[:5]


def test_a_key_holders_flood_on_one_axle_does_not_starve_the_others(stack):
    """A process with the run's key floods a made-up axle with valid, signed batches as fast as
    it can put them for 4 s (tens of times an axle's rate, more than the estimator can filter):
    its excess is shed unread (over its share of each congested pass), and axle1's estimates
    keep coming, never more than a second apart."""
    from services.bus.auth import BusKey

    est = children(stack["proc"].pid)["estimate"]
    argv = open(f"/proc/{est}/cmdline").read().split("\0")
    key = BusKey.from_file(argv[argv.index("--key-file") + 1])
    z, flood_key = stack["zenoh"], "adhesion/rig/flooder/samples"
    real: list[bytes] = []
    tap = z.declare_subscriber("adhesion/rig/axle2/samples", lambda s: real.append(s.payload.to_bytes()))
    wait_for("a real batch to copy", lambda: real, 20)
    tap.undeclare()
    batch = bus.decode_samples(real[0])  # every column of a real axle's
    arrivals: list[float] = []
    sub = z.declare_subscriber("adhesion/rig/axle1/estimate", lambda s: arrivals.append(time.monotonic()))
    try:
        wait_for("axle1's estimates", lambda: len(arrivals) > 5, 20)
        start = time.monotonic()
        end, k = start + 4.0, 0
        while time.monotonic() < end:
            cols = dict(batch.columns, t=batch.columns["t"] + 0.01 * k)
            payload = bus.encode_samples(cols, k)
            _put(z, flood_key, payload, attachment=key.sign(flood_key, payload))
            k += 1
        wait_for("axle1's estimates after the flood", lambda: arrivals[-1] > end + 1.0, 30)
    finally:
        sub.undeclare()
    during = [a for a in arrivals if start - 1.0 <= a <= end + 1.0]
    assert len(during) > 10 and max(np.diff(during)) <= 1.0, f"axle1 went {max(np.diff(during)):.2f} s without"
    assert k >= 2000  # the flood was sent
    assert "batches over its share of a congested pass shed unread" in stack["log"].read_text()


def test_foreign_origin_and_host_are_refused(stack):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    port = stack["api"]
    assert http(port, "/health", {"Host": "evil.example"})[0] == 400
    assert http(port, "/stream", {"Origin": "http://evil.example"}, timeout=3)[0] == 403
    assert http(port, "/stream", {"Origin": "null"}, timeout=3)[0] == 403  # a sandboxed frame, a file: page
    with pytest.raises((InvalidStatus, OSError, Exception)):
        with connect(f"ws://127.0.0.1:{port}/ws", origin="http://evil.example", open_timeout=5) as c:
            c.recv(timeout=3)
    with connect(f"ws://127.0.0.1:{port}/ws", origin=f"http://127.0.0.1:{port}", open_timeout=5) as c:
        assert json.loads(c.recv(timeout=10))["event"] in ("estimate", "alarm", "event")
    code, _ = http(port, "/")
    assert code == 200


def test_streams_past_the_cap_get_503_and_health_answers(stack):
    import socket

    port, opened, refused = stack["api"], [], 0
    try:
        for _ in range(70):
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(f"GET /stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
            head = s.recv(64)
            refused += b" 503 " in head
            opened.append(s)
        assert refused >= 70 - 64
        assert health(port)[0] in (200, 503)  # it answers (the bus may be quiet for other reasons)
    finally:
        for s in opened:
            s.close()


def test_a_locked_database_delays_the_store_and_loses_nothing(stack):
    port = stack["api"]
    stored0 = health(port)[1]["stored_estimates"]
    locker = sqlite3.connect(stack["db"], timeout=1)
    locker.execute("BEGIN EXCLUSIVE")
    try:
        time.sleep(4.0)  # the attack itself: a lock held by another process for 4 s
    finally:
        locker.rollback()
        locker.close()
    assert "api" in children(stack["proc"].pid)
    # the estimates received while it was locked were kept and written once it was released
    wait_for(
        "the store to catch up",
        lambda: (lambda h: h[0] == 200 and h[1]["pending_estimates"] < 50 and h[1]["stored_estimates"] > stored0 + 400)(
            health(port)
        ),
        30,
    )
    assert health(port)[1]["dropped_estimates"] == 0


def test_a_killed_api_is_started_again(stack):
    port = stack["api"]
    kids = children(stack["proc"].pid)
    os.kill(kids["api"], signal.SIGKILL)
    wait_for("the API back", lambda: children(stack["proc"].pid).get("api") not in (None, kids["api"]), 20)
    t0 = friction_t(port) if health(port) else None
    wait_for("the API serving again", lambda: (friction_t(port) or 0) > (t0 or 0) + 0.5, 60)
    assert set(children(stack["proc"].pid)) == set(kids)  # the others were never touched
    assert "service_restart" in stack["log"].read_text() or "restarting" in stack["log"].read_text()


def test_each_service_of_up_holds_the_keys_of_its_roles_alone(stack):
    """The key file `up` gives each service (read from the running processes' command lines)
    holds its roles' keys and no others: the API none of the commands or the sample batches, a
    source none of the estimates."""
    from services.bus.auth import SERVICE_ROLES, BusKey

    kids = children(stack["proc"].pid)
    for name, service in (("api", "api"), ("acquire axle1", "source"), ("estimate", "estimator"),
                          ("dashboard", "dashboard")):  # fmt: skip
        argv = open(f"/proc/{kids[name]}/cmdline").read().split("\0")
        roles = BusKey.from_file(argv[argv.index("--key-file") + 1]).roles
        assert set(roles) == set(SERVICE_ROLES[service]), (name, roles)
    assert not {"command", "samples"} & set(SERVICE_ROLES["api"])
    assert "estimator" not in SERVICE_ROLES["source"]
