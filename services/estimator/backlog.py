"""How far behind its axles' samples an estimator runs, and which queued batches it sheds.

An estimator that cannot keep up builds a queue, and every command it then computes is from
samples older than a source takes (its ``max_age``): the drive already runs on its own safe
limit, and working through the queue only delays the first fresh command. Past ``max_lag`` the
oldest batches are shed, counted and announced, down to those within FRESH_SHARE of it, and the
filter starts afresh on what is kept.

Before it sheds, an estimator that falls behind does less for each axle (:class:`WorkLadder`):
first it publishes fewer estimates (25 Hz, not 100: the filter runs on every sample as before,
and the bus, the router and the store carry a quarter of the messages), then its filters step at
half the rate (a step at 1 kHz costs about half of one at 2 kHz, and loses no sample: each takes
the samples since the last as a block), where shedding loses them all and starts the filters
afresh. At 1 kHz the estimates are those of benchmarks/filter_rate.py's 1 kHz rows: mu0 within
0.0035 RMS of 2 kHz's on the model-plant and mismatch cases, but the oil patch's slip not
detected (README, Capacity).

The lag needs no clock shared with the source. A live source's sample time runs with the wall
clock, so ``clock - sample time`` is a constant plus the lag; the constant is taken whenever the
estimator has emptied its queue (it is then not behind), and the least value since. A recording
published as fast as the bus takes it runs ahead of the clock: its ``clock - sample time`` only
falls, its lag stays 0, and it is never shed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# once shedding, batches are shed down to those this share of max_lag behind at most: a
# queue worked through from just under max_lag would keep every command stale for that long
FRESH_SHARE = 0.1


@dataclass
class LagClock:
    """One axle's lag behind its source: (clock - sample time) against its least value since the
    estimator last emptied its queue."""

    offset: float = math.inf  # s: the least (clock - sample time) seen; inf: none yet
    last_t: float = -math.inf  # s: the newest sample time seen
    shedding: bool = False  # every batch of the last pass was shed: the queue holds newer ones

    def lag(self, now: float, t_end: float) -> float:
        """s behind the source of a batch whose last sample is at t_end, taken at clock ``now``
        [s]; 0 before anything is known, and for a batch whose times went back (a new run)."""
        if not math.isfinite(self.offset) or t_end < self.last_t:
            return 0.0
        return max(0.0, (now - t_end) - self.offset)

    def seen(self, now: float, t_end: float) -> None:
        if t_end < self.last_t:  # the source started again: its times say nothing of the old ones
            self.offset = math.inf
        self.offset = min(self.offset, now - t_end)
        self.last_t = t_end

    def caught_up(self, now: float) -> None:
        """The queue is empty: the newest batch is as fresh as the source makes them."""
        if math.isfinite(self.last_t):
            self.offset = now - self.last_t

    def stale(self, t_ends: list[float], now: float, max_lag: float, more_queued: bool) -> tuple[int, float]:
        """(how many of the oldest of these batches to shed, the lag of the first [s]), the batches
        given by their last sample times in the order they came, taken at clock ``now``. None
        while the first is within max_lag (<= 0: never); then down to FRESH_SHARE of it. The
        newest is kept unless ``more_queued`` (newer ones wait in the queue)."""
        lags = []
        for t_end in t_ends:
            lags.append(self.lag(now, t_end))
            self.seen(now, t_end)
        if max_lag <= 0.0 or not lags:
            return 0, lags[0] if lags else 0.0
        limit = FRESH_SHARE * max_lag if self.shedding else max_lag
        n = 0
        while n < len(lags) and lags[n] > limit:
            n += 1
            limit = FRESH_SHARE * max_lag
        if n == len(lags) and not more_queued:
            n -= 1  # the newest there is: estimated, however late
        self.shedding = n > 0 and n == len(lags)
        return n, lags[0]


@dataclass
class ShedRun:
    """A run of one axle's shed batches, from the first to the next batch estimated."""

    batches: int = 0
    first_t: float = math.nan  # s: the first sample shed ...
    last_t: float = math.nan  # ... and the last

    def add(self, batches: list) -> bool:
        """These batches (SampleBatch, in order) shed; True if they begin a run (the time to say so)."""
        if not batches:
            return False
        first = self.batches == 0
        if first:
            self.first_t = float(batches[0].columns["t"][0])
        self.batches += len(batches)
        self.last_t = float(batches[-1].columns["t"][-1])
        return first

    def end(self) -> str | None:
        """What was shed, if a run ends here (an event's detail), and a new run after it."""
        if not self.batches:
            return None
        detail = (f"{self.batches} batches shed, samples from {self.first_t:.3f} to {self.last_t:.3f} s; "
                  f"the filters started afresh")  # fmt: skip
        self.batches = 0
        return detail


def shed_detail(lag: float, max_lag: float) -> str:
    return f"{lag:.2f} s behind the source, over the {max_lag:g} s allowed (max_lag): shedding the oldest batches"


# s behind the source beyond which an estimator takes the next rung down (five batches of 10
# ms: a live estimator that keeps up is within 20 ms at its p99)
LOWER_LAG = 0.05
CALM_LAG = 0.02  # s: a pass at most this far behind is calm
CALM_FOR = 5.0  # s of calm passes before the ladder steps back up one rung ...
CALM_FOR_MAX = 80.0  # ... twice as long each time a step up had to be taken back, up to this
SETTLE = 1.0  # s after a step down before another: the queue takes that long to tell
LOW_ESTIMATE_RATE = 25.0  # Hz: the estimates of an estimator short of time (its first rung down)


@dataclass(frozen=True)
class Rung:
    """What an estimator does for each axle: estimates published a second, filter steps a
    second (None: every sample)."""

    estimate_rate: float
    filter_rate: float | None

    def describe(self) -> str:
        steps = "every sample" if self.filter_rate is None else f"{self.filter_rate:g} Hz"
        return f"estimates at {self.estimate_rate:g} Hz, the filter at {steps}"


def work_rungs(estimate_rate: float, filter_rate: float | None, min_estimate_rate: float | None,
               min_filter_rate: float | None) -> list[Rung]:  # fmt: skip
    """The rungs from the configured work down: first fewer estimates (down to
    ``min_estimate_rate``: what costs the estimates nothing but their rate, and the bus and the
    store the most), then the filter rate halved down to ``min_filter_rate`` (what costs some
    accuracy). None (or a floor at or above the rate) leaves that rate as it is."""
    rungs = [Rung(estimate_rate, filter_rate)]
    if min_estimate_rate and min_estimate_rate < estimate_rate:
        rungs.append(Rung(min_estimate_rate, filter_rate))
    if filter_rate and min_filter_rate:
        rate = filter_rate
        while rate * 0.5 >= min_filter_rate * (1.0 - 1e-9):
            rate *= 0.5
            rungs.append(Rung(rungs[-1].estimate_rate, rate))
    return rungs


@dataclass
class WorkLadder:
    """The work of an estimator's axles against how far behind it runs: one rung down (fewer
    estimates, then half the filter rate) when a pass is over ``lower_lag`` behind, one back up
    after CALM_FOR of calm passes, and that wait doubled each time the ladder had to come down
    again soon after it went up, so that an estimator at its limit does not see-saw.

    rungs : work_rungs, the first the configured work.
    lower_lag : s; LOWER_LAG, or a quarter of max_lag where that is less (the ladder goes
        first, shedding after)."""

    rungs: list[Rung]
    lower_lag: float = LOWER_LAG
    level: int = field(init=False, default=0)  # the rung in use
    _calm_since: float = field(init=False, default=math.nan)  # clock of the first calm pass in a run of them
    _lowered_at: float = field(init=False, default=-math.inf)
    _raised_at: float = field(init=False, default=-math.inf)
    _wait: float = field(init=False, default=CALM_FOR)

    @property
    def rung(self) -> Rung:
        return self.rungs[self.level]

    def observe(self, now: float, lag: float) -> Rung | None:
        """The rung to work on after a pass ``lag`` s behind (its most-behind axle) at clock
        ``now`` [s]; None: unchanged."""
        if not lag <= CALM_LAG:  # NaN too: not known to be calm
            self._calm_since = math.nan
            if lag > self.lower_lag and self.level + 1 < len(self.rungs) and now - self._lowered_at >= SETTLE:
                if now - self._raised_at < 2.0 * self._wait:  # the step up did not hold
                    self._wait = min(2.0 * self._wait, CALM_FOR_MAX)
                self.level += 1
                self._lowered_at = now
                return self.rung
            return None
        if math.isnan(self._calm_since):
            self._calm_since = now
        if self.level == 0:
            if now - self._raised_at > 4.0 * CALM_FOR_MAX:  # long at the top: a fresh start
                self._wait = CALM_FOR
            return None
        if now - self._calm_since < self._wait:
            return None
        self.level -= 1
        self._raised_at = self._calm_since = now
        return self.rung


def ladder_detail(rung: Rung, previous: Rung, lag: float | None) -> str:
    if lag is None:
        return f"{rung.describe()} again (from {previous.describe()}): the estimator keeps up"
    return f"{lag:.3f} s behind the source: {rung.describe()} (from {previous.describe()}), to keep up"
