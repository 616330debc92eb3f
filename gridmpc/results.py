"""Result files shared by every way of running the system (simulate, run, launch):
``timeseries.csv`` and ``summary.json`` (the figures: :mod:`gridmpc.figures`).

timeseries.csv columns: t [s]; omega_G<i> [pu]; delta_G<i> [rad, synchronous frame]; Pe_G<i> [pu on
100 MVA]; P_1_2, Q_1_2 (at bus 1 toward bus 2), P_9_8 (at bus 9), P_1_27 (at bus 1) [pu]; V_1, V_2
[pu]; closed-loop runs add u_G<i> (exciter supplementary input, pu) and u_TCSC (pu).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

MONITOR = ("1-2", "9-8", "1-27")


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
BUSES = (1, 2)


def timeseries_table(ps, rec, with_inputs: bool = False, start: int = 0) -> tuple[list[str], np.ndarray]:
    """Column names and data (rows = samples from index ``start``) for timeseries.csv."""
    gens = [int(g) for g in ps.gen_numbers]
    sl = slice(start, rec.n)
    cols = ["t"] + [f"omega_G{g}" for g in gens] + [f"delta_G{g}" for g in gens] + [f"Pe_G{g}" for g in gens]
    data = [rec.t[sl, None], rec.omega()[sl], rec.delta()[sl], rec.pe[sl]]
    S12, S98, S127 = rec.line("1-2")[sl], rec.line("9-8")[sl], rec.line("1-27")[sl]
    cols += ["P_1_2", "Q_1_2", "P_9_8", "P_1_27"]
    data.append(np.column_stack([S12.real, S12.imag, S98.real, S127.real]))
    bi = [ps.bus_idx[b] for b in BUSES]
    cols += [f"V_{b}" for b in BUSES]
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
    with open(tmp, "w") as fh:
        json.dump(_jsonable(obj), fh, indent=1)
    os.replace(tmp, path)



def columns(cols: list[str], data: np.ndarray) -> dict[str, np.ndarray]:
    """Column name -> data column."""
    return {c: data[:, i] for i, c in enumerate(cols)}
