"""Faults injected over the bus: the catalogue of kinds, their parameters, validation, and timed
schedules (from a scenario's ``[[inject]]`` tables or drawn at random for chaos tests).

A fault is a :class:`FaultSpec`: ``kind``, normalized ``params`` and ``t`` (simulation time to apply
it [s]; None = as soon as it is received). On the bus it travels as a ``FaultCommand`` on
``gridmpc/<run>/fault``; the component that owns the kind applies it and answers with a
``FaultAck`` (refusals carry the reason):

========== ============== ===================================================================
owner      kind           parameters (times in s, powers in pu on 100 MVA)
========== ============== ===================================================================
plant      bus_fault      bus, duration, x (fault reactance, default 1e-7), trip_line "a-b"
                          (clear by opening that line instead of removing the fault shunt)
plant      line_trip      line "a-b", duration (optional: reclose after it)
plant      line_reclose   line "a-b"
plant      gen_trip       gen
plant      load_step      bus, dP, dQ
wams       pmu_dropout    area, pmu (id, "*" = all of the area, "STATE" = its state snapshot), duration
wams       pmu_freeze     same: the last good values are repeated (frames flagged stale)
wams       pmu_noise      same + value (RMS: relative on phasors and flows, absolute on a state)
wams       pmu_bias       same + value [pu] added to vm and to every p (PMUs only)
wams       pmu_value      same + value: vm and every p replaced by it (bad data; PMUs only)
wams       pmu_nan        same: non-finite data (frames flagged invalid, a state is dropped)
wams       pmu_timestamp  same + value [s] added to the time stamp, clock flagged unlocked (PMUs)
wams       net_latency    area, value [ms] extra latency, duration, path "meas" | "cmd" | "all"
wams       net_loss       area, value (loss probability in [0, 1]), duration, path
wams       net_partition  area, duration: every link of the area drops everything
supervisor proc_kill      process (a controller): SIGKILL
supervisor proc_hang      process, duration: SIGSTOP, SIGCONT after ``duration`` of sim time
supervisor proc_restart   process: killed if running, started again
========== ============== ===================================================================

Static checks (:func:`parse`) need nothing but the command; the owners check the targets against
the case and the run (:func:`check_targets`): a bus, line, generator, area, PMU or process that does
not exist is refused with a message naming it.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from plant.errors import GridMPCError
from plant.scenario import Event

OWNERS = ("plant", "wams", "supervisor")


class FaultError(GridMPCError, ValueError):
    """A fault command that cannot be applied (the message says why)."""


# ---------------------------------------------------------------------- parameter checkers
def _pos_int(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise FaultError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def _num(name, v, lo=None, hi=None, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FaultError(f"{name} must be a finite number, got {v!r}")
    v = float(v)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise FaultError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise FaultError(f"{name} must be <= {hi:g}, got {v:g}")
    return v


def _duration(name, v):
    return _num(name, v, 0.0, 3600.0, lo_open=True)


def _line(name, v):
    if isinstance(v, str):
        parts = v.split("-")
        if len(parts) == 2 and all(p.isdigit() for p in parts):
            v = (int(parts[0]), int(parts[1]))
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(b, int) and not isinstance(b, bool) and b > 0 for b in v)):
        raise FaultError(f"{name} must be two bus numbers 'a-b', got {v!r}")
    if v[0] == v[1]:
        raise FaultError(f"{name} {v[0]}-{v[1]} joins a bus to itself")
    return f"{int(v[0])}-{int(v[1])}"


def _name(name, v):
    if not isinstance(v, str) or not v or len(v) > 64 or not all(c.isalnum() or c in "_-*" for c in v):
        raise FaultError(f"{name} must be a name, got {v!r}")
    return v


def _path(name, v):
    if v not in ("meas", "cmd", "all"):
        raise FaultError(f"{name} must be 'meas', 'cmd' or 'all', got {v!r}")
    return v


def _prob(name, v):
    return _num(name, v, 0.0, 1.0)


def _latency_ms(name, v):
    return _num(name, v, 0.0, 60_000.0)


@dataclass(frozen=True)
class Kind:
    owner: str
    required: dict
    optional: dict = field(default_factory=dict)
    doc: str = ""


_MEAS = {"area": _name, "pmu": _name, "duration": _duration}
_MEASV = dict(_MEAS, value=lambda n, v: _num(n, v))

KINDS: dict[str, Kind] = {
    "bus_fault": Kind("plant", {"bus": _pos_int, "duration": _duration},
                      {"x": lambda n, v: _num(n, v, 0.0, lo_open=True), "trip_line": _line},
                      "three-phase fault at a bus, cleared after duration"),
    "line_trip": Kind("plant", {"line": _line}, {"duration": _duration}, "open both ends of a line"),
    "line_reclose": Kind("plant", {"line": _line}, {}, "close a line again"),
    "gen_trip": Kind("plant", {"gen": _pos_int}, {}, "disconnect a generator"),
    "load_step": Kind("plant", {"bus": _pos_int}, {"dP": lambda n, v: _num(n, v, -100, 100),
                                                   "dQ": lambda n, v: _num(n, v, -100, 100)},
                      "step change of a bus load"),
    "pmu_dropout": Kind("wams", _MEAS, {}, "no frames"),
    "pmu_freeze": Kind("wams", _MEAS, {}, "last good values repeated"),
    "pmu_noise": Kind("wams", dict(_MEAS, value=lambda n, v: _num(n, v, 0.0, 10.0)), {}, "extra noise"),
    "pmu_bias": Kind("wams", _MEASV, {}, "bias on vm and p"),
    "pmu_value": Kind("wams", _MEASV, {}, "vm and p replaced by a wrong value"),
    "pmu_nan": Kind("wams", _MEAS, {}, "non-finite data"),
    "pmu_timestamp": Kind("wams", dict(_MEAS, value=lambda n, v: _num(n, v, -60.0, 60.0)), {},
                          "time stamp shifted, clock unlocked"),
    "net_latency": Kind("wams", {"area": _name, "value": _latency_ms, "duration": _duration},
                        {"path": _path}, "latency spike [ms]"),
    "net_loss": Kind("wams", {"area": _name, "value": _prob, "duration": _duration}, {"path": _path},
                     "loss burst"),
    "net_partition": Kind("wams", {"area": _name, "duration": _duration}, {}, "area cut off from the bus"),
    "proc_kill": Kind("supervisor", {"process": _name}, {}, "kill a controller"),
    "proc_hang": Kind("supervisor", {"process": _name, "duration": _duration}, {}, "stop a controller"),
    "proc_restart": Kind("supervisor", {"process": _name}, {}, "restart a controller"),
}



def kinds_help() -> str:
    """Every kind with its owner and parameters ([optional] ones bracketed), for ``inject --help``."""
    rows = ["fault kinds (times in s, powers in pu on 100 MVA; pmu: a PMU id, '*' = every PMU of the",
            "area, STATE = its state snapshot; line: 'a-b'; path: meas, cmd or all):"]
    for name, k in KINDS.items():
        params = " ".join([f"{p}=" for p in k.required] + [f"[{p}=]" for p in k.optional])
        rows.append(f"  {name:<14} {params:<34} {k.doc} ({k.owner})")
    return "\n".join(rows)


STATE = "STATE"
#: measurement kinds that make sense for the state snapshot
STATE_KINDS = ("pmu_dropout", "pmu_freeze", "pmu_noise", "pmu_nan")


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    params: dict
    t: float | None = None      # sim time to apply [s]; None = on receipt
    fault_id: str = ""

    @property
    def owner(self) -> str:
        return KINDS[self.kind].owner

    @property
    def duration(self) -> float | None:
        return self.params.get("duration")

    def describe(self) -> str:
        p = ", ".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        when = "now" if self.t is None else f"t={self.t:g} s"
        return f"{self.kind}({p}) at {when}"

    def command(self, seq: int, t_send: float, sender: str = "injector"):
        from bus_schemas import FaultCommand

        return FaultCommand(sender=sender, seq=seq, t_meas=0.0 if self.t is None else self.t, t_send=t_send,
                            fault_id=self.fault_id, kind=self.kind, params=dict(self.params), t_apply=self.t)


def parse(kind: Any, params: dict | None = None, t: Any = None, fault_id: str = "f") -> FaultSpec:
    """Check a fault's kind and parameters (no case knowledge needed); FaultError if invalid."""
    if not isinstance(kind, str) or kind not in KINDS:
        raise FaultError(f"unknown fault kind {kind!r} (known: {', '.join(KINDS)})")
    k = KINDS[kind]
    params = dict(params or {})
    missing = sorted(set(k.required) - set(params))
    if missing:
        raise FaultError(f"{kind} needs {', '.join(missing)}")
    extra = sorted(set(params) - set(k.required) - set(k.optional))
    if extra:
        raise FaultError(f"{kind} does not take {', '.join(extra)} (it takes "
                         f"{', '.join(list(k.required) + list(k.optional))})")
    out = {}
    for name, v in params.items():
        check = k.required.get(name) or k.optional[name]
        out[name] = check(name, v)
    if kind.startswith("pmu_") and out["pmu"] == STATE and kind not in STATE_KINDS:
        raise FaultError(f"{kind} does not apply to the state snapshot (STATE takes {', '.join(STATE_KINDS)})")
    if t is not None:
        t = _num("t", t, 0.0)
    return FaultSpec(kind=kind, params=out, t=t, fault_id=fault_id)


def from_command(cmd) -> FaultSpec:
    return parse(cmd.kind, dict(cmd.params), cmd.t_apply, cmd.fault_id)


# ---------------------------------------------------------------------- targets
@dataclass
class Targets:
    """What exists in a run: the owners check fault targets against it."""

    buses: set[int]
    lines: set[frozenset]
    gens: set[int]
    pmus: dict[str, set[str]]          # area -> PMU ids
    controllers: set[str]
    duration: float

    @classmethod
    def of(cls, ctx) -> "Targets":
        ps = ctx.ps
        nb = ps.case.bus_numbers
        net = ps.network
        lines = {frozenset((int(nb[a]), int(nb[b]))) for a, b in zip(net.lf, net.lt)}
        return cls(buses={int(b) for b in nb}, lines=lines, gens=set(int(g) for g in ps.gen_numbers),
                   pmus={s.name: {c.pmu_id for c in s.pmus} for s in ctx.specs},
                   controllers=set(ctx.cfg.controllers()), duration=ctx.cfg.run.duration)


def check_targets(spec: FaultSpec, tg: Targets) -> None:
    """FaultError if the fault names something the run does not have, or lies after its end."""
    p = spec.params
    if spec.t is not None and spec.t > tg.duration:
        raise FaultError(f"t={spec.t:g} s is after the end of the run ({tg.duration:g} s)")
    if "bus" in p and p["bus"] not in tg.buses:
        raise FaultError(f"no bus {p['bus']} in the case")
    for key in ("line", "trip_line"):
        if key in p:
            a, b = (int(s) for s in p[key].split("-"))
            if frozenset((a, b)) not in tg.lines:
                raise FaultError(f"no line {a}-{b} in the case")
    if "gen" in p and p["gen"] not in tg.gens:
        raise FaultError(f"no generator G{p['gen']} in the case")
    if "area" in p:
        if p["area"] not in tg.pmus:
            raise FaultError(f"no area {p['area']!r} in this run (areas: {', '.join(sorted(tg.pmus)) or 'none'})")
        if "pmu" in p and p["pmu"] not in ("*", STATE) and p["pmu"] not in tg.pmus[p["area"]]:
            raise FaultError(f"no PMU {p['pmu']!r} in area {p['area']} "
                             f"(PMUs: {', '.join(sorted(tg.pmus[p['area']]))}, '*', 'STATE')")
    if "process" in p and p["process"] not in tg.controllers:
        raise FaultError(f"{p['process']!r} is not a controller of this run "
                         f"(controllers: {', '.join(sorted(tg.controllers)) or 'none'})")


def grid_events(spec: FaultSpec, t: float) -> list[Event]:
    """The plant events of a grid fault applied at time t."""
    p = spec.params

    def ev(tt, kind, **kw):
        if "line" in kw:
            kw["line"] = tuple(int(s) for s in kw["line"].split("-"))
        return Event(t=float(tt), kind=kind, params=tuple(sorted(kw.items())))

    k = spec.kind
    if k == "bus_fault":
        first = ev(t, "fault", bus=p["bus"], **({"x": p["x"]} if "x" in p else {}))
        t1 = t + p["duration"]
        if "trip_line" in p:
            return [first, ev(t1, "clear_fault", bus=p["bus"]), ev(t1, "trip_line", line=p["trip_line"])]
        return [first, ev(t1, "clear_fault", bus=p["bus"])]
    if k == "line_trip":
        out = [ev(t, "trip_line", line=p["line"])]
        if "duration" in p:
            out.append(ev(t + p["duration"], "reclose_line", line=p["line"]))
        return out
    if k == "line_reclose":
        return [ev(t, "reclose_line", line=p["line"])]
    if k == "gen_trip":
        return [ev(t, "trip_gen", gen=p["gen"])]
    if k == "load_step":
        return [ev(t, "load_step", bus=p["bus"], dP=p.get("dP", 0.0), dQ=p.get("dQ", 0.0))]
    raise FaultError(f"{k} is not a grid fault")


# ---------------------------------------------------------------------- schedules
def schedule_from(rows: list[dict], origin: str = "inject") -> list[FaultSpec]:
    """Faults of a scenario's ``[[inject]]`` tables: ``at`` (sim time [s]), ``kind`` and the
    parameters; ids f1, f2, ... in file order."""
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise FaultError(f"{origin} {i + 1}: must be a table")
        row = dict(row)
        if "at" not in row:
            raise FaultError(f"{origin} {i + 1}: needs 'at' (the time to apply it, s)")
        at = row.pop("at")
        kind = row.pop("kind", None)
        try:
            out.append(parse(kind, row, at, fault_id=f"f{i + 1}"))
        except FaultError as exc:
            raise FaultError(f"{origin} {i + 1}: {exc}") from None
    return out


def random_schedule(seed: int, n: int, t0: float, t1: float, areas: dict[str, list[str]],
                    controllers: list[str], lines: list[str] | None = None) -> list[FaultSpec]:
    """A seeded random schedule of ``n`` faults of mixed kinds in [t0, t1): measurement, network and
    process faults on the given areas (area -> tie PMU ids) and controllers, plus line trips with
    reclosing if ``lines`` is given. Windows are short (0.2-1.5 s) so the run sees each end."""
    rng = random.Random(seed)
    kinds = ["pmu_dropout", "pmu_freeze", "pmu_noise", "pmu_bias", "pmu_value", "pmu_nan", "pmu_timestamp",
             "net_latency", "net_loss", "net_partition", "proc_hang", "proc_restart"]
    if lines:
        kinds.append("line_trip")
    out = []
    for i in range(n):
        kind = kinds[i % len(kinds)] if i < len(kinds) else rng.choice(kinds)
        t = round(rng.uniform(t0, t1), 2)
        dur = round(rng.uniform(0.2, 1.5), 2)
        area = rng.choice(sorted(areas))
        if kind.startswith("pmu_"):
            pmus = list(areas[area]) + (["*"] if kind != "pmu_value" else [])
            if kind in STATE_KINDS:
                pmus.append(STATE)
            p = {"area": area, "pmu": rng.choice(pmus), "duration": dur}
            if kind == "pmu_noise":
                p["value"] = round(rng.uniform(0.001, 0.02), 4)
            elif kind == "pmu_bias":
                p["value"] = round(rng.uniform(-0.2, 0.2), 3)
            elif kind == "pmu_value":
                p["value"] = rng.choice([1e4, -1e4, 0.0])
            elif kind == "pmu_timestamp":
                p["value"] = rng.choice([-0.5, 0.013, 0.4])
        elif kind == "net_latency":
            p = {"area": area, "value": float(rng.choice([100, 200, 400])), "duration": dur,
                 "path": rng.choice(["meas", "cmd", "all"])}
        elif kind == "net_loss":
            p = {"area": area, "value": round(rng.uniform(0.2, 0.8), 2), "duration": dur,
                 "path": rng.choice(["meas", "cmd", "all"])}
        elif kind == "net_partition":
            p = {"area": area, "duration": dur}
        elif kind == "proc_hang":
            p = {"process": rng.choice(controllers), "duration": dur}
        elif kind == "proc_restart":
            p = {"process": rng.choice(controllers)}
        else:  # line_trip with reclosing
            p = {"line": rng.choice(lines), "duration": dur}
        out.append(parse(kind, p, t, fault_id=f"c{i + 1}"))
    out.sort(key=lambda s: s.t)
    return out


def to_toml_rows(specs: list[FaultSpec]) -> str:
    """The ``inject`` array of a scenario file (TOML; appended to a scenario's top-level keys)."""
    import tomli_w

    rows = [{**({"at": s.t} if s.t is not None else {}), "kind": s.kind, **dict(sorted(s.params.items()))}
            for s in specs]
    return tomli_w.dumps({"inject": rows}) if rows else ""
