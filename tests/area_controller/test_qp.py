"""MPC QP (PIQP) against independent solvers: scipy lsq_linear (bounds) and SLSQP (output constraints)."""
import numpy as np
import piqp
import pytest
from scipy.optimize import lsq_linear, minimize

from area_controller.discretize import zoh
from area_controller.errors import MPCError, QPSolveError, ShapeError
from area_controller.prediction import condense
from area_controller.qp import MPCQP as _MPCQP

HP, HU, UMAX = 15, 3, 0.1
# (seed, n, nu, nz): 10-30 states, 2-8 inputs, Hp*nz >= Hu*nu so H is nonsingular (cond <= 1e6 checked)
INSTANCES = [(10, 10, 2, 3), (11, 16, 4, 4), (12, 20, 6, 6), (13, 30, 8, 8), (14, 24, 3, 5)]
U_TOL = 1e-5 * UMAX   # "1e-5 relative" to the input range; PIQP reaches ~1e-9 here (eps 1e-12)
REF_EPS = dict(eps_abs=1e-12, eps_rel=1e-12)


def MPCQP(*args, **kw):
    """The QP at a reference tolerance (these random instances reach cond(P) ~ 1e5, where PIQP's error
    grows with eps * cond): the oracle comparisons check the formulation; the controllers' default
    tolerance is checked on its own (test_default_tolerance)."""
    return _MPCQP(*args, **(REF_EPS | kw))


def make(seed, n, nu, nz):
    """Lightly damped stable system (modes 1-10 rad/s), ZOH at 0.1 s, outputs ~1e-3 (speed deviations)."""
    rng = np.random.default_rng(seed)
    A = np.zeros((n, n))
    for i in range(n // 2):
        w, z = rng.uniform(1, 10), rng.uniform(0.02, 0.3)
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[-z * w, w], [-w, -z * w]]
    V = rng.standard_normal((n, n)) + 3 * np.eye(n)
    Ad, Bd = zoh(V @ A @ np.linalg.inv(V), rng.standard_normal((n, nu)), 0.1)
    return Ad, Bd, 1e-3 * rng.standard_normal((nz, n)), rng


def x0_for(qp, rng, peak):
    """Random x0 scaled so the unconstrained optimum has max |u| = peak (< UMAX: bounds inactive)."""
    x0 = rng.standard_normal(qp.pred.nx)
    return x0 * peak / np.abs(qp.unconstrained_solution(x0, np.zeros(qp.pred.nz))).max()


def reference(p, x0, r, Q, R=None, u_min=-UMAX, u_max=UMAX, extra=(), R_delta=None, u_prev=None, d=None):
    """Independent bounded least squares: min |A U - b|^2, u_min <= U <= u_max (scipy bvls)."""
    Lq = np.linalg.cholesky(np.diag(Q) if np.ndim(Q) == 1 else Q)
    w = p.Px @ x0 + (0 if d is None else np.tile(d, HP)) - np.tile(r, HP)
    rows, rhs = [np.kron(np.eye(HP), Lq.T) @ p.Pu], [-np.kron(np.eye(HP), Lq.T) @ w]
    if R is not None:
        rows.append(np.kron(np.eye(p.Hu), np.linalg.cholesky(R).T)), rhs.append(np.zeros(p.n_var))
    if R_delta is not None:
        D = np.eye(p.n_var) - np.eye(p.n_var, k=-p.nu)
        rows.append(np.kron(np.eye(p.Hu), np.linalg.cholesky(R_delta).T) @ D)
        rhs.append(np.concatenate([np.linalg.cholesky(R_delta).T @ u_prev, np.zeros(p.n_var - p.nu)]))
    for (Px_e, Pu_e), Q_e in extra:
        Le = np.linalg.cholesky(Q_e).T
        rows.append(Le @ Pu_e), rhs.append(-Le @ Px_e @ x0)
    lo, hi = np.broadcast_to(u_min, (p.Hu, p.nu)).ravel(), np.broadcast_to(u_max, (p.Hu, p.nu)).ravel()
    return lsq_linear(np.vstack(rows), np.concatenate(rhs), bounds=(lo, hi), method="bvls",
                      tol=1e-15, lsq_solver="exact").x


@pytest.fixture(scope="module", params=INSTANCES, ids=[f"n{n}-nu{nu}-nz{nz}" for _, n, nu, nz in INSTANCES])
def case(request):
    Ad, Bd, Cz, rng = make(*request.param)
    p = condense(Ad, Bd, Cz, HP, HU)
    Q = rng.uniform(0.5, 2.0, p.nz)
    qp = MPCQP(p, Q, u_min=-UMAX, u_max=UMAX)
    assert qp.reg_eps == 0.0 and qp.cond < 1e6       # well posed: the comparison below is meaningful
    return p, Q, qp, rng


class _NoSolver:
    """Stands in for PIQP: any use fails the test."""

    def __getattr__(self, name):
        raise AssertionError(f"PIQP was reached ({name})")


# --------------------------------------------------------------------------- against independent solvers
@pytest.mark.parametrize("peak", [0.05, 0.4], ids=["bounds-inactive", "bounds-active"])
def test_matches_bvls(case, peak):
    p, Q, qp, rng = case
    x0, r = x0_for(qp, rng, peak), np.zeros(p.nz)
    res = qp.solve(x0, r)
    U_ref = reference(p, x0, r, Q)
    n_active = int(np.sum(np.isclose(np.abs(U_ref), UMAX, rtol=0, atol=1e-9)))
    assert (n_active > 0) == (peak > UMAX)
    np.testing.assert_allclose(res.U, U_ref, rtol=0, atol=U_TOL)
    J_ref = qp.cost(U_ref, x0, r)
    assert res.cost <= J_ref * (1 + 1e-8)


def test_matches_bvls_with_input_and_rate_weights(case):
    p, Q, _, rng = case
    R, Rd, u_prev = 1e-6 * np.eye(p.nu), 1e-5 * np.eye(p.nu), rng.uniform(-UMAX, UMAX, p.nu)
    qp = MPCQP(p, Q, R, -UMAX, UMAX, R_delta=Rd)
    x0, r = x0_for(qp, rng, 0.3), 1e-4 * rng.standard_normal(p.nz)
    res = qp.solve(x0, r, u_prev=u_prev)
    np.testing.assert_allclose(res.U, reference(p, x0, r, Q, R, R_delta=Rd, u_prev=u_prev), rtol=0, atol=U_TOL)


def _slsqp(p, Q, x0, r, d, Cc, z_min, z_max):
    """Independent reference: SLSQP on J in variables V = U / UMAX, objective normalized by J(0)."""
    Qbar = np.kron(np.eye(HP), np.diag(Q))
    w = p.Px @ x0 + np.tile(d - r, HP)
    M = UMAX * p.Pu
    J0 = w @ Qbar @ w
    G, hz = np.kron(np.eye(HP), Cc) @ M, np.kron(np.eye(HP), Cc) @ (p.Px @ x0 + np.tile(d, HP))
    lo, hi = np.tile(z_min, HP), np.tile(z_max, HP)
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    cons = [{"type": "ineq", "fun": lambda v: (hi - hz - G @ v)[fin_hi], "jac": lambda v: -G[fin_hi]},
            {"type": "ineq", "fun": lambda v: (G @ v + hz - lo)[fin_lo], "jac": lambda v: G[fin_lo]}]
    f = lambda v: (M @ v + w) @ Qbar @ (M @ v + w) / J0
    jac = lambda v: 2 * M.T @ Qbar @ (M @ v + w) / J0
    out = minimize(f, np.zeros(p.n_var), jac=jac, bounds=[(-1, 1)] * p.n_var, constraints=cons,
                   method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
    assert out.success, out.message
    return UMAX * out.x


def _kkt_certificate(p, Q, x0, r, d, Cc, z_min, z_max, U, tol=1e-7):
    """Independent optimality check: with the active set read off U, solve the equality-constrained
    KKT system from Pu, Px, Q and require U_kkt = U and multipliers >= 0 (sufficient for a convex QP)."""
    Qbar = np.kron(np.eye(HP), np.diag(Q))
    w = p.Px @ x0 + np.tile(d - r, HP)
    H, g = p.Pu.T @ Qbar @ p.Pu, p.Pu.T @ Qbar @ w
    Gz = np.kron(np.eye(HP), Cc)
    A = np.vstack([np.eye(p.n_var), -np.eye(p.n_var), Gz @ p.Pu, -Gz @ p.Pu])       # A U <= b
    zz = Gz @ (p.Px @ x0 + np.tile(d, HP))
    b = np.concatenate([np.full(p.n_var, UMAX), np.full(p.n_var, UMAX),
                        np.tile(z_max, HP) - zz, -(np.tile(z_min, HP) - zz)])
    rs = np.linalg.norm(A, axis=1)
    A, b = A / rs[:, None], b / rs                                                   # unit rows
    act = np.isfinite(b) & (b - A @ U < tol * UMAX)
    k = H.max()
    K = np.block([[H / k, A[act].T], [A[act], np.zeros((act.sum(), act.sum()))]])
    sol = np.linalg.lstsq(K, np.concatenate([-g / k, b[act]]), rcond=None)[0]
    U_kkt, lam = sol[: p.n_var], sol[p.n_var:]
    assert act.sum() > 0 and (lam > -1e-6 * np.abs(lam).max()).all()
    return U_kkt


CONS_CASES = [(inst, with_d) for inst in INSTANCES for with_d in (False, True)]


@pytest.mark.parametrize("inst, with_d", CONS_CASES, ids=[f"n{i[1]}-nu{i[2]}-{'d' if w else 'nod'}" for i, w in CONS_CASES])
def test_output_constraints_match_independent_solution(inst, with_d):
    """Constraints on z0 (upper) and z1 - z2 (two-sided), placed so that U = 0 is feasible and the
    bounds-only optimum violates the upper one. The offset d shifts the constrained Z as well.
    Reference: SLSQP for <= 12 variables, else the KKT certificate (SLSQP's BLAS calls stall on a
    loaded 2-core machine: 0.02 s becomes 2 s)."""
    Ad, Bd, Cz, rng = make(*inst)
    p = condense(Ad, Bd, Cz, HP, HU)
    Q, x0 = np.ones(p.nz), rng.standard_normal(p.nx)
    d = 2e-3 * rng.standard_normal(p.nz) if with_d else np.zeros(p.nz)
    Cc = np.zeros((2, p.nz))
    Cc[0, 0], Cc[1, 1], Cc[1, 2 % p.nz] = 1.0, 1.0, -1.0
    v_free = (p.Px @ x0 + np.tile(d, HP)).reshape(HP, p.nz) @ Cc.T      # U = 0
    r = np.zeros(p.nz)
    r[0] = v_free[:, 0].max() + 3 * np.ptp(v_free[:, 0])                # pulls z0 up
    v_box = MPCQP(p, Q, u_min=-UMAX, u_max=UMAX).solve(x0, r, d).Z.reshape(HP, p.nz) @ Cc.T
    assert v_box[:, 0].max() > v_free[:, 0].max()                       # precondition of the design
    spread = np.ptp(v_free, axis=0)
    z_max = np.array([0.5 * (v_free[:, 0].max() + v_box[:, 0].max()), v_free[:, 1].max() + 0.1 * spread[1]])
    z_min = np.array([-np.inf, v_free[:, 1].min() - 0.1 * spread[1]])
    qp = MPCQP(p, Q, u_min=-UMAX, u_max=UMAX, z_cons=(Cc, z_min, z_max))
    res = qp.solve(x0, r, d if with_d else None)
    v = res.Z.reshape(HP, p.nz) @ Cc.T
    tol = 1e-9 * spread.max()
    assert (v <= z_max + tol).all() and (v >= z_min - tol).all()
    assert v[:, 0].max() == pytest.approx(z_max[0], abs=1e-7 * spread.max())    # active
    if p.n_var <= 12:
        U_ref = _slsqp(p, Q, x0, r, d, Cc, z_min, z_max)
    else:
        U_ref = _kkt_certificate(p, Q, x0, r, d, Cc, z_min, z_max, res.U)
    np.testing.assert_allclose(res.U, U_ref, rtol=0, atol=U_TOL)
    assert max(qp.kkt_residual().values()) < 1e-9


def test_unconstrained_equals_closed_form(case):
    p, Q, _, rng = case
    qp = MPCQP(p, Q)                                                     # no bounds at all
    x0, r, d = rng.standard_normal(p.nx), 1e-4 * rng.standard_normal(p.nz), 1e-4 * rng.standard_normal(p.nz)
    res = qp.solve(x0, r, d)
    U_cf = qp.unconstrained_solution(x0, r, d)
    Lq = np.kron(np.eye(HP), np.diag(np.sqrt(Q)))
    U_ls = np.linalg.lstsq(Lq @ p.Pu, -Lq @ (p.Px @ x0 + np.tile(d - r, HP)), rcond=None)[0]
    scale = np.abs(U_ls).max()
    np.testing.assert_allclose(U_cf, U_ls, rtol=0, atol=1e-9 * scale)   # Cholesky vs QR, cond <= 1e6
    np.testing.assert_allclose(res.U, U_cf, rtol=0, atol=1e-6 * scale)


# --------------------------------------------------------------------------- properties
def test_bounds_always_hold_with_asymmetric_bounds():
    Ad, Bd, Cz, rng = make(20, 18, 3, 4)
    p = condense(Ad, Bd, Cz, HP, HU)
    u_min, u_max = np.array([-0.1, -0.05, 0.0]), np.array([0.1, 0.02, 0.08])
    qp = MPCQP(p, np.ones(4), u_min=u_min, u_max=u_max)
    np.testing.assert_allclose(qp.s_u, [0.1, 0.05, 0.08])
    lo, hi = np.tile(u_min, HU), np.tile(u_max, HU)
    for k in range(20):
        x0 = rng.standard_normal(p.nx) * 10.0 ** rng.uniform(-3, 2)
        res = qp.solve(x0, np.zeros(4))
        assert ((res.U >= lo) & (res.U <= hi)).all()                    # exact, after clipping
        if k < 5:
            np.testing.assert_allclose(res.U, reference(p, x0, np.zeros(4), np.ones(4), u_min=u_min,
                                                        u_max=u_max), rtol=0, atol=U_TOL)


def test_scaling_does_not_change_the_solution(case):
    p, Q, qp, rng = case
    x0, r = x0_for(qp, rng, 0.2), np.zeros(p.nz)
    U_auto = qp.solve(x0, r).U
    # unscaled (H ~ 1e-6) needs tighter tolerances to reach the same point: that is why we scale
    raw = MPCQP(p, Q, u_min=-UMAX, u_max=UMAX, s_z=1.0, s_u=1.0, eps_abs=1e-15, eps_rel=1e-15, max_iter=200)
    odd = MPCQP(p, Q, u_min=-UMAX, u_max=UMAX, s_z=3e-2, s_u=np.linspace(0.05, 0.5, p.nu))
    assert qp.s_z != 1.0 and np.isclose(np.diag(qp.P).max(), 1.0)
    np.testing.assert_allclose(raw.solve(x0, r).U, U_auto, rtol=0, atol=U_TOL)
    np.testing.assert_allclose(odd.solve(x0, r).U, U_auto, rtol=0, atol=U_TOL)


def test_singular_hessian_is_regularized():
    """nz = 1, nu = 8: Hp*nz = 15 < Hu*nu = 24, so H (paper's cost, R = 0) is singular."""
    Ad, Bd, Cz, rng = make(21, 20, 8, 1)
    p = condense(Ad, Bd, Cz, HP, HU)
    qp = MPCQP(p, [1.0], u_min=-UMAX, u_max=UMAX)
    lam = np.linalg.eigvalsh(qp.P)
    assert qp.reg_eps > 0 and lam[0] == pytest.approx(1e-8 * lam[-1], rel=1e-3)
    assert qp.reg_eps < 1e-7 * lam[-1]                                   # smallest ridge, not a big one
    for peak in (0.05, 0.5):
        x0 = x0_for(qp, rng, peak)
        res = qp.solve(x0, [0.0])
        J_ref = qp.cost(reference(p, x0, np.zeros(1), [1.0]), x0, [0.0])
        J0 = qp.cost(np.zeros(p.n_var), x0, [0.0])
        assert res.cost <= J_ref + 1e-6 * J0                             # same optimal cost, up to eps


def test_extra_term_reduces_penalized_quantity():
    """Penalizing predicted tie-line increments (extra map of x0, U) lowers them and raises the z cost."""
    Ad, Bd, Cz, rng = make(22, 20, 4, 4)
    p = condense(Ad, Bd, Cz, HP, HU)
    tie = condense(Ad, Bd, 1e-2 * rng.standard_normal((1, p.nx)), HP, HU)   # P_tie = Px_e x0 + Pu_e U
    Q_e = 1e2 * np.eye(HP)
    extra = [((tie.Px, tie.Pu), Q_e)]
    base = MPCQP(p, np.ones(4), u_min=-UMAX, u_max=UMAX)
    with_tie = MPCQP(p, np.ones(4), u_min=-UMAX, u_max=UMAX, extra=extra)
    x0, r = x0_for(base, rng, 0.3), np.zeros(4)
    U0, U1 = base.solve(x0, r).U, with_tie.solve(x0, r).U
    tie_energy = [float(np.sum((tie.Px @ x0 + tie.Pu @ U) ** 2)) for U in (U0, U1)]
    z_cost = [base.cost(U, x0, r) for U in (U0, U1)]
    assert tie_energy[1] < 0.9 * tie_energy[0]
    assert z_cost[1] > z_cost[0]
    np.testing.assert_allclose(U1, reference(p, x0, r, np.ones(4), extra=extra), rtol=0, atol=U_TOL)


def test_offset_d_and_reference_trajectories(case):
    p, Q, qp, rng = case
    x0 = x0_for(qp, rng, 0.3)
    r, d = 1e-4 * rng.standard_normal(p.nz), 1e-4 * rng.standard_normal(p.nz)
    a = qp.solve(x0, r, d)
    b = qp.solve(x0, r - d)                                             # Z + d - r: only d - r matters
    c = qp.solve(x0, np.tile(r, (HP, 1)), np.tile(d, HP))               # (Hp, nz) and (Hp*nz,) forms
    np.testing.assert_allclose(a.U, b.U, rtol=0, atol=U_TOL)
    np.testing.assert_allclose(a.U, c.U, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.Z, p.Px @ x0 + p.Pu @ a.U + np.tile(d, HP), rtol=1e-12)


def test_result_fields(case):
    p, Q, qp, rng = case
    x0 = x0_for(qp, rng, 0.3)
    res = qp.solve(x0, np.zeros(p.nz))
    assert res.U.shape == (p.n_var,) and res.Z.shape == (HP * p.nz,)
    np.testing.assert_array_equal(res.u0, res.U[: p.nu])
    np.testing.assert_allclose(res.Z, p.simulate(x0, res.U), rtol=1e-10)
    assert res.status == piqp.PIQP_SOLVED and 0 < res.iterations < 100 and 0 < res.solve_time_s < 0.1
    assert res.cost == pytest.approx(qp.cost(res.U, x0, np.zeros(p.nz)), rel=1e-12)
    assert max(qp.kkt_residual().values()) < 1e-8


# --------------------------------------------------------------------------- errors
@pytest.fixture
def small():
    Ad, Bd, Cz, _ = make(30, 10, 2, 3)
    p = condense(Ad, Bd, Cz, HP, HU)
    Cc = np.eye(3)[:1]
    return p, MPCQP(p, np.ones(3), u_min=-UMAX, u_max=UMAX, z_cons=(Cc, [-1e-3], [1e-3]))


BAD = {
    "x0-short": dict(x0=np.zeros(9)), "x0-2d": dict(x0=np.zeros((1, 10))),
    "r-long": dict(r=np.zeros(4)), "r-horizon": dict(r=np.zeros((HP, 4))), "r-flat": dict(r=np.zeros(HP * 3 - 1)),
    "d-short": dict(d=np.zeros(2)), "u_prev": dict(u_prev=np.zeros(3)),
}


@pytest.mark.parametrize("bad", BAD.values(), ids=BAD.keys())
def test_wrong_shapes_never_reach_piqp(small, bad):
    p, qp = small
    qp._solver = _NoSolver()
    args = dict(x0=np.zeros(10), r=np.zeros(3), d=None, u_prev=None) | bad
    with pytest.raises(ShapeError, match=f"^{list(bad)[0]}: expected shape"):
        qp.solve(**args)


@pytest.mark.parametrize("bad", [dict(x0=np.r_[np.nan, np.zeros(9)]), dict(r=[0.0, np.inf, 0.0]),
                                 dict(d=[np.nan, 0.0, 0.0]), dict(x0=["a"] * 10)],
                         ids=["x0-nan", "r-inf", "d-nan", "x0-str"])
def test_nonfinite_data_raises(small, bad):
    p, qp = small
    qp._solver = _NoSolver()
    args = dict(x0=np.zeros(10), r=np.zeros(3)) | bad
    with pytest.raises(MPCError) as exc:
        qp.solve(**args)
    assert not isinstance(exc.value, ShapeError)


def test_infeasible_output_constraint_raises_then_recovers(small):
    p, _ = small
    qp = MPCQP(p, np.ones(3), u_min=-UMAX, u_max=UMAX, z_cons=(np.eye(3)[:1], [1.0], [2.0]))  # z ~ 1e-3
    with pytest.raises(QPSolveError) as exc:
        qp.solve(np.zeros(10), np.zeros(3))
    assert exc.value.status == piqp.PIQP_PRIMAL_INFEASIBLE
    ok = MPCQP(p, np.ones(3), u_min=-UMAX, u_max=UMAX, z_cons=(np.eye(3)[:1], [-1.0], [2.0]))
    assert ok.solve(np.zeros(10), np.zeros(3)).status == piqp.PIQP_SOLVED


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(Q=np.ones(4)), ShapeError, r"Q: expected shape \(3,\)"),
    (dict(Q=np.ones((3, 2))), ShapeError, "Q"),
    (dict(Q=-np.ones(3)), MPCError, "positive semidefinite"),
    (dict(Q=np.zeros(3)), MPCError, "Hessian is zero"),
    (dict(R=np.ones((3, 3))), ShapeError, "R"),
    (dict(u_min=0.1, u_max=-0.1), MPCError, "u_min > u_max"),
    (dict(u_min=np.zeros(3)), ShapeError, "u_min"),
    (dict(z_cons=(np.ones((1, 4)), [0.0], [1.0])), ShapeError, "Cc"),
    (dict(z_cons=(np.ones((1, 3)), [1.0], [0.0])), MPCError, "z_min > z_max"),
    (dict(extra=[((np.ones((2, 10)), np.ones((2, 5))), np.eye(2))]), ShapeError, "Pu_e"),
    (dict(s_u=-1.0), MPCError, "positive"),
], ids=["Q-len", "Q-shape", "Q-neg", "Q-zero", "R-shape", "u-order", "u-len", "Cc", "z-order", "extra", "s_u"])
def test_constructor_validation(small, kwargs, err, match):
    p, _ = small
    args = dict(Q=np.ones(3), u_min=-UMAX, u_max=UMAX) | kwargs
    with pytest.raises(err, match=match):
        MPCQP(p, **args)


@pytest.mark.parametrize("peak", [0.05, 0.4], ids=["bounds-inactive", "bounds-active"])
def test_default_tolerance(peak):
    """Default eps_abs = 1e-6 / cond(P) in [1e-12, 1e-8]: PIQP's own 1e-8 on a well-conditioned P,
    tighter on an ill-conditioned one; the moves stay within 1e-5 of the input range of bvls's."""
    for seed, n, nu, nz in INSTANCES[:2]:
        Ad, Bd, Cz, rng = make(seed, n, nu, nz)
        p = condense(Ad, Bd, Cz, HP, HU)
        Q = rng.uniform(0.5, 2.0, p.nz)
        ref, qp = MPCQP(p, Q, 1e-3, -UMAX, UMAX), _MPCQP(p, Q, 1e-3, -UMAX, UMAX)
        assert qp.eps_abs == pytest.approx(min(1e-8, max(1e-12, 1e-6 / qp.cond)))
        assert qp.eps_rel == pytest.approx(qp.eps_abs / 10)
        x0, r = x0_for(qp, rng, peak), np.zeros(p.nz)
        res, res_ref = qp.solve(x0, r), ref.solve(x0, r)
        np.testing.assert_allclose(res.U, reference(p, x0, r, Q, 1e-3 * np.eye(p.nu)), rtol=0, atol=U_TOL)
        assert res.iterations < res_ref.iterations
        assert qp.iterations == res.iterations and qp.solves == 1
    assert _MPCQP(p, Q, 1e-3, -UMAX, UMAX, eps_abs=1e-9).eps_rel == pytest.approx(1e-10)
