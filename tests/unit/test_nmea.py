"""NMEA framing and parsing: the DEVICES.md check value, every rejection reason, fuzzing."""

from __future__ import annotations

import math

import pynmeagps
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.devices.nmea import (
    REJECT_REASONS,
    LineFramer,
    NmeaAccuracy,
    NmeaFix,
    NmeaHeading,
    NmeaStats,
    NmeaVelocity,
    Rejected,
    checksum,
    parse_sentence,
    sentence,
)

CHECK = b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
RTK_GGA = "GNGGA,101112.30,4807.0381234,N,01131.0001234,W,4,16,0.70,545.412,M,46.900,M,1.0,0000"


# --- checksum and the check value ---------------------------------------------------------------


def test_checksum_of_the_check_value_is_47() -> None:
    body = CHECK[1 : CHECK.index(b"*")]
    assert checksum(body) == 0x47
    assert sentence(body.decode()) == CHECK


def test_check_value_parses() -> None:
    fix = parse_sentence(CHECK + b"\r\n")
    assert isinstance(fix, NmeaFix)
    assert fix.talker == "GP"
    assert fix.lat_deg == pytest.approx(48 + 7.038 / 60, abs=1e-9)
    assert fix.lon_deg == pytest.approx(11 + 31.0 / 60, abs=1e-9)
    assert fix.quality == 1 and fix.num_sats == 8 and fix.hdop == pytest.approx(0.9)
    assert fix.alt_msl_m == pytest.approx(545.4) and fix.geoid_sep_m == pytest.approx(46.9)
    assert fix.h_m == pytest.approx(545.4 + 46.9)  # ellipsoidal = MSL + geoid separation
    assert fix.correction_age_s is None
    assert fix.utc_s == pytest.approx(12 * 3600 + 35 * 60 + 19)


def test_high_precision_rtk_gga() -> None:
    fix = parse_sentence(sentence(RTK_GGA))
    assert isinstance(fix, NmeaFix)
    assert fix.quality == 4 and fix.correction_age_s == pytest.approx(1.0)
    assert fix.lat_deg == pytest.approx(48 + 7.0381234 / 60, abs=1e-9)
    assert fix.lon_deg == pytest.approx(-(11 + 31.0001234 / 60), abs=1e-9)  # W is negative
    assert fix.utc_s == pytest.approx(10 * 3600 + 11 * 60 + 12.3)


def test_quality_zero_is_a_fix_without_position() -> None:
    fix = parse_sentence(sentence("GPGGA,,,,,,0,00,,,M,,M,,"))
    assert isinstance(fix, NmeaFix)
    assert fix.quality == 0 and fix.lat_deg is None and fix.lon_deg is None and fix.h_m is None


@pytest.mark.parametrize("talker", ["GP", "GN", "GL", "GA", "GB", "BD", "GQ", "QZ", "GI"])
def test_every_talker_is_accepted(talker: str) -> None:
    fix = parse_sentence(sentence(talker + RTK_GGA[2:]))
    assert isinstance(fix, NmeaFix) and fix.talker == talker


def test_other_sentences() -> None:
    rmc = parse_sentence(sentence("GNRMC,123519.00,A,4807.038,N,01131.000,E,1.000,45.0,230394,,,R,V"))
    assert isinstance(rmc, NmeaVelocity) and rmc.sentence == "RMC"
    assert rmc.speed_mps == pytest.approx(1852.0 / 3600.0) and rmc.course_true_deg == pytest.approx(45.0)
    vtg = parse_sentence(sentence("GNVTG,45.0,T,,M,0.5,N,0.9,K,A"))
    assert isinstance(vtg, NmeaVelocity) and vtg.speed_mps == pytest.approx(0.25)  # 0.9 km/h
    still = parse_sentence(sentence("GNVTG,,T,,M,0.000,N,0.000,K,A"))
    assert isinstance(still, NmeaVelocity) and still.course_true_deg is None and still.speed_mps == 0.0
    hdt = parse_sentence(sentence("GNHDT,274.07,T"))
    assert hdt == NmeaHeading(talker="GN", sentence="HDT", true_deg=274.07)
    ths = parse_sentence(sentence("GNTHS,12.5,A"))
    assert ths == NmeaHeading(talker="GN", sentence="THS", true_deg=12.5)
    gst = parse_sentence(sentence("GNGST,123519.00,0.5,0.02,0.01,30.0,0.011,0.012,0.03"))
    assert isinstance(gst, NmeaAccuracy)
    assert (gst.std_lat_m, gst.std_lon_m, gst.std_alt_m) == pytest.approx((0.011, 0.012, 0.03))


GOOD = sentence(RTK_GGA)
STAR = GOOD.index(b"*")


def _flip(line: bytes, i: int) -> bytes:
    return line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1 :]


REJECTS = [
    ("flipped byte", _flip(GOOD, 20), "checksum"),
    ("flipped address byte", _flip(GOOD, 3), "checksum"),
    ("flipped checksum digit", GOOD[:-1] + (b"1" if GOOD[-1:] != b"1" else b"2"), "checksum"),
    ("missing star", GOOD.replace(b"*", b""), "no_checksum"),
    ("truncated line", GOOD[:40], "no_checksum"),
    ("truncated before the digits", GOOD[: STAR + 1], "bad_checksum_field"),
    ("one checksum digit", GOOD[: STAR + 2], "bad_checksum_field"),
    ("no dollar", GOOD[1:], "no_start"),
    ("empty", b"", "no_start"),
    ("binary inside", GOOD[:10] + b"\x00\xff" + GOOD[12:], "not_ascii"),
    ("empty quality", sentence(RTK_GGA.replace(",W,4,", ",W,,")), "empty_quality"),
    ("quality not a digit", sentence(RTK_GGA.replace(",W,4,", ",W,X,")), "bad_field"),
    ("truncated payload, valid checksum", sentence(RTK_GGA[:45]), "truncated"),
    ("unknown sentence", sentence("GPGSV,1,1,00"), "unsupported"),
    ("proprietary", sentence("PUBX,00,123519.00"), "unsupported"),
    ("bad address", sentence("G1GGA,1,2,3,4,5,6,7,8,9,10,11,12,13,14"), "bad_header"),
    ("bad latitude digits", sentence(RTK_GGA.replace("4807.0381234", "48x7.0381234")), "bad_field"),
    ("minutes >= 60", sentence(RTK_GGA.replace("4807.0381234", "4867.0381234")), "bad_field"),
    ("bad hemisphere", sentence(RTK_GGA.replace(",N,", ",X,")), "bad_field"),
    ("nan hdop", sentence(RTK_GGA.replace(",0.70,", ",nan,")), "bad_field"),
    ("inf altitude", sentence(RTK_GGA.replace(",545.412,", ",inf,")), "bad_field"),
    ("negative correction age", sentence(RTK_GGA.replace(",1.0,0000", ",-1.0,0000")), "bad_field"),
    ("fractional satellites", sentence(RTK_GGA.replace(",16,", ",16.5,")), "parse_error"),
    ("fix without position", sentence("GNGGA,101112.30,,,,,4,16,0.70,545.412,M,46.900,M,1.0,0000"), "bad_field"),
    ("RMC void", sentence("GNRMC,123519.00,V,,,,,,,230394,,,N,V"), "not_valid"),
    ("VTG no fix", sentence("GNVTG,,T,,M,,N,,K,N"), "not_valid"),
    ("HDT empty", sentence("GNHDT,,T"), "not_valid"),
    ("HDT out of range", sentence("GNHDT,361.0,T"), "bad_field"),
    ("THS estimated", sentence("GNTHS,12.5,E"), "not_valid"),
    ("THS not valid", sentence("GNTHS,12.5,V"), "not_valid"),
    ("GST empty", sentence("GNGST,123519.00,,,,,,,"), "not_valid"),
]


@pytest.mark.parametrize("name, line, reason", REJECTS, ids=[r[0] for r in REJECTS])
def test_rejections(name: str, line: bytes, reason: str) -> None:
    result = parse_sentence(line)
    assert isinstance(result, Rejected), result
    assert result.reason == reason, result
    assert result.reason in REJECT_REASONS
    assert result.detail and "\n" not in result.detail


def test_every_reason_is_exercised() -> None:
    assert {r for _, _, r in REJECTS} == set(REJECT_REASONS)


def test_pynmeagps_gaps_that_the_wrapper_closes() -> None:
    """What pynmeagps itself does with lines parse_sentence rejects (why the checks exist)."""
    parse = pynmeagps.NMEAReader.parse
    assert parse(GOOD.replace(b"*", b""), validate=pynmeagps.VALCKSUM) is None  # no error for no '*'
    bad_lat = parse(sentence(RTK_GGA.replace("4807.0381234", "48x7.0381234")), validate=pynmeagps.VALCKSUM)
    assert bad_lat.lat == ""  # silently empty
    nan = parse(sentence(RTK_GGA.replace(",0.70,", ",nan,")), validate=pynmeagps.VALCKSUM)
    assert math.isnan(nan.HDOP)
    hemi = parse(sentence(RTK_GGA.replace(",N,", ",X,")), validate=pynmeagps.VALCKSUM)
    assert hemi.lat > 0  # "X" taken as north
    short = parse(sentence(RTK_GGA[:45]), validate=pynmeagps.VALCKSUM)
    assert not hasattr(short, "HDOP")


def test_stats_count_by_type_and_reason() -> None:
    stats = NmeaStats()
    for line in [GOOD, GOOD, sentence("GNHDT,1.0,T"), GOOD.replace(b"*", b""), _flip(GOOD, 20), _flip(GOOD, 30)]:
        stats.count(parse_sentence(line))
    assert stats.ok == {"GGA": 2, "HDT": 1}
    assert stats.rejected == {"no_checksum": 1, "checksum": 2}
    assert stats.sentences_ok == 3
    assert stats.last_rejection is not None and stats.last_rejection.reason == "checksum"


# --- framing ------------------------------------------------------------------------------------


def test_framer_splits_on_cr_lf_and_crlf() -> None:
    f = LineFramer()
    assert f.feed(b"$A*00\r\n$B*00\n$C*00\r$D") == [b"$A*00", b"$B*00", b"$C*00"]
    assert f.feed(b"*00\r\n") == [b"$D*00"]
    assert f.bytes_dropped == 0 and f.lines_dropped == 0 and f.lines_out == 4


def test_framer_drops_bytes_before_dollar_and_restarts_on_dollar() -> None:
    f = LineFramer()
    assert f.feed(b"\x00\xffjunk$GPG$GNGGA*00\r\n") == [b"$GNGGA*00"]
    assert f.bytes_dropped == 6 + 4  # "\x00\xffjunk" + the cut "$GPG"
    assert f.lines_dropped == 1


def test_framer_enforces_max_length() -> None:
    f = LineFramer(max_len=20)
    out = f.feed(b"$" + b"A" * 50 + b"\r\n$OK*00\r\n")
    assert out == [b"$OK*00"]
    assert f.lines_dropped == 1 and f.bytes_dropped == 51
    # a line of exactly max_len is kept
    assert f.feed(b"$" + b"B" * 19 + b"\n") == [b"$" + b"B" * 19]


def test_framer_reset_drops_a_partial_line() -> None:
    f = LineFramer()
    f.feed(b"$GNGGA,1234")
    f.reset()
    assert f.feed(b"56*00\r\n$X*00\r\n") == [b"$X*00"]
    assert f.lines_dropped == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(1, 64), max_size=40))
def test_framer_never_raises_on_random_bytes(data: bytes, cuts: list[int]) -> None:
    f = LineFramer()
    i = 0
    out = []
    for c in cuts + [len(data)]:
        out += f.feed(data[i : i + c])
        i += c
    for line in out:
        assert line.startswith(b"$") and len(line) <= f.max_len
        assert b"\r" not in line and b"\n" not in line
        parse_sentence(line)  # never raises either


_VALID = [
    GOOD,
    CHECK,
    sentence("GNRMC,123519.00,A,4807.038,N,01131.000,E,1.000,45.0,230394,,,R,V"),
    sentence("GBHDT,274.07,T"),
    sentence("QZGST,123519.00,0.5,0.02,0.01,30.0,0.011,0.012,0.03"),
]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.binary(max_size=300), st.sampled_from(_VALID)), min_size=1, max_size=8),
    st.integers(1, 97),
)
def test_valid_sentences_in_garbage_come_out(pairs: list[tuple[bytes, bytes]], chunk: int) -> None:
    stream = b"".join(garbage + s + b"\r\n" for garbage, s in pairs)
    f = LineFramer()
    out: list[bytes] = []
    for i in range(0, len(stream), chunk):
        out += f.feed(stream[i : i + chunk])
    want = [s for _, s in pairs]
    # every sentence comes out whole and in order (garbage may add lines of its own, all rejected
    # unless the garbage happens to hold a valid sentence, which random bytes do not)
    it = iter(out)
    assert all(any(line == w for line in it) for w in want)
    parsed = [parse_sentence(line) for line in out]
    assert sum(not isinstance(p, Rejected) for p in parsed) == len(want)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(_VALID), st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), min_size=1, max_size=4))
def test_parse_never_raises_on_mutated_sentences(line: bytes, edits: list[tuple[int, int]]) -> None:
    b = bytearray(line)
    for pos, val in edits:
        b[pos % len(b)] = val
    result = parse_sentence(bytes(b))
    assert isinstance(result, (NmeaFix, NmeaHeading, NmeaVelocity, NmeaAccuracy, Rejected))
    if isinstance(result, Rejected):
        assert result.reason in REJECT_REASONS and "\n" not in result.detail
