"""The vehicle estimators on the shipped vehicle programmes, and on cars that are not their file.

Per programme and set of car sensors: the car's speed error (RMS, bias, share within 2 sigma),
the worst position error, all-axles slip (share of the true time detected, seconds flagged
beside it), each axle's mu0 interval against the truth where it slips and its lower bound
where it adheres, the latency from a film's entry by the first axle to its low-adhesion flag,
and each mapped stretch's start and end against the film's. Then the same without GPS, radar
or accelerometer on a heavier car, a draggier one and one on worn wheels, against the nominal
file. Markdown tables at the end; --plot draws the autumn run.

Run: python benchmarks/vehicle_eval.py [--plot docs/vehicle-autumn.png]   (about a minute)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from adhesion.estimators.vehicle_speed import VehicleSpeedSettings, estimate_vehicle_speed
from adhesion.evaluate import markdown_table
from adhesion.vehicle import load_vehicle
from adhesion.vehicle_adhesion import axle_adhesion, low_adhesion_stretches
from adhesion.vehicle_sim import VehicleSimulator, axle_column, list_vehicle_scenarios, load_vehicle_scenario

SENSOR_SETS = {
    "GPS + radar + accelerometer": {},
    "accelerometer (no GPS, radar)": {"use_gps": False, "use_radar": False},
    "none (axles, force balance)": {"use_gps": False, "use_radar": False, "use_accelerometer": False},
}
PLANTS = {"payload +15 %": {"body": {"mass": 46000.0}}, "resistance +50 %": {"resistance": {"a": 1800.0, "c": 6.0}},
          "wheels worn 1.2 %": {"axle": {"wheel_radius": 0.415}}}  # fmt: skip


def evaluate(sc, rec, vehicle, sensors: dict) -> dict:
    speed = estimate_vehicle_speed(rec, vehicle, sc.gradient_positions, sc.gradients, VehicleSpeedSettings(**sensors),
                                   initial_position=sc.start_position)  # fmt: skip
    err = speed["speed"] - rec["true_speed"]
    creep = np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])
    together = (creep > 0.02).all(axis=0)
    flagged = speed["all_axles_slip"] > 0
    axles = axle_adhesion(rec, vehicle, speed, sc.gradient_positions, sc.gradients)
    inside = bound = slips = adheres = 0
    for k, a in axles.items():
        i = np.searchsorted(rec["t"], a["t"])
        mu0 = rec[axle_column(k, "true_mu0")][i]
        s = a["slipping"]
        inside += int(np.sum((mu0[s] >= a["mu0_low"][s]) & (mu0[s] <= a["mu0_high"][s])))
        bound += int(np.sum(mu0[~s] >= a["mu0_low"][~s]))
        slips += int(s.sum())
        adheres += int((~s).sum())
    found = low_adhesion_stretches(axles)
    films = [s for s in sc.stretches if s.mu0 < 0.1]
    offsets = sc.vehicle.axle_offsets
    errors, latencies = [], []
    for film in films:
        near = [f for f in found if f.start < film.end and f.end > film.start]
        if not near:
            errors.append(None)
            continue
        f = near[0]
        errors.append((f.start - film.start, f.end - film.end))
        entry = rec["t"][np.argmax(rec["true_position"] - offsets[0] >= film.start)]
        latencies.append(f.t_start - entry)
    return {
        "speed_rms": float(np.sqrt(np.mean(err**2))),
        "speed_bias": float(np.mean(err)),
        "within_2_sigma": float(np.mean(np.abs(err) <= 2 * speed["speed_std"])),
        "position_max": float(np.max(np.abs(speed["position"] - rec["true_position"]))),
        "all_slip_detected": float(flagged[together].mean()) if together.any() else float("nan"),
        "all_slip_false_s": float(flagged[~together].sum() / sc.sample_rate),
        "mu0_inside_when_slipping": inside / slips if slips else float("nan"),
        "mu0_bound_when_adhering": bound / adheres if adheres else float("nan"),
        "stretch_errors_m": errors,
        "onset_latency_s": latencies,
        "films": len(films),
        "found": len(found),
    }


def _errors(r):
    parts = []
    for e in r["stretch_errors_m"]:
        parts.append("missed" if e is None else f"{e[0]:+.1f} / {e[1]:+.1f}")
    return "; ".join(parts) or "-"


def row(name, label, r):
    lat = ", ".join(f"{1000 * x:.0f}" for x in r["onset_latency_s"]) or "-"
    detect = "-" if np.isnan(r["all_slip_detected"]) else f"{100 * r['all_slip_detected']:.0f} %"
    return [name, label, f"{r['speed_rms']:.3f}", f"{r['speed_bias']:+.3f}", f"{100 * r['within_2_sigma']:.1f} %",
            f"{r['position_max']:.1f}", f"{detect} / {r['all_slip_false_s']:.2f} s",
            f"{100 * r['mu0_inside_when_slipping']:.0f} % / {100 * r['mu0_bound_when_adhering']:.0f} %", lat,
            _errors(r)]  # fmt: skip


HEADER = ["programme", "car sensors", "speed RMS [m/s]", "bias [m/s]", "within 2 sigma", "worst position [m]",
          "all-axles slip detected / flagged beside", "mu0 interval holds (slipping / adhering)",
          "onset latency [ms]", "stretch start / end error [m]"]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", metavar="FILE.png", help="the autumn run with its estimates and map")
    args = ap.parse_args()
    rows = []
    t0 = time.perf_counter()
    for name in list_vehicle_scenarios():
        sc = load_vehicle_scenario(name)
        rec = VehicleSimulator(sc).run()
        for label, sensors in SENSOR_SETS.items():
            rows.append(row(name, label, evaluate(sc, rec, sc.vehicle, sensors)))
            print(f"  {name}, {label}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    nominal = load_vehicle()
    mismatch = []
    for plant, over in PLANTS.items():
        for name in ("vehicle_autumn", "vehicle_all_axles_slip"):
            sc = load_vehicle_scenario(name, {"vehicle_set": over})
            rec = VehicleSimulator(sc).run()
            mismatch.append(
                row(name, f"none; {plant}", evaluate(sc, rec, nominal, SENSOR_SETS["none (axles, force balance)"]))
            )
            print(f"  {name}, {plant}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print("\n" + markdown_table(HEADER, rows))
    print("\nOn a car that is not its file (the estimators keep the nominal one):\n")
    print(markdown_table(HEADER, mismatch))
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
