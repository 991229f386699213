"""A loopback fleet for integration tests: real processes on 127.0.0.1, multicast scouting off,
an ephemeral router port, every process stopped by its pid in teardown. Tests wait on
conditions with deadlines (the `until` helper), never on sleeps."""

from __future__ import annotations

import os
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

zenoh = pytest.importorskip("zenoh")

from agents.demo import Fleet, wait_port  # noqa: E402
from agents.request_cmd import ask  # noqa: E402
from agents.zenoh_cfg import free_tcp_port, loopback_session  # noqa: E402
from protocols import codec, keys  # noqa: E402
from protocols import messages as m  # noqa: E402

pytestmark = pytest.mark.integration


def until(what: str, cond: Callable[[], Any], timeout_s: float, every_s: float = 0.1) -> Any:
    """Poll cond() until it is truthy; fail with what we were waiting for at the deadline."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = cond()
        if last:
            return last
        time.sleep(every_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what} (last: {last!r})")


class LoopbackFleet:
    def __init__(self, tmp: Path, clock: str = "realtime") -> None:
        self.tmp = tmp
        self.clock = clock
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.name = f"it-{os.getpid()}-{self.port}"
        self.fleet = Fleet(tmp)
        self.procs = self.fleet.procs
        self.poses: dict[str, list[m.Pose]] = {}
        self._lock = threading.Lock()
        self.session = None

    def start(self, name: str, *args: str) -> subprocess.Popen:
        return self.fleet.start(name, *args)

    def up(self, robots: list[tuple[str, str | list[str]]], scenario: str, supervisor_args: tuple[str, ...] = ()) -> None:
        """Router, supervisor (with supervisor_args), agents (id, extra args) and a session of
        our own; all alive."""
        self.start("router", "router", "--listen", self.endpoint)
        wait_port(self.port, 10.0)
        self.start(
            "supervisor", "supervisor", "--fleet", self.name, "--clock", self.clock, "--connect", self.endpoint,
            "--report-dir", str(self.tmp / "as-placed"), *supervisor_args,
        )
        for rid, extra in robots:
            self.agent(rid, scenario, extra)
        self.session = loopback_session(self.endpoint)
        dec = codec.Decoder(m.Pose)

        def on_pose(s: Any) -> None:
            p = dec.try_decode(s.payload.to_bytes())
            if p is not None:
                with self._lock:
                    self.poses.setdefault(p.robot_id, []).append(p)

        self._sub = self.session.declare_subscriber(keys.all_poses(self.name), on_pose)
        until("every robot alive", lambda: {r for r, _ in robots} <= set(self.status().get("alive", [])), 30.0, 0.2)

    def agent(self, rid: str, scenario: str, extra: str | list[str] = "") -> subprocess.Popen:
        args = ["agent", "--id", rid, "--fleet", self.name, "--scenario", scenario, "--clock", self.clock, "--connect", self.endpoint]
        if isinstance(extra, list):
            args.extend(extra)
        elif extra:
            args.append(extra)
        return self.start(rid, *args)

    def ask(self, verb: str, req: m.Request) -> m.Reply:
        return ask(self.session, self.name, verb, req, 10.0)

    def status(self) -> dict:
        return self.ask("status", m.StatusRequest()).data

    def robot(self, rid: str) -> dict:
        return self.status().get("robots", {}).get(rid, {})

    def last_pose(self, rid: str) -> m.Pose | None:
        with self._lock:
            ps = self.poses.get(rid)
            return ps[-1] if ps else None

    def down(self) -> None:
        if self.session is not None:
            self.session.close()
        self.fleet.stop_all()


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[LoopbackFleet]:
    f = LoopbackFleet(tmp_path)
    try:
        yield f
    finally:
        f.down()


@pytest.fixture
def lockstep_fleet(tmp_path: Path) -> Iterator[LoopbackFleet]:
    f = LoopbackFleet(tmp_path, clock="lockstep")
    try:
        yield f
    finally:
        f.down()


def scenario_text(name: str) -> str:
    from agents.demo import scenario_text as text

    return text(name)
