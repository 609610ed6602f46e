"""Start and stop the DSP target as a child process of ``run``.

The child gets ``PR_SET_PDEATHSIG = SIGTERM`` (Linux), so it stops even when the
host is killed with SIGKILL and cannot clean up: no orphan is left behind.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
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
    """Starts and stops babbling-node processes (the wall clock's babble fault).

    :meth:`prepare` starts a run's babblers before its loop, each with its bus open and
    waiting (``host.babbler --on-go``), so that a fault's start only tells it to go: the
    flood begins at the window's start, not a Python start-up later (which took up to
    ~1.5 s of a 1.7 s window on a loaded 2-core machine). A fault that was not prepared, or
    whose babbler did not get ready, starts its process at the window's start.
    """

    def __init__(self, bus_spec: str, ready_timeout_s: float = 30.0) -> None:
        self.bus_spec = bus_spec
        self.ready_timeout_s = ready_timeout_s
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self._waiting: dict[str, subprocess.Popen[bytes]] = {}

    def prepare(self, faults: Sequence[Babble]) -> None:
        """Start a waiting babbler for each fault; return once all are ready (or timed out)."""
        for fault in faults:
            if fault.spec not in self._waiting:  # the same fault twice: one process
                self._waiting[fault.spec] = self._spawn(fault, ["--on-go"], subprocess.PIPE)
        deadline = time.monotonic() + self.ready_timeout_s
        for spec, process in list(self._waiting.items()):
            if not _ready_line(process, deadline):
                stop_target(self._waiting.pop(spec))

    @property
    def prepared(self) -> tuple[str, ...]:
        """Specs of the faults whose babbler is up and waiting for its window."""
        return tuple(self._waiting)

    def __call__(self, fault: Babble, start: bool) -> None:
        if start:
            waiting = self._waiting.pop(fault.spec, None)
            self.processes[fault.spec] = (self._spawn(fault, [], subprocess.DEVNULL)
                                          if waiting is None else _go(waiting))
        elif fault.spec in self.processes:
            stop_target(self.processes.pop(fault.spec))

    def _spawn(self, fault: Babble, extra: list[str], pipes: int) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "dualarm_hil.host.babbler", "--bus", self.bus_spec,
             "--rate", repr(fault.rate_hz), "--id", str(fault.can_id),
             "--len", str(fault.length), *extra],
            stdin=pipes, stdout=pipes, stderr=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )

    def stop_all(self) -> list[int | None]:
        """Stop every babbler, running or still waiting; their exit codes (negative: killed)."""
        codes = [stop_target(process)
                 for process in [*self.processes.values(), *self._waiting.values()]]
        self.processes.clear()
        self._waiting.clear()
        return codes


def _ready_line(process: subprocess.Popen[bytes], deadline: float) -> bool:
    """Wait (until ``deadline``, monotonic s) for a waiting babbler's ready line."""
    from dualarm_hil.host.babbler import READY_LINE

    assert process.stdout is not None
    left_s = deadline - time.monotonic()
    if left_s <= 0 or not select.select([process.stdout], [], [], left_s)[0]:
        return False
    return process.stdout.readline().decode(errors="replace").strip() == READY_LINE


def _go(process: subprocess.Popen[bytes]) -> subprocess.Popen[bytes]:
    """Tell a waiting babbler to start; it reads nothing more."""
    assert process.stdin is not None
    with contextlib.suppress(OSError):  # it died meanwhile: the run goes on without it
        process.stdin.write(b"go\n")
        process.stdin.close()
    return process
