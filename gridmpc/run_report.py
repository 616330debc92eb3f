"""``gridmpc report DIR``: one self-contained HTML page (``DIR/report.html``, images embedded) and
its PNGs for any finished run -- ``gridmpc run``, ``gridmpc compare`` or ``gridmpc launch``.

A run or launch folder (``summary.json`` + ``timeseries.csv``) gets: the figures of the run
(response, control inputs, measured modes, and ``faults.png``: the monitored tie with every
injected fault and plant event marked), the cost figures, the modes before and after each
disturbance, the faults and what each did (J before and after, its owners' answers), the QP and
command-latency statistics and the processes' notes. A comparison folder (``comparison.md`` and
one sub-folder per scheme) gets the comparison table, the paper's figures and the mode map, each
scheme's figures, and each scheme's section as above.
"""
from __future__ import annotations

import base64
import functools
import html
import json
import math
from pathlib import Path

from plant.errors import GridMPCError

from .measured_modes import first_damping

SCHEMES = ("none", "central", "implicit", "coord1", "coord2")
THRESHOLD = 0.05          # damping ratio of the mode maps' alarm line
_OPTS = {"threshold": THRESHOLD}


class ReportError(GridMPCError):
    """The folder is not a finished run."""


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"><figcaption>{html.escape(alt)}</figcaption></figure>'


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if not math.isfinite(v) else format(v, spec)
    return html.escape(str(v))


def _table(head: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _load_run(d: Path) -> tuple[dict, dict]:
    from .results import read_csv

    sp, tp = d / "summary.json", d / "timeseries.csv"
    if not sp.is_file() or not tp.is_file():
        raise ReportError(f"{d} is not a finished run: it needs summary.json and timeseries.csv")
    try:
        s = json.loads(sp.read_text())
    except (OSError, ValueError) as exc:
        raise ReportError(f"{sp}: not readable as JSON ({exc})") from None
    try:
        cols = read_csv(tp)
    except (OSError, ValueError) as exc:
        raise ReportError(f"{tp}: not readable ({exc})") from None
    if "t" not in cols or cols["t"].size < 2:
        raise ReportError(f"{tp} has no samples")
    return s, cols


def _fresh(png: Path, src: Path) -> bool:
    """png exists and is not older than src (a figure written with the run is reused)."""
    return png.is_file() and src.is_file() and png.stat().st_mtime >= src.stat().st_mtime


@functools.lru_cache(maxsize=4)
def _system(case: str):
    from plant.case import load_case
    from plant.system import PowerSystem

    return PowerSystem(load_case(case))


def _areas_and_ps(d: Path, s: dict):
    """The area set and power system of a run, when they can be rebuilt (else None, None)."""
    from area_controller.areas import load_areas

    areas_name = s.get("areas")
    cfg = d / "run.toml"
    if areas_name is None and cfg.is_file():
        import tomllib

        try:
            areas_name = tomllib.loads(cfg.read_text()).get("run", {}).get("areas")
        except (OSError, ValueError):
            areas_name = None
    try:
        ps = _system(s.get("case", "paper70"))
    except Exception:  # noqa: BLE001 - figures then without inertias and areas
        return None, None
    try:
        return load_areas(areas_name or "paper70-2areas", ps), ps
    except Exception:  # noqa: BLE001
        return None, ps


def plot_faults(path: Path, cols: dict, s: dict, title: str) -> None:
    """The monitored tie flow and the mean speed deviation, with every plant event (grey) and
    injected fault (coloured, numbered as in the table) marked."""
    from .figures import _finish, _plt, line_label, monitored_line

    import numpy as np

    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    line = monitored_line(cols)
    t = cols["t"]
    if line is not None:
        ax[0].plot(t, cols[line], color="k", lw=1.0)
    ax[0].set_ylabel(line_label(line) if line else "no monitored line")
    W = np.column_stack([cols[c] for c in cols if c.startswith("omega_G")])
    ax[1].plot(t, 1e3 * (W.max(axis=1) - W.min(axis=1)), color="tab:purple", lw=1.0, label="speed spread (max - min)")
    ax[1].set_ylabel("speed spread [1e-3 pu]")
    ax[1].set_xlabel("t [s]")
    for e in s.get("events", []):
        if "fault_id" not in e:
            for a in ax:
                a.axvline(e["t"], color="0.6", lw=0.8, ls=":")
    colours = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:brown", "tab:cyan")
    for i, f in enumerate(s.get("faults", [])):
        ta = f.get("t_apply")
        if ta is None:
            continue
        c = colours[i % len(colours)]
        dur = (f.get("params") or {}).get("duration")
        for a in ax:
            a.axvline(ta, color=c, lw=1.2)
            if isinstance(dur, (int, float)) and dur > 0.2:
                a.axvspan(ta, ta + dur, color=c, alpha=0.12)
        ax[0].annotate(f"{i + 1}: {f.get('kind')}", (ta, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                       textcoords="offset points", color=c, fontsize=8)
    _finish(fig, ax, path, title)


def _run_section(d: Path, s: dict, cols: dict, heading: str, figs: bool = True) -> str:
    """HTML of one run (and its PNGs written into d)."""
    from .figures import plot_inputs, plot_modes, plot_response

    areas, ps = _areas_and_ps(d, s)
    name = s.get("scheme", "run")
    title = f"{s.get('case', '')} / {s.get('scenario', '')} / {name}"
    out = [f"<h2>{html.escape(heading)}</h2>"]
    info = [["case", _fmt(s.get("case"))], ["scenario", _fmt(s.get("scenario"))], ["scheme", _fmt(name)],
            ["clock", _fmt(s.get("clock", "in process"))], ["duration [s]", _fmt(s.get("duration_s"), ".3g")],
            ["complete", _fmt(s.get("complete", True))]]
    if s.get("stopped"):      # the plant stopped the run before its end (gridmpc.stops)
        info.append(["stopped", html.escape(f"at t = {s['stopped']['t']:.3f} s of {_fmt(s.get('duration_requested_s'))} s: "
                                            f"{s['stopped'].get('message', '')}")])
    out.append(_table(["", ""], info))
    z, f, sig = first_damping(s.get("modes_measured", []))
    out.append(_table(["J_omega [pu²s]", "J_tie [pu²s]", "J_osc [pu²s]", "max |u| [pu]", f"inter-area mode on {sig or 'the tie flows'}"],
                      [[_fmt(s.get("J_omega")), _fmt(s.get("J_tie")), _fmt(s.get("J_osc")), _fmt(s.get("u_max_abs")),
                        "no valid mode" if not math.isfinite(z) else f"{f:.3f} Hz, {100 * z:.1f} %"]]))
    out.append("<p>Mode: the mode meter's largest inter-area (0.1-1 Hz) mode on the monitored tie flow after the "
               "first disturbance; validity below 0.5 (a heavily damped swing that dies within a period, or noise) "
               "is not a measurement.</p>")
    if figs:
        src = d / "summary.json"
        if not _fresh(d / "response.png", src):
            plot_response(d / "response.png", cols, title=title, areas=areas, ps=ps)
        if not _fresh(d / "inputs.png", src):
            plot_inputs(d / "inputs.png", cols, title=f"{title}: control inputs", areas=areas)
        if not _fresh(d / "modes.png", src) or _OPTS["threshold"] != THRESHOLD:
            plot_modes(d / "modes.png", [(name, cols, s)], title=f"{title}: measured inter-area modes",
                       threshold=_OPTS["threshold"])
        out.append(_img(d / "response.png", "monitored tie flow, speeds by area (centre of inertia thick), "
                                            "control inputs (also in inputs.png)"))
        if s.get("faults") or s.get("events"):
            plot_faults(d / "faults.png", cols, s, f"{title}: faults and events")
            out.append(_img(d / "faults.png", "faults (numbered as in the table) and plant events (dotted)"))
        out.append(_img(d / "modes.png", "measured modes: disturbance windows filled, 10 s windows open"))
    out.append(_modes_html(s))
    out.append(_faults_html(s))
    out.append(_stats_html(s))
    return "\n".join(out)


def _modes_html(s: dict) -> str:
    mm = s.get("modes_measured")
    if not mm:
        return "<h3>Modes</h3><p>No modes measured (no summary field modes_measured).</p>"
    dis = [m for m in mm if m["window"] == "disturbance"]
    rows = [[_fmt(m.get("disturbance_t"), ".3g"), html.escape(m["signal"]), f"{m['t_start']:.2f}–{m['t_end']:.2f}",
             _fmt(m["freq_hz"], ".3f"), _fmt(100 * m["damping"], ".1f"), _fmt(m["amplitude"], ".3g"),
             _fmt(m["validity"], ".2f")] for m in dis]
    sl = {}
    for m in mm:
        if m["window"] == "sliding":
            sl.setdefault((m["t_start"], m["t_end"]), []).append(m)
    srows = []
    for (a, b), ms in sorted(sl.items()):
        best = max(ms, key=lambda m: (m["validity"] >= 0.5, m["amplitude"] if m["signal"].startswith("P_") else 0))
        srows.append([f"{a:.1f}–{b:.1f}", html.escape(best["signal"]), _fmt(best["freq_hz"], ".3f"),
                      _fmt(100 * best["damping"], ".1f"), _fmt(best["validity"], ".2f")])
    amb = [[html.escape(m["signal"]), f"{m['t_start']:.0f}–{m['t_end']:.0f}", _fmt(m["freq_hz"], ".3f"),
            _fmt(100 * m["damping"], ".1f"), _fmt(m["validity"], ".2f")] for m in mm if m["window"] == "ambient"]
    return ("<h3>Modes after each disturbance</h3>"
            + _table(["disturbance at [s]", "signal", "window [s]", "f [Hz]", "damping [%]", "amplitude", "validity"], rows)
            + "<h3>Modes over 10 s windows (largest tie-flow mode)</h3>"
            + _table(["window [s]", "signal", "f [Hz]", "damping [%]", "validity"], srows)
            + ("<h3>Ambient estimate over the whole run (correlations)</h3>"
               + _table(["signal", "window [s]", "f [Hz]", "damping [%]", "validity"], amb) if amb else ""))


def _mode_around(mm: list[dict], ta) -> str:
    """The largest tie-flow mode of the last window ending before ta and of the first one starting
    at or after it (a disturbance window if the fault made one), as "f Hz, z % (v)"."""
    if ta is None:
        return "–"
    tie = [m for m in mm if m["signal"].startswith("P_")]

    def best(ms):
        if not ms:
            return "–"
        m = max(ms, key=lambda m: (m["validity"] >= 0.5, m["amplitude"]))
        return f"{m['freq_hz']:.2f} Hz, {100 * m['damping']:.1f} %" + ("" if m["validity"] >= 0.5 else " (not valid)")
    before = [m for m in tie if m["window"] == "sliding" and m["t_end"] <= ta + 1e-6]
    t_b = max((m["t_end"] for m in before), default=None)
    after = [m for m in tie if m["window"] == "disturbance" and abs(m.get("disturbance_t", -1) - ta) < 1e-6]
    if not after:
        later = [m for m in tie if m["window"] == "sliding" and m["t_start"] >= ta - 1e-6]
        t_a = min((m["t_start"] for m in later), default=None)
        after = [m for m in later if m["t_start"] == t_a]
    return f"{best([m for m in before if m['t_end'] == t_b])} → {best(after)}"


def _faults_html(s: dict) -> str:
    faults = s.get("faults") or []
    out = ["<h3>Injected faults and what each did</h3>"]
    if not faults:
        out.append("<p>No fault was injected.</p>")
    else:
        rows = []
        for i, f in enumerate(faults):
            par = ", ".join(f"{k}={v}" for k, v in (f.get("params") or {}).items())
            acks = "; ".join(f"{a.get('by')}: {'accepted' if a.get('accepted') else 'refused'} ({a.get('reason', '')})"
                             for a in f.get("acks", []))

            def ratio(key):
                b, a = f.get(f"{key}_before"), f.get(f"{key}_after")
                if b is None or a is None:
                    return "–"
                return f"{b:.3g} → {a:.3g}"
            rows.append([str(i + 1), html.escape(str(f.get("kind"))), html.escape(par), _fmt(f.get("t_apply"), ".3f"),
                         _fmt(f.get("accepted")), ratio("J_omega"), ratio("J_tie"),
                         _mode_around(s.get("modes_measured") or [], f.get("t_apply")), html.escape(acks)])
        out.append(_table(["#", "kind", "parameters", "t_apply [s]", "accepted", "J_omega 2 s before → after",
                           "J_tie 2 s before → after", "tie-flow mode before → after", "answers"], rows))
    ev = s.get("events") or []
    if ev:
        out.append("<h3>Plant events</h3>" + _table(["t [s]", "event", "fault"], [
            [f"{e['t']:.3f}", html.escape(e["event"]), html.escape(e.get("fault_id", ""))] for e in ev]))
    pe = s.get("process_events") or []
    if pe:
        out.append("<h3>Process notes</h3>" + _table(["t [s]", "process", "state", "note"], [
            [f"{e['t']:.2f}", html.escape(e["process"]), html.escape(e["state"]), html.escape(e["note"])] for e in pe]))
    return "\n".join(out)


def _stats_html(s: dict) -> str:
    out = ["<h3>QP and latency statistics</h3>"]
    out.append(_table(["QP median [ms]", "QP p99 [ms]", "QP solves", "QP failures / late / non-finite"],
                      [[_fmt(s.get("qp_ms_median"), ".3f"), _fmt(s.get("qp_ms_p99"), ".3f"), _fmt(s.get("qp_solves")),
                        _fmt(s.get("qp_failures"))]]))
    lat = s.get("command_latency_ms") or {}
    if lat:
        out.append(_table(["area", "commands", "latency median [ms]", "p99 [ms]", "max [ms]", "lost", "instants without data"],
                          [[html.escape(a), _fmt(v["n"]), _fmt(v["median"], ".2f"), _fmt(v["p99"], ".2f"),
                            _fmt(v["max"], ".2f"), _fmt((s.get("commands_lost") or {}).get(a, 0)),
                            _fmt((s.get("instants_without_data") or {}).get(a, 0))] for a, v in sorted(lat.items())]))
    ctrl = s.get("controllers") or {}
    if ctrl:
        keys = sorted({k for v in ctrl.values() for k, x in v.items() if isinstance(x, (int, float))})
        out.append(_table(["controller"] + keys, [[html.escape(n)] + [_fmt(v.get(k)) for k in keys]
                                                  for n, v in ctrl.items()]))
    procs = s.get("processes") or {}
    if procs:
        keys = ["state", "last_reported_state", "qp_us_median", "qp_us_p99", "mpc_failures", "fallback", "predicting",
                "dropped"]
        keys = [k for k in keys if any(k in v for v in procs.values())]
        out.append("<h4>Processes (last status)</h4>" + _table(["process"] + keys, [
            [html.escape(n)] + [_fmt(v.get(k)) for k in keys] for n, v in sorted(procs.items())]))
    msgs = s.get("messages") or {}
    if msgs:
        out.append("<h4>Messages seen by the recorder</h4>" + _table(list(msgs), [[_fmt(v) for v in msgs.values()]]))
    return "\n".join(out)


CSS = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:13px}td,th{border:1px solid #bbb;padding:3px 7px;
text-align:left;vertical-align:top}th{background:#eee}figure{margin:1em 0}img{max-width:100%;height:auto;
border:1px solid #ddd}figcaption{font-size:12px;color:#555}h2{border-bottom:2px solid #ccc;margin-top:2em}"""


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n")


def write_report(d: Path, threshold: float = THRESHOLD) -> Path:
    """Write DIR/report.html (and the PNGs) for the finished run, comparison or launch in d;
    ``threshold``: the damping ratio drawn on the mode maps."""
    d = Path(d)
    if not (isinstance(threshold, (int, float)) and 0.0 < threshold < 1.0):
        raise ReportError(f"threshold must be a damping ratio between 0 and 1, got {threshold!r}")
    _OPTS["threshold"] = float(threshold)
    if not d.is_dir():
        raise ReportError(f"{d} is not a folder")
    if (d / "comparison.md").is_file():
        body = _compare_body(d)
        title = f"gridmpc comparison: {d}"
    else:
        s, cols = _load_run(d)
        kind = "launch" if (d / "launcher.json").is_file() or "clock" in s else "run"
        body = _run_section(d, s, cols, f"{kind}: {s.get('scheme', '')}")
        if kind == "launch" and (d / "launcher.json").is_file():
            try:
                lj = json.loads((d / "launcher.json").read_text())
                body += "<h3>Processes (launcher)</h3>" + _table(
                    ["process", "starts", "exit code", "stopped by the launcher"],
                    [[html.escape(n), _fmt(v.get("starts")), _fmt(v.get("exit")), _fmt(v.get("stopped_by_launcher"))]
                     for n, v in lj.get("processes", {}).items()]) + f"<p>launch exit code {_fmt(lj.get('rc'))}</p>"
            except (OSError, ValueError):
                pass
        title = f"gridmpc {kind}: {s.get('case', '')} / {s.get('scenario', '')} / {s.get('scheme', '')}"
    path = d / "report.html"
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(_page(title, body), encoding="utf-8")
    tmp.replace(path)
    return path


def _compare_body(d: Path) -> str:
    from .figures import plot_comparison, plot_modes
    from .report import FIGURES

    runs = {}
    for k in SCHEMES:
        if (d / k / "summary.json").is_file():
            runs[k] = _load_run(d / k)
    if not runs:
        raise ReportError(f"{d} has comparison.md but no scheme folder with summary.json and timeseries.csv")
    first = next(iter(runs.values()))[0]
    areas, ps = _areas_and_ps(d / next(iter(runs)), first)
    md = (d / "comparison.md").read_text()
    head, _, table = md.partition("\n\n")
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table.strip().splitlines()
            if line.startswith("|") and not line.startswith("|---")]
    out = [f"<p>{html.escape(head)}</p>", _table(rows[0], [[html.escape(c) for c in r] for r in rows[1:]]) if rows else ""]
    src = d / "comparison.md"
    for fname, pair, title in FIGURES:
        if all(p in runs for p in pair):
            if not _fresh(d / fname, src):
                plot_comparison(d / fname, [(p, runs[p][1]) for p in pair], title, areas=areas, ps=ps)
            out.append(_img(d / fname, title))
    shown = [k for k in ("none", "central", "coord2") if k in runs]
    if not _fresh(d / "fig_modes.png", src) or _OPTS["threshold"] != THRESHOLD:
        plot_modes(d / "fig_modes.png", [(k, runs[k][1], runs[k][0]) for k in shown],
                   title=f"Inter-area modes measured after the disturbance: {', '.join(shown)}",
                   threshold=_OPTS["threshold"])
    out.append(_img(d / "fig_modes.png", "measured inter-area modes"))
    for k, (s, cols) in runs.items():
        out.append(_run_section(d / k, s, cols, f"scheme {k}"))
    return "\n".join(out)
