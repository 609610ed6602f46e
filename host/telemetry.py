"""Per-tick telemetry of a run: one CSV row per control period, written as it goes.

| column            | unit  | meaning                                              |
|-------------------|-------|------------------------------------------------------|
| tick              | 1     | control period index k                               |
| t_s               | s     | simulated time t_k of the tick                       |
| q_r_j / q_j       | rad   | reference / true position of joint j (1..8)          |
| qd_r_j / qd_j     | rad/s | reference / true velocity                            |
| qd_est_j          | rad/s | velocity from resolver counts (count difference / Ts)|
| e_j               | rad   | position error q_r − q                               |
| cmd_j             | A or 1| command applied at the end of the period (current or duty) |
| current_j         | A     | motor current at the end of the period               |
| latency_s         | s     | command arrival time − t_k (NaN when missing)        |
| late, missing     | 0/1   | the command came after the next SYNC / never         |
| dsp_cycles        | 1     | modelled DSP cycles reported in STATUS               |
| target_state      | 1     | target state code from STATUS (−1 when unknown)      |
| safe              | 0/1   | host in the safe state (drives off, brakes on)       |
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from dualarm_hil.protocol.parameters import N_JOINTS

PER_JOINT = ("q_r", "q", "qd_r", "qd", "qd_est", "e", "cmd", "current")
SCALARS_AFTER = ("latency_s", "late", "missing", "dsp_cycles", "target_state", "safe")


def telemetry_columns(n_joints: int = N_JOINTS) -> list[str]:
    """Column names of telemetry.csv in order."""
    columns = ["tick", "t_s"]
    for name in PER_JOINT:
        columns += [f"{name}_{j}" for j in range(1, n_joints + 1)]
    return columns + list(SCALARS_AFTER)


class TelemetryWriter:
    """Streams telemetry rows to CSV; flushes every ``flush_every`` rows and on close."""

    def __init__(self, path: Path, n_joints: int = N_JOINTS, flush_every: int = 100) -> None:
        self.path = path
        self.n_joints = n_joints
        self._file: IO[str] = path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(telemetry_columns(n_joints))
        self._flush_every = flush_every
        self.rows = 0

    def write(self, tick: int, t_s: float, per_joint: Sequence[NDArray[np.float64]],
              scalars: Sequence[float]) -> None:
        """One row: ``per_joint`` arrays in :data:`PER_JOINT` order, then the scalars."""
        # the bytes csv.writer wrote from [tick, repr(t), repr(v) ...], in one join
        values = np.concatenate(per_joint).astype(float).tolist()
        tail = ",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in scalars)
        self._file.write(f"{tick},{float(t_s)!r},{','.join(map(repr, values))},{tail}\r\n")
        self.rows += 1
        if self.rows % self._flush_every == 0:
            self._file.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Telemetry:
    """A telemetry.csv read back: columns by name, per-joint matrices (ticks × joints)."""

    def __init__(self, path: Path) -> None:
        with path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader)
            rows = [row for row in reader if len(row) == len(header)]
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
        self.columns = {name: data[:, i] for i, name in enumerate(header)}
        self.n_joints = sum(1 for name in header if name.startswith("q_r_"))

    def __len__(self) -> int:
        return len(self.columns["tick"])

    def column(self, name: str) -> NDArray[np.float64]:
        """One column by name."""
        return self.columns[name]

    def joints(self, name: str) -> NDArray[np.float64]:
        """ticks × joints matrix of a per-joint quantity (``q``, ``e``, ...)."""
        return np.column_stack([self.columns[f"{name}_{j}"] for j in range(1, self.n_joints + 1)])


def rms(values: NDArray[np.float64], axis: int = 0) -> NDArray[np.float64]:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(values), axis=axis))
