"""The condensed LTV-MPC (eq. 22-41): condensing against an explicit loop, the QP against an
independent cvxpy/CLARABEL solution, constraints, the inert slack and the closed-form optimum."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError
from fleet.mpc import CondensedLtvMpc, MpcSettings

# ---------------------------------------------------------------- explicit loop (the reference model)


def loop_predict(xi0, u_prev, A, B, c, du) -> np.ndarray:
    """xi(i+1) = A_i xi(i) + B_i u~(i) + c_i, u~(i) = u_prev + sum_{l <= min(i, Nc-1)} du(l).

    A: (Np, nx, nx), B: (Np, nx, nu), c: (Np, nx) or None, du: (Nc, nu). Returns (Np, nx),
    rows xi(1) .. xi(Np).
    """
    Np = A.shape[0]
    Nc = du.shape[0]
    xi = np.array(xi0, dtype=float)
    u = np.array(u_prev, dtype=float)
    out = np.empty((Np, xi.shape[0]))
    for i in range(Np):
        if i < Nc:
            u = u + du[i]  # held after Nc
        xi = A[i] @ xi + B[i] @ u + (0.0 if c is None else c[i])
        out[i] = xi
    return out


def loop_condense(xi0, u_prev, A, B, c, Nc: int) -> tuple[np.ndarray, np.ndarray]:
    """Theta (by unit moves through the loop) and the free response f (dU = 0)."""
    nx, nu = B.shape[1], B.shape[2]
    f = loop_predict(xi0, u_prev, A, B, c, np.zeros((Nc, nu))).ravel()
    theta = np.empty((f.size, Nc * nu))
    for j in range(Nc * nu):
        e = np.zeros(Nc * nu)
        e[j] = 1.0
        theta[:, j] = loop_predict(np.zeros(nx), np.zeros(nu), A, B, None, e.reshape(Nc, nu)).ravel()
    return theta, f


def _settings(nx, nu, Np, Nc, **kw) -> MpcSettings:
    base = dict(
        nx=nx, nu=nu, horizon=Np, control_horizon=Nc, q=(1.0,) * nx, r=(1.0,) * nu,
        slack_weight=10.0, du_max=(1.0,) * nu,
    )  # fmt: skip
    base.update(kw)
    return MpcSettings(**base)


# ---------------------------------------------------------------- condensing


@settings(max_examples=60, deadline=None)
@given(
    nx=st.integers(1, 4),
    nu=st.integers(1, 3),
    Np=st.integers(1, 14),
    nc_frac=st.floats(0.0, 1.0),
    frozen=st.booleans(),
    affine=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_condense_equals_explicit_loop(nx, nu, Np, nc_frac, frozen, affine, seed) -> None:
    Nc = max(1, min(Np, round(nc_frac * Np)))
    rng = np.random.default_rng(seed)
    if frozen:
        A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
        B = rng.standard_normal((nx, nu))
        A3, B3 = np.broadcast_to(A, (Np, nx, nx)), np.broadcast_to(B, (Np, nx, nu))
    else:
        A = A3 = np.eye(nx) + 0.1 * rng.standard_normal((Np, nx, nx))
        B = B3 = rng.standard_normal((Np, nx, nu))
    c = rng.standard_normal((Np, nx)) if affine else None
    xi0 = rng.standard_normal(nx)
    u_prev = rng.standard_normal(nu)
    du = rng.standard_normal((Nc, nu))
    mpc = CondensedLtvMpc(_settings(nx, nu, Np, Nc))
    theta, f = mpc.condense(xi0, u_prev, A, B, c)
    assert theta.shape == (Np * nx, Nc * nu) and f.shape == (Np * nx,)
    y = loop_predict(xi0, u_prev, A3, B3, c, du).ravel()
    scale = max(1.0, np.abs(y).max())
    np.testing.assert_allclose(theta @ du.ravel() + f, y, rtol=0, atol=1e-10 * scale)
    theta_l, f_l = loop_condense(xi0, u_prev, A3, B3, c, Nc)
    np.testing.assert_allclose(theta, theta_l, rtol=0, atol=1e-10 * max(1.0, np.abs(theta_l).max()))
    np.testing.assert_allclose(f, f_l, rtol=0, atol=1e-10 * max(1.0, np.abs(f_l).max()))
    # causality: move l cannot affect xi(i+1) for i < l
    for l_ in range(Nc):
        assert np.all(theta[: l_ * nx, l_ * nu : (l_ + 1) * nu] == 0.0)
    # a second call on the same object does not disturb the first result (shared buffers)
    theta_keep, f_keep = theta.copy(), f.copy()
    mpc.condense(-xi0, 2 * u_prev, A, 3 * B, None if c is None else -c)
    np.testing.assert_array_equal(theta, theta_keep)
    np.testing.assert_array_equal(f, f_keep)


def test_condense_paper_closed_form_frozen() -> None:
    """Frozen A, B, c = 0: Theta_(i,j) = S_(i-j) B with S_d = sum_{m<=d} A^m, summed over held moves."""
    rng = np.random.default_rng(5)
    nx, nu, Np, Nc = 3, 2, 6, 3
    A = np.eye(nx) + 0.2 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    mpc = CondensedLtvMpc(_settings(nx, nu, Np, Nc))
    theta, f = mpc.condense(np.zeros(nx), np.zeros(nu), A, B)
    np.testing.assert_array_equal(f, 0.0)
    S = [sum(np.linalg.matrix_power(A, m) for m in range(d + 1)) for d in range(Np)]
    for i in range(Np):  # Y row block i is xi(i+1)
        for j in range(Nc):
            want = S[i - j] @ B if i >= j else np.zeros((nx, nu))
            np.testing.assert_allclose(theta[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu], want, atol=1e-12)


def test_settings_validation() -> None:
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 11)
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 0)
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 5, q=(1.0, 1.0))
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 5, r=(1.0, 0.0))
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 5, du_max=(1.0, 0.0))
    with pytest.raises(ConfigError):
        _settings(3, 2, 10, 5, soft_lower=(3,))


# ---------------------------------------------------------------- random QP instances

NX, NU, NP, NC = 3, 2, 40, 15
TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000)


@dataclasses.dataclass
class Instance:
    settings: MpcSettings
    xi0: np.ndarray
    u_prev: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray | None
    u_lo: np.ndarray
    u_hi: np.ndarray
    y_lo: np.ndarray | None


def make_instance(seed: int, soft: bool, affine: bool = True, frozen: bool = False, **overrides) -> Instance:
    """A_i = I + 0.05 randn, B_i = 0.05 randn (or one frozen 2-D pair), c_i = 0.01 randn, random
    weights and du bounds, an input box around u_prev; optionally a binding soft bound on xi_0."""
    rng = np.random.default_rng(seed)
    A = np.eye(NX) + 0.05 * rng.standard_normal((NP, NX, NX))
    B = 0.05 * rng.standard_normal((NP, NX, NU))
    if frozen:
        # one A held for 40 steps compounds its growth: keep it marginally stable (rho(A) <= 1)
        A, B = A[0] / max(1.0, float(np.abs(np.linalg.eigvals(A[0])).max())), B[0].copy()
    c = 0.01 * rng.standard_normal((NP, NX)) if affine else None
    xi0 = rng.standard_normal(NX)
    u_prev = rng.uniform(-0.5, 0.5, NU)
    u_lo = u_prev - rng.uniform(0.05, 1.0, NU)  # the box contains u_prev: dU = 0 is feasible
    u_hi = u_prev + rng.uniform(0.05, 1.0, NU)
    kw = dict(
        nx=NX, nu=NU, horizon=NP, control_horizon=NC,
        q=tuple(rng.uniform(0.1, 10.0, NX)), r=tuple(rng.uniform(0.1, 10.0, NU)),
        slack_weight=float(rng.uniform(1.0, 100.0)), du_max=tuple(rng.uniform(0.02, 0.3, NU)),
        terminal_weight=float(rng.uniform(1.0, 5.0)), soft_lower=(0,) if soft else (),
    )  # fmt: skip
    kw.update(overrides)
    s = MpcSettings(**kw)
    y_lo = None
    if soft:
        # a lower bound on output 0 above its whole free response: binding, so eps* > 0
        f = loop_predict(xi0, u_prev, *_as3(A, B), c, np.zeros((NC, NU)))
        y_lo = np.full((NP, 1), f[:, 0].max() + 0.5)
    return Instance(s, xi0, u_prev, A, B, c, u_lo, u_hi, y_lo)


def _as3(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frozen 2-D (A, B) as the (Np, ...) stacks the explicit loop takes."""
    if A.ndim == 2:
        A = np.broadcast_to(A, (NP, *A.shape))
    if B.ndim == 2:
        B = np.broadcast_to(B, (NP, *B.shape))
    return A, B


def qbar_of(s: MpcSettings) -> np.ndarray:
    qb = np.tile(np.asarray(s.q, dtype=float), s.horizon)
    qb[-s.nx :] *= s.terminal_weight
    return qb


def solve_module(inst: Instance, use_kernels: bool = True, **overrides):
    s = dataclasses.replace(inst.settings, **overrides) if overrides else inst.settings
    mpc = CondensedLtvMpc(s, use_kernels=use_kernels)
    res = mpc.solve(inst.xi0, inst.u_prev, inst.A, inst.B, inst.u_lo, inst.u_hi, c=inst.c, y_lo=inst.y_lo)
    return mpc, res


def solve_cvxpy(inst: Instance) -> tuple[np.ndarray, float, float]:
    """The same QP written independently: prediction from the explicit loop, cost and constraints
    from the docstring of fleet.mpc. Returns (du (Nc, nu), eps, optimal J including f'Qf)."""
    cp = pytest.importorskip("cvxpy")
    s = inst.settings
    theta, f = loop_condense(inst.xi0, inst.u_prev, *_as3(inst.A, inst.B), inst.c, s.control_horizon)
    nd = s.control_horizon * s.nu
    du = cp.Variable(nd)
    eps = cp.Variable()
    Y = theta @ du + f
    U = np.tile(inst.u_prev, s.control_horizon) + np.kron(np.tril(np.ones((NC, NC))), np.eye(NU)) @ du
    cons = [
        cp.abs(du) <= np.tile(s.du_max, s.control_horizon),
        U >= np.tile(inst.u_lo, s.control_horizon),
        U <= np.tile(inst.u_hi, s.control_horizon),
        eps >= 0,
    ]
    for j, o in enumerate(s.soft_lower):
        if inst.y_lo is not None:
            cons.append(Y[o :: s.nx] >= inst.y_lo[:, j] - eps)
    cost = (
        cp.sum_squares(cp.multiply(np.sqrt(qbar_of(s)), Y))
        + cp.sum_squares(cp.multiply(np.sqrt(np.tile(s.r, s.control_horizon)), du))
        + s.slack_weight * cp.square(eps)
    )
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10)
    assert prob.status == cp.OPTIMAL
    return du.value.reshape(s.control_horizon, s.nu), float(eps.value), float(prob.value)


def qp_objective(mpc: CondensedLtvMpc, res, inst: Instance) -> float:
    """last_qp()'s objective 0.5 z'Pz + q'z at our solution, plus the constant f'Qf it leaves out."""
    qp = mpc.last_qp()
    z = np.concatenate([res.du.ravel(), [res.slack]])
    _, f = loop_condense(inst.xi0, inst.u_prev, *_as3(inst.A, inst.B), inst.c, inst.settings.control_horizon)
    return float(0.5 * z @ qp.P @ z + qp.q @ z + f @ (qbar_of(inst.settings) * f))


@functools.lru_cache(maxsize=None)
def reference_case(seed: int, soft: bool) -> tuple[Instance, np.ndarray, float, float]:
    """Instance `seed` (some affine, some frozen 2-D) and its independent cvxpy optimum."""
    inst = make_instance(seed, soft, affine=seed % 3 != 0, frozen=seed % 4 == 3)
    du, eps, J = solve_cvxpy(inst)
    return inst, du, eps, J


# How close can OSQP be expected to get? It stops when its unscaled residuals are below
# eps_abs + eps_rel * (problem scale). On these instances the gradient scale |q|_inf is ~1e2, the
# curvature lambda_min(P) ~1.5 and cond(P) up to ~2e3, so an iterate that passes the test can sit
# ~eps * 1e2 / 1.5 from the optimum, times a conditioning factor. Measured on random instances
# of this family against CLARABEL at 1e-12:
#   eps = 1e-6 (500 instances, OSQP scaling 1 and 10): |du - du*|_inf worst 5.6e-4, median 2e-6;
#               |J - J*| / |J*| worst 1.4e-4
#   eps = 1e-4 (200, scaling 1): |du - du*|_inf worst 8.8e-3, median 2e-4; |J - J*|/|J*| 1.8e-4
#   eps = 1e-9 (200, scaling 1): |du - du*|_inf worst 1.6e-7;              |J - J*|/|J*| 2.1e-9
# So "du to 1e-4 at eps = 1e-6" is not an honest tolerance: 1e3 * eps is. The formulation itself
# (weights, indices, signs, bounds) is pinned at eps = 1e-9 to 1e-6, where any modelling error
# would show up orders of magnitude above the solver's noise.
OSQP_DU_TOL_PER_EPS = 1e3
TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=100_000)
TIGHT_DU_TOL = 1e-6
TIGHT_J_RTOL = 1e-8
EPS6 = dict(eps_abs=1e-6, eps_rel=1e-6)

SEEDS = range(12)


def _primal_bound(s: MpcSettings, mpc: CondensedLtvMpc, res) -> float:
    """OSQP's own primal guarantee: |Az - proj_[l,u](Az)|_inf <= eps_abs + eps_rel * max(|Az|, |proj|)."""
    qp = mpc.last_qp()
    z = np.concatenate([res.du.ravel(), [res.slack]])
    return s.eps_abs + s.eps_rel * max(1.0, float(np.abs(qp.A @ z).max())) + 1e-12


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_mpc_matches_independent_qp_tight(seed: int, soft: bool) -> None:
    inst, du_ref, eps_ref, J_ref = reference_case(seed, soft)
    mpc, res = solve_module(inst, **TIGHT)
    assert res.ok, res.status
    np.testing.assert_allclose(res.du, du_ref, rtol=0, atol=TIGHT_DU_TOL)
    if soft:
        assert res.slack > 0.1  # the soft bound is binding: the slack carries it
        assert res.slack == pytest.approx(eps_ref, abs=TIGHT_DU_TOL)
    else:
        # an interior-point solver leaves eps ~ sqrt(its gap / rho_eps) above its bound eps >= 0,
        # so cvxpy's eps is only ~1e-6; ours, from a first-order method, is 0
        assert res.slack < 1e-8 and eps_ref < 1e-4
    assert qp_objective(mpc, res, inst) == pytest.approx(J_ref, rel=TIGHT_J_RTOL, abs=TIGHT_J_RTOL)
    _check_solution(inst, res, tol=1e-5)


@pytest.mark.parametrize("eps", [1e-6, None], ids=["eps1e-6", "module-default"])
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_mpc_matches_independent_qp_at_solver_tolerance(seed: int, soft: bool, eps: float | None) -> None:
    inst, du_ref, eps_ref, J_ref = reference_case(seed, soft)
    over = {} if eps is None else dict(eps_abs=eps, eps_rel=eps)
    mpc, res = solve_module(inst, **over)
    s = mpc.settings
    assert res.ok, res.status
    tol = OSQP_DU_TOL_PER_EPS * max(s.eps_abs, s.eps_rel)
    np.testing.assert_allclose(res.du, du_ref, rtol=0, atol=tol)
    if soft:
        assert res.slack == pytest.approx(eps_ref, abs=tol)
    else:
        assert res.slack < 1e-6
    assert qp_objective(mpc, res, inst) == pytest.approx(J_ref, rel=tol, abs=tol)
    # constraints hold to OSQP's primal guarantee; with soft output rows |Az| ~ 10-300, so at
    # eps = 1e-6 the input box may be off by a few 1e-5 and at eps = 1e-4 by a few 1e-3
    _check_solution(inst, res, tol=_primal_bound(s, mpc, res))


def _check_solution(inst: Instance, res, tol: float) -> None:
    """Input box of u~ over the control horizon, |du| <= du_max, u~ and prediction as implied."""
    s = inst.settings
    du_max = np.asarray(s.du_max)
    assert np.all(np.abs(res.du) <= du_max + tol), (np.abs(res.du) - du_max).max()
    u_t = inst.u_prev + np.cumsum(res.du, axis=0)  # u~(k .. k+Nc-1)
    assert np.all(u_t >= inst.u_lo - tol), (u_t - inst.u_lo).min()
    assert np.all(u_t <= inst.u_hi + tol), (u_t - inst.u_hi).max()
    # the result's u~ and prediction are those implied by du (u~ held after Nc)
    np.testing.assert_allclose(res.u_tilde[: s.control_horizon], u_t, atol=1e-12)
    held = np.broadcast_to(u_t[-1], (s.horizon - s.control_horizon, s.nu))
    np.testing.assert_allclose(res.u_tilde[s.control_horizon :], held, atol=1e-12)
    y = loop_predict(inst.xi0, inst.u_prev, *_as3(inst.A, inst.B), inst.c, res.du)
    np.testing.assert_allclose(res.predicted, y, rtol=0, atol=1e-10 * max(1.0, np.abs(y).max()))
    if inst.y_lo is not None:
        for j, o in enumerate(s.soft_lower):  # y_lo - eps <= y
            assert np.all(y[:, o] >= inst.y_lo[:, j] - res.slack - tol), (y[:, o] - inst.y_lo[:, j] + res.slack).min()


@pytest.mark.parametrize("use_kernels", [True, False], ids=["kernel", "numpy"])
@pytest.mark.parametrize("seed", range(4))
def test_last_qp_is_the_condensed_problem(seed: int, use_kernels: bool) -> None:
    """P = 2 [[Theta'Q Theta + R, 0], [0, rho_eps]], q = [2 Theta'Q f; 0], Theta, f from the loop."""
    inst = make_instance(seed, soft=True, frozen=seed % 2 == 1)
    mpc, res = solve_module(inst, use_kernels=use_kernels)
    qp = mpc.last_qp()
    s = inst.settings
    theta, f = loop_condense(inst.xi0, inst.u_prev, *_as3(inst.A, inst.B), inst.c, s.control_horizon)
    nd = s.control_horizon * s.nu
    assert qp.nz == nd + 1
    np.testing.assert_allclose(qp.theta, theta, rtol=0, atol=1e-12 * max(1.0, np.abs(theta).max()))
    np.testing.assert_allclose(qp.f, f, rtol=0, atol=1e-12 * max(1.0, np.abs(f).max()))
    Qb = qbar_of(s)
    H = 2.0 * (theta.T @ (Qb[:, None] * theta) + np.diag(np.tile(s.r, s.control_horizon)))
    np.testing.assert_allclose(qp.P[:nd, :nd], H, rtol=1e-12, atol=1e-12 * np.abs(H).max())
    np.testing.assert_array_equal(qp.P[:nd, nd], 0.0)
    np.testing.assert_array_equal(qp.P[nd, :nd], 0.0)
    assert qp.P[nd, nd] == 2.0 * s.slack_weight
    g = 2.0 * theta.T @ (Qb * f)
    np.testing.assert_allclose(qp.q[:nd], g, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(g).max()))
    assert qp.q[nd] == 0.0
    # the bounds: |du| <= du_max, u_lo - u_prev <= cum dU <= u_hi - u_prev, y_lo - f <= theta_o dU + eps
    np.testing.assert_allclose(qp.l[:nd], -np.tile(s.du_max, s.control_horizon))
    np.testing.assert_allclose(qp.u[:nd], np.tile(s.du_max, s.control_horizon))
    np.testing.assert_allclose(qp.l[nd : 2 * nd], np.tile(inst.u_lo - inst.u_prev, s.control_horizon))
    np.testing.assert_allclose(qp.u[nd : 2 * nd], np.tile(inst.u_hi - inst.u_prev, s.control_horizon))
    np.testing.assert_allclose(qp.A[2 * nd : 2 * nd + NP, :nd], theta[0::NX], atol=1e-12 * max(1.0, np.abs(theta).max()))
    np.testing.assert_array_equal(qp.A[2 * nd : 2 * nd + NP, nd], 1.0)
    np.testing.assert_allclose(qp.l[2 * nd : 2 * nd + NP], inst.y_lo[:, 0] - f[0::NX], atol=1e-12 * max(1.0, np.abs(f).max()))
    # our z lies in that feasible set, to OSQP's primal guarantee
    z = np.concatenate([res.du.ravel(), [res.slack]])
    Az = qp.A @ z
    tol = _primal_bound(s, mpc, res)
    assert np.all(Az >= qp.l - tol) and np.all(Az <= qp.u + tol)


@pytest.mark.parametrize("seed", range(4))
def test_kernel_and_numpy_paths_agree(seed: int) -> None:
    """The compiled condensing and QP values (fleet._kernels.build_qp, qp_values) equal the
    numpy reference."""
    inst = make_instance(seed, soft=True, affine=seed % 2 == 0, frozen=seed >= 2)
    m_k, r_k = solve_module(inst, use_kernels=True, **TIGHT)
    m_n, r_n = solve_module(inst, use_kernels=False, **TIGHT)
    _assert_same_qp(m_k.last_qp(), m_n.last_qp())
    np.testing.assert_allclose(r_k.du, r_n.du, atol=1e-7)


def _assert_same_qp(qk, qn) -> None:
    for a, b in ((qk.theta, qn.theta), (qk.f, qn.f), (qk.P, qn.P), (qk.q, qn.q), (qk.A, qn.A), (qk.l, qn.l), (qk.u, qn.u)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(b[np.isfinite(b)]).max()))


@pytest.mark.parametrize("seed", range(3))
def test_kernel_and_numpy_agree_with_soft_bounds_on_both_sides(seed: int) -> None:
    """Two soft lower outputs (one without a bound given: -inf) and a soft upper one, a bound
    row with a NaN-free finite value and one beyond OSQP's infinity: the same rows, bounds,
    values and solution from qp_values as from the numpy reference."""
    inst = make_instance(seed, soft=False)
    s = dataclasses.replace(inst.settings, soft_lower=(0, 2), soft_upper=(1,), **TIGHT)
    rng = np.random.default_rng(100 + seed)
    y_lo = np.column_stack([rng.uniform(-1.0, 1.0, NP), np.full(NP, -1e40)])  # column 2: below -inf
    y_hi = rng.uniform(0.5, 2.0, (NP, 1))
    y_hi[3] = 1e40  # above OSQP's infinity: clipped to it
    got = []
    for k in (True, False):
        mpc = CondensedLtvMpc(s, use_kernels=k)
        res = mpc.solve(inst.xi0, inst.u_prev, inst.A, inst.B, inst.u_lo, inst.u_hi, c=inst.c, y_lo=y_lo, y_hi=y_hi)
        got.append((mpc.last_qp(), res))
    (qk, rk), (qn, rn) = got
    _assert_same_qp(qk, qn)
    assert qk.u[2 * NC * NU + 2 * NP + 3] == 1e30 and qk.l[2 * NC * NU + NP] == -1e30
    assert rk.ok and rn.ok
    np.testing.assert_allclose(rk.du, rn.du, atol=1e-6)


@pytest.mark.parametrize("use_kernels", [True, False], ids=["kernel", "numpy"])
@pytest.mark.parametrize("bad", ["huge", "nan"])
def test_an_ill_conditioned_or_nan_model_is_refused_not_solved(use_kernels: bool, bad: str) -> None:
    """A model whose H would exceed what OSQP factorises (or holds a NaN) is refused by both
    paths with the same status, holding u~(k-1)."""
    inst = make_instance(0, soft=True)
    B = np.array(inst.B)
    B[5, 0, 0] = 1e8 if bad == "huge" else math.nan
    mpc = CondensedLtvMpc(inst.settings, use_kernels=use_kernels)
    res = mpc.solve(inst.xi0, inst.u_prev, inst.A, B, inst.u_lo, inst.u_hi, c=inst.c, y_lo=inst.y_lo)
    assert not res.ok and res.status == "ill-conditioned model"
    assert np.all(res.du == 0.0)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("eps", [1e-9, 1e-6], ids=["tight", "eps1e-6"])
def test_interior_optimum_is_the_closed_form(seed: int, eps: float) -> None:
    """Wide bounds, no output bounds: du* = -H^-1 g from the loop's Theta and f."""
    inst = make_instance(seed, soft=False, frozen=seed % 2 == 1, du_max=(10.0, 10.0))
    inst.u_lo = inst.u_prev - 100.0
    inst.u_hi = inst.u_prev + 100.0
    s = inst.settings
    theta, f = loop_condense(inst.xi0, inst.u_prev, *_as3(inst.A, inst.B), inst.c, s.control_horizon)
    Qb = qbar_of(s)
    H = 2.0 * (theta.T @ (Qb[:, None] * theta) + np.diag(np.tile(s.r, s.control_horizon)))
    g = 2.0 * theta.T @ (Qb * f)
    du_star = -np.linalg.solve(H, g).reshape(s.control_horizon, s.nu)
    # the optimum is interior (so the closed form is the QP's solution)
    assert np.abs(du_star).max() < 0.5 * 10.0
    assert np.abs(np.cumsum(du_star, axis=0)).max() < 50.0
    _, res = solve_module(inst, eps_abs=eps, eps_rel=eps, max_iter=100_000)
    assert res.ok, res.status
    # no constraint is active, so du - du* = H^-1 (H du + g), and OSQP stops once the gradient
    # residual is below eps_abs + eps_rel * max(|g|, |H du|) (inf-norm): an a-posteriori bound
    nd = du_star.size
    resid_tol = eps + eps * max(np.abs(g).max(), np.abs(H @ du_star.ravel()).max())
    tol = np.sqrt(nd) * resid_tol / np.linalg.eigvalsh(H).min()  # measured err / tol <= 0.35
    np.testing.assert_allclose(res.du, du_star, rtol=0, atol=tol)
    if eps <= 1e-9:
        np.testing.assert_allclose(res.du, du_star, rtol=0, atol=TIGHT_DU_TOL)
    assert res.slack < 1e-8


@pytest.mark.parametrize("seed", range(4))
def test_slack_inert_without_output_bounds(seed: int) -> None:
    """soft_lower configured but no y_lo given: the bounds are -inf and eps* = 0."""
    inst = make_instance(seed, soft=True)
    inst.y_lo = None
    _, res = solve_module(inst, **TIGHT)
    assert res.ok, res.status
    assert res.slack < 1e-8
    # and the same du as the problem without soft rows at all
    hard = dataclasses.replace(inst, settings=dataclasses.replace(inst.settings, soft_lower=()))
    _, res_hard = solve_module(hard, **TIGHT)
    np.testing.assert_allclose(res.du, res_hard.du, atol=TIGHT_DU_TOL)


def test_warm_started_resolve_tracks_new_data() -> None:
    """Solving a second, different instance on the same object gives that instance's optimum."""
    a = make_instance(1, soft=True)
    b = make_instance(2, soft=True)
    settings_ = dataclasses.replace(a.settings, **TIGHT)
    mpc = CondensedLtvMpc(settings_)
    mpc.solve(a.xi0, a.u_prev, a.A, a.B, a.u_lo, a.u_hi, c=a.c, y_lo=a.y_lo)
    b.settings = settings_  # a's weights, b's data
    res = mpc.solve(b.xi0, b.u_prev, b.A, b.B, b.u_lo, b.u_hi, c=b.c, y_lo=b.y_lo)
    _, fresh = solve_module(b)
    assert res.ok
    np.testing.assert_allclose(res.du, fresh.du, atol=TIGHT_DU_TOL)
    assert res.slack == pytest.approx(fresh.slack, abs=TIGHT_DU_TOL)


def test_solve_accepts_any_array_layout() -> None:
    inst = make_instance(3, soft=False, frozen=True)
    want = solve_module(inst, use_kernels=False, **TIGHT)[1].du
    mpc = CondensedLtvMpc(dataclasses.replace(inst.settings, **TIGHT))
    for A, B in (
        (np.asfortranarray(inst.A), inst.B),
        (np.broadcast_to(inst.A, (NP, NX, NX)), np.broadcast_to(inst.B, (NP, NX, NU))),
    ):
        res = mpc.solve(inst.xi0, inst.u_prev, A, B, inst.u_lo, inst.u_hi, c=inst.c)
        np.testing.assert_allclose(res.du, want, atol=1e-6)
    # an integer u_prev (e.g. [0, 0]) is a valid array argument too
    res = mpc.solve(inst.xi0, np.array([0, 0]), inst.A, inst.B, -np.ones(2), np.ones(2), c=inst.c)
    assert res.ok
