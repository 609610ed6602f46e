"""Userspace vcan round trip against a raw Unix datagram ping-pong, measured in the same run.

A main process sends one 64-byte FD frame, an echo process returns it, the main process
receives it: the round-trip time is taken with ``time.perf_counter_ns`` around that exchange.
``raw`` is the same exchange with bare ``socket.send``/``recv`` of a datagram of the same size
(80 bytes) between two connected Unix datagram sockets; ``uvcan`` goes through python-can
(``bus.send`` / ``bus.recv``) on :class:`protocol.uvcan.UserspaceVcanBus`. The echo side always
blocks in recv; the main side either blocks (``blocking``) or spins on a zero-timeout poll
(``spin``). The variants alternate every 100 round trips so machine load hits all alike; each
repetition gives a p50 per variant and a uvcan/raw ratio, and the figures reported are medians
over repetitions. Goal: uvcan p50 <= 1.5 x raw p50.

Run: ``.venv/bin/python -m bench.uvcan`` (prints a table, writes bench/results-uvcan.json).
"""

from __future__ import annotations

import gc
import json
import multiprocessing
import os
import platform
import shutil
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from dualarm_hil.protocol.uvcan import WIRE_HEADER, UserspaceVcanBus

BLOCK_ROUND_TRIPS = 100
BLOCKS_PER_REPETITION = 20  # 2000 round trips per variant and repetition
WARMUP_ROUND_TRIPS = 200
REPETITIONS = 5
IN_PROCESS_FRAMES = 20_000
GOAL_RATIO = 1.5
RESULTS_PATH = Path(__file__).with_name("results-uvcan.json")
CHANNEL = "bench"
RAW, UVCAN, STOP = b"raw", b"uvcan", b"stop"
CONTROL_ID = 0x7FF
FRAME = can.Message(
    arbitration_id=0x010, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64)
)
RAW_PAYLOAD = bytes(WIRE_HEADER.size + 64)
Variant = tuple[bytes, Callable[[], None]]  # (echo mode, one round trip)


# --- echo process -----------------------------------------------------------------------------
# One echo process serves both transports in turn (a SWITCH message hands over), so the main
# process always wakes the same peer: alternating two echo processes changes how the scheduler
# places wakeups and would bias whichever variant runs second.


def _echo(main_path: str, echo_path: str, base_dir: str, ready: Any, cpu: int | None) -> None:
    _pin(cpu)
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    raw.bind(echo_path)
    raw.connect(main_path)
    bus = UserspaceVcanBus(CHANNEL, fd=True, base_dir=base_dir)
    gc.disable()
    ready.set()
    mode = RAW
    while mode != STOP:
        mode = _echo_raw(raw) if mode == RAW else _echo_uvcan(bus)
    bus.shutdown()
    raw.close()


def _echo_raw(sock: socket.socket) -> bytes:
    """Echo raw datagrams until a control datagram; return it (the next mode)."""
    while (datagram := sock.recv(256)) not in (UVCAN, STOP):
        sock.send(datagram)
    return datagram


def _echo_uvcan(bus: UserspaceVcanBus) -> bytes:
    """Echo frames until a control frame; return the mode its data names."""
    while True:
        msg = bus.recv(None)
        if msg is None:
            continue
        if msg.arbitration_id == CONTROL_ID:
            return bytes(msg.data)
        bus.send(msg)


class _Main:
    """The measuring side: a raw socket and a bus to the echo process, one active at a time."""

    def __init__(self, raw: socket.socket, bus: UserspaceVcanBus) -> None:
        self.raw, self.bus, self.mode = raw, bus, RAW

    def use(self, mode: bytes) -> None:
        if mode == self.mode:
            return
        if self.mode == RAW:
            self.raw.send(mode)
        else:
            self.bus.send(can.Message(arbitration_id=CONTROL_ID, is_extended_id=False, data=mode))
        self.mode = mode


# --- timed loops (main side) ------------------------------------------------------------------


def _timed_block(round_trip: Callable[[], None], count: int, samples: list[int]) -> None:
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(count):
            start = clock()
            round_trip()
            samples.append(clock() - start)
    finally:
        gc.enable()


def _raw_round_trip(sock: socket.socket, spin: bool) -> Callable[[], None]:
    send, recv, dontwait = sock.send, sock.recv, socket.MSG_DONTWAIT

    def blocking() -> None:
        send(RAW_PAYLOAD)
        recv(256)

    def spinning() -> None:
        send(RAW_PAYLOAD)
        while True:
            try:
                recv(256, dontwait)
                return
            except BlockingIOError:
                pass

    return spinning if spin else blocking


def _uvcan_round_trip(bus: UserspaceVcanBus, spin: bool) -> Callable[[], None]:
    send, recv = bus.send, bus.recv

    def blocking() -> None:
        send(FRAME)
        recv(None)

    def spinning() -> None:
        send(FRAME)
        while recv(0) is None:
            pass

    return spinning if spin else blocking


def _in_process_us(send_recv: Callable[[], None]) -> float:
    """CPU time of one send + receive in one process (no wakeup), µs per frame."""
    for _ in range(1000):
        send_recv()
    start = time.perf_counter()
    for _ in range(IN_PROCESS_FRAMES):
        send_recv()
    return (time.perf_counter() - start) / IN_PROCESS_FRAMES * 1e6


def _in_process_costs(workdir: str) -> dict[str, float]:
    a = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    b.bind(os.path.join(workdir, "inproc-b"))
    a.connect(os.path.join(workdir, "inproc-b"))
    sender = UserspaceVcanBus("inproc", fd=True, base_dir=workdir)
    receiver = UserspaceVcanBus("inproc", fd=True, base_dir=workdir)

    def raw_frame() -> None:
        a.send(RAW_PAYLOAD)
        b.recv(256)

    def uvcan_frame() -> None:
        sender.send(FRAME)
        receiver.recv(0)

    try:
        raw_us, uvcan_us = _in_process_us(raw_frame), _in_process_us(uvcan_frame)
    finally:
        sender.shutdown()
        receiver.shutdown()
        a.close()
        b.close()
    return {"raw_us": raw_us, "uvcan_us": uvcan_us}


def _measure(main: _Main, variants: dict[str, Variant]) -> dict[str, list[list[int]]]:
    """Round-trip samples (ns) per variant and repetition; variants alternate every block."""
    for mode, round_trip in variants.values():
        main.use(mode)
        _timed_block(round_trip, WARMUP_ROUND_TRIPS, [])
    samples: dict[str, list[list[int]]] = {name: [] for name in variants}
    for _ in range(REPETITIONS):
        repetition: dict[str, list[int]] = {name: [] for name in variants}
        for _ in range(BLOCKS_PER_REPETITION):
            for name, (mode, round_trip) in variants.items():
                main.use(mode)
                _timed_block(round_trip, BLOCK_ROUND_TRIPS, repetition[name])
        for name, values in repetition.items():
            samples[name].append(values)
    return samples


# --- orchestration --------------------------------------------------------------------------


def _summary(samples_ns: list[list[int]]) -> dict[str, Any]:
    p50s = [statistics.median(s) / 1000 for s in samples_ns]
    p90s = [statistics.quantiles(s, n=10)[-1] / 1000 for s in samples_ns]
    return {
        "p50_us": statistics.median(p50s),
        "p90_us": statistics.median(p90s),
        "p50_us_per_repetition": [round(v, 2) for v in p50s],
    }


def _placements() -> dict[str, tuple[int, int] | None]:
    """CPU placements to measure: the scheduler's choice, and (if possible) one CPU each."""
    placements: dict[str, tuple[int, int] | None] = {"any_cpu": None}
    if hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2:
        first, second = sorted(os.sched_getaffinity(0))[:2]
        placements["split_cpus"] = (first, second)
    return placements


def _pin(cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})


def _run_placement(cpus: tuple[int, int] | None) -> dict[str, Any]:
    """Samples of every variant with main and echo on ``cpus`` (None: anywhere)."""
    workdir = tempfile.mkdtemp(prefix="uvb", dir="/tmp")
    main_path, echo_path = os.path.join(workdir, "raw-main"), os.path.join(workdir, "raw-echo")
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    raw.bind(main_path)
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    echo_cpu = None if cpus is None else cpus[1]
    echo = ctx.Process(
        target=_echo, args=(main_path, echo_path, workdir, ready, echo_cpu), daemon=True
    )
    echo.start()
    bus = UserspaceVcanBus(CHANNEL, fd=True, base_dir=workdir)
    affinity = os.sched_getaffinity(0) if cpus is not None else None
    try:
        if not ready.wait(60):
            raise RuntimeError("bench echo process did not start")
        _pin(None if cpus is None else cpus[0])
        raw.connect(echo_path)
        main = _Main(raw, bus)
        variants: dict[str, Variant] = {
            "raw_blocking": (RAW, _raw_round_trip(raw, spin=False)),
            "uvcan_blocking": (UVCAN, _uvcan_round_trip(bus, spin=False)),
            "raw_spin": (RAW, _raw_round_trip(raw, spin=True)),
            "uvcan_spin": (UVCAN, _uvcan_round_trip(bus, spin=True)),
        }
        samples = _measure(main, variants)
        main.use(STOP)
        echo.join(10)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
        bus.shutdown()
        raw.close()
        if echo.is_alive():
            echo.kill()
        shutil.rmtree(workdir, ignore_errors=True)
    return _placement_results(samples)


def _placement_results(samples: dict[str, list[list[int]]]) -> dict[str, Any]:
    summaries = {name: _summary(s) for name, s in samples.items()}
    ratios = {}
    for mode in ("blocking", "spin"):
        per_repetition = [
            statistics.median(u) / statistics.median(r)
            for u, r in zip(samples[f"uvcan_{mode}"], samples[f"raw_{mode}"], strict=True)
        ]
        ratios[mode] = {
            "median": statistics.median(per_repetition),
            "per_repetition": [round(v, 2) for v in per_repetition],
            "overhead_us": (
                summaries[f"uvcan_{mode}"]["p50_us"] - summaries[f"raw_{mode}"]["p50_us"]
            ),
            "meets_goal": statistics.median(per_repetition) <= GOAL_RATIO,
        }
    return {"variants": summaries, "ratio_p50": ratios}


def run() -> dict[str, Any]:
    """Measure and return the results (``main`` also writes bench/results-uvcan.json)."""
    placements = {name: _run_placement(cpus) for name, cpus in _placements().items()}
    workdir = tempfile.mkdtemp(prefix="uvb", dir="/tmp")
    try:
        in_process = _in_process_costs(workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return {
        "benchmark": "uvcan round trip vs raw Unix datagram ping-pong (64-byte FD frame)",
        "round_trips_per_repetition": BLOCK_ROUND_TRIPS * BLOCKS_PER_REPETITION,
        "repetitions": REPETITIONS,
        "goal_ratio": GOAL_RATIO,
        "placements": placements,
        "in_process_send_recv_us": in_process,
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0],
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "python_can": can.__version__,
        },
    }


def format_table(results: dict[str, Any]) -> str:
    rows = [f"{'placement':<12}{'variant':<16}{'p50 µs':>9}{'p90 µs':>9}   p50 per repetition"]
    for placement, result in results["placements"].items():
        for name, summary in result["variants"].items():
            reps = " ".join(f"{v:.1f}" for v in summary["p50_us_per_repetition"])
            rows.append(
                f"{placement:<12}{name:<16}{summary['p50_us']:>9.1f}{summary['p90_us']:>9.1f}"
                f"   {reps}"
            )
    rows.append("")
    for placement, result in results["placements"].items():
        for mode, ratio in result["ratio_p50"].items():
            verdict = "meets" if ratio["meets_goal"] else "MISSES"
            reps = " ".join(f"{v:.2f}" for v in ratio["per_repetition"])
            rows.append(
                f"{placement:<12}{mode:<9} uvcan/raw p50 {ratio['median']:.2f} ({verdict} "
                f"<= {GOAL_RATIO}), uvcan adds {ratio['overhead_us']:.1f} µs; reps {reps}"
            )
    costs = results["in_process_send_recv_us"]
    rows.append(
        f"in-process send+recv per frame: raw {costs['raw_us']:.2f} µs, "
        f"uvcan {costs['uvcan_us']:.2f} µs"
    )
    rows.append(f"load average (1 min) at the end: {results['machine']['load_average_1min']:.2f}")
    return "\n".join(rows)


def main() -> None:
    results = run()
    print(format_table(results))
    RESULTS_PATH.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS_PATH}")


if __name__ == "__main__":
    main()
