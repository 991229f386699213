"""An iRobot Create 2 on a pty: the Open Interface, byte for byte, over a simulated body.

The emulator owns a pty pair (``os.openpty()``, raw mode on the slave so bytes pass untouched);
the driver under test opens the slave path (or a stable symlink to it, like /dev/serial/by-id)
exactly as it would open /dev/ttyUSB0. Behind the OI sits a :class:`SimRobot`, the ground truth.

What the OI does here, as the real one does (DEVICES.md):
- commands are parsed with their exact data byte counts: a command waits for all its data bytes;
  unknown opcodes (and 0) are ignored;
- modes: Off until Start; Start -> Passive; Safe; Full; Stop -> Off; Reset -> Off (encoders
  restart at 0). In Off only Start is heard. Entering Passive or Off stops the wheels;
- Drive Direct / Drive move the wheels only in Safe/Full (ignored, and counted, in Passive); the
  last command is kept forever (there is no timeout in the OI);
- every stream period the body is stepped with the commanded wheel speeds (optionally quantised
  to the ~28.5 mm/s steps of the speed controller) and, when a stream was requested, one frame of
  the requested packets goes out with a correct checksum. The real OI streams in every mode but
  Off (sensors can be read in Passive), and so does this one: that is how a driver sees the mode
  fall to Passive;
- encoder counts (43/44) come from the wheel travel: signed 16 bits, wrapping, counting in the
  commanded direction;
- a wheel drop in Safe stops the motors and falls back to Passive (Full ignores it); Safe is
  refused (stays Passive) while a wheel is dropped.

Threads: one reads the pty master (blocking in select, woken by a pipe), one steps the body and
streams on a drift-free schedule. Fault injection for tests: :meth:`wheel_drop`, :meth:`brownout`,
:meth:`garbage`, :meth:`vanish` / :meth:`come_back`.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import random
import select
import signal
import struct
import sys
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.console import Parser, error, write_json
from agents.devices import create2_oi as oi
from agents.devices.simrobot import SimRobot
from agents.devices.transport import DriverError

#: the speed controller's resolution (DEVICES.md)
SPEED_STEP_MPS = 0.0285

_S16 = struct.Struct(">h")


class Create2Emulator:
    """The Create 2 OI on a pty, stepping ``robot`` (see the module docstring)."""

    def __init__(
        self,
        robot: SimRobot,
        link: str | None = None,
        stream_period_s: float = 0.015,
        quantize: bool = False,
        *,
        clock: Callable[[], float] = time.monotonic,
        seed: int | None = None,
        counts_per_rev: float = 508.8,
        wheel_diameter_m: float = 0.072,
        battery_capacity_mah: int = 2600,
        encoder_start: tuple[int, int] = (0, 0),
    ) -> None:
        if not (math.isfinite(stream_period_s) and stream_period_s > 0.0):
            raise DriverError(f"create2 emulator: stream period must be > 0 s, got {stream_period_s!r}")
        self.robot = robot
        self.link = link
        self.stream_period_s = float(stream_period_s)
        self.quantize = quantize
        self.clock = clock
        self._rng = random.Random(seed)
        self.m_per_count = math.pi * wheel_diameter_m / counts_per_rev

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._parser = oi.CommandParser()
        self._master: int | None = None
        self._slave: int | None = None
        self._to_close: list[int] = []
        self._closed = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self.device: str | None = None  # the current slave path

        self.mode = oi.MODE_OFF
        self._stream_ids: tuple[int, ...] = ()
        self._streaming = False
        self._bumps = 0  # packet 7 bits
        self._cliffs = 0  # bit i: packet 9 + i
        self._requested = (0, 0)  # (right_mmps, left_mmps) last Drive Direct / Drive
        self._drive = (0, 0)  # (velocity_mmps, radius_mm) of the last Drive
        self._count_origin = (0.0, 0.0)  # wheel travel at the last Reset
        self._count_start = (int(encoder_start[0]), int(encoder_start[1]))  # counters then (0 after Reset)
        self._capacity_mah = battery_capacity_mah
        self._charge_mah = 0.9 * battery_capacity_mah

        #: what happened, for tests and the final report
        self.commands: collections.Counter[int] = collections.Counter()  # opcode -> count
        self.ignored_drives = 0  # Drive / Drive Direct heard in Passive or Off
        self.frames_sent = 0
        self.bytes_dropped = 0  # the line was full (nobody reading)

    # ------------------------------------------------------------------ life cycle

    @property
    def path(self) -> str:
        """What a driver opens: the link when there is one, else the slave device."""
        return self.link if self.link is not None else (self.device or "")

    def start(self) -> str:
        """Create the pty (and the link), start the threads; returns :attr:`path`."""
        if self.link is not None:
            lp = Path(self.link)
            if not lp.parent.is_dir():
                raise DriverError(f"{self.link}: link directory does not exist")
            if lp.exists() and not lp.is_symlink():
                raise DriverError(f"{self.link}: exists and is not a symlink (not replacing it)")
        with self._lock:
            self._open_pty()
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._read_loop, name="create2-emu-reader", daemon=True),
            threading.Thread(target=self._step_loop, name="create2-emu-stepper", daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self.path

    def stop(self) -> None:
        """Stop the threads, close the pty, remove the link."""
        self._stop.set()
        self._wake()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        with self._lock:
            fds = self._to_close + [fd for fd in (self._master, self._slave) if fd is not None]
            self._to_close, self._master, self._slave = [], None, None
            self._unlink()
        for fd in fds + [self._wake_r, self._wake_w]:
            _close_fd(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> Create2Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ fault injection

    def wheel_drop(self, left: bool = True, right: bool = True) -> None:
        """Wheels drop: bits set in packet 7; in Safe the motors stop and the OI goes Passive."""
        with self._lock:
            self._bumps |= (oi.WHEEL_DROP_LEFT if left else 0) | (oi.WHEEL_DROP_RIGHT if right else 0)
            if self.mode == oi.MODE_SAFE:
                self._set_mode(oi.MODE_PASSIVE)

    def wheels_down(self) -> None:
        """The wheels are back on the ground (the OI stays in whatever mode it is in)."""
        with self._lock:
            self._bumps &= ~(oi.WHEEL_DROP_LEFT | oi.WHEEL_DROP_RIGHT)

    def brownout(self) -> None:
        """The battery sags under load and the OI reboots: Off, no stream, counters at 0 (what
        Reset does)."""
        with self._lock:
            self._apply(oi.RESET, b"")
            self.commands[oi.RESET] -= 1  # not a command the host sent

    def garbage(self, n: int) -> bytes:
        """Write n random bytes into the stream, between frames; the first is a stream header
        (19), so a parser sees at least one frame start that does not check. Returns the bytes."""
        junk = bytearray(self._rng.randbytes(max(0, n)))
        if junk:
            junk[0] = oi.STREAM_HEADER
        with self._lock:
            self._emit(bytes(junk))
        return bytes(junk)

    def vanish(self) -> None:
        """The device goes away: the pty master closes (the driver's port dies), the link goes."""
        with self._lock:
            fds = [fd for fd in (self._master, self._slave) if fd is not None]
            self._master = self._slave = None
            self.device = None
            self._unlink()
            if not fds:
                return
            self._closed.clear()
            self._to_close.extend(fds)
        if self._threads:
            self._wake()
            self._closed.wait(2.0)
        else:
            with self._lock:
                for fd in self._to_close:
                    _close_fd(fd)
                self._to_close = []

    def come_back(self) -> str:
        """The device returns on a new pty; the link is repointed. Returns :attr:`path`.
        The OI itself kept its state (mode, last command, a half-received frame)."""
        with self._lock:
            if self._master is None:
                self._open_pty()
        self._wake()
        return self.path

    # ------------------------------------------------------------------ state for tests

    def streaming(self) -> bool:
        with self._lock:
            return self._streaming

    def pending_command_bytes(self) -> int:
        """Bytes of a command the OI is still waiting to complete."""
        with self._lock:
            return self._parser.pending

    def snapshot(self) -> dict[str, Any]:
        x, y, th = self.robot.pose()
        tl, tr = self.robot.travel()
        with self._lock:
            mode, streaming = self.mode, self._streaming
        return {
            "x_m": x, "y_m": y, "theta_rad": th, "travel_left_m": tl, "travel_right_m": tr,
            "t_s": self.robot.t_s, "oi_mode": oi.MODE_NAMES[mode], "streaming": streaming,
            "frames_sent": self.frames_sent, "ignored_drives": self.ignored_drives,
        }

    # ------------------------------------------------------------------ the OI

    def _apply(self, op: int, data: bytes) -> None:
        """One whole command (under self._lock)."""
        self.commands[op] += 1
        if op == oi.START:
            self._set_mode(oi.MODE_PASSIVE)
        elif op == oi.STOP:
            self._set_mode(oi.MODE_OFF)
        elif op == oi.RESET:
            self._set_mode(oi.MODE_OFF)
            self._stream_ids, self._streaming = (), False
            self._count_origin = self.robot.travel()
            self._count_start = (0, 0)
        elif self.mode == oi.MODE_OFF:
            if op in (oi.DRIVE, oi.DRIVE_DIRECT):
                self.ignored_drives += 1
            return  # Off: the OI listens for Start only
        elif op == oi.SAFE:
            dropped = self._bumps & (oi.WHEEL_DROP_LEFT | oi.WHEEL_DROP_RIGHT)
            self._set_mode(oi.MODE_PASSIVE if dropped else oi.MODE_SAFE)
        elif op == oi.FULL:
            self._set_mode(oi.MODE_FULL)
        elif op == oi.DRIVE_DIRECT:
            right, left = struct.unpack(">hh", data)
            self._drive_wheels(right, left)
        elif op == oi.DRIVE:
            v, r_raw = struct.unpack(">hH", data)
            self._drive = (v, _S16.unpack(struct.pack(">H", r_raw))[0])
            self._drive_wheels(*_drive_to_wheels(v, r_raw, self.robot.wheelbase_m))
        elif op == oi.STREAM:
            self._stream_ids = tuple(p for p in data[1:] if p in oi.PACKETS)
            self._streaming = bool(self._stream_ids)
        elif op == oi.PAUSE_RESUME_STREAM:
            self._streaming = data[0] == 1 and bool(self._stream_ids)
        elif op == oi.SENSORS:
            if data[0] in oi.PACKETS:
                self._emit(oi.PACKETS[data[0]].encode(self._values().get(data[0], 0)))
        elif op == oi.QUERY_LIST:
            values = self._values()
            self._emit(b"".join(oi.PACKETS[p].encode(values.get(p, 0)) for p in data[1:] if p in oi.PACKETS))
        # Baud, LEDs, songs, ...: heard and ignored

    def _set_mode(self, mode: int) -> None:
        if mode in (oi.MODE_OFF, oi.MODE_PASSIVE):
            self._requested = (0, 0)
            self._drive = (0, 0)
            self.robot.set_wheels(0.0, 0.0)
        self.mode = mode

    def _drive_wheels(self, right_mmps: int, left_mmps: int) -> None:
        if self.mode not in (oi.MODE_SAFE, oi.MODE_FULL):
            self.ignored_drives += 1
            return
        right = min(max(right_mmps, -oi.WHEEL_MAX_MMPS), oi.WHEEL_MAX_MMPS)
        left = min(max(left_mmps, -oi.WHEEL_MAX_MMPS), oi.WHEEL_MAX_MMPS)
        self._requested = (right, left)
        r, lft = right / 1000.0, left / 1000.0
        if self.quantize:
            r, lft = _quantize(r), _quantize(lft)
        self.robot.set_wheels(lft, r)

    def _values(self) -> dict[int, int]:
        """Every packet's value now (under self._lock)."""
        tl, tr = self.robot.travel()
        left = self._count_start[0] + round((tl - self._count_origin[0]) / self.m_per_count)
        right = self._count_start[1] + round((tr - self._count_origin[1]) / self.m_per_count)
        vl, vr = self.robot.wheels()
        current_ma = -int(150 + 1500 * (abs(vl) + abs(vr)))  # discharging: negative
        return {
            7: self._bumps,
            9: self._cliffs & 1,
            10: (self._cliffs >> 1) & 1,
            11: (self._cliffs >> 2) & 1,
            12: (self._cliffs >> 3) & 1,
            21: 0,  # not charging
            22: int(14400 + 2000 * (self._charge_mah / self._capacity_mah - 0.5)),
            23: current_ma,
            24: 25,
            25: int(self._charge_mah),
            26: self._capacity_mah,
            34: 0,
            35: self.mode,
            38: len(self._stream_ids),
            39: self._drive[0],
            40: self._drive[1],
            41: self._requested[0],
            42: self._requested[1],
            43: _wrap16(left),
            44: _wrap16(right),
        }

    # ------------------------------------------------------------------ threads

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                fd = self._master
            watch = [self._wake_r] + ([fd] if fd is not None else [])
            try:
                ready, _, _ = select.select(watch, [], [], 1.0)
            except (OSError, ValueError):
                ready = []
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 256)
                except OSError:
                    pass
            with self._lock:
                closing, self._to_close = self._to_close, []
            for old in closing:
                _close_fd(old)
            if closing:
                self._closed.set()
            if fd is None or fd not in ready or fd in closing:
                continue
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except OSError:  # EIO: no slave open; we hold one, so only while being torn down
                self._stop.wait(0.05)
                continue
            with self._lock:
                if fd != self._master:
                    continue
                for op, args in self._parser.feed(data):
                    self._apply(op, args)

    def _step_loop(self) -> None:
        last = self.clock()
        deadline = last + self.stream_period_s
        while not self._stop.wait(max(0.0, deadline - self.clock())):
            now = self.clock()
            self.robot.advance(now - last)  # the commanded wheels, held since the last step
            with self._lock:
                vl, vr = self.robot.wheels()
                drawn = (150 + 1500 * (abs(vl) + abs(vr))) * (now - last) / 3600.0
                self._charge_mah = max(0.0, self._charge_mah - drawn)
                if self._streaming and self.mode != oi.MODE_OFF:
                    values = self._values()
                    self._emit(oi.encode_stream_frame((p, values.get(p, 0)) for p in self._stream_ids))
                    self.frames_sent += 1
            last = now
            deadline += self.stream_period_s
            if deadline < now:  # overrun: skip the missed slots, keep the phase
                deadline += self.stream_period_s * math.ceil((now - deadline) / self.stream_period_s)

    # ------------------------------------------------------------------ pty plumbing (under self._lock)

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, no CR/LF mapping: bytes pass untouched
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.device = os.ttyname(slave)
        if self.link is not None:
            tmp = f"{self.link}.tmp-{os.getpid()}"
            _unlink_quietly(tmp)
            os.symlink(self.device, tmp)
            os.replace(tmp, self.link)  # atomic repoint

    def _unlink(self) -> None:
        if self.link is not None and os.path.islink(self.link):
            _unlink_quietly(self.link)

    def _emit(self, data: bytes) -> None:
        """Bytes onto the line; dropped when nobody reads it (the pty is full) or it is gone."""
        fd = self._master
        if fd is None:
            self.bytes_dropped += len(data)
            return
        try:
            n = os.write(fd, data)
        except (BlockingIOError, OSError):
            n = 0
        self.bytes_dropped += len(data) - n

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass


def _drive_to_wheels(v_mmps: int, radius_raw: int, wheelbase_m: float) -> tuple[int, int]:
    """(right_mmps, left_mmps) the OI makes of Drive (velocity, radius): the centre moves at v on
    a circle of the given radius (mm, CCW positive); special radii straight / spin."""
    v = min(max(v_mmps, -oi.WHEEL_MAX_MMPS), oi.WHEEL_MAX_MMPS)
    if radius_raw in (oi.RADIUS_STRAIGHT, oi.RADIUS_STRAIGHT_ALT):
        return v, v
    radius = _S16.unpack(struct.pack(">H", radius_raw))[0]
    if radius == oi.RADIUS_SPIN_CW:
        return -v, v
    if radius == oi.RADIUS_SPIN_CCW:
        return v, -v
    radius = min(max(radius, -oi.RADIUS_MAX_MM), oi.RADIUS_MAX_MM)
    half = 500.0 * wheelbase_m  # L / 2 in mm
    # v_r = v (R + L/2) / R, v_l = v (R - L/2) / R
    return round(v * (radius + half) / radius), round(v * (radius - half) / radius)


def _quantize(speed_mps: float) -> float:
    return SPEED_STEP_MPS * round(speed_mps / SPEED_STEP_MPS)


def _wrap16(count: int) -> int:
    return ((count + 0x8000) & 0xFFFF) - 0x8000


def _close_fd(fd: int) -> None:
    if fd < 0:
        return
    try:
        os.close(fd)
    except OSError:
        pass


def _unlink_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


# ------------------------------------------------------------------------------ command line

PROG = "tcr emulate create2"


def _pose(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,TH (metres, metres, radians), got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,TH, got {text!r}")
    return values[0], values[1], values[2]


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def build_parser() -> Parser:
    p = Parser(prog=PROG, description="An iRobot Create 2 (Open Interface) on a pty, over a simulated body.")
    p.add_argument("--pose", type=_pose, default=(0.0, 0.0, 0.0), metavar="X,Y,TH",
                   help="initial true pose: metres east, metres north, radians CCW from east (default 0,0,0)")
    p.add_argument("--link", metavar="PATH", help="keep a symlink here to the current pty (like /dev/serial/by-id)")
    p.add_argument("--seconds", type=_positive, metavar="S", help="stop after S seconds (default: until SIGTERM/SIGINT)")
    p.add_argument("--json-out", metavar="FILE", help="write the final true pose here as JSON")
    p.add_argument("--period", type=_positive, default=0.015, metavar="S", help="stream period (default 0.015 s)")
    p.add_argument("--quantize", action="store_true", help="quantise wheel speeds to the 28.5 mm/s controller steps")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    emu = Create2Emulator(SimRobot(args.pose), link=args.link, stream_period_s=args.period, quantize=args.quantize)
    try:
        path = emu.start()
    except (DriverError, OSError) as err:
        emu.stop()
        return error(PROG, str(err))
    done = threading.Event()
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, lambda *_: done.set())
    try:
        print(f"create2: {path}", flush=True)
        end = None if args.seconds is None else time.monotonic() + args.seconds
        while not done.is_set():
            left = 0.5 if end is None else min(0.5, end - time.monotonic())
            if left <= 0.0:
                break
            done.wait(left)
    finally:
        emu.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.json_out:
        try:
            write_json(args.json_out, emu.snapshot())
        except OSError as err:
            return error(PROG, f"--json-out {args.json_out}: {err}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
