"""Link model: delays, ordering, loss statistics, fault windows, validation."""
import math

import numpy as np
import pytest

from wams.channel import GilbertElliott, Link, LinkConfig


def _identity(link: Link) -> bool:
    return link.sent == link.delivered + link.dropped + link.in_flight


def test_zero_latency_delivers_immediately_in_order():
    link = Link(LinkConfig(), seed=1)
    for i in range(5):
        assert link.send(i, 1.0)
    assert link.next_arrival() == 1.0
    assert link.deliver(0.999) == []
    assert link.deliver(1.0) == [(1.0, i) for i in range(5)]
    assert link.next_arrival() is None and link.in_flight == 0 and _identity(link)


def test_constant_latency_shifts_exactly():
    link = Link(LinkConfig(latency=0.05), seed=0)
    ts = [0.0, 0.02, 0.04, 0.06]
    for i, t in enumerate(ts):
        link.send(i, t)
    got = link.deliver(10.0)
    assert [a for a, _ in got] == [t + 0.05 for t in ts]
    assert [x for _, x in got] == [0, 1, 2, 3]
    st = link.stats()
    assert st["delay"]["count"] == 4
    assert st["delay"]["mean"] == pytest.approx(0.05) and st["delay"]["max"] == pytest.approx(0.05)


def test_deliver_partial_then_rest():
    link = Link(LinkConfig(latency=0.1), seed=0)
    link.send("a", 0.0)
    link.send("b", 0.5)
    assert [x for _, x in link.deliver(0.2)] == ["a"]
    assert link.in_flight == 1 and link.next_arrival() == pytest.approx(0.6)
    assert [x for _, x in link.deliver(0.6)] == ["b"]


def _arrivals(cfg, seed, n=200, period=0.02):
    link = Link(cfg, seed=seed)
    for i in range(n):
        link.send(i, i * period)
    return link.deliver(math.inf)


def test_jitter_reproducible_and_seed_dependent():
    cfg = LinkConfig(latency=0.05, jitter=0.01)
    a, b, c = _arrivals(cfg, 7), _arrivals(cfg, 7), _arrivals(cfg, 8)
    assert a == b
    assert a != c


def test_fifo_without_reorder_and_reordering_with_it():
    big = LinkConfig(latency=0.05, jitter=0.05, reorder=False)
    got = _arrivals(big, 3)
    items = [x for _, x in got]
    times = [t for t, _ in got]
    assert items == sorted(items)
    assert all(np.diff(times) >= 0)
    # the arrival times are really jittered (not just constant latency)
    delays = np.array(times) - np.arange(200) * 0.02
    assert delays.std() > 0.005

    got = _arrivals(LinkConfig(latency=0.05, jitter=0.05, reorder=True), 3)
    items = [x for _, x in got]
    assert items != sorted(items)
    assert all(np.diff([t for t, _ in got]) >= 0)  # still delivered in arrival order
    assert sorted(items) == list(range(200))


def test_delay_never_negative():
    got = _arrivals(LinkConfig(latency=0.0, jitter=0.1, reorder=True), 5)
    sends = {i: i * 0.02 for i in range(200)}
    assert all(t >= sends[x] for t, x in got)
    assert any(t == sends[x] for t, x in got)  # clipped at zero delay


def test_ties_are_stable():
    link = Link(LinkConfig(latency=0.1, reorder=True), seed=0)
    for i in range(10):
        link.send(i, 0.0)
    assert [x for _, x in link.deliver(1.0)] == list(range(10))


def test_loss_rate_within_three_sigma_and_identity():
    p, n = 0.2, 20000
    link = Link(LinkConfig(latency=0.03, loss=p), seed=11)
    kept = 0
    for i in range(n):
        kept += link.send(i, i * 0.001)
        if i % 97 == 0:
            link.deliver(i * 0.001)
        assert _identity(link)
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(link.dropped - n * p) < 3 * sigma
    assert kept == n - link.dropped
    link.deliver(math.inf)
    assert link.delivered == kept and _identity(link) and link.in_flight == 0


def test_loss_extremes():
    link = Link(LinkConfig(loss=1.0), seed=0)
    assert not any(link.send(i, 0.0) for i in range(100))
    link = Link(LinkConfig(loss=0.0), seed=0)
    assert all(link.send(i, 0.0) for i in range(100))


def test_gilbert_elliott_bursts():
    ge = GilbertElliott(p_good_to_bad=0.02, p_bad_to_good=0.2, loss_in_bad=1.0)
    link = Link(LinkConfig(burst=ge), seed=4)
    kept = np.array([link.send(i, 0.0) for i in range(20000)])
    rate = 1 - kept.mean()
    assert rate == pytest.approx(ge.mean_loss(), abs=0.02)
    # losses come in bursts: mean run length of losses ~ 1 / p_bad_to_good = 5 (Bernoulli would be ~1.1)
    lost = ~kept
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]).size + int(lost[0])
    assert lost.sum() / starts > 3.0
    # tuple and mapping forms are accepted
    assert LinkConfig(burst=(0.02, 0.2, 1.0)).burst == ge
    assert LinkConfig(burst={"p_good_to_bad": 0.02, "p_bad_to_good": 0.2}).burst == ge


def test_independent_links_with_different_seeds():
    cfg = LinkConfig(loss=0.5)
    l1, l2 = Link(cfg, seed=1), Link(cfg, seed=2)
    a = np.array([l1.send(i, 0.0) for i in range(2000)])
    b = np.array([l2.send(i, 0.0) for i in range(2000)])
    # agreement of independent fair coins ~ 50 %
    assert abs((a == b).mean() - 0.5) < 0.05


def test_extra_latency_applies_and_expires():
    link = Link(LinkConfig(latency=0.01, reorder=True), seed=0)
    link.set_extra_latency(0.2, until=1.0, start=0.5)
    assert link.active_impairments(0.7) == {"extra_latency": 0.2}
    for t in (0.0, 0.5, 0.99, 1.0, 1.5):
        link.send(t, t)
    d = {x: a - x for a, x in link.deliver(math.inf)}
    assert d[0.0] == pytest.approx(0.01)
    assert d[0.5] == pytest.approx(0.21) and d[0.99] == pytest.approx(0.21)
    assert d[1.0] == pytest.approx(0.01) and d[1.5] == pytest.approx(0.01)
    assert link.active_impairments(0.7) == {}  # forgotten after expiry


def test_extra_latency_fifo_queues_behind():
    link = Link(LinkConfig(latency=0.01, reorder=False), seed=0)
    link.set_extra_latency(0.5, until=0.1)
    link.send("slow", 0.05)
    link.send("fast", 0.2)
    got = link.deliver(math.inf)
    assert [x for _, x in got] == ["slow", "fast"]
    assert got[0][0] == pytest.approx(0.56)
    assert got[1][0] == pytest.approx(0.56)  # held behind the delayed message


def test_loss_burst_applies_and_expires():
    link = Link(LinkConfig(), seed=0)
    link.set_loss_burst(1.0, until=2.0)
    assert not any(link.send(i, 1.0) for i in range(50))
    assert all(link.send(i, 2.0) for i in range(50))
    assert link.stats()["dropped_loss"] == 50 and _identity(link)

    link = Link(LinkConfig(), seed=0)
    link.set_loss_burst(0.3, until=1.0)
    n = 5000
    drops = n - sum(link.send(i, 0.5) for i in range(n))
    assert abs(drops - 0.3 * n) < 3 * math.sqrt(n * 0.3 * 0.7)


def test_partition_applies_and_expires():
    link = Link(LinkConfig(latency=0.02), seed=0)
    link.send("before", 0.0)
    link.set_partition(until=1.0, start=0.5)
    assert not link.send("during", 0.5)
    assert not link.send("during", 0.9)
    assert link.send("after", 1.0)
    assert [x for _, x in link.deliver(math.inf)] == ["before", "after"]
    st = link.stats()
    assert st["dropped_partition"] == 2 and st["dropped"] == 2 and _identity(link)


def test_window_does_not_shift_random_sequence():
    cfg = LinkConfig(latency=0.05, jitter=0.01, reorder=True, loss=0.1)
    a, b = Link(cfg, seed=9), Link(cfg, seed=9)
    b.set_partition(until=0.5)
    for i in range(100):
        a.send(i, i * 0.01)
        b.send(i, i * 0.01)
    ra = [r for r in a.deliver(math.inf) if r[1] >= 50]
    rb = b.deliver(math.inf)
    assert ra == rb and len(rb) > 30


def test_stats_percentiles():
    link = Link(LinkConfig(latency=0.1, jitter=0.02, reorder=True), seed=2, delay_window=500)
    for i in range(2000):
        link.send(i, i * 0.01)
    link.deliver(math.inf)
    d = link.stats()["delay"]
    assert d["count"] == 2000
    assert d["mean"] == pytest.approx(0.1, abs=0.003)
    assert d["median"] == pytest.approx(0.1, abs=0.005)
    assert d["p99"] == pytest.approx(0.1 + 2.326 * 0.02, abs=0.01)
    assert d["max"] >= d["p99"] >= d["median"]
    assert math.isnan(Link(LinkConfig(), seed=0).stats()["delay"]["mean"])


@pytest.mark.parametrize("kw", [dict(latency=-0.1), dict(jitter=-1e-3), dict(loss=1.5), dict(loss=-0.1),
                                dict(loss=math.nan), dict(latency=math.nan), dict(jitter=math.inf),
                                dict(burst=(0.1, 2.0)), dict(burst={"p": 0.1}), dict(reorder="yes")])
def test_config_validation(kw):
    with pytest.raises(ValueError):
        LinkConfig(**kw)


def test_runtime_validation():
    link = Link(LinkConfig(), seed=0)
    with pytest.raises(ValueError):
        link.send("x", math.nan)
    with pytest.raises(ValueError):
        link.set_extra_latency(-1.0, until=1.0)
    with pytest.raises(ValueError):
        link.set_loss_burst(1.2, until=1.0)
    with pytest.raises(ValueError):
        link.set_partition(until=math.nan)
