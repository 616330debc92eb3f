"""Dynamic state estimation of an area's own units from their PMUs (what a controller may know).

Decentralised per unit, vectorised across units (no Python loop over units):

* **Machine** (angle, speed, E'q, psi_kd, E'd, psi_kq; PST's subtransient model, ``plant.models.machine``):
  a square-root UKF per unit (``area_controller.ukf``) driven by one of the two phasors its PMU
  measures at the terminal and corrected by the other (``DSESettings.input``): by default the
  measured current I = conj((P + jQ) / V) as the input and the terminal voltage V as the output;
  the issue's form, V as the input and I as the output, is the option "voltage" (with noisy PMUs
  its input error reaches the machine current multiplied by the Norton admittance y_g, 25-430 pu
  here: twice the speed error at 1 % TVE, ``benchmarks/state_estimation.py``). The input is
  interpolated linearly between reporting instants and the model integrated with Heun's method in
  sub-steps of at most ``substep``. The model needs only the unit's own data and its terminal
  phasors: it holds during a network fault too, since the network is not in it.
* **Exciter, PSS, governor** (``plant.models``): their own equations, driven by the measured terminal
  voltage magnitude, the controller's own commands and the machine's speed, integrated along with
  the machine filter's mean (sigma point 0) over each interval; they give the machine filter its
  field voltage and mechanical power. Their states are these model trajectories (no PMU sees them;
  their errors decay with their own time constants). Where the field voltage is algebraic in the
  speed (a static exciter without TA: G9, whose PSS and KA = 200 turn a speed error into E_fd 8e4
  times larger with data16m's PSS) each sigma point gets the field voltage of its own speed with
  exact PMUs (``DSESettings.field``), so that the covariance knows that coupling.
* **TCSC**: a scalar Kalman filter per TCSC: its first-order model driven by the controller's own
  command (known), corrected by the susceptance measured from the TCSC-branch current and the two
  end voltages (PMUs at its two buses); with noisy PMUs the model carries most of the weight.

Robustness: a unit's frame that is missing or unusable (the caller decides: flagged, stale,
non-finite, out of range) is skipped: the filter predicts with the last good input held, its
covariance growing by Q. A step of the terminal voltage off the line through the two previous
frames (a switching) holds the old input to the end of the interval, adds ``q_jump`` and suspends
the innovation gate for ``jump_grace`` frames. Otherwise a frame whose normalised innovation squared
exceeds ``nis_reject`` is rejected (prediction only); after ``reinit_after`` consecutive rejections
(a model mismatch, a bias) the unit is re-initialised from the current frame (steady-state formulas
of ``machine_init``, the speed from the PMU's bus frequency, covariance back to P0). A unit without
a usable frame for ``unobservable_after`` seconds is *unobservable*: its estimate is frozen until its
next usable frame re-initialises it, and it counts as observable again ``settle_frames`` later (the
caller applies its degradation rules meanwhile).

Assumed known: every unit's model and parameters, the exciter/governor set points, the TCSC data
(the controller's own models), the PMU accuracy (``noise_tve``). Units: pu on the machine base for
machine states, system base for V, I, S; rad, s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from plant.models import exciter as exc
from plant.models import governor as gov
from plant.models import machine as mac
from plant.models import pss as pssm
from plant.models import tcsc as tcscm

from .ukf import SRUKF, SigmaWeights

MACHINE_STATES = mac.STATE_NAMES     # delta, omega, eqp, psikd, edp, psikq


@dataclass
class DSESettings:
    noise_tve: float = 0.0          # RMS TVE of every PMU the filter assumes (as a fraction)
    substep: float = 0.0085         # s: largest integration sub-step between frames (2 at 60 frames/s;
                                    # the machine with its voltage input has eigenvalues to -42 /s)
    alpha: float = 1.0              # sigma-point spread (all covariance weights >= 0 with beta = 2, kappa = 0)
    beta: float = 2.0
    kappa: float = 0.0
    #: process noise intensities [unit^2 / s] of delta, omega, E'q, psi_kd, E'd, psi_kq
    q: tuple = (1e-8, 1e-9, 1e-6, 1e-6, 1e-6, 1e-6)
    #: initial standard deviations of the same states
    p0: tuple = (0.005, 2e-4, 0.005, 0.005, 0.005, 0.005)
    #: the model's input phasor: "current" (output: the terminal voltage) or "voltage" (output: the
    #: current). The current input is the default: a voltage input's noise reaches the machine current
    #: multiplied by y_g (25-430 pu on paper70), a current input's by 1 (benchmarks/dse_speed.py
    #: compares them: fault-bus1 at 1 % TVE, speed RMS 1.4e-4 / 2.7e-4 pu, angle 0.39 / 0.52 deg in A2)
    input: str = "current"
    #: the terminal voltage the exciter models see: "model" (the machine filter's mean, with a current
    #: input |psi - I / y_g|), "measured" (the PMU's, interpolated; its noise reaches E_fd times KA) or
    #: "auto": measured with exact PMUs (noise_tve 0; the model's residual bias of ~3e-4 pu would
    #: move G9's E'q by 0.01 through its KA = 200 exciter), the model's with noisy ones
    exciter_voltage: str = "auto"
    r_floor: float = 2e-3           # pu current: model mismatch floor of the output noise (voltage input)
    r_floor_v: float = 1e-4         # pu voltage: the same with the current as input
    input_noise_gain: float = 1.0   # scale of the input noise's contribution to the process noise
    nis_reject: float = 30.0        # normalised innovation squared (2 dof) above which a frame is rejected
    reinit_after: int = 6           # consecutive rejected frames before a re-initialisation
    jump_grace: int = 6             # frames after a voltage jump without the innovation gate
    settle_frames: int = 12         # frames after a re-initialisation before the unit counts as observable
    unobservable_after: float = 0.25  # s without a usable frame before a unit is unobservable
    jump_dv: float = 0.005          # pu: a terminal voltage off the straight line through the two previous
                                    # frames by more than this (or 6 noise_tve) has jumped (a switching)
    #: standard deviations added to a prediction across a jump (delta, omega, E'q, psi_kd, E'd, psi_kq)
    q_jump: tuple = (2e-3, 1e-3, 2e-3, 5e-3, 2e-3, 5e-3)
    #: the field voltage of a unit whose field is algebraic in its speed (a static exciter without TA,
    #: G9: 8e4 pu of E_fd per pu of speed with data16m's PSS): "point" each sigma point gets the field
    #: voltage of its own speed (the PSS and exciter output equations at the mean's control states),
    #: so that the covariance carries the speed-to-field coupling; "mean" every point the mean's (the
    #: chain's gain then lies outside the filter's model: with data16m's PSS on G9 and exact PMUs the
    #: filter then loses G9, rejecting frame after frame); "auto": point with exact PMUs, mean with
    #: noisy ones (there the PSS states, driven by the noisy speed estimate and held exact, make the
    #: coupling overconfident: G9's speed error at 1 % TVE 2.4e-4 pu against 9e-5 with the mean's;
    #: ``benchmarks/state_estimation.py g9``)
    field: str = "auto"
    tcsc_q: float = 1e-6            # pu^2/s: TCSC susceptance model noise
    tcsc_r_floor: float = 1e-2      # pu: TCSC susceptance measurement floor


def take(p, idx):
    """Machine-type parameter dataclass restricted (or repeated) to units ``idx`` (last axis)."""
    kw = {}
    for f in fields(p):
        v = getattr(p, f.name)
        if isinstance(v, np.ndarray):
            kw[f.name] = v[..., idx]
    return replace(p, **kw)


class _Rows:
    """A stand-in case holding some rows of device tables (the plant's parameter builders read only
    ``tables``), so the area's devices are built by the plant's own code."""

    def __init__(self, case, rows: dict):
        self.tables = {name: case.tables[name][r] for name, r in rows.items()}


class UnitModel:
    """Machine equations driven by one measured terminal phasor, over a batch of (unit, point) columns.

    ``mode`` "voltage": the input W is the terminal voltage V, the machine current follows from the
    states, I = y_g (psi - V), and the output is I. "current": the input is the measured current I
    and the output the terminal voltage V = psi - I / y_g. (y_g: the Norton admittance, system base.)"""

    def __init__(self, p: mac.MachineParams, sat_on: np.ndarray, k: int, mode: str = "voltage"):
        if mode not in ("voltage", "current"):
            raise ValueError(f"mode must be 'voltage' or 'current', got {mode!r}")
        b = p.n
        self.b, self.k, self.mode = b, k, mode
        rep = np.repeat(np.arange(b), k)
        self.p = take(p, rep)
        self.sat_on = sat_on[rep]
        self.yg = self.p.y_sys
        self.omega_b = p.omega_b

    def current(self, x: np.ndarray, W: np.ndarray):
        """psi''d, psi''q, e^{j delta}, psi and the network current (system base) of states x (6, b k)
        with input phasors W (b k,)."""
        psid, psiq, e, psi = mac.rotor_phasors(self.p, x)
        return psid, psiq, e, psi, (self.yg * (psi - W) if self.mode == "voltage" else W)

    def rhs(self, x: np.ndarray, W: np.ndarray, vex: np.ndarray, pm: np.ndarray) -> np.ndarray:
        psid, psiq, e, _psi, Ig = self.current(x, W)
        alg = mac.machine_algebraic(self.p, psid, psiq, e, Ig)
        out = np.empty_like(x)
        mac.machine_rhs(self.p, x, alg, vex, pm, self.sat_on, out)
        return out

    def propagate(self, X: np.ndarray, W: np.ndarray, vex_a, vex_b, pm_a, pm_b, h: float) -> np.ndarray:
        """Heun over len(W) - 1 sub-steps of h. X (b, k, 6); W (s+1, b) input phasors at the
        sub-step ends; vex/pm (s, b) of the two Heun stages of each sub-step. Returns (b, k, 6)."""
        k = self.k
        va, vb = np.repeat(vex_a, k, axis=1), np.repeat(vex_b, k, axis=1)
        pa, pb = np.repeat(pm_a, k, axis=1), np.repeat(pm_b, k, axis=1)
        return self.heun(X, W, h, lambda j, stage, x: (va[j], pa[j]) if stage == 0 else (vb[j], pb[j]))

    def heun(self, X: np.ndarray, W: np.ndarray, h: float, inputs) -> np.ndarray:
        """Heun over len(W) - 1 sub-steps of h of points X (b, k, 6) with input phasors W (s+1, b);
        ``inputs(j, stage, x)``: the field voltages and mechanical powers (b k,) of the columns x
        (6, b k) at stage 0 (start) or 1 (predictor) of sub-step j. Returns (b, k, 6)."""
        b, k = self.b, self.k
        x = X.reshape(b * k, 6).T.copy()
        Wr = np.repeat(W, k, axis=1)
        for j in range(W.shape[0] - 1):
            f1 = self.rhs(x, Wr[j], *inputs(j, 0, x))
            x1 = x + h * f1
            f2 = self.rhs(x1, Wr[j + 1], *inputs(j, 1, x1))
            x += 0.5 * h * (f1 + f2)
        return x.T.reshape(b, k, 6)

    def terminal(self, x: np.ndarray, W: np.ndarray) -> np.ndarray:
        """Terminal voltage magnitude of states x (6, b k) with input phasors W."""
        if self.mode == "voltage":
            return np.abs(W)
        return np.abs(self.current(x, W)[3] - W / self.yg)

    def measure(self, X: np.ndarray, W: np.ndarray) -> np.ndarray:
        """Output [Re, Im] (b, k, 2) of points X (b, k, 6) with input phasors W (b,)."""
        b, k = X.shape[0], X.shape[1]
        if b != self.b:
            raise ValueError("measure: batch size mismatch")
        x = X.reshape(b * k, 6).T
        Wk = np.repeat(W, k)
        _d, _q, _e, psi, Ig = self.current(x, Wk)
        y = (Ig if self.mode == "voltage" else psi - Wk / self.yg).reshape(b, k)
        return np.stack([y.real, y.imag], axis=-1)


class UnitControls:
    """The units' exciters, PSSs and governors (the plant's models, restricted to the units)."""

    def __init__(self, ps, gidx: np.ndarray):
        self.ps = ps
        nu = gidx.size
        self.nu = nu
        loc = {int(g): i for i, g in enumerate(gidx)}
        num = {int(ps.mac.mac[g]): i for i, g in enumerate(gidx)}   # generator number -> unit
        case = ps.case

        def rows(devgen):
            return np.array([i for i, g in enumerate(devgen) if int(g) in loc], int)

        self.rs, self.rd = rows(ps.sexc.gen), rows(ps.dexc.gen)
        self.rp, self.rg = rows(ps.pss.gen), rows(ps.gov.gen)
        sub = _Rows(case, {"exciter_static": self.rs, "exciter_dc": self.rd, "pss": self.rp, "governor": self.rg})
        self.sexc = exc.static_params(sub, num)
        self.dexc = exc.dc_params(sub, num)
        self.pss = pssm.pss_params(sub, num)
        self.gov = gov.governor_params(sub, num)
        self.vref_s = ps.vref_s[self.rs]
        self.vref_d = ps.vref_d[self.rd]
        self.pref = ps.pref[self.rg]
        self.vex_const = ps.vex0[gidx].copy()
        self.pm_const = ps.pm0[gidx].copy()
        modelled = {int(g) for g in ps.sexc.gen} | {int(g) for g in ps.dexc.gen}
        other = [int(ps.mac.mac[g]) for g in gidx if f"exc_G{int(ps.mac.mac[g])}" in ps.input_index
                 and int(g) not in modelled]
        if other:
            raise ValueError(f"the state estimator models static and DC exciters only; G{other[0]}'s is "
                             f"another kind (use the ideal state)")
        if np.any(self.pss.power_input):
            raise ValueError("the state estimator supports speed-input PSSs only")
        self.pss_of = np.full(nu, -1)
        self.pss_of[self.pss.gen] = np.arange(self.pss.n)
        self._ps_idx = np.where(self.pss_of >= 0, np.arange(nu), nu)     # unit -> its PSS output (nu: none)
        self._gov_zero = np.zeros(self.gov.n)
        self.pst_compat = ps.pst_compat
        #: units whose field voltage is algebraic in the speed (a static exciter without TA: the PSS's
        #: output reaches E_fd times KA within the step, 8e4 pu per pu of speed on G9 with data16m's PSS)
        alg = ~self.sexc.has_TA
        self.alg_units = self.sexc.gen[alg]
        self.alg_rows = np.flatnonzero(alg)
        pos = {int(u): i for i, u in enumerate(self.alg_units)}
        self._alg_pss = np.array([pos.get(int(g), -1) for g in self.pss.gen], int)
        self.xs = np.zeros((3, self.sexc.n))
        self.xd = np.zeros((5, self.dexc.n))
        self.xp = np.zeros((3, self.pss.n))
        self.xg = np.zeros((3, self.gov.n))

    def init(self, vex0, eterm0, pm0, omega0, units=None) -> None:
        """Equilibrium states for field voltage, terminal voltage, mechanical power and speed of the
        units (all, or the boolean mask ``units``)."""
        m = np.ones(self.nu, bool) if units is None else units
        s, d, p, g = self.sexc.gen, self.dexc.gen, self.pss.gen, self.gov.gen
        if s.size:
            xs, _ = exc.static_init(self.sexc, vex0[s], eterm0[s])
            self.xs[:, m[s]] = xs[:, m[s]]
        if d.size:
            try:
                xd, _ = exc.dc_init(self.dexc, vex0[d], eterm0[d])
            except ValueError:      # a regulator output beyond its limits: the operating point's instead
                xd, _ = exc.dc_init(self.dexc, self.vex_const[d], eterm0[d])
            self.xd[:, m[d]] = xd[:, m[d]]
        if p.size:
            self.xp[:, m[p]] = pssm.pss_init(self.pss, omega0[p])[:, m[p]]
        if g.size:
            xg, _ = gov.governor_init(self.gov, np.clip(pm0[g], 0.0, self.gov.Tmax))
            self.xg[:, m[g]] = xg[:, m[g]]

    def evaluate(self, xs, xd, xp, xg, eterm, omega, u_exc):
        """Derivatives of the four blocks, field voltage and mechanical power per unit."""
        dxs, dxd, dxp, dxg = (np.empty_like(a) for a in (xs, xd, xp, xg))
        pss_out = np.zeros(self.nu + 1)
        if self.pss.n:
            pss_out[self.pss.gen] = pssm.pss_step(self.pss, xp, omega[self.pss.gen], dxp)
        ps_u = pss_out[self._ps_idx]
        vex = self.vex_const.copy()
        if self.sexc.n:
            g = self.sexc.gen
            vex[g] = exc.static_step(self.sexc, xs, self.vref_s, u_exc[g], ps_u[g], ps_u[g], eterm[g],
                                     self.pst_compat, dxs)
        if self.dexc.n:
            g = self.dexc.gen
            vex[g] = exc.dc_step(self.dexc, xd, self.vref_d, u_exc[g], ps_u[g], eterm[g], dxd)
        pm = self.pm_const.copy()
        if self.gov.n:
            g = self.gov.gen
            pm[g] = gov.governor_pm(self.gov, xg)
            gov.governor_step(self.gov, xg, self.pref, omega[g], self._gov_zero, dxg)
        return (dxs, dxd, dxp, dxg), vex, pm

    def field_at(self, xs, xp, eterm, omega: np.ndarray, u_exc: np.ndarray) -> np.ndarray:
        """Field voltages (len(alg_units), k) of the algebraic-field units at point speeds omega (same
        shape), the PSS and exciter states xs, xp and terminal voltages eterm (nu,) shared; the
        plant's PSS and exciter equations, evaluated once for all points."""
        k = omega.shape[1]
        ps_u = np.zeros((k, self.nu))
        if self.pss.n:
            w = np.ones((k, self.pss.n))                   # the other units' PSSs: outputs not used
            m = self._alg_pss >= 0
            w[:, m] = omega[self._alg_pss[m]].T
            ps_u[:, self.pss.gen] = pssm.pss_step(self.pss, xp, w, np.empty((3, k, self.pss.n)))
        g = self.sexc.gen
        vex = exc.static_step(self.sexc, xs.copy(), self.vref_s, u_exc[g], ps_u[:, g], ps_u[:, g], eterm[g],
                              self.pst_compat, np.empty((3, k, self.sexc.n)))
        return np.broadcast_to(vex, (k, self.sexc.n))[:, self.alg_rows].T

    def driver(self, machine, k: int, W: np.ndarray, eterm, u_exc: np.ndarray, h: float, point_field: bool):
        """The ``inputs`` of :meth:`UnitModel.heun` for k points per unit, point 0 the mean (the
        sigma points; ``machine``: the UnitModel of one point per unit): at each stage the controls are evaluated at the mean point's speed
        and terminal voltage, and integrated by Heun along with it, so that the PSSs and governors
        see the speed as it evolves over the interval; every point gets the mean's field voltage and
        mechanical power, but with ``point_field`` the algebraic-field units' points the field voltage
        of their own speed (:meth:`field_at`). ``W`` (s+1, nu): the input phasors; ``eterm`` (s+1,
        nu): the terminal voltage magnitudes the exciters see; None: the mean point's (with a
        current input, |psi - I / y_g|: the measured voltage's noise filtered through the machine
        states, ten times less at 1 % TVE on paper70). The control states advance as the machine
        points are propagated."""
        alg = self.alg_units if point_field else self.alg_units[:0]
        cols = (alg[:, None] * k + np.arange(k)[None, :]).ravel()
        st = {}

        def inputs(j, stage, x):
            xm = x[:, ::k]
            e = machine.terminal(xm, W[j + stage]) if eterm is None else eterm[j + stage]
            if stage == 0:
                x0 = (self.xs, self.xd, self.xp, self.xg)
                d, vex, pm = self.evaluate(*x0, e, xm[1], u_exc)
                st["x0"], st["d1"] = x0, d
                xc = x0
                st["x1"] = tuple(a + h * da for a, da in zip(x0, d))
            else:
                xc = st["x1"]
                d, vex, pm = self.evaluate(*xc, e, xm[1], u_exc)
                self.xs, self.xd, self.xp, self.xg = (a + 0.5 * h * (f + g) for a, f, g in zip(st["x0"], st["d1"], d))
            v = np.repeat(vex, k)
            if cols.size:
                v[cols] = self.field_at(xc[0], xc[2], e, x[1, cols].reshape(alg.size, k), u_exc).ravel()
            return v, np.repeat(pm, k)

        return inputs

    def state_items(self, names_of_unit):
        """(name, block, row, col) of every control state, plant naming."""
        out = []
        for blk, p, snames, prefix in (("xs", self.sexc, exc.STATIC_STATES, "EXC_"), ("xd", self.dexc, exc.DC_STATES, "EXC_"),
                                       ("xp", self.pss, pssm.STATE_NAMES, "PSS_"), ("xg", self.gov, gov.STATE_NAMES, "GOV_")):
            for r, sn in enumerate(snames):
                for c, u in enumerate(p.gen):
                    out.append((f"{prefix}{names_of_unit[u]}.{sn}", blk, r, c))
        return out


class AreaDSE:
    """The dynamic state estimator of one area's units (and TCSCs); see the module docstring.

    ``gens``: generator numbers of the units; ``tcsc``: list of (TCSC id, from bus, to bus) the area
    owns; ``inputs``: the controller's input names (its commands ``u`` are in this order)."""

    def __init__(self, ps, gens, inputs, tcsc=(), settings: DSESettings | None = None):
        self.s = s = settings or DSESettings()
        if not (math.isfinite(s.noise_tve) and 0 <= s.noise_tve <= 0.5):
            raise ValueError(f"noise_tve must be in [0, 0.5], got {s.noise_tve!r}")
        for name, allowed in (("input", ("current", "voltage")), ("exciter_voltage", ("auto", "model", "measured")),
                              ("field", ("auto", "point", "mean"))):
            if getattr(s, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(s, name)!r}")
        self.ps = ps
        self.gens = [int(g) for g in gens]
        gidx = np.array([ps.gen_idx[g] for g in self.gens], int)
        self.gidx = gidx
        nu = self.nu = gidx.size
        self.mp = take(ps.mac, gidx)
        self.sat_on = ps.sat_on[gidx]
        self.w = SigmaWeights(6, s.alpha, s.beta, s.kappa)
        self.model = UnitModel(self.mp, self.sat_on, 2 * 6 + 1, s.input)
        self.model1 = UnitModel(self.mp, self.sat_on, 1, s.input)
        self.ukf = SRUKF(6, 2, nu, self.w)
        self.ctl = UnitControls(ps, gidx)
        p = self.mp
        self._yg = self.model1.yg                     # Norton admittances (system base)
        # state rates per unit of machine current error (machine base; |psi''| ~ 1 pu in the torque)
        self._dI_rate = (p.s * np.stack([np.zeros(nu), 1 / (2 * p.H), p.k7 / p.Tdop, p.k8 / p.Tdopp,
                                         p.k12 / p.Tqop, p.k13 / p.Tqopp])).T
        self.f0 = ps.case.freq_hz
        self.omega_b = ps.omega_b
        active = self.mp.active.T.astype(float)          # (nu, 6)
        q = np.asarray(s.q, float)
        self._q = np.where(active > 0, q[None, :], 1e-14)
        self._P0 = np.where(active > 0, np.asarray(s.p0, float)[None, :], 1e-7)
        self.inputs = list(inputs)
        self.u_exc_pos = np.array([self.inputs.index(f"exc_G{g}") if f"exc_G{g}" in self.inputs else -1
                                   for g in self.gens], int)
        # TCSCs
        tc = ps.case.tables["tcsc"]
        self.tcsc = [(int(i), int(f), int(t)) for i, f, t in tcsc]
        rows = np.array([int(np.flatnonzero(tc[:, 0] == i)[0]) for i, _f, _t in self.tcsc], int)
        self.tp = tcscm.tcsc_params(_Rows(ps.case, {"tcsc": rows}))
        net = ps.network
        y_self, y_mut = [], []
        for _i, f, t in self.tcsc:
            r = net.line_rows(f, t)[0]
            at_from = net.lf[r] == ps.bus_idx[f]
            y_self.append(net.yff[r] if at_from else net.ytt[r])
            y_mut.append(net.yft[r] if at_from else net.ytf[r])
        self.t_yself, self.t_ymut = np.array(y_self, complex), np.array(y_mut, complex)
        self.u_tcsc_pos = np.array([self.inputs.index(f"tcsc_{i}") if f"tcsc_{i}" in self.inputs else -1
                                    for i, _f, _t in self.tcsc], int)
        self.B = np.zeros(len(self.tcsc))
        self.PB = np.full(len(self.tcsc), 1e-4)
        # state
        self.t = self._t_prev = None
        self.V = np.zeros(nu, complex)        # last terminal voltages used
        self.W = np.zeros(nu, complex)        # last input phasors used
        self.Vm1 = np.zeros(nu, complex)      # and the ones before
        self.ready = np.zeros(nu, bool)       # initialised
        self.silent = np.zeros(nu)            # s since the last usable frame
        self.rejects = np.zeros(nu, int)      # consecutive innovation rejections
        self.grace = np.zeros(nu, int)        # frames left without the innovation gate (after a jump)
        self.settle = np.zeros(nu, int)       # frames left before a re-initialised unit counts as observable
        self.stats = {"frames": 0, "updates": 0, "skipped": 0, "rejected": 0, "reinit": 0, "repairs": 0}
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.commands: list[tuple[float, np.ndarray]] = []   # (application time, u) of the controller's commands
        names = [f"G{g}" for g in self.gens]
        self._items = self.ctl.state_items(names)
        self.names = ([f"G{g}.{sn}" for sn in MACHINE_STATES for g in self.gens]
                      + [it[0] for it in self._items] + [f"TCSC{i}.B" for i, _f, _t in self.tcsc])
        self._index = {n: k for k, n in enumerate(self.names)}

    # ------------------------------------------------------------------ results
    @property
    def observable(self) -> np.ndarray:
        """Units with an estimate to use: initialised, a usable frame within ``unobservable_after``,
        and not within ``settle_frames`` of a re-initialisation."""
        return self.ready & (self.silent < self.s.unobservable_after) & (self.settle == 0)

    def unobservable(self) -> list[str]:
        return [f"G{g}" for g, ok in zip(self.gens, self.observable) if not ok]

    def vector(self) -> np.ndarray:
        """Every estimated state, in ``names`` order (plant units)."""
        parts = [self.ukf.x.T.ravel()]
        c = self.ctl
        for _n, blk, r, col in self._items:
            parts.append(np.array([getattr(c, blk)[r, col]]))
        parts.append(self.B)
        return np.concatenate(parts)

    def values(self, names) -> np.ndarray:
        """The estimates of the named plant states (KeyError for a state this estimator lacks)."""
        v = self.vector()
        return v[[self._index[n] for n in names]]

    def has(self, name: str) -> bool:
        return name in self._index

    def command(self, t_apply: float, u: np.ndarray) -> None:
        """The controller's command u (its input order), in force from t_apply [s]."""
        self.commands.append((float(t_apply), np.array(u, float)))
        if len(self.commands) > 64:
            del self.commands[:-32]

    def u_at(self, t: float) -> np.ndarray:
        """The command in force just after t (zero before the first)."""
        u = np.zeros(len(self.inputs))
        for ta, uu in self.commands:
            if ta <= t + 1e-9:
                u = uu
        return u

    # ------------------------------------------------------------------ filter
    def _init_units(self, m: np.ndarray, V, Sg, freq) -> None:
        """(Re-)initialise the units of mask m from a frame (steady-state formulas)."""
        idx = np.flatnonzero(m)
        p = take(self.mp, idx)
        mi = mac.machine_init(p, V[idx], Sg[idx].real, Sg[idx].imag)
        x = mi.x.T.copy()
        w = freq[idx] / self.f0
        x[:, 1] = np.where(np.isfinite(w) & (np.abs(w - 1) < 0.05), w, 1.0)
        old = self.ukf.x[idx, 0]
        first = ~self.ready[idx]
        x[:, 0] = np.where(first, x[:, 0], x[:, 0] + 2 * np.pi * np.round((old - x[:, 0]) / (2 * np.pi)))
        S0 = np.zeros((idx.size, 6, 6))
        S0[:, range(6), range(6)] = self._P0[idx]
        self.ukf.set(x, S0, idx)
        full = np.zeros(self.nu, bool)
        full[idx] = first
        if full.any():
            vex = np.zeros(self.nu)
            pm = np.zeros(self.nu)
            vex[idx], pm[idx] = mi.vex, mi.pm
            et = np.abs(V)
            self.ctl.init(vex, et, pm, self.ukf.x[:, 1], units=full)
        self.ready[idx] = True
        self.rejects[idx] = 0
        self.silent[idx] = 0.0

    def _noise(self, V, I):
        """Lower factors (nu, 2, 2) of the output noise (isotropic): a relative TVE error eps on V and
        on S = V conj(I) gives I an error I (eps_S - eps_V)*. Voltage input: the output I carries it,
        and the input error through the model's -y_g V eps_V; current input: the output V carries
        V eps_V and, through the model's -I / y_g, I (eps_S - eps_V)* / y_g."""
        sig = self.s.noise_tve
        yg = self._yg
        if self.s.input == "voltage":
            v = 2 * np.abs(I) ** 2 + np.abs(yg * V) ** 2
        else:
            v = np.abs(V) ** 2 + 2 * np.abs(I / yg) ** 2
        var = (self.s.r_floor if self.s.input == "voltage" else self.s.r_floor_v) ** 2 + 0.5 * sig * sig * v
        Sr = np.zeros((self.nu, 2, 2))
        Sr[:, 0, 0] = Sr[:, 1, 1] = np.sqrt(var)
        return Sr

    def _input_noise(self, V, I):
        """Variance (nu, 6) the input's PMU noise adds to one prediction: the machine current's error
        dI (y_g V eps_V with a voltage input, I eps with a current input) through the torque and the
        flux equations over one interval."""
        sig = self.s.noise_tve
        if sig == 0:
            return 0.0
        dt = self.t - self._t_prev if self._t_prev is not None else 0.0
        dI = sig * (np.abs(self._yg * V) if self.s.input == "voltage" else np.sqrt(2) * np.abs(I))
        return (self.s.input_noise_gain * dt * dI[:, None] * self._dI_rate) ** 2

    def step(self, t: float, V: np.ndarray, Sg: np.ndarray, ok: np.ndarray, freq: np.ndarray,
             u: np.ndarray, tcsc_meas=None) -> None:
        """Process the units' frames of reporting instant t [s]: V terminal voltages, Sg unit outputs
        (system base), ok usable (the others are ignored), freq bus frequencies [Hz]; u the
        controller's commands in force since the previous instant (its input order); tcsc_meas:
        (Vf, Vt, Sf, ok) per TCSC (from-bus voltage, to-bus voltage, flow into the branch at f)."""
        V = np.asarray(V, complex)
        Sg = np.asarray(Sg, complex)
        ok = np.asarray(ok, bool) & np.isfinite(V) & np.isfinite(Sg) & (np.abs(V) > 0.05)
        self.stats["frames"] += 1
        u = np.asarray(u, float)
        if self.t is None:
            if not ok.any():
                return
            self.t = t
            self._init_units(ok, V, Sg, freq)
            W = V if self.s.input == "voltage" else np.conj(Sg / np.where(ok, V, 1.0))
            self.W = np.where(ok, W, self.W)
            self.V = np.where(ok, V, self.V)
            self.Vm1 = self.V.copy()
            self._record(t)
            return
        dt = t - self.t
        if dt <= 1e-12:
            return
        self._t_prev, self.t = self.t, t
        I = np.where(ok, np.conj(Sg / np.where(ok, V, 1.0)), 0.0)
        W = V if self.s.input == "voltage" else I          # the model's input phasor
        W0, W1 = self.W, np.where(ok, W, self.W)
        Vt0, Vt1 = self.V, np.where(ok, V, self.V)
        ns = max(1, int(math.ceil(dt / self.s.substep - 1e-9)))
        h = dt / ns
        # the input between frames: a linear ramp; across a step of the terminal voltage (a switching:
        # the voltage off the line through the two previous frames) the old input held to the end of
        # the interval (a frame at a switching instant already reads the grid after it, as the
        # plant's PMUs do)
        jump = (np.abs(Vt1 - 2 * Vt0 + self.Vm1) > max(self.s.jump_dv, 6 * self.s.noise_tve)) & ok
        lam = np.linspace(0.0, 1.0, ns + 1)[:, None] * ~jump[None, :]
        Ws = W0[None, :] + lam * (W1 - W0)[None, :]
        Et = np.abs(Vt0[None, :] + lam * (Vt1 - Vt0)[None, :])
        u_exc = np.where(self.u_exc_pos >= 0, u[np.maximum(self.u_exc_pos, 0)] if u.size else 0.0, 0.0)
        if self.s.exciter_voltage == "model" or (self.s.exciter_voltage == "auto" and self.s.noise_tve > 0):
            Et = None
        model = self.model
        # a jump's timing inside the interval is unknown: that step's prediction gets extra uncertainty,
        # and the innovation gate is off for the next ``jump_grace`` frames while the filter converges
        self.grace = np.where(jump, self.s.jump_grace, np.maximum(self.grace - 1, 0))
        q = (self._q * dt + self._input_noise(Vt1, I)
             + np.where(jump[:, None], np.asarray(self.s.q_jump, float)[None, :] ** 2, 0.0))
        Sq = np.zeros((self.nu, 6, 6))
        Sq[:, range(6), range(6)] = np.sqrt(q)
        lost = self.ready & (self.silent >= self.s.unobservable_after)   # before this frame
        x_keep, S_keep = self.ukf.x[lost].copy(), self.ukf.S[lost].copy()
        point = self.s.field == "point" or (self.s.field == "auto" and self.s.noise_tve == 0)
        inputs = self.ctl.driver(self.model1, model.k, Ws, Et, u_exc, h, point)
        self.ukf.predict(lambda X: model.heun(X, Ws, h, inputs), Sq)
        if lost.any():
            # an unobservable unit is not predicted on with a stale input: its estimate waits, frozen,
            # for the frame that re-initialises it
            self.ukf.set(x_keep, S_keep, np.flatnonzero(lost))
        self.Vm1, self.V, self.W = Vt0, Vt1, W1
        # measurement update
        use = ok & self.ready & ~lost
        self.silent = np.where(ok, 0.0, self.silent + dt)
        self.settle = np.maximum(self.settle - 1, 0)
        if use.any():
            Z = I if self.s.input == "voltage" else V
            Sr = self._noise(Vt1, I)
            z = np.stack([Z.real, Z.imag], axis=1)
            inn = self.ukf.innovation(lambda Y: model.measure(Y, W1), Sr, z)
            nis = inn[-1]
            good = use & ((nis < self.s.nis_reject) | (self.grace > 0))
            bad = use & ~good
            gi = np.flatnonzero(good)
            if gi.size:
                self.ukf.correct(inn, gi)
            self.stats["updates"] += int(gi.size)
            self.stats["rejected"] += int(bad.sum())
            self.rejects = np.where(good, 0, np.where(bad, self.rejects + 1, self.rejects))
            again = bad & (self.rejects >= self.s.reinit_after)
            if again.any():
                self.stats["reinit"] += int(again.sum())
                self._init_units(again, V, Sg, freq)
                self.settle[again] = self.s.settle_frames
        self.stats["skipped"] += int((~ok).sum())
        # units that were never initialised, or came back after being unobservable
        back = ok & ~use
        if back.any():
            self._init_units(back, V, Sg, freq)
            self.settle[back & lost] = self.s.settle_frames
        self.stats["repairs"] = self.ukf.repairs
        self._tcsc_step(dt, u, tcsc_meas)
        self._record(t)

    def _tcsc_step(self, dt, u, meas) -> None:
        if not self.tcsc:
            return
        p = self.tp
        uu = np.where(self.u_tcsc_pos >= 0, u[np.maximum(self.u_tcsc_pos, 0)] if u.size else 0.0, 0.0)
        a = np.exp(-dt / p.T)
        B = a * self.B + (1 - a) * p.K * uu
        B = np.minimum(np.maximum(B, p.Bmin), p.Bmax)
        P = a * a * self.PB + self.s.tcsc_q * dt
        if meas is not None:
            Vf, Vt, Sf, okm = (np.asarray(v) for v in meas)
            dV = Vf - Vt
            okm = okm.astype(bool) & np.isfinite(Sf) & (np.abs(dV) > 1e-6)
            if okm.any():
                If = np.conj(Sf / np.where(okm, Vf, 1.0))
                Bm = ((If - self.t_yself * Vf - self.t_ymut * Vt) / (1j * np.where(okm, dV, 1.0))).real
                sig = self.s.noise_tve
                R = self.s.tcsc_r_floor ** 2 + sig * sig * (np.abs(If) ** 2 + np.abs(self.t_yself * Vf) ** 2
                                                            + np.abs(self.t_ymut * Vt) ** 2) / np.abs(dV) ** 2
                nu = Bm - B
                good = okm & (nu * nu < self.s.nis_reject * (P + R))
                K = np.where(good, P / (P + R), 0.0)
                B = B + K * np.where(good, nu, 0.0)
                P = (1 - K) * P
        self.B, self.PB = B, P

    def _record(self, t: float) -> None:
        x = self.ukf.x
        self.history.append((t, x[:, 0].copy(), x[:, 1].copy()))
