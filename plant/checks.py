"""Input checks shared by every layer: a number in a range, a run length. Each raises a
:class:`~plant.errors.GridMPCError` subclass (SettingsError unless told) naming the field and the
range, so every command and file reports a bad value with the same words."""
from __future__ import annotations

import math

from .errors import SettingsError

MAX_DURATION = 1e6   # s: the longest run a scenario, a command or a run configuration may ask for
STEP_RANGE = (1e-5, 0.05)   # s: the plant's integration step (above 0.05 s Heun is unstable on every case)


def check_number(name: str, v, lo: float, hi: float, lo_open: bool = False, unit: str = "",
                 error: type = SettingsError) -> float:
    """``v`` as a float: a finite int or float (not a bool) in [lo, hi] (lo excluded with ``lo_open``)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo or (lo_open and v == lo) or v > hi:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise error(f"{name} must be a number in {rng}{unit}, got {v!r}")
    return float(v)


def check_duration(v, origin: str = "duration", error: type = SettingsError) -> float:
    """``v`` as a run length [s] in (0, 1e6); the one message for every command and file."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 < v < MAX_DURATION):
        raise error(f"{origin} must be a positive number of seconds (below {MAX_DURATION:g}), got {v!r}")
    return float(v)


def check_step(v, name: str = "step") -> float:
    """``v`` as a plant integration step [s] in STEP_RANGE."""
    return check_number(name, v, *STEP_RANGE, unit=" s")
