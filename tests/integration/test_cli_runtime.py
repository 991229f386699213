"""One-shot commands against a fleet with no supervisor (a real Zenoh session on loopback)."""

from __future__ import annotations

import pytest

from agents import cli

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("verb", ["status", "stop", "resume", "estop"])
def test_one_shot_command_without_a_supervisor_says_so(capsys: pytest.CaptureFixture[str], verb: str) -> None:
    # a lone session on loopback (no peers, multicast scouting off): the query finds nobody
    assert cli.main([verb, "--fleet", "nobody-here", "--timeout", "0.5", "--listen", "tcp/127.0.0.1:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"tcr {verb}: error: no supervisor answered on tcr/nobody-here/supervisor/{verb} within 0.5 s"]
