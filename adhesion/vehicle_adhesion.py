"""Per-axle adhesion on a vehicle from its speed estimate, and the line's low-adhesion map.

On the car's speed estimate (adhesion.estimators.vehicle_speed) each axle's state follows from
its own signals:

- **creepage**, **adhesion used** (mu_used = F / N) and **mu0** by adhesion.contact_state's
  formulas: the force at the rail from the drive's torque estimate less the axle's own angular
  acceleration, the axle's load the weight shifted by the traction (adhesion.vehicle.axle_loads,
  lagged by the suspension); mu0 a lower bound while the axle adheres, an interval once it slips.

:func:`low_adhesion_stretches` turns the low adhesion of all axles into stretches of
the line (start and end positions, the friction found, which axles and when): the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adhesion.contact_state import CONTACT_OUTPUTS, SlipFrictionSettings, contact_state
from adhesion.detect import ConditionSettings
from adhesion.plant import P_STIFF, plant_parameters
from adhesion.tables import check_fields, spec
from adhesion.vehicle import N_AXLES, G, Vehicle, axle_loads


@dataclass(frozen=True)
class VehicleAdhesionSettings(SlipFrictionSettings):
    """SlipFrictionSettings (an axle's load: the car's payload) and the estimates' rate, the map's merging."""

    rate: float = spec(100.0, unit="Hz", gt=0.0)  # of the estimates (each the mean of its block of samples)
    merge_gap: float = spec(30.0, unit="m", ge=0.0)  # low-adhesion events closer than this are one stretch

    def __post_init__(self):
        check_fields(self, "vehicle_adhesion")


AXLE_OUTPUTS = (*CONTACT_OUTPUTS, "position", "position_std")
# what the axles take from the car's speed filter: the wheels' radius error (where given) turns
# each wheel's speed into its rim's, and its doubt widens the creepage's
CAR_INPUTS = ("speed", "speed_std", "position", "position_std", "wheel_radius_error", "wheel_radius_error_std")


def _blocks(x: np.ndarray, m: int) -> np.ndarray:
    """Means of consecutive blocks of m samples (the last, shorter one too)."""
    n = len(x)
    edges = np.arange(0, n, m)
    return np.add.reduceat(x, edges) / np.diff(np.append(edges, n))


def lagged_loads(
    forces, s, vehicle: Vehicle, gradient_positions, gradients, dt: float, state: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The axles' loads (4, n) [N]: the weight shifted by the rail forces (4, n) [N], following
    them through the suspension (rows dt [s] apart), on the gradient under the car at positions
    s [m]; and the loads after the last row (``state`` to carry into the next call)."""
    g_pos = np.asarray([0.0] if gradient_positions is None else gradient_positions, float)
    g_val = np.asarray([0.0] if gradients is None else gradients, float)
    grade = g_val[np.clip(np.searchsorted(g_pos, s, side="right") - 1, 0, len(g_val) - 1)]
    loads = np.empty_like(forces)
    lag = 1.0 - math.exp(-dt / vehicle.body.suspension_time_constant)
    state = np.full(N_AXLES, vehicle.static_axle_load) if state is None else np.array(state, float)
    for i in range(forces.shape[1]):
        state += lag * (axle_loads(forces[:, i], vehicle.body, float(grade[i])) - state)
        loads[:, i] = state
    return loads, state


def axle_adhesion(
    rec,
    vehicle: Vehicle,
    speed: dict,
    gradient_positions=None,
    gradients=None,
    settings: VehicleAdhesionSettings | None = None,
    conditions: ConditionSettings | None = None,
) -> dict[int, dict[str, np.ndarray]]:
    """Per axle (1..4) the AXLE_OUTPUTS at settings.rate over a vehicle recording, on the car's
    speed estimate ``speed`` (estimate_vehicle_speed's columns); also ``t``."""
    from adhesion.vehicle_sim import axle_column

    settings = settings or VehicleAdhesionSettings()
    t = np.asarray(rec["t"], float)
    dt = float(np.median(np.diff(t)))
    m = max(1, int(round(1.0 / (settings.rate * dt))))
    tb = t[::m]
    car = {name: _blocks(np.asarray(speed[name], float), m) for name in CAR_INPUTS if name in speed}
    w_m = np.array([_blocks(np.asarray(rec[axle_column(k, "omega_motor")], float), m) for k in range(1, N_AXLES + 1)])
    torque = np.array([_blocks(np.asarray(rec[drive_torque_column(rec, k)], float), m) for k in range(1, N_AXLES + 1)])
    # the axles' angular acceleration: the slope of the block means (a block is 1 / rate, longer
    # than the wheels' smoothing of the speed filter)
    wdot = np.gradient(w_m, tb, axis=1)
    forces = rail_forces(vehicle, torque, wdot)
    # the axles' loads: the weight shifted by the traction, following it through the suspension
    loads, _ = lagged_loads(forces, car["position"], vehicle, gradient_positions, gradients, m * dt)
    out = axle_states(vehicle, w_m, torque, wdot, loads, car, settings, conditions or vehicle.condition_bands)
    for a in out.values():
        a["t"] = tb
    return out


def missing_vehicle_columns(columns) -> str | None:
    """The first column of the minimal set a vehicle recording or batch lacks, or None: ``t`` and
    per axle its motor speed and a torque (the drive's estimate, else its command), what an
    on-train logger holds. Currents, voltages and the car's sensors are optional."""
    from adhesion.vehicle_sim import axle_column

    if "t" not in columns:
        return "t"
    for k in range(1, N_AXLES + 1):
        if axle_column(k, "omega_motor") not in columns:
            return axle_column(k, "omega_motor")
        if drive_torque_column(columns, k) not in columns:
            return axle_column(k, "t_e_drive")
    return None


def drive_torque_column(columns, k: int) -> str:
    """The column of axle k's torque: the drive's own estimate, else its command."""
    from adhesion.vehicle_sim import axle_column

    return axle_column(k, "t_e_drive") if axle_column(k, "t_e_drive") in columns else axle_column(k, "t_e_command")


def rail_forces(vehicle: Vehicle, torque: np.ndarray, wdot: np.ndarray) -> np.ndarray:
    """Force at the rail of each axle, its two contacts together [N]: the drive's torque less what
    spins the wheelset up, over the wheel radius per gear ratio; (4, n) from (4, n) [N m], [rad/s^2]."""
    r_gear = vehicle.axle.wheel_radius / vehicle.axle.gear_ratio
    return (torque - vehicle.axle_rig.equivalent_inertia * wdot) / r_gear


def axle_states(
    vehicle: Vehicle,
    w_m,
    torque,
    wdot,
    loads,
    car: dict,
    settings: VehicleAdhesionSettings | None = None,
    conditions: ConditionSettings | None = None,
) -> dict[int, dict[str, np.ndarray]]:
    """AXLE_OUTPUTS per axle from (4, n) motor speeds [rad/s], drive torques [N m], motor
    accelerations [rad/s^2] and axle loads [N], on the car's speed, position and their sigmas
    (``car``, arrays of n); the same formulas for a recording (axle_adhesion) and a live batch."""
    settings = settings or VehicleAdhesionSettings()
    conditions = conditions or vehicle.condition_bands
    r_gear = vehicle.axle.wheel_radius / vehicle.axle.gear_ratio
    j_eq = vehicle.axle_rig.equivalent_inertia
    v, v_std, s = car["speed"], car["speed_std"], car["position"]
    radius = 1.0 + car.get("wheel_radius_error", 0.0)
    v_std = np.hypot(v_std, v * car.get("wheel_radius_error_std", 0.0))
    forces = rail_forces(vehicle, torque, wdot)
    stiffness = plant_parameters(vehicle.axle_rig)[P_STIFF]
    out = {}
    for k in range(N_AXLES):
        n_contact = loads[k] / vehicle.axle.contacts
        scale = (np.abs(torque[k]) + np.abs(j_eq * wdot[k])) / r_gear
        a = contact_state(w_m[k] * r_gear / radius, v, v_std, forces[k], scale, loads[k], vehicle.axle.contacts,
                          stiffness * (n_contact / vehicle.axle_rig.mass.normal_force) ** (2 / 3), vehicle.creep,
                          settings, conditions)  # fmt: skip
        a["position"] = s - vehicle.axle_offsets[k]
        a["position_std"] = car["position_std"]
        out[k + 1] = a
    return out


@dataclass(frozen=True)
class Stretch:
    """A low-adhesion stretch of the line as a vehicle found it."""

    start: float  # m, where the first axle met it
    end: float  # m, where the last one left it
    mu: float  # the friction the slipping axles found there (mu(w)): the median over the stretch ...
    mu_low: float  # ... and the median of its 2-sigma interval's ends
    mu_high: float
    axles: tuple[int, ...]
    t_start: float  # s
    t_end: float  # s
    position_std: float  # m, of the car's position then

    @property
    def start_km(self) -> float:
        return self.start / 1000.0

    @property
    def end_km(self) -> float:
        return self.end / 1000.0


def low_adhesion_stretches(axles: dict[int, dict[str, np.ndarray]], merge_gap: float = 30.0) -> list[Stretch]:
    """The line's stretches of low adhesion: each axle's runs of ``low_adhesion``, as positions
    along the line, merged across axles where they overlap or lie within merge_gap [m]."""
    events = []
    for k, a in axles.items():
        flag = np.asarray(a["low_adhesion"], bool)
        if not flag.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
        for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
            pos = a["position"][i0:i1]
            events.append(
                (
                    float(pos.min()),
                    float(pos.max()),
                    a["mu_slip_low"][i0:i1],
                    a["mu_slip_high"][i0:i1],
                    k,
                    float(a["t"][i0]),
                    float(a["t"][i1 - 1]),
                    float(np.max(a["position_std"][i0:i1])),
                )
            )
    events.sort(key=lambda e: e[0])
    groups: list[list] = []
    for e in events:
        if groups and e[0] <= groups[-1][0][1] + merge_gap:
            g = groups[-1]
            g[0] = (g[0][0], max(g[0][1], e[1]))
            g.append(e)
        else:
            groups.append([(e[0], e[1]), e])
    out = []
    for span, *members in groups:
        lo = np.concatenate([m[2] for m in members])
        hi = np.concatenate([m[3] for m in members])
        out.append(Stretch(span[0], span[1], float(np.median(0.5 * (lo + hi))), float(np.median(lo)),
                           float(np.median(hi)), tuple(sorted({m[4] for m in members})), min(m[5] for m in members),
                           max(m[6] for m in members), max(m[7] for m in members)))  # fmt: skip
    return out


__all__ = ["AXLE_OUTPUTS", "G", "Stretch", "VehicleAdhesionSettings", "axle_adhesion", "low_adhesion_stretches"]


@dataclass
class VehicleReport:
    """What an estimate over a vehicle recording found, in a test engineer's words."""

    samples: int
    sample_rate: float
    sensors: tuple[str, ...]
    stretches: list[Stretch]
    all_axles_slip_s: float
    speed_rms: float = math.nan  # against the truth, where the recording has it
    speed_bias: float = math.nan
    speed_within_2_sigma: float = math.nan

    def lines(self) -> list[str]:
        out = [
            f"samples             {self.samples} at {self.sample_rate:.0f} Hz",
            f"car sensors used    {', '.join(self.sensors) or 'none (the axles and the force balance)'}",
            f"all axles slipping  {self.all_axles_slip_s:.2f} s",
        ]
        if math.isfinite(self.speed_rms):
            out.append(
                f"speed against truth rms {self.speed_rms:.3f} m/s, bias {self.speed_bias:+.3f} m/s, "
                f"{100 * self.speed_within_2_sigma:.1f} % within 2 sigma"
            )
        for s in self.stretches:
            out.append(
                f"low adhesion        km {s.start_km:.3f} - {s.end_km:.3f}: friction {s.mu:.3f} "
                f"[{s.mu_low:.3f}, {s.mu_high:.3f}], axles {','.join(map(str, s.axles))}, "
                f"t {s.t_start:.1f} - {s.t_end:.1f} s"
            )
        if not self.stretches:
            out.append("low adhesion        none found (no axle slipped on low friction)")
        return out


def route_of(rec) -> tuple[np.ndarray | None, np.ndarray | None, float | None]:
    """(gradient positions [m], gradients [-], start position [m]) a vehicle recording carries
    as route knowledge (docs/VEHICLE.md: metadata), each None where it is absent."""
    meta = rec.metadata
    try:
        g_pos = g_val = None
        if "gradient_km" in meta:
            g_pos = np.array([float(v) * 1000.0 for v in meta["gradient_km"].split(",")])
            g_val = np.array([float(v) / 1000.0 for v in meta["gradient_permille"].split(",")])
        start = float(meta["start_position_m"]) if "start_position_m" in meta else None
    except (ValueError, KeyError) as exc:
        from adhesion.recording import RecordingError

        raise RecordingError(f"vehicle recording metadata: route not readable ({exc})") from None
    if g_pos is not None and (g_val is None or g_pos.shape != g_val.shape):
        from adhesion.recording import RecordingError

        raise RecordingError("vehicle recording metadata: gradient_km and gradient_permille differ in length")
    return g_pos, g_val, start


def estimate_vehicle_recording(
    rec,
    vehicle: Vehicle | None = None,
    speed_settings=None,
    settings: VehicleAdhesionSettings | None = None,
    conditions: ConditionSettings | None = None,
):
    """The car's speed, each axle's adhesion and the line's low-adhesion stretches over a
    vehicle recording; (estimates as a Recording at settings.rate, VehicleReport)."""
    from adhesion.estimators.vehicle_speed import VehicleSpeedSettings, estimate_vehicle_speed
    from adhesion.recording import Recording, RecordingError
    from adhesion.vehicle import load_vehicle
    from adhesion.vehicle_sim import axle_column

    missing = missing_vehicle_columns(rec)
    if missing:
        raise RecordingError(f"not a vehicle recording: no column {missing!r} (docs/VEHICLE.md: the minimal set)")
    vehicle = vehicle or load_vehicle(rec.metadata.get("vehicle_file"))
    settings = settings or VehicleAdhesionSettings()
    speed_settings = speed_settings or VehicleSpeedSettings()
    g_pos, g_val, start = route_of(rec)
    speed = estimate_vehicle_speed(rec, vehicle, g_pos, g_val, speed_settings, initial_position=start)
    axles = axle_adhesion(rec, vehicle, speed, g_pos, g_val, settings, conditions)
    stretches = low_adhesion_stretches(axles, settings.merge_gap)
    t = np.asarray(rec["t"], float)
    m = max(1, int(round(1.0 / (settings.rate * float(np.median(np.diff(t)))))))
    cols = {"t": axles[1]["t"]}
    for name in ("speed", "speed_std", "position", "position_std", "wheel_radius_error"):
        cols[name] = _blocks(np.asarray(speed[name], float), m)
    # flags as 0/1, so that a CSV reads back as numbers
    cols["all_axles_slip"] = np.maximum.reduceat(np.asarray(speed["all_axles_slip"]), np.arange(0, len(t), m))
    for k, a in axles.items():
        for name in AXLE_OUTPUTS:
            v = a[name]
            cols[axle_column(k, name)] = v.astype(float) if v.dtype == bool else v
    sensors = tuple(
        name
        for name, col in (("GPS", "gps_speed"), ("radar", "radar_speed"), ("accelerometer", "acceleration"))
        if col in rec and np.isfinite(np.asarray(rec[col], float)).any()
    )
    report = VehicleReport(
        samples=len(t),
        sample_rate=1.0 / float(np.median(np.diff(t))),
        sensors=sensors,
        stretches=stretches,
        all_axles_slip_s=float(np.sum(speed["all_axles_slip"])) * float(np.median(np.diff(t))),
    )
    if "true_speed" in rec:
        err = np.asarray(speed["speed"]) - np.asarray(rec["true_speed"], float)
        report.speed_rms = float(np.sqrt(np.mean(err**2)))
        report.speed_bias = float(np.mean(err))
        report.speed_within_2_sigma = float(np.mean(np.abs(err) <= 2.0 * np.asarray(speed["speed_std"])))
    meta = {**rec.metadata, "estimator": "vehicle speed filter + per-axle adhesion", "sensors": ",".join(sensors)}
    return Recording(cols, meta), report


@dataclass(frozen=True)
class LineStretch:
    """A stretch of the line where vehicles found low adhesion, from their placed alarms."""

    start: float  # m
    end: float  # m
    mu: float  # the friction found: the median of its reports' intervals' middles (NaN: none given)
    mu_low: float
    mu_high: float
    reporters: tuple[str, ...]  # "vehicle/axle" of each axle that found it
    first_t: float  # s (the vehicles' own clocks)
    last_t: float
    first_received: float  # Unix time
    last_received: float
    open: bool  # an alarm in it still in force


def stretches_from_alarms(alarms: list[dict], merge_gap: float = 30.0) -> list[LineStretch]:
    """The line's low-adhesion stretches from placed alarms (dicts with vehicle, axle, t,
    event onset/clearance, position [m], mu_low, mu_high, received): each axle's onset to its
    clearance (placed where it last found low adhesion), merged across axles and vehicles where
    they overlap or lie within merge_gap [m]. An onset not yet cleared is a stretch of its own
    length so far (its start)."""
    runs = []
    open_runs: dict[tuple[str, str], dict] = {}
    for a in sorted(alarms, key=lambda a: (a.get("received") or 0.0, a.get("t") or 0.0)):
        pos = a.get("position")
        if pos is None or not math.isfinite(pos):
            continue
        who = (a["vehicle"], a["axle"])
        if a["event"] == "onset":
            if who in open_runs:
                runs.append(open_runs.pop(who))
            open_runs[who] = {"start": pos, "end": pos, "lo": [a.get("mu_low")], "hi": [a.get("mu_high")],
                              "who": f"{who[0]}/{who[1]}", "t0": a.get("t"), "t1": a.get("t"),
                              "r0": a.get("received"), "r1": a.get("received"), "open": True}  # fmt: skip
        elif a["event"] == "clearance" and who in open_runs:
            run = open_runs.pop(who)
            run["start"], run["end"] = min(run["start"], pos), max(run["start"], pos)
            run["t1"], run["r1"], run["open"] = a.get("t"), a.get("received"), False
            runs.append(run)
    runs.extend(open_runs.values())
    runs.sort(key=lambda r: r["start"])
    groups: list[list[dict]] = []
    for r in runs:
        if groups and r["start"] <= max(g["end"] for g in groups[-1]) + merge_gap:
            groups[-1].append(r)
        else:
            groups.append([r])
    out = []
    for g in groups:
        lo = np.array([x for r in g for x in r["lo"] if x is not None], float)
        hi = np.array([x for r in g for x in r["hi"] if x is not None], float)
        mid = 0.5 * (lo + hi) if lo.size == hi.size and lo.size else np.array([])
        out.append(
            LineStretch(
                start=min(r["start"] for r in g),
                end=max(r["end"] for r in g),
                mu=float(np.median(mid)) if mid.size else math.nan,
                mu_low=float(np.median(lo)) if lo.size else math.nan,
                mu_high=float(np.median(hi)) if hi.size else math.nan,
                reporters=tuple(sorted({r["who"] for r in g})),
                first_t=min(r["t0"] for r in g),
                last_t=max(r["t1"] for r in g),
                first_received=min(r["r0"] for r in g),
                last_received=max(r["r1"] for r in g),
                open=any(r["open"] for r in g),
            )
        )
    return out


def stretches_ahead(
    position: float, speed: float, stretches: list[LineStretch], horizon: float = 30.0, min_distance: float = 300.0
) -> list[tuple[LineStretch, float]]:
    """The stretches a vehicle at position [m] running forward at speed [m/s] reaches within
    horizon [s] (or min_distance [m], whichever is further), with the distance to each [m];
    none it is already in or past."""
    reach = max(min_distance, horizon * max(speed, 0.0))
    return [(s, s.start - position) for s in stretches if 0.0 < s.start - position <= reach]
