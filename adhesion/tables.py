"""One way from a TOML table to a frozen dataclass: the types from the hints, the ranges from
the fields, and every message naming the file, the section and the key.

>>> @dataclasses.dataclass(frozen=True)
... class Sampling:
...     rate: float = spec(unit="Hz", gt=0.0)
>>> from_table(Sampling, {"rate": 10_000}, "rig.toml: [sampling]")
Sampling(rate=10000.0)

Types understood: ``float`` (ints accepted; NaN never, infinity only with ``finite=False``),
``int``, ``bool``, ``str``, ``X | None``, ``tuple[X, Y]`` and ``tuple[X, ...]``, ``dict[str, X]``
and ``Mapping[str, SomeDataclass]`` (each entry built by this function in turn). A dataclass
calls :func:`check_fields` in its ``__post_init__`` so that a direct construction meets the same
ranges; checks across fields stay in ``__post_init__`` and raise :class:`FieldError`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import MISSING
from types import MappingProxyType
from typing import Any


class ParameterError(ValueError):
    """A parameter file (rig, scenario or configuration) is not acceptable; the message names the key."""


class RecordingError(ValueError):
    """A recording or estimate file does not follow docs/recording.md; the message names the row or
    column (defined here, beside ParameterError, so that a command line catches both without
    importing numpy; adhesion.recording raises it)."""


class FieldError(ParameterError):
    """One field's value is not acceptable: ``key`` and ``reason``, placed by :func:`from_table`."""

    def __init__(self, key: str, reason: str, owner: str = ""):
        self.key, self.reason = key, reason
        super().__init__(f"{owner}.{key}: {reason}" if owner else f"{key}: {reason}")


def spec(
    default: Any = MISSING,
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple | None = None,
    finite: bool = True,
    hint: str = "",
    default_factory: Any = MISSING,
) -> Any:
    """A dataclass field with its unit and the range its value must lie in.

    gt, ge, lt, le : bounds (exclusive, inclusive); choices : the values allowed (for a tuple
    field, the values its items may take); finite : False lets a float be infinite; hint : a
    sentence added to a range error (the likely slip).
    """
    meta = {"unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "finite": finite, "hint": hint}
    if default_factory is not MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _range_reason(value: Any, meta: Mapping) -> str | None:
    """Why a value is out of its field's range, or None."""
    choices = meta.get("choices")
    if choices is not None:
        items = value if isinstance(value, tuple) else (value,)
        bad = [v for v in items if v not in choices]
        if bad:
            return f"{bad[0]!r} is not one of {', '.join(map(str, choices))}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float) and math.isnan(value):
        return "NaN is not a value"
    if meta.get("finite", True) and isinstance(value, float) and math.isinf(value):
        return f"must be finite, got {value}"
    gt, ge, lt, le = (meta.get(k) for k in ("gt", "ge", "lt", "le"))
    extra = f" ({meta['hint']})" if meta.get("hint") else ""
    if gt == 0 and ge is None and lt is None and le is None and not value > 0:
        return f"must be positive, got {value}{extra}"
    if ge == 0 and gt is None and lt is None and le is None and not value >= 0:
        return f"must not be negative, got {value}{extra}"
    low_ok = (gt is None or value > gt) and (ge is None or value >= ge)
    high_ok = (lt is None or value < lt) and (le is None or value <= le)
    if low_ok and high_ok:
        return None
    lo = f"({gt:g}" if gt is not None else (f"[{ge:g}" if ge is not None else "(-inf")
    hi = f"{lt:g})" if lt is not None else (f"{le:g}]" if le is not None else "inf)")
    return f"must lie in {lo}, {hi}, got {value}{extra}"


def range_reason(value: Any, meta: Mapping) -> str | None:
    """Why a value is out of the range a :func:`spec` field's metadata ``meta`` gives, or None."""
    return _range_reason(value, meta)


def check_fields(obj: Any, owner: str = "") -> None:
    """Each field of a dataclass instance against its :func:`spec` range (FieldError otherwise)."""
    for f in dataclasses.fields(obj):
        if f.metadata:
            reason = _range_reason(getattr(obj, f.name), f.metadata)
            if reason:
                raise FieldError(f.name, reason, owner)


def _kind(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def coerce(value: Any, hint: Any, where: str) -> Any:
    """A TOML value checked against a type hint, ints widened to float where a float is asked."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return coerce(value, inner[0], where)
        raise TypeError(f"no coercion for {hint}")  # a programming error, not a user's
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where}: expected a number, got {_kind(value)}")
        return float(value)
    if hint is int:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{where}: expected an integer, got {_kind(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{where}: expected true or false, got {_kind(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ParameterError(f"{where}: expected text, got {_kind(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"{where}: expected a list, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ParameterError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ParameterError(f"{where}: expected a table, got {_kind(value)}")
        item = args[1] if len(args) == 2 else None
        if item is None:
            return dict(value)
        if dataclasses.is_dataclass(item):
            return MappingProxyType({k: from_table(item, v, f"{where}.{k}") for k, v in value.items()})
        return {k: coerce(v, item, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"no coercion for {hint}")  # a programming error, not a user's


def required_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.default is MISSING and f.default_factory is MISSING]


def from_table(cls, table: Any, where: str, *, exclude: tuple[str, ...] = (), **given: Any):
    """An instance of the frozen dataclass ``cls`` from a TOML table, every key checked.

    where : the place, for messages, e.g. ``"rig.toml: [motor]"``; a key is named after it.
    exclude : fields the table may not set (filled by the caller through ``given``).
    given : values the caller has already built (not looked up in the table).
    """
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where}: expected a table, got {_kind(table)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name not in exclude and f.name not in given}
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(table) - set(fields))
    if unknown:
        sep = " " if where.endswith("]") else "."
        raise ParameterError(f"{where}{sep}{unknown[0]}: unknown key (known keys: {', '.join(fields)})")
    values = dict(given)
    sep = " " if where.endswith("]") else "."  # "file: [section] key", or a nested "... table.key"
    for name, f in fields.items():
        at = f"{where}{sep}{name}"
        if name not in table:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ParameterError(f"{at}: missing value")
            continue
        value = coerce(table[name], hints[name], at)
        reason = _range_reason(value, f.metadata) if f.metadata else None
        if reason:
            raise ParameterError(f"{at}: {reason}")
        values[name] = value
    try:
        return cls(**values)
    except FieldError as exc:
        raise ParameterError(f"{where}{sep}{exc.key}: {exc.reason}") from None
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None


__all__ = ["FieldError", "ParameterError", "check_fields", "coerce", "from_table", "spec"]
