"""The axles: a summary of each, an axle's friction now, its history and its creep curve."""

from __future__ import annotations

import math
import time
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query

from adhesion.detect import shown
from adhesion.identify import curve_of_points
from services.api.deps import HubDep, RigDep, find_axle
from services.api.schemas import AxleSummary, Curve, EstimateRow, Friction, Gap, History
from services.api.settings import GAP_AFTER, STALE_AFTER

router = APIRouter(prefix="/axles", tags=["axles"])
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such axle (or, for friction, no estimate since the API started)"}
}


@router.get("", response_model=list[AxleSummary])
def axles(hub: HubDep) -> list[AxleSummary]:
    now = time.time()
    out = []
    for key in sorted(set(hub.latest) | set(hub.store.axles())):
        msg = hub.latest.get(key)
        age = max(0.0, now - hub.received_at[key]) if key in hub.received_at else None  # a clock read first
        out.append(
            AxleSummary(
                vehicle=key[0],
                axle=key[1],
                condition=msg["condition"] if msg else "unknown",
                mu0=msg["mu0"] if msg else None,
                age_s=age,
                stale=age is None or age > STALE_AFTER,
            )
        )
    return out


@router.get("/{axle}/friction", response_model=Friction, responses=NOT_FOUND)
def friction(hub: HubDep, axle: str, vehicle: str | None = None) -> Friction:
    key = find_axle(hub, axle, vehicle)
    msg = hub.latest.get(key)
    if msg is None:
        raise HTTPException(404, f"axle {axle!r} has no estimate since the API started; see its history")
    age = max(0.0, time.time() - hub.received_at[key])  # received on another thread after the clock read
    stale = age > STALE_AFTER
    condition = "unknown" if stale else msg["condition"]
    certainty = "unknown" if condition == "unknown" else msg.get("certainty", "definite")
    tested_age = msg.get("tested_age")
    return Friction(vehicle=key[0], axle=key[1], t=msg["t"], mu_used=msg.get("mu_used"),
                    mu_used_std=msg.get("mu_used_std"), mu0_low=msg.get("mu0_low"), mu0_high=msg.get("mu0_high"),
                    mu0=msg["mu0"], log_mu0_std=msg.get("log_mu0_std"), tested_low=msg.get("tested_low"),
                    tested_high=msg.get("tested_high"), tested_age_s=None if tested_age is None else tested_age + age,
                    tested_distance_m=msg.get("tested_distance"),
                    mu=msg.get("mu"), mu_std=msg.get("mu_std"), condition=condition, certainty=certainty,
                    shown=shown(condition, certainty), inconsistent=bool(msg.get("inconsistent", False)),
                    detuned=bool(msg.get("detuned", False)), age_s=age, stale=stale,
                    degraded=bool(msg.get("degraded", False)), faults=list(msg.get("faults") or []),
                    torque_limit=msg.get("torque_limit"))  # fmt: skip


@router.get("/{axle}/history", response_model=History, responses=NOT_FOUND)
def history(
    hub: HubDep,
    axle: str,
    vehicle: str | None = None,
    start: Annotated[float | None, Query(description="from this estimate time [s]")] = None,
    end: Annotated[float | None, Query(description="to this estimate time [s]")] = None,
    limit: Annotated[int, Query(ge=1, le=10_000, description="rows at most (page with start)")] = 1000,
    session: Annotated[int | None, Query(ge=1, le=2**62, description="of this session only (see /sessions)")] = None,
) -> History:
    for name, value in (("start", start), ("end", end)):
        if value is not None and not math.isfinite(value):
            raise HTTPException(422, [{"type": "finite_number", "loc": ["query", name],
                                       "msg": f"{name} must be a finite time", "input": str(value)}])  # fmt: skip
    start = -math.inf if start is None else start
    end = math.inf if end is None else end
    if not start <= end:
        # shaped as FastAPI's own validation errors, as the OpenAPI document promises
        raise HTTPException(422, [{"type": "value_error", "loc": ["query", "end"],
                                   "msg": "end must not be before start", "input": str(end)}])  # fmt: skip
    key = find_axle(hub, axle, vehicle)
    rows, truncated = hub.store.history(key[0], key[1], start, end, limit, session)
    times = np.array([r["t"] for r in rows if r["t"] is not None], float)
    jumps = np.flatnonzero(np.diff(times) > GAP_AFTER)
    gaps = [Gap(after=times[j], before=times[j + 1], seconds=times[j + 1] - times[j]) for j in jumps]
    return History(
        vehicle=key[0], axle=key[1], estimates=[EstimateRow(**r) for r in rows], truncated=truncated, gaps=gaps
    )


@router.get("/{axle}/curve", response_model=Curve, responses=NOT_FOUND)
def curve(hub: HubDep, rig: RigDep, axle: str, vehicle: str | None = None) -> Curve:
    key = find_axle(hub, axle, vehicle)
    pts = list(hub.points.get(key, ()))
    a = np.array([(p[0], p[1], np.nan if p[2] is None else p[2]) for p in pts], float).reshape(-1, 3)
    fit, grid, force = curve_of_points(a[:, 0], a[:, 1], a[:, 2], rig)
    ok = fit is not None and fit.identifiable
    return Curve(
        vehicle=key[0],
        axle=key[1],
        points=[(float(p[0]), float(p[1])) for p in pts],
        mu0=fit.mu0 if fit else None,
        mu0_low=fit.mu0_low if ok else None,
        mu0_high=fit.mu0_high if ok else None,
        fitted=[(float(x), float(y)) for x, y in zip(grid, force, strict=True)],
    )
