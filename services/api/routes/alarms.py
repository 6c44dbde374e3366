"""Low-adhesion alarms, and their acknowledgement (the one change this API allows)."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Query

from services.api.deps import HubDep, authorised
from services.api.schemas import Acknowledgement, Alarm

router = APIRouter(prefix="/alarms", tags=["alarms"])


@router.get("", response_model=list[Alarm])
def alarms(hub: HubDep, limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Alarm]:
    return [Alarm(**a) for a in hub.store.alarms(limit)]


@router.post(
    "/{alarm_id}/acknowledge",
    response_model=Alarm,
    dependencies=[Depends(authorised)],
    responses={401: {"description": "no or a wrong bearer token"}, 404: {"description": "no such alarm"}},
)
def acknowledge(
    hub: HubDep, alarm_id: Annotated[int, Path(ge=1, le=2**62)], body: Acknowledgement | None = None
) -> Alarm:
    """Acknowledge an alarm (the one change this API allows; needs the configured bearer token)."""
    done = hub.store.acknowledge_alarm(alarm_id, time.time(), (body or Acknowledgement()).note[:500])
    if done is None:
        raise HTTPException(404, f"no alarm {alarm_id}")
    return Alarm(**done)
