"""``modes_measured`` of a run's summary: the mode meter (:mod:`wams.modemeter`) on the recorded
tie-line flows and inter-area angle differences, after each disturbance and over sliding windows.

Signals (what a WAMS oscillation monitor would watch): the tie flows of timeseries.csv (P_1_2,
P_9_8, P_1_27 [pu], then the case's other monitored lines; a line that is out of service, flat, is
left out) and, for every pair of
neighbouring areas, the difference of their centre-of-inertia rotor angles ``dtheta_<a>_<b>``
[rad]. One set of poles is fitted to all signals of a window together; each signal's entry is the
mode of largest amplitude on it in the inter-area band (``BAND``), the valid ones first.

Windows: ``disturbance`` -- from ``SETTLE`` s after a disturbance (scenario events and injected
grid faults closer than ``GAP`` s form one) to the next one or the end of the run; ``sliding`` --
``WINDOW`` s every ``STEP`` s over the whole run; ``ambient`` -- the correlation-based estimate
(:func:`wams.modemeter.ambient`, ``AMBIENT_LAGS_S`` s of lags) over the whole run, when it lasts
at least ``AMBIENT_SPAN`` times that (200 s: it needs random excitation and many periods).
"""
from __future__ import annotations

import math

import numpy as np

from wams.modemeter import AMBIENT_SPAN, VALID, ambient, ringdown

TIES = ("P_1_2", "P_9_8", "P_1_27")
BAND = (0.1, 1.0)     # Hz: inter-area modes
SETTLE = 0.5          # s after the last event of a disturbance before its ringdown window opens
GAP = 1.0             # s: events closer than this are one disturbance
WINDOW, STEP = 10.0, 5.0
AMBIENT_LAGS_S = 5.0  # s of correlation lags of the ambient estimate


def disturbances(times) -> list[tuple[float, float]]:
    """(first, last) event time of each cluster of event times (gaps < GAP s)."""
    ts = sorted(float(t) for t in times)
    out: list[list[float]] = []
    for t in ts:
        if out and t - out[-1][1] < GAP:
            out[-1][1] = t
        else:
            out.append([t, t])
    return [(a, b) for a, b in out]


def flow_columns(cols) -> list[str]:
    """The line-flow columns of a time series: P_1_2, P_9_8, P_1_27 first, then the case's other
    monitored lines (a P_ column with its Q_)."""
    return [c for c in TIES if c in cols] + [c for c in cols if c.startswith("P_") and c not in TIES
                                            and f"Q_{c[2:]}" in cols]


def signals(cols: dict, ps=None, areas=None) -> tuple[list[str], np.ndarray]:
    """The mode meter's channels from timeseries columns: tie flows that carry power, and the
    areas' centre-of-inertia angle differences (``areas``: an AreaSet, with ``ps`` for inertias)."""
    names, data = [], []
    for c in flow_columns(cols):
        if c in cols and np.max(np.abs(cols[c][-max(1, len(cols[c]) // 10):])) > 1e-4:
            names.append(c)
            data.append(cols[c])
    if areas is not None and ps is not None:
        M = ps.mac.H / ps.mac.s
        gens = [int(g) for g in ps.gen_numbers]
        coi = {}
        for a in areas.areas:
            idx = [gens.index(g) for g in a.generators if f"delta_G{g}" in cols]
            if idx:
                w = M[idx] / M[idx].sum()
                coi[a.name] = sum(w[j] * cols[f"delta_G{gens[i]}"] for j, i in enumerate(idx))
        done = set()
        for a in areas.areas:
            for b in a.neighbours:
                pair = tuple(sorted((a.name, b)))
                if pair in done or pair[0] not in coi or pair[1] not in coi:
                    continue
                done.add(pair)
                names.append(f"dtheta_{pair[0]}_{pair[1]}")
                data.append(coi[pair[0]] - coi[pair[1]])
    return names, (np.column_stack(data) if data else np.zeros((len(cols.get("t", [])), 0)))


def _entries(est, window: str, extra: dict) -> list[dict]:
    out = []
    for c, name in enumerate(est.channels):
        m = est.dominant(c, *BAND, valid=VALID) or est.dominant(c, *BAND)
        if m is None or m.amplitude[c] <= 0:
            continue
        out.append({"signal": name, "t_start": round(est.t_start, 6), "t_end": round(est.t_end, 6),
                    "freq_hz": m.freq_hz, "damping": m.damping, "amplitude": float(m.amplitude[c]),
                    "validity": round(m.validity, 4), "window": window, **extra})
    return out


def measured_modes(cols: dict, event_times, ps=None, areas=None, window: float = WINDOW,
                   step: float = STEP) -> list[dict]:
    """The summary's ``modes_measured`` list: {signal, t_start, t_end, freq_hz, damping [ratio],
    amplitude [signal units; ambient: of the correlation function], validity [0-1], window
    ("disturbance", "sliding" or "ambient"), and for
    disturbance windows ``disturbance_t`` (its first event)}."""
    t = np.asarray(cols["t"], float)
    names, Y = signals(cols, ps, areas)
    if not names or t.size < 4:
        return []
    out = []
    dist = disturbances(event_times)
    for i, (a, b) in enumerate(dist):
        lo = b + SETTLE
        hi = dist[i + 1][0] if i + 1 < len(dist) else t[-1]
        if hi - lo >= 2.0:
            out += _entries(ringdown(t, Y, names, t_start=lo, t_end=hi), "disturbance", {"disturbance_t": a})
    a = t[0]
    while a + window <= t[-1] + 1e-6:
        out += _entries(ringdown(t, Y, names, t_start=a, t_end=a + window), "sliding", {})
        a += step
    if t[-1] - t[0] >= AMBIENT_SPAN * AMBIENT_LAGS_S:
        out += _entries(ambient(t, Y, names, lags_s=AMBIENT_LAGS_S), "ambient", {})
    return out


def first_damping(modes: list[dict], signal: str | None = None) -> tuple[float, float, str | None]:
    """(damping, freq_hz, signal) of the first disturbance window's valid entry on ``signal`` (the
    first tie signal present by default); nan if there is none."""
    dis = [m for m in modes if m["window"] == "disturbance" and m["validity"] >= VALID]
    if signal is None:
        sigs = [m["signal"] for m in dis if m["signal"].startswith("P_")]
        signal = sigs[0] if sigs else None
    for m in dis:
        if m["signal"] == signal:
            return m["damping"], m["freq_hz"], signal
    return math.nan, math.nan, signal

