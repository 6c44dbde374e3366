"""`adhesion up`: the stack as processes on loopback, stopped by Ctrl-C within 3 s."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest

from services.bus.sessions import free_port


def children_of(pid):
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def test_up_serves_the_friction_and_stops_on_ctrl_c(tmp_path):
    zport, aport = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--scenario", "oil_patch", "--speed", "2", "--zenoh-port",
         str(zport), "--api-port", str(aport), "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the API is up
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{aport}/health", timeout=2).close()
                break
            except (urllib.error.URLError, ConnectionError, OSError):
                time.sleep(0.2)
        sse, ws = [], []

        def listen_sse():
            with urllib.request.urlopen(f"http://127.0.0.1:{aport}/stream", timeout=30) as r:
                for line in r:
                    sse.append(line.decode())
                    if line.startswith(b"event: alarm"):
                        return

        def listen_ws():
            from websockets.sync.client import connect

            with connect(f"ws://127.0.0.1:{aport}/ws", open_timeout=10) as c:
                while True:
                    msg = json.loads(c.recv(timeout=30))
                    ws.append(msg)
                    if msg["event"] == "alarm":
                        return

        threads = [threading.Thread(target=f, daemon=True) for f in (listen_sse, listen_ws)]
        for th in threads:
            th.start()
        for th in threads:  # the oil patch at 5.05 s of the programme raises the alarm
            th.join(timeout=40)
        assert any(line.startswith("event: estimate") for line in sse)
        assert any(line.startswith("event: alarm") for line in sse)
        assert any(m["event"] == "estimate" for m in ws)
        alarm = [m for m in ws if m["event"] == "alarm"][0]["data"]
        # an onset says a word whose every band is a low-adhesion one (a band, or low or very low)
        assert alarm["event"] == "onset" and alarm["condition"] in ("low", "very_low", "low_or_very_low")
        # on the oil (0.04) the served friction is within 0.03 of the truth
        friction = {"t": 0.0}
        deadline = time.monotonic() + 20
        while friction["t"] < 5.5 and time.monotonic() < deadline:
            with urllib.request.urlopen(f"http://127.0.0.1:{aport}/axles/axle1/friction", timeout=2) as r:
                friction = json.loads(r.read())
            time.sleep(0.1)
        assert 5.5 <= friction["t"] < 8.0 and abs(friction["mu0"] - 0.04) < 0.03
        kids = children_of(proc.pid)
        assert len(kids) == 4
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        assert time.monotonic() - t0 < 3.0  # the issue: within 3 s (2.5 s grace, then SIGKILL)
        for pid in kids:
            assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
        assert proc.returncode == 0
        assert (tmp_path / "s.rrd").stat().st_size > 10_000  # the dashboard saved the session
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_no_service_outlives_a_killed_up(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--zenoh-port", str(free_port()), "--api-port",
         str(free_port()), "--db", str(tmp_path / "k.sqlite"), "--rrd", str(tmp_path / "k.rrd")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    kids = []
    while len(kids) < 4 and time.monotonic() < deadline:
        kids = children_of(proc.pid)
        time.sleep(0.2)
    assert len(kids) == 4
    proc.kill()  # SIGKILL: up cannot clean up
    proc.wait(timeout=5)
    deadline = time.monotonic() + 10
    alive = kids
    while alive and time.monotonic() < deadline:
        alive = [k for k in kids if os.path.exists(f"/proc/{k}") and open(f"/proc/{k}/stat").read().split()[2] != "Z"]
        time.sleep(0.2)
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive


KEYS = {service: f"/k-{service}" for service in ("estimator", "source", "api", "dashboard")}


def test_up_shares_the_axles_between_estimators_by_key_expression():
    from services.commands.up import _services, build_parser

    args = build_parser().parse_args(["--axles", "5", "--estimators", "2", "--vehicle", "t7"])
    first, sources = _services(args, "tcp/127.0.0.1:7447", KEYS, ["/r0", "/r1"])
    estimators = [svc for svc in first if svc.name.startswith("estimator")]
    served = [[a for flag, a in zip(svc.args, svc.args[1:], strict=False) if flag == "--axles"] for svc in estimators]
    assert served == [
        ["adhesion/t7/axle1", "adhesion/t7/axle3", "adhesion/t7/axle5"],
        ["adhesion/t7/axle2", "adhesion/t7/axle4"],
    ]
    assert [svc.args[svc.args.index("--ready-file") + 1] for svc in estimators] == ["/r0", "/r1"]
    assert len(sources) == 5
    # each service is given the file of its own roles' keys, not the run's key
    given = {svc.name: svc.args[svc.args.index("--key-file") + 1] for svc in [*first, *sources]}
    assert given == {"estimator 1": "/k-estimator", "estimator 2": "/k-estimator", "api": "/k-api",
                     "dashboard": "/k-dashboard", **{f"acquire axle{k}": "/k-source" for k in range(1, 6)}}  # fmt: skip
    one, _ = _services(build_parser().parse_args(["--vehicle", "t7"]), "tcp/127.0.0.1:7447", KEYS, ["/r0"])
    assert "--vehicle" in one[0].args and "--axles" not in one[0].args


def test_up_passes_the_estimators_work_on_and_checks_it_before_starting(capsys):
    from services.commands.up import _services, build_parser, main

    args = build_parser().parse_args(["--filter-rate", "1000", "--estimate-rate", "25", "--step-down-lag", "0.03"])
    estimators, _ = _services(args, "tcp/127.0.0.1:7447", KEYS, ["/r0"])
    command = estimators[0].args
    for option, value in (("--filter-rate", "1000"), ("--estimate-rate", "25"), ("--step-down-lag", "0.03")):
        assert command[command.index(option) + 1] == value
    plain, _ = _services(build_parser().parse_args([]), "tcp/127.0.0.1:7447", KEYS, ["/r0"])
    assert "--filter-rate" not in plain[0].args  # the estimator's own default
    with pytest.raises(SystemExit):
        main(["--step-down-lag", "soon", "--duration", "1"])
    assert "--step-down-lag" in capsys.readouterr().err


def test_up_restarts_an_api_that_stops_answering(tmp_path):
    """The API frozen (SIGSTOP: alive, silent) is found by up's probe of /health, killed and
    started again; the event says why."""
    zport, aport = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--scenario", "ch5_base", "--zenoh-port", str(zport), "--api-port",
         str(aport), "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd"), "--hang-after", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip

    def health(timeout=2.0) -> bool:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{aport}/health", timeout=timeout).close()
        except urllib.error.HTTPError:
            return True  # degraded, but answering
        except OSError:
            return False
        return True

    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # the stack serves an estimate: up supervises (and probes) it
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{aport}/axles/axle1/friction", timeout=2).close()
                break
            except OSError:
                time.sleep(0.2)
        api = [
            pid for pid in children_of(proc.pid) if " api " in open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
        ]
        assert len(api) == 1
        os.kill(api[0], signal.SIGSTOP)
        # found hung 3 s after up's probe last heard it (or, had the probe not heard it yet, 120 s
        # after its start): a bounded wait for the outcome, not a sleep
        deadline = time.monotonic() + 200
        while (os.path.exists(f"/proc/{api[0]}") or not health()) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not os.path.exists(f"/proc/{api[0]}") and health()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        assert "api stopped answering" in out and "api exited with -9" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
