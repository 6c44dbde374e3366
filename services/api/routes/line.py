"""The line's low-adhesion map: the stretches vehicles found, from their placed alarms."""

from __future__ import annotations

import math

from fastapi import APIRouter

from services.api.deps import HubDep
from services.api.schemas import LineStretch

router = APIRouter(prefix="/line", tags=["line"])


def _number(x: float) -> float | None:
    return x if math.isfinite(x) else None


@router.get("", response_model=list[LineStretch])
def line(hub: HubDep) -> list[LineStretch]:
    """Stretches of low adhesion along the line (start and end in km, the friction found with
    its interval, which vehicles and axles found it and when), ordered by position."""
    return [LineStretch(start_km=s.start / 1000.0, end_km=s.end / 1000.0, mu=_number(s.mu), mu_low=_number(s.mu_low),
                        mu_high=_number(s.mu_high), vehicles=sorted({r.split("/")[0] for r in s.reporters}),
                        axles=list(s.reporters), first_t=s.first_t, last_t=s.last_t,
                        first_received=s.first_received, last_received=s.last_received, open=s.open)
            for s in hub.line]  # fmt: skip
