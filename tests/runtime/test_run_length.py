"""A run's length does not change what happened before its end: the in-process closed loop of 5 s
and of 20 s agree over their first 5 s (the same samples, the same numbers).

The one sample that can differ is the last one of the short run, at t = 5 s itself: a control
instant at which the long run applies a new command and the short one, which ends there, does
not. The states at that instant are the same; what the inputs drive without delay (the inputs, and
through the exciter and TCSC inputs the network's powers) is the value before the switch in the
short run and after it in the long one. The test checks every column before 5 s and the states
at 5 s."""
import numpy as np
import pytest

from plant.scenario import load_scenario


@pytest.mark.slow
@pytest.mark.parametrize("state", ["ideal", "pmu"])
def test_a_5_s_and_a_20_s_run_agree_over_their_first_5_s(ps70, state):
    from gridmpc.results import timeseries_table
    from gridmpc.runner import run_closed_loop

    sc = load_scenario("fault-bus1")
    out = {}
    for T in (5.0, 20.0):
        res = run_closed_loop(ps70, sc, "coord2", T, state=state)
        out[T] = timeseries_table(ps70, res.rec, with_inputs=True)
    cols, short = out[5.0]
    cols20, long_ = out[20.0]
    assert cols == cols20
    n = short.shape[0]
    assert short[-1, 0] == pytest.approx(5.0, abs=1e-12)
    np.testing.assert_array_equal(long_[:n, 0], short[:, 0])       # the same sampling instants
    before = short[:, 0] < 5.0 - 1e-9
    for i, c in enumerate(cols):
        np.testing.assert_allclose(short[before, i], long_[:n][before, i], rtol=0, atol=1e-12, err_msg=c)
    states = [i for i, c in enumerate(cols) if c.startswith(("omega_", "delta_"))]
    np.testing.assert_allclose(short[-1, states], long_[n - 1, states], rtol=0, atol=1e-12)
    # the long run acts at 5 s (so the last sample of the short run is a switching instant)
    u = [i for i, c in enumerate(cols) if c.startswith("u_")]
    assert np.any(long_[n - 1, u] != long_[n - 2, u])
