"""The mode meter against known answers: synthetic damped sinusoids at the PMU rate with noise,
ambient (noise-driven) oscillations of known poles, ringdowns of the plant against the
linearization's eigenvalues, and pydmd (an independent DMD implementation) on the same data."""
import dataclasses

import numpy as np
import pytest
import scipy.linalg as sl
from scipy.signal import lfilter

from wams.modemeter import VALID, ambient, matrix_pencil, resample, ringdown, sliding

# an overflow or an invalid value inside the meter is a defect here, not noise in the log
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

PMU_DT = 0.02     # 50 frames/s


def swing(t, f, zeta, amp, phase=0.0):
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    return amp * np.exp(-zeta * wn * t) * np.cos(2 * np.pi * f * t + phase)


def two_mode_signals(noise, seed=0):
    """Three channels, two modes with known shapes (amplitude c+1 on channel c, phases below)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 20.0, PMU_DT)
    ph = {0.45: (0.0, 2.5, 0.3), 0.80: (0.0, 1.0, 3.0)}
    spec = {0.45: (0.05, 1.0), 0.80: (0.10, 0.5)}
    Y = np.full((t.size, 3), 2.0)
    for f, (z, a) in spec.items():
        for c in range(3):
            Y[:, c] += swing(t, f, z, a * (c + 1), ph[f][c])
    Y += noise * rng.standard_normal(Y.shape)
    return t, Y, spec, ph


@pytest.mark.parametrize("noise", [0.0, 0.02, 0.1])
def test_ringdown_recovers_two_modes_with_their_shapes(noise):
    t, Y, spec, ph = two_mode_signals(noise)
    est = ringdown(t, Y, ["a", "b", "c"])
    assert est.method == "ringdown" and est.fit > 0.9
    tol_f, tol_z = (1e-4, 1e-4) if noise == 0 else (3e-3, 5e-3)
    for f, (z, a) in spec.items():
        m = min(est.modes, key=lambda m: abs(m.freq_hz - f))
        assert m.freq_hz == pytest.approx(f, rel=tol_f)
        assert m.damping == pytest.approx(z, abs=tol_z)
        # amplitude at the window start and the phase differences across channels
        assert m.amplitude == pytest.approx(a * np.arange(1, 4) * np.exp(-0.0), rel=0.05 if noise else 1e-3)
        rel = np.angle(m.shape / m.shape[2])
        want = np.angle(np.exp(1j * (np.array(ph[f]) - ph[f][2])))
        assert np.abs(np.angle(np.exp(1j * (rel - want)))).max() < (0.05 if noise else 1e-3)
        assert m.validity >= VALID
    assert est.dominant("a").freq_hz == pytest.approx(0.45, rel=0.01)


def test_ringdown_of_pure_noise_or_a_constant_reports_nothing_valid():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 20.0, PMU_DT)
    est = ringdown(t, rng.standard_normal((t.size, 2)))
    assert all(m.validity < VALID for m in est.modes)
    flat = ringdown(t, np.full((t.size, 1), 3.0))
    assert flat.modes == [] and flat.note == "no channel moves"
    short = ringdown(t[:40], np.ones((40, 1)))
    assert short.modes == [] and "too short" in short.note
    with pytest.raises(ValueError):
        ringdown(t, np.ones((t.size - 1, 1)))


def test_ringdown_of_a_growing_oscillation_has_negative_damping():
    t = np.arange(0.0, 15.0, PMU_DT)
    y = swing(t, 0.6, -0.02, 0.1)
    m = ringdown(t, y[:, None]).dominant()
    assert m.damping == pytest.approx(-0.02, abs=1e-3) and m.freq_hz == pytest.approx(0.6, rel=1e-3)


def test_sliding_windows_follow_a_damping_change():
    """First half 10 % damping, then (a new kick) 2 %: the windows say so."""
    t = np.arange(0.0, 40.0, PMU_DT)
    y = np.where(t < 20, swing(t, 0.5, 0.10, 1.0), swing(t - 20, 0.5, 0.02, 1.0))
    ests = sliding(t, y[:, None], ["y"], window=10.0, step=10.0)
    assert [e.t_start for e in ests] == pytest.approx([0, 10, 20, 30])
    z = [e.dominant(valid=VALID).damping for e in ests]
    assert z[0] == pytest.approx(0.10, abs=2e-3) and z[2] == pytest.approx(0.02, abs=2e-3)
    with pytest.raises(ValueError):
        sliding(t, y, method="fft")


def ambient_data(seed, f=0.5, zeta=0.06, T=1800.0, fs=10.0):
    """A second-order mode driven by white noise (exact discretization)."""
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    Ad = sl.expm(np.array([[0, 1], [-wn ** 2, -2 * zeta * wn]]) / fs)
    den = np.poly(np.linalg.eigvals(Ad)).real
    rng = np.random.default_rng(seed)
    x = lfilter([0, 1], den, rng.standard_normal(int(T * fs)))
    y2 = np.r_[x[1:], x[-1]] - x          # a second channel: the mode seen through a difference
    return np.arange(x.size) / fs, np.column_stack([x, y2])


def test_ambient_estimates_a_noise_driven_mode():
    """Correlation-based estimate: unbiased over seeds; each seed within its statistical spread."""
    f, z = [], []
    for seed in range(6):
        t, Y = ambient_data(seed)
        est = ambient(t, Y, ["x", "dx"], lags_s=3.0)
        m = est.dominant(fmin=0.3, fmax=0.7)
        assert m is not None and abs(m.freq_hz - 0.5) < 0.01 and abs(m.damping - 0.06) < 0.02
        # the mode is valid, and no other pole is: their share is below the correlation estimate's
        # standard error (against the fit's residual alone, an order-7 fit made some look valid)
        assert m.validity >= VALID
        assert all(abs(x.freq_hz - 0.5) < 0.01 for x in est.modes if x.validity >= VALID and 0.1 <= x.freq_hz <= 2.0)
        f.append(m.freq_hz)
        z.append(m.damping)
    assert np.mean(f) == pytest.approx(0.5, rel=4e-3)
    assert np.mean(z) == pytest.approx(0.06, abs=6e-3)
    t, Y = ambient_data(0, T=20.0)
    assert "too short" in ambient(t, Y).note


def test_pencil_agrees_with_pydmd_on_the_same_data():
    """pydmd's DMD on the delay-embedded (Hankel) data finds the same poles."""
    pydmd = pytest.importorskip("pydmd", reason="pydmd is a test-only oracle: pip install -e '.[test]'")
    t, Y, spec, _ = two_mode_signals(0.01, seed=5)
    fs = 10.0
    tt = np.arange(0.0, 20.0, 1 / fs)
    Yr = np.column_stack([np.interp(tt, t, Y[:, c]) for c in range(3)])
    Yr = Yr - Yr.mean(axis=0)
    lam, _, order = matrix_pencil(Yr, 1 / fs, order=6)
    d = 60
    H = np.vstack([Yr[i:Yr.shape[0] - d + i + 1].T for i in range(d)])   # (3 d) x snapshots
    dmd = pydmd.DMD(svd_rank=6)
    dmd.fit(H)
    lam_dmd = np.log(dmd.eigs.astype(complex)) * fs
    for f, (z, _a) in spec.items():
        ours = lam[np.argmin(np.abs(lam.imag / (2 * np.pi) - f))]
        theirs = lam_dmd[np.argmin(np.abs(lam_dmd.imag / (2 * np.pi) - f))]
        assert abs(ours - theirs) / abs(theirs) < 2e-3
        assert -theirs.real / abs(theirs) == pytest.approx(z, abs=3e-3)


@pytest.mark.slow
def test_plant_ringdown_matches_the_linearization():
    """A small load pulse on paper70 (PSSs only): the mode meter on three tie flows and the speeds
    finds the linearization's inter-area mode within 1 % in frequency and 0.5 points in damping."""
    from plant.case import load_case
    from plant.linearize import classify_modes, linearize, modal_analysis
    from plant.scenario import load_scenario, make_event
    from plant.simulator import Simulator
    from plant.system import PowerSystem
    from area_controller.areas import load_areas

    ps = PowerSystem(load_case("paper70"))
    md = modal_analysis(linearize(ps), ps.gen_numbers)
    areas = load_areas("paper70-2areas", ps)
    gen_area = areas.area_of_gen()
    inter = [m for m in classify_modes(md, gen_area) if m.kind == "inter-area"]
    assert inter, "the linearization has no inter-area mode between A1 and A2"
    sc = dataclasses.replace(load_scenario("flat"), name="pulse", events=[
        make_event({"t": 0.1, "kind": "load_step", "bus": 1, "dP": 0.5}, "on"),
        make_event({"t": 0.2, "kind": "load_step", "bus": 1, "dP": -0.5}, "off")])
    rec = Simulator(ps, sc, step=0.005).run(25.0)
    Y = np.column_stack([rec.line("1-2").real, rec.line("9-8").real, rec.line("1-27").real, rec.omega()])
    est = ringdown(rec.t, Y, t_start=0.7)
    for m in inter:
        got = min(est.modes, key=lambda x: abs(x.freq_hz - m.freq_hz))
        assert got.freq_hz == pytest.approx(m.freq_hz, rel=0.01)
        assert got.damping == pytest.approx(m.damping, abs=0.005)
        assert got.validity >= VALID


def test_a_pole_whose_powers_overflow_gets_no_residue_and_spoils_no_other():
    """A spurious fast-growing pole (|z| = 1e3 over 400 samples overflows) used to turn the residue
    fit into NaN and the least squares into LinAlgError (a recorder died of it at the end of a run)."""
    from wams.modemeter import _residues

    k = np.arange(400)
    z0 = 0.99 * np.exp(1j * 0.2)
    Y = np.column_stack([(2.0 * z0 ** k).real, (0.5 * z0 ** k).real])
    R = _residues(np.array([z0, np.conj(z0), 1e3 + 0j]), Y)
    assert np.all(np.isfinite(R)) and np.allclose(R[2], 0.0)
    assert np.allclose(np.abs(R[0]), [1.0, 0.25], rtol=1e-9)


def test_an_ill_posed_window_gives_a_note_not_an_exception(monkeypatch):
    import wams.modemeter as mm

    def fail(*a, **k):
        raise np.linalg.LinAlgError("SVD did not converge")
    t, Y, _, _ = two_mode_signals(0.0)
    monkeypatch.setattr(mm.np.linalg, "svd", fail)
    est = ringdown(t, Y, ["a", "b", "c"])
    assert est.modes == [] and est.note.startswith("no fit: SVD did not converge")


@pytest.mark.parametrize("dt, t0", [(0.005, 0.005), (0.02, 0.005)])
def test_resampling_keeps_both_ends_of_a_window_that_ends_at_the_newest_sample(dt, t0):
    """The live view's case: the plant's rows (200/s) or the view's meter samples (50/s) stamped
    by rounding, the window the last 10 s, ending at the last sample. The last resampled point
    used to be the one before held flat (an arange dropped the filter grid's end to rounding): up
    to 3 % of the amplitude off, and the pencil fitted it with a spurious pole growing 340-fold a
    sample, whose powers overflowed."""
    t = np.round(t0 + np.arange(int(round(12 / dt))) * dt, 6)
    y = swing(t, 0.5, 0.02, 1.0)
    lo, hi = t[-1] - 10.0, t[-1]
    tt, Yr = resample(t, y[:, None], 10.0, lo, hi)
    assert tt[0] == pytest.approx(lo) and tt[-1] == pytest.approx(hi) and tt.size == 101
    assert np.abs(Yr[:, 0] - swing(tt, 0.5, 0.02, 1.0)).max() < 1e-3     # the filter at the ends: 4e-4
    est = ringdown(t, y[:, None], t_start=lo, t_end=hi)
    assert est.order == 3            # the swing (two poles) and the mean taken out (one)
    m = est.dominant()
    assert m.freq_hz == pytest.approx(0.5, rel=1e-5) and m.damping == pytest.approx(0.02, abs=1e-5)


def test_a_growing_pole_whose_powers_square_past_the_float_range_is_fitted_without_overflow():
    """|z| = 341 over 101 samples: z^100 ~ 1e253 is a float, its square is not (the columns' norm
    overflowed). Referred to the window's end, its column is bounded; its residue at the start is ~0
    and the others are exact."""
    from wams.modemeter import _residues

    k = np.arange(101)
    z0 = 0.99 * np.exp(1j * 0.3)
    spike = np.zeros(101)
    spike[-1] = 0.03                      # what the pole fits: a step at the last sample
    Y = np.column_stack([(2.0 * z0 ** k).real + spike, (0.5 * z0 ** k).real])
    R = _residues(np.array([z0, np.conj(z0), 341.0 + 0j]), Y)
    assert np.all(np.isfinite(R)) and abs(R[2, 0]) < 1e-200
    assert np.allclose(np.abs(R[0]), [1.0, 0.25], rtol=1e-6)


def test_channel_weights_change_the_fit_not_the_units():
    """Weights (a group of channels weighing as one) leave the amplitudes and shapes in each
    channel's unit; a weight that is not a positive number is refused."""
    t, Y, spec, ph = two_mode_signals(0.0)
    plain = ringdown(t, Y, ["a", "b", "c"])
    heavy = ringdown(t, Y, ["a", "b", "c"], weights=[1.0, 0.2, 0.2])
    for f, (z, a) in spec.items():
        m0 = min(plain.modes, key=lambda m: abs(m.freq_hz - f))
        m1 = min(heavy.modes, key=lambda m: abs(m.freq_hz - f))
        assert m1.freq_hz == pytest.approx(f, rel=1e-4) and m1.damping == pytest.approx(z, abs=1e-4)
        assert m1.amplitude == pytest.approx(m0.amplitude, rel=1e-3)
        assert np.allclose(m1.shape, m0.shape, atol=1e-3)
    for bad in ([1.0, 0.0, 1.0], [1.0, 1.0], [1.0, float("nan"), 1.0]):
        with pytest.raises(ValueError, match="weights"):
            ringdown(t, Y, ["a", "b", "c"], weights=bad)
