"""The whole PST 3.0 archive (../shared/cases/pst_archive, 46 data files as PST users have them):
each file runs at rest (flat scenario, speed deviation below 1e-7 pu over 1 s) or is refused with a
message naming what is unsupported, as PST itself refuses it where it does."""
from pathlib import Path

import numpy as np
import pytest

from plant.case import load_case
from plant.errors import GridMPCError
from plant.simulator import Simulator
from plant.system import PowerSystem
from tests.conftest import SHARED

ARCHIVE = SHARED / "cases" / "pst_archive"
FILES = sorted(p.name for p in ARCHIVE.glob("*.m")) if ARCHIVE.is_dir() else []

# the files refused, and what the message must name
REFUSED = {
    "d2a_vs.m": r"required table 'mac_con' is missing: without machines a file is a load-flow case, which PST's "
                r"s_simu refuses too",                                                       # as PST
    "datane.m": r"exciter of G2 \(IEEE DC1\): initial V_R = 5\.\d+ pu exceeds its upper limit",  # as PST
    "d_testdc.m": r"dcsp_con \(HVDC converters\) is not supported",
}
AT_REST_MIN = 42   # files of the archive that must run at rest
MOTOR_START = {"da3m9bst.m"}   # runs as PST runs it: a motor starts from standstill at t = 0


def _outcome(name: str):
    """None if the file runs at rest, "motor start" if it starts a motor from standstill (the rest
    of it at rest), else the refusal message; raises on anything else."""
    try:
        ps = PowerSystem(load_case(ARCHIVE / name))
    except GridMPCError as exc:
        return str(exc)
    # a starting motor's rotor flux turns at the slip frequency (60 Hz at standstill): the file's 2.5 ms step
    sim = Simulator(ps, None, step=0.0025 if ps.starting_motors else 0.01, monitor=[], record=True)
    rec = sim.run(1.0)
    if ps.starting_motors:
        assert np.all(np.isfinite(rec.x)) and [r["kind"] for r in sim.reports] == ["motor_start"], name
        return "motor start"
    dev = float(np.max(np.abs(rec.omega() - 1.0)))
    assert dev < 1e-7, f"{name}: speed deviation {dev:.3g} pu over 1 s of the flat scenario"
    return None


@pytest.mark.slow
def test_archive_runs_at_rest_or_is_refused_clearly():
    if not FILES:
        pytest.skip(f"{ARCHIVE} not available (the PST 3.0 archive of the shared folder)")
    import re

    at_rest, refused = [], {}
    for name in FILES:
        why = _outcome(name)
        if why == "motor start":
            assert name in MOTOR_START, f"{name} starts a motor unexpectedly"
            continue
        assert name not in MOTOR_START, f"{name}: {why}"
        if why is None:
            at_rest.append(name)
            assert name not in REFUSED, f"{name} now runs: take it out of REFUSED"
        else:
            refused[name] = why
            assert name in REFUSED, f"{name} refused unexpectedly: {why}"
            assert re.search(REFUSED[name], why), f"{name}: {why!r} does not match {REFUSED[name]!r}"
    assert len(FILES) == 46
    assert len(at_rest) >= AT_REST_MIN, (len(at_rest), sorted(refused))


# files whose sw_con PST itself cannot run (its y_switch stops: the faulted line is not in the file)
SW_CON_REFUSED = {"data16mt1d.m": "no line 1-2 in table 'line'", "data16mt1me.m": "no line 1-2 in table 'line'"}


@pytest.mark.slow
def test_archive_own_disturbances_run():
    """Every file that runs at rest also runs its own sw_con disturbance (PST's step schedule) through
    its last switching, or is refused as PST's y_switch refuses it."""
    if not FILES:
        pytest.skip(f"{ARCHIVE} not available (the PST 3.0 archive of the shared folder)")
    from plant.errors import CaseError, RunStopped
    from plant.pst_reader import read_pst_scenario

    ran, lost = 0, []
    for name in FILES:
        if name in REFUSED or name in MOTOR_START:   # the motor start's own run: test_motor_start_as_pst
            continue
        try:
            sc = read_pst_scenario(ARCHIVE / name)
        except CaseError as exc:
            assert name in SW_CON_REFUSED and SW_CON_REFUSED[name] in str(exc), (name, str(exc))
            continue
        if sc is None or not sc.events:
            continue
        ps = PowerSystem(load_case(ARCHIVE / name))
        sim = Simulator(ps, sc, pst_steps=True, monitor=[])
        last = max(e.t for e in sc.events)   # run to the first schedule row after it (a grid point)
        try:
            rec = sim.run(min([t for t, _h in sc.pst_steps if t > last + 1e-9] + [sc.duration]))
            assert np.all(np.isfinite(rec.x)), name
        except RunStopped as exc:   # a result, not a failure: the disturbance loses synchronism
            assert exc.t > min(e.t for e in sc.events), (name, str(exc))
            lost.append(name)
        ran += 1
    assert ran >= 28 and len(lost) <= 3, (ran, lost)   # d19jlm loses synchronism under its fault


def test_motor_start_as_pst():
    """da3m9bst.m: motor 1 starts from standstill at t = 0 on the file's own step schedule; speeds,
    slips and the motor buses' voltages equal PST 3.0's own run (Octave, tests/data) to 1e-9 up to
    the file's fault at 2 s, and the rest of the system starts at rest. (From the fault's last step
    on, PST 3's corrector takes the next interval's network by sample index, the project PST 4's by
    time: the runs part there, as on every file.)"""
    if not (ARCHIVE / "da3m9bst.m").is_file():
        pytest.skip(f"{ARCHIVE / 'da3m9bst.m'} not available (the PST 3.0 archive of the shared folder)")
    from plant.errors import CaseError
    from plant.linearize import linearize
    from plant.pst_reader import read_pst_scenario
    from tests.conftest import read_table

    ps = PowerSystem(load_case(ARCHIVE / "da3m9bst.m"))
    assert ps.starting_motors == ["MOT1"] and ps.rest_residual()[0] < 1e-9
    ref = read_table("pst_da3m9bst_start.csv")
    sim = Simulator(ps, read_pst_scenario(ARCHIVE / "da3m9bst.m"), pst_steps=True, monitor=[])
    rec = sim.run(1.995)
    k = np.searchsorted(rec.t, ref["t_s"] - 1e-9)
    assert np.max(np.abs(rec.t[k] - ref["t_s"])) < 1e-9
    xm = rec.x[k][:, ps.slices["mot"]]
    w = rec.omega()[k]
    V = np.abs(rec.V[k])
    for j in range(3):
        assert np.max(np.abs(w[:, j] - ref[f"spd_g{j + 1}_pu"])) < 1e-9
    for j in range(2):
        assert np.max(np.abs(xm[:, 4 + j] - ref[f"slip_m{j + 1}"])) < 1e-9
    for b in (7, 9):
        assert np.max(np.abs(V[:, ps.bus_idx[b]] - ref[f"Vmag_bus{b}_pu"])) < 1e-9
    assert ref["slip_m1"][0] == 1.0 and ref["slip_m1"][-1] < 0.02      # it did start
    with pytest.raises(CaseError, match="MOT1 starts from standstill .*no linear model"):
        linearize(ps)


def test_load_flow_case_as_pst(tmp_path):
    """d2a_vs.m (no machines, a voltage-stability load-flow case: PST's s_simu refuses it, its
    loadflow and vsdemo read it): `gridmpc powerflow` solves it as PST 3.0's loadflow does in Octave
    (tests/data), bus voltages, angles, generation and both ends' line flows to 1e-9."""
    if not (ARCHIVE / "d2a_vs.m").is_file():
        pytest.skip(f"{ARCHIVE / 'd2a_vs.m'} not available (the PST 3.0 archive of the shared folder)")
    from gridmpc.cli import main
    from tests.conftest import read_table

    assert main(["powerflow", "--case", str(ARCHIVE / "d2a_vs.m"), "--out", str(tmp_path)]) == 0
    got = {n: np.genfromtxt(tmp_path / f"{n}.csv", delimiter=",", names=True) for n in ("buses", "lines")}
    ref_b, ref_l = read_table("pst_lf_d2a_vs_bus.csv"), read_table("pst_lf_d2a_vs_lines.csv")
    assert np.array_equal(got["buses"]["bus"], ref_b["bus"])
    for a, b in (("V_pu", "V_pu"), ("Pg_pu", "Pg_pu"), ("Qg_pu", "Qg_pu")):
        assert np.max(np.abs(got["buses"][a] - ref_b[b])) < 1e-9, a
    assert np.max(np.abs(got["buses"]["angle_deg"] - ref_b["angle_deg"])) < 1e-8
    for c in ("P_from_pu", "Q_from_pu", "P_to_pu", "Q_to_pu"):
        assert np.max(np.abs(got["lines"][c] - ref_l[c])) < 1e-9, c
