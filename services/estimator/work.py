"""The estimator service's work: how often it publishes, how far it may fall behind and how it
steps its work down. Declared once (services.options.setting): each is a field, a command-line
option of ``adhesion estimate`` and, where marked, one ``adhesion up`` passes on. This module
loads no filter, so ``up`` parses them without loading the estimators."""

from __future__ import annotations

from dataclasses import dataclass

from services.estimator.backlog import LOW_ESTIMATE_RATE, LOWER_LAG
from services.options import setting


@dataclass
class EstimatorWork:
    """The settings of the estimator's work; to add one, add a field here (its option follows)."""

    estimate_rate: float = setting(
        100.0,
        "estimates published a second per axle; the commands follow every batch whatever this is",
        unit="Hz",
        ge=0.1,
        le=10_000.0,
        up=True,
    )
    max_lag: float = setting(
        1.0,
        "seconds an axle's samples may queue behind its source before the oldest are "
        "shed, with an event (0: never, every batch of every axle estimated at the configured "
        "rates however late, for a replay that must lose nothing)",
        unit="s",
        ge=0.0,
        le=3600.0,
    )
    # the least estimate rate and filter rate an estimator behind its sources steps down to, in
    # that order, before it sheds (backlog.WorkLadder); None or at least the configured rate: never
    min_estimate_rate: float | None = setting(
        LOW_ESTIMATE_RATE,
        "the estimate rate an estimator behind its sources steps down to first (at least --estimate-rate: never)",
        unit="Hz",
        gt=0.0,
        le=1.0e6,
        off=0.0,
    )
    min_filter_rate: float | None = setting(
        1000.0,
        "the least filter rate it then steps down to, halving, before it sheds (at least --filter-rate: never)",
        unit="Hz",
        gt=0.0,
        le=1.0e6,
        off=0.0,
    )
    # the latency the ladder defends; the lower, the sooner the filter slows down
    step_down_lag: float = setting(
        LOWER_LAG,
        "seconds a pass may run behind its sources before the work steps "
        "down a rung: the latency it defends, at the cost of a slower filter sooner (a "
        "quarter of --max-lag at most)",
        unit="s",
        ge=0.001,
        le=3600.0,
        up=True,
    )
    # at its least work and still behind, serve fewer axles (backlog.Admission) rather than shed
    # every axle's stale batches; never with max_lag 0
    park_axles: bool = setting(
        True,
        "serve every axle however far behind, rather than park some (their sources "
        "holding their drives' safe limits) once the least work is not enough to keep up",
        flag="--no-parking",
    )
    control: bool = setting(True, "estimate only, publish no torque limits", flag="--no-control")
