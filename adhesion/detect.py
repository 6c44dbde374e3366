"""Contact condition from the published interval of mu0, and low-adhesion alarms.

The condition word says what the interval [mu0_low, mu0_high] excludes (interval-first): the
band that holds the whole interval (definite); a range of two or three neighbouring bands where
it spans thresholds ("at_least_wet": wet or dry, "low_or_very_low", "at_most_wet", ...), which
still excludes the others; ``unknown`` only where nothing is excluded, or where there is no
measurement, a sensor fault, or the filter's innovations say the model no longer explains the
data (inconsistent). A lower bound alone (the adhesion in use, mu0 >= mu_used while the wheel
adheres) gives the one-sided words. The thresholds are the geometric means of neighbouring
conditions of thesis Table 2-1.

Alarms follow the interval too: low adhesion begins where the word's bands all lie within low
adhesion and ends where none does; in between (an interval across the wet threshold) the alarm
holds, so the interval's own width is the hysteresis.

The **tested friction** is the last interval narrow enough to name the contact (at most
``tested_ratio`` between its ends): what the contact showed the last time it worked near its
peak or slipped, kept with its time after the excitation is gone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.tables import FieldError, check_fields, spec

# the bands (codes 0..3, levels that grow as mu0 falls), unknown, then the words of a range of bands
CONDITIONS = ("dry", "wet", "low", "very_low", "unknown", "at_least_wet", "at_least_low", "wet_or_low",
              "low_or_very_low", "at_most_wet")  # fmt: skip
DRY, WET, LOW, VERY_LOW, UNKNOWN, AT_LEAST_WET, AT_LEAST_LOW, WET_OR_LOW, LOW_OR_VERY_LOW, AT_MOST_WET = range(10)
BANDS = CONDITIONS[:4]
# the (first, last) band each word admits, in level order: dry 0 .. very low 3
BAND_RANGE = np.array([(0, 0), (1, 1), (2, 2), (3, 3), (0, 3), (0, 1), (0, 2), (1, 2), (2, 3), (1, 3)], np.int64)
_WORD_OF_RANGE = np.full((4, 4), UNKNOWN, np.int64)
for _code, (_a, _b) in enumerate(BAND_RANGE):
    _WORD_OF_RANGE[_a, _b] = _code
# how much a condition word claims: one band, a range of bands, nothing
CERTAINTIES = ("definite", "uncertain", "unknown")
DEFINITE, UNCERTAIN, UNSURE = range(3)


@dataclass(frozen=True)
class ConditionSettings:
    dry_above: float = spec(0.41, unit="-", gt=0.0)  # mu0 above: dry (between wet 0.30 and dry 0.55)
    wet_above: float = spec(0.134, unit="-", gt=0.0)  # mu0 above: wet (between low 0.06 and wet 0.30)
    low_above: float = spec(0.042, unit="-", gt=0.0)  # mu0 above: low (between very low 0.03 and low 0.06)
    # the widest interval (high / low) that counts as a test of the contact (the tested friction)
    tested_ratio: float = spec(2.0, unit="-", gt=1.0)
    low_adhesion: tuple[str, ...] = spec(("low", "very_low"), choices=BANDS)  # bands that alarm

    def __post_init__(self):
        check_fields(self, "condition")
        if not self.dry_above > self.wet_above > self.low_above:
            raise FieldError("dry_above", "need dry_above > wet_above > low_above", "condition")


def band_codes(mu0, settings: ConditionSettings | None = None) -> np.ndarray:
    """The band each mu0 lies in by the thresholds alone: indices of CONDITIONS, DRY .. VERY_LOW."""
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
def interval_codes(low, high, inconsistent, t, thresholds, tested_ratio, state, tested):
    """Condition and certainty codes of a sequence of published intervals [low, high] of mu0.

    low NaN: no measurement (unknown); high NaN or inf: nothing bounds mu0 above. inconsistent:
    1 where the filter's innovations say the model does not explain the data: the word says
    only what ``low`` excludes (there the bound of use alone, steps.publish_interval), never a band
    from above, and the row tests nothing.
    state = [tested low, tested high, tested t] before the first row, updated in place;
    tested (n, 3) receives them after each row (NaN before any test): the last interval with
    high / low <= tested_ratio and a consistent model.
    """
    n = low.shape[0]
    codes = np.empty(n, dtype=np.int64)
    cert = np.empty(n, dtype=np.int64)
    for k in range(n):
        lo = low[k]
        hi = high[k]
        bad = inconsistent[k] > 0.0
        if not np.isfinite(lo):
            code = UNKNOWN
        else:
            last = _level(lo, thresholds)
            first = _level(hi, thresholds) if np.isfinite(hi) and not bad else DRY
            if first > last:  # an interval upside down (the bound of use above the filter's end)
                first = last
            code = _WORD_OF_RANGE[first, last]
            if not bad and np.isfinite(hi) and lo > 0.0 and hi <= tested_ratio * lo:
                state[0] = lo
                state[1] = hi
                state[2] = t[k]
        codes[k] = code
        if code == UNKNOWN:
            cert[k] = UNSURE
        elif code <= VERY_LOW:
            cert[k] = DEFINITE
        else:
            cert[k] = UNCERTAIN
        tested[k, 0] = state[0]
        tested[k, 1] = state[1]
        tested[k, 2] = state[2]
    return codes, cert


class ConditionClassifier:
    """Streaming classifier: feed intervals in order, get condition words, their certainty and
    the tested friction."""

    def __init__(self, settings: ConditionSettings | None = None):
        self.settings = s = settings or ConditionSettings()
        self.thresholds = np.array([s.dry_above, s.wet_above, s.low_above])
        self.tested_state = np.full(3, np.nan)

    def judge_codes(self, low, high, inconsistent=None, t=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(condition codes, certainty codes, tested (n, 3): low, high, t), one per interval."""
        low = np.ascontiguousarray(low, dtype=float)
        n = low.shape[0]
        tested = np.empty((n, 3))
        codes, cert = interval_codes(
            low,
            np.ascontiguousarray(high, dtype=float),
            np.zeros(n) if inconsistent is None else np.ascontiguousarray(inconsistent, dtype=float),
            np.zeros(n) if t is None else np.ascontiguousarray(t, dtype=float),
            self.thresholds,
            float(self.settings.tested_ratio),
            self.tested_state,
            tested,
        )
        return codes, cert, tested

    def judge(self, low, high, inconsistent=None, t=None) -> tuple[np.ndarray, np.ndarray]:
        """(condition words, certainty words: 'definite', 'uncertain', 'unknown')."""
        codes, cert, _ = self.judge_codes(low, high, inconsistent, t)
        return condition_words(codes), certainty_words(cert)


# the certainty each word claims
CERTAINTY_OF_WORD = {
    w: CERTAINTIES[DEFINITE if i <= VERY_LOW else UNSURE if i == UNKNOWN else UNCERTAIN]
    for i, w in enumerate(CONDITIONS)
}
_WORDS = np.array(CONDITIONS, dtype=object)
_CERTAINTY_WORDS = np.array(CERTAINTIES, dtype=object)
_CODE = {w: i for i, w in enumerate(CONDITIONS)}


def condition_words(codes) -> np.ndarray:
    """Condition words of condition codes (indices of CONDITIONS)."""
    return _WORDS[codes]


def certainty_words(codes) -> np.ndarray:
    """Certainty words of certainty codes (indices of CERTAINTIES)."""
    return _CERTAINTY_WORDS[codes]


def classify(low, high, settings: ConditionSettings | None = None) -> np.ndarray:
    """Condition words of intervals of mu0 [low, high] (high NaN: no upper bound)."""
    return ConditionClassifier(settings).judge(low, high)[0]


def bands_of(word: str) -> tuple[str, ...]:
    """The bands a condition word admits ('at_least_wet': dry and wet; 'unknown': all four)."""
    a, b = BAND_RANGE[_CODE[word]]
    return BANDS[a : b + 1]


def word_excludes(words, mu0, settings: ConditionSettings | None = None) -> np.ndarray:
    """Whether each word excludes the band of the true mu0 beside it (a wrong word)."""
    codes = np.array([_CODE[w] for w in np.asarray(words, dtype=object)], dtype=np.int64)
    level = band_codes(mu0, settings)
    rng = BAND_RANGE[codes]
    return (level < rng[:, 0]) | (level > rng[:, 1])


def is_low_adhesion(word: str, settings: ConditionSettings | None = None) -> bool:
    """Every band the word admits is a low-adhesion one (an alarm's onset)."""
    low = set((settings or ConditionSettings()).low_adhesion)
    return word != "unknown" and set(bands_of(word)) <= low


def is_clear_of_low_adhesion(word: str, settings: ConditionSettings | None = None) -> bool:
    """No band the word admits is a low-adhesion one (an alarm's clearance)."""
    low = set((settings or ConditionSettings()).low_adhesion)
    return word != "unknown" and not (set(bands_of(word)) & low)


def resolved(word: str) -> bool:
    """Whether a word tells the re-adhesion controller enough to set its optimum: one band, or
    a range wholly within low adhesion (the old rule of 'unknown' for the rest)."""
    return word in BANDS or word == "low_or_very_low"


_SHOWN = {
    "very_low": "very low",
    "at_least_wet": "wet or dry",
    "at_least_low": "low, wet or dry",
    "wet_or_low": "wet or low",
    "low_or_very_low": "low or very low",
    "at_most_wet": "wet, low or very low",
}


def shown(condition: str, certainty: str = "") -> str:
    """The condition as a person reads it: 'wet or dry' for at_least_wet."""
    return _SHOWN.get(condition, condition)


@dataclass(frozen=True)
class AlarmEvent:
    kind: str  # "onset" or "clearance"
    t: float  # s
    condition: str


def low_adhesion_events(t, conditions, settings: ConditionSettings | None = None) -> list[AlarmEvent]:
    """Onsets and clearances of low adhesion in a sequence of condition words: an onset where
    every band a word admits is low adhesion, a clearance where none is (between: held)."""
    events: list[AlarmEvent] = []
    active = False
    for tk, c in zip(t, conditions, strict=True):
        if not active and is_low_adhesion(str(c), settings):
            events.append(AlarmEvent("onset", float(tk), str(c)))
            active = True
        elif active and is_clear_of_low_adhesion(str(c), settings):
            events.append(AlarmEvent("clearance", float(tk), str(c)))
            active = False
    return events
