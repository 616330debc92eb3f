"""Least-damped inter-area mode (0.1-1 Hz) of the closed loop's linear model, per scheme, against the
PSSs (or, on npcc48, nothing) alone.

The plant's linearization at its operating point (all inputs), discretized with the control period
(zero-order hold), closed by each MPC's unconstrained control law: with no output-error term the
first move is linear in the model state, u = G x_model, G = -(S P^-1 Kx)[:nu] (``MPCQP``), and the
model state is the ideal/centre-of-inertia estimator's T (x_plant - x0). Schemes central and implicit
(coord1 and coord2 carry the previous step's prediction in their output-error term: not a static
gain, not done here). Valid while no input bound is active.

    .venv/bin/python benchmarks/closed_loop_modes.py [--case npcc48] [--areas npcc48-5areas npcc48-10areas]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import cho_solve

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

import gridmpc  # noqa: E402,F401
from area_controller.build import build_controllers  # noqa: E402
from area_controller.discretize import zoh  # noqa: E402
from area_controller.areas import config_estimator  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.linearize import linearize  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

BAND = (0.1, 1.0)


def least_damped(mu: np.ndarray, dt: float) -> tuple[float, float]:
    """(damping ratio, frequency [Hz]) of the least-damped discrete eigenvalue in BAND."""
    lam = np.log(mu.astype(complex)) / dt
    f = np.abs(lam.imag) / (2 * np.pi)
    z = -lam.real / np.abs(lam)
    sel = (f >= BAND[0]) & (f <= BAND[1])
    k = np.flatnonzero(sel)[np.argmin(z[sel])]
    return float(z[k]), float(f[k])


def gain(b, ps) -> np.ndarray:
    """(n_inputs of the plant, n_plant_states) u = G (x - x0) of one controller."""
    qp = b.mpc.qp
    nu = qp.pred.nu
    K = -(qp._S[:, None] * cho_solve(qp._chol, qp._Kx))[:nu]        # (nu, model states)
    G = np.zeros((len(ps.input_names), len(ps.state_names)))
    G[np.ix_(b.u_index, b.estimator.cols)] = K @ b.estimator.T
    return G


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="npcc48")
    ap.add_argument("--areas", nargs="+", default=["npcc48-5areas", "npcc48-10areas"])
    a = ap.parse_args(argv)
    ps = PowerSystem(load_case(a.case))
    lm = linearize(ps)
    idx = [ps.state_names.index(s) for s in lm.state_names]
    dt = 0.1
    Ad, Bd = zoh(lm.A, lm.B, dt)
    z, f = least_damped(np.linalg.eigvals(Ad), dt)
    print(f"{a.case}: open loop (no MPC) least-damped inter-area mode {f:.3f} Hz, {100 * z:.2f} %")
    runs = [("central", None)] + [("implicit", ar) for ar in a.areas]
    for scheme, areas in runs:
        est = (config_estimator(areas) or "boundary") if areas else "boundary"
        bundles = build_controllers(ps, scheme, areas, estimator="coi" if est == "coi" else "boundary")
        if est == "boundary" and scheme != "central":
            print(f"{scheme} {areas}: boundary estimator, not a static map of the state: skipped")
            continue
        G = sum(gain(b, ps) for b in bundles)
        Acl = Ad + Bd @ G[:, idx]
        mu = np.linalg.eigvals(Acl)
        stable = np.abs(mu).max() < 1.0 + 1e-9
        z, f = least_damped(mu, dt)
        print(f"{scheme:8s} {areas or '':16s}: least-damped inter-area mode {f:.3f} Hz, {100 * z:.2f} %"
              f"{'' if stable else ' (UNSTABLE closed loop)'}")


if __name__ == "__main__":
    main()
