"""The configuration of a distributed run: one TOML file the launcher writes and every process reads.

Every field can be overridden by an environment variable ``GRIDMPC_<SECTION>_<FIELD>`` (upper case,
e.g. ``GRIDMPC_RUN_SCHEME=coord1``, ``GRIDMPC_WAMS_LATENCY_MS=50``), which is how docker-compose
passes them; the launcher uses the file.

    [run]    id, case, scenario, scheme, areas, estimator, duration, step, control_period, clock,
             speed, seed, out, timeout_s, startup_s, hold_s, ramp_s, silent_speed, supervised,
             stale_margin_s, update_models, after_gen_trip, max_speed, guard, guard_rate_limit,
             guard_growth, guard_quiet_s, state, pmu_noise
    [wams]   latency_ms, jitter_ms, loss, cmd_latency_ms, cmd_jitter_ms, cmd_loss, reorder,
             pmu_rate, pdc_wait_ms, source, c37118_source, c37118_serve, c37118_udp, c37118_idcode,
             c37118_idcodes (a table), c37118_epoch, c37118_format, c37118_base_kv
    [mpc]    MPCSettings fields (r_input, r_tie, feedback, ...)
    [bus]    mode ("peer" or "client"), endpoints (process -> listen endpoint), connect (extra),
             user, password_file (client mode: Zenoh user/password login at the router),
             auth, keys_dir, key_file, auth_window_s, rate_limit, max_queue, presence_lease_s (message
             authentication, receive limits, signed presence: gridmpc/runtime/bus.py, bus_schemas/auth.py),
             tls, tls_dir (Zenoh TLS with mutual certificates: gridmpc/runtime/tls.py)
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from area_controller.schemes import SCHEMES
from plant.checks import check_duration, check_number, check_step
from plant.errors import SettingsError
from plant.tomlfile import read_toml

NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
# the launcher's pid, in its children's environment: a child whose parent it no longer is stops
LAUNCHER_PID_ENV = "GRIDMPC_LAUNCHER_PID"


@dataclass
class RunSection:
    id: str = "run"
    case: str = "paper70"
    scenario: str = "fault-bus1"
    scheme: str = "coord2"
    areas: str = "paper70-2areas"
    estimator: str = "boundary"
    duration: float = 20.0
    step: float = 0.005
    control_period: float = 0.1
    clock: str = "lockstep"        # or "realtime"
    speed: float = 1.0             # realtime: simulated seconds per wall second
    seed: int = 1
    out: str = "out/launch"
    timeout_s: float = 5.0         # lockstep: wall time the plant waits for a command
    startup_s: float = 120.0       # wall time to wait for every process to join (a first run compiles
                                   # the plant's step: 20-35 s of CPU, more on a loaded machine)
    hold_s: float = 0.5            # sim time the plant holds a silent controller's last command
    ramp_s: float = 0.5            # then ramps its inputs to zero over this sim time
    silent_speed: float = 5.0      # lockstep: at most this many sim seconds per wall second while a
                                   # controller is silent (room to come back); 0 = no limit
    supervised: bool = False       # set by the launcher: the plant waits for it before starting
    stale_margin_s: float = 0.1    # data older than the expected WAMS delay + this are stale
    update_models: bool = True     # controllers rebuild their models when lines go out of service
    after_gen_trip: str = "stop"   # "stop": controllers stop (PSSs only) once a generator trips; "keep"
    max_speed: float = 0.0         # lockstep: at most this many sim seconds per wall second (0: no limit)
    guard: bool = True             # do-no-harm guard at every actuator (gridmpc/runtime/guard.py)
    guard_rate_limit: float = 1.5  # pu/s: faster input changes are violations (2 in 3 s trip the unit)
    guard_growth: float = 3.0      # oscillation-energy growth over 2 s that trips a unit driven by its input
    guard_quiet_s: float = 10.0    # s of simulated time without a violation before a tripped unit re-arms
    state: str = "pmu"             # the controllers' own-area state: "pmu" (estimated) or "ideal" (benchmark)
    pmu_noise: float = 0.0         # RMS TVE of every PMU (fraction)


@dataclass
class WamsSection:
    latency_ms: float = 0.0        # measurement path, constant part
    jitter_ms: float = 0.0         # measurement path, std dev of the random part
    loss: float = 0.0              # measurement path, loss probability
    cmd_latency_ms: float | None = None   # command path (default: same as measurements)
    cmd_jitter_ms: float | None = None
    cmd_loss: float | None = None
    reorder: bool = False
    pmu_rate: float = 60.0         # frames per second per PMU (C37.118.1, 60 Hz system: 10..60)
    pdc_wait_ms: float | None = None  # PDC wait window (default: 3 jitter + 20 ms)
    # IEEE C37.118.2 streams (gridmpc.runtime.c37118_io): the WAMS's measurement source, and a PMU server
    source: str = "bus"            # "bus": the plant's frames; "c37118": the streams of c37118_source
    c37118_source: list = field(default_factory=list)   # ["[udp:]HOST:PORT[/IDCODE]", ...]
    c37118_serve: str = ""         # "HOST:PORT": the plant serves the run's PMUs there (TCP and UDP)
    c37118_udp: bool = True        # serve on UDP too (same port)
    c37118_idcode: int = 1         # IDCODE of the served stream (and of sources without /IDCODE)
    c37118_idcodes: dict = field(default_factory=dict)  # PMU id -> IDCODE of its block
    c37118_epoch: int = 0          # UNIX second of simulation time 0 in SOC/FRACSEC
    c37118_format: str = "float-polar"   # float-polar, float-rect, int-polar, int-rect
    c37118_base_kv: float = 345.0  # line-to-line base voltage of the phasors [kV]

    @property
    def cmd(self):
        return (self.latency_ms if self.cmd_latency_ms is None else self.cmd_latency_ms,
                self.jitter_ms if self.cmd_jitter_ms is None else self.cmd_jitter_ms,
                self.loss if self.cmd_loss is None else self.cmd_loss)

    @property
    def wait_ms(self) -> float:
        return 3 * self.jitter_ms + 20.0 if self.pdc_wait_ms is None else self.pdc_wait_ms


@dataclass
class BusSection:
    mode: str = "peer"             # "client" under docker-compose (through a router)
    endpoints: dict = field(default_factory=dict)   # process -> "tcp/127.0.0.1:port" it listens on
    connect: list = field(default_factory=list)     # extra endpoints to connect to (e.g. a router)
    user: str = ""                 # client mode: Zenoh usrpwd user name at the router ("" = no login)
    password_file: str = ""        # file holding that user's password (first line)
    auth: bool = True              # sign every message, verify every one received (bus_schemas/auth.py)
    keys_dir: str = ""             # folder of the run's key files <process>.key (gridmpc launch: <out>/keys)
    key_file: str = ""             # this process's key file (docker-compose: a secret); wins over keys_dir
    auth_window_s: float = 10.0    # a message signed more than this long ago (or ahead) is refused [wall s]
    rate_limit: float = 20000.0    # verified messages per second accepted from one sender (0 = no limit)
    max_queue: int = 20000         # messages of one sender waiting in a receiver's queue, at most
    presence_lease_s: float = 10.0  # auth on: a process without a signed presence beat for this long is gone [wall s]
    tls: bool = False              # Zenoh links over TLS, both sides' certificates checked (gridmpc/runtime/tls.py)
    tls_dir: str = ""              # folder of ca.pem and <process>.pem/.key (gridmpc launch --tls: <out>/tls)


@dataclass
class RunConfig:
    run: RunSection = field(default_factory=RunSection)
    wams: WamsSection = field(default_factory=WamsSection)
    mpc: dict = field(default_factory=dict)
    bus: BusSection = field(default_factory=BusSection)

    # ------------------------------------------------------------------ derived
    def controllers(self) -> list[str]:
        """Names of the controller processes of the scheme (area names, 'central', or none)."""
        s = self.run.scheme
        if s == "none":
            return []
        if s == "central":
            return ["central"]
        from area_controller.areas import AreaConfigError, resolve_config_path

        doc = read_toml(resolve_config_path(self.run.areas), AreaConfigError)
        return [a["name"] for a in doc.get("area", [])]

    def processes(self) -> list[str]:
        return ["plant", "wams", "recorder"] + self.controllers()

    def max_meas_age(self) -> float:
        """Age [s] beyond which a controller treats a measurement set as stale: the expected
        measurement latency, the PDC wait window and ``stale_margin_s``."""
        w = self.wams
        return (w.latency_ms + 3 * w.jitter_ms + w.wait_ms) / 1e3 + self.run.stale_margin_s

    def max_cmd_age(self) -> float:
        """Age [s] (application time minus the measurement time it answers) beyond which the plant
        rejects a command as stale: the measurement limit plus the expected command latency."""
        cl, cj, _ = self.wams.cmd
        return self.max_meas_age() + (cl + 3 * cj) / 1e3

    def mpc_settings(self):
        from area_controller.schemes import MPCSettings

        kw = dict(self.mpc)
        if "delay" not in kw:
            # the controllers know their channels: predict across the mean measurement + command delay
            kw["delay"] = (self.wams.latency_ms + self.wams.cmd[0]) / 1e3
        try:
            return MPCSettings(dt=self.run.control_period, **kw).validate()
        except TypeError as exc:
            raise SettingsError(f"[mpc]: {exc}") from None

    # ------------------------------------------------------------------ io
    def validate(self) -> "RunConfig":
        """Check every field of [run], [wams], [bus] (type and range) and the [mpc] settings."""
        r, w = self.run, self.wams
        if not NAME_RE.fullmatch(str(r.id)) or not isinstance(r.id, str):
            raise SettingsError(f"run id {r.id!r} must be 1-64 characters of [A-Za-z0-9_-]")
        for name, choices in (("scheme", SCHEMES), ("clock", ("lockstep", "realtime")),
                              ("estimator", ("boundary", "coi")), ("after_gen_trip", ("stop", "keep"))):
            v = getattr(r, name)
            if v not in choices:
                raise SettingsError(f"{name} must be one of {', '.join(map(repr, choices))}, got {v!r}")
        for name in ("case", "scenario", "areas", "out"):
            v = getattr(r, name)
            if not isinstance(v, str) or not v:
                raise SettingsError(f"{name} must be a name or a path, got {v!r}")
        check_duration(r.duration)
        check_step(r.step)
        check_number("control_period", r.control_period, 0.001, 10, unit=" s")
        check_number("speed", r.speed, 0, 1e6, lo_open=True)
        if isinstance(r.seed, bool) or not isinstance(r.seed, int) or not 0 <= r.seed < 2**32:
            raise SettingsError(f"seed must be a whole number in [0, 2^32), got {r.seed!r}")
        for name in ("timeout_s", "startup_s"):
            check_number(name, getattr(r, name), 0, 3600, lo_open=True, unit=" s")
        for name in ("silent_speed", "max_speed"):   # 0: no limit
            check_number(name, getattr(r, name), 0, 1e6)
        for name in ("hold_s", "ramp_s", "stale_margin_s"):
            check_number(name, getattr(r, name), 0, 3600, unit=" s")
        check_number("guard_rate_limit", r.guard_rate_limit, 0, 1e6, lo_open=True, unit=" pu/s")
        check_number("guard_growth", r.guard_growth, 1, 1e6, lo_open=True)
        check_number("guard_quiet_s", r.guard_quiet_s, 0, 3600, unit=" s")
        for name in ("supervised", "update_models", "guard"):
            if not isinstance(getattr(r, name), bool):
                raise SettingsError(f"{name} must be true or false, got {getattr(r, name)!r}")
        if r.state not in ("pmu", "ideal"):
            raise SettingsError(f"state must be 'pmu' or 'ideal', got {r.state!r}")
        if isinstance(r.pmu_noise, bool) or not (isinstance(r.pmu_noise, (int, float)) and math.isfinite(r.pmu_noise)
                                                 and 0.0 <= r.pmu_noise <= 0.5):
            raise SettingsError(f"pmu_noise must be an RMS TVE fraction in [0, 0.5], got {r.pmu_noise!r}")
        n = r.control_period / r.step
        if abs(n - round(n)) > 1e-9:   # a whole number of plant steps per control period
            raise SettingsError("control_period must be a multiple of the plant step")
        for name in ("latency_ms", "jitter_ms", "cmd_latency_ms", "cmd_jitter_ms", "pdc_wait_ms"):
            v = getattr(w, name)
            if v is not None or name in ("latency_ms", "jitter_ms"):
                check_number(f"wams {name}", v, 0, 60_000, unit=" ms")
        for name in ("loss", "cmd_loss"):
            v = getattr(w, name)
            if v is not None or name == "loss":
                check_number(f"wams {name}", v, 0, 1)
                if v == 1:
                    raise SettingsError(f"wams {name} must lie in [0, 1), got {v!r}")
        for name in ("reorder", "c37118_udp"):
            if not isinstance(getattr(w, name), bool):
                raise SettingsError(f"wams {name} must be true or false, got {getattr(w, name)!r}")
        self._validate_c37118()
        check_pmu_rate(w.pmu_rate, r.control_period)
        if self.bus.mode not in ("peer", "client"):
            raise SettingsError(f"bus mode must be 'peer' or 'client', got {self.bus.mode!r}")
        self._validate_login()
        self._validate_auth()
        self._validate_tls()
        self.mpc_settings()
        return self

    def _validate_c37118(self) -> None:
        from .c37118_io import FORMATS, parse_endpoint

        w = self.wams
        if isinstance(w.c37118_source, str):          # from the environment: comma-separated
            w.c37118_source = [e for e in w.c37118_source.split(",") if e.strip()]
        if w.source not in ("bus", "c37118"):
            raise SettingsError(f"wams source must be 'bus' or 'c37118', got {w.source!r}")
        try:
            for e in list(w.c37118_source) + ([w.c37118_serve] if w.c37118_serve else []):
                parse_endpoint(e)
        except ValueError as exc:
            raise SettingsError(f"wams c37118_source / c37118_serve: {exc}") from None
        used = w.source == "c37118" or bool(w.c37118_serve)
        if w.source == "c37118":
            if not w.c37118_source:
                raise SettingsError("wams source 'c37118' needs c37118_source (HOST:PORT of the streams)")
            if self.run.clock != "realtime":
                raise SettingsError("C37.118 ingest (wams source 'c37118') needs the realtime clock")
        if w.c37118_format not in FORMATS:
            raise SettingsError(f"c37118_format must be one of {sorted(FORMATS)}, got {w.c37118_format!r}")
        if isinstance(w.c37118_idcode, bool) or not (isinstance(w.c37118_idcode, int) and 1 <= w.c37118_idcode <= 65534):
            raise SettingsError(f"c37118_idcode must be an integer in 1..65534, got {w.c37118_idcode!r}")
        codes = w.c37118_idcodes
        if not isinstance(codes, dict) or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 65534
                                                  for v in codes.values()):
            raise SettingsError("c37118_idcodes must map PMU ids to integers in 1..65534")
        if len(set(codes.values())) != len(codes):
            raise SettingsError("c37118_idcodes must be distinct")
        if isinstance(w.c37118_epoch, bool) or not (isinstance(w.c37118_epoch, int) and 0 <= w.c37118_epoch < 2**32):
            raise SettingsError(f"c37118_epoch must be a UNIX second, got {w.c37118_epoch!r}")
        if not (isinstance(w.c37118_base_kv, (int, float)) and math.isfinite(w.c37118_base_kv) and w.c37118_base_kv > 0):
            raise SettingsError(f"c37118_base_kv must be a positive number, got {w.c37118_base_kv!r}")
        if used and not (float(w.pmu_rate).is_integer() and 1 <= w.pmu_rate <= 32767):
            raise SettingsError(f"C37.118 streams need a whole number of frames per second, pmu_rate is {w.pmu_rate!r}")

    def _validate_login(self) -> None:
        b = self.bus
        if not isinstance(b.user, str) or not isinstance(b.password_file, str):
            raise SettingsError("bus user and password_file must be strings")
        if not b.user:
            if b.password_file:
                raise SettingsError("bus password_file is set but bus user is not")
            return
        if not NAME_RE.fullmatch(b.user):
            raise SettingsError(f"bus user {b.user!r} must be 1-64 characters of [A-Za-z0-9_-]")
        if not b.password_file:
            raise SettingsError(f"bus user {b.user!r} needs a password_file (GRIDMPC_BUS_PASSWORD_FILE)")
        try:
            with open(b.password_file, encoding="utf-8") as fh:
                ok = bool(fh.readline().strip())
        except (OSError, UnicodeDecodeError) as exc:
            raise SettingsError(f"bus password_file {b.password_file!r} of user {b.user!r} cannot be read: {exc}") from None
        if not ok:
            raise SettingsError(f"bus password_file {b.password_file!r} of user {b.user!r} is empty")

    def _validate_auth(self) -> None:
        b = self.bus
        if not isinstance(b.auth, bool):
            raise SettingsError(f"bus auth must be true or false, got {b.auth!r}")
        if not isinstance(b.keys_dir, str) or not isinstance(b.key_file, str):
            raise SettingsError("bus keys_dir and key_file must be strings")
        for name, v in (("auth_window_s", b.auth_window_s), ("rate_limit", b.rate_limit)):
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise SettingsError(f"bus {name} must be a number >= 0, got {v!r}")
        if b.auth and b.auth_window_s <= 0:
            raise SettingsError("bus auth_window_s must be > 0 with auth on")
        if isinstance(b.max_queue, bool) or not isinstance(b.max_queue, int) or b.max_queue < 1:
            raise SettingsError(f"bus max_queue must be an integer >= 1, got {b.max_queue!r}")
        v = b.presence_lease_s
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and 1 <= v <= 3600):
            raise SettingsError(f"bus presence_lease_s must be a number of seconds in [1, 3600], got {v!r}")

    def _validate_tls(self) -> None:
        b = self.bus
        if not isinstance(b.tls, bool):
            raise SettingsError(f"bus tls must be true or false, got {b.tls!r}")
        if not isinstance(b.tls_dir, str):
            raise SettingsError("bus tls_dir must be a string")
        eps = [e for e in list(b.endpoints.values()) + list(b.connect) if isinstance(e, str)]
        if b.tls:
            plain = [e for e in eps if not e.startswith("tls/")]
            if plain:
                raise SettingsError(f"bus tls is on but endpoint(s) {', '.join(plain)} are not tls/ endpoints")
        else:
            enc = [e for e in eps if e.startswith("tls/")]
            if enc:
                raise SettingsError(f"tls/ endpoint(s) {', '.join(enc)} need bus tls = true and the run's "
                                    f"certificates (bus tls_dir)")

    def principals(self) -> list[str]:
        """Every process that signs or verifies on this run's bus (one key file each); the
        dashboard (the live view, a listener) has its key too, so it can verify what it shows, and
        the operator (``gridmpc rearm``) its own."""
        return self.processes() + ["launcher", "injector", "dashboard", "operator"]

    def to_toml(self) -> str:
        """The configuration as TOML (None values left out: TOML has no null, and None is their default)."""
        import tomli_w

        doc = {}
        for sec in ("run", "wams", "mpc", "bus"):
            obj = getattr(self, sec)
            d = dict(obj) if isinstance(obj, dict) else asdict(obj)
            doc[sec] = {k: v for k, v in d.items() if v is not None}
        return tomli_w.dumps(doc)

    def write(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(self.to_toml())
        os.replace(tmp, path)


def check_pmu_rate(rate, control_period: float) -> None:
    """A PMU reporting rate [frames/s] must be one IEEE C37.118.1 allows on a 60 Hz system (10 to 60)
    and put a reporting instant on every control instant."""
    if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and math.isfinite(rate) and 10 <= rate <= 60):
        raise SettingsError(f"pmu_rate must be 10 to 60 frames/s (IEEE C37.118.1 on a 60 Hz system), got {rate!r}")
    n = control_period * rate
    if abs(n - round(n)) > 1e-9:
        raise SettingsError(f"pmu_rate {rate:g} frames/s puts no reporting instant on every control instant "
                            f"(control period {control_period:g} s): use a multiple of {1 / control_period:g}")


def _apply(obj, d: dict, where: str) -> None:
    names = {f.name: f for f in fields(obj)}
    for k, v in d.items():
        if k not in names:
            raise SettingsError(f"[{where}]: unknown key {k!r}")
        setattr(obj, k, v)


def load_run_config(path: str | Path | None = None, env: dict | None = None) -> RunConfig:
    """Read a run configuration (file, then GRIDMPC_* environment overrides) and validate it."""
    cfg = RunConfig()
    if path is not None:
        doc = read_toml(Path(path), SettingsError)
        for sec in ("run", "wams", "bus"):
            if sec in doc:
                d = dict(doc[sec])
                if sec == "bus":
                    cfg.bus.endpoints = dict(d.pop("endpoints", {}))
                _apply(getattr(cfg, sec), d, sec)
        cfg.mpc = dict(doc.get("mpc", {}))
        unknown = set(doc) - {"run", "wams", "mpc", "bus"}
        if unknown:
            raise SettingsError(f"{path}: unknown sections {sorted(unknown)}")
    env = os.environ if env is None else env
    for key, val in env.items():
        if not key.startswith("GRIDMPC_") or key == "GRIDMPC_CONFIG":
            continue
        parts = key[8:].lower().split("_", 1)
        if len(parts) != 2:
            continue
        sec, name = parts
        if sec == "mpc":
            cfg.mpc[name] = _parse_env(val)
            continue
        if sec == "bus" and name == "connect":
            cfg.bus.connect = [e for e in val.split(",") if e]
            continue
        if sec not in ("run", "wams", "bus"):
            continue
        obj = getattr(cfg, sec)
        if name not in {f.name for f in fields(obj)}:
            raise SettingsError(f"environment variable {key}: unknown setting {sec}.{name}")
        setattr(obj, name, _parse_env(val))
    return cfg.validate()


def _parse_env(v: str):
    low = v.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v
