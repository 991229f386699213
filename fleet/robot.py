"""A robot's own file (`tcr agent --config robot.toml`): its limits, MPC settings, start pose.

Strict like the scenarios (unknown fields and bad values fail with one line naming the field);
the sections reuse the scenario's Structs, so a robot and a scenario mean the same by `[limits]`
and `[mpc]`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import msgspec

from fleet.errors import ConfigError
from fleet.scenario import Limits, MpcConfig, Pose, RobotId, _Config, decode_toml


class RobotFile(_Config, kw_only=True):
    id: RobotId | None = None  # when given, must match --id
    period_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.05
    stale_periods: Annotated[float, msgspec.Meta(ge=1, le=100)] = 3.0
    pose: Pose = (0.0, 0.0, 0.0)  # start pose of a simulated base
    limits: Limits
    mpc: MpcConfig


def load_robot(path: str | os.PathLike[str]) -> RobotFile:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise ConfigError(f"{p}: cannot read: {err.strerror or err}") from err
    return decode_toml(data, RobotFile, str(p), "robot")
