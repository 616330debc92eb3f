"""``gridmpc launch``: the plant, the WAMS, one controller per area and the recorder as separate OS
processes on loopback, supervised until the run ends.

The launcher writes ``run.toml`` (the one configuration every process reads) into the output folder,
gives every process a free loopback port (Zenoh peer mode, multicast scouting off, a full mesh of
explicit endpoints: no router), starts each child in its own process group with its log in
``logs/<process>.log``, shows a progress bar from the plant's heartbeats, and shuts everything down:
on success when the plant and the recorder have finished, on a crashed child, on a timeout and on
Ctrl-C (SIGTERM to each group, SIGKILL after a grace period), so no orphan is left behind.
"""
from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from .runconfig import RunConfig

GRACE_S = 5.0


def free_ports(n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def prepare(cfg: RunConfig) -> Path:
    """Assign run id and endpoints, write run.toml; returns its path."""
    if cfg.run.id == "run":
        cfg.run.id = "r" + secrets.token_hex(4)
    names = cfg.processes() + ["launcher"]
    if cfg.bus.mode == "peer" and not cfg.bus.endpoints:
        cfg.bus.endpoints = {n: f"tcp/127.0.0.1:{p}" for n, p in zip(names, free_ports(len(names)))}
    cfg.validate()
    out = Path(cfg.run.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    path = out / "run.toml"
    cfg.write(path)
    return path


def command(proc: str, cfg_path: Path) -> list[str]:
    base = [sys.executable, "-m", "gridmpc.cli"]
    if proc in ("plant", "wams", "recorder"):
        return base + [proc, "--config", str(cfg_path)]
    return base + ["area", "--area", proc, "--config", str(cfg_path)]


class Supervisor:
    """Starts, watches and stops the children."""

    def __init__(self, cfg: RunConfig, cfg_path: Path):
        self.cfg = cfg
        self.cfg_path = cfg_path
        self.children: dict[str, subprocess.Popen] = {}
        self.logs = {}

    def start(self, name: str) -> subprocess.Popen:
        log = open(Path(self.cfg.run.out) / "logs" / f"{name}.log", "ab")
        self.logs[name] = log
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen(command(name, self.cfg_path), stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True, env=env)
        self.children[name] = p
        return p

    def start_all(self) -> None:
        for name in self.cfg.processes():
            self.start(name)

    def stop_all(self) -> None:
        for p in self.children.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + GRACE_S
        for p in self.children.values():
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        for f in self.logs.values():
            f.close()

    def kill(self, name: str, sig=signal.SIGKILL) -> None:
        p = self.children.get(name)
        if p is not None and p.poll() is None:
            os.killpg(p.pid, sig)


def launch(cfg: RunConfig, progress: bool = True, wall_limit: float | None = None) -> int:
    """Run the distributed system; returns 0 on success."""
    cfg_path = prepare(cfg)
    sup = Supervisor(cfg, cfg_path)
    rc = 1
    bar = None
    watcher = None
    try:
        sup.start_all()
        watcher = _ProgressWatcher(cfg) if progress else None
        limit = wall_limit or (cfg.run.startup_s + 60 + cfg.run.duration * (30.0 if cfg.run.clock == "lockstep"
                                                                            else 2.0 / cfg.run.speed))
        t_end = time.monotonic() + limit
        while True:
            if watcher is not None:
                watcher.update()
            plant = sup.children["plant"].poll()
            rec = sup.children["recorder"].poll()
            crashed = [n for n, p in sup.children.items() if p.poll() not in (None, 0)]
            if crashed:
                print(f"launch: {', '.join(crashed)} exited with an error (see {cfg.run.out}/logs)", file=sys.stderr)
                rc = 2
                break
            if plant == 0 and rec == 0:
                # controllers and WAMS stop on the plant's stop tick
                for p in sup.children.values():
                    try:
                        p.wait(timeout=GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                rc = 0
                break
            if time.monotonic() > t_end:
                print(f"launch: timed out after {limit:.0f} s", file=sys.stderr)
                rc = 3
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("launch: interrupted, stopping every process", file=sys.stderr)
        rc = 130
    finally:
        if watcher is not None:
            watcher.close()
        sup.stop_all()
        del bar
    return rc


class _ProgressWatcher:
    """A tqdm bar fed by the plant's status heartbeats (a read-only bus participant)."""

    def __init__(self, cfg: RunConfig):
        from tqdm import tqdm

        from .bus import Bus

        self.bus = Bus(cfg, "launcher")
        self.bus.subscribe(self.bus.keys.status("plant"))
        self.bar = tqdm(total=cfg.run.duration, unit="sim-s", desc=f"{cfg.run.scheme} {cfg.run.clock}", leave=True,
                        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")

    def update(self) -> None:
        while True:
            got = self.bus.recv(timeout=0.0)
            if got is None:
                return
            msg = got[2]
            self.bar.n = min(self.bar.total, msg.t_meas)
            self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
        self.bus.close()
