"""NMEA 0183 framing and a pure sentence parser (STYLE.md 4: framing -> parser -> typed message).

:class:`LineFramer` turns a serial byte stream into candidate sentences; :func:`parse_sentence`
turns one into a typed value (:class:`NmeaFix`, :class:`NmeaHeading`, :class:`NmeaVelocity`,
:class:`NmeaAccuracy`) or a :class:`Rejected` naming why. Neither ever raises on any input, and
neither touches a port, so tests feed them bytes.

Parsing is pynmeagps (``NMEAReader.parse`` with ``validate=VALCKSUM``; VALMSGID is *off*, because
with it pynmeagps refuses talkers it does not list, and multi-constellation receivers use GP, GN,
GL, GA, GB, BD, GQ, QZ...). pynmeagps is lenient where a gate must not be, so the fields it returns
are checked here (see the comment above ``checksum`` for what): a line without ``*``
comes back as ``None`` rather than an error, a malformed latitude silently becomes ``""``, ``nan``
parses as a float, any hemisphere letter other than ``S``/``W`` means north/east, and a truncated
payload simply lacks attributes.

Sentences used (talker-independent):

- GGA -> :class:`NmeaFix`. ``h_m`` is the *ellipsoidal* height, altitude above mean sea level +
  geoid separation (GGA fields 9 and 11), which is what WGS-84 -> ENU needs; with an empty
  separation field ``h_m`` is the altitude as given. Quality 0 (invalid) is returned as a fix with
  no position, so that the gate can say "quality none"; an empty quality field is rejected.
- RMC, VTG -> :class:`NmeaVelocity` (speed over ground, course over ground true) when the sentence
  says it is valid (RMC status ``A``; mode indicator not ``N``). Position in RMC is ignored: GGA
  carries the quality and correction age the gate needs.
- HDT -> :class:`NmeaHeading` (dual-antenna true heading). THS -> :class:`NmeaHeading` only with
  mode indicator ``A`` (autonomous, i.e. measured); ``E`` (estimated / dead reckoning), ``M``
  (manual), ``S`` (simulator) and ``V`` (not valid) are rejected as ``not_valid``: a placement
  must not steer on a heading the receiver itself does not claim to measure.
- GST -> :class:`NmeaAccuracy` (1-sigma latitude / longitude / altitude errors, metres).

Anything else well-formed (GSV, GSA, proprietary ``$P...``) is ``Rejected("unsupported")``:
counted, not an error.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from datetime import time as dtime
from typing import Union

import msgspec
import pynmeagps
from pynmeagps import NMEAReader

__all__ = [
    "LineFramer",
    "NmeaFix",
    "NmeaHeading",
    "NmeaVelocity",
    "NmeaAccuracy",
    "Rejected",
    "Parsed",
    "REJECT_REASONS",
    "parse_sentence",
    "checksum",
    "sentence",
    "NmeaStats",
]

KNOT_MPS = 1852.0 / 3600.0
"""One knot in m/s."""

MAX_LINE = 120
"""Default longest line kept, ``$`` to checksum. The standard says 82 characters with CR LF, but
real receivers exceed it in high-precision mode (7 decimals of minutes: a u-blox / Septentrio GGA
is ~90 characters) and proprietary sentences are longer; 120 bounds the buffer all the same."""


# --- framing -------------------------------------------------------------------------------------

_DELIM = re.compile(rb"[\r\n$]")


class LineFramer:
    """Split a byte stream into lines that start with ``$`` (without the CR/LF).

    - Bytes outside a line (before a ``$``) are dropped and counted in ``bytes_dropped``, except
      CR/LF between lines.
    - A ``$`` inside a line starts a new line: the partial one is dropped (``lines_dropped``),
      since ``$`` is reserved in NMEA and a receiver that restarts a sentence leaves the old one
      cut.
    - A line longer than ``max_len`` is dropped (``lines_dropped`` and its bytes in
      ``bytes_dropped``), and the rest of it, up to the next ``$``, as well.

    ``feed`` never raises; lines are returned in order and may still be invalid (the parser says).
    """

    def __init__(self, max_len: int = MAX_LINE) -> None:
        if max_len < 8:
            raise ValueError(f"max_len: expected >= 8, got {max_len}")
        self.max_len = max_len
        self._buf = bytearray()
        self._in_line = False
        self.bytes_in = 0
        self.bytes_dropped = 0
        self.lines_out = 0
        self.lines_dropped = 0

    def _garbage(self, chunk: bytes | memoryview) -> None:
        b = bytes(chunk)
        self.bytes_dropped += len(b) - b.count(b"\r") - b.count(b"\n")

    def _drop_line(self) -> None:
        self.lines_dropped += 1
        self.bytes_dropped += len(self._buf)
        self._buf.clear()
        self._in_line = False

    def reset(self) -> None:
        """Forget a partial line (counted as dropped): the port was reopened mid-line."""
        if self._in_line:
            self._drop_line()

    def feed(self, data: bytes | bytearray | memoryview) -> list[bytes]:
        data = bytes(data)
        self.bytes_in += len(data)
        out: list[bytes] = []
        i, n = 0, len(data)
        while i < n:
            if not self._in_line:
                j = data.find(b"$", i)
                if j < 0:
                    self._garbage(data[i:])
                    break
                self._garbage(data[i:j])
                self._buf.clear()
                self._buf.append(0x24)  # "$"
                self._in_line = True
                i = j + 1
                continue
            m = _DELIM.search(data, i)
            end = n if m is None else m.start()
            room = self.max_len - len(self._buf)
            if end - i > room:  # too long: drop what we have and skip to the next "$"
                self._buf += data[i : i + room]
                self._drop_line()
                self._garbage(data[i + room : end])
                i = end
                continue
            self._buf += data[i:end]
            if m is None:
                break
            if data[end] == 0x24:  # "$" inside a line: the partial line is cut, a new one starts
                self._drop_line()
                i = end  # the "$" starts the next line
                continue
            out.append(bytes(self._buf))  # CR or LF ends the line
            self.lines_out += 1
            self._buf.clear()
            self._in_line = False
            i = end + 1
        return out


# --- typed results -------------------------------------------------------------------------------


class NmeaFix(msgspec.Struct, frozen=True, kw_only=True):
    """A GGA position fix. ``lat_deg`` / ``lon_deg`` / ``h_m`` are None only with quality 0.

    ``h_m``: ellipsoidal height (altitude MSL + geoid separation); ``quality``: GGA field 6
    (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, 6 dead reckoning, 7 manual,
    8 simulator); ``correction_age_s``: age of the differential corrections, None when empty;
    ``utc_s``: seconds since UTC midnight of the fix, None when empty.
    """

    talker: str
    lat_deg: float | None
    lon_deg: float | None
    h_m: float | None
    quality: int
    num_sats: int | None = None
    hdop: float | None = None
    alt_msl_m: float | None = None
    geoid_sep_m: float | None = None
    correction_age_s: float | None = None
    utc_s: float | None = None


class NmeaHeading(msgspec.Struct, frozen=True, kw_only=True):
    """A true heading (degrees clockwise from true north) from HDT or THS (mode ``A``)."""

    talker: str
    sentence: str
    true_deg: float


class NmeaVelocity(msgspec.Struct, frozen=True, kw_only=True):
    """Speed over ground (m/s) and course over ground (degrees true, None when the receiver
    leaves it empty, as many do at standstill) from RMC or VTG."""

    talker: str
    sentence: str
    speed_mps: float
    course_true_deg: float | None
    mode: str = ""


class NmeaAccuracy(msgspec.Struct, frozen=True, kw_only=True):
    """GST: 1-sigma errors in metres (latitude = north, longitude = east)."""

    talker: str
    std_lat_m: float
    std_lon_m: float
    std_alt_m: float | None = None
    utc_s: float | None = None


class Rejected(msgspec.Struct, frozen=True, kw_only=True):
    """A line that gave nothing usable: ``reason`` is one of :data:`REJECT_REASONS` (a counter
    key), ``detail`` one line naming the byte or field at fault."""

    reason: str
    detail: str = ""


Parsed = Union[NmeaFix, NmeaHeading, NmeaVelocity, NmeaAccuracy, Rejected]

REJECT_REASONS = (
    "no_start",  # does not begin with "$"
    "no_checksum",  # no "*" (a truncated line usually ends here)
    "bad_checksum_field",  # "*" not followed by exactly two hex digits
    "not_ascii",  # a byte outside printable ASCII between "$" and "*"
    "checksum",  # XOR mismatch (a flipped byte)
    "bad_header",  # address field is not 2-letter talker + 3-letter sentence
    "unsupported",  # well-formed, but a sentence we do not use (GSV, GSA, $P...)
    "truncated",  # checksum fine but too few fields
    "empty_quality",  # GGA with an empty quality field
    "bad_field",  # a field that does not parse or is out of range
    "not_valid",  # the receiver flags the data invalid (RMC V, mode N, THS not A, empty HDT/GST)
    "parse_error",  # pynmeagps raised or returned nothing
)

# --- helpers -------------------------------------------------------------------------------------

_HEX = frozenset(b"0123456789ABCDEFabcdef")
_SUPPORTED = {"GGA": 15, "RMC": 12, "VTG": 9, "HDT": 3, "THS": 3, "GST": 9}
"""Sentences used -> minimum number of comma-separated fields including the address."""

_PYNMEAGPS_ERRORS = (
    pynmeagps.NMEAParseError,
    pynmeagps.NMEAMessageError,
    pynmeagps.NMEATypeError,
    pynmeagps.NMEAStreamError,
    ValueError,
    TypeError,
    IndexError,
    KeyError,
    AttributeError,
    OverflowError,
)

# What pynmeagps 1.1.8 accepts that this module rejects (each checked in tests/unit/test_nmea.py):
#   b"$GPGGA,...,M,,"  (no '*')       -> parse() returns None, no exception
#   lat "48x7.038"                    -> msg.lat == "" (silently), the line still "parses"
#   HDOP "nan"                        -> msg.HDOP == nan
#   NS "X"                            -> treated as north
#   GGA cut to 6 fields, checksum ok  -> a message without numSV/HDOP/alt attributes
#   minutes "4867.000"                -> 49.1167 deg (minutes >= 60 accepted)


def checksum(body: bytes) -> int:
    """XOR of every byte of ``body`` (the bytes between ``$`` and ``*``)."""
    c = 0
    for b in body:
        c ^= b
    return c


def sentence(body: str) -> bytes:
    """``$<body>*<checksum>`` (no CR LF): for emulators and tests."""
    raw = body.encode("ascii")
    return b"$" + raw + b"*%02X" % checksum(raw)


def _seconds(t: object) -> float | None:
    if isinstance(t, dtime):
        return t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond * 1e-6
    return None


class _Bad(Exception):
    """Inside the parser only: becomes a Rejected."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def _num(msg: object, attr: str, field: str, what: str, lo: float, hi: float, required: bool) -> float | None:
    """A numeric attribute of a pynmeagps message, checked against the raw field text."""
    if field == "":
        if required:
            raise _Bad("bad_field", f"{what} is empty")
        return None
    val = getattr(msg, attr, "")
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise _Bad("bad_field", f"{what} {field!r} is not a number")
    v = float(val)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise _Bad("bad_field", f"{what} {field!r} out of range [{lo:g}, {hi:g}]")
    return v


def _angle(field: str, hemi: str, what: str, deg_digits: int, limit: float) -> None:
    """Check a (d)ddmm.mmmm field and its hemisphere letter (pynmeagps checks neither)."""
    ok_hemi = "NS" if what == "lat" else "EW"
    if hemi not in ok_hemi:
        raise _Bad("bad_field", f"{what} hemisphere {hemi!r} is not {ok_hemi[0]} or {ok_hemi[1]}")
    dp = field.find(".")
    head = field if dp < 0 else field[:dp]
    if len(head) != deg_digits + 2 or not head.isdigit() or (dp >= 0 and not field[dp + 1 :].isdigit()):
        raise _Bad("bad_field", f"{what} {field!r} is not {'d' * deg_digits}mm.mmm")
    if float(field[deg_digits:]) >= 60.0:
        raise _Bad("bad_field", f"{what} {field!r}: minutes >= 60")
    if int(head[:deg_digits]) > limit:
        raise _Bad("bad_field", f"{what} {field!r} out of range")


def _gga_quality(f: list[str]) -> int:
    """GGA field 6, checked before pynmeagps sees the line (it would raise a vaguer error)."""
    q_field = f[6]
    if q_field == "":
        raise _Bad("empty_quality", "GGA quality (field 6) is empty")
    if not (len(q_field) == 1 and q_field.isdigit()):
        raise _Bad("bad_field", f"GGA quality {q_field!r} is not a digit 0-9")
    return int(q_field)


def _gga(msg: object, f: list[str], talker: str) -> NmeaFix:
    quality = _gga_quality(f)
    sats = _num(msg, "numSV", f[7], "GGA satellites", 0, 999, False)
    hdop = _num(msg, "HDOP", f[8], "GGA HDOP", 0.0, 100.0, False)
    age = _num(msg, "diffAge", f[13], "GGA correction age", 0.0, 1e5, False)
    sep = _num(msg, "sep", f[11], "GGA geoid separation", -1000.0, 1000.0, False)
    required = quality != 0
    lat = lon = alt = h = None
    if required or f[2] or f[4]:
        _angle(f[2], f[3], "lat", 2, 90)
        _angle(f[4], f[5], "lon", 3, 180)
        lat = _num(msg, "lat", f[2], "GGA lat", -90.0, 90.0, True)
        lon = _num(msg, "lon", f[4], "GGA lon", -180.0, 180.0, True)
        alt = _num(msg, "alt", f[9], "GGA altitude", -11000.0, 100000.0, required)
        if alt is not None:
            h = alt + (sep if sep is not None else 0.0)
    return NmeaFix(
        talker=talker,
        lat_deg=lat,
        lon_deg=lon,
        h_m=h,
        quality=quality,
        num_sats=None if sats is None else int(sats),
        hdop=hdop,
        alt_msl_m=alt,
        geoid_sep_m=sep,
        correction_age_s=age,
        utc_s=_seconds(getattr(msg, "time", None)),
    )


def _rmc(msg: object, f: list[str], talker: str) -> NmeaVelocity:
    status = f[2]
    mode = f[12] if len(f) > 12 else ""
    if status != "A":
        raise _Bad("not_valid", f"RMC status {status!r} (not A)")
    if mode == "N":
        raise _Bad("not_valid", "RMC mode N (no fix)")
    speed = _num(msg, "spd", f[7], "RMC speed", 0.0, 1e4, False)
    if speed is None:
        raise _Bad("not_valid", "RMC speed is empty")
    course = _num(msg, "cog", f[8], "RMC course", 0.0, 360.0, False)
    return NmeaVelocity(talker=talker, sentence="RMC", speed_mps=speed * KNOT_MPS, course_true_deg=course, mode=mode)


def _vtg(msg: object, f: list[str], talker: str) -> NmeaVelocity:
    mode = f[9] if len(f) > 9 else ""
    if mode == "N":
        raise _Bad("not_valid", "VTG mode N (no fix)")
    kmh = _num(msg, "sogk", f[7], "VTG speed km/h", 0.0, 2e4, False)
    if kmh is not None:
        speed = kmh / 3.6
    else:
        knots = _num(msg, "sogn", f[5], "VTG speed kn", 0.0, 1e4, False)
        if knots is None:
            raise _Bad("not_valid", "VTG speed is empty")
        speed = knots * KNOT_MPS
    course = _num(msg, "cogt", f[1], "VTG course", 0.0, 360.0, False)
    return NmeaVelocity(talker=talker, sentence="VTG", speed_mps=speed, course_true_deg=course, mode=mode)


def _true_heading(msg: object, attr: str, field: str, sentence: str, talker: str) -> NmeaHeading:
    """The true heading of an HDT or THS sentence (field 1), required and within 0..360."""
    if field == "":
        raise _Bad("not_valid", f"{sentence} heading is empty")
    hdg = _num(msg, attr, field, f"{sentence} heading", 0.0, 360.0, True)
    assert hdg is not None
    return NmeaHeading(talker=talker, sentence=sentence, true_deg=hdg)


def _hdt(msg: object, f: list[str], talker: str) -> NmeaHeading:
    return _true_heading(msg, "headingT", f[1], "HDT", talker)


def _ths(msg: object, f: list[str], talker: str) -> NmeaHeading:
    mode = f[2]
    if mode != "A":
        names = {"E": "estimated", "M": "manual", "S": "simulator", "V": "not valid"}
        raise _Bad("not_valid", f"THS mode {mode!r} ({names.get(mode, 'unknown')}), only A is used")
    return _true_heading(msg, "headt", f[1], "THS", talker)


def _gst(msg: object, f: list[str], talker: str) -> NmeaAccuracy:
    if f[6] == "" or f[7] == "":
        raise _Bad("not_valid", "GST latitude/longitude error is empty")
    slat = _num(msg, "stdLat", f[6], "GST lat error", 0.0, 1e6, True)
    slon = _num(msg, "stdLong", f[7], "GST lon error", 0.0, 1e6, True)
    salt = _num(msg, "stdAlt", f[8], "GST alt error", 0.0, 1e6, False)
    assert slat is not None and slon is not None
    return NmeaAccuracy(talker=talker, std_lat_m=slat, std_lon_m=slon, std_alt_m=salt, utc_s=_seconds(getattr(msg, "time", None)))


_DECODERS = {"GGA": _gga, "RMC": _rmc, "VTG": _vtg, "HDT": _hdt, "THS": _ths, "GST": _gst}


def parse_sentence(line: bytes) -> Parsed:
    """One line (with or without CR LF) -> a typed value or :class:`Rejected`. Never raises."""
    try:
        return _parse(bytes(line).rstrip(b"\r\n"))
    except _Bad as bad:
        return Rejected(reason=bad.reason, detail=bad.detail)


def _parse(line: bytes) -> Parsed:
    if not line.startswith(b"$"):
        raise _Bad("no_start", "does not start with '$'")
    star = line.rfind(b"*")
    if star < 0:
        raise _Bad("no_checksum", f"no '*' in {len(line)}-byte line")
    ck = line[star + 1 :]
    if len(ck) != 2 or ck[0] not in _HEX or ck[1] not in _HEX:
        raise _Bad("bad_checksum_field", f"checksum field {ck[:8]!r} is not 2 hex digits")
    body = line[1:star]
    for i, b in enumerate(body):
        if not 0x20 <= b <= 0x7E or b in (0x24, 0x2A):  # printable, no "$" or "*"
            raise _Bad("not_ascii", f"byte {i + 1} is 0x{b:02x}")
    want = checksum(body)
    got = int(ck, 16)
    if got != want:
        raise _Bad("checksum", f"checksum {got:02X} != {want:02X}")
    text = body.decode("ascii")
    fields = text.split(",")
    addr = fields[0]
    if addr.startswith("P"):
        raise _Bad("unsupported", f"proprietary {addr}")
    if len(addr) != 5 or not addr.isalpha() or not addr.isupper():
        raise _Bad("bad_header", f"address {addr[:12]!r} is not talker + sentence (e.g. GNGGA)")
    talker, kind = addr[:2], addr[2:]
    need = _SUPPORTED.get(kind)
    if need is None:
        raise _Bad("unsupported", addr)
    if len(fields) < need:
        raise _Bad("truncated", f"{addr} has {len(fields)} fields, expected {need}")
    if kind == "GGA":
        _gga_quality(fields)
    try:
        msg = NMEAReader.parse(line, validate=pynmeagps.VALCKSUM)
    except _PYNMEAGPS_ERRORS as err:
        raise _Bad("parse_error", f"pynmeagps: {' '.join(str(err).split())[:160]}") from err
    if msg is None:
        raise _Bad("parse_error", f"pynmeagps returned nothing for {addr}")
    return _DECODERS[kind](msg, fields, talker)


class NmeaStats:
    """Counters of what a stream of :func:`parse_sentence` results held."""

    def __init__(self) -> None:
        self.ok: Counter[str] = Counter()  # by sentence ("GGA", "HDT", ...)
        self.rejected: Counter[str] = Counter()  # by reason
        self.last_rejection: Rejected | None = None

    def count(self, result: Parsed) -> Parsed:
        if isinstance(result, Rejected):
            self.rejected[result.reason] += 1
            self.last_rejection = result
        elif isinstance(result, NmeaFix):
            self.ok["GGA"] += 1
        elif isinstance(result, (NmeaHeading, NmeaVelocity)):
            self.ok[result.sentence] += 1
        else:
            self.ok["GST"] += 1
        return result

    @property
    def sentences_ok(self) -> int:
        return sum(self.ok.values())
