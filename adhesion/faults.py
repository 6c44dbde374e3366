"""Sensor faults seen in the samples themselves, before any filter trusts them.

A live axle loses its roller encoder, an inverter channel freezes at its last value, a burst
of samples arrives as NaN, a current sensor's gain steps. None of these must reach the
estimate as a confident number. :class:`SignalMonitor` watches each batch, names the faults
that are active, blanks the channels that cannot be trusted (the filter then predicts across
them) and reports onsets and clearances with their times.

Rules (all times in seconds of sample time, so any sample rate and batch size behave alike):

- ``roller_encoder``: the roller speed is NaN, or its count has not moved for
  ``encoder_timeout`` while the motor turns faster than ``moving_speed``. Without the roller
  speed the condition cannot be told (thesis 5.3, z3), so the axle is degraded.
- ``frozen:<column>``: an inverter signal (current, voltage, motor speed) repeats the same
  value exactly for ``frozen_after``; measured signals carry noise and never do.
- ``nan:<column>``: a required signal is NaN.
- ``current_gain``: the alpha and beta currents, which under field orientation are one
  rotating vector, differ in RMS by more than ``imbalance_limit`` over a window of at least
  ``min_half_cycles`` zero crossings, in ``imbalance_windows`` windows running: one phase
  sensor's gain has moved (a torque transient unbalances one window, never several).

A fault clears after ``clear_after`` of sound signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from adhesion.tables import ParameterError, check_fields, spec

INVERTER_COLUMNS = ("i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor")
ROLLER_COLUMNS = ("omega_roller", "roller_count")
_SCAN_COLUMNS = (*INVERTER_COLUMNS, "roller_count", "omega_roller")
_FLAG_NAMES = (
    *(f"nan:{c}" for c in INVERTER_COLUMNS),
    *(f"frozen:{c}" for c in INVERTER_COLUMNS),
    "roller_encoder",
    "current_gain",
)
# the compiled scan's state vector: last values and change times of the scanned columns, then
# the imbalance window
_S_LAST, _S_CHANGED = 0, 7
_S_WSTART, _S_SUMA, _S_SUMB, _S_CROSS, _S_SIGN, _S_RATIO, _S_BADRUN, _S_INIT = 14, 15, 16, 17, 18, 19, 20, 21
_STATE_SIZE = 22


@dataclass(frozen=True)
class FaultSettings:
    encoder_timeout: float = spec(0.02, unit="s", gt=0.0)  # without a roller count change while the motor turns
    moving_speed: float = spec(10.0, unit="rad/s", ge=0.0)  # motor speed above which the roller must turn
    frozen_after: float = spec(0.01, unit="s", gt=0.0)  # an inverter signal may repeat exactly this long
    clear_after: float = spec(0.1, unit="s", gt=0.0)  # of sound signal before a fault clears
    imbalance_window: float = spec(0.2, unit="s", gt=0.0)  # of currents compared at a time
    imbalance_limit: float = spec(0.2, unit="-", gt=0.0)  # relative RMS difference of i_alpha and i_beta
    min_half_cycles: int = spec(6, unit="-", ge=2)  # zero crossings of i_alpha needed to compare RMS
    imbalance_windows: int = spec(2, unit="-", ge=1)  # consecutive unbalanced windows that make the fault

    def __post_init__(self):
        check_fields(self, "faults")


@dataclass(frozen=True)
class FaultEvent:
    t: float  # s, sample time of the onset or clearance
    fault: str  # e.g. "roller_encoder", "frozen:i_alpha"
    event: str  # "onset" or "clearance"


@dataclass
class _Channel:
    last_value: float = math.nan
    changed_at: float = math.nan  # s, last sample whose value differed from the one before


@dataclass
class _Imbalance:
    start: float = math.nan
    sum_a: float = 0.0
    sum_b: float = 0.0
    crossings: int = 0
    last_sign: float = 0.0
    bad_run: int = 0  # consecutive unbalanced windows


@njit(cache=True, error_model="numpy", inline="always")
def _scan_column(X, present, j, col):
    present[j] = col.shape[0] > 0
    for k in range(col.shape[0]):
        X[k, j] = col[k]


@njit(cache=True, error_model="numpy", inline="always")
def _scan_matrix(n, c0, c1, c2, c3, c4, c5, c6):
    """(X (n, 7), present (7)) of _scan from its columns, each of its own type (counts: integers)."""
    X = np.empty((n, 7))
    present = np.zeros(7, np.bool_)
    _scan_column(X, present, 0, c0)
    _scan_column(X, present, 1, c1)
    _scan_column(X, present, 2, c2)
    _scan_column(X, present, 3, c3)
    _scan_column(X, present, 4, c4)
    _scan_column(X, present, 5, c5)
    _scan_column(X, present, 6, c6)
    return X, present


@njit(cache=True, error_model="numpy", inline="always")
def scan_in_place(t, c0, c1, c2, c3, c4, c5, c6, state, settings, flags):
    """_scan with its settings in one array (SignalMonitor.scan_settings), for a caller's compiled
    pass of a whole batch (online._one_pass) as for SignalMonitor's own."""
    return _scan(t, c0, c1, c2, c3, c4, c5, c6, state, settings[0], settings[1], settings[2], settings[3],
                 settings[4], settings[5], settings[6], flags)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _scan(t, c0, c1, c2, c3, c4, c5, c6, state, frozen_after, encoder_timeout, moving_speed, window, limit,
          min_cross, runs, flags):  # fmt: skip
    """The rules of SignalMonitor over one batch in one pass (the plain reference is
    SignalMonitor(compiled=False)). c0 ... c6: the _SCAN_COLUMNS (empty where absent); flags
    (n, 12): out, the _FLAG_NAMES per sample (current_gain only where a window closes).
    Returns (the number of imbalance windows judged, a bit per flag raised on any sample)."""
    n = t.shape[0]
    X, present = _scan_matrix(n, c0, c1, c2, c3, c4, c5, c6)
    if state[_S_INIT] == 0.0:
        for c in range(7):
            state[_S_LAST + c] = np.nan
            state[_S_CHANGED + c] = t[0]
        state[_S_WSTART] = t[0]
        state[_S_INIT] = 1.0
    judged = 0
    for k in range(n):
        tk = t[k]
        for c in range(5):
            flags[k, c] = False
            flags[k, 5 + c] = False
            if not present[c]:
                continue
            x = X[k, c]
            if not np.isfinite(x):
                flags[k, c] = True
                state[_S_CHANGED + c] = tk
            else:
                if x != state[_S_LAST + c]:
                    state[_S_CHANGED + c] = tk
                flags[k, 5 + c] = tk - state[_S_CHANGED + c] >= frozen_after
            state[_S_LAST + c] = x
        wm = X[k, 4] if present[4] else 0.0
        moving = np.isfinite(wm) and abs(wm) > moving_speed
        lost = present[6] and not np.isfinite(X[k, 6])
        still = 0.0
        if present[5]:
            x = X[k, 5]
            if x != state[_S_LAST + 5] or not np.isfinite(x) or not moving:
                state[_S_CHANGED + 5] = tk
            state[_S_LAST + 5] = x
            if np.isfinite(x):
                still = tk - state[_S_CHANGED + 5]
        elif present[6]:
            w = X[k, 6]
            if w != state[_S_LAST + 6] or not np.isfinite(w) or not moving:
                state[_S_CHANGED + 6] = tk
            state[_S_LAST + 6] = w
            if np.isfinite(w) and abs(w) < 1e-9:
                still = tk - state[_S_CHANGED + 6]
        flags[k, 10] = lost or (moving and still >= encoder_timeout)
        flags[k, 11] = False
        if present[0] and present[1]:
            if tk >= state[_S_WSTART] + window:
                if state[_S_CROSS] >= min_cross and state[_S_SUMB] > 0:
                    judged += 1
                    ratio = math.sqrt(state[_S_SUMA] / state[_S_SUMB])
                    state[_S_BADRUN] = state[_S_BADRUN] + 1.0 if abs(ratio - 1.0) > limit else 0.0
                    flags[k, 11] = state[_S_BADRUN] >= runs
                    state[_S_RATIO] = ratio
                state[_S_WSTART] = tk
                state[_S_SUMA] = 0.0
                state[_S_SUMB] = 0.0
                state[_S_CROSS] = 0.0
            a = X[k, 0]
            b = X[k, 1]
            if np.isfinite(a) and np.isfinite(b):
                state[_S_SUMA] += a * a
                state[_S_SUMB] += b * b
                s = 1.0 if a > 0 else (-1.0 if a < 0 else 0.0)
                if s != 0.0:
                    if state[_S_SIGN] * s < 0:
                        state[_S_CROSS] += 1.0
                    state[_S_SIGN] = s
    raised = 0
    for k in range(n):
        for j in range(12):
            if flags[k, j]:
                raised |= 1 << j
    return judged, raised


_NOT_SCANNED = np.empty(0)


def _scanned(batch, name: str, n: int) -> np.ndarray:
    """A column for _scan: as it is where it has a number type (float, or the counts' integers),
    else as float; empty where the batch has none."""
    col = batch.get(name)
    if col is None:
        return _NOT_SCANNED
    col = np.asarray(col)
    if col.dtype.kind not in "fi":
        col = col.astype(np.float64)
    if col.shape != (n,):
        raise ValueError(f"column {name!r}: {col.shape} values in a batch of {n} times")
    return np.ascontiguousarray(col)


@dataclass
class SignalMonitor:
    """Per-axle fault detection over consecutive sample batches (dicts of docs/recording.md columns).

    compiled : run the rules as one compiled pass (default); False runs the plain numpy
        reference, which a test holds the compiled pass to.
    """

    settings: FaultSettings = field(default_factory=FaultSettings)
    compiled: bool = True
    active: dict[str, float] = field(default_factory=dict)  # fault -> onset time
    events: list[FaultEvent] = field(default_factory=list)  # unread onsets and clearances
    _bad_at: dict[str, float] = field(default_factory=dict)  # fault -> last sample it was seen
    _channels: dict[str, _Channel] = field(default_factory=dict)
    _imbalance: _Imbalance = field(default_factory=_Imbalance)
    _state: np.ndarray = field(default_factory=lambda: np.zeros(_STATE_SIZE))
    _last_ratio: float = math.nan  # alpha/beta RMS ratio of the last judged window
    _settings_vector: tuple = (None, None)  # (settings, scan_settings() of them)

    @property
    def degraded(self) -> bool:
        return bool(self.active)

    def pop_events(self) -> list[FaultEvent]:
        out, self.events = self.events, []
        return out

    def check(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Update the faults from a batch; returns the batch with untrusted channels blanked (NaN)."""
        t = np.asarray(batch["t"], float)
        if len(t) == 0:
            return batch
        seen = self._seen_compiled(batch, t) if self.compiled else self._seen_reference(batch, t)
        return self._apply(batch, t, seen)

    def scan_settings(self) -> np.ndarray:
        """The settings of the compiled scan as scan_in_place takes them."""
        s = self.settings
        if self._settings_vector[0] is not s:
            vector = np.array([s.frozen_after, s.encoder_timeout, s.moving_speed, s.imbalance_window,
                               s.imbalance_limit, s.min_half_cycles, s.imbalance_windows], np.float64)  # fmt: skip
            self._settings_vector = (s, vector)
        return self._settings_vector[1]

    def finish_scan(self, batch, t: np.ndarray, judged: int, raised: int, flags: np.ndarray) -> dict[str, np.ndarray]:
        """check()'s result from a compiled scan (scan_in_place) run by a caller's own pass."""
        return self._apply(batch, t, self._seen_of(batch, len(t), judged, raised, flags))

    def _seen_compiled(self, batch, t: np.ndarray) -> dict[str, np.ndarray]:
        n = len(t)
        columns = [_scanned(batch, col, n) for col in _SCAN_COLUMNS]
        flags = np.empty((n, 12), np.bool_)
        judged, raised = scan_in_place(t, *columns, self._state, self.scan_settings(), flags)
        return self._seen_of(batch, n, judged, raised, flags)

    def _seen_of(self, batch, n: int, judged: int, raised: int, flags: np.ndarray) -> dict[str, np.ndarray]:
        if judged:
            self._last_ratio = float(self._state[_S_RATIO])
        seen = {}
        if raised or self.active:
            for j, name in enumerate(_FLAG_NAMES[:11]):
                present = j >= 10 or batch.get(_SCAN_COLUMNS[j % 5]) is not None
                if (raised >> j & 1 or name in self.active) and present:
                    seen[name] = flags[:, j]
        if judged:  # a judged window is sound or not for the whole batch
            seen["current_gain"] = np.full(n, bool(raised >> 11 & 1))
        return seen

    def _seen_reference(self, batch, t: np.ndarray) -> dict[str, np.ndarray]:
        seen: dict[str, np.ndarray] = {}  # fault -> per-sample flags in this batch
        for col in INVERTER_COLUMNS:
            if col in batch:
                x = np.asarray(batch[col], float)
                seen[f"nan:{col}"] = ~np.isfinite(x)
                seen[f"frozen:{col}"] = self._unchanged_for(col, t, x) >= self.settings.frozen_after
        seen["roller_encoder"] = self._roller_lost(batch, t)
        gain = self._gain_fault(batch, t)
        if gain is not None:
            seen["current_gain"] = gain
        return seen

    def _apply(self, batch, t: np.ndarray, seen: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        masks = {name: self._update(name, t, flags) for name, flags in seen.items()}
        out = dict(batch)
        for name, mask in masks.items():
            if not mask.any():
                continue
            if name.startswith(("nan:", "frozen:")):
                col = name.split(":", 1)[1]
                out[col] = np.where(mask, np.nan, np.asarray(batch[col], float))
            elif name == "roller_encoder":
                for col in ROLLER_COLUMNS:
                    if col in batch:  # counts become float here: NaN marks the untrusted ones
                        out[col] = np.where(mask, np.nan, np.asarray(batch[col], float))
        return out

    # --- the rules ------------------------------------------------------------------------------

    def _unchanged_for(self, col: str, t: np.ndarray, x: np.ndarray, reset: np.ndarray | None = None) -> np.ndarray:
        """Per sample, how long [s] the value has been exactly the same (0 where it moved or is NaN);
        ``reset`` marks samples that restart the clock whatever the value."""
        ch = self._channels.setdefault(col, _Channel(changed_at=float(t[0])))
        prev = np.concatenate([[ch.last_value], x[:-1]])
        moved = (x != prev) | ~np.isfinite(x)
        if reset is not None:
            moved |= reset
        change_t = np.where(moved, t, -np.inf)
        change_t[0] = max(change_t[0], ch.changed_at) if not moved[0] else t[0]
        since = np.maximum.accumulate(change_t)
        ch.last_value, ch.changed_at = float(x[-1]), float(since[-1])
        return np.where(np.isfinite(x), t - since, 0.0)

    def _roller_lost(self, batch, t: np.ndarray) -> np.ndarray:
        s = self.settings
        lost = np.zeros(len(t), bool)
        if "omega_roller" in batch:
            lost |= ~np.isfinite(np.asarray(batch["omega_roller"], float))
        moving = np.abs(np.nan_to_num(np.asarray(batch.get("omega_motor", np.zeros(len(t))), float))) > s.moving_speed
        if "roller_count" in batch:
            # the clock runs only while the motor turns: a roller at rest may keep its count
            still = self._unchanged_for("roller_count", t, np.asarray(batch["roller_count"], float), ~moving)
        elif "omega_roller" in batch:
            # a speed from counts repeats while the count rate is steady; only a stuck zero is a loss
            w = np.asarray(batch["omega_roller"], float)
            still = np.where(np.abs(w) < 1e-9, self._unchanged_for("omega_roller", t, w, ~moving), 0.0)
        else:
            return lost
        return lost | (moving & (still >= s.encoder_timeout))

    def _gain_fault(self, batch, t: np.ndarray) -> np.ndarray | None:
        """Flags at the ends of imbalance windows that closed in this batch, None if none did."""
        if "i_alpha" not in batch or "i_beta" not in batch:
            return None
        s, w = self.settings, self._imbalance
        a = np.asarray(batch["i_alpha"], float)
        b = np.asarray(batch["i_beta"], float)
        flags = np.zeros(len(t), bool)
        judged = False
        if not math.isfinite(w.start):
            w.start = float(t[0])
        k0 = 0
        while k0 < len(t):
            k1 = int(np.searchsorted(t, w.start + s.imbalance_window, side="left"))
            end = min(max(k1, k0), len(t))
            seg_a, seg_b = a[k0:end], b[k0:end]
            ok = np.isfinite(seg_a) & np.isfinite(seg_b)
            w.sum_a += float(np.sum(seg_a[ok] ** 2))
            w.sum_b += float(np.sum(seg_b[ok] ** 2))
            signs = np.sign(seg_a[ok])
            signs = signs[signs != 0]
            if len(signs):
                w.crossings += int(np.count_nonzero(np.diff(signs))) + int(w.last_sign * signs[0] < 0)
                w.last_sign = float(signs[-1])
            if end >= len(t):
                break
            # the window closes at sample `end`
            if w.crossings >= s.min_half_cycles and w.sum_b > 0:
                judged = True
                ratio = math.sqrt(w.sum_a / w.sum_b)
                w.bad_run = w.bad_run + 1 if abs(ratio - 1.0) > s.imbalance_limit else 0
                flags[end] = w.bad_run >= s.imbalance_windows
                self._last_ratio = ratio
            w.start, w.sum_a, w.sum_b, w.crossings = float(t[end]), 0.0, 0.0, 0
            k0 = end
        if not judged:
            return None
        # a judged window is sound or not for the whole batch until the next window closes
        if flags.any():
            return np.ones(len(t), bool)
        return flags

    def _update(self, name: str, t: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """Onset/clearance of one fault from its per-sample flags; returns where it is active."""
        active = np.zeros(len(t), bool)
        if not flags.any() and name not in self.active:
            return active
        first = 0
        if flags.any():
            last = len(t) - 1 - int(np.argmax(flags[::-1]))
            if name not in self.active:
                first = int(np.argmax(flags))
                self.active[name] = float(t[first])
                self.events.append(FaultEvent(float(t[first]), name, "onset"))
            self._bad_at[name] = float(t[last])
        # active from the onset (or the batch's start) until clear_after past the last bad sample
        k = int(np.searchsorted(t, self._bad_at[name] + self.settings.clear_after, side="left"))
        active[first:k] = True
        if k < len(t):
            del self.active[name]
            self.events.append(FaultEvent(float(t[k]), name, "clearance"))
        return active


# --- injection, for tests, benchmarks and rehearsals -------------------------------------------

INJECTIONS = ("encoder_loss", "frozen", "nan", "gain")


@dataclass
class FaultInjector:
    """Corrupts sample batches between ``start`` and ``end`` [s] as a failing sensor would.

    kind: ``encoder_loss`` (roller count stops, roller speed reads 0), ``frozen`` (``column``
    held at its last value before the fault), ``nan`` (``column`` NaN) or ``gain`` (``column``
    times ``gain``). The batches passed in are not changed; a corrupted copy is returned.
    """

    kind: str
    start: float
    end: float = math.inf
    column: str = "i_alpha"
    gain: float = 1.5
    _held: dict[str, float] = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in INJECTIONS:
            raise ParameterError(f"fault kind {self.kind!r}: expected one of {', '.join(INJECTIONS)}")
        if not self.end > self.start:
            raise ParameterError(f"fault {self.kind}: end {self.end} must be after start {self.start}")

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        t = np.asarray(batch["t"], float)
        on = (t >= self.start) & (t < self.end)
        cols = ROLLER_COLUMNS if self.kind == "encoder_loss" else (self.column,)
        for col in cols:
            if col in batch and not on.any():
                self._held[col] = batch[col][-1]  # the last value before the fault
        if not on.any():
            return batch
        out = dict(batch)
        for col in cols:
            if col not in batch:
                continue
            x = np.array(batch[col], copy=True)
            first = int(np.argmax(on))
            held = self._held.setdefault(col, x[first - 1] if first > 0 else x[first])
            if self.kind == "encoder_loss":
                x[on] = 0.0 if col == "omega_roller" else held
            elif self.kind == "frozen":
                x[on] = held
            elif self.kind == "nan":
                x = x.astype(float)
                x[on] = np.nan
            else:
                x = x.astype(float)
                x[on] *= self.gain
            out[col] = x
        return out
