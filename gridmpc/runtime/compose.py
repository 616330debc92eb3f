"""docker-compose deployment of a run, generated for any scheme and area configuration
(``gridmpc compose``): the compose file, the Zenoh router's configuration with its per-key access
control, the run's environment file and the router's user dictionary, one user per process.

Written under DIR (the repository root for the shipped files):

* ``docker-compose.yml``: the router and one service per process of the run (plant, wams, recorder,
  one per controller: area names lower-cased, or ``central``), every one built from the repository's
  Dockerfile, logging in as its own user, signing with its own key (a Docker secret from
  ``docker/keys/<process>.key``, made by ``gridmpc keys``);
* ``docker/zenohd.json5``: default deny; everybody may subscribe; each user may put only on its own
  process's keys (the rules of :func:`put_keys`) and declare only its own liveliness token;
* ``docker/run.env``: the run configuration as GRIDMPC_* variables;
* ``docker/auth/users.txt`` and ``docker/auth/<user>.password``: an existing password file is kept,
  a missing one is made (random, 24 characters); the users are the processes plus ``central``,
  ``injector`` and ``launcher``.

The YAML is kept to the subset tests/runtime/test_compose.py parses (block mappings and lists,
scalars); the router file is JSON with whole-line ``//`` comments.
"""
from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

ROUTER_PORT = 7447
ROUTER_IMAGE = "eclipse/zenoh:1.10.2"
FIXED = ("plant", "wams", "recorder")
EXTRA_USERS = ("central", "injector", "launcher")   # the central scheme's controller, gridmpc inject, the launcher


def put_keys(proc: str) -> list[str]:
    """Key expressions (under gridmpc/<run>/) process ``proc`` may put on."""
    if proc == "plant":
        return ["pmub/*", "pmu/**", "state/*", "clock", "trace", "fault_ack", "status/plant"]
    if proc == "wams":
        return ["pdc/*", "dstate/*", "act/*", "tie/*", "fault_ack", "status/wams"]
    if proc == "recorder":
        return ["status/recorder"]
    if proc == "injector":
        return ["fault"]
    if proc == "launcher":
        return ["fault", "fault_ack", "status/launcher"]
    return [f"ctrl/{proc}", f"est/{proc}", f"status/{proc}"]   # a controller: its own command, estimates, status


def user_of(proc: str) -> str:
    return proc.lower()


def router_json(controllers: list[str]) -> dict:
    """The router configuration (without comments) for these controller processes."""
    procs = list(FIXED) + [c for c in controllers if c != "central"] + list(EXTRA_USERS)
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": ["gridmpc/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber",
                      "liveliness_query"],
         "key_exprs": ["gridmpc/**"]},
    ]
    for p in procs:
        rules.append({"id": f"put-{user_of(p)}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": [f"gridmpc/*/{k}" for k in put_keys(p)]})
    alive = [p for p in procs if p != "injector"]
    for p in alive:
        rules.append({"id": f"alive-{user_of(p)}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token", "put"], "key_exprs": [f"gridmpc/*/alive/{p}"]})
    users = [user_of(p) for p in procs]
    subjects = [{"id": "everybody", "usernames": users}] + [{"id": u, "usernames": [u]} for u in users]
    policies = [{"id": "everybody", "subjects": ["everybody"], "rules": ["read", "deliver"]}]
    for p in procs:
        u = user_of(p)
        policies.append({"id": u, "subjects": [u], "rules": [f"put-{u}"] + ([f"alive-{u}"] if p in alive else [])})
    return {
        "mode": "router",
        "listen": {"endpoints": [f"tcp/[::]:{ROUTER_PORT}"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 3000}},
                      "auth": {"usrpwd": {"dictionary_file": "/etc/zenoh/users.txt"}}},
        "access_control": {"enabled": True, "default_permission": "deny", "rules": rules,
                           "subjects": subjects, "policies": policies},
    }


def router_text(controllers: list[str], origin: str) -> str:
    lines = [
        f"// Zenoh router (zenohd of the {ROUTER_IMAGE} image) of docker-compose.yml, written by",
        f"// `gridmpc compose` ({origin}). Every gridmpc process is a client of this router and logs in with",
        "// its own user name and password (GRIDMPC_BUS_USER, GRIDMPC_BUS_PASSWORD_FILE per service).",
        "//",
        "// Access control (per key, on the router): default deny. Everybody may subscribe to and receive",
        "// every key of a run (gridmpc/<run>/**); a client may put only on its own process's keys:",
    ]
    for p in list(FIXED) + [c for c in controllers if c != "central"] + list(EXTRA_USERS):
        lines.append(f"//   {user_of(p):9s} " + ", ".join(put_keys(p)))
    lines += [
        "// and may declare the liveliness token alive/<its process> (and put its signed presence claims",
        "// there) only. Anything else (a put on another",
        "// process's key, a wildcard put, queries, queryables) is dropped by the router without an error",
        "// to the sender. tests/runtime/test_acl.py runs such a file in a Zenoh router and checks it.",
        "// The credentials (docker/auth/) are DEMO credentials: replace them in production.",
        "//",
        "// Keep this file JSON plus whole-line // comments: tests/runtime/test_compose.py reads it with json.",
    ]
    return "\n".join(lines) + "\n" + json.dumps(router_json(controllers), indent=2) + "\n"


RUN_ENV_DEFAULTS = {"id": "compose", "clock": "lockstep", "duration": "20", "seed": "1", "startup_s": "120",
                    "latency_ms": "50", "jitter_ms": "10", "loss": "0.01"}


def run_env_text(case: str, scenario: str, scheme: str, areas: str, estimator: str | None = None,
                 **over) -> str:
    v = {**RUN_ENV_DEFAULTS, **{k: f"{x:g}" if isinstance(x, float) else str(x) for k, x in over.items() if x is not None}}
    lines = [
        "# The run configuration of every gridmpc service of docker-compose.yml (env_file): environment",
        "# variables GRIDMPC_<SECTION>_<FIELD> as read by gridmpc/runtime/runconfig.py (no config file is used).",
        "# Plain KEY=VALUE lines, no quotes, no variable substitution. Written by `gridmpc compose`.",
        f"GRIDMPC_RUN_ID={v['id']}", f"GRIDMPC_RUN_CASE={case}", f"GRIDMPC_RUN_SCENARIO={scenario}",
        f"GRIDMPC_RUN_SCHEME={scheme}", f"GRIDMPC_RUN_AREAS={areas}",
    ]
    if estimator is not None:
        lines.append(f"GRIDMPC_RUN_ESTIMATOR={estimator}")
    lines += [
        f"GRIDMPC_RUN_CLOCK={v['clock']}", f"GRIDMPC_RUN_DURATION={v['duration']}", f"GRIDMPC_RUN_SEED={v['seed']}",
        f"GRIDMPC_RUN_STARTUP_S={v['startup_s']}",
        "# the recorder writes here; docker-compose.yml mounts ./out on it",
        "GRIDMPC_RUN_OUT=/out",
        "# measurement (and, by default, command) path of the simulated WAMS network",
        f"GRIDMPC_WAMS_LATENCY_MS={v['latency_ms']}", f"GRIDMPC_WAMS_JITTER_MS={v['jitter_ms']}",
        f"GRIDMPC_WAMS_LOSS={v['loss']}",
        "# every process is a Zenoh client of the router service",
        "GRIDMPC_BUS_MODE=client", f"GRIDMPC_BUS_CONNECT=tcp/router:{ROUTER_PORT}", "PYTHONUNBUFFERED=1",
    ]
    return "\n".join(lines) + "\n"


def _service(proc: str, build: str, plant_deps: list[str] | None = None) -> list[str]:
    from .launcher import command

    user = user_of(proc)
    argv = command(proc, Path("run.toml"))[3:]        # the launcher's arguments, without --config
    i = argv.index("--config")
    argv = argv[:i] + argv[i + 2:]
    out = [f"  {user}:", f"    build: {build}", "    command:"] + [f"      - {a}" for a in argv]
    out += ["    env_file: docker/run.env", "    environment:", f"      GRIDMPC_BUS_USER: {user}",
            "      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password",
            f"      GRIDMPC_BUS_KEY_FILE: /run/secrets/{user}_key", "    secrets:", f"      - {user}_key",
            "    volumes:"]
    if proc == "recorder":
        out.append("      - ./out:/out")
    out += [f"      - ./docker/auth/{user}.password:/run/gridmpc/password:ro", "    depends_on:", "      - router"]
    out += [f"      - {d}" for d in plant_deps or []]
    return out + [""]


def compose_text(processes: list[str], build: str, origin: str) -> str:
    head = [
        "# gridmpc under Docker Compose: a Zenoh router and one container per process of the run",
        f"# ({origin}: {', '.join(processes)}), written by `gridmpc compose`; every process is built from",
        "# the one image of the repository's Dockerfile (ENTRYPOINT gridmpc; `command` is the subcommand).",
        "#",
        "#   gridmpc keys --out docker/keys      # the processes' signing keys (Docker secrets), once",
        "#   docker compose up --build -d && docker compose wait recorder && docker compose down",
        "#",
        "# Results (timeseries.csv, summary.json) are written by the recorder into ./out. The run is",
        "# configured by environment variables only (docker/run.env); every process is a Zenoh client of",
        "# the router and logs in as its own user (docker/auth/<user>.password; users.txt is the router's",
        "# dictionary); the router (docker/zenohd.json5) lets each user put only on its own process's keys.",
        "# Every process signs what it publishes with its own key (docker/keys/<process>.key).",
        "#",
        "# Keep this file to plain block mappings, block lists and scalars (no anchors, aliases, merge keys,",
        "# flow style or multi-line scalars): tests/runtime/test_compose.py parses and checks it without",
        "# PyYAML or a Docker engine.",
        "",
        "name: gridmpc",
        "",
        "services:",
        "  router:",
        f"    image: {ROUTER_IMAGE}",
        "    init: true",
        "    command:",
        "      - --config",
        "      - /etc/zenoh/zenohd.json5",
        "      - --listen",
        f'      - "tcp/[::]:{ROUTER_PORT}"',
        "      - --no-multicast-scouting",
        "    volumes:",
        "      - ./docker/zenohd.json5:/etc/zenoh/zenohd.json5:ro",
        "      - ./docker/auth/users.txt:/etc/zenoh/users.txt:ro",
        "    expose:",
        f'      - "{ROUTER_PORT}"',
        "",
    ]
    body = []
    for p in processes:
        deps = [user_of(q) for q in processes if q != "plant"] if p == "plant" else None
        body += _service(p, build, deps)
    tail = ["secrets:"]
    for p in processes:
        tail += [f"  {user_of(p)}_key:", f"    file: ./docker/keys/{p}.key"]
    return "\n".join(head + body + tail) + "\n"


def write_deployment(out: Path, case: str, scenario: str, scheme: str, areas: str, estimator: str | None = None,
                     repo: Path | None = None, **run) -> list[Path]:
    """Write the deployment files under ``out`` (module docstring); returns the paths written."""
    from .runconfig import RunConfig

    out = Path(out)
    repo = Path(repo) if repo is not None else Path(__file__).resolve().parents[2]
    cfg = RunConfig()
    r = cfg.run
    r.case, r.scenario, r.scheme, r.areas = case, scenario, scheme, areas
    if estimator is not None:
        r.estimator = estimator
    cfg.validate()
    processes = cfg.processes()
    origin = f"scheme {scheme} on {case}" + ("" if scheme in ("none", "central") else f" / {areas}")
    build = os.path.relpath(repo, out.resolve()) if out.resolve() != repo.resolve() else "."
    (out / "docker" / "auth").mkdir(parents=True, exist_ok=True)
    written = []

    def put(rel: str, text: str, mode: int | None = None) -> None:
        p = out / rel
        p.write_text(text)
        if mode is not None:
            os.chmod(p, mode)
        written.append(p)

    put("docker-compose.yml", compose_text(processes, build, origin))
    put("docker/zenohd.json5", router_text([p for p in processes if p not in FIXED], origin))
    put("docker/run.env", run_env_text(case, scenario, scheme, areas, estimator, **run))
    users = [user_of(p) for p in processes] + [u for u in EXTRA_USERS if u not in processes]
    lines = []
    for u in users:
        pw_file = out / "docker" / "auth" / f"{u}.password"
        if pw_file.is_file() and pw_file.read_text().strip():
            pw = pw_file.read_text().splitlines()[0].strip()
        else:
            pw = secrets.token_urlsafe(18)
            put(f"docker/auth/{u}.password", pw + "\n", 0o600)
        lines.append(f"{u}:{pw}")
    put("docker/auth/users.txt", "\n".join(lines) + "\n")
    return written
