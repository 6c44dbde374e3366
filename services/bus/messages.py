"""JSON messages: estimates, commands, alarms, status and events (see the package docstring)."""

from __future__ import annotations

import json
import math

import numpy as np

from services.bus.keys import CodecError, is_name, key
from services.bus.samples import VERSION

MAX_JSON_BYTES = 64 * 1024

MESSAGE_FIELDS = {
    "estimate": {
        "t": float,
        "mu0": float,
        "mu0_std": float,
        "mu": float,
        "creepage": float,
        "creep_force": float,
        "t_e": float,
        "t_load": float,
        "omega_roller": float,
        "condition": str,
    },
    "command": {"t": float, "torque_limit": float, "status": str, "issuer": str},
    "alarm": {"t": float, "event": str, "condition": str},
    "status": {"t": float, "state": str},
    # event: "onset"/"clearance" of a sensor fault (detail: its name), "reinitialised",
    # "covariance_restart", "source_restart"; detail says what happened
    "event": {"t": float, "event": str, "detail": str},
}
CONDITIONS = ("dry", "wet", "low", "very_low", "unknown")


def _clean(value):
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def encode_message(kind: str, vehicle: str, axle: str, sequence: int, **fields) -> bytes:
    """A JSON message of one kind; every field of its kind is required, NaN and inf become null."""
    spec = MESSAGE_FIELDS.get(kind)
    if spec is None:
        raise CodecError(f"message kind {kind!r}: expected one of {', '.join(MESSAGE_FIELDS)}")
    missing = sorted(set(spec) - set(fields))
    if missing:
        raise CodecError(f"{kind} message: missing field {missing[0]!r}")
    key(vehicle, axle, kind)
    body = {"v": VERSION, "kind": kind, "vehicle": vehicle, "axle": axle, "seq": int(sequence)}
    body.update({k: _clean(v) for k, v in fields.items()})
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


def decode_message(payload: bytes, kind: str | None = None) -> dict:
    """A JSON message, checked against its kind's fields (CodecError otherwise)."""
    data = bytes(payload)
    if len(data) > MAX_JSON_BYTES:
        raise CodecError(f"message of {len(data)} bytes is over the limit of {MAX_JSON_BYTES}")
    try:
        body = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CodecError(f"message is not UTF-8 JSON: {exc}") from None
    if not isinstance(body, dict):
        raise CodecError("message is not a JSON object")
    if body.get("v") != VERSION:
        raise CodecError(f"message version {body.get('v')!r}: this receiver reads version {VERSION}")
    k = body.get("kind")
    if k not in MESSAGE_FIELDS or (kind is not None and k != kind):
        raise CodecError(f"message kind {k!r}" + (f", expected {kind!r}" if kind else ""))
    for name in ("vehicle", "axle"):
        if not isinstance(body.get(name), str) or not is_name(body[name]):
            raise CodecError(f"{k} message: field {name!r} missing or not a name")
    if not isinstance(body.get("seq"), int) or isinstance(body.get("seq"), bool) or body["seq"] < 0:
        raise CodecError(f"{k} message: field 'seq' missing or not a non-negative integer")
    for name, typ in MESSAGE_FIELDS[k].items():
        if name not in body:
            raise CodecError(f"{k} message: missing field {name!r}")
        v = body[name]
        if typ is float:
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise CodecError(f"{k} message: field {name!r} is not a number")
        elif not isinstance(v, str):
            raise CodecError(f"{k} message: field {name!r} is not text")
    if k == "estimate" and body["condition"] not in CONDITIONS:
        raise CodecError(f"estimate message: condition {body['condition']!r} is not one of {', '.join(CONDITIONS)}")
    if k == "alarm" and body["event"] not in ("onset", "clearance"):
        raise CodecError(f"alarm message: event {body['event']!r} is not onset or clearance")
    if k == "command" and body["torque_limit"] is not None and body["torque_limit"] < 0:
        raise CodecError("command message: torque_limit is negative")
    return body
