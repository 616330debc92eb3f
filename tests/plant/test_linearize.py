"""Small-signal model: PST's inter-area modes, and agreement with the nonlinear simulation."""
import numpy as np
import pytest

from plant.linearize import heun_step_limit, linearize, modal_analysis
from plant.simulator import Simulator

# PST svm_mgen on data16m (PST 4.0.1 code, Octave); shared/reference/pst/inter_area_modes.csv
PST_MODES = {
    "pss": [(0.4385, 0.05083), (0.5109, 0.02466), (0.6885, 0.03412), (0.7912, 0.03369)],
    "nopss": [(0.3946, 0.00478), (0.5091, 0.02193), (0.6535, 0.01782), (0.7911, 0.03370)],
}


@pytest.mark.parametrize("which", ["pss", "nopss"])
def test_inter_area_modes_match_pst(request, which):
    ps = request.getfixturevalue("ps16" if which == "pss" else "ps16_nopss")
    lm = linearize(ps)
    assert lm.n == (124 if which == "pss" else 121)      # PST's state counts
    md = modal_analysis(lm, ps.gen_numbers)
    em = md.electromechanical()
    for f, z in PST_MODES[which]:
        k = em[np.argmin(np.abs(md.freq_hz[em] - f))]
        assert abs(md.freq_hz[k] - f) / f < 0.005
        assert abs(md.damping[k] - z) < 0.002


def test_unstable_local_mode_without_pss(ps16_nopss):
    """PST: without the G9 PSS a 1.19 Hz local mode is unstable (zeta -1.31 %)."""
    md = modal_analysis(linearize(ps16_nopss), ps16_nopss.gen_numbers)
    k = np.argmax(md.eigenvalues.real * (md.eigenvalues.imag > 0))
    assert md.freq_hz[k] == pytest.approx(1.194, abs=0.005)
    assert md.damping[k] == pytest.approx(-0.0131, abs=0.001)
    assert 9 in md.dominant_generators(k)


def test_linear_model_predicts_small_step(ps16):
    """A 0.005 pu step on G1's exciter input: linear and nonlinear speed responses agree."""
    outs = [f"omega_G{g}" for g in range(1, 17)] + ["P_9_8"]
    lm = linearize(ps16, inputs=["exc_G1"], outputs=outs)
    du = 0.005
    sim = Simulator(ps16, None, step=0.005)
    sim.set_inputs({"exc_G1": du})
    rec = sim.run(5.0)
    t = rec.t
    y_lin = lm.simulate_step(np.array([du]), t)
    dw_nl = rec.omega() - 1.0
    dw_lin = y_lin[:, :16]
    scale = np.max(np.abs(dw_nl))
    assert scale > 1e-6
    assert np.max(np.abs(dw_nl - dw_lin)) < 0.03 * scale
    dp_nl = rec.line("9-8").real - lm.y0[16]
    assert np.max(np.abs(dp_nl - y_lin[:, 16])) < 0.03 * np.max(np.abs(dp_nl))


def test_heun_step_limit():
    """Known boundaries of Heun's region |1 + z + z^2/2| <= 1: z = -2 on the real axis; on a ray
    the amplification is 1 at the limit and above 1 just beyond it; neutral modes do not limit."""
    from plant.linearize import heun_step_limit

    h, lam = heun_step_limit(np.array([-128.0, -0.5 + 3j, 0.0, 1e-9 + 4j]))
    assert h == pytest.approx(2 / 128, rel=1e-9) and lam == -128
    lam = -1.0 + 50j                                   # lightly damped and fast: a small limit
    h, _ = heun_step_limit(np.array([lam]))
    amp = lambda hh: abs(1 + hh * lam + (hh * lam) ** 2 / 2)   # noqa: E731
    assert amp(h) == pytest.approx(1.0, abs=1e-9) and amp(1.01 * h) > 1 and amp(0.99 * h) < 1
    assert 0.005 < h < 0.02
    assert heun_step_limit(np.array([0.0, 2j]))[0] == float("inf")


def test_divergence_beyond_the_step_limit_is_explained(tmp_path, capsys, caplog):
    """paper70 on uniform 20 ms steps diverges (its fast exciters: -128 s^-1, limit 15.6 ms); the
    command warns that the step is above the case's max_step, and when the run fails says why
    instead of only reporting the failed network solution."""
    from gridmpc.cli import main

    rc = main(["simulate", "--case", "paper70", "--scenario", "fault-bus1", "--step", "0.02",
               "--duration", "5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert "above case paper70's max_step 0.01 s" in caplog.text
    assert rc == 2 and "beyond Heun's stability limit for this case, 0.01559 s" in err
    assert "-128.3" in err


def test_case_max_step_is_inside_the_stability_limit(ps70):
    """paper70 declares max_step = 10 ms: with margin inside Heun's limit of its eigenvalues, and
    above every step of PST's schedule that it caps nothing it need not."""
    h_lim, _ = heun_step_limit(np.linalg.eigvals(linearize(ps70).A))
    cap = ps70.case.option("max_step")
    assert cap == 0.01 and cap <= 0.8 * h_lim


def test_pst_steps_are_capped_by_the_case(tmp_path):
    """With --pst-steps, paper70 runs PST's schedule with the 20 ms interval cut to 10 ms steps, and
    stays stable (it diverged at 3.9 s before the cap)."""
    from gridmpc.cli import main
    import json

    rc = main(["simulate", "--case", "paper70", "--scenario", "fault-bus1", "--pst-steps",
               "--duration", "6", "--no-plot", "--out", str(tmp_path / "o")])
    assert rc == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["settings"]["case_max_step_s"] == 0.01
    # 0-0.1: 10 steps, 0.1-0.15: 9 (PST's floor), 0.15-0.2: 10, 0.2-0.5: 60, 0.5-1: 50,
    # 1-6: 500 (PST's 20 ms would give 250)
    assert s["steps"] == 10 + 9 + 10 + 60 + 50 + 500
    assert s["max_speed_deviation_pu"] < 0.01
    from plant import jit

    if jit.enabled():       # the compiled step did nearly all of it (the fields' ceilings: the rest)
        cs = s["compiled_step"]
        assert cs["steps"] + cs["numpy_steps"] == s["steps"] and cs["numpy_steps"] < 0.1 * s["steps"]
        assert set(cs["handed_back"]) <= set(jit.REASONS.values())
