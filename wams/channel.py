"""One-way communication link model (latency, jitter, loss, reordering, fault windows).

Time base: seconds on any clock the caller chooses; the link never reads a clock itself. In a
lockstep simulation the caller passes the simulation time, in a wall-clock run ``time.monotonic()``.
Sender and receiver must use the same clock for one link.

Semantics
---------
* ``send(item, t_send)`` decides loss at send time and, if kept, schedules the arrival
  ``t_send + max(0, latency + extra_latency + jitter * N(0, 1))``. With ``reorder=False`` arrivals
  are forced FIFO: ``arrival = max(arrival, last scheduled arrival)`` (a queue; a message never
  overtakes an earlier one). With ``reorder=True`` arrivals follow the sampled delays.
* Loss: independent Bernoulli(``loss``) per message, or a Gilbert-Elliott two-state chain when
  ``burst`` is given (the state steps once per sent message, before the loss decision; the good
  state loses with ``loss``, the bad state with ``loss_in_bad``; the chain starts good).
* Fault windows (``set_extra_latency``, ``set_loss_burst``, ``set_partition``) apply to messages
  whose ``t_send`` lies in ``[start, until)``; they expire by themselves. A new call of the same kind
  replaces the previous window. A partition drops every message sent during it; a loss burst adds an
  independent loss cause: ``p_drop = 1 - (1 - p_model) * (1 - prob)``. Messages already in flight
  are not affected by windows opened later.
* ``deliver(t_now)`` pops every message with ``t_arrival <= t_now`` in arrival order, ties in send
  order.
* Determinism: ``numpy.random.default_rng(seed)`` is split into independent streams for loss, the
  burst chain and the delay; each send consumes exactly one number of each, whatever the windows, so
  a given (config, seed, call sequence) always gives the same result and opening a fault window
  does not shift the random sequence of later messages.
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


def _check_prob(name: str, p: float) -> float:
    p = float(p)
    if not (0.0 <= p <= 1.0):  # also rejects NaN
        raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
    return p


def _check_nonneg(name: str, x: float) -> float:
    x = float(x)
    if not (math.isfinite(x) and x >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {x!r}")
    return x


def _check_time(name: str, t: float) -> float:
    t = float(t)
    if math.isnan(t):
        raise ValueError(f"{name} must be a number, got NaN")
    return t


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst loss chain; transition probabilities are per sent message."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_good_to_bad", "p_bad_to_good", "loss_in_bad"):
            object.__setattr__(self, name, _check_prob(f"burst.{name}", getattr(self, name)))

    def p_bad(self) -> float:
        """Stationary probability of the bad state."""
        s = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / s if s > 0 else 0.0

    def mean_loss(self, loss_in_good: float = 0.0) -> float:
        """Long-run loss probability."""
        pb = self.p_bad()
        return pb * self.loss_in_bad + (1.0 - pb) * loss_in_good


@dataclass(frozen=True)
class LinkConfig:
    """Link impairments: latency and jitter [s] (jitter = std dev of a Gaussian added to latency),
    loss probability [0..1], reorder flag, optional Gilbert-Elliott burst loss (a
    :class:`GilbertElliott`, a 3-sequence or a mapping with its field names)."""

    latency: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    reorder: bool = False
    burst: GilbertElliott | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "latency", _check_nonneg("latency", self.latency))
        object.__setattr__(self, "jitter", _check_nonneg("jitter", self.jitter))
        object.__setattr__(self, "loss", _check_prob("loss", self.loss))
        if not isinstance(self.reorder, (bool, np.bool_)):
            raise ValueError(f"reorder must be a bool, got {self.reorder!r}")
        object.__setattr__(self, "reorder", bool(self.reorder))
        b = self.burst
        if b is None or isinstance(b, GilbertElliott):
            return
        if isinstance(b, Mapping):
            unknown = set(b) - {"p_good_to_bad", "p_bad_to_good", "loss_in_bad"}
            if unknown:
                raise ValueError(f"burst: unknown keys {sorted(unknown)}")
            b = GilbertElliott(**b)
        elif isinstance(b, (tuple, list)) and len(b) in (2, 3):
            b = GilbertElliott(*b)
        else:
            raise ValueError(f"burst must be GilbertElliott, (p_gb, p_bg[, loss_in_bad]) or a mapping, got {b!r}")
        object.__setattr__(self, "burst", b)


class _Stream:
    """Scalar draws from a generator, fetched in blocks (one numpy call per ``size`` draws)."""

    __slots__ = ("_rng", "_normal", "_size", "_buf", "_i")

    def __init__(self, rng: np.random.Generator, normal: bool, size: int = 512):
        self._rng, self._normal, self._size = rng, normal, size
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self._i >= len(self._buf):
            block = self._rng.standard_normal(self._size) if self._normal else self._rng.random(self._size)
            self._buf = block.tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class _Window:
    __slots__ = ("start", "until", "value")

    def __init__(self, start: float, until: float, value: float):
        self.start, self.until, self.value = start, until, value


class Link:
    """A one-way link with a seeded impairment model; see the module docstring for semantics.

    Counters: ``sent`` (every ``send`` call), ``dropped``, ``delivered``, ``in_flight``; the identity
    ``sent == delivered + dropped + in_flight`` always holds.
    """

    def __init__(self, config: LinkConfig | None = None, seed: int | None = None, *, delay_window: int = 10000):
        self.config = config if config is not None else LinkConfig()
        if not isinstance(self.config, LinkConfig):
            raise ValueError(f"config must be a LinkConfig, got {type(self.config).__name__}")
        if delay_window < 1:
            raise ValueError("delay_window must be >= 1")
        r_loss, r_state, r_delay = np.random.default_rng(seed).spawn(3)
        self._u_loss = _Stream(r_loss, normal=False)
        self._u_state = _Stream(r_state, normal=False)
        self._z_delay = _Stream(r_delay, normal=True)
        self._bad = False
        self._heap: list[tuple[float, int, float, Any]] = []
        self._seq = 0
        self._last_arrival = -math.inf
        self._extra: _Window | None = None
        self._burst: _Window | None = None
        self._partition: _Window | None = None
        self.sent = 0
        self.dropped = 0
        self.dropped_loss = 0
        self.dropped_partition = 0
        self.delivered = 0
        # delay statistics: exact count/sum/max, median and p99 over the last `delay_window` samples
        self._ring = np.empty(delay_window)
        self._ring_n = 0
        self._delay_sum = 0.0
        self._delay_max = -math.inf

    # ---- fault windows -------------------------------------------------------------------------
    def set_extra_latency(self, seconds: float, until: float, *, start: float = -math.inf) -> None:
        """Add ``seconds`` to the latency of messages sent in ``[start, until)``."""
        self._extra = _Window(_check_time("start", start), _check_time("until", until),
                              _check_nonneg("extra latency", seconds))

    def set_loss_burst(self, prob: float, until: float, *, start: float = -math.inf) -> None:
        """Extra independent loss with probability ``prob`` for messages sent in ``[start, until)``."""
        self._burst = _Window(_check_time("start", start), _check_time("until", until),
                              _check_prob("loss burst prob", prob))

    def set_partition(self, until: float, *, start: float = -math.inf) -> None:
        """Drop every message sent in ``[start, until)``."""
        self._partition = _Window(_check_time("start", start), _check_time("until", until), 1.0)

    def clear_impairments(self) -> None:
        """Remove all fault windows now."""
        self._extra = self._burst = self._partition = None

    def _active(self, name: str, t: float) -> _Window | None:
        w = getattr(self, name)
        if w is None:
            return None
        if t >= w.until:  # expired: forget it
            setattr(self, name, None)
            return None
        return w if t >= w.start else None

    def active_impairments(self, t: float) -> dict[str, float]:
        """Fault windows in force at time ``t`` (name -> value)."""
        out = {}
        for key, name in (("extra_latency", "_extra"), ("loss_burst", "_burst"), ("partition", "_partition")):
            w = getattr(self, name)
            if w is not None and w.start <= t < w.until:
                out[key] = w.value
        return out

    # ---- data path -----------------------------------------------------------------------------
    def send(self, item: Any, t_send: float) -> bool:
        """Offer ``item`` to the link at ``t_send`` [s]; False if it is dropped."""
        t_send = float(t_send)
        if not math.isfinite(t_send):
            raise ValueError(f"t_send must be finite, got {t_send!r}")
        cfg = self.config
        self.sent += 1
        # one draw of each stream per message, always (keeps the random sequence independent of windows)
        u_loss = self._u_loss()
        u_state = self._u_state()
        z = self._z_delay()

        p = cfg.loss
        if cfg.burst is not None:
            b = cfg.burst
            if self._bad:
                self._bad = u_state >= b.p_bad_to_good
            else:
                self._bad = u_state < b.p_good_to_bad
            if self._bad:
                p = b.loss_in_bad
        if self._active("_partition", t_send) is not None:
            self.dropped += 1
            self.dropped_partition += 1
            return False
        w = self._active("_burst", t_send)
        if w is not None:
            p = 1.0 - (1.0 - p) * (1.0 - w.value)
        if u_loss < p:
            self.dropped += 1
            self.dropped_loss += 1
            return False

        latency = cfg.latency
        w = self._active("_extra", t_send)
        if w is not None:
            latency += w.value
        t_arr = t_send + max(0.0, latency + cfg.jitter * z)
        if not cfg.reorder:
            t_arr = max(t_arr, self._last_arrival)
        self._last_arrival = max(self._last_arrival, t_arr)
        heapq.heappush(self._heap, (t_arr, self._seq, t_send, item))
        self._seq += 1
        return True

    def deliver(self, t_now: float) -> list[tuple[float, Any]]:
        """Pop every message with ``t_arrival <= t_now``: a list of ``(t_arrival, item)`` in arrival order."""
        heap = self._heap
        out: list[tuple[float, Any]] = []
        delays: list[float] = []
        while heap and heap[0][0] <= t_now:
            t_arr, _, t_send, item = heapq.heappop(heap)
            out.append((t_arr, item))
            delays.append(t_arr - t_send)
        if len(delays) == 1:           # the usual case: no numpy for one value
            d = delays[0]
            self.delivered += 1
            self._delay_sum += d
            if d > self._delay_max:
                self._delay_max = d
            self._ring[self._ring_n % self._ring.size] = d
            self._ring_n += 1
        elif delays:
            self.delivered += len(delays)
            self._record(np.asarray(delays))
        return out

    def next_arrival(self) -> float | None:
        """Arrival time of the next message in flight, None if none."""
        return self._heap[0][0] if self._heap else None

    @property
    def in_flight(self) -> int:
        return len(self._heap)

    def __len__(self) -> int:
        return len(self._heap)

    # ---- statistics ----------------------------------------------------------------------------
    def _record(self, d: np.ndarray) -> None:
        self._delay_sum += float(d.sum())
        self._delay_max = max(self._delay_max, float(d.max()))
        cap = self._ring.size
        if d.size >= cap:
            self._ring[:] = d[-cap:]
            self._ring_n += d.size
            return
        i = self._ring_n % cap
        j = i + d.size
        if j <= cap:
            self._ring[i:j] = d
        else:
            self._ring[i:] = d[: cap - i]
            self._ring[: j - cap] = d[cap - i:]
        self._ring_n += d.size

    def stats(self) -> dict[str, Any]:
        """Counters and a summary of delivered delays [s]: count, mean and max over all deliveries,
        median and p99 over the last ``delay_window`` ones (NaN when nothing was delivered)."""
        n = self.delivered
        if n:
            window = self._ring[: min(self._ring_n, self._ring.size)]
            med, p99 = np.percentile(window, [50.0, 99.0])
            delay = {"count": n, "mean": self._delay_sum / n, "median": float(med),
                     "p99": float(p99), "max": self._delay_max}
        else:
            nan = math.nan
            delay = {"count": 0, "mean": nan, "median": nan, "p99": nan, "max": nan}
        return {"sent": self.sent, "dropped": self.dropped, "dropped_loss": self.dropped_loss,
                "dropped_partition": self.dropped_partition, "delivered": self.delivered,
                "in_flight": self.in_flight, "delay": delay}
