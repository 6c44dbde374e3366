"""How far behind its axles' samples an estimator runs, and which queued batches it sheds.

An estimator that cannot keep up builds a queue, and every command it then computes is from
samples older than a source takes (its ``max_age``): the drive already runs on its own safe
limit, and working through the queue only delays the first fresh command. Past ``max_lag`` the
oldest batches are shed, counted and announced, down to those within FRESH_SHARE of it, and the
filter starts afresh on what is kept.

Before it sheds, an estimator that falls behind steps its filters more slowly
(:class:`FilterRateLadder`): a filter step at 1 kHz costs about half of one at 2 kHz, and loses
no sample (each step takes the samples since the last as a block), where shedding loses them all
and starts the filters afresh. Its estimates are then those of docs/filter_rate.json's 1 kHz
rows: mu0 within 0.0035 RMS of 2 kHz's on the model-plant and mismatch cases.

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


# s behind the source beyond which an estimator steps its filters at half the rate (five
# batches of 10 ms: a live estimator that keeps up is within 20 ms at its p99)
LOWER_LAG = 0.05
CALM_LAG = 0.02  # s: a pass at most this far behind is calm
CALM_FOR = 5.0  # s of calm passes before the rate steps back up one rung ...
CALM_FOR_MAX = 80.0  # ... twice as long each time a step up had to be taken back, up to this
SETTLE = 1.0  # s after a step down before another: the queue takes that long to tell


@dataclass
class FilterRateLadder:
    """The filter rate of an estimator's axles against how far behind it runs: halved (down to
    ``floor``) when a pass is over ``lower_lag`` behind, doubled back (up to ``top``) after
    CALM_FOR of calm passes, and that wait doubled each time the rate had to come down again soon
    after it went up, so that an estimator at its limit does not see-saw.

    top, floor : Hz, the configured filter rate and the least one.
    lower_lag : s; LOWER_LAG, or a quarter of max_lag where that is less (the ladder goes
        first, shedding after)."""

    top: float
    floor: float
    lower_lag: float = LOWER_LAG
    rate: float = field(init=False)
    _calm_since: float = field(init=False, default=math.nan)  # clock of the first calm pass in a run of them
    _lowered_at: float = field(init=False, default=-math.inf)
    _raised_at: float = field(init=False, default=-math.inf)
    _wait: float = field(init=False, default=CALM_FOR)

    def __post_init__(self) -> None:
        if not 0.0 < self.floor <= self.top:
            raise ValueError(f"min_filter_rate {self.floor:g} Hz: above 0 and at most the filter rate {self.top:g} Hz")
        self.rate = self.top

    def observe(self, now: float, lag: float) -> float | None:
        """The filter rate [Hz] to step at after a pass ``lag`` s behind (its most-behind axle) at
        clock ``now`` [s]; None: unchanged."""
        if not lag <= CALM_LAG:  # NaN too: not known to be calm
            self._calm_since = math.nan
            if lag > self.lower_lag and self.rate > self.floor and now - self._lowered_at >= SETTLE:
                if now - self._raised_at < 2.0 * self._wait:  # the step up did not hold
                    self._wait = min(2.0 * self._wait, CALM_FOR_MAX)
                self.rate = max(self.floor, 0.5 * self.rate)
                self._lowered_at = now
                return self.rate
            return None
        if math.isnan(self._calm_since):
            self._calm_since = now
        if self.rate >= self.top:
            if now - self._raised_at > 4.0 * CALM_FOR_MAX:  # long at the top: a fresh start
                self._wait = CALM_FOR
            return None
        if now - self._calm_since < self._wait:
            return None
        self.rate = min(self.top, 2.0 * self.rate)
        self._raised_at = self._calm_since = now
        return self.rate


def ladder_detail(rate: float, previous: float, lag: float | None) -> str:
    if lag is None:
        return f"the filter steps at {rate:g} Hz again (from {previous:g} Hz): the estimator keeps up"
    return (f"{lag:.3f} s behind the source: the filter steps at {rate:g} Hz (from {previous:g} Hz), "
            f"each step on the samples since the last, to keep up")  # fmt: skip
