"""A compiled Heun step (numba, optional): the hot path of :class:`plant.simulator.Simulator`.

One call does a whole step of the common case: both stages (rotor phasors, the network's chord
Newton solve from its linear prediction, machine algebraics, every state derivative through the
three gathered linear stages of :class:`plant.models.fused.FusedDynamics`), the Heun update and the
recorded sample (bus voltages, monitored line flows, P_e, Q_e, E_fd). It uses the same data as the
numpy path (the fused stages' coefficient tables, the reduced network's matrices and its chord
Jacobian) and the same formulas, so the two agree to rounding (tests/plant/test_jit.py).

Whenever the step leaves that common case the kernel gives the step back, untouched, to the numpy
path, which then does it from the start: a limited state outside its limits (anti-windup), a chord
Jacobian that is missing or stale (the low-voltage pattern changed, the TCSC moved, slow
convergence), a non-finite value, tripped machines, a network split into islands, or a corrector
stage on another network (PST mode at a switching instant). The device modules thus keep the one definition of limits, events and
errors.

Without numba, or with ``GRIDMPC_JIT=0`` in the environment, the numpy path does every step (about
three times slower). numba compiles the kernel once and caches it beside this file (20-35 s of CPU
on first use).
"""
from __future__ import annotations

import logging
import math
import os
import threading
import time

import numpy as np

log = logging.getLogger(__name__)

try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba
except ImportError:  # pragma: no cover
    numba = None

AVAILABLE = numba is not None


def enabled() -> bool:
    """True when the compiled step is available and not switched off (``GRIDMPC_JIT=0``)."""
    return AVAILABLE and os.environ.get("GRIDMPC_JIT", "1").strip() not in ("0", "false", "no", "off")


# status codes of the kernel: done, or why the step goes back to the numpy path
OK, BAIL, NO_JACOBIAN, TCSC_MOVED, LV_PATTERN, SLOW, LIMITS, NONFINITE = 0, 1, 2, 3, 4, 5, 6, 7
REASONS = {BAIL: "other", NO_JACOBIAN: "no chord Jacobian yet", TCSC_MOVED: "TCSC moved > 0.05 pu",
           LV_PATTERN: "low-voltage pattern changed", SLOW: "slow chord convergence",
           LIMITS: "a limited state outside its limits", NONFINITE: "non-finite value"}

if AVAILABLE:
    njit = numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "arcp", "nsz"})
else:  # pragma: no cover
    def njit(f):
        return f


@njit
def _mismatch(V, cp, Y22, ysh, B, tf, tt, mSI, mSP, has_P, SP, SI, Ylv, F, lv):
    """F = c + (Y22 + shunts + TCSC) V - I_nc(V) per retained node; lv = |V| <= 0.5; returns
    (any lv, max|F|)."""
    n = V.shape[0]
    for i in range(n):
        acc = cp[i] + ysh[i] * V[i]
        for j in range(n):
            acc += Y22[i, j] * V[j]
        F[i] = acc
    for k in range(B.shape[0]):
        f, t = tf[k], tt[k]
        d = 1j * B[k] * (V[f] - V[t])
        F[f] += d
        F[t] -= d
    any_lv = False
    for i in range(n):
        lv[i] = abs(V[i]) <= 0.5
        any_lv = any_lv or lv[i]
    for i in range(n):
        v = V[i]
        vm = abs(v)
        if any_lv:
            if lv[i]:
                F[i] -= -np.conj(Ylv[i]) * v
            else:
                F[i] -= -np.conj((SP[i] + SI[i] * vm) / v)
        else:
            F[i] -= v * (mSI[i] / vm)
            if has_P:
                F[i] -= mSP[i] / np.conj(v)
    err = 0.0
    for i in range(n):
        a = abs(F[i])
        if a != a:                  # NaN
            return any_lv, a
        if a > err:
            err = a
    return any_lv, err


@njit
def _apply_jinv(Jinv, d, out, sign):
    """out += sign * (J^-1 d), J^-1 real in the interleaved (Re, Im) ordering of complex d."""
    dr = d.view(np.float64)
    o = out.view(np.float64)
    m = dr.shape[0]
    for i in range(m):
        acc = 0.0
        for j in range(m):
            acc += Jinv[i, j] * dr[j]
        o[i] += sign * acc


@njit
def _solve(psi, B, ysh, inj, V0, has_anchor, ca, Va, corr, has_corr, ref, N, tol, max_iter, V, c, perr, F, lv, d):
    """The network solve of ReducedNetwork.solve (same start, same chord iterations) with the
    devices' shunt admittances ysh and injections inj at the nodes; V, c = Y21 psi - inj and perr
    (the prediction's error) are written. Returns (status, iterations, prediction made)."""
    (Y21, Y22, Y11, Y12, R1, R2, SP, SI, Ylv, mSI, mSP, has_P, tf, tt,
     Jinv, has_J, J_lv, J_lv_any, J_B, chord_rate) = N[:20]
    n = Y22.shape[0]
    ng = psi.shape[0]
    rot = math.cos(ref) - 1j * math.sin(ref)
    for i in range(n):
        acc = -inj[i]
        for g in range(ng):
            acc += Y21[i, g] * psi[g]
        c[i] = acc
    pred = has_anchor and has_J
    if pred:
        for i in range(n):
            d[i] = (c[i] - ca[i]) * rot
            V[i] = Va[i] * rot
        _apply_jinv(Jinv, d, V, -1.0)
        for i in range(n):
            perr[i] = V[i]                       # V_pred (rotated frame), kept for the error below
            if has_corr:
                V[i] += corr[i] * rot
    else:
        for i in range(n):
            V[i] = V0[i] * rot
    for i in range(n):
        d[i] = c[i] * rot                        # the rotated c, for the mismatch
    cp = d.copy()
    any_lv, err = _mismatch(V, cp, Y22, ysh, B, tf, tt, mSI, mSP, has_P, SP, SI, Ylv, F, lv)
    if not np.isfinite(err):
        return NONFINITE, 0, pred
    it = 0
    checked_b = False
    while err > tol:
        if not has_J:
            return NO_JACOBIAN, it, pred
        if not checked_b:
            for k in range(B.shape[0]):
                if abs(B[k] - J_B[k]) > 0.05:
                    return TCSC_MOVED, it, pred
            checked_b = True
        if any_lv != J_lv_any:
            return LV_PATTERN, it, pred
        if any_lv:
            for i in range(n):
                if lv[i] != J_lv[i]:
                    return LV_PATTERN, it, pred
        _apply_jinv(Jinv, F, V, -1.0)
        it += 1
        any_lv, new_err = _mismatch(V, cp, Y22, ysh, B, tf, tt, mSI, mSP, has_P, SP, SI, Ylv, F, lv)
        if not np.isfinite(new_err):
            return NONFINITE, it, pred
        if new_err > chord_rate * err:
            return SLOW, it, pred
        err = new_err
        if it >= max_iter:
            return BAIL, it, pred
    rc = np.conj(rot)
    for i in range(n):
        V[i] = V[i] * rc
        if pred:
            perr[i] = V[i] - perr[i] * rc
    return OK, it, pred


@njit
def _within(x, lim_i, lim_lo, lim_hi):
    for k in range(lim_i.shape[0]):
        v = x[lim_i[k]]
        if v > lim_hi[k] or v < lim_lo[k]:
            return False
    return True


@njit
def _gather(C, I, W, r):
    acc = 0.0
    for j in range(C.shape[1]):
        acc += C[r, j] * W[I[r, j]]
    return acc


@njit
def _rotor(x, k_dq, psid, psiq, e, psi):
    """psi''d, psi''q, e^{j delta}, psi (machine.rotor_phasors) into the arrays; returns the mean
    rotor angle [rad] (the network solve's rotated frame)."""
    ng = psi.shape[0]
    ref = 0.0
    for g in range(ng):
        d_ = x[g]
        ref += d_
        psid[g] = k_dq[0, g] * x[2 * ng + g] + k_dq[1, g] * x[3 * ng + g]
        psiq[g] = k_dq[2, g] * x[4 * ng + g] + k_dq[3, g] * x[5 * ng + g]
        e[g] = math.cos(d_) + 1j * math.sin(d_)
        psi[g] = e[g] * (psid[g] + 1j * psiq[g])
    return ref * (1.0 / ng)


@njit
def _device_shunts(x, D, N, ysh, inj):
    """The network devices' admittances ysh and injections inj at the retained nodes (as
    PowerSystem._shunts): SVC susceptances, modulated conductances, each motor's 1/z and v'/z."""
    svc_xB, lm_x, mo_x0, mo_y = D[0], D[11], D[17], D[18]
    svc_Bmin, svc_Bmax, lm_Gmin, lm_Gmax = D[9], D[10], D[15], D[16]
    svc_node, lm_node, mo_node = N[20], N[21], N[22]
    for i in range(ysh.shape[0]):
        ysh[i] = 0j
        inj[i] = 0j
    for k in range(svc_xB.shape[0]):
        ysh[svc_node[k]] += 1j * min(max(x[svc_xB[k]], svc_Bmin[k]), svc_Bmax[k])
    for k in range(lm_x.shape[0]):
        ysh[lm_node[k]] += min(max(x[lm_x[k]], lm_Gmin[k]), lm_Gmax[k])
    nm = mo_y.shape[0]
    for k in range(nm):
        j = mo_node[k]
        ysh[j] += mo_y[k]
        inj[j] += mo_y[k] * (x[mo_x0 + k] + 1j * x[mo_x0 + nm + k])


@njit
def _signed_power(b, e):
    """b**e as the motor load torque takes it (plant.models.induction._power)."""
    r = abs(b) ** e
    k = round(e)
    if b < 0 and e == k and abs(k) % 2 == 1:
        return -r
    return r


@njit
def _device_rhs(x, u, V, D, N, dx):
    """The network devices' derivatives (svc_step, lmod_step, motor_step inside their limits)."""
    (svc_xB, svc_xC, svc_u, svc_hasll, svc_ll, svc_Tb, svc_K, svc_T, svc_vref, _bmin, _bmax,
     lm_x, lm_u, lm_K, lm_T, _gmin, _gmax, mo_x0, mo_y, mo_z, mo_dX, mo_iT0, mo_H, mo_f1, mo_f2, mo_i1,
     mo_i2, omega_b) = D[:28]
    svc_node, mo_node = N[20], N[22]
    for k in range(svc_xB.shape[0]):
        err = svc_vref[k] + u[svc_u[k]] - abs(V[svc_node[k]])
        bc = 0.0
        if svc_hasll[k]:
            bc = x[svc_xC[k]]
            dx[svc_xC[k]] = (-bc + (1.0 - svc_ll[k]) * err) / svc_Tb[k]
        else:
            dx[svc_xC[k]] = 0.0
        dx[svc_xB[k]] = (-x[svc_xB[k]] + svc_K[k] * (err * svc_ll[k] + bc)) / svc_T[k]
    for k in range(lm_x.shape[0]):
        dx[lm_x[k]] = (-x[lm_x[k]] + lm_K[k] * u[lm_u[k]]) / lm_T[k]
    nm = mo_y.shape[0]
    for k in range(nm):
        a, b, c = mo_x0 + k, mo_x0 + nm + k, mo_x0 + 2 * nm + k
        vdp, vqp, s = x[a], x[b], x[c]
        i = (V[mo_node[k]] - (vdp + 1j * vqp)) / mo_z[k]
        ws = s * omega_b
        dx[a] = -(i.imag * mo_dX[k] + vdp) * mo_iT0[k] + vqp * ws
        dx[b] = (i.real * mo_dX[k] - vqp) * mo_iT0[k] - vdp * ws
        tl = mo_f1[k] * _signed_power(s, mo_i1[k]) + mo_f2[k] * _signed_power(1.0 - s, mo_i2[k])
        dx[c] = (tl - (vdp * i.real + vqp * i.imag)) / (2.0 * mo_H[k])


@njit
def _rectifier_regulation(IN):
    """F_EX(I_N) of the ST3 rectifier (exciter_st3.rectifier_regulation)."""
    if IN < 0.433:
        return 1.0 - 0.5771 * IN
    if IN < 0.75:
        return math.sqrt(max(0.75 - IN * IN, 0.0))
    return max(1.732 * (1.0 - IN), 0.0)


@njit
def _st3(x, u, W, vt, S, o_y1, o_id, o_sat, o_st3, dx):
    """The ST3 exciters (st3_step inside their V_R limits): derivatives into dx, field voltages into
    W[o_st3 + k]; vt: the machines' terminal voltages (rotor frame, machine base)."""
    (gen, x0, u_i, pss_i, has_TR, has_TB, TR, TB, pot, KJ, KA, TA, VImax, VImin, KP, KI, XL, KC, Efd_max,
     KG, VGmax, vref, k6, k7, ng) = S
    n = gen.shape[0]
    for k in range(n):
        g = gen[k]
        a, b, c = x0 + k, x0 + n + k, x0 + 2 * n + k
        et = abs(vt[g])
        if has_TR[k]:
            vtr = x[a]
            dx[a] = (et - x[a]) / TR[k]
        else:
            vtr = et
            dx[a] = 0.0
        ps_ = W[o_y1 + pss_i[k]] if pss_i[k] >= 0 else 0.0
        vi = min(max(vref[k] + u[u_i[k]] + ps_ - vtr, VImin[k]), VImax[k])
        kv = KJ[k] * vi
        if has_TB[k]:
            dx[b] = (kv - x[b]) / TB[k]
            va = pot[k] * kv + (1.0 - pot[k]) * x[b]
        else:
            dx[b] = 0.0
            va = kv
        idg = W[o_id + g]
        iqg = W[o_id + ng + g]
        It = iqg - 1j * idg
        VE = abs(KP[k] * vt[g] + 1j * (KI[k] + KP[k] * XL[k]) * It)
        ifd = W[o_sat + g] + k6[g] * (x[2 * ng + g] - x[3 * ng + g]) + k7[g] * idg   # machine.field_current
        IN = KC[k] * ifd / max(VE, 1e-6) if VE > 1e-6 else 2.0
        efd = min(x[c] * VE * _rectifier_regulation(IN), Efd_max[k])
        dx[c] = (KA[k] * (va - min(VGmax[k], KG[k] * efd)) - x[c]) / TA[k]
        W[o_st3 + k] = efd


@njit
def _machines_and_tcsc(x, k_dq, tcsc_x, psi):
    """What a network solve needs from the state: the rotor phasors (psi written; psi''d, psi''q,
    e^{j delta} returned), the mean rotor angle and the TCSC susceptances."""
    ng = psi.shape[0]
    psid = np.empty(ng)
    psiq = np.empty(ng)
    e = np.empty(ng, np.complex128)
    ref = _rotor(x, k_dq, psid, psiq, e, psi)
    B = np.empty(tcsc_x.shape[0])
    for k in range(tcsc_x.shape[0]):
        B[k] = x[tcsc_x[k]]
    return psid, psiq, e, ref, B


@njit
def solve_now(x, M, Fz, N, Fl, D, V0, has_anchor, ca, Va, tol, max_iter, psi, V, c, info):
    """The network solution at state x alone (Simulator.evaluate_now without the derivatives): psi
    and V written, info = [status, iterations]."""
    lim_i, lim_lo, lim_hi = Fl[0], Fl[1], Fl[2]
    info[0] = LIMITS
    if not _within(x, lim_i, lim_lo, lim_hi):
        return
    n = V.shape[0]
    psid, psiq, e, ref, B = _machines_and_tcsc(x, M[0], Fz[17], psi)
    z = np.zeros(n, np.complex128)
    ysh = np.empty(n, np.complex128)
    inj = np.empty(n, np.complex128)
    _device_shunts(x, D, N, ysh, inj)
    st, it, pred = _solve(psi, B, ysh, inj, V0, has_anchor, ca, Va, z, False, ref, N, tol, max_iter, V, c,
                          np.empty(n, np.complex128), np.empty(n, np.complex128), np.empty(n, np.bool_),
                          np.empty(n, np.complex128))
    info[0] = st
    info[1] = it


@njit
def _stage(x, u, pf, pf_given, M, Fz, N, D, S, has_anchor, ca, Va, V0, corr, has_corr, tol, max_iter,
           dx, V, c, perr, psi, W, vex, pe, qe, work_F, work_lv, work_d, ysh, inj, vt_g):
    """One evaluation: dx, the solution V (and c, perr), psi, the stage's W signal buffer (y1 inside),
    vex, P_e, Q_e. Returns (status, iterations, prediction made)."""
    k_dq, s, mra, xqpp, xdpp, sat, sat_on, sat_any = M
    (C1, I1, lo1, hi1, C2, I2, lo_f, hi_f, C3, I3, Ivex, vex0, sat_x, sat_row, sat_A, sat_B, sat_iTE,
     tcsc_x, dims) = Fz
    nx, ng, nu, npss, n_y1, nz, nf, z0, o_pf, has_pf_slice, n_sig, dc_sat = (
        dims[0], dims[1], dims[2], dims[3], dims[4], dims[5], dims[6], dims[7], dims[8], dims[9],
        dims[10], dims[11])
    Y11, Y12 = N[2], N[3]
    n = V.shape[0]
    psid, psiq, e, ref, B = _machines_and_tcsc(x, k_dq, tcsc_x, psi)
    _device_shunts(x, D, N, ysh, inj)
    st, it, pred = _solve(psi, B, ysh, inj, V0, has_anchor, ca, Va, corr, has_corr, ref, N, tol, max_iter,
                          V, c, perr, work_F, work_lv, work_d)
    if st != OK:
        return st, it, pred
    # machine algebraics into the signal buffer W: [x, omega, eterm, u, pf, 1, 0 | y1 | fields | Te, id, iq, esat]
    o_f = n_sig + n_y1
    o_te = o_f + nf
    for g in range(ng):
        acc = 0j
        for k in range(ng):
            acc += Y11[g, k] * psi[k]
        for j in range(n):
            acc += Y12[g, j] * V[j]
        im_ = acc * np.conj(e[g])
        idg = -im_.imag * s[g]
        iqg = im_.real * s[g]
        ed = mra[g] * idg - (psiq[g] - xqpp[g] * iqg)
        eq = mra[g] * iqg + (psid[g] - xdpp[g] * idg)
        vt = eq - 1j * ed
        vt_g[g] = vt
        Sg = vt * np.conj(im_)
        pe[g] = Sg.real
        qe[g] = Sg.imag
        W[nx + g] = x[ng + g]
        W[nx + ng + g] = abs(vt)
        W[o_te + g] = psid[g] * iqg - psiq[g] * idg
        W[o_te + ng + g] = idg
        W[o_te + 2 * ng + g] = iqg
        eqp = x[2 * ng + g]
        if sat_any and sat_on[g]:
            W[o_te + 3 * ng + g] = (sat[0, g] * eqp + sat[1, g]) * eqp + sat[2, g]
        else:
            W[o_te + 3 * ng + g] = eqp
    dc2_x, dc2_gen, dc2_lo, dc2_hi = D[28], D[29], D[30], D[31]
    for k in range(dc2_x.shape[0]):       # a DC2's V_R limits scale with its terminal voltage
        et = W[nx + ng + dc2_gen[k]]
        v = x[dc2_x[k]]
        if v > dc2_hi[k] * et or v < dc2_lo[k] * et:
            return LIMITS, it, pred
    W[:nx] = x
    o_u = nx + 2 * ng
    W[o_u:o_u + nu] = u
    for i in range(npss):
        W[o_pf + i] = pf[i] if pf_given else 0.0
    W[o_pf + npss] = 1.0
    W[o_pf + npss + 1] = 0.0
    for g in range(ng):                     # P_e, machine base (a power-input PSS's input)
        W[o_pf + npss + 2 + g] = pe[g] * s[g]
    # stage 1: PSS outputs and governor orders, limited
    for r in range(n_y1):
        v = _gather(C1, I1, W, r)
        W[n_sig + r] = min(max(v, lo1[r]), hi1[r])
    if not pf_given and has_pf_slice:
        for i in range(npss):
            W[o_pf + i] = W[n_sig + i]
    # stage 2: control derivatives, algebraic fields
    for r in range(nz):
        dx[z0 + r] = _gather(C2, I2, W, r)
    if dc_sat:
        for k in range(sat_x.shape[0]):
            efd = x[sat_x[k]]
            se = sat_A[k] * math.exp(sat_B[k] * abs(efd)) * (1.0 if efd > 0 else (-1.0 if efd < 0 else 0.0))
            dx[z0 + sat_row[k]] -= sat_iTE[k] * se * efd
    for r in range(nf):
        v = _gather(C2, I2, W, nz + r)
        W[o_f + r] = min(max(v, lo_f[r]), hi_f[r])
    vr_row, lo_v, hi_v, vr_iTE = D[32], D[33], D[34], D[35]
    for r in range(vr_row.shape[0]):      # DC exciters without TA: the algebraic V_R into E_fd'
        v = min(max(_gather(C2, I2, W, nz + nf + r), lo_v[r]), hi_v[r])
        dx[z0 + vr_row[r]] += vr_iTE[r] * v
    _device_rhs(x, u, V, D, N, dx)
    o_st3 = o_te + 4 * ng
    _st3(x, u, W, vt_g, S, n_sig, o_te + ng, o_te + 3 * ng, o_st3, dx)
    # stage 3: the machines
    for r in range(6 * ng):
        dx[r] = _gather(C3, I3, W, r)
    for g in range(ng):
        k = Ivex[g]
        if k < nx:
            vex[g] = x[k]
        elif k < nx + nf:
            vex[g] = W[o_f + k - nx]
        elif k < nx + nf + ng:
            vex[g] = vex0[k - nx - nf]
        else:
            vex[g] = W[o_st3 + k - nx - nf - ng]
    return OK, it, pred


@njit
def heun_step(x0, u, h, compat, pss_prev, has_anchor, ca, Va, V0, corr0, has0, corr1, has1,
              M, Fz, N, Fl, D, S, R, row, tol, max_iter, out_x, out_V, out_c, out_pss, perr0, perr1, info):
    """One Heun step of length h from x0 with inputs u. On success writes the new state, the
    corrector's network solution (V, c), its PSS outputs, both prediction errors and the sample of
    the step start into the recorder rows R[...][row] (when row >= 0); info = [status, iterations,
    prediction made in stage 1, in stage 2]."""
    lim_i, lim_lo, lim_hi = Fl[0], Fl[1], Fl[2]
    nx = x0.shape[0]
    n = V0.shape[0]
    ng = M[1].shape[0]
    dims = Fz[18]
    npss, n_sig = dims[3], dims[10]
    info[0] = LIMITS
    if not _within(x0, lim_i, lim_lo, lim_hi):
        return
    W = np.empty(dims[12])
    f0 = np.empty(nx)
    V1 = np.empty(n, np.complex128)
    c1 = np.empty(n, np.complex128)
    psi = np.empty(ng, np.complex128)
    vex = np.empty(ng)
    pe = np.empty(ng)
    qe = np.empty(ng)
    wF = np.empty(n, np.complex128)
    wlv = np.empty(n, np.bool_)
    wd = np.empty(n, np.complex128)
    ysh = np.empty(n, np.complex128)
    inj = np.empty(n, np.complex128)
    vt_g = np.empty(ng, np.complex128)
    zero = np.zeros(npss)
    st, it0, p0 = _stage(x0, u, pss_prev, compat, M, Fz, N, D, S, has_anchor, ca, Va, V0, corr0, has0, tol,
                         max_iter, f0, V1, c1, perr0, psi, W, vex, pe, qe, wF, wlv, wd, ysh, inj, vt_g)
    if st != OK:
        info[0] = st
        return
    x1 = x0 + h * f0
    if not _within(x1, lim_i, lim_lo, lim_hi):
        return
    if row >= 0:
        rx, rpsi, rvn, rpe, rqe, rvex, rlines = R
        P1, P2, y_self, y_mut, ok, mon_sum, has_sum = Fl[3], Fl[4], Fl[5], Fl[6], Fl[7], Fl[8], Fl[9]
        rx[row, :] = x0
        rpsi[row, :] = psi
        rvn[row, :n] = V1
        rpe[row, :] = pe
        rqe[row, :] = qe
        rvex[row, :] = vex
        nl = y_self.shape[0]
        Vmo = np.empty(2 * nl, np.complex128)       # voltages at the lines' measuring, then far nodes
        for b in range(2 * nl):
            acc = 0j
            for g in range(ng):
                acc += P1[b, g] * psi[g]
            for j in range(n):
                acc += P2[b, j] * V1[j]
            Vmo[b] = acc
        Sl = np.empty(nl, np.complex128)
        for k in range(nl):
            vm = Vmo[k]
            Sl[k] = vm * np.conj(y_self[k] * vm + y_mut[k] * Vmo[nl + k]) * ok[k]
        if has_sum:
            for q in range(mon_sum.shape[0]):
                acc = 0j
                for k in range(nl):
                    acc += mon_sum[q, k] * Sl[k]
                rlines[row, q] = acc
        else:
            rlines[row, :nl] = Sl
    f1 = np.empty(nx)
    anchored = nx >= 0           # True, typed as a runtime bool (a literal would compile _stage twice)
    st, it1, p1 = _stage(x1, u, zero, compat, M, Fz, N, D, S, anchored, c1, V1, V1, corr1, has1, tol, max_iter,
                         f1, out_V, out_c, perr1, psi, W, vex, pe, qe, wF, wlv, wd, ysh, inj, vt_g)
    if st != OK:
        info[0] = st
        return
    total = 0.0
    for i in range(nx):
        v = x0[i] + (0.5 * h) * (f0[i] + f1[i])
        out_x[i] = v
        total += v
    if not np.isfinite(total):
        info[0] = NONFINITE
        return
    for i in range(npss):
        out_pss[i] = W[n_sig + i]
    info[0] = OK
    info[1] = it0 + it1
    info[2] = 1 if p0 else 0
    info[3] = 1 if p1 else 0


class StepKernel:
    """The compiled step for one Simulator: its constant data packed once, a network's on first use
    (and again when the network's chord Jacobian changes). :meth:`step` returns False when the
    numpy path must do the step."""

    def __init__(self, sim):
        ps = sim.ps
        fd = ps._fused
        self.sim = sim
        m = ps.mac
        a = np.ascontiguousarray
        self.M = (a(m.k_dq, float), a(m.s, float), a(m.mra, float), a(m.xqpp, float), a(m.xdpp, float),
                  a(m.sat, float), a(ps.sat_on, bool), bool(m.sat_any))
        nx, ng, nu = ps.n_states, m.n, ps.n_inputs
        npss = ps.pss.n
        n_sig = fd.n_sig
        pf0 = nx + 2 * ng + nu
        n_w = n_sig + fd.n_y1 + fd.n_f + 4 * ng + ps.st3.n
        dims = np.array([nx, ng, nu, npss, fd.n_y1, fd.n_z, fd.n_f, fd.z.start, pf0,
                         int(fd.pf_slice is not None), n_sig, int(fd.sat), n_w], np.int64)
        ints = lambda v: a(v, np.int64)   # noqa: E731
        tcsc_x = np.arange(ps.slices["tcsc"].start, ps.slices["tcsc"].stop, dtype=np.int64)
        self.Fz = (a(fd.C1, float), ints(fd.I1), a(fd.lo1, float), a(fd.hi1, float), a(fd.C2, float), ints(fd.I2),
                   a(fd.lo_f, float), a(fd.hi_f, float), a(fd.C3, float), ints(fd.I3), ints(fd.Ivex),
                   a(fd.vex0, float), ints(fd.sat_x), ints(fd.sat_row), a(np.broadcast_to(fd.sat_A, fd.sat_x.shape), float),
                   a(np.broadcast_to(fd.sat_B, fd.sat_x.shape), float),
                   a(np.broadcast_to(fd.sat_iTE, fd.sat_x.shape), float), tcsc_x, dims)
        self.lims = (ints(fd.lim_i), a(fd.lim_lo, float), a(fd.lim_hi, float))
        self.D = self._devices(ps)
        self.S = self._st3(ps)
        self._nets: dict[int, tuple] = {}
        self._R = None
        self._R_cap = -1
        self._npss = npss
        self._empty_c = np.zeros(0, complex)
        self._zc = np.zeros(0, complex)
        self._info = np.zeros(4, np.int64)
        self.steps = 0          # steps done here
        self.handed_back = 0    # steps given back to the numpy path
        self.reasons: dict[str, int] = {}   # why, how many times
        self._warm_up()

    def _warm_up(self):
        """Compile (or load from the cache) now, not in the middle of a run: a dry step that writes
        nothing the simulator keeps."""
        sim = self.sim
        t0 = time.perf_counter()
        packed = self._net(sim.net, sim._flow_plan(sim.net), sim._mon_sum)
        if packed is None:
            raise RuntimeError("a network device is on a de-energised bus at the start")
        N, Fl = packed
        saved = sim.rec
        sim.rec = None
        try:
            R, _ = self._recorder_rows(sim.net)
        finally:
            sim.rec = saved
        n = sim.net.n
        z = np.zeros(n, complex)
        # a first use on a machine compiles (33 s of CPU measured with every device in the kernel, 2026-12-17):
        # say so if it takes long (loading the cache is ~0.3 s)
        notice = threading.Timer(2.0, log.warning, ("compiling the plant's step kernel (numba; once per "
                                                    "machine, 20-35 s of CPU; cached for later runs)",))
        notice.daemon = True
        notice.start()
        try:
            heun_step(sim.x.copy(), sim.u.copy(), 0.0, sim.pst_stages, sim.pss_prev.copy(), False, self._empty_c,
                      self._empty_c, sim.Vn.copy(), z, False, z, False, self.M, self.Fz, N, Fl, self.D, self.S, R, -1, sim.tol, 40,
                      np.empty_like(sim.x), np.empty(n, complex), np.empty(n, complex), np.empty(self._npss),
                      np.empty(n, complex), np.empty(n, complex), np.zeros(4, np.int64))
            solve_now(sim.x.copy(), self.M, self.Fz, N, Fl, self.D, sim.Vn.copy(), False, self._empty_c, self._empty_c,
                      sim.tol, 40, np.empty(sim.ps.mac.n, complex), np.empty(n, complex), np.empty(n, complex),
                      np.zeros(4, np.int64))
        finally:
            notice.cancel()
        dt = time.perf_counter() - t0
        if dt > 1.0:
            log.info("compiled the plant's step kernel in %.1f s (cached for later runs)", dt)

    @staticmethod
    def _devices(ps) -> tuple:
        """The network devices' data (SVCs, load modulation, motors): state and input positions and
        parameters, as their modules take them; then the DC2 exciters' V_R limits (times V_t) and the
        algebraic V_R of DC exciters without TA (E_fd row, limits, 1/TE)."""
        a = np.ascontiguousarray
        f = lambda v: a(v, float)        # noqa: E731
        i64 = lambda v: a(v, np.int64)   # noqa: E731
        sv, lm, mo = ps.svc, ps.lmod, ps.mot
        o_s, o_l = ps.slices["svc"].start, ps.slices["lmod"].start
        svc = (i64(o_s + np.arange(sv.n)), i64(o_s + sv.n + np.arange(sv.n)), i64(ps._u_svc.start + np.arange(sv.n)),
               a(sv.has_ll, np.bool_), f(sv.ll), f(sv.Tb), f(sv.K), f(sv.T), f(ps.vref_svc), f(sv.Bmin), f(sv.Bmax))
        lmod = (i64(o_l + np.arange(lm.n)), i64(ps._u_lmod.start + np.arange(lm.n)), f(lm.K), f(lm.T), f(lm.Gmin),
                f(lm.Gmax))
        mot = (int(ps.slices["mot"].start), a(1.0 / mo.z_sys, complex), a(mo.rs + 1j * mo.Xsp, complex), f(mo.dX),
               f(mo.iT0), f(mo.H), f(ps.mot_f1), f(ps.mot_f2), f(mo.i1), f(mo.i2), float(mo.omega_b))
        fd = ps._fused
        dc2 = (i64(fd.dc2_x), i64(fd.dc2_gen), f(fd.dc2_lo), f(fd.dc2_hi))
        vr = (i64(fd.vr_row), f(fd.lo_v), f(fd.hi_v), f(fd.vr_iTE))
        return svc + lmod + mot + dc2 + vr

    @staticmethod
    def _st3(ps) -> tuple:
        """The ST3 exciters' data, as exciter_st3.st3_step takes it (and the machines' field-current
        coefficients)."""
        a = np.ascontiguousarray
        f = lambda v: a(v, float)        # noqa: E731
        e, m = ps.st3, ps.mac
        pss = np.where(ps._st3_pss < ps.pss.n, ps._st3_pss, -1)
        return (a(e.gen, np.int64), int(ps.slices["st3"].start), a(ps._st3_u, np.int64), a(pss, np.int64),
                a(e.has_TR, np.bool_), a(e.has_TB, np.bool_), f(e.TR), f(e.TB), f(e.pot), f(e.KJ), f(e.KA), f(e.TA),
                f(e.VImax), f(e.VImin), a(e.KP, complex), f(e.KI), f(e.XL), f(e.KC), f(e.Efd_max), f(e.KG),
                f(e.VGmax), f(ps.vref_st3), f(m.k6), f(m.k7), int(m.n))

    @staticmethod
    def usable(sim) -> bool:
        ps = sim.ps
        return enabled() and ps._fused is not None and ps.slices["mac"].start == 0

    def _net(self, net, plan, mon_sum):
        """Packed network data, rebuilt when the chord Jacobian was replaced (None: a network device
        is on a de-energised bus, the numpy path does such steps)."""
        entry = self._nets.get(id(net))
        if entry is not None and entry[0] is net and entry[1] is net._Jinv:
            return entry[2]
        a = np.ascontiguousarray
        n = net.n
        has_J = net._Jinv is not None
        Jinv = a(net._Jinv, float) if has_J else np.zeros((2 * n, 2 * n))
        J_lv = a(net._J_lv, bool) if net._J_lv is not None else np.zeros(n, bool)
        J_B = a(net._J_B, float) if net._J_B is not None else np.zeros(net.tcsc_f.size)
        cplx = lambda v: a(v, complex)   # noqa: E731
        ps = self.sim.ps
        nodes = [net.nodes_of(d.bus) for d in (ps.svc, ps.lmod, ps.mot)]
        if any(np.any(k < 0) for k in nodes):   # a device on a de-energised bus: the numpy path
            self._nets[id(net)] = (net, net._Jinv, None)
            return None
        N = (cplx(net.Y21), cplx(net.Y22), cplx(net.Y11), cplx(net.Y12), cplx(net.R1), cplx(net.R2),
             cplx(net.SP), cplx(net.SI), cplx(net.Ylv), cplx(net._mSI), cplx(net._mSP), bool(net._has_P),
             a(net.tcsc_f, np.int64), a(net.tcsc_t, np.int64), Jinv, has_J, J_lv, bool(net._J_lv_any), J_B,
             float(net.chord_rate)) + tuple(a(k, np.int64) for k in nodes)
        P1, P2, y_self, y_mut, ok = plan
        Fl = self.lims + (cplx(P1), cplx(P2), cplx(y_self), cplx(y_mut), a(ok, float),
                          a(mon_sum, float) if mon_sum is not None else np.zeros((0, 0)), mon_sum is not None)
        packed = (N, Fl)
        self._nets[id(net)] = (net, net._Jinv, packed)
        return packed

    def _recorder_rows(self, net):
        """The recorder's arrays (the kernel writes row ``rec.n``), or a scratch row without one."""
        sim = self.sim
        rec = sim.rec
        if rec is None:
            if self._R is None:
                ps = sim.ps
                ng, nl = ps.mac.n, len(sim.monitor_names)
                self._R = (np.zeros((1, ps.n_states)), np.zeros((1, ng), complex),
                           np.zeros((1, ps.network.retained.size), complex), np.zeros((1, ng)), np.zeros((1, ng)),
                           np.zeros((1, ng)), np.zeros((1, nl), complex))
            return self._R, -1
        if rec.n == rec.cap:
            rec._grow()
        if rec.cap != self._R_cap:
            self._R = (rec._x, rec._psi, rec._vn, rec._pe, rec._qe, rec._vex, rec._lines)
            self._R_cap = rec.cap
        rec.note_network(net)
        return self._R, rec.n

    def step(self, h: float) -> bool:
        """Try the step of length h on the simulator's current network; True when it was done."""
        sim = self.sim
        net = sim.net
        if sim.frozen is not None or net.ref_w is not None:   # tripped units, several islands
            return False
        packed = self._net(net, sim._flow_plan(net), sim._mon_sum)
        if packed is None:
            return False
        N, Fl = packed
        R, row = self._recorder_rows(net)
        n = net.n
        anc = sim._anchor
        has_anchor = anc is not None and anc.Vn.shape[0] == n
        ca, Va = (anc.c_net, anc.Vn) if has_anchor else (self._empty_c, self._empty_c)
        pe_ = net._pred_err
        c0, c1 = pe_.get(0), pe_.get(1)
        if self._zc.shape[0] != n:
            self._zc = np.zeros(n, complex)
        zc = self._zc
        out_x = np.empty_like(sim.x)
        out_V = np.empty(n, complex)
        out_c = np.empty(n, complex)
        out_pss = np.empty(self._npss)
        perr0 = np.empty(n, complex)
        perr1 = np.empty(n, complex)
        info = self._info
        heun_step(sim.x, sim.u, h, sim.pst_stages, sim.pss_prev, has_anchor, ca, Va, sim.Vn,
                  zc if c0 is None else c0, c0 is not None, zc if c1 is None else c1, c1 is not None,
                  self.M, self.Fz, N, Fl, self.D, self.S, R, row, sim.tol, 40, out_x, out_V, out_c, out_pss,
                  perr0, perr1, info)
        if info[0] != OK:
            self.handed_back += 1
            why = REASONS.get(int(info[0]), "other")
            self.reasons[why] = self.reasons.get(why, 0) + 1
            return False
        if row >= 0:
            rec = sim.rec
            rec._t[row] = sim.t
            rec._u[row] = sim.u
            rec.n += 1
        # the network solver's state, as ReducedNetwork.solve leaves it
        st = net.stats
        st["solves"] += 2
        st["iterations"] += int(info[1])
        net.last_c = out_c
        if info[2]:
            pe_[0] = perr0
        elif c0 is not None:
            del pe_[0]
        if info[3]:
            pe_[1] = perr1
        elif c1 is not None:
            del pe_[1]
        sim.x = out_x
        sim.pss_prev = out_pss
        sim.Vn = out_V
        sim._anchor = Solution(out_c, out_V)
        self.steps += 1
        return True


_broken: list[str] = []     # why the compiled step failed to build in this process (then not tried again)


def make_kernel(sim) -> "StepKernel | None":
    """The compiled step for ``sim``, or None (with one warning per process) if numba fails to
    compile or load it: the numpy path then does every step."""
    if _broken:
        return None
    try:
        return StepKernel(sim)
    except Exception as exc:  # noqa: BLE001 - a broken numba/LLVM install must not stop a simulation
        _broken.append(f"{type(exc).__name__}: {exc}")
        log.warning("the compiled plant step is unavailable (%s); using the numpy path", _broken[0][:300])
        return None


def solution_now(kernel: "StepKernel"):
    """(psi, V_n) at the simulator's current state through :func:`solve_now`, or None when the
    numpy path must do it (see :meth:`plant.simulator.Simulator.network_solution`)."""
    sim = kernel.sim
    net = sim.net
    if sim.frozen is not None or net.ref_w is not None:
        return None
    packed = kernel._net(net, sim._flow_plan(net), sim._mon_sum)
    if packed is None:
        return None
    N, Fl = packed
    n = net.n
    anc = sim._anchor
    has_anchor = anc is not None and anc.Vn.shape[0] == n
    ca, Va = (anc.c_net, anc.Vn) if has_anchor else (kernel._empty_c, kernel._empty_c)
    psi = np.empty(sim.ps.mac.n, complex)
    V = np.empty(n, complex)
    c = np.empty(n, complex)
    info = kernel._info
    solve_now(sim.x, kernel.M, kernel.Fz, N, Fl, kernel.D, sim.Vn, has_anchor, ca, Va, sim.tol, 40, psi, V, c, info)
    if info[0] != OK:
        return None
    net.stats["solves"] += 1
    net.stats["iterations"] += int(info[1])
    net.last_c = c
    return psi, V


class Solution:
    """A network solution (Y21 psi, V_n): what the next solve's linear prediction starts from."""

    __slots__ = ("c_net", "Vn")

    def __init__(self, c_net, Vn):
        self.c_net = c_net
        self.Vn = Vn
