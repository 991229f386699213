"""`tcr bench lockstep`: how much faster than real time a lock-step fleet runs.

Each run is a whole `tcr demo --clock lockstep` (its own router, supervisor and one agent
process per robot, compared with `tcr sim` at the end); the runs of the clock windows asked
for alternate, so the ratio between windows is measured side by side on the same machine
minutes, whatever its speed that hour."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from agents.bench_fleet import cpu_share, cpu_split
from agents.console import Parser, error, table, write_json
from agents.supervisor import DEFAULT_WINDOW, window_error

PROG = "tcr bench lockstep"
TARGET_X = 20.0  # issue 3: the paper's Case 1 with 3 agents at >= 20x real time


def build_parser() -> Parser:
    p = Parser(prog=PROG, description="Lock-step runs of a scenario, clock windows side by side.")
    p.add_argument("--scenario", default="paper-case1-corrected")
    p.add_argument("--windows", default=f"1,{DEFAULT_WINDOW}",
                   help=f"comma-separated clock windows in ticks (default 1,{DEFAULT_WINDOW}: one tick at a time, and the default)")
    p.add_argument("--repeat", type=int, default=3, help="runs per window, alternating (default 3)")
    p.add_argument("--record", action="store_true", help="record each run as tcr demo does by default (off: the fleet alone)")
    p.add_argument("--json", metavar="OUT")
    return p


def parse_windows(text: str) -> list[int]:
    try:
        ws = [int(w) for w in text.split(",")]
    except ValueError:
        raise ValueError(f"--windows: expected whole numbers separated by commas, got {text!r}") from None
    for w in ws:
        if (bad := window_error(w, "--windows")) is not None:
            raise ValueError(bad)
    return ws


def one_run(scenario: str, window: int, record: bool, tmp: Path, i: int) -> dict:
    """One `tcr demo --clock lockstep` in a child process; its summary."""
    out, js = tmp / f"w{window}-{i}", tmp / f"w{window}-{i}.json"
    cmd = [sys.executable, "-m", "agents.cli", "demo", "--clock", "lockstep", "--lockstep-scenario", scenario,
           "--lockstep-window", str(window), "--quiet", "--out", str(out), "--json", str(js), *([] if record else ["--no-record"])]
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=600)
    if not js.exists():
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"window {window}, run {i + 1}: tcr demo exited {done.returncode}: {last}")
    return json.loads(js.read_text())


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        windows = parse_windows(args.windows)
    except ValueError as err:
        return error(PROG, str(err))
    if args.repeat < 1:
        return error(PROG, f"--repeat: expected a whole number >= 1, got {args.repeat}")
    runs: dict[int, list[dict]] = {w: [] for w in windows}
    c0 = cpu_split()
    try:
        with tempfile.TemporaryDirectory(prefix="tcr-bench-lockstep-") as tmp:
            for i in range(args.repeat):
                for w in windows:
                    runs[w].append(one_run(args.scenario, w, args.record, Path(tmp), i))
    except (RuntimeError, subprocess.TimeoutExpired) as err:
        return error(PROG, str(err))
    machine = cpu_share(c0, cpu_split())
    rows, res = [], {}
    for w, rs in runs.items():
        xs = [r["realtime_factor"] for r in rs]
        res[str(w)] = {"realtime_factor": {"median": float(np.median(xs)), "min": min(xs), "max": max(xs), "runs": xs},
                       "wall_s_median": float(np.median([r["wall_s"] for r in rs])), "ticks": rs[0]["ticks"],
                       "max_abs_diff_vs_sim": max(r["max_abs_diff_vs_sim"] for r in rs),
                       "matches_sim": all(r["matches_sim"] for r in rs)}
        r = res[str(w)]
        r["holds"] = r["realtime_factor"]["median"] >= TARGET_X and r["matches_sim"]
        rows.append([w, r["ticks"], f"{r['realtime_factor']['median']:.1f}", f"{min(xs):.1f} - {max(xs):.1f}",
                     f"{1e3 * r['wall_s_median'] / max(1, r['ticks']):.2f}", f"{r['max_abs_diff_vs_sim']:.1e}",
                     "holds" if r["holds"] else "MISSES"])
    print(table(["window (ticks)", "ticks", "x real time (median)", "min - max", "ms per tick", "largest diff vs tcr sim",
                 f">= {TARGET_X:g}x, = tcr sim"], rows))
    base = res[str(windows[0])]["realtime_factor"]["median"]
    for w in windows[1:]:
        print(f"window {w} / window {windows[0]}: {res[str(w)]['realtime_factor']['median'] / base:.2f}x (medians of {args.repeat} alternating runs)")
    print(f"{'with' if args.record else 'without'} the recording; machine busy {machine.get('busy_pct', 0):.0f} %,"
          f" steal {machine.get('steal_pct', 0):.1f} % over the runs")
    if args.json:
        write_json(args.json, {"scenario": args.scenario, "record": args.record, "repeat": args.repeat, "windows": res,
                               "machine": machine, "target_x": TARGET_X})
    return 0
