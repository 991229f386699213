"""Unicycle kinematics of a traffic cone robot (paper eq. 1-4).

    x' = v cos(th),   y' = v sin(th),   th' = w
    v in [v_min, v_max], w in [w_min, w_max], with min < 0 < max.

The discrete step is the exact zero-order hold over one period T (NOTES.md), not Euler, so the
simulator and the MPC's nominal rollouts agree with ground truth to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.errors import ConfigError

#: below this |w T / 2| sinc is evaluated by its series (exact to rounding there)
_STRAIGHT_HALF_ANGLE = 1e-6


@dataclass(frozen=True, slots=True)
class InputLimits:
    """Box limits on (v, w) and on their change per second (eq. 3-4)."""

    v_min: float
    v_max: float
    w_min: float
    w_max: float
    accel_mps2: float = math.inf
    alpha_radps2: float = math.inf

    def __post_init__(self) -> None:
        if not (self.v_min < 0.0 < self.v_max):
            raise ConfigError(f"v limits: expected v_min < 0 < v_max, got [{self.v_min}, {self.v_max}]")
        if not (self.w_min < 0.0 < self.w_max):
            raise ConfigError(f"omega limits: expected w_min < 0 < w_max, got [{self.w_min}, {self.w_max}]")
        if not (self.accel_mps2 > 0.0 and self.alpha_radps2 > 0.0):
            raise ConfigError("accel/alpha limits: expected > 0")

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.v_min, self.w_min])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.v_max, self.w_max])

    def clip(self, v: float, w: float) -> tuple[float, float]:
        """The command saturated into the box; NaN (never a command) becomes 0, i.e. stop."""
        v = 0.0 if v != v else v
        w = 0.0 if w != w else w
        return (min(max(v, self.v_min), self.v_max), min(max(w, self.w_min), self.w_max))

    def exceeds(self, v: float, w: float, tol: float = 1e-6) -> bool:
        """True when (v, w) lies outside the box by more than tol."""
        return (
            v < self.v_min - tol or v > self.v_max + tol or w < self.w_min - tol or w > self.w_max + tol
        )


def step(x: float, y: float, th: float, v: float, w: float, period_s: float) -> tuple[float, float, float]:
    """One exact zero-order-hold step of the unicycle over period_s.

    th+ = th + w T;  x+ = x + (v/w)(sin th+ - sin th);  y+ = y - (v/w)(cos th+ - cos th)
    written as the chord v T sinc(w T / 2) along th + w T / 2, which is the same expression
    without the singularity at w = 0.
    """
    half = 0.5 * w * period_s
    chord = v * period_s * (math.sin(half) / half if abs(half) > _STRAIGHT_HALF_ANGLE else 1.0 - half * half / 6.0)
    mid = th + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), th + w * period_s


def rollout(
    x: float, y: float, th: float, v: np.ndarray, w: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses after each of the inputs (v[i], w[i]) held for one period, vectorised.

    Returns arrays of length n+1 starting with the initial pose. Exact ZOH, like step().
    """
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    n = v.shape[0]
    ths = np.empty(n + 1)
    ths[0] = th
    np.cumsum(w * period_s, out=ths[1:])
    ths[1:] += th
    th0 = ths[:-1]
    half = 0.5 * w * period_s
    # exact chord: |dp| = v T sinc(wT/2), direction th + wT/2 (identical to the (v/w) form)
    chord = v * period_s * np.sinc(half / np.pi)
    mid = th0 + half
    xs = np.empty(n + 1)
    ys = np.empty(n + 1)
    xs[0] = x
    ys[0] = y
    np.cumsum(chord * np.cos(mid), out=xs[1:])
    np.cumsum(chord * np.sin(mid), out=ys[1:])
    xs[1:] += x
    ys[1:] += y
    return xs, ys, ths


def wrap_angle(a: float) -> float:
    """Wrap to [-pi, pi) (the remainder can round up to 2 pi just below -pi: fold that back)."""
    r = (a + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if r >= math.pi else r


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Vectorised wrap to [-pi, pi)."""
    r = (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return np.where(r >= np.pi, -np.pi, r)
