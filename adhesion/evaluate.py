"""Scoring estimators against the simulator's truth, and the thesis's tables and figures.

"Excited" follows the issue's definition: |true creepage| above 0.5 % for at least 0.2 s,
leaving out the 0.5 s after each friction step. Response time after a friction step: from
the step until the estimate is within 0.02 of the truth and stays so for 0.1 s; measured
also from the first excited instant after the step, since a contact that is not excited
cannot show its friction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from adhesion.recording import Recording
from adhesion.scenario import Scenario

EXCITED_CREEPAGE = 0.005
EXCITED_DURATION = 0.2  # s
AFTER_STEP = 0.5  # s
SETTLED_ERROR = 0.02
SETTLED_HOLD = 0.1  # s


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the runs of True in mask, stop exclusive."""
    d = np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def runs_at_least(mask: np.ndarray, n: int) -> np.ndarray:
    """True where mask is True in a run of at least n samples."""
    out = np.zeros_like(mask, dtype=bool)
    if n <= 1:
        return mask.copy()
    for a, b in runs_of(mask):
        if b - a >= n:
            out[a:b] = True
    return out


def excited_mask(rec: Recording, scenario: Scenario) -> np.ndarray:
    t = np.asarray(rec["t"], float)
    rate = rec.rate
    mask = runs_at_least(np.abs(rec["true_creepage"]) > EXCITED_CREEPAGE, int(round(EXCITED_DURATION * rate)))
    for ts in scenario.friction.times[1:]:
        mask &= ~((t >= ts) & (t < ts + AFTER_STEP))
    return mask


@dataclass
class StepResponse:
    step_time: float  # s
    mu0_before: float
    mu0_after: float
    response: float  # s from the step (inf: never settled in the segment)
    response_from_excitation: float  # s from the first excited instant after the step (nan: never excited)


@dataclass
class Score:
    label: str
    rms_excited: float  # mu0 error while excited (nan: never excited)
    excited_fraction: float
    known_fraction: float  # share of estimates with a definite condition
    rms_known: float  # mu0 error where the condition is definite
    creepage_rms: float
    creep_force_rms: float  # N
    t_e_rms: float  # N m
    steps: list[StepResponse] = field(default_factory=list)
    median_mu0_known: float = math.nan


def _rms(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def step_responses(rec: Recording, est: Recording, scenario: Scenario) -> list[StepResponse]:
    t = np.asarray(rec["t"], float)
    err = np.abs(np.asarray(est["mu0"], float) - rec["true_mu0"])
    rate = rec.rate
    hold = max(1, int(round(SETTLED_HOLD * rate)))
    exc = np.abs(rec["true_creepage"]) > EXCITED_CREEPAGE
    times = list(scenario.friction.times[1:])
    out = []
    for i, ts in enumerate(times):
        end = times[i + 1] if i + 1 < len(times) else t[-1]
        seg = (t >= ts) & (t < end)
        idx = np.flatnonzero(seg)
        ok = runs_at_least(err[idx] <= SETTLED_ERROR, hold) if idx.size else np.zeros(0, bool)
        first_ok = idx[np.argmax(ok)] if ok.any() else None
        e_idx = idx[exc[idx]]
        t_exc = t[e_idx[0]] if e_idx.size else math.nan
        response = t[first_ok] - ts if first_ok is not None else math.inf
        if first_ok is not None and np.isfinite(t_exc):
            from_exc = max(0.0, t[first_ok] - t_exc)
        else:
            from_exc = math.nan if not np.isfinite(t_exc) else math.inf
        before = float(scenario.friction.at(ts - 1e-9)[0])
        after = float(scenario.friction.at(ts)[0])
        out.append(StepResponse(float(ts), before, after, float(response), float(from_exc)))
    return out


def score(rec: Recording, est: Recording, scenario: Scenario, label: str = "") -> Score:
    """Errors of an estimate recording against the truth of its simulated recording."""
    if len(est) != len(rec):
        raise ValueError("score: estimates must not be decimated (one row per sample)")
    exc = excited_mask(rec, scenario)
    err = np.asarray(est["mu0"], float) - rec["true_mu0"]
    known = (
        np.asarray(est["certainty"]) == "definite" if "certainty" in est else np.asarray(est["condition"]) != "unknown"
    )
    t = np.asarray(rec["t"], float)
    after_start = t > 0.5
    return Score(
        label=label,
        rms_excited=_rms(err[exc]) if exc.any() else math.nan,
        excited_fraction=float(exc.mean()),
        known_fraction=float(known.mean()),
        rms_known=_rms(err[known]) if known.any() else math.nan,
        creepage_rms=_rms((est["creepage"] - rec["true_creepage"])[after_start]),
        creep_force_rms=_rms((est["creep_force"] - rec["true_creep_force"])[after_start]),
        t_e_rms=_rms((est["t_e"] - rec["true_t_e"])[after_start]),
        steps=step_responses(rec, est, scenario),
        median_mu0_known=float(np.median(est["mu0"][known])) if known.any() else math.nan,
    )


def rms_between(est_a: Recording, est_b: Recording, start: float = 0.5) -> float:
    """RMS difference of mu0 of two estimators on one recording (thesis Tables 5-2, 5-3)."""
    t = np.asarray(est_a["t"], float)
    m = t > start
    return _rms((np.asarray(est_a["mu0"], float) - np.asarray(est_b["mu0"], float))[m])


def markdown_table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else f"{v:.4f}" if abs(v) < 10 else f"{v:.2f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def estimates_figure(rec: Recording, estimates: dict[str, Recording], title: str = "", start: float = 0.5):
    """Electric torque, creepage, creep force and mu0: truth and each estimator, with errors
    (thesis Figures 4-11..4-14 and 5-1..5-3). Like the thesis's figures they start at 0.5 s,
    after the filters' start-up; mu0 is drawn faint where the condition is unknown."""
    from adhesion.plotting import _plt

    plt = _plt()
    t_all = np.asarray(rec["t"], float)
    first = int(np.searchsorted(t_all, start))
    rec = rec.slice(first, len(t_all))
    estimates = {k: v.slice(first, len(v)) for k, v in estimates.items()}
    t = np.asarray(rec["t"], float)
    step = max(1, len(t) // 4000)
    fig, ax = plt.subplots(4, 2, figsize=(12, 11), sharex=True, constrained_layout=True)
    panels = (
        ("t_e", "true_t_e", "electric torque [N m]", 1.0),
        ("creepage", "true_creepage", "creepage [%]", 100.0),
        ("creep_force", "true_creep_force", "creep force [N]", 1.0),
        ("mu0", "true_mu0", "mu0 [-]", 1.0),
    )
    for row, (col, truth, label, scale) in enumerate(panels):
        ax[row, 0].plot(t[::step], scale * rec[truth][::step], "k", lw=1.2, label="truth")
        for name, est in estimates.items():
            y = scale * np.asarray(est[col], float)
            if col == "mu0" and "condition" in est:
                (line,) = ax[row, 0].plot(t[::step], y[::step], lw=0.6, alpha=0.3)
                known = np.where(np.asarray(est["condition"]) != "unknown", y, np.nan)
                ax[row, 0].plot(t[::step], known[::step], lw=1.0, color=line.get_color(), label=name)
            else:
                ax[row, 0].plot(t[::step], y[::step], lw=0.8, label=name)
            ax[row, 1].plot(t[::step], (y - scale * rec[truth])[::step], lw=0.8, label=name)
        ax[row, 0].set_ylabel(label)
        ax[row, 1].set_ylabel("error")
        ax[row, 0].grid(alpha=0.3)
        ax[row, 1].grid(alpha=0.3)
    ax[3, 0].set_ylim(0, max(0.7, float(np.nanmax(rec["true_mu0"])) * 1.3))
    ax[0, 0].legend(loc="upper right", fontsize=8)
    ax[3, 0].set_xlabel("time [s]")
    ax[3, 1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig
