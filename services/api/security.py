"""What makes the API safe to bind on a local network when told to: the Host it answers to, the
Origin a live stream may come from, security headers, and a cap on concurrent streams.

Host: 127.0.0.1, localhost and ::1, and the names given with ``--allow-host`` (a name the API is
reached by on the network). A request for another Host (DNS rebinding) gets 400. A browser's
WebSocket or stream from a page of another origin gets 403, and so does ``Origin: null`` (a
sandboxed frame or a ``file:`` page) unless ``--allow-origin null`` names it; programs that send
no Origin are served. Past ``max_streams`` open streams a new one gets 503 with Retry-After.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.responses import PlainTextResponse

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
STREAM_PATHS = ("/stream", "/ws")
HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-resource-policy", b"same-origin"),
    # the overview and the reports load nothing from elsewhere; reports carry their plots as data: URIs
    (
        b"content-security-policy",
        b"default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
    ),
]


def _host_name(value: str) -> str:
    """The host of a Host header (without the port; IPv6 in brackets unwrapped)."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class SecurityMiddleware:
    """Pure ASGI, so that it sees WebSocket handshakes as well as HTTP requests."""

    def __init__(
        self,
        app,
        allowed_hosts: tuple[str, ...] = (),
        max_streams: int = 64,
        streams=None,
        allowed_origins: tuple[str, ...] = (),
    ):
        self.app = app
        self.allowed = {h.lower() for h in (*LOCAL_HOSTS, *allowed_hosts)}
        self.allowed_origins = {o.lower() for o in allowed_origins}
        self.max_streams = max_streams
        self.streams = streams  # a callable: how many streams are open now

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        refusal = None
        if _host_name(host) not in self.allowed:
            refusal = (400, f"Host {host!r} is not one this API answers to (see --allow-host)")
        elif scope["path"] in STREAM_PATHS:
            origin = headers.get("origin")
            foreign = origin == "null" or urlsplit(origin or "").netloc.lower() != host.lower()
            if origin and foreign and origin.lower() not in self.allowed_origins:
                refusal = (403, f"a stream for a page of {origin!r} is not served")
            elif self.streams is not None and self.streams() >= self.max_streams:
                refusal = (503, f"{self.max_streams} streams are open already; try again later")
        if refusal is not None:
            return await self._refuse(scope, receive, send, *refusal)

        async def with_headers(message):
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = list(message["headers"]) + HEADERS
            await send(message)

        return await self.app(scope, receive, with_headers)

    async def _refuse(self, scope, receive, send, status: int, text: str):
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": text[:120]})
            return None
        extra = {"Retry-After": "5"} if status == 503 else {}
        return await PlainTextResponse(text, status_code=status, headers=extra)(scope, receive, send)
