"""The project's PMU readings through C37.118.2 data frames and back: values to the format's
precision, flags through STAT, absent PMUs, time stamps, out-of-order frames, name/IDCODE mapping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from wams import c37118 as c
from wams import c37118_map as cm
from wams.c37118_map import GEN_KEYS, StreamDecoder, StreamEncoder, StreamSettings, default_idcodes, make_reading
from wams.pmu import FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED, PMUConfig

PMUS = [PMUConfig("G1", "A1", 30, gen=1), PMUConfig("B1", "A1", 1, lines=((1, 2), (1, 47))),
        PMUConfig("B2", "A2", 2, lines=((2, 1),))]
EPOCH = 1_700_000_000


def readings(t, flags=0):
    out = []
    for k, cfg in enumerate(PMUS):
        V = (1.02 - 0.01 * k) * complex(math.cos(0.3 * k - 0.2), math.sin(0.3 * k - 0.2))
        S = [complex(5.1 - k, -0.7 + 0.1 * j) for j in range(len(cfg.lines))]
        out.append(make_reading(cfg, t, V, S, gen=(1.0003, 0.8), freq=60.012 - 0.001 * k, rocof=-0.05 * k,
                                flags=flags))
    return out


def codec(**kw):
    st = StreamSettings(idcode=7, epoch=EPOCH, rate=50, **kw)
    ids = default_idcodes(PMUS)
    enc = StreamEncoder(PMUS, ids, st)
    dec = StreamDecoder(c.unpack_config(enc.config_frame()), PMUS, ids, st)
    return enc, dec


@pytest.mark.parametrize("floats,polar,tol_v,tol_s,tol_f", [
    (True, True, 1e-6, 1e-5, 1e-5), (True, False, 1e-6, 1e-5, 1e-5),
    # 16-bit words: 1.5 pu / 32767 per bit on V, 30 pu / 32767 on I; FREQ in mHz, DFREQ in 0.01 Hz/s
    (False, False, 5e-5, 3e-3, 5e-4), (False, True, 1e-4, 3e-3, 5e-4)])
def test_values_to_format_precision(floats, polar, tol_v, tol_s, tol_f):
    enc, dec = codec(floats=floats, polar=polar)
    rs = readings(2.34)
    t, got = dec.decode(enc.data_frame(2.34, rs))
    assert t == pytest.approx(2.34, abs=1e-12)
    assert [g.pmu_id for g in got] == ["G1", "B1", "B2"]
    for r, g in zip(rs, got):
        assert (g.area, g.bus, g.line_ids, g.flags) == (r.area, r.bus, r.line_ids, 0)
        assert abs(g.phasor - r.phasor) < tol_v
        assert np.allclose(g.p, r.p, atol=tol_s) and np.allclose(g.q, r.q, atol=tol_s)
        assert g.freq == pytest.approx(r.freq, abs=tol_f) and g.rocof == pytest.approx(r.rocof, abs=0.006)
        g1, g2 = (getattr(g, k) for k in GEN_KEYS)
        if getattr(r, GEN_KEYS[0]) is None:
            assert g1 is None and g2 is None
        else:
            assert g1 == pytest.approx(getattr(r, GEN_KEYS[0]), abs=tol_s) and g2 == pytest.approx(0.8, abs=tol_s)


def test_engineering_units_in_the_stream():
    enc, _ = codec()
    df = enc.cfg.unpack_data(enc.data_frame(0.0, readings(0.0)))
    v = df.blocks[0].phasors[0]
    assert abs(v) == pytest.approx(1.02 * 345e3 / math.sqrt(3), rel=1e-6)      # volts, phase to neutral
    assert df.blocks[0].freq == pytest.approx(60.012, abs=1e-5)                 # actual Hz, not a deviation
    (s,) = [s for s in enc.cfg.stations if s.name == "B1"]
    assert s.phasor_names == ("V", "I1-2", "I1-47") and [u[0] for u in s.phasor_units] == [False, True, True]


@pytest.mark.parametrize("flags", [FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED, FLAG_STALE | FLAG_TIME_UNLOCKED])
def test_flags_travel_through_stat(flags):
    enc, dec = codec()
    _, got = dec.decode(enc.data_frame(1.0, readings(1.0, flags)))
    assert {g.flags for g in got} == {flags}
    if flags & FLAG_INVALID:       # placeholders, as the project sends an invalid reading
        assert all(g.vm == 0.0 and np.all(g.p == 0) for g in got)


def test_absent_pmu_gives_no_reading_and_order_is_enforced():
    enc, dec = codec()
    rs = readings(0.5)
    _, got = dec.decode(enc.data_frame(0.5, rs[:2]))
    assert [g.pmu_id for g in got] == ["G1", "B1"] and dec.counters["absent"] == 1
    _, again = dec.decode(enc.data_frame(0.48, readings(0.48)))     # older than the last: dropped
    assert [g.pmu_id for g in again] == ["B2"] and dec.counters["out_of_order"] == 2


def test_sixty_frames_per_second_stamps_snap_to_the_grid():
    st = StreamSettings(idcode=7, epoch=EPOCH, rate=60)
    ids = default_idcodes(PMUS)
    enc = StreamEncoder(PMUS, ids, st)
    dec = StreamDecoder(enc.cfg, PMUS, ids, st)
    for k in (1, 7, 59, 61, 600):
        t, _ = dec.decode(enc.data_frame(k / 60, readings(k / 60)))
        assert t == k / 60


def test_mapping_by_station_name_when_idcodes_differ():
    enc, _ = codec()
    dec = StreamDecoder(enc.cfg, PMUS, {}, enc.st)
    _, got = dec.decode(enc.data_frame(0.1, readings(0.1)))
    assert len(got) == 3
    dec2 = StreamDecoder(enc.cfg, PMUS[:1], {}, enc.st)
    assert len(dec2.unmapped) == 2


def test_rate_must_be_whole():
    with pytest.raises(ValueError):
        StreamSettings(rate=12.5)


@pytest.mark.parametrize("floats,polar", [(True, True), (True, False), (False, False), (False, True)])
def test_array_encoder_equals_the_block_reference(floats, polar):
    enc, _ = codec(floats=floats, polar=polar)
    for k, (sub, flags) in enumerate([(slice(None), 0), (slice(0, 2), 0), (slice(1, None), FLAG_INVALID),
                                      (slice(None), FLAG_STALE | FLAG_TIME_UNLOCKED)]):
        rs = readings(0.1 * k, flags)[sub]
        assert enc.data_frame(0.1 * k, rs) == enc.data_frame_blocks(0.1 * k, rs)


@pytest.mark.parametrize("gen_output", [False, True])
def test_generator_pmus_in_either_reading_schema(monkeypatch, gen_output):
    """A generator PMU's unit: a current phasor "IG" when readings carry the unit's output
    (gen_p, gen_q), two analogs when they carry the plant's rotor speed and angle."""
    monkeypatch.setattr(cm, "GEN_OUTPUT", gen_output)
    monkeypatch.setattr(cm, "GEN_KEYS", ("gen_p", "gen_q") if gen_output else ("gen_speed", "gen_angle"))
    enc, dec = codec()
    st = enc.cfg.stations[0]
    if gen_output:
        assert st.phasor_names == ("V", "IG") and st.phasor_units[1][0] and st.analog_names == ()
    else:
        assert st.phasor_names == ("V",) and st.analog_names == ("SPEED", "ANGLE")
    rs = readings(0.2)
    raw = enc.data_frame(0.2, rs)
    assert raw == enc.data_frame_blocks(0.2, rs)
    _, got = dec.decode(raw)
    k1, k2 = cm.GEN_KEYS
    assert getattr(got[0], k1) == pytest.approx(1.0003, rel=1e-6) and getattr(got[0], k2) == pytest.approx(0.8, rel=1e-6)
    assert getattr(got[1], k1) is None
