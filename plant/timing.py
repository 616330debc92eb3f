"""The one tolerance for comparing simulation times, and the control-instant test built on it.

TIME_TOL = 1e-6 s. Two instants that are meant to differ are at least one plant step apart, and the
smallest step allowed is 1e-5 s (:data:`plant.checks.STEP_RANGE`): a tolerance ten times smaller
never merges them. Times are built by summing steps (``t += h``), sent as float64 and compared
with instants computed as ``k * dt``; the round-off of those sums grows with the number of steps
(about 1e-11 s after 20 s at 5 ms, up to ~1e-8 s after a day of simulated time), so a tolerance of
1e-9 s (one of the five used before) could miss on a long run, and 1e-6 s cannot.
"""
from __future__ import annotations

TIME_TOL = 1e-6   # s


def is_instant(t: float, dt: float) -> bool:
    """True if ``t`` [s] is a multiple of ``dt`` [s] (a control or PMU instant), within TIME_TOL."""
    return abs(t - round(t / dt) * dt) < TIME_TOL
