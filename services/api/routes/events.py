"""Sensor faults, filter restarts and source restarts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from services.api.deps import HubDep
from services.api.schemas import Event

router = APIRouter(prefix="/events", tags=["events"])


@router.get("", response_model=list[Event])
def events_list(hub: HubDep, limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Event]:
    """Sensor faults, filter restarts and source restarts, newest first."""
    return [Event(**e) for e in hub.store.events(limit)]
