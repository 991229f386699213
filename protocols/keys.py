"""Zenoh key expressions of a fleet (DESIGN.md, "Key expressions").

Everything lives under one prefix per fleet, so fleets never see each other::

    tcr/<fleet>/robot/<id>/pose      Pose, every control period
    tcr/<fleet>/robot/<id>/status    Status, a few Hz (also a queryable)
    tcr/<fleet>/robot/<id>/cmd       Command, from the supervisor
    tcr/<fleet>/estop                EStop, fleet-wide, latching
    tcr/<fleet>/clock                ClockTick, lock-step simulation
    tcr/<fleet>/clock/done/<id>      StepDone, an agent reports it stepped tick k
    tcr/<fleet>/supervisor/<verb>    Request -> Reply (queryables)
    tcr/<fleet>/alive/<id>           liveliness tokens (membership)

Fleet names, robot ids and verbs are single key chunks: 1 to 64 characters of ``A-Z a-z 0-9 _ -``
(:data:`ID_PATTERN`), so none can carry a Zenoh wildcard (``*``, ``**``), a ``$`` sequence, a
``/``, ``?`` or ``#``, a space, or be empty. Every builder validates its arguments and raises
:class:`~protocols.errors.ProtocolError` with one line naming the bad id.
"""

from __future__ import annotations

import re
from typing import Literal

from protocols.errors import ProtocolError

__all__ = [
    "ID_PATTERN",
    "ROOT",
    "ROBOT_LEAVES",
    "RobotLeaf",
    "validate_id",
    "pose_key",
    "status_key",
    "cmd_key",
    "alive_key",
    "estop_key",
    "clock_key",
    "step_done_key",
    "supervisor_key",
    "all_poses",
    "all_status",
    "all_alive",
    "all_step_done",
    "parse_robot_key",
    "parse_alive_key",
    "parse_step_done_key",
]

ID_PATTERN = r"\A[A-Za-z0-9_-]{1,64}\Z"
"""A fleet name, robot id or supervisor verb: one key chunk with no Zenoh special characters."""

ROOT = "tcr"
"""The first chunk of every key of the runtime."""

RobotLeaf = Literal["pose", "status", "cmd"]
ROBOT_LEAVES: tuple[RobotLeaf, ...] = ("pose", "status", "cmd")
"""The leaves under ``tcr/<fleet>/robot/<id>/``."""

_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_ALLOWED = "1-64 characters of A-Z a-z 0-9 _ -"


def _show(value: str) -> str:
    """``repr`` of an id for an error message, shortened so that the message stays one line."""
    return repr(value if len(value) <= 40 else value[:40] + "...")


def validate_id(kind: str, value: object) -> str:
    """Return ``value`` if it is a valid key chunk, else raise ``ProtocolError``.

    ``kind`` names what is checked in the message: ``validate_id("robot id", "a/b")`` raises
    ``robot id 'a/b': '/' at index 1 not allowed (expected 1-64 characters of A-Z a-z 0-9 _ -)``.
    """
    if not isinstance(value, str):
        raise ProtocolError(f"{kind} {value!r}: expected str, got {type(value).__name__}")
    if _ID.fullmatch(value):
        return value
    if not value:
        why = "empty"
    elif len(value) > 64:
        why = f"{len(value)} characters"
    else:
        index, char = next((i, c) for i, c in enumerate(value) if not _ID.fullmatch(c))
        why = f"{char!r} at index {index} not allowed"
    raise ProtocolError(f"{kind} {_show(value)}: {why} (expected {_ALLOWED})")


def _robot(fleet: str, robot_id: str, leaf: RobotLeaf) -> str:
    validate_id("fleet name", fleet)
    validate_id("robot id", robot_id)
    return f"{ROOT}/{fleet}/robot/{robot_id}/{leaf}"


def pose_key(fleet: str, robot_id: str) -> str:
    """``tcr/<fleet>/robot/<id>/pose``: the robot's Pose, every control period."""
    return _robot(fleet, robot_id, "pose")


def status_key(fleet: str, robot_id: str) -> str:
    """``tcr/<fleet>/robot/<id>/status``: the robot's Status (published and queryable)."""
    return _robot(fleet, robot_id, "status")


def cmd_key(fleet: str, robot_id: str) -> str:
    """``tcr/<fleet>/robot/<id>/cmd``: Commands to the robot."""
    return _robot(fleet, robot_id, "cmd")


def alive_key(fleet: str, robot_id: str) -> str:
    """``tcr/<fleet>/alive/<id>``: the robot's liveliness token."""
    validate_id("fleet name", fleet)
    validate_id("robot id", robot_id)
    return f"{ROOT}/{fleet}/alive/{robot_id}"


def estop_key(fleet: str) -> str:
    """``tcr/<fleet>/estop``: the fleet-wide, latching EStop."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/estop"


def clock_key(fleet: str) -> str:
    """``tcr/<fleet>/clock``: ClockTicks of a lock-step simulation."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/clock"


def step_done_key(fleet: str, robot_id: str) -> str:
    """``tcr/<fleet>/clock/done/<id>``: the robot's StepDone for a tick."""
    validate_id("fleet name", fleet)
    validate_id("robot id", robot_id)
    return f"{ROOT}/{fleet}/clock/done/{robot_id}"


def supervisor_key(fleet: str, verb: str) -> str:
    """``tcr/<fleet>/supervisor/<verb>``: a supervisor queryable.

    By convention the verb is the tag of the Request it answers (``place``, ``recover``, ``stop``,
    ``estop``, ``resume``, ``status``).
    """
    validate_id("fleet name", fleet)
    validate_id("supervisor verb", verb)
    return f"{ROOT}/{fleet}/supervisor/{verb}"


def all_poses(fleet: str) -> str:
    """``tcr/<fleet>/robot/*/pose``: every robot's Pose."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/robot/*/pose"


def all_status(fleet: str) -> str:
    """``tcr/<fleet>/robot/*/status``: every robot's Status."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/robot/*/status"


def all_alive(fleet: str) -> str:
    """``tcr/<fleet>/alive/*``: every liveliness token of the fleet."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/alive/*"


def all_step_done(fleet: str) -> str:
    """``tcr/<fleet>/clock/done/*``: every StepDone (what the lock-step clock waits on)."""
    validate_id("fleet name", fleet)
    return f"{ROOT}/{fleet}/clock/done/*"


def _split(key: object, shape: str, n: int) -> list[str]:
    if not isinstance(key, str):
        raise ProtocolError(f"key {key!r}: expected str, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) != n or parts[0] != ROOT:
        raise ProtocolError(f"key {_show(key)}: expected {shape}")
    return parts


def parse_robot_key(key: str) -> tuple[str, str, RobotLeaf]:
    """``tcr/<fleet>/robot/<id>/<leaf>`` -> ``(fleet, robot_id, leaf)``; inverts :func:`pose_key`,
    :func:`status_key` and :func:`cmd_key`. Raises ``ProtocolError`` on any other key."""
    shape = "tcr/<fleet>/robot/<id>/<pose|status|cmd>"
    _, fleet, robot, robot_id, leaf = _split(key, shape, 5)
    if robot != "robot":
        raise ProtocolError(f"key {_show(key)}: expected {shape}")
    validate_id("fleet name", fleet)
    validate_id("robot id", robot_id)
    for known in ROBOT_LEAVES:
        if leaf == known:
            return fleet, robot_id, known
    raise ProtocolError(
        f"key {_show(key)}: unknown leaf {leaf!r} (expected one of "
        + ", ".join(repr(k) for k in ROBOT_LEAVES)
        + ")"
    )


def parse_alive_key(key: str) -> tuple[str, str]:
    """``tcr/<fleet>/alive/<id>`` -> ``(fleet, robot_id)``; inverts :func:`alive_key`."""
    shape = "tcr/<fleet>/alive/<id>"
    _, fleet, alive, robot_id = _split(key, shape, 4)
    if alive != "alive":
        raise ProtocolError(f"key {_show(key)}: expected {shape}")
    return validate_id("fleet name", fleet), validate_id("robot id", robot_id)


def parse_step_done_key(key: str) -> tuple[str, str]:
    """``tcr/<fleet>/clock/done/<id>`` -> ``(fleet, robot_id)``; inverts :func:`step_done_key`."""
    shape = "tcr/<fleet>/clock/done/<id>"
    _, fleet, clock, done, robot_id = _split(key, shape, 5)
    if (clock, done) != ("clock", "done"):
        raise ProtocolError(f"key {_show(key)}: expected {shape}")
    return validate_id("fleet name", fleet), validate_id("robot id", robot_id)
