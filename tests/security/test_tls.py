"""Zenoh TLS with mutual certificates (``gridmpc launch --tls``, gridmpc/runtime/tls.py): the run's
certificates, and a running launch that a plain-TCP peer, a peer with a certificate of another CA
and a TLS peer without a certificate cannot join (they read nothing, and nothing they publish
reaches a process of the run), while a peer with a certificate of the run reads the run's traffic.

"Cannot join" is shown without guessing a wait: the three strangers connect first and keep
publishing; the run's own observer connects after them, and the strangers are checked only once the
observer has received 200 of the run's messages and the run has gone on for 2 s of simulated time
after that. Zenoh retries a failed connect, so a stranger that could join would have by then.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time

import pytest

from bus_schemas import ControlCommand, Keys
from gridmpc.runtime.runconfig import RunConfig
from plant.errors import SettingsError
from tests.conftest import BackgroundLaunch

needs_openssl = pytest.mark.skipif(not shutil.which("openssl"),
                                   reason="the openssl command (Debian package openssl) makes the run's certificates")


@needs_openssl
def test_certificates_of_a_run(tmp_path):
    from gridmpc.runtime.tls import check_tls_dir, make_certs

    d = make_certs(tmp_path / "tls", ["plant", "A1"], hosts=["router"])
    assert sorted(p.name for p in d.iterdir()) == ["A1.key", "A1.pem", "ca.pem", "plant.key", "plant.pem"]
    assert (d.stat().st_mode & 0o777) == 0o700
    for n in ("plant", "A1"):
        assert (d / f"{n}.key").stat().st_mode & 0o777 == 0o600
        # the independent check: openssl itself verifies the chain, for both uses of the certificate
        for purpose in ("sslserver", "sslclient"):
            v = subprocess.run(["openssl", "verify", "-purpose", purpose, "-CAfile", str(d / "ca.pem"),
                                str(d / f"{n}.pem")], capture_output=True, text=True)
            assert v.returncode == 0 and v.stdout.strip().endswith("OK"), v.stdout + v.stderr
        text = subprocess.run(["openssl", "x509", "-in", str(d / f"{n}.pem"), "-noout", "-subject", "-ext",
                               "subjectAltName"], capture_output=True, text=True, check=True).stdout
        assert f"CN = {n}" in text and "IP Address:127.0.0.1" in text and "DNS:router" in text
    # the CA's private key is nowhere: no further certificate of the run can be issued
    assert not [p for p in tmp_path.rglob("*") if p.is_file() and b"PRIVATE KEY" in p.read_bytes()
                and p.name not in ("plant.key", "A1.key")]
    # a certificate of another CA does not verify against this one
    other = make_certs(tmp_path / "other", ["A1"])
    v = subprocess.run(["openssl", "verify", "-CAfile", str(d / "ca.pem"), str(other / "A1.pem")],
                       capture_output=True, text=True)
    assert v.returncode != 0
    assert check_tls_dir(d, "A1")[2] == d / "A1.key"
    os.chmod(d / "A1.key", 0o644)
    with pytest.raises(SettingsError, match="readable by others"):
        check_tls_dir(d, "A1")
    with pytest.raises(SettingsError, match="wams.pem is missing"):
        check_tls_dir(d, "wams")


def test_tls_settings_are_checked():
    c = RunConfig()
    c.bus.tls = True
    c.bus.endpoints = {"plant": "tcp/127.0.0.1:7447"}
    with pytest.raises(SettingsError, match="not tls/ endpoints"):
        c.validate()
    c.bus.tls, c.bus.endpoints = False, {"plant": "tls/127.0.0.1:7447"}
    with pytest.raises(SettingsError, match="need bus tls = true"):
        c.validate()
    c.bus.tls = "yes"
    with pytest.raises(SettingsError, match="bus tls must be true or false"):
        c.validate()
    from gridmpc.runtime.bus import zenoh_config

    c.bus.tls, c.bus.tls_dir = True, ""
    with pytest.raises(SettingsError, match="has no certificates"):
        zenoh_config(c.validate(), "plant")


@needs_openssl
def test_cli_certs_refuses_bad_input(tmp_path):
    import sys

    def run(*a):
        return subprocess.run([sys.executable, "-m", "gridmpc.cli", "certs", "--out", str(tmp_path / "c"), *a],
                              capture_output=True, text=True)
    for bad in (["--process", "a/b"], ["--host", "a b"], ["--days", "0"]):
        r = run(*bad)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr, (bad, r.stderr)
    r = run("--process", "plant", "--process", "A1")
    assert r.returncode == 0 and (tmp_path / "c" / "A1.pem").exists()


class Session:
    """A Zenoh peer connected to every endpoint of the run: counts what it receives (samples and
    liveliness tokens) and keeps publishing a forged command and holds a forged token of A1."""

    def __init__(self, cfg, proto: str, tls: dict | None):
        import zenoh

        eps = [e.replace("tls/", f"{proto}/", 1) for e in cfg.bus.endpoints.values()]
        conf = {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": eps},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}
        if tls is not None:
            conf["transport"] = {"link": {"tls": tls}}
        self.k = Keys(cfg.run.id)
        self.got: list[str] = []
        self.tokens: list[str] = []
        self.s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.subs = [self.s.declare_subscriber(f"{self.k.prefix}/**", lambda smp: self.got.append(str(smp.key_expr))),
                     self.s.liveliness().declare_subscriber(self.k.alive_all(),
                                                            lambda smp: self.tokens.append(str(smp.key_expr)),
                                                            history=True)]
        self.token = None

    def forge(self) -> None:
        if self.token is None:
            self.token = self.s.liveliness().declare_token(self.k.alive("A1"))
        cmd = ControlCommand(sender="A1", seq=2**62, t_meas=0.0, t_send=0.0, area="A1", u=[0.1] * 8,
                             input_names=tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",), mode="mpc",
                             answers=0.0)
        self.s.put(self.k.ctrl("A1"), cmd.pack())

    def peers(self) -> int:
        return len(list(self.s.info.peers_zid()))

    def close(self) -> None:
        for x in self.subs + ([self.token] if self.token is not None else []):
            x.undeclare()
        self.s.close()


@needs_openssl
@pytest.mark.bus
@pytest.mark.slow
def test_strangers_cannot_join_a_tls_run(tmp_path):
    from gridmpc.runtime.tls import make_certs

    run = BackgroundLaunch(tmp_path / "run", "--tls", "--scenario", "fault-bus1", max_speed=2.0)
    strangers = {}
    observer = None
    try:
        cfg = run.config()
        assert cfg.bus.tls and all(e.startswith("tls/") for e in cfg.bus.endpoints.values())
        rogue = make_certs(tmp_path / "rogue", ["A1"])        # a certificate named A1, of another CA
        ca = os.path.join(cfg.bus.tls_dir, "ca.pem")          # the run's CA certificate is public
        base = {"root_ca_certificate": ca, "enable_mtls": True, "verify_name_on_connect": True}
        strangers = {
            "plain tcp": Session(cfg, "tcp", None),
            "another CA": Session(cfg, "tls", dict(base, **{f"{side}_{what}": str(rogue / f"A1.{ext}")
                                                            for side in ("listen", "connect")
                                                            for what, ext in (("certificate", "pem"),
                                                                              ("private_key", "key"))})),
            "no certificate": Session(cfg, "tls", dict(base, enable_mtls=False)),
        }
        # the run's own observer: the injector's certificate
        from gridmpc.runtime.tls import tls_link_config

        observer = Session(cfg, "tls", tls_link_config(cfg.bus.tls_dir, "injector"))
        end = time.monotonic() + 300
        while len(observer.got) < 200 or not observer.tokens:
            assert time.monotonic() < end, f"the run's observer received {len(observer.got)} messages"
            for s in strangers.values():
                s.forge()
            time.sleep(0.05)
        ticks = lambda: sum(k.endswith("/clock") for k in list(observer.got))   # noqa: E731 - one control period each
        seen = ticks()
        while ticks() < seen + 20:
            assert time.monotonic() < end
            for s in strangers.values():
                s.forge()
            time.sleep(0.05)
        for name, s in strangers.items():
            assert s.got == [k for k in s.got if k == s.k.ctrl("A1")], name   # its own puts only (local)
            assert s.peers() == 0, name
            assert set(s.tokens) <= {s.k.alive("A1")}, name                   # its own token only
        assert observer.peers() > 0 and any(k.endswith("/clock") for k in observer.got)
        assert {observer.k.alive(p) for p in ("plant", "wams", "A1", "A2", "recorder")} <= set(observer.tokens)
    finally:
        for s in list(strangers.values()) + ([observer] if observer else []):
            s.close()
        summary = run.stop()
    procs = summary["processes"]
    # nothing the strangers sent reached the run: no receiver saw (and so counted) a forged command
    assert not any(k.startswith("drop_ctrl") for k in procs["wams"]), procs["wams"]
    assert procs["plant"].get("rejected_auth", 0) == 0 and procs["wams"].get("rejected_auth", 0) == 0
    assert procs["plant"].get("silent", 0) == 0


@needs_openssl
@pytest.mark.bus
@pytest.mark.slow
def test_a_tls_launch_through_a_tls_router(tmp_path):
    """Client mode: every process a client of a Zenoh router (Python Zenoh in router mode) that
    listens on tls/ only and requires the run's certificates; the run completes through it, and a
    client with a certificate of another CA, or over plain TCP, cannot open a session there."""
    import threading

    import zenoh

    from gridmpc.runtime.launcher import free_ports, launch
    from gridmpc.runtime.tls import make_certs, tls_link_config

    cfg = RunConfig()
    cfg.run.out = str(tmp_path / "run")
    cfg.run.duration = 2.0
    # generous wall deadlines (a loaded machine, or the plant's kernel compiled first): no speed dependence
    cfg.run.startup_s, cfg.run.timeout_s = 300.0, 60.0
    tls = make_certs(tmp_path / "tls", cfg.principals() + ["router"])
    rogue = make_certs(tmp_path / "rogue", ["A1"])
    ep = f"tls/127.0.0.1:{free_ports(1)[0]}"
    rconf = {"mode": "router", "listen": {"endpoints": [ep]},
             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
             "transport": {"link": {"tls": tls_link_config(tls, "router")}}}
    cfg.bus.mode, cfg.bus.connect, cfg.bus.tls, cfg.bus.tls_dir = "client", [ep], True, str(tls)
    sconf = {"mode": "client", "connect": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
             "transport": {"link": {"tls": dict(tls_link_config(rogue, "A1"), root_ca_certificate=str(tls / "ca.pem"))}}}
    plain = {"mode": "client", "connect": {"endpoints": [ep.replace("tls/", "tcp/")]},
             "scouting": {"multicast": {"enabled": False}}}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(rconf))):
        res: dict = {}
        th = threading.Thread(target=lambda: res.setdefault("rc", launch(cfg.validate(), progress=False)))
        th.start()
        try:
            # a client must connect to open its session: the router refuses both handshakes
            for conf in (sconf, plain):
                with pytest.raises(zenoh.ZError, match="Unable to connect"):
                    zenoh.open(zenoh.Config.from_json5(json.dumps(conf))).close()
            # while one with a certificate of the run can (the injector's)
            own = dict(sconf, transport={"link": {"tls": tls_link_config(tls, "injector")}})
            zenoh.open(zenoh.Config.from_json5(json.dumps(own))).close()
        finally:
            th.join(timeout=600)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res.get("rc") == 0 and summary["complete"] and summary["J_omega"] > 0
