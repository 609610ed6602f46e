"""The target loop's real-time measures: scheduling requests, collector control, restores."""

from __future__ import annotations

import gc
import os
import threading
import time

import can
import numpy as np
import pytest

from dualarm_hil.common.scheduling import apply_scheduling
from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.target import (
    Target,
    TargetConfig,
    TargetConfigError,
    _collector_off,
)
from dualarm_hil.host.resolver import Resolvers
from dualarm_hil.host.trajectories import make_trajectory
from dualarm_hil.protocol import codec
from dualarm_hil.protocol.codec import ArmCommand, Controller, DriveMode, TargetState


@pytest.mark.parametrize(("field", "value"), [
    ("realtime_priority", -1), ("realtime_priority", 100), ("realtime_priority", 1.5),
    ("cpus", (-1,)), ("cpus", ("0",)), ("spin_s", -1e-3),
], ids=["priority-negative", "priority-100", "priority-float", "cpu-negative", "cpu-text",
        "spin-negative"])
def test_config_rejects_bad_scheduling_fields(field: str, value: object) -> None:
    with pytest.raises(TargetConfigError, match=field):
        TargetConfig(**{field: value})  # type: ignore[arg-type]


def test_no_scheduling_request_does_nothing() -> None:
    assert apply_scheduling(0, ()) == []


def test_refused_real_time_priority_says_so_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    notes = apply_scheduling(10, ())
    priority = [note for note in notes if "SCHED_FIFO" in note]
    assert len(priority) == 1 and "not permitted" in priority[0]
    assert "normal priority" in priority[0]
    # with a priority the memory is locked too, or one line says why not
    assert len(notes) == 2 and "memory" in notes[0]


def test_affinity_to_a_cpu_this_process_has(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[object] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: calls.append(cpus))
    cpu = min(os.sched_getaffinity(0))
    assert apply_scheduling(0, (cpu,)) == [f"pinned to CPU {cpu}"]
    assert calls == [(cpu,)]


def test_collector_off_collects_when_due_and_restores() -> None:
    was_enabled = gc.isenabled()
    gc.enable()
    try:
        with _collector_off() as collect_when_due:
            assert not gc.isenabled() and gc.get_freeze_count() > 0
            garbage = []
            for _ in range(gc.get_threshold()[0] + 10):  # cyclic garbage the collector must find
                cycle: list[object] = []
                cycle.append(cycle)
                garbage.append(cycle)
            del garbage, cycle
            assert gc.get_count()[0] >= gc.get_threshold()[0]
            collect_when_due()
            assert gc.get_count()[0] < gc.get_threshold()[0]
        assert gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        if not was_enabled:
            gc.disable()


class _StopAfter:
    def __init__(self, calls: int) -> None:
        self.calls = calls

    def __call__(self) -> bool:
        self.calls -= 1
        return self.calls < 0


def test_run_restores_collector_and_float_errors() -> None:
    bus = can.Bus(interface="virtual", channel="rt-restore", receive_own_messages=False)
    try:
        target = Target(bus, make_controller("adaptive"), TargetConfig(heartbeat_period_s=0.0),
                        log=lambda line: None)
        before = np.geterr()
        gc.enable()
        target.run(_StopAfter(3), poll_s=0.001)
        assert gc.isenabled() and gc.get_freeze_count() == 0
        assert np.geterr() == before and not target._float_errors_silenced
    finally:
        bus.shutdown()


def _tick_frames(ticks: int) -> list[list[can.Message]]:
    trajectory, resolvers = make_trajectory("C"), Resolvers()
    frames = []
    for tick in range(ticks):
        ref = trajectory.sample(tick * 1e-3)
        counts = resolvers.counts(ref.q_rad).tolist()
        encoded = [codec.encode_sensor(tick, counts),
                   *codec.encode_references(tick, ref.q_rad.tolist(), ref.qd_rad_s.tolist(),
                                            ref.qdd_rad_s2.tolist()),
                   codec.encode_sync(tick)]
        frames.append([codec.to_can_message(e) for e in encoded])
    return frames


WAKE_S = 0.3e-3


def test_a_target_that_wakes_before_sync_and_polls_answers_every_tick() -> None:
    """Also when the host is late (the first ticks: cold caches): it then blocks again."""
    host = can.Bus(interface="virtual", channel="rt-wake", receive_own_messages=False)
    dsp = can.Bus(interface="virtual", channel="rt-wake", receive_own_messages=False)
    target = Target(dsp, make_controller("adaptive"),
                    TargetConfig(heartbeat_period_s=0.0, wake_before_sync_s=WAKE_S),
                    log=lambda line: None)
    frames = _tick_frames(40)
    stop = threading.Event()
    loop = threading.Thread(target=target.run, args=(stop.is_set,), kwargs={"poll_s": 0.01})
    loop.start()
    answered = []
    try:
        host.send(codec.to_can_message(codec.encode_arm(
            1, ArmCommand.ARM, Controller.ADAPTIVE, True, DriveMode.CURRENT)))
        next_s = time.perf_counter()
        for tick in range(40):
            for msg in frames[tick]:
                host.send(msg)
            deadline = time.perf_counter() + 2.0
            while time.perf_counter() < deadline:
                reply = host.recv(0.1)
                if reply is not None and reply.arbitration_id == codec.COMMAND_ID:
                    answered.append(codec.decode_message(reply)[0])
                    break
            next_s += 1e-3
            time.sleep(max(0.0, next_s - time.perf_counter()))
    finally:
        stop.set()
        loop.join(5)
        host.shutdown()
        dsp.shutdown()
    assert answered == list(range(40))
    assert target.state == TargetState.RUNNING, (target.state, target.stats)
    assert target.stats.computed == 40
