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
NEEDED = ("bus", "line", "mac_con", "exc_con", "pss_con", "load_con", "tg_con", "tcsc_con", "sw_con", "svc_con",
          "lmod_con", "ind_con", "mld_con", "igen_con")
REQUIRED = ("bus", "line", "mac_con")
# PST tables that change the dynamics but have no model here: non-empty -> CaseError
UNSUPPORTED = {
    "svc_dc": "SVC damping controllers",
    "tcsc_dc": "TCSC damping controllers",
    "rlmod_con": "reactive load modulation",
    "dpw_con": "delta-P/omega filters",
    "dcsp_con": "HVDC converters",
    "dcl_con": "HVDC lines",
    "dcc_con": "HVDC controls",
    "dcr_dc": "HVDC rectifier damping controllers",
    "dci_dc": "HVDC inverter damping controllers",
}
TRACKED = frozenset(NEEDED) | frozenset(UNSUPPORTED) | {"lmon_con"}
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
        elif c == "'" and toks and not space and _ends_operand(toks[-1]):
            add("op", i + 1)                       # a transpose
        elif c in "\"'":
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
    """MATLAB expressions with matrix values (every matrix entry and assigned value is read by it):
    numbers and constants,
    the tables assigned so far (``bus``, ``bus(:, 4:7)``, ``line(:, 1)``, with ``end``), ranges
    ``a:b`` / ``a:s:b``, literals ``[ ... ]``, transposes, ``length size numel zeros ones``, and the
    arithmetic ``+ - .* ./ .^`` elementwise (sizes equal or one a scalar), ``*`` (scalar or matrix
    product), ``/`` and ``^`` by a scalar. Values are 2-D float arrays."""

    FUNCS = ("length", "size", "numel", "zeros", "ones")

    def __init__(self, f: "_PstFile", toks: list[Tok], end: int | None = None):
        self.f, self.toks, self.i = f, toks, 0
        self.end = [] if end is None else [end]   # what ``end`` means in the innermost subscript

    def value(self) -> np.ndarray:
        if not self.toks:
            raise _Bad("empty expression")
        v = self.range()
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

    @staticmethod
    def scalar(v: np.ndarray, what: str = "value") -> float:
        if v.size != 1:
            raise _Bad(f"{what} must be a scalar, got {v.shape[0]}x{v.shape[1]}")
        return float(v.reshape(-1)[0])

    def range(self) -> np.ndarray:
        parts = [self.sum()]
        while self.peek(":"):
            parts.append(self.sum())
        if len(parts) == 1:
            return parts[0]
        if len(parts) > 3:
            raise _Bad("a range has at most three parts")
        s = [self.scalar(p, "a range bound") for p in parts]
        lo, step, hi = (s[0], 1.0, s[1]) if len(s) == 2 else s
        if step == 0 or not all(map(math.isfinite, s)):
            raise _Bad("invalid range")
        n = math.floor((hi - lo) / step + 1e-10) + 1
        if n > 1e6:
            raise _Bad("range too long")
        return (lo + step * np.arange(max(n, 0), dtype=float))[None, :]

    @staticmethod
    def binop(op: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        sa, sb = a.size == 1, b.size == 1
        if op in ("*", "/", "\\", "^") and not (sa or sb) or op in ("/", "^") and not sb or op == "\\" and not sa:
            if op == "*":
                if a.shape[1] != b.shape[0]:
                    raise _Bad(f"inner dimensions of a {a.shape[0]}x{a.shape[1]} by {b.shape[0]}x{b.shape[1]} product")
                return a @ b
            raise _Bad(f"matrix '{op}' is not supported (only by a scalar)")
        if not (sa or sb) and a.shape != b.shape:
            raise _Bad(f"sizes {a.shape[0]}x{a.shape[1]} and {b.shape[0]}x{b.shape[1]} do not agree")
        if op in ("+",):
            return a + b
        if op == "-":
            return a - b
        if op in ("*", ".*"):
            return a * b
        if op in ("/", "./", "\\", ".\\"):
            num, den = (b, a) if op in ("\\", ".\\") else (a, b)
            if np.any(den == 0):
                raise _Bad("division by zero")
            return num / den
        with np.errstate(all="ignore"):
            r = np.power(a, b)
        if not np.all(np.isfinite(r)) and np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            raise _Bad("invalid power")
        return r

    def sum(self) -> np.ndarray:
        v = self.prod()
        while op := self.peek("+", "-"):
            v = self.binop(op, v, self.prod())
        return v

    def prod(self) -> np.ndarray:
        v = self.unary()
        while op := self.peek("*", ".*", "/", "./", "\\", ".\\"):
            v = self.binop(op, v, self.unary())
        return v

    def unary(self) -> np.ndarray:
        if op := self.peek("+", "-"):
            v = self.unary()
            return -v if op == "-" else v
        return self.power()

    def power(self) -> np.ndarray:
        v = self.postfix()
        while op := self.peek("^", ".^"):
            sign = 1.0
            while o := self.peek("+", "-"):
                sign = -sign if o == "-" else sign
            v = self.binop(op, v, sign * self.postfix())
        return v

    def postfix(self) -> np.ndarray:
        v = self.atom()
        while self.i < len(self.toks) and self.toks[self.i].is_op("'", ".'") and not self.toks[self.i].space:
            self.i += 1
            v = v.T
        return v

    def atom(self) -> np.ndarray:
        if self.i >= len(self.toks):
            raise _Bad("incomplete expression")
        t = self.toks[self.i]
        self.i += 1
        if t.kind == "num":
            return np.array([[float(t.text)]])
        if t.is_op("("):
            v = self.range()
            if not self.peek(")"):
                raise _Bad("unbalanced parenthesis")
            return v
        if t.is_op("["):
            close = _matching(self.toks, self.i - 1)
            if close is None:
                raise _Bad("unbalanced bracket")
            body, self.i = self.toks[self.i:close], close + 1
            m = _parse_matrix(self.f, "<expression>", body, t.line)
            return m.array() if m.rows else np.zeros((0, 0))
        if t.kind != "id":
            raise _Bad(f"unexpected '{t.text}'")
        name = t.text
        call = self.i < len(self.toks) and self.toks[self.i].is_op("(")
        if name == "end" and self.end:
            return np.array([[float(self.end[-1])]])
        if name in CONSTANTS and not call:
            return np.array([[CONSTANTS[name]]])
        if name in self.FUNCS and call:
            args, close = _args(self.toks, self.i)
            self.i = close + 1
            return self.func(name, [_Expr(self.f, a).value() for a in args])
        m = self.f.mats.get(name)
        if m is None:
            raise _Bad(f"unknown name '{name}'; only numbers, constant expressions and tables assigned "
                       f"before are read")
        a = m.array() if m.rows else np.zeros((0, 0))
        if not call:
            return a
        args, close = _args(self.toks, self.i)
        self.i = close + 1
        return self.subscript(a, args)

    def func(self, name: str, args: list[np.ndarray]) -> np.ndarray:
        if name == "length" and len(args) == 1:
            return np.array([[float(max(args[0].shape) if args[0].size else 0)]])
        if name == "numel" and len(args) == 1:
            return np.array([[float(args[0].size)]])
        if name == "size" and len(args) == 1:
            return np.array([[float(args[0].shape[0]), float(args[0].shape[1])]])
        if name == "size" and len(args) == 2:
            k = self.scalar(args[1], "size's dimension")
            return np.array([[float(args[0].shape[int(k) - 1]) if k in (1, 2) else 1.0]])
        if name in ("zeros", "ones") and len(args) in (1, 2):
            dims = [int(self.scalar(a, f"{name}'s size")) for a in args]
            dims = dims * 2 if len(dims) == 1 else dims
            if min(dims) < 0 or max(dims) > 1e5:
                raise _Bad(f"{name}: size out of range")
            return (np.zeros if name == "zeros" else np.ones)(dims)
        raise _Bad(f"{name} with {len(args)} arguments is not supported")

    def subscript(self, a: np.ndarray, args: list[list[Tok]]) -> np.ndarray:
        if len(args) == 2:
            r = _index(self.f, args[0], a.shape[0], a.shape[0], 0)
            c = _index(self.f, args[1], a.shape[1], a.shape[1], 0)
            if (r.size and r.max() >= a.shape[0]) or (c.size and c.max() >= a.shape[1]):
                raise _Bad(f"index beyond the {a.shape[0]}x{a.shape[1]} table")
            return a[np.ix_(r, c)]
        if len(args) == 1:
            v = a.reshape(-1, order="F")
            k = _index(self.f, args[0], v.size, v.size, 0)
            if k.size and k.max() >= v.size:
                raise _Bad(f"index beyond the {v.size} elements")
            col = (len(args[0]) == 1 and args[0][0].is_op(":")) or (a.shape[1] == 1 and a.shape[0] > 1)
            return v[k][:, None] if col else v[k][None, :]
        raise _Bad(f"{len(args)} indices (only 1 or 2 are supported)")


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
        try:     # a number, or a range or an expression over tables: a row vector is spliced in
            if not ent:
                raise _Bad("empty entry")
            v = _Expr(f, ent).value()
            if v.shape[0] != 1:
                raise _Bad(f"a {v.shape[0]}x{v.shape[1]} value, not a number or a row")
        except _Bad as exc:
            shown = f" '{f.src(ent)}'" if ent else ""
            raise CaseError(f"{f.where(name, r, c, ln)}: non-numeric entry{shown} ({exc})") from None
        values.extend(v[0].tolist())
    if m.rows and len(values) != len(m.rows[0]):
        raise CaseError(f"{f.where(name, r, None, ln)}: has {len(values)} entries but row 1 has "
                        f"{len(m.rows[0])} (every row needs the same number of columns)")
    m.rows.append(values)
    m.lines.append(ln)


def _scalar(f: _PstFile, name: str, toks: list[Tok], what: str, line: int) -> float:
    try:
        return _Expr.scalar(_Expr(f, toks).value())
    except _Bad as exc:
        raise CaseError(f"{f.where(name, None, None, line)}: {what} '{f.src(toks)}' is not a number "
                        f"({exc})") from None


def _args(toks: list[Tok], open_: int) -> tuple[list[list[Tok]], int]:
    """Comma-separated arguments between the parenthesis at ``open_`` and its match; and the match."""
    close = _matching(toks, open_)
    if close is None:
        raise _Bad("unbalanced parenthesis")
    args: list[list[Tok]] = [[]]
    depth = 0
    for t in toks[open_ + 1:close]:
        if depth == 0 and t.is_op(","):
            args.append([])
            continue
        depth += t.is_op("(", "[", "{") - t.is_op(")", "]", "}")
        args[-1].append(t)
    if args == [[]]:
        args = []
    return args, close


def _assign_indexed(f: _PstFile, name: str, toks: list[Tok], close: int) -> None:
    """``name(i, j) = expr`` (element, row, column, range or ``end`` indices; the matrix grows with
    zeros as in MATLAB) and ``name(k) = expr`` (linear index of a vector)."""
    line = toks[0].line
    m = f.mats.get(name)
    a = m.array() if m is not None else np.zeros((0, 0))
    try:
        args, _ = _args(toks, 1)
        rhs = _Expr(f, toks[close + 2:]).value()
        a = _assign(f, a, args, rhs)
    except _Bad as exc:
        raise CaseError(f"{f.where(name, None, None, line)}: statement '{f.src(toks)}' cannot be read "
                        f"({exc})") from None
    lines = (m.lines if m is not None else [])[:a.shape[0]]
    f.mats[name] = _Matrix([list(r) for r in a.tolist()], lines + [line] * (a.shape[0] - len(lines)),
                           m.line if m is not None else line)
    f.opaque.pop(name, None)


def _assign(f: _PstFile, a: np.ndarray, args: list[list[Tok]], rhs: np.ndarray) -> np.ndarray:
    """``a`` with ``a(args) = rhs`` applied (MATLAB semantics for the forms the PST files use)."""
    if len(args) not in (1, 2):
        raise _Bad(f"{len(args)} indices (only 1 or 2 are supported)")
    if len(args) == 1:   # linear index: vectors (and the growth of an empty matrix as a row)
        if a.size and min(a.shape) > 1:
            raise _Bad("a linear index into a matrix is not supported")
        col = a.ndim == 2 and a.shape[1] == 1 and a.shape[0] > 1
        v = a.reshape(-1)
        k = _index(f, args[0], v.size, v.size, rhs.size)
        need = int(k.max()) + 1 if k.size else v.size
        if need > v.size:
            v = np.concatenate([v, np.zeros(need - v.size)])
        v[k] = _fit_rhs(rhs, (k.size,))
        return v[:, None] if col else v[None, :]
    nr, nc = a.shape
    r = _index(f, args[0], nr, nr, rhs.shape[0] if rhs.size > 1 else 1)
    c = _index(f, args[1], nc, nc, rhs.shape[1] if rhs.size > 1 else 1)
    need_r = max(nr, int(r.max()) + 1 if r.size else 0)
    need_c = max(nc, int(c.max()) + 1 if c.size else 0)
    if (need_r, need_c) != (nr, nc):
        b = np.zeros((need_r, need_c))
        b[:nr, :nc] = a
        a = b
    else:
        a = a.copy()
    a[np.ix_(r, c)] = _fit_rhs(rhs, (r.size, c.size))
    return a


def _fit_rhs(rhs: np.ndarray, shape: tuple) -> np.ndarray:
    if rhs.size == 1:
        return np.full(shape, float(rhs.reshape(-1)[0]))
    if rhs.size != int(np.prod(shape)):
        raise _Bad(f"{rhs.shape[0]}x{rhs.shape[1]} values for a {'x'.join(map(str, shape))} block")
    if len(shape) == 2 and rhs.shape != shape and min(rhs.shape) > 1:
        raise _Bad(f"{rhs.shape[0]}x{rhs.shape[1]} values for a {shape[0]}x{shape[1]} block")
    return rhs.reshape(shape, order="F") if rhs.shape != shape else rhs


def _index(f: _PstFile, arg: list[Tok], size: int, end: int, fill: int) -> np.ndarray:
    """0-based indices of one subscript (``:`` = all, or ``fill`` new ones of an empty dimension)."""
    if len(arg) == 1 and arg[0].is_op(":"):
        return np.arange(size if size else fill)
    v = _Expr(f, arg, end=end).value().reshape(-1)
    if v.size and (np.any(v != np.round(v)) or np.any(v < 1) or np.any(v > 1e6)):
        bad = v[(v != np.round(v)) | (v < 1) | (v > 1e6)][0]
        raise _Bad(f"index {bad:g} must be a positive integer")
    return v.astype(int) - 1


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
        _assign_indexed(f, name, toks, eq - 1)
        return
    if rhs and rhs[0].is_op("[") and _matching(rhs, 0) == len(rhs) - 1:
        f.mats[name] = _parse_matrix(f, name, rhs[1:-1], line)
        f.opaque.pop(name, None)
    elif name in UNSUPPORTED:
        if not (rhs and rhs[0].is_op("{") and _matching(rhs, 0) == 1):  # not an empty cell {}
            f.opaque[name] = line
        f.mats.pop(name, None)
    else:   # an expression over numbers and the tables assigned so far
        try:
            a = _Expr(f, rhs).value()
        except _Bad as exc:
            raise CaseError(f"{f.where(name, None, None, line)}: '{f.src(rhs)}' cannot be read: {exc} "
                            f"(a matrix literal [ ... ] or an expression over numbers and tables "
                            f"assigned before)") from None
        f.mats[name] = _Matrix([list(r) for r in a.tolist()], [line] * a.shape[0], line)
        f.opaque.pop(name, None)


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


def _exciters(f: _PstFile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """exc_con split by col 1: type 0 -> exciter_static, types 1/2 -> exciter_dc, 3 -> exciter_st3."""
    a = _get(f, "exc_con", 9)
    static, dc, st3 = np.zeros((0, 8)), np.zeros((0, 17)), np.zeros((0, 20))
    if a is None:
        return static, dc, st3
    types = np.array([_model_type(f, "exc_con", a, i) for i in range(a.shape[0])])
    for i, t in enumerate(types):
        if t not in (0, 1, 2, 3):
            what = f"({EXC_TYPES[t]}) is not supported" if t in EXC_TYPES else "is unknown (PST has 0-4)"
            raise CaseError(f"{f.where('exc_con', i + 1, 1, f.mats['exc_con'].lines[i])}: exciter type {t} {what}")
    for kinds, need, what in (((1, 2), 17, "DC exciters (type 1/2)"), ((3,), 20, "ST3 exciters (type 3)")):
        if np.isin(types, kinds).any() and a.shape[1] < need:
            raise CaseError(f"{f.origin}: table 'exc_con' has {a.shape[1]} columns; PST needs at least {need} "
                            f"for {what}")
    static = a[types == 0][:, 1:9]
    if np.isin(types, (1, 2)).any():
        dc = a[np.isin(types, (1, 2))][:, :17]
    if (types == 3).any():
        st3 = a[types == 3][:, :20]
    return static, dc, st3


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
    """mac_con columns 1-21 and the shares of the bus generation, columns 22-23 (0 0: the whole)."""
    return _fit(_get(f, "mac_con", 16), [0.0] * 23)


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


def _table(f: _PstFile, name: str, min_cols: int, cols: int) -> np.ndarray:
    """A device table with at least ``min_cols`` PST columns, cut or filled with zeros to ``cols``."""
    a = _get(f, name, min_cols)
    return np.zeros((0, cols)) if a is None else _fit(a, [0.0] * cols)


def _motors(f: _PstFile) -> dict[str, np.ndarray]:
    """ind_con and mld_con; the motor forms PST has beyond the single-cage running motor are refused."""
    m = _table(f, "ind_con", 9, 15)
    ld = _table(f, "mld_con", 6, 6)
    for i, r in enumerate(m):
        where = f.where("ind_con", i + 1, None, f.mats["ind_con"].lines[i])
        for col, what in ((10, "double-cage rotor"), (12, "deep-bar rotor"), (13, "leakage saturation")):
            if r[col - 1] != 0:
                raise CaseError(f"{where}: motor {int(r[0])} has a {what} (column {col}), which is not supported")
        if int(r[0]) not in set(ld[:, 0].astype(int).tolist()):
            raise CaseError(f"{where}: motor {int(r[0])} has no load in mld_con (PST needs one per motor)")
    # induction generators (PST mac_igen): the motor's circuit with a negative share of a negative bus
    # load and a constant mechanical torque; numbered after the motors
    g = _table(f, "igen_con", 9, 15)
    if g.shape[0]:
        first = int(m[:, 0].max()) + 1 if m.shape[0] else 1
        for i, r in enumerate(g):
            if r[14] == 0:
                raise CaseError(f"{f.where('igen_con', i + 1, 15)}: induction generator {int(r[0])} supplies no "
                                f"power (column 15 is 0); not supported")
        g = g.copy()
        g[:, 0] = first + np.arange(g.shape[0])
        g[:, 9:14] = 0.0
        m = np.vstack([m, g])
        ld = np.vstack([ld, np.column_stack([g[:, 0], g[:, 1], np.zeros(len(g)), np.zeros(len(g)),
                                             np.ones(len(g)), np.zeros(len(g))])])
    return {"motor": m, "motor_load": ld}


def _monitored(f: _PstFile, line: np.ndarray) -> list[str] | None:
    """PST's lmon_con (line rows, 1-based) as 'from-to' names, measured at the from bus as PST does."""
    m = f.mats.get("lmon_con")
    if m is None or not m.rows:
        return None
    rows = m.array().reshape(-1)
    out = []
    for r in rows:
        if r != round(r) or not 1 <= r <= line.shape[0]:
            raise CaseError(f"{f.where('lmon_con', None, None, m.line)}: line row {r:g} is not in table 'line' "
                            f"(1..{line.shape[0]})")
        name = f"{int(line[int(r) - 1, 0])}-{int(line[int(r) - 1, 1])}"
        if name not in out:
            out.append(name)
    return out


def _check_unsupported(f: _PstFile) -> None:
    for name, what in UNSUPPORTED.items():
        m = f.mats.get(name)
        line = f.opaque.get(name) or (m.line if m is not None and m.rows else None)
        if line is not None:
            raise CaseError(f"{f.where(name, None, None, line)}: table {name} ({what}) is not supported; "
                            f"ignoring it would change the dynamics. Remove it or set it to []")


def read_pst_case(path: str | Path, machines: bool = True) -> Case:
    """Read a PST data file into a :class:`~plant.case.Case` (not validated: ``load_case`` does).

    PST files carry no base or frequency: 100 MVA and 60 Hz, as s_simu's defaults. A file without
    mac_con is a load-flow case (PST's loadflow and vsdemo take it, its s_simu refuses it): read only
    with ``machines=False``.
    """
    p, f = _parse_path(path)
    for name in REQUIRED:
        if name == "mac_con" and (name not in f.mats or not f.mats[name].rows):
            if not machines:
                continue
            what = "is missing" if name not in f.mats else "is empty"
            raise CaseError(f"{f.origin}: required table 'mac_con' {what}: without machines a file is a load-flow "
                            f"case, which PST's s_simu refuses too ('the selected file is not a valid data file'); "
                            f"its load flow: gridmpc powerflow")
        if name not in f.mats:
            raise CaseError(f"{f.origin}: required table '{name}' is missing (PST needs bus, line and mac_con)")
        if not f.mats[name].rows:
            raise CaseError(f"{f.origin}: required table '{name}' is empty")
    _check_unsupported(f)
    static, dc, st3 = _exciters(f)
    load = _get(f, "load_con", 5)
    tcsc = _get(f, "tcsc_con", 7)
    tables = {
        "bus": _bus(f),
        "line": _lines(f),
        "machine": _machines(f) if "mac_con" in f.mats and f.mats["mac_con"].rows else np.zeros((0, 0)),
        "exciter_static": static,
        "exciter_dc": dc,
        "exciter_st3": st3,
        "pss": _pss(f),
        "load": np.zeros((0, 5)) if load is None else load[:, :5],
        "governor": _governors(f),
        "tcsc": np.zeros((0, 7)) if tcsc is None else tcsc[:, :7],
        "svc": _table(f, "svc_con", 7, 9),
        "lmod": _table(f, "lmod_con", 7, 7),
        **_motors(f),
    }
    head = next((ln.strip().lstrip("%").strip() for ln in f.text.splitlines() if ln.strip().startswith("%")), "")
    from .case import SCHEMAS

    for t, cols in SCHEMAS.items():
        tables.setdefault(t, np.zeros((0, len(cols))))
    options = {"pst_compat": True}
    mon = _monitored(f, tables["line"])
    if mon is not None:
        options["monitor"] = mon
    return Case(name=p.stem, tables=tables, base_mva=100.0, freq_hz=60.0, options=options,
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
    (1 line to ground, 2 line-line to ground, 3 line to line) are applied as PST applies them, a
    shunt 1/x_f at the near bus (:func:`unbalanced_fault_x`), cleared like type 0. Only the first circuit of a parallel line is switched, as in PST.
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
    fault: dict = {}
    if kind in (1, 2, 3):   # PST y_switch: a positive-sequence shunt 1/x_f at the fault bus
        z0, z2 = float(sw[1, 3]), float(sw[1, 4])
        xf = unbalanced_fault_x(kind, z0, z2)
        if not (math.isfinite(xf) and xf > 0):
            raise CaseError(f"{f.where('sw_con', 2, 4, f.mats['sw_con'].lines[1])}: fault type {kind} "
                            f"({FAULT_TYPES[kind]}) needs sequence impedances in columns 4-5 giving x_f > 0, "
                            f"got {z0:g}, {z2:g}")
        fault = {"x": xf}
    bus = _get(f, "bus", 10)
    if bus is None or near not in set(bus[:, 0].astype(int).tolist()):
        raise CaseError(f"{f.where('sw_con', 2, 2)}: bus {near} is not in table 'bus'")
    line: dict = {}
    if kind in (0, 1, 2, 3, 4):
        ln = _get(f, "line", 5)
        n_circ = 0 if ln is None else sum({int(a), int(b)} == {near, far} for a, b in ln[:, :2])
        if n_circ == 0:
            raise CaseError(f"{f.where('sw_con', 2, 3)}: no line {near}-{far} in table 'line' (PST's y_switch "
                            f"stops too: 'faulted line not specified correctly')")
        line = {"line": [near, far], **({"circuit": 1} if n_circ > 1 else {})}
    name = FAULT_TYPES[kind] + (f" (x_f = {fault['x']:.6g} pu)" if fault else "")
    if kind in (0, 1, 2, 3):
        return [_event(f, {"t": t2, "kind": "fault", "bus": near, **fault}, 2),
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


def unbalanced_fault_x(kind: int, z0: float, z2: float) -> float:
    """Reactance x_f [pu] of the shunt PST's y_switch puts at the fault bus for an unbalanced fault
    of sw_con type ``kind`` with the sw_con columns 4 (z0) and 5 (z2): type 1 (line to ground)
    z0 z2/(z0 + z2), type 2 (line-line to ground) z0 + z2, type 3 (line to line) z0 (column 4, as
    PST reads it); at least 1e-7 pu (PST's bolted fault)."""
    if kind == 1:
        xf = z0 * z2 / (z0 + z2) if z0 + z2 != 0 else math.nan
    elif kind == 2:
        xf = z0 + z2
    elif kind == 3:
        xf = z0
    else:
        raise ValueError(f"fault type {kind} is not unbalanced")
    return max(xf, 1e-7) if math.isfinite(xf) and xf > 0 else xf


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
