"""One bench per channel: role locks, the busy message, ``auto`` moving on, killed holders."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from dualarm_hil.protocol.benchlock import (
    ChannelBusyError,
    candidate_channels,
    claim,
    claim_free,
    lock_path,
)
from dualarm_hil.protocol.bus import BusSpec


@pytest.fixture
def base(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("DUALARM_UVCAN_DIR", str(tmp_path))
    return tmp_path


def test_a_second_host_on_a_channel_is_refused_with_its_name_and_a_hint(base: Path) -> None:
    spec = BusSpec.parse("uvcan:bench7")
    with claim(spec, "host"):
        with pytest.raises(ChannelBusyError, match=r"channel bench7 .*host pid \d+.*--bus auto"):
            claim(spec, "host")
        claim(spec, "target").release()  # the other role is free
    claim(spec, "host").release()  # released with the claim


def test_a_run_needs_the_target_place_free_too(base: Path) -> None:
    spec = BusSpec.parse("uvcan:bench7")
    with claim(spec, "target"), pytest.raises(ChannelBusyError, match="target pid"):
        claim(spec, "host", also_free=("target",))
    with claim(spec, "host", also_free=("target",)) as held:  # free again: the run starts
        assert held.path == lock_path(spec, "host")


def test_auto_moves_to_the_next_free_channel(base: Path) -> None:
    spec = BusSpec.parse("auto")
    with claim_free(spec, "host") as first, claim_free(spec, "host") as second:
        assert (first.spec.channel, second.spec.channel) == ("vcan0", "vcan1")
        assert second.spec.interface == "auto"
    with pytest.raises(ChannelBusyError), claim_free(BusSpec.parse("uvcan:vcan0"), "host"):
        claim_free(BusSpec.parse("uvcan:vcan0"), "host")  # a named interface never moves


@pytest.mark.parametrize(("channel", "expected"), [
    ("vcan0", ["vcan0", "vcan1", "vcan2"]),
    ("bench9", ["bench9", "bench10", "bench11"]),
    ("test", ["test", "test1", "test2"]),
], ids=["vcan", "numbered", "plain"])
def test_candidate_channels(channel: str, expected: list[str]) -> None:
    assert candidate_channels(channel, 2) == expected


def test_a_killed_holder_leaves_the_channel_free(base: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from dualarm_hil.protocol.benchlock import claim; "
         "from dualarm_hil.protocol.bus import BusSpec; "
         "c = claim(BusSpec.parse('uvcan:bench7'), 'host'); print('held', flush=True); "
         "time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(ChannelBusyError, match=f"pid {holder.pid}"):
            claim(BusSpec.parse("uvcan:bench7"), "host")
    finally:
        holder.kill()
        holder.wait()
    deadline = time.monotonic() + 5.0
    while True:
        try:
            claim(BusSpec.parse("uvcan:bench7"), "host").release()
            break
        except ChannelBusyError:
            assert time.monotonic() < deadline
            time.sleep(0.05)
