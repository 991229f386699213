"""The shared Zenoh flags (agents/zenoh_cfg.py) and the fleet's certificates and access control
(agents/certs_cmd.py): the configs they produce, checked against zenoh's own validation, without
opening a session or a socket."""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")
x509 = pytest.importorskip("cryptography.x509")

from cryptography.hazmat.primitives import serialization  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

from agents import certs_cmd  # noqa: E402
from agents.certs_cmd import Roster, acl_config  # noqa: E402
from agents.console import Parser  # noqa: E402
from agents.zenoh_cfg import add_zenoh_flags, config_dict  # noqa: E402
from fleet.errors import ConfigError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def parse(argv: list[str], default_listen: str = "tcp/127.0.0.1:0", mode: str | None = None):  # noqa: ANN201
    p = Parser(prog="t")
    add_zenoh_flags(p, default_listen=default_listen)
    if mode:
        p.set_defaults(mode=mode)
    return p.parse_args(argv)


def validated(cfg: dict) -> dict:
    """zenoh parses it (unknown keys and wrong types raise); returns cfg."""
    zenoh.Config.from_json5(json.dumps(cfg))
    return cfg


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki") / "certs"
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1,tcr-2", "--operators", "alice"]) == 0
    return d


# ---------------------------------------------------------------------------------- plain (unchanged)
def test_defaults_are_a_loopback_peer() -> None:
    assert validated(config_dict(parse([]))) == {
        "mode": "peer",
        "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 500, "keep_alive": 4}}},
    }


def test_router_client_connect_and_lease() -> None:
    r = validated(config_dict(parse([], default_listen="tcp/127.0.0.1:7447", mode="router")))
    assert r["mode"] == "router" and r["listen"] == {"endpoints": ["tcp/127.0.0.1:7447"]} and r["scouting"]["delay"] == 0
    c = validated(config_dict(parse(["--mode", "client", "--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--lease-ms", "50"])))
    assert "listen" not in c and c["connect"] == {"endpoints": ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]}
    assert c["transport"]["link"]["tx"]["lease"] == 200  # floored
    assert "tls" not in c["transport"]["link"] and "protocols" not in c["transport"]["link"]


def test_zenoh_config_file_is_merged_and_flags_win(tmp_path: Path) -> None:
    f = tmp_path / "z.json"
    f.write_text(json.dumps({"mode": "client", "queries_default_timeout": 1234, "scouting": {"multicast": {"enabled": True}}}))
    cfg = validated(config_dict(parse(["--zenoh-config", str(f)])))
    assert cfg["queries_default_timeout"] == 1234 and cfg["mode"] == "peer" and cfg["scouting"]["multicast"]["enabled"] is False


@pytest.mark.parametrize("text, what", [("{mode: peer", "cannot read Zenoh config"), ("[1, 2]", "a Zenoh config is a JSON object")])
def test_a_bad_zenoh_config_file_is_one_line(tmp_path: Path, text: str, what: str) -> None:
    f = tmp_path / "z.json5"
    f.write_text(text)
    with pytest.raises(ConfigError, match=what) as info:
        config_dict(parse(["--zenoh-config", str(f)]))
    assert "\n" not in str(info.value) and str(f) in str(info.value)


# ---------------------------------------------------------------------------------- TLS flags
def test_tls_client_by_default(certs: Path) -> None:
    cfg = validated(config_dict(parse(["--tls-dir", str(certs), "--tls-name", "robot-tcr-1", "--connect", "tls/127.0.0.1:7447"])))
    assert cfg["mode"] == "client" and "listen" not in cfg
    assert cfg["connect"] == {"endpoints": ["tls/127.0.0.1:7447"]}
    link = cfg["transport"]["link"]
    assert link["protocols"] == ["tls"]
    tls = link["tls"]
    assert tls["enable_mtls"] is True  # on the connector too, or it never shows its certificate
    assert tls["root_ca_certificate"] == str((certs / "ca.crt").resolve())
    for side in ("connect", "listen"):
        assert tls[f"{side}_certificate"] == str((certs / "robot-tcr-1.crt").resolve())
        assert tls[f"{side}_private_key"] == str((certs / "robot-tcr-1.key").resolve())
    assert all(Path(v).is_absolute() for k, v in tls.items() if k != "enable_mtls")


def test_tls_router_listens_on_tls_and_loads_the_acl(certs: Path) -> None:
    args = ["--tls-dir", str(certs), "--tls-name", "router-main", "--zenoh-config", str(certs / certs_cmd.ACL_FILE)]
    cfg = validated(config_dict(parse(args, default_listen="tcp/127.0.0.1:7447", mode="router")))
    assert cfg["listen"] == {"endpoints": ["tls/127.0.0.1:7447"]}
    assert cfg["access_control"]["enabled"] is True and cfg["access_control"]["default_permission"] == "deny"
    assert cfg["transport"]["link"]["tls"]["listen_certificate"].endswith("router-main.crt")


@pytest.mark.parametrize("argv, what", [
    (["--tls-dir", "{d}"], "--tls-dir and --tls-name go together"),
    (["--tls-name", "supervisor"], "--tls-dir and --tls-name go together"),
    (["--tls-dir", "{d}", "--tls-name", "robot-tcr-7"], "no robot-tcr-7.crt"),
    (["--tls-dir", "{d}/nowhere", "--tls-name", "supervisor"], "no ca.crt"),
    (["--tls-dir", "{d}", "--tls-name", "../certs/supervisor"], "expected a file stem"),
    (["--tls-dir", "{d}", "--tls-name", "supervisor", "--mode", "peer"], "--mode peer: with --tls-dir run as a client"),
    (["--tls-dir", "{d}", "--tls-name", "supervisor", "--connect", "tcp/127.0.0.1:7447"], "--connect tcp/127.0.0.1:7447: with --tls-dir every endpoint is tls/"),
    (["--tls-dir", "{d}", "--tls-name", "router-main", "--mode", "router", "--listen", "tcp/127.0.0.1:0"], "--listen tcp/127.0.0.1:0: with --tls-dir"),
])
def test_bad_tls_flags_are_one_line(certs: Path, argv: list[str], what: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_dict(parse([a.replace("{d}", str(certs)) for a in argv]))
    assert what in str(info.value) and "\n" not in str(info.value)


# ---------------------------------------------------------------------------------- access control
def _allowed(acl: dict, cn: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Zenoh's decision for a deny-by-default ACL made of allow rules only (as acl_config makes
    them): allowed iff a policy of a subject matching cn (or of a subject without
    cert_common_names) has a rule for this message and flow whose key expression includes key."""
    assert acl["default_permission"] == "deny" and all(r["permission"] == "allow" for r in acl["rules"])
    subjects = {s["id"] for s in acl["subjects"] if "cert_common_names" not in s or cn in s["cert_common_names"]}
    rules = {r["id"]: r for r in acl["rules"]}
    for pol in acl["policies"]:
        if subjects & set(pol["subjects"]):
            for r in (rules[i] for i in pol["rules"]):
                if message in r["messages"] and flow in r["flows"] and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"]):
                    return True
    return False


F = "tcr/f1"
TABLE = [
    # a robot: only its own pose, status and step report; its own token and queryables
    ("robot:tcr-1", "put", f"{F}/robot/tcr-1/pose", True),
    ("robot:tcr-1", "put", f"{F}/robot/tcr-1/status", True),
    ("robot:tcr-1", "put", f"{F}/clock/done/tcr-1", True),
    ("robot:tcr-1", "put", f"{F}/robot/tcr-2/pose", False),
    ("robot:tcr-1", "put", f"{F}/clock/done/tcr-2", False),
    ("robot:tcr-1", "put", f"{F}/robot/tcr-1/cmd", False),
    ("robot:tcr-1", "put", f"{F}/robot/tcr-2/cmd", False),
    ("robot:tcr-1", "put", f"{F}/robot/*/cmd", False),
    ("robot:tcr-1", "put", f"{F}/**", False),
    ("robot:tcr-1", "put", f"{F}/estop", False),
    ("robot:tcr-1", "put", f"{F}/clock", False),
    ("robot:tcr-1", "delete", f"{F}/robot/tcr-1/pose", False),
    ("robot:tcr-1", "put", "tcr/f2/robot/tcr-1/pose", False),
    ("robot:tcr-1", "liveliness_token", f"{F}/alive/tcr-1", True),
    ("robot:tcr-1", "liveliness_token", f"{F}/alive/tcr-2", False),
    ("robot:tcr-1", "liveliness_token", f"{F}/alive/*", False),
    ("robot:tcr-1", "declare_queryable", f"{F}/robot/tcr-1/status", True),
    ("robot:tcr-1", "reply", f"{F}/robot/tcr-1/pose", True),
    ("robot:tcr-1", "declare_queryable", f"{F}/robot/tcr-2/status", False),
    ("robot:tcr-1", "declare_queryable", f"{F}/supervisor/place", False),
    ("robot:tcr-1", "reply", f"{F}/supervisor/place", False),
    ("robot:tcr-1", "query", f"{F}/supervisor/place", False),
    ("robot:tcr-1", "query", f"{F}/supervisor/status", False),
    ("robot:tcr-1", "query", f"{F}/robot/tcr-2/pose", True),  # a follower asks its parent
    ("robot:tcr-1", "declare_subscriber", f"{F}/robot/tcr-2/pose", True),
    ("robot:tcr-1", "declare_subscriber", f"{F}/robot/tcr-1/cmd", True),
    ("robot:tcr-1", "declare_subscriber", f"{F}/estop", True),
    ("robot:tcr-1", "declare_subscriber", f"{F}/clock", True),
    ("robot:tcr-1", "declare_subscriber", f"{F}/robot/tcr-2/cmd", False),
    ("robot:tcr-1", "declare_subscriber", f"{F}/**", False),
    ("robot:tcr-1", "declare_liveliness_subscriber", f"{F}/alive/*", True),
    # the supervisor commands, ticks, e-stops and serves requests; it is not a robot
    ("supervisor", "put", f"{F}/robot/tcr-1/cmd", True),
    ("supervisor", "put", f"{F}/robot/tcr-9/cmd", True),
    ("supervisor", "put", f"{F}/clock", True),
    ("supervisor", "put", f"{F}/estop", True),
    ("supervisor", "declare_queryable", f"{F}/supervisor/place", True),
    ("supervisor", "reply", f"{F}/supervisor/status", True),
    ("supervisor", "query", f"{F}/robot/tcr-1/status", True),
    ("supervisor", "declare_subscriber", f"{F}/clock/done/*", True),
    ("supervisor", "put", f"{F}/robot/tcr-1/pose", False),
    ("supervisor", "liveliness_token", f"{F}/alive/tcr-1", False),
    # operators ask the supervisor and may e-stop; they do not command robots directly
    ("operator:alice", "query", f"{F}/supervisor/place", True),
    ("operator:alice", "query", f"{F}/supervisor/status", True),
    ("operator:alice", "put", f"{F}/estop", True),
    ("operator:alice", "declare_subscriber", f"{F}/**", True),  # tcr record
    ("operator:alice", "put", f"{F}/robot/tcr-1/cmd", False),
    ("operator:alice", "put", f"{F}/clock", False),
    ("operator:alice", "declare_queryable", f"{F}/supervisor/place", False),
    # someone certified by the CA but not in the list, and a router
    ("robot:tcr-9", "put", f"{F}/robot/tcr-9/pose", False),
    ("robot:tcr-9", "declare_subscriber", f"{F}/estop", False),
    ("operator:mallory", "query", f"{F}/supervisor/place", False),
    ("router:main", "put", f"{F}/robot/tcr-1/cmd", True),
]


@pytest.mark.parametrize("cn, message, key, allowed", TABLE)
def test_access_control_table(cn: str, message: str, key: str, allowed: bool) -> None:
    acl = acl_config(Roster("f1", ("tcr-1", "tcr-2"), ("alice",)))["access_control"]
    assert _allowed(acl, cn, message, key) is allowed


def test_everything_may_leave_the_router_and_zenoh_accepts_the_acl() -> None:
    cfg = validated(acl_config(Roster("f1", ("tcr-1",), ())))
    acl = cfg["access_control"]
    assert _allowed(acl, "robot:tcr-1", "put", f"{F}/robot/tcr-1/cmd", flow="egress")
    assert "operators" not in {s["id"] for s in acl["subjects"]}  # no empty CN list (it would match everyone)
    assert all(s.get("cert_common_names", ["x"]) for s in acl["subjects"])


def test_the_shipped_example_is_what_the_generator_makes() -> None:
    shipped = json.loads((ROOT / "deploy" / "zenoh" / "router-acl.example.json").read_text())
    assert shipped == acl_config(Roster("demo", ("tcr-1", "tcr-2", "tcr-3", "tcr-4"), ("alice",), ("main",)))


# ---------------------------------------------------------------------------------- tcr certs
def _cert(p: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(p.read_bytes())


def test_init_makes_a_ca_and_one_certificate_per_member(tmp_path: Path) -> None:
    d = tmp_path / "c"
    argv = ["init", str(d), "--fleet", "f1", "--robots", "tcr-1,tcr-2", "--operators", "alice,bob", "--days", "30",
            "--hosts", "localhost,127.0.0.1,router.example,::1"]
    assert certs_cmd.main(argv) == 0
    ca = _cert(d / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    expect = {"robot-tcr-1": "robot:tcr-1", "robot-tcr-2": "robot:tcr-2", "supervisor": "supervisor",
              "operator-alice": "operator:alice", "operator-bob": "operator:bob", "router-main": "router:main"}
    for stem, cn in expect.items():
        c = _cert(d / f"{stem}.crt")
        c.verify_directly_issued_by(ca)
        certs_cmd.verify(d, stem)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert dt.timedelta(days=29) < c.not_valid_after_utc - dt.datetime.now(dt.timezone.utc) <= dt.timedelta(days=30)
        key = serialization.load_pem_private_key((d / f"{stem}.key").read_bytes(), password=None)
        assert key.public_key().public_numbers() == c.public_key().public_numbers()
        usages = set(c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        assert ExtendedKeyUsageOID.CLIENT_AUTH in usages
        assert (ExtendedKeyUsageOID.SERVER_AUTH in usages) is (stem == "router-main")
    san = _cert(d / "router-main.crt").extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "router.example"}
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1"}
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in d.iterdir()}
    assert all(v == 0o600 for k, v in modes.items() if k.endswith(".key")) and modes["ca.key"] == 0o600
    assert all(v == 0o644 for k, v in modes.items() if not k.endswith(".key"))
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert not [p for p in d.iterdir() if p.name.startswith(".")]  # no temp files left
    assert json.loads((d / certs_cmd.ACL_FILE).read_text()) == acl_config(Roster("f1", ("tcr-1", "tcr-2"), ("alice", "bob")))


def test_init_refuses_to_replace_a_ca_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "c"
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1"]) == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    capsys.readouterr()
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ca.crt exists" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1", "--force"]) == 0
    assert (d / "ca.crt").read_bytes() != before["ca.crt"]
    certs_cmd.verify(d, "robot-tcr-1")


@pytest.mark.parametrize("argv, what", [
    (["--robots", "tcr/1"], "robot id 'tcr/1': '/' at index 3 not allowed"),
    (["--robots", "tcr-1,tcr-1"], "robot id 'tcr-1' given twice"),
    (["--robots", "tcr-1,,tcr-2"], "empty name"),
    (["--robots", "tcr-1", "--operators", "al*ce"], "operator name 'al*ce'"),
    (["--robots", "tcr-1", "--routers", ""], "at least one router"),
    (["--robots", "tcr-1", "--hosts", "bad_host!"], "--hosts: 'bad_host!' is neither"),
    (["--robots", "tcr-1", "--days", "0"], "--days must be >= 1"),
    (["--robots", "tcr-1", "--fleet", "a b"], "fleet name 'a b'"),
])
def test_bad_arguments_are_one_line_and_write_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], what: str) -> None:
    d = tmp_path / "c"
    full = ["init", str(d), "--fleet", "f1", *argv]
    assert certs_cmd.main(full) == 2
    err = capsys.readouterr().err
    assert what in err and err.count("\n") == 1 and err.startswith("tcr certs")
    assert not d.exists()


def test_add_signs_new_members_with_the_same_ca(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "c"
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1"]) == 0
    old = (d / "robot-tcr-1.crt").read_bytes()
    assert certs_cmd.main(["add", str(d), "--robots", "tcr-5", "--operators", "carol"]) == 0
    certs_cmd.verify(d, "robot-tcr-5")
    certs_cmd.verify(d, "operator-carol")
    assert stat.S_IMODE((d / "robot-tcr-5.key").stat().st_mode) == 0o600
    assert (d / "robot-tcr-1.crt").read_bytes() == old
    acl = json.loads((d / certs_cmd.ACL_FILE).read_text())["access_control"]
    assert _allowed(acl, "robot:tcr-5", "put", f"{F}/robot/tcr-5/pose") and _allowed(acl, "operator:carol", "put", f"{F}/estop")
    capsys.readouterr()
    assert certs_cmd.main(["add", str(d), "--robots", "tcr-5"]) == 2
    assert "already has a certificate" in capsys.readouterr().err
    assert certs_cmd.main(["add", str(tmp_path / "none"), "--robots", "tcr-6"]) == 2
    assert "no fleet CA here" in capsys.readouterr().err


def test_acl_prints_the_access_control_of_the_members(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "c"
    assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1,tcr-2", "--operators", "alice"]) == 0
    capsys.readouterr()
    assert certs_cmd.main(["acl", str(d), "--out", "-"]) == 0
    assert json.loads(capsys.readouterr().out) == acl_config(Roster("f1", ("tcr-1", "tcr-2"), ("alice",)))
    (d / certs_cmd.MANIFEST).write_text('{"fleet": "f1"}')
    assert certs_cmd.main(["acl", str(d)]) == 2
    assert "expected an object with fleet, robots, operators, routers" in capsys.readouterr().err


def test_verify_rejects_a_certificate_of_another_ca(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert certs_cmd.main(["init", str(d), "--fleet", "f1", "--robots", "tcr-1"]) == 0
    os.replace(b / "robot-tcr-1.crt", a / "robot-tcr-1.crt")
    with pytest.raises(ConfigError, match="not signed by"):
        certs_cmd.verify(a, "robot-tcr-1")
