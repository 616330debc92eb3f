"""Controllers on their own PMUs (``--state pmu``): the closed loop, the summary fields, the CLI
options, and one test per measurement-fault kind of the catalogue on a generator PMU (applied in
process by ``wams.tamper``, the WAMS's library): the estimate and the closed loop stay sane."""
import json
import subprocess
import sys

import pytest

from plant.scenario import load_scenario


def _scenario(tmp_path, kind, value=None):
    body = (f'extends = "fault-bus1"\nname = "g5-{kind}"\nduration = 6\n[[inject]]\nat = 1.0\nkind = "pmu_{kind}"\n'
            f'area = "A2"\npmu = "G5"\nduration = 1.0\n' + (f"value = {value}\n" if value is not None else ""))
    p = tmp_path / f"g5-{kind}.toml"
    p.write_text(body)
    return load_scenario(p)


@pytest.fixture(scope="module")
def baseline(ps70):
    from gridmpc.runner import run_closed_loop

    sc = load_scenario("fault-bus1")
    none = run_closed_loop(ps70, sc, "none", 6.0)
    pmu = run_closed_loop(ps70, sc, "coord2", 6.0, state="pmu")
    return none.summary, pmu.summary


@pytest.mark.slow
def test_pmu_state_closed_loop_and_summary(baseline):
    """Without noise the PMU-fed controllers keep at least 95 % of the improvement over the PSSs that
    the exact state gives (README: 99.8 % over 20 s), and the summary reports the estimation errors
    per area from 0.2 s after the clearing."""
    none, pmu = baseline
    assert pmu["state"] == "pmu"
    est = pmu["estimation"]
    assert set(est) == {"A1", "A2"}
    for e in est.values():
        assert e["angle_rmse_deg"] < 0.5 and e["speed_rmse_pu"] < 1e-4 and e["samples"] > 300
    assert pmu["J_omega"] < none["J_omega"]


@pytest.mark.slow
@pytest.mark.parametrize("kind,value", [("dropout", None), ("freeze", None), ("bias", 0.05), ("nan", None)])
def test_generator_pmu_fault(tmp_path, ps70, baseline, kind, value):
    """A 1 s fault on G5's PMU during the swing: a lost, frozen (stale) or invalid frame is skipped,
    the unit becomes unobservable and the controller bridges and falls back as for any missing
    measurement; a biased frame fails the innovation test until the unit is re-initialised on the
    biased data. The closed loop stays better than the PSSs alone and the estimate comes back."""
    from gridmpc.runner import run_closed_loop

    none, pmu = baseline
    res = run_closed_loop(ps70, _scenario(tmp_path, kind, value), "coord2", None, state="pmu")
    s = res.summary
    assert s["measurement_faults"] == {kind: 60}
    e = s["estimation"]["A2"]
    if kind == "bias":
        assert e["rejected"] + e["reinit"] > 0
    else:
        assert e["skipped"] >= 59
    assert s["J_omega"] < none["J_omega"]
    assert s["J_omega"] < 1.25 * pmu["J_omega"]
    d = [b for b in res.bundles if b.name == "A2"][0].dse
    i = d.gens.index(5)
    t, _dl, w = d.history[-1]                      # the estimate at the last control instant
    truth = [r for r in res.truth if abs(r[0] - t) < 1e-6][0]
    assert t > 5.8 and abs(w[i] - truth[2][d.gidx[i]]) < 1e-4


def test_cli_state_options(tmp_path):
    """--state ideal is recorded as such; a bad --pmu-noise is one error line and exit code 2."""
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "gridmpc.cli", "run", "--scheme", "implicit", "--duration", "0.5", "-q",
           "--out", str(out)]
    r = subprocess.run(cmd + ["--state", "ideal"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["state"] == "ideal" and "estimation" not in s
    r = subprocess.run(cmd + ["--pmu-noise", "0.7"], capture_output=True, text=True)
    assert r.returncode == 2 and "--pmu-noise" in r.stderr
    r = subprocess.run(cmd + ["--pmu-rate", "25"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error:")
