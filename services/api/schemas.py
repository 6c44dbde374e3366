"""The API's schemas, one per direction: what it returns (responses) and what it takes (Acknowledgement)."""

from __future__ import annotations

from pydantic import BaseModel


class Friction(BaseModel):
    vehicle: str
    axle: str
    t: float | None
    mu0: float | None
    mu0_std: float | None
    mu: float | None  # the friction at the slip velocity: the adhesion available where the wheel works
    mu_std: float | None
    condition: str
    certainty: str  # definite; uncertain: the word is a bound ("low" = low or very low); unknown
    shown: str  # the condition as a person reads it: "low (uncertain)"
    inconsistent: bool  # the innovations say the model does not explain the data: condition unknown
    age_s: float
    stale: bool
    degraded: bool  # a sensor fault or no roller speed: the condition is withheld
    faults: list[str]
    torque_limit: float | None  # N m, the re-adhesion limit in force (None: no limit or no control)


class AxleSummary(BaseModel):
    vehicle: str
    axle: str
    condition: str
    mu0: float | None
    age_s: float | None
    stale: bool


class EstimateRow(BaseModel):
    t: float | None
    mu0: float | None
    mu0_std: float | None
    mu: float | None
    creepage: float | None
    creep_force: float | None
    t_e: float | None
    t_load: float | None
    omega_roller: float | None
    condition: str | None
    mu_std: float | None = None
    certainty: str | None = None


class Gap(BaseModel):
    after: float  # s, the last estimate before the gap
    before: float  # s, the first estimate after it
    seconds: float


class History(BaseModel):
    vehicle: str
    axle: str
    estimates: list[EstimateRow]
    truncated: bool  # more rows matched than the limit returned: page on from the last t
    gaps: list[Gap]  # stretches without estimates (a service down, a source lost), never filled in


class Curve(BaseModel):
    vehicle: str
    axle: str
    points: list[tuple[float, float]]  # (creepage, creep force [N])
    mu0: float | None  # fitted to the points
    mu0_low: float | None
    mu0_high: float | None
    fitted: list[tuple[float, float]]  # the Polach curve of the fit


class Alarm(BaseModel):
    id: int
    vehicle: str
    axle: str
    t: float | None
    event: str
    condition: str
    received: float
    acknowledged: float | None  # Unix time of the acknowledgement
    acknowledged_note: str | None
    certainty: str | None = None  # of the condition that raised it (uncertain: low or very low)
    position: float | None = None  # m along the line, where a vehicle's axle met it
    mu_low: float | None = None  # the friction it found there, 2-sigma interval
    mu_high: float | None = None


class LineStretch(BaseModel):
    """A stretch of the line where vehicles found low adhesion (docs/VEHICLE.md)."""

    start_km: float
    end_km: float
    mu: float | None  # the friction found, the median over its reports
    mu_low: float | None  # the median of their 2-sigma intervals
    mu_high: float | None
    vehicles: list[str]
    axles: list[str]  # vehicle/axle
    first_t: float  # s, the vehicles' own time of the first report
    last_t: float
    first_received: float  # Unix time
    last_received: float
    open: bool  # an axle's alarm still in force: its end is where it last found low adhesion


class Acknowledgement(BaseModel):
    note: str = ""


class Event(BaseModel):
    vehicle: str
    axle: str
    t: float | None
    event: str  # sensor fault onset/clearance, reinitialised, covariance_restart, source_restart
    detail: str | None
    received: float


class Session(BaseModel):
    id: int
    vehicle: str
    started: float  # Unix time of its first stored estimate
    last: float  # Unix time of its last
    estimates: int
    axles: list[str]


class Health(BaseModel):
    status: str  # "ok" or "degraded" (then HTTP 503)
    problems: list[str]  # what is wrong, for a person
    axles: int
    stored_estimates: int
    pending_estimates: int  # received, waiting for the store
    store_errors: int
    dropped_estimates: int  # given up after too many waited for a failing store
    malformed_messages: int
    bus: bool
