"""Re-adhesion control in two layers: the drive's slip loop and the estimator above it
(thesis 4.6, Figures 4-15 and 4-16, made to hold with real timing).

The live system cannot act on an estimate the instant it is made: samples travel in batches,
the estimator runs behind them, its command travels back. A torque limit computed from an
estimate tens of milliseconds old lets a wheel spin up before it arrives. So the work is split
as traction drives split it:

- the **slip loop** (:mod:`adhesion.slip`) runs in the drive at the sample rate on the
  measured motor and roller speeds and holds the creepage at or below a set point, within a
  torque ceiling. No estimate, no bus: it works when they fail.
- this **controller** runs on the estimate and moves that set point and ceiling. From the
  estimated condition (mu0 and D of the filter) the creep model gives the optimum creepage
  and the peak creep force at the present rolling speed (the curve maximised, not read off
  Figure 2-4). The set point is ``creepage_ratio`` times the optimum creepage; the ceiling
  the torque of ``ceiling_margin`` times the peak force plus the inertia term of thesis
  4-30, 4-31, J_eq (i R_r / R_w) dw_r/dt, from the roller's acceleration (the motor torque
  needed to follow the roller in adhesion).

Latency then delays only the set point. Without a usable estimate (none yet, stale, NaN,
degraded, or a contact too little excited for the filter to know its friction: an interval
that spans bands beyond low adhesion, detect.resolved) the command says so: no set point, the
drive's own torque limit as ceiling, and
the slip loop works on its conservative fallback creepage (a conventional slip controller).
A source whose commands stop does the same (services.sources.CommandGate): fail safe, never
"no limit".
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adhesion import slip
from adhesion.departures import plant_rig
from adhesion.detect import resolved
from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import Latest, OnlineEstimator
from adhesion.estimators.steps import DERIVED_NAMES, O_MU0_STD
from adhesion.evaluate import runs_at_least, runs_of
from adhesion.params import Rig
from adhesion.plant import creep_optimum, plant_parameters
from adhesion.recording import Recording
from adhesion.scenario import Scenario
from adhesion.simulate import Simulator
from adhesion.slip import SlipLoopSettings
from adhesion.tables import check_fields, from_table, spec

STATUSES = (
    "estimate",
    "fallback: unexcited",
    "fallback: no estimate",
    "fallback: stale",
    "fallback: degraded",
    "fallback: no command",
    "off",
)
MODES = ("without", "with", "fallback")


@dataclass(frozen=True)
class ReadhesionSettings:
    enabled: bool = True
    safe_mu0: float = spec(slip.SAFE_MU0, unit="-", ge=0.001, le=1.0)  # friction of the safe limit (no speed signals)
    safe_residual_ratio: float = spec(slip.SAFE_RESIDUAL_RATIO, unit="-", ge=0.0, le=1.0)  # its D
    stale_after: float = spec(0.05, unit="s", gt=0.0)  # an estimate older than this is stale
    creepage_ratio: float = spec(1.0, unit="-", ge=0.1, le=2.0)  # set point: this times the optimum creepage
    ceiling_margin: float = spec(2.0, unit="-", ge=1.0, le=10.0)  # ceiling: this times the peak force's torque
    accel_time_constant: float = spec(0.02, unit="s", gt=0.0)  # filter of the roller acceleration (inertia term)
    command_timeout: float = spec(0.5, unit="s", gt=0.0)  # without a fresh command the loop falls back
    smoothing: float = spec(0.1, unit="s", ge=0.0, le=10.0)  # time constant of the set point and ceiling

    def __post_init__(self):
        check_fields(self, "readhesion")


def settings_from_table(table: dict, where: str = "[readhesion]") -> ReadhesionSettings:
    """ReadhesionSettings from a configuration table, every key checked."""
    return from_table(ReadhesionSettings, table, where)


def safe_torque_limit(rig: Rig, settings: ReadhesionSettings | None = None, speed: float = 1.0) -> float:
    """The torque limit [N m] with no usable speed signal: the peak of the creep curve of the safe
    friction (settings.safe_mu0, safe_residual_ratio) at a rolling speed [m/s], at the motor.

    What a drive without a slip loop falls back to when its commands stop or cannot be trusted:
    low enough that the wheel does not run away on the worst contact the controller is set for."""
    s = settings or ReadhesionSettings()
    return slip.safe_torque_limit(rig, s.safe_mu0, s.safe_residual_ratio, speed)


@dataclass(frozen=True)
class Command:
    """What the estimator tells the drive's slip loop."""

    t: float  # s, the sample time it was computed from
    torque_limit: float  # N m, the ceiling
    creepage_setpoint: float  # -, NaN: the loop's own fallback set point
    status: str


class ReadhesionController:
    """The set point and ceiling of one axle's slip loop from its latest estimate."""

    def __init__(self, rig: Rig, settings: ReadhesionSettings | None = None, fallback_setpoint: float | None = None):
        """fallback_setpoint : the creepage the drive's loop holds without a command (default
        SlipLoopSettings'), where the smoothed set point starts from."""
        self.rig = rig
        self.settings = settings or ReadhesionSettings()
        self.fallback_setpoint = fallback_setpoint or SlipLoopSettings().fallback_creepage
        self.p = plant_parameters(rig)
        g = rig.geometry
        self._force_to_torque = g.contacts * g.wheel_radius / g.gear_ratio
        self._roller_to_motor = g.gear_ratio * g.roller_radius / g.wheel_radius
        self._accel = 0.0
        self._last_wr = math.nan
        self._last_t = math.nan
        self.status = "fallback: no estimate"
        self.optimum_creepage = math.nan
        self.optimum_force = math.nan
        self._setpoint = math.nan  # smoothed, while estimates are in force
        self._ceiling = math.nan
        self._smoothed_t = math.nan

    def _smooth(self, t: float, setpoint: float, ceiling: float):
        """The set point (in log) and the ceiling through a first-order filter: a filter's
        transient after a step of the contact (tens of ms of a wrong mu0) must not throw the
        loop's set point about; the loop itself catches the slip meanwhile."""
        if not math.isfinite(self._smoothed_t):
            self._setpoint, self._ceiling = self.fallback_setpoint, self.rig.motor.torque_limit  # where the loop was
            self._smoothed_t = t
        a = 1.0 if self.settings.smoothing == 0 else min(1.0, max(0.0, t - self._smoothed_t) / self.settings.smoothing)
        self._smoothed_t = t
        self._setpoint = math.exp(math.log(self._setpoint) + a * (math.log(setpoint) - math.log(self._setpoint)))
        self._ceiling += a * (ceiling - self._ceiling)
        return self._setpoint, self._ceiling

    def _rolling_speed(self, e: Latest) -> float:
        g = self.rig.geometry
        return 0.5 * (g.wheel_radius * e.omega_motor / g.gear_ratio + g.roller_radius * e.omega_roller)

    def command(self, t: float, e: Latest) -> Command:
        """The command at time t [s] from the estimate e; ``status`` says on what."""
        s = self.settings
        drive_max = self.rig.motor.torque_limit
        usable = all(math.isfinite(x) for x in (e.t, e.mu0, e.mu0_std, e.omega_motor, e.omega_roller, e.t_e))
        if not usable:
            self.status = "fallback: no estimate"
        elif t - e.t > s.stale_after:
            self.status = "fallback: stale"
        elif e.degraded:
            self.status = "fallback: degraded"
        elif not resolved(e.condition):  # the interval spans the bands whose optima differ
            self.status = "fallback: unexcited"
        else:
            self.status = "estimate"
        if usable and math.isfinite(self._last_wr) and t > self._last_t:
            raw = (e.omega_roller - self._last_wr) / (t - self._last_t)
            self._accel += min(1.0, (t - self._last_t) / s.accel_time_constant) * (raw - self._accel)
        if usable:
            self._last_wr, self._last_t = e.omega_roller, t
        t_cmd = e.t if math.isfinite(e.t) else t
        if self.status != "estimate":
            self.optimum_creepage = self.optimum_force = math.nan
            self._smoothed_t = math.nan
            return Command(t_cmd, drive_max, math.nan, self.status)
        d = e.residual_ratio if math.isfinite(e.residual_ratio) else s.safe_residual_ratio
        speed = max(abs(self._rolling_speed(e)), 0.05)
        g_opt, f_opt = creep_optimum(speed, e.mu0, d, self.p)
        self.optimum_creepage, self.optimum_force = float(g_opt), float(f_opt)
        # the ceiling on the upper end of the belief: a low estimate must not starve the wheel
        _, f_high = creep_optimum(speed, e.mu0 + 2.0 * e.mu0_std, d, self.p)
        direction = math.copysign(1.0, e.t_e) if e.t_e != 0 else 1.0
        inertia = self.rig.equivalent_inertia * self._roller_to_motor * self._accel * direction
        ceiling = min(s.ceiling_margin * self._force_to_torque * float(f_high) + max(0.0, inertia), drive_max)
        setpoint, ceiling = self._smooth(t, s.creepage_ratio * float(g_opt), ceiling)
        return Command(t_cmd, ceiling, setpoint, self.status)


STATUS_CODE = {name: i for i, name in enumerate(STATUSES)}


def run_closed_loop(
    scenario: Scenario,
    estimator: EstimatorSettings | None = None,
    settings: ReadhesionSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    estimate_fault: Callable[[float, Latest], Latest] | None = None,
    sample_fault: Callable[[dict], dict] | None = None,
    mode: str = "with",
    delay: float = 0.0,
    batch: float = 0.01,
    slip_loop: SlipLoopSettings | None = None,
) -> Recording:
    """The simulator, the UKF and the two-layer re-adhesion control in one process, with the
    timing of the live system (thesis Figure 4-15 across a bus).

    mode : "without" (no limit at all), "with" (the slip loop on the estimator's commands) or
        "fallback" (the estimator absent: the slip loop alone on its fallback set point).
        ``settings.enabled`` false means "without".
    delay : s from the end of a batch of samples to its command taking effect at the drive
        (estimation and both trips over the bus). The estimator sees samples in batches of
        ``batch`` s, as from a source; the drive takes the command in force each millisecond.
    estimate_fault : optional hook that may corrupt the estimate the controller sees
        (fault tests: a NaN or a missing estimate).
    sample_fault : optional hook that corrupts each batch on its way to the estimator (e.g.
        adhesion.faults.FaultInjector): a fault only the estimator sees; the drive and the
        returned samples are sound. A sensor that fails for the drive too is the scenario's
        (``[sensors] roller_encoder_loss_start``, ``unmeasured``).
    Returns the samples with the truth, the estimates (columns est_*, NaN with no estimator),
    the torque limit the drive applied, the set point in force (``creepage_setpoint``) and the
    status of the command in force (``control_status``: index into STATUSES, -1 without control).
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    if not (math.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay: expected a finite number of seconds >= 0, got {delay}")
    settings = settings or ReadhesionSettings()
    loop = _ClosedLoop(
        scenario,
        estimator,
        settings,
        mode if settings.enabled else "without",
        delay,
        slip_loop or SlipLoopSettings(),
        estimate_fault,
        sample_fault,
    )
    return loop.run(batch, progress)


class _ClosedLoop:
    """The state of one run_closed_loop: the plant with its drive, the estimator, and the
    commands on their way to the drive."""

    def __init__(self, scenario, estimator, settings, mode, delay, loop, estimate_fault, sample_fault):
        self.scenario, self.settings, self.mode, self.delay, self.loop = scenario, settings, mode, delay, loop
        self.estimate_fault, self.sample_fault = estimate_fault, sample_fault
        self.sim = Simulator(scenario, settle=False, slip_loop=loop)
        absent = mode == "fallback"
        self.online = None if absent else OnlineEstimator(scenario.rig, estimator, sample_period=self.sim.dt)
        self.ctrl = ReadhesionController(scenario.rig, settings, loop.fallback_creepage)
        self.fallback = Command(-math.inf, scenario.rig.motor.torque_limit, math.nan, "fallback: no command")
        self.in_force, self.received_at = self.fallback, -math.inf
        self.pending: collections.deque = collections.deque()  # (time it takes effect, Command)
        self.est_parts: list[np.ndarray] = []
        self.degraded_parts: list[np.ndarray] = []

    def now(self) -> float:
        sim = self.sim
        return sim.t if sim.settle_remaining == 0 else -sim.settle_remaining * sim.dt

    def drive_inputs(self, t: float) -> tuple[float, float | None, int]:
        """(ceiling, set point, status code) the drive works on at time t."""
        while self.pending and self.pending[0][0] <= t + 1e-12:
            self.in_force, self.received_at = self.pending.popleft()[1], t
        if self.in_force is not self.fallback and t - self.received_at > self.settings.command_timeout:
            self.in_force = self.fallback  # commands stopped: the loop falls back, never "no limit"
        if self.mode == "without":
            return math.inf, None, -1
        if self.mode == "fallback":
            return self.fallback.torque_limit, self.loop.fallback_creepage, STATUS_CODE["fallback: no command"]
        cmd = self.in_force
        return cmd.torque_limit, self.loop.clip_setpoint(cmd.creepage_setpoint), STATUS_CODE[cmd.status]

    def estimate(self, samples: dict, record: bool) -> None:
        """A batch through the estimator; its command goes on its way to the drive."""
        n = len(samples["t"])
        if self.online is None:
            if record:
                self.est_parts.append(np.full((n, len(DERIVED_NAMES) + 1), np.nan))
                self.degraded_parts.append(np.zeros(n, bool))
            return
        out = self.online.process(samples if self.sample_fault is None else self.sample_fault(samples))
        if record:
            self.est_parts.append(np.column_stack([out[:, : len(DERIVED_NAMES)], out[:, O_MU0_STD]]))
            self.degraded_parts.append(np.full(n, self.online.latest.degraded))
        t_end = float(samples["t"][-1]) + self.sim.dt
        latest = self.online.latest
        seen = latest if self.estimate_fault is None else self.estimate_fault(t_end, latest)
        self.pending.append((t_end + self.delay, self.ctrl.command(t_end, seen)))

    def run(self, batch: float, progress) -> Recording:
        sim = self.sim
        n_batch = max(1, int(round(batch / sim.dt)))
        n_chunk = max(1, min(n_batch, int(round(0.001 / sim.dt))))
        parts, status_parts, setpoint_parts, collected = [], [], [], []
        # the settle phase runs in the loop too: an axle in service is already under its control
        while sim.settle_remaining > 0 or not sim.done:
            settling = sim.settle_remaining > 0
            ceiling, setpoint, code = self.drive_inputs(self.now())
            step = sim.settle_step if settling else sim.step
            chunk = step(n_chunk, torque_limit=ceiling, creepage_setpoint=setpoint)
            if not settling:
                parts.append(chunk)
                status_parts.append(np.full(len(chunk["t"]), code, dtype=np.int64))
                setpoint_parts.append(np.full(len(chunk["t"]), math.nan if setpoint is None else setpoint))
            collected.append(chunk)
            ends = sim.done if not settling else sim.settle_remaining == 0
            if sum(len(c["t"]) for c in collected) >= n_batch or ends:
                self.estimate({k: np.concatenate([c[k] for c in collected]) for k in collected[0]}, not settling)
                collected = []
            if progress is not None and not settling:
                progress(sim.k, sim.n_samples)
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        est = np.vstack(self.est_parts)
        for i, name in enumerate(DERIVED_NAMES):
            cols[f"est_{name}"] = est[:, i]
        cols["est_mu0_std"] = est[:, len(DERIVED_NAMES)]
        cols["est_degraded"] = np.concatenate(self.degraded_parts)
        cols["creepage_setpoint"] = np.concatenate(setpoint_parts)
        cols["control_status"] = np.concatenate(status_parts)
        meta = {**sim.metadata(), "readhesion": self.mode, "command_delay_s": f"{self.delay:g}"}
        return Recording(cols, meta)


# --- comparing with and without control (thesis 4.6.2) -----------------------------------------


def _true_optimum(rec: Recording, rig: Rig):
    """(optimum creepage, peak force) of the plant's curve at each sample; ``rig`` is the plant's
    (the rig file as its [plant] table departs), the rolling speed floored at MIN_SPEED."""
    from adhesion.contact import CreepModel

    v = np.maximum(np.abs(rec["true_speed"]), MIN_SPEED)
    return CreepModel(rig).optimum(v, rec["true_mu0"], rec["true_residual_ratio"])


def scored_creepage(rec: Recording, rig: Rig) -> np.ndarray:
    """|creepage| [-] as the scores count it: the slip velocity over the rolling speed, that
    floored at MIN_SPEED, so that a wheel spinning in the crawl band counts (at standstill the
    creepage itself is 0/0)."""
    g = rig.geometry
    slip = g.wheel_radius * np.asarray(rec["true_omega_wheel"], float) - g.roller_radius * np.asarray(
        rec["true_omega_roller"], float
    )
    return np.abs(slip) / np.maximum(np.abs(np.asarray(rec["true_speed"], float)), MIN_SPEED)


def slip_episodes(rec: Recording, rig: Rig, min_duration: float = 0.02) -> list[tuple[float, float]]:
    """Intervals where the contact works beyond half its optimum creepage (near or past the
    peak); ``rig`` the plant's."""
    g_opt, _ = _true_optimum(rec, rig)
    mask = runs_at_least(scored_creepage(rec, rig) > 0.5 * g_opt, int(round(min_duration * rec.rate)))
    t = np.asarray(rec["t"], float)
    return [(float(t[a]), float(t[b - 1])) for a, b in runs_of(mask)]


def time_to_speed(rec: Recording, scenario: Scenario, tolerance: float = 0.01) -> list[tuple[float, float]]:
    """For each speed step: (step time, seconds until the roller's surface is within tolerance of
    the commanded wheel surface speed and stays so for 0.1 s; inf if never)."""
    g = scenario.rig.geometry
    t = np.asarray(rec["t"], float)
    roller = g.roller_radius * np.asarray(rec["true_omega_roller"], float)
    out = []
    times = list(scenario.speed_command.times[1:])
    for i, ts in enumerate(times):
        end = times[i + 1] if i + 1 < len(times) else t[-1] + 1
        target = g.wheel_radius * float(scenario.speed_command.at(ts)) / g.gear_ratio
        idx = np.flatnonzero((t >= ts) & (t < end))
        ok = runs_at_least(np.abs(roller[idx] - target) <= tolerance * abs(target), int(round(0.1 * rec.rate)))
        out.append((float(ts), float(t[idx[np.argmax(ok)]] - ts) if ok.any() else math.inf))
    return out


MIN_SPEED = 0.3  # m/s: below it, slip is scored against this speed (at standstill creepage is 0/0)
FORCE_LOST = 0.05  # gross slip: past the peak, with this share of the peak force lost


def limit_binds(rec: Recording) -> np.ndarray:
    """True where the drive's torque is held at its limit: it asks for more than it may have."""
    return np.abs(np.asarray(rec["t_e_command"], float)) >= 0.999 * np.asarray(rec["torque_limit"], float)


def demand_window(runs: dict[str, Recording], rig: Rig) -> np.ndarray:
    """The samples where every configuration asks for more than the contact gives: within the
    slip episodes of the run without control (the programme's demand), those where every run
    under a limit is held at it. One window for all, and taken from all alike: a run that
    reaches its speed sooner stops asking, and its samples after that would measure the
    demand, not the control; nor does one configuration choose the window of the others."""
    without = runs["without"]
    t = np.asarray(without["t"], float)
    window = np.zeros(t.size, bool)
    for a, b in slip_episodes(without, rig):
        window |= (t >= a) & (t <= b)
    for run in runs.values():
        if np.isfinite(np.asarray(run["torque_limit"], float)).any():
            window &= limit_binds(run)
    return window


def control_metrics(rec: Recording, rig: Rig, window: np.ndarray, settle: float = 0.1) -> dict[str, float]:
    """The figures of merit of one closed-loop run (fractions, not per cent), on the plant's
    curve (``rig`` the plant's), creepage as :func:`scored_creepage` counts it.

    peak_creepage : largest |creepage|
    gross_slip_s : the longest continuous time past the peak of the curve with over FORCE_LOST
        of the peak force lost (a run-away; a wheel held on a flat top is not one)
    utilisation : mean of |creep force| / peak force over ``window``
    from_optimum_points : mean | |creepage| - optimum creepage | in points of creepage over
        ``window``, from ``settle`` s into each of its episodes
    """
    t = np.asarray(rec["t"], float)
    gam = scored_creepage(rec, rig)
    g_opt, f_pk = _true_optimum(rec, rig)
    util = np.abs(np.asarray(rec["true_creep_force"], float)) / f_pk
    runaway = (gam > g_opt) & (util < 1.0 - FORCE_LOST)
    longest = max((b - a for a, b in runs_of(runaway)), default=0) / rec.rate
    settled = np.zeros(t.size, bool)
    for a, b in runs_of(window):
        settled[a:b] = t[a:b] >= t[a] + settle
    dev = np.abs(gam - g_opt)
    return {
        "peak_creepage": float(np.max(gam)) if gam.size else 0.0,
        "gross_slip_s": float(longest),
        "utilisation": float(np.mean(util[window])) if window.any() else math.nan,
        "from_optimum_points": float(100 * np.mean(dev[settled])) if settled.any() else math.nan,
    }


def run_metrics(runs: dict[str, Recording], rig: Rig) -> dict[str, dict[str, float]]:
    """control_metrics of each configuration over one :func:`demand_window` (all samples where
    there is no run without control); ``rig`` the plant's."""
    if "without" in runs:
        window = demand_window(runs, rig)
    else:
        window = np.ones(len(next(iter(runs.values()))["t"]), bool)
    return {n: control_metrics(r, rig, window) for n, r in runs.items()}


def control_table(
    runs: dict[str, Recording], scenario: Scenario, metrics: dict[str, dict[str, float]] | None = None
) -> tuple[list[str], list[list]]:
    """(header, rows) of the figures of merit per configuration, the same window for all
    (``metrics`` as run_metrics gives them, computed if not given), and the time to reach each
    speed step (thesis 4.6.2)."""
    names = list(runs)
    metrics = metrics if metrics is not None else run_metrics(runs, plant_rig(scenario.rig, scenario.plant))
    labels = (
        ("peak creepage [%]", "peak_creepage", 100.0),
        ("longest gross slip [s]", "gross_slip_s", 1.0),
        ("adhesion utilisation (where all ask for more than the contact gives)", "utilisation", 1.0),
        ("|creepage - optimum| once settled [points]", "from_optimum_points", 1.0),
    )
    rows = [[label, *(scale * metrics[n][key] for n in names)] for label, key, scale in labels]
    speeds = {n: time_to_speed(r, scenario) for n, r in runs.items()}
    for i, (ts, _) in enumerate(speeds[names[0]]):
        target = float(scenario.speed_command.at(ts)) / math.pi
        rows.append(
            [f"roller at the {target:g} pi command after the step at {ts:g} s [s]", *(speeds[n][i][1] for n in names)]
        )
    return ["quantity", *names], rows


def compare_control(
    scenario: Scenario,
    estimator: EstimatorSettings | None = None,
    settings: ReadhesionSettings | None = None,
    delay: float = 0.0,
    modes: tuple[str, ...] = MODES,
    slip_loop: SlipLoopSettings | None = None,
) -> tuple[dict[str, Recording], dict[str, dict[str, float]], tuple[list[str], list[list]]]:
    """The programme in each configuration of ``modes`` with commands ``delay`` s late; the
    recordings, the metrics per configuration (for JSON) and the table."""
    runs = {m: run_closed_loop(scenario, estimator, settings, mode=m, delay=delay, slip_loop=slip_loop) for m in modes}
    metrics = run_metrics(runs, plant_rig(scenario.rig, scenario.plant))
    return runs, metrics, control_table(runs, scenario, metrics)


def control_figure(runs: dict[str, Recording], rig: Rig, title: str = ""):
    """Wheel and roller speed, creepage, creep force and creepage-creep force in each
    configuration (thesis Figures 4-17..4-21: without and with the controller)."""
    from adhesion.plotting import _plt

    plt = _plt()
    g = rig.geometry
    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    axes = [
        fig.add_subplot(grid[0, 0]),
        fig.add_subplot(grid[0, 1]),
        fig.add_subplot(grid[1, 0]),
        fig.add_subplot(grid[1, 1]),
        fig.add_subplot(grid[2, :]),
    ]
    labels = {"without": "without control", "with": "with control", "fallback": "slip loop alone (no estimator)"}
    for name, rec in runs.items():
        label, style = labels.get(name, name), "-"
        t = rec["t"]
        step = max(1, len(t) // 5000)
        axes[0].plot(t[::step], g.wheel_radius * rec["true_omega_wheel"][::step], style, lw=0.9, label=label)
        axes[1].plot(t[::step], g.roller_radius * rec["true_omega_roller"][::step], style, lw=0.9, label=label)
        axes[2].plot(t[::step], 100 * rec["true_creepage"][::step], style, lw=0.9, label=label)
        axes[3].plot(t[::step], rec["true_creep_force"][::step], style, lw=0.9, label=label)
        axes[4].plot(100 * rec["true_creepage"][::step], rec["true_creep_force"][::step], ".", ms=1.5, label=label)
    ref = runs.get("with", next(iter(runs.values())))
    g_opt, _ = _true_optimum(ref, rig)
    axes[2].plot(
        ref["t"][:: max(1, len(g_opt) // 5000)],
        100 * g_opt[:: max(1, len(g_opt) // 5000)],
        "k:",
        lw=0.8,
        label="optimum creepage",
    )
    names = (
        "(4-17) wheel surface speed [m/s]",
        "(4-18) roller surface speed [m/s]",
        "(4-19) creepage [%]",
        "(4-20) creep force [N]",
        "(4-21) creep force [N] against creepage [%]",
    )
    for ax, name in zip(axes, names, strict=True):
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[:4]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig
