"""Message classes: round trip of every type, construction-time validation, equality, layout hash."""
import dataclasses
import math

import msgpack
import numpy as np
import pytest

from bus_samples import gen_frame, make_samples, pmu_frame
from bus_schemas import (MESSAGE_TYPES, AreaState, ClockTick, ControlCommand, FaultAck, FaultCommand,
                         MeasurementSet, Message, PMUBatch, PMUFrame, SchemaError, Status, decode, layout_hash)

SAMPLES = make_samples()
S_CMD = SAMPLES["cmd"]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_every_field(name):
    msg = SAMPLES[name]
    out = decode(msg.pack())
    assert type(out) is type(msg)
    assert out == msg
    for f in dataclasses.fields(msg):
        a, b = getattr(msg, f.name), getattr(out, f.name)
        if isinstance(a, np.ndarray):
            assert isinstance(b, np.ndarray) and b.dtype == np.float64 and b.ndim == 1
            np.testing.assert_array_equal(a, b)
            assert b.flags.writeable and b.flags.c_contiguous
            if b.size:
                b[0] = 42.0   # really writeable
        else:
            assert type(a) is type(b), f.name
            assert a == b, f.name


def test_every_type_is_sampled_and_tagged():
    assert {type(m) for m in SAMPLES.values()} == set(MESSAGE_TYPES.values())
    assert len(MESSAGE_TYPES) == 13
    for tag, cls in MESSAGE_TYPES.items():
        # version 2: the frames of sets and batches travel as columns; the state carries lines_out;
        # the frame carries the unit output (gen_p, gen_q) instead of rotor speed and angle (3 for sets)
        version = {"mset": 3, "pmub": 3, "state": 2, "pmu": 2}.get(tag, 1)
        assert cls.TYPE == tag and cls.SCHEMA == version



def test_state_snapshot_may_be_empty():
    """With the own state estimated from PMUs and the boundary estimator a snapshot carries only the
    topology: an empty x (and y) round-trips."""
    from bus_schemas import decode, layout_hash

    s = AreaState(sender="plant", seq=0, t_meas=0.5, t_send=0.5, area="A1", x=np.zeros(0), layout=layout_hash([]),
                  lines_out=("L3",))
    back = decode(s.pack())
    assert back == s and back.x.size == 0 and back.y.size == 0


def test_nested_frames_round_trip_with_arrays():
    ms = decode(SAMPLES["mset"].pack())
    assert isinstance(ms.frames, tuple) and all(isinstance(f, PMUFrame) for f in ms.frames)
    np.testing.assert_array_equal(ms.frames[0].p, [2.5, -1.25, 0.75])
    assert ms.frames[1].gen_p == 6.5003 and ms.missing == ("B9",)


def test_equality_detects_any_change():
    msg = SAMPLES["pmu"]
    assert msg == pmu_frame()
    assert msg != pmu_frame(p=np.array([2.5, -1.25, 0.76]))
    assert msg != pmu_frame(seq=8)
    assert msg != SAMPLES["cmd"]
    with pytest.raises(TypeError):
        hash(msg)


def test_normalisation_on_construction():
    f = pmu_frame(t_meas=1, seq=np.int64(7), line_ids=["1-2"], p=[1], q=np.array([3], np.int32),
                  vm=np.float32(1.0))
    assert type(f.t_meas) is float and type(f.seq) is int and type(f.vm) is float
    assert f.line_ids == ("1-2",)
    assert f.p.dtype == np.float64 and f.q.dtype == np.float64 and f.q[0] == 3.0
    fc = FaultCommand(sender="injector", seq=0, t_meas=0, t_send=0, fault_id="x", kind="trip_line",
                      params={"line": [1, 2]})
    assert fc.params == {"line": (1, 2)} and decode(fc.pack()).params == {"line": (1, 2)}


def test_float64_array_is_not_copied_but_others_are():
    p = np.array([1.0, 2.0, 3.0])
    f = pmu_frame(p=p)
    assert f.p is p
    q32 = np.array([1.0, 2.0, 3.0], np.float32)
    assert pmu_frame(q=q32).q is not q32


def test_frozen_and_replace_revalidates():
    f = SAMPLES["pmu"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.vm = 2.0  # type: ignore[misc]
    assert dataclasses.replace(f, vm=0.0).vm == 0.0
    with pytest.raises(SchemaError, match="vm"):
        dataclasses.replace(f, vm=-1.0)


def test_base_message_is_abstract():
    with pytest.raises(TypeError, match="abstract"):
        Message(sender="plant", seq=0, t_meas=0.0, t_send=0.0)


def test_keyword_only_construction():
    with pytest.raises(TypeError):
        ClockTick("launcher", 0, 0.0, 0.0, 1, 0.01)  # type: ignore[misc]


# --------------------------------------------------------------- construction-time validation
CTOR_CASES = [
    (lambda: pmu_frame(vm=float("nan")), "PMUFrame.vm: NaN", "nan"),
    (lambda: pmu_frame(p=np.array([1.0, np.nan, 0.0])), "PMUFrame.p: NaN at index 1", "nan"),
    (lambda: pmu_frame(q=np.array([1.0, 0.0, np.inf])), "PMUFrame.q: inf at index 2", "nonfinite"),
    (lambda: pmu_frame(t_send=float("-inf")), "PMUFrame.t_send: -inf", "nonfinite"),
    (lambda: pmu_frame(p=np.zeros(2)), r"PMUFrame.p: 2 values for 3 line_ids", "shape"),
    (lambda: pmu_frame(p=np.zeros((3, 1))), "must be 1-D", "array"),
    (lambda: pmu_frame(p=np.array([True, False, True])), "not real", "type"),
    (lambda: pmu_frame(p=np.zeros(3, complex)), "not real", "type"),
    (lambda: pmu_frame(p=[1.0, "2", 3.0]), r"PMUFrame.p\[1\]: expected a number", "type"),
    (lambda: pmu_frame(bus=True), "expected an int, got bool", "type"),
    (lambda: pmu_frame(bus=1.0), "expected an int, got float", "type"),
    (lambda: pmu_frame(vm=True), "expected a number, got bool", "type"),
    (lambda: pmu_frame(bus=0), r"PMUFrame.bus: 0 out of range", "range"),
    (lambda: pmu_frame(seq=-1), r"PMUFrame.seq: -1 out of range", "range"),
    (lambda: pmu_frame(freq=0.0), "must be > 0", "range"),
    (lambda: pmu_frame(area="A/1"), "bad id", "name"),
    (lambda: pmu_frame(line_ids=("2-3", "1-30", "1-61")), "not measured at bus 1", "consistency"),
    (lambda: pmu_frame(line_ids=("1-1", "1-30", "1-61")), "to itself", "consistency"),
    (lambda: pmu_frame(line_ids=("1-2", "1-2", "1-61")), "duplicate", "consistency"),
    (lambda: pmu_frame(line_ids="1-2"), "expected a list of str", "type"),
    (lambda: pmu_frame(gen_p=1.0), "both be set", "consistency"),
    (lambda: pmu_frame(flags=8), "undefined flag bits", "range"),
    (lambda: gen_frame(gen_q=math.inf), "gen_q", "nonfinite"),
    (lambda: ControlCommand(sender="A1", seq=0, t_meas=1.0, t_send=1.0, area="A1", u=np.zeros(1),
                            input_names=("exc_G1",), mode="zero", answers=1.1), "later than t_meas",
     "consistency"),
    (lambda: ControlCommand(sender="A1", seq=0, t_meas=1.0, t_send=1.0, area="A1", u=np.ones(1),
                            input_names=("exc_G1",), mode="zero", answers=1.0), "mode 'zero' requires u == 0",
     "consistency"),
    (lambda: ControlCommand(sender="A1", seq=0, t_meas=1.0, t_send=1.0, area="A1", u=np.zeros(0),
                            input_names=(), mode="mpc", answers=1.0), "at least 1", "shape"),
    (lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.3, area="A1", complete=True,
                            missing=(), frames=(pmu_frame(), pmu_frame())), "duplicate PMU ids", "consistency"),
    (lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.3, area="A1", complete=True,
                            missing=(), frames=(pmu_frame(t_meas=1.2),)), "does not match", "consistency"),
    (lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.3, area="A1", complete=True,
                            missing=(), frames=(gen_frame(t_meas=1.3),)), "newer than the set", "consistency"),
    (lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.3, area="A1", complete=True,
                            missing=(), frames=({"pmu_id": "B1"},)), "expected a PMUFrame", "type"),
    (lambda: PMUBatch(sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A1", frames=()),
     "at least one frame", "shape"),
    (lambda: PMUBatch(sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A2", frames=(pmu_frame(),)),
     "is of area 'A1', not 'A2'", "consistency"),
    (lambda: PMUBatch(sender="plant", seq=0, t_meas=1.3, t_send=1.3, area="A1", frames=(pmu_frame(),)),
     "does not match the batch", "consistency"),
    (lambda: PMUBatch(sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A1",
                      frames=(pmu_frame(), pmu_frame(seq=8))), "duplicate PMU ids", "consistency"),
    (lambda: PMUBatch(sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A1", frames=(S_CMD,)),
     "expected a PMUFrame", "type"),
    (lambda: AreaState(sender="plant", seq=0, t_meas=0.0, t_send=0.0, area="A1", x=np.zeros((2, 2)),
                       layout="0123456789abcdef"), "AreaState.x", "array"),
    (lambda: Status(sender="A1", seq=0, t_meas=0.0, t_send=0.0, process="A1", state="running",
                    counters={"drops": np.int64(-3)}), r"counters\['drops'\]: -3 out of range", "range"),
    (lambda: FaultCommand(sender="injector", seq=0, t_meas=0.0, t_send=0.0, fault_id="f", kind="fault",
                          params={"bus": None}), "expected int, float, str, bool or list", "type"),
    (lambda: FaultAck(sender="plant", seq=0, t_meas=0.0, t_send=0.0, fault_id="f", accepted=np.int64(1)),
     "expected a bool", "type"),
]


@pytest.mark.parametrize("build,match,code", CTOR_CASES, ids=[c[1][:40] for c in CTOR_CASES])
def test_invalid_message_cannot_be_built(build, match, code):
    with pytest.raises(SchemaError, match=match) as ei:
        build()
    assert ei.value.code == code


def test_unlocked_frame_may_be_off_the_batch_time():
    f = pmu_frame(t_meas=1.3, flags=4)
    b = PMUBatch(sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A1", frames=(f, gen_frame(flags=0)))
    assert decode(b.pack()) == b


def test_stale_frame_and_zero_mode_accepted():
    assert SAMPLES["mset"].frames[1].t_meas < SAMPLES["mset"].t_meas
    cmd = ControlCommand(sender="central", seq=0, t_meas=1.0, t_send=1.0, area="A1", u=np.zeros(2),
                         input_names=("exc_G1", "tcsc_1"), mode="zero", answers=0.9)
    assert decode(cmd.pack()) == cmd


# --------------------------------------------------------------- layout hash
def test_layout_hash():
    names = ["G1.delta", "G1.omega", "EXC_G1.x1"]
    h = layout_hash(names)
    assert len(h) == 16 and all(c in "0123456789abcdef" for c in h)
    assert layout_hash(tuple(names)) == h
    assert layout_hash(names[::-1]) != h
    assert layout_hash(["ab", "c"]) != layout_hash(["a", "bc"])
    assert h == layout_hash(["G1.delta", "G1.omega", "EXC_G1.x1"])   # deterministic
    for bad, match in [("G1.delta", "sequence"), (["a", "a"], "duplicate"), (["a", ""], "empty"),
                       (["a", 3], "expected a str")]:
        with pytest.raises(SchemaError, match=match):
            layout_hash(bad)


def test_layout_pinned_value():
    """The hash is part of the wire contract: sha256 of the msgpack list, first 16 hex digits."""
    import hashlib
    names = ["x1", "x2"]
    assert layout_hash(names) == hashlib.sha256(msgpack.packb(names)).hexdigest()[:16]
    with pytest.raises(SchemaError, match="layout hash"):
        AreaState(sender="plant", seq=0, t_meas=0.0, t_send=0.0, area="A1", x=np.zeros(2), layout="G1.delta")


@pytest.mark.parametrize("bad, match", [
    (("8-9",), r"lines_out\[0\]: malformed '8-9'"),
    (("L0",), r"lines_out\[0\]: malformed 'L0'"),
    (("L18", "L18"), "duplicate names"),
    ("L18", "expected a list of str"),
    ({"gens_out": ("12",)}, r"gens_out\[0\]: malformed '12'"),
    ({"gens_out": ("G1", "G1")}, "duplicate names"),
])
def test_area_state_lines_and_gens_out_are_checked(bad, match):
    s = SAMPLES["state"]
    kw = bad if isinstance(bad, dict) else {"lines_out": bad}
    with pytest.raises(SchemaError, match=match):
        AreaState(sender="plant", seq=0, t_meas=2.0, t_send=2.0, area="A2", x=s.x, layout=s.layout, **kw)
    d = decode(s.pack())
    assert d.lines_out == ("L18", "L3") and d.gens_out == ("G12",)
