"""A filter fed batch by batch, as a live source delivers samples: the core of the estimator
service and of the in-process closed loop with the simulator.

Each batch is a dict of docs/recording.md columns. The filter runs on every sample in one compiled
call per batch; the last estimate, its time and the filter's health are kept for the caller.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.detect import (
    CERTAINTIES,
    CONDITIONS,
    UNKNOWN,
    UNSURE,
    ConditionClassifier,
    ConditionSettings,
    certainty_words,
    condition_words,
    interval_codes,
)
from adhesion.estimators import loops
from adhesion.estimators.episode import episode_parameters, narrow_by_episode, new_episode_state
from adhesion.estimators.filters import (
    CHANNEL_COLUMN,
    MEASUREMENT_SETS,
    TIME_TOLERANCE,
    EstimatorSettings,
    KalmanEstimator,
    entry_point,
    load_variance_terms,
    measurement_variances,
    output_tallies,
)
from adhesion.estimators.model import CH_I_A, CH_I_B, CH_T_LOAD, CH_THETA_R, CH_U_A, CH_U_B, CH_W_M, CH_W_R, N_CH
from adhesion.estimators.replay import hold_unknown_while_warm, judge_row_codes
from adhesion.estimators.steps import (
    DERIVED_NAMES,
    N_OUT,
    O_DETUNED,
    O_FAULT,
    O_INCONSISTENT,
    O_LOG_MU0_STD,
    O_MU0,
    O_MU0_HIGH,
    O_MU0_LOW,
    O_MU0_STD,
    O_MU_STD,
    O_MU_USED,
    O_MU_USED_STD,
    O_NIS,
    O_NIS_WINDOW,
)
from adhesion.faults import FaultSettings, SignalMonitor, scan_in_place
from adhesion.params import Rig

DEFAULT_ENCODER_SPEED_VARIANCE = 0.06  # (rad/s)^2: a 10 ms difference of a 1024-pulse encoder
DIVERGENCE_WINDOW = 0.05  # s of samples whose median NIS decides divergence
DIVERGENCE_NIS = 1000.0  # median normalised innovation squared beyond which the filter has lost the plant


@dataclass(frozen=True)
class FilterEvent:
    t: float  # s, sample time
    # "reinitialised", "covariance_restart", "model_inconsistent" / "model_consistent", or a
    # sensor fault's "onset" / "clearance"
    event: str
    detail: str  # what happened, for a person


@dataclass
class Latest:
    """The newest estimate of an online filter."""

    t: float = math.nan  # s
    mu0: float = math.nan
    mu0_std: float = math.inf
    mu: float = math.nan  # the friction at the operating slip velocity: the adhesion available there
    mu_std: float = math.inf
    mu0_low: float = math.nan  # the published 2-sigma interval of mu0 (NaN: unknown) ...
    mu0_high: float = math.nan  # ... and its upper end (NaN: nothing bounds it above)
    log_mu0_std: float = math.nan  # the standard deviation of ln mu0 the interval is 2 sigma of
    mu_used: float = math.nan  # the adhesion in use, |F| / F_N
    mu_used_std: float = math.nan
    tested_low: float = math.nan  # the tested friction: the last interval that named the contact ...
    tested_high: float = math.nan
    tested_t: float = math.nan  # ... and its sample time [s]
    creepage: float = math.nan
    creep_force: float = math.nan  # N
    t_e: float = math.nan  # N m
    t_load: float = math.nan  # N m
    omega_roller: float = math.nan  # rad/s
    omega_motor: float = math.nan  # rad/s
    residual_ratio: float = math.nan  # D of the friction law
    condition: str = "unknown"
    certainty: str = "unknown"  # "definite" (one band), "uncertain" (a range of bands), "unknown"
    inconsistent: bool = False  # the innovations say the model does not explain the data
    # the currents misfit the motor model (the speeds still fit): the torque, and so the force
    # and the interval, trusted less (EstimatorSettings.detuned_torque_rel_std)
    detuned: bool = False
    nis_window: float = math.nan  # NIS per measured channel over the monitor's window (about 1: consistent)
    degraded: bool = False  # no roller speed, or a sensor fault: no definite condition
    faults: tuple[str, ...] = ()  # active sensor faults (adhesion.faults)


def warm_up(rig: Rig, settings: EstimatorSettings | None = None) -> None:
    """Compile (or load from numba's cache) every kernel an online filter runs, on a throwaway
    filter and a still, synthetic batch: a service does this before its first real batch."""
    n = 64
    t = np.arange(n) * 1e-4
    still = np.zeros(n)
    batch = {"t": t, "i_alpha": still, "i_beta": still, "u_alpha": still, "u_beta": still, "omega_motor": still,
             "omega_roller": still, "t_load": still, "roller_count": np.zeros(n, np.int64)}  # fmt: skip
    est = OnlineEstimator(rig, settings)
    est.process({k: v[: n // 2] for k, v in batch.items()})
    # a batch of one sample too: its columns of the outputs are contiguous, another signature
    later = {k: v[n // 2 + 1 :] for k, v in batch.items()}
    est.process({k: v[n // 2 : n // 2 + 1] for k, v in batch.items()})
    est.process(later)
    est.filter.restart_friction()  # as at the warm-up's end: its kernels called from Python
    est._warm = True  # as after it, so that the next batch takes the one compiled pass (_one_pass)
    est.process({**later, "t": later["t"] + n * 1e-4})


# the channels _fill_matrices fills from columns, in its arguments' order (the roller angle comes from counts)
_FILLED = (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_W_R, CH_T_LOAD)
_FILLED_COLUMNS = tuple(CHANNEL_COLUMN[c] for c in _FILLED)  # their names in a batch (_one_pass's order too)
_CHECKED_COLUMNS = (*_FILLED_COLUMNS, CHANNEL_COLUMN[CH_THETA_R])  # and the counts' (_check_lengths)
_VOLTAGE_COLUMNS = (CHANNEL_COLUMN[CH_U_A], CHANNEL_COLUMN[CH_U_B])
_ABSENT = np.empty(0)


def _column(batch: dict, name: str) -> np.ndarray:
    """A batch's column as contiguous float64 (no copy where it is one: one signature of the
    compiled pass for every source), or an empty array where it has none."""
    col = batch.get(name)
    return _ABSENT if col is None else np.ascontiguousarray(col, dtype=np.float64)


def _check_lengths(names, columns, n: int) -> None:
    """Each column a batch has holds its ``n`` values; only the voltages, the filter's inputs,
    may not be absent (_ABSENT). A ValueError names the column."""
    for name, col in zip(names, columns, strict=True):
        if (col is not _ABSENT or name in _VOLTAGE_COLUMNS) and col.shape != (n,):
            raise ValueError(f"column {name!r}: {col.shape} values in a batch of {n} times")


@njit(cache=True, error_model="numpy", inline="always")
def _put(z, c, col):
    for k in range(col.shape[0]):
        z[k, c] = col[k]


@njit(cache=True, error_model="numpy")
def _fill_matrices(
    i_a, i_b, w_m, u_a, u_b, w_r, t_load, counts, angle_per_count, r_row, used, load_floor, load_rel, z, r, u
):
    """OnlineEstimator._matrices's pass: z, r, u of a batch from its columns (empty: not
    sampled, NaN), the roller angle from counts (empty: none) at the middle of their pulse, the
    load's variance from its value where load_floor is finite (filters.load_variance).
    used (N_CH): the channels the filter uses. Returns (rows with a NaN on a used channel the
    batch has a column of, the first and the last row whose currents, speed and voltages are all
    finite, -1 if none). A batch arrives at every 10 ms of every axle; in numpy this was a
    dozen calls."""
    n = z.shape[0]
    checked = np.zeros(N_CH, np.bool_)  # the used channels the batch has a column of
    checked[CH_I_A] = used[CH_I_A] and i_a.shape[0] > 0
    checked[CH_I_B] = used[CH_I_B] and i_b.shape[0] > 0
    checked[CH_W_M] = used[CH_W_M] and w_m.shape[0] > 0
    checked[CH_U_A] = used[CH_U_A] and u_a.shape[0] > 0
    checked[CH_U_B] = used[CH_U_B] and u_b.shape[0] > 0
    checked[CH_W_R] = used[CH_W_R] and w_r.shape[0] > 0
    checked[CH_T_LOAD] = used[CH_T_LOAD] and t_load.shape[0] > 0
    checked[CH_THETA_R] = used[CH_THETA_R] and counts.shape[0] > 0
    for k in range(n):
        for c in range(N_CH):
            z[k, c] = math.nan
            r[k, c] = r_row[c]
        u[k, 0] = u_a[k]
        u[k, 1] = u_b[k]
    # column by column, each its own loop: a tuple of the columns indexed per sample cost 10 us
    _put(z, CH_I_A, i_a)
    _put(z, CH_I_B, i_b)
    _put(z, CH_W_M, w_m)
    _put(z, CH_U_A, u_a)
    _put(z, CH_U_B, u_b)
    _put(z, CH_W_R, w_r)
    _put(z, CH_T_LOAD, t_load)
    if counts.shape[0] > 0:
        for k in range(n):
            z[k, CH_THETA_R] = (counts[k] + 0.5) * angle_per_count
    if np.isfinite(load_floor) and t_load.shape[0] > 0:
        for k in range(n):
            v = t_load[k] if np.isfinite(t_load[k]) else 0.0
            r[k, CH_T_LOAD] = load_floor + (load_rel * v) ** 2
    nan_rows = 0
    first = -1
    last = -1
    for k in range(n):
        for c in range(N_CH):
            if checked[c] and not np.isfinite(z[k, c]):
                nan_rows += 1
                break
        motor = True
        for c in (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B):
            motor = motor and np.isfinite(z[k, c])
        if motor:
            if first < 0:
                first = k
            last = k
    return nan_rows, first, last


@njit(cache=True, error_model="numpy")
def _row_summary(out, nis_limit):
    """What the watches of OnlineEstimator.process read of a batch's outputs, in one pass:
    (hard restarts (fault 1 or 3), the first of them or -1, samples whose NIS is not within
    nis_limit (NaN counts), whether the model was judged inconsistent at any sample, at every
    sample)."""
    hard = 0
    first_hard = -1
    beyond = 0
    any_bad = False
    all_bad = True
    for k in range(out.shape[0]):
        fault = out[k, O_FAULT]
        if fault == 1.0 or fault == 3.0:
            if first_hard < 0:
                first_hard = k
            hard += 1
        if not out[k, O_NIS] <= nis_limit:
            beyond += 1
        bad = out[k, O_INCONSISTENT] > 0.0  # NaN: not judged, consistent
        any_bad = any_bad or bad
        all_bad = all_bad and bad
    return hard, first_hard, beyond, any_bad, all_bad


_NO_COUNTS = np.empty(0, np.int64)


@njit(cache=True, error_model="numpy")
def _one_pass(t, i_a, i_b, w_m, u_a, u_b, w_r, t_load, counts, scan_state, scan_settings, flags, use_counts,
              angle_per_count, used, r_row, load_floor, load_rel, z, r, u, f, period, clock, last_row, block, out,
              nis_limit, thresholds, tested_ratio, class_state, tested, degraded, episode, episode_params):  # fmt: skip
    """OnlineEstimator.process's compiled work on a batch of a filter that has run before and is
    warm, with no sensor fault active, in one call where it took seven, each with its Python: the
    sensor-fault scan (faults.scan_in_place), then, unless it raised a flag (returned at once:
    the caller blanks what the monitor distrusts and goes the general way), the measurement
    matrices (_fill_matrices), the filter (loops.run_batch), the slip episode's narrowing of the
    interval (episode.narrow_by_episode), its tallies, the watches' summary
    (_row_summary) and the condition codes with the tested friction (detect.interval_codes, into
    ``tested``; UNKNOWN where ``degraded``).

    Returns (the scan's judged windows, its raised flags, rows with a NaN on a used channel, the
    first and the last sound row, rows with a fault code, measurements refused, then the five of
    _row_summary, condition codes, certainty codes); the codes are empty where a flag was raised.
    """
    judged, raised = scan_in_place(t, i_a, i_b, u_a, u_b, w_m, counts, w_r, scan_state, scan_settings, flags)
    if raised != 0:
        empty = np.empty(0, np.int64)
        return judged, raised, 0, -1, -1, 0, 0.0, 0, -1, 0, False, False, empty, empty
    fill_counts = counts if use_counts else counts[:0]
    nan_rows, first, last = _fill_matrices(
        i_a, i_b, w_m, u_a, u_b, w_r, t_load, fill_counts, angle_per_count, r_row, used, load_floor, load_rel, z, r, u
    )
    loops.run_batch(f, z, r, u, t, out, period, clock, last_row, block)
    narrow_by_episode(out, t, episode, episode_params)
    faults, rejected = output_tallies(out)
    hard, first_hard, beyond, any_bad, all_bad = _row_summary(out, nis_limit)
    codes, cert = interval_codes(
        out[:, O_MU0_LOW], out[:, O_MU0_HIGH], out[:, O_INCONSISTENT], t, thresholds, tested_ratio, class_state, tested
    )
    if degraded:
        codes[:] = UNKNOWN
        cert[:] = UNSURE
        tested[:] = np.nan
    return (judged, raised, nan_rows, first, last, faults, rejected, hard, first_hard, beyond, any_bad, all_bad, codes,
            cert)  # fmt: skip


class OnlineEstimator:
    """One axle's filter, advanced by batches of samples."""

    def __init__(
        self,
        rig: Rig,
        settings: EstimatorSettings | None = None,
        conditions: ConditionSettings | None = None,
        sample_period: float | None = None,
        faults: FaultSettings | None = None,
    ):
        self.rig = rig
        self.settings = settings or EstimatorSettings()
        self.filter = KalmanEstimator(rig, self.settings, sample_period=sample_period)
        self.classifier = ConditionClassifier(conditions)
        self.latest = Latest()
        self.samples = 0
        self.nan_samples = 0
        self._last_t = math.nan
        self._started_at = math.nan
        self._warm = False
        self._warm_until = math.nan  # s: the first sample at or after this restarts the friction
        self._counts: bool | None = None
        self.without_roller = CH_W_R not in MEASUREMENT_SETS[self.settings.measurements]
        self.monitor = SignalMonitor(faults or FaultSettings())
        self.events: list[FilterEvent] = []  # unread; the service publishes and clears them
        self.reinitialisations = 0
        self._tail: deque = deque()  # (times, NIS) of the batches in the last DIVERGENCE_WINDOW
        self._last_z: np.ndarray | None = None
        self._inconsistent = 0.0  # the consistency monitor's flag after the last batch
        self._detuned = 0.0  # and its electrical group's
        self._r_row: np.ndarray | None = None  # measurement variances of a sample (_matrices)
        self._load_varies = False
        self._d_index: int | None = None  # of the residual ratio's state; -1: none (residual_ratio)
        self._one_pass: Callable | None = None  # _one_pass's compiled entry point for this filter's types
        self._episode = new_episode_state()  # what the slip episode's sweep proved (adhesion.estimators.episode)
        self._episode_params = episode_parameters(self.settings, rig)

    @property
    def faults(self) -> int:
        """Samples on which the filter restarted (KalmanEstimator.run counts them)."""
        return self.filter.faults

    @property
    def rejected(self) -> int:
        """Measurements the innovation gate refused."""
        return self.filter.rejected

    @property
    def degraded(self) -> bool:
        return self.without_roller or self.monitor.degraded

    def pop_events(self) -> list[FilterEvent]:
        out, self.events = self.events, []
        return out

    def reinitialise(self, reason: str) -> None:
        """Start the filter again from the latest measurements, with a new warm-up."""
        if self._last_z is None:
            return
        self.filter.initialise(self._last_z, counts=bool(self._counts))
        self._warm = False
        self._warm_until = self._last_t + self.settings.warmup
        self._tail.clear()
        if reason != "roller encoder back":  # a divergence: what the filter said of the episode is doubted
            self._episode[:] = new_episode_state()
        self.reinitialisations += 1
        self.events.append(FilterEvent(self._last_t, "reinitialised", reason))

    def _matrices(self, batch: dict[str, np.ndarray]):
        """(z, r, u) of a batch and, over its used channels, (rows with a NaN, the first and the
        last row whose motor channels are all finite, -1 if none): in one compiled pass."""
        n = len(batch["t"])
        if self._counts is None:
            self._counts = bool(
                self.settings.use_counts and "roller_count" in batch and self.settings.formulation == "compact"
            )
        if self._r_row is None:  # the variances of a sample, but for the load's, which its value sets
            var = self.settings.encoder_speed_variance or DEFAULT_ENCODER_SPEED_VARIANCE
            self._r_row = measurement_variances(self.rig, self.settings, {}, 1, var)[0]
            self._load_varies = self.settings.noise == "sensors" and "t_load" not in self.settings.overrides_r
            used = MEASUREMENT_SETS[self.settings.measurements]
            self._used = np.array([c in used for c in range(N_CH)])
            floor, self._load_rel = load_variance_terms(self.rig)
            self._load_floor = floor if self._load_varies else math.nan  # NaN: the load's variance is r_row's
            self._angle_per_count = 2 * math.pi / self.rig.sensors.encoder_pulses_per_rev
        columns = [_column(batch, name) for name in _FILLED_COLUMNS]
        counts = batch.get("roller_count") if self._counts else None
        counts = _ABSENT if counts is None else np.asarray(counts)
        _check_lengths(_CHECKED_COLUMNS, (*columns, counts), n)
        z, r, u = np.empty((n, N_CH)), np.empty((n, N_CH)), np.empty((n, 2))
        counts_f = np.ascontiguousarray(counts, dtype=np.float64)  # NaN: untrusted counts
        nan_rows, first, last = _fill_matrices(*columns, counts_f, self._angle_per_count, self._r_row, self._used,
                                               self._load_floor, self._load_rel, z, r, u)  # fmt: skip
        return z, r, u, nan_rows, first, last

    def process(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Run the filter over a batch; returns the (n, N_OUT) outputs, one row per sample.

        Sensor faults are checked first: untrusted channels reach the filter as NaN, and while
        any fault is active the condition is ``unknown``. A filter that has lost the plant
        (median NIS beyond DIVERGENCE_NIS over DIVERGENCE_WINDOW) is started again from the
        latest measurements; a fault clearing on the roller encoder does the same, since its
        angle has moved on unseen.

        Most batches (a filter warm and with no fault active) go through one compiled call
        (_one_pass); the others the general way, with the same result."""
        if len(batch["t"]) == 0:
            return np.empty((0, N_OUT))
        t = np.asarray(batch["t"], float)
        if self._in_one_pass(batch, t):
            out, scanned = self._process_in_one_pass(batch, t)
            if out is not None:
                return out
            clean = self.monitor.finish_scan(batch, t, *scanned)  # a flag raised: the general way on
            self._take_monitor_events()
        else:
            roller_was_lost = "roller_encoder" in self.monitor.active
            clean = self.monitor.check(batch)
            self._take_monitor_events()
            if roller_was_lost and "roller_encoder" not in self.monitor.active:
                self.reinitialise("roller encoder back")
        out = self._process(clean)
        summary = _row_summary(out, DIVERGENCE_NIS)
        codes, certainty, tested = judge_row_codes(self.classifier, out, self.degraded, t)
        self._conclude(t, out, summary, codes, certainty, tested)
        return out

    def _take_monitor_events(self) -> None:
        for e in self.monitor.pop_events():
            self.events.append(FilterEvent(e.t, e.event, e.fault))

    def _in_one_pass(self, batch: dict[str, np.ndarray], t: np.ndarray) -> bool:
        """Whether _one_pass serves this batch: the filter has run and is warm (no restart of its
        friction in the batch), no sensor fault is active (nothing is blanked unless the batch
        raises one), and the columns have the pass's types (counts, if any, as int64)."""
        if not (self._warm and not self.monitor.active and self.monitor.compiled and math.isfinite(self._last_t)):
            return False
        counts = batch.get("roller_count")
        return t.ndim == 1 and (counts is None or (isinstance(counts, np.ndarray) and counts.dtype == np.int64))

    def _process_in_one_pass(self, batch: dict[str, np.ndarray], t: np.ndarray):
        """(outputs, None), or (None, the scan's (judged, raised, flags)) where it raised a flag."""
        n = len(t)
        columns = [_column(batch, name) for name in _FILLED_COLUMNS]
        counts = batch.get("roller_count")
        _check_lengths(_CHECKED_COLUMNS, (*columns, _ABSENT if counts is None else counts), n)
        if counts is None:
            counts = _NO_COUNTS
        t = np.ascontiguousarray(t)
        counts = np.ascontiguousarray(counts)
        z, r, u = np.empty((n, N_CH)), np.empty((n, N_CH)), np.empty((n, 2))
        out = np.empty((n, N_OUT))
        flags = np.empty((n, 12), np.bool_)
        tested = np.empty((n, 3))
        f, mon, cl = self.filter, self.monitor, self.classifier
        args = (t, *columns, counts, mon._state, mon.scan_settings(), flags, bool(self._counts), self._angle_per_count,
                self._used, self._r_row, self._load_floor, self._load_rel, z, r, u, f.parts, float(f.period), f.clock,
                f.last_row, f.block, out, DIVERGENCE_NIS, cl.thresholds, float(cl.settings.tested_ratio),
                cl.tested_state, tested, self.without_roller, self._episode, self._episode_params)  # fmt: skip
        if self._one_pass is None:
            self._one_pass = entry_point(_one_pass, args)
        (judged, raised, nan_rows, first, last, faults, rejected, hard, first_hard, beyond, any_bad, all_bad, codes,
         certainty) = self._one_pass(*args)  # fmt: skip
        if raised:
            return None, (judged, raised, flags)
        if judged:
            mon.finish_scan(batch, t, judged, 0, flags)  # its last ratio; nothing to blank
        self.nan_samples += nan_rows
        f.faults += faults
        f.rejected += int(rejected)
        self._last_t = t[-1]
        self.samples += n
        if last >= 0:
            self._last_z = z[last].copy()
        self._conclude(t, out, (hard, first_hard, beyond, any_bad, all_bad), codes, certainty, tested)
        return out, None

    def _conclude(
        self,
        t: np.ndarray,
        out: np.ndarray,
        summary: tuple,
        codes: np.ndarray,
        certainty: np.ndarray,
        tested: np.ndarray,
    ):
        """The watches and the latest estimate of a batch's outputs, with their codes per sample
        (words only for the rows a caller reads: conditions, condition_at)."""
        self._watch_divergence(t, out, summary)
        self._codes, self._certainty_codes, self._tested = codes, certainty, tested
        self._watch_consistency(t, out, summary)
        self._watch_drive(t, out)
        last = out[-1].tolist()  # Python floats at once: a numpy scalar a field costs more
        d = dict(zip(DERIVED_NAMES, last[: len(DERIVED_NAMES)], strict=True))
        self.latest = Latest(
            t=float(t[-1]),
            mu0_std=last[O_MU0_STD],
            mu_std=last[O_MU_STD],
            mu0_low=last[O_MU0_LOW],
            mu0_high=last[O_MU0_HIGH],
            log_mu0_std=last[O_LOG_MU0_STD],
            mu_used=last[O_MU_USED],
            mu_used_std=last[O_MU_USED_STD],
            tested_low=float(tested[-1, 0]),
            tested_high=float(tested[-1, 1]),
            tested_t=float(tested[-1, 2]),
            condition=CONDITIONS[self._codes[-1]],
            certainty=CERTAINTIES[self._certainty_codes[-1]],
            inconsistent=last[O_INCONSISTENT] == 1.0,
            detuned=last[O_DETUNED] == 1.0,
            nis_window=last[O_NIS_WINDOW],
            degraded=self.degraded,
            faults=tuple(sorted(self.monitor.active)),
            residual_ratio=self.residual_ratio(),
            **d,
        )

    def _watch_consistency(self, t: np.ndarray, out: np.ndarray, summary: tuple) -> None:
        """An event when the innovations stop (or start again) to be explained by the model."""
        any_bad, all_bad = summary[3], summary[4]
        last = 1.0 if out[-1, O_INCONSISTENT] > 0.0 else 0.0
        if last == self._inconsistent and all_bad == any_bad:
            return  # no change in the batch (the common case, without the arrays below)
        flag = out[:, O_INCONSISTENT] > 0.0  # NaN: not judged, consistent
        changes = np.flatnonzero(np.diff(np.concatenate([[self._inconsistent > 0.0], flag])))
        s = self.settings
        for k in changes:
            ratio = float(out[k, O_NIS_WINDOW])
            if flag[k] and ratio > s.nis_high:
                detail = (
                    f"NIS per channel {ratio:.2f} over {s.nis_window:g} s (above {s.nis_high:g}): "
                    "the model does not explain the data"
                )
            elif flag[k]:  # steps.watch's other cause
                detail = (
                    f"mu0 {out[k, O_MU0]:.3g} held at a bound of its range [{s.mu0_min:g}, {s.mu0_max:g}] "
                    f"(NIS per channel {ratio:.2f}): the data push it beyond anything physical"
                )
            else:
                detail = (
                    f"NIS per channel {ratio:.2f} (below {s.nis_low:g}) and mu0 {out[k, O_MU0]:.3g} off the "
                    f"bounds of its range for {s.nis_window:g} s: consistent again"
                )
            event = "model_inconsistent" if flag[k] else "model_consistent"
            self.events.append(FilterEvent(float(t[k]), event, detail))
        self._inconsistent = last

    def _watch_drive(self, t: np.ndarray, out: np.ndarray) -> None:
        """An event when the currents stop (or start again) to fit the motor model."""
        flag = out[:, O_DETUNED] > 0.0  # NaN: not judged, tuned
        if not (flag != (self._detuned > 0.0)).any():
            return
        std = self.settings.detuned_torque_rel_std
        for k in np.flatnonzero(np.diff(np.concatenate([[self._detuned > 0.0], flag]))):
            if flag[k]:
                detail = (
                    f"the currents' error standing in the rotor flux's frame above "
                    f"{self.settings.nis_high - 1.0:g} per channel over {self.settings.nis_window:g} s: "
                    f"the motor model does not explain the drive; its torque trusted to {std:.0%} "
                    "(1 sigma)"
                )
            else:
                detail = "the currents fit the motor model again: the torque trusted as the rig file says"
            self.events.append(FilterEvent(float(t[k]), "drive_detuned" if flag[k] else "drive_tuned", detail))
        self._detuned = 1.0 if flag[-1] else 0.0

    def _watch_divergence(self, t: np.ndarray, out: np.ndarray, summary: tuple) -> None:
        hard, first_hard, beyond = summary[0], summary[1], summary[2]
        if hard:
            self.events.append(
                FilterEvent(float(t[first_hard]), "covariance_restart", f"{hard} restart(s) from the last sound state")
            )
        if self.monitor.degraded:
            # a sensor fault explains large innovations, and a restart would not cure them:
            # judge the filter again once the signals are sound
            self._tail.clear()
            return
        nis = out[:, O_NIS]
        self._tail.append((t, nis))
        while self._tail and self._tail[0][0][-1] < t[-1] - DIVERGENCE_WINDOW:
            self._tail.popleft()
        # judged only while the newest batch is itself beyond: a filter that has lost the plant
        # stays lost, and the common case costs one median of a batch
        if 2 * beyond <= len(nis):  # its median is not beyond (NaN counts)
            return
        tt = np.concatenate([b[0] for b in self._tail])
        inside = tt >= t[-1] - DIVERGENCE_WINDOW
        if t[-1] - tt[inside][0] >= 0.8 * DIVERGENCE_WINDOW:
            median = float(np.median(np.concatenate([b[1] for b in self._tail])[inside]))
            if not median <= DIVERGENCE_NIS:  # NaN too
                self.reinitialise(f"median NIS {median:.3g} over {DIVERGENCE_WINDOW * 1e3:.0f} ms")

    def _process(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        t = np.asarray(batch["t"], float)
        n = len(t)
        if n == 0:
            return np.empty((0, N_OUT))
        z, r, u, nan_rows, first, last = self._matrices(batch)
        self.nan_samples += nan_rows
        f = self.filter
        starting = not math.isfinite(self._last_t)
        if starting:
            first = max(first, 0)  # no sound row: the first, as before any row is sound
            f.initialise(z[first], counts=bool(self._counts))
            self._started_at = t[first]
            self._warm_until = t[first] + self.settings.warmup
        # the first row of a run starts the filter (no prediction), as in estimate_recording; the
        # friction restarts at the end of the warm-up, by time, so batches of any size end it alike
        out = f.run(z, r, u, t, continuing=not starting, friction_restart_at=None if self._warm else self._warm_until)
        if not self._warm:
            cold = t < self._warm_until - TIME_TOLERANCE
            restart = np.flatnonzero(~cold)
            if restart.size:  # the sample that restarts the friction (its priors) is held too
                cold[restart[0]] = True
            hold_unknown_while_warm(out, cold, self.settings.mu0_prior_std)
            self._warm = restart.size > 0
            if restart.size and not self.monitor.active:
                warm = restart[0] + 1
                narrow_by_episode(out[warm:], np.ascontiguousarray(t[warm:]), self._episode, self._episode_params)
        elif not self.monitor.active:  # a sensor at fault: its rows neither narrow nor join the fit
            narrow_by_episode(out, np.ascontiguousarray(t), self._episode, self._episode_params)
        self._last_t = t[-1]
        self.samples += n
        if last >= 0:
            self._last_z = z[last].copy()
        return out

    @property
    def conditions(self) -> np.ndarray:
        """Condition words of the last batch, one per sample."""
        return condition_words(self._codes)

    @property
    def certainty(self) -> np.ndarray:
        """Certainty words of the last batch's conditions (detect.CERTAINTIES), one per sample."""
        return certainty_words(self._certainty_codes)

    def condition_at(self, k: int) -> tuple[str, str]:
        """(condition, certainty) of sample k of the last batch."""
        return CONDITIONS[self._codes[k]], CERTAINTIES[self._certainty_codes[k]]

    def tested_at(self, k: int) -> tuple[float, float, float]:
        """The tested friction (low, high, its sample time; NaN: none yet) at sample k of the last batch."""
        row = self._tested[k]
        return float(row[0]), float(row[1]), float(row[2])

    def residual_ratio(self) -> float:
        """D of the filter's friction law (its estimate in the compact formulation)."""
        if self._d_index is None:
            names = self.filter.state_names
            self._d_index = names.index("logit_residual_ratio") if "logit_residual_ratio" in names else -1
        if self._d_index >= 0:
            return float(1.0 / (1.0 + math.exp(-self.filter.x[self._d_index])))
        return float(self.settings.residual_ratio)
