"""Scenarios: timed events (faults, switching, unit trips, load steps) and a PST-style step schedule.

A scenario file (TOML, ``scenarios/<name>.toml``) looks like (``extends = "fault-bus1"`` starts
from a shipped one and adds to it)::

    name = "fault-bus1"
    description = "..."
    duration = 20.0                       # default run length [s]
    pst_steps = [[0.0, 0.01], [0.10, 0.005], ...]   # optional: (start time, nominal step) rows
    [[events]]
    t = 0.10
    kind = "fault"        # three-phase fault at a bus
    bus = 1
    [[events]]
    t = 0.15
    kind = "clear_fault"
    bus = 1
    [[inject]]                            # optional: faults the launcher injects over the bus
    at = 5.0                              # (kinds and parameters: gridmpc.faults)
    kind = "pmu_dropout"
    area = "A1"
    pmu = "B1"
    duration = 1.0

Event kinds (times in s, powers in pu on the system base):

=================  =========================================================================
fault              bus, optional x (fault reactance, default 1e-7 pu: PST's bolted fault)
clear_fault        bus: remove the fault shunt (PST sw_con type 7 clearing)
open_line_end      line = [a, b], bus: open the breaker at bus; a fault at that bus stays on the
                   line's dead end, fed from the far end (PST near-end clearing, type 0)
trip_line          line = [a, b]: open both ends (removes any fault left on the line)
reclose_line       line = [a, b]: close both ends again
trip_gen           gen: disconnect generator G<gen>; its states freeze
load_step          bus, dP, dQ: load change, split like the bus's load model
=================  =========================================================================

``line`` may carry ``circuit`` (1-based) for parallel rows; by default all circuits between a and b.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from .checks import check_duration
from .errors import ScenarioError
from .network import NetworkModel, Topology
from .tomlfile import read_toml, resolve_named

SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"

EVENT_FIELDS = {
    "fault": ({"bus"}, {"x"}),
    "clear_fault": ({"bus"}, set()),
    "open_line_end": ({"line", "bus"}, {"circuit"}),
    "trip_line": ({"line"}, {"circuit"}),
    "reclose_line": ({"line"}, {"circuit"}),
    "trip_gen": ({"gen"}, set()),
    "load_step": ({"bus"}, {"dP", "dQ"}),
}

DEFAULT_FAULT_X = 1e-7


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    params: tuple  # sorted (key, value) pairs

    def get(self, key, default=None):
        return dict(self.params).get(key, default)

    def describe(self) -> str:
        p = ", ".join(f"{k}={v}" for k, v in self.params)
        return f"{self.kind}({p}) at t={self.t:g} s"


@dataclass
class Scenario:
    name: str
    events: list[Event] = field(default_factory=list)
    duration: float = 20.0
    pst_steps: list[tuple[float, float]] | None = None
    description: str = ""
    inject: list[dict] = field(default_factory=list)   # faults to inject over the bus (gridmpc.faults)

    def sorted_events(self) -> list[Event]:
        return sorted(self.events, key=lambda e: e.t)


def make_event(d: dict, origin: str = "event") -> Event:
    """Validate one event mapping (t, kind, fields) and build an Event."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{origin}: an event must be a table, got {type(d).__name__}")
    kind = d.get("kind")
    if kind not in EVENT_FIELDS:
        raise ScenarioError(f"{origin}: unknown event kind {kind!r} (known: {', '.join(EVENT_FIELDS)})")
    t = d.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
        raise ScenarioError(f"{origin}: event time t must be a finite number >= 0, got {t!r}")
    req, opt = EVENT_FIELDS[kind]
    keys = set(d) - {"t", "kind"}
    missing = req - keys
    if missing:
        raise ScenarioError(f"{origin}: {kind} needs {', '.join(sorted(missing))}")
    extra = keys - req - opt
    if extra:
        raise ScenarioError(f"{origin}: {kind} does not take {', '.join(sorted(extra))}")
    params = {}
    for k in keys:
        v = d[k]
        if k == "line":
            if (not isinstance(v, (list, tuple)) or len(v) != 2
                    or not all(isinstance(b, int) and not isinstance(b, bool) for b in v)):
                raise ScenarioError(f"{origin}: line must be two bus numbers [a, b], got {v!r}")
            v = (int(v[0]), int(v[1]))
        elif k in ("bus", "gen", "circuit"):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ScenarioError(f"{origin}: {k} must be a positive integer, got {v!r}")
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScenarioError(f"{origin}: {k} must be a finite number, got {v!r}")
            if k == "x" and v <= 0:
                raise ScenarioError(f"{origin}: fault reactance x must be > 0, got {v!r}")
            v = float(v)
        params[k] = v
    return Event(t=float(t), kind=kind, params=tuple(sorted(params.items())))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    return resolve_named(name_or_path, SCENARIOS_DIR, "scenario", ScenarioError)


def load_scenario(name_or_path: str | Path, _seen: tuple = ()) -> Scenario:
    """Load a scenario by name (``scenarios/<name>.toml``) or path.

    ``extends = "<scenario>"`` starts from another scenario: its events and injected faults come
    first, its duration and step schedule hold unless this file sets them."""
    path = resolve_scenario_path(name_or_path)
    org = path.name
    if path.resolve() in _seen:
        raise ScenarioError(f"{org}: 'extends' forms a cycle")
    doc = read_toml(path, ScenarioError)
    known = {"name", "description", "duration", "pst_steps", "events", "inject", "extends"}
    unknown = set(doc) - known
    if unknown:
        raise ScenarioError(f"{org}: unknown keys {', '.join(sorted(unknown))}")
    base = None
    if "extends" in doc:
        ext = doc["extends"]
        if not isinstance(ext, str):
            raise ScenarioError(f"{org}: extends must be a scenario name or path, got {ext!r}")
        base = load_scenario(ext, _seen + (path.resolve(),))
    dur = check_duration(doc.get("duration", base.duration if base else 20.0), f"{org}: duration", ScenarioError)
    if not isinstance(doc.get("events", []), list):
        raise ScenarioError(f"{org}: events must be an array of tables ([[events]])")
    events = [make_event(e, f"{org} event {i + 1}") for i, e in enumerate(doc.get("events", []))]
    steps = doc.get("pst_steps")
    if steps is not None:
        steps = validate_step_schedule(steps, org)
    inject = doc.get("inject", [])
    if not isinstance(inject, list) or not all(isinstance(r, dict) for r in inject):
        raise ScenarioError(f"{org}: inject must be an array of tables ([[inject]])")
    inject = [dict(r) for r in inject]
    if base is not None:
        events = base.events + events
        inject = base.inject + inject
        steps = steps if steps is not None else base.pst_steps
    return Scenario(name=doc.get("name", path.stem), events=events, duration=float(dur), pst_steps=steps,
                    description=doc.get("description", base.description if base else ""), inject=inject)


def validate_step_schedule(rows, origin: str = "pst_steps") -> list[tuple[float, float]]:
    out = []
    for i, r in enumerate(rows):
        if (not isinstance(r, (list, tuple)) or len(r) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)):
            raise ScenarioError(f"{origin}: pst_steps row {i + 1} must be [start time, step], got {r!r}")
        t0, h = float(r[0]), float(r[1])
        if not (math.isfinite(t0) and t0 >= 0 and math.isfinite(h) and h >= 0):
            raise ScenarioError(f"{origin}: pst_steps row {i + 1}: time and step must be >= 0")
        if out and t0 < out[-1][0]:
            raise ScenarioError(f"{origin}: pst_steps row {i + 1}: times must not decrease")
        out.append((t0, h if h > 0 else 0.01))
    if not out or out[0][0] != 0.0:
        raise ScenarioError(f"{origin}: pst_steps must start at t = 0")
    return out


def pst_time_grid(rows: list[tuple[float, float]], t_end: float, max_step: float | None = None):
    """PST's step grid: interval i from row i to row i+1 (the last to t_end), n = floor(len/h) >= 1
    steps of len/n; with ``max_step`` (a case's stability cap) at least ceil(len/max_step) steps.
    Returns the list of (t_start, h, n) per interval (empty intervals skipped)."""
    bounds = [r[0] for r in rows if r[0] < t_end] + [t_end]
    out = []
    for i in range(len(bounds) - 1):
        length = bounds[i + 1] - bounds[i]
        if length <= 0:
            continue
        h = rows[i][1]
        n = max(1, math.floor(length / h))
        if max_step is not None and length / n > max_step:
            n = max(n, math.ceil(length / max_step - 1e-9))
        out.append((bounds[i], length / n, n))
    return out


# ---------------------------------------------------------------------------------------------- events


def line_rows_for(net: NetworkModel, ev: Event) -> list[int]:
    a, b = ev.get("line")
    rows = net.line_rows(a, b)
    if not rows:
        alias = net.case.line_alias.get((a, b))
        if alias:
            rows = net.line_rows(*alias)
    if not rows:
        raise ScenarioError(f"{ev.describe()}: no line {a}-{b} in case {net.case.name}")
    c = ev.get("circuit")
    if c is not None:
        if c > len(rows):
            raise ScenarioError(f"{ev.describe()}: line {a}-{b} has only {len(rows)} circuit(s)")
        rows = [rows[c - 1]]
    return rows


def check_event(net: NetworkModel, ev: Event, n_gen_numbers) -> None:
    """Raise ScenarioError if the event names a bus, line or generator the case does not have."""
    b = ev.get("bus")
    if b is not None and b not in net.idx:
        raise ScenarioError(f"{ev.describe()}: unknown bus {b} in case {net.case.name}")
    if ev.get("line") is not None:
        rows = line_rows_for(net, ev)
        if ev.kind == "open_line_end":
            bi = net.idx[b]
            if not all(bi in (net.lf[r], net.lt[r]) for r in rows):
                raise ScenarioError(f"{ev.describe()}: bus {b} is not an end of line {ev.get('line')}")
    g = ev.get("gen")
    if g is not None and g not in set(int(x) for x in n_gen_numbers):
        raise ScenarioError(f"{ev.describe()}: unknown generator {g} in case {net.case.name}")


def apply_event(topo: Topology, ev: Event, net: NetworkModel, gen_idx: dict[int, int]) -> Topology:
    """The topology after event ``ev``."""
    k = ev.kind
    if k == "fault":
        b = net.idx[ev.get("bus")]
        faults = {f for f in topo.faults if f[0] != b} | {(b, float(ev.get("x", DEFAULT_FAULT_X)))}
        return replace(topo, faults=frozenset(faults))
    if k == "clear_fault":
        b = net.idx[ev.get("bus")]
        return replace(topo, faults=frozenset(f for f in topo.faults if f[0] != b))
    if k == "open_line_end":
        b = net.idx[ev.get("bus")]
        rows = line_rows_for(net, ev)
        fault = [f for f in topo.faults if f[0] == b]
        faults = topo.faults - set(fault)
        stubs = set(topo.stub_faults)
        if fault:
            stubs |= {(r, fault[0][1]) for r in rows}
        return replace(topo, open_ends=topo.open_ends | {(r, b) for r in rows}, faults=frozenset(faults),
                       stub_faults=frozenset(stubs))
    if k == "trip_line":
        rows = set(line_rows_for(net, ev))
        # open_ends of a tripped row are kept: PST-compatible networks still see the old stub's charging
        return replace(topo, lines_out=topo.lines_out | rows,
                       stub_faults=frozenset(s for s in topo.stub_faults if s[0] not in rows))
    if k == "reclose_line":
        rows = set(line_rows_for(net, ev))
        return replace(topo, lines_out=topo.lines_out - rows,
                       open_ends=frozenset(o for o in topo.open_ends if o[0] not in rows),
                       stub_faults=frozenset(s for s in topo.stub_faults if s[0] not in rows))
    if k == "trip_gen":
        return replace(topo, gens_out=topo.gens_out | {gen_idx[ev.get("gen")]})
    if k == "load_step":
        b = net.idx[ev.get("bus")]
        return replace(topo, load_delta=topo.load_delta + ((b, float(ev.get("dP", 0.0)), float(ev.get("dQ", 0.0))),))
    raise ScenarioError(f"unknown event kind {k!r}")  # pragma: no cover - make_event rejects it


# ---------------------------------------------------------------------------------------------- N-1

# data16m's own sw_con step schedule (start time [s], nominal step [s])
PST_STANDARD_STEPS = [(0.0, 0.01), (0.10, 0.005), (0.15, 0.005), (0.20, 0.005), (0.50, 0.01), (1.0, 0.02)]


def corridors(case) -> list[tuple[int, int]]:
    """The line corridors of a case: distinct bus pairs (from, to) in line-table order, parallel
    circuits once. A line split for a TCSC (``case.line_alias``) counts as its original corridor
    (1-2 for 1-69, 69-70, 70-2 in paper70)."""
    tc = case.tables.get("tcsc")
    tcsc_bus = set() if tc is None else {int(b) for b in tc[:, 1:3].ravel()}
    first_seg = {seg: key for key, seg in case.line_alias.items()}
    out, seen = [], set()
    for a, b in case.tables["line"][:, :2].astype(int).tolist():
        if (a, b) in first_seg:
            a, b = first_seg[(a, b)]
        elif a in tcsc_bus or b in tcsc_bus:
            continue
        if frozenset((a, b)) not in seen:
            seen.add(frozenset((a, b)))
            out.append((a, b))
    return out


def line_fault_scenario(net: NetworkModel, a: int, b: int, duration: float = 10.0, t_fault: float = 0.10,
                        t_near: float = 0.15, t_far: float = 0.20) -> Scenario:
    """PST's standard disturbance (sw_con type 0) on corridor a-b: three-phase fault at bus a at
    t_fault, the bus-a end of the line opened at t_near (the fault stays on the line, fed from b), the
    line tripped at t_far; on data16m's step schedule. Of parallel circuits only the first is
    switched, as PST does."""
    line = {"line": [a, b]}
    ev = make_event({"t": t_fault, "kind": "fault", "bus": a}, f"corridor {a}-{b}")
    if len(line_rows_for(net, Event(t_near, "trip_line", (("line", (a, b)),)))) > 1:
        line["circuit"] = 1
    events = [ev, make_event({"t": t_near, "kind": "open_line_end", "bus": a, **line}, f"corridor {a}-{b}"),
              make_event({"t": t_far, "kind": "trip_line", **line}, f"corridor {a}-{b}")]
    for e in events:
        check_event(net, e, ())
    return Scenario(name=f"n1-{a}-{b}", events=events, duration=float(duration),
                    pst_steps=list(PST_STANDARD_STEPS),
                    description=f"three-phase fault at bus {a} on line {a}-{b} at {t_fault:g} s, bus {a} end "
                                f"opened at {t_near:g} s, line tripped at {t_far:g} s (PST's standard disturbance)")
