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

import json
import logging
import queue
import time
from collections import Counter

import zenoh

from bus_schemas import Keys, Message, SchemaError, decode

log = logging.getLogger(__name__)


def zenoh_config(cfg, me: str) -> zenoh.Config:
    """Session configuration for process ``me`` of run configuration ``cfg``."""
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
    c = zenoh.Config.from_json5(json.dumps(conf))
    # a peer silent for 3 s is dropped (a killed process closes its sockets and is seen at once)
    c.insert_json5("transport/link/tx/lease", "3000")
    return c


class Bus:
    """One process's view of the bus (context manager)."""

    def __init__(self, cfg, me: str, registry=None):
        self.cfg = cfg
        self.me = me
        self.keys = Keys(cfg.run.id)
        self.registry = registry
        self.session = zenoh.open(zenoh_config(cfg, me))
        self._subs = []
        self._pubs = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._parsed: dict[str, object] = {}   # key -> ParsedKey, for the keys of this run seen
        self._token = None
        self._alive_sub = None
        self.alive: set[str] = set()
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
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - best effort on shutdown
                pass
        self._subs.clear()
        if self._alive_sub is not None:
            try:
                self._alive_sub.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._alive_sub = None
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
    def declare_alive(self) -> None:
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.me))

    def watch_alive(self) -> None:
        """Track which processes are alive (their liveliness tokens)."""
        def cb(sample):
            name = self.keys.parse_alive(str(sample.key_expr))
            if name is None:
                return
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                self.lost.append((time.monotonic(), name))
        self._alive_sub = self.session.liveliness().declare_subscriber(self.keys.alive_all(), cb, history=True)

    def gone_for(self, name: str) -> float:
        """Seconds since process ``name`` lost its liveliness token (0 if it is alive or was never seen)."""
        if name in self.alive:
            return 0.0
        t = [tl for tl, n in self.lost if n == name]
        return time.monotonic() - t[-1] if t else 0.0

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
    def publish(self, key: str, msg: Message) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(msg.pack())
        self.sent[msg.TYPE] += 1

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def subscribe(self, key: str) -> None:
        q = self._q

        def cb(sample):
            q.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))
        self._subs.append(self.session.declare_subscriber(key, cb))

    def recv(self, timeout: float | None = None):
        """Next valid message as (kind, key, message, wall arrival), or None on timeout.
        Invalid messages are dropped and counted, never raised."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            try:
                key, raw, t_wall = self._q.get(timeout=left) if left is None or left > 0 else self._q.get_nowait()
            except queue.Empty:
                return None
            parsed = self._parsed.get(key)
            if parsed is None:
                parsed = self.keys.parse(key)
                if parsed is None:
                    self.dropped[("unknown", "key")] += 1
                    continue
                if len(self._parsed) < 4096:
                    self._parsed[key] = parsed
            kind = parsed.kind
            expected = Keys.message_type(kind)
            if expected is None:
                continue
            try:
                msg = decode(raw, expected=expected, known=self.registry)
            except SchemaError as exc:
                self.dropped[(kind, exc.code or "schema")] += 1
                log.debug("%s: dropped a message on %s: %s", self.me, key, exc)
                continue
            # the key and the message must agree about the area
            area = getattr(msg, "area", None)
            if parsed.area is not None and area is not None and area != parsed.area:
                self.dropped[(kind, "area_mismatch")] += 1
                continue
            self.received[kind] += 1
            return kind, parsed, msg, t_wall

    def counters(self) -> dict[str, int]:
        out = {f"rx_{k}": v for k, v in self.received.items()}
        out.update({f"tx_{k}": v for k, v in self.sent.items()})
        for (k, why), v in self.dropped.items():
            out[f"drop_{k}_{why}"] = v
        out["dropped"] = int(sum(self.dropped.values()))
        return out
