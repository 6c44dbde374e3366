"""Half an hour of the demo drive on the real stack (compressed: 2 kHz samples in 50 ms batches at
10x real time, 3 minutes, re-adhesion control on; at 20x this 2-core machine's estimator fell
550 s of programme behind over an hour, and its commands were refused as stale), then
the overview and the session report in Chromium as an engineer would open them the next morning:
the tile live with its minute of sparklines, alarms with clock and programme time, the report with
the truth the simulated source announced. Screenshots for docs/ in tests/output/."""

import json
import subprocess
import sys
import time
import urllib.request

import pytest
from conftest import stop_process
from test_overview_browser import ARGS, CHROMIUM, OUTPUT

from services.bus.sessions import free_port

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
PROGRAMME_MINUTES = 30


def get(port, path):
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
        return json.loads(r.read())


def test_half_an_hour_of_demo_on_the_page_and_in_the_report(tmp_path):
    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    zport, aport = free_port(), free_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "services", "up", "--speed", "10", "--batch", "0.05", "--set", "sample_rate=2000",
         "--zenoh-port",
         str(zport), "--api-port", str(aport), "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd")],
        stdout=open(tmp_path / "up.log", "w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60 * PROGRAMME_MINUTES / 10 + 600  # bounded, never a sleep for the result
        t = 0.0
        while t < 60 * PROGRAMME_MINUTES and time.monotonic() < deadline:
            assert up.poll() is None, (tmp_path / "up.log").read_text()[-2000:]
            try:
                t = get(aport, "/axles/axle1/friction")["t"] or 0.0
            except OSError:
                pass
            time.sleep(1.0)
        assert t >= 60 * PROGRAMME_MINUTES, f"the stack reached {t:.0f} s of programme"
        events = get(aport, "/events?limit=10000")
        assert not [e for e in events if e["event"] in ("reinitialised", "covariance_restart")], events[:5]
        assert sum(e["event"] == "programme" for e in events) > 20  # the contact changes, with their truth
        session = get(aport, "/sessions")[0]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            outside = []
            page.on("request", lambda r: outside.append(r.url) if "127.0.0.1" not in r.url else None)
            page.goto(f"http://127.0.0.1:{aport}/")
            tile = '.tile[data-axle="rig/axle1"]'
            page.wait_for_selector(f"{tile}:not(.stale)", timeout=5000)
            page.wait_for_selector("#alarms tbody tr", timeout=5000)
            assert "UTC (t " in page.locator("#alarms tbody tr").first.inner_text()
            page.screenshot(path=str(OUTPUT / "overview-after-half-an-hour.png"), full_page=True)
            # the report of half an hour is rendered while the stack still runs at ten times real
            # time on two cores: bounded, but not by playwright's 30 s default
            page.goto(f"http://127.0.0.1:{aport}/sessions/{session['id']}/report", timeout=180_000)
            page.wait_for_selector("h2#friction", timeout=60_000)
            assert page.locator("img").count() >= 2
            page.screenshot(path=str(OUTPUT / "report-after-half-an-hour.png"), full_page=False)
            browser.close()
        assert outside == [], outside
    finally:
        stop_process(up)
