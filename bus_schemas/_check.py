"""Field validators shared by the message classes (private).

Each validator takes ``where`` ("Class.field"), the value, and constraints; it returns the value
normalised (ints to float for real fields, lists to tuples, array-likes to 1-D '<f8' arrays) or
raises :class:`SchemaError`. They accept every msgpack type without raising anything else.
"""
from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Collection, Mapping

import numpy as np

from .errors import SchemaError

__all__ = [
    "MAX_ARRAY_LEN", "MAX_ITEMS", "MAX_STR_LEN", "MAX_NAME_LEN", "INT_MAX", "NAME_RE",
    "name", "names", "integer", "real", "opt_real", "boolean", "text", "choice", "array",
    "params", "counters",
]

MAX_ARRAY_LEN = 100_000   # elements of a numeric array
MAX_ITEMS = 10_000        # elements of a list of names, frames, a param list, entries of a map
MAX_STR_LEN = 4096        # characters of a free-text field (note, reason, string param)
MAX_NAME_LEN = 64         # characters of an id
INT_MAX = 2**63 - 1       # every integer field fits in int64
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
DTYPE = np.dtype("<f8")


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v) -> bool:
    return _is_int(v) or isinstance(v, (float, np.floating))


def _tname(v) -> str:
    return type(v).__name__


def name(where: str, v, allowed: Collection[str] | None = None) -> str:
    """An id: non-empty str of at most 64 characters from [A-Za-z0-9_-]."""
    if not isinstance(v, str):
        raise SchemaError(f"{where}: expected a str id, got {_tname(v)}", code="type", field=where)
    if not NAME_RE.fullmatch(v):
        raise SchemaError(f"{where}: bad id {v[:80]!r} (need 1-64 chars of [A-Za-z0-9_-])",
                          code="name", field=where)
    if allowed is not None and v not in allowed:
        raise SchemaError(f"{where}: {v!r} is not one of {sorted(allowed)}", code="range", field=where)
    return v


def names(where: str, v, *, unique: bool = True, pattern: re.Pattern | None = None) -> tuple[str, ...]:
    """A list/tuple of ids (a list on the wire), returned as a tuple."""
    if not isinstance(v, (list, tuple)):
        raise SchemaError(f"{where}: expected a list of str, got {_tname(v)}", code="type", field=where)
    if len(v) > MAX_ITEMS:
        raise SchemaError(f"{where}: {len(v)} items, more than {MAX_ITEMS}", code="size", field=where)
    out = tuple(name(f"{where}[{i}]", s) for i, s in enumerate(v))
    if pattern is not None:
        for i, s in enumerate(out):
            if not pattern.fullmatch(s):
                raise SchemaError(f"{where}[{i}]: malformed {s!r}", code="name", field=where)
    if unique and len(set(out)) != len(out):
        dup = sorted(s for s, c in Counter(out).items() if c > 1)[:10]
        raise SchemaError(f"{where}: duplicate names {dup}", code="consistency", field=where)
    return out


def integer(where: str, v, lo: int | None = 0, hi: int = INT_MAX) -> int:
    """An int (bool is rejected) in [lo, hi]."""
    if not _is_int(v):
        raise SchemaError(f"{where}: expected an int, got {_tname(v)}", code="type", field=where)
    v = int(v)
    if (lo is not None and v < lo) or v > hi:
        raise SchemaError(f"{where}: {v} out of range [{lo}, {hi}]", code="range", field=where)
    return v


def _finite(where: str, x: float) -> None:
    if math.isnan(x):
        raise SchemaError(f"{where}: NaN is not allowed", code="nan", field=where)
    if math.isinf(x):
        raise SchemaError(f"{where}: {x} is not allowed (must be finite)", code="nonfinite", field=where)


def real(where: str, v, lo: float | None = None, hi: float | None = None, *,
         lo_open: bool = False) -> float:
    """A finite float (an int is accepted and converted; bool is rejected) in [lo, hi]
    (or (lo, hi] with lo_open)."""
    if not _is_real(v):
        raise SchemaError(f"{where}: expected a number, got {_tname(v)}", code="type", field=where)
    x = float(v)
    _finite(where, x)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise SchemaError(f"{where}: {x!r} must be {'>' if lo_open else '>='} {lo}", code="range", field=where)
    if hi is not None and x > hi:
        raise SchemaError(f"{where}: {x!r} must be <= {hi}", code="range", field=where)
    return x


def opt_real(where: str, v, lo: float | None = None) -> float | None:
    """None or a finite float >= lo."""
    return None if v is None else real(where, v, lo)


def boolean(where: str, v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise SchemaError(f"{where}: expected a bool, got {_tname(v)}", code="type", field=where)
    return bool(v)


def text(where: str, v, max_len: int = MAX_STR_LEN, *, empty: bool = True) -> str:
    """Free text (may contain anything printable), at most max_len characters."""
    if not isinstance(v, str):
        raise SchemaError(f"{where}: expected a str, got {_tname(v)}", code="type", field=where)
    if len(v) > max_len:
        raise SchemaError(f"{where}: {len(v)} characters, more than {max_len}", code="size", field=where)
    if not empty and not v:
        raise SchemaError(f"{where}: must not be empty", code="range", field=where)
    return v


def choice(where: str, v, options: tuple[str, ...]) -> str:
    if not isinstance(v, str):
        raise SchemaError(f"{where}: expected a str, got {_tname(v)}", code="type", field=where)
    if v not in options:
        raise SchemaError(f"{where}: {v[:80]!r} is not one of {', '.join(options)}", code="range", field=where)
    return v


def array(where: str, v, *, min_len: int = 0) -> np.ndarray:
    """A 1-D float64 array ('<f8'), all finite, min_len..MAX_ARRAY_LEN elements.

    An ndarray of a real dtype, or a list/tuple of numbers, is accepted locally; an array that is
    already 1-D contiguous '<f8' is kept as is (not copied)."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in "fiu":
            raise SchemaError(f"{where}: array dtype {v.dtype} is not real", code="type", field=where)
        if v.ndim != 1:
            raise SchemaError(f"{where}: array must be 1-D, got shape {v.shape}", code="array", field=where)
    elif isinstance(v, (list, tuple)):
        if len(v) > MAX_ARRAY_LEN:
            raise SchemaError(f"{where}: {len(v)} elements, more than {MAX_ARRAY_LEN}", code="size", field=where)
        for i, e in enumerate(v):
            if not _is_real(e):
                raise SchemaError(f"{where}[{i}]: expected a number, got {_tname(e)}", code="type", field=where)
    else:
        raise SchemaError(f"{where}: expected a float64 array, got {_tname(v)}", code="type", field=where)
    a = np.ascontiguousarray(v, dtype=DTYPE)
    if a.size > MAX_ARRAY_LEN:
        raise SchemaError(f"{where}: {a.size} elements, more than {MAX_ARRAY_LEN}", code="size", field=where)
    if a.size < min_len:
        raise SchemaError(f"{where}: needs at least {min_len} element(s)", code="shape", field=where)
    if not np.isfinite(a).all():
        nan = np.flatnonzero(np.isnan(a))
        if nan.size:
            raise SchemaError(f"{where}: NaN at index {int(nan[0])} is not allowed", code="nan", field=where)
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise SchemaError(f"{where}: {a[i]} at index {i} is not allowed (must be finite)",
                          code="nonfinite", field=where)
    return a


def _param_value(where: str, v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if _is_int(v):
        return integer(where, v, lo=-INT_MAX)
    if isinstance(v, (float, np.floating)):
        return real(where, v)
    if isinstance(v, str):
        return text(where, v)
    if isinstance(v, (list, tuple)):
        if len(v) > MAX_ITEMS:
            raise SchemaError(f"{where}: {len(v)} items, more than {MAX_ITEMS}", code="size", field=where)
        out = []
        for i, e in enumerate(v):
            if _is_int(e):
                out.append(integer(f"{where}[{i}]", e, lo=-INT_MAX))
            elif _is_real(e):
                out.append(real(f"{where}[{i}]", e))
            else:
                raise SchemaError(f"{where}[{i}]: list items must be numbers, got {_tname(e)}",
                                  code="type", field=where)
        return tuple(out)
    raise SchemaError(f"{where}: expected int, float, str, bool or list of numbers, got {_tname(v)}",
                      code="type", field=where)


def _mapping(where: str, v) -> Mapping:
    if not isinstance(v, Mapping):
        raise SchemaError(f"{where}: expected a map, got {_tname(v)}", code="type", field=where)
    if len(v) > MAX_ITEMS:
        raise SchemaError(f"{where}: {len(v)} entries, more than {MAX_ITEMS}", code="size", field=where)
    return v


def params(where: str, v) -> dict:
    """A map id -> int | float | str | bool | tuple of numbers (lists become tuples)."""
    return {name(f"{where} key", k): _param_value(f"{where}[{k!r}]", x) for k, x in _mapping(where, v).items()}


def counters(where: str, v) -> dict[str, int]:
    """A map id -> int >= 0."""
    return {name(f"{where} key", k): integer(f"{where}[{k!r}]", x) for k, x in _mapping(where, v).items()}
