"""The floor of one lock-step tick, measured on this machine in this run.

(a) ``round_trip_us``: a small datagram (80 bytes: a uvcan FD frame) to an echo process and
    back over a Unix datagram socket pair, plain ``socket.send``/``recv`` between two Python
    processes; ``blocking`` both sides block in recv (what host and target do), ``spin`` the
    sending side polls. p50 per repetition, median over repetitions.
(b) ``plant_period_us``: one control period of :class:`host.plant.DualArmPlant` as the host
    loop steps it (two Heun segments cut at the command's arrival) of the 8-joint arm with the
    scenario's 4 kg payloads, torque = gravity at the start pose.
(c) ``law_tick_us``: one ``Controller.step`` of the adaptive law (default gains) on the
    trajectory C reference and the counts of that reference.
(d) ``codec_period_us``: the six frames of one period encoded and decoded once each
    (SENSOR, REFERENCE_A/B, SYNC by the host then the target; COMMAND, STATUS back).

(b)–(d): mean time per operation within a repetition, median over repetitions. The floor
of a tick is a + b + c + d: what one tick cannot do without.
"""

from __future__ import annotations

import gc
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from bench.report import median, percentile

ROUND_TRIP_BYTES = 80
ROUND_TRIPS = 2000
BLOCK = 100  # round trips per variant before switching (machine noise hits both alike)
REPETITIONS = 5
PLANT_PERIODS = 300
LAW_TICKS = 2000
CODEC_PERIODS = 2000
#: Where COMMAND(k) arrives in its period with the default schedule (BENCHMARKS.md).
ARRIVAL_FRACTION = 0.83
SUBSTEPS = 4

_ECHO = """
import socket, sys
sock = socket.socket(fileno=int(sys.argv[1]))
while True:
    data = sock.recv(256)
    if data == b"stop":
        break
    sock.send(data)
"""


# ----------------------------------------------------------------------------- (a)
def _round_trip_ns(sock: socket.socket, payload: bytes, spin: bool) -> int:
    start = time.perf_counter_ns()
    sock.send(payload)
    if spin:
        while True:
            try:
                sock.recv(256, socket.MSG_DONTWAIT)
                break
            except BlockingIOError:
                continue
    else:
        sock.recv(256)
    return time.perf_counter_ns() - start


def round_trip() -> dict[str, Any]:
    """Floor (a): p50 (and p99) of the raw round trip, blocking and spinning."""
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, str(theirs.fileno())],
                            pass_fds=(theirs.fileno(),))
    theirs.close()
    payload = bytes(ROUND_TRIP_BYTES)
    samples: dict[str, list[list[int]]] = {"blocking": [], "spin": []}
    try:
        for _ in range(200):  # warm-up: the echo process is importing nothing, but wakes
            _round_trip_ns(ours, payload, spin=False)
        with _gc_off():
            for _ in range(REPETITIONS):
                for variant in samples:
                    samples[variant].append([])
                for _ in range(ROUND_TRIPS // BLOCK):
                    for variant, runs in samples.items():
                        spin = variant == "spin"
                        runs[-1].extend(_round_trip_ns(ours, payload, spin) for _ in range(BLOCK))
        ours.send(b"stop")
        echo.wait(10)
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()
        ours.close()
    result: dict[str, Any] = {"bytes": ROUND_TRIP_BYTES, "round_trips": ROUND_TRIPS,
                              "repetitions": REPETITIONS}
    for variant, runs in samples.items():
        p50s = [percentile(run, 50) / 1e3 for run in runs]
        result[f"{variant}_p50"] = median(p50s)
        result[f"{variant}_p99"] = median([percentile(run, 99) / 1e3 for run in runs])
        result[f"{variant}_p50_per_repetition"] = [round(v, 1) for v in p50s]
    return result


# ----------------------------------------------------------------------------- (b)–(d)
class _gc_off:
    """Collector off inside the block (timing without a collection landing in it)."""

    def __enter__(self) -> None:
        self._was = gc.isenabled()
        gc.collect()
        gc.disable()

    def __exit__(self, *exc: object) -> None:
        if self._was:
            gc.enable()


def time_per_call_us(function: Callable[[], object], calls: int,
                     repetitions: int = REPETITIONS) -> tuple[float, list[float]]:
    """Median over repetitions of the mean µs per call, and the per-repetition means."""
    means = []
    with _gc_off():
        for _ in range(repetitions):
            start = time.perf_counter()
            for _ in range(calls):
                function()
            means.append((time.perf_counter() - start) / calls * 1e6)
    return median(means), [round(m, 2) for m in means]


def interleaved_us(functions: dict[str, tuple[Callable[[], object], int]],
                   repetitions: int = REPETITIONS) -> dict[str, float]:
    """Median µs per call of each function, the repetitions of all interleaved (so the
    machine's noise hits every function alike)."""
    means: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(repetitions):
        for name, (function, calls) in functions.items():
            means[name].append(time_per_call_us(function, calls, 1)[0])
    return {name: median(values) for name, values in means.items()}


def plant_period() -> dict[str, Any]:
    """Floor (b): one period of the scenario's 8-joint plant as the host loop steps it:
    two Heun segments, t_k → the command's arrival (0.83 ms) → t_{k+1}."""
    from dualarm_hil.host.plant import DualArmPlant, PlantConfig

    plant = DualArmPlant(PlantConfig(substeps=SUBSTEPS, uncertainty_factor=1.06,
                                     payload_kg=(4.0, 4.0)))
    try:
        plant.reset(seed=0)
        torque = np.asarray(plant.gravity_torque_nm(plant.state.q_rad), dtype=float)
        period_s = plant.config.substep_s * SUBSTEPS

        def period() -> None:
            start_s = plant.time_s
            plant.advance_to(start_s + ARRIVAL_FRACTION * period_s, torque)
            plant.advance_to(start_s + period_s, torque)

        for _ in range(20):
            period()
        per_period_us, runs = time_per_call_us(period, PLANT_PERIODS)
    finally:
        plant.close()
    return {"plant_period_us": per_period_us, "plant_period_us_per_repetition": runs,
            "periods": PLANT_PERIODS, "segments": 2}


def law_inputs(ticks: int, n_joints: int = 8, period_s: float = 1e-3
               ) -> list[tuple[Any, Any, Any, Any]]:
    """(counts, q_r, q̇_r, q̈_r) of trajectory C for ``ticks`` periods (first n joints)."""
    from dualarm_hil.host.resolver import joint_rad_to_counts
    from dualarm_hil.host.trajectories import make_trajectory

    trajectory = make_trajectory("C")
    inputs = []
    for k in range(ticks):
        ref = trajectory.sample(k * period_s)
        counts = joint_rad_to_counts(ref.q_rad)
        inputs.append((np.asarray(counts)[:n_joints], ref.q_rad[:n_joints],
                       ref.qd_rad_s[:n_joints], ref.qdd_rad_s2[:n_joints]))
    return inputs


def law_tick(kind: str = "adaptive", n_joints: int = 8) -> dict[str, Any]:
    """Floor (c): one ``Controller.step`` of ``kind`` for ``n_joints``."""
    from dualarm_hil.dsp_target.controller import make_controller

    controller = make_controller(kind, n_joints=n_joints, period_s=1e-3)
    inputs = law_inputs(LAW_TICKS, n_joints)
    position = [0]

    def tick() -> None:
        k = position[0]
        controller.step(*inputs[k])
        position[0] = (k + 1) % LAW_TICKS

    for _ in range(50):
        tick()
    per_tick_us, runs = time_per_call_us(tick, LAW_TICKS)
    return {"law_tick_us": per_tick_us, "law_tick_us_per_repetition": runs, "kind": kind,
            "joints": n_joints}


def codec_period() -> dict[str, Any]:
    """Floor (d): encode + decode of one period's six frames with :mod:`protocol.codec`."""
    from dualarm_hil.protocol import codec
    from dualarm_hil.protocol.codec import DriveMode, TargetState
    from dualarm_hil.protocol.errors import RejectCounters

    counts = [809600, -40480, 161920, 0, 8096, -8096, 1, -1]
    q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7, -0.8]
    commands = [0.5, -1.0, 2.5, 0.0] * 2
    rejects = RejectCounters()
    decode = codec.decode
    tick = [0]

    def period() -> None:
        k = tick[0] = tick[0] + 1
        frames = [codec.encode_sensor(k, counts), *codec.encode_references(k, q, q, q),
                  codec.encode_sync(k)]
        for can_id, data in frames:
            decode(can_id, data)
        for can_id, data in (codec.encode_command(k, DriveMode.CURRENT, commands),
                             codec.encode_status(k, 3491, TargetState.RUNNING, rejects)):
            decode(can_id, data)

    for _ in range(100):
        period()
    per_period_us, runs = time_per_call_us(period, CODEC_PERIODS)
    return {"codec_period_us": per_period_us, "codec_period_us_per_repetition": runs,
            "frames": 6}


def run() -> dict[str, Any]:
    """All four floors and their sum (µs)."""
    started = time.perf_counter()
    result: dict[str, Any] = {"round_trip_us": round_trip()}
    result.update(plant_period())
    result.update(law_tick())
    result.update(codec_period())
    result["sum_us"] = (result["round_trip_us"]["blocking_p50"] + result["plant_period_us"]
                        + result["law_tick_us"] + result["codec_period_us"])
    result["elapsed_s"] = round(time.perf_counter() - started, 1)
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
