"""Phasor data concentrator (PDC) for one area: time-aligns PMU frames into sets.

Two time bases are involved, both in seconds:

* ``t_meas``: the PMU time stamp of a frame. It is snapped to the reporting grid
  ``k * period`` (tolerance ``period / 100``; frames off the grid or with a non-finite stamp are
  dropped and counted as ``bad_time``). A released set reports ``t_meas = k * period`` (rounded to
  1e-12 s so that e.g. ``3 * 0.02`` reads ``0.06``) and its grid index ``k``.
* ``t_now``: the receiver clock (simulation time in lockstep, ``time.monotonic()`` in wall-clock
  runs). Only arrival times and the wait window use it, so it need not share a base with ``t_meas``.

Release rule (``poll``): a time stamp is *due* when it is complete or when
``t_now >= t_first + wait`` (``t_first`` = arrival of its first frame). Every pending time stamp at
or before the newest due one is released, oldest first, so an incomplete set older than a complete
one goes out (partial) before it. Releases are strictly in time order: once stamp k is released,
any frame with a stamp <= k is *late* and dropped. Frames from unknown PMU ids and repeated
(pmu id, stamp) pairs are dropped and counted too; the first copy wins.

Memory is bounded: a pending stamp whose first frame arrived more than ``horizon`` seconds ago (only
possible if ``poll`` is not called) is discarded as ``stale``, and at most ``max_pending`` stamps are
held (the oldest is discarded beyond that). The last ``history`` released sets are kept for
:meth:`PDC.latest`.

Caveat: a PMU with a wrong clock that stamps frames far in the future makes their stamps due after
``wait`` and so marks everything older as released. When ``t_now`` and ``t_meas`` share a base
(lockstep), pass ``max_lead`` to reject frames stamped more than ``max_lead`` seconds ahead of
``t_now`` (counted as ``future``).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class AlignedSet:
    """Frames of one time stamp. ``missing`` is the sorted tuple of expected ids without a frame."""

    t_meas: float
    frames: dict[str, Any]
    complete: bool
    missing: tuple[str, ...]
    index: int = 0
    t_first: float = math.nan  # receiver time of the first frame's arrival [s]


@dataclass
class _Bucket:
    t_first: float
    frames: dict[str, Any] = field(default_factory=dict)


class PDC:
    """Time alignment of the frames of ``expected_ids``; see the module docstring."""

    def __init__(self, expected_ids: set[str] | frozenset[str] | list[str], wait: float, period: float, *,
                 horizon: float | None = None, max_pending: int = 1000, history: int = 64,
                 max_lead: float | None = None):
        ids = frozenset(expected_ids)
        if not ids or not all(isinstance(i, str) and i for i in ids):
            raise ValueError("expected_ids must be a non-empty set of non-empty strings")
        wait, period = float(wait), float(period)
        if not (math.isfinite(wait) and wait >= 0):
            raise ValueError(f"wait must be finite and >= 0, got {wait!r}")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be finite and > 0, got {period!r}")
        if horizon is None:
            horizon = max(1.0, 10.0 * wait, 50.0 * period)
        horizon = float(horizon)
        if not (horizon > wait):
            raise ValueError(f"horizon must be > wait, got {horizon!r}")
        if max_lead is not None and not (float(max_lead) >= 0):
            raise ValueError(f"max_lead must be >= 0, got {max_lead!r}")
        if max_pending < 1 or history < 1:
            raise ValueError("max_pending and history must be >= 1")
        self.expected_ids = ids
        self.wait, self.period, self.horizon = wait, period, horizon
        self.max_lead = None if max_lead is None else float(max_lead)
        self.max_pending = int(max_pending)
        self._tol = period / 100.0
        self._pending: dict[int, _Bucket] = {}
        self._released_k: int | None = None  # newest released (or discarded) grid index
        self._history: deque[AlignedSet] = deque(maxlen=int(history))
        self.released_complete = 0
        self.released_partial = 0
        self.late = 0
        self.duplicate = 0
        self.unknown = 0
        self.stale = 0
        self.bad_time = 0
        self.future = 0

    # ---- input ---------------------------------------------------------------------------------
    def grid_index(self, t_meas: float) -> int | None:
        """Grid index of a time stamp, None if non-finite or off the grid."""
        t = float(t_meas)
        if not math.isfinite(t):
            return None
        k = round(t / self.period)
        return k if abs(t - k * self.period) <= self._tol else None

    def push(self, pmu_id: str, t_meas: float, frame: Any, t_now: float) -> bool:
        """Offer one frame stamped ``t_meas`` arriving at ``t_now``; True if accepted."""
        if pmu_id not in self.expected_ids:
            self.unknown += 1
            return False
        k = self.grid_index(t_meas)
        if k is None:
            self.bad_time += 1
            return False
        if self.max_lead is not None and t_meas > t_now + self.max_lead:
            self.future += 1
            return False
        if self._released_k is not None and k <= self._released_k:
            self.late += 1
            return False
        b = self._pending.get(k)
        if b is None:
            self._prune(t_now)
            b = self._pending[k] = _Bucket(float(t_now))
            if len(self._pending) > self.max_pending:
                self._discard(min(self._pending))
                if k not in self._pending:  # the new one was the oldest
                    self.late += 1
                    return False
        elif pmu_id in b.frames:
            self.duplicate += 1
            return False
        b.frames[pmu_id] = frame
        return True

    # ---- output --------------------------------------------------------------------------------
    def poll(self, t_now: float, t_max: float | None = None) -> list[AlignedSet]:
        """Release due time stamps (and all older pending ones), oldest first; ``t_max``: only
        stamps up to that time (later ones stay pending even when due)."""
        self._prune(t_now)
        n = len(self.expected_ids)
        deadline = t_now - self.wait
        k_max = math.inf if t_max is None else t_max / self.period + 0.01
        due = [k for k, b in self._pending.items() if (len(b.frames) == n or b.t_first <= deadline) and k <= k_max]
        if not due:
            return []
        cutoff = max(due)
        out = [self._release(k) for k in sorted(k for k in self._pending if k <= cutoff)]
        return out

    def next_deadline(self) -> float | None:
        """Receiver time at which the next pending stamp becomes due (None if nothing pending);
        a complete stamp is due at its ``t_first``."""
        if not self._pending:
            return None
        n = len(self.expected_ids)
        return min(b.t_first if len(b.frames) == n else b.t_first + self.wait for b in self._pending.values())

    def latest(self, t_meas_max: float = math.inf) -> AlignedSet | None:
        """Newest released set with ``t_meas <= t_meas_max`` (within the grid tolerance), or None."""
        lim = t_meas_max + self._tol
        for s in reversed(self._history):
            if s.t_meas <= lim:
                return s
        return None

    def pending_times(self) -> list[float]:
        """Grid times of the stamps waiting for release, oldest first."""
        return [self._t(k) for k in sorted(self._pending)]

    @property
    def pending(self) -> int:
        """Number of time stamps waiting for release."""
        return len(self._pending)

    @property
    def released_until(self) -> float | None:
        """Grid time of the newest released (or discarded) stamp; frames at or before it are late."""
        return None if self._released_k is None else self._t(self._released_k)

    def stats(self) -> dict[str, int]:
        return {"released_complete": self.released_complete, "released_partial": self.released_partial,
                "late": self.late, "duplicate": self.duplicate, "unknown": self.unknown,
                "stale": self.stale, "bad_time": self.bad_time, "future": self.future,
                "pending": self.pending}

    # ---- internals -----------------------------------------------------------------------------
    def _t(self, k: int) -> float:
        return round(k * self.period, 12)

    def _advance(self, k: int) -> None:
        if self._released_k is None or k > self._released_k:
            self._released_k = k

    def _release(self, k: int) -> AlignedSet:
        b = self._pending.pop(k)
        missing = tuple(sorted(self.expected_ids.difference(b.frames)))
        complete = not missing
        if complete:
            self.released_complete += 1
        else:
            self.released_partial += 1
        self._advance(k)
        s = AlignedSet(self._t(k), b.frames, complete, missing, k, b.t_first)
        self._history.append(s)
        return s

    def _discard(self, k: int) -> None:
        del self._pending[k]
        self.stale += 1
        self._advance(k)

    def _prune(self, t_now: float) -> None:
        old = t_now - self.horizon
        stale = [k for k, b in self._pending.items() if b.t_first < old]
        if stale:  # discard also anything older, so that releases stay in time order
            kmax = max(stale)
            for k in sorted(k for k in self._pending if k <= kmax):
                self._discard(k)
