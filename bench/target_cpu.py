"""CPU time of the DSP target per tick, in-process: the target's own work without the bus.

A fake bus hands :meth:`dsp_target.target.Target.run` the host's real encoded frames (an
ARM, then SENSOR, REFERENCE_A, REFERENCE_B and SYNC per tick, as python-can messages built
beforehand) and takes its replies; ``time.process_time`` is read when the first frame of
each tick is handed out, so a tick's figure is everything the target loop does for it:
decode, checks, law, budget model, encode, replies, the SYNC timeout and heartbeat polls.
The bus itself (sockets, wake-ups) is not in it: that is ``bench.lockstep``'s in-loop figure.

``--idle-us``: the fake bus sleeps this long before handing out each tick's first frame
(outside the tick's figure), as the real target blocks between ticks; measured, a 500 µs
sleep makes the same tick ~2x dearer in CPU time (the wake-up costs it its warm caches),
which is most of the gap between this figure and the real loop's.

Frames: trajectory C for the reference, the counts of the reference 2 ms earlier (the law
has an error to work on); or, with ``--log``, the host's frames of a run's candump ``-L``
bus log, whose target replies (COMMAND, STATUS) must come back byte for byte (checked:
the replay's ``replies_match``).

    .venv/bin/python bench/target_cpu.py [--ticks 3000] [--repetitions 5] [--log bus.log]
                                          [--idle-us 500]

Only ``dualarm_hil`` is imported, so the interpreter of another tree's venv measures that
tree (A/B: run both, interleaved). Prints JSON: median and p90 of the per-tick CPU (µs) of
each repetition, the median over repetitions, and the per-frame-kind count.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.target import Target, TargetConfig
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import ArmCommand, Controller, DriveMode

TICKS = 3000
REPETITIONS = 5
PERIOD_S = 1e-3
LAG_TICKS = 2
#: IDs the target sends; a replay compares them, and feeds the target everything else.
TARGET_IDS = frozenset({codec.COMMAND_ID, codec.STATUS_ID,
                        codec.HEARTBEAT_IDS[codec.NodeId.TARGET]})
COMPARED_IDS = frozenset({codec.COMMAND_ID, codec.STATUS_ID})  # heartbeats follow wall time


def _message(encoded: tuple[int, bytes]) -> can.Message:
    can_id, data = encoded
    return can.Message(arbitration_id=can_id, data=bytearray(data), is_extended_id=False,
                       is_fd=True, bitrate_switch=True, channel="vcan0")


def synthetic_frames(ticks: int) -> list[can.Message]:
    """ARM, then each tick's four host frames of trajectory C (counts lag by 2 ms)."""
    from dualarm_hil.host.resolver import joint_rad_to_counts
    from dualarm_hil.host.trajectories import make_trajectory

    trajectory = make_trajectory("C")
    frames = [_message(codec.encode_arm(0, ArmCommand.ARM, Controller.ADAPTIVE, True,
                                        DriveMode.CURRENT))]
    for tick in range(ticks):
        ref = trajectory.sample(tick * PERIOD_S)
        counts = joint_rad_to_counts(trajectory.sample(max(tick - LAG_TICKS, 0) * PERIOD_S).q_rad)
        frames += [_message(codec.encode_sensor(tick, np.asarray(counts).tolist())),
                   *map(_message, codec.encode_references(
                       tick, ref.q_rad.tolist(), ref.qd_rad_s.tolist(),
                       ref.qdd_rad_s2.tolist())),
                   _message(codec.encode_sync(tick))]
    return frames


def logged_frames(path: Path) -> tuple[list[can.Message], list[tuple[int, bytes]]]:
    """(host frames to feed, the target's logged COMMAND/STATUS) of a candump -L log."""
    feed: list[can.Message] = []
    replies: list[tuple[int, bytes]] = []
    for line in path.read_text().splitlines():
        can_id, data = _candump_frame(line)
        if can_id in COMPARED_IDS:
            replies.append((can_id, data))
        elif can_id not in TARGET_IDS:
            feed.append(_message((can_id, data)))
    return feed, replies


def _candump_frame(line: str) -> tuple[int, bytes]:
    """``(ts) channel ID##Fhex`` (FD) or ``ID#hex`` → (id, data)."""
    frame = line.split()[2]
    can_id, _, data = frame.partition("#")
    if data.startswith("#"):
        data = data[2:]  # "#" and the FD flags nibble
    return int(can_id, 16), bytes.fromhex(data)


class FeedBus:
    """Duck-typed python-can bus: ``recv`` hands out the frames, ``send`` keeps the replies.

    Before the first frame of a tick (a SENSOR) goes out, it stamps ``time.process_time``
    (the end of the previous tick), sleeps ``idle_s``, and stamps again (the tick's start).
    """

    def __init__(self, frames: Sequence[can.Message], idle_s: float = 0.0) -> None:
        self._frames = frames
        self._next = 0
        self._idle_s = idle_s
        self.sent: list[tuple[int, bytes]] = []
        self.ends_s: list[float] = []
        self.starts_s: list[float] = []

    @property
    def done(self) -> bool:
        return self._next >= len(self._frames)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._next >= len(self._frames):
            return None
        message = self._frames[self._next]
        self._next += 1
        if message.arbitration_id == codec.SENSOR_ID:
            self.ends_s.append(time.process_time())
            if self._idle_s:
                time.sleep(self._idle_s)
            self.starts_s.append(time.process_time())
        return message

    def send(self, message: can.Message, timeout: float | None = None) -> None:
        self.sent.append((message.arbitration_id, bytes(message.data)))

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        yield


def one_run(frames: Sequence[can.Message], idle_s: float = 0.0
            ) -> tuple[list[float], list[tuple[int, bytes]]]:
    """Per-tick CPU (µs) of one fresh target over ``frames``, and what it sent."""
    bus = FeedBus(frames, idle_s)
    target = Target(bus, make_controller("adaptive"),  # type: ignore[arg-type]
                    TargetConfig(sync_timeout_min_s=30.0), log=lambda _line: None)
    target.run(lambda: bus.done)
    # a tick: from its start stamp to the next tick's end stamp (the last has none)
    ticks = zip(bus.starts_s[:-1], bus.ends_s[1:], strict=True)
    return [(end - start) * 1e6 for start, end in ticks], bus.sent


def measure(frames: Sequence[can.Message], repetitions: int,
            expected: list[tuple[int, bytes]] | None = None, idle_s: float = 0.0
            ) -> dict[str, Any]:
    """Median and p90 per repetition, their median over repetitions; the replay check."""
    medians, p90s, matches = [], [], []
    for _ in range(repetitions):
        per_tick_us, sent = one_run(frames, idle_s)
        per_tick_us = per_tick_us[50:]  # warm-up: first numpy calls, first cost-table keys
        medians.append(statistics.median(per_tick_us))
        p90s.append(statistics.quantiles(per_tick_us, n=10)[-1])
        if expected is not None:
            matches.append([s for s in sent if s[0] in COMPARED_IDS] == expected)
    result: dict[str, Any] = {
        "target_cpu_us_per_tick_median": round(statistics.median(medians), 1),
        "target_cpu_us_per_tick_p90": round(statistics.median(p90s), 1),
        "median_per_repetition": [round(m, 1) for m in medians],
        "repetitions": repetitions,
        "idle_us": idle_s * 1e6,
    }
    if expected is not None:
        result["replies_match"] = all(matches)
    return result


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=TICKS)
    parser.add_argument("--repetitions", type=int, default=REPETITIONS)
    parser.add_argument("--log", type=Path, help="replay the host frames of this bus log")
    parser.add_argument("--idle-us", type=float, default=0.0,
                        help="sleep before each tick (the real target blocks between ticks)")
    args = parser.parse_args(argv)
    idle_s = args.idle_us * 1e-6
    if args.log is None:
        result = measure(synthetic_frames(args.ticks), args.repetitions, idle_s=idle_s)
    else:
        feed, replies = logged_frames(args.log)
        result = measure(feed, args.repetitions, replies, idle_s)
    import dualarm_hil

    result["tree"] = str(Path(dualarm_hil.__file__).resolve().parent.parent)
    return result


if __name__ == "__main__":
    print(json.dumps(main()))
