"""The wheel as a user gets it: built, installed (not editable) into a fresh virtual
environment, and used from outside the source tree.

Catches what the editable install of ``make test`` hides: missing package data
(scenarios, gain sets, the DBC), generic top-level packages in site-packages, and a
pytest plugin that collides with another project's own ``tools`` package.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import uuid
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def _run(args: list[str], cwd: Path, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout_s,
                          env=env, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, f"{args}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
          "-w", str(out), str(ROOT)], cwd=out)
    (path,) = out.glob("dualarm_hil-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    home = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", str(home / "env")], cwd=home)
    python = home / "env" / "bin" / "python"
    _run([str(python), "-m", "pip", "install", "-q", f"{wheel}[test]"], cwd=home)
    return home / "env"


def test_wheel_holds_one_package_and_its_data(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    top = {name.split("/")[0] for name in names if not name.split("/")[0].endswith(
        (".dist-info", ".data"))}
    assert top == {"dualarm_hil"}
    for data in ("dualarm_hil/scenarios/paper-joint-4kg.toml",
                 "dualarm_hil/protocol/dualarm.dbc",
                 "dualarm_hil/dsp_target/gains/tuned.toml",
                 "dualarm_hil/paper/parameters.py", "dualarm_hil/common/scheduling.py"):
        assert data in names
    assert not any(name.startswith("dualarm_hil/tools/vcan_vm") for name in names)


def test_installed_cli_runs_a_shipped_scenario(venv: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    _run([str(venv / "bin" / "dualarm-hil"), "run", "--scenario", "paper-joint-4kg",
          "--duration", "0.2", "--no-plot", "--bus", f"uvcan:whl{uuid.uuid4().hex[:8]}",
          "--out", str(out)], cwd=tmp_path)
    assert (out / "summary.json").is_file()
    listed = _run([str(venv / "bin" / "python"), "-c",
                   "import importlib.util as u; print([m for m in ('host', 'tools', 'protocol',"
                   " 'dsp_target', 'paper', 'common') if u.find_spec(m)])"], cwd=tmp_path)
    assert listed.stdout.strip() == "[]"


def test_plugin_lives_beside_a_projects_own_tools_package(venv: Path, tmp_path: Path) -> None:
    project = tmp_path / "other"
    (project / "tools").mkdir(parents=True)
    (project / "tools" / "__init__.py").write_text("MINE = True\n")
    (project / "test_other.py").write_text(textwrap.dedent("""
        import tools

        def test_own_tools(hil):
            assert tools.MINE and callable(hil)
    """))
    done = _run([str(venv / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                cwd=project)
    assert "1 passed" in done.stdout
