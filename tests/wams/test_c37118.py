"""C37.118.2 codec against facts of the standard: the example frames of its annex (configuration 2,
data and command frames of "Station A", IDCODE 7734, as printed there, SYNC version 1), the
CRC-CCITT check value, the STAT bit layout; plus round trips and the frame splitter's resync."""
from __future__ import annotations

import math
import random

import pytest

from wams import c37118 as c
from wams.pmu import FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED

# --- the annex's example frames (bytes of the standard) -------------------------------------------
ANNEX_CFG2 = bytes.fromhex(
    "aa3101c61e36448527f056071098000f4240000153746174696f6e2041202020"
    "202020201e360004000400030001564120202020202020202020202020205642"
    "2020202020202020202020202020564320202020202020202020202020204931"
    "2020202020202020202020202020414e414c4f4731202020202020202020414e"
    "414c4f4732202020202020202020414e414c4f47332020202020202020204252"
    "45414b4552203120535441545553425245414b45522032205354415455534252"
    "45414b4552203320535441545553425245414b45522034205354415455534252"
    "45414b4552203520535441545553425245414b45522036205354415455534252"
    "45414b4552203720535441545553425245414b45522038205354415455534252"
    "45414b4552203920535441545553425245414b45522041205354415455534252"
    "45414b4552204220535441545553425245414b45522043205354415455534252"
    "45414b4552204420535441545553425245414b45522045205354415455534252"
    "45414b4552204620535441545553425245414b4552204720535441545553000d"
    "f847000df847000df8470100b2d00000000101000001020000010000ffff0000"
    "0016001ed5d1")
ANNEX_DATA = bytes.fromhex(
    "aa0100341e3644853600000041b10000392b0000e36ace7ce36a318304440000"
    "09c4000042c80000447a0000461c40003c12d43f")
ANNEX_CMD_ON = bytes.fromhex("aa4100121e36448560300f0bbfd00002ce00")

BREAKERS = tuple(f"BREAKER {x} STATUS" for x in "123456789ABCDEFG")
VFAC, IFAC = 915527, 45776


def annex_station() -> c.StationConfig:
    return c.StationConfig(
        name="Station A", idcode=7734, phasor_names=("VA", "VB", "VC", "I1"),
        phasor_units=((False, VFAC), (False, VFAC), (False, VFAC), (True, IFAC)),
        analog_names=("ANALOG1", "ANALOG2", "ANALOG3"), analog_units=((0, 1), (1, 1), (2, 1)),
        digital_names=(BREAKERS,), digital_units=((0x0000, 0xFFFF),),
        polar=False, phasor_float=False, analog_float=True, freq_float=False, fnom=60, cfgcnt=22)


def annex_cfg() -> c.ConfigFrame:
    return c.ConfigFrame(7734, (annex_station(),), time_base=1_000_000, data_rate=30, kind=c.CFG2,
                         soc=1149577200, fracsec=463000, time_flags=0x56, version=c.VERSION_2005)


def test_crc_ccitt_check_value():
    # CRC-16/CCITT-FALSE check value (poly 0x1021, init 0xFFFF) of "123456789"
    assert c.crc_ccitt(b"123456789") == 0x29B1


def test_annex_cfg2_bytes_both_ways():
    assert annex_cfg().pack() == ANNEX_CFG2
    cfg = c.unpack_config(ANNEX_CFG2)
    assert cfg == annex_cfg()
    assert cfg.data_frame_size == len(ANNEX_DATA) == 52
    assert cfg.period == pytest.approx(1 / 30)


def annex_blocks():
    v = [complex(14635, 0), complex(-7318, -12676), complex(-7318, 12675)]
    ph = tuple(z * VFAC * 1e-5 for z in v) + (complex(1092, 0) * IFAC * 1e-5,)
    return [(0x0000, ph, 62.5, 0.0, (100.0, 1000.0, 10000.0), (0x3C12,))]


def test_annex_data_frame_bytes_both_ways():
    cfg = annex_cfg()
    assert cfg.pack_data(1149580800, 16817, annex_blocks()) == ANNEX_DATA
    df = cfg.unpack_data(ANNEX_DATA)
    assert (df.head.idcode, df.head.soc, df.head.fracsec) == (7734, 1149580800, 16817)
    assert df.head.time(cfg.time_base) == pytest.approx(1149580800.016817)
    (b,) = df.blocks
    want = annex_blocks()[0]
    assert b.stat == 0 and b.flags == 0
    for z, w in zip(b.phasors, want[1]):
        assert z == pytest.approx(w, abs=1e-9)
    assert b.freq == pytest.approx(62.5) and b.dfreq == 0.0
    assert b.analogs == (100.0, 1000.0, 10000.0) and b.digitals == (0x3C12,)


def test_annex_command_frame():
    raw = c.pack_command(7734, c.CMD_DATA_ON, soc=1149591600, fracsec=770000, time_flags=0x0F,
                         version=c.VERSION_2005)
    assert raw == ANNEX_CMD_ON
    cmd = c.unpack_command(ANNEX_CMD_ON)
    assert cmd.cmd == c.CMD_DATA_ON and cmd.head.idcode == 7734 and cmd.head.message_time_quality == 0xF


def test_header_round_trip():
    raw = c.pack_header(17, "gridmpc paper70: 36 PMUs", soc=1_700_000_000, fracsec=5)
    assert c.peek_head(raw).kind == c.HEADER
    assert c.unpack_header(raw) == "gridmpc paper70: 36 PMUs"


def _station(polar, pf, af, ff, name="S1", idcode=11):
    return c.StationConfig(name=name, idcode=idcode, phasor_names=("V", "I1-2"),
                           phasor_units=((False, 911800), (True, 15318)),
                           analog_names=("SPEED",), analog_units=((1, 1),), polar=polar, phasor_float=pf,
                           analog_float=af, freq_float=ff)


@pytest.mark.parametrize("polar", [False, True])
@pytest.mark.parametrize("pf", [False, True])
@pytest.mark.parametrize("ff", [False, True])
def test_round_trip_every_format(polar, pf, ff):
    st = _station(polar, pf, ff, ff)
    cfg = c.ConfigFrame(1, (st, _station(not polar, pf, ff, ff, "S2", 12)), data_rate=60)
    assert c.unpack_config(cfg.pack()) == cfg
    V, I = 199186.0 * complex(math.cos(0.3), math.sin(0.3)), 1200.0 * complex(math.cos(-0.2), math.sin(-0.2))
    blk = (0, (V, I), 59.987, -0.42, (12.0,), ())
    raw = cfg.pack_data(1_700_000_000, 16667, [blk, blk])
    assert len(raw) == cfg.data_frame_size
    for b in cfg.unpack_data(raw).blocks:
        # integer phasors: half a bit (9.118 V, 0.153 A); polar integer angle: 0.5e-4 rad
        tv = 1e-6 * abs(V) if pf else (9.2 if not polar else 0.5e-4 * abs(V) + 9.2)
        ti = 1e-6 * abs(I) if pf else (0.16 if not polar else 0.5e-4 * abs(I) + 0.16)
        assert abs(b.phasors[0] - V) <= tv and abs(b.phasors[1] - I) <= ti
        assert b.freq == pytest.approx(59.987, abs=1e-5 if ff else 5e-4)
        assert b.dfreq == pytest.approx(-0.42, abs=1e-6 if ff else 5e-3)
        assert b.analogs[0] == 12.0


def test_missing_values_are_nan_and_0x8000():
    cfg = c.ConfigFrame(1, (_station(False, False, False, False),))
    nan = complex(math.nan, math.nan)
    raw = cfg.pack_data(0, 0, [(c.STAT_ERR_ABSENT, (nan, nan), math.nan, math.nan, (math.nan,), ())])
    assert raw[16:18] == b"\x80\x00"           # first phasor's real part: the no-data code
    (b,) = cfg.unpack_data(raw).blocks
    assert math.isnan(b.phasors[0].real) and math.isnan(b.freq) and math.isnan(b.analogs[0])
    assert b.flags == FLAG_INVALID


def test_integer_overflow_is_an_error_not_a_wrap():
    cfg = c.ConfigFrame(1, (_station(False, False, False, False),))
    with pytest.raises(c.C37Error) as e:
        cfg.pack_data(0, 0, [(0, (complex(1e9, 0), 0j), 60.0, 0.0, (0.0,), ())])
    assert e.value.code == "format"


# --- STAT: the bit layout of C37.118.2-2011 Table 7 ------------------------------------------------
def test_stat_bits_to_flags():
    f = c.stat_to_flags
    assert f(0x0000) == 0
    assert f(0x8000) == f(0x4000) == f(0xC000) == FLAG_INVALID          # data error 01/10/11
    assert f(0x2000) == FLAG_TIME_UNLOCKED                              # PMU sync lost
    assert f(0x1000) == FLAG_TIME_UNLOCKED                              # sorted by arrival
    assert f(0x0010) == f(0x0030) == FLAG_TIME_UNLOCKED                 # unlocked > 10 s
    assert f(7 << 6) == FLAG_TIME_UNLOCKED and f(6 << 6) == 0           # time quality unknown / < 10 ms
    assert f(0x0200) == FLAG_STALE                                      # data modified
    assert f(0x0800) == f(0x0400) == f(0x000F) == 0                     # trigger, cfg change, reason
    assert f(0x0200, c.VERSION_2005) == 0 and f(7 << 6, c.VERSION_2005) == 0   # reserved in 2005


@pytest.mark.parametrize("version", [c.VERSION_2005, c.VERSION_2011])
def test_flags_table_is_stat_to_flags(version):
    t = c.flags_table(version)
    assert all(t[x] == c.stat_to_flags(x, version) for x in range(0, 65536, 7))


@pytest.mark.parametrize("flags", range(8))
def test_flags_stat_round_trip(flags):
    assert c.stat_to_flags(c.flags_to_stat(flags)) == flags
    assert c.stat_to_flags(c.flags_to_stat(flags, absent=True)) & FLAG_INVALID


def test_split_time():
    assert c.split_time(1_700_000_000 + 0.02, 1_000_000) == (1_700_000_000, 20000)
    assert c.split_time(9.9999999, 1_000_000) == (10, 0)


# --- the splitter -----------------------------------------------------------------------------------
def test_splitter_any_chunking_and_garbage():
    frames = [ANNEX_CFG2, ANNEX_DATA, ANNEX_CMD_ON, ANNEX_DATA]
    junk = b"\xaa\x01\x00\x10garbage\xaa\xaa\x00"
    stream = junk + frames[0] + frames[1] + b"xyz" + frames[2] + junk + frames[3]
    rng = random.Random(5)
    for trial in range(20):
        sp = c.FrameSplitter()
        got, i = [], 0
        while i < len(stream):
            n = 1 if trial == 0 else rng.randint(1, 300)
            got += sp.feed(stream[i:i + n])
            i += n
        assert got == frames
        assert sp.frames == 4 and sp.skipped > 0


def test_splitter_corrupt_crc_and_oversize_resync():
    bad = bytearray(ANNEX_DATA)
    bad[20] ^= 0xFF
    sp = c.FrameSplitter(max_size=1000)
    # a bad-CRC frame, an oversize FRAMESIZE, then good frames: only the good ones come out
    huge = b"\xaa\x31\xff\xff" + bytes(40)
    assert sp.feed(bytes(bad) + huge + ANNEX_DATA + ANNEX_CFG2) == [ANNEX_DATA, ANNEX_CFG2]
    assert sp.crc == 1 and sp.oversize >= 1


def test_splitter_false_sync_with_a_huge_size_does_not_stall():
    sp = c.FrameSplitter()
    assert sp.feed(b"\xaa\x01\xff\xff" + bytes(20) + ANNEX_DATA) == [ANNEX_DATA]
    assert sp.feed(ANNEX_CMD_ON) == [ANNEX_CMD_ON]


def test_splitter_holds_a_partial_frame_and_reset_counts_it():
    sp = c.FrameSplitter()
    assert sp.feed(ANNEX_DATA[:30]) == []
    assert sp.feed(ANNEX_DATA[30:]) == [ANNEX_DATA]
    sp.feed(ANNEX_DATA[:10])
    sp.reset()
    assert sp.truncated == 1 and sp.feed(ANNEX_DATA) == [ANNEX_DATA]


@pytest.mark.parametrize("cut", [0, 1, 5, 15, 51])
def test_truncated_or_corrupt_frames_raise_coded_errors(cut):
    with pytest.raises(c.C37Error) as e:
        annex_cfg().unpack_data(ANNEX_DATA[:cut])
    assert e.value.code in ("truncated", "sync")
    bad = bytearray(ANNEX_DATA)
    bad[-1] ^= 1
    with pytest.raises(c.C37Error) as e:
        c.peek_head(bytes(bad))
    assert e.value.code == "crc"


def test_data_frame_of_another_idcode_is_refused():
    cfg = annex_cfg()
    other = c.ConfigFrame(7735, cfg.stations, cfg.time_base, cfg.data_rate)
    with pytest.raises(c.C37Error) as e:
        other.unpack_data(ANNEX_DATA)
    assert e.value.code == "idcode"


def test_cfg3_round_trip_and_limits():
    cfg = c.ConfigFrame(5, (_station(False, False, True, False), _station(True, True, True, True, "S2", 12)),
                        data_rate=60, kind=c.CFG3, soc=1_700_000_000, fracsec=5)
    raw = cfg.pack()
    assert c.peek_head(raw).kind == c.CFG3
    back = c.unpack_config(raw)
    assert back == cfg and back.data_frame_size == cfg.with_kind(c.CFG2).data_frame_size
    # the annex configuration, written as CFG-3 and read back, describes the annex data frame
    a3 = c.unpack_config(annex_cfg().with_kind(c.CFG3).pack())
    assert a3.unpack_data(ANNEX_DATA).blocks == annex_cfg().unpack_data(ANNEX_DATA).blocks
    assert [s.phasor_units for s in a3.stations] == [s.phasor_units for s in annex_cfg().stations]
    fragmented = bytearray(raw)
    fragmented[14:16] = b"\x00\x01"
    body = bytes(fragmented[:-2])
    with pytest.raises(c.UnsupportedFrame):
        c.unpack_config(body + c.crc_ccitt(body).to_bytes(2, "big"))
    with pytest.raises(c.C37Error) as e:
        c.unpack_config(c._pack_frame(c.CFG3, 2, 5, 0, 0, 0, b"\x00" * 10))
    assert e.value.code in ("truncated", "config")      # no station / ends inside a field


# --- the vectorized codec: the same bytes and values as the per-station one -------------------------
def test_array_codec_on_the_annex_frame():
    cfg = annex_cfg()
    a = cfg.arrays.unpack(ANNEX_DATA)
    (b,) = cfg.unpack_data(ANNEX_DATA).blocks
    assert a.stat.tolist() == [b.stat] and a.freq.tolist() == [b.freq] and a.dfreq.tolist() == [b.dfreq]
    assert a.phasors.tolist() == pytest.approx(list(b.phasors)) and a.analogs.tolist() == list(b.analogs)
    assert a.digitals.tolist() == [0x3C12]
    assert cfg.arrays.pack(1149580800, 16817, 0, a.stat, a.phasors, a.freq, a.dfreq, a.analogs, a.digitals) == ANNEX_DATA


@pytest.mark.parametrize("polar", [False, True])
@pytest.mark.parametrize("pf", [False, True])
@pytest.mark.parametrize("ff", [False, True])
@pytest.mark.parametrize("af", [False, True])
def test_array_codec_equals_the_struct_codec(polar, pf, ff, af):
    st1 = _station(polar, pf, af, ff)
    st2 = _station(not polar, not pf, af, not ff, "S2", 12)     # mixed formats in one frame
    cfg = c.ConfigFrame(1, (st1, st2), data_rate=60)
    nan = complex(math.nan, math.nan)
    V, I = 199186.0 * complex(math.cos(2.9), math.sin(2.9)), 1200.0 * complex(math.cos(-0.2), math.sin(-0.2))
    blocks = [(0x0200, (V, I), 59.987, -0.42, (12.0,), ()), (c.STAT_ERR_ABSENT, (nan, nan), math.nan, math.nan, (math.nan,), ())]
    raw = cfg.pack_data(1_700_000_000, 16667, blocks, 0x0F)
    ph = [z for b in blocks for z in b[1]]
    got = cfg.arrays.pack(1_700_000_000, 16667, 0x0F, [b[0] for b in blocks], ph, [b[2] for b in blocks],
                          [b[3] for b in blocks], [b[4][0] for b in blocks])
    assert got == raw
    a = cfg.arrays.unpack(raw)
    ref = cfg.unpack_data(raw).blocks
    assert a.stat.tolist() == [b.stat for b in ref]
    for x, y in zip(a.phasors.tolist(), [z for b in ref for z in b.phasors]):
        assert (math.isnan(x.real) and math.isnan(y.real)) or x == pytest.approx(y, rel=1e-12, abs=1e-9)
    assert a.freq.tolist()[0] == pytest.approx(ref[0].freq) and math.isnan(a.freq[1]) == math.isnan(ref[1].freq)
    assert cfg.arrays.stat_table[0x0200] == FLAG_STALE
