"""CPU of the live operator view (gridmpc dashboard) during a 2-area run: prints the dashboard
process's CPU time over the wall time while the run is live, as a share of one core.

A launch (gridmpc.runtime.launcher.launch, as `gridmpc launch --dashboard PORT --max-speed 1` does) of
coord2 on paper70 / fault-bus1, lockstep held to real time so that the view is fed at the rate an
operator would watch it; a websocket client
(standing in for the browser) takes every snapshot the server sends at its default 5 per second.
CPU from /proc/<pid>/stat (user + system) of the dashboard process, from its first live snapshot
to the end of the run.

    python benchmarks/dashboard_cpu.py [--duration 30]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / TICK


def find_dashboard(cfg: Path) -> int | None:
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"dashboard" in cmd and str(cfg).encode() in cmd:
            return int(d)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    from websockets.sync.client import connect

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = Path(tempfile.mkdtemp(prefix="dashcpu-"))
    sys.path.insert(0, str(ROOT))
    from gridmpc.runtime.launcher import launch as run_launch
    from gridmpc.runtime.runconfig import RunConfig

    rc = RunConfig()
    rc.run.out, rc.run.duration, rc.run.max_speed = str(out), args.duration, 1.0
    rc.run.startup_s = 180.0          # a loaded machine starts the processes slowly
    res = {}
    th = threading.Thread(target=lambda: res.setdefault("rc", run_launch(rc.validate(), progress=False,
                                                                        dashboard=port)))
    th.start()

    class _Launch:                    # what the loop below asks of the launch
        returncode = None

        def poll(self):
            return None if th.is_alive() else res.get("rc")

        def wait(self, timeout=None):
            th.join(timeout)
            self.returncode = res.get("rc")
    launch = _Launch()
    (out / "launch.err").write_text("")
    cfg = out / "run.toml"
    pid = None
    for _ in range(600):
        pid = find_dashboard(cfg) if cfg.exists() else None
        if pid:
            break
        time.sleep(0.1)
    if pid is None:
        sys.exit(f"no dashboard process found ({(out / 'launch.err').read_text()[-800:]})")
    frames, t_first, c_first, last = 0, None, None, None
    stop = threading.Event()
    while launch.poll() is None and not stop.is_set():
        try:
            with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=2) as ws:
                while launch.poll() is None:
                    s = json.loads(ws.recv(timeout=5))
                    if s["t"] > 0 and t_first is None:
                        t_first, c_first = time.monotonic(), cpu_s(pid)
                    frames += t_first is not None      # the live part only
                    if s["stopped"]:
                        last = (time.monotonic(), cpu_s(pid), s["t"], s["counts"])
                        stop.set()
                        break
                    last = (time.monotonic(), cpu_s(pid), s["t"], s["counts"])
        except (OSError, TimeoutError, Exception):  # noqa: BLE001 - not serving yet, or gone
            time.sleep(0.2)
    launch.wait(timeout=120)
    if t_first is None or last is None:
        sys.exit(f"the dashboard never showed live data (launch exit {launch.returncode}: "
                 f"{(out / 'launch.err').read_text()[-800:]})")
    wall = last[0] - t_first
    cpu = last[1] - c_first
    print(f"dashboard CPU over {wall:.1f} s of a live 2-area run (coord2, paper70/fault-bus1, lockstep at real time): "
          f"{cpu:.2f} s = {100 * cpu / wall:.1f} % of one core (target < 10 %)")
    print(f"  {frames} snapshots received over the websocket ({frames / wall:.1f}/s); sim time at the end {last[2]:.1f} s; "
          f"messages handled: {last[3]}")


if __name__ == "__main__":
    main()
