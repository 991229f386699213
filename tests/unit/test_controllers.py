"""Leader and follower MPC controllers (eq. 53-79) in every linearisation: input limits, increment
bounds, steady state in the slot, a leader on its reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.controllers import LINEARIZATIONS, ControllerParams, FollowerController, LeaderController
from fleet.formation import Slot, desired_pose, formation_state
from fleet.kinematics import InputLimits, rollout, step, wrap_angles

T = 0.05
LIMITS = InputLimits(-0.5, 0.5, -0.5, 0.5, accel_mps2=1.5, alpha_radps2=3.0)
DU_MAX = np.array([LIMITS.accel_mps2 * T, LIMITS.alpha_radps2 * T])  # (0.075, 0.15) per period
NP, NC = 20, 8


def params(mode: str, **kw) -> ControllerParams:
    return ControllerParams(
        period_s=T, limits=LIMITS, horizon=NP, control_horizon=NC, linearization=mode, **kw
    )


def solver_tol(p: ControllerParams) -> float:
    """How far OSQP may leave a hard row: eps_abs + eps_rel * max(|Az|, |proj|). Without soft
    rows every row of A z is a move (<= du_max) or a cumulated move u~(i) - u~(k-1), bounded by
    the width of the box (1.0 here, plus the tolerance itself), so eps_abs + eps_rel * 1.01.
    Measured worst excess over 3600 random steps: 1.98e-4 at eps = 1e-4, right at the bound."""
    return p.eps_abs + p.eps_rel * 1.01 + 1e-12


def sat(u) -> np.ndarray:
    return np.array(LIMITS.clip(float(u[0]), float(u[1])))


def check_command(cmd, u_applied, tol: float, what: str) -> None:
    """The properties every command has, whatever the solver did:

    1. the command is inside the box exactly (it is clipped), and the raw command u_r + u~(k) is
       inside it to the solver tolerance (the QP bounds u~ by u_min - u_r .. u_max - u_r);
    2. with s = sat(u(k-1)), |u(k) - s| <= (a_max T, alpha_max T) + tol componentwise, raw and
       clipped: u~(k-1) is re-expressed as s - u_r(k) before the QP, so u(k) = s + du*(0) and the
       QP bounds |du*(0)|. So the increment bound holds whether or not u_r changed between
       steps; when u(k-1) is inside the box, s = u(k-1) and it reads |u(k) - u(k-1)| <= a_max T.
    """
    u = np.array([cmd.v_mps, cmd.omega_radps])
    raw = np.array([cmd.raw_v_mps, cmd.raw_omega_radps])
    assert np.all(np.isfinite(raw)), what
    assert np.all(u >= LIMITS.lower) and np.all(u <= LIMITS.upper), (what, u)
    assert np.all(raw >= LIMITS.lower - tol) and np.all(raw <= LIMITS.upper + tol), (what, raw)
    s = sat(u_applied)
    assert np.all(np.abs(raw - s) <= DU_MAX + tol), (what, raw - s, cmd.result.status)
    assert np.all(np.abs(u - s) <= DU_MAX + tol), (what, u - s)


# ---------------------------------------------------------------- limits and increments (property)

pose_st = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi))
u_any = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))  # inside and outside the box
u_box = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))


@settings(max_examples=12, deadline=None)
@given(
    pose=pose_st,
    parent=pose_st,
    slot=st.builds(Slot, st.floats(0.3, 2.0), st.floats(-math.pi, math.pi), st.floats(-0.3, 0.3)),
    parent_u=st.lists(u_box, min_size=6, max_size=6),  # the parent changes speed every step
    u0=u_any,
)
def test_follower_commands_respect_box_and_increment_bounds(pose, parent, slot, parent_u, u0) -> None:
    for mode in LINEARIZATIONS:
        p = params(mode)
        ctl = FollowerController(p, slot)
        tol = solver_tol(p)
        f, l_, u_applied = pose, parent, u0
        for k, pu in enumerate(parent_u):
            cmd = ctl.step(f, l_, pu, u_applied)
            check_command(cmd, u_applied, tol, f"{mode} step {k}")
            f = step(*f, cmd.v_mps, cmd.omega_radps, T)  # the applied velocity is fed back
            l_ = step(*l_, pu[0], pu[1], T)
            u_applied = (cmd.v_mps, cmd.omega_radps)


@st.composite
def leader_case(draw):
    start = draw(pose_st)
    n = NP + 1 + 6
    # a reference from smooth random inputs within the box, sampled by the exact ZOH
    v0, v1 = draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5))
    w0, w1 = draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5))
    s = np.linspace(0.0, 1.0, n)
    v = v0 + (v1 - v0) * s
    w = w0 + (w1 - w0) * s
    xs, ys, ths = rollout(*start, v[:-1], w[:-1], T)
    ref = np.column_stack([xs, ys, ths, v, w])
    offset = draw(st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi)))
    pose = (start[0] + offset[0], start[1] + offset[1], start[2] + offset[2])
    return ref, pose, draw(u_any)


@settings(max_examples=12, deadline=None)
@given(case=leader_case())
def test_leader_commands_respect_box_and_increment_bounds(case) -> None:
    ref, pose0, u0 = case
    for mode in LINEARIZATIONS:
        p = params(mode)
        ctl = LeaderController(p)
        tol = solver_tol(p)
        pose, u_applied = pose0, u0
        for k in range(6):
            cmd = ctl.step(pose, np.ascontiguousarray(ref[k : k + NP + 1]), u_applied)
            check_command(cmd, u_applied, tol, f"{mode} step {k}")
            pose = step(*pose, cmd.v_mps, cmd.omega_radps, T)
            u_applied = (cmd.v_mps, cmd.omega_radps)


@pytest.mark.parametrize("mode", LINEARIZATIONS)
def test_first_increment_bounded_from_inside_the_box(mode: str) -> None:
    """u(k-1) inside the box, u_r unchanged, a large error that wants a big jump: the first
    command moves by at most (a_max T, alpha_max T), and it does move by that much."""
    p = params(mode)
    # follower 1 m short of its slot behind a leader at 0.3 m/s: wants to speed up
    slot = Slot(1.0, math.pi)
    ctl = FollowerController(p, slot)
    u_prev = (0.3, 0.0)
    cmd = ctl.step((-2.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.3, 0.0), u_prev)
    dv = cmd.v_mps - u_prev[0]
    assert abs(dv) <= DU_MAX[0] + solver_tol(p)
    assert dv > 0.5 * DU_MAX[0]  # the bound is what limits it
    assert abs(cmd.omega_radps) <= DU_MAX[1] + solver_tol(p)
    # leader 1 m behind its reference on a straight line at 0.2 m/s
    xs, ys, ths = rollout(1.0, 0.0, 0.0, np.full(NP, 0.2), np.zeros(NP), T)
    ref = np.column_stack([xs, ys, ths, np.full(NP + 1, 0.2), np.zeros(NP + 1)])
    lead = LeaderController(p)
    cmd = lead.step((0.0, 0.0, 0.0), ref, (0.2, 0.0))
    dv = cmd.v_mps - 0.2
    assert abs(dv) <= DU_MAX[0] + solver_tol(p)
    assert dv > 0.5 * DU_MAX[0]


@pytest.mark.parametrize("mode", LINEARIZATIONS)
def test_increment_is_relative_to_the_saturated_previous_input(mode: str) -> None:
    """u(k-1) outside the box (v = 0.9 > v_max): the command is within du_max of sat(u(k-1)) =
    0.5, not of 0.9 (which would allow nothing inside the box at all)."""
    p = params(mode)
    ctl = FollowerController(p, Slot(1.0, math.pi))
    cmd = ctl.step((-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.3, 0.0), (0.9, 0.8))
    check_command(cmd, (0.9, 0.8), solver_tol(p), mode)
    assert cmd.v_mps <= 0.5 and cmd.v_mps >= 0.5 - DU_MAX[0] - solver_tol(p)
    assert cmd.omega_radps >= 0.5 - DU_MAX[1] - solver_tol(p)


# ---------------------------------------------------------------- steady state


@pytest.mark.parametrize("mode", LINEARIZATIONS)
@pytest.mark.parametrize(
    "rho_d, psi_d, v_l",
    [(1.0, math.pi, 0.3), (2.0, 4 * math.pi / 3, 0.3), (0.5, 2 * math.pi / 3, 0.4), (1.0, math.pi, -0.2)],
)
def test_follower_in_slot_behind_straight_leader_holds_leader_speed(mode, rho_d, psi_d, v_l) -> None:
    p = params(mode)
    slot = Slot(rho_d, psi_d, 0.0)
    ctl = FollowerController(p, slot)
    leader = (1.5, -0.7, 0.6)
    follower = desired_pose(leader, slot)
    u_applied = (v_l, 0.0)
    for k in range(15):
        cmd = ctl.step(follower, leader, (v_l, 0.0), u_applied)
        assert cmd.v_mps == pytest.approx(v_l, abs=1e-4), (k, cmd.result.status)
        assert cmd.omega_radps == pytest.approx(0.0, abs=1e-4), k
        np.testing.assert_allclose(cmd.error, 0.0, atol=1e-6)
        follower = step(*follower, cmd.v_mps, cmd.omega_radps, T)
        leader = step(*leader, v_l, 0.0, T)
        u_applied = (cmd.v_mps, cmd.omega_radps)
    # and it is still in its slot
    rho, psi, beta = formation_state(leader, follower)
    assert rho == pytest.approx(rho_d, abs=1e-4)
    assert abs(math.remainder(psi - psi_d, 2 * math.pi)) < 1e-4 and abs(beta) < 1e-4


def _constant_ref(start, v: float, w: float, n: int, wrap: bool = False) -> np.ndarray:
    xs, ys, ths = rollout(*start, np.full(n - 1, v), np.full(n - 1, w), T)
    if wrap:
        ths = wrap_angles(ths)
    return np.column_stack([xs, ys, ths, np.full(n, v), np.full(n, w)])


@pytest.mark.parametrize("mode", LINEARIZATIONS)
@pytest.mark.parametrize(
    "start, v, w, wrap",
    [
        ((0.0, 0.0, 0.0), 0.3, 0.0, False),  # the paper's straight line
        ((1.0, 2.0, 2.5), 0.3, 0.4, True),  # an arc whose wrapped heading crosses +-pi
        ((0.0, 0.0, -1.0), -0.2, -0.3, False),  # reversing on an arc
    ],
)
def test_leader_on_its_reference_gets_the_reference_input(mode, start, v, w, wrap) -> None:
    p = params(mode)
    ctl = LeaderController(p)
    ref = _constant_ref(start, v, w, NP + 1 + 15, wrap=wrap)
    pose = tuple(ref[0, :3])
    u_applied = (v, w)
    for k in range(15):
        cmd = ctl.step(pose, np.ascontiguousarray(ref[k : k + NP + 1]), u_applied)
        assert cmd.v_mps == pytest.approx(v, abs=1e-4), (k, cmd.result.status)
        assert cmd.omega_radps == pytest.approx(w, abs=1e-4), k
        pose = step(*pose, cmd.v_mps, cmd.omega_radps, T)
        u_applied = (cmd.v_mps, cmd.omega_radps)
    np.testing.assert_allclose(pose[:2], ref[15, :2], atol=1e-4)


@pytest.mark.parametrize("mode", ["paper", "reference", "measured"])
def test_frozen_leader_on_varying_reference_gets_its_current_input(mode) -> None:
    """The frozen models have no affine term: at xi = 0 and u~(k-1) = 0 the optimum is dU = 0,
    so the command is u_r(k) exactly even when the reference input changes further ahead."""
    p = params(mode)
    v = np.linspace(0.1, 0.45, NP + 1)
    w = np.linspace(-0.2, 0.3, NP + 1)
    xs, ys, ths = rollout(0.5, -0.5, 0.3, v[:-1], w[:-1], T)
    ref = np.column_stack([xs, ys, ths, v, w])
    cmd = LeaderController(p).step(tuple(ref[0, :3]), ref, (v[0], w[0]))
    assert (cmd.v_mps, cmd.omega_radps) == pytest.approx((v[0], w[0]), abs=1e-4)


# ---------------------------------------------------------------- compiled kernels


@settings(max_examples=10, deadline=None)
@given(pose=pose_st, parent=pose_st, pu=u_box, ua=u_box, case=leader_case())
def test_kernel_and_numpy_models_agree(pose, parent, pu, ua, case) -> None:
    """One step from fresh controllers with and without fleet._kernels gives the same QP."""
    ref, lpose, lu = case
    for mode in LINEARIZATIONS:
        p = params(mode)
        pairs = [
            (FollowerController(p, Slot(1.0, 4 * math.pi / 3), use_kernels=k) for k in (True, False)),
            (LeaderController(p, use_kernels=k) for k in (True, False)),
        ]
        for which, (a, b) in zip(("follower", "leader"), pairs):
            if which == "follower":
                ca, cb = a.step(pose, parent, pu, ua), b.step(pose, parent, pu, ua)
            else:
                r = np.ascontiguousarray(ref[: NP + 1])
                ca, cb = a.step(lpose, r, lu), b.step(lpose, r, lu)
            qa, qb = a.mpc.last_qp(), b.mpc.last_qp()
            for x, y in ((qa.theta, qb.theta), (qa.f, qb.f), (qa.P, qb.P), (qa.q, qb.q)):
                np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(y).max()), err_msg=f"{mode} {which}")
            np.testing.assert_allclose(ca.error, cb.error, atol=1e-12)


def test_trajectory_mode_accepts_integer_poses_and_any_ref_layout() -> None:
    p = params("trajectory")
    ref = _constant_ref((0.0, 0.0, 0.0), 0.3, 0.0, NP + 1)
    cmd = LeaderController(p).step((0, 0, 0), ref, (0.3, 0.0))
    assert cmd.v_mps == pytest.approx(0.3, abs=1e-4)
    wide = np.zeros((NP + 1, 7))
    wide[:, :5] = ref
    cmd = LeaderController(p).step((0.0, 0.0, 0.0), wide[:, :5], (0.3, 0.0))
    assert cmd.v_mps == pytest.approx(0.3, abs=1e-4)
    cmd = FollowerController(p, Slot(1.0, math.pi)).step((-1, 0, 0), (0, 0, 0), (0.3, 0.0), (0.3, 0.0))
    assert cmd.v_mps == pytest.approx(0.3, abs=1e-4)
