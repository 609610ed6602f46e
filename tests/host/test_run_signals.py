"""SIGINT and SIGTERM during ``dualarm-hil run``'s tick loop: the tick under way ends
before the run stops, so the summary's tick count and the telemetry rows agree (in-process,
with a fake host that signals itself halfway through a tick)."""

from __future__ import annotations

import contextlib
import os
import signal
from types import SimpleNamespace
from typing import Any

import pytest

from dualarm_hil.host.run import _Interrupted, _loop, _stop_on_signals


class _SignallingHost:
    """Counts ticks and rows like the host loop; sends itself ``signals`` at ``at_tick``,
    between counting the tick and writing its row."""

    def __init__(self, at_tick: int, signals: tuple[signal.Signals, ...]) -> None:
        self.tick = 0
        self.rows = 0
        self.in_safe_state = False
        self.safe_state = None
        self._at_tick, self._signals = at_tick, signals
        self.clock = SimpleNamespace(pacing=contextlib.nullcontext)

    def run_tick(self) -> None:
        self.tick += 1
        if self.tick == self._at_tick:
            for sig in self._signals:
                os.kill(os.getpid(), sig)
        self.rows += 1


def _config(ticks: int) -> Any:
    return SimpleNamespace(ticks=ticks, realtime_priority=0, period_s=1e-3, max_log_mb=0,
                           recover=False)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_mid_tick_stops_the_run_after_that_tick(sig: signal.Signals) -> None:
    host = _SignallingHost(at_tick=3, signals=(sig,))
    with pytest.raises(_Interrupted, match=sig.name), _stop_on_signals() as signals:
        _loop(_config(10), host, False, signals)  # type: ignore[arg-type]
    assert host.tick == host.rows == 3


def test_a_second_signal_mid_tick_stops_at_once() -> None:
    host = _SignallingHost(at_tick=2, signals=(signal.SIGINT, signal.SIGINT))
    with pytest.raises(_Interrupted, match="SIGINT"), _stop_on_signals() as signals:
        _loop(_config(10), host, False, signals)  # type: ignore[arg-type]
    assert (host.tick, host.rows) == (2, 1)


def test_outside_the_tick_loop_a_signal_stops_at_once() -> None:
    with pytest.raises(_Interrupted, match="SIGTERM"), _stop_on_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("not interrupted")
