"""Leader-follower formation geometry and dynamics (paper eq. 5-14, corrected per NOTES.md).

Convention (eq. 5, 8 and 14 agree with each other and with ground truth; eq. 6 as printed is off
by pi in psi):

    x_f  = x_l + rho cos(psi + th_l),   y_f = y_l + rho sin(psi + th_l)
    rho  = |p_l - p_f|
    psi  = atan2(y_l - y_f, x_l - x_f) - th_l + pi        (wrapped to [-pi, pi))
    beta = th_l - th_f

so psi = pi puts the follower directly behind its leader and psi = 4 pi / 3 behind and to the
right. A slot is the desired (rho_d, psi_d, beta_d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.errors import ConfigError
from fleet.kinematics import wrap_angle


@dataclass(frozen=True, slots=True)
class Slot:
    """A follower's place relative to its parent: distance, bearing, heading offset."""

    rho_m: float
    psi_rad: float
    beta_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rho_m) and self.rho_m > 0.0):
            raise ConfigError(f"slot.rho_m: expected > 0, got {self.rho_m}")
        if not (math.isfinite(self.psi_rad) and math.isfinite(self.beta_rad)):
            raise ConfigError("slot angles: expected finite values")


def desired_pose(leader: tuple[float, float, float], slot: Slot) -> tuple[float, float, float]:
    """Where the follower should be (eq. 5): x_fd = x_l + rho_d cos(psi_d + th_l), th_fd = th_l - beta_d."""
    x_l, y_l, th_l = leader
    a = slot.psi_rad + th_l
    return (
        x_l + slot.rho_m * math.cos(a),
        y_l + slot.rho_m * math.sin(a),
        wrap_angle(th_l - slot.beta_rad),
    )


def formation_state(
    leader: tuple[float, float, float], follower: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(rho, psi, beta) of a follower relative to its leader (eq. 7, 8, 12, corrected)."""
    x_l, y_l, th_l = leader
    x_f, y_f, th_f = follower
    dx, dy = x_l - x_f, y_l - y_f
    rho = math.hypot(dx, dy)  # rho = |p_l - p_f|
    psi = wrap_angle(math.atan2(dy, dx) - th_l + math.pi)  # psi = atan2(..) - th_l + pi
    beta = wrap_angle(th_l - th_f)  # beta = th_l - th_f
    return rho, psi, beta


def formation_error(state: tuple[float, float, float], slot: Slot) -> tuple[float, float, float]:
    """xi = [rho - rho_d, wrap(psi - psi_d), wrap(beta - beta_d)] (eq. 68)."""
    rho, psi, beta = state
    return (
        rho - slot.rho_m,
        wrap_angle(psi - slot.psi_rad),
        wrap_angle(beta - slot.beta_rad),
    )


def formation_rates(
    rho: float, psi: float, beta: float, v_l: float, w_l: float, v_f: float, w_f: float
) -> tuple[float, float, float]:
    """Formation dynamics (eq. 14; the printed phi_lf is psi + beta)."""
    return (
        v_f * math.cos(psi + beta) - v_l * math.cos(psi),  # rho'  = v_f cos(psi+beta) - v_l cos psi
        (v_l * math.sin(psi) - v_f * math.sin(psi + beta)) / rho - w_l,  # psi' = (..)/rho - w_l
        w_l - w_f,  # beta' = w_l - w_f
    )


def formation_jacobians(
    rho: np.ndarray | float,
    psi: np.ndarray | float,
    beta: np.ndarray | float,
    v_l: np.ndarray | float,
    v_f: np.ndarray | float,
    rho_floor_m: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians of eq. 14 w.r.t. (rho, psi, beta) and (v_f, w_f) (eq. 70-79).

    Vectorised: array arguments of shape (n,) give A of shape (n, 3, 3) and B of shape (n, 3, 2).
    Signs restored per NOTES.md; b32 = -1 (printed as +1, which makes every case diverge).
    rho is floored at rho_floor_m: (rho, psi) are singular at rho = 0, where a21 ~ 1/rho^2 would
    make the linear model useless (and the QP numerically indefinite).
    """
    rho, psi, beta, v_l, v_f = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (rho, psi, beta, v_l, v_f))
    )
    rho = np.maximum(rho, rho_floor_m)
    s_pb, c_pb = np.sin(psi + beta), np.cos(psi + beta)
    s_p, c_p = np.sin(psi), np.cos(psi)
    lat = v_l * s_p - v_f * s_pb
    A = np.zeros(rho.shape + (3, 3))
    B = np.zeros(rho.shape + (3, 2))
    A[..., 0, 1] = lat  # a12 = v_l sin psi - v_f sin(psi+beta)
    A[..., 0, 2] = -v_f * s_pb  # a13 = -v_f sin(psi+beta)
    A[..., 1, 0] = -lat / rho**2  # a21 = -(v_l sin psi - v_f sin(psi+beta)) / rho^2
    A[..., 1, 1] = (v_l * c_p - v_f * c_pb) / rho  # a22
    A[..., 1, 2] = -v_f * c_pb / rho  # a23 = -v_f cos(psi+beta) / rho
    B[..., 0, 0] = c_pb  # b11 = cos(psi+beta)
    B[..., 1, 0] = -s_pb / rho  # b21 = -sin(psi+beta) / rho
    B[..., 2, 1] = -1.0  # b32 = -1
    return A, B


def reference_input(slot: Slot, v_l: float, w_l: float) -> tuple[float, float]:
    """The follower input that keeps eq. 14 at rest in the slot (NOTES.md; the paper never defines it).

    w_r = w_l;  v_r = v_l cos(psi_d) cos(psi_d+beta_d) + (v_l sin(psi_d) - rho_d w_l) sin(psi_d+beta_d)
    """
    pd, pb = slot.psi_rad, slot.psi_rad + slot.beta_rad
    v_r = v_l * math.cos(pd) * math.cos(pb) + (v_l * math.sin(pd) - slot.rho_m * w_l) * math.sin(pb)
    return v_r, w_l
