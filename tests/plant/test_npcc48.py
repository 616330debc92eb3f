"""The npcc48 case (plant/cases/npcc48.toml, from PST's datanp48.m): structure, PST's own least-damped
mode, the PST file it was written from, and its area configurations."""
from pathlib import Path

import numpy as np
import pytest

from plant.case import load_case
from plant.linearize import linearize, modal_analysis
from plant.system import PowerSystem

ARCHIVE = Path(__file__).resolve().parents[2].parent / "shared" / "cases" / "pst_archive" / "datanp48.m"
if not ARCHIVE.exists():
    ARCHIVE = Path("/work/shared/cases/pst_archive/datanp48.m")


@pytest.fixture(scope="module")
def ps48():
    return PowerSystem(load_case("npcc48"))


def test_structure(ps48):
    c = ps48.case
    assert c.n("bus") == 140 and c.n("machine") == 48
    assert c.n("exciter_dc") == 24 and c.n("pss") == 0 and c.n("governor") == 0 and c.n("tcsc") == 0
    assert int(np.sum(ps48.mac.kind == 0)) == 21                  # classical machines
    # one supplementary input per exciter, none on a classical machine
    exc = [n for n in ps48.input_names if n.startswith("exc_")]
    assert len(exc) == 24 == len(ps48.input_names)
    classical = {int(g) for g, k in zip(ps48.gen_numbers, ps48.mac.kind) if k == 0}
    assert not classical & {int(n[5:]) for n in exc}


def test_least_damped_mode_is_psts(ps48):
    """PST (small signal, svm_mgen) finds the least-damped electromechanical mode of datanp48 at
    0.606 Hz with 1.08 % damping, New England units 1-9 against units 27-30 (issue 13)."""
    md = modal_analysis(linearize(ps48), ps48.gen_numbers)
    em = md.electromechanical(0.1, 2.0)
    k = min(em, key=lambda i: md.damping[i])
    assert md.freq_hz[k] == pytest.approx(0.606, abs=0.0015)
    assert md.damping[k] == pytest.approx(0.0108, abs=0.0002)
    sh = np.abs(md.speed_shape(k))
    gens = [int(g) for g in ps48.gen_numbers]
    big = {gens[i] for i in np.flatnonzero(sh > 0.3 * sh.max())}
    assert big <= set(range(1, 10)) | {27, 28, 29, 30} and {27, 28} & big and {5} & big


@pytest.mark.skipif(not ARCHIVE.exists(), reason="needs datanp48.m of the PST 3.0 archive (../shared/cases/pst_archive)")
def test_the_case_is_the_pst_file(tmp_path):
    """tools/npcc48_case.py, run again on the archive's file, writes the shipped case."""
    import subprocess
    import sys

    out = tmp_path / "npcc48.toml"
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, str(root / "tools" / "npcc48_case.py"), str(ARCHIVE), str(out)], check=True,
                   capture_output=True)
    assert out.read_text() == (root / "plant" / "cases" / "npcc48.toml").read_text()


@pytest.mark.parametrize("name, n", [("npcc48-5areas", 5), ("npcc48-10areas", 10)])
def test_area_configurations(ps48, name, n):
    from area_controller.areas import config_estimator, load_areas

    A = load_areas(name, ps48)
    assert len(A.areas) == n
    assert sorted(g for a in A.areas for g in a.generators) == sorted(int(g) for g in ps48.gen_numbers)
    assert all(any(i.startswith("exc_") for i in a.inputs) for a in A.areas)     # every area has inputs
    assert config_estimator(name) == "coi"
