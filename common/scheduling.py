"""Real-time scheduling of a loop process (host or target): CPU affinity, SCHED_FIFO and
locked memory where permitted, each measure reported in one line.

Shared by both processes (the host must not import the target's package, nor the target
the host's).
"""

from __future__ import annotations

import os
from collections.abc import Sequence


def apply_scheduling(priority: int, cpus: Sequence[int]) -> list[str]:
    """Pin this process to ``cpus`` and give it SCHED_FIFO ``priority`` where permitted;
    one line per measure saying what was done or why not (nothing for 0 and ())."""
    notes = []
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            notes.append(f"pinned to CPU {', '.join(map(str, cpus))}")
        except (OSError, ValueError, AttributeError) as error:
            notes.append(f"CPU affinity {list(cpus)} not applied ({error}); running on any CPU")
    if priority:
        notes.append(_lock_memory())
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            notes.append(f"real-time priority SCHED_FIFO {priority}")
        except PermissionError:
            notes.append(f"real-time priority SCHED_FIFO {priority} not permitted (needs root, "
                         "CAP_SYS_NICE or an rtprio limit); running at normal priority")
        except (OSError, AttributeError) as error:
            notes.append(f"real-time priority SCHED_FIFO {priority} not available ({error}); "
                         "running at normal priority")
    return notes


MCL_CURRENT, MCL_FUTURE = 1, 2


def _lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE) where permitted (no page faults in the loop)."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            return "memory locked (mlockall)"
        return (f"memory lock not permitted ({os.strerror(ctypes.get_errno())}; needs "
                "CAP_IPC_LOCK or a memlock limit); pages may fault in the loop")
    except (OSError, AttributeError) as error:
        return f"memory lock not available ({error})"
