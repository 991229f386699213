"""The transport layer of every driver: a pyserial URL opened with timeouts, whole-frame writes.

Any URL pyserial knows works: a device path (``/dev/ttyUSB0``, a pty), ``loop://``,
``socket://host:port``, ``spy://...``. Errors cross this boundary as :class:`DriverError`
(one line, naming the port), raised ``from`` pyserial's exception.
"""

from __future__ import annotations

import serial

from fleet.errors import TcrError


class DriverError(TcrError):
    """A device could not be opened, read or written, or sent bytes that cannot be used."""


def open_port(url: str, baudrate: int, timeout_s: float = 0.05, write_timeout_s: float = 0.1) -> serial.SerialBase:
    """Open a pyserial URL (8N1, no flow control) with a read and a write timeout."""
    try:
        return serial.serial_for_url(
            url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
            timeout=timeout_s, write_timeout=write_timeout_s,
        )
    except (serial.SerialException, ValueError, OSError) as err:
        raise DriverError(f"{url}: cannot open: {err}") from err


def write_whole(port: serial.SerialBase, frame: bytes) -> None:
    """Write one frame entirely or raise: a device left with half a frame waits for the rest
    (the Create 2 OI does), so a short write is finished here or reported, never left."""
    view = memoryview(frame)
    try:
        while view:
            n = port.write(view)
            if n is None:  # some pyserial backends return None for "all of it"
                break
            if n <= 0:
                raise DriverError(f"{port.name}: wrote 0 of {len(view)} remaining bytes of a {len(frame)}-byte frame")
            view = view[n:]
        port.flush()
    except (serial.SerialException, OSError) as err:
        raise DriverError(f"{port.name}: write failed: {err}") from err


def read_some(port: serial.SerialBase, max_bytes: int = 4096) -> bytes:
    """What the port has now (at least one byte, or nothing after the read timeout)."""
    try:
        waiting = port.in_waiting
        return bytes(port.read(max(1, min(max_bytes, waiting))))
    except (serial.SerialException, OSError, TypeError) as err:
        raise DriverError(f"{port.name}: read failed: {err}") from err
