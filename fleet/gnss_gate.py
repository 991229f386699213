"""The fix gate: is the robot's own GNSS fix good enough to place a cone with (DESIGN.md, Safety)?

Pure: the caller passes each sentence's monotonic *arrival* time and asks ``state(now_s)`` with
its own clock; nothing here reads a clock or sleeps. Ages are measured on the receiving machine
(DESIGN.md, Time), never from the receiver's UTC stamps.

The gate is ok when, at ``now_s``, all of these hold (checked in this order; the first that fails
is the ``reason``):

1. a fix has arrived at all                                      ``"no_fix"``
2. the last GGA arrived at most ``max_fix_age_s`` ago            ``"fix 0.45 s old > 0.3 s"``
3. its quality is ``require`` or better (float only when asked)  ``"quality gps < rtk_fixed"``
4. its correction age is at most ``max_correction_age_s``         ``"corrections 7.2 s old > 5 s"``
   (an empty age field fails, unless ``allow_missing_correction_age``)
5. its HDOP is at most ``max_hdop`` (an empty HDOP fails)         ``"hdop 3.1 > 2"``
6. with a GST no older than ``max_accuracy_age_s``: the horizontal 1-sigma error
   ``sqrt(std_lat^2 + std_lon^2)`` is at most ``max_h_std_m``       ``"h_std 0.08 m > 0.05 m"``;
   with none and ``require_accuracy``: fails                    ``"no accuracy (GST)"``
7. ``heading = "dual_antenna"``: a true heading (HDT/THS) arrived at most ``max_fix_age_s`` ago
                                                                 ``"heading 0.5 s old > 0.3 s"``
   (``"motion"``: heading is course over ground, known only while moving, and not gated here).

Quality from GGA field 6: 4 -> rtk_fixed, 5 -> rtk_float, 2 -> dgps, 1 -> gps, 6 -> dead_reckoning;
0 (invalid), 7 (manual input), 8 (simulator) and anything else -> none: none of those is a
measured position. There is deliberately no "accept simulator" switch: the pty emulator
(agents/devices/gnss_emu.py) sends quality 4 like the RTK receiver it stands in for, so the gate
and driver under test are exactly the ones used in the field.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Protocol

import msgspec

from fleet.geodesy import LocalFrame
from fleet.scenario import _Config

__all__ = [
    "GnssConfig", "GateState", "FixGate", "FixLike", "AccuracyLike", "GnssQuality",
    "quality_name", "QUALITY_RANK", "fmt_s",
]

GnssQuality = Literal["rtk_fixed", "rtk_float", "dgps", "gps", "dead_reckoning", "none"]
"""The wire strings of protocols.messages.Quality that a GNSS fix can have."""

_GGA_QUALITY: dict[int, GnssQuality] = {4: "rtk_fixed", 5: "rtk_float", 2: "dgps", 1: "gps", 6: "dead_reckoning"}

QUALITY_RANK: dict[str, int] = {"rtk_fixed": 5, "rtk_float": 4, "dgps": 3, "gps": 2, "dead_reckoning": 1, "none": 0}
"""Best first: a quality satisfies ``require`` when its rank is at least the required one's."""


def quality_name(gga_quality: int) -> GnssQuality:
    """GGA field 6 as a wire quality string (0, 7, 8 and unknown values -> ``"none"``)."""
    return _GGA_QUALITY.get(gga_quality, "none")


def fmt_s(x: float) -> str:
    """A number for a reason string: 3 significant digits, no trailing zeros (5.0 -> "5")."""
    return f"{x:.3g}"


Latitude = Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
Longitude = Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
Height = Annotated[float, msgspec.Meta(ge=-11000.0, le=100000.0)]
Age = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]


class GnssConfig(_Config, kw_only=True):
    """A robot file's ``[gnss]`` table.

    ``origin_*``: the local east-north frame's WGS-84 origin (ellipsoidal height).
    ``heading``: ``"dual_antenna"`` (HDT/THS, gated like the fix) or ``"motion"`` (course over
    ground from RMC/VTG, used only at ``min_speed_for_course_mps`` or faster, not gated).
    ``heading_std_rad`` / ``course_std_rad``: nominal 1-sigma values reported with the heading
    (NMEA carries none); ``max_accuracy_age_s``: how long a GST (often sent at 1 Hz) counts.
    """

    origin_lat_deg: Latitude
    origin_lon_deg: Longitude
    origin_h_m: Height = 0.0
    heading: Literal["dual_antenna", "motion"]
    require: Literal["rtk_fixed", "rtk_float"] = "rtk_fixed"
    max_correction_age_s: Age = 5.0
    allow_missing_correction_age: bool = False
    max_hdop: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 2.0
    max_h_std_m: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 0.05
    require_accuracy: bool = False
    max_accuracy_age_s: Age = 1.5
    max_fix_age_s: Age = 0.3
    min_speed_for_course_mps: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.2
    heading_std_rad: Annotated[float, msgspec.Meta(gt=0.0, le=math.pi)] = 0.01
    course_std_rad: Annotated[float, msgspec.Meta(gt=0.0, le=math.pi)] = 0.05

    def frame(self) -> LocalFrame:
        """The local east-north-up frame at the configured origin."""
        return LocalFrame(self.origin_lat_deg, self.origin_lon_deg, self.origin_h_m)


class GateState(msgspec.Struct, frozen=True, kw_only=True):
    """The gate's verdict at ``now_s``. ``reason`` is empty when ``ok``; ``quality`` is the last
    fix's (``"none"`` before any); ages in seconds on the receiver's monotonic clock."""

    ok: bool
    quality: GnssQuality
    reason: str
    fix_age_s: float | None = None
    correction_age_s: float | None = None
    hdop: float | None = None
    h_std_m: float | None = None


class FixLike(Protocol):
    """What the gate reads of a GGA fix (agents.devices.nmea.NmeaFix)."""

    @property
    def quality(self) -> int: ...
    @property
    def hdop(self) -> float | None: ...
    @property
    def correction_age_s(self) -> float | None: ...


class AccuracyLike(Protocol):
    """What the gate reads of a GST (agents.devices.nmea.NmeaAccuracy)."""

    @property
    def std_lat_m(self) -> float: ...
    @property
    def std_lon_m(self) -> float: ...


class FixGate:
    """Keeps the last fix / accuracy / heading and their arrival times; decides on demand.

    ``on_fix`` takes a :class:`FixLike` (agents.devices.nmea.NmeaFix), ``on_accuracy`` an
    :class:`AccuracyLike` (NmeaAccuracy), ``on_heading`` the arrival of an HDT/THS. Arrival times
    must come from one monotonic clock, the same as ``now_s``.
    """

    def __init__(self, cfg: GnssConfig) -> None:
        self.cfg = cfg
        self._fix: FixLike | None = None
        self._fix_s = -math.inf
        self._h_std: float | None = None
        self._acc_s = -math.inf
        self._heading_s = -math.inf

    def on_fix(self, fix: FixLike, arrival_s: float) -> None:
        self._fix = fix
        self._fix_s = arrival_s

    def on_accuracy(self, acc: AccuracyLike, arrival_s: float) -> None:
        # h_std = sqrt(std_lat^2 + std_lon^2): the horizontal 1-sigma radius (DRMS)
        self._h_std = math.hypot(acc.std_lat_m, acc.std_lon_m)
        self._acc_s = arrival_s

    def on_heading(self, arrival_s: float) -> None:
        self._heading_s = arrival_s

    def state(self, now_s: float) -> GateState:
        cfg = self.cfg
        fix = self._fix
        if fix is None:
            return GateState(ok=False, quality="none", reason="no_fix")
        quality = quality_name(fix.quality)
        age = now_s - self._fix_s
        h_std = self._h_std if now_s - self._acc_s <= cfg.max_accuracy_age_s else None
        last = fix

        def verdict(reason: str) -> GateState:
            """The verdict with these ages and values; ok exactly when ``reason`` is empty."""
            return GateState(
                ok=not reason, quality=quality, reason=reason, fix_age_s=age,
                correction_age_s=last.correction_age_s, hdop=last.hdop, h_std_m=h_std,
            )

        if age > cfg.max_fix_age_s:
            return verdict(f"fix {fmt_s(age)} s old > {fmt_s(cfg.max_fix_age_s)} s")
        if QUALITY_RANK[quality] < QUALITY_RANK[cfg.require]:
            return verdict(f"quality {quality} < {cfg.require}")
        if fix.correction_age_s is None:
            if not cfg.allow_missing_correction_age:
                return verdict("correction age missing")
        elif fix.correction_age_s > cfg.max_correction_age_s:
            age_c, limit = fmt_s(fix.correction_age_s), fmt_s(cfg.max_correction_age_s)
            return verdict(f"corrections {age_c} s old > {limit} s")
        if fix.hdop is None:
            return verdict("hdop missing")
        if fix.hdop > cfg.max_hdop:
            return verdict(f"hdop {fmt_s(fix.hdop)} > {fmt_s(cfg.max_hdop)}")
        if h_std is not None:
            if h_std > cfg.max_h_std_m:
                return verdict(f"h_std {fmt_s(h_std)} m > {fmt_s(cfg.max_h_std_m)} m")
        elif cfg.require_accuracy:
            return verdict("no accuracy (GST)")
        if cfg.heading == "dual_antenna":
            h_age = now_s - self._heading_s
            if not math.isfinite(h_age):
                return verdict("no heading (HDT/THS)")
            if h_age > cfg.max_fix_age_s:
                return verdict(f"heading {fmt_s(h_age)} s old > {fmt_s(cfg.max_fix_age_s)} s")
        return verdict("")
