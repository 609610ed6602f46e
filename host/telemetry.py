"""Per-tick telemetry of a run: one CSV row per control period, written in chunks.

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

from dualarm_hil.paper.parameters import N_JOINTS

PER_JOINT = ("q_r", "q", "qd_r", "qd", "qd_est", "e", "cmd", "current")
SCALARS_AFTER = ("latency_s", "late", "missing", "dsp_cycles", "target_state", "safe")


def telemetry_columns(n_joints: int = N_JOINTS) -> list[str]:
    """Column names of telemetry.csv in order."""
    columns = ["tick", "t_s"]
    for name in PER_JOINT:
        columns += [f"{name}_{j}" for j in range(1, n_joints + 1)]
    return columns + list(SCALARS_AFTER)


class TelemetryWriter:
    """Telemetry rows into a preallocated chunk, formatted and written every ``flush_every``
    rows and on close (every stop path of a run closes it).

    The file is byte for byte what writing each row as it comes would give (``csv``'s
    ``\r\n`` rows of ``repr`` floats and ``str`` integers); a killed process loses at
    most the rows since the last flush. The newest ``hold_back_rows`` rows stay in memory
    until close, so that :meth:`amend` can still mark a command that arrived late. The
    scalars are :data:`SCALARS_AFTER`: the first (``latency_s``) a float, the others ints.
    """

    def __init__(self, path: Path, n_joints: int = N_JOINTS, flush_every: int = 256,
                 hold_back_rows: int = 0) -> None:
        if flush_every < 1 or hold_back_rows < 0:
            raise ValueError(f"flush_every must be >= 1 and hold_back_rows >= 0, got "
                             f"{flush_every}, {hold_back_rows}")
        self.path = path
        self.n_joints = n_joints
        self._file: IO[str] = path.open("w", newline="")
        csv.writer(self._file).writerow(telemetry_columns(n_joints))
        self._file.flush()
        self._flush_every = flush_every
        self._hold_back = hold_back_rows
        capacity = flush_every + hold_back_rows
        width = len(PER_JOINT) * n_joints
        self._floats = np.empty((capacity, 2 + width))  # t_s, per joint, latency_s
        self._ints = np.empty((capacity, len(SCALARS_AFTER)), dtype=np.int64)  # tick, flags
        self._per_joint_end = 1 + width
        self._buffered = 0
        self.rows = 0

    def write(self, tick: int, t_s: float, per_joint: Sequence[NDArray[np.float64]],
              scalars: Sequence[float]) -> None:
        """One row: ``per_joint`` arrays in :data:`PER_JOINT` order, then the scalars."""
        i = self._buffered
        floats = self._floats[i]
        floats[0] = t_s
        np.concatenate(per_joint, out=floats[1:self._per_joint_end])
        floats[-1] = scalars[0]
        ints = self._ints[i]
        ints[0] = tick
        ints[1:] = scalars[1:]
        self._buffered = i + 1
        self.rows += 1
        if self._buffered == len(self._ints):
            self._write_rows(self._flush_every)

    def amend(self, tick: int, latency_s: float, late: int, missing: int) -> bool:
        """Set latency, late and missing of the row of ``tick`` if it is still held (the
        last ``hold_back_rows`` rows always are); False if it is gone or unknown."""
        index = self._held_index(tick)
        if index is None:
            return False
        self._floats[index, -1] = latency_s
        self._ints[index, 1], self._ints[index, 2] = late, missing
        return True

    def amend_cycles(self, tick: int, dsp_cycles: int) -> bool:
        """Set the DSP cycles of the row of ``tick`` if it is still held (its STATUS came
        late); False if it is gone or unknown."""
        index = self._held_index(tick)
        if index is None:
            return False
        self._ints[index, SCALARS_AFTER.index("dsp_cycles")] = dsp_cycles
        return True

    def _held_index(self, tick: int) -> int | None:
        """Where the row of ``tick`` is in the buffer (None: written or unknown)."""
        if not self._buffered:
            return None
        index = tick - int(self._ints[0, 0])
        if not 0 <= index < self._buffered or self._ints[index, 0] != tick:
            return None
        return index

    def flush(self) -> None:
        """Format every buffered row and write it to disk."""
        self._write_rows(self._buffered)

    def flush_if_due(self, headroom_rows: int) -> None:
        """Write the rows beyond the held-back ones now if the chunk would fill within
        ``headroom_rows`` rows (lets a caller format them while it waits anyway); the file
        is the same as when the chunk is written at the row that fills it."""
        beyond = self._buffered - self._hold_back
        if beyond > 0 and self._buffered + headroom_rows >= len(self._ints):
            self._write_rows(beyond)

    def flush_some(self, max_rows: int) -> int:
        """Write up to ``max_rows`` of the oldest rows beyond the held-back ones (a caller
        with a little idle time spreads the formatting over periods); the rows written."""
        count = min(max_rows, self._buffered - self._hold_back)
        if count > 0:
            self._write_rows(count)
        return max(count, 0)

    def _write_rows(self, count: int) -> None:
        """Write the oldest ``count`` buffered rows; keep the rest (the held-back rows)."""
        if count and not self._file.closed:
            floats = self._floats[:count].tolist()
            ints = self._ints[:count].tolist()
            lines = [f"{i[0]},{','.join(map(repr, f))},{','.join(map(str, i[1:]))}\r\n"
                     for f, i in zip(floats, ints, strict=True)]
            self._file.write("".join(lines))
            self._file.flush()
        kept = self._buffered - count
        if kept > 0:
            self._floats[:kept] = self._floats[count:self._buffered]
            self._ints[:kept] = self._ints[count:self._buffered]
        self._buffered = max(kept, 0)

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._file.closed:
            self.flush()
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
