"""The rig simulator: a scenario in, docs/recording.md samples (with the truth) out.

:class:`Simulator` steps: ``step(n, torque_limit)`` advances n samples and returns them, so a
live service can drive it one batch at a time and feed back a torque limit, while ``run()``
does a whole programme. Both go through one compiled loop (:func:`_advance`): per sample it
reads the sensors, ticks the drive controller (at least at 10 kHz, several ticks per sample
at lower sample rates) and integrates the plant with classical Runge-Kutta, splitting each
tick into as many sub-steps as the stiffness of the contact asks (it grows as 1/V near
standstill), so stick, gross slip and creepage sign changes integrate without chatter.

Random numbers come from one ``numpy`` generator seeded by the scenario and drawn chunk by
chunk in sample order, so a run is the same however it is split into steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion import plant
from adhesion.borrowed import borrowed
from adhesion.contact import friction_coefficient, polach_creep_force
from adhesion.control import CP_PSI_REF, CS_THETA, CS_TORQUE_CMD, N_CS, control_parameters, control_tick
from adhesion.departures import plant_rig
from adhesion.params import Rig
from adhesion.plant import (
    N_STATES,
    P_B,
    P_FN,
    P_GEAR,
    P_INV_J_R,
    P_J_R,
    P_KA,
    P_KS,
    P_LM,
    P_NC,
    P_R_R,
    P_R_W,
    P_STIFF,
    plant_parameters,
    plant_rhs,
    power_terms,
    stiffness_rate,
)
from adhesion.recording import Recording
from adhesion.scenario import Scenario
from adhesion.slip import SlipLoopSettings, loop_parameters, new_state, safe_torque_limit, slip_loop_step

MIN_CONTROL_RATE = 10_000.0  # Hz: the inverter's own control rate, whatever the sample rate
MAX_SUBSTEPS = 4000

# columns of the sample array written by the kernel, in order
COLUMNS = (
    "t",
    "i_alpha",
    "i_beta",
    "u_alpha",
    "u_beta",
    "omega_motor",
    "omega_roller",
    "omega_wheel",
    "t_load",
    "roller_count",
    "wheel_count",
    "t_e_command",
    "true_mu0",
    "true_mu",
    "true_creepage",
    "true_creep_force",
    "true_t_e",
    "true_t_load",
    "true_omega_roller",
    "true_omega_motor",
    "true_omega_wheel",
    "true_i_alpha",
    "true_i_beta",
    "true_psi_alpha",
    "true_psi_beta",
    "true_residual_ratio",
    "true_speed",
    "speed_command",
    "torque_limit",
)
COL = {name: i for i, name in enumerate(COLUMNS)}
INTEGER_COLUMNS = ("roller_count", "wheel_count")

# extended state: the plant's six, then the wheel and roller angles for the encoders, and for a
# torsionally compliant wheelset ([plant]) the wheels' own speed and the axle's twist
X_THETA_W, X_THETA_R, X_W_WHEEL, X_TWIST, N_X = N_STATES, N_STATES + 1, N_STATES + 2, N_STATES + 3, N_STATES + 4
# sensor settings vector
(
    S_NOISE,
    S_ENCODERS,
    S_HALL,
    S_I_STD,
    S_U_STD,
    S_W_STD,
    S_PPR,
    S_CLAMP_GAIN,
    S_CLAMP_OFFSET,
    S_CLAMP_STD,
    S_TORQUE_PER_AMP,
    S_WINDOW,
    S_I_OFFSET,
    S_I_GAIN,
    S_DEAD_V,
    S_PULSE_LOSS,
    S_DRAG,
    S_TORSION_K,
    S_TORSION_C,
    S_J_MOTOR,
    S_J_WHEEL,
    S_TORSION_RATE,
    S_ROLLER_ABSENT,
    S_ROLLER_LOSS_START,
    S_ROLLER_LOSS_END,
    N_S,
) = range(26)
# the drive's roller encoder is taken as silent after this long without a pulse where the
# wheel's speed promises several (a dead encoder or a spin on a standing roller: the drive
# cannot tell them apart, and takes its safe limit)
ROLLER_SILENCE_MIN = 0.02  # s
ROLLER_SILENCE_PULSES = 4.0  # expected pulse periods
# encoder state: samples since the roller's last pulse, roller pulses lost to a fault
ENC_SILENT, ENC_LOST, N_ENC = range(3)
N_NOISE = 6  # standard normals drawn per sample: i_a, i_b, u_a, u_b, w_m, clamp
ENERGY_TERMS = ("electrical_input", "stator_copper", "rotor_copper", "generator", "slip", "axle_damping")


@njit(cache=True, error_model="numpy")
def segment_index(times, k, t):
    """Index of the programme segment holding t, advancing from k (times increase)."""
    n = times.shape[0]
    while k + 1 < n and t >= times[k + 1]:
        k += 1
    while k > 0 and t < times[k]:
        k -= 1
    return k


@njit(cache=True, error_model="numpy")
def _rhs_ext(x, u_a, u_b, mu0, d, lc, lt, contact, p, sp, dx):
    """The plant's right-hand side with the encoders' angles; with a torsionally compliant
    wheelset (sp[S_TORSION_K] > 0) the motor side (rotor, pinion: J_motor) and the wheels
    (the wheelset: J_wheel) turn apart, joined by the axle's twist: T_s = k phi + c dphi/dt."""
    f, te, tl = plant_rhs(x, u_a, u_b, mu0, d, lc, lt, contact, p, dx)
    gear = p[P_GEAR]
    if sp[S_TORSION_K] > 0.0:
        w_w = x[X_W_WHEEL]
        w_r = x[plant.W_R]
        f = 0.0
        if contact > 0.0:
            wm_rigid = w_w * gear  # the motor speed of a rigid axle: the creepage is the wheels'
            f = plant.creep_force_of(
                plant.creepage_of(wm_rigid, w_r, p), plant.rolling_speed(wm_rigid, w_r, p), mu0, d, p
            )
        twist_rate = x[plant.W_M] / gear - w_w
        t_s = sp[S_TORSION_K] * x[X_TWIST] + sp[S_TORSION_C] * twist_rate
        nc = p[P_NC]
        dx[plant.W_M] = (te - t_s / gear) / sp[S_J_MOTOR]
        dx[X_W_WHEEL] = (t_s - nc * p[P_R_W] * f) / sp[S_J_WHEEL]
        dx[plant.W_R] = (nc * p[P_R_R] * f - tl) * p[P_INV_J_R]
        dx[X_TWIST] = twist_rate
        dx[X_THETA_W] = w_w
    else:
        dx[X_W_WHEEL] = dx[plant.W_M] / gear
        dx[X_TWIST] = 0.0
        dx[X_THETA_W] = x[plant.W_M] / gear
    dx[X_THETA_R] = x[plant.W_R]
    return f, te, tl


@njit(cache=True, error_model="numpy")
def _power(x, u_a, u_b, f, tl, p, sp, out):
    """Power flows at x (plant.power_terms), the slip at the wheels' own speed and the axle's
    damping with a compliant wheelset."""
    power_terms(x, u_a, u_b, f, tl, p, out)
    out[5] = 0.0
    if sp[S_TORSION_K] > 0.0:
        out[4] = p[P_NC] * f * (p[P_R_W] * x[X_W_WHEEL] - p[P_R_R] * x[plant.W_R])
        twist_rate = x[plant.W_M] / p[P_GEAR] - x[X_W_WHEEL]
        out[5] = sp[S_TORSION_C] * twist_rate * twist_rate


@njit(cache=True, error_model="numpy")
def _rk4(x, h, u_a, u_b, mu0, d, lc, lt, contact, p, sp, k1, k2, k3, k4, xt, pw, energy):
    """One classical Runge-Kutta step of the extended state, with the energy flows
    integrated by the same quadrature. Returns (creep force, electric torque, load) at x."""
    n = x.shape[0]
    f0, te0, tl0 = _rhs_ext(x, u_a, u_b, mu0, d, lc, lt, contact, p, sp, k1)
    _power(x, u_a, u_b, f0, tl0, p, sp, pw[0])
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k1[i]
    f, _, tl = _rhs_ext(xt, u_a, u_b, mu0, d, lc, lt, contact, p, sp, k2)
    _power(xt, u_a, u_b, f, tl, p, sp, pw[1])
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k2[i]
    f, _, tl = _rhs_ext(xt, u_a, u_b, mu0, d, lc, lt, contact, p, sp, k3)
    _power(xt, u_a, u_b, f, tl, p, sp, pw[2])
    for i in range(n):
        xt[i] = x[i] + h * k3[i]
    f, _, tl = _rhs_ext(xt, u_a, u_b, mu0, d, lc, lt, contact, p, sp, k4)
    _power(xt, u_a, u_b, f, tl, p, sp, pw[3])
    for i in range(n):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    for j in range(energy.shape[0]):
        energy[j] += h / 6.0 * (pw[0, j] + 2.0 * pw[1, j] + 2.0 * pw[2, j] + pw[3, j])
    return f0, te0, tl0


@njit(cache=True, error_model="numpy", inline="always")
def _drive_roller_count(count, silent_for, w_wheel, p, sp):
    """The roller count as the drive's slip loop takes it: NaN where the drive has no roller
    encoder, or where it has been silent [s] for several pulse periods that the wheel's speed
    [rad/s] promises (its fail-safe then holds the safe limit)."""
    if sp[S_ROLLER_ABSENT] > 0.0:
        return math.nan
    pulses_per_s = abs(w_wheel) * p[P_R_W] / p[P_R_R] * sp[S_PPR] * (1.0 - sp[S_PULSE_LOSS]) / (2.0 * math.pi)
    if silent_for > ROLLER_SILENCE_MIN and silent_for * pulses_per_s > ROLLER_SILENCE_PULSES:
        return math.nan
    return count


@njit(cache=True, error_model="numpy")
def _advance(
    n,
    k0,
    t_offset,
    dt,
    n_ctrl,
    x,
    cs,
    ptr,
    energy,
    ring,
    ring_pos,
    speed_t,
    speed_v,
    fric_t,
    fric_v,
    lc_t,
    lc_v,
    lt_t,
    lt_v,
    contact_time,
    torque_limit,
    setpoint,
    ss,
    lp,
    noise,
    sp,
    p,
    cp,
    dp,
    enc,
    out,
):
    """Advance ``n`` samples from sample index ``k0``; rows of ``out`` get RECORDING columns.

    x, cs, ptr, energy, ring, ring_pos, enc are the simulator's state, updated in place.
    torque_limit : N m, the limit from outside (the estimator's ceiling); setpoint : the
    creepage set point of the drive's slip loop (state ss, parameters lp), NaN for no loop.
    p : the plant's parameters (the rig file as departed); dp : the drive's (its nameplate,
    the rig file): the drive's loops run on dp and on what its own sensors read.
    """
    # the caller holds every array for the call: uncounted, they cost no atomic operations (adhesion.borrowed)
    (x, cs, ptr, energy, ring, ring_pos, speed_t, speed_v, fric_t, fric_v, lc_t, lc_v, lt_t, lt_v, contact_time,
     torque_limit, setpoint, ss, lp, noise, sp, p, cp, dp, enc, out) = borrowed(
        (x, cs, ptr, energy, ring, ring_pos, speed_t, speed_v, fric_t, fric_v, lc_t, lc_v, lt_t, lt_v, contact_time,
         torque_limit, setpoint, ss, lp, noise, sp, p, cp, dp, enc, out))  # fmt: skip
    k1 = np.empty(N_X)
    k2 = np.empty(N_X)
    k3 = np.empty(N_X)
    k4 = np.empty(N_X)
    xt = np.empty(N_X)
    xm = np.zeros(N_X)  # the state as the drive's own sensors read it
    pw = np.empty((4, energy.shape[0]))
    h = dt / n_ctrl
    ppr = sp[S_PPR]
    window = int(sp[S_WINDOW])
    ring_len = ring.shape[1]
    two_pi = 2.0 * math.pi
    for j in range(n):
        t = t_offset + (k0 + j) * dt
        tp = t if t > 0.0 else 0.0
        ptr[0] = segment_index(speed_t, ptr[0], tp)
        ptr[1] = segment_index(fric_t, ptr[1], tp)
        ptr[2] = segment_index(lc_t, ptr[2], tp)
        ptr[3] = segment_index(lt_t, ptr[3], tp)
        w_ref = speed_v[ptr[0]]
        mu0 = fric_v[ptr[1], 0]
        d = fric_v[ptr[1], 1]
        lc = lc_v[ptr[2]]
        lt = lt_v[ptr[3]]
        contact = 1.0 if tp >= contact_time else 0.0

        # the truth at the sample instant (forces from the first Runge-Kutta stage below)
        tl = lc * x[plant.W_R] + lt  # the generator's (and the gradient's): what the clamp sees
        drag = sp[S_DRAG]  # bearing drag of a plant off its rig file: unmeasured
        w_m = x[plant.W_M]
        w_r = x[plant.W_R]
        compliant = sp[S_TORSION_K] > 0.0
        w_w = x[X_W_WHEEL] if compliant else w_m / p[P_GEAR]
        wm_rigid = w_w * p[P_GEAR] if compliant else w_m  # the contact sees the wheels' speed
        v = plant.rolling_speed(wm_rigid, w_r, p)
        gamma = plant.creepage_of(wm_rigid, w_r, p) if contact > 0.0 else 0.0

        # encoders: whole-pulse counts and speed from counts over the window
        c_w = math.floor(x[X_THETA_W] * ppr / two_pi)
        c_r = math.floor(x[X_THETA_R] * ppr * (1.0 - sp[S_PULSE_LOSS]) / two_pi)
        if sp[S_ROLLER_LOSS_START] <= t < sp[S_ROLLER_LOSS_END]:
            # a failed roller encoder: the counter stops, and the pulses it misses stay lost
            c_prev = ring[1, ring_pos]
            enc[ENC_LOST] = c_r - c_prev
            c_r = c_prev
        else:
            c_r -= enc[ENC_LOST]
        enc[ENC_SILENT] = enc[ENC_SILENT] + 1.0 if c_r == ring[1, ring_pos] else 0.0
        ring_pos = (ring_pos + 1) % ring_len
        ring[0, ring_pos] = c_w
        ring[1, ring_pos] = c_r
        old = (ring_pos - window) % ring_len
        scale = two_pi / (ppr * window * dt)

        row = out[j]
        row[0] = t
        i_a_meas = x[plant.I_A] * (1.0 + sp[S_I_GAIN]) + sp[S_I_OFFSET]
        if sp[S_NOISE] > 0.0:
            row[1] = i_a_meas + sp[S_I_STD] * noise[j, 0]
            row[2] = x[plant.I_B] + sp[S_I_STD] * noise[j, 1]
            row[5] = w_m + sp[S_W_STD] * noise[j, 4]
        else:
            row[1] = i_a_meas
            row[2] = x[plant.I_B]
            row[5] = w_m
        if sp[S_ENCODERS] > 0.0:
            row[6] = (c_r - ring[1, old]) * scale
            row[7] = (c_w - ring[0, old]) * scale
        else:
            row[6] = w_r
            row[7] = w_w
        if sp[S_HALL] > 0.0:
            tpa = sp[S_TORQUE_PER_AMP]
            current = tl / tpa
            row[8] = tpa * (current * (1.0 + sp[S_CLAMP_GAIN]) + sp[S_CLAMP_OFFSET] + sp[S_CLAMP_STD] * noise[j, 5])
        else:
            row[8] = tl
        row[9] = c_r
        row[10] = c_w
        row[12] = mu0
        row[13] = friction_coefficient(mu0, d, p[P_B], gamma * (v if v > 0.0 else -v))
        row[14] = gamma
        row[17] = tl + drag * w_r
        row[18] = w_r
        row[19] = w_m
        row[20] = w_w
        row[21] = x[plant.I_A]
        row[22] = x[plant.I_B]
        row[23] = x[plant.PSI_A]
        row[24] = x[plant.PSI_B]
        row[25] = d
        row[26] = v
        row[27] = w_ref
        applied = torque_limit
        if setpoint == setpoint:  # the drive's slip loop, on what its sensors measure
            roller_in = _drive_roller_count(c_r, enc[ENC_SILENT] * dt, w_w, p, sp)
            applied = slip_loop_step(ss, lp, roller_in, row[5], cs[CS_TORQUE_CMD], setpoint, torque_limit, dt)
        row[28] = applied
        i_a_err = row[1] - x[plant.I_A]  # the drive's current sensors: offset, gain and noise
        i_b_err = row[2] - x[plant.I_B]
        w_err = row[5] - w_m

        # the drive: n_ctrl control ticks, each integrated in stiffness-sized sub-steps
        for c in range(n_ctrl):
            tc = tp + c * h
            xm[plant.I_A] = x[plant.I_A] + i_a_err
            xm[plant.I_B] = x[plant.I_B] + i_b_err
            xm[plant.W_M] = x[plant.W_M] + w_err
            u_a, u_b = control_tick(tc, xm, w_ref, applied, h, cs, cp, dp)
            if c == 0:
                row[11] = cs[CS_TORQUE_CMD]
                if sp[S_NOISE] > 0.0:
                    row[3] = u_a + sp[S_U_STD] * noise[j, 2]
                    row[4] = u_b + sp[S_U_STD] * noise[j, 3]
                else:
                    row[3] = u_a
                    row[4] = u_b
            lam = stiffness_rate(x, contact, p)
            if sp[S_TORSION_K] > 0.0:
                # the axle's torsional mode, and the wheels' slip dynamics on their own inertia
                lam = max(1.5 * lam, sp[S_TORSION_RATE])
            n_sub = int(math.ceil(h * lam / 2.0))
            if n_sub < 1:
                n_sub = 1
            elif n_sub > MAX_SUBSTEPS:
                n_sub = MAX_SUBSTEPS
            hs = h / n_sub
            # inverter dead time: the phase voltage falls short against the current's sign
            dv = sp[S_DEAD_V]
            u_pa = u_a - (dv if x[plant.I_A] > 0.0 else -dv if x[plant.I_A] < 0.0 else 0.0)
            u_pb = u_b - (dv if x[plant.I_B] > 0.0 else -dv if x[plant.I_B] < 0.0 else 0.0)
            for s in range(n_sub):
                f, te, _ = _rk4(
                    x, hs, u_pa, u_pb, mu0, d, lc + drag, lt, contact, p, sp, k1, k2, k3, k4, xt, pw, energy
                )
                if c == 0 and s == 0:
                    row[15] = f
                    row[16] = te
    return ring_pos


@dataclass
class Summary:
    """What a run did, in the words a test engineer uses."""

    scenario: str
    duration: float  # s
    peak_creepage: float  # -, largest |creepage|
    time_in_gross_slip: float  # s, time beyond the peak of the creep curve
    final_motor_speed: float  # rad/s
    final_wheel_speed: float  # rad/s
    final_roller_speed: float  # rad/s
    peak_creep_force: float  # N

    def lines(self) -> list[str]:
        return [
            f"scenario            {self.scenario}",
            f"duration            {self.duration:.3f} s",
            f"peak creepage       {100 * self.peak_creepage:.2f} %",
            f"time in gross slip  {self.time_in_gross_slip:.3f} s",
            f"peak creep force    {self.peak_creep_force:.1f} N per contact",
            f"final speeds        motor {self.final_motor_speed:.2f}, wheel {self.final_wheel_speed:.2f}, "
            f"roller {self.final_roller_speed:.2f} rad/s",
        ]


def sensor_parameters(scenario: Scenario, plant_rig: Rig, rng: np.random.Generator) -> np.ndarray:
    """The simulator's sensor and departure vector (S_*) of a scenario: the sensors' noise and
    resolution from the rig file, the clamp's error within its specification (drawn once per
    run from ``rng``), the plant's departures that act through the sensors or beside the
    plant (offsets, dead time, drag, a compliant wheelset on the departed ``plant_rig``)."""
    rig = scenario.rig
    acc_rel, acc_abs = rig.sensors.hall_clamp_accuracy
    sens = scenario.sensors
    sp = np.zeros(N_S)
    sp[S_NOISE] = float(sens.noise)
    sp[S_ENCODERS] = float(sens.encoders)
    sp[S_HALL] = float(sens.hall_clamp)
    sp[S_I_STD] = rig.sensors.current_noise_std
    sp[S_U_STD] = rig.sensors.voltage_noise_std
    sp[S_W_STD] = rig.sensors.motor_speed_noise_std
    sp[S_PPR] = rig.sensors.encoder_pulses_per_rev
    # the clamp's error within its specification, drawn once per run
    sp[S_CLAMP_GAIN] = rng.uniform(-acc_rel, acc_rel)
    sp[S_CLAMP_OFFSET] = rng.uniform(-acc_abs, acc_abs)
    sp[S_CLAMP_STD] = 0.5 * acc_abs
    sp[S_TORQUE_PER_AMP] = rig.load.torque_per_amp
    window = max(1, int(round(sens.speed_window * scenario.sample_rate)))
    sp[S_WINDOW] = window
    dep = scenario.plant
    sp[S_I_OFFSET] = dep.current_offset
    sp[S_I_GAIN] = dep.current_gain_error
    sp[S_DEAD_V] = dep.dead_time_voltage
    sp[S_PULSE_LOSS] = dep.roller_pulse_loss
    sp[S_DRAG] = dep.bearing_drag
    sp[S_ROLLER_ABSENT] = float("roller_count" in sens.unmeasured)
    sp[S_ROLLER_LOSS_START] = sens.roller_encoder_loss_start
    sp[S_ROLLER_LOSS_END] = sens.roller_encoder_loss_end
    # a torsionally compliant wheelset: the wheelset's inertia on the wheels' side of the twist
    pm = plant_rig.mass
    sp[S_TORSION_K] = dep.wheelset_torsional_stiffness
    sp[S_TORSION_C] = dep.wheelset_torsional_damping
    sp[S_J_MOTOR] = pm.motor_inertia
    sp[S_J_WHEEL] = pm.wheelset_inertia
    if dep.wheelset_torsional_stiffness > 0.0:
        j_m_at_wheel = pm.motor_inertia * plant_rig.geometry.gear_ratio**2
        omega_n = math.sqrt(dep.wheelset_torsional_stiffness * (1.0 / pm.wheelset_inertia + 1.0 / j_m_at_wheel))
        sp[S_TORSION_RATE] = 2.0 * omega_n + dep.wheelset_torsional_damping * (
            1.0 / pm.wheelset_inertia + 1.0 / j_m_at_wheel
        )
    return sp


class Simulator:
    """A stepping simulator of one scenario.

    >>> sim = Simulator(load_scenario("ch5_base"))
    >>> batch = sim.step(100)            # the next 100 samples, as columns
    >>> batch = sim.step(100, torque_limit=3.0)   # with a re-adhesion torque limit [N m]
    >>> rec = Simulator(load_scenario("ch5_base")).run()   # the whole programme
    """

    def __init__(self, scenario: Scenario, settle: bool = True, slip_loop: SlipLoopSettings | None = None):
        """settle : run the scenario's settle phase now (uncontrolled); False leaves it to
        :meth:`settle_step`, so a caller can drive it, e.g. with its torque limit.
        slip_loop : settings of the drive's slip loop (adhesion.slip), which runs on the
            samples that :meth:`step` is given a creepage set point for."""
        self.scenario = scenario
        self.slip_settings = slip_loop or SlipLoopSettings()
        self.slip_state = new_state()
        self.slip_params = loop_parameters(scenario.rig, self.slip_settings, safe_torque_limit(scenario.rig))
        self._settle_now = settle
        rig = scenario.rig
        # the plant runs on the rig file as departed ([plant]); the drive's control on the file
        self.plant_rig = plant_rig(rig, scenario.plant)
        self.params = plant_parameters(self.plant_rig)
        self.drive_params = plant_parameters(rig)  # the drive knows its motor by the nameplate
        self.control_params = control_parameters(rig, scenario.control)
        self.dt = 1.0 / scenario.sample_rate
        self.n_ctrl = max(1, int(math.ceil(MIN_CONTROL_RATE / scenario.sample_rate - 1e-9)))
        self.n_samples = scenario.n_samples
        self.k = 0
        self.rng = np.random.default_rng(scenario.seed)
        self.sensor_params = sensor_parameters(scenario, self.plant_rig, self.rng)
        window = int(self.sensor_params[S_WINDOW])
        dep = scenario.plant
        self.x = np.zeros(N_X)
        self.cs = np.zeros(N_CS)
        self.ptr = np.zeros(4, dtype=np.int64)
        self.energy = np.zeros(len(ENERGY_TERMS))
        self.ring = np.zeros((2, window + 1))
        self.ring_pos = 0
        self.encoder_state = np.zeros(N_ENC)
        speed = scenario.speed_command
        self._speed = (np.asarray(speed.times, float), np.asarray(speed.values, float).reshape(-1))
        fr = scenario.friction
        self._friction = (
            np.asarray(fr.times, float),
            # the contaminant's own D where the plant departs ([plant] residual_ratio_factor)
            np.ascontiguousarray(
                np.clip(
                    np.asarray(fr.values, float).reshape(-1, 2) * [1.0, dep.residual_ratio_factor], 0.0, [np.inf, 1.0]
                )
            ),
        )
        lc, lt = scenario.load_programmes()
        self._load_coeff = (lc.times.astype(float), lc.values.astype(float))
        self._load_torque = (lt.times.astype(float), lt.values.astype(float))
        self._initialise()
        self.energy_start = self._stored_energy()

    # --- set-up -----------------------------------------------------------------------------

    def _initialise(self) -> None:
        sc = self.scenario
        psi = self.control_params[CP_PSI_REF]
        if sc.initial in ("rest", "settle") and sc.control.mode == "foc":
            # magnetised at standstill: rotor flux on the alpha axis, as an inverter leaves it
            self.x[plant.PSI_A] = psi
            self.x[plant.I_A] = psi / self.params[P_LM]
            self.cs[CS_THETA] = 0.0
        self._fill_ring()
        self.settle_remaining = 0
        if sc.initial == "settle" and sc.settle_time > 0 and not self._settle_now:
            self.settle_remaining = int(round(sc.settle_time / self.dt))
            self._settle_total = self.settle_remaining
        elif sc.initial == "settle" and sc.settle_time > 0:
            n = int(round(sc.settle_time / self.dt))
            scratch = np.empty((n, len(COLUMNS)))
            noise = np.zeros((n, N_NOISE))
            self.ring_pos = _advance(
                n, 0, -n * self.dt, self.dt, self.n_ctrl, self.x, self.cs, self.ptr, self.energy, self.ring,
                self.ring_pos, *self._speed, *self._friction, *self._load_coeff, *self._load_torque,
                -math.inf, math.inf, math.nan, self.slip_state, self.slip_params, noise, self.sensor_params,
                self.params, self.control_params, self.drive_params, self.encoder_state, scratch,
            )  # fmt: skip
            self.ptr[:] = 0
        self.energy[:] = 0.0

    def settle_step(
        self, n: int, torque_limit: float = math.inf, creepage_setpoint: float | None = None
    ) -> dict[str, np.ndarray]:
        """Advance n samples of the settle phase (times before 0, the commands of t = 0)."""
        setpoint = self._setpoint(creepage_setpoint)
        n = min(int(n), self.settle_remaining)
        out = np.empty((max(n, 0), len(COLUMNS)))
        if n <= 0:
            return self._columns(out)
        k0 = self._settle_total - self.settle_remaining
        noise = self.rng.standard_normal((n, N_NOISE))
        self.ring_pos = _advance(
            n, k0, -self._settle_total * self.dt, self.dt, self.n_ctrl, self.x, self.cs, self.ptr, self.energy,
            self.ring, self.ring_pos, *self._speed, *self._friction, *self._load_coeff, *self._load_torque,
            -math.inf, self._ceiling(torque_limit, setpoint), setpoint, self.slip_state, self.slip_params, noise,
            self.sensor_params, self.params, self.control_params, self.drive_params,
            self.encoder_state, out,
        )  # fmt: skip
        self.settle_remaining -= n
        if self.settle_remaining == 0:
            self.ptr[:] = 0
            self.energy[:] = 0.0
            self.energy_start = self._stored_energy()
        return self._columns(out)

    def _fill_ring(self) -> None:
        ppr = self.sensor_params[S_PPR]
        ppr_roller = ppr * (1.0 - self.sensor_params[S_PULSE_LOSS])
        lags = np.arange(self.ring.shape[1])[::-1] * self.dt  # oldest first, newest at index -1
        for row, (idx, w, counted) in enumerate(
            ((X_THETA_W, self.x[plant.W_M] / self.params[P_GEAR], ppr), (X_THETA_R, self.x[plant.W_R], ppr_roller))
        ):
            self.ring[row] = np.floor((self.x[idx] - w * lags) * counted / (2 * math.pi))
        self.ring_pos = self.ring.shape[1] - 1

    def _stored_energy(self) -> tuple[float, float]:
        kinetic, magnetic = plant.stored_energy(self.x[:N_STATES], self.params)
        sp = self.sensor_params
        if sp[S_TORSION_K] > 0.0:
            # the motor side and the wheels apart, and the axle's twist
            x = self.x
            kinetic = 0.5 * (
                sp[S_J_MOTOR] * x[plant.W_M] ** 2
                + sp[S_J_WHEEL] * x[X_W_WHEEL] ** 2
                + self.params[P_J_R] * x[plant.W_R] ** 2
                + sp[S_TORSION_K] * x[X_TWIST] ** 2
            )
        return kinetic, magnetic

    # --- stepping -----------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Time of the next sample [s]."""
        return self.k * self.dt

    @property
    def done(self) -> bool:
        return self.k >= self.n_samples

    @property
    def remaining(self) -> int:
        return self.n_samples - self.k

    def _setpoint(self, creepage_setpoint: float | None) -> float:
        if creepage_setpoint is None:
            return math.nan
        if not 0.0 < creepage_setpoint <= 1.0:
            raise ValueError(f"creepage_setpoint must be in (0, 1], got {creepage_setpoint}")
        return float(creepage_setpoint)

    def _ceiling(self, torque_limit: float, setpoint: float) -> float:
        if math.isnan(torque_limit):
            raise ValueError("torque_limit is NaN; pass math.inf for no limit")
        if torque_limit < 0:
            raise ValueError(f"torque_limit must not be negative, got {torque_limit}")
        if setpoint == setpoint:  # the loop works within the drive's own limit
            return min(float(torque_limit), self.scenario.rig.motor.torque_limit)
        return float(torque_limit)

    def step(
        self, n: int = 1, torque_limit: float = math.inf, creepage_setpoint: float | None = None
    ) -> dict[str, np.ndarray]:
        """Advance ``n`` samples (fewer at the end of the programme); return them as columns.

        torque_limit : limit of |T_e*| [N m] applied by the drive over these samples (the
            re-adhesion controller's output, or the ceiling of the slip loop); ``inf`` for none.
            NaN is refused.
        creepage_setpoint : the set point [-] of the drive's slip loop (adhesion.slip), which
            then runs every sample within torque_limit; None for no loop. The column
            torque_limit records the limit the drive applied.
        """
        setpoint = self._setpoint(creepage_setpoint)
        ceiling = self._ceiling(torque_limit, setpoint)
        n = min(int(n), self.remaining)
        out = np.empty((max(n, 0), len(COLUMNS)))
        if n <= 0:
            return self._columns(out)
        noise = self.rng.standard_normal((n, N_NOISE))
        self.ring_pos = _advance(
            n, self.k, 0.0, self.dt, self.n_ctrl, self.x, self.cs, self.ptr, self.energy, self.ring, self.ring_pos,
            *self._speed, *self._friction, *self._load_coeff, *self._load_torque, self.scenario.contact_time,
            ceiling, setpoint, self.slip_state, self.slip_params, noise, self.sensor_params, self.params,
            self.control_params, self.drive_params, self.encoder_state, out,
        )  # fmt: skip
        self.k += n
        return self._columns(out)

    def _columns(self, out: np.ndarray) -> dict[str, np.ndarray]:
        cols = {name: out[:, i] for i, name in enumerate(COLUMNS)}
        for name in INTEGER_COLUMNS:
            cols[name] = cols[name].astype(np.int64)
        for name in self.scenario.sensors.unmeasured:
            if name in INTEGER_COLUMNS:
                continue  # an integer column cannot hold NaN: left out below
            cols[name] = np.full(out.shape[0], np.nan)
        for name in self.scenario.sensors.unmeasured:
            if name in INTEGER_COLUMNS:
                cols.pop(name)
        if self.scenario.control.mode == "vhz":
            cols["t_e_command"] = np.full(out.shape[0], np.nan)
        return cols

    def run(self, progress: Callable[[int, int], None] | None = None, chunk: float = 0.25) -> Recording:
        """Simulate the rest of the programme and return it as a :class:`Recording`.

        progress : called as progress(samples_done, samples_total) after each chunk.
        chunk : simulated seconds per chunk.
        """
        n_chunk = max(1, int(round(chunk / self.dt)))
        parts = []
        total = self.n_samples
        while not self.done:
            parts.append(self.step(n_chunk))
            if progress is not None:
                progress(self.k, total)
        columns = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
        return Recording(columns, metadata=self.metadata())

    def metadata(self) -> dict[str, str]:
        sc = self.scenario
        resistance = np.asarray(sc.load_resistance.values, float).tolist()
        return {
            "scenario": sc.name,
            "rig": sc.rig.name,
            "sample_rate": repr(sc.sample_rate),
            "seed": str(sc.seed),
            "source": "adhesion simulator",
            **({"plant_departure": sc.plant.describe()} if sc.plant.any else {}),
            # the test's set-up, as its experimenter knows it: the generator's load resistance
            # (where it is the only load and held through the run)
            **(
                {"load_resistance": repr(float(resistance[0]))}
                if len(set(resistance)) == 1 and not any(np.asarray(sc.grade.values, float))
                else {}
            ),
        }

    def energy_balance(self) -> dict[str, float]:
        """Energies since t = 0 [J]: the flows integrated with the plant, and the stored changes.

        electrical_input = stator_copper + rotor_copper + kinetic + magnetic + generator + slip
        + axle_damping (a compliant wheelset's; 0 for a rigid one).
        """
        kinetic, magnetic = self._stored_energy()
        out = dict(zip(ENERGY_TERMS, map(float, self.energy), strict=True))
        out["kinetic"] = kinetic - self.energy_start[0]
        out["magnetic"] = magnetic - self.energy_start[1]
        return out


def simulate(scenario: Scenario, progress: Callable[[int, int], None] | None = None) -> Recording:
    """Run a whole scenario; the recording holds docs/recording.md's samples and the truth."""
    return Simulator(scenario).run(progress=progress)


def gross_slip_mask(rec: Recording, rig) -> np.ndarray:
    """True where the contact works beyond the peak of its creep curve (the falling side)."""
    p = plant_parameters(rig)
    g = np.abs(rec["true_creepage"])
    v = np.maximum(np.abs(rec["true_speed"]), plant.SPEED_FLOOR)
    mu0, d = rec["true_mu0"], rec["true_residual_ratio"]
    args = (p[P_FN], p[P_STIFF], p[P_KA], p[P_KS], p[P_B])
    f0 = polach_creep_force(g, v, mu0, d, *args)
    f1 = polach_creep_force(g * 1.001 + 1e-9, v, mu0, d, *args)
    return (f1 < f0) & (g > 1e-4)


def summarise(rec: Recording, scenario: Scenario) -> Summary:
    t = rec["t"]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    slip = gross_slip_mask(rec, scenario.rig)
    return Summary(
        scenario=scenario.name,
        duration=float(t[-1] - t[0]) if t.size else 0.0,
        peak_creepage=float(np.max(np.abs(rec["true_creepage"]))),
        time_in_gross_slip=float(slip.sum() * dt),
        final_motor_speed=float(rec["true_omega_motor"][-1]),
        final_wheel_speed=float(rec["true_omega_wheel"][-1]),
        final_roller_speed=float(rec["true_omega_roller"][-1]),
        peak_creep_force=float(np.max(np.abs(rec["true_creep_force"]))),
    )
