"""Accuracy of the mode meter (wams.modemeter): prints the README's table.

Rows: synthetic ringdowns (two modes, three channels, PMU rate 50/s, 20 s, white noise of the given
RMS against a mode amplitude of 1-3), ambient data (one mode driven by white noise, 30 min windows,
12 seeds: mean and spread), and ringdowns of paper70 (PSSs only, a 0.1 s 0.5 pu load pulse at bus
1, three tie flows and the 16 speeds, 0.7-25 s) against the linearization's electromechanical modes.

    python benchmarks/modemeter_accuracy.py
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "wams"))

from test_modemeter import ambient_data, two_mode_signals  # noqa: E402

from wams.modemeter import VALID, ambient, ringdown  # noqa: E402


def row(*cells):
    print("| " + " | ".join(str(c) for c in cells) + " |")


def main() -> None:
    row("data", "mode (true)", "frequency error", "damping error [points]", "validity")
    row("---", "---", "---", "---", "---")
    for noise in (0.0, 0.02, 0.1, 0.3):
        t, Y, spec, _ = two_mode_signals(noise, seed=1)
        est = ringdown(t, Y)
        for f, (z, _a) in spec.items():
            m = min(est.modes, key=lambda m: abs(m.freq_hz - f))
            row(f"synthetic ringdown, noise RMS {noise:g}", f"{f:g} Hz, {100 * z:g} %",
                f"{100 * (m.freq_hz - f) / f:+.3f} %", f"{100 * (m.damping - z):+.3f}", f"{m.validity:.2f}")
    fs, zs = [], []
    for seed in range(12):
        t, Y = ambient_data(seed)
        m = ambient(t, Y, lags_s=3.0).dominant(fmin=0.3, fmax=0.7)
        fs.append(m.freq_hz)
        zs.append(m.damping)
    fs, zs = np.array(fs), np.array(zs)
    row("ambient, 30 min, 12 seeds (mean ± std)", "0.5 Hz, 6 %", f"{100 * (fs.mean() - 0.5) / 0.5:+.2f} ± {100 * fs.std() / 0.5:.2f} %",
        f"{100 * (zs.mean() - 0.06):+.2f} ± {100 * zs.std():.2f}", "")

    from area_controller.areas import load_areas
    from plant.case import load_case
    from plant.linearize import classify_modes, linearize, modal_analysis
    from plant.scenario import load_scenario, make_event
    from plant.simulator import Simulator
    from plant.system import PowerSystem

    ps = PowerSystem(load_case("paper70"))
    md = modal_analysis(linearize(ps), ps.gen_numbers)
    info = classify_modes(md, load_areas("paper70-2areas", ps).area_of_gen())
    sc = dataclasses.replace(load_scenario("flat"), name="pulse", events=[
        make_event({"t": 0.1, "kind": "load_step", "bus": 1, "dP": 0.5}, "on"),
        make_event({"t": 0.2, "kind": "load_step", "bus": 1, "dP": -0.5}, "off")])
    rec = Simulator(ps, sc, step=0.005).run(25.0)
    Y = np.column_stack([rec.line("1-2").real, rec.line("9-8").real, rec.line("1-27").real, rec.omega()])
    est = ringdown(rec.t, Y, t_start=0.7)
    for m in info:
        if m.freq_hz > 1.0:
            continue
        got = min(est.modes, key=lambda x: abs(x.freq_hz - m.freq_hz))
        ok = "" if got.validity >= VALID else " (not valid)"
        row(f"paper70 ringdown vs linearization ({m.kind})", f"{m.freq_hz:.4f} Hz, {100 * m.damping:.2f} %",
            f"{100 * (got.freq_hz - m.freq_hz) / m.freq_hz:+.3f} %", f"{100 * (got.damping - m.damping):+.3f}",
            f"{got.validity:.2f}{ok}")


if __name__ == "__main__":
    main()
