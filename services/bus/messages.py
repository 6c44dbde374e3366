"""JSON messages: estimates, commands, alarms, status and events (see the package docstring)."""

from __future__ import annotations

import functools

import orjson

from services.bus.keys import CodecError, is_name, key
from services.bus.samples import VERSION

MAX_JSON_BYTES = 64 * 1024
MAX_LIST = 64  # items of a list field (faults)
MAX_TEXT = 1000  # characters of a text field
MAX_COUNT = 2**53  # integers (sequence numbers, counts) stay exact in a float and in SQLite
TIME_LIMIT = 1.0e9  # s: |t| beyond this is not a programme or sample time

MESSAGE_FIELDS = {
    "estimate": {
        "t": float,
        "mu0": float,  # the middle of [mu0_low, mu0_high]; null where either end is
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
    # "covariance_restart", "model_inconsistent" / "model_consistent" (the consistency monitor),
    # "drive_detuned" / "drive_tuned" (its electrical group),
    # "source_restart", "source_epoch", "overload_shed" / "overload_resumed" (an estimator
    # behind its source by over max_lag), "work_lowered" / "work_restored" (an estimator falling
    # behind publishes fewer estimates, then steps its filters more slowly, before it sheds),
    # "axle_parked" / "axle_admitted" (one still behind at its least work serves fewer axles);
    # detail says what happened
    "event": {"t": float, "event": str, "detail": str},
}
# fields a kind may carry beside its own; anything else is dropped on decoding
OPTIONAL_FIELDS: dict[str, dict[str, type]] = {
    # mu_std: of mu, the friction at the slip velocity; certainty: how much the condition word
    # claims (definite, uncertain: a bound such as "low" = low or very low, unknown);
    # inconsistent: the innovations say the model does not explain the data
    "estimate": {
        # interval-first (docs/wire.md): mu0's published 2-sigma interval (mu0_high null where
        # nothing bounds it above), the standard deviation of ln mu0 it is 2 sigma of, the
        # adhesion in use |F| / F_N with its sigma, the tested friction with its age [s] and, on a
        # vehicle, the distance since [m]
        "mu0_low": float,
        "mu0_high": float,
        "log_mu0_std": float,
        "mu_used": float,
        "mu_used_std": float,
        "tested_low": float,
        "tested_high": float,
        "tested_age": float,
        "tested_distance": float,
        "degraded": bool,
        "faults": list,
        "torque_limit": float,
        "mu_std": float,
        "certainty": str,
        "inconsistent": bool,
        # detuned: the currents misfit the motor model while the speeds fit; the torque (so the
        # force and the interval) trusted less
        "detuned": bool,
        # a vehicle's (docs/VEHICLE.md): the car's speed and position, and an axle's place on
        # the line, mu0's interval, its adhesion used, whether it slips on low adhesion
        "speed": float,
        "speed_std": float,
        "position": float,
        "position_std": float,
        "low_adhesion": bool,
        "all_axles_slip": bool,
    },
    # position: where on the line a vehicle's axle met it (m); mu_low, mu_high: the friction it found
    "alarm": {"certainty": str, "position": float, "mu_low": float, "mu_high": float},
    # the creepage set point of the drive's slip loop; absent or null: the loop's own fallback
    "command": {"creepage_setpoint": float},
    "status": {
        "role": str,
        "batches": int,
        "samples": int,
        "lost": int,
        "duplicates": int,
        "out_of_order": int,
        "malformed": int,
        "reinitialisations": int,
        "epochs": int,
        "faults": list,
        "shed": int,  # batches an estimator took in and shed, behind its source by over max_lag
        "estimates": int,  # estimate messages an estimator published
        "filter_rate": float,  # Hz an estimator's filter steps at now; null: every sample
        "estimate_rate": float,  # Hz of the estimates it publishes now
    },
}
# the physical range of a number field (null is always allowed: "not a number")
RANGES = {
    "t": (-TIME_LIMIT, TIME_LIMIT),  # s
    "mu0": (0.0, 10.0),
    "log_mu0_std": (0.0, 10.0),
    "mu_used_std": (0.0, 10.0),
    "tested_low": (0.0, 10.0),
    "tested_high": (0.0, 10.0),
    "tested_age": (0.0, 1.0e9),  # s
    "tested_distance": (0.0, 1.0e8),  # m
    "mu_std": (0.0, 1.0e3),
    "mu": (-10.0, 10.0),
    "creepage": (-2.5, 2.5),  # |creepage| <= 2 when either body turns
    "creep_force": (-1.0e7, 1.0e7),  # N
    "t_e": (-1.0e6, 1.0e6),  # N m
    "t_load": (-1.0e6, 1.0e6),  # N m
    "omega_roller": (-1.0e5, 1.0e5),  # rad/s
    "torque_limit": (0.0, 1.0e6),  # N m; a source holds it to its drive's own limit as well
    "creepage_setpoint": (1.0e-4, 0.5),  # -; a source holds it to its loop's own bounds as well
    "speed": (-200.0, 200.0),  # m/s
    "speed_std": (0.0, 1.0e3),
    "position": (-1.0e8, 1.0e8),  # m along a line
    "position_std": (0.0, 1.0e8),
    "mu0_low": (0.0, 10.0),
    "mu0_high": (0.0, 10.0),
    "mu_used": (-10.0, 10.0),
    "mu_low": (0.0, 10.0),
    "mu_high": (0.0, 10.0),
    "filter_rate": (0.0, 1.0e6),  # Hz
    "estimate_rate": (0.0, 1.0e6),  # Hz
}
# adhesion.detect.CONDITIONS (held equal by tests/test_bus.py; the codec does not import numba):
# the bands, unknown, and the words of a range of bands
CONDITIONS = ("dry", "wet", "low", "very_low", "unknown", "at_least_wet", "at_least_low", "wet_or_low",
              "low_or_very_low", "at_most_wet")  # fmt: skip
CERTAINTIES = ("definite", "uncertain", "unknown")


@functools.lru_cache(maxsize=4096)
def _checked_key(vehicle: str, axle: str, kind: str) -> str:
    """keys.key, remembered: a service writes the same few keys at every batch."""
    return key(vehicle, axle, kind)


def encode_message(kind: str, vehicle: str, axle: str, sequence: int, **fields) -> bytes:
    """A JSON message of one kind; every field of its kind is required, NaN and inf become null."""
    spec = MESSAGE_FIELDS.get(kind)
    if spec is None:
        raise CodecError(f"message kind {kind!r}: expected one of {', '.join(MESSAGE_FIELDS)}")
    if not spec.keys() <= fields.keys():
        missing = sorted(set(spec) - set(fields))
        raise CodecError(f"{kind} message: missing field {missing[0]!r}")
    _checked_key(vehicle, axle, kind)
    body = {"v": VERSION, "kind": kind, "vehicle": vehicle, "axle": axle, "seq": int(sequence)}
    body.update(fields)
    # orjson writes NaN and inf as null, and numpy's scalars as numbers: 1 us a message against
    # 10 us for json with a cleaning pass (two messages a batch and axle in the estimator)
    return orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)


def _parse(data: bytes) -> dict:
    if len(data) > MAX_JSON_BYTES:
        raise CodecError(f"message of {len(data)} bytes is over the limit of {MAX_JSON_BYTES}")
    try:
        # orjson is strict JSON (no NaN or Infinity literals, a number beyond a double refused,
        # nesting to 1024) and parses in linear time: 1 us an estimate against 6 us for json
        body = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise CodecError(f"message is not UTF-8 JSON: {exc}") from None
    if not isinstance(body, dict):
        raise CodecError("message is not a JSON object")
    return body


def _number(k: str, name: str, v):
    """A number field: null, or a finite number in its range, as a float."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CodecError(f"{k} message: field {name!r} is not a number")
    v = float(v)
    lo, hi = RANGES.get(name, (-1.0e12, 1.0e12))
    if not lo <= v <= hi:
        raise CodecError(f"{k} message: field {name!r} = {v:.6g} is outside [{lo:g}, {hi:g}]")
    return v


def _field(k: str, name: str, typ, v):
    if typ is float:
        return _number(k, name, v)
    if typ is int:
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_COUNT:
            raise CodecError(f"{k} message: field {name!r} is not a count")
        return v
    if typ is bool:
        if not isinstance(v, bool):
            raise CodecError(f"{k} message: field {name!r} is not true or false")
        return v
    if typ is list:
        if not isinstance(v, list) or len(v) > MAX_LIST or not all(isinstance(x, str) and len(x) <= 64 for x in v):
            raise CodecError(f"{k} message: field {name!r} is not a short list of names")
        return v
    if not isinstance(v, str) or len(v) > MAX_TEXT:
        raise CodecError(f"{k} message: field {name!r} is not text (of at most {MAX_TEXT} characters)")
    return v


def decode_message(payload: bytes, kind: str | None = None) -> dict:
    """A JSON message, checked against its kind's fields (CodecError otherwise).

    Every number is finite and in its field's range (RANGES), NaN and Infinity literals and
    numbers beyond a double are refused by the parser, counts are integers up to 2^53, fields
    outside the kind's own and OPTIONAL_FIELDS are dropped."""
    body = _parse(bytes(payload))
    if body.get("v") != VERSION:
        raise CodecError(f"message version {body.get('v')!r}: this receiver reads version {VERSION}")
    k = body.get("kind")
    if k not in MESSAGE_FIELDS or (kind is not None and k != kind):
        raise CodecError(f"message kind {k!r}" + (f", expected {kind!r}" if kind else ""))
    for name in ("vehicle", "axle"):
        if not isinstance(body.get(name), str) or not is_name(body[name]):
            raise CodecError(f"{k} message: field {name!r} missing or not a name")
    out = {
        "v": VERSION,
        "kind": k,
        "vehicle": body["vehicle"],
        "axle": body["axle"],
        "seq": _field(k, "seq", int, body.get("seq")),
    }
    for name, typ in MESSAGE_FIELDS[k].items():
        if name not in body:
            raise CodecError(f"{k} message: missing field {name!r}")
        out[name] = _field(k, name, typ, body[name])
    for name, typ in OPTIONAL_FIELDS.get(k, {}).items():
        if name in body:
            out[name] = _field(k, name, typ, body[name])
    if k == "estimate" and out["condition"] not in CONDITIONS:
        raise CodecError(f"estimate message: condition {out['condition']!r} is not one of {', '.join(CONDITIONS)}")
    if "certainty" in out and out["certainty"] not in CERTAINTIES:
        raise CodecError(f"{k} message: certainty {out['certainty']!r} is not one of {', '.join(CERTAINTIES)}")
    if k == "alarm" and out["event"] not in ("onset", "clearance"):
        raise CodecError(f"alarm message: event {out['event']!r} is not onset or clearance")
    return out
