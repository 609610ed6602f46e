"""Attacks on the bench from a process of the same user on the run's uvcan channel
(``tests/hil/attacker.py``, and ``python -m can.player`` replaying an old run's bus.log).

Without ``--auth`` every attack is detected (conflict / refused counters > 0) and ends in
the safe state with a failing exit code; with ``--auth`` no forged value reaches the plant,
each forged frame is counted as ``auth`` and the run completes as if unattacked.
Runs are 0.5 s of simulated time on the virtual clock.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import pytest

from tests.hil.attacker import ATTACKS, FORGED_A

pytestmark = pytest.mark.hil

DURATION_S = 0.5
ATTACKER = Path(__file__).with_name("attacker.py")
#: Largest position error of an unattacked run of the default scenario is 0.03 rad.
UNATTACKED_MAX_ERROR_RAD = 0.1


def _run(out: Path, channel: str, *extra: str) -> tuple[int, dict[str, Any]]:
    result = subprocess.run(
        [sys.executable, "-m", "dualarm_hil", "run", "--duration", str(DURATION_S),
         "--bus", f"uvcan:{channel}", "--out", str(out), "--no-plot", "--json", *extra],
        capture_output=True, text=True, timeout=120,
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_code"] == result.returncode, result.stderr[-2000:]
    return result.returncode, summary


def _forged_tick_list(out: Path) -> list[int]:
    """Ticks whose applied command is the attacker's 0.777 A on every joint."""
    with (out / "telemetry.csv").open() as file:
        return [int(row["tick"]) for row in csv.DictReader(file)
                if all(abs(float(row[f"cmd_{j}"]) - FORGED_A) < 1e-6 for j in range(1, 9))]


def _forged_ticks(out: Path) -> int:
    return len(_forged_tick_list(out))


def _genuine_command_heard_tick(out: Path, summary: dict[str, Any], from_tick: int) -> int:
    """The period in which the host first received a COMMAND of the real target answering
    a SYNC of ``from_tick`` or later (from bus.log: lock-step stamps are the run's start +
    simulated time); the run's length if it never did."""
    import can

    from dualarm_hil.protocol import codec

    start_s, period_s = summary["start_unix_s"], summary["period_s"]
    for msg in can.LogReader(str(out / "bus.log")):
        if msg.arbitration_id != codec.COMMAND_ID:
            continue
        frame = codec.decode_message(msg)
        if frame.tick >= from_tick and any(abs(v - FORGED_A) > 1e-6 for v in frame.commands):
            return int((msg.timestamp - start_s) / period_s + 1e-6)
    return int(summary["ticks"])


@contextmanager
def _attacker(command: list[str], wait_ready: bool = True) -> Iterator[subprocess.Popen[str]]:
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True)
    try:
        if wait_ready:
            assert process.stdout is not None and process.stdout.readline().strip() == "ready"
        yield process
    finally:
        with suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)  # the attacker and its children
        process.communicate(timeout=30)


def _target_rejects(summary: dict[str, Any]) -> dict[str, int]:
    return summary["frames_rejected"]["target"]


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_without_auth_every_attack_is_detected_and_fails_safe(attack: str,
                                                               tmp_path: Path) -> None:
    channel = f"atk-{uuid.uuid4().hex[:8]}"
    with _attacker([sys.executable, str(ATTACKER), attack, channel]):
        code, summary = _run(tmp_path / "run", channel)
    integrity = summary["integrity"]
    assert code == 1, summary["exit_reason"]
    assert summary["complete"] is False
    assert summary["safe_state"]["cause"] == "conflicting frames on the bus"
    assert integrity["conflicts"] > 0
    assert integrity["conflict_events"][0]["tick"] == summary["safe_state"]["tick"]
    # A forged COMMAND acts in the ticks before the host hears the real target's answer to
    # the same SYNCs (lock-step takes the first complete reply; the target's first replies
    # come a few periods late, more when it starts cold on a busy machine), and in the one
    # in flight when the conflict is seen: the real target's answer ends it.
    forged = _forged_tick_list(tmp_path / "run")
    if forged:
        heard = _genuine_command_heard_tick(tmp_path / "run", summary, min(forged))
        assert max(forged) <= heard + 1, (forged, heard)
        assert summary["safe_state"]["tick"] <= heard + 1, (summary["safe_state"], heard)


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_with_auth_no_forged_value_reaches_the_plant(attack: str, tmp_path: Path) -> None:
    channel = f"atk-{uuid.uuid4().hex[:8]}"
    with _attacker([sys.executable, str(ATTACKER), attack, channel]) as attacker:
        code, summary = _run(tmp_path / "run", channel, "--auth")
        time.sleep(0.1)
    assert attacker.stdout is not None
    assert code == 0, summary["exit_reason"]
    assert summary["complete"] is True and summary["safe_state"] is None
    assert _forged_ticks(tmp_path / "run") == 0
    assert summary["integrity"]["conflicts"] == 0
    auth_rejects = summary["frames_rejected"]["host"]["auth"] + _target_rejects(summary)["auth"]
    assert auth_rejects > 0
    assert max(summary["max_position_error_rad"]) < UNATTACKED_MAX_ERROR_RAD


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("recorded") / "run"
    code, _ = _run(out, f"rec-{uuid.uuid4().hex[:8]}")
    assert code == 0
    return out / "bus.log"


@pytest.mark.parametrize("auth", [False, True], ids=["no-auth", "auth"])
def test_a_can_player_replay_of_an_old_run(auth: bool, recorded_run: Path,
                                           tmp_path: Path) -> None:
    channel = f"rep-{uuid.uuid4().hex[:8]}"
    # Looped so it overlaps the run however slow the machine; at most one frame per 5 ms
    # (--gap): each extra frame costs the target's modelled cycles, and 2-3 extra frames in
    # one period already make its COMMAND late (a flood is a denial of service, not tested).
    replay = (f"while true; do {sys.executable} -m can.player -i uvcan -c {channel} --fd "
              f"--gap 0.005 {recorded_run} >/dev/null 2>&1; done")
    with _attacker(["bash", "-c", replay], wait_ready=False):
        code, summary = _run(tmp_path / "run", channel, *(["--auth"] if auth else []))
    if auth:
        assert code == 0, summary["exit_reason"]
        assert summary["integrity"]["auth_rejects"] + _target_rejects(summary)["auth"] > 0
        assert max(summary["max_position_error_rad"]) < UNATTACKED_MAX_ERROR_RAD
    else:
        assert code == 1, summary["exit_reason"]
        assert summary["safe_state"]["cause"] == "conflicting frames on the bus"
        assert summary["integrity"]["conflicts"] > 0


def test_on_conflict_count_runs_on_and_the_pass_criteria_catch_the_forged_reference(
        tmp_path: Path) -> None:
    channel = f"atk-{uuid.uuid4().hex[:8]}"
    with _attacker([sys.executable, str(ATTACKER), "reference", channel]):
        code, summary = _run(tmp_path / "run", channel, "--on-conflict", "count")
    assert summary["safe_state"] is None and summary["integrity"]["conflicts"] > 0
    assert code == 1  # the arm tracked the forged 1 rad: no pass
    assert summary["exit_reason"].startswith("pass criterion failed")
