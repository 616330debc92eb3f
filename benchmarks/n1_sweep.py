"""N-1 sweep: every line corridor of a case under PST's standard disturbance (three-phase fault at
the corridor's from-bus at 0.10 s, that end opened at 0.15 s, the line tripped at 0.20 s; PST's
step schedule, 10 s, PSSs only), each run classified by how it ends:

    survives                         ran to the end, one island
    island (...)                     ran to the end, the network split (the islands' units named)
    loss of synchronism (G..)        a unit's rotor angle left its island's centre of inertia by > 180 deg
    PST load-switch stop (bus ..)    PST's 0.5 pu load switch makes the network solution fail (PST stops too)
    other: ...                       anything else (the message)

with the wall time of each run. ``--closed-loop SCHEME`` repeats the sweep with that MPC scheme in
the loop and with no MPC (the runner, uniform 5 ms steps, its defaults) on paper70, and lists where
the MPC turns a loss into a survival and where it does harm. A closed-loop run takes 5-20 times an
open-loop one (the controllers, their estimators and the PMUs; islands put the plant on its numpy
path), so by default it covers every corridor the open loop does not survive and every
``--closed-loop-stride``-th (5) of the others; ``--closed-loop-stride 1`` runs them all.

    .venv/bin/python benchmarks/n1_sweep.py [--case data16m --case paper70] [--lv-load pst --lv-load continuous]
        [--duration 10] [--closed-loop coord2 [--closed-loop-stride 5]] [--only 28-29 ...] [--jobs 1]
        [--md out.md]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from plant.case import load_case  # noqa: E402
from plant.errors import RunStopped, SimulationError  # noqa: E402
from plant.scenario import corridors, line_fault_scenario  # noqa: E402
from plant.simulator import Simulator, unit_list  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

_PS: dict = {}


def _system(case: str, lv: str) -> PowerSystem:
    key = (case, lv)
    if key not in _PS:
        _PS[key] = PowerSystem(load_case(case), lv_load=lv)
    return _PS[key]


def classify(stop: RunStopped | None, reports: list[dict]) -> tuple[str, str]:
    """(class, detail) of a run's end."""
    if stop is None:
        isl = [r for r in reports if r["kind"] == "island"]
        if isl:
            small = [r for r in isl if len(r["machines"]) < 8]
            return "island", "; ".join(unit_list(r["machines"]) for r in small) or "split"
        return "survives", ""
    if stop.kind == "loss_of_synchronism":
        return "loss of synchronism", unit_list(stop.info.get("machines", []))
    if stop.kind == "pst_load_switch":
        return "PST load-switch stop", f"bus {stop.info.get('bus')}"
    return "other", str(stop)


def run_open(case: str, lv: str, a: int, b: int, duration: float) -> dict:
    ps = _system(case, lv)
    sc = line_fault_scenario(ps.network, a, b, duration=duration)
    sim = Simulator(ps, sc, pst_steps=True)
    w0 = time.perf_counter()
    stop = None
    try:
        sim.run(duration)
    except RunStopped as exc:
        stop = exc
    except SimulationError as exc:   # pragma: no cover - every stop should be a RunStopped
        stop = RunStopped("other", sim.t, f"{type(exc).__name__}: {exc}")
    cls, detail = classify(stop, sim.reports)
    return {"case": case, "lv_load": lv, "corridor": f"{a}-{b}", "class": cls, "detail": detail,
            "t_end": sim.t, "wall_s": time.perf_counter() - w0}


def run_closed(case: str, lv: str, a: int, b: int, duration: float, scheme: str) -> dict:
    from gridmpc.runner import run_closed_loop

    ps = _system(case, lv)
    sc = line_fault_scenario(ps.network, a, b, duration=duration)
    w0 = time.perf_counter()
    stop, reports, t_end = None, [], duration
    try:
        res = run_closed_loop(ps, sc, scheme, duration)
        reports = res.sim.reports
    except RunStopped as exc:
        stop, t_end = exc, exc.t
    except SimulationError as exc:
        stop = RunStopped("other", float("nan"), f"{type(exc).__name__}: {exc}")
    cls, detail = classify(stop, reports)
    return {"case": case, "lv_load": lv, "corridor": f"{a}-{b}", "class": cls, "detail": detail,
            "t_end": t_end, "wall_s": time.perf_counter() - w0, "scheme": scheme}


def _job(args):
    kind, rest = args[0], args[1:]
    return run_open(*rest) if kind == "open" else run_closed(*rest)


def summary_line(rows: list[dict]) -> str:
    from collections import Counter

    c = Counter(r["class"] for r in rows)
    order = ["survives", "island", "loss of synchronism", "PST load-switch stop", "other"]
    return ", ".join(f"{c[k]} {k}" for k in order if c[k]) + f" (of {len(rows)})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", action="append", help="case name or path (repeatable; default data16m, paper70)")
    ap.add_argument("--lv-load", action="append", choices=("pst", "continuous"),
                    help="low-voltage load rule (repeatable; default both)")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--only", action="append", help="corridor a-b (repeatable; default every corridor)")
    ap.add_argument("--closed-loop", metavar="SCHEME", help="also sweep with this MPC scheme in the loop")
    ap.add_argument("--closed-loop-case", default="paper70", help="case of the closed-loop sweep (default paper70)")
    ap.add_argument("--closed-loop-stride", type=int, default=5,
                    help="closed loop on the open loop's non-survivals and every N-th other corridor (1: all)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (the machine is shared: keep it small)")
    ap.add_argument("--md", help="write the tables as markdown to this file")
    args = ap.parse_args()
    cases = args.case or ["data16m", "paper70"]
    lvs = args.lv_load or ["pst", "continuous"]
    if args.closed_loop_stride < 1:
        ap.error("--closed-loop-stride must be >= 1")
    jobs, cors_of = [], {}
    for case in cases:
        cors = corridors(load_case(case))
        if args.only:
            want = {tuple(int(v) for v in s.split("-")) for s in args.only}
            cors = [c for c in cors if c in want or c[::-1] in want]
        cors_of[case] = cors
        for lv in lvs:
            jobs += [("open", case, lv, a, b, args.duration) for a, b in cors]
    w0 = time.perf_counter()

    def run(jobs):
        if args.jobs > 1:
            with mp.get_context("fork").Pool(args.jobs) as pool:
                return pool.map(_job, jobs, chunksize=4)
        return [_job(j) for j in jobs]

    rows = run(jobs)
    wall_open = time.perf_counter() - w0
    case_cl = args.closed_loop_case
    if args.closed_loop and case_cl in cors_of:
        lv_cl = PowerSystem(load_case(case_cl)).lv_load
        lost = {r["corridor"] for r in rows if r["case"] == case_cl and r["lv_load"] == lv_cl
                and r["class"] not in ("survives", "island")}
        if not any(r["case"] == case_cl and r["lv_load"] == lv_cl for r in rows):
            lost = set()
        cl = [(a, b) for i, (a, b) in enumerate(cors_of[case_cl])
              if f"{a}-{b}" in lost or i % args.closed_loop_stride == 0]
        jobs = [("closed", case_cl, lv_cl, a, b, args.duration, sch) for sch in ("none", args.closed_loop)
                for a, b in cl]
        rows += run(jobs)
    wall = time.perf_counter() - w0
    out = []
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["case"], r["lv_load"], r.get("scheme", "open loop")), []).append(r)
    out.append(f"N-1 sweep, PST's standard disturbance, {args.duration:g} s; {len(rows)} runs in {wall:.1f} s wall "
               f"(open loop {wall_open:.1f} s; {args.jobs} process{'es' if args.jobs > 1 else ''})\n")
    out.append("| case | load model | loop | result | wall per run [s] (median / max) |")
    out.append("|---|---|---|---|---|")
    for (case, lv, loop), rs in groups.items():
        ws = sorted(r["wall_s"] for r in rs)
        out.append(f"| {case} | {lv} | {loop} | {summary_line(rs)} | {ws[len(ws) // 2]:.2f} / {ws[-1]:.2f} |")
    out.append("")
    out.append("| case | load model | loop | corridor | result | detail | ends at [s] | wall [s] |")
    out.append("|---|---|---|---|---|---|---|---|")
    for (case, lv, loop), rs in groups.items():
        for r in rs:
            if r["class"] != "survives":
                det = r["detail"].replace("|", "/")
                out.append(f"| {case} | {lv} | {loop} | {r['corridor']} | {r['class']} | {det} | "
                           f"{r['t_end']:.2f} | {r['wall_s']:.2f} |")
    if args.closed_loop and case_cl in cors_of:
        none = {r["corridor"]: r for r in groups.get((args.closed_loop_case, lv_cl, "none"), [])}
        mpc = {r["corridor"]: r for r in groups.get((args.closed_loop_case, lv_cl, args.closed_loop), [])}
        ok = ("survives", "island")
        better = [c for c in mpc if none[c]["class"] not in ok and mpc[c]["class"] in ok]
        worse = [c for c in mpc if none[c]["class"] in ok and mpc[c]["class"] not in ok]
        out.append("")
        out.append(f"closed loop ({args.closed_loop} against none, {case_cl}, uniform 5 ms, {len(mpc)} corridors): "
                   f"turns a loss into a survival on {', '.join(better) or 'none'}; does harm on "
                   f"{', '.join(worse) or 'none'}")
    text = "\n".join(out)
    print(text)
    if args.md:
        Path(args.md).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
