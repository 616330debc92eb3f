"""bus_schemas.auth: the envelope, the pairwise keys and the receiver's checks, without a bus."""
from __future__ import annotations

import hashlib
import hmac
import os
import stat
import time

import numpy as np
import pytest

from bus_schemas import ControlCommand, Keys
from bus_schemas.auth import (TAG_BYTES, AuthError, KeyRing, Verifier, generate_keyrings, may_publish, pair_key,
                              seal, unseal, write_keyrings)

K = Keys("sec")
PROCS = ["plant", "wams", "recorder", "A1", "A2", "launcher", "injector"]


@pytest.fixture(scope="module")
def rings():
    return generate_keyrings(PROCS, master=b"\x01" * 32)


def cmd(sender="A1", area="A1", seq=1) -> bytes:
    return ControlCommand(sender=sender, seq=seq, t_meas=1.0, t_send=1.0, area=area, u=np.zeros(2),
                          input_names=("exc_G10", "tcsc_1"), mode="mpc", answers=1.0).pack()


def test_pair_keys_are_hmac_of_the_master_and_differ_per_direction(rings):
    m = b"\x01" * 32
    # an independent computation of K(A1, plant) with hashlib's HMAC construction
    want = hmac.new(m, b"gridmpc-pair\0A1\0plant", hashlib.sha256).digest()
    assert pair_key(m, "A1", "plant") == want == rings["A1"].send["plant"] == rings["plant"].recv["A1"]
    assert pair_key(m, "A1", "plant") != pair_key(m, "plant", "A1")
    # no process holds a key of a pair it is not part of
    for me, r in rings.items():
        assert set(r.send) == set(r.recv) == set(PROCS)
    assert "A1" not in {k for k, v in rings["wams"].send.items() if v == rings["A1"].send["plant"]}
    assert rings["A1"].send["plant"] not in set(rings["wams"].send.values()) | set(rings["wams"].recv.values())


def test_a_sealed_message_opens_for_every_receiver(rings):
    raw = seal(rings["A1"], K.ctrl("A1"), cmd(), 7, time.time())
    for r in PROCS:
        o = unseal(rings[r], K.ctrl("A1"), raw)
        assert (o.signer, o.ctr, o.msg, o.inner) == ("A1", 7, cmd(), None)


def test_no_changed_byte_is_accepted_as_another_message(rings):
    """Flip each bit 0 of the envelope: refused, or (a byte of a tag meant for another receiver)
    opened to exactly the original."""
    raw = seal(rings["A1"], K.ctrl("A1"), cmd(), 7, 1000.0)
    orig = unseal(rings["plant"], K.ctrl("A1"), raw)
    rejected = 0
    for i in range(len(raw)):
        bad = bytearray(raw)
        bad[i] ^= 0x01
        try:
            o = unseal(rings["plant"], K.ctrl("A1"), bytes(bad))
        except AuthError:
            rejected += 1
            continue
        assert o == orig, i
    # everything but the other six receivers' tags (and their names) is covered
    assert rejected >= len(raw) - 6 * (TAG_BYTES + 10)


def test_the_signature_covers_the_key_expression(rings):
    raw = seal(rings["A1"], K.ctrl("A1"), cmd(), 7, time.time())
    with pytest.raises(AuthError) as e:
        unseal(rings["wams"], K.ctrl("A2"), raw)
    assert e.value.code == "bad_tag"


def test_a_relaying_process_cannot_make_the_plant_accept_what_the_controller_did_not_sign(rings):
    """The WAMS holds K(A1, wams) and its own keys, not K(A1, plant): whatever it builds from them
    as A1's fails at the plant."""
    w = rings["wams"]
    fake_a1 = KeyRing(me="A1", epoch=w.epoch, send={r: w.recv["A1"] for r in PROCS}, recv={})
    raw = seal(fake_a1, K.ctrl("A1"), cmd(seq=2**62), 8, time.time())
    unseal(w, K.ctrl("A1"), raw)                     # good enough for the WAMS itself
    with pytest.raises(AuthError) as e:
        unseal(rings["plant"], K.ctrl("A1"), raw)
    assert e.value.code == "bad_tag"


@pytest.mark.parametrize("raw, code", [
    (b"", "format"), (b"\xc1", "format"), (cmd(), "format"),           # not an envelope: a bare message
    (None, "epoch"), (None, "signer"), (None, "no_tag"),
])
def test_malformed_or_foreign_envelopes_are_refused_with_a_code(rings, raw, code):
    if raw is None:
        other = generate_keyrings(PROCS)                                 # another run's key set
        if code == "epoch":
            raw = seal(other["A1"], K.ctrl("A1"), cmd(), 1, time.time())
        elif code == "signer":
            stranger = KeyRing(me="mallory", epoch=rings["A1"].epoch, send={"plant": b"k" * 32}, recv={})
            raw = seal(stranger, K.ctrl("A1"), cmd(), 1, time.time())
        else:
            lone = KeyRing(me="A1", epoch=rings["A1"].epoch, send={"wams": rings["A1"].send["wams"]}, recv={})
            raw = seal(lone, K.ctrl("A1"), cmd(), 1, time.time())
    with pytest.raises(AuthError) as e:
        unseal(rings["plant"], K.ctrl("A1"), raw)
    assert e.value.code == code


def test_publishing_rights_mirror_the_router_acl():
    assert may_publish("ctrl", "A1", None, "A1") and not may_publish("ctrl", "A1", None, "A2")
    assert not may_publish("ctrl", "A1", None, "wams") and not may_publish("act", "A1", None, "A1")
    assert may_publish("act", "A1", None, "wams") and may_publish("dstate", "A2", None, "wams")
    assert may_publish("state", "A1", None, "plant") and not may_publish("state", "A1", None, "wams")
    assert may_publish("status", None, "A1", "A1") and not may_publish("status", None, "plant", "A1")
    assert may_publish("fault", None, None, "injector") and not may_publish("fault", None, None, "A1")
    assert not may_publish("newkind", None, None, "plant")


def test_verifier_order_window_replay_and_a_forged_counter_moves_nothing(rings):
    v = Verifier(rings["wams"], window_s=2.0)
    key = K.ctrl("A1")
    now = 5000.0
    good = seal(rings["A1"], key, cmd(), 100, now)
    o = v.check(key, "ctrl", "A1", None, good, now)
    v.commit(key, o)
    with pytest.raises(AuthError) as e:                      # the same envelope again
        v.check(key, "ctrl", "A1", None, good, now)
    assert e.value.code == "replay"
    # a forged envelope with a huge counter: refused, and the next genuine one still passes
    fake = KeyRing(me="A1", epoch=rings["A1"].epoch, send={"wams": b"x" * 32}, recv={})
    with pytest.raises(AuthError) as e:
        v.check(key, "ctrl", "A1", None, seal(fake, key, cmd(), 2**62, now), now)
    assert e.value.code == "bad_tag"
    v.commit(key, v.check(key, "ctrl", "A1", None, seal(rings["A1"], key, cmd(), 101, now), now))
    # A2's genuine signature on A1's key: a valid tag, no right to publish there
    with pytest.raises(AuthError) as e:
        v.check(key, "ctrl", "A1", None, seal(rings["A2"], key, cmd("A2"), 5, now), now)
    assert e.value.code == "not_allowed"
    # outside the time window, either way
    for t in (now - 2.5, now + 2.5):
        with pytest.raises(AuthError) as e:
            v.check(key, "ctrl", "A1", None, seal(rings["A1"], key, cmd(), 200, t), now)
        assert e.value.code == "window"


def test_key_files_are_owner_only_and_refused_otherwise(tmp_path, rings):
    paths = write_keyrings(rings, tmp_path / "keys")
    assert stat.S_IMODE(os.stat(tmp_path / "keys").st_mode) == 0o700
    for p in paths:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    r = KeyRing.load(tmp_path / "keys" / "A1.key", "A1")
    assert r.send == rings["A1"].send and r.recv == rings["A1"].recv and r.epoch == rings["A1"].epoch
    with pytest.raises(ValueError, match="not of 'A2'"):
        KeyRing.load(tmp_path / "keys" / "A1.key", "A2")
    os.chmod(paths[0], 0o644)
    with pytest.raises(ValueError, match="readable by others"):
        KeyRing.load(paths[0])
    (tmp_path / "bad.key").write_text("{}")
    os.chmod(tmp_path / "bad.key", 0o600)
    with pytest.raises(ValueError, match="malformed"):
        KeyRing.load(tmp_path / "bad.key")
    with pytest.raises(ValueError, match="cannot be read"):
        KeyRing.load(tmp_path / "missing.key")


def test_tags_are_truncated_hmac_sha256(rings):
    raw = seal(rings["A1"], K.ctrl("A1"), cmd(), 7, 1.0)
    import msgpack

    tags = msgpack.unpackb(raw, raw=False)[7]
    assert set(tags) == set(PROCS) and all(len(t) == TAG_BYTES for t in tags.values())
