"""One-shot commands that ask the supervisor over Zenoh queries: place, recover, stop, estop,
resume, status. Each exits non-zero with one line when no supervisor answers."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import zenoh

from agents.console import Parser, error, table, write_json
from agents.zenoh_cfg import add_zenoh_flags, open_session
from fleet.errors import TcrError
from fleet.scenario import load_scenario
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

VERBS = ("place", "recover", "stop", "estop", "resume", "status")


def build_parser(verb: str) -> argparse.ArgumentParser:
    p = Parser(prog=f"tcr {verb}", description=f"Ask the supervisor to {verb}.")
    p.add_argument("--fleet", required=True)
    if verb in ("place", "recover"):
        p.add_argument("scenario", help="a scenario file, the name of a shipped one, or a work-zone file (deploy/zones/)")
    if verb == "estop":
        p.add_argument("--reason", default="operator e-stop")
    if verb == "status":
        p.add_argument("--json", metavar="OUT", help="write the fleet's state as JSON ('-' for stdout)")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for the supervisor")
    add_zenoh_flags(p)
    return p


def ask(session: zenoh.Session, fleet: str, verb: str, req: m.Request, timeout_s: float) -> m.Reply:
    """Send one request; the supervisor's reply, or TcrError when nobody answers.

    A fresh session needs a moment to learn the supervisor's queryable, and until then a query
    comes back empty at once with nothing executed, so empty results are retried; an error reply
    (e.g. the query's own timeout) is final.
    """
    dec = codec.Decoder(m.Reply)
    key = keys.supervisor_key(fleet, verb)
    deadline = time.monotonic() + timeout_s
    payload = codec.encode(req)
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        replies = list(session.get(key, payload=payload, timeout=left))
        for r in replies:
            if r.ok is not None:
                rep = dec.try_decode(r.ok.payload.to_bytes())
                if rep is not None:
                    return rep
                raise TcrError(f"bad reply on {key}: {dec.last_error}")
        if replies:
            err = replies[0].err
            raise TcrError(f"no supervisor answered on {key}: {err.payload.to_bytes().decode(errors='replace')}")
        time.sleep(0.05)
    raise TcrError(f"no supervisor answered on {key} within {timeout_s:g} s")


def zone_scenario_text(path: Path, verb: str) -> str | None:
    """A work-zone file (it has a [road] table): its planned placement or recovery scenario as
    TOML; None for any other file. Planning errors fail here, before anything is sent."""
    import tomllib

    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return None  # not ours to judge: the scenario loader says what is wrong with it
    if "road" not in data:
        return None
    from fleet.workzone import layout_scenarios, load_zone, plan_zone, scenario_toml

    place, recover = layout_scenarios(plan_zone(load_zone(path)))
    return scenario_toml(place if verb == "place" else recover)


def request_for(verb: str, args: argparse.Namespace) -> m.Request:
    if verb in ("place", "recover"):
        path = Path(args.scenario)
        zone_text = zone_scenario_text(path, verb) if path.is_file() else None
        if zone_text is not None:
            return m.PlaceRequest(scenario_toml=zone_text) if verb == "place" else m.RecoverRequest(scenario_toml=zone_text)
        sc = load_scenario(args.scenario)  # fails here, with the field, before anything is sent
        if path.is_file():
            text = path.read_text()
        else:
            from importlib import resources

            text = (resources.files("fleet") / "scenarios" / f"{sc.name}.toml").read_text()
        return m.PlaceRequest(scenario_toml=text) if verb == "place" else m.RecoverRequest(scenario_toml=text)
    return {"stop": m.StopRequest(), "estop": m.EStopRequest(engaged=True, reason=getattr(args, "reason", "")),
            "resume": m.ResumeRequest(), "status": m.StatusRequest()}[verb]


def main_for(verb: str, argv: list[str]) -> int:
    args = build_parser(verb).parse_args(argv)
    prog = f"tcr {verb}"
    try:
        keys.validate_id("fleet", args.fleet)
        req = request_for(verb, args)
        session = open_session(args)
    except (TcrError, ProtocolError, ValueError, OSError) as err:
        return error(prog, str(err))
    try:
        rep = ask(session, args.fleet, verb, req, args.timeout)
    except TcrError as err:
        return error(prog, str(err))
    finally:
        session.close()
    if not rep.ok:
        return error(prog, rep.message)
    if verb == "status":
        if args.json:
            write_json(args.json, rep.data)
        if args.json != "-":
            print(render_status(rep.data))
    else:
        print(rep.message)
    return 0


def render_status(d: dict) -> str:
    rows = []
    for rid in sorted(set(d.get("alive", [])) | set(d.get("robots", {}))):
        st = d.get("robots", {}).get(rid, {})
        err = st.get("error")
        pose = (st.get("x_m"), st.get("y_m"), st.get("theta_rad"))
        rows.append([
            rid + ("" if rid in d.get("alive", []) else " (lost)"),
            st.get("role", "-"), st.get("parent_id"), st.get("mode", "-"),
            "-" if pose[0] is None else f"{pose[0]:.2f},{pose[1]:.2f},{pose[2]:.2f}",
            "-" if not err else f"{err[0]:+.3f},{err[1]:+.3f},{err[2]:+.3f}",
            "-" if st.get("pose_age_s") is None else f"{st['pose_age_s'] * 1e3:.0f} ms",
            ",".join(st.get("faults", [])) or "-",
        ])
    head = ["robot", "role", "parent", "mode", "pose x,y,th", "error", "parent pose age", "faults"]
    f = d.get("formation")
    top = f"fleet {d.get('fleet')}: {len(d.get('alive', []))} alive" + (
        f", formation {f['scenario']} ({f['phase']})" if f else ", no formation") + (", E-STOP" if d.get("estop") else "")
    return top + "\n" + table(head, rows)


def main(argv: list[str]) -> int:  # pragma: no cover - dispatched per verb by agents.cli
    return main_for(argv[0], argv[1:])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
