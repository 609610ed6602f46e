"""The wall clock's babbling nodes: real processes, prepared before the loop so that each
floods the bus from its fault window's start."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator

import can
import pytest

from dualarm_hil.host.faults import Babble, parse_faults
from dualarm_hil.host.target_proc import Babbler
from dualarm_hil.protocol.bus import open_bus


@pytest.fixture
def channel() -> str:
    return f"b{uuid.uuid4().hex[:10]}"


@pytest.fixture
def listener(channel: str) -> Iterator[can.BusABC]:
    bus = open_bus(f"uvcan:{channel}")
    yield bus
    bus.shutdown()


def _babble_fault() -> Babble:
    fault = parse_faults(["babble=2000,id=0x003@0.2..1.9"])[0]
    assert isinstance(fault, Babble)
    return fault


def _frames_within(bus: can.BusABC, seconds: float) -> list[can.Message]:
    frames, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None:
            frames.append(msg)
    return frames


def _first_frame(bus: can.BusABC, timeout_s: float) -> can.Message | None:
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == 0x003:
            return msg
    return None


def test_a_prepared_babbler_waits_for_its_window_then_floods(channel: str,
                                                            listener: can.BusABC) -> None:
    fault = _babble_fault()
    babbler = Babbler(f"uvcan:{channel}")
    try:
        babbler.prepare([fault])  # returns once its process has the bus open
        assert babbler.prepared == (fault.spec,)
        assert _frames_within(listener, 0.3) == []  # ready, and silent until its window
        babbler(fault, True)
        assert babbler.prepared == () and fault.spec in babbler.processes
        first = _first_frame(listener, 10.0)
        assert first is not None and first.data[:8] == (0).to_bytes(8, "little")
        babbler(fault, False)
        assert fault.spec not in babbler.processes
    finally:
        babbler.stop_all()


def test_a_babbler_that_is_not_ready_in_time_starts_at_its_window(
        channel: str, listener: can.BusABC) -> None:
    fault = _babble_fault()
    babbler = Babbler(f"uvcan:{channel}", ready_timeout_s=0.0)
    try:
        babbler.prepare([fault])  # no time to get ready: that process is stopped
        assert babbler.prepared == ()
        babbler(fault, True)  # a fresh one starts now, as without preparing
        assert _first_frame(listener, 30.0) is not None
    finally:
        babbler.stop_all()
    assert babbler.processes == {}


def test_a_waiting_babbler_stops_at_once(channel: str) -> None:
    """A babbler whose window never came (the run ended first) leaves on SIGTERM while it
    waits, without the SIGKILL after stop_target's grace period."""
    babbler = Babbler(f"uvcan:{channel}")
    babbler.prepare([_babble_fault()])
    assert babbler.prepared and babbler.stop_all() == [0]  # its own exit, not -SIGKILL


def test_a_waiting_babbler_reads_what_others_send(channel: str) -> None:
    """Waiting for its window, the babbler still takes the bus's frames in (as a CAN
    controller does): a sender on uvcan queues nothing for it."""
    babbler = Babbler(f"uvcan:{channel}")
    sender = open_bus(f"uvcan:{channel}")
    try:
        babbler.prepare([_babble_fault()])
        for k in range(300):  # 30x what a unix datagram queue holds
            sender.send(can.Message(arbitration_id=0x10, data=k.to_bytes(2, "little"),
                                    is_extended_id=False))
            time.sleep(0.0005)
        time.sleep(0.05)
        sender.recv(0.0)  # a receive also flushes what the sender queued
        assert sender.tx_queued_frames == 0 and sender.tx_dropped_full == 0
    finally:
        babbler.stop_all()
        sender.shutdown()
