"""Sessions in the store (a vehicle's estimates until it has been silent a while) and their reports."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.responses import HTMLResponse

from services.api.deps import HubDep, RigDep
from services.api.schemas import Session

router = APIRouter(prefix="/sessions", tags=["sessions"])


@router.get("", response_model=list[Session])
def sessions(hub: HubDep, limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Session]:
    """Sessions in the store, newest first (a vehicle's estimates until it has been silent a while)."""
    hub.flush()
    return [Session(**s, started_utc=_iso(s["started"]), last_utc=_iso(s["last"])) for s in hub.store.sessions(limit)]


def _iso(unix: float) -> str:
    """A Unix time as ISO 8601 in UTC, to the millisecond."""
    import datetime as dt

    return dt.datetime.fromtimestamp(unix, dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@router.get("/{session_id}/report", response_class=HTMLResponse, responses={404: {"description": "no such session"}})
def session_report(hub: HubDep, rig: RigDep, session_id: Annotated[int, Path(ge=1, le=2**62)]) -> HTMLResponse:
    """The session's report as one HTML page with its plots inside (as `adhesion report ID`)."""
    from services.commands import report

    hub.flush()
    data = report.session_from_store(hub.store, session_id, rig)
    if data is None:
        raise HTTPException(404, f"no session {session_id}")
    return HTMLResponse(report.render(data))
