"""The drive's own slip loop: a fast creepage regulator at the sample rate, with no bus in it.

Traction drives do not wait for a remote estimate to stop a wheel spinning: the inverter
compares the wheel's speed with the ground's (here the roller's) every sample and cuts the
torque when the slip passes a set point. The estimator above it, whose estimates arrive tens
of milliseconds late, only moves that set point (to the optimum creepage of the condition it
has identified) and a torque ceiling. Latency then delays the set point, not the cut.

Measured signals only, as a drive has them:

- the wheel speed from the motor's speed feedback (omega_motor / i), lightly filtered;
- the roller speed from its encoder's whole-pulse count, through a third-order tracker (a
  windowed difference of counts is 0.6 rad/s coarse at 10 ms, several per cent of creepage;
  the tracker's speed is unbiased on ramps and smooth to a few mm/s).

The regulator works on the slip velocity w = v_wheel - v_roller against its set point
w* = max(setpoint |v|, w_min) (a creepage set point, held to a slip velocity at low speed where
creepage is ill defined), w_min = min_slip_velocity plus, below crawl_speed, an allowance that
grows to crawl_allowance at standstill (a pulse of the roller's encoder every tens of ms there:
its tracked speed is that much rougher). With e = (|w| - w*) / w*:

    dL/dt = -ki e T_scale                   e > 0 and |w| not falling (slipping: down, the
                                            faster the further; held while the slip falls back)
    dL/dt = min(ki (-e) T_scale, recovery)  e <= 0 (back up, no faster than ``recovery``)
    limit = clamp(L - kp max(e, 0) T_scale, 0, ceiling)

As a slip begins, L is cut to the torque the contact carries, |T_drive - J_eq dw_m/dt| (the
drive's torque less what spins the wheelset up): the slip stops growing at once, with no
unwinding from the ceiling first and no cut far below the adhesion. L stays within
[0, ceiling]. Non-finite speeds give the safe limit (the peak torque of the
worst contact the drive is set for): fail safe, never open.

The step is one numba function, called by the simulator's kernel every sample and, through
``.py_func``, by the plain reference in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.params import Rig
from adhesion.tables import check_fields, from_table, spec

# loop state vector
SS_ANGLE, SS_SPEED, SS_ACCEL, SS_WHEEL, SS_LIMIT, SS_ACTIVE, SS_READY, SS_SLIP_LAG, SS_WHEEL_LAG, N_SS = range(10)
# loop parameter vector
(
    SP_MIN_SLIP,
    SP_KP,
    SP_KI,
    SP_RECOVERY,
    SP_TRACK_BW,
    SP_WHEEL_TC,
    SP_T_SCALE,
    SP_WHEEL_PER_MOTOR,
    SP_ROLLER_RADIUS,
    SP_PPR,
    SP_SAFE_LIMIT,
    SP_SLIP_TC,
    SP_CRAWL_ALLOWANCE,
    SP_CRAWL_SPEED,
    SP_INERTIA,
    N_SP,
) = range(16)


@dataclass(frozen=True)
class SlipLoopSettings:
    """The drive-side slip loop ([slip_loop] of a configuration)."""

    fallback_creepage: float = spec(0.02, unit="-", gt=0.0, le=0.2)  # set point with no fresh command
    min_setpoint: float = spec(0.005, unit="-", gt=0.0, le=0.2)  # a commanded set point is held within
    max_setpoint: float = spec(0.05, unit="-", gt=0.0, le=0.3)  # [min_setpoint, max_setpoint]
    min_slip_velocity: float = spec(0.02, unit="m/s", gt=0.0, le=1.0)  # the set point at low speed
    crawl_allowance: float = spec(0.04, unit="m/s", ge=0.0, le=1.0)  # added at standstill, none from crawl_speed
    crawl_speed: float = spec(0.3, unit="m/s", gt=0.0, le=10.0)  # (the roller's pulses come too seldom there)
    kp: float = spec(0.1, unit="-", ge=0.0, le=100.0)  # cut of the limit per unit relative excess, of T_scale
    ki: float = spec(50.0, unit="1/s", ge=0.0, le=1e5)  # its rate per unit relative excess
    recovery: float = spec(40.0, unit="N m/s", gt=0.0, le=1e5)  # fastest rise of the limit below the set point
    tracker_bandwidth: float = spec(60.0, unit="rad/s", gt=0.0, le=1e4)  # roller-speed tracker
    wheel_time_constant: float = spec(0.001, unit="s", ge=0.0, le=1.0)  # filter of the motor-speed feedback
    slip_rate_time_constant: float = spec(0.002, unit="s", gt=0.0, le=1.0)  # of the slip's rate of change

    def __post_init__(self):
        check_fields(self, "slip_loop")
        if self.min_setpoint > self.max_setpoint:
            raise ValueError(f"[slip_loop] min_setpoint {self.min_setpoint} exceeds max_setpoint {self.max_setpoint}")

    def clip_setpoint(self, setpoint: float | None) -> float:
        """A commanded creepage set point within [min_setpoint, max_setpoint]; the fallback one
        for a missing (None) or non-finite one."""
        if setpoint is None or not math.isfinite(setpoint):
            return self.fallback_creepage
        return min(max(float(setpoint), self.min_setpoint), self.max_setpoint)


def settings_from_table(table: dict, where: str = "[slip_loop]") -> SlipLoopSettings:
    """SlipLoopSettings from a configuration table, every key checked."""
    return from_table(SlipLoopSettings, table, where)


SAFE_MU0, SAFE_RESIDUAL_RATIO = 0.03, 0.35  # the worst contact a drive is set for (readhesion's defaults too)


def safe_torque_limit(
    rig: Rig, mu0: float = SAFE_MU0, residual_ratio: float = SAFE_RESIDUAL_RATIO, speed: float = 1.0
) -> float:
    """The torque limit [N m] at the motor of the peak of the creep curve of a safe friction
    (mu0, residual_ratio) at a rolling speed [m/s]: what a drive may give with no usable speed
    signal or estimate, low enough that the wheel does not run away on the worst contact."""
    from adhesion.plant import creep_optimum, plant_parameters

    g = rig.geometry
    _, f_opt = creep_optimum(speed, mu0, residual_ratio, plant_parameters(rig))
    return float(g.contacts * g.wheel_radius / g.gear_ratio * f_opt)


def loop_parameters(rig: Rig, settings: SlipLoopSettings, safe_limit: float) -> np.ndarray:
    """The parameter vector read by :func:`slip_loop_step` (safe_limit in N m)."""
    g = rig.geometry
    sp = np.zeros(N_SP)
    sp[SP_MIN_SLIP] = settings.min_slip_velocity
    sp[SP_KP] = settings.kp
    sp[SP_KI] = settings.ki
    sp[SP_RECOVERY] = settings.recovery
    sp[SP_TRACK_BW] = settings.tracker_bandwidth
    sp[SP_WHEEL_TC] = settings.wheel_time_constant
    sp[SP_T_SCALE] = rig.motor.torque_limit
    sp[SP_WHEEL_PER_MOTOR] = g.wheel_radius / g.gear_ratio
    sp[SP_ROLLER_RADIUS] = g.roller_radius
    sp[SP_PPR] = rig.sensors.encoder_pulses_per_rev
    sp[SP_SAFE_LIMIT] = safe_limit
    sp[SP_SLIP_TC] = settings.slip_rate_time_constant
    sp[SP_CRAWL_ALLOWANCE] = settings.crawl_allowance
    sp[SP_CRAWL_SPEED] = settings.crawl_speed
    sp[SP_INERTIA] = rig.equivalent_inertia
    return sp


def new_state() -> np.ndarray:
    """A loop that has seen no sample yet (it starts from the first one)."""
    return np.zeros(N_SS)


@njit(cache=True, error_model="numpy")
def slip_loop_step(ss, sp, roller_count, motor_speed, torque_now, setpoint, ceiling, dt):
    """One sample of the slip loop; the torque limit [N m] for the next.

    ss : loop state (updated in place); sp : parameters (:func:`loop_parameters`)
    roller_count : whole pulses of the roller encoder; motor_speed : rad/s, the speed feedback
    torque_now : N m, the drive's present torque command; setpoint : creepage [-]
    ceiling : N m, the highest limit allowed (the estimator's, or the drive's own); dt : s
    """
    if not (math.isfinite(roller_count) and math.isfinite(motor_speed) and math.isfinite(setpoint)):
        ss[SS_READY] = 0.0  # start the tracker afresh once the signals return
        return min(sp[SP_SAFE_LIMIT], ceiling)
    angle = 2.0 * math.pi * (roller_count + 0.5) / sp[SP_PPR]  # the middle of the pulse
    if ss[SS_READY] == 0.0:
        ss[SS_ANGLE] = angle
        ss[SS_SPEED] = motor_speed * sp[SP_WHEEL_PER_MOTOR] / sp[SP_ROLLER_RADIUS]  # assume no slip yet
        ss[SS_ACCEL] = 0.0
        ss[SS_SLIP_LAG] = 0.0
        ss[SS_WHEEL_LAG] = motor_speed
        ss[SS_WHEEL] = motor_speed
        ss[SS_LIMIT] = ceiling
        ss[SS_ACTIVE] = 0.0
        ss[SS_READY] = 1.0
    # a third-order tracker of the roller angle (three poles at -bw): its speed is unbiased while
    # the roller accelerates steadily, and smooth, as the pulse quantisation is filtered twice
    bw = sp[SP_TRACK_BW]
    r = angle - ss[SS_ANGLE]
    ss[SS_ANGLE] += (ss[SS_SPEED] + 3.0 * bw * r) * dt
    ss[SS_SPEED] += (ss[SS_ACCEL] + 3.0 * bw * bw * r) * dt
    ss[SS_ACCEL] += bw * bw * bw * r * dt
    a = dt / (sp[SP_WHEEL_TC] + dt)
    ss[SS_WHEEL] += a * (motor_speed - ss[SS_WHEEL])
    v_wheel = sp[SP_WHEEL_PER_MOTOR] * ss[SS_WHEEL]
    v_roller = sp[SP_ROLLER_RADIUS] * ss[SS_SPEED]
    slip = v_wheel - v_roller
    # is the slip already falling back? (its rate through a first-order lag)
    falling = abs(slip) < abs(ss[SS_SLIP_LAG])
    lag = dt / (sp[SP_SLIP_TC] + dt)
    ss[SS_SLIP_LAG] += lag * (slip - ss[SS_SLIP_LAG])
    # the torque the contact carries: the drive's less what accelerates the wheelset's inertia
    accel = (ss[SS_WHEEL] - ss[SS_WHEEL_LAG]) / (sp[SP_SLIP_TC] + dt)
    ss[SS_WHEEL_LAG] += lag * (ss[SS_WHEEL] - ss[SS_WHEEL_LAG])
    carried = abs(torque_now - sp[SP_INERTIA] * accel)
    speed = 0.5 * (abs(v_wheel) + abs(v_roller))
    target = setpoint * speed
    floor = sp[SP_MIN_SLIP]
    if speed < sp[SP_CRAWL_SPEED]:
        floor += sp[SP_CRAWL_ALLOWANCE] * (1.0 - speed / sp[SP_CRAWL_SPEED])
    if target < floor:
        target = floor
    e = (abs(slip) - target) / target
    if e > 10.0:
        e = 10.0
    scale = sp[SP_T_SCALE]
    limit = ss[SS_LIMIT]
    if e > 0.0:
        if ss[SS_ACTIVE] == 0.0:
            # as the slip begins: at once to what the contact carries (the slip stops growing),
            # not from the ceiling down, nor far below the adhesion
            limit = min(limit, carried)
            ss[SS_ACTIVE] = 1.0
        if not falling:  # then down the further past the set point, until the slip falls back
            limit -= sp[SP_KI] * e * scale * dt
    else:
        rise = -sp[SP_KI] * e * scale
        if rise > sp[SP_RECOVERY]:
            rise = sp[SP_RECOVERY]
        limit += rise * dt
        if limit >= ceiling:
            ss[SS_ACTIVE] = 0.0
    if limit > ceiling:
        limit = ceiling
    if limit < 0.0:
        limit = 0.0
    ss[SS_LIMIT] = limit
    out = limit - sp[SP_KP] * (e if e > 0.0 else 0.0) * scale
    return out if out > 0.0 else 0.0


def measured_creepage(ss: np.ndarray, sp: np.ndarray) -> float:
    """The loop's own creepage [-] from its state (NaN before its first sample)."""
    if ss[SS_READY] == 0.0:
        return math.nan
    v_wheel = sp[SP_WHEEL_PER_MOTOR] * ss[SS_WHEEL]
    v_roller = sp[SP_ROLLER_RADIUS] * ss[SS_SPEED]
    speed = 0.5 * (abs(v_wheel) + abs(v_roller))
    return (v_wheel - v_roller) / speed if speed > 0 else 0.0
