"""The differential equations of a case (machines, exciters, PSSs, governors, TCSCs) evaluated
together, fast (the network devices, SVCs, load modulation and motors, and the ST3 exciters have
empty rows here: their modules fill them, and the ST3's field voltage is a signal of stage 3).

The device modules (:mod:`.machine`, :mod:`.exciter`, :mod:`.pss`, :mod:`.governor`, :mod:`.tcsc`)
define the equations. Given the machines' algebraic quantities (currents, electrical torque, the
saturation function) and inside the controls' limits, every state derivative is linear in the
states and a few signals, so this module writes each derivative and each algebraic output of every
unit as a short linear combination ("terms": coefficient, signal index), built once from those
modules' parameters by following their equations, and evaluates them all in three gathers:

    stage 1  PSS outputs and governor power orders, then their output limits;
    stage 2  every control-state derivative, the algebraic field voltages (TA = 0 static
             exciters, then their limits); the DC exciters' saturation term;
    stage 3  the machines' derivatives (field voltage, mechanical power, T_e, i_d, i_q, Sat(E'q)).

Signals: the state vector x, the machine speeds and terminal voltages, the input vector u, the
PSS outputs fed to the field in PST's compat stage ordering, 1 and 0, the machines' electrical power
(machine base, a power-input PSS's input); stage 2 adds the limited
stage-1 outputs. When a limited state (E_fd of a static exciter with TA, V_R of a DC exciter, a TCSC
susceptance) is outside its limits the device modules are used instead, so the anti-windup and
PST's ordering quirks have one definition; so they are for configurations this form does not
cover (DC exciters without TE, DC2 exciters without TA), see :attr:`FusedDynamics.ok`; a DC
exciter without TA has its algebraic V_R clipped after stage 2 and added to its E_fd row; an ST3
exciter's V_R is among the limited states, a DC2's with its limits times the terminal voltage.

One definition per device (done for the PSS, the pattern for the others): the device module writes
its equations once as plain arithmetic on its parameters and signals (``pss.pss_equations``); its
step function calls it with arrays of every unit, and this builder calls it with one unit's
parameters and :class:`_Lin` signals, so the terms below (and the compiled kernel that gathers them)
are derived from the module's lines, not written again. Branches on a parameter (a bypassed
stage) are taken by the caller: a mask on arrays, a Python ``if`` per unit here.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from . import exciter_st3 as st3m
from . import pss as pssm
from .machine import _esat, field_current

_any = np.logical_or.reduce


class _Lin:
    """A linear combination of signals: {signal index: coefficient}."""

    __slots__ = ("t",)

    def __init__(self, t=None):
        self.t = defaultdict(float, t or {})

    def __add__(self, o):
        r = _Lin(self.t)
        for k, v in o.t.items():
            r.t[k] += v
        return r

    def __sub__(self, o):
        return self + o * -1.0

    def __mul__(self, c):
        return _Lin({k: v * float(c) for k, v in self.t.items()})

    __rmul__ = __mul__


class FusedDynamics:
    """All differential equations of a :class:`plant.system.PowerSystem` as three gathered linear stages."""

    def __init__(self, ps):
        self.ps = ps
        m, se, dc, pss, gv, tc = ps.mac, ps.sexc, ps.dexc, ps.pss, ps.gov, ps.tcsc
        ng, nx, nu, npss = m.n, ps.n_states, ps.n_inputs, pss.n
        self.ok = not (np.any(~dc.has_TA & dc.dc2) or not np.all(dc.has_TE))
        if not self.ok:
            return
        # signal layout of stage 1
        o_w, o_e, o_u, o_pf = nx, nx + ng, nx + 2 * ng, nx + 2 * ng + nu
        o_one = o_pf + npss
        o_pe = o_one + 2                       # ... 1, 0, then P_e per machine (machine base)
        self.n_sig = o_pe + ng
        o_y1 = self.n_sig                      # stage 2 appends the limited stage-1 outputs
        one = _Lin({o_one: 1.0})

        def X(key, s, i):
            sl, (_, nn) = ps.slices[key], ps.shapes[key]
            return _Lin({sl.start + s * nn + i: 1.0})

        W = lambda g: _Lin({o_w + int(g): 1.0})       # noqa: E731  speed of machine g
        PIN = lambda i: _Lin({(o_pe if pss.power_input[i] else o_w) + int(pss.gen[i]): 1.0})  # noqa: E731  PSS input
        E = lambda g: _Lin({o_e + int(g): 1.0})       # noqa: E731  terminal voltage of machine g
        U = lambda k: _Lin({o_u + int(k): 1.0})       # noqa: E731  input k
        # stage 1: PSS outputs (before the limits), governor power orders (before the limits)
        y1, lo1, hi1 = [], [], []
        pss_eq = [pssm.pss_equations(pss.K[i], pss.pot1[i], pss.pot2[i], pss.iTw[i], pss.iT2[i], pss.iT4[i],
                                     PIN(i), X("pss", 0, i), X("pss", 1, i), X("pss", 2, i)) for i in range(npss)]
        for i, (v2, v3, _d) in enumerate(pss_eq):
            y1.append(v3 if pss.has_T4[i] else v2)
            lo1.append(pss.Vmin[i])
            hi1.append(pss.Vmax[i])
        u_gov0 = ps._u_gov.start
        for i in range(gv.n):
            y1.append(one * (ps.pref[i] + gv.K[i] * gv.wref[i]) - gv.K[i] * W(gv.gen[i]) + U(u_gov0 + i))
            lo1.append(0.0)
            hi1.append(gv.Tmax[i])
        P = lambda i: _Lin({o_y1 + int(i): 1.0}) if i < npss else _Lin()       # noqa: E731  PSS output i
        PF = lambda i: _Lin({o_pf + int(i): 1.0}) if i < npss else _Lin()      # noqa: E731
        PORD = lambda i: _Lin({o_y1 + npss + i: 1.0})                         # noqa: E731
        # stage 2: derivatives of every control state, in state-vector order
        rows: dict[int, _Lin] = {}

        def put(key, s, i, lin):
            sl, (_, nn) = ps.slices[key], ps.shapes[key]
            rows[sl.start + s * nn + i] = lin

        field_alg, lo_f, hi_f, field_src = [], [], [], {}
        vr_alg, vr_row, vr_lim = [], [], []     # DC exciters without TA: algebraic V_R
        for i in range(se.n):
            g = se.gen[i]
            vtr = X("sexc", 0, i) if se.has_TR[i] else E(g)
            err = one * ps.vref_s[i] + U(ps._sexc_u[i]) + P(ps._sexc_pss[i]) - vtr
            va = se.pot[i] * err + se.pot1[i] * (X("sexc", 1, i) if se.has_TB[i] else err)
            iv = se.inv
            put("sexc", 0, i, iv["iTR"][i] * (E(g) - X("sexc", 0, i)))
            put("sexc", 1, i, iv["iTB"][i] * (err - X("sexc", 1, i)))
            put("sexc", 2, i, iv["iTA"][i] * (se.KA[i] * va - X("sexc", 2, i)))
            if se.has_TA[i]:
                field_src[int(g)] = ("x", next(iter(X("sexc", 2, i).t)))
            else:
                if ps.pst_compat:   # PST feeds the field its unclipped value, with the other PSS output
                    pf_term = se.pot[i] * (PF(ps._sexc_pss[i]) - P(ps._sexc_pss[i]))
                    field_alg.append(se.KA[i] * (va + pf_term))
                    lo_f.append(-np.inf)
                    hi_f.append(np.inf)
                else:
                    field_alg.append(se.KA[i] * va)
                    lo_f.append(se.Efd_min[i])
                    hi_f.append(se.Efd_max[i])
                field_src[int(g)] = ("f", len(field_alg) - 1)
        for i in range(dc.n):
            g = dc.gen[i]
            iv = dc.inv
            vtr = X("dexc", 0, i) if dc.has_TR[i] else E(g)
            err = (one * ps.vref_d[i] + U(ps._dexc_u[i]) + P(ps._dexc_pss[i]) - vtr
                   - iv["kf_tf"][i] * (X("dexc", 3, i) - X("dexc", 4, i)))
            va = dc.pot[i] * err + dc.pot1[i] * (X("dexc", 1, i) if dc.has_TB[i] else err)
            put("dexc", 0, i, iv["iTR"][i] * (E(g) - X("dexc", 0, i)))
            put("dexc", 1, i, iv["iTB"][i] * (err - X("dexc", 1, i)))
            put("dexc", 2, i, iv["iTA"][i] * (dc.KA[i] * va - X("dexc", 2, i)))
            if dc.has_TA[i]:
                put("dexc", 3, i, iv["iTE"][i] * (X("dexc", 2, i) - dc.KE[i] * X("dexc", 3, i)))
            else:   # V_R = clip(KA V_A) is algebraic: added to this row once limited (vr_*)
                put("dexc", 3, i, iv["iTE"][i] * (-dc.KE[i]) * X("dexc", 3, i))
                vr_alg.append(dc.KA[i] * va)
                vr_row.append(ps.slices["dexc"].start + 3 * dc.n + i)
                vr_lim.append((dc.VRmin[i], dc.VRmax[i], iv["iTE"][i]))
            put("dexc", 4, i, iv["iTF"][i] * (X("dexc", 3, i) - X("dexc", 4, i)))
            field_src[int(g)] = ("x", next(iter(X("dexc", 3, i).t)))
        st3 = ps.st3
        for i in range(st3.n):   # ST3 exciters: nonlinear (rectifier supply and regulation), rows by st3_step
            for s_ in range(3):
                put("st3", s_, i, _Lin())
            field_src[int(st3.gen[i])] = ("s", i)
        for i, (_v2, _v3, (d1, d2, d3)) in enumerate(pss_eq):
            put("pss", 0, i, d1)
            put("pss", 1, i, d2)
            put("pss", 2, i, d3 if pss.has_T4[i] else _Lin())
        pm_of = {}                              # mechanical power of machine g (governor output)
        for i in range(gv.n):
            x1, x2, x3 = X("gov", 0, i), X("gov", 1, i), X("gov", 2, i)
            put("gov", 0, i, (1.0 / gv.Ts[i]) * (PORD(i) - x1))
            put("gov", 1, i, (1.0 / gv.Tc[i]) * ((1.0 - gv.a3[i]) * x1 - x2))
            put("gov", 2, i, (1.0 / gv.T5[i]) * ((1.0 - gv.a4[i]) * (x2 + gv.a3[i] * x1) - x3))
            pm_of[int(gv.gen[i])] = x3 + gv.a4[i] * (x2 + gv.a3[i] * x1)
        for i in range(tc.n):
            put("tcsc", 0, i, (1.0 / tc.T[i]) * (tc.K[i] * U(ps._u_tcsc.start + i) - X("tcsc", 0, i)))
        # the network devices (SVCs, load modulation, motors) depend on the network solution: their
        # rows are left empty here and written by their modules (PowerSystem._shunt_rhs) or by the
        # compiled step's device code after the network solve
        for key in ("svc", "lmod", "mot"):
            ns, nn = ps.shapes[key]
            for s_ in range(ns):
                for i in range(nn):
                    put(key, s_, i, _Lin())
        first = ps.slices["mac"].stop
        self.z = slice(first, nx)
        if sorted(rows) != list(range(first, nx)):
            raise AssertionError("fused controls: every control state needs a derivative row")
        z_rows = [rows[k] for k in range(first, nx)]
        self.n_z, self.n_f, self.n_v = len(z_rows), len(field_alg), len(vr_alg)
        self.vr_row = np.array(vr_row, int) - first
        lv = np.array(vr_lim, float).reshape(-1, 3)
        self.lo_v, self.hi_v, self.vr_iTE = lv[:, 0].copy(), lv[:, 1].copy(), lv[:, 2].copy()
        self.C1, self.I1 = self._pack(y1, o_one + 1)
        self.lo1, self.hi1 = np.array(lo1, float), np.array(hi1, float)
        self.n_y1 = len(y1)
        self.C2, self.I2 = self._pack(z_rows + field_alg + vr_alg, o_one + 1)
        self.lo_f, self.hi_f = np.array(lo_f, float), np.array(hi_f, float)
        self.npss = npss
        # stage 3 signals: stage 2's, the limited algebraic fields, then T_e, i_d, i_q, Sat(E'q)
        o_f = o_y1 + self.n_y1
        o_te, o_id, o_iq, o_sat = o_f + self.n_f, o_f + self.n_f + ng, o_f + self.n_f + 2 * ng, o_f + self.n_f + 3 * ng
        o_st3 = o_sat + ng                      # then the ST3 field voltages
        mac_rows = [None] * (6 * ng)
        for g in range(ng):
            Xm = lambda s_: X("mac", s_, g)                              # noqa: E731
            kind, k = field_src.get(g, ("c", 0))
            vex = (_Lin({k: 1.0}) if kind == "x" else _Lin({o_f + k: 1.0}) if kind == "f"
                   else _Lin({o_st3 + k: 1.0}) if kind == "s" else one * ps.vex0[g])
            pm = pm_of.get(g, one * ps.pm0[g])
            Te, idg, iqg, esat = (_Lin({o + g: 1.0}) for o in (o_te, o_id, o_iq, o_sat))
            dw = Xm(1) - one
            eqp, psikd, edp, psikq = Xm(2), Xm(3), Xm(4), Xm(5)
            eq_rows = [m.omega_b * dw,
                       m.i2H[g] * (pm - Te - m.D[g] * dw),
                       m.iTdop[g] * (vex - esat - m.k6[g] * (eqp - psikd) - m.k7[g] * idg),
                       m.iTdopp[g] * (eqp - psikd - m.k8[g] * idg),
                       m.miTqop[g] * (m.k11[g] * (edp - psikq) + edp + m.k12[g] * iqg),
                       m.iTqopp[g] * (edp - psikq - m.k13[g] * iqg)]
            for s_, lin in enumerate(eq_rows):
                mac_rows[s_ * ng + g] = lin if m.active[s_, g] else _Lin()
        self.C3, self.I3 = self._pack(mac_rows, o_one + 1)
        self.mac_z = ps.slices["mac"]
        self.sat_any = m.sat_any
        # field voltage and mechanical power per machine, for the evaluation record
        src_v = []
        for g in range(ng):
            kind, k = field_src.get(g, ("c", g))
            src_v.append(k if kind == "x" else nx + k if kind == "f" else nx + self.n_f + ng + k if kind == "s"
                         else nx + self.n_f + k)
        self.Ivex = np.array(src_v, int)
        self.vex0, self.pm0 = ps.vex0, ps.pm0
        self.gov_gen, self.gov_all = gv.gen, ps._gov_all
        # DC saturation (efd state and its derivative row inside the z block) and the limited states
        self.sat = bool(dc.n and dc.inv["sat"])
        efd_pos = np.array([ps.slices["dexc"].start + 3 * dc.n + i for i in range(dc.n)], int)
        self.sat_x, self.sat_row = efd_pos, efd_pos - first
        self.sat_A, self.sat_B, self.sat_iTE = dc.Asat, dc.Bsat, dc.inv["iTE"]
        lim_i, lim_lo, lim_hi = [], [], []
        for i in np.flatnonzero(se.has_TA):
            lim_i.append(ps.slices["sexc"].start + 2 * se.n + i)
            lim_lo.append(se.Efd_min[i])
            lim_hi.append(se.Efd_max[i])
        for i in range(dc.n):   # a DC2's limits scale with its terminal voltage: checked with it (dc2_*)
            free = dc.dc2[i] or not dc.has_TA[i]      # (without TA V_R is algebraic, clipped in stage 2)
            lim_i.append(ps.slices["dexc"].start + 2 * dc.n + i)
            lim_lo.append(-np.inf if free else dc.VRmin[i])
            lim_hi.append(np.inf if free else dc.VRmax[i])
        k2 = np.flatnonzero(dc.dc2)
        self.dc2_x = ps.slices["dexc"].start + 2 * dc.n + k2
        self.dc2_gen, self.dc2_lo, self.dc2_hi = dc.gen[k2], dc.VRmin[k2], dc.VRmax[k2]
        for i in range(tc.n):
            lim_i.append(ps.slices["tcsc"].start + i)
            lim_lo.append(tc.Bmin[i])
            lim_hi.append(tc.Bmax[i])
        for i in range(st3.n):
            lim_i.append(ps.slices["st3"].start + 2 * st3.n + i)
            lim_lo.append(st3.VRmin[i])
            lim_hi.append(st3.VRmax[i])
        for i in range(ps.svc.n):
            lim_i.append(ps.slices["svc"].start + i)
            lim_lo.append(ps.svc.Bmin[i])
            lim_hi.append(ps.svc.Bmax[i])
        for i in range(ps.lmod.n):
            lim_i.append(ps.slices["lmod"].start + i)
            lim_lo.append(ps.lmod.Gmin[i])
            lim_hi.append(ps.lmod.Gmax[i])
        self.lim_i = np.array(lim_i, int)
        self.lim_lo, self.lim_hi = np.array(lim_lo, float), np.array(lim_hi, float)
        self.zero_pf = np.zeros(npss)
        # without a separate field PSS signal the field sees this stage's PSS outputs
        self.pf_slice = slice(o_pf, o_pf + npss) if (ps.pst_compat and self.n_f) else None
        self._tail = np.array([1.0, 0.0])
        self._zero1, self._no_st3 = np.zeros(1), np.zeros(0)

    def _st3(self, x, alg, u, y1, sat_on, dx):
        """The ST3 exciters (st3_step, inside their V_R limits): derivatives into dx, field voltages."""
        ps = self.ps
        g = ps.st3.gen
        ifd = field_current(ps.mac, ps.view(x, "mac"), alg.idg, sat_on)[g]
        pss_ext = np.concatenate((y1[: self.npss], self._zero1))
        return st3m.st3_step(ps.st3, ps.view(x, "st3"), ps.vref_st3, u[ps._st3_u], pss_ext[ps._st3_pss],
                             alg.eq[g] - 1j * alg.ed[g], alg.iqg[g] - 1j * alg.idg[g], ifd, ps.view(dx, "st3"))

    @staticmethod
    def _pack(lins, zero_index):
        """Rows of terms as (coefficients, signal indices), padded with 0 * (the zero signal)."""
        width = max([len(r.t) for r in lins] + [1])
        C = np.zeros((len(lins), width))
        idx = np.full((len(lins), width), zero_index, int)
        for r, lin in enumerate(lins):
            for j, (k, v) in enumerate(sorted(lin.t.items())):
                C[r, j] = v
                idx[r, j] = k
        return C, idx

    def within_limits(self, x: np.ndarray, eterm: np.ndarray | None = None) -> bool:
        """True when no limited state is outside its limits (the linear form then holds exactly);
        a DC2 exciter's V_R limits are VRmax, VRmin times its machine's terminal voltage ``eterm``
        (without it, a case with DC2 exciters is never within)."""
        if self.dc2_x.size:
            if eterm is None:
                return False
            et = eterm[self.dc2_gen]
            v = x[self.dc2_x]
            if _any(v > self.dc2_hi * et) or _any(v < self.dc2_lo * et):
                return False
        if not self.lim_i.size:
            return True
        v = x[self.lim_i]
        return not (_any(v > self.lim_hi) or _any(v < self.lim_lo))

    def evaluate(self, x, alg, u, pss_field, sat_on, dx):
        """Every state derivative into dx, given the machines' algebraic quantities ``alg``; returns
        (field voltage, P_m, PSS outputs) per machine / PSS. Call only when :meth:`within_limits`
        holds."""
        ps = self.ps
        omega = x[self.mac_z][ps.mac.n: 2 * ps.mac.n]
        eterm = alg.eterm
        sig = np.concatenate((x, omega, eterm, u, self.zero_pf if pss_field is None else pss_field, self._tail,
                              alg.pelect * ps.mac.s))
        y1 = np.add.reduce(self.C1 * sig[self.I1], axis=1)
        y1 = np.minimum(np.maximum(y1, self.lo1), self.hi1)
        if pss_field is None and self.pf_slice is not None:
            sig[self.pf_slice] = y1[: self.npss]
        w = np.concatenate((sig, y1))
        out = np.add.reduce(self.C2 * w[self.I2], axis=1)
        nz, nf = self.n_z, self.n_f
        dz = out[:nz]
        if self.sat:
            efd = x[self.sat_x]
            se = self.sat_A * np.exp(self.sat_B * np.abs(efd)) * np.sign(efd)
            dz[self.sat_row] -= self.sat_iTE * se * efd
        dx[self.z] = dz
        fields = np.minimum(np.maximum(out[nz:nz + nf], self.lo_f), self.hi_f)
        if self.n_v:
            vr = np.minimum(np.maximum(out[nz + nf:], self.lo_v), self.hi_v)
            dz[self.vr_row] += self.vr_iTE * vr
            dx[self.z] = dz
        eqp = x[self.mac_z][2 * ps.mac.n: 3 * ps.mac.n]
        esat = _esat(ps.mac, eqp, sat_on) if self.sat_any else eqp
        efd3 = self._st3(x, alg, u, y1, sat_on, dx) if ps.st3.n else self._no_st3
        w3 = np.concatenate((w, fields, alg.Te, alg.idg, alg.iqg, esat, efd3))
        dx[self.mac_z] = np.add.reduce(self.C3 * w3[self.I3], axis=1)
        vex = np.concatenate((x, fields, self.vex0, efd3))[self.Ivex]
        if not self.gov_gen.size:
            pm = self.pm0
        else:
            xg = ps.view(x, "gov")
            pm_g = xg[2] + ps.gov.a4 * (xg[1] + ps.gov.a3 * xg[0])
            if self.gov_all:
                pm = pm_g
            else:
                pm = self.pm0.copy()
                pm[self.gov_gen] = pm_g
        return vex, pm, y1[: self.npss]
