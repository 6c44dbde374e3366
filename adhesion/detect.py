"""Contact condition from the estimated mu0, with hysteresis, and low-adhesion alarms.

The condition is ``unknown`` while the uncertainty of mu0 is large: with little creepage the
creep curve is nearly linear and does not depend on mu0 (the thesis's case 0), and mu0_std
says so; unless the whole interval mu0 e^(+-2 sigma / mu0) lies in one band, or within low
adhesion (low or very low: either way an alarm), which is known however wide it is.
Otherwise the estimate is compared with thresholds (defaults: the geometric means of
neighbouring conditions of thesis Table 2-1), with a band of hysteresis so the word does not
flicker at a boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.tables import FieldError, check_fields, spec

CONDITIONS = ("dry", "wet", "low", "very_low", "unknown")
DRY, WET, LOW, VERY_LOW, UNKNOWN = range(5)


@dataclass(frozen=True)
class ConditionSettings:
    dry_above: float = spec(0.41, unit="-", gt=0.0)  # mu0 above: dry (between wet 0.30 and dry 0.55)
    wet_above: float = spec(0.134, unit="-", gt=0.0)  # mu0 above: wet (between low 0.06 and wet 0.30)
    low_above: float = spec(0.042, unit="-", gt=0.0)  # mu0 above: low (between very low 0.03 and low 0.06)
    hysteresis: float = spec(0.1, unit="-", ge=0.0, lt=0.5)  # relative band around each threshold
    unknown_std: float = spec(0.05, unit="-", gt=0.0)  # mu0_std above: unknown
    known_std: float = spec(0.035, unit="-", gt=0.0)  # mu0_std below: known again
    unknown_relative: float = spec(0.25, unit="-", gt=0.0)  # mu0_std / mu0 above: unknown (low friction: tight)
    known_relative: float = spec(0.18, unit="-", gt=0.0)  # mu0_std / mu0 below: known again
    low_adhesion: tuple[str, ...] = spec(("low", "very_low"), choices=CONDITIONS[:4])  # conditions that alarm

    def __post_init__(self):
        check_fields(self, "condition")
        if not self.dry_above > self.wet_above > self.low_above:
            raise FieldError("dry_above", "need dry_above > wet_above > low_above", "condition")
        if not self.known_std <= self.unknown_std:
            raise FieldError("known_std", "need known_std <= unknown_std", "condition")
        if not self.known_relative <= self.unknown_relative:
            raise FieldError("known_relative", "need known_relative <= unknown_relative", "condition")


@njit(cache=True)
def _level(mu0, thresholds):
    if mu0 > thresholds[0]:
        return DRY
    if mu0 > thresholds[1]:
        return WET
    if mu0 > thresholds[2]:
        return LOW
    return VERY_LOW


@njit(cache=True)
def classify_codes(mu0, mu0_std, thresholds, hysteresis, limits, start):
    """Condition codes for a sequence of estimates; ``start`` is the code before the first.

    limits = (unknown_std, known_std, unknown_relative, known_relative)."""
    out = np.empty(mu0.shape[0], dtype=np.int64)
    state = start
    unknown_std, known_std, unknown_rel, known_rel = limits[0], limits[1], limits[2], limits[3]
    for k in range(mu0.shape[0]):
        m = mu0[k]
        s = mu0_std[k]
        if not (np.isfinite(m) and np.isfinite(s)) or m <= 0.0:
            state = UNKNOWN
            out[k] = state
            continue
        # known without the precision the thresholds ask for: the whole interval m e^(+-2 s/m)
        # in one band, or within low adhesion (low or very low, either way an alarm)
        r = 2.0 * s / m
        lo = _level(m * math.exp(r), thresholds)  # level codes grow as mu0 falls
        hi = _level(m * math.exp(-r), thresholds)
        bounded = lo == hi or lo >= LOW
        if state == UNKNOWN:
            if s < known_std and s < known_rel * m:
                state = _level(m, thresholds)
            elif bounded:
                state = lo  # what the interval is sure of: low, not very low, if it spans both
        elif (s > unknown_std or s > unknown_rel * m) and not bounded:
            state = UNKNOWN
        else:
            new = _level(m, thresholds)
            if abs(new - state) > 1:
                state = new  # a jump over a whole band is no flicker
            elif new != state:
                # the threshold between adjacent levels j and j + 1 is thresholds[j]
                thr = thresholds[min(new, state)]
                if new < state and m > thr * (1.0 + hysteresis):
                    state = new
                elif new > state and m < thr * (1.0 - hysteresis):
                    state = new
        out[k] = state
    return out


class ConditionClassifier:
    """Streaming classifier: feed estimates in order, get condition words."""

    def __init__(self, settings: ConditionSettings | None = None):
        self.settings = s = settings or ConditionSettings()
        self.thresholds = np.array([s.dry_above, s.wet_above, s.low_above])
        self.state = UNKNOWN

    def codes(self, mu0, mu0_std) -> np.ndarray:
        s = self.settings
        limits = np.array([s.unknown_std, s.known_std, s.unknown_relative, s.known_relative])
        codes = classify_codes(
            np.asarray(mu0, float), np.asarray(mu0_std, float), self.thresholds, s.hysteresis, limits, self.state
        )
        if codes.size:
            self.state = int(codes[-1])
        return codes

    def words(self, mu0, mu0_std) -> np.ndarray:
        return np.array(CONDITIONS, dtype=object)[self.codes(mu0, mu0_std)]


def classify(mu0, mu0_std, settings: ConditionSettings | None = None) -> np.ndarray:
    """Condition words ('dry', 'wet', 'low', 'very_low', 'unknown') for arrays of estimates."""
    return ConditionClassifier(settings).words(mu0, mu0_std)


@dataclass(frozen=True)
class AlarmEvent:
    kind: str  # "onset" or "clearance"
    t: float  # s
    condition: str


def low_adhesion_events(t, conditions, settings: ConditionSettings | None = None) -> list[AlarmEvent]:
    """Onsets and clearances of low adhesion in a sequence of condition words."""
    low = set((settings or ConditionSettings()).low_adhesion)
    events: list[AlarmEvent] = []
    active = False
    for tk, c in zip(t, conditions, strict=True):
        is_low = c in low
        if is_low and not active:
            events.append(AlarmEvent("onset", float(tk), str(c)))
            active = True
        elif not is_low and active and c != "unknown":
            events.append(AlarmEvent("clearance", float(tk), str(c)))
            active = False
    return events
