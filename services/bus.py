"""The bus: its key space and the one definition of every payload on it.

Keys, one wheelset per axle::

    adhesion/<vehicle>/<axle>/samples    sample batches (binary, below)
    adhesion/<vehicle>/<axle>/estimate   estimates (JSON)
    adhesion/<vehicle>/<axle>/command    torque-limit commands (JSON)
    adhesion/<vehicle>/<axle>/alarm      low-adhesion onsets and clearances (JSON)
    adhesion/<vehicle>/<axle>/status     source and estimator status (JSON)
    adhesion/<vehicle>/<axle>/event      sensor faults, filter restarts, source restarts (JSON)

``adhesion/*/**`` (or ``adhesion/**``) subscribes a fleet view. Vehicle and axle names are
letters, digits, '-' and '_' (no '/', '*', '$': they would change the key's meaning).

Sample batch, version 1, little-endian::

    offset  size  field
    0       4     magic b"ADHS"
    4       2     version (1)
    6       2     flags (0)
    8       8     sequence number, u64, +1 per batch of a source
    16      4     rows, u32
    20      2     columns, u16
    22      2     reserved (0)
    24      2*C   column ids, u16 each (SAMPLE_COLUMNS below)
    ...     8*R*C the columns one after the other, float64 (counts: int64), R values each

Estimates, commands, alarms and status are UTF-8 JSON objects with ``"v": 1`` and a
``"kind"``, readable by any client; a value that is not a number is ``null``, never NaN.
Decoding checks everything and raises :class:`CodecError`; a receiver counts and drops.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field

import numpy as np

from adhesion import recording

MAGIC = b"ADHS"
VERSION = 1
HEADER = struct.Struct("<4sHHQIHH")
MAX_ROWS = 1_000_000  # a batch larger than this is refused as oversized
MAX_JSON_BYTES = 64 * 1024

# column ids of the binary layout: RECORDING.md's sample columns, then the simulator's truth.
# Listed out rather than taken from adhesion.recording: the ids are a wire format, never
# reused; new columns are appended.
SAMPLE_COLUMNS = (
    "t",
    "i_alpha",
    "i_beta",
    "u_alpha",
    "u_beta",
    "omega_motor",
    "omega_roller",
    "omega_wheel",
    "t_load",
    "roller_count",
    "wheel_count",
    "t_e_command",
    "true_mu0",
    "true_mu",
    "true_creepage",
    "true_creep_force",
    "true_t_e",
    "true_t_load",
    "true_omega_roller",
    "torque_limit",
)
COLUMN_ID = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
INTEGER_COLUMNS = frozenset(recording.INTEGER_COLUMNS)
KINDS = ("samples", "estimate", "command", "alarm", "status", "event")
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class CodecError(ValueError):
    """A payload or key that does not follow this module's layouts."""


# --- keys ------------------------------------------------------------------------------------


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


FLEET = "adhesion/**"


# --- sample batches ------------------------------------------------------------------------


def encode_samples(columns: dict[str, np.ndarray], sequence: int) -> bytes:
    """A batch of samples (columns of equal length; names outside SAMPLE_COLUMNS are left out)."""
    names = [n for n in SAMPLE_COLUMNS if n in columns]
    if "t" not in names:
        raise CodecError("a sample batch needs the column 't'")
    rows = len(columns["t"])
    if rows > MAX_ROWS:
        raise CodecError(f"batch of {rows} rows is over the limit of {MAX_ROWS}")
    if not 0 <= int(sequence) < 2**64:
        raise CodecError(f"sequence {sequence} out of range")
    parts = [HEADER.pack(MAGIC, VERSION, 0, int(sequence), rows, len(names), 0)]
    parts.append(np.array([COLUMN_ID[n] for n in names], dtype="<u2").tobytes())
    for n in names:
        col = np.asarray(columns[n])
        if len(col) != rows:
            raise CodecError(f"column {n!r} has {len(col)} rows, 't' has {rows}")
        dtype = "<i8" if n in INTEGER_COLUMNS else "<f8"
        parts.append(np.ascontiguousarray(col, dtype=dtype).tobytes())
    return b"".join(parts)


@dataclass(frozen=True)
class SampleBatch:
    sequence: int
    columns: dict[str, np.ndarray] = field(repr=False)

    @property
    def rows(self) -> int:
        return len(self.columns["t"])


def decode_samples(payload: bytes) -> SampleBatch:
    """The batch in a payload, every length and field checked (CodecError otherwise)."""
    data = bytes(payload)
    if len(data) < HEADER.size:
        raise CodecError(f"sample batch truncated: {len(data)} bytes, the header alone is {HEADER.size}")
    magic, version, flags, sequence, rows, n_cols, _ = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise CodecError(f"not a sample batch (magic {magic!r})")
    if version != VERSION:
        raise CodecError(f"sample batch version {version}: this receiver reads version {VERSION}")
    if flags != 0:
        raise CodecError(f"sample batch flags {flags:#x}: none are defined in version {VERSION}")
    if rows > MAX_ROWS:
        raise CodecError(f"sample batch of {rows} rows is over the limit of {MAX_ROWS}")
    expected = HEADER.size + 2 * n_cols + 8 * rows * n_cols
    if len(data) != expected:
        raise CodecError(f"sample batch of {rows} rows x {n_cols} columns needs {expected} bytes, got {len(data)}")
    ids = np.frombuffer(data, dtype="<u2", count=n_cols, offset=HEADER.size)
    if np.any(ids >= len(SAMPLE_COLUMNS)):
        raise CodecError(f"unknown column id {int(ids.max())} in a version-{VERSION} batch")
    if len(set(ids.tolist())) != n_cols:
        raise CodecError("a column appears twice in the batch")
    names = [SAMPLE_COLUMNS[i] for i in ids]
    if "t" not in names:
        raise CodecError("sample batch without the column 't'")
    columns = {}
    offset = HEADER.size + 2 * n_cols
    for name in names:
        dtype = "<i8" if name in INTEGER_COLUMNS else "<f8"
        columns[name] = np.frombuffer(data, dtype=dtype, count=rows, offset=offset).astype(
            np.int64 if name in INTEGER_COLUMNS else np.float64
        )
        offset += 8 * rows
    return SampleBatch(int(sequence), columns)


class SequenceTracker:
    """Counts gaps, duplicates and reordering in the sequence numbers of one source."""

    def __init__(self):
        self.last: int | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self.out_of_order = 0
        self._seen_recent: set[int] = set()

    def accept(self, sequence: int) -> bool:
        """Record a batch's number; False for a duplicate or a late batch (drop it)."""
        if sequence in self._seen_recent:
            self.duplicates += 1
            return False
        if self.last is not None and sequence < self.last:
            self.out_of_order += 1
            self.lost = max(0, self.lost - 1)  # it was counted as lost when its successor came
            self._remember(sequence)
            return False
        if self.last is not None and sequence > self.last + 1:
            self.lost += sequence - self.last - 1
        self.last = sequence
        self.received += 1
        self._remember(sequence)
        return True

    def _remember(self, sequence: int) -> None:
        self._seen_recent.add(sequence)
        if len(self._seen_recent) > 4096:
            floor = (self.last or 0) - 2048
            self._seen_recent = {s for s in self._seen_recent if s >= floor}


# --- JSON messages -----------------------------------------------------------------------------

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
        if not isinstance(body.get(name), str) or not _NAME.match(body[name]):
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
