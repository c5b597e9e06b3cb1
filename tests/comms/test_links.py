"""Tests of the simulated link model (comms/links.py): latency, jitter, bandwidth queueing,
loss, range and the determinism of each link's random stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from comms.links import Link, LinkLimits


@pytest.mark.parametrize(("latency", "send"), [(2.5, 0.0), (2.5, 10.0), (0.0, 3.5), (0.75, 7.25)],
                         ids=["2.5s-at-0", "2.5s-at-10", "zero", "0.75s-at-7.25"])
def test_latency_gives_exact_delivery_time(latency, send):
    """With only a latency set, a message sent at t is delivered at exactly t + latency."""
    link = Link(LinkLimits(latency=latency), seed=0, src=0, dst=1)
    for i in range(5):
        assert link.admit(send + i, 500, (0.0, 0.0), (1e6, 0.0)) == send + i + latency


def test_jitter_stays_within_its_bound_and_spreads():
    """Delays are latency + U * jitter with U in [0, 1): within [latency, latency + jitter],
    spread over that interval, with mean close to latency + jitter / 2."""
    lat, jit, n = 1.0, 0.5, 4000
    link = Link(LinkLimits(latency=lat, jitter=jit), seed=7, src=1, dst=0)
    delays = np.array([link.admit(float(k), 100, None, None) - k for k in range(n)])
    assert np.all(delays >= lat) and np.all(delays <= lat + jit)
    assert delays.max() - delays.min() > 0.95 * jit
    sd = jit / math.sqrt(12 * n)
    assert abs(delays.mean() - (lat + jit / 2)) < 5 * sd


@pytest.mark.parametrize(("n", "size", "bandwidth", "latency"),
                         [(5, 1000, 500.0, 0.0), (8, 250, 1000.0, 1.5), (3, 4096, 2048.0, 0.25)],
                         ids=["2s-each", "0.25s-each+latency", "2s-each+latency"])
def test_bandwidth_burst_is_queued_fifo(n, size, bandwidth, latency):
    """A burst of n messages of size s sent at t on a link of bandwidth b is delivered at
    t + s/b, t + 2 s/b, ... (+ latency): each waits behind the ones before it."""
    t = 10.0
    link = Link(LinkLimits(latency=latency, bandwidth=bandwidth), seed=1, src=0, dst=1)
    got = [link.admit(t, size, None, None) for _ in range(n)]
    want = [t + (i + 1) * size / bandwidth + latency for i in range(n)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_bandwidth_queue_drains_when_the_link_is_idle():
    """A message sent after the queue has emptied waits only for its own transmission; one
    sent while the queue is still busy waits behind it."""
    link = Link(LinkLimits(bandwidth=100.0), seed=2, src=0, dst=1)
    for _ in range(4):
        link.admit(0.0, 100, None, None)        # busy until 4.0
    assert link.admit(2.0, 100, None, None) == pytest.approx(5.0, abs=1e-12)   # behind the burst
    assert link.admit(9.0, 100, None, None) == pytest.approx(10.0, abs=1e-12)  # idle: no wait
    assert link.admit(9.5, 50, None, None) == pytest.approx(10.5, abs=1e-12)   # behind one


def test_loss_rate_within_binomial_bound():
    """With loss p = 0.3 over 5000 messages, the number lost is within 5 sigma of n p, and the
    link's counter equals the number of dropped messages."""
    n, p = 5000, 0.3
    link = Link(LinkLimits(loss=p), seed=11, src=2, dst=3)
    dropped = sum(link.admit(float(k), 200, None, None) is None for k in range(n))
    assert abs(dropped - n * p) <= 5 * math.sqrt(n * p * (1 - p))
    assert link.lost == dropped
    assert link.out_of_range == 0


@pytest.mark.parametrize(("dst", "delivered"),
                         [((60.0, 80.0), True), ((99.999, 0.0), True), ((100.001, 0.0), False),
                          ((-70.72, -70.72), False), ((0.0, 0.0), True)],
                         ids=["exactly-range", "just-inside", "just-outside", "diagonal-out",
                              "same-place"])
def test_range_cutoff_drops_exactly_beyond_range(dst, delivered):
    """A message is dropped if and only if the ends are farther apart than comm_range."""
    link = Link(LinkLimits(comm_range=100.0), seed=0, src=0, dst=1)
    at = link.admit(3.0, 100, (0.0, 0.0), dst)
    assert (at is not None) is delivered
    assert link.out_of_range == (0 if delivered else 1)
    if delivered:
        assert at == 3.0


def test_range_ignored_without_positions():
    """Without a sender or receiver position the range limit cannot apply."""
    link = Link(LinkLimits(comm_range=1.0), seed=0, src=0, dst=1)
    assert link.admit(0.0, 10, None, (1e6, 0.0)) == 0.0
    assert link.admit(0.0, 10, (1e6, 0.0), None) == 0.0


def _trace(link: Link, n: int = 300) -> list:
    rng = np.random.default_rng(5)
    sizes = rng.integers(100, 2000, n)
    return [link.admit(0.1 * k, int(sizes[k]), (0.0, 0.0), (50.0 * (k % 3), 0.0))
            for k in range(n)]


LIMITS = LinkLimits(latency=0.3, jitter=0.4, bandwidth=5000.0, loss=0.25, comm_range=90.0)


def test_same_seed_and_ends_give_the_same_sequence():
    """Two links with the same limits, seed and ends deliver and drop identically."""
    assert _trace(Link(LIMITS, 42, 0, 1)) == _trace(Link(LIMITS, 42, 0, 1))


@pytest.mark.parametrize(("seed", "src", "dst"), [(42, 1, 0), (42, 0, 2), (43, 0, 1)],
                         ids=["reversed-ends", "other-dst", "other-seed"])
def test_different_ends_or_seed_give_different_sequences(seed, src, dst):
    """Links with other ends or another seed draw from other streams."""
    assert _trace(Link(LIMITS, seed, src, dst)) != _trace(Link(LIMITS, 42, 0, 1))


def test_dropped_messages_keep_the_stream_aligned():
    """A message dropped out of range still takes its two draws: later messages get the same
    fate and jitter as on a link where it was in range."""
    lim = LinkLimits(jitter=1.0, loss=0.3, comm_range=100.0)
    a, b = Link(lim, 9, 0, 1), Link(lim, 9, 0, 1)
    for k in range(50):
        far = (500.0, 0.0) if k % 7 == 3 else (10.0, 0.0)
        ra = a.admit(float(k), 10, (0.0, 0.0), (10.0, 0.0))
        rb = b.admit(float(k), 10, (0.0, 0.0), far)
        if k % 7 != 3:
            assert ra == rb
        else:
            assert rb is None
    assert b.out_of_range == 7


def test_unlimited_flag():
    """LinkLimits.unlimited is True only when no limit is set."""
    assert LinkLimits().unlimited
    for kw in ({"latency": 0.1}, {"jitter": 0.1}, {"bandwidth": 1.0}, {"loss": 0.1},
               {"comm_range": 5.0}):
        assert not LinkLimits(**kw).unlimited


def test_admit_many_is_admit_in_turn():
    """A relay's batch through admit_many: the delivery times, counts and the random stream
    of admitting each message in turn, in range or not, cut or not, with a queue."""
    rng = np.random.default_rng(7)
    for lim, cut in ((LIMITS, None), (LIMITS, (2.0, 3.0)), (LinkLimits(comm_range=10.0), None),
                     (LinkLimits(loss=0.5, bandwidth=100.0, jitter=0.2), (0.0, 0.5))):
        for dst in ((0.0, 50.0), (0.0, 500.0), None):
            one, many = (Link(lim, seed=3, src=1, dst=2, cut=cut) for _ in range(2))
            sends = [(float(t), int(s)) for t, s in zip(np.sort(rng.uniform(0, 4, 30)),
                                                        rng.integers(50, 400, 30), strict=True)]
            expect = [one.admit(t, s, (0.0, 0.0), dst) for t, s in sends]
            assert many.admit_many(sends, (0.0, 0.0), dst) == expect
            assert (many.lost, many.out_of_range, many.cut_count, many.free_at) == (
                one.lost, one.out_of_range, one.cut_count, one.free_at)
            assert many.rng.random() == one.rng.random()
    assert Link(LIMITS, 0, 1, 2).admit_many([], None, None) == []
