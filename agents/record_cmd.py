"""`tcr record --fleet NAME --out RUN.mcap`: a fleet's Zenoh messages into an MCAP file.

Subscribes to ``tcr/<fleet>/**`` (every pose, status, command, e-stop, clock tick and step
report) and to the fleet's liveliness tokens (membership events). The Zenoh callbacks only stamp
the sample and hand it to a bounded queue; one writer thread decodes and writes
(:class:`agents.recording.Recorder`), so file I/O never runs on a Zenoh thread. A full queue
(a writer that cannot keep up) drops the sample and counts it: it never blocks the network side.

Prints one line when it is subscribed (``... ready``) and a summary at the end (messages per
topic, rejected payloads, drops). Stops cleanly on SIGINT/SIGTERM or after ``--seconds``, closing
the file (summary and indexes), exit 0. Bad arguments (fleet name, output path) fail with one
line before any session is opened. What a SIGKILL leaves: see :mod:`agents.recording`.

Times: ``log_time`` is the receive time on this host (wall clock on a monotonic base, ns since
the Unix epoch); ``publish_time`` is the sample's Zenoh timestamp when it has one (a router
stamps what it forwards by default), else the receive time.
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from agents.console import Parser, error, table
from agents.recording import Recorder, wall_clock_ns
from agents.zenoh_cfg import add_zenoh_flags, open_session
from fleet.errors import TcrError
from protocols import keys
from protocols.errors import ProtocolError

PROG = "tcr record"
QUEUE_MAX = 100_000  # samples waiting for the writer (~100 s of a 50-robot fleet's poses)

_STOP = object()


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Record a fleet's messages to an MCAP file (Foxglove Studio opens it).")
    p.add_argument("--fleet", required=True, help="fleet name (records tcr/<fleet>/**)")
    p.add_argument("--out", required=True, metavar="RUN.mcap", help="the file to write")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--flush-every-s", type=float, default=1.0,
                   help="complete a chunk at least this often, so a killed recorder loses at most this much (default 1; 0: only when a chunk is full)")
    p.add_argument("--nice", type=int, default=10,
                   help="raise this process's niceness by this much before any thread starts, so agents win the CPU "
                        "when both are runnable (default 10; 0 leaves it)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary table (the ready line stays)")
    add_zenoh_flags(p)
    return p


def renice_threads() -> None:
    """Give every thread of this process the main thread's niceness (Linux keeps niceness per
    thread; a thread started before os.nice, e.g. at an import, keeps the old one)."""
    target = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < target:
                os.setpriority(os.PRIO_PROCESS, tid, target)
        except OSError:  # the thread is gone
            pass


def check_out(path: Path, force: bool) -> None:
    """One-line TcrError unless ``path`` can be created (before any session is opened)."""
    if path.is_dir():
        raise TcrError(f"--out {path}: is a directory")
    if path.exists() and not force:
        raise TcrError(f"--out {path}: exists (--force overwrites it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise TcrError(f"--out {path}: no directory {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise TcrError(f"--out {path}: directory {parent} is not writable")


class Pipeline:
    """Zenoh callbacks -> queue -> writer thread -> Recorder. ``clock``: ns since the epoch."""

    def __init__(self, rec: Recorder, clock: Callable[[], int], maxsize: int = QUEUE_MAX) -> None:
        self.rec = rec
        self.clock = clock
        self.q: queue.Queue[Any] = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self.failure: str | None = None
        self._drop_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="tcr-record-writer", daemon=True)

    # ---------------------------------------------------------------- Zenoh callback threads
    def on_sample(self, sample: zenoh.Sample) -> None:
        now = self.clock()
        ts = sample.timestamp
        pub = ts.get_time_as_ntp64().as_nanos() if ts is not None else now  # uhlc: since the Unix epoch
        delete = sample.kind == zenoh.SampleKind.DELETE
        self._put((0, str(sample.key_expr), b"" if delete else sample.payload.to_bytes(), now, pub))

    def on_alive(self, sample: zenoh.Sample) -> None:
        now = self.clock()
        self._put((1, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, now, now))

    def _put(self, item: tuple) -> None:
        try:
            self.q.put_nowait(item)
        except queue.Full:  # the writer cannot keep up: drop, count, never block the network side
            with self._drop_lock:
                self.dropped += 1

    # ---------------------------------------------------------------- the writer thread
    def start(self) -> None:
        self._thread.start()

    @property
    def writing(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self.q.get(timeout=0.2)
                except queue.Empty:
                    self.rec.flush_if_due(self.clock())
                    continue
                if item is _STOP:
                    return
                what, key, payload, log_ns, pub_ns = item
                if what == 0:
                    self.rec.write(key, payload, log_ns, pub_ns)
                else:
                    self.rec.write_membership(key, payload, log_ns, pub_ns)
        except (OSError, TcrError) as err:
            self.failure = f"{self.rec.path}: cannot write: {getattr(err, 'strerror', None) or err}"

    def finish(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, then stop the thread (after the subscriptions are gone)."""
        if self._thread.is_alive():
            while True:
                try:
                    self.q.put(_STOP, timeout=0.5)
                    break
                except queue.Full:
                    if not self._thread.is_alive():
                        break
            self._thread.join(timeout_s)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    stop = threading.Event()
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(args, out, stop)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace, out: Path, stop: threading.Event) -> int:
    try:
        keys.validate_id("fleet name", args.fleet)
        if args.seconds < 0 or args.flush_every_s < 0:
            raise TcrError("--seconds and --flush-every-s must be >= 0")
        check_out(out, args.force)
        if args.nice < 0:
            raise TcrError("--nice must be >= 0 (a recorder never takes the CPU from the agents)")
        rec = Recorder(out, fleet=args.fleet, flush_every_s=args.flush_every_s or None,
                       metadata={"recorder": "tcr record", "started_unix_ns": str(time.time_ns())})
    except (TcrError, ProtocolError) as err:
        return error(PROG, str(err))
    if args.nice:
        os.nice(args.nice)  # before Zenoh's threads and the writer's: they inherit it (Linux: per thread)
    try:
        session = open_session(args)
    except TcrError as err:
        rec.close()
        out.unlink(missing_ok=True)  # nothing recorded: leave nothing behind
        return error(PROG, str(err))
    pipe = Pipeline(rec, wall_clock_ns())
    pipe.start()
    subs: list[Any] = []
    t0 = time.monotonic()
    try:
        subs.append(session.declare_subscriber(f"{keys.ROOT}/{args.fleet}/**", pipe.on_sample))
        subs.append(session.liveliness().declare_subscriber(keys.all_alive(args.fleet), pipe.on_alive, history=True))
        if args.nice:
            renice_threads()  # the session's and subscribers' threads exist now
        print(f"{PROG}: recording {keys.ROOT}/{args.fleet}/** to {out} ready", flush=True)
        while not stop.is_set():
            left = args.seconds - (time.monotonic() - t0) if args.seconds else 0.5
            if args.seconds and left <= 0:
                break
            stop.wait(min(0.5, left))
            if pipe.failure is not None:
                break
            if not pipe.writing:  # an unexpected error in the writer: its traceback is on stderr
                pipe.failure = f"{out}: the writer thread stopped"
                break
    finally:
        for s in subs:
            s.undeclare()
        session.close()  # no callback runs after this
        pipe.finish()
        try:
            rec.close()
        except OSError as err:
            pipe.failure = pipe.failure or f"{rec.path}: cannot finish the file: {err.strerror or err}"
    wall = time.monotonic() - t0
    if pipe.failure is not None:
        return error(PROG, pipe.failure)
    if not args.quiet:
        print(render(rec, pipe.dropped, wall))
    return 0


def render(rec: Recorder, dropped: int, wall_s: float) -> str:
    rows: list[list[Any]] = [[topic, n, f"{n / wall_s:.1f}" if wall_s > 0 else "-"] for topic, n in sorted(rec.counts.items())]
    lines = [table(["topic", "messages", "per s"], rows) if rows else "no messages"]
    total_rej = sum(rec.rejected.values())
    lines.append(f"{rec.written} messages in {wall_s:.1f} s to {rec.path}; rejected {total_rej}; dropped {dropped}")
    for key, n in sorted(rec.rejected.items()):
        lines.append(f"  rejected on {key}: {n} (last: {rec.last_error.get(key, '')})")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
