"""Discretization: ZOH against closed forms, forward-Euler sub-stepping against ZOH."""
import numpy as np
import pytest

from area_controller.discretize import discretize, euler_substeps, zoh
from area_controller.errors import ShapeError

DT = 0.1  # s, the controller's sampling period


def _oscillator(rng, n=4):
    """Two lightly damped modes (1 and 4 rad/s) in random coordinates; 2 inputs."""
    A = np.zeros((n, n))
    for i, (w, z) in enumerate([(1.0, 0.05), (4.0, 0.1)][: n // 2]):
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[-z * w, w], [-w, -z * w]]
    V = rng.standard_normal((n, n)) + 3 * np.eye(n)
    return V @ A @ np.linalg.inv(V), rng.standard_normal((n, 2))


@pytest.mark.parametrize("a", [-3.0, -0.2, 0.7], ids=["fast", "slow", "unstable"])
def test_zoh_scalar_matches_closed_form(a):
    b = 2.5
    Ad, Bd = zoh(np.array([[a]]), np.array([[b]]), DT)
    # x(k+1) = e^{a dt} x + (e^{a dt} - 1)/a b u; exact, so only rounding error
    np.testing.assert_allclose(Ad, [[np.exp(a * DT)]], rtol=1e-14)
    np.testing.assert_allclose(Bd, [[(np.exp(a * DT) - 1) / a * b]], rtol=1e-13)


def test_zoh_scalar_integrator():
    Ad, Bd = zoh(np.zeros((1, 1)), np.array([[3.0]]), DT)
    np.testing.assert_allclose(Ad, [[1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Bd, [[3.0 * DT]], rtol=1e-14)


def test_zoh_double_integrator():
    """x1' = x2, x2' = u: Ad = [[1, dt], [0, 1]], Bd = [dt^2/2, dt] (A is singular)."""
    Ad, Bd = zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), DT)
    np.testing.assert_allclose(Ad, [[1.0, DT], [0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Bd, [[DT**2 / 2], [DT]], rtol=1e-14)


def test_zoh_composes_over_two_steps():
    """Two ZOH steps of dt with a held input equal one of 2 dt (semigroup property)."""
    A, B = _oscillator(np.random.default_rng(3))
    Ad, Bd = zoh(A, B, DT)
    Ad2, Bd2 = zoh(A, B, 2 * DT)
    np.testing.assert_allclose(Ad @ Ad, Ad2, atol=1e-13)
    np.testing.assert_allclose(Ad @ Bd + Bd, Bd2, atol=1e-13)


def test_euler_single_substep_is_forward_euler():
    A, B = _oscillator(np.random.default_rng(0))
    Ad, Bd = euler_substeps(A, B, DT, DT)
    np.testing.assert_allclose(Ad, np.eye(4) + DT * A, atol=1e-15)
    np.testing.assert_allclose(Bd, DT * B, atol=1e-15)


def test_euler_substeps_match_explicit_loop():
    A, B = _oscillator(np.random.default_rng(1))
    delta, F = DT / 7, np.eye(4) + DT / 7 * A
    Bd_loop = sum(np.linalg.matrix_power(F, i) for i in range(7)) @ (delta * B)
    Ad, Bd = euler_substeps(A, B, DT, delta)
    np.testing.assert_allclose(Ad, np.linalg.matrix_power(F, 7), atol=1e-14)
    np.testing.assert_allclose(Bd, Bd_loop, atol=1e-14)


def test_euler_converges_to_zoh_first_order():
    A, B = _oscillator(np.random.default_rng(2))
    Ad0, Bd0 = zoh(A, B, DT)
    errs = []
    for N in (10, 20, 40, 80):
        Ad, Bd = euler_substeps(A, B, DT, DT / N)
        errs.append(max(np.abs(Ad - Ad0).max(), np.abs(Bd - Bd0).max()))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    # first-order method: halving delta halves the error (ratio 2; 4 would be second order)
    np.testing.assert_allclose(ratios, 2.0, rtol=0.1)
    assert errs[-1] < 1e-3


@pytest.mark.parametrize("delta, match", [
    (0.03, "integer"), (0.2, "integer"), (0.0, "positive"), (-0.01, "positive"), (np.nan, "positive"),
], ids=["non-integer", "above-dt", "zero", "negative", "nan"])
def test_euler_rejects_bad_delta(delta, match):
    A, B = _oscillator(np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        euler_substeps(A, B, DT, delta)


def test_euler_accepts_rounding_in_dt_over_delta():
    A, B = _oscillator(np.random.default_rng(0))
    Ad, _ = euler_substeps(A, B, 0.1, 0.1 / 3)          # 0.1/(0.1/3) = 3.0000000000000004
    np.testing.assert_allclose(Ad, np.linalg.matrix_power(np.eye(4) + 0.1 / 3 * A, 3), atol=1e-14)


def test_discretize_dispatch():
    A, B = _oscillator(np.random.default_rng(4))
    for got, want in ((discretize(A, B, DT), zoh(A, B, DT)),
                      (discretize(A, B, DT, "euler", delta=0.01), euler_substeps(A, B, DT, 0.01))):
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    with pytest.raises(ValueError, match="delta"):
        discretize(A, B, DT, "euler")
    with pytest.raises(ValueError, match="only used"):
        discretize(A, B, DT, "zoh", delta=0.01)
    with pytest.raises(ValueError, match="unknown"):
        discretize(A, B, DT, "tustin")


@pytest.mark.parametrize("A, B, name", [
    (np.zeros((3, 2)), np.zeros((3, 1)), "A"), (np.zeros((3, 3)), np.zeros((2, 1)), "B"),
    (np.zeros((3, 3)), np.zeros(3), "B"),
], ids=["A-not-square", "B-rows", "B-1d"])
def test_shape_errors(A, B, name):
    with pytest.raises(ShapeError, match=f"^{name}: expected"):
        zoh(A, B, DT)


def test_bad_dt():
    with pytest.raises(ValueError, match="dt"):
        zoh(np.zeros((1, 1)), np.ones((1, 1)), 0.0)
