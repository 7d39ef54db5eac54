"""Ruff, lint and format, as configured in pyproject.toml (lerobot's rule families), is clean over the repo."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("ruff")
    if not exe.exists():
        pytest.fail(f"ruff is not installed beside {sys.executable}: `bash scripts/setup.sh` installs the dev extra")
    return subprocess.run([str(exe), *args], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_ruff_check_is_clean():
    res = _ruff("check", "--no-cache", ".")
    assert res.returncode == 0, (
        f"`ruff check .` found problems (`ruff check --fix .` fixes some):\n{res.stdout[-4000:]}"
    )


def test_ruff_format_is_clean():
    res = _ruff("format", "--check", "--no-cache", ".")
    assert res.returncode == 0, f"run `ruff format .`:\n{res.stdout[-4000:]}"
