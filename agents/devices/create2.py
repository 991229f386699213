"""iRobot Create 2 base driver: (v, w) commands out, wheel odometry and faults in.

Layers (STYLE.md 4): transport (a pyserial URL, :mod:`agents.devices.transport`) -> OI framing and
the stream parser (:mod:`agents.devices.create2_oi`, pure) -> this module, which owns the port and
two threads:

- the reader feeds the stream parser, keeps the newest sensors, unwraps the encoder counts into
  cumulative wheel travel stamped with the (estimated) monotonic time of each frame, and reopens
  the port every ``reconnect_s`` while it is lost;
- the deadman writes zero wheels once when no :meth:`Create2Driver.drive` came within
  ``deadman_s`` (the OI itself keeps the last command forever).

Safety rules kept here:
- Every frame is written whole (``write_whole`` finishes it or raises). After a write that failed,
  possibly half-way, the link is marked bad and the OI is re-synchronised before the next command:
  zeros complete whatever frame the OI was left waiting on (the extra zeros are opcode 0, which
  the OI ignores), then Start, Safe/Full, zero wheels and the stream request.
- The OI falling to Passive (or Off) after we set Safe/Full (wheel drop, cliff, charger) latches
  the ``passive`` fault: the driver stops commanding (the OI ignores Drive in Passive anyway) until
  :meth:`Create2Driver.rearm` is called.
- After a lost port comes back, the driver re-initialises with zero wheels and never resumes
  motion on its own: only a new ``drive()`` moves the robot. Encoder unwrapping restarts from the
  first frame after the reconnect, so the cumulative travel does not jump (travel during the
  outage is not counted). A stream silent for ``resync_silent_s`` (the OI browned out and
  rebooted into Off) is handled the same way, on the same port.
- ``close()`` zeroes the wheels, pauses the stream and sends Start, leaving the robot in Passive
  (Safe/Full never sleep and can deep-discharge the battery).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import serial

from agents.devices import create2_oi as oi
from agents.devices.transport import DriverError, open_port, read_some, write_whole
from fleet.diffdrive import DiffDrive
from fleet.errors import ConfigError

#: frames the OI may still send from before our Safe/Full took effect (then Passive is a fault)
_MODE_GRACE_FRAMES = 4
#: wheel speeds are differenced over at least this many stream periods (0.03 m/s per count and
#: period at 15 ms; ~0.007 m/s over 4)
_SPEED_WINDOW_PERIODS = 4
#: "stream_silent": no frame for more than this many stream periods
_SILENT_PERIODS = 5

PortFactory = Callable[[str, int], Any]


def _default_port(url: str, baudrate: int) -> serial.SerialBase:
    return open_port(url, baudrate)


class Create2Driver:
    """The Create 2 behind one port URL (a device path, a pty, ``loop://`` ...).

    Frames: wheel travel is signed metres along each wheel (forward positive); stamps are seconds
    of ``clock`` (monotonic). Thread-safe: drive() may be called from any one thread while the
    driver's own threads run.
    """

    def __init__(
        self,
        url: str,
        diff: DiffDrive,
        deadman_s: float = 0.2,
        mode: str = "safe",
        clock: Callable[[], float] = time.monotonic,
        baudrate: int = 115200,
        *,
        stream_ids: Sequence[int] = oi.DRIVER_PACKETS,
        stream_period_s: float = 0.015,
        reconnect_s: float = 0.2,
        resync_silent_s: float = 1.0,
        counts_per_rev: float = 508.8,
        wheel_diameter_m: float = 0.072,
        port_factory: PortFactory = _default_port,
    ) -> None:
        if not (isinstance(deadman_s, (int, float)) and math.isfinite(deadman_s) and deadman_s > 0.0):
            raise ConfigError(f"create2.deadman_s: expected a finite number > 0, got {deadman_s!r}")
        if mode not in ("safe", "full"):
            raise ConfigError(f"create2.mode: expected 'safe' or 'full', got {mode!r}")
        for name, value in (
            ("stream_period_s", stream_period_s), ("reconnect_s", reconnect_s), ("resync_silent_s", resync_silent_s)
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"create2.{name}: expected a finite number > 0, got {value!r}")
        ids = tuple(stream_ids)
        oi.check_stream_ids(ids)
        for needed in (35, 43, 44):
            if needed not in ids:
                raise ConfigError(f"create2.stream_ids: packet {needed} is needed (mode and encoders)")
        self.url = url
        self.diff = diff
        self.deadman_s = float(deadman_s)
        self.mode = mode
        self.clock = clock
        self.baudrate = baudrate
        self.stream_ids = ids
        self.stream_period_s = float(stream_period_s)
        self.reconnect_s = float(reconnect_s)
        self.resync_silent_s = float(resync_silent_s)
        self._port_factory = port_factory
        self._enc_l = oi.EncoderTracker(counts_per_rev, wheel_diameter_m)
        self._enc_r = oi.EncoderTracker(counts_per_rev, wheel_diameter_m)
        self.parser = oi.StreamParser()

        self._io = threading.RLock()  # every write, and swapping the port
        self._state = threading.Lock()  # what the reader decodes, the deadman's bookkeeping
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._port: Any = None
        self._opened = False
        self._closing = False
        self._need_reopen = False
        self._link_bad = False

        self._sensors: oi.SensorFrame | None = None
        self._odo: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=32)
        self._odo_last: tuple[float, float, float] | None = None  # survives a reconnect
        self._last_frame_t = 0.0  # arrival of the newest frame (or open/reconnect): for stream_silent
        self._last_stamp = -math.inf  # the newest frame's stamp: stamps never go backwards
        self._frames_since_init = 0
        self._armed = False  # a frame showed Safe/Full since the last init
        self._passive = False  # latched until rearm()
        self.passive_cause: str | None = None
        self._last_silent_resync = -math.inf
        self._last_drive: float | None = None
        self._deadman_due = False
        self._commanded = (0.0, 0.0)

        #: counters for status / tests
        self.deadman_stops = 0
        self.deadman_latency_s: float | None = None  # last drive() -> zero written, last lapse
        self.reconnects = 0
        self.write_errors = 0
        self.read_errors = 0
        self.resyncs = 0  # after a failed write
        self.silent_resyncs = 0  # after the stream fell silent
        self.last_error: str | None = None

    # ------------------------------------------------------------------ life cycle

    def open(self, *, threads: bool = True) -> None:
        """Open the port, put the OI in Safe (or Full) with zero wheels, request the stream, and
        start the reader and deadman threads (``threads=False``: tests drive the parts by hand)."""
        if self._opened:
            raise DriverError(f"{self.url}: already open")
        port = self._port_factory(self.url, self.baudrate)
        try:
            write_whole(port, self._init_bytes())
        except DriverError:
            _close_quietly(port)
            raise
        with self._io:
            self._port = port
            self._opened = True
            self._closing = False
        now = self.clock()
        with self._state:
            self._last_frame_t = now
            self._frames_since_init = 0
            self._armed = False
        if threads:
            self._stop.clear()
            self._threads = [
                threading.Thread(target=self._read_loop, name="create2-reader", daemon=True),
                threading.Thread(target=self._deadman_loop, name="create2-deadman", daemon=True),
            ]
            for t in self._threads:
                t.start()

    def close(self) -> None:
        """Zero wheels, pause the stream, Start (-> Passive), close the port, join the threads."""
        if not self._opened:
            return
        with self._io:
            self._closing = True
            if self._port is not None and not self._need_reopen:
                self._write(oi.drive_direct(0, 0) + oi.pause_stream() + oi.start())
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        with self._io:
            if self._port is not None:
                _close_quietly(self._port)
                self._port = None
            self._opened = False

    def __enter__(self) -> Create2Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ commands

    def drive(self, v_mps: float, omega_radps: float) -> bool:
        """Command the body velocity: DiffDrive.to_wheels (curvature kept under saturation), then
        one whole Drive Direct frame. Returns whether it was written (False: closed, port lost,
        write failed, or the OI fell to Passive)."""
        left, right = self.diff.to_wheels(v_mps, omega_radps)
        with self._state:
            self._last_drive = self.clock()
            self._deadman_due = True
            passive = self._passive
        if passive or self._closing or not self._opened:
            return False
        return self._send(oi.drive_direct(1000.0 * right, 1000.0 * left), wheels=(left, right))

    def rearm(self) -> bool:
        """Clear a latched ``passive`` fault and put the OI back in Safe/Full with zero wheels
        (an explicit decision by the caller, never taken by the driver)."""
        with self._state:
            self._passive = False
            self.passive_cause = None
            self._armed = False
            self._frames_since_init = 0
        return self._send(oi.start() + self._mode_bytes() + oi.drive_direct(0, 0))

    # ------------------------------------------------------------------ read side

    def odometry(self) -> tuple[float, float, float] | None:
        """(stamp_s, left_m, right_m): cumulative wheel travel and the clock time of the frame it
        came from; None before the first frame."""
        with self._state:
            return self._odo_last

    def wheel_speeds(self) -> tuple[float, float] | None:
        """(left_mps, right_mps) from encoder deltas over >= 4 stream periods; None before two
        frames (since the last reconnect)."""
        with self._state:
            hist = list(self._odo)
        if len(hist) < 2:
            return None
        t1, l1, r1 = hist[-1]
        t0, l0, r0 = hist[0]
        for t, lm, rm in reversed(hist[:-1]):
            t0, l0, r0 = t, lm, rm
            if t1 - t >= _SPEED_WINDOW_PERIODS * self.stream_period_s:
                break
        dt = t1 - t0
        if dt <= 0.0:
            return None
        return (l1 - l0) / dt, (r1 - r0) / dt

    @property
    def sensors(self) -> oi.SensorFrame | None:
        """The newest decoded frame."""
        with self._state:
            return self._sensors

    @property
    def commanded(self) -> tuple[float, float]:
        """(left_mps, right_mps) of the last wheel command written."""
        return self._commanded

    @property
    def faults(self) -> set[str]:
        """Faults now: passive (latched), wheel_drop, bump, cliff, stream_silent, port_lost,
        link_bad (a write failed; re-synced before the next command)."""
        out: set[str] = set()
        now = self.clock()
        with self._state:
            if self._passive:
                out.add("passive")
            f = self._sensors
            if f is not None:
                if f.wheel_drop:
                    out.add("wheel_drop")
                if f.bump:
                    out.add("bump")
                if f.cliff:
                    out.add("cliff")
            if self._opened and now - self._last_frame_t > _SILENT_PERIODS * self.stream_period_s:
                out.add("stream_silent")
        if self._opened and (self._port is None or self._need_reopen):
            out.add("port_lost")
        if self._link_bad:
            out.add("link_bad")
        return out

    def stats(self) -> dict[str, int | float | str | None]:
        return {
            "frames_ok": self.parser.frames_ok,
            "frames_bad": self.parser.frames_bad,
            "bytes_skipped": self.parser.bytes_skipped,
            "deadman_stops": self.deadman_stops,
            "deadman_latency_s": self.deadman_latency_s,
            "reconnects": self.reconnects,
            "write_errors": self.write_errors,
            "read_errors": self.read_errors,
            "resyncs": self.resyncs,
            "silent_resyncs": self.silent_resyncs,
            "passive_cause": self.passive_cause,
            "last_error": self.last_error,
        }

    # ------------------------------------------------------------------ the parts the threads run

    def poll(self) -> int:
        """Read what the port has, decode it, and (when the port is lost) try to reopen it once.
        The reader thread's body; returns the number of frames decoded."""
        with self._io:
            port = self._port if not self._need_reopen else None
        if port is None:
            self._drop_port()
            self._reopen()
            return 0
        try:
            data = read_some(port)
        except DriverError as err:
            self.read_errors += 1
            self.last_error = str(err)
            self._drop_port()
            return 0
        if not data:
            return 0
        frames = self.parser.feed(data)
        if frames:
            self._ingest(frames, self.clock())
        return len(frames)

    def check_deadman(self) -> float:
        """Write zero wheels once if the last drive() is older than deadman_s. The deadman
        thread's body; returns how long it may wait before checking again (<= deadman_s / 4)."""
        quarter = 0.25 * self.deadman_s
        now = self.clock()
        with self._state:
            last, due, passive = self._last_drive, self._deadman_due, self._passive
            if not due or last is None:
                return quarter
            left = last + self.deadman_s - now
            if left > 0.0:
                return min(quarter, left)
            self._deadman_due = False  # once per lapse
        if not passive and self._send(oi.drive_direct(0, 0), wheels=(0.0, 0.0)):
            self.deadman_stops += 1
            self.deadman_latency_s = self.clock() - last
        return quarter

    def check_silence(self) -> bool:
        """Re-initialise the OI (zero wheels, Safe/Full, the stream request) when no frame came
        for resync_silent_s, at most once per resync_silent_s: a Create 2 that browned out
        reboots into Off and stops streaming. Its counters restarted, so the encoder unwrapping
        restarts too (no jump). Runs on the deadman thread; returns whether it re-initialised."""
        now = self.clock()
        with self._state:
            if now - self._last_frame_t <= self.resync_silent_s or now - self._last_silent_resync < self.resync_silent_s:
                return False
            self._last_silent_resync = now
        with self._io:
            if self._closing or self._port is None or self._need_reopen:
                return False
            with self._state:  # before the new stream's first frame can arrive
                self._enc_l.rebase()
                self._enc_r.rebase()
                self._odo.clear()
            if not self._resync():
                return False
            self.silent_resyncs += 1
        return True

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            with self._io:
                lost = self._port is None or self._need_reopen
            if lost:
                self._drop_port()
                if not self._reopen():
                    self._stop.wait(self.reconnect_s)
                continue
            self.poll()

    def _deadman_loop(self) -> None:
        while True:
            wait = self.check_deadman()
            self.check_silence()
            if self._stop.wait(wait):
                break

    # ------------------------------------------------------------------ internals

    def _mode_bytes(self) -> bytes:
        return oi.full() if self.mode == "full" else oi.safe()

    def _init_bytes(self) -> bytes:
        """Complete any frame the OI was left waiting on, then Start, Safe/Full (unless a Passive
        fault is latched: then the robot stays in Passive), zero wheels, the stream request."""
        pad = bytes(oi.max_command_data_bytes(self.stream_ids))
        mode = b"" if self._passive else self._mode_bytes()
        return pad + oi.start() + mode + oi.drive_direct(0, 0) + oi.stream(self.stream_ids) + oi.resume_stream()

    def _write(self, frame: bytes) -> bool:
        """Under self._io: write (re-syncing first if the link is bad). False on failure."""
        port = self._port
        if port is None or self._need_reopen:
            return False
        if self._link_bad:
            if not self._resync():
                return False
            self.resyncs += 1
        try:
            write_whole(port, frame)
        except DriverError as err:
            self.write_errors += 1
            self.last_error = str(err)
            self._link_bad = True
            return False
        return True

    def _resync(self) -> bool:
        """Under self._io: the init sequence on the open port. A failure gives the port up."""
        try:
            write_whole(self._port, self._init_bytes())
        except DriverError as err:
            self.write_errors += 1
            self.last_error = str(err)
            self._need_reopen = True  # the reader closes and reopens the port
            return False
        self._link_bad = False
        self._commanded = (0.0, 0.0)
        with self._state:
            self._frames_since_init = 0
            self._armed = False
        return True

    def _send(self, frame: bytes, wheels: tuple[float, float] | None = None) -> bool:
        """Write one frame (re-syncing first if needed); on success remember the wheel command."""
        with self._io:
            if self._closing or not self._write(frame):
                return False
            if wheels is not None:
                self._commanded = wheels
            return True

    def _drop_port(self) -> None:
        with self._io:
            port, self._port = self._port, None
            self._need_reopen = False
            self._link_bad = False
        if port is not None:
            _close_quietly(port)
        with self._state:
            self._odo.clear()  # speeds never span an outage
            self._armed = False
        self._enc_l.rebase()
        self._enc_r.rebase()
        self.parser.clear()

    def _reopen(self) -> bool:
        """One attempt to reopen the lost port and re-initialise the OI (zero wheels)."""
        with self._io:
            if self._closing or self._port is not None:
                return False
            try:
                port = self._port_factory(self.url, self.baudrate)
            except DriverError as err:
                self.last_error = str(err)
                return False
            try:
                write_whole(port, self._init_bytes())
            except DriverError as err:
                self.last_error = str(err)
                _close_quietly(port)
                return False
            self._port = port
            self._commanded = (0.0, 0.0)
            self.reconnects += 1
        with self._state:
            self._frames_since_init = 0
            self._armed = False
            self._last_frame_t = self.clock()
        return True

    def _ingest(self, frames: list[oi.SensorFrame], t_read: float) -> None:
        """Newest sensors, encoder travel stamped per frame, mode faults. Frames that arrived in
        one read are stamped one stream period apart, ending at the time of the read."""
        m = len(frames)
        with self._state:
            self._last_frame_t = t_read
            for i, f in enumerate(frames):
                t = max(t_read - (m - 1 - i) * self.stream_period_s, self._last_stamp)
                self._last_stamp = t
                self._sensors = f
                self._frames_since_init += 1
                if f.left_encoder_counts is not None and f.right_encoder_counts is not None:
                    self._enc_l.update(f.left_encoder_counts)
                    self._enc_r.update(f.right_encoder_counts)
                    self._odo_last = (t, self._enc_l.metres, self._enc_r.metres)
                    self._odo.append(self._odo_last)
                mode = f.oi_mode
                if mode is None:
                    continue
                if mode in (oi.MODE_SAFE, oi.MODE_FULL):
                    self._armed = True
                elif (self._armed or self._frames_since_init > _MODE_GRACE_FRAMES) and not self._passive:
                    self._passive = True
                    self.passive_cause = _passive_cause(f)


def _passive_cause(f: oi.SensorFrame) -> str:
    if f.wheel_drop:
        return "wheel drop"
    if f.cliff:
        return "cliff"
    if f.charger or (f.charging_state or 0) in (1, 2, 3, 4):
        return "charger"
    return f"OI mode {oi.MODE_NAMES.get(f.oi_mode or 0, f.oi_mode)}"


def _close_quietly(port: Any) -> None:
    try:
        port.close()
    except (serial.SerialException, OSError):
        pass
