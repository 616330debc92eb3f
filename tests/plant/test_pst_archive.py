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
    "d2a_vs.m": r"required table 'mac_con' is missing",                       # a load-flow case only
    "datane.m": r"exciter of G2 \(IEEE DC1\): initial V_R = 5\.\d+ pu exceeds its upper limit",  # as PST
    "d_testdc.m": r"dcsp_con \(HVDC converters\) is not supported",
    "da3m9bst.m": r"motor 1 starts from standstill .*a motor-starting case does not start at rest",
}
AT_REST_MIN = 42   # files of the archive that must run at rest


def _outcome(name: str):
    """None if the file runs at rest, else the refusal message; raises on anything else."""
    try:
        ps = PowerSystem(load_case(ARCHIVE / name))
    except GridMPCError as exc:
        return str(exc)
    sim = Simulator(ps, None, step=0.01, monitor=[], record=True)
    rec = sim.run(1.0)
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
        if name in REFUSED:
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
