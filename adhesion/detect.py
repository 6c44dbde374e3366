"""Contact condition from the estimated mu0, with hysteresis, and low-adhesion alarms.

The condition is ``unknown`` while the uncertainty of mu0 is large: with little creepage the
creep curve is nearly linear and does not depend on mu0 (the thesis's case 0), and mu0_std
says so; unless the whole 2-sigma interval lies in one band (definite), or
within low adhesion (low or very low: either way an alarm), which is known however wide it is
(the word "low" then, its certainty "uncertain"); in gross slip the adhesion available at the
slip may tell that bound when mu0 cannot. While the filter's innovations say the model no
longer explains the data (inconsistent), the condition is unknown.
Otherwise the estimate is compared with thresholds (defaults: the geometric means of
neighbouring conditions of thesis Table 2-1), with a band of hysteresis so the word does not
flicker at a boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.tables import FieldError, check_fields, spec

CONDITIONS = ("dry", "wet", "low", "very_low", "unknown")
DRY, WET, LOW, VERY_LOW, UNKNOWN = range(5)
# how much a condition word claims: the band itself, a bound ("low": low or very low), nothing
CERTAINTIES = ("definite", "uncertain", "unknown")
DEFINITE, UNCERTAIN, UNSURE = range(3)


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


def band_codes(mu0, settings: ConditionSettings | None = None) -> np.ndarray:
    """The band each mu0 lies in by the thresholds alone (no hysteresis, no sigma): indices of
    CONDITIONS, DRY .. VERY_LOW."""
    s = settings or ConditionSettings()
    mu0 = np.asarray(mu0, float)
    return np.select([mu0 > s.dry_above, mu0 > s.wet_above, mu0 > s.low_above], [DRY, WET, LOW], VERY_LOW)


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
def classify_codes(mu0, mu0_std, mu, mu_std, inconsistent, thresholds, hysteresis, limits, state):
    """Condition and certainty codes for a sequence of estimates.

    mu, mu_std : the friction at the operating slip velocity (the adhesion available there) and
        its standard deviation; NaN where not known.
    inconsistent : 1 where the filter's innovations say the model does not explain the data.
    limits = (unknown_std, known_std, unknown_relative, known_relative).
    state = [code, tight]: the code before the first sample and whether mu0_std was within the
        known limits (hysteresis between them); updated in place.
    Certainty: DEFINITE where mu0 is known to the thresholds' precision or its whole 2-sigma
    interval (log-normal: mu0^2 / (mu0 + 2 sigma) .. mu0 + 2 sigma) lies in one band; UNCERTAIN
    where only a bound is known: the interval lies within low adhesion (low or very low), or
    the adhesion available at the operating slip, mu + 2 sigma_mu, lies below the wet threshold
    (gross slip, where mu0 and the curve's shape are not told apart): the word is then "low",
    meaning low or very low.
    """
    n = mu0.shape[0]
    codes = np.empty(n, dtype=np.int64)
    cert = np.empty(n, dtype=np.int64)
    unknown_std, known_std, unknown_rel, known_rel = limits[0], limits[1], limits[2], limits[3]
    code = int(state[0])
    tight = state[1] != 0.0
    for k in range(n):
        m = mu0[k]
        s = mu0_std[k]
        if not (np.isfinite(m) and np.isfinite(s)) or m <= 0.0 or inconsistent[k] > 0.0:
            code = UNKNOWN
            tight = False
            codes[k] = UNKNOWN
            cert[k] = UNSURE
            continue
        if tight:
            tight = not (s > unknown_std or s > unknown_rel * m)
        else:
            tight = s < known_std and s < known_rel * m
        # the 2-sigma interval of the log-normal sigma stands for (steps.linear_half_width):
        # m e^(+-2 s_log), whose upper end is m + 2 s
        upper = m + 2.0 * s
        lo = _level(upper, thresholds)  # level codes grow as mu0 falls
        hi = _level(m * m / upper, thresholds)
        c = DEFINITE
        if tight:
            new = _level(m, thresholds)
            if code == UNKNOWN or abs(new - code) > 1:
                code = new  # a jump over a whole band is no flicker
            elif new != code:
                # the threshold between adjacent levels j and j + 1 is thresholds[j]
                thr = thresholds[min(new, code)]
                if new < code and m > thr * (1.0 + hysteresis):
                    code = new
                elif new > code and m < thr * (1.0 - hysteresis):
                    code = new
            if code >= LOW and lo != hi and lo >= LOW:
                code = LOW  # precise, but at the boundary within low adhesion: low or very low
                c = UNCERTAIN
        elif lo == hi:
            code = lo
        elif lo >= LOW:
            code = LOW
            c = UNCERTAIN
        elif np.isfinite(mu[k]) and np.isfinite(mu_std[k]) and 0.0 < mu[k] and (
                mu[k] + 2.0 * mu_std[k] <= thresholds[1]):  # fmt: skip
            code = LOW
            c = UNCERTAIN
        else:
            code = UNKNOWN
            c = UNSURE
        codes[k] = code
        cert[k] = c
    state[0] = code
    state[1] = 1.0 if tight else 0.0
    return codes, cert


class ConditionClassifier:
    """Streaming classifier: feed estimates in order, get condition words and their certainty."""

    def __init__(self, settings: ConditionSettings | None = None):
        self.settings = s = settings or ConditionSettings()
        self.thresholds = np.array([s.dry_above, s.wet_above, s.low_above])
        self.limits = np.array([s.unknown_std, s.known_std, s.unknown_relative, s.known_relative])
        self._state = np.array([float(UNKNOWN), 0.0])

    @property
    def state(self) -> int:
        """The code of the latest condition."""
        return int(self._state[0])

    def judge_codes(self, mu0, mu0_std, mu=None, mu_std=None, inconsistent=None) -> tuple[np.ndarray, np.ndarray]:
        """(condition codes, certainty codes), one per estimate (see :func:`classify_codes`)."""
        mu0 = np.asarray(mu0, float)
        nan = np.full(mu0.shape, np.nan) if mu is None or mu_std is None else None  # only where one is missing
        return classify_codes(
            mu0,
            np.asarray(mu0_std, float),
            nan if mu is None else np.asarray(mu, float),
            nan if mu_std is None else np.asarray(mu_std, float),
            np.zeros(mu0.shape) if inconsistent is None else np.asarray(inconsistent, float),
            self.thresholds,
            self.settings.hysteresis,
            self.limits,
            self._state,
        )

    def judge(self, mu0, mu0_std, mu=None, mu_std=None, inconsistent=None) -> tuple[np.ndarray, np.ndarray]:
        """(condition words, certainty words: 'definite', 'uncertain', 'unknown')."""
        codes, cert = self.judge_codes(mu0, mu0_std, mu, mu_std, inconsistent)
        return condition_words(codes), certainty_words(cert)

    def codes(self, mu0, mu0_std) -> np.ndarray:
        return self.judge_codes(mu0, mu0_std)[0]

    def words(self, mu0, mu0_std) -> np.ndarray:
        return condition_words(self.codes(mu0, mu0_std))


_WORDS = np.array(CONDITIONS, dtype=object)
_CERTAINTY_WORDS = np.array(CERTAINTIES, dtype=object)


def condition_words(codes) -> np.ndarray:
    """Condition words of condition codes (indices of CONDITIONS)."""
    return _WORDS[codes]


def certainty_words(codes) -> np.ndarray:
    """Certainty words of certainty codes (indices of CERTAINTIES)."""
    return _CERTAINTY_WORDS[codes]


def classify(mu0, mu0_std, settings: ConditionSettings | None = None) -> np.ndarray:
    """Condition words ('dry', 'wet', 'low', 'very_low', 'unknown') for arrays of estimates."""
    return ConditionClassifier(settings).words(mu0, mu0_std)


def shown(condition: str, certainty: str) -> str:
    """The condition as a person reads it: 'low (uncertain)' where only a bound is known."""
    return f"{condition} (uncertain)" if certainty == "uncertain" and condition != "unknown" else condition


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
