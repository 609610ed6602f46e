"""A babbling node: floods the bus with high-priority frames at a rate (wall clock faults).

``python -m host.babbler --bus uvcan:vcan0 --rate 8000 --id 0x001 --len 64`` sends until
it is terminated; the frames carry a counter and are no frame of the DBC, so both the
host and the target count them as unknown. With ``--on-go`` it opens the bus, prints
:data:`READY_LINE` and waits for a line on its stdin before it starts (a run starts its
babblers before the loop, so that each floods the bus from its window's start, not a
process start-up later; EOF instead of the line: it exits without sending).
"""

from __future__ import annotations

import argparse
import contextlib
import select
import signal
import sys
import time

import can

from dualarm_hil.protocol.bus import open_bus

READY_LINE = "babbler ready"
#: While it waits for "go", the babbler reads the bus at least this often (s).
GO_POLL_S = 0.01


def babble(bus: can.BusABC, rate_hz: float, can_id: int, length: int,
           stop: list[bool]) -> int:
    """Send frames at ``rate_hz`` on a drift-free schedule until ``stop[0]``; the count.
    What others send is read and dropped, as a CAN controller does."""
    period_s = 1.0 / rate_hz
    start = time.perf_counter()
    sent = 0
    while not stop[0]:
        due = start + sent * period_s
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        payload = sent.to_bytes(8, "little") * (length // 8) + bytes(length % 8)
        msg = can.Message(arbitration_id=can_id, data=payload[:length], is_fd=length > 8,
                          bitrate_switch=length > 8, is_extended_id=False)
        with contextlib.suppress(can.CanError):
            bus.send(msg)
        sent += 1
        drain(bus)
    return sent


def drain(bus: can.BusABC) -> None:
    """Read and drop every frame waiting (on uvcan a peer that never reads would make each
    sender queue frames for it)."""
    with contextlib.suppress(can.CanError):
        while bus.recv(0.0) is not None:
            pass


def wait_for_go(bus: can.BusABC) -> bool:
    """Wait for a line on stdin, reading the bus meanwhile; False at EOF."""
    try:
        watched = [sys.stdin, bus.fileno()]
    except NotImplementedError:  # a bus without a file descriptor: look every 10 ms
        watched = [sys.stdin]
    while True:
        readable = select.select(watched, [], [], GO_POLL_S)[0]
        drain(bus)
        if sys.stdin in readable:
            return bool(sys.stdin.readline())


def main() -> None:
    """Command line of the babbler process."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--bus", required=True)
    parser.add_argument("--rate", type=float, required=True)
    parser.add_argument("--id", type=lambda text: int(text, 0), default=0x001)
    parser.add_argument("--len", type=int, default=64)
    parser.add_argument("--on-go", action="store_true",
                        help="open the bus, say ready, start on a line from stdin")
    args = parser.parse_args()
    stop = [False]

    def leave(signum: int, frame: object) -> None:
        raise SystemExit(0)  # out of the blocking wait for "go", the bus closed on the way

    def finish(signum: int, frame: object) -> None:
        stop[0] = True

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, leave)
    bus = open_bus(args.bus)
    try:
        if args.on_go:
            print(READY_LINE, flush=True)
            if not wait_for_go(bus):
                return
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, finish)
        babble(bus, args.rate, args.id, args.len, stop)
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()
