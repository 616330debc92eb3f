"""C37.118.2 stream costs for the run's PMUs (paper70, paper70-2areas: every PMU of the run in one stream).

Prints, per data frame (one frame = one measurement set of every PMU), in CPU time of this process
(``time.process_time``: less sensitive to other load on the machine than wall time):

* encode + send [us]: StreamEncoder.data_frame and a TCP send on loopback (gridmpc's server path);
* receive + decode [us]: recv, FrameSplitter and StreamDecoder.decode into PMU readings (the ingest);
* added latency [ms] of a measurement set at the reporting rate (50 frames/s and ``--rate``): from
  the plant handing the readings to the server to the readings in the ingest's queue (server and
  ingest threads in this one process, TCP on 127.0.0.1), median / p99 / max over ``--seconds``.

    python benchmarks/c37118_speed.py [--frames 2000] [--seconds 5] [--rate 60]
"""
from __future__ import annotations

import argparse
import math
import queue
import socket
import statistics
import time

from gridmpc.runtime.c37118_io import C37Server, C37Source, idcodes_of, run_pmus
from gridmpc.runtime.context import build_context
from gridmpc.runtime.runconfig import RunConfig
from wams import c37118 as c
from wams.c37118_map import StreamDecoder, StreamEncoder, StreamSettings, make_reading


def readings_of(pmus, k, rate):
    out = []
    for i, cfg in enumerate(pmus):
        V = complex(math.cos(0.01 * k + i), math.sin(0.01 * k + i))
        out.append(make_reading(cfg, k / rate, V, [complex(2.0, -0.3)] * len(cfg.lines), gen=(1.0, 0.3)))
    return out


def codec_costs(pmus, ids, st, n):
    enc = StreamEncoder(pmus, ids, st)
    dec = StreamDecoder(c.unpack_config(enc.config_frame()), pmus, ids, st)
    rs = [readings_of(pmus, k, st.rate) for k in range(50)]
    a, b = socket.socketpair()
    a.setblocking(True)
    frames = []
    t0 = time.process_time()
    for k in range(n):
        f = enc.data_frame(k / st.rate, rs[k % 50])
        a.sendall(f)
        frames.append(len(f))
        if k % 64 == 63:                 # keep the socket buffer from filling: drain on the other side
            _drain(b, sum(frames[-64:]))
    t_enc = time.process_time() - t0
    a.close()
    b.close()
    raw = [enc.data_frame(k / st.rate, rs[k % 50]) for k in range(n)]
    a, b = socket.socketpair()
    sp = c.FrameSplitter()
    t_dec = 0.0
    got = 0
    for i in range(0, n, 64):
        a.sendall(b"".join(raw[i:i + 64]))
        t0 = time.process_time()
        want = min(64, n - i)
        while want:
            for f in sp.feed(b.recv(1 << 20)):
                dec.decode(f)
                got += 1
                want -= 1
        t_dec += time.process_time() - t0
    a.close()
    b.close()
    return frames[0], t_enc / n * 1e6, t_dec / n * 1e6


def _drain(sock, nbytes):
    while nbytes > 0:
        nbytes -= len(sock.recv(min(nbytes, 1 << 20)))


def latency(pmus, ids, st, seconds):
    enc = StreamEncoder(pmus, ids, st)
    q = queue.SimpleQueue()
    with C37Server(enc, "127.0.0.1", 0, udp=False) as srv:
        src = C37Source(f"127.0.0.1:{srv.port}", pmus, ids, st, q).start()
        try:
            if not src.connected.wait(20):
                raise SystemExit("the ingest did not connect")
            end = time.monotonic() + 20
            while not any(cl.data_on for cl in srv.clients.values()) and time.monotonic() < end:
                time.sleep(0.01)
            n = int(seconds * st.rate)
            lat = []
            t_start = time.monotonic()
            for k in range(n):
                due = t_start + k / st.rate
                time.sleep(max(0.0, due - time.monotonic()))
                rs = readings_of(pmus, k, st.rate)
                t0 = time.time()
                srv.publish_readings(rs)
                wall, got = q.get(timeout=5)
                lat.append((wall - t0) * 1e3)
        finally:
            src.stop()
    lat.sort()
    return statistics.median(lat), lat[int(0.99 * (len(lat) - 1))], lat[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=int, default=60, help="a second reporting rate (default 60 frames/s)")
    a = ap.parse_args()
    ctx = build_context(RunConfig())
    pmus, ids = run_pmus(ctx), idcodes_of(ctx)
    print(f"{len(pmus)} PMUs in one stream ({ctx.cfg.run.case}, {ctx.cfg.run.areas})")
    for fmt, floats, polar in (("float-polar", True, True), ("int-rect", False, False)):
        st = StreamSettings(idcode=1, epoch=1_700_000_000, rate=50, floats=floats, polar=polar)
        size, enc_us, dec_us = codec_costs(pmus, ids, st, a.frames)
        print(f"{fmt:12s} data frame {size} bytes: encode + send {enc_us:7.1f} us, receive + decode {dec_us:7.1f} us (CPU)")
    for rate in sorted({50, a.rate}):
        st = StreamSettings(idcode=1, epoch=1_700_000_000, rate=rate)
        med, p99, mx = latency(pmus, ids, st, a.seconds)
        print(f"added latency per measurement set at {rate} frames/s (float-polar, TCP loopback): "
              f"median {med:.3f} ms, p99 {p99:.3f} ms, max {mx:.3f} ms")


if __name__ == "__main__":
    main()
