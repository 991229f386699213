"""`tcr sim SCENARIO`: run a scenario in one process and report what happened."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.console import Parser, Progress, error, json_written, report_written, table
from fleet.errors import TcrError
from fleet.metrics import summary
from fleet.scenario import load_scenario, shipped_scenarios
from fleet.sim import simulate

PROG = "tcr sim"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Simulate a scenario in one process.")
    p.add_argument("scenario", nargs="?", help="a scenario file, or the name of a shipped one")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    p.add_argument("--json", metavar="OUT", help="write the metrics as JSON ('-' for stdout)")
    p.add_argument("--csv", metavar="DIR", help="write each robot's trajectory as CSV")
    p.add_argument("--plot", metavar="DIR", help="write paper-style figures as PNG (matplotlib)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.list:
        for name, desc in shipped_scenarios():
            print(f"{name:24s} {desc}")
        return 0
    if not args.scenario:
        return error(PROG, "give a scenario file or name (tcr sim --list shows the shipped ones)")
    try:
        sc = load_scenario(args.scenario)
        if args.plot:  # fail before the run, not after it
            from agents.plots import require_matplotlib

            require_matplotlib()
        res = simulate(sc, progress=Progress(sc.name, quiet=args.quiet or args.json == "-"))
        out = summary(res)
        if args.json != "-":
            print(render(out))
        written: list[Path] = []
        if args.csv:
            from agents.export import write_csv

            written += write_csv(res, Path(args.csv))
        if args.plot:
            from agents.plots import write_plots

            written += write_plots(res, Path(args.plot))
        if args.json:
            written += json_written(args.json, out)
    except (TcrError, OSError) as err:
        return error(PROG, str(err))
    return report_written(written)


def render(out: dict) -> str:
    rows = []
    for r in out["robots"]:
        fe = r["final_error"] or {}
        te = r.get("final_tracking_error") or {}
        rows.append(
            [
                r["id"],
                r["role"],
                r["parent"],
                r["settle_s"] if r["settle_s"] is not None else "never",
                fe.get("rho_m", te.get("x_m")),
                fe.get("psi_rad", te.get("y_m")),
                fe.get("beta_rad", te.get("theta_rad")),
                r["max_abs_v_mps"],
                r["max_abs_omega_radps"],
                r["bound_violations"],
                r["qp_failures"],
            ]
        )
    head = [
        "robot", "role", "parent", "settle_s", "err rho|x", "err psi|y", "err beta|th",
        "max|v|", "max|w|", "bound viol", "qp fail",
    ]
    sep = out["min_separation_m"]
    lines = [
        f"scenario {out['scenario']} ({out['linearization']} linearisation), {out['duration_s']:.1f} s",
        table(head, rows),
        f"min separation {sep:.3f} m" if sep is not None else "min separation -",
        f"control step {out['step_us']['median']:.0f} us median, {out['step_us']['p99']:.0f} us p99;"
        f" wall {out['wall_s']:.2f} s ({out['realtime_factor']:.0f}x real time)",
        "final errors: followers rho/psi/beta (m, rad) against their slot; leader x/y/theta against its reference",
    ]
    return "\n".join(lines)
