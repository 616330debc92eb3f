"""decode(): every kind of malformed input raises SchemaError with a useful message and code;
expected-type and Registry checks; wire format and size."""
import math

import msgpack
import numpy as np
import pytest

from bus_samples import frame_columns, gen_frame, make_samples, packb, pmu_frame, wire
from bus_schemas import (ERROR_CODES, MAX_MESSAGE_BYTES, AreaState, ClockTick, ControlCommand,
                         MeasurementSet, PMUFrame, Registry, SchemaError, Status, decode)

S = make_samples()
NAN, INF = float("nan"), float("inf")
DEL = object()


def mut(name: str, **changes) -> bytes:
    """Wire bytes of sample `name` with top-level wire keys changed (DEL removes a key)."""
    d = wire(S[name])
    for k, v in changes.items():
        if v is DEL:
            del d[k]
        else:
            d[k] = v
    return packb(d)


def arr(values, dt="<f8", sh=None, b=None, **extra) -> dict:
    a = np.asarray(values, "<f8")
    return {"dt": dt, "sh": [a.size] if sh is None else sh, "b": a.tobytes() if b is None else b, **extra}


def mset_with(frames=None, **columns) -> bytes:
    """A complete MeasurementSet of area A1 at t = 1.25 with these frames (default: the sample
    PMU frame), its frame columns changed by ``columns``."""
    d = wire(S["mset"])
    d["fr"] = _columns(frames or (pmu_frame(),), columns)
    d["ok"], d["miss"] = True, []
    return packb(d)


def _columns(frames, changes: dict) -> dict:
    cols = frame_columns(*frames, **{k: v for k, v in changes.items() if v is not DEL})
    for k in [k for k, v in changes.items() if v is DEL]:
        del cols[k]
    return cols


def batch_with(frames=None, **columns) -> bytes:
    """The sample PMUBatch with these frames (default: its own), its frame columns changed."""
    d = wire(S["pmub"])
    d["fr"] = _columns(frames or S["pmub"].frames, columns)
    return packb(d)


VALID_PMU = S["pmu"].pack()

MALFORMED = [
    # bytes that are not one msgpack map
    ("not msgpack", b"\xc1", "not a valid msgpack", "format"),
    ("empty", b"", "not a valid msgpack", "format"),
    ("truncated", VALID_PMU[:-5], "not a valid msgpack", "format"),
    ("trailing bytes", VALID_PMU + b"\x00", "not a valid msgpack.*ExtraData", "format"),
    ("not a map", packb([1, 2, 3]), "must be a msgpack map, got list", "format"),
    ("scalar", packb(3.5), "must be a msgpack map, got float", "format"),
    ("int map key", packb({1: 2}), "not a valid msgpack", "format"),
    ("ext type", b"\x81\xa1T\xd6\x05\x00\x00\x00\x00", "not a valid msgpack", "format"),
    ("timestamp ext", packb({"T": "pmu"})[:-4] + b"\xd6\xff\x00\x00\x00\x00", "not a valid msgpack", "format"),
    ("deep nesting", b"\x91" * 5000 + b"\xc0", "not a valid msgpack.*StackError", "format"),
    ("bad utf-8", b"\x81\xa1T\xa2\xff\xfe", "not a valid msgpack", "format"),
    # tag and version
    ("no tag", mut("pmu", T=DEL), "missing type tag", "tag"),
    ("unknown tag", mut("pmu", T="pmu2"), "unknown message type tag 'pmu2'", "tag"),
    ("list tag", mut("pmu", T=["pmu"]), "unknown message type tag", "tag"),
    ("bytes tag", mut("pmu", T=b"pmu"), "unknown message type tag", "tag"),
    ("version 1", mut("pmu", V=1), "schema version 1 is not supported", "version"),
    ("version 0", mut("cmd", V=0), "schema version 0 is not supported", "version"),
    ("version bool", mut("pmu", V=True), "schema version True", "version"),
    ("version str", mut("pmu", V="1"), "schema version 1 is not supported", "version"),
    ("no version", mut("pmu", V=DEL), "missing schema version", "version"),
    # fields
    ("missing field", mut("pmu", vm=DEL), r"missing fields \['vm'\]", "fields"),
    ("missing header", mut("tick", seq=DEL, ts=DEL), r"missing fields \['seq', 'ts'\]", "fields"),
    ("extra field", mut("pmu", zz=1), r"extra fields \[\"'zz'\"\]", "fields"),
    ("bytes key", packb({**wire(S["pmu"]), b"vm": 1.0}), r"extra fields \[\"b'vm'\"\]", "fields"),
    ("python field name", mut("pmu", vm=DEL, **{"vm ": 1.0}), "missing fields", "fields"),
    # types
    ("str for float", mut("pmu", vm="1.0"), "PMUFrame.vm: expected a number, got str", "type"),
    ("bool for int", mut("pmu", bus=True), "PMUFrame.bus: expected an int, got bool", "type"),
    ("float for int", mut("pmu", seq=7.0), "PMUFrame.seq: expected an int, got float", "type"),
    ("bool for float", mut("pmu", tm=False), "PMUFrame.t_meas: expected a number, got bool", "type"),
    ("None for float", mut("pmu", f=None), "PMUFrame.freq: expected a number, got NoneType", "type"),
    ("bin for str", mut("pmu", snd=b"plant"), "PMUFrame.sender: expected a str id, got bytes", "type"),
    ("int for bool", mut("mset", ok=0), "MeasurementSet.complete: expected a bool, got int", "type"),
    ("map for list", mut("cmd", **{"in": {"a": 1}}), "input_names: expected a list of str", "type"),
    ("int in names", mut("pmu", li=["1-2", 3, "1-61"]), r"line_ids\[1\]: expected a str id, got int", "type"),
    ("params value", mut("fault", par={"bus": {"a": 1}}), r"params\['bus'\]: expected int, float", "type"),
    ("params list", mut("fault", par={"line": [1, "2"]}), r"params\['line'\]\[1\]: list items must be numbers",
     "type"),
    ("params bool in list", mut("fault", par={"line": [1, True]}), "list items must be numbers", "type"),
    ("counter float", mut("status", cnt={"drops": 1.5}), r"counters\['drops'\]: expected an int", "type"),
    ("counters list", mut("status", cnt=[1, 2]), "Status.counters: expected a map", "type"),
    ("frames not columns", mut("mset", fr=[1, 2]), "expected a map of frame columns, got list", "type"),
    # arrays
    ("array as list", mut("pmu", p=[2.5, -1.25, 0.75]), "PMUFrame.p: an array must be encoded as a map", "array"),
    ("array f4", mut("pmu", p=arr([1, 2, 3], dt="<f4")), "dtype must be '<f8', got '<f4'", "array"),
    ("array big endian", mut("pmu", q=arr([1, 2, 3], dt=">f8")), "PMUFrame.q: array dtype must be '<f8'", "array"),
    ("array 2-D", mut("pmu", p=arr([1, 2, 3], sh=[3, 1])), r"shape must be \[n\]", "array"),
    ("array negative", mut("pmu", p=arr([1, 2, 3], sh=[-3])), r"shape must be \[n\]", "array"),
    ("array shape float", mut("pmu", p=arr([1, 2, 3], sh=[3.0])), r"shape must be \[n\]", "array"),
    ("array bytes short", mut("pmu", p=arr([1, 2, 3], sh=[4])), r"shape \[4\] needs 32 bytes, got 24", "array"),
    ("array bytes odd", mut("pmu", p=arr([1, 2, 3], b=b"\x00" * 23)), "needs 24 bytes, got 23", "array"),
    ("array data str", mut("pmu", p=arr([1, 2, 3], b="abc")), "data must be msgpack bin", "array"),
    ("array extra key", mut("pmu", p=arr([1, 2, 3], order="C")), "keys dt, sh, b", "array"),
    ("array too long", mut("state", x=arr([0.0], sh=[100_001], b=b"")), "100001 elements, more than 100000",
     "size"),
    # shapes
    ("p vs line_ids", mut("pmu", p=arr([1, 2])), "PMUFrame.p: 2 values for 3 line_ids", "shape"),
    ("q vs line_ids", mut("pmu", li=["1-2"], p=arr([1])), "PMUFrame.q: 3 values for 1 line_ids", "shape"),
    ("u vs input_names", mut("cmd", u=arr([0.0, 0.0])), "ControlCommand.u: 2 values for 3 input_names", "shape"),
    # NaN and inf
    ("NaN scalar", mut("pmu", vm=NAN), "PMUFrame.vm: NaN is not allowed", "nan"),
    ("NaN time", mut("pmu", tm=NAN), "PMUFrame.t_meas: NaN is not allowed", "nan"),
    ("NaN in array", mut("pmu", p=arr([1.0, NAN, 3.0])), "PMUFrame.p: NaN at index 1 is not allowed", "nan"),
    ("NaN in state", mut("state", x=arr([0.0] * 11 + [NAN])), "AreaState.x: NaN at index 11", "nan"),
    ("NaN in u", mut("cmd", u=arr([NAN, 0.0, 0.0])), "ControlCommand.u: NaN at index 0", "nan"),
    ("NaN param", mut("fault", par={"x": NAN}), r"params\['x'\]: NaN", "nan"),
    ("NaN in param list", mut("fault", par={"v": [1.0, NAN]}), r"params\['v'\]\[1\]: NaN", "nan"),
    ("inf scalar", mut("pmu", ts=INF), "PMUFrame.t_send: inf is not allowed", "nonfinite"),
    ("-inf in array", mut("pmu", q=arr([-INF, 0, 0])), "PMUFrame.q: -inf at index 0", "nonfinite"),
    ("inf period", mut("tick", per=INF), "ClockTick.period: inf", "nonfinite"),
    # ranges and choices
    ("negative seq", mut("pmu", seq=-1), r"PMUFrame.seq: -1 out of range", "range"),
    ("huge seq", mut("pmu", seq=2**64 - 1), "out of range", "range"),
    ("negative time", mut("pmu", tm=-0.5), "PMUFrame.t_meas: -0.5 must be >= 0", "range"),
    ("negative vm", mut("pmu", vm=-0.01), "PMUFrame.vm: -0.01 must be >= 0", "range"),
    ("bus zero", mut("pmu", bus=0), r"PMUFrame.bus: 0 out of range \[1", "range"),
    ("zero freq", mut("pmu", f=0), "PMUFrame.freq: 0.0 must be > 0", "range"),
    ("flag bits", mut("pmu", fl=16), "undefined flag bits", "range"),
    ("negative period", mut("tick", per=-0.01), "ClockTick.period: -0.01 must be > 0", "range"),
    ("zero period", mut("tick", per=0.0), "must be > 0", "range"),
    ("negative k", mut("tick", k=-1), r"ClockTick.k: -1 out of range", "range"),
    ("bad phase", mut("tick", ph="pause"), "ClockTick.phase: 'pause' is not one of tick, stop", "range"),
    ("bad mode", mut("cmd", mode="auto"), "ControlCommand.mode: 'auto' is not one of", "range"),
    ("bad state", mut("status", st="zombie"), "Status.state: 'zombie' is not one of", "range"),
    ("negative counter", mut("status", cnt={"drops": -1}), r"counters\['drops'\]: -1 out of range", "range"),
    ("negative t_apply", mut("fault", ta=-1.0), "FaultCommand.t_apply: -1.0 must be >= 0", "range"),
    ("empty kind", mut("fault", kind=""), "FaultCommand.kind: bad id ''", "name"),
    ("negative answers", mut("cmd", ans=-0.1), "ControlCommand.answers", "range"),
    ("long note", mut("status", note="x" * 5000), "Status.note: 5000 characters", "size"),
    # ids and formats
    ("slash in sender", mut("pmu", snd="pl/ant"), "PMUFrame.sender: bad id 'pl/ant'", "name"),
    ("wildcard area", mut("pmu", ar="*"), "PMUFrame.area: bad id", "name"),
    ("empty pmu id", mut("pmu", id=""), "PMUFrame.pmu_id: bad id", "name"),
    ("long sender", mut("pmu", snd="a" * 65), "bad id", "name"),
    ("bad line id", mut("pmu", li=["1_2", "1-30", "1-61"]), r"line_ids\[0\]: bad id|malformed", "name"),
    ("line id zero", mut("pmu", li=["1-0", "1-30", "1-61"]), "malformed '1-0'", "name"),
    ("bad layout", mut("state", lay="ABCDEF0123456789"), "not a layout hash", "name"),
    ("params key", mut("fault", par={"a b": 1}), "params key: bad id", "name"),
    # consistency between fields
    ("line at other bus", mut("pmu", li=["2-1", "1-30", "1-61"]), "not measured at bus 1", "consistency"),
    ("half gen data", mut("pmu", gp=1.0), "both be set", "consistency"),
    ("complete but missing", mut("mset", ok=True), "contradicts missing", "consistency"),
    ("incomplete none missing", mut("mset", miss=[]), "complete=False contradicts", "consistency"),
    ("missing and present", mut("mset", miss=["B1"]), r"\['B1'\] are both missing and present", "consistency"),
    ("refusal without reason", mut("ack", why=""), "a refusal needs a reason", "consistency"),
    ("zero mode nonzero u", mut("cmd", mode="zero"), "mode 'zero' requires u == 0", "consistency"),
    ("duplicate inputs", mut("cmd", **{"in": ["exc_G10", "exc_G10", "tcsc_1"]}), "duplicate names", "consistency"),
    # frames as columns (version-2 sets and batches); a frame's area is the message's
    ("frame columns missing", mset_with(vm=DEL), r"missing columns \['vm'\]", "fields"),
    ("frame column extra", mset_with(zz=[1]), "extra columns", "fields"),
    ("frame column not list", mset_with(id="B1"), r"frames.id: expected a list, got str", "type"),
    ("frame column short", mset_with(seq=[]), r"frames.seq: 0 values for 1 frames", "shape"),
    ("frame array short", mset_with(va=arr([])), r"frames.va: 0 values for 1 frames", "shape"),
    ("frame column as list", mset_with(vm=[1.0]), "frames.vm: an array must be encoded as a map", "array"),
    ("frame lines count", mset_with(nl=[2]), r"frames.li: 3 values for 2 lines", "shape"),
    ("frame line count type", mset_with(nl=[3.0]), r"frames.nl: expected an int, got float", "type"),
    ("frame gen flag type", mset_with(gen=[0]), r"frames.gen: expected a bool, got int", "type"),
    ("frame gen count", mset_with(gen=[True]), r"frames.gp: 0 values for 1 generator frames", "shape"),
    ("frame NaN", mset_with(va=arr([NAN])), "PMUFrame.va: NaN", "nan"),
    ("frame inf", mset_with(p=arr([1.0, INF, 2.0])), "PMUFrame.p", "nonfinite"),
    ("frame bool bus", mset_with(bus=[True]), "PMUFrame.bus: expected an int, got bool", "type"),
    ("frame bad id", mset_with(id=["B 1"]), "PMUFrame.pmu_id", "name"),
    ("frame bad line", mset_with(li=["1-2", "1-1", "1-61"]), "joins a bus to itself", "consistency"),
    ("frame flag bits", mset_with(fl=[64]), "undefined flag bits", "range"),
    ("frame time", mset_with((pmu_frame(t_meas=1.0),)), "does not match the set", "consistency"),
    ("frame bad area", mut("mset", ar="A 1"), "MeasurementSet.area", "name"),
    # batches of frames (plant -> WAMS)
    ("batch empty", batch_with(**{k: [] for k in ("snd", "seq", "id", "bus", "nl", "li", "gen", "fl")},
                               **{k: arr([]) for k in ("tm", "ts", "vm", "va", "f", "rf", "p", "q", "gp", "gq")}),
     "at least one frame", "shape"),
    ("batch not columns", mut("pmub", fr=[{"x": 1}]), "expected a map of frame columns", "type"),
    ("batch frame time", batch_with((pmu_frame(t_meas=1.0),)), "does not match the batch", "consistency"),
    ("batch duplicate pmu", batch_with((pmu_frame(seq=5), pmu_frame(seq=9))), "duplicate PMU ids", "consistency"),
    ("batch frame NaN", batch_with(vm=arr([NAN, 1.0])), "PMUFrame.vm: NaN", "nan"),
    ("batch frame shape", batch_with(p=arr([1.0, 2.0])), "frames.p: 2 values for 4 lines", "shape"),
    ("batch frame garbage", mut("pmub", fr=b"\x00\xff"), "expected a map of frame columns, got bytes", "type"),
    ("batch wrong version", mut("pmub", V=1), "schema version 1 is not supported", "version"),
    ("set wrong version", mut("mset", V=1), "schema version 1 is not supported", "version"),
    ("batch extra field", mut("pmub", zz=1), "extra fields", "fields"),
]


@pytest.mark.parametrize("raw,match,code", [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_malformed_input_raises_schema_error(raw, match, code):
    with pytest.raises(SchemaError, match=match) as ei:
        decode(raw)
    assert ei.value.code == code
    assert code in ERROR_CODES
    assert type(ei.value) is SchemaError and isinstance(ei.value, ValueError)


def test_mutation_helper_is_sound():
    """The table above is meaningful only if the unmutated bytes decode."""
    for name in S:
        assert decode(mut(name)) == S[name]
    assert decode(mset_with()).complete
    assert decode(mset_with((pmu_frame(), gen_frame(t_meas=1.25, flags=0)))).frames[1].gen_p is not None
    assert decode(batch_with()) == S["pmub"]


def test_error_names_the_field():
    with pytest.raises(SchemaError) as ei:
        decode(mut("cmd", u=arr([0.0, INF, 0.0])))
    assert ei.value.field == "ControlCommand.u"


def test_nan_is_reported_distinctly_from_inf():
    codes = set()
    for v in (NAN, INF, -INF):
        with pytest.raises(SchemaError) as ei:
            decode(mut("pmu", va=v))
        codes.add(ei.value.code)
    assert codes == {"nan", "nonfinite"}


def test_int_accepted_where_float_expected():
    msg = decode(mut("pmu", vm=1, tm=2, f=60))
    assert msg.vm == 1.0 and type(msg.vm) is float and msg.freq == 60.0 and type(msg.t_meas) is float


def test_none_gen_fields_and_optional_t_apply_decode():
    assert decode(mut("fault", ta=None)).t_apply is None
    g = decode(S["pmu_gen"].pack())
    assert g.gen_p == 6.5003 and g.gen_q == 0.8123


# --------------------------------------------------------------- size limits
def test_raw_size_limit_default_and_configurable():
    big = b"\x00" * (MAX_MESSAGE_BYTES + 1)
    with pytest.raises(SchemaError, match="exceeds the limit of 1048576 bytes") as ei:
        decode(big)
    assert ei.value.code == "size"
    raw = S["pmu"].pack()
    with pytest.raises(SchemaError, match="exceeds the limit of 100 bytes"):
        decode(raw, max_bytes=100)
    assert decode(raw, max_bytes=len(raw)) == S["pmu"]


def test_oversize_containers_rejected_by_unpacker():
    for raw in (packb({"T": "state", "x": b"\x00" * 800_008}), packb({"T": "pmu", "li": [0] * 100_001}),
                packb({"T": "pmu", "note": "x" * 20_000})):
        with pytest.raises(SchemaError, match="too large") as ei:
            decode(raw)
        assert ei.value.code == "size"


def test_array_length_limit_on_construction_and_pack():
    x = np.zeros(100_001)
    with pytest.raises(SchemaError, match="more than 100000") as ei:
        AreaState(sender="plant", seq=0, t_meas=0.0, t_send=0.0, area="A1", x=x, layout="0123456789abcdef")
    assert ei.value.code == "size"
    ok = AreaState(sender="plant", seq=0, t_meas=0.0, t_send=0.0, area="A1", x=np.arange(100_000.0),
                   layout="0123456789abcdef")
    assert decode(ok.pack()) == ok


def test_raw_must_be_bytes_like():
    raw = S["tick"].pack()
    assert decode(bytearray(raw)) == S["tick"] and decode(memoryview(raw)) == S["tick"]
    with pytest.raises(SchemaError, match="must be bytes, got str"):
        decode(raw.decode("latin-1"))
    with pytest.raises(SchemaError, match="must be bytes"):
        decode(None)


# --------------------------------------------------------------- expected type
def test_expected_type_mismatch():
    raw = S["pmu"].pack()
    assert decode(raw, expected=PMUFrame) == S["pmu"]
    assert decode(raw, expected=(ControlCommand, PMUFrame)) == S["pmu"]
    with pytest.raises(SchemaError, match="got a PMUFrame, expected ControlCommand") as ei:
        decode(raw, expected=ControlCommand)
    assert ei.value.code == "expected"
    with pytest.raises(SchemaError, match="expected MeasurementSet, Status"):
        decode(raw, expected=(MeasurementSet, Status))
    with pytest.raises(TypeError):
        decode(raw, expected=int)
    with pytest.raises(TypeError):
        decode(raw, known={"areas": {"A1"}})


def test_expected_checked_before_field_validation():
    # a ClockTick with a bad field is reported as unexpected to a PMU subscriber
    with pytest.raises(SchemaError) as ei:
        decode(mut("tick", per=-1.0), expected=PMUFrame)
    assert ei.value.code == "expected"


# --------------------------------------------------------------- registry
REG = Registry(areas={"A1", "A2"}, pmus={"B1", "G3", "B9"},
               senders={"plant", "A1", "A2", "wams", "launcher", "injector", "central", "operator"},
               inputs={"A1": ("exc_G10", "exc_G12", "tcsc_1", "exc_G13")})


def test_registry_accepts_known_ids():
    for name, msg in S.items():
        assert decode(msg.pack(), known=REG) == msg, name
    assert decode(S["pmu"].pack(), known=Registry()) == S["pmu"]   # empty registry checks nothing


REG_CASES = [
    ("unknown area", lambda: pmu_frame(area="A9"), REG, "PMUFrame.area: unknown area 'A9'"),
    ("unknown pmu", lambda: pmu_frame(pmu_id="B77"), REG, "PMUFrame.pmu_id: unknown PMU 'B77'"),
    ("unknown sender", lambda: pmu_frame(sender="mallory"), REG, "PMUFrame.sender: unknown sender 'mallory'"),
    ("unknown missing pmu", lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.0, t_send=1.0, area="A1",
                                                   complete=False, missing=("B42",), frames=()), REG,
     "MeasurementSet.missing: unknown PMU 'B42'"),
    ("unknown batch area", lambda: S["pmub"], Registry(areas={"A2"}), "PMUBatch.area: unknown area 'A1'"),
    ("unknown batch pmu", lambda: S["pmub"], Registry(pmus={"B1"}), "PMUFrame.pmu_id: unknown PMU 'G3'"),
    ("unknown batch frame sender", lambda: S["pmub"].__class__(
        sender="plant", seq=0, t_meas=1.25, t_send=1.25, area="A1", frames=(pmu_frame(sender="rogue"),)),
     REG, "PMUFrame.sender: unknown sender 'rogue'"),
    ("unknown nested sender", lambda: MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.3, area="A1",
                                                     complete=True, missing=(), frames=(pmu_frame(sender="rogue"),)),
     REG, "PMUFrame.sender: unknown sender 'rogue'"),
    ("unknown input", lambda: ControlCommand(sender="A1", seq=0, t_meas=1.0, t_send=1.0, area="A1",
                                             u=np.zeros(2), input_names=("exc_G10", "exc_G99"), mode="mpc",
                                             answers=1.0), REG,
     "ControlCommand.input_names: unknown input for area A1 'exc_G99'"),
    ("input of other area", lambda: ControlCommand(sender="A2", seq=0, t_meas=1.0, t_send=1.0, area="A2",
                                                   u=np.zeros(1), input_names=("exc_G10",), mode="mpc",
                                                   answers=1.0), REG, "no inputs registered"),
    ("unknown state area", lambda: AreaState(sender="plant", seq=0, t_meas=0.0, t_send=0.0, area="A3",
                                             x=np.ones(1), layout="0123456789abcdef"),
     Registry(areas={"A1"}), "AreaState.area: unknown area 'A3'"),
    ("unknown status process", lambda: Status(sender="launcher", seq=0, t_meas=0.0, t_send=0.0,
                                              process="ghost", state="stopped"), REG,
     "Status.process: unknown process 'ghost'"),
    ("sender only", lambda: ClockTick(sender="clock2", seq=0, t_meas=0.0, t_send=0.0, k=0, period=0.01),
     Registry(senders=["launcher"]), "unknown sender 'clock2'"),
]


@pytest.mark.parametrize("build,reg,match", [c[1:] for c in REG_CASES], ids=[c[0] for c in REG_CASES])
def test_registry_rejects_unknown_ids(build, reg, match):
    raw = build().pack()
    assert decode(raw) is not None           # valid without a registry
    with pytest.raises(SchemaError, match=match) as ei:
        decode(raw, known=reg)
    assert ei.value.code == "unknown"


def test_registry_input_subset_any_order():
    cmd = ControlCommand(sender="A1", seq=0, t_meas=1.0, t_send=1.0, area="A1", u=np.zeros(2),
                         input_names=("tcsc_1", "exc_G10"), mode="fallback", answers=1.0)
    assert decode(cmd.pack(), known=REG) == cmd


def test_registry_rejects_bare_string():
    with pytest.raises(TypeError, match="not a single str"):
        Registry(areas="A1")
    with pytest.raises(TypeError):
        Registry(inputs={"A1": "exc_G1"})
    assert Registry(pmus=["B1", "B1"]).pmus == frozenset({"B1"})


# --------------------------------------------------------------- wire format
def test_wire_format_is_pinned():
    d = msgpack.unpackb(S["pmu"].pack(), raw=False)
    assert list(d) == ["T", "V", "snd", "seq", "tm", "ts", "id", "ar", "bus", "vm", "va", "f", "rf", "li",
                       "p", "q", "gp", "gq", "fl"]
    assert d["T"] == "pmu" and d["V"] == 2 and d["li"] == ["1-2", "1-30", "1-61"]
    assert d["p"] == {"dt": "<f8", "sh": [3], "b": np.array([2.5, -1.25, 0.75], "<f8").tobytes()}
    assert isinstance(d["p"]["b"], bytes)
    keys = {name: list(msgpack.unpackb(m.pack(), raw=False))[6:] for name, m in S.items()}
    assert keys["mset"] == ["ar", "ok", "miss", "fr"]
    assert keys["state"] == ["ar", "x", "lay", "y", "lo", "go"]
    assert keys["cmd"] == ["ar", "u", "in", "mode", "ans"]
    assert keys["tick"] == ["k", "per", "ph"]
    assert keys["fault"] == ["fid", "kind", "par", "ta"]
    assert keys["status"] == ["proc", "st", "cnt", "note"]
    assert keys["ack"] == ["fid", "acc", "why"]


def test_arrays_are_never_msgpack_lists():
    def walk(o):
        if isinstance(o, dict):
            if set(o) == {"dt", "sh", "b"}:
                return
            for v in o.values():
                walk(v)
        elif isinstance(o, list):
            assert not any(isinstance(v, float) for v in o), o
            for v in o:
                walk(v)
    for m in S.values():
        if m.TYPE != "fault":   # FaultCommand.params may hold short number lists by design
            walk(msgpack.unpackb(m.pack(), raw=False))


def test_encoded_size_sanity():
    raw = pmu_frame().pack()
    assert len(raw) < 300, len(raw)
    # arrays cost 8 bytes per value plus a small fixed header
    big = pmu_frame(line_ids=tuple(f"1-{k}" for k in range(2, 52)), p=np.zeros(50), q=np.zeros(50))
    assert len(big.pack()) - len(raw) < 2 * 47 * 8 + 47 * 6 + 20
    tick = S["tick"].pack()
    assert len(tick) < 80


def test_pack_rejects_oversize_message():
    frames = tuple(pmu_frame(pmu_id=f"P{i}", line_ids=tuple(f"1-{k}" for k in range(2, 300)),
                             p=np.zeros(298), q=np.zeros(298)) for i in range(250))
    ms = MeasurementSet(sender="wams", seq=0, t_meas=1.25, t_send=1.25, area="A1", complete=True,
                        missing=(), frames=frames)
    with pytest.raises(SchemaError, match="exceeds") as ei:
        ms.pack()
    assert ei.value.code == "size"


def test_finite_float_extremes_round_trip():
    m = pmu_frame(va=-1e308, rocof=5e-324, p=np.array([1e308, -0.0, 5e-324]))
    out = decode(m.pack())
    assert out == m and math.copysign(1.0, out.p[1]) == -1.0
