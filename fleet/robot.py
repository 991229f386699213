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

from fleet.errors import ConfigError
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


class SafetyFile(_Config, kw_only=True):
    """The robot's [safety] table (fleet/safety.py): what stops or slows it besides the stale
    parent (stale_periods above), e-stop and a lost fix."""

    qp_hold_periods: Annotated[int, msgspec.Meta(ge=0, le=10)] = 1  # a failed QP: hold, then stop
    separation_stop_m: Annotated[float, msgspec.Meta(ge=0, le=100)] = 0.0  # another robot closer: stop (0 = off)
    separation_slow_m: Annotated[float, msgspec.Meta(ge=0, le=100)] = 0.0  # ... closer: slow (0 = off)
    slow_factor: Annotated[float, msgspec.Meta(ge=0, le=1)] = 0.3
    others_stale_s: Annotated[float, msgspec.Meta(gt=0, le=10)] = 0.5  # older poses of others do not count
    # a controlled stop's deceleration, harder than the MPC's accel limit if wanted (0 = the limits)
    stop_decel_mps2: Annotated[float, msgspec.Meta(ge=0, le=20)] = 0.0
    stop_alpha_radps2: Annotated[float, msgspec.Meta(ge=0, le=50)] = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.separation_slow_m and self.separation_slow_m < self.separation_stop_m:
            raise ConfigError(
                f"separation_slow_m: {self.separation_slow_m} < separation_stop_m {self.separation_stop_m} (slow first, then stop)"
            )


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
    safety: SafetyFile = SafetyFile()


def load_robot(path: str | os.PathLike[str]) -> RobotFile:
    p = Path(path)
    return decode_toml(read_config(str(p), p), RobotFile, str(p), "robot")
