"""`tcr emulate create2|gnss|robot`: device emulators on ptys, speaking the real protocols.

- `create2`: the iRobot Create 2 Open Interface for one simulated base;
- `gnss`: an RTK receiver (NMEA) for a robot standing still;
- `robot`: both on ONE simulated robot: the Create 2 emulator drives it, the GNSS emulator
  reports where it really is. This is what an agent on emulated devices needs:
  `tcr agent --base create2:<create2 link> --gnss nmea:<gnss link> --config robot.toml`.

Each prints the device paths to use (one `create2: PATH` / `gnss: PATH` line each) and runs until
SIGTERM/SIGINT or --seconds. `robot` unplugs and plugs back its GNSS on SIGUSR1 and its Create 2
on SIGUSR2 (the pty goes away; the link returns on a new one). `robot --truth-out FILE` writes the
true final pose as JSON, with the wheel-speed changes and the unplug events on this host's
monotonic clock, so a test can judge a run by where the robot stands, not by what it believes.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from pathlib import Path

from agents.console import Parser, error, write_json
from agents.devices.create2_emu import Create2Emulator
from agents.devices.gnss_emu import DEFAULT_ORIGIN, GnssEmulator, _floats
from agents.devices.simrobot import SimRobot
from fleet.errors import TcrError
from fleet.geodesy import LocalFrame

PROG = "tcr emulate"


def build_robot_parser() -> argparse.ArgumentParser:
    p = Parser(prog=f"{PROG} robot", description="A Create 2 base and an RTK receiver on one simulated robot (two ptys).")
    p.add_argument("--pose", default="0,0,0", help="X,Y,TH start pose: east m, north m, heading rad CCW from east")
    o = ",".join(repr(v) for v in DEFAULT_ORIGIN)
    p.add_argument("--origin", default=o, help=f"LAT,LON,H of the local frame's origin (default {o}); the robot file's [gnss] must say the same")
    p.add_argument("--noise", type=float, default=0.02, help="GNSS 1-sigma position noise per axis, m (default 0.02: RTK fixed)")
    p.add_argument("--rate", type=float, default=10.0, help="GNSS epochs per second (default 10)")
    p.add_argument("--gnss-quality", type=int, default=4, choices=range(0, 9), metavar="0-8", help="GGA quality the receiver reports (default 4, RTK fixed)")
    p.add_argument("--quantize", action="store_true", help="wheel speeds in the Create 2's ~28.5 mm/s steps")
    p.add_argument("--link-dir", default=None, help="make stable symlinks DIR/<name>-create2 and DIR/<name>-gnss (they survive a simulated unplug)")
    p.add_argument("--name", default="robot", help="name in the links (default robot)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    p.add_argument("--seed", type=int, default=None, help="noise seed")
    p.add_argument("--truth-out", default=None, help="write the true final pose here (JSON) on exit")
    return p


def main_robot(argv: list[str]) -> int:
    args = build_robot_parser().parse_args(argv)
    try:
        x, y, th = _floats(args.pose, 3, "--pose")
        lat, lon, h = _floats(args.origin, 3, "--origin")
        origin = LocalFrame(lat, lon, h)
        if not (math.isfinite(args.noise) and 0.0 <= args.noise <= 100.0):
            raise TcrError(f"--noise: expected 0..100 m, got {args.noise!r}")
        if not (math.isfinite(args.rate) and 0.1 <= args.rate <= 100.0):
            raise TcrError(f"--rate: expected 0.1..100 Hz, got {args.rate!r}")
        if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
            raise TcrError(f"--seconds: expected > 0, got {args.seconds!r}")
        links = (None, None)
        if args.link_dir:
            d = Path(args.link_dir)
            d.mkdir(parents=True, exist_ok=True)
            links = (str(d / f"{args.name}-create2"), str(d / f"{args.name}-gnss"))
        robot = SimRobot((x, y, th))
        base = Create2Emulator(robot, links[0], quantize=args.quantize, seed=args.seed)
        gnss = GnssEmulator(robot, origin, rate_hz=args.rate, noise_m=args.noise, link=links[1], seed=args.seed, quality=args.gnss_quality)
    except TcrError as err:
        return error(f"{PROG} robot", str(err))
    except OSError as err:
        return error(f"{PROG} robot", f"cannot create the ptys: {err.strerror or err}")
    done = threading.Event()
    toggles: list[str] = []  # unplug / plug back, asked for by SIGUSR1 (GNSS) and SIGUSR2 (Create 2)
    events: list[tuple[float, str]] = []
    handlers = {signal.SIGTERM: lambda *_: done.set(), signal.SIGINT: lambda *_: done.set(),
                signal.SIGUSR1: lambda *_: toggles.append("gnss"), signal.SIGUSR2: lambda *_: toggles.append("create2")}
    old = {s: signal.signal(s, h) for s, h in handlers.items()}
    gone = {"gnss": False, "create2": False}
    end = None if args.seconds is None else time.monotonic() + args.seconds
    try:
        base_path = base.start()
        gnss.start()
        print(f"create2: {links[0] or base_path}", flush=True)
        print(f"gnss: {links[1] or gnss.device}", flush=True)
        while not done.is_set() and (end is None or time.monotonic() < end):
            while toggles:
                dev = toggles.pop(0)
                emu = gnss if dev == "gnss" else base
                if gone[dev]:
                    emu.come_back()
                else:
                    emu.vanish()
                gone[dev] = not gone[dev]
                events.append((time.monotonic(), f"{dev}_{'vanish' if gone[dev] else 'back'}"))
            done.wait(0.01)
    finally:
        gnss.stop()
        base.stop()
        for s, handler in old.items():
            signal.signal(s, handler)
    px, py, pth = robot.pose()
    truth = {
        "x_m": px, "y_m": py, "theta_rad": math.atan2(math.sin(pth), math.cos(pth)), "t_s": robot.t_s,
        "create2": base.snapshot(), "events": events, "wheels": list(robot.wheel_log),
    }
    if args.truth_out:
        write_json(args.truth_out, truth)
    print(f"{PROG} robot: true final pose {px:.4f}, {py:.4f}, {pth:.4f}", file=sys.stderr)
    return 0


def main(argv: list[str]) -> int:
    kinds = {"create2", "gnss", "robot"}
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: {PROG} {{create2,gnss,robot}} [options]\n\n{__doc__}", file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    kind, rest = argv[0], argv[1:]
    if kind not in kinds:
        return error(PROG, f"unknown device {kind!r} (choose from create2, gnss, robot)")
    if kind == "create2":
        from agents.devices import create2_emu

        return int(create2_emu.main(rest))
    if kind == "gnss":
        from agents.devices import gnss_emu

        return int(gnss_emu.main(rest))
    return main_robot(rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
