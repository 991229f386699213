"""The Create 2 driver against the emulated OI on a real pty (both in this process, on threads),
and against fake ports that write short or break mid-frame. Waits are conditions with deadlines."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from agents.devices import create2_oi as oi
from agents.devices.create2 import Create2Driver
from agents.devices.create2_emu import Create2Emulator, main
from agents.devices.simrobot import SimRobot
from agents.devices.transport import DriverError
from fleet.diffdrive import DiffDrive
from fleet.errors import ConfigError
from tests.integration.conftest import until

pytestmark = pytest.mark.integration

DD = DiffDrive()
M_PER_COUNT = math.pi * 0.072 / 508.8


class Rig:
    def __init__(self, tmp: Path, deadman_s: float = 0.2) -> None:
        self.robot = SimRobot((1.0, -2.0, 0.5))
        self.link = str(tmp / "create2")
        self.emu = Create2Emulator(self.robot, link=self.link, seed=3)
        self.emu.start()
        self.drv = Create2Driver(self.link, DD, deadman_s=deadman_s)
        self.drv.open()

    def first_frame(self) -> tuple[float, float, float]:
        return until("the first stream frame", self.drv.odometry, 5.0, 0.01)

    def drive_for(self, v: float, w: float, seconds: float, every_s: float = 0.05) -> float:
        """A control loop: drive() every every_s for seconds; the clock time of the last drive()."""
        end = time.monotonic() + seconds
        last = time.monotonic()
        while time.monotonic() < end:
            self.drv.drive(v, w)
            last = time.monotonic()
            time.sleep(every_s)
        return last

    def down(self) -> None:
        self.drv.close()
        self.emu.stop()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.down()


def _stopped(robot: SimRobot) -> bool:
    return robot.wheels() == (0.0, 0.0)


def test_drive_forward_odometry_matches_truth(rig: Rig) -> None:
    rig.first_frame()
    assert rig.drv.sensors is not None and rig.drv.sensors.oi_mode == oi.MODE_SAFE
    pose0 = rig.robot.pose()
    _, l0, r0 = rig.drv.odometry()  # type: ignore[misc]
    tl0, tr0 = rig.robot.travel()
    v, w = 0.25, 0.4
    want_l, want_r = DD.to_wheels(v, w)
    rig.drive_for(v, w, 0.6)
    speeds = rig.drv.wheel_speeds()
    assert speeds is not None
    assert speeds[0] == pytest.approx(want_l, abs=0.03) and speeds[1] == pytest.approx(want_r, abs=0.03)
    assert rig.robot.wheels() == (pytest.approx(want_l, abs=1e-3), pytest.approx(want_r, abs=1e-3))
    rig.drv.drive(0.0, 0.0)
    until("the robot stopped", lambda: _stopped(rig.robot), 2.0, 0.01)
    stop_t = time.monotonic()
    until("a frame after the stop", lambda: rig.drv.odometry()[0] > stop_t + 0.1, 2.0, 0.01)  # type: ignore[index]
    _, l1, r1 = rig.drv.odometry()  # type: ignore[misc]
    tl1, tr1 = rig.robot.travel()
    assert tl1 - tl0 > 0.05 and tr1 - tr0 > 0.1  # it did drive
    # cumulative wheel travel: the truth to the encoder's resolution (counts are rounded)
    assert l1 - l0 == pytest.approx(tl1 - tl0, abs=1.5 * M_PER_COUNT)
    assert r1 - r0 == pytest.approx(tr1 - tr0, abs=1.5 * M_PER_COUNT)
    # constant wheels from rest to rest make one arc: the odometry pose is the true pose
    x, y, th = DD.odometry_step(pose0, l1 - l0, r1 - r0)
    tx, ty, tth = rig.robot.pose()
    assert math.hypot(x - tx, y - ty) < 2e-3
    assert th == pytest.approx(tth, abs=1e-2)
    assert rig.drv.faults == set()
    assert rig.drv.wheel_speeds() == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))


def test_encoder_counts_wrap_both_ways_end_to_end(tmp_path: Path) -> None:
    """Counters that start near the 16-bit wrap: a spin in place takes the left one down through
    -32768 and the right one up through 32767; the cumulative travel follows the truth."""
    robot = SimRobot()
    emu = Create2Emulator(robot, encoder_start=(-32700, 32700))
    emu.start()
    drv = Create2Driver(emu.path, DD)
    drv.open()
    try:
        until("the first frame", drv.odometry, 5.0, 0.01)
        assert drv.sensors.left_encoder_counts < -32600 and drv.sensors.right_encoder_counts > 32600  # type: ignore[union-attr]
        _, l0, r0 = drv.odometry()  # type: ignore[misc]
        tl0, tr0 = robot.travel()
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            drv.drive(0.0, 2.0)  # wheels -0.235 / +0.235 m/s
            time.sleep(0.05)
        drv.drive(0.0, 0.0)
        until("stopped", lambda: _stopped(robot), 2.0, 0.01)
        t = time.monotonic()
        until("a frame after the stop", lambda: drv.odometry()[0] > t + 0.05, 2.0, 0.01)  # type: ignore[index]
        assert drv.sensors.left_encoder_counts > 0 and drv.sensors.right_encoder_counts < 0  # type: ignore[union-attr]
        _, l1, r1 = drv.odometry()  # type: ignore[misc]
        tl1, tr1 = robot.travel()
        assert tl1 - tl0 < -0.1 and tr1 - tr0 > 0.1
        assert l1 - l0 == pytest.approx(tl1 - tl0, abs=1.5 * M_PER_COUNT)
        assert r1 - r0 == pytest.approx(tr1 - tr0, abs=1.5 * M_PER_COUNT)
    finally:
        drv.close()
        emu.stop()


def test_deadman_zeroes_the_wheels_within_its_window(rig: Rig) -> None:
    rig.first_frame()
    last = rig.drive_for(0.2, 0.0, 0.3)
    assert not _stopped(rig.robot)
    end = last + 2.0
    while not _stopped(rig.robot):
        assert time.monotonic() < end, "timed out waiting for the deadman to stop the wheels"
        time.sleep(0.002)
    took = time.monotonic() - last
    print(f"deadman: wheels zero {took * 1000:.1f} ms after the last drive() (window 200 ms); "
          f"driver measured {rig.drv.deadman_latency_s * 1000:.1f} ms")  # type: ignore[operator]
    assert took >= 0.2 - 0.005  # not early
    assert took <= 0.2 * 1.25 + 0.1  # checks every <= 50 ms; 100 ms of scheduling slack
    assert rig.drv.deadman_stops == 1
    # once per lapse: nothing more is written while no command comes
    sent = rig.emu.commands[oi.DRIVE_DIRECT]
    time.sleep(0.3)
    assert rig.drv.deadman_stops == 1 and rig.emu.commands[oi.DRIVE_DIRECT] == sent


def test_wheel_drop_is_a_passive_fault_and_the_driver_stops_commanding(rig: Rig) -> None:
    rig.first_frame()
    rig.drive_for(0.2, 0.0, 0.2)
    rig.emu.wheel_drop()
    until("the passive fault", lambda: "passive" in rig.drv.faults, 2.0, 0.01)
    assert "wheel_drop" in rig.drv.faults
    assert rig.drv.stats()["passive_cause"] == "wheel drop"
    assert _stopped(rig.robot)
    sent = rig.emu.commands[oi.DRIVE_DIRECT]
    assert [rig.drv.drive(0.2, 0.0) for _ in range(5)] == [False] * 5
    time.sleep(0.3)  # the deadman window passes too
    assert rig.emu.commands[oi.DRIVE_DIRECT] == sent and _stopped(rig.robot)
    # an explicit re-arm, wheels back on the ground: Safe again, commands go through
    rig.emu.wheels_down()
    assert rig.drv.rearm()
    until("Safe again", lambda: rig.emu.mode == oi.MODE_SAFE, 2.0, 0.01)
    assert rig.drv.drive(0.1, 0.0)
    until("wheels moving", lambda: rig.robot.wheels() == (pytest.approx(0.1), pytest.approx(0.1)), 2.0, 0.01)
    assert "passive" not in rig.drv.faults


def test_garbage_burst_frames_resume_and_bad_frames_are_counted(rig: Rig) -> None:
    rig.first_frame()
    p = rig.drv.parser
    until("some frames", lambda: p.frames_ok > 10, 2.0, 0.01)
    ok, bad, skipped = p.frames_ok, p.frames_bad, p.bytes_skipped
    junk = rig.emu.garbage(400)
    until("frames resume after the garbage", lambda: p.frames_ok > ok + 20 and p.frames_bad > bad, 3.0, 0.01)
    assert p.bytes_skipped - skipped >= len(junk) - 172  # (a fake frame may hide some of it)
    assert "stream_silent" not in rig.drv.faults
    assert rig.drv.sensors is not None and rig.drv.sensors.oi_mode == oi.MODE_SAFE


def test_vanish_and_come_back_through_the_link(rig: Rig) -> None:
    rig.first_frame()
    rig.drive_for(0.2, 0.0, 0.3)
    rig.emu.vanish()
    until("port_lost", lambda: "port_lost" in rig.drv.faults, 2.0, 0.01)
    assert not rig.drv.drive(0.2, 0.0)  # nothing to write to
    _, l_lost, r_lost = rig.drv.odometry()  # type: ignore[misc]
    t_lost = rig.robot.travel()
    # the OI keeps the last command forever: the robot drives on without a host
    until("the robot drove on", lambda: rig.robot.travel()[0] - t_lost[0] > 0.05, 3.0, 0.01)
    assert rig.drv.reconnects == 0
    rig.emu.come_back()
    until("reconnected", lambda: rig.drv.reconnects == 1 and "port_lost" not in rig.drv.faults, 3.0, 0.01)
    until("wheels zeroed by the re-init", lambda: _stopped(rig.robot), 2.0, 0.01)
    back = time.monotonic()
    until("frames after the reconnect", lambda: (rig.drv.odometry() or (0.0,))[0] > back + 0.05, 2.0, 0.01)
    # never resumes motion on its own
    end = time.monotonic() + 0.4
    while time.monotonic() < end:
        assert _stopped(rig.robot)
        time.sleep(0.02)
    # unwrapping restarted without a jump: the outage's travel is not counted
    _, l_back, r_back = rig.drv.odometry()  # type: ignore[misc]
    assert abs(l_back - l_lost) < 0.01 and abs(r_back - r_lost) < 0.01
    assert rig.drv.faults == set()
    # a new drive() moves it again
    assert rig.drv.drive(0.1, 0.0)
    until("moving again", lambda: not _stopped(rig.robot), 2.0, 0.01)


def test_brownout_the_silent_stream_is_reinitialised_with_wheels_at_zero(rig: Rig) -> None:
    rig.first_frame()
    rig.drive_for(0.2, 0.0, 0.3)
    rig.emu.brownout()  # Off, no stream, counters restart at 0
    until("stream_silent", lambda: "stream_silent" in rig.drv.faults, 2.0, 0.01)
    assert _stopped(rig.robot) and rig.emu.mode == oi.MODE_OFF
    _, l_off, r_off = rig.drv.odometry()  # type: ignore[misc]
    until("re-initialised", lambda: rig.drv.silent_resyncs == 1 and rig.emu.mode == oi.MODE_SAFE, 3.0, 0.01)
    back = time.monotonic()
    until("frames again", lambda: rig.drv.odometry()[0] > back + 0.05, 2.0, 0.01)  # type: ignore[index]
    assert rig.drv.faults == set() and _stopped(rig.robot)
    # the counters restarted at 0: no jump in the cumulative travel
    _, l_on, r_on = rig.drv.odometry()  # type: ignore[misc]
    assert abs(l_on - l_off) < 1e-3 and abs(r_on - r_off) < 1e-3
    assert rig.drv.drive(0.1, 0.0)
    until("moving again", lambda: not _stopped(rig.robot), 2.0, 0.01)


def test_close_leaves_the_robot_in_passive(rig: Rig) -> None:
    rig.first_frame()
    rig.drv.drive(0.2, 0.0)
    until("moving", lambda: not _stopped(rig.robot), 2.0, 0.01)
    rig.drv.close()
    until("Passive, stream paused, wheels zero",
          lambda: rig.emu.mode == oi.MODE_PASSIVE and not rig.emu.streaming() and _stopped(rig.robot), 2.0, 0.01)
    assert rig.emu.pending_command_bytes() == 0
    assert not rig.drv.drive(0.2, 0.0)


def test_a_half_frame_leaves_the_oi_waiting(tmp_path: Path) -> None:
    """The emulator is faithful to the OI: a cut Drive Direct waits for its data bytes."""
    robot = SimRobot()
    emu = Create2Emulator(robot)
    path = emu.start()
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, oi.start() + oi.safe() + oi.drive_direct(100, 100)[:3])
            until("the half frame held", lambda: emu.pending_command_bytes() == 3, 2.0, 0.01)
            assert emu.mode == oi.MODE_SAFE and _stopped(robot)
            os.write(fd, oi.drive_direct(100, 100)[3:])
            until("the frame completed", lambda: robot.wheels() == (0.1, 0.1), 2.0, 0.01)
        finally:
            os.close(fd)
    finally:
        emu.stop()


# ---------------------------------------------------------------- fake ports: short and broken writes


class FakePort:
    """A pyserial-shaped port: writes at most `chunk` bytes per call (cycling), optionally raising
    after `break_after` more bytes; reads nothing."""

    def __init__(self, chunks: tuple[int, ...] = (1000,)) -> None:
        self.name = "fake"
        self.incoming = bytearray()  # what the robot "sent": read() hands it out
        self.chunks = chunks
        self.calls = 0
        self.written = bytearray()
        self.break_after: int | None = None
        self.broken_forever = False
        self.closed = False

    def write(self, data: Any) -> int:
        if self.broken_forever:
            raise OSError(5, "Input/output error")
        n = min(len(data), self.chunks[self.calls % len(self.chunks)])
        self.calls += 1
        if self.break_after is not None:
            n = min(n, self.break_after)
            self.break_after -= n
            if n == 0:
                self.break_after = None
                raise OSError(5, "Input/output error")
        self.written += bytes(data[:n])
        return n

    def flush(self) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        return len(self.incoming)

    def read(self, n: int) -> bytes:
        out = bytes(self.incoming[:n])
        del self.incoming[:n]
        return out

    def close(self) -> None:
        self.closed = True


def _commands(data: bytes) -> tuple[list[tuple[int, bytes]], int]:
    c = oi.CommandParser()
    cmds = c.feed(data)
    return cmds, c.pending


def _fake_driver(port: FakePort, clock: Any = time.monotonic, ports: list[FakePort] | None = None) -> Create2Driver:
    queue = [port] + list(ports or [])

    def factory(url: str, baud: int) -> FakePort:
        if not queue:
            raise DriverError(f"{url}: cannot open: gone")
        return queue.pop(0)

    drv = Create2Driver("fake://", DD, clock=clock, port_factory=factory)
    drv.open(threads=False)
    return drv


def test_short_writes_still_send_whole_frames() -> None:
    port = FakePort(chunks=(1, 2))
    drv = _fake_driver(port)
    for v in (0.1, -0.2, 0.3):
        assert drv.drive(v, 0.0)
    cmds, pending = _commands(bytes(port.written))
    assert pending == 0
    dds = [d for op, d in cmds if op == oi.DRIVE_DIRECT]
    assert dds[-3:] == [oi.drive_direct(100, 100)[1:], oi.drive_direct(-200, -200)[1:], oi.drive_direct(300, 300)[1:]]
    assert port.calls >= len(port.written) / 2  # it really went out one or two bytes at a time
    ops = [op for op, _ in cmds if op != 0]  # (the leading zeros of the re-sync are no-ops)
    assert ops[:5] == [oi.START, oi.SAFE, oi.DRIVE_DIRECT, oi.STREAM, oi.PAUSE_RESUME_STREAM]
    assert (oi.STREAM, bytes([len(oi.DRIVER_PACKETS), *oi.DRIVER_PACKETS])) in cmds
    drv.close()
    assert port.closed
    cmds, pending = _commands(bytes(port.written))
    assert pending == 0 and [op for op, _ in cmds][-3:] == [oi.DRIVE_DIRECT, oi.PAUSE_RESUME_STREAM, oi.START]


@pytest.mark.parametrize("cut", [1, 2, 3, 4])
def test_a_write_broken_mid_frame_is_resynchronised_before_the_next_command(cut: int) -> None:
    port = FakePort(chunks=(1, 2))
    drv = _fake_driver(port)
    before = len(port.written)
    port.break_after = cut
    assert not drv.drive(0.3, 0.0)
    assert bytes(port.written[before:]) == oi.drive_direct(300, 300)[:cut]  # half a frame went out
    assert "link_bad" in drv.faults
    assert drv.drive(0.1, 0.0)
    assert "link_bad" not in drv.faults and drv.resyncs == 1
    cmds, pending = _commands(bytes(port.written))
    assert pending == 0
    ops = [op for op, _ in cmds]
    # the OI reads, after the cut frame was completed: Start, Safe, zero wheels, ..., the new command
    i = len(ops) - 1 - ops[::-1].index(oi.START)
    assert ops[i + 1] == oi.SAFE and cmds[i + 2] == (oi.DRIVE_DIRECT, bytes(4))
    assert cmds[-1] == (oi.DRIVE_DIRECT, oi.drive_direct(100, 100)[1:])
    drv.close()


def test_a_port_that_stays_broken_is_reopened_with_wheels_at_zero() -> None:
    port, fresh = FakePort(), FakePort()
    drv = _fake_driver(port, ports=[fresh])
    assert drv.drive(0.2, 0.0)
    port.broken_forever = True
    assert not drv.drive(0.2, 0.0)  # the write fails: link bad
    assert not drv.drive(0.2, 0.0)  # the re-sync fails too: the port is given up
    assert "port_lost" in drv.faults
    drv.poll()  # the reader's step: close, reopen
    assert port.closed and drv.reconnects == 1 and "port_lost" not in drv.faults
    cmds, pending = _commands(bytes(fresh.written))
    assert pending == 0
    assert [d for op, d in cmds if op == oi.DRIVE_DIRECT] == [bytes(4)]  # only zero wheels
    assert drv.commanded == (0.0, 0.0)
    drv.close()


def test_deadman_with_a_fake_clock() -> None:
    now = [100.0]
    port = FakePort()
    drv = _fake_driver(port, clock=lambda: now[0])
    assert drv.check_deadman() <= 0.05  # nothing to do: check again within deadman_s / 4
    drv.drive(0.2, 0.0)
    now[0] += 0.15
    wait = drv.check_deadman()
    assert 0.0 < wait <= 0.05 + 1e-9 and drv.deadman_stops == 0
    now[0] += wait + 1e-6
    drv.check_deadman()
    assert drv.deadman_stops == 1 and drv.deadman_latency_s == pytest.approx(0.2, abs=2e-3)
    assert bytes(port.written).endswith(oi.drive_direct(0, 0))
    n = len(port.written)
    now[0] += 1.0
    drv.check_deadman()
    assert len(port.written) == n and drv.deadman_stops == 1  # once per lapse
    drv.close()


def _frame(mode: int = oi.MODE_SAFE, left: int = 0, right: int = 0, bumps: int = 0) -> bytes:
    values = {p: 0 for p in oi.DRIVER_PACKETS}
    values.update({7: bumps, 35: mode, 43: left, 44: right})
    return oi.encode_stream_frame(values.items())


def test_frame_stamps_stream_silence_and_speeds_with_a_fake_clock() -> None:
    now = [10.0]
    port = FakePort()
    drv = _fake_driver(port, clock=lambda: now[0])
    assert drv.odometry() is None and drv.wheel_speeds() is None
    # three frames arrive in one read: stamped one stream period apart, ending now
    port.incoming += _frame(left=32760, right=-5) + _frame(left=32767, right=-10) + _frame(left=-32766, right=-15)
    assert drv.poll() == 3
    stamp, left_m, right_m = drv.odometry()  # type: ignore[misc]
    assert stamp == 10.0
    assert left_m == pytest.approx(10 * M_PER_COUNT) and right_m == pytest.approx(-10 * M_PER_COUNT)
    assert drv.wheel_speeds() == (pytest.approx(10 * M_PER_COUNT / 0.03), pytest.approx(-10 * M_PER_COUNT / 0.03))
    assert drv.faults == set()
    now[0] += 0.076  # > 5 stream periods without a frame
    assert drv.faults == {"stream_silent"}
    port.incoming += _frame(left=-32756, right=-20, bumps=oi.BUMP_LEFT)
    drv.poll()
    assert drv.faults == {"bump"}
    drv.close()


def test_passive_after_safe_is_latched_but_early_frames_are_not_a_fault() -> None:
    port = FakePort()
    drv = _fake_driver(port)
    # frames from before our Safe took effect may still say Passive
    port.incoming += _frame(mode=oi.MODE_PASSIVE) * 3
    drv.poll()
    assert "passive" not in drv.faults
    port.incoming += _frame(mode=oi.MODE_SAFE) + _frame(mode=oi.MODE_PASSIVE, bumps=oi.WHEEL_DROP_RIGHT)
    drv.poll()
    assert drv.faults == {"passive", "wheel_drop"} and drv.stats()["passive_cause"] == "wheel drop"
    n = len(port.written)
    assert not drv.drive(0.1, 0.0) and len(port.written) == n
    port.incoming += _frame(mode=oi.MODE_PASSIVE)  # wheels back down: still latched
    drv.poll()
    assert drv.faults == {"passive"}
    assert drv.rearm() and drv.faults == set()
    assert bytes(port.written[n:]) == oi.start() + oi.safe() + oi.drive_direct(0, 0)
    assert drv.drive(0.1, 0.0)
    drv.close()


def test_a_robot_that_never_reaches_safe_is_a_passive_fault() -> None:
    port = FakePort()
    drv = _fake_driver(port)
    port.incoming += _frame(mode=oi.MODE_PASSIVE) * 6  # Safe refused (e.g. lifted at start)
    drv.poll()
    assert "passive" in drv.faults
    drv.close()


def test_silent_stream_reinitialises_once_per_interval_with_a_fake_clock() -> None:
    now = [50.0]
    port = FakePort()
    drv = _fake_driver(port, clock=lambda: now[0])
    n = len(port.written)
    now[0] += 0.9
    assert not drv.check_silence() and "stream_silent" in drv.faults
    now[0] += 0.2
    assert drv.check_silence() and drv.silent_resyncs == 1
    cmds, pending = _commands(bytes(port.written[n:]))
    assert pending == 0
    assert [op for op, _ in cmds if op] == [oi.START, oi.SAFE, oi.DRIVE_DIRECT, oi.STREAM, oi.PAUSE_RESUME_STREAM]
    now[0] += 0.5
    assert not drv.check_silence()  # at most once per resync_silent_s
    now[0] += 0.6
    assert drv.check_silence() and drv.silent_resyncs == 2
    port.incoming += _frame()
    drv.poll()
    now[0] += 0.01
    assert not drv.check_silence() and drv.faults == set()
    drv.close()


def test_full_mode_and_bad_parameters() -> None:
    port = FakePort()
    drv = Create2Driver("fake://", DD, mode="full", port_factory=lambda url, baud: port)
    drv.open(threads=False)
    cmds, _ = _commands(bytes(port.written))
    assert [op for op, _ in cmds if op][:2] == [oi.START, oi.FULL]
    drv.close()
    for kw, match in [({"deadman_s": 0.0}, "deadman_s"), ({"mode": "turbo"}, "create2.mode"),
                      ({"stream_ids": (7, 43, 44)}, "packet 35"), ({"stream_ids": (7, 99)}, "unknown packet")]:
        with pytest.raises(ConfigError, match=match):
            Create2Driver("fake://", DD, **kw)  # type: ignore[arg-type]
    with pytest.raises(DriverError, match="cannot open"):
        Create2Driver(str(Path("/nonexistent/tty")), DD).open()


def test_emulated_drive_and_quantized_speeds(tmp_path: Path) -> None:
    robot = SimRobot()
    emu = Create2Emulator(robot, quantize=True)
    path = emu.start()
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, oi.drive_direct(100, 100))  # Off: not heard
            os.write(fd, oi.start() + oi.drive_direct(100, 100))  # Passive: ignored
            until("two ignored drives", lambda: emu.ignored_drives == 2, 2.0, 0.01)
            os.write(fd, oi.safe() + oi.drive_direct(100, -30))
            # 28.5 mm/s controller steps: 100 -> 114, -30 -> -28.5
            until("quantised wheels", lambda: robot.wheels() == (pytest.approx(-0.0285), pytest.approx(0.114)),
                  2.0, 0.01)
            os.write(fd, oi.drive(-200, 500))  # R = 500 mm: v_r = v (R + L/2) / R, v_l = v (R - L/2) / R
            until("Drive", lambda: emu.snapshot()["streaming"] is False and robot.wheels() == (
                pytest.approx(0.0285 * round(-0.153 / 0.0285)), pytest.approx(0.0285 * round(-0.247 / 0.0285))),
                2.0, 0.01)
            os.write(fd, oi.stop())
            until("Off and stopped", lambda: emu.mode == oi.MODE_OFF and _stopped(robot), 2.0, 0.01)
        finally:
            os.close(fd)
    finally:
        emu.stop()


# ---------------------------------------------------------------- the command line


def test_main_runs_for_seconds_and_writes_the_true_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pose.json"
    assert main(["--pose", "1,2,0.5", "--seconds", "0.2", "--json-out", str(out), "--link", str(tmp_path / "c2")]) == 0
    line = capsys.readouterr().out.strip().splitlines()
    assert line == [f"create2: {tmp_path / 'c2'}"]
    data = json.loads(out.read_text())
    assert (data["x_m"], data["y_m"], data["theta_rad"]) == (1.0, 2.0, 0.5)
    assert not (tmp_path / "c2").exists()  # the link goes with the emulator


@pytest.mark.parametrize("argv, match", [(["--pose", "1,2"], "--pose"), (["--seconds", "-1"], "--seconds"),
                                         (["--link", "/nonexistent/dir/c2"], "link directory")])
def test_main_bad_arguments_are_one_line(argv: list[str], match: str, capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code  # type: ignore[assignment]
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_emulator_process_serves_the_driver_and_stops_on_sigterm(tmp_path: Path) -> None:
    out = tmp_path / "pose.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agents.devices.create2_emu", "--json-out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline().strip()  # type: ignore[union-attr]
        assert line.startswith("create2: /dev/")
        drv = Create2Driver(line.split(": ", 1)[1], DD)
        drv.open()
        try:
            until("a frame", drv.odometry, 5.0, 0.01)
            drv.drive(0.3, 0.0)
            until("travel", lambda: drv.odometry()[1] > 0.03, 3.0, 0.01)  # type: ignore[index]
        finally:
            drv.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5.0) == 0
        data = json.loads(out.read_text())
        assert data["oi_mode"] == "passive" and data["x_m"] > 0.03 and data["travel_left_m"] > 0.03
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5.0)
        proc.stdout.close()  # type: ignore[union-attr]
        proc.stderr.close()  # type: ignore[union-attr]
