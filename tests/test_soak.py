"""Soak: 8 axles at 10 kHz through router, estimator services and API for 2 minutes (the
benchmark script runs longer). The books must balance whatever the machine's speed: no batch
lost, duplicated or reordered, every sample the estimators took in estimated, every estimate
published stored by the API, every service alive. Latency and memory are printed, not asserted
(timing belongs in benchmarks/)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from soak import soak  # noqa: E402


def test_soak_8_axles_10khz_two_minutes(capsys):
    r = soak(axles=8, seconds=120.0, progress=lambda line: None)
    with capsys.disabled():
        print("\nsoak:", {k: round(v, 2) if isinstance(v, float) else v for k, v in r.items() if k[0] != "_"})
    assert r["services alive"] and r["axles reporting"] == 8
    assert r["batches lost"] == 0 and r["batches duplicated"] == 0 and r["batches reordered"] == 0
    assert r["samples estimated"] == r["samples in (to the last status)"] > 0.25 * r["samples published"]
    assert r["estimates stored by the API"] >= r["estimates received"] > 0
