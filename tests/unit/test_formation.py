"""Formation geometry and dynamics (eq. 5-14 as corrected in NOTES.md) against ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError
from fleet.formation import (
    Slot,
    desired_pose,
    formation_error,
    formation_jacobians,
    formation_rates,
    formation_state,
    reference_input,
)
from fleet.kinematics import wrap_angle


def _angle_diff(a: float, b: float) -> float:
    """|a - b| modulo 2 pi, in [0, pi]."""
    return abs(wrap_angle(a - b))


poses = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-10, 10))
slots = st.builds(Slot, st.floats(0.05, 5.0), st.floats(-10, 10), st.floats(-10, 10))

# ---------------------------------------------------------------- geometry


@settings(max_examples=200, deadline=None)
@given(leader=poses, slot=slots)
def test_formation_state_inverts_desired_pose(leader, slot: Slot) -> None:
    follower = desired_pose(leader, slot)
    rho, psi, beta = formation_state(leader, follower)
    assert rho == pytest.approx(slot.rho_m, rel=1e-12, abs=1e-12)
    assert _angle_diff(psi, slot.psi_rad) < 1e-9
    assert _angle_diff(beta, slot.beta_rad) < 1e-12
    assert -math.pi <= psi < math.pi and -math.pi <= beta < math.pi
    err = formation_error((rho, psi, beta), slot)
    np.testing.assert_allclose(err, 0.0, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(leader=poses, follower=poses)
def test_desired_pose_inverts_formation_state(leader, follower) -> None:
    rho, psi, beta = formation_state(leader, follower)
    assume(rho > 1e-6)
    x, y, th = desired_pose(leader, Slot(rho, psi, beta))
    assert x == pytest.approx(follower[0], abs=1e-9)
    assert y == pytest.approx(follower[1], abs=1e-9)
    assert _angle_diff(th, follower[2]) < 1e-12


def test_psi_pi_is_directly_behind_and_4pi_3_behind_right() -> None:
    # leader at the origin heading +x: behind is -x, right is -y
    np.testing.assert_allclose(desired_pose((0.0, 0.0, 0.0), Slot(1.0, math.pi)), (-1.0, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(
        desired_pose((0.0, 0.0, 0.0), Slot(1.0, 4 * math.pi / 3)), (-0.5, -math.sqrt(3) / 2, 0.0), atol=1e-15
    )
    np.testing.assert_allclose(
        desired_pose((0.0, 0.0, 0.0), Slot(2.0, 4 * math.pi / 3)), (-1.0, -math.sqrt(3), 0.0), atol=1e-15
    )
    # leader at (1, 2) heading +y: behind is -y, right is +x
    np.testing.assert_allclose(
        desired_pose((1.0, 2.0, math.pi / 2), Slot(1.0, math.pi)), (1.0, 1.0, math.pi / 2), atol=1e-15
    )
    np.testing.assert_allclose(
        desired_pose((1.0, 2.0, math.pi / 2), Slot(1.0, 4 * math.pi / 3)),
        (1.0 + math.sqrt(3) / 2, 1.5, math.pi / 2),
        atol=1e-15,
    )
    # beta_d: the follower heading is th_l - beta_d
    assert desired_pose((0.0, 0.0, 0.3), Slot(1.0, math.pi, 0.1))[2] == pytest.approx(0.2, abs=1e-15)
    # and the other way: a follower at (-1, 0) behind a leader at the origin heading +x
    rho, psi, beta = formation_state((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0))
    assert (rho, psi, beta) == (1.0, -math.pi, 0.0)  # psi = pi, wrapped to [-pi, pi)
    rho, psi, beta = formation_state((0.0, 0.0, 0.0), (-0.5, -math.sqrt(3) / 2, 0.25))
    assert rho == pytest.approx(1.0, abs=1e-15)
    assert psi == pytest.approx(4 * math.pi / 3 - 2 * math.pi, abs=1e-15)
    assert beta == pytest.approx(-0.25, abs=1e-15)


@pytest.mark.parametrize("rho", [0.0, -1.0, math.nan, math.inf])
def test_slot_rejects_bad_rho(rho: float) -> None:
    with pytest.raises(ConfigError):
        Slot(rho, math.pi)


def test_slot_rejects_non_finite_angles() -> None:
    with pytest.raises(ConfigError):
        Slot(1.0, math.nan)
    with pytest.raises(ConfigError):
        Slot(1.0, math.pi, math.inf)


# ---------------------------------------------------------------- eq. 14 against ground truth


def _inputs(coef: tuple[float, ...], t: float) -> tuple[float, float, float, float]:
    """Smooth (v_l, w_l, v_f, w_f)(t): offset + sine per channel."""
    out = []
    for j in range(4):
        a0, a1, om, ph = coef[4 * j : 4 * j + 4]
        out.append(a0 + a1 * math.sin(om * t + ph))
    return out[0], out[1], out[2], out[3]


def _poses_rate(s: tuple[float, ...], u: tuple[float, float, float, float]):
    # x' = v cos th, y' = v sin th, th' = w for the leader and the follower
    v_l, w_l, v_f, w_f = u
    return (
        v_l * math.cos(s[2]), v_l * math.sin(s[2]), w_l,
        v_f * math.cos(s[5]), v_f * math.sin(s[5]), w_f,
    )  # fmt: skip


def _form_rate(s: tuple[float, ...], u: tuple[float, float, float, float]):
    v_l, w_l, v_f, w_f = u
    return formation_rates(s[0], s[1], s[2], v_l, w_l, v_f, w_f)


def _rk4(f, s, t: float, h: float, coef):
    def add(a, b, k):
        return tuple(ai + k * bi for ai, bi in zip(a, b))

    k1 = f(s, _inputs(coef, t))
    k2 = f(add(s, k1, h / 2), _inputs(coef, t + h / 2))
    k3 = f(add(s, k2, h / 2), _inputs(coef, t + h / 2))
    k4 = f(add(s, k3, h), _inputs(coef, t + h))
    return tuple(si + h / 6 * (a + 2 * b + 2 * c + d) for si, a, b, c, d in zip(s, k1, k2, k3, k4))


def _eq6_psi(leader, follower) -> float:
    """psi under eq. 6 as printed (x_l - x_f = rho cos(psi + th_l)): off by pi."""
    return wrap_angle(math.atan2(leader[1] - follower[1], leader[0] - follower[0]) - leader[2])


channel = st.tuples(st.floats(-0.4, 0.4), st.floats(0.0, 0.3), st.floats(0.2, 3.0), st.floats(-3.2, 3.2))


@settings(max_examples=8, deadline=None)
@given(
    leader=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-math.pi, math.pi)),
    rho0=st.floats(1.5, 3.0),
    psi0=st.floats(-math.pi, math.pi),
    th_f=st.floats(-math.pi, math.pi),
    coef=st.tuples(channel, channel, channel, channel).map(lambda cs: sum(cs, ())),
)
def test_formation_rates_integrate_to_ground_truth(leader, rho0, psi0, th_f, coef) -> None:
    """Drive both robots for 5 s; (rho, psi, beta) of the poses == integral of eq. 14."""
    x_f = leader[0] + rho0 * math.cos(psi0 + leader[2])
    y_f = leader[1] + rho0 * math.sin(psi0 + leader[2])
    poses = (*leader, x_f, y_f, th_f)
    form = formation_state(leader, (x_f, y_f, th_f))
    form6 = (form[0], _eq6_psi(leader, (x_f, y_f, th_f)), form[2])
    h, n = 2.5e-3, 2000
    worst = 0.0
    worst6 = 0.0
    rho_lo, rho_hi = math.inf, 0.0
    for k in range(n):
        t = k * h
        poses = _rk4(_poses_rate, poses, t, h, coef)
        form = _rk4(_form_rate, form, t, h, coef)
        if worst6 < 1.0:  # stop following the wrong convention once it has clearly diverged
            form6 = _rk4(_form_rate, form6, t, h, coef)
        meas = formation_state(poses[:3], poses[3:])
        worst = max(worst, abs(meas[0] - form[0]), _angle_diff(meas[1], form[1]), _angle_diff(meas[2], form[2]))
        meas6 = _eq6_psi(poses[:3], poses[3:])
        worst6 = max(worst6, abs(meas[0] - form6[0]), _angle_diff(meas6, form6[1]))
        rho_lo, rho_hi = min(rho_lo, meas[0]), max(rho_hi, meas[0])
    assume(rho_lo > 0.3)  # eq. 14 is singular at rho = 0; keep psi' = O(1/rho) tame
    assert worst < 1e-6
    # the check has teeth: the same integration under eq. 6's convention (psi off by pi, so
    # rho' changes sign) drifts whenever the distance actually changed
    if rho_hi - rho_lo > 0.05:
        assert worst6 > 1e-2


def test_formation_rates_golden_values() -> None:
    # follower directly behind (psi = pi), both at 0.3 m/s straight: at rest
    assert formation_rates(1.0, math.pi, 0.0, 0.3, 0.0, 0.3, 0.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    # follower behind and stopped: the distance grows at v_l
    assert formation_rates(1.0, math.pi, 0.0, 0.3, 0.0, 0.0, 0.0) == pytest.approx((0.3, 0.0, 0.0), abs=1e-15)
    # leader turning on the spot: the bearing turns at -w_l, beta at w_l
    assert formation_rates(2.0, 0.5, 0.0, 0.0, 0.4, 0.0, 0.0) == pytest.approx((0.0, -0.4, 0.4), abs=1e-15)
    # follower beside the leader (psi = pi/2, left) driving 1 m/s: psi' = -v_f / rho
    assert formation_rates(2.0, math.pi / 2, 0.0, 0.0, 0.0, 1.0, 0.0) == pytest.approx((0.0, -0.5, 0.0), abs=1e-15)


# ---------------------------------------------------------------- Jacobians (eq. 70-79)

points = st.tuples(
    st.floats(0.3, 4.0),  # rho well above the 0.05 floor
    st.floats(-math.pi, math.pi),
    st.floats(-math.pi, math.pi),
    st.floats(-1.0, 1.0),  # v_l
    st.floats(-1.0, 1.0),  # w_l
    st.floats(-1.0, 1.0),  # v_f
    st.floats(-1.0, 1.0),  # w_f
)


def _fd_jacobians(rho, psi, beta, v_l, w_l, v_f, w_f, h: float = 1e-6):
    x0 = np.array([rho, psi, beta])
    u0 = np.array([v_f, w_f])
    A = np.zeros((3, 3))
    B = np.zeros((3, 2))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fp = np.array(formation_rates(*(x0 + e), v_l, w_l, *u0))
        fm = np.array(formation_rates(*(x0 - e), v_l, w_l, *u0))
        A[:, j] = (fp - fm) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fp = np.array(formation_rates(*x0, v_l, w_l, *(u0 + e)))
        fm = np.array(formation_rates(*x0, v_l, w_l, *(u0 - e)))
        B[:, j] = (fp - fm) / (2 * h)
    return A, B


@settings(max_examples=200, deadline=None)
@given(p=points)
def test_jacobians_match_central_differences(p) -> None:
    rho, psi, beta, v_l, w_l, v_f, w_f = p
    A, B = formation_jacobians(rho, psi, beta, v_l, v_f)
    assert A.shape == (3, 3) and B.shape == (3, 2)
    A_fd, B_fd = _fd_jacobians(*p)
    # central differences at h = 1e-6: truncation ~h^2 |f'''| < 1e-10, rounding ~1e-16 |f| / h < 1e-9
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(A_fd).max()))
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(B_fd).max()))
    assert B[2, 1] == -1.0  # b32 = -1 (printed +1)
    assert B_fd[2, 1] == pytest.approx(-1.0, abs=1e-9)


def test_jacobians_golden_point() -> None:
    # rho = 2, psi = pi/2, beta = 0, v_l = 1, v_f = 0.5 (hand-evaluated NOTES.md entries)
    A, B = formation_jacobians(2.0, math.pi / 2, 0.0, 1.0, 0.5)
    want_A = np.array([[0.0, 0.5, -0.5], [-0.125, 0.0, 0.0], [0.0, 0.0, 0.0]])
    want_B = np.array([[0.0, 0.0], [-0.5, 0.0], [0.0, -1.0]])
    np.testing.assert_allclose(A, want_A, atol=1e-15)
    np.testing.assert_allclose(B, want_B, atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(ps=st.lists(points, min_size=1, max_size=20))
def test_jacobians_vectorised_equals_scalar(ps) -> None:
    arr = np.array(ps)
    A, B = formation_jacobians(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 5])
    assert A.shape == (len(ps), 3, 3) and B.shape == (len(ps), 3, 2)
    for i, p in enumerate(ps):
        Ai, Bi = formation_jacobians(p[0], p[1], p[2], p[3], p[5])
        np.testing.assert_allclose(A[i], Ai, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(B[i], Bi, rtol=1e-14, atol=1e-14)
    # broadcasting: a scalar v_l against arrays of the rest
    A2, _ = formation_jacobians(arr[:, 0], arr[:, 1], arr[:, 2], 0.3, arr[:, 5])
    for i, p in enumerate(ps):
        np.testing.assert_allclose(A2[i], formation_jacobians(p[0], p[1], p[2], 0.3, p[5])[0], rtol=1e-14, atol=1e-14)


def test_jacobians_floor_rho() -> None:
    A_floor, B_floor = formation_jacobians(0.05, 1.0, 0.3, 0.4, 0.2)
    for rho in (0.0, 1e-9, 0.03):
        A, B = formation_jacobians(rho, 1.0, 0.3, 0.4, 0.2)
        np.testing.assert_array_equal(A, A_floor)
        np.testing.assert_array_equal(B, B_floor)
    assert np.isfinite(formation_jacobians(0.0, 1.0, 0.3, 0.4, 0.2)[0]).all()
    # above the floor it is not applied
    A1, _ = formation_jacobians(0.06, 1.0, 0.3, 0.4, 0.2)
    assert not np.allclose(A1, A_floor)


# ---------------------------------------------------------------- reference input


@settings(max_examples=200, deadline=None)
@given(rho_d=st.floats(0.05, 5.0), psi_d=st.floats(-2 * math.pi, 2 * math.pi), v_l=st.floats(-1.0, 1.0))
def test_reference_input_is_equilibrium_on_straight_line(rho_d, psi_d, v_l) -> None:
    slot = Slot(rho_d, psi_d, 0.0)
    v_r, w_r = reference_input(slot, v_l, 0.0)
    assert w_r == 0.0
    rates = formation_rates(rho_d, psi_d, 0.0, v_l, 0.0, v_r, w_r)
    np.testing.assert_allclose(rates, 0.0, atol=1e-14 * (1 + 1 / rho_d))
    assert v_r == pytest.approx(v_l, abs=1e-15)


@pytest.mark.parametrize("rho_d", [0.1, 1.0, 2.0])
@pytest.mark.parametrize("v_l", [0.3, -0.2, 0.0])
def test_reference_input_directly_behind_is_leader_speed(rho_d: float, v_l: float) -> None:
    assert reference_input(Slot(rho_d, math.pi), v_l, 0.0) == pytest.approx((v_l, 0.0), abs=1e-15)


def test_reference_input_follows_leader_turn_rate() -> None:
    # w_r = w_l; v_r = v_l cos(psi_d) cos(psi_d + beta_d) + (v_l sin psi_d - rho_d w_l) sin(psi_d + beta_d)
    slot = Slot(2.0, 4 * math.pi / 3, 0.0)
    v_r, w_r = reference_input(slot, 0.3, 0.1)
    assert w_r == 0.1
    # beta_d = 0: v_r = v_l - rho_d w_l sin(psi_d) = 0.3 + 2 * 0.1 * sqrt(3)/2
    assert v_r == pytest.approx(0.3 + 0.1 * math.sqrt(3), abs=1e-15)
