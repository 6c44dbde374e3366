"""Re-adhesion control on the UKF estimate (thesis 4.6, Figures 4-15 and 4-16).

From the estimated condition (mu0 and D of the filter) the creep model gives the optimum
creepage and the peak creep force at the present rolling speed, computed by maximising the
curve (not interpolated from Figure 2-4). The torque command of the drive is saturated at

    T_limit = (R_w / i) n_c F_opt + J_eq (i R_r / R_w) dw_r/dt          (thesis 4-30, 4-31)

where the inertia term uses the roller's acceleration: the motor torque needed to follow the
roller in adhesion. (4-30 writes the motor's own acceleration, which in gross slip is the
slip itself and would raise the limit as the wheel runs away.) A PI regulator on the error
between the limit and the estimated electric torque trims the limit so the drive's actual
torque sits on it (Figure 4-16). The limit acts on |T_e*|, so braking is limited alike, and
it can only lower what the speed controller asks for.

Going past the thesis: a wheel already in gross slip sits on the falling side of the curve,
where the torque of the peak force still exceeds what the contact gives, so the limit alone
would leave it spinning. Beyond the optimum creepage the limit is therefore cut in proportion,
T_limit (1 - slip_gain (|gamma| / gamma_opt - 1)), down to zero: the creep force then brakes
the wheel back to the peak.

Without a usable estimate (none yet, stale, NaN, or no roller speed) the limit is the one of
a safe friction ``safe_mu0``; while the filter is healthy but the contact not excited (the
condition unknown), the limit comes from the upper end of the filter's belief, mu0 + 2 sigma,
never below the safe one. An unexcited contact is working below its adhesion limit; the
uncertainty grows while it stays so, which lets the torque back after a patch of low
friction has passed, and the first slip tells the filter the friction within milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import Latest, OnlineEstimator
from adhesion.params import Rig
from adhesion.plant import creep_optimum, plant_parameters
from adhesion.recording import Recording
from adhesion.scenario import Scenario
from adhesion.simulate import Simulator
from adhesion.tables import check_fields, from_table, spec

STATUSES = ("estimate", "unexcited", "safe: no estimate", "safe: stale", "safe: degraded")


@dataclass(frozen=True)
class ReadhesionSettings:
    enabled: bool = True
    period: float = spec(0.002, unit="s", gt=0.0, le=0.1)  # between updates of the limit (the filter runs every sample)
    kp: float = spec(0.3, unit="-", ge=0.0, le=10.0)  # PI on (limit - |estimated T_e|)
    ki: float = spec(30.0, unit="1/s", ge=0.0, le=1e4)
    correction_max: float = spec(1.0, unit="N m", ge=0.0, le=100.0)  # bound of the PI's trim of the limit
    safe_mu0: float = spec(0.03, unit="-", ge=0.001, le=1.0)  # friction assumed without a usable estimate
    safe_residual_ratio: float = spec(0.35, unit="-", ge=0.0, le=1.0)  # its D
    stale_after: float = spec(0.05, unit="s", gt=0.0)  # an estimate older than this is stale
    creepage_ratio: float = spec(1.0, unit="-", ge=0.1, le=1.0)  # aim at this fraction of the optimum creepage
    accel_time_constant: float = spec(0.02, unit="s", gt=0.0)  # filter of the roller acceleration (inertia term)
    slip_gain: float = spec(1.0, unit="-", ge=0.0, le=100.0)  # cut of the limit per unit creepage beyond the optimum
    probe_sigmas: float = spec(2.0, unit="-", ge=0.0, le=10.0)  # unexcited: the limit of mu0 + probe_sigmas mu0_std

    def __post_init__(self):
        check_fields(self, "readhesion")


def settings_from_table(table: dict, where: str = "[readhesion]") -> ReadhesionSettings:
    """ReadhesionSettings from a configuration table, every key checked."""
    return from_table(ReadhesionSettings, table, where)


def safe_torque_limit(rig: Rig, settings: ReadhesionSettings | None = None, speed: float = 1.0) -> float:
    """The torque limit [N m] with no usable estimate: the peak of the creep curve of the safe
    friction (settings.safe_mu0, safe_residual_ratio) at a rolling speed [m/s], at the motor.

    What a drive falls back to when its commands stop or cannot be trusted: low enough that the
    wheel does not run away on the worst contact the controller is set for."""
    s = settings or ReadhesionSettings()
    g = rig.geometry
    _, f_opt = creep_optimum(speed, s.safe_mu0, s.safe_residual_ratio, plant_parameters(rig))
    return float(g.contacts * g.wheel_radius / g.gear_ratio * f_opt)


class ReadhesionController:
    """Computes the torque limit of one axle from its latest estimate."""

    def __init__(self, rig: Rig, settings: ReadhesionSettings | None = None):
        self.rig = rig
        self.settings = settings or ReadhesionSettings()
        self.p = plant_parameters(rig)
        g = rig.geometry
        self._force_to_torque = g.contacts * g.wheel_radius / g.gear_ratio
        self._roller_to_motor = g.gear_ratio * g.roller_radius / g.wheel_radius
        self._integral = 0.0
        self._accel = 0.0
        self._last_wr = math.nan
        self._last_t = math.nan
        self.status = "safe: no estimate"
        self.optimum_creepage = math.nan
        self.optimum_force = math.nan

    def _rolling_speed(self, e: Latest) -> float:
        g = self.rig.geometry
        return 0.5 * (g.wheel_radius * e.omega_motor / g.gear_ratio + g.roller_radius * e.omega_roller)

    def update(self, t: float, e: Latest) -> float:
        """The torque limit [N m] at time t [s] from the estimate e; ``status`` says on what."""
        s = self.settings
        usable = (
            math.isfinite(e.t)
            and math.isfinite(e.mu0)
            and math.isfinite(e.omega_motor)
            and math.isfinite(e.omega_roller)
            and math.isfinite(e.t_e)
        )
        if not usable:
            self.status = "safe: no estimate"
        elif t - e.t > s.stale_after:
            self.status = "safe: stale"
        elif e.degraded:
            self.status = "safe: degraded"
        elif e.condition == "unknown":
            self.status = "unexcited"
        else:
            self.status = "estimate"
        if self.status.startswith("safe"):
            mu0, d = s.safe_mu0, s.safe_residual_ratio
        else:
            mu0 = e.mu0
            if self.status == "unexcited":
                mu0 = max(e.mu0 + s.probe_sigmas * e.mu0_std, s.safe_mu0)
            d = e.residual_ratio if math.isfinite(e.residual_ratio) else s.safe_residual_ratio
        speed = self._rolling_speed(e) if usable else self.rig.geometry.roller_radius * 1.0
        g_opt, f_opt = creep_optimum(speed, mu0, d, self.p)
        if s.creepage_ratio < 1.0:
            from adhesion.plant import creep_force_of

            f_opt = creep_force_of(s.creepage_ratio * g_opt, speed, mu0, d, self.p)
        self.optimum_creepage, self.optimum_force = float(g_opt), float(f_opt)
        limit = self._force_to_torque * f_opt
        # the inertia term of 4-30, from the roller's (filtered) acceleration
        if usable and math.isfinite(self._last_wr) and t > self._last_t:
            raw = (e.omega_roller - self._last_wr) / (t - self._last_t)
            a = min(1.0, (t - self._last_t) / s.accel_time_constant)
            self._accel += a * (raw - self._accel)
        if usable:
            self._last_wr, self._last_t = e.omega_roller, t
        direction = math.copysign(1.0, e.t_e) if usable and e.t_e != 0 else 1.0
        inertia = self.rig.equivalent_inertia * self._roller_to_motor * self._accel * direction
        limit += max(0.0, inertia)
        # beyond the peak: cut the limit so the creep force brings the wheel back
        if usable and not self.status.startswith("safe") and math.isfinite(e.creepage) and g_opt > 0:
            excess = abs(e.creepage) / g_opt - 1.0
            if excess > 0.0:
                limit *= max(0.0, 1.0 - s.slip_gain * excess)
        # PI trim so the drive's torque sits on the limit when the speed controller asks for more
        if usable and not self.status.startswith("safe") and abs(e.t_e) > 0.8 * limit:
            err = limit - abs(e.t_e)
            self._integral += s.ki * err * s.period
            self._integral = min(max(self._integral, -s.correction_max), s.correction_max)
            trim = min(max(s.kp * err + self._integral, -s.correction_max), s.correction_max)
        else:
            self._integral *= 0.9  # not saturating: let the trim fade
            trim = 0.0
        return max(0.0, limit + trim)


STATUS_CODE = {name: i for i, name in enumerate(STATUSES)}


def run_closed_loop(
    scenario: Scenario,
    estimator: EstimatorSettings | None = None,
    settings: ReadhesionSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    estimate_fault: Callable[[float, Latest], Latest] | None = None,
    sample_fault: Callable[[dict], dict] | None = None,
) -> Recording:
    """The simulator, the UKF and the re-adhesion controller in one process (thesis Figure 4-15).

    With ``settings.enabled`` false the same loop runs without limiting the torque.
    estimate_fault : optional hook that may corrupt the estimate the controller sees
        (fault tests: a NaN or a missing estimate).
    sample_fault : optional hook that corrupts each batch on its way to the estimator (a failing
        sensor, e.g. adhesion.faults.FaultInjector); the plant and the returned samples are sound.
    Returns the samples with the truth, the estimates (columns est_*), the torque limit and
    the controller's status (control_status: index into STATUSES).
    """
    settings = settings or ReadhesionSettings()
    sim = Simulator(scenario, settle=False)
    online = OnlineEstimator(scenario.rig, estimator, sample_period=sim.dt)
    ctrl = ReadhesionController(scenario.rig, settings)
    n_per = max(1, int(round(settings.period / sim.dt)))
    limit = math.inf
    # the settle phase runs in the loop too: an axle in service is already under its control
    while sim.settle_remaining > 0:
        batch = sim.settle_step(n_per, torque_limit=limit)
        online.process(batch)
        if settings.enabled:
            limit = ctrl.update(float(batch["t"][-1]) + sim.dt, online.latest)
    parts, est_parts, status_parts, degraded_parts = [], [], [], []
    while not sim.done:
        batch = sim.step(n_per, torque_limit=limit)
        out = online.process(batch if sample_fault is None else sample_fault(batch))
        parts.append(batch)
        est_parts.append(out)
        degraded_parts.append(np.full(len(batch["t"]), online.latest.degraded))
        seen = online.latest if estimate_fault is None else estimate_fault(sim.t, online.latest)
        if settings.enabled:
            limit = ctrl.update(sim.t, seen)
            code = STATUS_CODE[ctrl.status]
        else:
            limit, code = math.inf, -1
        status_parts.append(np.full(len(batch["t"]), code, dtype=np.int64))
        if progress is not None:
            progress(sim.k, sim.n_samples)
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    est = np.vstack(est_parts)
    from adhesion.estimators.steps import DERIVED_NAMES

    for i, name in enumerate(DERIVED_NAMES):
        cols[f"est_{name}"] = est[:, i]
    from adhesion.estimators.steps import O_MU0_STD

    cols["est_mu0_std"] = est[:, O_MU0_STD]
    cols["est_degraded"] = np.concatenate(degraded_parts)
    # the status during a period applies to the limit used in the next one
    status = np.concatenate(status_parts)
    cols["control_status"] = np.concatenate([[STATUS_CODE["safe: no estimate"]], status[:-1]])
    meta = {**sim.metadata(), "readhesion": "on" if settings.enabled else "off"}
    return Recording(cols, meta)


# --- comparing with and without control (thesis 4.6.2) -----------------------------------------


def _true_optimum(rec: Recording, rig: Rig):
    from adhesion.contact import CreepModel

    model = CreepModel(rig)
    v = np.maximum(np.abs(rec["true_speed"]), 0.05)
    return model.optimum(v, rec["true_mu0"], rec["true_residual_ratio"])


def slip_episodes(rec: Recording, rig: Rig, min_duration: float = 0.02) -> list[tuple[float, float]]:
    """Intervals where the contact works beyond half its optimum creepage (near or past the peak)."""
    from adhesion.evaluate import runs_at_least

    g_opt, _ = _true_optimum(rec, rig)
    mask = runs_at_least(np.abs(rec["true_creepage"]) > 0.5 * g_opt, int(round(min_duration * rec.rate)))
    t = np.asarray(rec["t"], float)
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return [
        (float(t[a]), float(t[b - 1])) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
    ]


def time_to_speed(rec: Recording, scenario: Scenario, tolerance: float = 0.01) -> list[tuple[float, float]]:
    """For each speed step: (step time, seconds until the roller's surface is within tolerance of
    the commanded wheel surface speed and stays so for 0.1 s; inf if never)."""
    from adhesion.evaluate import runs_at_least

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


def control_table(without: Recording, with_: Recording, scenario: Scenario) -> list[list]:
    """Rows (quantity, without control, with control) for thesis 4.6.2 and the issue's figures."""
    rig = scenario.rig
    rows = [["peak creepage [%]", 100 * float(np.max(np.abs(without["true_creepage"]))),
             100 * float(np.max(np.abs(with_["true_creepage"])))]]  # fmt: skip
    t = np.asarray(without["t"], float)
    g_opt_w, f_pk_w = _true_optimum(without, rig)
    g_opt_c, f_pk_c = _true_optimum(with_, rig)
    # with control, the episode is where the limit holds the drive's torque command down
    limiting = np.abs(with_["t_e_command"]) >= 0.999 * np.asarray(with_["torque_limit"], float)
    for a, b in slip_episodes(without, rig):
        m = (t >= a) & (t <= b)
        mc = limiting & (t >= a) & (t <= b + 0.5)
        if not mc.any():
            mc = m
        u_w = float(np.mean(np.abs(without["true_creep_force"][m]) / f_pk_w[m]))
        u_c = float(np.mean(np.abs(with_["true_creep_force"][mc]) / f_pk_c[mc]))
        rows.append([f"adhesion utilisation, slip {a:.2f}..{b:.2f} s", u_w, u_c])
        settled_w = m & (t >= a + 0.1)
        settled_c = mc & (t >= a + 0.1)
        if settled_w.any() and settled_c.any():
            dev_w = float(np.mean(np.abs(np.abs(without["true_creepage"][settled_w]) - g_opt_w[settled_w])))
            dev_c = float(np.mean(np.abs(np.abs(with_["true_creepage"][settled_c]) - g_opt_c[settled_c])))
            rows.append(["  |creepage - optimum| once settled [points]", 100 * dev_w, 100 * dev_c])
    for (ts, dw), (_, dc) in zip(time_to_speed(without, scenario), time_to_speed(with_, scenario), strict=True):
        target = float(scenario.speed_command.at(ts)) / math.pi
        rows.append([f"roller at the {target:g} pi command after the step at {ts:g} s [s]", dw, dc])
    return rows


def compare_control(
    scenario: Scenario,
    estimator: EstimatorSettings | None = None,
    settings: ReadhesionSettings | None = None,
) -> tuple[Recording, Recording, list[list]]:
    """The programme without and with re-adhesion control; their recordings and the table."""
    import dataclasses

    settings = settings or ReadhesionSettings()
    without = run_closed_loop(scenario, estimator, dataclasses.replace(settings, enabled=False))
    with_ = run_closed_loop(scenario, estimator, dataclasses.replace(settings, enabled=True))
    return without, with_, control_table(without, with_, scenario)


def control_figure(without: Recording, with_: Recording, rig: Rig, title: str = ""):
    """Wheel and roller speed, creepage, creep force and creepage-creep force, with and without
    the controller (thesis Figures 4-17..4-21)."""
    from adhesion.plotting import _plt

    plt = _plt()
    g = rig.geometry
    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    axes = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 0]),
            fig.add_subplot(grid[1, 1]), fig.add_subplot(grid[2, :])]  # fmt: skip
    for rec, label, style in ((without, "without control", "-"), (with_, "with control", "-")):
        t = rec["t"]
        step = max(1, len(t) // 5000)
        axes[0].plot(t[::step], g.wheel_radius * rec["true_omega_wheel"][::step], style, lw=0.9, label=label)
        axes[1].plot(t[::step], g.roller_radius * rec["true_omega_roller"][::step], style, lw=0.9, label=label)
        axes[2].plot(t[::step], 100 * rec["true_creepage"][::step], style, lw=0.9, label=label)
        axes[3].plot(t[::step], rec["true_creep_force"][::step], style, lw=0.9, label=label)
        axes[4].plot(100 * rec["true_creepage"][::step], rec["true_creep_force"][::step], ".", ms=1.5, label=label)
    g_opt, _ = _true_optimum(with_, rig)
    axes[2].plot(with_["t"][:: max(1, len(g_opt) // 5000)], 100 * g_opt[:: max(1, len(g_opt) // 5000)], "k:", lw=0.8,
                 label="optimum creepage")  # fmt: skip
    names = ("(4-17) wheel surface speed [m/s]", "(4-18) roller surface speed [m/s]", "(4-19) creepage [%]",
             "(4-20) creep force [N]", "(4-21) creep force [N] against creepage [%]")  # fmt: skip
    for ax, name in zip(axes, names, strict=True):
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[:4]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig
