"""A generic condensed linear time-varying MPC solved by OSQP (paper eq. 22-41, NOTES.md).

Model over the prediction horizon i = 0 .. Np-1 (time-varying; the paper's printed form is the
special case A_i = A_k, B_i = B_k, c_i = 0):

    xi(i+1) = A_i xi(i) + B_i u~(i) + c_i
    u~(i)   = u~(k-1) + sum_{l <= min(i, Nc-1)} du(l)            (augmented state, eq. 22-24)

Decision variables z = [du(0) .. du(Nc-1), eps]. Cost (eq. 33):

    J = sum_{i=1..Np} xi(i)' Q xi(i) + sum_l du(l)' R du(l) + rho_eps eps^2

Constraints: |du| <= du_max; u_lo <= u~(i) <= u_hi for i < Nc (the input box relative to the
reference, eq. 38); soft output bounds y_lo - eps <= xi(i)_o <= y_hi + eps on chosen outputs o;
eps >= 0. With dU = 0 feasible (the caller re-expresses u~(k-1) inside the box, NOTES.md), the
QP is always feasible.

Condensing: Y = Theta dU + f. Instead of matrix powers, the stacked prediction is the solution
of the block lower-bidiagonal system x(i+1) - A_i x(i) = B_i u~(i) + c_i, solved for all the
columns of Theta at once by one banded triangular substitution (LAPACK dtbtrs, bandwidth
2 nx - 1); exact for time-varying A_i and O(Np nx^2 Nc nu).

The OSQP problem is set up once with its full sparsity pattern (structural zeros of the causal
Theta left out, everything that may become nonzero kept); every step only updates values and
solves warm (STYLE.md 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from fleet.errors import ConfigError
from fleet.kernels import kernels

_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_INF = 1e30  # OSQP_INFTY: bounds beyond it are infinite to OSQP
_H_MAX = 1e10  # beyond this the KKT factorisation loses quasi-definiteness in double precision


def _f64(a: np.ndarray | None) -> np.ndarray | None:
    """What the C kernels take: C-contiguous float64 (None stays None)."""
    return None if a is None else np.ascontiguousarray(a, dtype=float)


@dataclass(frozen=True)
class MpcSettings:
    """Sizes, weights and solver settings of one MPC (no limits: those come per step)."""

    nx: int
    nu: int
    horizon: int  # Np
    control_horizon: int  # Nc
    q: tuple[float, ...]  # per predicted step, length nx
    r: tuple[float, ...]  # per move, length nu
    slack_weight: float  # rho_eps
    du_max: tuple[float, ...]  # |du| per period, length nu
    terminal_weight: float = 1.0  # Q at the last predicted step is scaled by this
    soft_lower: tuple[int, ...] = ()  # outputs with a soft lower bound (eq. 38)
    soft_upper: tuple[int, ...] = ()  # outputs with a soft upper bound
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 4000
    polish: bool = False
    check_termination: int = 5  # iterations between convergence checks (OSQP default 25)
    # OSQP 1.x recomputes its Ruiz scaling on every matrix update, and at its default of 10
    # passes that costs more than the factorisation; one pass keeps most of the conditioning
    # (p99 iterations 494 vs 653 unscaled on Case 1 instances) at a quarter of the price
    scaling: int = 1
    osqp_extra: tuple[tuple[str, object], ...] = ()  # further OSQP settings, as (name, value)

    def __post_init__(self) -> None:
        if not (1 <= self.control_horizon <= self.horizon):
            raise ConfigError(
                f"mpc.control_horizon: expected 1 <= Nc <= Np = {self.horizon}, got {self.control_horizon}"
            )
        if len(self.q) != self.nx or len(self.r) != self.nu or len(self.du_max) != self.nu:
            raise ConfigError("mpc: q, r, du_max have the wrong lengths")
        if min(self.q) < 0 or min(self.r) <= 0 or self.slack_weight <= 0:
            raise ConfigError("mpc: expected q >= 0, r > 0, slack_weight > 0")
        if min(self.du_max) <= 0:
            raise ConfigError("mpc: expected du_max > 0")
        for o in self.soft_lower + self.soft_upper:
            if not 0 <= o < self.nx:
                raise ConfigError(f"mpc: soft bound on output {o} outside 0..{self.nx - 1}")


@dataclass(frozen=True, slots=True)
class MpcResult:
    """One solve, as data: the caller decides what to do when ok is False."""

    ok: bool
    status: str
    iterations: int
    solve_time_s: float  # OSQP's own solve time
    du: np.ndarray  # (Nc, nu) optimal increments (zeros when not ok)
    slack: float
    u_tilde: np.ndarray = field(repr=False)  # (Np, nu) u~(k .. k+Np-1) implied by du
    predicted: np.ndarray = field(repr=False)  # (Np, nx) predicted xi(k+1 .. k+Np), linear model


@dataclass(frozen=True)
class QpData:
    """min 0.5 z'Pz + q'z  s.t.  l <= A z <= u, with z = [dU, eps]; Y = theta dU + f."""

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    f: np.ndarray
    nz: int


class CondensedLtvMpc:
    """Condensed LTV-MPC over OSQP, built once, updated and warm-started every step."""

    def __init__(self, settings: MpcSettings, use_kernels: bool = True) -> None:
        s = self.settings = settings
        nx, nu, Np, Nc = s.nx, s.nu, s.horizon, s.control_horizon
        self._nd = nd = nu * Nc  # number of move variables
        self._nz = nd + 1  # plus the slack
        # move l acts on u~(i) for every i >= l (held after Nc): mask[i, l*nu + j] = (l <= i)
        steps = np.arange(Np)[:, None]
        moves = np.repeat(np.arange(Nc), nu)[None, :]
        self._move_mask = (moves <= steps).astype(float)  # (Np, nd)
        self._mask3 = self._move_mask[:, None, :]  # (Np, 1, nd)
        self._sel = np.tile(np.arange(nu), Nc)  # column j of move l is input j
        self._qbar = np.tile(np.asarray(s.q, dtype=float), Np)  # diag of Q over the horizon
        self._qbar[-nx:] *= s.terminal_weight
        self._qbar2 = 2.0 * self._qbar[:, None]
        self._rbar2 = 2.0 * np.tile(np.asarray(s.r, dtype=float), Nc)
        self._rbar = np.tile(np.asarray(s.r, dtype=float), Nc)
        # per-step affine maps E_i: columns [:nd] the moves, column nd the constant
        self._E = np.zeros((Np, nx, nd + 1))
        # banded storage of the unit lower block-bidiagonal matrix: ab[d, j] = L[j + d, j]
        self._ab = np.zeros((2 * nx, Np * nx), order="F")
        self._ab[0, :] = 1.0
        i, r, cc = np.meshgrid(np.arange(1, Np), np.arange(nx), np.arange(nx), indexing="ij")
        self._ab_rows = (nx + r - cc).ravel()  # d = (nx i + r) - (nx (i-1) + c)
        self._ab_cols = (nx * (i - 1) + cc).ravel()

        # constraint rows: du box | cumulative input box | soft lower | soft lower-of-upper | eps
        self._n_low = len(s.soft_lower) * Np
        self._n_up = len(s.soft_upper) * Np
        m = 2 * nd + self._n_low + self._n_up + 1
        self._m = m
        A = np.zeros((m, self._nz))
        pattern = np.zeros((m, self._nz), dtype=bool)
        A[:nd, :nd] = np.eye(nd)
        pattern[:nd, :nd] = np.eye(nd, dtype=bool)
        cum = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(nu))  # u~(i) - u~(k-1) = cum @ dU
        A[nd : 2 * nd, :nd] = cum
        pattern[nd : 2 * nd, :nd] = cum != 0
        # Theta rows for output o at step i are causal: nonzero only where move l <= i
        causal = self._move_mask != 0  # (Np, nd)
        r0 = 2 * nd
        for block, sign in ((s.soft_lower, 1.0), (s.soft_upper, -1.0)):
            for _o in block:
                pattern[r0 : r0 + Np, :nd] = causal
                A[r0 : r0 + Np, nd] = sign  # +eps for lower bounds, -eps for upper bounds
                pattern[r0 : r0 + Np, nd] = True
                r0 += Np
        A[m - 1, nd] = 1.0  # eps >= 0
        pattern[m - 1, nd] = True
        self._A_dense = A
        self._A_pattern = pattern
        # CSC order is column-major: gather flat row-major indices in that order
        cols, rows = np.nonzero(pattern.T)
        self._A_gather = np.ascontiguousarray(rows * self._nz + cols, dtype=np.int64)
        # P: upper triangle of the move block (dense) and the slack's diagonal entry
        p_pattern = np.zeros((self._nz, self._nz), dtype=bool)
        p_pattern[:nd, :nd] = np.triu(np.ones((nd, nd), dtype=bool))
        p_pattern[nd, nd] = True
        pc, pr = np.nonzero(p_pattern.T)
        self._P_gather = np.ascontiguousarray(pr * self._nz + pc, dtype=np.int64)
        self._P_pattern = p_pattern
        # where the move block's diagonal lands in Px (CSC order of the upper triangle)
        flat = self._P_gather
        self._P_diag = np.array([int(np.flatnonzero(flat == a * (self._nz + 1))[0]) for a in range(nd)], dtype=np.int64)
        self._H = np.zeros((self._nz, self._nz))
        self._diag = np.diag_indices(nd)
        self._H[nd, nd] = 2.0 * s.slack_weight
        self._l = np.full(m, -_INF)  # OSQP's infinity, so the bounds go to it unclipped
        self._u = np.full(m, _INF)
        du_max = np.tile(np.asarray(s.du_max, dtype=float), Nc)
        self._l[:nd], self._u[:nd] = -du_max, du_max
        self._l[m - 1] = 0.0
        self._lo_cum = self._l[nd : 2 * nd].reshape(Nc, nu)  # views: u~ box per move
        self._hi_cum = self._u[nd : 2 * nd].reshape(Nc, nu)
        self._g = np.zeros(self._nz)
        self._hold = np.kron(self._move_mask[:, ::nu], np.eye(nu))  # (Np nu, nd): dU -> u~ - u~(k-1)
        self._theta = np.zeros((Np * nx, nd))
        self._f = np.zeros(Np * nx)
        self._kernel = kernels.build_qp if (kernels is not None and use_kernels) else None
        # (getattr: a module built before qp_values existed leaves this part to numpy)
        self._values = getattr(kernels, "qp_values", None) if (kernels is not None and use_kernels) else None
        self._qbar2_flat = np.ascontiguousarray(self._qbar2[:, 0])
        self._Px = np.zeros(self._P_gather.size)
        self._Ax = np.zeros(self._A_gather.size) if self._n_low + self._n_up else None
        self._last: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 0)), np.zeros(0))
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self._csc(self._H + 1.0 * p_pattern, p_pattern),  # nonzero placeholders keep the pattern
            q=np.zeros(self._nz),
            A=self._csc(A + 1.0 * pattern * (A == 0), pattern),
            l=self._l,
            u=self._u,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            polishing=s.polish,
            check_termination=s.check_termination,
            scaling=s.scaling,
            warm_starting=True,
            verbose=False,
            **dict(s.osqp_extra),
        )
        # the compiled solver behind osqp.OSQP: calling it directly saves ~40 us of wrapper
        # work per step (argument re-checks, a namespace built per solve); public API otherwise
        ext = getattr(self._solver, "_solver", None)
        self._ext = ext if all(hasattr(ext, a) for a in ("update_data_vec", "update_data_mat", "solve", "info", "solution")) else None

    def last_qp(self) -> "QpData":
        """The QP of the last solve(), as dense copies (for tests and the cvxpy baseline)."""
        theta, f = self._last
        nz = self._nz
        return QpData(
            P=self._H.copy(),  # H is kept whole (symmetric); OSQP gets its upper triangle
            q=self._g.copy(),
            A=self._A_dense.copy(),
            l=self._l.copy(),
            u=self._u.copy(),
            theta=np.array(theta),
            f=np.array(f),
            nz=nz,
        )

    def _failed(self, status: str, u_prev: np.ndarray, f: np.ndarray) -> MpcResult:
        s = self.settings
        du = np.zeros((s.control_horizon, s.nu))
        return MpcResult(
            ok=False,
            status=status,
            iterations=0,
            solve_time_s=0.0,
            du=du,
            slack=math.nan,
            u_tilde=np.broadcast_to(u_prev, (s.horizon, s.nu)).copy(),
            predicted=f.reshape(s.horizon, s.nx),
        )

    def _osqp(
        self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, Px: np.ndarray, Ax: np.ndarray | None
    ) -> tuple[bool, str, int, float, np.ndarray]:
        """Update the values (pattern fixed at setup), solve warm, return (ok, status, iter, t, x)."""
        ext = self._ext
        if ext is None:  # public API
            kw = {"q": q, "l": lo, "u": hi, "Px": Px}
            if Ax is not None:
                kw["Ax"] = Ax
            self._solver.update(**kw)
            res = self._solver.solve(raise_error=False)
            info, x = res.info, res.x
        else:
            ext.update_data_vec(q=q, l=lo, u=hi)  # bounds never hold more than +-_INF
            if ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None) != 0:
                # OSQP refused the new matrices (KKT not quasi-definite) and kept the old ones
                return False, "matrix update refused", 0, 0.0, q
            ext.solve()
            info, x = ext.info, ext.solution.x
        return info.status_val == _SOLVED, info.status, int(info.iter), float(info.solve_time), x

    @staticmethod
    def _csc(values: np.ndarray, pattern: np.ndarray) -> sp.csc_matrix:
        rows, cols = np.nonzero(pattern)
        return sp.csc_matrix((values[rows, cols], (rows, cols)), shape=pattern.shape)

    # ------------------------------------------------------------------ condensing
    def condense(
        self,
        xi0: np.ndarray,
        u_prev: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        c: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Theta (Np*nx, nu*Nc) and free response f (Np*nx,) with Y = Theta dU + f.

        A: (nx, nx) frozen or (Np, nx, nx); B: (nx, nu) or (Np, nx, nu); c: None or (Np, nx).
        """
        s = self.settings
        nx, nu, Np, nd = s.nx, s.nu, s.horizon, self._nd
        A = np.broadcast_to(A, (Np, nx, nx))
        B = np.broadcast_to(B, (Np, nx, nu))
        E = self._E
        # E_i = [B_i for every move l <= i (held after Nc) | B_i u~(k-1) + c_i]
        np.multiply(B[:, :, self._sel], self._mask3, out=E[:, :, :nd])
        const = B @ u_prev
        if c is not None:
            const = const + c
        const[0] += A[0] @ xi0  # fold the initial state into the first map
        E[:, :, nd] = const
        # block lower-bidiagonal system: x(i+1) - A_i x(i) = E_i, solved by banded substitution
        # (imported here: scipy.linalg costs an agent ~8 MB of RSS and only this fallback needs it)
        from scipy.linalg.lapack import dtbtrs as _dtbtrs

        ab = self._ab
        ab[self._ab_rows, self._ab_cols] = -A[1:].reshape(-1)
        X, info = _dtbtrs(ab, E.reshape(Np * nx, nd + 1), uplo="L", diag="U")
        if info != 0:  # unit diagonal: cannot be singular; a failure here is a bug
            raise RuntimeError(f"dtbtrs failed with info={info}")
        return X[:, :nd], X[:, nd]

    def _qp_values(self, theta, f, u_lo, u_hi, u_prev, y_lo, y_hi) -> tuple[np.ndarray, np.ndarray | None] | None:
        """OSQP's values (Px, Ax) from the condensed (theta, f), filling H, g and the bounds;
        None when the model is too ill-conditioned to solve."""
        s = self.settings
        nx, nu, Np, Nc, nd = s.nx, s.nu, s.horizon, s.control_horizon, self._nd
        H, g, lo, hi, Ad = self._H, self._g, self._l, self._u, self._A_dense
        if self._values is not None:  # the numpy below in one C call (it is ~15 small operations)
            mx = self._values(
                theta, f, self._qbar2_flat, self._rbar2, _f64(u_lo), _f64(u_hi), u_prev, nx, nu, Np, Nc,
                s.soft_lower, _f64(y_lo), s.soft_upper, _f64(y_hi), H, g, lo, hi, Ad,
                self._P_gather, self._P_diag, self._A_gather, self._Px, self._Ax,
            )
            # H is PSD, so |H_ab| <= max diag; NaN fails the comparison too
            return (self._Px, self._Ax) if mx < _H_MAX else None
        # cost: J = (Theta dU + f)' Qbar (Theta dU + f) + dU' Rbar dU + rho eps^2
        qt = self._qbar2 * theta  # 2 Qbar Theta
        Hd = H[:nd, :nd]
        np.matmul(theta.T, qt, out=Hd)  # 2 Theta' Qbar Theta; + 2 Rbar goes onto Px below
        np.matmul(qt.T, f, out=g[:nd])  # 2 Theta' Qbar f
        # bounds
        self._lo_cum[:] = u_lo - u_prev
        self._hi_cum[:] = u_hi - u_prev
        r0 = 2 * nd
        f3 = f.reshape(Np, nx)
        for j, o in enumerate(s.soft_lower):
            Ad[r0 : r0 + Np, :nd] = theta[o::nx]
            lo[r0 : r0 + Np] = np.maximum((y_lo[:, j] if y_lo is not None else -_INF) - f3[:, o], -_INF)
            r0 += Np
        for j, o in enumerate(s.soft_upper):
            Ad[r0 : r0 + Np, :nd] = theta[o::nx]
            hi[r0 : r0 + Np] = np.minimum((y_hi[:, j] if y_hi is not None else _INF) - f3[:, o], _INF)
            r0 += Np
        Px = H.ravel()[self._P_gather]
        Px[self._P_diag] += self._rbar2
        H[self._diag] = Px[self._P_diag]
        if not (Px.max() < _H_MAX):  # a model this ill-conditioned (rho -> 0 in the follower's) is not worth solving
            return None
        return Px, (Ad.ravel()[self._A_gather] if r0 > 2 * nd else None)

    # ------------------------------------------------------------------ solving
    def solve(
        self,
        xi0: np.ndarray,
        u_prev: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        u_lo: np.ndarray,
        u_hi: np.ndarray,
        c: np.ndarray | None = None,
        y_lo: np.ndarray | None = None,
        y_hi: np.ndarray | None = None,
    ) -> MpcResult:
        """One receding-horizon step.

        u_lo/u_hi (nu,) bound u~ over the control horizon (u_min - u_r(k) .. u_max - u_r(k));
        y_lo (Np, len(soft_lower)) and y_hi (Np, len(soft_upper)) are the soft output bounds.
        """
        s = self.settings
        nx, nu, Np, Nc, nd = s.nx, s.nu, s.horizon, s.control_horizon, self._nd
        if self._kernel is not None:  # condense() in C, which wants C-contiguous float64
            theta, f = self._theta, self._f
            A, B, xi0, u_prev = (np.ascontiguousarray(x, dtype=float) for x in (A, B, xi0, u_prev))
            c = None if c is None else np.ascontiguousarray(c, dtype=float)
            self._kernel(A, B, c, xi0, u_prev, nx, nu, Np, Nc, theta, f)
        else:
            theta, f = self.condense(xi0, u_prev, A, B, c)
        vals = self._qp_values(theta, f, u_lo, u_hi, u_prev, y_lo, y_hi)
        if vals is None:
            return self._failed("ill-conditioned model", u_prev, f)
        self._last = (theta, f)
        ok, status, iters, t_solve, z = self._osqp(self._g, self._l, self._u, *vals)
        if ok:
            du = z[:nd].reshape(Nc, nu)
            slack = max(float(z[nd]), 0.0)
            y = theta @ z[:nd] + f
        else:
            du = np.zeros((Nc, nu))
            slack = math.nan
            y = f
        # u~(k+i) = u~(k-1) + sum_{l <= min(i, Nc-1)} du(l), as one matmul with the hold matrix
        u_tilde = (self._hold @ du.reshape(-1)).reshape(Np, nu)
        u_tilde += u_prev
        return MpcResult(
            ok=ok,
            status=status,
            iterations=iters,
            solve_time_s=t_solve,
            du=du,
            slack=slack,
            u_tilde=u_tilde,
            predicted=y.reshape(Np, nx),
        )
