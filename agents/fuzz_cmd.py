"""`tcr fuzz --fleet NAME`: hostile payloads on every key the agents and the supervisor listen to,
while the fleet runs; then what the receivers counted.

What it sends (payloads from :mod:`agents.fuzz`, reproducible from ``--seed``), one row per key:

    tcr/<fleet>/robot/<parent>/pose      each parent of the formation: hostile Poses, plus valid
                                         but stale ones of the real parent (replayed, duplicated,
                                         late): its followers must ignore them (newest by seq)
    tcr/<fleet>/robot/<id>/cmd           each robot alive: hostile Commands
    tcr/<fleet>/estop                    hostile EStops (every agent)
    tcr/<fleet>/clock                    hostile ClockTicks (agents listen in lock-step only)
    tcr/<fleet>/alive/<odd>              liveliness tokens declared and undeclared under names that
                                         are no robot ids (odd characters, look-alikes, 65+
                                         characters, the chunks * and **): the supervisor
    tcr/<fleet>/robot/*/status           hostile Statuses under real and odd ids: the supervisor
    tcr/<fleet>/robot/*/pose             hostile Poses under the other robots' and odd ids
    tcr/<fleet>/clock/done/*             hostile StepDones under real and odd ids
    tcr/<fleet>/supervisor/<verb>        queries with hostile Request payloads (or none), each verb

Nothing valid is sent on a command, e-stop or request key (the generators' guard drops what this
build would accept): a valid command legitimately changes the fleet, and keeping those out is
access control's job. Puts use congestion control BLOCK, so every payload really arrives, at the
pace of the slowest receiver (``--rate`` caps it lower). Puts, liveliness tokens and queries run on
a thread each; the fuzzer renices itself (``--nice``) so that on a shared machine the fleet wins
the CPU. ``--distinct-keys 0`` makes nearly every odd key name new (a key-cardinality attack).

Before and after, it reads each robot's Status (its status queryable) and prints per key what was
sent, and per robot the rejections it counted (``rejected_messages``) against what was sent to
its keys, and its missed control deadlines (``overruns`` / ``periods``) over the run. Exit 0 when
every robot and the supervisor still answer, every robot counted at least what it was sent,
every query was refused, and the overrun ratio is within ``--max-overrun-ratio``; 1 otherwise;
2 on a bad argument or when no supervisor answers.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh

from agents import fuzz
from agents.console import Parser, Progress, error, table, write_json
from agents.record_cmd import renice_threads
from agents.request_cmd import ask
from agents.zenoh_cfg import add_zenoh_flags, open_session
from fleet.errors import TcrError
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

PROG = "tcr fuzz"
KINDS = ("parent-pose", "cmd", "estop", "clock", "alive", "status", "pose", "done", "supervisor")
VERBS = ("place", "recover", "stop", "estop", "resume", "status")
BLOCK = zenoh.CongestionControl.BLOCK


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Send hostile payloads to every key a running fleet listens to; report what its receivers counted.")
    p.add_argument("--fleet", required=True, help="fleet name (tcr/<fleet>/...)")
    p.add_argument("--per-key", type=int, default=100_000, metavar="N", help="payloads per key (default 100000)")
    p.add_argument("--keys", nargs="+", choices=KINDS, default=list(KINDS), metavar="KIND",
                   help=f"which keys (default all: {' '.join(KINDS)})")
    p.add_argument("--seed", default="0", help="seed of the payloads (same seed, same bytes; default 0)")
    p.add_argument("--rate", type=float, default=0.0,
                   help="payloads per second over all keys (default 0: as fast as the receivers take them, congestion control BLOCK)")
    p.add_argument("--inflight", type=int, default=32, help="queries waiting for a reply at most (default 32)")
    p.add_argument("--stale-share", type=float, default=0.2, help="share of valid stale poses on a parent's pose key (default 0.2)")
    p.add_argument("--distinct-keys", type=int, default=512, metavar="N",
                   help="about N different odd id chunks per key pattern (default 512; 0: nearly every one new, "
                        "a key-cardinality attack: Zenoh keeps a resource per key seen, so each new key costs more)")
    p.add_argument("--settle-s", type=float, default=3.0, help="after sending: counts unchanged this long are final (default 3)")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for the supervisor and for replies (default 15)")
    p.add_argument("--max-overrun-ratio", type=float, default=0.001, help="missed deadlines / periods allowed over the run (default 0.001)")
    p.add_argument("--nice", type=int, default=10,
                   help="raise this process's niceness by this much, so the fleet's processes win the CPU when they share "
                        "the machine with the fuzzer (default 10; 0 leaves it)")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON ('-': stdout)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    add_zenoh_flags(p)
    return p


# ------------------------------------------------------------------------------------ rows


@dataclass
class Row:
    """One key (or key pattern) and what was sent on it."""

    label: str
    kind: str  # "put", "query" or "token"
    receivers: list[str]  # robot ids that count rejections of it (supervisor and recorder: not counted)
    payloads: Iterator[fuzz.Hostile]
    key: Callable[[], str]
    pose_row: bool = False  # on tcr/<fleet>/robot/*/pose: an agent with the separation guard hears it too
    sent: int = 0
    families: Counter[str] = field(default_factory=Counter)
    busy_s: float = 0.0  # time spent sending (making the payload, put / get / token)
    refused_locally: int = 0  # zenoh refused the key (never happens with hostile_ids) or the put
    last_local_error: str | None = None
    stream: fuzz.HostileStream | None = None
    stale: fuzz.StalePoses | None = None
    # queries
    replies_refused: int = 0  # ok=False, "bad request: ..."
    replies_accepted: int = 0  # the supervisor executed it: must stay 0
    replies_missing: int = 0  # no reply or an error reply (timeout)
    last_reply: str | None = None

    @property
    def hostile(self) -> int:
        """Payloads the receivers must reject (the stale poses are valid)."""
        return self.sent - self.families.get("stale_pose", 0)


def _rotating(rng: random.Random, fixed: list[str], odd: Iterator[str], make: Callable[[str], str]) -> Callable[[], str]:
    """Keys under real ids (``fixed``) and odd ones, half and half."""

    def key() -> str:
        if fixed and rng.random() < 0.5:
            return make(rng.choice(fixed))
        return make(next(odd))

    return key


def _fixed(key: str) -> Callable[[], str]:
    return lambda: key


def build_rows(fleet: str, snap: dict, kinds: list[str], seed: str, stale_share: float, distinct: int = 512) -> list[Row]:
    robots = sorted(snap.get("alive", []))
    f = snap.get("formation") or {}
    parents: dict[str, list[str]] = {}
    for rid, fol in (f.get("followers") or {}).items():
        parents.setdefault(fol["parent"], []).append(rid)
    lockstep = int(snap.get("tick", -1)) >= 0
    rows: list[Row] = []

    def stream(target: Any, label: str, stale: fuzz.StalePoses | None = None) -> fuzz.HostileStream:
        return fuzz.hostile_stream(target, f"{seed}:{label}", stale=stale, stale_share=stale_share)

    def add(label: str, kind: str, receivers: list[str], target: Any, key: Callable[[], str], stale: fuzz.StalePoses | None = None) -> None:
        s = stream(target, label, stale)
        rows.append(Row(label, kind, receivers, s, key, pose_row=target is m.Pose, stream=s, stale=stale))

    def odd(label: str, wildcards: bool = False) -> Iterator[str]:
        return fuzz.hostile_ids(random.Random(f"{seed}:{label}:ids"), wildcards=wildcards, distinct=distinct)

    def rng(label: str) -> random.Random:
        return random.Random(f"{seed}:{label}:keys")

    if "parent-pose" in kinds:
        for parent, kids in sorted(parents.items()):
            k = keys.pose_key(fleet, parent)
            add(k, "put", sorted(kids), m.Pose, _fixed(k), stale=fuzz.StalePoses())
    if "cmd" in kinds:
        for rid in robots:
            k = keys.cmd_key(fleet, rid)
            add(k, "put", [rid], m.Command, _fixed(k))
    if "estop" in kinds:
        k = keys.estop_key(fleet)
        add(k, "put", list(robots), m.EStop, _fixed(k))
    if "clock" in kinds:
        k = keys.clock_key(fleet)
        add(k, "put", list(robots) if lockstep else [], m.ClockTick, _fixed(k))
    prefix = f"{keys.ROOT}/{fleet}"
    if "alive" in kinds:
        ids = odd("alive", wildcards=True)
        rows.append(Row(f"{prefix}/alive/<odd>", "token", [], iter(()), lambda: f"{prefix}/alive/{next(ids)}"))
    if "status" in kinds:
        label = f"{prefix}/robot/*/status"
        add(label, "put", [], m.Status, _rotating(rng(label), robots, odd(label), lambda c: f"{prefix}/robot/{c}/status"))
    if "pose" in kinds:
        label = f"{prefix}/robot/*/pose"
        others = [r for r in robots if r not in parents]  # a parent's pose key has its own row
        add(label, "put", [], m.Pose, _rotating(rng(label), others, odd(label), lambda c: f"{prefix}/robot/{c}/pose"))
    if "done" in kinds:
        label = f"{prefix}/clock/done/*"
        add(label, "put", [], m.StepDone, _rotating(rng(label), robots, odd(label), lambda c: f"{prefix}/clock/done/{c}"))
    if "supervisor" in kinds:
        for verb in VERBS:
            k = keys.supervisor_key(fleet, verb)
            add(k, "query", [], m.Request, _fixed(k))
    return rows


# ------------------------------------------------------------------------------------ reading the fleet


def robot_statuses(session: zenoh.Session, fleet: str, timeout_s: float) -> dict[str, m.Status]:
    """Every robot's Status from its own status queryable (tcr/<fleet>/robot/*/status)."""
    dec: codec.Decoder[m.Status] = codec.Decoder(m.Status)
    out: dict[str, m.Status] = {}
    for r in session.get(keys.all_status(fleet), timeout=timeout_s):
        if r.ok is not None and (st := dec.try_decode(r.ok.payload.to_bytes())) is not None:
            out[st.robot_id] = st
    return out


class PoseWatch:
    """Reads the real poses of the parents from their pose queryables (for the stale family),
    every ``every_s``, on a thread of its own."""

    def __init__(self, session: zenoh.Session, fleet: str, rows: list[Row], every_s: float = 0.05) -> None:
        self.s, self.every_s = session, every_s
        self.targets = [(r.label, r.stale) for r in rows if r.stale is not None]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tcr-fuzz-poses", daemon=True)

    def start(self) -> None:
        if self.targets:
            self._thread.start()

    def poll_once(self) -> None:
        for key, stale in self.targets:
            assert stale is not None
            for r in self.s.get(key, timeout=1.0):
                if r.ok is not None:
                    stale.observe(r.ok.payload.to_bytes())

    def _run(self) -> None:
        while not self._stop.is_set():
            self.poll_once()
            self._stop.wait(self.every_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)


# ------------------------------------------------------------------------------------ sending


class Sender:
    """Sends the rows' payloads round-robin at ``rate`` per second (0: no limit)."""

    def __init__(self, session: zenoh.Session, rows: list[Row], rate: float, inflight: int, timeout_s: float) -> None:
        self.s, self.rows, self.rate, self.timeout_s = session, rows, rate, timeout_s
        self._slots = threading.BoundedSemaphore(max(1, inflight))
        self._pending = 0
        self._cv = threading.Condition()
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._reply_dec: codec.Decoder[m.Reply] = codec.Decoder(m.Reply)
        self._count = threading.Lock()  # reply callbacks run on Zenoh's threads
        self.stop = threading.Event()

    def _put(self, row: Row, payload: bytes) -> None:
        key = row.key()
        pub = self._pubs.get(key)
        if pub is None and row.label == key and len(self._pubs) < 64:  # fixed keys; rotating ones: session.put
            pub = self._pubs[key] = self.s.declare_publisher(key, congestion_control=BLOCK)
        if pub is not None:
            pub.put(payload)
        else:
            self.s.put(key, payload, congestion_control=BLOCK)

    def _token(self, row: Row) -> None:
        token = self.s.liveliness().declare_token(row.key())
        token.undeclare()

    def _query(self, row: Row, payload: bytes) -> None:
        self._slots.acquire()
        with self._cv:
            self._pending += 1
        got = [False]

        def on_reply(reply: zenoh.Reply) -> None:
            with self._count:
                count(reply)

        def count(reply: zenoh.Reply) -> None:
            got[0] = True
            if reply.ok is None:
                row.replies_missing += 1
                err = b"" if reply.err is None else reply.err.payload.to_bytes()
                row.last_reply = "error reply: " + err[:200].decode(errors="replace")
                return
            rep = self._reply_dec.try_decode(reply.ok.payload.to_bytes())
            if rep is None:
                row.replies_missing += 1
                row.last_reply = f"undecodable reply: {self._reply_dec.last_error}"
            elif rep.ok:
                row.replies_accepted += 1
                row.last_reply = f"ACCEPTED: {rep.message}"
            else:
                row.replies_refused += 1
                row.last_reply = rep.message

        def on_done() -> None:
            with self._count:
                if not got[0]:
                    row.replies_missing += 1
                    row.last_reply = row.last_reply or "no reply"
            self._slots.release()
            with self._cv:
                self._pending -= 1
                self._cv.notify_all()

        self.s.get(row.key(), zenoh.handlers.Callback(on_reply, on_done), payload=payload or None,
                   timeout=self.timeout_s, congestion_control=BLOCK)

    def send_one(self, row: Row) -> None:
        t0 = time.perf_counter()
        try:
            if row.kind == "token":
                self._token(row)
                row.families["hostile_key"] += 1
            else:
                h = next(row.payloads)
                if row.kind == "put":
                    self._put(row, h.payload)
                else:
                    self._query(row, h.payload)
                row.families[h.family] += 1
            row.sent += 1
        except zenoh.ZError as err:
            row.refused_locally += 1
            row.last_local_error = str(err).splitlines()[0][:200]
        row.busy_s += time.perf_counter() - t0

    def _lane(self, rows: list[Row], per_key: int, rate: float, done: list[int], slot: int) -> None:
        """Send ``per_key`` payloads on each of ``rows``, round-robin, at ``rate`` per second."""
        t0 = time.monotonic()
        n = 0
        for _ in range(per_key):
            if self.stop.is_set():
                return
            for row in rows:
                self.send_one(row)
                n += 1
                if rate > 0 and n % 8 == 0:
                    ahead = t0 + n / rate - time.monotonic()
                    if ahead > 0.002:
                        time.sleep(ahead)
            done[slot] = n

    def run(self, per_key: int, progress: Callable[[int, int], None]) -> float:
        """Puts, tokens and queries on a thread each (a query waits for a free slot: the
        supervisor answers a few thousand a second at most; a token costs a declaration and an
        undeclaration), each lane with its share of the rate; returns the seconds until the last
        payload was sent."""
        lanes = [[r for r in self.rows if r.kind == kind] for kind in ("put", "token", "query")]
        lanes = [rows for rows in lanes if rows]
        total = per_key * len(self.rows)
        done = [0] * len(lanes)
        t0 = time.monotonic()
        threads = [
            threading.Thread(target=self._lane, name=f"tcr-fuzz-lane{i}", daemon=True,
                             args=(rows, per_key, self.rate * len(rows) / len(self.rows), done, i))
            for i, rows in enumerate(lanes)
        ]
        for t in threads:
            t.start()
        try:
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(0.5)
                progress(sum(done), total)
        finally:
            self.stop.set()
            for t in threads:
                t.join()
        progress(sum(r.sent + r.refused_locally for r in self.rows), total)
        return time.monotonic() - t0

    def wait_replies(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        with self._cv:
            while self._pending > 0:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True


# ------------------------------------------------------------------------------------ judging


def expected_rejections(rows: list[Row]) -> Counter[str]:
    """Per robot: the hostile payloads sent to the keys it certainly listens to (its cmd, the
    e-stop, its parent's pose; the clock in lock-step)."""
    want: Counter[str] = Counter()
    for r in rows:
        for rid in r.receivers:
            want[rid] += r.hostile
    return want


def pose_extra(rows: list[Row]) -> int:
    """What an agent with the separation guard (a subscriber on tcr/<fleet>/robot/*/pose, on
    when its robot file sets safety.separation_*) rejects on top: every hostile pose, its
    parent's a second time."""
    return sum(r.hostile for r in rows if r.pose_row)


def wait_counted(
    session: zenoh.Session, fleet: str, before: dict[str, m.Status], want: Counter[str], settle_s: float, timeout_s: float,
) -> dict[str, m.Status]:
    """Robot statuses once every robot counted at least what it was sent and no count moved for
    ``settle_s`` (the receivers work through their queues after the last put), or at the
    deadline."""
    end = time.monotonic() + timeout_s
    last: dict[str, m.Status] = {}
    last_change = time.monotonic()
    seen: dict[str, int] = {}
    while True:
        last.update(robot_statuses(session, fleet, 2.0))
        counts = {rid: st.rejected_messages for rid, st in last.items()}
        if counts != seen:
            seen, last_change = counts, time.monotonic()
        enough = all(
            rid in last and last[rid].rejected_messages - before[rid].rejected_messages >= want.get(rid, 0)
            for rid in before
        )
        quiet = time.monotonic() - last_change >= settle_s
        if (quiet and enough) or time.monotonic() > end or (quiet and time.monotonic() - last_change >= 3 * settle_s):
            return last
        time.sleep(0.2)


def judge(
    rows: list[Row], before: dict[str, m.Status], at_end: dict[str, m.Status], after: dict[str, m.Status],
    supervisor_ok: bool, max_ratio: float,
) -> tuple[list[dict], dict, list[str]]:
    """Per robot and for the supervisor: what was counted against what was sent (``after``: once
    the counts settled), and the missed deadlines over the fuzz (``before`` .. ``at_end``)."""
    want = expected_rejections(rows)
    extra = pose_extra(rows)
    problems: list[str] = []
    robots = []
    tot_over = tot_per = 0
    for rid in sorted(before):
        b, a, e = before[rid], after.get(rid), at_end.get(rid)
        if a is None or e is None:
            problems.append(f"{rid}: no status after the fuzz (dead or hung)")
            robots.append({"robot": rid, "alive": False, "expected": want.get(rid, 0)})
            continue
        rej = a.rejected_messages - b.rejected_messages
        over, per = e.overruns - b.overruns, e.periods - b.periods
        tot_over += over
        tot_per += per
        ratio = over / per if per > 0 else None
        w = want.get(rid, 0)
        verdict = "exact" if rej == w else "exact, with the separation guard" if extra and rej == w + extra else "more" if rej > w else "short"
        robots.append({
            "robot": rid, "alive": True, "mode": a.mode, "role": a.role, "expected": w,
            "expected_with_guard": w + extra, "rejected": rej, "match": verdict, "overruns": over, "periods": per, "overrun_ratio": ratio,
            "rejected_before": b.rejected_messages, "rejected_after": a.rejected_messages,
            "latency_p99_us": a.latency_p99_us, "step_p99_us": a.step_p99_us, "faults": list(a.faults),
        })
        if rej < want.get(rid, 0):
            problems.append(f"{rid}: counted {rej} rejections, was sent {want.get(rid, 0)} hostile payloads")
        if per <= 0:
            problems.append(f"{rid}: ran no control period during the fuzz")
    ratio_all = tot_over / tot_per if tot_per else None
    if ratio_all is not None and ratio_all > max_ratio:
        problems.append(f"overruns: {tot_over} of {tot_per} periods ({100 * ratio_all:.3f} %) > {100 * max_ratio:g} %")
    queries = [r for r in rows if r.kind == "query"]
    sup = {
        "answers": supervisor_ok,
        "queries": sum(r.sent for r in queries),
        "refused": sum(r.replies_refused for r in queries),
        "accepted": sum(r.replies_accepted for r in queries),
        "missing": sum(r.replies_missing for r in queries),
        "overruns": tot_over, "periods": tot_per, "overrun_ratio": ratio_all,
    }
    if not supervisor_ok:
        problems.append("supervisor: no answer to a status request after the fuzz (dead or hung)")
    if sup["accepted"]:
        problems.append(f"supervisor: executed {sup['accepted']} hostile requests")
    if sup["missing"]:
        last = next((r.last_reply for r in queries if r.replies_missing), None)
        problems.append(f"supervisor: {sup['missing']} hostile queries got no reply (last: {last})")
    for r in rows:
        if r.refused_locally:
            problems.append(f"{r.label}: {r.refused_locally} sends refused by zenoh here ({r.last_local_error})")
    return robots, sup, problems


def render(rows: list[Row], robots: list[dict], sup: dict, elapsed_s: float) -> str:
    krows = []
    for r in rows:
        fam = ", ".join(f"{k} {v}" for k, v in sorted(r.families.items()))
        extra = f"refused {r.replies_refused}, accepted {r.replies_accepted}, no reply {r.replies_missing}" if r.kind == "query" else ""
        krows.append([r.label, r.kind, ",".join(r.receivers) or "-", r.sent, r.hostile, r.sent - r.hostile, extra or "-", fam])
    out = [table(["key", "how", "counted by", "sent", "hostile", "stale", "replies", "families"], krows)]
    rrows = []
    for x in robots:
        if not x["alive"]:
            rrows.append([x["robot"], "DEAD", x["expected"], "-", "-", "-", "-", "-"])
            continue
        ratio = "-" if x["overrun_ratio"] is None else f"{100 * x['overrun_ratio']:.3f} %"
        rrows.append([x["robot"], f"{x['mode']}/{x['role']}", x["expected"], x["rejected"], x["match"], x["overruns"], x["periods"], ratio])
    out.append("")
    out.append(table(["robot", "mode/role", "sent to it", "rejected", "", "overruns", "periods", "overrun ratio"], rrows))
    total = sum(r.sent for r in rows)
    ratio = "-" if sup["overrun_ratio"] is None else f"{100 * sup['overrun_ratio']:.3f} %"
    out.append("")
    out.append(f"{total} payloads in {elapsed_s:.1f} s ({total / elapsed_s:.0f}/s); supervisor "
               f"{'answers' if sup['answers'] else 'DOES NOT ANSWER'}, {sup['refused']} of {sup['queries']} hostile queries "
               f"refused; overruns {sup['overruns']} / {sup['periods']} periods ({ratio})")
    return "\n".join(out)


# ------------------------------------------------------------------------------------ main


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        keys.validate_id("fleet name", args.fleet)
        if args.per_key < 1:
            raise TcrError("--per-key must be >= 1")
        if args.rate < 0 or args.inflight < 1 or args.settle_s < 0 or args.timeout <= 0:
            raise TcrError("--rate, --settle-s must be >= 0; --inflight >= 1; --timeout > 0")
        if not 0.0 <= args.stale_share <= 1.0:
            raise TcrError("--stale-share must be within 0..1")
        if args.nice < 0 or args.distinct_keys < 0:
            raise TcrError("--nice and --distinct-keys must be >= 0")
        if args.nice:
            os.nice(args.nice)  # before Zenoh's threads start: they inherit it
        session = open_session(args)
    except (TcrError, ProtocolError, ValueError) as err:
        return error(PROG, str(err))
    if args.nice:
        renice_threads()  # the session's threads exist now
    try:
        return _run(args, session)
    except TcrError as err:
        return error(PROG, str(err))
    finally:
        session.close()


def _run(args: argparse.Namespace, session: zenoh.Session) -> int:
    snap = ask(session, args.fleet, "status", m.StatusRequest(), args.timeout).data
    rows = build_rows(args.fleet, snap, args.keys, str(args.seed), args.stale_share, args.distinct_keys)
    before = robot_statuses(session, args.fleet, args.timeout)
    missing = sorted(set(snap.get("alive", [])) - set(before))
    if missing:
        raise TcrError(f"no status from {', '.join(missing)} (their status queryables do not answer)")
    watch = PoseWatch(session, args.fleet, rows)
    watch.poll_once()
    watch.start()
    sender = Sender(session, rows, args.rate, args.inflight, args.timeout)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    say(f"{PROG}: {len(rows)} keys x {args.per_key} payloads, seed {args.seed}, "
        f"{'no rate limit' if args.rate == 0 else f'{args.rate:g}/s'}")
    try:
        elapsed = sender.run(args.per_key, Progress(PROG, quiet=args.quiet))
    finally:
        watch.stop()
    at_end = robot_statuses(session, args.fleet, args.timeout)  # the loops' health over the fuzz itself
    replies_done = sender.wait_replies(args.timeout)
    after = wait_counted(session, args.fleet, before, expected_rejections(rows), args.settle_s, max(args.timeout, 60.0))
    try:
        ask(session, args.fleet, "status", m.StatusRequest(), args.timeout)
        supervisor_ok = True
    except TcrError:
        supervisor_ok = False
    robots, sup, problems = judge(rows, before, at_end, after, supervisor_ok, args.max_overrun_ratio)
    if not replies_done:
        problems.append(f"queries still waiting for replies after {args.timeout:g} s")
    if args.json:
        write_json(args.json, {
            "fleet": args.fleet, "seed": str(args.seed), "per_key": args.per_key, "rate": args.rate,
            "elapsed_s": elapsed, "sent": sum(r.sent for r in rows),
            "keys": [{
                "key": r.label, "how": r.kind, "counted_by": r.receivers, "sent": r.sent, "hostile": r.hostile,
                "stale": r.sent - r.hostile, "families": dict(r.families),
                "stale_kinds": dict(r.stale.kinds) if r.stale is not None else None,
                "guard_dropped": dict(r.stream.dropped) if r.stream is not None else None,
                "refused_locally": r.refused_locally, "busy_s": r.busy_s,
                **({"replies_refused": r.replies_refused, "replies_accepted": r.replies_accepted,
                    "replies_missing": r.replies_missing, "last_reply": r.last_reply} if r.kind == "query" else {}),
            } for r in rows],
            "robots": robots, "supervisor": sup, "problems": problems, "ok": not problems,
        })
    if args.json != "-":
        print(render(rows, robots, sup, elapsed))
        for p in problems:
            print(f"{PROG}: problem: {p}")
    return 0 if not problems else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
