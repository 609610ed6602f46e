"""HIL tests in a few lines: run the real bench (target and host processes over a real
bus) and get its summary and telemetry back.

As a library::

    from dualarm_hil.tools.hil import run_scenario

    run = run_scenario("paper-joint-4kg", duration=2, faults=["latency=1ms,dir=both"])
    assert run.exit_code == 0
    assert max(run.summary["rms_position_error_rad"]) < 0.05

As a pytest plugin (installed with the project, entry point ``pytest11``): the ``hil``
fixture is ``run_scenario`` with the run directory under the test's ``tmp_path``,
and the markers ``hil`` and ``slow`` are registered::

    @pytest.mark.hil
    def test_my_controller_survives_jitter(hil):
        run = hil("paper-joint-4kg", duration=2, faults=["jitter=normal:0:0.3ms"])
        assert run.summary["safe_state"] is None

Every run gets its own userspace-vcan channel unless ``bus`` is given, so runs and
tests can go in parallel.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.host.config import config_argv, key_of
from dualarm_hil.host.telemetry import Telemetry

_counter = itertools.count()


@dataclass
class HilRun:
    """A finished run: exit code, summary.json, telemetry.csv and the console output."""

    run_dir: Path
    exit_code: int
    summary: dict[str, Any]
    stdout: str
    stderr: str

    @property
    def telemetry(self) -> Telemetry:
        """telemetry.csv, read on first use."""
        if not hasattr(self, "_telemetry"):
            self._telemetry = Telemetry(self.run_dir / "telemetry.csv")
        return self._telemetry

    def abs_error_rad(self, start_s: float = 0.0, end_s: float = float("inf")) -> NDArray[
            np.float64]:
        """|q_r − q| (ticks × joints) for start ≤ t < end."""
        t = self.telemetry.column("t_s")
        rows = (t >= start_s) & (t < end_s)
        return np.abs(self.telemetry.joints("e")[rows])

    def rms_error_rad(self, start_s: float = 0.0, end_s: float = float("inf")) -> NDArray[
            np.float64]:
        """RMS position error per joint over [start, end)."""
        error = self.abs_error_rad(start_s, end_s)
        return np.sqrt(np.mean(error**2, axis=0))


def run_scenario(scenario: str = "paper-joint-4kg", *, out: Path | None = None,
                 faults: Iterable[str] = (), bus: str | None = None, plot: bool = False,
                 timeout_s: float = 900.0, **options: Any) -> HilRun:
    """Run ``dualarm-hil run`` with ``options`` and return its results.

    ``options`` are run-configuration keys or their option names (``duration=2`` or
    ``duration_s=2`` → ``--duration 2.0``, ``recover=True`` → ``--recover``,
    ``payload=(4, 6)`` → ``--payload 4.0,6.0``), serialized by
    :func:`host.config.config_argv`."""
    if out is None:
        out = Path("runs") / f"hil-{uuid.uuid4().hex[:8]}"
    channel = bus or f"uvcan:hil{uuid.uuid4().hex[:10]}"
    args = [sys.executable, "-m", "dualarm_hil", "run", "--scenario", scenario, "--bus", channel,
            "--out", str(out), "--json", "--plot" if plot else "--no-plot"]
    args += config_argv({"faults": list(faults),
                         **{key_of(name): value for name, value in options.items()}})
    done = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s,
                          stdin=subprocess.DEVNULL)
    summary_path = out / "summary.json"
    if not summary_path.is_file():
        raise RuntimeError(f"the run left no summary.json (exit {done.returncode}): "
                           f"{done.stderr.strip()[-2000:]}")
    summary = json.loads(summary_path.read_text())
    return HilRun(out, done.returncode, summary, done.stdout, done.stderr)


HilRunner = Callable[..., HilRun]


def make_runner(base_dir: Path) -> HilRunner:
    """``run_scenario`` with each run directory under ``base_dir``."""
    def run(scenario: str = "paper-joint-4kg", **kwargs: Any) -> HilRun:
        kwargs.setdefault("out", base_dir / f"run{next(_counter)}")
        return run_scenario(scenario, **kwargs)

    return run
