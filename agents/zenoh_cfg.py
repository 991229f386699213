"""Zenoh configuration shared by every process (STYLE.md 10): one set of flags, loopback-safe
defaults (multicast scouting off, listen on 127.0.0.1 only), validated by zenoh itself."""

from __future__ import annotations

import argparse
import json
import socket
from pathlib import Path

import zenoh

from fleet.errors import ConfigError


def add_zenoh_flags(p: argparse.ArgumentParser, default_listen: str = "tcp/127.0.0.1:0") -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help=f"(repeatable; default {default_listen})")
    g.add_argument("--mode", choices=("peer", "client", "router"), default="peer")
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config; the flags above override it")
    g.add_argument("--lease-ms", type=int, default=1000, help="transport lease (membership loss detection); default 1000")
    p.set_defaults(_default_listen=default_listen)


def config_dict(args: argparse.Namespace) -> dict:
    base: dict = {}
    if args.zenoh_config:
        try:
            base = json.loads(Path(args.zenoh_config).read_text())  # JSON subset of JSON5
        except (OSError, ValueError) as err:
            raise ConfigError(f"{args.zenoh_config}: cannot read Zenoh config: {err}") from err
    listen = args.listen if args.listen is not None else ([args._default_listen] if args.mode != "client" else [])
    base["mode"] = args.mode
    if listen:
        base["listen"] = {"endpoints": listen}
    if args.connect:
        base["connect"] = {"endpoints": args.connect}
    base.setdefault("scouting", {}).setdefault("multicast", {})["enabled"] = False
    if args.mode == "router":
        base["scouting"]["delay"] = 0
    lease = max(200, int(args.lease_ms))
    base.setdefault("transport", {}).setdefault("link", {}).setdefault("tx", {}).update(
        {"lease": lease, "keep_alive": 4}
    )
    return base


def open_session(args: argparse.Namespace) -> zenoh.Session:
    cfg = config_dict(args)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as err:
        raise ConfigError(f"zenoh: {err}") from err


def free_tcp_port() -> int:
    """An ephemeral port on 127.0.0.1 that was free a moment ago (for a router to listen on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_session(endpoint: str) -> zenoh.Session:
    """A peer session on 127.0.0.1 (listener on an ephemeral port) connected to endpoint."""
    ns = argparse.Namespace(
        connect=[endpoint], listen=["tcp/127.0.0.1:0"], mode="peer", zenoh_config=None,
        lease_ms=1000, _default_listen="tcp/127.0.0.1:0",
    )
    return open_session(ns)
