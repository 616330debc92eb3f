"""gridmpc simulate/modes on any case: PST files with their own monitored lines (lmon_con) or
--monitor, their own disturbance (--scenario sw_con), every machine in timeseries.csv, and a start
away from rest refused with one error line."""
import json

import numpy as np
import pytest

from gridmpc.cli import main
from gridmpc.results import read_csv
from tests.conftest import SHARED

# two machines, generation at bus 3 without one (kept as a negative load), lines 2 and 3 monitored
# (lmon_con), a line-to-ground fault at bus 2 on line 2-3 (z0 = 0.02, z2 = 0.05)
CASE = """\
bus = [1 1.02 0 0   0 0   0   0 0 1;
       2 1.0  0 0   0 1.2 0.3 0 0 3;
       3 1.01 0 0.5 0 0   0   0 0 2;
       4 1.0  0 0.3 0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02;
        3 2 0.01 0.08 0.0;
        4 2 0.0 0.05 0.0];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5;
           2 4 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 4];
lmon_con = [2 3];
sw_con = [0    0 0 0    0    0 0.01;
          0.1  2 3 0.02 0.05 1 0.005;
          0.15 0 0 0    0    0 0.005;
          0.2  0 0 0    0    0 0.01;
          1.0  0 0 0    0    0 0];
"""


def test_simulate_pst_file_with_its_monitored_lines_and_disturbance(tmp_path, capsys):
    case = tmp_path / "tiny2.m"
    case.write_text(CASE)
    out = tmp_path / "o"
    assert main(["simulate", "--case", str(case), "--scenario", "sw_con", "--pst-steps", "--out", str(out)]) == 0
    ts = read_csv(out / "timeseries.csv")
    for c in ("omega_G1", "omega_G2", "delta_G1", "delta_G2", "P_3_2", "Q_3_2", "P_4_2", "Q_4_2", "V_3", "V_2"):
        assert c in ts, c
    s = json.loads((out / "summary.json").read_text())
    assert s["monitored_lines"] == ["3-2", "4-2"]
    assert s["events"][0]["t"] == pytest.approx(0.1)
    assert (out / "response.png").exists()
    # the fault moved the machines; before it they were at rest
    pre = ts["t"] < 0.1
    assert np.max(np.abs(ts["omega_G1"][pre] - 1)) < 1e-9 and np.max(np.abs(ts["omega_G1"] - 1)) > 1e-5
    out2 = tmp_path / "o2"
    assert main(["simulate", "--case", str(case), "--monitor", "1-2, 2-4", "--duration", "0.2", "--no-plot",
                 "--out", str(out2)]) == 0
    ts = read_csv(out2 / "timeseries.csv")
    assert "P_1_2" in ts and "P_2_4" in ts and "P_3_2" not in ts
    assert np.max(np.abs(ts["omega_G2"] - 1)) < 1e-9       # flat: at rest
    capsys.readouterr()


def test_simulate_refuses_unknown_lines_and_starts_away_from_rest(tmp_path, capsys):
    case = tmp_path / "tiny2.m"
    case.write_text(CASE)
    assert main(["simulate", "--case", str(case), "--monitor", "1-21", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "monitored line 1-21: no such line in case tiny2" in err[0]
    bad = tmp_path / "bad.m"   # a governor whose P_m0 exceeds its limit: PST's tg stops
    bad.write_text(CASE + "tg_con = [1 2 1 20 0.1 0.04 6 0 -2.4 1.2];\n")
    assert main(["simulate", "--case", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "governor of G2: initial P_m = 0.3 pu (machine base) is above its upper limit" in err[0]


def test_modes_on_a_pst_file(tmp_path, capsys):
    case = tmp_path / "tiny2.m"
    case.write_text(CASE)
    assert main(["modes", "--case", str(case), "--out", str(tmp_path / "m")]) == 0
    rows = (tmp_path / "m" / "modes.csv").read_text().splitlines()
    assert len(rows) > 5
    capsys.readouterr()


@pytest.mark.slow
def test_simulate_datanp48_own_disturbance(tmp_path, capsys):
    path = SHARED / "cases" / "pst_archive" / "datanp48.m"
    if not path.exists():
        pytest.skip(f"{path} not available (the PST 3.0 archive of the shared folder)")
    out = tmp_path / "np48"
    assert main(["simulate", "--case", str(path), "--scenario", "sw_con", "--pst-steps", "--duration", "1",
                 "--no-plot", "--out", str(out)]) == 0
    ts = read_csv(out / "timeseries.csv")
    assert sum(c.startswith("omega_G") for c in ts) == 48 and sum(c.startswith("delta_G") for c in ts) == 48
    assert np.max(np.abs(ts["omega_G1"][ts["t"] < 0.1] - 1)) < 1e-9
    capsys.readouterr()
