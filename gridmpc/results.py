"""Result files shared by every way of running the system (simulate, run, launch):
``timeseries.csv`` and ``summary.json`` (the figures: :mod:`gridmpc.figures`).

timeseries.csv columns: t [s]; omega_G<i> [pu] and delta_G<i> [rad, synchronous frame] of every
machine; Pe_G<i> [pu on 100 MVA]; P_a_b, Q_a_b of every monitored line a-b (at bus a toward b,
[pu]; the case's monitored lines, PST's lmon_con, or NETS-NYPS's 1-2, 9-8, 1-27); V_<b> [pu] at the
monitored lines' buses (every machine's terminal bus when no line is monitored); closed-loop runs add
u_G<i> (exciter supplementary input, pu) and u_TCSC (pu).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

MONITOR = ("1-2", "9-8", "1-27")   # the NETS-NYPS ties (plant.simulator.Simulator.DEFAULT_MONITOR)


def check_out_dir(out) -> Path:
    """Refuse an output folder that cannot be one (an existing file, or under one) before any work.

    Raises :class:`plant.errors.SettingsError`; the folder itself is made later, by the writer."""
    from plant.errors import SettingsError

    p = Path(out)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                what = "is a file" if q == p else f"is under {q}, which is a file"
                raise SettingsError(f"--out {out}: {what}, not a folder")
            if not os.access(q, os.W_OK | os.X_OK):
                raise SettingsError(f"--out {out}: {q} is not writable")
            break
    return p


def voltage_buses(ps, monitor: list[str]) -> list[int]:
    """Buses whose voltage magnitude goes to timeseries.csv: the monitored lines' ends, in order
    (every machine's terminal bus when no line is monitored)."""
    out: list[int] = []
    for name in monitor:
        for b in name.split("-"):
            if int(b) not in out:
                out.append(int(b))
    if not out:
        out = list(dict.fromkeys(int(ps.bus_numbers[b]) for b in ps.mac.bus))
    return out


def timeseries_table(ps, rec, with_inputs: bool = False, start: int = 0) -> tuple[list[str], np.ndarray]:
    """Column names and data (rows = samples from index ``start``) for timeseries.csv."""
    gens = [int(g) for g in ps.gen_numbers]
    sl = slice(start, rec.n)
    cols = ["t"] + [f"omega_G{g}" for g in gens] + [f"delta_G{g}" for g in gens] + [f"Pe_G{g}" for g in gens]
    data = [rec.t[sl, None], rec.omega()[sl], rec.delta()[sl], rec.pe[sl]]
    monitor = list(rec.sim.monitor_names)
    for name in monitor:
        S = rec.line(name)[sl]
        tag = name.replace("-", "_")
        cols += [f"P_{tag}", f"Q_{tag}"]
        data.append(np.column_stack([S.real, S.imag]))
    buses = voltage_buses(ps, monitor)
    bi = [ps.bus_idx[b] for b in buses]
    cols += [f"V_{b}" for b in buses]
    data.append(np.abs(rec.V[sl][:, bi]))
    if with_inputs:
        n = rec.n - start
        u = np.zeros((n, len(gens)))
        uu = rec.u[sl]
        for j, g in enumerate(gens):
            k = ps.input_index.get(f"exc_G{g}")
            if k is not None:
                u[:, j] = uu[:, k]
        cols += [f"u_G{g}" for g in gens] + ["u_TCSC"]
        kt = [ps.input_index[n_] for n_ in ps.input_names if n_.startswith("tcsc_")]
        ut = uu[:, kt[0]] if kt else np.zeros(n)
        data += [u, ut[:, None]]
    return cols, np.column_stack(data)


def write_csv(path: Path, cols: list[str], data: np.ndarray) -> None:
    """Write a CSV with a header line; atomically (temp file + rename)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(",".join(cols) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.15g")
    os.replace(tmp, path)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        cols = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(cols)}


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def write_json(path: Path, obj: dict) -> None:
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "w") as fh:
            json.dump(_jsonable(obj), fh, indent=1)
        os.replace(tmp, path)
    except BaseException:
        try:                      # no half-written .tmp left behind (a full disk, a signal)
            tmp.unlink()
        except OSError:
            pass
        raise



def columns(cols: list[str], data: np.ndarray) -> dict[str, np.ndarray]:
    """Column name -> data column."""
    return {c: data[:, i] for i, c in enumerate(cols)}
