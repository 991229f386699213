"""Figures of a simulation run, in the manner of Li et al. 2024, Figures 9-15.

:func:`write_plots` draws four PNG files into a directory:

* ``trajectories.png``: the x-y paths of all robots (start ``^``, end ``*``), the leader's
  reference path dashed, robot footprints at the final poses when ``robot_radius_m > 0``;
* ``velocities.png``: applied v(t) and omega(t) per robot, with the scenario's input limits;
* ``leader_error.png``: the leader's x, y and theta tracking errors;
* ``formation_error.png``: every follower's rho, psi and beta errors against its slot, with the
  +-0.02 settling band.

matplotlib is an optional dependency (``tcr-fleet[plot]``); it is imported only when a plot is
drawn. Figures are built with :class:`matplotlib.figure.Figure` and rendered by the Agg canvas
directly, so no pyplot state or GUI backend is involved.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from fleet.errors import TcrError
from fleet.sim import RobotTrace, SimResult

__all__ = ["SETTLING_BAND", "require_matplotlib", "write_plots"]

SETTLING_BAND = 0.02  # +- band drawn on the formation errors (m or rad)
DPI = 120
_NO_MATPLOTLIB = "--plot needs matplotlib: pip install 'tcr-fleet[plot]'"
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
           "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")  # fmt: skip


def require_matplotlib() -> None:
    """Raise :class:`fleet.errors.TcrError` (one line) unless matplotlib's Agg canvas imports.

    Cheap to call before a long run, so a missing optional dependency fails early.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure  # noqa: F401
    except ImportError as err:
        raise TcrError(_NO_MATPLOTLIB) from err


def write_plots(res: SimResult, out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Draw the four figures of ``res`` into ``out_dir`` (created if missing).

    Returns the paths written: trajectories, velocities, leader_error, formation_error (``.png``).
    Raises :class:`fleet.errors.TcrError` if matplotlib is not installed.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise TcrError(_NO_MATPLOTLIB) from err
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    colors = {tr.id: _COLORS[i % len(_COLORS)] for i, tr in enumerate(res.robots)}
    drawers = (
        ("trajectories.png", _trajectories),
        ("velocities.png", _velocities),
        ("leader_error.png", _leader_error),
        ("formation_error.png", _formation_error),
    )
    written = []
    for filename, draw in drawers:
        fig = Figure(dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
        draw(fig, res, colors)
        path = out_dir / filename
        fig.savefig(path, dpi=DPI)
        fig.clear()
        written.append(path)
    return written


# --------------------------------------------------------------------------------- the figures


def _trajectories(fig: Any, res: SimResult, colors: dict[str, str]) -> None:
    from matplotlib.patches import Circle

    ref = res.reference
    radius = float(res.scenario.robot_radius_m)
    xs = np.concatenate([ref.x, *(tr.pose[:, 0] for tr in res.robots)])
    ys = np.concatenate([ref.y, *(tr.pose[:, 1] for tr in res.robots)])
    dx = float(np.ptp(xs)) + 2.0 * radius
    dy = float(np.ptp(ys)) + 2.0 * radius
    span = max(dx, dy, 1e-6)
    # size the axes to the data's aspect (equal scale) so the paths fill the figure
    width_in = 6.0
    height_in = min(max(width_in * max(dy, 0.05 * span) / max(dx, 0.05 * span), 2.6), 7.0)
    fig.set_size_inches(width_in + 2.6, height_in + 1.0)  # + legend on the right, title, labels
    ax = fig.add_subplot()
    for tr in res.robots:
        c = colors[tr.id]
        x, y = tr.pose[:, 0], tr.pose[:, 1]
        lw = 2.2 if tr.role == "leader" else 1.8
        ax.plot(x, y, "-", color=c, lw=lw, label=f"{tr.id} ({tr.role})")
        ax.plot(x[0], y[0], "^", color=c, ms=9, mec="black", mew=0.6, zorder=5)
        ax.plot(x[-1], y[-1], "*", color=c, ms=14, mec="black", mew=0.6, zorder=5)
        if radius > 0.0:
            ax.add_patch(Circle((x[-1], y[-1]), radius, fc=c, alpha=0.2, lw=0, zorder=3))
            ax.add_patch(Circle((x[-1], y[-1]), radius, fill=False, ec=c, lw=1.2, zorder=3))
    # the reference on top of the leader's path, so the dashes stay visible where they coincide
    ax.plot(ref.x, ref.y, "--", color="black", lw=1.1, zorder=4, label="leader reference")
    # marker keys for start / end (grey, so they do not suggest a robot)
    ax.plot([], [], "^", color="0.75", mec="black", mew=0.6, ms=8, ls="none", label="start")
    ax.plot([], [], "*", color="0.75", mec="black", mew=0.6, ms=12, ls="none", label="end")
    if radius > 0.0:
        key = f"footprint r={radius:g} m"
        ax.plot([], [], "o", mfc="none", mec="0.4", ms=10, ls="none", label=key)
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.06)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{res.scenario.name}: trajectories")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", borderaxespad=0.0)


def _velocities(fig: Any, res: SimResult, colors: dict[str, str]) -> None:
    fig.set_size_inches(9.0, 6.0)
    ax_v, ax_w = fig.subplots(2, 1, sharex=True)
    lim = res.scenario.limits
    for tr in res.robots:
        t, u = _held(res.t, tr)
        ax_v.step(t, u[:, 0], where="post", color=colors[tr.id], lw=1.4, label=tr.id)
        ax_w.step(t, u[:, 1], where="post", color=colors[tr.id], lw=1.4, label=tr.id)
    for col, (ax, bounds, label) in enumerate(
        ((ax_v, lim.v_mps, "v (m/s)"), (ax_w, lim.omega_radps, "omega (rad/s)"))
    ):
        for b in bounds:
            ax.axhline(b, ls="--", color="black", lw=1.0, alpha=0.6)
        lo = min([bounds[0], *(float(np.min(tr.u[:, col])) for tr in res.robots if len(tr.u))])
        hi = max([bounds[1], *(float(np.max(tr.u[:, col])) for tr in res.robots if len(tr.u))])
        ax.set_ylim(lo - 0.08 * (hi - lo), hi + 0.08 * (hi - lo))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    ax_v.plot([], [], ls="--", color="black", lw=1.0, alpha=0.6, label="limits")
    ax_v.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    ax_w.set_xlabel("t (s)")
    ax_w.set_xlim(res.t[0], res.t[-1])
    ax_v.set_title(f"{res.scenario.name}: applied linear and angular velocities")


def _leader_error(fig: Any, res: SimResult, colors: dict[str, str]) -> None:
    fig.set_size_inches(8.0, 6.5)
    leader = next(tr for tr in res.robots if tr.role == "leader")
    axes = fig.subplots(3, 1, sharex=True)
    labels = ("e_x (m)", "e_y (m)", "e_theta (rad)")
    for j, (ax, label) in enumerate(zip(axes, labels, strict=True)):
        ax.axhline(0.0, color="black", lw=0.8, alpha=0.5)
        ax.plot(res.t, leader.error[:, j], color=colors[leader.id], lw=1.5)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        _pad_flat(ax, leader.error[:, j])
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(res.t[0], res.t[-1])
    axes[0].set_title(f"{res.scenario.name}: leader {leader.id} tracking errors")


def _formation_error(fig: Any, res: SimResult, colors: dict[str, str]) -> None:
    fig.set_size_inches(9.0, 7.0)
    followers = [tr for tr in res.robots if tr.role == "follower"]
    axes = fig.subplots(3, 1, sharex=True)
    labels = ("e_rho (m)", "e_psi (rad)", "e_beta (rad)")
    for j, (ax, label) in enumerate(zip(axes, labels, strict=True)):
        ax.axhspan(-SETTLING_BAND, SETTLING_BAND, color="tab:green", alpha=0.25, lw=0)
        ax.axhline(0.0, color="black", lw=0.8, alpha=0.5)
        for tr in followers:
            key = f"{tr.id} \u2192 {tr.parent}"
            ax.plot(res.t, tr.error[:, j], color=colors[tr.id], lw=1.5, label=key)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if followers:
            _pad_flat(ax, np.concatenate([tr.error[:, j] for tr in followers]))
    band = f"\u00b1{SETTLING_BAND:g} settling band"
    axes[0].fill_between([], [], color="tab:green", alpha=0.25, lw=0, label=band)
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0)
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(res.t[0], res.t[-1])
    title = f"{res.scenario.name}: formation errors"
    axes[0].set_title(title if followers else f"{title} (no followers)")


# ------------------------------------------------------------------------------------ helpers


def _held(t: np.ndarray, tr: RobotTrace) -> tuple[np.ndarray, np.ndarray]:
    """Times and applied inputs for a step plot: u[k] holds on [t_k, t_k+1), the last to t_n."""
    if len(tr.u) == 0:
        return t, np.zeros((len(t), 2))
    return t, np.vstack([tr.u, tr.u[-1:]])


def _pad_flat(ax: Any, values: np.ndarray) -> None:
    """Give an (almost) flat signal a visible y range instead of magnifying rounding noise."""
    finite = values[np.isfinite(values)]
    if finite.size and float(np.ptp(finite)) < 1e-9:
        mid = float(finite.mean())
        ax.set_ylim(mid - 0.05, mid + 0.05)
