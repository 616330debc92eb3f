"""gridmpc's C37.118.2 frames read by decoders nobody here wrote:

* tshark (Wireshark's ``synphasor`` dissector) on a capture of a session with gridmpc's server
  (the bytes exchanged on loopback, written as a pcap): no malformed frame, every checksum good,
  phasors, frequency, ROCOF and STAT equal to what was sent;
* pyc37 (PyPI, test-only): its PDC client reads gridmpc's server, and gridmpc's ingest reads
  pyc37's PMU server. pyc37's ``get_measurements`` adds FNOM + FREQ/1000 even to a float FREQ
  (the standard's float FREQ is the actual frequency) and refuses a float FREQ above 32.767 Hz, so
  its client reads integer FREQ/DFREQ (mHz deviation, as pyc37's PMU sends); it also misreads the 2011
  STAT time-quality bits, so it reads a version-1 stream.

Skipped, saying why, only where the tool is not installed (``.ci/run`` installs tshark; pyc37 is in
the ``test`` extra)."""
from __future__ import annotations

import json
import math
import queue
import re
import shutil
import socket
import struct
import subprocess
import time

import pytest

from gridmpc.runtime.c37118_io import C37Server, C37Source
from wams import c37118 as c
from wams.c37118_map import StreamEncoder, StreamSettings, default_idcodes, make_reading
from wams.pmu import FLAG_STALE, FLAG_TIME_UNLOCKED, PMUConfig

PMUS = [PMUConfig("G1", "A1", 30, gen=1), PMUConfig("B1", "A1", 1, lines=((1, 2), (1, 39))),
        PMUConfig("B2", "A2", 2, lines=((2, 1),))]
IDS = default_idcodes(PMUS)
EPOCH = 1_700_000_000


def readings(k: int, flags: int = 0):
    t = k / 50
    out = []
    for i, cfg in enumerate(PMUS):
        V = (1.0 + 0.01 * i) * complex(math.cos(0.1 * k + i), math.sin(0.1 * k + i))
        out.append(make_reading(cfg, t, V, [complex(3.0 + i, -0.5 - i)] * len(cfg.lines), gen=(1.001, 0.5),
                                freq=59.95 + 0.01 * i + 0.001 * k, rocof=-0.2 + 0.1 * i,
                                flags=flags if i == 1 else 0))
    return out


def _recv_frames(sock, n, timeout=20.0):
    sp, frames, chunks = c.FrameSplitter(), [], []
    sock.settimeout(timeout)
    while len(frames) < n:
        data = sock.recv(65536)
        if not data:
            break
        chunks.append(data)
        frames += sp.feed(data)
    return frames, chunks


# ---------------------------------------------------------------------------------------------- pcap
def _pcap(path, packets, sport, dport):
    """A pcap of a TCP conversation: packets = [(from_client, payload)], sequence numbers counted."""
    def ip_sum(h):
        s = sum(struct.unpack("!10H", h))
        s = (s & 0xFFFF) + (s >> 16)
        return ~((s & 0xFFFF) + (s >> 16)) & 0xFFFF

    seq = {True: 1000, False: 5000}
    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)]
    t0 = 1_700_000_000.0
    for i, (cli, data) in enumerate(packets):
        sp, dp = (sport, dport) if cli else (dport, sport)
        tcp = struct.pack("!HHIIBBHHH", sp, dp, seq[cli], seq[not cli], 5 << 4, 0x18, 65535, 0, 0)
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(tcp) + len(data), i, 0, 64, 6, 0,
                         socket.inet_aton("127.0.0.1"), socket.inet_aton("127.0.0.1"))
        ip = ip[:10] + struct.pack("!H", ip_sum(ip)) + ip[12:]
        eth = b"\x00" * 12 + b"\x08\x00"
        pkt = eth + ip + tcp + data
        ts = t0 + 0.02 * i
        out.append(struct.pack("<IIII", int(ts), int((ts % 1) * 1e6), len(pkt), len(pkt)) + pkt)
        seq[cli] += len(data)
    path.write_bytes(b"".join(out))


def _tshark(pcap, port):
    exe = shutil.which("tshark")
    r = subprocess.run([exe, "-r", str(pcap), "-d", f"tcp.port=={port},synphasor", "-T", "json", "--no-duplicate-keys",
                        "-o", "tcp.check_checksum:FALSE"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _walk(obj, key):
    """Every value of ``key`` anywhere in tshark's JSON tree, in document order."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == key:
                yield from (v if isinstance(v, list) else [v])
            else:
                yield from _walk(v, key)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk(v, key)


@pytest.mark.skipif(shutil.which("tshark") is None,
                    reason="tshark is not installed (Debian package tshark; .ci/run installs it)")
@pytest.mark.parametrize("fmt", [(True, True, c.CMD_SEND_CFG2), (False, False, c.CMD_SEND_CFG2),
                                 (False, True, c.CMD_SEND_CFG3)], ids=["float-polar", "int-rect", "int-polar-cfg3"])
def test_tshark_reads_a_capture_of_the_server(tmp_path, fmt):
    """The dissector decodes the data frames with the configuration it saw (CFG-2, or CFG-3)."""
    floats, polar, ask = fmt
    st = StreamSettings(idcode=4, epoch=EPOCH, rate=50, floats=floats, polar=polar)
    enc = StreamEncoder(PMUS, IDS, st)
    packets, sent = [], []
    with C37Server(enc, "127.0.0.1", 0) as srv, socket.create_connection(("127.0.0.1", srv.port)) as s:
        for cmd in (ask, c.CMD_SEND_HEADER):
            raw = c.pack_command(4, cmd, EPOCH, 0)
            s.sendall(raw)
            packets.append((True, raw))
            _f, chunks = _recv_frames(s, 1)
            packets += [(False, ch) for ch in chunks]
        raw = c.pack_command(4, c.CMD_DATA_ON, EPOCH, 0)
        s.sendall(raw)
        packets.append((True, raw))
        end = time.monotonic() + 20
        while not any(cl.data_on for cl in srv.clients.values()) and time.monotonic() < end:
            time.sleep(0.01)
        flags = [0, FLAG_STALE, FLAG_TIME_UNLOCKED, 0]
        for k, fl in enumerate(flags, start=1):
            rs = readings(k, fl)
            sent.append(rs)
            srv.publish_readings(rs)
        _f, chunks = _recv_frames(s, len(flags))
        packets += [(False, ch) for ch in chunks]
        port = srv.port
    pcap = tmp_path / "c37118.pcap"
    _pcap(pcap, packets, 50000, port)
    pk = _tshark(pcap, port)
    assert "_ws.malformed" not in json.dumps(pk)
    # expert notes: only the one for the block sent clock-unlocked
    assert list(_walk(pk, "_ws.expert.message")) == ["PMU not sync flag set"]
    status = list(_walk(pk, "synphasor.checksum.status"))
    types = [int(x, 0) for x in _walk(pk, "synphasor.frtype")]
    cfg_kind = c.CFG3 if ask == c.CMD_SEND_CFG3 else c.CFG2
    assert types == [4, cfg_kind, 4, 1, 4] + [0] * len(flags)      # commands, CFG-2/3, header, data frames
    if cfg_kind == c.CFG3:       # PHSCALE: V or A per bit, as float32
        scales = [float(x) for x in _walk(pk, "synphasor.conf.phasor_scale_factor")]
        want_sc = [fac * 1e-5 for stn in enc.cfg.stations for _cur, fac in stn.phasor_units]
        assert scales == pytest.approx(want_sc, rel=1e-6)
        assert list(_walk(pk, "synphasor.station_name")) == [p.pmu_id for p in PMUS]
    assert len(status) == len(types) and set(status) == {"1"}     # every checksum verified "Good"
    # values: per data frame, per PMU block: the frequency, ROCOF and STAT bits as sent
    key = "synphasor.actual_frequency_value" if floats else "synphasor.frequency_deviation_from_nominal"
    freqs = [float(x) for x in _walk(pk, key)]
    rocofs = [float(x) for x in _walk(pk, "synphasor.rate_change_frequency")]
    want_f = [r.freq if floats else round((r.freq - 60.0) * 1e3) for rs in sent for r in rs]
    assert freqs == pytest.approx(want_f, abs=1e-4)
    if floats:
        assert rocofs == pytest.approx([r.rocof for rs in sent for r in rs], abs=1e-6)
    sync = [x in ("1", "True", "true") for x in _walk(pk, "synphasor.data.sync")]
    modified = [x in ("1", "True", "true") for x in _walk(pk, "synphasor.data.data_modified")]
    assert len(sync) == len(modified) == 3 * len(flags)
    for j, rs in enumerate(sent):
        for i, r in enumerate(rs):
            assert modified[3 * j + i] == bool(r.flags & FLAG_STALE)
            # the dissector's "Time synchronized" reads bit 13 (1 = sync lost in C37.118.2-2011)
            assert sync[3 * j + i] == bool(r.flags & FLAG_TIME_UNLOCKED)
    # the phasors, as tshark prints them ("V: 201180.262V ∠ 63.025° ...")
    verbose = subprocess.run([shutil.which("tshark"), "-r", str(pcap), "-d", f"tcp.port=={port},synphasor", "-V"],
                             capture_output=True, text=True, timeout=120).stdout
    got = [(float(m[1]), float(m[2])) for m in
           re.finditer(r'Phasor #\d+: "[^"]*", +([-\d.]+)[VA] ∠ *([-\d.]+)°', verbose)]
    want = []
    for rs in sent:
        for r in rs:
            V = r.phasor
            want.append(V * st.v_base)
            want += [(S / V).conjugate() * st.i_base for S in (r.p + 1j * r.q)]
            if getattr(r, "gen_p", None) is not None:         # a generator PMU's unit current "IG"
                want.append((complex(r.gen_p, r.gen_q) / V).conjugate() * st.i_base)
    n_gen = sum(getattr(r, "gen_p", None) is not None for rs in sent for r in rs)
    assert len(got) == len(want) == 6 * len(flags) + n_gen  # 3 voltages + 3 line currents (+ IG) per frame
    for (mag, deg), w in zip(got, want):
        # printed to 1e-3; integer words: half a bit on each part (9.1 V, 0.15 A per bit)
        tol = 2e-3 + (0.02 * abs(w) * 1e-6 if floats else (6.5 if abs(w) > 1e4 else 0.11))
        if not floats and polar:       # polar words: half a bit of magnitude, 0.5e-4 rad of angle
            tol = 2e-3 + (4.6 if abs(w) > 1e4 else 0.08)
        assert mag == pytest.approx(abs(w), abs=tol)
        # angle: 0.01 deg, and with integer rectangular words the half bit on each part seen at |w|
        tol_deg = 0.01 + (0.0 if floats or polar else math.degrees(0.08 / abs(w)))
        assert math.remainder(deg - math.degrees(math.atan2(w.imag, w.real)), 360) == pytest.approx(0, abs=tol_deg)


def _live_capture(path, port):
    """tshark capturing port ``port`` on lo into ``path``; None if it cannot capture here."""
    exe = shutil.which("tshark")
    proc = subprocess.Popen([exe, "-i", "lo", "-f", f"port {port}", "-w", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = []
    end = time.monotonic() + 60
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            break
        err.append(line)
        if "Capturing on" in line:
            time.sleep(1.0)              # the filter and the ring buffer are set up just after this line
            return proc
    proc.kill()
    proc.wait()
    return None


@pytest.mark.skipif(shutil.which("tshark") is None,
                    reason="tshark is not installed (Debian package tshark; .ci/run installs it)")
def test_tshark_reads_a_live_loopback_capture(tmp_path):
    """The real packets on lo, TCP and UDP, captured by tshark while gridmpc's server streams."""
    port = _free_port()
    pcap = tmp_path / "live.pcapng"
    cap = _live_capture(pcap, port)
    if cap is None:
        pytest.skip("tshark cannot capture on the loopback interface here (no capture permission)")
    st = StreamSettings(idcode=4, epoch=EPOCH, rate=50)
    enc = StreamEncoder(PMUS, IDS, st)
    sent = []
    try:
        with C37Server(enc, "127.0.0.1", port) as srv, socket.create_connection(("127.0.0.1", port)) as s, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            s.sendall(c.pack_command(4, c.CMD_SEND_CFG2, EPOCH, 0))
            _recv_frames(s, 1)
            u.settimeout(20)
            u.sendto(c.pack_command(4, c.CMD_SEND_CFG2, EPOCH, 0), ("127.0.0.1", port))
            u.recvfrom(65536)
            s.sendall(c.pack_command(4, c.CMD_DATA_ON, EPOCH, 0))
            u.sendto(c.pack_command(4, c.CMD_DATA_ON, EPOCH, 0), ("127.0.0.1", port))
            end = time.monotonic() + 20
            while not (any(cl.data_on for cl in srv.clients.values()) and srv.udp_peers) and time.monotonic() < end:
                time.sleep(0.01)
            for k in range(1, 6):
                rs = readings(k)
                sent.append(rs)
                srv.publish_readings(rs)
                time.sleep(0.02)
            _recv_frames(s, 5)
            for _ in range(5):
                u.recvfrom(65536)
        time.sleep(1.0)
    finally:
        cap.terminate()
        cap.wait(timeout=30)
    exe = shutil.which("tshark")
    r = subprocess.run([exe, "-r", str(pcap), "-d", f"tcp.port=={port},synphasor", "-d", f"udp.port=={port},synphasor",
                        "-T", "json", "--no-duplicate-keys"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    pk = json.loads(r.stdout)
    assert "_ws.malformed" not in json.dumps(pk)
    types = [int(x, 0) for x in _walk(pk, "synphasor.frtype")]
    status = list(_walk(pk, "synphasor.checksum.status"))
    # per transport: 2 commands, CFG-2, 5 data frames
    assert sorted(types) == sorted([c.COMMAND] * 4 + [c.CFG2] * 2 + [c.DATA] * 10)
    assert len(status) == len(types) and set(status) == {"1"}
    freqs = [float(x) for x in _walk(pk, "synphasor.actual_frequency_value")]
    want = [r.freq for rs in sent for r in rs]
    assert sorted(freqs) == pytest.approx(sorted(want * 2), abs=1e-4)


# ---------------------------------------------------------------------------------------------- pyc37
def _need_pyc37():
    pytest.importorskip("pyc37.pdc", reason="pyc37 is not installed (the test extra: pip install -e '.[test]')")


def test_pyc37_pdc_reads_the_server():
    _need_pyc37()
    from pyc37.frame import ConfigFrame2, DataFrame, HeaderFrame
    from pyc37.pdc import Pdc

    # a version-1 (C37.118-2005) stream: pyc37 reads the 2011 STAT time-quality bits unshifted
    # (``TIME_QUALITY_WORDS[stat & 0x1c0]``) and fails on any value but 000, which 2005 STAT has;
    # integer FREQ/DFREQ: pyc37 refuses a float FREQ outside +-32.767 Hz (it takes it for a deviation)
    st = StreamSettings(idcode=9, epoch=EPOCH, rate=50, version=c.VERSION_2005, int_freq=True)
    enc = StreamEncoder(PMUS, IDS, st)
    with C37Server(enc, "127.0.0.1", 0, header="gridmpc test stream") as srv:
        pdc = Pdc(pdc_id=9, pmu_ip="127.0.0.1", pmu_port=srv.port)
        pdc.logger.setLevel("WARNING")
        pdc.run()
        try:
            hd = pdc.get_header()
            assert isinstance(hd, HeaderFrame) and hd.get_header() in ("gridmpc test stream", str(b"gridmpc test stream"))   # pyc37 returns str(bytes)
            cfg = pdc.get_config("cfg2")
            assert isinstance(cfg, ConfigFrame2)
            assert cfg.get_num_pmu() == 3 and [n.strip() for n in cfg.get_station_name()] == ["G1", "B1", "B2"]
            assert cfg.get_stream_id_code() == [1001, 1002, 1003] and cfg.get_data_rate() == 50
            pdc.start()
            end = time.monotonic() + 20
            while not any(cl.data_on for cl in srv.clients.values()) and time.monotonic() < end:
                time.sleep(0.01)
            for k in range(1, 4):
                rs = readings(k)
                srv.publish_readings(rs)          # one at a time: pyc37 reads one frame per recv
                df = pdc.get()
                assert isinstance(df, DataFrame)
                t = df.get_soc() + df.get_frasec()[0] / cfg.get_time_base()
                assert t - EPOCH == pytest.approx(k / 50, abs=1e-6)
                ph = df.get_phasors()
                for i, r in enumerate(rs):
                    mag, ang = ph[i][0]
                    assert mag == pytest.approx(abs(r.phasor) * st.v_base, rel=1e-6)
                    assert ang == pytest.approx(r.va, abs=1e-6)
                ms = df.get_measurements()["measurements"]
                assert [m["frequency"] for m in ms] == pytest.approx([r.freq for r in rs], abs=5e-4)
                assert [m["rocof"] / 100 for m in ms] == pytest.approx([r.rocof for r in rs], abs=5e-3)
        finally:
            pdc.quit()


def test_ingest_reads_a_pyc37_pmu_server():
    _need_pyc37()
    from pyc37.frame import ConfigFrame2
    from pyc37.pmu import Pmu

    port = _free_port()
    # one station, as the ingest's PMU "B1": V and the two line currents, float rectangular phasors
    # (pyc37's send_data breaks on integer ones) and integer FREQ/DFREQ (mHz deviation; pyc37's
    # float FREQ is not the standard's)
    cfg = ConfigFrame2(21, 1_000_000, 1, "B1", 1002, (False, True, True, False), 3, 0, 0,
                       ["V", "I1-2", "I1-39"], [(0, "v"), (0, "i"), (0, "i")], [], [], 60, 1, 50)
    pmu = Pmu(pmu_id=21, data_rate=50, port=port, ip="127.0.0.1")
    pmu.logger.setLevel("WARNING")
    pmu.set_configuration(cfg)
    pmu.set_header("pyc37 PMU")
    pmu.run()
    q = queue.SimpleQueue()
    st = StreamSettings(idcode=21, epoch=0, rate=50)
    src = C37Source(f"127.0.0.1:{port}", PMUS, IDS, st, q).start()
    try:
        assert src.connected.wait(30)
        time.sleep(0.5)        # pyc37 starts sending after "start" in its own process
        raw_v, raw_i = (190000.5, -52000.25), (300.125, 120.5)      # V, A
        got = None
        for k in range(200):
            pmu.send_data(phasors=[raw_v, raw_i, raw_i], freq=-37, dfreq=12,
                          soc=1_700_000_000, frasec=(20000 * (k % 50), "+"))
            try:
                got = q.get(timeout=0.05)
                break
            except queue.Empty:
                continue
        assert got is not None, src.stats()
        (r,) = got[1]
        assert r.pmu_id == "B1" and r.flags == 0
        V = complex(*raw_v) / st.v_base
        I = complex(*raw_i) / st.i_base
        assert r.vm == pytest.approx(abs(V), rel=1e-7) and r.va == pytest.approx(math.atan2(V.imag, V.real), abs=1e-7)
        S = V * I.conjugate()
        assert list(r.p) == pytest.approx([S.real] * 2, rel=1e-6) and list(r.q) == pytest.approx([S.imag] * 2, rel=1e-6)
        assert r.freq == pytest.approx(60.0 - 0.037) and r.rocof == pytest.approx(0.12)
    finally:
        src.stop()
        pmu.stop()


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p
