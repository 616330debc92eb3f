"""Shared fixtures. Systems are built once per session (a PowerSystem is immutable once built;
simulators copy its initial state)."""
from __future__ import annotations

import os
from pathlib import Path

import gridmpc  # noqa: F401,I001  first: BLAS single-threaded as in every gridmpc process (gridmpc/__init__.py)
import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
# the shared folder (../shared beside the repository; GRIDMPC_SHARED names another, e.g. from a worktree)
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
