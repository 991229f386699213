"""The `tcr` command: one entry point, one module per subcommand (each build_parser + main)."""

from __future__ import annotations

import argparse
import importlib
import sys

from agents.console import Parser

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("agents.demo", "the main job: a loopback fleet places, takes a joiner, recovers"),
    "sim": ("agents.sim_cmd", "simulate a scenario in one process (no network)"),
    "bench": ("agents.bench_cmd", "time the control step, the cvxpy baseline and a whole simulation"),
    "agent": ("agents.agent", "run one robot's agent (Zenoh)"),
    "supervisor": ("agents.supervisor", "run the fleet's supervisor (Zenoh)"),
    "router": ("agents.router_cmd", "run a Zenoh router"),
    "place": ("agents.request_cmd", "ask the supervisor to place a formation from a scenario"),
    "recover": ("agents.request_cmd", "ask the supervisor to recover the formation (a scenario)"),
    "stop": ("agents.request_cmd", "ask the supervisor to stop every robot (controlled stop)"),
    "estop": ("agents.request_cmd", "fleet-wide emergency stop, latching until resume"),
    "resume": ("agents.request_cmd", "release stop and e-stop"),
    "status": ("agents.request_cmd", "the fleet's state as a table (--json)"),
    "emulate": ("agents.emulate_cmd", "emulate a robot's devices on ptys (create2, gnss, robot)"),
    "plan": ("agents.plan_cmd", "lay out a work zone's cones from a standard (and draw it)"),
    "record": ("agents.record_cmd", "record a fleet's messages to an MCAP file"),
    "plot": ("agents.plot_cmd", "draw the paper-style figures from a recording"),
    "certs": ("agents.certs_cmd", "a fleet's certificates (mTLS) and the router's access control"),
    "fuzz": ("agents.fuzz_cmd", "send hostile payloads to every key a running fleet listens to"),
}


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="tcr",
        description="tcr-fleet: formation placement and recovery of traffic cone robots",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        build_parser().print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"tcr: unknown command {name!r} (commands: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        if module.__name__ == "agents.request_cmd":
            return int(module.main_for(name, rest))
        return int(module.main(rest))
    except KeyboardInterrupt:
        print("tcr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
