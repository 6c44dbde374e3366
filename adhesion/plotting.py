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


def vehicle_figure(rec: Recording, est: Recording | None = None, stretches=(), title: str = ""):
    """A vehicle run: the car's speed (and its estimate with 2 sigma), each axle's wheel speed,
    creepage and friction, and the line as a strip with its contaminated stretches (the truth
    from the recording's conditions where it has them; the stretches found drawn over)."""
    plt = _plt()
    t = rec["t"]
    fig, ax = plt.subplots(
        4, 1, figsize=(10, 11), sharex=False, constrained_layout=True, gridspec_kw={"height_ratios": [3, 2, 2, 1.2]}
    )
    truth = "true_speed" in rec
    if truth:
        ax[0].plot(t, rec["true_speed"], "k", lw=1.2, label="car (truth)")
    for k in range(1, 5):
        name = f"axle{k}_omega_motor"
        if name in rec:
            ax[0].plot(t, rec[name] * _rim_per_motor(rec), lw=0.6, alpha=0.7, label=f"wheel {k}")
    if est is not None:
        te = est["t"]
        ax[0].plot(te, est["speed"], "C3--", lw=1.0, label="car (estimate)")
        ax[0].fill_between(
            te,
            est["speed"] - 2 * est["speed_std"],
            est["speed"] + 2 * est["speed_std"],
            color="C3",
            alpha=0.25,
            label="2 sigma",
        )
        if "all_axles_slip" in est:
            slip = np.asarray(est["all_axles_slip"], bool)
            if slip.any():
                ax[0].fill_between(
                    te,
                    0,
                    1,
                    where=slip,
                    transform=ax[0].get_xaxis_transform(),
                    color="C1",
                    alpha=0.15,
                    label="all axles slip (detected)",
                )
    ax[0].set_ylabel("speed [m/s]")
    speeds = rec["true_speed"] if truth else est["speed"] if est is not None else None
    ax[0].set_ylim(0, max(5.0, 1.3 * float(np.nanmax(speeds))) if speeds is not None else 5.0)
    ax[0].legend(loc="upper right", ncol=3, fontsize=8)
    ax[0].set_title("(a) the car and its wheels")
    for k in range(1, 5):
        if f"axle{k}_true_creepage" in rec:
            ax[1].plot(t, 100 * rec[f"axle{k}_true_creepage"], lw=0.7, label=f"axle {k}")
    ax[1].set_ylabel("creepage [%]")
    ax[1].set_ylim(-100, 100)
    ax[1].legend(loc="upper right", ncol=4, fontsize=8)
    ax[1].set_title("(b) creepage (truth)")
    for k in range(1, 5):
        if f"axle{k}_true_mu0" in rec:
            ax[2].plot(t, rec[f"axle{k}_true_mu0"], lw=0.8, label=f"mu0 axle {k}")
        if est is not None and f"axle{k}_mu_used" in est:
            ax[2].plot(
                est["t"], np.abs(est[f"axle{k}_mu_used"]), ":", lw=0.8, color=f"C{k - 1}", label=f"adhesion used {k}"
            )
    ax[2].set_ylabel("coefficient [-]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="upper right", ncol=4, fontsize=8)
    ax[2].set_title("(c) friction of each axle's contact, and the adhesion it used")
    _line_strip(ax[3], rec, est, stretches)
    if title:
        fig.suptitle(title)
    return fig


def _rim_per_motor(rec: Recording) -> float:
    """Wheel rim speed per motor speed [m/rad], from the truth where the recording has it."""
    if "true_speed" in rec and "axle4_true_omega_motor" in rec:
        w = np.asarray(rec["axle4_true_omega_motor"], float)
        ok = w > 1.0
        if ok.any():
            return float(np.median(np.asarray(rec["true_speed"], float)[ok] / w[ok]))
    return float("nan")


def _line_strip(ax, rec: Recording, est, stretches) -> None:
    """The line as a strip in km: the leading axle's true condition where the recording has it,
    the stretches found as bars with their friction."""
    if "true_position" in rec and "axle1_true_mu0" in rec:
        km = np.asarray(rec["true_position"], float) / 1000.0
        ax.scatter(km[::200], np.full(km[::200].shape, 1.0), c=rec["axle1_true_mu0"][::200], cmap="RdYlGn",
                   vmin=0.0, vmax=0.4, s=12, marker="s", label="the rail the leading axle met (mu0)")  # fmt: skip
    for i, s in enumerate(stretches):
        ax.barh(
            0.0,
            s.end_km - s.start_km,
            left=s.start_km,
            height=0.6,
            color="C3",
            alpha=0.7,
            label="low adhesion found" if i == 0 else None,
        )
        ax.annotate(f"{s.mu:.3f}", (0.5 * (s.start_km + s.end_km), 0.35), ha="center", fontsize=8)
    ax.set_yticks([0.0, 1.0], ["found", "truth"])
    ax.set_ylim(-0.6, 1.6)
    ax.set_xlabel("position along the line [km]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("(d) the line: contaminated stretches")
