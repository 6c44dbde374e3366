"""The estimator service's settings."""

from __future__ import annotations

from dataclasses import dataclass, field

from adhesion.detect import ConditionSettings
from adhesion.estimators import EstimatorSettings
from adhesion.readhesion import ReadhesionSettings
from services.bus.auth import BusKey
from services.estimator.work import EstimatorWork

STATUS_PERIOD = 0.5  # s of sample time between status messages of an axle


@dataclass
class EstimatorServiceConfig(EstimatorWork):
    """The estimator service's settings: its work (:class:`EstimatorWork`, the settings it takes
    on its command line) and what it serves, with the filters' and the controller's."""

    vehicle: str = "*"  # a vehicle name, or * for all (unless axles says which)
    # Zenoh key expressions of the axles this estimator serves (adhesion/<vehicle>/<axle>, with
    # wildcards: adhesion/train7/*, adhesion/*/axle1); empty: every axle of ``vehicle``
    axles: tuple[str, ...] = ()
    shard: tuple[int, int] | None = None  # (i, n): only the axles whose name hashes to i of n
    identity: str = "estimator"  # issuer written into commands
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
