"""What every process of a distributed run builds from the run configuration, identically."""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass

from area_controller.areas import load_areas
from area_controller.build import ControllerBundle, build_controllers
from bus_schemas import Registry
from plant.case import load_case
from plant.errors import ScenarioError
from plant.scenario import Scenario, check_event, load_scenario
from plant.system import PowerSystem

from ..driver import ControllerPort
from .runconfig import LAUNCHER_PID_ENV, RunConfig


@dataclass
class RunContext:
    cfg: RunConfig
    ps: PowerSystem
    scenario: Scenario
    settings: object
    bundles: list[ControllerBundle]
    specs: list[ControllerPort]

    @property
    def areas(self) -> list[str]:
        return [s.name for s in self.specs]

    def registry(self) -> Registry:
        pmus = {c.pmu_id for s in self.specs for c in s.pmus} | {"STATE"}
        return Registry(areas=set(self.areas) or None, pmus=pmus or None,
                        senders=set(self.cfg.processes()) | {"launcher", "injector", "operator"},
                        inputs={s.name: tuple(s.input_names) for s in self.specs} or None)


def build_context(cfg: RunConfig, only: str | None = None) -> RunContext:
    """Case, scenario, MPC settings and the controllers of the scheme (``only``: just that one)."""
    ps = PowerSystem(load_case(cfg.run.case))
    sc = load_scenario(cfg.run.scenario)
    settings = cfg.mpc_settings()
    bundles = build_controllers(ps, cfg.run.scheme, cfg.run.areas, settings, estimator=cfg.run.estimator,
                                only=only if only not in (None, "central") else None, state=cfg.run.state,
                                pmu_noise=cfg.run.pmu_noise)
    specs = [ControllerPort.from_bundle(ps, b, settings.u_max) for b in bundles]
    return RunContext(cfg=cfg, ps=ps, scenario=sc, settings=settings, bundles=bundles, specs=specs)


def check_run(cfg: RunConfig) -> None:
    """Refuse (GridMPCError) what every process would refuse at its start, before any is started: the
    settings, the case and its power flow, the scenario and its events against the case, the area
    configuration. About 0.5 s; what only building the controllers finds (an estimator that cannot
    observe a neighbour) reaches the console through the controller's early exit."""
    cfg.validate()
    ps = PowerSystem(load_case(cfg.run.case))
    sc = load_scenario(cfg.run.scenario)
    for ev in sc.events:
        try:
            check_event(ps.network, ev, ps.gen_numbers)
        except ScenarioError as exc:
            raise ScenarioError(f"scenario {cfg.run.scenario}: {exc}") from None
    if cfg.run.scheme not in ("none", "central"):
        load_areas(cfg.run.areas, ps)


ORPHAN_POLL_S = 1.0   # wall s between two checks that the launcher is still the parent


def setup_process(name: str, verbose: bool = False) -> logging.Logger:
    """Logging to stderr, and SIGTERM turned into a clean exit (so Zenoh objects get closed).

    A process started by a launcher (``GRIDMPC_LAUNCHER_PID`` in its environment) also ends itself
    cleanly, as on SIGTERM, once that launcher is gone (killed without the time to stop its
    children): no orphan runs on, and the recorder keeps what it has."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s", stream=sys.stderr)
    log = logging.getLogger(f"gridmpc.{name}")

    def term(signum, frame):
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, term)
    launcher = os.environ.get(LAUNCHER_PID_ENV, "")
    if launcher.isdigit():
        threading.Thread(target=_exit_when_orphaned, args=(int(launcher), log), daemon=True,
                         name="orphan-watch").start()
    return log


def _exit_when_orphaned(launcher_pid: int, log: logging.Logger) -> None:
    while os.getppid() == launcher_pid:
        threading.Event().wait(ORPHAN_POLL_S)
    log.warning("the launcher (pid %d) is gone: stopping", launcher_pid)
    os.kill(os.getpid(), signal.SIGTERM)
