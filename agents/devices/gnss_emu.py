"""An RTK GNSS receiver on a pty: real NMEA from a SimRobot's truth, with scriptable faults.

The emulator owns a pty pair (``os.openpty``, slave in raw mode). The driver under test opens the
slave's path (or a stable symlink ``link`` to it, as udev would give a USB receiver) like any
serial device, and reads the bytes a receiver would send: per epoch, at ``rate_hz``, a GGA, an
RMC, an HDT and a GST with correct checksums, in high-precision form (7 decimals of minutes, as
u-blox and Septentrio receivers do; a plain 4-decimal GGA would quantise positions to ~0.2 m).

Truth: the SimRobot's pose ``(x, y, theta)`` in the local east-north plane at ``origin``, plus
Gaussian noise (``noise_m`` per axis on position, ``heading_noise_rad`` on heading); GST reports
``noise_m`` as the 1-sigma errors, honestly. Quality is 4 (RTK fixed) by default, like the real
receiver this stands in for (see fleet/gnss_gate.py: quality 8 "simulator" is never a fix).

Faults, for tests (thread-safe methods; or a ``script`` of ``(t_s, method, *args)`` run on the
emulator's thread at ``t_s`` after start):

- per epoch, for the next ``count`` GGAs: :meth:`flip_byte`, :meth:`drop_star`,
  :meth:`truncate`, :meth:`empty_quality`;
- persistent: :meth:`set_quality`, :meth:`set_correction_age`, :meth:`set_talker`,
  :meth:`set_hdop`;
- :meth:`silence` (no bytes for S seconds), :meth:`garbage` (a burst of random bytes),
  :meth:`vanish` (the master closed, the link removed: a receiver unplugged) and
  :meth:`come_back` (a new pty, the link repointed to it).

Writes never block: the master is non-blocking and bytes that do not fit (nobody reading) are
dropped and counted, as a UART would send them into the void.

``main(argv)`` is ``tcr emulate gnss``.
"""

from __future__ import annotations

import math
import os
import random
import signal
import sys
import threading
import time
import tty
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from agents.console import Parser, error
from agents.devices.nmea import KNOT_MPS, sentence
from agents.devices.simrobot import SimRobot
from fleet.errors import ConfigError
from fleet.geodesy import LocalFrame

__all__ = ["GnssEmulator", "SCRIPTABLE", "main", "build_parser"]

_POS_MODE = {4: "R", 5: "F", 2: "D", 1: "A", 6: "E"}  # RMC mode indicator by GGA quality

SCRIPTABLE = frozenset({
    "flip_byte", "drop_star", "truncate", "empty_quality", "set_quality", "set_correction_age",
    "set_hdop", "set_talker", "silence", "garbage", "vanish", "come_back",
})
"""The methods a ``script`` may name."""


def _dmm(deg: float, deg_digits: int) -> tuple[str, bool]:
    """|deg| as (d)ddmm.mmmmmmm and whether it is negative."""
    a = abs(deg)
    d = int(a)
    minutes = (a - d) * 60.0
    if round(minutes, 7) >= 60.0:  # 59.99999999 would print as 60.0000000
        d, minutes = d + 1, 0.0
    return f"{d:0{deg_digits}d}{minutes:010.7f}", deg < 0


class GnssEmulator:
    """See the module docstring. ``start()`` / ``stop()`` (or a ``with`` block); ``device`` is the
    path to open: ``link`` when given, else the slave's ``/dev/pts/N``."""

    def __init__(
        self,
        robot: SimRobot,
        origin: LocalFrame,
        rate_hz: float = 10.0,
        noise_m: float = 0.02,
        heading_noise_rad: float = 0.005,
        talker: str = "GN",
        quality: int = 4,
        correction_age_s: float | None = 1.0,
        link: str | os.PathLike[str] | None = None,
        seed: int | None = None,
        geoid_sep_m: float = 47.0,
        hdop: float = 0.7,
        num_sats: int = 16,
        script: list[tuple[Any, ...]] | None = None,
        utc: Callable[[], datetime] | None = None,
    ) -> None:
        if not (0.1 <= rate_hz <= 100.0):
            raise ConfigError(f"rate_hz: expected 0.1..100, got {rate_hz!r}")
        if not (math.isfinite(noise_m) and noise_m >= 0.0):
            raise ConfigError(f"noise_m: expected a finite number >= 0, got {noise_m!r}")
        _check_talker(talker)
        self.robot = robot
        self.origin = origin
        self.period_s = 1.0 / rate_hz
        self.noise_m = noise_m
        self.heading_noise_rad = heading_noise_rad
        self.geoid_sep_m = geoid_sep_m
        self.link = None if link is None else Path(link)
        self._rng = random.Random(seed)
        self._utc = utc or (lambda: datetime.now(timezone.utc))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        for item in script or []:
            if len(item) < 2 or item[1] not in SCRIPTABLE or not isinstance(item[0], (int, float)):
                raise ConfigError(f"script: expected (t_s, one of {', '.join(sorted(SCRIPTABLE))}, *args), got {item!r}")
        self._script = sorted(script or [], key=lambda item: float(item[0]))
        # state the fault methods change (under the lock)
        self._talker = talker
        self._quality = quality
        self._age = correction_age_s
        self._hdop = hdop
        self._sats = num_sats
        self._pending: dict[str, int] = {}
        self._silent_until = -math.inf
        self._garbage: list[bytes] = []
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        # what happened, for tests and the summary
        self.epochs = 0
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.last_epoch_s = -math.inf  # monotonic time of the last GGA written
        self._open_pty()

    # --- the pty -------------------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            try:
                tmp.unlink(missing_ok=True)
                os.symlink(name, tmp)
                os.replace(tmp, self.link)  # atomic repoint: a reader never sees no link mid-swap
            except OSError:
                os.close(master)
                os.close(slave)
                raise
        self._master, self._slave, self._slave_name = master, slave, name

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        if self.link is not None:
            try:
                if self.link.is_symlink() and os.readlink(self.link) == self._slave_name:
                    self.link.unlink()
            except OSError:
                pass

    @property
    def device(self) -> str:
        return str(self.link) if self.link is not None else self._slave_name

    @property
    def slave_name(self) -> str:
        """The current pty slave (changes after :meth:`come_back`)."""
        return self._slave_name

    # --- lifecycle -----------------------------------------------------------------------------

    def start(self) -> GnssEmulator:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="gnss-emu", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty, remove the link. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            self._close_pty()

    def __enter__(self) -> GnssEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- faults --------------------------------------------------------------------------------

    def _arm(self, kind: str, count: int) -> None:
        with self._lock:
            self._pending[kind] = self._pending.get(kind, 0) + max(1, int(count))

    def flip_byte(self, count: int = 1) -> None:
        """The next ``count`` GGAs each get one byte between ``$`` and ``*`` changed."""
        self._arm("flip", count)

    def drop_star(self, count: int = 1) -> None:
        """The next ``count`` GGAs lose their ``*`` (the checksum digits stay)."""
        self._arm("nostar", count)

    def truncate(self, count: int = 1) -> None:
        """The next ``count`` GGAs are cut short (somewhere in the middle), then CR LF."""
        self._arm("truncate", count)

    def empty_quality(self, count: int = 1) -> None:
        """The next ``count`` GGAs have an empty quality field (checksum correct)."""
        self._arm("noquality", count)

    def set_quality(self, quality: int) -> None:
        with self._lock:
            self._quality = int(quality)

    def set_correction_age(self, age_s: float | None) -> None:
        with self._lock:
            self._age = age_s

    def set_hdop(self, hdop: float) -> None:
        with self._lock:
            self._hdop = float(hdop)

    def set_talker(self, talker: str) -> None:
        _check_talker(talker)
        with self._lock:
            self._talker = talker

    def silence(self, seconds: float) -> None:
        """Write nothing for ``seconds`` from now (the receiver hangs; the port stays)."""
        with self._lock:
            self._silent_until = time.monotonic() + float(seconds)

    def garbage(self, nbytes: int = 64) -> None:
        """Before the next epoch, a burst of ``nbytes`` random bytes (``$`` and CR/LF included)."""
        with self._lock:
            self._garbage.append(self._rng.randbytes(int(nbytes)))

    def vanish(self) -> None:
        """Close the pty (the driver's reads fail) and remove the link: a receiver unplugged."""
        with self._lock:
            self._close_pty()

    def come_back(self) -> None:
        """A new pty, the link repointed to it: the receiver plugged in again."""
        with self._lock:
            if self._master is None:
                self._open_pty()

    # --- sentences -----------------------------------------------------------------------------

    def epoch_lines(self, now_utc: datetime | None = None) -> list[bytes]:
        """One epoch's sentences (with CR LF) from the robot's pose now, faults applied."""
        x, y, th = self.robot.pose()
        speed, course = self.robot.speed_over_ground()
        rng = self._rng
        e = x + rng.gauss(0.0, self.noise_m) if self.noise_m > 0 else x
        n = y + rng.gauss(0.0, self.noise_m) if self.noise_m > 0 else y
        lat, lon, h = self.origin.to_geodetic(e, n, 0.0)
        th_noisy = th + (rng.gauss(0.0, self.heading_noise_rad) if self.heading_noise_rad > 0 else 0.0)
        heading_deg = self.origin.frame_to_true_heading(th_noisy, lat, lon)
        course_deg = self.origin.frame_to_true_heading(course, lat, lon)
        t = now_utc or self._utc()
        hms = f"{t:%H%M%S}.{t.microsecond // 10000:02d}"
        with self._lock:
            talker, quality, age, hdop, sats = self._talker, self._quality, self._age, self._hdop, self._sats
            faults = [k for k, v in self._pending.items() if v > 0]
            for k in faults:
                self._pending[k] -= 1
        lat_s, south = _dmm(lat, 2)
        lon_s, west = _dmm(lon, 3)
        q = "" if "noquality" in faults else str(quality)
        age_s = "" if age is None else f"{age:.1f}"
        station = "" if age is None else "0000"
        alt = h - self.geoid_sep_m
        gga = sentence(
            f"{talker}GGA,{hms},{lat_s},{'S' if south else 'N'},{lon_s},{'W' if west else 'E'},"
            f"{q},{sats:02d},{hdop:.2f},{alt:.3f},M,{self.geoid_sep_m:.3f},M,{age_s},{station}"
        )
        gga = self._damage(gga, faults)
        valid = quality in _POS_MODE
        rmc = sentence(
            f"{talker}RMC,{hms},{'A' if valid else 'V'},{lat_s},{'S' if south else 'N'},{lon_s},"
            f"{'W' if west else 'E'},{speed / KNOT_MPS:.3f},{course_deg:.2f},{t:%d%m%y},,,"
            f"{_POS_MODE.get(quality, 'N')},V"
        )
        hdt = sentence(f"{talker}HDT,{heading_deg:.3f},T")
        sd = self.noise_m
        # GST: rms, error ellipse (major, minor, orientation), lat, lon, alt 1-sigma errors
        gst = sentence(f"{talker}GST,{hms},{sd:.3f},{sd:.3f},{sd:.3f},0.0,{sd:.3f},{sd:.3f},{2 * sd:.3f}")
        return [s + b"\r\n" for s in (gga, rmc, hdt, gst)]

    def _damage(self, line: bytes, faults: list[str]) -> bytes:
        rng = self._rng
        if "flip" in faults:
            star = line.index(b"*")
            i = rng.randrange(1, star)
            line = line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1 :]
        if "nostar" in faults:
            line = line.replace(b"*", b"", 1)
        if "truncate" in faults:
            line = line[: rng.randrange(8, len(line) - 6)]
        return line

    # --- the thread ----------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        with self._lock:
            fd = self._master
            if fd is None:
                return
            view = memoryview(data)
            while view:
                try:
                    n = os.write(fd, view)
                except BlockingIOError:
                    break
                except OSError:
                    break
                self.bytes_written += n
                view = view[n:]
            self.bytes_dropped += len(view)

    def _run(self) -> None:
        t0 = time.monotonic()
        deadline = t0
        script = list(self._script)
        while not self._stop.is_set():
            now = time.monotonic()
            while script and now - t0 >= float(script[0][0]):
                _, name, *args = script.pop(0)
                getattr(self, name)(*args)
            with self._lock:
                silent = now < self._silent_until or self._master is None
                bursts, self._garbage = self._garbage, []
            if not silent:
                for b in bursts:
                    self._write(b)
                lines = self.epoch_lines()
                self._write(b"".join(lines))
                self.epochs += 1
                self.last_epoch_s = now
            deadline += self.period_s
            if deadline < now:  # fell behind (a stalled machine): skip, do not burst
                deadline = now + self.period_s
            self._stop.wait(max(0.0, deadline - time.monotonic()))


def _check_talker(talker: str) -> None:
    if not (len(talker) == 2 and talker.isalpha() and talker.isupper()):
        raise ConfigError(f"talker: expected two capital letters (GN, GP, GB, QZ...), got {talker!r}")


# --- tcr emulate gnss ------------------------------------------------------------------------------

DEFAULT_ORIGIN = (48.1173, 11.516667, 592.3)
"""Where the NMEA check value's fix lies; any origin works if the robot's [gnss] names the same."""


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected {n} finite comma-separated numbers, got {text!r}")
    return vals


def build_parser() -> Parser:
    p = Parser(
        prog="tcr emulate gnss",
        description="An RTK GNSS receiver (NMEA GGA/RMC/HDT/GST, quality 4) on a pty, for a robot "
        "standing still at --pose. Prints 'gnss: <device>' when ready; runs until SIGTERM/SIGINT "
        "or --seconds.",
    )
    p.add_argument("--pose", default="0,0,0", help="X,Y,TH: east m, north m, heading rad CCW from east")
    o = ",".join(repr(v) for v in DEFAULT_ORIGIN)  # not :g, which keeps 6 digits (a 2.5 m shift)
    p.add_argument("--origin", default=o, help=f"LAT,LON,H: the local frame's WGS-84 origin (default {o})")
    p.add_argument("--rate", type=float, default=10.0, help="epochs per second (default 10)")
    p.add_argument("--noise", type=float, default=0.02, help="1-sigma position noise per axis, m (default 0.02)")
    p.add_argument("--talker", default="GN", help="talker id (default GN)")
    p.add_argument("--link", default=None, help="a stable symlink to the pty slave")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    p.add_argument("--seed", type=int, default=None, help="noise seed")
    return p


def main(argv: list[str] | None = None) -> int:
    prog = "tcr emulate gnss"
    args = build_parser().parse_args(argv)
    try:
        x, y, th = _floats(args.pose, 3, "--pose")
        lat, lon, h = _floats(args.origin, 3, "--origin")
        try:
            origin = LocalFrame(lat, lon, h)
        except ConfigError as err:
            raise ConfigError(f"--origin: {err}") from err
        if not (math.isfinite(args.rate) and 0.1 <= args.rate <= 100.0):
            raise ConfigError(f"--rate: expected 0.1..100 Hz, got {args.rate!r}")
        if not (math.isfinite(args.noise) and 0.0 <= args.noise <= 100.0):
            raise ConfigError(f"--noise: expected 0..100 m, got {args.noise!r}")
        try:
            _check_talker(args.talker)
        except ConfigError as err:
            raise ConfigError(f"--{err}") from err
        if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
            raise ConfigError(f"--seconds: expected > 0, got {args.seconds!r}")
        emu = GnssEmulator(
            SimRobot((x, y, th)), origin, rate_hz=args.rate, noise_m=args.noise,
            talker=args.talker, link=args.link, seed=args.seed,
        )
    except ConfigError as err:
        return error(prog, str(err))
    except OSError as err:
        where = f" link {args.link}" if args.link else ""
        return error(prog, f"cannot create the pty{where}: {err.strerror or err}")
    done = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        done.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        emu.start()
        print(f"gnss: {emu.device}", flush=True)
        done.wait(args.seconds)
    finally:
        emu.stop()
        for s, handler in old.items():
            signal.signal(s, handler)
    print(f"gnss: {emu.epochs} epochs, {emu.bytes_written} bytes written, {emu.bytes_dropped} dropped", file=sys.stderr)
    return 0
