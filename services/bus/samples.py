"""Sample batches: the binary layout of the bus's ``samples`` key (see the package docstring)."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from adhesion import recording
from services.bus.keys import CodecError

MAGIC = b"ADHS"
VERSION = 1
HEADER = struct.Struct("<4sHHQIHH")
MAX_ROWS = 20_000  # rows of a batch at most: 20 ms at 1 MHz, 2 s at 10 kHz (the default batch is 10 ms)
MAX_SPAN = 2.0  # s between a batch's first and last sample at most
TIME_LIMIT = 1.0e9  # s: |t| beyond this is no sample time
VALUE_LIMIT = 1.0e12  # a sample value beyond this (or infinite) is no reading: blanked to NaN

# column ids of the binary layout: docs/recording.md's sample columns, then the simulator's truth.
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
    # a vehicle (docs/VEHICLE.md): the car's own signals, then each axle's, on the "car" axle's key
    "t_e_drive",
    "gps_speed",
    "gps_position",
    "radar_speed",
    "acceleration",
    "effort",
    "true_speed",
    "true_position",
    *(f"axle{k}_{name}" for k in range(1, 5) for name in (
        "i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor", "t_e_command", "t_e_drive", "torque_limit",
        "true_mu0", "true_mu", "true_creepage", "true_creep_force", "true_normal_force")),
)  # fmt: skip
COLUMN_ID = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
INTEGER_COLUMNS = frozenset(recording.INTEGER_COLUMNS)
# the limit applied: inf is "none"
MAY_BE_INFINITE = frozenset({"torque_limit", *(f"axle{k}_torque_limit" for k in range(1, 5))})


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
    # (columns, rows) float64 whose rows the columns are, in their order (counts: as int64), if
    # decoded: batches that queued up are joined in one copy (joined_columns)
    block: np.ndarray | None = field(default=None, repr=False)

    @property
    def rows(self) -> int:
        return len(self.columns["t"])


def _rows_of_block(batch: SampleBatch, names: list[str]) -> bool:
    """Whether the batch's columns are, in this order, the rows of its block (as decoded, and
    none replaced since)."""
    return (
        batch.block is not None
        and list(batch.columns) == names
        and all(col.base is batch.block for col in batch.columns.values())
    )


def joined_columns(batches: list[SampleBatch]) -> dict[str, np.ndarray]:
    """The columns of batches of the same columns, one after another: one copy of their blocks
    where each batch's columns are its block's rows in the same order (7 us for a few batches of
    ten columns, against 9-11 us a column at a time), else column by column, by name (a sender
    may order its columns otherwise from one batch to the next)."""
    first = batches[0]
    names = list(first.columns)
    if all(_rows_of_block(b, names) for b in batches):
        joined = np.concatenate([b.block for b in batches], axis=1)
        ints = joined.view(np.int64)
        return {
            name: (ints[j] if col.dtype == np.int64 else joined[j])
            for j, (name, col) in enumerate(first.columns.items())
        }
    return {name: np.concatenate([b.columns[name] for b in batches]) for name in first.columns}


def decode_samples(payload: bytes, times_only: bool = False) -> SampleBatch:
    """The batch in a payload, every length and field checked (CodecError otherwise); with
    ``times_only``, its column t alone, checked, and its other values left unread (a batch that
    is only counted: an estimator's parked axle)."""
    data = bytes(payload)
    if len(data) < HEADER.size:
        raise CodecError(f"sample batch truncated: {len(data)} bytes, the header alone is {HEADER.size}")
    magic, version, flags, sequence, rows, n_cols, _ = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise CodecError(f"not a sample batch (magic {magic!r}, {len(data)} bytes)")
    if version != VERSION:
        raise CodecError(f"sample batch version {version}: this receiver reads version {VERSION}")
    if flags != 0:
        raise CodecError(f"sample batch flags {flags:#x}: none are defined in version {VERSION}")
    if rows > MAX_ROWS:
        raise CodecError(f"sample batch of {rows} rows is over the limit of {MAX_ROWS}")
    expected = HEADER.size + 2 * n_cols + 8 * rows * n_cols
    if len(data) != expected:
        raise CodecError(f"sample batch of {rows} rows x {n_cols} columns needs {expected} bytes, got {len(data)}")
    ids = tuple(struct.unpack_from(f"<{n_cols}H", data, HEADER.size))
    layout = _LAYOUTS.get(ids)
    if layout is None:
        layout = _LAYOUTS[ids] = _layout(ids)
    names, kinds, t_row = layout
    if times_only:
        t = _checked_times(data, HEADER.size + 2 * n_cols + 8 * rows * t_row, rows)
        return SampleBatch(int(sequence), {"t": t})
    # all columns in one copy (columns x rows), checked in one compiled pass: a batch is decoded
    # for every axle every 10 ms, and checked column by column in numpy it cost 60 us
    offset = HEADER.size + 2 * n_cols
    block = np.frombuffer(data, dtype="<f8", count=rows * n_cols, offset=offset).reshape(n_cols, rows).copy()
    result = _checked_block(block, t_row, kinds)
    ints = block.view(np.int64)
    columns = {name: (ints[j] if kinds[j] == _INTEGER else block[j]) for j, name in enumerate(names)}
    return SampleBatch(int(sequence), columns, int(result), block)


def _checked_block(block: np.ndarray, t_row: int, kinds: np.ndarray) -> int:
    """_check_block's result (values blanked) for a block whose times are sound; CodecError
    naming what is wrong with them otherwise."""
    result = _check_block(block, t_row, kinds, TIME_LIMIT, MAX_SPAN, VALUE_LIMIT)
    if result == -3:
        t = block[t_row]
        raise CodecError(f"sample batch spanning {t[-1] - t[0]:.3g} s, over the limit of {MAX_SPAN} s")
    if result < 0:
        raise CodecError(_TIME_ERRORS[-result])
    return result


def _checked_times(data: bytes, offset: int, rows: int) -> np.ndarray:
    """A batch's times at ``offset``, checked as a block of one column."""
    block = np.frombuffer(data, dtype="<f8", count=rows, offset=offset).reshape(1, rows).copy()
    _checked_block(block, 0, _TIMES_ONLY)
    return block[0]


_INTEGER, _TIME, _VALUE, _VALUE_OR_INF = range(4)  # what a column of a batch is, for _check_block
_TIME_ERRORS = {
    1: f"sample batch with a time that is not finite or beyond {TIME_LIMIT:g} s",
    2: "sample batch whose times do not increase",
}
_TIMES_ONLY = np.array([_TIME], dtype=np.int64)  # the kinds of a block of times alone
_LAYOUTS: dict[tuple[int, ...], tuple] = {}  # column ids -> (names, kinds, row of t): a source sends one


def _layout(ids: tuple[int, ...]):
    if any(i >= len(SAMPLE_COLUMNS) for i in ids):
        raise CodecError(f"unknown column id {max(ids)} in a version-{VERSION} batch")
    if len(set(ids)) != len(ids):
        raise CodecError("a column appears twice in the batch")
    names = tuple(SAMPLE_COLUMNS[i] for i in ids)
    if "t" not in names:
        raise CodecError("sample batch without the column 't'")

    def kind(name):
        if name in INTEGER_COLUMNS:
            return _INTEGER
        if name == "t":
            return _TIME
        return _VALUE_OR_INF if name in MAY_BE_INFINITE else _VALUE

    if len(_LAYOUTS) > 64:  # layouts are few; a stream of odd ones is no reason to grow
        _LAYOUTS.clear()
    return names, np.array([kind(n) for n in names], dtype=np.int64), names.index("t")


@njit(cache=True)
def _check_block(block, t_row, kinds, time_limit, max_span, value_limit):
    """Times finite, within the limit, increasing, over no more than max_span (-1, -2, -3 if not);
    values beyond value_limit (or infinite, but where allowed) made NaN: returns how many."""
    t = block[t_row]
    n = t.shape[0]
    for k in range(n):
        if not (abs(t[k]) <= time_limit):
            return -1
        if k > 0 and not t[k] > t[k - 1]:
            return -2
    if n > 1 and t[n - 1] - t[0] > max_span:
        return -3
    blanked = 0
    for j in range(block.shape[0]):
        kind = kinds[j]
        if kind != _VALUE and kind != _VALUE_OR_INF:
            continue
        row = block[j]
        for k in range(n):
            v = row[k]
            if abs(v) > value_limit and not (kind == _VALUE_OR_INF and not np.isfinite(v)):
                row[k] = np.nan  # NaN (a missing reading) stays as it is
                blanked += 1
    return blanked
