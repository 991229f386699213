"""Per-robot CSV export and the PNG figures of a (short) simulation run."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import pathlib
import sys

import msgspec
import pytest

from agents.export import FOLLOWER_COLUMNS, LEADER_COLUMNS, write_csv
from fleet.scenario import load_scenario
from fleet.sim import SimResult, simulate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def res() -> SimResult:
    sc = msgspec.structs.replace(load_scenario("paper-case1"), duration_s=1.0)
    return simulate(sc)


def _read(path: pathlib.Path) -> tuple[list[str], list[list[float]]]:
    with path.open(newline="", encoding="utf-8") as fh:
        header, *rows = list(csv.reader(fh))
    return header, [[float(cell) for cell in row] for row in rows]


def test_csv_one_file_per_robot(res: SimResult, tmp_path: pathlib.Path) -> None:
    out = tmp_path / "deep" / "run"  # parents are created
    paths = write_csv(res, out)
    assert paths == [out / f"{tr.id}.csv" for tr in res.robots]
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{tr.id}.csv" for tr in res.robots)


def test_csv_headers_rows_and_exact_values(res: SimResult, tmp_path: pathlib.Path) -> None:
    write_csv(res, tmp_path)
    n = len(res.t) - 1
    assert n == 20
    for tr in res.robots:
        header, rows = _read(tmp_path / f"{tr.id}.csv")
        assert len(rows) == n + 1
        assert all(len(row) == len(header) for row in rows)
        col = {name: [row[i] for row in rows] for i, name in enumerate(header)}
        assert col["t_s"] == res.t.tolist()
        assert col["x_m"] == tr.pose[:, 0].tolist()
        assert col["y_m"] == tr.pose[:, 1].tolist()
        assert col["theta_rad"] == tr.pose[:, 2].tolist()
        # the last sample has no applied command: it repeats the last one
        assert col["v_mps"] == [*tr.u[:, 0].tolist(), float(tr.u[-1, 0])]
        assert col["omega_radps"] == [*tr.u[:, 1].tolist(), float(tr.u[-1, 1])]
        if tr.role == "leader":
            assert tuple(header) == LEADER_COLUMNS
            ref = [res.reference.at(k) for k in range(n + 1)]
            assert col["x_ref_m"] == [r[0] for r in ref]
            assert col["y_ref_m"] == [r[1] for r in ref]
            assert col["theta_ref_rad"] == [r[2] for r in ref]
            errors = ("e_x_m", "e_y_m", "e_theta_rad")
        else:
            assert tuple(header) == FOLLOWER_COLUMNS
            assert tr.formation is not None
            for j, name in enumerate(("rho_m", "psi_rad", "beta_rad")):
                assert col[name] == tr.formation[:, j].tolist()
            errors = ("e_rho_m", "e_psi_rad", "e_beta_rad")
        for j, name in enumerate(errors):
            assert col[name] == tr.error[:, j].tolist()


def test_csv_header_names() -> None:
    common = ["t_s", "x_m", "y_m", "theta_rad", "v_mps", "omega_radps"]
    assert list(LEADER_COLUMNS) == common + [
        "x_ref_m", "y_ref_m", "theta_ref_rad", "e_x_m", "e_y_m", "e_theta_rad"
    ]  # fmt: skip
    assert list(FOLLOWER_COLUMNS) == common + [
        "rho_m", "psi_rad", "beta_rad", "e_rho_m", "e_psi_rad", "e_beta_rad"
    ]  # fmt: skip


def test_csv_overwrites_atomically_and_leaves_no_temp_files(
    res: SimResult, tmp_path: pathlib.Path
) -> None:
    (tmp_path / f"{res.robots[0].id}.csv").write_text("stale\n")
    write_csv(res, tmp_path)
    write_csv(res, tmp_path)  # a second run replaces the files in place
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(f"{tr.id}.csv" for tr in res.robots)
    header, _ = _read(tmp_path / f"{res.robots[0].id}.csv")
    assert tuple(header) == LEADER_COLUMNS


def test_plots_write_four_pngs(res: SimResult, tmp_path: pathlib.Path) -> None:
    pytest.importorskip("matplotlib")
    from agents.plots import write_plots

    paths = write_plots(res, tmp_path / "plots")
    names = ["trajectories.png", "velocities.png", "leader_error.png", "formation_error.png"]
    assert [p.name for p in paths] == names
    for p in paths:
        assert p.is_file()
        data = p.read_bytes()
        assert len(data) > len(PNG_SIGNATURE)
        assert data.startswith(PNG_SIGNATURE)


def test_trajectories_draw_footprints_only_when_radius_positive(res: SimResult) -> None:
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from agents.plots import _trajectories

    colors = {tr.id: "black" for tr in res.robots}
    for radius, expected in ((0.0, 0), (0.1, 2 * len(res.robots))):  # a fill and an outline each
        sc = msgspec.structs.replace(res.scenario, robot_radius_m=radius)
        fig = Figure()
        _trajectories(fig, dataclasses.replace(res, scenario=sc), colors)
        (ax,) = fig.axes
        circles = [p for p in ax.patches if isinstance(p, Circle)]
        assert len(circles) == expected
        assert all(c.get_radius() == radius for c in circles)
        assert ax.get_aspect() == 1.0  # equal axis scale
        assert res.scenario.name in ax.get_title()


def test_plots_without_matplotlib_raise_one_line_tcr_error(
    res: SimResult, tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from agents.plots import require_matplotlib, write_plots
    from fleet.errors import TcrError

    if importlib.util.find_spec("matplotlib") is not None:
        require_matplotlib()  # installed: no error
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)  # import fails
    message = r"^--plot needs matplotlib: pip install 'tcr-fleet\[plot\]'$"
    with pytest.raises(TcrError, match=message):
        require_matplotlib()
    with pytest.raises(TcrError, match=message):
        write_plots(res, tmp_path)
    assert not any(tmp_path.iterdir())
