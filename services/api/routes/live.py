"""Estimates, alarms and events as they arrive: Server-Sent Events and a WebSocket."""

from __future__ import annotations

import asyncio

import orjson
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import StreamingResponse

from services.api.hub import Hub

router = APIRouter(tags=["live"])


async def _messages(hub: Hub, quiet: float | None = None):
    """(kind, message) as they arrive for one stream; None after ``quiet`` s without one (a
    keep-alive is due)."""
    listener = hub.open_stream()
    try:
        while True:
            try:
                yield await asyncio.wait_for(listener.queue.get(), quiet)
            except TimeoutError:
                yield None
    finally:
        hub.listeners.discard(listener)


# s between keep-alive comments on a quiet stream (proxies close idle connections)
KEEPALIVE = 15.0


@router.get(
    "/stream",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "Server-Sent Events: event estimate, alarm or event; data the message as on the bus (JSON)",
        }
    },
)
async def stream(request: Request):
    """Estimates, alarms and events as they arrive (Server-Sent Events). Written here rather than
    by FastAPI's SSE support, whose keep-alive task raised BrokenResourceError (a 70-line
    traceback in the terminal) when a client went away between two pings."""

    async def events():
        async for item in _messages(request.app.state.hub, KEEPALIVE):
            if item is None:
                yield b": ping\n\n"
            else:
                kind, msg = item
                yield b"event: " + kind.encode() + b"\ndata: " + orjson.dumps(msg) + b"\n\n"

    return StreamingResponse(
        events(), media_type="text/event-stream", headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    )


@router.websocket("/ws")
async def websocket(ws: WebSocket):
    await ws.accept()
    try:
        async for kind, msg in _messages(ws.app.state.hub):
            await ws.send_json({"event": kind, "data": msg})
    except WebSocketDisconnect:
        pass
