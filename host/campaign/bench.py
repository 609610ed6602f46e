"""One bench run as a campaign task: runs on a Dask worker, in the worker's machine.

The task starts ``dualarm-hil run`` (host process, which starts its target process)
on a fresh userspace-vcan channel, lock-step unless the configuration says otherwise,
waits for it and returns its summary. The run is a child of the worker thread that
runs the task and dies with it (``PR_SET_PDEATHSIG``): a worker killed mid-task
leaves no bench behind, and Dask gives the task to another worker.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

STOP_GRACE_S = 10.0
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class BenchTask:
    """What a worker needs for one run: its key, configuration (TOML) and run directory.

    The run is ``dualarm-hil run --scenario RUN_DIR/scenario.toml`` on a fresh uvcan channel
    (``channel``, or a random one).
    """

    key: str
    config_toml: str
    run_dir: str
    gather: bool = False
    timeout_s: float = 900.0
    channel: str = ""

    def prepare(self, run_dir: Path) -> list[str]:
        """Write the run's scenario file; return its command line."""
        scenario = run_dir / "scenario.toml"
        scenario.write_text(self.config_toml)
        channel = self.channel or f"camp{uuid.uuid4().hex[:12]}"
        return [sys.executable, "-m", "dualarm_hil", "run", "--scenario", str(scenario),
                "--bus", f"uvcan:{channel}", "--out", str(run_dir), "--force", "--no-plot"]


@dataclass(frozen=True)
class CommandTask:
    """A task whose command line is given whole (the sweep's ``dualarm-hil run`` lines)."""

    key: str
    args: tuple[str, ...]
    run_dir: str
    gather: bool = False
    timeout_s: float = 900.0
    env: dict[str, str] = field(default_factory=dict)

    def prepare(self, run_dir: Path) -> list[str]:
        return list(self.args)


Task = BenchTask | CommandTask


@dataclass
class BenchResult:
    """What a worker sends back: exit code (None: never ended), reason and summary."""

    key: str
    exit_code: int | None
    reason: str
    summary: dict[str, Any] | None
    task_wall_time_s: float
    worker: str
    run_dir: str
    archive: bytes | None = None

    @property
    def interrupted(self) -> bool:
        """The run was stopped from outside (not a result: a resumed campaign runs it again)."""
        return self.exit_code == EXIT_INTERRUPTED


def run_bench(task: Task) -> BenchResult:
    """Run one bench in a fresh run directory and return its outcome (never raises for it)."""
    run_dir = _fresh_dir(Path(task.run_dir))
    args = task.prepare(run_dir)
    started_s = time.perf_counter()
    code = run_process(args, run_dir / "run.log", task.timeout_s)
    summary = read_summary(run_dir)
    reason = _reason(code, summary, run_dir, task.timeout_s)
    archive = zip_dir(run_dir) if task.gather else None
    return BenchResult(task.key, code, reason, summary, time.perf_counter() - started_s,
                       socket.gethostname(), str(run_dir), archive)


def _fresh_dir(wanted: Path) -> Path:
    """An empty run directory: the path asked for, or, on a worker where it cannot be made
    (another machine, another user), the same tail under this machine's temporary folder."""
    for run_dir in (wanted, Path(tempfile.gettempdir()) / "dualarm-hil-campaigns" /
                    Path(*wanted.parts[-3:])):
        if run_dir.exists():  # left by an attempt on a worker that was lost
            shutil.rmtree(run_dir, ignore_errors=True)
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        return run_dir
    raise OSError(f"cannot create a run directory for {wanted} on {socket.gethostname()}")


def run_process(args: Sequence[str], log_path: Path, timeout_s: float) -> int | None:
    """Run ``args`` with output to ``log_path``; None when it had to be stopped at the timeout."""
    with log_path.open("ab") as log:
        process = launch(args, log)
    with _RUNNING_LOCK:
        _RUNNING.add(process)
    try:
        return process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        stop_processes([process])
        return None
    except BaseException:  # the task is cancelled or the worker stops: take the run along
        stop_processes([process])
        raise
    finally:
        with _RUNNING_LOCK:
            _RUNNING.discard(process)


_RUNNING: set[subprocess.Popen[bytes]] = set()
_RUNNING_LOCK = threading.Lock()


def stop_running() -> None:
    """Stop every run this process started that is still going (a worker closing)."""
    with _RUNNING_LOCK:
        running = [p for p in _RUNNING if p.poll() is None]
    stop_processes(running)


class BenchReaper(WorkerPlugin):
    """Dask worker plugin: a worker that closes (cluster shut down, Ctrl-C of a LocalCluster
    campaign) first stops the runs it started and their detached descendants."""

    name = "dualarm-hil-bench-reaper"
    idempotent = True

    def setup(self, worker: Any) -> None:
        """Nothing to set up."""

    def teardown(self, worker: Any) -> None:
        stop_running()


def launch(args: Sequence[str], log: Any) -> subprocess.Popen[bytes]:
    """Start a run in its own session (Ctrl-C reaches the campaign only) tied to this thread."""
    from dualarm_hil.host.target_proc import _die_with_parent

    return subprocess.Popen(
        list(args), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )


def read_summary(run_dir: Path) -> dict[str, Any] | None:
    """summary.json of a run, None when absent or unreadable."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def _reason(code: int | None, summary: dict[str, Any] | None, run_dir: Path,
            timeout_s: float) -> str:
    if code is None:
        return f"timed out after {timeout_s:g} s"
    if summary is not None and summary.get("exit_reason") not in (None, "running"):
        return str(summary["exit_reason"])
    tail = _last_line(run_dir / "run.log")
    return f"exit {code}" + (f": {tail}" if tail else "")


def _last_line(path: Path) -> str:
    with contextlib.suppress(OSError):
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
        return lines[-1][-300:] if lines else ""
    return ""


def zip_dir(directory: Path) -> bytes:
    """The directory as zip bytes (to gather a run directory from a remote worker)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(directory.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(directory))
    return buffer.getvalue()


def unzip_into(archive: bytes, directory: Path) -> None:
    """Unpack a gathered run directory."""
    directory.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(io.BytesIO(archive)) as bundle:
        bundle.extractall(directory)


# --------------------------------------------------------------------------- stopping
def descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc; empty where it is unavailable)."""
    found: set[int] = set()
    stack = [pid]
    while stack:
        for task_dir in Path(f"/proc/{stack.pop()}/task").glob("*"):
            with contextlib.suppress(OSError, ValueError):
                children = {int(c) for c in (task_dir / "children").read_text().split()}
                stack.extend(children - found)
                found |= children
    return found


def _signal(pid: int, sig: signal.Signals, group: bool) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)


def stop_processes(processes: Sequence[subprocess.Popen[bytes]],
                   grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM each process group (``run`` then stops its target), wait, then SIGKILL what is left.

    The targets live in their own sessions, so their pids are collected from /proc first
    and killed too if still alive after the grace time.
    """
    tree = {p.pid: descendants(p.pid) for p in processes}
    for process in processes:
        _signal(process.pid, signal.SIGTERM, group=True)
    deadline = time.monotonic() + grace_s
    for process in processes:
        try:
            process.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            tree[process.pid] |= descendants(process.pid)
            _signal(process.pid, signal.SIGKILL, group=True)
            process.wait()
    for pids in tree.values():
        for pid in pids:
            _signal(pid, signal.SIGKILL, group=False)
