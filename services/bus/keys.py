"""The key space: ``adhesion/<vehicle>/<axle>/<kind>``, with the names checked."""

from __future__ import annotations

import re

KINDS = ("samples", "estimate", "command", "alarm", "status", "event")
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
FLEET = "adhesion/**"
# the axle name a vehicle's own batches travel under (its axles' signals and the car's sensors
# together, docs/VEHICLE.md): a rig estimator leaves it to the vehicle estimator
CAR = "car"


class CodecError(ValueError):
    """A payload or key that does not follow the bus's layouts."""


def is_name(text) -> bool:
    """A vehicle or axle name: 1-64 letters, digits, '-' or '_'."""
    return isinstance(text, str) and bool(_NAME.match(text))


def key(vehicle: str, axle: str, kind: str) -> str:
    """``adhesion/<vehicle>/<axle>/<kind>``, with the names checked."""
    for what, name in (("vehicle", vehicle), ("axle", axle)):
        if not _NAME.match(str(name)):
            raise CodecError(f"{what} name {name!r}: use 1-64 letters, digits, '-' or '_'")
    if kind not in KINDS:
        raise CodecError(f"key kind {kind!r}: expected one of {', '.join(KINDS)}")
    return f"adhesion/{vehicle}/{axle}/{kind}"


def parse_key(text: str) -> tuple[str, str, str]:
    """(vehicle, axle, kind) of a key made by :func:`key`."""
    parts = str(text).split("/")
    if len(parts) != 4 or parts[0] != "adhesion":
        raise CodecError(f"key {text!r}: expected adhesion/<vehicle>/<axle>/<kind>")
    _, vehicle, axle, kind = parts
    key(vehicle, axle, kind)  # checks
    return vehicle, axle, kind
