"""The rig without its roller encoder (z3): the roller's speed from the motor's side and the load
(adhesion.estimators.roller_speed), scored on the model-plant programmes and on the mismatch
suite (plants that are not the rig file).

Per recording: the roller speed's RMS error (rad/s and per cent of its mean), the share within
2 sigma, the creepage's share within 2 sigma (+- 0.001), the share of time the wheel is read as
slipping against the truth's (|creepage| > 2 %), the calibration of the mu0 claims (definite
share, their 2-sigma coverage and wrong words; "low (uncertain)" share and how often it was
wrong), and the seconds of filter per second of recording. Markdown tables at the end; --plot
draws the roller's speed against the truth on the oil-loaded run and the gross slip of case 4.

Run: python benchmarks/z3_eval.py [--json FILE] [--plot docs/z3-roller.png]   (about a minute)
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from adhesion.calibration import MISMATCH_SUITE, calibration
from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.evaluate import markdown_table
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate

PROGRAMMES = (
    ("ch5_base case 3 (1.0 ohm)", "ch5_base", {"load": {"case": 3}, "duration": 15.0}),
    ("ch5_water case 4 (1.0 ohm: gross slip)", "ch5_water", {"load": {"case": 4}, "duration": 15.0}),
    ("ch5_oil case 2 (4.5 ohm)", "ch5_oil", {"load": {"case": 2}, "duration": 15.0}),
    ("ch5_water case 0 (no load)", "ch5_water", {"load": {"case": 0}, "duration": 15.0}),
    ("oil_patch (no load)", "oil_patch", {}),
    ("braking_low (no load)", "braking_low", {}),
    ("ch4_5_ukf (gradient load, no law)", "ch4_5_ukf", {}),
)


def score(label: str, family: str, sc, rec, seconds: float, est) -> dict:
    after = rec["t"] > 0.5
    w, w_true, sd = est["omega_roller"][after], rec["true_omega_roller"][after], est["omega_roller_std"][after]
    gamma_err = np.abs(est["creepage"] - rec["true_creepage"])[after]
    slipping = np.abs(rec["true_creepage"][after]) > 0.02
    read = est["wheel_slipping"][after] > 0
    c = calibration(rec, est, sc, label, family)
    return {
        "recording": label,
        "family": family,
        "roller_rms_rad_s": float(np.sqrt(np.mean((w - w_true) ** 2))),
        "roller_rms_percent": float(100 * np.sqrt(np.mean((w - w_true) ** 2)) / max(np.mean(np.abs(w_true)), 1e-9)),
        "roller_within_2sigma": float(np.mean(np.abs(w - w_true) <= 2 * sd)),
        "creepage_within_2sigma": float(np.mean(gamma_err <= 2 * est["creepage_std"][after] + 1e-3)),
        "slip_true_share": float(slipping.mean()),
        "slip_read_share": float(read.mean()),
        "slip_read_when_true": float(read[slipping].mean()) if slipping.any() else float("nan"),
        "definite_share": c.definite_share,
        "definite_coverage": c.coverage,
        "definite_wrong": c.wrong_definite,
        "uncertain_share": c.uncertain_share,
        "uncertain_wrong": c.uncertain_wrong,
        "filter_s_per_s": seconds / float(rec["t"][-1] - rec["t"][0]),
    }


def run(label, family, sc, progress) -> tuple[dict, object, object]:
    rec = simulate(sc)
    t0 = time.perf_counter()
    est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z3"))
    row = score(label, family, sc, rec, time.perf_counter() - t0, est)
    progress(label, row)
    return row, rec, est


def plot(pairs, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 2, figsize=(12, 3.2 * len(pairs)), squeeze=False)
    for row, (label, rec, est) in zip(axes, pairs, strict=True):
        t = rec["t"]
        step = max(1, len(t) // 4000)
        ax = row[0]
        w, sd = est["omega_roller"][::step], est["omega_roller_std"][::step]
        ax.fill_between(t[::step], w - 2 * sd, w + 2 * sd, color="tab:blue", alpha=0.25, label="estimate +- 2 sigma")
        ax.plot(t[::step], w, color="tab:blue", lw=0.9)
        ax.plot(t[::step], rec["true_omega_roller"][::step], "k--", lw=0.8, label="roller (truth)")
        ax.plot(
            t[::step],
            rec["omega_motor"][::step] / 6.0,
            color="tab:orange",
            lw=0.6,
            alpha=0.7,
            label="wheel, in roller terms",
        )
        ax.set_ylabel("rad/s")
        ax.set_title(f"{label}: roller speed without its encoder", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
        ax = row[1]
        g, gs = est["creepage"][::step], est["creepage_std"][::step]
        ax.fill_between(t[::step], g - 2 * gs, g + 2 * gs, color="tab:green", alpha=0.25, label="creepage +- 2 sigma")
        ax.plot(t[::step], g, color="tab:green", lw=0.9)
        ax.plot(t[::step], rec["true_creepage"][::step], "k--", lw=0.8, label="truth")
        ax.set_ylabel("creepage")
        ax.set_title("creepage; mu0 told only where the wheel slips", fontsize=9)
        ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"plot {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the rows as JSON")
    ap.add_argument("--plot", help="draw two runs (PNG)")
    args = ap.parse_args()

    def progress(label, row):
        print(
            f"  {label:52s} roller {row['roller_rms_percent']:5.2f} %, within 2 sigma "
            f"{row['roller_within_2sigma']:.3f}; slip read {row['slip_read_share']:.2f} "
            f"(true {row['slip_true_share']:.2f}); filter {row['filter_s_per_s']:.3f} s/s",
            flush=True,
        )

    rows, pairs = [], []
    print("model-plant programmes")
    for label, name, over in PROGRAMMES:
        row, rec, est = run(label, "programme", load_scenario(name, over), progress)
        rows.append(row)
        if name in ("ch5_oil", "ch5_water") and len(pairs) < 2 and over["load"]["case"] in (2, 4):
            pairs.append((label, rec, est))
    print("mismatch suite")
    for case in MISMATCH_SUITE:
        rows.append(run(case.label, case.family, case.load(), progress)[0])
    header = [
        "recording",
        "family",
        "roller RMS",
        "within 2 sigma",
        "creepage within 2 sigma",
        "slip read / true",
        "definite share",
        "definite coverage",
        "definite wrong",
        "low (uncertain) share",
        "its wrong share",
    ]
    table = [[r["recording"], r["family"], f"{r['roller_rms_rad_s']:.3f} rad/s ({r['roller_rms_percent']:.1f} %)",
              f"{r['roller_within_2sigma']:.3f}", f"{r['creepage_within_2sigma']:.3f}",
              f"{r['slip_read_share']:.2f} / {r['slip_true_share']:.2f}", f"{r['definite_share']:.3f}",
              "-" if not r["definite_share"] else f"{r['definite_coverage']:.2f}",
              "-" if not r["definite_share"] else f"{r['definite_wrong']:.2f}", f"{r['uncertain_share']:.2f}",
              "-" if not r["uncertain_share"] else f"{r['uncertain_wrong']:.2f}"] for r in rows]  # fmt: skip
    print()
    print(markdown_table(header, table))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
        print(f"json {args.json}")
    if args.plot:
        plot(pairs, args.plot)


if __name__ == "__main__":
    main()
