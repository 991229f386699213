"""The leader trajectory-tracking MPC (eq. 53-66) and the follower formation MPC (eq. 67-79).

Both are thin layers over fleet.mpc.CondensedLtvMpc: they form the error state, the reference
input and the linear model, apply the feasibility fix of NOTES.md and turn the increment into a
command. The same objects run inside `tcr sim`, inside every agent and in the benchmarks.

Linearisation ("where is the Jacobian evaluated", MpcConfig.linearization):

- "paper":     the printed form. Leader: A_k at the reference (th_r, v_r). Follower: a_ij at the
               measured psi, beta but the desired rho_d, with v_f = v_r (diverges in Case 2).
- "reference": A_k at the reference (leader) or at the slot (rho_d, psi_d, beta_d), v_f = v_r.
- "measured":  A_k at the measured state (leader: measured th, last applied v; follower: measured
               rho, psi, beta, v_f = v_r).
  These three freeze A_k, B_k over the horizon and drop the affine term, as printed.
- "trajectory": ours. Linearise along the nominal trajectory predicted from the previous
               solution (shifted by one step): the nominal states come from the exact nonlinear
               rollout, A_i and B_i are evaluated at every predicted step, and the affine term
               c_i = xi_nom(i+1) - A_i xi_nom(i) - B_i u~_nom(i) keeps the model exact along it
               (one real-time iteration of nonlinear MPC per period).

u~ is measured against the reference input at the current step, u_r(k), over the whole horizon
(the paper's form), so the box u_min - u_r(k) <= u~ <= u_max - u_r(k) is the exact input box and
u~(k-1) = clip(u(k-1)) - u_r(k) makes dU = 0 feasible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from fleet.formation import Slot, formation_jacobians, formation_state, reference_input
from fleet.kernels import kernels
from fleet.kinematics import InputLimits, rollout, wrap_angle
from fleet.mpc import CondensedLtvMpc, MpcResult, MpcSettings

Linearization = Literal["paper", "reference", "measured", "trajectory"]
LINEARIZATIONS: tuple[str, ...] = ("paper", "reference", "measured", "trajectory")
#: the follower's Jacobians floor rho here: (rho, psi) are singular at rho = 0
RHO_FLOOR_M = 0.05


@dataclass(frozen=True)
class ControllerParams:
    """What a controller needs besides its state: period, limits, weights, linearisation."""

    period_s: float
    limits: InputLimits
    horizon: int = 40
    control_horizon: int = 15
    q: tuple[float, float, float] = (1.0, 10.0, 0.1)
    r: tuple[float, float] = (1.0, 1.0)
    slack_weight: float = 10.0
    linearization: Linearization = "trajectory"
    min_separation_m: float = 0.0  # follower only: soft lower bound on rho (eq. 38); 0 = off
    terminal_weight: float = 1.0  # Q at the end of the horizon scaled by this (1 = the paper)
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 4000
    polish: bool = False

    def mpc_settings(self, soft_lower: tuple[int, ...] = ()) -> MpcSettings:
        lim = self.limits
        return MpcSettings(
            nx=3,
            nu=2,
            horizon=self.horizon,
            control_horizon=self.control_horizon,
            q=tuple(self.q),
            r=tuple(self.r),
            slack_weight=self.slack_weight,
            # |du| <= a_max T (a choice: the paper gives no increment bounds)
            du_max=(lim.accel_mps2 * self.period_s, lim.alpha_radps2 * self.period_s),
            soft_lower=soft_lower,
            terminal_weight=self.terminal_weight,
            eps_abs=self.eps_abs,
            eps_rel=self.eps_rel,
            max_iter=self.max_iter,
            polish=self.polish,
        )


@dataclass(frozen=True, slots=True)
class Command:
    """A controller's output for one period."""

    v_mps: float
    omega_radps: float
    raw_v_mps: float  # before the final saturation (a bound violation if they differ)
    raw_omega_radps: float
    error: tuple[float, float, float]  # the error state xi(k) the controller saw
    result: MpcResult


class _Base:
    def __init__(
        self, params: ControllerParams, soft_lower: tuple[int, ...] = (), use_kernels: bool = True
    ) -> None:
        self.params = params
        self.mpc = CondensedLtvMpc(params.mpc_settings(soft_lower), use_kernels=use_kernels)
        self._kern = kernels if use_kernels else None
        self._lo = params.limits.lower
        self._hi = params.limits.upper
        self._nominal: np.ndarray | None = None  # (Np, 2) absolute inputs predicted for k..k+Np-1

    def _model_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh (Np,3,3), (Np,3,2), (Np,3) arrays for a kernel to fill."""
        Np = self.params.horizon
        return np.empty((Np, 3, 3)), np.empty((Np, 3, 2)), np.empty((Np, 3))

    def reset(self) -> None:
        """Forget the previous solution (a new plan or slot)."""
        self._nominal = None

    def _u_tilde_prev(self, u_applied: tuple[float, float], u_r: np.ndarray) -> np.ndarray:
        # feasibility fix: re-express u~(k-1) against u_r(k), inside the input box
        v, w = self.params.limits.clip(float(u_applied[0]), float(u_applied[1]))
        return np.array((v - u_r[0], w - u_r[1]))

    def _shifted_nominal(self, u_ref: np.ndarray) -> np.ndarray:
        """The previous solution's inputs for k .. k+Np-1, or u_r held if there is none."""
        Np = self.params.horizon
        if self._nominal is None:
            return np.broadcast_to(np.clip(u_ref, self._lo, self._hi), (Np, 2)).copy()
        nom = np.empty((Np, 2))
        nom[:-1] = self._nominal[1:]
        nom[-1] = self._nominal[-1]
        return nom

    def _finish(self, res: MpcResult, u_prev: np.ndarray, u_r: np.ndarray, xi0: np.ndarray) -> Command:
        u_tilde = u_prev + res.du[0]  # u~(k) = u~(k-1) + du*(k)
        raw = u_r + u_tilde  # u(k) = u_r(k) + u~(k)
        v, w = self.params.limits.clip(float(raw[0]), float(raw[1]))
        nom = u_r + res.u_tilde
        self._nominal = np.minimum(np.maximum(nom, self._lo, out=nom), self._hi, out=nom)
        return Command(v, w, float(raw[0]), float(raw[1]), (float(xi0[0]), float(xi0[1]), float(xi0[2])), res)


class LeaderController(_Base):
    """Trajectory tracking of a planned reference (eq. 53-66)."""

    def step(
        self, pose: tuple[float, float, float], ref: np.ndarray, u_applied: tuple[float, float]
    ) -> Command:
        """One period. ref: (Np+1, 5) rows x, y, theta, v, omega for steps k .. k+Np."""
        p = self.params
        T = p.period_s
        x, y, th = pose
        # xi = [x - x_r, y - y_r, wrap(th - th_r)]  (eq. 53)
        xi0 = np.array([x - ref[0, 0], y - ref[0, 1], wrap_angle(th - ref[0, 2])])
        u_r = ref[0, 3:5].copy()
        u_prev = self._u_tilde_prev(u_applied, u_r)
        c = None
        if p.linearization == "trajectory":
            nom = self._shifted_nominal(u_r)
            A, B, c = self._along_nominal(pose, ref, nom, xi0, u_r)
        else:
            if p.linearization == "measured":
                th_lin, v_lin = th, float(np.clip(u_applied[0], self._lo[0], self._hi[0]))
            else:  # "paper" and "reference" coincide for the leader (eq. 54 is printed correctly)
                th_lin, v_lin = float(ref[0, 2]), float(ref[0, 3])
            A, B = _unicycle_jacobians(np.array([th_lin]), np.array([v_lin]), T)
            A, B = A[0], B[0]
        res = self.mpc.solve(xi0, u_prev, A, B, self._lo - u_r, self._hi - u_r, c=c)
        return self._finish(res, u_prev, u_r, xi0)

    def _along_nominal(
        self, pose: tuple[float, float, float], ref: np.ndarray, nom: np.ndarray, xi0: np.ndarray, u_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A_i, B_i, c_i of the leader on the nominal inputs nom against the reference."""
        T = self.params.period_s
        if self._kern is not None:  # the numpy below, in C
            A, B, c = self._model_buffers()
            ref = np.ascontiguousarray(ref, dtype=float)
            self._kern.leader_model(np.array(pose, dtype=float), ref, nom, T, xi0, u_r, A, B, c)
            return A, B, c
        xs, ys, ths = rollout(*pose, nom[:, 0], nom[:, 1], T)
        dth = np.diff(ths - ref[:, 2])
        e_th = xi0[2] + np.concatenate(([0.0], np.cumsum((dth + np.pi) % (2 * np.pi) - np.pi)))
        xi_nom = np.stack([xs - ref[:, 0], ys - ref[:, 1], e_th], axis=1)  # (Np+1, 3)
        A, B = _unicycle_jacobians(ths[:-1], nom[:, 0], T)
        # c_i = xi_nom(i+1) - A_i xi_nom(i) - B_i (u_nom(i) - u_r(k))
        c = xi_nom[1:] - (A @ xi_nom[:-1, :, None])[:, :, 0] - (B @ (nom - u_r)[:, :, None])[:, :, 0]
        return A, B, c


class FollowerController(_Base):
    """Formation keeping in (rho, psi, beta) relative to a parent (eq. 67-79)."""

    def __init__(self, params: ControllerParams, slot: Slot, use_kernels: bool = True) -> None:
        soft = (0,) if params.min_separation_m > 0.0 else ()
        super().__init__(params, soft_lower=soft, use_kernels=use_kernels)
        self.slot = slot
        self._y_lo = (
            np.full((params.horizon, 1), params.min_separation_m - slot.rho_m) if soft else None
        )

    def set_slot(self, slot: Slot) -> None:
        self.slot = slot
        if self._y_lo is not None:
            self._y_lo[:] = self.params.min_separation_m - slot.rho_m
        self.reset()

    def step(
        self,
        pose: tuple[float, float, float],
        parent_pose: tuple[float, float, float],
        parent_u: tuple[float, float],
        u_applied: tuple[float, float],
    ) -> Command:
        """One period, from the follower's pose, its parent's pose and applied (v, w)."""
        p, slot = self.params, self.slot
        T = p.period_s
        v_l, w_l = parent_u
        rho, psi, beta = formation_state(parent_pose, pose)
        # xi = [rho - rho_d, wrap(psi - psi_d), wrap(beta - beta_d)]  (eq. 68)
        xi0 = np.array(
            [rho - slot.rho_m, wrap_angle(psi - slot.psi_rad), wrap_angle(beta - slot.beta_rad)]
        )
        u_r = np.array(reference_input(slot, v_l, w_l))
        u_prev = self._u_tilde_prev(u_applied, u_r)
        c = None
        if p.linearization == "trajectory":
            if self._nominal is None:
                return self._first_step(pose, parent_pose, v_l, w_l, xi0, u_r, u_prev)
            nom = self._shifted_nominal(u_r)
            A, B, c = self._along_nominal(pose, parent_pose, v_l, w_l, nom, xi0, u_r)
        else:
            if p.linearization == "paper":
                pt = (slot.rho_m, psi, beta)  # measured angles, desired rho (the printed mix)
            elif p.linearization == "reference":
                pt = (slot.rho_m, slot.psi_rad, slot.beta_rad)
            else:  # measured
                pt = (rho, psi, beta)
            Ac, Bc = formation_jacobians(pt[0], pt[1], pt[2], v_l, u_r[0])
            A = np.eye(3) + T * Ac  # A_k = I + T A (the printed follower A_k is undiscretised)
            B = T * Bc  # B_k = T B
        res = self.mpc.solve(
            xi0, u_prev, A, B, self._lo - u_r, self._hi - u_r, c=c, y_lo=self._y_lo
        )
        return self._finish(res, u_prev, u_r, xi0)

    def _first_step(self, pose, parent_pose, v_l, w_l, xi0, u_r, u_prev) -> Command:
        """No previous solution: one SQP iteration from each of a few constant-input guesses
        (the reference input, full speed ahead and astern, turning either way), keeping the
        one whose input sequence has the lowest cost on the nonlinear model. A single guess
        gets caught in the local minimum it starts next to (e.g. looping forward round the
        leader when reversing into the slot is twice as fast)."""
        lim = self.params.limits
        guesses = [u_r]
        for v in (lim.v_min, lim.v_max):
            for w in (0.0, lim.w_min, lim.w_max):
                guesses.append(np.array([v, w]))
        best: tuple[float, np.ndarray] | None = None  # (cost, guess)
        last = None
        for g in guesses:
            nom = np.broadcast_to(np.clip(g, self._lo, self._hi), (self.params.horizon, 2)).copy()
            A, B, c = self._along_nominal(pose, parent_pose, v_l, w_l, nom, xi0, u_r)
            res = self.mpc.solve(xi0, u_prev, A, B, self._lo - u_r, self._hi - u_r, c=c, y_lo=self._y_lo)
            last = (nom, res)
            if not res.ok:
                continue
            useq = np.clip(u_r + res.u_tilde, self._lo, self._hi)
            cost = self._true_cost(pose, parent_pose, v_l, w_l, useq, xi0, res)
            if best is None or cost < best[0]:
                best = (cost, nom)
        if best is None:  # every guess failed: hold u~(k-1), as any failed solve does
            res = self.mpc.solve(xi0, u_prev, np.eye(3), np.zeros((3, 2)), self._lo - u_r, self._hi - u_r)
            return self._finish(res, u_prev, u_r, xi0)
        nom, res = last  # type: ignore[misc]
        if nom is not best[1]:
            # solve the winner's QP again, so the solver's warm start and last_qp() are the QP
            # this command comes from (one solver serves all the guesses)
            A, B, c = self._along_nominal(pose, parent_pose, v_l, w_l, best[1], xi0, u_r)
            res = self.mpc.solve(xi0, u_prev, A, B, self._lo - u_r, self._hi - u_r, c=c, y_lo=self._y_lo)
        return self._finish(res, u_prev, u_r, xi0)

    def _true_cost(self, pose, parent_pose, v_l, w_l, useq, xi0, res) -> float:
        xi = self._predict(pose, parent_pose, v_l, w_l, useq, xi0)[0][1:]
        q = np.asarray(self.params.q)
        r = np.asarray(self.params.r)
        return float((xi**2 @ q).sum() + ((res.du**2) @ r).sum())

    def _predict(self, pose, parent_pose, v_l, w_l, nom, xi0):
        """Formation errors along the nominal (parent holding (v_l, w_l), follower on nom)."""
        p, slot = self.params, self.slot
        T, Np = p.period_s, p.horizon
        xl, yl, thl = rollout(*parent_pose, np.full(Np, v_l), np.full(Np, w_l), T)
        xf, yf, thf = rollout(*pose, nom[:, 0], nom[:, 1], T)
        dx, dy = xl - xf, yl - yf
        rho = np.hypot(dx, dy)
        psi_raw = np.arctan2(dy, dx) - thl  # + pi, and psi_d, are constant offsets
        dpsi = np.diff(psi_raw)
        e_psi = xi0[1] + np.concatenate(([0.0], np.cumsum((dpsi + np.pi) % (2 * np.pi) - np.pi)))
        beta_raw = thl - thf  # continuous: both headings come from cumulative sums
        e_beta = xi0[2] + (beta_raw - beta_raw[0])
        xi_nom = np.stack([rho - slot.rho_m, e_psi, e_beta], axis=1)  # (Np+1, 3)
        return xi_nom, rho

    def _along_nominal(
        self,
        pose: tuple[float, float, float],
        parent_pose: tuple[float, float, float],
        v_l: float,
        w_l: float,
        nom: np.ndarray,
        xi0: np.ndarray,
        u_r: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A_i, B_i, c_i along the nominal: parent holding (v_l, w_l), follower on nom."""
        p, slot = self.params, self.slot
        T = p.period_s
        if self._kern is not None:  # the numpy below, in C
            A, B, c = self._model_buffers()
            self._kern.follower_model(
                np.array(pose, dtype=float), np.array(parent_pose, dtype=float), v_l, w_l, nom, T, slot.rho_m, slot.psi_rad,
                slot.beta_rad, xi0, u_r, RHO_FLOOR_M, A, B, c,
            )
            return A, B, c
        xi_nom, rho = self._predict(pose, parent_pose, v_l, w_l, nom, xi0)
        e_psi, e_beta = xi_nom[:, 1], xi_nom[:, 2]
        psi = e_psi + slot.psi_rad
        beta = e_beta + slot.beta_rad
        Ac, Bc = formation_jacobians(rho[:-1], psi[:-1], beta[:-1], v_l, nom[:, 0], RHO_FLOOR_M)
        A = Ac * T
        A[:, 0, 0] += 1.0
        A[:, 1, 1] += 1.0
        A[:, 2, 2] += 1.0
        B = Bc * T
        c = xi_nom[1:] - (A @ xi_nom[:-1, :, None])[:, :, 0] - (B @ (nom - u_r)[:, :, None])[:, :, 0]
        return A, B, c


def _unicycle_jacobians(th: np.ndarray, v: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete leader error model (eq. 54-55), vectorised over steps.

    A_k = [[1, 0, -v T sin th], [0, 1, v T cos th], [0, 0, 1]],
    B_k = [[T cos th, 0], [T sin th, 0], [0, T]]
    """
    n = th.shape[0]
    s, c = np.sin(th), np.cos(th)
    A = np.zeros((n, 3, 3))
    A[:, 0, 0] = A[:, 1, 1] = A[:, 2, 2] = 1.0
    A[:, 0, 2] = -v * T * s
    A[:, 1, 2] = v * T * c
    B = np.zeros((n, 3, 2))
    B[:, 0, 0] = T * c
    B[:, 1, 0] = T * s
    B[:, 2, 1] = T
    return A, B


__all__ = [
    "LINEARIZATIONS",
    "Command",
    "ControllerParams",
    "FollowerController",
    "LeaderController",
    "Linearization",
]
