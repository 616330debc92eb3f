"""Per-key access control of the docker-compose router, over real Zenoh on loopback. The zenohd
image itself is not run (no Docker engine here): the router is Python Zenoh's, of the same release
as the image (1.10.2).

A Zenoh router runs in this process with the very configuration docker-compose gives zenohd
(docker/zenohd.json5: users, access-control rules), only its listen endpoint (a free 127.0.0.1 port)
and the path of its user dictionary (docker/auth/users.txt in the repository instead of the
container's /etc/zenoh/users.txt) replaced. The processes log in as the compose services do: a
gridmpc run configuration from GRIDMPC_BUS_* variables (client mode, GRIDMPC_BUS_USER and
GRIDMPC_BUS_PASSWORD_FILE = docker/auth/<user>.password) and gridmpc.runtime.bus.Bus.

"Not delivered" is proved without sleeping for a guess: after its forbidden puts every sender puts
on a key it may use (a fence); Zenoh keeps the order of one session's messages through the router to
one subscriber, so once the fence has arrived, a forbidden put that the router let through would
have arrived before it. Last, the compose services run as local processes through such a router
and complete a short run: the rules refuse nothing the processes need.
"""
from __future__ import annotations

import itertools
import json
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bus_schemas import ControlCommand, Keys
from gridmpc.runtime.bus import Bus, zenoh_config
from gridmpc.runtime.runconfig import load_run_config
from plant.errors import SettingsError

ROOT = Path(__file__).resolve().parents[2]
ROUTER_CONF = ROOT / "docker" / "zenohd.json5"
AUTH = ROOT / "docker" / "auth"
RUN = "acltest"
K = Keys(RUN)
#: process -> the user it logs in as (docker-compose.yml: the service name)
USER = {"plant": "plant", "wams": "wams", "recorder": "recorder", "A1": "a1", "A2": "a2", "central": "central",
        "injector": "injector", "launcher": "launcher"}
bus = pytest.mark.bus


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router_config(port: int, acl: bool = True) -> zenoh.Config:
    """docker/zenohd.json5 with only the listen endpoint and the dictionary path replaced."""
    conf = zenoh.Config.from_file(str(ROUTER_CONF))
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == "/etc/zenoh/users.txt"
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(AUTH / "users.txt")))
    if not acl:
        conf.insert_json5("access_control/enabled", "false")
    return conf


_KEYS: dict[str, Path] = {}


def keys_dir() -> Path:
    """One message-authentication key set for the processes of these tests (as `gridmpc keys`)."""
    if "dir" not in _KEYS:
        import tempfile

        from bus_schemas.auth import generate_keyrings, write_keyrings

        d = Path(tempfile.mkdtemp(prefix="gridmpc-acl-keys-"))
        write_keyrings(generate_keyrings(list(USER) + ["observer"]), d)
        _KEYS["dir"] = d
    return _KEYS["dir"]


def client_env(endpoint: str, user: str | None, password_file: Path | None = None) -> dict:
    env = {"GRIDMPC_RUN_ID": RUN, "GRIDMPC_BUS_MODE": "client", "GRIDMPC_BUS_CONNECT": endpoint,
           "GRIDMPC_BUS_KEYS_DIR": str(keys_dir())}
    if user is not None:
        env["GRIDMPC_BUS_USER"] = user
        env["GRIDMPC_BUS_PASSWORD_FILE"] = str(password_file or AUTH / f"{user}.password")
    return env


class Router:
    """A router of docker/zenohd.json5 and the Bus of each process, logged in as its user."""

    def __init__(self, acl: bool = True):
        port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.session = zenoh.open(router_config(port, acl))
        self.buses: dict[str, Bus] = {}
        self._decl = []

    def bus(self, proc: str) -> Bus:
        """The Bus of process ``proc`` (``observer``: a second session of the recorder's user, so
        that what it hears has passed the router: a session's own puts reach its own subscribers
        directly)."""
        if proc not in self.buses:
            user = USER["recorder" if proc == "observer" else proc]
            self.buses[proc] = Bus(load_run_config(env=client_env(self.endpoint, user)), proc)
        return self.buses[proc]

    def collect(self, proc: str, key: str) -> list:
        """(key, payload) of every sample that reaches process ``proc`` on ``key``, from now on."""
        got = []
        self._decl.append(self.bus(proc).session.declare_subscriber(
            key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))))
        return got

    def close(self):
        for d in self._decl:
            d.undeclare()
        for b in self.buses.values():
            b.close()
        self.session.close()


def wait_until(pred, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


_MARKERS = itertools.count()


def fence(r: Router, got: list, proc: str, key: str) -> None:
    """Put markers from ``proc`` on ``key`` (which it may use) until one reaches ``got``."""
    s = r.bus(proc).session
    for _ in range(500):
        marker = f"fence {proc} {next(_MARKERS)}".encode()
        s.put(key, marker)
        if wait_until(lambda: (key, marker) in got, 0.05):
            return
    raise AssertionError(f"{proc}'s puts on {key} never arrived")


@pytest.fixture(scope="module")
def router():
    r = Router()
    yield r
    r.close()


# (process, key, the router delivers it): what each process may put on, and what it may not
CASES = [
    ("A1", K.ctrl("A1"), True),
    ("A2", K.ctrl("A2"), True),
    ("central", K.ctrl("central"), True),
    ("A2", K.ctrl("A1"), False),           # another area's command
    ("central", K.ctrl("A1"), False),
    ("wams", K.ctrl("A1"), False),
    ("plant", K.ctrl("A1"), False),
    ("recorder", K.ctrl("A1"), False),
    ("A1", K.ctrl_all(), False),           # a wildcard put would reach every area's subscribers
    ("A1", K.act("A1"), False),            # a controller bypassing the WAMS
    ("A1", K.state("A1"), False),
    ("A1", K.dstate("A1"), False),
    ("A1", K.pdc("A1"), False),
    ("A1", K.pmu("A1", "G10"), False),
    ("A1", K.pmub("A1"), False),
    ("A1", K.clock(), False),
    ("A1", K.trace(), False),
    ("A1", K.fault(), False),
    ("A1", K.fault_ack(), False),
    ("A1", K.status("A1"), True),
    ("A1", K.status("plant"), False),      # only its own status
    ("wams", K.act("A1"), True),
    ("wams", K.act("A2"), True),
    ("wams", K.pdc("A1"), True),
    ("wams", K.dstate("A2"), True),
    ("wams", K.tie("A1"), True),
    ("wams", K.fault_ack(), True),
    ("wams", K.status("wams"), True),
    ("wams", K.state("A1"), False),
    ("wams", K.pmu("A1", "G10"), False),
    ("wams", K.pmub("A1"), False),
    ("wams", K.clock(), False),
    ("plant", K.state("A1"), True),
    ("plant", K.pmu("A1", "G10"), True),
    ("plant", K.pmub("A2"), True),
    ("plant", K.clock(), True),
    ("plant", K.trace(), True),
    ("plant", K.fault_ack(), True),
    ("plant", K.status("plant"), True),
    ("plant", K.act("A1"), False),
    ("plant", K.pdc("A1"), False),
    ("plant", K.fault(), False),
    ("recorder", K.status("recorder"), True),
    ("recorder", K.trace(), False),
    ("injector", K.fault(), True),
    ("injector", K.act("A1"), False),
    ("launcher", K.fault(), True),
    ("launcher", K.status("launcher"), True),
    ("A2", "gridmpc/otherrun/ctrl/A1", False),     # the rules hold for every run id
    ("A1", "gridmpc/otherrun/ctrl/A1", True),
]
FENCE = {p: K.status(p) for p in USER if p != "injector"} | {"injector": K.fault()}


@bus
def test_each_process_may_put_only_on_its_own_keys(router):
    got = router.collect("observer", "gridmpc/**")
    for proc, key in FENCE.items():                        # every sender knows the route to the observer
        fence(router, got, proc, key)
    for n, (proc, key, _) in enumerate(CASES):
        router.bus(proc).session.put(key, f"case {n}".encode())
    for proc, key in FENCE.items():
        fence(router, got, proc, key)
    arrived = {payload for _, payload in got}
    wrong = [(proc, key, "delivered" if f"case {n}".encode() in arrived else "not delivered")
             for n, (proc, key, ok) in enumerate(CASES) if (f"case {n}".encode() in arrived) != ok]
    assert wrong == [], (wrong, sorted(arrived))


def _command(sender: str, area: str) -> ControlCommand:
    return ControlCommand(sender=sender, seq=1, t_meas=1.0, t_send=1.0, area=area, u=np.zeros(2),
                          input_names=("exc_G10", "tcsc_1"), mode="mpc", answers=1.0)


def _recv_until(b: Bus, want: set, timeout: float = 5.0) -> list:
    """Messages (kind, area, sender) that reach ``b`` until every one of ``want`` has arrived (or,
    with an empty ``want``, for ``timeout`` seconds)."""
    seen, end = [], time.monotonic() + timeout
    while (not want or not want <= set(seen)) and time.monotonic() < end:
        m = b.recv(timeout=0.05)
        if m is not None:
            seen.append((m[0], m[1].area, m[2].sender))
    return seen


@bus
def test_a_command_for_area_a1_reaches_the_wams_only_from_a1(router):
    wams, a1, a2 = router.bus("wams"), router.bus("A1"), router.bus("A2")
    wams.subscribe(K.ctrl_all())
    for _ in range(100):           # until both controllers know the route to the WAMS's subscriber
        a1.publish(K.ctrl("A1"), _command("A1", "A1"))
        a2.publish(K.ctrl("A2"), _command("A2", "A2"))
        if {("ctrl", "A1", "A1"), ("ctrl", "A2", "A2")} <= set(_recv_until(wams, set(), 0.05)):
            break
    while wams.recv(timeout=0.2) is not None:
        pass
    a2.publish(K.ctrl("A1"), _command("A1", "A1"))      # A2 posing as A1, on A1's key
    a2.publish(K.ctrl("A2"), _command("A2", "A2"))      # then on its own key (the fence)
    a1.publish(K.ctrl("A1"), _command("A1", "A1"))
    seen = _recv_until(wams, {("ctrl", "A1", "A1"), ("ctrl", "A2", "A2")})
    seen += _recv_until(wams, set(), 0.1)
    # A2's own command came after the spoof on the same session: the spoof would have come first
    assert sorted(seen) == [("ctrl", "A1", "A1"), ("ctrl", "A2", "A2")]
    assert wams.dropped == {}


@bus
def test_wams_delivers_to_the_plant(router):
    got = router.collect("plant", K.act_all())
    fence(router, got, "wams", K.act("A1"))
    assert got and all(key == K.act("A1") for key, _ in got)


@bus
def test_liveliness_tokens_pass_the_router(router):
    plant = router.bus("plant")
    plant.watch_alive()
    router.bus("A1").declare_alive()
    assert plant.wait_for({"A1"}, 5.0)
    # a token on another process's key is refused: A2 posing as the WAMS, then its own token
    spoof = router.bus("A2").session.liveliness().declare_token(K.alive("wams"))
    try:
        router.bus("A2").declare_alive()
        assert plant.wait_for({"A2"}, 5.0)
        time.sleep(0.1)
        assert "wams" not in plant.alive
        # a process that joins later sees the tokens that are already there (history)
        rec = router.bus("recorder")
        rec.watch_alive()
        assert rec.wait_for({"A1", "A2"}, 5.0)
        assert "wams" not in rec.alive
        # and a token that goes away is noticed
        a1 = router.bus("A1")
        a1._token.undeclare()
        a1._token = None
        assert wait_until(lambda: "A1" not in plant.alive and "A1" not in rec.alive)
    finally:
        spoof.undeclare()


@bus
@pytest.mark.parametrize("case", ["wrong password", "unknown user", "no login"])
def test_a_process_without_valid_credentials_cannot_connect(router, tmp_path, case):
    pw = tmp_path / "pw"
    if case == "wrong password":
        pw.write_text((AUTH / "a2.password").read_text())    # another user's password
        env = client_env(router.endpoint, "a1", pw)
    elif case == "unknown user":
        pw.write_text("demo-a1-CHANGE-ME\n")
        env = client_env(router.endpoint, "intruder", pw)
    else:
        env = client_env(router.endpoint, None)
    cfg = load_run_config(env=env)
    with pytest.raises(zenoh.ZError):
        Bus(cfg, "A1").close()
    # the same configuration with the right credentials connects
    ok = load_run_config(env=client_env(router.endpoint, "a1"))
    Bus(ok, "A1").close()


@bus
def test_without_the_access_control_the_spoof_would_arrive():
    """The control experiment: the same router, access control off, lets A2's put on ctrl/A1 through
    (so the refusals above are the ACL's doing, not a quirk of the routing)."""
    r = Router(acl=False)
    try:
        got = r.collect("wams", K.ctrl_all())
        r.bus("A2").session.put(K.ctrl("A1"), b"spoof")
        fence(r, got, "A2", K.ctrl("A2"))
        assert (K.ctrl("A1"), b"spoof") in got
    finally:
        r.close()


# ---------------------------------------------------------------------------------------- the login settings


def test_login_settings_come_from_the_environment():
    cfg = load_run_config(env=client_env("tcp/router:7447", "a1"))
    assert (cfg.bus.user, cfg.bus.password_file) == ("a1", str(AUTH / "a1.password"))
    auth = json.loads(zenoh_config(cfg, "A1").get_json("transport/auth/usrpwd"))
    assert (auth["user"], auth["password"]) == ("a1", (AUTH / "a1.password").read_text().strip())


def test_no_login_by_default_and_none_in_peer_mode():
    cfg = load_run_config(env={"GRIDMPC_BUS_MODE": "client", "GRIDMPC_BUS_CONNECT": "tcp/router:7447"})
    assert json.loads(zenoh_config(cfg, "A1").get_json("transport/auth/usrpwd"))["user"] is None
    peer = load_run_config(env={"GRIDMPC_BUS_USER": "a1", "GRIDMPC_BUS_PASSWORD_FILE": str(AUTH / "a1.password")})
    assert json.loads(zenoh_config(peer, "A1").get_json("transport/auth/usrpwd"))["user"] is None


@pytest.mark.parametrize("user, password_file, match", [
    ("a1", "/nonexistent/a1.password", "cannot be read"),
    ("a1", "", "needs a password_file"),
    ("", str(AUTH / "a1.password"), "user is not"),
    ("a1/x", str(AUTH / "a1.password"), "must be 1-64"),
    ("a1", "EMPTY", "is empty"),
    ("a1", "DIR", "cannot be read"),
])
def test_bad_login_settings_are_refused(tmp_path, user, password_file, match):
    if password_file == "EMPTY":
        password_file = str(tmp_path / "empty")
        Path(password_file).write_text("\n")
    elif password_file == "DIR":
        password_file = str(tmp_path)
    env = {"GRIDMPC_BUS_MODE": "client", "GRIDMPC_BUS_USER": user, "GRIDMPC_BUS_PASSWORD_FILE": password_file}
    with pytest.raises(SettingsError, match=match):
        load_run_config(env=env)


# ---------------------------------------------------------------------------------------- a whole run


@bus
def test_a_compose_run_passes_the_access_control(tmp_path):
    """The services of docker-compose.yml as local processes (their commands, docker/run.env and
    their own environment; the router's address, the output folder and the mounted password files
    mapped to this machine), each logged in as its user at a router of docker/zenohd.json5: a short
    run completes and nothing a process needs is refused."""
    import subprocess
    import sys

    from bus_schemas.auth import generate_keyrings, write_keyrings
    from tests.runtime.test_compose import COMPOSE, _command, _volume_targets, key_secret, load_compose, service_env

    doc = load_compose(COMPOSE.read_text())
    services = doc["services"]
    keys = tmp_path / "keys"              # `gridmpc keys --out docker/keys`, here in a temporary folder
    write_keyrings(generate_keyrings(["plant", "wams", "recorder", "A1", "A2", "launcher", "injector"]), keys)
    port = _free_port()
    router = zenoh.open(router_config(port))
    procs, logs = {}, []
    try:
        for name, svc in services.items():
            if name == "router":
                continue
            env, problems = service_env(name, svc, ROOT)
            assert problems == []
            env = {k: v for k, v in env.items() if k != "GRIDMPC_CONFIG"}
            env.update(GRIDMPC_BUS_CONNECT=f"tcp/127.0.0.1:{port}", GRIDMPC_RUN_OUT=str(tmp_path),
                       GRIDMPC_RUN_DURATION="2", GRIDMPC_RUN_STARTUP_S="30",
                       GRIDMPC_BUS_PASSWORD_FILE=str(ROOT / _volume_targets(svc)[env["GRIDMPC_BUS_PASSWORD_FILE"]]),
                       GRIDMPC_BUS_KEY_FILE=str(keys / Path(key_secret(name, svc, env, doc)[1]).name))
            base = {k: v for k, v in os.environ.items() if not k.startswith("GRIDMPC_")}
            logs.append(open(tmp_path / f"{name}.log", "w"))
            procs[name] = subprocess.Popen([sys.executable, "-m", "gridmpc.cli", *_command(svc)], cwd=ROOT,
                                           env=base | env, stdout=subprocess.DEVNULL, stderr=logs[-1])
        rcs, end = {}, time.monotonic() + 300     # a deadline for a hung run, not a speed test
        for name, p in procs.items():
            try:
                rcs[name] = p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                rcs[name] = "timeout"
        failed = {n: (tmp_path / f"{n}.log").read_text()[-800:] for n, rc in rcs.items() if rc != 0}
        assert all(rc == 0 for rc in rcs.values()), (rcs, failed)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
        router.close()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["complete"]
    assert set(s["messages"]) >= {"act", "clock", "trace", "status"}      # what the recorder listens to
    pr = s["processes"]
    assert pr["A1"]["rx_pdc"] > 0 and pr["A1"]["rx_dstate"] > 0 and pr["A2"]["rx_pdc"] > 0
    assert pr["wams"]["rx_pmub"] == pr["plant"]["tx_pmub"] and pr["wams"]["rx_state"] == pr["plant"]["tx_state"]
    assert pr["wams"]["rx_ctrl"] == pr["A1"]["tx_cmd"] + pr["A2"]["tx_cmd"] > 0
    assert pr["plant"]["rx_act"] == pr["wams"]["tx_dlv"] and pr["plant"]["applied"] > 0
    assert all(c["dropped"] == 0 for c in pr.values())


# ------------------------------------------------------------- generated deployments (gridmpc compose)
class GeneratedRouter(Router):
    """A router of the zenohd.json5 that `gridmpc compose` wrote under ``root``, its users' logins
    from ``root``/docker/auth, signing keys for ``procs``."""

    def __init__(self, root: Path, procs: list[str]):
        from bus_schemas.auth import generate_keyrings, write_keyrings

        port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        conf = zenoh.Config.from_file(str(root / "docker" / "zenohd.json5"))
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(root / "docker/auth/users.txt")))
        self.session = zenoh.open(conf)
        self.buses, self._decl, self.root = {}, [], root
        self.keys = root / "keys"
        write_keyrings(generate_keyrings(procs + ["observer"]), self.keys)

    def bus(self, proc: str) -> Bus:
        if proc not in self.buses:
            user = "recorder" if proc == "observer" else proc.lower()
            env = client_env(self.endpoint, user, self.root / "docker" / "auth" / f"{user}.password")
            env["GRIDMPC_BUS_KEYS_DIR"] = str(self.keys)
            self.buses[proc] = Bus(load_run_config(env=env), proc)
        return self.buses[proc]


@bus
@pytest.mark.parametrize("case, areas", [("paper70", "paper70-2areas"), ("paper70", "paper70-5areas"),
                                         ("npcc48", "npcc48-10areas")])
def test_generated_rules_give_each_area_its_own_keys(tmp_path, case, areas):
    """`gridmpc compose` for 2, 5 and 10 areas: every area's controller logs in as its own user and
    may put on its own command and status keys only, not on another area's."""
    from area_controller.areas import CONFIG_DIR
    from gridmpc.runtime.compose import write_deployment

    import tomllib

    names = [a["name"] for a in tomllib.loads((CONFIG_DIR / f"{areas}.toml").read_text())["area"]]
    write_deployment(tmp_path, case, "flat", "coord2", areas)
    r = GeneratedRouter(tmp_path, ["plant", "wams", "recorder"] + names)
    try:
        got = r.collect("observer", "gridmpc/**")
        for a in names:
            fence(r, got, a, K.status(a))
        cases = []
        for i, a in enumerate(names):
            other = names[(i + 1) % len(names)]
            cases += [(a, K.ctrl(a), True), (a, K.ctrl(other), False), (a, K.status(other), False),
                      (a, K.act(a), False)]
        for n, (proc, key, _) in enumerate(cases):
            r.bus(proc).session.put(key, f"gen case {n}".encode())
        for a in names:
            fence(r, got, a, K.status(a))
        arrived = {payload for _, payload in got}
        wrong = [(p, k) for n, (p, k, ok) in enumerate(cases) if (f"gen case {n}".encode() in arrived) != ok]
        assert wrong == []
        assert len(names) == int(areas.split("-")[1].removesuffix("areas"))
    finally:
        r.close()
