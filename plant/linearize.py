"""Small-signal model: continuous-time (A, B, C, D) about an operating point, and modal analysis.

The model is  dx/dt = f(x, u, y),  0 = g(x, y): the network equations g are solved for the algebraic
variables y at every evaluation, so the Jacobians below are those of the reduced system
(A = f_x - f_y g_y^-1 g_x). They are computed by central finite differences of the full nonlinear
model (PST's svm_mgen does the same with one-sided differences), with the network solved to 1e-13.
Inactive states (absent blocks, frozen fluxes of simple machine models) are dropped.

Outputs are named: ``omega_G3`` [pu], ``delta_G3`` [rad], ``Pe_G3``/``Qe_G3`` [pu, system base],
``Vt_G3`` [pu], ``Efd_G3`` [pu], ``V_12``/``theta_12`` (bus 12 magnitude [pu] / angle [rad]),
``P_1_2``/``Q_1_2`` (line 1-2 at bus 1 toward bus 2 [pu]), ``B_TCSC1`` [pu].
"""
from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np

from .errors import CaseError, SettingsError
from .network import Topology
from .system import Evaluation, PowerSystem


@dataclass
class LinearModel:
    """dx/dt = A dx + B du, dy = C dx + D du (deviations from x0, u0, y0)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: list[str]
    input_names: list[str]
    output_names: list[str]
    x0: np.ndarray
    u0: np.ndarray
    y0: np.ndarray
    state_index: np.ndarray = field(default=None)  # position of each kept state in the full vector

    def __post_init__(self):
        n = self.A.shape[0]
        for name, M, shape in (("A", self.A, (n, n)), ("B", self.B, (n, len(self.input_names))),
                               ("C", self.C, (len(self.output_names), n)),
                               ("D", self.D, (len(self.output_names), len(self.input_names)))):
            if M.shape != shape:
                raise ValueError(f"{name} has shape {M.shape}, expected {shape}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def simulate_step(self, u_step: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Output deviations for a step du = u_step applied at t = 0 (exact, via the matrix exponential)."""
        from scipy.linalg import expm

        n, m = self.B.shape
        dt = np.diff(t)
        if not np.allclose(dt, dt[0]):
            raise ValueError("simulate_step needs a uniform time grid")
        M = np.zeros((n + m, n + m))
        M[:n, :n] = self.A * dt[0]
        M[:n, n:] = self.B * dt[0]
        E = expm(M)
        Ad, Bd = E[:n, :n], E[:n, n:]
        x = np.zeros(n)
        out = np.zeros((t.size, self.C.shape[0]))
        out[0] = self.D @ u_step
        for k in range(1, t.size):
            x = Ad @ x + Bd @ u_step
            out[k] = self.C @ x + self.D @ u_step
        return out


class OutputMap:
    """Evaluates named outputs from an Evaluation (used by linearize and by measurement code)."""

    def __init__(self, ps: PowerSystem, names: list[str]):
        self.ps = ps
        self.names = list(names)
        self.kind = []
        net = ps.network
        for nm in self.names:
            parts = nm.split("_")
            try:
                if parts[0] in ("omega", "delta", "Pe", "Qe", "Vt", "Efd") and len(parts) == 2:
                    self.kind.append((parts[0], ps.gen_idx[int(parts[1].lstrip("G"))]))
                elif parts[0] in ("V", "theta") and len(parts) == 2:
                    self.kind.append((parts[0], net.idx[int(parts[1])]))
                elif parts[0] in ("P", "Q") and len(parts) == 3:
                    a, b = int(parts[1]), int(parts[2])
                    rows = net.line_rows(a, b)
                    if not rows and (a, b) in net.case.line_alias:
                        rows = net.line_rows(*net.case.line_alias[(a, b)])
                    if not rows:
                        raise KeyError
                    at_from = np.array([net.lf[r] == net.idx[a] for r in rows])
                    self.kind.append((parts[0], (np.array(rows), at_from)))
                elif parts[0] == "B" and parts[1].startswith("TCSC"):
                    self.kind.append(("B", int(np.flatnonzero(ps.tcsc.id == int(parts[1][4:]))[0])))
                else:
                    raise KeyError
            except (KeyError, ValueError, IndexError):
                raise SettingsError(f"unknown output {nm!r}") from None

    def __call__(self, x: np.ndarray, ev: Evaluation, net) -> np.ndarray:
        ps = self.ps
        xm = ps.view(x, "mac")
        Vnode = None
        out = np.empty(len(self.names))
        for i, (k, a) in enumerate(self.kind):
            if k == "omega":
                out[i] = xm[1, a]
            elif k == "delta":
                out[i] = xm[0, a]
            elif k == "Pe":
                out[i] = ev.alg.pelect[a]
            elif k == "Qe":
                out[i] = ev.alg.qelect[a]
            elif k == "Vt":
                out[i] = ev.alg.eterm[a]
            elif k == "Efd":
                out[i] = ev.vex[a]
            elif k == "B":
                out[i] = ev.B[a]
            else:
                if Vnode is None:
                    Vnode = net.bus_voltages(ev.psi, ev.Vn)
                if k == "V":
                    out[i] = abs(Vnode[a])
                elif k == "theta":
                    out[i] = np.angle(Vnode[a])
                else:
                    rows, at_from = a
                    S = ps.network.line_flows(net, Vnode, rows, at_from).sum()
                    out[i] = S.real if k == "P" else S.imag
        return out


def linearize(ps: PowerSystem, inputs: list[str] | None = None, outputs: list[str] | None = None,
              x0: np.ndarray | None = None, u0: np.ndarray | None = None, topology: Topology | None = None,
              eps: float = 1e-6) -> LinearModel:
    """Linearize ``ps`` about (x0, u0) (default: the load-flow equilibrium).

    inputs: input names (default all, see PowerSystem.input_names); outputs: output names
    (default the generator speeds). Central differences with step eps * max(1, |x_i|).
    """
    if x0 is None and ps.starting_motors:
        raise CaseError(f"{ps.case.name}: {', '.join(ps.starting_motors)} starts from standstill at t = 0, so the "
                        f"initial state is a motor start, not an equilibrium: no linear model about it (PST's "
                        f"mac_ind has no linearization either)")
    inputs = list(ps.input_names) if inputs is None else list(inputs)
    outputs = [f"omega_G{g}" for g in ps.gen_numbers] if outputs is None else list(outputs)
    for nm in inputs:
        if nm not in ps.input_index:
            raise SettingsError(f"unknown input {nm!r}; inputs are {', '.join(ps.input_names)}")
    omap = OutputMap(ps, outputs)
    x0 = ps.x0.copy() if x0 is None else np.asarray(x0, float).copy()
    u0 = ps.u0.copy() if u0 is None else np.asarray(u0, float).copy()
    net = ps.network.reduced(topology or ps.topology0)
    frozen = ps.frozen_mask((topology or ps.topology0).gens_out)
    keep = ps.active.copy()
    if frozen is not None:
        keep &= ~frozen
    idx = np.flatnonzero(keep)
    Vn0 = ps.Vn0 if net.n == ps.Vn0.size else np.ones(net.n, complex)
    _, ev0 = ps.evaluate(x0.copy(), u0, net, Vn0, tol=1e-13)
    Vn0 = ev0.Vn
    y0 = omap(x0, ev0, net)

    def fy(x, u):
        xx = x.copy()
        dx, ev = ps.evaluate(xx, u, net, Vn0, tol=1e-13)
        return dx[idx], omap(xx, ev, net)

    A, C = _central_differences(lambda x: fy(x, u0), x0, idx, eps)
    B, D = _central_differences(lambda u: fy(x0, u), u0, [ps.input_index[nm] for nm in inputs], eps)
    return LinearModel(A=A, B=B, C=C, D=D, state_names=[ps.state_names[k] for k in idx], input_names=inputs,
                       output_names=outputs, x0=x0, u0=u0, y0=y0, state_index=idx)


def _central_differences(f, z0: np.ndarray, cols, eps: float):
    """Jacobians of both outputs of ``f(z) -> (a, b)`` with respect to ``z[cols]`` at ``z0``, by
    central differences with step eps * max(1, |z_k|); returns (da/dz, db/dz), a column per entry of cols."""
    Ja, Jb = [], []
    for k in cols:
        h = eps * max(1.0, abs(z0[k]))
        zp = z0.copy()
        zp[k] += h
        zm = z0.copy()
        zm[k] -= h
        (ap, bp), (am, bm) = f(zp), f(zm)
        Ja.append((ap - am) / (2 * h))
        Jb.append((bp - bm) / (2 * h))
    if not Ja:
        a0, b0 = f(z0)
        return np.empty((len(a0), 0)), np.empty((len(b0), 0))
    return np.column_stack(Ja), np.column_stack(Jb)


# ------------------------------------------------------------------------------------------ modes


@dataclass
class Modes:
    """Eigen-analysis of a LinearModel. Arrays are sorted by frequency (then real part)."""

    eigenvalues: np.ndarray
    right: np.ndarray           # columns: right eigenvectors
    participation: np.ndarray   # (states, modes), columns sum to 1
    state_names: list[str]
    gen_numbers: np.ndarray

    @property
    def freq_hz(self) -> np.ndarray:
        return np.abs(self.eigenvalues.imag) / (2 * np.pi)

    @property
    def damping(self) -> np.ndarray:
        lam = self.eigenvalues
        mag = np.abs(lam)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(mag > 0, -lam.real / mag, 1.0)
        return z

    def generator_participation(self) -> np.ndarray:
        """(generators, modes): summed participation of each machine's states."""
        P = np.zeros((self.gen_numbers.size, self.eigenvalues.size))
        for i, nm in enumerate(self.state_names):
            head = nm.split(".")[0]
            if head.startswith("G") and head[1:].isdigit():
                g = int(np.flatnonzero(self.gen_numbers == int(head[1:]))[0])
                P[g] += self.participation[i]
        return P

    def dominant_generators(self, k: int, top: int = 4) -> list[int]:
        gp = self.generator_participation()[:, k]
        order = np.argsort(-gp)[:top]
        return [int(self.gen_numbers[i]) for i in order if gp[i] > 1e-3]

    def speed_shape(self, k: int) -> np.ndarray:
        """Complex speed mode shape (right eigenvector at the speed states), largest entry = 1."""
        rows = [i for i, nm in enumerate(self.state_names) if nm.endswith(".omega")]
        v = self.right[rows, k]
        return v / v[np.argmax(np.abs(v))]

    def electromechanical(self, fmin: float = 0.1, fmax: float = 2.0) -> np.ndarray:
        """Indices of modes (positive frequency) in [fmin, fmax] Hz dominated by speed/angle states."""
        ang = np.array([nm.endswith(".omega") or nm.endswith(".delta") for nm in self.state_names])
        share = self.participation[ang].sum(axis=0)
        f = self.freq_hz
        sel = (self.eigenvalues.imag > 0) & (f >= fmin) & (f <= fmax) & (share > 0.3)
        return np.flatnonzero(sel)


def modal_analysis(lm: LinearModel, gen_numbers) -> Modes:
    lam, V = np.linalg.eig(lm.A)
    W = np.linalg.inv(V)
    P = np.abs(V * W.T)
    P = P / np.maximum(P.sum(axis=0, keepdims=True), 1e-300)
    order = np.lexsort((lam.real, np.round(np.abs(lam.imag), 10)))
    return Modes(eigenvalues=lam[order], right=V[:, order], participation=P[:, order],
                 state_names=list(lm.state_names), gen_numbers=np.asarray(gen_numbers))


@dataclass
class ModeInfo:
    """One oscillatory electromechanical mode with its classification."""

    index: int              # position in Modes.eigenvalues
    freq_hz: float
    damping: float
    kind: str               # "local" or "inter-area"
    areas: dict             # area -> share of the generators' participation
    between: tuple          # for inter-area modes: the areas swinging against each other
    dominant: list          # top participating generators


def classify_modes(md: Modes, gen_area: dict[int, str], fmin: float = 0.1, fmax: float = 2.5,
                   f_interarea: float = 1.0, share_min: float = 0.15) -> list[ModeInfo]:
    """Classify the oscillatory electromechanical modes as local or inter-area.

    Each area's participation-weighted speed shape gives it a phase; areas within 90 degrees of the
    area with the largest participation form one side, the others the opposite side. A mode below
    ``f_interarea`` Hz is inter-area if each side holds at least ``share_min`` of the generators'
    participation (groups of machines in different areas swing against each other); ``between``
    names the leading area of each side. ``gen_area`` maps generator number to area name.
    """
    gp = md.generator_participation()
    areas = sorted(set(gen_area.values()))
    g_area = np.array([gen_area[int(g)] for g in md.gen_numbers])
    rows = [i for i, nm in enumerate(md.state_names) if nm.endswith(".omega")]
    out = []
    for k in md.electromechanical(fmin, fmax):
        p = gp[:, k]
        share = {a: float(p[g_area == a].sum() / max(p.sum(), 1e-300)) for a in areas}
        v = md.right[rows, k]
        v = v / v[np.argmax(np.abs(v))]
        cen = {a: complex(np.sum(v[g_area == a] * p[g_area == a])) for a in areas}
        sig = [a for a in areas if share[a] >= 0.05 and abs(cen[a]) > 0]
        kind, between = "local", ()
        if md.freq_hz[k] < f_interarea and len(sig) >= 2:
            lead = max(sig, key=lambda a: share[a])
            side_a = [a for a in sig if abs(np.angle(cen[a] / cen[lead])) <= np.pi / 2]
            side_b = [a for a in sig if a not in side_a]
            if side_b and sum(share[a] for a in side_a) >= share_min and sum(share[a] for a in side_b) >= share_min:
                kind = "inter-area"
                between = (lead, max(side_b, key=lambda a: share[a]))
        out.append(ModeInfo(index=int(k), freq_hz=float(md.freq_hz[k]), damping=float(md.damping[k]), kind=kind,
                            areas=share, between=between, dominant=md.dominant_generators(k)))
    return out


def heun_step_limit(eigenvalues: np.ndarray) -> tuple[float, complex]:
    """Largest step h [s] for which Heun's method (explicit trapezoid) is stable on every mode:
    |1 + h lam + (h lam)^2 / 2| <= 1 for all eigenvalues with a negative real part (modes at the
    imaginary axis, like the angle reference, are neutral). Returns (h_max, the limiting eigenvalue);
    (inf, 0) if no mode limits the step. Real lam: h_max = 2/|lam|."""
    lam = np.asarray(eigenvalues, complex)
    lam = lam[lam.real < -1e-6]
    if not lam.size:
        return math.inf, 0j

    def unstable(h):
        z = h * lam
        return np.abs(1 + z + 0.5 * z * z) > 1 + 1e-12

    lo = np.zeros(lam.size)
    hi = 2.0 / np.abs(lam)            # Heun's region lies inside |z| <= 2 (the real-axis limit)
    for _ in range(60):               # bisection on each mode's first crossing
        mid = 0.5 * (lo + hi)
        bad = unstable(mid)
        hi = np.where(bad, mid, hi)
        lo = np.where(bad, lo, mid)
    k = int(np.argmin(lo))
    return float(lo[k]), complex(lam[k])
