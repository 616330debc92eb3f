"""Condensed prediction Z = Px x0 + Pu U against step-by-step simulation, with move blocking."""
import numpy as np
import pytest

from area_controller.discretize import zoh
from area_controller.errors import MPCError, ShapeError
from area_controller.prediction import blocking_matrix, condense

HP = 15


def random_model(seed, n=12, nu=3, nz=4, with_D=False):
    """Stable, lightly damped continuous system (modes 1-10 rad/s) discretized by ZOH at 0.1 s."""
    rng = np.random.default_rng(seed)
    A = np.zeros((n, n))
    for i in range(n // 2):
        w, z = rng.uniform(1, 10), rng.uniform(0.02, 0.3)
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[-z * w, w], [-w, -z * w]]
    if n % 2:
        A[-1, -1] = -1.0
    V = rng.standard_normal((n, n)) + 3 * np.eye(n)
    Ad, Bd = zoh(V @ A @ np.linalg.inv(V), rng.standard_normal((n, nu)), 0.1)
    Cz = rng.standard_normal((nz, n))
    Dz = rng.standard_normal((nz, nu)) if with_D else None
    return Ad, Bd, Cz, Dz, rng


CASES = [(seed, Hu, D) for seed in (0, 1, 2) for Hu in (1, 3, HP) for D in (False, True)]


@pytest.mark.parametrize("seed, Hu, with_D", CASES, ids=[f"s{s}-Hu{h}-{'D' if d else 'noD'}" for s, h, d in CASES])
def test_condensed_equals_simulation(seed, Hu, with_D):
    Ad, Bd, Cz, Dz, rng = random_model(seed, n=8 + 5 * seed, nu=1 + seed, nz=2 + seed, with_D=with_D)
    p = condense(Ad, Bd, Cz, HP, Hu, Dz=Dz)
    for _ in range(3):
        x0, U = rng.standard_normal(p.nx), rng.standard_normal(p.n_var)
        Z = p.simulate(x0, U)
        # both are sums of the same products; 1e-12 relative to |Z| covers the rounding differences
        np.testing.assert_allclose(p.Px @ x0 + p.Pu @ U, Z, rtol=0, atol=1e-12 * np.abs(Z).max())
        np.testing.assert_allclose(p.predict(x0, U), Z, rtol=0, atol=1e-12 * np.abs(Z).max())


def test_free_response_and_first_step():
    Ad, Bd, Cz, _, rng = random_model(5)
    p = condense(Ad, Bd, Cz, HP, 3)
    np.testing.assert_allclose(p.Px[-4:], Cz @ np.linalg.matrix_power(Ad, HP), atol=1e-12)
    np.testing.assert_allclose(p.Pu[:4, :3], Cz @ Bd, atol=1e-14)      # z(k+1) depends on u(k) only
    assert not p.Pu[:4, 3:].any()


def test_shapes():
    Ad, Bd, Cz, Dz, _ = random_model(0, n=12, nu=3, nz=4, with_D=True)
    p = condense(Ad, Bd, Cz, HP, 3, Dz=Dz)
    assert (p.nx, p.nu, p.nz, p.n_var) == (12, 3, 4, 9)
    assert p.Px.shape == (HP * 4, 12) and p.Pu.shape == (HP * 4, 9) and p.T.shape == (HP * 3, 9)
    assert p.simulate(np.zeros(12), np.zeros(9)).shape == (HP * 4,)
    assert p.expand(np.zeros(9)).shape == (HP * 3,)


def test_move_blocking_holds_last_move():
    Ad, Bd, Cz, _, rng = random_model(1, nu=2)
    p = condense(Ad, Bd, Cz, HP, 3)
    U = rng.standard_normal(6)
    u = p.expand(U).reshape(HP, 2)
    np.testing.assert_array_equal(u[:3], U.reshape(3, 2))
    np.testing.assert_array_equal(u[3:], np.tile(U[4:6], (HP - 3, 1)))


@pytest.mark.parametrize("Hu", [1, 3, 7])
def test_blocking_equals_unblocked_prediction_times_T(Hu):
    """With Dz = 0, the blocked Pu is the unblocked one (Hu = Hp) applied to the expanded inputs."""
    Ad, Bd, Cz, _, _ = random_model(2, nu=2)
    full = condense(Ad, Bd, Cz, HP, HP)
    blocked = condense(Ad, Bd, Cz, HP, Hu)
    np.testing.assert_allclose(blocked.Pu, full.Pu @ blocking_matrix(HP, Hu, 2), atol=1e-13)
    np.testing.assert_array_equal(blocked.Px, full.Px)


@pytest.mark.parametrize("Hp, Hu", [(15, 0), (15, 16), (0, 0), (15, 2.5)], ids=["Hu0", "Hu>Hp", "Hp0", "float"])
def test_bad_horizons(Hp, Hu):
    Ad, Bd, Cz, _, _ = random_model(0)
    with pytest.raises(MPCError, match="horizons"):
        condense(Ad, Bd, Cz, Hp, Hu)


def test_shape_errors():
    Ad, Bd, Cz, _, _ = random_model(0, n=12, nu=3, nz=4)
    with pytest.raises(ShapeError, match="Cz"):
        condense(Ad, Bd, Cz[:, :-1], HP, 3)
    with pytest.raises(ShapeError, match="Bd"):
        condense(Ad, Bd[:-1], Cz, HP, 3)
    with pytest.raises(ShapeError, match=r"Dz: expected shape \(4, 3\)"):
        condense(Ad, Bd, Cz, HP, 3, Dz=np.zeros((4, 2)))
    p = condense(Ad, Bd, Cz, HP, 3)
    with pytest.raises(ShapeError, match=r"U: expected shape \(9,\), got \(8,\)"):
        p.simulate(np.zeros(12), np.zeros(8))
    with pytest.raises(MPCError, match="NaN"):
        p.predict(np.full(12, np.nan), np.zeros(9))
