"""One axle's events on its ``event`` key: sensor faults, filter and source restarts, programme
changes, command lapses, service restarts. Numbered in order and published reliably (never dropped)."""

from __future__ import annotations

from services.bus.keys import key
from services.bus.messages import encode_message
from services.bus.sessions import reliable_publisher


class EventPublisher:
    def __init__(self, session, vehicle: str, axle: str, bus_key=None):
        self.vehicle, self.axle = vehicle, axle
        self._pub = reliable_publisher(session, key(vehicle, axle, "event"), bus_key)
        self.sent = 0

    def put(self, t: float | None, event: str, detail: str) -> None:
        """An event at sample time t [s] (None: not tied to a sample)."""
        self._pub.put(encode_message("event", self.vehicle, self.axle, self.sent, t=t, event=event, detail=detail))
        self.sent += 1

    def undeclare(self) -> None:
        self._pub.undeclare()
