"""Run the socketcan tests on a real kernel ``vcan0``, inside a small VM when needed.

``python -m devtools.vcan_vm`` (``make test-vcan``) decides by what the running kernel offers:

======================  ==============================================================
running kernel          what happens
======================  ==============================================================
no AF_CAN               boot the Debian kernel under qemu with virtme-ng (root fs shared
                        read-only, a results directory shared read-write), create
                        ``vcan0`` (FD, mtu 72) inside, run the HIL run (once ``run``
                        exists) and the socketcan tests, copy their exit status out
AF_CAN and ``vcan0`` up  run the same socketcan tests directly, no VM
AF_CAN, no ``vcan0``     skip, printing the three commands that create ``vcan0``
======================  ==============================================================

Missing pieces of the VM path (qemu, the Debian kernel, busybox-static, can-utils, virtme-ng)
are installed
first: apt packages as root, virtme-ng into the project's venv through the ``vm`` extra.
A VM that cannot start fails loudly with the reason; one global timeout bounds the whole VM.

The host-side probes and process runner are handed in (:class:`Host`), so the decisions are
unit-tested with fakes; :func:`default_host` binds them to the real machine.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

PROJECT_DIR = Path(__file__).resolve().parent.parent
VENV_DIR = PROJECT_DIR / ".venv"
DEFAULT_RESULTS_DIR = PROJECT_DIR / "runs" / "vcan-vm"
#: pytest options in the guest: no cache writes (read-only root), and no plugins the socketcan
#: tests do not use (importing hypothesis, or numpy for the hil fixture, costs tens of seconds
#: under emulation).
GUEST_PYTEST_OPTIONS = (
    "-p no:cacheprovider",
    "-p no:hypothesispytest",
    "-p no:dualarm_hil",
    "-q",
    "-rs",
    "--durations=5",
)
#: The socketcan tests (one file: collecting all of tests/ under emulation costs minutes).
SOCKETCAN_TESTS = "tests/protocol/test_socketcan.py"
VCAN_CHANNEL = "vcan0"
FD_MTU_BYTES = 72

#: Debian packages the VM path needs: qemu, a kernel with vcan, the static busybox that
#: virtme-ng puts in the initramfs a distro kernel needs, and candump for the tests.
APT_PACKAGES: tuple[str, ...] = (
    "qemu-system-x86",
    "linux-image-amd64",
    "busybox-static",
    "can-utils",
)
QEMU_BINARY = "qemu-system-x86_64"
VNG_EXTRA = "vm"

#: Whole VM, boot to power-off: about 3.5 min measured here, 8 with a retried HIL run.
DEFAULT_TIMEOUT_S = 900.0
#: Bound of each install step (apt-get, pip) and of the direct test run, so CI never hangs.
COMMAND_TIMEOUT_S = 900.0
TIMED_OUT_EXIT_CODE = 124
DEFAULT_CPUS = 2
DEFAULT_MEMORY = "2G"
OUTPUT_TAIL_LINES = 40
#: pytest's closing line: "N passed, N failed ... in 1.23s".
CLOSING_LINE = r"\d+ (passed|failed|errors?|skipped)\b.* in [\d.]+s"
SUMMARY_KEYS_SHOWN = ("complete", "exit_reason", "ticks", "sim_time_s", "wall_time_s", "clock")

#: Files the guest script writes into the shared results directory.
STARTED_FILE = "guest-started"
KERNEL_FILE = "guest-kernel"
SETUP_STATUS_FILE = "vcan-setup.status"
SETUP_LOG_FILE = "vcan-setup.log"
HIL_STATUS_FILE = "hil-run.status"
HIL_RUN_DIR = "hil-run"
PYTEST_STATUS_FILE = "pytest.status"
DONE_FILE = "guest-done"
HIL_CANDUMP_FILE = "hil-candump.log"
HIL_RETRIED_FILE = "hil-run.retried"
#: The run's exit_reason when its target did not arm within the run's start-up window.
TARGET_START_FAILURE = "target failed to start"
#: Environment variable naming the results directory for the tests run in the guest.
RESULTS_ENV = "DUALARM_VCAN_VM_RESULTS"
HIL_RUN_DURATION_S = 0.5
#: Frame ID cansend pokes candump with until it shows it is listening (outside the DBC's IDs).
PROBE_ID = 0x7FF

CREATE_VCAN0_COMMANDS = (
    "sudo modprobe vcan",
    f"sudo ip link add dev {VCAN_CHANNEL} type vcan",
    f"sudo ip link set {VCAN_CHANNEL} mtu {FD_MTU_BYTES} up",
)


class VcanVmError(Exception):
    """Base of every failure of this script; the message is the reason, printed as is."""


class InstallError(VcanVmError):
    """A package the VM path needs is missing and could not be installed."""


class VmCannotStart(VcanVmError):
    """The VM cannot be started: no kernel image, qemu or vng missing."""


class VmTimeout(VcanVmError):
    """The VM did not finish (boot plus tests) within the global timeout."""


class GuestError(VcanVmError):
    """The VM ran but the guest did not report a result (setup failed, crash, panic)."""


class Mode(Enum):
    """What to do on this machine."""

    VM = "vm"
    DIRECT = "direct"
    SKIP_NO_VCAN0 = "skip-no-vcan0"


@dataclass(frozen=True)
class KernelImage:
    """A bootable kernel and its modules directory."""

    version: str
    vmlinuz: Path
    modules_dir: Path


@dataclass(frozen=True)
class VmTools:
    """Everything the VM needs, found on the host."""

    vng: Path
    qemu: Path
    kernel: KernelImage


@dataclass
class VmOutcome:
    """What the VM reported, with host-measured times in seconds."""

    boot_s: float | None
    hil_run_s: float | None
    tests_s: float | None
    total_s: float
    vng_exit_code: int
    output_tail: list[str]


Runner = Callable[[Sequence[str]], int]


@dataclass(frozen=True)
class Host:
    """Probes and actions on the host, injected so the decisions can be tested with fakes."""

    kernel_can_available: Callable[[], bool]
    vcan_interface_up: Callable[[str], bool]
    which: Callable[[str], str | None]
    kernel_images: Callable[[], list[KernelImage]]
    apt_installed: Callable[[str], bool]
    apt_candidate: Callable[[str], bool]
    is_root: Callable[[], bool]
    run: Runner
    venv_dir: Path = VENV_DIR
    log: Callable[[str], None] = field(default=lambda message: print(message, flush=True))


# --------------------------------------------------------------------------- decisions


def choose_mode(host: Host) -> Mode:
    """VM where the kernel has no CAN; else direct on ``vcan0``, or skip if it is absent."""
    if not host.kernel_can_available():
        return Mode.VM
    if host.vcan_interface_up(VCAN_CHANNEL):
        return Mode.DIRECT
    return Mode.SKIP_NO_VCAN0


def skip_message() -> str:
    """The message printed on a kernel with CAN but without ``vcan0``."""
    commands = "\n".join(f"    {command}" for command in CREATE_VCAN0_COMMANDS)
    return (
        f"test-vcan: SKIPPED: this kernel has CAN but {VCAN_CHANNEL} is absent or down; "
        f"no VM needed here. Create it with:\n{commands}\nthen run `make test-vcan` again."
    )


def vng_path(venv_dir: Path) -> Path:
    return venv_dir / "bin" / "vng"


def ensure_installed(host: Host) -> None:
    """Install the missing apt packages and virtme-ng; raise :class:`InstallError` if not."""
    missing = [package for package in APT_PACKAGES if not host.apt_installed(package)]
    if missing:
        _apt_install(host, missing)
    if not vng_path(host.venv_dir).exists():
        _pip_install_vm_extra(host)


def _apt_install(host: Host, packages: list[str]) -> None:
    if host.which("apt-get") is None:
        raise InstallError(
            f"packages {', '.join(packages)} are missing and apt-get is not on this machine: "
            "install qemu (x86_64), a kernel with the vcan module and can-utils by hand"
        )
    if not host.is_root():
        raise InstallError(f"packages {', '.join(packages)} are missing; installing needs root")
    if not all(host.apt_candidate(package) for package in packages):
        host.log("test-vcan: apt-get update (a package has no install candidate yet)")
        _checked(host, ["apt-get", "update"], "apt-get update")
    unavailable = [package for package in packages if not host.apt_candidate(package)]
    if unavailable:
        raise InstallError(f"apt has no candidate for {', '.join(unavailable)} (apt-cache policy)")
    host.log(f"test-vcan: installing {' '.join(packages)} (apt, no recommends)")
    command = ["apt-get", "install", "-y", "--no-install-recommends", *packages]
    _checked(host, command, "apt-get install")


def _pip_install_vm_extra(host: Host) -> None:
    pip = host.venv_dir / "bin" / "pip"
    if not pip.exists():
        raise InstallError(f"no pip at {pip}: create the venv first (`make test` does)")
    host.log(f"test-vcan: installing virtme-ng into {host.venv_dir} (extra '{VNG_EXTRA}')")
    command = [str(pip), "install", "-q", "-e", f"{PROJECT_DIR}[{VNG_EXTRA}]"]
    _checked(host, command, "pip install virtme-ng")
    if not vng_path(host.venv_dir).exists():
        raise InstallError(f"pip installed virtme-ng but {vng_path(host.venv_dir)} is missing")


def _checked(host: Host, command: Sequence[str], what: str) -> None:
    exit_code = host.run(command)
    if exit_code != 0:
        raise InstallError(f"{what} failed with exit code {exit_code}: {shlex.join(command)}")


def find_vm_tools(host: Host) -> VmTools:
    """The vng, qemu and kernel to boot; :class:`VmCannotStart` names the missing one."""
    vng = vng_path(host.venv_dir)
    if not vng.exists():
        raise VmCannotStart(f"vng (virtme-ng) missing: no {vng}")
    qemu = host.which(QEMU_BINARY)
    if qemu is None:
        raise VmCannotStart(f"qemu missing: no {QEMU_BINARY} on PATH (package qemu-system-x86)")
    return VmTools(vng=vng, qemu=Path(qemu), kernel=pick_kernel(host.kernel_images()))


def pick_kernel(images: list[KernelImage]) -> KernelImage:
    """The newest kernel image whose modules include vcan."""
    if not images:
        raise VmCannotStart("no kernel image: no /boot/vmlinuz-* (package linux-image-amd64)")
    with_vcan = [image for image in images if _has_vcan_module(image.modules_dir)]
    if not with_vcan:
        versions = ", ".join(image.version for image in images)
        raise VmCannotStart(f"no kernel image with a vcan module (vcan.ko) among: {versions}")
    return max(with_vcan, key=lambda image: _version_key(image.version))


def _has_vcan_module(modules_dir: Path) -> bool:
    return any((modules_dir / "kernel" / "drivers" / "net" / "can").glob("vcan.ko*"))


def _version_key(version: str) -> tuple[int, ...]:
    return tuple(int(number) for number in re.findall(r"\d+", version))


def hil_run_available() -> bool:
    """Whether ``dualarm-hil run`` is registered (it is added by another issue)."""
    from dualarm_hil.tools.cli import COMMANDS

    return "run" in COMMANDS


# --------------------------------------------------------------------------- the guest


#: Wall time the emulated target has to start and arm (15 s by default is too short there).
HIL_START_TIMEOUT_S = 120


def hil_run_arguments(out_dir: Path) -> list[str]:
    """``dualarm-hil`` arguments of the short HIL run: virtual clock (the emulated CPU is slow),
    no plots (matplotlib under emulation costs minutes and the tests do not read PNGs)."""
    return [
        "run",
        "--bus",
        f"socketcan:{VCAN_CHANNEL}",
        "--clock",
        "virtual",
        "--duration",
        str(HIL_RUN_DURATION_S),
        "--out",
        str(out_dir),
        "--no-plot",
        "--start-timeout",
        str(HIL_START_TIMEOUT_S),
    ]


def guest_script(project_dir: Path, results_dir: Path, with_hil_run: bool) -> str:
    """Bash run as the VM's command: vcan0 up, the HIL run under candump, the socketcan tests."""
    results = shlex.quote(str(results_dir))
    python = shlex.quote(str(project_dir / ".venv" / "bin" / "python"))
    cli = shlex.quote(str(project_dir / ".venv" / "bin" / "dualarm-hil"))
    lines = [
        "#!/bin/bash",
        "set -u",
        "export PYTHONDONTWRITEBYTECODE=1",
        f"export {RESULTS_ENV}={results}",
        f"cd {shlex.quote(str(project_dir))}",
        f"uname -r > {results}/{KERNEL_FILE}",
        f"touch {results}/{STARTED_FILE}",
        f"{{ modprobe vcan && ip link add dev {VCAN_CHANNEL} type vcan"
        f" && ip link set {VCAN_CHANNEL} mtu {FD_MTU_BYTES} up"
        f" && ip -details link show {VCAN_CHANNEL}; }} > {results}/{SETUP_LOG_FILE} 2>&1",
        f"echo $? > {results}/{SETUP_STATUS_FILE}",
        f'if [ "$(cat {results}/{SETUP_STATUS_FILE})" = 0 ]; then',
    ]
    if with_hil_run:
        lines += _hil_run_lines(results_dir, cli)
    lines += [
        f"  {python} -m pytest {' '.join(GUEST_PYTEST_OPTIONS)} -m socketcan {SOCKETCAN_TESTS}",
        f"  echo $? > {results}/{PYTEST_STATUS_FILE}",
        "fi",
        f"touch {results}/{DONE_FILE}",
        "",
    ]
    return "\n".join(lines)


def _hil_run_lines(results_dir: Path, cli: str) -> list[str]:
    """The HIL run under ``candump -L``; retried once if its target did not start in time.

    The run waits a fixed 15 s (wall clock) for the target process to arm; an emulated CPU
    shared with other work sometimes needs longer just to import it. That, and only that,
    is retried, and the retry is recorded (``hil-run.retried``) and reported.
    """
    results = shlex.quote(str(results_dir))
    candump_log = f"{results}/{HIL_CANDUMP_FILE}"
    run_dir = results_dir / HIL_RUN_DIR
    summary = shlex.quote(str(run_dir / "summary.json"))
    return [
        "  hil_run_once() {",
        f"    rm -rf {shlex.quote(str(run_dir))}",
        f"    stdbuf -oL candump -L {VCAN_CHANNEL} > {candump_log} & candump_pid=$!",
        "    for _ in $(seq 100); do",
        f"      cansend {VCAN_CHANNEL} {PROBE_ID:03X}#; sleep 0.1",
        f"      grep -q ' {PROBE_ID:03X}#' {candump_log} && break",
        "    done",
        f"    {cli} {shlex.join(hil_run_arguments(run_dir))}",
        "    hil_status=$?",
        '    kill "$candump_pid"; wait "$candump_pid"',
        "  }",
        "  hil_run_once",
        '  if [ "$hil_status" != 0 ] &&'
        f' grep -q \'"exit_reason": "{TARGET_START_FAILURE}\' {summary} 2>/dev/null; then',
        f"    touch {results}/{HIL_RETRIED_FILE}",
        "    hil_run_once",
        "  fi",
        f"  echo $hil_status > {results}/{HIL_STATUS_FILE}",
    ]


def vng_command(
    tools: VmTools, results_dir: Path, script: Path, cpus: int, memory: str
) -> list[str]:
    """The vng command line: TCG (KVM fails nested), results dir shared read-write."""
    return [
        str(tools.vng),
        "--run",
        str(tools.kernel.vmlinuz),
        "--disable-kvm",
        "--qemu",
        str(tools.qemu),
        "--cpus",
        str(cpus),
        "--memory",
        memory,
        "--rwdir",
        str(results_dir),
        "--cwd",
        str(PROJECT_DIR),
        "--exec",
        f"bash {shlex.quote(str(script))}",
    ]


def prepare_results_dir(results_dir: Path) -> None:
    """An empty results directory (it is ours: only this script writes there)."""
    if results_dir.exists():
        shutil.rmtree(results_dir)
    results_dir.mkdir(parents=True)


def vng_environment(venv_dir: Path) -> dict[str, str]:
    """vng runs ``virtme-run`` from PATH: put the venv's bin first."""
    path = os.environ.get("PATH", os.defpath)
    return dict(os.environ, PATH=f"{venv_dir / 'bin'}{os.pathsep}{path}")


def boot_vm(
    command: Sequence[str], results_dir: Path, timeout_s: float, environment: dict[str, str]
) -> VmOutcome:
    """Run vng, echo its output, time boot (until the guest starts) and tests (until done)."""
    tail: collections.deque[str] = collections.deque(maxlen=OUTPUT_TAIL_LINES)
    start_s = time.monotonic()
    process = subprocess.Popen(
        command,
        env=environment,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
        start_new_session=True,
    )
    reader = threading.Thread(target=_echo_output, args=(process, tail), daemon=True)
    reader.start()
    seen_at_s: dict[str, float] = {}
    while process.poll() is None:
        _note_milestones(results_dir, seen_at_s, time.monotonic())
        if time.monotonic() - start_s > timeout_s:
            _kill_group(process)
            reader.join(timeout=5)
            stage = "boot" if STARTED_FILE not in seen_at_s else "the HIL run and tests"
            raise VmTimeout(
                f"VM timed out after {timeout_s:.0f} s during {stage}; last output:\n"
                + "\n".join(tail)
            )
        time.sleep(0.1)
    reader.join(timeout=5)
    end_s = time.monotonic()
    _note_milestones(results_dir, seen_at_s, end_s)
    return _outcome(seen_at_s, start_s, end_s, process.returncode, list(tail))


def _note_milestones(results_dir: Path, seen_at_s: dict[str, float], now_s: float) -> None:
    """When each guest file first appeared (the host's clock: the guest's drifts under TCG)."""
    for name in (STARTED_FILE, HIL_STATUS_FILE, DONE_FILE):
        if name not in seen_at_s and (results_dir / name).exists():
            seen_at_s[name] = now_s


def _outcome(
    seen_at_s: dict[str, float], start_s: float, end_s: float, exit_code: int, tail: list[str]
) -> VmOutcome:
    started = seen_at_s.get(STARTED_FILE)
    hil_done = seen_at_s.get(HIL_STATUS_FILE)
    done = seen_at_s.get(DONE_FILE)
    tests_from = hil_done if hil_done is not None else started
    return VmOutcome(
        boot_s=None if started is None else started - start_s,
        hil_run_s=None if started is None or hil_done is None else hil_done - started,
        tests_s=None if tests_from is None or done is None else done - tests_from,
        total_s=end_s - start_s,
        vng_exit_code=exit_code,
        output_tail=tail,
    )


def _echo_output(process: subprocess.Popen[str], tail: collections.deque[str]) -> None:
    assert process.stdout is not None
    for line in process.stdout:
        text = line.rstrip("\n")
        tail.append(text)
        print(f"[vm] {text}", flush=True)


def _kill_group(process: subprocess.Popen[str]) -> None:
    """End vng and the qemu it started (its own session), politely then for good."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            return
        try:
            process.wait(timeout=5)
            return
        except subprocess.TimeoutExpired:
            continue


def read_status(results_dir: Path, name: str) -> int | None:
    """An exit status the guest wrote, or None when it wrote none."""
    path = results_dir / name
    if not path.exists():
        return None
    text = path.read_text().strip()
    return int(text) if text.lstrip("-").isdigit() else None


def interpret(results_dir: Path, outcome: VmOutcome, with_hil_run: bool) -> int:
    """The exit code of the whole VM run; :class:`GuestError` when the guest reported nothing."""
    if not (results_dir / STARTED_FILE).exists():
        raise GuestError(
            f"VM did not start the guest script (vng exit code {outcome.vng_exit_code}); "
            "last output:\n" + "\n".join(outcome.output_tail)
        )
    setup = read_status(results_dir, SETUP_STATUS_FILE)
    if setup != 0:
        log = results_dir / SETUP_LOG_FILE
        detail = log.read_text().strip() if log.exists() else "(no log)"
        raise GuestError(f"creating {VCAN_CHANNEL} inside the VM failed (status {setup}): {detail}")
    tests = read_status(results_dir, PYTEST_STATUS_FILE)
    if tests is None:
        raise GuestError(
            "the socketcan tests did not report an exit status (guest crashed?); last output:\n"
            + "\n".join(outcome.output_tail)
        )
    hil = read_status(results_dir, HIL_STATUS_FILE) if with_hil_run else 0
    if hil is None:
        raise GuestError("the HIL run did not report an exit status")
    return tests if tests != 0 else hil


def timing_line(kernel_version: str, outcome: VmOutcome) -> str:
    """One line: where it ran and how long the VM took."""

    def seconds(value: float | None) -> str:
        return "?" if value is None else f"{value:.1f} s"

    return (
        f"test-vcan: ran inside the VM (Debian kernel {kernel_version}, qemu TCG, no KVM): "
        f"boot {seconds(outcome.boot_s)}, HIL run {seconds(outcome.hil_run_s)}, "
        f"tests {seconds(outcome.tests_s)}, total {seconds(outcome.total_s)}"
    )


# --------------------------------------------------------------------------- the real host


def default_host() -> Host:
    """Probes bound to this machine."""
    from dualarm_hil.protocol.bus import kernel_can_available, vcan_interface_up

    return Host(
        kernel_can_available=kernel_can_available,
        vcan_interface_up=vcan_interface_up,
        which=shutil.which,
        kernel_images=installed_kernel_images,
        apt_installed=dpkg_installed,
        apt_candidate=apt_has_candidate,
        is_root=lambda: os.geteuid() == 0,
        run=run_command,
    )


def run_command(command: Sequence[str], timeout_s: float = COMMAND_TIMEOUT_S) -> int:
    """Run a command with output passed through; its exit code (124 when it timed out)."""
    environment = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        completed = subprocess.run(
            list(command), env=environment, stdin=subprocess.DEVNULL, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        print(f"test-vcan: {shlex.join(command)} timed out after {timeout_s:.0f} s", flush=True)
        return TIMED_OUT_EXIT_CODE
    return completed.returncode


def installed_kernel_images(boot_dir: Path = Path("/boot")) -> list[KernelImage]:
    """Every /boot/vmlinuz-<version> with its /lib/modules/<version>."""
    images = []
    for vmlinuz in sorted(boot_dir.glob("vmlinuz-*")):
        version = vmlinuz.name.removeprefix("vmlinuz-")
        images.append(KernelImage(version, vmlinuz, Path("/lib/modules") / version))
    return images


def dpkg_installed(package: str) -> bool:
    result = subprocess.run(
        ["dpkg-query", "-W", "-f=${Status}", package], capture_output=True, text=True
    )
    return result.returncode == 0 and result.stdout.strip().endswith(" installed")


def apt_has_candidate(package: str) -> bool:
    result = subprocess.run(["apt-cache", "policy", package], capture_output=True, text=True)
    match = re.search(r"Candidate:\s*(\S+)", result.stdout)
    return match is not None and match.group(1) != "(none)"


# --------------------------------------------------------------------------- main


def run_direct(host: Host) -> int:
    """Kernel CAN and vcan0 here: the socketcan tests without a VM."""
    host.log(f"test-vcan: kernel has CAN and {VCAN_CHANNEL} is up: running the tests directly")
    python = host.venv_dir / "bin" / "python"
    tests = str(PROJECT_DIR / SOCKETCAN_TESTS)
    return host.run([str(python), "-m", "pytest", "-m", "socketcan", tests, "-q", "-rs"])


def run_in_vm(host: Host, options: argparse.Namespace) -> int:
    """Install what is missing, boot the VM, run the tests inside, report."""
    host.log("test-vcan: this kernel has no CAN (AF_CAN): running the tests inside a VM")
    if not options.no_install:
        ensure_installed(host)
    tools = find_vm_tools(host)
    with_hil_run = hil_run_available()
    if not with_hil_run:
        host.log("test-vcan: HIL run skipped: `dualarm-hil run` does not exist yet")
    results_dir: Path = options.results_dir.resolve()
    prepare_results_dir(results_dir)
    script = results_dir / "guest.sh"
    script.write_text(guest_script(PROJECT_DIR, results_dir, with_hil_run))
    command = vng_command(tools, results_dir, script, options.cpus, options.memory)
    host.log(f"test-vcan: {shlex.join(command)}")
    outcome = boot_vm(command, results_dir, options.timeout_s, vng_environment(host.venv_dir))
    exit_code = interpret(results_dir, outcome, with_hil_run)
    report(host, results_dir, outcome, with_hil_run, exit_code)
    return exit_code


def report(
    host: Host, results_dir: Path, outcome: VmOutcome, with_hil_run: bool, exit_code: int
) -> None:
    kernel_file = results_dir / KERNEL_FILE
    kernel = kernel_file.read_text().strip() if kernel_file.exists() else "?"
    host.log(timing_line(kernel, outcome))
    if with_hil_run:
        summary = results_dir / HIL_RUN_DIR / "summary.json"
        status = read_status(results_dir, HIL_STATUS_FILE)
        if (results_dir / HIL_RETRIED_FILE).exists():
            host.log(
                "test-vcan: HIL run was retried once: the first one's target did not arm within "
                "the run's start-up window (dualarm-hil run waits 15 s; emulated CPU too slow)"
            )
        host.log(f"test-vcan: HIL run exit status {status}; {summary}: {summary_line(summary)}")
    verdict = "passed" if exit_code == 0 else f"FAILED (exit code {exit_code})"
    host.log(f"test-vcan: socketcan tests inside the VM {verdict}; results in {results_dir}")
    counts = guest_test_counts(outcome.output_tail)
    if counts is not None:
        host.log(f"test-vcan: {counts}")


def guest_test_counts(output: Sequence[str]) -> str | None:
    """``N passed, N failed[, N skipped]`` from the guest pytest's closing line, if it printed one.

    Printed last, plain, so the output of ``make test-vcan`` ends on a line a CI can read.
    """
    closing = [line for line in output if re.search(CLOSING_LINE, line)]
    if not closing:
        return None
    counts = {word: int(number) for number, word in re.findall(r"(\d+) (\w+)", closing[-1])}
    failed = counts.get("failed", 0) + counts.get("error", 0) + counts.get("errors", 0)
    text = f"{counts.get('passed', 0)} passed, {failed} failed"
    skipped = counts.get("skipped", 0)
    return text + (f", {skipped} skipped" if skipped else "")


def summary_line(summary: Path) -> str:
    """The run summary's headline fields on one line (the whole file is in the results)."""
    try:
        fields = json.loads(summary.read_text())
    except (OSError, ValueError) as error:
        return f"(unreadable: {error})"
    shown = {key: fields.get(key) for key in SUMMARY_KEYS_SHOWN if key in fields}
    return json.dumps(shown)


def parse_arguments(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m devtools.vcan_vm", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--timeout-s",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help="global timeout of the VM, boot plus tests (default %(default)s)",
    )
    parser.add_argument(
        "--results-dir",
        type=Path,
        default=DEFAULT_RESULTS_DIR,
        help="directory shared read-write with the VM (default %(default)s)",
    )
    parser.add_argument("--cpus", type=int, default=DEFAULT_CPUS)
    parser.add_argument("--memory", default=DEFAULT_MEMORY)
    parser.add_argument(
        "--no-install", action="store_true", help="do not install missing packages; fail instead"
    )
    options = parser.parse_args(argv)
    if options.timeout_s <= 0:
        parser.error(f"--timeout-s must be > 0, got {options.timeout_s}")
    if options.cpus < 1:
        parser.error(f"--cpus must be >= 1, got {options.cpus}")
    return options


def main(argv: Sequence[str] | None = None, host: Host | None = None) -> int:
    """Entry point; returns the exit code (0 also for a skip)."""
    options = parse_arguments(argv)
    host = host or default_host()
    try:
        mode = choose_mode(host)
        if mode is Mode.SKIP_NO_VCAN0:
            host.log(skip_message())
            return 0
        if mode is Mode.DIRECT:
            return run_direct(host)
        return run_in_vm(host, options)
    except VcanVmError as error:
        host.log(f"test-vcan: FAILED: {type(error).__name__}: {error}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
