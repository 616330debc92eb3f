"""Area configurations of npcc48 from its slow-coherent groups (written to area_controller/configs/).

    .venv/bin/python tools/npcc48_areas.py [--groups 5 10] [--print]

Slow coherency (Chow's grouping): the electromechanical model d2(delta)/dt2 = K delta is read from the
case's linearization at its operating point (K = omega_b * d(domega/dt)/d(delta), the other states
held: the synchronizing-torque matrix of the machine angles). Its r slowest modes (the common mode
included) give the 48 x r matrix V; column-pivoted QR of V' picks r reference machines, and each
machine joins the reference whose column of L = V V_ref^-1 is largest in its row (the machines that
swing with it in the slow modes). Buses go to the group of the nearest generator terminal by
reactance distance along the lines (a graph Voronoi partition: every area is connected); a
generator's terminal bus is in its own group by construction.

Groups are named by their reference machine (A_G<ref>), ordered by their lowest generator number.
"""
from __future__ import annotations

import argparse
import heapq
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import qr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gridmpc  # noqa: E402,F401  (single-threaded BLAS)
from plant.case import load_case  # noqa: E402
from plant.linearize import linearize  # noqa: E402
from plant.system import PowerSystem  # noqa: E402


def synchronizing_matrix(ps: PowerSystem) -> np.ndarray:
    """K (n_gen, n_gen): d2(delta_i)/dt2 = sum_j K_ij delta_j with every other state held."""
    lm = linearize(ps)
    names = lm.state_names
    d = [names.index(f"G{g}.delta") for g in ps.gen_numbers]
    w = [names.index(f"G{g}.omega") for g in ps.gen_numbers]
    return ps.omega_b * lm.A[np.ix_(w, d)]


def slow_coherent_groups(K: np.ndarray, r: int) -> tuple[list[list[int]], np.ndarray]:
    """Machine index groups (r of them) and the r slowest angular frequencies [rad/s]."""
    lam, vec = np.linalg.eig(K)
    order = np.argsort(-lam.real)              # least negative first: the slowest (0 = common mode)
    V = np.real(vec[:, order[:r]])
    _, _, piv = qr(V.T, pivoting=True)
    refs = piv[:r]
    L = V @ np.linalg.inv(V[refs])
    member = np.argmax(L, axis=1)
    member[refs] = np.arange(r)
    groups = [sorted(np.flatnonzero(member == k).tolist()) for k in range(r)]
    return groups, np.sqrt(np.maximum(-lam.real[order[:r]], 0.0))


def control_areas(K: np.ndarray, has_input: np.ndarray, n_areas: int) -> tuple[list[list[int]], int, np.ndarray]:
    """n_areas groups of machine indices, each with at least one exciter input: the slow-coherent
    groups for the smallest r that gives n_areas groups with inputs; a group without inputs (classical
    machines only: the data's external equivalents) joins the group with inputs it is most strongly
    synchronized with (largest sum of |K_ij| between members). Returns (groups, r, frequencies)."""
    for r in range(n_areas, K.shape[0] + 1):
        groups, freqs = slow_coherent_groups(K, r)
        ctrl = [g for g in groups if has_input[g].any()]
        if len(ctrl) >= n_areas:
            break
    else:
        raise SystemExit(f"no slow-coherent grouping has {n_areas} groups with inputs")
    if len(ctrl) > n_areas:
        raise SystemExit(f"r = {r} gives {len(ctrl)} groups with inputs, not {n_areas}")
    ctrl = [list(g) for g in ctrl]
    for g in groups:
        if not has_input[g].any():
            k = int(np.argmax([np.abs(K[np.ix_(g, c)]).sum() + np.abs(K[np.ix_(c, g)]).sum() for c in ctrl]))
            ctrl[k] = sorted(ctrl[k] + g)
    return ctrl, r, freqs


def bus_partition(ps: PowerSystem, gen_groups: list[list[int]]) -> list[list[int]]:
    """Bus numbers of each group: nearest generator terminal by |X| along the lines (Dijkstra)."""
    case = ps.case
    buses = [int(b) for b in case.bus_numbers]
    adj: dict[int, list[tuple[int, float]]] = {b: [] for b in buses}
    for row in case.table("line"):
        a, b, x = int(row[0]), int(row[1]), abs(float(row[3])) + 1e-6
        adj[a].append((b, x))
        adj[b].append((a, x))
    owner: dict[int, int] = {}
    heap = []
    for k, grp in enumerate(gen_groups):
        for i in grp:
            heapq.heappush(heap, (0.0, k, int(case.bus_numbers[ps.mac.bus[i]])))
    while heap:
        dist, k, b = heapq.heappop(heap)
        if b in owner:
            continue
        owner[b] = k
        for nb, x in adj[b]:
            if nb not in owner:
                heapq.heappush(heap, (dist + x, k, nb))
    missing = [b for b in buses if b not in owner]
    if missing:
        raise SystemExit(f"buses not connected to any generator: {missing}")
    return [sorted(b for b in buses if owner[b] == k) for k in range(len(gen_groups))]


def write_config(name: str, ps, gen_groups, bus_groups, freqs, r: int, path: Path) -> None:
    gens = ps.gen_numbers
    order = sorted(range(len(gen_groups)), key=lambda k: min(gens[i] for i in gen_groups[k]))
    lines = [f"# {name}: npcc48 in {len(gen_groups)} control areas from its slow-coherent groups "
             "(written by tools/npcc48_areas.py):",
             f"# Chow's grouping on the {r} slowest modes of the synchronizing-torque matrix of the linearization",
             "# (slowest non-zero " + ", ".join(f"{w / (2 * np.pi):.3f}" for w in freqs[1:4]) + f" Hz), the smallest r "
             f"giving {len(gen_groups)} groups with exciter",
             "# inputs; groups of classical machines only joined the group they are most strongly synchronized",
             "# with. Buses: nearest generator terminal by line reactance.",
             "# estimator: the areas' boundary PMUs cannot observe the angles of their neighbour equivalents",
             "# (one per other area; the boundary estimator's conditioning check refuses them), so the",
             "# equivalents' states are the neighbours' centres of inertia (an idealization: non-local data).",
             f'name = "{name}"', 'case = "npcc48"', 'estimator = "coi"']
    for k in order:
        g = sorted(int(gens[i]) for i in gen_groups[k])
        inputs = [f"G{x}" for x in g if f"exc_G{x}" in ps.input_index]
        lines += ["", "[[area]]", f'name = "A{len(lines) and order.index(k) + 1}"',
                  f'description = "units {", ".join(map(str, g))}; exciter inputs on {", ".join(inputs) or "none"}"',
                  f"generators = {g}", f"buses = {bus_groups[k]}"]
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--print", action="store_true", help="print the groups, write nothing")
    ap.add_argument("--case", default="npcc48", help="case name or path")
    a = ap.parse_args(argv)
    ps = PowerSystem(load_case(a.case))
    K = synchronizing_matrix(ps)
    for r in a.groups:
        has_input = np.array([f"exc_G{g}" in ps.input_index for g in ps.gen_numbers])
        groups, r_used, freqs = control_areas(K, has_input, r)
        print(f"{r} areas: slow-coherent groups for r = {r_used}")
        buses = bus_partition(ps, groups)
        for grp, bs in zip(groups, buses):
            g = [int(ps.gen_numbers[i]) for i in grp]
            n_in = sum(f"exc_G{x}" in ps.input_index for x in g)
            print(f"r={r}: units {g} ({n_in} exciter inputs), {len(bs)} buses")
        if not a.print:
            write_config(f"npcc48-{r}areas", ps, groups, buses, freqs, r_used,
                         ROOT / "area_controller" / "configs" / f"npcc48-{r}areas.toml")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
