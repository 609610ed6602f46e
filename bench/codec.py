"""Codec benchmark: encode + decode time per frame, fast codec against cantools.

Both sides do the same work per frame: encode the signals, put the E2E CRC in byte 0
(the same anycrc CRC-8), then check the CRC and decode. cantools runs strict (range
checks on encode), like the fast codec. Timings are medians of several runs of many
iterations each, ours and cantools' runs interleaved in the same process so that the
machine's noise hits both; the ratio is what to read.

    .venv/bin/python -m bench.codec      # prints the table, writes bench/results-codec.json
"""

from __future__ import annotations

import gc
import json
import platform
import statistics
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

from dualarm_hil.protocol import codec, e2e
from dualarm_hil.protocol.codec import ArmCommand, Controller, DriveMode, NodeId, TargetState
from dualarm_hil.protocol.database import load_database

RESULTS_PATH = Path(__file__).with_name("results-codec.json")
GOAL_RATIO = 5.0
RUNS = 9
OURS_ITERATIONS = 4000
CANTOOLS_ITERATIONS = 400

_Q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7, -0.8]
_QD = [1.5, -1.25, 0.75, 0.0, 2.0, -3.5, 0.125, 4.0]
_QDD = [10.0, -20.0, 5.5, 0.25, -7.0, 3.0, 100.0, -50.0]

#: One frame of every kind, with typical values.
SAMPLES: dict[str, tuple[int, bytes]] = {
    "SYNC": codec.encode_sync(123456),
    "SENSOR": codec.encode_sensor(123456, [809600, -40480, 161920, 0, 8096, -8096, 1, -1]),
    "REFERENCE_A": codec.encode_reference(123456, 0, _Q[:4], _QD[:4], _QDD[:4]),
    "REFERENCE_B": codec.encode_reference(123456, 4, _Q[4:], _QD[4:], _QDD[4:]),
    "COMMAND": codec.encode_command(123456, DriveMode.CURRENT, [0.5, -1.0, 2.5, 0.0] * 2),
    "STATUS": codec.encode_status(123456, 6321, TargetState.RUNNING, [0, 1, 0, 2, 0, 0, 3]),
    "ARM": codec.encode_arm(7, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT),
    "HEARTBEAT_TARGET": codec.encode_heartbeat(9, NodeId.TARGET, TargetState.RUNNING),
}
#: The frames of one control period (host: SENSOR, REFERENCE_A/B, SYNC; target: COMMAND,
#: STATUS).
PERIOD = ("SENSOR", "REFERENCE_A", "REFERENCE_B", "SYNC", "COMMAND", "STATUS")


def _ours(kinds: tuple[str, ...]) -> Callable[[], object]:
    frames = [codec.decode(*SAMPLES[kind]) for kind in kinds]
    encode, decode = codec.encode, codec.decode

    def round_trip() -> object:
        return [decode(*encode(frame)) for frame in frames]

    return round_trip


def _cantools(kinds: tuple[str, ...]) -> Callable[[], object]:
    database = load_database()
    items = []
    for kind in kinds:
        can_id, payload = SAMPLES[kind]
        items.append((can_id, database.decode_message(can_id, payload, decode_choices=False)))
    encode_message, decode_message = database.encode_message, database.decode_message
    frame_crc, crc_ok = e2e.frame_crc, e2e.crc_ok

    def round_trip() -> object:
        out = []
        for can_id, signals in items:
            body = bytearray(encode_message(can_id, signals, strict=True))
            body[0] = frame_crc(can_id, body)
            payload = bytes(body)
            if not crc_ok(can_id, payload):
                raise AssertionError("CRC")
            out.append(decode_message(can_id, payload, decode_choices=False))
        return out

    return round_trip


def _per_call_s(function: Callable[[], object], iterations: int) -> float:
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        for _ in range(iterations):
            function()
        return (time.perf_counter() - start) / iterations
    finally:
        if gc_was_enabled:
            gc.enable()


def _compare(kinds: tuple[str, ...]) -> dict[str, float]:
    ours, theirs = _ours(kinds), _cantools(kinds)
    ours_s: list[float] = []
    theirs_s: list[float] = []
    for _ in range(RUNS):  # interleaved, so both see the same machine
        ours_s.append(_per_call_s(ours, OURS_ITERATIONS))
        theirs_s.append(_per_call_s(theirs, CANTOOLS_ITERATIONS))
    ours_us = statistics.median(ours_s) * 1e6
    cantools_us = statistics.median(theirs_s) * 1e6
    return {
        "frames": len(kinds),
        "ours_us": round(ours_us, 3),
        "cantools_us": round(cantools_us, 3),
        "ratio": round(cantools_us / ours_us, 2),
    }


def _check_equivalence() -> None:
    """Both round trips must agree before they are timed."""
    database = load_database()
    for kind, (can_id, payload) in SAMPLES.items():
        cantools_signals = database.decode_message(can_id, payload, decode_choices=False)
        reencoded = bytearray(database.encode_message(can_id, cantools_signals))
        if bytes(reencoded) != payload or codec.encode(codec.decode(can_id, payload)) != (
            can_id, payload,
        ):
            raise AssertionError(f"{kind}: fast codec and cantools disagree")


def run() -> dict[str, Any]:
    """Time every frame kind and one period; write and return the results."""
    _check_equivalence()
    started = time.perf_counter()
    kinds = {kind: _compare((kind,)) for kind in SAMPLES}
    period = _compare(PERIOD)
    results: dict[str, Any] = {
        "what": "encode + E2E CRC + CRC check + decode per frame, median of runs",
        "python": platform.python_version(),
        "cantools": version("cantools"),
        "anycrc": version("anycrc"),
        "runs": RUNS,
        "iterations": {"ours": OURS_ITERATIONS, "cantools": CANTOOLS_ITERATIONS},
        "kinds": kinds,
        "period": period,
        "goal_ratio": GOAL_RATIO,
        "meets_goal": period["ratio"] >= GOAL_RATIO,  # judged on one period's frames
        "kinds_below_goal": [kind for kind, entry in kinds.items() if entry["ratio"] < GOAL_RATIO],
        "elapsed_s": round(time.perf_counter() - started, 1),
    }
    RESULTS_PATH.write_text(json.dumps(results, indent=2) + "\n")
    return results


def table(results: dict[str, Any]) -> str:
    """The results as a text table."""
    lines = [f"{'frame':<18} {'ours µs':>9} {'cantools µs':>12} {'ratio':>7}"]
    rows = [*results["kinds"].items(), (f"period ({results['period']['frames']} frames)",
                                        results["period"])]
    for name, entry in rows:
        lines.append(
            f"{name:<18} {entry['ours_us']:>9.2f} {entry['cantools_us']:>12.2f} "
            f"{entry['ratio']:>6.1f}x"
        )
    verdict = "met" if results["meets_goal"] else "NOT met"
    lines.append(
        f"goal >= {results['goal_ratio']:g}x faster than cantools over one period: {verdict} "
        f"({results['period']['ratio']:.1f}x; median of {results['runs']} runs, "
        f"{results['elapsed_s']} s)"
    )
    if results["kinds_below_goal"]:
        lines.append(
            f"below {results['goal_ratio']:g}x alone: {', '.join(results['kinds_below_goal'])} "
            "(tiny frames: both sides pay the same two ~0.3 µs anycrc calls)"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(run()))
    print(f"wrote {RESULTS_PATH}")
