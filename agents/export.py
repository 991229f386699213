"""Write a simulation run as one CSV file per robot (``<robot id>.csv``).

Every file has a header row and one row per sample k = 0 .. n at ``t_s = res.t[k]``:

    t_s, x_m, y_m, theta_rad, v_mps, omega_radps, <six role columns>

``x_m, y_m, theta_rad`` is the robot's true pose at t_k. ``v_mps, omega_radps`` is the command its
base applied over [t_k, t_k+1); the last sample (k = n) has no applied command, so its row repeats
the last applied v, omega (v = omega = 0 if the run has no steps at all).

Followers add their true formation state relative to their parent and its error against the slot:
``rho_m, psi_rad, beta_rad, e_rho_m, e_psi_rad, e_beta_rad``. The leader adds its reference
sampled at the same k (``res.reference.at(k)``, which holds the final pose past the plan's end)
and its tracking error: ``x_ref_m, y_ref_m, theta_ref_rad, e_x_m, e_y_m, e_theta_rad``.

Floats are written with ``repr`` (shortest round-trip form), so ``float(cell)`` gives back the
exact array value. Each file is written to a temporary file in ``out_dir`` and moved into place
with :func:`os.replace`, so a crash never leaves a half-written CSV behind.
"""

from __future__ import annotations

import csv
import os
import pathlib
import tempfile
from collections.abc import Iterable, Sequence

from fleet.sim import RobotTrace, SimResult

__all__ = ["COMMON_COLUMNS", "FOLLOWER_COLUMNS", "LEADER_COLUMNS", "columns_for", "write_csv"]

COMMON_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "v_mps", "omega_radps")
FOLLOWER_COLUMNS = COMMON_COLUMNS + (
    "rho_m",
    "psi_rad",
    "beta_rad",
    "e_rho_m",
    "e_psi_rad",
    "e_beta_rad",
)
LEADER_COLUMNS = COMMON_COLUMNS + (
    "x_ref_m",
    "y_ref_m",
    "theta_ref_rad",
    "e_x_m",
    "e_y_m",
    "e_theta_rad",
)


def columns_for(role: str) -> tuple[str, ...]:
    """The header of a robot's CSV file for its role (``"leader"`` or ``"follower"``)."""
    return LEADER_COLUMNS if role == "leader" else FOLLOWER_COLUMNS


def write_csv(res: SimResult, out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Write ``<out_dir>/<id>.csv`` for every robot of ``res`` (creating ``out_dir``).

    Returns the paths written, in the order of ``res.robots`` (leader first).
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for tr in res.robots:
        path = out_dir / f"{tr.id}.csv"
        _write_atomic(path, columns_for(tr.role), _rows(res, tr))
        written.append(path)
    return written


def _rows(res: SimResult, tr: RobotTrace) -> Iterable[list[str]]:
    n = len(res.t) - 1
    last_u = (float(tr.u[-1, 0]), float(tr.u[-1, 1])) if len(tr.u) else (0.0, 0.0)
    for k in range(n + 1):
        x, y, th = tr.pose[k].tolist()
        v, w = tr.u[k].tolist() if k < len(tr.u) else last_u
        row = [float(res.t[k]), x, y, th, v, w]
        if tr.role == "leader":
            xr, yr, thr, _, _ = res.reference.at(k)
            row += [xr, yr, thr]
        else:
            assert tr.formation is not None  # every follower trace carries its formation state
            row += tr.formation[k].tolist()
        row += tr.error[k].tolist()
        yield [repr(float(value)) for value in row]


def _write_atomic(path: pathlib.Path, header: Sequence[str], rows: Iterable[list[str]]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a result file is for everyone to read
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
