"""/health: is the API up and doing its work: storing, hearing the bus. 503 when it is not."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool

from services.api.deps import HubDep
from services.api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, responses={503: {"model": Health, "description": "degraded"}})
async def health(hub: HubDep, request: Request, response: Response) -> Health:
    """``ok``, or ``degraded`` with the problems (the store failing, the bus silent) and HTTP 503,
    so that a health probe sees it.

    On the event loop itself, not in the thread pool that the routes reading the store share:
    what it reads are counters, and a probe must not queue behind clients' queries."""
    on_bus = request.app.state.session is not None
    problems = hub.problems(time.time(), on_bus)
    stored = hub.stored_count()  # the writer's count: a probe never waits on counting the store
    if stored is None or hub.count_error is not None:
        try:  # before the writer's first count only: that one query in the pool
            stored = await run_in_threadpool(hub.store.count) if stored is None else stored
        except Exception as exc:  # a locked or broken file: say so, do not fail the probe
            stored = -1
            problems.append(f"the store cannot be read: {type(exc).__name__}: {exc}")
        if hub.count_error is not None:
            problems.append(f"the store cannot be counted: {hub.count_error}")
    if problems:
        response.status_code = 503
    return Health(
        status="degraded" if problems else "ok",
        problems=problems,
        axles=len(hub.latest),
        stored_estimates=stored,
        pending_estimates=hub.pending,
        store_errors=hub.store_errors,
        dropped_estimates=hub.dropped,
        malformed_messages=hub.malformed,
        unauthenticated_messages=hub.unauthenticated,
        bus=on_bus,
        evicted_streams=hub.evicted_streams,
        authenticated=hub.bus_key is not None,
    )
