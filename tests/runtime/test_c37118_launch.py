"""The closed loop with the PMUs streaming C37.118.2 into the WAMS: ``gridmpc launch --clock realtime
--c37118-serve P --c37118-source P``. What a test can assert without depending on machine speed:
every PMU instant reached the WAMS through the stream (and nothing from the bus), the controllers
acted on the sets, nothing was malformed, the IDCODEs are in run.toml and summary.json. The J_omega
comparison with the bus-fed run is a real-time figure: ``benchmarks/c37118_closed_loop.py``."""
import json

import pytest

from gridmpc.runtime.launcher import free_ports, launch
from gridmpc.runtime.runconfig import RunConfig, load_run_config

pytestmark = [pytest.mark.bus, pytest.mark.slow]


def test_realtime_closed_loop_fed_by_a_c37118_stream(tmp_path):
    cfg = RunConfig()
    # the stream's port and the bus endpoints from one batch: distinct ports
    names = cfg.processes() + ["launcher"]
    *bus, port = free_ports(len(names) + 1)
    cfg.bus.endpoints = {n: f"tcp/127.0.0.1:{p}" for n, p in zip(names, bus)}
    cfg.run.out = str(tmp_path / "c37")
    cfg.run.clock, cfg.run.duration = "realtime", 3.0
    cfg.wams.source, cfg.wams.c37118_source = "c37118", [f"127.0.0.1:{port}"]
    cfg.wams.c37118_serve = f"127.0.0.1:{port}"
    assert launch(cfg.validate(), progress=False) == 0
    out = tmp_path / "c37"
    back = load_run_config(out / "run.toml", env={})
    codes = back.wams.c37118_idcodes
    assert codes and sorted(codes.values()) == list(range(1001, 1001 + len(codes))) and back.wams.c37118_epoch > 0
    s = json.loads((out / "summary.json").read_text())
    assert s["c37118"]["pmu_idcodes"] == codes and s["c37118"]["source"] == "c37118"
    assert s["c37118"]["epoch"] == s["processes"]["plant"]["c37118_epoch"] >= back.wams.c37118_epoch
    w = s["processes"]["wams"]
    n = int(round(3.0 * cfg.wams.pmu_rate)) + 1
    assert w["c37_0_data_frames"] == w["c37_0_decode_frames"] >= n - 1      # the stream carried every instant
    assert w.get("c37_0_before_epoch", 0) == 0                            # held until the run's clock was known
    assert not any(k.startswith("c37_0_bad") or k.endswith(("_crc", "oversize", "truncated")) for k in w)
    assert "rx_pmub" not in w                                             # nothing from the bus
    assert w.get("sets_complete", 0) + w.get("sets_partial", 0) >= 2 * (n - 2)
    for area in ("A1", "A2"):
        assert s["processes"][area]["commands"] > 0
    assert s["processes"]["plant"]["c37serve_data_frames"] >= n - 1
