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

from importlib import import_module

from services.bus.keys import CAR, FLEET, KINDS, CodecError, is_name, key, parse_key
from services.bus.sequence import EPOCH_EVIDENCE, SequenceTracker

# the codecs load on first use (PEP 562): the batch codec's check is a numba kernel, and a
# command that only parses its options (`adhesion --help`) should not pay for it
_LAZY = {
    **{name: "services.bus.messages" for name in ("CONDITIONS", "MAX_JSON_BYTES", "MESSAGE_FIELDS", "decode_message",
                                                  "encode_message")},
    **{name: "services.bus.samples" for name in ("COLUMN_ID", "HEADER", "INTEGER_COLUMNS", "MAGIC", "MAX_ROWS",
                                                 "SAMPLE_COLUMNS", "VERSION", "SampleBatch", "decode_samples",
                                                 "encode_samples", "joined_columns")},
}  # fmt: skip

__all__ = ["CAR", "EPOCH_EVIDENCE", "FLEET", "KINDS", "CodecError", "SequenceTracker", "is_name", "key", "parse_key",
           *_LAZY]  # fmt: skip


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'services.bus' has no attribute {name!r}")
    value = getattr(import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
