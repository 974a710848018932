"""Lint and types are part of the suite: ruff and mypy as configured in pyproject.toml."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    path = shutil.which(tool)
    if path is None:
        pytest.fail(f"{tool} is not installed: python -m pip install -e '.[test]'")
    return subprocess.run([path, *args], cwd=ROOT, capture_output=True, text=True, check=False)


def test_ruff_clean() -> None:
    result = _run("ruff", "check", "cosim", "tests", "tools")
    assert result.returncode == 0, result.stdout + result.stderr


def test_types_clean() -> None:
    result = _run("mypy")
    assert result.returncode == 0, result.stdout + result.stderr
