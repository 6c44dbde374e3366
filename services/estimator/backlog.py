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
detected (docs/capacity.md).

The lag needs no clock shared with the source. A live source's sample time runs with the wall
clock, so ``clock - sample time`` is a constant plus the lag; the constant is taken whenever the
estimator has emptied its queue (it is then not behind), and the least value since. A recording
published as fast as the bus takes it runs ahead of the clock: its ``clock - sample time`` only
falls, its lag stays 0, and it is never shed.

An estimator still behind at its ladder's bottom rung serves fewer axles (:class:`Admission`):
shedding every axle's stale batches restarts every filter again and again, so that none is
served well, and a command computed that late is refused by its source as stale anyway (over
its ``max_age``, 0.1 s). Parked axles are kept in the books (their batches counted as shed), get
no estimate and no command, and their sources hold their drives' safe limits, as they do when
commands stop; the axles served keep fresh commands. They come back a few at a time once the
estimator keeps up.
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
        detail = (
            f"{self.batches} batches shed, samples from {self.first_t:.3f} to {self.last_t:.3f} s; "
            f"the filters started afresh"
        )
        self.batches = 0
        return detail


def shed_detail(lag: float, max_lag: float) -> str:
    return f"{lag:.2f} s behind the source, over the {max_lag:g} s allowed (max_lag): shedding the oldest batches"


# s behind the source beyond which an estimator takes the next rung down, by default (five
# batches of 10 ms: a live estimator that keeps up is within 20 ms at its p99); the service's
# step_down_lag sets it
LOWER_LAG = 0.05
CALM_SHARE = 0.4  # of that lag: a pass at most this far behind is calm ...
CALM_LAG = CALM_SHARE * LOWER_LAG  # ... 0.02 s by default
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


def work_rungs(
    estimate_rate: float, filter_rate: float | None, min_estimate_rate: float | None, min_filter_rate: float | None
) -> list[Rung]:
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
    lower_lag : s; LOWER_LAG or the service's step_down_lag, or a quarter of max_lag where that
        is less (the ladder goes first, shedding after). A pass within CALM_SHARE of it is calm."""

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
        if not lag <= CALM_SHARE * self.lower_lag:  # NaN too: not known to be calm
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


# An estimator at its least work parks axles where, over PARK_AFTER s, it shed PARK_SHED of the
# batches it took in (shedding restarts the filters: those axles are not served), or where every
# pass was over PARK_LAG behind and the lag fell by less than PARK_GAIN s a second: a command
# computed from samples older than 0.1 s is refused by its source as stale (the command gate's
# max_age, services/sources/base.py), so the estimator is then of no use to any axle's drive.
# Two seconds, not one: at 32 axles on a saturated 2-core machine a bad second (a stall, a burst
# of the other processes) sheds or lags that long and then passes, and parking a quarter of the
# axles for it cost them far more than the second did
PARK_AFTER = 2.0
PARK_SHED = 0.25
PARK_LAG = 0.1
PARK_GAIN = 0.1
# the axles kept on parking: PARK_HEADROOM of those the estimator's measured speed serves in
# real time (Pass), but PARK_KEEP of those served at least (its speed is measured while it sheds
# and starts filters afresh, which cost it more than serving) and one fewer at most
PARK_HEADROOM = 0.85
PARK_KEEP = 0.75
# s after a parking before another where the queue of the axles kept has not drained (a pass
# within PARK_LAG) by then; SETTLE where it has, and the evidence counts from the drain
DRAIN_WAIT = 4.0
ADMIT_SHARE = 0.125  # of the axles served, admitted again (one at least) after each calm


@dataclass
class Pass:
    """What one pass over the queue did for the axles served: batches taken and shed, wall time
    it took [s] and seconds of samples it estimated (summed over the axles)."""

    taken: int = 0
    shed: int = 0
    busy: float = 0.0
    estimated: float = 0.0


@dataclass
class Admission:
    """How many of its axles an estimator serves: all, or, once even its least work does not
    keep up (PARK_AFTER, above), the first ``limit`` of them in the order it came to serve them,
    so that those it serves keep fresh commands and unbroken filters. It keeps PARK_HEADROOM of
    the axles its speed over the last PARK_AFTER serves in real time (seconds of samples
    estimated per second of passes), and parks again only where that is still fewer than it
    serves (not while the queue of those it kept drains); after CALM_FOR of calm passes (within
    PARK_LAG, none shed) an eighth more come back (one at least, as many as its speed serves
    with the headroom at most), and an admission that has to be taken back soon after it was made
    is undone, with the next wait twice as long (as WorkLadder's steps up)."""

    limit: int | None = None  # the axles served; None: all
    _behind_since: float = field(init=False, default=math.nan)  # clock of the first pass in a run over PARK_LAG
    _behind_from: float = field(init=False, default=math.nan)  # s: that pass's lag
    _since: float = field(init=False, default=math.nan)  # clock of the window's first pass at least work
    _window: Pass = field(init=False, default_factory=Pass)  # its passes, summed
    _last: Pass | None = field(init=False, default=None)  # the last whole window's
    _changed_at: float = field(init=False, default=-math.inf)
    # since the last parking, a pass within PARK_LAG: the queue of the axles kept has drained
    _drained: bool = field(init=False, default=True)
    _calm_since: float = field(init=False, default=math.nan)
    _admitted_at: float = field(init=False, default=-math.inf)
    _before_admission: int = field(init=False, default=0)
    _wait: float = field(init=False, default=CALM_FOR)

    def served(self, axles: int) -> int:
        return axles if self.limit is None else min(self.limit, axles)

    def observe(self, now: float, lag: float, axles: int, least_work: bool, done: Pass | None = None) -> bool:
        """After a pass ``lag`` s behind (its most-behind axle served) at clock ``now`` [s] that
        did ``done`` (Pass) for the axles served, of an estimator with ``axles`` axles, at its
        least work or not: True if ``limit`` changed."""
        done = done or Pass()
        self._tally(now, done, least_work)
        behind = least_work and (lag > PARK_LAG or done.shed > 0)
        if behind:
            self._calm_since = math.nan
            stuck = self._not_catching_up(now, lag)  # (it follows every pass over PARK_LAG)
            # after a parking the queue of the axles kept drains first (its batches shed, its
            # lag over PARK_LAG): evidence from then on, or from DRAIN_WAIT on if it never drains
            settled = SETTLE if self._drained else DRAIN_WAIT
            if now - self._changed_at >= settled and (self._shedding() or stuck):
                return self._park(now, self.served(axles))
            return False
        if not self._drained:
            self._drained = True
            self._since, self._window, self._last = now, Pass(), None
        self._behind_since = math.nan
        if self.limit is None:
            if now - self._admitted_at > 4.0 * CALM_FOR_MAX:  # long with every axle served: a fresh start
                self._wait = CALM_FOR
            return False
        # calm, for the axles parked: within PARK_LAG, nothing shed (a machine this busy seldom
        # gives CALM_LAG for long), and its speed serves more than it does
        if not lag <= PARK_LAG:  # NaN too: not known to be calm
            self._calm_since = math.nan
            return False
        if math.isnan(self._calm_since):
            self._calm_since = now
        served = self.served(axles)
        fits = PARK_HEADROOM * self.capacity()
        if now - self._calm_since < self._wait or fits < served + 1:
            return False
        self._before_admission = served
        more = served + max(1, math.ceil(ADMIT_SHARE * served))
        if math.isfinite(fits):
            more = min(more, math.floor(fits))
        self.limit = None if more >= axles else more
        self._admitted_at = self._changed_at = self._calm_since = now
        return True

    def _tally(self, now: float, done: Pass, least_work: bool) -> None:
        """The passes at least work, by windows of PARK_AFTER s."""
        if not least_work:
            self._since, self._window = math.nan, Pass()
            return
        if math.isnan(self._since):
            self._since = now
        w = self._window
        w.taken += done.taken
        w.shed += done.shed
        w.busy += done.busy
        w.estimated += done.estimated
        if now - self._since >= PARK_AFTER:
            self._last, self._since, self._window = w, now, Pass()

    def _shedding(self) -> bool:
        last = self._last
        return last is not None and last.taken > 0 and last.shed >= PARK_SHED * last.taken

    def capacity(self) -> float:
        """The axles the estimator serves in real time at the speed of the last whole window at
        least work (inf: not known)."""
        last = self._last
        if last is None or last.busy <= 0.0:
            return math.inf
        return last.estimated / last.busy

    def _not_catching_up(self, now: float, lag: float) -> bool:
        if not lag > PARK_LAG:
            return False
        if math.isnan(self._behind_since):
            self._behind_since, self._behind_from = now, lag
        span = now - self._behind_since
        if span < PARK_AFTER:
            return False
        if self._behind_from - lag >= PARK_GAIN * span:  # catching up: judged again from here
            self._behind_since, self._behind_from = now, lag
            return False
        return True

    def _park(self, now: float, served: int) -> bool:
        fits = PARK_HEADROOM * self.capacity()
        if served <= 1 or fits >= served:  # it serves these in real time: their queue drains
            return False
        if now - self._admitted_at < 2.0 * self._wait and self._before_admission < served:
            keep = self._before_admission  # the last admission did not hold: undone
            self._wait = min(2.0 * self._wait, CALM_FOR_MAX)
        else:
            keep = min(served - 1, max(math.ceil(PARK_KEEP * served), math.floor(fits)))
        self.limit = keep
        self._changed_at = now
        self._drained = False
        # the next parking needs another PARK_AFTER of evidence, of the axles served now
        self._behind_since = math.nan
        self._since, self._window, self._last = now, Pass(), None
        return True


def parking_detail(served: int, axles: int, parked: bool, lag: float | None, work: str) -> str:
    """An axle's event as it is parked (``lag`` s behind the source; None: an axle new to an
    estimator that serves no more) or admitted again."""
    if not parked:
        return f"serving {served} of {axles} axles again: the estimator keeps up; this axle's filter starts afresh"
    why = "an axle new to an estimator at its limit" if lag is None else f"{lag:.2f} s behind the source at {work}"
    return (
        f"serving {served} of {axles} axles ({why}): this axle's samples are counted but not estimated, and it "
        f"gets no command: its source holds the drive's safe limit"
    )
