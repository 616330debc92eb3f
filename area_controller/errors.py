"""Exceptions of the area controller, and the array check used before anything reaches the QP solver.

Every error raised for bad input derives from :class:`MPCError`, itself a
:class:`plant.errors.GridMPCError` (so the CLI prints it as one ``error: ...`` line). PIQP does not check
sizes (a wrong-sized vector gives a wrong answer or a segfault), so :func:`as_array` is applied to every
array on its way in.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from plant.errors import GridMPCError

__all__ = ["MPCError", "ShapeError", "QPSolveError", "as_array"]


class MPCError(GridMPCError):
    """Base class of area-controller errors (bad model, weights, values, or a failed solve)."""


class ShapeError(MPCError, ValueError):
    """An array has the wrong shape. ``name``, ``expected`` (a shape, or a list of accepted shapes) and
    ``actual`` are kept as attributes."""

    def __init__(self, name: str, expected: tuple | list[tuple], actual: tuple):
        self.name, self.expected, self.actual = name, expected, tuple(actual)
        shapes = expected if isinstance(expected, list) else [expected]
        want = " or ".join(str(tuple(s)) for s in shapes)
        super().__init__(f"{name}: expected shape {want}, got {self.actual}")

    def __reduce__(self):
        return (type(self), (self.name, self.expected, self.actual))


class QPSolveError(MPCError):
    """The QP solver did not return a solution. ``status`` is the solver's status (e.g. piqp.Status)."""

    def __init__(self, status: Any, detail: str = ""):
        self.status, self.detail = status, detail
        super().__init__(f"QP not solved: status {status}" + (f" ({detail})" if detail else ""))

    def __reduce__(self):
        return (type(self), (str(self.status), self.detail))


def as_array(name: str, a: Any, shape: tuple[int, ...], finite: bool = True) -> np.ndarray:
    """Return ``a`` as a float64 array of exactly ``shape``.

    Raises :class:`ShapeError` on a shape mismatch and :class:`MPCError` if ``a`` is not numeric or
    (with ``finite``) holds NaN/inf.
    """
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MPCError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != tuple(shape):
        raise ShapeError(name, shape, arr.shape)
    if finite and not np.isfinite(arr).all():
        raise MPCError(f"{name}: contains NaN or inf")
    return arr
