"""Zenoh session of one process: loopback peer mode (or client through a router), typed publish and
receive with validation, drop counting, liveliness tokens.

Peer mode on 127.0.0.1 with multicast scouting off: every process listens on its own endpoint and
connects to all the others' (a full mesh, no router). Under docker-compose every process is a client
of the router instead, logged in with its own user and password (bus.user, bus.password_file), and
the router's access control restricts the keys each user may put on (docker/zenohd.json5). Received
samples go through a callback into a queue; ``recv`` decodes them and drops (and counts, per key kind
and reason) anything that does not validate, so no message can crash a receiver. Subscribers and
tokens are undeclared on close (a declared callback keeps Zenoh from exiting).
"""
from __future__ import annotations

import itertools
import json
import logging
import math
import queue
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from bus_schemas import KEY_MESSAGES, Keys, Message, SchemaError, decode
from bus_schemas.auth import RELAYED, AuthError, KeyRing, Verifier, seal
from plant.errors import SettingsError

log = logging.getLogger(__name__)


def zenoh_config(cfg, me: str) -> zenoh.Config:
    """Session configuration for process ``me`` of run configuration ``cfg`` (SettingsError if its
    TLS certificates are missing)."""
    b = cfg.bus
    if b.mode == "client":
        conf = {"mode": "client", "connect": {"endpoints": list(b.connect)},
                "scouting": {"multicast": {"enabled": False}}}
        if b.user:
            # Zenoh usrpwd login at the router, whose access control grants this user its keys
            with open(b.password_file, encoding="utf-8") as fh:
                password = fh.readline().strip()
            conf["transport"] = {"auth": {"usrpwd": {"user": b.user, "password": password}}}
    else:
        listen = [b.endpoints[me]] if me in b.endpoints else []
        others = [ep for name, ep in b.endpoints.items() if name != me] + list(b.connect)
        conf = {"mode": "peer", "listen": {"endpoints": listen}, "connect": {"endpoints": others},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}
    if b.tls:
        # every link over TLS with the run's certificates, both sides checked (gridmpc/runtime/tls.py)
        from .tls import tls_link_config

        if not b.tls_dir:
            raise SettingsError(f"bus tls is on but process {me} has no certificates: set bus.tls_dir "
                                f"(GRIDMPC_BUS_TLS_DIR; `gridmpc certs` makes them, `gridmpc launch --tls` does it per run)")
        conf.setdefault("transport", {})["link"] = {"tls": tls_link_config(b.tls_dir, me)}
    c = zenoh.Config.from_json5(json.dumps(conf))
    # a peer silent for 3 s is dropped (a killed process closes its sockets and is seen at once)
    c.insert_json5("transport/link/tx/lease", "3000")
    return c


MAX_QUEUE_BYTES = 256 << 20   # payload bytes waiting in one receiver's queue, all signers together


def key_path(cfg, me: str) -> Path:
    """The key file of process ``me``: ``bus.key_file``, else ``<bus.keys_dir>/<me>.key``."""
    b = cfg.bus
    if b.key_file:
        return Path(b.key_file)
    if not b.keys_dir:
        raise SettingsError(f"bus auth is on but process {me} has no key file: set bus.key_file or bus.keys_dir "
                            f"(GRIDMPC_BUS_KEY_FILE; `gridmpc keys` makes them, `gridmpc launch` does it per run)")
    return Path(b.keys_dir) / f"{me}.key"


def load_keyring(cfg, me: str) -> KeyRing:
    try:
        return KeyRing.load(key_path(cfg, me), me)
    except ValueError as exc:
        raise SettingsError(str(exc)) from None


class Received(tuple):
    """What ``Bus.recv`` returns: ``(kind, parsed key, message, wall arrival [monotonic s])``, and
    ``raw`` (the payload as received: the signed envelope with auth on), ``inner`` (the verified
    relayed original, or None), ``signer`` (None with auth off)."""

    def __new__(cls, kind, parsed, msg, t_wall, raw=None, inner=None, signer=None):
        self = super().__new__(cls, (kind, parsed, msg, t_wall))
        self.raw, self.inner, self.signer = raw, inner, signer
        return self


class _Bucket:
    __slots__ = ("tokens", "t")

    def __init__(self, tokens: float, t: float):
        self.tokens, self.t = tokens, t


class Bus:
    """One process's view of the bus (context manager)."""

    def __init__(self, cfg, me: str, registry=None):
        self.cfg = cfg
        self.me = me
        self.keys = Keys(cfg.run.id)
        self.registry = registry
        b = cfg.bus
        self.auth = bool(getattr(b, "auth", False))
        self.ring = load_keyring(cfg, me) if self.auth else None
        self.verifier = Verifier(self.ring, b.auth_window_s) if self.auth else None
        self.rate = float(getattr(b, "rate_limit", 0.0))
        self.max_queue = int(getattr(b, "max_queue", 20000))
        self._lock = threading.Lock()
        self._queued: Counter = Counter()        # signer -> messages waiting in the queue
        self._queued_bytes = 0
        self._buckets: dict[str, _Bucket] = {}
        self._ctr = itertools.count(time.time_ns() // 1000)   # envelope counter, upward across restarts
        self.session = zenoh.open(zenoh_config(cfg, me))
        self._subs = []
        self._pubs = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._parsed: dict[str, object] = {}   # key -> ParsedKey, for the keys of this run seen
        self._token = None
        self._alive_sub = None
        self._presence_sub = None
        self._beating = threading.Event()         # set: the claims stop (close)
        self._claim_now = threading.Event()       # set: claim at once (another process's token appeared)
        self._beat_thread = None
        self.lease = float(getattr(b, "presence_lease_s", 10.0))
        self._tokens: set[str] = set()               # names whose liveliness token is there
        self._beat: dict[str, float] = {}            # name -> monotonic time of its last verified presence claim
        self._gone: dict[str, float] = {}            # name -> monotonic time it was last seen to go
        self.lost: list[tuple[float, str]] = []
        self.dropped = Counter()      # (kind, reason) -> count
        self.received = Counter()     # kind -> count
        self.sent = Counter()         # kind -> count
        # sequence numbers start from the wall clock [us], so a restarted process continues upward
        # and its receivers' "sequence must increase" checks accept it
        self.seq = time.time_ns() // 1000

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if self._beat_thread is not None:
            self._beating.set()
            self._claim_now.set()
            self._beat_thread.join(timeout=2.0)
            self._beat_thread = None
            try:
                self._claim(up=False)       # a signed goodbye: receivers need not wait for the lease
            except Exception:  # noqa: BLE001 - best effort on shutdown
                pass
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - best effort on shutdown
                pass
        self._subs.clear()
        for attr in ("_alive_sub", "_presence_sub"):
            sub = getattr(self, attr)
            if sub is not None:
                try:
                    sub.undeclare()
                except Exception:  # noqa: BLE001
                    pass
                setattr(self, attr, None)
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._token = None
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._pubs.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------------ liveliness
    # A liveliness token carries no signature: anyone on the bus can declare alive/A1, and Zenoh
    # counts tokens per key, so a stranger's copy also hides the real one's going (no DELETE until
    # every copy is gone). With auth on, a process is therefore *present* only while its token is
    # there and it has made a signed Presence claim since it was last seen to go, the newest no
    # older than ``presence_lease_s``; it is gone at once when its token goes or it says goodbye
    # (signed), and at the latest ``presence_lease_s`` after its last claim. Claims are repeated
    # every lease / 5 by a thread of their own. A stranger can thus neither make a process present
    # nor keep a gone one present beyond the lease, nor make a present one go (a token's DELETE
    # comes only when its owner's copy goes too). Without auth: the tokens alone, as before.
    def declare_alive(self) -> None:
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.me))
        if self.auth and self._beat_thread is None:
            if self._alive_sub is None:
                self.watch_alive()      # to see newcomers' tokens (and answer them with a claim)
            self._claim(up=True)
            self._beat_thread = threading.Thread(target=self._beats, name=f"presence-{self.me}", daemon=True)
            self._beat_thread.start()

    def _claim(self, up: bool) -> None:
        from bus_schemas import Presence

        # seq 0: the envelope's counter orders the claims (this runs on a thread of its own)
        self.publish(self.keys.alive(self.me), Presence(sender=self.me, seq=0, t_meas=0.0,
                                                        t_send=time.time(), process=self.me, up=up))

    def _beats(self) -> None:
        """Claims every lease / 5, and at most 0.2 s after another process's token appears (so a
        process that just joined need not wait for the next round to see this one present)."""
        next_t = time.monotonic() + self.lease / 5
        while not self._beating.is_set():
            self._claim_now.wait(max(0.0, next_t - time.monotonic()))
            if self._beating.is_set():
                return
            self._claim_now.clear()
            try:
                self._claim(up=True)
            except Exception as exc:  # noqa: BLE001 - a closing session; the lease then runs out
                log.debug("%s: presence claim failed: %s", self.me, exc)
            now = time.monotonic()
            next_t = now + self.lease / 5
            self._beating.wait(0.2)          # a stranger's token going up and down cannot make it spin

    def watch_alive(self) -> None:
        """Track which processes are present (their liveliness tokens, and with auth on their
        signed presence claims); once per session (a second call does nothing)."""
        if self._alive_sub is not None:
            return

        def cb(sample):
            name = self.keys.parse_alive(str(sample.key_expr))
            if name is None:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._tokens.add(name)
                    if name != self.me:
                        self._claim_now.set()
                else:
                    self._tokens.discard(name)
                    self._went(name, time.monotonic())
        if self.auth:
            self._presence_sub = self.session.declare_subscriber(self.keys.alive_all(), self._on_claim)
        self._alive_sub = self.session.liveliness().declare_subscriber(self.keys.alive_all(), cb, history=True)

    def _went(self, name: str, t: float) -> None:
        """(under the lock) ``name`` was seen to go at monotonic time ``t``."""
        if self._gone.get(name, -math.inf) < t:
            self._gone[name] = t
            self.lost.append((t, name))

    def _on_claim(self, sample) -> None:
        """A Presence on alive/<name> (a Zenoh thread): verified as every message, then recorded."""
        from bus_schemas import Presence

        key = str(sample.key_expr)
        parsed = self._parse(key)
        if parsed is None or parsed.kind != "alive":
            self._count("alive", "key")
            return
        raw = sample.payload.to_bytes()
        try:
            o = self.verifier.check(key, "alive", None, parsed.name, raw, time.time())
            msg = decode(o.msg, expected=Presence, known=self.registry)
            if msg.sender != o.signer or msg.process != o.signer or o.inner is not None:
                raise AuthError("a claim about another process", "not_allowed")
            self.verifier.commit(key, o)
        except AuthError as exc:
            self._count("alive", f"auth_{exc.code}")
            return
        except SchemaError as exc:
            self._count("alive", exc.code or "schema")
            return
        t = time.monotonic()
        with self._lock:
            self.received["alive"] += 1
            if msg.up:
                self._beat[parsed.name] = t
            else:
                self._beat.pop(parsed.name, None)
                self._went(parsed.name, t)

    def _present(self, name: str, now: float) -> bool:
        if name not in self._tokens:
            return False
        if not self.auth:
            return True
        b = self._beat.get(name)
        return b is not None and b > self._gone.get(name, -math.inf) and now - b <= self.lease

    @property
    def alive(self) -> set[str]:
        """The processes present now (a fresh set)."""
        now = time.monotonic()
        with self._lock:
            names = self._tokens | set(self._beat)
            return {n for n in names if self._present(n, now)}

    def gone_for(self, name: str) -> float:
        """Seconds since process ``name`` stopped being present (0 if it is present or was never seen)."""
        now = time.monotonic()
        with self._lock:
            if self._present(name, now):
                return 0.0
            t = [self._gone.get(name, -math.inf)]
            b = self._beat.get(name)
            if self.auth and b is not None and name in self._tokens:
                t.append(b + self.lease)          # its claims ran out while a token is still there
            t = max(t)
        return now - t if t > -math.inf else 0.0

    def wait_for(self, names, timeout: float) -> bool:
        """Wait until every process in ``names`` is alive; False on timeout."""
        end = time.monotonic() + timeout
        names = set(names)
        while time.monotonic() < end:
            if names <= self.alive:
                return True
            time.sleep(0.01)
        return names <= self.alive

    # ------------------------------------------------------------------ publish / receive
    def publish(self, key: str, msg: Message, relay: bytes | None = None) -> None:
        """Publish ``msg`` on ``key``, signed (auth on); ``relay``: the envelope of the original this
        message forwards (``Received.raw``), carried unchanged inside the signed envelope."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        payload = msg.pack()
        if self.auth:
            payload = seal(self.ring, key, payload, next(self._ctr), time.time(), inner=relay)
        pub.put(payload)
        self.sent[msg.TYPE] += 1

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def subscribe(self, key: str) -> None:
        def cb(sample):
            self._admit(str(sample.key_expr), sample.payload.to_bytes())
        self._subs.append(self.session.declare_subscriber(key, cb))

    def _count(self, kind: str, why: str) -> None:
        with self._lock:
            self.dropped[(kind, why)] += 1

    def _parse(self, key: str):
        parsed = self._parsed.get(key)
        if parsed is None:
            parsed = self.keys.parse(key)
            if parsed is not None and len(self._parsed) < 4096:
                self._parsed[key] = parsed
        return parsed

    def _admit(self, key: str, raw: bytes) -> None:
        """Subscriber callback (a Zenoh thread): verify, rate-limit and queue one sample."""
        t_mono = time.monotonic()
        parsed = self._parse(key)
        if parsed is None:
            self._count("unknown", "key")
            return
        kind = parsed.kind
        signer, msg, inner = "?", raw, None
        if self.auth:
            try:
                o = self.verifier.check(key, kind, parsed.area, parsed.name, raw, time.time())
            except AuthError as exc:
                self._count(kind, f"auth_{exc.code}")
                log.debug("%s: rejected a message on %s: %s", self.me, key, exc)
                return
            signer, msg, inner = o.signer, o.msg, o.inner
            if inner is not None:
                if kind not in RELAYED:
                    self._count(kind, "auth_inner")
                    return
                okind = RELAYED[kind]
                okey = f"{self.keys.prefix}/{okind}/{parsed.area}"
                try:
                    inner = self.verifier.check(okey, okind, parsed.area, None, inner, time.time(), replay=False)
                except AuthError as exc:
                    self._count(kind, f"auth_inner_{exc.code}")
                    return
            try:
                self.verifier.commit(key, o)
            except AuthError as exc:
                self._count(kind, f"auth_{exc.code}")
                return
        n = len(raw)
        with self._lock:
            if self.rate > 0:
                b = self._buckets.get(signer)
                if b is None:
                    b = self._buckets[signer] = _Bucket(self.rate, t_mono)
                b.tokens = min(self.rate, b.tokens + (t_mono - b.t) * self.rate)
                b.t = t_mono
                if b.tokens < 1.0:
                    self.dropped[(kind, "rate")] += 1
                    return
                b.tokens -= 1.0
            if self._queued[signer] >= self.max_queue or self._queued_bytes + n > MAX_QUEUE_BYTES:
                self.dropped[(kind, "queue_full")] += 1
                return
            self._queued[signer] += 1
            self._queued_bytes += n
        self._q.put((key, parsed, msg, inner, signer, t_mono, raw))

    def recv(self, timeout: float | None = None):
        """Next valid message as (kind, key, message, wall arrival), or None on timeout.
        Invalid messages are dropped and counted, never raised."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            try:
                item = self._q.get(timeout=left) if left is None or left > 0 else self._q.get_nowait()
            except queue.Empty:
                return None
            key, parsed, payload, inner_o, signer, t_wall, raw = item
            with self._lock:
                self._queued[signer] -= 1
                self._queued_bytes -= len(raw)
            kind = parsed.kind
            expected = Keys.message_type(kind)
            if expected is None:
                continue
            try:
                msg = decode(payload, expected=expected, known=self.registry)
            except SchemaError as exc:
                self._count(kind, exc.code or "schema")
                log.debug("%s: dropped a message on %s: %s", self.me, key, exc)
                continue
            # the key and the message must agree about the area
            area = getattr(msg, "area", None)
            if parsed.area is not None and area is not None and area != parsed.area:
                self._count(kind, "area_mismatch")
                continue
            inner = None
            if self.auth:
                # the signer is who the message says it is from (and, for a status, what it is about)
                if msg.sender != signer or getattr(msg, "process", signer) != signer:
                    self._count(kind, "auth_sender")
                    continue
                if inner_o is not None:
                    try:
                        inner = decode(inner_o.msg, expected=KEY_MESSAGES[RELAYED[kind]], known=self.registry)
                    except SchemaError as exc:
                        self._count(kind, f"inner_{exc.code or 'schema'}")
                        continue
                    if inner.sender != inner_o.signer or getattr(inner, "area", parsed.area) != parsed.area:
                        self._count(kind, "auth_inner_sender")
                        continue
            self.received[kind] += 1
            return Received(kind, parsed, msg, t_wall, raw=raw, inner=inner, signer=None if signer == "?" else signer)

    def counters(self) -> dict[str, int]:
        out = {f"rx_{k}": v for k, v in self.received.items()}
        out.update({f"tx_{k}": v for k, v in self.sent.items()})
        with self._lock:
            dropped = dict(self.dropped)
        for (k, why), v in dropped.items():
            out[f"drop_{k}_{why}"] = v
        out["dropped"] = int(sum(dropped.values()))
        out["rejected_auth"] = int(sum(v for (_k, why), v in dropped.items() if why.startswith("auth_")))
        return out
