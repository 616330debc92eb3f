"""``gridmpc`` command line: a thin shell over the library.

    gridmpc simulate --case data16m --scenario pst-fault-bus1-trip --pst-steps --out out/sim
    gridmpc modes    --case data16m --out out/modes
    gridmpc run      --case paper70 --scenario fault-bus1 --scheme coord2 --out out/run
    gridmpc compare  --case paper70 --scenario fault-bus1 --out out/cmp

Every error caused by input (case, scenario, settings, options) prints one line ``error: ...`` and
exits 2: argparse's own errors included (:class:`Parser`), and before any work for an ``--out`` that
cannot be a folder. ``--help`` shows every option's default (:class:`HelpFormatter`); a test checks
that every option of every user command has a help text.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

from bus_schemas import SchemaError
from plant.errors import GridMPCError

log = logging.getLogger("gridmpc")

#: commands the launcher starts (one process of a distributed run), not meant to be typed
INTERNAL = ("plant", "wams", "area", "recorder")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Adds ``(default: X)`` to an option's help unless it has no default worth showing (None, a
    flag's False) or the help already says it."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if (not action.option_strings or d is None or d is False or d is argparse.SUPPRESS
                or "default" in h.lower() or action.nargs == 0):
            return h
        return f"{h} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one ``error: ...`` line (exit 2), like every other
    input error, and whose help shows the defaults."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def _load_case(spec: str):
    from plant.case import load_case

    return load_case(spec)


def _load_scenario(spec: str, case_spec: str):
    from plant.scenario import load_scenario

    if spec == "sw_con" and case_spec.endswith(".m"):
        from plant.pst_reader import read_pst_scenario

        sc = read_pst_scenario(Path(case_spec))
        if sc is None:
            raise GridMPCError(f"{case_spec} has no sw_con table")
        return sc
    return load_scenario(spec)


def _system(args):
    from plant.system import PowerSystem

    case = _load_case(args.case)
    compat = None
    if getattr(args, "pst_compat", None) is not None:
        compat = args.pst_compat
    return PowerSystem(case, pst_compat=compat, lv_load=getattr(args, "lv_load", None))


def _step_diagnosis(ps, sc, args) -> str:
    """Why a run diverged, when the step is beyond Heun's stability limit of the case's modes."""
    import numpy as np

    from plant.linearize import heun_step_limit, linearize

    h = max(hs for _, hs in sc.pst_steps) if args.pst_steps else args.step
    cap = ps.case.option("max_step")
    if args.pst_steps and cap is not None:
        h = min(h, cap)
    if ps.starting_motors:   # no equilibrium to linearize about: the start's own limit, the flux at standstill
        from plant.models.induction import flux_eigenvalues

        eig = flux_eigenvalues(ps.mot.take(ps.mot.starting), 1.0)
    else:
        eig = np.linalg.eigvals(linearize(ps).A)
    h_max, lam = heun_step_limit(eig)
    if h <= h_max:
        return ""
    return (f"; the largest step, {h:g} s, is beyond Heun's stability limit for this case, {h_max:.4g} s "
            f"(set by the eigenvalue {lam.real:.4g}{lam.imag:+.4g}j s^-1): use a uniform --step below it")


def cmd_simulate(args) -> int:
    from plant.errors import RunStopped, SimulationError
    from plant.checks import check_duration
    from plant.simulator import Simulator

    from .figures import plot_response
    from .results import columns, timeseries_table, write_csv, write_json
    from .stops import exit_code, stop_line, stop_record

    t0 = time.perf_counter()
    if args.duration is not None:
        check_duration(args.duration)
    ps = _system(args)
    sc = _load_scenario(args.scenario, args.case)
    if args.overspeed_trip is not None and not (args.overspeed_trip > 1.0):
        raise GridMPCError(f"--overspeed-trip must be a speed above 1 pu, got {args.overspeed_trip:g}")
    monitor = None
    if args.monitor is not None:
        monitor = [m.strip() for m in args.monitor.split(",") if m.strip()]
    sim = Simulator(ps, sc, step=args.step, pst_steps=args.pst_steps, out_of_step=args.out_of_step, monitor=monitor,
                    overspeed_trip=args.overspeed_trip)
    if not args.pst_steps and sim.max_step is not None and args.step > sim.max_step:
        log.warning("step %g s is above case %s's max_step %g s (its stability limit with margin)",
                    args.step, ps.case.name, sim.max_step)
    duration = sc.duration if args.duration is None else args.duration
    stop = None
    try:
        rec = sim.run(duration)
    except RunStopped as exc:
        diag = _step_diagnosis(ps, sc, args)
        if diag:     # a numerical divergence, whatever it looked like: a settings error
            raise SimulationError(f"{exc}{diag}") from None
        stop, rec = exc, sim.rec
    except SimulationError as exc:
        raise SimulationError(f"{exc}{_step_diagnosis(ps, sc, args)}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols, data = timeseries_table(ps, rec)
    write_csv(out / "timeseries.csv", cols, data)
    om = rec.omega()
    summary = {
        "case": ps.case.name, "scenario": sc.name, "duration_s": duration, "duration_requested_s": duration,
        "settings": {"step_s": None if args.pst_steps else args.step, "pst_steps": args.pst_steps,
                     "pst_compat": ps.pst_compat, "network_tol_pu": sim.tol,
                     "case_max_step_s": sim.max_step, "lv_load": ps.lv_load, "out_of_step": sim.out_of_step,
                     "overspeed_trip_pu": sim.overspeed_trip},
        "monitored_lines": sim.monitor_names,
        "events": [{"t": t, "event": d} for t, d in sim.applied],
        "stopped": stop_record(stop),
        "reports": sim.reports, "islands": sim.islands(),
        "steps": sim.n_steps, "samples": rec.n,
        "wall_time_s": sim.wall, "wall_per_sim_s": sim.wall / duration,
        "total_wall_time_s": time.perf_counter() - t0,
        "max_speed_deviation_pu": float(np.max(np.abs(om - 1.0))),
        "compiled_step": ({"steps": sim.kernel.steps, "numpy_steps": sim.n_steps - sim.kernel.steps,
                           "handed_back": dict(sim.kernel.reasons)} if sim.kernel is not None
                          else {"steps": 0, "numpy_steps": sim.n_steps,
                                "why_not": "numba not installed, GRIDMPC_JIT=0, or the case's models are not covered"}),
    }
    write_json(out / "summary.json", summary)
    if not args.no_plot:
        plot_response(out / "response.png", columns(cols, data), title=f"{ps.case.name} / {sc.name}", ps=ps)
    for r in sim.reports:
        if r["kind"] not in ("loss_of_synchronism",) and (stop is None or r["message"] != str(stop)):
            print(r["message"])
    if stop is not None:
        print(stop_line(stop, duration), file=sys.stderr)
        print(f"simulated {sim.t:g} of {duration:g} s of {ps.case.name}/{sc.name} in {sim.wall:.2f} s "
              f"({sim.n_steps} steps); results up to the stop in {out}")
        return exit_code(stop)
    print(f"simulated {duration:g} s of {ps.case.name}/{sc.name} in {sim.wall:.2f} s "
          f"({sim.n_steps} steps); results in {out}")
    return 0


def cmd_modes(args) -> int:
    from plant.linearize import linearize, modal_analysis

    ps = _system(args)
    lm = linearize(ps)
    md = modal_analysis(lm, ps.gen_numbers)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lam = md.eigenvalues
    with open(out / "modes.csv.tmp", "w") as fh:
        fh.write("real,imag,freq_Hz,damping_ratio,dominant_generators\n")
        for k in range(lam.size):
            dom = " ".join(f"G{g}" for g in md.dominant_generators(k))
            fh.write(f"{lam[k].real:.8g},{lam[k].imag:.8g},{md.freq_hz[k]:.6g},{md.damping[k]:.6g},{dom}\n")
    (out / "modes.csv.tmp").replace(out / "modes.csv")
    em = md.electromechanical()
    print(f"{lm.n} states; electromechanical modes 0.1-2 Hz:")
    for k in em:
        print(f"  {md.freq_hz[k]:6.4f} Hz  zeta {100 * md.damping[k]:6.2f} %  "
              f"{' '.join(f'G{g}' for g in md.dominant_generators(k))}")
    return 0


def cmd_powerflow(args) -> int:
    """The case's load flow as PST's loadflow solves it (also for a case without machines, such as
    PST's d2a_vs): buses.csv, lines.csv, summary.json."""
    from plant.case import col_index, load_case
    from plant.powerflow import line_flows, solve_power_flow

    from .results import write_csv, write_json

    case = load_case(args.case, machines=False)
    pf = solve_power_flow(case)
    Sf, St = line_flows(case, pf)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bus = case.tables["bus"]
    write_csv(out / "buses.csv", ["bus", "type", "V_pu", "angle_deg", "Pg_pu", "Qg_pu", "Pl_pu", "Ql_pu"],
              np.column_stack([bus[:, 0], bus[:, col_index("bus", "type")], pf.Vm, pf.theta_deg, pf.Pg, pf.Qg,
                               pf.Pl, pf.Ql]))
    line = case.tables["line"]
    taps = line[:, col_index("line", "tap")] if pf.taps is None else pf.taps
    write_csv(out / "lines.csv", ["from", "to", "P_from_pu", "Q_from_pu", "P_to_pu", "Q_to_pu", "tap"],
              np.column_stack([line[:, 0], line[:, 1], Sf.real, Sf.imag, St.real, St.imag, taps]))
    loss = complex(np.sum(Sf + St))
    at_lim = [] if pf.at_q_limit is None else [int(b) for b in case.bus_numbers[pf.at_q_limit]]
    write_json(out / "summary.json", {"case": case.name, "buses": int(bus.shape[0]), "lines": int(line.shape[0]),
                                      "machines": int(case.n("machine")), "iterations": pf.iterations,
                                      "mismatch_pu": pf.mismatch, "losses_P_pu": loss.real, "losses_Q_pu": loss.imag,
                                      "generation_P_pu": float(pf.Pg.sum()), "load_P_pu": float(pf.Pl.sum()),
                                      "at_reactive_limit": at_lim})
    print(f"power flow of {case.name} ({bus.shape[0]} buses, {line.shape[0]} lines): {pf.iterations} "
          f"iterations, mismatch {pf.mismatch:.2g} pu, losses {loss.real:.4g} pu"
          + (f", generators at a reactive limit at buses {', '.join(map(str, at_lim))}" if at_lim else "")
          + f"; results in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .commands import register

    p = Parser(prog="gridmpc", description=__doc__.split("\n\n")[0],
               epilog=f"{', '.join(INTERNAL)}: internal, started by 'gridmpc launch' (one process each).")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def compat_flags(sp):
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--pst-compat", dest="pst_compat", action="store_true", default=None,
                       help="reproduce PST's numerical quirks (default: the case's option)")
        g.add_argument("--no-pst-compat", dest="pst_compat", action="store_false",
                       help="clean models: limits act on the machine, open lines carry no charging")

    s = sub.add_parser("simulate", help="nonlinear simulation of a scenario")
    s.add_argument("--case", default="data16m", help="case name (data16m, paper70) or .toml/.m path")
    s.add_argument("--scenario", default="flat", help="scenario name or .toml path ('sw_con' for a .m case)")
    s.add_argument("--duration", type=float, default=None, help="run length [s] (default: the scenario's)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--step", type=float, default=0.005, help="uniform integration step [s] (default 0.005)")
    g.add_argument("--pst-steps", action="store_true", help="use the scenario's PST step schedule")
    s.add_argument("--monitor", default=None, metavar="A-B,C-D",
                   help="lines to record, e.g. 1-21,3-101 (at bus A toward B; default: the case's "
                        "monitored lines, PST's lmon_con, else 1-2, 9-8, 1-27 where the case has them)")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--no-plot", action="store_true", help="skip response.png")
    s.add_argument("--lv-load", choices=("pst", "continuous"), default=None,
                   help="non-conforming loads below 0.5 pu: PST's switch or a continuous characteristic "
                        "(default: the case's lv_load option; pst with pst_compat, else continuous)")
    s.add_argument("--out-of-step", choices=("stop", "trip"), default="stop",
                   help="at a loss of synchronism stop the run (default) or trip the units that lost it")
    s.add_argument("--overspeed-trip", type=float, default=None, metavar="PU",
                   help="trip a unit whose speed exceeds PU (e.g. 1.1; default: no overspeed trip)")
    compat_flags(s)
    s.set_defaults(func=cmd_simulate)

    m = sub.add_parser("modes", help="small-signal modes of a case")
    m.add_argument("--case", default="data16m", help="case name (data16m, paper70) or .toml/.m path")
    m.add_argument("--out", required=True, help="output directory (modes.csv)")
    compat_flags(m)
    m.set_defaults(func=cmd_modes)

    pfp = sub.add_parser("powerflow", help="the load flow of a case, as PST's loadflow (machines optional)")
    pfp.add_argument("--case", default="data16m", help="case name (data16m, paper70) or .toml/.m path")
    pfp.add_argument("--out", required=True, help="output directory (buses.csv, lines.csv, summary.json)")
    pfp.set_defaults(func=cmd_powerflow)

    register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if getattr(args, "out", None) is not None:
            from .results import check_out_dir

            check_out_dir(args.out)
        return args.func(args)
    except (GridMPCError, SchemaError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
