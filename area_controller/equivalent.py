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
from plant.network import branch_admittances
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
class AreaCase:
    """The area's own case (validated) and how it maps onto the full grid."""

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


def build_area_case(ps: PowerSystem, areas: AreaSet, name: str, inertia_mode: str = "aggregate") -> AreaCase:
    """Build the area case of area ``name`` from the full system ``ps`` at its operating point."""
    if inertia_mode not in ("aggregate", "infinite"):
        raise EquivalentError(f"inertia_mode must be 'aggregate' or 'infinite', got {inertia_mode!r}")
    area = areas[name]
    full = ps.case
    idx = ps.bus_idx
    V0 = ps.pf.V
    gen_area = areas.area_of_gen()
    A = set(area.buses)
    ext = [int(b) for b in full.bus_numbers if int(b) not in A]
    boundary = sorted({t.far for t in area.ties})
    if not boundary:
        raise EquivalentError(f"area {name} has no tie lines")
    interior = [b for b in ext if b not in boundary]
    ext_gens = [int(g) for g in ps.gen_numbers if gen_area[int(g)] != name]
    # ---- external network with machine internal nodes
    nodes = boundary + interior
    pos = {b: i for i, b in enumerate(nodes)}
    nX, nG = len(nodes), len(ext_gens)
    M = np.zeros((nX + nG, nX + nG), complex)
    line = full.tables["line"]
    _, _, yff, yft, ytf, ytt = branch_admittances(line, idx)
    for r, row in enumerate(line):
        f, t = int(row[0]), int(row[1])
        if f in pos and t in pos:
            i, j = pos[f], pos[t]
            M[i, i] += yff[r]
            M[i, j] += yft[r]
            M[j, i] += ytf[r]
            M[j, j] += ytt[r]
    bus = full.tables["bus"]
    mac_buses = {int(full.bus_numbers[b]) for b in ps.mac.bus}
    c_pl, c_ql = col_index("bus", "Pl"), col_index("bus", "Ql")
    for b in nodes:
        k = idx[b]
        i = pos[b]
        M[i, i] += bus[k, col_index("bus", "Gsh")] + 1j * bus[k, col_index("bus", "Bsh")]
        P, Q = bus[k, c_pl], bus[k, c_ql]
        if b not in mac_buses:          # solved generation without a machine: a negative load (PST red_ybus)
            P, Q = P - ps.pf.Pg[k], Q - ps.pf.Qg[k]
        M[i, i] += (P - 1j * Q) / abs(V0[k]) ** 2
    yg = ps.mac.y_sys
    gidx = {int(g): i for i, g in enumerate(ps.gen_numbers)}
    E0 = _internal_voltages(ps)
    for c, g in enumerate(ext_gens):
        i = pos[int(full.bus_numbers[ps.mac.bus[gidx[g]]])]
        y = yg[gidx[g]]
        M[i, i] += y
        M[i, nX + c] -= y
        M[nX + c, i] -= y
        M[nX + c, nX + c] += y
    nb = len(boundary)
    keep = list(range(nb)) + list(range(nX, nX + nG))
    elim = list(range(nb, nX))
    Mkk = M[np.ix_(keep, keep)]
    if elim:
        Mke = M[np.ix_(keep, elim)]
        Mek = M[np.ix_(elim, keep)]
        Mee = M[np.ix_(elim, elim)]
        Yr = Mkk - Mke @ np.linalg.solve(Mee, Mek)
    else:
        Yr = Mkk
    Ybb = Yr[:nb, :nb]
    Ybg = Yr[:nb, nb:]
    # ---- equivalent machines, one per coherent group (default: per neighbour area)
    if area.external_groups is not None:
        group_members = [list(gr) for gr in area.external_groups]
        group_names = [f"G{gr[0]}" if len(gr) == 1 else f"{gen_area[gr[0]]}:G{min(gr)}-G{max(gr)}"
                       for gr in group_members]
    else:
        group_names = sorted({gen_area[g] for g in ext_gens})
        group_members = [[g for g in ext_gens if gen_area[g] == nb_] for nb_ in group_names]
    Mom = inertia(ps)
    Ybb_eq = Ybb.copy()
    new_bus = int(full.bus_numbers.max())
    new_gen = int(ps.gen_numbers.max())
    groups, rei_rows, mac_rows, gov_rows, eq_pf = [], [], [], [], []
    gov = full.tables["governor"]
    gov_gens = {int(r[1]): r for r in gov}
    for j, (nbr, members) in enumerate(zip(group_names, group_members)):
        cols = [ext_gens.index(g) for g in members]
        w = np.array([Mom[gidx[g]] for g in members])
        theta = float(np.sum(w * np.angle(E0[[gidx[g] for g in members]])) / w.sum())
        Ej = np.exp(1j * theta)
        J = -(Ybg[:, cols] @ E0[[gidx[g] for g in members]])       # injection into each boundary bus
        y_star = J / Ej                                             # wanted: I_b = y_b (E_j - V_b)
        ym = 1.0 / (1j * X_EQ)
        S = ym / (1.0 - y_star.sum() / ym)
        yprime = y_star * S / ym                                    # star branches from the REI bus
        Ybb_eq -= np.diag(yprime) - np.outer(yprime, yprime) / S
        new_bus += 1
        new_gen += 1
        Vb = V0[[idx[b] for b in boundary]]
        Vr = (ym * Ej + np.sum(yprime * Vb)) / (ym + yprime.sum())
        Im = ym * (Ej - Vr)
        Sr = Vr * np.conj(Im)
        eq_pf.append((new_bus, Vr, Sr))
        for b, y in zip(boundary, yprime):
            if abs(y) > 1e-12:
                rei_rows.append([new_bus, b, y.real, y.imag])
        H_eq = w.sum() / 100.0 if inertia_mode == "aggregate" else H_INFINITE
        row = np.zeros(full.tables["machine"].shape[1])
        row[[0, 1, 2]] = [new_gen, new_bus, 100.0]
        row[col_index("machine", "xdp")] = X_EQ
        row[col_index("machine", "H")] = H_eq
        mac_rows.append(row)
        # a governor needs a positive mechanical power: a net-importing group keeps none (its droop
        # response is then missing from the equivalent, an accepted approximation)
        has_gov = all(g in gov_gens for g in members) and inertia_mode == "aggregate" and Sr.real > 0
        gw = None
        if has_gov:
            rows = np.array([gov_gens[g] for g in members])
            mb = np.array([full.tables["machine"][gidx[g], 2] for g in members]) / 100.0
            Kc, Tm = col_index("governor", "K"), col_index("governor", "Tmax")
            K_eq = float(np.sum(rows[:, Kc] * mb))
            Tmax_eq = float(np.sum(rows[:, Tm] * mb))
            wK = rows[:, Kc] * mb / K_eq
            tc = [float(np.sum(wK * rows[:, col_index("governor", c)])) for c in ("Ts", "Tc", "T3", "T4", "T5")]
            gov_rows.append([1, new_gen, 1.0, K_eq, max(Tmax_eq, 1.2 * Sr.real), *tc])
            gw = mb
        groups.append(EquivalentGroup(area=nbr, gen=new_gen, bus=new_bus, members=members, weights=w / w.sum(),
                                      has_governor=has_gov, gov_weights=gw))
    # boundary network: off-diagonals as equivalent branches, the rest as bus shunts
    Ysym = 0.5 * (Ybb_eq + Ybb_eq.T)
    eqb = list(rei_rows)
    shunt = Ysym.sum(axis=1)
    for i in range(nb):
        for k in range(i + 1, nb):
            y = -Ysym[i, k]
            if abs(y) > 1e-10:
                eqb.append([boundary[i], boundary[k], y.real, y.imag])
    # ---- the area case's tables
    tabs: dict[str, np.ndarray] = {}
    keep_bus = [int(b) for b in full.bus_numbers if int(b) in A] + boundary
    brows = []
    btype = col_index("bus", "type")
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
    for k, (nbus, Vr, Sr) in enumerate(eq_pf):
        r = np.zeros(full.tables["bus"].shape[1])
        r[[0, 1, 2, 3, 4]] = [nbus, abs(Vr), np.degrees(np.angle(Vr)), Sr.real, Sr.imag]
        r[btype] = 1 if k == 0 else 2
        r[col_index("bus", "Qg_max")] = 999.0
        r[col_index("bus", "Qg_min")] = -999.0
        brows.append(r)
    tabs["bus"] = np.array(brows)
    kb = set(keep_bus)
    tabs["line"] = np.array([r for r in line if int(r[0]) in kb and int(r[1]) in kb
                             and (int(r[0]) in A or int(r[1]) in A)])
    tabs["eqbranch"] = np.array(eqb) if eqb else np.zeros((0, 4))
    mac = full.tables["machine"]
    tabs["machine"] = np.vstack([mac[[gidx[g] for g in area.generators]]] + [np.array(mac_rows)])
    gens_in = set(area.generators)
    for t, gcol in (("exciter_static", "gen"), ("exciter_dc", "gen"), ("pss", "gen"), ("governor", "gen")):
        a = full.tables[t]
        c = col_index(t, gcol)
        tabs[t] = a[[int(r[c]) in gens_in for r in a]] if a.shape[0] else a
    if gov_rows:
        tabs["governor"] = np.vstack([tabs["governor"], np.array(gov_rows)]) if tabs["governor"].shape[0] \
            else np.array(gov_rows, float)
    ld = full.tables["load"]
    tabs["load"] = ld[[int(r[0]) in A for r in ld]] if ld.shape[0] else ld
    tc = full.tables["tcsc"]
    tabs["tcsc"] = tc[[int(r[1]) in A and int(r[2]) in A for r in tc]] if tc.shape[0] else tc
    case = Case(name=f"{full.name}:{name}", tables=tabs, base_mva=full.base_mva, freq_hz=full.freq_hz,
                options=dict(full.options), line_alias=dict(full.line_alias), origin=f"area {name} of {full.name}",
                source=f"equivalent of {full.name} for area {name}")
    validate(case)
    J0 = np.zeros((nb, len(groups)), complex)
    for j, (nbr, members) in enumerate(zip(group_names, group_members)):
        cols = [ext_gens.index(g) for g in members]
        J0[:, j] = -(Ybg[:, cols] @ E0[[gidx[g] for g in members]])
    ties = []
    for t in area.ties:
        r = t.row
        if int(line[r, 0]) == t.bus:
            ties.append((t.bus, boundary.index(t.far), yff[r], yft[r], ytf[r], ytt[r]))
        else:
            ties.append((t.bus, boundary.index(t.far), ytt[r], ytf[r], yft[r], yff[r]))
    ac = AreaCase(area=area, case=case, groups=groups, boundary=boundary, Ybb=Ybb, J0=J0, ties=ties)
    ac.ps = PowerSystem(case)
    # the area's operating point must be the full system's
    err = 0.0
    for b in area.buses:
        err = max(err, abs(ac.ps.pf.V[ac.ps.bus_idx[b]] - V0[idx[b]]))
    ac.max_pf_error = err
    if err > 1e-6:
        raise EquivalentError(f"area {name}: the equivalent does not reproduce the operating point "
                              f"(max voltage error {err:.2e} pu)")
    return ac


def _internal_voltages(ps: PowerSystem) -> np.ndarray:
    from plant.models.machine import internal_voltage

    return internal_voltage(ps.mac, ps.view(ps.x0, "mac"))[4]
