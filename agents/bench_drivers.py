"""`tcr bench drivers` (and the driver section of `tcr bench`): what the device side costs.

Timed on the drivers' real code paths, without hardware:
- GNSS: `GnssDriver.ingest` (framing, NMEA parse with pynmeagps and our checks, the fix gate,
  WGS-84 -> local frame) on the emulator's own epochs (GGA, RMC, HDT, GST at the robot's pose,
  2 cm noise), one epoch per chunk as a 10 Hz receiver delivers them;
- Create 2: `Create2Driver.poll` (read, stream parse with checksum, encoder unwrapping, stamps)
  on a pyserial `loop://` port carrying one 15 ms stream frame per read, as the OI sends them;
- the pose estimator: one odometry prediction per control period, one fix and one heading
  correction per GNSS epoch.
The share of one core used at 20 Hz control is computed from these per-item costs and the rates
the devices really produce (10 Hz x 4 sentences, 66.7 frames/s, 20 predictions, 10 corrections).
"""

from __future__ import annotations

import argparse
import math
import time
from datetime import datetime, timedelta, timezone

import numpy as np

from agents.console import Parser, table, write_json

PROG = "tcr bench drivers"
CONTROL_HZ = 20.0
GNSS_HZ = 10.0
STREAM_HZ = 1.0 / 0.015


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Time the GNSS and Create 2 drivers and the pose estimator.")
    p.add_argument("--epochs", type=int, default=2000, help="GNSS epochs to parse (4 sentences each)")
    p.add_argument("--frames", type=int, default=10000, help="Create 2 stream frames to decode")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON ('-' for stdout)")
    return p


def _per_item_us(total_ns: int, n: int) -> float:
    return total_ns / 1e3 / max(1, n)


def bench_gnss(epochs: int) -> dict:
    from agents.devices.gnss import GnssDriver
    from agents.devices.gnss_emu import DEFAULT_ORIGIN, GnssEmulator
    from agents.devices.simrobot import SimRobot
    from fleet.geodesy import LocalFrame
    from fleet.gnss_gate import GnssConfig

    lat, lon, h = DEFAULT_ORIGIN
    robot = SimRobot((0.0, 0.0, 0.3))
    robot.set_wheels(0.25, 0.3)
    emu = GnssEmulator(robot, LocalFrame(lat, lon, h), noise_m=0.02, seed=1)
    try:
        t0 = datetime(2026, 12, 14, 12, 0, 0, tzinfo=timezone.utc)
        chunks = []
        for k in range(epochs):
            robot.advance(0.1)
            chunks.append(b"".join(emu.epoch_lines(t0 + timedelta(seconds=0.1 * k))))
    finally:
        emu.stop()
    cfg = GnssConfig(origin_lat_deg=lat, origin_lon_deg=lon, origin_h_m=h, heading="dual_antenna")
    drv = GnssDriver("loop://", cfg)
    clock = time.perf_counter_ns
    start = clock()
    for k, chunk in enumerate(chunks):
        drv.ingest(chunk, 0.1 * k)
    total = clock() - start
    c = drv.counters
    sentences = c.sentences_ok + sum(c.rejected.values())
    return {
        "epochs": epochs,
        "sentences": sentences,
        "sentences_ok": c.sentences_ok,
        "rejected": dict(c.rejected),
        "per_sentence_us": _per_item_us(total, sentences),
        "sentences_per_s": sentences / (total / 1e9),
        "gate_ok_at_end": bool(drv.gate(0.1 * (epochs - 1)).ok),
    }


def bench_create2(frames: int) -> dict:
    from agents.devices import create2_oi as oi
    from agents.devices.create2 import Create2Driver
    from agents.devices.transport import write_whole
    from fleet.diffdrive import DiffDrive

    drv = Create2Driver("loop://", DiffDrive())
    drv.open(threads=False)
    try:
        port = drv._port  # the loop:// port: what we write into it, the driver reads
        drv.poll()  # the echo of its own init bytes (skipped as garbage, as a real OI's noise)
        left = right = 0
        payload = []
        for _ in range(frames):
            left, right = (left + 11) & 0xFFFF, (right + 12) & 0xFFFF  # ~0.3 m/s per wheel
            vals = [(pid, 0) for pid in oi.DRIVER_PACKETS]
            vals = [(p, oi.MODE_SAFE if p == 35 else left if p == 43 else right if p == 44 else v) for p, v in vals]
            payload.append(oi.encode_stream_frame(vals))
        clock = time.perf_counter_ns
        total, decoded = 0, 0
        for frame in payload:
            write_whole(port, frame)
            t0 = clock()
            decoded += drv.poll()
            total += clock() - t0
        stats = drv.stats()
    finally:
        drv.close()
    return {
        "frames": frames,
        "frame_bytes": len(payload[0]),
        "decoded": decoded,
        "frames_bad": stats["frames_bad"],
        "per_frame_us": _per_item_us(total, decoded),
        "frames_per_s": decoded / (total / 1e9),
    }


def bench_estimator(n: int = 5000) -> dict:
    from fleet.estimator import PoseEstimator

    est = PoseEstimator()
    est.update_position(0.0, 0.0, 0.02)
    est.set_heading(0.0, 0.01)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((n, 3)) * 0.02
    clock = time.perf_counter_ns
    tp = tu = 0
    for k in range(n):
        t0 = clock()
        est.predict(0.0149, 0.0151)
        t1 = clock()
        x, y, th = est.pose()
        est.update_position(x + noise[k, 0], y + noise[k, 1], 0.02)
        est.update_heading(th + 0.01 * noise[k, 2], 0.01)
        t2 = clock()
        tp, tu = tp + t1 - t0, tu + t2 - t1
    return {"predict_us": _per_item_us(tp, n), "correct_us": _per_item_us(tu, n), "n": n}


def run(epochs: int = 2000, frames: int = 10000) -> dict:
    g, c, e = bench_gnss(epochs), bench_create2(frames), bench_estimator()
    per_s_us = (
        GNSS_HZ * 4 * g["per_sentence_us"]
        + STREAM_HZ * c["per_frame_us"]
        + CONTROL_HZ * e["predict_us"]
        + GNSS_HZ * e["correct_us"]
    )
    return {
        "gnss": g,
        "create2": c,
        "estimator": e,
        "rates": {"control_hz": CONTROL_HZ, "gnss_sentences_per_s": 4 * GNSS_HZ, "stream_frames_per_s": STREAM_HZ},
        "core_share_at_20hz": per_s_us / 1e6,  # of one core, here
    }


def render(out: dict) -> str:
    g, c, e = out["gnss"], out["create2"], out["estimator"]
    rows = [
        ["NMEA sentence (frame+parse+gate+ENU)", g["per_sentence_us"], g["sentences_per_s"], g["sentences"], out["rates"]["gnss_sentences_per_s"]],
        [f"Create 2 stream frame ({c['frame_bytes']} B)", c["per_frame_us"], c["frames_per_s"], c["decoded"], out["rates"]["stream_frames_per_s"]],
        ["estimator predict (odometry)", e["predict_us"], 1e6 / e["predict_us"], e["n"], out["rates"]["control_hz"]],
        ["estimator correct (fix+heading)", e["correct_us"], 1e6 / e["correct_us"], e["n"], GNSS_HZ],
    ]
    share = out["core_share_at_20hz"]
    head = table(["item", "us_each", "per_s_here", "n", "needed_per_s"], rows)
    return (
        f"{head}\n"
        f"device side at 20 Hz control: {100 * share:.2f} % of one core here "
        f"(x5 for a Raspberry Pi 4 class core, an assumed factor, not measured: {500 * share:.1f} %)"
        + ("" if g["gate_ok_at_end"] and c["frames_bad"] == 0 else "  [WARNING: gate not ok or bad frames: the timing is of a failing path]")
    )


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.epochs < 10 or args.frames < 10:
        from agents.console import error

        return error(PROG, "--epochs and --frames must be >= 10")
    out = run(args.epochs, args.frames)
    if args.json != "-":
        print(render(out))
    if args.json:
        write_json(args.json, out)
    return 0 if math.isfinite(out["core_share_at_20hz"]) else 1
