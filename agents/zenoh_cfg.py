"""Zenoh configuration shared by every process (STYLE.md 10): one set of flags, loopback-safe
defaults (multicast scouting off, listen on 127.0.0.1 only), validated by zenoh itself.

Transport security (``--tls-dir DIR --tls-name NAME``, certificates from `tcr certs init`): every
link is TLS with client certificates (mTLS) against the fleet's CA ``DIR/ca.crt``; the process
shows ``DIR/NAME.crt`` (its CN is what the router's access control matches) and proves it with
``DIR/NAME.key``. Only routers listen; everything else is a client of a router (the default mode
under TLS), because a peer's own listener would let other certificate holders reach it directly,
past the router's access control. Every endpoint must then be ``tls/...``; plain TCP is refused
(``transport.link.protocols``). Without the flags nothing changes: plain TCP, peers by default.
"""

from __future__ import annotations

import argparse
import json
import socket
from pathlib import Path

import zenoh

from fleet.errors import ConfigError

TLS_CA = "ca.crt"


def add_zenoh_flags(p: argparse.ArgumentParser, default_listen: str = "tcp/127.0.0.1:0") -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help=f"(repeatable; default {default_listen})")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None, help="default peer; client with --tls-dir")
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config; the flags above override it")
    g.add_argument("--lease-ms", type=int, default=500, help="transport lease: a hung process is declared lost after about this long; default 500")
    g.add_argument("--tls-dir", metavar="DIR", default=None, help="mTLS: the fleet's certificate folder (tcr certs init); endpoints tls/...")
    g.add_argument("--tls-name", metavar="NAME", default=None,
                   help="with --tls-dir: this process's certificate, DIR/NAME.crt + .key (robot-<id>, supervisor, operator-<name>, router-<name>)")
    p.set_defaults(_default_listen=default_listen)


def tls_files(tls_dir: str, name: str) -> tuple[Path, Path, Path]:
    """(CA certificate, own certificate, own key) in a certificate folder; each must exist."""
    if not name or "/" in name or name.startswith("."):
        raise ConfigError(f"--tls-name {name!r}: expected a file stem in --tls-dir, e.g. robot-tcr-1 or supervisor")
    d = Path(tls_dir)
    files = (d / TLS_CA, d / f"{name}.crt", d / f"{name}.key")
    for f in files:
        if not f.is_file():
            raise ConfigError(f"--tls-dir {tls_dir}: no {f.name} (made by tcr certs init)")
    return files


def tls_section(tls_dir: str, name: str) -> dict:
    """``transport.link.tls`` for mTLS: the same certificate listening and connecting, the fleet
    CA as the only root, and ``enable_mtls`` on both sides (a connector without it never
    presents its certificate)."""
    ca, crt, key = (str(f.resolve()) for f in tls_files(tls_dir, name))
    return {
        "root_ca_certificate": ca,
        "enable_mtls": True,
        "listen_certificate": crt,
        "listen_private_key": key,
        "connect_certificate": crt,
        "connect_private_key": key,
    }


def _tls(args: argparse.Namespace) -> tuple[str, str] | None:
    d, n = getattr(args, "tls_dir", None), getattr(args, "tls_name", None)
    if d is None and n is None:
        return None
    if d is None or n is None:
        raise ConfigError("--tls-dir and --tls-name go together")
    return d, n


def config_dict(args: argparse.Namespace) -> dict:
    base: dict = {}
    if args.zenoh_config:
        try:
            base = json.loads(Path(args.zenoh_config).read_text())  # JSON subset of JSON5
        except (OSError, ValueError) as err:
            raise ConfigError(f"{args.zenoh_config}: cannot read Zenoh config: {err}") from err
        if not isinstance(base, dict):
            raise ConfigError(f"{args.zenoh_config}: a Zenoh config is a JSON object")
    tls = _tls(args)
    mode = args.mode or ("client" if tls else "peer")
    default_listen = args._default_listen
    if tls:
        if mode == "peer":
            raise ConfigError("--mode peer: with --tls-dir run as a client of a router (a peer's own listener is reachable past the router's access control)")
        if default_listen.startswith("tcp/"):
            default_listen = "tls/" + default_listen[len("tcp/"):]
    listen = args.listen if args.listen is not None else ([default_listen] if mode != "client" else [])
    if tls:
        for flag, eps in (("--listen", listen), ("--connect", args.connect)):
            for ep in eps:
                if not ep.startswith("tls/"):
                    raise ConfigError(f"{flag} {ep}: with --tls-dir every endpoint is tls/HOST:PORT")
    base["mode"] = mode
    # the flags give the endpoints; the file's other settings of the table (timeout_ms, retry)
    # stay: a client started before its router is reachable then waits instead of exiting
    if listen:
        base.setdefault("listen", {})["endpoints"] = listen
    if args.connect:
        base.setdefault("connect", {})["endpoints"] = args.connect
    base.setdefault("scouting", {}).setdefault("multicast", {})["enabled"] = False
    if mode == "router":
        base["scouting"]["delay"] = 0
    lease = max(200, int(args.lease_ms))
    link = base.setdefault("transport", {}).setdefault("link", {})
    link.setdefault("tx", {}).update({"lease": lease, "keep_alive": 4})
    if tls:
        link.setdefault("tls", {}).update(tls_section(*tls))
        link["protocols"] = ["tls"]
    return base


def open_session(args: argparse.Namespace) -> zenoh.Session:
    cfg = config_dict(args)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as err:
        msg = str(err).split(" at /", 1)[0]  # drop the Rust source location
        if _tls(args):
            msg += f" (mTLS: is {args.tls_name}.crt signed by the CA the router trusts, and is the router's certificate for that host?)"
        raise ConfigError(f"zenoh: {msg}") from err


def free_tcp_port() -> int:
    """An ephemeral port on 127.0.0.1 that was free a moment ago (for a router to listen on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_session(endpoint: str, tls_dir: str | None = None, tls_name: str | None = None) -> zenoh.Session:
    """A peer session on 127.0.0.1 (listener on an ephemeral port) connected to endpoint; with
    tls_dir and tls_name, a client of the router at endpoint (tls/...) over mTLS."""
    tls = tls_dir is not None or tls_name is not None
    ns = argparse.Namespace(
        connect=[endpoint], listen=None if tls else ["tcp/127.0.0.1:0"], mode="client" if tls else "peer",
        zenoh_config=None, lease_ms=1000, _default_listen="tcp/127.0.0.1:0", tls_dir=tls_dir, tls_name=tls_name,
    )
    return open_session(ns)
