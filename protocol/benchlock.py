"""One bench per channel: the host and the target each hold a lock on their channel.

A second host (or target) opening a channel whose host (or target) is running is refused
with the channel's name and a hint; ``--bus auto`` moves to the next free channel instead
and says which. The locks are ``flock`` locks on files in the user's uvcan directory
(:func:`protocol.uvcan.socket_root`)::

    <root>/benches/<interface>-<channel>.<role>.lock     (holds the holder's pid)

so a killed process never leaves a channel locked, and bus tools (``can.logger``,
``can.viewer``, the fault layer's babbling nodes, an attacker) are not benches: they open
the channel freely, and what they send is caught by the run's integrity checks. Kernel
vcan interfaces are shared by all users; the locks are per user, as uvcan channels are.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import os
import re
from collections.abc import Iterable
from pathlib import Path

from dualarm_hil.protocol.bus import AUTO, BusError, BusSpec, resolve_interface
from dualarm_hil.protocol.uvcan import socket_root

ROLES = ("host", "target")
#: How many further channel names ``auto`` tries after a busy one.
AUTO_CHANNELS = 64
_TRAILING_NUMBER = re.compile(r"(\d+)$")


class ChannelBusyError(BusError):
    """The channel already has an active bench (the message names it and gives a hint)."""


@dataclasses.dataclass
class ChannelClaim:
    """A held lock of one role on one channel; :meth:`release` (or ``with``) lets it go."""

    spec: BusSpec
    role: str
    path: Path
    _fd: int | None

    def release(self) -> None:
        """Unlock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> ChannelClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_path(spec: BusSpec, role: str, base_dir: str | os.PathLike[str] | None = None) -> Path:
    """The lock file of ``role`` on ``spec``'s channel (its directory created, mode 0700)."""
    if role not in ROLES:
        raise ValueError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    directory = socket_root(base_dir) / "benches"
    with contextlib.suppress(FileExistsError):
        directory.mkdir(mode=0o700)
    return directory / f"{resolve_interface(spec)}-{spec.channel}.{role}.lock"


def _try_lock(path: Path) -> int | None:
    """An open, exclusively locked descriptor of ``path``, or None when another holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        os.close(fd)
        if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return None
        raise
    return fd


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError, ValueError):
        return f"pid {int(path.read_text().strip())}"
    return "another process"


def _busy_error(spec: BusSpec, role: str, path: Path) -> ChannelBusyError:
    return ChannelBusyError(
        f"channel {spec.channel} already has an active bench ({role} {_holder(path)}); "
        f"use another channel (--bus uvcan:OTHER; `run` and `host` also take --bus auto)")


def claim(spec: BusSpec, role: str, also_free: Iterable[str] = (),
          base_dir: str | os.PathLike[str] | None = None) -> ChannelClaim:
    """Lock ``role`` on ``spec``'s channel; ChannelBusyError if it is held, or if one of
    ``also_free`` is (a ``run`` needs the target's place free for the target it starts)."""
    path = lock_path(spec, role, base_dir)
    fd = _try_lock(path)
    if fd is None:
        raise _busy_error(spec, role, path)
    for other in also_free:
        other_path = lock_path(spec, other, base_dir)
        other_fd = _try_lock(other_path)
        if other_fd is None:
            os.close(fd)
            raise _busy_error(spec, other, other_path)
        os.close(other_fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return ChannelClaim(spec, role, path, fd)


def candidate_channels(channel: str, count: int = AUTO_CHANNELS) -> list[str]:
    """``channel`` and the next ``count`` names: vcan0 → vcan1, vcan2 …; bench → bench1 …"""
    match = _TRAILING_NUMBER.search(channel)
    stem, first = (channel[:match.start()], int(match.group(1)) + 1) if match else (channel, 1)
    return [channel, *(f"{stem}{number}" for number in range(first, first + count))]


def claim_free(spec: BusSpec, role: str, also_free: Iterable[str] = (),
               base_dir: str | os.PathLike[str] | None = None) -> ChannelClaim:
    """:func:`claim` on ``spec``; for ``auto`` the first free channel of
    :func:`candidate_channels` (the claim's ``spec`` says which)."""
    if spec.interface != AUTO:
        return claim(spec, role, also_free, base_dir)
    also = tuple(also_free)
    first_error: ChannelBusyError | None = None
    for channel in candidate_channels(spec.channel):
        try:
            return claim(dataclasses.replace(spec, channel=channel), role, also, base_dir)
        except ChannelBusyError as error:
            first_error = first_error or error
    assert first_error is not None
    raise first_error
