"""Drive controllers: indirect field-oriented control (thesis 2.3.2, 4.4.1) and volts/hertz (2.3.1, 4.3.1).

Both are discrete controllers ticking at a fixed period, compiled with numba; their gains
are derived from the rig by pole placement unless a scenario gives them. The torque command
of the field-oriented control accepts an external limit (the re-adhesion controller's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.params import ParameterError, Rig
from adhesion.plant import I_A, I_B, P_LM, P_LR, P_NP, P_RR, W_M
from adhesion.tables import check_fields, spec

FOC, VOLTS_PER_HERTZ = 0, 1

# controller state vector
CS_SPEED_INT, CS_ID_INT, CS_IQ_INT, CS_THETA, CS_TORQUE_CMD, N_CS = range(6)
# controller parameter vector
(
    CP_MODE,
    CP_KP_W,
    CP_KI_W,
    CP_KP_I,
    CP_KI_I,
    CP_T_MAX,
    CP_PSI_REF,
    CP_V_MAX,
    CP_SIGMA_LS,
    CP_F0,
    CP_RAMP,
    CP_V0,
    CP_V_PER_HZ,
    N_CP,
) = range(14)


@dataclass(frozen=True)
class ControlSettings:
    """Drive controller settings. Gains left as None are placed from the bandwidths."""

    mode: str = spec("foc", choices=("foc", "vhz"))  # indirect field-oriented, or open-loop volts/hertz
    speed_bandwidth: float = spec(30.0, unit="rad/s", gt=0.0)  # speed loop crossover (with the roller coupled)
    current_bandwidth: float = spec(1250.0, unit="rad/s", gt=0.0)  # current loop crossover
    speed_kp: float | None = spec(None, unit="N m s/rad", gt=0.0)
    speed_ki: float | None = spec(None, unit="N m/rad", ge=0.0)
    current_kp: float | None = spec(None, unit="V/A", gt=0.0)
    current_ki: float | None = spec(None, unit="V/(A s)", ge=0.0)
    rotor_flux: float | None = spec(None, unit="Wb", gt=0.0)  # default the rig's rated_rotor_flux
    torque_limit: float | None = spec(None, unit="N m", gt=0.0)  # default the rig's torque_limit
    # volts/hertz (thesis 4-13, 4-14): f = f0 t / ramp for t <= ramp, V_m = v0 + v_per_hz f
    vhz_frequency: float = spec(50.0, unit="Hz", gt=0.0)  # f0
    vhz_ramp_time: float = spec(0.25, unit="s", gt=0.0)
    vhz_boost: float = spec(30.0, unit="V", ge=0.0)  # v0 (peak phase voltage)
    vhz_volts_per_hertz: float = spec(5.0, unit="V/Hz", ge=0.0)

    def __post_init__(self):
        check_fields(self, "control")


def control_parameters(rig: Rig, s: ControlSettings) -> np.ndarray:
    """Pack controller settings into the vector read by :func:`control_tick`."""
    m = rig.motor
    g = rig.geometry
    # inertia seen by the motor with the wheel stuck to the roller
    j_total = (
        rig.equivalent_inertia + rig.mass.roller_inertia * (g.wheel_radius / (g.gear_ratio * g.roller_radius)) ** 2
    )
    sigma_ls = m.leakage_coefficient * m.stator_inductance
    # resistance of the stator-current dynamics: Rs + Rr (Lm/Lr)^2
    r_sigma = m.stator_resistance + m.rotor_resistance * (m.magnetizing_inductance / m.rotor_inductance) ** 2
    cp = np.zeros(N_CP)
    cp[CP_MODE] = FOC if s.mode == "foc" else VOLTS_PER_HERTZ
    cp[CP_KP_W] = s.speed_kp if s.speed_kp is not None else j_total * s.speed_bandwidth
    cp[CP_KI_W] = s.speed_ki if s.speed_ki is not None else cp[CP_KP_W] * s.speed_bandwidth / 4.0
    cp[CP_KP_I] = s.current_kp if s.current_kp is not None else sigma_ls * s.current_bandwidth
    cp[CP_KI_I] = s.current_ki if s.current_ki is not None else r_sigma * s.current_bandwidth
    cp[CP_T_MAX] = s.torque_limit if s.torque_limit is not None else m.torque_limit
    cp[CP_PSI_REF] = s.rotor_flux if s.rotor_flux is not None else m.rated_rotor_flux
    cp[CP_V_MAX] = m.max_phase_voltage
    cp[CP_SIGMA_LS] = sigma_ls
    cp[CP_F0] = s.vhz_frequency
    cp[CP_RAMP] = s.vhz_ramp_time
    cp[CP_V0] = s.vhz_boost
    cp[CP_V_PER_HZ] = s.vhz_volts_per_hertz
    for k, name in ((CP_KP_W, "speed_kp"), (CP_KI_W, "speed_ki"), (CP_KP_I, "current_kp"), (CP_KI_I, "current_ki")):
        if not cp[k] >= 0:
            raise ParameterError(f"control.{name}: must not be negative, got {cp[k]}")
    if not cp[CP_T_MAX] > 0 or not cp[CP_PSI_REF] > 0:
        raise ParameterError("control.torque_limit and control.rotor_flux must be positive")
    return cp


@njit(cache=True, error_model="numpy")
def foc_tick(x, w_ref, torque_limit, h, cs, cp, p):
    """One tick of indirect field-oriented control; returns (u_a, u_b) [V] and updates ``cs``.

    x : plant state (currents, fluxes, speeds as measured by the inverter)
    w_ref : motor speed command [rad/s]
    torque_limit : external limit of |T_e*| [N m] (re-adhesion), inf when none
    h : tick period [s]
    """
    limit = _torque_ceiling(torque_limit, cp)
    # speed PI with conditional integration (no wind-up against the torque limit)
    err = w_ref - x[W_M]
    integ = cs[CS_SPEED_INT] + cp[CP_KI_W] * err * h
    t_ref = cp[CP_KP_W] * err + integ
    if t_ref > limit:
        t_ref = limit
    elif t_ref < -limit:
        t_ref = -limit
    else:
        cs[CS_SPEED_INT] = integ
    if cs[CS_SPEED_INT] > limit:
        cs[CS_SPEED_INT] = limit
    elif cs[CS_SPEED_INT] < -limit:
        cs[CS_SPEED_INT] = -limit
    return foc_current_loop(x, t_ref, h, cs, cp, p)


@njit(cache=True, error_model="numpy")
def foc_torque_tick(x, t_ref, torque_limit, h, cs, cp, p):
    """One tick of field-oriented control under a torque command [N m] (a traction drive: the
    driver's effort, no speed loop), within the drive's limit and ``torque_limit``; returns
    (u_a, u_b) [V] and updates ``cs``."""
    limit = _torque_ceiling(torque_limit, cp)
    if t_ref > limit:
        t_ref = limit
    elif t_ref < -limit:
        t_ref = -limit
    return foc_current_loop(x, t_ref, h, cs, cp, p)


@njit(cache=True, error_model="numpy", inline="always")
def _torque_ceiling(torque_limit, cp):
    limit = cp[CP_T_MAX]
    if torque_limit < limit:
        limit = torque_limit
    if limit < 0.0:
        limit = 0.0
    return limit


@njit(cache=True, error_model="numpy")
def foc_current_loop(x, t_ref, h, cs, cp, p):
    """The current loops of field-oriented control for the torque reference t_ref [N m]: current
    references and slip frequency (thesis 2-39..2-42), PI in the rotor-flux frame with
    decoupling, the voltage limit; returns (u_a, u_b) [V] and updates ``cs``."""
    lm = p[P_LM]
    lr = p[P_LR]
    n_p = p[P_NP]
    psi_ref = cp[CP_PSI_REF]
    cs[CS_TORQUE_CMD] = t_ref
    i_d_ref = psi_ref / lm
    i_q_ref = t_ref * lr / (1.5 * n_p * lm * psi_ref)
    w_slip = p[P_RR] * i_q_ref / (lr * i_d_ref)
    w_e = n_p * x[W_M] + w_slip
    theta = cs[CS_THETA]
    c = math.cos(theta)
    s = math.sin(theta)
    i_d = c * x[I_A] + s * x[I_B]
    i_q = -s * x[I_A] + c * x[I_B]
    e_d = i_d_ref - i_d
    e_q = i_q_ref - i_q
    sigma_ls = cp[CP_SIGMA_LS]
    v_d = cp[CP_KP_I] * e_d + cs[CS_ID_INT] - w_e * sigma_ls * i_q
    v_q = cp[CP_KP_I] * e_q + cs[CS_IQ_INT] + w_e * sigma_ls * i_d + w_e * lm / lr * psi_ref
    mag = math.sqrt(v_d * v_d + v_q * v_q)
    v_max = cp[CP_V_MAX]
    if mag > v_max:
        v_d *= v_max / mag
        v_q *= v_max / mag
    else:
        cs[CS_ID_INT] += cp[CP_KI_I] * e_d * h
        cs[CS_IQ_INT] += cp[CP_KI_I] * e_q * h
    theta += w_e * h
    if theta > math.pi:
        theta -= 2.0 * math.pi
    elif theta < -math.pi:
        theta += 2.0 * math.pi
    cs[CS_THETA] = theta
    return c * v_d - s * v_q, s * v_d + c * v_q


@njit(cache=True, error_model="numpy")
def vhz_tick(t, h, cs, cp):
    """One tick of open-loop volts/hertz control (thesis 4-13, 4-14); returns (u_a, u_b) [V]."""
    f0 = cp[CP_F0]
    f = f0 * t / cp[CP_RAMP] if t < cp[CP_RAMP] else f0
    if f < 0.0:
        f = 0.0
    v = cp[CP_V0] + cp[CP_V_PER_HZ] * f
    if v > cp[CP_V_MAX]:
        v = cp[CP_V_MAX]
    theta = cs[CS_THETA]
    u_a = v * math.cos(theta)
    u_b = v * math.sin(theta)
    theta += 2.0 * math.pi * f * h
    if theta > math.pi:
        theta -= 2.0 * math.pi
    cs[CS_THETA] = theta
    cs[CS_TORQUE_CMD] = math.nan
    return u_a, u_b


@njit(cache=True, error_model="numpy")
def control_tick(t, x, w_ref, torque_limit, h, cs, cp, p):
    """Dispatch to the drive controller chosen in ``cp``; returns (u_a, u_b) [V]."""
    if cp[CP_MODE] == VOLTS_PER_HERTZ:
        return vhz_tick(t, h, cs, cp)
    return foc_tick(x, w_ref, torque_limit, h, cs, cp, p)
