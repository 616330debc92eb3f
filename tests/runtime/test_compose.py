"""docker-compose.yml, checked without a Docker engine and without network: the services are the
processes of the configured scheme, each runs an existing gridmpc subcommand of the one image, all
are Zenoh clients of the router, and the env block is a valid run configuration. Each process logs
in at the router as its own user (GRIDMPC_BUS_USER = its service name, the password file mounted
from the repository), a user of the router's dictionary with its access-control subject
(docker/zenohd.json5; tests/runtime/test_acl.py checks what the rules let through).

The compose file is kept to a simple YAML subset (block mappings, block lists, scalars, comments;
no anchors, aliases, merge keys, flow style or multi-line scalars) so that the small parser below
reads it; PyYAML is not a dependency, but when it is importable the two parsers must agree.
"""
from __future__ import annotations

import contextlib
import copy
import io
import json
import re
import shlex
from pathlib import Path

import pytest

from bus_schemas import Keys
from gridmpc.runtime import launcher
from gridmpc.cli import build_parser
from gridmpc.runtime.runconfig import NAME_RE, load_run_config
from plant.errors import SettingsError

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
ROUTER_PORT = 7447
PROCESS_COMMANDS = ("plant", "wams", "recorder", "area")   # the subcommands of one process of a run
PER_SERVICE_ENV = ("GRIDMPC_BUS_USER", "GRIDMPC_BUS_PASSWORD_FILE",   # the login and the message keys
                   "GRIDMPC_BUS_KEY_FILE")                              # differ between services
ROUTER_IMAGE = re.compile(r"(docker\.io/)?eclipse/zenoh(:[A-Za-z0-9_.-]+)?")
TOP_KEYS = {"name", "services", "volumes", "networks", "configs", "secrets"}
SERVICE_KEYS = {"image", "build", "command", "entrypoint", "environment", "env_file", "depends_on", "volumes",
                "networks", "restart", "init", "stop_grace_period", "stop_signal", "expose", "ports",
                "container_name", "hostname", "healthcheck", "working_dir", "user", "tty", "labels", "logging",
                "secrets"}


@pytest.fixture(autouse=True)
def _no_gridmpc_env(monkeypatch):
    """Parse the commands as the containers would: no GRIDMPC_CONFIG or other GRIDMPC_* set here."""
    import os

    for k in [k for k in os.environ if k.startswith("GRIDMPC_")]:
        monkeypatch.delenv(k)


# ---------------------------------------------------------------------------------------- YAML subset


class YamlSubsetError(ValueError):
    pass


_KEY = re.compile(r"""([A-Za-z0-9_.\-/]+|"[^"\\]*"|'[^']*'):(?:[ ]+(.*))?""")
_INT = re.compile(r"[-+]?[0-9]+")
_FLOAT = re.compile(r"[-+]?([0-9]+\.[0-9]*|\.[0-9]+)([eE][-+]?[0-9]+)?")


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"" and (i == 0 or line[i - 1] in " -:"):
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _scalar(s: str, no: int):
    if s[0] == '"':
        if len(s) < 2 or not s.endswith('"'):
            raise YamlSubsetError(f"line {no}: unterminated string {s!r}")
        return json.loads(s)
    if s[0] == "'":
        if len(s) < 2 or not s.endswith("'"):
            raise YamlSubsetError(f"line {no}: unterminated string {s!r}")
        return s[1:-1].replace("''", "'")
    if s[0] in "&*!|>[{@`%," or s.startswith(("<<", "? ")) or ": " in s or s.endswith(":"):
        raise YamlSubsetError(f"line {no}: {s!r} is outside the YAML subset (anchor, alias, tag, "
                              f"block or flow scalar, or a mapping where a scalar is expected)")
    if s in ("true", "false"):
        return s == "true"
    if s in ("null", "~"):
        return None
    if _INT.fullmatch(s):
        return int(s)
    if _FLOAT.fullmatch(s):
        return float(s)
    return s


def parse_yaml_subset(text: str):
    """Parse the YAML subset of docker-compose.yml (YamlSubsetError for anything outside it)."""
    lines = []
    for no, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw).rstrip()
        if not line.strip():
            continue
        body = line.lstrip(" ")
        if body.startswith("\t"):
            raise YamlSubsetError(f"line {no}: tab in the indentation")
        lines.append((len(line) - len(body), body, no))
    if not lines:
        return None
    value, i = _block(lines, 0, lines[0][0])
    if i != len(lines):
        raise YamlSubsetError(f"line {lines[i][2]}: unexpected indentation")
    return value


def _is_item(body: str) -> bool:
    return body == "-" or body.startswith("- ")


def _block(lines, i, indent):
    if _is_item(lines[i][1]):
        out = []
        while i < len(lines) and lines[i][0] == indent and _is_item(lines[i][1]):
            item, no = lines[i][1][1:].strip(), lines[i][2]
            i += 1
            if item:
                out.append(_scalar(item, no))
            elif i < len(lines) and lines[i][0] > indent:
                v, i = _block(lines, i, lines[i][0])
                out.append(v)
            else:
                out.append(None)
        return out, i
    out = {}
    while i < len(lines) and lines[i][0] == indent:
        ind, body, no = lines[i]
        m = _KEY.fullmatch(body)
        if m is None:
            raise YamlSubsetError(f"line {no}: {body!r} is not 'key: value' (outside the YAML subset)")
        key = _scalar(m.group(1), no) if m.group(1)[0] in "'\"" else m.group(1)
        if key in out:
            raise YamlSubsetError(f"line {no}: duplicate key {key!r}")
        i += 1
        if m.group(2):
            out[key] = _scalar(m.group(2).strip(), no)
        elif i < len(lines) and (lines[i][0] > indent or (lines[i][0] == indent and _is_item(lines[i][1]))):
            out[key], i = _block(lines, i, lines[i][0])
        else:
            out[key] = None
    return out, i


def load_compose(text: str):
    doc = parse_yaml_subset(text)
    try:
        import yaml
    except ImportError:
        return doc
    assert yaml.safe_load(text) == doc, "PyYAML and the subset parser disagree"
    return doc


# ---------------------------------------------------------------------------------------- the checker


def read_env_file(path: Path) -> tuple[dict, list[str]]:
    """A compose env_file: KEY=VALUE lines, '#' comments. Returns (variables, problems)."""
    env, problems = {}, []
    try:
        text = path.read_text()
    except OSError as exc:
        return {}, [f"env_file {path}: {exc}"]
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        k, eq, v = s.partition("=")
        if not eq or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            problems.append(f"env_file {path.name} line {no}: not KEY=VALUE: {s!r}")
            continue
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
            v = v[1:-1]
        env[k] = v
    return env, problems


def _as_list(v) -> list:
    return [] if v is None else [v] if isinstance(v, str) else list(v)


def _command(svc) -> list | None:
    c = svc.get("command")
    if isinstance(c, str):
        return shlex.split(c)
    if isinstance(c, list) and all(isinstance(x, str) for x in c):
        return c
    return None


def service_env(name: str, svc: dict, root: Path) -> tuple[dict, list[str]]:
    """The environment of a service: its env_file(s), then `environment` (which overrides)."""
    env, problems = {}, []
    for f in _as_list(svc.get("env_file")):
        path = f if isinstance(f, str) else (f or {}).get("path")
        if not isinstance(path, str):
            problems.append(f"{name}: bad env_file entry {f!r}")
            continue
        e, p = read_env_file(root / path)
        env.update(e)
        problems += [f"{name}: {x}" for x in p]
    e = svc.get("environment")
    if isinstance(e, dict):
        env.update({str(k): "" if v is None else str(v).lower() if isinstance(v, bool) else str(v)
                    for k, v in e.items()})
    elif isinstance(e, list):
        for item in e:
            k, eq, v = str(item).partition("=")
            if not eq:
                problems.append(f"{name}: environment entry {item!r} has no value")
            env[k] = v
    elif e is not None:
        problems.append(f"{name}: environment must be a mapping or a list")
    return env, problems


def _depends(svc) -> list:
    d = svc.get("depends_on")
    if isinstance(d, dict):
        return list(d)
    return [] if d is None else list(d) if isinstance(d, list) else [d]


def check_dockerfile(path: Path) -> list[str]:
    try:
        text = path.read_text()
    except OSError:
        return [f"{path.name} does not exist"]
    problems = []
    if not re.search(r"^FROM\s+python:3\.11-slim\b", text, re.M):
        problems.append(f"{path.name}: base image is not python:3.11-slim")
    if not re.search(r"^ENTRYPOINT\s+\[\s*\"gridmpc\"\s*\]", text, re.M):
        problems.append(f"{path.name}: ENTRYPOINT is not [\"gridmpc\"]")
    if not re.search(r"pip install\b[^\n]*\s-e\s+\.", text):
        problems.append(f"{path.name}: the project is not installed editable (scenarios/ must stay next to it)")
    return problems


def _router_problems(name: str, svc: dict, root: Path) -> tuple[set[int], dict, list[str]]:
    """Ports the router listens on (tcp, from --listen/-l), its logins (user -> (password, whether
    the access control has a subject for the user)), and problems."""
    problems, ports, logins = [], set(), {}
    cmd = _command(svc)
    if cmd is None:
        return ports, logins, [f"{name}: the router needs a command (list of str) with --listen"]
    for flag, val in zip(cmd, cmd[1:]):
        if flag in ("--listen", "-l"):
            m = re.fullmatch(r"tcp/(\[[0-9a-fA-F:]*\]|[A-Za-z0-9_.-]+):([0-9]+)", val)
            if m is None:
                problems.append(f"{name}: cannot read listen endpoint {val!r}")
            else:
                ports.add(int(m.group(2)))
    if ROUTER_PORT not in ports:
        problems.append(f"{name}: the router does not listen on tcp port {ROUTER_PORT} (listens on {sorted(ports)})")
    if "--no-multicast-scouting" not in cmd:
        problems.append(f"{name}: multicast scouting is not turned off (--no-multicast-scouting)")
    if "build" in svc:
        problems.append(f"{name}: the router runs the eclipse/zenoh image, it is not built")
    # a router config mounted from the repository must exist and agree with the command line
    mounts = _volume_targets(svc)
    if not any(flag in ("--config", "-c") for flag in cmd):
        problems.append(f"{name}: no router config (--config): no login, no access control")
    for flag, val in zip(cmd, cmd[1:]):
        if flag in ("--config", "-c"):
            host = mounts.get(val)
            if host is None:
                problems.append(f"{name}: config {val} is not mounted from the repository")
                continue
            try:
                text = (root / host).read_text()
                conf = json.loads("\n".join(ln for ln in text.splitlines() if not ln.strip().startswith("//")))
            except (OSError, ValueError) as exc:
                problems.append(f"{name}: cannot read the router config {host}: {exc}")
                continue
            if conf.get("mode", "router") != "router":
                problems.append(f"{name}: {host} does not configure a router")
            if conf.get("scouting", {}).get("multicast", {}).get("enabled", True) is not False:
                problems.append(f"{name}: {host} leaves multicast scouting on")
            eps = conf.get("listen", {}).get("endpoints", [])
            if not any(str(e).endswith(f":{ROUTER_PORT}") for e in eps):
                problems.append(f"{name}: {host} does not listen on port {ROUTER_PORT}")
            l, p = _router_logins(name, host, conf, mounts, root)
            logins.update(l)
            problems += p
    return ports, logins, problems


def _router_logins(name: str, host: str, conf: dict, mounts: dict, root: Path) -> tuple[dict, list[str]]:
    """The users of the router's usrpwd dictionary (mounted from the repository), each with its
    password and whether the router's access control names it in a subject."""
    problems = []
    acl = conf.get("access_control", {})
    if acl.get("enabled") is not True:
        problems.append(f"{name}: {host} does not enable access_control")
    if acl.get("default_permission") != "deny":
        problems.append(f"{name}: {host}: access_control default_permission is not 'deny'")
    subject_users = {u for subj in acl.get("subjects") or [] for u in subj.get("usernames") or []}
    dictionary = conf.get("transport", {}).get("auth", {}).get("usrpwd", {}).get("dictionary_file")
    if not dictionary:
        return {}, problems + [f"{name}: {host} has no transport.auth.usrpwd.dictionary_file (no login)"]
    dhost = mounts.get(dictionary)
    if dhost is None:
        return {}, problems + [f"{name}: the user dictionary {dictionary} is not mounted from the repository"]
    try:
        text = (root / dhost).read_text()
    except OSError as exc:
        return {}, problems + [f"{name}: cannot read the user dictionary {dhost}: {exc}"]
    logins = {}
    for no, line in enumerate(text.splitlines(), 1):
        user, colon, password = line.partition(":")
        if not colon or not user or not password:
            problems.append(f"{name}: {dhost} line {no} is not user:password")
            continue
        logins[user] = (password, user in subject_users)
    return logins, problems


def _volume_targets(svc) -> dict[str, str]:
    """container path -> host path of the service's bind mounts and volumes."""
    out = {}
    for v in _as_list(svc.get("volumes")):
        if isinstance(v, str):
            parts = v.split(":")
            if len(parts) >= 2:
                out[parts[1]] = parts[0]
        elif isinstance(v, dict) and "target" in v:
            out[v["target"]] = v.get("source", "")
    return out


def _cycle(graph: dict[str, list]) -> list | None:
    state = {}

    def visit(n, path):
        if state.get(n) == 1:
            return path[path.index(n):] + [n]
        if state.get(n) == 2 or n not in graph:
            return None
        state[n] = 1
        for m in graph[n]:
            c = visit(m, path + [n])
            if c:
                return c
        state[n] = 2
        return None
    for n in graph:
        c = visit(n, [])
        if c:
            return c
    return None


def check_compose(doc, root: Path = ROOT) -> list[str]:
    """Everything that is wrong with a parsed docker-compose document (empty list: all good)."""
    if not isinstance(doc, dict):
        return ["the compose document is not a mapping"]
    problems = [f"unknown top-level key {k!r}" for k in doc if k not in TOP_KEYS and not str(k).startswith("x-")]
    if doc.get("name") != "gridmpc":
        problems.append(f"top-level name is {doc.get('name')!r}, not 'gridmpc'")
    services = doc.get("services")
    if not isinstance(services, dict) or not services:
        return problems + ["no services"]
    bad = [n for n, s in services.items() if not isinstance(s, dict)]
    if bad:
        return problems + [f"service {n!r} is not a mapping" for n in bad]
    for n, s in services.items():
        problems += [f"{n}: unknown service key {k!r}" for k in s if k not in SERVICE_KEYS]

    # depends_on: defined services only, no cycle
    graph = {n: _depends(s) for n, s in services.items()}
    for n, deps in graph.items():
        problems += [f"{n}: depends_on names the undefined service {d!r}" for d in deps if d not in services]
    cyc = _cycle(graph)
    if cyc:
        problems.append(f"depends_on cycle: {' -> '.join(cyc)}")

    routers = [n for n, s in services.items() if ROUTER_IMAGE.fullmatch(str(s.get("image", "")))]
    if len(routers) != 1:
        return problems + [f"expected exactly one router service (image eclipse/zenoh), found {routers}"]
    router = routers[0]
    ports, logins, p = _router_problems(router, services[router], root)
    problems += p

    parser = build_parser()
    dockerfiles = set()
    procs, envs, cfgs = {}, {}, {}
    for name, svc in services.items():
        if name == router:
            continue
        # the image: built from the repository's Dockerfile, its entrypoint not overridden
        b = svc.get("build")
        if isinstance(b, str):
            ctx, dockerfile = b, "Dockerfile"
        elif isinstance(b, dict):
            ctx, dockerfile = b.get("context", "."), b.get("dockerfile", "Dockerfile")
        else:
            problems.append(f"{name}: no build (every process runs the image of ./Dockerfile)")
            ctx = dockerfile = None
        if ctx is not None:
            path = (root / ctx / dockerfile).resolve()
            if not path.is_file():
                problems.append(f"{name}: {ctx}/{dockerfile} does not exist")
            else:
                dockerfiles.add(path)
        if "entrypoint" in svc:
            problems.append(f"{name}: overrides the image's entrypoint (gridmpc)")
        if router not in _depends(svc):
            problems.append(f"{name}: does not depend on the router {router!r}")

        # the command: an existing gridmpc subcommand of one process, configured by env vars only
        cmd = _command(svc)
        if cmd is None:
            problems.append(f"{name}: no command (a gridmpc subcommand)")
        else:
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                    args = parser.parse_args(cmd)
            except SystemExit:
                msg = err.getvalue().strip().splitlines()
                problems.append(f"{name}: `gridmpc {' '.join(cmd)}` is not a valid gridmpc command"
                                f"{': ' + msg[-1] if msg else ''}")
            else:
                if args.cmd not in PROCESS_COMMANDS:
                    problems.append(f"{name}: `gridmpc {args.cmd}` is not a process of a distributed run")
                else:
                    if getattr(args, "config", None) is not None:
                        problems.append(f"{name}: passes --config; the services are configured by environment only")
                    procs[name] = args.area if args.cmd == "area" else args.cmd

        # the environment: a valid run configuration, client of the router
        env, p = service_env(name, svc, root)
        problems += p
        if "GRIDMPC_CONFIG" in env:
            problems.append(f"{name}: sets GRIDMPC_CONFIG; the services are configured by environment only")
        if env.get("GRIDMPC_BUS_MODE") != "client":
            problems.append(f"{name}: GRIDMPC_BUS_MODE is {env.get('GRIDMPC_BUS_MODE')!r}, not 'client'")
        eps = [e for e in env.get("GRIDMPC_BUS_CONNECT", "").split(",") if e]
        if not eps:
            problems.append(f"{name}: GRIDMPC_BUS_CONNECT is not set")
        for ep in eps:
            m = re.fullmatch(r"tcp/([A-Za-z0-9_.-]+):([0-9]+)", ep)
            if m is None or m.group(1) != router or int(m.group(2)) not in ports:
                problems.append(f"{name}: GRIDMPC_BUS_CONNECT endpoint {ep!r} is not the router "
                                f"(tcp/{router}:{ROUTER_PORT})")
        envs[name] = {k: v for k, v in env.items() if k.startswith("GRIDMPC_")}
        host_env, p = _login_problems(name, svc, envs[name], procs.get(name), logins, root)
        problems += p
        problems += _key_problems(name, svc, envs[name], procs.get(name), doc)
        try:
            cfgs[name] = load_run_config(env=host_env)
        except SettingsError as exc:
            problems.append(f"{name}: the environment is not a valid run configuration: {exc}")
    for path in sorted(dockerfiles):
        problems += check_dockerfile(path)

    # one run: every process sees the same configuration (but for its own login)
    envs = {n: {k: v for k, v in e.items() if k not in PER_SERVICE_ENV} for n, e in envs.items()}
    if len({json.dumps(e, sort_keys=True) for e in envs.values()}) > 1:
        first = next(iter(envs))
        for n, e in envs.items():
            diff = sorted(k for k in set(e) | set(envs[first]) if e.get(k) != envs[first].get(k))
            if diff:
                problems.append(f"{n}: GRIDMPC_* environment differs from {first}'s in {diff}")
    if not cfgs:
        return problems
    cfg = next(iter(cfgs.values()))
    if not NAME_RE.fullmatch(str(cfg.run.id)):
        problems.append(f"run id {cfg.run.id!r} is not 1-64 characters of [A-Za-z0-9_-]")
    if cfg.run.id == "run":
        problems.append("GRIDMPC_RUN_ID is not set (the default id 'run' is shared by every run)")

    # the services are exactly the processes of the scheme, each running its own process
    expected = {p.lower(): p for p in cfg.processes()}
    have = set(services) - {router}
    if have != set(expected):
        problems.append(f"services {sorted(have)} are not the processes of scheme {cfg.run.scheme!r}: "
                        f"{sorted(expected)} (missing {sorted(set(expected) - have)}, extra {sorted(have - set(expected))})")
    for name, proc in procs.items():
        if expected.get(name) != proc:
            problems.append(f"{name}: runs process {proc!r}, expected {expected.get(name)!r}")
        elif _command(services[name]) != _launcher_args(proc):
            problems.append(f"{name}: command {_command(services[name])} is not the launcher's {_launcher_args(proc)}")
    if "plant" in services:
        missing = sorted(set(expected) - {"plant"} - set(_depends(services["plant"])))
        if missing:
            problems.append(f"plant: does not depend on {missing} (it waits for every process anyway)")

    # the bus names the processes use are valid keys of this run
    try:
        keys = Keys(cfg.run.id)
    except ValueError as exc:
        problems.append(f"run id: {exc}")
    else:
        for proc in cfg.processes():
            try:
                if keys.parse_alive(keys.alive(proc)) != proc or keys.parse_status(keys.status(proc)) != proc:
                    problems.append(f"process {proc!r}: its liveliness/status keys do not round-trip")
            except ValueError as exc:
                problems.append(f"process {proc!r}: {exc}")

    # the recorder's output reaches the host
    out = cfg.run.out
    if not out.startswith("/"):
        problems.append(f"GRIDMPC_RUN_OUT={out!r} is not an absolute path in the container")
    if "recorder" in services:
        host = _volume_targets(services["recorder"]).get(out.rstrip("/") or "/")
        if host is None:
            problems.append(f"recorder: no volume mounted on GRIDMPC_RUN_OUT={out!r}")
        elif not host.startswith((".", "/")):
            problems.append(f"recorder: {out} is the named volume {host!r}, not a folder of the host")
    return problems


def _login_problems(name: str, svc: dict, env: dict, proc: str | None, logins: dict,
                    root: Path) -> tuple[dict, list[str]]:
    """The service's login at the router: GRIDMPC_BUS_USER is its service name (the process name in
    lower case), a user of the router's dictionary named by the access control, and
    GRIDMPC_BUS_PASSWORD_FILE, an absolute container path, is mounted from a file of the repository
    holding that user's password. Returns the environment with the password file's host path (to
    load as a run configuration here) and the problems."""
    problems = []
    host_env = dict(env)
    user, pw_file = env.get("GRIDMPC_BUS_USER", ""), env.get("GRIDMPC_BUS_PASSWORD_FILE", "")
    if not user:
        return host_env, [f"{name}: GRIDMPC_BUS_USER is not set (every process logs in at the router)"]
    if user != name or (proc is not None and user != proc.lower()):
        problems.append(f"{name}: GRIDMPC_BUS_USER is {user!r}; the service logs in as its process "
                        f"({name!r}), whose keys the access control grants")
    if user not in logins:
        problems.append(f"{name}: user {user!r} is not in the router's user dictionary")
    elif not logins[user][1]:
        problems.append(f"{name}: user {user!r} has no access_control subject in the router config")
    if not pw_file:
        return host_env, problems + [f"{name}: GRIDMPC_BUS_PASSWORD_FILE is not set"]
    if not pw_file.startswith("/"):
        return host_env, problems + [f"{name}: GRIDMPC_BUS_PASSWORD_FILE={pw_file!r} is not an absolute path"]
    host = _volume_targets(svc).get(pw_file)
    if host is None or not host.startswith((".", "/")):
        return host_env, problems + [f"{name}: GRIDMPC_BUS_PASSWORD_FILE={pw_file} is not mounted from a file "
                                     f"of the repository"]
    path = root / host
    if not path.is_file():
        return host_env, problems + [f"{name}: password file {host} does not exist"]
    host_env["GRIDMPC_BUS_PASSWORD_FILE"] = str(path)
    lines = path.read_text().splitlines()
    if user in logins and (not lines or lines[0].strip() != logins[user][0]):
        problems.append(f"{name}: {host} does not hold user {user!r}'s password of the router's dictionary")
    return host_env, problems


def key_secret(name: str, svc: dict, env: dict, doc) -> tuple[str | None, str | None]:
    """(secret name, host file) of the service's GRIDMPC_BUS_KEY_FILE (``/run/secrets/<secret>``)."""
    path = env.get("GRIDMPC_BUS_KEY_FILE", "")
    if not path.startswith("/run/secrets/"):
        return None, None
    secret = path[len("/run/secrets/"):]
    listed = {x if isinstance(x, str) else (x or {}).get("source") for x in _as_list(svc.get("secrets"))}
    top = doc.get("secrets") if isinstance(doc.get("secrets"), dict) else {}
    entry = top.get(secret)
    if secret not in listed or not isinstance(entry, dict):
        return secret, None
    return secret, entry.get("file")


def _key_problems(name: str, svc: dict, env: dict, proc: str | None, doc) -> list[str]:
    """Message authentication is on and the service's key file is its own process's, a Docker
    secret from docker/keys/<process>.key (made by `gridmpc keys --out docker/keys`)."""
    if str(env.get("GRIDMPC_BUS_AUTH", "true")).lower() != "true":
        return [f"{name}: GRIDMPC_BUS_AUTH turns message authentication off"]
    if not env.get("GRIDMPC_BUS_KEY_FILE"):
        return [f"{name}: GRIDMPC_BUS_KEY_FILE is not set (every process signs with its own keys)"]
    secret, host = key_secret(name, svc, env, doc)
    if secret is None:
        return [f"{name}: GRIDMPC_BUS_KEY_FILE={env['GRIDMPC_BUS_KEY_FILE']} is not a Docker secret (/run/secrets/...)"]
    if host is None:
        return [f"{name}: key secret {secret!r} is not granted to the service or not defined with a file"]
    if proc is not None and host != f"./docker/keys/{proc}.key":
        return [f"{name}: key secret {secret!r} is {host}, not process {proc}'s ./docker/keys/{proc}.key"]
    return []


def _launcher_args(proc: str) -> list[str]:
    """The gridmpc arguments the local launcher gives process ``proc``, without --config."""
    argv = launcher.command(proc, Path("run.toml"))[3:]       # drop "python -m gridmpc.cli"
    i = argv.index("--config")
    return argv[:i] + argv[i + 2:]


# ---------------------------------------------------------------------------------------- tests


@pytest.fixture(scope="module")
def compose_text() -> str:
    return COMPOSE.read_text()


@pytest.fixture(scope="module")
def compose(compose_text):
    return load_compose(compose_text)


def test_the_compose_file_is_in_the_yaml_subset(compose):
    assert set(compose) >= {"name", "services"}
    assert compose["name"] == "gridmpc"


def test_the_compose_file_passes_every_check(compose):
    assert check_compose(compose) == []


def test_services_are_the_processes_of_the_configured_run(compose):
    env, problems = service_env("plant", compose["services"]["plant"], ROOT)
    assert problems == []
    assert env["GRIDMPC_BUS_PASSWORD_FILE"] == "/run/gridmpc/password"     # in the container
    cfg = load_run_config(env=dict(env, GRIDMPC_BUS_PASSWORD_FILE=str(ROOT / "docker/auth/plant.password")))
    r = cfg.run
    assert (r.case, r.scenario, r.scheme, r.areas, r.clock, r.out) == \
        ("paper70", "fault-bus1", "coord2", "paper70-2areas", "lockstep", "/out")
    assert cfg.bus.mode == "client" and cfg.bus.connect == [f"tcp/router:{ROUTER_PORT}"]
    assert cfg.processes() == ["plant", "wams", "recorder", "A1", "A2"]
    assert set(compose["services"]) == {"router", "plant", "wams", "recorder", "a1", "a2"}
    assert compose["services"]["a2"]["command"] == ["area", "--area", "A2"]


def test_each_service_logs_in_as_its_process(compose):
    services = compose["services"]
    router = services["router"]
    _, logins, problems = _router_problems("router", router, ROOT)
    assert problems == []
    assert _volume_targets(router)["/etc/zenoh/users.txt"] == "./docker/auth/users.txt"
    conf = json.loads("\n".join(ln for ln in (ROOT / "docker/zenohd.json5").read_text().splitlines()
                                if not ln.strip().startswith("//")))
    assert conf["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/etc/zenoh/users.txt"
    procs = {"plant": "plant", "wams": "wams", "recorder": "recorder", "a1": "A1", "a2": "A2"}
    for name, proc in procs.items():
        env, problems = service_env(name, services[name], ROOT)
        assert problems == []
        user, pw_file = env["GRIDMPC_BUS_USER"], env["GRIDMPC_BUS_PASSWORD_FILE"]
        assert user == name == proc.lower()
        host = _volume_targets(services[name])[pw_file]
        assert host == f"./docker/auth/{user}.password" and (ROOT / host).is_file()
        assert (ROOT / host).read_text().strip() == logins[user][0] and logins[user][1]
        cfg = load_run_config(env=dict(env, GRIDMPC_BUS_PASSWORD_FILE=str(ROOT / host)))
        assert (cfg.bus.mode, cfg.bus.user) == ("client", user)
    # the demo credentials are marked as such and stay out of the image
    assert "DEMO" in (ROOT / "docker/auth/README.md").read_text()
    ignored = {ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()}
    assert "docker/auth" in ignored


def test_image_and_build_context():
    assert check_dockerfile(ROOT / "Dockerfile") == []
    ignored = {ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()}
    for pattern in (".venv", "out", "runs", ".git"):
        assert pattern in ignored
    assert ignored & {"__pycache__", "**/__pycache__"}
    assert ignored & {"*.egg-info", "**/*.egg-info"}
    # what the image needs at run time is not excluded
    for kept in ("scenarios", "plant", "area_controller", "pyproject.toml", "README.md"):
        assert kept not in ignored


# ---- the checker rejects broken variants


def _svc(doc, name):
    return doc["services"][name]


BROKEN = {
    "unknown subcommand": (lambda d: _svc(d, "plant").update(command=["frobnicate"]), "not a valid gridmpc command"),
    "gridmpc twice": (lambda d: _svc(d, "wams").update(command=["gridmpc", "wams"]), "not a valid gridmpc command"),
    "not a process": (lambda d: _svc(d, "wams").update(command=["modes", "--out", "/out"]), "not a process"),
    "undefined depends_on": (lambda d: _svc(d, "wams")["depends_on"].append("database"), "undefined service 'database'"),
    "depends_on cycle": (lambda d: _svc(d, "wams")["depends_on"].append("plant"), "cycle"),
    "missing area": (lambda d: d["services"].pop("a2"), "not the processes of scheme"),
    "wrong area": (lambda d: _svc(d, "a1").update(command=["area", "--area", "A2"]), "expected 'A1'"),
    "no build": (lambda d: _svc(d, "a1").pop("build"), "no build"),
    "missing Dockerfile": (lambda d: _svc(d, "a1").update(build="docker"), "does not exist"),
    "config file": (lambda d: _svc(d, "recorder")["command"].extend(["--config", "/run.toml"]), "environment only"),
    "peer mode": (lambda d: _svc(d, "wams").update(environment={"GRIDMPC_BUS_MODE": "peer"}), "not 'client'"),
    "wrong router host": (lambda d: _svc(d, "a1").update(environment={"GRIDMPC_BUS_CONNECT": "tcp/zenoh:7447"}),
                          "is not the router"),
    "wrong router port": (lambda d: _svc(d, "a1").update(environment={"GRIDMPC_BUS_CONNECT": "tcp/router:7448"}),
                          "is not the router"),
    "split run": (lambda d: _svc(d, "a2").update(environment={"GRIDMPC_RUN_ID": "other"}), "differs"),
    "bad run id": (lambda d: [s.update(environment=["GRIDMPC_RUN_ID=bad.id"]) for n, s in d["services"].items()
                              if n != "router"], "not a valid run configuration"),
    "bad setting": (lambda d: _svc(d, "wams").update(environment={"GRIDMPC_WAMS_LOSS": "1.5"}),
                    "not a valid run configuration"),
    "no env_file": (lambda d: _svc(d, "plant").pop("env_file"), "GRIDMPC_BUS_CONNECT is not set"),
    "no output volume": (lambda d: _svc(d, "recorder").pop("volumes"), "no volume mounted"),
    "named output volume": (lambda d: _svc(d, "recorder").update(volumes=["results:/out"]), "named volume"),
    "router port": (lambda d: _svc(d, "router").update(command=["--listen", "tcp/[::]:7448", "--no-multicast-scouting"]),
                    "does not listen on tcp port 7447"),
    "router scouting": (lambda d: _svc(d, "router")["command"].remove("--no-multicast-scouting"), "multicast"),
    "no router": (lambda d: _svc(d, "router").update(image="eclipse-mosquitto"), "exactly one router"),
    "no router dependency": (lambda d: _svc(d, "wams").pop("depends_on"), "does not depend on the router"),
    "plant starts first": (lambda d: _svc(d, "plant").update(depends_on=["router"]), "plant: does not depend on"),
    "entrypoint": (lambda d: _svc(d, "wams").update(entrypoint=["python"]), "entrypoint"),
    "typo": (lambda d: _svc(d, "wams").update(depend_on=["router"]), "unknown service key 'depend_on'"),
    "no login": (lambda d: _svc(d, "a1")["environment"].pop("GRIDMPC_BUS_USER"), "GRIDMPC_BUS_USER is not set"),
    "another process's user": (lambda d: _svc(d, "a1")["environment"].update(GRIDMPC_BUS_USER="a2"),
                               "logs in as its process"),
    "unknown user": (lambda d: _svc(d, "a1")["environment"].update(GRIDMPC_BUS_USER="intruder"),
                     "not in the router's user dictionary"),
    "no password file": (lambda d: _svc(d, "a1")["environment"].pop("GRIDMPC_BUS_PASSWORD_FILE"),
                         "GRIDMPC_BUS_PASSWORD_FILE is not set"),
    "relative password file": (lambda d: _svc(d, "a1")["environment"].update(GRIDMPC_BUS_PASSWORD_FILE="pw"),
                               "not an absolute path"),
    "password not mounted": (lambda d: _svc(d, "wams").pop("volumes"), "is not mounted from a file"),
    "password file missing": (lambda d: _svc(d, "a1").update(volumes=["./docker/auth/nobody.password:/run/gridmpc/password:ro"]),
                              "does not exist"),
    "another user's password": (lambda d: _svc(d, "a1").update(volumes=["./docker/auth/a2.password:/run/gridmpc/password:ro"]),
                                "does not hold user 'a1'"),
    "router without config": (lambda d: _svc(d, "router").update(command=["--listen", "tcp/[::]:7447",
                                                                          "--no-multicast-scouting"]),
                              "no login, no access control"),
    "router without dictionary": (lambda d: _svc(d, "router")["volumes"].pop(), "user dictionary"),
    "no name": (lambda d: d.pop("name"), "top-level name"),
    "auth off": (lambda d: _svc(d, "a1")["environment"].update(GRIDMPC_BUS_AUTH="false"), "authentication off"),
    "no key file": (lambda d: _svc(d, "a1")["environment"].pop("GRIDMPC_BUS_KEY_FILE"), "GRIDMPC_BUS_KEY_FILE is not set"),
    "key not a secret": (lambda d: _svc(d, "a1")["environment"].update(GRIDMPC_BUS_KEY_FILE="/keys/a1"),
                         "not a Docker secret"),
    "secret not granted": (lambda d: _svc(d, "a1").pop("secrets"), "not granted"),
    "another process's key": (lambda d: d["secrets"]["a1_key"].update(file="./docker/keys/A2.key"),
                              "not process A1's"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_variants_are_rejected(compose, case):
    mutate, expect = BROKEN[case]
    doc = copy.deepcopy(compose)
    mutate(doc)
    problems = check_compose(doc)
    assert any(expect in p for p in problems), problems


BROKEN_TEXT = """\
name: gridmpc
services:
  router:
    image: eclipse/zenoh
    command: --config /etc/zenoh/zenohd.json5 --listen tcp/[::]:7447 --no-multicast-scouting
    volumes:
      - ./docker/zenohd.json5:/etc/zenoh/zenohd.json5:ro
      - ./docker/auth/users.txt:/etc/zenoh/users.txt:ro
  plant:
    build: .
    command: gridmpc frobnicate
    environment:
      GRIDMPC_RUN_ID: broken
      GRIDMPC_BUS_MODE: client
      GRIDMPC_BUS_CONNECT: tcp/router:7447
      GRIDMPC_BUS_USER: plant
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/plant_key
    secrets:
      - plant_key
    volumes:
      - ./docker/auth/plant.password:/run/gridmpc/password:ro
    depends_on:
      - router
      - simulator
secrets:
  plant_key:
    file: ./docker/keys/plant.key
"""


def test_a_broken_compose_text_is_rejected():
    doc = load_compose(BROKEN_TEXT)
    assert doc["services"]["plant"]["depends_on"] == ["router", "simulator"]
    problems = check_compose(doc)
    assert any("frobnicate" in p and "not a valid gridmpc command" in p for p in problems), problems
    assert any("undefined service 'simulator'" in p for p in problems), problems
    assert any("not the processes of scheme" in p for p in problems), problems
    # the same text with a real subcommand and without the stray dependency: only the missing
    # processes remain wrong
    fixed = load_compose(BROKEN_TEXT.replace("gridmpc frobnicate", "plant").replace("      - simulator\n", ""))
    assert [p for p in check_compose(fixed) if "not the processes" not in p and "does not depend on" not in p
            and "GRIDMPC_RUN_OUT" not in p and "no volume" not in p] == []


@pytest.mark.parametrize("change, expect", [
    (lambda c: c["access_control"].update(enabled=False), "does not enable access_control"),
    (lambda c: c["access_control"].update(default_permission="allow"), "is not 'deny'"),
    (lambda c: c["transport"].pop("auth"), "no transport.auth.usrpwd.dictionary_file"),
])
def test_a_router_config_without_login_or_access_control_is_rejected(change, expect):
    text = (ROOT / "docker/zenohd.json5").read_text()
    conf = json.loads("\n".join(ln for ln in text.splitlines() if not ln.strip().startswith("//")))
    mounts = {"/etc/zenoh/users.txt": "./docker/auth/users.txt"}
    logins, problems = _router_logins("router", "zenohd.json5", conf, mounts, ROOT)
    assert problems == [] and logins["a1"][1]
    change(conf)
    _, problems = _router_logins("router", "zenohd.json5", conf, mounts, ROOT)
    assert any(expect in p for p in problems), problems


def test_a_user_without_an_access_control_subject_is_rejected(compose):
    text = (ROOT / "docker/zenohd.json5").read_text()
    conf = json.loads("\n".join(ln for ln in text.splitlines() if not ln.strip().startswith("//")))
    for subj in conf["access_control"]["subjects"]:
        subj["usernames"] = [u for u in subj["usernames"] if u != "a2"]
    logins, _ = _router_logins("router", "zenohd.json5", conf, {"/etc/zenoh/users.txt": "./docker/auth/users.txt"}, ROOT)
    env, _ = service_env("a2", compose["services"]["a2"], ROOT)
    _, problems = _login_problems("a2", compose["services"]["a2"], env, "A2", logins, ROOT)
    assert any("no access_control subject" in p for p in problems), problems


@pytest.mark.parametrize("text", [
    "services:\n  a: &base\n    build: .\n  b: *base\n",              # anchor / alias
    "services:\n  b:\n    <<: {build: .}\n",                           # merge key, flow mapping
    "services:\n  a:\n    command: [plant]\n",                         # flow sequence
    "services:\n  a:\n    command: |\n      plant\n",                  # block scalar
    "services:\n  a:\n    build: .\n    build: ..\n",                  # duplicate key
    "services:\n  a:\n    build: .\n      extra: 1\n",                 # bad indentation
])
def test_text_outside_the_yaml_subset_is_refused(text):
    with pytest.raises(YamlSubsetError):
        parse_yaml_subset(text)


def test_the_subset_parser_reads_what_compose_means():
    text = ('# c\nname: x  # trailing\nservices:\n  s:\n    command:\n    - area\n    - "--area"\n'
            "    - 'A1'\n    expose:\n      - \"7447\"\n    init: true\n    n: 3\n    url: tcp/[::]:7447\n"
            "    empty:\n    v: ./a:/b:ro\n")
    assert parse_yaml_subset(text) == {"name": "x", "services": {"s": {
        "command": ["area", "--area", "A1"], "expose": ["7447"], "init": True, "n": 3,
        "url": "tcp/[::]:7447", "empty": None, "v": "./a:/b:ro"}}}


# ------------------------------------------------------------- generated deployments (gridmpc compose)
def _router_doc(path: Path) -> dict:
    return json.loads("\n".join(ln for ln in path.read_text().splitlines() if not ln.strip().startswith("//")))


@pytest.mark.parametrize("case, areas, n", [("paper70", "paper70-2areas", 2), ("paper70", "paper70-5areas", 5),
                                            ("npcc48", "npcc48-10areas", 10)])
def test_generated_compose_passes_every_check(tmp_path, case, areas, n):
    """`gridmpc compose` for 2, 5 and 10 areas: the compose file, the router's rules, the logins and
    the run configuration pass every check of the shipped file; one service per area."""
    from gridmpc.cli import main

    assert main(["compose", "--case", case, "--scenario", "flat", "--areas", areas, "--out", str(tmp_path)]) == 0
    doc = load_compose((tmp_path / "docker-compose.yml").read_text())
    assert check_compose(doc, root=tmp_path) == []
    areas_svc = [s for s in doc["services"] if s not in ("router", "plant", "wams", "recorder")]
    assert len(areas_svc) == n
    conf = _router_doc(tmp_path / "docker" / "zenohd.json5")
    users = {u for s in conf["access_control"]["subjects"] for u in s["usernames"]}
    assert set(areas_svc) <= users
    # a second run keeps the passwords (and so the logins of running services)
    before = (tmp_path / "docker/auth/users.txt").read_text()
    assert main(["compose", "--case", case, "--scenario", "flat", "--areas", areas, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "docker/auth/users.txt").read_text() == before


def test_the_shipped_deployment_is_what_the_generator_writes(tmp_path):
    """docker-compose.yml and docker/zenohd.json5 of the repository are `gridmpc compose`'s output for
    coord2 on paper70-2areas (up to comments and the build context)."""
    from gridmpc.runtime.compose import write_deployment

    write_deployment(tmp_path, "paper70", "fault-bus1", "coord2", "paper70-2areas", repo=tmp_path)
    gen = load_compose((tmp_path / "docker-compose.yml").read_text())
    assert gen == load_compose(COMPOSE.read_text())
    assert _router_doc(tmp_path / "docker/zenohd.json5") == _router_doc(ROOT / "docker/zenohd.json5")
    assert read_env_file(tmp_path / "docker/run.env") == read_env_file(ROOT / "docker/run.env")


def test_compose_refuses_bad_input(tmp_path, capsys):
    from gridmpc.cli import main

    assert main(["compose", "--areas", "no-such-areas", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: ")
