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

from services.bus.keys import CAR, FLEET, KINDS, CodecError, is_name, key, parse_key
from services.bus.messages import CONDITIONS, MAX_JSON_BYTES, MESSAGE_FIELDS, decode_message, encode_message
from services.bus.samples import (
    COLUMN_ID,
    HEADER,
    INTEGER_COLUMNS,
    MAGIC,
    MAX_ROWS,
    SAMPLE_COLUMNS,
    VERSION,
    SampleBatch,
    decode_samples,
    encode_samples,
    joined_columns,
)
from services.bus.sequence import EPOCH_EVIDENCE, SequenceTracker

__all__ = [
    "CAR",
    "COLUMN_ID",
    "CONDITIONS",
    "FLEET",
    "HEADER",
    "INTEGER_COLUMNS",
    "KINDS",
    "MAGIC",
    "MAX_JSON_BYTES",
    "MAX_ROWS",
    "MESSAGE_FIELDS",
    "SAMPLE_COLUMNS",
    "VERSION",
    "EPOCH_EVIDENCE",
    "CodecError",
    "SampleBatch",
    "SequenceTracker",
    "decode_message",
    "decode_samples",
    "encode_message",
    "encode_samples",
    "is_name",
    "joined_columns",
    "key",
    "parse_key",
]
