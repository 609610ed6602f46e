"""Decisions of devtools/vcan_vm.py on the normal machine: skip, direct, VM, install, loud failures.

The host probes are fakes; the VM itself is replaced by small shell commands that behave like
vng (write the guest's files, hang, or die) so the timing, timeout and status paths run for real.
"""

from __future__ import annotations

import os
import shlex
import stat
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from devtools import vcan_vm
from devtools.vcan_vm import (
    DONE_FILE,
    HIL_STATUS_FILE,
    PYTEST_STATUS_FILE,
    SETUP_LOG_FILE,
    SETUP_STATUS_FILE,
    STARTED_FILE,
    GuestError,
    Host,
    InstallError,
    KernelImage,
    Mode,
    VmCannotStart,
    VmOutcome,
    VmTimeout,
)


@dataclass
class FakeMachine:
    """A host whose answers the test sets; records every command it is asked to run."""

    kernel_can: bool = False
    vcan0_up: bool = False
    programs: set[str] = field(default_factory=lambda: {"apt-get", "qemu-system-x86_64"})
    installed: set[str] = field(default_factory=set)
    candidates: set[str] = field(default_factory=lambda: set(vcan_vm.APT_PACKAGES))
    candidates_after_update: set[str] = field(default_factory=lambda: set(vcan_vm.APT_PACKAGES))
    root: bool = True
    images: list[KernelImage] = field(default_factory=list)
    exit_codes: dict[str, int] = field(default_factory=dict)
    commands: list[list[str]] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    venv_dir: Path = Path("/nonexistent-venv")

    def run(self, command: Sequence[str]) -> int:
        self.commands.append(list(command))
        if list(command[:2]) == ["apt-get", "update"]:
            self.candidates = set(self.candidates_after_update)
        if list(command[:2]) == ["apt-get", "install"]:
            self.installed.update(command[4:])
        if command[0].endswith("/pip") and self.exit_codes.get("pip", 0) == 0:
            vng = vcan_vm.vng_path(self.venv_dir)
            vng.parent.mkdir(parents=True, exist_ok=True)
            vng.touch()
        return self.exit_codes.get(Path(command[0]).name, 0)

    def host(self) -> Host:
        return Host(
            kernel_can_available=lambda: self.kernel_can,
            vcan_interface_up=lambda name: self.vcan0_up and name == "vcan0",
            which=lambda name: f"/usr/bin/{name}" if name in self.programs else None,
            kernel_images=lambda: list(self.images),
            apt_installed=lambda package: package in self.installed,
            apt_candidate=lambda package: package in self.candidates,
            is_root=lambda: self.root,
            run=self.run,
            venv_dir=self.venv_dir,
            log=self.messages.append,
        )


def make_venv(tmp_path: Path, with_vng: bool = True, with_pip: bool = True) -> Path:
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    if with_vng:
        (venv / "bin" / "vng").touch()
    if with_pip:
        (venv / "bin" / "pip").touch()
    return venv


def make_kernel(tmp_path: Path, version: str, with_vcan: bool) -> KernelImage:
    vmlinuz = tmp_path / "boot" / f"vmlinuz-{version}"
    vmlinuz.parent.mkdir(parents=True, exist_ok=True)
    vmlinuz.touch()
    modules = tmp_path / "modules" / version
    can_dir = modules / "kernel" / "drivers" / "net" / "can"
    can_dir.mkdir(parents=True)
    if with_vcan:
        (can_dir / "vcan.ko").touch()
    return KernelImage(version, vmlinuz, modules)


# --------------------------------------------------------------------------- mode


@pytest.mark.parametrize(
    ("kernel_can", "vcan0_up", "expected"),
    [
        pytest.param(False, False, Mode.VM, id="no-af-can-boots-vm"),
        pytest.param(False, True, Mode.VM, id="no-af-can-ignores-stale-sysfs"),
        pytest.param(True, True, Mode.DIRECT, id="af-can-and-vcan0-runs-direct"),
        pytest.param(True, False, Mode.SKIP_NO_VCAN0, id="af-can-without-vcan0-skips"),
    ],
)
def test_mode_follows_the_running_kernel(kernel_can: bool, vcan0_up: bool, expected: Mode) -> None:
    machine = FakeMachine(kernel_can=kernel_can, vcan0_up=vcan0_up)
    assert vcan_vm.choose_mode(machine.host()) is expected


def test_kernel_with_can_but_no_vcan0_skips_and_prints_the_three_commands() -> None:
    machine = FakeMachine(kernel_can=True, vcan0_up=False)
    assert vcan_vm.main([], host=machine.host()) == 0
    output = "\n".join(machine.messages)
    assert "SKIPPED" in output
    for command in (
        "modprobe vcan",
        "ip link add dev vcan0 type vcan",
        "ip link set vcan0 mtu 72 up",
    ):
        assert command in output
    assert machine.commands == []


@pytest.mark.parametrize("pytest_exit", [0, 1], ids=["tests-pass", "tests-fail"])
def test_kernel_with_vcan0_runs_the_tests_directly(pytest_exit: int, tmp_path: Path) -> None:
    machine = FakeMachine(kernel_can=True, vcan0_up=True, venv_dir=make_venv(tmp_path))
    machine.exit_codes["python"] = pytest_exit
    assert vcan_vm.main([], host=machine.host()) == pytest_exit
    (command,) = machine.commands
    assert command[0] == str(machine.venv_dir / "bin" / "python")
    assert command[1:5] == ["-m", "pytest", "-m", "socketcan"]
    assert "qemu" not in " ".join(machine.messages).lower()


# --------------------------------------------------------------------------- installing


def test_only_missing_packages_are_installed_without_recommends(tmp_path: Path) -> None:
    machine = FakeMachine(venv_dir=make_venv(tmp_path), installed={"can-utils"})
    vcan_vm.ensure_installed(machine.host())
    assert machine.commands == [
        [
            "apt-get",
            "install",
            "-y",
            "--no-install-recommends",
            "qemu-system-x86",
            "linux-image-amd64",
            "busybox-static",
        ]
    ]


def test_apt_update_runs_once_when_a_package_has_no_candidate(tmp_path: Path) -> None:
    machine = FakeMachine(venv_dir=make_venv(tmp_path), candidates=set())
    vcan_vm.ensure_installed(machine.host())
    assert [command[:2] for command in machine.commands] == [
        ["apt-get", "update"],
        ["apt-get", "install"],
    ]


def test_nothing_is_run_when_everything_is_installed(tmp_path: Path) -> None:
    machine = FakeMachine(venv_dir=make_venv(tmp_path), installed=set(vcan_vm.APT_PACKAGES))
    vcan_vm.ensure_installed(machine.host())
    assert machine.commands == []


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        pytest.param({"programs": set()}, "apt-get is not on this machine", id="no-apt-get"),
        pytest.param({"root": False}, "installing needs root", id="not-root"),
        pytest.param(
            {"candidates": set(), "candidates_after_update": {"can-utils"}},
            "apt has no candidate for qemu-system-x86, linux-image-amd64, busybox-static",
            id="no-candidate-after-update",
        ),
        pytest.param(
            {"exit_codes": {"apt-get": 100}},
            "apt-get install failed with exit code 100",
            id="apt-get-install-fails",
        ),
    ],
)
def test_apt_problems_fail_with_the_reason(
    changes: dict[str, object], reason: str, tmp_path: Path
) -> None:
    machine = FakeMachine(venv_dir=make_venv(tmp_path))
    for name, value in changes.items():
        setattr(machine, name, value)
    with pytest.raises(InstallError, match=reason):
        vcan_vm.ensure_installed(machine.host())


def test_missing_vng_is_installed_through_the_vm_extra(tmp_path: Path) -> None:
    machine = FakeMachine(
        venv_dir=make_venv(tmp_path, with_vng=False), installed=set(vcan_vm.APT_PACKAGES)
    )
    vcan_vm.ensure_installed(machine.host())
    (command,) = machine.commands
    assert command[0] == str(machine.venv_dir / "bin" / "pip")
    assert command[-2:] == ["-e", f"{vcan_vm.PROJECT_DIR}[vm]"]
    assert vcan_vm.vng_path(machine.venv_dir).exists()


def test_vng_install_without_pip_fails_loudly(tmp_path: Path) -> None:
    machine = FakeMachine(
        venv_dir=make_venv(tmp_path, with_vng=False, with_pip=False),
        installed=set(vcan_vm.APT_PACKAGES),
    )
    with pytest.raises(InstallError, match="no pip at"):
        vcan_vm.ensure_installed(machine.host())


# --------------------------------------------------------------------------- VM cannot start


def test_vm_tools_are_found_and_the_newest_kernel_with_vcan_is_picked(tmp_path: Path) -> None:
    older = make_kernel(tmp_path, "6.1.0-9-amd64", with_vcan=True)
    newer = make_kernel(tmp_path, "6.1.0-50-amd64", with_vcan=True)
    newest_without = make_kernel(tmp_path, "6.12.0-1-cloud-amd64", with_vcan=False)
    machine = FakeMachine(venv_dir=make_venv(tmp_path), images=[newest_without, older, newer])
    tools = vcan_vm.find_vm_tools(machine.host())
    assert tools.kernel == newer
    assert tools.qemu == Path("/usr/bin/qemu-system-x86_64")


@pytest.mark.parametrize(
    ("case", "reason"),
    [
        pytest.param("no-vng", r"vng \(virtme-ng\) missing", id="vng-missing"),
        pytest.param("no-qemu", "qemu missing: no qemu-system-x86_64", id="qemu-missing"),
        pytest.param("no-kernel", "no kernel image: no /boot/vmlinuz-", id="no-kernel-image"),
        pytest.param("no-vcan", "no kernel image with a vcan module", id="kernel-without-vcan"),
    ],
)
def test_vm_that_cannot_start_names_the_reason(case: str, reason: str, tmp_path: Path) -> None:
    machine = FakeMachine(
        venv_dir=make_venv(tmp_path, with_vng=case != "no-vng"),
        images=[make_kernel(tmp_path, "6.1.0-50-amd64", with_vcan=case != "no-vcan")],
    )
    if case == "no-qemu":
        machine.programs.discard("qemu-system-x86_64")
    if case == "no-kernel":
        machine.images = []
    with pytest.raises(VmCannotStart, match=reason):
        vcan_vm.find_vm_tools(machine.host())


def test_main_fails_loudly_with_exit_1_when_there_is_no_kernel(tmp_path: Path) -> None:
    machine = FakeMachine(venv_dir=make_venv(tmp_path))
    exit_code = vcan_vm.main(["--no-install"], host=machine.host())
    assert exit_code == 1
    assert machine.messages[-1].startswith("test-vcan: FAILED: VmCannotStart: no kernel image")
    assert machine.commands == []


# --------------------------------------------------------------------------- the guest script


def fake_program(directory: Path, name: str, body: str) -> None:
    path = directory / name
    path.write_text(f"#!/bin/bash\n{body}\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


def run_guest_script(
    tmp_path: Path, ip_exit: int, with_hil_run: bool, hil_body: str = "exit 0"
) -> Path:
    """Run the generated script on this host with fake modprobe/ip/python/dualarm-hil."""
    project = tmp_path / "project"
    venv_bin = project / ".venv" / "bin"
    venv_bin.mkdir(parents=True)
    calls = tmp_path / "calls.log"
    record = f'echo "$(basename "$0") $*" >> {shlex.quote(str(calls))}'
    fake_bin = tmp_path / "fake-bin"
    fake_bin.mkdir()
    fake_program(fake_bin, "modprobe", record)
    fake_program(fake_bin, "uname", "echo 6.1.0-50-amd64")
    fake_program(fake_bin, "ip", f"{record}\nexit {ip_exit}")
    fake_program(venv_bin, "python", f"{record}\nexit 3")
    fake_program(venv_bin, "dualarm-hil", f"{record}\n{hil_body}")
    fake_program(fake_bin, "cansend", record)
    fake_program(fake_bin, "candump", f'{record}\necho "(0.000000) vcan0 7FF#"\nexec sleep 60')
    results = tmp_path / "results"
    results.mkdir()
    script = results / "guest.sh"
    script.write_text(vcan_vm.guest_script(project, results, with_hil_run))
    environment = dict(os.environ, PATH=f"{fake_bin}{os.pathsep}{os.environ['PATH']}")
    subprocess.run(["bash", str(script)], env=environment, check=True, timeout=30)
    return results


def test_guest_script_brings_vcan0_up_then_runs_the_tests_and_records_statuses(
    tmp_path: Path,
) -> None:
    results = run_guest_script(tmp_path, ip_exit=0, with_hil_run=True)
    calls = (tmp_path / "calls.log").read_text().splitlines()
    assert calls[:3] == [
        "modprobe vcan",
        "ip link add dev vcan0 type vcan",
        "ip link set vcan0 mtu 72 up",
    ]
    programs = [call.split()[0] for call in calls]
    candump_at, run_at, pytest_at = (
        programs.index("candump"),
        programs.index("dualarm-hil"),
        programs.index("python"),
    )
    # candump starts in the background; cansend pokes until it shows, then the run starts.
    last_poke_at = len(programs) - 1 - programs[::-1].index("cansend")
    assert max(candump_at, last_poke_at) < run_at < pytest_at
    assert calls[candump_at] == "candump -L vcan0"
    assert calls[run_at].startswith("dualarm-hil run --bus socketcan:vcan0 --clock virtual")
    assert calls[pytest_at].startswith("python -m pytest -p no:cacheprovider")
    assert "-m socketcan tests/protocol/test_socketcan.py" in calls[pytest_at]
    assert vcan_vm.read_status(results, SETUP_STATUS_FILE) == 0
    assert vcan_vm.read_status(results, HIL_STATUS_FILE) == 0
    assert vcan_vm.read_status(results, PYTEST_STATUS_FILE) == 3
    assert (results / vcan_vm.HIL_CANDUMP_FILE).read_text().startswith("(0.000000) vcan0 7FF#")
    assert (results / STARTED_FILE).exists() and (results / DONE_FILE).exists()


#: A fake ``dualarm-hil run`` that writes a summary with exit_reason and exits with a status;
#: the first call takes the first pair, later calls the second.
FAKE_RUN = """
while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; shift; done
mkdir -p "$out"
if [ ! -e "$out/../first-done" ]; then touch "$out/../first-done"; reason='{first}'; code={c1}
else reason='{second}'; code={c2}; fi
printf '{{\\n  "exit_reason": "%s"\\n}}\\n' "$reason" > "$out/summary.json"
exit $code
"""


@pytest.mark.parametrize(
    ("first", "first_code", "expected_calls", "expected_status", "retried"),
    [
        pytest.param(
            "target failed to start: the target did not report ARMED within 15 s",
            3,
            2,
            0,
            True,
            id="target-start-timeout-is-retried-once",
        ),
        pytest.param("safe state: watchdog", 4, 1, 4, False, id="other-failure-not-retried"),
        pytest.param("completed", 0, 1, 0, False, id="success-not-retried"),
    ],
)
def test_hil_run_is_retried_only_when_its_target_did_not_start(
    first: str,
    first_code: int,
    expected_calls: int,
    expected_status: int,
    retried: bool,
    tmp_path: Path,
) -> None:
    body = FAKE_RUN.format(first=first, c1=first_code, second="completed", c2=0)
    results = run_guest_script(tmp_path, ip_exit=0, with_hil_run=True, hil_body=body)
    calls = (tmp_path / "calls.log").read_text().splitlines()
    assert sum(call.startswith("dualarm-hil run") for call in calls) == expected_calls
    assert sum(call.startswith("candump") for call in calls) == expected_calls
    assert vcan_vm.read_status(results, HIL_STATUS_FILE) == expected_status
    assert (results / vcan_vm.HIL_RETRIED_FILE).exists() is retried


def test_guest_script_without_run_command_does_not_start_a_hil_run(tmp_path: Path) -> None:
    results = run_guest_script(tmp_path, ip_exit=0, with_hil_run=False)
    calls = (tmp_path / "calls.log").read_text()
    assert "dualarm-hil" not in calls
    assert not (results / HIL_STATUS_FILE).exists()
    assert vcan_vm.read_status(results, PYTEST_STATUS_FILE) == 3


def test_guest_script_stops_before_the_tests_when_vcan0_cannot_be_created(tmp_path: Path) -> None:
    results = run_guest_script(tmp_path, ip_exit=2, with_hil_run=True)
    assert vcan_vm.read_status(results, SETUP_STATUS_FILE) == 2
    assert not (results / PYTEST_STATUS_FILE).exists()
    assert (results / DONE_FILE).exists()
    outcome = VmOutcome(
        boot_s=1.0, hil_run_s=None, tests_s=1.0, total_s=2.0, vng_exit_code=0, output_tail=[]
    )
    with pytest.raises(GuestError, match="creating vcan0 inside the VM failed"):
        vcan_vm.interpret(results, outcome, with_hil_run=True)


# --------------------------------------------------------------------------- booting and results


@pytest.mark.parametrize("with_hil_run", [False, True], ids=["tests-only", "hil-run-then-tests"])
def test_boot_vm_times_each_stage_and_echoes_the_output(
    with_hil_run: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    started, hil, done = (tmp_path / name for name in (STARTED_FILE, HIL_STATUS_FILE, DONE_FILE))
    hil_step = f"sleep 0.4; echo 0 > {hil}; " if with_hil_run else ""
    fake_vng = f"sleep 0.4; touch {started}; echo guest says hi; {hil_step}sleep 0.4; touch {done}"
    outcome = vcan_vm.boot_vm(["bash", "-c", fake_vng], tmp_path, 20.0, dict(os.environ))
    assert outcome.vng_exit_code == 0
    assert outcome.boot_s is not None and 0.3 < outcome.boot_s < 5.0
    assert outcome.tests_s is not None and 0.3 < outcome.tests_s < 5.0
    if with_hil_run:
        assert outcome.hil_run_s is not None and 0.3 < outcome.hil_run_s < 5.0
    else:
        assert outcome.hil_run_s is None
    stages_s = outcome.boot_s + (outcome.hil_run_s or 0.0) + outcome.tests_s
    assert abs(outcome.total_s - stages_s) < 0.5
    assert "[vm] guest says hi" in capsys.readouterr().out
    line = vcan_vm.timing_line("6.1.0-50-amd64", outcome)
    assert "ran inside the VM" in line and f"boot {outcome.boot_s:.1f} s" in line


@pytest.mark.parametrize(
    ("guest_starts", "stage"),
    [
        pytest.param(False, "during boot", id="hangs-in-boot"),
        pytest.param(True, "during the HIL run and tests", id="hangs-in-tests"),
    ],
)
def test_hung_vm_is_killed_at_the_timeout(guest_starts: bool, stage: str, tmp_path: Path) -> None:
    touch = f"touch {tmp_path / STARTED_FILE}; " if guest_starts else ""
    marker = tmp_path / "child-still-running"
    fake_vng = f"{touch}echo booting; (sleep 3; touch {marker}) & sleep 60"
    start_s = time.monotonic()
    with pytest.raises(VmTimeout, match=f"after 1 s {stage}") as error:
        vcan_vm.boot_vm(["bash", "-c", fake_vng], tmp_path, 1.0, dict(os.environ))
    assert time.monotonic() - start_s < 15.0
    assert "booting" in str(error.value)
    time.sleep(3.5)
    assert not marker.exists(), "a child of the VM process survived the timeout"


def write_results(directory: Path, **statuses: int) -> None:
    (directory / STARTED_FILE).touch()
    files = {"setup": SETUP_STATUS_FILE, "pytest": PYTEST_STATUS_FILE, "hil": HIL_STATUS_FILE}
    for name, status in statuses.items():
        (directory / files[name]).write_text(f"{status}\n")


OUTCOME = VmOutcome(
    boot_s=30.0, hil_run_s=20.0, tests_s=40.0, total_s=75.0, vng_exit_code=0, output_tail=["x"]
)


@pytest.mark.parametrize(
    ("statuses", "with_hil_run", "expected"),
    [
        pytest.param({"setup": 0, "pytest": 0}, False, 0, id="tests-pass"),
        pytest.param({"setup": 0, "pytest": 1}, False, 1, id="tests-fail"),
        pytest.param({"setup": 0, "pytest": 0, "hil": 4}, True, 4, id="hil-run-fails"),
        pytest.param({"setup": 0, "pytest": 1, "hil": 0}, True, 1, id="tests-fail-hil-ok"),
    ],
)
def test_exit_code_is_the_guest_status(
    statuses: dict[str, int], with_hil_run: bool, expected: int, tmp_path: Path
) -> None:
    write_results(tmp_path, **statuses)
    assert vcan_vm.interpret(tmp_path, OUTCOME, with_hil_run) == expected


@pytest.mark.parametrize(
    ("statuses", "started", "reason"),
    [
        pytest.param({}, False, "VM did not start the guest script", id="guest-never-started"),
        pytest.param({"setup": 0}, True, "did not report an exit status", id="guest-crashed"),
        pytest.param({"setup": 0, "pytest": 0}, True, "HIL run did not report", id="hil-missing"),
    ],
)
def test_missing_guest_results_fail_loudly(
    statuses: dict[str, int], started: bool, reason: str, tmp_path: Path
) -> None:
    write_results(tmp_path, **statuses)
    if not started:
        (tmp_path / STARTED_FILE).unlink()
    (tmp_path / SETUP_LOG_FILE).write_text("RTNETLINK answers: Operation not supported\n")
    with pytest.raises(GuestError, match=reason):
        vcan_vm.interpret(tmp_path, OUTCOME, with_hil_run=True)


def test_vng_command_boots_the_kernel_without_kvm_and_shares_the_results(tmp_path: Path) -> None:
    tools = vcan_vm.VmTools(
        vng=Path("/v/bin/vng"),
        qemu=Path("/usr/bin/qemu-system-x86_64"),
        kernel=KernelImage("6.1.0-50-amd64", Path("/boot/vmlinuz-6.1.0-50-amd64"), Path("/m")),
    )
    command = vcan_vm.vng_command(tools, tmp_path, tmp_path / "guest.sh", cpus=2, memory="2G")
    assert command[:4] == ["/v/bin/vng", "--run", "/boot/vmlinuz-6.1.0-50-amd64", "--disable-kvm"]
    assert command[command.index("--rwdir") + 1] == str(tmp_path)
    assert "--rw" not in command
    assert command[command.index("--exec") + 1] == f"bash {tmp_path / 'guest.sh'}"


@pytest.mark.parametrize(
    "arguments",
    [["--timeout-s", "0"], ["--cpus", "0"], ["--timeout-s", "ten"]],
    ids=["zero-timeout", "zero-cpus", "non-numeric-timeout"],
)
def test_bad_options_are_usage_errors(
    arguments: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        vcan_vm.parse_arguments(arguments)
    assert exit_info.value.code == 2
    assert arguments[0] in capsys.readouterr().err


def test_summary_line_shows_the_headline_fields_or_why_it_cannot(tmp_path: Path) -> None:
    summary = tmp_path / "summary.json"
    summary.write_text('{"complete": true, "ticks": 500, "joints": 8, "exit_reason": "completed"}')
    line = vcan_vm.summary_line(summary)
    assert line == '{"complete": true, "exit_reason": "completed", "ticks": 500}'
    summary.write_text("{not json")
    assert vcan_vm.summary_line(summary).startswith("(unreadable:")


@pytest.mark.parametrize(
    ("closing_line", "expected"),
    [
        pytest.param("11 passed in 44.30s", "11 passed, 0 failed", id="all-pass"),
        pytest.param(
            "==== 2 failed, 9 passed, 3 skipped in 63.54s (0:01:03) ====",
            "9 passed, 2 failed, 3 skipped",
            id="mixed",
        ),
        pytest.param(
            "1 failed, 1 error in 3.00s", "0 passed, 2 failed", id="errors-count-as-failed"
        ),
        pytest.param("Kernel panic - not syncing", None, id="no-closing-line"),
    ],
)
def test_guest_counts_are_read_from_the_closing_line(
    closing_line: str, expected: str | None
) -> None:
    output = ["[vm] collecting", closing_line, "[vm] reboot: Power down"]
    assert vcan_vm.guest_test_counts(output) == expected


def test_a_hanging_install_step_is_ended_and_reported_as_exit_124() -> None:
    start_s = time.monotonic()
    assert vcan_vm.run_command(["sleep", "30"], timeout_s=0.3) == vcan_vm.TIMED_OUT_EXIT_CODE
    assert time.monotonic() - start_s < 5.0
    assert vcan_vm.run_command(["bash", "-c", "exit 7"]) == 7
