"""The C37.118.2 PMU server and the ingest on loopback: command frames answered as a PMU does, data
decoded by the ingest equal to what was served, over TCP and UDP; bad input of every kind dropped
and counted while the stream goes on. Waits are bounded by counts and generous timeouts (no timed
assertions)."""
from __future__ import annotations

import math
import queue
import socket
import threading
import time

import pytest

from gridmpc.runtime.c37118_io import C37Server, C37Source, parse_endpoint
from wams import c37118 as c
from wams.c37118_map import StreamEncoder, StreamSettings, default_idcodes, make_reading
from wams.pmu import PMUConfig

PMUS = [PMUConfig("G1", "A1", 30, gen=1), PMUConfig("B1", "A1", 1, lines=((1, 2),)),
        PMUConfig("B2", "A2", 2, lines=((2, 1), (2, 3)))]
ST = StreamSettings(idcode=7, epoch=1_700_000_000, rate=50)
IDS = default_idcodes(PMUS)


def readings(k: int):
    t = k / 50
    out = []
    for i, cfg in enumerate(PMUS):
        V = (1.0 + 0.01 * i) * complex(math.cos(0.1 * k + i), math.sin(0.1 * k + i))
        out.append(make_reading(cfg, t, V, [complex(3.0 + i, -0.5)] * len(cfg.lines), gen=(1.001, 0.5)))
    return out


def wait_for(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


@pytest.fixture
def server():
    srv = C37Server(StreamEncoder(PMUS, IDS, ST), "127.0.0.1", 0, header="test PMU").start()
    yield srv
    srv.close()


def recv_frames(sock, n, timeout=10.0):
    sp, out = c.FrameSplitter(), []
    sock.settimeout(timeout)
    while len(out) < n:
        data = sock.recv(65536)
        if not data:
            break
        out += sp.feed(data)
    return out


def test_endpoints_parse():
    assert parse_endpoint("127.0.0.1:4712") == ("tcp", "127.0.0.1", 4712, None)
    assert parse_endpoint("udp:localhost:4713/9") == ("udp", "localhost", 4713, 9)
    for bad in ("", "nohost", "h:x", "h:70000", "h:1/0"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


def test_server_answers_commands_like_a_pmu(server):
    with socket.create_connection(("127.0.0.1", server.port)) as s:
        for cmd in (c.CMD_SEND_CFG1, c.CMD_SEND_CFG2, c.CMD_SEND_HEADER):
            s.sendall(c.pack_command(7, cmd))
        f1, f2, hd = recv_frames(s, 3)
        assert c.peek_head(f1).kind == c.CFG1 and c.peek_head(f2).kind == c.CFG2
        cfg = c.unpack_config(f2)
        assert [st.name for st in cfg.stations] == ["G1", "B1", "B2"]
        assert [st.idcode for st in cfg.stations] == [1001, 1002, 1003] and cfg.data_rate == 50
        assert c.unpack_header(hd) == "test PMU"
        # no data before "data on"
        server.publish_readings(readings(0))
        s.sendall(c.pack_command(7, c.CMD_DATA_ON))
        assert wait_for(lambda: any(cl.data_on for cl in server.clients.values()))
        for k in range(1, 4):
            server.publish_readings(readings(k))
        frames = recv_frames(s, 3)
        assert [c.peek_head(f).kind for f in frames] == [c.DATA] * 3
        df = cfg.unpack_data(frames[0])
        assert df.head.soc == ST.epoch and df.head.fracsec == 20000          # t = 0.02 s
        s.sendall(c.pack_command(7, c.CMD_DATA_OFF))
        assert wait_for(lambda: not any(cl.data_on for cl in server.clients.values()))


def _ingest(endpoint, **kw):
    q = queue.SimpleQueue()
    src = C37Source(endpoint, PMUS, IDS, ST, q, **kw).start()
    return src, q


@pytest.mark.parametrize("proto", ["tcp", "udp"])
def test_ingest_reads_the_server(server, proto):
    src, q = _ingest(f"{proto}:127.0.0.1:{server.port}")
    try:
        assert src.connected.wait(20)
        assert wait_for(lambda: server.clients and all(cl.data_on for cl in server.clients.values())
                        if proto == "tcp" else bool(server.udp_peers))
        sent = {}
        for k in range(10, 20):
            rs = readings(k)
            sent[k] = rs
            server.publish_readings(rs)
        got = []
        while len(got) < 10:
            got.append(q.get(timeout=20))
        for (_wall, rs), k in zip(got, range(10, 20)):
            assert [r.pmu_id for r in rs] == ["G1", "B1", "B2"]
            for r, s in zip(rs, sent[k]):
                assert r.t == pytest.approx(k / 50, abs=1e-12)
                assert abs(r.phasor - s.phasor) < 1e-6 and r.freq == pytest.approx(s.freq, abs=1e-4)
                assert list(r.p) == pytest.approx(list(s.p), abs=1e-5)
    finally:
        src.stop()


class FakePMU:
    """A hostile TCP 'PMU': answers CFG-2 with a valid configuration, then sends a scripted byte
    sequence (garbage, corrupt, truncated, foreign frames) and good data frames."""

    def __init__(self, script):
        self.enc = StreamEncoder(PMUS, IDS, ST)
        self.ls = socket.socket()
        self.ls.bind(("127.0.0.1", 0))
        self.ls.listen(4)
        self.port = self.ls.getsockname()[1]
        self.script = script
        self.conns = 0
        threading.Thread(target=self.run, daemon=True).start()

    def run(self):
        while True:
            try:
                s, _ = self.ls.accept()
            except OSError:
                return
            self.conns += 1
            try:
                s.settimeout(5)
                sp = c.FrameSplitter()
                while not sp.feed(s.recv(4096)):
                    pass
                s.sendall(self.enc.config_frame())
                self.script(self, s)
            except OSError:
                pass
            finally:
                s.close()

    def close(self):
        self.ls.close()


def test_ingest_drops_and_counts_bad_frames_and_resumes():
    def script(fake, s):
        enc = fake.enc
        good = [enc.data_frame(k / 50, readings(k)) for k in range(1, 8)]
        bad_crc = bytearray(good[1])
        bad_crc[30] ^= 0x55
        other = StreamEncoder(PMUS, IDS, StreamSettings(idcode=8, epoch=ST.epoch)).data_frame(0.1, readings(5))
        huge = b"\xaa\x01\xff\xff" + b"\x00" * 100
        wrong_size = c.ConfigFrame(7, enc.cfg.stations[:1], data_rate=50).pack_data(
            ST.epoch, 0, [enc.block(readings(1)[0])])
        stream = (good[0] + b"garbage!" + bytes(bad_crc) + other + huge + wrong_size
                  + good[3] + good[2]          # out of order: 3 then 2
                  + good[4][:10])              # split across sends
        s.sendall(stream)
        time.sleep(0.05)
        s.sendall(good[4][10:] + good[5] + good[6])
        time.sleep(5)

    fake = FakePMU(script)
    src, q = _ingest(f"127.0.0.1:{fake.port}", silent_s=30)
    try:
        got = []
        while len(got) < 5:
            got.append(q.get(timeout=20))
        ts = [rs[0].t for _w, rs in got]
        assert ts == pytest.approx([0.02, 0.08, 0.10, 0.12, 0.14])      # 2 and 6 never, 3 before 4
        st = src.stats()
        assert st["bad_crc"] >= 1 and st["wrong_idcode"] == 1 and st["oversize"] >= 1
        assert st["bad_config"] == 1 and st["skipped_bytes"] > 0           # the frame of another layout
        assert st["decode_out_of_order"] == 3 and st["connections"] == 1
    finally:
        src.stop()
        fake.close()


def test_ingest_reconnects_after_a_silent_peer():
    def script(fake, s):
        s.sendall(fake.enc.data_frame(0.02 * fake.conns, readings(fake.conns)))
        time.sleep(3)                              # then silence

    fake = FakePMU(script)
    src, q = _ingest(f"127.0.0.1:{fake.port}", silent_s=0.5)
    try:
        a = q.get(timeout=20)
        b = q.get(timeout=20)                      # after a reconnect
        assert b[1][0].t > a[1][0].t
        assert src.stats()["silent"] >= 1 and fake.conns >= 2
    finally:
        src.stop()
        fake.close()


def test_server_survives_hostile_clients(server):
    good = socket.create_connection(("127.0.0.1", server.port))
    silent = socket.create_connection(("127.0.0.1", server.port))      # connects, sends nothing
    flood = socket.create_connection(("127.0.0.1", server.port))
    try:
        junk = socket.create_connection(("127.0.0.1", server.port))
        cfg2 = c.pack_command(7, c.CMD_SEND_CFG2)
        bad = bytearray(cfg2)
        bad[-1] ^= 1
        junk.sendall(b"\x00garbage" + bytes(bad) + c.pack_command(99, c.CMD_SEND_CFG2) + cfg2[:7])
        junk.close()                                                   # truncated, then gone
        try:
            for _ in range(200):
                flood.sendall(b"\xaa" * 4096)
        except OSError:
            pass                                                       # closed by the server
        good.sendall(c.pack_command(7, c.CMD_DATA_ON))
        assert wait_for(lambda: server.counters["flood_closed"] == 1 and server.counters["wrong_idcode"] == 1
                        and server.counters["bad_crc"] >= 1 and server.counters["disconnects"] >= 1)
        assert wait_for(lambda: any(cl.data_on for cl in server.clients.values()))
        server.publish_readings(readings(1))
        (f,) = recv_frames(good, 1)
        assert c.peek_head(f).kind == c.DATA
    finally:
        for s in (good, silent, flood):
            s.close()


def test_ingest_survives_a_flooding_peer():
    """A 'PMU' that floods megabytes of garbage and repeated frames between good ones: the ingest
    drops and counts, its memory stays bounded, and the good frames come through in order."""
    def script(fake, s):
        enc = fake.enc
        junk = bytes(range(256)).replace(b"\xaa", b"\x00") * 64          # 16 KiB without a SYNC byte
        first = enc.data_frame(0.02, readings(1))
        s.sendall(first)
        for _ in range(200):                                            # ~3 MiB of garbage
            s.sendall(junk)
        for _ in range(500):                                            # the same frame again and again
            s.sendall(first)
        s.sendall(enc.data_frame(0.04, readings(2)))
        time.sleep(5)

    fake = FakePMU(script)
    src, q = _ingest(f"127.0.0.1:{fake.port}", silent_s=30)
    try:
        a, b = q.get(timeout=30), q.get(timeout=30)
        assert (a[1][0].t, b[1][0].t) == (0.02, 0.04)
        st = src.stats()
        assert st["skipped_bytes"] >= 200 * len(bytes(range(255))) * 64 // 2
        assert st["decode_out_of_order"] == 500 * 3 and st["connections"] == 1
    finally:
        src.stop()
        fake.close()


def test_server_udp_ignores_garbage_and_foreign_commands(server):
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        u.settimeout(10)
        u.sendto(b"\xaa\x41\x00\x12garbage", ("127.0.0.1", server.port))
        u.sendto(c.pack_command(99, c.CMD_SEND_CFG2), ("127.0.0.1", server.port))
        u.sendto(c.pack_command(7, c.CMD_SEND_CFG2), ("127.0.0.1", server.port))
        data, _ = u.recvfrom(65536)
        assert c.peek_head(data).kind == c.CFG2
        assert server.counters["wrong_idcode"] == 1 and server.counters["commands"] == 1
    finally:
        u.close()


def test_ingest_follows_a_configuration_change():
    """STAT bit 10 set: the ingest asks for CFG-2 again and decodes with the new one (here the
    PMU blocks come in another order, under the same IDCODEs)."""
    def script(fake, s):
        enc = fake.enc
        cfg = enc.cfg
        f1 = bytearray(enc.data_frame(0.02, readings(1)))
        f1[14] |= 0x04                                   # first block's STAT: configuration change
        body = f1[:-2]
        s.sendall(bytes(body) + c.crc_ccitt(bytes(body)).to_bytes(2, "big"))
        sp = c.FrameSplitter()
        s.settimeout(10)
        while not any(c.unpack_command(f).cmd == c.CMD_SEND_CFG2 for f in sp.feed(s.recv(4096))):
            pass
        other = StreamEncoder(PMUS[::-1], IDS, ST)
        s.sendall(other.config_frame() + other.data_frame(0.04, readings(2)))
        time.sleep(3)
        assert cfg is enc.cfg

    fake = FakePMU(script)
    src, q = _ingest(f"127.0.0.1:{fake.port}", silent_s=30)
    try:
        a, b = q.get(timeout=20), q.get(timeout=20)
        assert [r.pmu_id for r in a[1]] == ["G1", "B1", "B2"] and [r.pmu_id for r in b[1]] == ["B2", "B1", "G1"], src.stats()
        ref = {r.pmu_id: r for r in readings(2)}
        for r in b[1]:
            assert abs(r.phasor - ref[r.pmu_id].phasor) < 1e-6
        st = src.stats()
        assert st["cfg_change_requests"] == 1 and st["cfg_changes"] == 1 and st["connections"] == 1
    finally:
        src.stop()
        fake.close()


def test_ingest_waits_for_the_run_clock(server):
    """In real time the epoch is the plant's clock start (a whole UTC second, from its first tick):
    until it is known, data frames are held; then they and the next ones are read against it."""
    q = queue.SimpleQueue()
    src = C37Source(f"127.0.0.1:{server.port}", PMUS, IDS, ST, q, wait_epoch=True).start()
    try:
        assert src.connected.wait(20)
        assert wait_for(lambda: any(cl.data_on for cl in server.clients.values()))
        server.publish_readings(readings(1))
        assert wait_for(lambda: src.counters["held_before_epoch"] == 1) and q.empty()
        src.set_epoch(ST.epoch - 10)                     # the run's clock started 10 s before the stream's epoch
        server.publish_readings(readings(2))
        ts = [q.get(timeout=20)[1][0].t, q.get(timeout=20)[1][0].t]
        assert ts == pytest.approx([10.02, 10.04]) and src.counters["before_epoch"] == 0
    finally:
        src.stop()


def test_launch_idcodes_option_and_its_errors(tmp_path, capsys):
    from gridmpc.runtime.c37118_io import parse_idcodes
    from gridmpc.cli import main

    assert parse_idcodes("B1=1001, G3=17") == {"B1": 1001, "G3": 17}
    for bad, why in [("B1=5,B1=6", "given twice"), ("B1", "must be PMU=IDCODE"), ("B1=0", "must be PMU=IDCODE"),
                     ("ZZ=7", "the run has no PMU ZZ")]:
        out = tmp_path / f"o{abs(hash(bad))}"
        rc = main(["launch", "--clock", "realtime", "--duration", "1", "--c37118-serve", "127.0.0.1:4799",
                   "--c37118-idcodes", bad, "--out", str(out), "-q"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and why in err[0], err
        assert not out.exists()                       # refused before anything is written


def test_ingest_waits_for_the_first_data_frame_without_reconnecting():
    """Between the configuration and the first data frame (a run still starting) silence is no
    reason to reconnect; once data flowed, it is."""
    def script(fake, s):
        time.sleep(1.5)                                   # > silent_s, < start_s
        s.sendall(fake.enc.data_frame(0.02, readings(1)))
        time.sleep(3)

    fake = FakePMU(script)
    src, q = _ingest(f"127.0.0.1:{fake.port}", silent_s=0.5, start_s=30)
    try:
        _w, rs = q.get(timeout=20)
        assert rs[0].t == pytest.approx(0.02) and src.stats()["connections"] == 1
        assert wait_for(lambda: src.stats().get("silent", 0) >= 1)      # then silence after data: reconnect
    finally:
        src.stop()
        fake.close()
