"""The iRobot Create 2 Open Interface (spec dated 2016-08-10), as bytes: no port, no clock.

STYLE.md 4: this is the framing and parser layer of the Create 2 driver. Commands are built as
whole frames (an opcode and all of its data bytes: the OI waits for missing data bytes, so a frame
is only ever written whole); sensor packets are described by one table (id -> size, signedness);
a stream parser turns bytes into typed :class:`SensorFrame` values and never raises.

Wire facts used here (DEVICES.md):
- 16-bit values are two's complement, high byte first.
- Drive Direct 145: [right_hi][right_lo][left_hi][left_lo], each wheel -500..500 mm/s.
- Drive 137: [velocity_hi][velocity_lo][radius_hi][radius_lo]; velocity -500..500 mm/s, radius
  -2000..2000 mm, special radii 0x8000/0x7FFF (straight), -1 (spin clockwise), 1 (spin CCW).
- Stream 148 frames: [19][n][id1][data...][id2][data...][checksum], every byte of the frame summing
  to 0 mod 256; at 115200 baud one 15 ms slot holds at most 172 bytes.
- Encoder counts (43, 44) wrap around at 16 bits and count in the commanded direction; 508.8 counts
  per revolution of a 72 mm wheel.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import msgspec

from fleet.errors import ConfigError

# ------------------------------------------------------------------------------ opcodes

START = 128  #: -> Passive (from any mode)
RESET = 7  #: reboot, -> Off
STOP = 173  #: -> Off
BAUD = 129  #: [baud code]
SAFE = 131  #: -> Safe
FULL = 132  #: -> Full
DRIVE = 137  #: [v_hi][v_lo][r_hi][r_lo]
SENSORS = 142  #: [packet id]
DRIVE_DIRECT = 145  #: [right_hi][right_lo][left_hi][left_lo]
STREAM = 148  #: [n][id1]...[idn]
QUERY_LIST = 149  #: [n][id1]...[idn]
PAUSE_RESUME_STREAM = 150  #: [0 pause | 1 resume]

#: header byte of a stream frame
STREAM_HEADER = 19

#: the largest stream frame one 15 ms slot holds at 115200 baud (DEVICES.md)
MAX_STREAM_FRAME = 172
#: ... hence the largest n (header, n and checksum are the other 3 bytes)
MAX_STREAM_PAYLOAD = MAX_STREAM_FRAME - 3

#: the OI's limits on Drive / Drive Direct arguments
WHEEL_MAX_MMPS = 500
RADIUS_MAX_MM = 2000
RADIUS_STRAIGHT = 0x8000  #: "drive straight" (the spec also accepts 0x7FFF)
RADIUS_STRAIGHT_ALT = 0x7FFF
RADIUS_SPIN_CW = -1
RADIUS_SPIN_CCW = 1

#: OI modes (packet 35)
MODE_OFF, MODE_PASSIVE, MODE_SAFE, MODE_FULL = 0, 1, 2, 3
MODE_NAMES = {MODE_OFF: "off", MODE_PASSIVE: "passive", MODE_SAFE: "safe", MODE_FULL: "full"}

#: packet 7 bits
BUMP_RIGHT, BUMP_LEFT, WHEEL_DROP_RIGHT, WHEEL_DROP_LEFT = 0x01, 0x02, 0x04, 0x08

#: packet 34 bits (charging sources available)
SOURCE_INTERNAL_CHARGER, SOURCE_HOME_BASE = 0x01, 0x02

#: data bytes that follow each opcode the Create 2 OI knows (None: variable, see
#: :func:`command_data_bytes`). Opcodes not listed are ignored by the OI.
COMMAND_DATA_BYTES: dict[int, int | None] = {
    7: 0,  # Reset
    128: 0,  # Start
    129: 1,  # Baud
    131: 0,  # Safe
    132: 0,  # Full
    133: 0,  # Power
    134: 0,  # Spot
    135: 0,  # Clean
    136: 0,  # Max
    137: 4,  # Drive
    138: 1,  # Motors
    139: 3,  # LEDs
    140: None,  # Song: [song][len][note, duration] * len
    141: 1,  # Play
    142: 1,  # Sensors
    143: 0,  # Seek Dock
    144: 3,  # PWM Motors
    145: 4,  # Drive Direct
    146: 4,  # Drive PWM
    148: None,  # Stream: [n][ids]
    149: None,  # Query List: [n][ids]
    150: 1,  # Pause/Resume Stream
    162: 2,  # Scheduling LEDs
    163: 4,  # Digit LEDs Raw
    164: 4,  # Digit LEDs ASCII
    165: 1,  # Buttons
    167: 15,  # Schedule
    168: 3,  # Set Day/Time
    173: 0,  # Stop
}


# ------------------------------------------------------------------------------ packets


@dataclass(frozen=True, slots=True)
class PacketSpec:
    """One sensor packet: its id, name, data size in bytes and signedness (big-endian)."""

    id: int
    name: str
    size: int
    signed: bool = False

    def decode(self, data: bytes | bytearray | memoryview) -> int:
        return int.from_bytes(data, "big", signed=self.signed)

    def encode(self, value: int) -> bytes:
        """The packet's data bytes, the value clamped into the packet's range."""
        return min(max(int(value), self.lo), self.hi).to_bytes(self.size, "big", signed=self.signed)

    @property
    def lo(self) -> int:
        return -(1 << (8 * self.size - 1)) if self.signed else 0

    @property
    def hi(self) -> int:
        return (1 << (8 * self.size - 1)) - 1 if self.signed else (1 << (8 * self.size)) - 1


def _table(*rows: tuple[int, str, int, bool]) -> dict[int, PacketSpec]:
    return {r[0]: PacketSpec(*r) for r in rows}


#: every single (non-group) sensor packet of the Create 2 OI, 7..58
PACKETS: dict[int, PacketSpec] = _table(
    (7, "bumps_wheeldrops", 1, False),
    (8, "wall", 1, False),
    (9, "cliff_left", 1, False),
    (10, "cliff_front_left", 1, False),
    (11, "cliff_front_right", 1, False),
    (12, "cliff_right", 1, False),
    (13, "virtual_wall", 1, False),
    (14, "wheel_overcurrents", 1, False),
    (15, "dirt_detect", 1, False),
    (16, "unused_16", 1, False),
    (17, "ir_omni", 1, False),
    (18, "buttons", 1, False),
    (19, "distance_mm", 2, True),
    (20, "angle_deg", 2, True),
    (21, "charging_state", 1, False),
    (22, "voltage_mv", 2, False),
    (23, "current_ma", 2, True),
    (24, "temperature_c", 1, True),
    (25, "battery_charge_mah", 2, False),
    (26, "battery_capacity_mah", 2, False),
    (27, "wall_signal", 2, False),
    (28, "cliff_left_signal", 2, False),
    (29, "cliff_front_left_signal", 2, False),
    (30, "cliff_front_right_signal", 2, False),
    (31, "cliff_right_signal", 2, False),
    (32, "unused_32", 1, False),
    (33, "unused_33", 2, False),
    (34, "charging_sources", 1, False),
    (35, "oi_mode", 1, False),
    (36, "song_number", 1, False),
    (37, "song_playing", 1, False),
    (38, "stream_packets", 1, False),
    (39, "requested_velocity_mmps", 2, True),
    (40, "requested_radius_mm", 2, True),
    (41, "requested_right_mmps", 2, True),
    (42, "requested_left_mmps", 2, True),
    (43, "left_encoder_counts", 2, True),
    (44, "right_encoder_counts", 2, True),
    (45, "light_bumper", 1, False),
    (46, "light_bump_left_signal", 2, False),
    (47, "light_bump_front_left_signal", 2, False),
    (48, "light_bump_center_left_signal", 2, False),
    (49, "light_bump_center_right_signal", 2, False),
    (50, "light_bump_front_right_signal", 2, False),
    (51, "light_bump_right_signal", 2, False),
    (52, "ir_left", 1, False),
    (53, "ir_right", 1, False),
    (54, "left_motor_current_ma", 2, True),
    (55, "right_motor_current_ma", 2, True),
    (56, "main_brush_current_ma", 2, True),
    (57, "side_brush_current_ma", 2, True),
    (58, "stasis", 1, False),
)

#: what the driver streams: safety bits, battery, mode, encoders (37-byte frames)
DRIVER_PACKETS: tuple[int, ...] = (7, 9, 10, 11, 12, 21, 22, 23, 25, 26, 34, 35, 43, 44)


class SensorFrame(msgspec.Struct, frozen=True, kw_only=True):
    """One stream frame, decoded. A field is None when its packet was not in the frame;
    ``raw`` holds every packet's integer value by id (also those without a named field)."""

    raw: dict[int, int] = {}
    bumps_wheeldrops: int | None = None  # packet 7
    cliff_left: bool | None = None  # 9
    cliff_front_left: bool | None = None  # 10
    cliff_front_right: bool | None = None  # 11
    cliff_right: bool | None = None  # 12
    charging_state: int | None = None  # 21: 0 not charging .. 5 charging fault
    voltage_mv: int | None = None  # 22
    current_ma: int | None = None  # 23, signed (negative: discharging)
    temperature_c: int | None = None  # 24
    battery_charge_mah: int | None = None  # 25
    battery_capacity_mah: int | None = None  # 26
    charging_sources: int | None = None  # 34: bit0 internal charger, bit1 home base
    oi_mode: int | None = None  # 35: 0 off, 1 passive, 2 safe, 3 full
    left_encoder_counts: int | None = None  # 43, signed 16-bit, wraps
    right_encoder_counts: int | None = None  # 44

    @property
    def bump(self) -> bool:
        return bool((self.bumps_wheeldrops or 0) & (BUMP_LEFT | BUMP_RIGHT))

    @property
    def wheel_drop(self) -> bool:
        return bool((self.bumps_wheeldrops or 0) & (WHEEL_DROP_LEFT | WHEEL_DROP_RIGHT))

    @property
    def cliff(self) -> bool:
        return bool(self.cliff_left or self.cliff_front_left or self.cliff_front_right or self.cliff_right)

    @property
    def charger(self) -> bool:
        """A charging source is present (a powered charger sends Safe back to Passive)."""
        return bool(self.charging_sources)


#: packet id -> (field of SensorFrame, conversion)
_FIELDS: dict[int, tuple[str, type]] = {
    7: ("bumps_wheeldrops", int),
    9: ("cliff_left", bool),
    10: ("cliff_front_left", bool),
    11: ("cliff_front_right", bool),
    12: ("cliff_right", bool),
    21: ("charging_state", int),
    22: ("voltage_mv", int),
    23: ("current_ma", int),
    24: ("temperature_c", int),
    25: ("battery_charge_mah", int),
    26: ("battery_capacity_mah", int),
    34: ("charging_sources", int),
    35: ("oi_mode", int),
    43: ("left_encoder_counts", int),
    44: ("right_encoder_counts", int),
}


def frame_from_values(values: dict[int, int]) -> SensorFrame:
    """The typed frame for raw packet values by id."""
    kw = {}
    for pid, value in values.items():
        field = _FIELDS.get(pid)
        if field is not None:
            kw[field[0]] = field[1](value)
    return SensorFrame(raw=values, **kw)


# ------------------------------------------------------------------------------ commands

_S16 = struct.Struct(">h")
_U16 = struct.Struct(">H")


def _mm(value: float, limit: int) -> int:
    """A speed or radius in whole mm, clamped into +-limit; NaN is 0 (never a command)."""
    if value != value:  # NaN
        return 0
    if math.isinf(value):
        return limit if value > 0 else -limit
    return min(max(int(round(value)), -limit), limit)


def drive_direct(right_mmps: float, left_mmps: float) -> bytes:
    """Drive Direct 145: right wheel first, each clamped to +-500 mm/s, 16-bit two's complement."""
    return bytes((DRIVE_DIRECT,)) + _S16.pack(_mm(right_mmps, WHEEL_MAX_MMPS)) + _S16.pack(
        _mm(left_mmps, WHEEL_MAX_MMPS)
    )


def drive(velocity_mmps: float, radius_mm: float) -> bytes:
    """Drive 137: velocity clamped to +-500 mm/s, radius to +-2000 mm (the special radii
    RADIUS_STRAIGHT / RADIUS_STRAIGHT_ALT pass unchanged). Spec: drive(-200, 500) -> 137 255 56 1 244."""
    if radius_mm in (RADIUS_STRAIGHT, RADIUS_STRAIGHT_ALT):
        radius = _U16.pack(int(radius_mm))
    else:
        radius = _S16.pack(_mm(radius_mm, RADIUS_MAX_MM))
    return bytes((DRIVE,)) + _S16.pack(_mm(velocity_mmps, WHEEL_MAX_MMPS)) + radius


def check_stream_ids(ids: Sequence[int], packets: Mapping[int, PacketSpec] = PACKETS) -> None:
    """Raise ConfigError unless ids are known single packets whose frame fits one 15 ms slot."""
    if not ids:
        raise ConfigError("stream ids: expected at least one packet id")
    for i, pid in enumerate(ids):
        if isinstance(pid, bool) or not isinstance(pid, int) or pid not in packets:
            raise ConfigError(f"stream ids[{i}]: unknown packet id {pid!r}")
    size = 3 + len(ids) + sum(packets[p].size for p in ids)
    if size > MAX_STREAM_FRAME:
        raise ConfigError(f"stream ids: a {size}-byte frame exceeds the {MAX_STREAM_FRAME} bytes of a 15 ms slot")


def stream(ids: Sequence[int]) -> bytes:
    """Stream 148: [148][n][ids...]; the OI then sends one frame of these packets every 15 ms."""
    check_stream_ids(ids)
    return bytes((STREAM, len(ids), *ids))


def query_list(ids: Sequence[int]) -> bytes:
    """Query List 149: [149][n][ids...]; the OI answers once with the packets' data, no framing."""
    check_stream_ids(ids)
    return bytes((QUERY_LIST, len(ids), *ids))


def sensors(packet_id: int) -> bytes:
    if packet_id not in PACKETS:
        raise ConfigError(f"sensors: unknown packet id {packet_id!r}")
    return bytes((SENSORS, packet_id))


def pause_stream() -> bytes:
    return bytes((PAUSE_RESUME_STREAM, 0))


def resume_stream() -> bytes:
    return bytes((PAUSE_RESUME_STREAM, 1))


def start() -> bytes:
    return bytes((START,))


def safe() -> bytes:
    return bytes((SAFE,))


def full() -> bytes:
    return bytes((FULL,))


def stop() -> bytes:
    return bytes((STOP,))


def reset() -> bytes:
    return bytes((RESET,))


def max_command_data_bytes(stream_ids: Sequence[int] = DRIVER_PACKETS) -> int:
    """The most data bytes the OI can be left waiting for by a frame the driver sends (a cut
    Stream request: n and its ids; Drive Direct has 4). Writing this many zeros completes any
    cut frame: the zeros that are not data are opcode 0, which the OI ignores."""
    return max(4, 1 + len(stream_ids))


def encode_stream_frame(values: Iterable[tuple[int, int]], packets: Mapping[int, PacketSpec] = PACKETS) -> bytes:
    """A whole stream frame [19][n][id][data]...[checksum] for (packet id, value) pairs."""
    body = bytearray()
    for pid, value in values:
        body.append(pid)
        body += packets[pid].encode(value)
    frame = bytearray((STREAM_HEADER, len(body)))
    frame += body
    frame.append((-sum(frame)) & 0xFF)  # every byte of the frame sums to 0 mod 256
    return bytes(frame)


# ------------------------------------------------------------------------------ parsers


class StreamParser:
    """Stream frames out of a byte stream that may hold anything.

    A frame is accepted when its bytes sum to 0 mod 256 and its payload is a well-formed sequence
    of known packets filling exactly n bytes. On any error one byte is discarded and the parser
    resynchronises on the next header (19). Never raises. Counters: ``frames_ok`` (and their
    ``bytes_ok``), ``frames_bad`` (a header whose frame did not check), ``bytes_skipped`` (every
    byte that was not part of a good frame); ``pending`` bytes wait for the rest of a frame, so
    every byte fed is in exactly one of bytes_ok, bytes_skipped, pending.
    """

    def __init__(self, packets: Mapping[int, PacketSpec] = PACKETS, max_payload: int = MAX_STREAM_PAYLOAD) -> None:
        self._specs = dict(packets)
        self._sizes = {pid: spec.size for pid, spec in packets.items()}
        self._max_payload = max_payload
        self._buf = bytearray()
        self.frames_ok = 0
        self.bytes_ok = 0
        self.frames_bad = 0
        self.bytes_skipped = 0

    @property
    def pending(self) -> int:
        return len(self._buf)

    def clear(self) -> None:
        """Drop a partial frame (the bytes came from a port that is gone); counted as skipped."""
        self.bytes_skipped += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[SensorFrame]:
        buf = self._buf
        buf += data
        out: list[SensorFrame] = []
        pos = 0
        size = len(buf)
        while True:
            start = buf.find(STREAM_HEADER, pos)
            if start < 0:
                self.bytes_skipped += size - pos
                pos = size
                break
            self.bytes_skipped += start - pos
            pos = start
            if size - pos < 2:
                break
            n = buf[pos + 1]
            if n < 2 or n > self._max_payload:
                pos = self._reject(pos)
                continue
            end = pos + n + 3
            if end > size:
                # incomplete: wait, unless what we already have cannot be a frame's start
                if not self._prefix_ok(buf, pos + 2, size, pos + 2 + n):
                    pos = self._reject(pos)
                    continue
                break
            if sum(memoryview(buf)[pos:end]) & 0xFF:
                pos = self._reject(pos)
                continue
            values = self._values(buf, pos + 2, pos + 2 + n)
            if values is None:
                pos = self._reject(pos)
                continue
            out.append(frame_from_values(values))
            self.frames_ok += 1
            self.bytes_ok += end - pos
            pos = end
        del buf[:pos]
        return out

    def _reject(self, pos: int) -> int:
        self.frames_bad += 1
        self.bytes_skipped += 1
        return pos + 1

    def _prefix_ok(self, buf: bytearray, i: int, avail: int, end: int) -> bool:
        """Whether the ids in buf[i:avail], the start of a payload ending at end, are well formed."""
        sizes = self._sizes
        while i < avail:
            sz = sizes.get(buf[i])
            if sz is None or i + 1 + sz > end:
                return False
            i += 1 + sz
        return True

    def _values(self, buf: bytearray, i: int, end: int) -> dict[int, int] | None:
        specs = self._specs
        values: dict[int, int] = {}
        while i < end:
            spec = specs.get(buf[i])
            if spec is None:
                return None
            j = i + 1 + spec.size
            if j > end:
                return None
            values[spec.id] = int.from_bytes(buf[i + 1 : j], "big", signed=spec.signed)
            i = j
        return values


class CommandParser:
    """Whole OI commands (opcode, data bytes) out of the host's byte stream: what the robot's
    side of the OI does. A command is only complete once all its data bytes arrived; opcodes the
    OI does not know are returned with no data (the OI ignores them) and counted in ``unknown``."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.unknown = 0

    @property
    def pending(self) -> int:
        """Bytes of a command still waiting for the rest of its data."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[int, bytes]]:
        buf = self._buf
        buf += data
        out: list[tuple[int, bytes]] = []
        pos = 0
        while pos < len(buf):
            op = buf[pos]
            if op not in COMMAND_DATA_BYTES:
                self.unknown += 1
                out.append((op, b""))
                pos += 1
                continue
            need = command_data_bytes(op, buf, pos)
            if need is None or pos + 1 + need > len(buf):
                break
            out.append((op, bytes(buf[pos + 1 : pos + 1 + need])))
            pos += 1 + need
        del buf[:pos]
        return out


def command_data_bytes(op: int, buf: bytes | bytearray, pos: int = 0) -> int | None:
    """Data bytes of the command whose opcode is buf[pos]; None while its length is not known yet."""
    fixed = COMMAND_DATA_BYTES[op]
    if fixed is not None:
        return fixed
    if op in (STREAM, QUERY_LIST):  # [n][ids]
        return None if len(buf) < pos + 2 else 1 + buf[pos + 1]
    # Song 140: [song number][length][note, duration] * length
    return None if len(buf) < pos + 3 else 2 + 2 * buf[pos + 2]


# ------------------------------------------------------------------------------ encoders


class EncoderTracker:
    """Unwraps successive 16-bit encoder counts into a cumulative count (wrap-around both ways).

    Successive readings must differ by less than half the counter (32768 counts, ~14.6 m at
    0.4446 mm/count): at 0.5 m/s and 15 ms per frame they differ by ~17. ``rebase()`` forgets
    the last reading (after a reconnect, a reboot): the next one continues the cumulative count
    without a jump.
    """

    def __init__(self, counts_per_rev: float = 508.8, wheel_diameter_m: float = 0.072) -> None:
        for name, value in (("counts_per_rev", counts_per_rev), ("wheel_diameter_m", wheel_diameter_m)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0.0
            ):
                raise ConfigError(f"encoder.{name}: expected a finite number > 0, got {value!r}")
        self.counts_per_rev = float(counts_per_rev)
        self.wheel_diameter_m = float(wheel_diameter_m)
        #: metres of wheel travel per count: pi d / counts per revolution (0.4446 mm by default)
        self.m_per_count = math.pi * self.wheel_diameter_m / self.counts_per_rev
        self.counts = 0
        self._last: int | None = None

    def update(self, raw: int) -> int:
        """Take one reading (any int; its low 16 bits are the counter); the cumulative count."""
        raw &= 0xFFFF
        if self._last is not None:
            self.counts += ((raw - self._last + 0x8000) & 0xFFFF) - 0x8000  # shortest way round
        self._last = raw
        return self.counts

    def rebase(self) -> None:
        self._last = None

    @property
    def metres(self) -> float:
        return self.counts * self.m_per_count
