"""Reader of PST (MATLAB Power System Toolbox) data files ``data*.m``.

PST data files are MATLAB scripts. This module reads the subset they use without running MATLAB
and without ``eval``: a small lexer, a statement splitter and a recursive-descent evaluator of
constant expressions.

Supported syntax:

* ``name = [ ... ];`` matrix literals over many lines; rows end at ``;`` or a newline, entries are
  separated by commas and/or blanks with MATLAB's rule (inside brackets ``1 -2`` is two entries,
  ``1 - 2`` and ``1 -2*3``... see :func:`_split_entries`);
* ``%`` comments, ``%{ ... %}`` block comments, ``...`` continuations, quoted strings (a ``%`` in a
  string is not a comment);
* entries that are constant expressions: numbers (``.5``, ``1e-3``, ``1.2E+02``), ``+ - * / \\ ^``,
  parentheses, ``pi``, ``Inf``, ``NaN``, ``eps``;
* ``name(i, j) = value;`` element assignments (the matrix grows with zeros, as in MATLAB);
* anything else (``disp(...)``, ``clear``, other variables) is skipped; when a table is assigned
  twice the last assignment wins.

Tables are then mapped onto :data:`plant.case.SCHEMAS` (:func:`read_pst_case`) and ``sw_con`` onto a
:class:`~plant.scenario.Scenario` (:func:`read_pst_scenario`). Every problem raises
:class:`~plant.errors.CaseError` naming the file, the PST table, the row and the column (1-based).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .case import Case
from .errors import CaseError, ScenarioError
from .scenario import Event, Scenario, make_event, validate_step_schedule

# PST tables this reader maps onto the project's tables
NEEDED = ("bus", "line", "mac_con", "exc_con", "pss_con", "load_con", "tg_con", "tcsc_con", "sw_con")
REQUIRED = ("bus", "line", "mac_con")
# PST tables that change the dynamics but have no model here: non-empty -> CaseError
UNSUPPORTED = {
    "svc_con": "static VAr compensators",
    "svc_dc": "SVC damping controllers",
    "tcsc_dc": "TCSC damping controllers",
    "lmod_con": "active load modulation",
    "rlmod_con": "reactive load modulation",
    "ind_con": "induction motors",
    "igen_con": "induction generators",
    "mld_con": "motor load data",
    "dpw_con": "delta-P/omega filters",
    "dcsp_con": "HVDC converters",
    "dcl_con": "HVDC lines",
    "dcc_con": "HVDC controls",
    "dcr_dc": "HVDC rectifier damping controllers",
    "dci_dc": "HVDC inverter damping controllers",
}
TRACKED = frozenset(NEEDED) | frozenset(UNSUPPORTED)
# not read by s_simu, hence ignored like any other variable: ibus_con, netg_con, stab_con, exc_con1

CONSTANTS = {"pi": math.pi, "Inf": math.inf, "inf": math.inf, "NaN": math.nan, "nan": math.nan,
             "eps": 2.0 ** -52}
BLOCK_OPEN = frozenset({"if", "for", "parfor", "while", "switch", "try", "function", "spmd"})
EXC_TYPES = {0: "simple static exciter, smpexc", 1: "IEEE DC1, exc_dc12", 2: "IEEE DC2, exc_dc12",
             3: "IEEE ST3, exc_st3", 4: "simple exciter with PI regulator, smppi"}
FAULT_TYPES = {0: "three-phase fault", 1: "line-to-ground fault", 2: "line-to-line-to-ground fault",
               3: "line-to-line fault", 4: "loss of line", 5: "loss of load", 6: "no fault",
               7: "three-phase fault without line loss"}


# ---------------------------------------------------------------------------------------------- lexer


@dataclass(frozen=True)
class Tok:
    """One token: kind is num, id, str, op, nl (newline) or bad (unreadable text)."""

    kind: str
    text: str
    start: int
    end: int
    line: int
    space: bool  # blank (or a continuation) between the previous token and this one

    def is_op(self, *ops: str) -> bool:
        return self.kind == "op" and self.text in ops


_NUM = re.compile(r"(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_ID = re.compile(r"[A-Za-z_]\w*")
_OPS2 = ("==", "~=", "<=", ">=", "&&", "||", ".*", "./", ".\\", ".^", ".'")
_OPS1 = frozenset("+-*/\\^<>&|~!=:@.,;()[]{}")
_ENDS_OPERAND = frozenset({")", "]", "}", "'", ".'"})


def _ends_operand(t: Tok) -> bool:
    return t.kind in ("num", "id", "str", "bad") or t.is_op(*_ENDS_OPERAND)


def _skip_block_comment(text: str, i: int) -> tuple[int, int] | None:
    """If a line holding only ``%{`` starts at or before ``i``, the end of the block and its newlines."""
    ls = text.rfind("\n", 0, i) + 1
    le = text.find("\n", i)
    le = len(text) if le < 0 else le
    if text[ls:le].strip() != "%{":
        return None
    depth, pos, nls = 0, ls, 0
    while pos < len(text):
        e = text.find("\n", pos)
        e = len(text) if e < 0 else e
        s = text[pos:e].strip()
        depth += (s == "%{") - (s == "%}")
        if depth == 0:
            return e, nls
        pos, nls = e + 1, nls + 1
    return len(text), nls


def _lex(text: str) -> list[Tok]:
    """Tokens of a MATLAB script; comments and continuations are dropped, newlines kept."""
    toks: list[Tok] = []
    i, n, line, space = 0, len(text), 1, False

    def add(kind: str, j: int) -> None:
        nonlocal i, space
        toks.append(Tok(kind, text[i:j], i, j, line, space))
        i, space = j, False

    while i < n:
        c = text[i]
        if c == "\n":
            add("nl", i + 1)
            line += 1
        elif c in " \t\r\f\v":
            i, space = i + 1, True
        elif c == "%":
            blk = _skip_block_comment(text, i)
            if blk is not None:
                i, line = blk[0], line + blk[1]
            else:
                j = text.find("\n", i)
                i = n if j < 0 else j
        elif text.startswith("...", i):
            j = text.find("\n", i)
            i, space = (n if j < 0 else j + 1), True
            line += j >= 0
        elif c == '"' or (c == "'" and not (toks and not space and _ends_operand(toks[-1]))):
            add(*_string_end(text, i))
        elif c.isdigit() or (c == "." and text[i + 1:i + 2].isdigit()):
            j = _NUM.match(text, i).end()
            if text[j - 1] == "." and text.startswith("..", j):  # "5..." is 5 and a continuation
                j -= 1
            add("num", j)
        elif c.isalpha() or c == "_":
            add("id", _ID.match(text, i).end())
        elif text[i:i + 2] in _OPS2:
            add("op", i + 2)
        elif c in _OPS1:
            add("op", i + 1)
        else:
            add("bad", i + 1)
    return toks


def _string_end(text: str, i: int) -> tuple[str, int]:
    """(kind, end) of the quoted string starting at ``i`` (doubled quotes escape); bad if unclosed."""
    q, j = text[i], i + 1
    while j < len(text) and text[j] != "\n":
        if text[j] == q:
            if text[j + 1:j + 2] != q:
                return "str", j + 1
            j += 1
        j += 1
    return "bad", j


# ---------------------------------------------------------------------------------------------- statements


@dataclass
class _Stmt:
    toks: list[Tok]
    depth: int = 0                 # if/for/while... nesting
    open_line: int | None = None   # line of a '[' never closed
    cut_line: int | None = None    # the literal was cut before this line (an assignment inside it)


def _statements(toks: list[Tok]) -> list[_Stmt]:
    """Split tokens into statements at top-level newlines, ``;`` and ``,``."""
    out: list[_Stmt] = []
    cur: list[int] = []
    stack: list[tuple[str, int]] = []
    closer = {")": "(", "]": "[", "}": "{"}
    i = 0
    while i < len(toks):
        t = toks[i]
        if t.is_op("(", "[", "{"):
            stack.append((t.text, t.line))
        elif t.is_op(")", "]", "}") and any(s[0] == closer[t.text] for s in stack):
            while stack.pop()[0] != closer[t.text]:
                pass
        elif t.kind == "nl" or t.is_op(",", ";"):
            while t.kind == "nl" and stack and stack[-1][0] == "(":
                stack.pop()
            if not stack:
                if cur:
                    out.append(_Stmt([toks[k] for k in cur]))
                cur = []
                i += 1
                continue
        elif t.is_op("=") and any(s[0] in "[{" for s in stack):
            # an assignment inside brackets: the bracket opened earlier was never closed
            opened = next(s[1] for s in stack if s[0] in "[{")
            first = next((k for k, idx in enumerate(cur) if toks[idx].line == t.line), len(cur))
            if first > 0:
                out.append(_Stmt([toks[k] for k in cur[:first]], open_line=opened, cut_line=t.line))
                i, cur, stack = (cur[first] if first < len(cur) else i), [], []
                continue
            while i < len(toks) and toks[i].kind != "nl":
                cur.append(i)
                i += 1
            out.append(_Stmt([toks[k] for k in cur], open_line=opened, cut_line=t.line))
            cur, stack = [], []
            continue
        cur.append(i)
        i += 1
    if cur:
        opened = next((s[1] for s in stack if s[0] in "[{"), None)
        out.append(_Stmt([toks[k] for k in cur], open_line=opened))
    depth = 0
    for s in out:
        head = s.toks[0]
        if head.kind == "id" and head.text == "end":
            depth = max(0, depth - 1)
        s.depth = depth
        if head.kind == "id" and head.text in BLOCK_OPEN:
            depth += 1
    return out


# ---------------------------------------------------------------------------------------------- expressions


class _Bad(Exception):
    """An entry that is not a constant numeric expression (the message says why)."""


class _Expr:
    """Recursive-descent evaluator: sum := prod (+|- prod)*; prod := unary (*|/|\\ unary)*;
    unary := (+|-) unary | power; power := atom (^ (+|-)* atom)*; atom := number | constant | (sum)."""

    def __init__(self, toks: list[Tok]):
        self.toks, self.i = toks, 0

    def value(self) -> float:
        if not self.toks:
            raise _Bad("empty entry")
        v = self.sum()
        if self.i < len(self.toks):
            t = self.toks[self.i]
            raise _Bad("unbalanced parenthesis" if t.is_op(")") else f"unexpected '{t.text}'")
        return v

    def peek(self, *ops: str) -> str | None:
        t = self.toks[self.i] if self.i < len(self.toks) else None
        if t is not None and t.is_op(*ops):
            self.i += 1
            return t.text
        return None

    def sum(self) -> float:
        v = self.prod()
        while op := self.peek("+", "-"):
            w = self.prod()
            v = v + w if op == "+" else v - w
        return v

    def prod(self) -> float:
        v = self.unary()
        while op := self.peek("*", ".*", "/", "./", "\\", ".\\"):
            w = self.unary()
            a, b = (v, w) if op in ("*", ".*", "/", "./") else (w, v)
            if op in ("*", ".*"):
                v = a * b
            elif b == 0:
                raise _Bad("division by zero")
            else:
                v = a / b
        return v

    def unary(self) -> float:
        if op := self.peek("+", "-"):
            v = self.unary()
            return -v if op == "-" else v
        return self.power()

    def power(self) -> float:
        v = self.atom()
        while self.peek("^", ".^"):
            sign = 1.0
            while op := self.peek("+", "-"):
                sign = -sign if op == "-" else sign
            e = sign * self.atom()
            try:
                r = v ** e
            except (ZeroDivisionError, OverflowError):
                raise _Bad("invalid power") from None
            if isinstance(r, complex):
                raise _Bad("complex result")
            v = r
        return v

    def atom(self) -> float:
        if self.i >= len(self.toks):
            raise _Bad("incomplete expression")
        t = self.toks[self.i]
        self.i += 1
        if t.kind == "num":
            return float(t.text)
        if t.kind == "id":
            if t.text in CONSTANTS:
                return CONSTANTS[t.text]
            raise _Bad(f"unknown name '{t.text}'; only numbers and constant expressions are read")
        if t.is_op("("):
            v = self.sum()
            if not self.peek(")"):
                raise _Bad("unbalanced parenthesis")
            return v
        if t.is_op(")"):
            raise _Bad("unbalanced parenthesis")
        raise _Bad(f"unexpected '{t.text}'")


def _split_entries(row: list[Tok]) -> list[list[Tok]]:
    """Entries of one matrix row. Commas separate; so do blanks between two operands, where a
    ``+``/``-`` after a blank and directly before its operand starts a new entry (``1 -2`` is two
    entries, ``1 - 2`` and ``1 -2*3`` are one and two entries, as in MATLAB)."""
    entries: list[list[Tok]] = []
    cur: list[Tok] = []
    depth = 0
    for k, t in enumerate(row):
        if depth == 0 and t.is_op(","):
            entries.append(cur)
            cur = []
            continue
        if depth == 0 and cur and t.space and _ends_operand(cur[-1]):
            if t.is_op("+", "-"):
                nxt = row[k + 1] if k + 1 < len(row) else None
                new = nxt is not None and not nxt.space
            else:
                new = t.kind in ("num", "id", "str", "bad") or t.is_op("(", "[", "{", "@", "~", "!")
            if new:
                entries.append(cur)
                cur = []
        cur.append(t)
        depth += t.is_op("(", "[", "{") - t.is_op(")", "]", "}")
    if cur or not entries:  # a trailing comma is allowed
        entries.append(cur)
    return entries


# ---------------------------------------------------------------------------------------------- file


@dataclass
class _Matrix:
    rows: list[list[float]]
    lines: list[int]          # source line of each row
    line: int                 # line of the assignment

    def array(self) -> np.ndarray:
        if not self.rows:
            return np.zeros((0, 0))
        return np.array(self.rows, dtype=float)


@dataclass
class _PstFile:
    origin: str
    text: str
    mats: dict[str, _Matrix] = field(default_factory=dict)
    opaque: dict[str, int] = field(default_factory=dict)  # unsupported tables set by other statements

    def where(self, table: str, row: int | None = None, col: int | None = None, line: int | None = None) -> str:
        s = f"{self.origin}: table '{table}'"
        if row is not None:
            s += f" row {row}"
        if col is not None:
            s += f" column {col}"
        if line is not None:
            s += f" (line {line})"
        return s

    def src(self, toks: list[Tok]) -> str:
        return self.text[toks[0].start:toks[-1].end] if toks else ""


def _matching(toks: list[Tok], k: int) -> int | None:
    """Index of the bracket closing the one at ``k`` (same kind), or None."""
    o = toks[k].text
    c = {"(": ")", "[": "]", "{": "}"}[o]
    depth = 0
    for j in range(k, len(toks)):
        depth += toks[j].is_op(o) - toks[j].is_op(c)
        if depth == 0:
            return j
    return None


def _parse_matrix(f: _PstFile, name: str, body: list[Tok], line: int) -> _Matrix:
    """Rows of the literal between ``[`` and ``]``; entries must evaluate to numbers."""
    m = _Matrix([], [], line)
    row: list[Tok] = []
    depth = 0
    for t in body + [Tok("nl", "\n", 0, 0, 0, False)]:
        if depth == 0 and (t.kind == "nl" or t.is_op(";")):
            if row:
                _add_row(f, name, m, row)
            row = []
            continue
        row.append(t)
        depth += t.is_op("[", "{") - t.is_op("]", "}")
    return m


def _add_row(f: _PstFile, name: str, m: _Matrix, row: list[Tok]) -> None:
    r, ln = len(m.rows) + 1, row[0].line
    values = []
    for c, ent in enumerate(_split_entries(row), start=1):
        try:
            values.append(_Expr(ent).value())
        except _Bad as exc:
            shown = f" '{f.src(ent)}'" if ent else ""
            raise CaseError(f"{f.where(name, r, c, ln)}: non-numeric entry{shown} ({exc})") from None
    if m.rows and len(values) != len(m.rows[0]):
        raise CaseError(f"{f.where(name, r, None, ln)}: has {len(values)} entries but row 1 has "
                        f"{len(m.rows[0])} (every row needs the same number of columns)")
    m.rows.append(values)
    m.lines.append(ln)


def _scalar(f: _PstFile, name: str, toks: list[Tok], what: str, line: int) -> float:
    try:
        return _Expr(toks).value()
    except _Bad as exc:
        raise CaseError(f"{f.where(name, None, None, line)}: {what} '{f.src(toks)}' is not a number "
                        f"({exc})") from None


def _assign_element(f: _PstFile, name: str, toks: list[Tok], close: int) -> None:
    """``name(i, j) = value``: set one element, growing the matrix with zeros like MATLAB."""
    line = toks[0].line
    args: list[list[Tok]] = [[]]
    depth = 0
    for t in toks[2:close]:
        if depth == 0 and t.is_op(","):
            args.append([])
            continue
        depth += t.is_op("(", "[", "{") - t.is_op(")", "]", "}")
        args[-1].append(t)
    rhs = toks[close + 2:]
    unsupported = (len(args) != 2 or any(a.kind == "id" and a.text == "end" or a.is_op(":")
                                         for arg in args for a in arg)
                   or (rhs and rhs[0].is_op("[")))
    if unsupported:
        raise CaseError(f"{f.where(name, None, None, line)}: statement '{f.src(toks)}' is not supported "
                        f"(only name(i, j) = number)")
    idx = []
    for arg in args:
        v = _scalar(f, name, arg, "index", line)
        if v != round(v) or v < 1 or v > 1e6:
            raise CaseError(f"{f.where(name, None, None, line)}: index {v:g} must be a positive integer")
        idx.append(int(v))
    i, j = idx
    try:
        val = _Expr(rhs).value()
    except _Bad as exc:
        raise CaseError(f"{f.where(name, i, j, line)}: non-numeric entry '{f.src(rhs)}' ({exc})") from None
    m = f.mats.get(name) or _Matrix([], [], line)
    width = max(j, len(m.rows[0]) if m.rows else 0)
    for r in m.rows:
        r.extend([0.0] * (width - len(r)))
    while len(m.rows) < i:
        m.rows.append([0.0] * width)
        m.lines.append(line)
    m.rows[i - 1][j - 1] = val
    f.mats[name] = m
    f.opaque.pop(name, None)


def _interpret(f: _PstFile, s: _Stmt) -> None:
    toks = s.toks
    head = toks[0]
    if head.kind != "id" or head.text not in TRACKED or len(toks) < 2:
        return
    name, line = head.text, head.line
    if toks[1].is_op("="):
        eq = 1
    elif toks[1].is_op("(", "{"):
        close = _matching(toks, 1)
        if close is None:
            raise CaseError(f"{f.where(name, None, None, line)}: unbalanced parenthesis in '{f.src(toks)}'")
        if close + 1 >= len(toks) or not toks[close + 1].is_op("="):
            return  # a display or a call, not an assignment
        eq = close + 1
    else:
        return
    if s.open_line is not None:
        end = f" before line {s.cut_line}" if s.cut_line else " before the end of the file"
        raise CaseError(f"{f.where(name, None, None, line)}: unterminated matrix literal: the bracket "
                        f"opened on line {s.open_line} is not closed{end}")
    if s.depth > 0:
        raise CaseError(f"{f.where(name, None, None, line)}: assigned inside an if/for/while block; "
                        f"conditional data is not supported")
    rhs = toks[eq + 1:]
    if eq > 1:
        if name in UNSUPPORTED:
            if not (len(rhs) == 2 and rhs[0].is_op("[") and rhs[1].is_op("]")):
                f.opaque[name] = line
            return
        if toks[1].is_op("{"):
            raise CaseError(f"{f.where(name, None, None, line)}: statement '{f.src(toks)}' is not supported")
        _assign_element(f, name, toks, eq - 1)
        return
    if rhs and rhs[0].is_op("[") and _matching(rhs, 0) == len(rhs) - 1:
        f.mats[name] = _parse_matrix(f, name, rhs[1:-1], line)
        f.opaque.pop(name, None)
    elif name in UNSUPPORTED:
        if not (rhs and rhs[0].is_op("{") and _matching(rhs, 0) == 1):  # not an empty cell {}
            f.opaque[name] = line
        f.mats.pop(name, None)
    else:
        raise CaseError(f"{f.where(name, None, None, line)}: only a matrix literal [ ... ] can be read, "
                        f"got '{f.src(rhs)}'")


def _parse_text(text: str, origin: str) -> _PstFile:
    f = _PstFile(origin, text.replace("\r\n", "\n").replace("\r", "\n"))
    for s in _statements(_lex(f.text)):
        _interpret(f, s)
    return f


def _parse_path(path: str | Path) -> tuple[Path, _PstFile]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CaseError(f"{p.name}: cannot read: {exc}") from None
    return p, _parse_text(text, p.name)


def parse_pst_text(text: str, origin: str = "<text>") -> dict[str, np.ndarray]:
    """The PST tables (``bus``, ``mac_con``, ``svc_con``...) assigned in MATLAB source ``text``, as
    parsed (PST columns, no mapping); other variables are not evaluated."""
    return {k: m.array() for k, m in _parse_text(text, origin).mats.items()}


# ---------------------------------------------------------------------------------------------- tables


def _get(f: _PstFile, name: str, min_cols: int) -> np.ndarray | None:
    """The table as an array (None if absent or empty), with at least ``min_cols`` columns."""
    m = f.mats.get(name)
    if m is None or not m.rows:
        return None
    a = m.array()
    if a.shape[1] < min_cols:
        raise CaseError(f"{f.origin}: table '{name}' has {a.shape[1]} columns; PST needs at least {min_cols}")
    return a


def _fit(a: np.ndarray, fill: list[float]) -> np.ndarray:
    """The first ``len(fill)`` columns of ``a``; missing columns take their ``fill`` value."""
    n = len(fill)
    out = np.tile(np.asarray(fill, dtype=float), (a.shape[0], 1))
    k = min(n, a.shape[1])
    out[:, :k] = a[:, :k]
    return out


def _model_type(f: _PstFile, table: str, a: np.ndarray, i: int) -> int:
    v = a[i, 0]
    if not math.isfinite(v) or v != round(v):
        raise CaseError(f"{f.where(table, i + 1, 1, f.mats[table].lines[i])}: model type {v:g} must be an integer")
    return int(v)


def _exciters(f: _PstFile) -> tuple[np.ndarray, np.ndarray]:
    """exc_con split by col 1: type 0 -> exciter_static, types 1/2 -> exciter_dc."""
    a = _get(f, "exc_con", 9)
    static, dc = np.zeros((0, 8)), np.zeros((0, 17))
    if a is None:
        return static, dc
    types = [_model_type(f, "exc_con", a, i) for i in range(a.shape[0])]
    for i, t in enumerate(types):
        if t not in (0, 1, 2):
            what = f"({EXC_TYPES[t]}) is not supported" if t in EXC_TYPES else "is unknown (PST has 0-4)"
            raise CaseError(f"{f.where('exc_con', i + 1, 1, f.mats['exc_con'].lines[i])}: exciter type {t} {what}")
    is_dc = np.array(types) > 0
    if is_dc.any() and a.shape[1] < 17:
        raise CaseError(f"{f.origin}: table 'exc_con' has {a.shape[1]} columns; PST needs at least 17 "
                        f"for DC exciters (type 1/2)")
    static = a[~is_dc][:, 1:9]
    if is_dc.any():
        dc = a[is_dc][:, :17]
    return static, dc


def _bus(f: _PstFile) -> np.ndarray:
    """PST bus columns 1-12 and the voltage limits of columns 14-15 (column 13, the rated kV, is not
    used by the simulation)."""
    a = _fit(_get(f, "bus", 10), [0.0] * 10 + [999.0, -999.0] + [0.0] * 3)
    return np.hstack([a[:, :12], a[:, 13:15]])


def _lines(f: _PstFile) -> np.ndarray:
    """PST line columns 1-7, in service, then the tap changer of columns 8-10."""
    a = _fit(_get(f, "line", 5), [0.0] * 10)
    return np.hstack([a[:, :7], np.ones((a.shape[0], 1)), a[:, 7:10]])


def _machines(f: _PstFile) -> np.ndarray:
    a = _get(f, "mac_con", 16)
    if a.shape[1] >= 22:  # p and q fractions of the bus generation (mac_indx: 0 0 means 1 1)
        frac = _fit(a[:, 21:], [1.0, 1.0])
        for i, (p, q) in enumerate(frac):
            if not ((p == 1 and q == 1) or (p == 0 and q == 0)):
                raise CaseError(f"{f.where('mac_con', i + 1, 22, f.mats['mac_con'].lines[i])}: shares of "
                                f"the bus generation ({p:g}, {q:g}) other than 1 are not supported")
    return _fit(a, [0.0] * 21)


def _pss(f: _PstFile) -> np.ndarray:
    a = _get(f, "pss_con", 9)
    if a is None:
        return np.zeros((0, 10))
    out = _fit(a, [0.0] * 10)
    if a.shape[1] == 9:  # no Vmin column: PST's scalar code uses -Vmax
        out[:, 9] = -out[:, 8]
    return out


def _governors(f: _PstFile) -> np.ndarray:
    a = _get(f, "tg_con", 10)
    if a is None:
        return np.zeros((0, 10))
    for i in range(a.shape[0]):
        t = _model_type(f, "tg_con", a, i)
        if t != 1:
            what = "(hydro turbine, tg_hydro) is not supported" if t == 2 else "is unknown (PST has 1, 2)"
            raise CaseError(f"{f.where('tg_con', i + 1, 1, f.mats['tg_con'].lines[i])}: governor type {t} {what}")
    return a[:, :10]


def _check_unsupported(f: _PstFile) -> None:
    for name, what in UNSUPPORTED.items():
        m = f.mats.get(name)
        line = f.opaque.get(name) or (m.line if m is not None and m.rows else None)
        if line is not None:
            raise CaseError(f"{f.where(name, None, None, line)}: table {name} ({what}) is not supported; "
                            f"ignoring it would change the dynamics. Remove it or set it to []")


def read_pst_case(path: str | Path) -> Case:
    """Read a PST data file into a :class:`~plant.case.Case` (not validated: ``load_case`` does).

    PST files carry no base or frequency: 100 MVA and 60 Hz, as s_simu's defaults.
    """
    p, f = _parse_path(path)
    for name in REQUIRED:
        if name not in f.mats:
            raise CaseError(f"{f.origin}: required table '{name}' is missing (PST needs bus, line and mac_con)")
        if not f.mats[name].rows:
            raise CaseError(f"{f.origin}: required table '{name}' is empty")
    _check_unsupported(f)
    static, dc = _exciters(f)
    load = _get(f, "load_con", 5)
    tcsc = _get(f, "tcsc_con", 7)
    tables = {
        "bus": _bus(f),
        "line": _lines(f),
        "machine": _machines(f),
        "exciter_static": static,
        "exciter_dc": dc,
        "pss": _pss(f),
        "load": np.zeros((0, 5)) if load is None else load[:, :5],
        "governor": _governors(f),
        "tcsc": np.zeros((0, 7)) if tcsc is None else tcsc[:, :7],
    }
    head = next((ln.strip().lstrip("%").strip() for ln in f.text.splitlines() if ln.strip().startswith("%")), "")
    from .case import SCHEMAS

    for t, cols in SCHEMAS.items():
        tables.setdefault(t, np.zeros((0, len(cols))))
    return Case(name=p.stem, tables=tables, base_mva=100.0, freq_hz=60.0, options={"pst_compat": True},
                source=f"PST data file {path}", doc=head, origin=f.origin)


# ---------------------------------------------------------------------------------------------- sw_con


def _event(f: _PstFile, d: dict, row: int) -> Event:
    try:
        return make_event(d, f.where("sw_con", row))
    except ScenarioError as exc:
        raise CaseError(str(exc)) from None


def _int_entry(f: _PstFile, sw: np.ndarray, r: int, c: int) -> int:
    v = sw[r - 1, c - 1]
    if not math.isfinite(v) or v != round(v):
        raise CaseError(f"{f.where('sw_con', r, c, f.mats['sw_con'].lines[r - 1])}: {v:g} must be an integer")
    return int(v)


def read_pst_scenario(path: str | Path) -> Scenario | None:
    """The scenario of the file's ``sw_con`` (None without one), as PST's s_simu/y_switch run it.

    Rows: 1 start (t = 0) and its step, 2 the disturbance (t, near bus col 2, far bus col 3, type
    col 6), 3 near-end clearing, 4 far-end clearing, then step changes; the last row is the end
    time. Column 7 is the step from that row's time on (0 -> 0.01 s). Disturbance types:
    0 fault, near end opened at row 3, line tripped at row 4; 7 fault cleared at row 3 (no line
    lost); 4 line tripped at row 2; 5 bus load removed at row 2; 6 nothing. Unbalanced faults
    (1-3) are not supported. Only the first circuit of a parallel line is switched, as in PST.
    """
    p, f = _parse_path(path)
    sw = _get(f, "sw_con", 7)
    if sw is None:
        return None
    n = sw.shape[0]
    if n < 4:
        raise CaseError(f"{f.origin}: table 'sw_con' has {n} rows; PST needs at least 4 (start, disturbance, "
                        f"near-end and far-end clearing; the last row is the end time)")
    t = sw[:, 0]
    if t[0] != 0:
        raise CaseError(f"{f.where('sw_con', 1, 1)}: start time {t[0]:g} s: only 0 is supported")
    for i in range(n):
        if not math.isfinite(t[i]) or t[i] < 0 or (i and t[i] < t[i - 1]):
            raise CaseError(f"{f.where('sw_con', i + 1, 1, f.mats['sw_con'].lines[i])}: time {t[i]:g} s must "
                            f"be >= 0 and not below the previous row's")
    if not 0 < t[-1] < 1e6:
        raise CaseError(f"{f.where('sw_con', n, 1)}: end time {t[-1]:g} s must be > 0")
    try:
        steps = validate_step_schedule([[float(r[0]), float(r[6])] for r in sw[:-1]], f.where("sw_con"))
    except ScenarioError as exc:
        raise CaseError(str(exc)) from None
    events, what = _sw_events(f, sw)
    return Scenario(name=f"{p.stem}-sw_con", events=events, duration=float(t[-1]), pst_steps=steps,
                    description=f"sw_con of {f.origin}: {what}")


def _sw_events(f: _PstFile, sw: np.ndarray) -> tuple[list[Event], str]:
    """Events of sw_con row 2 and a description."""
    kind = _int_entry(f, sw, 2, 6)
    near, far = _int_entry(f, sw, 2, 2), _int_entry(f, sw, 2, 3)
    t2, t3, t4 = (float(sw[k, 0]) for k in (1, 2, 3))
    where = f.where("sw_con", 2, 6, f.mats["sw_con"].lines[1])
    if kind not in FAULT_TYPES:
        raise CaseError(f"{where}: unknown fault type {kind} (PST has 0-7)")
    if kind in (1, 2, 3):
        raise CaseError(f"{where}: fault type {kind} ({FAULT_TYPES[kind]}) is not supported: unbalanced "
                        f"faults are not modelled (use 0 or 7 for a three-phase fault)")
    bus = _get(f, "bus", 10)
    if bus is None or near not in set(bus[:, 0].astype(int).tolist()):
        raise CaseError(f"{f.where('sw_con', 2, 2)}: bus {near} is not in table 'bus'")
    line: dict = {}
    if kind in (0, 4):
        ln = _get(f, "line", 5)
        n_circ = 0 if ln is None else sum({int(a), int(b)} == {near, far} for a, b in ln[:, :2])
        if n_circ == 0:
            raise CaseError(f"{f.where('sw_con', 2, 3)}: no line {near}-{far} in table 'line'")
        line = {"line": [near, far], **({"circuit": 1} if n_circ > 1 else {})}
    name = FAULT_TYPES[kind]
    if kind == 0:
        return [_event(f, {"t": t2, "kind": "fault", "bus": near}, 2),
                _event(f, {"t": t3, "kind": "open_line_end", "bus": near, **line}, 3),
                _event(f, {"t": t4, "kind": "trip_line", **line}, 4)], \
            f"{name} at bus {near} on line {near}-{far} at {t2:g} s, bus {near} end opened at {t3:g} s, " \
            f"bus {far} end at {t4:g} s"
    if kind == 7:
        return [_event(f, {"t": t2, "kind": "fault", "bus": near}, 2),
                _event(f, {"t": t3, "kind": "clear_fault", "bus": near}, 3)], \
            f"{name} at bus {near} from {t2:g} s to {t3:g} s"
    if kind == 4:
        return [_event(f, {"t": t2, "kind": "trip_line", **line}, 2)], f"line {near}-{far} tripped at {t2:g} s"
    if kind == 5:
        return [_load_loss(f, bus, near, t2)], f"load of bus {near} lost at {t2:g} s"
    return [], "no disturbance"


def _load_loss(f: _PstFile, bus: np.ndarray, b: int, t: float) -> Event:
    """PST type 5 zeroes the bus load in the network matrices only: the constant-power and
    constant-current parts (load_con) stay. Exact here only for a constant-impedance bus load."""
    load = _get(f, "load_con", 5)
    if load is not None:
        for i, r in enumerate(load):
            if int(r[0]) == b and np.any(r[1:5] != 0):
                raise CaseError(f"{f.where('sw_con', 2, 6)}: loss of load (type 5) at bus {b}, which has "
                                f"constant-power/current parts (load_con row {i + 1}): PST removes only the "
                                f"constant-impedance part, which a load_step cannot express; not supported")
    row = bus[bus[:, 0].astype(int) == b][0]
    return _event(f, {"t": t, "kind": "load_step", "bus": b, "dP": -float(row[5]), "dQ": -float(row[6])}, 2)
