"""An area's own model: its network and devices in detail, the rest of the grid as equivalents.

The rest of the grid is represented at the area's *external boundary buses* (the far ends of its tie
lines) by a network equivalent built from static data only, plus one *coherent equivalent machine*
per neighbouring area (a classical machine carrying the neighbour's total inertia and governor droop):

1. The external network (all buses outside the area, their lines and shunts, their loads as constant
   admittances at the operating voltage, and every external machine as its Norton admittance 1/jx''d)
   is Kron-reduced onto the boundary buses and the machines' internal nodes:
   ``I_b = Y_bb V_b + Y_bg E_g`` (current the ties deliver into the external system).
2. Each neighbour area's machines are taken as coherent: ``E_g = E_g0 exp(j d_j)``. Their injection
   ``J_bj = -Y_bg,j E_gj0`` then rotates with one angle, so it is produced exactly by one classical
   machine (internal voltage E_j of modulus 1, reactance x_m) feeding the boundary buses through a star
   of admittances (an REI equivalent); the star's internal coupling is cancelled in the boundary
   network ``Y_bb,eq`` (``eqbranch`` rows and bus shunts), so the equivalent is exact at the operating
   point and for coherent motion of each neighbour.
3. The equivalent machine of neighbour j has inertia ``sum(H_i S_i)`` and, if the neighbour's units have
   governors, one governor with the summed droop gain; its states are the neighbour's centre of inertia.

Why this and not frozen boundary injections: the tie-line flows respond to the area's own states
through the boundary network, and the neighbour's centre-of-inertia swing (the inter-area mode itself)
is in the model. Only static network data and the neighbours' total inertia and droop are needed: what
operators exchange for security studies. ``inertia="infinite"`` freezes the equivalents instead
(constant voltage sources behind the boundary network) for comparison.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant.case import Case, col_index, validate
from plant.errors import GridMPCError
from plant.network import branch_admittances, kron_reduce, stamp_branches
from plant.system import PowerSystem

from .areas import Area, AreaSet, inertia

X_EQ = 1e-3          # reactance of an equivalent machine [pu, 100 MVA]
H_INFINITE = 1e7     # s: "infinite" inertia


@dataclass
class EquivalentGroup:
    area: str                 # neighbour area represented
    gen: int                  # generator number of the equivalent machine in the area case
    bus: int                  # its bus
    members: list[int]        # the neighbour's generator numbers
    weights: np.ndarray       # centre-of-inertia weights of the members (sum 1)
    has_governor: bool
    gov_weights: np.ndarray = field(default=None)   # member governor state -> equivalent (system base)


@dataclass
class ReducedCase:
    """An area's own case (validated): its buses and machines, the rest of the grid reduced to
    coherent-group equivalents; and how it maps onto the full grid."""

    area: Area
    case: Case
    groups: list[EquivalentGroup]
    boundary: list[int]       # external boundary bus numbers
    ps: PowerSystem | None = None
    max_pf_error: float = 0.0
    # what a local estimator needs to infer the equivalents' angles from boundary measurements:
    Ybb: np.ndarray | None = None     # external network seen from the boundary: I_ext = Ybb V_b - J e^{j d}
    J0: np.ndarray | None = None      # (boundary buses, groups) injections of the groups at the operating point
    ties: list = field(default_factory=list)   # (area bus, boundary index, y_aa, y_ab, y_ba, y_bb) per tie


class EquivalentError(GridMPCError):
    pass


def build_reduced_case(ps: PowerSystem, areas: AreaSet, name: str, inertia_mode: str = "aggregate") -> ReducedCase:
    """Build the area case of area ``name`` from the full system ``ps`` at its operating point."""
    if inertia_mode not in ("aggregate", "infinite"):
        raise EquivalentError(f"inertia_mode must be 'aggregate' or 'infinite', got {inertia_mode!r}")
    area = areas[name]
    gen_area = areas.area_of_gen()
    A = set(area.buses)
    boundary = sorted({t.far for t in area.ties})
    if not boundary:
        raise EquivalentError(f"area {name} has no tie lines")
    ext_gens = [int(g) for g in ps.gen_numbers if gen_area[int(g)] != name]
    interior = [int(b) for b in ps.case.bus_numbers if int(b) not in A and int(b) not in boundary]
    Ybb, Ybg = _external_network(ps, boundary, interior, ext_gens)
    group_names, group_members = _coherent_groups(area, gen_area, ext_gens)
    E0 = _internal_voltages(ps)
    gidx = {int(g): i for i, g in enumerate(ps.gen_numbers)}
    # injection of each group into each boundary bus at the operating point
    J0 = np.column_stack([-(Ybg[:, [ext_gens.index(g) for g in members]] @ E0[[gidx[g] for g in members]])
                          for members in group_members])
    groups, eq = _equivalent_machines(ps, boundary, group_names, group_members, J0, E0, inertia_mode)
    eqb, shunt = _boundary_branches(Ybb - sum(e["dY"] for e in eq), boundary, [r for e in eq for r in e["rei"]])
    case = _area_table_case(ps, area, name, boundary, shunt, eqb, eq)
    validate(case)
    ac = ReducedCase(area=area, case=case, groups=groups, boundary=boundary, Ybb=Ybb, J0=J0,
                  ties=_tie_admittances(ps, area, boundary))
    ac.ps = PowerSystem(case)
    # the area's operating point must be the full system's
    V0, idx = ps.pf.V, ps.bus_idx
    err = max(abs(ac.ps.pf.V[ac.ps.bus_idx[b]] - V0[idx[b]]) for b in area.buses)
    ac.max_pf_error = err
    if err > 1e-6:
        raise EquivalentError(f"area {name}: the equivalent does not reproduce the operating point "
                              f"(max voltage error {err:.2e} pu)")
    return ac


def _external_network(ps: PowerSystem, boundary: list[int], interior: list[int], ext_gens: list[int]):
    """Step 1: the external network (lines among external buses, bus shunts, loads as admittances at
    the operating voltage, external machines as Norton admittances) Kron-reduced onto the boundary
    buses and the machines' internal nodes; returns (Y_bb, Y_bg)."""
    full, idx, V0 = ps.case, ps.bus_idx, ps.pf.V
    nodes = boundary + interior
    pos = {b: i for i, b in enumerate(nodes)}
    nX, nG, nb = len(nodes), len(ext_gens), len(boundary)
    M = np.zeros((nX + nG, nX + nG), complex)
    line = full.tables["line"]
    _, _, yff, yft, ytf, ytt = branch_admittances(line, idx)
    ext = np.array([int(r[0]) in pos and int(r[1]) in pos for r in line], bool)
    fi = np.array([pos[int(b)] for b in line[ext, 0]], int)
    ti = np.array([pos[int(b)] for b in line[ext, 1]], int)
    stamp_branches(M, fi, ti, yff[ext], yft[ext], ytf[ext], ytt[ext])
    bus = full.tables["bus"]
    k = np.array([idx[b] for b in nodes], int)
    d = np.arange(nX)
    M[d, d] += bus[k, col_index("bus", "Gsh")] + 1j * bus[k, col_index("bus", "Bsh")]
    P, Q = bus[k, col_index("bus", "Pl")].copy(), bus[k, col_index("bus", "Ql")].copy()
    # solved generation at a bus without a machine: a negative load (PST red_ybus)
    no_mac = ~np.isin(k, ps.mac.bus)
    P[no_mac] -= ps.pf.Pg[k[no_mac]]
    Q[no_mac] -= ps.pf.Qg[k[no_mac]]
    M[d, d] += (P - 1j * Q) / np.abs(V0[k]) ** 2
    gidx = {int(g): i for i, g in enumerate(ps.gen_numbers)}
    gi = np.array([gidx[g] for g in ext_gens], int)
    term = np.array([pos[int(full.bus_numbers[ps.mac.bus[i]])] for i in gi], int)
    y = ps.mac.y_sys[gi]
    stamp_branches(M, term, nX + np.arange(nG), y, -y, -y, y)    # terminal bus -- internal node
    keep = list(range(nb)) + list(range(nX, nX + nG))
    Yr = kron_reduce(M, keep, list(range(nb, nX)))
    return Yr[:nb, :nb], Yr[:nb, nb:]


def _coherent_groups(area: Area, gen_area: dict, ext_gens: list[int]):
    """The coherent groups of external machines (names, member generator numbers): the area
    configuration's ``external_groups``, else one per neighbour area."""
    if area.external_groups is not None:
        members = [list(gr) for gr in area.external_groups]
        names = [f"G{gr[0]}" if len(gr) == 1 else f"{gen_area[gr[0]]}:G{min(gr)}-G{max(gr)}" for gr in members]
        return names, members
    names = sorted({gen_area[g] for g in ext_gens})
    return names, [[g for g in ext_gens if gen_area[g] == n] for n in names]


def _equivalent_machines(ps, boundary, group_names, group_members, J0, E0, inertia_mode):
    """Steps 2 and 3: one classical machine per coherent group behind an REI star, with its
    inertia and (where every member has one, and the group exports) a governor. Returns the groups
    and, per group, its star branches, machine and governor rows, power-flow point and the coupling
    ``dY`` its star adds to the boundary network (to be cancelled there)."""
    full, idx, V0 = ps.case, ps.bus_idx, ps.pf.V
    gidx = {int(g): i for i, g in enumerate(ps.gen_numbers)}
    Mom = inertia(ps)
    new_bus, new_gen = int(full.bus_numbers.max()), int(ps.gen_numbers.max())
    gov_gens = {int(r[1]): r for r in full.tables["governor"]}
    Vb = V0[[idx[b] for b in boundary]]
    groups, eq = [], []
    for j, (nbr, members) in enumerate(zip(group_names, group_members)):
        w = np.array([Mom[gidx[g]] for g in members])
        theta = float(np.sum(w * np.angle(E0[[gidx[g] for g in members]])) / w.sum())
        Ej = np.exp(1j * theta)
        y_star = J0[:, j] / Ej                                      # wanted: I_b = y_b (E_j - V_b)
        ym = 1.0 / (1j * X_EQ)
        S = ym / (1.0 - y_star.sum() / ym)
        yprime = y_star * S / ym                                    # star branches from the REI bus
        new_bus += 1
        new_gen += 1
        Vr = (ym * Ej + np.sum(yprime * Vb)) / (ym + yprime.sum())
        Sr = Vr * np.conj(ym * (Ej - Vr))
        row = np.zeros(full.tables["machine"].shape[1])
        row[[0, 1, 2]] = [new_gen, new_bus, 100.0]
        row[col_index("machine", "xdp")] = X_EQ
        row[col_index("machine", "H")] = w.sum() / 100.0 if inertia_mode == "aggregate" else H_INFINITE
        # a governor needs a positive mechanical power: a net-importing group keeps none (its droop
        # response is then missing from the equivalent, an accepted approximation)
        has_gov = all(g in gov_gens for g in members) and inertia_mode == "aggregate" and Sr.real > 0
        gov_row, gw = None, None
        if has_gov:
            rows = np.array([gov_gens[g] for g in members])
            gw = np.array([full.tables["machine"][gidx[g], 2] for g in members]) / 100.0
            Kc, Tm = col_index("governor", "K"), col_index("governor", "Tmax")
            K_eq = float(np.sum(rows[:, Kc] * gw))
            wK = rows[:, Kc] * gw / K_eq
            tc = [float(np.sum(wK * rows[:, col_index("governor", c)])) for c in ("Ts", "Tc", "T3", "T4", "T5")]
            gov_row = [1, new_gen, 1.0, K_eq, max(float(np.sum(rows[:, Tm] * gw)), 1.2 * Sr.real), *tc]
        groups.append(EquivalentGroup(area=nbr, gen=new_gen, bus=new_bus, members=members, weights=w / w.sum(),
                                      has_governor=has_gov, gov_weights=gw))
        eq.append({"bus": new_bus, "V": Vr, "S": Sr, "machine": row, "governor": gov_row,
                   "rei": [[new_bus, b, y.real, y.imag] for b, y in zip(boundary, yprime) if abs(y) > 1e-12],
                   "dY": np.diag(yprime) - np.outer(yprime, yprime) / S})
    return groups, eq


def _boundary_branches(Ybb_eq: np.ndarray, boundary: list[int], rei_rows: list):
    """The boundary network as ``eqbranch`` rows (the REI stars, then the off-diagonal couplings)
    and bus shunts (the rest)."""
    Ysym = 0.5 * (Ybb_eq + Ybb_eq.T)
    eqb = list(rei_rows)
    nb = len(boundary)
    for i in range(nb):
        for k in range(i + 1, nb):
            y = -Ysym[i, k]
            if abs(y) > 1e-10:
                eqb.append([boundary[i], boundary[k], y.real, y.imag])
    return eqb, Ysym.sum(axis=1)


def _area_table_case(ps, area, name, boundary, shunt, eqb, eq) -> Case:
    """The area case's tables: the area's buses (generator buses as PV at their solved point), the
    boundary buses (swing buses carrying the boundary shunts), the equivalent machines' buses, the
    area's lines and devices, the equivalent branches, machines and governors."""
    full, idx, V0 = ps.case, ps.bus_idx, ps.pf.V
    A = set(area.buses)
    bus, line = full.tables["bus"], full.tables["line"]
    btype = col_index("bus", "type")
    keep_bus = [int(b) for b in full.bus_numbers if int(b) in A] + boundary
    brows = []
    for b in keep_bus:
        r = bus[idx[b]].copy()
        r[col_index("bus", "V")] = abs(V0[idx[b]])
        r[col_index("bus", "theta")] = np.degrees(np.angle(V0[idx[b]]))
        if b in A:
            if r[btype] != 3:
                r[btype] = 2
                r[col_index("bus", "Pg")] = ps.pf.Pg[idx[b]]
        else:
            i = boundary.index(b)
            r[col_index("bus", "Pl")] = r[col_index("bus", "Ql")] = 0.0
            r[col_index("bus", "Pg")] = r[col_index("bus", "Qg")] = 0.0
            r[col_index("bus", "Gsh")] = shunt[i].real
            r[col_index("bus", "Bsh")] = shunt[i].imag
            r[btype] = 3
        brows.append(r)
    for k, e in enumerate(eq):
        r = np.zeros(bus.shape[1])
        r[[0, 1, 2, 3, 4]] = [e["bus"], abs(e["V"]), np.degrees(np.angle(e["V"])), e["S"].real, e["S"].imag]
        r[btype] = 1 if k == 0 else 2
        r[col_index("bus", "Qg_max")] = 999.0
        r[col_index("bus", "Qg_min")] = -999.0
        brows.append(r)
    tabs: dict[str, np.ndarray] = {"bus": np.array(brows)}
    kb = set(keep_bus)
    tabs["line"] = np.array([r for r in line if int(r[0]) in kb and int(r[1]) in kb
                             and (int(r[0]) in A or int(r[1]) in A)])
    tabs["eqbranch"] = np.array(eqb) if eqb else np.zeros((0, 4))
    gidx = {int(g): i for i, g in enumerate(ps.gen_numbers)}
    mac = full.tables["machine"]
    tabs["machine"] = np.vstack([mac[[gidx[g] for g in area.generators]]] + [np.array([e["machine"] for e in eq])])
    gens_in = set(area.generators)
    for t, gcol in (("exciter_static", "gen"), ("exciter_dc", "gen"), ("pss", "gen"), ("governor", "gen")):
        a = full.tables[t]
        c = col_index(t, gcol)
        tabs[t] = a[[int(r[c]) in gens_in for r in a]] if a.shape[0] else a
    gov_rows = [e["governor"] for e in eq if e["governor"] is not None]
    if gov_rows:
        tabs["governor"] = np.vstack([tabs["governor"], np.array(gov_rows)]) if tabs["governor"].shape[0] \
            else np.array(gov_rows, float)
    ld = full.tables["load"]
    tabs["load"] = ld[[int(r[0]) in A for r in ld]] if ld.shape[0] else ld
    tc = full.tables["tcsc"]
    tabs["tcsc"] = tc[[int(r[1]) in A and int(r[2]) in A for r in tc]] if tc.shape[0] else tc
    return Case(name=f"{full.name}:{name}", tables=tabs, base_mva=full.base_mva, freq_hz=full.freq_hz,
                options=dict(full.options), line_alias=dict(full.line_alias), origin=f"area {name} of {full.name}",
                source=f"equivalent of {full.name} for area {name}")


def _tie_admittances(ps, area, boundary) -> list:
    """Per tie: (area bus, boundary index, y_aa, y_ab, y_ba, y_bb), the two-port seen from the area."""
    line = ps.case.tables["line"]
    _, _, yff, yft, ytf, ytt = branch_admittances(line, ps.bus_idx)
    ties = []
    for t in area.ties:
        r = t.row
        if int(line[r, 0]) == t.bus:
            ties.append((t.bus, boundary.index(t.far), yff[r], yft[r], ytf[r], ytt[r]))
        else:
            ties.append((t.bus, boundary.index(t.far), ytt[r], ytf[r], yft[r], yff[r]))
    return ties


def _internal_voltages(ps: PowerSystem) -> np.ndarray:
    from plant.models.machine import internal_voltage

    return internal_voltage(ps.mac, ps.view(ps.x0, "mac"))[4]
