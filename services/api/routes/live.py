"""Estimates, alarms and events as they arrive: Server-Sent Events and a WebSocket."""

from __future__ import annotations

from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.sse import EventSourceResponse, ServerSentEvent

from services.api.hub import Hub

router = APIRouter(tags=["live"])


async def _messages(hub: Hub):
    listener = hub.open_stream()
    try:
        while True:
            yield await listener.queue.get()
    finally:
        hub.listeners.discard(listener)


@router.get("/stream", response_class=EventSourceResponse)
async def stream(request: Request):
    """Estimates and alarms as they arrive (Server-Sent Events: event 'estimate' or 'alarm')."""
    async for kind, msg in _messages(request.app.state.hub):
        yield ServerSentEvent(data=msg, event=kind)


@router.websocket("/ws")
async def websocket(ws: WebSocket):
    await ws.accept()
    try:
        async for kind, msg in _messages(ws.app.state.hub):
            await ws.send_json({"event": kind, "data": msg})
    except WebSocketDisconnect:
        pass
