"""The figures of a run (``response.png``, ``inputs.png``, ``modes.png``) and of a comparison
(``fig4..fig8``, ``fig_modes.png``), all from timeseries columns (dict name -> array) and summaries.

Conventions: the monitored tie line is the first of P_1_2, P_9_8, P_1_27 that still carries power
at the end of the run (so a tripped line, flat zero, is never the one shown); speeds are drawn per
area: every machine thin in its area's colour, the area's centre-of-inertia speed thick; inputs
are the exciter supplementary signals (per area, in the area's colour) and the TCSC's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .measured_modes import BAND, first_damping, flow_columns

BAND_LO, BAND_HI = BAND

AREA_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:olive", "tab:cyan")
SCHEME_COLOURS = {"none": "0.35", "central": "tab:green", "implicit": "tab:blue", "coord1": "tab:orange",
                  "coord2": "tab:red"}
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def monitored_line(cols: dict) -> str | None:
    """The first tie flow column that carries power at the end of the run: P_1_2, P_9_8, P_1_27,
    then any other monitored line's (the case's own, PST's lmon_con); the first present if none
    does; None without a monitored line."""
    flows = flow_columns(cols)
    for c in flows:
        tail = cols[c][-max(1, len(cols[c]) // 10):]
        if np.max(np.abs(tail)) > 1e-4:
            return c
    return flows[0] if flows else None


def line_label(col: str) -> str:
    return "P " + col[2:].replace("_", "-") + " [pu]"


def groups_of(cols: dict, areas=None) -> dict[str, list[int]]:
    """Area name -> generator numbers present in the columns (one group "all" without areas)."""
    gens = [int(c[7:]) for c in cols if c.startswith("omega_G")]
    if areas is None:
        return {"all": gens}
    out = {a.name: [g for g in a.generators if g in gens] for a in areas.areas}
    return {k: v for k, v in out.items() if v}


def _inertia(ps, gens):
    if ps is None:
        return np.ones(len(gens))
    num = [int(g) for g in ps.gen_numbers]
    M = ps.mac.H / ps.mac.s
    return np.array([M[num.index(g)] for g in gens])


def speeds_panel(ax, cols: dict, groups: dict, ps=None, label_prefix: str = "", ls: str = "-",
                 thin: bool = True) -> None:
    """Speeds by area: machines thin, the area's centre of inertia thick, one legend entry per area."""
    t = cols["t"]
    for i, (name, gens) in enumerate(groups.items()):
        colour = AREA_COLOURS[i % len(AREA_COLOURS)]
        W = np.column_stack([cols[f"omega_G{g}"] for g in gens])
        if thin:
            for j in range(W.shape[1]):
                ax.plot(t, W[:, j], ls, color=colour, lw=0.5, alpha=0.35)
        M = _inertia(ps, gens)
        ax.plot(t, W @ (M / M.sum()), ls, color=colour, lw=1.8,
                label=f"{label_prefix}{name} (G{min(gens)}-G{max(gens)}) centre of inertia")
    ax.set_ylabel("speed [pu]")


def inputs_panel(ax, cols: dict, groups: dict) -> bool:
    """Exciter inputs per area (area colour) and the TCSC (black); False when there are none."""
    t = cols["t"]
    drawn = False
    for i, (name, gens) in enumerate(groups.items()):
        colour = AREA_COLOURS[i % len(AREA_COLOURS)]
        first = True
        for g in gens:
            u = cols.get(f"u_G{g}")
            if u is None or not np.any(u):
                continue
            ax.plot(t, u, color=colour, lw=0.8, alpha=0.8, label=f"{name} exciters" if first else None)
            first = False
            drawn = True
    u = cols.get("u_TCSC")
    if u is not None and np.any(u):
        ax.plot(t, u, color="k", lw=1.2, label="TCSC")
        drawn = True
    ax.set_ylabel("input [pu]")
    if not drawn:
        ax.text(0.5, 0.5, "no supplementary input (PSSs only)", ha="center", va="center", transform=ax.transAxes)
    return drawn


def _finish(fig, ax, path, title):
    for a in np.atleast_1d(ax):
        a.grid(alpha=0.3)
        if a.get_legend() is None and a.get_legend_handles_labels()[0]:   # keep a legend made already
            a.legend(loc="upper right", fontsize=7)
    if title:
        np.atleast_1d(ax)[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)


def unit_styles(n: int) -> list[dict]:
    """Colour and dash of each of ``n`` units, no two alike: tab10 up to 10 units, tab20 up to 20,
    beyond that 20 evenly spaced hues, each 20 with the next dash pattern."""
    import matplotlib

    if n <= 20:
        cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
        return [{"color": cmap(k), "linestyle": "-"} for k in range(n)]
    cmap = matplotlib.colormaps["turbo"]
    dashes = ("-", "--", ":", "-.")
    return [{"color": cmap((k % 20 + 0.5) / 20), "linestyle": dashes[(k // 20) % len(dashes)]} for k in range(n)]


def unit_speeds_panel(ax, cols: dict) -> None:
    """Every machine's speed in its own colour/dash, labelled; the legend beside the axes in as many
    columns of 20 as needed (in the axes for up to 8 units)."""
    gens = [c[7:] for c in cols if c.startswith("omega_G")]
    for g, st in zip(gens, unit_styles(len(gens))):
        ax.plot(cols["t"], cols[f"omega_G{g}"], lw=0.8, label=f"G{g}", **st)
    ax.set_ylabel("speed [pu]")
    if len(gens) <= 8:
        ax.legend(ncol=len(gens), fontsize=6, loc="upper right")
    else:
        ax.legend(ncol=-(-len(gens) // 20), fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, frameon=False, handlelength=2.5)


def plot_response(path: Path, cols: dict, title: str = "", areas=None, ps=None) -> None:
    """response.png: the monitored tie flow, the speeds and (closed loop) the inputs. With areas the
    speeds are drawn by area (machines thin, centre of inertia thick); without, every machine in
    its own style with a legend (the figure widens for it)."""
    plt = _plt()
    has_u = any(c.startswith("u_") for c in cols)
    n = sum(c.startswith("omega_G") for c in cols)
    wide = 0.0 if areas is not None or n <= 8 else 0.9 * -(-n // 20)
    fig, ax = plt.subplots(3 if has_u else 2, 1, figsize=(8 + wide, 8 if has_u else 6), sharex=True)
    line = monitored_line(cols)
    if line is not None:
        ax[0].plot(cols["t"], cols[line], lw=1.2, color="k")
        ax[0].set_ylabel(line_label(line))
    else:   # no monitored line: the rotor angles from their mean
        dl = np.column_stack([cols[c] for c in cols if c.startswith("delta_G")])
        ax[0].plot(cols["t"], np.degrees(dl - dl.mean(axis=1, keepdims=True)), lw=0.6)
        ax[0].set_ylabel("rotor angle - mean [deg]")
    if areas is None and n > 1:
        unit_speeds_panel(ax[1], cols)
        for a in ax:
            a.grid(alpha=0.3)
        if has_u:
            inputs_panel(ax[2], cols, groups_of(cols, areas))
            if ax[2].get_legend_handles_labels()[0]:
                ax[2].legend(loc="upper right", fontsize=7)
        ax[-1].set_xlabel("t [s]")
        if title:
            ax[0].set_title(title)
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        return
    speeds_panel(ax[1], cols, groups_of(cols, areas), ps)
    if has_u:
        inputs_panel(ax[2], cols, groups_of(cols, areas))
    ax[-1].set_xlabel("t [s]")
    _finish(fig, ax, path, title)


def plot_comparison(path: Path, runs: list[tuple[str, dict]], title: str, areas=None, ps=None) -> None:
    """A paper figure: the monitored tie flow and the speeds (centre of inertia per area), scheme
    against scheme; with two schemes a third panel shows their difference (first minus second),
    where curves that lie on top of each other part."""
    plt = _plt()
    two = len(runs) == 2
    fig, ax = plt.subplots(3 if two else 2, 1, figsize=(8, 8 if two else 6), sharex=True)
    line = monitored_line(runs[0][1])
    styles = ["-", "--"]
    for (name, cols), ls in zip(runs, styles):
        colour = SCHEME_COLOURS.get(name, "k")
        if line is not None:
            ax[0].plot(cols["t"], cols[line], ls, color=colour, lw=1.2, label=name)
        groups = groups_of(cols, areas)
        W = {a: np.column_stack([cols[f"omega_G{g}"] for g in gens]) @ (_inertia(ps, gens) / _inertia(ps, gens).sum())
             for a, gens in groups.items()}
        for i, (a, w) in enumerate(W.items()):
            ax[1].plot(cols["t"], w, ls, color=AREA_COLOURS[i % len(AREA_COLOURS)], lw=1.2,
                       label=f"{name}: {a} centre of inertia")
    ax[0].set_ylabel(line_label(line) if line else "no monitored line")
    ax[1].set_ylabel("speed [pu]")
    if two:
        (na, a), (nb, b) = runs
        n = min(a["t"].size, b["t"].size)
        t = a["t"][:n]
        if line is not None:
            ax[2].plot(t, a[line][:n] - b[line][:n], color="k", lw=1.0, label=f"{line_label(line)[:-5]}: {na} - {nb}")
        ax[2].set_ylabel(f"difference [pu]")
        axw = ax[2].twinx()
        for i, (ga, gens) in enumerate(groups_of(a, areas).items()):
            M = _inertia(ps, gens)
            wa = np.column_stack([a[f"omega_G{g}"][:n] for g in gens]) @ (M / M.sum())
            wb = np.column_stack([b[f"omega_G{g}"][:n] for g in gens]) @ (M / M.sum())
            axw.plot(t, 1e3 * (wa - wb), ":", color=AREA_COLOURS[i % len(AREA_COLOURS)], lw=1.0,
                     label=f"speed {ga}: {na} - {nb}")
        axw.set_ylabel("speed difference [1e-3 pu]")
        h1, l1 = ax[2].get_legend_handles_labels()
        h2, l2 = axw.get_legend_handles_labels()
        ax[2].legend(h1 + h2, l1 + l2, loc="upper right", fontsize=7)
    ax[-1].set_xlabel("t [s]")
    _finish(fig, ax, path, title)


def plot_inputs(path: Path, cols: dict, title: str = "", areas=None) -> None:
    """inputs.png: the supplementary exciter inputs by area and the TCSC input."""
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(8, 3.5))
    inputs_panel(ax, cols, groups_of(cols, areas))
    ax.set_xlabel("t [s]")
    _finish(fig, ax, path, title)


def plot_modes(path: Path, runs: list[tuple[str, dict, dict]], title: str = "", threshold: float = 0.05) -> None:
    """modes.png / fig_modes.png: for each run (name, columns, summary) the monitored tie flow with
    the mode meter's disturbance window shaded, and the mode map -- damping against frequency of
    the measured modes (disturbance windows: filled, sliding windows: open; invalid ones left out),
    with the damping threshold."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(10.5, 7))
    for name, cols, s in runs:
        colour = SCHEME_COLOURS.get(name, "k")
        line = monitored_line(cols)
        if line is None:     # no tie flow recorded: the first signal the mode meter had
            line = next((m["signal"] for m in s.get("modes_measured", [])), None)
        if line is not None and line in cols:
            ax[0].plot(cols["t"], cols[line], color=colour, lw=1.1, label=name)
        mm = [m for m in s.get("modes_measured", []) if m["signal"] == line]
        for m in mm:
            if m["window"] == "disturbance" and len(runs) == 1:
                ax[0].axvspan(m["t_start"], m["t_end"], color=colour, alpha=0.08)
        dis = [m for m in mm if m["window"] == "disturbance" and m["validity"] >= 0.5]
        sl = [m for m in mm if m["window"] == "sliding" and m["validity"] >= 0.5]
        z, f, _ = first_damping(s.get("modes_measured", []), line)
        ax[1].scatter([m["freq_hz"] for m in dis], [100 * m["damping"] for m in dis], s=60, color=colour,
                      label=f"{name}: after the disturbance" + (f" ({f:.2f} Hz, {100 * z:.1f} %)" if np.isfinite(z) else ""))
        ax[1].scatter([m["freq_hz"] for m in sl], [100 * m["damping"] for m in sl], s=25, facecolors="none",
                      edgecolors=colour, label=f"{name}: 10 s windows")
        bad = [m for m in mm if m["validity"] < 0.5 and BAND_LO <= m["freq_hz"] <= BAND_HI]
        if bad:
            ax[1].scatter([m["freq_hz"] for m in bad], [100 * m["damping"] for m in bad], s=20, marker="x",
                          color=colour, alpha=0.45, label=f"{name}: not valid (validity < 0.5)")
    first = monitored_line(runs[0][1])
    ax[0].set_ylabel(line_label(first) if first else "signal")
    ax[0].set_xlabel("t [s]")
    ax[1].axhline(100 * threshold, color="k", ls="--", lw=0.8, label=f"{100 * threshold:g} % threshold")
    ax[1].set_xlabel("frequency [Hz]")
    ax[1].set_ylabel("damping ratio [%]")
    ax[1].set_xlim(BAND_LO, BAND_HI)
    lo, hi = ax[1].get_ylim()
    ax[1].set_ylim(min(0.0, lo), max(hi, 10.0))
    ax[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)   # off the points
    ax[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    _finish(fig, ax, path, title or "inter-area modes measured on the tie flow (mode meter)")
