"""Sample batches: the binary layout of the bus's ``samples`` key (see the package docstring)."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from adhesion import recording
from services.bus.keys import CodecError

MAGIC = b"ADHS"
VERSION = 1
HEADER = struct.Struct("<4sHHQIHH")
MAX_ROWS = 20_000  # rows of a batch at most: 20 ms at 1 MHz, 2 s at 10 kHz (the default batch is 10 ms)
MAX_SPAN = 2.0  # s between a batch's first and last sample at most
TIME_LIMIT = 1.0e9  # s: |t| beyond this is no sample time
VALUE_LIMIT = 1.0e12  # a sample value beyond this (or infinite) is no reading: blanked to NaN

# column ids of the binary layout: RECORDING.md's sample columns, then the simulator's truth.
# Listed out rather than taken from adhesion.recording: the ids are a wire format, never
# reused; new columns are appended (tests/test_bus.py holds them to a golden list).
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
MAY_BE_INFINITE = frozenset({"torque_limit"})  # the limit applied: inf is "none"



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
    blanked: int = 0  # values that were infinite or beyond VALUE_LIMIT, made NaN (missing)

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
    _check_times(columns["t"])
    blanked = 0
    for name, col in columns.items():
        if name != "t" and name not in INTEGER_COLUMNS:
            bad = np.abs(col) > VALUE_LIMIT  # inf too; NaN (a missing reading) stays as it is
            if name in MAY_BE_INFINITE:
                bad &= np.isfinite(col)
            if bad.any():
                blanked += int(np.count_nonzero(bad))
                col[bad] = np.nan
    return SampleBatch(int(sequence), columns, blanked)


def _check_times(t: np.ndarray) -> None:
    """Sample times finite, in range, increasing, and no longer a span than a batch can be."""
    if not np.all(np.isfinite(t)) or (len(t) and np.max(np.abs(t)) > TIME_LIMIT):
        raise CodecError(f"sample batch with a time that is not finite or beyond {TIME_LIMIT:g} s")
    if len(t) > 1:
        if np.any(np.diff(t) <= 0):
            raise CodecError("sample batch whose times do not increase")
        if t[-1] - t[0] > MAX_SPAN:
            raise CodecError(f"sample batch spanning {t[-1] - t[0]:.3g} s, over the limit of {MAX_SPAN} s")
