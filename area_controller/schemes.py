"""MPC controllers and the schemes of the paper, selectable by name.

=========  ===================================================================================
none       PSSs only, no MPC
central    one MPC, full-grid model, every input
implicit   one MPC per area: own model, own measurements, no exchange
coord1     implicit + an output-error term d held constant over the horizon (paper's eq. 9; with
           ``offset_decay`` < 1 it decays geometrically over the horizon instead).
           ``feedback="innovation"`` (default): d = y(t) - y_hat(t | t - dt), the model's one-step
           prediction error, the usual offset-free form; ``feedback="paper"``: d = y_r - y(t) as the
           paper prints it (compared in the docs).
coord2     coord1 + the predicted tie-line active-power increments penalized: sum p_hat' R p_hat
=========  ===================================================================================

Each controller solves, every dt = 0.1 s, min sum_i |y_hat(k+i) - y_r|^2 (Q = I on the speeds, y_r = 1,
i.e. zero speed deviation) over Hp = 15 steps with Hu = 3 moves and |u| <= 0.1, and applies the first
move. A failed or non-finite solve, or one slower than the deadline (real-time operation), gives zero
supplementary input (counted, logged).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from plant.checks import check_number
from plant.errors import SettingsError

from .area_model import AreaModel
from .errors import MPCError
from .prediction import condense
from .qp import MPCQP

log = logging.getLogger(__name__)

SCHEMES = ("none", "central", "implicit", "coord1", "coord2")


def _finite(*arrays) -> bool:
    """True if no array (None skipped) holds NaN or inf."""
    for a in arrays:
        if a is not None and not np.isfinite(a).all():
            return False
    return True


@dataclass
class MPCSettings:
    dt: float = 0.1              # control period [s]
    Hp: int = 15                 # prediction horizon [steps]
    Hu: int = 3                  # control horizon [moves]
    u_max: float = 0.1           # |u| bound on every input [pu]
    q_speed: float = 1.0         # Q = q_speed * I on speed deviations
    r_tie: float = 3e-6          # coord2: weight on predicted tie-line power deviations, relative to Q
    r_input: float = 1e-3        # weight on u^2 relative to Q (0: the paper's cost, regularized only)
    feedback: str = "innovation"  # coord1/coord2 output-error term: "innovation" or "paper"
    offset_decay: float = 1.0    # the output-error term at step i of the horizon is d * decay^(i-1):
                                 # 1 = held constant (the paper's eq. 9), < 1 = a decaying disturbance
    demean: bool = True          # remove the area-mean (common frequency) from the speed error term
    discretization: str = "zoh"  # or "euler"
    euler_delta: float = 0.001   # sub-step of the Euler discretization [s]
    deadline: float | None = None  # a solve slower than this wall time [s] is discarded (real-time
                                   # operation; None: no deadline, as under a simulated clock)
    delay: float = 0.0           # expected measurement + command delay [s]: the MPC predicts across it

    def validate(self) -> "MPCSettings":
        """Check every field's type and range; SettingsError names the field and the range."""
        check_number("dt", self.dt, 0.001, 10, unit=" s")
        for name in ("Hp", "Hu"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise SettingsError(f"{name} must be a whole number of steps, got {v!r}")
        if not 1 <= self.Hu <= self.Hp <= 500:
            raise SettingsError(f"horizons must satisfy 1 <= Hu <= Hp <= 500, got Hp={self.Hp}, Hu={self.Hu}")
        check_number("u_max", self.u_max, 0, 10, lo_open=True, unit=" pu")
        check_number("q_speed", self.q_speed, 0, 1e12, lo_open=True)
        check_number("r_tie", self.r_tie, 0, 1e12)
        check_number("r_input", self.r_input, 0, 1e12)
        if self.feedback not in ("innovation", "paper"):
            raise SettingsError(f"feedback must be 'innovation' or 'paper', got {self.feedback!r}")
        check_number("offset_decay", self.offset_decay, 0, 1)
        if not isinstance(self.demean, bool):
            raise SettingsError(f"demean must be true or false, got {self.demean!r}")
        if self.discretization not in ("zoh", "euler"):
            raise SettingsError(f"discretization must be 'zoh' or 'euler', got {self.discretization!r}")
        check_number("euler_delta", self.euler_delta, 0, self.dt, lo_open=True, unit=" s")
        if self.deadline is not None:
            check_number("deadline", self.deadline, 0, 3600, lo_open=True, unit=" s")
        check_number("delay", self.delay, 0, 3600, unit=" s")
        return self


@dataclass
class StepInfo:
    u: np.ndarray
    mode: str              # "mpc" or "fallback"
    solve_ms: float
    reason: str = ""


@dataclass
class MPCController:
    """One MPC (an area's or the central one). ``step`` maps (x_hat, y, p) to the inputs to apply."""

    name: str
    model: AreaModel
    settings: MPCSettings
    feedback: str | None          # None (implicit/central), "innovation" or "paper"
    use_ties: bool                # coord2
    qp: MPCQP = field(init=False)
    stats: dict = field(default_factory=lambda: {"solves": 0, "failures": 0, "late": 0, "nonfinite": 0})
    solve_times: list = field(default_factory=list)
    _prev: tuple | None = field(default=None, init=False)
    _d: np.ndarray | None = field(default=None, init=False)

    def __post_init__(self):
        m, s = self.model, self.settings
        ny, nt = m.Cy.shape[0], m.Ct.shape[0]
        Cz = np.vstack([m.Cy, m.Ct]) if self.use_ties else m.Cy
        pred = condense(m.Ad, m.Bd, Cz, s.Hp, s.Hu)
        q = np.r_[np.full(ny, s.q_speed), np.full(nt, s.r_tie * s.q_speed)] if self.use_ties else np.full(ny, s.q_speed)
        self.nz = Cz.shape[0]
        self._Cz = Cz
        R = s.r_input * s.q_speed if s.r_input > 0 else None
        self.qp = MPCQP(pred, q, R=R, u_min=-s.u_max, u_max=s.u_max)
        self._zero = np.zeros(m.nu)
        self._r = np.zeros(self.nz)
        # weights of the output-error term over the horizon (None: held constant)
        self._decay = (None if s.offset_decay == 1.0
                       else (s.offset_decay ** np.arange(s.Hp))[:, None])
        self._hist: list[tuple[float, np.ndarray]] = []   # (application time, u) of recent commands
        self._maps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._k = 0

    @property
    def inputs(self) -> list[str]:
        return self.model.input_names

    def reset(self) -> None:
        self._prev = None
        self._d = None
        self._hist = []
        self._k = 0

    # ------------------------------------------------------------------ delay compensation
    def _map(self, L: float):
        m = self.model
        if abs(L - self.settings.dt) < 1e-12:
            return m.Ad, m.Bd
        key = round(L, 9)
        if key not in self._maps:
            from .discretize import zoh

            self._maps[key] = zoh(m.A, m.B, L)
        return self._maps[key]

    def _active(self, t: float) -> np.ndarray:
        u = self._zero
        for ta, uu in self._hist:
            if ta <= t + 1e-9:
                u = uu
        return u

    def propagate(self, x: np.ndarray, t0: float, t1: float) -> np.ndarray:
        """Model state at t1 from x at t0 under the commands already sent (at their application times)."""
        pts = sorted(ta for ta, _ in self._hist if t0 + 1e-9 < ta < t1 - 1e-9)
        cur, u = t0, self._active(t0)
        for tp in pts + [t1]:
            L = tp - cur
            if L > 1e-12:
                Phi, Gam = self._map(L)
                x = Phi @ x + Gam @ u
            cur, u = tp, self._active(tp)
        return x

    def predicted_state(self) -> np.ndarray | None:
        """The model's prediction of the current state from the previous step's estimate and input."""
        if self._prev is None:
            return None
        if self.settings.delay > 0:
            return self.propagate(self._prev[0], self._prev[2], self._prev[2] + self.settings.dt)
        return self.model.Ad @ self._prev[0] + self.model.Bd @ self._prev[1]

    def offset(self, y: np.ndarray, p: np.ndarray | None) -> np.ndarray | None:
        """The output-error term over the horizon, or None: d (nz,) held constant, or with
        ``offset_decay`` < 1 the stacked (Hp*nz,) sequence d, decay d, decay^2 d, ..."""
        d = self._offset(y, p)
        if d is None or self._decay is None:
            return d
        return (self._decay * d[None, :]).ravel()

    def _offset(self, y: np.ndarray, p: np.ndarray | None) -> np.ndarray | None:
        """The output-error term d at the first step of the horizon, or None."""
        if self.feedback is None:
            return None
        z_meas = np.concatenate((y, p)) if self.use_ties else y
        if self.feedback == "paper":
            # the paper's printed form: y_r - y(t), with y_r the reference (zero deviation)
            return -z_meas
        if self._prev is None:
            return np.zeros(self.nz)
        x1 = self.predicted_state()
        d = z_meas - self._Cz @ x1
        if self.settings.demean:
            ny = self.model.Cy.shape[0]
            d[:ny] -= d[:ny].mean()
        return d

    def step(self, x_hat: np.ndarray, y: np.ndarray, p: np.ndarray | None = None,
             t: float | None = None) -> StepInfo:
        """x_hat: model state at t; y: measured speed deviations of the area's units; p: tie powers
        (deviations). With ``settings.delay`` > 0 the move is optimized for the state the model
        predicts at t + delay, when the command will take effect."""
        s = self.settings
        t = self._k * s.dt if t is None else t
        self._k += 1
        self.stats["solves"] += 1
        if not _finite(x_hat, y, p):
            self.stats["nonfinite"] += 1
            self._prev = None
            return self._fallback("non-finite state or measurement", t=t)
        t0 = time.perf_counter()
        try:
            d = self.offset(y, p)
            x0 = self.propagate(x_hat, t, t + s.delay) if s.delay > 0 else x_hat
            res = self.qp.solve(x0, self._r, d)
        except MPCError as exc:
            self.stats["failures"] += 1
            return self._fallback(f"QP failed: {exc}", x_hat, t)
        dt_s = time.perf_counter() - t0
        self.solve_times.append(dt_s)
        u = res.u0
        if not _finite(u):
            self.stats["nonfinite"] += 1
            return self._fallback("non-finite solution", x_hat, t)
        if s.deadline is not None and dt_s > s.deadline:
            self.stats["late"] += 1
            return self._fallback(f"solve took {dt_s * 1e3:.1f} ms > deadline", x_hat, t)
        self._remember(x_hat, u, t)
        return StepInfo(u=u, mode="mpc", solve_ms=dt_s * 1e3)

    def _remember(self, x_hat, u, t) -> None:
        self._prev = (x_hat.copy(), u.copy(), t)
        if self.settings.delay > 0:
            self._hist.append((t + self.settings.delay, u.copy()))
            keep = int(self.settings.delay / self.settings.dt) + 3
            self._hist = self._hist[-keep:]

    def _fallback(self, reason: str, x_hat: np.ndarray | None = None, t: float = 0.0) -> StepInfo:
        log.warning("%s: fallback to zero input (%s)", self.name, reason)
        if x_hat is not None:
            self._remember(x_hat, self._zero, t)
        else:
            self._prev = None
        return StepInfo(u=self._zero.copy(), mode="fallback", solve_ms=float("nan"), reason=reason)
