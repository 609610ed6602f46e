"""One benchmark run of the product, in a fresh process: ``python -m bench.runner SPEC.json``.

The run is :func:`host.run.execute_run` as ``dualarm-hil run`` does it (the target started
as its child, uvcan, logging on), with instruments that do not change what it does:

* every ``Host.run_tick`` is timed (``perf_counter_ns`` around the call: ~0.3 µs);
* lock-step: the critical path's two halves per tick (:class:`PathStamps`);
* the target's CPU time over the loop and its peak RSS (VmHWM) are read from ``/proc`` at
  the first and the last tick (the target is this process's child);
* the host's peak RSS is this process's ``ru_maxrss`` (a fresh process: only the run);
* optionally cProfile of the host (this process) and of the target (its command line is
  prefixed with ``-m cProfile -o FILE``; it writes the file when SIGTERM stops it).

SPEC keys: ``scenario``, ``overrides`` (RunConfig keys), ``out`` (run directory), ``result``
(where this JSON goes), ``profile_dir`` (optional), ``gc_freeze`` (optional: freeze and
disable the host's collector around the run — the measured effect of a proposal),
``target_path`` (optional: a directory put first on the target's sys.path, e.g. a copy of
older sources, for an A/B of target versions under the same host), ``source_dir``
(optional: the tree host and target run from — its packages come first on sys.path — for an
A/B of a patched copy of the sources), ``realtime_priority`` (optional: SCHED_FIFO for the
host when permitted; the target inherits it — the measured effect of a proposal),
``host_cpus`` (optional: the host's CPU affinity), ``target_scheduling`` (optional:
{"priority", "cpus"} given to the target's TargetConfig through a launcher), ``env``
(optional: extra environment of host and target, e.g. ``DUALARM_UVCAN_POLL=1``).
"""

from __future__ import annotations

import cProfile
import gc
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` from /proc (None when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_S


def proc_hwm_kib(pid: int) -> int | None:
    """Peak resident set (VmHWM, KiB) of ``pid`` (None when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class PathStamps:
    """Lock-step critical path, from stamps per tick (``perf_counter``, ~0.2 µs a tick):
    when the period's frames are out (after ``Host.deliver_until``) and when its replies are
    in (``Host._resolve_pair``), and how long the host's own work while it waits
    (``Host.use_wait``) takes. The host's path is replies(k) → frames(k+1) out; the
    target's side is frames(k) out → replies(k) in (the target's work, the transport, and
    whatever the host does first)."""

    def __init__(self) -> None:
        self.out_s: dict[int, float] = {}
        self.in_s: dict[int, float] = {}
        self.wait_work_s: list[float] = []

    def install(self) -> None:
        from dualarm_hil.host.hostloop import Host

        stamps = self
        deliver, resolve, use_wait = Host.deliver_until, Host._resolve_pair, Host.use_wait

        def deliver_until(host: Any, limit_s: float) -> None:
            deliver(host, limit_s)
            stamps.out_s[host.tick] = time.perf_counter()

        def resolve_pair(host: Any, *args: Any) -> None:
            stamps.in_s.setdefault(host.tick, time.perf_counter())
            resolve(host, *args)

        def timed_use_wait(host: Any, model: Any) -> None:
            started = time.perf_counter()
            use_wait(host, model)
            stamps.wait_work_s.append(time.perf_counter() - started)

        Host.deliver_until = deliver_until  # type: ignore[method-assign]
        Host.use_wait = timed_use_wait  # type: ignore[method-assign]
        Host._resolve_pair = resolve_pair  # type: ignore[method-assign]

    def result(self) -> dict[str, float | None]:
        """Medians in µs (None without paired ticks)."""
        target = [self.in_s[k] - self.out_s[k] for k in self.in_s if k in self.out_s]
        host = [self.out_s[k + 1] - self.in_s[k] for k in self.in_s if k + 1 in self.out_s]
        return {"target_side_us_p50": _median_us(target), "host_path_us_p50": _median_us(host),
                "host_wait_work_us_p50": _median_us(self.wait_work_s)}


def _median_us(values_s: list[float]) -> float | None:
    from bench.report import median

    return median(values_s) * 1e6 if values_s else None


def child_pids() -> list[int]:
    """PIDs of this process's children (the target), from /proc."""
    pids: list[int] = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            pids += [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            continue
    return pids


class TickTimer:
    """Wraps ``Host.run_tick``: per-tick wall time and the target's CPU over the loop."""

    def __init__(self, ticks: int) -> None:
        self.ticks = ticks
        self.durations_ns: list[int] = []
        self.loop_start_ns = 0
        self.loop_end_ns = 0
        self.host_cpu_start_s = 0.0
        self.host_cpu_end_s = 0.0
        self.target_pid: int | None = None
        self.target_cpu_start_s: float | None = None
        self.target_cpu_end_s: float | None = None
        self.target_hwm_kib: int | None = None

    def install(self) -> None:
        from dualarm_hil.host.hostloop import Host

        original = Host.run_tick
        timer = self

        def run_tick(host: Any) -> Any:
            if not timer.durations_ns:
                timer._first()
            start = time.perf_counter_ns()
            record = original(host)
            end = time.perf_counter_ns()
            timer.durations_ns.append(end - start)
            timer.loop_end_ns = end
            if len(timer.durations_ns) == timer.ticks:
                timer._last()
            return record

        Host.run_tick = run_tick  # type: ignore[method-assign,assignment]

    def _first(self) -> None:
        self.loop_start_ns = time.perf_counter_ns()
        self.host_cpu_start_s = time.process_time()
        pids = child_pids()
        self.target_pid = pids[0] if pids else None
        if self.target_pid is not None:
            self.target_cpu_start_s = proc_cpu_s(self.target_pid)

    def _last(self) -> None:
        self.host_cpu_end_s = time.process_time()
        if self.target_pid is not None:
            self.target_cpu_end_s = proc_cpu_s(self.target_pid)
            self.target_hwm_kib = proc_hwm_kib(self.target_pid)

    def result(self) -> dict[str, Any]:
        ticks = len(self.durations_ns)
        loop_s = (self.loop_end_ns - self.loop_start_ns) / 1e9 if ticks else 0.0
        target_cpu = None
        if self.target_cpu_start_s is not None and self.target_cpu_end_s is not None:
            target_cpu = self.target_cpu_end_s - self.target_cpu_start_s
        ordered = sorted(self.durations_ns)
        return {
            "ticks_timed": ticks,
            "loop_s": loop_s,
            "tick_us_mean": loop_s / ticks * 1e6 if ticks else None,
            "tick_us_p50": ordered[ticks // 2] / 1e3 if ticks else None,
            "tick_us_p99": ordered[min(ticks - 1, int(ticks * 0.99))] / 1e3 if ticks else None,
            "host_cpu_us_per_tick": (self.host_cpu_end_s - self.host_cpu_start_s) / ticks * 1e6
            if ticks else None,
            "target_cpu_us_per_tick": target_cpu / ticks * 1e6
            if ticks and target_cpu is not None else None,
            "target_hwm_kib": self.target_hwm_kib,
        }


_LAUNCHER = """import sys
sys.path.insert(0, {path!r})
{scheduling}
from dualarm_hil.common.click_main import run_click_main
from dualarm_hil.dsp_target.commands import target
run_click_main(target, sys.argv[1:], prog_name="dualarm-hil target")
"""
#: How the host starts its target (host.target_proc.target_command), after the Python.
_TARGET_MODULE = ["-m", "dualarm_hil.dsp_target"]

#: Gives the target's TargetConfig other scheduling defaults (``dualarm-hil target`` has no
#: option for them yet): the measured effect of a proposal.
_SCHEDULING = """import dataclasses
import dualarm_hil.dsp_target.target as _target


@dataclasses.dataclass(frozen=True)
class _Scheduled(_target.TargetConfig):
    realtime_priority: int = {priority!r}
    cpus: tuple = {cpus!r}


_target.TargetConfig = _Scheduled
"""


def _wrap_target(profile_path: Path | None, target_path: str | None, workdir: Path,
                 scheduling: dict[str, Any] | None = None) -> None:
    """Prefix the target's command line with cProfile and/or run it through a launcher:
    from ``target_path`` (a copy of the sources first on sys.path: an A/B of target
    versions) and/or with ``scheduling`` ({"priority": 1..99, "cpus": [...]})."""
    import dualarm_hil.host.target_proc as target_proc

    command = target_proc.target_command

    def wrapped(options: Any) -> list[str]:
        line = command(options)
        head, rest = [line[0]], line[1:]
        if target_path or scheduling:
            if rest[:2] != _TARGET_MODULE:
                raise RuntimeError(f"unexpected target command line {line}")
            launcher = workdir / "target_launcher.py"
            extra = _SCHEDULING.format(priority=int(scheduling.get("priority", 0)),
                                       cpus=tuple(scheduling.get("cpus", ()))) \
                if scheduling else ""
            launcher.write_text(_LAUNCHER.format(path=target_path or str(Path.cwd()),
                                                 scheduling=extra))
            rest = [str(launcher), *rest[2:]]
        if profile_path is not None:
            head += ["-m", "cProfile", "-o", str(profile_path)]
        return head + rest

    target_proc.target_command = wrapped


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """Execute the run of ``spec``; the figures (see the module docstring)."""
    from dualarm_hil.host.config import build_config
    from dualarm_hil.host.run import execute_run

    config = build_config(spec.get("scenario", "paper-joint-4kg"), spec.get("overrides", {}))
    timer = TickTimer(config.ticks)
    timer.install()
    stamps = PathStamps()
    stamps.install()
    profile_dir = Path(spec["profile_dir"]) if spec.get("profile_dir") else None
    profiler = None
    if profile_dir is not None:
        profile_dir.mkdir(parents=True, exist_ok=True)
        profiler = cProfile.Profile()
    if profile_dir is not None or spec.get("target_path") or spec.get("target_scheduling"):
        _wrap_target(profile_dir / "target.prof" if profile_dir else None,
                     spec.get("target_path"), Path(spec["result"]).parent,
                     spec.get("target_scheduling"))
    if spec.get("realtime_priority") or spec.get("host_cpus"):  # the target inherits them
        from dualarm_hil.common.scheduling import apply_scheduling

        for note in apply_scheduling(int(spec.get("realtime_priority", 0)),
                                     tuple(spec.get("host_cpus", ()))):
            print(f"bench.runner: {note}", file=sys.stderr, flush=True)
    if spec.get("gc_freeze"):
        gc.collect()
        gc.freeze()
        gc.disable()
    started = time.perf_counter()
    if profiler is not None:
        profiler.enable()
    result = execute_run(config, out=Path(spec["out"]), progress=False, plot=False)
    if profiler is not None and profile_dir is not None:
        profiler.disable()
        profiler.dump_stats(str(profile_dir / "host.prof"))
    wall_s = time.perf_counter() - started
    summary = result.summary
    figures = timer.result()
    figures.update(stamps.result() if config.clock == "virtual" else {})
    figures.update(
        exit_code=result.exit_code,
        run_dir=str(result.run_dir),
        wall_s=wall_s,
        summary={k: summary.get(k) for k in (
            "ticks", "sim_time_s", "wall_time_s", "real_time_factor", "late_commands",
            "missing_commands", "safe_state", "exit_reason", "dsp_cycles_max",
            "dsp_budget_fraction_max", "period_s", "clock")},
        host_maxrss_kib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        children_maxrss_kib=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
    )
    return figures


def main() -> None:
    spec = json.loads(Path(sys.argv[1]).read_text())
    figures = run(spec)
    Path(spec["result"]).write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()


# ----------------------------------------------------------------------------- parent side
class Launched:
    """A runner child started by :func:`launch`; :meth:`wait` returns its figures."""

    def __init__(self, spec: dict[str, Any], workdir: Path) -> None:
        import subprocess

        workdir.mkdir(parents=True, exist_ok=True)
        self.spec = dict(spec, result=str(workdir / "result.json"),
                         out=str(spec.get("out") or workdir / "run"))
        self.spec_path = workdir / "spec.json"
        self.spec_path.write_text(json.dumps(self.spec))
        self.log_path = workdir / "runner.log"
        source_dir = spec.get("source_dir") or Path(__file__).resolve().parent.parent
        env = {**os.environ, **spec.get("env", {})}
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "bench.runner", str(self.spec_path)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                cwd=source_dir, env=env,
            )

    def wait(self, timeout_s: float) -> dict[str, Any]:
        """The child's figures; a BenchError (with the log's tail) when it failed."""
        import subprocess

        from bench.report import BenchError

        try:
            code = self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise BenchError(f"run {self.spec_path.parent.name} exceeded {timeout_s:g} s") from None
        result = Path(self.spec["result"])
        if code != 0 or not result.exists():
            tail = self.log_path.read_text(errors="replace").strip().splitlines()[-3:]
            raise BenchError(f"run {self.spec_path.parent.name} failed (exit {code}): "
                             + " | ".join(tail))
        figures: dict[str, Any] = json.loads(result.read_text())
        return figures


def launch(spec: dict[str, Any], workdir: Path) -> Launched:
    """Start one run in a fresh process (see :func:`run` for ``spec``)."""
    return Launched(spec, workdir)
