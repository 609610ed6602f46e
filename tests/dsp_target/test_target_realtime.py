"""The target loop's real-time measures: scheduling requests, collector control, restores."""

from __future__ import annotations

import gc
import os

import can
import numpy as np
import pytest

from dualarm_hil.dsp_target.controller import make_controller
from dualarm_hil.dsp_target.target import (
    Target,
    TargetConfig,
    TargetConfigError,
    _collector_off,
    apply_scheduling,
)


@pytest.mark.parametrize(("field", "value"), [
    ("realtime_priority", -1), ("realtime_priority", 100), ("realtime_priority", 1.5),
    ("cpus", (-1,)), ("cpus", ("0",)),
], ids=["priority-negative", "priority-100", "priority-float", "cpu-negative", "cpu-text"])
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
    assert len(notes) == 1 and "not permitted" in notes[0] and "normal priority" in notes[0]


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
