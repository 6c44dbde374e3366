"""The ``adhesion`` command: a thin dispatcher over the library and the service mains."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from adhesion.estimators.kinds import ESTIMATOR_KINDS
from adhesion.params import ParameterError, assignments_to_table, deep_merge
from adhesion.tables import RecordingError
from services.options import add_db_option, add_filter_rate_option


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
    from adhesion.vehicle_sim import is_vehicle_scenario

    if is_vehicle_scenario(args.scenario):
        return _simulate_vehicle(args)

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


def _simulate_vehicle(args) -> int:
    """A vehicle scenario (docs/VEHICLE.md): the car on its line, every axle and the car's sensors."""
    import numpy as np

    from adhesion.recording import write_recording
    from adhesion.vehicle_sim import VehicleSimulator, axle_column, load_vehicle_scenario

    over = assignments_to_table(args.set) if args.set else {}
    for key in ("duration", "seed"):
        if getattr(args, key, None) is not None:
            over[key] = getattr(args, key)
    if getattr(args, "rig", None) or getattr(args, "rig_set", None) or getattr(args, "sample_rate", None):
        raise SystemExit(
            "adhesion simulate: --rig, --rig-set and --sample-rate are for a rig's scenario; a vehicle's "
            "takes --set vehicle_set.TABLE.KEY=VALUE (its vehicle file's keys)"
        )
    sc = load_vehicle_scenario(args.scenario, over)
    sim = VehicleSimulator(sc)
    bar, update = _progress_bar(sim.n_samples, sc.name, args.quiet)
    with bar:
        rec = sim.run(progress=update)
    slip = np.array([np.abs(rec[axle_column(k, "true_creepage")]) > 0.02 for k in range(1, 5)])
    print(f"scenario            {sc.name} ({sc.vehicle.name}, {sc.sample_rate:g} Hz)")
    print(
        f"duration            {sc.duration:.1f} s, km {rec['true_position'][0] / 1000:.3f} -> "
        f"{rec['true_position'][-1] / 1000:.3f}, speed {rec['true_speed'].min():.1f} .. "
        f"{rec['true_speed'].max():.1f} m/s"
    )
    print(
        "time in slip        "
        + ", ".join(f"axle {k + 1} {s.mean() * sc.duration:.1f} s" for k, s in enumerate(slip))
        + f"; all together {slip.all(axis=0).mean() * sc.duration:.1f} s"
    )
    if args.out:
        path = write_recording(args.out, rec)
        print(f"recording           {path} ({len(rec)} rows, {len(rec.names)} columns)")
    if args.plot:
        from adhesion.plotting import vehicle_figure

        fig = vehicle_figure(rec, title=sc.description or sc.name)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot                {args.plot}")
    return 0


def cmd_scenarios(args) -> int:
    """The shipped programmes, read from their files' own duration and description (loading
    each, rig and kernels with it, took seconds for a list)."""
    from importlib import resources

    from adhesion.params import read_toml

    data = Path(str(resources.files("adhesion.data")))
    files = sorted((data / "scenarios").glob("*.toml")) + sorted((data / "vehicle_scenarios").glob("vehicle_*.toml"))
    rows = [(f.stem, read_toml(f)) for f in files]
    width = max(len(name) for name, _ in rows)
    for name, table in rows:
        print(f"{name:{width}s} {float(table['duration']):8.1f} s  {table.get('description', '')}")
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


def _estimator_settings(args):
    from adhesion.estimators import EstimatorSettings
    from adhesion.estimators.config import load_estimator_config

    base, conditions = load_estimator_config(args.config) if getattr(args, "config", None) else (None, None)
    changes = {}
    if args.estimator in ESTIMATOR_KINDS:
        changes["kind"] = args.estimator
    if args.measurements:
        changes["measurements"] = args.measurements
    if args.formulation:
        changes["formulation"] = args.formulation
    if args.no_counts:
        changes["use_counts"] = False
    if args.noise:
        changes["noise"] = args.noise
    if getattr(args, "filter_rate", None) is not None:
        changes["filter_rate"] = args.filter_rate or None
    elif base is None or base.filter_rate is None:
        from adhesion.estimators.kinds import SERVICE_FILTER_RATE

        changes["filter_rate"] = SERVICE_FILTER_RATE  # the service's work, unless told otherwise
    if getattr(args, "load_resistance", None) is not None:
        changes["load_resistance"] = args.load_resistance
    import dataclasses

    settings = dataclasses.replace(base or EstimatorSettings(), **changes)
    return settings, conditions


def _add_estimator_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", metavar="RIG.toml", help="rig file (default: the shipped Huddersfield rig)")
    p.add_argument("--motor", metavar="SECTION", help="motor variant of the rig file, e.g. motor_b")
    p.add_argument(
        "--estimator",
        choices=("kf", *ESTIMATOR_KINDS),
        default="ukf",
        help="kf: the linear filter of thesis 4.3; "
        + "; ".join(f"{k.name}: {k.description}" for k in ESTIMATOR_KINDS.values()),
    )
    p.add_argument("--measurements", choices=("z1", "z2", "z3", "motor"), help="thesis 5-3..5-5 (motor: 4-25)")
    p.add_argument("--formulation", choices=("compact", "thesis"), help="state layout (default compact)")
    p.add_argument("--noise", choices=("sensors", "thesis"), help="Q and R from the rig's sensors or the thesis")
    p.add_argument("--no-counts", action="store_true", help="use omega_roller even where encoder counts exist")
    p.add_argument(
        "--load-resistance",
        type=float,
        metavar="OHM",
        help="the generator's load resistance of the test, where the recording's metadata does not say "
        "(z3: the load then tells the roller's speed; inf: disconnected)",
    )
    p.add_argument("--config", metavar="ESTIMATOR.toml", help="[estimator] and [condition] settings")
    from adhesion.estimators.kinds import SERVICE_FILTER_RATE

    add_filter_rate_option(
        p,
        None,
        f"step the filter at most this often, the samples between taken as blocks: the estimator "
        f"service's work (default {SERVICE_FILTER_RATE:g}, so a replay gives the service's estimates; "
        f"0: every sample; benchmarks/filter_rate.py measures what a rate costs)",
    )


def cmd_replay(args) -> int:
    from adhesion.estimators import estimate_recording
    from adhesion.estimators.kf import run_kf
    from adhesion.params import load_rig
    from adhesion.recording import read_recording, write_recording

    rec = read_recording(args.recording, required=("t",))
    if rec.metadata.get("kind") == "vehicle" or "axle1_omega_motor" in rec:
        return _replay_vehicle(args, rec)
    if args.vehicle or args.set:
        raise SystemExit(
            "adhesion replay: --vehicle and --set are for a vehicle recording; a roller recording "
            "takes --rig, --motor and --config"
        )
    rec = read_recording(args.recording)
    rig = load_rig(args.rig, motor=args.motor)
    if "gaps" in rec.metadata:
        print(f"warning: time gaps at {rec.metadata['gaps']}", file=sys.stderr)
    if args.estimator == "kf":
        est, fit = run_kf(rec, rig)
        print("\n".join(fit.lines()) if fit else "kf: no point of the recording reaches the creepage needed for a fit")
    else:
        settings, conditions = _estimator_settings(args)
        every = args.every or (max(1, int(round(rec.rate / args.rate))) if args.rate else 1)
        bar, update = _progress_bar(len(rec), f"{settings.kind} {settings.measurements}", args.quiet)
        with bar:
            est, report = estimate_recording(rec, rig, settings, conditions, every=every, progress=update)
        print("\n".join(report.lines()))
        known = est["condition"] != "unknown"
        if known.any():
            import numpy as np

            print(
                f"mu0 where known     median {np.median(est['mu0'][known]):.4f} "
                f"({100 * known.mean():.1f} % of estimates)"
            )
        else:
            print("mu0                 unknown throughout: the contact was never excited enough to tell")
    if args.out:
        path = write_recording(args.out, est)
        print(f"estimates           {path} ({len(est)} rows)")
    if args.plot:
        from adhesion.evaluate import estimates_figure

        if "true_mu0" in rec and len(est) == len(rec):
            fig = estimates_figure(rec, {args.estimator: est}, title=str(args.recording))
        else:
            fig = _estimates_only_figure(est)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot                {args.plot}")
    return 0


def _compare_vehicle_control(args) -> int:
    """A vehicle programme without per-axle re-adhesion and with it (adhesion.vehicle_control)."""
    import json

    from adhesion.evaluate import markdown_table
    from adhesion.tables import from_table
    from adhesion.vehicle_control import AxleLimiterSettings, compare_vehicle_control
    from adhesion.vehicle_sim import load_vehicle_scenario

    over = assignments_to_table(args.set) if args.set else {}
    if args.duration is not None:
        over["duration"] = args.duration
    scenario = load_vehicle_scenario(args.scenario, over)
    settings = AxleLimiterSettings()
    if args.config:
        from adhesion.params import read_toml

        settings = from_table(
            AxleLimiterSettings, read_toml(args.config).get("axle_limiter", {}), f"{args.config}: [axle_limiter]"
        )
    print(
        f"running {scenario.name} without per-axle re-adhesion and with it (limits a batch late) ...", file=sys.stderr
    )
    runs, metrics, (header, rows) = compare_vehicle_control(scenario, settings)
    table = markdown_table(header, rows)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{scenario.name}_control.md").write_text(f"# {scenario.description or scenario.name}\n\n{table}\n")
    if args.json:
        Path(args.json).write_text(json.dumps(metrics, indent=1))
    from adhesion.plotting import vehicle_figure

    for mode, rec in runs.items():
        fig = vehicle_figure(rec, title=f"{scenario.name}: {mode} per-axle re-adhesion")
        fig.savefig(out / f"{scenario.name}_{mode}.png", dpi=100)
    print(f"table and plots     {out}")
    return 0


def _replay_vehicle(args, rec) -> int:
    """A vehicle recording: the car's speed, each axle's adhesion, the line's low-adhesion stretches."""
    from adhesion.recording import write_recording
    from adhesion.vehicle import load_vehicle
    from adhesion.vehicle_adhesion import estimate_vehicle_recording

    # the vehicle file: as given, else the one the recording names (shipped), with --set's changes
    vehicle = load_vehicle(
        args.vehicle or rec.metadata.get("vehicle_file"), assignments_to_table(args.set) if args.set else None
    )
    est, report = estimate_vehicle_recording(rec, vehicle)
    print("\n".join(report.lines()))
    if args.out:
        path = write_recording(args.out, est)
        print(f"estimates           {path} ({len(est)} rows)")
    if args.plot:
        from adhesion.plotting import vehicle_figure

        fig = vehicle_figure(rec, est, report.stretches, title=str(args.recording))
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot                {args.plot}")
    return 0


def _estimates_only_figure(est):
    from adhesion.plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    ax[0].plot(est["t"], est["mu0"], lw=0.8)
    ax[0].fill_between(est["t"], est["mu0"] - est["mu0_std"], est["mu0"] + est["mu0_std"], alpha=0.3)
    ax[0].set_ylabel("mu0 [-]")
    ax[1].plot(est["t"], 100 * est["creepage"], lw=0.8)
    ax[1].set_ylabel("creepage [%]")
    ax[2].plot(est["t"], est["creep_force"], lw=0.8)
    ax[2].set_ylabel("creep force [N]")
    ax[2].set_xlabel("time [s]")
    return fig


def cmd_report(args) -> int:
    from adhesion.params import load_rig
    from services.commands import report

    rig = load_rig(args.rig, motor=args.motor)
    if args.session.isdigit():
        from services.store import is_postgres_url, open_store

        if not is_postgres_url(args.db) and not Path(args.db).exists():
            raise ParameterError(f"--db {args.db}: no such store")
        store = open_store(args.db)
        try:
            data = report.session_from_store(store, int(args.session), rig)
        finally:
            store.close()
        if data is None:
            raise ParameterError(f"session {args.session}: not in {args.db} (the API lists its sessions at /sessions)")
    else:
        if not Path(args.session).exists():
            raise ParameterError(f"{args.session}: neither a session id nor a recording file")
        data = report.session_from_recording(args.session, rig, args.estimates, compare=args.compare)
    out = Path(args.out or f"out/report-{Path(args.session).stem}.html")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report.render(data))
    print(f"report: {out} ({out.stat().st_size / 1e3:.0f} kB)")
    return 0


def cmd_identify(args) -> int:
    import numpy as np

    from adhesion.identify import fit_polach, identify_figure, rolling_speed_of
    from adhesion.params import load_rig
    from adhesion.recording import ESTIMATE_COLUMNS, Recording, read_recording

    rig = load_rig(args.rig, motor=args.motor)
    est = read_recording(args.estimates, required=[c for c in ESTIMATE_COLUMNS if c != "condition"])
    t = np.asarray(est["t"], float)
    m = (t >= args.start) & (t <= (args.end if args.end is not None else np.inf))
    sub = Recording({k: v[m] for k, v in est.columns.items()}, est.metadata)
    fit = fit_polach(sub["creepage"], sub["creep_force"], rolling_speed_of(sub, rig), rig)
    print("\n".join(fit.lines()))
    if args.plot:
        fig = identify_figure(sub, fit, rig)
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot                {args.plot}")
    return 0


def cmd_compare_control(args) -> int:
    import csv
    import json

    from adhesion.evaluate import markdown_table
    from adhesion.readhesion import ReadhesionSettings, compare_control, control_figure, settings_from_table
    from adhesion.scenario import load_scenario
    from adhesion.slip import SlipLoopSettings
    from adhesion.slip import settings_from_table as loop_from_table
    from adhesion.vehicle_sim import is_vehicle_scenario

    if is_vehicle_scenario(args.scenario):
        return _compare_vehicle_control(args)
    scenario = load_scenario(args.scenario, _scenario_overrides(args))
    settings, loop = ReadhesionSettings(), SlipLoopSettings()
    if args.config:
        from adhesion.params import read_toml

        data = read_toml(args.config)
        settings = settings_from_table(data.get("readhesion", {}), f"{args.config}: [readhesion]")
        loop = loop_from_table(data.get("slip_loop", {}), f"{args.config}: [slip_loop]")
    if not (args.delay >= 0 and args.delay < 10):
        raise ParameterError(f"--delay {args.delay}: expected seconds in [0, 10)")
    print(
        f"running {scenario.name} without control, with it and with the slip loop alone, commands "
        f"{1000 * args.delay:g} ms late ...",
        file=sys.stderr,
    )
    runs, metrics, (header, rows) = compare_control(scenario, settings=settings, delay=args.delay, slip_loop=loop)
    table = markdown_table(header, rows)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    title = scenario.description or scenario.name
    late = f"commands {1000 * args.delay:g} ms late"
    (out / f"{scenario.name}_control.md").write_text(f"# {title}\n\n{late}\n\n{table}\n")
    with (out / f"{scenario.name}_control.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([header, *rows])
    if args.json:
        # a figure with nothing to average over (no slip episode: no utilisation) is null
        configurations = {m: {k: v if math.isfinite(v) else None for k, v in row.items()} for m, row in metrics.items()}
        doc = {"scenario": scenario.name, "delay_s": args.delay, "configurations": configurations}
        Path(args.json).write_text(json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n")
        print(f"figures as JSON     {args.json}", file=sys.stderr)
    from adhesion.departures import plant_rig

    fig = control_figure(runs, plant_rig(scenario.rig, scenario.plant), title=scenario.description or scenario.name)
    fig.savefig(out / f"{scenario.name}_control.png", dpi=100)
    print(f"table and plots     {out}/{scenario.name}_control.{{md,csv,png}}")
    return 0


def cmd_demo_scenario(args) -> int:
    from adhesion.demo import demo_tables, low_adhesion_stretches, to_toml

    tables = demo_tables(args.hours, args.seed)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(to_toml(tables))
    print(
        f"demo scenario       {args.out}: {args.hours:g} h, {len(tables['friction']['times'])} contact changes, "
        f"{len(low_adhesion_stretches(tables))} low-adhesion stretches (run it: adhesion up --scenario {args.out})"
    )
    return 0


def cmd_bus_key(args) -> int:
    from services.bus.auth import write_key_file

    path = write_key_file(args.file)
    print(f"command key         {path} (readable by you alone; give it to the estimator and the sources)")
    return 0


def cmd_evaluate(args) -> int:
    from services.commands.evaluation import run_evaluation

    return run_evaluation(args)


SERVICE_MAINS = {
    "acquire": ("services.sources", "a source (simulator, recording, OPC UA): sample batches on the bus, limits back"),
    "estimate": ("services.estimator", "the estimator service: estimates, commands and alarms on the bus"),
    "api": ("services.api", "the API service: REST, SSE and WebSocket of the friction (OpenAPI at /docs)"),
    "virtual-rig": ("services.sources.virtual_rig", "the simulator served as an OPC UA gateway like the rig's"),
    "dashboard": ("dashboard.service", "Rerun: the bus logged to an .rrd file and, with --web, a live viewer"),
    "up": ("services.commands.up", "the whole stack on the simulator: router, acquisition, estimator, API, Rerun"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="adhesion", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (_, help_text) in SERVICE_MAINS.items():
        sub.add_parser(name, help=help_text, add_help=False)

    p = sub.add_parser("simulate", help="run a scenario and write a recording (docs/recording.md)")
    _add_scenario_options(p)
    p.add_argument("--out", metavar="FILE.parquet|csv", help="write the samples and the truth")
    p.add_argument("--plot", metavar="FILE.png", help="plot speeds, torques, creepage and friction")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("replay", help="run an estimator over a recording and write its estimates")
    p.add_argument("recording", help="samples file (docs/recording.md), CSV or Parquet")
    _add_estimator_options(p)
    p.add_argument("--out", metavar="ESTIMATES.parquet|csv")
    p.add_argument("--every", type=int, help="write every N-th estimate (of every sample's row)")
    p.add_argument("--rate", type=float, help="write estimates at about this rate [Hz]")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--vehicle",
        metavar="VEHICLE.toml",
        help="a vehicle recording's vehicle file (default: the one its metadata names)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="a vehicle recording: override a vehicle file key, e.g. body.mass=46000",
    )
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("identify", help="fit Polach's curve to estimated creepage-creep force points")
    p.add_argument("estimates", help="estimates file (docs/recording.md), e.g. from `adhesion replay`")
    p.add_argument("--rig", metavar="RIG.toml")
    p.add_argument("--motor", metavar="SECTION")
    p.add_argument("--start", type=float, default=0.5, help="leave out estimates before this time [s]")
    p.add_argument("--end", type=float, help="leave out estimates after this time [s]")
    p.add_argument("--plot", metavar="FILE.png", help="points with the fitted curve (thesis Figure 5-5)")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("report", help="an HTML session report (plots inside) from the API's store or a recording")
    p.add_argument("session", help="a session id of the store (see /sessions), or a recording file")
    add_db_option(p, "the API's store, for a session id")
    p.add_argument("--estimates", metavar="FILE", help="estimates of the recording (else the UKF runs on it)")
    p.add_argument("--compare", action="store_true", help="run UKF z1, UKF z2 and EKF z1 on the recording")
    p.add_argument("--rig", metavar="RIG.toml")
    p.add_argument("--motor", metavar="SECTION")
    p.add_argument("--out", metavar="REPORT.html", help="default: out/report-SESSION.html")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("evaluate", help="estimators against the simulator's truth: tables and figures")
    p.add_argument("--out", default="out/evaluate", help="folder for the report, tables and figures")
    p.add_argument("--quick", action="store_true", help="shorter programmes (for a smoke test)")
    p.add_argument("--conditions", default="base,water,oil", help="chapter-5 conditions to run")
    p.add_argument("--cases", default="0,1,2,3,4", help="load cases of Table 5-1")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "compare-control", help="a programme without re-adhesion control, with it, and with the drive's slip loop alone"
    )
    p.add_argument(
        "--delay",
        type=float,
        default=0.02,
        metavar="S",
        help="seconds from a batch of samples to its command acting at the drive (default 0.02)",
    )
    p.add_argument("--json", metavar="FILE", help="write the figures per configuration as JSON")
    _add_scenario_options(p)
    p.add_argument("--config", metavar="CONTROL.toml", help="[readhesion] and [slip_loop] tables of settings")
    p.add_argument("--out", default="out/control", help="folder for the table and the plots")
    p.set_defaults(func=cmd_compare_control)

    _add_tool_commands(sub)
    return parser


def _add_tool_commands(sub) -> None:
    """The small commands: demo scenarios, command keys, the shipped scenarios, rigs and curves."""
    p = sub.add_parser("demo-scenario", help="write a long, varied drive (adhesion.demo) as a scenario file")
    p.add_argument("--hours", type=float, default=8.0)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", default="out/demo_drive.toml")
    p.set_defaults(func=cmd_demo_scenario)

    p = sub.add_parser("command-key", help="make a run key that signs and checks the bus (services not started by up)")
    p.add_argument("file", help="the new key file (refused if it exists)")
    p.set_defaults(func=cmd_bus_key)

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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in SERVICE_MAINS:
        # a service parses its own options; its errors go through the same handler as the rest
        import importlib

        module, _, func = SERVICE_MAINS[argv[0]][0].partition(":")
        run = lambda: getattr(importlib.import_module(module), func or "main")(argv[1:])  # noqa: E731
    else:
        args = build_parser().parse_args(argv)
        run = lambda: args.func(args)  # noqa: E731
    try:
        return run()
    except (ParameterError, RecordingError) as exc:
        print(f"adhesion: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:  # a file that cannot be read, a key or value refused
        print(f"adhesion: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
