"""End-to-end message authentication: every payload on the bus is an envelope signed by its publisher.

Keys. Every pair of processes (sender S, receiver R) of a run shares its own 32-byte key
K(S, R) = HMAC-SHA256(master, "gridmpc-pair\\0" S "\\0" R), derived from the run's master secret by
whoever generates the keys (``gridmpc launch`` for every run, ``gridmpc keys`` for docker-compose);
the master secret itself is never written. Process P's key file holds only K(P, X) (to sign) and
K(X, P) (to verify) for every process X of the run, with the key set's ``epoch`` (a random id).
So a process can verify what was signed *for it*, and forge nothing that another process would
accept: the WAMS, which relays A1's commands, holds K(A1, wams) but not K(A1, plant), and cannot
make the plant accept a command A1 did not sign.

Envelope (msgpack array): ``["GA1", epoch, signer, ctr, t_wall, msg, inner, tags]``

* ``signer`` the publishing process, ``ctr`` its envelope counter (strictly increasing per signer
  and key: starts from the wall clock in µs, so a restarted process continues upward), ``t_wall``
  its Unix time at signing [s], ``msg`` the message bytes (``Message.pack()``), ``inner`` the
  original envelope of a relayed message (the WAMS relays the controllers' commands into
  ``act/<area>`` and the plant's state snapshots into ``dstate/<area>`` unchanged) or nil,
  ``tags`` receiver -> the first 16 bytes of HMAC-SHA256(K(signer, receiver), digest).
* ``digest`` = SHA-256 over the msgpack of ``["GA1", epoch, key expression, signer, ctr, t_wall,
  len(msg), len(inner)]`` followed by ``msg`` and ``inner``: the signature covers the payload,
  the relayed original and the key expression (a message replayed on another key fails).

:class:`Verifier` checks, in this order, before anything of the message is decoded: envelope form,
epoch, known signer, tag (constant-time compare), that the signer may publish on the key
(:func:`may_publish`, the same table as the router's access control), the time window
(``|t_wall - now| <= window_s``) and the counter (greater than the last one accepted from that
signer on that key); the counter's high-water mark moves (:meth:`Verifier.commit`) only after all
of these and the relayed original passed, so a forged counter can never lock a sender out. Failures raise :class:`AuthError` with a stable code
(``AUTH_CODES``). Stdlib ``hmac``/``hashlib`` and msgpack only.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import threading
from dataclasses import dataclass, field
from pathlib import Path

import msgpack

__all__ = ["AuthError", "AUTH_CODES", "KeyRing", "Verifier", "Opened", "seal", "unseal", "may_publish",
           "RELAYED", "generate_keyrings", "write_keyrings", "pair_key", "TAG_BYTES"]

MAGIC = "GA1"
TAG_BYTES = 16
MAX_ENVELOPE_BYTES = (1 << 20) * 2 + 65536   # two messages of the 1 MiB limit and the tags
AUTH_CODES = ("format", "epoch", "signer", "no_tag", "bad_tag", "not_allowed", "window", "replay", "inner")
#: relaying key kind -> key kind of the original it carries (the WAMS relays without re-signing)
RELAYED = {"act": "ctrl", "dstate": "state"}


class AuthError(ValueError):
    """An envelope that must not be acted on; ``code`` is one of ``AUTH_CODES``."""

    def __init__(self, text: str, code: str):
        super().__init__(text)
        self.code = code


def pair_key(master: bytes, sender: str, receiver: str) -> bytes:
    """K(sender, receiver) of a run's master secret."""
    return hmac.digest(master, b"gridmpc-pair\0" + sender.encode() + b"\0" + receiver.encode(), "sha256")


@dataclass
class KeyRing:
    """The keys of one process: ``send[r]`` = K(me, r), ``recv[s]`` = K(s, me)."""

    me: str
    epoch: str
    send: dict[str, bytes] = field(repr=False)
    recv: dict[str, bytes] = field(repr=False)

    def to_json(self) -> str:
        return json.dumps({"format": "gridmpc-keys-1", "me": self.me, "epoch": self.epoch,
                           "send": {k: v.hex() for k, v in self.send.items()},
                           "recv": {k: v.hex() for k, v in self.recv.items()}}, indent=1)

    @classmethod
    def load(cls, path: str | os.PathLike, me: str | None = None) -> "KeyRing":
        """Read a key file; ValueError (with the reason) if it is unreadable, malformed, readable by
        group or others, or belongs to another process than ``me``."""
        p = Path(path)
        try:
            st = p.stat()
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"key file {p} cannot be read: {exc}") from None
        if st.st_mode & 0o077:
            raise ValueError(f"key file {p} is readable by others (mode {st.st_mode & 0o777:o}); it must be 0600")
        try:
            d = json.loads(text)
            if d.get("format") != "gridmpc-keys-1":
                raise ValueError("not a gridmpc key file")
            ring = cls(me=str(d["me"]), epoch=str(d["epoch"]),
                       send={str(k): bytes.fromhex(v) for k, v in d["send"].items()},
                       recv={str(k): bytes.fromhex(v) for k, v in d["recv"].items()})
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"key file {p} is malformed: {exc}") from None
        if me is not None and ring.me != me:
            raise ValueError(f"key file {p} holds the keys of {ring.me!r}, not of {me!r}")
        return ring


def generate_keyrings(principals, master: bytes | None = None) -> dict[str, KeyRing]:
    """Key rings of every process of a run from a fresh (or given) master secret."""
    names = sorted(set(principals))
    master = secrets.token_bytes(32) if master is None else master
    epoch = hashlib.sha256(b"gridmpc-epoch\0" + master).hexdigest()[:16]
    return {p: KeyRing(me=p, epoch=epoch, send={r: pair_key(master, p, r) for r in names},
                       recv={s: pair_key(master, s, p) for s in names}) for p in names}


def write_keyrings(rings: dict[str, KeyRing], folder: str | os.PathLike) -> list[Path]:
    """One ``<process>.key`` per ring in ``folder`` (created 0700), each written 0600 from the start."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    out = []
    for name, ring in rings.items():
        path = d / f"{name}.key"
        tmp = d / f".{name}.key.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(ring.to_json())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
        out.append(path)
    return out


def _packb(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _digest(epoch: str, key: str, signer: str, ctr: int, t: float, msg: bytes, inner: bytes | None) -> bytes:
    h = hashlib.sha256(_packb([MAGIC, epoch, key, signer, ctr, t, len(msg), len(inner or b"")]))
    h.update(msg)
    if inner:
        h.update(inner)
    return h.digest()


def seal(ring: KeyRing, key: str, msg: bytes, ctr: int, t_wall: float, inner: bytes | None = None) -> bytes:
    """The signed envelope of ``msg`` published by ``ring.me`` on ``key`` (a tag for every receiver)."""
    d = _digest(ring.epoch, key, ring.me, ctr, t_wall, msg, inner)
    tags = {r: hmac.digest(k, d, "sha256")[:TAG_BYTES] for r, k in ring.send.items()}
    return _packb([MAGIC, ring.epoch, ring.me, ctr, t_wall, msg, inner, tags])


@dataclass(frozen=True)
class Opened:
    """A verified envelope: who signed it, its counter and time, the message bytes, the relayed
    original envelope (or None)."""
    signer: str
    ctr: int
    t_wall: float
    msg: bytes
    inner: bytes | None


def unseal(ring: KeyRing, key: str, raw) -> Opened:
    """Check the form, epoch, signer and this receiver's tag of an envelope (not the time window,
    counter or publishing rights: :class:`Verifier`). AuthError otherwise."""
    try:
        if len(raw) > MAX_ENVELOPE_BYTES:
            raise AuthError(f"envelope of {len(raw)} bytes", "format")
        obj = msgpack.unpackb(raw, raw=False, use_list=True, strict_map_key=True, timestamp=0, max_ext_len=0,
                              max_array_len=64, max_map_len=4096, max_str_len=4096,
                              max_bin_len=MAX_ENVELOPE_BYTES)
    except AuthError:
        raise
    except Exception:  # noqa: BLE001 - any undecodable input is a format error
        raise AuthError("not a signed envelope", "format") from None
    if not (isinstance(obj, list) and len(obj) == 8 and obj[0] == MAGIC):
        raise AuthError("not a signed envelope", "format")
    _m, epoch, signer, ctr, t, msg, inner, tags = obj
    if (not isinstance(epoch, str) or not isinstance(signer, str) or type(ctr) is not int
            or not isinstance(t, float) or not isinstance(msg, bytes) or not (inner is None or isinstance(inner, bytes))
            or not isinstance(tags, dict)):
        raise AuthError("malformed envelope", "format")
    if epoch != ring.epoch:
        raise AuthError(f"key epoch {epoch[:16]!r} is not this run's", "epoch")
    k = ring.recv.get(signer)
    if k is None:
        raise AuthError(f"signer {signer[:64]!r} has no key here", "signer")
    tag = tags.get(ring.me)
    if not isinstance(tag, bytes):
        raise AuthError(f"no tag for {ring.me}", "no_tag")
    want = hmac.digest(k, _digest(epoch, key, signer, ctr, t, msg, inner), "sha256")[:TAG_BYTES]
    if not hmac.compare_digest(want, tag):
        raise AuthError(f"bad signature of {signer}", "bad_tag")
    return Opened(signer, ctr, t, msg, inner)


def may_publish(kind: str, area: str | None, name: str | None, signer: str) -> bool:
    """Whether ``signer`` may publish on a key of this kind (the router's access-control table of
    docker/zenohd.json5, enforced by every receiver): the plant its measurements, snapshots, clock
    and rows, the WAMS what it forwards, a controller only its own area's commands and estimates, every
    process only its own status and presence, the injector and the launcher the faults, the operator
    its commands."""
    if kind in ("pmu", "pmub", "state", "clock", "trace"):
        return signer == "plant"
    if kind in ("pdc", "dstate", "act", "tie"):
        return signer == "wams"
    if kind in ("ctrl", "est"):
        return signer == area
    if kind in ("status", "alive"):
        return signer == name
    if kind == "fault":
        return signer in ("injector", "launcher")
    if kind == "fault_ack":
        return signer in ("plant", "wams", "launcher")
    if kind == "op":
        return signer == "operator"
    return False


class Verifier:
    """A receiver's checks of every envelope (thread-safe: Zenoh calls back from several threads)."""

    def __init__(self, ring: KeyRing, window_s: float = 10.0):
        self.ring = ring
        self.window_s = float(window_s)
        self._hwm: dict[tuple[str, str], int] = {}     # (signer, key) -> last counter accepted
        self._lock = threading.Lock()

    def check(self, key: str, kind: str, area: str | None, name: str | None, raw, now: float,
              replay: bool = True) -> Opened:
        """Verify an envelope received on ``key`` (already parsed into kind/area/name) at Unix time
        ``now``; AuthError with the first check that failed. ``replay=False``: no counter check
        (a relayed original, whose freshness the receiver checks on its own fields)."""
        o = unseal(self.ring, key, raw)
        if not may_publish(kind, area, name, o.signer):
            raise AuthError(f"{o.signer} may not publish on {kind}", "not_allowed")
        if not abs(o.t_wall - now) <= self.window_s:
            raise AuthError(f"signed {now - o.t_wall:+.1f} s ago, outside the {self.window_s:g} s window", "window")
        if replay:
            with self._lock:
                last = self._hwm.get((o.signer, key))
            if last is not None and o.ctr <= last:
                raise AuthError(f"counter {o.ctr} of {o.signer} not above {last}", "replay")
        return o

    def commit(self, key: str, o: Opened) -> None:
        """Raise the counter's high-water mark of (signer, key) to an envelope's: call it once the
        whole message passed (AuthError ``replay`` if another thread got a newer one in first)."""
        with self._lock:
            last = self._hwm.get((o.signer, key))
            if last is not None and o.ctr <= last:
                raise AuthError(f"counter {o.ctr} of {o.signer} not above {last}", "replay")
            if len(self._hwm) < 65536:
                self._hwm[(o.signer, key)] = o.ctr
