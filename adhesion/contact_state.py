"""What one axle's contact can be said to be, from its wheel's speed, the ground's speed with its
sigma, and the force at the rim: the formulas a vehicle's axle (adhesion.vehicle_adhesion) and
the rig without its roller encoder (adhesion.estimators.roller_speed) share.

- **creepage** from the two speeds, its sigma from the ground speed's;
- **adhesion used**, mu_used = F / N, with a sigma from the force's terms and the load's;
- **mu0**, as the data allow (docs/estimation.md, "What the signals tell"): while the wheel adheres
  the contact carries at least mu_used and says no more (a lower bound; mu0 ``unknown``); once
  it slips (creepage beyond ``slip_creepage`` and three sigma) the friction is saturated, the
  force gives mu(w) at the slip velocity w, and mu0 = mu(w) / ((1 - D) e^(-B w) + D) over the
  admissible D and B: an interval, narrow at the onset of a slip (w small), wide in gross slip.

The condition follows the mu0 interval (adhesion.detect): the band or range of bands it lies in.
**Low adhesion**, what traction and braking meet,
is told apart: a wheel that slips and finds friction mu(w) (2 sigma) below a wet rail's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adhesion.contact import polach_creep_force
from adhesion.detect import ConditionClassifier, ConditionSettings
from adhesion.params import Creep
from adhesion.tables import check_fields, spec

CONTACT_OUTPUTS = ("creepage", "creepage_std", "mu_used", "mu_used_std", "slipping", "mu_slip_low", "mu_slip_high",
                   "low_adhesion", "mu0", "mu0_low", "mu0_high", "condition", "creep_force")  # fmt: skip


@dataclass(frozen=True)
class SlipFrictionSettings:
    """When a wheel slips, and what a slipping wheel's friction leaves open."""

    slip_creepage: float = spec(0.01, unit="-", gt=0.0)  # |creepage| beyond which a wheel slips (or slides) ...
    slip_velocity: float = spec(0.1, unit="m/s", gt=0.0)  # ... with a slip velocity beyond this (not at a crawl)
    residual_ratio_low: float = spec(0.05, unit="-", gt=0.0, le=1.0)  # the admissible D ...
    residual_ratio_high: float = spec(0.7, unit="-", gt=0.0, le=1.0)  # ... of a contaminant
    force_relative_std: float = spec(0.05, unit="-", ge=0.0)  # of the drive's torque and the axle's inertia terms
    load_relative_std: float = spec(0.03, unit="-", ge=0.0)  # of the axle's load
    friction_decay_factor: float = spec(2.0, unit="-", ge=1.0)  # B of a contaminant within x/ this of the file's

    def __post_init__(self):
        check_fields(self, "slip_friction")


def classify_interval(low: np.ndarray, high: np.ndarray, c: ConditionSettings) -> np.ndarray:
    """The condition word of each interval [low, high] of mu0 (high NaN or inf: no upper bound)."""
    low = np.atleast_1d(np.asarray(low, float))
    high = np.broadcast_to(np.asarray(high, float), low.shape)
    return ConditionClassifier(c).judge(low, high)[0]


def contact_state(wheel_speed, ground_speed, ground_speed_std, force, force_scale, load, contacts: int,
                  stiffness: float, creep: Creep, settings=None, conditions: ConditionSettings | None = None,
                  ) -> dict[str, np.ndarray]:  # fmt: skip
    """CONTACT_OUTPUTS of one axle over n rows (numpy arrays or scalars broadcast to them).

    wheel_speed, ground_speed, ground_speed_std [m/s]: the wheel's rim, the rail's (or roller's)
    surface; force [N]: at the rim, all the axle's contacts together; force_scale [N]: the size
    of the terms that make it (the drive's torque and the inertia's, each taken positive);
    load [N]: the axle's, on ``contacts`` contacts; stiffness: Polach's contact stiffness
    parameter at a contact's load (plant.P_STIFF scaled to it). settings: SlipFrictionSettings
    or any object with its fields.
    """
    settings = settings or SlipFrictionSettings()
    conditions = conditions or ConditionSettings()
    w, v, v_std = (np.asarray(a, float) for a in (wheel_speed, ground_speed, ground_speed_std))
    force, scale, load = (np.asarray(a, float) for a in (force, force_scale, load))
    d_lo, d_hi = settings.residual_ratio_low, settings.residual_ratio_high
    mean = np.maximum(0.5 * np.abs(w + v), 0.01)
    gamma = (w - v) / mean
    gamma_std = np.abs(4.0 * w / np.maximum((w + v) ** 2, 1e-4)) * v_std
    mu_used = force / load
    mu_std = np.hypot(settings.force_relative_std * scale / load, settings.load_relative_std * mu_used)
    # a slip drives the force it carries: a creepage against the force's sign is the ground
    # speed's estimate off, not a slip
    slipping = (
        (np.abs(gamma) > settings.slip_creepage)
        & (np.abs(gamma) > 3.0 * gamma_std)
        & (np.abs(w - v) > settings.slip_velocity)
        & (gamma * force > 0.0)
    )
    # friction at the slip: the force over the load, over the curve's shape there (near 1 past the peak)
    n_contact = load / contacts
    mu_abs = np.maximum(np.abs(mu_used), 1e-4)
    # the shape is the curve's at mu(w), which is mu_used / shape: a fixed point, a few rounds
    shape = np.ones_like(mu_abs)
    for _ in range(4):
        mu_w = mu_abs / shape
        shape = np.abs(polach_creep_force(gamma, mean, mu_w, 1.0, n_contact, stiffness, creep.k_a, creep.k_s, 0.0)) / (
            mu_w * n_contact
        )
        shape = np.clip(shape, 0.5, 1.0)
    # mu(w) / mu0 = (1 - D) e^(-B w) + D: largest with the least decay (B / factor, D high),
    # smallest with the most (B factor, D low)
    w_slip = np.abs(gamma) * mean
    factor = settings.friction_decay_factor
    g_max = (1 - d_hi) * np.exp(-creep.friction_decay / factor * w_slip) + d_hi
    g_min = (1 - d_lo) * np.exp(-creep.friction_decay * factor * w_slip) + d_lo
    mu_w_lo = np.maximum(mu_abs - 2 * mu_std, 0.0) / shape
    mu_w_hi = (mu_abs + 2 * mu_std) / shape
    mu0_low = np.where(slipping, mu_w_lo / g_max, np.maximum(mu_abs - 2 * mu_std, 0.0))
    mu0_high = np.where(slipping, mu_w_hi / g_min, np.nan)
    mu0 = np.where(slipping, np.sqrt(mu0_low * mu0_high), np.nan)  # the interval's geometric middle
    return {
        "creepage": gamma,
        "creepage_std": gamma_std,
        "mu_used": mu_used,
        "mu_used_std": mu_std,
        "slipping": slipping,
        "mu_slip_low": np.where(slipping, mu_w_lo, np.nan),
        "mu_slip_high": np.where(slipping, mu_w_hi, np.nan),
        # the friction the slipping wheel found is below a wet rail's, however mu0 splits it
        "low_adhesion": slipping & (mu_w_hi < conditions.wet_above),
        "mu0": mu0,
        "mu0_low": mu0_low,
        "mu0_high": mu0_high,
        "condition": classify_interval(mu0_low, mu0_high, conditions),
        "creep_force": force / contacts,
    }
