"""Campaigns end to end: real benches on a LocalCluster and on a real ``dask scheduler`` with
two ``dask worker`` processes (all on 127.0.0.1), a worker killed mid-campaign, Ctrl-C and
``--resume``."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from dualarm_hil.host.campaign.bench import descendants
from dualarm_hil.host.campaign.spec import load_campaign
from tests.processes import survivors

CAMPAIGN = """
description = "e2e"
scenario = "paper-joint-4kg"
samples = 3
seed = 7
controllers = ["adaptive", "pid"]

[run]
duration_s = {duration}
settle_s = 0.0

[axes.payload_kg]
uniform = [0.0, 6.0]

[axes.latency_ms]
fault = "latency={{value}}ms"
uniform = [0.0, 1.0]
"""


def _campaign_file(tmp_path: Path, duration_s: float = 0.3) -> Path:
    path = tmp_path / "e2e.toml"
    path.write_text(CAMPAIGN.format(duration=duration_s))
    return path


def _command(spec: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "dualarm_hil", "campaign", str(spec), "--out", str(out), *args]


def _rows(out: Path) -> list[dict[str, str]]:
    path = out / "results.csv"
    return list(csv.DictReader(path.open())) if path.is_file() else []


def _assert_every_point_once(spec: Path, out: Path) -> list[dict[str, str]]:
    rows = _rows(out)
    keys = Counter(r["key"] for r in rows)
    assert set(keys) == {p.key for p in load_campaign(spec).points()}
    assert max(keys.values()) == 1, keys
    for row in rows:
        assert row["status"] == "completed", row
        assert 0 < float(row["rms_error_max_rad"]) < 1.0
        assert float(row["sim_time_s"]) == pytest.approx(0.3, abs=2e-3)
    return rows


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_for_port(port: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"nothing listens on 127.0.0.1:{port}")


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """A real ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1."""
    dask = str(Path(sys.executable).parent / "dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
         "--no-show"], stdout=subprocess.DEVNULL, stderr=(logs / "scheduler.log").open("wb"))
    workers: list[subprocess.Popen[bytes]] = []
    try:
        _wait_for_port(port)
        for name in ("a", "b"):
            workers.append(subprocess.Popen(
                [dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                 "--no-nanny", "--no-dashboard", "--name", name],
                stdout=subprocess.DEVNULL, stderr=(logs / f"worker-{name}.log").open("wb")))
        yield address, workers
    finally:
        for process in [*workers, scheduler]:
            _stop(process)


@pytest.mark.hil
def test_campaign_through_a_scheduler_survives_a_killed_worker(
        tmp_path: Path, dask_cluster: tuple[str, list[subprocess.Popen[bytes]]]) -> None:
    address, (victim, _) = dask_cluster
    spec, out = _campaign_file(tmp_path), tmp_path / "campaign"
    campaign = subprocess.Popen(_command(spec, out, "--scheduler", address),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        running: set[int] = set()
        killed_out: Path | None = None
        while time.monotonic() < deadline and killed_out is None and campaign.poll() is None:
            running = descendants(victim.pid)  # the bench run (and its target) on worker a
            killed_out = _arg_after(running, "--out")  # None until the child has exec'd
            time.sleep(0.05)
        assert killed_out is not None, "worker a never ran a bench"
        assert len(_rows(out)) < 6
        victim.send_signal(signal.SIGKILL)
        stdout, stderr = campaign.communicate(timeout=240)
    finally:
        if campaign.poll() is None:
            campaign.kill()
    assert campaign.returncode == 0, stderr
    rows = _assert_every_point_once(spec, out)
    retried = [r for r in rows if Path(r["run_dir"]) == killed_out]
    assert len(retried) == 1  # the killed task ran again elsewhere and counts once
    assert not survivors(running, 15.0), "the killed worker's bench lives on"
    assert "controller" in stdout and "adaptive" in stdout and "pid" in stdout


def _arg_after(pids: set[int], flag: str) -> Path | None:
    """The value after ``flag`` on the bench run command line among ``pids`` (None: none yet)."""
    for pid in pids:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode() for a in argv]
        if flag in words and "run" in words:
            return Path(words[words.index(flag) + 1])
    return None


@pytest.mark.hil
def test_local_cluster_campaign_resumes_after_ctrl_c_with_only_the_missing_points(
        tmp_path: Path) -> None:
    spec, out = _campaign_file(tmp_path), tmp_path / "campaign"
    campaign = subprocess.Popen(_command(spec, out, "--workers", "2"), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    seen: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(_rows(out)) < 2 and campaign.poll() is None:
            seen |= descendants(campaign.pid)
            time.sleep(0.1)
        seen |= descendants(campaign.pid)
        campaign.send_signal(signal.SIGINT)
        _, stderr = campaign.communicate(timeout=60)
    finally:
        if campaign.poll() is None:
            os.kill(campaign.pid, signal.SIGKILL)
    assert campaign.returncode == 130, stderr
    assert "interrupted" in stderr
    before = _rows(out)
    assert 2 <= len(before) < 6
    assert not survivors(seen, 15.0), "workers or benches outlived the campaign"

    done = subprocess.run(_command(spec, out, "--workers", "2", "--resume"),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{len(before)} already in the table, {6 - len(before)} to run" in done.stderr
    rows = _assert_every_point_once(spec, out)
    assert rows[:len(before)] == before  # the finished rows are kept as they were
    assert done.stderr.count("completed exit 0") == 6 - len(before)  # only the missing ran
    for name in ("results.parquet", "stats.csv", "scatter.png", "violin.png", "heatmap.png"):
        assert (out / name).is_file(), name
