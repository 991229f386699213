"""Recording a fleet's messages as MCAP (the file Foxglove Studio opens), and reading it back.

No Zenoh here: :class:`Recorder` takes ``(key, payload bytes, times)`` from whoever subscribes
(``agents/record_cmd.py``) and :func:`read_recording` gives per-robot series for plots and tests.

File layout
-----------
- One MCAP channel per key expression: topic = the key (``tcr/<fleet>/robot/<id>/pose``),
  ``message_encoding="json"``, schema encoding ``"jsonschema"``. Each message is the payload
  decoded by the project's codec (:mod:`protocols.codec`, the type chosen by the key's kind) and
  re-encoded as JSON by msgspec, so it carries exactly the fields of the Struct (tagged unions
  with their ``type`` / ``kind`` tag).
- Schemas (:func:`json_schema`) come from the msgspec Structs, with every ``$ref`` inlined (the
  messages are not recursive), so a consumer needs no reference resolution; the Python-only
  regex anchors ``\\A``/``\\Z`` of the id pattern become ``^``/``$`` (ECMA-262).
- Liveliness (membership) events are written to ``tcr/<fleet>/alive/<id>`` as
  :class:`Membership` (``{"robot_id", "alive"}``).
- A payload that does not decode is never fatal and never dropped silently: it is counted by key
  (:attr:`Recorder.rejected`, with the codec's one-line reason in :attr:`Recorder.last_error`)
  and written as a :class:`Rejected` record (the reason, the size and the bytes in base64, up to
  the codec's 64 KiB cap) to the topic ``rejected/<key>``, which never collides with a real key
  (those start with ``tcr/``). A key the runtime does not publish on is rejected the same way.
- ``log_time`` is the caller's receive time (``tcr record``: the wall clock, read on a monotonic
  base so it never steps); ``publish_time`` is what the caller gives (``tcr record``: the Zenoh
  timestamp a router adds, else the receive time). Both are nanoseconds since the Unix epoch.
- File metadata ``tcr`` (fleet, schema version, writer) at the start and ``tcr.summary``
  (messages per topic, rejected per key) at :meth:`Recorder.close`.

What survives what
------------------
:meth:`Recorder.close` (``tcr record`` on SIGINT/SIGTERM or ``--seconds``) finishes the file:
data end, summary (schemas, channels, statistics), chunk and message indexes, footer. Messages go
into zstd chunks that are completed and handed to the OS at least every ``flush_every_s`` of log
time (1 s by default) and whenever a chunk reaches ``chunk_size``. So after SIGKILL (or a crash)
the file holds the header and every completed chunk, i.e. everything up to at most
``flush_every_s`` (plus what was still queued) before the end, but no summary and no footer.
:func:`read_recording` reads such a file through to its last whole record (``complete=False``);
:func:`recover_recording` writes a finished, indexed copy. The page cache is not fsync'ed: the
prefix survives the recorder's death, not a power cut.

A Recorder is not thread-safe: one writer thread calls it.
"""

from __future__ import annotations

import base64
import io
import json
import re
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import IO, Any

import msgspec
import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from fleet.errors import TcrError
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

__all__ = [
    "KIND_TYPES",
    "SCHEMA_NAMES",
    "Membership",
    "Rejected",
    "json_schema",
    "schemas",
    "classify_key",
    "rejected_topic",
    "Recorder",
    "PoseSeries",
    "Recording",
    "read_recording",
    "recover_recording",
    "wall_clock_ns",
]

JSON_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"


class Membership(msgspec.Struct, frozen=True, kw_only=True):
    """A liveliness event of the fleet: ``robot_id``'s token appeared (``alive=True``) or went
    away (``alive=False``: the agent left or its process died). Recorded on
    ``tcr/<fleet>/alive/<id>``; not a wire message (liveliness tokens carry no payload)."""

    robot_id: str
    alive: bool


class Rejected(msgspec.Struct, frozen=True, kw_only=True):
    """A payload the codec refused on ``key``: the one-line ``error``, the payload's ``size`` in
    bytes and the payload itself in base64 (``payload_b64``, at most the codec's 64 KiB cap of
    it: ``truncated`` says whether bytes were left out)."""

    key: str
    error: str
    size: int
    payload_b64: str
    truncated: bool = False


#: the message type on each kind of key (the kinds :func:`classify_key` returns)
KIND_TYPES: dict[str, Any] = {
    "pose": m.Pose,
    "status": m.Status,
    "cmd": m.Command,
    "estop": m.EStop,
    "clock": m.ClockTick,
    "step_done": m.StepDone,
    "membership": Membership,
    "rejected": Rejected,
}

#: MCAP schema names, by kind
SCHEMA_NAMES: dict[str, str] = {
    "pose": "tcr.Pose",
    "status": "tcr.Status",
    "cmd": "tcr.Command",
    "estop": "tcr.EStop",
    "clock": "tcr.ClockTick",
    "step_done": "tcr.StepDone",
    "membership": "tcr.Membership",
    "rejected": "tcr.Rejected",
}

_WIRE_KINDS = ("pose", "status", "cmd", "estop", "clock", "step_done")
_REJECTED_PREFIX = "rejected/"


# ------------------------------------------------------------------------------------ schemas


def _inline(node: Any, defs: dict[str, Any], stack: tuple[str, ...]) -> Any:
    """``node`` with every ``{"$ref": "#/$defs/X"}`` replaced by (a copy of) X, OpenAPI's
    ``discriminator`` dropped (its mapping points into ``$defs``) and Python regex anchors
    turned into ECMA-262 ones."""
    if isinstance(node, list):
        return [_inline(v, defs, stack) for v in node]
    if not isinstance(node, dict):
        return node
    out: dict[str, Any] = {}
    ref = node.get("$ref")
    if isinstance(ref, str):
        name = ref.removeprefix("#/$defs/")
        if name in stack:
            raise TypeError(f"recursive schema {' -> '.join((*stack, name))}: cannot inline")
        out.update(_inline(defs[name], defs, (*stack, name)))
    for k, v in node.items():
        if k in ("$ref", "discriminator", "$defs"):
            continue
        if k == "pattern" and isinstance(v, str):
            v = re.sub(r"^\\A", "^", v)
            v = re.sub(r"\\Z$", "$", v)
            out[k] = v
        elif k in ("properties", "$defs"):
            out[k] = {name: _inline(sub, defs, stack) for name, sub in v.items()}
        else:
            out[k] = _inline(v, defs, stack)
    return out


def _merge_variants(variants: list[dict[str, Any]]) -> tuple[dict[str, Any], list[str]]:
    """Properties of every object variant of a union, and the fields all of them require."""
    props: dict[str, list[Any]] = {}
    for var in variants:
        for name, sub in var.get("properties", {}).items():
            seen = props.setdefault(name, [])
            if sub not in seen:
                seen.append(sub)
    merged: dict[str, Any] = {}
    for name, subs in props.items():
        if len(subs) == 1:
            merged[name] = subs[0]
        elif all(set(s) == {"enum"} for s in subs):  # a union's tag: one value per variant
            merged[name] = {"enum": [v for s in subs for v in s["enum"]]}
        else:
            merged[name] = {"anyOf": subs}
    required = [r for r in variants[0].get("required", []) if all(r in v.get("required", []) for v in variants)]
    return merged, required


def json_schema(tp: Any, name: str | None = None) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) of a msgspec Struct or a tagged union of them.

    Derived with :func:`msgspec.json.schema`, references inlined. A union (``Command``) becomes
    an object schema whose ``properties`` are the variants' fields merged (the tag an ``enum`` of
    every tag) and whose ``anyOf`` keeps each variant exact, so it both validates strictly and
    lists every field for a viewer that reads ``properties`` (Foxglove's message path lookup).
    """
    raw = msgspec.json.schema(tp)
    defs = raw.get("$defs", {})
    body = _inline(raw, defs, ())
    if "anyOf" in body and all(v.get("type") == "object" for v in body["anyOf"]):
        props, required = _merge_variants(body["anyOf"])
        body = {"type": "object", "properties": props, "required": required, "anyOf": body["anyOf"]}
        tag = next((n for n, sub in props.items() if set(sub) == {"enum"} and n in required), None)
        body["description"] = "One of " + ", ".join(str(v.get("title", "?")) for v in body["anyOf"]) + (
            f", told apart by the tag field {tag!r}." if tag else ".")
    title = name or body.get("title") or codec.message_name(tp)
    return {"$schema": JSON_SCHEMA_DRAFT, **body, "title": title}


_SCHEMA_CACHE: dict[str, dict[str, Any]] = {}


def schemas() -> dict[str, dict[str, Any]]:
    """The JSON Schema of every kind a recording holds (:data:`KIND_TYPES`), by kind."""
    if not _SCHEMA_CACHE:
        for kind, tp in KIND_TYPES.items():
            _SCHEMA_CACHE[kind] = json_schema(tp, SCHEMA_NAMES[kind])
    return {k: dict(v) for k, v in _SCHEMA_CACHE.items()}


# ------------------------------------------------------------------------------------ keys


def classify_key(key: str, fleet: str | None = None) -> tuple[str, str | None]:
    """``(kind, robot_id or None)`` of a key of the runtime (kinds of :data:`KIND_TYPES`, the
    liveliness key ``tcr/<fleet>/alive/<id>`` being ``"membership"``). ``ProtocolError`` (one
    line) for any other key, or for a key of another fleet than ``fleet``."""
    if not isinstance(key, str):
        raise ProtocolError(f"key {key!r}: expected str")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != keys.ROOT:
        raise ProtocolError(f"key {key[:80]!r}: not a key of the runtime (tcr/<fleet>/...)")
    keys.validate_id("fleet name", parts[1])
    if fleet is not None and parts[1] != fleet:
        raise ProtocolError(f"key {key[:80]!r}: fleet {parts[1]!r}, recording fleet {fleet!r}")
    rest = parts[2:]
    if rest[0] == "robot":
        _, rid, leaf = keys.parse_robot_key(key)
        return leaf, rid
    if rest == ["estop"]:
        return "estop", None
    if rest == ["clock"]:
        return "clock", None
    if rest[0] == "clock":
        return "step_done", keys.parse_step_done_key(key)[1]
    if rest[0] == "alive":
        return "membership", keys.parse_alive_key(key)[1]
    raise ProtocolError(f"key {key[:80]!r}: the runtime publishes no message on it")


def rejected_topic(key: str) -> str:
    """The topic of the payloads refused on ``key``."""
    return _REJECTED_PREFIX + key


def wall_clock_ns() -> Callable[[], int]:
    """A clock of nanoseconds since the Unix epoch that never steps: the wall clock read once,
    advanced by the monotonic clock (what ``tcr record`` stamps ``log_time`` with)."""
    wall0, mono0 = time.time_ns(), time.monotonic_ns()
    return lambda: wall0 + (time.monotonic_ns() - mono0)


# ------------------------------------------------------------------------------------ writing

_JSON = msgspec.json.Encoder()
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class Recorder:
    """Write a fleet's messages to the MCAP file ``path`` (created or truncated).

    ``write(key, payload, log_time_ns, publish_time_ns)`` for published samples,
    ``write_membership(key, alive, log_time_ns)`` for liveliness events; ``close()`` (or the
    ``with`` block's end) finishes the file. ``fleet``: refuse keys of other fleets.
    ``flush_every_s``: complete the current chunk and hand it to the OS when the log time has
    advanced this much since the last flush (None: only at ``chunk_size``); see the module doc
    for what a killed recorder leaves. Raises :class:`~fleet.errors.TcrError` (one line) if the
    file cannot be created, :class:`~protocols.errors.ProtocolError` for a bad fleet name.

    Counters: ``counts`` (messages written, by topic), ``rejected`` (payloads refused, by key),
    ``last_error`` (the last reason, by key), ``written`` (total).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        fleet: str | None = None,
        flush_every_s: float | None = 1.0,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        metadata: dict[str, str] | None = None,
    ) -> None:
        if fleet is not None:
            keys.validate_id("fleet name", fleet)
        if compression not in _COMPRESSION:
            raise TcrError(f"compression: expected one of {', '.join(_COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        self.fleet = fleet
        self._flush_every_ns = None if flush_every_s is None else max(0, int(flush_every_s * 1e9))
        try:
            self._fh: IO[bytes] = open(self.path, "wb")
        except OSError as err:
            raise TcrError(f"{self.path}: cannot write: {err.strerror or err}") from err
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._w.start(profile="", library=f"tcr-fleet; {LIBRARY_IDENTIFIER}")
        meta = {"schema_version": str(codec.SCHEMA_VERSION), "fleet": fleet or "", "writer": "agents.recording"}
        meta.update(metadata or {})
        self._w.add_metadata("tcr", meta)
        self._fh.flush()  # the header is on disk at once: even an instant kill leaves an MCAP
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.last_error: dict[str, str] = {}
        self.written = 0
        self.closed = False
        self._decoders = {k: codec.Decoder(KIND_TYPES[k]) for k in _WIRE_KINDS}
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._last_flush_ns: int | None = None
        self._kinds: dict[str, tuple[str, str | None]] = {}

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ---------------------------------------------------------------- input
    def write(self, key: str, payload: bytes | bytearray | memoryview, log_time_ns: int, publish_time_ns: int | None = None) -> bool:
        """Record one published sample; True if it decoded (written to the key's channel), False
        if it was rejected (counted, written to ``rejected/<key>``). Never raises on bad bytes
        or keys; raises OSError if the file cannot be written."""
        try:
            kind, rid = self._classify(key)
            if kind == "membership":
                raise ProtocolError(f"key {key!r}: a liveliness key carries no message (write_membership)")
            msg = self._decoders[kind].decode(payload)
            owner = getattr(msg, "robot_id", None)
            if rid is not None and owner is not None and owner != rid:
                raise ProtocolError(f"{codec.message_name(type(msg))}.robot_id: {owner!r} on the key of robot {rid!r}")
        except ProtocolError as err:
            self._reject(key, str(err), payload, log_time_ns, publish_time_ns)
            return False
        seq = msg.seq & 0xFFFFFFFF if isinstance(msg, m.Pose) else 0
        self._add(key, kind, _JSON.encode(msg), log_time_ns, publish_time_ns, seq)
        return True

    def write_membership(self, key: str, alive: bool, log_time_ns: int, publish_time_ns: int | None = None) -> bool:
        """Record a liveliness event on ``tcr/<fleet>/alive/<id>`` (PUT: alive, DELETE: gone)."""
        try:
            kind, rid = self._classify(key)
            if kind != "membership" or rid is None:
                raise ProtocolError(f"key {key!r}: not a liveliness key (tcr/<fleet>/alive/<id>)")
        except ProtocolError as err:
            self._reject(key, str(err), b"", log_time_ns, publish_time_ns)
            return False
        self._add(key, kind, _JSON.encode(Membership(robot_id=rid, alive=bool(alive))), log_time_ns, publish_time_ns, 0)
        return True

    def flush(self) -> None:
        """Complete the chunk in progress and hand everything to the OS."""
        if not self.closed:
            self._w.flush()

    def flush_if_due(self, now_ns: int) -> bool:
        """Flush if ``flush_every_s`` of log time passed since the last flush (for an idle
        writer thread: no message means no automatic flush). True if it flushed."""
        if self.closed or self._flush_every_ns is None or self._last_flush_ns is None:
            return False
        if now_ns - self._last_flush_ns >= self._flush_every_ns:
            self._w.flush()
            self._last_flush_ns = now_ns
            return True
        return False

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._w.add_metadata("tcr.summary", {
                "messages": json.dumps(dict(sorted(self.counts.items()))),
                "rejected": json.dumps(dict(sorted(self.rejected.items()))),
            })
            self._w.finish()
        finally:
            self._fh.close()

    # ---------------------------------------------------------------- internals
    def _classify(self, key: Any) -> tuple[str, str | None]:
        """classify_key, remembered for the (few) keys a fleet publishes on."""
        hit = self._kinds.get(key) if isinstance(key, str) else None
        if hit is None:
            hit = classify_key(key, self.fleet)  # raises ProtocolError: not remembered
            if len(self._kinds) < 10_000:
                self._kinds[key] = hit
        return hit

    def _reject(self, key: Any, error: str, payload: Any, log_ns: int, pub_ns: int | None) -> None:
        key = key if isinstance(key, str) else repr(key)
        self.rejected[key] += 1
        self.last_error[key] = error
        try:
            raw = bytes(payload)
        except TypeError:
            raw = b""
        keep = raw[: codec.MAX_PAYLOAD_BYTES]
        rec = Rejected(key=key, error=error, size=len(raw), payload_b64=base64.b64encode(keep).decode("ascii"),
                       truncated=len(keep) < len(raw))
        self._add(rejected_topic(key), "rejected", _JSON.encode(rec), log_ns, pub_ns, 0)

    def _schema_id(self, kind: str) -> int:
        sid = self._schema_ids.get(kind)
        if sid is None:
            data = json.dumps(schemas()[kind], separators=(",", ":")).encode()
            sid = self._schema_ids[kind] = self._w.register_schema(SCHEMA_NAMES[kind], "jsonschema", data)
        return sid

    def _add(self, topic: str, kind: str, data: bytes, log_ns: int, pub_ns: int | None, seq: int) -> None:
        if self.closed:
            raise TcrError(f"{self.path}: the recording is closed")
        ch = self._channel_ids.get(topic)
        if ch is None:
            meta = {"kind": kind}
            ch = self._channel_ids[topic] = self._w.register_channel(topic, "json", self._schema_id(kind), meta)
        log_ns = int(log_ns)
        self._w.add_message(ch, log_time=log_ns, data=data, publish_time=int(pub_ns if pub_ns is not None else log_ns), sequence=seq)
        self.counts[topic] += 1
        self.written += 1
        if self._last_flush_ns is None:
            self._last_flush_ns = log_ns
        elif self._flush_every_ns is not None and log_ns - self._last_flush_ns >= self._flush_every_ns:
            self._w.flush()
            self._last_flush_ns = log_ns


# ------------------------------------------------------------------------------------ reading


@dataclass
class PoseSeries:
    """One robot's recorded poses in arrival order: ``t_s`` is the log time in seconds from the
    recording's first message; the rest are the Pose fields (``stamp_ns`` the sender's
    monotonic clock)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    seq: np.ndarray
    stamp_ns: np.ndarray
    tick: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class Recording:
    """What :func:`read_recording` found. Times ``t`` are log times in seconds from ``start_ns``
    (the first message's log time, ns since the Unix epoch).

    ``complete`` is False for a file without its footer (a recorder that was killed): then
    everything up to the last whole record was read. ``counts``: messages by topic;
    ``rejected``: refused payloads by key (from the ``rejected/<key>`` topics);
    ``rejected_records``: those records; ``undecodable``: messages of the file that did not
    decode back into their type (0 for a file this module wrote)."""

    path: Path
    start_ns: int
    complete: bool
    poses: dict[str, PoseSeries]
    statuses: dict[str, list[tuple[float, m.Status]]]
    commands: dict[str, list[tuple[float, Any]]]
    estops: list[tuple[float, m.EStop]]
    clock_ticks: list[tuple[float, m.ClockTick]]
    steps_done: dict[str, list[tuple[float, m.StepDone]]]
    membership: list[tuple[float, str, bool]]
    counts: dict[str, int]
    rejected: dict[str, int]
    rejected_records: list[tuple[float, Rejected]]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    undecodable: int = 0

    @property
    def fleet(self) -> str | None:
        return self.metadata.get("tcr", {}).get("fleet") or None

    @property
    def robots(self) -> list[str]:
        return sorted(set(self.poses) | set(self.statuses) | set(self.commands))


_JSON_DECODERS: dict[str, msgspec.json.Decoder[Any]] = {}


_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_OPCODE = 0x02


def _whole_prefix(fh: IO[bytes]) -> tuple[int, bool]:
    """(bytes in whole records from the start, whether the footer and closing magic are there).

    Walks the record framing (opcode u8, length u64) without parsing: the tail of a killed
    recorder's file is a cut record, which the mcap reader would misread (a short read), so it
    is only ever given whole records."""
    fh.seek(0, 2)
    size = fh.tell()
    fh.seek(0)
    if fh.read(8) != _MAGIC:
        return 0, False
    pos = 8
    while pos + 9 <= size:
        fh.seek(pos)
        head = fh.read(9)
        opcode, length = head[0], int.from_bytes(head[1:], "little")
        end = pos + 9 + length
        if end > size:
            break
        pos = end
        if opcode == _FOOTER_OPCODE:
            fh.seek(pos)
            done = fh.read(8) == _MAGIC
            return (pos + 8 if done else pos), done
    return pos, False


class _Prefix(io.RawIOBase):
    """The first ``end`` bytes of a file, as a stream."""

    def __init__(self, fh: IO[bytes], end: int) -> None:
        self._fh, self._end = fh, end
        fh.seek(0)

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        left = self._end - self._fh.tell()
        if left <= 0:
            return 0
        data = self._fh.read(min(len(b), left))
        b[: len(data)] = data
        return len(data)


def _iter_records(fh: IO[bytes]) -> Iterator[tuple[Any, bool]]:
    """(record, is the footer) pairs of the whole records at the start of ``fh``."""
    end, _ = _whole_prefix(fh)
    if end < 8:
        raise McapError("not an MCAP file (no magic)")
    it = StreamReader(io.BufferedReader(_Prefix(fh, end)), validate_crcs=True).records
    while True:
        try:
            rec = next(it)
        except (StopIteration, EndOfFile):  # EndOfFile: at a record boundary, by construction
            return
        yield rec, isinstance(rec, Footer)


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :class:`Recorder` (finished or not) into per-robot series.

    Raises :class:`~fleet.errors.TcrError` (one line) if the file is missing, is not an MCAP
    file, or is corrupt (a chunk whose CRC does not match)."""
    p = Path(path)
    schemas_by_id: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    msgs: list[tuple[int, str, str, bytes]] = []  # (log_time, topic, kind, data)
    metadata: dict[str, dict[str, str]] = {}
    complete = header = False
    try:
        with open(p, "rb") as fh:
            for rec, done in _iter_records(fh):
                if isinstance(rec, Header):
                    header = True
                elif isinstance(rec, Schema):
                    schemas_by_id[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, McapMessage):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise TcrError(f"{p}: message on unknown channel {rec.channel_id}")
                    kind = ch.metadata.get("kind") or _kind_of_schema(schemas_by_id.get(ch.schema_id))
                    msgs.append((rec.log_time, ch.topic, kind, rec.data))
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                if done:
                    complete = True
    except OSError as err:
        raise TcrError(f"{p}: cannot read: {err.strerror or err}") from err
    except CRCValidationError as err:
        raise TcrError(f"{p}: corrupt recording: {err}") from err
    except (McapError, ValueError, KeyError, UnicodeDecodeError, struct.error) as err:
        raise TcrError(f"{p}: not a readable MCAP file: {err}") from err
    if not header:
        raise TcrError(f"{p}: not a readable MCAP file: no header (an empty or cut file)")
    msgs.sort(key=lambda r: r[0])  # stable: arrival order within a log time
    start = msgs[0][0] if msgs else 0
    out = Recording(path=p, start_ns=start, complete=complete, poses={}, statuses={}, commands={}, estops=[],
                    clock_ticks=[], steps_done={}, membership=[], counts={}, rejected={}, rejected_records=[],
                    metadata=metadata)
    counts: Counter[str] = Counter()
    rejected: Counter[str] = Counter()
    pose_rows: dict[str, list[tuple[float, ...]]] = {}
    for log_ns, topic, kind, data in msgs:
        counts[topic] += 1
        t = (log_ns - start) / 1e9
        tp = KIND_TYPES.get(kind)
        if tp is None:
            out.undecodable += 1
            continue
        dec = _JSON_DECODERS.get(kind)
        if dec is None:
            dec = _JSON_DECODERS[kind] = msgspec.json.Decoder(tp)
        try:
            msg = dec.decode(data)
        except msgspec.DecodeError:
            out.undecodable += 1
            continue
        if kind == "pose":
            pose_rows.setdefault(msg.robot_id, []).append(
                (t, msg.x_m, msg.y_m, msg.theta_rad, msg.v_mps, msg.omega_radps, msg.seq, msg.stamp_ns, msg.tick))
        elif kind == "status":
            out.statuses.setdefault(msg.robot_id, []).append((t, msg))
        elif kind == "cmd":  # the robot is in the key
            rid = _robot_of(topic)
            if rid is None:
                out.undecodable += 1
            else:
                out.commands.setdefault(rid, []).append((t, msg))
        elif kind == "estop":
            out.estops.append((t, msg))
        elif kind == "clock":
            out.clock_ticks.append((t, msg))
        elif kind == "step_done":
            out.steps_done.setdefault(msg.robot_id, []).append((t, msg))
        elif kind == "membership":
            out.membership.append((t, msg.robot_id, msg.alive))
        else:  # rejected
            rejected[msg.key] += 1
            out.rejected_records.append((t, msg))
    for rid, rows in pose_rows.items():
        a = np.array([r[:6] for r in rows], dtype=float).reshape(-1, 6)
        ints = np.array([r[6:] for r in rows], dtype=np.int64).reshape(-1, 3)
        out.poses[rid] = PoseSeries(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], ints[:, 0], ints[:, 1], ints[:, 2])
    out.counts = dict(counts)
    out.rejected = dict(rejected)
    return out


def _robot_of(topic: str) -> str | None:
    try:
        return classify_key(topic)[1]
    except ProtocolError:
        return None


def _kind_of_schema(schema: Schema | None) -> str:
    if schema is None:
        return ""
    for kind, name in SCHEMA_NAMES.items():
        if schema.name == name:
            return kind
    return ""


def recover_recording(src: str | Path, dst: str | Path) -> int:
    """Copy the readable part of ``src`` (e.g. the file of a killed recorder) into a finished,
    indexed MCAP file ``dst``; returns the number of messages copied. The schemas, channels,
    metadata and messages are copied as they are."""
    src, dst = Path(src), Path(dst)
    n = 0
    try:
        with open(src, "rb") as fin, open(dst, "wb") as fout:
            w = Writer(fout)
            w.start(profile="", library=f"tcr-fleet recover; {LIBRARY_IDENTIFIER}")
            schema_map: dict[int, int] = {}
            channel_map: dict[int, int] = {}
            pending: dict[int, Channel] = {}
            schema_recs: dict[int, Schema] = {}
            for rec, _ in _iter_records(fin):
                if isinstance(rec, Schema):
                    schema_recs[rec.id] = rec
                elif isinstance(rec, Channel):
                    pending[rec.id] = rec
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, McapMessage):
                    cid = channel_map.get(rec.channel_id)
                    if cid is None:
                        ch = pending[rec.channel_id]
                        sid = 0
                        if ch.schema_id:
                            sid = schema_map.get(ch.schema_id, 0)
                            if not sid:
                                s = schema_recs[ch.schema_id]
                                sid = schema_map[ch.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                        cid = channel_map[rec.channel_id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
                    w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time, sequence=rec.sequence)
                    n += 1
            w.finish()
    except OSError as err:
        raise TcrError(f"cannot recover {src} into {dst}: {err.strerror or err}") from err
    except (McapError, ValueError, KeyError, UnicodeDecodeError, struct.error) as err:
        raise TcrError(f"{src}: not a readable MCAP file: {err}") from err
    return n
