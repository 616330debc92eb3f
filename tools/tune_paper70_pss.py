"""Re-derive the PSS settings of the paper70 case (plant/cases/paper70.md explains the method).

    .venv/bin/python tools/tune_paper70_pss.py            # prints the [pss] rows and the mode table

1. Linearize paper70 with every PSS removed, inputs = the 16 exciter inputs, outputs = the speeds.
2. Lead-lag per machine by the residue method: at the local mode where the machine's loop
   (exciter input -> own speed) has the largest residue R, the PSS must add the phase that turns
   R*H(lambda) to 180 deg; two equal stages (T3 = T1, T4 = T2), at most 100 deg of lead (or 60 of
   lag) in all, centred on that mode (at 2 Hz or above for the slow DC1-excited units G1-G8).
3. Gains by bounded minimisation (Powell) of sum(K^2) subject to penalties: every local mode
   zeta >= 5.5 %, the NETS-NYPS inter-area mode zeta in [3 %, 4.5 %], other inter-area modes
   zeta >= 3 %, every other oscillatory mode zeta >= 10 %, all eigenvalues in the left half plane.
   A PSS (exciter input u = H(s) * speed) closes the loop exactly in the linear model, so each cost
   evaluation is one eigenvalue problem (about 40 ms).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from plant.case import load_case  # noqa: E402
from plant.linearize import Modes, classify_modes, linearize, modal_analysis  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

AREA = {g: "NETS" if g <= 9 else "NYPS" if g <= 13 else f"A{g - 11}" for g in range(1, 17)}
TW = 10.0


def pss_ss(K, T1, T2):
    """State space of K sTw/(1+sTw) ((1+sT1)/(1+sT2))^2, PST's three-state structure."""
    p = T1 / T2
    Ap = np.array([[-1 / TW, 0, 0], [-(1 - p) * K / T2, -1 / T2, 0], [-(1 - p) * p * K / T2, (1 - p) / T2, -1 / T2]])
    Bp = np.array([1 / TW, (1 - p) * K / T2, (1 - p) * p * K / T2])
    Cp = np.array([-p * p * K, p, 1.0])
    return Ap, Bp, Cp, p * p * K


def close_loop(lm, K, T1, T2):
    A, B, C = lm.A, lm.B, lm.C
    n, m = A.shape[0], B.shape[1]
    Acl = np.zeros((n + 3 * m, n + 3 * m))
    Acl[:n, :n] = A
    for i in range(m):
        Ap, Bp, Cp, Dp = pss_ss(K[i], T1[i], T2[i])
        s = slice(n + 3 * i, n + 3 * i + 3)
        Acl[:n, :n] += np.outer(B[:, i], Dp * C[i])
        Acl[:n, s] += np.outer(B[:, i], Cp)
        Acl[s, :n] += np.outer(Bp, C[i])
        Acl[s, s] = Ap
    return Acl


def modes_of(Acl, lm, gens) -> Modes:
    lam, V = np.linalg.eig(Acl)
    W = np.linalg.inv(V)
    P = np.abs(V * W.T)
    P /= P.sum(axis=0, keepdims=True)
    names = list(lm.state_names) + [f"PSS{i}.x{j}" for i in range(lm.B.shape[1]) for j in range(3)]
    return Modes(eigenvalues=lam, right=V, participation=P, state_names=names, gen_numbers=np.asarray(gens))


def main():
    case = load_case("paper70")
    case.tables["pss"] = case.tables["pss"][:0]
    ps = PowerSystem(case)
    gens = [int(g) for g in ps.gen_numbers]
    lm = linearize(ps, inputs=[f"exc_G{g}" for g in gens], outputs=[f"omega_G{g}" for g in gens])
    md0 = modal_analysis(lm, gens)
    lam0, V0 = np.linalg.eig(lm.A)
    W0 = np.linalg.inv(V0)
    local = [m for m in classify_modes(md0, AREA) if m.kind == "local" and m.freq_hz >= 0.8]
    T1, T2 = np.zeros(16), np.zeros(16)
    for i in range(16):
        best = None
        for mo in local:
            k = np.argmin(np.abs(lam0 - md0.eigenvalues[mo.index]))
            R = (lm.C[i] @ V0[:, k]) * (W0[k] @ lm.B[:, i])
            if best is None or abs(R) > abs(best[0]):
                best = (R, mo.freq_hz)
        R, f = best
        phi = (180 - np.degrees(np.angle(R))) % 360
        if phi >= 240:
            phi -= 360
        phi = float(np.clip(phi, -60, 100))
        s = np.sin(np.radians(phi / 2))
        a = (1 + s) / (1 - s)
        w = 2 * np.pi * max(f, 2.0 if i < 8 else 0.0)
        T2[i] = 1 / (w * np.sqrt(a))
        T1[i] = a * T2[i]

    def cost(logK):
        K = np.exp(logK)
        md = modes_of(close_loop(lm, K, T1, T2), lm, gens)
        J = 1e-2 * np.sum((K / 20) ** 2)
        if md.eigenvalues.real.max() > 0:
            J += 1e3 * (1 + md.eigenvalues.real.max())
        em = set()
        for mo in classify_modes(md, AREA, fmax=3.0):
            em.add(mo.index)
            if mo.kind == "local":
                J += 1e4 * max(0, 0.055 - mo.damping) ** 2
            elif set(mo.between) == {"NETS", "NYPS"}:
                J += 1e4 * (max(0, 0.03 - mo.damping) ** 2 + max(0, mo.damping - 0.045) ** 2)
            else:
                J += 1e4 * max(0, 0.03 - mo.damping) ** 2
        z = md.damping
        osc = [k for k in range(z.size) if md.eigenvalues[k].imag > 0 and k not in em]
        J += 1e3 * sum(max(0, 0.10 - z[k]) ** 2 for k in osc)
        return J

    bounds = [(np.log(0.5), np.log(25))] * 8 + [(np.log(1.0), np.log(25))] * 8
    res = minimize(cost, np.log(np.full(16, 5.0)), method="Powell", bounds=bounds,
                   options={"maxfev": 4000, "xtol": 1e-3, "ftol": 1e-7})
    K = np.exp(res.x)
    print("[pss] rows (type, gen, K, Tw, T1, T2, T3, T4, Vmax, Vmin):")
    for i, g in enumerate(gens):
        print(f"  [1, {g:2d}, {K[i]:.2g}, {TW:g}, {T1[i]:.3f}, {T2[i]:.3f}, {T1[i]:.3f}, {T2[i]:.3f}, 0.1, -0.1],")
    md = modes_of(close_loop(lm, K, T1, T2), lm, gens)
    for mo in classify_modes(md, AREA):
        print(f"  {mo.freq_hz:6.3f} Hz  zeta {100 * mo.damping:5.2f} %  {mo.kind:10s} {'-'.join(mo.between):10s} "
              f"{' '.join(f'G{g}' for g in mo.dominant)}")


if __name__ == "__main__":
    main()
