"""The Rerun web viewer of `adhesion up --web`, in Debian's Chromium: found without an activated
venv, showing the stack's data, and every request the page makes staying on 127.0.0.1 (the
viewer's page asks Google, GitHub and Rerun's servers for fonts, releases, examples and
analytics unless told otherwise). A screenshot goes to tests/output/ for a person to look at."""

import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import stop_process
from test_overview_browser import ARGS, CHROMIUM, OUTPUT

from services.bus.sessions import free_port

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")


def test_up_web_serves_a_viewer_that_stays_on_loopback(tmp_path):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    zport, aport, web, grpc = free_port(), free_port(), free_port(), free_port()
    env = {**os.environ, "PATH": "/usr/bin:/bin"}  # no venv on PATH: up finds rerun beside its interpreter
    up = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--web", "--scenario", "oil_patch", "--zenoh-port", str(zport),
         "--api-port", str(aport), "--rerun-web-port", str(web), "--rerun-grpc-port", str(grpc),
         "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd")],
        stdout=open(tmp_path / "up.log", "w"), stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the viewer's page is served (through the proxy)
            try:
                urllib.request.urlopen(url, timeout=2).close()
                break
            except OSError:
                assert up.poll() is None, (tmp_path / "up.log").read_text()
                time.sleep(0.2)
        with urllib.request.urlopen(url, timeout=5) as r:
            assert "fonts.googleapis.com" not in r.read().decode()
            assert "connect-src 'self' http://127.0.0.1" in r.headers["Content-Security-Policy"]
        deadline = time.monotonic() + 120  # the stack's estimates are flowing (into the viewer too)
        while time.monotonic() < deadline and (friction_t(aport) or 0) < 2.0:
            assert up.poll() is None, (tmp_path / "up.log").read_text()
            time.sleep(0.2)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(url, wait_until="load")
            # data: the viewer's client pulls the recording from the gRPC proxy the dashboard logs to
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not any(f"127.0.0.1:{grpc}" in u for u in requests):
                page.wait_for_timeout(200)
            page.wait_for_timeout(3000)  # for the views to draw what the proxy holds
            try:  # for a person to look at; the outcomes asserted below do not depend on it
                page.screenshot(path=str(OUTPUT / "rerun-web-viewer.png"), timeout=30_000)
            except PlaywrightTimeout:  # seen on a machine whose Chromium draws WebGL in software, busy
                print("\nno screenshot: the viewer's page did not paint a frame within 30 s")
            browser.close()
        hosts = {u.split("/")[2] for u in requests if u.startswith("http")}
        assert f"127.0.0.1:{grpc}" in hosts, hosts  # it did fetch the stack's data
        assert all(h.startswith("127.0.0.1:") for h in hosts), hosts
        assert "tel.rerun.io" not in " ".join(requests) and "api.github.com" not in " ".join(requests)
    finally:
        stop_process(up)
    # the session is saved to the .rrd as well (it was not, while the web viewer was in use)
    assert Path(tmp_path / "s.rrd").stat().st_size > 10_000


def friction_t(port):
    import json

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/axles/axle1/friction", timeout=2) as r:
            return json.loads(r.read())["t"]
    except OSError:
        return None


def test_up_web_without_rerun_fails_with_one_line(tmp_path, monkeypatch, capsys):
    from dashboard.webviewer import ViewerMissing, find_rerun
    from services.commands import up

    assert Path(find_rerun()).parent == Path(sys.executable).parent  # beside the interpreter, no PATH needed
    # an interpreter whose directory holds no rerun, and a PATH without one
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(ViewerMissing, match="no rerun executable"):
        find_rerun()
    assert up.main(["--web", "--zenoh-port", str(free_port()), "--api-port", str(free_port())]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no rerun executable" in lines[0]  # before anything started: no dead URL
