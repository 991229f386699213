"""A robot's own file (`tcr agent --config robot.toml`): its limits, MPC settings, start pose.

Strict like the scenarios (unknown fields and bad values fail with one line naming the field);
the sections reuse the scenario's Structs, so a robot and a scenario mean the same by `[limits]`
and `[mpc]`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from fleet.gnss_gate import GnssConfig
from fleet.scenario import Limits, MpcConfig, Pose, RobotId, _Config, decode_toml, read_config


class BaseConfig(_Config, kw_only=True):
    """The differential-drive base (`tcr agent --base create2:URL`): iRobot Create 2 defaults."""

    wheelbase_m: Annotated[float, msgspec.Meta(gt=0.05, le=2.0)] = 0.235
    wheel_max_mps: Annotated[float, msgspec.Meta(gt=0, le=0.5)] = 0.5  # the OI's +-500 mm/s
    deadman_s: Annotated[float, msgspec.Meta(gt=0, le=2.0)] = 0.2  # no fresh command -> zero wheels
    oi_mode: Literal["safe", "full"] = "safe"  # full disables cliff and wheel-drop protection


class EstimatorConfig(_Config, kw_only=True):
    """Odometry noise of the pose estimator (fleet/estimator.py)."""

    wheel_noise_frac: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.02
    heading_walk_rad: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.01
    gate_sigma: Annotated[float, msgspec.Meta(ge=1, le=100)] = 5.0
    start_heading_std_deg: Annotated[float, msgspec.Meta(gt=0, le=180)] = 10.0


class RobotFile(_Config, kw_only=True):
    id: RobotId | None = None  # when given, must match --id
    period_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.05
    stale_periods: Annotated[float, msgspec.Meta(ge=1, le=100)] = 3.0
    pose: Pose = (0.0, 0.0, 0.0)  # start pose of a simulated base
    limits: Limits
    mpc: MpcConfig
    base: BaseConfig = BaseConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    gnss: GnssConfig | None = None  # needed for `tcr agent --gnss nmea:URL`


def load_robot(path: str | os.PathLike[str]) -> RobotFile:
    p = Path(path)
    return decode_toml(read_config(str(p), p), RobotFile, str(p), "robot")
