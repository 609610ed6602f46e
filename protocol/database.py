"""The one DBC of the project, loaded once with cantools.

``protocol/dualarm.dbc`` is the single source of frame layouts: the fast codec
(:mod:`protocol.codec`) is compiled from it, ``cantools dump`` / ``cantools decode``
read it, and the timing model takes its message lengths.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from dualarm_hil.protocol.errors import UnknownIdError

#: Path of the DBC file.
DBC_PATH = Path(__file__).with_name("dualarm.dbc")


@cache
def load_database() -> Database:
    """The parsed DBC (strict: overlapping or out-of-frame signals are errors); cached."""
    database = cantools.database.load_file(str(DBC_PATH), strict=True)
    if not isinstance(database, Database):
        raise TypeError(f"{DBC_PATH} is not a CAN database")
    return database


def message(name_or_id: str | int) -> Message:
    """A DBC message by name (``"SENSOR"``) or arbitration ID (``0x30``).

    Raises :class:`~protocol.errors.UnknownIdError` naming the known messages.
    """
    database = load_database()
    try:
        if isinstance(name_or_id, int):
            return database.get_message_by_frame_id(name_or_id)
        return database.get_message_by_name(name_or_id)
    except KeyError:
        known = ", ".join(f"{m.name} (0x{m.frame_id:03X})" for m in database.messages)
        shown = f"0x{name_or_id:03X}" if isinstance(name_or_id, int) else repr(name_or_id)
        raise UnknownIdError(f"message {shown} is not in {DBC_PATH.name}; known: {known}") from None


def messages() -> list[Message]:
    """Every DBC message, by ascending arbitration ID (= descending priority)."""
    return sorted(load_database().messages, key=lambda m: m.frame_id)
