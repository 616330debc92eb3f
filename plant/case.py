"""Case data: the tables of a power-system case, their schema, validation and loaders.

A case is a set of named tables, one row per device, in the column order of PST's data files so
that a PST user recognises every column (``bus``, ``line``, ``machine`` = mac_con, ``exciter_dc`` and
``exciter_static`` = exc_con split by model type, ``pss`` = pss_con, ``load`` = load_con,
``governor`` = tg_con, ``tcsc`` = tcsc_con; ``eqbranch`` holds network-equivalent admittances).

Units: per unit on the system base (100 MVA) for bus, line, load and TCSC data; per unit on the
machine base (``machine.mbase``) for machine, exciter, PSS and governor data; seconds for time
constants; degrees for angles in the bus table.

Two file formats are read:

* the project's own TOML (``plant/cases/*.toml``): each table has ``columns`` (names) and ``rows``;
  a case may ``extends`` another and replace whole tables or insert a TCSC into a line;
* PST's MATLAB data files (``data*.m``), see :mod:`plant.pst_reader`.

Every problem in the data raises :class:`~plant.errors.CaseError` naming file, table, row and column.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CaseError
from .tomlfile import read_toml, resolve_named

CASES_DIR = Path(__file__).resolve().parent / "cases"

# Column kinds used for validation:
#   id    positive integer, unique in the table       bus  an existing bus number
#   gen   an existing machine number                  int  integer
#   real  any finite number                           time a time constant, >= 0 [s]
#   pos   > 0                                         nonneg >= 0
#   frac  in [0, 1]
# Each column: (name, unit, kind, default or None if required)
SCHEMAS: dict[str, list[tuple[str, str, str, float | None]]] = {
    "bus": [
        ("bus", "-", "id", None),
        ("V", "pu", "pos", None),
        ("theta", "deg", "real", None),
        ("Pg", "pu", "real", None),
        ("Qg", "pu", "real", None),
        ("Pl", "pu", "real", None),
        ("Ql", "pu", "real", None),
        ("Gsh", "pu", "real", 0.0),
        ("Bsh", "pu", "real", 0.0),
        ("type", "-", "int", None),
        ("Qg_max", "pu", "real", 999.0),
        ("Qg_min", "pu", "real", -999.0),
        ("Vmax", "pu", "nonneg", 0.0),     # load-flow voltage limits (PST bus cols 14-15; 0: 1.5 / 0.5)
        ("Vmin", "pu", "nonneg", 0.0),
    ],
    "line": [
        ("from", "-", "bus", None),
        ("to", "-", "bus", None),
        ("R", "pu", "nonneg", None),
        ("X", "pu", "real", None),
        ("B", "pu", "real", 0.0),
        ("tap", "-", "nonneg", 0.0),
        ("phase", "deg", "real", 0.0),
        ("status", "-", "status", 1.0),    # 1 in service, 0 out (no admittance, no flow)
        ("tap_max", "-", "nonneg", 0.0),   # tap changer (PST line cols 8-10; tap_max 0: fixed tap)
        ("tap_min", "-", "nonneg", 0.0),
        ("tap_step", "-", "nonneg", 0.0),
    ],
    "machine": [
        ("mac", "-", "id", None),
        ("bus", "-", "bus", None),
        ("mbase", "MVA", "pos", None),
        ("xl", "pu mbase", "nonneg", 0.0),
        ("ra", "pu mbase", "nonneg", 0.0),
        ("xd", "pu mbase", "nonneg", 0.0),
        ("xdp", "pu mbase", "pos", None),
        ("xdpp", "pu mbase", "nonneg", 0.0),
        ("Tdop", "s", "time", 0.0),
        ("Tdopp", "s", "time", 0.0),
        ("xq", "pu mbase", "nonneg", 0.0),
        ("xqp", "pu mbase", "nonneg", 0.0),
        ("xqpp", "pu mbase", "nonneg", 0.0),
        ("Tqop", "s", "time", 0.0),
        ("Tqopp", "s", "time", 0.0),
        ("H", "s on mbase", "pos", None),
        ("D0", "pu mbase", "real", 0.0),
        ("D1", "pu mbase", "real", 0.0),
        ("col19", "-", "real", 0.0),
        ("S10", "-", "nonneg", 0.0),
        ("S12", "-", "nonneg", 0.0),
        ("p_share", "-", "real", 0.0),     # share of the bus's P and Q generation (PST cols 22-23;
        ("q_share", "-", "real", 0.0),     # 0 and 0 mean 1 and 1): machines sharing one bus
    ],
    "exciter_static": [
        ("gen", "-", "gen", None),
        ("TR", "s", "time", 0.0),
        ("KA", "pu", "pos", None),
        ("TA", "s", "time", 0.0),
        ("TB", "s", "time", 0.0),
        ("TC", "s", "time", 0.0),
        ("Efd_max", "pu", "real", None),
        ("Efd_min", "pu", "real", None),
    ],
    "exciter_dc": [
        ("type", "-", "int", None),
        ("gen", "-", "gen", None),
        ("TR", "s", "time", 0.0),
        ("KA", "pu", "pos", None),
        ("TA", "s", "time", 0.0),
        ("TB", "s", "time", 0.0),
        ("TC", "s", "time", 0.0),
        ("VRmax", "pu", "real", None),
        ("VRmin", "pu", "real", None),
        ("KE", "pu", "real", None),
        ("TE", "s", "time", None),
        ("E1", "pu", "nonneg", 0.0),
        ("SE1", "-", "nonneg", 0.0),
        ("E2", "pu", "nonneg", 0.0),
        ("SE2", "-", "nonneg", 0.0),
        ("KF", "pu", "nonneg", 0.0),
        ("TF", "s", "pos", None),
    ],
    # IEEE ST3 exciters (PST exc_con type 3, all 20 columns)
    "exciter_st3": [
        ("type", "-", "int", None),
        ("gen", "-", "gen", None),
        ("TR", "s", "time", 0.0),
        ("KA", "pu", "nonneg", None),
        ("TA", "s", "pos", None),
        ("TB", "s", "time", 0.0),
        ("TC", "s", "time", 0.0),
        ("VRmax", "pu", "real", None),
        ("VRmin", "pu", "real", None),
        ("VImax", "pu", "real", None),
        ("VImin", "pu", "real", None),
        ("KJ", "pu", "pos", None),
        ("KP", "pu", "real", None),
        ("thetaP", "deg", "real", 0.0),
        ("KI", "pu", "real", 0.0),
        ("XL", "pu", "real", 0.0),
        ("KC", "pu", "nonneg", 0.0),
        ("Efd_max", "pu", "real", None),
        ("KG", "pu", "nonneg", 0.0),
        ("VGmax", "pu", "real", 0.0),
    ],
    "pss": [
        ("type", "-", "int", None),
        ("gen", "-", "gen", None),
        ("K", "pu", "real", None),
        ("Tw", "s", "pos", None),
        ("T1", "s", "time", None),
        ("T2", "s", "pos", None),
        ("T3", "s", "time", 0.0),
        ("T4", "s", "time", 0.0),
        ("Vmax", "pu", "real", None),
        ("Vmin", "pu", "real", None),
    ],
    "load": [
        ("bus", "-", "bus", None),
        ("fP", "-", "frac", 0.0),
        ("fQ", "-", "frac", 0.0),
        ("fIP", "-", "frac", 0.0),
        ("fIQ", "-", "frac", 0.0),
    ],
    "governor": [
        ("type", "-", "int", None),
        ("gen", "-", "gen", None),
        ("wref", "pu", "pos", 1.0),
        ("K", "pu mbase", "nonneg", None),
        ("Tmax", "pu mbase", "pos", None),
        ("Ts", "s", "pos", None),
        ("Tc", "s", "pos", None),
        ("T3", "s", "real", 0.0),     # lead time constants may be negative: a hydro unit's
        ("T4", "s", "real", 0.0),     # (1 - Tw s)/(1 + Tw s / 2) is T4 = -Tw, T5 = Tw/2 (PST tg)
        ("T5", "s", "pos", None),
    ],
    # network equivalents (generated for area models): a series admittance y = G + jB between two buses,
    # no charging; unlike a line, G may be negative (a Ward/REI equivalent need not be passive)
    "eqbranch": [
        ("from", "-", "bus", None),
        ("to", "-", "bus", None),
        ("G", "pu", "real", None),
        ("B", "pu", "real", None),
    ],
    # static VAr compensators (PST svc_con): B limits on the SVC's own base; Tc/Tb the optional lead-lag
    "svc": [
        ("id", "-", "id", None),
        ("bus", "-", "bus", None),
        ("mva", "MVA", "pos", None),
        ("Bmax", "pu svc base", "real", None),
        ("Bmin", "pu svc base", "real", None),
        ("K", "pu", "pos", None),
        ("T", "s", "pos", None),
        ("Tc", "s", "time", 0.0),
        ("Tb", "s", "time", 0.0),
    ],
    # active load modulation (PST lmod_con): a controlled conductance at a bus
    "lmod": [
        ("id", "-", "id", None),
        ("bus", "-", "bus", None),
        ("mva", "MVA", "pos", None),
        ("Gmax", "pu lmod base", "real", None),
        ("Gmin", "pu lmod base", "real", None),
        ("K", "pu", "real", None),
        ("T", "s", "pos", None),
    ],
    # induction motors (PST ind_con) and their mechanical loads (mld_con); motor base
    "motor": [
        ("id", "-", "id", None),
        ("bus", "-", "bus", None),
        ("mva", "MVA", "pos", None),
        ("rs", "pu", "nonneg", None),
        ("xs", "pu", "nonneg", None),
        ("Xm", "pu", "pos", None),
        ("rr", "pu", "pos", None),
        ("xr", "pu", "nonneg", None),
        ("H", "s", "pos", None),
        ("rr2", "pu", "real", 0.0),
        ("xr2", "pu", "real", 0.0),
        ("dbf", "-", "real", 0.0),
        ("isat", "pu", "real", 0.0),
        ("col14", "-", "real", 0.0),
        ("frac", "-", "real", None),       # share of the bus P load (an induction generator: of a negative load)
    ],
    "motor_load": [
        ("id", "-", "id", None),
        ("bus", "-", "bus", None),
        ("f1", "pu", "real", None),
        ("i1", "-", "real", None),
        ("f2", "pu", "real", None),
        ("i2", "-", "real", None),
    ],
    "tcsc": [
        ("id", "-", "id", None),
        ("from", "-", "bus", None),
        ("to", "-", "bus", None),
        ("K", "pu", "real", 1.0),
        ("T", "s", "pos", None),
        ("Bmax", "pu", "real", None),
        ("Bmin", "pu", "real", None),
    ],
}

REQUIRED_TABLES = ("bus", "line", "machine")
TABLE_ORDER = tuple(SCHEMAS)


def columns(table: str) -> list[str]:
    """Column names of a table, in file order."""
    return [c[0] for c in SCHEMAS[table]]


def col_index(table: str, name: str) -> int:
    """0-based column index of ``name`` in ``table``."""
    try:
        return columns(table).index(name)
    except ValueError:
        raise KeyError(f"table {table!r} has no column {name!r}") from None


@dataclass
class Case:
    """A validated case: tables as float arrays in the column order of :data:`SCHEMAS`.

    Attributes
    ----------
    name : short name (``data16m``)
    tables : table name -> array (rows, columns); absent tables are (0, ncols) arrays
    base_mva : system base [MVA]; freq_hz : nominal frequency [Hz]
    options : model options (:data:`OPTIONS`: ``pst_compat`` reproduce PST's numerical quirks, see
              docs; ``max_step`` the largest integration step [s] the case is stable with)
    line_alias : (a, b) -> (a, c): monitored line a-b measured on segment a-c (TCSC insertion)
    source : where the numbers come from; doc : free text
    """

    name: str
    tables: dict[str, np.ndarray]
    base_mva: float = 100.0
    freq_hz: float = 60.0
    options: dict = field(default_factory=dict)
    line_alias: dict = field(default_factory=dict)
    source: str = ""
    doc: str = ""
    origin: str = ""

    def table(self, name: str) -> np.ndarray:
        return self.tables[name]

    def col(self, table: str, name: str) -> np.ndarray:
        return self.tables[table][:, col_index(table, name)]

    def n(self, table: str) -> int:
        return self.tables[table].shape[0]

    @property
    def bus_numbers(self) -> np.ndarray:
        return self.col("bus", "bus").astype(int)

    @property
    def gen_numbers(self) -> np.ndarray:
        return self.col("machine", "mac").astype(int)

    def copy(self) -> "Case":
        return copy.deepcopy(self)

    def option(self, key: str, default=None):
        return self.options.get(key, default)


# ----------------------------------------------------------------------------------------------
# validation


def _fail(origin: str, table: str, row: int | None, col: int | None, msg: str) -> CaseError:
    where = f"{origin}: table '{table}'"
    if row is not None:
        where += f" row {row + 1}"
    if col is not None:
        where += f" column {col + 1} ('{columns(table)[col]}')"
    return CaseError(f"{where}: {msg}")


OPTIONS = {
    "pst_compat": "reproduce PST's numerical quirks (true/false)",
    "max_step": "largest integration step [s] the case is stable with; PST step schedules are capped "
                "to it (0 < max_step <= 0.05)",
    "lv_load": "non-conforming loads at or below 0.5 pu: 'pst' (PST's switch to the impedance of the "
               "pre-fault load) or 'continuous' (the impedance of the load at 0.5 pu); default 'pst' "
               "with pst_compat, else 'continuous'",
    "monitor": "lines recorded by default, as 'a-b' (measured at bus a toward b; PST's lmon_con)",
}

LV_LOAD_MODELS = ("pst", "continuous")


def _check_options(case: Case, org: str) -> None:
    for key, val in case.options.items():
        if key not in OPTIONS:
            raise CaseError(f"{org}: [options] unknown option {key!r} (known: {', '.join(OPTIONS)})")
    pc = case.options.get("pst_compat", False)
    if not isinstance(pc, bool):
        raise CaseError(f"{org}: [options] pst_compat must be true or false, got {pc!r}")
    lv = case.options.get("lv_load", "pst")
    if lv not in LV_LOAD_MODELS:
        raise CaseError(f"{org}: [options] lv_load must be one of {', '.join(LV_LOAD_MODELS)}, got {lv!r}")
    if "monitor" in case.options:
        mon = case.options["monitor"]
        if not isinstance(mon, list) or not all(isinstance(v, str) for v in mon):
            raise CaseError(f"{org}: [options] monitor must be a list of 'a-b' line names, got {mon!r}")
    if "max_step" in case.options:
        h = case.options["max_step"]
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not (0 < h <= 0.05):
            raise CaseError(f"{org}: [options] max_step must be a number of seconds in (0, 0.05], got {h!r}")


def validate(case: Case, machines: bool = True) -> Case:
    """Check every table against its schema and the cross-references between tables
    (``machines=False``: a load-flow case, the machine table may be empty).

    Raises CaseError naming table, row (1-based) and column (1-based) of the first problem.
    """
    org = case.origin or case.name
    _check_options(case, org)
    if not machines and case.tables.get("machine") is not None and case.tables["machine"].size == 0:
        case.tables["machine"] = np.zeros((0, len(SCHEMAS["machine"])))
    for t in REQUIRED_TABLES:
        if t == "machine" and not machines:
            continue
        if t not in case.tables or case.tables[t].shape[0] == 0:
            raise CaseError(f"{org}: required table '{t}' is missing or empty")
    for t in TABLE_ORDER:
        if t not in case.tables:
            case.tables[t] = np.zeros((0, len(SCHEMAS[t])))
        a = case.tables[t]
        if a.ndim != 2 or a.shape[1] != len(SCHEMAS[t]):
            raise CaseError(f"{org}: table '{t}' must have {len(SCHEMAS[t])} columns, has "
                            f"{a.shape[1] if a.ndim == 2 else a.shape}")
    buses = case.bus_numbers
    gens = case.gen_numbers
    bus_set = set(buses.tolist())
    gen_set = set(gens.tolist())
    for t in TABLE_ORDER:
        a = case.tables[t]
        for j, (name, _unit, kind, _d) in enumerate(SCHEMAS[t]):
            colv = a[:, j]
            for i, v in enumerate(colv):
                if not math.isfinite(v):
                    raise _fail(org, t, i, j, f"value {v} is not a finite number")
                if kind in ("id", "bus", "gen", "int") and v != round(v):
                    raise _fail(org, t, i, j, f"value {v} must be an integer")
                if kind == "id" and v <= 0:
                    raise _fail(org, t, i, j, f"number {v:g} must be positive")
                if kind == "bus" and int(v) not in bus_set:
                    raise _fail(org, t, i, j, f"unknown bus {int(v)}")
                if kind == "gen" and int(v) not in gen_set:
                    raise _fail(org, t, i, j, f"unknown generator {int(v)}")
                if kind == "time" and v < 0:
                    raise _fail(org, t, i, j, f"negative time constant {v:g} s")
                if kind == "pos" and v <= 0:
                    raise _fail(org, t, i, j, f"value {v:g} must be > 0")
                if kind == "nonneg" and v < 0:
                    raise _fail(org, t, i, j, f"value {v:g} must be >= 0")
                if kind == "status" and v not in (0.0, 1.0):
                    raise _fail(org, t, i, j, f"status {v:g} must be 1 (in service) or 0 (out)")
                if kind == "frac" and not 0.0 <= v <= 1.0:
                    raise _fail(org, t, i, j, f"fraction {v:g} must lie in [0, 1]")
            if kind == "id":
                uniq, counts = np.unique(colv, return_counts=True)
                if np.any(counts > 1):
                    dup = uniq[counts > 1][0]
                    i = int(np.flatnonzero(colv == dup)[1])
                    raise _fail(org, t, i, j, f"duplicate number {int(dup)}")
    _check_semantics(case, org)
    return case


def _check_semantics(case: Case, org: str) -> None:
    c = lambda t, n: col_index(t, n)  # noqa: E731
    bus = case.tables["bus"]
    btype = bus[:, c("bus", "type")]
    for i, v in enumerate(btype):
        if v not in (1, 2, 3):
            raise _fail(org, "bus", i, c("bus", "type"), f"bus type {v:g} must be 1 (swing), 2 (PV) or 3 (PQ)")
    if not np.any(btype == 1):
        raise _fail(org, "bus", None, None, "no swing bus (type 1)")
    line = case.tables["line"]
    for i, row in enumerate(line):
        if row[0] == row[1]:
            raise _fail(org, "line", i, 1, f"line connects bus {int(row[0])} to itself")
        if row[2] == 0 and row[3] == 0:
            raise _fail(org, "line", i, 3, "zero series impedance (R = X = 0)")
    mac = case.tables["machine"]
    bus_type = dict(zip(case.bus_numbers.tolist(), btype.tolist()))
    for i, row in enumerate(mac):
        b = int(row[c("machine", "bus")])
        if bus_type[b] == 3:
            raise _fail(org, "machine", i, c("machine", "bus"), f"bus {b} is a PQ bus, not a generator bus")
        xl, xd, xdp, xdpp = row[c("machine", "xl")], row[c("machine", "xd")], row[c("machine", "xdp")], row[c("machine", "xdpp")]
        if xd != 0 and xdpp != 0:  # subtransient model: the constants divide by x'd - xl and x'q - xl
            if xdp <= xl:
                raise _fail(org, "machine", i, c("machine", "xdp"), f"x'd = {xdp:g} must exceed xl = {xl:g}")
            if row[c("machine", "Tdop")] <= 0 or row[c("machine", "Tdopp")] <= 0:
                j = c("machine", "Tdop") if row[c("machine", "Tdop")] <= 0 else c("machine", "Tdopp")
                raise _fail(org, "machine", i, j, "subtransient model needs T'do > 0 and T''do > 0")
        if xd != 0 and row[c("machine", "Tdop")] <= 0:
            raise _fail(org, "machine", i, c("machine", "Tdop"), "transient models need T'do > 0")
    for t in ("exciter_static", "exciter_dc"):
        a = case.tables[t]
        lo, hi = (c(t, "Efd_min"), c(t, "Efd_max")) if t == "exciter_static" else (c(t, "VRmin"), c(t, "VRmax"))
        for i, row in enumerate(a):
            if row[hi] < row[lo]:
                raise _fail(org, t, i, hi, f"upper limit {row[hi]:g} below lower limit {row[lo]:g}")
            if t == "exciter_dc" and row[0] not in (1, 2):
                raise _fail(org, t, i, 0, f"DC exciter type {row[0]:g} must be 1 or 2")
            if t == "exciter_dc" and row[c(t, "E2")] == 0 and row[c(t, "SE1")] != 0 and row[c(t, "SE2")] < 0:
                raise _fail(org, t, i, c(t, "SE2"), "saturation exponent must be >= 0")
    exc_gens = np.concatenate([case.tables["exciter_static"][:, 0], case.tables["exciter_dc"][:, 1],
                               case.tables["exciter_st3"][:, 1]])
    uniq, counts = np.unique(exc_gens, return_counts=True)
    if np.any(counts > 1):
        g = int(uniq[counts > 1][0])
        raise CaseError(f"{org}: generator {g} has more than one exciter (tables 'exciter_static'/'exciter_dc')")
    pss = case.tables["pss"]
    exc_set = set(exc_gens.astype(int).tolist())
    for i, row in enumerate(pss):
        if row[0] not in (1, 2):
            raise _fail(org, "pss", i, 0, f"PSS type {row[0]:g} must be 1 (speed) or 2 (power)")
        if int(row[1]) not in exc_set:
            raise _fail(org, "pss", i, 1, f"generator {int(row[1])} has a PSS but no exciter")
        if row[c("pss", "Vmax")] < row[c("pss", "Vmin")]:
            raise _fail(org, "pss", i, c("pss", "Vmax"), "Vmax below Vmin")
    _unique_per_gen(case, "pss", org)
    gov = case.tables["governor"]
    for i, row in enumerate(gov):
        if row[0] != 1:
            raise _fail(org, "governor", i, 0, f"governor type {row[0]:g} not supported (only tg type 1)")
    _unique_per_gen(case, "governor", org)
    load = case.tables["load"]
    for i, row in enumerate(load):
        if row[1] + row[3] > 1 + 1e-12:
            raise _fail(org, "load", i, 3, "constant-power plus constant-current P fractions exceed 1")
        if row[2] + row[4] > 1 + 1e-12:
            raise _fail(org, "load", i, 4, "constant-power plus constant-current Q fractions exceed 1")
    uniq, counts = np.unique(load[:, 0], return_counts=True)
    if np.any(counts > 1):
        raise CaseError(f"{org}: table 'load': bus {int(uniq[counts > 1][0])} listed twice")
    tc = case.tables["tcsc"]
    for i, row in enumerate(tc):
        if row[1] == row[2]:
            raise _fail(org, "tcsc", i, 2, "TCSC from and to bus are the same")
        if row[c("tcsc", "Bmax")] < row[c("tcsc", "Bmin")]:
            raise _fail(org, "tcsc", i, c("tcsc", "Bmax"), "Bmax below Bmin")


def _unique_per_gen(case: Case, table: str, org: str) -> None:
    g = case.tables[table][:, col_index(table, "gen")]
    uniq, counts = np.unique(g, return_counts=True)
    if np.any(counts > 1):
        raise CaseError(f"{org}: table '{table}': generator {int(uniq[counts > 1][0])} listed twice")


# ----------------------------------------------------------------------------------------------
# table construction from named columns


def table_from_rows(table: str, cols: list[str], rows: list, origin: str) -> np.ndarray:
    """Build a table array from column names and row lists, filling defaults of missing columns."""
    if table not in SCHEMAS:
        raise CaseError(f"{origin}: unknown table '{table}' (known: {', '.join(SCHEMAS)})")
    names = columns(table)
    for k, n in enumerate(cols):
        if n not in names:
            raise CaseError(f"{origin}: table '{table}' column {k + 1}: unknown column name '{n}' "
                            f"(expected {', '.join(names)})")
    if len(set(cols)) != len(cols):
        raise CaseError(f"{origin}: table '{table}': a column name is repeated")
    out = np.zeros((len(rows), len(names)))
    for j, (name, _u, _k, default) in enumerate(SCHEMAS[table]):
        if name not in cols:
            if default is None:
                raise CaseError(f"{origin}: table '{table}': required column '{name}' is missing")
            out[:, j] = default
    pos = [names.index(n) for n in cols]
    for i, r in enumerate(rows):
        if not isinstance(r, (list, tuple)):
            raise CaseError(f"{origin}: table '{table}' row {i + 1}: expected a list of numbers")
        if len(r) != len(cols):
            raise CaseError(f"{origin}: table '{table}' row {i + 1}: has {len(r)} values, "
                            f"expected {len(cols)} (one per column)")
        for k, v in enumerate(r):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise CaseError(f"{origin}: table '{table}' row {i + 1} column {pos[k] + 1} "
                                f"('{cols[k]}'): non-numeric entry {v!r}")
            out[i, pos[k]] = float(v)
    return out


# ----------------------------------------------------------------------------------------------
# loaders


def resolve_case_path(name_or_path: str | Path) -> Path:
    """A case name (``data16m``) from ``plant/cases`` or a path to a ``.toml`` or PST ``.m`` file."""
    return resolve_named(name_or_path, CASES_DIR, "case", CaseError, (".toml", ".m"))


def load_case(name_or_path: str | Path, machines: bool = True) -> Case:
    """Load and validate a case by name (``data16m``, ``paper70``) or path (``.toml`` or PST ``.m``).
    ``machines=False`` also takes a case without machines (a load-flow case: PST's d2a_vs)."""
    path = resolve_case_path(name_or_path)
    if path.suffix == ".m":
        from .pst_reader import read_pst_case

        return validate(read_pst_case(path, machines=machines), machines=machines)
    return validate(_load_toml(path, seen=()), machines=machines)


def _load_toml(path: Path, seen: tuple) -> Case:
    origin = path.name
    if path.resolve() in seen:
        raise CaseError(f"{origin}: 'extends' forms a cycle")
    doc = read_toml(path, CaseError)
    meta = doc.get("case", {})
    if not isinstance(meta, dict):
        raise CaseError(f"{origin}: [case] must be a table")
    if "extends" in meta:
        base = _load_toml(resolve_case_path(meta["extends"]) if not Path(meta["extends"]).is_absolute()
                          else Path(meta["extends"]), seen + (path.resolve(),))
        case = base
        case.source = meta.get("source", base.source)
    else:
        case = Case(name=meta.get("name", path.stem), tables={})
        case.source = meta.get("source", "")
    case.name = meta.get("name", path.stem)
    case.origin = origin
    case.doc = meta.get("description", case.doc)
    for key in ("base_mva", "freq_hz"):
        if key in meta:
            v = meta[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise CaseError(f"{origin}: [case] {key} must be a positive number, got {v!r}")
            setattr(case, key, float(v))
    opts = doc.get("options", {})
    if not isinstance(opts, dict):
        raise CaseError(f"{origin}: [options] must be a table")
    case.options = {**case.options, **opts}
    for tname, tval in doc.items():
        if tname in ("case", "options", "insert_tcsc"):
            continue
        if tname not in SCHEMAS:
            raise CaseError(f"{origin}: unknown table '{tname}' (known: {', '.join(SCHEMAS)})")
        if not isinstance(tval, dict) or "columns" not in tval or "rows" not in tval:
            raise CaseError(f"{origin}: table '{tname}' needs 'columns' and 'rows'")
        case.tables[tname] = table_from_rows(tname, list(tval["columns"]), list(tval["rows"]), origin)
    for k, ins in enumerate(doc.get("insert_tcsc", [])):
        try:
            insert_tcsc(case, **ins)
        except TypeError as exc:
            raise CaseError(f"{origin}: insert_tcsc entry {k + 1}: {exc}") from None
    return case


def insert_tcsc(case: Case, line, buses, compensation: float, K: float = 1.0, T: float = 0.05,
                Bmax: float = 1.0, Bmin: float = -1.0, circuit: int = 1) -> Case:
    """Insert a TCSC into line ``line = (a, b)`` between two new buses ``buses = (p, q)``.

    PST's recipe: the line row a-b becomes a-p (R/2, X/2, B/2), p-q (0, -k*X, 0) and q-b
    (R/2, X/2, B/2), where ``compensation`` = k is the fixed series compensation (fraction of X);
    p and q are new PQ buses without load, kept as network nodes (load rows with zero fractions);
    the TCSC row [id, p, q, K, T, Bmax, Bmin] is appended (B on the system base, B > 0 reduces the
    net series capacitive reactance). The monitored line a-b is then measured on segment a-p.
    """
    org = case.origin or case.name
    a, b = int(line[0]), int(line[1])
    p, q = int(buses[0]), int(buses[1])
    if not 0.0 <= compensation < 1.0:
        raise CaseError(f"{org}: insert_tcsc: compensation {compensation} must lie in [0, 1)")
    lines = case.tables["line"]
    hits = [i for i, r in enumerate(lines) if {int(r[0]), int(r[1])} == {a, b}]
    if len(hits) < circuit:
        raise CaseError(f"{org}: insert_tcsc: no line {a}-{b} (circuit {circuit}) in the case")
    i = hits[circuit - 1]
    bus_numbers = set(case.bus_numbers.tolist())
    for nb in (p, q):
        if nb in bus_numbers:
            raise CaseError(f"{org}: insert_tcsc: bus {nb} already exists")
    row = lines[i].copy()
    f, t = int(row[0]), int(row[1])
    if f != a:  # orient so that a is the 'from' end of the first segment
        a, b = f, t
    R, X, B = row[2], row[3], row[4]
    st = row[col_index("line", "status")]
    seg1, cap, seg2 = np.zeros((3, row.size))
    seg1[:8] = [a, p, R / 2, X / 2, B / 2, row[5], row[6], st]
    seg1[8:] = row[8:]   # a tap changer stays with the segment that keeps the tap
    cap[:8] = [p, q, 0.0, -compensation * X, 0.0, 0.0, 0.0, st]
    seg2[:8] = [q, b, R / 2, X / 2, B / 2, 0.0, 0.0, st]
    case.tables["line"] = np.vstack([lines[:i], seg1, cap, seg2, lines[i + 1:]])
    bus = case.tables["bus"]
    ref = bus[case.bus_numbers == a][0]
    newb = np.zeros((2, bus.shape[1]))
    newb[:, 0] = [p, q]
    newb[:, col_index("bus", "V")] = ref[col_index("bus", "V")]
    newb[:, col_index("bus", "theta")] = ref[col_index("bus", "theta")]
    newb[:, col_index("bus", "type")] = 3
    newb[:, col_index("bus", "Qg_max")] = 999.0
    newb[:, col_index("bus", "Qg_min")] = -999.0
    case.tables["bus"] = np.vstack([bus, newb])
    load = case.tables.get("load", np.zeros((0, 5)))
    case.tables["load"] = np.vstack([load, [[p, 0, 0, 0, 0], [q, 0, 0, 0, 0]]])
    tc = case.tables.get("tcsc", np.zeros((0, 7)))
    tid = (int(tc[:, 0].max()) + 1) if tc.shape[0] else 1
    case.tables["tcsc"] = np.vstack([tc, [[tid, p, q, K, T, Bmax, Bmin]]])
    case.line_alias[(a, b)] = (a, p)
    case.line_alias[(b, a)] = (b, q)
    return case
