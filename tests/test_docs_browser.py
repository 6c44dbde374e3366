"""/docs in Chromium with the network closed: Swagger UI from the project's own files renders every
operation, and the page asks nothing of any other host (no CDN)."""

import json
import urllib.request

import pytest
from test_api import Server
from test_overview_browser import ARGS, CHROMIUM, OUTPUT

from services.api import ApiSettings

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")


def test_docs_render_offline(tmp_path):
    from playwright.sync_api import sync_playwright

    OUTPUT.mkdir(exist_ok=True)
    with Server(ApiSettings(db=str(tmp_path / "d.sqlite"))) as s:
        base = f"http://127.0.0.1:{s.port}"
        with urllib.request.urlopen(base + "/openapi.json", timeout=5) as r:
            spec = json.loads(r.read())
        assert "/ws" in spec["info"]["description"] and "torque_limit" in spec["info"]["description"]
        assert "404" in spec["paths"]["/axles/{axle}/friction"]["get"]["responses"]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            outside = []
            page.on("request", lambda r: outside.append(r.url) if not r.url.startswith(base) else None)
            page.goto(base + "/docs")
            page.get_by_text("/axles/{axle}/friction", exact=True).first.wait_for(timeout=15_000)
            assert page.locator(".opblock").count() >= len([m for p in spec["paths"].values() for m in p])
            page.screenshot(path=str(OUTPUT / "docs.png"))
            assert page.get_by_text("Live streams").count() >= 1  # the description, with /ws and the fields
            browser.close()
        assert outside == [], outside
