"""A record that survives: whole rows only (a torn row is cut back on restart and on a write
error), write errors said first and survived, a full disk under a real launch (a small tmpfs
when this machine lets us mount one)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridmpc.runtime.recorder import repair_csv
from gridmpc.results import read_csv

ROOT = Path(__file__).resolve().parents[2]
HEADER = b"t,a,b\n"


def test_a_torn_last_row_is_cut_back_to_the_last_whole_one(tmp_path):
    p = tmp_path / "ts.csv"
    p.write_bytes(HEADER + b"0,1,2\n0.01,3,4\n0.02,5")
    assert repair_csv(p, HEADER) == pytest.approx(0.01)
    assert p.read_bytes() == HEADER + b"0,1,2\n0.01,3,4\n"
    p.write_bytes(HEADER + b"0,1")                     # only a torn row
    assert repair_csv(p, HEADER) == -1.0 and p.read_bytes() == HEADER
    p.write_bytes(b"t,x\n0,1\n")                       # other columns: not ours to continue
    assert repair_csv(p, HEADER) is None
    p.write_bytes(b"t,")
    assert repair_csv(p, HEADER) is None
    assert repair_csv(tmp_path / "missing.csv", HEADER) is None


RECORDER = """
import logging, os, resource, signal, sys, types
import numpy as np
from bus_schemas import Trace
from gridmpc.runtime.recorder import RecorderProcess
limit, start, n = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)          # a write beyond the limit fails with EFBIG
if limit:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
logging.basicConfig(stream=sys.stderr)
ctx = types.SimpleNamespace(cfg=types.SimpleNamespace(run=types.SimpleNamespace(out=sys.argv[1])))
rec = RecorderProcess(ctx, logging.getLogger("recorder"))
cols = ("t", "a", "b")
for k in range(start, start + n):
    rows = np.column_stack([np.arange(k * 10, k * 10 + 10) * 0.01, np.full(10, k), np.full(10, -k)])
    rec.on_trace(Trace(sender="plant", seq=k + 1, t_meas=float(rows[-1, 0]), t_send=0.0, columns=cols, data=rows.ravel()))
rec._close_csv()
print(len(rec.write_errors), sum(r.shape[0] for r in rec.rows), rec.t_last)
"""


def _recorder(out: Path, limit: int, start: int, n: int):
    return subprocess.run([sys.executable, "-c", RECORDER, str(out), str(limit), str(start), str(n)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_a_write_error_is_said_first_and_leaves_only_whole_rows(tmp_path):
    """The file size limit (RLIMIT_FSIZE) makes a write fail in the middle of a chunk of rows, as
    a full disk does (EFBIG instead of ENOSPC)."""
    p = _recorder(tmp_path, 3000, 0, 40)
    assert p.returncode == 0, p.stderr
    errors, kept, t_last = p.stdout.split()
    assert int(errors) == 1 and int(kept) == 400 and float(t_last) == pytest.approx(3.99)   # all rows kept for the summary
    assert "cannot write" in p.stderr and "errno 27" in p.stderr and "Traceback" not in p.stderr
    raw = (tmp_path / "timeseries.csv").read_bytes()
    assert raw.endswith(b"\n") and len(raw) <= 3000
    d = read_csv(tmp_path / "timeseries.csv")            # every row whole
    n = d["t"].size
    assert 0 < n < 400 and np.array_equal(d["a"], np.repeat(np.arange(40), 10)[:n])


def test_a_restarted_recorder_goes_on_after_the_last_whole_row(tmp_path):
    assert _recorder(tmp_path, 0, 0, 20).returncode == 0
    with open(tmp_path / "timeseries.csv", "ab") as fh:
        fh.write(b"2.0,20,-2")                            # a row torn by a kill
    p = _recorder(tmp_path, 0, 15, 15)                  # it restarts and gets rows it has in part
    assert p.returncode == 0, p.stderr
    d = read_csv(tmp_path / "timeseries.csv")
    assert np.allclose(d["t"], np.arange(300) * 0.01) and np.array_equal(d["a"], np.repeat(np.arange(30), 10))


def _mount_tmpfs(where: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    return r.returncode == 0


@pytest.mark.bus
@pytest.mark.slow
def test_a_full_disk_under_a_launch(tmp_path, capfd):
    """The output folder on a 400 kB tmpfs: the time series fills it within the run. The recorder
    says so first, keeps the file to whole rows and goes on; the launch ends with exit code 6;
    summary.json and launcher.json are whole (in the room the cut-back row left) or the console says
    why not; no traceback, no .tmp file, no process of the run left."""
    from gridmpc.runtime.launcher import launch
    from gridmpc.runtime.runconfig import RunConfig

    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "400k"):
        pytest.skip("cannot mount a tmpfs here (needs root); the simulated write error above covers the recorder")
    try:
        cfg = RunConfig()
        cfg.run.out = str(disk / "run")
        cfg.run.duration = 5.0
        cfg.run.startup_s, cfg.run.timeout_s = 300.0, 60.0   # generous wall deadlines: no speed dependence
        rc = launch(cfg.validate(), progress=False)
        err = capfd.readouterr().err
        assert rc == 6, err
        assert "launch: recorder: cannot write" in err and "No space left on device" in err
        assert "Traceback" not in err
        out = disk / "run"
        for name in ("summary.json", "launcher.json"):                  # written whole, or said why not
            if (out / name).exists():
                doc = json.loads((out / name).read_text())
                if name == "summary.json":     # the launcher's additions, or why they are not there
                    assert (doc.get("record_problems") and doc["rc"] == 6) or "could not add the process ends" in err
            else:
                assert name in err
        d = read_csv(out / "timeseries.csv")                            # whole rows only
        assert d["t"].size > 10 and (out / "timeseries.csv").read_bytes().endswith(b"\n")
        assert not list(out.glob("*.tmp")) and not list(out.glob("**/.*.tmp"))
        mine = [pid for pid in os.listdir("/proc") if pid.isdigit() and _cmdline(pid).count(str(out / "run.toml"))]
        assert mine == []
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def _cmdline(pid: str) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_realtime_command_latency_is_measured_on_one_clock(tmp_path):
    """Real time: a delivery's wall time minus the wall time of the instant it answers (the plant's
    ClockTick), not wall time minus simulation time (which read ~1.8e12 ms)."""
    import logging
    import types

    from bus_schemas import ClockTick, Delivery
    from gridmpc.runtime.recorder import RecorderProcess

    run = types.SimpleNamespace(out=str(tmp_path), clock="realtime")
    ctx = types.SimpleNamespace(cfg=types.SimpleNamespace(run=run, bus=types.SimpleNamespace(auth=False)))
    rec = RecorderProcess(ctx, logging.getLogger())
    wall0 = 1.8e9
    for k in range(1, 4):
        t = 0.1 * k
        rec.on_tick(ClockTick(sender="plant", seq=k, t_meas=t, t_send=wall0 + t, k=k, period=0.1))
        rec.on_delivery(Delivery(sender="wams", seq=k, t_meas=t, t_send=wall0 + t + 0.004 * k, area="A1", answers=t,
                                 t_apply=wall0 + t + 0.004 * k, lost=False, origin="A1", origin_seq=k,
                                 u=np.zeros(1), input_names=("exc_G10",), mode="mpc"))
    rec.on_delivery(Delivery(sender="wams", seq=9, t_meas=5.0, t_send=wall0 + 5, area="A1", answers=5.0,
                             t_apply=wall0 + 5, lost=False, origin="A1", origin_seq=9, u=np.zeros(1),
                             input_names=("exc_G10",), mode="mpc"))           # no tick seen for it: not counted
    assert np.allclose(rec.latency["A1"], [0.004, 0.008, 0.012], atol=1e-6)
    assert rec.counts["latency_unmatched"] == 1
