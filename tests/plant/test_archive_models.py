"""Models the PST archive needs beyond data16m, each against an independent fact (a closed-form
transfer function, a textbook steady state or an equilibrium)."""
import numpy as np

from plant.models import governor as gov


def _lin_response(f, n, w, eps=1e-6):
    """Frequency response y/u of dx = f(x, u), y = g(x, u) (``f`` returns both), by finite differences."""
    f0, y0 = f(np.zeros(n), 0.0)
    A, C = np.zeros((n, n)), np.zeros(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        fj, yj = f(e, 0.0)
        A[:, j], C[j] = (fj - f0) / eps, (yj - y0) / eps
    fu, yu = f(np.zeros(n), eps)
    B, D = (fu - f0) / eps, (yu - y0) / eps
    return np.array([C @ np.linalg.solve(1j * wk * np.eye(n) - A, B) + D for wk in w])


def test_hydro_governor_with_negative_time_constant():
    """PST tg with T4 = -Tw, T5 = Tw/2 (d19k: -2.4, 1.2): P_m/P_ord = 1/(1+sTs) (1+sT3)/(1+sTc)
    (1 - sTw)/(1 + sTw/2), the water column's non-minimum-phase response (initial value -2)."""
    Ts, Tc, T3, T4, T5, K = 0.04, 6.0, 0.0, -2.4, 1.2, 20.0
    p = gov.GovernorParams(gen=np.array([0]), wref=np.array([1.0]), K=np.array([K]), Tmax=np.array([10.0]),
                           Ts=np.array([Ts]), Tc=np.array([Tc]), T5=np.array([T5]), a3=np.array([T3 / Tc]),
                           a4=np.array([T4 / T5]))
    x0, pref = gov.governor_init(p, np.array([1.0]))
    assert np.allclose(gov.governor_pm(p, x0), 1.0)

    def f(dx, u):
        x = x0 + dx.reshape(3, 1)
        out = np.zeros((3, 1))
        gov.governor_step(p, x, pref, np.array([1.0]), np.array([u]), out)
        return out.ravel(), gov.governor_pm(p, x)[0]

    w = np.array([0.01, 0.3, 1.0, 5.0, 100.0])
    s = 1j * w
    exact = 1 / (1 + s * Ts) * (1 + s * T3) / (1 + s * Tc) * (1 + s * T4) / (1 + s * T5)
    np.testing.assert_allclose(_lin_response(f, 3, w), exact, rtol=1e-5, atol=1e-9)
