"""Figures in the manner of the thesis. Each function returns a matplotlib Figure; the caller
saves it. matplotlib is imported only here, and only when a figure is asked for."""

from __future__ import annotations

import numpy as np

from adhesion.contact import CreepModel
from adhesion.recording import Recording


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo") and not _has_display():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _has_display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def simulation_figure(rec: Recording, rig, title: str = ""):
    """Speeds, torques, creepage and friction of a run (thesis Figures 4-5 and 4-10)."""
    plt = _plt()
    t = rec["t"]
    g = rig.geometry
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    ax[0].plot(t, g.wheel_radius * rec["true_omega_wheel"], label="wheel surface")
    ax[0].plot(t, g.roller_radius * rec["true_omega_roller"], label="roller surface")
    if "speed_command" in rec:
        ax[0].plot(t, g.wheel_radius * rec["speed_command"] / g.gear_ratio, "k:", lw=0.8, label="command")
    ax[0].set_ylabel("speed [m/s]")
    ax[0].legend(loc="lower right")
    ax[0].set_title("(a) speeds")
    creep_torque = g.contacts * g.wheel_radius * rec["true_creep_force"] / g.gear_ratio
    ax[1].plot(t, rec["true_t_e"], lw=0.8, label="electric torque $T_e$")
    ax[1].plot(t, creep_torque, lw=0.8, label=r"creep force torque $T_\gamma$ at the motor")
    ax[1].set_ylabel("torque [N m]")
    ax[1].legend(loc="upper right")
    ax[1].set_title("(b) torques")
    ax[2].plot(t, 100 * rec["true_creepage"], lw=0.8)
    ax[2].set_ylabel("creepage [%]")
    ax[2].set_title("(c) creepage")
    ax[3].plot(t, rec["true_mu0"], "k--", lw=1, label=r"$\mu_0$ of the condition")
    ax[3].plot(t, rec["true_mu"], lw=0.8, label=r"$\mu$ at the slip velocity")
    ax[3].plot(t, rec["true_creep_force"] / rig.mass.normal_force, lw=0.8, label="traction coefficient $F/F_N$")
    ax[3].set_ylabel("coefficient [-]")
    ax[3].set_xlabel("time [s]")
    ax[3].legend(loc="upper right")
    ax[3].set_title("(d) friction")
    if title:
        fig.suptitle(title)
    return fig


def creep_curves_figure(
    rig, normal_force: float = 2000.0, speed: float = 10.0, conditions=("dry", "wet", "low", "very_low")
):
    """Polach creep curves with their optima marked (thesis Figure 2-4: F_N = 2 kN, V = 10 m/s)."""
    plt = _plt()
    model = CreepModel(rig, normal_force=normal_force)
    gamma = np.linspace(0.0, 0.2, 801)
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    for name in conditions:
        c = rig.condition(name)
        f = model.force(gamma, speed, c.mu0, c.residual_ratio)
        (line,) = ax.plot(100 * gamma, f / 1000.0, label=f"{name} ($\\mu_0$ = {c.mu0:g}, D = {c.residual_ratio:g})")
        g_opt, f_opt = model.optimum(speed, c.mu0, c.residual_ratio)
        ax.plot(100 * g_opt, f_opt / 1000.0, "o", color=line.get_color())
        ax.annotate(f"{100 * g_opt:.2f} %", (100 * g_opt, f_opt / 1000.0), textcoords="offset points", xytext=(4, 6))
    ax.set_xlabel("creepage [%]")
    ax.set_ylabel("creep force [kN]")
    ax.set_title(f"Polach creep curves, $F_N$ = {normal_force / 1000:g} kN, V = {speed:g} m/s; optima marked")
    ax.legend()
    ax.grid(alpha=0.3)
    return fig
