"""The command line, called in-process: exit codes, one-line errors, the --json contract."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import fleet
from agents import cli
from fleet.scenario import load_scenario

JSON_ROBOT_KEYS = {
    "id", "role", "parent", "settle_s", "final_error", "max_abs_v_mps", "max_abs_omega_radps",
    "bound_violations", "qp_failures",
}


SHIPPED = Path(fleet.__file__).parent / "scenarios"


def short_scenario(tmp_path: Path) -> Path:
    """paper-case1-corrected shortened to 1 s, as a file of its own."""
    text = (SHIPPED / "paper-case1-corrected.toml").read_text()
    assert "duration_s = 30.0" in text
    path = tmp_path / "short.toml"
    path.write_text(text.replace("duration_s = 30.0", "duration_s = 1.0"))
    assert load_scenario(path).duration_s == 1.0
    return path


def test_list_names_every_shipped_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ("paper-case1", "paper-case2", "paper-case1-corrected", "paper-case2-corrected", "placement"):
        assert any(line.startswith(name + " ") for line in out.splitlines()), name


def test_json_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.json"
    assert cli.main(["sim", str(short_scenario(tmp_path)), "-q", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert {"scenario", "duration_s", "robots", "min_separation_m", "step_us", "wall_s"} <= set(data)
    assert set(data["step_us"]) >= {"median", "p99"}
    assert data["duration_s"] == pytest.approx(1.0)
    roles = [r["role"] for r in data["robots"]]
    assert roles == ["leader", "follower", "follower"]
    for r in data["robots"]:
        assert JSON_ROBOT_KEYS <= set(r)
        if r["role"] == "follower":
            assert set(r["final_error"]) == {"rho_m", "psi_rad", "beta_rad"}
    assert "tcr-2" in capsys.readouterr().out  # the summary table


def test_csv_files_per_robot(tmp_path: Path) -> None:
    assert cli.main(["sim", str(short_scenario(tmp_path)), "-q", "--csv", str(tmp_path / "csv")]) == 0
    assert sorted(p.name for p in (tmp_path / "csv").iterdir()) == ["tcr-1.csv", "tcr-2.csv", "tcr-3.csv"]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("rho_m = 1.0", "rho_m = -1.0"),
        ("horizon = 40", "horizn = 40"),
    ],
)
def test_bad_scenario_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needle: str
) -> None:
    src = short_scenario(tmp_path).read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace(text, needle, 1))
    assert cli.main(["sim", str(bad), "-q", "--json", str(tmp_path / "never.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tcr sim: error: "), err
    assert "scenario." in err
    assert not (tmp_path / "never.json").exists()


def test_unknown_command_and_missing_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["nope"]) == 2
    assert cli.main(["sim"]) == 2
    assert cli.main(["sim", "no-such-scenario"]) == 2
    err = capsys.readouterr().err
    assert "unknown command" in err and "not a file and not a shipped scenario" in err


def test_bench_runs_small(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b.json"
    path = short_scenario(tmp_path)
    assert cli.main(["bench", "--scenario", str(path), "--baseline", "3", "--repeat", "1", "-q", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for role in ("leader", "follower"):
        assert data[role]["step_us"]["n"] == 20 and data[role]["step_us"]["median"] > 0
    if data["baseline"] is not None:  # cvxpy installed
        assert data["baseline"]["step_us"]["n"] >= 1
        assert data["baseline"]["median_rel_objective_gap"] < 1e-2
    # the driver section: every item decoded, on the drivers' own code paths
    d = data["drivers"]
    assert d["gnss"]["sentences_ok"] == d["gnss"]["sentences"] == 4 * d["gnss"]["epochs"] and d["gnss"]["gate_ok_at_end"]
    assert d["create2"]["decoded"] == d["create2"]["frames"] and d["create2"]["frames_bad"] == 0
    assert 0 < d["core_share_at_20hz"] < d["robot_core_share_at_20hz"]
    assert "follower step" in capsys.readouterr().out


def test_bench_drivers_json(tmp_path: Path) -> None:
    out = tmp_path / "d.json"
    assert cli.main(["bench", "drivers", "--epochs", "20", "--frames", "50", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["create2"]["decoded"] == 50 and d["gnss"]["sentences_ok"] == 80
    assert cli.main(["bench", "drivers", "--epochs", "1"]) == 2


ROBOT = Path(fleet.__file__).parent.parent / "deploy" / "robots" / "tcr-1.toml"


@pytest.mark.parametrize(
    ("argv_extra", "needle"),
    [
        (["--id", "tcr-1", "--config", "{bad}"], "robot.mpc: unknown field `horizn`"),
        (["--id", "tcr-2", "--config", str(ROBOT)], "robot.id: the file is for tcr-1, not --id tcr-2"),
        (["--id", "tcr/1"], "robot id 'tcr/1'"),
        (["--id", "tcr-1", "--pose", "1,2"], "--pose: expected x,y,theta"),
    ],
)
def test_agent_bad_input_is_one_line_before_any_network(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv_extra: list[str], needle: str
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(ROBOT.read_text().replace("horizon = 40", "horizn = 40"))
    argv = ["agent", "--fleet", "f1"] + [a.replace("{bad}", str(bad)) for a in argv_extra]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err



@pytest.mark.parametrize("argv", [["sim", "--json"], ["agent", "--fleet", "f1"], ["bench", "--baseline", "x"], ["demo", "--clock", "fast"]])
def test_bad_arguments_are_one_line(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"tcr {argv[0]}: error: "), err
