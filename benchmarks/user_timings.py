"""What a user waits for, in wall seconds: ``gridmpc compare`` on a warm machine and on a first run
(the plant's compiled step not yet cached), and the test suite (all of it, and ``-m "not slow"``).

    python benchmarks/user_timings.py                   # compare warm and cold
    python benchmarks/user_timings.py --tests           # also both test-suite runs (minutes)
    python benchmarks/user_timings.py --only tests      # only the test suite
    python benchmarks/user_timings.py --only not-slow   # only the -m "not slow" run

Each figure is one run (the commands take tens of seconds to minutes: repeats would not fit a
session), printed with the machine (CPU model, cores) and its load: the 1-minute load average
before and after each run, and the CPU time the run used (a loaded machine stretches the wall
time, not the CPU time). "Cold" gives numba an empty cache folder (NUMBA_CACHE_DIR), as on a new
machine; the project's own cache is not touched.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def timed(label: str, argv: list[str], env: dict | None = None) -> float:
    load0 = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.strip()]
    print(f"{label:<34} {wall:8.1f} s wall  {cpu:8.1f} s CPU  load {load0:5.1f} -> {os.getloadavg()[0]:5.1f}"
          f"  rc {p.returncode}  {(lines[-1:] or [''])[0][:80]}", flush=True)
    for ln in lines:               # a figure from a failing run says which tests failed
        if ln.startswith(("FAILED ", "ERROR ")):
            print(f"    {ln[:160]}", flush=True)
    return wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tests", action="store_true", help="also time the test suite (all, and not slow)")
    ap.add_argument("--only", choices=("compare", "tests", "not-slow"), default=None,
                    help="time only this (not-slow: only the -m 'not slow' run of the tests)")
    args = ap.parse_args()
    print(f"machine: {machine()}; load average now {os.getloadavg()[0]:.1f} (1 min)")
    py = sys.executable
    if args.only not in ("tests", "not-slow"):
        with tempfile.TemporaryDirectory() as tmp:
            cold_env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "numba-cache"))
            timed("compare, first run (cold cache)", [py, "-m", "gridmpc.cli", "compare", "-q", "--out",
                                                      str(Path(tmp) / "cold")], cold_env)
            timed("compare, warm", [py, "-m", "gridmpc.cli", "compare", "-q", "--out", str(Path(tmp) / "warm")])
    if args.tests or args.only in ("tests", "not-slow"):
        timed('tests -m "not slow"', [py, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider"])
    if args.tests or args.only == "tests":
        timed("tests, all", [py, "-m", "pytest", "-q", "-p", "no:cacheprovider"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
