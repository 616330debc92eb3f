"""A child process of ``gridmpc launch`` that refuses its configuration at start: its error line
reaches the console, and the launch stops (it does not wait for the startup timeout)."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.bus


def test_a_child_configuration_error_stops_the_launch_with_its_line(tmp_path):
    # the 5-area configuration with the boundary estimator: only building a controller finds that its
    # boundary PMUs cannot observe the neighbour equivalents (the launcher's own check does not build them)
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "gridmpc.cli", "launch", "-q", "--areas", "paper70-5areas",
                        "--duration", "1", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("launch: ")]
    assert lines and all(" exited with code 2: error: area " in ln for ln in lines), p.stderr
    assert "use the 'coi' estimator" in lines[0] and "did not join" not in p.stderr
    import json

    rep = json.loads((out / "launcher.json").read_text())
    assert rep["rc"] == 2
    # everything the launcher started was ended: no process left running
    assert all(v["exit"] is not None for v in rep["processes"].values())
