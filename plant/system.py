"""The dynamic power system: all device models, the state layout, initialisation and one evaluation
of the differential-algebraic equations (network solved, state derivatives returned).

State vector x: contiguous blocks, in this order, each stored row-major as (states, units):
machines (6, n_gen), static exciters (3, n), DC exciters (5, n), PSSs (3, n), governors (3, n),
TCSCs (1, n). ``state_names`` names every entry (``G3.omega``, ``EXC_G9.vtr``, ``PSS_G9.x1``...).
Entries whose block is absent (a time constant of zero, the frozen fluxes of simpler machine models)
are marked inactive: their derivative is always 0 and linear models drop them.

Inputs u (``input_names``): ``exc_G<i>`` the supplementary exciter input of each generator with an
exciter (pu, added at the voltage-error summing junction), ``tcsc_<id>`` the TCSC modulation (pu of
susceptance order), ``gov_G<i>`` the governor power order (pu, machine base).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .case import Case
from .case import col_index as case_col
from .errors import CaseError
from .models import exciter as exc
from .models import exciter_st3 as st3m
from .models import governor as gov
from .models import induction as indm
from .models import machine as mac
from .models import lmod as lmodm
from .models import pss as pssm
from .models import svc as svcm
from .models import tcsc as tcscm
from .models.fused import FusedDynamics
from .network import NetworkModel, ReducedNetwork, Topology, bus_index_map
from .powerflow import PowerFlowResult, solve_power_flow


@dataclass
class Evaluation:
    """Algebraic quantities of one evaluation of the model (machine arrays are over all machines)."""

    Vn: np.ndarray          # retained-node voltages [pu]
    psi: np.ndarray         # internal voltages, network frame [pu]
    Ig: np.ndarray          # machine currents into the network [pu, system base]
    alg: mac.MachineAlgebraic
    vex: np.ndarray         # field voltage applied to each machine [pu]
    pm: np.ndarray          # mechanical power [pu, machine base]
    pss_out: np.ndarray     # output of each PSS [pu]
    B: np.ndarray           # TCSC susceptances used in the network [pu]
    c_net: np.ndarray | None = None   # Y21 psi of the network solution (its anchor for the next one)


REST_TOL = 1e-6   # max |dx/dt| at the initial state [state units / s]; data16m: 1.4e-12


class PowerSystem:
    """A case at its load-flow operating point, ready to simulate or linearize.

    Parameters
    ----------
    case : validated case
    pf : power-flow solution (solved here if omitted)
    pst_compat : reproduce PST's quirks (default: the case's ``pst_compat`` option)
    check_rest : refuse (CaseError) an initial state that is not an equilibrium (:meth:`check_rest`)
    lv_load : non-conforming loads below 0.5 pu, ``"pst"`` or ``"continuous"``
        (:mod:`plant.models.load`; default: the case's ``lv_load`` option, else ``"pst"`` with
        pst_compat and ``"continuous"`` without)
    """

    def __init__(self, case: Case, pf: PowerFlowResult | None = None, pst_compat: bool | None = None,
                 check_rest: bool = True, lv_load: str | None = None):
        self.case = case
        self._base: "PowerSystem | None" = None    # the system this one is a post-switching state of
        self.pf = pf if pf is not None else solve_power_flow(case)
        if self.pf.taps is not None:   # the load flow moved tap changers: the dynamic network has its taps
            case = case.copy()
            case.tables["line"][:, case_col("line", "tap")] = self.pf.taps
            self.case = case
        self.pst_compat = bool(case.option("pst_compat", False) if pst_compat is None else pst_compat)
        self.lv_load = (lv_load if lv_load is not None
                        else case.option("lv_load", "pst" if self.pst_compat else "continuous"))
        self.base_mva = case.base_mva
        self.omega_b = 2 * np.pi * case.freq_hz
        self.bus_idx = bus_index_map(case)
        self.bus_numbers = case.bus_numbers
        m = mac.machine_params(case, self.bus_idx)
        self.mac = m
        self.gen_numbers = m.mac
        gen_idx = {int(g): i for i, g in enumerate(m.mac)}
        self.gen_idx = gen_idx
        self.sexc = exc.static_params(case, gen_idx)
        self.dexc = exc.dc_params(case, gen_idx)
        self.st3 = st3m.st3_params(case, gen_idx)
        self.pss = pssm.pss_params(case, gen_idx)
        self.gov = gov.governor_params(case, gen_idx)
        self.tcsc = tcscm.tcsc_params(case)
        self.svc = svcm.svc_params(case, self.bus_idx)
        self.lmod = lmodm.lmod_params(case, self.bus_idx)
        self.mot = indm.motor_params(case, self.bus_idx)
        self._layout()
        self._inv_ng = 1.0 / m.n
        self._zero1 = np.zeros(1)
        self._zero_pss = np.zeros(0)
        self._pss_ext = np.zeros(1)
        self._initialise()
        self._has_shunts = bool(self.svc.n or self.lmod.n or self.mot.n)
        fused = FusedDynamics(self)          # not ok: the device modules one at a time
        self._fused = fused if fused.ok else None
        S_mot = None
        if self.mot.n:
            S_mot = np.zeros(case.n("bus"), complex)
            np.add.at(S_mot, self.mot.bus, self.S_mot0)
        self.network = NetworkModel(case, self.pf.V, m.y_sys, m.bus, pst_compat=self.pst_compat,
                                    Sg0=self._netgen_S(), lv_load=self.lv_load, S_motor=S_mot)
        self.topology0 = Topology()
        net0 = self.network.reduced(self.topology0)
        self.Vn0 = self.pf.V[net0.nc_bus].copy()
        if check_rest:
            self.check_rest()

    @property
    def starting_motors(self) -> list[str]:
        """The motors that start from standstill at t = 0 (PST ind_con column 15 = 0): the case's own
        disturbance at its first instant, so its initial state is not an equilibrium."""
        return [f"MOT{i}" for i in self.mot.id[self.mot.starting]]

    def rest_residual(self) -> tuple[float, str]:
        """max |dx/dt| over the active states at the initial state and zero inputs, and that state.
        A starting motor is checked as not yet connected (its internal voltage at its bus's, so it
        draws nothing) and its own states are left out: the rest of the system must be at rest."""
        net = self.network.reduced(self.topology0)
        x = self.x0.copy()
        active = self.active
        st = self.mot.starting
        if np.any(st):
            xm = self.view(x, "mot")
            V = self.pf.V[self.mot.bus[st]]
            xm[0, st], xm[1, st] = V.real, V.imag
            active = active.copy()
            self.view(active, "mot")[:, st] = False
        dx, _ = self.evaluate(x, self.u0, net, self.Vn0, tol=1e-11)
        net.reset_solver()
        a = np.abs(np.where(active, dx, 0.0))
        k = int(np.argmax(a))
        return float(a[k]), self.state_names[k]

    def check_rest(self, tol: float = REST_TOL) -> None:
        """Raise CaseError unless the initial state is an equilibrium: max |dx/dt| <= ``tol``
        (:data:`REST_TOL`, in the states' units per second). A start away from rest is a modelling
        error (something the load flow carries that the dynamic model lacks), never a run."""
        r, name = self.rest_residual()
        if not r <= tol:
            raise CaseError(f"{self.case.name}: the initial state is not at rest: max |dx/dt| = {r:.3g} at "
                            f"{name} (tolerance {tol:g}); the dynamic model does not reproduce the load flow")

    def _netgen_S(self) -> np.ndarray:
        """Load-flow generation per bus as the network keeps it at buses without a machine: the
        reactive part at an SVC's bus is the SVC's (PST's svc takes it out of the bus)."""
        S = self.pf.Pg + 1j * self.pf.Qg
        if self.svc.n:
            S[self.svc.bus] = S[self.svc.bus].real
        return S

    # ------------------------------------------------------------------ layout
    def _layout(self):
        blocks = [("mac", 6, self.mac.n, mac.STATE_NAMES, [f"G{g}" for g in self.mac.mac], self.mac.active),
                  ("sexc", 3, self.sexc.n, exc.STATIC_STATES, [f"EXC_G{self.mac.mac[g]}" for g in self.sexc.gen],
                   self.sexc.active),
                  ("dexc", 5, self.dexc.n, exc.DC_STATES, [f"EXC_G{self.mac.mac[g]}" for g in self.dexc.gen],
                   self.dexc.active),
                  ("st3", 3, self.st3.n, st3m.STATE_NAMES, [f"EXC_G{self.mac.mac[g]}" for g in self.st3.gen],
                   self.st3.active),
                  ("pss", 3, self.pss.n, pssm.STATE_NAMES, [f"PSS_G{self.mac.mac[g]}" for g in self.pss.gen],
                   self.pss.active),
                  ("gov", 3, self.gov.n, gov.STATE_NAMES, [f"GOV_G{self.mac.mac[g]}" for g in self.gov.gen],
                   np.ones((3, self.gov.n), bool)),
                  ("tcsc", 1, self.tcsc.n, tcscm.STATE_NAMES, [f"TCSC{i}" for i in self.tcsc.id],
                   np.ones((1, self.tcsc.n), bool)),
                  ("svc", 2, self.svc.n, svcm.STATE_NAMES, [f"SVC{i}" for i in self.svc.id], self.svc.active),
                  ("lmod", 1, self.lmod.n, lmodm.STATE_NAMES, [f"LMOD{i}" for i in self.lmod.id],
                   np.ones((1, self.lmod.n), bool)),
                  ("mot", 3, self.mot.n, indm.STATE_NAMES, [f"MOT{i}" for i in self.mot.id],
                   np.ones((3, self.mot.n), bool))]
        self.slices: dict[str, slice] = {}
        self.shapes: dict[str, tuple[int, int]] = {}
        names, active = [], []
        pos = 0
        for key, ns, nu, snames, unames, act in blocks:
            self.slices[key] = slice(pos, pos + ns * nu)
            self.shapes[key] = (ns, nu)
            pos += ns * nu
            for s_i, sname in enumerate(snames):
                for u_i, uname in enumerate(unames):
                    names.append(f"{uname}.{sname}")
                    active.append(bool(act[s_i, u_i]))
        self.n_states = pos
        self.state_names = names
        self.active = np.array(active, bool)
        self.state_index = {n: i for i, n in enumerate(names)}
        # inputs: one per exciter (ordered by generator), per TCSC, per governor
        exc_gens = np.sort(np.concatenate([self.sexc.gen, self.dexc.gen, self.st3.gen])).astype(int)
        self.exc_gens = exc_gens
        self.input_names = ([f"exc_G{self.mac.mac[g]}" for g in exc_gens] + [f"tcsc_{i}" for i in self.tcsc.id]
                            + [f"gov_G{self.mac.mac[g]}" for g in self.gov.gen]
                            + [f"svc_{i}" for i in self.svc.id] + [f"lmod_{i}" for i in self.lmod.id])
        self.input_index = {n: i for i, n in enumerate(self.input_names)}
        self.n_inputs = len(self.input_names)
        ne, nt = exc_gens.size, self.tcsc.n
        self._u_exc = slice(0, ne)
        self._u_tcsc = slice(ne, ne + nt)
        self._u_gov = slice(ne + nt, ne + nt + self.gov.n)
        o = ne + nt + self.gov.n
        self._u_svc = slice(o, o + self.svc.n)
        self._u_lmod = slice(o + self.svc.n, o + self.svc.n + self.lmod.n)
        # gathers for the hot path: each exciter's input in u, the PSS on its machine (or a 0 slot)
        pos_in_u = {int(g): k for k, g in enumerate(exc_gens)}
        self._sexc_u = np.array([pos_in_u[int(g)] for g in self.sexc.gen], int)
        self._dexc_u = np.array([pos_in_u[int(g)] for g in self.dexc.gen], int)
        pss_of = {int(g): k for k, g in enumerate(self.pss.gen)}
        self._sexc_pss = np.array([pss_of.get(int(g), self.pss.n) for g in self.sexc.gen], int)
        self._dexc_pss = np.array([pss_of.get(int(g), self.pss.n) for g in self.dexc.gen], int)
        self._st3_u = np.array([pos_in_u[int(g)] for g in self.st3.gen], int)
        self._st3_pss = np.array([pss_of.get(int(g), self.pss.n) for g in self.st3.gen], int)
        self._pss_speed_only = not bool(np.any(self.pss.power_input))
        self._gov_all = bool(np.array_equal(self.gov.gen, np.arange(self.mac.n)))
        self._exc_all = bool(np.array_equal(exc_gens, np.arange(self.mac.n)))

    def view(self, x: np.ndarray, key: str) -> np.ndarray:
        """(states, units) view of block ``key`` of state vector x."""
        return x[self.slices[key]].reshape(self.shapes[key])

    def index(self, name: str) -> int:
        return self.state_index[name]

    # ------------------------------------------------------------------ initialisation
    def _initialise(self):
        pf, m = self.pf, self.mac
        Vt = pf.V[m.bus]
        mi = mac.machine_init(m, Vt, pf.Pg[m.bus] * m.p_share, pf.Qg[m.bus] * m.q_share)
        self.sat_on = mi.sat_on
        x = np.zeros(self.n_states)
        self.view(x, "mac")[:] = mi.x
        self.vex0 = mi.vex.copy()
        self.pm0 = mi.pm.copy()
        self.eterm0 = mi.eterm.copy()
        xs, self.vref_s = exc.static_init(self.sexc, mi.vex[self.sexc.gen], mi.eterm[self.sexc.gen])
        self.view(x, "sexc")[:] = xs
        try:
            xd, self.vref_d = exc.dc_init(self.dexc, mi.vex[self.dexc.gen], mi.eterm[self.dexc.gen],
                                          names=[f"G{m.mac[g]}" for g in self.dexc.gen])
        except ValueError as e:
            raise CaseError(f"{self.case.name}: {e}") from None
        self.view(x, "dexc")[:] = xd
        if self.st3.n:
            g = self.st3.gen
            Vt = pf.V[m.bus[g]]
            It = np.conj((pf.Pg[m.bus[g]] * m.p_share[g] + 1j * pf.Qg[m.bus[g]] * m.q_share[g]) / Vt) * m.s[g]
            try:
                x3, self.vref_st3 = st3m.st3_init(self.st3, mi.vex[g], Vt, It, names=[f"G{m.mac[k]}" for k in g])
            except ValueError as e:
                raise CaseError(f"{self.case.name}: {e}") from None
            self.view(x, "st3")[:] = x3
        else:
            self.vref_st3 = np.zeros(0)
        pe_m = pf.Pg[m.bus] * m.p_share * m.s
        u0 = np.where(self.pss.power_input, pe_m[self.pss.gen], 1.0)
        self.view(x, "pss")[:] = pssm.pss_init(self.pss, u0)
        try:
            xg, self.pref = gov.governor_init(self.gov, mi.pm[self.gov.gen],
                                              names=[f"G{m.mac[g]}" for g in self.gov.gen])
        except ValueError as e:
            raise CaseError(f"{self.case.name}: {e}") from None
        self.view(x, "gov")[:] = xg
        names = [f"SVC{i}" for i in self.svc.id]
        for k, b in enumerate(self.svc.bus):
            if b in set(m.bus.tolist()):
                raise CaseError(f"{self.case.name}: SVC{self.svc.id[k]} is at bus {self.bus_numbers[b]}, which "
                                f"has a machine; an SVC bus takes the bus's reactive generation (PST svc)")
        try:
            xs, self.vref_svc = svcm.svc_init(self.svc, np.abs(pf.V[self.svc.bus]), pf.Qg[self.svc.bus], names)
        except ValueError as e:
            raise CaseError(f"{self.case.name}: {e}") from None
        self.view(x, "svc")[:] = xs
        names = [f"MOT{i}" for i in self.mot.id]
        try:
            xmot, self.mot_f1, self.mot_f2, self.S_mot0 = indm.motor_init(self.mot, pf.V[self.mot.bus],
                                                                         pf.Pl[self.mot.bus], names)
        except ValueError as e:
            raise CaseError(f"{self.case.name}: {e}") from None
        self.view(x, "mot")[:] = xmot
        self.x0 = x
        self.u0 = np.zeros(self.n_inputs)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x: np.ndarray, u: np.ndarray, net: ReducedNetwork, Vn_guess: np.ndarray,
                 pss_field: np.ndarray | None = None, tol: float = 1e-9, frozen: np.ndarray | None = None,
                 anchor: "Evaluation | None" = None, slot: int | None = None):
        """State derivatives dx/dt and the algebraic quantities at state x, inputs u.

        Limited states (exciter regulators, TCSC) outside their limits are clamped in x in place.
        ``pss_field``: PSS outputs to use for the static exciters' field voltage (PST compat stage 1).
        ``frozen``: boolean mask of states held constant (tripped machines).
        ``anchor``: an earlier evaluation on the same network, whose solution seeds the network's
        linear prediction (see :meth:`ReducedNetwork.solve`, also for ``slot``); else the solve
        starts from Vn_guess.
        """
        m = self.mac
        dx = np.empty_like(x)
        xm = self.view(x, "mac")
        psid, psiq, e, psi = mac.rotor_phasors(m, xm)
        xt = self.view(x, "tcsc")
        B = np.minimum(np.maximum(xt[0], self.tcsc.Bmin), self.tcsc.Bmax) if self.tcsc.n else xt[0]
        ref = float(np.add.reduce(xm[0])) * self._inv_ng if net.ref_w is None else float(net.ref_w @ xm[0])
        shunt, inj = self._shunts(x, net) if self._has_shunts else (None, None)
        Vn = net.solve(psi, B, Vn_guess, tol=tol, ref=ref,
                       anchor=None if anchor is None else (anchor.c_net, anchor.Vn), slot=slot, shunt=shunt,
                       inj=inj)
        Ig = net.gen_currents(psi, Vn)
        alg = mac.machine_algebraic(m, psid, psiq, e, Ig)
        fc = self._fused
        if fc is not None and fc.within_limits(x, alg.eterm):
            vex, pm, pss_out = fc.evaluate(x, alg, u, pss_field, self.sat_on, dx)
        else:
            vex, pm, pss_out = self._controls(x, u, xm, alg, pss_field, dx)
            mac.machine_rhs(m, xm, alg, vex, pm, self.sat_on, self.view(dx, "mac"))
        if self._has_shunts:
            self._shunt_rhs(x, u, net, Vn, dx)
        if frozen is not None:
            dx[frozen] = 0.0
        return dx, Evaluation(Vn=Vn, psi=psi, Ig=Ig, alg=alg, vex=vex, pm=pm, pss_out=pss_out, B=B, c_net=net.last_c)

    def _shunts(self, x: np.ndarray, net: ReducedNetwork) -> np.ndarray:
        """Admittance [pu] of the controlled shunts (SVC susceptances, modulated conductances) at the
        retained nodes of ``net``."""
        y = np.zeros(net.n, complex)
        if self.svc.n:
            k = net.nodes_of(self.svc.bus)
            np.add.at(y, k[k >= 0], 1j * svcm.svc_susceptance(self.svc, self.view(x, "svc"))[k >= 0])
        if self.lmod.n:
            k = net.nodes_of(self.lmod.bus)
            np.add.at(y, k[k >= 0], lmodm.lmod_conductance(self.lmod, self.view(x, "lmod"))[k >= 0])
        inj = None
        if self.mot.n:   # a motor: v' behind its stator impedance, a shunt 1/z and an injection v'/z
            k = net.nodes_of(self.mot.bus)
            xm = self.view(x, "mot")
            ym = 1.0 / self.mot.z_sys
            np.add.at(y, k[k >= 0], ym[k >= 0])
            inj = np.zeros(net.n, complex)
            np.add.at(inj, k[k >= 0], (ym * (xm[0] + 1j * xm[1]))[k >= 0])
        return y, inj

    def _shunt_rhs(self, x, u, net, Vn, dx) -> None:
        if self.svc.n:
            k = net.nodes_of(self.svc.bus)
            Vm = np.where(k >= 0, np.abs(Vn[np.maximum(k, 0)]) if Vn.size else 0.0, 0.0)
            svcm.svc_step(self.svc, self.view(x, "svc"), self.vref_svc, u[self._u_svc], Vm, self.view(dx, "svc"))
        if self.lmod.n:
            lmodm.lmod_step(self.lmod, self.view(x, "lmod"), u[self._u_lmod], self.view(dx, "lmod"))
        if self.mot.n:
            k = net.nodes_of(self.mot.bus)
            V = np.where(k >= 0, Vn[np.maximum(k, 0)] if Vn.size else 0.0, 0.0)
            xm = self.view(x, "mot")
            indm.motor_step(self.mot, xm, self.mot_f1, self.mot_f2, indm.motor_currents(self.mot, xm, V),
                            self.view(dx, "mot"))

    def _controls(self, x, u, xm, alg, pss_field, dx):
        """The control devices one module at a time (their defining equations, limits included):
        derivatives into dx; returns the field voltage and P_m per machine and the PSS outputs."""
        m = self.mac
        # PSS (output per PSS, with a trailing 0 for exciters on machines without one)
        pss_ext = self._pss_ext
        if self.pss.n:
            g = self.pss.gen
            pin = xm[1, g] if self._pss_speed_only else np.where(self.pss.power_input, alg.pelect[g] * m.s[g], xm[1, g])
            pss_out = pssm.pss_step(self.pss, self.view(x, "pss"), pin, self.view(dx, "pss"))
            pss_ext = np.concatenate((pss_out, self._zero1))
        else:
            pss_out = self._zero_pss
        vex = np.empty(m.n) if self._exc_all else self.vex0.copy()
        if self.sexc.n:
            g = self.sexc.gen
            ps_g = pss_ext[self._sexc_pss]
            if pss_field is not None:
                pfield = np.concatenate((pss_field, self._zero1))[self._sexc_pss]
            else:
                pfield = ps_g
            vex[g] = exc.static_step(self.sexc, self.view(x, "sexc"), self.vref_s, u[self._sexc_u], ps_g, pfield,
                                     alg.eterm[g], self.pst_compat, self.view(dx, "sexc"))
        if self.dexc.n:
            g = self.dexc.gen
            vex[g] = exc.dc_step(self.dexc, self.view(x, "dexc"), self.vref_d, u[self._dexc_u],
                                 pss_ext[self._dexc_pss], alg.eterm[g], self.view(dx, "dexc"))
        if self.st3.n:
            g = self.st3.gen
            Vt = alg.eq[g] - 1j * alg.ed[g]            # rotor frame, machine base
            It = alg.iqg[g] - 1j * alg.idg[g]
            ifd = mac.field_current(m, xm, alg.idg, self.sat_on)[g]
            vex[g] = st3m.st3_step(self.st3, self.view(x, "st3"), self.vref_st3, u[self._st3_u],
                                   pss_ext[self._st3_pss], Vt, It, ifd, self.view(dx, "st3"))
        pm = self.pm0
        if self.gov.n:
            xg = self.view(x, "gov")
            if self._gov_all:
                pm = gov.governor_pm(self.gov, xg)
                w = xm[1]
            else:
                pm = self.pm0.copy()
                pm[self.gov.gen] = gov.governor_pm(self.gov, xg)
                w = xm[1, self.gov.gen]
            gov.governor_step(self.gov, xg, self.pref, w, u[self._u_gov], self.view(dx, "gov"))
        if self.tcsc.n:
            tcscm.tcsc_step(self.tcsc, self.view(x, "tcsc"), u[self._u_tcsc], self.view(dx, "tcsc"))
        return vex, pm, pss_out

    def frozen_mask(self, gens_out) -> np.ndarray | None:
        """States held constant when the machines ``gens_out`` (indices) are tripped."""
        if not gens_out:
            return None
        mask = np.zeros(self.n_states, bool)
        names = {f"G{self.mac.mac[g]}" for g in gens_out}
        prefixes = names | {f"EXC_{n}" for n in names} | {f"PSS_{n}" for n in names} | {f"GOV_{n}" for n in names}
        for i, n in enumerate(self.state_names):
            if n.split(".")[0] in prefixes:
                mask[i] = True
        return mask

    def after(self, topo: Topology) -> "PowerSystem | None":
        """The system once the switching ``topo`` has settled: this case with the lines ``topo`` takes
        out (both ends open, or one end: an open-ended line carries nothing here) at status 0, at its
        own power flow (same generation schedule; the swing bus takes the change in losses). The
        model a controller should predict with after a line trip. An approximation of where the
        plant settles: this power flow holds the loads at their nominal powers and lets the swing
        bus take the imbalance, while the plant's loads depend on voltage and its governors share
        the change (after losing tie 8-9 of paper70, P_1_2 is -1.04 pu here and settles at -1.36 pu
        in the simulation); the controllers regulate deviations and track the measured state, which
        is enough for them (tests/area_controller/test_topology_update.py). None when ``topo`` holds what has
        no steady state of this kind (a fault still on, tripped machines, load steps), or when the
        power flow of the new topology fails (an island). Cached per set of lines."""
        if topo.faults or topo.stub_faults or topo.gens_out or topo.load_delta:
            return None
        rows = frozenset(topo.lines_out) | frozenset(r for r, _end in topo.open_ends)
        if not rows:
            return self._base or self
        cache = self.__dict__.setdefault("_after", {})
        if rows not in cache:
            from .errors import GridMPCError

            case = self.case.copy()
            status = case.tables["line"][:, case_col("line", "status")]
            status[sorted(rows)] = 0.0
            line = case.tables["line"]
            case.name = f"{self.case.name} without " + ", ".join(
                f"{int(line[r, 0])}-{int(line[r, 1])}" for r in sorted(rows))
            try:
                ps = PowerSystem(case, pst_compat=self.pst_compat, lv_load=self.lv_load)
            except (GridMPCError, np.linalg.LinAlgError, FloatingPointError):
                ps = None
            if ps is not None:
                ps._base = self._base or self
            cache[rows] = ps
        return cache[rows]

    def input_vector(self, values: dict[str, float] | None = None) -> np.ndarray:
        """Input vector from a {name: value} mapping (missing inputs are 0)."""
        u = np.zeros(self.n_inputs)
        for k, v in (values or {}).items():
            if k not in self.input_index:
                raise KeyError(f"unknown input {k!r}; inputs are {', '.join(self.input_names)}")
            u[self.input_index[k]] = v
        return u
