"""The dualarm-hil pytest plugin: the ``hil`` fixture and the ``hil`` / ``slow`` markers.

Loaded automatically where the project is installed (entry point ``pytest11``).
See :mod:`tools.hil` for the API.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dualarm_hil.tools.hil import HilRunner, make_runner


def pytest_configure(config: pytest.Config) -> None:
    """Register the markers."""
    config.addinivalue_line(
        "markers", "hil: end-to-end test running the real host and target over a real bus"
    )
    config.addinivalue_line("markers", "slow: test that takes more than a few seconds")


@pytest.fixture
def hil(tmp_path: Path) -> HilRunner:
    """``run_scenario`` with the run directory under the test's tmp_path."""
    return make_runner(tmp_path)
