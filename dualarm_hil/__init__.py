"""dualarm-hil: a hardware-in-the-loop bench of an 8-joint dual-arm robot and its DSP target.

The subpackages are the repository's top-level folders (``host``, ``dsp_target``,
``protocol``, ``tools``); ``scenarios/`` ships as package data.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dualarm-hil")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"
