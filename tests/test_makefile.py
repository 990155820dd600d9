"""The Makefile's choice of interpreter for .venv (``make -n``: what it would run, nothing run)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SYSTEM_PYTHON = Path("/usr/bin/python3")

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")


def _venv_command(*args: str) -> str:
    """The command ``make install`` would make .venv with, forced to be out of date (``-B``). Run apart
    from any make this test runs under (``make test``) and from a ``PYTHON`` in the environment."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHON", "MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    done = subprocess.run(
        ["make", "-n", "-B", "-C", str(ROOT), "install", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    lines = [ln for ln in done.stdout.splitlines() if " -m venv " in ln]
    assert len(lines) == 1, done.stdout
    return lines[0]


def _system_python_fits() -> bool:
    if not SYSTEM_PYTHON.exists():
        return False
    probe = "import sys, ensurepip, venv; sys.exit(sys.version_info < (3, 11))"
    return subprocess.run([str(SYSTEM_PYTHON), "-c", probe], capture_output=True, timeout=60).returncode == 0


def test_venv_comes_from_the_distributions_python_when_it_fits_else_from_path() -> None:
    expected = str(SYSTEM_PYTHON) if _system_python_fits() else "python3"
    assert _venv_command() == f"{expected} -m venv --clear .venv"


def test_python_on_the_command_line_wins() -> None:
    assert _venv_command("PYTHON=/opt/other/python3.12") == "/opt/other/python3.12 -m venv --clear .venv"
