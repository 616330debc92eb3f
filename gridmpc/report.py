"""Comparison table and the paper-style figures (the monitored tie flow and the speeds, scheme vs scheme,
with their difference; the measured modes of none, central and coord2)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .measured_modes import first_damping
from .results import write_csv
from .stops import stop_brief

FIGURES = (
    ("fig4_none.png", ("none",), "No MPC (PSSs only)"),
    ("fig5_implicit_vs_none.png", ("implicit", "none"), "Implicit coordination vs no MPC"),
    ("fig6_implicit_vs_central.png", ("implicit", "central"), "Implicit coordination vs centralized MPC"),
    ("fig7_coord1_vs_implicit.png", ("coord1", "implicit"), "Weak coordination I vs implicit coordination"),
    ("fig8_coord2_vs_implicit.png", ("coord2", "implicit"), "Weak coordination II vs implicit coordination"),
)


def improvement(J: float, J_none: float, J_central: float) -> float:
    """100 (J_none - J) / (J_none - J_central): share of the centralized MPC's improvement [%]."""
    den = J_none - J_central
    return float(100.0 * (J_none - J) / den) if abs(den) > 0 else float("nan")


def state_label(summary: dict) -> str:
    """Where the controllers' own states came from, and the worst area's estimation errors:
    "pmu 0.2 % TVE: 0.12 deg, 3.1e-05 pu", "ideal (benchmark)", or "-" without controllers."""
    if not summary.get("controllers"):
        return "-"
    st = summary.get("state", "ideal")
    if st != "pmu":
        return "ideal (benchmark)"
    est = summary.get("estimation") or {}
    a = [e["angle_rmse_deg"] for e in est.values() if e.get("angle_rmse_deg") is not None]
    w = [e["speed_rmse_pu"] for e in est.values() if e.get("speed_rmse_pu") is not None]
    lab = f"pmu {100 * summary.get('pmu_noise', 0.0):g} % TVE"
    return lab + (f": {max(a):.2f} deg, {max(w):.1e} pu" if a else "")


def write_comparison(out: Path, results: dict, areas=None) -> str:
    """comparison.csv, comparison.md and the figures; returns the markdown table."""
    out = Path(out)
    s = {k: r.summary for k, r in results.items()}
    # a scheme whose run was stopped (a loss of synchronism...) has J over a shorter time: not compared
    Jn, Jc = (float("nan") if s[k].get("stopped") else s[k]["J_omega"] for k in ("none", "central"))
    rows = []
    sig = first_damping(s["none"].get("modes_measured", []))[2]     # the monitored tie of the table
    for k in results:
        e = s[k]
        z, f, _ = first_damping(e.get("modes_measured", []), sig)
        stop = stop_brief(e["stopped"]) if e.get("stopped") else ""
        rows.append((k, e["J_omega"], e["J_tie"], float("nan") if stop else improvement(e["J_omega"], Jn, Jc), z, f,
                     e["qp_ms_p99"] if e["qp_ms_p99"] is not None else float("nan"), e.get("J_osc", float("nan")),
                     state_label(e), stop))
    with open(out / "comparison.csv", "w") as fh:
        fh.write(f"scheme,J_omega,J_tie,improvement_pct,damping_{sig},freq_Hz_{sig},qp_ms_p99,J_osc,state,stopped\n")
        for r in rows:
            fh.write(f"{r[0]},{r[1]:.6e},{r[2]:.6e},{r[3]:.2f},{r[4]:.5f},{r[5]:.4f},{r[6]:.4f},{r[7]:.6e},\"{r[8]}\","
                     f"\"{r[9]}\"\n")
    lines = [f"| scheme | J_omega [pu²s] | J_tie [pu²s] | improvement [%] | inter-area mode on {sig} | QP p99 [ms] "
             "| J_osc [pu²s] | own state (worst area's RMS angle, speed error) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mode = "no valid mode" if np.isnan(r[4]) else f"{r[5]:.2f} Hz, {100 * r[4]:.1f} %"
        if r[9]:      # J up to the stop only: said in the row
            lines.append(f"| {r[0]} | {r[1]:.4e} (to the stop) | {r[2]:.4f} (to the stop) | - | {r[9]} | "
                         f"{'' if np.isnan(r[6]) else f'{r[6]:.3f}'} | {r[7]:.4e} (to the stop) | {r[8]} |")
            continue
        lines.append(f"| {r[0]} | {r[1]:.4e} | {r[2]:.4f} | {r[3]:.1f} | {mode} | "
                     f"{'' if np.isnan(r[6]) else f'{r[6]:.3f}'} | {r[7]:.4e} | {r[8]} |")
    sc = next(iter(results.values()))
    head = (f"Case {sc.ps.case.name}, scenario {s['none']['scenario']}, {s['none']['duration_s']:.0f} s. "
            f"J from the fault clearing ({s['none']['clearing_time_s']:g} s) to the end; improvement = "
            f"100 (J_none - J)/(J_none - J_central) on J_omega. J_osc: J_omega without the common "
            f"frequency (speeds against the centre of inertia). Damping: the mode meter's inter-area mode\n"
            f"(0.1-1 Hz, largest on the signal) in the ringdown after the disturbance (modes_measured).\n\n")
    table = "\n".join(lines)
    (out / "comparison.md").write_text(head + table + "\n")
    from .figures import plot_comparison, plot_modes
    from .results import columns, timeseries_table

    cols = {k: columns(*timeseries_table(r.ps, r.rec, with_inputs=True)) for k, r in results.items()}
    for fname, pair, title in FIGURES:
        if all(p in results for p in pair):
            plot_comparison(out / fname, [(p, cols[p]) for p in pair], title, areas=areas, ps=sc.ps)
    shown = [k for k in ("none", "central", "coord2") if k in results]
    plot_modes(out / "fig_modes.png", [(k, cols[k], s[k]) for k in shown],
               title=f"Inter-area modes measured after the disturbance: {', '.join(shown)}")
    return table


__all__ = ["write_comparison", "improvement", "write_csv"]
