"""``heliform warm-up``: the stamp that says the kernel cache is warm, and the command's answers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from heliform import warmup
from heliform_core.jit import JIT_ENABLED
from mission.load import load_file

REPO = Path(__file__).resolve().parents[1]

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason="without numba there is nothing to warm up")


def _heliform(*args: str, cache_dir: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "heliform", "warm-up", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


@needs_jit
def test_stamp_follows_the_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not warmup.is_warm()
    warmup.stamp_path().write_text("1\n")
    assert warmup.is_warm()
    # Another source tree (here: one package fewer) has another digest, so its cache counts as cold.
    monkeypatch.setattr(warmup, "KERNEL_PACKAGES", warmup.KERNEL_PACKAGES[:-1])
    assert not warmup.is_warm()


@needs_jit
def test_a_warm_cache_is_not_warmed_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    warmup.stamp_path().parent.mkdir(parents=True)
    warmup.stamp_path().write_text("1\n")
    assert warmup.ensure_warm(tmp_path, load_file(REPO / "examples" / "line-4.yaml")) is False
    assert not (tmp_path / "warm-up.log").exists()


@needs_jit
def test_check_says_cold_for_an_empty_cache(tmp_path: Path) -> None:
    done = _heliform("--check", cache_dir=tmp_path)
    assert (done.returncode, done.stdout.strip()) == (1, "cold")


def test_a_warm_up_flies_the_default_mission_first_and_each_mission_once(tmp_path: Path) -> None:
    line4 = REPO / "examples" / "line-4.yaml"
    again = REPO / "examples" / ".." / "examples" / "line-4.yaml"
    assert warmup.warm_missions() == [warmup.DEFAULT_MISSION]
    assert warmup.warm_missions([line4, again, warmup.DEFAULT_MISSION]) == [warmup.DEFAULT_MISSION, line4]
    # fleet up hands its mission over as a file in the run directory (the warm-up and the fork server).
    path = warmup.mission_file(tmp_path, load_file(line4))
    assert path == tmp_path / "warm-up.yaml" and load_file(path).fleet == load_file(line4).fleet
    assert warmup.mission_file(tmp_path, None) == warmup.DEFAULT_MISSION


def test_a_bad_mission_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("fleet: [\n")
    done = _heliform(str(bad), cache_dir=tmp_path)
    assert done.returncode == 2
    assert "broken.yaml" in done.stderr and "Traceback" not in done.stderr
    assert not list(tmp_path.glob("heliform-warm-*"))
