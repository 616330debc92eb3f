"""A process of a run stops by itself when the launcher that started it is gone (killed without the
time to stop its children, e.g. a test runner's timeout): no orphan goes on using the machine."""
from __future__ import annotations

import os
import subprocess
import sys
import time

from gridmpc.runtime.runconfig import LAUNCHER_PID_ENV

# the child: a process shell's set-up, then a long wait (what a recorder waiting for a tick does)
CHILD = ("from gridmpc.runtime.context import setup_process\n"
         "import time\n"
         "setup_process('child')\n"
         "print('ready', flush=True)\n"
         "time.sleep(120)\n")
# the parent: starts the child with its own pid in the child's environment, prints the child's pid
# once the child is set up, and exits without stopping it
PARENT = ("import os, subprocess, sys\n"
          f"env = dict(os.environ, {LAUNCHER_PID_ENV}=str(os.getpid()))\n"
          "c = subprocess.Popen([sys.executable, '-c', sys.argv[1]], env=env, stdout=subprocess.PIPE,\n"
          "                     start_new_session=True, text=True)\n"
          "assert c.stdout.readline().strip() == 'ready'\n"
          "print(c.pid, flush=True)\n"
          "os._exit(0)\n")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pid: int, limit_s: float) -> bool:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return False


def test_a_child_stops_when_its_launcher_is_gone():
    env = dict(os.environ)
    env.pop(LAUNCHER_PID_ENV, None)
    out = subprocess.run([sys.executable, "-c", PARENT, CHILD], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    child = int(out.stdout.split()[-1])
    try:
        # one poll (1 s) and a clean exit; the bound only guards against a hang of the test itself
        assert _wait_gone(child, 60.0), "the orphaned child is still running"
    finally:
        if _alive(child):
            os.kill(child, 9)


def test_a_child_without_a_launcher_is_not_watched():
    # docker compose and hand-started processes have no launcher: nothing stops them
    env = dict(os.environ)
    env.pop(LAUNCHER_PID_ENV, None)
    p = subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(2.5)            # more than two polls of the watcher, had it started
        assert p.poll() is None
    finally:
        p.kill()
        p.wait()
