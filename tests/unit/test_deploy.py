"""The deployment files (deploy/systemd, deploy/zenoh) against the code they start: each unit's
ExecStart, expanded as systemd would (specifiers, Environment=, the example EnvironmentFiles), is
parsed by the subcommand's own parser; the settings the restart rule and the hardening rely on are
there; the Zenoh configs load through agents/zenoh_cfg.py and pass zenoh's own validation; and,
where systemd-analyze exists, systemd itself verifies the units."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agents import agent, router_cmd, supervisor
from agents.cli import COMMANDS
from agents.console import Parser
from agents.core import AgentConfig, AgentCore
from agents.zenoh_cfg import add_zenoh_flags, config_dict
from fleet.scenario import load_scenario
from fleet.sim import controller_params
from protocols import messages as m

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SYSTEMD, ZENOH_DIR = DEPLOY / "systemd", DEPLOY / "zenoh"
UNITS = ("tcr-agent@.service", "tcr-supervisor.service", "tcr-router.service")
TCR = "/opt/tcr-fleet/bin/tcr"  # where the units expect the console script (a venv in /opt)
INSTANCE = "tcr-1"
#: systemd-analyze security's overall exposure (0 = locked down, 10 = none); the units scored
#: 1.3 (router, supervisor) and 1.5 (agent, which needs the serial ports) when written
MAX_EXPOSURE = 2.0


def read_unit(name: str) -> dict[str, dict[str, list[str]]]:
    """A unit file as section -> key -> every value in order (keys may repeat: DeviceAllow=)."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    lines = (SYSTEMD / name).read_text().splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        while line.endswith("\\") and i < len(lines):  # a continued line
            line = line[:-1] + " " + lines[i].strip()
            i += 1
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            out.setdefault(section, {})
            continue
        assert section is not None and "=" in line, f"{name}: not a unit line: {line!r}"
        key, _, value = line.partition("=")
        out[section].setdefault(key.strip(), []).append(value.strip())
    return out


def one(unit: dict, section: str, key: str) -> str:
    values = unit.get(section, {}).get(key, [])
    assert len(values) == 1, f"[{section}] {key}= expected once, got {values}"
    return values[0]


def env_file(path: Path) -> dict[str, str]:
    env: dict[str, str] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            key, _, value = line.partition("=")
            env[key.strip()] = value.strip()
    return env


def specifiers(text: str) -> str:
    """%i (the instance), %S (the system state root), %% -- the only ones the units use."""
    return re.sub(r"%(.)", lambda mt: {"i": INSTANCE, "S": "/var/lib", "%": "%"}[mt.group(1)], text)


def unit_env(unit: dict, overrides: dict[str, str] | None = None) -> dict[str, str]:
    """Environment=, then the EnvironmentFiles (filled from the examples), which override it."""
    env: dict[str, str] = {}
    for assignment in unit["Service"].get("Environment", []):
        key, _, value = specifiers(assignment).partition("=")
        env[key] = value
    examples = {"/etc/tcr/fleet.env": SYSTEMD / "fleet.env.example", f"/etc/tcr/{INSTANCE}.env": SYSTEMD / "robot.env.example"}
    for path in unit["Service"].get("EnvironmentFile", []):
        path = specifiers(path.lstrip("-"))
        assert path in examples, f"EnvironmentFile={path} has no example file in deploy/systemd"
        env.update(env_file(examples[path]))
    return env | (overrides or {})


def exec_argv(unit: dict, overrides: dict[str, str] | None = None) -> list[str]:
    """ExecStart as systemd expands it: a word that is `$VAR` splits into words (none when
    empty); `${VAR}` is replaced in place, one word. An undefined variable fails the test."""
    env = unit_env(unit, overrides)

    def value(name: str) -> str:
        assert name in env, f"ExecStart uses ${name}, defined by no Environment= nor example file"
        return env[name]

    argv: list[str] = []
    for word in shlex.split(specifiers(one(unit, "Service", "ExecStart"))):
        if (mt := re.fullmatch(r"\$([A-Za-z_][A-Za-z0-9_]*)", word)) is not None:
            argv.extend(value(mt.group(1)).split())
        else:
            argv.append(re.sub(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}", lambda mt: value(mt.group(1)), word))
    return argv


def parsed(name: str, module, overrides: dict[str, str] | None = None) -> tuple[dict, object]:
    unit = read_unit(name)
    argv = exec_argv(unit, overrides)
    assert argv[0] == TCR and argv[1] in COMMANDS and COMMANDS[argv[1]][0] == module.__name__, argv
    try:
        return unit, module.build_parser().parse_args(argv[2:])
    except SystemExit as err:  # the subcommand's parser refused the unit's flags
        raise AssertionError(f"{name}: `tcr {' '.join(argv[1:])}` does not parse (exit {err.code})") from err


# ---------------------------------------------------------------------- every unit
@pytest.mark.parametrize("name", UNITS)
def test_each_unit_restarts_on_failure_within_a_start_limit_as_the_tcr_user(name: str) -> None:
    unit = read_unit(name)
    assert one(unit, "Service", "Restart") == "on-failure"
    assert float(one(unit, "Service", "RestartSec").removesuffix("s")) > 0
    assert int(one(unit, "Unit", "StartLimitBurst")) >= 1
    assert float(one(unit, "Unit", "StartLimitIntervalSec").removesuffix("s")) > 0
    assert one(unit, "Service", "KillSignal") == "SIGTERM"  # the processes stop cleanly on it
    users = [ln.split()[1] for ln in (SYSTEMD / "tcr-fleet.sysusers").read_text().splitlines() if ln.startswith("u ")]
    assert one(unit, "Service", "User") == "tcr" and users == ["tcr"]  # the user the sysusers file makes


@pytest.mark.parametrize("name", UNITS)
def test_each_unit_is_hardened(name: str) -> None:
    s = read_unit(name)["Service"]
    for key, want in (("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                      ("PrivateTmp", "yes"), ("DevicePolicy", "closed"), ("CapabilityBoundingSet", "")):
        assert s.get(key) == [want], (key, s.get(key))
    assert "@system-service" in s["SystemCallFilter"]


# ---------------------------------------------------------------------- the agent
def test_agent_unit_runs_the_robots_own_file_and_devices_from_its_env_files() -> None:
    unit, args = parsed("tcr-agent@.service", agent)
    fleet_env, robot_env = env_file(SYSTEMD / "fleet.env.example"), env_file(SYSTEMD / "robot.env.example")
    assert (args.id, args.config, args.fleet) == (INSTANCE, f"/etc/tcr/{INSTANCE}.toml", fleet_env["TCR_FLEET"])
    assert args.base == robot_env["TCR_BASE"] and args.base.startswith("create2:/dev/")
    assert args.gnss is not None and args.gnss.startswith("nmea:/dev/")
    assert (args.mode, args.connect, args.zenoh_config) == ("client", [fleet_env["TCR_ROUTER"]], "/etc/tcr/zenoh/client.json5")
    assert args.clock == "realtime"  # a real base: never lock-step
    assert unit["Service"]["EnvironmentFile"] == ["/etc/tcr/fleet.env", "/etc/tcr/%i.env"]


def test_agent_unit_may_open_the_serial_ports_and_nothing_else() -> None:
    s = read_unit("tcr-agent@.service")["Service"]
    assert sorted(s["DeviceAllow"]) == ["char-ttyACM rw", "char-ttyUSB rw"]
    assert s.get("PrivateDevices", ["no"]) == ["no"]  # PrivateDevices=yes would hide /dev/ttyUSB*
    assert "dialout" in one({"Service": s}, "Service", "SupplementaryGroups").split()
    assert "ReadWritePaths" not in s and "StateDirectory" not in s  # an agent writes nothing


def test_agent_unit_states_the_restart_rule() -> None:
    text = " ".join((SYSTEMD / "tcr-agent@.service").read_text().replace("#", " ").split())
    assert "an agent never resumes a placement on its own" in text


def test_a_restarted_agent_is_idle_even_while_its_old_parent_publishes() -> None:
    """What the restart rule rests on: a fresh agent has no role, so the poses of the parent it
    followed before the restart do not make it move."""
    sc = load_scenario("paper-case1-corrected")
    c = AgentCore(AgentConfig("tcr-2", controller_params(sc, "leader"), controller_params(sc, "follower"), 3 * sc.period_s))
    for k in range(20):
        pose = m.Pose(robot_id="tcr-1", seq=k + 1, stamp_ns=k, x_m=0.1 * k, y_m=0.0, theta_rad=0.0, v_mps=0.3, omega_radps=0.0)
        c.on_parent_pose(pose, k * sc.period_s)
        rep = c.step(k * sc.period_s, (0.5, 0.0, 0.0), (0.0, 0.0))
        assert (c.role, rep.mode, rep.v_mps, rep.omega_radps) == ("none", "idle", 0.0, 0.0)


# ---------------------------------------------------------------------- supervisor and router
def test_supervisor_unit_writes_its_reports_in_its_state_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    unit, args = parsed("tcr-supervisor.service", supervisor)
    s = unit["Service"]
    assert one(unit, "Service", "StateDirectory") == "tcr-fleet"
    assert "/var/lib/tcr-fleet" in s["ReadWritePaths"]
    assert args.report_dir == "/var/lib/tcr-fleet/as-placed"
    # the supervisor's own default, under the unit's XDG_STATE_HOME, is the same folder
    monkeypatch.setenv("XDG_STATE_HOME", unit_env(unit)["XDG_STATE_HOME"])
    assert supervisor.default_report_dir() == Path(args.report_dir)
    assert args.fleet == env_file(SYSTEMD / "fleet.env.example")["TCR_FLEET"] and args.mode == "client"


def test_router_unit_listens_where_the_fleet_env_says_with_the_shipped_config() -> None:
    _, args = parsed("tcr-router.service", router_cmd)
    env = env_file(SYSTEMD / "fleet.env.example")
    assert args.listen == [env["TCR_ROUTER_LISTEN"]]
    assert Path(args.zenoh_config).name == "router.json5" and (ZENOH_DIR / "router.json5").is_file()


def commented_examples() -> dict[str, str]:
    """The variants the example env files show in comments (`#   KEY=value`: TLS, peers)."""
    out: dict[str, str] = {}
    for name in ("fleet.env.example", "robot.env.example"):
        for line in (SYSTEMD / name).read_text().splitlines():
            if (mt := re.fullmatch(r"#\s+(TCR_[A-Z_]+)=(.+)", line.strip())) is not None:
                out[mt.group(1)] = mt.group(2).strip()
    return out


@pytest.mark.parametrize(("name", "module"), [("tcr-agent@.service", agent), ("tcr-supervisor.service", supervisor),
                                              ("tcr-router.service", router_cmd)])
def test_the_variants_the_env_examples_suggest_parse_too(name: str, module) -> None:
    examples = commented_examples()
    assert {"TCR_MODE", "TCR_AGENT_ARGS", "TCR_SUPERVISOR_ARGS", "TCR_ROUTER_ARGS"} <= set(examples), examples
    _, args = parsed(name, module, examples)
    if hasattr(args, "tls_dir"):  # the TLS flags (agents/zenoh_cfg.py) where the examples put them
        assert args.tls_dir == "/etc/tcr/tls" and args.tls_name, vars(args)


# ---------------------------------------------------------------------- the Zenoh configs
def zenoh_args(*argv: str):
    p = Parser(prog="t")
    add_zenoh_flags(p)
    return p.parse_args(list(argv))


@pytest.mark.parametrize(("name", "mode", "flags"), [
    ("router.json5", "router", ["--listen", "tcp/127.0.0.1:0"]),
    ("client-example.json5", "client", []),
    ("client-example.json5", "client", ["--connect", "tcp/127.0.0.1:7447"]),
])
def test_zenoh_configs_are_strict_json_that_zenoh_accepts(name: str, mode: str, flags: list[str]) -> None:
    zenoh = pytest.importorskip("zenoh")
    path = ZENOH_DIR / name
    assert json.loads(path.read_text())["mode"] == mode  # zenoh_cfg reads them with json.loads
    cfg = config_dict(zenoh_args("--zenoh-config", str(path), "--mode", mode, *flags))
    zenoh.Config.from_json5(json.dumps(cfg))  # raises zenoh.ZError on an unknown key or a bad type
    assert cfg["scouting"]["multicast"]["enabled"] is False


def test_client_example_waits_for_its_router_instead_of_failing() -> None:
    cfg = config_dict(zenoh_args("--zenoh-config", str(ZENOH_DIR / "client-example.json5"), "--mode", "client"))
    assert cfg["connect"]["timeout_ms"] == -1 and cfg["connect"]["exit_on_failure"] is False
    assert cfg["connect"]["endpoints"]  # with the endpoints in the file, as the units can have them


def test_connect_flag_keeps_the_files_connect_settings() -> None:
    cfg = config_dict(zenoh_args("--zenoh-config", str(ZENOH_DIR / "client-example.json5"), "--mode", "client",
                                 "--connect", "tcp/127.0.0.1:7447"))
    assert cfg["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert cfg["connect"].get("timeout_ms") == -1


# ---------------------------------------------------------------------- systemd itself
def systemd_copy(tmp_path: Path) -> Path:
    """The units in tmp_path with ExecStart on this machine's `tcr` (verify checks it exists),
    and an instance of the agent's template."""
    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze on this machine: the units are checked by parsing only")
    tcr = Path(sys.executable).with_name("tcr")
    if not tcr.exists():
        pytest.skip(f"no `tcr` console script beside {sys.executable} to point ExecStart at")
    for name in UNITS:
        (tmp_path / name).write_text((SYSTEMD / name).read_text().replace(TCR, str(tcr)))
    (tmp_path / f"tcr-agent@{INSTANCE}.service").symlink_to("tcr-agent@.service")
    return tmp_path


def test_systemd_analyze_verify_finds_nothing_to_report(tmp_path: Path) -> None:
    d = systemd_copy(tmp_path)
    files = [str(d / n) for n in (*UNITS, f"tcr-agent@{INSTANCE}.service")]
    r = subprocess.run(["systemd-analyze", "verify", *files], capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    ours = [line for line in (r.stdout + r.stderr).splitlines() if str(d) in line or "tcr-" in line]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr


@pytest.mark.parametrize("name", ["tcr-router.service", "tcr-supervisor.service", f"tcr-agent@{INSTANCE}.service"])
def test_systemd_analyze_security_rates_the_units_exposure_low(tmp_path: Path, name: str) -> None:
    d = systemd_copy(tmp_path)
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", str(d / name)],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    mt = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout + r.stderr)
    if mt is None and "offline" in r.stderr:
        pytest.skip(f"this systemd-analyze has no offline security check: {r.stderr.strip()}")
    assert mt is not None, r.stdout + r.stderr
    assert float(mt.group(1)) <= MAX_EXPOSURE, r.stdout
