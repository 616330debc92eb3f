"""Why paper70 loses the N-1 contingencies data16m survives (28-29, 52-68, 45-51): the numbers of
plant/cases/paper70.md, "N-1 robustness". Open loop, PSSs only, PST's standard disturbance and step
schedule, the continuous low-voltage loads (``benchmarks/n1_sweep.py``'s runs).

* per corridor and variant (paper70 as shipped; G9 with data16m's lead-lag and limits at K = 7; G9
  without PSS; data16m): how the run ends, the share of time G9's field is at a +-5 pu ceiling after
  the fault, G9's angle from the centre of inertia at its first swing peaks;
* per corridor, the post-trip equilibrium: whether its power flow solves, and then its largest
  eigenvalue real part and least damping ratio (small-signal stability of where the plant should go);
* 45-51: the largest share of A5's 40 pu (G16) for which the post-trip power flow solves (the swing
  bus, G13 in NYPS, takes the rest), and data16m with and without PST's semantics (pst_compat).

    .venv/bin/python benchmarks/n1_causes.py [--corridor 28-29 ...]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

from plant.case import col_index, load_case  # noqa: E402
from plant.errors import ConvergenceError, GridMPCError, RunStopped  # noqa: E402
from plant.linearize import linearize  # noqa: E402
from plant.powerflow import solve_power_flow  # noqa: E402
from plant.scenario import line_fault_scenario  # noqa: E402
from plant.simulator import Simulator, unit_list  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

G9_ROWS = {"lead-lag K=7": [7, 10, 0.2, 0.1, 0.2, 0.1, 0.2, -0.05], "no G9 PSS": None}


def case_variant(name: str):
    c = load_case("data16m" if name == "data16m" else "paper70")
    if name in G9_ROWS:
        t = c.tables["pss"]
        r = [i for i in range(len(t)) if int(t[i, 1]) == 9][0]
        if G9_ROWS[name] is None:
            t[r, 2] = 0.0
        else:
            t[r, 2:] = G9_ROWS[name]
    return c


def without(case, a: int, b: int):
    c = case.copy()
    line = c.tables["line"]
    rows = [i for i in range(len(line)) if {int(line[i, 0]), int(line[i, 1])} == {a, b}][:1]   # as PST
    c.tables["line"][rows, col_index("line", "status")] = 0.0
    return c


def open_loop(ps: PowerSystem, a: int, b: int, apart: int | None) -> str:
    sim = Simulator(ps, line_fault_scenario(ps.network, a, b, duration=10.0), pst_steps=True)
    try:
        sim.run(10.0)
        end = "survives"
    except RunStopped as exc:
        end = f"{exc.kind.replace('_', ' ')} at {exc.t:.2f} s ({unit_list(exc.info.get('machines', []))})"
    rec = sim.rec
    after = rec.t > 0.2
    efd = rec.vex[after, 8]
    keep = np.ones(ps.mac.n, bool)
    if apart is not None:
        keep[apart] = False
    d = rec.delta()[after]
    M = ps.mac.H
    d9 = np.degrees(d[:, 8] - d[:, keep] @ M[keep] / M[keep].sum())
    i = np.flatnonzero((d9[1:-1] > d9[:-2]) & (d9[1:-1] >= d9[2:])) + 1
    peaks = ", ".join(f"{v:.0f}" for v in d9[i][:6])
    return f"{end}; G9 field at a ceiling {100 * np.mean(np.abs(efd) >= 4.99):.0f} % of the time; G9 peaks [deg] {peaks}"


def equilibrium(case) -> str:
    try:
        ps = PowerSystem(case)
    except (GridMPCError, np.linalg.LinAlgError) as exc:
        return f"no steady state ({str(exc)[:90]})"
    lam = np.linalg.eigvals(linearize(ps).A)
    osc = lam[lam.imag > 0.5]
    return f"max Re {lam.real.max():+.1e} s^-1, least damping {100 * (-osc.real / np.abs(osc)).min():.2f} %"


def transfer_limit() -> str:
    c0 = without(load_case("paper70"), 45, 51)
    bus = c0.tables["bus"]
    k = int(np.flatnonzero(bus[:, 0] == 68)[0])
    pg = bus[k, col_index("bus", "Pg")]

    def solves(s):
        c = c0.copy()
        c.tables["bus"][k, col_index("bus", "Pg")] = s * pg
        try:
            solve_power_flow(c)
            return True
        except ConvergenceError:
            return False

    if solves(1.0):
        return "the post-trip power flow solves at the nominal dispatch"
    lo, hi = 0.5, 1.0
    if not solves(lo):
        return "no post-trip power flow down to half of G16's output"
    for _ in range(10):
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if solves(m) else (lo, m)
    return (f"the post-trip power flow solves up to {lo:.3f} of G16's {pg:g} pu ({(1 - lo) * pg:.2f} pu taken up by "
            f"the swing bus), not at the nominal dispatch")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corridor", action="append", help="a-b (repeatable; default 28-29, 52-68, 45-51)")
    args = ap.parse_args()
    for cor in args.corridor or ["28-29", "52-68", "45-51"]:
        a, b = (int(v) for v in cor.split("-"))
        apart = 15 if (a, b) == (52, 68) else None      # G16's step-up: G16 alone on its island
        print(f"{cor}: post-trip equilibrium of paper70: {equilibrium(without(load_case('paper70'), a, b))}")
        for name in ("paper70", "lead-lag K=7", "no G9 PSS", "data16m"):
            print(f"  {name:13s} {open_loop(PowerSystem(case_variant(name), lv_load='continuous'), a, b, apart)}",
                  flush=True)
        if (a, b) == (45, 51):
            print(f"  {transfer_limit()}")
            for compat in (True, False):
                ps = PowerSystem(load_case("data16m"), lv_load="continuous", pst_compat=compat)
                print(f"  data16m pst_compat={compat}: {open_loop(ps, a, b, None)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
