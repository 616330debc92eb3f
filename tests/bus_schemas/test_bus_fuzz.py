"""Fuzzing decode(): random bytes and random mutations of valid messages (fixed seed) never raise
anything but SchemaError, never hit the 'internal' safety net, whatever decodes re-encodes to an
equal message, and the fast path accepts and rejects exactly what the field validators do."""
import collections
import random

import msgpack
import numpy as np

from bus_samples import make_samples, packb, pmu_frame
from bus_schemas import ERROR_CODES, Message, SchemaError, decode
from bus_schemas import messages as M

SEED = 20240613
SAMPLES = list(make_samples().values())
RAW = [m.pack() for m in SAMPLES]


def _reference(raw: bytes):
    """decode() through the field validators only (no fast path): the message or the SchemaError."""
    M.FAST_PATH = False
    try:
        return decode(raw)
    except SchemaError as e:
        return e
    finally:
        M.FAST_PATH = True


def _check(raw: bytes, stats: collections.Counter) -> None:
    ref = _reference(raw)
    try:
        msg = decode(raw)
    except SchemaError as e:
        assert e.code in ERROR_CODES and e.code != "internal", (e.code, str(e), raw[:80])
        assert isinstance(ref, SchemaError) and (ref.code, str(ref)) == (e.code, str(e)), (ref, e)
        stats[e.code] += 1
        return
    # any other exception propagates and fails the test
    assert isinstance(msg, Message)
    assert isinstance(ref, Message) and ref == msg, (ref, msg)
    assert decode(msg.pack()) == msg
    stats["ok"] += 1


def _random_value(rng: random.Random, depth: int = 0):
    pool = [None, True, False, 0, -1, 1, 2**63, 2**64 - 1, -(2**63), 0.0, -0.0, 1.5, -1e308, 5e-324,
            float("nan"), float("inf"), "", "A1", "plant", "1-2", "x" * 70, "a/b", "*", b"", b"\x00" * 8,
            b"\x00" * 24, b"\x01" * 23, "<f8", ">f8", "|b1", [3], [4], [-1], [2**64 - 1], [3, 1], [], {},
            [1.0, 2.0]]
    v = rng.choice(pool)
    if depth < 2 and rng.random() < 0.15:
        v = [_random_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    elif depth < 2 and rng.random() < 0.1:
        v = {rng.choice(["dt", "sh", "b", "T", "V", "k"]): _random_value(rng, depth + 1) for _ in range(3)}
    return v


def _containers(obj, out):
    """All dicts and lists inside a decoded message map (to pick a mutation point)."""
    if isinstance(obj, (dict, list)):
        out.append(obj)
        for v in (obj.values() if isinstance(obj, dict) else obj):
            _containers(v, out)
    return out


def _mutate_structure(rng: random.Random, wire: dict) -> dict:
    for _ in range(rng.randint(1, 3)):
        c = rng.choice(_containers(wire, []))
        if isinstance(c, dict):
            op = rng.random()
            if c and op < 0.6:
                c[rng.choice(list(c))] = _random_value(rng)
            elif c and op < 0.8:
                del c[rng.choice(list(c))]
            else:
                c[rng.choice(["zz", "T", "V", "p", "x", "snd"])] = _random_value(rng)
        elif c:
            i = rng.randrange(len(c))
            if rng.random() < 0.7:
                c[i] = _random_value(rng)
            else:
                del c[i]
    return wire


def _mutate_bytes(rng: random.Random, raw: bytes) -> bytes:
    b = bytearray(raw)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        if not b:
            b.extend(rng.randbytes(4))
        i = rng.randrange(len(b))
        if op == 0:
            b[i] = rng.randrange(256)
        elif op == 1:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 2:
            del b[i:i + rng.randint(1, 8)]
        elif op == 3:
            b[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 4:
            del b[i:]
        else:
            j = rng.randrange(len(b))
            b[i:i] = b[j:j + rng.randint(1, 16)]
    return bytes(b)


def test_fuzz_random_bytes():
    rng = random.Random(SEED)
    stats = collections.Counter()
    prefixes = [b"", b"\x80", b"\x8f", b"\xde\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xdc\xff\xff", b"\xc4\xff",
                b"\x82\xa1T\xa3pmu\xa1V\x01"]
    for _ in range(5000):
        raw = rng.choice(prefixes) + rng.randbytes(rng.randrange(64))
        _check(raw, stats)
    assert stats["format"] > 1000


def test_fuzz_byte_mutations_of_valid_messages():
    rng = random.Random(SEED + 1)
    stats = collections.Counter()
    for _ in range(6000):
        _check(_mutate_bytes(rng, rng.choice(RAW)), stats)
    # mutations reach the field validators, not only the msgpack parser
    assert len(set(stats) - {"format"}) >= 6, stats


def test_fuzz_structural_mutations_of_valid_messages():
    rng = random.Random(SEED + 2)
    stats = collections.Counter()
    for _ in range(5000):
        wire = msgpack.unpackb(rng.choice(RAW), raw=False)
        try:
            raw = packb(_mutate_structure(rng, wire))
        except (OverflowError, TypeError, ValueError):   # e.g. unhashable key chosen by the mutator
            continue
        _check(raw, stats)
    assert stats["ok"] > 0 and len(stats) >= 10, stats


def test_fuzz_random_valid_frames_round_trip():
    """Random but valid frames (random sizes and values) survive pack/decode exactly."""
    rng = np.random.default_rng(SEED)
    for i in range(300):
        n = int(rng.integers(0, 8))
        bus = int(rng.integers(1, 100))
        far = rng.choice(np.setdiff1d(np.arange(1, 200), [bus]), size=n, replace=False)
        gen = bool(rng.integers(0, 2))
        f = pmu_frame(seq=i, bus=bus, line_ids=tuple(f"{bus}-{k}" for k in far), p=rng.normal(size=n),
                      q=rng.normal(size=n) * 1e3, vm=float(rng.uniform(0, 1.2)), va=float(rng.normal()),
                      gen_p=float(rng.uniform(-2, 9)) if gen else None,
                      gen_q=float(rng.normal()) if gen else None, flags=int(rng.integers(0, 8)))
        assert decode(f.pack()) == f
        M.FAST_PATH = False
        try:
            assert decode(f.pack()) == f
        finally:
            M.FAST_PATH = True


def test_fuzz_random_valid_sets_round_trip():
    """Random but valid frames travel as columns in a set (version 2) and come back equal, through
    the fast path and through the validators."""
    rng = np.random.default_rng(SEED + 1)
    for i in range(100):
        frames = []
        for j in range(int(rng.integers(0, 12))):
            n = int(rng.integers(0, 4))
            bus = int(rng.integers(1, 100))
            far = rng.choice(np.setdiff1d(np.arange(1, 200), [bus]), size=n, replace=False)
            gen = bool(rng.integers(0, 2))
            frames.append(pmu_frame(seq=j, pmu_id=f"P{j}", bus=bus, line_ids=tuple(f"{bus}-{k}" for k in far),
                                    p=rng.normal(size=n), q=rng.normal(size=n), vm=float(rng.uniform(0, 1.2)),
                                    gen_p=float(rng.uniform(-2, 9)) if gen else None,
                                    gen_q=float(rng.normal()) if gen else None, flags=int(rng.integers(0, 2))))
        ms = M.MeasurementSet(sender="wams", seq=i, t_meas=1.25, t_send=1.3, area="A1", complete=True,
                              missing=(), frames=tuple(frames))
        raw = ms.pack()
        assert decode(raw) == ms
        assert _reference(raw) == ms


def test_fast_path_normalises_like_the_validators():
    """Values in a form the fast check does not take (ints for floats, lists for tuples, other
    dtypes, non-contiguous arrays) are normalised as by the validators, never rejected."""
    f = pmu_frame(vm=1, t_meas=np.float64(1.25), line_ids=["1-2", "1-30", "1-61"],
                  p=np.array([2, -1, 1]), q=np.arange(6.0)[::2], seq=np.int64(7))
    assert type(f.vm) is float and f.line_ids == ("1-2", "1-30", "1-61") and f.p.dtype == np.float64
    assert f.q.flags.c_contiguous and f.seq == 7 and type(f.seq) is int
    assert decode(f.pack()) == f
