"""The 3D replay: a run directory rendered offscreen (PyBullet's software renderer) to GIF and
MP4, read back with imageio; captions for faults and the safe state."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import tomli_w

from dualarm_hil.host.render import Camera, Replay, active_faults, frames, render_run
from dualarm_hil.host.telemetry import TelemetryWriter

TICKS = 200
SMALL = Camera(width_px=160, height_px=120)


def _run_dir(path: Path) -> Path:
    """A run directory whose left shoulder turns by 1 rad; safe state for the last 50 ticks."""
    path.mkdir()
    with TelemetryWriter(path / "telemetry.csv") as writer:
        for tick in range(TICKS):
            q = np.zeros(8)
            q[0] = tick / TICKS
            q[1] = q[5] = 0.35
            safe = int(tick >= 150)
            writer.write(tick, tick * 1e-3, [q, q, q, q, q, q, q, q],
                         [1e-4, 0, safe, 10, 2, safe])
    summary = {"scenario": "unit", "controller": "pid", "fault_events": [
        {"t_s": 0.05, "fault": "latency=1ms@0.05..0.1", "event": "start"},
        {"t_s": 0.1, "fault": "latency=1ms@0.05..0.1", "event": "end"}]}
    (path / "summary.json").write_text(json.dumps(summary))
    (path / "config.toml").write_text(tomli_w.dumps({"payload_kg": [4.0, 0.0]}))
    return path


def test_active_faults_follow_the_windows() -> None:
    events = [{"t_s": 0.05, "fault": "a", "event": "start"},
              {"t_s": 0.1, "fault": "a", "event": "end"},
              {"t_s": 0.08, "fault": "b", "event": "start"}]
    assert active_faults(events, 0.0) == []
    assert active_faults(events, 0.06) == ["a"]
    assert active_faults(events, 0.09) == ["a", "b"]
    assert active_faults(events, 0.2) == ["b"]


def test_captions_name_the_fault_and_the_safe_state(tmp_path: Path) -> None:
    replay = Replay.read(_run_dir(tmp_path / "run"))
    assert replay.title == "unit (pid)"
    assert [text for text, _ in replay.captions(10)][1:] == []
    assert any("FAULT: latency=1ms" in text for text, _ in replay.captions(60))
    assert any("SAFE STATE" in text for text, _ in replay.captions(160))


def test_frames_show_the_robot_moving(tmp_path: Path) -> None:
    replay = Replay.read(_run_dir(tmp_path / "run"))
    images = list(frames(replay, 50, SMALL))
    assert len(images) == 5  # ticks 0, 50, 100, 150 and the last one
    assert images[0].shape == (120, 160, 3)
    background = images[0][-30, -5]
    assert (images[0] != background).any(axis=2).mean() > 0.05  # a robot is in the picture
    assert np.abs(images[0].astype(int) - images[-2].astype(int)).sum() > 0  # it moved


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_video_reads_back_frame_for_frame(tmp_path: Path, suffix: str) -> None:
    run_dir = _run_dir(tmp_path / "run")
    out = tmp_path / f"replay{suffix}"
    count = render_run(run_dir, out, fps=10, every=40, camera=SMALL)
    assert count == 6
    video = iio.imread(out, index=None)
    assert video.shape[0] == count
    assert video.shape[1:3] == (120, 160)


def test_render_command_refuses_an_unknown_suffix(tmp_path: Path) -> None:
    run_dir = _run_dir(tmp_path / "run")
    done = subprocess.run([sys.executable, "-m", "dualarm_hil", "render", str(run_dir),
                           "--out", str(tmp_path / "x.avi")], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert ".gif" in done.stderr and done.stderr.strip().count("\n") == 0
