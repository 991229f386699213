"""Cumulative lateness counts (agents/loopstats.py) and the exact windowed p99 taken from two readings."""

import random

from agents.loopstats import LateCounts, Window, p99_bound_us
from protocols.messages import LATE_EDGES_US


def _edge_at_or_above(x: float) -> float:
    return next((e for e in LATE_EDGES_US if x <= e), float("inf"))


def test_buckets_hold_their_upper_edge_and_overflow_goes_last() -> None:
    c = LateCounts()
    for x in (0.0, 250.0, 250.1, 10000.0, 100000.0, 100000.5):
        c.add(x)
    assert c.counts[0] == 2 and c.counts[1] == 1 and c.counts[LATE_EDGES_US.index(10000.0)] == 1
    assert c.counts[-2] == 1 and c.counts[-1] == 1 and sum(c.counts) == 6


def test_windowed_p99_is_the_bucket_of_the_window_sample_p99() -> None:
    rng = random.Random(3)
    c = LateCounts()
    for _ in range(500):  # before the window: very late periods that must not count
        c.add(40000.0)
    before = list(c.counts)
    w = Window(3000)
    for _ in range(3000):
        x = rng.expovariate(1 / 800.0)
        c.add(x)
        w.add(x)
    _, p99 = w.pct()
    assert p99 is not None
    assert p99_bound_us(before, c.counts) == _edge_at_or_above(p99)
    assert p99_bound_us([], c.counts) == _edge_at_or_above(40000.0) == 50000.0  # from the start, the late ones dominate


def test_no_periods_or_mismatched_readings_give_none() -> None:
    c = LateCounts()
    assert p99_bound_us([], c.counts) is None
    c.add(1.0)
    assert p99_bound_us(c.counts, c.counts) is None
    assert p99_bound_us([0, 1], c.counts) is None
    assert p99_bound_us(c.counts, [0] * len(c.counts)) is None  # counts went backwards (a restart)


def test_all_above_the_edges_is_inf() -> None:
    c = LateCounts()
    for _ in range(10):
        c.add(1e6)
    assert p99_bound_us([], c.counts) == float("inf")
