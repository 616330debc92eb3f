"""The closed-loop commands: ``gridmpc run`` and ``gridmpc compare``."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from area_controller.schemes import SCHEMES

#: the MPC options every closed-loop command passes on to MPCSettings (None: the settings' default)
MPC_OPTIONS = ("r_tie", "r_input", "feedback", "discretization", "offset_decay")


def _settings(args):
    from area_controller.schemes import MPCSettings

    return MPCSettings(**_mpc_kw(args)).validate()


def _mpc_kw(args) -> dict:
    return {n: getattr(args, n) for n in MPC_OPTIONS if getattr(args, n, None) is not None}


def _setup(args):
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    ps = PowerSystem(load_case(args.case))
    sc = load_scenario(args.scenario)
    return ps, sc


def _estimator(args) -> str:
    """--estimator, else the one the area configuration asks for, else "boundary"."""
    if args.estimator is not None:
        return args.estimator
    from area_controller.areas import config_estimator

    return config_estimator(args.areas) or "boundary"


def write_run(out: Path, res, title: str = "", areas=None) -> dict:
    """timeseries.csv, summary.json and the run's figures (response, inputs, modes)."""
    from .figures import plot_inputs, plot_modes, plot_response
    from .results import columns, timeseries_table, write_csv, write_json

    out.mkdir(parents=True, exist_ok=True)
    cols, data = timeseries_table(res.ps, res.rec, with_inputs=True)
    write_csv(out / "timeseries.csv", cols, data)
    write_json(out / "summary.json", res.summary)
    c = columns(cols, data)
    title = title or f"{res.ps.case.name} / {res.summary.get('scenario', '')} / {res.scheme}"
    plot_response(out / "response.png", c, title=title, areas=areas, ps=res.ps)
    plot_inputs(out / "inputs.png", c, title=f"{title}: control inputs", areas=areas)
    plot_modes(out / "modes.png", [(res.scheme, c, res.summary)], title=f"{title}: measured inter-area modes")
    return res.summary


def _areas(args, ps):
    from area_controller.areas import load_areas

    return load_areas(args.areas, ps)


def cmd_run(args) -> int:
    from plant.checks import check_duration

    from .runner import run_closed_loop

    check_duration(args.duration)
    settings = _settings(args)
    ps, sc = _setup(args)
    res = run_closed_loop(ps, sc, args.scheme, args.duration, areas=args.areas, settings=settings,
                          step=args.step, estimator=_estimator(args), progress=_bar(f"{args.scheme}", enabled=not args.quiet),
                          update_models=not args.no_model_update, after_gen_trip=args.after_gen_trip,
                          state=args.state, pmu_noise=args.pmu_noise, pmu_rate=args.pmu_rate, on_stop="record")
    for u in res.summary.get("model_updates", []):
        print(f"t = {u['t']:.2f} s: {u['note']}")
    s = write_run(Path(args.out), res, areas=_areas(args, ps))
    from .measured_modes import first_damping
    from .stops import exit_code, stop_line

    if res.stopped is not None:
        print(f"{args.scheme}: {stop_line(res.stopped, args.duration)}; results up to the stop in {args.out}",
              file=sys.stderr)
        return exit_code(res.stopped)
    zeta, f, sig = first_damping(s.get("modes_measured", []))
    print(f"{args.scheme}: J_omega = {s['J_omega']:.4e} pu^2 s, J_tie = {s['J_tie']:.4f} pu^2 s, "
          f"inter-area mode on {sig}: {f:.3f} Hz, damping {100 * zeta:.1f} %, wall {res.wall_s:.2f} s; "
          f"results in {args.out}")
    for area, e in (s.get("estimation") or {}).items():
        if e.get("angle_rmse_deg") is not None:
            print(f"  {area}: state estimation RMS error {e['angle_rmse_deg']:.3f} deg, {e['speed_rmse_pu']:.2e} pu")
    return 0


def _bar(desc: str, enabled: bool = True):
    if not enabled:
        return None
    from tqdm import tqdm

    state = {"bar": None}

    def update(k, n):
        if state["bar"] is None:
            state["bar"] = tqdm(total=n, desc=desc, unit="step", leave=False)
        state["bar"].update(k - state["bar"].n)
        if k == n:
            state["bar"].close()
    return update


def cmd_compare(args) -> int:
    from plant.checks import check_duration

    from .report import write_comparison
    from .runner import run_closed_loop

    check_duration(args.duration)
    settings = _settings(args)
    ps, sc = _setup(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    from tqdm import tqdm

    with tqdm(total=len(SCHEMES), desc="schemes", unit="scheme", disable=args.quiet) as bar:
        for scheme in SCHEMES:
            bar.set_postfix_str(scheme)
            res = run_closed_loop(ps, sc, scheme, args.duration, areas=args.areas, settings=settings, step=args.step,
                                  estimator=_estimator(args), update_models=not args.no_model_update,
                                  after_gen_trip=args.after_gen_trip, state=args.state,
                                  pmu_noise=args.pmu_noise, pmu_rate=args.pmu_rate, on_stop="record")
            write_run(out / scheme, res, areas=_areas(args, ps))
            results[scheme] = res
            bar.update(1)
    table = write_comparison(out, results, areas=_areas(args, ps))
    print(table)
    from .stops import exit_code, stop_line

    stopped = [(k, r.stopped) for k, r in results.items() if r.stopped is not None]
    for k, st in stopped:
        print(stop_line(st, args.duration, what=k) + f"; its results up to the stop in {out / k}", file=sys.stderr)
    return max((exit_code(st) for _, st in stopped), default=0)


def _tve(v: str) -> float:
    import argparse
    import math

    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {v!r}") from None
    if not (math.isfinite(x) and 0.0 <= x <= 0.5):
        raise argparse.ArgumentTypeError(f"must be an RMS TVE fraction in [0, 0.5] (0.002 = 0.2 %), got {v}")
    return x


def _rate(v: str) -> float:
    import argparse

    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {v!r}") from None
    if not 10.0 <= x <= 60.0:
        raise argparse.ArgumentTypeError(f"must be 10 to 60 frames/s (IEEE C37.118.1, 60 Hz system), got {v}")
    return x


def state_options(sp) -> None:
    """--state, --pmu-noise, --pmu-rate (run, compare, launch)."""
    sp.add_argument("--state", choices=("pmu", "ideal"), default="pmu",
                    help="where each controller's own-area state comes from: 'pmu' (default: a dynamic state "
                         "estimator on its own PMUs) or 'ideal' (the plant's exact states: a benchmark, not "
                         "deployable)")
    sp.add_argument("--pmu-noise", dest="pmu_noise", type=_tve, default=0.0, metavar="TVE",
                    help="RMS total vector error of every PMU as a fraction (0.002 = 0.2 %%; default 0)")
    sp.add_argument("--pmu-rate", dest="pmu_rate", type=_rate, default=60.0,
                    help="PMU reporting rate [frames/s] (10 to 60; default 60)")


def closed_loop_options(sp) -> None:
    """The options of every closed-loop command (run, compare, launch): case, scenario, areas,
    plant step, the MPC settings, what happens after a topology change, and the output."""
    from area_controller.schemes import MPCSettings

    d = MPCSettings()
    sp.add_argument("--case", default="paper70", help="case name (data16m, paper70) or .toml/.m path")
    sp.add_argument("--scenario", default="fault-bus1", help="scenario name or .toml path")
    sp.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    sp.add_argument("--areas", default="paper70-2areas", help="area configuration name or .toml path")
    sp.add_argument("--step", type=float, default=0.005, help="plant integration step [s]")
    sp.add_argument("--r-tie", dest="r_tie", type=float, default=None,
                    help=f"coord2 tie-line power weight, relative to Q (default {d.r_tie:g})")
    sp.add_argument("--r-input", dest="r_input", type=float, default=None,
                    help=f"input weight, relative to Q (default {d.r_input:g})")
    sp.add_argument("--feedback", choices=("innovation", "paper"), default=None,
                    help="coord1/coord2 output-error term: the model's one-step prediction error, or "
                         f"y_r - y as the paper prints it (default {d.feedback})")
    sp.add_argument("--discretization", choices=("zoh", "euler"), default=None,
                    help=f"discretization of the area models (default {d.discretization})")
    sp.add_argument("--offset-decay", dest="offset_decay", type=float, default=None,
                    help="coord1/coord2: output-error term decays by this factor per control step "
                         f"over the horizon (default {d.offset_decay:g}: held constant, as in the paper)")
    sp.add_argument("--estimator", choices=("boundary", "coi"), default=None,
                    help="equivalents' states from the area's boundary PMUs, or the neighbours' true centre of inertia "
                         "(default: the area configuration's estimator key, else boundary)")
    state_options(sp)
    sp.add_argument("--no-model-update", dest="no_model_update", action="store_true",
                    help="keep the controllers' models of the initial grid after a line trip (the paper's "
                         "setting; by default they are rebuilt for the new topology)")
    sp.add_argument("--after-gen-trip", dest="after_gen_trip", choices=("stop", "keep"), default="stop",
                    help="once a generator trips or is islanded, or a line trip leaves a grid with no steady "
                         "state (no model of it), the controllers stop, PSSs only (stop), or keep going with "
                         "their old models (keep)")
    sp.add_argument("--out", required=True, help="output directory (made if missing; must not be a file)")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def register(sub) -> None:
    r = sub.add_parser("run", help="closed-loop run of one scheme")
    closed_loop_options(r)
    r.add_argument("--scheme", required=True, choices=SCHEMES, help="control scheme")
    r.set_defaults(func=cmd_run)
    c = sub.add_parser("compare", help="run all five schemes, write the comparison and the figures")
    closed_loop_options(c)
    c.set_defaults(func=cmd_compare)
    rp = sub.add_parser("report", help="write DIR/report.html (and its PNGs) for a finished run, compare or launch",
                        description="One self-contained HTML page (images embedded) for the run, comparison or "
                                    "launch in DIR: figures, control inputs, measured modes, faults, QP and latency "
                                    "statistics.")
    rp.add_argument("dir", help="the output folder of gridmpc run, compare or launch")
    rp.add_argument("--threshold", type=float, default=0.05,
                    help="damping ratio drawn as the alarm line on the mode maps")
    rp.set_defaults(func=cmd_report)
    register_processes(sub)


def cmd_report(args) -> int:
    from .run_report import write_report

    path = write_report(Path(args.dir), threshold=args.threshold)
    print(f"report: {path}")
    return 0


# ---------------------------------------------------------------------------------------- distributed


def _proc_config(args):
    from .runtime.runconfig import load_run_config

    path = args.config or os.environ.get("GRIDMPC_CONFIG")
    return load_run_config(path)


def cmd_process(args) -> int:
    """plant / wams / recorder / area: one process of a distributed run.

    With the environment variable ``GRIDMPC_PROFILE=DIR`` the process runs under cProfile and
    writes its statistics to ``DIR/<process>.prof`` when it ends (``python -m pstats``)."""
    prof_dir = os.environ.get("GRIDMPC_PROFILE")
    if not prof_dir:
        return _run_process(args)
    import cProfile

    name = args.area if args.cmd == "area" else args.cmd
    prof = cProfile.Profile()
    try:
        return prof.runcall(_run_process, args)
    finally:
        Path(prof_dir).mkdir(parents=True, exist_ok=True)
        prof.dump_stats(str(Path(prof_dir) / f"{name}.prof"))


def _run_process(args) -> int:
    from .runtime.context import build_context, setup_process

    name = args.area if args.cmd == "area" else args.cmd
    log = setup_process(name, getattr(args, "verbose", False))
    cfg = _proc_config(args)
    ctx = build_context(cfg, only=args.area if args.cmd == "area" else None)
    if args.cmd == "plant":
        from .runtime.plant_proc import main
        return main(ctx, log)
    if args.cmd == "wams":
        from .runtime.wams_proc import main
        return main(ctx, log)
    if args.cmd == "recorder":
        from .runtime.recorder import main
        return main(ctx, log)
    from .runtime.area_proc import main
    return main(ctx, args.area, log)


def cmd_launch(args) -> int:
    from .runtime.launcher import launch
    from .runtime.runconfig import RunConfig

    cfg = RunConfig()
    r, w = cfg.run, cfg.wams
    r.case, r.scenario, r.scheme, r.areas = args.case, args.scenario, args.scheme, args.areas
    r.duration, r.step, r.clock, r.speed, r.seed = args.duration, args.step, args.clock, args.speed, args.seed
    r.out = args.out
    r.estimator = _estimator(args)
    r.state, r.pmu_noise, w.pmu_rate = args.state, args.pmu_noise, args.pmu_rate
    w.latency_ms, w.jitter_ms, w.loss = args.latency_ms, args.jitter_ms, args.loss
    for name in ("timeout_s", "startup_s", "hold_s", "ramp_s", "silent_speed", "max_speed"):
        if getattr(args, name) is not None:
            setattr(r, name, getattr(args, name))
    r.update_models = not args.no_model_update
    r.after_gen_trip = args.after_gen_trip
    if args.c37118_serve:
        w.c37118_serve = args.c37118_serve
    if args.c37118_source:
        w.source, w.c37118_source = "c37118", [e for e in args.c37118_source.split(",") if e.strip()]
    if args.c37118_format:
        w.c37118_format = args.c37118_format
    if args.c37118_idcodes:
        from .runtime.c37118_io import parse_idcodes
        w.c37118_idcodes = parse_idcodes(args.c37118_idcodes)
    if args.pmu_rate is not None:
        w.pmu_rate = args.pmu_rate
    if args.tls or args.tls_dir:
        cfg.bus.tls, cfg.bus.tls_dir = True, args.tls_dir or ""
    cfg.mpc.update(_mpc_kw(args))
    cfg.validate()
    if args.dashboard_wait is not None:
        from plant.errors import GridMPCError

        if not 0 <= args.dashboard_wait <= 3600:
            raise GridMPCError(f"--dashboard-wait must be within 0..3600 s, got {args.dashboard_wait:g}")
        if args.dashboard is None:
            raise GridMPCError("--dashboard-wait needs --dashboard PORT")
    if args.dashboard is not None:
        check_port(args.dashboard)
        print(f"launch: dashboard on http://127.0.0.1:{args.dashboard}/", flush=True)
    rc = launch(cfg, progress=not args.quiet, dashboard=args.dashboard, dashboard_wait=args.dashboard_wait or 0.0)
    from .stops import STOP_CODES, stop_line

    if rc in STOP_CODES:
        import json

        try:
            st = json.loads((Path(args.out) / "summary.json").read_text()).get("stopped")
        except (OSError, ValueError):
            st = None
        line = (stop_line(st, args.duration) if st else
                f"stopped before its end by the plant (exit code {rc}; see {args.out}/logs/plant.log)")
        print(f"{args.scheme}: {line}; results up to the stop in {args.out}{realtime_tail(s_or_none(args.out), cfg)}",
              file=sys.stderr)
    if rc in (0, 5, 6):
        import json

        try:
            s = json.loads((Path(args.out) / "summary.json").read_text())
        except (OSError, ValueError):
            s = {}
        tail = {5: f"; DEGRADED: controller(s) {', '.join(s.get('controllers_lost', [])) or '?'} lost (exit code 5)",
                6: "; the record is INCOMPLETE (a write error, see above; exit code 6)"}.get(rc, "")
        print(f"{args.scheme} ({args.clock}, latency {args.latency_ms:g} ms): J_omega = {s.get('J_omega', float('nan')):.4e}, "
              f"J_tie = {s.get('J_tie', float('nan')):.4f}; results in {args.out}{tail}{realtime_tail(s, cfg)}")
    _launch_report(Path(args.out))
    return rc


BEHIND_SHARE = 0.05   # real time not kept: the plant behind the wall clock at more than this share of PMU intervals


def s_or_none(out) -> dict:
    import json

    try:
        return json.loads((Path(out) / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def realtime_tail(summary: dict, cfg) -> str:
    """The end of a real-time launch's final line when the host did not keep real time: the plant
    fell behind the wall clock at more than BEHIND_SHARE of its PMU intervals (its ``behind``
    counter), so the controllers' data and commands came late (README, Security: real time under
    load). '' otherwise, and always in lockstep."""
    if cfg.run.clock != "realtime":
        return ""
    behind = int((summary.get("processes", {}).get("plant") or {}).get("behind", 0))
    stopped = summary.get("stopped") or {}
    t_end = stopped.get("t") or summary.get("duration_s") or cfg.run.duration or 0.0
    n = max(1, round(float(t_end) * float(cfg.wams.pmu_rate)))
    if behind <= BEHIND_SHARE * n:
        return ""
    return (f"; REAL TIME NOT KEPT: the plant was behind the wall clock at {behind} of {n} PMU intervals "
            f"(the host is too slow or too loaded for --clock realtime at --speed {cfg.run.speed:g})")


def _launch_report(out: Path) -> None:
    """report.html at the end of a launch (whatever its outcome, when there is a record)."""
    from .run_report import ReportError, write_report

    if not ((out / "summary.json").is_file() and (out / "timeseries.csv").is_file()):
        return
    try:
        print(f"report: {write_report(out)}")
    except ReportError as exc:
        print(f"launch: no report ({exc})", file=sys.stderr)
    except Exception as exc:  # noqa: BLE001 - a figure must never turn a finished run into a crash
        print(f"launch: the report failed ({type(exc).__name__}: {exc})", file=sys.stderr)


def check_port(port: int) -> None:
    """GridMPCError unless port is a free TCP port on 127.0.0.1 and the dashboard can run."""
    import socket

    from plant.errors import GridMPCError

    from .runtime.dashboard import missing_packages

    if missing_packages():
        raise GridMPCError(f"the dashboard needs {', '.join(missing_packages())}: pip install -e '.[dashboard]'")

    if not 1 <= port <= 65535:
        raise GridMPCError(f"--port must be 1-65535, got {port}")
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise GridMPCError(f"port {port} on 127.0.0.1 is not free ({exc.strerror})") from None


def cmd_dashboard(args) -> int:
    """The live operator view (gridmpc.runtime.dashboard) of the run configured by --config."""
    from plant.errors import GridMPCError

    if not 1.0 <= args.rate <= 10.0:
        raise GridMPCError(f"--rate must be 1-10 updates per second, got {args.rate:g}")
    if not 0.0 < args.threshold < 1.0:
        raise GridMPCError(f"--threshold must be a damping ratio between 0 and 1, got {args.threshold:g}")
    check_port(args.port)
    cfg = _proc_config(args)
    from .runtime.context import setup_process
    from .runtime.dashboard import serve

    log = setup_process("dashboard", getattr(args, "verbose", False))
    return serve(cfg, args.port, args.rate, args.threshold, log)


def _param_value(v: str):
    low = v.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return v


def cmd_inject(args) -> int:
    """Publish one fault command on the run's fault key and report the owners' answers."""
    import secrets

    from bus_schemas import FaultCommand

    from .runtime.bus import Bus
    from .faults import FaultError, parse

    cfg = _proc_config(args)
    params = {}
    for item in args.params:
        if "=" not in item:
            raise FaultError(f"parameter {item!r} must be written name=value")
        k, v = item.split("=", 1)
        params[k.strip()] = _param_value(v)
    fid = args.id or "i" + secrets.token_hex(3)
    if args.no_check:
        cmd = FaultCommand(sender="injector", seq=1, t_meas=args.at or 0.0, t_send=time.time(), fault_id=fid,
                           kind=args.kind, params=params, t_apply=args.at)
    else:
        spec = parse(args.kind, params, args.at, fid)   # FaultError: printed as "error: ..."
        cmd = None
    with Bus(cfg, "injector") as bus:
        bus.subscribe(bus.keys.fault_ack())
        bus.watch_alive()
        if not bus.wait_for({"plant"}, args.timeout):
            print(f"inject: run {cfg.run.id} not reachable (no plant on the bus)", file=sys.stderr)
            return 3
        # the owner answers and the recorder lists the fault: both must be listening before it is sent
        owner = {"supervisor": "launcher"}.get(spec.owner, spec.owner) if cmd is None else "plant"
        if not bus.wait_for({owner}, args.timeout):
            print(f"inject: run {cfg.run.id} has no {owner} on the bus", file=sys.stderr)
            return 3
        if not bus.wait_for({"recorder"}, min(args.timeout, 5.0)):
            print("inject: warning: no recorder on the bus; the fault will not be in the run's record",
                  file=sys.stderr)
        time.sleep(0.3)       # let the subscription reach the owners
        if cmd is None:
            cmd = spec.command(bus.next_seq(), time.time())
        bus.publish(bus.keys.fault(), cmd)
        end = time.monotonic() + args.timeout
        answers = []
        while time.monotonic() < end:
            got = bus.recv(timeout=0.1)
            if got is not None and got[0] == "fault_ack" and got[2].fault_id == fid:
                a = got[2]
                answers.append(a)
                print(f"{fid}: {'accepted' if a.accepted else 'refused'} by {a.sender}: {a.reason}",
                      file=sys.stdout if a.accepted else sys.stderr)
                break
    if not answers:
        print(f"inject: no component answered fault {fid} within {args.timeout:g} s", file=sys.stderr)
        return 3
    return 0 if answers[0].accepted else 1


def cmd_rearm(args) -> int:
    """Re-arm the do-no-harm guard of an area of a running launch (an OperatorCommand signed with
    the run's operator key); prints the plant's answer. Exit 0 re-armed, 1 refused, 3 no answer."""
    import secrets

    from bus_schemas import OperatorCommand, check_name
    from plant.errors import SettingsError

    from .runtime.bus import Bus

    try:
        check_name("area", args.area)
    except ValueError as exc:
        raise SettingsError(str(exc)) from None
    if not 0 < args.timeout <= 3600:
        raise SettingsError(f"--timeout must be in (0, 3600] s, got {args.timeout:g}")
    cfg = _proc_config(args)
    if not cfg.bus.auth:
        raise SettingsError("the run has message authentication off (bus auth = false): the plant takes no "
                            "operator command over the bus")
    areas = [c for c in cfg.controllers() if c != "central"]
    if args.area not in areas:
        raise SettingsError(f"{args.area!r} is not an area of this run ({', '.join(areas) or 'none'})")
    cid = "rearm-" + secrets.token_hex(4)
    with Bus(cfg, "operator") as bus:
        bus.subscribe(bus.keys.fault_ack())
        bus.watch_alive()
        if not bus.wait_for({"plant"}, args.timeout):
            print(f"rearm: run {cfg.run.id} not reachable (no plant on the bus)", file=sys.stderr)
            return 3
        time.sleep(0.3)       # let the subscription reach the plant
        bus.publish(bus.keys.op(), OperatorCommand(sender="operator", seq=bus.next_seq(), t_meas=0.0, t_send=time.time(),
                                                   command_id=cid, action="rearm", area=args.area,
                                                   reason=args.reason or ""))
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            got = bus.recv(timeout=0.1)
            if got is not None and got[0] == "fault_ack" and got[2].fault_id == cid and got[2].sender == "plant":
                a = got[2]
                print(f"{cid}: {'accepted' if a.accepted else 'refused'} by the plant: {a.reason}",
                      file=sys.stdout if a.accepted else sys.stderr)
                return 0 if a.accepted else 1
    print(f"rearm: the plant did not answer {cid} within {args.timeout:g} s", file=sys.stderr)
    return 3


def cmd_keys(args) -> int:
    """Write a fresh key set (one ``<process>.key`` per process, mode 0600, folder 0700) for a run
    configured without the launcher (docker-compose: mounted as secrets)."""
    from bus_schemas.auth import generate_keyrings, write_keyrings
    from plant.errors import SettingsError

    names = _principals(args)
    try:
        paths = write_keyrings(generate_keyrings(names), args.out)
    except OSError as exc:
        raise SettingsError(f"cannot write the key files to {args.out}: {exc}") from None
    print(f"wrote {len(paths)} key files to {args.out}: {', '.join(p.name for p in paths)} "
          f"(a new key set: restart every process of the run with it)")
    return 0


def _principals(args) -> list[str]:
    """--process names, else every process of --scheme on --areas (SettingsError for a bad name)."""
    from bus_schemas import check_name
    from plant.errors import SettingsError

    from .runtime.runconfig import RunConfig

    names = list(args.process or [])
    if not names:
        cfg = RunConfig()
        cfg.run.scheme, cfg.run.areas = args.scheme, args.areas
        try:
            names = cfg.principals()
        except (OSError, ValueError) as exc:
            raise SettingsError(f"cannot list the processes of scheme {args.scheme} on {args.areas}: {exc}") from None
    for n in names:
        try:
            check_name("process", n)
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
    return names


def cmd_certs(args) -> int:
    """Write a run's TLS material (gridmpc/runtime/tls.py): ca.pem and <process>.pem/.key (0600)."""
    import re

    from plant.errors import SettingsError

    from .runtime.tls import make_certs

    names = _principals(args)
    if not 1 <= args.days <= 3650:
        raise SettingsError(f"--days must be 1 to 3650, got {args.days}")
    for h in args.host:
        if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?", h):
            raise SettingsError(f"--host {h!r} is not a DNS name")
    try:
        make_certs(args.out, names, hosts=args.host, days=args.days)
    except OSError as exc:
        raise SettingsError(f"cannot write the certificates to {args.out}: {exc}") from None
    print(f"wrote ca.pem and the certificates of {', '.join(names)} to {args.out} (a new CA: restart every "
          f"process of the run with it)")
    return 0


def cmd_compose(args) -> int:
    """Write docker-compose.yml, docker/zenohd.json5 (router access control), docker/run.env and
    docker/auth/ for the run's processes under --out (gridmpc/runtime/compose.py)."""
    from plant.errors import SettingsError

    from .runtime.compose import write_deployment

    estimator = args.estimator
    if estimator is None and args.scheme not in ("none", "central"):
        from area_controller.areas import config_estimator

        estimator = config_estimator(args.areas)
    try:
        paths = write_deployment(Path(args.out), args.case, args.scenario, args.scheme, args.areas, estimator,
                                 duration=args.duration)
    except OSError as exc:
        raise SettingsError(f"cannot write the deployment to {args.out}: {exc}") from None
    print(f"wrote {len(paths)} files under {args.out}; make the signing keys with "
          f"`gridmpc keys --scheme {args.scheme} --areas {args.areas} --out {Path(args.out) / 'docker' / 'keys'}`")
    return 0


def register_processes(sub) -> None:
    cp = sub.add_parser("compose", help="write docker-compose.yml and the router's access control for a run")
    cp.add_argument("--out", default=".", help="folder for docker-compose.yml and docker/ (default: here)")
    cp.add_argument("--case", default="paper70", help="case of the run (GRIDMPC_RUN_CASE)")
    cp.add_argument("--scenario", default="fault-bus1", help="scenario of the run")
    cp.add_argument("--scheme", default="coord2", choices=SCHEMES, help="scheme: its processes become the services")
    cp.add_argument("--areas", default="paper70-2areas", help="area configuration name or .toml path")
    cp.add_argument("--estimator", choices=("boundary", "coi"), default=None,
                    help="default: the area configuration's estimator key, else boundary")
    cp.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    cp.set_defaults(func=cmd_compose)
    k = sub.add_parser("keys", help="generate a run's message-authentication keys (one file per process)")
    k.add_argument("--out", required=True, help="folder for the key files (e.g. docker/keys)")
    k.add_argument("--scheme", default="coord2", choices=SCHEMES, help="scheme whose processes get keys")
    k.add_argument("--areas", default="paper70-2areas", help="area configuration (its areas' controllers get keys)")
    k.add_argument("--process", action="append", help="a process to make keys for (repeat; default: every "
                   "process of the scheme, the launcher, the injector and the dashboard)")
    k.set_defaults(func=cmd_keys)
    ce = sub.add_parser("certs", help="make a run's TLS certificates: a CA and one certificate per process")
    ce.add_argument("--out", required=True, help="folder for ca.pem and <process>.pem/.key (e.g. docker/tls)")
    ce.add_argument("--scheme", default="coord2", choices=SCHEMES, help="scheme whose processes get certificates")
    ce.add_argument("--areas", default="paper70-2areas", help="area configuration (its areas' controllers get one)")
    ce.add_argument("--process", action="append", help="a process to make a certificate for (repeat; default: "
                    "every process of the scheme, the launcher, the injector and the dashboard)")
    ce.add_argument("--host", action="append", default=[], help="an extra DNS name the certificates are valid "
                    "for (repeat; e.g. router, the compose router's service name)")
    ce.add_argument("--days", type=int, default=30, help="validity [days] (default 30)")
    ce.set_defaults(func=cmd_certs)
    for name in ("plant", "wams", "recorder"):
        p = sub.add_parser(name, help=f"internal: the {name} process of a distributed run (started by launch)")
        p.add_argument("--config", help="run configuration (default: $GRIDMPC_CONFIG)")
        p.set_defaults(func=cmd_process, area=None)
    a = sub.add_parser("area", help="internal: an area-controller process (or --area central; started by launch)")
    a.add_argument("--area", required=True, help="the area's name in the area configuration, or central")
    a.add_argument("--config", help="run configuration (default: $GRIDMPC_CONFIG)")
    a.set_defaults(func=cmd_process)
    from .runtime.runconfig import RunSection

    d = RunSection()
    la = sub.add_parser("launch", help="run the distributed system: plant, WAMS, controllers, recorder")
    closed_loop_options(la)
    la.add_argument("--scheme", default="coord2", choices=SCHEMES, help="control scheme")
    la.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"),
                    help="lockstep: simulated time, the plant waits for every controller (reproducible); "
                         "realtime: paced to the wall clock")
    la.add_argument("--speed", type=float, default=1.0, help="realtime: simulated seconds per wall second")
    la.add_argument("--latency-ms", dest="latency_ms", type=float, default=0.0,
                    help="WAMS latency of every link [ms] (measurements and commands)")
    la.add_argument("--jitter-ms", dest="jitter_ms", type=float, default=0.0,
                    help="standard deviation of the random part of the latency [ms]")
    la.add_argument("--loss", type=float, default=0.0, help="probability that a message is lost, in [0, 1)")
    la.add_argument("--seed", type=int, default=1, help="seed of the WAMS's random latency and loss")
    la.add_argument("--timeout-s", dest="timeout_s", type=float, default=None,
                    help="lockstep: wall seconds the plant waits for a command before calling its controller "
                         f"silent (default {d.timeout_s:g})")
    la.add_argument("--startup-s", dest="startup_s", type=float, default=None,
                    help=f"wall seconds every process has to join before the launch gives up (default {d.startup_s:g})")
    la.add_argument("--hold-s", dest="hold_s", type=float, default=None,
                    help=f"sim seconds the plant holds a silent controller's last command (default {d.hold_s:g})")
    la.add_argument("--ramp-s", dest="ramp_s", type=float, default=None,
                    help=f"then ramps its inputs to zero over this time (default {d.ramp_s:g})")
    la.add_argument("--max-speed", dest="max_speed", type=float, default=None,
                    help=f"lockstep: at most this many sim seconds per wall second (default {d.max_speed:g}: as fast as it goes)")
    la.add_argument("--silent-speed", dest="silent_speed", type=float, default=None,
                    help="lockstep: at most this many sim seconds per wall second while a controller is "
                         f"silent, so that it has time to come back (default {d.silent_speed:g}; 0 = no limit)")
    la.add_argument("--c37118-serve", dest="c37118_serve", metavar="HOST:PORT", default=None,
                    help="the plant serves the run's PMUs as an IEEE C37.118.2 stream (TCP and UDP) there")
    la.add_argument("--c37118-source", dest="c37118_source", metavar="HOST:PORT[,HOST:PORT...]", default=None,
                    help="realtime: the WAMS ingests these C37.118.2 streams instead of the plant's bus frames")
    la.add_argument("--c37118-format", dest="c37118_format", default=None,
                    choices=("float-polar", "float-rect", "int-polar", "int-rect"),
                    help="phasor and frequency format of the served stream (default float-polar)")
    la.add_argument("--c37118-idcodes", dest="c37118_idcodes", metavar="PMU=IDCODE[,...]", default=None,
                    help="IDCODEs of the PMU blocks (served stream, or an external stream's stations); the others "
                         "get 1001, 1002, ... in placement order")
    la.add_argument("--dashboard", type=int, default=None, metavar="PORT",
                    help="also serve the live operator view (gridmpc dashboard) on http://127.0.0.1:PORT/ "
                         "(default: none)")
    la.add_argument("--dashboard-wait", dest="dashboard_wait", type=float, default=None, metavar="S",
                    help="with --dashboard: before the first step, wait up to S seconds for a browser to open "
                         "the page, so that it sees the whole run (default 0: do not wait)")
    la.add_argument("--tls", action="store_true",
                    help="every Zenoh link over TLS with mutual certificates: a fresh CA and one certificate per "
                         "process in OUT/tls (needs the openssl command)")
    la.add_argument("--tls-dir", dest="tls_dir", default=None, metavar="DIR",
                    help="with TLS, take the certificates from DIR (ca.pem, <process>.pem, <process>.key: "
                         "gridmpc certs) instead of making them")
    la.set_defaults(func=cmd_launch)
    db = sub.add_parser("dashboard", help="the live operator view of a running launch, a web page on 127.0.0.1",
                        description="Serve the live operator view of the run configured by DIR/run.toml: tie flows, "
                                    "angle differences and speeds as strip charts, the mode meter's inter-area modes "
                                    "with a damping alarm, each controller's state, faults and events. It only "
                                    "listens to the bus: the run does not wait for it.")
    db.add_argument("--config", help="the run's run.toml (default: $GRIDMPC_CONFIG)")
    db.add_argument("--port", type=int, default=8050, help="TCP port on 127.0.0.1")
    db.add_argument("--rate", type=float, default=5.0, help="page updates per second (1-10)")
    db.add_argument("--threshold", type=float, default=0.05,
                    help="damping ratio below which a valid inter-area mode raises the alarm")
    db.set_defaults(func=cmd_dashboard)
    from .faults import kinds_help

    inj = sub.add_parser("inject", help="inject a fault into a running distributed run",
                         description="Publish a fault command on the run's fault key, e.g.\n"
                                     "  gridmpc inject --config out/launch/run.toml bus_fault bus=1 duration=0.05 --at 5",
                         epilog=kinds_help())
    inj.add_argument("kind", help="fault kind (see the list below)")
    inj.add_argument("params", nargs="*", help="parameters as name=value (bus=1 duration=0.05 line=1-2 ...)")
    inj.add_argument("--at", type=float, default=None, help="simulation time to apply it [s] (default: now)")
    inj.add_argument("--id", default=None, help="fault id (default: random)")
    inj.add_argument("--config", help="the run's run.toml (default: $GRIDMPC_CONFIG)")
    inj.add_argument("--timeout", type=float, default=10.0, help="wall seconds to wait for the answer")
    inj.add_argument("--no-check", action="store_true",
                     help="send without checking locally (the owners still refuse bad commands)")
    inj.set_defaults(func=cmd_inject)
    ra = sub.add_parser("rearm", help="re-arm the do-no-harm guard of an area of a running launch (operator command)",
                        description="Sign an operator command with the run's operator key (DIR/keys/operator.key) "
                                    "and send it to the plant, which re-arms the area's tripped inputs at once "
                                    "(instead of after guard_quiet_s) and answers.")
    ra.add_argument("--area", required=True, help="the area whose guard to re-arm (e.g. A1)")
    ra.add_argument("--config", help="the run's run.toml (default: $GRIDMPC_CONFIG)")
    ra.add_argument("--reason", default="", help="a note for the record (default: none)")
    ra.add_argument("--timeout", type=float, default=10.0, help="wall seconds to wait for the answer")
    ra.set_defaults(func=cmd_rearm)
