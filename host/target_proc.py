"""Start and stop the DSP target as a child process of ``run``.

The child gets ``PR_SET_PDEATHSIG = SIGTERM`` (Linux), so it stops even when the
host is killed with SIGKILL and cannot clean up: no orphan is left behind.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dualarm_hil.host.faults import Babble

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def target_command(options: Sequence[str]) -> list[str]:
    """The command line of ``dualarm-hil target`` with ``options``, with this Python."""
    return [sys.executable, "-m", "dualarm_hil.dsp_target", *options]


def start_target(options: Sequence[str], log_path: Path,
                 secret: bytes | None = None) -> subprocess.Popen[bytes]:
    """Start the target; its stdout and stderr go to ``log_path``; ``secret`` (the auth
    key line) is written to its standard input, an inherited pipe, then closed."""
    log = log_path.open("ab")
    try:
        process = subprocess.Popen(
            target_command(options),
            stdin=subprocess.DEVNULL if secret is None else subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
            start_new_session=True,  # Ctrl-C reaches the host only; the host stops the target
            cwd=os.getcwd(),
        )
    finally:
        log.close()
    if secret is not None and process.stdin is not None:
        try:
            process.stdin.write(secret)
            process.stdin.close()
        except BrokenPipeError:  # the target exited at once: its log says why
            pass
    return process


def stop_target(process: subprocess.Popen[bytes], timeout_s: float = 3.0) -> int | None:
    """SIGTERM, wait, then SIGKILL; the exit code (negative: killed by that signal)."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)
    return process.returncode


READY_MARK = b"ready on"


class ManagedTarget:
    """The target child process of a run, under the host's control (faults: stall, crash).

    :meth:`start` returns once the target printed its "ready" line, so frames sent
    afterwards reach its socket.
    """

    def __init__(self, options: Sequence[str], log_path: Path, ready_timeout_s: float = 20.0,
                 secret: bytes | None = None):
        self.options = list(options)
        self._secret = secret
        self.log_path = log_path
        self.ready_timeout_s = ready_timeout_s
        self.process: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self) -> None:
        """Start the target and wait until it is ready (or has exited)."""
        ready_before = self._ready_lines()
        self.process = start_target(self.options, self.log_path, self._secret)
        self.starts += 1
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline and self.alive():
            if self._ready_lines() > ready_before:
                return
            time.sleep(0.01)

    def _ready_lines(self) -> int:
        try:
            return self.log_path.read_bytes().count(READY_MARK)
        except FileNotFoundError:
            return 0

    def alive(self) -> bool:
        """True while the process runs (a stopped process counts as alive)."""
        return self.process is not None and self.process.poll() is None

    def pause(self) -> None:
        """SIGSTOP: the DSP freezes."""
        if self.alive() and self.process is not None:
            self.process.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        """SIGCONT."""
        if self.alive() and self.process is not None:
            self.process.send_signal(signal.SIGCONT)

    def kill(self) -> None:
        """SIGKILL: the DSP crashes."""
        if self.alive() and self.process is not None:
            self.process.kill()
            self.process.wait()

    def restart(self) -> None:
        """A fresh target process (after a crash)."""
        self.kill()
        self.start()

    def stop(self) -> int | None:
        """SIGCONT (in case it is stopped), SIGTERM, wait; the exit code."""
        if self.process is None:
            return None
        self.resume()
        return stop_target(self.process)


class Babbler:
    """Starts and stops babbling-node processes (the wall clock's babble fault)."""

    def __init__(self, bus_spec: str) -> None:
        self.bus_spec = bus_spec
        self.processes: dict[str, subprocess.Popen[bytes]] = {}

    def __call__(self, fault: Babble, start: bool) -> None:
        if start:
            self.processes[fault.spec] = subprocess.Popen(
                [sys.executable, "-m", "dualarm_hil.host.babbler", "--bus", self.bus_spec,
                 "--rate", repr(fault.rate_hz), "--id", str(fault.can_id),
                 "--len", str(fault.length)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
            )
        elif fault.spec in self.processes:
            stop_target(self.processes.pop(fault.spec))

    def stop_all(self) -> None:
        """Stop every babbler still running."""
        for process in self.processes.values():
            stop_target(process)
        self.processes.clear()
