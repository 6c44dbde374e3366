"""The stack as separate processes on loopback, each killed with SIGKILL during a run and
started again, and the router restarted: the others carry on, the estimator is back, the API's
history keeps every estimate that was stored before its kill, and the outage is a gap."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.error
import urllib.request

from conftest import wait_for

from services.bus.auth import write_key_file
from services.bus.sessions import free_port, open_router

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


class Stack:
    def __init__(self, tmp_path):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.api_port = free_port()
        self.db = tmp_path / "restarts.sqlite"
        self.logs = tmp_path
        self.router = open_router(self.endpoint)
        self.procs: dict[str, subprocess.Popen] = {}
        key = ["--command-key-file", str(write_key_file(tmp_path / "command.key"))]
        self.commands = {
            "estimate": ["estimate", "--connect", self.endpoint, *key],
            "api": ["api", "--connect", self.endpoint, "--port", str(self.api_port), "--db", str(self.db)],
            "acquire": [
                "acquire",
                "--connect",
                self.endpoint,
                *key,
                "--scenario",
                "ch5_base",
                "--set",
                "load.case=3",
                "--speed",
                "1",
                "--repeat",
            ],
        }

    def start(self, name):
        log = open(self.logs / f"{name}.log", "a")
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "services", *self.commands[name]], stdout=log, stderr=subprocess.STDOUT, env=ENV
        )
        return time.monotonic()

    def kill(self, name):
        p = self.procs.pop(name)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)

    def get(self, path):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.api_port}{path}", timeout=3) as r:
                return json.loads(r.read())
        except (urllib.error.URLError, ConnectionError, OSError):
            return None

    def wait_for(self, what, predicate, timeout=30.0):
        return wait_for(what, predicate, timeout, poll=0.02, hint=f"; logs in {self.logs}")

    def stored(self):
        with sqlite3.connect(self.db) as db:
            return db.execute("SELECT COUNT(*), MAX(t) FROM estimates").fetchone()

    def close(self):
        for name in list(self.procs):
            self.kill(name)
        self.router.close()


def fresh_estimate(stack, after_t):
    """The latest estimate's time if it is newer than after_t (and the API is up)."""
    fr = stack.get("/axles/axle1/friction")
    return fr and not fr["stale"] and fr["t"] > after_t and fr["t"]


def test_sigkill_each_service_and_restart_the_router(tmp_path):
    stack = Stack(tmp_path)
    try:
        for name in ("estimate", "api", "acquire"):
            stack.start(name)
        t0 = stack.wait_for("the first estimates", lambda: fresh_estimate(stack, 0.5), timeout=60)

        # --- the estimator: killed, the rig and the API carry on, back soon after its restart
        stack.kill("estimate")
        time.sleep(1.0)
        assert stack.get("/health")["status"] == "ok"  # the API is still serving
        t_kill = stack.get("/axles/axle1/friction")["t"]
        started = stack.start("estimate")
        t_back = stack.wait_for("the estimator back", lambda: fresh_estimate(stack, t_kill), timeout=20)
        estimator_back_s = time.monotonic() - started
        print(f"estimator: first estimate {estimator_back_s:.2f} s after its restart")
        assert estimator_back_s < 5.0
        assert t_back - t_kill > 0.9  # the samples of the outage were never estimated

        # --- the API: everything committed before the kill is there after its restart
        stack.wait_for("more estimates", lambda: fresh_estimate(stack, t_back + 1.0))
        count_before, max_t_before = stack.stored()
        stack.kill("api")
        time.sleep(1.0)
        stack.start("api")
        stack.wait_for("the API back", lambda: fresh_estimate(stack, max_t_before + 1.0))
        with sqlite3.connect(stack.db) as db:
            kept = db.execute("SELECT COUNT(*) FROM estimates WHERE t <= ?", (max_t_before,)).fetchone()[0]
        assert kept >= count_before
        # the store, flushed every 0.1 s, holds estimates from after the outage
        hist = stack.wait_for(
            "stored estimates after the API's outage",
            lambda: (
                (h := stack.get(f"/axles/axle1/history?start={t0}&limit=10000"))
                and h["estimates"]
                and h["estimates"][-1]["t"] > max_t_before + 1.0
                and h
            ),
        )
        gaps = [(g["after"], g["before"]) for g in hist["gaps"]]
        # the estimator's outage and the API's outage, each a gap of about a second or more
        # (it ends at the restarted estimator's first estimate, at or before the one polled first)
        assert any(a <= t_kill + 0.05 and t_kill + 0.9 < b <= t_back for a, b in gaps), (gaps, t_kill, t_back)
        assert any(a <= max_t_before + 0.05 and b - a > 0.9 for a, b in gaps), gaps

        # --- the router: stopped for a second; every client reconnects by itself
        stack.router.close()
        time.sleep(1.0)
        assert stack.get("/health")["status"] == "ok"
        t_router = stack.get("/axles/axle1/friction")["t"]
        stack.router = open_router(stack.endpoint)
        reopened = time.monotonic()
        stack.wait_for("estimates through the new router", lambda: fresh_estimate(stack, t_router), timeout=20)
        print(f"router: estimates again {time.monotonic() - reopened:.2f} s after it came back")

        # --- the acquisition: killed and started again; the estimator starts a new filter
        stack.kill("acquire")
        time.sleep(0.5)
        stack.start("acquire")
        stack.wait_for(
            "the source's new run",
            lambda: any(e["event"] == "source_restart" for e in stack.get("/events") or []),
            timeout=30,
        )
        assert all(p.poll() is None for p in stack.procs.values()), "a service died"
    finally:
        stack.close()
