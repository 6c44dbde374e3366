"""/health: is the API up, how much does it hold, is its bus connected."""

from __future__ import annotations

from fastapi import APIRouter, Request

from services.api.deps import HubDep
from services.api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
def health(hub: HubDep, request: Request) -> Health:
    return Health(status="ok", axles=len(hub.latest), stored_estimates=hub.store.count(),
                  malformed_messages=hub.malformed, bus=request.app.state.session is not None)  # fmt: skip
