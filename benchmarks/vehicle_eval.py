"""The vehicle estimators on every shipped vehicle programme, and on cars that are not their file.

Per programme, with the car sensors it has: the car's speed error (RMS, largest, share within
2 sigma), the largest position error, all-axles slip precision and recall, each axle's slip
and low-adhesion precision and recall, the mapped stretches' ends against the films', the
longest stretch mapped where there is no film, and the share of the definite condition words
that exclude the truth. Each figure is checked against its target (issue 38). Then the same
with fewer car sensors, and on a heavier car, a draggier one and one on worn wheels with the
nominal file. Writes docs/vehicle_figures.md (and --json); --plot draws the autumn run.

Run: python benchmarks/vehicle_eval.py [--out docs/vehicle_figures.md] [--plot docs/vehicle-autumn.png]
(about two minutes)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np

from adhesion.detect import word_excludes
from adhesion.estimators.vehicle_speed import VehicleSpeedSettings, estimate_vehicle_speed
from adhesion.evaluate import markdown_table
from adhesion.vehicle import load_vehicle
from adhesion.vehicle_adhesion import axle_adhesion, low_adhesion_stretches
from adhesion.vehicle_sim import VehicleSimulator, axle_column, list_vehicle_scenarios, load_vehicle_scenario

SENSOR_SETS = {
    "as fitted": {},
    "accelerometer only": {"use_gps": False, "use_radar": False},
    "none (axles, force balance)": {"use_gps": False, "use_radar": False, "use_accelerometer": False},
}
PLANTS = {
    "payload +15 %": {"body": {"mass": 46000.0}},
    "resistance +50 %": {"resistance": {"a": 1800.0, "c": 6.0}},
    "wheels worn 0.8 %": {"axle": {"wheel_radius": 0.4166}},
    "wheels worn 1.2 % (past the file's 1 %)": {"axle": {"wheel_radius": 0.415}},
}
SLIP = 0.02  # |creepage| beyond which an axle slips, in the truth
# the targets every programme is held to, as sensors fitted (issue 38)
TARGETS = {
    "speed_rms": ("<=", 0.1),
    "within_2_sigma": (">=", 0.95),
    "position_max": ("<=", 10.0),
    "all_slip_precision": (">=", 0.95),
    "all_slip_recall": (">=", 0.95),
    "false_stretch_m": ("<=", 10.0),
    "wrong_condition": ("<=", 0.05),
}


def _precision_recall(flag: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    p = float(truth[flag].mean()) if flag.any() else float("nan")
    r = float(flag[truth].mean()) if truth.any() else float("nan")
    return p, r


def _axle_scores(sc, rec, axles) -> dict:
    """Slip and low-adhesion precision / recall and the wrong-word share over the four axles."""
    bands = sc.vehicle.condition_bands
    flags = {"slip": [], "slip_true": [], "low": [], "low_true": []}
    wrong = definite = 0
    for k, a in axles.items():
        i = np.searchsorted(rec["t"], a["t"]).clip(0, len(rec["t"]) - 1)
        slipping = np.abs(rec[axle_column(k, "true_creepage")][i]) > SLIP
        flags["slip"].append(np.asarray(a["slipping"], bool))
        flags["slip_true"].append(slipping)
        flags["low"].append(np.asarray(a["low_adhesion"], bool))
        flags["low_true"].append(slipping & (rec[axle_column(k, "true_mu")][i] < bands.wet_above))
        words = np.asarray(a["condition"])
        said = words != "unknown"
        definite += int(said.sum())
        wrong += int((word_excludes(words, rec[axle_column(k, "true_mu0")][i], bands) & said).sum())
    cat = {key: np.concatenate(v) for key, v in flags.items()}
    slip_p, slip_r = _precision_recall(cat["slip"], cat["slip_true"])
    low_p, low_r = _precision_recall(cat["low"], cat["low_true"])
    return {
        "slip_precision": slip_p,
        "slip_recall": slip_r,
        "low_precision": low_p,
        "low_recall": low_r,
        "wrong_condition": wrong / definite if definite else 0.0,
        "definite_share": definite / sum(len(a["t"]) for a in axles.values()),
    }


def _map_scores(sc, axles) -> dict:
    """Each low film's mapped start / end error [m], and the longest stretch mapped off any film."""
    found = low_adhesion_stretches(axles)
    films = [s for s in sc.stretches if s.mu0 < sc.vehicle.condition_bands.wet_above]
    errors = []
    for film in films:
        near = [f for f in found if f.start < film.end and f.end > film.start]
        errors.append((near[0].start - film.start, near[-1].end - film.end) if near else None)
    false = [f.end - f.start for f in found if not any(f.start < m.end and f.end > m.start for m in films)]
    return {"stretch_errors_m": errors, "false_stretch_m": max(false, default=0.0), "found": len(found)}


def evaluate(sc, rec, vehicle, sensors: dict) -> dict:
    speed = estimate_vehicle_speed(
        rec,
        vehicle,
        sc.gradient_positions,
        sc.gradients,
        VehicleSpeedSettings(**sensors),
        initial_position=sc.start_position,
    )
    err = speed["speed"] - rec["true_speed"]
    creep = np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])
    together = (np.abs(creep) > SLIP).all(axis=0)
    all_p, all_r = _precision_recall(speed["all_axles_slip"] > 0, together)
    axles = axle_adhesion(rec, vehicle, speed, sc.gradient_positions, sc.gradients)
    return {
        "speed_rms": float(np.sqrt(np.mean(err**2))),
        "speed_max": float(np.max(np.abs(err))),
        "within_2_sigma": float(np.mean(np.abs(err) <= 2 * speed["speed_std"])),
        "position_max": float(np.max(np.abs(speed["position"] - rec["true_position"]))),
        "all_slip_precision": all_p,
        "all_slip_recall": all_r,
        "all_slip_true_s": float(together.mean() * sc.duration),
        "radius_error_end": float(speed["wheel_radius_error"][-1]),
        **_axle_scores(sc, rec, axles),
        **_map_scores(sc, axles),
    }


def _missed(r: dict) -> list[str]:
    out = []
    for key, (op, bound) in TARGETS.items():
        v = r[key]
        if np.isfinite(v) and not (v <= bound if op == "<=" else v >= bound):
            out.append(key)
    return out


def _pct(v) -> str:
    return "-" if not np.isfinite(v) else f"{100 * v:.1f} %"


def row(name, label, r, mark=True):
    bold = set(_missed(r)) if mark else set()

    def cell(key, text):
        return f"**{text}**" if key in bold else text

    ends = "; ".join("missed" if e is None else f"{e[0]:+.1f} / {e[1]:+.1f}" for e in r["stretch_errors_m"]) or "-"
    return [name, label, cell("speed_rms", f"{r['speed_rms']:.3f}"), f"{r['speed_max']:.2f}",
            cell("within_2_sigma", _pct(r["within_2_sigma"])), cell("position_max", f"{r['position_max']:.1f}"),
            cell("all_slip_precision", _pct(r["all_slip_precision"])) + " / "
            + cell("all_slip_recall", _pct(r["all_slip_recall"])),
            f"{_pct(r['slip_precision'])} / {_pct(r['slip_recall'])}", f"{_pct(r['low_precision'])} / "
            f"{_pct(r['low_recall'])}", ends, cell("false_stretch_m", f"{r['false_stretch_m']:.1f}"),
            cell("wrong_condition", _pct(r["wrong_condition"]))]  # fmt: skip


HEADER = ["programme", "car sensors", "speed RMS [m/s]", "largest [m/s]", "within 2 sigma", "position, largest [m]",
          "all-axles slip precision / recall", "slip precision / recall", "low adhesion precision / recall",
          "map: film start / end error [m]", "longest false stretch [m]", "wrong words (of the definite)"]  # fmt: skip


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_all(progress) -> tuple[list, list, list, dict]:
    main, fewer, mismatch, raw = [], [], [], {}
    for name in list_vehicle_scenarios():
        sc = load_vehicle_scenario(name)
        rec = VehicleSimulator(sc).run()
        for label, sensors in SENSOR_SETS.items():
            r = evaluate(sc, rec, sc.vehicle, sensors)
            raw[f"{name} / {label}"] = r
            (main if not sensors else fewer).append(row(name, label, r, mark=not sensors))
            progress(f"{name}, {label}")
    nominal = load_vehicle()
    for plant, over in PLANTS.items():
        for name in ("vehicle_autumn", "vehicle_all_axles_slip"):
            sc = load_vehicle_scenario(name, {"vehicle_set": over})
            r = evaluate(sc, VehicleSimulator(sc).run(), nominal, SENSOR_SETS["as fitted"])
            raw[f"{name} / {plant}"] = r
            mismatch.append(row(name, f"as fitted; {plant}", r, mark=False))
            progress(f"{name}, {plant}")
    return main, fewer, mismatch, raw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/vehicle_figures.md", help="the tables, machine-written")
    ap.add_argument("--json", metavar="FILE.json", help="every figure, as measured")
    ap.add_argument("--plot", metavar="FILE.png", help="the autumn run with its estimates and map")
    args = ap.parse_args()
    t0 = time.perf_counter()
    main_rows, fewer, mismatch, raw = run_all(
        lambda what: print(f"  {what}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    )
    missed = {k: _missed(r) for k, r in raw.items() if k.endswith("/ as fitted") and _missed(r)}
    text = (
        f"# Vehicle estimators: figures per programme\n\nWritten by `python benchmarks/vehicle_eval.py` at "
        f"{_commit()} (do not edit). Each programme simulated once with noise, seeded. Targets "
        "(bold where missed, programmes as fitted): speed RMS <= 0.1 m/s, within 2 sigma >= 95 %, "
        "position error <= 10 m, all-axles slip precision and recall >= 95 %, no false stretch over "
        "10 m, wrong words <= 5 % of the definite time. Slip: |creepage| > 2 %; low adhesion: slipping on "
        "friction below the vehicle file's `wet_above`.\n\n## With the car sensors each programme has\n\n"
        + markdown_table(HEADER, main_rows)
        + "\n\n## With fewer car sensors\n\n"
        + markdown_table(HEADER, fewer)
        + "\n\n## On a car that is not its file (the estimators keep the nominal one)\n\n"
        + markdown_table(HEADER, mismatch)
        + "\n\n"
        + (f"Targets missed: {json.dumps(missed)}\n" if missed else "Every target is met as fitted.\n")
    )
    Path(args.out).write_text(text)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(raw, indent=1, default=str))
    if args.plot:
        from adhesion.plotting import vehicle_figure
        from adhesion.vehicle_adhesion import estimate_vehicle_recording

        sc = load_vehicle_scenario("vehicle_autumn")
        rec = VehicleSimulator(sc).run()
        est, report = estimate_vehicle_recording(rec)
        vehicle_figure(rec, est, report.stretches, title=sc.description).savefig(args.plot, dpi=100)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
