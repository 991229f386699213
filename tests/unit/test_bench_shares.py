"""tcr bench fleet's CPU accounting from two /proc/stat readings (pure)."""

from agents.bench_fleet import cpu_share


def test_cpu_share_splits_busy_steal_idle() -> None:
    a = {"user": 100, "nice": 0, "system": 50, "idle": 800, "iowait": 5, "irq": 0, "softirq": 3, "steal": 2}
    b = {"user": 110, "nice": 0, "system": 60, "idle": 865, "iowait": 10, "irq": 0, "softirq": 3, "steal": 12}
    assert cpu_share(a, b) == {"busy_pct": 20.0, "steal_pct": 10.0, "idle_pct": 70.0}


def test_cpu_share_without_readings_is_empty() -> None:
    assert cpu_share({}, {"user": 1}) == {}
