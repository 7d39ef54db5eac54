"""scripts/setup.sh's venv step, run for real in a throwaway copy of the project whose ``.venv`` holds stand-in
``python`` and ``uv`` executables that log their arguments: which installer ends up installing the venv."""

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

STAND_IN = """#!/usr/bin/env bash
echo "$(basename "$0") $*" >> "{log}"
{body}
"""


def _project(tmp_path: Path, uv_body: str, uv_wheel: bool = True) -> Path:
    root = tmp_path / "project"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(REPO / "scripts" / "setup.sh", root / "scripts" / "setup.sh")
    for name in ("pyproject.toml", "constraints.txt"):
        shutil.copy(REPO / name, root / name)
    (root / "plugins" / "lerobot_stand_in").mkdir(parents=True)
    (root / "plugins" / "lerobot_stand_in" / "pyproject.toml").write_text("[project]\nname = 'stand-in'\n")
    venv = root / ".venv"
    (venv / "bin").mkdir(parents=True)
    (venv / "share" / "advae_hub" / "robots" / "panda").mkdir(parents=True)
    (venv / "share" / "advae_hub" / "robots" / "panda" / "panda_v2.urdf").write_text("<robot/>")
    log = tmp_path / "calls.log"
    # the uv wheel: pip's stand-in installs it by copying it into the venv (or fails, as with no uv wheel reachable)
    wheel = tmp_path / "uv-wheel"
    wheel.write_text(STAND_IN.format(log=log, body=uv_body))
    wheel.chmod(0o755)
    fetch_uv = f'cp "{wheel}" "$(dirname "$0")/uv"' if uv_wheel else "exit 1"
    python_body = f'if [ "$3" = install ] && [[ "$5" == uv==* ]]; then {fetch_uv}; fi\nexit 0'
    (venv / "bin" / "python").write_text(STAND_IN.format(log=log, body=python_body))
    (venv / "bin" / "python").chmod(0o755)
    return root


def _setup(root: Path, **env) -> tuple[subprocess.CompletedProcess, list[str]]:
    res = subprocess.run(
        ["bash", str(root / "scripts" / "setup.sh")],
        env={"PATH": "/usr/bin:/bin", "HOME": str(root), "ADVAE_SKIP_SYSTEM": "1", **env},
        capture_output=True,
        text=True,
        timeout=60,
    )
    return res, (root.parent / "calls.log").read_text().splitlines()


def _pip_installed_the_venv(calls: list[str]) -> bool:
    return any(c.startswith("python -m pip install -q -c constraints.txt") for c in calls)


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_uv_installs_the_venv_and_pip_stays_out(tmp_path):
    root = _project(tmp_path, "exit 0")
    res, calls = _setup(root)
    assert res.returncode == 0, res.stderr
    assert any(c.startswith("uv pip install -q --python .venv/bin/python --compile-bytecode") for c in calls)
    assert not _pip_installed_the_venv(calls)
    assert (root / ".venv" / ".advae-setup-stamp").exists()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize("uv_wheel", [True, False], ids=["uv-install-fails", "no-uv-wheel"])
def test_pip_installs_the_venv_when_uv_cannot(tmp_path, uv_wheel):
    root = _project(tmp_path, "echo 'uv: resolution failed' >&2; exit 2", uv_wheel=uv_wheel)
    res, calls = _setup(root)
    assert res.returncode == 0, res.stderr
    assert _pip_installed_the_venv(calls), calls
    assert "could not be installed or could not install the venv" in res.stderr
    assert (root / ".venv" / ".advae-setup-stamp").exists()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_advae_installer_pip_skips_uv(tmp_path):
    root = _project(tmp_path, "exit 0")
    res, calls = _setup(root, ADVAE_INSTALLER="pip")
    assert res.returncode == 0, res.stderr
    assert _pip_installed_the_venv(calls) and not any(c.startswith("uv ") or "uv==" in c for c in calls)
    assert "could not" not in res.stderr
