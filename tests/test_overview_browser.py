"""The overview page in Debian's Chromium, headless, driven by Playwright against the real
uvicorn server on loopback: a tile per axle, a tile turns to low within 1 s of the drop, the
alarm appears, no console errors, a phone width works; screenshots in tests/output/ for a
person to look at. The page is static and fetches nothing from outside."""

import json
import shutil
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from test_api import Server, estimate

from services.api import ApiSettings

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
OUTPUT = Path(__file__).resolve().parent / "output"
ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-sync",
    "--disable-component-update",
    "--no-first-run",
    "--disable-quic",
]

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")


def _start_up(args: list[str], tmp_path, ready_path: str, timeout: float):
    """`adhesion up` with ``args`` on free ports, waited for until the API answers ``ready_path``
    (bounded by ``timeout`` s); (process, page URL, API port)."""
    import subprocess
    import sys

    from services.bus.sessions import free_port

    zport, aport = free_port(), free_port()
    up = subprocess.Popen([sys.executable, "-m", "services", "up", *args, "--zenoh-port", str(zport), "--api-port",
                           str(aport), "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd")],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    url = f"http://127.0.0.1:{aport}/"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url + ready_path, timeout=2).close()
            break
        except OSError:
            time.sleep(0.2)
    return up, url, aport


def feed(hub, stop, state):
    """Two axles at 100 Hz: axle1 wet until state['drop'] is set, then low; axle2 dry."""
    t = 0.0
    while not stop.is_set():
        t += 0.01
        low = state.get("drop") is not None
        hub.ingest(
            "estimate",
            {
                **estimate(t, mu0=0.07 if low else 0.3, condition="low" if low else "wet"),
                "torque_limit": 3.2,
                "degraded": False,
                "faults": [],
            },
        )
        hub.ingest("estimate", estimate(t, mu0=0.5, condition="dry", axle="axle2"))
        if low and not state.get("alarmed"):
            hub.ingest("alarm", {"v": 1, "kind": "alarm", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": t,
                                 "event": "onset", "condition": "low"})  # fmt: skip
            state["alarmed"] = True
        time.sleep(0.01)


def test_overview_in_chromium(tmp_path):
    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    with Server(ApiSettings(db=str(tmp_path / "o.sqlite"))) as s:
        url = f"http://127.0.0.1:{s.port}/"
        with urllib.request.urlopen(url, timeout=5) as r:
            html = r.read().decode()
        assert "http://" not in html.replace("http://www.w3.org", "") and "https://" not in html  # nothing external
        stop, state = threading.Event(), {}
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors, outside = [], []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: outside.append(r.url) if not r.url.startswith(url) else None)
            page.goto(url)
            page.wait_for_selector("#empty", state="visible", timeout=5000)  # an empty store says so
            feeder = threading.Thread(target=feed, args=(s.app.state.hub, stop, state), daemon=True)
            feeder.start()
            try:
                page.wait_for_selector('.tile[data-axle="t1/axle1"][data-condition="wet"]', timeout=10_000)
                page.wait_for_selector('.tile[data-axle="t1/axle2"][data-condition="dry"]', timeout=10_000)
                assert page.locator(".vehicle h3").inner_text() == "Vehicle t1"
                assert "torque limit 3.20 N m" in page.locator('.tile[data-axle="t1/axle1"]').inner_text()
                page.wait_for_timeout(1500)  # sparklines fill
                page.screenshot(path=str(OUTPUT / "overview-1280.png"), full_page=True)
                state["drop"] = time.monotonic()
                page.wait_for_selector('.tile[data-axle="t1/axle1"][data-condition="low"]', timeout=1000)
                turned = time.monotonic() - state["drop"]
                print(f"\ntile turned to low {turned * 1e3:.0f} ms after the drop")
                assert turned < 1.0
                page.wait_for_selector("#alarms tbody tr", timeout=2000)
                row = page.locator("#alarms tbody tr").first.inner_text()
                assert "t1/axle1" in row and "active" in row and "low" in row
                mu0 = page.locator('.tile[data-axle="t1/axle1"] .mu0').inner_text()
                assert mu0.startswith("μ0 0.056 – 0.088")  # the interval the estimate carries
                page.screenshot(path=str(OUTPUT / "overview-low-1280.png"), full_page=True)
                page.set_viewport_size({"width": 390, "height": 844})
                page.wait_for_timeout(300)
                width = page.evaluate("document.documentElement.scrollWidth")
                assert width <= 390, f"the page scrolls sideways on a phone: {width} px"
                page.screenshot(path=str(OUTPUT / "overview-phone.png"), full_page=True)
            finally:
                stop.set()
                feeder.join(timeout=5)
            # the estimates stop: the tiles go stale by themselves
            page.wait_for_selector('.tile[data-axle="t1/axle2"].stale', timeout=3000)
            assert errors == [], errors
            assert outside == [], outside
            # the session's report, as a browser shows it: every plot decoded and drawn
            s.app.state.hub.flush()
            sid = json.loads(urllib.request.urlopen(url + "sessions", timeout=5).read())[0]["id"]
            page.set_viewport_size({"width": 1280, "height": 800})
            page.goto(f"{url}sessions/{sid}/report", timeout=60_000)
            titles = page.locator("h2").all_inner_texts()
            assert "Friction over time" in titles and "Low-adhesion alarms" in titles
            widths = page.eval_on_selector_all("img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)")
            assert len(widths) >= 1 and min(widths) > 300, widths
            page.screenshot(path=str(OUTPUT / "report.png"), full_page=True)
            assert errors == [], errors
            browser.close()
        code = urllib.request.Request(f"http://127.0.0.1:{s.port}/axles/nope/friction", headers={"Accept": "text/html"})
        try:
            urllib.request.urlopen(code, timeout=5)
            raise AssertionError("an unknown axle gave no error")
        except urllib.error.HTTPError as e:
            assert e.code == 404 and "<h1>Not found</h1>" in e.read().decode()
        with urllib.request.urlopen(f"http://127.0.0.1:{s.port}/overview/config", timeout=5) as r:
            assert json.loads(r.read())["stale_after"] == 1.0


def test_overview_on_the_real_stack(tmp_path):
    """`adhesion up` with the oil patch (oil 5.05 s into the programme): the estimator's estimates
    reach the page over the bus and SSE; the tile turns to low within 1 s of programme time
    after the oil, the alarm row appears, and after the API is killed and started again on
    its port the page reconnects by itself."""
    import signal
    import subprocess
    import sys

    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    up, url, aport = _start_up(["--scenario", "oil_patch"], tmp_path, "health", 60)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            tile = '.tile[data-axle="rig/axle1"]'
            page.wait_for_selector(f"{tile}:not(.stale)", timeout=30_000)
            # the programme repeats every 10 s; on a busy machine the stack may run behind it
            low = ", ".join(f'{tile}[data-condition="{w}"]' for w in ("very_low", "low", "low_or_very_low"))
            page.wait_for_selector(low, timeout=90_000)
            since = float(page.get_attribute(tile, "data-condition-since"))
            print(f"\ntile low at programme time {since:.3f} s (oil from 5.05 s)")
            # up repeats the 10 s programme (its times running on): a page that opens late on a
            # busy machine meets a later oil patch, 5.05 s into a later repetition
            assert 5.05 <= since % 10.0 <= 6.05
            page.wait_for_selector("#alarms tbody tr", timeout=5000)
            assert "rig/axle1" in page.locator("#alarms tbody tr").first.inner_text()
            page.screenshot(path=str(OUTPUT / "overview-stack.png"), full_page=True)
            # the API goes away (with the stack), then an API comes back on the same port
            up.send_signal(signal.SIGINT)
            up.wait(timeout=10)
            page.wait_for_selector("#link-state.lost", timeout=10_000)
            again = subprocess.Popen([sys.executable, "-m", "services", "api", "--no-bus", "--port", str(aport),
                                      "--db", str(tmp_path / "s.sqlite")], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)  # fmt: skip
            try:
                page.wait_for_selector("#link-state.live", timeout=20_000)  # EventSource retries by itself
            finally:
                again.send_signal(signal.SIGINT)
                again.wait(timeout=10)
            assert errors == [], errors
            browser.close()
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


def test_a_page_opened_late_is_full_from_the_first_second(tmp_path):
    """Opened on a running stack: the tile takes the latest estimate and a minute of history, so it
    is live and its sparklines drawn at once; mu0's axis fits the data; alarms show UTC time."""
    from playwright.sync_api import sync_playwright

    with Server(ApiSettings(db=str(tmp_path / "late.sqlite"), flush_period=0.02)) as s:
        hub = s.app.state.hub
        for k in range(3000):  # 30 s at 100 Hz, mu0 about 0.08, with one creepage spike
            msg = estimate(k * 0.01, mu0=0.08 + 0.005 * np.sin(k / 50))
            msg["creepage"] = 0.5 if k == 2500 else 0.02
            hub.ingest("estimate", msg)
        hub.ingest("alarm", {"v": 1, "kind": "alarm", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 12.5,
                             "event": "onset", "condition": "low"})  # fmt: skip
        assert hub.flush()
        stop = threading.Event()

        def go_on():  # the stack goes on estimating at 10 Hz
            t = 30.0
            while not stop.wait(0.1):
                t += 0.1
                hub.ingest("estimate", estimate(t, mu0=0.08))

        feeder = threading.Thread(target=go_on, daemon=True)
        feeder.start()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{s.port}/")
            tile = '.tile[data-axle="t1/axle1"]'
            page.wait_for_selector(f"{tile}:not(.stale)", timeout=3000)
            assert "μ0 0.0" in page.inner_text(f"{tile} .mu0") and "no estimate" not in page.inner_text(tile)
            drawn = page.evaluate("""() => { const c = document.querySelector('.tile canvas');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 3; i < d.length; i += 4) n += d[i] > 0; return n; }""")
            assert drawn > 500  # a minute of history drawn, not an empty canvas
            lo, hi = (float(x) for x in page.inner_text(f"{tile} .mu-range").strip("()").split(" – "))
            assert 0.0 <= lo < 0.075 and 0.085 < hi < 0.2  # around the data, not 0 - 0.6
            assert float(page.inner_text(f"{tile} .cr-range").split("–")[1].strip(" %)")) < 10  # the spike clipped
            assert "UTC (t 12.50 s)" in page.locator("#alarms tbody tr").first.inner_text()
            # the stored session is listed with its report
            page.wait_for_selector("#sessions li a", timeout=5000)
            assert page.get_attribute("#sessions li a", "href").startswith("/sessions/")
            assert "t1: " in page.inner_text("#sessions li") and page.is_hidden("#no-sessions")
            page.screenshot(path=str(OUTPUT / "overview-opened-late.png"), full_page=True)
            browser.close()
        stop.set()
        feeder.join(timeout=5)


def test_the_line_map_on_the_page_from_a_vehicle_line(tmp_path):
    """`adhesion up --vehicle-scenario vehicle_autumn`: the car's leading axle slips on the leaf
    film at km 3.20; its placed alarm reaches the API and the page draws the stretch on the
    line's strip, with its row in the table, without a reload."""
    import signal
    import subprocess

    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    up, url, _ = _start_up(["--vehicle-scenario", "vehicle_autumn", "--set", "duration=25"], tmp_path, "line", 120)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_selector("#line-strip rect.stretch", timeout=90_000)
            row = page.locator("#line tbody tr").first.inner_text()
            assert row.startswith("3.20") and "train1/axle1" in row, row
            assert not page.locator("#line-section").is_hidden()
            page.screenshot(path=str(OUTPUT / "overview-line.png"), full_page=True)
            assert errors == [], errors
            browser.close()
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(timeout=15)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
