"""Control areas from a configuration file: generators, buses, controllable devices, tie lines.

A configuration (TOML, ``area_controller/configs/<name>.toml``)::

    name = "paper70-2areas"
    case = "paper70"
    [[area]]
    name = "A1"
    generators = [10, 11, 12, 13, 14, 15, 16]
    devices = ["tcsc_1"]          # controllable devices besides the exciters (plant input names)
    buses = "rest"                # or a list of bus numbers; at most one area may say "rest"
    external_groups = [[1, 2, 3, 4, 5, 6, 7, 8, 9]]   # optional: coherent groups of the rest of the
                                  # grid, one equivalent machine each (default: one per neighbour area)

Every generator and every bus belongs to exactly one area; a generator's terminal bus must be in its
area.

PMU placement (``Area.pmus``, derived from the configuration, so that the plant, WAMS and recorder
know what to publish without building the controllers): a PMU ``G<i>`` at each generator's terminal
bus measuring the bus voltage phasor and the unit's current phasor (reported as the unit's P, Q);
a PMU ``B<b>`` at each bus of the area carrying a tie line (its voltage and the flow into each tie
measured there) or a TCSC branch (the flow into the TCSC branch, fixed capacitor and TCSC together). An area's inputs are the supplementary inputs of its generators' exciters (``exc_G<i>``) and its
devices; its tie lines are all lines (and TCSC branches) with one end in the area and the other outside,
measured at the area's end. Any number of areas works.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant.errors import GridMPCError
from plant.tomlfile import read_toml, resolve_named
from wams.pmu import PMUConfig

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


class AreaConfigError(GridMPCError, ValueError):
    """A malformed or inconsistent area configuration."""


@dataclass(frozen=True)
class TieLine:
    """A line with one end in the area: measured at ``bus`` (the area's end) toward ``far``."""

    row: int        # line row in the case
    bus: int        # area-side bus number
    far: int        # external bus number

    @property
    def name(self) -> str:
        return f"{self.bus}-{self.far}"

    @property
    def output(self) -> str:
        return f"P_{self.bus}_{self.far}"


@dataclass
class Area:
    name: str
    generators: list[int]           # generator numbers
    buses: list[int]                # bus numbers
    inputs: list[str]               # plant input names (exc_G<i>, devices)
    ties: list[TieLine] = field(default_factory=list)
    neighbours: list[str] = field(default_factory=list)
    description: str = ""
    external_groups: list[list[int]] | None = None   # coherent groups of the rest of the grid
    pmus: tuple[PMUConfig, ...] = ()                 # PMU placement (see the module docstring)

    @property
    def outputs(self) -> list[str]:
        return [f"omega_G{g}" for g in self.generators]

    @property
    def tie_outputs(self) -> list[str]:
        return [t.output for t in self.ties]


@dataclass
class AreaSet:
    name: str
    case_name: str
    areas: list[Area]

    def __getitem__(self, name: str) -> Area:
        for a in self.areas:
            if a.name == name:
                return a
        raise KeyError(f"no area {name!r}; areas are {', '.join(a.name for a in self.areas)}")

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.areas]

    def area_of_bus(self) -> dict[int, str]:
        return {b: a.name for a in self.areas for b in a.buses}

    def area_of_gen(self) -> dict[int, str]:
        return {g: a.name for a in self.areas for g in a.generators}


def resolve_config_path(name_or_path: str | Path) -> Path:
    return resolve_named(name_or_path, CONFIG_DIR, "area configuration", AreaConfigError)


def load_areas(name_or_path: str | Path, ps) -> AreaSet:
    """Load an area configuration and resolve it against the PowerSystem ``ps``."""
    path = resolve_config_path(name_or_path)
    return areas_from_dict(read_toml(path, AreaConfigError), ps, path.name)


ESTIMATORS = ("boundary", "coi")


def config_estimator(name_or_path: str | Path) -> str | None:
    """The estimator an area configuration asks for (its top-level ``estimator`` key: "boundary" or
    "coi"), or None. A configuration whose areas' boundary PMUs cannot observe their neighbour
    equivalents says ``estimator = "coi"`` (and why, in a comment); an explicit --estimator wins."""
    path = resolve_config_path(name_or_path)
    est = read_toml(path, AreaConfigError).get("estimator")
    if est is not None and est not in ESTIMATORS:
        raise AreaConfigError(f"{path.name}: estimator must be one of {', '.join(ESTIMATORS)}, got {est!r}")
    return est


def areas_from_dict(doc: dict, ps, org: str = "areas") -> AreaSet:
    """An area configuration (the TOML document ``doc``) resolved against the PowerSystem ``ps``:
    every entry checked, the buses of the ``"rest"`` area filled in, the tie lines found."""
    entries = doc.get("area")
    if not isinstance(entries, list) or not entries:
        raise AreaConfigError(f"{org}: needs at least one [[area]]")
    case = ps.case
    all_buses = [int(b) for b in case.bus_numbers]
    gen_bus = {int(g): int(case.bus_numbers[ps.mac.bus[i]]) for i, g in enumerate(ps.gen_numbers)}
    seen_gen: dict[int, str] = {}
    seen_bus: dict[int, str] = {}
    rest = None
    areas: list[Area] = []
    for k, e in enumerate(entries):
        area, takes_rest = _area_entry(e, f"{org}: area {k + 1}", ps, gen_bus, all_buses, seen_gen, seen_bus,
                                       [a.name for a in areas], rest)
        rest = area.name if takes_rest else rest
        areas.append(area)
    _assign_buses(org, areas, gen_bus, all_buses, seen_gen, seen_bus, rest)
    _find_ties(org, case, areas, seen_bus)
    for a in areas:
        a.neighbours = sorted({seen_bus[t.far] for t in a.ties})
        if a.external_groups is not None:
            flat = [g for gr in a.external_groups for g in gr]
            ext = sorted(g for g in gen_bus if g not in a.generators)
            if sorted(flat) != ext:
                raise AreaConfigError(f"{org}: area {a.name}: external_groups must hold every generator outside "
                                      f"the area exactly once (outside: {ext})")
    for a in areas:
        a.pmus = pmu_placement(a, ps)
    return AreaSet(name=str(doc.get("name", org)), case_name=str(doc.get("case", case.name)), areas=areas)


def _claim(where: str, name: str, what: str, items, known, seen: dict) -> None:
    """Give each of ``items`` (generator or bus numbers) to area ``name``: each must be ``known`` and
    not yet in another area (``seen``: number -> area, updated)."""
    for x in items:
        if x not in known:
            raise AreaConfigError(f"{where} ({name}): unknown {what} {x}")
        if x in seen:
            raise AreaConfigError(f"{where} ({name}): {what} {x} is also in area {seen[x]}")
        seen[x] = name


def _area_entry(e, where: str, ps, gen_bus: dict, all_buses: list, seen_gen: dict, seen_bus: dict,
                names: list, rest: str | None) -> tuple[Area, bool]:
    """One ``[[area]]`` entry checked (name, generators, buses, devices, external groups); records
    its generators and buses in ``seen_gen``/``seen_bus``. Returns the area and whether it takes
    the rest of the buses."""
    if not isinstance(e, dict):
        raise AreaConfigError(f"{where}: must be a table")
    unknown = set(e) - {"name", "generators", "buses", "devices", "description", "external_groups"}
    if unknown:
        raise AreaConfigError(f"{where}: unknown keys {', '.join(sorted(unknown))}")
    name = e.get("name")
    if not isinstance(name, str) or not name or not all(ch.isalnum() or ch in "_-" for ch in name):
        raise AreaConfigError(f"{where}: name must be a non-empty string of letters, digits, '_' or '-'")
    if name in names:
        raise AreaConfigError(f"{where}: duplicate area name {name!r}")
    gens = e.get("generators")
    if not isinstance(gens, list) or not gens or not all(isinstance(g, int) for g in gens):
        raise AreaConfigError(f"{where} ({name}): generators must be a non-empty list of generator numbers")
    _claim(where, name, "generator", gens, gen_bus, seen_gen)
    buses = e.get("buses", "rest")
    takes_rest = buses == "rest"
    if takes_rest:
        if rest is not None:
            raise AreaConfigError(f"{where} ({name}): only one area may take the 'rest' of the buses")
        blist = []
    elif isinstance(buses, list) and all(isinstance(b, int) for b in buses):
        blist = list(buses)
        _claim(where, name, "bus", blist, all_buses, seen_bus)
    else:
        raise AreaConfigError(f"{where} ({name}): buses must be a list of bus numbers or \"rest\"")
    devices = e.get("devices", [])
    if not isinstance(devices, list) or not all(isinstance(d, str) for d in devices):
        raise AreaConfigError(f"{where} ({name}): devices must be a list of input names")
    for d in devices:
        if d not in ps.input_index or d.startswith("exc_"):
            raise AreaConfigError(f"{where} ({name}): unknown device input {d!r}")
    inputs = [f"exc_G{g}" for g in sorted(gens) if f"exc_G{g}" in ps.input_index] + list(devices)
    groups = e.get("external_groups")
    if groups is not None:
        if (not isinstance(groups, list) or not groups
                or not all(isinstance(gr, list) and gr and all(isinstance(g, int) for g in gr) for gr in groups)):
            raise AreaConfigError(f"{where} ({name}): external_groups must be a list of lists of generator numbers")
    return Area(name=name, generators=sorted(gens), buses=blist, inputs=inputs,
                description=str(e.get("description", "")), external_groups=groups), takes_rest


def _assign_buses(org: str, areas: list, gen_bus: dict, all_buses: list, seen_gen: dict, seen_bus: dict,
                  rest: str | None) -> None:
    """Every generator and bus in exactly one area (the ``rest`` area takes the buses no other
    names), and every generator's terminal bus in its own area."""
    missing = sorted(set(gen_bus) - set(seen_gen))
    if missing:
        raise AreaConfigError(f"{org}: generators {missing} belong to no area")
    if rest is not None:
        for a in areas:
            if a.name == rest:
                a.buses = [b for b in all_buses if b not in seen_bus]
                for b in a.buses:
                    seen_bus[b] = rest
    left = sorted(set(all_buses) - set(seen_bus))
    if left:
        raise AreaConfigError(f"{org}: buses {left[:10]}{'...' if len(left) > 10 else ''} belong to no area")
    for a in areas:
        for g in a.generators:
            if seen_bus[gen_bus[g]] != a.name:
                raise AreaConfigError(f"{org}: generator {g}'s bus {gen_bus[g]} is in area {seen_bus[gen_bus[g]]}, "
                                      f"not in its own area {a.name}")


def _find_ties(org: str, case, areas: list, seen_bus: dict) -> None:
    """The tie lines in service of every area (measured at its end), and TCSCs each inside one
    area, assigned to the area they sit in."""
    line = case.tables["line"]
    status = case.col("line", "status")
    for r, row in enumerate(line):
        if status[r] == 0:
            continue
        f, t = int(row[0]), int(row[1])
        af, at = seen_bus[f], seen_bus[t]
        if af != at:
            for a in areas:
                if a.name == af:
                    a.ties.append(TieLine(row=r, bus=f, far=t))
                elif a.name == at:
                    a.ties.append(TieLine(row=r, bus=t, far=f))
    for row in case.tables["tcsc"]:
        if seen_bus[int(row[1])] != seen_bus[int(row[2])]:
            raise AreaConfigError(f"{org}: TCSC {int(row[0])} bridges areas {seen_bus[int(row[1])]} and "
                                  f"{seen_bus[int(row[2])]}; put both its buses in one area")
    for d_area in areas:
        for d in d_area.inputs:
            if d.startswith("tcsc_"):
                tid = int(d.split("_")[1])
                trow = case.tables["tcsc"][case.tables["tcsc"][:, 0] == tid][0]
                if seen_bus[int(trow[1])] != d_area.name:
                    raise AreaConfigError(f"{org}: {d} is assigned to area {d_area.name} but sits in "
                                          f"{seen_bus[int(trow[1])]}")


def pmu_placement(area: Area, ps) -> tuple[PMUConfig, ...]:
    """The PMUs of ``area`` (see the module docstring): generator terminals first (in generator
    order), then the tie and TCSC buses (in bus order)."""
    case = ps.case
    out = []
    for g in area.generators:
        bus = int(case.bus_numbers[ps.mac.bus[ps.gen_idx[g]]])
        out.append(PMUConfig(pmu_id=f"G{g}", area=area.name, bus=bus, gen=g))
    by_bus: dict[int, list] = {}
    for t in area.ties:
        by_bus.setdefault(t.bus, []).append((t.bus, t.far))
    mine = set(area.buses)
    for row in case.tables["tcsc"]:
        f, t = int(row[1]), int(row[2])
        if f in mine and t in mine:
            for a, b in ((f, t), (t, f)):
                if (a, b) not in by_bus.setdefault(a, []):
                    by_bus[a].append((a, b))
    for bus, lines in sorted(by_bus.items()):
        out.append(PMUConfig(pmu_id=f"B{bus}", area=area.name, bus=bus, lines=tuple(lines)))
    return tuple(out)


def central_area(ps) -> Area:
    """The whole grid as one area (the centralized MPC)."""
    gens = [int(g) for g in ps.gen_numbers]
    inputs = [n for n in ps.input_names if n.startswith("exc_") or n.startswith("tcsc_")]
    area = Area(name="central", generators=gens, buses=[int(b) for b in ps.case.bus_numbers], inputs=inputs)
    area.pmus = pmu_placement(area, ps)
    return area


def inertia(ps) -> np.ndarray:
    """Angular momentum of each machine, H * S_m [s MVA]: the weight of centre-of-inertia averages."""
    return ps.mac.H / ps.mac.s * ps.base_mva
