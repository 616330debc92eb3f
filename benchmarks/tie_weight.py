"""coord2's tie-power weight on a case: J_omega, J_osc (its part without the centre-of-inertia
speed: what damping acts on) and J_omega - J_osc (mostly the common frequency), J_tie and the share of central MPC's improvement, for a range of
``r_tie`` (0 is coord1's cost with coord2's measurements), next to none, central, implicit
and coord1. Default: npcc48, 5 areas, both npcc48 scenarios, 20 s, the exact own state.

    .venv/bin/python benchmarks/tie_weight.py [--case npcc48 --areas npcc48-5areas]
        [--scenario npcc48-slg-111 npcc48-fault-bus35] [--r-tie 0 3e-8 3e-7 1e-6 3e-6] [--duration 20]
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

import gridmpc  # noqa: E402,F401  (single-threaded BLAS, as every gridmpc process)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="npcc48")
    ap.add_argument("--areas", default="npcc48-5areas")
    ap.add_argument("--estimator", default="coi")
    ap.add_argument("--scenario", nargs="+", default=["npcc48-slg-111", "npcc48-fault-bus35"])
    ap.add_argument("--r-tie", nargs="+", type=float, default=[0.0, 3e-8, 3e-7, 1e-6, 3e-6])
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args(argv)

    from area_controller.schemes import MPCSettings
    from gridmpc.runner import run_closed_loop
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    ps = PowerSystem(load_case(a.case))
    base = MPCSettings().validate()
    print(f"{a.case} / {a.areas} / {a.estimator}, {a.duration:g} s, exact own state; "
          f"load average {os.getloadavg()[0]:.1f}")
    for name in a.scenario:
        sc = load_scenario(name)
        runs = [("none", "none", base), ("central", "central", base), ("implicit", "implicit", base),
                ("coord1", "coord1", base)]
        runs += [(f"coord2, r_tie {r:g}", "coord2", replace(base, r_tie=r).validate()) for r in a.r_tie]
        out = {}
        for label, scheme, settings in runs:
            s = run_closed_loop(ps, sc, scheme, a.duration, areas=a.areas, settings=settings,
                                estimator=a.estimator).summary
            out[label] = s
        jn, jc = out["none"]["J_omega"], out["central"]["J_omega"]
        print(f"\n{name} (J_tie on {out['none']['tie_line']})")
        print("| scheme | J_omega [pu²s] | J_omega - J_osc | J_osc | J_tie [pu²s] | improvement |")
        print("|---|---|---|---|---|---|")
        for label, s in out.items():
            imp = (jn - s["J_omega"]) / (jn - jc) * 100 if jn != jc else float("nan")
            print(f"| {label} | {s['J_omega']:.4e} | {s['J_omega'] - s['J_osc']:.4e} | {s['J_osc']:.4e} "
                  f"| {s['J_tie']:.3g} | {imp:.1f} % |")


if __name__ == "__main__":
    main()
