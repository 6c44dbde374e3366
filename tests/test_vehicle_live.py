"""Vehicles on the bus, live (docs/VEHICLE.md): a simulated car publishes its axles and its own
sensors on a router on loopback; the estimator service estimates its speed and each axle's
adhesion and sends each axle a signed torque limit back; the API stores the alarms with their
place on the line and serves the line's map at /line. A second car on the same line later is
warned on the bus before it reaches the film the first one found."""

import json
import os
import subprocess
import sys
import threading
import urllib.request

import zenoh
from conftest import stop_process, wait_for

from services import bus
from services.bus.auth import key_from, write_key_file
from services.bus.sessions import free_port, open_router, session_config
from services.sources.vehicle import VehicleSource, VehicleSourceConfig

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
FILM_START = 3200.0  # m, the autumn line's first leaf film


def _get(port: int, path: str):
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
        return json.loads(r.read())


def test_two_trains_the_map_and_the_warning_ahead(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    api_port = free_port()
    router = open_router(endpoint)
    key_file = write_key_file(tmp_path / "command.key")
    log = open(tmp_path / "services.log", "w")
    ready = tmp_path / "estimator.ready"
    spawn = [sys.executable, "-m", "services"]
    procs = [
        subprocess.Popen([*spawn, "estimate", "--connect", endpoint, "--command-key-file", str(key_file),
                          "--vehicle-route", "vehicle_autumn", "--ready-file", str(ready)], stdout=log,
                         stderr=subprocess.STDOUT, env=ENV),
        subprocess.Popen([*spawn, "api", "--connect", endpoint, "--port", str(api_port), "--db",
                          str(tmp_path / "line.sqlite")], stdout=log, stderr=subprocess.STDOUT, env=ENV),
    ]  # fmt: skip
    session = zenoh.open(session_config("client", connect=[endpoint]))
    warnings, train2 = [], []
    lock = threading.Lock()

    def on_event(sample):
        msg = bus.decode_message(sample.payload.to_bytes(), "event")
        if msg["event"] == "low_adhesion_ahead":
            with lock:
                warnings.append((msg, train2[-1] if train2 else None))

    def on_car(sample):
        msg = bus.decode_message(sample.payload.to_bytes(), "estimate")
        with lock:
            train2.append((msg["t"], msg["position"]))

    subs = [
        session.declare_subscriber("adhesion/train2/car/event", on_event),
        session.declare_subscriber("adhesion/train2/car/estimate", on_car),
    ]
    try:
        wait_for("the estimator's kernels", ready.exists, timeout=300, hint=f"; log {tmp_path / 'services.log'}")
        wait_for("the API", lambda: _api_up(api_port), timeout=120)
        key = key_from(str(key_file))
        # the first train meets the film under traction; its drives take the estimator's limits
        first = VehicleSource(
            VehicleSourceConfig(
                vehicle="train1", scenario="vehicle_autumn", speed=1.0, overrides={"duration": 24.0}, bus_key=key
            ),
            session,
        )
        stats = first.run()
        print("train1 source:", stats)
        assert stats.commands > 4 * 1000 and stats.unbounded == 0, stats
        # its alarms, placed on the line, make the map
        line = wait_for(
            "the film on the map",
            lambda: [s for s in _get(api_port, "/line") if abs(1000 * s["start_km"] - FILM_START) < 20.0],
            timeout=30,
        )
        stretch = line[0]
        assert stretch["vehicles"] == ["train1"] and "train1/axle1" in stretch["axles"]
        assert stretch["mu_high"] < 0.134 and stretch["end_km"] > stretch["start_km"]
        alarms = _get(api_port, "/alarms?limit=50")
        onset = [a for a in alarms if a["vehicle"] == "train1" and a["event"] == "onset"]
        assert onset and all(a["position"] is not None for a in onset)
        # the second train, on the same line later, is told before it gets there
        second = VehicleSource(
            VehicleSourceConfig(
                vehicle="train2", scenario="vehicle_autumn", speed=1.0, overrides={"duration": 12.0}, bus_key=key
            ),
            session,
        )
        second.run()
        wait_for("the warning ahead", lambda: warnings, timeout=30)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        for p in procs:
            stop_process(p)
        router.close()
        log.close()
    msg, at = warnings[0]
    assert "km 3.2" in msg["detail"] and "train1/axle1" in msg["detail"]
    assert at is not None and at[1] < FILM_START - 50.0, at  # the car still short of the film
    assert len(warnings) == 1  # once per stretch


def _api_up(port: int) -> bool:
    """The API answers (its /health says 503 while the bus is still silent: not the question here)."""
    try:
        return _get(port, "/line") == []
    except OSError:
        return False
