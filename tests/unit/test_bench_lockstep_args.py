"""tcr bench lockstep's and the supervisor's clock-window arguments (pure)."""

import pytest

from agents.bench_lockstep import parse_windows
from agents.supervisor import window_error
from protocols.messages import MAX_LOCKSTEP_WINDOW


def test_windows_parse_in_order() -> None:
    assert parse_windows("1,4") == [1, 4]
    assert parse_windows(str(MAX_LOCKSTEP_WINDOW)) == [MAX_LOCKSTEP_WINDOW]


@pytest.mark.parametrize(("text", "names"), [("1,x", "'1,x'"), ("0", "got 0"), (str(MAX_LOCKSTEP_WINDOW + 1), f"got {MAX_LOCKSTEP_WINDOW + 1}"), ("", "''")])
def test_bad_windows_name_the_flag_and_the_value(text: str, names: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_windows(text)
    assert str(e.value).startswith("--windows:") and names in str(e.value) and "\n" not in str(e.value)


def test_window_error_only_outside_the_range() -> None:
    assert window_error(1) is None and window_error(MAX_LOCKSTEP_WINDOW) is None
    assert "from 1 to" in (window_error(0) or "") and "got -3" in (window_error(-3) or "")
