"""The ``adhesion`` command: a thin dispatcher over the library and the service mains."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from adhesion.params import ParameterError, assignments_to_table, deep_merge
from adhesion.recording import RecordingError


def _scenario_overrides(args) -> dict:
    over: dict = {}
    if getattr(args, "set", None):
        over = deep_merge(over, assignments_to_table(args.set))
    rig: dict = {}
    if getattr(args, "rig", None):
        rig["file"] = str(Path(args.rig).resolve())
    if getattr(args, "motor", None):
        rig["motor"] = args.motor
    if getattr(args, "rig_set", None):
        rig["overrides"] = assignments_to_table(args.rig_set)
    if rig:
        over = deep_merge(over, {"rig": rig})
    for key in ("duration", "sample_rate", "seed"):
        v = getattr(args, key, None)
        if v is not None:
            over[key] = v
    return over


def _add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file, or the name of a shipped one (see `adhesion scenarios`)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key, e.g. load.case=3")
    p.add_argument("--rig", metavar="RIG.toml", help="rig file instead of the scenario's")
    p.add_argument("--motor", metavar="SECTION", help="motor variant of the rig file, e.g. motor_b")
    p.add_argument(
        "--rig-set", action="append", metavar="KEY=VALUE", help="override a rig key, e.g. mass.normal_force=300"
    )
    p.add_argument("--duration", type=float, help="simulated time [s]")
    p.add_argument("--sample-rate", dest="sample_rate", type=float, help="sample rate [Hz]")
    p.add_argument("--seed", type=int, help="random seed")


def _progress_bar(total: int, desc: str, quiet: bool):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="sample", unit_scale=True, disable=quiet, file=sys.stderr)
    state = {"done": 0}

    def update(done: int, _total: int) -> None:
        bar.update(done - state["done"])
        state["done"] = done

    return bar, update


def cmd_simulate(args) -> int:
    from adhesion.recording import write_recording
    from adhesion.scenario import load_scenario
    from adhesion.simulate import Simulator, summarise

    scenario = load_scenario(args.scenario, _scenario_overrides(args))
    sim = Simulator(scenario)
    bar, update = _progress_bar(sim.n_samples, scenario.name, args.quiet)
    with bar:
        rec = sim.run(progress=update)
    summary = summarise(rec, scenario)
    print("\n".join(summary.lines()))
    e = sim.energy_balance()
    accounted = sum(v for k, v in e.items() if k != "electrical_input")
    if abs(e["electrical_input"]) > 0:
        print(f"energy balance      input {e['electrical_input']:.1f} J, accounted {accounted:.1f} J")
    if args.out:
        path = write_recording(args.out, rec)
        print(f"recording           {path} ({len(rec)} rows, {len(rec.names)} columns)")
    if args.plot:
        from adhesion.plotting import simulation_figure

        fig = simulation_figure(rec, scenario.rig, title=scenario.description or scenario.name)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot                {args.plot}")
    return 0


def cmd_scenarios(args) -> int:
    from adhesion.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"{name:14s} {sc.duration:6.1f} s  {sc.description}")
    return 0


def cmd_rig(args) -> int:
    from adhesion.contact import CreepModel
    from adhesion.params import load_rig

    over = assignments_to_table(args.rig_set) if args.rig_set else None
    rig = load_rig(args.rig, overrides=over, motor=args.motor)
    c = rig.contact
    m = rig.motor
    model = CreepModel(rig)
    print(f"rig                 {rig.name} ({rig.source})")
    print(f"contact ellipse     a = {1e3 * c.a:.3f} mm, b = {1e3 * c.b:.3f} mm, p0 = {c.max_pressure / 1e6:.0f} MPa")
    print(f"Kalker c11          {c.c11:.3f}")
    print(f"creep stiffness     eps = {model.stiffness / rig.mass.normal_force:.1f} |gamma| / mu")
    print(f"motor               sigma = {m.leakage_coefficient:.4f}, tau_r = {m.rotor_time_constant:.4f} s")
    print(f"inertia at motor    J_eq = {rig.equivalent_inertia:.5f} kg m^2")
    for name, cond in rig.creep.conditions.items():
        opts = []
        for w_m in (20 * math.pi, 30 * math.pi):
            v = rig.geometry.wheel_radius * w_m / rig.geometry.gear_ratio
            g, f = model.optimum(v, cond.mu0, cond.residual_ratio)
            opts.append(f"{100 * g:.2f} % / {f:.1f} N at {v:.2f} m/s")
        print(f"optimum {name:11s} " + "; ".join(opts))
    return 0


def cmd_curves(args) -> int:
    from adhesion.params import load_rig
    from adhesion.plotting import creep_curves_figure

    rig = load_rig(args.rig)
    fig = creep_curves_figure(rig, normal_force=args.normal_force, speed=args.speed)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"plot                {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="adhesion", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run a scenario and write a recording (RECORDING.md)")
    _add_scenario_options(p)
    p.add_argument("--out", metavar="FILE.parquet|csv", help="write the samples and the truth")
    p.add_argument("--plot", metavar="FILE.png", help="plot speeds, torques, creepage and friction")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("rig", help="show a rig's derived parameters (contact patch, optima)")
    p.add_argument("--rig", metavar="RIG.toml", help="rig file (default: the shipped Huddersfield rig)")
    p.add_argument("--motor", metavar="SECTION")
    p.add_argument("--rig-set", action="append", metavar="KEY=VALUE")
    p.set_defaults(func=cmd_rig)

    p = sub.add_parser("curves", help="plot Polach creep curves with their optima (thesis Figure 2-4)")
    p.add_argument("--rig", metavar="RIG.toml")
    p.add_argument("--normal-force", type=float, default=2000.0, help="[N], default 2 kN as in Figure 2-4")
    p.add_argument("--speed", type=float, default=10.0, help="rolling speed [m/s], default 10")
    p.add_argument("--out", default="out/creep_curves.png")
    p.set_defaults(func=cmd_curves)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ParameterError, RecordingError) as exc:
        print(f"adhesion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
