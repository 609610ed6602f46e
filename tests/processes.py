"""Process helpers shared by the tests that check for orphans (Linux /proc)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from pathlib import Path


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def children(pid: int) -> list[int]:
    """PIDs of the direct children of ``pid``."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def survivors(pids: Iterable[int], timeout_s: float) -> list[int]:
    """The ``pids`` still alive after waiting up to ``timeout_s`` for all of them to end."""
    waiting = list(pids)
    deadline = time.monotonic() + timeout_s
    while any(alive(pid) for pid in waiting) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [pid for pid in waiting if alive(pid)]
