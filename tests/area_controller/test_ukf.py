"""Batched square-root UKF: on a linear model it is the Kalman filter (closed form, independent of the
sigma points), its factors stay triangular and definite over long runs, and the rank-1 Cholesky
update/downdate matches a direct factorisation."""
import numpy as np
import pytest

from area_controller.ukf import SRUKF, SigmaWeights, cholupdate, sigma_points, tria


def _kf(F, H, Q, R, x, P, zs):
    """The textbook Kalman filter (predict, then update), one filter."""
    out = []
    for z in zs:
        x = F @ x
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z - H @ x)
        P = (np.eye(len(x)) - K @ H) @ P @ (np.eye(len(x)) - K @ H).T + K @ R @ K.T
        out.append((x.copy(), P.copy()))
    return out


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (1.0, 0.0, 0.0), (0.5, 2.0, 1.0), (1e-3, 2.0, 0.0)])
def test_linear_model_gives_the_kalman_filter(alpha, beta, kappa):
    """Any sigma-point set propagates the mean and covariance of a linear model exactly, so the
    filter must equal the Kalman filter (including a negative zeroth weight: alpha = 1e-3)."""
    rng = np.random.default_rng(0)
    n, m, B = 4, 2, 3
    F = np.eye(n) + 0.05 * rng.standard_normal((n, n))
    H = rng.standard_normal((m, n))
    Q = 1e-3 * np.eye(n)
    R = 1e-2 * np.eye(m)
    f = SRUKF(n, m, B, SigmaWeights(n, alpha, beta, kappa))
    x0 = rng.standard_normal((B, n))
    P0 = np.eye(n) * 0.5
    f.set(x0, np.tile(np.linalg.cholesky(P0), (B, 1, 1)))
    zs = rng.standard_normal((20, B, m))
    Sq = np.tile(np.linalg.cholesky(Q), (B, 1, 1))
    Sr = np.tile(np.linalg.cholesky(R), (B, 1, 1))
    ref = [_kf(F, H, Q, R, x0[b], P0, zs[:, b]) for b in range(B)]
    for k in range(20):
        f.predict(lambda X: X @ F.T, Sq)
        inn = f.innovation(lambda Y: Y @ H.T, Sr, zs[k])
        f.correct(inn, np.arange(B))
        for b in range(B):
            np.testing.assert_allclose(f.x[b], ref[b][k][0], atol=1e-10)
            np.testing.assert_allclose(f.P[b], ref[b][k][1], atol=1e-10)


def test_partial_update_and_nis():
    """Only the filters named are corrected; the NIS is nu^T S^-1 nu of the innovation covariance."""
    n, m, B = 2, 1, 3
    f = SRUKF(n, m, B)
    f.set(np.zeros((B, n)), np.tile(np.eye(n), (B, 1, 1)))
    f.predict(lambda X: X, np.zeros((B, n, n)))
    H = np.array([[1.0, 0.0]])
    inn = f.innovation(lambda Y: Y @ H.T, np.tile(np.eye(1), (B, 1, 1)), np.full((B, 1), 2.0))
    np.testing.assert_allclose(inn[-1], 4.0 / 2.0)          # S = P_11 + R = 2
    f.correct(inn, np.array([1]))
    np.testing.assert_allclose(f.x[1], [1.0, 0.0])           # K = 1/2
    np.testing.assert_allclose(f.x[[0, 2]], 0.0)


def test_factors_stay_definite_over_a_long_run():
    """10 000 steps of a nearly unobservable, nearly noiseless model: the factor stays lower
    triangular with a positive diagonal and P symmetric positive definite, no repair needed."""
    n, m, B = 3, 1, 2
    F = np.array([[1.0, 0.01, 0.0], [0.0, 1.0, 0.01], [0.0, 0.0, 0.999]])
    H = np.array([[1.0, 0.0, 0.0]])
    f = SRUKF(n, m, B)
    f.set(np.zeros((B, n)), np.tile(np.eye(n), (B, 1, 1)))
    Sq = np.tile(np.diag([1e-9, 1e-9, 1e-7]), (B, 1, 1))
    Sr = np.tile(np.eye(1) * 1e-4, (B, 1, 1))
    rng = np.random.default_rng(1)
    for _ in range(10000):
        f.predict(lambda X: X @ F.T, Sq)
        f.correct(f.innovation(lambda Y: Y @ H.T, Sr, rng.normal(0, 1e-4, (B, 1))), np.arange(B))
    assert np.allclose(np.triu(f.S, 1), 0)
    assert np.all(np.diagonal(f.S, axis1=1, axis2=2) > 0)
    assert np.all(np.linalg.eigvalsh(f.P) > 0)
    assert f.repairs == 0


def test_cholupdate_and_tria():
    rng = np.random.default_rng(2)
    A = rng.standard_normal((4, 9, 5))
    L = tria(A)
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2), np.swapaxes(A, 1, 2) @ A, atol=1e-12)
    U = 0.3 * rng.standard_normal((4, 5, 2))
    P = L @ np.swapaxes(L, 1, 2)
    L2, ok = cholupdate(L, U, 1.0)
    assert ok.all()
    np.testing.assert_allclose(L2 @ np.swapaxes(L2, 1, 2), P + U @ np.swapaxes(U, 1, 2), atol=1e-10)
    L3, ok = cholupdate(L2, U, -1.0)
    assert ok.all()
    np.testing.assert_allclose(L3 @ np.swapaxes(L3, 1, 2), P, atol=1e-10)
    _, ok = cholupdate(L, 10 * U, -1.0)       # downdate beyond definiteness is reported
    assert not ok.all()


def test_sigma_points_and_bad_parameters():
    w = SigmaWeights(3)
    assert np.isclose(w.wm.sum(), 1.0)
    X = sigma_points(w, np.ones((1, 3)), np.eye(3)[None] * 2.0)
    assert X.shape == (1, 7, 3)
    np.testing.assert_allclose(X[0, 1], [1 + 2 * w.c, 1, 1])
    with pytest.raises(ValueError):
        SigmaWeights(3, alpha=0.0)
    with pytest.raises(ValueError):
        SRUKF(3, 1, 1, SigmaWeights(2))
