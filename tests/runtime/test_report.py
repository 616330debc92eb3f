"""gridmpc report: a self-contained HTML page for a run and a comparison; bad folders refused."""
import json
import re

import pytest

from gridmpc.cli import main
from gridmpc.commands import write_run
from gridmpc.report import write_comparison
from gridmpc.run_report import write_report
from gridmpc.runner import run_closed_loop
from plant.scenario import load_scenario


@pytest.fixture(scope="module")
def two_runs(ps70):
    sc = load_scenario("fault-bus1")
    return {k: run_closed_loop(ps70, sc, k, 4.0) for k in ("none", "central")}


def _images(text):
    return re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)


def test_report_of_a_run_embeds_its_figures_and_tables(tmp_path, two_runs):
    write_run(tmp_path, two_runs["central"])
    path = write_report(tmp_path)
    text = path.read_text()
    imgs = _images(text)
    assert len(imgs) == 3 and all(len(b) > 1000 for _, b in imgs)     # response, faults and events, modes
    assert "src=\"http" not in text and "<script" not in text          # self-contained
    for head in ("Modes after each disturbance", "Injected faults and what each did", "QP and latency statistics"):
        assert head in text
    s = json.loads((tmp_path / "summary.json").read_text())
    assert f"{s['J_omega']:.4g}" in text
    for png in ("response.png", "inputs.png", "modes.png", "faults.png"):
        assert (tmp_path / png).stat().st_size > 1000


def test_report_of_a_comparison(tmp_path, two_runs):
    for k, r in two_runs.items():
        write_run(tmp_path / k, r)
    write_comparison(tmp_path, two_runs)
    text = write_report(tmp_path).read_text()
    alts = [a for a, _ in _images(text)]
    assert "measured inter-area modes" in alts and sum("response" in a or "speeds" in a for a in alts) == 2
    assert "scheme none" in text and "scheme central" in text


def test_report_refuses_what_is_not_a_finished_run(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err
    (tmp_path / "summary.json").write_text("{not json")
    (tmp_path / "timeseries.csv").write_text("t,P_1_2\n")
    assert main(["report", str(tmp_path)]) == 2
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert main(["report", str(tmp_path), "--threshold", "5"]) == 2


def test_the_report_shows_an_ambient_estimate_when_the_summary_has_one():
    from gridmpc.run_report import _modes_html

    entry = {"signal": "P_1_2", "t_start": 0.0, "t_end": 320.0, "freq_hz": 0.5036, "damping": 0.0616,
             "amplitude": 7.0, "validity": 0.75, "window": "ambient"}
    text = _modes_html({"modes_measured": [entry]})
    assert "Ambient estimate over the whole run" in text and "0.504" in text and "6.2" in text and "0–320" in text
    assert "Ambient" not in _modes_html({"modes_measured": [dict(entry, window="sliding")]})
