"""The RTK GNSS driver: a serial NMEA stream -> gated fixes in the fleet's east-north plane.

Layers (STYLE.md 4): :func:`agents.devices.transport.open_port` (any pyserial URL: a device, a
pty, ``socket://``) -> :class:`agents.devices.nmea.LineFramer` -> :func:`parse_sentence` ->
typed sentences, which feed the pure :class:`fleet.gnss_gate.FixGate` and are converted to the
local frame with :class:`fleet.geodesy.LocalFrame`.

A reader thread does the I/O; each accepted sentence is stamped with the driver's monotonic
``clock()`` at the moment its bytes were read (its arrival), so every age the gate reports is on
this machine's clock. The control loop asks, on its own schedule:

- ``gate(now_s)``: may the robot trust its fix now? (``GateState.ok`` / ``reason``)
- ``latest()``: the newest position (:class:`GnssSample`), with heading and speed when known.

Port loss (a read or open error: the USB receiver unplugged, the pty's master closed) sets the
``port_lost`` fault at once, fails the gate with reason ``"port_lost"``, and the thread reopens
the same URL every ``retry_s`` (0.2 s). A path that is a symlink (a udev name) may be repointed
meanwhile; the driver follows it. The newest fix is kept, but ages out of the gate as usual.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Literal

import msgspec
import serial

from agents.devices.nmea import (
    LineFramer,
    NmeaAccuracy,
    NmeaFix,
    NmeaHeading,
    NmeaStats,
    NmeaVelocity,
    parse_sentence,
)
from agents.devices.transport import DriverError, open_port, read_some
from fleet.gnss_gate import FixGate, GateState, GnssConfig, GnssQuality, quality_name
from fleet.geodesy import wrap_pi

__all__ = ["GnssDriver", "GnssSample", "GnssCounters"]


class GnssSample(msgspec.Struct, frozen=True, kw_only=True):
    """The newest GGA position, with what arrived with it.

    Frame: the fleet's local east-north-up plane at the configured origin (metres). Headings are
    rad counter-clockwise from the frame's east axis (converted from the receiver's true heading,
    clockwise from north, meridian convergence included). ``std_m``: horizontal 1-sigma error
    from GST (sqrt(std_lat^2 + std_lon^2)) when one arrived within ``max_accuracy_age_s`` of the
    fix, else None. ``heading_rad``: dual antenna -> the HDT/THS heading that arrived within
    ``max_fix_age_s`` of the fix; motion -> the course over ground while ``speed_mps`` is at least
    ``min_speed_for_course_mps``; else None. ``arrival_s``: the driver's clock when the GGA was
    read; ``seq``: fixes with a position so far (1, 2, ...).

    A GGA without a position (quality 0) leaves the sample as it was and fails the gate. A sample
    says what the receiver reported; whether to act on it is :meth:`GnssDriver.gate`.
    """

    east_m: float
    north_m: float
    up_m: float
    std_m: float | None
    heading_rad: float | None
    heading_std_rad: float | None
    heading_source: Literal["dual_antenna", "course"] | None
    speed_mps: float | None
    course_rad: float | None
    quality: GnssQuality
    hdop: float | None
    num_sats: int | None
    correction_age_s: float | None
    lat_deg: float
    lon_deg: float
    h_m: float
    arrival_s: float
    seq: int


class GnssCounters(msgspec.Struct, frozen=True, kw_only=True):
    """What the driver has seen: accepted sentences by type, rejections by reason
    (agents.devices.nmea.REJECT_REASONS), framing losses, port losses and reopens."""

    sentences_ok: int
    ok_by_type: dict[str, int]
    rejected: dict[str, int]
    last_rejection: str
    bytes_in: int
    bytes_dropped: int
    lines_dropped: int
    port_losses: int
    reopens: int


class GnssDriver:
    """An NMEA receiver on a pyserial URL, read on its own thread (see the module docstring)."""

    def __init__(
        self,
        url: str,
        cfg: GnssConfig,
        clock: Callable[[], float] = time.monotonic,
        baudrate: int = 115200,
        read_timeout_s: float = 0.05,
        retry_s: float = 0.2,
    ) -> None:
        self.url = url
        self.cfg = cfg
        self.clock = clock
        self.baudrate = baudrate
        self.read_timeout_s = read_timeout_s
        self.retry_s = retry_s
        self.frame = cfg.frame()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._gate = FixGate(cfg)
        self._framer = LineFramer()
        self._stats = NmeaStats()
        self._fix: tuple[NmeaFix, tuple[float, float, float], float, int] | None = None
        self._heading: tuple[float, float] | None = None  # (true_deg, arrival_s)
        self._velocity: tuple[NmeaVelocity, float] | None = None
        self._accuracy: tuple[float, float] | None = None  # (h_std_m, arrival_s)
        self._seq = 0
        self._port_lost = False
        self._port_losses = 0
        self._reopens = 0
        self.last_error = ""

    # --- lifecycle ---------------------------------------------------------------------------

    def open(self) -> GnssDriver:
        """Open the port (DriverError, one line, if it cannot be) and start the reader thread."""
        if self._thread is not None:
            return self
        self._port = open_port(self.url, self.baudrate, timeout_s=self.read_timeout_s)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"gnss {self.url}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader thread and close the port. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        port, self._port = self._port, None
        if port is not None:
            _close_quietly(port)

    def __enter__(self) -> GnssDriver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what the control loop asks ------------------------------------------------------------

    @property
    def faults(self) -> tuple[str, ...]:
        """Active fault codes: ``("port_lost",)`` while the port is gone, else ``()``."""
        with self._lock:
            return ("port_lost",) if self._port_lost else ()

    def gate(self, now_s: float | None = None) -> GateState:
        """The fix gate at ``now_s`` (default: ``clock()``); fails with ``"port_lost"`` while the
        port is gone, whatever the last fix was."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            state = self._gate.state(now)
            lost = self._port_lost
        if lost:
            return msgspec.structs.replace(state, ok=False, reason="port_lost")
        return state

    def latest(self) -> GnssSample | None:
        """The newest fix with a position, or None before the first one."""
        with self._lock:
            fix_entry, heading, velocity, accuracy = self._fix, self._heading, self._velocity, self._accuracy
        if fix_entry is None:
            return None
        fix, (e, n, u), arrival, seq = fix_entry
        cfg = self.cfg
        assert fix.lat_deg is not None and fix.lon_deg is not None and fix.h_m is not None

        std_m = None
        if accuracy is not None and abs(accuracy[1] - arrival) <= cfg.max_accuracy_age_s:
            std_m = accuracy[0]
        speed = course = None
        if velocity is not None and abs(velocity[1] - arrival) <= cfg.max_fix_age_s:
            speed = velocity[0].speed_mps
            if velocity[0].course_true_deg is not None:
                course = self.frame.heading_to_frame(velocity[0].course_true_deg, fix.lat_deg, fix.lon_deg)
        heading_rad = heading_std = None
        source: Literal["dual_antenna", "course"] | None = None
        if cfg.heading == "dual_antenna":
            if heading is not None and abs(heading[1] - arrival) <= cfg.max_fix_age_s:
                heading_rad = self.frame.heading_to_frame(heading[0], fix.lat_deg, fix.lon_deg)
                heading_std, source = cfg.heading_std_rad, "dual_antenna"
        elif course is not None and speed is not None and speed >= cfg.min_speed_for_course_mps:
            heading_rad, heading_std, source = course, cfg.course_std_rad, "course"
        return GnssSample(
            east_m=e,
            north_m=n,
            up_m=u,
            std_m=std_m,
            heading_rad=None if heading_rad is None else wrap_pi(heading_rad),
            heading_std_rad=heading_std,
            heading_source=source,
            speed_mps=speed,
            course_rad=course,
            quality=quality_name(fix.quality),
            hdop=fix.hdop,
            num_sats=fix.num_sats,
            correction_age_s=fix.correction_age_s,
            lat_deg=fix.lat_deg,
            lon_deg=fix.lon_deg,
            h_m=fix.h_m,
            arrival_s=arrival,
            seq=seq,
        )

    @property
    def counters(self) -> GnssCounters:
        with self._lock:
            st, fr = self._stats, self._framer
            last = st.last_rejection
            return GnssCounters(
                sentences_ok=st.sentences_ok,
                ok_by_type=dict(st.ok),
                rejected=dict(st.rejected),
                last_rejection="" if last is None else f"{last.reason}: {last.detail}",
                bytes_in=fr.bytes_in,
                bytes_dropped=fr.bytes_dropped,
                lines_dropped=fr.lines_dropped,
                port_losses=self._port_losses,
                reopens=self._reopens,
            )

    # --- the reader ----------------------------------------------------------------------------

    def ingest(self, data: bytes, arrival_s: float) -> None:
        """Frame, parse, gate and convert one chunk of bytes read at ``arrival_s``. The reader
        thread calls this; tests may too (no port needed)."""
        lines = self._framer.feed(data)  # only the reader thread touches the framer's buffer
        for line in lines:
            result = parse_sentence(line)
            enu = None
            if isinstance(result, NmeaFix) and result.lat_deg is not None and result.lon_deg is not None:
                assert result.h_m is not None  # the parser gives a height with every position
                enu = self.frame.to_enu(result.lat_deg, result.lon_deg, result.h_m)  # outside the lock
            with self._lock:
                self._stats.count(result)
                if isinstance(result, NmeaFix):
                    self._gate.on_fix(result, arrival_s)
                    if enu is not None:
                        self._seq += 1
                        self._fix = (result, enu, arrival_s, self._seq)
                elif isinstance(result, NmeaHeading):
                    self._gate.on_heading(arrival_s)
                    self._heading = (result.true_deg, arrival_s)
                elif isinstance(result, NmeaVelocity):
                    self._velocity = (result, arrival_s)
                elif isinstance(result, NmeaAccuracy):
                    self._gate.on_accuracy(result, arrival_s)
                    self._accuracy = (math.hypot(result.std_lat_m, result.std_lon_m), arrival_s)

    def _lost(self, err: DriverError) -> None:
        port, self._port = self._port, None
        if port is not None:
            _close_quietly(port)
        with self._lock:
            if not self._port_lost:
                self._port_losses += 1
            self._port_lost = True
            self.last_error = str(err)

    def _run(self) -> None:
        while not self._stop.is_set():
            port = self._port
            if port is None:
                try:
                    port = open_port(self.url, self.baudrate, timeout_s=self.read_timeout_s)
                except DriverError as err:
                    with self._lock:
                        self.last_error = str(err)
                    self._stop.wait(self.retry_s)
                    continue
                self._framer.reset()  # a line cut by the loss is not glued to the new stream
                self._port = port
                with self._lock:
                    self._port_lost = False
                    self._reopens += 1
            try:
                data = read_some(port)
            except DriverError as err:
                self._lost(err)
                continue
            if data:
                self.ingest(data, self.clock())


def _close_quietly(port: serial.SerialBase) -> None:
    try:
        port.close()
    except (serial.SerialException, OSError):
        pass
