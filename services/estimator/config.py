"""The estimator service's settings."""

from __future__ import annotations

from dataclasses import dataclass, field

from adhesion.detect import ConditionSettings
from adhesion.estimators import EstimatorSettings
from adhesion.readhesion import ReadhesionSettings
from services.bus.auth import BusKey
from services.estimator.backlog import LOW_ESTIMATE_RATE, LOWER_LAG

STATUS_PERIOD = 0.5  # s of sample time between status messages of an axle


@dataclass
class EstimatorServiceConfig:
    vehicle: str = "*"  # a vehicle name, or * for all (unless axles says which)
    # Zenoh key expressions of the axles this estimator serves (adhesion/<vehicle>/<axle>, with
    # wildcards: adhesion/train7/*, adhesion/*/axle1); empty: every axle of ``vehicle``
    axles: tuple[str, ...] = ()
    shard: tuple[int, int] | None = None  # (i, n): only the axles whose name hashes to i of n
    identity: str = "estimator"  # issuer written into commands
    estimate_rate: float = 100.0  # Hz of published estimates
    # s an axle's batches may queue behind its source before the oldest are shed (backlog.py);
    # 0: never (every batch estimated, however late)
    max_lag: float = 1.0
    # Hz: the least estimate rate and filter rate an estimator behind its sources steps down to,
    # in that order, before it sheds (backlog.WorkLadder); None or at least the configured rate:
    # never stepped down
    min_estimate_rate: float | None = LOW_ESTIMATE_RATE
    min_filter_rate: float | None = 1000.0
    # s a pass may run behind its sources before the ladder lowers the work (a quarter of max_lag
    # at most): the latency the ladder defends; the lower, the sooner the filter slows down
    step_down_lag: float = LOWER_LAG
    # at its least work and still behind, serve fewer axles (backlog.Admission) rather than shed
    # every axle's stale batches; never with max_lag 0
    park_axles: bool = True
    control: bool = True  # publish torque-limit commands
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    conditions: ConditionSettings = field(default_factory=ConditionSettings)
    readhesion: ReadhesionSettings = field(default_factory=ReadhesionSettings)
    # the run's key: what the estimator publishes is signed with it and sample batches without its tag
    # are refused; without it nothing is checked or signed, and the sources refuse its commands
    bus_key: BusKey | None = None
    ready_file: str | None = None  # written once the kernels are loaded and the samples subscribed
    # a vehicle scenario whose line (gradient profile) and start are a vehicle's route knowledge
    # (docs/VEHICLE.md); None: level track, the position from GPS
    vehicle_route: str | None = None
