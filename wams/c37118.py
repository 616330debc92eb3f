"""IEEE C37.118.2-2011 synchrophasor frames: codec, CRC, STAT word and a streaming frame splitter.

Numerical core only (no sockets). Big-endian throughout, as the standard. Every frame is

    SYNC (2) FRAMESIZE (2) IDCODE (2) SOC (4) FRACSEC (4) ... CHK (2)

SYNC = 0xAA, then ``type << 4 | version`` (type: 0 data, 1 header, 2 CFG-1, 3 CFG-2, 4 command,
5 CFG-3; version 1 = C37.118-2005, 2 = C37.118.2-2011). FRAMESIZE counts every byte, CHK included.
FRACSEC = time-quality byte (bit 6 leap-second direction, 5 occurred, 4 pending, 3-0 message time
quality) and a 24-bit fraction of the second in units of 1/TIME_BASE. CHK is CRC-CCITT (polynomial
0x1021, initial value 0xFFFF, no final XOR) over every byte before it.

Frames decoded here: data (needs the configuration it refers to), configuration 1, 2 and 3, header,
command (data off/on, send header, CFG-1, CFG-2, CFG-3, extended frame). CFG-3 (C37.118.2-2011
6.4, Table 10: CONT_IDX, length-prefixed names, G_PMU_ID, PHSCALE/ANSCALE as float32 scale and
offset, WGS84 position, service class, window, group delay) is written from the same station data
as CFG-2 (integer phasor scale = PHUNIT factor * 1e-5, no angle offset, position unspecified);
reading one is limited to what CFG-2 can express (an analog's kind, which CFG-3 does not carry,
reads as rms): unfragmented (CONT_IDX 0), no phasor angle or
analog offset, phasor scales that are a whole number of 1e-5 units (``UnsupportedFrame`` otherwise).

Values in engineering units, as the standard: phasors [V or A] as complex numbers (integer
formats scaled by PHUNIT's factor in 1e-5 V or A per bit; polar integer angles in 1e-4 rad),
FREQ the actual frequency [Hz] (integer format: deviation from FNOM in mHz), DFREQ [Hz/s]
(integer: hundredths of Hz/s), analog values as sent (integer: raw counts times ANUNIT's
user-defined scale), digital status words as 16-bit integers. A missing value is NaN (integer
formats: 0x8000, the standard's "no data" code, decodes to NaN and NaN encodes to it).

STAT (per PMU block) and the project's frame flags (``wams.pmu.FLAG_*``): see ``stat_to_flags`` and
``flags_to_stat``.
"""
from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from .pmu import FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED

SYNC_BYTE = 0xAA
DATA, HEADER, CFG1, CFG2, COMMAND, CFG3 = 0, 1, 2, 3, 4, 5
FRAME_NAMES = {DATA: "data", HEADER: "header", CFG1: "cfg1", CFG2: "cfg2", COMMAND: "command", CFG3: "cfg3"}
VERSION_2005, VERSION_2011 = 1, 2
CMD_DATA_OFF, CMD_DATA_ON, CMD_SEND_HEADER, CMD_SEND_CFG1, CMD_SEND_CFG2, CMD_SEND_CFG3, CMD_EXTENDED = \
    1, 2, 3, 4, 5, 6, 8
MIN_FRAME = 16                 # SYNC..FRACSEC (14) + CHK (2)
MAX_FRAME = 65535
NO_DATA = -32768               # 0x8000 in a 16-bit integer field: no value

# STAT bits (C37.118.2-2011 Table 7)
STAT_DATA_ERROR = 0xC000       # 15-14: 00 good, 01 PMU error (no information), 10 test mode or
                               #        absent data inserted by a PDC, 11 PMU error (do not use)
STAT_ERR_PMU, STAT_ERR_ABSENT, STAT_ERR_BAD = 0x4000, 0x8000, 0xC000
STAT_SYNC_LOST = 0x2000        # 13: 1 = not synchronised to a UTC-traceable source
STAT_SORT_ARRIVAL = 0x1000     # 12: 1 = sorted by arrival, not by time stamp
STAT_TRIGGER = 0x0800          # 11: trigger detected
STAT_CFG_CHANGE = 0x0400       # 10: configuration will change (set for a minute before)
STAT_DATA_MODIFIED = 0x0200    # 9: data modified by post-processing (2011; reserved in 2005)
STAT_TIME_QUALITY = 0x01C0     # 8-6: PMU time quality (2011): 1 <100 ns ... 6 <10 ms, 7 >10 ms or unknown
STAT_UNLOCKED_TIME = 0x0030    # 5-4: 00 locked or unlocked < 10 s, 01 < 100 s, 10 < 1000 s, 11 > 1000 s
STAT_TRIGGER_REASON = 0x000F
TQ_LOCKED = 2                  # STAT time quality: error < 1 us (a TIME_BASE of 1e6 resolves 0.5 us)
TQ_UNKNOWN = 7
MSG_TQ_LOCKED, MSG_TQ_FAULT = 0x0, 0xF   # FRACSEC message time quality: locked to UTC / clock failure


class C37Error(ValueError):
    """A frame that cannot be decoded; ``code`` names the defect (sync, size, crc, truncated,
    format, type, idcode, config)."""

    def __init__(self, msg: str, code: str):
        super().__init__(msg)
        self.code = code


class UnsupportedFrame(C37Error):
    pass


def crc_ccitt(data: bytes | bytearray | memoryview) -> int:
    """CRC-CCITT as C37.118 specifies it (poly 0x1021, init 0xFFFF, no reflection, no final XOR)."""
    return binascii.crc_hqx(data, 0xFFFF)


# ---------------------------------------------------------------------------------------- STAT
def stat_to_flags(stat: int, version: int = VERSION_2011) -> int:
    """The project's frame flags for a PMU block's STAT word (the controllers drop any flagged
    reading, as they drop a simulated one):

    * FLAG_INVALID: data error bits 15-14 not 00 (PMU error, test mode or absent data);
    * FLAG_TIME_UNLOCKED: PMU sync lost (bit 13), sorted by arrival (bit 12: the time stamp is not
      the measurement's), unlocked time > 10 s (bits 5-4), or (2011) time quality 7 (> 10 ms or
      unknown);
    * FLAG_STALE: data modified (bit 9, 2011 only: the project's held/frozen repeats are sent so).

    Trigger (bit 11), configuration change (bit 10) and the trigger reason carry no flag: the
    values are still good (a receiver re-reads the configuration on bit 10)."""
    f = 0
    if stat & STAT_DATA_ERROR:
        f |= FLAG_INVALID
    if stat & (STAT_SYNC_LOST | STAT_SORT_ARRIVAL | STAT_UNLOCKED_TIME):
        f |= FLAG_TIME_UNLOCKED
    if version >= VERSION_2011:
        if (stat & STAT_TIME_QUALITY) >> 6 == TQ_UNKNOWN:
            f |= FLAG_TIME_UNLOCKED
        if stat & STAT_DATA_MODIFIED:
            f |= FLAG_STALE
    return f


def flags_to_stat(flags: int, *, absent: bool = False, version: int = VERSION_2011) -> int:
    """STAT word for a reading with the project's ``flags`` (``absent``: no reading, PDC-inserted
    placeholders). Good data: 00, in sync, sorted by time stamp, time quality < 1 us."""
    s = 0
    if absent:
        s |= STAT_ERR_ABSENT
    elif flags & FLAG_INVALID:
        s |= STAT_ERR_BAD
    if version >= VERSION_2011:
        s |= (TQ_UNKNOWN if flags & FLAG_TIME_UNLOCKED else TQ_LOCKED) << 6
        if flags & FLAG_STALE:
            s |= STAT_DATA_MODIFIED
    if flags & FLAG_TIME_UNLOCKED:
        s |= STAT_SYNC_LOST
    return s


_TABLES: dict[int, np.ndarray] = {}


def flags_table(version: int = VERSION_2011) -> np.ndarray:
    """``stat_to_flags`` of every STAT word (uint8[65536], read-only), built with array operations."""
    t = _TABLES.get(version)
    if t is None:
        s = np.arange(65536, dtype=np.uint32)
        f = np.where(s & STAT_DATA_ERROR, FLAG_INVALID, 0)
        f |= np.where(s & (STAT_SYNC_LOST | STAT_SORT_ARRIVAL | STAT_UNLOCKED_TIME), FLAG_TIME_UNLOCKED, 0)
        if version >= VERSION_2011:
            f |= np.where((s & STAT_TIME_QUALITY) >> 6 == TQ_UNKNOWN, FLAG_TIME_UNLOCKED, 0)
            f |= np.where(s & STAT_DATA_MODIFIED, FLAG_STALE, 0)
        t = f.astype(np.uint8)
        t.setflags(write=False)
        _TABLES[version] = t
    return t


# ---------------------------------------------------------------------------------------- common
_HEAD = struct.Struct(">BBHHII")          # sync, type|version, framesize, idcode, soc, fracsec


@dataclass(frozen=True)
class FrameHead:
    """The common fields. ``fracsec`` is the 24-bit fraction count, ``time_flags`` its top byte."""

    kind: int
    version: int
    idcode: int
    soc: int
    fracsec: int
    time_flags: int = 0

    def time(self, time_base: int) -> float:
        """Seconds since 1970 (SOC + FRACSEC / TIME_BASE)."""
        return self.soc + self.fracsec / time_base

    @property
    def message_time_quality(self) -> int:
        return self.time_flags & 0x0F


def _check_id(idcode: int) -> None:
    if not (isinstance(idcode, int) and 1 <= idcode <= 65534):
        raise C37Error(f"IDCODE must be an integer in 1..65534, got {idcode!r}", "idcode")


def _pack_frame(kind: int, version: int, idcode: int, soc: int, fracsec: int, time_flags: int, body: bytes) -> bytes:
    size = 14 + len(body) + 2
    if size > MAX_FRAME:
        raise C37Error(f"{FRAME_NAMES[kind]} frame of {size} bytes exceeds {MAX_FRAME}", "size")
    if not (0 <= soc <= 0xFFFFFFFF and 0 <= fracsec <= 0xFFFFFF and 0 <= time_flags <= 0xFF):
        raise C37Error(f"time stamp out of range: SOC {soc}, FRACSEC {fracsec}, flags {time_flags}", "format")
    raw = _HEAD.pack(SYNC_BYTE, kind << 4 | version, size, idcode, soc, time_flags << 24 | fracsec) + body
    return raw + struct.pack(">H", crc_ccitt(raw))


def split_time(t: float, time_base: int) -> tuple[int, int]:
    """(SOC, FRACSEC count) of ``t`` seconds since 1970, the fraction rounded to 1/time_base."""
    soc = math.floor(t)
    frac = round((t - soc) * time_base)
    if frac >= time_base:
        soc, frac = soc + 1, frac - time_base
    return int(soc), int(frac)


def peek_head(frame: bytes | memoryview) -> FrameHead:
    """The common fields of a whole frame (checked: SYNC, size, CRC)."""
    n = len(frame)
    if n < MIN_FRAME:
        raise C37Error(f"frame of {n} bytes is shorter than {MIN_FRAME}", "truncated")
    sync, tv, size, idcode, soc, fs = _HEAD.unpack_from(frame, 0)
    if sync != SYNC_BYTE or tv & 0x80:
        raise C37Error(f"bad SYNC {sync:#04x}{tv:02x}", "sync")
    if size != n:
        raise C37Error(f"FRAMESIZE {size} but {n} bytes", "truncated" if size > n else "size")
    chk = frame[n - 2] << 8 | frame[n - 1]
    if crc_ccitt(frame[:n - 2]) != chk:
        raise C37Error(f"CRC mismatch (frame says {chk:#06x})", "crc")
    kind, version = tv >> 4 & 7, tv & 0x0F
    if kind not in FRAME_NAMES:
        raise C37Error(f"unknown frame type {kind}", "type")
    if version not in (1, 2, 3):
        raise C37Error(f"unknown version {version}", "format")
    return FrameHead(kind, version, idcode, soc, fs & 0xFFFFFF, fs >> 24)


# ---------------------------------------------------------------------------------------- config
def _name16(s: str, what: str) -> bytes:
    b = s.encode("ascii", "replace")
    if len(b) > 16:
        raise C37Error(f"{what} {s!r} is longer than 16 characters", "format")
    return b.ljust(16, b" ")


@dataclass(frozen=True)
class StationConfig:
    """One PMU block of a configuration frame (CFG-1/CFG-2).

    ``phasor_units``: (is_current, factor) with factor in 1e-5 V or A per bit (24 bits; used by
    integer phasors only); ``analog_units``: (kind 0 point-on-wave / 1 rms / 2 peak, signed 24-bit
    scale); ``digital_names``: 16 names per status word; ``digital_units``: (normal-status mask,
    valid-inputs mask) per word. Formats: ``polar`` phasors, and 32-bit floats (else 16-bit
    integers) for phasors, analogs and FREQ/DFREQ."""

    name: str
    idcode: int
    phasor_names: tuple[str, ...]
    phasor_units: tuple[tuple[bool, int], ...]
    analog_names: tuple[str, ...] = ()
    analog_units: tuple[tuple[int, int], ...] = ()
    digital_names: tuple[tuple[str, ...], ...] = ()
    digital_units: tuple[tuple[int, int], ...] = ()
    polar: bool = True
    phasor_float: bool = True
    analog_float: bool = True
    freq_float: bool = True
    fnom: int = 60
    cfgcnt: int = 0

    def __post_init__(self):
        _check_id(self.idcode)
        if len(self.phasor_names) != len(self.phasor_units):
            raise C37Error(f"station {self.name!r}: {len(self.phasor_names)} phasor names, "
                           f"{len(self.phasor_units)} units", "config")
        if len(self.analog_names) != len(self.analog_units):
            raise C37Error(f"station {self.name!r}: analog names and units differ in number", "config")
        if len(self.digital_names) != len(self.digital_units) or any(len(d) != 16 for d in self.digital_names):
            raise C37Error(f"station {self.name!r}: every digital word needs 16 names and one unit", "config")
        if self.fnom not in (50, 60):
            raise C37Error(f"station {self.name!r}: FNOM must be 50 or 60 Hz, got {self.fnom!r}", "config")
        for cur, fac in self.phasor_units:
            if not 0 <= fac <= 0xFFFFFF:
                raise C37Error(f"station {self.name!r}: PHUNIT factor {fac} out of 24 bits", "config")
        object.__setattr__(self, "_codec", _BlockCodec(self))

    @property
    def format_word(self) -> int:
        return (self.freq_float << 3) | (self.analog_float << 2) | (self.phasor_float << 1) | int(self.polar)

    @property
    def data_size(self) -> int:
        """Bytes of this station's block in a data frame."""
        return self._codec.st.size

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Every channel name in the order of the configuration frame: phasors, analogs, then 16
        bits of each digital word."""
        return (*self.phasor_names, *self.analog_names, *(n for word in self.digital_names for n in word))

    def pack(self) -> bytes:
        names = [_name16(n, "channel name") for n in self.channel_names]
        out = [_name16(self.name, "station name"),
               struct.pack(">HHHHH", self.idcode, self.format_word, len(self.phasor_names),
                           len(self.analog_names), len(self.digital_names)),
               *names]
        out += [struct.pack(">I", (1 << 24 if cur else 0) | fac) for cur, fac in self.phasor_units]
        out += [bytes([kind]) + (scale & 0xFFFFFF).to_bytes(3, "big") for kind, scale in self.analog_units]
        out += [struct.pack(">HH", a, b) for a, b in self.digital_units]
        out.append(struct.pack(">HH", 1 if self.fnom == 50 else 0, self.cfgcnt))
        return b"".join(out)


@dataclass(frozen=True)
class ConfigFrame:
    """A configuration frame (CFG-1: capabilities, CFG-2: what the data frames hold)."""

    idcode: int
    stations: tuple[StationConfig, ...]
    time_base: int = 1_000_000
    data_rate: int = 50            # > 0: frames per second; < 0: seconds per frame
    kind: int = CFG2
    soc: int = 0
    fracsec: int = 0
    time_flags: int = 0
    version: int = VERSION_2011

    def __post_init__(self):
        _check_id(self.idcode)
        if self.kind not in (CFG1, CFG2, CFG3):
            raise C37Error(f"configuration frame type must be CFG-1, CFG-2 or CFG-3, got {self.kind}", "type")
        if not (1 <= self.time_base <= 0xFFFFFF):
            raise C37Error(f"TIME_BASE must be in 1..2^24-1, got {self.time_base!r}", "config")
        if not self.stations or len(self.stations) > 65535:
            raise C37Error("a configuration needs 1..65535 stations", "config")
        if self.data_rate == 0 or not -32767 <= self.data_rate <= 32767:
            raise C37Error(f"DATA_RATE must be a non-zero 16-bit integer, got {self.data_rate!r}", "config")
        object.__setattr__(self, "_data", _DataCodec(self))
        object.__setattr__(self, "_arrays", None)

    @property
    def period(self) -> float:
        """Reporting interval [s]."""
        return 1.0 / self.data_rate if self.data_rate > 0 else float(-self.data_rate)

    @property
    def data_frame_size(self) -> int:
        return self._data.size

    def pack(self) -> bytes:
        if self.kind == CFG3:
            body = b"".join([struct.pack(">HIH", 0, self.time_base, len(self.stations)),
                             *(_pack_station3(s) for s in self.stations), struct.pack(">h", self.data_rate)])
        else:
            body = b"".join([struct.pack(">IH", self.time_base, len(self.stations)),
                             *(s.pack() for s in self.stations), struct.pack(">h", self.data_rate)])
        return _pack_frame(self.kind, self.version, self.idcode, self.soc, self.fracsec, self.time_flags, body)

    def with_kind(self, kind: int, soc: int = 0, fracsec: int = 0) -> "ConfigFrame":
        return ConfigFrame(self.idcode, self.stations, self.time_base, self.data_rate, kind, soc, fracsec,
                           self.time_flags, self.version)

    # data frames of this configuration
    def pack_data(self, soc: int, fracsec: int, blocks, time_flags: int = 0) -> bytes:
        """A data frame: ``blocks`` holds per station ``(stat, phasors, freq, dfreq, analogs, digitals)``
        (phasors complex [V, A], freq [Hz], dfreq [Hz/s])."""
        return self._data.pack(self, soc, fracsec, time_flags, blocks)

    def unpack_data(self, frame: bytes | memoryview, head: FrameHead | None = None) -> "DataFrame":
        """Decode a whole data frame of this configuration (checks SYNC, size, CRC, IDCODE)."""
        head = peek_head(frame) if head is None else head
        if head.kind != DATA:
            raise C37Error(f"not a data frame ({FRAME_NAMES[head.kind]})", "type")
        if head.idcode != self.idcode:
            raise C37Error(f"data frame IDCODE {head.idcode}, configuration {self.idcode}", "idcode")
        if len(frame) != self._data.size:
            raise C37Error(f"data frame of {len(frame)} bytes, the configuration needs {self._data.size}", "config")
        return DataFrame(head, self._data.unpack(self, frame, head.version))


    @property
    def arrays(self) -> "ArrayCodec":
        """The vectorized data-frame codec of this configuration (built on first use)."""
        if self._arrays is None:
            object.__setattr__(self, "_arrays", ArrayCodec(self))
        return self._arrays


@dataclass(frozen=True)
class PMUData:
    """One station's block of a data frame, decoded (see the module docstring for units)."""

    stat: int
    phasors: tuple[complex, ...]
    freq: float
    dfreq: float
    analogs: tuple[float, ...]
    digitals: tuple[int, ...]
    flags: int = 0        # the project's flags for ``stat``


@dataclass(frozen=True)
class DataFrame:
    head: FrameHead
    blocks: tuple[PMUData, ...]


class _BlockCodec:
    """struct layout of one station's data block and the conversions of its formats."""

    def __init__(self, s: StationConfig):
        nph, nan_, ndg = len(s.phasor_names), len(s.analog_names), len(s.digital_names)
        ph = ("ff" if s.phasor_float else ("Hh" if s.polar else "hh")) * nph
        fr = "ff" if s.freq_float else "hh"
        an = ("f" if s.analog_float else "h") * nan_
        self.fmt = "H" + ph + fr + an + "H" * ndg
        self.st = struct.Struct(">" + self.fmt)
        self.nph, self.nan, self.ndg = nph, nan_, ndg
        self.s = s
        self.ph_scale = [fac * 1e-5 for _cur, fac in s.phasor_units]
        self.an_scale = [float(scale) for _k, scale in s.analog_units]

    def values(self, stat, phasors, freq, dfreq, analogs, digitals) -> list:
        s = self.s
        if len(phasors) != self.nph or len(analogs) != self.nan or len(digitals) != self.ndg:
            raise C37Error(f"station {s.name!r}: {len(phasors)} phasors, {len(analogs)} analogs, "
                           f"{len(digitals)} digitals for {self.nph}/{self.nan}/{self.ndg}", "format")
        out = [stat]
        if s.phasor_float:
            if s.polar:
                for z in phasors:
                    out += (abs(z), math.atan2(z.imag, z.real))
            else:
                for z in phasors:
                    out += (z.real, z.imag)
        else:
            for z, k in zip(phasors, self.ph_scale):
                if s.polar:
                    m, a = abs(z) / k, math.atan2(z.imag, z.real) * 1e4
                    out += (_u16(m), _i16(a))
                else:
                    out += (_i16(z.real / k), _i16(z.imag / k))
        if s.freq_float:
            out += (freq, dfreq)
        else:
            out += (_i16((freq - s.fnom) * 1e3), _i16(dfreq * 100.0))
        if s.analog_float:
            out += analogs
        else:
            out += [_i16(a / k if k else a) for a, k in zip(analogs, self.an_scale)]
        out += digitals
        return out

    def decode(self, v: tuple, version: int) -> PMUData:
        s = self.s
        stat = v[0]
        n2 = 1 + 2 * self.nph
        ph = []
        if s.phasor_float:
            for i in range(1, n2, 2):
                a, b = v[i], v[i + 1]
                ph.append(complex(a * math.cos(b), a * math.sin(b)) if s.polar else complex(a, b))
        else:
            for j, i in enumerate(range(1, n2, 2)):
                a, b, k = v[i], v[i + 1], self.ph_scale[j]
                if s.polar:
                    if b == NO_DATA:
                        ph.append(complex(math.nan, math.nan))
                    else:
                        m, ang = a * k, b * 1e-4
                        ph.append(complex(m * math.cos(ang), m * math.sin(ang)))
                elif a == NO_DATA or b == NO_DATA:
                    ph.append(complex(math.nan, math.nan))
                else:
                    ph.append(complex(a * k, b * k))
        f, df = v[n2], v[n2 + 1]
        if not s.freq_float:
            f = math.nan if f == NO_DATA else s.fnom + f * 1e-3
            df = math.nan if df == NO_DATA else df * 0.01
        o = n2 + 2
        an = v[o:o + self.nan]
        if not s.analog_float:
            an = tuple(math.nan if a == NO_DATA else a * k for a, k in zip(an, self.an_scale))
        dg = v[o + self.nan:]
        return PMUData(stat, tuple(ph), f, df, tuple(an), tuple(dg), stat_to_flags(stat, version))


def _i16(x: float) -> int:
    if not math.isfinite(x):
        return NO_DATA
    r = round(x)
    if r > 32767 or r < -32767:
        raise C37Error(f"value {x:.6g} does not fit a 16-bit field (range the PHUNIT/ANUNIT scale)", "format")
    return r


def _u16(x: float) -> int:
    if not math.isfinite(x):
        return 0x8000
    r = round(x)
    if r > 65535:
        raise C37Error(f"magnitude {x:.6g} does not fit a 16-bit field", "format")
    return r


class _DataCodec:
    """One struct for a whole data frame of a configuration (common fields + every block)."""

    def __init__(self, cfg: ConfigFrame):
        self.blocks = [s._codec for s in cfg.stations]
        self.body = struct.Struct(">" + "".join(b.fmt for b in self.blocks))
        self.size = 14 + self.body.size + 2
        self.lens = [len(b.fmt) for b in self.blocks]
        if self.size > MAX_FRAME:
            raise C37Error(f"data frames of this configuration would be {self.size} bytes", "size")

    def pack(self, cfg: ConfigFrame, soc, fracsec, time_flags, blocks) -> bytes:
        if len(blocks) != len(self.blocks):
            raise C37Error(f"{len(blocks)} blocks for {len(self.blocks)} stations", "format")
        vals = []
        for codec, blk in zip(self.blocks, blocks):
            vals += codec.values(*blk)
        try:
            body = self.body.pack(*vals)
        except struct.error as exc:
            raise C37Error(f"data frame values do not fit their fields: {exc}", "format") from None
        raw = _HEAD.pack(SYNC_BYTE, DATA << 4 | cfg.version, self.size, cfg.idcode, soc,
                         time_flags << 24 | fracsec) + body
        return raw + struct.pack(">H", crc_ccitt(raw))

    def unpack(self, cfg: ConfigFrame, frame, version: int) -> tuple[PMUData, ...]:
        v = self.body.unpack_from(frame, 14)
        out, o = [], 0
        for codec, n in zip(self.blocks, self.lens):
            out.append(codec.decode(v[o:o + n], version))
            o += n
        return tuple(out)


@dataclass(frozen=True)
class DataArrays:
    """A data frame as arrays over the configuration's stations. Per station: ``stat`` (uint16),
    ``freq`` [Hz], ``dfreq`` [Hz/s]; every station's phasors [V, A] in ``phasors`` (station i's are
    ``phasors[ph_start[i]:ph_start[i + 1]]``), likewise ``analogs`` and ``digitals``."""

    head: FrameHead
    stat: np.ndarray
    phasors: np.ndarray
    freq: np.ndarray
    dfreq: np.ndarray
    analogs: np.ndarray
    digitals: np.ndarray


_W = {"u2": (">u2", 2), "i2": (">i2", 2), "f4": (">f4", 4)}


class ArrayCodec:
    """Data frames of one configuration packed and unpacked with array operations (no Python loop
    over stations): every word of the body has a byte position and a type (u2, i2, f4); a frame is
    gathered or scattered per type with one fancy index, and the format conversions (integer
    scales, polar/rectangular, FNOM deviation, the 0x8000 no-data code) are applied with masks.
    Same values as ``ConfigFrame.pack_data``/``unpack_data`` (tests check both ways)."""

    def __init__(self, cfg: "ConfigFrame"):
        self.cfg = cfg
        words: list[tuple[int, str]] = []        # (byte offset in the frame, type) of every word
        stat_w, ph0, ph1, fr_w, df_w, an_w, dg_w = [], [], [], [], [], [], []
        ph_rect, ph_float, ph_k, an_float, an_k, fr_float, fnom = [], [], [], [], [], [], []
        self.ph_start, self.an_start, self.dg_start = [0], [0], [0]
        o = 14

        def word(kind):
            nonlocal o
            words.append((o, kind))
            o += _W[kind][1]
            return len(words) - 1

        for st in cfg.stations:
            stat_w.append(word("u2"))
            pk = "f4" if st.phasor_float else "i2"
            for _cur, fac in st.phasor_units:
                ph0.append(word("f4" if st.phasor_float else ("u2" if st.polar else "i2")))
                ph1.append(word(pk))
                ph_rect.append(not st.polar)
                ph_float.append(st.phasor_float)
                ph_k.append(fac * 1e-5)
            fk = "f4" if st.freq_float else "i2"
            fr_w.append(word(fk))
            df_w.append(word(fk))
            fr_float.append(st.freq_float)
            fnom.append(float(st.fnom))
            for _kind, scale in st.analog_units:
                an_w.append(word("f4" if st.analog_float else "i2"))
                an_float.append(st.analog_float)
                an_k.append(float(scale))
            for _ in st.digital_units:
                dg_w.append(word("u2"))
            self.ph_start.append(len(ph0))
            self.an_start.append(len(an_w))
            self.dg_start.append(len(dg_w))
        self.size = o + 2
        kinds = np.array([k for _o, k in words])
        offs = np.array([o for o, _k in words], dtype=np.intp)
        self.groups = []
        for kind in ("u2", "i2", "f4"):
            sel = np.flatnonzero(kinds == kind)
            if sel.size:
                dt, w = _W[kind]
                self.groups.append((kind, np.dtype(dt), sel, (offs[sel][:, None] + np.arange(w)).ravel()))
        self.n_words = len(words)
        a = lambda x, dt=np.intp: np.asarray(x, dtype=dt)  # noqa: E731
        self.stat_w, self.ph0, self.ph1, self.fr_w, self.df_w = a(stat_w), a(ph0), a(ph1), a(fr_w), a(df_w)
        self.an_w, self.dg_w = a(an_w), a(dg_w)
        self.ph_rect, self.ph_float, self.ph_k = a(ph_rect, bool), a(ph_float, bool), a(ph_k, float)
        self.an_float, self.an_k = a(an_float, bool), a(an_k, float)
        self.fr_float, self.fnom = a(fr_float, bool), a(fnom, float)
        self.ph_int, self.an_int, self.fr_int = ~self.ph_float, ~self.an_float, ~self.fr_float
        self.stat_table = flags_table(cfg.version)

    # ------------------------------------------------------------------ decode
    def unpack(self, frame: bytes | memoryview, head: FrameHead | None = None) -> DataArrays:
        head = peek_head(frame) if head is None else head
        cfg = self.cfg
        if head.kind != DATA:
            raise C37Error(f"not a data frame ({FRAME_NAMES[head.kind]})", "type")
        if head.idcode != cfg.idcode:
            raise C37Error(f"data frame IDCODE {head.idcode}, configuration {cfg.idcode}", "idcode")
        if len(frame) != self.size:
            raise C37Error(f"data frame of {len(frame)} bytes, the configuration needs {self.size}", "config")
        buf = np.frombuffer(frame, dtype=np.uint8)
        W = np.empty(self.n_words)
        for _kind, dt, sel, idx in self.groups:
            W[sel] = buf[idx].view(dt)
        nan = math.nan
        c0, c1 = W[self.ph0], W[self.ph1]
        if self.ph_int.any():
            gap = self.ph_int & ((c1 == NO_DATA) | (self.ph_rect & (c0 == NO_DATA)))
            c0 = np.where(self.ph_int, c0 * self.ph_k, c0)
            c1 = np.where(self.ph_int & self.ph_rect, c1 * self.ph_k, c1)
            c1 = np.where(self.ph_int & ~self.ph_rect, c1 * 1e-4, c1)
            c0 = np.where(gap, nan, c0)
        polar = ~self.ph_rect
        ph = np.where(polar, c0 * np.cos(c1), c0) + 1j * np.where(polar, c0 * np.sin(c1), c1)
        f, df = W[self.fr_w], W[self.df_w]
        if self.fr_int.any():
            f = np.where(self.fr_int, np.where(f == NO_DATA, nan, self.fnom + f * 1e-3), f)
            df = np.where(self.fr_int, np.where(df == NO_DATA, nan, df * 0.01), df)
        an = W[self.an_w]
        if self.an_int.any():
            an = np.where(self.an_int, np.where(an == NO_DATA, nan, an * self.an_k), an)
        return DataArrays(head, W[self.stat_w].astype(np.uint16), ph, f, df, an, W[self.dg_w].astype(np.uint16))

    # ------------------------------------------------------------------ encode
    def pack(self, soc: int, fracsec: int, time_flags: int, stat, phasors, freq, dfreq, analogs=(), digitals=()) -> bytes:
        """A data frame from arrays laid out as ``DataArrays``'s."""
        W = np.empty(self.n_words)
        ph = np.asarray(phasors, dtype=complex)
        if ph.shape != self.ph0.shape:
            raise C37Error(f"{ph.size} phasors for {self.ph0.size}", "format")
        polar = ~self.ph_rect
        with np.errstate(invalid="ignore"):
            c0 = np.where(polar, np.abs(ph), ph.real)
            c1 = np.where(polar, np.angle(ph), ph.imag)
        if self.ph_int.any():
            with np.errstate(invalid="ignore", divide="ignore"):
                c0 = np.where(self.ph_int, c0 / self.ph_k, c0)
                c1 = np.where(self.ph_int, np.where(self.ph_rect, c1 / self.ph_k, c1 * 1e4), c1)
            # an absent phasor: the no-data code in both words (0x8000 in an unsigned magnitude too)
            c0 = np.where(self.ph_int & ~np.isfinite(c0), np.where(polar, 0x8000, NO_DATA), c0)
        W[self.ph0], W[self.ph1] = c0, c1
        f, df = np.asarray(freq, dtype=float), np.asarray(dfreq, dtype=float)
        if self.fr_int.any():
            f = np.where(self.fr_int, (f - self.fnom) * 1e3, f)
            df = np.where(self.fr_int, df * 100.0, df)
        W[self.fr_w], W[self.df_w] = f, df
        an = np.asarray(analogs, dtype=float)
        if an.shape != self.an_w.shape:
            raise C37Error(f"{an.size} analog values for {self.an_w.size}", "format")
        if self.an_int.any():
            with np.errstate(invalid="ignore", divide="ignore"):
                an = np.where(self.an_int, np.where(self.an_k != 0, an / np.where(self.an_k != 0, self.an_k, 1), an), an)
        W[self.an_w] = an
        W[self.stat_w] = np.asarray(stat)
        dg = np.asarray(digitals, dtype=float)
        if dg.shape != self.dg_w.shape:
            raise C37Error(f"{dg.size} digital words for {self.dg_w.size}", "format")
        W[self.dg_w] = dg
        buf = np.empty(self.size, dtype=np.uint8)
        for kind, dt, sel, idx in self.groups:
            v = W[sel]
            if kind != "f4":
                bad = ~np.isfinite(v)
                v = np.where(bad, NO_DATA if kind == "i2" else 0x8000, np.round(v))
                lo, hi = (-32768, 32767) if kind == "i2" else (0, 65535)
                if (v < lo).any() or (v > hi).any():
                    raise C37Error("a value does not fit its 16-bit field (range the PHUNIT/ANUNIT scale)", "format")
            buf[idx] = v.astype(dt).view(np.uint8)
        buf[:14] = np.frombuffer(_HEAD.pack(SYNC_BYTE, DATA << 4 | self.cfg.version, self.size, self.cfg.idcode,
                                            soc, time_flags << 24 | fracsec), dtype=np.uint8)
        raw = buf[:-2].tobytes()
        return raw + struct.pack(">H", crc_ccitt(raw))


def _name3(s: str, what: str) -> bytes:
    b = s.encode("ascii", "replace")
    if len(b) > 255:
        raise C37Error(f"{what} {s[:20]!r}... is longer than 255 characters", "format")
    return bytes([len(b)]) + b


def _pack_station3(s: StationConfig) -> bytes:
    """A station's block of CFG-3 (C37.118.2-2011 Table 10)."""
    names = [_name3(n, "channel name") for n in s.channel_names]
    out = [_name3(s.name, "station name"), struct.pack(">H", s.idcode), bytes(16),
           struct.pack(">HHHH", s.format_word, len(s.phasor_names), len(s.analog_names), len(s.digital_names)),
           *names]
    # PHSCALE: modification flags, type (bit 3: current; bits 2-0: 001 positive sequence), user
    # byte, scale [V or A per bit] and angle offset [rad] as float32
    out += [struct.pack(">HBBff", 0, 0x08 * cur | 0x01, 0, fac * 1e-5, 0.0) for cur, fac in s.phasor_units]
    out += [struct.pack(">ff", float(scale), 0.0) for _kind, scale in s.analog_units]
    out += [struct.pack(">HH", a, b) for a, b in s.digital_units]
    inf = float("inf")
    out.append(struct.pack(">fffcIIHH", inf, inf, inf, b"M", 0, 0, 1 if s.fnom == 50 else 0, s.cfgcnt))
    return b"".join(out)


class _Cursor:
    """Reads a configuration frame's fields in order, from after the common header to before the CRC."""

    def __init__(self, frame, what: str):
        self.mv, self.end, self.o, self.what = memoryview(frame), len(frame) - 2, 14, what

    def take(self, n: int) -> memoryview:
        if self.o + n > self.end:
            raise C37Error(f"{self.what} ends inside a field", "truncated")
        b = self.mv[self.o:self.o + n]
        self.o += n
        return b

    def done(self) -> None:
        """The frame must end with DATA_RATE."""
        if self.o != self.end:
            raise C37Error(f"{self.what} has {self.end - self.o} bytes after DATA_RATE", "size")


def _station(name, idc, fmt, names, nph, nan_, ndg, phu, anu, dgu, fnom_w, cfgcnt) -> StationConfig:
    """A station as read from CFG-1/2/3 (its names in frame order, its FORMAT and FNOM words)."""
    dn = names[nph + nan_:]
    return StationConfig(
        name=name, idcode=idc, phasor_names=tuple(names[:nph]), phasor_units=tuple(phu),
        analog_names=tuple(names[nph:nph + nan_]), analog_units=tuple(anu),
        digital_names=tuple(tuple(dn[16 * i:16 * i + 16]) for i in range(ndg)),
        digital_units=tuple(tuple(u) for u in dgu), polar=bool(fmt & 1), phasor_float=bool(fmt & 2),
        analog_float=bool(fmt & 4), freq_float=bool(fmt & 8), fnom=50 if fnom_w & 1 else 60, cfgcnt=cfgcnt)


def _unpack_config3(frame, head: FrameHead) -> ConfigFrame:
    cur = _Cursor(frame, "configuration frame 3")
    take = cur.take

    def name():
        (n,) = take(1)
        return bytes(take(n)).decode("ascii", "replace")

    cont, tb, npmu = struct.unpack(">HIH", take(8))
    if cont != 0:
        raise UnsupportedFrame(f"fragmented configuration frame 3 (CONT_IDX {cont})", "type")
    stations = []
    for _ in range(npmu):
        stn = name()
        (idc,) = struct.unpack(">H", take(2))
        take(16)                                         # G_PMU_ID
        fmt, nph, nan_, ndg = struct.unpack(">HHHH", take(8))
        names = [name() for _ in range(nph + nan_ + 16 * ndg)]
        phu = []
        for _ in range(nph):
            _mod, typ, _user, scale, offset = struct.unpack(">HBBff", take(12))
            fac = round(scale / 1e-5)
            if offset != 0.0 or (fmt & 2 == 0 and abs(fac * 1e-5 - scale) > 1e-6 * max(abs(scale), 1e-5)):
                raise UnsupportedFrame(f"station {stn!r}: phasor scale {scale} / angle offset {offset} "
                                       f"not expressible as a CFG-2 PHUNIT", "config")
            phu.append((bool(typ & 0x08), max(0, min(0xFFFFFF, fac))))
        anu = []
        for _ in range(nan_):
            scale, offset = struct.unpack(">ff", take(8))
            if offset != 0.0:
                raise UnsupportedFrame(f"station {stn!r}: analog offset {offset} is not supported", "config")
            anu.append((1, int(round(scale))))
        dgu = [struct.unpack(">HH", take(4)) for _ in range(ndg)]
        take(12 + 1 + 4 + 4)                             # WGS84 position, SVC_CLASS, WINDOW, GRP_DLY
        fnom_w, cfgcnt = struct.unpack(">HH", take(4))
        stations.append(_station(stn, idc, fmt, names, nph, nan_, ndg, phu, anu, dgu, fnom_w, cfgcnt))
    (rate,) = struct.unpack(">h", take(2))
    cur.done()
    return ConfigFrame(head.idcode, tuple(stations), tb & 0xFFFFFF, rate, CFG3, head.soc, head.fracsec,
                       head.time_flags, head.version)


def unpack_config(frame: bytes | memoryview, head: FrameHead | None = None) -> ConfigFrame:
    """Decode a whole CFG-1, CFG-2 or CFG-3 frame (CFG-3 within the limits of the module docstring)."""
    head = peek_head(frame) if head is None else head
    if head.kind == CFG3:
        try:
            return _unpack_config3(frame, head)
        except C37Error:
            raise
        except (struct.error, ValueError) as exc:
            raise C37Error(f"bad configuration frame 3: {exc}", "config") from None
    if head.kind not in (CFG1, CFG2):
        raise C37Error(f"not a configuration frame ({FRAME_NAMES[head.kind]})", "type")
    cur = _Cursor(frame, "configuration frame")
    take = cur.take
    tb, npmu = struct.unpack(">IH", take(6))
    time_base = tb & 0xFFFFFF
    stations = []
    try:
        for _ in range(npmu):
            name = bytes(take(16)).decode("ascii", "replace").rstrip(" \x00")
            idc, fmt, nph, nan_, ndg = struct.unpack(">HHHHH", take(10))
            names = [bytes(take(16)).decode("ascii", "replace").rstrip(" \x00") for _ in range(nph + nan_ + 16 * ndg)]
            phu = [struct.unpack(">I", take(4))[0] for _ in range(nph)]
            anu = []
            for _ in range(nan_):
                b = bytes(take(4))
                anu.append((b[0], int.from_bytes(b[1:], "big", signed=True)))
            dgu = [struct.unpack(">HH", take(4)) for _ in range(ndg)]
            fnom_w, cfgcnt = struct.unpack(">HH", take(4))
            stations.append(_station(name, idc, fmt, names, nph, nan_, ndg,
                                     [(bool(u >> 24 & 0xFF), u & 0xFFFFFF) for u in phu], anu, dgu, fnom_w, cfgcnt))
        (rate,) = struct.unpack(">h", take(2))
    except C37Error as exc:
        if exc.code in ("truncated",):
            raise
        raise C37Error(f"bad configuration: {exc}", "config") from None
    cur.done()
    return ConfigFrame(head.idcode, tuple(stations), time_base, rate, head.kind, head.soc, head.fracsec,
                       head.time_flags, head.version)


# ---------------------------------------------------------------------------------------- header, command
def pack_header(idcode: int, text: str, soc: int = 0, fracsec: int = 0, time_flags: int = 0,
                version: int = VERSION_2011) -> bytes:
    _check_id(idcode)
    return _pack_frame(HEADER, version, idcode, soc, fracsec, time_flags, text.encode("ascii", "replace"))


def unpack_header(frame: bytes | memoryview, head: FrameHead | None = None) -> str:
    head = peek_head(frame) if head is None else head
    if head.kind != HEADER:
        raise C37Error(f"not a header frame ({FRAME_NAMES[head.kind]})", "type")
    return bytes(frame[14:-2]).decode("ascii", "replace")


@dataclass(frozen=True)
class Command:
    head: FrameHead
    cmd: int
    extended: bytes = field(default=b"")


def pack_command(idcode: int, cmd: int, soc: int = 0, fracsec: int = 0, time_flags: int = 0,
                 extended: bytes = b"", version: int = VERSION_2011) -> bytes:
    _check_id(idcode)
    if not 0 <= cmd <= 0xFFFF:
        raise C37Error(f"command {cmd!r} is not a 16-bit word", "format")
    return _pack_frame(COMMAND, version, idcode, soc, fracsec, time_flags, struct.pack(">H", cmd) + bytes(extended))


def unpack_command(frame: bytes | memoryview, head: FrameHead | None = None) -> Command:
    head = peek_head(frame) if head is None else head
    if head.kind != COMMAND:
        raise C37Error(f"not a command frame ({FRAME_NAMES[head.kind]})", "type")
    if len(frame) < 18:
        raise C37Error("command frame without CMD", "truncated")
    return Command(head, frame[14] << 8 | frame[15], bytes(frame[16:-2]))


# ---------------------------------------------------------------------------------------- splitter
class FrameSplitter:
    """Whole, CRC-checked frames out of a byte stream, whatever the chunking (a frame split over
    several ``feed`` calls, several frames in one, garbage in between).

    ``feed(data)`` returns the frames completed by ``data`` as ``bytes``. Bytes that cannot start a
    frame are skipped (``skipped``); a candidate whose FRAMESIZE is below 16 or above ``max_size``
    is skipped (``oversize``, resync at the next byte), one whose CRC fails too (``crc``). Memory:
    at most ``max_size`` bytes are held. ``reset()`` drops a partial frame (counted ``truncated``),
    for datagram transports and reconnects."""

    def __init__(self, max_size: int = MAX_FRAME):
        if not MIN_FRAME <= max_size <= MAX_FRAME:
            raise ValueError(f"max_size must be in {MIN_FRAME}..{MAX_FRAME}, got {max_size!r}")
        self.max_size = max_size
        self.buf = bytearray()
        self.frames = self.skipped = self.crc = self.oversize = self.truncated = 0

    def reset(self) -> None:
        if self.buf:
            self.truncated += 1
            self.buf.clear()

    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "skipped_bytes": self.skipped, "bad_crc": self.crc,
                "oversize": self.oversize, "truncated": self.truncated}

    def feed(self, data: bytes | bytearray | memoryview) -> list[bytes]:
        buf = self.buf
        buf += data
        out = []
        i, n = 0, len(buf)
        while True:
            j = buf.find(b"\xaa", i)
            if j < 0:
                self.skipped += n - i
                i = n
                break
            self.skipped += j - i
            i = j
            if n - i < 4:
                break
            tv = buf[i + 1]
            if tv & 0x80 or (tv >> 4) not in FRAME_NAMES or (tv & 0x0F) not in (1, 2, 3):
                self.skipped += 1
                i += 1
                continue
            size = buf[i + 2] << 8 | buf[i + 3]
            if size < MIN_FRAME or size > self.max_size:
                self.oversize += 1
                self.skipped += 1
                i += 1
                continue
            if n - i < size:
                # incomplete: wait, unless a whole valid frame starts later in the buffer (then the
                # candidate was a false SYNC: a corrupt FRAMESIZE must not stall the stream)
                j = self._later_frame(buf, i + 1, n)
                if j is None:
                    break
                self.skipped += j - i
                self.oversize += 1
                i = j
                continue
            end = i + size
            if binascii.crc_hqx(memoryview(buf)[i:end - 2], 0xFFFF) != (buf[end - 2] << 8 | buf[end - 1]):
                self.crc += 1
                self.skipped += 1
                i += 1
                continue
            out.append(bytes(buf[i:end]))
            self.frames += 1
            i = end
        if i:
            del buf[:i]
        return out

    def _later_frame(self, buf: bytearray, i: int, n: int) -> int | None:
        """Start of the first whole CRC-valid frame in buf[i:n], or None."""
        mv = memoryview(buf)
        while True:
            j = buf.find(b"\xaa", i, n)
            if j < 0 or n - j < MIN_FRAME:
                return None
            tv = buf[j + 1]
            size = buf[j + 2] << 8 | buf[j + 3]
            if (not tv & 0x80 and (tv >> 4) in FRAME_NAMES and (tv & 0x0F) in (1, 2, 3)
                    and MIN_FRAME <= size <= min(self.max_size, n - j)
                    and binascii.crc_hqx(mv[j:j + size - 2], 0xFFFF) == (buf[j + size - 2] << 8 | buf[j + size - 1])):
                return j
            i = j + 1
