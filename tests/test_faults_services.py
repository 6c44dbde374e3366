"""A sensor fault rehearsed through the services: the simulated rig's roller encoder stops
(`adhesion acquire --inject`), and on the bus the estimator reports it, withholds the
condition, commands the fallback (the slip loop on its own set point), and recovers when the
encoder comes back."""

import json
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from services import bus
from services.bus.auth import write_key_file
from services.bus.sessions import free_port, open_router, session_config
from services.sources import parse_injection


def test_encoder_loss_over_the_bus(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    got = {"estimate": [], "command": [], "event": []}
    lock = threading.Lock()

    def on(sample):
        _, _, kind = bus.parse_key(str(sample.key_expr))
        if kind in got:
            with lock:
                got[kind].append(json.loads(sample.payload.to_bytes()))

    cli = [sys.executable, "-m", "services"]
    key = ["--command-key-file", str(write_key_file(tmp_path / "command.key"))]
    ready = tmp_path / "estimator.ready"
    log = open(tmp_path / "services.log", "w")
    procs = []
    try:
        with zenoh.open(session_config("client", connect=[endpoint])) as session:
            session.declare_subscriber("adhesion/**", on)
            procs.append(
                subprocess.Popen(
                    [*cli, "estimate", "--connect", endpoint, *key, "--ready-file", str(ready)], stdout=log, stderr=log
                )
            )
            deadline = time.monotonic() + 300  # the estimator loads its kernels, subscribes, then says so
            while not ready.exists():
                assert time.monotonic() < deadline and procs[0].poll() is None, "the estimator did not start"
                time.sleep(0.1)
            procs.append(subprocess.Popen([*cli, "acquire", "--connect", endpoint, *key, "--scenario", "ch5_base",
                                           "--set", "load.case=3", "--set", "duration=6", "--speed", "2",
                                           "--inject", "encoder_loss@3:4"], stdout=log, stderr=log))  # fmt: skip
            assert procs[1].wait(timeout=60) == 0
            deadline = time.monotonic() + 30  # until the estimates of the programme's last batch are in
            while time.monotonic() < deadline and not any(e["t"] > 5.95 for e in list(got["estimate"])):
                time.sleep(0.05)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
        router.close()
        log.close()
    events = [(e["event"], e["detail"], e["t"]) for e in got["event"]]
    onset = next(t for ev, d, t in events if (ev, d) == ("onset", "roller_encoder"))
    clearance = next(t for ev, d, t in events if (ev, d) == ("clearance", "roller_encoder"))
    assert 3.0 <= onset <= 3.1 and 4.0 <= clearance <= 4.2
    assert any(ev == "reinitialised" and 4.0 <= t <= 4.2 for ev, _, t in events)
    during = [e for e in got["estimate"] if onset + 0.02 < e["t"] < 4.0]
    assert during and all(
        e["degraded"] and e["condition"] == "unknown" and "roller_encoder" in e["faults"] for e in during
    )
    assert all(e["mu0"] is None or 0.0 < e["mu0"] < 2.0 for e in got["estimate"])  # never NaN on the wire
    safe = [c for c in got["command"] if onset + 0.05 < c["t"] < 4.0]
    assert safe and all(c["status"] == "fallback: degraded" and c.get("creepage_setpoint") is None for c in safe)
    after = [c for c in got["command"] if c["t"] > 5.0]
    assert after and not any(c["status"] == "fallback: degraded" for c in after)
    bad = [(e["t"], e["faults"]) for e in got["estimate"] if e["t"] > 4.3 and e["degraded"]]
    assert not bad, bad[:5]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("encoder_loss", "expected KIND"),
        ("melt@3", "fault kind 'melt'"),
        ("nan:i_beta@x", "numbers"),
        ("gain@5:4", "end 4.0 must be after"),
    ],
)
def test_injection_option_checked(text, message):
    from adhesion.params import ParameterError

    with pytest.raises(ParameterError, match=message):
        parse_injection(text)
    assert parse_injection("frozen:u_beta@3:3.5").column == "u_beta"
