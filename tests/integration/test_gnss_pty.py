"""The GNSS driver against the emulator over a real pty (threads in this process; one subprocess
for `main`). Every wait has a deadline; every thread, pty and process is stopped in teardown."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from agents.devices.gnss import GnssDriver
from agents.devices.gnss_emu import GnssEmulator
from agents.devices.simrobot import SimRobot
from fleet.errors import ConfigError
from fleet.gnss_gate import GnssConfig
from tests.integration.conftest import until as _until

pytestmark = pytest.mark.integration

ORIGIN = dict(origin_lat_deg=48.1173, origin_lon_deg=11.516667, origin_h_m=592.3)
POSE = (12.5, -7.25, 0.6)
NOISE_M = 0.02


def until(what: str, cond: Callable[[], Any], timeout_s: float, every_s: float = 0.005) -> Any:
    return _until(what, cond, timeout_s, every_s)  # polled finely: these tests time the gate


class Pair:
    def __init__(self, tmp: Path) -> None:
        self.cfg = GnssConfig(**ORIGIN, heading="dual_antenna")  # type: ignore[arg-type]
        self.robot = SimRobot(POSE)
        self.link = tmp / "gnss0"
        self.emu = GnssEmulator(self.robot, self.cfg.frame(), noise_m=NOISE_M, link=self.link, seed=3)
        self.drv = GnssDriver(str(self.link), self.cfg)

    def start(self) -> Pair:
        self.emu.start()
        self.drv.open()
        return self

    def stop(self) -> None:
        self.drv.close()
        self.emu.stop()

    def reason(self) -> str:
        return self.drv.gate().reason

    def ok(self) -> bool:
        return self.drv.gate().ok


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[Pair]:
    p = Pair(tmp_path)
    try:
        yield p.start()
    finally:
        p.stop()
    assert not p.link.exists()  # the emulator removed its link


def test_fixes_at_10_hz_with_an_ok_rtk_fixed_gate(pair: Pair) -> None:
    until("a first fix", pair.drv.latest, 3.0)
    until("an ok gate", pair.ok, 3.0)
    s0 = pair.drv.latest()
    t0 = time.monotonic()
    time.sleep(2.0)  # a measurement window, not a synchronisation
    s1 = pair.drv.latest()
    rate = (s1.seq - s0.seq) / (time.monotonic() - t0)
    assert 8.0 <= rate <= 12.0, rate
    state = pair.drv.gate()
    assert state.ok and state.quality == "rtk_fixed" and state.reason == ""
    c = pair.drv.counters
    assert c.rejected == {} and c.bytes_dropped == 0
    assert c.ok_by_type["GGA"] == c.ok_by_type["HDT"] >= s1.seq - 1


def test_positions_match_the_truth_within_noise(pair: Pair) -> None:
    seen: dict[int, Any] = {}

    def collect() -> bool:
        s = pair.drv.latest()
        if s is not None:
            seen[s.seq] = s
        return len(seen) >= 25

    until("25 fixes", collect, 6.0, every_s=0.01)
    samples = list(seen.values())
    x, y, th = POSE
    for s in samples:  # each within 5 sigma per axis (the emulator's noise is Gaussian)
        assert abs(s.east_m - x) < 5 * NOISE_M and abs(s.north_m - y) < 5 * NOISE_M
        assert abs(s.up_m) < 0.01  # ellipsoidal height = the emulator's, via MSL + separation
        assert s.heading_rad is not None and abs(s.heading_rad - th) < 5 * pair.emu.heading_noise_rad
        assert s.std_m == pytest.approx(math.hypot(NOISE_M, NOISE_M), rel=0.01)
    n = len(samples)
    mean_e = sum(s.east_m for s in samples) / n
    mean_n = sum(s.north_m for s in samples) / n
    assert abs(mean_e - x) < 4 * NOISE_M / math.sqrt(n) and abs(mean_n - y) < 4 * NOISE_M / math.sqrt(n)
    spread = math.sqrt(sum((s.east_m - mean_e) ** 2 for s in samples) / (n - 1))
    assert 0.5 * NOISE_M < spread < 1.6 * NOISE_M  # the noise is there, and only the noise


def test_scripted_faults_flip_the_gate_and_back(pair: Pair) -> None:
    emu, drv = pair.emu, pair.drv
    until("an ok gate", pair.ok, 3.0)

    emu.set_quality(5)
    until("a float fix failing the gate", lambda: pair.reason() == "quality rtk_float < rtk_fixed", 2.0)
    emu.set_quality(4)
    until("ok again after float", pair.ok, 2.0)

    emu.set_correction_age(7.2)
    until("stale corrections failing the gate", lambda: pair.reason() == "corrections 7.2 s old > 5 s", 2.0)
    emu.set_correction_age(1.0)
    until("ok again after stale corrections", pair.ok, 2.0)

    for fault, reason in ((emu.flip_byte, "checksum"), (emu.drop_star, "no_checksum"), (emu.empty_quality, "empty_quality")):
        before = drv.counters.rejected.get(reason, 0)
        fault(8)  # 0.8 s of bad GGAs: the fix ages out of the gate
        until(f"{reason}: the gate failing on fix age", lambda: pair.reason().startswith("fix ") and pair.reason().endswith("s old > 0.3 s"), 2.0)
        until(f"{reason}: ok again", pair.ok, 2.0)
        assert drv.counters.rejected.get(reason, 0) - before == 8

    before = drv.counters.rejected
    emu.truncate(8)
    until("truncated lines failing the gate", lambda: pair.reason().startswith("fix "), 2.0)
    until("ok again after truncation", pair.ok, 2.0)
    after = drv.counters.rejected
    cut = sum(after.values()) - sum(before.values())
    assert cut >= 8  # a cut line is rejected as no_checksum, or lost in the next "$"

    emu.set_talker("QZ")
    seq = drv.latest().seq
    until("fixes from talker QZ", lambda: drv.latest().seq >= seq + 5, 2.0)
    assert pair.ok()
    emu.set_talker("GN")

    dropped = drv.counters.bytes_dropped
    oks = []
    for _ in range(10):  # a garbage burst before each of the next epochs: the gate never blinks
        emu.garbage(200)
        time.sleep(0.1)
        oks.append(pair.ok())
    assert all(oks), oks
    assert drv.counters.bytes_dropped > dropped


def test_silence_fails_the_gate_on_fix_age(pair: Pair) -> None:
    until("an ok gate", pair.ok, 3.0)
    pair.emu.silence(1.0)
    until("the gate failing on fix age", lambda: not pair.ok(), 2.0, every_s=0.002)
    failed_at = time.monotonic()
    last = pair.drv.latest().arrival_s  # the driver's clock is time.monotonic
    assert pair.reason().startswith("fix ")
    lag = failed_at - last
    # max_fix_age_s, plus at most one read timeout (0.05 s) and this loop's polling
    assert pair.cfg.max_fix_age_s <= lag <= pair.cfg.max_fix_age_s + pair.drv.read_timeout_s + 0.01, lag
    until("ok again after silence", pair.ok, 2.0)


def test_vanish_and_come_back(pair: Pair) -> None:
    until("an ok gate", pair.ok, 3.0)
    t0 = time.monotonic()
    pair.emu.vanish()
    until("port_lost and a failed gate", lambda: "port_lost" in pair.drv.faults and not pair.ok(), 0.3, every_s=0.002)
    assert time.monotonic() - t0 < 0.3
    assert pair.reason() == "port_lost"
    assert not pair.link.exists()
    time.sleep(0.5)  # unplugged for a while: the driver keeps retrying
    assert "port_lost" in pair.drv.faults
    seq = pair.drv.latest().seq
    pair.emu.come_back()
    assert os.path.realpath(pair.link) == pair.emu.slave_name  # repointed (the number may be reused)
    until("fixes again", lambda: pair.drv.latest().seq > seq, 2.0)
    until("an ok gate again", pair.ok, 2.0)
    assert pair.drv.faults == ()
    c = pair.drv.counters
    assert c.port_losses == 1 and c.reopens == 1


def test_open_fails_with_one_line(tmp_path: Path) -> None:
    from agents.devices.transport import DriverError

    drv = GnssDriver(str(tmp_path / "nothing"), GnssConfig(**ORIGIN, heading="motion"))  # type: ignore[arg-type]
    with pytest.raises(DriverError) as err:
        drv.open()
    assert str(err.value).startswith(f"{tmp_path / 'nothing'}: cannot open: ") and "\n" not in str(err.value)
    drv.close()


def test_main_prints_the_device_and_stops_on_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "gnss-main"
    code = "import sys; from agents.devices.gnss_emu import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "--pose", "1,2,0.3", "--link", str(link), "--seconds", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    drv = None
    with proc:
        try:
            line = proc.stdout.readline()  # printed once ready (bounded by --seconds)
            assert line == f"gnss: {link}\n"
            drv = GnssDriver(str(link), GnssConfig(**ORIGIN, heading="dual_antenna")).open()  # type: ignore[arg-type]
            until("an ok gate from the standalone emulator", lambda: drv.gate().ok, 5.0)
            s = drv.latest()
            assert abs(s.east_m - 1.0) < 0.1 and abs(s.north_m - 2.0) < 0.1 and abs(s.heading_rad - 0.3) < 0.05
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=5.0) == 0
            assert not link.exists()
            assert "epochs" in proc.stderr.read()
        finally:
            if drv is not None:
                drv.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_a_script_runs_on_the_emulator_thread(tmp_path: Path) -> None:
    cfg = GnssConfig(**ORIGIN, heading="motion")  # type: ignore[arg-type]
    script = [(0.0, "set_correction_age", 7.2), (1.0, "set_correction_age", 1.0), (1.5, "set_talker", "GB")]
    emu = GnssEmulator(SimRobot(POSE), cfg.frame(), link=tmp_path / "g", script=script, seed=1)
    drv = GnssDriver(str(tmp_path / "g"), cfg)
    try:
        emu.start()
        drv.open()
        until("stale corrections from the script", lambda: drv.gate().reason == "corrections 7.2 s old > 5 s", 2.0)
        until("ok once the script restores them", lambda: drv.gate().ok, 3.0)
    finally:
        drv.close()
        emu.stop()
    with pytest.raises(ConfigError, match=r"^script: expected \(t_s, one of "):
        GnssEmulator(SimRobot(POSE), cfg.frame(), script=[(0.0, "explode")])
