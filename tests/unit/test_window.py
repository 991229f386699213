"""The agent's sample windows (agents/loopstats.py Window): the newest n samples, median and p99."""

import random
import statistics

import pytest

from agents.loopstats import Window


def _ref(xs: list[float]) -> tuple[float, float]:
    a = sorted(xs)
    return max(0.0, statistics.median(a)), max(0.0, a[min(len(a) - 1, int(0.99 * len(a)))])


def test_empty_has_no_percentiles() -> None:
    assert Window(10).pct() == (None, None)
    assert len(Window(10)) == 0


@pytest.mark.parametrize("count", [1, 2, 3, 7, 10, 11, 25, 1999, 2000, 2001, 4567])
def test_matches_sorting_the_newest_samples(count: int) -> None:
    rng = random.Random(count)
    xs = [rng.uniform(-5.0, 3000.0) for _ in range(count)]
    w = Window(2000 if count > 100 else 10)
    for x in xs:
        w.add(x)
    newest = xs[-(2000 if count > 100 else 10):]
    assert len(w) == len(newest)
    assert w.pct() == pytest.approx(_ref(newest), abs=0.0)


def test_the_oldest_samples_leave() -> None:
    w = Window(4)
    for x in (1000.0, 1000.0, 1000.0, 1.0, 2.0, 3.0, 4.0):  # the 1000s are overwritten by the wrap
        w.add(x)
    assert len(w) == 4 and w.pct() == (2.5, 4.0)


def test_negative_samples_clamp_to_zero() -> None:
    w = Window(4)
    for x in (-3.0, -2.0, -1.0):
        w.add(x)
    assert w.pct() == (0.0, 0.0)
