"""QP solve times per controller, against PIQP's own speed on a box QP of the same size.

1. Closed loop (20 s, per scheme): each controller's QP time as the controller measures it (output-
   error term, linear term, PIQP update + solve, clipping: ``MPCController.solve_times``), median and
   p99, interior-point iterations per solve, and the run's wall time.
2. In the loop, the same QP call timed alone and, right after it, an anchor QP (below).
3. Side by side, interleaved in one loop so that the machine's load hits both alike: the QPs that
   central and coord2 solved in that run, replayed through ``MPCQP.solve`` (the project's call at its
   tolerances), against the anchor: PIQP's DenseSolver on a random box QP of the same size at PIQP's
   default tolerances (update of c + solve). The ratio of the project's median and p99 to the anchor's.

    .venv/bin/python benchmarks/qp_speed.py [--case paper70] [--areas paper70-2areas] [--reps 5]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import piqp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

from area_controller.build import build_controllers  # noqa: E402
from area_controller.qp import MPCQP  # noqa: E402
from gridmpc.runner import run_closed_loop  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402
from plant.system import PowerSystem  # noqa: E402


class Recording:
    """Wraps MPCQP.solve: keeps (x0, r, d) of every solve, times the call, and right after it (same
    cache and load) an update + solve of an anchor QP of the same size."""

    def __init__(self):
        self.calls: dict[int, tuple[MPCQP, list]] = {}
        self.times: dict[int, tuple[list, list]] = {}
        self._orig = MPCQP.solve
        self._rng = np.random.default_rng(1)
        self._anchors: dict[int, tuple] = {}

    def __enter__(self):
        orig, calls, times = self._orig, self.calls, self.times

        def solve(qp, x0, r, d=None, u_prev=None):
            calls.setdefault(id(qp), (qp, []))[1].append((np.copy(x0), np.copy(r), None if d is None else np.copy(d)))
            if id(qp) not in self._anchors:
                self._anchors[id(qp)] = anchor_solver(qp.pred.n_var, self._rng)
            s, cs = self._anchors[id(qp)]
            t0 = time.perf_counter()
            res = orig(qp, x0, r, d, u_prev)
            t1 = time.perf_counter()
            s.update(c=cs[len(calls[id(qp)][1]) % len(cs)])
            s.solve()
            t2 = time.perf_counter()
            tp, ta = times.setdefault(id(qp), ([], []))
            tp.append(t1 - t0)
            ta.append(t2 - t1)
            return res

        MPCQP.solve = solve
        return self

    def __exit__(self, *exc):
        MPCQP.solve = self._orig


def anchor_solver(n: int, rng) -> tuple[piqp.DenseSolver, list[np.ndarray]]:
    """PIQP DenseSolver, default settings, on a random box QP with n variables (|x| <= 1, P = M'M/3n
    with M (3n, n) normal, plus 1e-3 I), and linear terms that leave some bounds active."""
    M = rng.standard_normal((3 * n, n))
    P = np.asfortranarray(M.T @ M / (3 * n) + 1e-3 * np.eye(n))
    s = piqp.DenseSolver()
    s.settings.verbose = False
    s.setup(P, np.zeros(n), None, None, None, None, None, -np.ones(n), np.ones(n))
    return s, [rng.standard_normal(n) for _ in range(64)]


def pct(ts) -> tuple[float, float]:
    ts = np.asarray(ts) * 1e3
    return float(np.median(ts)), float(np.percentile(ts, 99))


def closed_loop(ps, sc, areas, schemes, duration):
    print(f"closed loop, {ps.case.name} / {sc.name}, {duration:g} s, areas {areas}")
    print(f"{'scheme':9s} {'controller':10s} {'vars':>5s} {'states':>6s} {'median ms':>10s} {'p99 ms':>8s} "
          f"{'iter/solve':>10s} {'eps_abs':>8s} {'build s':>8s} {'run s':>7s}")
    rec = Recording()
    for scheme in schemes:
        t0 = time.perf_counter()
        bundles = build_controllers(ps, scheme, areas)
        build = time.perf_counter() - t0
        with rec if scheme in ("central", "coord2") else _null():
            res = run_closed_loop(ps, sc, scheme, duration, areas=areas, bundles=bundles)
        if not bundles:
            print(f"{scheme:9s} {'-':10s} {'-':>5s} {'-':>6s} {'-':>10s} {'-':>8s} {'-':>10s} {'-':>8s} "
                  f"{build:8.2f} {res.wall_s:7.2f}")
        for b in bundles:
            med, p99 = pct(b.mpc.solve_times)
            qp = b.mpc.qp
            print(f"{scheme:9s} {b.name:10s} {qp.pred.n_var:5d} {b.model.n:6d} {med:10.3f} {p99:8.3f} "
                  f"{qp.iterations / max(qp.solves, 1):10.2f} {qp.eps_abs:8.0e} {build:8.2f} {res.wall_s:7.2f}")
    if rec.times:
        print("\nin the loop: MPCQP.solve and, right after it, the anchor (PIQP DenseSolver box QP, same n, "
              "default tolerances)")
        print(f"{'n':>3s} {'solves':>6s} {'project med/p99 ms':>19s} {'anchor med/p99 ms':>18s} "
              f"{'ratio med':>9s} {'ratio p99':>9s}")
        for key, (tp, ta) in rec.times.items():
            (pm, pp), (am, ap) = pct(tp), pct(ta)
            print(f"{rec.calls[key][0].pred.n_var:3d} {len(tp):6d} {pm:9.3f}/{pp:8.3f} {am:8.3f}/{ap:8.3f} "
                  f"{pm / am:9.2f} {pp / ap:9.2f}")
    return rec.calls


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def side_by_side(calls, reps: int):
    print(f"\nside by side ({reps} passes over the recorded solves, interleaved): project = MPCQP.solve, "
          "anchor = PIQP DenseSolver box QP, same n, default tolerances")
    print(f"{'qp':>4s} {'n':>3s} {'solves':>6s} {'project med/p99 ms':>19s} {'iter':>5s} "
          f"{'anchor med/p99 ms':>18s} {'iter':>5s} {'ratio med':>9s} {'ratio p99':>9s}")
    rng = np.random.default_rng(0)
    for k, (qp, data) in enumerate(calls.values()):
        n = qp.pred.n_var
        s, cs = anchor_solver(n, rng)
        tp, ta, ip, ia = [], [], [], []
        for _ in range(reps):
            for j, (x0, r, d) in enumerate(data):
                t0 = time.perf_counter()
                res = qp.solve(x0, r, d)
                t1 = time.perf_counter()
                s.update(c=cs[j % len(cs)])
                s.solve()
                t2 = time.perf_counter()
                tp.append(t1 - t0)
                ta.append(t2 - t1)
                ip.append(res.iterations)
                ia.append(s.result.info.iter)
        (pm, pp), (am, ap) = pct(tp), pct(ta)
        print(f"{k:4d} {n:3d} {len(data):6d} {pm:9.3f}/{pp:8.3f} {np.mean(ip):5.2f} {am:8.3f}/{ap:8.3f} "
              f"{np.mean(ia):5.2f} {pm / am:9.2f} {pp / ap:9.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="paper70")
    ap.add_argument("--areas", default="paper70-2areas")
    ap.add_argument("--scenario", default="fault-bus1")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--schemes", default="none,central,implicit,coord1,coord2")
    a = ap.parse_args(argv)
    ps = PowerSystem(load_case(a.case))
    calls = closed_loop(ps, load_scenario(a.scenario), a.areas, a.schemes.split(","), a.duration)
    if calls:
        side_by_side(calls, a.reps)


if __name__ == "__main__":
    main()
