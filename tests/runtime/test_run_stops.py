"""A run the grid ends before its end time (gridmpc.stops): gridmpc simulate, run, compare and launch
exit with the stop's own code (7 a loss of synchronism or an island, 8 the model's stop), say why in
one line, and keep the record up to the stop with the reason and time in summary.json."""
from __future__ import annotations

import json

import pytest

from gridmpc.cli import main
from gridmpc.results import read_csv
from gridmpc.stops import EXIT_GRID_STOP, EXIT_MODEL_STOP, exit_code, parse_stop_note, stop_note
from plant.errors import RunStopped

# a 0.3 s fault at bus 29, beside G9's step-up: G9 slips a pole at 0.467 s (tests/plant/test_n1.py)
LONG_FAULT = ('name = "long-fault-29"\nduration = 2.0\n'
              '[[events]]\nt = 0.1\nkind = "fault"\nbus = 29\n'
              '[[events]]\nt = 0.4\nkind = "clear_fault"\nbus = 29\n')


@pytest.fixture
def long_fault(tmp_path):
    p = tmp_path / "long29.toml"
    p.write_text(LONG_FAULT)
    return str(p)


def _check_record(d, duration=2.0):
    """summary.json's stopped (G9, 0.45-0.5 s), the time series up to the stop."""
    s = json.loads((d / "summary.json").read_text())
    st = s["stopped"]
    assert st["kind"] == "loss_of_synchronism" and st["machines"] == ["G9"] and 0.45 < st["t"] < 0.5
    assert st["message"].startswith(f"loss of synchronism at t = {st['t']:.3f} s: G9 (rotor angle more than 180")
    ts = read_csv(d / "timeseries.csv")
    assert ts["t"][-1] == pytest.approx(st["t"], abs=1e-6)      # the sample at the stop is the last one
    assert s["duration_requested_s"] == duration
    return s, ts


def test_stop_codes_and_notes():
    los = RunStopped("loss_of_synchronism", 2.61, "loss of synchronism at t = 2.610 s: G1-G13 (...)",
                     {"machines": [f"G{i}" for i in range(1, 14)], "criterion": "..."})
    sw = RunStopped("pst_load_switch", 0.1, "bus 26: non-conforming load switches model ...", {"bus": 26})
    assert (exit_code(None), exit_code(los), exit_code(sw)) == (0, EXIT_GRID_STOP, EXIT_MODEL_STOP) == (0, 7, 8)
    assert exit_code(RunStopped("island", 1.0, "x")) == 7 and exit_code(RunStopped("network", 1.0, "x")) == 8
    for stop in (los, sw):
        back = parse_stop_note(stop_note(stop))
        assert back["kind"] == stop.kind and back["t"] == pytest.approx(stop.t) and back["message"] == str(stop)
    assert parse_stop_note(stop_note(los))["machines"] == los.info["machines"]
    assert parse_stop_note(stop_note(sw))["bus"] == 26
    assert parse_stop_note("t=1.00: A1 silent") is None and parse_stop_note("") is None


def test_run_and_simulate_stop_cleanly_at_a_loss_of_synchronism(tmp_path, capsys, long_fault):
    rc = main(["run", "--scheme", "none", "--scenario", long_fault, "--duration", "2", "--out",
               str(tmp_path / "run"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 7
    assert len(err) == 1 and err[0].startswith("none: stopped at t = 0.467 of 2 s: loss of synchronism at t = 0.467 s: G9")
    assert "(exit code 7); results up to the stop in" in err[0]
    s, _ = _check_record(tmp_path / "run")
    assert s["duration_s"] == pytest.approx(s["stopped"]["t"]) and s["J_omega"] > 0
    assert (tmp_path / "run" / "response.png").is_file()
    assert main(["report", str(tmp_path / "run")]) == 0
    assert "stopped</td><td>at t = 0.467 s of 2 s: loss of synchronism" in (tmp_path / "run" / "report.html").read_text()
    rc = main(["simulate", "--case", "paper70", "--scenario", long_fault, "--step", "0.005", "--out",
               str(tmp_path / "sim"), "--no-plot"])
    assert rc == 7 and "(exit code 7)" in capsys.readouterr().err
    _check_record(tmp_path / "sim")


def test_run_says_when_the_model_stops(tmp_path, capsys):
    """paper70 with PST's low-voltage load switch: PST's standard fault on 15-16 makes bus 21's load
    flip between its two models and the network solution fail at 0.117 s (PST stops there too);
    exit 8, the record up to the stop."""
    case = tmp_path / "p70pst.toml"
    case.write_text('[case]\nname = "paper70-pst-loads"\nextends = "paper70"\n[options]\nlv_load = "pst"\n')
    sc = tmp_path / "n1.toml"
    sc.write_text('name = "n1-15-16"\nduration = 1.0\n'
                  '[[events]]\nt = 0.10\nkind = "fault"\nbus = 15\n'
                  '[[events]]\nt = 0.15\nkind = "open_line_end"\nline = [15, 16]\nbus = 15\n'
                  '[[events]]\nt = 0.20\nkind = "trip_line"\nline = [15, 16]\n')
    rc = main(["run", "--case", str(case), "--scheme", "none", "--scenario", str(sc), "--duration", "1",
               "--out", str(tmp_path / "r"), "-q"])
    err = capsys.readouterr().err
    assert rc == 8 and "stopped at t = 0.117 of 1 s: bus 21: non-conforming load switches model at 0.5 pu" in err
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["stopped"]["kind"] == "pst_load_switch" and s["stopped"]["bus"] == 21
    assert read_csv(tmp_path / "r" / "timeseries.csv")["t"][-1] <= s["stopped"]["t"] + 1e-9


def test_compare_marks_the_stopped_schemes(tmp_path, capsys, long_fault, monkeypatch):
    """Every scheme's run is kept; the table says which stopped, when and why, with J to the stop
    and no improvement; one console line per stopped scheme; exit 7."""
    import gridmpc.commands as commands

    monkeypatch.setattr(commands, "SCHEMES", ("none", "central"))
    rc = main(["compare", "--scenario", long_fault, "--duration", "2", "--out", str(tmp_path / "c"), "-q"])
    captured = capsys.readouterr()
    assert rc == 7
    lines = [ln for ln in captured.err.splitlines() if "stopped at t =" in ln]
    assert [ln.split(":")[0] for ln in lines] == ["none", "central"]
    md = (tmp_path / "c" / "comparison.md").read_text()
    for k in ("none", "central"):
        _check_record(tmp_path / "c" / k)
        row = next(r for r in md.splitlines() if r.startswith(f"| {k} |"))
        assert "(to the stop)" in row and "| - | stopped at 0.47 s: loss of synchronism (G9) |" in row
    csv = (tmp_path / "c" / "comparison.csv").read_text().splitlines()
    assert csv[0].endswith(",stopped") and csv[1].endswith('"stopped at 0.47 s: loss of synchronism (G9)"')


@pytest.mark.bus
@pytest.mark.slow
def test_launch_stops_cleanly_at_a_loss_of_synchronism(tmp_path, capsys, long_fault):
    """The plant process exits 7 and says why in its last Status note; the WAMS, the controller and
    the recorder end on its stop tick as at the end of a run (exit 0, none died); the record up to the
    stop, with summary.json's stopped, rc 7."""
    rc = main(["launch", "--scheme", "central", "--scenario", long_fault, "--duration", "2",
               "--startup-s", "300", "--timeout-s", "60", "--out", str(tmp_path / "l"), "-q"])
    err = capsys.readouterr().err
    assert rc == 7 and "central: stopped at t = 0.467 of 2 s: loss of synchronism at t = 0.467 s: G9" in err
    s, _ = _check_record(tmp_path / "l")
    assert s["rc"] == 7 and s["complete"] is True and s["died"] == [] and not s["degraded"]
    ends = s["process_ends"]
    assert ends["plant"]["exit"] == 7 and all(e["exit"] == 0 for n, e in ends.items() if n != "plant")
    lj = json.loads((tmp_path / "l" / "launcher.json").read_text())
    assert lj["rc"] == 7
