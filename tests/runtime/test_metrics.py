"""The performance figures against known integrals and a synthetic damped oscillation."""
import numpy as np
import pytest

from gridmpc.metrics import dominant_damping, integral, j_omega, j_osc, j_tie


def test_integrals_have_their_closed_forms():
    t = np.linspace(0.0, 2.0, 2001)
    assert integral(t, np.ones_like(t), 0.5) == pytest.approx(1.5, abs=1e-12)
    assert integral(np.array([0.0, 1.0]), np.array([0.0, 2.0]), 0.25) == pytest.approx(0.9375)   # t0 interpolated
    a, f = 1e-3, 0.7
    T = 10 / f                                         # ten whole periods
    t = np.linspace(0.0, T, 200001)
    w = 1.0 + a * np.sin(2 * np.pi * f * t)
    assert j_omega(t, w[:, None], 0.0) == pytest.approx(a * a * T / 2, rel=1e-6)
    p = 2.0 + 0.1 * np.sin(2 * np.pi * f * t)
    assert j_tie(t, p, 0.0) == pytest.approx(0.01 * T / 2, rel=1e-6)


def test_j_osc_removes_the_common_frequency_only():
    t = np.linspace(0.0, 10.0, 10001)
    common = 1.0 - 4e-4 * (1 - np.exp(-t))             # a frequency sag shared by every machine
    osc = 1e-3 * np.sin(2 * np.pi * 0.7 * t)
    two = np.column_stack([common + osc, common - osc])
    assert j_osc(t, np.column_stack([common, common]), 0.0) == pytest.approx(0.0, abs=1e-20)
    assert j_osc(t, two, 0.0) == pytest.approx(j_omega(t, np.column_stack([1 + osc, 1 - osc]), 0.0), rel=1e-9)
    assert j_omega(t, two, 0.0) > j_osc(t, two, 0.0)
    # inertia-weighted centre: the heavy machine (M = 3) hardly moves it
    heavy = np.column_stack([np.ones_like(t), 1 + osc])
    coi = (1 * 1.0 + 1 * (1 + osc)) / 2
    assert j_osc(t, heavy, 0.0) == pytest.approx(integral(t, (1 - coi) ** 2 + (1 + osc - coi) ** 2, 0.0))
    coi3 = (3 * 1.0 + (1 + osc)) / 4
    assert j_osc(t, heavy, 0.0, [3.0, 1.0]) == pytest.approx(integral(t, (1 - coi3) ** 2 + (1 + osc - coi3) ** 2, 0.0))


def test_damping_of_a_synthetic_swing():
    zeta, f = 0.05, 0.7
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 20.0, 0.005)
    y = 3.0 + np.exp(-zeta * wn * t) * np.cos(2 * np.pi * f * t) + 0.2 * np.exp(-3.0 * t)
    z, fr = dominant_damping(t, y, 0.5)
    assert z == pytest.approx(zeta, abs=2e-3) and fr == pytest.approx(f, rel=1e-3)
    assert np.isnan(dominant_damping(t, np.full_like(t, 2.0), 0.5)[0])
