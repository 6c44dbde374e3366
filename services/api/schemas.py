"""The API's schemas, one per direction: what it returns (responses) and what it takes (Acknowledgement)."""

from __future__ import annotations

from pydantic import BaseModel, Field

WORDS = (
    "dry, wet, low, very_low: the whole interval of mu0 lies in that band; at_least_wet (wet or dry), "
    "at_least_low, wet_or_low, low_or_very_low, at_most_wet: the interval spans those bands and excludes "
    "the others; unknown: no measurement, a sensor fault, or nothing excluded (an inconsistent model "
    "says only what the force in use proves)"
)


def _f(description: str, **kw):
    return Field(description=description, **kw)


class Friction(BaseModel):
    """An axle's friction now, interval-first: what the data prove, and a word for what they exclude."""

    vehicle: str
    axle: str
    t: float | None = _f("sample time of the estimate [s]")
    mu_used: float | None = _f(
        "the adhesion in use, |F| / F_N: the creep force over the normal force [-]; "
        "mu0 is at least this while the wheel adheres and as it slips"
    )
    mu_used_std: float | None = _f("standard deviation of mu_used from the torque scale and the normal force [-]")
    mu0_low: float | None = _f(
        "low end of mu0's published 2-sigma interval [-], never below what mu_used proves; null: nothing measured"
    )
    mu0_high: float | None = _f(
        "high end of mu0's 2-sigma interval [-]; null: nothing bounds it above (the contact has not been tested)"
    )
    mu0: float | None = _f("the interval's geometric middle [-]; null where either end is")
    log_mu0_std: float | None = _f(
        "standard deviation of ln mu0 [-]: the interval is mu0 e^(+-2 log_mu0_std) before mu_used raises its low end"
    )
    tested_low: float | None = _f(
        "the tested friction: the last interval narrow enough to name the contact, its low end [-] (null: never tested)"
    )
    tested_high: float | None = _f("the tested friction's high end [-]")
    tested_age_s: float | None = _f("time since the contact was tested [s] (sample time, plus the estimate's age)")
    tested_distance_m: float | None = _f("distance run since the contact was tested [m] (a vehicle's)")
    mu: float | None = _f("friction at the slip velocity: the adhesion available where the wheel works [-]")
    mu_std: float | None = _f("its standard deviation [-]")
    condition: str = _f(WORDS)
    certainty: str = _f("definite: one band; uncertain: a range of bands (the word says which); unknown")
    shown: str = _f('the condition as a person reads it: "wet or dry" for at_least_wet')
    inconsistent: bool = _f(
        "the innovations say the model does not explain the data: mu0_low the bound of use alone, mu0_high null"
    )
    detuned: bool = _f(
        "the motor currents misfit the drive's model while the speeds fit: the torque, and so "
        "mu_used and the interval, trusted to the detuned drive's wider sigma"
    )
    age_s: float = _f("time since the API received the estimate [s]")
    stale: bool = _f("older than the API's stale limit: the condition is reported unknown")
    degraded: bool = _f("a sensor fault or no roller speed: the condition is withheld")
    faults: list[str] = _f("active sensor faults")
    torque_limit: float | None = _f("the re-adhesion limit in force [N m] (null: no limit or no control)")


class AxleSummary(BaseModel):
    vehicle: str
    axle: str
    condition: str = _f(WORDS)
    mu0: float | None = _f("middle of mu0's interval [-] (null where it is not bounded above)")
    age_s: float | None = _f("seconds since the API received its latest estimate [s]")
    stale: bool = _f("older than the API's stale limit: its condition is reported unknown")


class EstimateRow(BaseModel):
    """One stored estimate (the units and meanings of Friction's fields of the same names)."""

    t: float | None = _f("sample time [s]")
    mu0: float | None = _f("middle of mu0's interval [-]")
    mu: float | None = _f("friction at the slip velocity [-]")
    creepage: float | None = _f("creepage [-]")
    creep_force: float | None = _f("creep force at one contact [N]")
    t_e: float | None = _f("electric torque [N m]")
    t_load: float | None = _f("load torque [N m]")
    omega_roller: float | None = _f("roller speed [rad/s]")
    condition: str | None = _f(WORDS)
    mu_std: float | None = _f("standard deviation of mu [-]", default=None)
    certainty: str | None = _f("definite, uncertain or unknown (as Friction's)", default=None)
    log_mu0_std: float | None = _f("standard deviation of ln mu0 [-]", default=None)
    mu0_low: float | None = _f("low end of mu0's 2-sigma interval [-]", default=None)
    mu0_high: float | None = _f("high end of mu0's 2-sigma interval [-] (null: unbounded)", default=None)
    mu_used: float | None = _f("the adhesion in use, |F| / F_N [-]", default=None)
    mu_used_std: float | None = _f("its standard deviation [-]", default=None)
    tested_low: float | None = _f("the tested friction's low end [-]", default=None)
    tested_high: float | None = _f("the tested friction's high end [-]", default=None)
    tested_age: float | None = _f("sample time since the contact was tested [s]", default=None)


class Gap(BaseModel):
    after: float = _f("sample time of the last estimate before the gap [s]")
    before: float = _f("sample time of the first estimate after it [s]")
    seconds: float = _f("its length [s]")


class History(BaseModel):
    vehicle: str
    axle: str
    estimates: list[EstimateRow]
    truncated: bool = _f("more rows matched than the limit returned: page on from the last t")
    gaps: list[Gap] = _f("stretches without estimates (a service down, a source lost), never filled in")


class Curve(BaseModel):
    vehicle: str
    axle: str
    points: list[tuple[float, float]] = _f("(creepage [-], creep force at one contact [N]) points, newest last")
    mu0: float | None = _f("mu0 of Polach's curve fitted to the points [-]")
    mu0_low: float | None = _f("its interval's low end [-]")
    mu0_high: float | None = _f("its interval's high end [-]")
    fitted: list[tuple[float, float]] = _f("the fitted curve: (creepage [-], creep force [N])")


class Alarm(BaseModel):
    id: int
    vehicle: str
    axle: str
    t: float | None = _f("sample time of the onset or clearance [s]")
    event: str = _f("onset (every band the interval admits is a low-adhesion one) or clearance (none is)")
    condition: str = _f("the word at the onset, or what the interval shows at the clearance: " + WORDS)
    received: float = _f("Unix time the API received it [s]")
    acknowledged: float | None = _f("Unix time of the acknowledgement [s]")
    acknowledged_note: str | None = None
    certainty: str | None = _f("of the condition: definite (one band) or uncertain (a range)", default=None)
    position: float | None = _f("where a vehicle's axle met it, along the line [m]", default=None)
    mu_low: float | None = _f("the friction it found there: its 2-sigma interval's low end [-]", default=None)
    mu_high: float | None = _f("and high end [-]", default=None)


class LineStretch(BaseModel):
    """A stretch of the line where vehicles found low adhesion (docs/VEHICLE.md)."""

    start_km: float = _f("where it begins [km]")
    end_km: float = _f("where it ends [km]")
    mu: float | None = _f("the friction found: the median over its reports [-]")
    mu_low: float | None = _f("the median of their 2-sigma intervals' low ends [-]")
    mu_high: float | None = _f("and of their high ends [-]")
    vehicles: list[str]
    axles: list[str] = _f("vehicle/axle of each report")
    first_t: float = _f("the vehicles' own time of the first report [s]")
    last_t: float = _f("and of the last [s]")
    first_received: float = _f("Unix time the API received the first report [s]")
    last_received: float = _f("and the last [s]")
    open: bool = _f("an axle's alarm still in force: its end is where it last found low adhesion")


class Acknowledgement(BaseModel):
    note: str = _f("a note kept with the acknowledgement (its first 500 characters)", default="")


class Event(BaseModel):
    vehicle: str
    axle: str
    t: float | None = _f("sample time [s] (null: not tied to a sample)")
    event: str = _f(
        "sensor fault onset/clearance, reinitialised, covariance_restart, source_restart, "
        "command_lapse, sequence_jump, foreign_limit_write, service_restart ..."
    )
    detail: str | None = _f("what happened, for a person")
    received: float = _f("Unix time the API received it [s]")


class Session(BaseModel):
    id: int
    vehicle: str
    started: float = _f("Unix time of its first stored estimate [s]")
    last: float = _f("Unix time of its last [s]")
    started_utc: str = _f("the same as ISO 8601, UTC", default="")
    last_utc: str = _f("the same as ISO 8601, UTC", default="")
    estimates: int
    axles: list[str]


class Health(BaseModel):
    status: str = _f('"ok", or "degraded" (then HTTP 503)')
    problems: list[str] = _f("what is wrong, for a person")
    axles: int
    stored_estimates: int
    pending_estimates: int = _f("received, waiting for the store")
    store_errors: int
    dropped_estimates: int = _f("given up after too many waited for a failing store")
    malformed_messages: int = _f("bus messages refused by the codec (counted, dropped)")
    unauthenticated_messages: int = Field(
        0, description="bus messages refused for want of the run's tag (neither stored nor shown)"
    )
    evicted_streams: int = Field(0, description="live streams ended because their client stopped reading")
    bus: bool
    authenticated: bool = Field(False, description="the bus's messages are checked against the run's key")
