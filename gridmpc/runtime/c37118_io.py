"""C37.118.2 over the network: the run's PMUs served as a stream (a PMU/PDC server), and streams
ingested as the WAMS's measurement source. The frames themselves: ``wams.c37118`` and
``wams.c37118_map``.

Server (``C37Server``; the plant runs one with ``[wams] c37118_serve = "HOST:PORT"``): one stream,
IDCODE ``c37118_idcode``, one PMU block per PMU of the run with the IDCODEs of
``c37118_idcodes``, on TCP and (``c37118_udp``) UDP at the same port. It answers command frames
as a PMU does: "send CFG-1"/"send CFG-2"/"send CFG-3" (the configuration), "send header" (a text
naming the run), "data on"/"data off" (per TCP connection, per UDP peer address); extended frames
are counted and ignored, as are commands for another IDCODE. Data frames go out as the plant
measures (``publish``). Bad clients: garbage and bad-CRC bytes are dropped and counted; a
connection sending more than ``flood_bytes_s`` bytes in a second is closed (``flood_closed``), one
that has not turned data on after ``idle_s`` is closed (``idle_closed``), one that does not read
fast enough loses frames (``slow_drops``, output held to ``max_outbuf`` bytes), at most
``max_clients`` at once (``refused``).

Ingest (``C37Source``, one per ``HOST:PORT`` of ``c37118_source``; ``udp:HOST:PORT`` for UDP): a
thread that connects, asks for CFG-2, turns data on and decodes every data frame into the run's
PMU readings (``StreamDecoder``), queued for the WAMS with their wall arrival time. It never
assumes one frame per recv (``FrameSplitter``); a silent peer (nothing for ``silent_s`` once data
flowed, for ``start_s`` before the first data frame: the run may not have started yet) or a
closed connection is reconnected with back-off; a new CFG-2, or a block flagged "configuration
change", makes it ask for the configuration again. In real time the streams' epoch is the plant's
clock start (``set_epoch``, from its first ClockTick): data frames that arrive before it is known
are held and decoded once it is. Frames of another IDCODE, with a bad CRC,
truncated, oversize, out of order or that do not match the configuration are dropped and counted.
"""
from __future__ import annotations

import logging
import math
import queue
import selectors
import socket
import threading
import time
from collections import Counter, deque

from wams import c37118 as c
from wams.c37118_map import StreamDecoder, StreamEncoder, StreamSettings, default_idcodes

log = logging.getLogger(__name__)

FORMATS = {"float-polar": (True, True), "float-rect": (True, False), "int-polar": (False, True),
           "int-rect": (False, False)}


def parse_endpoint(s: str) -> tuple[str, str, int, int | None]:
    """``[udp:|tcp:]HOST:PORT[/IDCODE]`` -> (transport, host, port, idcode or None)."""
    if not isinstance(s, str) or not s.strip():
        raise ValueError(f"C37.118 endpoint must be HOST:PORT, got {s!r}")
    s = s.strip()
    proto = "tcp"
    for p in ("udp:", "tcp:"):
        if s.startswith(p):
            proto, s = p[:3], s[4:]
    idc = None
    if "/" in s:
        s, tail = s.rsplit("/", 1)
        if not tail.isdigit() or not 1 <= int(tail) <= 65534:
            raise ValueError(f"C37.118 endpoint {s!r}: IDCODE {tail!r} must be in 1..65534")
        idc = int(tail)
    host, sep, port = s.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"C37.118 endpoint must be HOST:PORT (port 0..65535), got {s!r}")
    return proto, host.strip("[]"), int(port), idc


def parse_idcodes(text: str) -> dict[str, int]:
    """``"B1=1001,G3=17"`` -> {"B1": 1001, "G3": 17}; SettingsError naming the bad item."""
    from plant.errors import SettingsError

    out: dict[str, int] = {}
    for item in (x.strip() for x in str(text).split(",")):
        if not item:
            continue
        pid, sep, code = item.partition("=")
        pid, code = pid.strip(), code.strip()
        if not sep or not pid or not code.isdigit() or not 1 <= int(code) <= 65534:
            raise SettingsError(f"--c37118-idcodes: {item!r} must be PMU=IDCODE with IDCODE in 1..65534")
        if pid in out:
            raise SettingsError(f"--c37118-idcodes: PMU {pid!r} given twice")
        out[pid] = int(code)
    return out


def settings_of(cfg) -> StreamSettings:
    """The stream settings of a run configuration ([wams] c37118_* fields)."""
    w = cfg.wams
    floats, polar = FORMATS[w.c37118_format]
    return StreamSettings(idcode=int(w.c37118_idcode), epoch=int(w.c37118_epoch), rate=w.pmu_rate,
                          base_kv=float(w.c37118_base_kv), floats=floats, polar=polar)


def run_pmus(ctx) -> list:
    return [p for s in ctx.specs for p in s.pmus]


def idcodes_of(ctx) -> dict[str, int]:
    """The run's PMU IDCODEs: ``[wams.c37118_idcodes]`` where given, else 1001, 1002, ... in order."""
    given = dict(ctx.cfg.wams.c37118_idcodes or {})
    out = default_idcodes(run_pmus(ctx))
    out.update({k: int(v) for k, v in given.items()})
    return out


def summary_of(cfg, plant_counters: dict | None = None) -> dict:
    """What summary.json says about the run's C37.118 streams (``epoch``: the real-time plant's
    clock start where it reported one, else the configured epoch)."""
    w = cfg.wams
    if not (w.c37118_serve or w.source == "c37118"):
        return {}
    epoch = (plant_counters or {}).get("c37118_epoch", w.c37118_epoch)
    return {"source": w.source, "serve": w.c37118_serve, "sources": list(w.c37118_source),
            "stream_idcode": w.c37118_idcode, "pmu_idcodes": dict(w.c37118_idcodes), "format": w.c37118_format,
            "epoch": epoch, "base_kv": w.c37118_base_kv, "rate": w.pmu_rate}


# ============================================================================================ server
class _Client:
    def __init__(self, sock, addr):
        self.sock = sock
        self.fd = sock.fileno()
        self.addr = addr
        self.split = c.FrameSplitter(max_size=4096)
        self.out = bytearray()
        self.data_on = False
        self.t0 = time.monotonic()
        self.win_t = self.t0
        self.win_bytes = 0


class C37Server:
    """See the module docstring. ``start()`` binds (port 0: any free port, see ``port``) and runs
    the command thread; ``publish(t, readings)`` sends a data frame; ``close()`` stops."""

    def __init__(self, encoder: StreamEncoder, host: str = "127.0.0.1", port: int = 4712, *, udp: bool = True,
                 header: str = "gridmpc", max_clients: int = 16, max_outbuf: int = 1 << 20,
                 flood_bytes_s: int = 65536, idle_s: float = 60.0):
        self.enc = encoder
        self.host, self.port, self.udp_on = host, port, udp
        self.header = header
        self.max_clients, self.max_outbuf = max_clients, max_outbuf
        self.flood_bytes_s, self.idle_s = flood_bytes_s, idle_s
        self.counters = Counter()
        self.clients: dict[int, _Client] = {}
        self.udp_peers: set = set()
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self.sel = selectors.DefaultSelector()
        self.tcp = self.udp = None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "C37Server":
        fam = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self.tcp = socket.socket(fam, socket.SOCK_STREAM)
        self.tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.tcp.bind((self.host, self.port))
        self.port = self.tcp.getsockname()[1]
        self.tcp.listen(8)
        self.tcp.setblocking(False)
        self.sel.register(self.tcp, selectors.EVENT_READ, "accept")
        if self.udp_on:
            self.udp = socket.socket(fam, socket.SOCK_DGRAM)
            self.udp.bind((self.host, self.port))
            self.udp.setblocking(False)
            self.sel.register(self.udp, selectors.EVENT_READ, "udp")
        self._thread = threading.Thread(target=self._loop, name="c37118-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self.lock:
            for cl in list(self.clients.values()):
                self._drop(cl, None)
        for s in (self.tcp, self.udp):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self.sel.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ---------------------------------------------------------------- data
    def publish(self, t: float, readings) -> int:
        """Send the data frame of instant t to every peer with data on; returns its size."""
        with self.lock:
            if not self.clients and not self.udp_peers:
                return 0
        try:
            frame = self.enc.data_frame(t, readings)
        except c.C37Error as exc:
            self.counters["encode_errors"] += 1
            log.warning("C37.118 data frame at t=%.3f not sent: %s", t, exc)
            return 0
        self.counters["data_frames"] += 1
        with self.lock:
            for cl in list(self.clients.values()):
                if cl.data_on:
                    self._send(cl, frame, data=True)
            for addr in list(self.udp_peers):
                try:
                    self.udp.sendto(frame, addr)
                except OSError:
                    self.counters["udp_send_errors"] += 1
        return len(frame)

    def publish_readings(self, readings) -> None:
        """Readings of one or more instants: one data frame per instant, in time order."""
        by_t: dict[float, list] = {}
        for r in readings:
            by_t.setdefault(round(r.t, 9), []).append(r)
        for t in sorted(by_t):
            self.publish(by_t[t][0].t, by_t[t])

    def _send(self, cl: _Client, frame: bytes, data: bool = False) -> None:
        """Caller holds the lock."""
        if cl.out:
            if data and len(cl.out) + len(frame) > self.max_outbuf:
                self.counters["slow_drops"] += 1
                return
            cl.out += frame
            return
        try:
            n = cl.sock.send(frame)
        except BlockingIOError:
            n = 0
        except OSError:
            self._drop(cl, "send_errors")
            return
        if n < len(frame):
            cl.out += frame[n:]

    def _drop(self, cl: _Client, why: str | None) -> None:
        if why:
            self.counters[why] += 1
        self.clients.pop(cl.fd, None)
        try:
            self.sel.unregister(cl.sock)
        except (KeyError, ValueError, OSError):
            pass
        try:
            cl.sock.close()
        except OSError:
            pass

    # ---------------------------------------------------------------- commands
    def _reply(self, cmd: c.Command) -> bytes | None | str:
        k = cmd.cmd
        if k == c.CMD_SEND_CFG2:
            return self.enc.config_frame(c.CFG2)
        if k == c.CMD_SEND_CFG1:
            return self.enc.config_frame(c.CFG1)
        if k == c.CMD_SEND_CFG3:
            return self.enc.config_frame(c.CFG3)
        if k == c.CMD_SEND_HEADER:
            return self.enc.header_frame(self.header)
        if k in (c.CMD_DATA_ON, c.CMD_DATA_OFF):
            return "on" if k == c.CMD_DATA_ON else "off"
        self.counters["unsupported_commands"] += 1
        return None

    def _commands(self, frames: list[bytes]):
        for f in frames:
            try:
                head = c.peek_head(f)
                if head.kind != c.COMMAND:
                    self.counters["not_commands"] += 1
                    continue
                cmd = c.unpack_command(f, head)
            except c.C37Error as exc:
                self.counters[f"bad_{exc.code}"] += 1
                continue
            if head.idcode != self.enc.st.idcode:
                self.counters["wrong_idcode"] += 1
                continue
            self.counters["commands"] += 1
            yield self._reply(cmd)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                for cl in self.clients.values():
                    want = selectors.EVENT_READ | (selectors.EVENT_WRITE if cl.out else 0)
                    try:
                        self.sel.modify(cl.sock, want, cl)
                    except (KeyError, ValueError, OSError):
                        pass
            try:
                events = self.sel.select(timeout=0.05)
            except OSError:
                break
            now = time.monotonic()
            with self.lock:
                for key, mask in events:
                    what = key.data
                    if what == "accept":
                        self._accept()
                    elif what == "udp":
                        self._udp()
                    elif isinstance(what, _Client) and what.fd in self.clients:
                        if mask & selectors.EVENT_WRITE:
                            self._flush(what)
                        if mask & selectors.EVENT_READ and what.fd in self.clients:
                            self._read(what, now)
                for cl in list(self.clients.values()):
                    if not cl.data_on and now - cl.t0 > self.idle_s:
                        self._drop(cl, "idle_closed")

    def _accept(self) -> None:
        try:
            sock, addr = self.tcp.accept()
        except OSError:
            return
        if len(self.clients) >= self.max_clients:
            self.counters["refused"] += 1
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        cl = _Client(sock, addr)
        self.clients[cl.fd] = cl
        self.sel.register(sock, selectors.EVENT_READ, cl)
        self.counters["connections"] += 1

    def _flush(self, cl: _Client) -> None:
        try:
            n = cl.sock.send(cl.out)
        except BlockingIOError:
            return
        except OSError:
            self._drop(cl, "send_errors")
            return
        del cl.out[:n]

    def _read(self, cl: _Client, now: float) -> None:
        try:
            data = cl.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(cl, "disconnects")
            return
        if now - cl.win_t > 1.0:
            cl.win_t, cl.win_bytes = now, 0
        cl.win_bytes += len(data)
        if cl.win_bytes > self.flood_bytes_s:
            self._drop(cl, "flood_closed")
            return
        before = cl.split.skipped, cl.split.crc
        frames = cl.split.feed(data)
        self.counters["garbage_bytes"] += cl.split.skipped - before[0]
        self.counters["bad_crc"] += cl.split.crc - before[1]
        for r in self._commands(frames):
            if r is None:
                continue
            if r in ("on", "off"):
                cl.data_on = r == "on"
                continue
            self._send(cl, r)

    def _udp(self) -> None:
        for _ in range(64):
            try:
                data, addr = self.udp.recvfrom(65536)
            except (BlockingIOError, OSError):
                return
            sp = c.FrameSplitter(max_size=4096)
            frames = sp.feed(data)
            self.counters["garbage_bytes"] += sp.skipped
            self.counters["bad_crc"] += sp.crc
            for r in self._commands(frames):
                if r in ("on", "off"):
                    if r == "on" and addr not in self.udp_peers and len(self.udp_peers) >= self.max_clients:
                        self.counters["refused"] += 1
                    elif r == "on":
                        self.udp_peers.add(addr)
                    else:
                        self.udp_peers.discard(addr)
                elif r is not None:
                    try:
                        self.udp.sendto(r, addr)
                    except OSError:
                        self.counters["udp_send_errors"] += 1


def server_for(ctx, header: str = "") -> C37Server:
    """The run's PMU server (not started) from its configuration."""
    _proto, host, port, _idc = parse_endpoint(ctx.cfg.wams.c37118_serve)
    enc = StreamEncoder(run_pmus(ctx), idcodes_of(ctx), settings_of(ctx.cfg))
    text = header or (f"gridmpc run {ctx.cfg.run.id}: case {ctx.cfg.run.case}, scenario {ctx.cfg.run.scenario}; "
                      f"{len(enc.pmus)} PMUs, per unit on {enc.st.s_base_mva:g} MVA and {enc.st.base_kv:g} kV; "
                      f"simulation time 0 = UNIX {enc.st.epoch}")
    return C37Server(enc, host, port, udp=bool(ctx.cfg.wams.c37118_udp), header=text)


# ============================================================================================ ingest
class C37Source:
    """One ingested stream (see the module docstring). Readings go to ``out`` as
    ``(wall arrival time, [PMUReading, ...])``."""

    def __init__(self, endpoint: str, pmus, idcodes, settings: StreamSettings, out: queue.SimpleQueue, *,
                 silent_s: float = 2.0, cfg_timeout_s: float = 2.0, max_queue: int = 10000,
                 wait_epoch: bool = False, start_s: float = 60.0):
        self.proto, self.host, self.port, idc = parse_endpoint(endpoint)
        self.endpoint = endpoint
        self.idcode = idc or settings.idcode
        self.pmus, self.idcodes, self.st = list(pmus), dict(idcodes), settings
        self.out = out
        self.silent_s, self.cfg_timeout_s, self.max_queue = silent_s, cfg_timeout_s, max_queue
        self.start_s = start_s          # silence allowed before the first data frame (the run's start-up)
        self.counters = Counter()
        self.decoder: StreamDecoder | None = None
        self._stop = threading.Event()
        self._thread = None
        self.sock = None
        self.connected = threading.Event()    # set while data flows (a decoder is in place)
        # wait_epoch: the run's clock (simulation time 0 as a UNIX second) is not known yet; data
        # data frames are held (``held_before_epoch``, at most ``max_held``; older ones dropped,
        # ``before_epoch``) until ``set_epoch``, then decoded in order
        self.epoch: int | None = None if wait_epoch else settings.epoch
        self._held: deque = deque()
        self.max_held = 256

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        dec = self.decoder
        if dec is not None:
            dec.epoch = self.epoch

    def start(self) -> "C37Source":
        self._thread = threading.Thread(target=self._run, name=f"c37118-{self.endpoint}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        s = self.sock
        if s is not None:
            try:
                s.close()
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=3.0)

    def _cmd(self, code: int) -> bytes:
        soc, frac = c.split_time(time.time(), self.st.time_base)
        return c.pack_command(self.idcode, code, soc, frac)

    def _send(self, code: int) -> None:
        raw = self._cmd(code)
        if self.proto == "udp":
            self.sock.sendto(raw, (self.host, self.port))
        else:
            self.sock.sendall(raw)

    def _run(self) -> None:
        backoff = 0.1
        while not self._stop.is_set():
            try:
                self._session()
                backoff = 0.1
            except OSError as exc:
                self.counters["connect_errors"] += 1
                log.debug("C37.118 source %s: %s", self.endpoint, exc)
            finally:
                self.connected.clear()
                if self.sock is not None:
                    try:
                        self.sock.close()
                    except OSError:
                        pass
                    self.sock = None
            if self._stop.wait(backoff):
                return
            backoff = min(0.5, backoff * 2)

    def _session(self) -> None:
        fam = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        if self.proto == "udp":
            self.sock = socket.socket(fam, socket.SOCK_DGRAM)
            self.sock.connect((self.host, self.port))
        else:
            self.sock = socket.create_connection((self.host, self.port), timeout=2.0)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(0.2)
        self.counters["connections"] += 1
        split = c.FrameSplitter()
        self.decoder = None
        self._send(c.CMD_SEND_CFG2)
        t_asked = t_heard = time.monotonic()
        n_data0 = self.counters["data_frames"]   # the silence limit is silent_s once data flows
        t_change = -math.inf                     # last CFG-2 request for a STAT configuration change
        data_on = False
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                data = None
            except ConnectionRefusedError:      # UDP: nobody at the port yet
                raise OSError("connection refused") from None
            now = time.monotonic()
            if data == b"":
                self.counters["disconnects"] += 1
                return
            if data is None:
                if now - t_heard > (self.silent_s if self.counters["data_frames"] > n_data0 else self.start_s):
                    self.counters["silent"] += 1        # a silent peer: reconnect
                    return
                if self.decoder is None and now - t_asked > self.cfg_timeout_s:
                    self.counters["cfg_retries"] += 1
                    self._send(c.CMD_SEND_CFG2)
                    t_asked = now
                continue
            t_heard = now
            if self.proto == "udp":
                split.reset()
            before = split.counters()
            frames = split.feed(data)
            after = split.counters()
            for k in ("skipped_bytes", "bad_crc", "oversize", "truncated"):
                if after[k] != before[k]:
                    self.counters[k] += after[k] - before[k]
            wall = time.time()
            for f in frames:
                what = self._frame(f, wall, now)
                if what == "cfg" and not data_on:
                    self._send(c.CMD_DATA_ON)
                    data_on = True
                elif what == "data" and self.decoder.cfg_change and now - t_change > 1.0:
                    self.counters["cfg_change_requests"] += 1      # STAT: the configuration will change
                    self._send(c.CMD_SEND_CFG2)
                    t_change = now
            if self.decoder is None and now - t_asked > self.cfg_timeout_s:
                self.counters["cfg_retries"] += 1
                self._send(c.CMD_SEND_CFG2)
                t_asked = now

    def _frame(self, f: bytes, wall: float, now: float) -> str | None:
        try:
            head = c.peek_head(f)
        except c.C37Error as exc:
            self.counters[f"bad_{exc.code}"] += 1
            return None
        if head.idcode != self.idcode:
            self.counters["wrong_idcode"] += 1
            return None
        if head.kind == c.DATA:
            if self.decoder is None:
                self.counters["data_before_cfg"] += 1
                return None
            if self.epoch is None:
                self.counters["held_before_epoch"] += 1
                if len(self._held) >= self.max_held:
                    self._held.popleft()
                    self.counters["before_epoch"] += 1
                self._held.append((f, head, wall))
                return "data"
            while self._held:                        # the run's clock is known now: the held ones first
                hf, hh, hw = self._held.popleft()
                self._data(hf, hh, hw)
            return self._data(f, head, wall)
        if head.kind == c.CFG2:
            try:
                cfg = c.unpack_config(f, head)
                dec = StreamDecoder(cfg, self.pmus, self.idcodes, self.st)
            except (c.C37Error, ValueError) as exc:
                self.counters["bad_config"] += 1
                log.warning("C37.118 source %s: configuration refused: %s", self.endpoint, exc)
                return None
            if self.epoch is not None:
                dec.epoch = self.epoch
            if self.decoder is not None:
                dec.last_t = self.decoder.last_t        # order is kept across a new configuration
                self.counters["cfg_changes"] += 1
            self.decoder = dec
            self.connected.set()
            self.counters["configs"] += 1
            if dec.unmapped:
                self.counters["unmapped_stations"] = len(dec.unmapped)
            return "cfg"
        self.counters[f"ignored_{c.FRAME_NAMES[head.kind]}"] += 1
        return None

    def _data(self, f: bytes, head, wall: float) -> str | None:
        try:
            _t, readings = self.decoder.decode(f, head)
        except c.C37Error as exc:
            self.counters[f"bad_{exc.code}"] += 1
            return None
        self.counters["data_frames"] += 1
        if readings:
            if self.out.qsize() >= self.max_queue:
                self.counters["queue_full"] += 1
            else:
                self.out.put((wall, readings))
        return "data"

    def stats(self) -> dict[str, int]:
        out = dict(self.counters)
        if self.decoder is not None:
            out.update({f"decode_{k}": v for k, v in self.decoder.counters.items()})
        return out


class Ingest:
    """Every source of a run, one queue of readings for the WAMS."""

    def __init__(self, endpoints, pmus, idcodes, settings: StreamSettings, **kw):
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.sources = [C37Source(e, pmus, idcodes, settings, self.q, **kw) for e in endpoints]
        self.epoch = None if kw.get("wait_epoch") else settings.epoch

    def set_epoch(self, epoch: int) -> None:
        """The run's clock: simulation time 0 as a UNIX second (from the real-time plant's first tick)."""
        self.epoch = int(epoch)
        for s in self.sources:
            s.set_epoch(epoch)

    def start(self) -> "Ingest":
        for s in self.sources:
            s.start()
        return self

    def stop(self) -> None:
        for s in self.sources:
            s.stop()

    def wait_connected(self, timeout: float) -> bool:
        """Wait until every source has its configuration (data can flow); False on timeout."""
        end = time.monotonic() + timeout
        for s in self.sources:
            if not s.connected.wait(max(0.0, end - time.monotonic())):
                return False
        return True

    def drain(self, limit: int = 1000) -> list:
        out = []
        for _ in range(limit):
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                break
        return out

    def get(self, timeout: float):
        try:
            return self.q.get(timeout=timeout)
        except queue.Empty:
            return None

    def stats(self) -> dict[str, int]:
        out: Counter = Counter()
        for i, s in enumerate(self.sources):
            for k, v in s.stats().items():
                out[f"c37_{i}_{k}"] += int(v)
        return dict(out)


def ingest_for(ctx) -> Ingest:
    """The WAMS's ingest. In real time the epoch comes from the plant's clock (``set_epoch``)."""
    return Ingest(ctx.cfg.wams.c37118_source, run_pmus(ctx), idcodes_of(ctx), settings_of(ctx.cfg),
                  wait_epoch=ctx.cfg.run.clock == "realtime")


def uses_c37118(cfg) -> bool:
    return bool(cfg.wams.c37118_serve) or cfg.wams.source == "c37118"


def prepare_config(cfg) -> None:
    """Launcher: fix the epoch (now, if unset) and write the run's PMU IDCODEs into the
    configuration (``[wams.c37118_idcodes]`` of run.toml), when a C37.118 stream is used."""
    w = cfg.wams
    if not (w.c37118_serve or w.source == "c37118"):
        return
    if not w.c37118_epoch:
        w.c37118_epoch = int(time.time())
    from .context import build_context

    ctx = build_context(cfg)
    known = {p.pmu_id for p in run_pmus(ctx)}
    unknown = sorted(set(w.c37118_idcodes or {}) - known)
    if unknown:
        from plant.errors import SettingsError
        raise SettingsError(f"c37118_idcodes: the run has no PMU {', '.join(unknown)} (its PMUs: {', '.join(sorted(known))})")
    w.c37118_idcodes = idcodes_of(ctx)
    if len(set(w.c37118_idcodes.values())) != len(w.c37118_idcodes):
        from plant.errors import SettingsError
        raise SettingsError("c37118_idcodes: an IDCODE given collides with a default one (1001, 1002, ...): "
                            "give every PMU's IDCODE or none that collide")
