"""The performance figures against known integrals (the mode meter: tests/wams/test_modemeter.py)."""
import numpy as np
import pytest

from gridmpc.metrics import integral, j_omega, j_osc, j_tie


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



def test_modes_measured_per_disturbance_and_windowed():
    """Synthetic tie flows with a 0.5 Hz, 5 % mode after a disturbance at 1 s and a 0.5 Hz, 15 %
    one after a second at 12 s: the disturbance windows measure each; a flat (tripped) line is left out."""
    from gridmpc.measured_modes import disturbances, first_damping, measured_modes

    assert disturbances([0.1, 0.15, 5.0, 5.3, 12.0]) == [(0.1, 0.15), (5.0, 5.3), (12.0, 12.0)]
    t = np.arange(0.0, 25.0, 0.01)

    def ring(t0, zeta):
        wn = 2 * np.pi * 0.5 / np.sqrt(1 - zeta ** 2)
        tau = np.clip(t - t0, 0, None)
        return np.where(t >= t0, np.exp(-zeta * wn * tau) * np.sin(2 * np.pi * 0.5 * tau), 0.0)
    p = 5.0 + 0.3 * ring(1.0, 0.05) * (t < 12) + 0.2 * ring(12.0, 0.15)
    cols = {"t": t, "P_1_2": np.zeros_like(t), "P_9_8": p, "P_1_27": 0.2 * p}
    mm = measured_modes(cols, [1.0, 12.0])
    dis = [m for m in mm if m["window"] == "disturbance"]
    assert {m["signal"] for m in mm} == {"P_9_8", "P_1_27"}
    assert [m["disturbance_t"] for m in dis if m["signal"] == "P_9_8"] == [1.0, 12.0]
    first, second = [m for m in dis if m["signal"] == "P_9_8"]
    assert first["t_start"] == pytest.approx(1.5) and first["t_end"] == pytest.approx(12.0)
    assert first["damping"] == pytest.approx(0.05, abs=0.005) and second["damping"] == pytest.approx(0.15, abs=0.005)
    assert first["freq_hz"] == pytest.approx(0.5, rel=0.01) and first["validity"] >= 0.5
    assert first_damping(mm)[2] == "P_9_8" and first_damping(mm)[0] == pytest.approx(0.05, abs=0.005)
    sl = [m for m in mm if m["window"] == "sliding"]
    assert sl and all(set(m) >= {"signal", "t_start", "t_end", "freq_hz", "damping", "amplitude", "validity"} for m in sl)


def test_a_long_run_gets_an_ambient_estimate_of_its_noise_driven_mode():
    """320 s of a 0.5 Hz, 6 % mode driven by white noise on the tie flows (no disturbance): the
    summary's ambient entry finds it (one seed; the spread over seeds of such a window is about
    1 % and 1.3 points); a run shorter than 200 s has no ambient entry."""
    import scipy.linalg as sl
    from scipy.signal import lfilter

    from gridmpc.measured_modes import measured_modes

    fs, f, zeta = 50.0, 0.5, 0.06
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    Ad = sl.expm(np.array([[0, 1], [-wn ** 2, -2 * zeta * wn]]) / fs)
    x = lfilter([0, 1], np.poly(np.linalg.eigvals(Ad)).real, np.random.default_rng(4).standard_normal(int(320 * fs)))
    t = np.arange(x.size) / fs
    cols = {"t": t, "P_1_2": -1.0 + 0.05 * x, "P_9_8": 0.3 - 0.02 * x}
    amb = [m for m in measured_modes(cols, []) if m["window"] == "ambient"]
    assert {m["signal"] for m in amb} == {"P_1_2", "P_9_8"}
    m = amb[0]
    assert m["t_start"] == pytest.approx(0.0) and m["t_end"] == pytest.approx(t[-1], abs=0.1)
    assert m["freq_hz"] == pytest.approx(0.5, rel=0.03) and m["damping"] == pytest.approx(0.06, abs=0.03)
    assert m["validity"] >= 0.5
    short = {k: v[: int(150 * fs)] for k, v in cols.items()}
    assert not [m for m in measured_modes(short, []) if m["window"] == "ambient"]
