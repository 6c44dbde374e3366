"""The multi-rate filter against the full-rate one, side by side in one run: on the model-plant
programmes and the mismatch suite, the mu0 error of each filter rate against the truth and
against the full-rate filter, its low-adhesion onsets against the full-rate ones, and the
filter's cost per sample.

mu0 is scored over the excited time (evaluate.excited_mask): elsewhere the data do not tell
it, the filters say so (unknown), and what they print there is a random walk.

Run: python benchmarks/filter_rate.py [--rates 5000 2500 2000 1000] [--json FILE] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from adhesion.calibration import MISMATCH_SUITE, START, MismatchCase
from adhesion.detect import low_adhesion_events
from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.evaluate import excited_mask, markdown_table
from adhesion.readhesion import run_closed_loop
from adhesion.simulate import simulate
from services.estimator.service import SERVICE_FILTER_RATE

# the model-plant programmes beyond the suite's matched cases
PROGRAMMES = (
    MismatchCase("ch4_5 programme, matched", "programme", "ch4_5_ukf", {}),
    MismatchCase("oil patch, matched", "programme", "oil_patch", {}),
    MismatchCase("oil case 2, matched", "programme", "ch5_oil", {"load": {"case": 2}, "duration": 10.0}),
    MismatchCase("oil patch under re-adhesion control", "programme", "oil_patch", {}),
    MismatchCase("braking on low adhesion, matched", "programme", "braking_low", {}),
)
CLOSED_LOOP = ("oil patch under re-adhesion control",)  # recorded with the controller in the loop


def onsets(est) -> np.ndarray:
    return np.array(
        [e.t for e in low_adhesion_events(np.asarray(est["t"]), np.asarray(est["condition"])) if e.kind == "onset"]
    )


def onset_shift(reference: np.ndarray, other: np.ndarray) -> float:
    """The largest time [s] between an onset of one and the nearest of the other, both ways
    (0 when neither has any, inf when only one has)."""
    if len(reference) == 0 and len(other) == 0:
        return 0.0
    if len(reference) == 0 or len(other) == 0:
        return math.inf
    a = max(float(np.min(np.abs(other - t))) for t in reference)
    b = max(float(np.min(np.abs(reference - t))) for t in other)
    return max(a, b)


def _rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def closed_loop_recording(sc):
    """The programme run under re-adhesion control on the service's own filter (its commands every
    10 ms, 5 ms late): the slip held small, the drive's torque moving within the filter's steps."""
    return run_closed_loop(sc, estimator=EstimatorSettings(filter_rate=SERVICE_FILTER_RATE), delay=0.005)


def compare(case: MismatchCase, rates: list[float | None], measurements: str = "z2") -> list[dict]:
    sc = case.load()
    rec = closed_loop_recording(sc) if case.label in CLOSED_LOOP else simulate(sc)
    t = np.asarray(rec["t"], float)
    scored = t > START
    excited = excited_mask(rec, sc)
    rows, full = [], None
    for rate in rates:
        settings = EstimatorSettings(measurements=measurements, filter_rate=rate)
        t0 = time.perf_counter()
        est, _ = estimate_recording(rec, sc.rig, settings)
        seconds = time.perf_counter() - t0
        mu0 = np.asarray(est["mu0"], float)
        known = scored & (np.asarray(est["certainty"]) != "unknown")
        if full is None:
            full = (mu0, onsets(est))
        row = {
            "case": case.label,
            "family": case.family,
            "filter_rate_hz": rate or rec.rate,
            "us_per_sample": 1e6 * seconds / len(rec),
            "mu0_rms": _rms((mu0 - rec["true_mu0"])[scored]),
            "mu0_rms_excited": _rms((mu0 - rec["true_mu0"])[excited]) if excited.any() else math.nan,
            "mu0_rms_known": _rms((mu0 - rec["true_mu0"])[known]),
            "known_share": float(known.sum() / max(scored.sum(), 1)),
            "mu0_rms_from_full": _rms((mu0 - full[0])[excited]) if excited.any() else math.nan,
            "onsets": len(onsets(est)),
            "onset_shift_s": onset_shift(full[1], onsets(est)),
        }
        rows.append(row)
    for row in rows:
        row["mu0_rms_change"] = row["mu0_rms_excited"] - rows[0]["mu0_rms_excited"]
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[5000.0, 2500.0, 2000.0, 1000.0])
    ap.add_argument(
        "--measurements",
        default="z2",
        choices=("z1", "z2"),
        help="the filter's measurements (default z2, the estimator service's)",
    )
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--quick", action="store_true", help="the programmes and the matched cases only")
    args = ap.parse_args(argv)
    cases = PROGRAMMES + tuple(c for c in MISMATCH_SUITE if not args.quick or c.family == "matched")
    rates = [None, *args.rates]
    rows: list[dict] = []
    for i, case in enumerate(cases):
        started = time.perf_counter()
        rows += compare(case, rates, args.measurements)
        print(f"[{i + 1}/{len(cases)}] {case.label} ({time.perf_counter() - started:.0f} s)", flush=True)
    header = ["case", "filter rate Hz", "us/sample", "mu0 RMS excited", "change", "from full, excited",
              "mu0 RMS known", "known share", "onsets", "onset shift s"]  # fmt: skip
    table = [[r["case"], r["filter_rate_hz"], r["us_per_sample"], r["mu0_rms_excited"], r["mu0_rms_change"],
              r["mu0_rms_from_full"], r["mu0_rms_known"], r["known_share"], r["onsets"], r["onset_shift_s"]]
             for r in rows]  # fmt: skip
    print(markdown_table(header, table))
    summary = []
    for rate in rates:
        mine = [r for r in rows if r["filter_rate_hz"] == (rate or rows[0]["filter_rate_hz"])]
        summary.append(
            [
                rate or "every sample",
                float(np.median([r["us_per_sample"] for r in mine])),
                float(np.nanmax([r["mu0_rms_change"] for r in mine])),
                float(np.nanmax([r["mu0_rms_from_full"] for r in mine])),
                max(r["onset_shift_s"] for r in mine),
            ]
        )
    print()
    print(markdown_table(["filter rate Hz", "median us/sample (replay)", "worst change of mu0 RMS excited",
                          "worst RMS from full, excited", "worst onset shift s"], summary))  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "summary": summary}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
