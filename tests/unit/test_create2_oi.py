"""Create 2 Open Interface bytes: command frames byte for byte, the stream parser (spec example,
checksums, resynchronisation, property tests), the OI's command framing, encoder unwrapping."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.devices import create2_oi as oi
from fleet.errors import ConfigError

# ---------------------------------------------------------------- commands


def test_opcodes() -> None:
    assert (oi.START, oi.RESET, oi.STOP, oi.BAUD, oi.SAFE, oi.FULL) == (128, 7, 173, 129, 131, 132)
    assert (oi.DRIVE, oi.SENSORS, oi.DRIVE_DIRECT, oi.STREAM, oi.QUERY_LIST, oi.PAUSE_RESUME_STREAM) == (
        137, 142, 145, 148, 149, 150,
    )
    assert (oi.start(), oi.safe(), oi.full(), oi.stop(), oi.reset()) == (b"\x80", b"\x83", b"\x84", b"\xad", b"\x07")
    assert oi.pause_stream() == bytes([150, 0])
    assert oi.resume_stream() == bytes([150, 1])


def test_drive_spec_example() -> None:
    # the spec: velocity -200 mm/s, radius 500 mm -> 137 255 56 1 244
    assert oi.drive(-200, 500) == bytes([137, 255, 56, 1, 244])


def test_drive_special_radii_and_clamping() -> None:
    assert oi.drive(100, oi.RADIUS_STRAIGHT) == bytes([137, 0, 100, 0x80, 0x00])
    assert oi.drive(100, oi.RADIUS_STRAIGHT_ALT) == bytes([137, 0, 100, 0x7F, 0xFF])
    assert oi.drive(100, oi.RADIUS_SPIN_CW) == bytes([137, 0, 100, 0xFF, 0xFF])
    assert oi.drive(100, oi.RADIUS_SPIN_CCW) == bytes([137, 0, 100, 0x00, 0x01])
    assert oi.drive(900, 5000) == bytes([137, 0x01, 0xF4, 0x07, 0xD0])  # 500 mm/s, 2000 mm
    assert oi.drive(-900, -5000) == bytes([137, 0xFE, 0x0C, 0xF8, 0x30])  # -500, -2000


def test_drive_direct_bytes() -> None:
    # right first, high byte first
    assert oi.drive_direct(200, -200) == bytes([145, 0, 200, 255, 56])
    assert oi.drive_direct(0x0102, 0x01F3) == bytes([145, 1, 2, 1, 0xF3])
    assert oi.drive_direct(0, 0) == bytes([145, 0, 0, 0, 0])


def test_drive_direct_twos_complement() -> None:
    assert oi.drive_direct(-1, -500) == bytes([145, 0xFF, 0xFF, 0xFE, 0x0C])
    assert oi.drive_direct(-256, -255) == bytes([145, 0xFF, 0x00, 0xFF, 0x01])


def test_drive_direct_clamps_at_500() -> None:
    assert oi.drive_direct(501, -501) == oi.drive_direct(500, -500) == bytes([145, 1, 244, 254, 12])
    assert oi.drive_direct(1e9, -1e9) == bytes([145, 1, 244, 254, 12])
    assert oi.drive_direct(math.inf, -math.inf) == bytes([145, 1, 244, 254, 12])
    assert oi.drive_direct(math.nan, 199.6) == bytes([145, 0, 0, 0, 200])  # NaN is no command


@given(st.integers(-500, 500), st.integers(-500, 500))
def test_drive_direct_round_trips(right: int, left: int) -> None:
    frame = oi.drive_direct(right, left)
    assert len(frame) == 5 and frame[0] == 145
    assert int.from_bytes(frame[1:3], "big", signed=True) == right
    assert int.from_bytes(frame[3:5], "big", signed=True) == left


def test_stream_request() -> None:
    assert oi.stream([7, 43, 44]) == bytes([148, 3, 7, 43, 44])
    frame = oi.stream(oi.DRIVER_PACKETS)
    assert frame[:2] == bytes([148, len(oi.DRIVER_PACKETS)]) and frame[2:] == bytes(oi.DRIVER_PACKETS)


@pytest.mark.parametrize(
    "ids, match",
    [([], "at least one"), ([7, 99], r"ids\[1\]: unknown packet id 99"), ([0], "unknown packet id 0"),
     ([46] * 57, "exceeds the 172 bytes")],
)
def test_stream_request_rejects(ids: list[int], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        oi.stream(ids)


def test_packet_table() -> None:
    t = oi.PACKETS
    assert (t[7].size, t[7].signed) == (1, False)
    assert all(t[i].size == 1 for i in (9, 10, 11, 12, 21, 35))
    assert (t[22].size, t[22].signed) == (2, False)
    assert (t[23].size, t[23].signed) == (2, True)
    assert (t[25].size, t[26].size) == (2, 2)
    assert (t[43].size, t[43].signed, t[44].size, t[44].signed) == (2, True, 2, True)
    assert (t[29].size, t[13].size) == (2, 1)  # the spec's stream example
    # the driver's frame fits one 15 ms slot
    assert 3 + sum(1 + t[p].size for p in oi.DRIVER_PACKETS) <= oi.MAX_STREAM_FRAME


# ---------------------------------------------------------------- stream parser

SPEC_FRAME = bytes([19, 5, 29, 2, 25, 13, 0, 163])


def test_spec_stream_example() -> None:
    assert oi.encode_stream_frame([(29, 537), (13, 0)]) == SPEC_FRAME
    p = oi.StreamParser()
    frames = p.feed(SPEC_FRAME)
    assert [f.raw for f in frames] == [{29: 0x0219, 13: 0}]
    assert (p.frames_ok, p.frames_bad, p.bytes_skipped, p.pending) == (1, 0, 0, 0)


def _driver_frame(**over: int) -> tuple[bytes, dict[int, int]]:
    values = {7: 0, 9: 0, 10: 0, 11: 0, 12: 0, 21: 0, 22: 14400, 23: -300, 25: 2500, 26: 3000, 34: 0, 35: 2,
              43: -1234, 44: 30000}
    values.update({int(k[1:]): v for k, v in over.items()})
    return oi.encode_stream_frame(values.items()), values


def test_named_fields_decode() -> None:
    frame, values = _driver_frame(p7=oi.WHEEL_DROP_LEFT | oi.BUMP_RIGHT, p10=1, p35=1)
    (f,) = oi.StreamParser().feed(frame)
    assert f.raw == values
    assert (f.voltage_mv, f.current_ma, f.battery_charge_mah, f.battery_capacity_mah) == (14400, -300, 2500, 3000)
    assert (f.left_encoder_counts, f.right_encoder_counts, f.oi_mode, f.charging_state) == (-1234, 30000, 1, 0)
    assert f.wheel_drop and f.bump and f.cliff and f.cliff_front_left and not f.cliff_left
    assert not f.charger


def test_checksum_failure_is_counted_and_resynchronised() -> None:
    good, _ = _driver_frame()
    bad = bytearray(good)
    bad[10] ^= 0x01  # one flipped bit in the data
    p = oi.StreamParser()
    assert p.feed(bytes(bad)) == []
    assert p.frames_bad >= 1
    frames = p.feed(good)
    assert len(frames) == 1 and frames[0].raw[22] == 14400
    assert p.bytes_ok + p.bytes_skipped + p.pending == 2 * len(good)


def test_well_formed_checksum_but_bad_payload_is_rejected() -> None:
    # checksum right, but packet 99 is unknown
    body = bytes([19, 2, 99, 0])
    assert oi.StreamParser().feed(body + bytes([(-sum(body)) & 0xFF])) == []
    # checksum right, n = 4 but packet 29 (2 bytes) + 13 would need 5
    body = bytes([19, 4, 29, 2, 25, 13])
    p = oi.StreamParser()
    assert p.feed(body + bytes([(-sum(body)) & 0xFF])) == []
    assert p.frames_bad >= 1 and p.frames_ok == 0


def test_truncated_frame_then_good_frames() -> None:
    good, _ = _driver_frame()
    p = oi.StreamParser()
    frames = p.feed(good[:20] + good + good + good)
    assert len(frames) == 3
    assert p.frames_bad >= 1
    assert p.bytes_ok == 3 * len(good)


def test_garbage_with_headers_then_frames_resume() -> None:
    rng = random.Random(7)
    good, _ = _driver_frame()
    junk = bytes(rng.choice([19, rng.randrange(256)]) for _ in range(500))  # many fake headers
    p = oi.StreamParser()
    frames = p.feed(junk + good * 20)
    assert len(frames) >= 19  # a fake header may swallow the first good frame, never more here
    assert all(f.raw == frames[-1].raw for f in frames)
    assert p.frames_bad > 0 and p.bytes_skipped >= 400


def test_byte_by_byte_equals_whole() -> None:
    good, _ = _driver_frame()
    stream = b"\x00\x13\x05" + good + SPEC_FRAME + b"\xff" + good
    whole = oi.StreamParser().feed(stream)
    p = oi.StreamParser()
    single = [f for i in range(len(stream)) for f in p.feed(stream[i : i + 1])]
    assert single == whole and len(whole) == 3


@given(st.binary(max_size=2000), st.lists(st.integers(1, 64), max_size=40))
def test_random_bytes_never_raise_and_every_byte_is_accounted(data: bytes, cuts: list[int]) -> None:
    p = oi.StreamParser()
    i = 0
    for c in cuts + [len(data)]:
        for f in p.feed(data[i : i + c]):
            assert isinstance(f, oi.SensorFrame)
        i += c
    p.feed(data[i:])
    assert p.bytes_ok + p.bytes_skipped + p.pending == len(data)
    assert p.pending <= oi.MAX_STREAM_FRAME


_known = sorted(oi.PACKETS)
packet_values = st.sampled_from(_known).flatmap(
    lambda pid: st.tuples(st.just(pid), st.integers(oi.PACKETS[pid].lo, oi.PACKETS[pid].hi))
)
frames_st = st.lists(packet_values, min_size=1, max_size=12, unique_by=lambda pv: pv[0])
no_header = st.binary(max_size=40).map(lambda b: bytes(x for x in b if x != oi.STREAM_HEADER))


@given(st.lists(st.tuples(no_header, frames_st), min_size=1, max_size=15), no_header, st.integers(1, 50))
def test_valid_frames_with_garbage_interleaved_all_come_out(
    chunks: list[tuple[bytes, list[tuple[int, int]]]], tail: bytes, cut: int
) -> None:
    stream = bytearray()
    want = []
    for junk, pvs in chunks:
        stream += junk
        stream += oi.encode_stream_frame(pvs)
        want.append(dict(pvs))
    stream += tail
    p = oi.StreamParser()
    got = [f.raw for i in range(0, len(stream), cut) for f in p.feed(bytes(stream[i : i + cut]))]
    assert got == want
    assert p.frames_ok == len(want) and p.frames_bad == 0
    assert p.bytes_skipped == sum(len(j) for j, _ in chunks) + len(tail)


# ---------------------------------------------------------------- the OI's side: command framing


def test_a_command_waits_for_all_its_data_bytes() -> None:
    c = oi.CommandParser()
    assert c.feed(bytes([145, 0])) == []
    assert c.pending == 2
    assert c.feed(bytes([200, 255])) == []
    assert c.feed(bytes([56, 128])) == [(145, bytes([0, 200, 255, 56])), (128, b"")]
    assert c.pending == 0


def test_variable_length_commands_and_unknown_opcodes() -> None:
    c = oi.CommandParser()
    assert c.feed(bytes([148, 3, 7])) == []
    assert c.feed(bytes([43, 44, 0, 150, 0])) == [(148, bytes([3, 7, 43, 44])), (0, b""), (150, b"\x00")]
    assert c.unknown == 1
    song = bytes([140, 0, 2, 60, 32, 62, 32])
    assert c.feed(song[:4]) == []
    assert c.feed(song[4:]) == [(140, song[1:])]


@given(st.integers(-500, 500), st.integers(-500, 500), st.data())
def test_zero_padding_resynchronises_after_any_cut_frame(right: int, left: int, data: st.DataObject) -> None:
    """The driver's re-sync: whatever frame was cut after k bytes, the zeros complete it and the
    commands after them are read as sent."""
    frame = data.draw(st.sampled_from([oi.drive_direct(right, left), oi.stream(oi.DRIVER_PACKETS), oi.pause_stream()]))
    k = data.draw(st.integers(1, len(frame) - 1))
    after = oi.start() + oi.safe() + oi.drive_direct(0, 0)
    c = oi.CommandParser()
    cmds = c.feed(frame[:k] + bytes(oi.max_command_data_bytes()) + after)
    assert cmds[-3:] == [(128, b""), (131, b""), (145, bytes(4))]
    assert c.pending == 0


# ---------------------------------------------------------------- encoders


def test_encoder_wraps_forwards_and_backwards() -> None:
    e = oi.EncoderTracker()
    assert e.update(32760) == 0  # the first reading is the reference
    assert e.update(-32766) == 10  # 32760 -> 32767 -> -32768 -> -32766: +10
    assert e.update(32760) == 0  # and back: -10
    assert e.update(32700) == -60
    assert e.update(-32700) == -60 + 136  # forwards across the wrap again
    f = oi.EncoderTracker()
    f.update(0)
    assert f.update(65535) == -1  # raw ints are taken mod 2^16: 65535 is the reading -1


@given(st.integers(-32768, 32767), st.lists(st.integers(-32767, 32767), max_size=200))
def test_encoder_unwraps_any_walk(start: int, steps: list[int]) -> None:
    e = oi.EncoderTracker()
    e.update(start)
    total = 0
    for d in steps:
        total += d
        raw = ((start + total + 0x8000) & 0xFFFF) - 0x8000  # what packet 43 would say
        assert e.update(raw) == total


def test_encoder_metres_and_rebase() -> None:
    e = oi.EncoderTracker()
    assert e.m_per_count == pytest.approx(0.4446e-3, abs=5e-8)  # 72 mm wheel, 508.8 counts/rev
    e.update(100)
    e.update(1100)
    assert e.metres == pytest.approx(1000 * math.pi * 0.072 / 508.8)
    e.rebase()
    assert e.update(-20000) == 1000  # a reconnect: no jump
    assert e.update(-19990) == 1010
    other = oi.EncoderTracker(counts_per_rev=1000, wheel_diameter_m=0.1)
    assert other.m_per_count == pytest.approx(math.pi * 0.1 / 1000)


@pytest.mark.parametrize("kw", [{"counts_per_rev": 0}, {"wheel_diameter_m": -1.0}, {"counts_per_rev": math.nan}])
def test_encoder_bad_parameters(kw: dict[str, float]) -> None:
    with pytest.raises(ConfigError, match="encoder."):
        oi.EncoderTracker(**kw)
