"""Session reports: from a recording (the estimators compared against the simulator's truth)
and from the API's store over the real uvicorn server; sections, images that decode as PNG,
the alarm of the oil patch, 404 pages and reports that say what they lack."""

import base64
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from test_api import Server

from adhesion.params import load_rig
from adhesion.recording import write_recording
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services.api import ApiSettings
from services.commands import report

SECTIONS = (
    "Programme and rig",
    "Conditions",
    "Friction over time",
    "Creep curve (thesis Figure 5-5)",
    "Low-adhesion alarms",
)


def images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)]


def section_titles(page: str) -> list[str]:
    return re.findall(r"<h2[^>]*>(.*?)</h2>", page)


@pytest.fixture(scope="module")
def oil_patch_file(tmp_path_factory):
    sc = load_scenario("oil_patch", {"duration": 7.0})
    path = tmp_path_factory.mktemp("report") / "oil.parquet"
    write_recording(path, Simulator(sc).run())
    return path


def test_report_of_a_recording_compares_estimators(oil_patch_file, tmp_path):
    out = tmp_path / "r.html"
    done = subprocess.run(
        [sys.executable, "-m", "services", "report", str(oil_patch_file), "--compare", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    page = out.read_text()
    titles = section_titles(page)
    assert all(s in titles for s in SECTIONS) and "Estimators compared (thesis Tables 5-2, 5-3)" in titles
    pngs = images(page)
    assert len(pngs) >= 2 and all(p.startswith(b"\x89PNG\r\n\x1a\n") and len(p) > 5000 for p in pngs)
    assert "http://" not in page and "https://" not in page  # opens offline
    assert "oil_patch" in page
    # the oil at 5.05 s raised the alarm, on the estimate, within 0.1 s
    onset = float(re.search(r"<td>axle1</td><td>([0-9.]+)</td>", page.split("Low-adhesion alarms")[1]).group(1))
    assert 5.05 <= onset <= 5.15
    table = page.split("Estimators compared")[1]
    rows = re.findall(r"<tr><td>((?:UKF|EKF)[^<]*)</td><td>([0-9.]+)</td><td>[0-9]+ %</td><td>([0-9.]+)</td>", table)
    assert [r[0] for r in rows] == ["UKF z1", "UKF z2", "EKF z1"]
    for _, last_mu0, rms in rows:  # on the oil (0.04) and close to the truth where definite
        assert float(last_mu0) == pytest.approx(0.04, abs=0.01) and float(rms) < 0.02


def test_report_without_estimates_says_so():
    page = report.render(report.SessionData(title="empty", source="a test", programme="none", rig=load_rig(), axles=[]))
    assert "What this report could not show" in page and "No estimates" in page
    assert images(page) == []


def estimate(t, mu0, condition, creepage):
    force = 284.45 * mu0 * np.tanh(creepage * 80)  # a plausible curve, saturating near mu0 F_N
    return {"v": 1, "kind": "estimate", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": t, "mu0": mu0,
            "mu0_std": 0.005, "mu": mu0, "creepage": creepage, "creep_force": float(force), "t_e": 1.0,
            "t_load": 5.0, "omega_roller": 15.0, "condition": condition}  # fmt: skip


def test_sessions_and_their_report_over_http(tmp_path):
    with Server(ApiSettings(db=str(tmp_path / "s.sqlite"), flush_period=0.02)) as s:
        assert s.get("/sessions") == (200, [])  # an empty store lists no session
        hub = s.app.state.hub
        rng = np.random.default_rng(3)
        for k in range(400):
            wet = k < 200
            hub.ingest(
                "estimate",
                estimate(k * 0.01, 0.3 if wet else 0.07, "wet" if wet else "low", float(rng.uniform(0.001, 0.05))),
            )
        hub.ingest("alarm", {"v": 1, "kind": "alarm", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 2.0,
                             "event": "onset", "condition": "low"})  # fmt: skip
        time.sleep(0.2)
        code, sessions = s.get("/sessions")
        assert code == 200 and len(sessions) == 1
        sid = sessions[0]["id"]
        assert sessions[0]["estimates"] == 400 and sessions[0]["axles"] == ["axle1"]
        with urllib.request.urlopen(f"http://127.0.0.1:{s.port}/sessions/{sid}/report", timeout=60) as r:
            assert r.headers["content-type"].startswith("text/html")
            page = r.read().decode()
        assert all(t in section_titles(page) for t in SECTIONS)
        assert len(images(page)) >= 2  # mu0 over time, a creep curve per condition
        assert "wet points" in page and "low points" in page
        assert "<td>axle1</td><td>2.00</td><td>not cleared</td>" in page
        req = urllib.request.Request(f"http://127.0.0.1:{s.port}/sessions/999/report", headers={"Accept": "text/html"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 404 and "no session 999" in err.value.read().decode()
    # the CLI reads the same store once the API is gone
    out = tmp_path / "cli.html"
    done = subprocess.run(
        [sys.executable, "-m", "services", "report", str(sid), "--db", str(tmp_path / "s.sqlite"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert all(t in section_titles(out.read_text()) for t in SECTIONS)
    done = subprocess.run(
        [sys.executable, "-m", "services", "report", "42", "--db", str(tmp_path / "s.sqlite")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "session 42: not in" in done.stderr


def test_truth_from_a_simulated_sources_programme_events():
    from services.commands.report import truth_from_programme

    events = [
        {"axle": "axle1", "event": "programme", "t": 0.0, "detail": "dry: mu0 0.550, D 0.60 from 0.00 s"},
        {"axle": "axle1", "event": "programme", "t": 5.0, "detail": "low: mu0 0.060, D 0.20 from 5.00 s"},
        {"axle": "axle2", "event": "programme", "t": 1.0, "detail": "wet: mu0 0.300, D 0.20 from 1.00 s"},
        {"axle": "axle1", "event": "onset", "t": 5.1, "detail": "roller_encoder"},
    ]
    truth = truth_from_programme(events, "axle1", np.array([1.0, 4.99, 5.0, 9.0]))
    assert truth["true_mu0"].tolist() == [0.55, 0.55, 0.06, 0.06]
    assert truth_from_programme(events, "axle3", np.array([1.0])) is None  # a real rig announces nothing


def test_polach_fit_says_what_it_knows_of_d(rig):
    from adhesion.identify import fit_polach, points_span

    g = np.concatenate([np.linspace(0.001, 0.05, 300), [1.3]])  # one estimate far out
    assert points_span(g)[1] < 0.06  # the curve is not drawn out to 130 %
    from adhesion.contact import CreepModel

    f = CreepModel(rig).force(g, 1.0, 0.3, 0.35)
    fit = fit_polach(g, f, np.full(g.shape, 1.0), rig)
    text = fit.d_text()
    assert ("held at its prior" in text) != ("95 % interval" in text)
    if fit.residual_ratio_fitted:
        assert 0.0 <= fit.residual_ratio_low <= fit.residual_ratio <= fit.residual_ratio_high <= 1.0
