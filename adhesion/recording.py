"""Recording and estimate files (docs/recording.md): CSV with a header row, or Parquet.

One row per sample, time strictly increasing, SI units, NaN (empty in CSV) where a signal is
not measured; columns not listed in docs/recording.md are kept. Reading validates the file and
names the row of the first problem (rows counted from 1 after the header; in a CSV that
is line row + 1). Floats are written so that they read back bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from adhesion.tables import RecordingError  # noqa: F401  (raised here, defined beside ParameterError)

REQUIRED_SAMPLE_COLUMNS = ("t", "i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor")
OPTIONAL_SAMPLE_COLUMNS = ("omega_roller", "omega_wheel", "t_load", "roller_count", "wheel_count", "t_e_command")
TRUTH_COLUMNS = (
    "true_mu0",
    "true_mu",
    "true_creepage",
    "true_creep_force",
    "true_t_e",
    "true_t_load",
    "true_omega_roller",
)
ESTIMATE_COLUMNS = (
    "t",
    "mu0",
    "mu0_std",
    "mu",
    "creepage",
    "creep_force",
    "t_e",
    "t_load",
    "omega_roller",
    "condition",
)
TEXT_COLUMNS = ("condition", "certainty")
INTEGER_COLUMNS = ("roller_count", "wheel_count")


class Recording:
    """Columns of equal length by name, in file order, with free-text metadata.

    ``rec["t"]`` is a numpy array; ``rec.rate`` the median sample rate [Hz].
    """

    def __init__(self, columns: Mapping[str, np.ndarray], metadata: Mapping[str, str] | None = None):
        self.columns: dict[str, np.ndarray] = {k: np.asarray(v) for k, v in columns.items()}
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise RecordingError(f"columns differ in length: {sorted(lengths)}")
        self.metadata: dict[str, str] = dict(metadata or {})

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"recording has no column {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> list[str]:
        return list(self.columns)

    @property
    def rate(self) -> float:
        t = self.columns.get("t")
        if t is None or len(t) < 2:
            return math.nan
        return float(1.0 / np.median(np.diff(t)))

    def measured(self, name: str) -> bool:
        """True if the column exists and holds at least one finite value."""
        col = self.columns.get(name)
        if col is None:
            return False
        if col.dtype.kind in "iu":
            return len(col) > 0
        if col.dtype.kind != "f":
            return False
        return bool(np.isfinite(col).any())

    def select(self, names: Iterable[str]) -> Recording:
        return Recording({n: self.columns[n] for n in names if n in self.columns}, self.metadata)

    def slice(self, start: int, stop: int) -> Recording:
        return Recording({k: v[start:stop] for k, v in self.columns.items()}, self.metadata)

    def equals(self, other: Recording) -> bool:
        """Same columns, dtypes kinds and values, NaN equal to NaN."""
        if self.names != other.names:
            return False
        for k in self.names:
            a, b = self.columns[k], other.columns[k]
            if a.dtype.kind != b.dtype.kind or a.shape != b.shape:
                return False
            if a.dtype.kind == "f":
                if not np.array_equal(a, b, equal_nan=True):
                    return False
            elif not np.array_equal(a, b):
                return False
        return True


# --- writing ----------------------------------------------------------------------------


def _to_arrow(rec: Recording):
    import pyarrow as pa

    arrays, names = [], []
    for name, col in rec.columns.items():
        if col.dtype.kind == "f":
            arrays.append(pa.array(col, from_pandas=True))  # NaN -> null: an empty CSV cell
        elif col.dtype.kind in "iu":
            arrays.append(pa.array(col, type=pa.int64()))
        else:
            arrays.append(pa.array([None if v is None else str(v) for v in col], type=pa.string()))
        names.append(name)
    meta = {k.encode(): str(v).encode() for k, v in rec.metadata.items()}
    return pa.Table.from_arrays(arrays, names=names).replace_schema_metadata(meta or None)


def write_recording(path: str | Path, rec: Recording) -> Path:
    """Write a recording (or estimates) as CSV or Parquet, chosen by the file's suffix."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise RecordingError(f"{path}: unknown format {suffix!r} (use .csv or .parquet)")
    path.parent.mkdir(parents=True, exist_ok=True)
    table = _to_arrow(rec)
    if suffix == ".parquet":
        # dictionary pages only where values repeat (counts, words): on the float columns they
        # cost three times the write (a 35 s recording at 10 kHz: 0.35 -> 0.11 s) and save nothing
        words = [f.name for f in table.schema if not pa.types.is_floating(f.type)]
        pq.write_table(table, path, use_dictionary=words)
    else:
        # metadata as comment-free CSV cannot carry it; it goes to a side file
        pacsv.write_csv(table, path, pacsv.WriteOptions(quoting_style="needed"))
        if rec.metadata:
            side = path.with_suffix(path.suffix + ".meta.toml")
            side.write_text("".join(f'{k} = "{_toml_escape(v)}"\n' for k, v in rec.metadata.items()))
    return path


def _toml_escape(v: str) -> str:
    return str(v).replace("\\", "\\\\").replace('"', '\\"')


# --- reading ------------------------------------------------------------------------------


def _read_table(path: Path):
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise RecordingError(f"{path}: unknown format {suffix!r} (use .csv or .parquet)")
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if suffix == ".parquet":
        try:
            table = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise RecordingError(f"{path}: not a readable Parquet file: {exc}") from None
        meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items() if not k.startswith(b"ARROW")}
        return table, meta
    if suffix == ".csv":
        # everything as text first, so a bad cell is found and reported by its row
        try:
            head = pacsv.read_csv(path, read_options=pacsv.ReadOptions(block_size=1 << 16), parse_options=None)
            names = head.column_names
        except pa.ArrowInvalid as exc:
            raise RecordingError(f"{path}: not a readable CSV file: {exc}") from None
        convert = pacsv.ConvertOptions(
            column_types={n: pa.string() for n in names}, strings_can_be_null=True, null_values=[""]
        )
        try:
            table = pacsv.read_csv(path, convert_options=convert)
        except pa.ArrowInvalid as exc:
            raise RecordingError(f"{path}: not a readable CSV file: {exc}") from None
        meta = {}
        side = path.with_suffix(path.suffix + ".meta.toml")
        if side.exists():
            import tomllib

            try:
                meta = {k: str(v) for k, v in tomllib.loads(side.read_text()).items()}
            except tomllib.TOMLDecodeError:
                meta = {}
        return table, meta
    raise RecordingError(f"{path}: unknown format {suffix!r} (use .csv or .parquet)")


def _column_to_numpy(path: Path, name: str, col) -> np.ndarray:
    import pyarrow as pa
    import pyarrow.compute as pc

    if name in TEXT_COLUMNS or name.rsplit("_", 1)[-1] in TEXT_COLUMNS:  # a vehicle's axle2_condition too
        return np.array([("" if v is None else v) for v in col.to_pylist()], dtype=object)
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        stripped = pc.utf8_trim_whitespace(col)
        lowered = pc.utf8_lower(stripped)
        is_nan_word = pc.is_in(lowered, value_set=pa.array(["nan", "-nan", "+nan"]))
        as_null = pc.if_else(is_nan_word, pa.scalar(None, pa.string()), stripped)
        try:
            if name in INTEGER_COLUMNS:
                return _integer_column(path, name, as_null.to_pylist())
            return pc.cast(as_null, pa.float64()).to_numpy(zero_copy_only=False)
        except (pa.ArrowInvalid, ValueError):
            values = as_null.to_pylist()
            for i, v in enumerate(values):
                if v is None:
                    continue
                try:
                    float(v)
                except ValueError:
                    raise RecordingError(f"{path}: row {i + 1}, column {name!r}: {v!r} is not a number") from None
            raise
    if pa.types.is_integer(col.type):
        if col.null_count:
            if name in INTEGER_COLUMNS:
                i = int(np.flatnonzero(np.asarray(col.is_null()))[0])
                raise RecordingError(f"{path}: row {i + 1}, column {name!r}: empty count")
            return col.cast(pa.float64()).to_numpy(zero_copy_only=False)
        return col.to_numpy(zero_copy_only=False).astype(np.int64)
    if pa.types.is_floating(col.type) or pa.types.is_boolean(col.type):
        arr = col.cast(pa.float64()).to_numpy(zero_copy_only=False)
        if name in INTEGER_COLUMNS:
            return _integer_column(path, name, arr.tolist())
        return arr
    raise RecordingError(f"{path}: column {name!r} has type {col.type}, expected numbers")


def _integer_column(path: Path, name: str, values: list) -> np.ndarray:
    out = np.empty(len(values), dtype=np.int64)
    for i, v in enumerate(values):
        try:
            f = float(v) if v is not None else math.nan
        except ValueError:
            raise RecordingError(f"{path}: row {i + 1}, column {name!r}: {v!r} is not a count") from None
        if not math.isfinite(f) or f != int(f):
            raise RecordingError(f"{path}: row {i + 1}, column {name!r}: {v!r} is not a whole count")
        out[i] = int(f)
    return out


def read_recording(
    path: str | Path, required: Iterable[str] = REQUIRED_SAMPLE_COLUMNS, max_gap_factor: float = 1.5
) -> Recording:
    """Read and check a recording (or an estimates file with ``required=ESTIMATE_COLUMNS``).

    Raises :class:`RecordingError` for a missing required column, a non-numeric value or a
    time that does not increase, naming the row. A gap (a step in t over ``max_gap_factor``
    times the median step) is allowed but listed in ``rec.metadata["gaps"]`` with its rows.
    """
    path = Path(path)
    table, meta = _read_table(path)
    names = table.column_names
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RecordingError(f"{path}: column {dup[0]!r} appears more than once")
    missing = [c for c in required if c not in names]
    if missing:
        raise RecordingError(
            f"{path}: missing required column {missing[0]!r} "
            f"(required: {', '.join(required)}; found: {', '.join(names)})"
        )
    columns = {}
    for name in names:
        columns[name] = _column_to_numpy(path, name, table.column(name).combine_chunks())
    rec = Recording(columns, meta)
    check_time(path, rec["t"], rec.metadata, max_gap_factor)
    return rec


def check_time(path, t: np.ndarray, metadata: dict, max_gap_factor: float = 1.5) -> None:
    """Time must be finite and strictly increasing; gaps are noted in ``metadata['gaps']``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        raise RecordingError(f"{path}: no rows")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RecordingError(f"{path}: row {bad[0] + 1}, column 't': time is missing or not finite")
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise RecordingError(
            f"{path}: row {i + 1}, column 't': time {float(t[i])!r} does not increase (row {i} has {float(t[i - 1])!r})"
        )
    if dt.size:
        med = float(np.median(dt))
        gaps = np.flatnonzero(dt > max_gap_factor * med)
        if gaps.size:
            metadata["gaps"] = ", ".join(f"row {int(g) + 2} ({dt[g]:.6g} s)" for g in gaps[:20]) + (
                f" and {gaps.size - 20} more" if gaps.size > 20 else ""
            )
