"""Userspace virtual CAN bus: python-can interface ``uvcan`` over Unix datagram sockets.

For machines whose kernel has no AF_CAN (containers, macOS, the development VMs). No broker:
every open bus binds one Unix datagram socket in a per-user, mode-0700 directory, one
sub-directory per channel::

    <base>/dualarm-uvcan-<uid>/<channel>/<pid>-<random>.sock

``<base>`` is ``$DUALARM_UVCAN_DIR`` if set, else ``$XDG_RUNTIME_DIR`` if it is a writable
directory, else :func:`tempfile.gettempdir`. ``send()`` writes the frame to every other socket
of the channel (one connected socket per peer, so a peer's death or full queue is seen at once).
The peer listing is cached: a bus that opens or closes bumps a counter in the channel's
memory-mapped ``.generation`` file, and a sender re-lists the directory only when that counter
changed (one memory read per frame, no syscall), or after ``RELIST_INTERVAL_S``.

Wire format of one datagram (little endian), :data:`WIRE_HEADER` then the data bytes:

=====  ======  ===============================================================
bytes  field   meaning
=====  ======  ===============================================================
1      magic   :data:`WIRE_MAGIC` (format version)
1      flags   :data:`FLAG_EXTENDED` ... :data:`FLAG_OWN_ECHO`
1      dlc     python-can ``dlc``: data length in bytes (requested length if RTR)
1      —       reserved, 0
4      id      arbitration ID (error class bits for error frames)
8      time_s  sender's ``time.time()`` in s
0..64  data    payload; an FD payload is zero-padded to the next valid FD length
=====  ======  ===============================================================

Semantics, as python-can's socketcan:

* received messages carry the *receive* time (``time.time()`` right after the datagram is
  read) unless ``preserve_timestamps=True``; ``channel`` is the channel name; ``is_rx`` is
  False only for our own frames echoed with ``receive_own_messages=True``;
* a bus opened with ``fd=False`` refuses to send FD frames but delivers received ones (counted
  in ``rx_fd_on_classic``): socketcan would drop them, which left ``python -m can.viewer -i
  uvcan -c vcan0`` (no ``--fd``) showing nothing of this bench's all-FD traffic;
* lean path for the bench's own processes: :meth:`UserspaceVcanBus.batch` sends a period's
  frames to each peer as one datagram (records back to back; every uvcan receiver splits it,
  so external tools see each frame), ``recv`` returns the rest of a batch without a system
  call and reads without ``select`` while data is waiting; the opt-in polling mode
  (``poll=True`` or ``$DUALARM_UVCAN_POLL=1``) spins on the socket instead of blocking, for
  machines with a core per process (:func:`polling_advice` says when it would hurt); a
  spin budget (``spin_us=N``, :func:`set_spin`) spins up to N µs of each wait before it
  blocks: a reply that comes soon is taken without a wake-up (on the development VMs a
  blocked process's wake-up costs ~80 µs and more CPU than the spin), a long wait blocks as
  usual. It is off on a single core (the spinner would hold the core its peer needs);
* ``send()`` never blocks (its ``timeout`` is accepted and ignored). Linux caps a datagram
  socket's receive queue at ``net.unix.max_dgram_qlen`` (default 10) frames, so each peer has a
  bounded user-space transmit queue of ``tx_queue_frames`` frames (default 4096), flushed on
  every ``send()`` and ``recv()`` (a ``recv`` that waits also wakes when a peer drains); beyond
  it the frame is dropped for that peer and counted in ``tx_dropped_full``, as a controller's
  queue overflow. The queue rides out a receiver's scheduling stalls: at 6000 frames/s among
  3 processes on 2 cores under load 7, it reached 604 frames (10 datagrams without it lost
  12 % at 24000 frames/s on an idle machine). A process that only sends and then exits should
  call ``recv(0)`` until ``tx_queued_frames`` is 0 first;
* a socket file left by a killed process is removed (``stale_removed``), never an error;
* a malformed datagram is dropped and counted in ``rx_malformed``, never raised.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import fcntl
import logging
import mmap
import os
import re
import secrets
import select
import socket
import stat
import struct
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import can
from can.bus import BusState, CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters

LOG = logging.getLogger(__name__)

WIRE_HEADER = struct.Struct("<BBBBId")
WIRE_MAGIC = 0xC1
FLAG_EXTENDED = 0x01
FLAG_FD = 0x02
FLAG_BRS = 0x04
FLAG_ESI = 0x08
FLAG_ERROR = 0x10
FLAG_REMOTE = 0x20
FLAG_OWN_ECHO = 0x80
_KNOWN_FLAGS = 0xBF
MAX_CLASSIC_LEN = 8
MAX_FD_LEN = 64
MAX_DATAGRAM_BYTES = WIRE_HEADER.size + MAX_FD_LEN
#: Frames at most in one batched datagram (:meth:`UserspaceVcanBus.batch` splits longer ones).
MAX_BATCH_FRAMES = 32
# One byte more than the longest batch, so an oversized datagram is seen (and counted).
_RECV_BYTES = MAX_BATCH_FRAMES * MAX_DATAGRAM_BYTES + 1
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
# FD_PADDED_LEN[n]: smallest valid FD length >= n.
FD_PADDED_LEN = tuple(min(v for v in FD_LENGTHS if v >= n) for n in range(MAX_FD_LEN + 1))
_FD_LENGTH_SET = frozenset(FD_LENGTHS)

CHANNEL_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
SOCKET_SUFFIX = ".sock"
ENV_BASE_DIR = "DUALARM_UVCAN_DIR"
ENV_POLL = "DUALARM_UVCAN_POLL"
#: When set, the spin budget of every bus of the process in µs (wins over ``spin_us`` and
#: :func:`set_spin`: for A/B measurements, and machines where spinning hurts).
ENV_SPIN_US = "DUALARM_UVCAN_SPIN_US"
#: Cores the spin budget needs (one per spinning process: the bench's host and target).
SPIN_MIN_CORES = 2
#: The adaptive spin never shrinks below this (s).
SPIN_FLOOR_S = 20e-6
DEFAULT_TX_QUEUE_FRAMES = 4096
RCVBUF_BYTES = 1 << 18
SNDBUF_BYTES = 1 << 17
GENERATION_FILE = ".generation"
_GENERATION = struct.Struct("<Q")
# Safety net for changes made without bumping the generation (files removed by hand).
RELIST_INTERVAL_S = 1.0
_SUN_PATH_MAX = 104  # macOS; Linux allows 108
_FULL_ERRNOS = frozenset({errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS})
_STALE_ERRNOS = frozenset(
    {errno.ECONNREFUSED, errno.ENOENT, errno.ECONNRESET, errno.ENOTCONN, errno.EPIPE}
)
_DONTWAIT = socket.MSG_DONTWAIT
_FD_SETSIZE = 1024


class UvcanError(can.CanError):
    """Base class of the userspace vcan's errors."""


class UvcanConfigError(UvcanError, can.CanInitializationError, ValueError):
    """A bus argument is out of its allowed values."""


class UvcanChannelError(UvcanConfigError):
    """The channel name is not allowed."""


class UvcanDirectoryError(UvcanError, can.CanInitializationError):
    """The socket directory is unusable (owner, permissions, path length)."""


class UvcanFrameError(UvcanError, can.CanOperationError, ValueError):
    """A message cannot be sent as given (length, ID, FD on a classic bus)."""


class UvcanStateError(UvcanError, can.CanOperationError):
    """The bus is shut down or passive (listen-only)."""


def validate_channel(channel: object) -> str:
    """Return the channel name as a string, or raise :class:`UvcanChannelError`."""
    name = str(channel)
    if not CHANNEL_PATTERN.fullmatch(name):
        raise UvcanChannelError(
            f"uvcan channel {name!r}: allowed are 1-64 characters of A-Z a-z 0-9 _ . - "
            "not starting with '.' or '-'"
        )
    return name


def _base_dir(base_dir: str | os.PathLike[str] | None) -> Path:
    if base_dir is not None:
        return Path(base_dir)
    if env := os.environ.get(ENV_BASE_DIR):
        return Path(env)
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.path.isdir(xdg) and os.access(xdg, os.W_OK | os.X_OK):
        return Path(xdg)
    return Path(tempfile.gettempdir())


def _private_dir(path: Path) -> Path:
    """Create ``path`` with mode 0700 if missing; refuse one that others own or can enter."""
    with contextlib.suppress(FileExistsError):
        path.mkdir(mode=0o700)
    info = os.lstat(path)
    if not stat.S_ISDIR(info.st_mode):
        raise UvcanDirectoryError(f"uvcan directory {path} is not a directory (or is a symlink)")
    if info.st_uid != os.getuid():
        raise UvcanDirectoryError(f"uvcan directory {path} is owned by uid {info.st_uid}")
    if stat.S_IMODE(info.st_mode) != 0o700:
        os.chmod(path, 0o700)
    return path


def socket_root(base_dir: str | os.PathLike[str] | None = None) -> Path:
    """The per-user directory ``<base>/dualarm-uvcan-<uid>`` (created, mode 0700)."""
    base = _base_dir(base_dir)
    root = base / f"dualarm-uvcan-{os.getuid()}"
    try:
        base.mkdir(parents=True, exist_ok=True)
        return _private_dir(root)
    except OSError as exc:
        raise UvcanDirectoryError(
            f"uvcan directory {root}: {exc.strerror or exc}; set {ENV_BASE_DIR} to a writable "
            "directory"
        ) from exc


def channel_dir(channel: str, base_dir: str | os.PathLike[str] | None = None) -> Path:
    """The directory holding the sockets of one channel (created, mode 0700)."""
    name = validate_channel(channel)
    root = socket_root(base_dir)
    try:
        return _private_dir(root / name)
    except OSError as exc:
        raise UvcanDirectoryError(f"uvcan directory {root / name}: {exc}") from exc


def encode_frame(msg: can.Message, fd_enabled: bool, flags: int = 0) -> bytes:
    """Wire datagram of ``msg``; raise :class:`UvcanFrameError` if it is not a valid frame."""
    data = msg.data
    length = len(data)
    if msg.is_extended_id:
        flags |= FLAG_EXTENDED
    if msg.is_error_frame:
        flags |= FLAG_ERROR
    max_id = MAX_EXTENDED_ID if flags & (FLAG_EXTENDED | FLAG_ERROR) else MAX_STANDARD_ID
    if not 0 <= msg.arbitration_id <= max_id:
        raise UvcanFrameError(
            f"uvcan send: arbitration_id 0x{msg.arbitration_id:X} out of range 0..0x{max_id:X}"
        )
    if msg.is_fd:
        if not fd_enabled:
            raise UvcanFrameError("uvcan send: FD frame on a bus opened with fd=False")
        if msg.is_remote_frame:
            raise UvcanFrameError("uvcan send: CAN FD has no remote frames (is_remote_frame)")
        if length > MAX_FD_LEN:
            raise UvcanFrameError(f"uvcan send: FD data length {length} > {MAX_FD_LEN} bytes")
        flags |= FLAG_FD
        if msg.bitrate_switch:
            flags |= FLAG_BRS
        if msg.error_state_indicator:
            flags |= FLAG_ESI
        padded = FD_PADDED_LEN[length]
        header = WIRE_HEADER.pack(WIRE_MAGIC, flags, padded, 0, msg.arbitration_id, time.time())
        return header + data + bytes(padded - length)
    if msg.is_remote_frame:
        if not 0 <= msg.dlc <= MAX_CLASSIC_LEN:
            raise UvcanFrameError(f"uvcan send: remote frame dlc {msg.dlc} out of range 0..8")
        flags |= FLAG_REMOTE
        return WIRE_HEADER.pack(WIRE_MAGIC, flags, msg.dlc, 0, msg.arbitration_id, time.time())
    if length > MAX_CLASSIC_LEN:
        raise UvcanFrameError(
            f"uvcan send: classic data length {length} > 8 bytes (set is_fd=True for FD)"
        )
    return WIRE_HEADER.pack(WIRE_MAGIC, flags, length, 0, msg.arbitration_id, time.time()) + data


_KIND_CLASSIC, _KIND_REMOTE, _KIND_FD = 0, 1, 2


# can.Message's positional parameters, in order; decode_frame passes them positionally (twice as
# fast as keywords). A test checks this order against python-can's signature.
MESSAGE_POSITIONAL_PARAMETERS = (
    "timestamp",
    "arbitration_id",
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "channel",
    "dlc",
    "data",
    "is_fd",
    "is_rx",
    "bitrate_switch",
    "error_state_indicator",
)
_Message = can.Message


class _FlagInfo(NamedTuple):
    kind: int
    max_id: int
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool
    is_fd: bool
    is_rx: bool
    bitrate_switch: bool
    error_state_indicator: bool


def _flag_info(flags: int) -> _FlagInfo | None:
    """What a flags byte means, or None if it is invalid."""
    fd, remote = bool(flags & FLAG_FD), bool(flags & FLAG_REMOTE)
    if flags & ~_KNOWN_FLAGS or (fd and remote) or (not fd and flags & (FLAG_BRS | FLAG_ESI)):
        return None
    return _FlagInfo(
        kind=_KIND_FD if fd else _KIND_REMOTE if remote else _KIND_CLASSIC,
        max_id=MAX_EXTENDED_ID if flags & (FLAG_EXTENDED | FLAG_ERROR) else MAX_STANDARD_ID,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=remote,
        is_error_frame=bool(flags & FLAG_ERROR),
        is_fd=fd,
        is_rx=not flags & FLAG_OWN_ECHO,
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
    )


# Decoding looks the flags byte up once instead of testing bit by bit.
_FLAG_TABLE = tuple(_flag_info(flags) for flags in range(256))


def decode_frame(
    datagram: bytes, channel: str, receive_time_s: float, preserve_timestamp: bool = False
) -> can.Message | None:
    """The message in ``datagram``, or None if it is not a well-formed uvcan frame."""
    data_len = len(datagram) - WIRE_HEADER.size
    if not 0 <= data_len <= MAX_FD_LEN:
        return None
    magic, flags, dlc, reserved, can_id, sent_s = WIRE_HEADER.unpack_from(datagram)
    info = _FLAG_TABLE[flags]
    if info is None or magic != WIRE_MAGIC or reserved:
        return None
    kind, max_id, is_extended, is_remote, is_error, is_fd, is_rx, brs, esi = info
    if can_id > max_id:
        return None
    if kind == _KIND_CLASSIC:
        if dlc != data_len or data_len > MAX_CLASSIC_LEN:
            return None
    elif kind == _KIND_FD:
        if dlc != data_len or data_len not in _FD_LENGTH_SET:
            return None
    elif data_len or dlc > MAX_CLASSIC_LEN:
        return None
    return _Message(
        sent_s if preserve_timestamp else receive_time_s,
        can_id,
        is_extended,
        is_remote,
        is_error,
        channel,
        dlc,
        datagram[WIRE_HEADER.size :],
        is_fd,
        is_rx,
        brs,
        esi,
    )


def record_length(datagram: bytes, offset: int = 0) -> int:
    """Length of the frame record at ``offset`` (header + data), from its flags and dlc; 0
    if not even a header fits."""
    if len(datagram) - offset < WIRE_HEADER.size:
        return 0
    remote = datagram[offset + 1] & FLAG_REMOTE
    return WIRE_HEADER.size + (0 if remote else datagram[offset + 2])


def decode_datagram(
    datagram: bytes, channel: str, receive_time_s: float, preserve_timestamp: bool = False
) -> list[can.Message | None]:
    """The frames of a datagram: one record, or several sent together by
    :meth:`UserspaceVcanBus.batch`; ``[None]`` when any record is malformed (the whole
    datagram is dropped, as a single bad frame is)."""
    length = record_length(datagram)
    if length == len(datagram) or length == 0:
        return [decode_frame(datagram, channel, receive_time_s, preserve_timestamp)]
    frames: list[can.Message | None] = []
    offset = 0
    while offset < len(datagram):
        length = record_length(datagram, offset)
        msg = None if length == 0 or offset + length > len(datagram) else decode_frame(
            datagram[offset:offset + length], channel, receive_time_s, preserve_timestamp)
        if msg is None:
            return [None]
        frames.append(msg)
        offset += length
    return frames


class _ChannelGeneration:
    """Counter in ``<channel>/.generation``, bumped by each bus that opens or closes.

    Memory-mapped, so a sender checks it per frame without a syscall; updates hold flock.
    """

    def __init__(self, directory: Path) -> None:
        self.path = str(directory / GENERATION_FILE)
        self._fd = -1
        self._open()

    def _open(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)
        try:
            with self._locked(fd):
                if os.fstat(fd).st_size < _GENERATION.size:
                    os.ftruncate(fd, _GENERATION.size)
            self.map = mmap.mmap(fd, _GENERATION.size)
            self.inode = os.fstat(fd).st_ino
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    @staticmethod
    @contextlib.contextmanager
    def _locked(fd: int) -> Iterator[None]:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)

    def read(self) -> bytes:
        return self.map[: _GENERATION.size]

    def bump(self) -> None:
        with self._locked(self._fd):
            (value,) = _GENERATION.unpack_from(self.map)
            _GENERATION.pack_into(self.map, 0, (value + 1) & 0xFFFF_FFFF_FFFF_FFFF)

    def replaced(self) -> bool:
        """True if the file at ``path`` is no longer the one mapped (removed by hand)."""
        try:
            return os.stat(self.path).st_ino != self.inode
        except OSError:
            return True

    def reopen(self) -> None:
        self.close()
        self._open()

    def close(self) -> None:
        if self._fd >= 0:
            self.map.close()
            os.close(self._fd)
            self._fd = -1


class _Peer:
    """One other bus of the channel: a socket connected to it and its transmit queue."""

    __slots__ = ("alive", "backlog", "name", "path", "sock")

    def __init__(self, name: str, path: str, sock: socket.socket) -> None:
        self.name = name
        self.path = path
        self.sock = sock
        self.backlog: collections.deque[bytes] = collections.deque()
        self.alive = True


def _poll_mode(poll: bool | None) -> bool:
    """The polling mode: the ``poll`` argument, else ``$DUALARM_UVCAN_POLL`` (1/0)."""
    if poll is None:
        poll = os.environ.get(ENV_POLL, "0").strip().lower() in ("1", "true", "yes", "on")
    if poll:
        LOG.info("uvcan: polling mode (recv spins instead of blocking) on %d core(s)",
                 available_cores())
    return bool(poll)


def available_cores() -> int:
    """CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def _spin_budget_s(spin_us: float) -> float:
    """The spin budget in s (``$DUALARM_UVCAN_SPIN_US`` if set, else ``spin_us``): 0 on
    fewer than :data:`SPIN_MIN_CORES` cores."""
    override = os.environ.get(ENV_SPIN_US, "").strip()
    if override:
        try:
            spin_us = float(override)
        except ValueError:
            raise UvcanConfigError(f"uvcan spin budget ${ENV_SPIN_US} {override!r}: allowed is "
                                   "a number >= 0 (µs)") from None
    if not (spin_us >= 0.0):
        raise UvcanConfigError(f"uvcan spin_us {spin_us!r}: allowed is a number >= 0")
    if spin_us and available_cores() < SPIN_MIN_CORES:
        LOG.info("uvcan: spin budget off on %d core(s): it needs %d", available_cores(),
                 SPIN_MIN_CORES)
        return 0.0
    return spin_us * 1e-6


def set_spin(bus: can.BusABC, spin_s: float) -> None:
    """Give a uvcan bus a spin budget of ``spin_s`` per wait (see the module docstring);
    a no-op on any other python-can bus."""
    if isinstance(bus, UserspaceVcanBus):
        bus.set_spin_budget(spin_s)


def polling_advice(processes: int) -> str | None:
    """One line when the polling mode would hurt: fewer cores than spinning processes."""
    cores = available_cores()
    if cores >= processes:
        return None
    return (f"uvcan polling mode: {processes} processes spin on {cores} core(s); each steals "
            "the other's time slice, expect it slower than blocking (use it with a core per "
            "process)")


def batch_of(bus: can.BusABC) -> contextlib.AbstractContextManager[None]:
    """``bus.batch()`` on a uvcan bus (one datagram per peer for the block's frames), a
    no-op context on any other python-can bus."""
    batch = getattr(bus, "batch", None)
    return batch() if callable(batch) else contextlib.nullcontext()


def _set_buffer(sock: socket.socket, option: int, size_bytes: int) -> None:
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, option, size_bytes)


class UserspaceVcanBus(can.BusABC):
    """python-can bus on a userspace virtual CAN channel (interface name ``uvcan``).

    Counters (int attributes): ``tx_dropped_full`` frames dropped because a peer's queue was
    full, ``stale_removed`` dead peers' socket files removed, ``rx_malformed`` datagrams that
    were not valid frames, ``rx_fd_on_classic`` FD frames delivered on a bus with ``fd=False``.
    """

    def __init__(
        self,
        channel: Any = "vcan0",
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        fd: bool = False,
        preserve_timestamps: bool = False,
        tx_queue_frames: int = DEFAULT_TX_QUEUE_FRAMES,
        base_dir: str | os.PathLike[str] | None = None,
        poll: bool | None = None,
        spin_us: float = 0.0,
        **kwargs: Any,
    ) -> None:
        """Open the bus (``spin_us``: spin this long of each wait before blocking); extra
        python-can keywords (bitrate, data_bitrate, timing, single_handle ...) are accepted
        and ignored: the userspace bus has no wire timing."""
        self.channel = validate_channel(channel)
        if tx_queue_frames < 0:
            raise UvcanConfigError(f"uvcan tx_queue_frames {tx_queue_frames}: allowed is >= 0")
        self._fd = bool(fd)
        self._can_protocol = CanProtocol.CAN_FD if self._fd else CanProtocol.CAN_20
        self._receive_own = bool(receive_own_messages)
        self._preserve_timestamps = bool(preserve_timestamps)
        self._tx_queue_frames = tx_queue_frames
        self._state = BusState.ACTIVE
        self.tx_dropped_full = 0
        self.stale_removed = 0
        self.rx_malformed = 0
        self.rx_fd_on_classic = 0
        self.poll = _poll_mode(poll)
        self.spin_s = _spin_budget_s(float(spin_us))
        self._spin_now_s = self.spin_s
        self._rx_queue: collections.deque[can.Message] = collections.deque()
        self._batch: list[bytes] | None = None
        self._batch_depth = 0
        self._lock = threading.Lock()
        self._peers: dict[str, _Peer] = {}
        self._peer_list: list[_Peer] = []
        self._pending: set[_Peer] = set()
        self._unreachable: set[str] = set()
        self._seen_generation = b""
        self._relist_due_s = 0.0
        self._generation: _ChannelGeneration | None = None
        self._closed = False
        self._dir = channel_dir(self.channel, base_dir)
        self._name = f"{os.getpid()}-{secrets.token_hex(4)}{SOCKET_SUFFIX}"
        self._path = str(self._dir / self._name)
        if len(os.fsencode(self._path)) >= _SUN_PATH_MAX:
            raise UvcanDirectoryError(
                f"uvcan socket path {self._path!r} is too long for AF_UNIX; "
                f"set {ENV_BASE_DIR} to a short directory"
            )
        self._rx = self._bind()
        self.channel_info = f"uvcan channel {self.channel!r} at {self._path}"
        try:
            self._generation = _ChannelGeneration(self._dir)
            self._generation.bump()  # after bind: whoever sees the new count can reach us
            with self._lock:
                self._refresh_peers()
            super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)
        except BaseException:
            self._close_sockets()
            raise

    def _bind(self) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.bind(self._path)
        except OSError as exc:
            sock.close()
            raise UvcanDirectoryError(f"uvcan cannot bind {self._path}: {exc}") from exc
        _set_buffer(sock, socket.SO_RCVBUF, RCVBUF_BYTES)
        _set_buffer(sock, socket.SO_SNDBUF, SNDBUF_BYTES)
        return sock

    # --- python-can interface -------------------------------------------------------------

    @property
    def state(self) -> BusState:
        return self._state

    @state.setter
    def state(self, new_state: BusState) -> None:
        if new_state not in (BusState.ACTIVE, BusState.PASSIVE):
            raise UvcanConfigError(f"uvcan state {new_state}: allowed are ACTIVE, PASSIVE")
        self._state = new_state

    def fileno(self) -> int:
        return self._rx.fileno()

    @property
    def socket_path(self) -> str:
        """Path of this bus's socket file."""
        return self._path

    @property
    def peer_paths(self) -> tuple[str, ...]:
        """Socket paths of the other buses this one currently sends to."""
        return tuple(peer.path for peer in self._peer_list)

    @property
    def tx_queued_frames(self) -> int:
        """Frames waiting in the per-peer transmit queues (peers whose kernel queue was full)."""
        return sum(len(peer.backlog) for peer in list(self._pending))

    def flush_tx_buffer(self) -> None:
        """Discard the frames waiting in the per-peer transmit queues (python-can semantics)."""
        with self._lock:
            for peer in self._pending:
                peer.backlog.clear()
            self._pending.clear()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus of the channel; never blocks (timeout ignored)."""
        if self._closed:
            raise UvcanStateError("uvcan send: bus is shut down")
        if self._state is BusState.PASSIVE:
            raise UvcanStateError("uvcan send: bus is passive (listen-only)")
        frame = encode_frame(msg, self._fd)
        if self._batch is not None:
            self._batch.append(frame)
            return
        self._transmit(frame)
        if self._receive_own:
            self._echo_own(encode_frame(msg, self._fd, FLAG_OWN_ECHO))

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Frames sent inside go to each peer as ONE datagram when the block ends (one
        wake-up of the receiver for a period's frames); every uvcan receiver, python-can's
        tools included, still gets each frame, in order. Nests; the own echo (with
        ``receive_own_messages``) is sent frame by frame."""
        if self._batch_depth == 0:
            self._batch = []
        self._batch_depth += 1
        try:
            yield
        finally:
            self._batch_depth -= 1
            if self._batch_depth == 0:
                frames, self._batch = self._batch or [], None
                if frames and not self._closed:
                    for first in range(0, len(frames), MAX_BATCH_FRAMES):
                        self._transmit(b"".join(frames[first:first + MAX_BATCH_FRAMES]))
                    if self._receive_own:
                        for frame in frames:
                            self._echo_own(bytes([frame[0], frame[1] | FLAG_OWN_ECHO])
                                           + frame[2:])

    def _transmit(self, datagram: bytes) -> None:
        with self._lock:
            self._refresh_peers()
            for peer in self._peer_list:
                if peer.backlog:
                    self._deliver_behind_queue(peer, datagram)
                    continue
                try:
                    peer.sock.send(datagram, _DONTWAIT)
                except OSError as exc:
                    self._on_send_error(peer, datagram, exc)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's recv; a frame already taken in (the rest of a batch) comes back
        without a system call."""
        if self._rx_queue and self._filters is None:
            return self._rx_queue.popleft()
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._rx_queue:
            return self._rx_queue.popleft(), False
        if self._pending:
            with self._lock:
                self._flush_pending()
        try:
            if timeout is None and not self._pending and not self.poll:
                datagram = self._rx.recv(_RECV_BYTES)
            else:
                datagram = self._rx.recv(_RECV_BYTES, _DONTWAIT)
        except BlockingIOError:
            if timeout is not None and timeout <= 0:
                return None, False
            waited = self._spin(timeout) if self.poll else self._spin_then_wait(timeout)
            if waited is None:
                return None, False
            datagram = waited
        except OSError as exc:
            raise can.CanOperationError(f"uvcan recv on {self.channel!r}: {exc}") from exc
        frames = decode_datagram(datagram, self.channel, time.time(), self._preserve_timestamps)
        msg = frames[0]
        if len(frames) > 1:
            self._rx_queue.extend(frames[1:])  # type: ignore[arg-type]  # None only alone
        if msg is None:
            self.rx_malformed += 1
        elif msg.is_fd and not self._fd:
            self.rx_fd_on_classic += 1
        return msg, False

    def _wait_and_read(self, timeout: float | None) -> bytes | None:
        if not self._wait_readable(timeout):
            return None
        try:
            return self._rx.recv(_RECV_BYTES, _DONTWAIT)
        except BlockingIOError:
            return None

    def set_spin_budget(self, spin_s: float) -> None:
        """Spin up to ``spin_s`` of each wait before blocking (``$DUALARM_UVCAN_SPIN_US``
        wins; 0 on a single core)."""
        self.spin_s = self._spin_now_s = _spin_budget_s(spin_s * 1e6)

    def _spin_then_wait(self, timeout: float | None) -> bytes | None:
        """Spin up to the spin budget, then block for the rest of ``timeout``. The budget
        adapts between :data:`SPIN_FLOOR_S` and ``spin_s``: a wait whose frame came within
        ``spin_s`` doubles the next spin (taken spinning, or just after a spin that was too
        short: without that a budget once at the floor would stay there), one that got
        nothing within ``spin_s`` halves it (the peer is not running, a busy machine)."""
        if self.spin_s <= 0.0:
            return self._wait_and_read(timeout)
        spin_s = self._spin_now_s = min(max(self._spin_now_s, SPIN_FLOOR_S), self.spin_s)
        if timeout is not None and timeout <= spin_s:
            return self._spin(timeout)
        started_s = time.perf_counter()
        datagram = self._spin(spin_s)
        if datagram is None:
            datagram = self._wait_and_read(None if timeout is None else timeout - spin_s)
        soon = datagram is not None and time.perf_counter() - started_s <= self.spin_s
        self._spin_now_s = 2.0 * spin_s if soon else 0.5 * spin_s
        return datagram

    def _spin(self, timeout: float | None) -> bytes | None:
        """Try the socket until a datagram is there or the time is up, yielding the core
        between tries (a process that needs it, on a busy machine, runs instead)."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        recv, pass_core = self._rx.recv, os.sched_yield
        while True:
            if self._pending:
                with self._lock:
                    self._flush_pending()
            try:
                return recv(_RECV_BYTES, _DONTWAIT)
            except BlockingIOError:
                if self._closed:
                    raise UvcanStateError(
                        f"uvcan recv on {self.channel!r}: bus is shut down") from None
                if deadline is not None and time.perf_counter() >= deadline:
                    return None
                pass_core()
            except OSError as exc:
                raise can.CanOperationError(f"uvcan recv on {self.channel!r}: {exc}") from exc

    def shutdown(self) -> None:
        """Close the sockets and remove this bus's socket file (idempotent)."""
        if self._closed:
            return
        with self._lock:
            with contextlib.suppress(OSError):
                self._flush_pending()
            self._closed = True
        super().shutdown()
        self._close_sockets()

    def _close_sockets(self) -> None:
        self._closed = True
        for peer in self._peer_list:
            peer.sock.close()
        self._peers.clear()
        self._peer_list = []
        self._pending.clear()
        with contextlib.suppress(OSError):
            os.unlink(self._path)
        self._rx.close()
        if self._generation is not None:
            with contextlib.suppress(OSError, ValueError):
                self._generation.bump()
            self._generation.close()
            self._generation = None

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """Channels that currently have at least one socket file."""
        root = socket_root()
        return [
            {"interface": "uvcan", "channel": entry.name}
            for entry in sorted(os.scandir(root), key=lambda e: e.name)
            if entry.is_dir(follow_symlinks=False)
            and any(n.endswith(SOCKET_SUFFIX) for n in os.listdir(entry.path))
        ]

    # --- waiting ----------------------------------------------------------------------------

    def _wait_readable(self, timeout: float | None) -> bool:
        """Wait until a datagram is queued; meanwhile flush peers' queues as they drain."""
        deadline = None if timeout is None else time.monotonic() + timeout
        rx_fd = self._rx.fileno()
        while True:
            if self._closed:
                raise UvcanStateError(f"uvcan recv on {self.channel!r}: bus is shut down")
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            with self._lock:
                writers = [peer.sock for peer in self._pending]
            try:
                readable, writable = _select(rx_fd, writers, remaining)
            except (OSError, ValueError):  # a peer's socket was closed meanwhile: look again
                readable, writable = False, True
            if writable:
                with self._lock:
                    self._flush_pending()
            if readable:
                return True
            if not writable and remaining is not None:
                return False

    # --- transmit path (called with self._lock held) ------------------------------------------

    def _deliver_behind_queue(self, peer: _Peer, frame: bytes) -> None:
        """Send ``frame`` after the peer's queued frames (queue it if they do not all go)."""
        if not self._flush_peer(peer):
            self._enqueue(peer, frame)
            return
        try:
            peer.sock.send(frame, _DONTWAIT)
        except OSError as exc:
            self._on_send_error(peer, frame, exc)

    def _on_send_error(self, peer: _Peer, frame: bytes, exc: OSError) -> None:
        if exc.errno in _FULL_ERRNOS:
            self._enqueue(peer, frame)
        elif exc.errno in _STALE_ERRNOS:
            self._remove_peer(peer, stale=True)
        else:
            raise can.CanOperationError(f"uvcan send to {peer.path}: {exc}") from exc

    def _enqueue(self, peer: _Peer, frame: bytes) -> None:
        if not peer.alive:
            return  # the peer died: nobody to deliver to
        if len(peer.backlog) >= self._tx_queue_frames:
            self.tx_dropped_full += 1
            return
        peer.backlog.append(frame)
        self._pending.add(peer)

    def _flush_peer(self, peer: _Peer) -> bool:
        """Send the peer's queued frames; True if its queue is now empty."""
        backlog = peer.backlog
        while backlog:
            try:
                peer.sock.send(backlog[0], _DONTWAIT)
            except OSError as exc:
                if exc.errno in _STALE_ERRNOS:
                    self._remove_peer(peer, stale=True)
                elif exc.errno not in _FULL_ERRNOS:
                    raise can.CanOperationError(f"uvcan send to {peer.path}: {exc}") from exc
                return False
            backlog.popleft()
        self._pending.discard(peer)
        return True

    def _flush_pending(self) -> None:
        for peer in list(self._pending):
            self._flush_peer(peer)

    def _echo_own(self, frame: bytes) -> None:
        try:
            self._rx.sendto(frame, _DONTWAIT, self._path)
        except OSError as exc:
            if exc.errno not in _FULL_ERRNOS:
                raise can.CanOperationError(f"uvcan own echo: {exc}") from exc
            self.tx_dropped_full += 1

    # --- peer listing (called with self._lock held) -------------------------------------------

    def _refresh_peers(self) -> None:
        generation = self._generation
        if generation is None:
            return
        seen = generation.read()
        if seen != self._seen_generation or time.monotonic() >= self._relist_due_s:
            self._relist(generation, seen)

    def _relist(self, generation: _ChannelGeneration, seen: bytes) -> None:
        now_s = time.monotonic()
        if now_s >= self._relist_due_s and generation.replaced():
            with contextlib.suppress(OSError):
                generation.reopen()
                seen = generation.read()
        self._seen_generation = seen  # read before listing: a later bump forces a re-list
        self._relist_due_s = now_s + RELIST_INTERVAL_S
        try:
            names = {
                entry.name
                for entry in os.scandir(self._dir)
                if entry.name.endswith(SOCKET_SUFFIX) and entry.name != self._name
            }
        except OSError:
            return
        for name in self._peers.keys() - names:
            self._remove_peer(self._peers[name], stale=False)
        self._unreachable &= names
        for name in names - self._peers.keys() - self._unreachable:
            self._connect(name)
        self._peer_list = list(self._peers.values())

    def _connect(self, name: str) -> None:
        path = str(self._dir / name)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.connect(path)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.ECONNREFUSED:
                self._unlink_stale(path)
            elif exc.errno != errno.ENOENT:
                LOG.debug("uvcan: skipping %s: %s", path, exc)
                self._unreachable.add(name)
            return
        _set_buffer(sock, socket.SO_SNDBUF, SNDBUF_BYTES)
        self._peers[name] = _Peer(name, path, sock)

    def _remove_peer(self, peer: _Peer, stale: bool) -> None:
        peer.alive = False
        peer.backlog.clear()
        peer.sock.close()
        self._pending.discard(peer)
        if self._peers.get(peer.name) is peer:
            del self._peers[peer.name]
        self._peer_list = list(self._peers.values())
        if stale:
            self._unlink_stale(peer.path)

    def _unlink_stale(self, path: str) -> None:
        """Remove a socket file nobody is bound to (its process died without cleanup)."""
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            if not stat.S_ISSOCK(os.lstat(path).st_mode):
                return
            probe.connect(path)
        except ConnectionRefusedError:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
                self.stale_removed += 1
                LOG.debug("uvcan: removed stale socket %s", path)
        except OSError:
            pass
        finally:
            probe.close()


def _select(rx_fd: int, writers: list[socket.socket], timeout_s: float | None) -> tuple[bool, bool]:
    """(rx readable, any writer writable) within ``timeout_s`` (None: wait forever)."""
    if rx_fd < _FD_SETSIZE and all(w.fileno() < _FD_SETSIZE for w in writers):
        readable, writable, _ = select.select([rx_fd], writers, [], timeout_s)
        return bool(readable), bool(writable)
    poller = select.poll()
    poller.register(rx_fd, select.POLLIN)
    for writer in writers:
        poller.register(writer, select.POLLOUT)
    timeout_ms = None if timeout_s is None else max(0, int(timeout_s * 1000.0 + 0.999))
    events = poller.poll(timeout_ms)
    return (
        any(fd == rx_fd for fd, _ in events),
        any(fd != rx_fd for fd, _ in events),
    )
