"""Typed bus messages: frozen dataclasses validated on construction, with msgpack encoding.

Every message has the header ``sender`` (process id), ``seq`` (per-sender sequence number, >= 0),
``t_meas`` (simulation time the message refers to [s]) and ``t_send`` (time it was sent [s]: sim
time under the lockstep clock, wall time under real time). Each class has a wire ``TYPE`` tag and
a ``SCHEMA`` version. Construction validates every field and raises
:class:`~bus_schemas.errors.SchemaError`; so does :func:`bus_schemas.decode`.

Units: per unit on 100 MVA for powers, pu for voltages and machine speed, rad for angles, Hz for
frequency, Hz/s for ROCOF, s for times. Powers are positive when flowing out of the measuring
bus into the line ("1-2" measured at bus 1 toward bus 2).

Construction is keyword-only. Lists are stored as tuples, int values of real fields as floats,
array-likes as 1-D contiguous '<f8' arrays (not copied when they already are). Messages compare
equal field by field (arrays by value) and are not hashable.
"""
from __future__ import annotations

import hashlib
import math
import re
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any, ClassVar, Self

import msgpack
import numpy as np

from . import _check as C
from .errors import SchemaError
from .wire import MAX_MESSAGE_BYTES, decode_array, packb

__all__ = [
    "Message", "PMUFrame", "PMUBatch", "MeasurementSet", "AreaState", "ControlCommand", "ClockTick",
    "FaultCommand", "Status", "FaultAck", "Delivery", "Trace", "Presence", "OperatorCommand", "MESSAGE_TYPES",
    "layout_hash", "OPERATOR_ACTIONS",
    "FLAG_INVALID", "FLAG_STALE", "FLAG_UNLOCKED", "FLAG_MASK",
    "CONTROL_MODES", "CLOCK_PHASES", "PROCESS_STATES", "TIME_TOL",
]

FLAG_INVALID = 1    # PMUFrame.flags: the values are not a valid measurement (placeholders)
FLAG_STALE = 2      # the values are a repeat of an older frame (frozen / held by the PDC)
FLAG_UNLOCKED = 4   # the PMU clock is not time-locked; t_meas may be off
FLAG_MASK = FLAG_INVALID | FLAG_STALE | FLAG_UNLOCKED   # other bits are rejected

CONTROL_MODES = ("mpc", "fallback", "predicting", "zero")
CLOCK_PHASES = ("tick", "stop")
OPERATOR_ACTIONS = ("rearm",)
PROCESS_STATES = ("starting", "running", "degraded", "fallback", "stopping", "stopped")
TIME_TOL = 1e-6     # tolerance of time comparisons between fields [s]
BUS_MAX = 2**31 - 1
LINE_RE = re.compile(r"([1-9][0-9]{0,8})-([1-9][0-9]{0,8})")
LINE_ROW_RE = re.compile(r"L[1-9][0-9]{0,5}")       # a row of the case's line table, 1-based
GEN_ID_RE = re.compile(r"G[1-9][0-9]{0,5}")         # a generator number
LAYOUT_RE = re.compile(r"[0-9a-f]{16}")


def _w(key: str, kind: str = "plain", **kw) -> Any:
    """A dataclass field with its wire key and wire kind ('plain', 'names' (a tuple of str, a list
    on the wire), 'array' or 'frames')."""
    return field(metadata={"key": key, "kind": kind}, **kw)


def _empty() -> np.ndarray:
    return np.zeros(0)


@cache
def _spec(cls: type) -> tuple[tuple[str, str, str], ...]:
    return tuple((f.name, f.metadata["key"], f.metadata["kind"]) for f in fields(cls))


@cache
def _wire_plan(cls: type) -> tuple[tuple[tuple[str, str], ...], tuple[tuple[str, str, str], ...]]:
    """(plain fields, other fields) of a class, as (name, key[, kind])."""
    spec = _spec(cls)
    return (tuple((n, k) for n, k, kind in spec if kind == "plain"),
            tuple((n, k, kind) for n, k, kind in spec if kind != "plain"))


@cache
def _wire_keys(cls: type) -> frozenset[str]:
    return frozenset({"T", "V"} | {key for _, key, _ in _spec(cls)})


# ---------------------------------------------------------------- fast-path checks
# Construction and decoding first try these checks, which accept only values that are valid *and*
# already in normal form (exact float / int / str / tuple types, 1-D contiguous '<f8' arrays), so
# that they need no conversion. Anything else, valid or not, goes through the field validators of
# ``_check`` (the reference), which normalise it or raise the precise SchemaError. A fast check
# never accepts what the reference rejects.
FAST_PATH = True     # False: every message goes through the field validators (tests compare both)
_INF = math.inf
_F8 = C.DTYPE
_CACHE_MAX = 4096
_IDS: set[str] = set()                       # strs known to be valid ids
_LINES: set[tuple[int, tuple[str, ...]]] = set()   # (bus, line_ids) known to be valid together


def _is_id(v) -> bool:
    if type(v) is not str:
        return False
    if v in _IDS:
        return True
    if not C.NAME_RE.fullmatch(v):
        return False
    if len(_IDS) < _CACHE_MAX:
        _IDS.add(v)
    return True


def _ids_ok(v) -> bool:
    """A tuple of unique valid ids."""
    if type(v) is not tuple or len(v) > C.MAX_ITEMS:
        return False
    for s in v:
        if not _is_id(s):
            return False
    return len(v) < 2 or len(set(v)) == len(v)


def _pattern_ids_ok(v: tuple, pattern: re.Pattern) -> bool:
    """AreaState.lines_out / gens_out valid: unique str ids matching ``pattern``."""
    if len(v) > C.MAX_ITEMS or not all(type(s) is str and pattern.fullmatch(s) is not None for s in v):
        return False
    return len(set(v)) == len(v)


def _lines_ok(bus: int, v) -> bool:
    """PMUFrame.line_ids valid for bus: unique '<bus>-<far>' ids, far != bus."""
    if type(v) is not tuple:
        return False
    if not v:
        return True
    for s in v:
        if type(s) is not str:
            return False
    key = (bus, v)
    if key in _LINES:
        return True
    if len(v) > C.MAX_ITEMS or len(set(v)) != len(v):
        return False
    for s in v:
        m = LINE_RE.fullmatch(s)
        if m is None or len(s) > C.MAX_NAME_LEN or int(m.group(1)) != bus or m.group(1) == m.group(2):
            return False
    if len(_LINES) < _CACHE_MAX:
        _LINES.add(key)
    return True


def _arr_ok(a, n: int | None = None, min_len: int = 0) -> bool:
    """A 1-D contiguous '<f8' ndarray, all finite, of n elements (or >= min_len)."""
    if type(a) is not np.ndarray or a.dtype is not _F8 or a.ndim != 1 or not a.flags.c_contiguous:
        return False
    m = a.shape[0]
    if (m != n) if n is not None else (m < min_len or m > C.MAX_ARRAY_LEN):
        return False
    if m <= 32:
        # a non-finite element makes the sum non-finite (an overflow only sends us to the slow path)
        return math.isfinite(sum(a.tolist()))
    return bool(np.isfinite(a).all())


def _real(v) -> bool:
    return type(v) is float and -_INF < v < _INF


def _nonneg(v) -> bool:
    return type(v) is float and 0.0 <= v < _INF


def _header_ok(m) -> bool:
    q = m.seq
    return (_is_id(m.sender) and type(q) is int and 0 <= q <= C.INT_MAX
            and _nonneg(m.t_meas) and _nonneg(m.t_send))


def _dec_array(v):
    """Fast inverse of encode_array for a well-formed map; None sends the caller to the slow path."""
    if type(v) is not dict or len(v) != 3:
        return None
    sh, b = v.get("sh"), v.get("b")
    if (v.get("dt") != "<f8" or type(sh) is not list or len(sh) != 1 or type(b) is not bytes):
        return None
    n = sh[0]
    if type(n) is not int or not 0 <= n <= C.MAX_ARRAY_LEN or len(b) != 8 * n:
        return None
    return np.frombuffer(b, dtype=_F8).copy()


# ---------------------------------------------------------------- frames as columns
# The frames of a PMUBatch or MeasurementSet (version 2 on) travel as one map of columns, not as one
# PMUFrame map each: per-frame lists of ids and ints, float64 arrays of the per-frame reals, the
# lines of all frames concatenated. The frames' area is the message's (a frame of another area
# cannot be expressed). Decoding checks the columns at once and builds the frames directly when
# every value is valid and in normal form (the same checks as PMUFrame's fast path); otherwise it
# builds every frame through PMUFrame's validators, which raise the precise error.
_COL_LISTS = ("snd", "seq", "id", "bus", "nl", "li", "gen", "fl")
_COL_FRAME_ARRAYS = ("tm", "ts", "vm", "va", "f", "rf")
_COL_KEYS = frozenset(_COL_LISTS + _COL_FRAME_ARRAYS + ("p", "q", "gp", "gq"))
_STRUCTS: dict[int, struct.Struct] = {}


def _f8_wire(values: list) -> dict:
    n = len(values)
    st = _STRUCTS.get(n)
    if st is None:
        st = struct.Struct(f"<{n}d")
        if len(_STRUCTS) < 256:
            _STRUCTS[n] = st
    return {"dt": "<f8", "sh": [n], "b": st.pack(*values)}


def _frames_to_columns(frames) -> dict:
    ds = [f.__dict__ for f in frames]
    nl, gen, lines, pb, qb, gp, gq = [], [], [], [], [], [], []
    for d in ds:
        li = d["line_ids"]
        nl.append(len(li))
        if li:
            lines.extend(li)
            pb.append(d["p"].tobytes())
            qb.append(d["q"].tobytes())
        g_p = d["gen_p"]
        if g_p is None:
            gen.append(False)
        else:
            gen.append(True)
            gp.append(g_p)
            gq.append(d["gen_q"])
    m = len(lines)
    return {"snd": [d["sender"] for d in ds], "seq": [d["seq"] for d in ds],
            "tm": _f8_wire([d["t_meas"] for d in ds]), "ts": _f8_wire([d["t_send"] for d in ds]),
            "id": [d["pmu_id"] for d in ds], "bus": [d["bus"] for d in ds],
            "vm": _f8_wire([d["vm"] for d in ds]), "va": _f8_wire([d["va"] for d in ds]),
            "f": _f8_wire([d["freq"] for d in ds]), "rf": _f8_wire([d["rocof"] for d in ds]),
            "nl": nl, "li": lines,
            "p": {"dt": "<f8", "sh": [m], "b": b"".join(pb)}, "q": {"dt": "<f8", "sh": [m], "b": b"".join(qb)},
            "gen": gen, "gp": _f8_wire(gp), "gq": _f8_wire(gq), "fl": [d["flags"] for d in ds]}


def _f8_list(v, n: int):
    """Python floats of a well-formed array map of n finite elements, else None."""
    if type(v) is not dict or len(v) != 3 or v.get("dt") != "<f8" or v.get("sh") != [n]:
        return None
    b = v.get("b")
    if type(b) is not bytes or len(b) != 8 * n:
        return None
    st = _STRUCTS.get(n)
    vals = st.unpack(b) if st is not None else np.frombuffer(b, dtype=_F8).tolist()
    return vals if math.isfinite(sum(vals)) else None


def _ints_in(v: list, lo: int, hi: int) -> bool:
    for x in v:
        if type(x) is not int or not lo <= x <= hi:
            return False
    return True


def _frames_from_columns(v, area):
    """The frames of the columns map v (fast path): a tuple of PMUFrame, or None if anything is
    not valid and in normal form (the caller then takes the checked path)."""
    if type(v) is not dict or v.keys() != _COL_KEYS or not _is_id(area):
        return None
    snd, seq, ids, bus, nl, li, gen, fl = [v[k] for k in _COL_LISTS]
    if type(ids) is not list:
        return None
    n = len(ids)
    if n > C.MAX_ITEMS:
        return None
    for x in (snd, seq, ids, bus, nl, li, gen, fl):
        if type(x) is not list or (len(x) != n and x is not li):
            return None
    cols = [_f8_list(v[k], n) for k in _COL_FRAME_ARRAYS]
    for c in cols:
        if c is None:
            return None
    tm, ts, vm, va, fq, rf = cols
    if n and (min(tm) < 0.0 or min(ts) < 0.0 or min(vm) < 0.0 or min(fq) <= 0.0):
        return None
    if not (_ints_in(seq, 0, C.INT_MAX) and _ints_in(bus, 1, BUS_MAX) and _ints_in(fl, 0, FLAG_MASK)
            and _ints_in(nl, 0, C.MAX_ITEMS)):
        return None
    m = sum(nl)
    if len(li) != m or m > C.MAX_ARRAY_LEN:
        return None
    ng = 0
    for g in gen:
        if g is True:
            ng += 1
        elif g is not False:
            return None
    gps, gqs = _f8_list(v["gp"], ng), _f8_list(v["gq"], ng)
    if gps is None or gqs is None:
        return None
    P, Q = _dec_array(v["p"]), _dec_array(v["q"])
    if P is None or Q is None or P.shape[0] != m or Q.shape[0] != m:
        return None
    if m and not (math.isfinite(sum(P.tolist())) and math.isfinite(sum(Q.tolist()))):
        return None
    for x in snd:
        if not _is_id(x):
            return None
    for x in ids:
        if not _is_id(x):
            return None
    out = []
    new = object.__new__
    o = g = 0
    for i in range(n):
        k = nl[i]
        if k:
            lt = tuple(li[o:o + k])
            if not _lines_ok(bus[i], lt):
                return None
            pp, qq = P[o:o + k], Q[o:o + k]
            o += k
        else:
            lt, pp, qq = (), np.zeros(0), np.zeros(0)
        if gen[i]:
            gs, ga = gps[g], gqs[g]
            g += 1
        else:
            gs = ga = None
        f = new(PMUFrame)
        f.__dict__.update(sender=snd[i], seq=seq[i], t_meas=tm[i], t_send=ts[i], pmu_id=ids[i], area=area,
                          bus=bus[i], vm=vm[i], va=va[i], freq=fq[i], rocof=rf[i], line_ids=lt, p=pp, q=qq,
                          gen_p=gs, gen_q=ga, flags=fl[i])
        out.append(f)
    return tuple(out)


def _frames_from_columns_checked(where: str, v, area: str) -> tuple:
    """The frames of the columns map v, with a precise SchemaError for every defect; each frame is
    built through PMUFrame's validators (the reference path)."""
    if not isinstance(v, dict):
        raise SchemaError(f"{where}: expected a map of frame columns, got {type(v).__name__}",
                          code="type", field=where)
    keys = set(v)
    if keys != _COL_KEYS:
        missing = sorted(_COL_KEYS - keys)
        extra = sorted(repr(k) for k in keys - _COL_KEYS)
        parts = ([f"missing columns {missing}"] if missing else []) + ([f"extra columns {extra}"] if extra else [])
        raise SchemaError(f"{where}: {'; '.join(parts)}", code="fields", field=where)
    for k in _COL_LISTS:
        if not isinstance(v[k], list):
            raise SchemaError(f"{where}.{k}: expected a list, got {type(v[k]).__name__}", code="type", field=where)
    n = len(v["id"])
    if n > C.MAX_ITEMS:
        raise SchemaError(f"{where}: {n} frames, more than {C.MAX_ITEMS}", code="size", field=where)
    arrays = {k: decode_array(f"{where}.{k}", v[k]).tolist() for k in _COL_FRAME_ARRAYS + ("p", "q", "gp", "gq")}
    for k in ("snd", "seq", "bus", "nl", "gen", "fl") + _COL_FRAME_ARRAYS:
        col = v[k] if k in _COL_LISTS else arrays[k]
        if len(col) != n:
            raise SchemaError(f"{where}.{k}: {len(col)} values for {n} frames", code="shape", field=where)
    nl = [C.integer(f"{where}.nl", k, 0, C.MAX_ITEMS) for k in v["nl"]]
    m = sum(nl)
    for k in ("li", "p", "q"):
        col = v[k] if k == "li" else arrays[k]
        if len(col) != m:
            raise SchemaError(f"{where}.{k}: {len(col)} values for {m} lines", code="shape", field=where)
    gen = [C.boolean(f"{where}.gen", g) for g in v["gen"]]
    ng = sum(gen)
    for k in ("gp", "gq"):
        if len(arrays[k]) != ng:
            raise SchemaError(f"{where}.{k}: {len(arrays[k])} values for {ng} generator frames",
                              code="shape", field=where)
    out = []
    o = g = 0
    for i in range(n):
        k = nl[i]
        gs = ga = None
        if gen[i]:
            gs, ga = arrays["gp"][g], arrays["gq"][g]
            g += 1
        out.append(PMUFrame(sender=v["snd"][i], seq=v["seq"][i], t_meas=arrays["tm"][i], t_send=arrays["ts"][i],
                            pmu_id=v["id"][i], area=area, bus=v["bus"][i], vm=arrays["vm"][i], va=arrays["va"][i],
                            freq=arrays["f"][i], rocof=arrays["rf"][i], line_ids=tuple(v["li"][o:o + k]),
                            p=np.array(arrays["p"][o:o + k], dtype=_F8), q=np.array(arrays["q"][o:o + k], dtype=_F8),
                            gen_p=gs, gen_q=ga, flags=v["fl"][i]))
        o += k
    return tuple(out)


@dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Base class: the common header. Not instantiable itself."""

    TYPE: ClassVar[str] = ""
    SCHEMA: ClassVar[int] = 0

    sender: str = _w("snd")     #: process id of the publisher ("plant", "A1", "wams", ...)
    seq: int = _w("seq")        #: per-sender sequence number, >= 0
    t_meas: float = _w("tm")    #: simulation time the content refers to [s], >= 0
    t_send: float = _w("ts")    #: send time [s], >= 0 (sim time in lockstep, wall time in real time)

    def __post_init__(self) -> None:
        if not type(self).TYPE:
            raise TypeError("Message is abstract; build one of its subclasses")
        if FAST_PATH and self._fast_ok():
            return
        self._norm("sender", C.name)
        self._norm("seq", C.integer, 0)
        self._norm("t_meas", C.real, 0.0)
        self._norm("t_send", C.real, 0.0)
        self._validate()

    # ------------------------------------------------------------ helpers for subclasses
    def _validate(self) -> None:  # pragma: no cover - overridden
        pass

    def _fast_ok(self) -> bool:
        """True if every field is valid and in normal form (see the fast-path checks above);
        False sends construction through the field validators."""
        return False

    def _where(self, name: str) -> str:
        return f"{type(self).__name__}.{name}"

    def _norm(self, name: str, check, *args, **kw) -> None:
        object.__setattr__(self, name, check(self._where(name), getattr(self, name), *args, **kw))

    def _fail(self, name: str, msg: str, code: str = "consistency") -> None:
        raise SchemaError(f"{self._where(name)}: {msg}", code=code, field=self._where(name))

    # ------------------------------------------------------------ comparison
    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
                        and a.shape == b.shape and np.array_equal(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------ wire
    def to_wire(self) -> dict[str, Any]:
        """The msgpack map of this message (short keys, type tag "T", version "V")."""
        out: dict[str, Any] = {"T": self.TYPE, "V": self.SCHEMA}
        d = self.__dict__
        for name, key, kind in _spec(type(self)):
            v = d[name]
            if kind == "array":     # always a 1-D contiguous '<f8' array once built
                v = {"dt": "<f8", "sh": [v.shape[0]], "b": v.tobytes()}
            elif kind == "frames":
                v = _frames_to_columns(v)
            out[key] = v
        return out

    def pack(self) -> bytes:
        """Encode to msgpack bytes; SchemaError (code 'size') if over MAX_MESSAGE_BYTES."""
        raw = packb(self.to_wire())
        if len(raw) > MAX_MESSAGE_BYTES:
            raise SchemaError(f"{type(self).__name__}: encoded size {len(raw)} bytes exceeds "
                              f"{MAX_MESSAGE_BYTES}", code="size")
        return raw

    @classmethod
    def from_wire(cls, obj: Any) -> Self:
        """Build and validate a message of this class from its decoded msgpack map."""
        if FAST_PATH and type(obj) is dict and obj.get("T") == cls.TYPE and obj.keys() == _wire_keys(cls):
            ver = obj["V"]
            if type(ver) is int and ver == cls.SCHEMA:
                plain, special = _wire_plan(cls)
                kw = {name: obj[key] for name, key in plain}
                for name, key, kind in special:
                    v = obj[key]
                    if kind == "array":
                        v = _dec_array(v)
                        if v is None:
                            break
                    elif kind == "frames":
                        v = _frames_from_columns(v, obj.get("ar"))
                        if v is None:
                            break
                    elif type(v) is list:      # names
                        v = tuple(v)
                    kw[name] = v
                else:
                    # every field is present: fill the instance directly, then validate it
                    msg = object.__new__(cls)
                    msg.__dict__.update(kw)
                    msg.__post_init__()
                    return msg
        return cls._from_wire_checked(obj)

    @classmethod
    def _from_wire_checked(cls, obj: Any) -> Self:
        """from_wire with a precise SchemaError for every defect (the reference path)."""
        cname = cls.__name__
        if not isinstance(obj, dict):
            raise SchemaError(f"{cname}: a message must be a msgpack map, got {type(obj).__name__}",
                              code="format")
        if "T" not in obj:
            raise SchemaError(f"{cname}: missing type tag 'T'", code="tag")
        tag = obj["T"]
        if not isinstance(tag, str) or tag != cls.TYPE:
            raise SchemaError(f"{cname}: type tag {str(tag)[:40]!r} is not {cls.TYPE!r}", code="tag")
        if "V" not in obj:
            raise SchemaError(f"{cname}: missing schema version 'V'", code="version")
        ver = obj["V"]
        if not isinstance(ver, int) or isinstance(ver, bool) or ver != cls.SCHEMA:
            raise SchemaError(f"{cname}: schema version {str(ver)[:20]} is not supported "
                              f"(this build speaks version {cls.SCHEMA})", code="version")
        spec = _spec(cls)
        want = {"T", "V"} | {key for _, key, _ in spec}
        keys = set(obj)
        if keys != want:
            missing = sorted(want - keys)
            extra = sorted(repr(k) for k in keys - want)
            parts = ([f"missing fields {missing}"] if missing else []) + \
                    ([f"extra fields {extra}"] if extra else [])
            raise SchemaError(f"{cname}: {'; '.join(parts)}", code="fields")
        kw: dict[str, Any] = {}
        for name, key, kind in spec:
            v = obj[key]
            where = f"{cname}.{name}"
            if kind == "array":
                v = decode_array(where, v)
            elif kind == "frames":
                v = _frames_from_columns_checked(where, v, C.name(f"{cname}.area", obj.get("ar")))
            kw[name] = v
        return cls(**kw)


@dataclass(frozen=True, kw_only=True, eq=False)
class PMUFrame(Message):
    """One phasor measurement at one bus and one time stamp (published by the plant).

    ``p[i]``, ``q[i]`` [pu on 100 MVA] flow from this bus into line ``line_ids[i]`` ("b-k":
    measured at bus b = ``bus`` toward bus k). ``gen_p``, ``gen_q`` [pu on 100 MVA] are the output of
    the unit at this terminal bus (from the PMU's current phasor of the unit, ``V conj(I)``), set
    together, on generator PMUs only (no PMU measures rotor speed or angle). Non-finite values are
    never sent: an invalid measurement carries placeholders and ``flags & FLAG_INVALID``.
    """

    TYPE: ClassVar[str] = "pmu"
    SCHEMA: ClassVar[int] = 2        # 2: gen_p, gen_q (the unit's output) instead of gen_speed, gen_angle

    pmu_id: str = _w("id")                    #: PMU id, e.g. "B1", "G3"
    area: str = _w("ar")                      #: area of the bus, e.g. "A1"
    bus: int = _w("bus")                      #: bus number, > 0
    vm: float = _w("vm")                      #: voltage magnitude [pu], >= 0
    va: float = _w("va")                      #: voltage angle [rad]
    freq: float = _w("f")                     #: bus frequency [Hz], > 0
    rocof: float = _w("rf")                   #: rate of change of frequency [Hz/s]
    line_ids: tuple[str, ...] = _w("li", "names", default=())    #: lines measured, "b-k"
    p: np.ndarray = _w("p", "array", default_factory=_empty)   #: active power into the lines [pu]
    q: np.ndarray = _w("q", "array", default_factory=_empty)   #: reactive power into the lines [pu]
    gen_p: float | None = _w("gp", default=None)   #: unit active power output [pu] or None
    gen_q: float | None = _w("gq", default=None)   #: unit reactive power output [pu] or None
    flags: int = _w("fl", default=0)          #: bit field FLAG_INVALID | FLAG_STALE | FLAG_UNLOCKED

    def _fast_ok(self) -> bool:
        d = self.__dict__
        bus, lines, fl, gs, ga = d["bus"], d["line_ids"], d["flags"], d["gen_p"], d["gen_q"]
        return (_header_ok(self) and _is_id(d["pmu_id"]) and _is_id(d["area"])
                and type(bus) is int and 1 <= bus <= BUS_MAX
                and _nonneg(d["vm"]) and _real(d["va"]) and type(d["freq"]) is float and 0.0 < d["freq"] < _INF
                and _real(d["rocof"]) and _lines_ok(bus, lines)
                and _arr_ok(d["p"], len(lines)) and _arr_ok(d["q"], len(lines))
                and ((gs is None and ga is None) or (_real(gs) and _real(ga)))
                and type(fl) is int and 0 <= fl <= FLAG_MASK)

    def _validate(self) -> None:
        n = self._norm
        n("pmu_id", C.name)
        n("area", C.name)
        n("bus", C.integer, 1, BUS_MAX)
        n("vm", C.real, 0.0)
        n("va", C.real)
        n("freq", C.real, 0.0, lo_open=True)
        n("rocof", C.real)
        n("line_ids", C.names, pattern=LINE_RE)
        for lid in self.line_ids:
            a, b = (int(s) for s in lid.split("-"))
            if a != self.bus:
                self._fail("line_ids", f"line {lid!r} is not measured at bus {self.bus} "
                                       f"(ids are '<this bus>-<far bus>')")
            if a == b:
                self._fail("line_ids", f"line {lid!r} joins a bus to itself")
        n("p", C.array)
        n("q", C.array)
        for arr in ("p", "q"):
            if getattr(self, arr).shape[0] != len(self.line_ids):
                self._fail(arr, f"{getattr(self, arr).shape[0]} values for {len(self.line_ids)} line_ids",
                           code="shape")
        n("gen_p", C.opt_real)
        n("gen_q", C.opt_real)
        if (self.gen_p is None) != (self.gen_q is None):
            self._fail("gen_p", "gen_p and gen_q must both be set or both be None")
        n("flags", C.integer, 0)
        if self.flags & ~FLAG_MASK:
            self._fail("flags", f"undefined flag bits in {self.flags:#x} (known mask {FLAG_MASK:#x})",
                       code="range")


def _area_frames(msg: Message, empty_ok: bool) -> tuple:
    """``msg.frames`` checked as a container of the area's PMUFrames (type, size, area, one frame per
    PMU) and stored as a tuple; returns it. Time-stamp rules are the caller's."""
    fr = msg.frames
    where = msg._where("frames")
    if not isinstance(fr, (list, tuple)):
        raise SchemaError(f"{where}: expected a tuple of PMUFrame, got {type(fr).__name__}",
                          code="type", field=where)
    if not fr and not empty_ok:
        raise SchemaError(f"{where}: a batch needs at least one frame", code="shape", field=where)
    if len(fr) > C.MAX_ITEMS:
        raise SchemaError(f"{where}: {len(fr)} frames, more than {C.MAX_ITEMS}", code="size", field=where)
    for i, f in enumerate(fr):
        if not isinstance(f, PMUFrame):
            raise SchemaError(f"{where}[{i}]: expected a PMUFrame, got {type(f).__name__}",
                              code="type", field=where)
        if f.area != msg.area:
            msg._fail("frames", f"frame {f.pmu_id!r} is of area {f.area!r}, not {msg.area!r}")
    fr = tuple(fr)
    object.__setattr__(msg, "frames", fr)
    ids = [f.pmu_id for f in fr]
    if len(set(ids)) != len(ids):
        dup = sorted(i for i, c in Counter(ids).items() if c > 1)[:10]
        msg._fail("frames", f"duplicate PMU ids {dup}")
    return fr


@dataclass(frozen=True, kw_only=True, eq=False)
class PMUBatch(Message):
    """The PMU frames of one area taken at one reporting instant, in one message (plant -> WAMS).

    Only a transport of the plant's frames to the WAMS, which forwards every frame as if it had
    travelled alone (its own link, latency, loss and measurement faults). At least one frame, at
    most one per PMU, all of ``area``; a frame not flagged FLAG_UNLOCKED has the batch's ``t_meas``
    (within TIME_TOL).
    """

    TYPE: ClassVar[str] = "pmub"
    SCHEMA: ClassVar[int] = 3        # 3: frame columns gp, gq (the unit output) instead of ws, wa

    area: str = _w("ar")                               #: area id
    frames: tuple[PMUFrame, ...] = _w("fr", "frames")  #: the frames, at most one per PMU

    def _fast_ok(self) -> bool:
        d = self.__dict__
        area, fr = d["area"], d["frames"]
        if not (_header_ok(self) and _is_id(area) and type(fr) is tuple and 0 < len(fr) <= C.MAX_ITEMS):
            return False
        t, ids = d["t_meas"], set()
        for f in fr:
            if type(f) is not PMUFrame or f.area != area:
                return False
            if not f.flags & FLAG_UNLOCKED and abs(f.t_meas - t) > TIME_TOL:
                return False
            ids.add(f.pmu_id)
        return len(ids) == len(fr)

    def _validate(self) -> None:
        self._norm("area", C.name)
        fr = _area_frames(self, empty_ok=False)
        for f in fr:
            if not f.flags & FLAG_UNLOCKED and abs(f.t_meas - self.t_meas) > TIME_TOL:
                self._fail("frames", f"frame {f.pmu_id!r} at t={f.t_meas!r} does not match the batch's "
                                     f"t_meas={self.t_meas!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class MeasurementSet(Message):
    """PDC output: the frames of one area for one time stamp (published by the WAMS).

    ``complete`` is True exactly when ``missing`` is empty. Every frame belongs to ``area``; a frame
    not flagged FLAG_STALE has the set's ``t_meas`` (within TIME_TOL), a stale one is not newer.
    """

    TYPE: ClassVar[str] = "mset"
    SCHEMA: ClassVar[int] = 3        # 3: frame columns gp, gq (the unit output) instead of ws, wa

    area: str = _w("ar")                              #: area id
    complete: bool = _w("ok")                         #: all expected PMUs are present
    missing: tuple[str, ...] = _w("miss", "names")             #: ids of the PMUs that did not arrive
    frames: tuple[PMUFrame, ...] = _w("fr", "frames")  #: frames received, at most one per PMU

    def _fast_ok(self) -> bool:
        d = self.__dict__
        area, fr, missing = d["area"], d["frames"], d["missing"]
        if not (_header_ok(self) and _is_id(area) and type(d["complete"]) is bool and _ids_ok(missing)
                and type(fr) is tuple and len(fr) <= C.MAX_ITEMS and d["complete"] == (not missing)):
            return False
        t, ids = d["t_meas"], set()
        for f in fr:
            if type(f) is not PMUFrame or f.area != area:
                return False
            if f.flags & FLAG_STALE:
                if f.t_meas > t + TIME_TOL:
                    return False
            elif abs(f.t_meas - t) > TIME_TOL:
                return False
            ids.add(f.pmu_id)
        return len(ids) == len(fr) and (not missing or ids.isdisjoint(missing))

    def _validate(self) -> None:
        n = self._norm
        n("area", C.name)
        n("complete", C.boolean)
        n("missing", C.names)
        fr = _area_frames(self, empty_ok=True)
        for f in fr:
            if f.flags & FLAG_STALE:
                if f.t_meas > self.t_meas + TIME_TOL:
                    self._fail("frames", f"stale frame {f.pmu_id!r} at t={f.t_meas!r} is newer than the set")
            elif abs(f.t_meas - self.t_meas) > TIME_TOL:
                self._fail("frames", f"frame {f.pmu_id!r} at t={f.t_meas!r} does not match the set's "
                                     f"t_meas={self.t_meas!r} (flag it stale if it is a repeat)")
        both = sorted({f.pmu_id for f in fr} & set(self.missing))
        if both:
            self._fail("missing", f"PMUs {both} are both missing and present")
        if self.complete != (not self.missing):
            self._fail("complete", f"complete={self.complete} contradicts missing={list(self.missing)}")


@dataclass(frozen=True, kw_only=True, eq=False)
class AreaState(Message):
    """State snapshot of one area (published by the plant): its topology, and the plant states its
    controller does not estimate itself.

    ``x`` is ordered as the state names hashed into ``layout`` (see :func:`layout_hash`); units are
    those of the plant's states (pu, rad). With the ideal state it holds every state the controller
    reads; with the own state estimated from PMUs only what no own PMU sees (nothing with the
    boundary estimator: ``x`` empty). ``y`` holds measured outputs, possibly empty.
    ``lines_out``: the lines out of service in the grid the snapshot's state belongs to, as the
    topology processor of an EMS reports them ("L<k>": row k, 1-based, of the run's case line table;
    held at the pre-fault set while a fault is on); the controllers rebuild their models when it
    changes. ``gens_out``: the generators tripped ("G<number>"); a controller whose model does not
    cover them stops (see ``gridmpc.control``).
    """

    TYPE: ClassVar[str] = "state"
    SCHEMA: ClassVar[int] = 2        # 2: lines_out, gens_out

    area: str = _w("ar")                                       #: area id
    x: np.ndarray = _w("x", "array")                           #: area states (may be empty)
    layout: str = _w("lay")                                    #: layout_hash(state names)
    y: np.ndarray = _w("y", "array", default_factory=_empty)   #: measured outputs (may be empty)
    lines_out: tuple[str, ...] = _w("lo", "names", default=())  #: lines out of service, "L<row>"
    gens_out: tuple[str, ...] = _w("go", "names", default=())   #: generators tripped, "G<number>"

    def _fast_ok(self) -> bool:
        d = self.__dict__
        lay, lo, go = d["layout"], d["lines_out"], d["gens_out"]
        return (_header_ok(self) and _is_id(d["area"]) and _arr_ok(d["x"]) and _arr_ok(d["y"])
                and type(lay) is str and LAYOUT_RE.fullmatch(lay) is not None
                and type(lo) is tuple and (not lo or _pattern_ids_ok(lo, LINE_ROW_RE))
                and type(go) is tuple and (not go or _pattern_ids_ok(go, GEN_ID_RE)))

    def _validate(self) -> None:
        self._norm("area", C.name)
        self._norm("x", C.array)
        if not isinstance(self.layout, str):
            raise SchemaError(f"{self._where('layout')}: expected a str, got {type(self.layout).__name__}",
                              code="type", field=self._where("layout"))
        if not LAYOUT_RE.fullmatch(self.layout):
            self._fail("layout", f"{self.layout[:40]!r} is not a layout hash (16 hex digits)", code="name")
        self._norm("y", C.array)
        self._norm("lines_out", C.names, pattern=LINE_ROW_RE)
        self._norm("gens_out", C.names, pattern=GEN_ID_RE)


@dataclass(frozen=True, kw_only=True, eq=False)
class ControlCommand(Message):
    """Control inputs of one area (controller -> WAMS on ctrl, WAMS -> plant on act).

    ``u[i]`` is the value of input ``input_names[i]`` in the plant's input units (pu), added to the
    input's operating point. ``answers`` is the t_meas of the measurement set the command was
    computed from (<= t_meas). In mode "zero" every u is 0.
    """

    TYPE: ClassVar[str] = "cmd"
    SCHEMA: ClassVar[int] = 1

    area: str = _w("ar")                    #: area id
    u: np.ndarray = _w("u", "array")        #: input values, >= 1 element
    input_names: tuple[str, ...] = _w("in", "names")  #: e.g. "exc_G10", "tcsc_1"; same length as u
    mode: str = _w("mode")                  #: one of CONTROL_MODES
    answers: float = _w("ans")              #: t_meas of the measurements answered [s]

    def _fast_ok(self) -> bool:
        d = self.__dict__
        u, names, mode, ans = d["u"], d["input_names"], d["mode"], d["answers"]
        return (_header_ok(self) and _is_id(d["area"]) and _ids_ok(names) and _arr_ok(u, len(names))
                and len(names) >= 1 and type(mode) is str and mode in CONTROL_MODES
                and _nonneg(ans) and ans <= d["t_meas"] + TIME_TOL
                and (mode != "zero" or not np.any(u != 0.0)))

    def _validate(self) -> None:
        n = self._norm
        n("area", C.name)
        n("u", C.array, min_len=1)
        n("input_names", C.names)
        if self.u.shape[0] != len(self.input_names):
            self._fail("u", f"{self.u.shape[0]} values for {len(self.input_names)} input_names", code="shape")
        n("mode", C.choice, CONTROL_MODES)
        n("answers", C.real, 0.0)
        if self.answers > self.t_meas + TIME_TOL:
            self._fail("answers", f"answers={self.answers!r} is later than t_meas={self.t_meas!r}")
        if self.mode == "zero" and np.any(self.u != 0.0):
            self._fail("u", "mode 'zero' requires u == 0")


@dataclass(frozen=True, kw_only=True, eq=False)
class ClockTick(Message):
    """Lockstep clock: step ``k`` starts at sim time t_meas and lasts ``period`` s; phase "stop"
    ends the run."""

    TYPE: ClassVar[str] = "tick"
    SCHEMA: ClassVar[int] = 1

    k: int = _w("k")                   #: step index, >= 0
    period: float = _w("per")          #: step length [s], > 0
    phase: str = _w("ph", default="tick")  #: "tick" or "stop"

    def _fast_ok(self) -> bool:
        d = self.__dict__
        k, per, ph = d["k"], d["period"], d["phase"]
        return (_header_ok(self) and type(k) is int and 0 <= k <= C.INT_MAX
                and type(per) is float and 0.0 < per < _INF and type(ph) is str and ph in CLOCK_PHASES)

    def _validate(self) -> None:
        self._norm("k", C.integer, 0)
        self._norm("period", C.real, 0.0, lo_open=True)
        self._norm("phase", C.choice, CLOCK_PHASES)


@dataclass(frozen=True, kw_only=True, eq=False)
class FaultCommand(Message):
    """A fault to inject (injector -> plant / WAMS). ``kind`` and ``params`` are interpreted by the
    receiver (e.g. kind "fault", params {"bus": 1}); it answers with a FaultAck."""

    TYPE: ClassVar[str] = "fault"
    SCHEMA: ClassVar[int] = 1

    fault_id: str = _w("fid")                               #: unique id of this injection
    kind: str = _w("kind")                                  #: what to inject, an id
    params: dict[str, Any] = _w("par", default_factory=dict)  #: id -> int|float|str|bool|tuple of numbers
    t_apply: float | None = _w("ta", default=None)          #: sim time to apply [s], None = now

    def _validate(self) -> None:
        self._norm("fault_id", C.name)
        self._norm("kind", C.name)
        self._norm("params", C.params)
        self._norm("t_apply", C.opt_real, 0.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class Status(Message):
    """Heartbeat / status of a process, with monotonic event counters."""

    TYPE: ClassVar[str] = "status"
    SCHEMA: ClassVar[int] = 1

    process: str = _w("proc")                                  #: process id the status is about
    state: str = _w("st")                                      #: one of PROCESS_STATES
    counters: dict[str, int] = _w("cnt", default_factory=dict)  #: id -> count >= 0
    note: str = _w("note", default="")                         #: free text, may be empty

    def _validate(self) -> None:
        self._norm("process", C.name)
        self._norm("state", C.choice, PROCESS_STATES)
        self._norm("counters", C.counters)
        self._norm("note", C.text)


@dataclass(frozen=True, kw_only=True, eq=False)
class Presence(Message):
    """A process's signed claim that it is on the bus (``up``), or that it leaves it, published on
    ``alive/<process>`` next to its liveliness token and repeated every few wall seconds: a
    liveliness token carries no signature, so a receiver with message authentication on counts a
    process as present only while it also has fresh signed claims of it (gridmpc/runtime/bus.py)."""

    TYPE: ClassVar[str] = "alive"
    SCHEMA: ClassVar[int] = 1

    process: str = _w("proc")           #: process id the claim is about (its publisher)
    up: bool = _w("up", default=True)   #: False: a goodbye as it closes its session

    def _validate(self) -> None:
        self._norm("process", C.name)
        self._norm("up", C.boolean)


@dataclass(frozen=True, kw_only=True, eq=False)
class OperatorCommand(Message):
    """An operator's command to the plant, on ``op``: ``rearm`` re-arms the do-no-harm guard of an
    area (gridmpc/runtime/guard.py) before its quiet time has passed. The plant acts on it only with message
    authentication on and signed by the run's ``operator`` key, and answers with a FaultAck of
    ``command_id``."""

    TYPE: ClassVar[str] = "op"
    SCHEMA: ClassVar[int] = 1

    command_id: str = _w("cid")        #: id the answer (FaultAck.fault_id) repeats
    action: str = _w("act")            #: one of OPERATOR_ACTIONS
    area: str = _w("area")             #: the area it is about
    reason: str = _w("why", default="")  #: the operator's note (free text, may be empty)

    def _validate(self) -> None:
        self._norm("command_id", C.name)
        self._norm("action", C.choice, OPERATOR_ACTIONS)
        self._norm("area", C.name)
        self._norm("reason", C.text)


@dataclass(frozen=True, kw_only=True, eq=False)
class FaultAck(Message):
    """Acceptance or refusal of a FaultCommand; a refusal must give a reason."""

    TYPE: ClassVar[str] = "fack"
    SCHEMA: ClassVar[int] = 1

    fault_id: str = _w("fid")            #: fault_id of the FaultCommand answered
    accepted: bool = _w("acc")           #: True if it will be / was applied
    reason: str = _w("why", default="")  #: why it was refused (or a note)

    def _validate(self) -> None:
        self._norm("fault_id", C.name)
        self._norm("accepted", C.boolean)
        self._norm("reason", C.text)
        if not self.accepted and not self.reason:
            self._fail("reason", "a refusal needs a reason")


@dataclass(frozen=True, kw_only=True, eq=False)
class Delivery(Message):
    """A control command as the WAMS delivers it to the plant (on ``act``), or the notice that the
    command link lost it. ``t_apply`` is the time from which the plant applies ``u`` (sim time under
    the lockstep clock); ``origin``/``origin_seq`` are the sender and sequence number of the
    controller's ControlCommand, so the plant can check who sent it and that it is not replayed.
    A lost delivery carries the command's identification but no inputs to apply."""

    TYPE: ClassVar[str] = "dlv"
    SCHEMA: ClassVar[int] = 1

    area: str = _w("ar")                    #: area id of the command
    answers: float = _w("ans")              #: t_meas answered by the command [s]
    t_apply: float = _w("tap")              #: apply from this time on [s] (ignored if lost)
    lost: bool = _w("lost")                 #: the command link dropped it
    origin: str = _w("org")                 #: sender of the ControlCommand
    origin_seq: int = _w("oseq")            #: its sequence number
    u: np.ndarray = _w("u", "array")        #: input values (may be empty when lost)
    input_names: tuple[str, ...] = _w("in", "names")  #: same length as u
    mode: str = _w("mode")                  #: the command's mode

    def _fast_ok(self) -> bool:
        d = self.__dict__
        u, names, mode, lost, oseq = d["u"], d["input_names"], d["mode"], d["lost"], d["origin_seq"]
        return (_header_ok(self) and _is_id(d["area"]) and _nonneg(d["answers"]) and _nonneg(d["t_apply"])
                and type(lost) is bool and _is_id(d["origin"]) and type(oseq) is int and 0 <= oseq <= C.INT_MAX
                and _ids_ok(names) and _arr_ok(u, len(names)) and type(mode) is str and mode in CONTROL_MODES
                and (lost or (len(names) >= 1 and d["t_apply"] + TIME_TOL >= d["answers"])))

    def _validate(self) -> None:
        n = self._norm
        n("area", C.name)
        n("answers", C.real, 0.0)
        n("t_apply", C.real, 0.0)
        n("lost", C.boolean)
        n("origin", C.name)
        n("origin_seq", C.integer, 0)
        n("u", C.array)
        n("input_names", C.names)
        n("mode", C.choice, CONTROL_MODES)
        if self.u.shape[0] != len(self.input_names):
            self._fail("u", f"{self.u.shape[0]} values for {len(self.input_names)} input_names", code="shape")
        if not self.lost and self.u.shape[0] == 0:
            self._fail("u", "a delivered command needs at least one input", code="shape")
        if not self.lost and self.t_apply + TIME_TOL < self.answers:
            self._fail("t_apply", f"t_apply={self.t_apply!r} is before the answered t_meas={self.answers!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Trace(Message):
    """Rows of the run's time series (plant -> recorder): ``data`` holds len(data)/len(columns) rows
    of the named columns, row-major, for sample times in (t_send-period, t_meas]."""

    TYPE: ClassVar[str] = "trace"
    SCHEMA: ClassVar[int] = 1

    columns: tuple[str, ...] = _w("col", "names")    #: column names, the first is "t"
    data: np.ndarray = _w("dat", "array")   #: rows x columns, flattened row-major

    def _validate(self) -> None:
        self._norm("columns", C.names, pattern=re.compile(r"[A-Za-z0-9_]{1,64}"))
        self._norm("data", C.array)
        if not self.columns or self.columns[0] != "t":
            self._fail("columns", "the first column must be 't'")
        if self.data.shape[0] % len(self.columns):
            self._fail("data", f"{self.data.shape[0]} values are not whole rows of {len(self.columns)}",
                       code="shape")

    @property
    def rows(self) -> np.ndarray:
        return self.data.reshape(-1, len(self.columns))


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (PMUFrame, MeasurementSet, AreaState, ControlCommand, ClockTick,
                              FaultCommand, Status, FaultAck, Delivery, Trace, PMUBatch, Presence,
                              OperatorCommand)
}


def layout_hash(names: Sequence[str]) -> str:
    """Short hash (16 lowercase hex digits) identifying an ordered list of state names.

    Sender and receiver compute it from their own ordering; equal hashes mean equal orderings.
    Names must be non-empty, unique strs; order matters."""
    if isinstance(names, (str, bytes)) or not isinstance(names, Sequence):
        raise SchemaError("layout_hash: expected a sequence of str", code="type")
    items = [C.text(f"layout_hash names[{i}]", s, empty=False) for i, s in enumerate(names)]
    if len(set(items)) != len(items):
        raise SchemaError("layout_hash: duplicate state names", code="consistency")
    return hashlib.sha256(msgpack.packb(items, use_bin_type=True)).hexdigest()[:16]

