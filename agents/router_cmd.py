"""`tcr router`: a Zenoh router as a process (there is no zenohd on PyPI)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from agents.console import Parser, error
from agents.zenoh_cfg import add_zenoh_flags, config_dict, open_session
from fleet.errors import TcrError

PROG = "tcr router"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run a Zenoh router.")
    add_zenoh_flags(p, default_listen="tcp/127.0.0.1:7447")
    p.set_defaults(mode="router")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    args.mode = "router"
    try:
        cfg = config_dict(args)
        session = open_session(args)
    except (TcrError, ValueError) as err:
        return error(PROG, str(err))
    extra = ""
    if args.tls_dir:
        acl = cfg.get("access_control") or {}
        extra = f" (mTLS; access control: {len(acl.get('rules') or [])} rules)" if acl.get("enabled") else " (mTLS; no access control)"
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    print(f"{PROG}: listening on {', '.join(cfg.get('listen', {}).get('endpoints', []))}{extra}", file=sys.stderr, flush=True)
    try:
        done.wait()
    finally:
        session.close()
    return 0
