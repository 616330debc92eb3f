"""Shared fixtures. Systems are built once per session (a PowerSystem is immutable once built;
simulators copy its initial state)."""
from __future__ import annotations

import os
from pathlib import Path

import gridmpc  # noqa: F401,I001  first: BLAS single-threaded as in every gridmpc process (gridmpc/__init__.py)
import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
# the project's shared folder (read-only reference material, not shipped: ../shared beside the
# repository, or GRIDMPC_SHARED, e.g. from a worktree); tests that read it skip without it, saying
# where the file comes from
SHARED = Path(os.environ.get("GRIDMPC_SHARED") or Path(__file__).resolve().parents[2] / "shared")


def read_table(name: str) -> dict[str, np.ndarray]:
    """Read a CSV from tests/data (lines starting with # are comments)."""
    path = DATA / name
    with open(path) as fh:
        lines = [ln for ln in fh if not ln.startswith("#")]
    cols = lines[0].strip().split(",")
    arr = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return {c: arr[:, i] for i, c in enumerate(cols)}


@pytest.fixture(scope="session")
def data16m():
    from plant.case import load_case

    return load_case("data16m")


@pytest.fixture(scope="session")
def ps16(data16m):
    from plant.system import PowerSystem

    return PowerSystem(data16m)


@pytest.fixture(scope="session")
def ps16_nopss():
    from plant.case import load_case
    from plant.system import PowerSystem

    c = load_case("data16m")
    c.tables["pss"] = c.tables["pss"][:0]
    return PowerSystem(c)


@pytest.fixture(scope="session")
def ps70():
    from plant.case import load_case
    from plant.system import PowerSystem

    return PowerSystem(load_case("paper70"))


PAPER_AREAS5 = {g: "NETS" if g <= 9 else "NYPS" if g <= 13 else f"A{g - 11}" for g in range(1, 17)}


def observer_config(run_cfg):
    """Zenoh configuration of a test's own session joining a running launch (peer mode, connected
    to every process's endpoint, listening on none)."""
    import json

    import zenoh

    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": list(run_cfg.bus.endpoints.values())},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}))


class ThreadLaunch:
    """``launch(cfg)`` in a thread of the test's process, for a test that talks to the run while it
    goes on: ``run_toml`` once the launcher has written it (waits up to ``timeout`` s), ``join``
    for the exit code (None if the run has not ended by then)."""

    def __init__(self, cfg, timeout: float = 30.0, **kw):
        import threading
        import time

        from gridmpc.runtime.launcher import launch

        self.res: dict = {}
        self.thread = threading.Thread(target=lambda: self.res.setdefault("rc", launch(cfg.validate(), progress=False,
                                                                                        **kw)))
        self.thread.start()
        self.run_toml = Path(cfg.run.out) / "run.toml"
        end = time.monotonic() + timeout
        while not self.run_toml.exists() and time.monotonic() < end and self.thread.is_alive():
            time.sleep(0.05)

    def is_alive(self) -> bool:
        return self.thread.is_alive()

    def join(self, timeout: float) -> int | None:
        self.thread.join(timeout=timeout)
        return self.res.get("rc")


class BackgroundLaunch:
    """A ``gridmpc launch`` in a process of its own that goes on (lockstep, held to ``max_speed``)
    until the test has seen what it waits for in the recorder's summary.json (rewritten every 3 s
    while the run goes on), then is stopped with SIGINT, as a user's Ctrl-C (if the test itself is
    killed, the run still ends by itself: 1200 sim s at 4x real time, 5 min). What the test checks
    then depends on events it waited for, not on how fast a loaded machine runs the plant."""

    def __init__(self, out, *args, duration: float = 1200.0, max_speed: float = 4.0):
        import subprocess
        import sys

        self.out = Path(out)
        self.p = subprocess.Popen([sys.executable, "-m", "gridmpc.cli", "launch", "-q", "--duration", str(duration),
                                   "--max-speed", str(max_speed), "--timeout-s", "60", "--startup-s", "300",
                                   *map(str, args), "--out", str(out)],
                                  cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)

    def config(self, timeout: float = 300.0):
        """The run's configuration, once the run is going (the recorder has the plant's status)."""
        from gridmpc.runtime.runconfig import load_run_config

        self._wait(lambda: (self.out / "run.toml").exists(), timeout, "run.toml")
        self.until(lambda s: s["processes"]["plant"]["state"] in ("running", "degraded"), timeout,
                   "the plant running")
        return load_run_config(self.out / "run.toml", env={})

    def summary(self) -> dict:
        import json

        try:
            return json.loads((self.out / "summary.json").read_text())
        except (OSError, ValueError):
            return {}

    def until(self, pred, timeout: float = 300.0, what: str = "the condition") -> dict:
        """The first summary for which ``pred(summary)`` holds (AssertionError after ``timeout``)."""
        def ok():
            try:
                return bool(pred(self.summary()))
            except (KeyError, TypeError, IndexError):
                return False
        self._wait(ok, timeout, what)
        return self.summary()

    def _wait(self, ok, timeout: float, what: str) -> None:
        import time

        end = time.monotonic() + timeout
        while not ok():
            if self.p.poll() is not None:
                raise AssertionError(f"the launch ended (rc {self.p.returncode}) before {what}: {self.p.stderr.read()}")
            if time.monotonic() > end:
                raise AssertionError(f"no {what} within {timeout:g} s; last summary: {self.summary()}")
            time.sleep(0.2)

    def stop(self) -> dict:
        """Ctrl-C: the launcher stops every process; returns the summary the recorder wrote last."""
        import signal
        import subprocess

        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            self.p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.communicate()
        return self.summary()
