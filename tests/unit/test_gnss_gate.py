"""The fix gate on byte streams with a fake clock: every DEVICES.md case ends in the right state."""

from __future__ import annotations

import random
from collections.abc import Callable

import msgspec
import pytest

from agents.devices.nmea import LineFramer, NmeaAccuracy, NmeaFix, NmeaHeading, NmeaStats, Rejected, parse_sentence, sentence
from fleet.errors import ConfigError
from fleet.gnss_gate import QUALITY_RANK, FixGate, GateState, GnssConfig, quality_name
from fleet.scenario import decode_toml

ORIGIN = dict(origin_lat_deg=48.1173, origin_lon_deg=11.516667, origin_h_m=592.3)
RATE = 10.0  # epochs per second


def cfg(**kw: object) -> GnssConfig:
    return GnssConfig(**{**ORIGIN, "heading": "motion", **kw})  # type: ignore[arg-type]


def gga(quality: str = "4", age: str = "1.0", hdop: str = "0.70", talker: str = "GN") -> bytes:
    return sentence(f"{talker}GGA,101112.30,4807.0381234,N,01131.0001234,E,{quality},16,{hdop},545.412,M,46.900,M,{age},0000")


def hdt(deg: float = 45.0, talker: str = "GN") -> bytes:
    return sentence(f"{talker}HDT,{deg:.2f},T")


def gst(std: float = 0.015, talker: str = "GN") -> bytes:
    return sentence(f"{talker}GST,101112.30,0.5,{std},{std},0.0,{std},{std},0.03")


def flip(line: bytes) -> bytes:
    return line[:30] + bytes([line[30] ^ 0x01]) + line[31:]


class Rig:
    """Framer -> parser -> gate, driven by a fake clock: the driver's path without a port."""

    def __init__(self, config: GnssConfig) -> None:
        self.framer = LineFramer()
        self.stats = NmeaStats()
        self.gate = FixGate(config)

    def feed(self, data: bytes, arrival_s: float) -> None:
        for line in self.framer.feed(data):
            r = self.stats.count(parse_sentence(line))
            if isinstance(r, NmeaFix):
                self.gate.on_fix(r, arrival_s)
            elif isinstance(r, NmeaHeading):
                self.gate.on_heading(arrival_s)
            elif isinstance(r, NmeaAccuracy):
                self.gate.on_accuracy(r, arrival_s)


def epochs(n: int, t0: float, make: Callable[[int], bytes]) -> list[tuple[float, bytes]]:
    return [(t0 + k / RATE, make(k)) for k in range(n)]


def good(_: int) -> bytes:
    return gga() + b"\r\n" + hdt() + b"\r\n" + gst() + b"\r\n"


def then_bad(line: Callable[[int], bytes]) -> list[tuple[float, bytes]]:
    """0.5 s of good epochs, then 0.5 s of epochs whose GGA is `line(k)`."""
    return epochs(5, 0.0, good) + epochs(5, 0.5, lambda k: line(k) + b"\r\n" + hdt() + b"\r\n")


_rng = random.Random(7)
GARBAGE = [bytes(_rng.randrange(256) for _ in range(120)) for _ in range(10)]

# name, stream [(arrival_s, bytes)], now_s, ok, reason, rejection counted (reason or None)
CASES: list[tuple[str, list[tuple[float, bytes]], float, bool, str, str | None]] = [
    ("a good GGA", epochs(10, 0.0, good), 0.95, True, "", None),
    ("one flipped byte", then_bad(lambda k: flip(gga())), 0.95, False, "fix 0.55 s old > 0.3 s", "checksum"),
    ("missing star", then_bad(lambda k: gga().replace(b"*", b"")), 0.95, False, "fix 0.55 s old > 0.3 s", "no_checksum"),
    ("truncated line", then_bad(lambda k: gga()[:40]), 0.95, False, "fix 0.55 s old > 0.3 s", "no_checksum"),
    ("empty quality", then_bad(lambda k: gga(quality="")), 0.95, False, "fix 0.55 s old > 0.3 s", "empty_quality"),
    ("empty quality from the start", epochs(10, 0.0, lambda k: gga(quality="") + b"\r\n"), 0.95, False, "no_fix", "empty_quality"),
    ("quality 5", then_bad(lambda k: gga(quality="5")), 0.95, False, "quality rtk_float < rtk_fixed", None),
    ("quality 4, stale corrections", then_bad(lambda k: gga(age="7.2")), 0.95, False, "corrections 7.2 s old > 5 s", None),
    ("quality 4, no correction age", then_bad(lambda k: gga(age="")), 0.95, False, "correction age missing", None),
    ("quality 1", then_bad(lambda k: gga(quality="1")), 0.95, False, "quality gps < rtk_fixed", None),
    ("quality 0", then_bad(lambda k: sentence("GNGGA,101112.30,,,,,0,00,,,M,,M,,")), 0.95, False, "quality none < rtk_fixed", None),
    ("quality 8 (simulator)", then_bad(lambda k: gga(quality="8")), 0.95, False, "quality none < rtk_fixed", None),
    ("hdop 3.1", then_bad(lambda k: gga(hdop="3.1")), 0.95, False, "hdop 3.1 > 2", None),
    ("silence", epochs(5, 0.0, good), 0.95, False, "fix 0.55 s old > 0.3 s", None),
    ("silence, not yet", epochs(5, 0.0, good), 0.69, True, "", None),
    ("unknown talkers", epochs(10, 0.0, lambda k: gga(talker=["GB", "QZ", "BD", "GQ", "GA"][k % 5]) + b"\r\n"), 0.95, True, "", None),
    ("binary garbage bursts", epochs(10, 0.0, lambda k: GARBAGE[k] + good(k)), 0.95, True, "", None),
    ("garbage glued to the GGA", epochs(10, 0.0, lambda k: b"\x8f$\x01\x02" + good(k)), 0.95, True, "", None),
]


@pytest.mark.parametrize("name, stream, now, ok, reason, rejection", CASES, ids=[c[0] for c in CASES])
def test_cases_worth_scripting(name: str, stream: list[tuple[float, bytes]], now: float, ok: bool, reason: str, rejection: str | None) -> None:
    rig = Rig(cfg())
    for t, data in stream:
        rig.feed(data, t)
    state = rig.gate.state(now)
    assert (state.ok, state.reason) == (ok, reason), state
    if rejection is not None:
        assert rig.stats.rejected[rejection] == (10 if "start" in name else 5)
    if name == "binary garbage bursts":
        assert rig.framer.bytes_dropped > 0


def test_float_is_accepted_only_when_configured() -> None:
    stream = then_bad(lambda k: gga(quality="5"))
    for require, ok in (("rtk_fixed", False), ("rtk_float", True)):
        rig = Rig(cfg(require=require))
        for t, data in stream:
            rig.feed(data, t)
        state = rig.gate.state(0.95)
        assert state.ok is ok and state.quality == "rtk_float"
    rig = Rig(cfg(require="rtk_float"))
    for t, data in then_bad(lambda k: gga(quality="2")):
        rig.feed(data, t)
    assert rig.gate.state(0.95).reason == "quality dgps < rtk_float"


def test_fix_age_boundary_and_recovery() -> None:
    gate = FixGate(cfg())
    fix = parse_sentence(gga())
    assert isinstance(fix, NmeaFix)
    gate.on_fix(fix, 10.0)
    assert gate.state(10.29).ok
    late = gate.state(10.45)
    assert not late.ok and late.reason == "fix 0.45 s old > 0.3 s" and late.fix_age_s == pytest.approx(0.45)
    gate.on_fix(fix, 10.5)
    assert gate.state(10.5).ok


def test_accuracy_from_gst() -> None:
    rig = Rig(cfg())
    rig.feed(gga() + b"\r\n" + gst(0.06) + b"\r\n", 0.0)
    s = rig.gate.state(0.1)
    assert not s.ok and s.reason == "h_std 0.0849 m > 0.05 m"  # sqrt(0.06^2 + 0.06^2)
    rig.feed(gga() + b"\r\n" + gst(0.02) + b"\r\n", 0.2)
    assert rig.gate.state(0.3).ok and rig.gate.state(0.3).h_std_m == pytest.approx(0.02 * 2**0.5)
    # a GST older than max_accuracy_age_s no longer counts: without require_accuracy, no check
    rig.feed(gga() + b"\r\n", 2.0)
    assert rig.gate.state(2.0).ok and rig.gate.state(2.0).h_std_m is None
    strict = Rig(cfg(require_accuracy=True))
    strict.feed(gga() + b"\r\n", 0.0)
    assert strict.gate.state(0.1).reason == "no accuracy (GST)"


def test_dual_antenna_heading_is_gated() -> None:
    rig = Rig(cfg(heading="dual_antenna"))
    rig.feed(gga() + b"\r\n", 0.0)
    assert rig.gate.state(0.1).reason == "no heading (HDT/THS)"
    rig.feed(hdt() + b"\r\n", 0.1)
    assert rig.gate.state(0.2).ok
    rig.feed(gga() + b"\r\n" + sentence("GNTHS,45.0,E") + b"\r\n", 0.4)  # estimated heading: not used
    state = rig.gate.state(0.5)
    assert not state.ok and state.reason == "heading 0.4 s old > 0.3 s"
    assert rig.stats.rejected["not_valid"] == 1
    # motion: heading is not gated
    rig = Rig(cfg(heading="motion"))
    rig.feed(gga() + b"\r\n", 0.0)
    assert rig.gate.state(0.1).ok


def test_before_any_fix() -> None:
    assert FixGate(cfg()).state(0.0) == GateState(ok=False, quality="none", reason="no_fix")


@pytest.mark.parametrize(
    "q, name", [(4, "rtk_fixed"), (5, "rtk_float"), (2, "dgps"), (1, "gps"), (6, "dead_reckoning"), (0, "none"), (3, "none"), (7, "none"), (8, "none"), (9, "none")]
)
def test_quality_mapping(q: int, name: str) -> None:
    assert quality_name(q) == name


def test_quality_strings_are_the_wire_strings() -> None:
    from typing import get_args

    from protocols.messages import Quality

    assert set(QUALITY_RANK) <= set(get_args(Quality))


def test_config_decodes_from_a_robot_toml_table() -> None:
    class Robot(msgspec.Struct, forbid_unknown_fields=True):
        gnss: GnssConfig | None = None

    text = '[gnss]\norigin_lat_deg = 48.1173\norigin_lon_deg = 11.516667\norigin_h_m = 592.3\nheading = "dual_antenna"\nrequire = "rtk_float"\nmax_hdop = 1.5\n'
    robot = decode_toml(text, Robot, "tcr-1.toml", "robot")
    assert robot.gnss is not None and robot.gnss.require == "rtk_float" and robot.gnss.max_hdop == 1.5
    assert robot.gnss.max_fix_age_s == 0.3 and robot.gnss.max_correction_age_s == 5.0
    assert robot.gnss.frame().to_enu(48.1173, 11.516667, 592.3) == pytest.approx((0, 0, 0), abs=1e-9)


@pytest.mark.parametrize(
    "extra, message",
    [
        ("require = \"dgps\"", "robot.gnss.require: invalid enum value 'dgps'"),
        ("max_hdop = -1.0", "robot.gnss.max_hdop: expected float > 0.0"),
        ("max_fix_age_s = nan", "robot.gnss.max_fix_age_s: expected float > 0.0"),
        ("max_hdp = 1.0", "robot.gnss: unknown field `max_hdp`"),
        ("origin_lat_deg = 91.0", "robot.gnss.origin_lat_deg: expected float <= 90.0"),
        ("heading = \"compass\"", "robot.gnss.heading: invalid enum value 'compass'"),
    ],
)
def test_config_errors_name_the_field(extra: str, message: str) -> None:
    class Robot(msgspec.Struct, forbid_unknown_fields=True):
        gnss: GnssConfig

    base = {"origin_lat_deg": "48.0", "origin_lon_deg": "11.0", "heading": '"motion"'}
    key = extra.split(" = ")[0]
    base[key] = extra.split(" = ", 1)[1]
    text = "[gnss]\n" + "".join(f"{k} = {v}\n" for k, v in base.items())
    with pytest.raises(ConfigError) as err:
        decode_toml(text, Robot, "r.toml", "robot")
    assert str(err.value) == f"r.toml: {message}"
    assert "\n" not in str(err.value)


def test_rejected_values_never_reach_the_gate() -> None:
    # a Rejected is not a fix: only what parse_sentence accepted moves the gate
    rig = Rig(cfg())
    rig.feed(flip(gga()) + b"\r\n", 0.0)
    assert rig.gate.state(0.0).reason == "no_fix"
    assert isinstance(parse_sentence(flip(gga())), Rejected)


def test_driver_sample_without_a_port() -> None:
    """GnssDriver.ingest is the reader thread's whole path (no port is opened here)."""
    from agents.devices.gnss import GnssDriver

    now = [0.0]
    drv = GnssDriver("/nonexistent", cfg(heading="dual_antenna"), clock=lambda: now[0])
    assert drv.latest() is None and drv.gate().reason == "no_fix"
    origin = drv.frame
    lat, lon, h = origin.to_geodetic(0.0, 0.0, 0.0)  # at the origin: no meridian convergence
    la, lo = f"{int(lat):02d}{(lat - int(lat)) * 60:010.7f}", f"{int(lon):03d}{(lon - int(lon)) * 60:010.7f}"
    line = sentence(f"GNGGA,101112.30,{la},N,{lo},E,4,16,0.70,{h - 46.9:.3f},M,46.900,M,1.0,0000")
    drv.ingest(line + b"\r\n" + hdt(90.0) + b"\r\n" + gst(0.01) + b"\r\n", 0.0)
    s = drv.latest()
    assert s is not None and s.seq == 1 and s.quality == "rtk_fixed"
    assert (s.east_m, s.north_m) == pytest.approx((0.0, 0.0), abs=2e-4)
    assert s.heading_rad == pytest.approx(0.0, abs=1e-9)  # 90 deg true = east = 0 rad CCW from east
    assert s.heading_source == "dual_antenna" and s.std_m == pytest.approx(0.01 * 2**0.5)
    drv.ingest(hdt(0.0) + b"\r\n", 0.05)
    assert drv.latest().heading_rad == pytest.approx(1.5707963267948966, abs=1e-9)  # north = pi/2
    assert drv.gate(0.1).ok
    assert drv.gate(0.5).reason == "fix 0.5 s old > 0.3 s"
    c = drv.counters
    assert c.ok_by_type == {"GGA": 1, "HDT": 2, "GST": 1} and c.rejected == {}


def test_driver_motion_heading_is_course_while_moving() -> None:
    from agents.devices.gnss import GnssDriver

    drv = GnssDriver("/nonexistent", cfg(heading="motion", min_speed_for_course_mps=0.2), clock=lambda: 0.0)
    rmc = "GNRMC,101112.30,A,4807.0381234,N,01131.0001234,E,{kn},90.00,230394,,,R,V"
    drv.ingest(gga() + b"\r\n" + sentence(rmc.format(kn="1.000")) + b"\r\n", 0.0)
    s = drv.latest()
    assert s is not None and s.speed_mps == pytest.approx(0.5144, abs=1e-4)
    assert s.heading_source == "course" and s.heading_rad == pytest.approx(0.0, abs=1e-3)
    drv.ingest(gga() + b"\r\n" + sentence(rmc.format(kn="0.100")) + b"\r\n", 0.1)  # 0.05 m/s: too slow
    s = drv.latest()
    assert s is not None and s.heading_rad is None and s.course_rad is not None and s.seq == 2


def test_missing_fields() -> None:
    for config, line, want in (
        (cfg(), gga(age=""), "correction age missing"),
        (cfg(allow_missing_correction_age=True), gga(age=""), ""),
        (cfg(), gga(hdop=""), "hdop missing"),
    ):
        rig = Rig(config)
        rig.feed(line + b"\r\n", 0.0)
        state = rig.gate.state(0.05)
        assert (state.ok, state.reason) == (want == "", want)
