"""The one codec of the wire: a schema-version byte, then the message as msgpack.

Payload layout (every key expression, every message type)::

    byte 0       SCHEMA_VERSION (1)
    bytes 1..    msgpack of the message Struct, a map of its fields (tagged unions carry their
                 tag, "type" or "kind", as a field)

Why a prefix byte rather than an envelope map ``{"v": 1, "m": ...}``: the version is checked
before any parsing (a message of another schema is never half-decoded), it costs one byte, and a
bare msgpack map (first byte 0x80-0x8f, 0xde or 0xdf) can never be mistaken for version 1.

``SCHEMA_VERSION`` changes only on a breaking change (a field renamed or removed, a type or unit
changed). Adding a field with a default is not breaking: old decoders ignore unknown fields and
new decoders fill in the default.

Encoding: :func:`encode` (one module-level msgspec Encoder; it also validates the message on the
sending side, because Struct constructors do not check bounds). Decoding: one :class:`Decoder`
per message type and subscriber, made once. ``decode`` raises :class:`ProtocolError` with one line
naming the field or byte at fault; ``try_decode`` never raises (for subscriber callbacks): it
returns None and counts the rejection.
"""

from __future__ import annotations

import re
import threading
from typing import Any, Generic, TypeVar, cast

import msgspec
import msgspec.inspect

from protocols import messages as m
from protocols.errors import ProtocolError

__all__ = ["SCHEMA_VERSION", "MAX_PAYLOAD_BYTES", "Decoder", "encode", "message_name"]

SCHEMA_VERSION = 1
"""The wire schema this build speaks (the first byte of every payload)."""

MAX_PAYLOAD_BYTES = 64 * 1024
"""Payloads above this many bytes are refused before decoding (and never encoded)."""

MAX_ERROR_CHARS = 400
"""The longest error line: msgspec quotes a bad tag or Literal value as it came (a 60 kB tag, or
terminal escapes), so the line is clipped and its non-printable characters escaped."""

T = TypeVar("T")

_PREFIX = bytes([SCHEMA_VERSION])
_ENCODER = msgspec.msgpack.Encoder()

_UNION_NAMES: dict[Any, str] = {
    m.Command: "command",
    m.Request: "request",
    m.PlanPath: "plan_path",
    m.PlanSpeed: "plan_speed",
}

_CAMEL = re.compile(r"(?<=[a-z0-9])(?=[A-Z])")
_AT = re.compile(r"^(?P<detail>.*?) - at `(?P<path>[^`]*)`(?: in `(?P<outer>\$[^`]*)`)?$", re.S)
_TYPE_NAME = re.compile(r"\b(Expected|got) `([^`]*)`")
_MISSING = re.compile(r"^Object missing required field `(?P<field>[^`]*)`$")
_BOUND = re.compile(r"^Expected `(float|int)` (<=|>=|<|>) ")
_MAP_START = frozenset([*range(0x80, 0x90), 0xDE, 0xDF])
_BYTE = re.compile(r"\(byte (\d+)\)")
_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+)\]")


def message_name(tp: Any) -> str:
    """The name a type goes by in error messages: ``Pose`` -> ``pose``, ``AssignLeader`` ->
    ``assign_leader``, ``EStop`` -> ``estop``, the ``Command`` union -> ``command``."""
    if tp in _UNION_NAMES:
        return _UNION_NAMES[tp]
    if isinstance(tp, type):
        return _CAMEL.sub("_", tp.__name__).lower()
    return "message"


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def _clip(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """``text`` with non-printable characters escaped (``\\x1b``), at most ``limit`` characters:
    the head (the field at fault) and the tail (what was expected), `` ... `` between them."""
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    if len(text) > limit:
        head = (limit - 5) * 3 // 5
        text = text[:head] + " ... " + text[-(limit - 5 - head) :]
    return text


def _choices(info: Any, path: str) -> tuple[Any, ...] | None:
    """The allowed values of the Literal or union tag that ``path`` (``$.plan.path.kind``) leads
    to from ``info`` (a ``msgspec.inspect`` type), or None."""
    for name, index in _SEGMENT.findall(path[1:]):
        while isinstance(info, msgspec.inspect.UnionType):
            structs = [t for t in info.types if isinstance(t, msgspec.inspect.StructType)]
            if name and structs and all(s.tag_field == name for s in structs):
                return tuple(s.tag for s in structs)
            others = [t for t in info.types if not isinstance(t, msgspec.inspect.NoneType)]
            if name:
                others = [s for s in structs if any(f.encode_name == name for f in s.fields)]
            if not others:
                return None
            info = others[0]
        if isinstance(info, msgspec.inspect.StructType) and name:
            if name == info.tag_field:
                return (info.tag,)
            fields = [f for f in info.fields if f.encode_name == name]
            if not fields:
                return None
            info = fields[0].type
        elif isinstance(info, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType)) and index:
            info = info.item_type
        elif isinstance(info, msgspec.inspect.TupleType) and index:
            if int(index) >= len(info.item_types):
                return None
            info = info.item_types[int(index)]
        else:
            return None
    if isinstance(info, msgspec.inspect.UnionType):
        info = next((t for t in info.types if isinstance(t, msgspec.inspect.LiteralType)), info)
    if isinstance(info, msgspec.inspect.LiteralType):
        return tuple(info.values)
    return None


def _value_at(body: bytes | memoryview, path: str) -> Any:
    """The raw value at ``path`` (``$.plan.start_pose[2]``) in msgpack ``body``, or None."""
    try:
        value: Any = msgspec.msgpack.decode(body)
    except (msgspec.DecodeError, RecursionError):
        return None
    for name, index in _SEGMENT.findall(path[1:]):
        if name and isinstance(value, dict) and name in value:
            value = value[name]
        elif index and isinstance(value, list) and int(index) < len(value):
            value = value[int(index)]
        else:
            return None
    return value


class Decoder(Generic[T]):
    """Decode payloads of one message type (a Struct or a tagged union such as ``Command``).

    Made once per type and subscriber; ``decode`` and ``try_decode`` may be called from a Zenoh
    callback thread. ``rejected`` counts the payloads ``try_decode`` dropped and ``last_error``
    keeps the last reason (one line), for Status and logs.
    """

    def __init__(
        self, type: Any, *, name: str | None = None, max_bytes: int = MAX_PAYLOAD_BYTES
    ) -> None:
        self.type = type
        self.name = name if name is not None else message_name(type)
        self.max_bytes = max_bytes
        self.rejected = 0
        self.last_error: str | None = None
        self._decoder: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(type)
        self._info: Any = None
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"Decoder({self.name}, rejected={self.rejected})"

    def decode(self, data: bytes | bytearray | memoryview) -> T:
        """The message in ``data``; ``ProtocolError`` (one line) if it is not a valid one."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ProtocolError(f"{self.name}: expected bytes, got {type(data).__name__}")
        view = memoryview(data)
        if view.ndim != 1 or view.format != "B":
            view = memoryview(view.tobytes())
        size = view.nbytes
        if size == 0:
            raise ProtocolError(f"{self.name}: empty payload")
        if size > self.max_bytes:
            raise ProtocolError(
                f"{self.name}: payload of {size} bytes exceeds the {self.max_bytes}-byte cap"
            )
        version = view[0]
        if version != SCHEMA_VERSION:
            hint = " (a bare msgpack map? byte 0 is the version)" if version in _MAP_START else ""
            raise ProtocolError(
                f"{self.name}: schema version {version}, this build speaks {SCHEMA_VERSION}{hint}"
            )
        body = view[1:]
        try:
            return cast(T, self._decoder.decode(body))
        except msgspec.ValidationError as err:
            raise ProtocolError(self._describe(err, body)) from err
        except msgspec.DecodeError as err:
            raise ProtocolError(self._describe_malformed(err, size)) from err
        except RecursionError as err:
            raise ProtocolError(f"{self.name}: nested too deeply") from err

    def try_decode(self, data: bytes | bytearray | memoryview) -> T | None:
        """The message in ``data``, or None (counted in ``rejected``, reason in ``last_error``)."""
        try:
            return self.decode(data)
        except ProtocolError as err:
            with self._lock:
                self.rejected += 1
                self.last_error = str(err)
            return None

    # --- error messages --------------------------------------------------------------------------

    def _describe(self, err: msgspec.ValidationError, body: bytes | memoryview) -> str:
        """``Expected `float` <= 10.0 - at `$.v_mps``` -> ``pose.v_mps: expected float <= 10.0,
        got 12.5`` (the value is looked up in ``body`` for a bound that failed)."""
        text = _one_line(str(err))
        match = _AT.match(text)
        if match is None:
            detail, path, in_key = text, "$", False
        elif match["outer"] is not None:  # "- at `key` in `$.data`": a map key is at fault
            detail, path, in_key = match["detail"], match["outer"], True
        else:
            detail, path, in_key = match["detail"], match["path"], False
        where = self.name + path[1:]
        missing = _MISSING.match(detail)
        if missing:
            return f"{where}.{missing['field']}: missing required field"
        bound = _BOUND.match(detail) is not None
        detail = detail.removeprefix("Object contains ").removeprefix("Object ")
        detail = _TYPE_NAME.sub(r"\1 \2", detail)
        if detail.startswith("Invalid"):
            if self._info is None:
                self._info = msgspec.inspect.type_info(self.type)
            choices = _choices(self._info, path)
            if choices:
                detail += " (expected one of " + ", ".join(repr(c) for c in choices) + ")"
        detail = detail[:1].lower() + detail[1:]
        if bound and not in_key:
            value = _value_at(body, path)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                detail += f", got {value!r}"
        return _clip(f"{where}: {detail}" + (" (in a key)" if in_key else ""))

    def _describe_malformed(self, err: msgspec.DecodeError, size: int) -> str:
        text = _one_line(str(err))
        if text == "Input data was truncated":
            return f"{self.name}: truncated payload ({size} bytes)"
        text = text.replace("MessagePack data is malformed", "malformed msgpack")
        # msgspec counts bytes from the start of the msgpack, after the version byte
        text = _BYTE.sub(lambda b: f"(byte {int(b[1]) + 1})", text)
        return _clip(f"{self.name}: {text[:1].lower() + text[1:]}")


_CHECKERS: dict[type, msgspec.msgpack.Decoder[Any]] = {}


def encode(msg: m.Message, *, check: bool = True, max_bytes: int = MAX_PAYLOAD_BYTES) -> bytes:
    """The payload of ``msg``: ``SCHEMA_VERSION`` byte + msgpack.

    With ``check`` (the default) the message is validated as its receivers will validate it, so a
    NaN or an out-of-range value fails here, at the sender, with the same one-line
    ``ProtocolError``. A payload over ``max_bytes`` is refused too.
    """
    if not isinstance(msg, m.Message):
        raise ProtocolError(f"expected a protocols message, got {type(msg).__name__}")
    tp = type(msg)
    try:
        body = _ENCODER.encode(msg)
    except (TypeError, OverflowError, msgspec.EncodeError) as err:
        raise ProtocolError(f"{message_name(tp)}: cannot encode: {_one_line(str(err))}") from err
    if check:
        checker = _CHECKERS.get(tp)
        if checker is None:
            checker = _CHECKERS.setdefault(tp, msgspec.msgpack.Decoder(tp))
        try:
            checker.decode(body)
        except msgspec.ValidationError as err:
            raise ProtocolError(Decoder(tp)._describe(err, body)) from err
    if len(body) + 1 > max_bytes:
        raise ProtocolError(
            f"{message_name(tp)}: payload of {len(body) + 1} bytes exceeds the "
            f"{max_bytes}-byte cap"
        )
    return _PREFIX + body

