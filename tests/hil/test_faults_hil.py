"""The HIL suite: the real target and host processes over the userspace vcan, with faults
injected on the host side. Each test states the outcome it demands of the controller.

All runs use the virtual clock (deterministic for the seed), the default scenario
(trajectory C, 4 kg in each hand, +6 % inertia) and 3 s of simulated time unless
said otherwise.
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from dualarm_hil.protocol.bus import open_bus
from dualarm_hil.tools.hil import HilRun, HilRunner, make_runner

pytestmark = pytest.mark.hil

DURATION_S = 3.0
#: "Stable": no safe state and the mean over joints of max |E| within this multiple of
#: the fault-free run's.
STABLE_MULTIPLE = 6.0
#: After a recovery, the mean over joints of the RMS error over the last 0.5 s must be
#: within this multiple of the fault-free run's over the same stretch.
RECOVERED_MULTIPLE = 2.0


def _mean_max_error(run: HilRun) -> float:
    return float(np.mean(run.abs_error_rad().max(axis=0)))


def _final_rms(run: HilRun) -> float:
    return float(np.mean(run.rms_error_rad(DURATION_S - 0.5)))


@pytest.fixture(scope="module")
def runner(tmp_path_factory: pytest.TempPathFactory) -> HilRunner:
    return make_runner(tmp_path_factory.mktemp("hil"))


@pytest.fixture(scope="module")
def baseline(runner: HilRunner) -> HilRun:
    run = runner(duration=DURATION_S)
    assert run.exit_code == 0, run.summary["exit_reason"]
    return run


def _assert_stable(run: HilRun, baseline: HilRun) -> None:
    assert run.exit_code == 0, run.summary["exit_reason"]
    assert run.summary["safe_state"] is None
    errors = run.abs_error_rad()
    assert np.isfinite(errors).all()
    ratio = _mean_max_error(run) / _mean_max_error(baseline)
    assert ratio <= STABLE_MULTIPLE, f"max error {ratio:.1f}x the fault-free run's"


def test_latency_of_one_full_period_both_ways(runner: HilRunner, baseline: HilRun) -> None:
    run = runner(duration=DURATION_S, faults=["latency=1ms,dir=both"])
    _assert_stable(run, baseline)
    assert run.summary["late_commands"] >= 0.99 * run.summary["ticks"]
    assert run.summary["fault_counts"]["latency_delayed"] > 0


def test_normal_jitter_of_30_percent_of_the_period(runner: HilRunner, baseline: HilRun) -> None:
    run = runner(duration=DURATION_S, faults=["jitter=normal:0:0.3ms"])
    _assert_stable(run, baseline)
    assert run.summary["late_commands"] > 0


@pytest.mark.parametrize(
    "spec", ["drop=0.05", "drop=ge:0.01:0.3:0.0:0.5"], ids=["independent-5pct", "gilbert-elliott"]
)
def test_drops_are_survived_and_counted(runner: HilRunner, baseline: HilRun, spec: str) -> None:
    # A lossy bus is run with a watchdog of 10 periods: 3 would trip on a 10 % chance of
    # losing SYNC or COMMAND three periods in a row.
    run = runner(duration=DURATION_S, faults=[spec], watchdog_periods=10)
    _assert_stable(run, baseline)
    assert run.summary["fault_counts"]["drop_dropped"] > 0
    assert run.summary["missing_commands"] > 0
    assert run.summary["frames_rejected"]["target"]["missing"] > 0


def test_every_corrupted_frame_is_rejected_by_the_target(runner: HilRunner) -> None:
    # The window closes before the end, so the last STATUS accounts for every corruption.
    run = runner(duration=DURATION_S, faults=["corrupt=0.02,dir=down@0..2.5"],
                 watchdog_periods=10)
    injected = run.summary["fault_counts"]["corrupt_down"]
    assert injected > 50
    assert run.summary["frames_rejected"]["target"]["crc"] == injected


def test_corrupted_commands_are_rejected_by_the_host(runner: HilRunner) -> None:
    run = runner(duration=DURATION_S, faults=["corrupt=0.02,dir=up"], watchdog_periods=10)
    injected = run.summary["fault_counts"]["corrupt_up"]
    assert injected > 0
    assert run.summary["frames_rejected"]["host"]["crc"] == injected


@pytest.mark.parametrize(
    ("spec", "cause"),
    [("bus-off@1.0..1.02", "missing commands"), ("stall@1.0..1.05", "target stalled"),
     ("crash@1.0,restart=0.1s", "target process died")],
    ids=["bus-off-20ms", "stall-50ms", "crash-restart"],
)
def test_safe_state_then_recovery(runner: HilRunner, baseline: HilRun, spec: str,
                                  cause: str) -> None:
    watchdog = 3
    without = runner(duration=DURATION_S, faults=[spec])
    assert without.exit_code in (1, 3)
    entry = without.summary["safe_state"]
    assert entry is not None and entry["cause"] == cause
    assert 1000 <= entry["tick"] <= 1000 + watchdog  # within the watchdog's periods
    assert without.summary["ticks"] == entry["tick"] + 1  # no recovery: the run stops there

    run = runner(duration=DURATION_S, faults=[spec], recover=True)
    assert run.exit_code == 1  # completed, but the safe state was entered
    events = [e["event"] for e in run.summary["safe_state_events"]]
    assert events == ["enter", "recovered"]
    assert run.summary["ticks"] == round((run.summary["settle_s"] + DURATION_S) * 1000)
    assert not run.summary["in_safe_state_at_end"]
    ratio = _final_rms(run) / _final_rms(baseline)
    assert ratio <= RECOVERED_MULTIPLE, f"final error {ratio:.2f}x the fault-free run's"


def test_recovery_re_enters_smoothly(runner: HilRunner) -> None:
    run = runner(duration=DURATION_S, faults=["bus-off@1.0..1.02"], recover=True)
    recovered = next(e for e in run.summary["safe_state_events"] if e["event"] == "recovered")
    t = run.telemetry.column("t_s")
    q_r = run.telemetry.joints("q_r")
    q = run.telemetry.joints("q")
    start = int(np.searchsorted(t, recovered["t_s"])) + 1
    # The re-entry reference starts where the braked arm is, not at the trajectory.
    assert np.abs(q_r[start] - q[start]).max() < 0.01
    # ... and has no step: its tick-to-tick change stays like the trajectory's own
    # (below 1.5 rad/s x 1 ms), where a jump to the trajectory would be ~0.04 rad.
    steps = np.abs(np.diff(q_r[start:start + 600], axis=0)).max()
    assert steps < 0.002


def _rms_after(run: HilRun, start_s: float, end_s: float) -> float:
    return float(np.mean(run.rms_error_rad(start_s, end_s)))


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["adaptive", "pid"])
def test_payload_grasp_is_felt_and_the_arm_stays_bounded(runner: HilRunner,
                                                        controller: str) -> None:
    # Both hands grasp 4 kg at 1.5 s (no settle hold: fault times are trajectory times).
    # Measured (tuned sets, seed 0): RMS over 2.0-3.5 s adaptive 7.6 mrad against 0.40
    # without the grasp, PID 0.16 against 0.017; no winner is asserted here.
    window = (2.0, 3.5)
    grasp = runner(duration=3.5, payload=0, controller=controller, faults=["payload=4@1.5"],
                   settle=0)
    free = runner(duration=3.5, payload=0, controller=controller, settle=0)
    assert grasp.exit_code == 0 and free.exit_code == 0
    assert grasp.summary["safe_state"] is None
    assert _rms_after(grasp, *window) > 2.0 * _rms_after(free, *window)  # the mass is felt
    assert float(grasp.abs_error_rad(1.5, 3.5).max()) < 0.1  # and the arm stays on track


def test_babbling_node_raises_latency_and_late_commands(runner: HilRunner,
                                                        baseline: HilRun) -> None:
    run = runner(duration=DURATION_S, faults=["babble=3000,len=64@1.0..2.0"])
    assert run.summary["babble_load_max"] > 0.4
    latency = run.telemetry.column("latency_s")
    t = run.telemetry.column("t_s")
    during = latency[(t >= 1.0) & (t < 2.0)]
    before = latency[t < 1.0]
    assert np.median(during) > np.median(before) + 100e-6
    assert run.summary["late_commands"] > baseline.summary["late_commands"]


@pytest.fixture
def fuzz_channel() -> Iterator[tuple[str, dict[str, int]]]:
    """A channel with a fuzzing node on it: random IDs, lengths, payloads, error frames."""
    channel = f"fuzz{uuid.uuid4().hex[:10]}"
    stop = threading.Event()
    sent = {"frames": 0}

    def fuzz() -> None:
        rng = random.Random(7)
        bus = open_bus(f"uvcan:{channel}")
        try:
            while not stop.is_set():
                length = rng.choice([0, 1, 5, 8, 12, 24, 48, 64])
                msg = can.Message(arbitration_id=rng.choice([0x010, 0x020, 0x021, 0x030, 0x040,
                                                             0x060, rng.randrange(0x800)]),
                                  data=bytes(rng.randrange(256) for _ in range(length)),
                                  is_fd=length > 8, is_extended_id=False,
                                  is_error_frame=rng.random() < 0.05)
                bus.send(msg)
                sent["frames"] += 1
                time.sleep(0.0005)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=fuzz, daemon=True)
    thread.start()
    yield channel, sent
    stop.set()
    thread.join(5)


def test_fuzzed_bus_crashes_nothing(runner: HilRunner, fuzz_channel: tuple[str, dict[str, int]]
                                    ) -> None:
    channel, sent = fuzz_channel
    # A random payload passes the CRC-8 once in 256: on one of the host's IDs it is a second
    # sender, a conflict (the safe state by default, see test_attacks); counted here.
    run = runner(duration=2.0, bus=f"uvcan:{channel}", watchdog_periods=20,
                 on_conflict="count")
    assert sent["frames"] > 500
    assert run.summary["complete"], run.summary["exit_reason"]
    assert run.summary["target_exit_code"] == 0  # stopped by the host, not crashed
    target_rejects = run.summary["frames_rejected"]["target"]
    assert sum(target_rejects.values()) > 100
    host_seen = sum(run.summary["frames_rejected"]["host"].values())
    assert host_seen + run.summary["foreign_frames"] > 100


def test_malformed_fault_spec_shows_the_grammar(tmp_path: Path) -> None:
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "run", "--fault", "latency=fast",
                           "--out", str(tmp_path / "x")], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "latency=fast" in lines[0] and "KIND[=VALUE]" in lines[0]


@pytest.mark.parametrize(
    "spec",
    ["latency=0.5ms,dir=down", "corrupt=0.02,dir=down@0..1.5", "drop=0.05",
     "babble=2000@0.2..1.9", "stall@0.5..0.55"],
    ids=["latency", "corrupt", "drop", "babble", "stall"],
)
def test_faults_act_on_the_wall_clock(runner: HilRunner, spec: str) -> None:
    # Wall clock: delays are real, frames really lost or altered, a real babbling process,
    # a real SIGSTOP. The watchdog is opened wide so the run completes on a shared machine.
    run = runner(duration=2.0, clock="wall", faults=[spec], watchdog_periods=10000, settle=0)
    summary = run.summary
    # Completing is the point; a loaded machine's tracking may miss the pass criteria (exit 1)
    assert summary["complete"], summary["exit_reason"]
    assert run.exit_code == 0 or summary["exit_reason"].startswith("pass criterion failed")
    assert summary["ticks"] == round((summary["settle_s"] + 2.0) * 1000)
    target, host = summary["frames_rejected"]["target"], summary["frames_rejected"]["host"]
    kind = spec.split("=")[0].split("@")[0]
    assert [e["event"] for e in summary["fault_events"]][:1] == ["start"]
    t = run.telemetry.column("t_s")
    if kind == "latency":
        assert summary["fault_counts"]["latency_delayed"] == 4 * 2000
        latency = run.telemetry.column("latency_s")
        assert np.nanmedian(latency) > 0.5e-3  # the host frames really went out 0.5 ms late
    elif kind == "corrupt":
        assert summary["fault_counts"]["corrupt_down"] > 20
        assert target["crc"] == summary["fault_counts"]["corrupt_down"]
    elif kind == "drop":
        assert summary["fault_counts"]["drop_dropped"] > 100
        assert target["missing"] > 0 and summary["missing_commands"] > 0
    elif kind == "babble":
        # its process is started and waiting before the loop (host.target_proc.Babbler),
        # so it floods from 0.2 s: 2000 frames/s for 1.7 s, of which a loaded machine may
        # lose many in the queues; before that, its start-up took up to ~1.5 s of the window
        assert target["unknown"] > 50 and host["unknown"] > 50
    else:  # a frozen target answers nothing in time while it is stopped (what it answers
        # after SIGCONT, from the frames the bus kept, comes late: host.outcomes)
        missing = run.telemetry.column("missing")
        not_in_time = missing + run.telemetry.column("late")
        assert not_in_time[(t >= 0.51) & (t < 0.55)].mean() > 0.9
        assert missing[t < 0.4].mean() < 0.8
